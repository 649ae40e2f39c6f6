//! What machine a measurement ran on, and how much CPU it took: the `host`
//! object (`cpu`, `simd`) of the `--json` documents and of each job's result,
//! so that every speed figure names its CPU and SIMD level, and the process
//! CPU time behind each `cpu_s`.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// A machine as a measurement names it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct Host {
    /// The CPU's model name (`unknown` where the system does not say).
    pub cpu: String,
    /// The process's SIMD level: `portable`, `avx2` (AVX2 + FMA) or `avx512`.
    pub simd: String,
}

impl Host {
    /// This machine and process.
    pub fn this() -> Host {
        Host { cpu: cpu_model(), simd: rlflow_core::fastmath::simd_level().name().to_string() }
    }
}

/// The CPU's model name (Linux: `/proc/cpuinfo`), or `"unknown"`.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown".to_string())
}

/// [`Host::this`] as JSON.
pub fn host_json() -> serde_json::Value {
    serde_json::to_value(Host::this()).expect("a host serialises")
}

/// User + system CPU seconds of this process so far, all its threads
/// (`clock_gettime(CLOCK_PROCESS_CPUTIME_ID)`, nanosecond resolution: a
/// calibration of a fraction of a second needs better than the 10 ms ticks
/// of `/proc/self/stat`), or `None` where the system has no such clock.
#[cfg(unix)]
pub fn process_cpu_seconds() -> Option<f64> {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec for the call's duration.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

/// No process CPU clock on this platform.
#[cfg(not(unix))]
pub fn process_cpu_seconds() -> Option<f64> {
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_host_is_named_and_cpu_time_grows() {
        let h = host_json();
        assert!(!h["cpu"].as_str().unwrap().is_empty());
        assert!(["portable", "avx2", "avx512"].contains(&h["simd"].as_str().unwrap()));
        if let Some(before) = process_cpu_seconds() {
            let mut x = 0u64;
            let t = std::time::Instant::now();
            while t.elapsed().as_millis() < 300 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
            }
            std::hint::black_box(x);
            let after = process_cpu_seconds().unwrap();
            assert!(after >= before && after - before < 10.0, "{before} {after}");
        }
    }
}
