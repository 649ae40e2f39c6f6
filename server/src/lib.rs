//! rlflow-server: the experiment queue behind REST and gRPC, on one port.
//!
//! [`start`] opens (and migrates) the SQLite database in the data directory,
//! binds one TCP listener and serves both the REST API ([`router::app`]) and the
//! gRPC queue ([`grpc`]) through one axum router (HTTP/1.1 and HTTP/2 on the
//! same port: gRPC requests are routed by their `/rlflow.v1.*` paths). A
//! reaper task returns expired leases to the queue.
//!
//! Architecture invariants: the server never trains. It stores, validates,
//! hands out and summarises; the only science it runs is the evaluation of
//! the analytic baselines for Table 3. It does not know the worker library:
//! in-process workers are started beside it by the composition root
//! (`rlflow-node`, which the `rlflow-server` binary and `rlflow-cli
//! reproduce` use), over loopback gRPC like any other worker.

pub mod auth;
pub mod dataset;
pub mod db;
pub mod events;
pub mod grpc;
pub mod http;
pub mod import;
pub mod queue;
pub mod rest;
pub mod router;
pub mod sweep;
pub mod table;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use rlflow_proto as pb;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tonic::server::NamedService;

use rlflow_core::spec::{TrainOptions, DEFAULT_EVAL_EPISODES};

use crate::auth::{Token, TokenSource};
use crate::queue::Queue;

/// Default lease: a job not renewed within this goes back to the queue.
pub const DEFAULT_LEASE_TTL: Duration = Duration::from_secs(30);
/// Bounds of a lease's time to live: below 100 ms a heartbeat (every third
/// of it) cannot keep up; above a week nothing is gained, and a lease's
/// expiry must stay far inside SQLite's 64-bit milliseconds and tokio's timers.
pub const MIN_LEASE_TTL: Duration = Duration::from_millis(100);
pub const MAX_LEASE_TTL: Duration = Duration::from_secs(7 * 24 * 3600);
/// Default leases per job before it fails.
pub const DEFAULT_MAX_ATTEMPTS: u32 = 3;
/// Default address: loopback only (a container passes `--listen 0.0.0.0:7878`).
pub const DEFAULT_LISTEN: &str = "127.0.0.1:7878";

/// Everything the server can be told.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub listen: SocketAddr,
    pub data_dir: PathBuf,
    /// The database file (default: `data_dir/rlflow.sqlite`).
    pub db_file: Option<PathBuf>,
    /// The token; `None` reads or creates `data_dir/token`.
    pub token: Option<String>,
    /// A lease not renewed within this goes back to the queue.
    pub lease_ttl: Duration,
    pub max_attempts: u32,
    /// Reporting options of experiments that do not set them.
    pub defaults: TrainOptions,
    /// Episodes for each baseline of Table 3.
    pub baseline_episodes: u64,
}

impl ServerConfig {
    pub fn new(listen: SocketAddr, data_dir: PathBuf) -> Self {
        Self {
            listen,
            data_dir,
            db_file: None,
            token: None,
            lease_ttl: DEFAULT_LEASE_TTL,
            max_attempts: DEFAULT_MAX_ATTEMPTS,
            defaults: TrainOptions::default(),
            baseline_episodes: DEFAULT_EVAL_EPISODES as u64,
        }
    }
}

/// A started server.
#[derive(Debug)]
pub struct RunningServer {
    pub addr: SocketAddr,
    pub token: String,
    pub token_source: TokenSource,
    pub queue: Queue,
    pub data_dir: PathBuf,
    stop_server: CancellationToken,
    server: JoinHandle<std::io::Result<()>>,
}

impl RunningServer {
    /// The URL workers and clients use.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Stop the listener, letting requests in flight finish.
    pub async fn shutdown(self) -> anyhow::Result<()> {
        self.stop_server.cancel();
        self.server.await??;
        Ok(())
    }

