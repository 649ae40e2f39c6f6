//! TD3, twin delayed deep deterministic policy gradient (Fujimoto, van Hoof
//! & Meger 2018, "Addressing function approximation error in actor-critic
//! methods"), for direction actions.
//!
//! - The actor is deterministic: it outputs `u ∈ ℝᵈ` and the agent swims
//!   along `μ(o) = u/|u|` (ẑ when `u = 0`), the unit sphere playing the part
//!   of TD3's box of bounded actions and the projection onto it that of its
//!   clip. Exploring, an agent swims along `(μ + σ ε)/|μ + σ ε|`, `ε ~ N(0,
//!   I)`, `σ = explore_noise`; the first `warmup` transitions along
//!   uniformly random directions.
//! - Two critics `Q₁, Q₂(o, a)` on the normalised observation and the unit
//!   direction, as SAC's; the actor and both critics each have a target
//!   network. The TD target is clipped double-Q learning with target policy
//!   smoothing: `y = R + γᵏ min(Q₁'(o', ã'), Q₂'(o', ã'))`, `ã' = (μ'(o') +
//!   ξ)/|μ'(o') + ξ|`, each component of `ξ` a normal of `target_noise`
//!   clipped to `±noise_clip`. An episode ends by the clock, so its last
//!   transition bootstraps from the observation it ended in (a truncation,
//!   as in SAC, PPO and A2C).
//! - Both critics descend `½ mean (Qⱼ − y)²` at every update; every
//!   `policy_delay`-th update the actor ascends `mean Q₁(o, μ(o))` (through
//!   the critic's input gradient, [`Net::input_grad`], and the projection
//!   `u ↦ u/|u|`), and then every target network moves towards its network
//!   by Polyak averaging (`τ`).
//! - As SAC: `n_envs` agents step together, `updates_per_step` updates
//!   after each decision of all of them on minibatches drawn uniformly from
//!   the replay buffer, n-step returns with `n_step > 1`, and the buffer in
//!   checkpoints as the `f32` bits of its rows, so a resumed run is
//!   bit-identical. Every random draw comes from one of the learner's three
//!   streams (exploration, minibatch indices, target smoothing).

use crate::agent::Agent;
use crate::algo::sac::{self, Replay, SavedReplay, MAX_BATCH, MAX_BUFFER, MAX_N_STEP, MAX_UPDATES_PER_STEP};
use crate::algo::{Bound, ACTOR_HIDDEN, CRITIC_HIDDEN, MAX_LEARNING_RATE, MAX_REAL};
use crate::dist::projected::standard_normals;
use crate::env::{EnvName, Environment, PaperEnv};
use crate::nn::net::Workspace;
use crate::nn::{Adam, Adam32, Buf, LastLayerInit, Mlp, Net};
use crate::normalise::{sample_observations, Normaliser};
use crate::rng::{self, Rng};
use crate::vecenv::{AutoReset, StepOutput, VecEnvState, VecEnvironment};

use rand::Rng as _;

/// Most critic updates per actor update.
pub const MAX_POLICY_DELAY: usize = 1000;

/// TD3 hyperparameters. The paper has no TD3; the defaults are those of
/// Fujimoto et al.'s released code where it has one (its learning rates and
/// minibatch are also SAC's), and SAC's here otherwise, so that TD3 and SAC
/// differ by the algorithm alone.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Td3Config {
    /// Actor learning rate. Default: 3e-4 (Fujimoto et al.'s code; the
    /// article's 1e-3).
    pub actor_lr: f64,
    /// Learning rate of both critics. Default: 3e-4 (as the actor's).
    pub critic_lr: f64,
    /// Discount factor γ. Default: 0.99 (Fujimoto et al.).
    pub gamma: f64,
    /// Polyak rate τ of the target networks. Default: 0.005 (Fujimoto et al.).
    pub tau: f64,
    /// Minibatch size. Default: 256 (Fujimoto et al.'s code; the article's 100).
    pub batch: usize,
    /// Replay buffer capacity, in transitions. Default: 10⁵ (SAC's).
    pub buffer: usize,
    /// Agents stepped together. Default: 10 (SAC's).
    pub n_envs: usize,
    /// Gradient updates of the critics after each decision of all
    /// `n_envs` agents. Default: SAC's, 1 in TGV and 10 in ABC and TURB.
    pub updates_per_step: usize,
    /// Transitions swum in uniformly random directions before the first
    /// update. Default: 2000 (SAC's).
    pub warmup: usize,
    /// Critic updates per update of the actor and the targets. Default: 2
    /// (Fujimoto et al.).
    pub policy_delay: usize,
    /// Standard deviation of the exploration noise added to the unit
    /// direction before it is normalised again. Default: 0.1 (Fujimoto et
    /// al., for actions in [−1, 1]).
    pub explore_noise: f64,
    /// Standard deviation of the target policy's smoothing noise. Default:
    /// 0.2 (Fujimoto et al.).
    pub target_noise: f64,
    /// The smoothing noise is clipped to ±`noise_clip` per component.
    /// Default: 0.5 (Fujimoto et al.).
    pub noise_clip: f64,
    /// Decisions summed in a stored return before it bootstraps. Default: 1
    /// (Fujimoto et al.'s one-step target).
    pub n_step: usize,
    /// Adam's ε. Default: 1e-8 (Adam's own default).
    pub adam_eps: f64,
    /// Observations sampled for the feature scaler. Default: 10⁶ (as PPO and SAC).
    pub norm_samples: usize,
}

impl Td3Config {
    pub fn preset(env: EnvName) -> Self {
        Self {
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            batch: 256,
            buffer: 100_000,
            n_envs: 10,
            updates_per_step: if env.learners() == PaperEnv::Tgv { 1 } else { 10 },
            warmup: 2000,
            policy_delay: 2,
            explore_noise: 0.1,
            target_noise: 0.2,
            noise_clip: 0.5,
            n_step: 1,
            adam_eps: 1e-8,
            norm_samples: 1_000_000,
        }
    }

