//! Proximal policy optimisation (Schulman et al. 2017) with the techniques the
//! paper lists (after Engstrom et al. 2019, Andrychowicz et al. 2021 and the
//! "37 implementation details" of Huang et al. 2022):
//!
//! - vectorised environments: `n_envs` agents step together and fill a
//!   fixed-length segment of `rollout` decisions each;
//! - GAE over the segment, with bootstrapping at segment ends and at
//!   episode ends ([`super::gae`]);
//! - observation normalisation by the sampled scaler ([`crate::normalise`]);
//! - `epochs` passes over the segment in `minibatches` shuffled minibatches,
//!   each with its advantages normalised;
//! - the clipped surrogate objective, and an early stop of the update when the
//!   approximate KL of a minibatch exceeds `target_kl`;
//! - learning rates annealed linearly to 0 over the budget.
//!
//! The actor outputs the natural parameter of a von Mises(–Fisher)
//! distribution ([`crate::dist`]), or, for the generalised surfer
//! ([`super::gsurf`]), the mean of a normal distribution of the surfing
//! log-horizon `log τ` ([`Action`]); the critic is a separate network with its
//! own Adam. Both networks are the `f32` [`Net`]s (the distribution, the
//! head, GAE and the losses stay in `f64`); checkpoints hold them in the
//! reference `f64` form, which converts both ways exactly. Nothing here
//! allocates per sample: every buffer is sized once.

use rand::Rng as _;

use crate::agent::Agent;
use crate::algo::gae::{gae, Segment};
use crate::algo::{Bound, ACTOR_HIDDEN, CRITIC_HIDDEN, CRITIC_LAST_INIT, MAX_LEARNING_RATE, MAX_REAL};
use crate::dist::{gaussian, Directions, NormTerms};
use crate::env::{EnvName, Environment, Observable, PaperEnv};
use crate::nn::net::{write_row, Workspace};
use crate::nn::{Adam, Adam32, Buf, LastLayerInit, Mlp, Net};
use crate::normalise::{sample_observations, Normaliser};
use crate::policy::generalised_surfing_direction;
use crate::rng::{self, Rng};
use crate::vecenv::{AutoReset, StepOutput, VecEnvState, VecEnvironment};

/// PPO hyperparameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PpoConfig {
    /// Actor learning rate. Default: 1e-4 (paper, Table A2).
    pub actor_lr: f64,
    /// Critic learning rate. Default: 1e-3 (paper, Table A2).
    pub critic_lr: f64,
    /// Anneal both learning rates linearly to 0 over the budget. Default: true (paper, Table A2).
    pub anneal_lr: bool,
    /// Discount factor γ. Default: 0.99 (paper, Table A2).
    pub gamma: f64,
    /// Agents stepped together. Default: 100 in TGV, 10 in ABC and TURB (paper, Table A2).
    pub n_envs: usize,
    /// Decisions per agent in a segment. Default: 10 in TGV and ABC, 100 in TURB (paper, Table A2).
    pub rollout: usize,
    /// GAE λ. Default: 1.0 (paper, Table A2).
    pub gae_lambda: f64,
    /// Minibatches per epoch. Default: 5 (paper, Table A2).
    pub minibatches: usize,
    /// Passes over each segment. Default: 4 (paper, Table A2).
    pub epochs: usize,
    /// Clip coefficient ε of the surrogate objective. Default: 0.1 (paper, Table A2).
    pub clip: f64,
    /// Entropy bonus coefficient. Default: 0.0 (paper, Table A2).
    pub ent_coef: f64,
    /// Stop an update's epochs when a minibatch's approximate KL exceeds this
    /// (`inf`: never). Default: 0.02 (paper, Table A2).
    #[serde(with = "rlflow_flow::params::real_or_inf")]
    pub target_kl: f64,
    /// Normalise advantages in each minibatch. Default: true (paper, §3).
    pub norm_adv: bool,
    /// Global gradient-norm clip of each network (`inf`: none). Default: 0.5
    /// (not in the paper's table; the usual PPO value, Huang et al. 2022).
    #[serde(with = "rlflow_flow::params::real_or_inf")]
    pub max_grad_norm: f64,
    /// Adam's ε. Default: 1e-5 (not in the paper's table; Huang et al. 2022).
    pub adam_eps: f64,
    /// How the actor's output becomes the distribution's parameter `η`.
    /// Default: direction (not in the paper, which does not say).
    pub head: Head,
    /// Range ±a of the actor's last layer at init, for the natural head:
    /// small, so the first policy is nearly uniform (κ ≈ 0). Default: 0.005.
    pub actor_last_init: f64,
    /// Initial concentration κ of the direction head (≈ 0: a nearly
    /// uniform first policy, docs/science.md §4: its mean resultant length is 0.05). Default: 0.1.
    pub kappa_init: f64,
    /// Observations sampled for the feature scaler. Default: 10⁶ (the
    /// authors' TGV number, docs/science.md §4).
    pub norm_samples: usize,
    /// Learning rate of the global log-concentration `s` (annealed with the
    /// others). Not in the paper. Default: [`kappa_lr_for`] the run's
    /// budget — how fast κ may sharpen depends on how long the run is (a
    /// short run needs a fast rate to sharpen at all, a long one finds
    /// better policies with a slow one); [`Self::preset`] alone holds the
    /// short-budget rate.
    pub kappa_lr: f64,
}

/// The actor's output head: `η = eˢ · f(u)` for the network output `u` and a
/// learnt global log-scale `s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Head {
    /// `f(u) = u`: the network outputs the natural parameter (κ grows with |u|).
    Natural,
    /// `f(u) = u/|u|`: the network outputs only the mean direction and
    /// `κ = eˢ` is learnt apart. Turning the mean then costs the same however
    /// concentrated the policy already is; with the natural head it costs
    /// `∝ κ`, which slows learning as soon as the policy sharpens.
    Direction,
}

rlflow_flow::choice_param!(Head);

