//! rlflow-api: the REST contract as types.
//!
//! Every request and response body of `/api/v1` and the job spec the server
//! stores are the types of this crate, used on both sides of the wire: the
//! server's handlers take and return them, the CLI's client sends and reads
//! them, the end-to-end tests build their fixtures from them, and the
//! OpenAPI document (`GET /api/v1/openapi.json`) is generated from their
//! `ToSchema` derives, so it cannot drift from the code.
//!
//! Names (`algo`, `env`, `variant`, `best`) are the core's own types: a
//! request is parsed into them once, at the edge ([`SubmitRequest::validate`]),
//! and nothing after it parses a string again.

mod bundle;
pub mod de;
pub mod host;
mod submit;
mod table;
pub mod usage;

use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use rlflow_core::spec::{BestRule, TrainOptions, Variant};
use rlflow_core::sweep::{EarlyStop, Sweep};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

pub use bundle::{
    BaselineEntry, BaselineList, ImportExperiment, ImportJob, ImportRequest, ImportResponse, BUNDLE_FORMAT,
    MAX_IMPORT_BYTES,
};
pub use host::Host;
pub use submit::{
    ExperimentSpec, Invalid, OverrideValue, Overrides, Submission, SubmitRequest, SweepParamRequest, SweepRequest,
    MAX_OVERRIDES,
};
pub use table::{Aggregate, Cell, Row, Table, COLUMNS};

/// `GET /api/v1/health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Health {
    /// Always `ok`.
    pub status: String,
}

/// Every error answer: a one-line message that names the bad value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ErrorBody {
    pub error: String,
}

/// `POST /api/v1/experiments`: the experiment and its jobs (one per
/// configuration and seed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SubmitResponse {
    pub experiment_id: i64,
    /// Job ids, configuration by configuration, seed 0 first within each.
    pub jobs: Vec<i64>,
}

/// Where a job is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    pub const ALL: [JobState; 5] =
        [JobState::Queued, JobState::Running, JobState::Succeeded, JobState::Failed, JobState::Cancelled];

    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }

    /// Whether the job has ended (it will not run again by itself).
    pub fn is_finished(self) -> bool {
        matches!(self, JobState::Succeeded | JobState::Failed | JobState::Cancelled)
    }
}

impl std::fmt::Display for JobState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for JobState {
    type Err = Invalid;
    fn from_str(s: &str) -> Result<Self, Invalid> {
        JobState::ALL.into_iter().find(|j| j.as_str() == s).ok_or_else(|| {
            Invalid(format!("unknown job state {s:?} (expected queued, running, succeeded, failed or cancelled)"))
        })
    }
}

/// An experiment is `running` while any job is queued or running, else `done`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum ExperimentState {
    Running,
    Done,
}

impl std::fmt::Display for ExperimentState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ExperimentState::Running => "running",
            ExperimentState::Done => "done",
        })
    }
}

/// One job (one seed of one configuration of an experiment), as clients see it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobView {
    pub id: i64,
    pub experiment_id: i64,
    /// The sweep configuration it runs (an index into the experiment's
    /// `configs`; 0 without a sweep).
    #[serde(default)]
    pub config: u32,
    pub seed: u64,
    pub state: JobState,
    pub episodes_done: u64,
    pub episodes_total: u64,
    /// Leases so far (a give-back at shutdown does not count).
    pub attempts: u32,
    pub max_attempts: u32,
    pub error: Option<String>,
    /// The best agent's deterministic score, Z/(vT) (TURB: on the test split).
    pub eval_mean: Option<f64>,
    pub eval_ci95: Option<f64>,
    /// Training episodes done when the best agent was taken.
    pub best_episode: Option<u64>,
    /// The worker slot holding a running job.
    pub worker: Option<String>,
    /// A succeeded job's best curve score (the moving average at its peak).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_curve_score: Option<f64>,
    /// Episodes of the best agent's final deterministic evaluation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_episodes: Option<u64>,
    /// CPU seconds the run took (training and evaluations), when its worker
    /// ran it alone and could measure it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_s: Option<f64>,
    /// The machine that ran it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host: Option<Host>,
}

