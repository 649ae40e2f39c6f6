//! Policies: from an observation to a swimming direction.
//!
//! The analytic baselines of the paper live here: naive (`p = ẑ`), surfing
//! (`p ∝ expm(τ G)ᵀ ẑ`, Monthiller et al. 2022) and surfing snapped to the
//! axis actions that Q-learning uses. Surfing reads `G` from the observation
//! itself ([`Observable::matrix`]), so it sees exactly what a learner sees.

use std::fmt;
use std::str::FromStr;

use nalgebra::{Matrix2, Matrix3};

use crate::env::Observable;

/// A deterministic map from observation to swimming direction.
pub trait Policy: Sync {
    /// Writes the direction for `obs` into `dir` (any non-zero length; the
    /// environment normalises it).
    fn act(&self, obs: &[f64], dir: &mut [f64]);

    /// Directions for a batch of observations (row-major). Policies with a
    /// batched implementation (networks) override this.
    fn act_batch(&self, obs: &[f64], obs_dim: usize, dirs: &mut [f64], act_dim: usize) {
        for (o, d) in obs.chunks_exact(obs_dim).zip(dirs.chunks_exact_mut(act_dim)) {
            self.act(o, d);
        }
    }
}

/// Errors in policy names and parameters.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PolicyError {
    #[error("unknown policy {0:?} (expected naive, surf, surf-discrete or model:PATH)")]
    Unknown(String),
    #[error("invalid tau {0} (expected a number in [0, {MAX_TAU}])")]
    BadTau(f64),
}

/// Largest surfing horizon τ: 25 times the largest τ* of the paper (TGV's 2).
pub const MAX_TAU: f64 = 100.0;

/// The analytic baselines by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BaselineName {
    Naive,
    Surf,
    SurfDiscrete,
}

impl FromStr for BaselineName {
    type Err = PolicyError;
    fn from_str(s: &str) -> Result<Self, PolicyError> {
        match s.to_ascii_lowercase().as_str() {
            "naive" => Ok(BaselineName::Naive),
            "surf" | "surfing" => Ok(BaselineName::Surf),
            "surf-discrete" | "discrete-surfing" => Ok(BaselineName::SurfDiscrete),
            _ => Err(PolicyError::Unknown(s.to_string())),
        }
    }
}

impl fmt::Display for BaselineName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BaselineName::Naive => "naive",
            BaselineName::Surf => "surf",
            BaselineName::SurfDiscrete => "surf-discrete",
        })
    }
}

/// Swim straight up, whatever is observed.
#[derive(Debug, Clone, Copy)]
pub struct Naive;

impl Policy for Naive {
    fn act(&self, _obs: &[f64], dir: &mut [f64]) {
        dir.fill(0.0);
        let last = dir.len() - 1;
        dir[last] = 1.0;
    }
}

/// Surfing: `p = λ/|λ|` with `λ = expm(τ G)ᵀ ẑ`.
#[derive(Debug, Clone, Copy)]
pub struct Surfing {
    pub tau: f64,
    pub observable: Observable,
    pub dim: usize,
    /// Snap the direction to the nearest axis action (discrete surfing).
    pub discrete: bool,
}

impl Surfing {
    pub fn new(tau: f64, observable: Observable, dim: usize) -> Result<Self, PolicyError> {
        if !(0.0..=MAX_TAU).contains(&tau) {
            return Err(PolicyError::BadTau(tau));
        }
        assert!(observable.fits(dim), "observable {observable} in {dim}D");
        Ok(Self { tau, observable, dim, discrete: false })
    }

    pub fn discrete(mut self) -> Self {
        self.discrete = true;
        self
    }
}

