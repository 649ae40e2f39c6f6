//! Sweeps end to end: `rlflow-cli submit --sweep` to a real server with
//! remote worker processes, a worker killed with `kill -9` mid-sweep, the
//! ranked table of `rlflow-cli sweep`, the same sweep run twice giving the
//! same configurations and curves, a cancelled sweep, and bad sweep specs.

use std::process::Command;
use std::time::Duration;

use rlflow_e2e::{cli, start_server, start_worker, wait_for};
use serde_json::{json, Value};

const TOKEN: &str = "sweep-test-token-0123";

async fn get(http: &reqwest::Client, url: &str) -> Option<Value> {
    let r = http.get(url).send().await.ok()?;
    if !r.status().is_success() {
        return None;
    }
    r.json().await.ok()
}

fn cli_at(url: &str, args: &[&str]) -> Command {
    let mut c = Command::new(cli());
    c.args(["--server", url, "--token", TOKEN]).args(args);
    c
}

/// Its stdout, once it succeeded (else a panic with its output).
fn ok(c: Command) -> String {
    String::from_utf8(rlflow_e2e::run(c).stdout).unwrap()
}

/// The sweep's arguments: 2 clip values × 2 actor learning rates × 2 seeds.
const SWEEP: [&str; 17] = [
    "submit",
    "ppo",
    "TGV",
    "--seeds",
    "2",
    "--episodes",
    "800",
    "--sweep",
    "clip=0.1,0.2",
    "--sweep",
    "actor_lr=1e-4,1e-3",
    "--curve-every",
    "100",
    "--checkpoint-every",
    "200",
    "--eval-episodes",
    "100",
];

fn submit_sweep(url: &str) -> i64 {
    let mut args = SWEEP.to_vec();
    args.push("--json");
    let v: Value = serde_json::from_str(&ok(cli_at(url, &args))).unwrap();
    assert_eq!(v["jobs"].as_array().unwrap().len(), 8, "{v}");
    v["experiment_id"].as_i64().unwrap()
}

async fn wait_done(http: &reqwest::Client, exp_url: &str) -> Value {
    wait_for("every job of the sweep to succeed", Duration::from_secs(600), || async {
        let e = get(http, exp_url).await?;
        let jobs = e["jobs"].as_array()?;
        if let Some(bad) = jobs.iter().find(|j| j["state"] == "failed" || j["state"] == "cancelled") {
            panic!("a job ended badly: {bad}");
        }
        jobs.iter().all(|j| j["state"] == "succeeded").then(|| e.clone())
    })
    .await
}

/// Submit PPO TGV over `actor_lr` ∈ {1e-5, 1e-4, 1e-3} × 2 seeds with
/// `extra` options (budget, rungs, rules), run it on two worker processes
/// until it is done: `(experiment id, its URL, the finished experiment)`.
async fn run_lr_sweep(
    dir: &std::path::Path,
    url: &str,
    http: &reqwest::Client,
    extra: &[&str],
) -> (i64, String, Value) {
    let mut args = vec!["submit", "ppo", "TGV", "--seeds", "2", "--sweep", "actor_lr=1e-5,1e-4,1e-3"];
    args.extend_from_slice(extra);
    args.extend(["--curve-every", "100", "--checkpoint-every", "200", "--eval-episodes", "50", "--json"]);
    let out = ok(cli_at(url, &args));
    let exp = serde_json::from_str::<Value>(&out).unwrap()["experiment_id"].as_i64().unwrap();
    let exp_url = format!("{url}/api/v1/experiments/{exp}");
    let _a = start_worker(dir, url, TOKEN, 1, "wa");
    let _b = start_worker(dir, url, TOKEN, 1, "wb");
    let done = wait_for("the sweep to end", Duration::from_secs(600), || async {
        let e = get(http, &exp_url).await?;
        (e["state"] == "done").then_some(e)
    })
    .await;
    (exp, exp_url, done)
}

