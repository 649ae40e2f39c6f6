//! Table 3 as the server serves it (`GET /api/v1/table`) and the CLI prints it.

use std::collections::BTreeMap;

use rlflow_core::env::EnvName;
use rlflow_core::spec::{BestRule, Variant};
use rlflow_core::stats::Spread;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// The columns of Table 3, in order: the learners, then the baselines.
pub const COLUMNS: [&str; 9] = ["ppo", "a2c", "ql", "gsurf", "sac", "td3", "surf", "surf-discrete", "naive"];

/// One cell. A learned cell without results has `mean: null` and `seeds: 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, ToSchema)]
pub struct Cell {
    /// Learned cells: the best seed's deterministic score, Z/(vT) (the
    /// paper's number); baselines: the policy's score.
    pub mean: Option<f64>,
    pub ci95: Option<f64>,
    /// Succeeded seeds behind a learned cell; `null` for a baseline.
    pub seeds: Option<usize>,
    /// `(score − naive) / (surf − naive)`: naive 0, surfing 1.
    pub normalized: Option<f64>,
    /// Learned cells: the seed, job and experiment of the best agent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job_id: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub experiment_id: Option<i64>,
    /// Learned cells: the variant and the best-agent rule of the runs, and their budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variant: Option<Variant>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_rule: Option<BestRule>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<u64>,
    /// Learned cells: the robustness over seeds — the interquartile mean of
    /// the per-seed scores with its 95% stratified-bootstrap interval, and
    /// min / median / max.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iqm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Vec<f64>>)]
    pub iqm_ci95: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread: Option<Spread>,
    /// Learned cells: every seed's score, in seed order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scores: Option<Vec<f64>>,
    /// Baselines: the surfing parameter used (τ*).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau: Option<f64>,
    /// Why a cell is empty.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// One environment's row: a cell per column.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Row {
    pub env: EnvName,
    pub ppo: Cell,
    pub a2c: Cell,
    pub ql: Cell,
    /// The generalised surfer (surfing with a learnt τ*(G); not in the
    /// paper's table). Absent from older servers' tables: empty then.
    #[serde(default)]
    pub gsurf: Cell,
    /// SAC (not in the paper; docs/science.md, "SAC").
    #[serde(default)]
    pub sac: Cell,
    /// TD3 (not in the paper). Absent from older servers' tables: empty then.
    #[serde(default)]
    pub td3: Cell,
    pub surf: Cell,
    #[serde(rename = "surf-discrete")]
    pub surf_discrete: Cell,
    pub naive: Cell,
}

impl Row {
    /// The cell of `column` (one of [`COLUMNS`]).
    pub fn cell(&self, column: &str) -> Option<&Cell> {
        Some(match column {
            "ppo" => &self.ppo,
            "a2c" => &self.a2c,
            "ql" => &self.ql,
            "gsurf" => &self.gsurf,
            "sac" => &self.sac,
            "td3" => &self.td3,
            "surf" => &self.surf,
            "surf-discrete" => &self.surf_discrete,
            "naive" => &self.naive,
            _ => return None,
        })
    }
}

/// IQM of normalised per-seed scores over every environment, per algorithm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, ToSchema)]
pub struct Aggregate {
    pub iqm_normalized: Option<f64>,
    #[schema(value_type = Option<Vec<f64>>)]
    pub ci95: Option<[f64; 2]>,
    pub runs: usize,
}

/// Table 3 (`GET /api/v1/table`, `rlflow-cli table --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Table {
    /// The variant every learned cell comes from: a table never mixes them.
    pub variant: Variant,
    /// TGV, ABC, TURB.
    pub rows: Vec<Row>,
    /// Keyed by algorithm (`ppo`, `a2c`, `ql`, `gsurf`, `sac`, `td3`).
    pub aggregate: BTreeMap<String, Aggregate>,
    pub baseline_episodes: u64,
    pub bootstrap_resamples: usize,
}
