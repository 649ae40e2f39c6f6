//! A run's overrides, typed: the partial of its environment's config and
//! the partial of its learner's, read once from `KEY=VALUE` text or a JSON
//! object and carried as typed values from there to the learner.
//!
//! The keys and bounds are those the configs declare
//! ([`crate::env::EnvOverrides`], each learner's module); this module
//! routes a key to the right partial, refuses `split` (training runs on the
//! train split and is judged on the test split) and keeps the JSON form
//! every stored spec has: an object of the set keys, with the older list of
//! `[KEY, VALUE]` pairs still read.

use serde_json::{Map, Value};

use crate::algo::{Algo, AlgoOverrides, SetError};
use crate::env::EnvOverrides;

/// Environment keys a training override may change (`split` is not one:
/// training always uses the train split and is judged on the test split).
pub const TRAIN_ENV_KEYS: &[&str] = &["v", "speed", "dt", "decision_interval", "decisions", "observable"];

/// Why an override was refused: a message that names the key, the value
/// and what is allowed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct OverrideError(pub String);

/// The overrides of one training run.
#[derive(Debug, Clone, PartialEq)]
pub struct Overrides {
    /// Environment keys (`v`, `dt`, …; never `split`).
    pub env: EnvOverrides,
    /// The learner's hyperparameters.
    pub algo: AlgoOverrides,
}

impl Overrides {
    /// No override of `algo`'s preset.
    pub fn none(algo: Algo) -> Self {
        Self { env: EnvOverrides::default(), algo: AlgoOverrides::none(algo) }
    }

    /// `KEY=VALUE` pairs read in order (a later value of a key wins).
    pub fn parse<K: AsRef<str>, V: AsRef<str>>(
        algo: Algo,
        pairs: impl IntoIterator<Item = (K, V)>,
    ) -> Result<Self, OverrideError> {
        let mut out = Self::none(algo);
        for (k, v) in pairs {
            out.set(k.as_ref().trim(), v.as_ref())?;
        }
        Ok(out)
    }

    /// `"KEY=VALUE"` items read in order.
    pub fn parse_items<S: AsRef<str>>(algo: Algo, items: impl IntoIterator<Item = S>) -> Result<Self, OverrideError> {
        let mut out = Self::none(algo);
        for item in items {
            let item = item.as_ref();
            let (k, v) =
                item.split_once('=').ok_or_else(|| OverrideError(format!("override {item:?} is not KEY=VALUE")))?;
            out.set(k.trim(), v)?;
        }
        Ok(out)
    }

    /// A JSON object of keys and values (each of its key's JSON type: a
    /// number, a boolean, a string for a choice, `"inf"` for no limit), or
    /// a list of `[KEY, VALUE]` pairs or `"KEY=VALUE"` strings.
    pub fn from_json(algo: Algo, value: &Value) -> Result<Self, OverrideError> {
        let mut out = Self::none(algo);
        match value {
            Value::Null => {}
            Value::Object(map) => {
                for (k, v) in map {
                    out.set_json(k.trim(), v)?;
                }
            }
            Value::Array(items) => {
                for item in items {
                    match item {
                        Value::String(s) => {
                            let (k, v) = s
                                .split_once('=')
                                .ok_or_else(|| OverrideError(format!("override {s:?} is not KEY=VALUE")))?;
                            out.set(k.trim(), v)?;
                        }
                        // A stored pair holds the value as its text.
                        Value::Array(kv) if kv.len() == 2 && kv[0].is_string() => {
                            let key = kv[0].as_str().unwrap_or_default().trim();
                            match &kv[1] {
                                Value::String(text) => out.set(key, text)?,
                                v => out.set_json(key, v)?,
                            }
                        }
                        other => {
                            return Err(OverrideError(format!("override {other} is not [KEY, VALUE] or \"KEY=VALUE\"")))
                        }
                    }
                }
            }
            other => return Err(OverrideError(format!("overrides {other} are not an object of KEY: VALUE"))),
        }
        Ok(out)
    }

    /// Set one key from text.
    pub fn set(&mut self, key: &str, text: &str) -> Result<(), OverrideError> {
        self.route(key, |env| env.set(key, text), |algo| algo.set(key, text))
    }

    /// Set one key from a JSON value.
    pub fn set_json(&mut self, key: &str, value: &Value) -> Result<(), OverrideError> {
        self.route(key, |env| env.set_json(key, value), |algo| algo.set_json(key, value))
    }

    fn route(
        &mut self,
        key: &str,
        env: impl FnOnce(&mut EnvOverrides) -> Result<(), SetError>,
        algo: impl FnOnce(&mut AlgoOverrides) -> Result<(), SetError>,
    ) -> Result<(), OverrideError> {
        if key.is_empty() {
            return Err(OverrideError("override key \"\" is empty".into()));
        }
        if key == "split" {
            return Err(OverrideError(
                "split cannot be overridden in training (it trains on the train split and is judged on the test split)"
                    .into(),
            ));
        }
        let result = if TRAIN_ENV_KEYS.contains(&key) {
            env(&mut self.env)
        } else if self.algo.has(key) {
            algo(&mut self.algo)
        } else {
            return Err(OverrideError(format!(
                "unknown key {key:?} for {} (expected one of: {}; or an env key: {})",
                self.algo.algo(),
                AlgoOverrides::keys(self.algo.algo()).join(", "),
                TRAIN_ENV_KEYS.join(", ")
            )));
        };
        result.map_err(|e| OverrideError(e.to_string()))
    }

