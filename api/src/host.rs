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

/// User + system CPU seconds of this process so far (Linux:
/// `/proc/self/stat`, in clock ticks of 1/100 s), or `None` elsewhere.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name (field 2) is in parentheses and may hold spaces:
    // fields are counted after its closing parenthesis.
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // Fields 14 and 15 (utime, stime) are the 12th and 13th after field 2.
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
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
