//! The REST router and its OpenAPI 3.1 document, built from one list.
//!
//! Each handler carries a `#[utoipa::path]` (its method, path, parameters,
//! body and statuses); [`app`] registers the handlers through
//! `utoipa_axum::routes!`, which routes each by its own annotation and
//! collects the same annotation into the document. A route therefore cannot
//! be served undocumented, nor documented unserved. The schemas come from
//! the `rlflow-api` types the handlers take and return.

use std::sync::OnceLock;

use axum::extract::DefaultBodyLimit;
use axum::{Json, Router};
use rlflow_api::MAX_IMPORT_BYTES;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{Modify, OpenApi};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::http::{not_found, AppState, MAX_BODY_BYTES};
use crate::{events, rest};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "rlflow",
        description = "Train and judge reinforcement-learning agents that navigate in flows. Scores are Z/(vT). \
                       Writes need `Authorization: Bearer TOKEN`. Workers use the gRPC API (proto/rlflow.proto) \
                       on the same port."
    ),
    modifiers(&Bearer)
)]
struct ApiDoc;

/// Every route, with its handler's annotation: the one list.
fn routes() -> OpenApiRouter<AppState> {
    // A bundle's experiment carries its models and curves: megabytes.
    let import =
        OpenApiRouter::new().routes(routes!(rest::import_create)).layer(DefaultBodyLimit::max(MAX_IMPORT_BYTES));
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(rest::dashboard))
        .routes(routes!(rest::health))
        .routes(routes!(openapi))
        .routes(routes!(rest::experiments_list, rest::experiments_create))
        .routes(routes!(rest::experiments_get))
        .routes(routes!(rest::experiments_curves))
        .routes(routes!(rest::experiments_sweep))
        .routes(routes!(rest::experiments_cancel))
        .routes(routes!(rest::jobs_get))
        .routes(routes!(rest::jobs_retry))
        .routes(routes!(rest::jobs_model))
        .routes(routes!(rest::jobs_checkpoint))
        .routes(routes!(rest::table_get))
        .routes(routes!(rest::baselines_list))
        .merge(import)
        .routes(routes!(events::events))
        .routes(routes!(rest::dataset_turb))
}

/// The REST router (the gRPC queue is added beside it in `lib.rs`).
/// Tests drive it with `oneshot` and no port.
pub fn app(state: AppState) -> Router {
    let (router, _) = routes().split_for_parts();
    let hosts = axum::middleware::from_fn_with_state(state.hosts.clone(), crate::hosts::check);
    let reads = axum::middleware::from_fn_with_state(state.clone(), crate::http::reads_guard);
    router.fallback(not_found).layer(DefaultBodyLimit::max(MAX_BODY_BYTES)).layer(reads).layer(hosts).with_state(state)
}

/// The bearer-token scheme that writes name.
struct Bearer;

impl Modify for Bearer {
    fn modify(&self, doc: &mut utoipa::openapi::OpenApi) {
        let components = doc.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
    }
}

/// The document served at `/api/v1/openapi.json`, from the same list as
/// the router (built once).
pub fn document() -> serde_json::Value {
    static DOC: OnceLock<serde_json::Value> = OnceLock::new();
    DOC.get_or_init(|| {
        let (_, api) = routes().split_for_parts();
        serde_json::to_value(api).expect("the OpenAPI document serialises")
    })
    .clone()
}

/// This document.
#[utoipa::path(get, path = "/api/v1/openapi.json",
    responses((status = 200, description = "the OpenAPI 3.1 document of this API", body = Object)))]
pub async fn openapi() -> Json<serde_json::Value> {
    Json(document())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every documented operation is served: a request to it (ids set to
    /// 1, no token, no body) reaches its handler, never the fallback's 404
    /// for an unknown path nor a 405 for an unrouted method. With
    /// `routes!`, router and document are the same list; this checks that
    /// nothing is added to the router beside it.
    #[tokio::test]
    async fn every_documented_operation_is_routed() {
        use axum::body::Body;
        use axum::http::{Request, StatusCode};
        use tower::ServiceExt;

        let doc = document();
        assert_eq!(doc["openapi"], "3.1.0");
        let dir = tempfile::tempdir().unwrap();
        let db = crate::db::Db::open(&dir.path().join("r.sqlite")).await.unwrap();
        let st = AppState {
            queue: crate::queue::Queue::new(db, std::time::Duration::from_secs(60), 3),
            token: std::sync::Arc::new(crate::auth::Token::new("t")),
            defaults: rlflow_core::spec::TrainOptions::default(),
            tables: crate::table::Tables::new(8, dir.path().to_path_buf()),
            data_dir: dir.path().to_path_buf(),
            shutdown: tokio_util::sync::CancellationToken::new(),
            hosts: std::sync::Arc::new(crate::hosts::AllowedHosts::any()),
            reads: crate::http::Reads::Public,
            listings: Default::default(),
            tables_answered: Default::default(),
            turb_generation: Default::default(),
        };
        st.shutdown.cancel(); // the event stream ends at once
        let mut operations = 0;
        for (path, item) in doc["paths"].as_object().unwrap() {
            for method in item.as_object().unwrap().keys() {
                if path == "/api/v1/table" || path == "/api/v1/baselines" {
                    // Served (they compute baselines: seconds); their
                    // handlers' tests call them.
                    operations += 1;
                    continue;
                }
                let uri = path.replace("{id}", "1");
                let req =
                    Request::builder().method(method.to_uppercase().as_str()).uri(&uri).body(Body::empty()).unwrap();
                let resp = app(st.clone()).oneshot(req).await.unwrap();
                let status = resp.status();
                let body = axum::body::to_bytes(resp.into_body(), 1 << 20).await.unwrap_or_default();
                let text = String::from_utf8_lossy(&body);
                assert_ne!(status, StatusCode::METHOD_NOT_ALLOWED, "{method} {path} is documented but not routed");
                assert!(
                    !text.contains(&format!("path {uri} not found")),
                    "{method} {path} is documented but not routed"
                );
                operations += 1;
            }
        }
        assert!(operations >= 18, "{operations} operations documented");
        // And a path outside the document is the fallback's.
        let req = Request::builder().uri("/api/v1/nothing").body(Body::empty()).unwrap();
        assert_eq!(app(st).oneshot(req).await.unwrap().status(), StatusCode::NOT_FOUND);
    }

    #[test]
    fn the_documented_limits_are_the_cores() {
        use rlflow_core::spec::{MAX_EPISODES, MAX_EVAL_EPISODES, MAX_SEEDS};
        let doc = document();
        let submit = &doc["components"]["schemas"]["SubmitRequest"]["properties"];
        assert_eq!(submit["seeds"]["maximum"], MAX_SEEDS);
        assert_eq!(submit["episodes"]["maximum"], MAX_EPISODES);
        assert_eq!(submit["curve_every"]["maximum"], MAX_EPISODES);
        assert_eq!(submit["checkpoint_every"]["maximum"], MAX_EPISODES);
        assert_eq!(submit["eval_episodes"]["maximum"], MAX_EVAL_EPISODES as u64);
        for id_route in ["/api/v1/experiments/{id}", "/api/v1/jobs/{id}", "/api/v1/jobs/{id}/model"] {
            assert!(doc["paths"][id_route]["get"]["responses"]["400"].is_object(), "{id_route} documents its 400");
        }
    }
}
