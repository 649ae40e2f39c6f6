//! The learners of the paper (and the generalised surfer of its §4.3), their
//! names and their typed, overridable configs.
//!
//! [`Algo`] names a learner; [`AlgoConfig::preset`] holds the paper's
//! hyperparameters (Table A2) for each (environment, algorithm);
//! [`AlgoConfig::set`] overrides one by name and refuses unknown keys and bad
//! values, naming the value and what is allowed. Every learner implements
//! [`Learner`], which is all that [`crate::train`] (the learning curve,
//! checkpoints, the best agent) knows of it.

pub mod a2c;
pub mod gae;
pub mod gsurf;
pub mod ppo;
pub mod ql;
pub mod sac;

pub use a2c::A2cConfig;
pub use gsurf::GsurfConfig;
pub use ppo::PpoConfig;
pub use ql::QlConfig;
pub use sac::SacConfig;

use std::fmt;
use std::str::FromStr;

use crate::agent::Agent;
use crate::env::{EnvName, Environment};

/// Hidden widths of the actor and the critic of A2C and PPO (paper, Table A1).
pub const ACTOR_HIDDEN: [usize; 2] = [40, 40];
pub const CRITIC_HIDDEN: [usize; 2] = [100, 100];
/// The critic's last layer is drawn in ±0.005 (paper, Table A1).
pub const CRITIC_LAST_INIT: f64 = 0.005;

/// The three learners of the paper, the generalised surfer (the paper's
/// §4.3) and SAC (not in the paper: its conclusion asks for off-policy
/// learners to be benchmarked).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Ql,
    A2c,
    Ppo,
    /// Surfing with a learnt horizon τ*(G) ([`gsurf`]).
    Gsurf,
    /// Soft actor–critic on directions ([`sac`]).
    Sac,
}

impl Algo {
    /// Every learner.
    pub const ALL: [Algo; 5] = [Algo::Ppo, Algo::A2c, Algo::Ql, Algo::Gsurf, Algo::Sac];
    /// The paper's learners: the learned columns of its Table 3, which the
    /// protocols' grids reproduce.
    pub const PAPER: [Algo; 3] = [Algo::Ppo, Algo::A2c, Algo::Ql];

    /// Whether training several seeds in lockstep ([`crate::lockstep`])
    /// is faster per seed than one by one. Measured on an AVX2 core
    /// (BENCHMARKS.md, "Seeds in lockstep"): QL 3.1–4.6× with ten seeds
    /// (its decisions are table lookups, its time the flow's); A2C 0.84–1.31×
    /// (its time is Adam's and the networks'), PPO 0.98× (its agents share a
    /// swarm already); SAC and generalised surfing, not measured, are
    /// counted with the networks' learners.
    pub fn lockstep_pays(self) -> bool {
        matches!(self, Algo::Ql)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Algo::Ql => "ql",
            Algo::A2c => "a2c",
            Algo::Ppo => "ppo",
            Algo::Gsurf => "gsurf",
            Algo::Sac => "sac",
        }
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Error for an unknown algorithm name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown algorithm {0:?} (expected ql, a2c, ppo, gsurf or sac)")]
pub struct UnknownAlgo(pub String);

impl FromStr for Algo {
    type Err = UnknownAlgo;
    fn from_str(s: &str) -> Result<Self, UnknownAlgo> {
        match s.to_ascii_lowercase().as_str() {
            "ql" => Ok(Algo::Ql),
            "a2c" => Ok(Algo::A2c),
            "ppo" => Ok(Algo::Ppo),
            "gsurf" => Ok(Algo::Gsurf),
            "sac" => Ok(Algo::Sac),
            _ => Err(UnknownAlgo(s.to_string())),
        }
    }
}

/// A learner, as the training loop drives it.
///
/// A learner draws only from its own seeded streams and updates in a fixed
/// order, so a run depends on its seed alone, and everything it needs to go
/// on is in [`Learner::save`], so a run resumed from it is bit-identical.
pub trait Learner: Send {
    /// One decision of every agent (and whatever update that completes);
    /// the scores of the episodes that ended are pushed onto `finished`.
    fn step(&mut self, finished: &mut Vec<f64>);
    /// Whether a checkpoint can be taken now (PPO: only between updates).
    fn at_boundary(&self) -> bool {
        true
    }
    /// The current policy, as a trained agent.
    fn agent(&self) -> Agent;
    /// The complete state of the learner, for a checkpoint.
    fn save(&self) -> serde_json::Value;
}

impl Learner for ql::QlLearner {
    fn step(&mut self, finished: &mut Vec<f64>) {
        ql::QlLearner::step(self, finished)
    }
    fn agent(&self) -> Agent {
        ql::QlLearner::agent(self)
    }
    fn save(&self) -> serde_json::Value {
        ql::QlLearner::save(self)
    }
}

impl Learner for a2c::A2cLearner {
    fn step(&mut self, finished: &mut Vec<f64>) {
        a2c::A2cLearner::step(self, finished)
    }
    fn agent(&self) -> Agent {
        a2c::A2cLearner::agent(self)
    }
    fn save(&self) -> serde_json::Value {
        a2c::A2cLearner::save(self)
    }
}

impl Learner for ppo::PpoLearner {
    fn step(&mut self, finished: &mut Vec<f64>) {
        ppo::PpoLearner::step(self, finished)
    }
    fn at_boundary(&self) -> bool {
        ppo::PpoLearner::at_boundary(self)
    }
    fn agent(&self) -> Agent {
        ppo::PpoLearner::agent(self)
    }
    fn save(&self) -> serde_json::Value {
        ppo::PpoLearner::save(self)
    }
}

impl Learner for sac::SacLearner {
    fn step(&mut self, finished: &mut Vec<f64>) {
        sac::SacLearner::step(self, finished)
    }
    fn agent(&self) -> Agent {
        sac::SacLearner::agent(self)
    }
    fn save(&self) -> serde_json::Value {
        sac::SacLearner::save(self)
    }
}

/// A learner's hyperparameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "algo", rename_all = "lowercase")]
pub enum AlgoConfig {
    Ql(QlConfig),
    A2c(A2cConfig),
    Ppo(PpoConfig),
    Gsurf(GsurfConfig),
    Sac(SacConfig),
}

impl AlgoConfig {
    /// The paper's preset for `algo` in `env` for a run of `budget`
    /// episodes: [`Self::preset`] with the hyperparameters that depend on
    /// the budget set by their rule (PPO's κ rate, `ppo::kappa_lr_for`).
    pub fn preset_for_budget(algo: Algo, env: EnvName, budget: u64) -> Self {
        match algo {
            Algo::Ppo => AlgoConfig::Ppo(PpoConfig::preset_for_budget(env, budget)),
            _ => Self::preset(algo, env),
        }
    }

