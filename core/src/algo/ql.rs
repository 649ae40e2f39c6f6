//! Tabular Q-learning (Watkins) over tercile-binned observations (docs/science.md §4).
//!
//! Each observation component falls in one of 3 bins cut at the terciles of
//! sampled observations, giving `3^d` states; the actions are the axis
//! directions (±x, ±z in 2D; ±x, ±y, ±z in 3D). Q starts optimistic (20.0)
//! so every action gets tried; ε-greedy exploration and the learning rate
//! both decay linearly to 0 over the budget (the paper's text). The authors'
//! released code decayed them differently ([`Decay::Compound`] for ε,
//! [`Decay::Constant`] for α): both are options. Agents of a batch update the one
//! table in agent order after each decision, so the result does not depend on
//! anything but the seed.

use rand::Rng as _;

use crate::agent::{axis_action, Agent};
use crate::algo::{Bound, MAX_REAL};
use crate::env::{EnvName, Environment, PaperEnv};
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
    /// How ε decays over the budget. Default: linear (paper, Table A2).
    pub epsilon_decay: Decay,
    /// How α decays over the budget. Default: linear (paper, Table A2).
    pub lr_decay: Decay,
    /// Discount factor γ. Default: 0.95 in TGV and ABC, 0.99 in TURB (paper, Table A2).
    pub gamma: f64,
    /// Initial value of every Q entry. Default: 20.0 (the authors' optimistic start, docs/science.md §4).
    pub q_init: f64,
    /// Agents simulated together. Default: 1 (textbook Q-learning; not in the paper).
    pub n_envs: usize,
    /// Observations sampled for the terciles. Default: 10⁶ (the authors' TGV number, docs/science.md §4).
    pub norm_samples: usize,
}

impl QlConfig {
    pub fn preset(env: EnvName) -> Self {
        Self {
            lr: 0.8,
            epsilon: 0.1,
            epsilon_decay: Decay::Linear,
            lr_decay: Decay::Linear,
            gamma: if env.learners() == PaperEnv::Turb { 0.99 } else { 0.95 },
            q_init: 20.0,
            n_envs: 1,
            norm_samples: 1_000_000,
        }
    }
}

rlflow_flow::partial_config! {
    /// Overrides of [`QlConfig`] (and `anneal`, both decays at once: see
    /// [`crate::algo::AlgoOverrides::set`]).
    pub struct QlOverrides for QlConfig {
        /// Learning rate α at the start.
        lr: f64 = Bound::real(0.0, 1.0),
        /// ε of ε-greedy exploration at the start.
        epsilon: f64 = Bound::real(0.0, 1.0),
        /// How ε decays over the budget.
        epsilon_decay: Decay = Bound::Choice(&["linear", "compound", "constant"]),
        /// How α decays over the budget.
        lr_decay: Decay = Bound::Choice(&["linear", "constant"]),
        /// Discount factor γ.
        gamma: f64 = Bound::real(0.0, 1.0),
        /// Initial value of every Q entry.
        q_init: f64 = Bound::real(-MAX_REAL, MAX_REAL),
        /// Agents simulated together.
        n_envs: usize = Bound::int(1, 100_000),
        /// Observations sampled for the terciles.
        norm_samples: usize = Bound::int(2, 100_000_000),
    }
}

/// How ε or α goes from its initial value towards 0 over the budget of `E` episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Decay {
    /// `x₀ (1 − e/E)` during episode `e` (the paper's "annealed to 0").
    Linear,
    /// Multiplied by `1 − e/(E − 1)` at every decision of episode `e`, as
    /// the authors' released code does for ε: ε is below 10⁻³ after a few
    /// hundred episodes, so exploration comes from the optimistic start and
    /// random tie-breaks.
    Compound,
    /// `x₀` throughout (the authors' α).
    Constant,
}

rlflow_flow::choice_param!(Decay);

