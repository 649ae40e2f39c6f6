//! The REST API (JSON under `/api/v1`, see docs/contract.md) and the dashboard.
//!
//! Every handler takes and returns the types of the `rlflow-api` crate, and
//! carries a `#[utoipa::path]` that documents its statuses; [`routes`] lists
//! them once, and [`crate::router`] builds both the router and the OpenAPI
//! document from that list. Errors become responses in one place
//! ([`ApiError`]): bad input answers 400/422 with `{"error": message}`, and
//! database details never leave the log.

use axum::body::Body;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::Json;
use rlflow_api::{
    BaselineList, CancelResponse, Curves, ErrorBody, ExperimentList, ExperimentListing, ExperimentPage, ExperimentView,
    Health, ImportRequest, ImportResponse, JobView, PageQuery, RetryResponse, SubmitRequest, SubmitResponse,
    SweepResults, Table, TableQuery, MAX_IMPORT_BYTES, MAX_PAGE,
};

use crate::http::{ApiError, ApiJson, AppState, Authorized};

/// The dashboard: one self-contained page over this API.
#[utoipa::path(get, path = "/", tag = "dashboard",
    responses((status = 200, description = "the dashboard page", content_type = "text/html", body = String)))]
pub async fn dashboard() -> Html<&'static str> {
    Html(include_str!("../assets/dashboard.html"))
}

/// Liveness.
#[utoipa::path(get, path = "/api/v1/health", responses((status = 200, description = "the server is up", body = Health)))]
pub async fn health() -> Json<Health> {
    Json(Health { status: "ok".into() })
}

fn parse_id(what: &str, raw: &str) -> Result<i64, ApiError> {
    raw.parse().map_err(|_| ApiError::BadRequest(format!("{what} id {raw:?} is not an integer")))
}

/// Submit an experiment: one queued job per seed.
#[utoipa::path(post, path = "/api/v1/experiments", tag = "experiments", security(("bearer" = [])),
    request_body = SubmitRequest,
    responses(
        (status = 201, description = "submitted", body = SubmitResponse),
        (status = 400, description = "not JSON, or the body is too large", body = ErrorBody),
        (status = 401, description = "no or wrong token", body = ErrorBody),
        (status = 415, description = "not application/json", body = ErrorBody),
        (status = 422, description = "an invalid submission (the message names the bad value)", body = ErrorBody),
    ))]
pub async fn experiments_create(
    _: Authorized,
    State(st): State<AppState>,
    ApiJson(body): ApiJson<SubmitRequest>,
) -> Result<(StatusCode, Json<SubmitResponse>), ApiError> {
    let sub = body.validate(&st.defaults).map_err(|e| ApiError::Invalid(e.0))?;
    let (experiment_id, jobs) = st.queue.submit(&sub).await?;
    tracing::info!(
        experiment.id = experiment_id, algo = %sub.spec.algo, env = %sub.spec.env, seeds = sub.spec.seeds,
        variant = %sub.spec.variant, best = %sub.best, "submitted"
    );
    Ok((StatusCode::CREATED, Json(SubmitResponse { experiment_id, jobs })))
}

/// Every experiment with its jobs, oldest first, while there are at most
/// [`MAX_PAGE`] (past that, 422: read pages); with `limit` or `cursor`, a
/// page of them. Two database queries whatever the number of experiments.
#[utoipa::path(get, path = "/api/v1/experiments", tag = "experiments", params(PageQuery),
    responses(
        (status = 200, description = "the experiments, or a page of them", body = ExperimentListing),
        (status = 400, description = "a limit or cursor that is not an integer", body = ErrorBody),
        (status = 422, description = "a limit or cursor out of range, or no limit with more than MAX_PAGE experiments", body = ErrorBody),
    ))]
