//! Batched agent dynamics: many agents of one environment stepped together.
//!
//! Between decisions an agent obeys `dX/dt = u(X, t) + v p`, integrated with
//! classic RK4 at `dt`; positions are kept unwrapped, so the reward (the
//! z-displacement over a decision) is the true distance travelled even across
//! cell boundaries. The agents of a batch are a [`Swarm`] (a structure of
//! arrays), which a flow advances with its own vector kernel
//! ([`Flow::advance`]: eight agents per AVX-512 register, every stage of
//! every substep in registers); [`advance_pointwise`] is the reference that
//! every kernel reproduces bit for bit. Nothing is allocated while stepping.
//!
//! [`VecEnvironment`] is the object-safe face that learners and the evaluator
//! use: flat `f64` slices of observations and actions, one row per agent.

use rand::Rng as _;

use crate::env::{EnvConfig, EnvFlow, Environment, FlowVisitor};
use crate::flow::{Flow, Interleave, PERIOD};
use crate::lockstep::{self, JointStep};
use rlflow_num::rng::{self, Rng};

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
    /// [`Self::step`], with `work` interleaved with the substeps
    /// ([`Flow::advance_with`]): the same bits, and `work` done on return.
    fn step_with(&mut self, actions: &[f64], out: &mut StepOutput, work: &mut dyn Interleave);
    /// Unwrapped position of agent `i`.
    fn position(&self, i: usize) -> Vec<f64>;
    /// Absolute flow time of agent `i`.
    fn time(&self, i: usize) -> f64;
    fn state(&self) -> VecEnvState;
    fn restore(&mut self, state: &VecEnvState);
}

pub use crate::flow::swarm::{advance_pointwise, sample_pointwise, Swarm};
pub use rlflow_num::fastmath::LANES;

/// Agents of a `D`-dimensional environment over flow `F`.
pub struct VecEnv<const D: usize, F: Flow<D> + 'static> {
    config: EnvConfig,
    flow: F,
    reset: AutoReset,
    rng: Rng,
    substeps: usize,
    swarm: Swarm<D>,
    start_z: Vec<f64>,
    decisions_done: Vec<usize>,
    // Scratch, kept to avoid allocating per step.
    z_before: Vec<f64>,
    obs_scratch: Vec<f64>,
    /// The swarm of a joint advance this batch led ([`crate::lockstep`]).
    joint: Option<Swarm<D>>,
}

