//! rlflow-server: the experiment queue behind REST and gRPC, on one port.
//!
//! [`start`] opens (and migrates) the SQLite database in the data directory,
//! binds one TCP listener and serves both the REST API ([`router::app`]) and the
//! gRPC queue ([`grpc`]) through one axum router (HTTP/1.1 and HTTP/2 on the
//! same port: gRPC requests are routed by their `/rlflow.v1.*` paths). A
//! reaper task returns expired leases to the queue.
//!
//! Connections are accepted by [`serve`], not `axum::serve`: at most
//! [`ServerConfig::max_connections`] are open at once (the limit also stays
//! below the process's file-descriptor limit), an HTTP/1 client that has
//! not sent a request's headers within [`ServerConfig::header_read_timeout`]
//! is disconnected, and so is a connection on which nothing is read,
//! written or computed for [`ServerConfig::idle_timeout`]. Without these a
//! few hundred silent connections once used up every descriptor and the
//! server stopped answering anyone, its workers included.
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
pub mod hosts;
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

/// Default bound on open connections: far more than a pool of workers (one
/// HTTP/2 connection per worker process), the dashboards and the CLI need,
/// far less than the memory of the tasks behind them. It is lowered further
/// to what the file-descriptor limit allows ([`FD_HEADROOM`] kept free).
pub const DEFAULT_MAX_CONNECTIONS: usize = 1024;
/// Bounds of the connection limit: below 16 the in-process workers, a
/// dashboard and a CLI could already lock each other out; 2²⁰ is Linux's
/// default ceiling on the descriptors of one process (`fs.nr_open`).
pub const MIN_MAX_CONNECTIONS: usize = 16;
pub const MAX_MAX_CONNECTIONS: usize = 1 << 20;
/// File descriptors kept free of connections: SQLite (a writer and four
/// readers, each with its database, WAL and shared-memory files), the
/// listener, stdio, the runtime's own, the TURB record being served and the
/// client ends of in-process workers' connections.
pub const FD_HEADROOM: u64 = 64;
/// Default time an HTTP/1 client has to send a request's headers, counted
/// from the moment the server waits for them (a new connection, or a
/// keep-alive connection after its last response): generous for any real
/// client on a slow link, short enough that half-sent requests do not pile up.
pub const DEFAULT_HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);
/// Bounds of the header-read timeout: under 100 ms a loaded machine would
/// cut off honest clients; past 10 min it no longer protects anything.
pub const MIN_HEADER_READ_TIMEOUT: Duration = Duration::from_millis(100);
pub const MAX_HEADER_READ_TIMEOUT: Duration = Duration::from_secs(600);
/// Default idle timeout: a connection on which nothing was read or written
/// for this long while no request on it was being handled is closed (on
/// HTTP/2, a peer that does not answer a ping within half of it too).
/// Four SSE keep-alives long, and twice the longest lease long-poll.
pub const DEFAULT_IDLE_TIMEOUT: Duration = Duration::from_secs(60);
/// Bounds of the idle timeout: under 1 s the HTTP/2 pings (every half of
/// it) would be most of the traffic; past a day it no longer protects.
pub const MIN_IDLE_TIMEOUT: Duration = Duration::from_secs(1);
pub const MAX_IDLE_TIMEOUT: Duration = Duration::from_secs(24 * 3600);
/// Default bound on open server-sent event streams (`GET /api/v1/events`,
/// which needs no token): one per open dashboard tab, and a small part of
/// [`DEFAULT_MAX_CONNECTIONS`] so that streams cannot crowd out workers.
pub const DEFAULT_MAX_SSE_STREAMS: usize = 64;
/// Bounds of the number of event streams.
pub const MIN_MAX_SSE_STREAMS: usize = 1;
pub const MAX_MAX_SSE_STREAMS: usize = 65_536;
/// Connections the kernel completes and queues while the server is at its
/// connection limit (capped by `net.core.somaxconn`); past them it drops
/// the handshake and clients retry, so they are only delayed. 1024 rather
/// than tokio's 128: a burst of clients waits instead of being dropped.
pub const LISTEN_BACKLOG: u32 = 1024;
/// The pause after an accept error that is not the client's (EMFILE,
/// ENFILE, ENOBUFS): the listener is retried this often, not in a busy loop.
pub const ACCEPT_ERROR_BACKOFF: Duration = Duration::from_millis(50);
/// Repeated accept errors and "connection limit reached" are logged at most
/// once per this (with the number of those not logged).
pub const LOG_EVERY: Duration = Duration::from_secs(1);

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
    /// Open connections at most (lowered to what `RLIMIT_NOFILE` allows
    /// minus [`FD_HEADROOM`]); while at it, new ones wait in the listen
    /// backlog.
    pub max_connections: usize,
    /// An HTTP/1 client must send a request's headers within this.
    pub header_read_timeout: Duration,
    /// A connection with nothing read, written or handled for this long is closed.
    pub idle_timeout: Duration,
    /// Open `GET /api/v1/events` streams at most; past it they are answered 503.
    pub max_sse_streams: usize,
    /// `Host` names the REST API answers to beside the ones its listen
    /// address implies ([`hosts::AllowedHosts::for_listen`]).
    pub allowed_hosts: Vec<String>,
    /// Serve reads without the token even beyond loopback
    /// ([`http::Reads::for_listen`]).
    pub public_reads: bool,
    /// TLS on the port (REST, gRPC and the dashboard alike); `None`: clear text.
    pub tls: Option<TlsFiles>,
}

