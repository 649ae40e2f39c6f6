//! TURB2D: the TURB flow's 2D turbulence at four times its Reynolds number,
//! recorded by the same solver and read through the same interpolation
//! ([`TurbFlow`]) from a record of its own (docs/turb.md, "TURB2D").
//!
//! What changes from TURB: the grid doubles (512²) and the hyperviscosity
//! `ν₄` falls 2⁸ = 256-fold, so that the damping `ν₄ k⁸` at the new largest
//! kept wavenumber equals TURB's at its own, and the dissipation wavenumber
//! `k_d` doubles. In the enstrophy cascade of 2D turbulence the Reynolds
//! number goes as `(k_d/k_f)²`, so with the forcing shell, the forcing, and
//! the drag (which set the large scales, `u_rms` and `τ_ω`) unchanged, the
//! Reynolds number is four times TURB's and the cascade one octave longer.
//! The record is shorter (35 time units instead of 50) because each frame
//! is four times larger: 3.7 GB.

use std::ops::Range;

use super::turb::{TurbDatasetConfig, TurbFlow};
use super::{Flow, Gradient, Interleave, Swarm};
use crate::preset::{EnvFlow, Observable, PaperEnv, Preset, Split, StartTimes};

/// The TURB2D record's configuration: TURB's with the grid doubled, the
/// hyperviscosity scaled by 2⁻⁸, and 3501 frames.
pub fn record_config() -> TurbDatasetConfig {
    let mut cfg = TurbDatasetConfig::default();
    cfg.dns.n = 512;
    cfg.dns.hyperviscosity /= 256.0;
    cfg.frames = 3501;
    cfg
}

/// The TURB2D flow: a TURB record of [`record_config`].
#[derive(Debug, Clone)]
pub struct Turb2dFlow(pub TurbFlow);

impl EnvFlow<2> for Turb2dFlow {
    const ABOUT: &'static str = "2D turbulence at 4× TURB's Reynolds number (512², the same forcing and drag), \
         recorded from rlflow's own DNS; not in the paper";
    /// TURB's agent: the large scales are TURB's, so `v ≈ u_rms/2` still.
    const PRESET: Preset =
        Preset { speed: 2.0, dt: 0.01, decision_interval: 0.01, decisions: 500, observable: Observable::Triple };
    const TAU_STAR: f64 = 0.23;
    const LEARNERS: PaperEnv = PaperEnv::Turb;

    /// Frames [0, 2000] start training episodes (they end by frame 2500),
    /// [2500, 3000] test episodes.
    fn starts(split: Split) -> StartTimes {
        let dt = super::turb::TURB_FRAME_DT;
        let (first, last) = match split {
            Split::Train => (0.0, 2000.0),
            Split::Test => (2500.0, 3000.0),
        };
        StartTimes { first: first * dt, last: last * dt, step: dt }
    }

    fn analytic() -> Option<Self> {
        None
    }
}

impl Flow<2> for Turb2dFlow {
    fn same_field(&self, other: &Self) -> bool {
        self.0.same_field(&other.0)
    }

    #[inline]
    fn velocity(&self, x: &[f64; 2], t: f64) -> [f64; 2] {
        self.0.velocity(x, t)
    }

    fn velocity_gradient(&self, x: &[f64; 2], t: f64) -> ([f64; 2], Gradient<2>) {
        self.0.velocity_gradient(x, t)
    }

    fn sample(&self, s: &mut Swarm<2>, agents: Range<usize>) {
        self.0.sample(s, agents)
    }

    fn advance(&self, s: &mut Swarm<2>, substeps: usize) {
        self.0.advance(s, substeps)
    }

    fn advance_with(&self, s: &mut Swarm<2>, substeps: usize, work: &mut dyn Interleave) {
        self.0.advance_with(s, substeps, work)
    }
}
