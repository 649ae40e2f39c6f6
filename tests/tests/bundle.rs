//! Results bundles end to end, with real processes: runs measured by a
//! worker (CPU seconds, host), exported to a directory, its Table 3 printed
//! from the directory alone, imported into a fresh server, a corrupted or
//! foreign bundle refused with nothing stored, and a bundle's agents
//! evaluated by `zoo:` name.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use rlflow_e2e::{cli, json, run, start_server, start_worker, wait_for};
use serde_json::Value;

const TOKEN: &str = "bundle-test-token-42";

fn cli_cmd(url: &str) -> Command {
    let mut c = Command::new(cli());
    c.args(["--server", url, "--token", TOKEN]).env_remove("RLFLOW_ZOO");
    c
}

fn fails(mut c: Command, want: &str) {
    let out = c.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains(want), "{c:?} should fail naming {want:?}:\n{err}");
}

async fn experiment(url: &str, id: i64) -> Value {
    reqwest::get(format!("{url}/api/v1/experiments/{id}")).await.unwrap().json().await.unwrap()
}

/// The learned cells of a table, without the ids that differ between servers.
fn cells(t: &Value) -> Value {
    let mut t = t.clone();
    for row in t["rows"].as_array_mut().unwrap() {
        for (_, cell) in row.as_object_mut().unwrap().iter_mut() {
            if let Some(c) = cell.as_object_mut() {
                c.remove("job_id");
                c.remove("experiment_id");
            }
        }
    }
    t
}

fn experiments_on(url: &str) -> usize {
    let mut c = cli_cmd(url);
    c.args(["status", "--json"]);
    json(&run(c)).as_array().map_or(0, Vec::len)
}

