//! A submission: the request body, its one validation, and the experiment
//! spec the server stores and hands to workers.

use std::collections::BTreeMap;

use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use rlflow_core::overrides::Overrides as TypedOverrides;
use rlflow_core::spec::{self as core_spec, BestRule, Resolution, ResolvedSpec, TrainOptions, TrainSpec, Variant};
use rlflow_core::sweep::{describe, Domain, EarlyStop, Range, Sweep, SweepParam};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::de;

/// At most this many overrides in one submission.
pub const MAX_OVERRIDES: usize = 64;

/// Why a submission (or a stored spec) was refused: a message for the client.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct Invalid(pub String);

/// A scalar override value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum OverrideValue {
    String(String),
    #[schema(value_type = f64)]
    Number(serde_json::Number),
    Bool(bool),
}

impl std::fmt::Display for OverrideValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OverrideValue::String(s) => f.write_str(s),
            OverrideValue::Number(n) => write!(f, "{n}"),
            OverrideValue::Bool(b) => write!(f, "{b}"),
        }
    }
}

/// Overrides of the environment and the algorithm's hyperparameters: an
/// object of typed values (its schema has every key's bound), or a list of
/// `"KEY=VALUE"` text (a later value of a key wins).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Overrides {
    List(Vec<String>),
    Map(BTreeMap<String, OverrideValue>),
}

impl utoipa::PartialSchema for Overrides {
    /// The object's schema comes from the configs' declared keys and bounds.
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
        use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, OneOfBuilder, Type};
        let text = ObjectBuilder::new().schema_type(Type::String).pattern(Some("^[^=]+=.*$"));
        let list = ArrayBuilder::new().items(text).max_items(Some(MAX_OVERRIDES));
        OneOfBuilder::new().item(rlflow_core::overrides::object_schema()).item(list).into()
    }
}

impl ToSchema for Overrides {}

impl Overrides {
    /// The typed overrides of `algo`: every key and value read and checked,
    /// once (the list as text, the object's values as JSON values).
    pub fn to_typed(&self, algo: Algo) -> Result<TypedOverrides, Invalid> {
        let n = match self {
            Overrides::List(items) => items.len(),
            Overrides::Map(m) => m.len(),
        };
        if n > MAX_OVERRIDES {
            return Err(Invalid(format!("{n} overrides is too many (at most {MAX_OVERRIDES})")));
        }
        let typed = match self {
            Overrides::List(items) => TypedOverrides::parse_items(algo, items),
            Overrides::Map(m) => {
                let map = m.iter().map(|(k, v)| (k.clone(), serde_json::to_value(v).unwrap_or_default()));
                TypedOverrides::from_json(algo, &serde_json::Value::Object(map.collect()))
            }
        };
        typed.map_err(|e| Invalid(e.to_string()))
    }

    /// The list form of `pairs`.
    pub fn from_pairs(pairs: &[(String, String)]) -> Self {
        Overrides::List(pairs.iter().map(|(k, v)| format!("{k}={v}")).collect())
    }
}

/// `POST /api/v1/experiments`: an experiment of `seeds` runs (seeds `0..seeds`)
/// of one (algorithm, environment) with one budget and one set of overrides;
/// with a `sweep`, `seeds` runs of each of its configurations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SubmitRequest {
    /// `ql`, `a2c` or `ppo` (any case).
    #[serde(deserialize_with = "de::any_case")]
    pub algo: Algo,
    /// `TGV`, `ABC` or `TURB` (any case).
    #[serde(deserialize_with = "de::any_case")]
    pub env: EnvName,
    /// Number of seeds, one job each.
    #[serde(deserialize_with = "de::int")]
    #[schema(minimum = 1, maximum = 100)]
    pub seeds: i64,
    /// Training budget per seed; default: the preset's.
    #[serde(default, deserialize_with = "de::opt_int", skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 1_000_000_000)]
    pub episodes: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overrides: Option<Overrides>,
    /// Whose hyperparameters to start from: `paper` (default) or `authors`
    /// (defined for ql in every env, a2c TURB and ppo TURB).
    #[serde(default, deserialize_with = "de::opt_any_case", skip_serializing_if = "Option::is_none")]
    pub variant: Option<Variant>,
    /// Which agent of each run is its result; default: the variant's
    /// (the paper's: `curve_peak`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best: Option<BestRule>,
    /// Episodes between curve points; default: the server's.
    #[serde(default, deserialize_with = "de::opt_int", skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 1_000_000_000)]
    pub curve_every: Option<i64>,
    /// Episodes between checkpoints; default: the server's.
    #[serde(default, deserialize_with = "de::opt_int", skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 1_000_000_000)]
    pub checkpoint_every: Option<i64>,
    /// Episodes of the final evaluation of each best agent; default: the server's.
    #[serde(default, deserialize_with = "de::opt_int", skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 10_000_000)]
    pub eval_episodes: Option<i64>,
    /// Also evaluate the agent every other best-agent rule would keep.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compare_rules: Option<bool>,
    /// Run every configuration of this sweep (each applied after `overrides`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep: Option<SweepRequest>,
}

