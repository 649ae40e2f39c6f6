//! Soft actor–critic (Haarnoja et al. 2018, "Soft actor-critic algorithms
//! and applications", the version with twin critics and a tuned entropy
//! weight) for direction actions.
//!
//! - The actor outputs a reparameterised direction, the projected normal of
//!   [`crate::dist::projected`]: `a = x/|x|` with `x = μ + σ ε`, `|μ| = 1`.
//! - Two critics `Q₁, Q₂(o, a)` take the normalised observation and the unit
//!   direction; each has a target network that follows it by Polyak
//!   averaging (`τ`). The TD target is `r + γ (min Qⱼ'(o', a') − α log π(a'|o'))`
//!   with `a'` drawn from the current actor. An episode ends by the clock, so
//!   its last transition bootstraps from the observation it ended in (a
//!   truncation, as in PPO and A2C).
//! - The actor descends `α log π(ã|o) − min Qⱼ(o, ã)` through the draw `ã`
//!   (the critics' input gradients, [`Net::input_grad`]); `log α` descends
//!   `−α (log π + H̄)` towards the target entropy `H̄`.
//! - `n_envs` agents step together; after each decision of all of them,
//!   `updates_per_step` updates run on minibatches drawn uniformly from a
//!   replay buffer (a ring of the last `buffer` transitions). The first
//!   `warmup` transitions swim in uniformly random directions.
//! - With `n_step = n > 1` a stored transition is `(oₜ, aₜ, Σₖ γᵏ rₜ₊ₖ, γⁿ,
//!   oₜ₊ₙ)` over the next `n` decisions of the same agent (fewer at the end
//!   of its episode), and the TD target bootstraps with that `γⁿ`. The
//!   entropy terms of the intermediate decisions are left out, as in the
//!   usual n-step SAC. Each agent's last `n − 1` decisions wait in the
//!   checkpoint until their return is complete.
//!
//! The buffer holds network inputs, in `f32` (what the networks read; the
//! reward, too, is rounded to `f32`), and goes into checkpoints as the bits
//! of those numbers, so a resumed run draws the same minibatches from the
//! same data and stays bit-identical. Every random draw comes from one of the
//! learner's three streams (actions, minibatch indices, update noise).

use rand::Rng as _;

use crate::agent::Agent;
use crate::algo::{Bound, ACTOR_HIDDEN, CRITIC_HIDDEN, MAX_LEARNING_RATE, MAX_REAL};
use crate::dist::projected::{self, Draw};
use crate::env::{EnvName, Environment, PaperEnv};
use crate::nn::net::Workspace;
use crate::nn::{Adam, Adam32, Buf, LastLayerInit, Mlp, Net};
use crate::normalise::{sample_observations, Normaliser};
use crate::rng::{self, Rng};
use crate::vecenv::{AutoReset, StepOutput, VecEnvState, VecEnvironment};

/// Largest replay buffer, in transitions (Haarnoja et al.'s 10⁶; a
/// checkpoint then holds about 100 MB of it).
pub const MAX_BUFFER: usize = 1_000_000;
/// Largest minibatch.
pub const MAX_BATCH: usize = 4096;
/// Most updates after one decision of every agent.
pub const MAX_UPDATES_PER_STEP: usize = 64;
/// Longest n-step return.
pub const MAX_N_STEP: usize = 100;