/// The part of a Q-learner that a checkpoint keeps.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Saved {
    cuts: Vec<[f64; 2]>,
    q: Vec<f64>,
    rng: Rng,
    episodes_done: u64,
    env: VecEnvState,
    /// The running ε of [`Decay::Compound`].
    #[serde(default)]
    epsilon_now: Option<f64>,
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
    /// The running ε of [`Decay::Compound`] (the initial ε otherwise).
    epsilon_now: f64,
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
        let eps = cfg.epsilon;
        Self::assemble(cfg, venv, cuts, q, rng::stream(seed, rng::purpose::POLICY), 0, eps, budget)
    }

    fn assemble(
        cfg: QlConfig,
        venv: Box<dyn VecEnvironment>,
        cuts: Vec<[f64; 2]>,
        q: Vec<f64>,
        rng: Rng,
        episodes_done: u64,
        epsilon_now: f64,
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
            epsilon_now,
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
        let eps = s.epsilon_now.unwrap_or(cfg.epsilon);
        let me = Self::assemble(cfg, venv, s.cuts, s.q, s.rng, s.episodes_done, eps, budget);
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
            epsilon_now: Some(self.epsilon_now),
        };
        serde_json::to_value(s).expect("serialising a Q-learner")
    }

    pub fn agent(&self) -> Agent {
        Agent::Table { cuts: self.cuts.clone(), q: self.q.clone(), n_actions: self.n_actions }
    }

    /// `1 − e/E`: the linear schedule's fraction during episode `e`.
    fn linear(&self) -> f64 {
        (1.0 - self.episodes_done as f64 / self.budget as f64).max(0.0)
    }

    /// ε and α for the next decision.
    fn rates(&mut self) -> (f64, f64) {
        let eps = match self.cfg.epsilon_decay {
            Decay::Linear => self.cfg.epsilon * self.linear(),
            Decay::Constant => self.cfg.epsilon,
            Decay::Compound => {
                let e = self.episodes_done as f64;
                let frac = if self.budget > 1 { (1.0 - e / (self.budget - 1) as f64).max(0.0) } else { 1.0 };
                self.epsilon_now *= frac;
                self.epsilon_now
            }
        };
        let lr = match self.cfg.lr_decay {
            Decay::Linear => self.cfg.lr * self.linear(),
            // `lr_decay` refuses compound.
            Decay::Constant | Decay::Compound => self.cfg.lr,
        };
        (eps, lr)
    }

    /// One decision for every agent, then one Q update per agent, in order.
    pub fn step(&mut self, finished: &mut Vec<f64>) {
        let od = self.venv.obs_dim();
        let na = self.n_actions;
        self.venv.observe(&mut self.obs);
        let (eps, lr) = self.rates();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvConfig;

    #[test]
    fn compound_epsilon_is_the_authors_running_product() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
        let mut cfg = QlConfig::preset(EnvName::Tgv);
        cfg.set("norm_samples", "500").unwrap();
        cfg.set("epsilon_decay", "compound").unwrap();
        cfg.set("lr_decay", "constant").unwrap();
        let budget = 2000;
        let mut l = QlLearner::new(cfg, &env, 0, budget);
        let mut finished = Vec::new();
        let mut want = 0.1f64;
        while l.episodes_done < 60 {
            // ε is multiplied by 1 − e/(E − 1) at each decision of episode e.
            want *= 1.0 - l.episodes_done as f64 / (budget - 1) as f64;
            l.step(&mut finished);
            assert_eq!(l.epsilon_now, want);
        }
        // After 60 of 2000 episodes of 40 decisions: 0.1 Π (1 − k/1999)^40 ≈ 0.1 e^{−40·60²/(2·1999)}.
        assert!(want < 1e-16 && want > 0.0, "{want}");
        // α stays 0.8, and a checkpoint carries the running ε.
        assert_eq!(l.rates().1, 0.8);
        let back = QlLearner::restore(l.cfg.clone(), &env, 0, budget, l.save()).unwrap();
        assert_eq!(back.epsilon_now, l.epsilon_now);
        let e = QlConfig::preset(EnvName::Tgv).set("lr_decay", "compound").unwrap_err().to_string();
        assert!(e.contains("linear or constant"), "{e}");
    }
}
