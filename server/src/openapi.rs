//! The OpenAPI 3.1 document of the REST API, generated (utoipa) from the
//! `rlflow-api` types the handlers take and return and from the
//! `#[utoipa::path]` of each handler, which lists its statuses. The test
//! below fails when a route of the router is missing from the document.

use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{Modify, OpenApi};

use crate::{events, rest};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "rlflow",
        description = "Train and judge reinforcement-learning agents that navigate in flows. Scores are Z/(vT). \
                       Writes need `Authorization: Bearer TOKEN`. Workers use the gRPC API (proto/rlflow.proto) \
                       on the same port."
    ),
    paths(
        rest::dashboard,
        rest::health,
        rest::openapi,
        rest::experiments_list,
        rest::experiments_create,
        rest::experiments_get,
        rest::experiments_curves,
        rest::experiments_sweep,
        rest::experiments_cancel,
        rest::jobs_retry,
        rest::jobs_get,
        rest::jobs_model,
        rest::jobs_checkpoint,
        rest::table_get,
        rest::baselines_list,
        rest::import_create,
        rest::dataset_turb,
        events::events,
    ),
    modifiers(&Bearer)
)]
struct ApiDoc;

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

/// The document served at `/api/v1/openapi.json`.
pub fn document() -> serde_json::Value {
    serde_json::to_value(ApiDoc::openapi()).expect("the OpenAPI document serialises")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every `.route("PATH", METHOD(handler)…)` of the router, read from its
    /// source (the router is built in one expression there).
    fn routes() -> Vec<(String, String)> {
        let src = include_str!("rest.rs");
        let start = src.find("pub fn app(").expect("the router function");
        let body = &src[start..start + src[start..].find("\n}\n").expect("its end")];
        let mut out = Vec::new();
        for chunk in body.split(".route(\"").skip(1) {
            let (path, rest) = chunk.split_once('"').unwrap();
            let call = &rest[..rest.find("))").map(|i| i + 1).unwrap_or(rest.len())];
            for method in ["get", "post", "put", "delete", "patch"] {
                if call.contains(&format!(" {method}(")) || call.contains(&format!(".{method}(")) {
                    out.push((path.to_string(), method.to_string()));
                }
            }
        }
        out
    }

    #[test]
    fn every_route_is_in_the_document_with_its_method() {
        let doc = document();
        assert_eq!(doc["openapi"], "3.1.0");
        let routes = routes();
        assert!(routes.len() >= 14, "{routes:?}");
        for (path, method) in &routes {
            assert!(doc["paths"][path][method].is_object(), "{method} {path} is missing from the OpenAPI document");
        }
        // And nothing is documented that the router does not serve.
        for (path, item) in doc["paths"].as_object().unwrap() {
            for method in item.as_object().unwrap().keys() {
                assert!(
                    routes.iter().any(|(p, m)| p == path && m == method),
                    "{method} {path} is documented but not routed"
                );
            }
        }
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
