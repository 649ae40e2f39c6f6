//! PPO exactly as the learners ran it before the `f32` networks (commit
//! a84a737): `f64` throughout, every product through the reference `Mlp`
//! (matrixmultiply's dgemm). Kept, trimmed to what a run needs (no
//! checkpoints), so that `learn_bench` measures the old and the new learner
//! side by side in one run.

use rand::Rng as _;

use rlflow_core::algo::gae::{gae, Segment};
use rlflow_core::algo::ppo::{Head, PpoConfig, Timing};
use rlflow_core::algo::{ACTOR_HIDDEN, CRITIC_HIDDEN, CRITIC_LAST_INIT};
use rlflow_core::dist::Directions;
use rlflow_core::env::Environment;
use rlflow_core::nn::{clip_grad_norm, Adam, LastLayerInit, Mlp, Workspace};
use rlflow_core::normalise::{sample_observations, Normaliser};
use rlflow_core::rng::{self, Rng};
use rlflow_core::vecenv::{AutoReset, StepOutput, VecEnvState, VecEnvironment};

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// `η = eˢ f(u)` for every row of `raw` (`dim` per row).
fn head_forward(head: Head, log_scale: f64, raw: &[f64], dim: usize, eta: &mut [f64]) {
    let scale = log_scale.exp();
    for (u, e) in raw.chunks_exact(dim).zip(eta.chunks_exact_mut(dim)) {
        let f = match head {
            Head::Natural => scale,
            Head::Direction => scale / norm(u).max(1e-300),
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
                let n = norm(u).max(1e-300);
                let mu_dot_g: f64 = u.iter().zip(g.iter()).map(|(u, g)| u * g).sum::<f64>() / n;
                for (x, u) in g.iter_mut().zip(u) {
                    *x = scale * (*x - mu_dot_g * u / n) / n;
                }
            }
        }
    }
    d_s
}

/// The part of a PPO learner that a checkpoint keeps (taken between updates,
/// when the segment buffers are empty).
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

pub struct PpoLearner {
    cfg: PpoConfig,
    dist: Directions,
    venv: Box<dyn VecEnvironment>,
    normaliser: Normaliser,
    actor: Mlp,
    critic: Mlp,
    actor_opt: Adam,
    critic_opt: Adam,
    log_scale: f64,
    scale_opt: Adam,
    rng_policy: Rng,
    rng_shuffle: Rng,
    update: u64,
    n_updates: u64,
    /// Step within the current segment (0 between updates).
    t: usize,
    // Segment buffers, step-major.
    seg_obs: Vec<f64>,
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
    last_val: Vec<f64>,
    term_obs: Vec<f64>,
    term_idx: Vec<usize>,
    out: StepOutput,
    ws_actor: Workspace,
    ws_critic: Workspace,
    perm: Vec<usize>,
    mb_obs: Vec<f64>,
    mb_act: Vec<f64>,
    mb_logp: Vec<f64>,
    mb_adv: Vec<f64>,
    mb_ret: Vec<f64>,
    d_eta: Vec<f64>,
    d_val: Vec<f64>,
    grad_actor: Vec<f64>,
    grad_critic: Vec<f64>,
    scratch_dim: Vec<f64>,
    /// `η` of a batch: the actor's output times `eˢ`.
    eta: Vec<f64>,
    pub timing: Timing,
}

/// Updates needed for a budget of `episodes` episodes of `decisions` decisions.
fn n_updates(cfg: &PpoConfig, episodes: u64, decisions: usize) -> u64 {
    let per_update = (cfg.n_envs * cfg.rollout) as u64;
    (episodes * decisions as u64).div_ceil(per_update).max(1)
}

impl PpoLearner {
    pub fn new(cfg: PpoConfig, env: &Environment, seed: u64, budget: u64) -> Self {
        let od = env.config.obs_dim();
        let dim = env.config.dim();
        let samples = sample_observations(env, cfg.norm_samples, rng::mix64(seed ^ rng::purpose::NORMALISER));
        let normaliser = Normaliser::fit(&samples, od);
        let mut init = rng::stream(seed, rng::purpose::INIT);
        // The direction head's first policy is nearly uniform through κ, so
        // its last layer can start at full Glorot scale.
        let last = match cfg.head {
            Head::Natural => LastLayerInit::Uniform(cfg.actor_last_init),
            Head::Direction => LastLayerInit::Glorot,
        };
        let actor = Mlp::new(&[od, ACTOR_HIDDEN[0], ACTOR_HIDDEN[1], dim], last, &mut init);
        let critic =
            Mlp::new(&[od, CRITIC_HIDDEN[0], CRITIC_HIDDEN[1], 1], LastLayerInit::Uniform(CRITIC_LAST_INIT), &mut init);
        let saved = Saved {
            normaliser,
            actor_opt: Adam::new(actor.params.len(), cfg.adam_eps),
            critic_opt: Adam::new(critic.params.len(), cfg.adam_eps),
            actor,
            critic,
            log_scale: match cfg.head {
                Head::Natural => 0.0,
                Head::Direction => cfg.kappa_init.ln(),
            },
            scale_opt: Adam::new(1, cfg.adam_eps),
            rng_policy: rng::stream(seed, rng::purpose::POLICY),
            rng_shuffle: rng::stream(seed, rng::purpose::POLICY + 1),
            update: 0,
            env: env.vec_env(cfg.n_envs, AutoReset::On, seed).state(),
        };
        Self::assemble(cfg, env, seed, budget, saved)
    }