/// The PEM files of the server's TLS identity.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The certificate chain, leaf first.
    pub cert: PathBuf,
    /// Its private key (PKCS#8, PKCS#1 or SEC1).
    pub key: PathBuf,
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
            max_connections: DEFAULT_MAX_CONNECTIONS,
            header_read_timeout: DEFAULT_HEADER_READ_TIMEOUT,
            idle_timeout: DEFAULT_IDLE_TIMEOUT,
            max_sse_streams: DEFAULT_MAX_SSE_STREAMS,
            allowed_hosts: Vec::new(),
            public_reads: false,
            tls: None,
        }
    }
}

/// A started server.
#[derive(Debug)]
pub struct RunningServer {
    pub addr: SocketAddr,
    /// Whether `addr` speaks TLS.
    pub tls: bool,
    /// With TLS, a clear-text listener on loopback for the in-process
    /// workers (which hold no CA for the server's certificate); it needs the
    /// token like the main port and is reachable from this host only.
    pub internal_addr: Option<SocketAddr>,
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
        let scheme = if self.tls { "https" } else { "http" };
        format!("{scheme}://{}", self.addr)
    }

    /// The URL in-process workers use: the clear-text loopback listener
    /// when the port speaks TLS, else [`RunningServer::url`].
    pub fn internal_url(&self) -> String {
        match self.internal_addr {
            Some(addr) => format!("http://{addr}"),
            None => self.url(),
        }
    }

    /// Stop the listener, letting requests in flight finish.
    pub async fn shutdown(self) -> Result<(), ServerError> {
        self.stop_server.cancel();
        self.server.await??;
        Ok(())
    }

    /// Run until `signal` resolves, then shut down.
    pub async fn serve_until(self, signal: impl std::future::Future<Output = ()>) -> Result<(), ServerError> {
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

/// Why the server did not start, or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// A setting outside its range (the message names it and the range).
    #[error("{0}")]
    Config(String),
    #[error("cannot create data dir {}", .path.display())]
    DataDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot open database {}", .path.display())]
    Database {
        path: PathBuf,
        #[source]
        source: sqlx::Error,
    },
    #[error(transparent)]
    Token(#[from] auth::TokenError),
    #[error(transparent)]
    Tls(#[from] rlflow_tls::TlsError),
    #[error("cannot listen on {addr}")]
    Listen {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("the server stopped with an error")]
    Serve(#[from] std::io::Error),
    #[error("the server's task ended abnormally")]
    Task(#[from] tokio::task::JoinError),
}

/// `Ok` when `ok`, else the setting's message.
fn check(ok: bool, message: impl FnOnce() -> String) -> Result<(), ServerError> {
    if ok {
        Ok(())
    } else {
        Err(ServerError::Config(message()))
    }
}

/// `Ok` when `d` is in `[lo, hi]`, else a message naming `what` and the range in ms.
fn duration_in(what: &str, d: Duration, lo: Duration, hi: Duration) -> Result<(), ServerError> {
    check((lo..=hi).contains(&d), || {
        format!("invalid {what} {} ms (expected {} to {} ms)", d.as_millis(), lo.as_millis(), hi.as_millis())
    })
}

/// Open the database, bind, and serve in the background.
pub async fn start(cfg: ServerConfig) -> Result<RunningServer, ServerError> {
    duration_in("lease TTL", cfg.lease_ttl, MIN_LEASE_TTL, MAX_LEASE_TTL)?;
    check((MIN_MAX_CONNECTIONS..=MAX_MAX_CONNECTIONS).contains(&cfg.max_connections), || {
        format!(
            "invalid connection limit {} (expected {MIN_MAX_CONNECTIONS} to {MAX_MAX_CONNECTIONS})",
            cfg.max_connections
        )
    })?;
    duration_in("header-read timeout", cfg.header_read_timeout, MIN_HEADER_READ_TIMEOUT, MAX_HEADER_READ_TIMEOUT)?;
    duration_in("idle timeout", cfg.idle_timeout, MIN_IDLE_TIMEOUT, MAX_IDLE_TIMEOUT)?;
    check((MIN_MAX_SSE_STREAMS..=MAX_MAX_SSE_STREAMS).contains(&cfg.max_sse_streams), || {
        format!(
            "invalid event-stream limit {} (expected {MIN_MAX_SSE_STREAMS} to {MAX_MAX_SSE_STREAMS})",
            cfg.max_sse_streams
        )
    })?;
    check(cfg.allowed_hosts.len() <= hosts::MAX_ALLOWED_HOSTS, || {
        format!("{} allowed hosts (at most {})", cfg.allowed_hosts.len(), hosts::MAX_ALLOWED_HOSTS)
    })?;
    for h in &cfg.allowed_hosts {
        hosts::check_name(h).map_err(ServerError::Config)?;
    }
    let tls = match &cfg.tls {
        Some(files) => Some(tokio_rustls::TlsAcceptor::from(rlflow_tls::server_config(&files.cert, &files.key)?)),
        None => None,
    };
    let limits = Limits {
        max_connections: connection_limit(cfg.max_connections, fd_limit())?,
        header_read_timeout: cfg.header_read_timeout,
        idle_timeout: cfg.idle_timeout,
    };
    std::fs::create_dir_all(&cfg.data_dir)
        .map_err(|source| ServerError::DataDir { path: cfg.data_dir.clone(), source })?;
    let db_path = cfg.db_file.clone().unwrap_or_else(|| cfg.data_dir.join("rlflow.sqlite"));
    let db = db::Db::open(&db_path).await.map_err(|source| ServerError::Database { path: db_path.clone(), source })?;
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
        hosts: Arc::new(hosts::AllowedHosts::for_listen(cfg.listen, &cfg.allowed_hosts)),
        reads: http::Reads::for_listen(cfg.listen, cfg.public_reads),
        listings: Default::default(),
        tables_answered: Default::default(),
        turb_generation: Default::default(),
    };
    let grpc_state =
        grpc::GrpcState { queue: queue.clone(), defaults: cfg.defaults.clone(), closing: stop_server.clone() };
    let queue_svc = tonic::service::interceptor::InterceptedService::new(
        pb::queue_server::QueueServer::new(grpc::QueueService(grpc_state))
            .max_decoding_message_size(grpc::MAX_MESSAGE_BYTES),
        grpc::interceptor(token.clone()),
    );
    let streams = events::Streams::new(cfg.max_sse_streams, cfg.idle_timeout);
    let app = grpc_route(router::app(state).layer(axum::Extension(streams)), queue_svc);

    let listener = bind(cfg.listen).map_err(|source| ServerError::Listen { addr: cfg.listen, source })?;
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

    // With TLS, in-process workers reach the queue over clear-text loopback.
    let internal = match tls {
        Some(_) => {
            let at = SocketAddr::new(std::net::Ipv4Addr::LOCALHOST.into(), 0);
            Some(bind(at).map_err(|source| ServerError::Listen { addr: at, source })?)
        }
        None => None,
    };
    let internal_addr = internal.as_ref().map(|l| l.local_addr()).transpose()?;
    let server = {
        let stop = stop_server.clone();
        let main = serve(listener, app.clone(), limits, stop.clone(), tls.clone());
        let internal = internal.map(|l| serve(l, app, limits, stop, None));
        tokio::spawn(async move {
            match internal {
                Some(internal) => {
                    let (a, b) = tokio::join!(main, internal);
                    a.and(b)
                }
                None => main.await,
            }
        })
    };
    tracing::info!(
        %addr,
        db = %db_path.display(),
        max_connections = limits.max_connections,
        header_read_timeout_ms = limits.header_read_timeout.as_millis() as u64,
        idle_timeout_ms = limits.idle_timeout.as_millis() as u64,
        max_sse_streams = cfg.max_sse_streams,
        tls = tls.is_some(),
        "listening (REST and gRPC)"
    );

    Ok(RunningServer {
        addr,
        tls: tls.is_some(),
        internal_addr,
        token: token.secret().to_string(),
        token_source,
        queue,
        data_dir: cfg.data_dir,
        stop_server,
        server,
    })
}

/// Bind `addr` with a listen backlog of [`LISTEN_BACKLOG`] (tokio's `bind`
/// uses 128).
fn bind(addr: SocketAddr) -> std::io::Result<tokio::net::TcpListener> {
    let socket = if addr.is_ipv4() { tokio::net::TcpSocket::new_v4()? } else { tokio::net::TcpSocket::new_v6()? };
    #[cfg(unix)]
    socket.set_reuseaddr(true)?;
    socket.bind(addr)?;
    socket.listen(LISTEN_BACKLOG)
}

/// What [`serve`] enforces on every connection.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Open connections at most (already within the descriptor limit).
    pub max_connections: usize,
    /// HTTP/1: a request's headers must arrive within this.
    pub header_read_timeout: Duration,
    /// Nothing read, written or handled for this long: the connection is closed.
    pub idle_timeout: Duration,
}

/// The soft `RLIMIT_NOFILE` of this process; `None` if unlimited or unknown.
pub fn fd_limit() -> Option<u64> {
    #[cfg(unix)]
    {
        let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        // SAFETY: getrlimit writes one `rlimit` through a valid pointer.
        if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) } != 0 || r.rlim_cur == libc::RLIM_INFINITY {
            return None;
        }
        Some(r.rlim_cur)
    }
    #[cfg(not(unix))]
    None
}

