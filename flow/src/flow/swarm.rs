//! The agents of a batch as a structure of arrays, the layout the flows'
//! vector kernels step, and the one-agent-at-a-time references those kernels
//! must match bit for bit. It lives with the flows (not with the batched
//! environments of [`crate::vecenv`] that own a swarm) because every flow's
//! kernel reads and writes it.

use rlflow_num::fastmath::LANES;

use super::{Flow, Gradient};

/// The agents of a batch as a structure of arrays (one array per coordinate),
/// the layout in which a flow's kernels step a whole vector of agents at once.
/// Arrays are padded to a multiple of [`LANES`]: the padding agents sit at the
/// origin, do not swim, and are stepped and sampled like the others, but
/// nothing reads them.
///
/// `u` and `grad` always hold the flow's velocity and gradient at each agent's
/// current position and time: the observation reads the gradient, and the
/// next RK4 substep starts from the velocity (its first stage is evaluated at
/// that very point), so neither is computed twice.
#[derive(Debug, Clone)]
pub struct Swarm<const D: usize> {
    /// Real agents (the arrays are longer, see [`LANES`]).
    pub n: usize,
    /// RK4 time step, and the time unit of `substeps_done`.
    pub dt: f64,
    /// Unwrapped positions.
    pub x: [Vec<f64>; D],
    /// Swimming velocity `v p` during the current decision.
    pub swim: [Vec<f64>; D],
    pub start_t: Vec<f64>,
    pub substeps_done: Vec<u64>,
    /// `u(x, t)` at the current state.
    pub u: [Vec<f64>; D],
    /// `∇u(x, t)` at the current state, `grad[i][j][k] = ∂u_i/∂x_j` of agent `k`.
    pub grad: [[Vec<f64>; D]; D],
}

impl<const D: usize> Swarm<D> {
    /// `n` agents at the origin at time 0, not swimming (samples not yet taken).
    pub fn new(n: usize, dt: f64) -> Self {
        let len = n.div_ceil(LANES).max(1) * LANES;
        let zeros = || vec![0.0; len];
        Self {
            n,
            dt,
            x: std::array::from_fn(|_| zeros()),
            swim: std::array::from_fn(|_| zeros()),
            start_t: zeros(),
            substeps_done: vec![0; len],
            u: std::array::from_fn(|_| zeros()),
            grad: std::array::from_fn(|_| std::array::from_fn(|_| zeros())),
        }
    }

    /// Length of the padded arrays (a multiple of [`LANES`]).
    pub fn padded_len(&self) -> usize {
        self.start_t.len()
    }

    #[inline]
    pub fn position(&self, k: usize) -> [f64; D] {
        std::array::from_fn(|d| self.x[d][k])
    }

    /// Absolute flow time of agent `k`: from an integer count of substeps,
    /// so that time does not drift by accumulation.
    #[inline]
    pub fn time(&self, k: usize) -> f64 {
        self.start_t[k] + self.substeps_done[k] as f64 * self.dt
    }

    #[inline]
    pub fn gradient(&self, k: usize) -> Gradient<D> {
        std::array::from_fn(|i| std::array::from_fn(|j| self.grad[i][j][k]))
    }

    /// Put the agents of `part` at `at..at + part.n` of this swarm (all
    /// their state), for a joint advance ([`crate::lockstep`]).
    pub fn copy_in(&mut self, part: &Self, at: usize) {
        let (n, r) = (part.n, at..at + part.n);
        for d in 0..D {
            self.x[d][r.clone()].copy_from_slice(&part.x[d][..n]);
            self.swim[d][r.clone()].copy_from_slice(&part.swim[d][..n]);
            self.u[d][r.clone()].copy_from_slice(&part.u[d][..n]);
            for j in 0..D {
                self.grad[d][j][r.clone()].copy_from_slice(&part.grad[d][j][..n]);
            }
        }
        self.start_t[r.clone()].copy_from_slice(&part.start_t[..n]);
        self.substeps_done[r].copy_from_slice(&part.substeps_done[..n]);
    }

    /// Give the agents at `at..at + part.n` back to `part` (what an advance
    /// changes: positions, clocks and samples).
    pub fn copy_out(&self, part: &mut Self, at: usize) {
        let (n, r) = (part.n, at..at + part.n);
        for d in 0..D {
            part.x[d][..n].copy_from_slice(&self.x[d][r.clone()]);
            part.u[d][..n].copy_from_slice(&self.u[d][r.clone()]);
            for j in 0..D {
                part.grad[d][j][..n].copy_from_slice(&self.grad[d][j][r.clone()]);
            }
        }
        part.substeps_done[..n].copy_from_slice(&self.substeps_done[r]);
    }

    /// Store the velocity and gradient of agent `k`.
    #[inline]
    pub fn set_sample(&mut self, k: usize, u: [f64; D], a: Gradient<D>) {
        for i in 0..D {
            self.u[i][k] = u[i];
            for j in 0..D {
                self.grad[i][j][k] = a[i][j];
            }
        }
    }
}

/// Sample every agent of `range` one point at a time through
/// [`Flow::velocity_gradient`]: the reference that batch kernels must match.
pub fn sample_pointwise<const D: usize, F: Flow<D>>(flow: &F, s: &mut Swarm<D>, range: std::ops::Range<usize>) {
    for k in range {
        let (u, a) = flow.velocity_gradient(&s.position(k), s.time(k));
        s.set_sample(k, u, a);
    }
}

/// `substeps` classic RK4 steps of every agent of `range`, one agent at a
/// time through [`Flow::velocity`], then a fresh sample at the end: the
/// reference that batch kernels must match bit for bit.
///
/// The first stage of the first substep is the stored velocity `s.u`;
/// `dX/dt = u(X, t) + v p` with the stage times `t, t + h/2, t + h/2 + h/2`.
pub fn advance_pointwise<const D: usize, F: Flow<D>>(
    flow: &F,
    s: &mut Swarm<D>,
    substeps: usize,
    range: std::ops::Range<usize>,
) {
    let h = s.dt;
    for k in range.clone() {
        let swim: [f64; D] = std::array::from_fn(|d| s.swim[d][k]);
        let mut x = s.position(k);
        let mut u: [f64; D] = std::array::from_fn(|d| s.u[d][k]);
        for step in 0..substeps {
            let mut t = s.time(k);
            if step > 0 {
                u = flow.velocity(&x, t);
            }
            let (mut acc, mut stage) = ([0.0; D], [0.0; D]);
            for d in 0..D {
                let k1 = u[d] + swim[d];
                acc[d] = k1;
                stage[d] = x[d] + 0.5 * h * k1;
            }
            t += 0.5 * h;
            let k2 = flow.velocity(&stage, t);
            for d in 0..D {
                let k = k2[d] + swim[d];
                acc[d] += 2.0 * k;
                stage[d] = x[d] + 0.5 * h * k;
            }
            let k3 = flow.velocity(&stage, t);
            for d in 0..D {
                let k = k3[d] + swim[d];
                acc[d] += 2.0 * k;
                stage[d] = x[d] + h * k;
            }
            t += 0.5 * h;
            let k4 = flow.velocity(&stage, t);
            for d in 0..D {
                let k = k4[d] + swim[d];
                x[d] += h / 6.0 * (acc[d] + k);
            }
            s.substeps_done[k] += 1;
        }
        for d in 0..D {
            s.x[d][k] = x[d];
        }
    }
    sample_pointwise(flow, s, range);
}
