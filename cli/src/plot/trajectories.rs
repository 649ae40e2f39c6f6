//! `plot trajectories`: agents of several policies started on one line, over
//! the flow (the paper's Figs. 1–3, bottom panels, with the flow top left).
//!
//! In 3D the paths are projected onto the x–z plane, and the flow panel is
//! the vorticity on one plane `y = y₀` of the start grid (the middle row):
//! agents leave it within a few Kolmogorov times, so it shows the flow they
//! start in, not the one along their whole path.
//!
//! Agents are integrated by core's `VecEnv` exactly as in an episode, only
//! recorded at every RK4 step: the environment is rebuilt with one step per
//! decision and the policy is asked only every `substeps` steps, so a
//! direction is held for the real decision interval.

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use rlflow_core::env::{EnvName, Environment, Split};
use rlflow_core::flow::PERIOD;
use rlflow_core::policy::Policy;
use rlflow_core::vecenv::{AutoReset, StepOutput};

use super::field::FlowView;
use super::policies::{self, NamedPolicy};
use super::render::{self, fade, ColorMap, Figure, OutArgs, FONT};
use crate::envs::{self, EnvArgs};

#[derive(Debug, clap::Args)]
pub struct TrajectoriesArgs {
    /// TGV, ABC or TURB (ABC: trajectories projected onto the x–z plane).
    #[arg(value_parser = crate::args::env_name)]
    pub env: EnvName,
    /// Policies to compare, each a panel: naive, surf, surf-discrete, model:PATH.
    #[arg(long = "policy", value_delimiter = ',', default_value = "naive,surf")]
    pub policies: Vec<String>,
    /// Surfing parameter τ (default: the env's τ*).
    #[arg(long, allow_negative_numbers = true, value_parser = crate::args::tau)]
    pub tau: Option<f64>,
    /// Number of agents, evenly spaced on the start line (3D: a square grid in the start plane).
    #[arg(long, default_value = "16", value_parser = crate::args::positive_usize)]
    pub agents: usize,
    /// Height of the start line (2D) or plane (3D).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub z0: f64,
    /// Flow time at the start (unsteady flows; default: the first start time of the split).
    #[arg(long, allow_negative_numbers = true)]
    pub t0: Option<f64>,
    #[command(flatten)]
    pub env_args: EnvArgs,
    #[command(flatten)]
    pub out: OutArgs,
}

/// One policy's agents: their paths and their scores `Z/(vT)`.
struct Run {
    label: String,
    paths: Vec<Vec<Vec<f64>>>,
    scores: Vec<f64>,
}

pub fn run(a: TrajectoriesArgs) -> Result<()> {
    let cfg = envs::env_config(a.env, &a.env_args, Split::Test)?;
    let named: Vec<NamedPolicy> = a.policies.iter().map(|s| policies::parse(s, &cfg, a.tau)).collect::<Result<_>>()?;
    let env = envs::build_in(cfg, a.env_args.data_dir.as_deref())?;
    let view = FlowView::of(&env)?;
    let t0 = a.t0.unwrap_or(env.config.start.first);
    let starts = start_points(env.config.dim(), a.agents, a.z0);
    let runs: Vec<Run> = named
        .iter()
        .map(|p| {
            let (paths, scores) = integrate(&env, p.policy.as_ref(), &starts, t0);
            let mean = scores.iter().sum::<f64>() / scores.len() as f64;
            eprintln!("{}: Z/(vT) = {mean:.3} averaged over {} agents", p.label, scores.len());
            Run { label: p.label.clone(), paths, scores }
        })
        .collect();
    let fig = TrajectoryFigure { env: env.config.name, view, runs, z0: a.z0, t0 };
    render::save(&fig, &a.out, &format!("trajectories-{}", env.config.name.as_str().to_lowercase()))?;
    Ok(())
}

/// Start positions: evenly spaced on the line `z = z0` (2D), or on a square
/// grid of the plane `z = z0` (3D).
fn start_points(dim: usize, n: usize, z0: f64) -> Vec<Vec<f64>> {
    if dim == 2 {
        (0..n).map(|i| vec![(i as f64 + 0.5) / n as f64 * PERIOD, z0]).collect()
    } else {
        let side = (n as f64).sqrt().ceil() as usize;
        (0..side * side)
            .map(|k| {
                let (i, j) = (k % side, k / side);
                vec![(i as f64 + 0.5) / side as f64 * PERIOD, (j as f64 + 0.5) / side as f64 * PERIOD, z0]
            })
            .collect()
    }
}

