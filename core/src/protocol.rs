//! Protocols: how many seeds, how many episodes and which best-agent rule
//! each (environment, algorithm) cell of Table 3 gets, and what that costs.
//!
//! - `quick`: 3 seeds at [`quick_episodes`], for a first look in minutes;
//! - `default`: 5 seeds at [`default_episodes`], the budgets at which PPO
//!   already reaches the paper's scores here;
//! - `paper`: the paper's own protocol — 10 seeds × 10⁶ episodes per cell,
//!   the best agent by periodic deterministic evaluation on training-split
//!   episodes ([`BestRule::EvalPeak`]), judged on 4000 deterministic episodes
//!   (TURB: on the test split).
//!
//! [`cpu_hours`] projects a plan's cost from the learners' throughput:
//! [`Rates`] measured on the host that asks (the CLI's calibration), and
//! the reference constants ([`decisions_per_cpu_second`]) where none was.

use std::fmt;
use std::str::FromStr;

use crate::algo::Algo;
use crate::env::{EnvName, PaperEnv};
use crate::spec::{default_episodes, quick_episodes, BestRule, SpecError, TrainSpec, Variant, DEFAULT_EVAL_EPISODES};

/// A named protocol.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    Quick,
    #[default]
    Default,
    Paper,
}

impl Protocol {
    pub const ALL: [Protocol; 3] = [Protocol::Quick, Protocol::Default, Protocol::Paper];

    pub fn as_str(self) -> &'static str {
        match self {
            Protocol::Quick => "quick",
            Protocol::Default => "default",
            Protocol::Paper => "paper",
        }
    }

    /// Seeds per cell (seeds `0..n`).
    pub fn seeds(self) -> u32 {
        match self {
            Protocol::Quick => 3,
            Protocol::Default => 5,
            Protocol::Paper => 10,
        }
    }

    /// Training episodes per seed of `(algo, env)`.
    pub fn episodes(self, algo: Algo, env: EnvName) -> u64 {
        match self {
            Protocol::Quick => quick_episodes(algo, env),
            Protocol::Default => default_episodes(algo, env),
            Protocol::Paper => PAPER_EPISODES,
        }
    }

    /// The best-agent rule of a run of `episodes` episodes: the moving
    /// average's peak for `quick` (no evaluation cost); for `default` and
    /// `paper` the paper's "highest performance at any point during
    /// training" by periodic deterministic evaluations — every 10,000
    /// episodes at the paper's budget, [`DEFAULT_EVALUATIONS`] times over a
    /// default budget — of [`BestRule::EVAL_EPISODES`] episodes each.
    pub fn best(self, episodes: u64) -> BestRule {
        match self {
            Protocol::Quick => BestRule::CurvePeak,
            Protocol::Default => {
                BestRule::EvalPeak { every: (episodes / DEFAULT_EVALUATIONS).max(1), episodes: BestRule::EVAL_EPISODES }
            }
            Protocol::Paper => BestRule::EvalPeak { every: BestRule::EVAL_EVERY, episodes: BestRule::EVAL_EPISODES },
        }
    }

    /// Episodes of the final deterministic evaluation of each best agent.
    pub fn eval_episodes(self) -> usize {
        DEFAULT_EVAL_EPISODES
    }

    /// Every cell of the paper's Table 3 learned columns under this
    /// protocol (SAC, not in the paper, is submitted on its own).
    pub fn grid(self) -> Vec<Cell> {
        let mut cells = Vec::new();
        for env in EnvName::PAPER {
            for algo in Algo::PAPER {
                cells.push(self.cell(algo, env, Variant::Paper));
            }
        }
        cells
    }

    /// One cell under this protocol.
    pub fn cell(self, algo: Algo, env: EnvName, variant: Variant) -> Cell {
        let episodes = self.episodes(algo, env);
        Cell { algo, env, variant, seeds: self.seeds(), episodes, best: self.best(episodes) }
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Protocol {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "quick" => Ok(Protocol::Quick),
            "default" => Ok(Protocol::Default),
            "paper" => Ok(Protocol::Paper),
            _ => Err(SpecError(format!("unknown protocol {s:?} (expected quick, default or paper)"))),
        }
    }
}

/// Periodic evaluations of a `default` protocol run (its best agent is the
/// best of them): 20, as the κ-rate and budget studies of docs/science.md
/// ran (ABC every 1,000 of 20,000 episodes, TGV every 5,000 of 10⁵).
pub const DEFAULT_EVALUATIONS: u64 = 20;

