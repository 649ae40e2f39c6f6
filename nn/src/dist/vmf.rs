//! The von Mises–Fisher distribution on the sphere S²,
//! `p(x) = κ / (4π sinh κ) · exp(κ μ·x)`.
//!
//! Everything is in closed form on S². Near κ = 0 the formulas cancel
//! (`coth κ − 1/κ`, `sinh κ / κ`), so below κ = 0.1 their Taylor series take
//! over; above, `log sinh κ` is written as `κ + log1p(−e^{−2κ}) − ln 2` so it
//! never overflows.

use rand::Rng as _;
use std::f64::consts::PI;

use rlflow_num::rng::Rng;

const SMALL: f64 = 0.1;

/// `log ∫ exp(κ μ·x) dx = log(4π sinh κ / κ)`.
pub fn log_norm(kappa: f64) -> f64 {
    let log_sinhc = if kappa < SMALL {
        let k2 = kappa * kappa;
        k2 * (1.0 / 6.0 - k2 * (1.0 / 180.0 - k2 * (1.0 / 2835.0 - k2 / 37800.0)))
    } else {
        kappa + (-(-2.0 * kappa).exp()).ln_1p() - std::f64::consts::LN_2 - kappa.ln()
    };
    (4.0 * PI).ln() + log_sinhc
}

/// `A(κ)/κ = (coth κ − 1/κ)/κ`.
pub fn a_over_kappa(kappa: f64) -> f64 {
    if kappa < SMALL {
        let k2 = kappa * kappa;
        1.0 / 3.0 - k2 * (1.0 / 45.0 - k2 * (2.0 / 945.0 - k2 * (1.0 / 4725.0 - k2 * 2.0 / 93555.0)))
    } else {
        (1.0 / kappa.tanh() - 1.0 / kappa) / kappa
    }
}

/// `A'(κ) = 1/κ² − 1/sinh² κ`.
pub fn a_prime(kappa: f64) -> f64 {
    if kappa < SMALL {
        let k2 = kappa * kappa;
        1.0 / 3.0 - k2 * (3.0 / 45.0 - k2 * (10.0 / 945.0 - k2 * (7.0 / 4725.0 - k2 * 18.0 / 93555.0)))
    } else if kappa > 350.0 {
        // 1/sinh² κ underflows against 1/κ² long before this.
        1.0 / (kappa * kappa)
    } else {
        let s = kappa.sinh();
        1.0 / (kappa * kappa) - 1.0 / (s * s)
    }
}

/// The closed-form sampler for S²: the cosine to the mean direction is
/// `w = 1 + ln(u + (1 − u) e^{−2κ}) / κ` (the inverse of its CDF), the
/// azimuth is uniform.
pub fn sample(eta: &[f64], rng: &mut Rng, out: &mut [f64]) {
    let kappa = super::norm(eta);
    let u = 1.0 - rng.random::<f64>(); // in (0, 1], so the log is finite
    let w = if kappa < 1e-12 {
        2.0 * u - 1.0
    } else {
        // ln(u + (1−u) e^{−2κ}) = log1p(−(1−u)(1 − e^{−2κ})), exact for small κ.
        (1.0 + (-(1.0 - u) * -(-2.0 * kappa).exp_m1()).ln_1p() / kappa).clamp(-1.0, 1.0)
    };
    let phi = 2.0 * PI * rng.random::<f64>();
    let mu: [f64; 3] = if kappa > 0.0 { [eta[0] / kappa, eta[1] / kappa, eta[2] / kappa] } else { [0.0, 0.0, 1.0] };
    let (e1, e2) = tangent_basis(&mu);
    let r = (1.0 - w * w).max(0.0).sqrt();
    let (c, s) = (phi.cos(), phi.sin());
    for j in 0..3 {
        out[j] = w * mu[j] + r * (c * e1[j] + s * e2[j]);
    }
}

/// Two unit vectors orthogonal to `mu` and to each other.
fn tangent_basis(mu: &[f64; 3]) -> ([f64; 3], [f64; 3]) {
    // Cross with the axis least aligned with μ, so the product never vanishes.
    let k = (0..3).min_by(|&a, &b| mu[a].abs().total_cmp(&mu[b].abs())).unwrap();
    let mut axis = [0.0; 3];
    axis[k] = 1.0;
    let cross =
        |a: &[f64; 3], b: &[f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let mut e1 = cross(mu, &axis);
    let n = super::norm(&e1);
    e1.iter_mut().for_each(|x| *x /= n);
    let e2 = cross(mu, &e1);
    (e1, e2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_and_closed_forms_agree_at_the_switch() {
        let k = SMALL;
        let closed_a = (1.0 / k.tanh() - 1.0 / k) / k;
        let closed_ap = 1.0 / (k * k) - 1.0 / (k.sinh() * k.sinh());
        let closed_ln = (4.0 * PI).ln() + (k.sinh() / k).ln();
        assert!((a_over_kappa(k - 1e-12) - closed_a).abs() < 1e-12);
        assert!((a_prime(k - 1e-12) - closed_ap).abs() < 1e-10);
        assert!((log_norm(k - 1e-12) - closed_ln).abs() < 1e-12);
    }

    #[test]
    fn tangent_basis_is_orthonormal() {
        for mu in [[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [1.0, 0.0, 0.0], [0.48, 0.6, 0.64]] {
            let (a, b) = tangent_basis(&mu);
            let dot = |x: &[f64; 3], y: &[f64; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
            for (x, y, want) in [(&a, &a, 1.0), (&b, &b, 1.0), (&a, &b, 0.0), (&a, &mu, 0.0), (&b, &mu, 0.0)] {
                assert!((dot(x, y) - want).abs() < 1e-12);
            }
        }
    }
}
