//! End-to-end through `rlflow-cli`: one data directory for every binary, the
//! progress of a TURB generation when stderr is not a terminal, the smoke
//! run, and the paper protocol's plan.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use rlflow_e2e::{cli, json, run, spawn_server};

const TOKEN: &str = "cli-test-token-0123";

/// A command that sees `home` as its user's home: the platform's per-user
/// data directory is then `home/share/rlflow`, and no `RLFLOW_DATA_DIR`.
fn in_home(program: &Path, home: &Path) -> Command {
    let mut c = Command::new(program);
    c.env("HOME", home).env("XDG_DATA_HOME", home.join("share")).env_remove("RLFLOW_DATA_DIR");
    c
}

/// `rlflow-cli flow generate turb` and then `rlflow-server` with no
/// data-directory flag use one record: the one in the per-user data
/// directory. The generation (of the small record) shows its progress as
/// lines, since stderr is not a terminal.
#[tokio::test]
async fn flow_generate_then_a_server_without_flags_share_one_record() {
    let home = tempfile::tempdir().unwrap();
    let mut c = in_home(&cli(), home.path());
    c.args(["flow", "generate", "turb", "--size", "small", "--json"]);
    let out = run(c);
    let doc = json(&out);
    let expected = home.path().join("share/rlflow");
    let path = doc["path"].as_str().unwrap();
    assert!(Path::new(path).starts_with(&expected), "{path} is not under {}", expected.display());
    assert_eq!(doc["generated"], true);

    // The non-terminal progress: a first line at 0% and a last at 100%.
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("generating the TURB record: ")).collect();
    assert!(lines.len() >= 2, "no progress lines in:\n{stderr}");
    assert!(lines[0].contains(": 0% (0/"), "{}", lines[0]);
    assert!(lines.last().unwrap().contains(": 100% ("), "{stderr}");

    // The server, told nothing about data, serves that very record.
    let mut s = in_home(&rlflow_e2e::binaries().0, home.path());
    s.args(["--listen", "127.0.0.1:0", "--workers", "0"]).env("RLFLOW_TOKEN", TOKEN);
    let (_server, url) = spawn_server(s, home.path());
    let r = reqwest::get(format!("{url}/api/v1/datasets/turb")).await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["x-sha256"].to_str().unwrap(), doc["sha256"].as_str().unwrap());
    assert!(expected.join("rlflow.sqlite").exists(), "the server's database is in the same directory");

    // RLFLOW_DATA_DIR comes before the per-user directory.
    let other = home.path().join("other");
    let mut c = in_home(&cli(), home.path());
    c.args(["flow", "stats", "turb"]).env("RLFLOW_DATA_DIR", &other);
    let out = c.output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&other.display().to_string()), "{err}");
}

/// `reproduce --smoke` runs the whole pipeline, every part ok, in time.
#[test]
fn the_smoke_run_passes_every_part() {
    let home = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let mut c = in_home(&cli(), home.path());
    c.args(["reproduce", "--smoke", "--json"]);
    let doc = json(&run(c));
    let took = started.elapsed();
    assert_eq!(doc["ok"], true, "{doc}");
    let parts: Vec<&str> = doc["parts"].as_array().unwrap().iter().map(|p| p["part"].as_str().unwrap()).collect();
    assert_eq!(parts, ["turb", "server", "submit", "train", "curves", "table", "shutdown"]);
    assert!(doc["parts"].as_array().unwrap().iter().all(|p| p["ok"] == true), "{doc}");
    assert_eq!(doc["table"]["rows"].as_array().unwrap().len(), 3);
    // The budget of the users' CI is 90 s on 2 cores; a loaded test machine gets slack.
    assert!(took < Duration::from_secs(300), "reproduce --smoke took {took:?}");
    eprintln!("reproduce --smoke took {took:?} (its own count: {} s)", doc["wall_s"]);
}