pub async fn experiments_list(
    State(st): State<AppState>,
    query: Result<Query<PageQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    let json = |listing: ExperimentListing| -> Result<axum::body::Bytes, ApiError> {
        serde_json::to_vec(&listing).map(Into::into).map_err(|e| ApiError::Internal(e.to_string()))
    };
    let answer = |bytes: axum::body::Bytes| ([(header::CONTENT_TYPE, "application/json")], bytes).into_response();
    if q.limit.is_none() && q.cursor.is_none() {
        // The whole list in one answer only while it is one page long: its
        // cost grows with the database (about 1 s at 1000 experiments).
        let bytes = st
            .listings
            .get_or_read(&st.queue, (-1, MAX_PAGE), || async {
                let (experiments, more) = st.queue.experiments_page(0, MAX_PAGE).await?;
                if more.is_some() {
                    return Err(ApiError::Invalid(format!(
                        "more than {MAX_PAGE} experiments are listed in pages only: \
                         GET /api/v1/experiments?limit={MAX_PAGE}&cursor=0, then each answer's next_cursor"
                    )));
                }
                json(ExperimentListing::All(ExperimentList { experiments }))
            })
            .await?;
        return Ok(answer(bytes));
    }
    let limit = q.limit.unwrap_or(DEFAULT_PAGE);
    if !(1..=MAX_PAGE).contains(&limit) {
        return Err(ApiError::Invalid(format!("invalid limit {limit} (expected an integer in [1, {MAX_PAGE}])")));
    }
    let cursor = q.cursor.unwrap_or(0);
    if cursor < 0 {
        return Err(ApiError::Invalid(format!("invalid cursor {cursor} (expected a next_cursor, an integer ≥ 0)")));
    }
    let bytes = st
        .listings
        .get_or_read(&st.queue, (cursor, limit), || async {
            let (items, next_cursor) = st.queue.experiments_page(cursor, limit).await?;
            json(ExperimentListing::Page(ExperimentPage { items, next_cursor }))
        })
        .await?;
    Ok(answer(bytes))
}

/// Experiments in a page asked for with a cursor and no limit.
const DEFAULT_PAGE: u32 = 100;

/// One experiment with its jobs.
#[utoipa::path(get, path = "/api/v1/experiments/{id}", tag = "experiments",
    params(("id" = i64, Path, description = "experiment id")),
    responses(
        (status = 200, description = "the experiment", body = ExperimentView),
        (status = 400, description = "the id is not an integer", body = ErrorBody),
        (status = 404, description = "no such experiment", body = ErrorBody),
    ))]
pub async fn experiments_get(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<ExperimentView>, ApiError> {
    Ok(Json(st.queue.experiment(parse_id("experiment", &id)?).await?))
}

/// Every job's learning curve: `episode` strictly increasing, `score` the
/// moving average of Z/(vT) over the last 1000 episodes.
#[utoipa::path(get, path = "/api/v1/experiments/{id}/curves", tag = "experiments",
    params(("id" = i64, Path, description = "experiment id")),
    responses(
        (status = 200, description = "the curves", body = Curves),
        (status = 400, description = "the id is not an integer", body = ErrorBody),
        (status = 404, description = "no such experiment", body = ErrorBody),
    ))]
pub async fn experiments_curves(State(st): State<AppState>, Path(id): Path<String>) -> Result<Json<Curves>, ApiError> {
    let id = parse_id("experiment", &id)?;
    let jobs = st.queue.curves(id).await?;
    Ok(Json(Curves { experiment_id: id, jobs }))
}

/// The sweep's configurations ranked by the IQM over seeds of their scores,
/// with stratified-bootstrap intervals, best seeds and episodes spent (an
/// experiment without a sweep is one configuration).
#[utoipa::path(get, path = "/api/v1/experiments/{id}/sweep", tag = "experiments",
    params(("id" = i64, Path, description = "experiment id")),
    responses(
        (status = 200, description = "the ranked configurations", body = SweepResults),
        (status = 400, description = "the id is not an integer", body = ErrorBody),
        (status = 404, description = "no such experiment", body = ErrorBody),
    ))]
pub async fn experiments_sweep(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SweepResults>, ApiError> {
    let id = parse_id("experiment", &id)?;
    let sub = st.queue.spec(id).await?;
    let e = st.queue.experiment(id).await?;
    let decisions = st.queue.rung_decisions(id).await?;
    Ok(Json(crate::sweep::results(&e, &sub.spec, &decisions)))
}

/// Cancel the unfinished jobs; running workers stop at their next heartbeat.
#[utoipa::path(post, path = "/api/v1/experiments/{id}/cancel", tag = "experiments", security(("bearer" = [])),
    params(("id" = i64, Path, description = "experiment id")),
    responses(
        (status = 200, description = "cancelled", body = CancelResponse),
        (status = 400, description = "the id is not an integer", body = ErrorBody),
        (status = 401, description = "no or wrong token", body = ErrorBody),
        (status = 404, description = "no such experiment", body = ErrorBody),
    ))]
