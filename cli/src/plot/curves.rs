//! `plot curves`: learning curves in the paper's Fig. 4 grid (rows envs,
//! columns algorithms): one line per seed, their mean and a ±1 standard
//! deviation band across seeds, and the naive level.
//!
//! Input is the curves document of docs/contract.md
//! (`{"jobs":[{"job_id","seed","points":[{"episode","score"}]}]}`), either
//! fetched from a server for each experiment id (env and algorithm from the
//! experiment itself) or read from files (`--from`, env and algorithm from
//! the file's own `env`/`algo` fields or from `--env`/`--algo`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use rlflow_core::env::EnvName;
use serde::Deserialize;

use super::render::{self, ColorMap, Figure, OutArgs, FONT};
use crate::service::client::Client;
use crate::service::Conn;

#[derive(Debug, clap::Args)]
pub struct CurvesArgs {
    /// Experiment ids on the server (--server or RLFLOW_SERVER).
    pub experiments: Vec<String>,
    /// Curves JSON files instead of a server (repeatable), one experiment each.
    #[arg(long = "from", value_name = "FILE.json")]
    pub from: Vec<PathBuf>,
    /// Environment of --from files that do not say it.
    #[arg(long, value_parser = crate::args::env_name)]
    pub env: Option<EnvName>,
    /// Algorithm of --from files that do not say it (ql, a2c, ppo).
    #[arg(long)]
    pub algo: Option<String>,
    /// A results bundle (`rlflow-cli export --out DIR`, such as docs/results):
    /// every experiment in it, each job's curve as exported (checked against
    /// the manifest's sha256s).
    #[arg(long, value_name = "DIR")]
    pub bundle: Option<PathBuf>,
    #[command(flatten)]
    pub out: OutArgs,
}