/// The paper's budget: 10⁶ episodes per seed.
pub const PAPER_EPISODES: u64 = 1_000_000;

/// One (environment, algorithm) cell of a plan: seeds `0..seeds` of the same spec.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cell {
    pub algo: Algo,
    pub env: EnvName,
    pub variant: Variant,
    pub seeds: u32,
    pub episodes: u64,
    pub best: BestRule,
}

impl Cell {
    /// The spec of seed `seed` of this cell.
    pub fn spec(&self, seed: u64) -> TrainSpec {
        TrainSpec {
            variant: self.variant,
            best: Some(self.best),
            ..TrainSpec::new(self.algo, self.env, seed, Some(self.episodes))
        }
    }

    /// Projected CPU-hours of all its seeds (training, periodic evaluations
    /// and the final evaluation) at `rates`.
    pub fn cpu_hours(&self, rates: &Rates) -> f64 {
        self.seeds as f64 * cpu_hours(&self.spec(0), DEFAULT_EVAL_EPISODES, rates)
    }
}

/// Decisions per CPU-second of one learner on its preset, training
/// (rollout and updates, one thread), and of the deterministic evaluator,
/// measured on the project machine on 2026-12-15 (BENCHMARKS.md, "Learners
/// on f32 networks", records the runs): PPO and A2C by `cargo bench -p
/// rlflow-core --bench learn_bench` (A2C: the lowest of its runs that day);
/// QL by timed `rlflow-cli train` runs less their start-up. QL and A2C move one agent,
/// so TGV's 100 flow substeps per decision cannot be spread over vector
/// lanes: there the environment, not the learner, sets the pace. The TGV
/// rows were measured again after TGV's sines became fused multiply-adds
/// and A2C's critic step moved into the substeps (machine quieter, load 1). SAC
/// by `cargo run --release -p rlflow-core --example sac_progress -- ENV N`
/// (TGV 300, ABC 300 episodes): its updates of 256-row minibatches (one per
/// ten decisions in TGV, one per decision in ABC) cost far more than the flow.
pub fn decisions_per_cpu_second(algo: Option<Algo>, env: EnvName) -> f64 {
    // Another environment takes the rates of the paper environment its
    // learners come from: an estimate, which a calibration on the host replaces.
    match (algo, env.learners()) {
        (Some(Algo::Ppo), PaperEnv::Tgv) => 235_000.0,
        (Some(Algo::Ppo), PaperEnv::Abc) => 112_000.0,
        (Some(Algo::Ppo), PaperEnv::Turb) => 188_000.0,
        // PPO's rates times the ratio of timed `rlflow-cli train ppo|gsurf
        // ENV --eval-episodes 1` runs less their start-up (user CPU, the two
        // side by side; TGV 20,000, ABC 3000, TURB 1500 episodes): the
        // surfing direction costs 7% in TGV, 9% in ABC, 3% in TURB.
        (Some(Algo::Gsurf), PaperEnv::Tgv) => 151_000.0,
        (Some(Algo::Gsurf), PaperEnv::Abc) => 103_000.0,
        (Some(Algo::Gsurf), PaperEnv::Turb) => 182_000.0,
        (Some(Algo::A2c), PaperEnv::Tgv) => 52_000.0,
        (Some(Algo::A2c), PaperEnv::Abc) => 84_000.0,
        (Some(Algo::A2c), PaperEnv::Turb) => 64_000.0,
        (Some(Algo::Ql), PaperEnv::Tgv) => 98_000.0,
        (Some(Algo::Ql), PaperEnv::Abc) => 476_000.0,
        (Some(Algo::Ql), PaperEnv::Turb) => 405_000.0,
        // TD3 is not measured apart: its preset makes SAC's updates (256-row
        // minibatches, one per ten decisions in TGV, one per decision
        // elsewhere; its actor only every second one), and those updates, not
        // the flow, set the pace, so it takes SAC's rates as an upper bound.
        (Some(Algo::Sac | Algo::Td3), PaperEnv::Tgv) => 10_500.0,
        (Some(Algo::Sac | Algo::Td3), PaperEnv::Abc) => 684.0,
        // Not measured (it needs the TURB record); the updates, one per
        // transition as in ABC, not the flow, set the pace: ABC's figure.
        (Some(Algo::Sac | Algo::Td3), PaperEnv::Turb) => 684.0,
        // The evaluator: the deterministic policy and the flow, no learning.
        (None, PaperEnv::Tgv) => 220_000.0,
        (None, PaperEnv::Abc) => 1_000_000.0,
        (None, PaperEnv::Turb) => 250_000.0,
    }
}