/// The connection limit to use: `wanted`, lowered (and logged) to what a
/// descriptor limit of `fds` allows with [`FD_HEADROOM`] kept free; an
/// error if that leaves fewer than [`MIN_MAX_CONNECTIONS`].
pub fn connection_limit(wanted: usize, fds: Option<u64>) -> Result<usize, ServerError> {
    let Some(fds) = fds else { return Ok(wanted) };
    let allowed = usize::try_from(fds.saturating_sub(FD_HEADROOM)).unwrap_or(usize::MAX);
    if allowed >= wanted {
        return Ok(wanted);
    }
    check(allowed >= MIN_MAX_CONNECTIONS, || {
        format!(
            "the file-descriptor limit ({fds}, ulimit -n) leaves room for {allowed} connections, fewer than \
         {MIN_MAX_CONNECTIONS}: raise it to at least {}",
            MIN_MAX_CONNECTIONS as u64 + FD_HEADROOM
        )
    })?;
    tracing::warn!(
        wanted,
        max_connections = allowed,
        fd_limit = fds,
        "connection limit lowered to fit the file-descriptor limit (ulimit -n) with {FD_HEADROOM} to spare"
    );
    Ok(allowed)
}

/// Logs an event at most once per [`LOG_EVERY`], counting the others.
#[derive(Debug, Default)]
struct Throttle {
    last: Option<tokio::time::Instant>,
    suppressed: u64,
}

