//! End-to-end chaos, seeded and bounded: kill -9 workers and the server at
//! random moments while two PPO jobs train; every job succeeds, each curve
//! has every point once, and results and models equal an uninterrupted run
//! bit for bit.

use std::path::Path;
use std::time::{Duration, Instant};

use rlflow_e2e::{start_server, start_worker, wait_for, Proc};
use serde_json::{json, Value};

const TOKEN: &str = "e2e-chaos-token-0123";
const BUDGET: u64 = 6000;
const SEEDS: u64 = 2;
/// Seed of the schedule of kills (printed, so a failure replays).
const CHAOS_SEED: u64 = 20261215;
/// Longest the chaos lasts; then the survivors finish in peace.
const CHAOS_FOR: Duration = Duration::from_secs(40);

/// splitmix64: a seeded schedule without a dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi)` milliseconds.
    fn millis(&mut self, lo: u64, hi: u64) -> Duration {
        Duration::from_millis(lo + self.next() % (hi - lo))
    }
}

async fn get(http: &reqwest::Client, url: &str) -> Option<Value> {
    let r = http.get(url).send().await.ok()?;
    r.status().is_success().then_some(())?;
    r.json().await.ok()
}

/// What a finished experiment produced: per job (seed order), its curve,
/// its result and its model's bytes.
async fn outcome(http: &reqwest::Client, url: &str, exp: i64) -> Vec<(Vec<(u64, Value)>, Value, Vec<u8>)> {
    let e = get(http, &format!("{url}/api/v1/experiments/{exp}")).await.unwrap();
    let curves = get(http, &format!("{url}/api/v1/experiments/{exp}/curves")).await.unwrap();
    let mut out = Vec::new();
    for (j, c) in e["jobs"].as_array().unwrap().iter().zip(curves["jobs"].as_array().unwrap()) {
        let points =
            c["points"].as_array().unwrap().iter().map(|p| (p["episode"].as_u64().unwrap(), p["score"].clone()));
        let model =
            http.get(format!("{url}/api/v1/jobs/{}/model", j["id"])).send().await.unwrap().bytes().await.unwrap();
        let result = json!({"eval_mean": j["eval_mean"], "eval_ci95": j["eval_ci95"], "best_episode": j["best_episode"],
                            "episodes_done": j["episodes_done"]});
        out.push((points.collect(), result, model.to_vec()));
    }
    out
}

async fn run(dir: &Path, chaos: Option<u64>) -> Vec<(Vec<(u64, Value)>, Value, Vec<u8>)> {
    let data = dir.join("server");
    // Many attempts: every worker kill costs one.
    let extra = ["--lease-ttl-ms", "1500", "--max-attempts", "50", "--baseline-episodes", "64"];
    let (mut server, url) = start_server(&data, "127.0.0.1:0", TOKEN, &extra);
    let port = url.rsplit(':').next().unwrap().to_string();
    let http = reqwest::Client::new();
    let body = json!({"algo": "ppo", "env": "TGV", "seeds": SEEDS, "episodes": BUDGET,
                      "curve_every": 100, "checkpoint_every": 300, "eval_episodes": 100});
    let r = http.post(format!("{url}/api/v1/experiments")).bearer_auth(TOKEN).json(&body).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let exp = r.json::<Value>().await.unwrap()["experiment_id"].as_i64().unwrap();
    let mut started = 0;
    let worker = |n: &mut u32| {
        *n += 1;
        start_worker(dir, &url, TOKEN, 1, &format!("w{n}"))
    };
    let mut workers: Vec<Proc> = vec![worker(&mut started), worker(&mut started)];
    let done = |http: reqwest::Client, url: String| async move {
        let e = get(&http, &format!("{url}/api/v1/experiments/{exp}")).await?;
        let jobs = e["jobs"].as_array()?.clone();
        if let Some(bad) = jobs.iter().find(|j| j["state"] == "failed" || j["state"] == "cancelled") {
            panic!("a job ended badly: {bad}");
        }
        jobs.iter().all(|j| j["state"] == "succeeded").then_some(())
    };
    if let Some(seed) = chaos {
        let mut rng = Rng(seed);
        let t0 = Instant::now();
        let mut events = 0;
        while t0.elapsed() < CHAOS_FOR && done(http.clone(), url.clone()).await.is_none() {
            tokio::time::sleep(rng.millis(300, 1500)).await;
            if rng.next().is_multiple_of(3) {
                server.kill9();
                let down = rng.millis(200, 3000);
                eprintln!("chaos {events}: kill -9 the server for {down:?}");
                tokio::time::sleep(down).await;
                server = start_server(&data, &format!("127.0.0.1:{port}"), TOKEN, &extra).0;
            } else {
                let k = (rng.next() % workers.len() as u64) as usize;
                eprintln!("chaos {events}: kill -9 worker {k}");
                workers[k].kill9();
                workers[k] = worker(&mut started);
            }
            events += 1;
        }
        eprintln!("{events} kills in {:?}", t0.elapsed());
    }
    wait_for("every job to succeed", Duration::from_secs(300), || done(http.clone(), url.clone())).await;
    let out = outcome(&http, &url, exp).await;
    drop(workers);
    drop(server);
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_kills_of_workers_and_the_server_change_nothing() {
    let calm = tempfile::tempdir().unwrap();
    let reference = run(calm.path(), None).await;
    let grid: Vec<u64> = (1..=BUDGET / 100).map(|k| k * 100).collect();
    for (points, _, model) in &reference {
        assert_eq!(points.iter().map(|p| p.0).collect::<Vec<_>>(), grid);
        assert!(!model.is_empty());
    }
    eprintln!("chaos seed {CHAOS_SEED}");
    let stormy = tempfile::tempdir().unwrap();
    let chaotic = run(stormy.path(), Some(CHAOS_SEED)).await;
    for (seed, (want, got)) in reference.iter().zip(&chaotic).enumerate() {
        assert_eq!(got.0, want.0, "seed {seed}: the curve (every point once, same scores)");
        assert_eq!(got.1, want.1, "seed {seed}: the result");
        assert!(got.2 == want.2, "seed {seed}: the model differs");
    }
}
