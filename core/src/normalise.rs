//! Feature normalisation and tercile bins from sampled observations (docs/science.md §4).
//!
//! Before learning, many observations are drawn at random starts of the
//! environment (uniform positions in the cell and, for an unsteady flow,
//! random start times of the training split). Their per-component mean and
//! standard deviation standardise the networks' inputs; their terciles bin
//! the observation for Q-learning. Both are part of the trained model, so a
//! saved policy sees exactly the inputs it was trained on.

use crate::env::Environment;
use crate::vecenv::AutoReset;

/// Per-component standardisation `(o − mean) / std`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Normaliser {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

/// Observations at `n` random starts of `env`, row-major, drawn from `seed`.
pub fn sample_observations(env: &Environment, n: usize, seed: u64) -> Vec<f64> {
    // Batches of agents reset again and again: every reset draws a fresh
    // uniform position (and start time) from the batch's own stream.
    let batch = n.clamp(1, 4096);
    let mut venv = env.vec_env(batch, AutoReset::On, seed);
    let od = venv.obs_dim();
    let mut out = Vec::with_capacity(n * od);
    let mut buf = vec![0.0; batch * od];
    while out.len() < n * od {
        venv.reset_all();
        venv.observe(&mut buf);
        let take = (n * od - out.len()).min(buf.len());
        out.extend_from_slice(&buf[..take]);
    }
    out
}

impl Normaliser {
    /// Mean and standard deviation of each component of `samples` (`obs_dim` per row).
    pub fn fit(samples: &[f64], obs_dim: usize) -> Self {
        let n = samples.len() / obs_dim;
        assert!(n > 1 && samples.len() == n * obs_dim, "need at least two observation rows");
        let mut mean = vec![0.0; obs_dim];
        for row in samples.chunks_exact(obs_dim) {
            for (m, x) in mean.iter_mut().zip(row) {
                *m += x;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = vec![0.0; obs_dim];
        for row in samples.chunks_exact(obs_dim) {
            for ((v, x), m) in var.iter_mut().zip(row).zip(&mean) {
                *v += (x - m) * (x - m);
            }
        }
        // A constant component (std 0) is passed through centred, not blown up.
        let std = var.iter().map(|v| (v / (n - 1) as f64).sqrt()).map(|s| if s > 1e-12 { s } else { 1.0 }).collect();
        Self { mean, std }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Standardise a batch in place (`dim` per row).
    pub fn apply(&self, obs: &mut [f64]) {
        for row in obs.chunks_exact_mut(self.dim()) {
            for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / s;
            }
        }
    }

    /// Standardise `obs` into `out`.
    pub fn apply_into(&self, obs: &[f64], out: &mut [f64]) {
        out.copy_from_slice(obs);
        self.apply(out);
    }

    pub fn validate(&self, obs_dim: usize) -> Result<(), String> {
        if self.mean.len() != obs_dim || self.std.len() != obs_dim {
            return Err(format!("normaliser of dimension {} for observations of dimension {obs_dim}", self.mean.len()));
        }
        if self.mean.iter().chain(&self.std).any(|x| !x.is_finite()) || self.std.iter().any(|&s| s <= 0.0) {
            return Err("normaliser with non-finite mean or non-positive std".into());
        }
        Ok(())
    }
}

/// Per component, the two cut points that split the samples into thirds.
pub fn terciles(samples: &[f64], obs_dim: usize) -> Vec<[f64; 2]> {
    (0..obs_dim)
        .map(|j| {
            let mut col: Vec<f64> = samples.iter().skip(j).step_by(obs_dim).copied().collect();
            col.sort_by(f64::total_cmp);
            let q = |p: f64| col[((col.len() as f64 * p) as usize).min(col.len() - 1)];
            [q(1.0 / 3.0), q(2.0 / 3.0)]
        })
        .collect()
}

/// The tabular state of `obs`: component `j` in bin 0, 1 or 2, base-3 digits.
pub fn tercile_state(cuts: &[[f64; 2]], obs: &[f64]) -> usize {
    cuts.iter().zip(obs).fold(0, |s, (c, &x)| 3 * s + (x >= c[0]) as usize + (x >= c[1]) as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, EnvName};

    #[test]
    fn normalised_samples_have_zero_mean_and_unit_std() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Abc)).unwrap();
        let s = sample_observations(&env, 20000, 1);
        assert_eq!(s.len(), 60000);
        let n = Normaliser::fit(&s, 3);
        let mut t = s.clone();
        n.apply(&mut t);
        let again = Normaliser::fit(&t, 3);
        for j in 0..3 {
            assert!(again.mean[j].abs() < 1e-12 && (again.std[j] - 1.0).abs() < 1e-12);
        }
        // ABC vorticity equals the velocity, whose components have mean zero.
        assert!(n.mean.iter().all(|m| m.abs() < 0.05), "{:?}", n.mean);
    }

    #[test]
    fn terciles_split_the_samples_into_thirds() {
        let env = Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap();
        let s = sample_observations(&env, 30000, 2);
        let cuts = terciles(&s, 2);
        let mut counts = [0usize; 9];
        for row in s.chunks_exact(2) {
            counts[tercile_state(&cuts, row)] += 1;
        }
        for j in 0..2 {
            for bin in 0..3 {
                let c: usize =
                    (0..9).filter(|st| (st / 3usize.pow(1 - j as u32)) % 3 == bin).map(|st| counts[st]).sum();
                assert!((c as f64 / 30000.0 - 1.0 / 3.0).abs() < 0.002, "component {j} bin {bin}: {c}");
            }
        }
    }
}
