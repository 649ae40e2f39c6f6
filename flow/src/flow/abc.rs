//! The steady Arnold–Beltrami–Childress flow (3D, coordinates `(x, y, z)`):
//! `u_x = A sin z + C cos y`, `u_y = B sin x + A cos z`, `u_z = C sin y + B cos x`.
//! It is a Beltrami flow: its vorticity equals its velocity.

use std::ops::Range;

use super::Swarm;
use super::{Flow, Gradient};
use crate::preset::{EnvFlow, Observable, PaperEnv, Preset};
use rlflow_num::fastmath::LANES;
use rlflow_num::fastmath::{sin_cos, sin_cos_lanes, Lanes};

/// ABC flow with coefficients `a`, `b`, `c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Abc {
    pub a: f64,
    pub b: f64,
    pub c: f64,
}

impl Default for Abc {
    /// `A = √3, B = √2, C = 1`, the paper's ABC.
    fn default() -> Self {
        Self { a: 3f64.sqrt(), b: 2f64.sqrt(), c: 1.0 }
    }
}

impl Abc {
    #[inline(always)]
    fn eval(&self, x: &[f64; 3]) -> ([f64; 3], Gradient<3>) {
        let (sx, cx) = sin_cos(x[0]);
        let (sy, cy) = sin_cos(x[1]);
        let (sz, cz) = sin_cos(x[2]);
        let (a, b, c) = (self.a, self.b, self.c);
        let u = [a * sz + c * cy, b * sx + a * cz, c * sy + b * cx];
        let g = [[0.0, -c * sy, a * cz], [b * cx, 0.0, -a * sz], [-b * sx, c * cy, 0.0]];
        (u, g)
    }
}

impl EnvFlow<3> for Abc {
    const ABOUT: &'static str = "steady Arnold–Beltrami–Childress flow, A = √3, B = √2, C = 1 (the paper's ABC)";
    const PRESET: Preset =
        Preset { speed: 1.5, dt: 0.01, decision_interval: 0.1, decisions: 200, observable: Observable::Vorticity };
    const TAU_STAR: f64 = 0.72;
    const LEARNERS: PaperEnv = PaperEnv::Abc;

    fn analytic() -> Option<Self> {
        Some(Self::default())
    }
}

impl Flow<3> for Abc {
    fn same_field(&self, other: &Self) -> bool {
        self == other
    }

    #[inline(always)]
    fn velocity(&self, x: &[f64; 3], _t: f64) -> [f64; 3] {
        let (sx, cx) = sin_cos(x[0]);
        let (sy, cy) = sin_cos(x[1]);
        let (sz, cz) = sin_cos(x[2]);
        [self.a * sz + self.c * cy, self.b * sx + self.a * cz, self.c * sy + self.b * cx]
    }

    fn velocity_gradient(&self, x: &[f64; 3], _t: f64) -> ([f64; 3], Gradient<3>) {
        self.eval(x)
    }

    fn sample(&self, s: &mut Swarm<3>, agents: Range<usize>) {
        sample_simd(self, s, agents);
    }

    fn advance(&self, s: &mut Swarm<3>, substeps: usize) {
        advance_simd(self, s, substeps);
    }
}

/// The velocity of every lane: `Abc::velocity`, lane by lane.
#[inline(always)]
fn velocity_lanes<const N: usize>(f: &Abc, x: &[[f64; N]; 3]) -> [[f64; N]; 3] {
    let ((sx, cx), (sy, cy), (sz, cz)) = (sin_cos_lanes(&x[0]), sin_cos_lanes(&x[1]), sin_cos_lanes(&x[2]));
    let mut u = [[0.0; N]; 3];
    for l in 0..N {
        u[0][l] = f.a * sz[l] + f.c * cy[l];
        u[1][l] = f.b * sx[l] + f.a * cz[l];
        u[2][l] = f.c * sy[l] + f.b * cx[l];
    }
    u
}

#[inline(always)]
fn load<const N: usize>(v: &[f64], first: usize) -> [f64; N] {
    v[first..first + N].try_into().unwrap()
}

#[inline(always)]
fn store<const N: usize>(v: &mut [f64], first: usize, x: &[f64; N]) {
    v[first..first + N].copy_from_slice(x);
}