    fn assemble(cfg: PpoConfig, env: &Environment, seed: u64, budget: u64, s: Saved) -> Self {
        let mut venv = env.vec_env(cfg.n_envs, AutoReset::On, seed);
        venv.restore(&s.env);
        let (n, od, dim) = (cfg.n_envs, venv.obs_dim(), venv.act_dim());
        let len = n * cfg.rollout;
        let mb_max = len.div_ceil(cfg.minibatches);
        Self {
            dist: Directions::for_dim(dim),
            n_updates: n_updates(&cfg, budget, env.config.decisions),
            t: 0,
            seg_obs: vec![0.0; len * od],
            seg_act: vec![0.0; len * dim],
            seg_logp: vec![0.0; len],
            seg_val: vec![0.0; len],
            seg_rew: vec![0.0; len],
            seg_done: vec![false; len],
            seg_term_val: vec![0.0; len],
            adv: vec![0.0; len],
            ret: vec![0.0; len],
            raw_obs: vec![0.0; n * od],
            last_val: vec![0.0; n],
            term_obs: Vec::with_capacity(n * od),
            term_idx: Vec::with_capacity(n),
            out: StepOutput::default(),
            ws_actor: Workspace::default(),
            ws_critic: Workspace::default(),
            perm: (0..len).collect(),
            mb_obs: vec![0.0; mb_max * od],
            mb_act: vec![0.0; mb_max * dim],
            mb_logp: vec![0.0; mb_max],
            mb_adv: vec![0.0; mb_max],
            mb_ret: vec![0.0; mb_max],
            d_eta: vec![0.0; mb_max * dim],
            d_val: vec![0.0; mb_max],
            grad_actor: vec![0.0; s.actor.params.len()],
            grad_critic: vec![0.0; s.critic.params.len()],
            scratch_dim: vec![0.0; dim],
            eta: vec![0.0; mb_max.max(n) * dim],
            timing: Timing::default(),
            venv,
            normaliser: s.normaliser,
            actor: s.actor,
            critic: s.critic,
            actor_opt: s.actor_opt,
            critic_opt: s.critic_opt,
            log_scale: s.log_scale,
            scale_opt: s.scale_opt,
            rng_policy: s.rng_policy,
            rng_shuffle: s.rng_shuffle,
            update: s.update,
            cfg,
        }
    }

    /// Observations of every agent, normalised, into `out`.
    fn observe_normalised(&mut self, out_offset: usize) {
        self.venv.observe(&mut self.raw_obs);
        let od = self.venv.obs_dim();
        let n = self.cfg.n_envs;
        let dst = &mut self.seg_obs[out_offset * od..(out_offset + n) * od];
        self.normaliser.apply_into(&self.raw_obs, dst);
    }