/// The normaliser's terms shared by every row of a batch: with the
/// direction head every `η` has `|η| = κ = eˢ`, so `log_norm(κ)` and
/// `A(κ)/κ` (a Bessel series in 2D, the costliest part of a row) are
/// computed once. (This takes `κ = eˢ` exactly where the per-row form took
/// `|η|`, equal to it up to rounding.) `None` for the natural head, whose
/// rows each have their own κ.
fn shared_terms(head: Head, dist: Directions, log_scale: f64) -> Option<NormTerms> {
    (head == Head::Direction).then(|| dist.normaliser_terms(log_scale.exp()))
}

/// `log π(a | η)` and its gradient, with the batch's shared terms if any.
fn log_prob_and_grad(dist: Directions, shared: Option<NormTerms>, eta: &[f64], a: &[f64], grad: &mut [f64]) -> f64 {
    match shared {
        // (A zero output makes η = 0 whatever eˢ: that row is uniform.)
        Some(t) if eta.iter().any(|&e| e != 0.0) => dist.log_prob_and_grad_with(t, eta, a, grad),
        _ => dist.log_prob_and_grad(eta, a, grad),
    }
}

/// `η = eˢ f(u)` for every row of `raw` (`dim` per row).
fn head_forward(head: Head, log_scale: f64, raw: &[f64], dim: usize, eta: &mut [f64]) {
    let scale = log_scale.exp();
    for (u, e) in raw.chunks_exact(dim).zip(eta.chunks_exact_mut(dim)) {
        let f = match head {
            Head::Natural => scale,
            Head::Direction => scale / crate::dist::norm(u).max(1e-300),
        };
        for (e, u) in e.iter_mut().zip(u) {
            *e = f * u;
        }
    }
}

/// Turn `d` from `∂L/∂η` into `∂L/∂u` in place; returns `∂L/∂s`.
fn head_backward(head: Head, log_scale: f64, raw: &[f64], eta: &[f64], dim: usize, d: &mut [f64]) -> f64 {
    let scale = log_scale.exp();
    let d_s: f64 = d.iter().zip(eta).map(|(d, e)| d * e).sum();
    for (u, g) in raw.chunks_exact(dim).zip(d.chunks_exact_mut(dim)) {
        match head {
            Head::Natural => g.iter_mut().for_each(|x| *x *= scale),
            Head::Direction => {
                // ∂(u/|u|)/∂u = (I − μμᵀ)/|u|.
                let n = crate::dist::norm(u).max(1e-300);
                let mu_dot_g: f64 = u.iter().zip(g.iter()).map(|(u, g)| u * g).sum::<f64>() / n;
                for (x, u) in g.iter_mut().zip(u) {
                    *x = scale * (*x - mu_dot_g * u / n) / n;
                }
            }
        }
    }
    d_s
}

/// What the actor's output parameterises, and so what an action is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Action {
    /// A swimming direction from the von Mises(–Fisher) distribution of
    /// `η = eˢ f(u)` (PPO).
    Direction(Directions),
    /// The surfing log-horizon `a = log τ ~ N(u, e^{2s})` for the actor's
    /// 1-D output `u`; the swimmer swims along the surfing direction of
    /// `τ = eᵃ` and the `G` it observes (the generalised surfer).
    LogTau { observable: Observable },
}

impl Action {
    /// The actor's outputs per observation (and numbers per stored action).
    fn width(self, dim: usize) -> usize {
        match self {
            Action::Direction(_) => dim,
            Action::LogTau { .. } => 1,
        }
    }
}

/// How a new learner's actor starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ActorInit {
    pub last: LastLayerInit,
    /// Every bias of the last layer (for the surfer: `log τ` of the first policy).
    pub last_bias: f64,
    /// The global log-scale `s`.
    pub log_scale: f64,
}

/// The clipped surrogate's factor on `∇ log π` of one sample of a
/// minibatch of `1/inv_m` samples, and the sample's approximate-KL term.
fn surrogate(clip: f64, adv: f64, log_ratio: f64, inv_m: f64) -> (f64, f64) {
    let ratio = log_ratio.exp();
    // The low-variance, always-positive estimator (r − 1) − log r.
    let kl = (ratio - 1.0) - log_ratio;
    // The min of the two surrogates is the clipped one exactly when the
    // ratio has left the trust region in the advantage's direction;
    // there its gradient is zero.
    let clipped = (adv > 0.0 && ratio > 1.0 + clip) || (adv < 0.0 && ratio < 1.0 - clip);
    (if clipped { 0.0 } else { -adv * ratio * inv_m }, kl)
}

impl PpoConfig {
    pub fn preset(env: EnvName) -> Self {
        let (n_envs, rollout) = match env.learners() {
            PaperEnv::Tgv => (100, 10),
            PaperEnv::Abc => (10, 10),
            PaperEnv::Turb => (10, 100),
        };
        Self {
            actor_lr: 1e-4,
            critic_lr: 1e-3,
            anneal_lr: true,
            gamma: 0.99,
            n_envs,
            rollout,
            gae_lambda: 1.0,
            minibatches: 5,
            epochs: 4,
            clip: 0.1,
            ent_coef: 0.0,
            target_kl: 0.02,
            norm_adv: true,
            max_grad_norm: 0.5,
            adam_eps: 1e-5,
            actor_last_init: 0.005,
            norm_samples: 1_000_000,
            head: Head::Direction,
            kappa_init: 0.1,
            kappa_lr: kappa_lr_for(env, 0),
        }
    }

    /// [`Self::preset`] for a run of `budget` episodes: the κ rate of
    /// [`kappa_lr_for`].
    pub fn preset_for_budget(env: EnvName, budget: u64) -> Self {
        Self { kappa_lr: kappa_lr_for(env, budget), ..Self::preset(env) }
    }

    /// Check combinations that single keys cannot: a minibatch needs a sample.
    pub fn validate(&self) -> Result<(), String> {
        if self.minibatches > self.n_envs * self.rollout {
            return Err(format!(
                "minibatches = {} exceeds the segment's n_envs × rollout = {} samples",
                self.minibatches,
                self.n_envs * self.rollout
            ));
        }
        Ok(())
    }
}