/// `(config, seed) → points` of an experiment's curves.
async fn curves(http: &reqwest::Client, exp_url: &str) -> Vec<((u64, u64), Value)> {
    let c = get(http, &format!("{exp_url}/curves")).await.unwrap();
    let mut out: Vec<_> = c["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| ((j["config"].as_u64().unwrap(), j["seed"].as_u64().unwrap()), j["points"].clone()))
        .collect();
    out.sort_by_key(|(k, _)| *k);
    out
}

/// A grid sweep of PPO TGV (2 × 2 configurations × 2 seeds) runs on two
/// remote workers, one of which is killed with `kill -9` while it holds a
/// job with a checkpoint; every job finishes, `rlflow-cli sweep` ranks the
/// configurations and says where the paper's ranks; the same sweep
/// submitted again gives the same configurations and, job by job, the same
/// curves (the killed job's resumed one included).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grid_sweep_survives_a_killed_worker_ranks_and_reproduces() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &["--lease-ttl-ms", "2000"]);
    let http = reqwest::Client::new();
    let exp = submit_sweep(&url);
    let exp_url = format!("{url}/api/v1/experiments/{exp}");

    let mut a = start_worker(dir.path(), &url, TOKEN, 1, "wa");
    let a_tag = format!("wa-{}/", a.child.id());
    let job_of_a = wait_for("worker A to lease a job", Duration::from_secs(60), || async {
        let e = get(&http, &exp_url).await?;
        e["jobs"].as_array()?.iter().find(|j| j["worker"].as_str().is_some_and(|w| w.starts_with(&a_tag)))?["id"]
            .as_i64()
    })
    .await;
    let _b = start_worker(dir.path(), &url, TOKEN, 1, "wb");
    wait_for("a checkpoint of A's job", Duration::from_secs(120), || async {
        let r = http.get(format!("{url}/api/v1/jobs/{job_of_a}/checkpoint")).send().await.ok()?;
        r.status().is_success().then_some(())
    })
    .await;
    let running = get(&http, &format!("{url}/api/v1/jobs/{job_of_a}")).await.unwrap();
    a.kill9();
    eprintln!("killed worker A holding job {job_of_a}: {running}");
    let _c = start_worker(dir.path(), &url, TOKEN, 1, "wc");

    let done = wait_done(&http, &exp_url).await;
    let killed = done["jobs"].as_array().unwrap().iter().find(|j| j["id"] == job_of_a).unwrap().clone();
    if running["state"] == "running" {
        assert!(killed["attempts"].as_u64().unwrap() >= 2, "{killed}");
    }
    assert_eq!(
        done["configs"],
        json!([
            [["clip", "0.1"], ["actor_lr", "1e-4"]],
            [["clip", "0.1"], ["actor_lr", "1e-3"]],
            [["clip", "0.2"], ["actor_lr", "1e-4"]],
            [["clip", "0.2"], ["actor_lr", "1e-3"]]
        ])
    );

    // The ranked table, as JSON and as markdown.
    let r: Value = serde_json::from_str(&ok(cli_at(&url, &["sweep", &exp.to_string(), "--json"]))).unwrap();
    let configs = r["configs"].as_array().unwrap();
    assert_eq!(configs.len(), 4);
    let iqms: Vec<f64> = configs.iter().map(|c| c["iqm"].as_f64().unwrap()).collect();
    assert!(iqms.windows(2).all(|w| w[0] >= w[1]), "ranked by IQM: {iqms:?}");
    for c in configs {
        assert_eq!((c["jobs"].as_u64(), c["scores"].as_array().unwrap().len()), (Some(2), 2), "{c}");
        assert_eq!(c["episodes_spent"], 1600, "{c}");
        let [lo, hi] = [c["iqm_ci95"][0].as_f64().unwrap(), c["iqm_ci95"][1].as_f64().unwrap()];
        assert!(lo <= c["iqm"].as_f64().unwrap() && c["iqm"].as_f64().unwrap() <= hi, "{c}");
    }
    // The paper's PPO TGV is clip 0.1, actor_lr 1e-4: configuration 0.
    let paper = configs.iter().find(|c| c["preset"] == true).expect("the paper's configuration is in the sweep");
    assert_eq!((paper["config"].as_u64(), r["preset_rank"].clone()), (Some(0), paper["rank"].clone()));
    let md = ok(cli_at(&url, &["sweep", &exp.to_string()]));
    eprintln!("{md}");
    let rank = paper["rank"].as_u64().unwrap();
    assert!(md.contains(&format!("| {rank} | clip=0.1, actor_lr=1e-4 **(paper)** |")), "{md}");
    assert!(md.contains(&format!("clip=0.1, actor_lr=1e-4, ranks {rank} of 4")), "{md}");
    let csv = ok(cli_at(&url, &["sweep", &exp.to_string(), "--format", "csv"]));
    assert_eq!(csv.lines().count(), 5, "{csv}");

    // Reproducible: the same sweep again, on the workers left, gives the
    // same configurations and the same curve for every (configuration, seed).
    let again = submit_sweep(&url);
    let again_url = format!("{url}/api/v1/experiments/{again}");
    let done_again = wait_done(&http, &again_url).await;
    assert_eq!(done_again["configs"], done["configs"]);
    let (first, second) = (curves(&http, &exp_url).await, curves(&http, &again_url).await);
    assert_eq!(first.len(), 8);
    for ((k, a), (_, b)) in first.iter().zip(&second) {
        assert_eq!(a.as_array().unwrap().len(), 8, "{k:?}");
        assert_eq!(a, b, "configuration {} seed {}: a different curve", k.0, k.1);
    }
}

