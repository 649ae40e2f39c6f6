//! rlflow-worker: leases jobs from a server over gRPC and trains them with the core.
//!
//! [`run`] starts one task per slot; each leases a job (long-polling the
//! server), trains it ([`job`]), reports, and leases again. When the server
//! is unreachable a slot waits as [`RetryPolicy`] says and tries again, so a
//! restarted server is picked up by itself. On shutdown, running jobs stop at
//! the next decision of their learner, flush what they produced and are given back.
//!
//! Architecture invariant: this is the only crate that trains for the
//! network; it knows the server only through the gRPC API (and the TURB
//! download), never its library. Conversions between core and wire types
//! live here ([`convert`]).

pub mod convert;
pub mod envs;
pub mod job;
pub mod retry;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use rlflow_proto as pb;
use tokio_util::sync::CancellationToken;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};

pub use retry::RetryPolicy;

/// Everything a worker can be told.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// The server's URL, e.g. `http://127.0.0.1:7878`.
    pub server: String,
    pub token: String,
    /// Jobs trained at once.
    pub slots: usize,
    /// Where datasets live (the server's data dir for in-process workers;
    /// `None`: the core's rule, `RLFLOW_DATA_DIR` else the per-user one).
    pub data_dir: Option<PathBuf>,
    /// Names this worker in the server's records.
    pub worker_id: String,
    pub retry: RetryPolicy,
    /// How long one lease call waits for a job.
    pub lease_wait: Duration,
    /// Where the TURB dataset comes from when `data_dir` lacks it.
    pub dataset: envs::DatasetSource,
    /// Jobs of one experiment a slot leases and trains together, their
    /// flows in lockstep (1: one job at a time), for the learners where it
    /// pays (`Algo::lockstep_pays`: QL); others go one at a time. Default:
    /// `rlflow_core::spec::DEFAULT_LOCKSTEP_SEEDS`.
    pub lockstep_seeds: usize,
    /// The CA an `https://` server's certificate is checked against
    /// (`None`: the system's roots).
    pub ca_file: Option<PathBuf>,
}

impl WorkerConfig {
    pub fn new(server: String, token: String, slots: usize) -> Self {
        let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "worker".into());
        Self {
            server,
            token,
            slots,
            data_dir: None,
            worker_id: format!("{host}-{}", std::process::id()),
            retry: RetryPolicy::default(),
            lease_wait: Duration::from_secs(5),
            dataset: envs::DatasetSource::Generate,
            lockstep_seeds: rlflow_core::spec::DEFAULT_LOCKSTEP_SEEDS,
            ca_file: None,
        }
    }
}

/// Adds the bearer token to every call.
#[derive(Debug, Clone)]
pub struct Auth(MetadataValue<Ascii>);

impl Auth {
    pub fn new(token: &str) -> Result<Self, WorkerError> {
        let v = format!("Bearer {token}").parse().map_err(|_| WorkerError::BadToken)?;
        Ok(Self(v))
    }
}

impl tonic::service::Interceptor for Auth {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        req.metadata_mut().insert("authorization", self.0.clone());
        Ok(req)
    }
}

pub type Client = pb::queue_client::QueueClient<InterceptedService<Channel, Auth>>;

/// Why a worker could not run.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error("{0}")]
    BadUrl(String),
    #[error("TLS: {0}")]
    Tls(String),
    #[error("the token contains characters that cannot go in a header")]
    BadToken,
    #[error("the server refused the token")]
    Unauthenticated,
    #[error("a worker slot's task ended abnormally")]
    Task(#[from] tokio::task::JoinError),
}

/// A client over a lazily connected channel: it connects on first use and
/// reconnects by itself after the server restarts. `http://` is clear
/// text; `https://` is TLS verified against `ca_file` (else the system's
/// roots) and never falls back to clear text.
pub fn client(server: &str, token: &str, ca_file: Option<&std::path::Path>) -> Result<Client, WorkerError> {
    let scheme = rlflow_tls::Scheme::of(server).map_err(WorkerError::BadUrl)?;
    let mut endpoint = Endpoint::from_shared(server.to_string())
        .map_err(|_| WorkerError::BadUrl(format!("invalid server URL {server:?}")))?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true);
    if scheme == rlflow_tls::Scheme::Https {
        let tls = match ca_file {
            Some(path) => {
                // Read and checked here, so that a bad file is named at start.
                rlflow_tls::roots(Some(path)).map_err(|e| WorkerError::Tls(e.to_string()))?;
                let pem = std::fs::read(path).map_err(|e| WorkerError::Tls(format!("{}: {e}", path.display())))?;
                tonic::transport::ClientTlsConfig::new().ca_certificate(tonic::transport::Certificate::from_pem(pem))
            }
            None => tonic::transport::ClientTlsConfig::new().with_native_roots(),
        };
        endpoint = endpoint.tls_config(tls).map_err(|e| WorkerError::Tls(e.to_string()))?;
    }
    Ok(pb::queue_client::QueueClient::with_interceptor(endpoint.connect_lazy(), Auth::new(token)?)
        .max_decoding_message_size(256 << 20)
        .max_encoding_message_size(256 << 20))
}

