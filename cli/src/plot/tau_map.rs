//! `plot tau-map`: the horizon `τ*(G)` of a generalised surfer over a plane
//! of its observations, as `ln(τ*(G)/τ₀)` against the constant `τ₀` it was
//! compared with (default: the environment's best constant τ*), so white is
//! plain surfing, red a longer horizon and blue a shorter one.
//!
//! The plane spans two observation components over ±3 standard deviations
//! of the model's own scaler (the range of observations it was trained on);
//! the others stay at their mean.

use anyhow::{bail, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use rlflow_core::agent::{Agent, SurferPolicy};
use rlflow_core::env::{EnvName, Observable};
use rlflow_core::model::Model;

use super::render::{self, ColorMap, Figure, OutArgs, FONT};

#[derive(Debug, clap::Args)]
pub struct TauMapArgs {
    /// A generalised surfer's model file (`rlflow-cli train gsurf ... --out PATH`).
    pub model: std::path::PathBuf,
    /// The two observation components spanning the plane (0-based).
    #[arg(long, value_delimiter = ',', default_value = "0,1")]
    pub axes: Vec<usize>,
    /// The reference horizon τ₀ (default: the environment's τ*).
    #[arg(long, value_parser = crate::args::tau)]
    pub tau: Option<f64>,
    #[command(flatten)]
    pub out: OutArgs,
}

/// Names of the observation components, as docs/science.md §2 gives them.
fn component_names(observable: Observable) -> Vec<String> {
    match observable {
        Observable::Pair => vec!["∂x u_x".into(), "∂z u_x".into()],
        Observable::Triple => vec!["∂x u_x".into(), "∂x u_z".into(), "∂z u_x".into()],
        Observable::Vorticity => vec!["ω_x".into(), "ω_y".into(), "ω_z".into()],
        Observable::Gradient => (0..9).map(|k| format!("A[{}][{}]", k / 3, k % 3)).collect(),
    }
}

const SIDE: usize = 160;

struct TauMap {
    env: EnvName,
    label: String,
    names: [String; 2],
    ranges: [(f64, f64); 2],
    /// `ln(τ*/τ₀)` on a `SIDE × SIDE` grid, row `j` at the `j`-th y.
    values: Vec<f64>,
    tau0: f64,
    limit: f64,
}

pub fn run(a: TauMapArgs) -> Result<()> {
    let path = a.model.display().to_string();
    let bytes = std::fs::read(&a.model).with_context(|| format!("cannot read model {path:?}"))?;
    let model = Model::from_bytes(&bytes).with_context(|| format!("model {path:?}"))?;
    let Agent::Surfer { normaliser, actor, observable } = &model.agent else {
        bail!("model {path:?} is a {} model, not a generalised surfer (gsurf)", model.algo);
    };
    let od = model.env.obs_dim();
    let (i, j) = match a.axes[..] {
        [i, j] if i < od && j < od && i != j => (i, j),
        _ => bail!("invalid --axes {:?} (expected two different components in 0..{od})", a.axes),
    };
    let policy = SurferPolicy {
        normaliser: normaliser.clone(),
        actor: actor.clone(),
        observable: *observable,
        dim: model.env.dim(),
    };
    let tau0 = a.tau.unwrap_or(model.env.name.tau_star());
    if tau0 <= 0.0 {
        bail!("invalid --tau {tau0} (expected a positive reference horizon)");
    }
    let range = |k: usize| (normaliser.mean[k] - 3.0 * normaliser.std[k], normaliser.mean[k] + 3.0 * normaliser.std[k]);
    let ranges = [range(i), range(j)];
    let mut obs = Vec::with_capacity(SIDE * SIDE * od);
    for row in 0..SIDE {
        for col in 0..SIDE {
            let mut o = normaliser.mean.clone();
            o[i] = ranges[0].0 + (col as f64 + 0.5) / SIDE as f64 * (ranges[0].1 - ranges[0].0);
            o[j] = ranges[1].0 + (row as f64 + 0.5) / SIDE as f64 * (ranges[1].1 - ranges[1].0);
            obs.extend(o);
        }
    }
    let mut log_tau = vec![0.0; SIDE * SIDE];
    policy.log_tau(&obs, &mut log_tau);
    let values: Vec<f64> = log_tau.iter().map(|&l| rlflow_core::policy::horizon(l).ln() - tau0.ln()).collect();
    let limit = values.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(0.05);
    let (lo, hi) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    eprintln!(
        "τ*(G) over the plane: {:.3} to {:.3} (τ₀ = {tau0}; at the mean observation {:.3})",
        tau0 * lo.exp(),
        tau0 * hi.exp(),
        policy.tau(&normaliser.mean)
    );
    let names = component_names(*observable);
    let fig = TauMap {
        env: model.env.name,
        label: format!("gsurf (seed {}, episode {})", model.seed, model.episode),
        names: [names[i].clone(), names[j].clone()],
        ranges,
        values,
        tau0,
        limit,
    };
    render::save(&fig, &a.out, &format!("tau-map-{}", model.env.name.as_str().to_lowercase()))?;
    Ok(())
}

const PANEL: u32 = 640;
const BAR: u32 = 80;

impl Figure for TauMap {
    fn size(&self) -> (u32, u32) {
        (PANEL, PANEL + BAR + 40)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(&format!("{}: horizon τ*(G) of {}", self.env, self.label), (FONT, 20))?;
        let (panel, bar) = root.split_vertically(PANEL);
        let [(x0, x1), (y0, y1)] = self.ranges;
        let mut chart = ChartBuilder::on(&panel)
            .margin(14)
            .x_label_area_size(46)
            .y_label_area_size(58)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        render::raster(&mut chart, |x, y| {
            let col = (((x - x0) / (x1 - x0) * SIDE as f64) as usize).min(SIDE - 1);
            let row = (((y - y0) / (y1 - y0) * SIDE as f64) as usize).min(SIDE - 1);
            ColorMap::VORTICITY.diverging(self.values[row * SIDE + col], self.limit)
        })?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(self.names[0].as_str())
            .y_desc(self.names[1].as_str())
            .x_labels(6)
            .y_labels(6)
            .x_label_formatter(&render::tick)
            .y_label_formatter(&render::tick)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()?;
        render::color_bar(&bar, ColorMap::VORTICITY, self.limit, &format!("ln(τ*(G) / {})", self.tau0))?;
        Ok(())
    }
}