pub async fn experiments_cancel(
    _: Authorized,
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<CancelResponse>, ApiError> {
    let id = parse_id("experiment", &id)?;
    let n = st.queue.cancel_experiment(id).await?;
    tracing::info!(experiment.id = id, jobs = n, "cancelled");
    Ok(Json(CancelResponse { experiment_id: id, cancelled_jobs: n }))
}

/// Requeue a failed or cancelled job, attempts reset; it resumes from its
/// last checkpoint.
#[utoipa::path(post, path = "/api/v1/jobs/{id}/retry", tag = "jobs", security(("bearer" = [])),
    params(("id" = i64, Path, description = "job id")),
    responses(
        (status = 200, description = "queued again", body = RetryResponse),
        (status = 400, description = "the id is not an integer", body = ErrorBody),
        (status = 401, description = "no or wrong token", body = ErrorBody),
        (status = 404, description = "no such job", body = ErrorBody),
        (status = 409, description = "the job is not failed or cancelled", body = ErrorBody),
    ))]
pub async fn jobs_retry(
    _: Authorized,
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<RetryResponse>, ApiError> {
    let id = parse_id("job", &id)?;
    let experiment_id = st.queue.retry_job(id).await?;
    tracing::info!(job.id = id, experiment.id = experiment_id, "retried");
    Ok(Json(RetryResponse { job_id: id, experiment_id, state: rlflow_api::JobState::Queued }))
}

/// Import finished experiments and baselines from a results bundle
/// (`rlflow-cli import`): each experiment is stored with the given jobs
/// succeeded (their curves, results and models) and any other job of it
/// queued; a baseline already cached is kept. All or nothing.
#[utoipa::path(post, path = "/api/v1/import", tag = "experiments", security(("bearer" = [])),
    request_body = ImportRequest,
    responses(
        (status = 201, description = "imported", body = ImportResponse),
        (status = 400, description = "not JSON, or the body is too large", body = ErrorBody),
        (status = 401, description = "no or wrong token", body = ErrorBody),
        (status = 415, description = "not application/json", body = ErrorBody),
        (status = 422, description = "an invalid bundle (the message names the bad value); nothing was stored", body = ErrorBody),
    ))]
pub async fn import_create(
    _: Authorized,
    State(st): State<AppState>,
    ApiJson(body): ApiJson<ImportRequest, MAX_IMPORT_BYTES>,
) -> Result<(StatusCode, Json<ImportResponse>), ApiError> {
    let experiments = crate::import::check(&body)?;
    let (experiment_ids, baselines) = st.queue.import(&experiments, &body.baselines).await?;
    tracing::info!(experiments = ?experiment_ids, baselines, "imported a bundle");
    Ok((StatusCode::CREATED, Json(ImportResponse { experiment_ids, baselines })))
}

/// Every cached Table-3 baseline (a results bundle carries them).
#[utoipa::path(get, path = "/api/v1/baselines", tag = "table",
    responses((status = 200, description = "the cached baselines", body = BaselineList)))]
pub async fn baselines_list(State(st): State<AppState>) -> Result<Json<BaselineList>, ApiError> {
    Ok(Json(BaselineList { baselines: st.queue.baselines().await? }))
}

/// One job.
#[utoipa::path(get, path = "/api/v1/jobs/{id}", tag = "jobs",
    params(("id" = i64, Path, description = "job id")),
    responses(
        (status = 200, description = "the job", body = JobView),
        (status = 400, description = "the id is not an integer", body = ErrorBody),
        (status = 404, description = "no such job", body = ErrorBody),
    ))]
pub async fn jobs_get(State(st): State<AppState>, Path(id): Path<String>) -> Result<Json<JobView>, ApiError> {
    Ok(Json(st.queue.job(parse_id("job", &id)?).await?))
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

/// The best agent of a succeeded job, as a saved-model file.
#[utoipa::path(get, path = "/api/v1/jobs/{id}/model", tag = "jobs",
    params(("id" = i64, Path, description = "job id")),
    responses(
        (status = 200, description = "the saved model", content_type = "application/octet-stream", body = Vec<u8>),
        (status = 400, description = "the id is not an integer", body = ErrorBody),
        (status = 404, description = "no such job, or no model yet", body = ErrorBody),
    ))]
