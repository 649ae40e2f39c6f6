//! The dashboard in a real browser: a server that holds a finished
//! experiment, `/` loaded in headless Chromium, and the rendered DOM must
//! hold the experiment, its learning curves (one SVG path per job, with as
//! many points as the API serves, their mean and the naive level) and
//! Table 3 (the same numbers as `GET /api/v1/table`).
//!
//! The server and worker are the real binaries (`rlflow_e2e` helpers).
//! Needs Debian's `chromium` (or `RLFLOW_CHROMIUM=/path/to/chrome`). Without
//! it the test prints why and passes, unless `CI` is set: in CI a missing
//! browser is a failure. `RLFLOW_SCREENSHOT_DIR=DIR` also saves screenshots
//! of the page at laptop and phone sizes there.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rlflow_e2e::{start_server, start_worker};
use serde_json::{json, Value};

const TOKEN: &str = "dashboard-test-token";

/// The Chromium binary, if there is one.
fn find_chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("RLFLOW_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    for dir in std::env::split_paths(&path) {
        for name in ["chromium", "chromium-browser", "google-chrome", "google-chrome-stable"] {
            let candidate = dir.join(name);
            if candidate.is_file() {
                return Some(candidate);
            }
        }
    }
    None
}

fn in_ci() -> bool {
    std::env::var("CI").map(|v| !v.is_empty() && v != "0" && v != "false").unwrap_or(false)
}