/// Throughput of one (algorithm, environment, variant) on its preset (no
/// overrides), in decisions per CPU-second, as a host measured it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CellRate {
    pub algo: Algo,
    pub env: EnvName,
    pub variant: Variant,
    /// Training: rollout and updates, one thread.
    pub train: f64,
    /// The deterministic evaluator with this learner's agent (all threads' CPU).
    pub eval: f64,
}

/// The throughput a projection uses: the cells measured on this host, and
/// the reference constants ([`decisions_per_cpu_second`]) for the others.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rates {
    pub cells: Vec<CellRate>,
}

impl Rates {
    /// No measurement: the reference constants everywhere.
    pub fn reference() -> Rates {
        Rates::default()
    }

    /// The measured rate of a cell, if there is one.
    pub fn measured(&self, algo: Algo, env: EnvName, variant: Variant) -> Option<&CellRate> {
        self.cells.iter().find(|c| (c.algo, c.env, c.variant) == (algo, env, variant))
    }

    /// Record (or replace) a cell's measurement.
    pub fn insert(&mut self, rate: CellRate) {
        self.cells.retain(|c| (c.algo, c.env, c.variant) != (rate.algo, rate.env, rate.variant));
        self.cells.push(rate);
    }

    /// Training and evaluation decisions per CPU-second for `spec`'s cell,
    /// measured here or the reference constants.
    pub fn of(&self, spec: &TrainSpec) -> (f64, f64) {
        if let Some(c) = self.measured(spec.algo, spec.env, spec.variant) {
            return (c.train, c.eval);
        }
        let train = match (spec.algo, spec.env, spec.variant) {
            // The authors' TURB PPO, 1000 environments × 100 steps (minibatches
            // of 20,000 rows, the agents' stencils spread over the record): the
            // difference of timed `rlflow-cli train ppo TURB --variant authors
            // --eval-episodes 1` runs of 2000 and 6000 episodes (24.7 s of user
            // CPU for 2·10⁶ decisions, 2026-12-15); the preset measured the same
            // way gives 198,000, the bench's 188,000.
            (Algo::Ppo, EnvName::Turb, Variant::Authors) => 81_000.0,
            _ => decisions_per_cpu_second(Some(spec.algo), spec.env),
        };
        (train, decisions_per_cpu_second(None, spec.env))
    }
}

/// Projected CPU-hours of one run of `spec` followed by an evaluation of
/// `eval_episodes` episodes: its decisions (with the spec's own decision
/// interval) over the throughput of its cell in `rates`, plus its periodic
/// evaluations. A spec that does not resolve costs nothing (it would be refused).
pub fn cpu_hours(spec: &TrainSpec, eval_episodes: usize, rates: &Rates) -> f64 {
    let Ok(r) = spec.resolve() else { return 0.0 };
    let decisions = r.env.decisions as f64;
    // A rate is per decision of the cell's preset (its variant, no
    // overrides; the reference constants: the paper's preset); a coarser
    // decision interval costs its extra substeps of flow on top.
    let base = if rates.measured(spec.algo, spec.env, spec.variant).is_some() {
        TrainSpec { variant: spec.variant, ..TrainSpec::new(spec.algo, spec.env, 0, None) }
            .resolve()
            .map(|b| b.env)
            .unwrap_or_else(|_| crate::env::EnvConfig::preset(spec.env))
    } else {
        crate::env::EnvConfig::preset(spec.env)
    };
    let substeps_ratio = r.env.substeps() as f64 * decisions / (base.substeps() as f64 * base.decisions as f64);
    let (learner, eval) = rates.of(spec);
    let train_s = r.budget as f64 * decisions / learner * substeps_ratio.max(1.0);
    let periodic = match r.best {
        BestRule::EvalPeak { every, episodes } => (r.budget / every) as f64 * episodes as f64,
        _ => 0.0,
    };
    let eval_s = (eval_episodes as f64 + periodic) * decisions / eval;
    (train_s + eval_s) / 3600.0
}

