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
pub mod td3;

pub use a2c::{A2cConfig, A2cOverrides};
pub use gsurf::{GsurfConfig, GsurfOverrides};
pub use ppo::{PpoConfig, PpoOverrides};
pub use ql::{QlConfig, QlOverrides};
pub use rlflow_flow::params::{Bound, SetError};
pub use sac::{SacConfig, SacOverrides};
pub use td3::{Td3Config, Td3Overrides};

use std::fmt;
use std::str::FromStr;

use crate::agent::Agent;
use crate::env::{EnvName, Environment};

/// Hidden widths of the actor and the critic of A2C and PPO (paper, Table A1).
pub const ACTOR_HIDDEN: [usize; 2] = [40, 40];
pub const CRITIC_HIDDEN: [usize; 2] = [100, 100];
/// The critic's last layer is drawn in ±0.005 (paper, Table A1).
pub const CRITIC_LAST_INIT: f64 = 0.005;

/// Largest value of any real hyperparameter that is not a rate: far above
/// every sensible one (the paper's largest is 1), low enough that no
/// product overflows.
pub const MAX_REAL: f64 = 1e6;
/// Largest learning rate of any learner (the paper's largest is 10⁻³ for the
/// networks and 1 for Q-learning's tabular rate): above it no learner
/// converges, so a run is refused rather than left to diverge.
pub const MAX_LEARNING_RATE: f64 = 1.0;

/// The three learners of the paper, the generalised surfer (the paper's
/// §4.3), and SAC and TD3 (not in the paper: its conclusion asks for
/// off-policy learners to be benchmarked).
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
    /// Twin delayed deterministic policy gradient on directions ([`td3`]).
    Td3,
}

impl Algo {
    /// Every learner.
    pub const ALL: [Algo; 6] = [Algo::Ppo, Algo::A2c, Algo::Ql, Algo::Gsurf, Algo::Sac, Algo::Td3];
    /// The paper's learners: the learned columns of its Table 3, which the
    /// protocols' grids reproduce.
    pub const PAPER: [Algo; 3] = [Algo::Ppo, Algo::A2c, Algo::Ql];

    /// Whether training several seeds in lockstep ([`crate::lockstep`])
    /// is faster per seed than one by one. Measured on an AVX2 core
    /// (BENCHMARKS.md, "Seeds in lockstep"): QL 3.1–4.6× with ten seeds
    /// (its decisions are table lookups, its time the flow's); A2C 0.84–1.31×
    /// (its time is Adam's and the networks'), PPO 0.98× (its agents share a
    /// swarm already); SAC, TD3 and generalised surfing, not measured, are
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
            Algo::Td3 => "td3",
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
#[error("unknown algorithm {0:?} (expected ql, a2c, ppo, gsurf, sac or td3)")]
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
            "td3" => Ok(Algo::Td3),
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

impl Learner for td3::Td3Learner {
    fn step(&mut self, finished: &mut Vec<f64>) {
        td3::Td3Learner::step(self, finished)
    }
    fn agent(&self) -> Agent {
        td3::Td3Learner::agent(self)
    }
    fn save(&self) -> serde_json::Value {
        td3::Td3Learner::save(self)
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
    Td3(Td3Config),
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
            Algo::Td3 => AlgoConfig::Td3(Td3Config::preset(env)),
        }
    }

    pub fn algo(&self) -> Algo {
        match self {
            AlgoConfig::Ql(_) => Algo::Ql,
            AlgoConfig::A2c(_) => Algo::A2c,
            AlgoConfig::Ppo(_) => Algo::Ppo,
            AlgoConfig::Gsurf(_) => Algo::Gsurf,
            AlgoConfig::Sac(_) => Algo::Sac,
            AlgoConfig::Td3(_) => Algo::Td3,
        }
    }

    /// The hyperparameter names [`Self::set`] accepts.
    pub fn keys(&self) -> &'static [&'static str] {
        AlgoOverrides::keys(self.algo())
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
            AlgoConfig::Td3(c) => Box::new(td3::Td3Learner::new(c, env, seed)),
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
            AlgoConfig::Td3(c) => Box::new(td3::Td3Learner::restore(c, env, seed, saved)?),
        })
    }

    /// Check a whole config read back from storage or the wire (a resolved
    /// run, where no override was parsed): every overridable key's value
    /// within its bound, then [`Self::validate`]'s combinations.
    pub fn check_whole(&self) -> Result<(), String> {
        match self {
            AlgoConfig::Ql(c) => QlOverrides::check_config(c),
            AlgoConfig::A2c(c) => A2cOverrides::check_config(c),
            AlgoConfig::Ppo(c) => PpoOverrides::check_config(c),
            AlgoConfig::Gsurf(c) => GsurfOverrides::check_config(c),
            AlgoConfig::Sac(c) => SacOverrides::check_config(c),
            AlgoConfig::Td3(c) => Td3Overrides::check_config(c),
        }
        .map_err(|e| e.to_string())?;
        self.validate()
    }

    /// Check combinations of values that single keys cannot.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            AlgoConfig::Ppo(c) => c.validate(),
            AlgoConfig::Gsurf(c) => c.validate(),
            AlgoConfig::Sac(c) => c.validate(),
            AlgoConfig::Td3(c) => c.validate(),
            _ => Ok(()),
        }
    }

    /// Override one hyperparameter by name.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), SetError> {
        let mut o = AlgoOverrides::none(self.algo());
        o.set(key, value)?;
        o.apply_to(self);
        Ok(())
    }
}

