//! End-to-end: a server outage longer than the lease TTL costs no attempt,
//! nor does a server that stood still (SIGSTOP) for longer than it, and
//! `rlflow-cli retry` requeues a cancelled job from its checkpoint.

use std::process::Command;
use std::time::Duration;

use rlflow_e2e::{cli, start_server, start_worker, wait_for};
use serde_json::{json, Value};

const TOKEN: &str = "e2e-outage-token-0123";
const TTL_MS: u64 = 2000;
const BUDGET: u64 = 3000;

async fn get(http: &reqwest::Client, url: &str) -> Option<Value> {
    let r = http.get(url).send().await.ok()?;
    r.status().is_success().then_some(())?;
    r.json().await.ok()
}

async fn submit(http: &reqwest::Client, url: &str) -> i64 {
    let body = json!({"algo": "ppo", "env": "TGV", "seeds": 1, "episodes": BUDGET,
                      "curve_every": 100, "checkpoint_every": 500, "eval_episodes": 100});
    let r = http.post(format!("{url}/api/v1/experiments")).bearer_auth(TOKEN).json(&body).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 201);
    r.json::<Value>().await.unwrap()["jobs"][0].as_i64().unwrap()
}

async fn job(http: &reqwest::Client, url: &str, id: i64) -> Option<Value> {
    get(http, &format!("{url}/api/v1/jobs/{id}")).await
}

/// Wait (up to 5 min) for job `id` to end; its view.
async fn finished(http: &reqwest::Client, url: &str, id: i64) -> Value {
    wait_for("the job to end", Duration::from_secs(300), || async {
        let j = job(http, url, id).await?;
        j["state"].as_str().is_some_and(|s| s != "running" && s != "queued").then_some(j)
    })
    .await
}

async fn episodes(http: &reqwest::Client, url: &str, job_id: i64) -> Vec<u64> {
    let j = job(http, url, job_id).await.unwrap();
    let c = get(http, &format!("{url}/api/v1/experiments/{}/curves", j["experiment_id"])).await.unwrap();
    c["jobs"][0]["points"].as_array().unwrap().iter().map(|p| p["episode"].as_u64().unwrap()).collect()
}

/// With a single attempt allowed, kill -9 the server mid-job for two TTLs:
/// the worker keeps its lease through the restart, the job succeeds on its
/// first attempt and its curve has every point once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_outage_longer_than_the_lease_costs_no_attempt() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("server");
    let ttl = TTL_MS.to_string();
    let extra = ["--lease-ttl-ms", &ttl, "--max-attempts", "1", "--baseline-episodes", "64"];
    let (mut server, url) = start_server(&data, "127.0.0.1:0", TOKEN, &extra);
    let http = reqwest::Client::new();
    let id = submit(&http, &url).await;
    let _w = start_worker(dir.path(), &url, TOKEN, 1, "w");
    wait_for("progress past a checkpoint", Duration::from_secs(120), || async {
        (job(&http, &url, id).await?["episodes_done"].as_u64()? >= 700).then_some(())
    })
    .await;

    let port = url.rsplit(':').next().unwrap().to_string();
    server.kill9();
    tokio::time::sleep(Duration::from_millis(2 * TTL_MS)).await;
    let (_server, url2) = start_server(&data, &format!("127.0.0.1:{port}"), TOKEN, &extra);
    assert_eq!(url2, url);

    let done = finished(&http, &url, id).await;
    assert_eq!((done["state"].as_str(), done["attempts"].as_u64()), (Some("succeeded"), Some(1)), "{done}");
    let want: Vec<u64> = (1..=BUDGET / 100).map(|k| k * 100).collect();
    assert_eq!(episodes(&http, &url, id).await, want);
}