/// `train --seeds` trains the seeds together and gives each the result
/// (score, best agent, curve, saved model) of its run alone.
#[test]
fn seeds_trained_together_give_each_seeds_run_alone() {
    let dir = tempfile::tempdir().unwrap();
    let base = [
        "train",
        "a2c",
        "TGV",
        "--episodes",
        "120",
        "--eval-episodes",
        "40",
        "--set",
        "norm_samples=2000",
        "--curve",
        "--json",
    ];
    let strip = |mut d: serde_json::Value| {
        for k in ["wall_s", "cpu_s", "lockstep_seeds", "model"] {
            d.as_object_mut().unwrap().remove(k);
        }
        d
    };
    let mut c = Command::new(cli());
    c.args(base).args(["--seeds", "5,2", "--out"]).arg(dir.path().join("m{seed}.json"));
    let out = run(c);
    let docs: Vec<serde_json::Value> =
        String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(docs.len(), 2, "one document per seed");
    for (doc, seed) in docs.into_iter().zip([5, 2]) {
        assert_eq!((doc["seed"].as_u64(), doc["lockstep_seeds"].as_u64()), (Some(seed), Some(2)), "{doc}");
        let mut c = Command::new(cli());
        c.args(base).args(["--seed", &seed.to_string(), "--out"]).arg(dir.path().join("alone.json"));
        let alone = json(&run(c));
        assert_eq!(
            std::fs::read(dir.path().join(format!("m{seed}.json"))).unwrap(),
            std::fs::read(dir.path().join("alone.json")).unwrap(),
            "seed {seed}: saved models differ"
        );
        assert_eq!(strip(doc), strip(alone), "seed {seed}");
    }
}

