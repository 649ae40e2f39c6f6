//! The three learners of the paper and their typed, overridable configs.
//!
//! [`AlgoConfig::preset`] holds the paper's hyperparameters (Table A2) for
//! each (environment, algorithm); [`AlgoConfig::set`] overrides one by name
//! and refuses unknown keys and bad values, naming the value and what is
//! allowed. The learners themselves (`ql`, `a2c`, `ppo`) are driven by
//! [`crate::train`], which owns the learning curve and checkpoints.

pub mod a2c;
pub mod gae;
pub mod ppo;
pub mod ql;

pub use a2c::A2cConfig;
pub use ppo::PpoConfig;
pub use ql::QlConfig;

use crate::env::EnvName;
use crate::train::Algo;

/// A learner's hyperparameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "algo", rename_all = "lowercase")]
pub enum AlgoConfig {
    Ql(QlConfig),
    A2c(A2cConfig),
    Ppo(PpoConfig),
}

impl AlgoConfig {
    /// The paper's preset for `algo` in `env`.
    pub fn preset(algo: Algo, env: EnvName) -> Self {
        match algo {
            Algo::Ql => AlgoConfig::Ql(QlConfig::preset(env)),
            Algo::A2c => AlgoConfig::A2c(A2cConfig::preset(env)),
            Algo::Ppo => AlgoConfig::Ppo(PpoConfig::preset(env)),
        }
    }

    pub fn algo(&self) -> Algo {
        match self {
            AlgoConfig::Ql(_) => Algo::Ql,
            AlgoConfig::A2c(_) => Algo::A2c,
            AlgoConfig::Ppo(_) => Algo::Ppo,
        }
    }

    /// The hyperparameter names [`Self::set`] accepts.
    pub fn keys(&self) -> &'static [&'static str] {
        match self {
            AlgoConfig::Ql(_) => QlConfig::KEYS,
            AlgoConfig::A2c(_) => A2cConfig::KEYS,
            AlgoConfig::Ppo(_) => PpoConfig::KEYS,
        }
    }

    /// Override one hyperparameter by name.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), SetError> {
        match self {
            AlgoConfig::Ql(c) => c.set(key, value),
            AlgoConfig::A2c(c) => c.set(key, value),
            AlgoConfig::Ppo(c) => c.set(key, value),
        }
    }
}

/// Why an override was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetError {
    #[error("unknown key {0:?}")]
    UnknownKey(String),
    #[error("invalid value {value:?} for {key} (expected {expected})")]
    BadValue { key: String, value: String, expected: String },
}

/// Value parsers shared by the configs: each names what it expects.
pub(crate) mod parse {
    use super::SetError;

    fn bad(key: &str, value: &str, expected: &str) -> SetError {
        SetError::BadValue { key: key.into(), value: value.into(), expected: expected.into() }
    }

    /// A finite number in `[lo, hi]`.
    pub fn f64_in(key: &str, value: &str, lo: f64, hi: f64) -> Result<f64, SetError> {
        let expected = format!("a number in [{lo}, {hi}]");
        match value.trim().parse::<f64>() {
            Ok(x) if x.is_finite() && x >= lo && x <= hi => Ok(x),
            _ => Err(bad(key, value, &expected)),
        }
    }

    /// A number > 0 (`inf` allowed when `allow_inf`: "no limit").
    pub fn positive(key: &str, value: &str, allow_inf: bool) -> Result<f64, SetError> {
        let expected = if allow_inf { "a number > 0, or inf for no limit" } else { "a finite number > 0" };
        match value.trim().parse::<f64>() {
            Ok(x) if x > 0.0 && (x.is_finite() || (allow_inf && x == f64::INFINITY)) => Ok(x),
            _ => Err(bad(key, value, expected)),
        }
    }

    pub fn non_negative(key: &str, value: &str) -> Result<f64, SetError> {
        match value.trim().parse::<f64>() {
            Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
            _ => Err(bad(key, value, "a finite number ≥ 0")),
        }
    }

    /// An integer in `[lo, hi]`.
    pub fn usize_in(key: &str, value: &str, lo: usize, hi: usize) -> Result<usize, SetError> {
        match value.trim().parse::<usize>() {
            Ok(n) if n >= lo && n <= hi => Ok(n),
            _ => Err(bad(key, value, &format!("an integer in [{lo}, {hi}]"))),
        }
    }

    pub fn bool(key: &str, value: &str) -> Result<bool, SetError> {
        match value.trim().to_ascii_lowercase().as_str() {
            "true" | "1" | "yes" => Ok(true),
            "false" | "0" | "no" => Ok(false),
            _ => Err(bad(key, value, "true or false")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_round_trips_and_bad_values_are_named() {
        for algo in Algo::ALL {
            for env in EnvName::ALL {
                let preset = AlgoConfig::preset(algo, env);
                for key in preset.keys() {
                    let mut c = preset.clone();
                    let e = c.set(key, "banana").unwrap_err().to_string();
                    assert!(e.contains("banana") && e.contains(key) && e.contains("expected"), "{e}");
                }
                let mut c = preset.clone();
                assert_eq!(c.set("gama", "0.9"), Err(SetError::UnknownKey("gama".into())));
                c.set("gamma", "0.9").unwrap();
                assert_ne!(c, preset);
            }
        }
    }
}
