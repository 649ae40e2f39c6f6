//! The time-periodic Taylor–Green vortex (2D, coordinates `(x, z)`): the
//! cells of [`super::Tgv`] oscillating sideways,
//! `ψ = U cos(x + B sin ωt) cos z`, so that
//! `u_x = −U cos(x + s) sin z`, `u_z = U sin(x + s) cos z` with
//! `s(t) = B sin ωt`. It is the time-periodic cellular flow that Solomon &
//! Gollub used for chaotic transport between convection rolls (Phys. Rev. A
//! 38, 6280, 1988): a tracer of the steady TGV stays on its streamline, one
//! of this flow crosses from cell to cell.
//!
//! The gradient is TGV's at the shifted point, so it keeps TGV's symmetry
//! (`∂x u_z = −∂z u_x`, `∂z u_z = −∂x u_x`) and the `pair` observable still
//! holds all of it; what the agent cannot sense is the phase `ωt`.
//!
//! Its batch kernels are the pointwise references of [`super::swarm`]: the
//! flow is registered with no SIMD of its own, which is what a new flow
//! needs to start with.

use super::{Flow, Gradient};
use crate::preset::{EnvFlow, Observable, PaperEnv, Preset, Split, StartTimes};
use rlflow_num::fastmath::sin_cos_fused;

/// TGV cells of amplitude `u0` displaced by `b sin(omega t)` along x.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OscillatingTgv {
    pub u0: f64,
    pub b: f64,
    pub omega: f64,
}

/// Distinct phases an episode may start at: the period in 64 steps.
pub const START_PHASES: u32 = 64;

impl Default for OscillatingTgv {
    /// `U = 0.5` as the paper's TGV; `B = 0.5`, a sixth of a cell's width
    /// (π); `ω = 0.5`, one oscillation per `4π`, the turnover time of the
    /// cells' core (`2π/U`). The cells then move at up to `Bω = 0.25`, the
    /// swimmer's speed.
    fn default() -> Self {
        Self { u0: 0.5, b: 0.5, omega: 0.5 }
    }
}

impl OscillatingTgv {
    /// The period of the flow, `2π/ω`.
    pub fn period(&self) -> f64 {
        std::f64::consts::TAU / self.omega
    }

    /// The sideways shift of the cells at time `t`, `B sin ωt`.
    #[inline]
    pub fn shift(&self, t: f64) -> f64 {
        self.b * (self.omega * t).sin()
    }

    /// The stream function `ψ = U cos(x + s) cos z`.
    pub fn stream_function(&self, x: &[f64; 2], t: f64) -> f64 {
        self.u0 * (x[0] + self.shift(t)).cos() * x[1].cos()
    }
}

impl EnvFlow<2> for OscillatingTgv {
    const ABOUT: &'static str =
        "time-periodic Taylor–Green vortices, U = 0.5, cells shifted by 0.5 sin(0.5 t) (Solomon & Gollub 1988)";
    /// TGV's agent: the same speed, decisions and episode length.
    const PRESET: Preset =
        Preset { speed: 0.25, dt: 0.01, decision_interval: 1.0, decisions: 40, observable: Observable::Pair };
    /// `rlflow-cli sweep-tau surf OTGV` (docs/flows.md).
    const TAU_STAR: f64 = 2.0;
    const LEARNERS: PaperEnv = PaperEnv::Tgv;

    /// Episodes start at [`START_PHASES`] phases of one period, in both
    /// splits: an analytic flow has no unseen part.
    fn starts(split: Split) -> StartTimes {
        let _ = split;
        let step = Self::default().period() / START_PHASES as f64;
        StartTimes { first: 0.0, last: step * (START_PHASES - 1) as f64, step }
    }

    fn analytic() -> Option<Self> {
        Some(Self::default())
    }
}

impl Flow<2> for OscillatingTgv {
    fn same_field(&self, other: &Self) -> bool {
        self == other
    }