rlflow_flow::partial_config! {
    /// Overrides of [`PpoConfig`].
    pub struct PpoOverrides for PpoConfig {
        /// Actor learning rate at the start.
        actor_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE),
        /// Critic learning rate at the start.
        critic_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE),
        /// Whether the learning rates anneal linearly to 0 over the budget.
        anneal_lr: bool = Bound::Bool,
        /// Discount factor γ.
        gamma: f64 = Bound::real(0.0, 1.0),
        /// Environments of one rollout.
        n_envs: usize = Bound::int(1, 100_000),
        /// Decisions per environment in one rollout.
        rollout: usize = Bound::int(1, 100_000),
        /// λ of the generalised advantage estimate.
        gae_lambda: f64 = Bound::real(0.0, 1.0),
        /// Minibatches of one epoch.
        minibatches: usize = Bound::int(1, 100_000),
        /// Passes over one rollout.
        epochs: usize = Bound::int(1, 1000),
        /// Clip range of the probability ratio.
        clip: f64 = Bound::above(0.0, MAX_REAL),
        /// Weight of the entropy bonus.
        ent_coef: f64 = Bound::real(0.0, MAX_REAL),
        /// Approximate KL that stops an update's epochs.
        target_kl: f64 = Bound::above_or_inf(0.0, MAX_REAL),
        /// Whether advantages are normalised per minibatch.
        norm_adv: bool = Bound::Bool,
        /// Global gradient-norm clip of each network.
        max_grad_norm: f64 = Bound::above_or_inf(0.0, MAX_REAL),
        /// Adam's ε.
        adam_eps: f64 = Bound::above(0.0, MAX_REAL),
        /// Range ±a of the actor's last layer at init.
        actor_last_init: f64 = Bound::above(0.0, MAX_REAL),
        /// Observations sampled for the feature scaler.
        norm_samples: usize = Bound::int(2, 100_000_000),
        /// What the actor's output parameterises.
        head: Head = Bound::Choice(&["natural", "direction"]),
        /// Concentration κ = eˢ of the first policy.
        kappa_init: f64 = Bound::above(0.0, MAX_REAL),
        /// Learning rate of `s`.
        kappa_lr: f64 = Bound::real(0.0, MAX_LEARNING_RATE),
    }
}

/// The part of a PPO learner that a checkpoint keeps (taken between updates,
/// when the segment buffers are empty).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Saved {
    normaliser: Normaliser,
    actor: Mlp,
    critic: Mlp,
    actor_opt: Adam,
    critic_opt: Adam,
    /// `s` of `η = eˢ · actor(o)`, and its optimiser.
    log_scale: f64,
    scale_opt: Adam,
    rng_policy: Rng,
    rng_shuffle: Rng,
    update: u64,
    env: VecEnvState,
}

/// Time spent in each part of training, for the benchmark.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timing {
    pub env_s: f64,
    pub rollout_nets_s: f64,
    pub update_s: f64,
}

pub struct PpoLearner {
    cfg: PpoConfig,
    action: Action,
    /// [`Action::width`]: the actor's outputs per row.
    width: usize,
    /// The swimming dimension.
    dim: usize,
    venv: Box<dyn VecEnvironment>,
    normaliser: Normaliser,
    actor: Net,
    critic: Net,
    actor_opt: Adam32,
    critic_opt: Adam32,
    log_scale: f64,
    scale_opt: Adam,
    rng_policy: Rng,
    rng_shuffle: Rng,
    update: u64,
    n_updates: u64,
    /// Step within the current segment (0 between updates).
    t: usize,
    // Segment buffers, step-major.
    /// Normalised observations as network input rows ([`write_row`]).
    seg_obs: Buf,
    obs_stride: usize,
    seg_act: Vec<f64>,
    seg_logp: Vec<f64>,
    seg_val: Vec<f64>,
    seg_rew: Vec<f64>,
    seg_done: Vec<bool>,
    seg_term_val: Vec<f64>,
    adv: Vec<f64>,
    ret: Vec<f64>,
    // Scratch.
    raw_obs: Vec<f64>,
    /// The surfer's unnormalised observations of the current decision (its
    /// `G`) and the directions it swims along.
    surf_obs: Vec<f64>,
    surf_dirs: Vec<f64>,
    last_val: Vec<f64>,
    term_obs: Vec<f64>,
    term_idx: Vec<usize>,
    out: StepOutput,
    ws_actor: Workspace,
    ws_critic: Workspace,
    perm: Vec<usize>,
    mb_act: Vec<f64>,
    mb_logp: Vec<f64>,
    mb_adv: Vec<f64>,
    mb_ret: Vec<f64>,
    d_eta: Vec<f64>,
    grad_actor: Buf,
    grad_critic: Buf,
    scratch_dim: Vec<f64>,
    /// The actor's outputs `u` of a batch, and `η = eˢ f(u)`.
    raw: Vec<f64>,
    eta: Vec<f64>,
    pub timing: Timing,
}

/// The κ learning rates measured best at given budgets, per environment:
/// `(episodes, kappa_lr)`, budgets increasing (docs/science.md, "How fast κ
/// sharpens", has the runs; seeds 0–9, deterministic evaluation of the
/// best agent by periodic evaluation). The first anchor of each is the rate
/// the presets were tuned to at the short budgets.
pub const KAPPA_LR_ANCHORS: [(PaperEnv, [(u64, f64); 2]); 3] = [
    // 40,000 episodes: 1e-3 tuned; 10⁵: 3e-4 over 1e-3 by +0.009 paired
    // (10 seeds), and again at 10⁶ (+0.005).
    (PaperEnv::Tgv, [(40_000, 1e-3), (100_000, 3e-4)]),
    // 5,000: 2e-4 over 5e-5 and 1e-3; 20,000: 2e-5 over 5e-5 (+0.037
    // paired) and 2e-4.
    (PaperEnv::Abc, [(5_000, 2e-4), (20_000, 2e-5)]),
    // 10,000: 1e-3 tuned; 20,000: 1e-4 over 1e-3 (+0.043 paired).
    (PaperEnv::Turb, [(10_000, 1e-3), (20_000, 1e-4)]),
];

