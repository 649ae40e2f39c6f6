//! One-step actor–critic (Sutton & Barto, *Reinforcement Learning*, 2nd ed.,
//! §13.5), the paper's A2C: after every decision, the TD error
//! `δ = r + γ V(o') − V(o)` moves the critic towards the TD target and the
//! actor along `δ ∇ log π(a | o)`, both with Adam at small fixed rates.
//!
//! Two choices the book leaves open. The book's episodic version also scales
//! the actor's step by `γᵗ`; like practical implementations we drop that
//! factor, since the agent cannot see the time `t` and the factor would only
//! shrink late-episode updates. And an episode ends by the clock, so its last
//! TD target bootstraps from the value of the observation it ended in
//! (a truncation, as in PPO). With `n_envs > 1` the agents' per-decision
//! gradients are averaged into one step (synchronous A2C); the default of 1
//! is the textbook algorithm. The networks are the `f32` [`Net`]s, held in
//! checkpoints in their exact `f64` form.
//!
//! Speed without other bits: the critic's backward pass and Adam step of a
//! decision are done during the next decision's flow substeps
//! ([`Interleave`]), because nothing before the next critic forward reads
//! the critic. One agent's substeps are a latency-bound chain (TGV: 100 RK4
//! substeps, ~10 µs) that leaves the divider and most vector units idle,
//! and Adam's square roots and divisions are what the critic's step is made
//! of. Every operation and its order are unchanged; a checkpoint saves the
//! critic with its pending step applied.

use crate::agent::Agent;
use crate::algo::{Bound, ACTOR_HIDDEN, CRITIC_HIDDEN, CRITIC_LAST_INIT, MAX_LEARNING_RATE, MAX_REAL};
use crate::dist::Directions;
use crate::env::{EnvName, Environment, PaperEnv};
use crate::flow::Interleave;
use crate::nn::net::{write_row, Workspace, LANES};
use crate::nn::AdamStep;
use crate::nn::{Adam, Adam32, Buf, LastLayerInit, Mlp, Net};
use crate::normalise::{sample_observations, Normaliser};
use crate::rng::{self, Rng};
use crate::vecenv::{AutoReset, StepOutput, VecEnvState, VecEnvironment};

/// A2C hyperparameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct A2cConfig {
    /// Actor learning rate (not annealed). Default: 1e-6 (paper, Table A2).
    pub actor_lr: f64,
    /// Critic learning rate (not annealed). Default: 1e-4 (paper, Table A2).
    pub critic_lr: f64,
    /// Discount factor γ. Default: 0.95 in TGV, 0.99 in ABC and TURB (paper, Table A2).
    pub gamma: f64,
    /// Agents stepped together, their gradients averaged. Default: 1 (the
    /// textbook algorithm; not in the paper's table).
    pub n_envs: usize,
    /// Global gradient-norm clip of each network (`inf`: none). Default: inf
    /// (the textbook algorithm has none).
    #[serde(with = "rlflow_flow::params::real_or_inf")]
    pub max_grad_norm: f64,
    /// Adam's ε. Default: 1e-8 (Adam's own default; not in the paper's table).
    pub adam_eps: f64,
    /// Range ±a of the actor's last layer at init (κ ≈ 0 at the start). Default: 0.005.
    pub actor_last_init: f64,
    /// Observations sampled for the feature scaler. Default: 10⁶ (docs/science.md §4).
    pub norm_samples: usize,
}

impl A2cConfig {
    pub fn preset(env: EnvName) -> Self {
        Self {
            actor_lr: 1e-6,
            critic_lr: 1e-4,
            gamma: if env.learners() == PaperEnv::Tgv { 0.95 } else { 0.99 },
            n_envs: 1,
            max_grad_norm: f64::INFINITY,
            adam_eps: 1e-8,
            actor_last_init: 0.005,
            norm_samples: 1_000_000,
        }
    }
}

rlflow_flow::partial_config! {
    /// Overrides of [`A2cConfig`].
    pub struct A2cOverrides for A2cConfig {
        /// Actor learning rate.
        actor_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE),
        /// Critic learning rate.
        critic_lr: f64 = Bound::above(0.0, MAX_LEARNING_RATE),
        /// Discount factor γ.
        gamma: f64 = Bound::real(0.0, 1.0),
        /// Agents stepped together.
        n_envs: usize = Bound::int(1, 100_000),
        /// Global gradient-norm clip of each network.
        max_grad_norm: f64 = Bound::above_or_inf(0.0, MAX_REAL),
        /// Adam's ε.
        adam_eps: f64 = Bound::above(0.0, MAX_REAL),
        /// Range ±a of the actor's last layer at init.
        actor_last_init: f64 = Bound::above(0.0, MAX_REAL),
        /// Observations sampled for the feature scaler.
        norm_samples: usize = Bound::int(2, 100_000_000),
    }
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Saved {
    normaliser: Normaliser,
    actor: Mlp,
    critic: Mlp,
    actor_opt: Adam,
    critic_opt: Adam,
    rng_policy: Rng,
    env: VecEnvState,
}