/// Every agent's unwrapped path (one point per RK4 step) and final score.
fn integrate(env: &Environment, policy: &dyn Policy, starts: &[Vec<f64>], t0: f64) -> (Vec<Vec<Vec<f64>>>, Vec<f64>) {
    let substeps = env.config.substeps();
    let mut fine = env.config.clone();
    fine.decision_interval = fine.dt;
    fine.decisions = env.config.decisions * substeps;
    let fine_env = Environment { config: fine, flow: env.flow.clone() };
    let n = starts.len();
    let mut venv = fine_env.vec_env(n, AutoReset::Off, 0);
    let mut state = venv.state();
    for (i, x) in starts.iter().enumerate() {
        state.positions[i].clone_from(x);
        state.start_z[i] = x[x.len() - 1];
        state.start_times[i] = t0;
        state.substeps_done[i] = 0;
        state.decisions_done[i] = 0;
    }
    venv.restore(&state);
    let (od, ad) = (venv.obs_dim(), venv.act_dim());
    let mut obs = vec![0.0; n * od];
    let mut act = vec![0.0; n * ad];
    let mut out = StepOutput::default();
    let mut paths: Vec<Vec<Vec<f64>>> = starts.iter().map(|x| vec![x.clone()]).collect();
    for step in 0..fine_env.config.decisions {
        if step % substeps == 0 {
            venv.observe(&mut obs);
            policy.act_batch(&obs, od, &mut act, ad);
        }
        venv.step(&act, &mut out);
        for (i, p) in paths.iter_mut().enumerate() {
            p.push(venv.position(i));
        }
    }
    (paths, out.scores.clone())
}

struct TrajectoryFigure {
    env: EnvName,
    view: FlowView,
    runs: Vec<Run>,
    z0: f64,
    t0: f64,
}

const HEIGHT: u32 = 820;
/// Height taken by the figure's title (`DrawingArea::titled`).
const TITLE: u32 = 40;
const CAPTION: u32 = 34;
const MARGIN: u32 = 14;
const X_LABELS: u32 = 46;
const Y_LABELS: u32 = 58;
const BAR: u32 = 80;

impl TrajectoryFigure {
    fn two_d(&self) -> bool {
        self.view.dim == 2
    }

    /// The (x, z) extent of every path, padded, shared by all trajectory panels.
    fn extent(&self) -> ((f64, f64), (f64, f64)) {
        let d = self.view.dim;
        let (mut x0, mut x1, mut z0, mut z1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in self.runs.iter().flat_map(|r| r.paths.iter().flatten()) {
            x0 = x0.min(p[0]);
            x1 = x1.max(p[0]);
            z0 = z0.min(p[d - 1]);
            z1 = z1.max(p[d - 1]);
        }
        let pad = 0.05 * (x1 - x0).max(z1 - z0).max(1.0);
        ((x0 - pad, x1 + pad), (z0 - pad, z1 + pad))
    }

    fn plot_height(&self) -> u32 {
        HEIGHT - TITLE - CAPTION - 2 * MARGIN - X_LABELS - BAR
    }

    /// Width of a trajectory panel: equal scales on both axes, within limits.
    fn trajectory_panel_width(&self) -> u32 {
        let ((x0, x1), (z0, z1)) = self.extent();
        let h = self.plot_height() as f64;
        let w = (h * (x1 - x0) / (z1 - z0)).clamp(0.45 * h, 2.0 * h);
        w as u32 + Y_LABELS + 2 * MARGIN
    }

    fn flow_panel_width(&self) -> u32 {
        self.plot_height() + Y_LABELS + 2 * MARGIN
    }

    /// The plane of the 3D flow panel: the start grid's middle row.
    fn slice_y(&self) -> f64 {
        let side = (self.runs.first().map_or(1, |r| r.paths.len()) as f64).sqrt().ceil();
        ((side / 2.0).floor() + 0.5) / side * PERIOD
    }

    /// The in-plane vorticity the flow panel draws: the 2D flow's, or the
    /// 3D flow's on the plane `y = slice_y`.
    fn vorticity(&self, x: f64, z: f64) -> f64 {
        if self.two_d() {
            self.view.vorticity2(x, z, self.t0)
        } else {
            self.view.vorticity_xz(x, self.slice_y(), z, self.t0)
        }
    }

    fn vorticity_limit(&self) -> f64 {
        self.view.max_abs(96, |x, z| self.vorticity(x, z))
    }

    fn draw_flow<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let (top, bar) = area.split_vertically(area.dim_in_pixel().1 - BAR);
        let limit = self.vorticity_limit();
        let title = if !self.two_d() {
            format!("∂x u_z − ∂z u_x on y = {:.2}, t₀ = {}", self.slice_y(), self.t0)
        } else if self.env == EnvName::Turb {
            format!("vorticity at t₀ = {}", self.t0)
        } else {
            "vorticity and streamlines".into()
        };
        let mut chart = ChartBuilder::on(&top)
            .caption(title, (FONT, 20))
            .margin(MARGIN)
            .x_label_area_size(X_LABELS)
            .y_label_area_size(Y_LABELS)
            .build_cartesian_2d(0.0..PERIOD, 0.0..PERIOD)?;
        render::raster(&mut chart, |x, z| ColorMap::VORTICITY.diverging(self.vorticity(x, z), limit))?;
        if self.two_d() {
            draw_streamlines(&mut chart, &self.view, (0.0, 0.0), self.t0, BLACK.mix(0.55))?;
        }
        let z_line = rlflow_core::flow::wrap(self.z0);
        chart.draw_series(DashedLineSeries::new(
            [(0.0, z_line), (PERIOD, z_line)],
            8,
            6,
            ShapeStyle::from(&BLACK).stroke_width(3),
        ))?;
        axes(&mut chart, "z")?;
        render::color_bar(&bar, ColorMap::VORTICITY, limit, "vorticity ω")?;
        Ok(())
    }

