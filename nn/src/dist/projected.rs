//! The projected normal: SAC's reparameterised direction on the circle (2D)
//! and the sphere (3D).
//!
//! A draw is `x = μ + σ ε` with `ε ~ N(0, I_d)`, a *unit* mean `μ` and one
//! scale `σ`; the agent swims along `a = x/|x|`. The actor outputs `d + 1`
//! numbers per row: `u`, whose direction is `μ = u/|u|`, and `y`, squashed
//! into `log σ ∈ [LOG_SIGMA_MIN, LOG_SIGMA_MAX]` by a tanh.
//!
//! Why this distribution (docs/science.md §4 has the comparison): the draw is
//! a smooth function of the network's outputs and of noise that does not
//! depend on them, so SAC's actor gradient flows through it in closed form,
//! in both dimensions alike. The log-density SAC needs is the exact Gaussian
//! one of the pre-image `x`, `−(d/2) log 2π − d log σ − |ε|²/2`. It is not
//! the density of the direction `a`, but with `|μ| = 1` and an isotropic
//! `σ` the direction's spread is a monotone function of `σ` alone (from a
//! point mass at `σ → 0` towards uniform as `σ` grows), so tuning the
//! pre-image's entropy tunes the direction's: nothing can raise the one
//! without the other. (A free `|μ|` or a per-axis `σ` would break that: the
//! policy could inflate `σ` along `μ`, or `σ` and `|μ|` together, and earn
//! entropy without exploring.) The von Mises(–Fisher) of PPO has no
//! closed-form reparameterisation; the power-spherical distribution has one
//! on the sphere but not on the circle. The deterministic policy swims along
//! `μ`, the mode of the direction's distribution.

use std::f64::consts::PI;

use rand::Rng as _;

use rlflow_num::rng::Rng;

/// Bounds of `log σ`: `σ` from 0.007 (a direction fixed to 0.4°) to 2.7
/// (directions nearly uniform; a larger `σ` changes them little and would
/// only inflate the pre-image's entropy).
pub const LOG_SIGMA_MIN: f64 = -5.0;
pub const LOG_SIGMA_MAX: f64 = 1.0;

/// `d` independent standard normal draws (Box–Muller, a pair per two).
pub fn standard_normals(rng: &mut Rng, out: &mut [f64]) {
    for pair in out.chunks_mut(2) {
        let u1 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * PI * u2).sin_cos();
        pair[0] = r * c;
        if pair.len() > 1 {
            pair[1] = r * s;
        }
    }
}

/// `log σ` of the raw output `y`, and its derivative.
fn squash(y: f64) -> (f64, f64) {
    let t = y.tanh();
    let half = 0.5 * (LOG_SIGMA_MAX - LOG_SIGMA_MIN);
    (LOG_SIGMA_MIN + half * (t + 1.0), half * (1.0 - t * t))
}

/// Exact log-density of the pre-image `x = μ + σ ε` in `ℝᵈ`.
pub fn log_prob(dim: usize, log_sigma: f64, eps: &[f64]) -> f64 {
    let e2: f64 = eps.iter().map(|e| e * e).sum();
    -0.5 * dim as f64 * (2.0 * PI).ln() - dim as f64 * log_sigma - 0.5 * e2
}

/// Differential entropy of the pre-image: `(d/2)(1 + log 2π) + d log σ`.
pub fn entropy(dim: usize, log_sigma: f64) -> f64 {
    0.5 * dim as f64 * (1.0 + (2.0 * PI).ln()) + dim as f64 * log_sigma
}

/// The largest dimension (the sphere's).
const MAX_DIM: usize = 3;

/// One reparameterised draw and what its backward pass needs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Draw {
    dim: usize,
    /// The unit direction swum along, `x/|x|`.
    pub action: [f64; MAX_DIM],
    /// `log p(x)` of the pre-image.
    pub log_prob: f64,
    pub log_sigma: f64,
    mu: [f64; MAX_DIM],
    u_norm: f64,
    eps: [f64; MAX_DIM],
    x_norm: f64,
    d_log_sigma_d_y: f64,
}

