//! `train`: one training run (algorithm, environment, seed) in-process, no
//! server; or several seeds of it in lockstep (`--seeds`), each the run its
//! seed gives alone.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use rlflow_core::algo::Algo;
use rlflow_core::env::{EnvConfig, EnvName};
use rlflow_core::spec::{BestRule, Variant, DEFAULT_CURVE_EVERY, DEFAULT_EVAL_EPISODES, MAX_EPISODES};
use rlflow_core::train::{
    train_lockstep, Checkpoint, CurvePoint, LockstepRun, TrainOptions, TrainOutcome, TrainSink, TrainSpec,
};
use serde_json::json;

use crate::envs;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// ql, a2c, ppo, gsurf (surfing with a learnt τ*(G)), sac or td3.
    #[arg(value_parser = algo_name)]
    pub algo: Algo,
    /// The environment: TGV, ABC, TURB (the paper's) or another of `rlflow-cli flow list`.
    #[arg(value_parser = crate::args::env_name)]
    pub env: EnvName,
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = crate::args::seed)]
    pub seed: u64,
    /// Train these seeds together in one process, their flows stepped in
    /// lockstep (faster per seed; each seed's result is bit-identical to its
    /// run alone): a list like 0-9 or 0,3,5. Prints one result per seed
    /// (with --json, one document per line).
    #[arg(long, value_name = "LIST", conflicts_with = "seed", value_parser = crate::args::seed_list)]
    pub seeds: Option<crate::args::SeedList>,
    /// Training budget in episodes (default: the preset's budget for ALGO and ENV).
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub episodes: Option<usize>,
    /// Override a hyperparameter or an environment parameter (v, dt, decision_interval, decisions, observable).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = crate::args::key_value)]
    pub set: Vec<(String, String)>,
    /// Start from the paper's hyperparameters or the authors' released code's
    /// (defined for ql in every env, a2c TURB and ppo TURB).
    #[arg(long, default_value = "paper", value_parser = crate::args::variant)]
    pub variant: Variant,
    /// Which agent is the result: curve_peak (the peak of the 1000-episode
    /// moving average), eval_peak[:EVERY[:EPISODES]] (the best deterministic
    /// training-split score, evaluated every EVERY episodes) or final
    /// (default: the variant's, curve_peak for the paper).
    #[arg(long, value_parser = crate::args::best_rule)]
    pub best: Option<BestRule>,
    /// Where the TURB dataset lives (default: RLFLOW_DATA_DIR, else the
    /// per-user data directory); generated there on first use.
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Write the best agent as a saved model (see `rlflow_core::model`);
    /// with --seeds, the path must hold `{seed}`, replaced by each seed.
    #[arg(long, value_name = "MODEL.json")]
    pub out: Option<PathBuf>,
    /// Episodes for the final deterministic evaluation of the best agent.
    #[arg(long, default_value_t = DEFAULT_EVAL_EPISODES, value_parser = crate::args::positive_usize)]
    pub eval_episodes: usize,
    /// Emit a learning-curve point every this many episodes.
    #[arg(long, default_value_t = DEFAULT_CURVE_EVERY as usize, value_parser = crate::args::positive_usize)]
    pub curve_every: usize,
    /// Also evaluate the agents the other best-agent rules would keep (the
    /// curve peak, the final agent; the eval peak with --best eval_peak) and
    /// list them under "rules".
    #[arg(long)]
    pub compare_rules: bool,
    /// Include the learning curve in the JSON document.
    #[arg(long)]
    pub curve: bool,
    /// Print one JSON document instead of text.
    #[arg(long)]
    pub json: bool,
}

fn algo_name(s: &str) -> Result<Algo, String> {
    s.parse().map_err(|e: rlflow_core::algo::UnknownAlgo| e.to_string())
}

/// Keeps the curve and reports progress on stderr about once a second.
struct ProgressSink {
    /// `seed N: ` when several seeds report.
    label: String,
    points: Vec<CurvePoint>,
    started: Instant,
    last_report: f64,
    budget: u64,
}

impl TrainSink for ProgressSink {
    type Error = std::convert::Infallible;
    fn curve_point(&mut self, point: CurvePoint) -> Result<bool, Self::Error> {
        self.points.push(point);
        let t = self.started.elapsed().as_secs_f64();
        if t - self.last_report >= 1.0 || point.episode >= self.budget {
            self.last_report = t;
            eprintln!(
                "{}[{t:7.1} s] episode {:>9} / {}  score {:.4}",
                self.label, point.episode, self.budget, point.score
            );
        }
        Ok(true)
    }
    fn checkpoint(&mut self, _checkpoint: Checkpoint) -> Result<bool, Self::Error> {
        Ok(true)
    }
}

