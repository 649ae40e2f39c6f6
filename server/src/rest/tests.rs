//! The REST app through `oneshot`: no port, a fresh database per test.

use std::time::Duration;

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use serde_json::{json, Value};
use tower::ServiceExt;

use std::sync::Arc;

use super::*;
use crate::auth::Token;
use crate::db::Db;
use crate::http::MAX_BODY_BYTES;
use crate::queue::{self, Queue};
use crate::router::app;
use crate::table::Tables;
use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
use rlflow_core::spec::TrainOptions;

const TOKEN: &str = "test-token";

async fn state() -> (tempfile::TempDir, AppState) {
    let dir = tempfile::tempdir().unwrap();
    let db = Db::open(&dir.path().join("r.sqlite")).await.unwrap();
    let st = AppState {
        queue: Queue::new(db, Duration::from_secs(60), 3),
        token: Arc::new(Token::new(TOKEN)),
        defaults: TrainOptions { eval_episodes: 100, ..TrainOptions::default() },
        tables: Tables::new(64, dir.path().to_path_buf()),
        data_dir: dir.path().to_path_buf(),
        shutdown: tokio_util::sync::CancellationToken::new(),
        hosts: Arc::new(crate::hosts::AllowedHosts::for_listen("127.0.0.1:7878".parse().unwrap(), &[])),
        reads: crate::http::Reads::Public,
        listings: Default::default(),
        tables_answered: Default::default(),
        turb_generation: crate::dataset::TurbGeneration::with_config(small_turb()),
    };
    (dir, st)
}

/// A TURB record that takes a moment to generate (the default takes
/// minutes): 32², 101 frames, a short spin-up.
fn small_turb() -> rlflow_core::flow::turb::TurbDatasetConfig {
    let mut cfg = rlflow_core::flow::turb::TurbDatasetConfig::default();
    cfg.dns.n = 32;
    cfg.dns.hyperviscosity = 1e-7;
    cfg.spinup_time = 0.5;
    cfg.frames = 101;
    cfg.probe_every = 50;
    cfg
}

#[tokio::test]
async fn a_server_without_its_turb_record_makes_it_when_a_worker_needs_it() {
    let (_d, st) = state().await;
    let url = "/api/v1/datasets/turb";
    // Nobody needs it: no record, and none is made.
    let (s, v) = send(&st, "GET", url, None, None).await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
    assert!(v["error"].as_str().unwrap().contains("no TURB job is running"), "{v}");
    // A worker holds a TURB job and asks: the server starts generating and
    // says when to ask again.
    let (s, v) = submit(&st, r#"{"algo":"ql","env":"TURB","seeds":1,"episodes":10}"#).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    st.queue.lease("w").await.unwrap().unwrap();
    let ask = || async {
        let req = Request::builder().uri(url).body(Body::empty()).unwrap();
        app(st.clone()).oneshot(req).await.unwrap()
    };
    let first = ask().await;
    assert_eq!(first.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(first.headers()[header::RETRY_AFTER], crate::dataset::RETRY_AFTER_S.to_string().as_str());
    // Until it is there, every answer is 503 (one generation, however many ask).
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    let done = loop {
        let r = ask().await;
        if r.status() == StatusCode::OK {
            break r;
        }
        assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert!(std::time::Instant::now() < deadline, "the record never came");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let sha = done.headers()["x-sha256"].to_str().unwrap().to_string();
    let path = rlflow_core::flow::turb::dataset_path(&st.data_dir);
    assert_eq!(rlflow_core::dataset::verify(&path).unwrap(), sha);
    // A damaged record is not generated over: the answer says so.
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&path, &bytes).unwrap();
    let _ = std::fs::remove_file(format!("{}.verified", path.display()));
    let r = ask().await;
    assert_eq!(r.status(), StatusCode::INTERNAL_SERVER_ERROR);
    assert_eq!(std::fs::read(&path).unwrap(), bytes, "the damaged file is left for a person");
}

/// Send one request; returns the status and the body as JSON (or a string).
async fn send(st: &AppState, method: &str, uri: &str, body: Option<&str>, token: Option<&str>) -> (StatusCode, Value) {
    let mut req = Request::builder().method(method).uri(uri);
    if let Some(t) = token {
        req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    let req = match body {
        Some(b) => req.header(header::CONTENT_TYPE, "application/json").body(Body::from(b.to_string())),
        None => req.body(Body::empty()),
    }
    .unwrap();
    let resp = app(st.clone()).oneshot(req).await.unwrap();
    let status = resp.status();
    let bytes = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    let v = serde_json::from_slice(&bytes).unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&bytes).into()));
    (status, v)
}

async fn submit(st: &AppState, body: &str) -> (StatusCode, Value) {
    send(st, "POST", "/api/v1/experiments", Some(body), Some(TOKEN)).await
}