/// PPO's κ learning rate for a run of `budget` episodes in `env`: the
/// measured best rate at the anchor budgets of [`KAPPA_LR_ANCHORS`],
/// log–log interpolated between them and held constant outside them (a
/// budget below the first anchor takes the short-budget rate, one above
/// the last the long-budget rate). The rule is a function of the budget
/// alone, so `quick`, `default` and `paper` each run the best-known rate
/// without an override, and an explicit `kappa_lr` still replaces it.
pub fn kappa_lr_for(env: EnvName, budget: u64) -> f64 {
    let paper = env.learners();
    let anchors =
        KAPPA_LR_ANCHORS.iter().find(|(e, _)| *e == paper).map(|(_, a)| a).expect("every paper env has anchors");
    let [(e0, r0), (e1, r1)] = *anchors;
    if budget <= e0 {
        return r0;
    }
    if budget >= e1 {
        return r1;
    }
    let f = ((budget as f64).ln() - (e0 as f64).ln()) / ((e1 as f64).ln() - (e0 as f64).ln());
    (r0.ln() + f * (r1.ln() - r0.ln())).exp()
}

/// Updates needed for a budget of `episodes` episodes of `decisions` decisions.
fn n_updates(cfg: &PpoConfig, episodes: u64, decisions: usize) -> u64 {
    let per_update = (cfg.n_envs * cfg.rollout) as u64;
    (episodes * decisions as u64).div_ceil(per_update).max(1)
}

impl PpoLearner {
    pub fn new(cfg: PpoConfig, env: &Environment, seed: u64, budget: u64) -> Self {
        // The direction head's first policy is nearly uniform through κ, so
        // its last layer can start at full Glorot scale.
        let init = match cfg.head {
            Head::Natural => {
                ActorInit { last: LastLayerInit::Uniform(cfg.actor_last_init), last_bias: 0.0, log_scale: 0.0 }
            }
            Head::Direction => {
                ActorInit { last: LastLayerInit::Glorot, last_bias: 0.0, log_scale: cfg.kappa_init.ln() }
            }
        };
        let action = Action::Direction(Directions::for_dim(env.config.dim()));
        Self::with_action(cfg, action, init, env, seed, budget)
    }

    /// A new learner whose actor parameterises `action`, starting as `first` says.
    pub(crate) fn with_action(
        cfg: PpoConfig,
        action: Action,
        first: ActorInit,
        env: &Environment,
        seed: u64,
        budget: u64,
    ) -> Self {
        let od = env.config.obs_dim();
        let width = action.width(env.config.dim());
        let samples = sample_observations(env, cfg.norm_samples, rng::mix64(seed ^ rng::purpose::NORMALISER));
        let normaliser = Normaliser::fit(&samples, od);
        let mut init = rng::stream(seed, rng::purpose::INIT);
        let mut actor = Mlp::new(&[od, ACTOR_HIDDEN[0], ACTOR_HIDDEN[1], width], first.last, &mut init);
        let n_params = actor.params.len();
        actor.params[n_params - width..].fill(first.last_bias);
        let critic =
            Mlp::new(&[od, CRITIC_HIDDEN[0], CRITIC_HIDDEN[1], 1], LastLayerInit::Uniform(CRITIC_LAST_INIT), &mut init);
        let saved = Saved {
            normaliser,
            actor_opt: Adam::new(actor.params.len(), cfg.adam_eps),
            critic_opt: Adam::new(critic.params.len(), cfg.adam_eps),
            actor,
            critic,
            log_scale: first.log_scale,
            scale_opt: Adam::new(1, cfg.adam_eps),
            rng_policy: rng::stream(seed, rng::purpose::POLICY),
            rng_shuffle: rng::stream(seed, rng::purpose::POLICY + 1),
            update: 0,
            env: env.vec_env(cfg.n_envs, AutoReset::On, seed).state(),
        };
        Self::assemble(cfg, action, env, seed, budget, saved)
    }

    pub fn restore(
        cfg: PpoConfig,
        env: &Environment,
        seed: u64,
        budget: u64,
        saved: serde_json::Value,
    ) -> Result<Self, String> {
        let action = Action::Direction(Directions::for_dim(env.config.dim()));
        Self::restore_action(cfg, action, env, seed, budget, saved)
    }

    /// [`Self::restore`] of a learner of `action`.
    pub(crate) fn restore_action(
        cfg: PpoConfig,
        action: Action,
        env: &Environment,
        seed: u64,
        budget: u64,
        saved: serde_json::Value,
    ) -> Result<Self, String> {
        let s: Saved = serde_json::from_value(saved).map_err(|e| e.to_string())?;
        let (od, width) = (env.config.obs_dim(), action.width(env.config.dim()));
        s.actor.validate()?;
        s.critic.validate()?;
        s.normaliser.validate(od)?;
        if s.actor.n_in() != od || s.actor.n_out() != width || s.critic.n_in() != od || s.critic.n_out() != 1 {
            return Err("networks of the wrong shape for this environment".into());
        }
        for (opt, net) in [
            (&s.actor_opt, &s.actor),
            (&s.critic_opt, &s.critic),
            (&s.scale_opt, &Mlp { sizes: vec![], params: vec![0.0] }),
        ] {
            if opt.m.len() != net.params.len() || opt.v.len() != net.params.len() {
                return Err(format!("optimiser state of {} values for {} parameters", opt.m.len(), net.params.len()));
            }
        }
        if s.env.positions.len() != cfg.n_envs {
            return Err("checkpoint of another number of agents".into());
        }
        Ok(Self::assemble(cfg, action, env, seed, budget, s))
    }

