//! A2C exactly as it ran before the `f32` networks (commit a84a737): `f64`
//! throughout through the reference `Mlp`. Kept, trimmed to what a run
//! needs (no checkpoints), for `learn_bench`.

use rlflow_core::algo::a2c::A2cConfig;
use rlflow_core::algo::{ACTOR_HIDDEN, CRITIC_HIDDEN, CRITIC_LAST_INIT};
use rlflow_core::dist::Directions;
use rlflow_core::env::Environment;
use rlflow_core::nn::{clip_grad_norm, Adam, LastLayerInit, Mlp, Workspace};
use rlflow_core::normalise::{sample_observations, Normaliser};
use rlflow_core::rng::{self, Rng};
use rlflow_core::vecenv::{AutoReset, StepOutput, VecEnvState, VecEnvironment};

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
    s: Saved,
    obs: Vec<f64>,
    next_obs: Vec<f64>,
    actions: Vec<f64>,
    values: Vec<f64>,
    d_eta: Vec<f64>,
    d_val: Vec<f64>,
    grad_actor: Vec<f64>,
    grad_critic: Vec<f64>,
    ws_actor: Workspace,
    ws_critic: Workspace,
    ws_next: Workspace,
    out: StepOutput,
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

    fn assemble(cfg: A2cConfig, env: &Environment, seed: u64, s: Saved) -> Self {
        let mut venv = env.vec_env(cfg.n_envs, AutoReset::On, seed);
        venv.restore(&s.env);
        let (n, od, dim) = (cfg.n_envs, venv.obs_dim(), venv.act_dim());
        Self {
            dist: Directions::for_dim(dim),
            obs: vec![0.0; n * od],
            next_obs: vec![0.0; n * od],
            actions: vec![0.0; n * dim],
            values: vec![0.0; n],
            d_eta: vec![0.0; n * dim],
            d_val: vec![0.0; n],
            grad_actor: vec![0.0; s.actor.params.len()],
            grad_critic: vec![0.0; s.critic.params.len()],
            ws_actor: Workspace::default(),
            ws_critic: Workspace::default(),
            ws_next: Workspace::default(),
            out: StepOutput::default(),
            venv,
            s,
            cfg,
        }
    }

    /// One decision for every agent, then one actor and one critic step.
    pub fn step(&mut self, finished: &mut Vec<f64>) {
        let n = self.cfg.n_envs;
        let (od, dim) = (self.venv.obs_dim(), self.dist.dim());
        self.venv.observe(&mut self.obs);
        self.s.normaliser.apply(&mut self.obs);
        let eta = self.s.actor.forward(&self.obs, n, &mut self.ws_actor);
        for i in 0..n {
            self.dist.sample(
                &eta[i * dim..(i + 1) * dim],
                &mut self.s.rng_policy,
                &mut self.actions[i * dim..(i + 1) * dim],
            );
        }
        let v = self.s.critic.forward(&self.obs, n, &mut self.ws_critic);
        self.values.copy_from_slice(v);
        self.venv.step(&self.actions, &mut self.out);
        // The next observation: the one the episode ended in, for ended episodes.
        self.venv.observe(&mut self.next_obs);
        for i in 0..n {
            if self.out.dones[i] {
                self.next_obs[i * od..(i + 1) * od].copy_from_slice(&self.out.terminal_obs[i * od..(i + 1) * od]);
                finished.push(self.out.scores[i]);
            }
        }
        self.s.normaliser.apply(&mut self.next_obs);
        let next_v = self.s.critic.forward(&self.next_obs, n, &mut self.ws_next);
        let inv_n = 1.0 / n as f64;
        let eta = self.ws_actor.output();
        for i in 0..n {
            let delta = self.out.rewards[i] + self.cfg.gamma * next_v[i] - self.values[i];
            // Critic: semi-gradient of ½ (V − target)², i.e. −δ per sample.
            self.d_val[i] = -delta * inv_n;
            // Actor: ascend δ log π(a | o), i.e. descend −δ log π.
            let d = &mut self.d_eta[i * dim..(i + 1) * dim];
            self.dist.grad_log_prob(&eta[i * dim..(i + 1) * dim], &self.actions[i * dim..(i + 1) * dim], d);
            d.iter_mut().for_each(|x| *x *= -delta * inv_n);
        }
        self.grad_actor.fill(0.0);
        self.s.actor.backward(&self.d_eta, &mut self.ws_actor, &mut self.grad_actor);
        clip_grad_norm(&mut self.grad_actor, self.cfg.max_grad_norm);
        self.s.actor_opt.step(&mut self.s.actor.params, &self.grad_actor, self.cfg.actor_lr);
        self.grad_critic.fill(0.0);
        self.s.critic.backward(&self.d_val, &mut self.ws_critic, &mut self.grad_critic);
        clip_grad_norm(&mut self.grad_critic, self.cfg.max_grad_norm);
        self.s.critic_opt.step(&mut self.s.critic.params, &self.grad_critic, self.cfg.critic_lr);
    }
}