/// Overrides of one learner's hyperparameters, typed: the partial of its
/// config (each learner's module declares its keys and bounds once).
#[derive(Debug, Clone, PartialEq)]
pub enum AlgoOverrides {
    Ql(QlOverrides),
    A2c(A2cOverrides),
    Ppo(PpoOverrides),
    Gsurf(GsurfOverrides),
    Sac(SacOverrides),
    Td3(Td3Overrides),
}

/// `$body` with `$o` bound to the partial of whichever learner `$self` is.
macro_rules! each {
    ($self:expr, $o:ident => $body:expr) => {
        match $self {
            AlgoOverrides::Ql($o) => $body,
            AlgoOverrides::A2c($o) => $body,
            AlgoOverrides::Ppo($o) => $body,
            AlgoOverrides::Gsurf($o) => $body,
            AlgoOverrides::Sac($o) => $body,
            AlgoOverrides::Td3($o) => $body,
        }
    };
}

impl AlgoOverrides {
    /// No override of `algo`'s preset.
    pub fn none(algo: Algo) -> Self {
        match algo {
            Algo::Ql => AlgoOverrides::Ql(Default::default()),
            Algo::A2c => AlgoOverrides::A2c(Default::default()),
            Algo::Ppo => AlgoOverrides::Ppo(Default::default()),
            Algo::Gsurf => AlgoOverrides::Gsurf(Default::default()),
            Algo::Sac => AlgoOverrides::Sac(Default::default()),
            Algo::Td3 => AlgoOverrides::Td3(Default::default()),
        }
    }

    pub fn algo(&self) -> Algo {
        match self {
            AlgoOverrides::Ql(_) => Algo::Ql,
            AlgoOverrides::A2c(_) => Algo::A2c,
            AlgoOverrides::Ppo(_) => Algo::Ppo,
            AlgoOverrides::Gsurf(_) => Algo::Gsurf,
            AlgoOverrides::Sac(_) => Algo::Sac,
            AlgoOverrides::Td3(_) => Algo::Td3,
        }
    }