/// The curves document of `GET /api/v1/experiments/{id}/curves`, optionally
/// with the experiment's env and algorithm beside its jobs.
#[derive(Debug, Deserialize)]
pub struct CurvesDoc {
    pub jobs: Vec<JobCurve>,
    #[serde(default)]
    pub env: Option<String>,
    #[serde(default)]
    pub algo: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct JobCurve {
    #[serde(default)]
    pub job_id: serde_json::Value,
    pub seed: u64,
    pub points: Vec<Point>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
pub struct Point {
    pub episode: f64,
    pub score: f64,
}

/// All the seeds of one (env, algorithm) cell.
#[derive(Debug, Default)]
struct Cell {
    jobs: Vec<JobCurve>,
}

pub fn run(a: CurvesArgs, conn: &Conn) -> Result<()> {
    if a.experiments.is_empty() && a.from.is_empty() && a.bundle.is_none() {
        bail!("nothing to plot: give experiment ids, --from FILE.json or --bundle DIR");
    }
    let mut cells: BTreeMap<(EnvName, AlgoKey), Cell> = BTreeMap::new();
    if let Some(dir) = &a.bundle {
        let m = crate::service::bundle::read(dir)?;
        for e in &m.experiments {
            let cell = cells.entry((e.spec.env, AlgoKey::new(&e.spec.algo.to_string()))).or_default();
            for j in &e.jobs {
                let text = std::fs::read_to_string(dir.join(&j.curve))
                    .with_context(|| format!("cannot read {}", dir.join(&j.curve).display()))?;
                let points = crate::service::bundle::read_curve_csv(&text)
                    .with_context(|| format!("curve {}", j.curve))?
                    .into_iter()
                    .filter_map(|p| p.score.map(|score| Point { episode: p.episode as f64, score }))
                    .collect();
                cell.jobs.push(JobCurve { job_id: serde_json::Value::from(e.dir.clone()), seed: j.seed, points });
            }
        }
    }
    for path in &a.from {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let doc: CurvesDoc =
            serde_json::from_str(&text).with_context(|| format!("{} is not a curves document", path.display()))?;
        let env = match (&doc.env, a.env) {
            (Some(e), _) => crate::args::env_name(e).map_err(anyhow::Error::msg)?,
            (None, Some(e)) => e,
            (None, None) => bail!("{} does not say its env: pass --env", path.display()),
        };
        let algo = match (&doc.algo, &a.algo) {
            (Some(x), _) | (None, Some(x)) => AlgoKey::new(x),
            (None, None) => bail!("{} does not say its algorithm: pass --algo", path.display()),
        };
        cells.entry((env, algo)).or_default().jobs.extend(doc.jobs);
    }
    if !a.experiments.is_empty() {
        let client = Client::new(conn)?;
        let fetched = crate::service::block_on(async {
            let mut out = Vec::new();
            for id in &a.experiments {
                let exp: rlflow_api::ExperimentView = client.get(&format!("/api/v1/experiments/{id}")).await?;
                let curves: rlflow_api::Curves = client.get(&format!("/api/v1/experiments/{id}/curves")).await?;
                out.push((exp, curves));
            }
            Ok(out)
        })?;
        for (exp, curves) in fetched {
            let jobs = curves.jobs.into_iter().map(|j| JobCurve {
                job_id: serde_json::Value::from(j.job_id),
                seed: j.seed,
                points: j
                    .points
                    .iter()
                    .filter_map(|p| p.score.map(|score| Point { episode: p.episode as f64, score }))
                    .collect(),
            });
            cells.entry((exp.env, AlgoKey::new(&exp.algo.to_string()))).or_default().jobs.extend(jobs);
        }
    }
    // Jobs that have not reported a point yet (queued, cancelled early) draw nothing.
    for cell in cells.values_mut() {
        cell.jobs.retain(|j| !j.points.is_empty());
    }
    cells.retain(|_, c| !c.jobs.is_empty());
    if cells.is_empty() {
        bail!("no learning-curve points in the given experiments yet");
    }
    for ((env, algo), cell) in &cells {
        let finals: Vec<String> = cell
            .jobs
            .iter()
            .filter_map(|j| j.points.last().map(|p| format!("job {} (seed {}): {:.3}", j.job_id, j.seed, p.score)))
            .collect();
        eprintln!("{env} {}: {} seeds, last scores {}", algo.name(), cell.jobs.len(), finals.join(", "));
    }
    let fig = CurvesFigure { cells };
    render::save(&fig, &a.out, "learning-curves")?;
    Ok(())
}

/// An algorithm name, ordered as the paper's columns: PPO, A2C, QL, then others.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct AlgoKey(u8, String);

impl AlgoKey {
    fn new(name: &str) -> Self {
        let lower = name.to_ascii_lowercase();
        let rank = match lower.as_str() {
            "ppo" => 0,
            "a2c" => 1,
            "ql" => 2,
            _ => 3,
        };
        AlgoKey(rank, lower)
    }

    fn name(&self) -> String {
        self.1.to_ascii_uppercase()
    }
}

/// The mean and standard deviation across seeds on a common episode grid:
/// each seed's curve linearly interpolated, over the episodes all seeds cover.
pub fn mean_band(jobs: &[JobCurve], n: usize) -> Vec<(f64, f64, f64)> {
    let curves: Vec<&[Point]> = jobs.iter().map(|j| j.points.as_slice()).filter(|p| !p.is_empty()).collect();
    if curves.is_empty() {
        return Vec::new();
    }
    let start = curves.iter().map(|c| c[0].episode).fold(f64::MIN, f64::max);
    let end = curves.iter().map(|c| c[c.len() - 1].episode).fold(f64::MAX, f64::min);
    if end < start {
        return Vec::new();
    }
    let n = if end > start { n.max(2) } else { 1 };
    (0..n)
        .map(|k| {
            let e = if n == 1 { start } else { start + (end - start) * k as f64 / (n - 1) as f64 };
            let ys: Vec<f64> = curves.iter().map(|c| interpolate(c, e)).collect();
            let mean = ys.iter().sum::<f64>() / ys.len() as f64;
            let sd = if ys.len() > 1 {
                (ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / (ys.len() - 1) as f64).sqrt()
            } else {
                0.0
            };
            (e, mean, sd)
        })
        .collect()
}

/// The curve's score at episode `e` (inside its range), linearly interpolated.
fn interpolate(c: &[Point], e: f64) -> f64 {
    let k = c.partition_point(|p| p.episode < e);
    if k == 0 {
        return c[0].score;
    }
    if k == c.len() {
        return c[c.len() - 1].score;
    }
    let (a, b) = (c[k - 1], c[k]);
    if b.episode == a.episode {
        b.score
    } else {
        a.score + (b.score - a.score) * (e - a.episode) / (b.episode - a.episode)
    }
}

/// `12000` as `12k`, `1500000` as `1.5M`.
fn episodes_label(v: f64) -> String {
    let a = v.abs();
    let (x, unit) = if a >= 1e6 {
        (v / 1e6, "M")
    } else if a >= 1e3 {
        (v / 1e3, "k")
    } else {
        (v, "")
    };
    let s = format!("{x:.1}");
    format!("{}{unit}", s.trim_end_matches(".0"))
}

struct CurvesFigure {
    cells: BTreeMap<(EnvName, AlgoKey), Cell>,
}

const CELL_W: u32 = 520;
const CELL_H: u32 = 360;
const TITLE: u32 = 44;

impl CurvesFigure {
    fn envs(&self) -> Vec<EnvName> {
        let mut v: Vec<EnvName> = self.cells.keys().map(|k| k.0).collect();
        v.dedup();
        v
    }

    fn algos(&self) -> Vec<AlgoKey> {
        let mut v: Vec<AlgoKey> = self.cells.keys().map(|k| k.1.clone()).collect();
        v.sort();
        v.dedup();
        v
    }

    /// The score range of a row (all its cells and the naive level), padded.
    fn row_range(&self, env: EnvName) -> (f64, f64) {
        let (mut lo, mut hi) = (1.0f64, 1.0f64);
        for ((e, _), c) in &self.cells {
            if *e == env {
                for p in c.jobs.iter().flat_map(|j| &j.points) {
                    if p.score.is_finite() {
                        lo = lo.min(p.score);
                        hi = hi.max(p.score);
                    }
                }
            }
        }
        let pad = 0.06 * (hi - lo).max(0.1);
        (lo - pad, hi + pad)
    }

    fn draw_cell<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        env: EnvName,
        algo: &AlgoKey,
        legend: bool,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let Some(cell) = self.cells.get(&(env, algo.clone())) else {
            area.draw(&Text::new(
                format!("{env} · {}: no data", algo.name()),
                (20, 30),
                (FONT, 16).into_font().color(&BLACK.mix(0.5)),
            ))?;
            return Ok(());
        };
        let x_max = cell.jobs.iter().flat_map(|j| j.points.last()).map(|p| p.episode).fold(1.0, f64::max);
        let (y_lo, y_hi) = self.row_range(env);
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{env} · {} ({} seeds)", algo.name(), cell.jobs.len()), (FONT, 19))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(58)
            .build_cartesian_2d(0.0..x_max, y_lo..y_hi)?;
        chart
            .configure_mesh()
            .light_line_style(BLACK.mix(0.05))
            .bold_line_style(BLACK.mix(0.1))
            .x_desc("episodes")
            .y_desc("Z/(vT)")
            .x_labels(5)
            .x_label_formatter(&|v| episodes_label(*v))
            .y_label_formatter(&render::tick)
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .draw()?;
        let band = mean_band(&cell.jobs, 300);
        let blue = RGBColor(20, 60, 160);
        if band.len() > 1 {
            let upper = band.iter().map(|&(e, m, s)| (e, m + s));
            let lower = band.iter().rev().map(|&(e, m, s)| (e, m - s));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    upper.chain(lower).collect::<Vec<_>>(),
                    blue.mix(0.18).filled(),
                )))?
                .label("mean ± 1 s.d. of seeds")
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 24, y + 5)], blue.mix(0.18).filled()));
        }
        let n = cell.jobs.len();
        for (k, job) in cell.jobs.iter().enumerate() {
            let color = ColorMap::SEQUENTIAL.at(0.85 * k as f64 / (n.max(2) - 1) as f64);
            let series = chart.draw_series(LineSeries::new(
                job.points.iter().map(|p| (p.episode, p.score)),
                ShapeStyle::from(&color.mix(0.55)).stroke_width(1),
            ))?;
            if k == 0 {
                series
                    .label("one seed")
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.mix(0.7).stroke_width(1)));
            }
        }
        if !band.is_empty() {
            chart
                .draw_series(LineSeries::new(
                    band.iter().map(|&(e, m, _)| (e, m)),
                    ShapeStyle::from(&blue).stroke_width(3),
                ))?
                .label("mean of seeds")
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], ShapeStyle::from(&blue).stroke_width(3))
                });
        }
        chart
            .draw_series(LineSeries::new([(0.0, 1.0), (x_max, 1.0)], ShapeStyle::from(&BLACK).stroke_width(2)))?
            .label("naive")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], ShapeStyle::from(&BLACK).stroke_width(2)));
        if legend {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.4))
                .label_font((FONT, 13))
                .draw()?;
        }
        Ok(())
    }
}