/// `expm(τ G)ᵀ ẑ`: the last row of the exponential, as a vector.
pub fn surfing_direction(tau: f64, g: &[f64], dim: usize, out: &mut [f64]) {
    match dim {
        2 => last_row(&exp_direction2(Matrix2::from_row_slice(g) * tau), out),
        3 => last_row(&exp_direction3(Matrix3::from_row_slice(g) * tau), out),
        _ => panic!("surfing in {dim}D"),
    }
    let n = out.iter().map(|c| c * c).sum::<f64>().sqrt();
    for c in out.iter_mut() {
        *c /= n;
    }
}

/// The horizon `τ = e^{log_tau}` of the generalised surfer, capped at
/// [`MAX_TAU`] (so every real `log_tau` is a valid horizon; `−∞` is naive).
pub fn horizon(log_tau: f64) -> f64 {
    log_tau.exp().min(MAX_TAU)
}

/// The generalised surfer's direction for an (unnormalised) observation:
/// surfing with the horizon [`horizon`]`(log_tau)` and the `G` of `obs`.
pub fn generalised_surfing_direction(log_tau: f64, obs: &[f64], observable: Observable, dim: usize, out: &mut [f64]) {
    let g = observable.matrix(obs, dim);
    surfing_direction(horizon(log_tau), &g, dim, out);
}

fn last_row<const D: usize>(e: &nalgebra::SMatrix<f64, D, D>, out: &mut [f64]) {
    for j in 0..D {
        out[j] = e[(D - 1, j)];
    }
}

/// `expm(m)` up to a positive factor, which the direction does not see.
///
/// Where the exponential itself overflows (a large τ times a strong
/// gradient), it is rebuilt by squaring `expm(m / 2^s)` `s` times, rescaling
/// after each squaring, so the direction stays finite for every allowed τ.
macro_rules! exp_direction {
    ($name:ident, $m:ty) => {
        fn $name(m: $m) -> $m {
            let e = m.exp();
            if e.iter().all(|x| x.is_finite()) {
                return e;
            }
            let norm = m.iter().fold(0.0f64, |a, x| a.max(x.abs()));
            let s = norm.max(1.0).log2().ceil() as i32 + 1;
            let mut e = (m / 2f64.powi(s)).exp();
            for _ in 0..s {
                e = e * e;
                let scale = e.iter().fold(0.0f64, |a, x| a.max(x.abs()));
                if scale > 0.0 && scale.is_finite() {
                    e /= scale;
                }
            }
            e
        }
    };
}
exp_direction!(exp_direction2, Matrix2<f64>);
exp_direction!(exp_direction3, Matrix3<f64>);

/// Replace `dir` by the axis direction (±e_k) closest to it.
pub fn snap_to_axis(dir: &mut [f64]) {
    let (k, _) =
        dir.iter().enumerate().fold((0, -1.0), |(bk, bv), (k, &c)| if c.abs() > bv { (k, c.abs()) } else { (bk, bv) });
    let sign = dir[k].signum();
    dir.fill(0.0);
    dir[k] = sign;
}

impl Policy for Surfing {
    fn act(&self, obs: &[f64], dir: &mut [f64]) {
        let g = self.observable.matrix(obs, self.dim);
        surfing_direction(self.tau, &g, self.dim, dir);
        if self.discrete {
            snap_to_axis(dir);
        }
    }
}

