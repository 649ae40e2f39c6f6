//! Tabular Q-learning (Watkins) over tercile-binned observations (SPEC §4).
//!
//! Each observation component falls in one of 3 bins cut at the terciles of
//! sampled observations, giving `3^d` states; the actions are the axis
//! directions (±x, ±z in 2D; ±x, ±y, ±z in 3D). Q starts optimistic (20.0)
//! so every action gets tried; ε-greedy exploration and the learning rate
//! both decay linearly to 0 over the budget. Agents of a batch update the one
//! table in agent order after each decision, so the result does not depend on
//! anything but the seed.

use rand::Rng as _;

use crate::algo::{parse, SetError};
use crate::env::{EnvName, Environment};
use crate::model::Agent;
use crate::normalise::{sample_observations, tercile_state, terciles};
use crate::rng::{self, Rng};
use crate::vecenv::{AutoReset, StepOutput, VecEnvState, VecEnvironment};

/// Q-learning hyperparameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QlConfig {
    /// Learning rate α at the start. Default: 0.8 (paper, Table A2).
    pub lr: f64,
    /// ε of ε-greedy exploration at the start. Default: 0.1 (paper, Table A2).
    pub epsilon: f64,
    /// Anneal α and ε linearly to 0 over the budget. Default: true (paper, Table A2).
    pub anneal: bool,
    /// Discount factor γ. Default: 0.95 in TGV and ABC, 0.99 in TURB (paper, Table A2).
    pub gamma: f64,
    /// Initial value of every Q entry. Default: 20.0 (the authors' optimistic start, SPEC §4).
    pub q_init: f64,
    /// Agents simulated together. Default: 1 (textbook Q-learning; not in the paper).
    pub n_envs: usize,
    /// Observations sampled for the terciles. Default: 10⁶ (the authors' TGV number, SPEC §4).
    pub norm_samples: usize,
}

impl QlConfig {
    pub const KEYS: &'static [&'static str] = &["lr", "epsilon", "anneal", "gamma", "q_init", "n_envs", "norm_samples"];

    pub fn preset(env: EnvName) -> Self {
        Self {
            lr: 0.8,
            epsilon: 0.1,
            anneal: true,
            gamma: if env == EnvName::Turb { 0.99 } else { 0.95 },
            q_init: 20.0,
            n_envs: 1,
            norm_samples: 1_000_000,
        }
    }

    pub fn set(&mut self, key: &str, value: &str) -> Result<(), SetError> {
        match key {
            "lr" => self.lr = parse::f64_in(key, value, 0.0, 1.0)?,
            "epsilon" => self.epsilon = parse::f64_in(key, value, 0.0, 1.0)?,
            "anneal" => self.anneal = parse::bool(key, value)?,
            "gamma" => self.gamma = parse::f64_in(key, value, 0.0, 1.0)?,
            "q_init" => self.q_init = parse::f64_in(key, value, -1e6, 1e6)?,
            "n_envs" => self.n_envs = parse::usize_in(key, value, 1, 100_000)?,
            "norm_samples" => self.norm_samples = parse::usize_in(key, value, 2, 100_000_000)?,
            _ => return Err(SetError::UnknownKey(key.into())),
        }
        Ok(())
    }
}

/// Axis action `k` in dimension `dim`: `+e_{k/2}` for even `k`, `−e_{k/2}` for odd.
pub fn axis_action(k: usize, dim: usize, out: &mut [f64]) {
    out[..dim].fill(0.0);
    out[k / 2] = if k.is_multiple_of(2) { 1.0 } else { -1.0 };
}

/// The greedy action of row `q` (ties to the first, for a deterministic policy).
pub fn argmax(q: &[f64]) -> usize {
    q.iter().enumerate().fold(0, |best, (k, &v)| if v > q[best] { k } else { best })
}

/// The part of a Q-learner that a checkpoint keeps.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Saved {
    cuts: Vec<[f64; 2]>,
    q: Vec<f64>,
    rng: Rng,
    episodes_done: u64,
    env: VecEnvState,
}

pub struct QlLearner {
    cfg: QlConfig,
    venv: Box<dyn VecEnvironment>,
    dim: usize,
    n_actions: usize,
    cuts: Vec<[f64; 2]>,
    q: Vec<f64>,
    rng: Rng,
    episodes_done: u64,
    budget: u64,
    obs: Vec<f64>,
    states: Vec<usize>,
    act_idx: Vec<usize>,
    actions: Vec<f64>,
    out: StepOutput,
    ties: Vec<usize>,
}

