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
    ServerConfig, DEFAULT_HEADER_READ_TIMEOUT, DEFAULT_IDLE_TIMEOUT, DEFAULT_LEASE_TTL, DEFAULT_LISTEN,
    DEFAULT_MAX_ATTEMPTS, DEFAULT_MAX_CONNECTIONS, DEFAULT_MAX_SSE_STREAMS, MAX_HEADER_READ_TIMEOUT, MAX_IDLE_TIMEOUT,
    MAX_LEASE_TTL, MAX_MAX_CONNECTIONS, MAX_MAX_SSE_STREAMS, MIN_HEADER_READ_TIMEOUT, MIN_IDLE_TIMEOUT, MIN_LEASE_TTL,
    MIN_MAX_CONNECTIONS, MIN_MAX_SSE_STREAMS,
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
    /// Open connections at most (16 to 1048576; lowered to fit the
    /// file-descriptor limit). While at it, new connections wait in the
    /// listen backlog until others close.
    #[arg(long, default_value_t = DEFAULT_MAX_CONNECTIONS as u64,
          value_parser = clap::value_parser!(u64).range(MIN_MAX_CONNECTIONS as u64..=MAX_MAX_CONNECTIONS as u64))]
    max_connections: u64,
    /// An HTTP/1 client that has not sent a request's headers within this
    /// many milliseconds is disconnected (100 to 600000).
    #[arg(long, default_value_t = DEFAULT_HEADER_READ_TIMEOUT.as_millis() as u64,
          value_parser = clap::value_parser!(u64).range(MIN_HEADER_READ_TIMEOUT.as_millis() as u64..=MAX_HEADER_READ_TIMEOUT.as_millis() as u64))]
    header_timeout_ms: u64,
    /// A connection on which nothing is read, written or handled for this
    /// many milliseconds is closed (1000 to 86400000: a day).
    #[arg(long, default_value_t = DEFAULT_IDLE_TIMEOUT.as_millis() as u64,
          value_parser = clap::value_parser!(u64).range(MIN_IDLE_TIMEOUT.as_millis() as u64..=MAX_IDLE_TIMEOUT.as_millis() as u64))]
    idle_timeout_ms: u64,
    /// Open event streams (GET /api/v1/events) at most (1 to 65536); past
    /// it they are answered 503.
    #[arg(long, default_value_t = DEFAULT_MAX_SSE_STREAMS as u64,
          value_parser = clap::value_parser!(u64).range(MIN_MAX_SSE_STREAMS as u64..=MAX_MAX_SSE_STREAMS as u64))]
    max_sse_streams: u64,
    /// A name the REST API and the dashboard answer to, beside the ones the
    /// listen address implies (on loopback: localhost, 127.0.0.1, ::1); a
    /// request naming another Host is answered 403 (against DNS
    /// rebinding). Repeat it for several; with it, a server on 0.0.0.0
    /// answers to these names and loopback only.
    #[arg(long = "allowed-host", value_name = "NAME", value_parser = rlflow_server::hosts::check_name)]
    allowed_hosts: Vec<String>,
    /// Serve reads (experiments, curves, models, checkpoints, the table,
    /// events, the TURB dataset) without the token on a server that
    /// listens beyond loopback. Without it such a server answers them 401
    /// unless they carry the token; on loopback reads are always open.
    #[arg(long)]
    public_reads: bool,
    /// TLS on the port (REST, gRPC, dashboard): the PEM certificate chain,
    /// leaf first. Needs --tls-key. Clients then use https:// and, for a
    /// private CA, --ca-file.
    #[arg(long, env = "RLFLOW_TLS_CERT", value_name = "FILE", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The certificate's PEM private key (PKCS#8, PKCS#1 or SEC1).
    #[arg(long, env = "RLFLOW_TLS_KEY", value_name = "FILE", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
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
    let a = Args::try_parse().unwrap_or_else(|e| {
        if !e.use_stderr() {
            e.exit(); // --help, --version
        }
        // One line, as docs/contract.md promises (exit status 2).
        eprintln!("{}", rlflow_api::usage::one_line(&e.render().to_string()));
        std::process::exit(2)
    });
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
    cfg.max_connections = a.max_connections as usize;
    cfg.header_read_timeout = Duration::from_millis(a.header_timeout_ms);
    cfg.idle_timeout = Duration::from_millis(a.idle_timeout_ms);
    cfg.max_sse_streams = a.max_sse_streams as usize;
    cfg.allowed_hosts = a.allowed_hosts;
    cfg.public_reads = a.public_reads;
    cfg.tls = a.tls_cert.zip(a.tls_key).map(|(cert, key)| rlflow_server::TlsFiles { cert, key });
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
    Ok(node.serve_until(rlflow_server::shutdown_signal()).await?)
}