pub async fn jobs_model(State(st): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let id = parse_id("job", &id)?;
    let bytes = st.queue.model(id).await?;
    Ok(octets(bytes, format!("job-{id}.model")))
}

/// The job's last checkpoint (header `x-episodes-done`).
#[utoipa::path(get, path = "/api/v1/jobs/{id}/checkpoint", tag = "jobs",
    params(("id" = i64, Path, description = "job id")),
    responses(
        (status = 200, description = "the checkpoint", content_type = "application/octet-stream", body = Vec<u8>,
         headers(("x-episodes-done" = u64, description = "training episodes the checkpoint holds"))),
        (status = 400, description = "the id is not an integer", body = ErrorBody),
        (status = 404, description = "no such job, or no checkpoint yet", body = ErrorBody),
    ))]
pub async fn jobs_checkpoint(State(st): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let id = parse_id("job", &id)?;
    let (episodes, bytes) =
        st.queue.checkpoint(id).await?.ok_or_else(|| ApiError::NotFound(format!("checkpoint of job {id}")))?;
    let mut r = octets(bytes, format!("job-{id}-{episodes}.ckpt"));
    r.headers_mut().insert("x-episodes-done", episodes.into());
    Ok(r)
}

/// Table 3: per env, the best agent of each algorithm (from the latest
/// experiment of the variant) with its robustness over seeds, and the
/// analytic baselines (evaluated by the server on the test split, cached).
#[utoipa::path(get, path = "/api/v1/table", tag = "table", params(TableQuery),
    responses(
        (status = 200, description = "Table 3", body = Table),
        (status = 400, description = "an unknown variant", body = ErrorBody),
    ))]
pub async fn table_get(
    State(st): State<AppState>,
    query: Result<Query<TableQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    let variant = q.variant.unwrap_or_default();
    let bytes = st
        .tables_answered
        .get_or_read(&st.queue, variant, || async {
            let t: Table = st.tables.table(&st.queue, variant).await.map_err(ApiError::from)?;
            serde_json::to_vec(&t).map(Into::into).map_err(|e| ApiError::Internal(e.to_string()))
        })
        .await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], bytes).into_response())
}

/// The TURB dataset file, for remote workers (they check its sha256).
#[utoipa::path(get, path = "/api/v1/datasets/turb", tag = "datasets",
    responses(
        (status = 200, description = "the TURB record", content_type = "application/octet-stream", body = Vec<u8>,
         headers(("x-sha256" = String, description = "the record's sha256"))),
        (status = 404, description = "no TURB record on this server, and no worker holds a TURB job that needs one", body = ErrorBody),
        (status = 500, description = "the server's TURB record is damaged (it is not generated over)", body = ErrorBody),
        (status = 503, description = "the server is generating its TURB record (started when a worker that holds a TURB job asked for it): retry after the `Retry-After` seconds", body = ErrorBody,
         headers(("retry-after" = u64, description = "seconds to wait before asking again"))),
    ))]
pub async fn dataset_turb(State(st): State<AppState>) -> Result<Response, ApiError> {
    let dir = st.data_dir.clone();
    let found = tokio::task::spawn_blocking(move || crate::dataset::turb_file(&dir))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
        .map_err(|message| ApiError::Rejected { status: StatusCode::INTERNAL_SERVER_ERROR, message })?;
    let Some(file) = found else {
        // Generated here, once, when a worker that holds a TURB job asks:
        // the server's record is the one every worker trains on.
        if !st.turb_generation.running() && !st.queue.running_in(rlflow_core::env::EnvName::Turb).await? {
            return Err(ApiError::NotFound("TURB dataset on this server (no TURB job is running)".into()));
        }
        let why = st.turb_generation.start(&st.data_dir);
        let mut r = ApiError::Unavailable(why).into_response();
        r.headers_mut().insert(header::RETRY_AFTER, crate::dataset::RETRY_AFTER_S.into());
        return Ok(r);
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
