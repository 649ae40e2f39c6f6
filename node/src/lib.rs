//! rlflow-node: the composition root.
//!
//! The one place that joins the server library to the worker library:
//! [`start`] starts a server and, beside it, `workers` in-process job slots
//! (the worker library pointed at the server over loopback gRPC, sharing its
//! data directory). The `rlflow-server` binary and `rlflow-cli reproduce`
//! both start through it; [`Node::shutdown`] stops the workers first (they
//! give their jobs back), then the listener.

use rlflow_server::RunningServer;
use rlflow_worker::WorkerConfig;

/// What a program that embeds a node configures and waits on: the server's
/// settings and the signal that ends it. Re-exported so that such a program
/// (`rlflow-cli reproduce`) depends on this crate, not on the server's.
pub use rlflow_server::{shutdown_signal, ServerConfig};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// Why a node did not start, or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Server(#[from] rlflow_server::ServerError),
    #[error(transparent)]
    Worker(#[from] rlflow_worker::WorkerError),
    #[error("the in-process workers' task ended abnormally")]
    Task(#[from] tokio::task::JoinError),
}

/// A running server with its in-process workers.
#[derive(Debug)]
pub struct Node {
    pub server: RunningServer,
    workers: Option<Workers>,
}

#[derive(Debug)]
struct Workers {
    stop: CancellationToken,
    task: JoinHandle<Result<(), rlflow_worker::WorkerError>>,
}

/// Start a server from `cfg` and `workers` in-process job slots (0 for none).
pub async fn start(cfg: ServerConfig, workers: usize) -> Result<Node, NodeError> {
    let server = rlflow_server::start(cfg).await?;
    let workers = (workers > 0).then(|| {
        let stop = CancellationToken::new();
        let wcfg = WorkerConfig {
            data_dir: Some(server.data_dir.clone()),
            ..WorkerConfig::new(server.internal_url(), server.token.clone(), workers)
        };
        tracing::info!(slots = workers, "starting in-process workers");
        Workers { stop: stop.clone(), task: tokio::spawn(rlflow_worker::run(wcfg, stop)) }
    });
    Ok(Node { server, workers })
}

impl Node {
    /// The URL workers and clients use.
    pub fn url(&self) -> String {
        self.server.url()
    }

    /// Stop: in-process workers first (they give their jobs back), then the
    /// listener, letting requests in flight finish.
    pub async fn shutdown(self) -> Result<(), NodeError> {
        if let Some(w) = self.workers {
            w.stop.cancel();
            w.task.await??;
        }
        Ok(self.server.shutdown().await?)
    }

    /// Run until `signal` resolves, then shut down.
    pub async fn serve_until(self, signal: impl std::future::Future<Output = ()>) -> Result<(), NodeError> {
        signal.await;
        tracing::info!("shutting down");
        self.shutdown().await
    }
}