    fn assemble(cfg: PpoConfig, action: Action, env: &Environment, seed: u64, budget: u64, s: Saved) -> Self {
        let mut venv = env.vec_env(cfg.n_envs, AutoReset::On, seed);
        venv.restore(&s.env);
        let (n, od, dim) = (cfg.n_envs, venv.obs_dim(), venv.act_dim());
        let width = action.width(dim);
        let surf = matches!(action, Action::LogTau { .. });
        let len = n * cfg.rollout;
        let mb_max = len.div_ceil(cfg.minibatches);
        let (actor, critic) = (Net::from_mlp(&s.actor), Net::from_mlp(&s.critic));
        let obs_stride = actor.in_stride();
        Self {
            action,
            width,
            dim,
            n_updates: n_updates(&cfg, budget, env.config.decisions),
            t: 0,
            seg_obs: Buf::zeros(len * obs_stride),
            obs_stride,
            seg_act: vec![0.0; len * width],
            seg_logp: vec![0.0; len],
            seg_val: vec![0.0; len],
            seg_rew: vec![0.0; len],
            seg_done: vec![false; len],
            seg_term_val: vec![0.0; len],
            adv: vec![0.0; len],
            ret: vec![0.0; len],
            raw_obs: vec![0.0; n * od],
            surf_obs: vec![0.0; if surf { n * od } else { 0 }],
            surf_dirs: vec![0.0; if surf { n * dim } else { 0 }],
            last_val: vec![0.0; n],
            term_obs: Vec::with_capacity(n * od),
            term_idx: Vec::with_capacity(n),
            out: StepOutput::default(),
            ws_actor: actor.workspace(mb_max.max(n)),
            ws_critic: critic.workspace(mb_max.max(n)),
            perm: (0..len).collect(),
            mb_act: vec![0.0; mb_max * width],
            mb_logp: vec![0.0; mb_max],
            mb_adv: vec![0.0; mb_max],
            mb_ret: vec![0.0; mb_max],
            d_eta: vec![0.0; mb_max * width],
            grad_actor: actor.zeros_like(),
            grad_critic: critic.zeros_like(),
            scratch_dim: vec![0.0; dim],
            raw: vec![0.0; mb_max.max(n) * width],
            eta: vec![0.0; mb_max.max(n) * width],
            timing: Timing::default(),
            venv,
            normaliser: s.normaliser,
            actor_opt: Adam32::from_adam(&s.actor_opt, &actor),
            critic_opt: Adam32::from_adam(&s.critic_opt, &critic),
            actor,
            critic,
            log_scale: s.log_scale,
            scale_opt: s.scale_opt,
            rng_policy: s.rng_policy,
            rng_shuffle: s.rng_shuffle,
            update: s.update,
            cfg,
        }
    }

    pub fn save(&self) -> serde_json::Value {
        assert_eq!(self.t, 0, "PPO checkpoints are taken between updates");
        let s = Saved {
            normaliser: self.normaliser.clone(),
            actor: self.actor.to_mlp(),
            critic: self.critic.to_mlp(),
            actor_opt: self.actor_opt.to_adam(&self.actor),
            critic_opt: self.critic_opt.to_adam(&self.critic),
            log_scale: self.log_scale,
            scale_opt: self.scale_opt.clone(),
            rng_policy: self.rng_policy.clone(),
            rng_shuffle: self.rng_shuffle.clone(),
            update: self.update,
            env: self.venv.state(),
        };
        serde_json::to_value(s).expect("serialising a PPO learner")
    }

    pub fn at_boundary(&self) -> bool {
        self.t == 0
    }

    pub fn agent(&self) -> Agent {
        let (normaliser, actor) = (self.normaliser.clone(), self.actor.to_mlp());
        match self.action {
            Action::Direction(_) => Agent::Actor { normaliser, actor },
            Action::LogTau { observable } => Agent::Surfer { normaliser, actor, observable },
        }
    }

    /// The global log-scale `s` (direction head: `log κ`; surfer: `log σ`).
    pub fn log_scale(&self) -> f64 {
        self.log_scale
    }

    /// Observations of every agent, normalised, into segment rows from `row`.
    fn observe_normalised(&mut self, row: usize) {
        self.venv.observe(&mut self.raw_obs);
        if let Action::LogTau { .. } = self.action {
            self.surf_obs.copy_from_slice(&self.raw_obs);
        }
        self.normaliser.apply(&mut self.raw_obs);
        let (od, s) = (self.venv.obs_dim(), self.obs_stride);
        let dst = &mut self.seg_obs.as_mut_slice()[row * s..];
        for (d, o) in dst.chunks_exact_mut(s).zip(self.raw_obs.chunks_exact(od)) {
            write_row(d, o);
        }
    }

    /// The actor's outputs of the last forward pass (`m` rows) into `self.raw`.
    fn read_actor_outputs(&mut self, m: usize) {
        let (w, os) = (self.width, self.actor.out_stride());
        for (r, row) in self.raw[..m * w].chunks_exact_mut(w).zip(self.ws_actor.output().chunks_exact(os)) {
            for (r, &y) in r.iter_mut().zip(row) {
                *r = y as f64;
            }
        }
    }

    /// Critic values of the `m` input rows already in its workspace, into `out`.
    fn critic_values(critic: &Net, ws: &mut Workspace, out: &mut [f64]) {
        critic.forward(ws);
        let os = critic.out_stride();
        for (o, row) in out.iter_mut().zip(ws.output().chunks_exact(os)) {
            *o = row[0] as f64;
        }
    }