/// A refused body: its status and a JSON message containing `expect`.
async fn check_refused(st: &AppState, body: &str, status: StatusCode, expect: &str) {
    let (s, v) = submit(st, body).await;
    assert_eq!(s, status, "{body} → {v}");
    let msg = v["error"].as_str().unwrap_or_else(|| panic!("no JSON error for {body}: {v}"));
    assert!(msg.contains(expect), "{body} → {msg:?} should contain {expect:?}");
}

#[tokio::test]
async fn health_and_openapi_answer() {
    let (_d, st) = state().await;
    assert_eq!(send(&st, "GET", "/api/v1/health", None, None).await, (StatusCode::OK, json!({"status": "ok"})));
    let (s, doc) = send(&st, "GET", "/api/v1/openapi.json", None, None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(doc["openapi"], "3.1.0");
    for p in [
        "/api/v1/experiments",
        "/api/v1/experiments/{id}/curves",
        "/api/v1/table",
        "/api/v1/jobs/{id}/model",
        "/api/v1/events",
    ] {
        assert!(doc["paths"][p].is_object(), "{p} missing from the OpenAPI document");
    }
    let (s, v) = send(&st, "GET", "/nope", None, None).await;
    assert_eq!((s, v["error"].as_str()), (StatusCode::NOT_FOUND, Some("path /nope not found")));
}

#[tokio::test]
async fn writes_need_the_token() {
    let (_d, st) = state().await;
    let body = r#"{"algo":"ppo","env":"TGV","seeds":1}"#;
    for token in [None, Some("wrong")] {
        let (s, v) = send(&st, "POST", "/api/v1/experiments", Some(body), token).await;
        assert_eq!((s, v["error"].as_str()), (StatusCode::UNAUTHORIZED, Some("missing or wrong bearer token")));
        let (s, _) = send(&st, "POST", "/api/v1/experiments/1/cancel", None, token).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED);
    }
    // Even a bad body answers 401 first: nothing is parsed without the token.
    let (s, _) = send(&st, "POST", "/api/v1/experiments", Some("{not json"), None).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    assert!(st.queue.experiments().await.unwrap().is_empty());
    // The right token twice, or beside a wrong one, or with extra spaces: refused.
    let good = format!("Bearer {}", st.token.secret());
    for headers in [
        vec![good.clone(), good.clone()],
        vec!["Bearer wrong".to_string(), good.clone()],
        vec![good.clone(), "Bearer wrong".to_string()],
        vec![format!("Bearer  {}", st.token.secret())],
        vec![format!("{good} ")],
    ] {
        let mut req = Request::builder().method("POST").uri("/api/v1/experiments");
        for h in &headers {
            req = req.header(header::AUTHORIZATION, h);
        }
        let req = req.header(header::CONTENT_TYPE, "application/json").body(Body::from(body)).unwrap();
        let resp = app(st.clone()).oneshot(req).await.unwrap();
        assert_eq!(resp.status(), StatusCode::UNAUTHORIZED, "{headers:?}");
    }
    assert!(st.queue.experiments().await.unwrap().is_empty());
}

