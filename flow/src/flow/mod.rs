//! Flows: the velocity field the agent swims in, and its gradient.
//!
//! A flow is `D`-dimensional and 2π-periodic in every coordinate. Positions
//! handed to a flow may be unwrapped (the agent keeps its true displacement);
//! each flow wraps them as it needs: the analytic flows are periodic by
//! construction, a data-driven flow wraps before it interpolates.
//!
//! Time is absolute and per point, because agents of an unsteady flow start at
//! different times. A flow is `Send + Sync` and cheap to clone, so one copy
//! (an `Arc` to its data for TURB) serves every agent on every thread.
//!
//! The gradient convention is `A[i][j] = ∂u_i/∂x_j`.
//!
//! Agents are stepped in batches laid out as a structure of arrays
//! ([`Swarm`]): a flow may override [`Flow::sample`] and [`Flow::advance`]
//! with vector kernels, which must give the same bits as the pointwise
//! reference (checked by `check_batch_matches_pointwise` and by
//! `core/tests/env_golden.rs`).

pub mod abc;
pub mod otgv;
pub mod swarm;
pub mod tgv;
pub mod turb;
pub mod turb2d;
pub mod turb3d;

pub use abc::Abc;
pub use tgv::Tgv;
pub use turb::TurbFlow;
pub use turb2d::Turb2dFlow;
pub use turb3d::Turb3dFlow;

use std::ops::Range;

pub use swarm::Swarm;

/// Length of the periodic cell in every direction.
pub const PERIOD: f64 = std::f64::consts::TAU;

/// A velocity gradient, `A[i][j] = ∂u_i/∂x_j`.
pub type Gradient<const D: usize> = [[f64; D]; D];

/// A `D`-dimensional, 2π-periodic, possibly unsteady velocity field.
pub trait Flow<const D: usize>: Send + Sync + Clone {
    /// The velocity `u(x, t)`.
    fn velocity(&self, x: &[f64; D], t: f64) -> [f64; D];

    /// Whether `other` is the same velocity field (the same parameters, the
    /// same record), so that agents of both may be stepped in one swarm
    /// ([`crate::lockstep`]). `false` is always safe, only slower.
    fn same_field(&self, other: &Self) -> bool;

    /// The velocity and its gradient at `(x, t)`.
    fn velocity_gradient(&self, x: &[f64; D], t: f64) -> ([f64; D], Gradient<D>);

    /// Store [`Self::velocity_gradient`] at the current position and time of
    /// every agent of `agents` in `s.u` and `s.grad`. A batch kernel may
    /// sample whole vectors of [`crate::vecenv::LANES`] agents around the
    /// range (the others' samples are recomputed to the same bits).
    fn sample(&self, s: &mut Swarm<D>, agents: Range<usize>) {
        swarm::sample_pointwise(self, s, agents);
    }

    /// Advance every agent of `s` by `substeps` RK4 steps of `s.dt`
    /// (`dX/dt = u(X, t) + swim`), starting from the stored sample, and
    /// sample the flow at the end. Flows override it with batch kernels that
    /// give the same bits as [`swarm::advance_pointwise`], the
    /// default.
    fn advance(&self, s: &mut Swarm<D>, substeps: usize) {
        let n = s.n;
        swarm::advance_pointwise(self, s, substeps, 0..n);
    }

    /// [`Self::advance`], with `work` done in the same call: the bits of
    /// the agents are those of `advance`, and all of `work` is done when it
    /// returns. A flow whose substeps are one latency-bound chain (TGV with
    /// one agent) runs a piece of `work` after each RK4 stage, so that work
    /// which does not depend on the flow fills the execution units the chain
    /// leaves idle; the default does all of it first.
    fn advance_with(&self, s: &mut Swarm<D>, substeps: usize, work: &mut dyn Interleave) {
        work.run(0, 1);
        self.advance(s, substeps);
    }
}

/// Work that [`Flow::advance_with`] interleaves with the substeps of a
/// decision (A2C's critic update, which the next decision's flow does not
/// depend on).
pub trait Interleave {
    /// Piece `piece` of `pieces`: called for `piece = 0, 1, …, pieces − 1`
    /// in turn, once each; the work must be complete after the last.
    fn run(&mut self, piece: usize, pieces: usize);
}

/// Reduce a coordinate to the periodic cell `[0, 2π)`.
#[inline]
pub fn wrap(x: f64) -> f64 {
    let w = x.rem_euclid(PERIOD);
    // rem_euclid can round up to exactly PERIOD for tiny negative inputs.
    if w >= PERIOD {
        0.0
    } else {
        w
    }
}