    /// One decision for every agent; at the end of a segment, one update.
    pub fn step(&mut self, finished: &mut Vec<f64>) {
        let n = self.cfg.n_envs;
        let od = self.venv.obs_dim();
        let w = self.width;
        let base = self.t * n;
        let clock = std::time::Instant::now();
        self.observe_normalised(base);
        let s = self.obs_stride;
        let rows = &self.seg_obs.as_slice()[base * s..(base + n) * s];
        self.ws_actor.input_mut(n).copy_from_slice(rows);
        self.ws_critic.input_mut(n).copy_from_slice(rows);
        self.actor.forward(&mut self.ws_actor);
        self.read_actor_outputs(n);
        match self.action {
            Action::Direction(dist) => {
                head_forward(self.cfg.head, self.log_scale, &self.raw[..n * w], w, &mut self.eta[..n * w]);
                let shared = shared_terms(self.cfg.head, dist, self.log_scale);
                for i in 0..n {
                    let a = &mut self.seg_act[(base + i) * w..(base + i + 1) * w];
                    let e = &self.eta[i * w..(i + 1) * w];
                    dist.sample(e, &mut self.rng_policy, a);
                    self.seg_logp[base + i] = log_prob_and_grad(dist, shared, e, a, &mut self.scratch_dim);
                }
            }
            Action::LogTau { observable } => {
                for i in 0..n {
                    let (mu, s) = (self.raw[i], self.log_scale);
                    let a = gaussian::sample(mu, s, &mut self.rng_policy);
                    self.seg_act[base + i] = a;
                    self.seg_logp[base + i] = gaussian::log_prob(mu, s, a);
                    let (o, d) = (&self.surf_obs[i * od..(i + 1) * od], &mut self.surf_dirs[i * self.dim..]);
                    generalised_surfing_direction(a, o, observable, self.dim, &mut d[..self.dim]);
                }
            }
        }
        Self::critic_values(&self.critic, &mut self.ws_critic, &mut self.seg_val[base..base + n]);
        let t_nets = clock.elapsed().as_secs_f64();

        let clock = std::time::Instant::now();
        match self.action {
            Action::Direction(_) => self.venv.step(&self.seg_act[base * w..(base + n) * w], &mut self.out),
            Action::LogTau { .. } => self.venv.step(&self.surf_dirs, &mut self.out),
        }
        self.timing.env_s += clock.elapsed().as_secs_f64();

        let clock = std::time::Instant::now();
        self.seg_rew[base..base + n].copy_from_slice(&self.out.rewards);
        self.seg_done[base..base + n].copy_from_slice(&self.out.dones);
        // Values of the observations that ended episodes, in one batch.
        self.term_idx.clear();
        self.term_obs.clear();
        for i in 0..n {
            if self.out.dones[i] {
                self.term_idx.push(i);
                self.term_obs.extend_from_slice(&self.out.terminal_obs[i * od..(i + 1) * od]);
                finished.push(self.out.scores[i]);
            }
        }
        if !self.term_idx.is_empty() {
            self.normaliser.apply(&mut self.term_obs);
            let k = self.term_idx.len();
            let rows = self.ws_critic.input_mut(k);
            for (d, o) in rows.chunks_exact_mut(s).zip(self.term_obs.chunks_exact(od)) {
                write_row(d, o);
            }
            // last_val is free until the segment ends: it takes the values first.
            Self::critic_values(&self.critic, &mut self.ws_critic, &mut self.last_val[..k]);
            for (j, &i) in self.term_idx.iter().enumerate() {
                self.seg_term_val[base + i] = self.last_val[j];
            }
        }
        self.timing.rollout_nets_s += t_nets + clock.elapsed().as_secs_f64();
        self.t += 1;
        if self.t == self.cfg.rollout {
            let clock = std::time::Instant::now();
            self.finish_segment();
            self.timing.update_s += clock.elapsed().as_secs_f64();
            self.t = 0;
        }
    }

    /// GAE over the full segment, then the clipped-surrogate epochs.
    fn finish_segment(&mut self) {
        let n = self.cfg.n_envs;
        // V(o_T): the next observation of every agent, from the current critic.
        self.venv.observe(&mut self.raw_obs);
        self.normaliser.apply(&mut self.raw_obs);
        let (od, s) = (self.venv.obs_dim(), self.obs_stride);
        let rows = self.ws_critic.input_mut(n);
        for (d, o) in rows.chunks_exact_mut(s).zip(self.raw_obs.chunks_exact(od)) {
            write_row(d, o);
        }
        Self::critic_values(&self.critic, &mut self.ws_critic, &mut self.last_val);
        let seg = Segment {
            n_envs: n,
            rewards: &self.seg_rew,
            values: &self.seg_val,
            dones: &self.seg_done,
            terminal_values: &self.seg_term_val,
            last_values: &self.last_val,
        };
        gae(&seg, self.cfg.gamma, self.cfg.gae_lambda, &mut self.adv, &mut self.ret);
        self.optimise();
        self.update += 1;
    }

    fn lr_fraction(&self) -> f64 {
        if self.cfg.anneal_lr {
            (1.0 - self.update as f64 / self.n_updates as f64).max(0.0)
        } else {
            1.0
        }
    }

