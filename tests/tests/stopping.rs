//! End-to-end: cancel and SIGTERM stop a job within a second, whatever its
//! budget, curve period or episode length, and whether it is training or
//! evaluating, and the slot takes the next job.
//!
//! The jobs here write no curve point and no checkpoint before the end of
//! their budget (`curve_every` is larger than it); one of them has episodes
//! of 10⁵ decisions (10⁷ RK4 steps, the most allowed), one is in its final
//! evaluation of 2·10⁶ episodes, one spends nearly all its time in
//! `eval_peak` evaluations of 10⁵ episodes: only a stop checked inside the
//! learner's loop and between the evaluator's batches, heard from a held
//! heartbeat, can end them in time.

use std::time::{Duration, Instant};

use rlflow_e2e::{start_server, start_worker, wait_for};
use serde_json::{json, Value};

const TOKEN: &str = "e2e-stopping-token";
/// How quickly a stop must take effect (the figure).
const STOP_WITHIN: Duration = Duration::from_secs(1);

async fn get(http: &reqwest::Client, url: &str) -> Option<Value> {
    let r = http.get(url).send().await.ok()?;
    r.status().is_success().then_some(())?;
    r.json().await.ok()
}

async fn submit(http: &reqwest::Client, url: &str, body: Value) -> (i64, i64) {
    let r = http.post(format!("{url}/api/v1/experiments")).bearer_auth(TOKEN).json(&body).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let v: Value = r.json().await.unwrap();
    (v["experiment_id"].as_i64().unwrap(), v["jobs"][0].as_i64().unwrap())
}

/// A job that would run for hours and reports nothing before its end.
fn endless(overrides: &[&str]) -> Value {
    json!({"algo": "ppo", "env": "TGV", "seeds": 1, "episodes": 2_000_000,
           "curve_every": 1_000_000_000, "checkpoint_every": 1_000_000_000, "eval_episodes": 100,
           "overrides": overrides})
}

/// The rounds of each test: training with ordinary episodes, then with
/// episodes of 10⁵ decisions (none ends here); 300 episodes of training and
/// then a final evaluation of 2·10⁶ episodes (minutes); an `eval_peak` rule
/// that evaluates 10⁵ episodes (seconds) after every 200 of training (a
/// fraction of a second).
fn rounds() -> Vec<(&'static str, Value)> {
    let final_eval = json!({"algo": "ppo", "env": "TGV", "seeds": 1, "episodes": 300,
           "curve_every": 1_000_000_000, "checkpoint_every": 1_000_000_000, "eval_episodes": 2_000_000});
    let mut eval_peak = endless(&[]);
    eval_peak["best"] = json!({"rule": "eval_peak", "every": 200, "episodes": 100_000});
    vec![
        ("training", endless(&[])),
        ("training, long episodes", endless(&["decisions=100000"])),
        ("final evaluation", final_eval),
        ("eval_peak evaluation", eval_peak),
    ]
}

async fn state(http: &reqwest::Client, url: &str, job: i64) -> String {
    get(http, &format!("{url}/api/v1/jobs/{job}"))
        .await
        .map(|j| j["state"].as_str().unwrap().to_string())
        .unwrap_or_default()
}

/// Poll (every 20 ms) until job `job` runs; the time it took.
async fn until_running(http: &reqwest::Client, url: &str, job: i64, limit: Duration) -> Duration {
    let t0 = Instant::now();
    while state(http, url, job).await != "running" {
        assert!(t0.elapsed() < limit, "job {job} did not start within {limit:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    t0.elapsed()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_stops_a_running_job_within_a_second_and_the_slot_takes_the_next() {
    let dir = tempfile::tempdir().unwrap();
    // The default 30 s lease: a worker heartbeating every TTL/3 would hear
    // of the cancel up to 10 s late.
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &["--baseline-episodes", "64"]);
    let http = reqwest::Client::new();
    let worker = start_worker(dir.path(), &url, TOKEN, 1, "w");

    for (round, body) in rounds() {
        let (exp, job) = submit(&http, &url, body).await;
        until_running(&http, &url, job, Duration::from_secs(60)).await;
        let (_, next) = submit(&http, &url, endless(&[])).await;
        // Let it train well into its first episodes.
        tokio::time::sleep(Duration::from_secs(2)).await;
        assert_eq!(state(&http, &url, next).await, "queued", "one slot: the next job waits");

        let t0 = Instant::now();
        let r = http.post(format!("{url}/api/v1/experiments/{exp}/cancel")).bearer_auth(TOKEN).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200);
        until_running(&http, &url, next, Duration::from_secs(30)).await;
        let took = t0.elapsed();
        eprintln!("round {round}: cancel to next job running: {took:?}");
        assert!(took <= STOP_WITHIN, "round {round}: the slot took the next job {took:?} after the cancel");
        assert!(
            worker.log_text().lines().any(|l| l.contains(&format!("job.id={job}")) && l.contains("stopped: cancelled")),
            "the worker stopped job {job}:\n{}",
            worker.log_text()
        );
        // Clear the slot for the next round.
        let next_exp =
            get(&http, &format!("{url}/api/v1/jobs/{next}")).await.unwrap()["experiment_id"].as_i64().unwrap();
        http.post(format!("{url}/api/v1/experiments/{next_exp}/cancel")).bearer_auth(TOKEN).send().await.unwrap();
        wait_for("the slot to be free", Duration::from_secs(5), || async {
            worker
                .log_text()
                .lines()
                .any(|l| l.contains(&format!("job.id={next}")) && l.contains("stopped: cancelled"))
                .then_some(())
        })
        .await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_stops_a_worker_within_a_second_and_gives_its_job_back() {
    let dir = tempfile::tempdir().unwrap();
    // A lease far longer than the test: only a give-back requeues the job.
    let extra = ["--lease-ttl-ms", "600000", "--baseline-episodes", "64"];
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &extra);
    let http = reqwest::Client::new();

    for (i, (round, body)) in rounds().into_iter().enumerate() {
        let (_, job) = submit(&http, &url, body).await;
        let mut w = start_worker(dir.path(), &url, TOKEN, 1, &format!("w{i}"));
        until_running(&http, &url, job, Duration::from_secs(60)).await;
        tokio::time::sleep(Duration::from_secs(2)).await;

        let t0 = Instant::now();
        let exit = w.terminate(Duration::from_secs(30)).unwrap_or_else(|| panic!("SIGTERM ignored:\n{}", w.log_text()));
        let took = t0.elapsed();
        eprintln!("round {round}: SIGTERM to exit: {took:?}");
        assert!(exit.success(), "exited with {exit}:\n{}", w.log_text());
        assert!(took <= STOP_WITHIN, "round {round}: the worker took {took:?} to exit:\n{}", w.log_text());
        let j = get(&http, &format!("{url}/api/v1/jobs/{job}")).await.unwrap();
        assert_eq!((j["state"].as_str(), j["attempts"].as_u64()), (Some("queued"), Some(0)), "given back: {j}");
        let exp = j["experiment_id"].as_i64().unwrap();
        http.post(format!("{url}/api/v1/experiments/{exp}/cancel")).bearer_auth(TOKEN).send().await.unwrap();
    }
}