/// A hyperparameter sweep: a grid over the value lists, or (with `sample`)
/// a random search over values and ranges, drawn from `seed`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SweepRequest {
    /// The swept parameters, in order (the grid varies the first slowest):
    /// 1 to `MAX_SWEEP_PARAMS` (16).
    #[schema(min_items = 1, max_items = 16)]
    pub params: Vec<SweepParamRequest>,
    /// Random search: draw this many configurations; without it, the grid.
    #[serde(default, deserialize_with = "de::opt_int", skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 256)]
    pub sample: Option<i64>,
    /// Seed of a random search's draws; default 0.
    #[serde(default, deserialize_with = "de::opt_int", skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0)]
    pub seed: Option<i64>,
    /// Stop weak configurations at these rungs (synchronous successive halving).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub early_stop: Option<EarlyStop>,
}

/// One swept parameter: any key an override accepts, with either its
/// values or (random search only) a range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepParamRequest {
    pub key: String,
    /// The values: a grid axis, or a uniform choice in a random search.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub values: Option<Vec<OverrideValue>>,
    /// A uniform (or, with `log`, log-uniform) range of a random search.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<Range>,
}

impl utoipa::PartialSchema for SweepParamRequest {
    /// A key of the overrides with its values, or with a range: one of the
    /// two, never both (the derive of an all-optional struct cannot say so).
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
        use utoipa::openapi::schema::{AdditionalProperties, ArrayBuilder, ObjectBuilder, OneOfBuilder, Type};
        let key = || {
            ObjectBuilder::new()
                .schema_type(Type::String)
                .description(Some("A key of the overrides (the environment's or the learner's)."))
                .enum_values(Some(rlflow_core::overrides::all_keys()))
        };
        let closed = || AdditionalProperties::<utoipa::openapi::Schema>::FreeForm(false);
        let values = ObjectBuilder::new()
            .schema_type(Type::Object)
            .property("key", key())
            .property("values", ArrayBuilder::new().items(OverrideValue::schema()).min_items(Some(1)))
            .required("key")
            .required("values")
            .additional_properties(Some(closed()));
        let range = ObjectBuilder::new()
            .schema_type(Type::Object)
            .property("key", key())
            .property("range", rlflow_core::sweep::Range::schema())
            .required("key")
            .required("range")
            .additional_properties(Some(closed()));
        OneOfBuilder::new().item(values).item(range).into()
    }
}

impl ToSchema for SweepParamRequest {}

impl SweepRequest {
    /// The request of a parsed sweep (the CLI's `--sweep`).
    pub fn new(params: &[SweepParam], sample: Option<u32>, seed: Option<u64>, early_stop: Option<EarlyStop>) -> Self {
        let params = params
            .iter()
            .map(|p| match &p.domain {
                Domain::Values(v) => SweepParamRequest {
                    key: p.key.clone(),
                    values: Some(v.iter().cloned().map(OverrideValue::String).collect()),
                    range: None,
                },
                Domain::Range(r) => SweepParamRequest { key: p.key.clone(), values: None, range: Some(*r) },
            })
            .collect();
        Self { params, sample: sample.map(i64::from), seed: seed.map(|s| s.min(i64::MAX as u64) as i64), early_stop }
    }

    /// The core's sweep, its counts checked.
    fn to_core(&self) -> Result<Sweep, Invalid> {
        let max = core_spec::MAX_SWEEP_CONFIGS as i64;
        let sample = self.sample.map(|k| in_range("sample", k, 1, max)).transpose()?.map(|k| k as u32);
        let seed = self.seed.map(|s| in_range("sweep seed", s, 0, core_spec::MAX_SEED as i64)).transpose()?;
        let params = self
            .params
            .iter()
            .map(|p| {
                let domain = match (&p.values, &p.range) {
                    (Some(v), None) => Domain::Values(v.iter().map(|x| x.to_string()).collect()),
                    (None, Some(r)) => Domain::Range(*r),
                    _ => {
                        return Err(Invalid(format!(
                            "sweep parameter {:?} needs either values or a range (not both)",
                            p.key
                        )))
                    }
                };
                Ok(SweepParam { key: p.key.trim().to_string(), domain })
            })
            .collect::<Result<_, _>>()?;
        Ok(Sweep { params, sample, seed: seed.unwrap_or(0), early_stop: self.early_stop.clone() })
    }
}

