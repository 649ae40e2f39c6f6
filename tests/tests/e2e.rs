//! End-to-end: the real server and worker binaries on loopback.

use std::collections::BTreeMap;
use std::time::Duration;

use rlflow_e2e::{start_server, start_worker, start_worker_with, wait_for};
use serde_json::{json, Value};

const TOKEN: &str = "e2e-token-0123456789";

async fn get(http: &reqwest::Client, url: &str) -> Option<Value> {
    let r = http.get(url).send().await.ok()?;
    if !r.status().is_success() {
        return None;
    }
    r.json().await.ok()
}

async fn post(http: &reqwest::Client, url: &str, body: &str, token: Option<&str>) -> (u16, Value) {
    let mut req = http.post(url).header("content-type", "application/json").body(body.to_string());
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    let r = req.send().await.expect("request");
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

fn episodes(curve: &Value) -> Vec<u64> {
    curve["points"].as_array().unwrap().iter().map(|p| p["episode"].as_u64().unwrap()).collect()
}

/// Submit PPO on TGV with 2 seeds to a server with two worker processes;
/// `kill -9` a worker mid-job, then the server mid-run; everything finishes
/// and every curve is whole.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jobs_survive_a_killed_worker_and_a_killed_server() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("server");
    let extra = ["--lease-ttl-ms", "2000", "--baseline-episodes", "64"];
    let (mut server, url) = start_server(&data, "127.0.0.1:0", TOKEN, &extra);
    let http = reqwest::Client::new();

    const BUDGET: u64 = 4000;
    const CURVE_EVERY: u64 = 100;
    let body = json!({"algo": "ppo", "env": "TGV", "seeds": 2, "episodes": BUDGET,
                      "curve_every": CURVE_EVERY, "checkpoint_every": 500, "eval_episodes": 200});
    let (status, sub) = post(&http, &format!("{url}/api/v1/experiments"), &body.to_string(), Some(TOKEN)).await;
    assert_eq!(status, 201, "{sub}");
    let exp = sub["experiment_id"].as_i64().unwrap();
    let exp_url = format!("{url}/api/v1/experiments/{exp}");

    // Worker A first, so that it surely holds a job; then worker B.
    let mut a = start_worker(dir.path(), &url, TOKEN, 1, "wa");
    let a_tag = format!("wa-{}/", a.child.id());
    let job_of_a = wait_for("worker A to lease a job", Duration::from_secs(60), || async {
        let e = get(&http, &exp_url).await?;
        e["jobs"].as_array()?.iter().find(|j| j["worker"].as_str().is_some_and(|w| w.starts_with(&a_tag)))?["id"]
            .as_i64()
    })
    .await;
    let b = start_worker(dir.path(), &url, TOKEN, 2, "wb");

    // Once A's job stored a checkpoint, kill A without warning.
    let ckpt_url = format!("{url}/api/v1/jobs/{job_of_a}/checkpoint");
    let stored_at = wait_for("a checkpoint of A's job", Duration::from_secs(120), || async {
        let r = http.get(&ckpt_url).send().await.ok()?;
        r.status().is_success().then(|| r.headers()["x-episodes-done"].to_str().unwrap().parse::<u64>().unwrap())
    })
    .await;
    a.kill9();
    eprintln!("killed worker A holding job {job_of_a} with a checkpoint at episode {stored_at}");

    // B takes the job over once the lease expires, from the checkpoint.
    let b_tag = format!("wb-{}/", b.child.id());
    wait_for("job to be re-leased by B", Duration::from_secs(60), || async {
        let j = get(&http, &format!("{url}/api/v1/jobs/{job_of_a}")).await?;
        (j["state"] == "running" && j["worker"].as_str().is_some_and(|w| w.starts_with(&b_tag)) && j["attempts"] == 2)
            .then_some(())
    })
    .await;

    // Mid-run, snapshot what the server acknowledged, then kill -9 it.
    wait_for("progress after the re-lease", Duration::from_secs(60), || async {
        let j = get(&http, &format!("{url}/api/v1/jobs/{job_of_a}")).await?;
        (j["episodes_done"].as_u64()? >= stored_at + 2 * CURVE_EVERY).then_some(())
    })
    .await;
    let before: Value = get(&http, &format!("{exp_url}/curves")).await.unwrap();
    let status_before = get(&http, &exp_url).await.unwrap();
    assert!(status_before["jobs"].as_array().unwrap().iter().any(|j| j["state"] == "running"), "killed mid-run");
    let port = url.rsplit(':').next().unwrap().to_string();
    server.kill9();
    eprintln!("killed the server; restarting it on port {port}");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (_server, url2) = start_server(&data, &format!("127.0.0.1:{port}"), TOKEN, &extra);
    assert_eq!(url2, url);

    // Everything finishes.
    let done = wait_for("every job to succeed", Duration::from_secs(300), || async {
        let e = get(&http, &exp_url).await?;
        let jobs = e["jobs"].as_array()?;
        if let Some(bad) = jobs.iter().find(|j| j["state"] == "failed" || j["state"] == "cancelled") {
            panic!("a job ended badly: {bad}");
        }
        jobs.iter().all(|j| j["state"] == "succeeded").then(|| e.clone())
    })
    .await;
    let jobs = done["jobs"].as_array().unwrap();
    let killed = jobs.iter().find(|j| j["id"] == job_of_a).unwrap();
    assert!(killed["attempts"].as_u64().unwrap() >= 2, "{killed}");
    for j in jobs {
        assert_eq!(j["episodes_done"], BUDGET, "{j}");
        assert!(j["eval_mean"].as_f64().unwrap() > 0.5, "{j}");
        let model = http.get(format!("{url}/api/v1/jobs/{}/model", j["id"])).send().await.unwrap();
        assert_eq!(model.status().as_u16(), 200);
        assert!(!model.bytes().await.unwrap().is_empty());
    }

    // Every curve has each episode once: exactly the grid 100, 200, …, BUDGET.
    let after: Value = get(&http, &format!("{exp_url}/curves")).await.unwrap();
    let expect: Vec<u64> = (1..=BUDGET / CURVE_EVERY).map(|k| k * CURVE_EVERY).collect();
    for c in after["jobs"].as_array().unwrap() {
        assert_eq!(episodes(c), expect, "job {}: duplicated or missing episodes", c["job_id"]);
    }
    // Nothing acknowledged before the server died was lost or changed.
    let scores = |v: &Value| -> BTreeMap<(i64, u64), f64> {
        v["jobs"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|c| {
                let id = c["job_id"].as_i64().unwrap();
                c["points"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(move |p| ((id, p["episode"].as_u64().unwrap()), p["score"].as_f64().unwrap()))
            })
            .collect()
    };
    let (before, after) = (scores(&before), scores(&after));
    assert!(!before.is_empty());
    for (k, v) in &before {
        assert_eq!(after.get(k), Some(v), "acknowledged point {k:?} lost or changed");
    }
    // B resumed the killed job from its checkpoint rather than from scratch.
    let b_log = b.log_text();
    let resumed = b_log
        .lines()
        .any(|l| l.contains(&format!("job.id={job_of_a}")) && l.contains("training") && l.contains("resume_from="));
    assert!(resumed, "worker B did not resume job {job_of_a} from a checkpoint:\n{b_log}");
}

/// The edge: 401 without a token, 400/422 with a message for bad bodies.
/// A worker that trains an experiment's seeds in lockstep gives each job
/// the curve, score and model that a worker training them one by one gives,
/// and each its share of the CPU time.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lockstep_worker_gives_each_seed_its_result_alone() {
    let dir = tempfile::tempdir().unwrap();
    let http = reqwest::Client::new();
    let body = json!({"algo": "ql", "env": "TGV", "seeds": 3, "episodes": 300, "overrides": ["norm_samples=2000"],
                      "curve_every": 50, "checkpoint_every": 100, "eval_episodes": 50});
    let mut results = Vec::new();
    for (name, extra) in [("lockstep", &["--lockstep-seeds", "3"][..]), ("alone", &["--lockstep-seeds", "1"][..])] {
        let (_server, url) = start_server(&dir.path().join(format!("server-{name}")), "127.0.0.1:0", TOKEN, &[]);
        let (status, sub) = post(&http, &format!("{url}/api/v1/experiments"), &body.to_string(), Some(TOKEN)).await;
        assert_eq!(status, 201, "{sub}");
        let exp_url = format!("{url}/api/v1/experiments/{}", sub["experiment_id"]);
        let worker = start_worker_with(dir.path(), &url, TOKEN, 1, &format!("w-{name}"), extra);
        let done = wait_for("every job to succeed", Duration::from_secs(300), || async {
            let e = get(&http, &exp_url).await?;
            e["jobs"].as_array()?.iter().all(|j| j["state"] == "succeeded").then_some(e)
        })
        .await;
        let curves = get(&http, &format!("{exp_url}/curves")).await.unwrap();
        let mut jobs = Vec::new();
        for j in done["jobs"].as_array().unwrap() {
            let model = http.get(format!("{url}/api/v1/jobs/{}/model", j["id"])).send().await.unwrap();
            jobs.push((j["seed"].clone(), j["eval_mean"].clone(), j["cpu_s"].clone(), model.bytes().await.unwrap()));
        }
        results.push((jobs, curves, worker.log_text()));
    }
    let ((lock, lock_curves, lock_log), (alone, alone_curves, _)) = (&results[0], &results[1]);
    assert!(lock_log.contains("training in lockstep"), "{lock_log}");
    let points = |c: &Value| -> Vec<(Value, Value)> {
        c["jobs"].as_array().unwrap().iter().map(|j| (j["seed"].clone(), j["points"].clone())).collect()
    };
    assert_eq!(points(lock_curves), points(alone_curves), "curves");
    assert!(points(lock_curves).iter().all(|(_, p)| p.as_array().unwrap().len() >= 6));
    for (l, a) in lock.iter().zip(alone) {
        assert_eq!((&l.0, &l.1, &l.3), (&a.0, &a.1, &a.3), "seed {}: score or model", l.0);
        assert!(l.2.as_f64().is_some_and(|c| c > 0.0), "seed {}: its share of the CPU time, {}", l.0, l.2);
    }
}