#[tokio::test]
async fn bad_bodies_answer_with_a_message() {
    let (_d, st) = state().await;
    let bad = StatusCode::UNPROCESSABLE_ENTITY;
    check_refused(&st, r#"{"algo":"ppo","env":"TGW","seeds":1}"#, bad, r#"unknown env "TGW""#).await;
    check_refused(&st, r#"{"algo":"dqn","env":"TGV","seeds":1}"#, bad, r#"unknown algorithm "dqn""#).await;
    check_refused(&st, r#"{"algo":"ppo","env":"TGV","seeds":0}"#, bad, "seeds = 0 is not allowed").await;
    check_refused(&st, r#"{"algo":"ppo","env":"TGV","seeds":1000000000}"#, bad, "seeds = 1000000000").await;
    check_refused(&st, r#"{"algo":"ppo","env":"TGV","seeds":-1}"#, bad, "seeds = -1").await;
    check_refused(&st, r#"{"algo":"ppo","env":"TGV","seeds":1,"episodes":0}"#, bad, "episodes = 0").await;
    check_refused(&st, r#"{"algo":"ppo","env":"TGV","seeds":1,"overrides":["gamma"]}"#, bad, "KEY=VALUE").await;
    check_refused(&st, r#"{"algo":"ppo","env":"TGV","seeds":1,"overrides":{"speeed":1}}"#, bad, "speeed").await;
    check_refused(&st, r#"{"algo":"ppo","env":"TGV","seeds":1,"colour":"red"}"#, bad, "colour").await;
    check_refused(&st, r#"{"algo":"ppo","env":"TGV"}"#, bad, "seeds").await;
    check_refused(&st, r#"{"algo":"ppo","env":"TGV","seeds":"two"}"#, bad, "seeds").await;
    check_refused(&st, "{not json", StatusCode::BAD_REQUEST, "").await;
    check_refused(&st, "", StatusCode::BAD_REQUEST, "").await;
    let huge = format!(r#"{{"algo":"ppo","env":"TGV","seeds":1,"pad":"{}"}}"#, "x".repeat(MAX_BODY_BYTES));
    check_refused(&st, &huge, StatusCode::BAD_REQUEST, "too large").await;
    // Without a JSON content type.
    let req = Request::post("/api/v1/experiments")
        .header(header::AUTHORIZATION, format!("Bearer {TOKEN}"))
        .body(Body::from(r#"{"algo":"ppo","env":"TGV","seeds":1}"#))
        .unwrap();
    let resp = app(st.clone()).oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE);
    assert!(st.queue.experiments().await.unwrap().is_empty(), "nothing bad was stored");
    let (s, v) = send(&st, "GET", "/api/v1/experiments/abc", None, None).await;
    assert_eq!((s, v["error"].as_str()), (StatusCode::BAD_REQUEST, Some(r#"experiment id "abc" is not an integer"#)));
}

#[tokio::test]
async fn submit_status_curves_and_cancel() {
    let (_d, st) = state().await;
    let (s, v) = submit(
        &st,
        r#"{"algo":"PPO","env":"tgv","seeds":2,"episodes":500,"overrides":["v=0.3"],"checkpoint_every":100}"#,
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let id = v["experiment_id"].as_i64().unwrap();
    assert_eq!(v["jobs"].as_array().unwrap().len(), 2);

    let (s, e) = send(&st, "GET", &format!("/api/v1/experiments/{id}"), None, None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!((e["algo"].as_str(), e["env"].as_str(), e["episodes"].as_u64()), (Some("ppo"), Some("TGV"), Some(500)));
    assert_eq!(e["options"]["checkpoint_every"], 100);
    assert_eq!((e["variant"].as_str(), e["best"]["rule"].as_str()), (Some("paper"), Some("curve_peak")));
    for j in e["jobs"].as_array().unwrap() {
        assert_eq!(
            (j["state"].as_str(), j["episodes_done"].as_u64(), j["attempts"].as_u64()),
            (Some("queued"), Some(0), Some(0))
        );
        assert_eq!(j["episodes_total"], 500);
    }

    // A worker's progress shows in the curves.
    let leased = st.queue.lease("w").await.unwrap().unwrap();
    st.queue.record_points(leased.lease, &[queue::CurvePoint { episode: 100, score: 1.25, eval: None }]).await.unwrap();
    let (_, c) = send(&st, "GET", &format!("/api/v1/experiments/{id}/curves"), None, None).await;
    assert_eq!(c["jobs"][0]["points"], json!([{"episode": 100, "score": 1.25}]));
    assert_eq!(c["jobs"][1]["points"], json!([]));

    let (s, list) = send(&st, "GET", "/api/v1/experiments", None, None).await;
    assert_eq!((s, list["experiments"].as_array().unwrap().len()), (StatusCode::OK, 1));

    let (s, v) = send(&st, "POST", &format!("/api/v1/experiments/{id}/cancel"), None, Some(TOKEN)).await;
    assert_eq!((s, v["cancelled_jobs"].as_u64()), (StatusCode::OK, Some(2)));
    let (_, e) = send(&st, "GET", &format!("/api/v1/experiments/{id}"), None, None).await;
    assert!(e["jobs"].as_array().unwrap().iter().all(|j| j["state"] == "cancelled"));
    assert_eq!(e["state"], "done");

    let (s, _) = send(&st, "GET", "/api/v1/experiments/999", None, None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (s, v) = send(&st, "GET", &format!("/api/v1/jobs/{}/model", leased.lease.job_id), None, None).await;
    assert_eq!((s, v["error"].as_str().unwrap().contains("model")), (StatusCode::NOT_FOUND, true));
}

#[tokio::test]
async fn the_experiment_list_pages_with_a_limit_and_a_cursor() {
    let (_d, st) = state().await;
    for seeds in 1..=5 {
        let request = SubmitRequest { episodes: Some(100), ..SubmitRequest::new(Algo::Ppo, EnvName::Tgv, seeds) };
        st.queue.submit(&request.validate(&st.defaults).unwrap()).await.unwrap();
    }
    let ids = |page: &Value| -> Vec<i64> {
        page["items"].as_array().unwrap().iter().map(|e| e["experiment_id"].as_i64().unwrap()).collect()
    };
    let mut cursor = None::<i64>;
    let mut seen = Vec::new();
    for want in [vec![1, 2], vec![3, 4], vec![5]] {
        let uri = match cursor {
            None => "/api/v1/experiments?limit=2".to_string(),
            Some(c) => format!("/api/v1/experiments?limit=2&cursor={c}"),
        };
        let (s, page) = send(&st, "GET", &uri, None, None).await;
        assert_eq!((s, ids(&page)), (StatusCode::OK, want.clone()), "{page}");
        // Each experiment comes with its jobs, as in the whole list.
        let last = &page["items"].as_array().unwrap().last().unwrap();
        assert_eq!(last["jobs"].as_array().unwrap().len() as i64, want[want.len() - 1]);
        seen.extend(want);
        cursor = page["next_cursor"].as_i64();
    }
    assert_eq!((seen, cursor), (vec![1, 2, 3, 4, 5], None));
    let (_, whole) = send(&st, "GET", "/api/v1/experiments", None, None).await;
    assert_eq!(whole["experiments"].as_array().unwrap().len(), 5);
    let (_, tail) = send(&st, "GET", "/api/v1/experiments?cursor=3", None, None).await;
    assert_eq!(ids(&tail), [4, 5]);
    // A page read again after a write is read anew, not served from before it.
    let state_of_first = |page: &Value| page["items"][0]["jobs"][0]["state"].as_str().unwrap().to_string();
    let (_, before) = send(&st, "GET", "/api/v1/experiments?limit=2", None, None).await;
    assert_eq!(state_of_first(&before), "queued");
    let (s, _) = send(&st, "POST", "/api/v1/experiments/1/cancel", None, Some(TOKEN)).await;
    assert_eq!(s, StatusCode::OK);
    let (_, after) = send(&st, "GET", "/api/v1/experiments?limit=2", None, None).await;
    assert_eq!(state_of_first(&after), "cancelled");
    let (_, whole) = send(&st, "GET", "/api/v1/experiments", None, None).await;
    assert_eq!(whole["experiments"][0]["jobs"][0]["state"], "cancelled");
    for (query, status, want) in [
        ("limit=0", StatusCode::UNPROCESSABLE_ENTITY, "[1, 1000]"),
        ("limit=1001", StatusCode::UNPROCESSABLE_ENTITY, "invalid limit 1001"),
        ("cursor=-1", StatusCode::UNPROCESSABLE_ENTITY, "invalid cursor -1"),
        ("limit=ten", StatusCode::BAD_REQUEST, "limit"),
    ] {
        let (s, v) = send(&st, "GET", &format!("/api/v1/experiments?{query}"), None, None).await;
        assert_eq!(s, status, "{query}: {v}");
        assert!(v["error"].as_str().unwrap().contains(want), "{query}: {v}");
    }
}

/// The list without a limit holds at most one page: with one experiment
/// more it answers 422 saying how to page, and the pages still hold them all.
#[tokio::test]
async fn the_whole_list_is_capped_at_one_page() {
    use rlflow_api::MAX_PAGE;
    let (_d, st) = state().await;
    let spec = SubmitRequest { episodes: Some(100), ..SubmitRequest::new(Algo::Ql, EnvName::Tgv, 1) };
    let spec = spec.validate(&st.defaults).unwrap();
    for _ in 0..MAX_PAGE {
        st.queue.submit(&spec).await.unwrap();
    }
    let (s, whole) = send(&st, "GET", "/api/v1/experiments", None, None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(whole["experiments"].as_array().unwrap().len(), MAX_PAGE as usize);
    st.queue.submit(&spec).await.unwrap();
    let (s, v) = send(&st, "GET", "/api/v1/experiments", None, None).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(v["error"].as_str().unwrap().contains("cursor=0"), "{v}");
    let (_, first) = send(&st, "GET", &format!("/api/v1/experiments?limit={MAX_PAGE}"), None, None).await;
    let next = first["next_cursor"].as_i64().expect("a second page");
    let (_, second) =
        send(&st, "GET", &format!("/api/v1/experiments?limit={MAX_PAGE}&cursor={next}"), None, None).await;
    assert_eq!(
        (first["items"].as_array().unwrap().len(), second["items"].as_array().unwrap().len()),
        (MAX_PAGE as usize, 1)
    );
}

#[tokio::test]
async fn the_table_has_every_env_and_column_with_baselines_computed_by_the_server() {
    let (_d, st) = state().await;
    // One finished PPO run on TGV.
    let request = SubmitRequest { episodes: Some(100), ..SubmitRequest::new(Algo::Ppo, EnvName::Tgv, 1) };
    st.queue.submit(&request.validate(&st.defaults).unwrap()).await.unwrap();
    let l = st.queue.lease("w").await.unwrap().unwrap().lease;
    let r = queue::JobResult {
        episodes: 100,
        best_episode: 100,
        best_curve_score: 1.5,
        eval_mean: 1.6,
        eval_ci95: 0.01,
        eval_episodes: 100,
        model: vec![1, 2, 3],
        cpu_s: Some(2.5),
        host: None,
    };
    st.queue.succeed(l, &r).await.unwrap();
    let (s, t) = send(&st, "GET", "/api/v1/table", None, None).await;
    assert_eq!(s, StatusCode::OK, "{t}");
    let rows = t["rows"].as_array().unwrap();
    assert_eq!(rows.iter().map(|r| r["env"].as_str().unwrap()).collect::<Vec<_>>(), ["TGV", "ABC", "TURB"]);
    for r in rows {
        for c in rlflow_api::COLUMNS {
            let cell = &r[c];
            assert!(
                cell.get("mean").is_some() && cell.get("ci95").is_some() && cell.get("seeds").is_some(),
                "{c}: {cell}"
            );
        }
    }
    let tgv = &rows[0];
    assert_eq!((tgv["ppo"]["mean"].as_f64(), tgv["ppo"]["seeds"].as_u64()), (Some(1.6), Some(1)));
    assert_eq!(tgv["a2c"]["seeds"], 0);
    let (naive, surf) = (tgv["naive"]["mean"].as_f64().unwrap(), tgv["surf"]["mean"].as_f64().unwrap());
    assert!((naive - 1.0).abs() < 0.1 && surf > 1.3, "naive {naive}, surf {surf}");
    assert_eq!(tgv["naive"]["normalized"], 0.0);
    assert_eq!(tgv["surf"]["normalized"], 1.0);
    assert!(rows[1]["surf"]["mean"].as_f64().unwrap() > 1.5, "ABC surfing beats naive");
    // No TURB record here: the note says so without the server's own path.
    let note = rows[2]["surf"]["note"].as_str().unwrap();
    let dir = st.data_dir.display().to_string();
    assert!(note.contains("no TURB record") && !note.contains(&dir), "{note}");
    assert!(!t.to_string().contains(&dir), "the data dir leaks into {t}");
    // Cached: the second table reads the baselines from the database.
    assert!(st.queue.baseline(EnvName::Tgv, "surf", 64, 0).await.unwrap().is_some());
    let (_, again) = send(&st, "GET", "/api/v1/table", None, None).await;
    assert_eq!(again["rows"][0]["surf"], tgv["surf"]);
    assert_eq!((t["variant"].as_str(), tgv["ppo"]["variant"].as_str()), (Some("paper"), Some("paper")));
    assert_eq!(
        (tgv["ppo"]["best_rule"]["rule"].as_str(), tgv["ppo"]["episodes"].as_u64()),
        (Some("curve_peak"), Some(100))
    );
    assert_eq!((tgv["ppo"]["spread"]["min"].as_f64(), tgv["ppo"]["spread"]["n"].as_u64()), (Some(1.6), Some(1)));
    // The authors' table has the same baselines and none of the paper's runs.
    let (s, authors) = send(&st, "GET", "/api/v1/table?variant=authors", None, None).await;
    assert_eq!(s, StatusCode::OK, "{authors}");
    assert_eq!(authors["variant"], "authors");
    assert_eq!((authors["rows"][0]["ppo"]["seeds"].as_u64(), &authors["rows"][0]["surf"]), (Some(0), &tgv["surf"]));
    let (s, v) = send(&st, "GET", "/api/v1/table?variant=mine", None, None).await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{v}");
    assert!(v["error"].as_str().unwrap().contains(r#"unknown variant "mine""#), "{v}");
    let (s, m) = send(&st, "GET", &format!("/api/v1/jobs/{}/model", l.job_id), None, None).await;
    assert_eq!(s, StatusCode::OK);
    let _ = m;
}

/// A client of `GET /api/v1/events` on the real router: its frames parsed
/// into `(event name, data as JSON)`, comments (keep-alives) skipped.
struct EventStream {
    body: axum::body::BodyDataStream,
    buf: String,
}

impl EventStream {
    async fn open(st: &AppState) -> Self {
        let req =
            Request::get("/api/v1/events").header(header::ACCEPT, "text/event-stream").body(Body::empty()).unwrap();
        let resp = app(st.clone()).oneshot(req).await.unwrap();
        assert_eq!(resp.status(), StatusCode::OK);
        let ct = resp.headers()[header::CONTENT_TYPE].to_str().unwrap().to_string();
        assert!(ct.starts_with("text/event-stream"), "content type {ct}");
        EventStream { body: resp.into_body().into_data_stream(), buf: String::new() }
    }

    /// The next event, `None` when the stream ended; panics after `within`.
    async fn next(&mut self, within: Duration) -> Option<(String, Value)> {
        use tokio_stream::StreamExt;
        let deadline = tokio::time::Instant::now() + within;
        loop {
            while let Some(end) = self.buf.find("\n\n") {
                let frame: String = self.buf.drain(..end + 2).collect();
                let field =
                    |name: &str| frame.lines().find_map(|l| l.strip_prefix(name).map(|v| v.trim_start().to_string()));
                if let Some(data) = field("data:") {
                    let name = field("event:").unwrap_or_else(|| "message".into());
                    return Some((name, serde_json::from_str(&data).unwrap()));
                }
            }
            match tokio::time::timeout_at(deadline, self.body.next()).await {
                Err(_) => panic!("no event within {within:?} (buffered: {:?})", self.buf),
                Ok(None) => return None,
                Ok(Some(chunk)) => self.buf.push_str(std::str::from_utf8(&chunk.unwrap()).unwrap()),
            }
        }
    }
}

#[tokio::test]
async fn the_event_stream_says_hello_then_announces_a_submission() {
    let (_d, st) = state().await;
    let mut events = EventStream::open(&st).await;
    let (name, hello) = events.next(Duration::from_secs(5)).await.expect("a hello");
    assert_eq!((name.as_str(), &hello), ("hello", &json!({"seq": 0, "kind": "start"})));
    let (s, _) = submit(&st, r#"{"algo":"ql","env":"TGV","seeds":2}"#).await;
    assert_eq!(s, StatusCode::CREATED);
    let (name, change) = events.next(Duration::from_secs(5)).await.expect("an event after the submission");
    assert_eq!((name.as_str(), &change), ("change", &json!({"seq": 1, "kind": "submitted"})));
    let (s, _) = send(&st, "POST", "/api/v1/experiments/1/cancel", None, Some(TOKEN)).await;
    assert_eq!(s, StatusCode::OK);
    let (name, change) = events.next(Duration::from_secs(5)).await.expect("an event after the cancellation");
    assert_eq!((name.as_str(), &change), ("change", &json!({"seq": 2, "kind": "cancelled"})));
    // A refused write is not a change: nothing arrives.
    let (s, _) = submit(&st, r#"{"algo":"ql","env":"TGV","seeds":0}"#).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    use tokio_stream::StreamExt;
    let quiet = tokio::time::timeout(3 * crate::events::MIN_GAP, events.body.next()).await;
    assert!(quiet.is_err(), "unexpected frame {quiet:?}");
}

#[tokio::test]
async fn a_burst_of_writes_reaches_a_client_coalesced_and_none_is_lost() {
    let (_d, st) = state().await;
    let mut events = EventStream::open(&st).await;
    assert_eq!(events.next(Duration::from_secs(5)).await.unwrap().0, "hello");
    let start = std::time::Instant::now();
    const N: u64 = 20;
    for _ in 0..N {
        assert_eq!(submit(&st, r#"{"algo":"ql","env":"TGV","seeds":1}"#).await.0, StatusCode::CREATED);
    }
    let mut received = Vec::new();
    while received.last() != Some(&N) {
        let (name, change) = events.next(Duration::from_secs(5)).await.expect("the stream goes on");
        assert_eq!(name, "change");
        received.push(change["seq"].as_u64().unwrap());
    }
    let elapsed = start.elapsed();
    assert!(received.windows(2).all(|w| w[0] < w[1]), "seqs {received:?}");
    // At most one event per MIN_GAP (the first at once).
    let allowed = 1 + (elapsed.as_secs_f64() / crate::events::MIN_GAP.as_secs_f64()).floor() as usize;
    assert!(received.len() <= allowed, "{} events in {elapsed:?} for {N} writes: {received:?}", received.len());
    assert!((received.len() as u64) < N, "not coalesced: {received:?}");
}

#[tokio::test]
async fn the_event_stream_ends_when_the_server_shuts_down() {
    let (_d, st) = state().await;
    let mut events = EventStream::open(&st).await;
    assert_eq!(events.next(Duration::from_secs(5)).await.unwrap().0, "hello");
    st.shutdown.cancel();
    assert_eq!(events.next(Duration::from_secs(5)).await, None, "the stream ended");
}

#[tokio::test]
async fn variant_and_best_travel_from_the_body_to_the_stored_spec_and_back() {
    let (_d, st) = state().await;
    let body = r#"{"algo":"ppo","env":"TURB","seeds":1,"episodes":200,"variant":"authors",
                   "best":{"rule":"eval_peak","every":50,"episodes":20},"curve_every":805649.0}"#;
    let (s, v) = submit(&st, body).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let (_, e) = send(&st, "GET", &format!("/api/v1/experiments/{}", v["experiment_id"]), None, None).await;
    assert_eq!(e["variant"], "authors");
    assert_eq!(e["best"], json!({"rule": "eval_peak", "every": 50, "episodes": 20}));
    assert_eq!(e["options"]["curve_every"], 805649);
    let leased = st.queue.lease("w").await.unwrap().unwrap();
    let r = leased.spec.with_resolution(leased.resolution.clone()).unwrap();
    assert_eq!(r, leased.spec.resolve().unwrap());
    let rlflow_core::algo::AlgoConfig::Ppo(p) = &r.algo else { panic!("{:?}", r.algo) };
    assert_eq!((p.n_envs, r.best), (1000, rlflow_core::spec::BestRule::EvalPeak { every: 50, episodes: 20 }));
    // Without a rule, the authors' TURB PPO keeps its final agent.
    let (s, v) = submit(&st, r#"{"algo":"ppo","env":"TURB","seeds":1,"variant":"authors"}"#).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let (_, e) = send(&st, "GET", &format!("/api/v1/experiments/{}", v["experiment_id"]), None, None).await;
    assert_eq!(e["best"], json!({"rule": "final"}));
    check_refused(
        &st,
        r#"{"algo":"ppo","env":"TGV","seeds":1,"variant":"authors"}"#,
        StatusCode::UNPROCESSABLE_ENTITY,
        "no authors' variant of ppo TGV",
    )
    .await;
    check_refused(
        &st,
        r#"{"algo":"ppo","env":"TGV","seeds":1,"best":{"rule":"eval_peak","every":0,"episodes":5}}"#,
        StatusCode::UNPROCESSABLE_ENTITY,
        "eval_peak period 0",
    )
    .await;
    check_refused(
        &st,
        r#"{"algo":"ppo","env":"TGV","seeds":1,"curve_every":1.5}"#,
        StatusCode::UNPROCESSABLE_ENTITY,
        "1.5 is not an integer",
    )
    .await;
}

#[tokio::test]
async fn a_sweep_is_submitted_ranked_and_its_bad_specs_refused() {
    let (_d, st) = state().await;
    let bad = StatusCode::UNPROCESSABLE_ENTITY;
    let ppo = r#""algo":"ppo","env":"TGV","seeds":2,"episodes":100"#;
    for (sweep, expect) in [
        (
            r#"{"params":[{"key":"actor_lr","values":[1e-4,2]}]}"#,
            "sweep configuration 1 (actor_lr=2): invalid value \"2\" for actor_lr",
        ),
        (r#"{"params":[{"key":"clipp","values":[0.1]}]}"#, r#"unknown key "clipp""#),
        (r#"{"params":[{"key":"gamma","range":{"lo":0.9,"hi":0.99}}]}"#, "a range needs a random search"),
        (r#"{"params":[{"key":"gamma","range":{"lo":0.99,"hi":0.9}}],"sample":4}"#, "is empty"),
        (r#"{"params":[]}"#, "at least one parameter"),
        (r#"{"params":[{"key":"gamma","values":[0.9]}],"sample":100000}"#, "sample = 100000 is not allowed"),
        (r#"{"params":[{"key":"gamma","values":[0.9]}],"grid":true}"#, "grid"),
        (r#"{"params":[{"key":"split","values":["test"]}]}"#, "split cannot be overridden"),
    ] {
        check_refused(&st, &format!(r#"{{{ppo},"sweep":{sweep}}}"#), bad, expect).await;
    }
    let values: Vec<String> = (0..17).map(|i| format!("0.{}", 10 + i)).collect();
    let grid = format!(
        r#"{{{ppo},"sweep":{{"params":[{{"key":"clip","values":[{v}]}},{{"key":"gae_lambda","values":[{v}]}}]}}}}"#,
        v = values.join(",")
    );
    check_refused(&st, &grid, bad, "17 × 17 = 289 configurations is too large (at most 256").await;
    assert!(st.queue.experiments().await.unwrap().is_empty(), "nothing bad was stored");

    let body = format!(r#"{{{ppo},"sweep":{{"params":[{{"key":"clip","values":[0.1,0.2]}}]}}}}"#);
    let (s, v) = submit(&st, &body).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    assert_eq!(v["jobs"].as_array().unwrap().len(), 4);
    let id = v["experiment_id"].as_i64().unwrap();
    let (_, e) = send(&st, "GET", &format!("/api/v1/experiments/{id}"), None, None).await;
    assert_eq!(e["configs"], json!([[["clip", "0.1"]], [["clip", "0.2"]]]));
    assert_eq!(e["jobs"][3]["config"], 1);
    let (s, r) = send(&st, "GET", &format!("/api/v1/experiments/{id}/sweep"), None, None).await;
    assert_eq!(s, StatusCode::OK, "{r}");
    assert_eq!((r["configs"].as_array().unwrap().len(), r["preset_rank"].as_u64()), (2, Some(1)));
    assert_eq!((r["configs"][0]["config"].as_u64(), r["configs"][0]["preset"].as_bool()), (Some(0), Some(true)));
    assert!(r["configs"][0]["iqm"].is_null());
    let (s, _) = send(&st, "GET", "/api/v1/experiments/99/sweep", None, None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn a_state_conflict_is_a_409_and_an_empty_sweep_is_refused_by_the_schema_too() {
    let (_d, st) = state().await;
    let (s, v) = submit(&st, r#"{"algo":"ppo","env":"TGV","seeds":1,"episodes":10}"#).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let job = v["jobs"][0].as_i64().unwrap();
    // A queued job cannot be retried now, but may be once it has failed.
    let (s, v) = send(&st, "POST", &format!("/api/v1/jobs/{job}/retry"), None, Some(TOKEN)).await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    assert!(v["error"].as_str().unwrap().contains("only a failed or cancelled job"), "{v}");
    // The document says what the server accepts: a sweep has 1 to 16 parameters.
    let doc = crate::router::document();
    let params = &doc["components"]["schemas"]["SweepRequest"]["properties"]["params"];
    assert_eq!((params["minItems"].as_u64(), params["maxItems"].as_u64()), (Some(1), Some(16)), "{params}");
    assert_eq!(params["maxItems"].as_u64(), Some(rlflow_core::spec::MAX_SWEEP_PARAMS as u64));
    let (s, v) = submit(&st, r#"{"algo":"ppo","env":"TGV","seeds":1,"sweep":{"params":[]}}"#).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
}

/// DNS rebinding: a page that resolved its own name to this loopback server
/// sends its own name as `Host`; such requests are refused, reads and
/// writes alike, and store nothing.
#[tokio::test]
async fn a_request_naming_another_host_is_refused() {
    let (_d, st) = state().await;
    let with_host = |method: &str, uri: &str, host: &str, body: Option<&str>| {
        let mut req = Request::builder().method(method).uri(uri).header(header::HOST, host);
        req = req.header(header::AUTHORIZATION, format!("Bearer {TOKEN}"));
        match body {
            Some(b) => req.header(header::CONTENT_TYPE, "application/json").body(Body::from(b.to_string())),
            None => req.body(Body::empty()),
        }
        .unwrap()
    };
    for host in ["localhost:7878", "127.0.0.1:7878", "[::1]:7878"] {
        let resp = app(st.clone()).oneshot(with_host("GET", "/api/v1/experiments", host, None)).await.unwrap();
        assert_eq!(resp.status(), StatusCode::OK, "{host}");
    }
    for (method, uri, body) in [
        ("GET", "/api/v1/experiments", None),
        ("GET", "/", None),
        ("POST", "/api/v1/experiments", Some(r#"{"algo": "ppo", "env": "TGV", "seeds": 1, "episodes": 10}"#)),
    ] {
        let resp = app(st.clone()).oneshot(with_host(method, uri, "rebind.evil.example:7878", body)).await.unwrap();
        assert_eq!(resp.status(), StatusCode::FORBIDDEN, "{method} {uri}");
        let bytes = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
        let v: Value = serde_json::from_slice(&bytes).unwrap();
        let msg = v["error"].as_str().unwrap();
        assert!(msg.contains("rebind.evil.example") && msg.contains("--allowed-host"), "{msg}");
    }
    let (_, list) = send(&st, "GET", "/api/v1/experiments", None, None).await;
    assert_eq!(list["experiments"], json!([]), "nothing was stored");
}

/// A server beyond loopback: every documented read but the page, `health`
/// and the document answers 401 without the token (before its handler:
/// the table's baselines are not computed), and the same read with the
/// token is answered; writes keep needing it.
#[tokio::test]
async fn reads_beyond_loopback_need_the_token() {
    use crate::http::{Reads, OPEN_PATHS};
    let any: std::net::SocketAddr = "0.0.0.0:7878".parse().unwrap();
    let lan: std::net::SocketAddr = "10.1.2.3:7878".parse().unwrap();
    let lo: std::net::SocketAddr = "127.0.0.1:7878".parse().unwrap();
    assert_eq!(
        [Reads::for_listen(any, false), Reads::for_listen(lan, false), Reads::for_listen(lo, false)],
        [Reads::Token, Reads::Token, Reads::Public]
    );
    assert_eq!(Reads::for_listen(any, true), Reads::Public);

    let (_d, mut st) = state().await;
    st.reads = Reads::Token;
    let (s, v) = submit(&st, r#"{"algo": "ppo", "env": "TGV", "seeds": 1, "episodes": 10}"#).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let doc = crate::router::document();
    let mut guarded = 0;
    for (path, item) in doc["paths"].as_object().unwrap() {
        if item.get("get").is_none() {
            continue;
        }
        let uri = path.replace("{id}", "1");
        let (s, v) = send(&st, "GET", &uri, None, None).await;
        if OPEN_PATHS.contains(&path.as_str()) {
            assert_eq!(s, StatusCode::OK, "{path} stays open");
            continue;
        }
        assert_eq!(s, StatusCode::UNAUTHORIZED, "GET {path} without the token → {v}");
        assert!(v["error"].as_str().unwrap().contains("--public-reads"), "{v}");
        let (s, _) = send(&st, "GET", &uri, None, Some("wrong-token-wrong-token")).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "GET {path} with a wrong token");
        guarded += 1;
    }
    assert!(guarded >= 9, "{guarded} reads guarded");
    for uri in ["/api/v1/experiments", "/api/v1/experiments/1", "/api/v1/experiments/1/curves", "/api/v1/jobs/1"] {
        let (s, v) = send(&st, "GET", uri, None, Some(TOKEN)).await;
        assert_eq!(s, StatusCode::OK, "GET {uri} with the token → {v}");
    }
    let (s, _) = send(&st, "POST", "/api/v1/experiments/1/cancel", None, None).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED, "a write without the token");
}
