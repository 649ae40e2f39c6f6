//! How long to wait before trying the server again.

use std::time::Duration;

/// Exponential backoff, capped: `delay(n) = min(max, base · factor^n)`.
/// Pure, so it is easy to test and the same on every machine; callers add
/// their own jitter if they need it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetryPolicy {
    /// Delay before the first retry. Default 200 ms.
    pub base: Duration,
    /// Growth per failed attempt. Default 2.
    pub factor: f64,
    /// Longest delay. Default 5 s, so a restarted server is found within seconds.
    pub max: Duration,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self { base: Duration::from_millis(200), factor: 2.0, max: Duration::from_secs(5) }
    }
}

impl RetryPolicy {
    /// The wait after `attempt` consecutive failures (0 = the first failure).
    pub fn delay(&self, attempt: u32) -> Duration {
        let secs = self.base.as_secs_f64() * self.factor.powi(attempt.min(64) as i32);
        if !secs.is_finite() || secs >= self.max.as_secs_f64() {
            self.max
        } else {
            Duration::from_secs_f64(secs)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_double_then_stop_at_the_cap() {
        let p = RetryPolicy::default();
        let ms: Vec<u128> = (0..8).map(|a| p.delay(a).as_millis()).collect();
        assert_eq!(ms, [200, 400, 800, 1600, 3200, 5000, 5000, 5000]);
        assert_eq!(p.delay(u32::MAX), p.max);
    }

    #[test]
    fn a_constant_policy_never_grows() {
        let p = RetryPolicy { base: Duration::from_millis(50), factor: 1.0, max: Duration::from_secs(1) };
        assert!((0..100).all(|a| p.delay(a) == Duration::from_millis(50)));
    }
}