impl SubmitRequest {
    /// A request of `seeds` runs of the paper's preset, everything else default.
    pub fn new(algo: Algo, env: EnvName, seeds: u32) -> Self {
        Self {
            algo,
            env,
            seeds: seeds as i64,
            episodes: None,
            overrides: None,
            variant: None,
            best: None,
            curve_every: None,
            checkpoint_every: None,
            eval_episodes: None,
            compare_rules: None,
            sweep: None,
        }
    }

    /// Check everything, once: counts against the core's limits, the
    /// overrides, variant and rule by resolving the spec in the core.
    /// `defaults` fills the reporting options the request leaves out.
    pub fn validate(&self, defaults: &TrainOptions) -> Result<Submission, Invalid> {
        let seeds = in_range("seeds", self.seeds, 1, core_spec::MAX_SEEDS as i64)? as u32;
        let max_episodes = core_spec::MAX_EPISODES as i64;
        let episodes = self.episodes.map(|n| in_range("episodes", n, 1, max_episodes)).transpose()?;
        let overrides = match &self.overrides {
            None => TypedOverrides::none(self.algo),
            Some(o) => o.to_typed(self.algo)?,
        };
        let option = |name: &str, given: Option<i64>, hi: i64, default: u64| match given {
            Some(n) => in_range(name, n, 1, hi),
            None => Ok(default),
        };
        let options = TrainOptions {
            curve_every: option("curve_every", self.curve_every, max_episodes, defaults.curve_every)?,
            checkpoint_every: option(
                "checkpoint_every",
                self.checkpoint_every,
                max_episodes,
                defaults.checkpoint_every,
            )?,
            eval_episodes: option(
                "eval_episodes",
                self.eval_episodes,
                core_spec::MAX_EVAL_EPISODES as i64,
                defaults.eval_episodes as u64,
            )? as usize,
            compare_rules: self.compare_rules.unwrap_or(defaults.compare_rules),
        };
        let sweep = self.sweep.as_ref().map(SweepRequest::to_core).transpose()?;
        let configs = match &sweep {
            None => Vec::new(),
            Some(s) => s
                .configurations()
                .map_err(|e| Invalid(e.to_string()))?
                .iter()
                .enumerate()
                .map(|(c, pairs)| {
                    TypedOverrides::parse(self.algo, pairs.iter().map(|(k, v)| (k, v)))
                        .map_err(|e| Invalid(format!("sweep configuration {c} ({}): {e}", describe(pairs))))
                })
                .collect::<Result<_, _>>()?,
        };
        let spec = ExperimentSpec {
            algo: self.algo,
            env: self.env,
            seeds,
            episodes,
            overrides,
            variant: self.variant.unwrap_or_default(),
            best: self.best,
            options,
            sweep,
            configs,
            resolved: Vec::new(),
        };
        spec.check()
    }
}

fn in_range(name: &str, value: i64, lo: i64, hi: i64) -> Result<u64, Invalid> {
    if (lo..=hi).contains(&value) {
        Ok(value as u64)
    } else {
        Err(Invalid(format!("{name} = {value} is not allowed (expected {lo} to {hi})")))
    }
}

/// What the server stores for an experiment and hands to its workers: the
/// core spec of every (configuration, seed) (seeds `0..seeds`) and the
/// reporting options. Without a sweep there is one configuration, the
/// experiment's own overrides.
/// It is written once, after [`ExperimentSpec::check`], as JSON in the
/// experiment's row; a row whose spec does not read back is an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SpecDoc", into = "SpecDoc")]
pub struct ExperimentSpec {
    pub algo: Algo,
    pub env: EnvName,
    pub seeds: u32,
    /// Budget per seed as submitted (`None`: the preset's).
    pub episodes: Option<u64>,
    /// The experiment's overrides, typed.
    pub overrides: TypedOverrides,
    pub variant: Variant,
    /// The rule as submitted (`None`: the variant's).
    pub best: Option<BestRule>,
    pub options: TrainOptions,
    /// The sweep as submitted (`None`: one configuration).
    pub sweep: Option<Sweep>,
    /// The sweep's configurations as expanded at submission (each one's
    /// overrides, applied over `overrides`); stored so that a job's run
    /// never depends on re-expanding the sweep.
    pub configs: Vec<TypedOverrides>,
    /// What each configuration resolved to when the experiment was checked
    /// first (one per configuration; empty until [`Self::check`]): the
    /// environment, hyperparameters, budget and rule its jobs run, stored
    /// with the spec so that a queued job runs what was submitted whatever
    /// the presets in the code are when it runs.
    pub resolved: Vec<Resolution>,
}

