//! `rlflow-worker`: pulls jobs from a server and trains them (see the library).

use std::path::PathBuf;

use clap::Parser;
use tokio_util::sync::CancellationToken;

/// Pull jobs from an rlflow server and train them.
#[derive(Debug, Parser)]
#[command(name = "rlflow-worker", version, about)]
struct Args {
    /// The server's URL.
    #[arg(long, env = "RLFLOW_SERVER", default_value = "http://127.0.0.1:7878")]
    server: String,
    /// Jobs trained at once (default: the number of cores).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    slots: Option<u32>,
    /// The server's bearer token.
    #[arg(long, env = "RLFLOW_TOKEN", hide_env_values = true)]
    token: String,
    /// Where to keep datasets downloaded from the server (TURB) (default:
    /// RLFLOW_DATA_DIR, else the per-user data directory).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Jobs of one experiment (its seeds) each slot leases and trains
    /// together, their flows stepped in lockstep: each job's result is the
    /// one it gives alone. Applies to QL, which runs several times faster
    /// per seed this way; A2C and PPO do not gain and run one at a time
    /// (BENCHMARKS.md). 1: one job per slot.
    #[arg(long, default_value_t = rlflow_core::spec::DEFAULT_LOCKSTEP_SEEDS as u32,
          value_parser = clap::value_parser!(u32).range(1..=rlflow_core::spec::MAX_SEEDS as i64))]
    lockstep_seeds: u32,
    /// PEM file of the CA that signed an https:// server's certificate
    /// (default: the system's trusted roots).
    #[arg(long, env = "RLFLOW_CA_FILE", value_name = "FILE")]
    ca_file: Option<PathBuf>,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let a = Args::try_parse().unwrap_or_else(|e| {
        if !e.use_stderr() {
            e.exit(); // --help, --version
        }
        // One line, as docs/contract.md promises (exit status 2).
        eprintln!("{}", rlflow_api::usage::one_line(&e.render().to_string()));
        std::process::exit(2)
    });
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let slots = a.slots.map_or(cores, |n| n as usize);
    let mut cfg = rlflow_worker::WorkerConfig::new(a.server, a.token, slots);
    cfg.data_dir = Some(rlflow_core::paths::data_dir(a.data_dir.as_deref()));
    cfg.lockstep_seeds = a.lockstep_seeds as usize;
    cfg.dataset = rlflow_worker::envs::DatasetSource::Server;
    cfg.ca_file = a.ca_file;
    let shutdown = CancellationToken::new();
    let mut worker = tokio::spawn(rlflow_worker::run(cfg, shutdown.clone()));
    tokio::select! {
        r = &mut worker => return Ok(r??),
        _ = signal() => tracing::info!("stopping: giving running jobs back"),
    }
    shutdown.cancel();
    Ok(worker.await??)
}

async fn signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).expect("SIGTERM handler");
    tokio::select! {
        _ = ctrl_c => {},
        _ = term.recv() => {},
    }
}