    /// Check combinations that single keys cannot: a minibatch is drawn
    /// from the buffer, which must be able to hold that many transitions.
    pub fn validate(&self) -> Result<(), String> {
        if self.batch > self.buffer {
            return Err(format!("batch = {} exceeds buffer = {} transitions", self.batch, self.buffer));
        }
        Ok(())
    }
}

rlflow_flow::partial_config! {
    /// Overrides of [`Td3Config`].
    pub struct Td3Overrides for Td3Config {
        /// Actor learning rate.
        actor_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE),
        /// Learning rate of both critics.
        critic_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE),
        /// Discount factor γ.
        gamma: f64 = Bound::real(0.0, 1.0),
        /// Polyak rate τ of the target networks.
        tau: f64 = Bound::real(0.0, 1.0),
        /// Minibatch size.
        batch: usize = Bound::int(1, MAX_BATCH as u64),
        /// Replay buffer capacity, in transitions.
        buffer: usize = Bound::int(1, MAX_BUFFER as u64),
        /// Agents stepped together.
        n_envs: usize = Bound::int(1, 100_000),
        /// Gradient updates after each decision of all agents.
        updates_per_step: usize = Bound::int(1, MAX_UPDATES_PER_STEP as u64),
        /// Random transitions before the first update.
        warmup: usize = Bound::int(0, 100_000_000),
        /// Critic updates per update of the actor and the targets.
        policy_delay: usize = Bound::int(1, MAX_POLICY_DELAY as u64),
        /// Standard deviation of the exploration noise on the direction.
        explore_noise: f64 = Bound::real(0.0, MAX_REAL),
        /// Standard deviation of the target policy's smoothing noise.
        target_noise: f64 = Bound::real(0.0, MAX_REAL),
        /// Clip of each component of the smoothing noise.
        noise_clip: f64 = Bound::real(0.0, MAX_REAL),
        /// Decisions summed in a stored return.
        n_step: usize = Bound::int(1, MAX_N_STEP as u64),
        /// Adam's ε.
        adam_eps: f64 = Bound::above(0.0, MAX_REAL),
        /// Observations sampled for the feature scaler.
        norm_samples: usize = Bound::int(2, 100_000_000),
    }
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Saved {
    normaliser: Normaliser,
    actor: Mlp,
    actor_target: Mlp,
    critics: [Mlp; 2],
    targets: [Mlp; 2],
    actor_opt: Adam,
    critic_opts: [Adam; 2],
    rng_policy: Rng,
    rng_replay: Rng,
    rng_update: Rng,
    transitions: u64,
    /// Critic updates so far (the actor's come every `policy_delay`-th).
    updates: u64,
    replay: SavedReplay,
    /// Per agent, its decisions whose n-step return is not complete yet,
    /// each `[o, a, r]` (at most `n_step − 1` of them between decisions).
    pending: Vec<Vec<f64>>,
    env: VecEnvState,
}

pub struct Td3Learner {
    cfg: Td3Config,
    dim: usize,
    od: usize,
    venv: Box<dyn VecEnvironment>,
    normaliser: Normaliser,
    actor: Net,
    actor_target: Net,
    critics: [Net; 2],
    targets: [Net; 2],
    actor_opt: Adam32,
    critic_opts: [Adam32; 2],
    rng_policy: Rng,
    rng_replay: Rng,
    rng_update: Rng,
    transitions: u64,
    updates: u64,
    replay: Replay,
    pending: Vec<std::collections::VecDeque<f64>>,
    // Scratch, sized once.
    obs: Vec<f64>,
    next_obs: Vec<f64>,
    actions: Vec<f64>,
    eps: Vec<f64>,
    rewards: Vec<f64>,
    /// The bootstrap factor `γᵏ` of each minibatch row.
    discounts: Vec<f64>,
    targets_y: Vec<f64>,
    /// The clipped smoothing noise of the last targets, and the smoothed
    /// target actions `ã'` (`b × dim` each).
    noise: Vec<f64>,
    next_actions: Vec<f64>,
    /// The actor's directions `μ(o)` on the minibatch and each row's `|u|`.
    mu: Vec<f64>,
    u_norm: Vec<f64>,
    d_in: Vec<f64>,
    out: StepOutput,
    /// The actor on the agents' observations and on the minibatch's `o`;
    /// the target actor on its `o'`.
    ws_act: Workspace,
    ws_cur: Workspace,
    ws_next: Workspace,
    ws_critic: [Workspace; 2],
    ws_target: [Workspace; 2],
    grad_actor: Buf,
    grad_critic: Buf,
}

/// `u/|u|` into `out`, and `|u|`; ẑ (the last axis) and 0 when `u` has no
/// direction, as the saved policy's [`crate::dist::Directions::mean_direction`].
fn unit(u: impl Iterator<Item = f64>, out: &mut [f64]) -> f64 {
    for (o, x) in out.iter_mut().zip(u) {
        *o = x;
    }
    let n = crate::dist::norm(out);
    if n > 0.0 && n.is_finite() {
        out.iter_mut().for_each(|x| *x /= n);
        n
    } else {
        out.fill(0.0);
        let last = out.len() - 1;
        out[last] = 1.0;
        0.0
    }
}

/// The gradient with respect to `u` of a loss whose gradient with respect
/// to `μ = u/|u|` is `g`: `(I − μ μᵀ) g / |u|` (zero where `u = 0`).
fn unit_backward(mu: &[f64], u_norm: f64, g: &[f64], out: &mut [f64]) {
    if u_norm <= 0.0 {
        out.fill(0.0);
        return;
    }
    let dot: f64 = mu.iter().zip(g).map(|(m, g)| m * g).sum();
    for ((o, &m), &g) in out.iter_mut().zip(mu).zip(g) {
        *o = (g - dot * m) / u_norm;
    }
}

/// `(μ + n)/|μ + n|` in place of `mu` (`μ` itself if the sum vanishes).
fn perturb(mu: &mut [f64], noise: &[f64]) {
    let mut x = [0.0; 3];
    let x = &mut x[..mu.len()];
    for ((x, &m), &n) in x.iter_mut().zip(&*mu).zip(noise) {
        *x = m + n;
    }
    let n = crate::dist::norm(x);
    if n > 0.0 && n.is_finite() {
        for (m, &x) in mu.iter_mut().zip(&*x) {
            *m = x / n;
        }
    }
}

