//! Table 3: per environment, the best agent of each algorithm over its seeds
//! and the analytic baselines, plus the robustness across seeds that the
//! paper's table leaves out.
//!
//! - `mean`, `ci95`: the best seed's deterministic evaluation (the paper's number).
//! - `iqm`, `iqm_ci95`: the interquartile mean of the per-seed scores with a
//!   95% stratified-bootstrap interval (rliable; Agarwal et al. 2021).
//! - `spread`: min / median / max / IQM of the per-seed scores (the
//!   robustness the paper reads in its §4.1).
//! - `variant`, `best_rule`, `episodes`: which runs made a learned cell. A
//!   table is built from one variant's experiments only: the paper's by
//!   default, the authors' with `?variant=authors`; it never mixes them.
//! - `normalized`: `(score − naive) / (surf − naive)`, so naive = 0 and surfing = 1.
//! - `aggregate`: per algorithm, the IQM of the normalised per-seed scores of
//!   all environments, bootstrapped within each environment (the strata).
//!
//! The baselines are computed by the server itself with the core's evaluator
//! on the test split, once, and cached in the database.

use std::path::PathBuf;
use std::sync::Arc;

use rlflow_api::{Aggregate, Cell, Row, Table};
use rlflow_core::algo::Algo;
use rlflow_core::env::{EnvConfig, EnvName, Environment, IfMissing, Split};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::policy::{baseline, BaselineName};
use rlflow_core::spec::Variant;
use rlflow_core::stats::{iqm, normalize, spread, stratified_bootstrap_iqm, BOOTSTRAP_RESAMPLES};

use crate::queue::{self, BaselineScore, Queue};

/// A learned cell from the succeeded runs of one experiment.
pub fn learned_cell(
    runs: &[queue::RunScore],
    variant: Variant,
    naive: Option<f64>,
    surf: Option<f64>,
    seed: u64,
) -> Cell {
    let Some(best) = runs.iter().max_by(|a, b| a.eval_mean.total_cmp(&b.eval_mean)) else {
        return Cell {
            seeds: Some(0),
            note: Some(format!("no succeeded run of the {variant} variant")),
            ..Cell::default()
        };
    };
    let scores: Vec<f64> = runs.iter().map(|r| r.eval_mean).collect();
    Cell {
        mean: Some(best.eval_mean),
        ci95: best.eval_ci95,
        seeds: Some(runs.len()),
        normalized: normalize(best.eval_mean, naive, surf),
        best_seed: Some(best.seed),
        job_id: Some(best.job_id),
        experiment_id: Some(best.experiment_id),
        variant: Some(variant),
        best_rule: Some(best.best),
        episodes: Some(best.episodes),
        iqm: Some(iqm(&scores)),
        iqm_ci95: stratified_bootstrap_iqm(std::slice::from_ref(&scores), BOOTSTRAP_RESAMPLES, seed),
        spread: spread(&scores),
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
            let mut config = EnvConfig::preset(env);
            config.set_split(Split::Test);
            // The server never generates the record: Table 3 must answer quickly.
            let environment =
                Environment::open(config, &data_dir, IfMissing::Fail, &mut |_| {}).map_err(|e| e.to_string())?;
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
            Err(why) => {
                // The log keeps the whole path; a public note does not name
                // where the server keeps its files.
                tracing::warn!(env = %env, policy = %key, error = %why, "baseline unavailable");
                let dir = self.data_dir.display().to_string();
                Ok(Err(why.replace(&dir, "the server's data directory")))
            }
        }
    }

    /// Table 3 of `variant`'s experiments (the baselines are the same for every variant).
    pub async fn table(&self, queue: &Queue, variant: Variant) -> Result<Table, queue::Error> {
        let mut rows = Vec::new();
        let mut strata: std::collections::BTreeMap<Algo, Vec<Vec<f64>>> = Default::default();
        for env in EnvName::ALL {
            // The paper's rows always; another environment's once it has runs.
            let mut runs_of = Vec::with_capacity(Algo::ALL.len());
            for algo in Algo::ALL {
                runs_of.push(queue.latest_scores(env, algo, variant).await?);
            }
            if !env.is_paper() && runs_of.iter().all(Vec::is_empty) {
                continue;
            }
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
            for (algo, runs) in Algo::ALL.into_iter().zip(&runs_of) {
                let normalized: Vec<f64> = runs.iter().filter_map(|r| normalize(r.eval_mean, n, s)).collect();
                // The aggregate is over the paper's environments, as the paper's is.
                if env.is_paper() {
                    strata.entry(algo).or_default().push(normalized);
                }
                learned.push(learned_cell(runs, variant, n, s, env as u64 * 10 + algo as u64));
            }
            let mut learned = learned.into_iter();
            rows.push(Row {
                env,
                ppo: learned.next().unwrap(),
                a2c: learned.next().unwrap(),
                ql: learned.next().unwrap(),
                gsurf: learned.next().unwrap(),
                sac: learned.next().unwrap(),
                td3: learned.next().unwrap(),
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
            variant,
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
            eval_ci95: Some(0.01),
            episodes: 500,
            best: rlflow_core::spec::BestRule::Final,
        };
        let runs = [run(0, 1.2), run(1, 1.6), run(2, 1.4), run(3, 1.3)];
        let c = learned_cell(&runs, Variant::Authors, Some(1.0), Some(1.5), 0);
        assert_eq!((c.mean, c.seeds, c.best_seed, c.job_id), (Some(1.6), Some(4), Some(1), Some(11)));
        assert!((c.iqm.unwrap() - 1.35).abs() < 1e-12);
        assert!((c.normalized.unwrap() - 1.2).abs() < 1e-12);
        assert_eq!(
            (c.variant, c.best_rule, c.episodes),
            (Some(Variant::Authors), Some(rlflow_core::spec::BestRule::Final), Some(500))
        );
        let sp = c.spread.unwrap();
        assert_eq!((sp.min, sp.max, sp.n), (1.2, 1.6, 4));
        assert!((sp.median - 1.35).abs() < 1e-12);
        let ci = c.iqm_ci95.unwrap();
        assert!(ci[0] <= c.iqm.unwrap() && c.iqm.unwrap() <= ci[1], "{ci:?}");
        let empty = learned_cell(&[], Variant::Paper, None, None, 0);
        assert_eq!(empty.seeds, Some(0));
        assert!(empty.note.unwrap().contains("paper"));
    }
}
