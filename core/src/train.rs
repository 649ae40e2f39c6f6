//! The training API: the seam between the learners and whoever runs them.
//!
//! A caller (the CLI's `train`, a worker) resolves a [`TrainSpec`] into a
//! [`ResolvedSpec`] ([`crate::spec`]), hands [`train`] it, the environment's
//! flow and a [`TrainSink`], and gets back a [`TrainOutcome`]. Training pushes its learning curve and its
//! checkpoints into the sink as it goes (ripgrep's `Sink` pattern): the sink
//! returns `Ok(false)` to stop the run (cancellation), or says so through
//! [`TrainSink::stop_requested`], which the loop asks after every decision,
//! so a run stops within one decision (and at most one learner update)
//! whatever its episode length or curve period. A run resumed from any
//! checkpoint it emitted continues bit-identically.

use std::collections::VecDeque;
use std::fmt;

use crate::agent::Agent;
use crate::algo::Learner;
use crate::env::{Environment, Split};
use crate::eval::{evaluate_until, EvalConfig};
use crate::model::Model;
use crate::rng;
pub use crate::spec::{BestRule, ResolvedSpec, TrainOptions, TrainSpec, CURVE_WINDOW};

/// A point of the learning curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CurvePoint {
    /// Training episodes finished so far (strictly increasing along a run).
    pub episode: u64,
    /// Moving average of `Z/(vT)` over the last 1000 finished episodes (or all
    /// of them, before the first thousand).
    pub score: f64,
    /// With [`BestRule::EvalPeak`]: the deterministic training-split score of
    /// the rule's evaluation made at this point's episode count. Every
    /// evaluation rides on exactly one point: one is emitted for it when no
    /// curve point was due there, and when a point at that count had already
    /// gone out, the evaluation rides on the next one. `None`: no evaluation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval: Option<f64>,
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
    /// Asked after every decision of the learner: `true` stops the run there
    /// (cancellation, shutdown), without waiting for the next curve point.
    /// It must be cheap (an atomic load). Default: never.
    fn stop_requested(&self) -> bool {
        false
    }
    /// Told after every decision at which the learner is between updates
    /// (PPO: after an update; the others: every decision), with the
    /// episodes finished so far: a meter that times whole update cycles
    /// uses it. Default: nothing.
    fn boundary(&mut self, _episodes_done: u64) {}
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

/// What a finished (or stopped) run delivers.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOutcome {
    /// Training episodes actually run.
    pub episodes: u64,
    /// True when the sink stopped the run before its budget was spent.
    pub stopped: bool,
    /// Episode count at which the best agent was taken, and its score by
    /// the run's best-agent rule (curve peak: the moving average; eval peak:
    /// the deterministic training-split score; final: the last curve point).
    pub best_episode: u64,
    pub best_curve_score: f64,
    /// The rule that chose the best agent.
    pub best_rule: BestRule,
    /// Deterministic training-split scores of the policy during the run
    /// (only with [`BestRule::EvalPeak`]).
    pub eval_curve: Vec<CurvePoint>,
    /// With [`TrainOptions::compare_rules`]: the agent each best-agent rule
    /// the run could apply would have kept, and its deterministic score
    /// (TURB: on the test split) — the same run judged by every rule.
    pub rules: Vec<RuleScore>,
    /// The best agent's deterministic score (TURB: on the test split).
    pub eval_mean: f64,
    pub eval_ci95: f64,
    pub eval_episodes: usize,
    /// The best agent as a saved-model file (see the `model` module).
    pub model: Vec<u8>,
}

/// The agent one best-agent rule keeps, and how it scores.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RuleScore {
    pub rule: BestRule,
    pub episode: u64,
    pub eval_mean: f64,
    pub eval_ci95: f64,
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

/// A snapshot of the best agent so far.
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
    /// The agent at the peak of the learning curve (always tracked).
    best: Option<Best>,
    /// The agent with the best periodic deterministic score ([`BestRule::EvalPeak`]).
    #[serde(default)]
    best_eval: Option<Best>,
    /// Next episode count at which [`BestRule::EvalPeak`] evaluates.
    #[serde(default)]
    next_eval: u64,
    #[serde(default)]
    eval_curve: Vec<CurvePoint>,
    /// An evaluation not yet carried by a curve point.
    #[serde(default)]
    pending_eval: Option<f64>,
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

