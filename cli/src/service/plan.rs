//! What a `submit` or `reproduce` would run, without running it
//! (`--dry-run`): every job with its budget and rule, and the projected
//! CPU-hours from the learners' throughput on this host (`calibrate`), or
//! from the reference constants (`core::protocol`) where it was not measured.

use std::path::Path;

use anyhow::{Context, Result};
use rlflow_api::SubmitRequest;
use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use rlflow_core::protocol::{cpu_hours, Protocol, Rates};
use rlflow_core::spec::{BestRule, TrainOptions, TrainSpec, Variant};
use serde::Serialize;

use super::calibrate::{calibrate, CellKey};

/// What `rates` says of the reference constants.
const REFERENCE: &str =
    "the reference constants (rlflow_core::protocol::decisions_per_cpu_second, measured on one AVX-512 host)";

/// One planned run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannedJob {
    pub env: EnvName,
    pub algo: Algo,
    /// The sweep configuration (0 without a sweep).
    pub config: usize,
    pub seed: u64,
    pub episodes: u64,
    pub variant: Variant,
    pub best: BestRule,
}

/// One planned experiment (a cell: its seeds share everything else).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannedExperiment {
    pub env: EnvName,
    pub algo: Algo,
    pub variant: Variant,
    /// Sweep configurations (1 without a sweep), each run over `seeds`.
    pub configs: usize,
    pub seeds: u32,
    pub episodes: u64,
    pub best: BestRule,
    pub eval_episodes: usize,
    /// Projected CPU-hours of all its seeds.
    pub cpu_hours: f64,
    /// Whose throughput: `measured` on this host, or `reference` (the constants).
    pub rates: &'static str,
    /// The rates behind `cpu_hours`, decisions per CPU-second: training
    /// (one thread) and the deterministic evaluator.
    pub train_decisions_per_cpu_s: f64,
    pub eval_decisions_per_cpu_s: f64,
}

/// The whole plan (`--dry-run --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plan {
    pub protocol: Option<Protocol>,
    pub experiments: Vec<PlannedExperiment>,
    pub jobs: Vec<PlannedJob>,
    /// Projected CPU-hours of every job: training, periodic evaluations, final evaluation.
    pub cpu_hours: f64,
    /// Where the throughput behind `cpu_hours` was measured, in words: on
    /// this host (the calibration and its cache file), or the constants of
    /// `rlflow_core::protocol::decisions_per_cpu_second` (one AVX-512 host).
    pub rates: String,
    /// This machine (`cpu`, `simd`).
    pub host: serde_json::Value,
}

impl Plan {
    /// The (algorithm, environment, variant) cells of `requests`, each
    /// checked as the server would (with its default options).
    pub fn cells(requests: &[SubmitRequest]) -> Result<Vec<CellKey>> {
        let mut cells = Vec::new();
        for r in requests {
            let sub = r.validate(&TrainOptions::default()).with_context(|| format!("{} {}", r.algo, r.env))?;
            let key = (sub.spec.algo, sub.spec.env, sub.spec.variant);
            if !cells.contains(&key) {
                cells.push(key);
            }
        }
        Ok(cells)
    }

    /// `requests`' plan at the reference rates (no measurement).
    pub fn new(protocol: Option<Protocol>, requests: &[SubmitRequest]) -> Result<Plan> {
        Plan::at(protocol, requests, &Rates::reference(), REFERENCE.to_string())
    }

    /// `requests`' plan projected from this host's rates (calibrated, or
    /// read from the cache in `data_dir`), or from the reference constants
    /// with `reference`.
    pub fn projected(
        protocol: Option<Protocol>,
        requests: &[SubmitRequest],
        data_dir: &Path,
        reference: bool,
    ) -> Result<Plan> {
        if reference {
            return Plan::new(protocol, requests);
        }
        let cal = calibrate(data_dir, &Plan::cells(requests)?)?;
        let mut words =
            format!("measured on this host ({}, {}), cached in {}", cal.host.cpu, cal.host.simd, cal.path.display());
        for ((algo, env, variant), why) in &cal.unmeasured {
            words.push_str(&format!("; {algo} {env} ({variant}) at the reference constants: {why}"));
        }
        let cells = Plan::cells(requests)?;
        let mut lockstep: Vec<String> =
            cells.iter().filter(|c| c.0.lockstep_pays()).map(|c| c.0.as_str().to_string()).collect();
        lockstep.sort();
        lockstep.dedup();
        if !lockstep.is_empty() {
            words.push_str(&format!(
                "; {} measured with {} seeds in lockstep, as workers train them by default",
                lockstep.join(", "),
                rlflow_core::spec::DEFAULT_LOCKSTEP_SEEDS
            ));
        }
        Plan::at(protocol, requests, &cal.rates, words)
    }