/// [`ExperimentSpec`] as stored: overrides as JSON objects of the set keys
/// (lists of `[KEY, VALUE]` pairs in rows written before they were typed).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecDoc {
    algo: Algo,
    env: EnvName,
    seeds: u32,
    episodes: Option<u64>,
    #[serde(default)]
    overrides: serde_json::Value,
    #[serde(default)]
    variant: Variant,
    #[serde(default)]
    best: Option<BestRule>,
    options: TrainOptions,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sweep: Option<Sweep>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    configs: Vec<serde_json::Value>,
    /// Absent in rows written before resolutions were stored: those are
    /// resolved when read.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    resolved: Vec<Resolution>,
}

impl TryFrom<SpecDoc> for ExperimentSpec {
    type Error = String;
    fn try_from(d: SpecDoc) -> Result<Self, String> {
        let typed = |v: &serde_json::Value| TypedOverrides::from_json(d.algo, v).map_err(|e| e.to_string());
        Ok(Self {
            overrides: typed(&d.overrides)?,
            configs: d.configs.iter().map(typed).collect::<Result<_, _>>()?,
            algo: d.algo,
            env: d.env,
            seeds: d.seeds,
            episodes: d.episodes,
            variant: d.variant,
            best: d.best,
            options: d.options,
            sweep: d.sweep,
            resolved: d.resolved,
        })
    }
}

impl From<ExperimentSpec> for SpecDoc {
    fn from(s: ExperimentSpec) -> Self {
        Self {
            overrides: s.overrides.to_json(),
            configs: s.configs.iter().map(TypedOverrides::to_json).collect(),
            algo: s.algo,
            env: s.env,
            seeds: s.seeds,
            episodes: s.episodes,
            variant: s.variant,
            best: s.best,
            options: s.options,
            sweep: s.sweep,
            resolved: s.resolved,
        }
    }
}

/// A checked experiment: its spec, the budget and the best-agent rule it resolves to.
#[derive(Debug, Clone, PartialEq)]
pub struct Submission {
    pub spec: ExperimentSpec,
    pub budget: u64,
    pub best: BestRule,
}

impl ExperimentSpec {
    /// How many configurations the experiment runs (1 without a sweep).
    pub fn n_configs(&self) -> usize {
        self.configs.len().max(1)
    }

    /// The overrides of configuration `config`, applied over the
    /// experiment's (none without a sweep).
    pub fn config(&self, config: usize) -> TypedOverrides {
        self.configs.get(config).cloned().unwrap_or_else(|| TypedOverrides::none(self.algo))
    }

    /// Configuration `config`'s overrides as `[KEY, VALUE]` text, in the
    /// order of the sweep's parameters (how a user wrote them).
    pub fn config_pairs(&self, config: usize) -> Vec<(String, String)> {
        let mut pairs = self.config(config).pairs();
        if let Some(s) = &self.sweep {
            let at = |k: &str| s.params.iter().position(|p| p.key == k).unwrap_or(usize::MAX);
            pairs.sort_by_key(|(k, _)| at(k));
        }
        pairs
    }

    /// The core spec of one (configuration, seed).
    pub fn train_spec(&self, config: usize, seed: u64) -> TrainSpec {
        let mut overrides = self.overrides.clone();
        overrides.merge(&self.config(config));
        TrainSpec {
            overrides,
            variant: self.variant,
            best: self.best,
            ..TrainSpec::new(self.algo, self.env, seed, self.episodes)
        }
    }

    /// The run of one (configuration, seed): its spec with the
    /// configuration's stored resolution (resolved here only for a spec
    /// that was never checked).
    pub fn resolved_spec(&self, config: usize, seed: u64) -> Result<ResolvedSpec, Invalid> {
        let spec = self.train_spec(config, seed);
        match self.resolved.get(config) {
            Some(r) => spec.with_resolution(r.clone()),
            None => spec.resolve(),
        }
        .map_err(|e| Invalid(e.to_string()))
    }

