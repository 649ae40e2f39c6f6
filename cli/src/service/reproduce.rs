//! `reproduce`: the whole Table-3 grid of a protocol (`quick`, `default`,
//! `paper`), on an embedded server with in-process workers and an SQLite
//! file, or submitted to a running server (`--server URL`) so that a worker
//! pool anywhere runs it; then the table.
//!
//! The embedded server and its workers are the same libraries as
//! `rlflow-server` and `rlflow-worker`, in this process (`rlflow-node`
//! wires them). Both paths talk to the server through the same REST client.
//! Rerunning after an interruption picks the grid up where it was: the
//! experiments are in the database, and jobs that were running go back to
//! the queue when their leases expire.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rlflow_api::{ExperimentView, JobState, SubmitRequest, SubmitResponse, Table};
use rlflow_core::env::{EnvConfig, EnvName, Environment, IfMissing};
use rlflow_core::protocol::Protocol;
use rlflow_core::spec::{BestRule, Variant};
use rlflow_node::ServerConfig;

use super::client::Client;
use super::plan::{self, Plan};
use super::table::{render, Format};
use super::{block_on, Conn};
use crate::progress::Progress;

#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// The protocol: quick (3 seeds, short budgets), default (5 seeds at
    /// the default budgets) or paper (10 seeds × 10⁶ episodes, the best
    /// agent by periodic deterministic evaluation).
    #[arg(long, value_parser = crate::args::protocol)]
    pub protocol: Option<Protocol>,
    /// Same as --protocol quick.
    #[arg(long, conflicts_with = "protocol")]
    pub quick: bool,
    /// Whose hyperparameters: paper (Table 3) or authors (the cells where
    /// the authors' released code differs: ql everywhere, a2c and ppo in TURB).
    #[arg(long, default_value = "paper", value_parser = crate::args::variant)]
    pub variant: Variant,
    /// Replace the protocol's best-agent rule.
    #[arg(long, value_parser = crate::args::best_rule)]
    pub best: Option<BestRule>,
    /// Print the planned jobs and their projected CPU-hours; run nothing.
    /// The projection uses this host's throughput, measured in a few
    /// seconds and cached in the data directory.
    #[arg(long)]
    pub dry_run: bool,
    /// With --dry-run: project from the reference constants instead of
    /// measuring this host.
    #[arg(long, requires = "dry_run")]
    pub reference_rates: bool,
    /// With --server: submit, print the experiment ids and return.
    #[arg(long)]
    pub no_wait: bool,
    /// Where the database and the TURB dataset live (default: RLFLOW_DATA_DIR,
    /// else the per-user data directory).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Seeds per (env, algorithm) (default: the protocol's).
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub seeds: Option<usize>,
    /// In-process job slots (default: the number of cores).
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub workers: Option<usize>,
    #[arg(long, value_enum, default_value = "markdown")]
    pub format: Format,
    /// Print one JSON document (the plan with --dry-run, else the table).
    #[arg(long)]
    pub json: bool,
    /// The whole pipeline on tiny budgets in a temporary directory, in
    /// about a minute; fails if any part fails (for CI).
    #[arg(long, conflicts_with_all = ["protocol", "quick", "dry_run", "no_wait"])]
    pub smoke: bool,
}

pub fn reproduce(a: ReproduceArgs, conn: &Conn) -> Result<()> {
    if a.smoke {
        let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        return block_on(super::smoke::smoke(a.workers.unwrap_or(cores), a.json, a.format));
    }
    let protocol = a.protocol.unwrap_or(if a.quick { Protocol::Quick } else { Protocol::Default });
    let seeds = a.seeds.map(|n| u32::try_from(n).unwrap_or(u32::MAX));
    let requests = plan::grid(protocol, a.variant, seeds, a.best);
    if a.dry_run {
        let dir = rlflow_core::paths::data_dir(a.data_dir.as_deref());
        return Plan::projected(Some(protocol), &requests, &dir, a.reference_rates)?.print(a.json);
    }
    // Refuse a bad grid here rather than half-way through submitting it.
    Plan::new(Some(protocol), &requests)?;
    block_on(async {
        let started = Instant::now();
        let table = if conn.server_given {
            remote(&a, conn, &requests).await?
        } else {
            Some(embedded(&a, protocol, &requests).await?)
        };
        if let Some(t) = table {
            if a.json {
                println!("{}", serde_json::to_string(&t)?);
            } else {
                print!("{}", render(&t, a.format));
                eprintln!("reproduce --protocol {protocol} took {:.1} min", started.elapsed().as_secs_f64() / 60.0);
            }
        }
        Ok(())
    })
}

/// Submit every request; the experiment ids.
async fn submit_all(client: &Client, requests: &[SubmitRequest]) -> Result<Vec<i64>> {
    let mut ids = Vec::with_capacity(requests.len());
    for r in requests {
        let s: SubmitResponse = client.post("/api/v1/experiments", r).await?;
        eprintln!("experiment {}: {} {} × {} seeds", s.experiment_id, r.algo, r.env, s.jobs.len());
        ids.push(s.experiment_id);
    }
    Ok(ids)
}