    /// Run until `signal` resolves, then shut down.
    pub async fn serve_until(self, signal: impl std::future::Future<Output = ()>) -> anyhow::Result<()> {
        signal.await;
        tracing::info!("shutting down");
        self.shutdown().await
    }
}

/// Route a tonic service by its gRPC path prefix inside an axum router.
fn grpc_route<S>(router: Router, svc: S) -> Router
where
    S: tower::Service<axum::http::Request<axum::body::Body>, Error = std::convert::Infallible>
        + NamedService
        + Clone
        + Send
        + Sync
        + 'static,
    S::Response: axum::response::IntoResponse,
    S::Future: Send + 'static,
{
    router.route_service(&format!("/{}/{{*rest}}", S::NAME), svc)
}

/// Open the database, bind, and serve in the background.
pub async fn start(cfg: ServerConfig) -> anyhow::Result<RunningServer> {
    use anyhow::Context;
    anyhow::ensure!(
        (MIN_LEASE_TTL..=MAX_LEASE_TTL).contains(&cfg.lease_ttl),
        "invalid lease TTL {} ms (expected {} to {} ms)",
        cfg.lease_ttl.as_millis(),
        MIN_LEASE_TTL.as_millis(),
        MAX_LEASE_TTL.as_millis()
    );
    std::fs::create_dir_all(&cfg.data_dir)
        .with_context(|| format!("cannot create data dir {}", cfg.data_dir.display()))?;
    let db_path = cfg.db_file.clone().unwrap_or_else(|| cfg.data_dir.join("rlflow.sqlite"));
    let db = db::Db::open(&db_path).await.with_context(|| format!("cannot open database {}", db_path.display()))?;
    let queue = Queue::new(db, cfg.lease_ttl, cfg.max_attempts);
    let (token, token_source) = Token::load_or_create(cfg.token.clone(), &cfg.data_dir)?;
    let token = Arc::new(token);
    let stop_server = CancellationToken::new();

    let state = http::AppState {
        queue: queue.clone(),
        token: token.clone(),
        defaults: cfg.defaults.clone(),
        tables: table::Tables::new(cfg.baseline_episodes, cfg.data_dir.clone()),
        data_dir: cfg.data_dir.clone(),
        shutdown: stop_server.clone(),
    };
    let grpc_state =
        grpc::GrpcState { queue: queue.clone(), defaults: cfg.defaults.clone(), closing: stop_server.clone() };
    let queue_svc = tonic::service::interceptor::InterceptedService::new(
        pb::queue_server::QueueServer::new(grpc::QueueService(grpc_state))
            .max_decoding_message_size(grpc::MAX_MESSAGE_BYTES),
        grpc::interceptor(token.clone()),
    );
    let app = grpc_route(router::app(state), queue_svc);

    let listener =
        tokio::net::TcpListener::bind(cfg.listen).await.with_context(|| format!("cannot listen on {}", cfg.listen))?;
    let addr = listener.local_addr()?;

    // The reaper: expired leases go back to the queue even when nobody leases.
    {
        let queue = queue.clone();
        let stop = stop_server.clone();
        let period = (cfg.lease_ttl / 4).max(Duration::from_millis(100));
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            loop {
                tokio::select! {
                    _ = stop.cancelled() => break,
                    _ = tick.tick() => {
                        if let Err(e) = queue.reaper_tick().await {
                            tracing::error!(error = %e, "reaper failed");
                        }
                    }
                }
            }
        });
    }

    let server = {
        let stop = stop_server.clone();
        tokio::spawn(async move { axum::serve(listener, app).with_graceful_shutdown(stop.cancelled_owned()).await })
    };
    tracing::info!(%addr, db = %db_path.display(), "listening (REST and gRPC)");

    Ok(RunningServer {
        addr,
        token: token.secret().to_string(),
        token_source,
        queue,
        data_dir: cfg.data_dir,
        stop_server,
        server,
    })
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