#[tokio::test]
async fn a_bundle_round_trips_and_a_damaged_one_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (_a, url_a) = start_server(&dir.path().join("a"), "127.0.0.1:0", TOKEN, &["--baseline-episodes", "32"]);
    let _w = start_worker(dir.path(), &url_a, TOKEN, 1, "w1");
    let mut c = cli_cmd(&url_a);
    c.args(["submit", "ppo", "TGV", "--seeds", "2", "--episodes", "300", "--eval-episodes", "50", "--json"]);
    let id = json(&run(c))["experiment_id"].as_i64().unwrap();
    let done = wait_for("both jobs to succeed", Duration::from_secs(240), || async {
        let e = experiment(&url_a, id).await;
        e["jobs"].as_array().unwrap().iter().all(|j| j["state"] == "succeeded").then_some(e)
    })
    .await;
    // The worker ran each job alone in its process: it measured its CPU time.
    for j in done["jobs"].as_array().unwrap() {
        let cpu = j["cpu_s"].as_f64().unwrap_or_else(|| panic!("no cpu_s in {j}"));
        assert!(cpu > 0.0 && cpu < 600.0, "{j}");
        assert!(["portable", "avx2", "avx512"].contains(&j["host"]["simd"].as_str().unwrap()), "{j}");
        assert_eq!(j["eval_episodes"], 50);
    }
    let mut c = cli_cmd(&url_a);
    c.args(["table", "--json"]);
    let table_a = json(&run(c));

    let bundle = dir.path().join("bundle");
    let mut c = cli_cmd(&url_a);
    c.args(["export", &id.to_string(), "--out"]).arg(&bundle).arg("--json");
    let doc = json(&run(c));
    assert_eq!(doc["experiments"], 1, "{doc}");
    let manifest: Value = serde_json::from_slice(&std::fs::read(bundle.join("bundle.json")).unwrap()).unwrap();
    let jobs = manifest["experiments"][0]["jobs"].as_array().unwrap();
    assert_eq!(jobs.len(), 2);
    assert!(manifest["experiments"][0]["resolved"]["kappa_lr"].as_f64().is_some(), "the resolved preset is kept");
    // What the bundle says ran is what the server stored at submission.
    assert_eq!(manifest["experiments"][0]["resolved"], done["resolved"][0]["algo"], "{}", done["resolved"]);
    assert!(!manifest["baselines"].as_array().unwrap().is_empty(), "the cached baselines are kept");

    // Table 3 from the directory alone is the server's.
    let mut c = cli_cmd("http://127.0.0.1:9");
    c.args(["table", "--json", "--from"]).arg(&bundle);
    let table_b = json(&run(c));
    assert_eq!(cells(&table_b), cells(&table_a));

    // A fresh server: the import is the same experiment, finished.
    let (_b, url_b) = start_server(&dir.path().join("b"), "127.0.0.1:0", TOKEN, &["--baseline-episodes", "32"]);
    let mut c = cli_cmd(&url_b);
    c.args(["import"]).arg(&bundle).arg("--json");
    let imported = json(&run(c));
    let new_id = imported["experiment_ids"][0].as_i64().unwrap();
    let e = experiment(&url_b, new_id).await;
    for (x, y) in e["jobs"].as_array().unwrap().iter().zip(done["jobs"].as_array().unwrap()) {
        for key in ["state", "seed", "eval_mean", "eval_ci95", "best_episode", "cpu_s", "host"] {
            assert_eq!(x[key], y[key], "{key}");
        }
    }
    let model = |url: String| async move { reqwest::get(url).await.unwrap().bytes().await.unwrap() };
    let first = e["jobs"][0]["id"].as_i64().unwrap();
    assert_eq!(
        model(format!("{url_b}/api/v1/jobs/{first}/model")).await,
        model(format!("{url_a}/api/v1/jobs/{}/model", done["jobs"][0]["id"])).await
    );
    let curves = |url: String| async move {
        let c: Value = reqwest::get(url).await.unwrap().json().await.unwrap();
        c["jobs"][0]["points"].clone()
    };
    assert_eq!(
        curves(format!("{url_b}/api/v1/experiments/{new_id}/curves")).await,
        curves(format!("{url_a}/api/v1/experiments/{id}/curves")).await,
        "short curves are kept whole"
    );

    // A changed model file, a foreign manifest: refused, nothing stored.
    let before = experiments_on(&url_b);
    let damaged = dir.path().join("damaged");
    copy_dir(&bundle, &damaged);
    let model_file = damaged.join(jobs[0]["model"].as_str().unwrap());
    let mut bytes = std::fs::read(&model_file).unwrap();
    bytes[10] ^= 1;
    std::fs::write(&model_file, bytes).unwrap();
    let mut c = cli_cmd(&url_b);
    c.args(["import"]).arg(&damaged);
    fails(c, "does not match its sha256");
    std::fs::write(damaged.join("bundle.json"), r#"{"format": 99}"#).unwrap();
    let mut c = cli_cmd(&url_b);
    c.args(["import"]).arg(&damaged);
    fails(c, "not an rlflow bundle manifest");
    // The server checks again what a hand-made request claims.
    let http = reqwest::Client::new();
    let body = serde_json::json!({"format": 1, "experiments": [{"spec": manifest["experiments"][0]["spec"],
        "jobs": [{"seed": 7, "episodes": 300, "best_episode": 300, "best_curve_score": 1.0, "eval_mean": 1.5,
                  "eval_ci95": 0.01, "eval_episodes": 50, "model": "{}", "curve": []}]}]});
    let r = http.post(format!("{url_b}/api/v1/import")).bearer_auth(TOKEN).json(&body).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 422);
    let msg = r.text().await.unwrap();
    assert!(msg.contains("seed 7") && msg.contains("not a job of this experiment"), "{msg}");
    assert_eq!(experiments_on(&url_b), before, "a refused bundle stores nothing");

    // The zoo: a bundle's best agent by name.
    let best = jobs
        .iter()
        .max_by(|a, b| a["eval_mean"].as_f64().unwrap().total_cmp(&b["eval_mean"].as_f64().unwrap()))
        .unwrap();
    let eval = |policy: String| {
        let mut c = cli_cmd(&url_a);
        c.env("RLFLOW_ZOO", &bundle).args(["eval", &policy, "TGV", "--episodes", "40", "--json"]);
        let mut d = json(&run(c));
        d.as_object_mut().unwrap().remove("wall_s");
        d.as_object_mut().unwrap().remove("policy");
        d
    };
    let by_name = eval("zoo:ppo/TGV".into());
    assert_eq!(by_name, eval(format!("model:{}", bundle.join(best["model"].as_str().unwrap()).display())));
    assert_eq!(by_name, eval(format!("zoo:ppo/TGV/seed{}", best["seed"])));
    let mut c = cli_cmd(&url_a);
    c.env("RLFLOW_ZOO", &bundle).args(["zoo", "list", "--json"]);
    let list = json(&run(c));
    assert_eq!(list["agents"][0]["name"], "zoo:ppo/TGV", "{list}");
    let mut c = cli_cmd(&url_a);
    c.env("RLFLOW_ZOO", &bundle).args(["eval", "zoo:a2c/ABC", "ABC"]);
    fails(c, "has no a2c ABC agent");

    // Exporting the imported copy again adds nothing: the same cell's seeds
    // are already there, with the same models.
    let mut c = cli_cmd(&url_b);
    c.args(["export", &new_id.to_string(), "--out"]).arg(&bundle).arg("--json");
    assert_eq!(json(&run(c))["experiments"], 1, "the same cell is one entry");
    let again: Value = serde_json::from_slice(&std::fs::read(bundle.join("bundle.json")).unwrap()).unwrap();
    assert_eq!(again["experiments"], manifest["experiments"]);

    // A cell split over two machines: a bundle holding seed 0 only, imported
    // into a third server, queues seed 1; a worker there runs it, and its
    // export joins the cell's entry with the agent the first server trained.
    let partial = dir.path().join("partial");
    copy_dir(&bundle, &partial);
    let mut half = manifest.clone();
    let seed1 = half["experiments"][0]["jobs"].as_array_mut().unwrap().remove(1);
    assert_eq!(seed1["seed"], 1);
    std::fs::write(partial.join("bundle.json"), serde_json::to_string_pretty(&half).unwrap()).unwrap();
    let (_c, url_c) = start_server(&dir.path().join("c"), "127.0.0.1:0", TOKEN, &["--baseline-episodes", "32"]);
    let mut c = cli_cmd(&url_c);
    c.args(["import"]).arg(&partial).arg("--json");
    let id_c = json(&run(c))["experiment_ids"][0].as_i64().unwrap();
    let e = experiment(&url_c, id_c).await;
    let states: Vec<&str> = e["jobs"].as_array().unwrap().iter().map(|j| j["state"].as_str().unwrap()).collect();
    assert_eq!(states, ["succeeded", "queued"], "{e}");
    let _w3 = start_worker(dir.path(), &url_c, TOKEN, 1, "w3");
    wait_for("seed 1 to succeed on the third server", Duration::from_secs(240), || async {
        let e = experiment(&url_c, id_c).await;
        e["jobs"].as_array().unwrap().iter().all(|j| j["state"] == "succeeded").then_some(())
    })
    .await;
    let mut c = cli_cmd(&url_c);
    c.args(["export", &id_c.to_string(), "--out"]).arg(&partial).arg("--json");
    assert_eq!(json(&run(c))["experiments"], 1, "{partial:?}");
    let whole: Value = serde_json::from_slice(&std::fs::read(partial.join("bundle.json")).unwrap()).unwrap();
    let jobs_now = whole["experiments"][0]["jobs"].as_array().unwrap();
    assert_eq!(jobs_now.len(), 2, "{whole}");
    assert_eq!(jobs_now[1]["model_sha256"], seed1["model_sha256"], "the same seed trains the same agent anywhere");
    assert_eq!(jobs_now[1]["eval_mean"], seed1["eval_mean"]);
    let mut c = cli_cmd("http://127.0.0.1:9");
    c.args(["table", "--json", "--from"]).arg(&partial);
    assert_eq!(cells(&json(&run(c))), cells(&table_a), "the joined cell is the cell run in one place");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

