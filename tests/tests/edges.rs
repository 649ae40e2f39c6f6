//! End-to-end: what the real binaries refuse at their edges, and how.
//!
//! The CLI's reproductions of bad numbers answer at once with the value and
//! its range; clap's whole message names a missing argument and the allowed
//! values; a server with a short token does not start; the worker protocol
//! refuses curve points outside the budget or going back (and accepts
//! re-sends); a gRPC Submit with only `curve_every` set takes the defaults;
//! a new attempt shows its own progress; the server answers to its own
//! `Host` names only.

use std::process::Command;
use std::time::{Duration, Instant};

use rlflow_e2e::{binaries, cli, start_server};
use rlflow_proto as pb;
use serde_json::{json, Value};

const TOKEN: &str = "e2e-edges-token-0123";

/// Run the CLI; (exit code, stderr).
fn cli_fails(args: &[&str]) -> (i32, String) {
    let t0 = Instant::now();
    let out = Command::new(cli()).args(args).env("RLFLOW_SERVER", "http://127.0.0.1:9").output().unwrap();
    assert!(t0.elapsed() < Duration::from_secs(10), "{args:?} took {:?}", t0.elapsed());
    assert!(!out.status.success(), "{args:?} succeeded");
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn the_cli_refuses_unbounded_numbers_at_once_naming_value_and_range() {
    for (args, want) in [
        (&["eval", "surf", "TGV", "--tau", "1e50", "--episodes", "10"][..], &["1e50", "--tau", "[0, 100]"][..]),
        (&["eval", "surf", "TGV", "--set", "v=1e308", "--episodes", "10"], &["1e308", "v", "[0, 100]"]),
        (&["eval", "surf", "TGV", "--set", "decisions=9223372036854775807"], &["9223372036854775807", "[1, 1000000]"]),
        (&["eval", "surf", "TGV", "--set", "dt=0"], &["\"0\"", "dt", "expected"]),
        (&["eval", "surf", "TGV", "--set", "v=0"], &["v", "[0.001, 100]"]),
        (&["eval", "surf", "TGV", "--episodes", "100000000000"], &["100000000000", "[1, 10000000]"]),
        (&["train", "ppo", "TGV", "--set", "actor_lr=1e300"], &["actor_lr", "expected"]),
        (&["train", "ppo", "TGV", "--set", "n_envs=100000", "--set", "rollout=100"], &["10000000 samples", "at most"]),
        (&["train", "ppo", "TGV", "--seed", "-1"], &["-1 is not allowed", "[0, 9223372036854775807]"]),
        (
            &["eval", "naive", "TGV", "--seed", "9223372036854775808"],
            &["9223372036854775808", "[0, 9223372036854775807]"],
        ),
        (&["eval", "naive", "TGV", "--seed", "x1"], &["\"x1\" is not an integer"]),
        (&["train", "a2c", "TGV", "--seeds", "0-3,2"], &["seed 2 appears twice", "0-9 or 0,3,5"]),
        (&["train", "a2c", "TGV", "--seeds", "4-1"], &["\"4-1\" is an empty range"]),
        (&["train", "a2c", "TGV", "--seeds", "0-100"], &["more than 100 seeds"]),
        (&["train", "a2c", "TGV", "--seeds", "1,x"], &["\"x\" is not a seed or a range"]),
        (&["train", "a2c", "TGV", "--seeds", "0-2", "--seed", "1"], &["--seed", "cannot be used with"]),
        (&["train", "a2c", "TGV", "--seeds", "0-2", "--out", "m.json"], &["must hold {seed}"]),
    ] {
        let (_, err) = cli_fails(args);
        for w in want {
            assert!(err.contains(w), "{args:?}: {err:?} should name {w:?}");
        }
        assert!(!err.contains("NaN"), "{args:?}: {err}");
    }
}

#[test]
fn clap_errors_keep_their_whole_message() {
    let (code, err) = cli_fails(&["table", "--format", "html"]);
    assert_eq!(code, 2);
    assert!(err.contains("html") && err.contains("markdown") && err.contains("csv") && err.contains("latex"), "{err}");
    let (_, err) = cli_fails(&["eval", "surf", "TGV", "--seed", "-1"]);
    assert!(err.contains("--seed") && err.contains("-1"), "{err}");
    let (code, err) = cli_fails(&["eval"]);
    assert_eq!(code, 2);
    assert!(err.contains("<POLICY>") && err.contains("<ENV>"), "names the missing arguments: {err}");
    assert!(err.contains("(usage: rlflow-cli eval ") && err.contains("<POLICY> <ENV>; --help for more)"), "{err}");
    // Each on one line, as docs/contract.md promises.
    for args in [
        &["table", "--format", "html"][..],
        &["eval", "surf", "TGV", "--seed", "-1"],
        &["eval"],
        &["eval", "naive", "TGV", "--bogus"],
    ] {
        let (code, err) = cli_fails(args);
        assert_eq!((code, err.trim().lines().count()), (2, 1), "{args:?}: {err}");
    }
}

#[test]
fn a_server_with_a_short_token_does_not_start() {
    let (server, _) = binaries();
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(server)
        .args(["--listen", "127.0.0.1:0", "--workers", "0", "--data-dir"])
        .arg(dir.path())
        .env("RLFLOW_TOKEN", "x")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("1 bytes") && err.contains("at least 16"), "{err}");
}