impl Figure for CurvesFigure {
    fn size(&self) -> (u32, u32) {
        (CELL_W * self.algos().len() as u32, CELL_H * self.envs().len() as u32 + TITLE)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled("Learning curves (moving average of Z/(vT))", (FONT, 24))?;
        let (envs, algos) = (self.envs(), self.algos());
        let areas = root.split_evenly((envs.len(), algos.len()));
        for (r, env) in envs.iter().enumerate() {
            for (c, algo) in algos.iter().enumerate() {
                self.draw_cell(&areas[r * algos.len() + c], *env, algo, r == 0 && c == 0)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(seed: u64, pts: &[(f64, f64)]) -> JobCurve {
        JobCurve {
            job_id: seed.into(),
            seed,
            points: pts.iter().map(|&(episode, score)| Point { episode, score }).collect(),
        }
    }

    #[test]
    fn mean_band_interpolates_on_the_common_range() {
        // Seed 0 is y = e/100 on [0, 100], seed 1 is y = 1 on [10, 200]:
        // the common range is [10, 100]; at e = 50 the mean is (0.5 + 1)/2.
        let jobs = [job(0, &[(0.0, 0.0), (100.0, 1.0)]), job(1, &[(10.0, 1.0), (200.0, 1.0)])];
        let band = mean_band(&jobs, 10);
        assert_eq!(band.len(), 10);
        assert_eq!((band[0].0, band[9].0), (10.0, 100.0));
        let at = |e: f64| band.iter().find(|p| (p.0 - e).abs() < 1e-9).copied().unwrap();
        let (_, m, s) = at(50.0);
        assert!((m - 0.75).abs() < 1e-12);
        assert!((s - (0.125f64).sqrt()).abs() < 1e-12, "sd {s}");
        let (_, m, s) = at(100.0);
        assert!((m - 1.0).abs() < 1e-12 && s.abs() < 1e-12);
    }

    #[test]
    fn columns_follow_the_paper_and_labels_are_short() {
        let mut v = [AlgoKey::new("QL"), AlgoKey::new("ppo"), AlgoKey::new("A2C")];
        v.sort();
        assert_eq!(v.iter().map(|a| a.name()).collect::<Vec<_>>(), ["PPO", "A2C", "QL"]);
        assert_eq!(episodes_label(12000.0), "12k");
        assert_eq!(episodes_label(1_500_000.0), "1.5M");
        assert_eq!(episodes_label(0.0), "0");
    }

    #[test]
    fn the_contract_curves_document_parses() {
        let doc: CurvesDoc = serde_json::from_str(
            r#"{"jobs":[{"job_id":7,"seed":2,"points":[{"episode":100,"score":1.1},{"episode":200,"score":1.3}]}]}"#,
        )
        .unwrap();
        assert_eq!((doc.jobs[0].seed, doc.jobs[0].points.len()), (2, 2));
        assert!(doc.env.is_none());
    }
}