    fn draw_run<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, r: &Run) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let ((x0, x1), (z0, z1)) = self.extent();
        // The flow panel's colour bar sits below it: the same plot height here.
        let area = area.split_vertically(area.dim_in_pixel().1 - BAR).0;
        let mean = r.scores.iter().sum::<f64>() / r.scores.len() as f64;
        let mut chart = ChartBuilder::on(&area)
            .caption(format!("{}: Z/(vT) = {mean:.2}", r.label), (FONT, 20))
            .margin(MARGIN)
            .x_label_area_size(X_LABELS)
            .y_label_area_size(Y_LABELS)
            .build_cartesian_2d(x0..x1, z0..z1)?;
        let d = self.view.dim;
        if self.two_d() {
            let limit = self.vorticity_limit();
            render::raster(&mut chart, |x, z| fade(ColorMap::VORTICITY.diverging(self.vorticity(x, z), limit), 0.55))?;
        }
        chart.draw_series(DashedLineSeries::new(
            [(x0, self.z0), (x1, self.z0)],
            8,
            6,
            ShapeStyle::from(&BLACK).stroke_width(2),
        ))?;
        let n = r.paths.len();
        for (k, path) in r.paths.iter().enumerate() {
            // At most ~1500 points a path keeps the SVG small; the step is far
            // below a pixel at these scales.
            let stride = (path.len() / 1500).max(1);
            let pts = path.iter().step_by(stride).chain(path.last()).map(|p| (p[0], p[d - 1]));
            let color = ColorMap::SEQUENTIAL.at(0.9 * k as f64 / (n.max(2) - 1) as f64);
            chart.draw_series(LineSeries::new(pts, ShapeStyle::from(&color).stroke_width(2)))?;
            let end = path.last().expect("a path has its start");
            chart.draw_series(std::iter::once(Circle::new((end[0], end[d - 1]), 3, color.filled())))?;
        }
        axes(&mut chart, "z")?;
        Ok(())
    }
}

/// Contours of the stream function over the chart's range: streamlines.
pub fn draw_streamlines<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    view: &FlowView,
    origin: (f64, f64),
    t: f64,
    color: RGBAColor,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let n = 121;
    let psi = view.stream_function2(origin, n, t);
    let h = PERIOD / (n - 1) as f64;
    let (lo, hi) = psi.iter().flatten().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let levels = 14;
    for l in 0..levels {
        // Levels strictly inside the range, avoiding the extreme points (vortex centres).
        let level = lo + (hi - lo) * (l as f64 + 0.5) / levels as f64;
        let segs = render::contour_segments(&psi, origin, (h, h), level);
        chart.draw_series(segs.into_iter().map(|s| PathElement::new(s.to_vec(), color.stroke_width(1))))?;
    }
    Ok(())
}

/// Axis labels in the figures' style; `y_desc` names the vertical axis.
pub fn axes<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    y_desc: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x")
        .y_desc(y_desc)
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&render::tick)
        .y_label_formatter(&render::tick)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .draw()?;
    Ok(())
}

impl Figure for TrajectoryFigure {
    fn size(&self) -> (u32, u32) {
        let w = self.flow_panel_width() + self.runs.len() as u32 * self.trajectory_panel_width();
        (w, HEIGHT)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let title = if self.two_d() {
            format!("{}: trajectories of agents started on the dashed line", self.env)
        } else {
            format!("{}: trajectories from the plane z = {} (dashed), projected onto the x–z plane", self.env, self.z0)
        };
        let root = root.titled(&title, (FONT, 24))?;
        let (flow, mut rest) = root.split_horizontally(self.flow_panel_width());
        self.draw_flow(&flow)?;
        for run in &self.runs {
            let (panel, r) = rest.split_horizontally(self.trajectory_panel_width());
            self.draw_run(&panel, run)?;
            rest = r;
        }
        Ok(())
    }
}