    /// The keys `algo` accepts, in declaration order.
    pub fn keys(algo: Algo) -> &'static [&'static str] {
        match algo {
            Algo::Ql => QlOverrides::KEYS,
            Algo::A2c => A2cOverrides::KEYS,
            Algo::Ppo => PpoOverrides::KEYS,
            Algo::Gsurf => GsurfOverrides::KEYS,
            Algo::Sac => SacOverrides::KEYS,
            Algo::Td3 => Td3Overrides::KEYS,
        }
    }

    /// Every key of `algo` with its bound and doc (for the OpenAPI schema).
    pub fn bounds(algo: Algo) -> Vec<(&'static str, Bound, String)> {
        match algo {
            Algo::Ql => QlOverrides::bounds(),
            Algo::A2c => A2cOverrides::bounds(),
            Algo::Ppo => PpoOverrides::bounds(),
            Algo::Gsurf => GsurfOverrides::bounds(),
            Algo::Sac => SacOverrides::bounds(),
            Algo::Td3 => Td3Overrides::bounds(),
        }
    }

    /// Whether `key` names one of this learner's hyperparameters.
    pub fn has(&self, key: &str) -> bool {
        self.canonical(key).is_some()
    }

    /// The canonical name of `key` (`anneal` is Q-learning's two decays).
    pub fn canonical(&self, key: &str) -> Option<&'static str> {
        match (self, key) {
            (AlgoOverrides::Ql(_), "anneal") => Some("anneal"),
            (AlgoOverrides::Ql(_), k) => QlOverrides::key(k),
            (AlgoOverrides::A2c(_), k) => A2cOverrides::key(k),
            (AlgoOverrides::Ppo(_), k) => PpoOverrides::key(k),
            (AlgoOverrides::Gsurf(_), k) => GsurfOverrides::key(k),
            (AlgoOverrides::Sac(_), k) => SacOverrides::key(k),
            (AlgoOverrides::Td3(_), k) => Td3Overrides::key(k),
        }
    }

    /// Set `key` from `KEY=VALUE` text, checking its value. Q-learning's
    /// `anneal` sets both decays: linear (true) or constant (false).
    pub fn set(&mut self, key: &str, text: &str) -> Result<(), SetError> {
        if let (AlgoOverrides::Ql(o), "anneal") = (&mut *self, key) {
            let on: bool = rlflow_flow::params::parse_text(key, text, &Bound::Bool)?;
            o.set_anneal(on);
            return Ok(());
        }
        each!(self, o => o.set(key, text))
    }

    /// Set `key` from a JSON value, checking it.
    pub fn set_json(&mut self, key: &str, value: &serde_json::Value) -> Result<(), SetError> {
        if let (AlgoOverrides::Ql(o), "anneal") = (&mut *self, key) {
            let on: bool = rlflow_flow::params::parse_json(key, value, &Bound::Bool)?;
            o.set_anneal(on);
            return Ok(());
        }
        each!(self, o => o.set_json(key, value))
    }

    pub fn is_empty(&self) -> bool {
        each!(self, o => o.is_empty())
    }

    /// `over`'s set values over this one's (`over` of another learner has
    /// none of this one's keys, so nothing changes).
    pub fn merge(&mut self, over: &Self) {
        match (self, over) {
            (AlgoOverrides::Ql(a), AlgoOverrides::Ql(b)) => a.merge(b),
            (AlgoOverrides::A2c(a), AlgoOverrides::A2c(b)) => a.merge(b),
            (AlgoOverrides::Ppo(a), AlgoOverrides::Ppo(b)) => a.merge(b),
            (AlgoOverrides::Gsurf(a), AlgoOverrides::Gsurf(b)) => a.merge(b),
            (AlgoOverrides::Sac(a), AlgoOverrides::Sac(b)) => a.merge(b),
            (AlgoOverrides::Td3(a), AlgoOverrides::Td3(b)) => a.merge(b),
            _ => {}
        }
    }

    /// Write every set value into `c` (a config of the same learner; one of
    /// another learner is left alone).
    pub fn apply_to(&self, c: &mut AlgoConfig) {
        match (self, c) {
            (AlgoOverrides::Ql(o), AlgoConfig::Ql(c)) => o.apply_to(c),
            (AlgoOverrides::A2c(o), AlgoConfig::A2c(c)) => o.apply_to(c),
            (AlgoOverrides::Ppo(o), AlgoConfig::Ppo(c)) => o.apply_to(c),
            (AlgoOverrides::Gsurf(o), AlgoConfig::Gsurf(c)) => o.apply_to(c),
            (AlgoOverrides::Sac(o), AlgoConfig::Sac(c)) => o.apply_to(c),
            (AlgoOverrides::Td3(o), AlgoConfig::Td3(c)) => o.apply_to(c),
            _ => {}
        }
    }

    /// The set keys as `KEY=VALUE` text, in declaration order.
    pub fn pairs(&self) -> Vec<(&'static str, String)> {
        each!(self, o => o.pairs())
    }

    /// The set keys as a JSON object.
    pub fn to_json_map(&self) -> serde_json::Map<String, serde_json::Value> {
        each!(self, o => o.to_json_map())
    }
}

impl QlOverrides {
    /// `anneal`: both decays linear (true) or constant (false).
    pub fn set_anneal(&mut self, on: bool) {
        let d = if on { ql::Decay::Linear } else { ql::Decay::Constant };
        (self.epsilon_decay, self.lr_decay) = (Some(d), Some(d));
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

    /// A learner's keys are its config's fields: every key names a field
    /// (written back from the preset's own JSON, the config is unchanged),
    /// and every field but those a learner does not use is a key.
    #[test]
    fn the_keys_are_the_configs_fields() {
        for algo in Algo::ALL {
            let preset = AlgoConfig::preset_for_budget(algo, EnvName::Abc, 20_000);
            let json = match &preset {
                AlgoConfig::Ql(c) => serde_json::to_value(c),
                AlgoConfig::A2c(c) => serde_json::to_value(c),
                AlgoConfig::Ppo(c) => serde_json::to_value(c),
                AlgoConfig::Gsurf(c) => serde_json::to_value(c),
                AlgoConfig::Sac(c) => serde_json::to_value(c),
                AlgoConfig::Td3(c) => serde_json::to_value(c),
            }
            .unwrap();
            let fields: Vec<&str> = json.as_object().unwrap().keys().map(String::as_str).collect();
            let mut o = AlgoOverrides::none(algo);
            for key in AlgoOverrides::keys(algo) {
                let value = json.get(*key).unwrap_or_else(|| panic!("{algo}: key {key} is no field"));
                // serde_json writes an infinite limit as null.
                let value = if value.is_null() { &serde_json::json!("inf") } else { value };
                // A field at its preset value, and at another allowed value.
                o.set_json(key, value).unwrap_or_else(|e| panic!("{algo} {key}: {e}"));
            }
            let mut c = AlgoConfig::preset(algo, EnvName::Abc);
            o.apply_to(&mut c);
            assert_eq!(c, preset, "{algo}: writing the preset's values back changes nothing");
            // Gsurf does not use its PPO head's keys.
            let unused: &[&str] = if algo == Algo::Gsurf { &["head", "kappa_init", "kappa_lr"] } else { &[] };
            for f in fields {
                assert!(AlgoOverrides::keys(algo).contains(&f) || unused.contains(&f), "{algo}: field {f} has no key");
            }
        }
    }
}