#[cfg(test)]
pub(crate) mod testing {
    //! Checks that every flow must pass: exact gradients and incompressibility.
    use super::*;

    /// Central finite differences of the velocity, step `h`.
    pub fn fd_gradient<const D: usize, F: Flow<D>>(flow: &F, x: &[f64; D], t: f64, h: f64) -> Gradient<D> {
        let mut a = [[0.0; D]; D];
        for j in 0..D {
            let (mut xp, mut xm) = (*x, *x);
            xp[j] += h;
            xm[j] -= h;
            let (up, um) = (flow.velocity(&xp, t), flow.velocity(&xm, t));
            for i in 0..D {
                a[i][j] = (up[i] - um[i]) / (2.0 * h);
            }
        }
        a
    }

    /// Deterministic pseudo-random points spread over a few periodic cells.
    pub fn sample_points<const D: usize>(n: usize) -> Vec<[f64; D]> {
        use rand::Rng as _;
        let mut rng = rlflow_num::rng::stream(12345, 0);
        (0..n).map(|_| std::array::from_fn(|_| rng.random_range(-3.0 * PERIOD..3.0 * PERIOD))).collect()
    }

    pub fn check_gradient_and_divergence<const D: usize, F: Flow<D>>(flow: &F, t: f64) {
        for x in sample_points::<D>(500) {
            let (u, a) = flow.velocity_gradient(&x, t);
            assert_eq!(u, flow.velocity(&x, t), "velocity_gradient and velocity disagree at {x:?}");
            let fd = fd_gradient(flow, &x, t, 1e-5);
            for i in 0..D {
                for j in 0..D {
                    assert!(
                        (a[i][j] - fd[i][j]).abs() < 1e-8,
                        "A[{i}][{j}] = {} but finite differences give {} at {x:?}",
                        a[i][j],
                        fd[i][j]
                    );
                }
            }
            let div: f64 = (0..D).map(|i| a[i][i]).sum();
            assert!(div.abs() < 1e-14, "divergence {div} at {x:?}");
        }
    }

    /// The flow's batch kernels against the pointwise reference, bit for bit,
    /// on `n` agents (a partial vector at the end when `n % LANES != 0`) with
    /// scattered positions, times and swimming velocities.
    pub fn check_batch_matches_pointwise<const D: usize, F: Flow<D>>(flow: &F, dt: f64, max_t: f64) {
        use super::swarm::{advance_pointwise, sample_pointwise};
        use rlflow_num::fastmath::LANES;
        for n in [1, LANES - 1, 3 * LANES + 5] {
            let xs = sample_points::<D>(n);
            let mut s = Swarm::<D>::new(n, dt);
            for (k, x) in xs.iter().enumerate() {
                for d in 0..D {
                    s.x[d][k] = x[d];
                    s.swim[d][k] = 0.3 * (k as f64 + d as f64).sin();
                }
                s.start_t[k] = max_t * (k as f64 * 0.618).fract();
                s.substeps_done[k] = k as u64 % 3;
            }
            let mut reference = s.clone();
            let all = 0..s.padded_len();
            flow.sample(&mut s, all.clone());
            sample_pointwise(flow, &mut reference, all.clone());
            assert_same(&s, &reference, n, "sample");
            for substeps in [1, 3] {
                flow.advance(&mut s, substeps);
                advance_pointwise(flow, &mut reference, substeps, all.clone());
                assert_same(&s, &reference, n, "advance");
            }
        }
    }

    fn assert_same<const D: usize>(a: &Swarm<D>, b: &Swarm<D>, n: usize, what: &str) {
        for k in 0..n {
            assert_eq!(a.position(k), b.position(k), "{what}: positions of agent {k} of {n}");
            assert_eq!(a.time(k), b.time(k), "{what}: time of agent {k} of {n}");
            for d in 0..D {
                assert_eq!(a.u[d][k].to_bits(), b.u[d][k].to_bits(), "{what}: u[{d}] of agent {k} of {n}");
            }
            let (ga, gb) = (a.gradient(k), b.gradient(k));
            for i in 0..D {
                for j in 0..D {
                    assert_eq!(ga[i][j].to_bits(), gb[i][j].to_bits(), "{what}: A[{i}][{j}] of agent {k} of {n}");
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_stays_in_the_cell() {
        for x in [-1e-300, -PERIOD, -3.5, 0.0, 1.0, PERIOD, 7.0 * PERIOD + 0.5] {
            let w = wrap(x);
            assert!((0.0..PERIOD).contains(&w), "wrap({x}) = {w}");
        }
        assert!((wrap(PERIOD + 0.25) - 0.25).abs() < 1e-15);
    }
}