impl Draw {
    /// The draw of the actor outputs `raw = (u, y)` (`d + 1` values) and
    /// standard normal noise `eps` (`d` values).
    pub fn new(raw: &[f64], eps: &[f64]) -> Self {
        let dim = eps.len();
        assert!(raw.len() == dim + 1 && (2..=MAX_DIM).contains(&dim), "a draw needs d + 1 outputs and d noises");
        let mut d = Draw { dim, ..Draw::default() };
        // A zero u (measure zero) points along the last axis, like a zero η.
        d.u_norm = crate::dist::norm(&raw[..dim]).max(1e-12);
        for k in 0..dim {
            d.mu[k] = raw[k] / d.u_norm;
        }
        if d.u_norm <= 1e-12 {
            d.mu = [0.0; MAX_DIM];
            d.mu[dim - 1] = 1.0;
        }
        let (log_sigma, dls) = squash(raw[dim]);
        (d.log_sigma, d.d_log_sigma_d_y) = (log_sigma, dls);
        let sigma = log_sigma.exp();
        let mut x = [0.0; MAX_DIM];
        for k in 0..dim {
            d.eps[k] = eps[k];
            x[k] = d.mu[k] + sigma * eps[k];
        }
        d.x_norm = crate::dist::norm(&x[..dim]).max(1e-300);
        for k in 0..dim {
            d.action[k] = x[k] / d.x_norm;
        }
        d.log_prob = log_prob(dim, log_sigma, eps);
        d
    }

    /// The direction swum along (`d` values).
    pub fn action(&self) -> &[f64] {
        &self.action[..self.dim]
    }