/// SAC hyperparameters. The paper has no SAC; the defaults are Haarnoja et
/// al.'s (2018, Table 1) where they have one, and the paper's (Table A1) for
/// the networks, so that SAC and PPO differ by the algorithm alone.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SacConfig {
    /// Actor learning rate. Default: 3e-4 (Haarnoja et al.).
    pub actor_lr: f64,
    /// Learning rate of both critics. Default: 3e-4 (Haarnoja et al.).
    pub critic_lr: f64,
    /// Learning rate of `log α`. Default: 3e-4 (Haarnoja et al.).
    pub alpha_lr: f64,
    /// Discount factor γ. Default: 0.99 (Haarnoja et al.; PPO's too).
    pub gamma: f64,
    /// Polyak rate τ of the target critics. Default: 0.005 (Haarnoja et al.).
    pub tau: f64,
    /// Minibatch size. Default: 256 (Haarnoja et al.).
    pub batch: usize,
    /// Replay buffer capacity, in transitions. Default: 10⁵ (Haarnoja et
    /// al. use 10⁶; 10⁵ is 2500 TGV or 500 ABC episodes, and keeps a
    /// checkpoint near 10 MB).
    pub buffer: usize,
    /// Agents stepped together. Default: 10 (not in Haarnoja et al., who
    /// step one).
    pub n_envs: usize,
    /// Gradient updates after each decision of all `n_envs` agents.
    /// Default: 10 in ABC and TURB, one update per transition (Haarnoja et
    /// al.); 1 in TGV, one per ten transitions, where more did no better
    /// (docs/science.md §4).
    pub updates_per_step: usize,
    /// Transitions swum in uniformly random directions before the first
    /// update (at least `batch`). Default: 2000 (50 TGV episodes, 10 ABC).
    pub warmup: usize,
    /// Initial entropy weight α. Default: 0.01 (not in Haarnoja et al.,
    /// who start at 1: rewards here are ~0.1–0.4 per decision, and from
    /// 0.1 already the entropy term drove TGV's σ to its bound, the swimming
    /// policy staying near uniform; docs/science.md §4).
    pub alpha_init: f64,
    /// Target entropy H̄ of the pre-image, in nats. Default: −dim(action)
    /// (Haarnoja et al.): −2 on the circle, −3 on the sphere, i.e. σ ≈ 0.09.
    pub target_entropy: f64,
    /// Decisions summed in a stored return before it bootstraps. Default: 1
    /// (Haarnoja et al.'s one-step target).
    pub n_step: usize,
    /// Adam's ε. Default: 1e-8 (Adam's own default).
    pub adam_eps: f64,
    /// Observations sampled for the feature scaler. Default: 10⁶ (as PPO, docs/science.md §4).
    pub norm_samples: usize,
}

impl SacConfig {
    pub fn preset(env: EnvName) -> Self {
        Self {
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            alpha_lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            batch: 256,
            buffer: 100_000,
            n_envs: 10,
            updates_per_step: if env.learners() == PaperEnv::Tgv { 1 } else { 10 },
            warmup: 2000,
            alpha_init: 0.01,
            target_entropy: -(env.dim() as f64),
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
    /// Overrides of [`SacConfig`].
    pub struct SacOverrides for SacConfig {
        /// Actor learning rate.
        actor_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE),
        /// Learning rate of both critics.
        critic_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE),
        /// Learning rate of `log α`.
        alpha_lr: f64 = Bound::real(0.0, MAX_LEARNING_RATE),
        /// Discount factor γ.
        gamma: f64 = Bound::real(0.0, 1.0),
        /// Polyak rate τ of the target critics.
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
        /// Initial entropy weight α.
        alpha_init: f64 = Bound::above(0.0, MAX_REAL),
        /// Target entropy of the pre-image, in nats.
        target_entropy: f64 = Bound::real(-100.0, 100.0),
        /// Decisions summed in a stored return.
        n_step: usize = Bound::int(1, MAX_N_STEP as u64),
        /// Adam's ε.
        adam_eps: f64 = Bound::above(0.0, MAX_REAL),
        /// Observations sampled for the feature scaler.
        norm_samples: usize = Bound::int(2, 100_000_000),
    }
}

/// One agent's decision, as [`record_n_step`] takes it.
pub(super) struct Transition<'a> {
    pub obs: &'a [f64],
    pub action: &'a [f64],
    pub reward: f64,
    pub next_obs: &'a [f64],
    pub done: bool,
}

/// A decision into an agent's pending returns `p` (rows of observation,
/// action and reward), and every `n_step` return it completes into `replay`
/// as a row `(o, a, R, γᵏ, o')` (all of them when its episode ended): the
/// n-step bookkeeping SAC and TD3 share.
pub(super) fn record_n_step(
    p: &mut std::collections::VecDeque<f64>,
    t: Transition<'_>,
    n_step: usize,
    gamma: f64,
    replay: &mut Replay,
) {
    let (od, dim) = (t.obs.len(), t.action.len());
    let entry = od + dim + 1;
    p.extend(t.obs);
    p.extend(t.action);
    p.push_back(t.reward);
    while p.len() / entry == n_step || (t.done && !p.is_empty()) {
        // The oldest decision's return over every decision after it.
        let k = p.len() / entry;
        let (mut ret, mut discount) = (0.0, 1.0);
        for j in 0..k {
            ret += discount * p[j * entry + od + dim];
            discount *= gamma;
        }
        let row =
            p.iter().take(od + dim).copied().chain([ret, discount]).chain(t.next_obs.iter().copied()).map(|x| x as f32);
        replay.push(row);
        p.drain(..entry);
    }
}

