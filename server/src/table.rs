//! Table 3: per environment, the best agent of each algorithm over its seeds
//! and the analytic baselines, plus the robustness across seeds that the
//! paper's table leaves out.
//!
//! - `mean`, `ci95`: the best seed's deterministic evaluation (the paper's number).
//! - `iqm`, `iqm_ci95`: the interquartile mean of the per-seed scores with a
//!   95% stratified-bootstrap interval (rliable; Agarwal et al. 2021).
//! - `normalized`: `(score − naive) / (surf − naive)`, so naive = 0 and surfing = 1.
//! - `aggregate`: per algorithm, the IQM of the normalised per-seed scores of
//!   all environments, bootstrapped within each environment (the strata).
//!
//! The baselines are computed by the server itself with the core's evaluator
//! on the test split, once, and cached in the database.

use std::path::PathBuf;
use std::sync::Arc;

use rlflow_core::algo::Algo;
use rlflow_core::env::{EnvName, Split};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::policy::{baseline, BaselineName};
use rlflow_core::stats::{iqm, normalize, stratified_bootstrap_iqm};
use serde::Serialize;

use rlflow_worker::envs::IfMissing;

use crate::queue::{self, BaselineScore, Queue};

/// Bootstrap resamples for the IQM intervals.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// The columns of Table 3, in order.
pub const COLUMNS: [&str; 6] = ["ppo", "a2c", "ql", "surf", "surf-discrete", "naive"];

/// One cell. Missing results have `mean: null` and `seeds: 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Cell {
    pub mean: Option<f64>,
    pub ci95: Option<f64>,
    /// Succeeded seeds behind a learned cell; `null` for a baseline.
    pub seeds: Option<usize>,
    pub normalized: Option<f64>,
    /// Learned cells: the seed and job of the best agent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub best_seed: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub job_id: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub experiment_id: Option<i64>,
    /// Learned cells: the robustness across seeds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iqm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iqm_ci95: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scores: Option<Vec<f64>>,
    /// Baselines: the surfing parameter used (τ*).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tau: Option<f64>,
    /// Why a cell is empty.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// One environment's row: `env` and a cell per column.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub env: String,
    pub ppo: Cell,
    pub a2c: Cell,
    pub ql: Cell,
    pub surf: Cell,
    #[serde(rename = "surf-discrete")]
    pub surf_discrete: Cell,
    pub naive: Cell,
}

impl Row {
    pub fn cell(&self, column: &str) -> &Cell {
        match column {
            "ppo" => &self.ppo,
            "a2c" => &self.a2c,
            "ql" => &self.ql,
            "surf" => &self.surf,
            "surf-discrete" => &self.surf_discrete,
            "naive" => &self.naive,
            _ => panic!("no column {column}"),
        }
    }
}

/// IQM of normalised scores over every environment, per algorithm.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Aggregate {
    pub iqm_normalized: Option<f64>,
    pub ci95: Option<[f64; 2]>,
    pub runs: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    pub rows: Vec<Row>,
    pub aggregate: std::collections::BTreeMap<String, Aggregate>,
    pub baseline_episodes: u64,
    pub bootstrap_resamples: usize,
}

/// A learned cell from the succeeded runs of one experiment.
pub fn learned_cell(runs: &[queue::RunScore], naive: Option<f64>, surf: Option<f64>, seed: u64) -> Cell {
    let Some(best) = runs.iter().max_by(|a, b| a.eval_mean.total_cmp(&b.eval_mean)) else {
        return Cell { seeds: Some(0), note: Some("no succeeded run".into()), ..Cell::default() };
    };
    let scores: Vec<f64> = runs.iter().map(|r| r.eval_mean).collect();
    Cell {
        mean: Some(best.eval_mean),
        ci95: best.eval_ci95.is_finite().then_some(best.eval_ci95),
        seeds: Some(runs.len()),
        normalized: normalize(best.eval_mean, naive, surf),
        best_seed: Some(best.seed),
        job_id: Some(best.job_id),
        experiment_id: Some(best.experiment_id),
        iqm: Some(iqm(&scores)),
        iqm_ci95: stratified_bootstrap_iqm(std::slice::from_ref(&scores), BOOTSTRAP_RESAMPLES, seed),
        scores: Some(scores),
        ..Cell::default()
    }
}

/// Builds tables; computes and caches the baselines.
#[derive(Debug, Clone)]
pub struct Tables {
    pub baseline_episodes: u64,
    pub data_dir: PathBuf,
    /// One baseline computation at a time.
    lock: Arc<tokio::sync::Mutex<()>>,
}

const BASELINE_SEED: u64 = 0;

impl Tables {
    pub fn new(baseline_episodes: u64, data_dir: PathBuf) -> Self {
        Self { baseline_episodes, data_dir, lock: Arc::new(tokio::sync::Mutex::new(())) }
    }

