//! Batched agent dynamics: many agents of one environment stepped together.
//!
//! Between decisions an agent obeys `dX/dt = u(X, t) + v p`, integrated with
//! classic RK4 at `dt`; positions are kept unwrapped, so the reward (the
//! z-displacement over a decision) is the true distance travelled even across
//! cell boundaries. All agents of a batch advance through each RK4 stage
//! together, so a flow evaluates its velocity on a whole batch at once
//! ([`Flow::velocities`]) and nothing is allocated while stepping.
//!
//! [`VecEnvironment`] is the object-safe face that learners and the evaluator
//! use: flat `f64` slices of observations and actions, one row per agent.

use rand::Rng as _;

use crate::env::{EnvConfig, Environment, FlowKind};
use crate::flow::{Flow, PERIOD};
use crate::rng::{self, Rng};

/// What happens to an agent whose episode ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutoReset {
    /// Restart it at once from a random start (training).
    On,
    /// Leave it where it is (evaluation runs whole episodes in lockstep).
    Off,
}

/// Per-agent results of one decision, refilled by every [`VecEnvironment::step`].
#[derive(Debug, Clone, Default)]
pub struct StepOutput {
    /// z-displacement of each agent during the decision.
    pub rewards: Vec<f64>,
    /// Whether the agent's episode ended with this decision.
    pub dones: Vec<bool>,
    /// For agents whose episode ended: the score `Z/(vT)` of that episode.
    pub scores: Vec<f64>,
    /// For agents whose episode ended: the observation at the end of the
    /// episode, before any reset (row-major, `obs_dim` per agent).
    pub terminal_obs: Vec<f64>,
}

/// The state of a batch that a checkpoint must keep to resume bit-identically.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VecEnvState {
    pub positions: Vec<Vec<f64>>,
    pub start_z: Vec<f64>,
    pub start_times: Vec<f64>,
    pub substeps_done: Vec<u64>,
    pub decisions_done: Vec<usize>,
    pub rng: Rng,
}

/// A batch of agents in one environment, seen through flat slices.
pub trait VecEnvironment: Send {
    fn config(&self) -> &EnvConfig;
    fn n_envs(&self) -> usize;
    fn obs_dim(&self) -> usize;
    /// Dimension of a swimming direction (2 or 3).
    fn act_dim(&self) -> usize;
    /// Restart agent `i` from a random start drawn from `rng`.
    fn reset_slot(&mut self, i: usize, rng: &mut Rng);
    /// Restart every agent, in order, from the batch's own random stream.
    fn reset_all(&mut self);
    /// Current observations, `n_envs × obs_dim`.
    fn observe(&self, obs: &mut [f64]);
    /// Swim for one decision interval with the given directions
    /// (`n_envs × act_dim`, normalised here), then report.
    fn step(&mut self, actions: &[f64], out: &mut StepOutput);
    /// Unwrapped position of agent `i`.
    fn position(&self, i: usize) -> Vec<f64>;
    /// Absolute flow time of agent `i`.
    fn time(&self, i: usize) -> f64;
    fn state(&self) -> VecEnvState;
    fn restore(&mut self, state: &VecEnvState);
}

/// Agents of a `D`-dimensional environment over flow `F`.
pub struct VecEnv<const D: usize, F: Flow<D> + 'static> {
    config: EnvConfig,
    flow: F,
    reset: AutoReset,
    rng: Rng,
    substeps: usize,
    pos: Vec<[f64; D]>,
    start_z: Vec<f64>,
    start_t: Vec<f64>,
    substeps_done: Vec<u64>,
    decisions_done: Vec<usize>,
    // Scratch for RK4, kept to avoid allocating per step.
    swim: Vec<[f64; D]>,
    stage: Vec<[f64; D]>,
    stage_t: Vec<f64>,
    k: Vec<[f64; D]>,
    acc: Vec<[f64; D]>,
    obs_scratch: Vec<f64>,
}

