//! The 1-D normal distribution `N(μ, σ²)` with `σ = eˢ`, the action
//! distribution of the generalised surfer ([`crate::algo::gsurf`]), whose
//! action is the log-horizon `log τ`.
//!
//! It is parameterised by the mean `μ` (the actor's output) and the
//! log-standard-deviation `s` (one learnt number, as for the direction
//! head's `κ = eˢ`), so that both are unconstrained and `σ > 0`.

use std::f64::consts::PI;

use rand::Rng as _;

use rlflow_num::rng::Rng;

/// `log √(2π)`.
const HALF_LOG_2PI: f64 = 0.918_938_533_204_672_8;

/// `log p(x | μ, s)`, and its derivatives `(∂/∂μ, ∂/∂s)`.
pub fn log_prob_and_grad(mu: f64, log_std: f64, x: f64) -> (f64, f64, f64) {
    let inv_var = (-2.0 * log_std).exp();
    let d = x - mu;
    let z2 = d * d * inv_var;
    (-0.5 * z2 - log_std - HALF_LOG_2PI, d * inv_var, z2 - 1.0)
}

/// `log p(x | μ, s)`.
pub fn log_prob(mu: f64, log_std: f64, x: f64) -> f64 {
    log_prob_and_grad(mu, log_std, x).0
}

/// Differential entropy `s + ½ log(2πe)` (nats); its derivative in `s` is 1
/// and in `μ` is 0.
pub fn entropy(log_std: f64) -> f64 {
    log_std + HALF_LOG_2PI + 0.5
}

/// A draw from `N(μ, e^{2s})`.
pub fn sample(mu: f64, log_std: f64, rng: &mut Rng) -> f64 {
    mu + log_std.exp() * standard_normal(rng)
}

/// A standard normal draw (Box–Muller: two uniforms per draw, so the stream
/// advances by a fixed amount and a resumed run stays in step).
pub fn standard_normal(rng: &mut Rng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_num::rng;

    #[test]
    fn score_matches_finite_differences() {
        let h = 1e-6;
        for (mu, s, x) in [(0.0, 0.0, 0.3), (-1.47, -2.3, -1.2), (0.8, 1.1, 5.0)] {
            let (lp, d_mu, d_s) = log_prob_and_grad(mu, s, x);
            assert_eq!(lp, log_prob(mu, s, x));
            let fd_mu = (log_prob(mu + h, s, x) - log_prob(mu - h, s, x)) / (2.0 * h);
            let fd_s = (log_prob(mu, s + h, x) - log_prob(mu, s - h, x)) / (2.0 * h);
            assert!((fd_mu - d_mu).abs() < 1e-5 * (1.0 + d_mu.abs()), "μ={mu} s={s}: {d_mu} vs {fd_mu}");
            assert!((fd_s - d_s).abs() < 1e-5 * (1.0 + d_s.abs()), "μ={mu} s={s}: {d_s} vs {fd_s}");
        }
    }

    #[test]
    fn density_integrates_to_one_and_entropy_is_exact() {
        for (mu, s) in [(0.0, 0.0), (0.7, -1.6), (-2.0, 0.9)] {
            // Midpoint rule over μ ± 12σ.
            let sigma = f64::exp(s);
            let n = 200_000;
            let h = 24.0 * sigma / n as f64;
            let (mut total, mut ent) = (0.0, 0.0);
            for i in 0..n {
                let x = mu - 12.0 * sigma + (i as f64 + 0.5) * h;
                let lp = log_prob(mu, s, x);
                total += lp.exp() * h;
                ent -= lp * lp.exp() * h;
            }
            assert!((total - 1.0).abs() < 1e-9, "∫p = {total}");
            assert!((ent - entropy(s)).abs() < 1e-8, "H {ent} vs {}", entropy(s));
        }
    }

    #[test]
    fn sample_moments_match() {
        // 40000 draws: the mean's standard error is σ/200, the variance's ≈ σ²/141.
        let (mu, s) = (0.69, -0.5);
        let sigma = f64::exp(s);
        let mut r = rng::stream(5, 5);
        let n = 40_000;
        let xs: Vec<f64> = (0..n).map(|_| sample(mu, s, &mut r)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
        let third = xs.iter().map(|x| ((x - mean) / sigma).powi(3)).sum::<f64>() / n as f64;
        assert!((mean - mu).abs() < 4.0 * sigma / 200.0, "mean {mean}");
        assert!((var / (sigma * sigma) - 1.0).abs() < 0.03, "var {var}");
        assert!(third.abs() < 0.05, "skewness {third}");
    }
}