impl Throttle {
    /// `Some(n)`: log now, `n` were not logged since the last time.
    fn ready(&mut self) -> Option<u64> {
        let now = tokio::time::Instant::now();
        if self.last.is_some_and(|t| now.duration_since(t) < LOG_EVERY) {
            self.suppressed += 1;
            return None;
        }
        self.last = Some(now);
        Some(std::mem::take(&mut self.suppressed))
    }
}

/// Errors of `accept` that concern one client, not the listener.
fn is_connection_error(e: &std::io::Error) -> bool {
    use std::io::ErrorKind::*;
    matches!(e.kind(), ConnectionRefused | ConnectionAborted | ConnectionReset | Interrupted)
}

/// Accept and serve connections on `listener` until `stop` is cancelled,
/// then let every open connection finish (a graceful shutdown: requests in
/// flight complete, idle connections close, event streams end on `stop`).
///
/// At most `limits.max_connections` are open: while at the limit the loop
/// does not call `accept`, so new connections wait in the kernel's listen
/// backlog (and are served as others close) rather than taking descriptors
/// from the ones being served; past the backlog the kernel drops their
/// SYNs and the clients retry. An accept error that is not the client's
/// (EMFILE, when something else used the headroom) pauses the loop for
/// [`ACCEPT_ERROR_BACKOFF`] and is logged at most once per [`LOG_EVERY`].
pub async fn serve(
    listener: tokio::net::TcpListener,
    app: Router,
    limits: Limits,
    stop: CancellationToken,
    tls: Option<tokio_rustls::TlsAcceptor>,
) -> std::io::Result<()> {
    use hyper_util::rt::{TokioExecutor, TokioTimer};

    let open = Arc::new(tokio::sync::Semaphore::new(limits.max_connections));
    let mut builder = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new());
    // While the protocol is being detected the HTTP/1 side reads, so this
    // also bounds a connection that sends nothing at all.
    builder.http1().timer(TokioTimer::new()).header_read_timeout(limits.header_read_timeout);
    builder
        .http2()
        .timer(TokioTimer::new())
        // As axum::serve (HTTP/2 websockets).
        .enable_connect_protocol()
        .keep_alive_interval(limits.idle_timeout / 2)
        .keep_alive_timeout(limits.idle_timeout / 2);
    let builder = Arc::new(builder);
    let mut at_limit = Throttle::default();
    let mut accept_errors = Throttle::default();
    'accept: loop {
        if open.available_permits() == 0 {
            if let Some(more) = at_limit.ready() {
                tracing::warn!(
                    max_connections = limits.max_connections,
                    times_not_logged = more,
                    "connection limit reached: new connections wait in the listen backlog"
                );
            }
        }
        let permit = tokio::select! {
            p = open.clone().acquire_owned() => p.expect("the semaphore is never closed"),
            _ = stop.cancelled() => break,
        };
        let (stream, peer) = loop {
            tokio::select! {
                r = listener.accept() => match r {
                    Ok(conn) => break conn,
                    Err(e) if is_connection_error(&e) => continue,
                    Err(e) => {
                        if let Some(more) = accept_errors.ready() {
                            tracing::error!(error = %e, times_not_logged = more, "accept error");
                        }
                        tokio::select! {
                            _ = tokio::time::sleep(ACCEPT_ERROR_BACKOFF) => {}
                            _ = stop.cancelled() => break 'accept,
                        }
                    }
                },
                _ = stop.cancelled() => break 'accept,
            }
        };
        tracing::trace!(%peer, "connection accepted");
        let (builder, app, stop, tls) = (builder.clone(), app.clone(), stop.clone(), tls.clone());
        tokio::spawn(async move {
            match tls {
                None => serve_connection(&builder, stream, app, limits.idle_timeout, stop).await,
                Some(tls) => {
                    if let Some(stream) = handshake(&tls, stream, limits.header_read_timeout).await {
                        serve_connection(&builder, stream, app, limits.idle_timeout, stop).await;
                    }
                }
            }
            drop(permit);
        });
    }
    // Refuse new connections at once, then wait for the open ones: each
    // holds a permit until its task ends.
    drop(listener);
    let all = u32::try_from(limits.max_connections).unwrap_or(u32::MAX);
    let _ = open.acquire_many(all).await;
    Ok(())
}