/// Target policy smoothing: normals of standard deviation `sigma`, each
/// clipped to `±clip`, into `out`.
fn smoothing_noise(rng: &mut Rng, sigma: f64, clip: f64, out: &mut [f64]) {
    standard_normals(rng, out);
    out.iter_mut().for_each(|x| *x = (sigma * *x).clamp(-clip, clip));
}

/// Write `[o, a]` rows of `b` samples into a critic workspace's input: the
/// observations from the actor's input rows `obs` (stride `sa`, `od` values
/// each), the actions from `actions` (`dim` each).
fn write_action_rows(ws: &mut Workspace, obs: &[f32], actions: &[f64], b: usize, sc: usize, sa: usize, od: usize) {
    let dim = actions.len() / b;
    let rows = ws.input_mut(b);
    for i in 0..b {
        let a = actions[i * dim..(i + 1) * dim].iter().map(|&x| x as f32);
        sac::write_critic_row(&mut rows[i * sc..(i + 1) * sc], &obs[i * sa..i * sa + od], a);
    }
}

impl Td3Learner {
    pub fn new(cfg: Td3Config, env: &Environment, seed: u64) -> Self {
        let (od, dim) = (env.config.obs_dim(), env.config.dim());
        let samples = sample_observations(env, cfg.norm_samples, rng::mix64(seed ^ rng::purpose::NORMALISER));
        let mut init = rng::stream(seed, rng::purpose::INIT);
        let actor = Mlp::new(&[od, ACTOR_HIDDEN[0], ACTOR_HIDDEN[1], dim], LastLayerInit::Glorot, &mut init);
        let critic_sizes = [od + dim, CRITIC_HIDDEN[0], CRITIC_HIDDEN[1], 1];
        let critics = [
            Mlp::new(&critic_sizes, LastLayerInit::Glorot, &mut init),
            Mlp::new(&critic_sizes, LastLayerInit::Glorot, &mut init),
        ];
        let s = Saved {
            normaliser: Normaliser::fit(&samples, od),
            actor_opt: Adam::new(actor.params.len(), cfg.adam_eps),
            critic_opts: [
                Adam::new(critics[0].params.len(), cfg.adam_eps),
                Adam::new(critics[1].params.len(), cfg.adam_eps),
            ],
            actor_target: actor.clone(),
            actor,
            targets: critics.clone(),
            critics,
            rng_policy: rng::stream(seed, rng::purpose::POLICY),
            rng_replay: rng::stream(seed, rng::purpose::REPLAY),
            rng_update: rng::stream(seed, rng::purpose::UPDATE_NOISE),
            transitions: 0,
            updates: 0,
            replay: Replay::new(cfg.buffer, sac::row_len(od, dim)).save(),
            pending: vec![Vec::new(); cfg.n_envs],
            env: env.vec_env(cfg.n_envs, AutoReset::On, seed).state(),
        };
        Self::assemble(cfg, env, seed, s).expect("a new TD3 learner is consistent")
    }

    pub fn restore(cfg: Td3Config, env: &Environment, seed: u64, saved: serde_json::Value) -> Result<Self, String> {
        let s: Saved = serde_json::from_value(saved).map_err(|e| e.to_string())?;
        let (od, dim) = (env.config.obs_dim(), env.config.dim());
        s.normaliser.validate(od)?;
        for net in [&s.actor, &s.actor_target] {
            net.validate()?;
            if net.n_in() != od || net.n_out() != dim || net.sizes != s.actor.sizes {
                return Err("actor of the wrong shape for this environment".into());
            }
        }
        for net in s.critics.iter().chain(&s.targets) {
            net.validate()?;
            if net.n_in() != od + dim || net.n_out() != 1 || net.sizes != s.critics[0].sizes {
                return Err("critic of the wrong shape for this environment".into());
            }
        }
        for (opt, net) in
            [(&s.actor_opt, &s.actor), (&s.critic_opts[0], &s.critics[0]), (&s.critic_opts[1], &s.critics[1])]
        {
            if opt.m.len() != net.params.len() || opt.v.len() != net.params.len() {
                return Err(format!("optimiser state of {} values for {} parameters", opt.m.len(), net.params.len()));
            }
        }
        if s.env.positions.len() != cfg.n_envs {
            return Err("checkpoint of another number of agents".into());
        }
        Self::assemble(cfg, env, seed, s)
    }

    fn assemble(cfg: Td3Config, env: &Environment, seed: u64, s: Saved) -> Result<Self, String> {
        let mut venv = env.vec_env(cfg.n_envs, AutoReset::On, seed);
        venv.restore(&s.env);
        let (n, od, dim, b) = (cfg.n_envs, venv.obs_dim(), venv.act_dim(), cfg.batch);
        let replay = Replay::restore(cfg.buffer, sac::row_len(od, dim), s.replay)?;
        let entry = od + dim + 1;
        if s.pending.len() != n
            || s.pending
                .iter()
                .any(|p| p.len() % entry != 0 || p.len() / entry >= cfg.n_step || p.iter().any(|x| !x.is_finite()))
        {
            return Err(format!("pending returns do not fit {n} agents and n_step = {}", cfg.n_step));
        }
        let pending = s.pending.into_iter().map(Into::into).collect();
        let actor = Net::from_mlp(&s.actor);
        let actor_target = Net::from_mlp(&s.actor_target);
        let critics = [Net::from_mlp(&s.critics[0]), Net::from_mlp(&s.critics[1])];
        let targets = [Net::from_mlp(&s.targets[0]), Net::from_mlp(&s.targets[1])];
        Ok(Self {
            dim,
            od,
            obs: vec![0.0; n * od],
            next_obs: vec![0.0; n * od],
            actions: vec![0.0; n * dim],
            eps: vec![0.0; dim],
            rewards: vec![0.0; b],
            discounts: vec![0.0; b],
            targets_y: vec![0.0; b],
            noise: vec![0.0; b * dim],
            next_actions: vec![0.0; b * dim],
            mu: vec![0.0; b * dim],
            u_norm: vec![0.0; b],
            d_in: vec![0.0; b * (od + dim)],
            out: StepOutput::default(),
            ws_act: actor.workspace(n),
            ws_cur: actor.workspace(b),
            ws_next: actor_target.workspace(b),
            ws_critic: [critics[0].workspace(b), critics[1].workspace(b)],
            ws_target: [targets[0].workspace(b), targets[1].workspace(b)],
            grad_actor: actor.zeros_like(),
            grad_critic: critics[0].zeros_like(),
            actor_opt: Adam32::from_adam(&s.actor_opt, &actor),
            critic_opts: [
                Adam32::from_adam(&s.critic_opts[0], &critics[0]),
                Adam32::from_adam(&s.critic_opts[1], &critics[1]),
            ],
            actor,
            actor_target,
            critics,
            targets,
            rng_policy: s.rng_policy,
            rng_replay: s.rng_replay,
            rng_update: s.rng_update,
            transitions: s.transitions,
            updates: s.updates,
            replay,
            pending,
            venv,
            normaliser: s.normaliser,
            cfg,
        })
    }