/// Whether the server at the clear-text `url` is a TLS port: it answers a
/// clear-text request with its "speaks TLS" error (a gRPC call over clear
/// text only sees the connection close). Asked after a failed lease.
async fn speaks_tls(url: &str) -> bool {
    let probe = async {
        let r = reqwest::Client::new().get(format!("{}/api/v1/health", url.trim_end_matches('/'))).send().await.ok()?;
        r.text().await.ok()
    };
    let body = tokio::time::timeout(Duration::from_secs(2), probe).await.ok().flatten();
    body.is_some_and(|b| b.contains("speaks TLS"))
}

/// What every slot shares.
#[derive(Debug)]
pub struct Ctx {
    pub cfg: WorkerConfig,
    pub shutdown: CancellationToken,
    /// Jobs started in this process so far, and running now: a job's CPU
    /// time is the process's, so it is reported only when no other job ran
    /// beside it (`job::Alone`).
    pub jobs_started: std::sync::atomic::AtomicU64,
    pub jobs_running: std::sync::atomic::AtomicUsize,
}

async fn slot(ctx: Arc<Ctx>, mut client: Client, index: usize) -> Result<(), WorkerError> {
    let worker_id = format!("{}/{index}", ctx.cfg.worker_id);
    let mut failures = 0;
    while !ctx.shutdown.is_cancelled() {
        let req = pb::LeaseRequest {
            worker_id: worker_id.clone(),
            wait_ms: ctx.cfg.lease_wait.as_millis() as u32,
            experiment_id: None,
        };
        let leased = tokio::select! {
            r = client.lease(req) => r,
            _ = ctx.shutdown.cancelled() => break,
        };
        match leased {
            Ok(r) => {
                if failures > 0 {
                    tracing::info!(slot = index, "server reachable again");
                }
                failures = 0;
                if let Some(job) = r.into_inner().job {
                    let group = lease_group(&ctx, &mut client, &worker_id, job).await;
                    job::run_group(ctx.clone(), client.clone(), group).await;
                }
            }
            Err(s) if s.code() == tonic::Code::Unauthenticated => return Err(WorkerError::Unauthenticated),
            Err(s) => {
                let wait = ctx.cfg.retry.delay(failures);
                let scheme = rlflow_tls::Scheme::of(&ctx.cfg.server).unwrap_or(rlflow_tls::Scheme::Http);
                if failures == 0 && scheme == rlflow_tls::Scheme::Http && speaks_tls(&ctx.cfg.server).await {
                    return Err(WorkerError::BadUrl(format!(
                        "the server at {} speaks TLS: use https:// (with --ca-file for a private CA)",
                        ctx.cfg.server
                    )));
                }
                let mut error = s.message().to_string();
                let mut source = std::error::Error::source(&s);
                while let Some(e) = source {
                    error = format!("{error}: {e}");
                    source = e.source();
                }
                let error = match rlflow_tls::hint(scheme, &error) {
                    Some(h) => format!("{error} ({h})"),
                    None => error,
                };
                tracing::warn!(slot = index, %error, code = ?s.code(), retry_in = ?wait, "cannot lease");
                failures += 1;
                tokio::select! {
                    _ = tokio::time::sleep(wait) => {}
                    _ = ctx.shutdown.cancelled() => break,
                }
            }
        }
    }
    Ok(())
}

/// `first` and, for a learner that gains from lockstep
/// (`Algo::lockstep_pays`), up to `lockstep_seeds − 1` more queued jobs of
/// its experiment, leased at once (none are waited for).
async fn lease_group(ctx: &Ctx, client: &mut Client, worker_id: &str, first: pb::Job) -> Vec<pb::Job> {
    let experiment = first.experiment_id;
    let pays = convert::train_spec(&first).is_ok_and(|s| s.algo.lockstep_pays());
    let size = if pays { ctx.cfg.lockstep_seeds } else { 1 };
    let mut group = vec![first];
    while group.len() < size && !ctx.shutdown.is_cancelled() {
        let req = pb::LeaseRequest { worker_id: worker_id.to_string(), wait_ms: 0, experiment_id: Some(experiment) };
        match client.lease(req).await {
            Ok(r) => match r.into_inner().job {
                Some(job) => group.push(job),
                None => break,
            },
            Err(s) => {
                tracing::warn!(error = %s.message(), code = ?s.code(), "cannot lease the rest of a lockstep group");
                break;
            }
        }
    }
    group
}

/// Run `cfg.slots` slots until `shutdown`, then give running jobs back.
pub async fn run(cfg: WorkerConfig, shutdown: CancellationToken) -> Result<(), WorkerError> {
    let client = client(&cfg.server, &cfg.token, cfg.ca_file.as_deref())?;
    tracing::info!(server = %cfg.server, slots = cfg.slots, worker = %cfg.worker_id, "worker started");
    let ctx = Arc::new(Ctx { cfg, shutdown, jobs_started: Default::default(), jobs_running: Default::default() });
    let slots: Vec<_> = (0..ctx.cfg.slots).map(|i| tokio::spawn(slot(ctx.clone(), client.clone(), i))).collect();
    let mut first_error = None;
    for s in slots {
        match s.await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                // One slot refused means all are: stop the others too.
                ctx.shutdown.cancel();
                first_error.get_or_insert(e);
            }
            Err(e) => {
                first_error.get_or_insert(WorkerError::from(e));
            }
        }
    }
    tracing::info!("worker stopped");
    first_error.map_or(Ok(()), Err)
}
