//! Action distributions for the actor: directions by von Mises on the circle
//! (2D) and von Mises–Fisher on the sphere S² (3D), the projected normal
//! ([`projected`]) of SAC's reparameterised directions, and the 1-D normal
//! ([`gaussian`]) of the generalised surfer's log-horizon.
//!
//! The direction distributions are parameterised by their natural parameter
//! `η ∈ ℝᵈ`, the actor's raw output: density `p(x) ∝ exp(η·x)` on the unit sphere, so the
//! concentration is `κ = |η|` and the mean direction `μ = η/|η|`. This choice
//! keeps the score `∂ log p / ∂η = x − E[x]` bounded and non-zero at `κ = 0`,
//! so a policy that starts uniform (`η ≈ 0`, from a small last layer) learns
//! from its first update, and no separate κ head or softplus is needed.

pub mod gaussian;
pub mod projected;
pub mod vmf;
pub mod von_mises;

use rlflow_num::rng::Rng;

/// What the density's normaliser contributes at one concentration κ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormTerms {
    /// `log ∫ exp(κ μ·x) dx`.
    pub log_norm: f64,
    /// `A(κ)/κ`: the score is `x − (A/κ) η`.
    pub a_over_kappa: f64,
}

/// The direction distribution for a swimming dimension (2 or 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Directions {
    /// Von Mises over the angle in the (x, z) plane.
    Circle,
    /// Von Mises–Fisher on S².
    Sphere,
}

impl Directions {
    pub fn for_dim(dim: usize) -> Self {
        match dim {
            2 => Directions::Circle,
            3 => Directions::Sphere,
            _ => panic!("no direction distribution in {dim}D"),
        }
    }

    pub fn dim(self) -> usize {
        match self {
            Directions::Circle => 2,
            Directions::Sphere => 3,
        }
    }

    /// `log ∫ exp(κ μ·x) dx` over the unit sphere: the log-normaliser.
    pub fn log_norm(self, kappa: f64) -> f64 {
        match self {
            Directions::Circle => von_mises::log_norm(kappa),
            Directions::Sphere => vmf::log_norm(kappa),
        }
    }

    /// Mean resultant length `A(κ) = |E[x]|`, the derivative of [`Self::log_norm`].
    pub fn mean_resultant(self, kappa: f64) -> f64 {
        kappa * self.a_over_kappa(kappa)
    }

    /// `A(κ)/κ`, finite at `κ = 0` (1/2 on the circle, 1/3 on the sphere).
    pub fn a_over_kappa(self, kappa: f64) -> f64 {
        match self {
            Directions::Circle => von_mises::a_over_kappa(kappa),
            Directions::Sphere => vmf::a_over_kappa(kappa),
        }
    }

    /// `A'(κ)`, for the entropy's gradient.
    pub fn a_prime(self, kappa: f64) -> f64 {
        match self {
            Directions::Circle => von_mises::a_prime(kappa),
            Directions::Sphere => vmf::a_prime(kappa),
        }
    }

    /// `log p(x | η)` for a unit vector `x`.
    pub fn log_prob(self, eta: &[f64], x: &[f64]) -> f64 {
        let dot: f64 = eta.iter().zip(x).map(|(e, x)| e * x).sum();
        dot - self.log_norm(norm(eta))
    }

    /// `(log_norm(κ), A(κ)/κ)`, from one evaluation of the normaliser.
    pub fn normaliser_terms(self, kappa: f64) -> NormTerms {
        let (log_norm, a_over_kappa) = match self {
            Directions::Circle => von_mises::log_norm_and_a_over_kappa(kappa),
            Directions::Sphere => (vmf::log_norm(kappa), vmf::a_over_kappa(kappa)),
        };
        NormTerms { log_norm, a_over_kappa }
    }

    /// [`Self::log_prob`] and [`Self::grad_log_prob`] together, from one
    /// evaluation of the normaliser (the same numbers as the two calls).
    pub fn log_prob_and_grad(self, eta: &[f64], x: &[f64], grad: &mut [f64]) -> f64 {
        self.log_prob_and_grad_with(self.normaliser_terms(norm(eta)), eta, x, grad)
    }

    /// [`Self::log_prob_and_grad`] with the normaliser's terms given, for
    /// many `η` of one concentration (the direction head's `κ = eˢ`).
    pub fn log_prob_and_grad_with(self, t: NormTerms, eta: &[f64], x: &[f64], grad: &mut [f64]) -> f64 {
        let dot: f64 = eta.iter().zip(x).map(|(e, x)| e * x).sum();
        for ((o, &e), &x) in grad.iter_mut().zip(eta).zip(x) {
            *o = x - t.a_over_kappa * e;
        }
        dot - t.log_norm
    }