async fn get(http: &reqwest::Client, url: &str) -> Value {
    http.get(url).send().await.unwrap().json().await.unwrap()
}

fn points(episodes: &[u64]) -> Vec<pb::CurvePoint> {
    episodes.iter().map(|&episode| pb::CurvePoint { episode, score: 0.5, eval: None }).collect()
}

async fn record(client: &mut rlflow_worker::Client, lease: pb::Lease, episodes: &[u64]) -> Result<u64, tonic::Status> {
    let msg = pb::RecordRequest {
        lease: Some(lease),
        item: Some(pb::record_request::Item::Points(pb::CurvePoints { points: points(episodes) })),
    };
    client.record(tokio_stream::once(msg)).await.map(|r| r.into_inner().points)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_worker_protocol_refuses_bad_curve_points_and_accepts_re_sends() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &["--baseline-episodes", "64"]);
    let http = reqwest::Client::new();
    let body = json!({"algo": "ppo", "env": "TGV", "seeds": 1, "episodes": 1000, "curve_every": 100});
    let r = http.post(format!("{url}/api/v1/experiments")).bearer_auth(TOKEN).json(&body).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let job = r.json::<Value>().await.unwrap()["jobs"][0].as_i64().unwrap();

    let mut client = rlflow_worker::client(&url, TOKEN, None).unwrap();
    let leased =
        client.lease(pb::LeaseRequest { worker_id: "probe".into(), wait_ms: 1000, experiment_id: None }).await.unwrap();
    let lease = leased.into_inner().job.unwrap().lease.unwrap();
    assert_eq!(lease.job_id, job);

    assert_eq!(record(&mut client, lease, &[100, 200]).await.unwrap(), 2);
    // Sent again (the confirmation was lost): accepted, nothing changes.
    assert_eq!(record(&mut client, lease, &[100, 200]).await.unwrap(), 2);
    for (episodes, code, want) in [
        (&[50u64][..], tonic::Code::InvalidArgument, "comes after episode 200"),
        (&[u64::MAX], tonic::Code::InvalidArgument, "expected an episode in [1, 1000]"),
        (&[1001], tonic::Code::InvalidArgument, "outside its budget"),
        (&[0], tonic::Code::InvalidArgument, "[1, 1000]"),
        (&[300, 250], tonic::Code::InvalidArgument, "episode 250"),
    ] {
        let s = record(&mut client, lease, episodes).await.unwrap_err();
        assert_eq!(s.code(), code, "{episodes:?}: {s:?}");
        assert!(s.message().contains(want), "{episodes:?}: {:?} should say {want:?}", s.message());
    }
    let curve = get(&http, &format!("{url}/api/v1/experiments/1/curves")).await;
    let stored: Vec<u64> =
        curve["jobs"][0]["points"].as_array().unwrap().iter().map(|p| p["episode"].as_u64().unwrap()).collect();
    assert_eq!(stored, [100, 200], "a refused batch stores nothing");

    // A checkpoint at 200, progress to 400, then the job is given back: the
    // next attempt shows the checkpoint's progress, not the furthest.
    let ck = pb::RecordRequest {
        lease: Some(lease),
        item: Some(pb::record_request::Item::Checkpoint(pb::Checkpoint {
            episodes_done: 200,
            bytes: vec![1u8].into(),
        })),
    };
    client.record(tokio_stream::once(ck)).await.unwrap();
    record(&mut client, lease, &[300, 400]).await.unwrap();
    assert_eq!(get(&http, &format!("{url}/api/v1/jobs/{job}")).await["episodes_done"], 400);
    let give_back =
        pb::ReportRequest { lease: Some(lease), outcome: Some(pb::report_request::Outcome::GiveBack(pb::GiveBack {})) };
    client.report(give_back).await.unwrap();
    let again =
        client.lease(pb::LeaseRequest { worker_id: "probe".into(), wait_ms: 1000, experiment_id: None }).await.unwrap();
    let again = again.into_inner().job.unwrap();
    assert_eq!(again.checkpoint.map(|c| c.episodes_done), Some(200));
    assert_eq!(get(&http, &format!("{url}/api/v1/jobs/{job}")).await["episodes_done"], 200);
    // The resumed attempt replays 300 and 400: re-sends, accepted.
    let lease2 = again.lease.unwrap();
    assert_eq!(record(&mut client, lease2, &[300, 400, 500]).await.unwrap(), 3);
}

