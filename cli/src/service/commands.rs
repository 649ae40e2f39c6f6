//! `submit`, `status`, `watch`, `cancel`: clients of the server's REST API.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::Result;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use rlflow_api::{
    CancelResponse, ExperimentView, Overrides, RetryResponse, SubmitRequest, SubmitResponse, SweepRequest,
};
use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use rlflow_core::protocol::Protocol;
use rlflow_core::spec::{BestRule, Variant};
use rlflow_core::sweep::{EarlyStop, RungScore, SweepParam};

use super::client::Client;
use super::plan::Plan;
use super::{block_on, Conn};

/// `ql`, `a2c` or `ppo`, in any case.
pub fn algo_name(s: &str) -> Result<Algo, String> {
    s.parse().map_err(|e: rlflow_core::algo::UnknownAlgo| e.to_string())
}

#[derive(Debug, clap::Args)]
pub struct SubmitArgs {
    /// ql, a2c, ppo, gsurf, sac or td3.
    #[arg(value_parser = algo_name)]
    pub algo: Algo,
    /// The environment: TGV, ABC, TURB (the paper's) or another of `rlflow-cli flow list`.
    #[arg(value_parser = crate::args::env_name)]
    pub env: EnvName,
    /// Number of seeds, one job each (default: the protocol's; needed without one).
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub seeds: Option<usize>,
    /// Training episodes per seed (default: the protocol's, else the preset's budget).
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub episodes: Option<usize>,
    /// Take the seeds, budget, best-agent rule and evaluation of this
    /// protocol's cell: quick, default or paper (10 seeds × 10⁶ episodes).
    #[arg(long, value_parser = crate::args::protocol)]
    pub protocol: Option<Protocol>,
    /// Start from the paper's hyperparameters or the authors' released code's.
    #[arg(long, value_parser = crate::args::variant)]
    pub variant: Option<Variant>,
    /// Which agent is each run's result: curve_peak, final or eval_peak[:EVERY[:EPISODES]].
    #[arg(long, value_parser = crate::args::best_rule)]
    pub best: Option<BestRule>,
    /// Override an environment parameter or a hyperparameter.
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = crate::args::key_value)]
    pub set: Vec<(String, String)>,
    /// Sweep a parameter (repeat for more): KEY=V1,V2,… (a grid axis), or
    /// with --sample KEY=LO..HI (uniform) or KEY=log:LO..HI (log-uniform).
    /// Every configuration runs --seeds seeds.
    #[arg(long = "sweep", value_name = "KEY=VALUES", value_parser = crate::args::sweep_param)]
    pub sweep: Vec<SweepParam>,
    /// Random search: draw this many configurations of the --sweep parameters.
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub sample: Option<usize>,
    /// Seed of the random search's draws (default 0).
    #[arg(long, allow_negative_numbers = true, value_parser = crate::args::seed)]
    pub sweep_seed: Option<u64>,
    /// Stop weak configurations early at these episode counts (synchronous
    /// successive halving: at each rung, keep the best 1/eta by the mean
    /// score over seeds, see --rung-score).
    #[arg(long, value_name = "EPISODES,…", value_delimiter = ',', value_parser = crate::args::positive_usize)]
    pub rungs: Vec<usize>,
    /// With --rungs: keep the best ⌈n/eta⌉ configurations at each rung.
    #[arg(long, default_value_t = 3)]
    pub eta: u32,
    /// With --rungs: rank by the learning curve (curve: each seed's first
    /// curve point at or past the rung) or by the deterministic evaluations
    /// of --best eval_peak:EVERY:EPISODES (eval; EVERY must divide every rung).
    #[arg(long, value_parser = crate::args::rung_score)]
    pub rung_score: Option<RungScore>,
    /// Episodes between curve points.
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub curve_every: Option<usize>,
    /// Episodes between checkpoints.
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub checkpoint_every: Option<usize>,
    /// Episodes to evaluate the best agent.
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub eval_episodes: Option<usize>,
    /// Also evaluate the agents the other best-agent rules would keep.
    #[arg(long)]
    pub compare_rules: bool,
    /// Print the planned jobs and their projected CPU-hours; submit nothing.
    /// The projection uses this host's throughput, measured in a few
    /// seconds and cached in the data directory (RLFLOW_DATA_DIR, else the
    /// per-user data directory).
    #[arg(long)]
    pub dry_run: bool,
    /// With --dry-run: project from the reference constants instead of
    /// measuring this host.
    #[arg(long, requires = "dry_run")]
    pub reference_rates: bool,
    #[arg(long)]
    pub json: bool,
}

