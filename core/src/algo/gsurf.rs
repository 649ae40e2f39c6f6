//! The generalised surfer (the paper's §4.3): surfing whose horizon τ is a
//! function `τ*(G)` of the observation, given by a network, and learnt by PPO.
//!
//! The action is the log-horizon `a = log τ ~ N(μ(o), σ²)`: `μ` is a 2×40
//! actor (the paper's) of the normalised observation and `log σ` one learnt
//! number. The swimmer swims along the surfing direction of `τ = eᵃ` (capped
//! at [`crate::policy::MAX_TAU`]) and the `G` it observes, so every policy
//! of this family is a surfing policy and PPO only chooses the horizon. The
//! deterministic policy surfs with `τ*(G) = e^{μ(G)}`, positive by
//! construction. Learning `log τ` rather than τ makes positivity free and
//! treats a horizon twice as long or half as long alike.
//!
//! Everything else is PPO ([`super::ppo`]) with the environment's PPO preset:
//! the critic, GAE, the clipped surrogate, the KL stop, the annealing. What
//! differs: the actor's last layer starts in `±actor_last_init` with its
//! bias at `log tau_init`, so the first policy is surfing at the
//! environment's best constant τ* (docs/science.md §2) and training starts
//! at surfing's level; `log σ` starts at `log std_init` and learns at
//! `std_lr`. PPO's direction-head keys (`head`, `kappa_init`, `kappa_lr`)
//! do not apply and are refused.

use crate::algo::ppo::{Action, ActorInit, PpoConfig, PpoLearner};
use crate::algo::{Bound, MAX_LEARNING_RATE, MAX_REAL};
use crate::env::{EnvName, Environment};
use crate::nn::LastLayerInit;
use crate::policy::MAX_TAU;

/// Smallest allowed `tau_init`: its logarithm is the actor's first output.
pub const MIN_TAU_INIT: f64 = 1e-6;

/// Generalised-surfing hyperparameters: PPO's, and those of the horizon.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GsurfConfig {
    /// PPO's hyperparameters. Default: the environment's PPO preset; its
    /// `head`, `kappa_init` and `kappa_lr` are not used.
    #[serde(flatten)]
    pub ppo: PpoConfig,
    /// Horizon τ of the first policy, everywhere. Default: the environment's
    /// best constant τ* (docs/science.md §2: 2.0 TGV, 0.72 ABC, 0.23 TURB).
    pub tau_init: f64,
    /// Standard deviation σ of the first policy's `log τ`. Default: 0.5
    /// (τ within a factor e^{±0.5} ≈ 1.6 two times in three).
    pub std_init: f64,
    /// Learning rate of `log σ` (annealed with the others). Default: 1e-3
    /// (PPO's `kappa_lr` for the direction head's scale in TGV and TURB).
    pub std_lr: f64,
}

impl GsurfConfig {
    pub fn preset(env: EnvName) -> Self {
        Self { ppo: PpoConfig::preset(env), tau_init: env.tau_star(), std_init: 0.5, std_lr: 1e-3 }
    }

    pub fn validate(&self) -> Result<(), String> {
        self.ppo.validate()
    }

    /// The PPO config the learner runs: `log σ` learns at `std_lr`.
    fn ppo(&self) -> PpoConfig {
        PpoConfig { kappa_lr: self.std_lr, ..self.ppo.clone() }
    }
}

rlflow_flow::partial_config! {
    /// Overrides of [`GsurfConfig`]: PPO's less its direction head's, then the horizon's.
    pub struct GsurfOverrides for GsurfConfig {
        /// Actor learning rate at the start.
        actor_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE) => ppo.actor_lr,
        /// Critic learning rate at the start.
        critic_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE) => ppo.critic_lr,
        /// Whether the learning rates anneal linearly to 0 over the budget.
        anneal_lr: bool = Bound::Bool => ppo.anneal_lr,
        /// Discount factor γ.
        gamma: f64 = Bound::real(0.0, 1.0) => ppo.gamma,
        /// Environments of one rollout.
        n_envs: usize = Bound::int(1, 100_000) => ppo.n_envs,
        /// Decisions per environment in one rollout.
        rollout: usize = Bound::int(1, 100_000) => ppo.rollout,
        /// λ of the generalised advantage estimate.
        gae_lambda: f64 = Bound::real(0.0, 1.0) => ppo.gae_lambda,
        /// Minibatches of one epoch.
        minibatches: usize = Bound::int(1, 100_000) => ppo.minibatches,
        /// Passes over one rollout.
        epochs: usize = Bound::int(1, 1000) => ppo.epochs,
        /// Clip range of the probability ratio.
        clip: f64 = Bound::above(0.0, MAX_REAL) => ppo.clip,
        /// Weight of the entropy bonus.
        ent_coef: f64 = Bound::real(0.0, MAX_REAL) => ppo.ent_coef,
        /// Approximate KL that stops an update's epochs.
        target_kl: f64 = Bound::above_or_inf(0.0, MAX_REAL) => ppo.target_kl,
        /// Whether advantages are normalised per minibatch.
        norm_adv: bool = Bound::Bool => ppo.norm_adv,
        /// Global gradient-norm clip of each network.
        max_grad_norm: f64 = Bound::above_or_inf(0.0, MAX_REAL) => ppo.max_grad_norm,
        /// Adam's ε.
        adam_eps: f64 = Bound::above(0.0, MAX_REAL) => ppo.adam_eps,
        /// Range ±a of the actor's last layer at init.
        actor_last_init: f64 = Bound::above(0.0, MAX_REAL) => ppo.actor_last_init,
        /// Observations sampled for the feature scaler.
        norm_samples: usize = Bound::int(2, 100_000_000) => ppo.norm_samples,
        /// Horizon τ of the first policy.
        tau_init: f64 = Bound::real(MIN_TAU_INIT, MAX_TAU),
        /// Standard deviation of the first policy's `log τ`.
        std_init: f64 = Bound::above(0.0, MAX_REAL),
        /// Learning rate of `log σ`.
        std_lr: f64 = Bound::real(0.0, MAX_LEARNING_RATE),
    }
}