/// Cancelling a sweep cancels every job of every configuration, the running
/// ones included (their worker hears it and stops).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancelled_sweep_cancels_all_its_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &[]);
    let http = reqwest::Client::new();
    let out = ok(cli_at(
        &url,
        &["submit", "ppo", "TGV", "--seeds", "3", "--episodes", "1000000", "--sweep", "gamma=0.9,0.99,0.999"],
    ));
    assert!(out.contains("3 configurations × 3 seeds = 9 jobs"), "{out}");
    let exp = out.split_whitespace().nth(1).unwrap().to_string();
    let exp_url = format!("{url}/api/v1/experiments/{exp}");
    let w = start_worker(dir.path(), &url, TOKEN, 1, "w");
    let running = wait_for("a job to run", Duration::from_secs(60), || async {
        let e = get(&http, &exp_url).await?;
        e["jobs"]
            .as_array()?
            .iter()
            .find(|j| j["state"] == "running" && j["episodes_done"].as_u64().unwrap_or(0) > 0)?["id"]
            .as_i64()
    })
    .await;
    let out = ok(cli_at(&url, &["cancel", &exp, "--json"]));
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["cancelled_jobs"], 9, "{v}");
    let e = get(&http, &exp_url).await.unwrap();
    assert!(e["jobs"].as_array().unwrap().iter().all(|j| j["state"] == "cancelled"), "{e}");
    assert_eq!(e["state"], "done");
    // The running job stops: its worker hears the cancel.
    wait_for("the worker to hear the cancel", Duration::from_secs(60), || async {
        w.log_text().contains("cancelled by the server").then_some(())
    })
    .await;
    let j = get(&http, &format!("{url}/api/v1/jobs/{running}")).await.unwrap();
    assert!(j["episodes_done"].as_u64().unwrap() < 1_000_000, "{j}");
    let r: Value = get(&http, &format!("{exp_url}/sweep")).await.unwrap();
    assert!(r["configs"].as_array().unwrap().iter().all(|c| c["iqm"].is_null() && c["jobs_finished"] == 3), "{r}");
}