/// The request body of a submission.
pub fn submit_request(a: &SubmitArgs) -> Result<SubmitRequest> {
    let cell = a.protocol.map(|p| p.cell(a.algo, a.env, a.variant.unwrap_or_default()));
    let seeds = match (a.seeds, cell) {
        (Some(n), _) => n,
        (None, Some(c)) => c.seeds as usize,
        (None, None) => anyhow::bail!("--seeds is needed without --protocol (quick, default or paper)"),
    };
    let int = |n: usize| i64::try_from(n).unwrap_or(i64::MAX);
    let mut r = SubmitRequest::new(a.algo, a.env, 0);
    r.seeds = int(seeds);
    r.episodes = a.episodes.map(int).or(cell.map(|c| c.episodes as i64));
    r.variant = a.variant;
    // The protocol's rule is the paper's; the authors' variant keeps its own.
    r.best = a.best.or(cell.filter(|_| a.variant != Some(Variant::Authors)).map(|c| c.best));
    r.overrides = (!a.set.is_empty()).then(|| Overrides::from_pairs(&a.set));
    r.curve_every = a.curve_every.map(int);
    r.checkpoint_every = a.checkpoint_every.map(int);
    r.eval_episodes = a.eval_episodes.map(int).or(a.protocol.map(|p| p.eval_episodes() as i64));
    r.compare_rules = a.compare_rules.then_some(true);
    if a.sweep.is_empty() && (a.sample.is_some() || a.sweep_seed.is_some() || !a.rungs.is_empty()) {
        anyhow::bail!("--sample, --sweep-seed and --rungs need at least one --sweep KEY=VALUES");
    }
    if a.rungs.is_empty() && a.rung_score.is_some() {
        anyhow::bail!("--rung-score needs --rungs EPISODES,…");
    }
    if !a.sweep.is_empty() {
        let sample = a.sample.map(|k| u32::try_from(k).unwrap_or(u32::MAX));
        let early_stop = (!a.rungs.is_empty()).then(|| EarlyStop {
            rungs: a.rungs.iter().map(|&n| n as u64).collect(),
            eta: a.eta,
            score: a.rung_score.unwrap_or_default(),
        });
        r.sweep = Some(SweepRequest::new(&a.sweep, sample, a.sweep_seed, early_stop));
    }
    Ok(r)
}

pub fn submit(a: SubmitArgs, conn: &Conn) -> Result<()> {
    let request = submit_request(&a)?;
    if a.dry_run {
        let plan = Plan::projected(a.protocol, &[request], &rlflow_core::paths::data_dir(None), a.reference_rates)?;
        return plan.print(a.json);
    }
    block_on(async {
        let r: SubmitResponse = Client::new(conn)?.post("/api/v1/experiments", &request).await?;
        if a.json {
            println!("{}", serde_json::to_string(&r)?);
        } else if a.sweep.is_empty() {
            println!(
                "experiment {} submitted: {} {} × {} seeds (jobs {:?})",
                r.experiment_id,
                a.algo,
                a.env,
                r.jobs.len(),
                r.jobs
            );
        } else {
            let seeds = request.seeds.max(1) as usize;
            println!(
                "sweep {} submitted: {} {}, {} configurations × {seeds} seeds = {} jobs (results: rlflow-cli sweep {})",
                r.experiment_id,
                a.algo,
                a.env,
                r.jobs.len() / seeds,
                r.jobs.len(),
                r.experiment_id
            );
        }
        Ok(())
    })
}

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// One experiment (default: all of them).
    pub experiment_id: Option<i64>,
    #[arg(long)]
    pub json: bool,
}

fn print_experiment(e: &ExperimentView) {
    let sweep =
        if e.configs.is_empty() { String::new() } else { format!(", a sweep of {} configurations", e.configs.len()) };
    println!(
        "experiment {}: {} {} ({} episodes per seed, {} variant, best agent by {}{sweep}) — {}",
        e.experiment_id, e.algo, e.env, e.episodes, e.variant, e.best, e.state
    );
    for j in &e.jobs {
        let eval = match (j.eval_mean, j.eval_ci95) {
            (Some(m), Some(c)) => format!("  Z/(vT) = {m:.3} ± {c:.3}"),
            (Some(m), None) => format!("  Z/(vT) = {m:.3}"),
            _ => String::new(),
        };
        let err = j.error.as_deref().map(|e| format!("  ({e})")).unwrap_or_default();
        let config = if e.configs.is_empty() { String::new() } else { format!("config {:>3} ", j.config) };
        println!(
            "  job {:>4} {config}seed {:>2}  {:<9} {:>9}/{:<9} attempts {}{eval}{err}",
            j.id, j.seed, j.state, j.episodes_done, j.episodes_total, j.attempts
        );
    }
}

