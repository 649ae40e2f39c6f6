//! `reproduce [--quick]`: the whole Table-3 grid on an embedded server with
//! in-process workers and an SQLite file, then the table.
//!
//! The server and the workers are the same libraries as `rlflow-server` and
//! `rlflow-worker`, in this process. Rerunning after an interruption picks
//! the grid up where it was: the experiments are in the database, and jobs
//! that were running go back to the queue when their leases expire.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use rlflow_core::flow::turb;
use rlflow_core::spec as train;
use rlflow_server::spec::{self, Submission};
use rlflow_server::ServerConfig;

use super::client::Client;
use super::commands::watch_experiment;
use super::table::{render, Format};
use super::{block_on, Conn};

#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// Short budgets and 3 seeds: the whole grid in under half an hour on 2 cores.
    #[arg(long)]
    pub quick: bool,
    /// Where the database and the TURB dataset live (default: the core's data directory).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Seeds per (env, algorithm) (default: 3 with --quick, else 10).
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub seeds: Option<usize>,
    /// In-process job slots (default: the number of cores).
    #[arg(long, value_parser = crate::args::positive_usize)]
    pub workers: Option<usize>,
    #[arg(long, value_enum, default_value = "markdown")]
    pub format: Format,
    /// Print the table as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn reproduce(a: ReproduceArgs) -> Result<()> {
    block_on(run(a))
}

async fn run(a: ReproduceArgs) -> Result<()> {
    let started = Instant::now();
    let data_dir = a.data_dir.clone().unwrap_or_else(turb::default_data_dir);
    std::fs::create_dir_all(&data_dir).with_context(|| format!("cannot create {}", data_dir.display()))?;
    let seeds = a.seeds.unwrap_or(if a.quick { 3 } else { 10 });
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);

    // The TURB dataset first: generating it takes minutes, and every TURB job needs it.
    if !turb::dataset_path(&data_dir).exists() {
        eprintln!("generating the TURB dataset in {} (once; several minutes)…", data_dir.display());
    }
    let dir = data_dir.clone();
    tokio::task::spawn_blocking(move || rlflow_worker::envs::turb_flow(&dir, rlflow_worker::envs::IfMissing::Generate))
        .await?
        .map_err(anyhow::Error::msg)
        .context("TURB dataset")?;

    let mut cfg = ServerConfig::new("127.0.0.1:0".parse()?, data_dir.clone());
    cfg.db_file = Some(data_dir.join(if a.quick { "reproduce-quick.sqlite" } else { "reproduce.sqlite" }));
    cfg.workers = a.workers.unwrap_or(cores);
    cfg.defaults.eval_episodes = if a.quick { 2000 } else { 4000 };
    let server = rlflow_server::start(cfg).await?;
    eprintln!("embedded server on {} with {} in-process job slots", server.url(), a.workers.unwrap_or(cores));

    let result = tokio::select! {
        r = grid(&server, &a, seeds) => r,
        _ = rlflow_server::shutdown_signal() => Err(anyhow::anyhow!("interrupted; run the same command again to go on")),
    };
    server.shutdown().await?;
    let t = result?;
    if a.json {
        println!("{t}");
    } else {
        print!("{}", render(&t, a.format));
        eprintln!(
            "reproduce{} took {:.1} min",
            if a.quick { " --quick" } else { "" },
            started.elapsed().as_secs_f64() / 60.0
        );
    }
    Ok(())
}

/// Submit the grid (unless this database already has it), wait, and fetch the table.
async fn grid(server: &rlflow_server::RunningServer, a: &ReproduceArgs, seeds: usize) -> Result<serde_json::Value> {
    let q = &server.queue;
    let mut ids: Vec<i64> = q.experiments().await?.iter().map(|e| e.experiment_id).collect();
    if ids.is_empty() {
        let defaults = rlflow_server::queue::JobOptions {
            curve_every: 100,
            checkpoint_every: 5000,
            eval_episodes: if a.quick { 2000 } else { 4000 },
        };
        for env in EnvName::ALL {
            for algo in [Algo::Ppo, Algo::A2c, Algo::Ql] {
                let episodes =
                    if a.quick { train::quick_episodes(algo, env) } else { train::default_episodes(algo, env) };
                let s = Submission {
                    algo: algo.to_string(),
                    env: env.to_string(),
                    seeds: seeds as i64,
                    episodes: Some(episodes as i64),
                    ..Default::default()
                };
                let e = spec::validate(&s, &defaults).map_err(|e| anyhow::anyhow!("{e}"))?;
                let (id, _) = q.submit(&e).await?;
                ids.push(id);
            }
        }
        eprintln!("submitted {} experiments × {seeds} seeds", ids.len());
    } else {
        eprintln!("going on with the {} experiments already in the database", ids.len());
    }
    let client = Client::new(&Conn { server: server.url(), token: Some(server.token.clone()) });
    for id in ids {
        watch_experiment(&client, id, Duration::from_secs(1)).await?;
    }
    eprintln!("computing the baselines…");
    client.get("/api/v1/table").await
}
