//! The steady Taylor–Green vortex flow (2D, coordinates `(x, z)`):
//! `u_x = −U cos x sin z`, `u_z = U sin x cos z`, stream function
//! `ψ = U cos x cos z` (`u_x = ∂ψ/∂z`, `u_z = −∂ψ/∂x`).

use std::ops::Range;

use super::Swarm;
use super::{Flow, Gradient, Interleave};
use crate::preset::{EnvFlow, Observable, PaperEnv, Preset};
use rlflow_num::fastmath::LANES;
use rlflow_num::fastmath::{sin_cos_fused, sin_cos_fused_lanes, Lanes};

/// Taylor–Green vortices of amplitude `u0` (`U`, the maximum speed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tgv {
    pub u0: f64,
}

impl Default for Tgv {
    /// `U = 0.5`, the paper's TGV.
    fn default() -> Self {
        Self { u0: 0.5 }
    }
}

impl Tgv {
    /// The stream function `ψ = U cos x cos z`; tracers keep its value.
    pub fn stream_function(&self, x: &[f64; 2]) -> f64 {
        self.u0 * x[0].cos() * x[1].cos()
    }
}

impl EnvFlow<2> for Tgv {
    const ABOUT: &'static str = "steady Taylor–Green vortices, U = 0.5 (the paper's TGV)";
    const PRESET: Preset =
        Preset { speed: 0.25, dt: 0.01, decision_interval: 1.0, decisions: 40, observable: Observable::Pair };
    const TAU_STAR: f64 = 2.0;
    const LEARNERS: PaperEnv = PaperEnv::Tgv;

    fn analytic() -> Option<Self> {
        Some(Self::default())
    }
}

impl Flow<2> for Tgv {
    fn same_field(&self, other: &Self) -> bool {
        self == other
    }

    #[inline]
    fn velocity(&self, x: &[f64; 2], _t: f64) -> [f64; 2] {
        let (sx, cx) = sin_cos_fused(x[0]);
        let (sz, cz) = sin_cos_fused(x[1]);
        [-self.u0 * cx * sz, self.u0 * sx * cz]
    }

    fn velocity_gradient(&self, x: &[f64; 2], _t: f64) -> ([f64; 2], Gradient<2>) {
        let (sx, cx) = sin_cos_fused(x[0]);
        let (sz, cz) = sin_cos_fused(x[1]);
        let u = self.u0;
        let a = [[u * sx * sz, -u * cx * cz], [u * cx * cz, -u * sx * sz]];
        // `velocity`'s products, on the sines already taken.
        ([-u * cx * sz, u * sx * cz], a)
    }

    fn sample(&self, s: &mut Swarm<2>, agents: Range<usize>) {
        sample_simd(self.u0, s, agents);
    }

    fn advance(&self, s: &mut Swarm<2>, substeps: usize) {
        advance_simd(self.u0, s, substeps, &mut NoWork);
    }

    fn advance_with(&self, s: &mut Swarm<2>, substeps: usize, work: &mut dyn Interleave) {
        if substeps == 0 {
            work.run(0, 1);
        }
        advance_with_simd(self.u0, s, substeps, work);
    }
}

/// No work to interleave: [`Flow::advance`]'s kernel, with nothing in its loop.
struct NoWork;

impl Interleave for NoWork {
    #[inline(always)]
    fn run(&mut self, _: usize, _: usize) {}
}

/// The velocity of every lane: `Tgv::velocity`, lane by lane.
#[inline(always)]
fn velocity_lanes<const N: usize>(u0: f64, x: &[f64; N], z: &[f64; N]) -> ([f64; N], [f64; N]) {
    let ((sx, cx), (sz, cz)) = (sin_cos_fused_lanes(x), sin_cos_fused_lanes(z));
    let (mut ux, mut uz) = ([0.0; N], [0.0; N]);
    for l in 0..N {
        ux[l] = -u0 * cx[l] * sz[l];
        uz[l] = u0 * sx[l] * cz[l];
    }
    (ux, uz)
}

#[inline(always)]
fn load<const N: usize>(v: &[f64], first: usize) -> [f64; N] {
    v[first..first + N].try_into().unwrap()
}

#[inline(always)]
fn store<const N: usize>(v: &mut [f64], first: usize, x: &[f64; N]) {
    v[first..first + N].copy_from_slice(x);
}

/// Velocity and gradient (`Tgv::velocity_gradient`) of the vectors of
/// agents that overlap `agents`.
#[inline(always)]
fn sample_kernel(u0: f64, s: &mut Swarm<2>, agents: Range<usize>) {
    if agents.is_empty() {
        return;
    }
    for c in agents.start / LANES..agents.end.div_ceil(LANES) {
        let first = c * LANES;
        let (x, z): (Lanes, Lanes) = (load(&s.x[0], first), load(&s.x[1], first));
        let ((sx, cx), (sz, cz)) = (sin_cos_fused_lanes(&x), sin_cos_fused_lanes(&z));
        let (mut ux, mut uz) = ([0.0; LANES], [0.0; LANES]);
        let (mut a00, mut a01, mut a10, mut a11) = ([0.0; LANES], [0.0; LANES], [0.0; LANES], [0.0; LANES]);
        for l in 0..LANES {
            ux[l] = -u0 * cx[l] * sz[l];
            uz[l] = u0 * sx[l] * cz[l];
            a00[l] = u0 * sx[l] * sz[l];
            a01[l] = -u0 * cx[l] * cz[l];
            a10[l] = u0 * cx[l] * cz[l];
            a11[l] = -u0 * sx[l] * sz[l];
        }
        store(&mut s.u[0], first, &ux);
        store(&mut s.u[1], first, &uz);
        for (g, a) in [(0, &a00), (1, &a01), (2, &a10), (3, &a11)] {
            store(&mut s.grad[g / 2][g % 2], first, a);
        }
    }
}

