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

// ---------------------------------------------------------------------------
// Running a training run.

use std::collections::VecDeque;

use crate::algo::a2c::A2cLearner;
use crate::algo::ppo::PpoLearner;
use crate::algo::ql::QlLearner;
use crate::algo::{AlgoConfig, SetError};
use crate::env::{EnvConfig, Environment, Split, ENV_KEYS};
use crate::eval::{evaluate, EvalConfig};
use crate::model::{Agent, Model};

/// Window of the learning curve's moving average (the paper's Fig. 4).
pub const CURVE_WINDOW: usize = 1000;

/// Largest budget a spec may ask for: 10⁹ episodes, a thousand times the paper's.
pub const MAX_EPISODES: u64 = 1_000_000_000;

/// Environment keys a training override may change (`split` is not one:
/// training always uses the train split and judges on the test split).
pub const TRAIN_ENV_KEYS: &[&str] = &["v", "speed", "dt", "decision_interval", "decisions", "observable"];

/// The default budget of (algorithm, environment), in episodes.
///
/// The paper trains 10⁶ episodes and shows that PPO has converged after
/// about 10⁵ (Fig. 4). These budgets reach the paper's PPO scores here (see
/// BENCHMARKS.md, "Learning") at a fraction of that; QL and A2C get the same
/// number of episodes, so the comparison between algorithms is fair. Pass
/// `episodes` explicitly for the paper's 10⁶.
pub fn default_episodes(algo: Algo, env: EnvName) -> u64 {
    let _ = algo;
    match env {
        EnvName::Tgv => 40_000,
        EnvName::Abc => 5_000,
        EnvName::Turb => 10_000,
    }
}

/// A short budget for `reproduce --quick`: a few minutes for the whole grid,
/// long enough that PPO already stands above QL and A2C.
pub fn quick_episodes(algo: Algo, env: EnvName) -> u64 {
    let _ = algo;
    match env {
        EnvName::Tgv => 8_000,
        EnvName::Abc => 3_000,
        EnvName::Turb => 2_000,
    }
}

/// The configs a spec asks for: the presets of `base` and of the algorithm,
/// with the spec's overrides applied in order.
pub fn resolve_configs(spec: &TrainSpec, base: &EnvConfig) -> Result<(EnvConfig, AlgoConfig), String> {
    let mut env = base.clone();
    env.set_split(Split::Train);
    let mut algo = AlgoConfig::preset(spec.algo, spec.env);
    for (key, value) in &spec.overrides {
        if key == "split" {
            return Err(
                "split cannot be overridden in training (it trains on the train split and is judged on the test split)"
                    .into(),
            );
        }
        if TRAIN_ENV_KEYS.contains(&key.as_str()) {
            env.set(key, value).map_err(|e| e.to_string())?;
            continue;
        }
        match algo.set(key, value) {
            Ok(()) => {}
            Err(SetError::UnknownKey(k)) => {
                return Err(format!(
                    "unknown key {k:?} for {} (expected one of: {}; or an env key: {})",
                    spec.algo,
                    algo.keys().join(", "),
                    TRAIN_ENV_KEYS.join(", ")
                ))
            }
            Err(e) => return Err(e.to_string()),
        }
    }
    if let AlgoConfig::Ppo(c) = &algo {
        c.validate()?;
    }
    env.validate().map_err(|e| e.to_string())?;
    let _ = ENV_KEYS;
    Ok((env, algo))
}

/// The budget a spec asks for, checked.
pub fn resolve_budget(spec: &TrainSpec) -> Result<u64, String> {
    match spec.episodes {
        None => Ok(default_episodes(spec.algo, spec.env)),
        Some(n) if (1..=MAX_EPISODES).contains(&n) => Ok(n),
        Some(n) => Err(format!("invalid episodes {n} (expected an integer in [1, {MAX_EPISODES}])")),
    }
}

/// Check a spec's overrides and budget without running anything (the
/// server refuses bad submissions with this).
pub fn validate_spec(spec: &TrainSpec) -> Result<(), TrainError> {
    resolve_budget(spec).map_err(TrainError::Config)?;
    resolve_configs(spec, &EnvConfig::preset(spec.env)).map_err(TrainError::Config)?;
    Ok(())
}

/// One of the three learners (a run holds exactly one, so the size
/// difference between the variants costs nothing).
#[allow(clippy::large_enum_variant)]
enum Learner {
    Ql(QlLearner),
    A2c(A2cLearner),
    Ppo(PpoLearner),
}

