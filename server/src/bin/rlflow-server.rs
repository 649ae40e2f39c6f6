//! `rlflow-server`: REST + gRPC over an SQLite queue (see the library).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use rlflow_server::auth::TokenSource;
use rlflow_server::queue::JobOptions;
use rlflow_server::ServerConfig;

/// REST + gRPC server over an SQLite experiment queue.
#[derive(Debug, Parser)]
#[command(name = "rlflow-server", version, about)]
struct Args {
    /// Address to listen on (REST and gRPC share it).
    #[arg(long, default_value = "127.0.0.1:7878")]
    listen: SocketAddr,
    /// Directory of the database, the token and datasets.
    #[arg(long, env = "RLFLOW_DATA_DIR", default_value = "data")]
    data_dir: PathBuf,
    /// In-process job slots (default: the number of cores; 0 for none).
    #[arg(long)]
    workers: Option<usize>,
    /// A lease not renewed within this many milliseconds goes back to the queue.
    #[arg(long, default_value_t = 30_000, value_parser = clap::value_parser!(u64).range(100..))]
    lease_ttl_ms: u64,
    /// Leases per job before it fails.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    max_attempts: u32,
    /// Default episodes between curve points, for experiments that do not say.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..))]
    curve_every: u64,
    /// Default episodes between checkpoints.
    #[arg(long, default_value_t = 5000, value_parser = clap::value_parser!(u64).range(1..))]
    checkpoint_every: u64,
    /// Default episodes to evaluate a best agent.
    #[arg(long, default_value_t = 4000, value_parser = clap::value_parser!(u64).range(1..))]
    eval_episodes: u64,
    /// Episodes for each baseline of Table 3.
    #[arg(long, default_value_t = 4000, value_parser = clap::value_parser!(u64).range(2..))]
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
    let mut cfg = ServerConfig::new(a.listen, a.data_dir);
    cfg.workers = a.workers.unwrap_or(cores);
    cfg.token = std::env::var("RLFLOW_TOKEN").ok();
    cfg.lease_ttl = Duration::from_millis(a.lease_ttl_ms);
    cfg.max_attempts = a.max_attempts;
    cfg.defaults =
        JobOptions { curve_every: a.curve_every, checkpoint_every: a.checkpoint_every, eval_episodes: a.eval_episodes };
    cfg.baseline_episodes = a.baseline_episodes;
    let server = rlflow_server::start(cfg).await?;
    match &server.token_source {
        TokenSource::Given => tracing::info!("token from RLFLOW_TOKEN"),
        TokenSource::File(p) => tracing::info!(path = %p.display(), "token read from file"),
        TokenSource::Created(p) => {
            tracing::info!(path = %p.display(), "token created (set RLFLOW_TOKEN to choose one)")
        }
    }
    // One machine-readable line for scripts and tests that start the binary.
    println!("rlflow-server listening on {}", server.url());
    server.serve_until(rlflow_server::shutdown_signal()).await
}
