//! `train`: one training run (algorithm, environment, seed) in-process, no server.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use rlflow_core::algo::Algo;
use rlflow_core::env::{EnvConfig, EnvName};
use rlflow_core::spec::{BestRule, Variant, DEFAULT_CURVE_EVERY, DEFAULT_EVAL_EPISODES, MAX_EPISODES};
use rlflow_core::train::{train, Checkpoint, CurvePoint, TrainOptions, TrainSink, TrainSpec};
use serde_json::json;

use crate::envs;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// ql, a2c, ppo, gsurf (surfing with a learnt τ*(G)) or sac.
    #[arg(value_parser = algo_name)]
    pub algo: Algo,
    /// The environment: TGV, ABC, TURB (the paper's) or another of `rlflow-cli flow list`.
    #[arg(value_parser = crate::args::env_name)]
    pub env: EnvName,
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = crate::args::seed)]
    pub seed: u64,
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
    /// Write the best agent as a saved model (see `rlflow_core::model`).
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
            eprintln!("[{t:7.1} s] episode {:>9} / {}  score {:.4}", point.episode, self.budget, point.score);
        }
        Ok(true)
    }
    fn checkpoint(&mut self, _checkpoint: Checkpoint) -> Result<bool, Self::Error> {
        Ok(true)
    }
}

pub fn train_cmd(a: TrainArgs) -> Result<()> {
    let spec = TrainSpec {
        overrides: a.set.clone(),
        variant: a.variant,
        best: a.best,
        ..TrainSpec::new(a.algo, a.env, a.seed, a.episodes.map(|n| n as u64))
    }
    .resolve()
    .map_err(anyhow::Error::msg)?;
    let budget = spec.budget;
    let env = envs::build_in(EnvConfig::preset(a.env), a.data_dir.as_deref())?;
    let opts = TrainOptions {
        curve_every: a.curve_every as u64,
        checkpoint_every: MAX_EPISODES,
        eval_episodes: a.eval_episodes,
        compare_rules: a.compare_rules,
    };
    let mut sink = ProgressSink { points: Vec::new(), started: Instant::now(), last_report: 0.0, budget };
    let started = Instant::now();
    let outcome = train(&spec, &env, None, &opts, &mut sink)?;
    let wall_s = started.elapsed().as_secs_f64();
    if let Some(path) = &a.out {
        std::fs::write(path, &outcome.model).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if a.json {
        let mut doc = json!({
            "algo": a.algo.as_str(), "env": a.env.as_str(), "seed": a.seed, "episodes": outcome.episodes,
            "eval_mean": outcome.eval_mean, "eval_ci95": outcome.eval_ci95, "eval_episodes": outcome.eval_episodes,
            "best_episode": outcome.best_episode, "best_curve_score": outcome.best_curve_score,
            "best_rule": outcome.best_rule.to_string(), "variant": a.variant.as_str(),
            "rules": outcome.rules.iter().map(|r| json!({
                "rule": r.rule.to_string(), "episode": r.episode, "eval_mean": r.eval_mean, "eval_ci95": r.eval_ci95,
            })).collect::<Vec<_>>(),
            "eval_curve": outcome.eval_curve.iter().map(|p| json!({"episode": p.episode, "score": p.score})).collect::<Vec<_>>(),
            "final_curve_score": sink.points.last().map(|p| p.score),
            "overrides": a.set.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>(),
            "model": a.out.as_ref().map(|p| p.display().to_string()),
            "wall_s": wall_s,
            "cpu_s": rlflow_api::host::process_cpu_seconds(),
            "host": rlflow_api::host::host_json(),
        });
        if a.curve {
            doc["curve"] =
                json!(sink.points.iter().map(|p| json!({"episode": p.episode, "score": p.score})).collect::<Vec<_>>());
        }
        println!("{doc}");
    } else {
        println!(
            "{} {} seed {}: best agent (episode {}, curve {:.3}) scores Z/(vT) = {:.3} ± {:.3} over {} episodes; {} episodes in {:.1} s",
            a.algo,
            a.env,
            a.seed,
            outcome.best_episode,
            outcome.best_curve_score,
            outcome.eval_mean,
            outcome.eval_ci95,
            outcome.eval_episodes,
            outcome.episodes,
            wall_s
        );
    }
    Ok(())
}