    /// The gradient with respect to `raw = (u, y)` of a loss whose gradients
    /// with respect to the action and to `log p` are `d_action` and `d_log_prob`.
    pub fn backward(&self, d_action: &[f64], d_log_prob: f64, d_raw: &mut [f64]) {
        let dim = self.dim;
        let a = &self.action[..dim];
        // a = x/|x|: ∂a/∂x = (I − a aᵀ)/|x|.
        let a_dot: f64 = a.iter().zip(d_action).map(|(a, g)| a * g).sum();
        let mut d_x = [0.0; MAX_DIM];
        for k in 0..dim {
            d_x[k] = (d_action[k] - a_dot * a[k]) / self.x_norm;
        }
        // x = μ + σ ε, log p = const − d log σ − |ε|²/2 (ε held fixed).
        let sigma = self.log_sigma.exp();
        let d_sigma: f64 = d_x[..dim].iter().zip(&self.eps).map(|(g, e)| g * e).sum();
        let d_log_sigma = sigma * d_sigma - dim as f64 * d_log_prob;
        // μ = u/|u|: ∂μ/∂u = (I − μ μᵀ)/|u|.
        let mu_dot: f64 = self.mu[..dim].iter().zip(&d_x).map(|(m, g)| m * g).sum();
        for k in 0..dim {
            d_raw[k] = (d_x[k] - mu_dot * self.mu[k]) / self.u_norm;
        }
        d_raw[dim] = d_log_sigma * self.d_log_sigma_d_y;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_num::rng;

    #[test]
    fn the_reparameterised_gradient_matches_finite_differences() {
        // L = c·a + k log p, as a function of (u, y) with ε held fixed.
        for dim in [2, 3] {
            let mut r = rng::stream(1, 2);
            for trial in 0..20 {
                let raw: Vec<f64> = (0..=dim).map(|_| r.random_range(-1.5..1.5)).collect();
                let mut eps = vec![0.0; dim];
                standard_normals(&mut r, &mut eps);
                let c: Vec<f64> = (0..dim).map(|_| r.random_range(-1.0..1.0)).collect();
                let k = r.random_range(-1.0..1.0);
                let loss = |raw: &[f64]| {
                    let d = Draw::new(raw, &eps);
                    d.action().iter().zip(&c).map(|(a, c)| a * c).sum::<f64>() + k * d.log_prob
                };
                let mut g = vec![0.0; dim + 1];
                Draw::new(&raw, &eps).backward(&c, k, &mut g);
                let h = 1e-6;
                for j in 0..=dim {
                    let (mut p, mut m) = (raw.clone(), raw.clone());
                    p[j] += h;
                    m[j] -= h;
                    let fd = (loss(&p) - loss(&m)) / (2.0 * h);
                    assert!(
                        (fd - g[j]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "{dim}D trial {trial} raw[{j}]: {} vs {fd}",
                        g[j]
                    );
                }
            }
        }
    }

    #[test]
    fn draws_have_the_gaussian_moments_and_log_density() {
        // The pre-image x = μ + σε: mean μ, variance σ² per axis; the mean of
        // −log p is the entropy; the direction concentrates on μ as σ → 0.
        for dim in [2, 3] {
            let mut r = rng::stream(3, 4);
            let raw: Vec<f64> = [0.6, -0.8, 0.3, 0.2][..=dim].to_vec();
            let n = 200_000;
            let (mut mean, mut sq, mut neg_logp) = (vec![0.0; dim], 0.0, 0.0);
            let mut eps = vec![0.0; dim];
            let mut first = Draw::default();
            for i in 0..n {
                standard_normals(&mut r, &mut eps);
                let d = Draw::new(&raw, &eps);
                if i == 0 {
                    first = d;
                }
                let sigma = d.log_sigma.exp();
                for k in 0..dim {
                    let x = d.mu[k] + sigma * eps[k];
                    mean[k] += x / n as f64;
                    sq += (x - d.mu[k]).powi(2) / (n * dim) as f64;
                }
                neg_logp -= d.log_prob / n as f64;
                let an: f64 = d.action().iter().map(|a| a * a).sum();
                assert!((an - 1.0).abs() < 1e-12);
            }
            let sigma = first.log_sigma.exp();
            let se = sigma / (n as f64).sqrt();
            for k in 0..dim {
                assert!((mean[k] - first.mu[k]).abs() < 5.0 * se, "{dim}D mean[{k}] {} vs {}", mean[k], first.mu[k]);
            }
            assert!((sq / (sigma * sigma) - 1.0).abs() < 0.01, "{dim}D variance ratio {}", sq / (sigma * sigma));
            let h = entropy(dim, first.log_sigma);
            assert!((neg_logp - h).abs() < 0.01, "{dim}D entropy {neg_logp} vs {h}");
            // |μ| = 1 whatever |u|.
            let mu_norm = crate::dist::norm(&first.mu[..dim]);
            assert!((mu_norm - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn log_sigma_stays_in_its_bounds_and_a_narrow_draw_follows_the_mean() {
        for y in [-1e6, -3.0, 0.0, 3.0, 1e6] {
            let d = Draw::new(&[0.0, 2.0, y], &[0.3, -0.2]);
            assert!((LOG_SIGMA_MIN..=LOG_SIGMA_MAX).contains(&d.log_sigma) && d.log_prob.is_finite(), "y = {y}");
        }
        let d = Draw::new(&[3.0, 4.0, -1e6], &[1.0, -1.0]);
        assert!((d.action()[0] - 0.6).abs() < 0.01 && (d.action()[1] - 0.8).abs() < 0.01, "{:?}", d.action());
        // A zero u still gives a unit direction and finite gradients.
        let d = Draw::new(&[0.0, 0.0, 0.0, 0.0], &[0.1, 0.2, 0.3]);
        let mut g = [0.0; 4];
        d.backward(&[1.0, 0.0, 0.0], 1.0, &mut g);
        assert!(g.iter().all(|x| x.is_finite()));
    }
}