impl<const D: usize, F: Flow<D> + 'static> VecEnv<D, F> {
    /// `n` agents, all reset from the stream of `seed`. `config` must be valid.
    pub fn new(config: EnvConfig, flow: F, n: usize, reset: AutoReset, seed: u64) -> Self {
        assert_eq!(config.dim(), D, "config of dimension {} for a {D}D flow", config.dim());
        config.validate().expect("VecEnv::new takes a validated config");
        let obs_dim = config.obs_dim();
        let mut env = Self {
            substeps: config.substeps(),
            swarm: Swarm::new(n, config.dt),
            config,
            flow,
            reset,
            rng: rng::stream(seed, rng::purpose::TRAIN_ENV),
            start_z: vec![0.0; n],
            decisions_done: vec![0; n],
            z_before: vec![0.0; n],
            obs_scratch: vec![0.0; obs_dim],
            joint: None,
        };
        // The padding agents too must hold a valid sample.
        let all = 0..env.swarm.padded_len();
        env.flow.sample(&mut env.swarm, all);
        env.reset_all();
        env
    }

    pub fn flow(&self) -> &F {
        &self.flow
    }

    /// One decision of every agent; `work` (if any) goes to the flow's substeps.
    fn step_inner(&mut self, actions: &[f64], out: &mut StepOutput, work: Option<&mut dyn Interleave>) {
        let n = self.swarm.n;
        assert_eq!(actions.len(), n * D, "action buffer of the wrong length");
        for (i, p) in actions.chunks_exact(D).enumerate() {
            let squares = p.iter().map(|c| c * c).sum::<f64>();
            if squares.is_finite() && squares >= f64::MIN_POSITIVE {
                let scale = self.config.speed / squares.sqrt();
                for d in 0..D {
                    self.swarm.swim[d][i] = scale * p[d];
                }
                continue;
            }
            // The squares overflowed (a finite component past ~1e154) or
            // fell below the normal range (all components under ~1e-154):
            // the direction is still defined, so scale it by its largest
            // component first. Only a zero or non-finite direction means
            // "do not swim" (not NaN; and not `0 × p`, NaN for a non-finite
            // component).
            let largest = p.iter().fold(0.0_f64, |m, c| m.max(c.abs()));
            if !largest.is_finite() || largest == 0.0 || p.iter().any(|c| c.is_nan()) {
                for d in 0..D {
                    self.swarm.swim[d][i] = 0.0;
                }
                continue;
            }
            let norm = p.iter().map(|c| (c / largest) * (c / largest)).sum::<f64>().sqrt();
            for d in 0..D {
                self.swarm.swim[d][i] = self.config.speed * (p[d] / largest) / norm;
            }
        }
        self.z_before.copy_from_slice(&self.swarm.x[D - 1][..n]);
        if lockstep::active() {
            lockstep::hand_over(self, work);
        } else {
            match work {
                Some(work) => self.flow.advance_with(&mut self.swarm, self.substeps, work),
                None => self.flow.advance(&mut self.swarm, self.substeps),
            }
        }

        let od = self.obs_dim();
        out.rewards.resize(n, 0.0);
        out.dones.resize(n, false);
        out.scores.resize(n, f64::NAN);
        out.terminal_obs.resize(n * od, 0.0);
        let norm = self.config.speed * self.config.episode_time();
        let mut rng = self.rng.clone();
        let mut reset = None::<std::ops::Range<usize>>;
        for i in 0..n {
            let z = self.swarm.x[D - 1][i];
            out.rewards[i] = z - self.z_before[i];
            self.decisions_done[i] += 1;
            let done = self.decisions_done[i] >= self.config.decisions;
            out.dones[i] = done;
            if done {
                out.scores[i] = (z - self.start_z[i]) / norm;
                let row = &mut out.terminal_obs[i * od..(i + 1) * od];
                self.config.observable.compute(&self.swarm.gradient(i), row);
                if self.reset == AutoReset::On {
                    self.place(i, &mut rng);
                    reset = Some(reset.map_or(i..i + 1, |r| r.start..i + 1));
                }
            } else {
                out.scores[i] = f64::NAN;
            }
        }
        self.rng = rng;
        if let Some(r) = reset {
            self.flow.sample(&mut self.swarm, r);
        }
    }

    /// Restart agent `i` from `rng` without sampling the flow there.
    fn place(&mut self, i: usize, rng: &mut Rng) {
        let start = self.config.start;
        let k = if start.count() > 1 { rng.random_range(0..start.count()) } else { 0 };
        let x: [f64; D] = std::array::from_fn(|_| rng.random::<f64>() * PERIOD);
        for d in 0..D {
            self.swarm.x[d][i] = x[d];
        }
        self.start_z[i] = x[D - 1];
        self.swarm.start_t[i] = start.time(k);
        self.swarm.substeps_done[i] = 0;
        self.decisions_done[i] = 0;
    }
}

