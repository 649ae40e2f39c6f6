//! The von Mises distribution of a 2D direction, `p(θ) = exp(κ cos(θ − θ_μ)) / (2π I₀(κ))`.
//!
//! Bessel functions: below κ = 30 the power series of `I₀` and `I₁` (all
//! terms positive, so no cancellation, about κ + 30 terms); above, the
//! Hankel asymptotic expansion of `e^{−κ} I_ν(κ)`, whose terms are below
//! 1e-17 after 20 of them there. Both are exact to rounding and never
//! overflow, which a plain `I₀(κ)` would beyond κ ≈ 700.

use rand::Rng as _;
use std::f64::consts::PI;

use rlflow_num::rng::Rng;

const SERIES_MAX: f64 = 30.0;

/// `(Σ t_k, Σ s_k)` with `I₀ = Σ t_k` and `I₁ = (κ/2) Σ s_k`, for κ ≤ 30.
fn bessel_series(kappa: f64) -> (f64, f64) {
    let q = 0.25 * kappa * kappa;
    let (mut t, mut s) = (1.0, 1.0);
    let (mut i0, mut i1) = (1.0, 1.0);
    for k in 1..200 {
        let k = k as f64;
        t *= q / (k * k);
        s *= q / (k * (k + 1.0));
        i0 += t;
        i1 += s;
        if t < 1e-17 * i0 && s < 1e-17 * i1 {
            break;
        }
    }
    (i0, i1)
}

/// `√(2πκ) e^{−κ} I_ν(κ)` by the asymptotic expansion, κ > 30.
fn bessel_asymptotic(nu: f64, kappa: f64) -> f64 {
    let mu = 4.0 * nu * nu;
    let (mut term, mut sum) = (1.0, 1.0);
    for k in 1..30 {
        let kf = k as f64;
        let odd = 2.0 * kf - 1.0;
        term *= -(mu - odd * odd) / (kf * 8.0 * kappa);
        sum += term;
        if term.abs() < 1e-17 {
            break;
        }
    }
    sum
}

/// `log(2π I₀(κ))`.
pub fn log_norm(kappa: f64) -> f64 {
    let log_i0 = if kappa <= SERIES_MAX {
        bessel_series(kappa).0.ln()
    } else {
        kappa - 0.5 * (2.0 * PI * kappa).ln() + bessel_asymptotic(0.0, kappa).ln()
    };
    (2.0 * PI).ln() + log_i0
}

/// [`log_norm`] and [`a_over_kappa`] from one evaluation of the Bessel functions.
pub fn log_norm_and_a_over_kappa(kappa: f64) -> (f64, f64) {
    if kappa <= SERIES_MAX {
        let (i0, i1) = bessel_series(kappa);
        ((2.0 * PI).ln() + i0.ln(), 0.5 * i1 / i0)
    } else {
        let a0 = bessel_asymptotic(0.0, kappa);
        let log_i0 = kappa - 0.5 * (2.0 * PI * kappa).ln() + a0.ln();
        ((2.0 * PI).ln() + log_i0, bessel_asymptotic(1.0, kappa) / a0 / kappa)
    }
}

/// `A(κ)/κ = I₁(κ) / (κ I₀(κ))`.
pub fn a_over_kappa(kappa: f64) -> f64 {
    if kappa <= SERIES_MAX {
        let (i0, i1) = bessel_series(kappa);
        0.5 * i1 / i0
    } else {
        bessel_asymptotic(1.0, kappa) / bessel_asymptotic(0.0, kappa) / kappa
    }
}

/// `A'(κ) = 1 − A/κ − A²`.
pub fn a_prime(kappa: f64) -> f64 {
    let r = a_over_kappa(kappa);
    let a = r * kappa;
    1.0 - r - a * a
}

/// Best & Fisher (1979), as numpy implements it: rejection sampling from a
/// wrapped Cauchy envelope, with the small-κ limits handled in closed form.
fn sample_angle(kappa: f64, rng: &mut Rng) -> f64 {
    if kappa < 1e-8 {
        return PI * (2.0 * rng.random::<f64>() - 1.0);
    }
    if kappa > 1e6 {
        // The envelope's acceptance collapses; a wrapped normal is exact to
        // O(1/κ) there, far below anything the policy can tell apart.
        return super::gaussian::standard_normal(rng) / kappa.sqrt();
    }
    let s = if kappa < 1e-5 {
        // Second-order Taylor expansion of the envelope parameter.
        1.0 / kappa + kappa
    } else {
        let r = 1.0 + (1.0 + 4.0 * kappa * kappa).sqrt();
        let rho = (r - (2.0 * r).sqrt()) / (2.0 * kappa);
        (1.0 + rho * rho) / (2.0 * rho)
    };
    loop {
        let u: f64 = rng.random();
        let z = (PI * u).cos();
        let w = (1.0 + s * z) / (s + z);
        let y = kappa * (s - w);
        let v: f64 = rng.random();
        if y * (2.0 - y) - v >= 0.0 || (y / v).ln() + 1.0 - y >= 0.0 {
            let theta = w.clamp(-1.0, 1.0).acos();
            return if rng.random::<f64>() < 0.5 { -theta } else { theta };
        }
    }
}

/// A unit vector `(x, z)` from the von Mises distribution with natural parameter `eta`.
pub fn sample(eta: &[f64], rng: &mut Rng, out: &mut [f64]) {
    let kappa = super::norm(eta);
    let mean_angle = if kappa > 0.0 { eta[1].atan2(eta[0]) } else { 0.0 };
    let theta = mean_angle + sample_angle(kappa, rng);
    out[0] = theta.cos();
    out[1] = theta.sin();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bessel_functions_match_reference_values() {
        // Reference values from the series summed in 50-digit decimals:
        // I₀(1) = 1.2660658777520082, I₁(1) = 0.5651591039924851,
        // e^{-50} I₀(50) = 0.0565616266474541925, ln(2π I₀(30)) = 29.2225784995812813.
        let (i0, i1) = bessel_series(1.0);
        assert!((i0 - 1.2660658777520082).abs() < 1e-15);
        assert!((0.5 * i1 - 0.5651591039924851).abs() < 1e-15);
        let scaled = bessel_asymptotic(0.0, 50.0) / (2.0 * PI * 50.0).sqrt();
        assert!((scaled - 0.056_561_626_647_454_19).abs() < 1e-16, "{scaled}");
        assert!((log_norm(30.0) - 29.222_578_499_581_281).abs() < 1e-13);
        assert!((log_norm(30.0 + 1e-12) - 29.222_578_499_581_281).abs() < 1e-11);
        // Across the switch, A(κ) is continuous.
        let (lo, hi) = (a_over_kappa(30.0) * 30.0, a_over_kappa(30.0 + 1e-9) * (30.0 + 1e-9));
        assert!((lo - hi).abs() < 1e-12, "{lo} vs {hi}");
    }
}
