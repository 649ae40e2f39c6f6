//! The steady Taylor–Green vortex flow (2D, coordinates `(x, z)`):
//! `u_x = −U cos x sin z`, `u_z = U sin x cos z`, stream function
//! `ψ = U cos x cos z` (`u_x = ∂ψ/∂z`, `u_z = −∂ψ/∂x`).

use super::{Flow, Gradient};
use crate::fastmath::sin_cos;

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

impl Flow<2> for Tgv {
    #[inline]
    fn velocity(&self, x: &[f64; 2], _t: f64) -> [f64; 2] {
        let (sx, cx) = sin_cos(x[0]);
        let (sz, cz) = sin_cos(x[1]);
        [-self.u0 * cx * sz, self.u0 * sx * cz]
    }

    fn velocity_gradient(&self, x: &[f64; 2], t: f64) -> ([f64; 2], Gradient<2>) {
        let (sx, cx) = sin_cos(x[0]);
        let (sz, cz) = sin_cos(x[1]);
        let u = self.u0;
        let a = [[u * sx * sz, -u * cx * cz], [u * cx * cz, -u * sx * sz]];
        (self.velocity(x, t), a)
    }

    fn velocities(&self, xs: &[[f64; 2]], ts: &[f64], out: &mut [[f64; 2]]) {
        assert!(xs.len() == ts.len() && xs.len() == out.len(), "batch length mismatch");
        let u0 = self.u0;
        crate::simd_dispatch!(velocities_kernel(u0, xs, out));
    }
}

/// A plain loop over the inlined branch-free kernel: LLVM vectorises it.
#[inline(always)]
fn velocities_kernel(u0: f64, xs: &[[f64; 2]], out: &mut [[f64; 2]]) {
    for (x, u) in xs.iter().zip(out.iter_mut()) {
        let (sx, cx) = sin_cos(x[0]);
        let (sz, cz) = sin_cos(x[1]);
        *u = [-u0 * cx * sz, u0 * sx * cz];
    }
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
        check_batch_matches_pointwise(&Tgv::default());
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