pub fn status(a: StatusArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let c = Client::new(conn)?;
        match a.experiment_id {
            Some(id) => {
                let e: ExperimentView = c.get(&format!("/api/v1/experiments/{id}")).await?;
                if a.json {
                    println!("{}", serde_json::to_string(&e)?);
                } else {
                    print_experiment(&e);
                }
            }
            None => {
                let list = c.experiments().await?;
                if a.json {
                    println!("{}", serde_json::to_string(&list)?);
                } else if list.is_empty() {
                    println!("no experiments");
                } else {
                    list.iter().for_each(print_experiment);
                }
            }
        }
        Ok(())
    })
}

#[derive(Debug, clap::Args)]
pub struct WatchArgs {
    pub experiment_id: i64,
    /// Seconds between polls.
    #[arg(long, default_value_t = 1.0)]
    pub every: f64,
}

/// Live progress bars, one per job, until every job has finished.
pub async fn watch_experiment(c: &Client, id: i64, every: Duration) -> Result<ExperimentView> {
    let multi = MultiProgress::new();
    let style = ProgressStyle::with_template("{prefix:>18} [{bar:40}] {pos:>8}/{len:<8} {msg}")
        .expect("valid template")
        .progress_chars("=> ");
    let mut bars: BTreeMap<i64, ProgressBar> = BTreeMap::new();
    loop {
        let e: ExperimentView = c.get(&format!("/api/v1/experiments/{id}")).await?;
        for j in &e.jobs {
            let bar = bars.entry(j.id).or_insert_with(|| {
                let b = multi.add(ProgressBar::new(j.episodes_total));
                b.set_style(style.clone());
                let config = if e.configs.is_empty() { String::new() } else { format!(" config {}", j.config) };
                b.set_prefix(format!("{} {}{config} seed {}", e.algo, e.env, j.seed));
                b
            });
            bar.set_position(j.episodes_done);
            let msg = match j.eval_mean {
                Some(m) => format!("{}  Z/(vT) = {m:.3}", j.state),
                None => format!("{} (attempt {})", j.state, j.attempts),
            };
            bar.set_message(msg);
            if j.state.is_finished() && !bar.is_finished() {
                bar.finish();
            }
        }
        if !e.jobs.is_empty() && e.jobs.iter().all(|j| j.state.is_finished()) {
            return Ok(e);
        }
        tokio::time::sleep(every).await;
    }
}

pub fn watch(a: WatchArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let every = Duration::from_secs_f64(a.every.max(0.1));
        let e = watch_experiment(&Client::new(conn)?, a.experiment_id, every).await?;
        let failed = e.jobs.iter().filter(|j| j.state == rlflow_api::JobState::Failed).count();
        if failed > 0 {
            anyhow::bail!("{failed} job(s) of experiment {} failed", a.experiment_id);
        }
        Ok(())
    })
}

#[derive(Debug, clap::Args)]
pub struct CancelArgs {
    pub experiment_id: i64,
    #[arg(long)]
    pub json: bool,
}

pub fn cancel(a: CancelArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let r: CancelResponse = Client::new(conn)?
            .post(&format!("/api/v1/experiments/{}/cancel", a.experiment_id), &serde_json::json!({}))
            .await?;
        if a.json {
            println!("{}", serde_json::to_string(&r)?);
        } else {
            println!("experiment {}: {} job(s) cancelled", a.experiment_id, r.cancelled_jobs);
        }
        Ok(())
    })
}

#[derive(Debug, clap::Args)]
pub struct RetryArgs {
    /// A failed or cancelled job (ids are in `status`).
    pub job_id: i64,
    #[arg(long)]
    pub json: bool,
}

/// Requeue a failed or cancelled job; it resumes from its last checkpoint.
pub fn retry(a: RetryArgs, conn: &Conn) -> Result<()> {
    block_on(async {
        let r: RetryResponse =
            Client::new(conn)?.post(&format!("/api/v1/jobs/{}/retry", a.job_id), &serde_json::json!({})).await?;
        if a.json {
            println!("{}", serde_json::to_string(&r)?);
        } else {
            println!("job {} (experiment {}): {}", r.job_id, r.experiment_id, r.state);
        }
        Ok(())
    })
}