/// One experiment with its jobs (`GET /api/v1/experiments/{id}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExperimentView {
    pub experiment_id: i64,
    pub algo: Algo,
    pub env: EnvName,
    /// Seeds per configuration.
    pub seeds: u32,
    /// Training episodes per seed (the resolved budget).
    pub episodes: u64,
    /// `[KEY, VALUE]` overrides, in the order they apply.
    #[schema(value_type = Vec<Vec<String>>)]
    pub overrides: Vec<(String, String)>,
    /// Whose hyperparameters the runs start from.
    pub variant: Variant,
    /// The rule that picks each run's best agent (resolved: the variant's when the submission named none).
    pub best: BestRule,
    pub options: TrainOptions,
    pub state: ExperimentState,
    /// Unix milliseconds.
    pub created_at: i64,
    /// The sweep as submitted (absent: one configuration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep: Option<Sweep>,
    /// Each sweep configuration's `[KEY, VALUE]` overrides (applied after
    /// `overrides`), indexed by the jobs' `config`; empty without a sweep.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(value_type = Vec<Vec<Vec<String>>>)]
    pub configs: Vec<Vec<(String, String)>>,
    /// What each configuration was resolved to when the experiment was
    /// submitted (environment, hyperparameters, budget, best-agent rule),
    /// one per configuration: what its jobs train, whatever the presets of
    /// the server's build are now.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(value_type = Vec<Object>)]
    pub resolved: Vec<rlflow_core::spec::Resolution>,
    /// Configuration by configuration, seed order within each.
    pub jobs: Vec<JobView>,
}

/// `GET /api/v1/experiments`: every experiment, oldest first (without
/// `limit` and `cursor`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExperimentList {
    /// Oldest first.
    pub experiments: Vec<ExperimentView>,
}

/// Most experiments in one page of `GET /api/v1/experiments?limit=N`.
pub const MAX_PAGE: u32 = 1000;

/// `GET /api/v1/experiments?limit=N&cursor=C`: a page of the list, oldest
/// first, starting after the experiment `cursor`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PageQuery {
    /// Experiments in the page, in [1, 1000]; with a cursor and no limit, 100.
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<u32>,
    /// The `next_cursor` of the previous page (the id the page starts after).
    #[param(minimum = 0)]
    pub cursor: Option<i64>,
}

/// What `GET /api/v1/experiments` answers: the whole list, or a page of it
/// when `limit` or `cursor` is given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum ExperimentListing {
    Page(ExperimentPage),
    All(ExperimentList),
}

/// A page of experiments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExperimentPage {
    /// Oldest first.
    pub items: Vec<ExperimentView>,
    /// Pass as `cursor` for the next page; `null` on the last one.
    pub next_cursor: Option<i64>,
}

/// A point of a learning curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CurvePoint {
    /// Training episodes finished (strictly increasing along a curve).
    pub episode: u64,
    /// Moving average of Z/(vT) over the last 1000 episodes; `null` if not finite.
    pub score: Option<f64>,
    /// With the best-agent rule `eval_peak`: the deterministic
    /// training-split score of the evaluation made at this episode count
    /// (absent: none was).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval: Option<f64>,
}

/// One job's learning curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobCurve {
    pub job_id: i64,
    /// The job's sweep configuration (0 without a sweep).
    #[serde(default)]
    pub config: u32,
    pub seed: u64,
    pub points: Vec<CurvePoint>,
}

/// `GET /api/v1/experiments/{id}/curves`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Curves {
    pub experiment_id: i64,
    pub jobs: Vec<JobCurve>,
}

/// `POST /api/v1/experiments/{id}/cancel`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CancelResponse {
    pub experiment_id: i64,
    /// Jobs that were queued or running and are now cancelled.
    pub cancelled_jobs: u64,
}