impl<const D: usize, F: Flow<D> + 'static> VecEnv<D, F> {
    /// `n` agents, all reset from the stream of `seed`. `config` must be valid.
    pub fn new(config: EnvConfig, flow: F, n: usize, reset: AutoReset, seed: u64) -> Self {
        assert_eq!(config.dim(), D, "config of dimension {} for a {D}D flow", config.dim());
        config.validate().expect("VecEnv::new takes a validated config");
        let obs_dim = config.obs_dim();
        let mut env = Self {
            substeps: config.substeps(),
            config,
            flow,
            reset,
            rng: rng::stream(seed, rng::purpose::TRAIN_ENV),
            pos: vec![[0.0; D]; n],
            start_z: vec![0.0; n],
            start_t: vec![0.0; n],
            substeps_done: vec![0; n],
            decisions_done: vec![0; n],
            swim: vec![[0.0; D]; n],
            stage: vec![[0.0; D]; n],
            stage_t: vec![0.0; n],
            k: vec![[0.0; D]; n],
            acc: vec![[0.0; D]; n],
            obs_scratch: vec![0.0; obs_dim],
        };
        env.reset_all();
        env
    }

    pub fn flow(&self) -> &F {
        &self.flow
    }

    #[inline]
    fn now(&self, i: usize) -> f64 {
        // From an integer count, so that time does not drift by accumulation.
        self.start_t[i] + self.substeps_done[i] as f64 * self.config.dt
    }

    fn observe_one(&self, i: usize, out: &mut [f64]) {
        let (_, a) = self.flow.velocity_gradient(&self.pos[i], self.now(i));
        self.config.observable.compute(&a, out);
    }

    /// One RK4 substep of length `h` for every agent.
    fn rk4_substep(&mut self, h: f64) {
        let n = self.pos.len();
        for i in 0..n {
            self.stage_t[i] = self.now(i);
        }
        // k1 at (x, t)
        self.flow.velocities(&self.pos, &self.stage_t, &mut self.k);
        for i in 0..n {
            for d in 0..D {
                let k = self.k[i][d] + self.swim[i][d];
                self.acc[i][d] = k;
                self.stage[i][d] = self.pos[i][d] + 0.5 * h * k;
            }
            self.stage_t[i] += 0.5 * h;
        }
        // k2 at (x + h/2 k1, t + h/2)
        self.flow.velocities(&self.stage, &self.stage_t, &mut self.k);
        for i in 0..n {
            for d in 0..D {
                let k = self.k[i][d] + self.swim[i][d];
                self.acc[i][d] += 2.0 * k;
                self.stage[i][d] = self.pos[i][d] + 0.5 * h * k;
            }
        }
        // k3 at (x + h/2 k2, t + h/2)
        self.flow.velocities(&self.stage, &self.stage_t, &mut self.k);
        for i in 0..n {
            for d in 0..D {
                let k = self.k[i][d] + self.swim[i][d];
                self.acc[i][d] += 2.0 * k;
                self.stage[i][d] = self.pos[i][d] + h * k;
            }
            self.stage_t[i] += 0.5 * h;
        }
        // k4 at (x + h k3, t + h)
        self.flow.velocities(&self.stage, &self.stage_t, &mut self.k);
        for i in 0..n {
            for d in 0..D {
                let k = self.k[i][d] + self.swim[i][d];
                self.pos[i][d] += h / 6.0 * (self.acc[i][d] + k);
            }
            self.substeps_done[i] += 1;
        }
    }
}