/// Bad sweep specs are refused before anything is stored: by the CLI with
/// a message and a failing exit, by the REST API with 400/422 and a message.
/// A random search submitted twice with one seed draws the same
/// configurations, within their ranges.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_sweep_specs_are_refused_and_a_random_search_is_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &[]);
    for (args, want) in [
        (vec!["--sweep", "actor_lr=1e-4,7"], "sweep configuration 1 (actor_lr=7): invalid value \"7\" for actor_lr"),
        (vec!["--sweep", "clipp=0.1,0.2"], r#"unknown key "clipp""#),
        (vec!["--sweep", "gamma=0.9..0.99"], "a range needs a random search"),
        (vec!["--sweep", "gamma"], "expected KEY=V1,V2"),
        (vec!["--sample", "3"], "need at least one --sweep"),
        (
            vec!["--sweep", "clip=0.1,0.2", "--rungs", "400", "--rung-score", "eval"],
            "early stopping by eval needs the best-agent rule eval_peak:EVERY:EPISODES, not curve_peak",
        ),
        (
            vec!["--sweep", "clip=0.1,0.2", "--rungs", "400", "--rung-score", "eval", "--best", "eval_peak:300:10"],
            "the eval_peak period 300 does not divide it",
        ),
        (vec!["--sweep", "clip=0.1,0.2", "--rung-score", "eval"], "--rung-score needs --rungs"),
        (vec!["--sweep", "clip=0.1,0.2", "--rungs", "400", "--rung-score", "peak"], "expected curve or eval"),
    ] {
        let mut a = vec!["submit", "ppo", "TGV", "--seeds", "2"];
        a.extend(&args);
        let out = cli_at(&url, &a).output().expect("cannot run rlflow-cli");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(want), "{a:?}: {err}");
    }
    let http = reqwest::Client::new();
    for (body, status, want) in [
        (json!({"algo": "ppo", "env": "TGV", "seeds": 2, "sweep": "clip=0.1"}).to_string(), 422, "sweep"),
        (
            json!({"algo": "ppo", "env": "TGV", "seeds": 2,
                   "sweep": {"params": [{"key": "clip", "values": [0.1]}, {"key": "clip", "values": [0.2]}]}})
            .to_string(),
            422,
            "sweep parameter clip is given twice",
        ),
        (
            json!({"algo": "ppo", "env": "TGV", "seeds": 50,
                   "sweep": {"params": [{"key": "gamma", "range": {"lo": 0.9, "hi": 0.99}}], "sample": 30}})
            .to_string(),
            422,
            "30 configurations × 50 seeds = 1500 jobs is too many",
        ),
        (r#"{"algo":"ppo","env":"TGV","seeds":2,"sweep":{"params":[{"key":"clip","values":[0.1"#.to_string(), 400, ""),
    ] {
        let r = http
            .post(format!("{url}/api/v1/experiments"))
            .bearer_auth(TOKEN)
            .header("content-type", "application/json")
            .body(body.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), status, "{body}");
        let v: Value = r.json().await.unwrap();
        assert!(v["error"].as_str().is_some_and(|e| e.contains(want)), "{body} → {v}");
    }
    let list = get(&http, &format!("{url}/api/v1/experiments")).await.unwrap();
    assert_eq!(list["experiments"], json!([]), "nothing bad was stored");

    // A random search: the same spec and seed give the same configurations.
    let search = |seed: &str| {
        let out = ok(cli_at(
            &url,
            &[
                "submit",
                "ppo",
                "TGV",
                "--seeds",
                "2",
                "--sweep",
                "actor_lr=log:1e-5..1e-3",
                "--sweep",
                "gamma=0.95..0.999",
                "--sweep",
                "clip=0.1,0.2",
                "--sample",
                "5",
                "--sweep-seed",
                seed,
                "--json",
            ],
        ));
        serde_json::from_str::<Value>(&out).unwrap()["experiment_id"].as_i64().unwrap()
    };
    let (a, b, c) = (search("3"), search("3"), search("4"));
    let configs = |id: i64| {
        let http = http.clone();
        let url = url.clone();
        async move { get(&http, &format!("{url}/api/v1/experiments/{id}")).await.unwrap()["configs"].clone() }
    };
    let (ca, cb, cc) = (configs(a).await, configs(b).await, configs(c).await);
    assert_eq!(ca.as_array().unwrap().len(), 5, "{ca}");
    assert_eq!(ca, cb, "same spec and seed, same configurations");
    assert_ne!(ca, cc, "another seed, other configurations");
    for config in ca.as_array().unwrap() {
        let lr: f64 = config[0][1].as_str().unwrap().parse().unwrap();
        let gamma: f64 = config[1][1].as_str().unwrap().parse().unwrap();
        assert!((1e-5..=1e-3).contains(&lr) && (0.95..=0.999).contains(&gamma), "{config}");
    }
}

