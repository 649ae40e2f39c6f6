//! The service commands: `submit`, `status`, `watch`, `cancel`, `sweep`, `table`
//! (clients of a server's REST API) and `reproduce` (an embedded server).

pub mod bundle;
pub mod calibrate;
pub mod client;
pub mod commands;
pub mod plan;
pub mod reproduce;
pub mod smoke;
pub mod sweep;
pub mod table;

pub use bundle::{export, import, zoo, ExportArgs, ImportArgs, ZooArgs};
pub use commands::{cancel, retry, status, submit, watch, CancelArgs, RetryArgs, StatusArgs, SubmitArgs, WatchArgs};
pub use reproduce::{reproduce, ReproduceArgs};
pub use sweep::{sweep, SweepArgs};
pub use table::{table, TableArgs};

/// Where the server is and how to prove we may write.
#[derive(Debug, Clone)]
pub struct Conn {
    pub server: String,
    pub token: Option<String>,
    /// Whether `--server` was given on the command line (`reproduce` then
    /// submits there instead of starting an embedded server).
    pub server_given: bool,
    /// The CA an `https://` server's certificate is checked against
    /// (`None`: the system's roots).
    pub ca_file: Option<std::path::PathBuf>,
}

impl Conn {
    /// A connection to an embedded node's server (clear text, loopback).
    pub fn local(url: String, token: String) -> Self {
        Self { server: url, token: Some(token), server_given: true, ca_file: None }
    }
}

/// Run an async command on a runtime of its own (the rest of the CLI is sync).
pub fn block_on<T>(f: impl std::future::Future<Output = anyhow::Result<T>>) -> anyhow::Result<T> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build()?.block_on(f)
}
