//! `plot policy-map`: the swimming direction that each policy chooses at
//! every point of the flow, as arrows over the vertical velocity (the
//! paper's Figs. 1–3, top right: downflow violet, upflow orange).
//!
//! In 3D (ABC) the map is a horizontal slice `z = const` and the arrows are
//! the horizontal part of the direction, as the paper projects it.

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use rlflow_core::env::{EnvName, Split};
use rlflow_core::flow::PERIOD;

use super::field::FlowView;
use super::policies::{self, NamedPolicy};
use super::render::{self, ColorMap, Figure, OutArgs, FONT};
use super::trajectories::draw_streamlines;
use crate::envs::{self, EnvArgs};

#[derive(Debug, clap::Args)]
pub struct PolicyMapArgs {
    /// The environment: TGV, ABC, TURB (the paper's) or another of `rlflow-cli flow list`.
    #[arg(value_parser = crate::args::env_name)]
    pub env: EnvName,
    /// Policies, each a panel: surf, surf-discrete, naive, model:PATH.
    #[arg(long = "policy", value_delimiter = ',', default_value = "surf,surf-discrete")]
    pub policies: Vec<String>,
    /// Surfing parameter τ (default: the env's τ*).
    #[arg(long, allow_negative_numbers = true, value_parser = crate::args::tau)]
    pub tau: Option<f64>,
    /// Arrows per side of the periodic cell.
    #[arg(long, default_value = "16", value_parser = crate::args::positive_usize)]
    pub grid: usize,
    /// Flow time of the map (unsteady flows; default: the first start time of the split).
    #[arg(long, allow_negative_numbers = true)]
    pub t0: Option<f64>,
    /// Height of the horizontal slice (3D flows).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub z_slice: f64,
    #[command(flatten)]
    pub env_args: EnvArgs,
    #[command(flatten)]
    pub out: OutArgs,
}

/// One arrow: where, the in-plane part of the unit swimming direction, and
/// its out-of-plane part (3D; 0 in 2D).
type Arrow = ((f64, f64), (f64, f64), f64);

struct Map {
    label: String,
    arrows: Vec<Arrow>,
}

pub fn run(a: PolicyMapArgs) -> Result<()> {
    let cfg = envs::env_config(a.env, &a.env_args, Split::Test)?;
    let named: Vec<NamedPolicy> = a.policies.iter().map(|s| policies::parse(s, &cfg, a.tau)).collect::<Result<_>>()?;
    let env = envs::build_in(cfg, a.env_args.data_dir.as_deref())?;
    let view = FlowView::of(&env)?;
    let t0 = a.t0.unwrap_or(env.config.start.first);
    let observable = env.config.observable;
    let dim = env.config.dim();
    let mut obs = vec![0.0; env.config.obs_dim()];
    let mut dir = vec![0.0; dim];
    let maps: Vec<Map> = named
        .iter()
        .map(|p| {
            let mut arrows = Vec::new();
            for j in 0..a.grid {
                for i in 0..a.grid {
                    let (x, y) = ((i as f64 + 0.5) / a.grid as f64 * PERIOD, (j as f64 + 0.5) / a.grid as f64 * PERIOD);
                    let point = if dim == 2 { vec![x, y] } else { vec![x, y, a.z_slice] };
                    let (_, grad) = view.sample(&point, t0);
                    observe(observable, &grad, dim, &mut obs);
                    p.policy.act(&obs, &mut dir);
                    let norm = dir.iter().map(|c| c * c).sum::<f64>().sqrt().max(1e-300);
                    let vertical = if dim == 3 { dir[2] / norm } else { 0.0 };
                    arrows.push(((x, y), (dir[0] / norm, dir[1] / norm), vertical));
                }
            }
            Map { label: p.label.clone(), arrows }
        })
        .collect();
    if maps.len() >= 2 {
        let angle: f64 = maps[0]
            .arrows
            .iter()
            .zip(&maps[1].arrows)
            .map(|(a, b)| (a.1 .0 * b.1 .0 + a.1 .1 * b.1 .1 + a.2 * b.2).clamp(-1.0, 1.0).acos().to_degrees())
            .sum::<f64>()
            / maps[0].arrows.len() as f64;
        eprintln!("mean angle between {} and {}: {angle:.1}°", maps[0].label, maps[1].label);
    }
    let fig = PolicyMapFigure { env: env.config.name, view, maps, t0, z_slice: a.z_slice, grid: a.grid };
    render::save(&fig, &a.out, &format!("policy-map-{}", env.config.name.as_str().to_lowercase()))?;
    Ok(())
}