    pub fn save(&self) -> serde_json::Value {
        let s = Saved {
            normaliser: self.normaliser.clone(),
            actor: self.actor.to_mlp(),
            actor_target: self.actor_target.to_mlp(),
            critics: [self.critics[0].to_mlp(), self.critics[1].to_mlp()],
            targets: [self.targets[0].to_mlp(), self.targets[1].to_mlp()],
            actor_opt: self.actor_opt.to_adam(&self.actor),
            critic_opts: [self.critic_opts[0].to_adam(&self.critics[0]), self.critic_opts[1].to_adam(&self.critics[1])],
            rng_policy: self.rng_policy.clone(),
            rng_replay: self.rng_replay.clone(),
            rng_update: self.rng_update.clone(),
            transitions: self.transitions,
            updates: self.updates,
            replay: self.replay.save(),
            pending: self.pending.iter().map(|p| p.iter().copied().collect()).collect(),
            env: self.venv.state(),
        };
        serde_json::to_value(s).expect("serialising a TD3 learner")
    }

    /// The deterministic actor: the saved policy swims along `u/|u|`.
    pub fn agent(&self) -> Agent {
        Agent::Actor { normaliser: self.normaliser.clone(), actor: self.actor.to_mlp() }
    }

    /// One decision for every agent, then (past the warm-up) the updates.
    pub fn step(&mut self, finished: &mut Vec<f64>) {
        let (n, od, dim) = (self.cfg.n_envs, self.od, self.dim);
        self.venv.observe(&mut self.obs);
        self.normaliser.apply(&mut self.obs);
        if self.transitions < self.cfg.warmup as u64 {
            // Uniform directions: a normalised isotropic Gaussian.
            for a in self.actions.chunks_exact_mut(dim) {
                standard_normals(&mut self.rng_policy, a);
                let norm = crate::dist::norm(a).max(1e-300);
                a.iter_mut().for_each(|x| *x /= norm);
            }
        } else {
            let s = self.actor.in_stride();
            let rows = self.ws_act.input_mut(n);
            for (r, o) in rows.chunks_exact_mut(s).zip(self.obs.chunks_exact(od)) {
                crate::nn::net::write_row(r, o);
            }
            self.actor.forward(&mut self.ws_act);
            let os = self.actor.out_stride();
            for (i, a) in self.actions.chunks_exact_mut(dim).enumerate() {
                unit(self.ws_act.output()[i * os..i * os + dim].iter().map(|&y| y as f64), a);
                if self.cfg.explore_noise > 0.0 {
                    standard_normals(&mut self.rng_policy, &mut self.eps);
                    self.eps.iter_mut().for_each(|e| *e *= self.cfg.explore_noise);
                    perturb(a, &self.eps);
                }
            }
        }
        self.venv.step(&self.actions, &mut self.out);
        self.venv.observe(&mut self.next_obs);
        for i in 0..n {
            if self.out.dones[i] {
                self.next_obs[i * od..(i + 1) * od].copy_from_slice(&self.out.terminal_obs[i * od..(i + 1) * od]);
                finished.push(self.out.scores[i]);
            }
        }
        self.normaliser.apply(&mut self.next_obs);
        for i in 0..n {
            self.record(i);
        }
        self.transitions += n as u64;
        if self.transitions >= self.cfg.warmup as u64 && self.replay.len >= self.cfg.batch {
            for _ in 0..self.cfg.updates_per_step {
                self.update();
            }
        }
    }

    /// Agent `i`'s decision into its pending returns, and every return it
    /// completes into the buffer (all of them when its episode ended).
    fn record(&mut self, i: usize) {
        let (od, dim) = (self.od, self.dim);
        let t = sac::Transition {
            obs: &self.obs[i * od..(i + 1) * od],
            action: &self.actions[i * dim..(i + 1) * dim],
            reward: self.out.rewards[i],
            next_obs: &self.next_obs[i * od..(i + 1) * od],
            done: self.out.dones[i],
        };
        sac::record_n_step(&mut self.pending[i], t, self.cfg.n_step, self.cfg.gamma, &mut self.replay);
    }

    /// One update of both critics; every `policy_delay`-th, of the actor and
    /// the targets too.
    fn update(&mut self) {
        self.sample_minibatch();
        self.compute_targets();
        self.update_critics();
        self.updates += 1;
        if self.updates.is_multiple_of(self.cfg.policy_delay as u64) {
            self.actor_gradient();
            self.actor_opt.step(&mut self.actor, &self.grad_actor, self.cfg.actor_lr, f64::INFINITY);
            self.update_targets();
        }
    }