/// Velocity and gradient (`Abc::velocity_gradient`) of the vectors of
/// agents that overlap `agents`.
#[inline(always)]
fn sample_kernel(f: &Abc, s: &mut Swarm<3>, agents: Range<usize>) {
    if agents.is_empty() {
        return;
    }
    let (a, b, c) = (f.a, f.b, f.c);
    for v in agents.start / LANES..agents.end.div_ceil(LANES) {
        let first = v * LANES;
        let x: [Lanes; 3] = [load(&s.x[0], first), load(&s.x[1], first), load(&s.x[2], first)];
        let u = velocity_lanes(f, &x);
        let ((sx, cx), (sy, cy), (sz, cz)) = (sin_cos_lanes(&x[0]), sin_cos_lanes(&x[1]), sin_cos_lanes(&x[2]));
        let mut g = [[[0.0; LANES]; 3]; 3];
        for l in 0..LANES {
            g[0][1][l] = -c * sy[l];
            g[0][2][l] = a * cz[l];
            g[1][0][l] = b * cx[l];
            g[1][2][l] = -a * sz[l];
            g[2][0][l] = -b * sx[l];
            g[2][1][l] = c * cy[l];
        }
        for i in 0..3 {
            store(&mut s.u[i], first, &u[i]);
            for j in 0..3 {
                store(&mut s.grad[i][j], first, &g[i][j]);
            }
        }
    }
}

/// `substeps` RK4 steps of every agent, held in registers from the first
/// substep to the last (ABC is steady, so no time is needed), in the
/// operation order of `vecenv::advance_pointwise`, up to four vectors of
/// agents at a time ([`rlflow_num::for_blocks`]).
#[inline(always)]
fn advance_kernel(f: &Abc, s: &mut Swarm<3>, substeps: usize) {
    let len = s.padded_len();
    rlflow_num::for_blocks!(len, |first, N| advance_block::<N>(f, s, substeps, first));
    for k in &mut s.substeps_done {
        *k += substeps as u64;
    }
    sample_kernel(f, s, 0..len);
}

#[inline(always)]
fn advance_block<const N: usize>(f: &Abc, s: &mut Swarm<3>, substeps: usize, first: usize) {
    let h = s.dt;
    let mut x: [[f64; N]; 3] = [load(&s.x[0], first), load(&s.x[1], first), load(&s.x[2], first)];
    let w: [[f64; N]; 3] = [load(&s.swim[0], first), load(&s.swim[1], first), load(&s.swim[2], first)];
    let mut u: [[f64; N]; 3] = [load(&s.u[0], first), load(&s.u[1], first), load(&s.u[2], first)];
    for step in 0..substeps {
        if step > 0 {
            u = velocity_lanes(f, &x);
        }
        let (mut acc, mut p) = ([[0.0; N]; 3], [[0.0; N]; 3]);
        for d in 0..3 {
            for l in 0..N {
                let k = u[d][l] + w[d][l];
                acc[d][l] = k;
                p[d][l] = x[d][l] + 0.5 * h * k;
            }
        }
        let k2 = velocity_lanes(f, &p);
        for d in 0..3 {
            for l in 0..N {
                let k = k2[d][l] + w[d][l];
                acc[d][l] += 2.0 * k;
                p[d][l] = x[d][l] + 0.5 * h * k;
            }
        }
        let k3 = velocity_lanes(f, &p);
        for d in 0..3 {
            for l in 0..N {
                let k = k3[d][l] + w[d][l];
                acc[d][l] += 2.0 * k;
                p[d][l] = x[d][l] + h * k;
            }
        }
        let k4 = velocity_lanes(f, &p);
        for d in 0..3 {
            for l in 0..N {
                let k = k4[d][l] + w[d][l];
                x[d][l] += h / 6.0 * (acc[d][l] + k);
            }
        }
    }
    for d in 0..3 {
        store(&mut s.x[d], first, &x[d]);
    }
}

rlflow_num::simd_fn! { fn sample_simd(f: &Abc, s: &mut Swarm<3>, agents: Range<usize>) = sample_kernel; }
rlflow_num::simd_fn! { fn advance_simd(f: &Abc, s: &mut Swarm<3>, substeps: usize) = advance_kernel; }

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;

    #[test]
    fn gradient_is_exact_and_flow_incompressible() {
        check_gradient_and_divergence(&Abc::default(), 0.0);
    }

    #[test]
    fn batch_matches_pointwise() {
        check_batch_matches_pointwise(&Abc::default(), 0.01, 1.0);
    }

    #[test]
    fn vorticity_equals_velocity() {
        let f = Abc::default();
        for x in sample_points::<3>(200) {
            let (u, a) = f.velocity_gradient(&x, 0.0);
            let w = [a[2][1] - a[1][2], a[0][2] - a[2][0], a[1][0] - a[0][1]];
            for i in 0..3 {
                assert!((w[i] - u[i]).abs() < 1e-14);
            }
        }
    }
}