    /// The paper's preset for `algo` in `env` (budget-dependent
    /// hyperparameters at their short-budget values; see
    /// [`Self::preset_for_budget`]).
    pub fn preset(algo: Algo, env: EnvName) -> Self {
        match algo {
            Algo::Ql => AlgoConfig::Ql(QlConfig::preset(env)),
            Algo::A2c => AlgoConfig::A2c(A2cConfig::preset(env)),
            Algo::Ppo => AlgoConfig::Ppo(PpoConfig::preset(env)),
            Algo::Gsurf => AlgoConfig::Gsurf(GsurfConfig::preset(env)),
            Algo::Sac => AlgoConfig::Sac(SacConfig::preset(env)),
        }
    }

    pub fn algo(&self) -> Algo {
        match self {
            AlgoConfig::Ql(_) => Algo::Ql,
            AlgoConfig::A2c(_) => Algo::A2c,
            AlgoConfig::Ppo(_) => Algo::Ppo,
            AlgoConfig::Gsurf(_) => Algo::Gsurf,
            AlgoConfig::Sac(_) => Algo::Sac,
        }
    }

    /// The hyperparameter names [`Self::set`] accepts.
    pub fn keys(&self) -> &'static [&'static str] {
        match self {
            AlgoConfig::Ql(_) => QlConfig::KEYS,
            AlgoConfig::A2c(_) => A2cConfig::KEYS,
            AlgoConfig::Ppo(_) => PpoConfig::KEYS,
            AlgoConfig::Gsurf(_) => GsurfConfig::KEYS,
            AlgoConfig::Sac(_) => SacConfig::KEYS,
        }
    }

    /// A new learner of this config for `env`, seeded by `seed`, planning
    /// for `budget` episodes (annealing schedules run over the budget).
    pub fn learner(&self, env: &Environment, seed: u64, budget: u64) -> Box<dyn Learner> {
        match self.clone() {
            AlgoConfig::Ql(c) => Box::new(ql::QlLearner::new(c, env, seed, budget)),
            AlgoConfig::A2c(c) => Box::new(a2c::A2cLearner::new(c, env, seed)),
            AlgoConfig::Ppo(c) => Box::new(ppo::PpoLearner::new(c, env, seed, budget)),
            AlgoConfig::Gsurf(c) => Box::new(gsurf::learner(&c, env, seed, budget)),
            AlgoConfig::Sac(c) => Box::new(sac::SacLearner::new(c, env, seed)),
        }
    }