/// The whole plan's projected CPU-hours at `rates`.
pub fn plan_cpu_hours(cells: &[Cell], rates: &Rates) -> f64 {
    cells.iter().map(|c| c.cpu_hours(rates)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_protocol_is_ninety_runs_of_a_million_episodes() {
        let grid = Protocol::Paper.grid();
        assert_eq!(grid.len(), 9);
        assert!(grid.iter().all(|c| c.seeds == 10 && c.episodes == 1_000_000));
        assert_eq!(grid.iter().map(|c| c.seeds).sum::<u32>(), 90);
        assert!(grid.iter().all(|c| matches!(c.best, BestRule::EvalPeak { .. })));
        for c in &grid {
            c.spec(9).resolve().unwrap();
        }
    }

    #[test]
    fn protocols_parse_and_differ() {
        for p in Protocol::ALL {
            assert_eq!(p.as_str().parse::<Protocol>().unwrap(), p);
        }
        let e = "full".parse::<Protocol>().unwrap_err().to_string();
        assert!(e.contains("\"full\"") && e.contains("quick, default or paper"), "{e}");
        assert_eq!(Protocol::Quick.episodes(Algo::Ppo, EnvName::Tgv), quick_episodes(Algo::Ppo, EnvName::Tgv));
        assert_eq!(Protocol::Default.seeds(), 5);
    }

    #[test]
    fn cost_grows_with_the_budget_and_the_decisions() {
        let r = &Rates::reference();
        let base = TrainSpec::new(Algo::Ppo, EnvName::Tgv, 0, Some(1000));
        let double = TrainSpec::new(Algo::Ppo, EnvName::Tgv, 0, Some(2000));
        let (a, b) = (cpu_hours(&base, 0, r), cpu_hours(&double, 0, r));
        assert!(a > 0.0 && (b / a - 2.0).abs() < 1e-12, "{a} {b}");
        // A decision every 0.1 in TGV: ten times the decisions, the same flow.
        let fine = base.clone().with_overrides([("decision_interval", "0.1")]).unwrap();
        assert!((cpu_hours(&fine, 0, r) / a - 10.0).abs() < 1e-9);
        // Periodic evaluations cost on top.
        let ev = TrainSpec { best: Some(BestRule::EvalPeak { every: 100, episodes: 100 }), ..base.clone() };
        assert!(cpu_hours(&ev, 0, r) > a);
        assert!(plan_cpu_hours(&Protocol::Paper.grid(), r) > plan_cpu_hours(&Protocol::Quick.grid(), r));
    }

    #[test]
    fn a_measured_rate_replaces_the_reference_for_its_cell_only() {
        let reference = Rates::reference();
        let train = decisions_per_cpu_second(Some(Algo::Ppo), EnvName::Tgv);
        let eval = decisions_per_cpu_second(None, EnvName::Tgv);
        let mut half = Rates::reference();
        half.insert(CellRate {
            algo: Algo::Ppo,
            env: EnvName::Tgv,
            variant: Variant::Paper,
            train: train / 2.0,
            eval: eval / 2.0,
        });
        let spec = TrainSpec {
            best: Some(BestRule::EvalPeak { every: 100, episodes: 100 }),
            ..TrainSpec::new(Algo::Ppo, EnvName::Tgv, 0, Some(1000))
        };
        let (a, b) = (cpu_hours(&spec, 4000, &reference), cpu_hours(&spec, 4000, &half));
        assert!((b / a - 2.0).abs() < 1e-12, "{a} {b}");
        // Another cell, and the same cell of another variant, keep the constants.
        let abc = TrainSpec::new(Algo::Ppo, EnvName::Abc, 0, Some(1000));
        assert_eq!(cpu_hours(&abc, 0, &reference), cpu_hours(&abc, 0, &half));
        let authors = TrainSpec { variant: Variant::Authors, ..TrainSpec::new(Algo::Ql, EnvName::Tgv, 0, Some(1000)) };
        assert_eq!(cpu_hours(&authors, 0, &reference), cpu_hours(&authors, 0, &half));
        // A second measurement of a cell replaces the first.
        half.insert(CellRate { algo: Algo::Ppo, env: EnvName::Tgv, variant: Variant::Paper, train, eval });
        assert_eq!(half.cells.len(), 1);
        assert!((cpu_hours(&spec, 4000, &half) / a - 1.0).abs() < 1e-12);
    }
}