/// The replay buffer: a ring of rows `[o, a, R, discount, o']` of `f32`.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Replay {
    capacity: usize,
    row: usize,
    /// Where the next transition goes.
    next: usize,
    pub(super) len: usize,
    data: Vec<f32>,
}

/// The buffer in a checkpoint: its rows as `f32` bits (exact, and shorter
/// than decimal).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(super) struct SavedReplay {
    next: usize,
    len: usize,
    bits: Vec<u32>,
}

impl Replay {
    pub(super) fn new(capacity: usize, row: usize) -> Self {
        Self { capacity, row, next: 0, len: 0, data: Vec::new() }
    }

    pub(super) fn push(&mut self, values: impl Iterator<Item = f32>) {
        let start = self.next * self.row;
        if start == self.data.len() {
            self.data.extend(values);
        } else {
            for (d, v) in self.data[start..start + self.row].iter_mut().zip(values) {
                *d = v;
            }
        }
        debug_assert_eq!(self.data.len() % self.row, 0);
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    pub(super) fn get(&self, i: usize) -> &[f32] {
        &self.data[i * self.row..(i + 1) * self.row]
    }

    pub(super) fn save(&self) -> SavedReplay {
        SavedReplay { next: self.next, len: self.len, bits: self.data.iter().map(|x| x.to_bits()).collect() }
    }

    pub(super) fn restore(capacity: usize, row: usize, s: SavedReplay) -> Result<Self, String> {
        if s.len > capacity || s.next >= capacity.max(1) || s.bits.len() != s.len * row {
            return Err(format!(
                "replay buffer of {} transitions ({} values, next {}) does not fit a capacity of {capacity} rows of {row}",
                s.len,
                s.bits.len(),
                s.next
            ));
        }
        if s.len < capacity && s.next != s.len {
            return Err(format!("replay buffer of {} transitions not yet full but next = {}", s.len, s.next));
        }
        let data: Vec<f32> = s.bits.into_iter().map(f32::from_bits).collect();
        if data.iter().any(|x| !x.is_finite()) {
            return Err("non-finite value in the replay buffer".into());
        }
        Ok(Self { capacity, row, next: s.next, len: s.len, data })
    }
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Saved {
    normaliser: Normaliser,
    actor: Mlp,
    critics: [Mlp; 2],
    targets: [Mlp; 2],
    actor_opt: Adam,
    critic_opts: [Adam; 2],
    log_alpha: f64,
    alpha_opt: Adam,
    rng_policy: Rng,
    rng_replay: Rng,
    rng_update: Rng,
    transitions: u64,
    replay: SavedReplay,
    /// Per agent, its decisions whose n-step return is not complete yet,
    /// each `[o, a, r]` (at most `n_step − 1` of them between decisions).
    pending: Vec<Vec<f64>>,
    env: VecEnvState,
}

pub struct SacLearner {
    cfg: SacConfig,
    dim: usize,
    od: usize,
    venv: Box<dyn VecEnvironment>,
    normaliser: Normaliser,
    actor: Net,
    critics: [Net; 2],
    targets: [Net; 2],
    actor_opt: Adam32,
    critic_opts: [Adam32; 2],
    log_alpha: f64,
    alpha_opt: Adam,
    rng_policy: Rng,
    rng_replay: Rng,
    rng_update: Rng,
    transitions: u64,
    replay: Replay,
    pending: Vec<std::collections::VecDeque<f64>>,
    // Scratch, sized once.
    obs: Vec<f64>,
    next_obs: Vec<f64>,
    actions: Vec<f64>,
    eps: Vec<f64>,
    raw: Vec<f64>,
    draws: Vec<Draw>,
    rewards: Vec<f64>,
    /// The bootstrap factor `γᵏ` of each minibatch row.
    discounts: Vec<f64>,
    targets_y: Vec<f64>,
    q: [Vec<f64>; 2],
    d_raw: Vec<f64>,
    d_in: Vec<f64>,
    d_action: Vec<f64>,
    out: StepOutput,
    /// The actor on the agents' observations, on the minibatch's `o` and on its `o'`.
    ws_act: Workspace,
    ws_cur: Workspace,
    ws_next: Workspace,
    ws_critic: [Workspace; 2],
    ws_target: [Workspace; 2],
    grad_actor: Buf,
    grad_critic: Buf,
}

/// The actor's first `dim` outputs (the mean direction's `u`) as a network
/// of their own: the saved, deterministic policy swims along `u/|u|`.
fn mean_actor(actor: &Mlp, dim: usize) -> Mlp {
    let s = &actor.sizes;
    let (n_in, n_out) = (s[s.len() - 2], s[s.len() - 1]);
    let last = actor.params.len() - (n_in * n_out + n_out);
    let mut params = actor.params[..last].to_vec();
    params.extend_from_slice(&actor.params[last..last + dim * n_in]);
    params.extend_from_slice(&actor.params[last + n_in * n_out..last + n_in * n_out + dim]);
    let mut sizes = s.clone();
    *sizes.last_mut().unwrap() = dim;
    Mlp { sizes, params }
}

/// Floats in a buffer row: `o, a, R, discount, o'`.
pub(super) fn row_len(od: usize, dim: usize) -> usize {
    2 * od + dim + 2
}

/// Write `[o, a]` into a critic input row (then 1, then zeros).
pub(super) fn write_critic_row(row: &mut [f32], obs: &[f32], action: impl Iterator<Item = f32>) {
    let n = obs.len();
    row[..n].copy_from_slice(obs);
    let mut k = n;
    for a in action {
        row[k] = a;
        k += 1;
    }
    row[k] = 1.0;
    row[k + 1..].fill(0.0);
}

/// Write `[o, ã]` rows of `b` samples into both workspaces' inputs: the
/// observations from the actor's input rows `obs` (stride `sa`, `od` values
/// each), the actions from `draws`.
fn write_drawn_rows(wss: &mut [Workspace; 2], obs: &[f32], draws: &[Draw], b: usize, sc: usize, sa: usize, od: usize) {
    for ws in wss {
        let rows = ws.input_mut(b);
        for i in 0..b {
            let a = draws[i].action().iter().map(|&x| x as f32);
            write_critic_row(&mut rows[i * sc..(i + 1) * sc], &obs[i * sa..i * sa + od], a);
        }
    }
}

/// Write observation values into an actor input row.
pub(super) fn write_obs_row(row: &mut [f32], obs: &[f32]) {
    let n = obs.len();
    row[..n].copy_from_slice(obs);
    row[n] = 1.0;
    row[n + 1..].fill(0.0);
}

impl SacLearner {
    pub fn new(cfg: SacConfig, env: &Environment, seed: u64) -> Self {
        let (od, dim) = (env.config.obs_dim(), env.config.dim());
        let samples = sample_observations(env, cfg.norm_samples, rng::mix64(seed ^ rng::purpose::NORMALISER));
        let mut init = rng::stream(seed, rng::purpose::INIT);
        let actor = Mlp::new(&[od, ACTOR_HIDDEN[0], ACTOR_HIDDEN[1], dim + 1], LastLayerInit::Glorot, &mut init);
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
            actor,
            targets: critics.clone(),
            critics,
            log_alpha: cfg.alpha_init.ln(),
            alpha_opt: Adam::new(1, cfg.adam_eps),
            rng_policy: rng::stream(seed, rng::purpose::POLICY),
            rng_replay: rng::stream(seed, rng::purpose::REPLAY),
            rng_update: rng::stream(seed, rng::purpose::UPDATE_NOISE),
            transitions: 0,
            replay: Replay::new(cfg.buffer, row_len(od, dim)).save(),
            pending: vec![Vec::new(); cfg.n_envs],
            env: env.vec_env(cfg.n_envs, AutoReset::On, seed).state(),
        };
        Self::assemble(cfg, env, seed, s).expect("a new SAC learner is consistent")
    }

    pub fn restore(cfg: SacConfig, env: &Environment, seed: u64, saved: serde_json::Value) -> Result<Self, String> {
        let s: Saved = serde_json::from_value(saved).map_err(|e| e.to_string())?;
        let (od, dim) = (env.config.obs_dim(), env.config.dim());
        s.normaliser.validate(od)?;
        s.actor.validate()?;
        if s.actor.n_in() != od || s.actor.n_out() != dim + 1 {
            return Err("actor of the wrong shape for this environment".into());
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
        if s.alpha_opt.m.len() != 1 || s.alpha_opt.v.len() != 1 || !s.log_alpha.is_finite() {
            return Err("entropy weight or its optimiser damaged".into());
        }
        if s.env.positions.len() != cfg.n_envs {
            return Err("checkpoint of another number of agents".into());
        }
        Self::assemble(cfg, env, seed, s)
    }

    fn assemble(cfg: SacConfig, env: &Environment, seed: u64, s: Saved) -> Result<Self, String> {
        let mut venv = env.vec_env(cfg.n_envs, AutoReset::On, seed);
        venv.restore(&s.env);
        let (n, od, dim, b) = (cfg.n_envs, venv.obs_dim(), venv.act_dim(), cfg.batch);
        let replay = Replay::restore(cfg.buffer, row_len(od, dim), s.replay)?;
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
        let critics = [Net::from_mlp(&s.critics[0]), Net::from_mlp(&s.critics[1])];
        let targets = [Net::from_mlp(&s.targets[0]), Net::from_mlp(&s.targets[1])];
        let rows = n.max(b);
        Ok(Self {
            dim,
            od,
            obs: vec![0.0; n * od],
            next_obs: vec![0.0; n * od],
            actions: vec![0.0; n * dim],
            eps: vec![0.0; dim],
            raw: vec![0.0; rows * (dim + 1)],
            draws: vec![Draw::default(); rows],
            rewards: vec![0.0; b],
            discounts: vec![0.0; b],
            targets_y: vec![0.0; b],
            q: [vec![0.0; b], vec![0.0; b]],
            d_raw: vec![0.0; dim + 1],
            d_in: vec![0.0; b * (od + dim)],
            d_action: vec![0.0; b * dim],
            out: StepOutput::default(),
            ws_act: actor.workspace(n),
            ws_cur: actor.workspace(b),
            ws_next: actor.workspace(b),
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
            critics,
            targets,
            log_alpha: s.log_alpha,
            alpha_opt: s.alpha_opt,
            rng_policy: s.rng_policy,
            rng_replay: s.rng_replay,
            rng_update: s.rng_update,
            transitions: s.transitions,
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
            critics: [self.critics[0].to_mlp(), self.critics[1].to_mlp()],
            targets: [self.targets[0].to_mlp(), self.targets[1].to_mlp()],
            actor_opt: self.actor_opt.to_adam(&self.actor),
            critic_opts: [self.critic_opts[0].to_adam(&self.critics[0]), self.critic_opts[1].to_adam(&self.critics[1])],
            log_alpha: self.log_alpha,
            alpha_opt: self.alpha_opt.clone(),
            rng_policy: self.rng_policy.clone(),
            rng_replay: self.rng_replay.clone(),
            rng_update: self.rng_update.clone(),
            transitions: self.transitions,
            replay: self.replay.save(),
            pending: self.pending.iter().map(|p| p.iter().copied().collect()).collect(),
            env: self.venv.state(),
        };
        serde_json::to_value(s).expect("serialising a SAC learner")
    }

    pub fn agent(&self) -> Agent {
        Agent::Actor { normaliser: self.normaliser.clone(), actor: mean_actor(&self.actor.to_mlp(), self.dim) }
    }

    /// The entropy weight α.
    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp()
    }

    /// Draws of the actor's last forward pass on `ws` (`m` rows), with noise
    /// from `rng`, into `self.draws`.
    fn draw(
        actor: &Net,
        ws: &Workspace,
        m: usize,
        rng: &mut Rng,
        dim: usize,
        eps: &mut [f64],
        raw: &mut [f64],
        draws: &mut [Draw],
    ) {
        let os = actor.out_stride();
        for i in 0..m {
            let r = &mut raw[i * (dim + 1)..(i + 1) * (dim + 1)];
            for (r, &y) in r.iter_mut().zip(&ws.output()[i * os..]) {
                *r = y as f64;
            }
            projected::standard_normals(rng, eps);
            draws[i] = Draw::new(r, eps);
        }
    }

    /// One decision for every agent, then (past the warm-up) the updates.
    pub fn step(&mut self, finished: &mut Vec<f64>) {
        let (n, od, dim) = (self.cfg.n_envs, self.od, self.dim);
        self.venv.observe(&mut self.obs);
        self.normaliser.apply(&mut self.obs);
        if self.transitions < self.cfg.warmup as u64 {
            // Uniform directions: a normalised isotropic Gaussian.
            for a in self.actions.chunks_exact_mut(dim) {
                projected::standard_normals(&mut self.rng_policy, a);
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
            Self::draw(
                &self.actor,
                &self.ws_act,
                n,
                &mut self.rng_policy,
                dim,
                &mut self.eps,
                &mut self.raw,
                &mut self.draws,
            );
            for (a, d) in self.actions.chunks_exact_mut(dim).zip(&self.draws) {
                a.copy_from_slice(d.action());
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
        let t = Transition {
            obs: &self.obs[i * od..(i + 1) * od],
            action: &self.actions[i * dim..(i + 1) * dim],
            reward: self.out.rewards[i],
            next_obs: &self.next_obs[i * od..(i + 1) * od],
            done: self.out.dones[i],
        };
        record_n_step(&mut self.pending[i], t, self.cfg.n_step, self.cfg.gamma, &mut self.replay);
    }

    /// One update of both critics, the actor, α and the targets.
    fn update(&mut self) {
        let (b, od, dim) = (self.cfg.batch, self.od, self.dim);
        let (sa, sc) = (self.actor.in_stride(), self.critics[0].in_stride());
        let alpha = self.alpha();
        let inv_b = 1.0 / b as f64;
        // The minibatch: o into the actor's and the critics' rows, o' into the actor's.
        {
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
                write_obs_row(&mut cur[i * sa..(i + 1) * sa], o);
                write_obs_row(&mut next[i * sa..(i + 1) * sa], o2);
                write_critic_row(&mut c0[i * sc..(i + 1) * sc], o, a.iter().copied());
                write_critic_row(&mut c1[i * sc..(i + 1) * sc], o, a.iter().copied());
                self.rewards[i] = r as f64;
                self.discounts[i] = discount as f64;
            }
        }
        // TD targets from the current actor at o' and the target critics.
        self.actor.forward(&mut self.ws_next);
        Self::draw(
            &self.actor,
            &self.ws_next,
            b,
            &mut self.rng_update,
            dim,
            &mut self.eps,
            &mut self.raw,
            &mut self.draws,
        );
        write_drawn_rows(&mut self.ws_target, self.ws_next.input_mut(b), &self.draws, b, sc, sa, od);
        for j in 0..2 {
            self.targets[j].forward(&mut self.ws_target[j]);
        }
        let os = self.critics[0].out_stride();
        for i in 0..b {
            let q1 = self.ws_target[0].output()[i * os] as f64;
            let q2 = self.ws_target[1].output()[i * os] as f64;
            self.targets_y[i] = self.rewards[i] + self.discounts[i] * (q1.min(q2) - alpha * self.draws[i].log_prob);
        }
        // Critics: ½ mean (Q − y)².
        for j in 0..2 {
            self.critics[j].forward(&mut self.ws_critic[j]);
            for i in 0..b {
                let q = self.ws_critic[j].output()[i * os] as f64;
                self.ws_critic[j].d_out_mut()[i * os] = ((q - self.targets_y[i]) * inv_b) as f32;
            }
            self.critics[j].backward(&mut self.ws_critic[j], &mut self.grad_critic);
            self.critic_opts[j].step(&mut self.critics[j], &self.grad_critic, self.cfg.critic_lr, f64::INFINITY);
        }
        // Actor: mean (α log π(ã|o) − min Qⱼ(o, ã)), through the draw ã.
        self.actor.forward(&mut self.ws_cur);
        Self::draw(
            &self.actor,
            &self.ws_cur,
            b,
            &mut self.rng_update,
            dim,
            &mut self.eps,
            &mut self.raw,
            &mut self.draws,
        );
        write_drawn_rows(&mut self.ws_critic, self.ws_cur.input_mut(b), &self.draws, b, sc, sa, od);
        for j in 0..2 {
            self.critics[j].forward(&mut self.ws_critic[j]);
            for i in 0..b {
                self.q[j][i] = self.ws_critic[j].output()[i * os] as f64;
            }
        }
        self.d_action.fill(0.0);
        for j in 0..2 {
            // Each row's gradient flows through the smaller critic (ties: the first).
            for i in 0..b {
                let is_min = if j == 0 { self.q[0][i] <= self.q[1][i] } else { self.q[1][i] < self.q[0][i] };
                self.ws_critic[j].d_out_mut()[i * os] = if is_min { -inv_b as f32 } else { 0.0 };
            }
            self.critics[j].backward(&mut self.ws_critic[j], &mut self.grad_critic);
            self.critics[j].input_grad(&self.ws_critic[j], &mut self.d_in);
            for i in 0..b {
                for k in 0..dim {
                    self.d_action[i * dim + k] += self.d_in[i * (od + dim) + od + k];
                }
            }
        }
        let aos = self.actor.out_stride();
        let mut mean_log_prob = 0.0;
        for i in 0..b {
            let d = &self.draws[i];
            mean_log_prob += d.log_prob * inv_b;
            d.backward(&self.d_action[i * dim..(i + 1) * dim], alpha * inv_b, &mut self.d_raw);
            let row = &mut self.ws_cur.d_out_mut()[i * aos..i * aos + dim + 1];
            for (r, &g) in row.iter_mut().zip(&self.d_raw) {
                *r = g as f32;
            }
        }
        self.actor.backward(&mut self.ws_cur, &mut self.grad_actor);
        self.actor_opt.step(&mut self.actor, &self.grad_actor, self.cfg.actor_lr, f64::INFINITY);
        // α: descend −α (log π + H̄), i.e. raise α while the entropy is below its target.
        if self.cfg.alpha_lr > 0.0 {
            let grad = -alpha * (mean_log_prob + self.cfg.target_entropy);
            let mut la = [self.log_alpha];
            self.alpha_opt.step(&mut la, &[grad], self.cfg.alpha_lr);
            self.log_alpha = la[0];
        }
        for j in 0..2 {
            self.targets[j].polyak_towards(&self.critics[j], self.cfg.tau);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvConfig;

    fn small(env: EnvName) -> SacConfig {
        SacConfig { norm_samples: 1000, warmup: 300, batch: 64, buffer: 500, n_envs: 4, ..SacConfig::preset(env) }
    }

    fn run(l: &mut SacLearner, steps: usize) -> Vec<f64> {
        let mut finished = Vec::new();
        for _ in 0..steps {
            l.step(&mut finished);
        }
        finished
    }

    #[test]
    fn the_saved_policy_swims_along_the_actors_mean_direction() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Abc)).unwrap();
        let mut l = SacLearner::new(small(EnvName::Abc), &env, 3);
        run(&mut l, 100);
        let Agent::Actor { normaliser, actor } = l.agent() else { panic!("SAC gives an actor") };
        let obs = [0.3, -1.0, 2.0];
        let mut x = obs.to_vec();
        normaliser.apply(&mut x);
        let full = l.actor.to_mlp().forward(&x, 1, &mut crate::nn::Workspace::default()).to_vec();
        let mut dir = [0.0; 3];
        l.agent().policy(3).act(&obs, &mut dir);
        let n = crate::dist::norm(&full[..3]);
        for k in 0..3 {
            assert!((dir[k] - full[k] / n).abs() < 1e-12, "{dir:?} vs {full:?}");
        }
        assert_eq!(actor.sizes, vec![3, ACTOR_HIDDEN[0], ACTOR_HIDDEN[1], 3]);
    }

    #[test]
    fn same_seed_same_run_and_a_resumed_run_is_bit_identical() {
        for (name, n_step) in [(EnvName::Tgv, 1), (EnvName::Abc, 1), (EnvName::Tgv, 3)] {
            let env = Environment::analytic(EnvConfig::preset(name)).unwrap();
            let cfg = SacConfig { n_step, ..small(name) };
            // Past the warm-up and round the ring buffer (4 agents × 150 > 500).
            let mut a = SacLearner::new(cfg.clone(), &env, 7);
            let scores_a = run(&mut a, 150);
            let mut b = SacLearner::new(cfg.clone(), &env, 7);
            let first = run(&mut b, 90);
            let saved = serde_json::to_vec(&b.save()).unwrap();
            let mut c = SacLearner::restore(cfg.clone(), &env, 7, serde_json::from_slice(&saved).unwrap()).unwrap();
            let rest = run(&mut c, 60);
            let scores_c: Vec<f64> = first.into_iter().chain(rest).collect();
            assert_eq!(scores_a, scores_c, "{name}: episode scores");
            assert_eq!(a.save(), c.save(), "{name}: learner state");
            assert!(a.replay.len == cfg.buffer && a.transitions > cfg.buffer as u64, "{name}: the ring wrapped");
            // Another seed learns otherwise.
            let mut d = SacLearner::new(cfg.clone(), &env, 8);
            run(&mut d, 150);
            assert_ne!(a.save(), d.save());
            // α has moved, every network has learned, the targets trail.
            assert_ne!(a.log_alpha, cfg.alpha_init.ln());
            assert_ne!(a.critics[0], a.targets[0]);
        }
    }

    #[test]
    fn n_step_returns_sum_the_discounted_rewards_up_to_the_episode_end() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
        let cfg = SacConfig { n_envs: 1, n_step: 3, gamma: 0.5, ..small(EnvName::Tgv) };
        let mut l = SacLearner::new(cfg, &env, 1);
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
        // (o, R, γᵏ, o'): three complete 3-step returns, then two cut by the end.
        let want = [
            (0.0, 1.0 + 1.0 + 1.0, 0.125, 3.0),
            (1.0, 2.0 + 2.0 + 2.0, 0.125, 4.0),
            (2.0, 4.0 + 4.0 + 4.0, 0.125, 5.0),
            (3.0, 8.0 + 8.0, 0.25, 5.0),
            (4.0, 16.0, 0.5, 5.0),
        ];
        assert_eq!(l.replay.len, want.len());
        for (k, (o, r, d, o2)) in want.into_iter().enumerate() {
            let row = l.replay.get(k);
            assert_eq!((row[0], row[4], row[5], row[6]), (o, r, d, o2), "row {k}: {row:?}");
        }
        assert!(l.pending[0].is_empty());
    }

    #[test]
    fn damaged_checkpoints_are_refused() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
        let cfg = small(EnvName::Tgv);
        let l = SacLearner::new(cfg.clone(), &env, 1);
        let good = l.save();
        let mut v = good.clone();
        v["replay"]["len"] = serde_json::json!(3);
        let e = SacLearner::restore(cfg.clone(), &env, 1, v).err().unwrap();
        assert!(e.contains("replay buffer of 3"), "{e}");
        let mut v = good.clone();
        v["alpha_opt"]["m"] = serde_json::json!([]);
        assert!(SacLearner::restore(cfg.clone(), &env, 1, v).is_err());
        let abc = Environment::analytic(EnvConfig::preset(EnvName::Abc)).unwrap();
        assert!(SacLearner::restore(SacConfig { n_envs: 4, ..cfg.clone() }, &abc, 1, good.clone()).is_err());
        assert!(SacLearner::restore(SacConfig { n_envs: 5, ..cfg }, &env, 1, good).is_err());
    }

    #[test]
    fn sac_climbs_in_tgv() {
        // Not a benchmark: a few hundred episodes must lift the deterministic
        // policy well above the uniform start (≈ naive 1.0 or below).
        let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
        let cfg = SacConfig { norm_samples: 10_000, ..SacConfig::preset(EnvName::Tgv) };
        let mut l = SacLearner::new(cfg, &env, 0);
        // 300 episodes of 40 decisions, 10 agents.
        run(&mut l, 1200);
        let policy = l.agent().policy(2);
        let r = crate::eval::evaluate(
            &env,
            policy.as_ref(),
            &crate::eval::EvalConfig { episodes: 200, seed: 5, ..Default::default() },
        );
        assert!(r.mean > 1.2, "SAC TGV after 300 episodes: {}", r.mean);
    }
}
