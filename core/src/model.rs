//! Saved models: a trained policy as a self-describing, versioned JSON file.
//!
//! Format (`"format": "rlflow-model"`, `"version": 1`):
//!
//! ```text
//! {
//!   "format": "rlflow-model", "version": 1,
//!   "algo": "ppo" | "a2c" | "ql" | "gsurf" | "sac" | "td3",
//!   "env": { EnvConfig: name, speed, dt, decision_interval, decisions, observable, split, start },
//!   "seed": 0, "episode": 12345,            // training seed; episodes when the snapshot was taken
//!   "agent": {
//!     "kind": "actor",                      // A2C and PPO
//!     "normaliser": { "mean": [..], "std": [..] },   // per observation component
//!     "actor": { "sizes": [obs_dim, 40, 40, dim], "params": [..] }
//!   }
//!   // or, for the generalised surfer:
//!   "agent": { "kind": "surfer", "normaliser": {..}, "observable": "pair",
//!              "actor": { "sizes": [obs_dim, 40, 40, 1], "params": [..] } }
//!   // or, for Q-learning:
//!   "agent": { "kind": "table", "cuts": [[lo, hi], ..], "q": [..], "n_actions": 4 | 6 }
//! }
//! ```
//!
//! `params` is the actor's flat parameter vector ([`crate::nn::Mlp`]: per
//! layer the `out × in` row-major weights, then the biases); the actor maps a
//! normalised observation to the natural parameter `η` of its direction
//! distribution, and the saved policy swims along the mean direction `η/|η|`.
//! The surfer's network maps it to `μ`, the mean of its `log τ`, and the
//! saved policy surfs with `τ* = min(e^μ, 100)` and the `G` of the
//! unnormalised observation (`observable` says how it holds `G`).
//! `q` is the `3^obs_dim × n_actions` row-major Q-table; the state of an
//! observation is its tercile bins as base-3 digits, component 0 first, and
//! action `k` is `+e_{k/2}` for even `k`, `−e_{k/2}` for odd. Floats are
//! written so that they parse back to the same bits.

pub use crate::agent::Agent;
use crate::algo::Algo;
use crate::env::EnvConfig;
use crate::policy::Policy;

pub const FORMAT: &str = "rlflow-model";
pub const VERSION: u32 = 1;

/// A saved model: the agent and everything needed to run it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Model {
    pub format: String,
    pub version: u32,
    pub algo: Algo,
    pub env: EnvConfig,
    pub seed: u64,
    pub episode: u64,
    pub agent: Agent,
}

/// Why a model file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("not an rlflow model: {0}")]
    Parse(String),
    #[error("unsupported model {0:?} version {1} (expected {FORMAT:?} version {VERSION})")]
    Version(String, u32),
    #[error("invalid model: {0}")]
    Invalid(String),
}

impl Model {
    pub fn new(algo: Algo, env: EnvConfig, seed: u64, episode: u64, agent: Agent) -> Self {
        Self { format: FORMAT.into(), version: VERSION, algo, env, seed, episode, agent }
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("serialising a model")
    }

    /// Parse and validate a model file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ModelError> {
        let m: Model = serde_json::from_slice(bytes).map_err(|e| ModelError::Parse(e.to_string()))?;
        if m.format != FORMAT || m.version != VERSION {
            return Err(ModelError::Version(m.format, m.version));
        }
        m.validate()?;
        Ok(m)
    }

    fn validate(&self) -> Result<(), ModelError> {
        let bad = |s: String| ModelError::Invalid(s);
        self.env.validate().map_err(|e| bad(e.to_string()))?;
        let kind = match self.agent {
            Agent::Actor { .. } => "an actor",
            Agent::Surfer { .. } => "a surfing-horizon network",
            Agent::Table { .. } => "a table",
        };
        let want = match self.algo {
            Algo::Ql => "a table",
            Algo::Gsurf => "a surfing-horizon network",
            Algo::A2c | Algo::Ppo | Algo::Sac | Algo::Td3 => "an actor",
        };
        if kind != want {
            return Err(bad(format!("a {} model holds {want}, not {kind}", self.algo)));
        }
        if let Agent::Surfer { observable, .. } = self.agent {
            if observable != self.env.observable {
                return Err(bad(format!(
                    "the surfer reads {observable}; the environment observes {}",
                    self.env.observable
                )));
            }
        }
        self.agent.validate(self.env.obs_dim(), self.env.dim()).map_err(|e| bad(format!("{e} ({})", self.env.name)))
    }

    /// The deterministic policy of this model (mean direction; argmax Q).
    pub fn policy(&self) -> Box<dyn Policy> {
        self.agent.policy(self.env.dim())
    }
}