pub struct A2cLearner {
    cfg: A2cConfig,
    dist: Directions,
    venv: Box<dyn VecEnvironment>,
    normaliser: Normaliser,
    actor: Net,
    critic: Net,
    actor_opt: Adam32,
    critic_opt: Adam32,
    rng_policy: Rng,
    obs: Vec<f64>,
    next_obs: Vec<f64>,
    actions: Vec<f64>,
    /// The actor's outputs `η` (one row per agent).
    eta: Vec<f64>,
    d_eta: Vec<f64>,
    grad_actor: Buf,
    grad_critic: Buf,
    ws_actor: Workspace,
    /// The critic's batch: `o` of every agent, then `o'`.
    ws_critic: Workspace,
    out: StepOutput,
    /// The critic's last backward pass and Adam step are still to be done
    /// (`ws_critic` holds the forward pass and output gradients they need).
    critic_pending: bool,
    /// Whether the pending critic step runs during the flow's substeps
    /// (default) or before them: the same bits; benches time both.
    interleave: bool,
}

/// The critic's deferred update, run in pieces by the flow: the backward
/// pass and Adam's constants with the first piece, Adam's parameter update
/// spread over all of them.
struct CriticStep<'a> {
    critic: &'a mut Net,
    ws: &'a mut Workspace,
    grad: &'a mut Buf,
    opt: &'a mut Adam32,
    lr: f64,
    max_norm: f64,
    step: Option<AdamStep>,
    /// Vectors of parameters updated so far.
    done: usize,
}

impl<'a> CriticStep<'a> {
    fn new(
        critic: &'a mut Net,
        ws: &'a mut Workspace,
        grad: &'a mut Buf,
        opt: &'a mut Adam32,
        cfg: &A2cConfig,
    ) -> Self {
        let (lr, max_norm) = (cfg.critic_lr, cfg.max_grad_norm);
        Self { critic, ws, grad, opt, lr, max_norm, step: None, done: 0 }
    }

    fn run_all(mut self) {
        self.run(0, 1);
    }
}

impl Interleave for CriticStep<'_> {
    fn run(&mut self, piece: usize, pieces: usize) {
        if piece == 0 {
            self.critic.backward(self.ws, self.grad);
            self.step = Some(self.opt.begin(self.critic, self.grad, self.lr, self.max_norm).0);
        }
        let Some(c) = &self.step else { unreachable!("piece 0 runs first") };
        let vectors = self.grad.len() / LANES;
        let end = if piece + 1 >= pieces { vectors } else { vectors * (piece + 1) / pieces };
        if end > self.done {
            // SAFETY: the critic's gradient and moments have its shape
            // (CriticStep::new's arguments belong together), and done ≤ end
            // ≤ the vectors of the gradient.
            unsafe { self.opt.apply_vectors(self.critic, self.grad, c, self.done, end - self.done) };
            self.done = end;
        }
    }
}

impl A2cLearner {
    pub fn new(cfg: A2cConfig, env: &Environment, seed: u64) -> Self {
        let (od, dim) = (env.config.obs_dim(), env.config.dim());
        let samples = sample_observations(env, cfg.norm_samples, rng::mix64(seed ^ rng::purpose::NORMALISER));
        let mut init = rng::stream(seed, rng::purpose::INIT);
        let actor = Mlp::new(
            &[od, ACTOR_HIDDEN[0], ACTOR_HIDDEN[1], dim],
            LastLayerInit::Uniform(cfg.actor_last_init),
            &mut init,
        );
        let critic =
            Mlp::new(&[od, CRITIC_HIDDEN[0], CRITIC_HIDDEN[1], 1], LastLayerInit::Uniform(CRITIC_LAST_INIT), &mut init);
        let s = Saved {
            normaliser: Normaliser::fit(&samples, od),
            actor_opt: Adam::new(actor.params.len(), cfg.adam_eps),
            critic_opt: Adam::new(critic.params.len(), cfg.adam_eps),
            actor,
            critic,
            rng_policy: rng::stream(seed, rng::purpose::POLICY),
            env: env.vec_env(cfg.n_envs, AutoReset::On, seed).state(),
        };
        Self::assemble(cfg, env, seed, s)
    }

