//! The REST API of CONTRACT.md (JSON under `/api/v1`) and the dashboard.
//!
//! [`app`] builds the router from an [`AppState`], so tests drive it with
//! `oneshot` and no port. Errors become responses in one place
//! ([`ApiError`]): bad input answers 400/422 with `{"error": message}`,
//! and database details never leave the log.

use std::path::PathBuf;
use std::sync::Arc;

use axum::body::Body;
use axum::extract::rejection::JsonRejection;
use axum::extract::{DefaultBodyLimit, FromRequest, FromRequestParts, Path, Request, State};
use axum::http::{header, request::Parts, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{json, Value};

use crate::auth::Token;
use crate::queue::{self, JobOptions, Queue};
use crate::spec::{self, Submission};
use crate::table::Tables;

/// Largest JSON body accepted.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// What every handler can reach.
#[derive(Debug, Clone)]
pub struct AppState {
    pub queue: Queue,
    pub token: Arc<Token>,
    pub defaults: JobOptions,
    pub tables: Tables,
    pub data_dir: PathBuf,
    /// Cancelled when the server shuts down: ends the event streams.
    pub shutdown: tokio_util::sync::CancellationToken,
}

/// Every way a request can fail.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("missing or wrong bearer token")]
    Unauthorized,
    #[error("{0}")]
    BadRequest(String),
    #[error("{0}")]
    Invalid(String),
    #[error("{message}")]
    Rejected { status: StatusCode, message: String },
    #[error("{0} not found")]
    NotFound(String),
    #[error(transparent)]
    Queue(queue::Error),
    #[error("internal error")]
    Internal(String),
}

impl From<queue::Error> for ApiError {
    fn from(e: queue::Error) -> Self {
        match e {
            queue::Error::NotFound(what) => ApiError::NotFound(what),
            e => ApiError::Queue(e),
        }
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        // CONTRACT.md: a malformed or invalid body answers 400 or 422, so an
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
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ApiError::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::Rejected { status, .. } => *status,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::Queue(queue::Error::LeaseLost { .. } | queue::Error::Cancelled(_)) => StatusCode::CONFLICT,
            ApiError::Queue(_) | ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        let message = match &self {
            ApiError::Queue(queue::Error::Db(e)) => {
                tracing::error!(error = %e, "database error");
                "internal error".to_string()
            }
            ApiError::Internal(e) => {
                tracing::error!(error = %e, "internal error");
                "internal error".to_string()
            }
            e => e.to_string(),
        };
        let mut resp = (status, Json(json!({ "error": message }))).into_response();
        if status == StatusCode::UNAUTHORIZED {
            resp.headers_mut().insert(header::WWW_AUTHENTICATE, header::HeaderValue::from_static("Bearer"));
        }
        resp
    }
}

/// `Json` whose rejections answer in our JSON error shape.
#[derive(Debug)]
pub struct ApiJson<T>(pub T);

/// How much of an oversize body is read and discarded before answering.
///
/// A server that answers and closes while the client is still sending makes
/// the client fail with a broken pipe instead of reading the 400 and its
/// message; draining (up to this cap) lets the answer arrive.
const DRAIN_CAP_BYTES: usize = 16 * 1024 * 1024;

impl<S: Send + Sync, T: serde::de::DeserializeOwned> FromRequest<S> for ApiJson<T> {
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
            if seen <= MAX_BODY_BYTES {
                kept.extend_from_slice(&chunk);
            } else if seen > DRAIN_CAP_BYTES {
                break;
            }
        }
        if seen > MAX_BODY_BYTES {
            return Err(ApiError::BadRequest(format!("request body too large (at most {MAX_BODY_BYTES} bytes)")));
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
        let header = parts.headers.get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
        if state.token.accepts_header(header) {
            Ok(Authorized)
        } else {
            Err(ApiError::Unauthorized)
        }
    }
}

/// The REST router (the gRPC services are added beside it in `lib.rs`).
pub fn app(state: AppState) -> Router {
    Router::new()
        .route("/", get(dashboard))
        .route("/api/v1/health", get(health))
        .route("/api/v1/openapi.json", get(openapi))
        .route("/api/v1/experiments", get(experiments_list).post(experiments_create))
        .route("/api/v1/experiments/{id}", get(experiments_get))
        .route("/api/v1/experiments/{id}/curves", get(experiments_curves))
        .route("/api/v1/experiments/{id}/cancel", post(experiments_cancel))
        .route("/api/v1/jobs/{id}", get(jobs_get))
        .route("/api/v1/jobs/{id}/model", get(jobs_model))
        .route("/api/v1/jobs/{id}/checkpoint", get(jobs_checkpoint))
        .route("/api/v1/table", get(table_get))
        .route("/api/v1/events", get(crate::events::events))
        .route("/api/v1/datasets/turb", get(dataset_turb))
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(state)
}

async fn not_found(req: Request) -> ApiError {
    ApiError::NotFound(format!("path {}", req.uri().path()))
}

async fn dashboard() -> Html<&'static str> {
    Html(include_str!("../assets/dashboard.html"))
}

async fn health() -> Json<Value> {
    Json(json!({ "status": "ok" }))
}

async fn openapi() -> Json<Value> {
    Json(crate::openapi::document())
}

fn parse_id(what: &str, raw: &str) -> Result<i64, ApiError> {
    raw.parse().map_err(|_| ApiError::BadRequest(format!("{what} id {raw:?} is not an integer")))
}

/// Overrides in a body: `{"v": 0.5, "dt": "0.01"}` (applied in key order) or
/// `["v=0.5", "dt=0.01"]` (applied in list order).
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum OverridesBody {
    List(Vec<String>),
    Map(serde_json::Map<String, Value>),
}

