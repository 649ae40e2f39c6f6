//! `rlflow-server`: REST + gRPC over an SQLite queue, with in-process
//! workers (see `rlflow-server` and `rlflow-node`).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use rlflow_core::spec::TrainOptions;
use rlflow_core::spec::{
    DEFAULT_CHECKPOINT_EVERY, DEFAULT_CURVE_EVERY, DEFAULT_EVAL_EPISODES, MAX_EPISODES, MAX_EVAL_EPISODES,
};
use rlflow_server::auth::TokenSource;
use rlflow_server::{
    ServerConfig, DEFAULT_LEASE_TTL, DEFAULT_LISTEN, DEFAULT_MAX_ATTEMPTS, MAX_LEASE_TTL, MIN_LEASE_TTL,
};

/// REST + gRPC server over an SQLite experiment queue.
#[derive(Debug, Parser)]
#[command(name = "rlflow-server", version, about)]
struct Args {
    /// Address to listen on (REST and gRPC share it).
    #[arg(long, default_value = DEFAULT_LISTEN)]
    listen: SocketAddr,
    /// Directory of the database, the token and datasets (default:
    /// RLFLOW_DATA_DIR, else the per-user data directory).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// In-process job slots (default: the number of cores; 0 for none).
    #[arg(long)]
    workers: Option<usize>,
    /// A lease not renewed within this many milliseconds goes back to the
    /// queue (100 to 604800000: a week).
    #[arg(long, default_value_t = DEFAULT_LEASE_TTL.as_millis() as u64,
          value_parser = clap::value_parser!(u64).range(MIN_LEASE_TTL.as_millis() as u64..=MAX_LEASE_TTL.as_millis() as u64))]
    lease_ttl_ms: u64,
    /// Leases per job before it fails.
    #[arg(long, default_value_t = DEFAULT_MAX_ATTEMPTS, value_parser = clap::value_parser!(u32).range(1..=1000))]
    max_attempts: u32,
    /// Default episodes between curve points, for experiments that do not say.
    #[arg(long, default_value_t = DEFAULT_CURVE_EVERY, value_parser = clap::value_parser!(u64).range(1..=MAX_EPISODES))]
    curve_every: u64,
    /// Default episodes between checkpoints.
    #[arg(long, default_value_t = DEFAULT_CHECKPOINT_EVERY, value_parser = clap::value_parser!(u64).range(1..=MAX_EPISODES))]
    checkpoint_every: u64,
    /// Default episodes to evaluate a best agent.
    #[arg(long, default_value_t = DEFAULT_EVAL_EPISODES as u64, value_parser = clap::value_parser!(u64).range(1..=MAX_EVAL_EPISODES as u64))]
    eval_episodes: u64,
    /// Episodes for each baseline of Table 3.
    #[arg(long, default_value_t = DEFAULT_EVAL_EPISODES as u64, value_parser = clap::value_parser!(u64).range(2..=MAX_EVAL_EPISODES as u64))]
    baseline_episodes: u64,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,sqlx=warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let a = Args::parse();
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let data_dir = rlflow_core::paths::data_dir(a.data_dir.as_deref());
    tracing::info!(data_dir = %data_dir.display(), "data directory");
    let mut cfg = ServerConfig::new(a.listen, data_dir);
    cfg.token = std::env::var("RLFLOW_TOKEN").ok();
    cfg.lease_ttl = Duration::from_millis(a.lease_ttl_ms);
    cfg.max_attempts = a.max_attempts;
    cfg.defaults = TrainOptions {
        curve_every: a.curve_every,
        checkpoint_every: a.checkpoint_every,
        eval_episodes: a.eval_episodes as usize,
        compare_rules: false,
    };
    cfg.baseline_episodes = a.baseline_episodes;
    let node = rlflow_node::start(cfg, a.workers.unwrap_or(cores)).await?;
    match &node.server.token_source {
        TokenSource::Given => tracing::info!("token from RLFLOW_TOKEN"),
        TokenSource::File(p) => tracing::info!(path = %p.display(), "token read from file"),
        TokenSource::Created(p) => {
            tracing::info!(path = %p.display(), "token created (set RLFLOW_TOKEN to choose one)")
        }
    }
    // One machine-readable line for scripts and tests that start the binary.
    println!("rlflow-server listening on {}", node.url());
    node.serve_until(rlflow_server::shutdown_signal()).await
}