    /// One decision for every agent; at the end of a segment, one update.
    pub fn step(&mut self, finished: &mut Vec<f64>) {
        let n = self.cfg.n_envs;
        let od = self.venv.obs_dim();
        let dim = self.dist.dim();
        let base = self.t * n;
        let clock = std::time::Instant::now();
        self.observe_normalised(base);
        let obs = &self.seg_obs[base * od..(base + n) * od];
        let raw = self.actor.forward(obs, n, &mut self.ws_actor);
        head_forward(self.cfg.head, self.log_scale, raw, dim, &mut self.eta[..n * dim]);
        for i in 0..n {
            let a = &mut self.seg_act[(base + i) * dim..(base + i + 1) * dim];
            let e = &self.eta[i * dim..(i + 1) * dim];
            self.dist.sample(e, &mut self.rng_policy, a);
            self.seg_logp[base + i] = self.dist.log_prob(e, a);
        }
        let v = self.critic.forward(obs, n, &mut self.ws_critic);
        self.seg_val[base..base + n].copy_from_slice(v);
        let t_nets = clock.elapsed().as_secs_f64();

        let clock = std::time::Instant::now();
        self.venv.step(&self.seg_act[base * dim..(base + n) * dim], &mut self.out);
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
            let tv = self.critic.forward(&self.term_obs, self.term_idx.len(), &mut self.ws_critic);
            for (j, &i) in self.term_idx.iter().enumerate() {
                self.seg_term_val[base + i] = tv[j];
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
        let lv = self.critic.forward(&self.raw_obs, n, &mut self.ws_critic);
        self.last_val.copy_from_slice(lv);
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
        let od = self.venv.obs_dim();
        let dim = self.dist.dim();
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
                for (r, &k) in self.perm[lo..hi].iter().enumerate() {
                    self.mb_obs[r * od..(r + 1) * od].copy_from_slice(&self.seg_obs[k * od..(k + 1) * od]);
                    self.mb_act[r * dim..(r + 1) * dim].copy_from_slice(&self.seg_act[k * dim..(k + 1) * dim]);
                    self.mb_logp[r] = self.seg_logp[k];
                    self.mb_adv[r] = self.adv[k];
                    self.mb_ret[r] = self.ret[k];
                }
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
        let od = self.venv.obs_dim();
        let dim = self.dist.dim();
        let raw = self.actor.forward(&self.mb_obs[..m * od], m, &mut self.ws_actor);
        head_forward(self.cfg.head, self.log_scale, raw, dim, &mut self.eta[..m * dim]);
        let eta = &self.eta;
        let (lo, hi) = (1.0 - self.cfg.clip, 1.0 + self.cfg.clip);
        let mut kl = 0.0;
        let inv_m = 1.0 / m as f64;
        for r in 0..m {
            let e = &eta[r * dim..(r + 1) * dim];
            let a = &self.mb_act[r * dim..(r + 1) * dim];
            let log_ratio = self.dist.log_prob(e, a) - self.mb_logp[r];
            let ratio = log_ratio.exp();
            // The low-variance, always-positive estimator (r − 1) − log r.
            kl += (ratio - 1.0) - log_ratio;
            let adv = self.mb_adv[r];
            // The min of the two surrogates is the clipped one exactly when the
            // ratio has left the trust region in the advantage's direction;
            // there its gradient is zero.
            let clipped = (adv > 0.0 && ratio > hi) || (adv < 0.0 && ratio < lo);
            let coef = if clipped { 0.0 } else { -adv * ratio * inv_m };
            let d = &mut self.d_eta[r * dim..(r + 1) * dim];
            self.dist.grad_log_prob(e, a, d);
            d.iter_mut().for_each(|x| *x *= coef);
            if self.cfg.ent_coef > 0.0 {
                self.dist.grad_entropy(e, &mut self.scratch_dim);
                for (x, g) in d.iter_mut().zip(&self.scratch_dim) {
                    *x -= self.cfg.ent_coef * g * inv_m;
                }
            }
        }
        if kl * inv_m > self.cfg.target_kl {
            return false;
        }
        // d_eta holds ∂L/∂η; through the head it becomes ∂L/∂u, and ∂L/∂s.
        let d_s = head_backward(
            self.cfg.head,
            self.log_scale,
            self.ws_actor.output(),
            &self.eta[..m * dim],
            dim,
            &mut self.d_eta[..m * dim],
        );
        if self.cfg.kappa_lr > 0.0 {
            let mut s = [self.log_scale];
            self.scale_opt.step(&mut s, &[d_s], lr / self.cfg.actor_lr * self.cfg.kappa_lr);
            self.log_scale = s[0];
        }
        self.grad_actor.fill(0.0);
        self.actor.backward(&self.d_eta[..m * dim], &mut self.ws_actor, &mut self.grad_actor);
        clip_grad_norm(&mut self.grad_actor, self.cfg.max_grad_norm);
        self.actor_opt.step(&mut self.actor.params, &self.grad_actor, lr);
        true
    }

    /// One step of the critic on `½ mean (V − R)²`.
    fn critic_step(&mut self, m: usize, lr: f64) {
        let od = self.venv.obs_dim();
        let v = self.critic.forward(&self.mb_obs[..m * od], m, &mut self.ws_critic);
        let inv_m = 1.0 / m as f64;
        for r in 0..m {
            self.d_val[r] = (v[r] - self.mb_ret[r]) * inv_m;
        }
        self.grad_critic.fill(0.0);
        self.critic.backward(&self.d_val[..m], &mut self.ws_critic, &mut self.grad_critic);
        clip_grad_norm(&mut self.grad_critic, self.cfg.max_grad_norm);
        self.critic_opt.step(&mut self.critic.params, &self.grad_critic, lr);
    }
}