impl Learner {
    fn new(cfg: &AlgoConfig, env: &Environment, seed: u64, budget: u64) -> Self {
        match cfg.clone() {
            AlgoConfig::Ql(c) => Learner::Ql(QlLearner::new(c, env, seed, budget)),
            AlgoConfig::A2c(c) => Learner::A2c(A2cLearner::new(c, env, seed)),
            AlgoConfig::Ppo(c) => Learner::Ppo(PpoLearner::new(c, env, seed, budget)),
        }
    }

    fn restore(
        cfg: &AlgoConfig,
        env: &Environment,
        seed: u64,
        budget: u64,
        saved: serde_json::Value,
    ) -> Result<Self, String> {
        Ok(match cfg.clone() {
            AlgoConfig::Ql(c) => Learner::Ql(QlLearner::restore(c, env, seed, budget, saved)?),
            AlgoConfig::A2c(c) => Learner::A2c(A2cLearner::restore(c, env, seed, saved)?),
            AlgoConfig::Ppo(c) => Learner::Ppo(PpoLearner::restore(c, env, seed, budget, saved)?),
        })
    }

    fn step(&mut self, finished: &mut Vec<f64>) {
        match self {
            Learner::Ql(l) => l.step(finished),
            Learner::A2c(l) => l.step(finished),
            Learner::Ppo(l) => l.step(finished),
        }
    }

    /// Whether a checkpoint can be taken now (PPO: between updates).
    fn at_boundary(&self) -> bool {
        match self {
            Learner::Ppo(l) => l.at_boundary(),
            _ => true,
        }
    }

    fn agent(&self) -> Agent {
        match self {
            Learner::Ql(l) => l.agent(),
            Learner::A2c(l) => l.agent(),
            Learner::Ppo(l) => l.agent(),
        }
    }

    fn save(&self) -> serde_json::Value {
        match self {
            Learner::Ql(l) => l.save(),
            Learner::A2c(l) => l.save(),
            Learner::Ppo(l) => l.save(),
        }
    }
}

/// The best agent so far (SPEC §5): the snapshot at the highest curve score.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Best {
    score: f64,
    episode: u64,
    agent: Agent,
}

/// The run's bookkeeping: moving average, thresholds, best agent.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Tracker {
    window: VecDeque<f64>,
    episodes_done: u64,
    next_curve: u64,
    next_checkpoint: u64,
    last_point: u64,
    best: Option<Best>,
}

impl Tracker {
    fn push(&mut self, score: f64) {
        if self.window.len() == CURVE_WINDOW {
            self.window.pop_front();
        }
        self.window.push_back(score);
        self.episodes_done += 1;
    }

    /// Mean of the window, summed in order so it is reproducible.
    fn score(&self) -> f64 {
        self.window.iter().sum::<f64>() / self.window.len() as f64
    }
}

const CHECKPOINT_FORMAT: &str = "rlflow-checkpoint";
const CHECKPOINT_VERSION: u32 = 1;

/// What a checkpoint holds: the spec it belongs to, the bookkeeping and the
/// learner's complete state (weights, optimiser moments, normaliser, RNG
/// states, counters, the agents' state).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct CheckpointDoc {
    format: String,
    version: u32,
    spec: TrainSpec,
    budget: u64,
    tracker: Tracker,
    learner: serde_json::Value,
}