    /// The cached baseline, computing it (on a blocking thread) if needed.
    /// `Ok(Err(why))` when the environment cannot be built (TURB without its dataset).
    pub async fn baseline(
        &self,
        queue: &Queue,
        env: EnvName,
        name: BaselineName,
    ) -> Result<Result<BaselineScore, String>, queue::Error> {
        let key = name.to_string();
        if let Some(b) = queue.baseline(env, &key, self.baseline_episodes, BASELINE_SEED).await? {
            return Ok(Ok(b));
        }
        let _guard = self.lock.lock().await;
        if let Some(b) = queue.baseline(env, &key, self.baseline_episodes, BASELINE_SEED).await? {
            return Ok(Ok(b));
        }
        let episodes = self.baseline_episodes as usize;
        let data_dir = self.data_dir.clone();
        let computed = tokio::task::spawn_blocking(move || -> Result<BaselineScore, String> {
            let environment = rlflow_worker::envs::environment(env, Split::Test, Some(&data_dir), IfMissing::Fail)?;
            let tau = env.tau_star();
            let policy = baseline(name, tau, environment.config.observable, environment.config.dim())
                .map_err(|e| e.to_string())?;
            let r = evaluate(
                &environment,
                policy.as_ref(),
                &EvalConfig { episodes, seed: BASELINE_SEED, ..EvalConfig::default() },
            );
            Ok(BaselineScore { mean: r.mean, ci95: r.ci95, tau: (name != BaselineName::Naive).then_some(tau) })
        })
        .await
        .map_err(|e| format!("baseline computation panicked: {e}"));
        match computed.and_then(|r| r) {
            Ok(b) => {
                tracing::info!(env = %env, policy = %key, mean = b.mean, ci95 = b.ci95, "baseline computed");
                queue.store_baseline(env, &key, self.baseline_episodes, BASELINE_SEED, &b).await?;
                Ok(Ok(b))
            }
            Err(why) => Ok(Err(why)),
        }
    }

    pub async fn table(&self, queue: &Queue) -> Result<Table, queue::Error> {
        let mut rows = Vec::new();
        let mut strata: std::collections::BTreeMap<Algo, Vec<Vec<f64>>> = Default::default();
        for env in EnvName::ALL {
            let base = |b: Result<BaselineScore, String>| match b {
                Ok(b) => Cell { mean: Some(b.mean), ci95: Some(b.ci95), tau: b.tau, ..Cell::default() },
                Err(why) => Cell { note: Some(why), ..Cell::default() },
            };
            let naive = base(self.baseline(queue, env, BaselineName::Naive).await?);
            let surf = base(self.baseline(queue, env, BaselineName::Surf).await?);
            let surf_discrete = base(self.baseline(queue, env, BaselineName::SurfDiscrete).await?);
            let (n, s) = (naive.mean, surf.mean);
            let with_norm = |mut c: Cell| {
                c.normalized = c.mean.and_then(|m| normalize(m, n, s));
                c
            };
            let mut learned = Vec::new();
            for algo in [Algo::Ppo, Algo::A2c, Algo::Ql] {
                let runs = queue.latest_scores(env, algo).await?;
                let normalized: Vec<f64> = runs.iter().filter_map(|r| normalize(r.eval_mean, n, s)).collect();
                strata.entry(algo).or_default().push(normalized);
                learned.push(learned_cell(&runs, n, s, env as u64 * 10 + algo as u64));
            }
            let mut learned = learned.into_iter();
            rows.push(Row {
                env: env.to_string(),
                ppo: learned.next().unwrap(),
                a2c: learned.next().unwrap(),
                ql: learned.next().unwrap(),
                surf: with_norm(surf),
                surf_discrete: with_norm(surf_discrete),
                naive: with_norm(naive),
            });
        }
        let aggregate = strata
            .into_iter()
            .map(|(algo, strata)| {
                let pooled: Vec<f64> = strata.iter().flatten().copied().collect();
                let a = if pooled.is_empty() {
                    Aggregate::default()
                } else {
                    Aggregate {
                        iqm_normalized: Some(iqm(&pooled)),
                        ci95: stratified_bootstrap_iqm(&strata, BOOTSTRAP_RESAMPLES, algo as u64),
                        runs: pooled.len(),
                    }
                };
                (algo.to_string(), a)
            })
            .collect();
        Ok(Table {
            rows,
            aggregate,
            baseline_episodes: self.baseline_episodes,
            bootstrap_resamples: BOOTSTRAP_RESAMPLES,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learned_cell_takes_the_best_seed() {
        let run = |seed, m| queue::RunScore {
            experiment_id: 1,
            job_id: seed as i64 + 10,
            seed,
            eval_mean: m,
            eval_ci95: 0.01,
        };
        let c = learned_cell(&[run(0, 1.2), run(1, 1.6), run(2, 1.4)], Some(1.0), Some(1.5), 0);
        assert_eq!((c.mean, c.seeds, c.best_seed, c.job_id), (Some(1.6), Some(3), Some(1), Some(11)));
        assert!((c.iqm.unwrap() - 1.4).abs() < 1e-12);
        assert!((c.normalized.unwrap() - 1.2).abs() < 1e-12);
        assert_eq!(learned_cell(&[], None, None, 0).seeds, Some(0));
    }
}