impl QlLearner {
    pub fn new(cfg: QlConfig, env: &Environment, seed: u64, budget: u64) -> Self {
        let od = env.config.obs_dim();
        let samples = sample_observations(env, cfg.norm_samples, rng::mix64(seed ^ rng::purpose::NORMALISER));
        let cuts = terciles(&samples, od);
        let n_states = 3usize.pow(od as u32);
        let n_actions = 2 * env.config.dim();
        let q = vec![cfg.q_init; n_states * n_actions];
        let venv = env.vec_env(cfg.n_envs, AutoReset::On, seed);
        Self::assemble(cfg, venv, cuts, q, rng::stream(seed, rng::purpose::POLICY), 0, budget)
    }

    fn assemble(
        cfg: QlConfig,
        venv: Box<dyn VecEnvironment>,
        cuts: Vec<[f64; 2]>,
        q: Vec<f64>,
        rng: Rng,
        episodes_done: u64,
        budget: u64,
    ) -> Self {
        let (n, od, dim) = (venv.n_envs(), venv.obs_dim(), venv.act_dim());
        Self {
            n_actions: 2 * dim,
            dim,
            cuts,
            q,
            rng,
            episodes_done,
            budget,
            obs: vec![0.0; n * od],
            states: vec![0; n],
            act_idx: vec![0; n],
            actions: vec![0.0; n * dim],
            out: StepOutput::default(),
            ties: Vec::with_capacity(2 * dim),
            venv,
            cfg,
        }
    }

    pub fn restore(
        cfg: QlConfig,
        env: &Environment,
        seed: u64,
        budget: u64,
        saved: serde_json::Value,
    ) -> Result<Self, String> {
        let s: Saved = serde_json::from_value(saved).map_err(|e| e.to_string())?;
        let mut venv = env.vec_env(cfg.n_envs, AutoReset::On, seed);
        if s.env.positions.len() != cfg.n_envs {
            return Err("checkpoint of another number of agents".into());
        }
        venv.restore(&s.env);
        let me = Self::assemble(cfg, venv, s.cuts, s.q, s.rng, s.episodes_done, budget);
        if me.q.len() != 3usize.pow(me.cuts.len() as u32) * me.n_actions {
            return Err("Q-table of the wrong size".into());
        }
        Ok(me)
    }

    pub fn save(&self) -> serde_json::Value {
        let s = Saved {
            cuts: self.cuts.clone(),
            q: self.q.clone(),
            rng: self.rng.clone(),
            episodes_done: self.episodes_done,
            env: self.venv.state(),
        };
        serde_json::to_value(s).expect("serialising a Q-learner")
    }

    pub fn agent(&self) -> Agent {
        Agent::Table { cuts: self.cuts.clone(), q: self.q.clone(), n_actions: self.n_actions }
    }

    /// Linear decay from 1 to 0 over the budget (or 1 without annealing).
    fn schedule(&self) -> f64 {
        if self.cfg.anneal {
            (1.0 - self.episodes_done as f64 / self.budget as f64).max(0.0)
        } else {
            1.0
        }
    }

    /// One decision for every agent, then one Q update per agent, in order.
    pub fn step(&mut self, finished: &mut Vec<f64>) {
        let od = self.venv.obs_dim();
        let na = self.n_actions;
        self.venv.observe(&mut self.obs);
        let frac = self.schedule();
        let (eps, lr) = (self.cfg.epsilon * frac, self.cfg.lr * frac);
        for (i, row) in self.obs.chunks_exact(od).enumerate() {
            let s = tercile_state(&self.cuts, row);
            self.states[i] = s;
            let k = if self.rng.random::<f64>() < eps {
                self.rng.random_range(0..na)
            } else {
                // Random tie-breaking: with an optimistic table, ties are the
                // rule early on and always picking the first would bias the
                // exploration towards +x.
                let qs = &self.q[s * na..(s + 1) * na];
                let best = qs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                self.ties.clear();
                self.ties.extend((0..na).filter(|&k| qs[k] == best));
                self.ties[if self.ties.len() > 1 { self.rng.random_range(0..self.ties.len()) } else { 0 }]
            };
            self.act_idx[i] = k;
            axis_action(k, self.dim, &mut self.actions[i * self.dim..(i + 1) * self.dim]);
        }
        self.venv.step(&self.actions, &mut self.out);
        self.venv.observe(&mut self.obs);
        for i in 0..self.states.len() {
            // An episode ends by the clock, which the agent cannot see: bootstrap
            // from the state it ended in rather than treating it as terminal.
            let next_row = if self.out.dones[i] {
                &self.out.terminal_obs[i * od..(i + 1) * od]
            } else {
                &self.obs[i * od..(i + 1) * od]
            };
            let s2 = tercile_state(&self.cuts, next_row);
            let next_best = self.q[s2 * na..(s2 + 1) * na].iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let idx = self.states[i] * na + self.act_idx[i];
            self.q[idx] += lr * (self.out.rewards[i] + self.cfg.gamma * next_best - self.q[idx]);
            if self.out.dones[i] {
                finished.push(self.out.scores[i]);
                self.episodes_done += 1;
            }
        }
    }
}
