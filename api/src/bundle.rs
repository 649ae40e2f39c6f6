//! A results bundle as the server imports it (`POST /api/v1/import`) and
//! the baselines it carries (`GET /api/v1/baselines`).
//!
//! A bundle is a directory (`rlflow-cli export`): a manifest, and for every
//! succeeded job its curve and its best agent as a saved model. Importing it
//! into any server recreates the finished experiments — spec, jobs,
//! curves, results, models — and the baselines, so that the table, sweeps,
//! the dashboard and `reproduce` see them as if they had run there.

use rlflow_core::env::EnvName;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::{CurvePoint, Host};

/// The bundle format this build writes and reads.
pub const BUNDLE_FORMAT: u32 = 1;

/// Largest `POST /api/v1/import` body: `rlflow-cli import` sends one
/// experiment at a time, whose ten models (tens of kB each) and thinned
/// curves (about 2,000 points each at the paper's budget) take a few MB.
pub const MAX_IMPORT_BYTES: usize = 64 * 1024 * 1024;

/// `POST /api/v1/import`: finished experiments and baselines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ImportRequest {
    /// [`BUNDLE_FORMAT`].
    #[schema(minimum = 1, maximum = 1)]
    pub format: u32,
    pub experiments: Vec<ImportExperiment>,
    #[serde(default)]
    pub baselines: Vec<BaselineEntry>,
}

/// One finished experiment of a bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ImportExperiment {
    /// The experiment's spec as the server stored it (the same document
    /// every server checks and stores at submission).
    #[schema(value_type = Object)]
    pub spec: serde_json::Value,
    /// Its succeeded jobs (any subset of its (configuration, seed) pairs).
    pub jobs: Vec<ImportJob>,
}

/// One succeeded job of a bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ImportJob {
    #[serde(default)]
    pub config: u32,
    pub seed: u64,
    /// Training episodes run.
    pub episodes: u64,
    pub best_episode: u64,
    pub best_curve_score: Option<f64>,
    pub eval_mean: f64,
    pub eval_ci95: Option<f64>,
    pub eval_episodes: u64,
    #[serde(default)]
    pub cpu_s: Option<f64>,
    #[serde(default)]
    pub host: Option<Host>,
    /// The best agent: a saved-model document (`rlflow_core::model`).
    pub model: String,
    /// The learning curve, `episode` strictly increasing.
    pub curve: Vec<CurvePoint>,
}

/// What an import created.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ImportResponse {
    /// The new experiments, in the request's order.
    pub experiment_ids: Vec<i64>,
    /// Baselines stored (an existing one is kept).
    pub baselines: u64,
}

/// One cached Table-3 baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BaselineEntry {
    pub env: EnvName,
    /// `naive`, `surf` or `surf-discrete`.
    pub policy: String,
    pub tau: Option<f64>,
    pub episodes: u64,
    pub seed: u64,
    pub mean: f64,
    pub ci95: f64,
}

/// `GET /api/v1/baselines`: every cached baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BaselineList {
    pub baselines: Vec<BaselineEntry>,
}