    /// Check `requests` as the server would (with its default options) and
    /// list their jobs, projected at `rates`.
    fn at(protocol: Option<Protocol>, requests: &[SubmitRequest], rates: &Rates, words: String) -> Result<Plan> {
        let mut plan = Plan {
            protocol,
            experiments: Vec::new(),
            jobs: Vec::new(),
            cpu_hours: 0.0,
            rates: words,
            host: rlflow_api::host::host_json(),
        };
        for r in requests {
            let sub = r.validate(&TrainOptions::default()).with_context(|| format!("{} {}", r.algo, r.env))?;
            let spec = &sub.spec;
            let eval_episodes = spec.options.eval_episodes;
            let mut hours = 0.0;
            for config in 0..spec.n_configs() {
                for seed in 0..spec.seeds as u64 {
                    hours += cpu_hours(&spec.train_spec(config, seed), eval_episodes, rates);
                    plan.jobs.push(PlannedJob {
                        env: spec.env,
                        algo: spec.algo,
                        config,
                        seed,
                        episodes: sub.budget,
                        variant: spec.variant,
                        best: sub.best,
                    });
                }
            }
            plan.cpu_hours += hours;
            let base = TrainSpec { variant: spec.variant, ..TrainSpec::new(spec.algo, spec.env, 0, None) };
            let (train, eval) = rates.of(&base);
            let measured =
                if rates.measured(spec.algo, spec.env, spec.variant).is_some() { "measured" } else { "reference" };
            plan.experiments.push(PlannedExperiment {
                env: spec.env,
                algo: spec.algo,
                variant: spec.variant,
                configs: spec.n_configs(),
                seeds: spec.seeds,
                episodes: sub.budget,
                best: sub.best,
                eval_episodes,
                cpu_hours: hours,
                rates: measured,
                train_decisions_per_cpu_s: train,
                eval_decisions_per_cpu_s: eval,
            });
        }
        Ok(plan)
    }

    /// Print it: one JSON document, or a line per experiment.
    pub fn print(&self, json: bool) -> Result<()> {
        if json {
            println!("{}", serde_json::to_string(self)?);
            return Ok(());
        }
        for e in &self.experiments {
            let configs = if e.configs > 1 { format!("{} configurations × ", e.configs) } else { String::new() };
            println!(
                "{} {} ({} variant): {configs}{} seeds × {} episodes, best agent by {}, evaluated on {} episodes — {:.2} CPU-hours ({} rates: {:.0} training, {:.0} evaluation decisions per CPU-second)",
                e.algo,
                e.env,
                e.variant,
                e.seeds,
                e.episodes,
                e.best,
                e.eval_episodes,
                e.cpu_hours,
                e.rates,
                e.train_decisions_per_cpu_s,
                e.eval_decisions_per_cpu_s
            );
        }
        println!("{} jobs, {:.1} CPU-hours projected (nothing submitted)", self.jobs.len(), self.cpu_hours);
        println!("rates: {}", self.rates);
        Ok(())
    }
}

/// The submissions of `protocol`'s grid of `variant` (the authors' variant
/// exists for some cells only); `seeds` replaces the protocol's count.
pub fn grid(protocol: Protocol, variant: Variant, seeds: Option<u32>, best: Option<BestRule>) -> Vec<SubmitRequest> {
    protocol
        .grid()
        .into_iter()
        .filter(|c| variant.overrides(c.algo, c.env).is_ok())
        .map(|c| {
            let mut r = SubmitRequest::new(c.algo, c.env, seeds.unwrap_or(c.seeds));
            r.episodes = Some(c.episodes as i64);
            r.variant = Some(variant);
            // The protocol's rule is the paper's; the authors' variant keeps its own.
            r.best = best.or((variant == Variant::Paper).then_some(c.best));
            r.eval_episodes = Some(protocol.eval_episodes() as i64);
            r
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_protocol_plans_ninety_jobs_of_a_million_episodes() {
        let plan = Plan::new(Some(Protocol::Paper), &grid(Protocol::Paper, Variant::Paper, None, None)).unwrap();
        assert_eq!(plan.jobs.len(), 90);
        assert!(plan.jobs.iter().all(|j| j.episodes == 1_000_000 && matches!(j.best, BestRule::EvalPeak { .. })));
        assert_eq!(plan.experiments.len(), 9);
        let sum: f64 = plan.experiments.iter().map(|e| e.cpu_hours).sum();
        assert!(plan.cpu_hours > 1.0 && (plan.cpu_hours - sum).abs() < 1e-9, "{}", plan.cpu_hours);
        let doc = serde_json::to_value(&plan).unwrap();
        let job = &doc["jobs"][0];
        for key in ["env", "algo", "seed", "episodes", "variant", "best"] {
            assert!(!job[key].is_null(), "{key} in {job}");
        }
    }

    #[test]
    fn the_authors_grid_has_only_their_cells_and_their_rules() {
        let reqs = grid(Protocol::Quick, Variant::Authors, Some(2), None);
        let cells: Vec<(Algo, EnvName)> = reqs.iter().map(|r| (r.algo, r.env)).collect();
        assert_eq!(cells.len(), 5, "{cells:?}");
        let plan = Plan::new(Some(Protocol::Quick), &reqs).unwrap();
        let ppo_turb = plan.experiments.iter().find(|e| (e.algo, e.env) == (Algo::Ppo, EnvName::Turb)).unwrap();
        assert_eq!((ppo_turb.best, ppo_turb.seeds), (BestRule::Final, 2));
    }
}
