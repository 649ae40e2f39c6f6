//! What every HTTP handler shares: the state it reaches ([`AppState`]), the
//! one error type whose variants become responses ([`ApiError`]), the JSON
//! body extractor that answers in that shape ([`ApiJson`]) and the proof of
//! a bearer token ([`Authorized`]). Its own module so that the REST
//! handlers, the event stream and the import check all depend on it and not
//! on each other.

use std::path::PathBuf;
use std::sync::Arc;

use axum::body::Body;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::{header, request::Parts, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use rlflow_api::ErrorBody;
use rlflow_core::spec::TrainOptions;

use crate::auth::Token;
use crate::queue::{self, Queue};
use crate::table::Tables;

/// Largest JSON body accepted.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// What every handler can reach.
#[derive(Debug, Clone)]
pub struct AppState {
    pub queue: Queue,
    pub token: Arc<Token>,
    /// Reporting options of experiments that do not set them.
    pub defaults: TrainOptions,
    pub tables: Tables,
    pub data_dir: PathBuf,
    /// Cancelled when the server shuts down: ends the event streams.
    pub shutdown: tokio_util::sync::CancellationToken,
    /// The `Host` names the REST API answers to ([`crate::hosts`]).
    pub hosts: Arc<crate::hosts::AllowedHosts>,
    /// Whether reads need the token too ([`Reads`]).
    pub reads: Reads,
    /// Answers of the experiment list, by `(cursor, limit)`, while nothing changed.
    pub listings: Arc<Answers<(i64, u32)>>,
    /// Table 3's answers, by variant, while nothing changed (apart from the
    /// list's: a table whose baselines are being computed must not hold up
    /// the list).
    pub tables_answered: Arc<Answers<rlflow_core::spec::Variant>>,
    /// The server's generation of its TURB record, for workers that ask
    /// before it exists.
    pub turb_generation: crate::dataset::TurbGeneration,
}

/// Answers of a read (JSON bytes) by key, each with the queue's
/// [`Queue::seq`] it was read at: while no write commits, an answer is
/// read and serialised once however many clients ask (a dashboard per user,
/// scripts polling the same page). One lock: clients that miss together
/// wait for one reading instead of making one each.
#[derive(Debug)]
pub struct Answers<K>(tokio::sync::Mutex<std::collections::HashMap<K, (u64, axum::body::Bytes)>>);

impl<K> Default for Answers<K> {
    fn default() -> Self {
        Self(tokio::sync::Mutex::new(std::collections::HashMap::new()))
    }
}

/// Answers kept at most; past it the cache starts again empty.
pub const MAX_CACHED_ANSWERS: usize = 256;

impl<K: std::hash::Hash + Eq> Answers<K> {
    /// The answer for `key` at the queue's current change, from the cache
    /// or from `read` (then kept). The change is taken before reading, so
    /// an answer is never kept under a change newer than what it holds.
    pub async fn get_or_read<F, Fut>(&self, queue: &Queue, key: K, read: F) -> Result<axum::body::Bytes, ApiError>
    where
        F: FnOnce() -> Fut,
        Fut: std::future::Future<Output = Result<axum::body::Bytes, ApiError>>,
    {
        let mut pages = self.0.lock().await;
        let seq = queue.seq();
        if let Some((at, bytes)) = pages.get(&key) {
            if *at == seq {
                return Ok(bytes.clone());
            }
        }
        let bytes = read().await?;
        if pages.len() >= MAX_CACHED_ANSWERS {
            pages.clear();
        }
        pages.insert(key, (seq, bytes.clone()));
        Ok(bytes)
    }
}

/// Who may read: models, checkpoints, curves, specs, events, the table and
/// the TURB dataset. Writes always need the token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reads {
    /// Anyone who reaches the port.
    Public,
    /// Only requests that carry the token; the dashboard page, `health` and
    /// the OpenAPI document stay open (they hold no data).
    Token,
}

impl Reads {
    /// A server on a loopback address serves its reads to anyone who can
    /// reach it (its own host); one that listens beyond loopback keeps them
    /// behind the token unless `public_reads` says otherwise.
    pub fn for_listen(listen: std::net::SocketAddr, public_reads: bool) -> Self {
        if public_reads || listen.ip().is_loopback() {
            Reads::Public
        } else {
            Reads::Token
        }
    }
}

/// The paths a [`Reads::Token`] server answers without the token.
pub const OPEN_PATHS: [&str; 3] = ["/", "/api/v1/health", "/api/v1/openapi.json"];

/// The middleware of [`Reads`]: a `GET` or `HEAD` outside [`OPEN_PATHS`]
/// without the token is answered 401 before it reaches its handler. Other
/// methods are writes, whose handlers ask for [`Authorized`] themselves.
pub async fn reads_guard(
    axum::extract::State(st): axum::extract::State<AppState>,
    req: Request,
    next: axum::middleware::Next,
) -> Response {
    let read = req.method() == axum::http::Method::GET || req.method() == axum::http::Method::HEAD;
    if st.reads == Reads::Token && read && !OPEN_PATHS.contains(&req.uri().path()) {
        let headers = req.headers().get_all(header::AUTHORIZATION).iter().map(|v| v.to_str().ok());
        if !st.token.accepts_headers(headers) {
            return ApiError::ReadsNeedToken.into_response();
        }
    }
    next.run(req).await
}