impl<const D: usize, F: Flow<D> + 'static> VecEnvironment for VecEnv<D, F> {
    fn config(&self) -> &EnvConfig {
        &self.config
    }

    fn n_envs(&self) -> usize {
        self.swarm.n
    }

    fn obs_dim(&self) -> usize {
        self.obs_scratch.len()
    }

    fn act_dim(&self) -> usize {
        D
    }

    fn reset_slot(&mut self, i: usize, rng: &mut Rng) {
        assert!(i < self.swarm.n, "agent {i} of a batch of {}", self.swarm.n);
        self.place(i, rng);
        self.flow.sample(&mut self.swarm, i..i + 1);
    }

    fn reset_all(&mut self) {
        let mut rng = self.rng.clone();
        for i in 0..self.swarm.n {
            self.place(i, &mut rng);
        }
        self.rng = rng;
        let n = self.swarm.n;
        self.flow.sample(&mut self.swarm, 0..n);
    }

    fn observe(&self, obs: &mut [f64]) {
        let od = self.obs_dim();
        assert_eq!(obs.len(), self.swarm.n * od, "observation buffer of the wrong length");
        for (i, row) in obs.chunks_exact_mut(od).enumerate() {
            self.config.observable.compute(&self.swarm.gradient(i), row);
        }
    }

    fn step(&mut self, actions: &[f64], out: &mut StepOutput) {
        self.step_inner(actions, out, None);
    }

    fn step_with(&mut self, actions: &[f64], out: &mut StepOutput, work: &mut dyn Interleave) {
        self.step_inner(actions, out, Some(work));
    }

    fn position(&self, i: usize) -> Vec<f64> {
        self.swarm.position(i).to_vec()
    }

    fn time(&self, i: usize) -> f64 {
        self.swarm.time(i)
    }

    fn state(&self) -> VecEnvState {
        let n = self.swarm.n;
        VecEnvState {
            positions: (0..n).map(|i| self.swarm.position(i).to_vec()).collect(),
            start_z: self.start_z.clone(),
            start_times: self.swarm.start_t[..n].to_vec(),
            substeps_done: self.swarm.substeps_done[..n].to_vec(),
            decisions_done: self.decisions_done.clone(),
            rng: self.rng.clone(),
        }
    }

    fn restore(&mut self, s: &VecEnvState) {
        let n = self.swarm.n;
        assert_eq!(s.positions.len(), n, "state of a batch of another size");
        for (i, q) in s.positions.iter().enumerate() {
            assert_eq!(q.len(), D, "state of a {}D batch", q.len());
            for d in 0..D {
                self.swarm.x[d][i] = q[d];
            }
        }
        self.start_z.clone_from(&s.start_z);
        self.swarm.start_t[..n].copy_from_slice(&s.start_times);
        self.swarm.substeps_done[..n].copy_from_slice(&s.substeps_done);
        self.decisions_done.clone_from(&s.decisions_done);
        self.rng = s.rng.clone();
        self.flow.sample(&mut self.swarm, 0..n);
    }
}

impl<const D: usize, F: Flow<D> + 'static> JointStep for VecEnv<D, F> {
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }

    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }

    fn joins(&self, other: &dyn JointStep) -> bool {
        other.as_any().downcast_ref::<Self>().is_some_and(|o| {
            o.substeps == self.substeps
                && o.swarm.dt.to_bits() == self.swarm.dt.to_bits()
                && self.flow.same_field(&o.flow)
        })
    }

    fn advance_together(&mut self, others: &mut [&mut dyn JointStep], work: Option<&mut dyn Interleave>) {
        let mut others: Vec<&mut Self> = others
            .iter_mut()
            .map(|o| o.as_any_mut().downcast_mut::<Self>().expect("advance_together with a batch that joins"))
            .collect();
        let total = self.swarm.n + others.iter().map(|o| o.swarm.n).sum::<usize>();
        let mut joint = match self.joint.take() {
            Some(j) if j.n == total && j.dt.to_bits() == self.swarm.dt.to_bits() => j,
            _ => {
                let mut j = Swarm::new(total, self.swarm.dt);
                // The padding agents too must hold a valid sample.
                let all = 0..j.padded_len();
                self.flow.sample(&mut j, all);
                j
            }
        };
        let mut at = 0;
        for s in std::iter::once(&self.swarm).chain(others.iter().map(|o| &o.swarm)) {
            joint.copy_in(s, at);
            at += s.n;
        }
        match work {
            Some(work) => self.flow.advance_with(&mut joint, self.substeps, work),
            None => self.flow.advance(&mut joint, self.substeps),
        }
        let mut at = 0;
        for s in std::iter::once(&mut self.swarm).chain(others.iter_mut().map(|o| &mut o.swarm)) {
            joint.copy_out(s, at);
            at += s.n;
        }
        self.joint = Some(joint);
    }
}