    /// The minibatch: `o` into the actor's and the critics' rows, `o'` into
    /// the target actor's, `R` and `γᵏ` into `rewards` and `discounts`.
    fn sample_minibatch(&mut self) {
        let (b, od, dim) = (self.cfg.batch, self.od, self.dim);
        let (sa, sn, sc) = (self.actor.in_stride(), self.actor_target.in_stride(), self.critics[0].in_stride());
        let cur = self.ws_cur.input_mut(b);
        let next = self.ws_next.input_mut(b);
        let [c0, c1] = &mut self.ws_critic;
        let (c0, c1) = (c0.input_mut(b), c1.input_mut(b));
        for i in 0..b {
            let k = self.rng_replay.random_range(0..self.replay.len);
            let t = self.replay.get(k);
            let (o, rest) = t.split_at(od);
            let (a, rest) = rest.split_at(dim);
            let (r, discount, o2) = (rest[0], rest[1], &rest[2..]);
            sac::write_obs_row(&mut cur[i * sa..(i + 1) * sa], o);
            sac::write_obs_row(&mut next[i * sn..(i + 1) * sn], o2);
            sac::write_critic_row(&mut c0[i * sc..(i + 1) * sc], o, a.iter().copied());
            sac::write_critic_row(&mut c1[i * sc..(i + 1) * sc], o, a.iter().copied());
            self.rewards[i] = r as f64;
            self.discounts[i] = discount as f64;
        }
    }

    /// Clipped double-Q targets with target policy smoothing:
    /// `y = R + γᵏ min(Q₁'(o', ã'), Q₂'(o', ã'))`.
    fn compute_targets(&mut self) {
        let (b, od, dim) = (self.cfg.batch, self.od, self.dim);
        let (sn, sc) = (self.actor_target.in_stride(), self.targets[0].in_stride());
        self.actor_target.forward(&mut self.ws_next);
        let aos = self.actor_target.out_stride();
        for i in 0..b {
            let a = &mut self.next_actions[i * dim..(i + 1) * dim];
            unit(self.ws_next.output()[i * aos..i * aos + dim].iter().map(|&y| y as f64), a);
            let xi = &mut self.noise[i * dim..(i + 1) * dim];
            smoothing_noise(&mut self.rng_update, self.cfg.target_noise, self.cfg.noise_clip, xi);
            perturb(a, xi);
        }
        let next = self.ws_next.input_mut(b);
        for j in 0..2 {
            write_action_rows(&mut self.ws_target[j], next, &self.next_actions, b, sc, sn, od);
            self.targets[j].forward(&mut self.ws_target[j]);
        }
        let os = self.targets[0].out_stride();
        for i in 0..b {
            let q1 = self.ws_target[0].output()[i * os] as f64;
            let q2 = self.ws_target[1].output()[i * os] as f64;
            self.targets_y[i] = self.rewards[i] + self.discounts[i] * q1.min(q2);
        }
    }

    /// Both critics one Adam step down `½ mean (Qⱼ(o, a) − y)²`.
    fn update_critics(&mut self) {
        let b = self.cfg.batch;
        let inv_b = 1.0 / b as f64;
        let os = self.critics[0].out_stride();
        for j in 0..2 {
            self.critics[j].forward(&mut self.ws_critic[j]);
            for i in 0..b {
                let q = self.ws_critic[j].output()[i * os] as f64;
                self.ws_critic[j].d_out_mut()[i * os] = ((q - self.targets_y[i]) * inv_b) as f32;
            }
            self.critics[j].backward(&mut self.ws_critic[j], &mut self.grad_critic);
            self.critic_opts[j].step(&mut self.critics[j], &self.grad_critic, self.cfg.critic_lr, f64::INFINITY);
        }
    }

    /// The gradient of the actor's loss `−mean Q₁(o, μ(o))` on the
    /// minibatch's `o` into `grad_actor`; returns the loss.
    fn actor_gradient(&mut self) -> f64 {
        let (b, od, dim) = (self.cfg.batch, self.od, self.dim);
        let (sa, sc) = (self.actor.in_stride(), self.critics[0].in_stride());
        let inv_b = 1.0 / b as f64;
        self.actor.forward(&mut self.ws_cur);
        let aos = self.actor.out_stride();
        for i in 0..b {
            let u = self.ws_cur.output()[i * aos..i * aos + dim].iter().map(|&y| y as f64);
            self.u_norm[i] = unit(u, &mut self.mu[i * dim..(i + 1) * dim]);
        }
        let ws = &mut self.ws_critic[0];
        write_action_rows(ws, self.ws_cur.input_mut(b), &self.mu, b, sc, sa, od);
        self.critics[0].forward(ws);
        let os = self.critics[0].out_stride();
        let mut loss = 0.0;
        for i in 0..b {
            loss -= ws.output()[i * os] as f64 * inv_b;
            ws.d_out_mut()[i * os] = -inv_b as f32;
        }
        self.critics[0].backward(ws, &mut self.grad_critic);
        self.critics[0].input_grad(ws, &mut self.d_in);
        let mut d_u = [0.0; 3];
        for i in 0..b {
            let g = &self.d_in[i * (od + dim) + od..(i + 1) * (od + dim)];
            unit_backward(&self.mu[i * dim..(i + 1) * dim], self.u_norm[i], g, &mut d_u[..dim]);
            let row = &mut self.ws_cur.d_out_mut()[i * aos..i * aos + dim];
            for (r, &g) in row.iter_mut().zip(&d_u) {
                *r = g as f32;
            }
        }
        self.actor.backward(&mut self.ws_cur, &mut self.grad_actor);
        loss
    }

