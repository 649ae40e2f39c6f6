//! The training API: the seam between the learners and whoever runs them.
//!
//! A caller (the CLI's `train`, a worker) describes a run with a
//! [`TrainSpec`], hands [`train`] an environment and a [`TrainSink`], and gets
//! back a [`TrainOutcome`]. Training pushes its learning curve and its
//! checkpoints into the sink as it goes (ripgrep's `Sink` pattern): the sink
//! returns `Ok(false)` to stop the run (cancellation), and a run resumed from
//! any checkpoint it emitted continues bit-identically.

use std::fmt;
use std::str::FromStr;

use crate::env::EnvName;

/// The three learners of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Ql,
    A2c,
    Ppo,
}

impl Algo {
    pub const ALL: [Algo; 3] = [Algo::Ppo, Algo::A2c, Algo::Ql];

    pub fn as_str(self) -> &'static str {
        match self {
            Algo::Ql => "ql",
            Algo::A2c => "a2c",
            Algo::Ppo => "ppo",
        }
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Error for an unknown algorithm name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown algorithm {0:?} (expected ql, a2c or ppo)")]
pub struct UnknownAlgo(pub String);

impl FromStr for Algo {
    type Err = UnknownAlgo;
    fn from_str(s: &str) -> Result<Self, UnknownAlgo> {
        match s.to_ascii_lowercase().as_str() {
            "ql" => Ok(Algo::Ql),
            "a2c" => Ok(Algo::A2c),
            "ppo" => Ok(Algo::Ppo),
            _ => Err(UnknownAlgo(s.to_string())),
        }
    }
}

/// One training run: (algorithm, environment, seed), its budget and overrides.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainSpec {
    pub algo: Algo,
    pub env: EnvName,
    pub seed: u64,
    /// Training budget in episodes; `None` takes the preset's default budget.
    pub episodes: Option<u64>,
    /// `KEY=VALUE` overrides, in order: environment keys (`v`, `dt`, …) and
    /// the algorithm's hyperparameters alike.
    pub overrides: Vec<(String, String)>,
}

/// A point of the learning curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CurvePoint {
    /// Training episodes finished so far (strictly increasing along a run).
    pub episode: u64,
    /// Moving average of `Z/(vT)` over the last 1000 finished episodes (or all
    /// of them, before the first thousand).
    pub score: f64,
}

/// The complete state of a run, opaque to everyone but the learner.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    pub episodes_done: u64,
    pub bytes: Vec<u8>,
}

/// Where a run pushes what it produces. Returning `Ok(false)` stops the run.
pub trait TrainSink {
    type Error;
    fn curve_point(&mut self, point: CurvePoint) -> Result<bool, Self::Error>;
    fn checkpoint(&mut self, checkpoint: Checkpoint) -> Result<bool, Self::Error>;
}

/// A sink that keeps everything in memory (tests, the CLI).
#[derive(Debug, Default)]
pub struct VecSink {
    pub points: Vec<CurvePoint>,
    pub checkpoints: Vec<Checkpoint>,
}

impl TrainSink for VecSink {
    type Error = std::convert::Infallible;
    fn curve_point(&mut self, point: CurvePoint) -> Result<bool, Self::Error> {
        self.points.push(point);
        Ok(true)
    }
    fn checkpoint(&mut self, checkpoint: Checkpoint) -> Result<bool, Self::Error> {
        self.checkpoints.push(checkpoint);
        Ok(true)
    }
}

/// How a run reports and evaluates, independent of the science.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    /// Emit a curve point every this many finished episodes. Default 100.
    pub curve_every: u64,
    /// Emit a checkpoint every this many finished episodes. Default 5000.
    pub checkpoint_every: u64,
    /// Episodes for the final evaluation of the best agent. Default 4000.
    pub eval_episodes: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self { curve_every: 100, checkpoint_every: 5000, eval_episodes: 4000 }
    }
}

/// What a finished (or stopped) run delivers.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOutcome {
    /// Training episodes actually run.
    pub episodes: u64,
    /// True when the sink stopped the run before its budget was spent.
    pub stopped: bool,
    /// Episode count at which the best agent was taken, and its curve score.
    pub best_episode: u64,
    pub best_curve_score: f64,
    /// The best agent's deterministic score (TURB: on the test split).
    pub eval_mean: f64,
    pub eval_ci95: f64,
    pub eval_episodes: usize,
    /// The best agent as a saved-model file (see the `model` module).
    pub model: Vec<u8>,
}

/// Why a run could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum TrainError<E: fmt::Debug + fmt::Display = std::convert::Infallible> {
    /// A bad override, budget or combination, named with what is allowed.
    #[error("{0}")]
    Config(String),
    /// A checkpoint that does not belong to this spec, or is damaged.
    #[error("bad checkpoint: {0}")]
    Checkpoint(String),
    /// The sink failed (the network, for a worker).
    #[error("sink failed: {0}")]
    Sink(E),
}