/// What the idle deadline of one connection sees: when a byte was last
/// read or written, and how many requests are being handled (a handler
/// waiting for the client to send its body does not count).
#[derive(Debug)]
struct Activity {
    born: std::time::Instant,
    /// Milliseconds since `born` of the last read or write.
    last: std::sync::atomic::AtomicU64,
    busy: std::sync::atomic::AtomicIsize,
}

impl Activity {
    fn new() -> Self {
        Self {
            born: std::time::Instant::now(),
            last: std::sync::atomic::AtomicU64::new(0),
            busy: std::sync::atomic::AtomicIsize::new(0),
        }
    }

    fn touch(&self) {
        self.last.store(self.born.elapsed().as_millis() as u64, std::sync::atomic::Ordering::Relaxed);
    }

    fn add_busy(&self, n: isize) {
        self.busy.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
    }

    fn is_busy(&self) -> bool {
        self.busy.load(std::sync::atomic::Ordering::Relaxed) > 0
    }

    /// When the connection becomes idle if nothing happens meanwhile.
    fn deadline(&self, idle: Duration) -> tokio::time::Instant {
        let last = Duration::from_millis(self.last.load(std::sync::atomic::Ordering::Relaxed));
        tokio::time::Instant::from_std(self.born + last + idle)
    }
}