    /// A learner of this config continued from its saved state.
    pub fn restore_learner(
        &self,
        env: &Environment,
        seed: u64,
        budget: u64,
        saved: serde_json::Value,
    ) -> Result<Box<dyn Learner>, String> {
        Ok(match self.clone() {
            AlgoConfig::Ql(c) => Box::new(ql::QlLearner::restore(c, env, seed, budget, saved)?),
            AlgoConfig::A2c(c) => Box::new(a2c::A2cLearner::restore(c, env, seed, saved)?),
            AlgoConfig::Ppo(c) => Box::new(ppo::PpoLearner::restore(c, env, seed, budget, saved)?),
            AlgoConfig::Gsurf(c) => Box::new(gsurf::restore(&c, env, seed, budget, saved)?),
            AlgoConfig::Sac(c) => Box::new(sac::SacLearner::restore(c, env, seed, saved)?),
        })
    }

    /// Check combinations of values that single keys cannot.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            AlgoConfig::Ppo(c) => c.validate(),
            AlgoConfig::Gsurf(c) => c.validate(),
            AlgoConfig::Sac(c) => c.validate(),
            _ => Ok(()),
        }
    }

    /// Override one hyperparameter by name.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), SetError> {
        match self {
            AlgoConfig::Ql(c) => c.set(key, value),
            AlgoConfig::A2c(c) => c.set(key, value),
            AlgoConfig::Ppo(c) => c.set(key, value),
            AlgoConfig::Gsurf(c) => c.set(key, value),
            AlgoConfig::Sac(c) => c.set(key, value),
        }
    }
}

/// Why an override was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetError {
    #[error("unknown key {0:?}")]
    UnknownKey(String),
    #[error("invalid value {value:?} for {key} (expected {expected})")]
    BadValue { key: String, value: String, expected: String },
}

/// Value parsers shared by the configs: each names what it expects.
pub(crate) mod parse {
    use super::SetError;

    /// Largest value of any real hyperparameter: far above every sensible
    /// one (the paper's largest is 1), low enough that no product overflows.
    pub const MAX_REAL: f64 = 1e6;

    fn bad(key: &str, value: &str, expected: &str) -> SetError {
        SetError::BadValue { key: key.into(), value: value.into(), expected: expected.into() }
    }

    /// A finite number in `[lo, hi]`.
    pub fn f64_in(key: &str, value: &str, lo: f64, hi: f64) -> Result<f64, SetError> {
        let expected = format!("a number in [{lo}, {hi}]");
        match value.trim().parse::<f64>() {
            Ok(x) if x.is_finite() && x >= lo && x <= hi => Ok(x),
            _ => Err(bad(key, value, &expected)),
        }
    }

    /// A number in `(0, MAX_REAL]` (`inf` allowed when `allow_inf`: "no limit").
    pub fn positive(key: &str, value: &str, allow_inf: bool) -> Result<f64, SetError> {
        let expected = if allow_inf {
            format!("a number in (0, {MAX_REAL}], or inf for no limit")
        } else {
            format!("a number in (0, {MAX_REAL}]")
        };
        match value.trim().parse::<f64>() {
            Ok(x) if x > 0.0 && (x <= MAX_REAL || (allow_inf && x == f64::INFINITY)) => Ok(x),
            _ => Err(bad(key, value, &expected)),
        }
    }

    /// A number in `[0, MAX_REAL]`.
    pub fn non_negative(key: &str, value: &str) -> Result<f64, SetError> {
        match value.trim().parse::<f64>() {
            Ok(x) if (0.0..=MAX_REAL).contains(&x) => Ok(x),
            _ => Err(bad(key, value, &format!("a number in [0, {MAX_REAL}]"))),
        }
    }

    /// An integer in `[lo, hi]`.
    pub fn usize_in(key: &str, value: &str, lo: usize, hi: usize) -> Result<usize, SetError> {
        match value.trim().parse::<usize>() {
            Ok(n) if n >= lo && n <= hi => Ok(n),
            _ => Err(bad(key, value, &format!("an integer in [{lo}, {hi}]"))),
        }
    }

    pub fn bool(key: &str, value: &str) -> Result<bool, SetError> {
        match value.trim().to_ascii_lowercase().as_str() {
            "true" | "1" | "yes" => Ok(true),
            "false" | "0" | "no" => Ok(false),
            _ => Err(bad(key, value, "true or false")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_round_trips_and_bad_values_are_named() {
        for algo in Algo::ALL {
            for env in EnvName::ALL {
                let preset = AlgoConfig::preset(algo, env);
                for key in preset.keys() {
                    let mut c = preset.clone();
                    let e = c.set(key, "banana").unwrap_err().to_string();
                    assert!(e.contains("banana") && e.contains(key) && e.contains("expected"), "{e}");
                }
                let mut c = preset.clone();
                assert_eq!(c.set("gama", "0.9"), Err(SetError::UnknownKey("gama".into())));
                c.set("gamma", "0.9").unwrap();
                assert_ne!(c, preset);
            }
        }
    }
}
