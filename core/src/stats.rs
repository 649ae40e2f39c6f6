//! Summary statistics for scores: means and their 95% confidence intervals,
//! and the statistics over seeds of Table 3 — the interquartile mean with its
//! stratified-bootstrap interval (rliable; Agarwal et al. 2021), the spread
//! over seeds, the normalised score.
//!
//! The bootstrap draws from the project's own seeded streams ([`crate::rng`]),
//! so a table's intervals do not change when a dependency is upgraded.

use rand::Rng as _;

use crate::rng;

/// The two-sided 95% quantile of the standard normal distribution.
pub const Z95: f64 = 1.959_963_984_540_054;

/// Mean and half-width of the normal-approximation 95% confidence interval
/// of the mean (`1.96 s / sqrt(n)` with the unbiased sample deviation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanCi {
    pub mean: f64,
    pub ci95: f64,
    pub n: usize,
}

/// Mean and 95% CI of `xs`, summed in order so the result is reproducible.
pub fn mean_ci(xs: &[f64]) -> MeanCi {
    let n = xs.len();
    assert!(n > 0, "mean_ci of an empty sample");
    let mean = xs.iter().sum::<f64>() / n as f64;
    let ci95 = if n > 1 {
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        Z95 * (var / n as f64).sqrt()
    } else {
        f64::NAN
    };
    MeanCi { mean, ci95, n }
}

/// The interquartile mean: the mean of the middle half after cutting
/// `⌊n/4⌋` values at each end (`scipy.stats.trim_mean(x, 0.25)`, as rliable).
pub fn iqm(xs: &[f64]) -> f64 {
    assert!(!xs.is_empty(), "iqm of an empty sample");
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    let mid = &v[cut..v.len() - cut];
    mid.iter().sum::<f64>() / mid.len() as f64
}