    /// `over`'s set values over this one's.
    pub fn merge(&mut self, over: &Self) {
        self.env.merge(&over.env);
        self.algo.merge(&over.algo);
    }

    pub fn is_empty(&self) -> bool {
        self.env.is_empty() && self.algo.is_empty()
    }

    /// How many keys are set.
    pub fn len(&self) -> usize {
        self.env.pairs().len() + self.algo.pairs().len()
    }

    /// The set keys as `KEY=VALUE` text: the environment's, then the learner's.
    pub fn pairs(&self) -> Vec<(String, String)> {
        let env = self.env.pairs().into_iter();
        env.chain(self.algo.pairs()).map(|(k, v)| (k.to_string(), v)).collect()
    }

    /// Whether `key` (canonical) is set.
    pub fn sets(&self, key: &str) -> bool {
        self.pairs().iter().any(|(k, _)| k == key)
    }

    /// The stored form: a JSON object of the set keys.
    pub fn to_json(&self) -> Value {
        let mut map: Map<String, Value> = self.env.to_json_map();
        map.extend(self.algo.to_json_map());
        Value::Object(map)
    }
}

/// Every key an override may have: the environment's, then each learner's
/// (each once).
pub fn all_keys() -> Vec<&'static str> {
    let mut keys: Vec<&'static str> = TRAIN_ENV_KEYS.to_vec();
    for algo in Algo::ALL {
        for k in AlgoOverrides::keys(algo) {
            if !keys.contains(k) {
                keys.push(k);
            }
        }
    }
    keys.push("anneal");
    keys
}

/// The OpenAPI schema of a submission's overrides object: every key of the
/// environment and of each learner with its bound (a key means the same and
/// has the same bound in every learner that has it; which learner has which
/// key is said in each key's description).
#[cfg(feature = "openapi")]
pub fn object_schema() -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
    let mut keys: Vec<(&'static str, crate::algo::Bound, String)> =
        EnvOverrides::bounds().into_iter().filter(|(k, _, _)| TRAIN_ENV_KEYS.contains(k)).collect();
    for algo in Algo::ALL {
        for (key, bound, doc) in AlgoOverrides::bounds(algo) {
            match keys.iter_mut().find(|(k, _, _)| *k == key) {
                Some((_, _, d)) => d.push_str(&format!(", {algo}")),
                None => keys.push((key, bound, format!("{doc} Learners: {algo}"))),
            }
        }
    }
    keys.push((
        "anneal",
        crate::algo::Bound::Bool,
        "Both of Q-learning's decays: linear (true) or constant (false). Learners: ql".into(),
    ));
    rlflow_flow::params::object_schema(
        "Overrides of the environment's and the learner's preset, by key; a learner's key is refused for another learner.",
        &keys,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_json_and_pairs_read_the_same_typed_overrides() {
        let text = Overrides::parse(Algo::Ppo, [("kappa_lr", "2e-5"), ("v", "0.5"), ("anneal_lr", "false")]).unwrap();
        let items = Overrides::parse_items(Algo::Ppo, ["kappa_lr=2e-5", "v=0.5", "anneal_lr=false"]).unwrap();
        let json =
            Overrides::from_json(Algo::Ppo, &serde_json::json!({"kappa_lr": 2e-5, "v": 0.5, "anneal_lr": false}))
                .unwrap();
        let legacy = Overrides::from_json(
            Algo::Ppo,
            &serde_json::json!([["kappa_lr", "2e-5"], ["v", "0.5"], ["anneal_lr", "false"]]),
        )
        .unwrap();
        assert_eq!(text, items);
        assert_eq!(text, json);
        assert_eq!(text, legacy);
        assert_eq!(Overrides::from_json(Algo::Ppo, &text.to_json()).unwrap(), text);
        assert_eq!(
            text.pairs(),
            [("v", "0.5"), ("anneal_lr", "false"), ("kappa_lr", "2e-5")].map(|(k, v)| (k.to_string(), v.to_string()))
        );
    }

    #[test]
    fn a_bad_key_or_value_is_named_the_same_way_from_text_and_json() {
        let text = Overrides::parse(Algo::Ppo, [("kappa_lr", "5")]).unwrap_err();
        let json = Overrides::from_json(Algo::Ppo, &serde_json::json!({"kappa_lr": 5})).unwrap_err();
        assert_eq!(text, json);
        assert_eq!(text.to_string(), "invalid value \"5\" for kappa_lr (expected a number in [0, 1])");
        let e = Overrides::parse(Algo::Ql, [("kappa_lr", "0.1")]).unwrap_err().to_string();
        assert!(e.starts_with("unknown key \"kappa_lr\" for ql (expected one of: lr, epsilon"), "{e}");
        let e = Overrides::parse(Algo::Ppo, [("split", "test")]).unwrap_err().to_string();
        assert!(e.contains("split cannot be overridden"), "{e}");
        let e = Overrides::parse_items(Algo::Ppo, ["gamma"]).unwrap_err().to_string();
        assert!(e.contains("KEY=VALUE"), "{e}");
    }

    #[test]
    fn anneal_sets_both_of_q_learnings_decays() {
        let o = Overrides::parse(Algo::Ql, [("anneal", "false")]).unwrap();
        assert_eq!(o.pairs().len(), 2);
        let o2 = Overrides::from_json(Algo::Ql, &o.to_json()).unwrap();
        assert_eq!(o, o2);
    }
}