/// Every way a request can fail.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("missing or wrong bearer token")]
    Unauthorized,
    #[error(
        "missing or wrong bearer token: this server listens beyond loopback and keeps its reads behind the token \
         (send `Authorization: Bearer TOKEN`, or start the server with --public-reads)"
    )]
    ReadsNeedToken,
    #[error("{0}")]
    BadRequest(String),
    #[error("{0}")]
    Invalid(String),
    #[error("{message}")]
    Rejected { status: StatusCode, message: String },
    #[error("{0} not found")]
    NotFound(String),
    /// A limit of the server is reached (503): try again later.
    #[error("{0}")]
    Unavailable(String),
    #[error(transparent)]
    Queue(queue::Error),
    #[error("internal error")]
    Internal(String),
}

impl From<queue::Error> for ApiError {
    fn from(e: queue::Error) -> Self {
        match e {
            queue::Error::NotFound(what) => ApiError::NotFound(what),
            queue::Error::Invalid(why) => ApiError::Invalid(why),
            e => ApiError::Queue(e),
        }
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        // docs/contract.md: a malformed or invalid body answers 400 or 422, so an
        // oversize body is a 400 that says why, rather than a bare 413.
        match r.status() {
            StatusCode::PAYLOAD_TOO_LARGE => ApiError::Rejected {
                status: StatusCode::BAD_REQUEST,
                message: format!("request body too large (at most {MAX_BODY_BYTES} bytes)"),
            },
            status => ApiError::Rejected { status, message: r.body_text() },
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = match &self {
            ApiError::Unauthorized | ApiError::ReadsNeedToken => StatusCode::UNAUTHORIZED,
            ApiError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ApiError::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::Rejected { status, .. } => *status,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Queue(
                queue::Error::LeaseLost { .. } | queue::Error::Cancelled(_) | queue::Error::Conflict(_),
            ) => StatusCode::CONFLICT,
            ApiError::Queue(_) | ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        let message = match &self {
            ApiError::Queue(queue::Error::Db(e)) => {
                tracing::error!(error = %e, "database error");
                "internal error".to_string()
            }
            ApiError::Queue(e @ queue::Error::Corrupt(_)) => {
                tracing::error!(error = %e, "database error");
                "internal error".to_string()
            }
            ApiError::Internal(e) => {
                tracing::error!(error = %e, "internal error");
                "internal error".to_string()
            }
            e => e.to_string(),
        };
        let mut resp = (status, Json(ErrorBody { error: message })).into_response();
        if status == StatusCode::UNAUTHORIZED {
            resp.headers_mut().insert(header::WWW_AUTHENTICATE, header::HeaderValue::from_static("Bearer"));
        }
        resp
    }
}

/// `Json` whose rejections answer in our JSON error shape, for bodies of at
/// most `LIMIT` bytes ([`MAX_BODY_BYTES`] unless a route says otherwise).
#[derive(Debug)]
pub struct ApiJson<T, const LIMIT: usize = MAX_BODY_BYTES>(pub T);

/// How much of an oversize body is read and discarded before answering.
///
/// A server that answers and closes while the client is still sending makes
/// the client fail with a broken pipe instead of reading the 400 and its
/// message; draining (up to this cap) lets the answer arrive.
const DRAIN_CAP_BYTES: usize = 16 * 1024 * 1024;

impl<S: Send + Sync, T: serde::de::DeserializeOwned, const LIMIT: usize> FromRequest<S> for ApiJson<T, LIMIT> {
    type Rejection = ApiError;
    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        use tokio_stream::StreamExt;
        let (parts, body) = req.into_parts();
        let mut chunks = body.into_data_stream();
        let mut kept = Vec::new();
        let mut seen = 0usize;
        while let Some(chunk) = chunks.next().await {
            let chunk = chunk.map_err(|e| ApiError::BadRequest(format!("could not read the request body: {e}")))?;
            seen += chunk.len();
            if seen <= LIMIT {
                kept.extend_from_slice(&chunk);
            } else if seen > DRAIN_CAP_BYTES.max(LIMIT) {
                break;
            }
        }
        if seen > LIMIT {
            return Err(ApiError::BadRequest(format!("request body too large (at most {LIMIT} bytes)")));
        }
        let req = Request::from_parts(parts, Body::from(kept));
        Ok(ApiJson(Json::<T>::from_request(req, state).await?.0))
    }
}

/// Proof that the request carried the token; extracted before any body.
#[derive(Debug)]
pub struct Authorized;

impl FromRequestParts<AppState> for Authorized {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let headers = parts.headers.get_all(header::AUTHORIZATION).iter().map(|v| v.to_str().ok());
        if state.token.accepts_headers(headers) {
            Ok(Authorized)
        } else {
            Err(ApiError::Unauthorized)
        }
    }
}

pub(crate) async fn not_found(req: Request) -> ApiError {
    ApiError::NotFound(format!("path {}", req.uri().path()))
}