/// Bootstrap resamples of every IQM interval the service reports (Table 3,
/// sweeps): 2000, enough that the interval's ends move by well under its
/// width from one seed of the resampling to another.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// 95% percentile interval of the IQM under the stratified bootstrap: each
/// of `resamples` resamples draws, within every stratum, as many runs as it
/// has, with replacement, and pools them. `None` without data.
pub fn stratified_bootstrap_iqm(strata: &[Vec<f64>], resamples: usize, seed: u64) -> Option<[f64; 2]> {
    let strata: Vec<&Vec<f64>> = strata.iter().filter(|s| !s.is_empty()).collect();
    if strata.is_empty() || resamples == 0 {
        return None;
    }
    let mut rng = rng::stream(seed, rng::purpose::BOOTSTRAP);
    let total: usize = strata.iter().map(|s| s.len()).sum();
    let mut pooled = Vec::with_capacity(total);
    let mut stats: Vec<f64> = (0..resamples)
        .map(|_| {
            pooled.clear();
            for s in &strata {
                for _ in 0..s.len() {
                    pooled.push(s[rng.random_range(0..s.len())]);
                }
            }
            iqm(&pooled)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    let at = |q: f64| stats[((q * (resamples - 1) as f64).round() as usize).min(resamples - 1)];
    Some([at(0.025), at(0.975)])
}

/// `(x − naive) / (surf − naive)`: 0 for naive swimming, 1 for surfing; `None`
/// unless both baselines are known and differ.
pub fn normalize(x: f64, naive: Option<f64>, surf: Option<f64>) -> Option<f64> {
    let (n, s) = (naive?, surf?);
    ((s - n).abs() > 1e-12).then(|| (x - n) / (s - n))
}

/// How the scores of one cell spread over its seeds (the paper's §4.1 reads
/// robustness from this): least, median, greatest and interquartile mean.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Spread {
    pub min: f64,
    pub median: f64,
    pub max: f64,
    pub iqm: f64,
    pub n: usize,
}

/// The [`Spread`] of `xs`; `None` for an empty sample.
pub fn spread(xs: &[f64]) -> Option<Spread> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
    Some(Spread { min: v[0], median, max: v[n - 1], iqm: iqm(&v), n })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_ci_of_a_known_sample() {
        let r = mean_ci(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(r.mean, 2.5);
        // s = sqrt(5/3), ci = 1.96 * s / 2
        assert!((r.ci95 - Z95 * (5.0f64 / 3.0).sqrt() / 2.0).abs() < 1e-15);
    }

    #[test]
    fn iqm_cuts_a_quarter_at_each_end() {
        assert_eq!(iqm(&[5.0]), 5.0);
        assert_eq!(iqm(&[1.0, 3.0]), 2.0);
        // n = 4: cut one at each end.
        assert_eq!(iqm(&[100.0, 2.0, 3.0, -50.0]), 2.5);
        // n = 10: cut two at each end → mean of 3..=8.
        let xs: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(iqm(&xs), 5.5);
    }

    #[test]
    fn bootstrap_interval_brackets_the_iqm_and_is_deterministic() {
        let xs: Vec<f64> = (0..10).map(|i| 1.0 + 0.1 * i as f64).collect();
        let ci = stratified_bootstrap_iqm(std::slice::from_ref(&xs), 2000, 3).unwrap();
        assert!(ci[0] < iqm(&xs) && iqm(&xs) < ci[1], "{ci:?}");
        assert!(ci[0] >= 1.0 && ci[1] <= 1.9);
        assert_eq!(Some(ci), stratified_bootstrap_iqm(&[xs], 2000, 3));
        // A constant sample has a zero-width interval.
        assert_eq!(stratified_bootstrap_iqm(&[vec![2.0; 5]], 100, 1), Some([2.0, 2.0]));
        assert_eq!(stratified_bootstrap_iqm(&[vec![]], 100, 1), None);
    }

    #[test]
    fn the_bootstrap_interval_of_a_normal_sample_matches_its_theory() {
        // For a large normal sample the IQM's bootstrap interval has the
        // width of the IQM's standard error: about 1.96 · 1.15 σ/√n
        // (the 25%-trimmed mean's efficiency), within sampling noise.
        let mut r = rng::stream(11, 0);
        let xs: Vec<f64> = (0..400)
            .map(|_| {
                let (u, v): (f64, f64) = (r.random(), r.random());
                (-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()
            })
            .collect();
        let ci = stratified_bootstrap_iqm(std::slice::from_ref(&xs), 2000, 5).unwrap();
        let half = 0.5 * (ci[1] - ci[0]);
        let theory = Z95 * 1.15 / 20.0;
        assert!((half / theory - 1.0).abs() < 0.2, "half-width {half} vs {theory}");
    }

    #[test]
    fn stratified_resamples_keep_each_stratum_size() {
        // Stratum A is all 0, stratum B all 1: every pooled resample has
        // exactly 2 zeros and 6 ones, so the IQM never moves.
        let ci = stratified_bootstrap_iqm(&[vec![0.0; 2], vec![1.0; 6]], 500, 9).unwrap();
        let expect = iqm(&[0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(ci, [expect, expect]);
    }

    #[test]
    fn normalisation_puts_naive_at_zero_and_surf_at_one() {
        assert_eq!(normalize(1.0, Some(1.0), Some(1.5)), Some(0.0));
        assert_eq!(normalize(1.5, Some(1.0), Some(1.5)), Some(1.0));
        assert_eq!(normalize(1.62, Some(1.0), Some(1.48)).map(|x| (x * 1000.0).round()), Some(1292.0));
        assert_eq!(normalize(1.0, None, Some(1.5)), None);
    }

    #[test]
    fn spread_of_a_known_sample() {
        let s = spread(&[3.0, 1.0, 2.0, 10.0]).unwrap();
        assert_eq!((s.min, s.median, s.max, s.iqm, s.n), (1.0, 2.5, 10.0, 2.5, 4));
        assert_eq!(spread(&[4.0, 1.0, 2.0]).unwrap().median, 2.0);
        assert_eq!(spread(&[]), None);
    }
}