/// Wait for every experiment, showing the grid's progress (episodes done
/// over all jobs), then fetch the table of `variant`.
async fn wait_and_table(client: &Client, ids: &[i64], variant: Variant) -> Result<Table> {
    let mut progress = Progress::new("reproduce", "episodes", 0);
    loop {
        let mut experiments = Vec::with_capacity(ids.len());
        for &id in ids {
            let e: ExperimentView = client.get(&format!("/api/v1/experiments/{id}")).await?;
            experiments.push(e);
        }
        let jobs = experiments.iter().flat_map(|e| &e.jobs);
        let (done, total) = jobs.clone().fold((0, 0), |(d, t), j| (d + j.episodes_done, t + j.episodes_total));
        progress.set_total(total);
        progress.set(done);
        if jobs.clone().all(|j| j.state.is_finished()) {
            progress.finish();
            let failed: Vec<String> = jobs
                .filter(|j| j.state != JobState::Succeeded)
                .map(|j| format!("job {} ({}): {}", j.id, j.state, j.error.as_deref().unwrap_or("no error recorded")))
                .collect();
            if !failed.is_empty() {
                eprintln!("{} job(s) did not succeed:\n  {}", failed.len(), failed.join("\n  "));
            }
            break;
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
    eprintln!("computing the baselines…");
    client.get(&format!("/api/v1/table?variant={variant}")).await
}

/// The experiment of `existing` that already runs `r` (the same cell,
/// variant, budget, rule, overrides and evaluation, at least as many seeds,
/// no sweep): a cell imported from a results bundle or submitted before is
/// never run twice.
fn already_there(existing: &[ExperimentView], r: &SubmitRequest) -> Option<i64> {
    let sub = r.validate(&rlflow_core::spec::TrainOptions::default()).ok()?;
    existing
        .iter()
        .find(|e| {
            e.algo == sub.spec.algo
                && e.env == sub.spec.env
                && e.variant == sub.spec.variant
                && e.episodes == sub.budget
                && e.best == sub.best
                && e.overrides == sub.spec.overrides.pairs()
                && e.sweep.is_none()
                && sub.spec.sweep.is_none()
                && e.seeds >= sub.spec.seeds
                && e.options.eval_episodes == sub.spec.options.eval_episodes
        })
        .map(|e| e.experiment_id)
}

/// The grid on a running server; `None` with --no-wait.
async fn remote(a: &ReproduceArgs, conn: &Conn, requests: &[SubmitRequest]) -> Result<Option<Table>> {
    let client = Client::new(conn)?;
    let existing = client.experiments().await.with_context(|| format!("listing the experiments of {}", conn.server))?;
    let mut skipped = Vec::new();
    let mut todo = Vec::new();
    for r in requests {
        match already_there(&existing, r) {
            Some(id) => {
                eprintln!("{} {}: already there as experiment {id}", r.algo, r.env);
                skipped.push(id);
            }
            None => todo.push(r.clone()),
        }
    }
    let submitted = submit_all(&client, &todo).await.with_context(|| format!("submitting to {}", conn.server))?;
    eprintln!("submitted {} experiments to {} ({} already there)", submitted.len(), conn.server, skipped.len());
    let ids: Vec<i64> = skipped.iter().chain(&submitted).copied().collect();
    if a.no_wait {
        if a.json {
            println!(
                "{}",
                serde_json::json!({
                    "server": conn.server, "experiment_ids": ids, "submitted": submitted, "already_there": skipped,
                })
            );
        } else {
            println!("{}", ids.iter().map(i64::to_string).collect::<Vec<_>>().join(" "));
        }
        return Ok(None);
    }
    Ok(Some(wait_and_table(&client, &ids, a.variant).await?))
}

/// The grid on an embedded server with in-process workers.
async fn embedded(a: &ReproduceArgs, protocol: Protocol, requests: &[SubmitRequest]) -> Result<Table> {
    let data_dir = rlflow_core::paths::data_dir(a.data_dir.as_deref());
    std::fs::create_dir_all(&data_dir).with_context(|| format!("cannot create {}", data_dir.display()))?;
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let workers = a.workers.unwrap_or(cores);

    // The TURB record first: generating it takes minutes, and every TURB job needs it.
    if requests.iter().any(|r| r.env == EnvName::Turb) {
        let dir = data_dir.clone();
        tokio::task::spawn_blocking(move || {
            let mut progress = Progress::new("generating the TURB record", crate::progress::RECORD_UNIT, 0);
            let opened =
                Environment::open(EnvConfig::preset(EnvName::Turb), &dir, IfMissing::Generate, &mut progress.turb());
            opened
        })
        .await?
        .context("TURB record")?;
    }

    let mut cfg = ServerConfig::new("127.0.0.1:0".parse()?, data_dir.clone());
    let variant = match a.variant {
        Variant::Paper => String::new(),
        v => format!("-{v}"),
    };
    cfg.db_file = Some(data_dir.join(format!("reproduce-{protocol}{variant}.sqlite")));
    let node = rlflow_node::start(cfg, workers).await?;
    eprintln!("embedded server on {} with {workers} in-process job slots", node.url());
    let client = Client::new(&Conn::local(node.url(), node.server.token.clone()))?;

    let run = async {
        let existing = client.experiments().await?;
        let ids: Vec<i64> = if existing.is_empty() {
            let ids = submit_all(&client, requests).await?;
            eprintln!("submitted {} experiments", ids.len());
            ids
        } else {
            eprintln!("going on with the {} experiments already in the database", existing.len());
            existing.iter().map(|e| e.experiment_id).collect()
        };
        wait_and_table(&client, &ids, a.variant).await
    };
    let result = tokio::select! {
        r = run => r,
        _ = rlflow_node::shutdown_signal() => Err(anyhow::anyhow!("interrupted; run the same command again to go on")),
    };
    node.shutdown().await?;
    result
}