/// The paper protocol's plan: 90 jobs of 10⁶ episodes, with their cost.
#[test]
fn the_paper_protocol_plans_ninety_jobs() {
    let home = tempfile::tempdir().unwrap();
    let mut c = in_home(&cli(), home.path());
    c.args(["reproduce", "--protocol", "paper", "--dry-run", "--json"]);
    let doc = json(&run(c));
    let jobs = doc["jobs"].as_array().unwrap();
    assert_eq!(jobs.len(), 90);
    for j in jobs {
        assert_eq!(j["episodes"], 1_000_000, "{j}");
        for key in ["env", "algo", "seed", "variant", "best"] {
            assert!(!j[key].is_null(), "{key} missing in {j}");
        }
    }
    // The plan's cost is the sum of its cells' and no smaller than an hour
    // (its figure follows the measured throughput, so no tighter bound here).
    let total = doc["cpu_hours"].as_f64().unwrap();
    let cells: f64 = doc["experiments"].as_array().unwrap().iter().map(|e| e["cpu_hours"].as_f64().unwrap()).sum();
    assert!(total > 1.0 && (total - cells).abs() < 1e-9 * total, "{total} vs cells {cells}");
    // The rates were measured here, TURB's excepted: this home has no TURB
    // record, and a dry run does not spend minutes generating one.
    for e in doc["experiments"].as_array().unwrap() {
        let expected = if e["env"] == "TURB" { "reference" } else { "measured" };
        assert_eq!(e["rates"], expected, "{e}");
        assert!(e["train_decisions_per_cpu_s"].as_f64().unwrap() > 0.0, "{e}");
        assert!(e["eval_decisions_per_cpu_s"].as_f64().unwrap() > 0.0, "{e}");
    }
    let words = doc["rates"].as_str().unwrap();
    assert!(words.contains("measured on this host") && words.contains("no TURB record"), "{words}");
    let cache = home.path().join("share/rlflow/calibration.json");
    let cached: serde_json::Value = serde_json::from_slice(&std::fs::read(&cache).unwrap()).unwrap();
    assert_eq!(cached["rates"]["cells"].as_array().unwrap().len(), 6, "{cached}");
    // A second plan reads the cache (no calibration) and projects the same.
    let mut c = in_home(&cli(), home.path());
    c.args(["reproduce", "--protocol", "paper", "--dry-run", "--json"]);
    let out = c.output().unwrap();
    assert!(out.status.success());
    assert!(!String::from_utf8_lossy(&out.stderr).contains("calibrating"), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(json(&out)["cpu_hours"], doc["cpu_hours"]);
    // The reference constants, when asked for.
    let mut c = in_home(&cli(), home.path());
    c.args(["reproduce", "--protocol", "paper", "--dry-run", "--json", "--reference-rates"]);
    let reference = json(&run(c));
    assert!(reference["experiments"].as_array().unwrap().iter().all(|e| e["rates"] == "reference"), "{reference}");
    // And one cell of it through `submit`, without a server.
    let mut c = in_home(&cli(), home.path());
    c.args(["submit", "ppo", "TURB", "--protocol", "paper", "--dry-run", "--json"]);
    let doc = json(&run(c));
    assert_eq!(doc["jobs"].as_array().unwrap().len(), 10);
    assert_eq!(doc["experiments"][0]["best"]["rule"], "eval_peak");
    // A bad protocol is named.
    let mut c = in_home(&cli(), home.path());
    c.args(["reproduce", "--protocol", "full", "--dry-run"]);
    let out = c.output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(r#"unknown protocol "full""#));
}

/// `reproduce --protocol P --server URL` submits the grid to a running
/// server (its workers run it) and, with --no-wait, prints the ids; `status`
/// shows each experiment's variant and best-agent rule.
#[tokio::test]
async fn reproduce_submits_a_protocol_to_a_running_server() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, url) = rlflow_e2e::start_server(dir.path(), "127.0.0.1:0", TOKEN, &[]);
    let mut c = in_home(&cli(), dir.path());
    c.args([
        "--server",
        &url,
        "--token",
        TOKEN,
        "reproduce",
        "--protocol",
        "paper",
        "--seeds",
        "1",
        "--no-wait",
        "--json",
    ]);
    let doc = json(&run(c));
    let ids = doc["experiment_ids"].as_array().unwrap();
    assert_eq!(ids.len(), 9, "{doc}");
    // Again: every cell is already there (submitted, or imported from a
    // bundle), so nothing is queued twice.
    let mut c = in_home(&cli(), dir.path());
    c.args([
        "--server",
        &url,
        "--token",
        TOKEN,
        "reproduce",
        "--protocol",
        "paper",
        "--seeds",
        "1",
        "--no-wait",
        "--json",
    ]);
    let again = json(&run(c));
    assert_eq!(again["submitted"].as_array().map(Vec::len), Some(0), "{again}");
    assert_eq!(again["experiment_ids"], doc["experiment_ids"], "{again}");
    let mut c = in_home(&cli(), dir.path());
    c.args(["--server", &url, "status", &ids[0].to_string(), "--json"]);
    let e = json(&run(c));
    assert_eq!((e["variant"].as_str(), e["best"]["rule"].as_str()), (Some("paper"), Some("eval_peak")), "{e}");
    assert_eq!((e["episodes"].as_u64(), e["jobs"].as_array().unwrap().len()), (Some(1_000_000), 1));
    // The authors' variant of one cell, through `submit`.
    let mut c = in_home(&cli(), dir.path());
    c.args([
        "--server",
        &url,
        "--token",
        TOKEN,
        "submit",
        "ppo",
        "TURB",
        "--seeds",
        "1",
        "--variant",
        "authors",
        "--json",
    ]);
    let s = json(&run(c));
    let mut c = in_home(&cli(), dir.path());
    c.args(["--server", &url, "status", &s["experiment_id"].to_string(), "--json"]);
    let e = json(&run(c));
    assert_eq!((e["variant"].as_str(), e["best"]["rule"].as_str()), (Some("authors"), Some("final")), "{e}");
}