    /// `∂ log p(x | η) / ∂η = x − A(κ) μ`, written into `out`.
    pub fn grad_log_prob(self, eta: &[f64], x: &[f64], out: &mut [f64]) {
        let r = self.a_over_kappa(norm(eta));
        for ((o, &e), &x) in out.iter_mut().zip(eta).zip(x) {
            *o = x - r * e;
        }
    }

    /// Differential entropy `H = log_norm(κ) − κ A(κ)` (nats).
    pub fn entropy(self, eta: &[f64]) -> f64 {
        let k = norm(eta);
        self.log_norm(k) - k * self.mean_resultant(k)
    }

    /// `∂H/∂η = −A'(κ) η` (since `dH/dκ = −κ A'(κ)`), written into `out`.
    pub fn grad_entropy(self, eta: &[f64], out: &mut [f64]) {
        let ap = self.a_prime(norm(eta));
        for (o, &e) in out.iter_mut().zip(eta) {
            *o = -ap * e;
        }
    }

    /// The mean direction `μ` (the deterministic action); `ẑ` when `η = 0`.
    pub fn mean_direction(self, eta: &[f64], out: &mut [f64]) {
        let k = norm(eta);
        if k > 0.0 && k.is_finite() {
            for (o, &e) in out.iter_mut().zip(eta) {
                *o = e / k;
            }
        } else {
            out.fill(0.0);
            let last = out.len() - 1;
            out[last] = 1.0;
        }
    }

    /// A unit vector drawn from `p(· | η)`.
    pub fn sample(self, eta: &[f64], rng: &mut Rng, out: &mut [f64]) {
        match self {
            Directions::Circle => von_mises::sample(eta, rng, out),
            Directions::Sphere => vmf::sample(eta, rng, out),
        }
    }
}