pub fn train_cmd(a: TrainArgs) -> Result<()> {
    let seeds = a.seeds.clone().map_or_else(|| vec![a.seed], |s| s.0);
    if let (Some(path), true) = (&a.out, seeds.len() > 1) {
        if !path.to_string_lossy().contains("{seed}") {
            anyhow::bail!(
                "--out {} with several seeds: the path must hold {{seed}} (e.g. model-{{seed}}.json)",
                path.display()
            );
        }
    }
    let specs = seeds
        .iter()
        .map(|&seed| {
            TrainSpec {
                variant: a.variant,
                best: a.best,
                ..TrainSpec::new(a.algo, a.env, seed, a.episodes.map(|n| n as u64))
            }
            .with_overrides(a.set.iter().map(|(k, v)| (k, v)))
            .and_then(|s| s.resolve())
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(anyhow::Error::msg)?;
    let budget = specs[0].budget;
    let env = envs::build_in(EnvConfig::preset(a.env), a.data_dir.as_deref())?;
    let opts = TrainOptions {
        curve_every: a.curve_every as u64,
        checkpoint_every: MAX_EPISODES,
        eval_episodes: a.eval_episodes,
        compare_rules: a.compare_rules,
    };
    let started = Instant::now();
    let mut sinks: Vec<ProgressSink> = seeds
        .iter()
        .map(|s| ProgressSink {
            label: if seeds.len() > 1 { format!("seed {s}: ") } else { String::new() },
            points: Vec::new(),
            started,
            last_report: 0.0,
            budget,
        })
        .collect();
    let runs = specs
        .iter()
        .zip(sinks.iter_mut())
        .map(|(spec, sink)| LockstepRun { spec, env: &env, resume: None, opts: &opts, sink })
        .collect();
    let (outcomes, _stats) = train_lockstep(runs);
    let wall_s = started.elapsed().as_secs_f64();
    let cpu_s = rlflow_api::host::process_cpu_seconds();
    for ((seed, outcome), sink) in seeds.iter().zip(outcomes).zip(&sinks) {
        let outcome = outcome?;
        let out = a.out.as_ref().map(|p| PathBuf::from(p.to_string_lossy().replace("{seed}", &seed.to_string())));
        if let Some(path) = &out {
            std::fs::write(path, &outcome.model).with_context(|| format!("cannot write {}", path.display()))?;
        }
        report(&a, *seed, &outcome, sink, out.as_deref(), &Process { wall_s, cpu_s, seeds: seeds.len() });
    }
    Ok(())
}

/// What the whole process spent, shared by the seeds it trained.
struct Process {
    wall_s: f64,
    cpu_s: Option<f64>,
    seeds: usize,
}

/// Print one seed's result: one JSON document (one line) or one sentence.
/// With several seeds in lockstep, the wall and CPU times are the whole
/// process's.
fn report(
    a: &TrainArgs,
    seed: u64,
    outcome: &TrainOutcome,
    sink: &ProgressSink,
    out: Option<&std::path::Path>,
    p: &Process,
) {
    let (wall_s, cpu_s, lockstep_seeds) = (p.wall_s, p.cpu_s, p.seeds);
    if a.json {
        let mut doc = json!({
            "algo": a.algo.as_str(), "env": a.env.as_str(), "seed": seed, "episodes": outcome.episodes,
            "eval_mean": outcome.eval_mean, "eval_ci95": outcome.eval_ci95, "eval_episodes": outcome.eval_episodes,
            "best_episode": outcome.best_episode, "best_curve_score": outcome.best_curve_score,
            "best_rule": outcome.best_rule.to_string(), "variant": a.variant.as_str(),
            "rules": outcome.rules.iter().map(|r| json!({
                "rule": r.rule.to_string(), "episode": r.episode, "eval_mean": r.eval_mean, "eval_ci95": r.eval_ci95,
            })).collect::<Vec<_>>(),
            "eval_curve": outcome.eval_curve.iter().map(|p| json!({"episode": p.episode, "score": p.score})).collect::<Vec<_>>(),
            "final_curve_score": sink.points.last().map(|p| p.score),
            "overrides": a.set.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>(),
            "model": out.map(|p| p.display().to_string()),
            "wall_s": wall_s,
            "cpu_s": cpu_s,
            "lockstep_seeds": lockstep_seeds,
            "host": rlflow_api::host::host_json(),
        });
        if a.curve {
            doc["curve"] =
                json!(sink.points.iter().map(|p| json!({"episode": p.episode, "score": p.score})).collect::<Vec<_>>());
        }
        println!("{doc}");
    } else {
        println!(
            "{} {} seed {}: best agent (episode {}, curve {:.3}) scores Z/(vT) = {:.3} ± {:.3} over {} episodes; {} episodes in {:.1} s{}",
            a.algo,
            a.env,
            seed,
            outcome.best_episode,
            outcome.best_curve_score,
            outcome.eval_mean,
            outcome.eval_ci95,
            outcome.eval_episodes,
            outcome.episodes,
            wall_s,
            if lockstep_seeds > 1 { format!(" (the {lockstep_seeds} seeds together)") } else { String::new() }
        );
    }
}