    pub fn restore(cfg: A2cConfig, env: &Environment, seed: u64, saved: serde_json::Value) -> Result<Self, String> {
        let s: Saved = serde_json::from_value(saved).map_err(|e| e.to_string())?;
        s.actor.validate()?;
        s.critic.validate()?;
        s.normaliser.validate(env.config.obs_dim())?;
        if s.actor.n_in() != env.config.obs_dim()
            || s.actor.n_out() != env.config.dim()
            || s.critic.n_in() != env.config.obs_dim()
            || s.critic.n_out() != 1
        {
            return Err("networks of the wrong shape for this environment".into());
        }
        for (opt, net) in [(&s.actor_opt, &s.actor), (&s.critic_opt, &s.critic)] {
            if opt.m.len() != net.params.len() || opt.v.len() != net.params.len() {
                return Err(format!("optimiser state of {} values for {} parameters", opt.m.len(), net.params.len()));
            }
        }
        if s.env.positions.len() != cfg.n_envs {
            return Err("checkpoint of another number of agents".into());
        }
        Ok(Self::assemble(cfg, env, seed, s))
    }

    fn assemble(cfg: A2cConfig, env: &Environment, seed: u64, s: Saved) -> Self {
        let mut venv = env.vec_env(cfg.n_envs, AutoReset::On, seed);
        venv.restore(&s.env);
        let (n, od, dim) = (cfg.n_envs, venv.obs_dim(), venv.act_dim());
        let (actor, critic) = (Net::from_mlp(&s.actor), Net::from_mlp(&s.critic));
        Self {
            dist: Directions::for_dim(dim),
            obs: vec![0.0; n * od],
            next_obs: vec![0.0; n * od],
            actions: vec![0.0; n * dim],
            eta: vec![0.0; n * dim],
            d_eta: vec![0.0; n * dim],
            grad_actor: actor.zeros_like(),
            grad_critic: critic.zeros_like(),
            ws_actor: actor.workspace(n),
            ws_critic: critic.workspace(2 * n),
            out: StepOutput::default(),
            critic_pending: false,
            interleave: true,
            venv,
            normaliser: s.normaliser,
            actor_opt: Adam32::from_adam(&s.actor_opt, &actor),
            critic_opt: Adam32::from_adam(&s.critic_opt, &critic),
            actor,
            critic,
            rng_policy: s.rng_policy,
            cfg,
        }
    }

    pub fn save(&self) -> serde_json::Value {
        // A pending critic step is applied to copies: the saved learner is
        // the one whose next step would follow this one.
        let (mut critic, mut critic_opt) = (self.critic.clone(), self.critic_opt.clone());
        if self.critic_pending {
            let (mut ws, mut grad) = (self.ws_critic.clone(), self.grad_critic.clone());
            CriticStep::new(&mut critic, &mut ws, &mut grad, &mut critic_opt, &self.cfg).run_all();
        }
        let s = Saved {
            normaliser: self.normaliser.clone(),
            actor: self.actor.to_mlp(),
            critic: critic.to_mlp(),
            actor_opt: self.actor_opt.to_adam(&self.actor),
            critic_opt: critic_opt.to_adam(&critic),
            rng_policy: self.rng_policy.clone(),
            env: self.venv.state(),
        };
        serde_json::to_value(s).expect("serialising an A2C learner")
    }

    /// Run the pending critic step during the flow's substeps (`true`, the
    /// default) or before them (`false`, the straightforward order): the
    /// same bits either way.
    pub fn set_interleave(&mut self, on: bool) {
        self.interleave = on;
    }

    pub fn agent(&self) -> Agent {
        Agent::Actor { normaliser: self.normaliser.clone(), actor: self.actor.to_mlp() }
    }