/// Keep `(score, episode, agent)` in `slot` if it beats what is there.
fn offer(slot: &mut Option<Best>, score: f64, episode: u64, agent: impl FnOnce() -> Agent) {
    if slot.as_ref().is_none_or(|b| score > b.score) {
        *slot = Some(Best { score, episode, agent: agent() });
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

/// The deterministic score of `agent` on `episodes` training-split episodes
/// of `env`, always from the same starts (drawn from `seed`), so that two
/// agents of a run are compared on the same episodes. `None`: `stop` said stop.
fn train_split_score(
    env: &Environment,
    agent: &Agent,
    episodes: usize,
    seed: u64,
    stop: &dyn Fn() -> bool,
) -> Option<f64> {
    let policy = agent.policy(env.config.dim());
    let cfg = EvalConfig { episodes, seed: rng::mix64(seed ^ rng::purpose::BEST_AGENT), ..EvalConfig::default() };
    evaluate_until(env, policy.as_ref(), &cfg, stop).map(|r| r.mean)
}

/// What [`train`] returns for a run reporting into `S`.
pub type TrainResult<S> = Result<TrainOutcome, TrainError<<S as TrainSink>::Error>>;

/// One run of [`train_lockstep`]: what [`train`] takes.
pub struct LockstepRun<'a, S> {
    pub spec: &'a ResolvedSpec,
    /// Only its flow is used (as in [`train`]); one `Environment` cloned
    /// for every run shares one TURB record.
    pub env: &'a Environment,
    pub resume: Option<&'a Checkpoint>,
    pub opts: &'a TrainOptions,
    pub sink: &'a mut S,
}

/// [`train`] for several runs at once on this thread, their flows stepped
/// together ([`crate::lockstep`]): several seeds of one configuration fill
/// the vector units that one seed leaves idle. Each run's curve,
/// checkpoints and outcome are bit-identical to [`train`] of that run
/// alone (the stats say how many of their flow advances joined); runs of different environments or budgets may be mixed (those
/// whose flows cannot share a kernel are stepped apart).
pub fn train_lockstep<S: TrainSink>(runs: Vec<LockstepRun<'_, S>>) -> (Vec<TrainResult<S>>, crate::lockstep::Stats)
where
    S::Error: fmt::Debug + fmt::Display,
{
    type Job<'j, T> = Box<dyn FnOnce() -> T + 'j>;
    let jobs: Vec<Job<'_, TrainResult<S>>> = runs
        .into_iter()
        .map(|r| Box::new(move || train(r.spec, r.env, r.resume, r.opts, r.sink)) as Job<'_, _>)
        .collect();
    crate::lockstep::run_with_stats(jobs)
}

/// Train `spec` in the flow of `env` (whose config must be `spec`'s
/// environment; only its flow is used), pushing the learning curve and
/// checkpoints into `sink`, and evaluate the best agent deterministically
/// (TURB: on the test split).
///
/// With `resume`, the run continues from that checkpoint of the same spec,
/// bit-identically to a run that was never interrupted.
pub fn train<S: TrainSink>(
    spec: &ResolvedSpec,
    env: &Environment,
    resume: Option<&Checkpoint>,
    opts: &TrainOptions,
    sink: &mut S,
) -> Result<TrainOutcome, TrainError<S::Error>>
where
    S::Error: fmt::Debug + fmt::Display,
{
    if env.config.name != spec.spec.env {
        return Err(TrainError::Config(format!(
            "spec is for {} but the environment is {}",
            spec.spec.env, env.config.name
        )));
    }
    opts.validate().map_err(|e| TrainError::Config(e.to_string()))?;
    let budget = spec.budget;
    let seed = spec.spec.seed;
    let train_env = Environment { config: spec.env.clone(), flow: env.flow.clone() };

    let (mut learner, mut tracker): (Box<dyn Learner>, Tracker) = match resume {
        None => (
            spec.algo.learner(&train_env, seed, budget),
            Tracker {
                window: VecDeque::with_capacity(CURVE_WINDOW),
                episodes_done: 0,
                next_curve: opts.curve_every,
                next_checkpoint: opts.checkpoint_every,
                last_point: 0,
                best: None,
                best_eval: None,
                next_eval: match spec.best {
                    BestRule::EvalPeak { every, .. } => every,
                    _ => 0,
                },
                eval_curve: Vec::new(),
                pending_eval: None,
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
            if doc.spec != spec.spec || doc.budget != budget {
                return Err(TrainError::Checkpoint("it belongs to another spec".into()));
            }
            if doc.tracker.episodes_done != ck.episodes_done {
                return Err(TrainError::Checkpoint("episode count does not match its contents".into()));
            }
            let l = spec.algo.restore_learner(&train_env, seed, budget, doc.learner).map_err(TrainError::Checkpoint)?;
            (l, doc.tracker)
        }
    };

    let full_window = (CURVE_WINDOW as u64).min(budget) as usize;
    let mut finished = Vec::new();
    let mut stopped = false;
    while tracker.episodes_done < budget && !stopped {
        if sink.stop_requested() {
            stopped = true;
            break;
        }
        finished.clear();
        learner.step(&mut finished);
        for &s in &finished {
            tracker.push(s);
        }
        if learner.at_boundary() {
            sink.boundary(tracker.episodes_done);
        }
        if let BestRule::EvalPeak { every, episodes } = spec.best {
            // Evaluated where the learner can hand over a consistent agent
            // (PPO: between updates), at the first boundary past each period;
            // and the last agent, when the budget did not end on a period.
            let end = tracker.episodes_done >= budget
                && tracker.eval_curve.last().is_none_or(|p| p.episode < tracker.episodes_done);
            if (learner.at_boundary() && tracker.episodes_done >= tracker.next_eval) || end {
                let episode = tracker.episodes_done;
                let agent = learner.agent();
                // A cancel or shutdown during the evaluation stops the run at
                // once; the evaluation is redone by whoever resumes it.
                let Some(score) = train_split_score(&train_env, &agent, episodes, seed, &|| sink.stop_requested())
                else {
                    stopped = true;
                    break;
                };
                tracker.eval_curve.push(CurvePoint { episode, score, eval: None });
                tracker.pending_eval = Some(score);
                offer(&mut tracker.best_eval, score, episode, || agent);
                tracker.next_eval = (episode / every + 1) * every;
            }
        }
        let due = tracker.episodes_done >= tracker.next_curve
            || (tracker.episodes_done >= budget && tracker.last_point < tracker.episodes_done);
        // An evaluation gets a point of its own, so that it reaches the sink
        // at its episode count (a sweep's rung is decided on it).
        if due || (tracker.pending_eval.is_some() && tracker.last_point < tracker.episodes_done) {
            let point = CurvePoint {
                episode: tracker.episodes_done,
                score: tracker.score(),
                eval: tracker.pending_eval.take(),
            };
            if due {
                // Early points average fewer than 1000 episodes: too noisy to
                // crown a best agent on, so only a full window counts. Only
                // the periodic points are candidates, so that the curve-peak
                // agent does not depend on the best-agent rule.
                if tracker.window.len() >= full_window {
                    offer(&mut tracker.best, point.score, point.episode, || learner.agent());
                }
                tracker.next_curve = (tracker.episodes_done / opts.curve_every + 1) * opts.curve_every;
            }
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
                spec: spec.spec.clone(),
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

    let last_score = if tracker.window.is_empty() { f64::NAN } else { tracker.score() };
    let last = Best { score: last_score, episode: tracker.episodes_done, agent: learner.agent() };
    // The candidate of every rule this run tracked; a rule without one (no
    // full curve window yet) falls back to the last agent.
    let mut candidates = vec![(BestRule::CurvePeak, tracker.best.clone().unwrap_or_else(|| last.clone()))];
    if let BestRule::EvalPeak { .. } = spec.best {
        candidates.push((spec.best, tracker.best_eval.clone().unwrap_or_else(|| last.clone())));
    }
    candidates.push((BestRule::Final, last));
    let best =
        candidates.iter().find(|(r, _)| *r == spec.best).map(|(_, b)| b.clone()).expect("the spec's rule is tracked");
    let model = Model::new(spec.spec.algo, spec.env.clone(), seed, best.episode, best.agent.clone());

    let mut test_cfg = spec.env.clone();
    test_cfg.set_split(Split::Test);
    let test_env = Environment { config: test_cfg, flow: env.flow.clone() };
    // The final evaluations look at the stop flag too: a cancel or a
    // shutdown during one stops the run as promptly as during training.
    let stop = || sink.stop_requested();
    let judge = |agent: &Agent| {
        let policy = agent.policy(spec.env.dim());
        let cfg = EvalConfig { episodes: opts.eval_episodes, seed, ..EvalConfig::default() };
        evaluate_until(&test_env, policy.as_ref(), &cfg, &stop)
    };
    let (mut eval_mean, mut eval_ci95, mut eval_episodes) = (f64::NAN, f64::NAN, 0);
    if !stopped && opts.eval_episodes > 0 {
        match judge(&best.agent) {
            Some(r) => (eval_mean, eval_ci95, eval_episodes) = (r.mean, r.ci95, r.episodes),
            None => stopped = true,
        }
    }
    let mut rules = Vec::new();
    if opts.compare_rules && !stopped && opts.eval_episodes > 0 {
        for (rule, b) in &candidates {
            // Agents taken at the same episode are the same agent.
            let (mean, ci95) = if b.episode == best.episode {
                (eval_mean, eval_ci95)
            } else {
                match judge(&b.agent) {
                    Some(r) => (r.mean, r.ci95),
                    None => {
                        stopped = true;
                        break;
                    }
                }
            };
            rules.push(RuleScore { rule: *rule, episode: b.episode, eval_mean: mean, eval_ci95: ci95 });
        }
    }
    if stopped {
        // A stopped run is being cancelled or preempted: no score, no rules.
        (eval_mean, eval_ci95, eval_episodes) = (f64::NAN, f64::NAN, 0);
        rules.clear();
    }
    Ok(TrainOutcome {
        episodes: tracker.episodes_done,
        stopped,
        best_episode: best.episode,
        best_curve_score: best.score,
        best_rule: spec.best,
        eval_curve: tracker.eval_curve,
        rules,
        eval_mean,
        eval_ci95,
        eval_episodes,
        model: model.to_bytes(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::Algo;
    use crate::env::{EnvConfig, EnvName};

    fn tgv() -> Environment {
        Environment::analytic(EnvConfig::preset(EnvName::Tgv)).unwrap()
    }

    fn spec(algo: Algo, episodes: u64, overrides: &[(&str, &str)]) -> TrainSpec {
        TrainSpec::new(algo, EnvName::Tgv, 3, Some(episodes)).with_overrides(overrides.iter().copied()).unwrap()
    }

    /// Small, fast variants of each learner for the bookkeeping tests.
    fn small(algo: Algo) -> TrainSpec {
        match algo {
            Algo::Ppo | Algo::Gsurf => spec(algo, 240, &[("n_envs", "8"), ("norm_samples", "2000")]),
            Algo::A2c => spec(algo, 120, &[("n_envs", "4"), ("norm_samples", "2000")]),
            Algo::Ql => spec(algo, 120, &[("n_envs", "3"), ("norm_samples", "2000")]),
            Algo::Sac | Algo::Td3 => spec(
                algo,
                120,
                &[("n_envs", "4"), ("norm_samples", "2000"), ("warmup", "200"), ("batch", "32"), ("buffer", "1000")],
            ),
        }
    }

    fn opts() -> TrainOptions {
        TrainOptions { curve_every: 20, checkpoint_every: 50, eval_episodes: 64, compare_rules: false }
    }

    fn run<S: TrainSink>(
        s: &TrainSpec,
        resume: Option<&Checkpoint>,
        sink: &mut S,
    ) -> Result<TrainOutcome, TrainError<S::Error>>
    where
        S::Error: fmt::Debug + fmt::Display,
    {
        train(&s.resolve().unwrap(), &tgv(), resume, &opts(), sink)
    }

    #[test]
    fn a_resumed_run_continues_bit_identically() {
        let eval_peak = BestRule::EvalPeak { every: 40, episodes: 16 };
        for (algo, best) in Algo::ALL.iter().map(|&a| (a, None)).chain([(Algo::Ppo, Some(eval_peak))]) {
            let spec = TrainSpec { best, ..small(algo) };
            let mut full = VecSink::default();
            let whole = run(&spec, None, &mut full).unwrap();
            assert!(full.checkpoints.len() >= 2, "{algo}: {} checkpoints", full.checkpoints.len());
            let ck = &full.checkpoints[1];
            let mut rest = VecSink::default();
            let resumed = run(&spec, Some(ck), &mut rest).unwrap();
            let tail: Vec<CurvePoint> = full.points.iter().copied().filter(|p| p.episode > ck.episodes_done).collect();
            assert!(!tail.is_empty());
            assert_eq!(rest.points, tail, "{algo}: curve after resume differs");
            assert_eq!(resumed, whole, "{algo}: outcome after resume differs");
            assert_eq!(rest.checkpoints, full.checkpoints[2..].to_vec());
        }
    }

    /// TGV, ABC and TURB over a small synthetic record (episodes of 40
    /// decisions, so that the record covers them), with the overrides a
    /// spec needs to match; and the record's directory.
    type Overrides = Vec<(&'static str, &'static str)>;

    fn three_envs() -> (Vec<(Environment, Overrides)>, std::path::PathBuf) {
        use crate::env::StartTimes;
        let dir = std::env::temp_dir().join(format!("rlflow-lockstep-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = dir.join("synthetic.rlfturb");
        crate::flow::turb::write_synthetic(&path, 32, 81, 5).unwrap();
        let flow = crate::flow::turb::TurbFlow::open(&path).unwrap();
        let mut turb = EnvConfig::preset(EnvName::Turb);
        turb.decisions = 40;
        turb.start = StartTimes { first: 0.0, last: 0.3, step: 0.01 };
        let short = vec![("decisions", "40")];
        let envs = vec![
            (tgv(), vec![]),
            (Environment::analytic(EnvConfig::preset(EnvName::Abc)).unwrap(), short.clone()),
            (Environment::turb(turb, flow).unwrap(), short),
        ];
        (envs, dir)
    }

    #[test]
    fn seeds_in_lockstep_equal_seeds_alone() {
        // Every learner in every environment, three seeds at once (A2C also
        // with the paper's one agent, QL with an eval-peak rule), one of
        // them resumed from a checkpoint, and a run of another learner
        // beside them: each run's curve, checkpoints and outcome are those
        // of the run alone.
        let eval_peak = BestRule::EvalPeak { every: 40, episodes: 16 };
        let (envs, dir) = three_envs();
        for (env, extra) in &envs {
            let name = env.config.name;
            let with = |s: TrainSpec| TrainSpec { env: name, ..s }.with_overrides(extra.iter().copied()).unwrap();
            let mut cases: Vec<TrainSpec> = Algo::ALL.iter().map(|&a| with(small(a))).collect();
            cases.push(with(spec(Algo::A2c, 120, &[("norm_samples", "2000")])));
            cases.push(with(TrainSpec { best: Some(eval_peak), ..spec(Algo::Ql, 120, &[("norm_samples", "2000")]) }));
            for base in cases {
                let specs: Vec<TrainSpec> = [3, 4, 9].iter().map(|&seed| TrainSpec { seed, ..base.clone() }).collect();
                let other = with(small(if base.algo == Algo::Ppo { Algo::Ql } else { Algo::Ppo }));
                let resolved: Vec<ResolvedSpec> = specs.iter().chain([&other]).map(|s| s.resolve().unwrap()).collect();
                let alone: Vec<(TrainOutcome, VecSink)> = resolved
                    .iter()
                    .map(|r| {
                        let mut sink = VecSink::default();
                        (train(r, env, None, &opts(), &mut sink).unwrap(), sink)
                    })
                    .collect();
                // The second seed resumes from its second checkpoint.
                let ck = alone[1].1.checkpoints[1].clone();
                let options = opts();
                let mut sinks: Vec<VecSink> = resolved.iter().map(|_| VecSink::default()).collect();
                let runs = resolved
                    .iter()
                    .zip(sinks.iter_mut())
                    .enumerate()
                    .map(|(i, (spec, sink))| LockstepRun {
                        spec,
                        env,
                        resume: (i == 1).then_some(&ck),
                        opts: &options,
                        sink,
                    })
                    .collect();
                let (together, stats) = train_lockstep(runs);
                // The three seeds' flows were stepped together (the fourth
                // run's apart): at least half the advances shared a call.
                assert!(2 * stats.kernel_calls <= stats.advances, "{} {name}: {stats:?}", base.algo);
                for (i, ((out, sink), (alone_out, alone_sink))) in
                    together.into_iter().zip(&sinks).zip(&alone).enumerate()
                {
                    let what = format!("{} {name} seed {} (run {i})", resolved[i].spec.algo, resolved[i].spec.seed);
                    assert_eq!(&out.unwrap(), alone_out, "{what}: outcome");
                    let (points, checkpoints) = if i == 1 {
                        let tail = alone_sink.points.iter().copied().filter(|p| p.episode > ck.episodes_done).collect();
                        (tail, alone_sink.checkpoints[2..].to_vec())
                    } else {
                        (alone_sink.points.clone(), alone_sink.checkpoints.clone())
                    };
                    assert_eq!(sink.points, points, "{what}: curve");
                    assert_eq!(sink.checkpoints, checkpoints, "{what}: checkpoints");
                }
            }
        }
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn curve_points_are_moving_averages_with_increasing_episodes() {
        let mut sink = VecSink::default();
        let out = run(&small(Algo::Ql), None, &mut sink).unwrap();
        assert!(sink.points.windows(2).all(|w| w[0].episode < w[1].episode));
        assert_eq!(sink.points.last().unwrap().episode, out.episodes);
        assert!(out.episodes >= 120 && sink.points.iter().all(|p| p.score.is_finite()));
        assert!(out.eval_ci95 > 0.0 && out.eval_episodes == 64);
        let model = Model::from_bytes(&out.model).unwrap();
        assert_eq!((model.algo, model.episode), (Algo::Ql, out.best_episode));
        assert_eq!((out.best_rule, out.eval_curve.len()), (BestRule::CurvePeak, 0));
    }

    #[test]
    fn each_best_agent_rule_keeps_the_agent_it_names() {
        let base = small(Algo::Ppo);
        // Final: the last agent, at the last episode.
        let fin =
            run(&TrainSpec { best: Some(BestRule::Final), ..base.clone() }, None, &mut VecSink::default()).unwrap();
        assert_eq!((fin.best_rule, fin.best_episode), (BestRule::Final, fin.episodes));
        // Eval peak: one deterministic evaluation per period plus the last
        // agent, and the kept agent is the one with the best of those scores.
        let rule = BestRule::EvalPeak { every: 50, episodes: 24 };
        let ev = run(&TrainSpec { best: Some(rule), ..base.clone() }, None, &mut VecSink::default()).unwrap();
        assert!(ev.eval_curve.len() >= 4, "{:?}", ev.eval_curve);
        assert!(ev.eval_curve.windows(2).all(|w| w[0].episode < w[1].episode));
        assert_eq!(ev.eval_curve.last().unwrap().episode, ev.episodes);
        let top = ev.eval_curve.iter().copied().fold(None::<CurvePoint>, |b, p| match b {
            Some(b) if b.score >= p.score => Some(b),
            _ => Some(p),
        });
        let top = top.unwrap();
        assert_eq!((ev.best_episode, ev.best_curve_score), (top.episode, top.score));
        // Compared on the same run, each rule names its own agent, and the
        // spec's rule is the outcome's.
        let o = TrainOptions { compare_rules: true, ..opts() };
        let cmp = train(
            &TrainSpec { best: Some(rule), ..base.clone() }.resolve().unwrap(),
            &tgv(),
            None,
            &o,
            &mut VecSink::default(),
        )
        .unwrap();
        let rules: Vec<BestRule> = cmp.rules.iter().map(|r| r.rule).collect();
        assert_eq!(rules, vec![BestRule::CurvePeak, rule, BestRule::Final]);
        assert_eq!((cmp.rules[1].episode, cmp.rules[1].eval_mean), (cmp.best_episode, cmp.eval_mean));
        assert_eq!(cmp.rules[2].episode, cmp.episodes);
        assert!(cmp.rules.iter().all(|r| r.eval_mean.is_finite() && r.eval_ci95 > 0.0));
        assert!(ev.rules.is_empty());
        // Re-evaluating the kept agent on the same starts gives the same score.
        let model = Model::from_bytes(&ev.model).unwrap();
        let again = train_split_score(&tgv(), &model.agent, 24, base.seed, &|| false);
        assert_eq!(again, Some(top.score));
        // The learning itself does not depend on the rule: the same curve, with
        // one more point for each evaluation that fell between two of its
        // points, and every evaluation carried by exactly one point.
        let (mut a, mut b) = (VecSink::default(), VecSink::default());
        let cp = run(&base, None, &mut a).unwrap();
        let ep = run(&TrainSpec { best: Some(rule), ..base }, None, &mut b).unwrap();
        assert!(a.points.iter().all(|p| p.eval.is_none()));
        let periodic: Vec<CurvePoint> =
            b.points.iter().filter(|p| a.points.iter().any(|q| q.episode == p.episode)).copied().collect();
        assert_eq!(periodic.iter().map(|p| CurvePoint { eval: None, ..*p }).collect::<Vec<_>>(), a.points);
        assert!(b.points.iter().filter(|p| !periodic.contains(p)).all(|p| p.eval.is_some()));
        assert!(b.points.len() > a.points.len(), "no evaluation fell between two curve points");
        let carried: Vec<(u64, f64)> = b.points.iter().filter_map(|p| p.eval.map(|e| (p.episode, e))).collect();
        let made: Vec<(u64, f64)> = ep.eval_curve.iter().map(|p| (p.episode, p.score)).collect();
        assert_eq!(carried.len(), made.len(), "{carried:?} {made:?}");
        for (c, m) in carried.iter().zip(&made) {
            assert!(c.1 == m.1 && c.0 >= m.0, "evaluation {m:?} carried as {c:?}");
        }
        assert!(b.points.windows(2).all(|w| w[0].episode < w[1].episode));
        // And the curve-peak agent is the same whichever rule the run keeps.
        assert_eq!(cp.best_episode, cmp.rules[0].episode);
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
        let out = run(&small(Algo::Ppo), None, &mut StopAfter(3)).unwrap();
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
        let e = run(&small(Algo::Ql), None, &mut Fails).unwrap_err();
        assert_eq!(e.to_string(), "sink failed: network down");
    }

    #[test]
    fn a_stop_request_stops_the_run_inside_an_episode() {
        // Episodes of 10⁵ decisions and a curve point only at the end of the
        // budget: no episode ends and no point is due, yet the run stops.
        struct AskAfter(std::cell::Cell<u32>);
        impl TrainSink for AskAfter {
            type Error = String;
            fn curve_point(&mut self, _: CurvePoint) -> Result<bool, String> {
                Err("no point is due".into())
            }
            fn checkpoint(&mut self, _: Checkpoint) -> Result<bool, String> {
                Err("no checkpoint is due".into())
            }
            fn stop_requested(&self) -> bool {
                let n = self.0.get();
                self.0.set(n.saturating_sub(1));
                n == 0
            }
        }
        for algo in Algo::ALL {
            let s = TrainSpec { episodes: Some(1000), ..small(algo) };
            let s = s.with_overrides([("decisions", "100000")]).unwrap();
            let opts = TrainOptions { curve_every: 1000, checkpoint_every: 1000, ..opts() };
            let asks = AskAfter(std::cell::Cell::new(25));
            let mut sink = asks;
            let out = train(&s.resolve().unwrap(), &tgv(), None, &opts, &mut sink).unwrap();
            assert!(out.stopped && out.episodes == 0 && out.eval_episodes == 0, "{algo}: {out:?}");
            assert_eq!(sink.0.get(), 0, "{algo}: asked after each of the 25 decisions");
        }
    }

    /// A sink that asks to stop once `after` curve points have gone out
    /// (with the budget's last point, the run is in its final evaluation),
    /// or from the update boundary at which `boundary_at` episodes are done:
    /// the loop asks nothing between that boundary and the periodic
    /// evaluation it starts, so the first question is the evaluation's.
    struct StopWhen {
        points: usize,
        after: usize,
        boundary_at: Option<u64>,
        past_boundary: bool,
        asked_while_stopping: std::cell::Cell<u32>,
    }
    impl StopWhen {
        fn new(after: usize, boundary_at: Option<u64>) -> Self {
            Self { points: 0, after, boundary_at, past_boundary: false, asked_while_stopping: Default::default() }
        }
    }
    impl TrainSink for StopWhen {
        type Error = String;
        fn curve_point(&mut self, _: CurvePoint) -> Result<bool, String> {
            self.points += 1;
            Ok(true)
        }
        fn checkpoint(&mut self, _: Checkpoint) -> Result<bool, String> {
            Ok(true)
        }
        fn boundary(&mut self, episodes_done: u64) {
            self.past_boundary |= self.boundary_at.is_some_and(|b| episodes_done >= b);
        }
        fn stop_requested(&self) -> bool {
            let stop = self.points >= self.after || self.past_boundary;
            if stop {
                self.asked_while_stopping.set(self.asked_while_stopping.get() + 1);
            }
            stop
        }
    }

    #[test]
    fn a_stop_request_during_an_evaluation_stops_it() {
        use std::time::{Duration, Instant};
        // The final evaluation: 10⁶ episodes (minutes) after 240 of training;
        // the stop comes with the budget's one curve point.
        let opts = TrainOptions { curve_every: 1000, eval_episodes: 1_000_000, ..opts() };
        let mut sink = StopWhen::new(1, None);
        let t = Instant::now();
        let out = train(&small(Algo::Ppo).resolve().unwrap(), &tgv(), None, &opts, &mut sink).unwrap();
        assert!(out.stopped && out.episodes == 240 && out.eval_episodes == 0, "{out:?}");
        assert!(out.eval_mean.is_nan() && out.rules.is_empty());
        assert!(sink.asked_while_stopping.get() >= 1, "the evaluation asked");
        assert!(t.elapsed() < Duration::from_secs(30), "stopped in {:?}", t.elapsed());
        // An eval_peak evaluation of 10⁵ episodes (seconds), the first after
        // 60 episodes of training: the stop is asked first inside it (no
        // clock involved), and the run ends there, before its first point.
        let spec = TrainSpec { best: Some(BestRule::EvalPeak { every: 60, episodes: 100_000 }), ..small(Algo::Ppo) };
        let opts = TrainOptions { curve_every: 1000, eval_episodes: 64, ..opts };
        let mut sink = StopWhen::new(usize::MAX, Some(60));
        let out = train(&spec.resolve().unwrap(), &tgv(), None, &opts, &mut sink).unwrap();
        assert!(out.stopped && out.eval_curve.is_empty() && out.eval_episodes == 0, "{out:?}");
        assert!((60..240).contains(&out.episodes), "{out:?}");
        assert!(sink.asked_while_stopping.get() >= 1, "the evaluation asked");
    }

    #[test]
    fn results_do_not_depend_on_the_number_of_threads() {
        let go = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut sink = VecSink::default();
                let spec = TrainSpec { best: Some(BestRule::EvalPeak { every: 60, episodes: 40 }), ..small(Algo::Ppo) };
                let out = run(&spec, None, &mut sink).unwrap();
                (sink.points, out)
            })
        };
        assert_eq!(go(1), go(2));
    }

    #[test]
    fn checkpoints_of_another_spec_are_refused() {
        let mut sink = VecSink::default();
        run(&small(Algo::Ql), None, &mut sink).unwrap();
        let mut other = small(Algo::Ql);
        other.seed = 4;
        let e = run(&other, Some(&sink.checkpoints[0]), &mut VecSink::default()).unwrap_err();
        assert!(matches!(e, TrainError::Checkpoint(_)), "{e}");
        let rule = TrainSpec { best: Some(BestRule::Final), ..small(Algo::Ql) };
        let e = run(&rule, Some(&sink.checkpoints[0]), &mut VecSink::default()).unwrap_err();
        assert!(matches!(e, TrainError::Checkpoint(_)), "{e}");
        let damaged = Checkpoint { episodes_done: 50, bytes: b"{not json".to_vec() };
        let e = run(&small(Algo::Ql), Some(&damaged), &mut VecSink::default()).unwrap_err();
        assert!(matches!(e, TrainError::Checkpoint(_)), "{e}");
    }

    #[test]
    fn bad_options_are_refused() {
        let o = TrainOptions { curve_every: 0, ..opts() };
        let e = train(&small(Algo::Ql).resolve().unwrap(), &tgv(), None, &o, &mut VecSink::default()).unwrap_err();
        assert!(e.to_string().contains("curve_every"), "{e}");
    }

    #[test]
    fn presets_hold_the_papers_numbers() {
        use crate::algo::AlgoConfig;
        // Another environment borrows its learners' hyperparameters whole.
        for env in EnvName::ALL {
            for algo in [Algo::Ppo, Algo::A2c, Algo::Ql] {
                for budget in [1000, 30_000, 1_000_000] {
                    assert_eq!(
                        AlgoConfig::preset_for_budget(algo, env, budget),
                        AlgoConfig::preset_for_budget(algo, env.learners().env(), budget),
                        "{algo} {env} at {budget} episodes"
                    );
                }
            }
        }
        for env in EnvName::PAPER {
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
            assert!(q.gamma == if env == EnvName::Turb { 0.99 } else { 0.95 });
        }
    }

    #[test]
    fn a_short_ppo_run_on_tgv_beats_naive() {
        let env = tgv();
        let s = TrainSpec::new(Algo::Ppo, EnvName::Tgv, 1, Some(3000)).resolve().unwrap();
        let o = TrainOptions {
            curve_every: 100,
            checkpoint_every: crate::spec::MAX_EPISODES,
            eval_episodes: 500,
            ..TrainOptions::default()
        };
        let out = train(&s, &env, None, &o, &mut VecSink::default()).unwrap();
        let naive =
            crate::eval::evaluate(&env, &crate::policy::Naive, &EvalConfig { episodes: 500, seed: 1, batch: 64 });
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