    /// Every target network a Polyak step towards its network.
    fn update_targets(&mut self) {
        let tau = self.cfg.tau;
        self.actor_target.polyak_towards(&self.actor, tau);
        for j in 0..2 {
            self.targets[j].polyak_towards(&self.critics[j], tau);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvConfig;

    fn small(env: EnvName) -> Td3Config {
        Td3Config { norm_samples: 1000, warmup: 300, batch: 64, buffer: 500, n_envs: 4, ..Td3Config::preset(env) }
    }

    fn run(l: &mut Td3Learner, steps: usize) -> Vec<f64> {
        let mut finished = Vec::new();
        for _ in 0..steps {
            l.step(&mut finished);
        }
        finished
    }

    fn tgv() -> Environment {
        Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap()
    }

    /// A learner past its warm-up, with a full minibatch to draw.
    fn warm(cfg: Td3Config, env: &Environment) -> Td3Learner {
        let mut l = Td3Learner::new(cfg, env, 5);
        run(&mut l, 100);
        assert!(l.updates > 0);
        l
    }

    fn params(net: &Net) -> Vec<f64> {
        net.to_mlp().params
    }

    /// A network with no hidden layer, `y = W x + b`, of the given weights
    /// (row-major, then the biases).
    fn linear(n_in: usize, n_out: usize, weights: &[f64]) -> Net {
        assert_eq!(weights.len(), n_out * (n_in + 1));
        Net::from_mlp(&Mlp { sizes: vec![n_in, n_out], params: weights.to_vec() })
    }

    #[test]
    fn the_target_is_the_clipped_double_q_of_the_smoothed_target_action() {
        // A linear target actor and linear target critics, so that every
        // number is computed here by hand in f64.
        let env = tgv();
        let mut l = warm(small(EnvName::Tgv), &env);
        let (od, dim, b) = (l.od, l.dim, l.cfg.batch);
        let actor_w = [0.7, -0.2, 0.1, 0.4, 0.9, -0.3];
        let critic_w = [[0.5, -1.0, 2.0, 0.25, 0.1], [-0.5, 1.5, -1.0, 3.0, -0.2]];
        l.actor_target = linear(od, dim, &actor_w);
        l.targets = [linear(od + dim, 1, &critic_w[0]), linear(od + dim, 1, &critic_w[1])];
        l.ws_next = l.actor_target.workspace(b);
        l.ws_target = [l.targets[0].workspace(b), l.targets[1].workspace(b)];
        l.sample_minibatch();
        // The o' rows, read back as f64 from the target actor's inputs.
        let sn = l.actor_target.in_stride();
        let next: Vec<Vec<f64>> =
            (0..b).map(|i| l.ws_next.input_mut(b)[i * sn..i * sn + od].iter().map(|&x| x as f64).collect()).collect();
        l.compute_targets();
        let mut smaller = [0, 0];
        for (i, o2) in next.iter().enumerate() {
            // μ'(o') = u/|u|, u = W o' + b.
            let u: Vec<f64> = (0..dim)
                .map(|k| (0..od).map(|m| actor_w[k * od + m] * o2[m]).sum::<f64>() + actor_w[dim * od + k])
                .collect();
            let un = crate::dist::norm(&u);
            let xi = &l.noise[i * dim..(i + 1) * dim];
            let x: Vec<f64> = (0..dim).map(|k| u[k] / un + xi[k]).collect();
            let xn = crate::dist::norm(&x);
            let a: Vec<f64> = x.iter().map(|x| x / xn).collect();
            for k in 0..dim {
                assert!((a[k] - l.next_actions[i * dim + k]).abs() < 1e-5, "row {i}: ã' {a:?}");
            }
            let input: Vec<f64> = o2.iter().chain(&a).copied().collect();
            let q = |w: &[f64; 5]| input.iter().zip(w).map(|(x, w)| x * w).sum::<f64>() + w[4];
            let (q1, q2) = (q(&critic_w[0]), q(&critic_w[1]));
            smaller[usize::from(q2 < q1)] += 1;
            let want = l.rewards[i] + l.discounts[i] * q1.min(q2);
            assert!(
                (l.targets_y[i] - want).abs() < 1e-4 * (1.0 + want.abs()),
                "row {i}: y {} vs {want}",
                l.targets_y[i]
            );
        }
        // Each critic was the smaller on some rows: the min was exercised both ways.
        assert!(smaller[0] > 0 && smaller[1] > 0, "{smaller:?}");
        assert!(l.discounts.iter().all(|&d| d == 0.99f32 as f64));
    }

    #[test]
    fn the_smoothing_noise_is_clipped() {
        let mut r = rng::stream(1, 2);
        let mut xi = vec![0.0; 10_000];
        smoothing_noise(&mut r, 0.2, 0.5, &mut xi);
        assert!(xi.iter().all(|x| x.abs() <= 0.5));
        // At σ = 0.2 the clip at 2.5σ binds on about 1.2% of the draws.
        let clipped = xi.iter().filter(|x| x.abs() == 0.5).count();
        assert!((50..250).contains(&clipped), "{clipped} clipped");
        // The unclipped ones are σ times the standard normals of the same stream.
        let mut r = rng::stream(1, 2);
        let mut e = vec![0.0; 10_000];
        standard_normals(&mut r, &mut e);
        for (x, e) in xi.iter().zip(&e) {
            assert_eq!(*x, (0.2 * e).clamp(-0.5, 0.5));
        }
        // Inside the learner, with a wide noise: every component within the clip.
        let env = tgv();
        let cfg = Td3Config { target_noise: 5.0, noise_clip: 0.3, ..small(EnvName::Tgv) };
        let l = warm(cfg, &env);
        assert!(l.noise.iter().all(|x| x.abs() <= 0.3));
        assert!(l.noise.iter().filter(|x| x.abs() == 0.3).count() > l.noise.len() / 2);
        // No smoothing at σ = 0: the target action is μ'(o') itself.
        let cfg = Td3Config { target_noise: 0.0, ..small(EnvName::Tgv) };
        let l = warm(cfg, &env);
        assert!(l.noise.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn the_actor_and_the_targets_move_every_policy_delay_critic_updates() {
        let env = tgv();
        for delay in [1, 2, 3] {
            let mut l = warm(Td3Config { policy_delay: delay, ..small(EnvName::Tgv) }, &env);
            let first = l.updates;
            let (mut actor_moves, mut target_moves) = (0, 0);
            for _ in 0..12 {
                let before = (params(&l.actor), params(&l.actor_target), params(&l.critics[0]), params(&l.targets[1]));
                l.update();
                let moved = [
                    params(&l.actor) != before.0,
                    params(&l.actor_target) != before.1,
                    params(&l.critics[0]) != before.2,
                    params(&l.targets[1]) != before.3,
                ];
                let due = l.updates.is_multiple_of(delay as u64);
                assert_eq!(moved, [due, due, true, due], "delay {delay}, update {}", l.updates);
                actor_moves += usize::from(moved[0]);
                target_moves += usize::from(moved[1]);
            }
            assert_eq!(l.updates, first + 12);
            assert_eq!((actor_moves, target_moves), (12 / delay, 12 / delay), "delay {delay}");
        }
    }

    #[test]
    fn the_targets_follow_by_the_polyak_average() {
        let env = tgv();
        let mut l = warm(Td3Config { tau: 0.3, ..small(EnvName::Tgv) }, &env);
        let pairs = |l: &Td3Learner| {
            [
                (params(&l.actor_target), params(&l.actor)),
                (params(&l.targets[0]), params(&l.critics[0])),
                (params(&l.targets[1]), params(&l.critics[1])),
            ]
        };
        let before = pairs(&l);
        assert!(before.iter().all(|(t, o)| t != o), "the targets trail their networks");
        l.update_targets();
        for ((target, online), (after, _)) in before.iter().zip(pairs(&l)) {
            for ((&t, &o), &a) in target.iter().zip(online).zip(&after) {
                let want = 0.7 * t + 0.3 * o;
                assert!((a - want).abs() <= 1e-6 * (1.0 + want.abs()), "{a} vs {want}");
            }
        }
        // τ = 1 copies, τ = 0 keeps.
        l.cfg.tau = 1.0;
        l.update_targets();
        assert!(pairs(&l).iter().all(|(t, o)| t == o));
        let kept = pairs(&l);
        l.update_critics();
        l.cfg.tau = 0.0;
        l.update_targets();
        assert_eq!(pairs(&l)[1].0, kept[1].0);
    }

    #[test]
    fn the_actors_gradient_matches_finite_differences() {
        // L(θ) = −(1/b) Σ Q₁(o, u_θ(o)/|u_θ(o)|), in f64 with the reference
        // networks, against the f32 gradient the learner descends.
        for name in [EnvName::Tgv, EnvName::Abc] {
            let env = Environment::analytic(EnvConfig::preset(name)).unwrap();
            let cfg = Td3Config { batch: 16, ..small(name) };
            let mut l = warm(cfg, &env);
            let (od, dim, b) = (l.od, l.dim, l.cfg.batch);
            l.sample_minibatch();
            let sa = l.actor.in_stride();
            let obs: Vec<f64> = (0..b)
                .flat_map(|i| l.ws_cur.input_mut(b)[i * sa..i * sa + od].iter().map(|&x| x as f64).collect::<Vec<_>>())
                .collect();
            let loss_f32 = l.actor_gradient();
            let grad = l.actor.unpack(&l.grad_actor);
            let (actor, critic) = (l.actor.to_mlp(), l.critics[0].to_mlp());
            let loss = |actor: &Mlp| {
                let mut ws = crate::nn::Workspace::default();
                let u = actor.forward(&obs, b, &mut ws).to_vec();
                let mut input = Vec::new();
                for i in 0..b {
                    let mut mu = vec![0.0; dim];
                    unit(u[i * dim..(i + 1) * dim].iter().copied(), &mut mu);
                    input.extend_from_slice(&obs[i * od..(i + 1) * od]);
                    input.extend(mu);
                }
                -critic.forward(&input, b, &mut ws).iter().sum::<f64>() / b as f64
            };
            assert!((loss(&actor) - loss_f32).abs() < 1e-4, "{name}: loss");
            let max = grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
            assert!(max > 1e-4, "{name}: a gradient to check");
            let h = 1e-5;
            let n = actor.params.len();
            // Every parameter of the last layer and a spread of the others.
            let last = n - (ACTOR_HIDDEN[1] + 1) * dim;
            for j in (0..last).step_by(23).chain(last..n) {
                let (mut p, mut m) = (actor.clone(), actor.clone());
                p.params[j] += h;
                m.params[j] -= h;
                let fd = (loss(&p) - loss(&m)) / (2.0 * h);
                assert!((fd - grad[j]).abs() < 2e-3 * max + 1e-6, "{name} param {j}: {} vs {fd} (max {max})", grad[j]);
            }
        }
    }

    #[test]
    fn the_saved_policy_swims_along_the_actors_direction() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Abc)).unwrap();
        let mut l = Td3Learner::new(small(EnvName::Abc), &env, 3);
        run(&mut l, 100);
        let Agent::Actor { normaliser, actor } = l.agent() else { panic!("TD3 gives an actor") };
        assert_eq!(actor.sizes, vec![3, ACTOR_HIDDEN[0], ACTOR_HIDDEN[1], 3]);
        let obs = [0.3, -1.0, 2.0];
        let mut x = obs.to_vec();
        normaliser.apply(&mut x);
        let u = actor.forward(&x, 1, &mut crate::nn::Workspace::default()).to_vec();
        let mut dir = [0.0; 3];
        l.agent().policy(3).act(&obs, &mut dir);
        let mut mu = [0.0; 3];
        unit(u.iter().copied(), &mut mu);
        for k in 0..3 {
            assert!((dir[k] - mu[k]).abs() < 1e-12, "{dir:?} vs {mu:?}");
        }
        // With no exploration noise, the agents swim along the actor's direction.
        let mut l = Td3Learner::new(Td3Config { explore_noise: 0.0, warmup: 0, ..small(EnvName::Abc) }, &env, 3);
        l.venv.observe(&mut l.obs);
        let mut o = l.obs.clone();
        run(&mut l, 1);
        l.normaliser.apply(&mut o);
        let u = l.actor.to_mlp().forward(&o, 4, &mut crate::nn::Workspace::default()).to_vec();
        for i in 0..4 {
            unit(u[i * 3..(i + 1) * 3].iter().copied(), &mut mu);
            for k in 0..3 {
                assert!((l.actions[i * 3 + k] - mu[k]).abs() < 1e-6, "agent {i}");
            }
        }
    }

    #[test]
    fn same_seed_same_run_and_a_resumed_run_is_bit_identical() {
        for (name, n_step, delay) in [(EnvName::Tgv, 1, 2), (EnvName::Abc, 1, 3), (EnvName::Tgv, 3, 2)] {
            // Short episodes, so that scores finish before and after the checkpoint.
            let env = Environment::analytic(EnvConfig { decisions: 40, ..EnvConfig::preset(name) }).unwrap();
            let cfg = Td3Config { n_step, policy_delay: delay, ..small(name) };
            // Past the warm-up and round the ring buffer (4 agents × 150 > 500).
            let mut a = Td3Learner::new(cfg.clone(), &env, 7);
            let scores_a = run(&mut a, 150);
            let mut twin = Td3Learner::new(cfg.clone(), &env, 7);
            assert_eq!(run(&mut twin, 150), scores_a, "{name}: the same seed, the same scores");
            assert_eq!(twin.save(), a.save(), "{name}: the same seed, the same state");
            let mut b = Td3Learner::new(cfg.clone(), &env, 7);
            let first = run(&mut b, 91);
            let before = first.len();
            // Between two actor updates: the checkpoint must carry the count.
            assert!(!b.updates.is_multiple_of(delay as u64), "{name}: {} updates", b.updates);
            let saved = serde_json::to_vec(&b.save()).unwrap();
            let mut c = Td3Learner::restore(cfg.clone(), &env, 7, serde_json::from_slice(&saved).unwrap()).unwrap();
            let rest = run(&mut c, 59);
            let scores_c: Vec<f64> = first.into_iter().chain(rest).collect();
            assert!(before >= 4 && scores_a.len() > before, "{name}: episodes on both sides");
            assert_eq!(scores_a, scores_c, "{name}: episode scores");
            assert_eq!(a.save(), c.save(), "{name}: learner state");
            assert!(a.replay.len == cfg.buffer && a.transitions > cfg.buffer as u64, "{name}: the ring wrapped");
            // Another seed learns otherwise; every network has learned, the targets trail.
            let mut d = Td3Learner::new(cfg.clone(), &env, 8);
            run(&mut d, 150);
            assert_ne!(a.save(), d.save());
            assert_ne!(a.critics[0], a.targets[0]);
            assert_ne!(a.actor, a.actor_target);
        }
    }

    #[test]
    fn n_step_returns_sum_the_discounted_rewards_up_to_the_episode_end() {
        let env = tgv();
        let cfg = Td3Config { n_envs: 1, n_step: 3, gamma: 0.5, ..small(EnvName::Tgv) };
        let mut l = Td3Learner::new(cfg, &env, 1);
        l.out = StepOutput { rewards: vec![0.0], dones: vec![false], scores: vec![0.0], terminal_obs: vec![0.0; 2] };
        // Decisions t = 0..5 with r = 1, 2, 4, 8, 16; the episode ends after the fifth.
        for t in 0..5 {
            l.obs = vec![t as f64, 0.0];
            l.actions = vec![1.0, 0.0];
            l.next_obs = vec![t as f64 + 1.0, 0.0];
            l.out.rewards[0] = (1 << t) as f64;
            l.out.dones[0] = t == 4;
            l.record(0);
        }
        let want = [(0.0, 3.0, 0.125, 3.0), (1.0, 6.0, 0.125, 4.0), (2.0, 12.0, 0.125, 5.0), (3.0, 16.0, 0.25, 5.0)];
        let want = want.into_iter().chain([(4.0, 16.0, 0.5, 5.0)]);
        for (k, (o, r, d, o2)) in want.enumerate() {
            let row = l.replay.get(k);
            assert_eq!((row[0], row[4], row[5], row[6]), (o, r, d, o2), "row {k}: {row:?}");
        }
        assert_eq!(l.replay.len, 5);
        assert!(l.pending[0].is_empty());
    }

    #[test]
    fn damaged_checkpoints_are_refused() {
        let env = tgv();
        let cfg = small(EnvName::Tgv);
        let good = Td3Learner::new(cfg.clone(), &env, 1).save();
        let mut v = good.clone();
        v["replay"]["len"] = serde_json::json!(3);
        let e = Td3Learner::restore(cfg.clone(), &env, 1, v).err().unwrap();
        assert!(e.contains("replay buffer of 3"), "{e}");
        let mut v = good.clone();
        v["critic_opts"][1]["m"] = serde_json::json!([]);
        assert!(Td3Learner::restore(cfg.clone(), &env, 1, v).is_err());
        let mut v = good.clone();
        v["actor_target"] = v["critics"][0].clone();
        let e = Td3Learner::restore(cfg.clone(), &env, 1, v).err().unwrap();
        assert!(e.contains("actor of the wrong shape"), "{e}");
        let mut v = good.clone();
        v.as_object_mut().unwrap().remove("updates");
        assert!(Td3Learner::restore(cfg.clone(), &env, 1, v).is_err());
        let abc = Environment::analytic(EnvConfig::preset(EnvName::Abc)).unwrap();
        assert!(Td3Learner::restore(Td3Config { n_envs: 4, ..cfg.clone() }, &abc, 1, good.clone()).is_err());
        assert!(Td3Learner::restore(Td3Config { n_envs: 5, ..cfg }, &env, 1, good).is_err());
    }

    #[test]
    fn td3_climbs_in_tgv() {
        // Not a benchmark: a few hundred episodes must lift the deterministic
        // policy above its start and above the naive swimmer.
        let env = tgv();
        let cfg = Td3Config { norm_samples: 10_000, ..Td3Config::preset(EnvName::Tgv) };
        let mut l = Td3Learner::new(cfg, &env, 0);
        let judge = |l: &Td3Learner| {
            let policy = l.agent().policy(2);
            let c = crate::eval::EvalConfig { episodes: 200, seed: 5, ..Default::default() };
            crate::eval::evaluate(&env, policy.as_ref(), &c).mean
        };
        let start = judge(&l);
        // 300 episodes of 40 decisions, 10 agents.
        run(&mut l, 1200);
        let end = judge(&l);
        let c = crate::eval::EvalConfig { episodes: 200, seed: 5, ..Default::default() };
        let naive = crate::eval::evaluate(&env, &crate::policy::Naive, &c).mean;
        assert!(end > start + 0.2 && end > naive + 0.1, "TD3 TGV: {start} → {end} after 300 episodes (naive {naive})");
    }
}