/// TURB3D through the command line: the small record is generated, its
/// statistics and checksum read back, and an environment built on it scores
/// naive and surfing and trains a learner (finite scores, the record's sha256
/// the same when asked twice).
#[test]
fn turb3d_is_generated_checked_and_scored_from_the_command_line() {
    let home = tempfile::tempdir().unwrap();
    let dir = home.path().join("data");
    let d = dir.to_str().unwrap();
    let mut c = in_home(&cli(), home.path());
    c.args(["flow", "generate", "turb3d", "--size", "small", "--json", "--data-dir", d]);
    let gen = json(&run(c));
    assert_eq!(gen["generated"], true, "{gen}");
    assert_eq!((gen["grid"].as_u64(), gen["frames"].as_u64()), (Some(16), Some(801)), "{gen}");
    let sha = gen["sha256"].as_str().unwrap().to_string();

    let mut c = in_home(&cli(), home.path());
    c.args(["flow", "verify", "turb3d", "--json", "--data-dir", d]);
    assert_eq!(json(&run(c))["sha256"].as_str(), Some(sha.as_str()));
    let mut c = in_home(&cli(), home.path());
    c.args(["flow", "stats", "turb3d", "--json", "--data-dir", d]);
    let stats = json(&run(c));
    for key in ["u_rms", "re_lambda", "eta", "tau_eta", "large_eddy_time", "interp_rel_err_grad"] {
        let v = stats[key].as_f64().unwrap_or(f64::NAN);
        assert!(v.is_finite() && v > 0.0, "{key} = {v} in {stats}");
    }

    for policy in ["naive", "surf", "surf-discrete"] {
        let mut c = in_home(&cli(), home.path());
        c.args(["eval", policy, "TURB3D", "--episodes", "100", "--split", "test", "--json", "--data-dir", d]);
        let doc = json(&run(c));
        let mean = doc["mean"].as_f64().unwrap_or(f64::NAN);
        assert!(mean.is_finite() && doc["ci95"].as_f64().unwrap() > 0.0, "{policy}: {doc}");
    }
    let mut c = in_home(&cli(), home.path());
    c.args(["train", "sac", "TURB3D", "--episodes", "20", "--json", "--data-dir", d]);
    let doc = json(&run(c));
    assert!(doc["eval_mean"].as_f64().is_some_and(f64::is_finite), "{doc}");
    assert_eq!(doc["env"], "TURB3D");
}

/// TURB2D (TURB at four times its Reynolds number) is a recorded env like
/// TURB: its small record is made under the full record's name, `eval`
/// scores on it, and `flow stats` reads it back.
#[test]
fn turb2d_is_generated_and_scored_from_the_command_line() {
    let home = tempfile::tempdir().unwrap();
    let dir = home.path().join("data");
    let d = dir.to_str().unwrap();
    let mut c = in_home(&cli(), home.path());
    c.args(["flow", "generate", "turb2d", "--size", "small", "--json", "--data-dir", d]);
    let gen = json(&run(c));
    assert_eq!((gen["generated"].as_bool(), gen["frames"].as_u64()), (Some(true), Some(3501)), "{gen}");
    let mut c = in_home(&cli(), home.path());
    c.args(["flow", "stats", "turb2d", "--json", "--data-dir", d]);
    assert_eq!(json(&run(c))["sha256"], gen["sha256"]);
    // TURB's record is another file: TURB is not served by TURB2D's.
    let mut c = in_home(&cli(), home.path());
    c.args(["flow", "stats", "turb", "--data-dir", d]);
    assert!(!c.output().unwrap().status.success());
    let mut c = in_home(&cli(), home.path());
    c.args(["eval", "surf", "TURB2D", "--episodes", "100", "--split", "test", "--json", "--data-dir", d]);
    let doc = json(&run(c));
    assert!(doc["mean"].as_f64().is_some_and(f64::is_finite), "{doc}");
    assert_eq!(doc["env"], "TURB2D");
}