/// The observation for gradient `grad` (row-major), as the environment computes it.
fn observe(observable: rlflow_core::Observable, grad: &[f64], dim: usize, out: &mut [f64]) {
    if dim == 2 {
        let a = [[grad[0], grad[1]], [grad[2], grad[3]]];
        observable.compute(&a, out);
    } else {
        let a = [[grad[0], grad[1], grad[2]], [grad[3], grad[4], grad[5]], [grad[6], grad[7], grad[8]]];
        observable.compute(&a, out);
    }
}

struct PolicyMapFigure {
    env: EnvName,
    view: FlowView,
    maps: Vec<Map>,
    t0: f64,
    z_slice: f64,
    grid: usize,
}

const PANEL: u32 = 640;
const BAR: u32 = 80;
const TITLE: u32 = 40;

impl PolicyMapFigure {
    /// Vertical velocity at a point of the map's plane.
    fn upflow(&self, x: f64, y: f64) -> f64 {
        if self.view.dim == 2 {
            self.view.sample(&[x, y], self.t0).0[1]
        } else {
            self.view.sample(&[x, y, self.z_slice], self.t0).0[2]
        }
    }

    fn draw_map<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, map: &Map, limit: f64) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let mut chart = ChartBuilder::on(area)
            .caption(&map.label, (FONT, 20))
            .margin(14)
            .x_label_area_size(46)
            .y_label_area_size(58)
            .build_cartesian_2d(0.0..PERIOD, 0.0..PERIOD)?;
        render::raster(&mut chart, |x, y| ColorMap::UPFLOW.diverging(self.upflow(x, y), limit))?;
        if self.view.dim == 2 {
            draw_streamlines(&mut chart, &self.view, (0.0, 0.0), self.t0, BLACK.mix(0.25))?;
        }
        let len = 0.8 * PERIOD / self.grid as f64;
        let style = ShapeStyle::from(&BLACK).stroke_width(2);
        for &((x, y), (px, py), pz) in &map.arrows {
            // Centre each arrow on its grid point.
            let from = (x - 0.5 * len * px, y - 0.5 * len * py);
            chart.draw_series(render::arrow(from, (len * px, len * py), style))?;
            // Mostly vertical directions (3D): a dot for up, a cross for down.
            if px.hypot(py) < 0.3 {
                if pz > 0.0 {
                    chart.draw_series(std::iter::once(Circle::new((x, y), 4, BLACK.filled())))?;
                } else if pz < 0.0 {
                    chart.draw_series(std::iter::once(Cross::new((x, y), 5, style)))?;
                }
            }
        }
        super::trajectories::axes(&mut chart, if self.view.dim == 2 { "z" } else { "y" })
    }
}

impl Figure for PolicyMapFigure {
    fn size(&self) -> (u32, u32) {
        (PANEL * self.maps.len() as u32, PANEL + BAR + TITLE)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let title = match (self.view.dim, self.env) {
            (3, _) => format!(
                "{}: swimming direction in the plane z = {} (arrows: horizontal part; dot up, cross down)",
                self.env, self.z_slice
            ),
            (_, EnvName::Turb) => format!("{}: swimming direction at t = {}", self.env, self.t0),
            _ => format!("{}: swimming direction over the vertical velocity", self.env),
        };
        let root = root.titled(&title, (FONT, 24))?;
        let (panels, bar) = root.split_vertically(PANEL);
        let limit = self.view.max_abs(96, |x, y| self.upflow(x, y));
        for (area, map) in panels.split_evenly((1, self.maps.len())).iter().zip(&self.maps) {
            self.draw_map(area, map, limit)?;
        }
        let vertical = if self.view.dim == 2 { "u_z" } else { "u_z (in the slice)" };
        render::color_bar(&bar, ColorMap::UPFLOW, limit, &format!("vertical velocity {vertical}"))?;
        Ok(())
    }
}
