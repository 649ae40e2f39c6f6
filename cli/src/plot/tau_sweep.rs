//! `plot tau-sweep`: the surfing score as a function of τ, one panel per
//! environment, with 95% CIs, the naive level and τ* marked (the paper's Fig. 5).

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use rlflow_core::env::{EnvName, Split};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::policy::Surfing;

use super::render::{self, Figure, OutArgs, FONT};
use crate::envs::{self, EnvArgs};

#[derive(Debug, clap::Args)]
pub struct TauSweepArgs {
    /// One or more of TGV, ABC, TURB: a panel each.
    #[arg(required = true, value_parser = crate::args::env_name)]
    pub envs: Vec<EnvName>,
    /// Comma-separated τ values (default: 0 to 2 τ* of the paper, 13 values).
    #[arg(long, value_parser = crate::args::tau_list)]
    pub taus: Option<crate::args::TauList>,
    /// Episodes per τ.
    #[arg(long, default_value = "1000", value_parser = crate::args::positive_usize)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = crate::args::seed)]
    pub seed: u64,
    #[command(flatten)]
    pub env_args: EnvArgs,
    #[command(flatten)]
    pub out: OutArgs,
}

/// One environment's sweep.
struct Sweep {
    env: EnvName,
    /// `(τ, mean, ci95)` in increasing τ.
    points: Vec<(f64, f64, f64)>,
}

impl Sweep {
    fn best(&self) -> (f64, f64, f64) {
        *self.points.iter().max_by(|a, b| a.1.total_cmp(&b.1)).expect("a sweep has points")
    }
}

/// The default grid: multiples of the paper's τ*, denser near it.
fn default_taus(env: EnvName) -> Vec<f64> {
    let s = env.tau_star();
    [0.0, 0.125, 0.25, 0.5, 0.625, 0.75, 0.875, 1.0, 1.125, 1.25, 1.5, 1.75, 2.0].iter().map(|k| k * s).collect()
}

pub fn run(a: TauSweepArgs) -> Result<()> {
    let mut sweeps = Vec::new();
    for &name in &a.envs {
        let cfg = envs::env_config(name, &a.env_args, Split::Test)?;
        let env = envs::build_in(cfg, a.env_args.data_dir.as_deref())?;
        let mut taus = a.taus.as_ref().map(|t| t.0.clone()).unwrap_or_else(|| default_taus(name));
        taus.sort_by(f64::total_cmp);
        taus.dedup();
        let eval_cfg = EvalConfig { episodes: a.episodes, seed: a.seed, ..EvalConfig::default() };
        let mut points = Vec::new();
        for tau in taus {
            let p = Surfing::new(tau, env.config.observable, env.config.dim())?;
            let r = evaluate(&env, &p, &eval_cfg);
            eprintln!("{name} τ = {tau:<7.4} Z/(vT) = {:.3} ± {:.3}", r.mean, r.ci95);
            points.push((tau, r.mean, r.ci95));
        }
        let sweep = Sweep { env: name, points };
        let (t, m, c) = sweep.best();
        let whose = if name.is_paper() { "paper" } else { "preset" };
        eprintln!("{name}: τ* = {t} on this grid, Z/(vT) = {m:.3} ± {c:.3} ({whose}: τ* = {})", name.tau_star());
        sweeps.push(sweep);
    }
    let fig = TauSweepFigure { sweeps, episodes: a.episodes };
    let default_name =
        format!("tau-sweep-{}", a.envs.iter().map(|e| e.as_str().to_lowercase()).collect::<Vec<_>>().join("-"));
    render::save(&fig, &a.out, &default_name)?;
    Ok(())
}

struct TauSweepFigure {
    sweeps: Vec<Sweep>,
    episodes: usize,
}

const PANEL_W: u32 = 560;
const PANEL_H: u32 = 480;

impl TauSweepFigure {
    fn draw_sweep<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, s: &Sweep) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let x_max = s.points.iter().map(|p| p.0).fold(0.0, f64::max) * 1.05 + 1e-9;
        let y_lo = s.points.iter().map(|p| p.1 - p.2).fold(1.0, f64::min);
        let y_hi = s.points.iter().map(|p| p.1 + p.2).fold(1.0, f64::max);
        let pad = 0.08 * (y_hi - y_lo).max(0.1);
        let (best_tau, best_mean, best_ci) = s.best();
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{}", s.env), (FONT, 22))
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..x_max, (y_lo - pad)..(y_hi + pad))?;
        chart
            .configure_mesh()
            .light_line_style(BLACK.mix(0.06))
            .bold_line_style(BLACK.mix(0.12))
            .x_desc("τ")
            .y_desc("Z/(vT)")
            .x_label_formatter(&render::tick)
            .y_label_formatter(&render::tick)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 18))
            .draw()?;
        // The naive level, and the paper's τ*.
        chart
            .draw_series(LineSeries::new([(0.0, 1.0), (x_max, 1.0)], ShapeStyle::from(&BLACK).stroke_width(2)))?
            .label("naive")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], ShapeStyle::from(&BLACK).stroke_width(2)));
        let paper = s.env.tau_star();
        let grey = RGBColor(120, 120, 120);
        chart
            .draw_series(DashedLineSeries::new(
                [(paper, y_lo - pad), (paper, y_hi + pad)],
                6,
                5,
                ShapeStyle::from(&grey).stroke_width(2),
            ))?
            .label(if s.env.is_paper() { format!("paper τ* = {paper}") } else { format!("preset τ* = {paper}") })
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], ShapeStyle::from(&grey).stroke_width(2)));
        let blue = RGBColor(33, 102, 172);
        chart
            .draw_series(LineSeries::new(s.points.iter().map(|p| (p.0, p.1)), ShapeStyle::from(&blue).stroke_width(2)))?
            .label(format!("surfing ({} episodes, 95% CI)", self.episodes))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], ShapeStyle::from(&blue).stroke_width(2)));
        chart.draw_series(s.points.iter().map(|&(t, m, c)| {
            ErrorBar::new_vertical(t, m - c, m, m + c, ShapeStyle::from(&blue).stroke_width(2), 8)
        }))?;
        chart.draw_series(s.points.iter().map(|&(t, m, _)| Circle::new((t, m), 3, blue.filled())))?;
        let red = RGBColor(200, 30, 30);
        chart
            .draw_series(std::iter::once(Cross::new((best_tau, best_mean), 9, ShapeStyle::from(&red).stroke_width(3))))?
            .label(format!("τ* = {best_tau:.3}: {best_mean:.3} ± {best_ci:.3}"))
            .legend(move |(x, y)| Cross::new((x + 12, y), 6, ShapeStyle::from(&red).stroke_width(3)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerMiddle)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .label_font((FONT, 14))
            .draw()?;
        Ok(())
    }
}

impl Figure for TauSweepFigure {
    fn size(&self) -> (u32, u32) {
        (PANEL_W * self.sweeps.len() as u32, PANEL_H + 40)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled("Surfing: optimisation over τ", (FONT, 24))?;
        for (area, s) in root.split_evenly((1, self.sweeps.len())).iter().zip(&self.sweeps) {
            self.draw_sweep(area, s)?;
        }
        Ok(())
    }
}