impl OverridesBody {
    fn pairs(self) -> Result<Vec<(String, String)>, ApiError> {
        match self {
            OverridesBody::List(items) => items
                .into_iter()
                .map(|s| match s.split_once('=') {
                    Some((k, v)) => Ok((k.trim().to_string(), v.trim().to_string())),
                    None => Err(ApiError::Invalid(format!("override {s:?} is not KEY=VALUE"))),
                })
                .collect(),
            OverridesBody::Map(m) => m
                .into_iter()
                .map(|(k, v)| match v {
                    Value::String(s) => Ok((k, s)),
                    Value::Number(n) => Ok((k, n.to_string())),
                    Value::Bool(b) => Ok((k, b.to_string())),
                    other => Err(ApiError::Invalid(format!("override {k:?} has a non-scalar value {other}"))),
                })
                .collect(),
        }
    }
}

/// `POST /api/v1/experiments`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SubmitBody {
    algo: String,
    env: String,
    seeds: i64,
    episodes: Option<i64>,
    overrides: Option<OverridesBody>,
    curve_every: Option<i64>,
    checkpoint_every: Option<i64>,
    eval_episodes: Option<i64>,
}

async fn experiments_create(
    _: Authorized,
    State(st): State<AppState>,
    ApiJson(body): ApiJson<SubmitBody>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    let s = Submission {
        algo: body.algo,
        env: body.env,
        seeds: body.seeds,
        episodes: body.episodes,
        overrides: body.overrides.map(OverridesBody::pairs).transpose()?.unwrap_or_default(),
        curve_every: body.curve_every,
        checkpoint_every: body.checkpoint_every,
        eval_episodes: body.eval_episodes,
    };
    let e = spec::validate(&s, &st.defaults).map_err(|e| ApiError::Invalid(e.0))?;
    let (experiment_id, jobs) = st.queue.submit(&e).await?;
    tracing::info!(experiment.id = experiment_id, algo = %e.algo, env = %e.env, seeds = e.seeds, "submitted");
    Ok((StatusCode::CREATED, Json(json!({ "experiment_id": experiment_id, "jobs": jobs }))))
}

async fn experiments_list(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let all = st.queue.experiments().await?;
    Ok(Json(json!({ "experiments": all })))
}

async fn experiments_get(State(st): State<AppState>, Path(id): Path<String>) -> Result<Json<Value>, ApiError> {
    let e = st.queue.experiment(parse_id("experiment", &id)?).await?;
    Ok(Json(serde_json::to_value(e).map_err(|e| ApiError::Internal(e.to_string()))?))
}

async fn experiments_curves(State(st): State<AppState>, Path(id): Path<String>) -> Result<Json<Value>, ApiError> {
    let id = parse_id("experiment", &id)?;
    let jobs = st.queue.curves(id).await?;
    Ok(Json(json!({ "experiment_id": id, "jobs": jobs })))
}

async fn experiments_cancel(
    _: Authorized,
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let id = parse_id("experiment", &id)?;
    let n = st.queue.cancel_experiment(id).await?;
    tracing::info!(experiment.id = id, jobs = n, "cancelled");
    Ok(Json(json!({ "experiment_id": id, "cancelled_jobs": n })))
}

async fn jobs_get(State(st): State<AppState>, Path(id): Path<String>) -> Result<Json<Value>, ApiError> {
    let j = st.queue.job(parse_id("job", &id)?).await?;
    Ok(Json(serde_json::to_value(j).map_err(|e| ApiError::Internal(e.to_string()))?))
}

fn octets(bytes: Vec<u8>, filename: String) -> Response {
    (
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_string()),
            (header::CONTENT_DISPOSITION, format!("attachment; filename=\"{filename}\"")),
        ],
        bytes,
    )
        .into_response()
}

async fn jobs_model(State(st): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let id = parse_id("job", &id)?;
    let bytes = st.queue.model(id).await?;
    Ok(octets(bytes, format!("job-{id}.model")))
}

async fn jobs_checkpoint(State(st): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let id = parse_id("job", &id)?;
    let (episodes, bytes) =
        st.queue.checkpoint(id).await?.ok_or_else(|| ApiError::NotFound(format!("checkpoint of job {id}")))?;
    let mut r = octets(bytes, format!("job-{id}-{episodes}.ckpt"));
    r.headers_mut().insert("x-episodes-done", episodes.into());
    Ok(r)
}

async fn table_get(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let t = st.tables.table(&st.queue).await.map_err(ApiError::from)?;
    Ok(Json(serde_json::to_value(t).map_err(|e| ApiError::Internal(e.to_string()))?))
}

/// The TURB dataset file, for remote workers (they check its sha256).
async fn dataset_turb(State(st): State<AppState>) -> Result<Response, ApiError> {
    let dir = st.data_dir.clone();
    let found = tokio::task::spawn_blocking(move || crate::dataset::turb_file(&dir))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    let Some(file) = found else {
        return Err(ApiError::NotFound("TURB dataset on this server".into()));
    };
    let f = tokio::fs::File::open(&file.path).await.map_err(|e| ApiError::Internal(e.to_string()))?;
    let len = f.metadata().await.map_err(|e| ApiError::Internal(e.to_string()))?.len();
    let body = Body::from_stream(tokio_util::io::ReaderStream::new(f));
    let mut r = Response::new(body);
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, header::HeaderValue::from_static("application/octet-stream"));
    h.insert(header::CONTENT_LENGTH, len.into());
    if let Ok(v) = header::HeaderValue::from_str(&file.sha256) {
        h.insert("x-sha256", v);
    }
    Ok(r)
}

#[cfg(test)]
mod tests;
