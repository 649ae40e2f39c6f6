//! The steady Arnold–Beltrami–Childress flow (3D, coordinates `(x, y, z)`):
//! `u_x = A sin z + C cos y`, `u_y = B sin x + A cos z`, `u_z = C sin y + B cos x`.
//! It is a Beltrami flow: its vorticity equals its velocity.

use super::{Flow, Gradient};
use crate::fastmath::sin_cos;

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

impl Flow<3> for Abc {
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

    fn velocities(&self, xs: &[[f64; 3]], ts: &[f64], out: &mut [[f64; 3]]) {
        assert!(xs.len() == ts.len() && xs.len() == out.len(), "batch length mismatch");
        let flow = *self;
        crate::simd_dispatch!(velocities_kernel(&flow, xs, out));
    }
}

#[inline(always)]
fn velocities_kernel(flow: &Abc, xs: &[[f64; 3]], out: &mut [[f64; 3]]) {
    for (x, u) in xs.iter().zip(out.iter_mut()) {
        *u = flow.velocity(x, 0.0);
    }
}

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
        check_batch_matches_pointwise(&Abc::default());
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