/// Load a model file and give its deterministic policy.
pub fn load_policy(bytes: &[u8]) -> Result<(Model, Box<dyn Policy>), ModelError> {
    let m = Model::from_bytes(bytes)?;
    let p = m.policy();
    Ok((m, p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, EnvName};
    use crate::nn::{LastLayerInit, Mlp, Workspace};
    use crate::normalise::Normaliser;
    use crate::rng;

    fn actor_model() -> Model {
        let mut r = rng::stream(1, 1);
        let actor = Mlp::new(&[3, 40, 40, 3], LastLayerInit::Glorot, &mut r);
        let normaliser = Normaliser { mean: vec![0.1, -0.2, 0.3], std: vec![1.0, 2.0, 0.5] };
        Model::new(Algo::Ppo, EnvConfig::preset(EnvName::Abc), 7, 100, Agent::Actor { normaliser, actor })
    }

    #[test]
    fn saved_models_round_trip_exactly_and_act_as_the_agent() {
        let m = actor_model();
        let back = Model::from_bytes(&m.to_bytes()).unwrap();
        assert_eq!(back, m);
        let p = back.policy();
        let obs = [0.3, -1.0, 2.0, 0.0, 0.5, -0.25];
        let mut batch = [0.0; 6];
        p.act_batch(&obs, 3, &mut batch, 3);
        // One by one, through the agent's parts, gives the same directions.
        let Agent::Actor { normaliser, actor } = &m.agent else { unreachable!() };
        for i in 0..2 {
            let mut x = obs[i * 3..i * 3 + 3].to_vec();
            normaliser.apply(&mut x);
            let eta = actor.forward(&x, 1, &mut Workspace::default()).to_vec();
            let n = crate::dist::norm(&eta);
            for j in 0..3 {
                assert!((batch[i * 3 + j] - eta[j] / n).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn a_surfer_model_round_trips_and_surfs_with_its_horizon() {
        let mut r = rng::stream(2, 2);
        let mut actor = Mlp::new(&[2, 40, 40, 1], LastLayerInit::Uniform(0.3), &mut r);
        *actor.params.last_mut().unwrap() = 2.0f64.ln();
        let normaliser = Normaliser { mean: vec![0.0, 0.1], std: vec![0.5, 0.4] };
        let env = EnvConfig::preset(EnvName::Tgv);
        let agent = Agent::Surfer { normaliser, actor, observable: env.observable };
        let m = Model::new(Algo::Gsurf, env.clone(), 1, 10, agent);
        let back = Model::from_bytes(&m.to_bytes()).unwrap();
        assert_eq!(back, m);
        let Agent::Surfer { normaliser, actor, observable } = &m.agent else { unreachable!() };
        let p = crate::agent::SurferPolicy {
            normaliser: normaliser.clone(),
            actor: actor.clone(),
            observable: *observable,
            dim: 2,
        };
        let obs = [0.3, -0.4, -0.2, 0.1];
        let mut batch = [0.0; 4];
        back.policy().act_batch(&obs, 2, &mut batch, 2);
        for i in 0..2 {
            let o = &obs[i * 2..i * 2 + 2];
            let tau = p.tau(o);
            assert!(tau > 0.5 && tau < 8.0, "τ = {tau}");
            let mut want = [0.0; 2];
            crate::policy::surfing_direction(tau, &observable.matrix(o, 2), 2, &mut want);
            assert!((batch[2 * i] - want[0]).abs() < 1e-12 && (batch[2 * i + 1] - want[1]).abs() < 1e-12);
        }
        // A surfer under another algorithm's name, or reading another observable, is refused.
        let mut w = m.clone();
        w.algo = Algo::Ppo;
        let e = Model::from_bytes(&w.to_bytes()).unwrap_err().to_string();
        assert!(e.contains("ppo model holds an actor, not a surfing-horizon network"), "{e}");
        let mut o = m.clone();
        o.env.observable = crate::env::Observable::Gradient;
        assert!(Model::from_bytes(&o.to_bytes()).is_err());
    }

    #[test]
    fn damaged_or_mismatched_models_are_refused() {
        let m = actor_model();
        assert!(matches!(Model::from_bytes(b"{}"), Err(ModelError::Parse(_))));
        let mut v = m.clone();
        v.version = 99;
        assert!(matches!(Model::from_bytes(&v.to_bytes()), Err(ModelError::Version(..))));
        let mut w = m.clone();
        w.env = EnvConfig::preset(EnvName::Tgv);
        let e = Model::from_bytes(&w.to_bytes()).unwrap_err().to_string();
        assert!(e.contains("dimension 3") && e.contains("dimension 2"), "{e}");
        let mut t = m.clone();
        if let Agent::Actor { actor, .. } = &mut t.agent {
            actor.params.pop();
        }
        assert!(matches!(Model::from_bytes(&t.to_bytes()), Err(ModelError::Invalid(_))));
        let q = Model::new(
            Algo::Ql,
            EnvConfig::preset(EnvName::Tgv),
            0,
            0,
            Agent::Table { cuts: vec![[0.0, 1.0]; 2], q: vec![0.0; 9 * 4], n_actions: 4 },
        );
        Model::from_bytes(&q.to_bytes()).unwrap();
        let mut bad = q.clone();
        bad.algo = Algo::Ppo;
        assert!(Model::from_bytes(&bad.to_bytes()).is_err());
    }
}