#[tokio::test]
async fn the_server_refuses_bad_requests_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, url) = start_server(dir.path(), "127.0.0.1:0", TOKEN, &[]);
    let http = reqwest::Client::new();
    let submit = format!("{url}/api/v1/experiments");
    let good = r#"{"algo":"ppo","env":"TGV","seeds":2,"episodes":100}"#;

    let (s, v) = post(&http, &submit, good, None).await;
    assert_eq!((s, v["error"].as_str()), (401, Some("missing or wrong bearer token")));
    let (s, _) = post(&http, &submit, good, Some("not-the-token")).await;
    assert_eq!(s, 401);
    let (s, _) = post(&http, &format!("{url}/api/v1/experiments/1/cancel"), "", None).await;
    assert_eq!(s, 401);

    let cases: &[(&str, u16, &str)] = &[
        (r#"{"algo":"ppo","env":"TGW","seeds":2}"#, 422, r#"unknown env "TGW""#),
        (r#"{"algo":"ddpg","env":"TGV","seeds":2}"#, 422, r#"unknown algorithm "ddpg""#),
        (r#"{"algo":"ppo","env":"TGV","seeds":0}"#, 422, "seeds = 0 is not allowed"),
        (r#"{"algo":"ppo","env":"TGV","seeds":100000}"#, 422, "seeds = 100000 is not allowed"),
        (r#"{"algo":"ppo","env":"TGV","seeds":1,"overrides":["gamma=2"]}"#, 422, "gamma"),
        ("this is not JSON", 400, "JSON"),
    ];
    for (body, status, expect) in cases {
        let (s, v) = post(&http, &submit, body, Some(TOKEN)).await;
        let msg = v["error"].as_str().unwrap_or_default();
        assert_eq!(s, *status, "{body} → {v}");
        assert!(msg.contains(expect), "{body} → {msg:?} should contain {expect:?}");
    }
    let huge = format!(r#"{{"algo":"ppo","env":"TGV","seeds":1,"pad":"{}"}}"#, "x".repeat(1 << 20));
    let (s, v) = post(&http, &submit, &huge, Some(TOKEN)).await;
    assert_eq!(s, 400, "{v}");
    assert!(v["error"].as_str().unwrap().contains("too large"));
    let list = get(&http, &submit).await.unwrap();
    assert_eq!(list["experiments"], json!([]), "nothing bad was stored");

    let (s, v) = post(&http, &submit, good, Some(TOKEN)).await;
    assert_eq!(s, 201, "{v}");
}

/// SIGTERM: a worker gives its running job back at once, not after its lease
/// expires, keeping the checkpointed progress, and exits cleanly; the next
/// worker resumes the job from that checkpoint.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_terminated_worker_gives_its_job_back() {
    let dir = tempfile::tempdir().unwrap();
    // A lease far longer than the test waits: only a give-back requeues in time.
    let extra = ["--lease-ttl-ms", "600000", "--baseline-episodes", "64"];
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &extra);
    let http = reqwest::Client::new();
    let body = json!({"algo": "ppo", "env": "TGV", "seeds": 1, "episodes": 1_000_000,
                      "curve_every": 100, "checkpoint_every": 500, "eval_episodes": 200});
    let (status, sub) = post(&http, &format!("{url}/api/v1/experiments"), &body.to_string(), Some(TOKEN)).await;
    assert_eq!(status, 201, "{sub}");
    let exp = sub["experiment_id"].as_i64().unwrap();
    let exp_url = format!("{url}/api/v1/experiments/{exp}");

    let mut a = start_worker(dir.path(), &url, TOKEN, 1, "wa");
    let job = wait_for("worker A to run the job", Duration::from_secs(60), || async {
        let e = get(&http, &exp_url).await?;
        let j = &e["jobs"][0];
        (j["state"] == "running").then(|| j["id"].as_i64())?
    })
    .await;
    let job_url = format!("{url}/api/v1/jobs/{job}");
    let ckpt_url = format!("{job_url}/checkpoint");
    let stored_at = wait_for("a checkpoint of the job", Duration::from_secs(120), || async {
        let r = http.get(&ckpt_url).send().await.ok()?;
        r.status().is_success().then(|| r.headers()["x-episodes-done"].to_str().unwrap().parse::<u64>().unwrap())
    })
    .await;

    let exit =
        a.terminate(Duration::from_secs(30)).unwrap_or_else(|| panic!("worker A ignored SIGTERM:\n{}", a.log_text()));
    assert!(exit.success(), "worker A exited with {exit}:\n{}", a.log_text());
    let j = get(&http, &job_url).await.unwrap();
    assert_eq!(j["state"], "queued", "given back on exit, not left to its lease: {j}");
    assert_eq!(j["attempts"], 0, "a give-back is not a failed attempt: {j}");
    assert!(j["episodes_done"].as_u64().unwrap() >= stored_at, "progress kept: {j}");

    let b = start_worker(dir.path(), &url, TOKEN, 1, "wb");
    let b_tag = format!("wb-{}/", b.child.id());
    wait_for("worker B to take the job over", Duration::from_secs(60), || async {
        let j = get(&http, &job_url).await?;
        (j["state"] == "running" && j["worker"].as_str().is_some_and(|w| w.starts_with(&b_tag))).then_some(())
    })
    .await;
    wait_for("worker B to log the resume", Duration::from_secs(30), || async {
        b.log_text()
            .lines()
            .any(|l| l.contains(&format!("job.id={job}")) && l.contains("training") && l.contains("resume_from="))
            .then_some(())
    })
    .await;

    let (s, v) = post(&http, &format!("{exp_url}/cancel"), "", Some(TOKEN)).await;
    assert_eq!(s, 200, "{v}");
    wait_for("the cancel to reach worker B", Duration::from_secs(60), || async {
        (get(&http, &job_url).await?["state"] == "cancelled").then_some(())
    })
    .await;
}

/// A remote worker with an empty data directory downloads the server's TURB
/// record, checks it against the announced sha256, trains on it, and ends up
/// with exactly the server's bytes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_remote_worker_fetches_the_servers_turb_record() {
    use rlflow_core::flow::turb::{dataset_path, generate, TurbDatasetConfig};
    let dir = tempfile::tempdir().unwrap();
    let server_dir = dir.path().join("server");
    // The default record takes minutes to compute; a 32² one with the same
    // frames and layout takes a second and travels the same way. It sits
    // under the default record's name, where the server looks.
    let mut cfg = TurbDatasetConfig::default();
    cfg.dns.n = 32;
    cfg.dns.hyperviscosity = 1e-7;
    cfg.spinup_time = 1.0;
    let record = dataset_path(&server_dir);
    std::fs::create_dir_all(&server_dir).unwrap();
    generate(&record, &cfg, &mut |_| {}).expect("small TURB record");
    let server_sha = rlflow_core::dataset::verify(&record).unwrap();

    let extra = ["--baseline-episodes", "32"];
    let (_server, url) = start_server(&server_dir, "127.0.0.1:0", TOKEN, &extra);
    let http = reqwest::Client::new();
    let body = json!({"algo": "ppo", "env": "TURB", "seeds": 1, "episodes": 100,
                      "curve_every": 50, "checkpoint_every": 50, "eval_episodes": 50});
    let (status, sub) = post(&http, &format!("{url}/api/v1/experiments"), &body.to_string(), Some(TOKEN)).await;
    assert_eq!(status, 201, "{sub}");
    let exp_url = format!("{url}/api/v1/experiments/{}", sub["experiment_id"]);

    let w = start_worker(dir.path(), &url, TOKEN, 1, "remote");
    let job = wait_for("the TURB job to succeed", Duration::from_secs(180), || async {
        let e = get(&http, &exp_url).await?;
        let j = e["jobs"][0].clone();
        assert_ne!(j["state"], "failed", "{j}\n{}", w.log_text());
        (j["state"] == "succeeded").then_some(j)
    })
    .await;
    assert_eq!(job["episodes_done"], 100, "{job}");
    let local = dataset_path(&dir.path().join("remote"));
    assert_eq!(rlflow_core::dataset::verify(&local).unwrap(), server_sha, "the worker's copy differs");
    assert!(w.log_text().contains("TURB dataset downloaded and verified"), "{}", w.log_text());
}
