//! Summary statistics for scores: means and their 95% confidence intervals.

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
}