    #[inline]
    fn velocity(&self, x: &[f64; 2], t: f64) -> [f64; 2] {
        let (sx, cx) = sin_cos_fused(x[0] + self.shift(t));
        let (sz, cz) = sin_cos_fused(x[1]);
        [-self.u0 * cx * sz, self.u0 * sx * cz]
    }

    fn velocity_gradient(&self, x: &[f64; 2], t: f64) -> ([f64; 2], Gradient<2>) {
        let (sx, cx) = sin_cos_fused(x[0] + self.shift(t));
        let (sz, cz) = sin_cos_fused(x[1]);
        let u = self.u0;
        let a = [[u * sx * sz, -u * cx * cz], [u * cx * cz, -u * sx * sz]];
        ([-u * cx * sz, u * sx * cz], a)
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::{check_batch_matches_pointwise, check_gradient_and_divergence, sample_points};
    use super::super::Tgv;
    use super::*;

    #[test]
    fn gradient_is_exact_and_divergence_free_at_every_phase() {
        let f = OscillatingTgv::default();
        for t in [0.0, 0.7, 3.0, 11.9, 40.0] {
            check_gradient_and_divergence(&f, t);
        }
    }

    #[test]
    fn velocity_is_the_curl_of_the_stream_function() {
        // u_x = ∂ψ/∂z, u_z = −∂ψ/∂x, by central differences.
        let (f, h) = (OscillatingTgv::default(), 1e-5);
        for (k, x) in sample_points::<2>(200).into_iter().enumerate() {
            let t = 0.37 * k as f64;
            let psi = |dx: f64, dz: f64| f.stream_function(&[x[0] + dx, x[1] + dz], t);
            let u = f.velocity(&x, t);
            assert!((u[0] - (psi(0.0, h) - psi(0.0, -h)) / (2.0 * h)).abs() < 1e-9, "u_x at {x:?}, t = {t}");
            assert!((u[1] + (psi(h, 0.0) - psi(-h, 0.0)) / (2.0 * h)).abs() < 1e-9, "u_z at {x:?}, t = {t}");
        }
    }

    #[test]
    fn it_is_periodic_in_time_and_without_oscillation_is_tgv_bit_for_bit() {
        let f = OscillatingTgv::default();
        let tgv = Tgv { u0: f.u0 };
        let still = OscillatingTgv { b: 0.0, ..f };
        for x in sample_points::<2>(200) {
            let (u, a) = f.velocity_gradient(&x, 1.3);
            let (u2, a2) = f.velocity_gradient(&x, 1.3 + 3.0 * f.period());
            for i in 0..2 {
                assert!((u[i] - u2[i]).abs() < 1e-12);
                for j in 0..2 {
                    assert!((a[i][j] - a2[i][j]).abs() < 1e-12);
                }
            }
            assert_eq!(still.velocity_gradient(&x, 5.0), tgv.velocity_gradient(&x, 5.0));
        }
    }

    #[test]
    fn tgv_symmetry_holds_so_the_pair_observable_is_complete() {
        let f = OscillatingTgv::default();
        for (k, x) in sample_points::<2>(100).into_iter().enumerate() {
            let (_, a) = f.velocity_gradient(&x, k as f64);
            assert_eq!(a[1][0], -a[0][1]);
            assert_eq!(a[1][1], -a[0][0]);
        }
    }

    #[test]
    fn starts_cover_one_period() {
        let s = OscillatingTgv::starts(Split::Train);
        assert_eq!(s.count(), START_PHASES as u64);
        let p = OscillatingTgv::default().period();
        assert!((s.last + s.step - p).abs() < 1e-12);
        assert_eq!(s, OscillatingTgv::starts(Split::Test));
    }

    #[test]
    fn batch_matches_pointwise() {
        check_batch_matches_pointwise(&OscillatingTgv::default(), 0.01, 30.0);
    }
}