/// `substeps` RK4 steps of every agent, held in registers from the first
/// substep to the last (TGV is steady, so no time is needed), in the
/// operation order of `vecenv::advance_pointwise`. Up to four vectors of
/// agents go together ([`crate::vecenv::for_blocks`]): four independent
/// dependency chains (a sine polynomial is a dozen dependent operations, each
/// RK4 stage needs the previous one) keep the vector units busy.
///
/// `work` runs a piece after each RK4 stage's velocity in the first block,
/// in the same instruction stream: it is independent of the chain, so the
/// core executes it while the chain waits on its sines (a call per stage:
/// one agent's stage is ~25 ns, the call a few).
#[inline(always)]
fn advance_kernel<W: Interleave + ?Sized>(u0: f64, s: &mut Swarm<2>, substeps: usize, work: &mut W) {
    let len = s.padded_len();
    let mut work = Some(work);
    rlflow_num::for_blocks!(len, |first, N| advance_block::<N, W>(u0, s, substeps, first, work.take()));
    for k in &mut s.substeps_done {
        *k += substeps as u64;
    }
    sample_kernel(u0, s, 0..len);
}

#[inline(always)]
fn advance_block<const N: usize, W: Interleave + ?Sized>(
    u0: f64,
    s: &mut Swarm<2>,
    substeps: usize,
    first: usize,
    mut work: Option<&mut W>,
) {
    let h = s.dt;
    let (mut x, mut z): ([f64; N], [f64; N]) = (load(&s.x[0], first), load(&s.x[1], first));
    let (wx, wz): ([f64; N], [f64; N]) = (load(&s.swim[0], first), load(&s.swim[1], first));
    let (mut ux, mut uz): ([f64; N], [f64; N]) = (load(&s.u[0], first), load(&s.u[1], first));
    // A piece of work after each stage's velocity: the chain's next
    // operations then wait in the scheduler beside the work's.
    let pieces = 4 * substeps;
    let mut piece = |i: usize| {
        if let Some(w) = work.as_deref_mut() {
            w.run(i, pieces);
        }
    };
    for step in 0..substeps {
        if step > 0 {
            (ux, uz) = velocity_lanes(u0, &x, &z);
        }
        piece(4 * step);
        let (mut ax, mut az, mut px, mut pz) = ([0.0; N], [0.0; N], [0.0; N], [0.0; N]);
        for l in 0..N {
            let (kx, kz) = (ux[l] + wx[l], uz[l] + wz[l]);
            ax[l] = kx;
            az[l] = kz;
            px[l] = x[l] + 0.5 * h * kx;
            pz[l] = z[l] + 0.5 * h * kz;
        }
        let (vx, vz) = velocity_lanes(u0, &px, &pz);
        piece(4 * step + 1);
        for l in 0..N {
            let (kx, kz) = (vx[l] + wx[l], vz[l] + wz[l]);
            ax[l] += 2.0 * kx;
            az[l] += 2.0 * kz;
            px[l] = x[l] + 0.5 * h * kx;
            pz[l] = z[l] + 0.5 * h * kz;
        }
        let (vx, vz) = velocity_lanes(u0, &px, &pz);
        piece(4 * step + 2);
        for l in 0..N {
            let (kx, kz) = (vx[l] + wx[l], vz[l] + wz[l]);
            ax[l] += 2.0 * kx;
            az[l] += 2.0 * kz;
            px[l] = x[l] + h * kx;
            pz[l] = z[l] + h * kz;
        }
        let (vx, vz) = velocity_lanes(u0, &px, &pz);
        piece(4 * step + 3);
        for l in 0..N {
            let (kx, kz) = (vx[l] + wx[l], vz[l] + wz[l]);
            x[l] += h / 6.0 * (ax[l] + kx);
            z[l] += h / 6.0 * (az[l] + kz);
        }
    }
    store(&mut s.x[0], first, &x);
    store(&mut s.x[1], first, &z);
}

rlflow_num::simd_fn! { fn sample_simd(u0: f64, s: &mut Swarm<2>, agents: Range<usize>) = sample_kernel; }
rlflow_num::simd_fn! { fn advance_simd(u0: f64, s: &mut Swarm<2>, substeps: usize, work: &mut NoWork) = advance_kernel::<NoWork>; }
rlflow_num::simd_fn! {
    fn advance_with_simd(u0: f64, s: &mut Swarm<2>, substeps: usize, work: &mut dyn Interleave) = advance_kernel::<dyn Interleave>;
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;

    #[test]
    fn gradient_is_exact_and_flow_incompressible() {
        check_gradient_and_divergence(&Tgv::default(), 0.0);
    }

    #[test]
    fn batch_matches_pointwise() {
        check_batch_matches_pointwise(&Tgv::default(), 0.01, 1.0);
    }

    #[test]
    fn velocity_derives_from_the_stream_function() {
        let f = Tgv::default();
        let h = 1e-6;
        for x in sample_points::<2>(200) {
            let u = f.velocity(&x, 0.0);
            let dpsi_dz = (f.stream_function(&[x[0], x[1] + h]) - f.stream_function(&[x[0], x[1] - h])) / (2.0 * h);
            let dpsi_dx = (f.stream_function(&[x[0] + h, x[1]]) - f.stream_function(&[x[0] - h, x[1]])) / (2.0 * h);
            assert!((u[0] - dpsi_dz).abs() < 1e-8 && (u[1] + dpsi_dx).abs() < 1e-8);
        }
    }
}