impl<const D: usize, F: Flow<D> + 'static> VecEnvironment for VecEnv<D, F> {
    fn config(&self) -> &EnvConfig {
        &self.config
    }

    fn n_envs(&self) -> usize {
        self.pos.len()
    }

    fn obs_dim(&self) -> usize {
        self.obs_scratch.len()
    }

    fn act_dim(&self) -> usize {
        D
    }

    fn reset_slot(&mut self, i: usize, rng: &mut Rng) {
        let start = self.config.start;
        let k = if start.count() > 1 { rng.random_range(0..start.count()) } else { 0 };
        let x: [f64; D] = std::array::from_fn(|_| rng.random::<f64>() * PERIOD);
        self.pos[i] = x;
        self.start_z[i] = x[D - 1];
        self.start_t[i] = start.time(k);
        self.substeps_done[i] = 0;
        self.decisions_done[i] = 0;
    }

    fn reset_all(&mut self) {
        let mut rng = self.rng.clone();
        for i in 0..self.pos.len() {
            self.reset_slot(i, &mut rng);
        }
        self.rng = rng;
    }

    fn observe(&self, obs: &mut [f64]) {
        let od = self.obs_dim();
        assert_eq!(obs.len(), self.pos.len() * od, "observation buffer of the wrong length");
        for (i, row) in obs.chunks_exact_mut(od).enumerate() {
            self.observe_one(i, row);
        }
    }

    fn step(&mut self, actions: &[f64], out: &mut StepOutput) {
        let n = self.pos.len();
        assert_eq!(actions.len(), n * D, "action buffer of the wrong length");
        for (i, p) in actions.chunks_exact(D).enumerate() {
            let norm = p.iter().map(|c| c * c).sum::<f64>().sqrt();
            // A zero or non-finite direction means "do not swim" rather than NaN.
            let scale = if norm > 0.0 && norm.is_finite() { self.config.speed / norm } else { 0.0 };
            for d in 0..D {
                self.swim[i][d] = scale * p[d];
            }
        }
        let z_before: Vec<f64> = self.pos.iter().map(|x| x[D - 1]).collect();
        let h = self.config.dt;
        for _ in 0..self.substeps {
            self.rk4_substep(h);
        }

        let od = self.obs_dim();
        out.rewards.resize(n, 0.0);
        out.dones.resize(n, false);
        out.scores.resize(n, f64::NAN);
        out.terminal_obs.resize(n * od, 0.0);
        let norm = self.config.speed * self.config.episode_time();
        let mut rng = self.rng.clone();
        for i in 0..n {
            out.rewards[i] = self.pos[i][D - 1] - z_before[i];
            self.decisions_done[i] += 1;
            let done = self.decisions_done[i] >= self.config.decisions;
            out.dones[i] = done;
            if done {
                out.scores[i] = (self.pos[i][D - 1] - self.start_z[i]) / norm;
                let mut row = std::mem::take(&mut self.obs_scratch);
                self.observe_one(i, &mut row);
                out.terminal_obs[i * od..(i + 1) * od].copy_from_slice(&row);
                self.obs_scratch = row;
                if self.reset == AutoReset::On {
                    self.reset_slot(i, &mut rng);
                }
            } else {
                out.scores[i] = f64::NAN;
            }
        }
        self.rng = rng;
    }

    fn position(&self, i: usize) -> Vec<f64> {
        self.pos[i].to_vec()
    }

    fn time(&self, i: usize) -> f64 {
        self.now(i)
    }

    fn state(&self) -> VecEnvState {
        VecEnvState {
            positions: self.pos.iter().map(|x| x.to_vec()).collect(),
            start_z: self.start_z.clone(),
            start_times: self.start_t.clone(),
            substeps_done: self.substeps_done.clone(),
            decisions_done: self.decisions_done.clone(),
            rng: self.rng.clone(),
        }
    }

    fn restore(&mut self, s: &VecEnvState) {
        assert_eq!(s.positions.len(), self.pos.len(), "state of a batch of another size");
        for (p, q) in self.pos.iter_mut().zip(&s.positions) {
            p.copy_from_slice(q);
        }
        self.start_z.clone_from(&s.start_z);
        self.start_t.clone_from(&s.start_times);
        self.substeps_done.clone_from(&s.substeps_done);
        self.decisions_done.clone_from(&s.decisions_done);
        self.rng = s.rng.clone();
    }
}