/// SIGSTOP the server for three TTLs mid-job (a VM pause, a stalled disk),
/// then SIGCONT: the reaper sees that it stood still and gives the held-up
/// heartbeats a TTL before reaping anything, so with one attempt allowed the
/// job still succeeds, and its curve and score equal those of the same job
/// run without the stall.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_that_stood_still_reaps_no_lease() {
    let dir = tempfile::tempdir().unwrap();
    let ttl = TTL_MS.to_string();
    let extra = ["--lease-ttl-ms", &ttl, "--max-attempts", "1", "--baseline-episodes", "64"];
    let (server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &extra);
    let http = reqwest::Client::new();
    let stalled = submit(&http, &url).await;
    let _w = start_worker(dir.path(), &url, TOKEN, 1, "w");
    wait_for("progress past a checkpoint", Duration::from_secs(120), || async {
        (job(&http, &url, stalled).await?["episodes_done"].as_u64()? >= 700).then_some(())
    })
    .await;

    server.signal("STOP");
    tokio::time::sleep(Duration::from_millis(3 * TTL_MS)).await;
    server.signal("CONT");

    let a = finished(&http, &url, stalled).await;
    assert_eq!((a["state"].as_str(), a["attempts"].as_u64()), (Some("succeeded"), Some(1)), "{a}");
    let log = server.log_text();
    assert!(log.contains("the server stood still"), "the stall was noticed:\n{log}");
    assert!(!log.contains("leases expired"), "no lease was reaped:\n{log}");

    // The same job again, without a stall: the same curve and score.
    let calm = submit(&http, &url).await;
    let b = finished(&http, &url, calm).await;
    assert_eq!(b["state"].as_str(), Some("succeeded"), "{b}");
    assert_eq!(a["eval_mean"], b["eval_mean"]);
    let curve = |id: i64| {
        let http = &http;
        let url = &url;
        async move {
            let j = job(http, url, id).await.unwrap();
            get(http, &format!("{url}/api/v1/experiments/{}/curves", j["experiment_id"])).await.unwrap()["jobs"][0]
                ["points"]
                .clone()
        }
    };
    assert_eq!(curve(stalled).await, curve(calm).await);
}

/// A cancelled job, retried with `rlflow-cli retry`, resumes from its
/// checkpoint and succeeds; retrying a job that is not failed or cancelled
/// is refused with its state.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn retry_requeues_a_cancelled_job_from_its_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let extra = ["--lease-ttl-ms", "10000", "--baseline-episodes", "64"];
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &extra);
    let http = reqwest::Client::new();
    let id = submit(&http, &url).await;
    let w = start_worker(dir.path(), &url, TOKEN, 1, "w");
    let stored_at = wait_for("a checkpoint", Duration::from_secs(120), || async {
        let r = http.get(format!("{url}/api/v1/jobs/{id}/checkpoint")).send().await.ok()?;
        r.status().is_success().then(|| r.headers()["x-episodes-done"].to_str().unwrap().parse::<u64>().unwrap())
    })
    .await;
    let exp = job(&http, &url, id).await.unwrap()["experiment_id"].as_i64().unwrap();
    let r = http.post(format!("{url}/api/v1/experiments/{exp}/cancel")).bearer_auth(TOKEN).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);

    let retry = |job_id: i64| {
        Command::new(cli())
            .args(["retry", &job_id.to_string(), "--json"])
            .env("RLFLOW_SERVER", &url)
            .env("RLFLOW_TOKEN", TOKEN)
            .output()
            .unwrap()
    };
    let out = retry(id);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((v["job_id"].as_i64(), v["state"].as_str()), (Some(id), Some("queued")), "{v}");

    wait_for("the retried job to resume from its checkpoint", Duration::from_secs(60), || async {
        w.log_text().lines().any(|l| l.contains(&format!("job.id={id}")) && l.contains("resume_from=")).then_some(())
    })
    .await;
    let done = wait_for("the job to succeed", Duration::from_secs(300), || async {
        let j = job(&http, &url, id).await?;
        (j["state"] == "succeeded").then_some(j)
    })
    .await;
    assert_eq!(done["episodes_done"], BUDGET, "{done}");
    assert!(stored_at >= 500);
    // Nothing to retry in a succeeded job.
    let out = retry(id);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("succeeded") && err.contains("failed or cancelled"), "{err}");
}