// Making a batch lives here rather than in `env`, so that `env` (configs and
// flows) does not depend on the simulator built on it.
impl Environment {
    /// A batch of `n` simulated agents. With [`AutoReset::On`] a finished
    /// episode restarts at once from a random start drawn from `seed`'s stream.
    pub fn vec_env(&self, n: usize, reset: AutoReset, seed: u64) -> Box<dyn VecEnvironment> {
        struct Make<'a> {
            config: &'a EnvConfig,
            n: usize,
            reset: AutoReset,
            seed: u64,
        }
        impl FlowVisitor for Make<'_> {
            type Out = Box<dyn VecEnvironment>;
            fn visit<const D: usize, F: Flow<D> + EnvFlow<D>>(self, flow: &F) -> Self::Out {
                Box::new(VecEnv::<D, F>::new(self.config.clone(), flow.clone(), self.n, self.reset, self.seed))
            }
        }
        self.flow.visit(Make { config: &self.config, n, reset, seed })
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
        env.swarm.x[0][0] = x0[0];
        env.swarm.x[1][0] = x0[1];
        env.flow.sample(&mut env.swarm, 0..1);
        let mut out = StepOutput::default();
        env.step(&[0.0, 1.0], &mut out);
        env.swarm.position(0)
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
        let x0 = env.swarm.position(0);
        let flow = Abc::default();
        let (mut integral, mut prev) = (0.0, flow.velocity(&env.swarm.position(0), 0.0)[2] + cfg.speed);
        let mut out = StepOutput::default();
        let mut total_reward = 0.0;
        let steps = 200;
        for _ in 0..steps {
            env.step(&[0.0, 0.0, 1.0], &mut out);
            total_reward += out.rewards[0];
            let now = flow.velocity(&env.swarm.position(0), 0.0)[2] + cfg.speed;
            integral += 0.5 * (prev + now) * cfg.decision_interval;
            prev = now;
        }
        let dz = env.swarm.position(0)[2] - x0[2];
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
    fn a_non_finite_direction_means_do_not_swim() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Abc)).unwrap();
        let (mut a, mut b) = (env.vec_env(3, AutoReset::Off, 5), env.vec_env(3, AutoReset::Off, 5));
        let (mut out_a, mut out_b) = (StepOutput::default(), StepOutput::default());
        a.step(&[f64::NAN, 0.0, 1.0, f64::INFINITY, 1.0, 1.0, 0.0, 0.0, 0.0], &mut out_a);
        b.step(&[0.0; 9], &mut out_b);
        assert_eq!(out_a.rewards, out_b.rewards);
        assert!(out_a.rewards.iter().all(|r| r.is_finite()));
    }

    #[test]
    fn a_finite_direction_past_the_range_of_its_squares_still_swims_that_way() {
        // [1e308, 1e308] and [1e-320, 0] are finite, non-zero directions:
        // they swim as [1, 1] and [1, 0] do, not as "do not swim".
        let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
        for (extreme, plain) in [
            ([1e308, 1e308, -1e200, 3e200, 1e-320, 0.0], [1.0, 1.0, -1.0, 3.0, 1.0, 0.0]),
            ([1e-160, -2e-160, 5e-324, 5e-324, -1e160, 1e-10], [1.0, -2.0, 1.0, 1.0, -1.0, 0.0]),
        ] {
            let (mut a, mut b, mut still) = (
                env.vec_env(3, AutoReset::Off, 5),
                env.vec_env(3, AutoReset::Off, 5),
                env.vec_env(3, AutoReset::Off, 5),
            );
            let (mut out_a, mut out_b, mut out_c) =
                (StepOutput::default(), StepOutput::default(), StepOutput::default());
            a.step(&extreme, &mut out_a);
            b.step(&plain, &mut out_b);
            still.step(&[0.0; 6], &mut out_c);
            for i in 0..3 {
                assert!(
                    (out_a.rewards[i] - out_b.rewards[i]).abs() < 1e-12,
                    "{extreme:?} {:?} {:?}",
                    out_a.rewards,
                    out_b.rewards
                );
                assert!(out_a.rewards[i] != out_c.rewards[i], "{extreme:?}: agent {i} did not swim");
            }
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