/// Early stopping through real workers: every job pauses at the rung (its
/// worker gives it back), the rung is decided once all have reached it, the
/// best third goes on to the full budget and the others are stopped with
/// their curves kept, spending far fewer episodes than the full grid.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn early_stopping_pauses_at_the_rung_and_stops_the_weak_configurations() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &["--lease-ttl-ms", "1500"]);
    let http = reqwest::Client::new();
    let (exp, exp_url, done) =
        run_lr_sweep(dir.path(), &url, &http, &["--episodes", "4000", "--rungs", "400", "--eta", "3"]).await;
    let r: Value = serde_json::from_str(&ok(cli_at(&url, &["sweep", &exp.to_string(), "--json"]))).unwrap();
    eprintln!("{}", ok(cli_at(&url, &["sweep", &exp.to_string()])));
    let configs = r["configs"].as_array().unwrap();
    let winner = &configs[0];
    assert!(winner["stopped_at"].is_null() && winner["iqm"].is_number(), "{winner}");
    assert_eq!(winner["rung_scores"].as_array().unwrap().len(), 1, "{winner}");
    for loser in &configs[1..] {
        assert_eq!(loser["stopped_at"], 400, "{loser}");
        assert!(loser["rung_scores"][0].as_f64().unwrap() <= winner["rung_scores"][0].as_f64().unwrap());
    }
    let stopped: Vec<&Value> =
        done["jobs"].as_array().unwrap().iter().filter(|j| j["config"] != winner["config"]).collect();
    for j in &stopped {
        assert_eq!(j["state"], "cancelled", "{j}");
        assert!(j["error"].as_str().unwrap().starts_with("stopped early at rung 1 (400 episodes)"), "{j}");
        let n = j["episodes_done"].as_u64().unwrap();
        assert!((400..2000).contains(&n), "stopped soon after the rung: {j}");
    }
    let curves = get(&http, &format!("{exp_url}/curves")).await.unwrap();
    for c in curves["jobs"].as_array().unwrap() {
        assert!(c["points"].as_array().unwrap().iter().any(|p| p["episode"].as_u64().unwrap() >= 400), "kept: {c}");
    }
    let spent = r["episodes_spent"].as_u64().unwrap();
    assert!(spent * 100 < 65 * 6 * 4000, "spent {spent} episodes of the full grid's {}", 6 * 4000);
}

/// Early stopping ranked by deterministic evaluations through real workers:
/// each rung score is the mean over seeds of the first evaluation at or past
/// the rung that the curves served by the API carry, and the weak
/// configurations are stopped with that reason.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn early_stopping_by_eval_ranks_on_the_evaluations_the_curves_carry() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, url) = start_server(&dir.path().join("server"), "127.0.0.1:0", TOKEN, &["--lease-ttl-ms", "1500"]);
    let http = reqwest::Client::new();
    let args = ["--episodes", "1200", "--best", "eval_peak:200:40", "--rungs", "400", "--rung-score", "eval"];
    let (exp, exp_url, done) = run_lr_sweep(dir.path(), &url, &http, &args).await;
    let r: Value = serde_json::from_str(&ok(cli_at(&url, &["sweep", &exp.to_string(), "--json"]))).unwrap();
    let md = ok(cli_at(&url, &["sweep", &exp.to_string()]));
    assert!(md.contains("by mean eval score"), "{md}");
    assert_eq!(r["early_stop"]["score"], "eval", "{r}");
    let curves = get(&http, &format!("{exp_url}/curves")).await.unwrap();
    let configs = r["configs"].as_array().unwrap();
    for c in configs {
        // The rung score from the curves: per seed, the first point at or
        // past the rung that carries an evaluation.
        let firsts: Vec<f64> = curves["jobs"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|j| j["config"] == c["config"])
            .map(|j| {
                let p = j["points"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|p| p["episode"].as_u64().unwrap() >= 400 && p["eval"].is_number());
                p.unwrap_or_else(|| panic!("no evaluation past the rung: {j}"))["eval"].as_f64().unwrap()
            })
            .collect();
        assert_eq!(firsts.len(), 2);
        let mean = firsts.iter().sum::<f64>() / 2.0;
        let rung = c["rung_scores"][0].as_f64().unwrap();
        assert!((rung - mean).abs() < 1e-12, "config {}: rung score {rung}, evaluations {firsts:?}", c["config"]);
    }
    let winner = &configs[0];
    assert!(winner["stopped_at"].is_null() && winner["iqm"].is_number(), "{winner}");
    for loser in &configs[1..] {
        assert_eq!(loser["stopped_at"], 400, "{loser}");
        assert!(loser["rung_scores"][0].as_f64().unwrap() <= winner["rung_scores"][0].as_f64().unwrap());
    }
    for j in done["jobs"].as_array().unwrap().iter().filter(|j| j["config"] != winner["config"]) {
        assert_eq!(j["state"], "cancelled", "{j}");
        assert!(j["error"].as_str().unwrap().contains("mean eval score"), "{j}");
    }
}