    fn optimise(&mut self) {
        let s = self.obs_stride;
        let w = self.width;
        let len = self.perm.len();
        let frac = self.lr_fraction();
        let (actor_lr, critic_lr) = (self.cfg.actor_lr * frac, self.cfg.critic_lr * frac);
        let n_mb = self.cfg.minibatches;
        'epochs: for _ in 0..self.cfg.epochs {
            // Fisher–Yates from the learner's own stream, always from the
            // identity, so that the order depends only on the saved RNG state.
            for (i, p) in self.perm.iter_mut().enumerate() {
                *p = i;
            }
            for i in (1..len).rev() {
                let j = self.rng_shuffle.random_range(0..=i);
                self.perm.swap(i, j);
            }
            for mb in 0..n_mb {
                // Minibatch sizes differ by at most one when n_mb does not divide len.
                let (lo, hi) = (mb * len / n_mb, (mb + 1) * len / n_mb);
                let m = hi - lo;
                let seg_obs = self.seg_obs.as_slice();
                let rows = self.ws_actor.input_mut(m);
                for (r, &k) in self.perm[lo..hi].iter().enumerate() {
                    rows[r * s..(r + 1) * s].copy_from_slice(&seg_obs[k * s..(k + 1) * s]);
                    self.mb_act[r * w..(r + 1) * w].copy_from_slice(&self.seg_act[k * w..(k + 1) * w]);
                    self.mb_logp[r] = self.seg_logp[k];
                    self.mb_adv[r] = self.adv[k];
                    self.mb_ret[r] = self.ret[k];
                }
                self.ws_critic.input_mut(m).copy_from_slice(rows);
                if self.cfg.norm_adv && m > 1 {
                    let mean = self.mb_adv[..m].iter().sum::<f64>() / m as f64;
                    let var = self.mb_adv[..m].iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / (m - 1) as f64;
                    let s = var.sqrt() + 1e-8;
                    self.mb_adv[..m].iter_mut().for_each(|a| *a = (*a - mean) / s);
                }
                if !self.actor_step(m, actor_lr) {
                    break 'epochs;
                }
                self.critic_step(m, critic_lr);
            }
        }
    }

    /// One clipped-surrogate step on the first `m` minibatch rows; false when
    /// the minibatch's approximate KL exceeds the target (nothing is applied).
    fn actor_step(&mut self, m: usize, lr: f64) -> bool {
        let w = self.width;
        self.actor.forward(&mut self.ws_actor);
        self.read_actor_outputs(m);
        // ∂L/∂u of every row into d_eta, and ∂L/∂s; None past the target KL.
        let d_s = match self.action {
            Action::Direction(dist) => self.direction_gradients(dist, m),
            Action::LogTau { .. } => self.log_tau_gradients(m),
        };
        let Some(d_s) = d_s else { return false };
        if self.cfg.kappa_lr > 0.0 {
            let mut s = [self.log_scale];
            self.scale_opt.step(&mut s, &[d_s], lr / self.cfg.actor_lr * self.cfg.kappa_lr);
            self.log_scale = s[0];
        }
        let os = self.actor.out_stride();
        for (row, d) in self.ws_actor.d_out_mut().chunks_exact_mut(os).zip(self.d_eta.chunks_exact(w)) {
            for (r, &d) in row.iter_mut().zip(d) {
                *r = d as f32;
            }
        }
        self.actor.backward(&mut self.ws_actor, &mut self.grad_actor);
        self.actor_opt.step(&mut self.actor, &self.grad_actor, lr, self.cfg.max_grad_norm);
        true
    }

    /// The surrogate's gradients for direction actions, from the actor's
    /// outputs in `self.raw`: `∂L/∂u` into `d_eta`, and `∂L/∂s` returned
    /// (`None` when the minibatch's approximate KL exceeds the target).
    fn direction_gradients(&mut self, dist: Directions, m: usize) -> Option<f64> {
        let dim = self.width;
        head_forward(self.cfg.head, self.log_scale, &self.raw[..m * dim], dim, &mut self.eta[..m * dim]);
        let eta = &self.eta;
        let shared = shared_terms(self.cfg.head, dist, self.log_scale);
        let mut kl = 0.0;
        let inv_m = 1.0 / m as f64;
        for r in 0..m {
            let e = &eta[r * dim..(r + 1) * dim];
            let a = &self.mb_act[r * dim..(r + 1) * dim];
            let d = &mut self.d_eta[r * dim..(r + 1) * dim];
            let log_ratio = log_prob_and_grad(dist, shared, e, a, d) - self.mb_logp[r];
            let (coef, kl_r) = surrogate(self.cfg.clip, self.mb_adv[r], log_ratio, inv_m);
            kl += kl_r;
            d.iter_mut().for_each(|x| *x *= coef);
            if self.cfg.ent_coef > 0.0 {
                dist.grad_entropy(e, &mut self.scratch_dim);
                for (x, g) in d.iter_mut().zip(&self.scratch_dim) {
                    *x -= self.cfg.ent_coef * g * inv_m;
                }
            }
        }
        if kl * inv_m > self.cfg.target_kl {
            return None;
        }
        // d_eta holds ∂L/∂η; through the head it becomes ∂L/∂u, and ∂L/∂s.
        Some(head_backward(
            self.cfg.head,
            self.log_scale,
            &self.raw[..m * dim],
            &self.eta[..m * dim],
            dim,
            &mut self.d_eta[..m * dim],
        ))
    }

    /// [`Self::direction_gradients`] for the surfer's `log τ ~ N(u, e^{2s})`:
    /// the mean is the actor's output itself and `s` enters the density
    /// directly (the entropy `s + const` adds `−ent_coef` to `∂L/∂s`).
    fn log_tau_gradients(&mut self, m: usize) -> Option<f64> {
        let (mut kl, mut d_s) = (0.0, 0.0);
        let inv_m = 1.0 / m as f64;
        for r in 0..m {
            let (lp, d_mu, d_log_std) = gaussian::log_prob_and_grad(self.raw[r], self.log_scale, self.mb_act[r]);
            let (coef, kl_r) = surrogate(self.cfg.clip, self.mb_adv[r], lp - self.mb_logp[r], inv_m);
            kl += kl_r;
            self.d_eta[r] = coef * d_mu;
            d_s += coef * d_log_std - self.cfg.ent_coef * inv_m;
        }
        (kl * inv_m <= self.cfg.target_kl).then_some(d_s)
    }

    /// One step of the critic on `½ mean (V − R)²`.
    fn critic_step(&mut self, m: usize, lr: f64) {
        self.critic.forward(&mut self.ws_critic);
        let inv_m = 1.0 / m as f64;
        let os = self.critic.out_stride();
        for r in 0..m {
            let v = self.ws_critic.output()[r * os] as f64;
            self.ws_critic.d_out_mut()[r * os] = ((v - self.mb_ret[r]) * inv_m) as f32;
        }
        self.critic.backward(&mut self.ws_critic, &mut self.grad_critic);
        self.critic_opt.step(&mut self.critic, &self.grad_critic, lr, self.cfg.max_grad_norm);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kappa_rate_follows_its_anchors_and_an_override_wins() {
        use crate::spec::TrainSpec;
        for (paper, [(e0, r0), (e1, r1)]) in KAPPA_LR_ANCHORS {
            let env = paper.env();
            assert_eq!(kappa_lr_for(env, e0), r0);
            assert_eq!(kappa_lr_for(env, e1), r1);
            assert_eq!(kappa_lr_for(env, 1), r0, "below the first anchor: the short-budget rate");
            assert_eq!(kappa_lr_for(env, 1_000_000), r1, "past the last anchor: the long-budget rate");
            assert_eq!(PpoConfig::preset(env).kappa_lr, r0);
            // Between the anchors: monotone, on the log-log line.
            let mid = ((e0 as f64) * (e1 as f64)).sqrt() as u64;
            let m = kappa_lr_for(env, mid);
            assert!((m.ln() - 0.5 * (r0.ln() + r1.ln())).abs() < 1e-3, "{env:?} {m}");
            let mut last = r0;
            for b in (e0..=e1).step_by(((e1 - e0) / 50) as usize) {
                let r = kappa_lr_for(env, b);
                assert!(r <= last * (1.0 + 1e-12) && r.is_finite() && r > 0.0);
                last = r;
            }
            // A spec takes the rate of its budget, and `kappa_lr` overrides it.
            let rate = |episodes: u64, over: &[(&str, &str)]| {
                let spec = TrainSpec::new(crate::algo::Algo::Ppo, env, 0, Some(episodes))
                    .with_overrides(over.iter().copied())
                    .unwrap();
                match spec.resolve().unwrap().algo {
                    crate::algo::AlgoConfig::Ppo(c) => c.kappa_lr,
                    _ => unreachable!(),
                }
            };
            assert_eq!(rate(e0, &[]), r0);
            assert_eq!(rate(1_000_000, &[]), r1);
            assert_eq!(rate(1_000_000, &[("kappa_lr", "7e-4")]), 7e-4);
        }
    }

    #[test]
    fn head_gradients_match_finite_differences() {
        // L(η) = c·η + ½|η|², pulled back through each head to u and s.
        let c = [0.3, -0.7, 0.2];
        let loss = |eta: &[f64]| eta.iter().zip(&c).map(|(e, c)| c * e + 0.5 * e * e).sum::<f64>();
        for head in [Head::Natural, Head::Direction] {
            for dim in [2, 3] {
                let u = vec![0.4, -1.3, 0.8][..dim].to_vec();
                let s = 0.7;
                let mut eta = vec![0.0; dim];
                head_forward(head, s, &u, dim, &mut eta);
                let mut d: Vec<f64> = eta.iter().zip(&c).map(|(e, c)| c + e).collect();
                let d_s = head_backward(head, s, &u, &eta, dim, &mut d);
                let f = |u: &[f64], s: f64| {
                    let mut e = vec![0.0; dim];
                    head_forward(head, s, u, dim, &mut e);
                    loss(&e)
                };
                let h = 1e-6;
                for j in 0..dim {
                    let (mut p, mut m) = (u.clone(), u.clone());
                    p[j] += h;
                    m[j] -= h;
                    let fd = (f(&p, s) - f(&m, s)) / (2.0 * h);
                    assert!((fd - d[j]).abs() < 1e-6, "{head:?} {dim}D du[{j}]: {} vs {fd}", d[j]);
                }
                let fd = (f(&u, s + h) - f(&u, s - h)) / (2.0 * h);
                assert!((fd - d_s).abs() < 1e-6, "{head:?} {dim}D ds: {d_s} vs {fd}");
            }
        }
    }

    #[test]
    fn log_tau_surrogate_gradients_match_finite_differences() {
        // L(u, s) = −mean min(r A, clip(r) A) − c H(s), with r = π(a | u, s) / π_old(a).
        let env = Environment::analytic(crate::env::EnvConfig::preset(EnvName::Tgv)).unwrap();
        let cfg = PpoConfig { norm_samples: 1000, n_envs: 4, ent_coef: 0.05, ..PpoConfig::preset(EnvName::Tgv) };
        let (clip, ent_coef) = (cfg.clip, cfg.ent_coef);
        let first = ActorInit { last: LastLayerInit::Glorot, last_bias: 0.0, log_scale: -0.3 };
        let action = Action::LogTau { observable: env.config.observable };
        let mut l = PpoLearner::with_action(cfg, action, first, &env, 0, 100);
        let s = l.log_scale;
        let u = [0.3, -0.2, 0.9, 0.1, -1.0, 0.5];
        let a = [0.35, -0.6, 0.7, 0.12, 0.0, 0.48];
        let adv = [1.0, -0.5, 0.8, -1.2, 0.3, -0.7];
        // The old policy's means, off by amounts that put some ratios outside the clip.
        let shift = [0.01, -0.02, 0.2, 0.005, -0.15, 0.03];
        let m = u.len();
        for r in 0..m {
            l.raw[r] = u[r];
            l.mb_act[r] = a[r];
            l.mb_adv[r] = adv[r];
            l.mb_logp[r] = gaussian::log_prob(u[r] + shift[r], s, a[r]);
        }
        let old_logp = l.mb_logp[..m].to_vec();
        let loss = |u: &[f64], s: f64| {
            let mut total = 0.0;
            for r in 0..m {
                let ratio = (gaussian::log_prob(u[r], s, a[r]) - old_logp[r]).exp();
                total -= (ratio * adv[r]).min(ratio.clamp(1.0 - clip, 1.0 + clip) * adv[r]);
            }
            total / m as f64 - ent_coef * gaussian::entropy(s)
        };
        let ratios: Vec<f64> = (0..m).map(|r| (gaussian::log_prob(u[r], s, a[r]) - l.mb_logp[r]).exp()).collect();
        assert!(ratios.iter().all(|r| (r - 1.0 - clip).abs() > 1e-3 && (r - 1.0 + clip).abs() > 1e-3), "{ratios:?}");
        assert!(ratios.iter().any(|r| (r - 1.0).abs() > clip) && ratios.iter().any(|r| (r - 1.0).abs() < clip));
        let d_s = l.log_tau_gradients(m).unwrap();
        let h = 1e-6;
        for r in 0..m {
            let (mut p, mut q) = (u.to_vec(), u.to_vec());
            p[r] += h;
            q[r] -= h;
            let fd = (loss(&p, s) - loss(&q, s)) / (2.0 * h);
            assert!((fd - l.d_eta[r]).abs() < 1e-7, "du[{r}]: {} vs {fd}", l.d_eta[r]);
        }
        let fd = (loss(&u, s + h) - loss(&u, s - h)) / (2.0 * h);
        assert!((fd - d_s).abs() < 1e-7, "ds: {d_s} vs {fd}");
        // Past the target KL nothing is returned.
        l.cfg.target_kl = 1e-9;
        assert_eq!(l.log_tau_gradients(m), None);
    }

    #[test]
    fn the_first_policy_is_nearly_uniform() {
        let env = Environment::analytic(crate::env::EnvConfig::preset(EnvName::Abc)).unwrap();
        for head in [Head::Natural, Head::Direction] {
            let cfg = PpoConfig { head, norm_samples: 1000, ..PpoConfig::preset(EnvName::Abc) };
            let mut l = PpoLearner::new(cfg, &env, 0, 100);
            l.observe_normalised(0);
            let n = l.cfg.n_envs;
            let rows = &l.seg_obs.as_slice()[..n * l.obs_stride];
            l.ws_actor.input_mut(n).copy_from_slice(rows);
            l.actor.forward(&mut l.ws_actor);
            l.read_actor_outputs(n);
            let mut eta = vec![0.0; n * 3];
            head_forward(head, l.log_scale, &l.raw[..n * 3], 3, &mut eta);
            for e in eta.chunks_exact(3) {
                // A(κ) ≈ κ/3 is the mean resultant length: ≤ 0.04 is nearly uniform.
                assert!(Directions::Sphere.mean_resultant(crate::dist::norm(e)) < 0.04, "{head:?}: η = {e:?}");
            }
        }
    }
}