    /// One decision for every agent, then one actor and one critic step.
    pub fn step(&mut self, finished: &mut Vec<f64>) {
        let n = self.cfg.n_envs;
        let (od, dim) = (self.venv.obs_dim(), self.dist.dim());
        let s = self.actor.in_stride();
        self.venv.observe(&mut self.obs);
        self.normaliser.apply(&mut self.obs);
        let rows = self.ws_actor.input_mut(n);
        for (r, o) in rows.chunks_exact_mut(s).zip(self.obs.chunks_exact(od)) {
            write_row(r, o);
        }
        self.actor.forward(&mut self.ws_actor);
        let os = self.actor.out_stride();
        for i in 0..n {
            let e = &mut self.eta[i * dim..(i + 1) * dim];
            for (e, &y) in e.iter_mut().zip(&self.ws_actor.output()[i * os..]) {
                *e = y as f64;
            }
            self.dist.sample(e, &mut self.rng_policy, &mut self.actions[i * dim..(i + 1) * dim]);
        }
        let pending = std::mem::take(&mut self.critic_pending).then(|| {
            CriticStep::new(
                &mut self.critic,
                &mut self.ws_critic,
                &mut self.grad_critic,
                &mut self.critic_opt,
                &self.cfg,
            )
        });
        match pending {
            Some(mut work) if self.interleave => self.venv.step_with(&self.actions, &mut self.out, &mut work),
            Some(work) => {
                work.run_all();
                self.venv.step(&self.actions, &mut self.out);
            }
            None => self.venv.step(&self.actions, &mut self.out),
        }
        // The next observation: the one the episode ended in, for ended episodes.
        self.venv.observe(&mut self.next_obs);
        for i in 0..n {
            if self.out.dones[i] {
                self.next_obs[i * od..(i + 1) * od].copy_from_slice(&self.out.terminal_obs[i * od..(i + 1) * od]);
                finished.push(self.out.scores[i]);
            }
        }
        self.normaliser.apply(&mut self.next_obs);
        // V(o) and V(o') in one batch: the critic has not moved in between.
        let rows = self.ws_critic.input_mut(2 * n);
        for (r, o) in rows.chunks_exact_mut(s).zip(self.obs.chunks_exact(od).chain(self.next_obs.chunks_exact(od))) {
            write_row(r, o);
        }
        self.critic.forward(&mut self.ws_critic);
        let inv_n = 1.0 / n as f64;
        let cs = self.critic.out_stride();
        for i in 0..n {
            let (v, next_v) = (self.ws_critic.output()[i * cs] as f64, self.ws_critic.output()[(n + i) * cs] as f64);
            let delta = self.out.rewards[i] + self.cfg.gamma * next_v - v;
            // Critic: semi-gradient of ½ (V − target)², i.e. −δ per sample.
            self.ws_critic.d_out_mut()[i * cs] = (-delta * inv_n) as f32;
            // Actor: ascend δ log π(a | o), i.e. descend −δ log π.
            let d = &mut self.d_eta[i * dim..(i + 1) * dim];
            self.dist.grad_log_prob(&self.eta[i * dim..(i + 1) * dim], &self.actions[i * dim..(i + 1) * dim], d);
            let row = &mut self.ws_actor.d_out_mut()[i * os..i * os + dim];
            for (r, d) in row.iter_mut().zip(d.iter()) {
                *r = (d * (-delta * inv_n)) as f32;
            }
        }
        self.actor.backward(&mut self.ws_actor, &mut self.grad_actor);
        self.actor_opt.step(&mut self.actor, &self.grad_actor, self.cfg.actor_lr, self.cfg.max_grad_norm);
        // Backward through the first n rows only: the o' rows carry no
        // gradient. The critic's backward pass and step wait for the next
        // decision's substeps (module docs).
        self.ws_critic.truncate(n);
        self.critic_pending = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvName;

    /// `n` decisions of a TGV learner with the critic's step interleaved
    /// with the substeps or not; the parameters and curve that come out.
    fn run(interleave: bool, n_envs: usize, decisions: usize) -> (serde_json::Value, Vec<f64>) {
        let env = Environment::analytic(crate::env::EnvConfig::preset(EnvName::Tgv)).unwrap();
        let cfg = A2cConfig {
            n_envs,
            norm_samples: 1000,
            critic_lr: 1e-3,
            actor_lr: 1e-3,
            ..A2cConfig::preset(EnvName::Tgv)
        };
        let mut l = A2cLearner::new(cfg, &env, 7);
        l.set_interleave(interleave);
        let mut finished = Vec::new();
        for _ in 0..decisions {
            l.step(&mut finished);
        }
        (l.save(), finished)
    }

    #[test]
    fn the_critic_step_during_the_substeps_gives_the_same_bits() {
        // 90 decisions: two episodes and a bit, so the save settles a pending step.
        for n_envs in [1, 3] {
            let (a, sa) = run(true, n_envs, 90);
            let (b, sb) = run(false, n_envs, 90);
            assert_eq!(a, b, "{n_envs} agents: learners differ");
            assert_eq!(
                sa.iter().map(|s| s.to_bits()).collect::<Vec<_>>(),
                sb.iter().map(|s| s.to_bits()).collect::<Vec<_>>()
            );
            assert!(sa.len() >= 2 * n_envs);
        }
    }
}