/// Durations and counts given to the server are bounded where they are
/// read: a lease TTL past 2⁶³ ms once wrapped negative and expired every
/// lease at once.
#[test]
fn the_server_refuses_unbounded_durations_and_counts_naming_the_range() {
    let (server, worker) = binaries();
    let dir = tempfile::tempdir().unwrap();
    // The worker's errors are one line too.
    let out = Command::new(worker).args(["--server", "http://127.0.0.1:9", "--slots", "many"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--slots") && err.contains("many"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    for (flag, value, range) in [
        ("--lease-ttl-ms", "9223372036854776808", "100..=604800000"),
        ("--lease-ttl-ms", "604800001", "100..=604800000"),
        ("--lease-ttl-ms", "99", "100..=604800000"),
        ("--max-attempts", "4294967295", "1..=1000"),
        ("--curve-every", "1000000001", "1..=1000000000"),
        ("--eval-episodes", "10000001", "1..=10000000"),
    ] {
        let out = Command::new(server)
            .args(["--listen", "127.0.0.1:0", "--workers", "0", flag, value, "--data-dir"])
            .arg(dir.path())
            .env("RLFLOW_TOKEN", "e2e-edges-token-long-enough")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag} {value}: {err}");
        assert!(err.contains(flag) && err.contains(value) && err.contains(range), "{flag} {value}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "one line, as docs/contract.md promises: {err}");
    }
    assert!(!dir.path().join("rlflow.sqlite").exists(), "nothing was created");
}

/// The real server answers to its own names only (DNS rebinding), adds
/// the ones `--allowed-host` gives, and refuses a malformed one at start.
#[tokio::test]
async fn the_server_answers_to_its_names_only() {
    let (server, _) = binaries();
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(server)
        .args(["--listen", "127.0.0.1:0", "--workers", "0", "--allowed-host", "http://lab.example", "--data-dir"])
        .arg(dir.path())
        .env("RLFLOW_TOKEN", TOKEN)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("http://lab.example") && err.contains("without scheme or port"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");

    let (_s, url) = start_server(dir.path(), "127.0.0.1:0", TOKEN, &["--allowed-host", "Lab.Example"]);
    let port = url.rsplit(':').next().unwrap();
    let http = reqwest::Client::new();
    let status = |host: String| {
        let (http, url) = (http.clone(), url.clone());
        async move {
            let r = http.get(format!("{url}/api/v1/experiments")).header("host", host).send().await.unwrap();
            let status = r.status().as_u16();
            (status, r.text().await.unwrap())
        }
    };
    for host in [format!("127.0.0.1:{port}"), format!("localhost:{port}"), format!("lab.example:{port}")] {
        assert_eq!(status(host.clone()).await.0, 200, "{host}");
    }
    let (code, body) = status(format!("rebind.evil.example:{port}")).await;
    assert_eq!(code, 403, "{body}");
    assert!(body.contains("lab.example") && body.contains("--allowed-host"), "{body}");
}

/// One override crosses the system as one typed value: an out-of-bounds
/// value sent through each entry point (the CLI's local training and
/// evaluation, the CLI's submission to a server, the REST API in either of
/// its forms) is refused with the same named error, the one the config's
/// declaration gives, and nothing is stored. (Python's `make` gives the
/// same message: python/tests/test_overrides.py.)
#[tokio::test]
async fn an_out_of_bounds_override_gets_the_same_named_error_at_every_entry_point() {
    const KAPPA: &str = r#"invalid value "5" for kappa_lr (expected a number in [0, 1])"#;
    const SPEED: &str = r#"invalid value "1000" for v (expected a number in [0, 100])"#;
    let dir = tempfile::tempdir().unwrap();
    let (_s, url) = start_server(dir.path(), "127.0.0.1:0", TOKEN, &[]);
    let cli_err = |args: &[&str]| {
        let out = Command::new(cli()).args(args).env("RLFLOW_TOKEN", TOKEN).output().unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    for (set, want) in [("kappa_lr=5", KAPPA), ("v=1000", SPEED)] {
        let local = cli_err(&["train", "ppo", "TGV", "--set", set, "--episodes", "10"]);
        assert!(local.contains(want), "train --set {set}: {local}");
        let submitted = cli_err(&["--server", &url, "submit", "ppo", "TGV", "--seeds", "1", "--set", set]);
        assert!(submitted.contains(want), "submit --set {set}: {submitted}");
    }
    let eval = cli_err(&["eval", "surf", "TGV", "--set", "v=1000", "--episodes", "10"]);
    assert!(eval.contains(SPEED), "eval --set v=1000: {eval}");

    let http = reqwest::Client::new();
    for (overrides, want) in [
        (json!({"kappa_lr": 5}), KAPPA),
        (json!(["kappa_lr=5"]), KAPPA),
        (json!({"v": 1000}), SPEED),
        (json!(["v=1000"]), SPEED),
    ] {
        let body = json!({"algo": "ppo", "env": "TGV", "seeds": 1, "overrides": overrides});
        let r = http.post(format!("{url}/api/v1/experiments")).bearer_auth(TOKEN).json(&body).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 422, "{body}");
        let v: Value = r.json().await.unwrap();
        assert_eq!(v["error"], want, "{body}");
    }
    let list: Value = http.get(format!("{url}/api/v1/experiments")).send().await.unwrap().json().await.unwrap();
    assert_eq!(list["experiments"].as_array().map(Vec::len), Some(0), "nothing stored: {list}");
}