/// A baseline policy for environment dimension `dim` and observable.
pub fn baseline(
    name: BaselineName,
    tau: f64,
    observable: Observable,
    dim: usize,
) -> Result<Box<dyn Policy>, PolicyError> {
    Ok(match name {
        BaselineName::Naive => Box::new(Naive),
        BaselineName::Surf => Box::new(Surfing::new(tau, observable, dim)?),
        BaselineName::SurfDiscrete => Box::new(Surfing::new(tau, observable, dim)?.discrete()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// expm by its Taylor series, for small matrices (row-major).
    fn expm_taylor(m: &[f64], d: usize) -> Vec<f64> {
        let mut result = vec![0.0; d * d];
        let mut term = vec![0.0; d * d];
        for i in 0..d {
            result[i * d + i] = 1.0;
            term[i * d + i] = 1.0;
        }
        for k in 1..60 {
            let mut next = vec![0.0; d * d];
            for i in 0..d {
                for j in 0..d {
                    next[i * d + j] = (0..d).map(|l| term[i * d + l] * m[l * d + j]).sum::<f64>() / k as f64;
                }
            }
            term = next;
            for (r, t) in result.iter_mut().zip(&term) {
                *r += t;
            }
        }
        result
    }

    #[test]
    fn surfing_direction_matches_the_taylor_series() {
        let cases: [(&[f64], usize); 3] = [
            (&[0.3, -0.4, 0.4, -0.3], 2),
            (&[0.1, 0.7, -0.2, -0.1], 2),
            (&[0.0, -0.5, 0.3, 0.5, 0.0, -0.8, -0.3, 0.8, 0.0], 3),
        ];
        for (g, d) in cases {
            for tau in [0.0, 0.23, 0.72, 2.0] {
                let scaled: Vec<f64> = g.iter().map(|x| x * tau).collect();
                let e = expm_taylor(&scaled, d);
                let mut want: Vec<f64> = (0..d).map(|j| e[(d - 1) * d + j]).collect();
                let n = want.iter().map(|c| c * c).sum::<f64>().sqrt();
                want.iter_mut().for_each(|c| *c /= n);
                let mut got = vec![0.0; d];
                surfing_direction(tau, g, d, &mut got);
                for j in 0..d {
                    assert!((got[j] - want[j]).abs() < 1e-12, "tau {tau}, g {g:?}: {got:?} vs {want:?}");
                }
            }
        }
    }

    #[test]
    fn the_direction_stays_finite_where_the_exponential_overflows() {
        // G = λ [[0, 1], [1, 0]]: expm(τG) = [[cosh, sinh], [sinh, cosh]](τλ),
        // whose last row points along (1, 1) once τλ is large; e^5000 overflows.
        let mut d = [0.0; 2];
        surfing_direction(MAX_TAU, &[0.0, 50.0, 50.0, 0.0], 2, &mut d);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((d[0] - h).abs() < 1e-12 && (d[1] - h).abs() < 1e-12, "{d:?}");
        // 3D, with a rotation part too: finite and of unit length.
        let mut d = [0.0; 3];
        surfing_direction(MAX_TAU, &[3.0, -40.0, 1.0, 40.0, -5.0, 2.0, 7.0, -2.0, 2.0], 3, &mut d);
        let n = d.iter().map(|c| c * c).sum::<f64>().sqrt();
        assert!(d.iter().all(|c| c.is_finite()) && (n - 1.0).abs() < 1e-12, "{d:?}");
    }

    #[test]
    fn tau_zero_is_naive() {
        let s = Surfing::new(0.0, Observable::Pair, 2).unwrap();
        let mut d = [0.0; 2];
        s.act(&[0.4, -0.1], &mut d);
        assert!((d[0]).abs() < 1e-15 && (d[1] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn snapping_picks_the_nearest_axis() {
        let mut d = [0.3, -0.9, 0.1];
        snap_to_axis(&mut d);
        assert_eq!(d, [0.0, -1.0, 0.0]);
        let mut d = [0.8, 0.6];
        snap_to_axis(&mut d);
        assert_eq!(d, [1.0, 0.0]);
    }

    #[test]
    fn bad_names_and_taus_are_refused() {
        assert_eq!(
            "surff".parse::<BaselineName>().unwrap_err().to_string(),
            r#"unknown policy "surff" (expected naive, surf, surf-discrete or model:PATH)"#
        );
        assert!(Surfing::new(-0.1, Observable::Pair, 2).is_err());
        assert!(Surfing::new(f64::NAN, Observable::Pair, 2).is_err());
        let e = Surfing::new(1e50, Observable::Pair, 2).unwrap_err().to_string();
        assert!(e.starts_with("invalid tau 1000") && e.contains("[0, 100]"), "{e}");
    }
}