fn action(env: &Environment) -> Action {
    Action::LogTau { observable: env.config.observable }
}

/// A new generalised-surfing learner.
pub fn learner(cfg: &GsurfConfig, env: &Environment, seed: u64, budget: u64) -> PpoLearner {
    let first = ActorInit {
        last: LastLayerInit::Uniform(cfg.ppo.actor_last_init),
        last_bias: cfg.tau_init.ln(),
        log_scale: cfg.std_init.ln(),
    };
    PpoLearner::with_action(cfg.ppo(), action(env), first, env, seed, budget)
}

/// A generalised-surfing learner continued from its saved state.
pub fn restore(
    cfg: &GsurfConfig,
    env: &Environment,
    seed: u64,
    budget: u64,
    saved: serde_json::Value,
) -> Result<PpoLearner, String> {
    PpoLearner::restore_action(cfg.ppo(), action(env), env, seed, budget, saved)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::{Agent, SurferPolicy};
    use crate::algo::Learner;
    use crate::env::EnvConfig;
    use crate::policy::{Policy, Surfing};
    use crate::rng;
    use rand::Rng as _;

    fn small(env: EnvName) -> GsurfConfig {
        let mut c = GsurfConfig::preset(env);
        c.set("norm_samples", "2000").unwrap();
        c.set("n_envs", "4").unwrap();
        c
    }

    #[test]
    fn the_first_policy_is_surfing_at_tau_init() {
        for name in [EnvName::Tgv, EnvName::Abc] {
            let env = Environment::analytic(EnvConfig::preset(name)).unwrap();
            let cfg = small(name);
            let l = learner(&cfg, &env, 3, 100);
            assert_eq!(l.log_scale(), 0.5f64.ln());
            let Agent::Surfer { normaliser, actor, observable } = l.agent() else { panic!("not a surfer") };
            let dim = env.config.dim();
            let p = SurferPolicy { normaliser, actor, observable, dim };
            let surf = Surfing::new(cfg.tau_init, observable, dim).unwrap();
            let mut r = rng::stream(9, 9);
            for _ in 0..200 {
                let o: Vec<f64> = (0..env.config.obs_dim()).map(|_| r.random_range(-1.5..1.5)).collect();
                let tau = p.tau(&o);
                assert!((tau / cfg.tau_init - 1.0).abs() < 0.05, "{name}: τ = {tau}");
                let (mut a, mut b) = (vec![0.0; dim], vec![0.0; dim]);
                p.act(&o, &mut a);
                surf.act(&o, &mut b);
                let cos: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
                assert!(cos > 0.99, "{name}: {a:?} vs surfing's {b:?}");
            }
        }
    }

    #[test]
    fn the_direction_head_keys_are_refused_and_the_horizon_keys_checked() {
        let mut c = GsurfConfig::preset(EnvName::Turb);
        assert_eq!(c.tau_init, 0.23);
        for key in ["head", "kappa_init", "kappa_lr"] {
            assert_eq!(c.set(key, "1"), Err(crate::algo::SetError::UnknownKey(key.into())));
        }
        let e = c.set("tau_init", "0").unwrap_err().to_string();
        assert!(e.contains("tau_init") && e.contains("[0.000001, 100]"), "{e}");
        c.set("tau_init", "0.5").unwrap();
        c.set("clip", "0.2").unwrap();
        assert_eq!((c.tau_init, c.ppo.clip), (0.5, 0.2));
        assert_eq!(c.ppo().kappa_lr, c.std_lr);
        // The config round-trips through JSON inside the tagged AlgoConfig.
        let a = crate::algo::AlgoConfig::Gsurf(c);
        let back: crate::algo::AlgoConfig = serde_json::from_value(serde_json::to_value(&a).unwrap()).unwrap();
        assert_eq!(back, a);
    }

    #[test]
    fn a_learner_trains_saves_and_restores_as_a_surfer() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
        let cfg = small(EnvName::Tgv);
        let mut l = learner(&cfg, &env, 1, 50);
        let mut done = Vec::new();
        while done.len() < 8 {
            Learner::step(&mut l, &mut done);
        }
        while !Learner::at_boundary(&l) {
            Learner::step(&mut l, &mut done);
        }
        assert!(done.iter().all(|s| s.is_finite()));
        let back = restore(&cfg, &env, 1, 50, Learner::save(&l)).unwrap();
        assert_eq!(Learner::agent(&back), Learner::agent(&l));
        // A PPO checkpoint (an actor with a direction per row) is refused.
        let ppo = PpoLearner::new(cfg.ppo.clone(), &env, 1, 50);
        let Err(e) = restore(&cfg, &env, 1, 50, ppo.save()) else { panic!("a PPO checkpoint restored as a surfer") };
        assert!(e.contains("wrong shape"), "{e}");
    }
}
