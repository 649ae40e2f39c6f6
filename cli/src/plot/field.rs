//! The flow as a picture needs it: velocity, gradient, vorticity and stream
//! function at any point, for whichever flow an environment holds.

use anyhow::Result;
use rlflow_core::env::{DynSampler, Environment};
use rlflow_core::flow::PERIOD;

/// A flow behind an environment, seen without its dimension in the type.
pub struct FlowView {
    pub dim: usize,
    sample: DynSampler,
}

impl FlowView {
    pub fn of(env: &Environment) -> Result<Self> {
        Ok(Self { dim: env.flow.dim(), sample: env.flow.sampler() })
    }

    /// Velocity and row-major gradient `A[i][j] = ∂u_i/∂x_j` at `(x, t)`.
    pub fn sample(&self, x: &[f64], t: f64) -> (Vec<f64>, Vec<f64>) {
        (self.sample)(x, t)
    }

    /// Out-of-plane vorticity `ω = ∂x u_z − ∂z u_x` of a 2D flow.
    pub fn vorticity2(&self, x: f64, z: f64, t: f64) -> f64 {
        assert_eq!(self.dim, 2, "vorticity2 of a {}D flow", self.dim);
        let (_, a) = self.sample(&[x, z], t);
        a[2] - a[1]
    }

    /// The same in-plane vorticity `∂x u_z − ∂z u_x` of a 3D flow on the
    /// plane `y = y0` (`= −ω_y`, so that it reads as the 2D flows' ω).
    pub fn vorticity_xz(&self, x: f64, y0: f64, z: f64, t: f64) -> f64 {
        assert_eq!(self.dim, 3, "vorticity_xz of a {}D flow", self.dim);
        let (_, a) = self.sample(&[x, y0, z], t);
        a[6] - a[2]
    }

    /// Stream function `ψ` of a 2D incompressible flow (`u_x = ∂ψ/∂z`,
    /// `u_z = −∂ψ/∂x`) on an `n × n` grid over `[x0, x0 + 2π]`: `psi[j][i]` at
    /// `(x0 + i h, z0 + j h)`, `h = 2π/(n−1)`. Integrated from the velocity
    /// with the trapezoid rule (any flow, analytic or gridded), first up the
    /// left edge and then along each row.
    pub fn stream_function2(&self, (x0, z0): (f64, f64), n: usize, t: f64) -> Vec<Vec<f64>> {
        assert!(self.dim == 2 && n >= 2, "stream function of a {}D flow on {n} points", self.dim);
        let h = PERIOD / (n - 1) as f64;
        let u = |i: usize, j: usize| self.sample(&[x0 + i as f64 * h, z0 + j as f64 * h], t).0;
        let mut psi = vec![vec![0.0; n]; n];
        let mut below = u(0, 0);
        for j in 1..n {
            let here = u(0, j);
            psi[j][0] = psi[j - 1][0] + 0.5 * h * (below[0] + here[0]);
            below = here;
        }
        for (j, row) in psi.iter_mut().enumerate() {
            let mut left = u(0, j);
            for i in 1..n {
                let here = u(i, j);
                row[i] = row[i - 1] - 0.5 * h * (left[1] + here[1]);
                left = here;
            }
        }
        psi
    }

    /// The largest |value| of `f` over a grid on one periodic cell, for scales.
    pub fn max_abs(&self, n: usize, f: impl Fn(f64, f64) -> f64) -> f64 {
        let h = PERIOD / n as f64;
        let mut m: f64 = 0.0;
        for j in 0..n {
            for i in 0..n {
                m = m.max(f(i as f64 * h, j as f64 * h).abs());
            }
        }
        if m > 0.0 {
            m
        } else {
            1.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_core::env::{EnvConfig, EnvName};
    use rlflow_core::flow::Tgv;

    fn tgv() -> FlowView {
        FlowView::of(&Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap()).unwrap()
    }

    #[test]
    fn tgv_vorticity_is_the_analytic_one() {
        // ψ = U cos x cos z gives ω = −∇²ψ = 2U cos x cos z.
        let f = tgv();
        for (x, z) in [(0.3, 1.2), (2.0, -0.7), (5.5, 4.4)] {
            let want = 2.0 * 0.5 * f64::cos(x) * f64::cos(z);
            assert!((f.vorticity2(x, z, 0.0) - want).abs() < 1e-12);
        }
    }

    #[test]
    fn integrated_stream_function_matches_tgv_up_to_a_constant() {
        let f = tgv();
        let n = 129;
        let psi = f.stream_function2((0.0, 0.0), n, 0.0);
        let h = PERIOD / (n - 1) as f64;
        let exact = |i: usize, j: usize| Tgv::default().stream_function(&[i as f64 * h, j as f64 * h]);
        let offset = psi[0][0] - exact(0, 0);
        for j in (0..n).step_by(7) {
            for i in (0..n).step_by(5) {
                assert!((psi[j][i] - offset - exact(i, j)).abs() < 1e-3, "ψ at ({i}, {j})");
            }
        }
    }
}