// Making a batch lives here rather than in `env`, so that `env` (configs and
// flows) does not depend on the simulator built on it.
impl Environment {
    /// A batch of `n` simulated agents. With [`AutoReset::On`] a finished
    /// episode restarts at once from a random start drawn from `seed`'s stream.
    pub fn vec_env(&self, n: usize, reset: AutoReset, seed: u64) -> Box<dyn VecEnvironment> {
        match &self.flow {
            FlowKind::Tgv(f) => Box::new(VecEnv::<2, _>::new(self.config.clone(), *f, n, reset, seed)),
            FlowKind::Abc(f) => Box::new(VecEnv::<3, _>::new(self.config.clone(), *f, n, reset, seed)),
            FlowKind::Turb(f) => Box::new(VecEnv::<2, _>::new(self.config.clone(), f.clone(), n, reset, seed)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvName, Environment};
    use crate::flow::{Abc, Tgv};

    /// A single passive tracer (v = 0) in TGV, integrated for `t_end`.
    fn tracer(x0: [f64; 2], dt: f64, t_end: f64) -> [f64; 2] {
        let mut cfg = EnvConfig::preset(EnvName::Tgv);
        cfg.speed = 0.0;
        cfg.dt = dt;
        cfg.decision_interval = t_end;
        cfg.decisions = 1;
        let mut env = VecEnv::<2, _>::new(cfg, Tgv::default(), 1, AutoReset::Off, 0);
        env.pos[0] = x0;
        let mut out = StepOutput::default();
        env.step(&[0.0, 1.0], &mut out);
        env.pos[0]
    }

    #[test]
    fn rk4_converges_at_fourth_order() {
        let x0 = [0.3, 1.1];
        let reference = tracer(x0, 1e-4, 4.0);
        let err = |dt: f64| {
            let x = tracer(x0, dt, 4.0);
            ((x[0] - reference[0]).powi(2) + (x[1] - reference[1]).powi(2)).sqrt()
        };
        let (e1, e2, e3) = (err(0.2), err(0.1), err(0.05));
        for (a, b) in [(e1, e2), (e2, e3)] {
            let order = (a / b).log2();
            assert!((order - 4.0).abs() < 0.25, "observed order {order} (errors {e1:e}, {e2:e}, {e3:e})");
        }
    }

    #[test]
    fn a_passive_tracer_keeps_its_stream_function() {
        let f = Tgv::default();
        for x0 in [[0.3, 1.1], [2.0, -0.4], [5.9, 3.3]] {
            let x = tracer(x0, 0.01, 40.0);
            let (p0, p1) = (f.stream_function(&x0), f.stream_function(&x));
            assert!((p0 - p1).abs() < 1e-9, "ψ drifted from {p0} to {p1}");
        }
    }

    #[test]
    fn unwrapped_displacement_is_the_integral_of_the_velocity() {
        // A swimmer in ABC crosses many cells; its displacement must equal the
        // time integral of u + v p along its path (trapezoid on a fine record).
        let cfg = EnvConfig::preset(EnvName::Abc);
        let mut env = VecEnv::<3, _>::new(cfg.clone(), Abc::default(), 1, AutoReset::Off, 3);
        let x0 = env.pos[0];
        let flow = Abc::default();
        let (mut integral, mut prev) = (0.0, flow.velocity(&env.pos[0], 0.0)[2] + cfg.speed);
        let mut out = StepOutput::default();
        let mut total_reward = 0.0;
        let steps = 200;
        for _ in 0..steps {
            env.step(&[0.0, 0.0, 1.0], &mut out);
            total_reward += out.rewards[0];
            let now = flow.velocity(&env.pos[0], 0.0)[2] + cfg.speed;
            integral += 0.5 * (prev + now) * cfg.decision_interval;
            prev = now;
        }
        let dz = env.pos[0][2] - x0[2];
        assert!(dz.abs() > 2.0 * PERIOD, "the swimmer should cross cells (dz = {dz})");
        assert!((total_reward - dz).abs() < 1e-9);
        // Trapezoid error at decision resolution: small compared with dz.
        assert!((integral - dz).abs() < 0.02 * dz.abs(), "integral {integral} vs displacement {dz}");
        assert!(out.dones[0] && (out.scores[0] - dz / (cfg.speed * cfg.episode_time())).abs() < 1e-12);
    }

    #[test]
    fn naive_swimmer_in_still_water_scores_one() {
        // Zero flow amplitude: p = z gives Z = vT exactly.
        let cfg = EnvConfig::preset(EnvName::Tgv);
        let mut env = VecEnv::<2, _>::new(cfg.clone(), Tgv { u0: 0.0 }, 4, AutoReset::Off, 1);
        let mut out = StepOutput::default();
        for _ in 0..cfg.decisions {
            env.step(&[0.0, 1.0, 0.0, 2.0, 0.0, 0.5, 0.0, 1.0], &mut out);
        }
        for i in 0..4 {
            assert!(out.dones[i] && (out.scores[i] - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn state_restore_continues_identically() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
        let mut a = env.vec_env(5, AutoReset::On, 9);
        let mut out = StepOutput::default();
        let acts: Vec<f64> = (0..10).map(|k| (k as f64).sin()).collect();
        for _ in 0..30 {
            a.step(&acts, &mut out);
        }
        let snapshot = a.state();
        let mut b = env.vec_env(5, AutoReset::On, 1234);
        b.restore(&snapshot);
        let mut out_b = StepOutput::default();
        for _ in 0..60 {
            a.step(&acts, &mut out);
            b.step(&acts, &mut out_b);
            assert_eq!(out.rewards, out_b.rewards);
        }
        assert_eq!(a.state(), b.state());
    }
}