/// The Euclidean norm of `v`, summed in order (the learners and the
/// evaluator normalise directions with exactly this sum).
#[inline]
pub fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rlflow_num::rng;

    #[test]
    fn score_and_entropy_gradients_match_finite_differences() {
        let h = 1e-6;
        for d in [Directions::Circle, Directions::Sphere] {
            let etas: Vec<Vec<f64>> = match d {
                Directions::Circle => vec![vec![0.003, -0.002], vec![0.7, -1.1], vec![25.0, 40.0]],
                Directions::Sphere => vec![vec![0.003, -0.002, 0.001], vec![0.7, -1.1, 0.4], vec![25.0, 40.0, -9.0]],
            };
            for eta in etas {
                let mut x = vec![0.0; d.dim()];
                d.sample(&eta, &mut rng::stream(3, 3), &mut x);
                let mut g = vec![0.0; d.dim()];
                let mut ge = vec![0.0; d.dim()];
                d.grad_log_prob(&eta, &x, &mut g);
                d.grad_entropy(&eta, &mut ge);
                let mut g2 = vec![0.0; d.dim()];
                let lp = d.log_prob_and_grad(&eta, &x, &mut g2);
                assert_eq!((lp, &g2), (d.log_prob(&eta, &x), &g), "{d:?}: the fused form differs");
                for j in 0..d.dim() {
                    let (mut p, mut m) = (eta.clone(), eta.clone());
                    p[j] += h;
                    m[j] -= h;
                    let fd = (d.log_prob(&p, &x) - d.log_prob(&m, &x)) / (2.0 * h);
                    assert!((fd - g[j]).abs() < 1e-6, "{d:?} η={eta:?}: score {} vs fd {fd}", g[j]);
                    let fde = (d.entropy(&p) - d.entropy(&m)) / (2.0 * h);
                    assert!((fde - ge[j]).abs() < 1e-6, "{d:?} η={eta:?}: dH {} vs fd {fde}", ge[j]);
                }
            }
        }
    }

    #[test]
    fn sample_moments_match_the_mean_resultant_length() {
        // E[μ·x] = A(κ); with 20000 samples its standard error is below 0.005.
        for d in [Directions::Circle, Directions::Sphere] {
            for kappa in [0.0, 1e-7, 0.3, 2.0, 10.0, 300.0] {
                let mut eta = vec![0.0; d.dim()];
                // An oblique mean direction, so every component is exercised.
                let raw: Vec<f64> = (0..d.dim()).map(|j| 0.3 + j as f64).collect();
                let n = norm(&raw);
                for j in 0..d.dim() {
                    eta[j] = kappa * raw[j] / n;
                }
                let mut r = rng::stream(11, kappa.to_bits());
                let mut x = vec![0.0; d.dim()];
                let (mut proj, mut mean) = (0.0, vec![0.0; d.dim()]);
                let samples = 20000;
                for _ in 0..samples {
                    d.sample(&eta, &mut r, &mut x);
                    assert!((norm(&x) - 1.0).abs() < 1e-12);
                    proj += raw.iter().zip(&x).map(|(a, b)| a * b).sum::<f64>() / n;
                    for j in 0..d.dim() {
                        mean[j] += x[j] / samples as f64;
                    }
                }
                let a = d.mean_resultant(kappa);
                let got = proj / samples as f64;
                assert!((got - a).abs() < 0.01, "{d:?} κ={kappa}: E[μ·x] = {got}, A(κ) = {a}");
                // And the sample mean points along μ with length A(κ).
                for j in 0..d.dim() {
                    assert!((mean[j] - a * raw[j] / n).abs() < 0.015, "{d:?} κ={kappa}: mean {mean:?}");
                }
            }
        }
    }

    /// ∫ f over the unit circle or sphere, by the midpoint rule.
    fn integrate(d: Directions, f: impl Fn(&[f64]) -> f64) -> f64 {
        use std::f64::consts::PI;
        match d {
            Directions::Circle => {
                let n = 20000;
                let h = 2.0 * PI / n as f64;
                (0..n).map(|i| (i as f64 + 0.5) * h).map(|t| f(&[t.cos(), t.sin()]) * h).sum()
            }
            Directions::Sphere => {
                // In (z = cos θ, φ): the area element is dz dφ.
                let (nz, nphi) = (4000, 400);
                let (hz, hphi) = (2.0 / nz as f64, 2.0 * PI / nphi as f64);
                let mut s = 0.0;
                for i in 0..nz {
                    let z = -1.0 + (i as f64 + 0.5) * hz;
                    let rho = (1.0 - z * z).sqrt();
                    for j in 0..nphi {
                        let phi = (j as f64 + 0.5) * hphi;
                        s += f(&[rho * phi.cos(), rho * phi.sin(), z]) * hz * hphi;
                    }
                }
                s
            }
        }
    }

    #[test]
    fn densities_integrate_to_one_and_entropy_and_mean_are_exact() {
        for d in [Directions::Circle, Directions::Sphere] {
            for kappa in [0.0, 1e-9, 0.05, 0.5, 3.0, 40.0] {
                let eta: Vec<f64> = match d {
                    Directions::Circle => vec![0.6 * kappa, 0.8 * kappa],
                    Directions::Sphere => vec![0.48 * kappa, 0.6 * kappa, 0.64 * kappa],
                };
                let total = integrate(d, |x| d.log_prob(&eta, x).exp());
                assert!((total - 1.0).abs() < 1e-6, "{d:?} κ={kappa}: ∫p = {total}");
                let h = integrate(d, |x| {
                    let lp = d.log_prob(&eta, x);
                    -lp * lp.exp()
                });
                assert!((h - d.entropy(&eta)).abs() < 1e-5, "{d:?} κ={kappa}: H {h} vs {}", d.entropy(&eta));
                let along = integrate(d, |x| {
                    let mu: Vec<f64> = eta.iter().map(|e| if kappa > 0.0 { e / kappa } else { 0.0 }).collect();
                    mu.iter().zip(x).map(|(m, x)| m * x).sum::<f64>() * d.log_prob(&eta, x).exp()
                });
                assert!((along - d.mean_resultant(kappa)).abs() < 1e-6, "{d:?} κ={kappa}: A {along}");
            }
        }
    }

    #[test]
    fn extreme_concentrations_stay_finite() {
        for d in [Directions::Circle, Directions::Sphere] {
            for kappa in [0.0, 1e-300, 1e-8, 29.9, 30.1, 1e3, 1e6] {
                let v = [d.log_norm(kappa), d.a_over_kappa(kappa), d.a_prime(kappa)];
                assert!(v.iter().all(|x| x.is_finite()), "{d:?} κ={kappa}: {v:?}");
                assert!(d.mean_resultant(kappa) <= 1.0 && d.mean_resultant(kappa) >= 0.0);
            }
            // Continuity across the circle's switch from series to asymptotics:
            // the jump must be what the slope A(30) ≈ 0.98 predicts over 2e-9.
            let (a, b) = (d.log_norm(30.0 - 1e-9), d.log_norm(30.0 + 1e-9));
            let slope = d.mean_resultant(30.0) * 2e-9;
            assert!((b - a - slope).abs() < 1e-12, "{d:?}: {a} vs {b}");
        }
    }

    #[test]
    fn mean_direction_is_the_normalised_parameter() {
        let mut out = [0.0; 3];
        Directions::Sphere.mean_direction(&[0.0, 3.0, 4.0], &mut out);
        assert_eq!(out, [0.0, 0.6, 0.8]);
        Directions::Sphere.mean_direction(&[0.0, 0.0, 0.0], &mut out);
        assert_eq!(out, [0.0, 0.0, 1.0]);
    }
}