/// `POST /api/v1/jobs/{id}/retry`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RetryResponse {
    pub job_id: i64,
    pub experiment_id: i64,
    /// The job's state now: `queued`.
    pub state: JobState,
}

/// `GET /api/v1/table?variant=…`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct TableQuery {
    /// Whose hyperparameters the learned cells come from: `paper` (default:
    /// the paper's Table 3) or `authors` (the authors' released code's).
    #[serde(default, deserialize_with = "de::opt_any_case")]
    #[param(value_type = Option<Variant>)]
    pub variant: Option<Variant>,
}

/// What kind of write a [`Change`] announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ChangeKind {
    /// The server (re)started: nothing written yet.
    Start,
    /// An experiment and its jobs were submitted.
    Submitted,
    /// Unfinished jobs of an experiment were cancelled.
    Cancelled,
    /// A job changed state: leased, requeued, failed, given back.
    Job,
    /// A running job reported progress (heartbeat).
    Progress,
    /// New curve points were stored.
    Curve,
    /// A job succeeded and its result was stored.
    Result,
    /// A Table-3 baseline was evaluated and cached.
    Baseline,
}

/// The data of each server-sent event: the last write the queue committed
/// (`seq` counts writes since the server started).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct Change {
    pub seq: u64,
    pub kind: ChangeKind,
}

/// One configuration of a sweep and how its seeds did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ConfigResult {
    /// 1 for the best configuration.
    pub rank: u32,
    /// Index into the experiment's `configs`.
    pub config: u32,
    /// The configuration's `[KEY, VALUE]` overrides.
    #[schema(value_type = Vec<Vec<String>>)]
    pub overrides: Vec<(String, String)>,
    /// Whether the configuration trains exactly the variant's preset (the
    /// paper's hyperparameters for the paper's variant).
    pub preset: bool,
    /// Each seed's score (its best agent's evaluation, Z/(vT)), seed order;
    /// `null` for a seed without a result yet.
    pub scores: Vec<Option<f64>>,
    /// Interquartile mean of the scores over seeds.
    pub iqm: Option<f64>,
    /// 95% stratified-bootstrap interval of the IQM.
    pub iqm_ci95: Option<[f64; 2]>,
    /// The seed with the highest score, and that score.
    pub best_seed: Option<u64>,
    pub best_score: Option<f64>,
    /// Training episodes its jobs have run (all seeds).
    pub episodes_spent: u64,
    /// Jobs that have finished (succeeded, failed or cancelled), of `jobs`.
    pub jobs_finished: u32,
    pub jobs: u32,
    /// With early stopping: the configuration's score at each rung it was
    /// judged at (the mean over seeds of their first curve point at or past
    /// the rung, or with `early_stop.score = eval` of their first
    /// deterministic evaluation at or past it), in rung order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rung_scores: Vec<Option<f64>>,
    /// With early stopping: the episode count of the rung it was stopped at
    /// (`null`: it was not).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped_at: Option<u64>,
}

/// `GET /api/v1/experiments/{id}/sweep`: the configurations ranked by the
/// IQM of their seeds' scores; configurations without a score come after,
/// those stopped at a later rung first, then by their last rung score, then
/// in order. An experiment without a sweep is one configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SweepResults {
    pub experiment_id: i64,
    pub algo: Algo,
    pub env: EnvName,
    /// Seeds per configuration.
    pub seeds: u32,
    /// Training episodes per seed.
    pub episodes: u64,
    pub best: BestRule,
    pub state: ExperimentState,
    /// Best first.
    pub configs: Vec<ConfigResult>,
    /// The rank of the preset's configuration, if the sweep has it.
    pub preset_rank: Option<u32>,
    /// Training episodes of every job together.
    pub episodes_spent: u64,
    /// Resamples of each bootstrap interval.
    pub bootstrap_resamples: usize,
    /// The early-stopping rule the sweep ran under, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub early_stop: Option<EarlyStop>,
}