/// The repository's own bundle (docs/results): its Table 3 needs no server
/// and no training, and its agents load by name from inside the checkout.
#[test]
fn the_committed_bundle_gives_its_table_and_its_agents() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut c = cli_cmd("http://127.0.0.1:9");
    c.args(["table", "--json", "--from"]).arg(repo.join("docs/results"));
    let t = json(&run(c));
    let tgv = t["rows"].as_array().unwrap().iter().find(|r| r["env"] == "TGV").unwrap();
    let ppo = &tgv["ppo"];
    assert_eq!((ppo["seeds"].as_u64(), ppo["episodes"].as_u64()), (Some(10), Some(1_000_000)), "{ppo}");
    assert_eq!(ppo["best_rule"]["rule"], "eval_peak", "{ppo}");
    let best = ppo["mean"].as_f64().unwrap();
    assert!((1.61..1.64).contains(&best), "{ppo}");
    assert!(tgv["surf"]["mean"].as_f64().is_some(), "the bundle carries the baselines: {tgv}");
    // docs/science.md shows the bundle's table exactly as the command prints it.
    let mut c = cli_cmd("http://127.0.0.1:9");
    c.args(["table", "--from"]).arg(repo.join("docs/results"));
    let printed = String::from_utf8(run(c).stdout).unwrap();
    let science = std::fs::read_to_string(repo.join("docs/science.md")).unwrap();
    let (begin, end) = ("<!-- table --from docs/results: begin -->\n", "<!-- table --from docs/results: end -->");
    let start = science.find(begin).expect("the bundle's block in docs/science.md") + begin.len();
    let stop = science[start..].find(end).expect("the end of the bundle's block") + start;
    assert_eq!(
        science[start..stop].trim(),
        printed.trim(),
        "docs/science.md's bundle table is stale: paste `rlflow-cli table --from docs/results` between its markers"
    );
    // From inside the checkout, with no RLFLOW_ZOO: the best seed by name.
    let mut c = cli_cmd("http://127.0.0.1:9");
    c.current_dir(repo).args(["eval", "zoo:ppo/TGV", "TGV", "--episodes", "100", "--json"]);
    let doc = json(&run(c));
    assert_eq!(doc["policy"], "zoo:ppo/TGV");
    assert!(doc["mean"].as_f64().unwrap() > 1.4, "{doc}");
    // Fig. 4 from the bundle: every seed of every cell it holds.
    let out = tempfile::tempdir().unwrap();
    let mut c = cli_cmd("http://127.0.0.1:9");
    c.args(["plot", "curves", "--format", "svg", "--bundle"]).arg(repo.join("docs/results"));
    c.arg("-o").arg(out.path().join("fig4"));
    let said = String::from_utf8(run(c).stderr).unwrap();
    assert!(said.contains("TGV PPO: 10 seeds"), "{said}");
    let svg = std::fs::read_to_string(out.path().join("fig4.svg")).unwrap();
    assert!(svg.contains("TGV") && svg.contains("PPO (10 seeds)"), "the figure names its cells");
}