/// Run headless Chromium on `url` with `extra` flags; returns stdout.
async fn chromium(binary: &Path, url: &str, extra: &[String]) -> String {
    let profile = tempfile::tempdir().expect("a temporary Chromium profile");
    let mut args: Vec<String> = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--hide-scrollbars",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.push(format!("--user-data-dir={}", profile.path().display()));
    args.extend(extra.iter().cloned());
    args.push(url.to_string());
    let binary = binary.to_path_buf();
    // Blocking process handling on its own thread (the workspace's tokio has
    // no `process` feature), with a deadline after which the browser is killed.
    let out = tokio::task::spawn_blocking(move || {
        use std::io::Read;
        let mut child = std::process::Command::new(&binary)
            .args(&args)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", binary.display()));
        let mut stdout = child.stdout.take().unwrap();
        let mut stderr = child.stderr.take().unwrap();
        let reader = std::thread::spawn(move || {
            let mut s = Vec::new();
            stdout.read_to_end(&mut s).ok();
            s
        });
        let err_reader = std::thread::spawn(move || {
            let mut s = Vec::new();
            stderr.read_to_end(&mut s).ok();
            s
        });
        let deadline = Instant::now() + Duration::from_secs(120);
        let status = loop {
            if let Some(status) = child.try_wait().expect("waiting for chromium") {
                break status;
            }
            if Instant::now() > deadline {
                child.kill().ok();
                child.wait().ok();
                panic!("chromium did not finish within 120 s");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        (status, reader.join().unwrap(), err_reader.join().unwrap())
    })
    .await
    .expect("the chromium thread");
    let (status, stdout, stderr) = out;
    drop(profile);
    assert!(
        status.success(),
        "chromium failed ({status}): {}",
        String::from_utf8_lossy(&stderr).lines().rev().take(15).collect::<Vec<_>>().join("\n")
    );
    String::from_utf8_lossy(&stdout).into_owned()
}

/// Every start tag `<NAME …>` in `html` whose attributes include
/// `class="…CLASS…"`, as attribute maps. Enough of HTML for a DOM that
/// Chromium serialised (attribute values double-quoted and escaped).
fn tags_with_class(html: &str, name: &str, class: &str) -> Vec<HashMap<String, String>> {
    let open = format!("<{name} ");
    let mut found = Vec::new();
    let mut rest = html;
    while let Some(start) = rest.find(&open) {
        let after = &rest[start + open.len()..];
        let end = after.find('>').unwrap_or(after.len());
        let attrs = parse_attributes(&after[..end]);
        if attrs.get("class").is_some_and(|c| c.split_whitespace().any(|w| w == class)) {
            found.push(attrs);
        }
        rest = &after[end..];
    }
    found
}

fn parse_attributes(mut s: &str) -> HashMap<String, String> {
    let mut attrs = HashMap::new();
    loop {
        s = s.trim_start();
        let Some(eq) = s.find('=') else { break };
        let key = s[..eq].trim().trim_end_matches('/').to_string();
        let value_part = s[eq + 1..].trim_start();
        if !value_part.starts_with('"') {
            break;
        }
        let Some(close) = value_part[1..].find('"') else { break };
        let value = value_part[1..1 + close].replace("&quot;", "\"").replace("&amp;", "&");
        attrs.insert(key, value);
        s = &value_part[close + 2..];
    }
    attrs
}

fn number(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{v} is not a number"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_shows_curves_and_table_in_headless_chromium() {
    let Some(browser) = find_chromium() else {
        if in_ci() {
            panic!("chromium not found, and CI is set: .ci/run must install Debian's chromium");
        }
        println!("SKIPPED dashboard_shows_curves_and_table_in_headless_chromium: chromium not found (apt-get install chromium, or set RLFLOW_CHROMIUM)");
        return;
    };

    // The real binaries: a server and one worker, on loopback; small
    // baseline evaluations keep Table 3 quick.
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("server");
    let (mut server, base) = start_server(&data, "127.0.0.1:0", TOKEN, &["--baseline-episodes", "200"]);
    let _worker = start_worker(dir.path(), &base, TOKEN, 1, "w1");
    let http = reqwest::Client::new();

    // A finished experiment: Q-learning in TGV, two seeds.
    let created: Value = http
        .post(format!("{base}/api/v1/experiments"))
        .bearer_auth(TOKEN)
        .json(
            &json!({"algo": "ql", "env": "TGV", "seeds": 2, "episodes": 400, "curve_every": 20, "eval_episodes": 200}),
        )
        .send()
        .await
        .unwrap()
        .error_for_status()
        .expect("submission accepted")
        .json()
        .await
        .unwrap();
    let id = created["experiment_id"].as_i64().expect("an experiment id");
    let started = Instant::now();
    let experiment = loop {
        let e: Value = http.get(format!("{base}/api/v1/experiments/{id}")).send().await.unwrap().json().await.unwrap();
        let states: Vec<&str> = e["jobs"].as_array().unwrap().iter().map(|j| j["state"].as_str().unwrap()).collect();
        if states.iter().all(|s| *s == "succeeded") {
            break e;
        }
        assert!(!states.iter().any(|s| *s == "failed" || *s == "cancelled"), "a job did not succeed: {e}");
        assert!(started.elapsed() < Duration::from_secs(600), "the experiment did not finish in 600 s: {e}");
        tokio::time::sleep(Duration::from_millis(250)).await;
    };
    let curves: Value =
        http.get(format!("{base}/api/v1/experiments/{id}/curves")).send().await.unwrap().json().await.unwrap();
    // Ask for the table once before the browser does, so that the baselines
    // are computed and cached and the page gets them at once.
    let table: Value = http.get(format!("{base}/api/v1/table")).send().await.unwrap().json().await.unwrap();

    let dom =
        chromium(&browser, &format!("{base}/"), &["--virtual-time-budget=8000".into(), "--dump-dom".into()]).await;
    assert!(dom.contains(r#"data-loaded="1""#), "the page never finished loading; DOM:\n{dom}");

    // The experiment, finished.
    let rows = tags_with_class(&dom, "tr", "exp");
    let row = rows
        .iter()
        .find(|r| r.get("data-experiment-id").map(String::as_str) == Some(&id.to_string()))
        .unwrap_or_else(|| panic!("no row for experiment {id}: {rows:?}"));
    assert_eq!(row["data-state"], "succeeded");
    assert!((row["data-progress"].parse::<f64>().unwrap() - 1.0).abs() < 1e-9, "progress {}", row["data-progress"]);

    // The curves: a TGV × QL cell, one path per job with all its points.
    let cells = tags_with_class(&dom, "svg", "curve-cell");
    assert!(
        cells.iter().any(|c| c.get("data-env").map(String::as_str) == Some("TGV")
            && c.get("data-algo").map(String::as_str) == Some("ql")),
        "no TGV/QL curve cell: {cells:?}"
    );
    let lines = tags_with_class(&dom, "path", "seed-line");
    let jobs = curves["jobs"].as_array().unwrap();
    assert_eq!(jobs.len(), 2, "{curves}");
    assert_eq!(experiment["jobs"].as_array().unwrap().len(), 2);
    for job in jobs {
        let job_id = job["job_id"].to_string();
        let points = job["points"].as_array().unwrap();
        assert!(points.len() >= 5, "job {job_id} has only {} curve points", points.len());
        let line = lines
            .iter()
            .find(|l| l.get("data-job-id") == Some(&job_id))
            .unwrap_or_else(|| panic!("no curve path for job {job_id}: {lines:?}"));
        assert_eq!(line["data-points"], points.len().to_string(), "job {job_id}");
        assert_eq!(line["data-seed"], job["seed"].to_string());
        let last = number(&points.last().unwrap()["score"]);
        assert_eq!(line["data-last-score"].parse::<f64>().unwrap(), last, "job {job_id}");
        // A drawn path: one vertex per point (or a thinned subset), all finite.
        let d = &line["d"];
        assert!(d.starts_with('M') && d.matches('L').count() >= 4, "path of job {job_id}: {d}");
        assert!(!d.contains("NaN") && !d.contains("Infinity"), "path of job {job_id}: {d}");
    }
    let means = tags_with_class(&dom, "path", "mean-line");
    assert!(
        means.iter().any(|m| m.get("data-seeds").map(String::as_str) == Some("2")),
        "no mean of 2 seeds: {means:?}"
    );
    assert!(!tags_with_class(&dom, "path", "band").is_empty(), "no band across seeds");
    assert!(!tags_with_class(&dom, "line", "naive-line").is_empty(), "no naive level");

    // Table 3: the cells hold the API's numbers.
    let scores = tags_with_class(&dom, "td", "score");
    let tgv = table["rows"].as_array().unwrap().iter().find(|r| r["env"] == "TGV").expect("a TGV row");
    for column in ["ql", "naive", "surf", "surf-discrete"] {
        let want = &tgv[column];
        let cell = scores
            .iter()
            .find(|c| {
                c.get("data-env").map(String::as_str) == Some("TGV")
                    && c.get("data-column").map(String::as_str) == Some(column)
            })
            .unwrap_or_else(|| panic!("no TGV/{column} cell: {scores:?}"));
        let mean: f64 =
            cell.get("data-mean").unwrap_or_else(|| panic!("TGV/{column} is empty: {cell:?}")).parse().unwrap();
        let ci: f64 = cell["data-ci95"].parse().unwrap();
        assert_eq!(mean, number(&want["mean"]), "TGV/{column}");
        assert_eq!(ci, number(&want["ci95"]), "TGV/{column}");
        assert!(mean.is_finite() && ci > 0.0, "TGV/{column}: {mean} ± {ci}");
    }
    // The table shows numbers with their CI as text too.
    assert!(dom.contains("± "), "no ± in the rendered table");

    if let Some(out) = std::env::var_os("RLFLOW_SCREENSHOT_DIR") {
        let out = PathBuf::from(out);
        std::fs::create_dir_all(&out).unwrap();
        for (name, size) in [("dashboard.png", "1400,1500"), ("dashboard-phone.png", "412,1800")] {
            let path = out.join(name);
            chromium(
                &browser,
                &format!("{base}/"),
                &[
                    "--virtual-time-budget=8000".into(),
                    format!("--window-size={size}"),
                    format!("--screenshot={}", path.display()),
                ],
            )
            .await;
            assert!(path.is_file(), "no screenshot at {}", path.display());
        }
    }
    server.terminate(Duration::from_secs(10));
}

#[test]
fn the_attribute_reader_reads_what_chromium_writes() {
    let html = r#"<svg class="curve-cell" data-env="TGV"><path class="seed-line x" data-job-id="3" d="M1,2L3,4"></path><path class="band" d="M0,0Z"></path>"#;
    let lines = tags_with_class(html, "path", "seed-line");
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0]["data-job-id"], "3");
    assert_eq!(lines[0]["d"], "M1,2L3,4");
    assert_eq!(tags_with_class(html, "svg", "curve-cell")[0]["data-env"], "TGV");
    assert!(tags_with_class(html, "path", "seed").is_empty());
}