    /// The configuration that trains exactly the variant's preset (for the
    /// paper's variant, the paper's hyperparameters), if one does.
    pub fn preset_config(&self) -> Option<usize> {
        let preset = TrainSpec { variant: self.variant, ..TrainSpec::new(self.algo, self.env, 0, self.episodes) };
        let preset = preset.resolve().ok()?;
        (0..self.n_configs())
            .find(|&c| self.train_spec(c, 0).resolve().is_ok_and(|r| r.algo == preset.algo && r.env == preset.env))
    }

    /// Resolve the spec in the core (every seed of a configuration shares
    /// one resolution but its seed) and check the options and sizes. A
    /// spec read back with its resolutions keeps them, checked as a whole
    /// against its configurations rather than resolved again.
    pub fn check(mut self) -> Result<Submission, Invalid> {
        if !(1..=core_spec::MAX_SEEDS).contains(&self.seeds) {
            return Err(Invalid(format!(
                "seeds = {} is not allowed (expected 1 to {})",
                self.seeds,
                core_spec::MAX_SEEDS
            )));
        }
        if self.configs.len() > core_spec::MAX_SWEEP_CONFIGS {
            return Err(Invalid(format!(
                "{} configurations is too many (at most {})",
                self.configs.len(),
                core_spec::MAX_SWEEP_CONFIGS
            )));
        }
        let jobs = self.n_configs() as u64 * self.seeds as u64;
        if jobs > core_spec::MAX_EXPERIMENT_JOBS {
            return Err(Invalid(format!(
                "{} configurations × {} seeds = {jobs} jobs is too many (at most {} per experiment)",
                self.n_configs(),
                self.seeds,
                core_spec::MAX_EXPERIMENT_JOBS
            )));
        }
        let set: Vec<(String, String)> = self.overrides.pairs();
        if let Some((k, _)) =
            self.configs.iter().flat_map(TypedOverrides::pairs).find(|(k, _)| set.iter().any(|(o, _)| o == k))
        {
            return Err(Invalid(format!("sweep key {k} is also set by an override (set it in one place)")));
        }
        let stored = std::mem::take(&mut self.resolved);
        if !stored.is_empty() && stored.len() != self.n_configs() {
            return Err(Invalid(format!(
                "{} resolutions stored for {} configurations",
                stored.len(),
                self.n_configs()
            )));
        }
        let mut stored = stored.into_iter();
        let resolve = |c: usize, r: Option<Resolution>| {
            let spec = self.train_spec(c, 0);
            match r {
                Some(r) => spec.with_resolution(r),
                None => spec.resolve(),
            }
            .map(|r| r.resolution())
            .map_err(|e| match self.configs.get(c) {
                None => Invalid(e.to_string()),
                Some(config) => Invalid(format!("sweep configuration {c} ({}): {e}", describe(&config.pairs()))),
            })
        };
        let resolutions = (0..self.n_configs()).map(|c| resolve(c, stored.next())).collect::<Result<Vec<_>, _>>()?;
        let resolved = &resolutions[0];
        if let Some(es) = self.sweep.as_ref().and_then(|s| s.early_stop.as_ref()) {
            es.check(resolved.budget, resolved.best).map_err(|e| Invalid(e.to_string()))?;
        }
        self.options.validate().map_err(|e| Invalid(e.to_string()))?;
        let (budget, best) = (resolved.budget, resolved.best);
        self.resolved = resolutions;
        Ok(Submission { budget, best, spec: self })
    }

