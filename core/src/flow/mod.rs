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

pub mod abc;
pub mod tgv;
pub mod turb;

pub use abc::Abc;
pub use tgv::Tgv;
pub use turb::TurbFlow;

/// Length of the periodic cell in every direction.
pub const PERIOD: f64 = std::f64::consts::TAU;

/// A velocity gradient, `A[i][j] = ∂u_i/∂x_j`.
pub type Gradient<const D: usize> = [[f64; D]; D];

/// A `D`-dimensional, 2π-periodic, possibly unsteady velocity field.
pub trait Flow<const D: usize>: Send + Sync + Clone {
    /// The velocity `u(x, t)`.
    fn velocity(&self, x: &[f64; D], t: f64) -> [f64; D];

    /// The velocity and its gradient at `(x, t)`.
    fn velocity_gradient(&self, x: &[f64; D], t: f64) -> ([f64; D], Gradient<D>);

    /// Velocities of many points at once; `out[k] = u(xs[k], ts[k])`.
    ///
    /// The RK4 integrator calls this once per stage for a whole batch of
    /// agents. Flows override it where a batch is cheaper than a loop.
    fn velocities(&self, xs: &[[f64; D]], ts: &[f64], out: &mut [[f64; D]]) {
        assert!(xs.len() == ts.len() && xs.len() == out.len(), "batch length mismatch");
        for ((x, &t), u) in xs.iter().zip(ts).zip(out.iter_mut()) {
            *u = self.velocity(x, t);
        }
    }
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
        let mut rng = crate::rng::stream(12345, 0);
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

    pub fn check_batch_matches_pointwise<const D: usize, F: Flow<D>>(flow: &F) {
        let xs = sample_points::<D>(257);
        let ts: Vec<f64> = (0..xs.len()).map(|k| 0.01 * k as f64).collect();
        let mut out = vec![[0.0; D]; xs.len()];
        flow.velocities(&xs, &ts, &mut out);
        for k in 0..xs.len() {
            // Bit-identical: the batch path may run wider SIMD, never other arithmetic.
            assert_eq!(out[k], flow.velocity(&xs[k], ts[k]), "batch and pointwise velocity differ at {:?}", xs[k]);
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