/// A stream that records its reads and writes in an [`Activity`].
struct Tracked<T> {
    io: T,
    activity: Arc<Activity>,
}

impl<T: tokio::io::AsyncRead + Unpin> tokio::io::AsyncRead for Tracked<T> {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let r = std::pin::Pin::new(&mut self.io).poll_read(cx, buf);
        if buf.filled().len() > before {
            self.activity.touch();
        }
        r
    }
}

impl<T: tokio::io::AsyncWrite + Unpin> tokio::io::AsyncWrite for Tracked<T> {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        let r = std::pin::Pin::new(&mut self.io).poll_write(cx, buf);
        if matches!(r, std::task::Poll::Ready(Ok(n)) if n > 0) {
            self.activity.touch();
        }
        r
    }

    fn poll_write_vectored(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> std::task::Poll<std::io::Result<usize>> {
        let r = std::pin::Pin::new(&mut self.io).poll_write_vectored(cx, bufs);
        if matches!(r, std::task::Poll::Ready(Ok(n)) if n > 0) {
            self.activity.touch();
        }
        r
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

/// A request body that, while its reader waits for the client, takes its
/// request out of the busy count: a client that stops in the middle of a
/// body is idle, not being served.
struct TrackedBody {
    body: hyper::body::Incoming,
    activity: Arc<Activity>,
    waiting: bool,
}

impl TrackedBody {
    fn set_waiting(&mut self, waiting: bool) {
        if self.waiting != waiting {
            self.waiting = waiting;
            self.activity.add_busy(if waiting { -1 } else { 1 });
        }
    }
}

impl Drop for TrackedBody {
    fn drop(&mut self) {
        self.set_waiting(false);
    }
}

impl hyper::body::Body for TrackedBody {
    type Data = hyper::body::Bytes;
    type Error = hyper::Error;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<hyper::body::Frame<Self::Data>, Self::Error>>> {
        let r = std::pin::Pin::new(&mut self.body).poll_frame(cx);
        let pending = r.is_pending();
        self.set_waiting(pending);
        r
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> hyper::body::SizeHint {
        self.body.size_hint()
    }
}

/// Counts one request as being handled while it lives.
struct Busy(Arc<Activity>);

impl Busy {
    fn new(activity: &Arc<Activity>) -> Self {
        activity.add_busy(1);
        Self(activity.clone())
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        self.0.add_busy(-1);
    }
}

/// What a clear-text request to the TLS port is answered, before the
/// connection is closed: a client pointed at `http://` learns why.
fn plain_to_tls() -> String {
    let body = r#"{"error":"this port speaks TLS: use https:// (a clear-text http:// request was sent)"}"#;
    format!(
        "HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\nconnection: close\r\ncontent-length: {}\r\n\r\n{body}",
        body.len()
    )
}

/// The TLS side of one connection: its handshake within `timeout` (the
/// header-read timeout bounds a silent client here too). A connection
/// whose first byte is not a TLS handshake record is answered
/// [`plain_to_tls`] in clear and closed.
async fn handshake(
    tls: &tokio_rustls::TlsAcceptor,
    stream: tokio::net::TcpStream,
    timeout: Duration,
) -> Option<tokio_rustls::server::TlsStream<tokio::net::TcpStream>> {
    use tokio::io::AsyncWriteExt;
    let mut first = [0u8; 1];
    let n = tokio::time::timeout(timeout, stream.peek(&mut first)).await.ok()?.ok()?;
    if n == 0 {
        return None;
    }
    if first[0] != rlflow_tls::HANDSHAKE_RECORD {
        let mut stream = stream;
        let _ = tokio::time::timeout(timeout, stream.write_all(plain_to_tls().as_bytes())).await;
        let _ = stream.shutdown().await;
        return None;
    }
    match tokio::time::timeout(timeout, tls.accept(stream)).await {
        Ok(Ok(s)) => Some(s),
        Ok(Err(e)) => {
            tracing::debug!(error = %e, "TLS handshake failed");
            None
        }
        Err(_) => None,
    }
}

/// Serve one connection (HTTP/1.1 or HTTP/2, detected) until it ends, is
/// idle for `idle`, or has shut down gracefully after `stop`.
async fn serve_connection<S>(
    builder: &hyper_util::server::conn::auto::Builder<hyper_util::rt::TokioExecutor>,
    stream: S,
    app: Router,
    idle: Duration,
    stop: CancellationToken,
) where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    use tower::ServiceExt;

    let activity = Arc::new(Activity::new());
    let io = hyper_util::rt::TokioIo::new(Tracked { io: stream, activity: activity.clone() });
    let service = {
        let activity = activity.clone();
        hyper::service::service_fn(move |req: axum::http::Request<hyper::body::Incoming>| {
            let busy = Busy::new(&activity);
            let req =
                req.map(|body| axum::body::Body::new(TrackedBody { body, activity: activity.clone(), waiting: false }));
            let response = app.clone().oneshot(req);
            async move {
                let r = response.await;
                drop(busy);
                r
            }
        })
    };
    let conn = builder.serve_connection_with_upgrades(io, service);
    tokio::pin!(conn);
    let mut closing = false;
    loop {
        tokio::select! {
            r = conn.as_mut() => {
                if let Err(e) = r {
                    tracing::debug!(error = %e, "connection ended");
                }
                return;
            }
            _ = stop.cancelled(), if !closing => {
                closing = true;
                conn.as_mut().graceful_shutdown();
            }
            _ = tokio::time::sleep_until(activity.deadline(idle)) => {
                if activity.is_busy() {
                    // A handler is working on it: not idle; look again later.
                    activity.touch();
                } else if activity.deadline(idle) <= tokio::time::Instant::now() {
                    tracing::debug!(idle_ms = idle.as_millis() as u64, "closing an idle connection");
                    return;
                }
            }
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_connection_limit_fits_the_descriptor_limit() {
        assert_eq!(connection_limit(1024, None).unwrap(), 1024);
        assert_eq!(connection_limit(1024, Some(1 << 20)).unwrap(), 1024);
        assert_eq!(connection_limit(1024, Some(512)).unwrap(), 512 - FD_HEADROOM as usize);
        assert_eq!(connection_limit(1024, Some(256)).unwrap(), 192);
        let e = connection_limit(1024, Some(70)).unwrap_err().to_string();
        assert!(e.contains("70") && e.contains(&(MIN_MAX_CONNECTIONS as u64 + FD_HEADROOM).to_string()), "{e}");
        assert!(fd_limit().is_none_or(|n| n > 0));
    }

    #[test]
    fn the_defaults_are_within_their_bounds() {
        assert!((MIN_MAX_CONNECTIONS..=MAX_MAX_CONNECTIONS).contains(&DEFAULT_MAX_CONNECTIONS));
        assert!((MIN_HEADER_READ_TIMEOUT..=MAX_HEADER_READ_TIMEOUT).contains(&DEFAULT_HEADER_READ_TIMEOUT));
        assert!((MIN_IDLE_TIMEOUT..=MAX_IDLE_TIMEOUT).contains(&DEFAULT_IDLE_TIMEOUT));
        assert!((MIN_MAX_SSE_STREAMS..=MAX_MAX_SSE_STREAMS).contains(&DEFAULT_MAX_SSE_STREAMS));
        // A quiet event stream is not idle: its keep-alive comes first.
        assert!(events::KEEP_ALIVE < DEFAULT_IDLE_TIMEOUT / 2);
    }

    // Event streams cannot crowd out the workers' connections.
    const _: () = assert!(DEFAULT_MAX_SSE_STREAMS < DEFAULT_MAX_CONNECTIONS / 4);

    #[tokio::test]
    async fn accept_errors_are_logged_at_most_once_a_second() {
        let mut t = Throttle::default();
        assert_eq!(t.ready(), Some(0));
        for _ in 0..19 {
            assert_eq!(t.ready(), None);
        }
        tokio::time::sleep(LOG_EVERY).await;
        assert_eq!(t.ready(), Some(19));
        assert_eq!(t.ready(), None);
    }

    #[tokio::test]
    async fn event_streams_past_the_limit_are_answered_503() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = ServerConfig::new("127.0.0.1:0".parse().unwrap(), dir.path().to_path_buf());
        cfg.token = Some("a-test-token-of-16-bytes".into());
        cfg.max_sse_streams = 2;
        let server = start(cfg).await.unwrap();
        let addr = server.addr;
        let open = |_| async move {
            use tokio::io::{AsyncReadExt, AsyncWriteExt};
            let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
            s.write_all(b"GET /api/v1/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n").await.unwrap();
            let mut head = vec![0u8; 4096];
            let n = s.read(&mut head).await.unwrap();
            (String::from_utf8_lossy(&head[..n]).into_owned(), s)
        };
        let (a, _keep_a) = open(0).await;
        let (b, _keep_b) = open(1).await;
        let (c, _) = open(2).await;
        assert!(a.starts_with("HTTP/1.1 200") && b.starts_with("HTTP/1.1 200"), "{a}\n{b}");
        assert!(c.starts_with("HTTP/1.1 503") && c.contains(r#"{"error":"too many event streams (at most 2)"#), "{c}");
        // Graceful shutdown ends the open streams and returns.
        tokio::time::timeout(Duration::from_secs(10), server.shutdown()).await.unwrap().unwrap();
    }
}