    /// The stored form.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("an experiment spec serialises")
    }

    /// Read a stored spec back, checking it again.
    pub fn from_json(json: &str) -> Result<Submission, Invalid> {
        let spec: ExperimentSpec = serde_json::from_str(json)
            .map_err(|e| Invalid(format!("stored experiment spec does not read back: {e}")))?;
        spec.check()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok() -> SubmitRequest {
        SubmitRequest { episodes: Some(1000), ..SubmitRequest::new(Algo::Ppo, EnvName::Tgv, 2) }
    }

    fn check(change: impl FnOnce(&mut SubmitRequest), expect: &str) {
        let mut s = ok();
        change(&mut s);
        let e = s.validate(&TrainOptions::default()).unwrap_err().0;
        assert!(e.contains(expect), "{e:?} should contain {expect:?}");
    }

    #[test]
    fn a_good_submission_resolves_budget_rule_and_defaults() {
        let s = ok().validate(&TrainOptions::default()).unwrap();
        assert_eq!((s.spec.algo, s.spec.env, s.spec.seeds, s.budget), (Algo::Ppo, EnvName::Tgv, 2, 1000));
        assert_eq!((s.spec.options.clone(), s.best), (TrainOptions::default(), BestRule::CurvePeak));
        let mut r = ok();
        r.episodes = None;
        let s = r.validate(&TrainOptions::default()).unwrap();
        assert_eq!(s.budget, core_spec::default_episodes(Algo::Ppo, EnvName::Tgv));
        // The authors' TURB PPO keeps its final agent unless told otherwise.
        let r = SubmitRequest { variant: Some(Variant::Authors), ..SubmitRequest::new(Algo::Ppo, EnvName::Turb, 1) };
        let s = r.validate(&TrainOptions::default()).unwrap();
        assert_eq!((s.spec.variant, s.best), (Variant::Authors, BestRule::Final));
        assert_eq!(s.spec.train_spec(0, 3).seed, 3);
    }

    #[test]
    fn a_stored_spec_runs_its_stored_resolutions() {
        let s = ok().validate(&TrainOptions::default()).unwrap();
        assert_eq!(s.spec.resolved.len(), 1);
        assert_eq!(s.spec.resolved_spec(0, 1).unwrap(), s.spec.train_spec(0, 1).resolve().unwrap());
        // What is stored is what runs: a resolution the presets would not
        // give today reads back as stored, not resolved again.
        let mut v: serde_json::Value = serde_json::from_str(&s.spec.to_json()).unwrap();
        v["resolved"][0]["algo"]["gamma"] = 0.5.into();
        let back = ExperimentSpec::from_json(&v.to_string()).unwrap();
        let gamma = |s: &Submission| match s.spec.resolved_spec(0, 0).unwrap().algo {
            rlflow_core::algo::AlgoConfig::Ppo(c) => c.gamma,
            other => panic!("{other:?}"),
        };
        assert_eq!(gamma(&back), 0.5);
        assert_ne!(gamma(&s), 0.5);
        // Checked as a whole when read: a value out of its bound, or not
        // one resolution per configuration, is refused.
        let mut bad = v.clone();
        bad["resolved"][0]["algo"]["gamma"] = 7.into();
        assert!(ExperimentSpec::from_json(&bad.to_string()).unwrap_err().0.contains("gamma"));
        let mut two = v.clone();
        two["resolved"] = serde_json::json!([v["resolved"][0], v["resolved"][0]]);
        assert!(ExperimentSpec::from_json(&two.to_string()).unwrap_err().0.contains("2 resolutions stored for 1"));
        // A row written before resolutions were stored is resolved when read.
        v.as_object_mut().unwrap().remove("resolved");
        assert_eq!(ExperimentSpec::from_json(&v.to_string()).unwrap(), s);
    }

    #[test]
    fn bad_submissions_are_named() {
        check(|s| s.seeds = 0, "seeds = 0 is not allowed");
        check(|s| s.seeds = 1_000_000, "seeds = 1000000 is not allowed");
        check(|s| s.episodes = Some(0), "episodes = 0");
        check(|s| s.checkpoint_every = Some(-3), "checkpoint_every = -3");
        check(|s| s.overrides = Some(Overrides::List(vec!["speeed=1".into()])), "speeed");
        check(|s| s.overrides = Some(Overrides::List(vec![" =1".into()])), "empty");
        check(|s| s.overrides = Some(Overrides::List(vec!["gamma".into()])), "KEY=VALUE");
        check(|s| s.variant = Some(Variant::Authors), "no authors' variant of ppo TGV");
        check(|s| s.best = Some(BestRule::EvalPeak { every: 0, episodes: 5 }), "eval_peak period 0");
    }

    fn sweep(body: &str) -> Result<Submission, Invalid> {
        let mut r = ok();
        r.sweep = Some(serde_json::from_str(body).map_err(|e| Invalid(e.to_string()))?);
        r.validate(&TrainOptions::default())
    }

    #[test]
    fn a_sweep_expands_into_checked_configurations_over_the_base() {
        let mut r = ok();
        r.overrides = Some(Overrides::List(vec!["v=0.3".into()]));
        r.sweep = Some(
            serde_json::from_str(
                r#"{"params":[{"key":"actor_lr","values":[1e-4,3e-4]},{"key":"clip","values":["0.1",0.2]}]}"#,
            )
            .unwrap(),
        );
        let s = r.validate(&TrainOptions::default()).unwrap();
        assert_eq!(
            (s.spec.n_configs(), s.spec.config(3).pairs()),
            (4, vec![("actor_lr".into(), "3e-4".into()), ("clip".into(), "0.2".into())])
        );
        let t = s.spec.train_spec(3, 2);
        assert_eq!((t.seed, t.overrides.len(), t.overrides.pairs()[0].0.as_str()), (2, 3, "v"));
        // The paper's PPO TGV has actor_lr 1e-4 and clip 0.1: configuration 0 (but v = 0.3 is not the preset).
        assert_eq!(s.spec.preset_config(), None);
        r.overrides = None;
        assert_eq!(r.validate(&TrainOptions::default()).unwrap().spec.preset_config(), Some(0));
        let back = ExperimentSpec::from_json(&s.spec.to_json()).unwrap();
        assert_eq!(back, s);
        // An experiment without a sweep stores no sweep fields: its JSON is as before.
        assert!(!ok().validate(&TrainOptions::default()).unwrap().spec.to_json().contains("sweep"));
    }

    #[test]
    fn bad_sweeps_are_named() {
        for (body, want) in [
            (
                r#"{"params":[{"key":"actor_lr","values":[10]}]}"#,
                "sweep configuration 0 (actor_lr=10): invalid value \"10\" for actor_lr",
            ),
            (r#"{"params":[{"key":"clip","values":[0.1,-1]}]}"#, "sweep configuration 1 (clip=-1)"),
            (r#"{"params":[{"key":"clipp","values":[0.1]}]}"#, r#"unknown key "clipp""#),
            (r#"{"params":[{"key":"gamma"}]}"#, "needs either values or a range"),
            (r#"{"params":[{"key":"gamma","range":{"lo":0.9,"hi":0.99}}]}"#, "needs a random search"),
            (r#"{"params":[{"key":"gamma","values":[0.9]}],"sample":0}"#, "sample = 0 is not allowed"),
            (r#"{"params":[{"key":"gamma","values":[0.9]}],"seed":-1}"#, "sweep seed = -1"),
            (r#"{"params":[{"key":"v","values":[0.3]}]}"#, "sweep key v is also set by an override"),
            (r#"{"params":[{"key":"gamma","values":[0.9]}],"colour":1}"#, "colour"),
        ] {
            let mut r = ok();
            if body.contains(r#""v""#) {
                r.overrides = Some(Overrides::List(vec!["v=0.2".into()]));
            }
            let e = match serde_json::from_str(body) {
                Ok(sw) => {
                    r.sweep = Some(sw);
                    r.validate(&TrainOptions::default()).unwrap_err().0
                }
                Err(e) => e.to_string(),
            };
            assert!(e.contains(want), "{body}: {e:?} should contain {want:?}");
        }
        // 100 seeds × 20 configurations is more jobs than an experiment may have.
        let mut r = ok();
        r.seeds = 100;
        let values: Vec<String> = (1..=20).map(|i| format!("{}", i as f64 / 100.0)).collect();
        r.sweep = Some(SweepRequest::new(&[format!("clip={}", values.join(",")).parse().unwrap()], None, None, None));
        let e = r.validate(&TrainOptions::default()).unwrap_err().0;
        assert!(e.contains("20 configurations × 100 seeds = 2000 jobs is too many (at most 1000"), "{e}");
        let e = sweep(&format!(
            r#"{{"params":[{{"key":"gamma","values":[{}]}},{{"key":"clip","values":[{}]}}]}}"#,
            (0..20).map(|i| format!("0.{}", 80 + i)).collect::<Vec<_>>().join(","),
            values.join(",")
        ))
        .unwrap_err()
        .0;
        assert!(e.contains("20 × 20 = 400 configurations is too large"), "{e}");
    }

    #[test]
    fn a_random_search_is_drawn_from_its_seed() {
        let body = r#"{"params":[{"key":"actor_lr","range":{"lo":1e-5,"hi":1e-3,"log":true}},{"key":"gamma","range":{"lo":0.95,"hi":0.999}}],"sample":5,"seed":3}"#;
        let a = sweep(body).unwrap();
        assert_eq!(a.spec.n_configs(), 5);
        assert_eq!(a.spec.configs, sweep(body).unwrap().spec.configs);
        assert_ne!(a.spec.configs, sweep(&body.replace(r#""seed":3"#, r#""seed":4"#)).unwrap().spec.configs);
    }

    #[test]
    fn bodies_parse_names_in_any_case_and_refuse_unknown_fields() {
        let r: SubmitRequest = serde_json::from_str(
            r#"{"algo":"PPO","env":"tgv","seeds":2.0,"overrides":{"v":0.5,"observable":"pair"},"variant":"Paper",
                "best":{"rule":"eval_peak","every":100,"episodes":50}}"#,
        )
        .unwrap();
        assert_eq!((r.algo, r.env, r.seeds, r.variant), (Algo::Ppo, EnvName::Tgv, 2, Some(Variant::Paper)));
        assert_eq!(
            r.overrides.unwrap().to_typed(Algo::Ppo).unwrap().pairs(),
            vec![("v".to_string(), "0.5".to_string()), ("observable".to_string(), "pair".to_string())]
        );
        for (body, expect) in [
            (r#"{"algo":"dqn","env":"TGV","seeds":1}"#, r#"unknown algorithm "dqn""#),
            (r#"{"algo":"ppo","env":"TGW","seeds":1}"#, r#"unknown env "TGW""#),
            (r#"{"algo":"ppo","env":"TGV","seeds":1,"colour":"red"}"#, "colour"),
            (r#"{"algo":"ppo","env":"TGV","seeds":1,"variant":"mine"}"#, r#"unknown variant "mine""#),
        ] {
            let e = serde_json::from_str::<SubmitRequest>(body).unwrap_err().to_string();
            assert!(e.contains(expect), "{body}: {e}");
        }
    }

    /// The document carries each override key's bound, from the configs'
    /// declarations, and a swept parameter is values or a range.
    #[test]
    fn the_schema_has_every_keys_bound() {
        use utoipa::PartialSchema;
        let doc = serde_json::to_value(Overrides::schema()).unwrap();
        let object = &doc["oneOf"][0];
        assert_eq!(object["additionalProperties"], false);
        let p = &object["properties"];
        assert_eq!((p["kappa_lr"]["minimum"].as_f64(), p["kappa_lr"]["maximum"].as_f64()), (Some(0.0), Some(1.0)));
        assert_eq!((p["v"]["minimum"].as_f64(), p["v"]["maximum"].as_f64()), (Some(0.0), Some(100.0)));
        assert_eq!(p["observable"]["enum"], serde_json::json!(["pair", "triple", "vorticity", "gradient"]));
        assert_eq!(p["n_envs"]["type"], "integer");
        assert!(p["max_grad_norm"]["oneOf"].is_array(), "a limit that may be inf: {}", p["max_grad_norm"]);
        assert!(p.get("split").is_none(), "training never overrides the split");
        for key in rlflow_core::overrides::all_keys() {
            if key != "speed" {
                assert!(p.get(key).is_some(), "{key} is in the schema");
            }
        }
        let sweep = serde_json::to_value(SweepParamRequest::schema()).unwrap();
        let alts = sweep["oneOf"].as_array().unwrap();
        assert_eq!(alts.len(), 2);
        assert_eq!(alts[0]["required"], serde_json::json!(["key", "values"]));
        assert_eq!(alts[1]["required"], serde_json::json!(["key", "range"]));
    }

    #[test]
    fn stored_specs_read_back_or_say_why() {
        let s = ok().validate(&TrainOptions::default()).unwrap();
        let back = ExperimentSpec::from_json(&s.spec.to_json()).unwrap();
        assert_eq!(back, s);
        let e = ExperimentSpec::from_json(r#"{"algo":"ppo"}"#).unwrap_err();
        assert!(e.0.contains("does not read back"), "{e}");
        // A row written before overrides were typed holds them as [KEY,
        // VALUE] pairs of text: it reads back into the same typed spec.
        let mut r = ok();
        r.overrides = Some(Overrides::List(vec!["v=0.3".into(), "clip=0.2".into()]));
        let typed = r.validate(&TrainOptions::default()).unwrap();
        let json = typed.spec.to_json();
        assert!(json.contains(r#""overrides":{"clip":0.2,"v":0.3}"#), "{json}");
        let legacy = json.replace(r#""overrides":{"clip":0.2,"v":0.3}"#, r#""overrides":[["v","0.3"],["clip","0.2"]]"#);
        assert_eq!(ExperimentSpec::from_json(&legacy).unwrap(), typed);
        // A stored value out of its bound (an older row, or an edited one).
        let bad = s.spec.to_json().replace(r#""overrides":{}"#, r#""overrides":[["gamma","7"]]"#);
        assert!(ExperimentSpec::from_json(&bad).unwrap_err().0.contains("gamma"), "{bad}");
    }
}