/// Train `spec` in `env` (the preset environment for `spec.env`, its flow
/// loaded), pushing the learning curve and checkpoints into `sink`, and
/// evaluate the best agent deterministically (TURB: on the test split).
///
/// With `resume`, the run continues from that checkpoint of the same spec,
/// bit-identically to a run that was never interrupted.
pub fn train<S: TrainSink>(
    spec: &TrainSpec,
    env: &Environment,
    resume: Option<&Checkpoint>,
    opts: &TrainOptions,
    sink: &mut S,
) -> Result<TrainOutcome, TrainError<S::Error>>
where
    S::Error: fmt::Debug + fmt::Display,
{
    if env.config.name != spec.env {
        return Err(TrainError::Config(format!("spec is for {} but the environment is {}", spec.env, env.config.name)));
    }
    if opts.curve_every == 0 || opts.checkpoint_every == 0 {
        return Err(TrainError::Config("curve_every and checkpoint_every must be ≥ 1".into()));
    }
    let budget = resolve_budget(spec).map_err(TrainError::Config)?;
    let (env_cfg, algo_cfg) = resolve_configs(spec, &env.config).map_err(TrainError::Config)?;
    let train_env = Environment { config: env_cfg.clone(), flow: env.flow.clone() };

    let (mut learner, mut tracker) = match resume {
        None => (
            Learner::new(&algo_cfg, &train_env, spec.seed, budget),
            Tracker {
                window: VecDeque::with_capacity(CURVE_WINDOW),
                episodes_done: 0,
                next_curve: opts.curve_every,
                next_checkpoint: opts.checkpoint_every,
                last_point: 0,
                best: None,
            },
        ),
        Some(ck) => {
            let doc: CheckpointDoc =
                serde_json::from_slice(&ck.bytes).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
            if doc.format != CHECKPOINT_FORMAT || doc.version != CHECKPOINT_VERSION {
                return Err(TrainError::Checkpoint(format!(
                    "{:?} version {} (expected {CHECKPOINT_FORMAT:?} version {CHECKPOINT_VERSION})",
                    doc.format, doc.version
                )));
            }
            if doc.spec.algo != spec.algo
                || doc.spec.env != spec.env
                || doc.spec.seed != spec.seed
                || doc.spec.overrides != spec.overrides
                || doc.budget != budget
            {
                return Err(TrainError::Checkpoint("it belongs to another spec".into()));
            }
            if doc.tracker.episodes_done != ck.episodes_done {
                return Err(TrainError::Checkpoint("episode count does not match its contents".into()));
            }
            let l = Learner::restore(&algo_cfg, &train_env, spec.seed, budget, doc.learner)
                .map_err(TrainError::Checkpoint)?;
            (l, doc.tracker)
        }
    };

    let full_window = (CURVE_WINDOW as u64).min(budget) as usize;
    let mut finished = Vec::new();
    let mut stopped = false;
    while tracker.episodes_done < budget && !stopped {
        finished.clear();
        learner.step(&mut finished);
        for &s in &finished {
            tracker.push(s);
        }
        if tracker.episodes_done >= tracker.next_curve
            || (tracker.episodes_done >= budget && tracker.last_point < tracker.episodes_done)
        {
            let point = CurvePoint { episode: tracker.episodes_done, score: tracker.score() };
            // Early points average fewer than 1000 episodes: too noisy to crown
            // a best agent on, so only a full window counts.
            if tracker.window.len() >= full_window && tracker.best.as_ref().is_none_or(|b| point.score > b.score) {
                tracker.best = Some(Best { score: point.score, episode: point.episode, agent: learner.agent() });
            }
            tracker.next_curve = (tracker.episodes_done / opts.curve_every + 1) * opts.curve_every;
            tracker.last_point = tracker.episodes_done;
            if !sink.curve_point(point).map_err(TrainError::Sink)? {
                stopped = true;
                break;
            }
        }
        if learner.at_boundary() && tracker.episodes_done >= tracker.next_checkpoint && tracker.episodes_done < budget {
            tracker.next_checkpoint = (tracker.episodes_done / opts.checkpoint_every + 1) * opts.checkpoint_every;
            let doc = CheckpointDoc {
                format: CHECKPOINT_FORMAT.into(),
                version: CHECKPOINT_VERSION,
                spec: spec.clone(),
                budget,
                tracker: tracker.clone(),
                learner: learner.save(),
            };
            let bytes = serde_json::to_vec(&doc).expect("serialising a checkpoint");
            let ck = Checkpoint { episodes_done: tracker.episodes_done, bytes };
            if !sink.checkpoint(ck).map_err(TrainError::Sink)? {
                stopped = true;
            }
        }
    }

    let best = tracker.best.clone().unwrap_or_else(|| Best {
        score: if tracker.window.is_empty() { f64::NAN } else { tracker.score() },
        episode: tracker.episodes_done,
        agent: learner.agent(),
    });
    let model = Model::new(spec.algo, env_cfg.clone(), spec.seed, best.episode, best.agent);
    let (eval_mean, eval_ci95, eval_episodes) = if stopped || opts.eval_episodes == 0 {
        // A stopped run is being cancelled or preempted: answer at once.
        (f64::NAN, f64::NAN, 0)
    } else {
        let mut test_cfg = env_cfg;
        test_cfg.set_split(Split::Test);
        let test_env = Environment { config: test_cfg, flow: env.flow.clone() };
        let policy = model.policy();
        let r = evaluate(
            &test_env,
            policy.as_ref(),
            &EvalConfig { episodes: opts.eval_episodes, seed: spec.seed, ..EvalConfig::default() },
        );
        (r.mean, r.ci95, r.episodes)
    };
    Ok(TrainOutcome {
        episodes: tracker.episodes_done,
        stopped,
        best_episode: best.episode,
        best_curve_score: best.score,
        eval_mean,
        eval_ci95,
        eval_episodes,
        model: model.to_bytes(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvConfig;

    fn tgv() -> Environment {
        Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap()
    }

    fn spec(algo: Algo, episodes: u64, overrides: &[(&str, &str)]) -> TrainSpec {
        TrainSpec {
            algo,
            env: EnvName::Tgv,
            seed: 3,
            episodes: Some(episodes),
            overrides: overrides.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
        }
    }

    /// Small, fast variants of each learner for the bookkeeping tests.
    fn small(algo: Algo) -> TrainSpec {
        match algo {
            Algo::Ppo => spec(algo, 240, &[("n_envs", "8"), ("norm_samples", "2000")]),
            Algo::A2c => spec(algo, 120, &[("n_envs", "4"), ("norm_samples", "2000")]),
            Algo::Ql => spec(algo, 120, &[("n_envs", "3"), ("norm_samples", "2000")]),
        }
    }

    fn opts() -> TrainOptions {
        TrainOptions { curve_every: 20, checkpoint_every: 50, eval_episodes: 64 }
    }

    #[test]
    fn a_resumed_run_continues_bit_identically() {
        let env = tgv();
        for algo in Algo::ALL {
            let spec = small(algo);
            let mut full = VecSink::default();
            let whole = train(&spec, &env, None, &opts(), &mut full).unwrap();
            assert!(full.checkpoints.len() >= 2, "{algo}: {} checkpoints", full.checkpoints.len());
            let ck = &full.checkpoints[1];
            let mut rest = VecSink::default();
            let resumed = train(&spec, &env, Some(ck), &opts(), &mut rest).unwrap();
            let tail: Vec<CurvePoint> = full.points.iter().copied().filter(|p| p.episode > ck.episodes_done).collect();
            assert!(!tail.is_empty());
            assert_eq!(rest.points, tail, "{algo}: curve after resume differs");
            assert_eq!(resumed, whole, "{algo}: outcome after resume differs");
            assert_eq!(rest.checkpoints, full.checkpoints[2..].to_vec());
        }
    }

    #[test]
    fn curve_points_are_moving_averages_with_increasing_episodes() {
        let env = tgv();
        let mut sink = VecSink::default();
        let out = train(&small(Algo::Ql), &env, None, &opts(), &mut sink).unwrap();
        assert!(sink.points.windows(2).all(|w| w[0].episode < w[1].episode));
        assert_eq!(sink.points.last().unwrap().episode, out.episodes);
        assert!(out.episodes >= 120 && sink.points.iter().all(|p| p.score.is_finite()));
        assert!(out.eval_ci95 > 0.0 && out.eval_episodes == 64);
        let model = Model::from_bytes(&out.model).unwrap();
        assert_eq!((model.algo, model.episode), (Algo::Ql, out.best_episode));
    }

    #[test]
    fn a_sink_that_says_stop_stops_the_run() {
        struct StopAfter(usize);
        impl TrainSink for StopAfter {
            type Error = String;
            fn curve_point(&mut self, _: CurvePoint) -> Result<bool, String> {
                self.0 -= 1;
                Ok(self.0 > 0)
            }
            fn checkpoint(&mut self, _: Checkpoint) -> Result<bool, String> {
                Ok(true)
            }
        }
        let out = train(&small(Algo::Ppo), &tgv(), None, &opts(), &mut StopAfter(3)).unwrap();
        assert!(out.stopped && out.episodes < 240 && out.eval_episodes == 0);
        struct Fails;
        impl TrainSink for Fails {
            type Error = String;
            fn curve_point(&mut self, _: CurvePoint) -> Result<bool, String> {
                Err("network down".into())
            }
            fn checkpoint(&mut self, _: Checkpoint) -> Result<bool, String> {
                Ok(true)
            }
        }
        let e = train(&small(Algo::Ql), &tgv(), None, &opts(), &mut Fails).unwrap_err();
        assert_eq!(e.to_string(), "sink failed: network down");
    }

    #[test]
    fn results_do_not_depend_on_the_number_of_threads() {
        let env = tgv();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut sink = VecSink::default();
                let out = train(&small(Algo::Ppo), &env, None, &opts(), &mut sink).unwrap();
                (sink.points, out)
            })
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn checkpoints_of_another_spec_are_refused() {
        let env = tgv();
        let mut sink = VecSink::default();
        train(&small(Algo::Ql), &env, None, &opts(), &mut sink).unwrap();
        let mut other = small(Algo::Ql);
        other.seed = 4;
        let e = train(&other, &env, Some(&sink.checkpoints[0]), &opts(), &mut VecSink::default()).unwrap_err();
        assert!(matches!(e, TrainError::Checkpoint(_)), "{e}");
        let damaged = Checkpoint { episodes_done: 50, bytes: b"{not json".to_vec() };
        let e = train(&small(Algo::Ql), &env, Some(&damaged), &opts(), &mut VecSink::default()).unwrap_err();
        assert!(matches!(e, TrainError::Checkpoint(_)), "{e}");
    }

    #[test]
    fn bad_specs_are_refused_with_what_is_allowed() {
        let check = |s: TrainSpec, want: &[&str]| {
            let e = validate_spec(&s).unwrap_err().to_string();
            for w in want {
                assert!(e.contains(w), "{e:?} should mention {w:?}");
            }
        };
        check(spec(Algo::Ppo, 10, &[("clipp", "0.2")]), &["\"clipp\"", "clip", "gae_lambda", "decision_interval"]);
        check(spec(Algo::Ppo, 10, &[("clip", "-1")]), &["\"-1\"", "clip", "expected"]);
        check(spec(Algo::Ppo, 10, &[("gamma", "1.5")]), &["\"1.5\"", "[0, 1]"]);
        check(spec(Algo::Ql, 10, &[("v", "fast")]), &["\"fast\"", "v"]);
        check(spec(Algo::A2c, 10, &[("split", "test")]), &["split"]);
        check(spec(Algo::Ppo, 0, &[]), &["0", "expected"]);
        check(spec(Algo::Ppo, 10, &[("minibatches", "2000")]), &["minibatches", "2000"]);
        validate_spec(&spec(Algo::Ppo, 10, &[("clip", "0.2"), ("decision_interval", "0.5"), ("head", "natural")]))
            .unwrap();
        let mut s = spec(Algo::Ppo, 10, &[]);
        s.episodes = None;
        validate_spec(&s).unwrap();
    }

    #[test]
    fn presets_hold_the_papers_numbers() {
        use crate::algo::AlgoConfig;
        for env in EnvName::ALL {
            let AlgoConfig::Ppo(p) = AlgoConfig::preset(Algo::Ppo, env) else { unreachable!() };
            assert_eq!((p.actor_lr, p.critic_lr, p.gamma, p.gae_lambda), (1e-4, 1e-3, 0.99, 1.0));
            assert_eq!((p.minibatches, p.epochs, p.clip, p.ent_coef, p.target_kl), (5, 4, 0.1, 0.0, 0.02));
            assert!(p.anneal_lr && p.norm_adv);
            let (n, t) = if env == EnvName::Tgv {
                (100, 10)
            } else if env == EnvName::Abc {
                (10, 10)
            } else {
                (10, 100)
            };
            assert_eq!((p.n_envs, p.rollout), (n, t));
            let AlgoConfig::A2c(a) = AlgoConfig::preset(Algo::A2c, env) else { unreachable!() };
            assert_eq!((a.actor_lr, a.critic_lr, a.gamma), (1e-6, 1e-4, if env == EnvName::Tgv { 0.95 } else { 0.99 }));
            let AlgoConfig::Ql(q) = AlgoConfig::preset(Algo::Ql, env) else { unreachable!() };
            assert_eq!((q.lr, q.epsilon, q.q_init), (0.8, 0.1, 20.0));
            assert!(q.anneal && q.gamma == if env == EnvName::Turb { 0.99 } else { 0.95 });
        }
    }

    #[test]
    fn a_short_ppo_run_on_tgv_beats_naive() {
        let env = tgv();
        let s = TrainSpec { algo: Algo::Ppo, env: EnvName::Tgv, seed: 1, episodes: Some(3000), overrides: vec![] };
        let o = TrainOptions { curve_every: 100, checkpoint_every: u64::MAX, eval_episodes: 500 };
        let out = train(&s, &env, None, &o, &mut VecSink::default()).unwrap();
        let naive = evaluate(&env, &crate::policy::Naive, &EvalConfig { episodes: 500, seed: 1, batch: 64 });
        assert!(
            out.eval_mean > naive.mean + 0.15 && out.eval_mean - out.eval_ci95 > naive.mean + naive.ci95,
            "PPO {} ± {} vs naive {} ± {}",
            out.eval_mean,
            out.eval_ci95,
            naive.mean,
            naive.ci95
        );
    }
}
