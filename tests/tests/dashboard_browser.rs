//! The dashboard in a real browser: a server that holds a finished
//! experiment, `/` loaded in headless Chromium, and the rendered DOM must
//! hold the experiment, its learning curves (one SVG path per job, with as
//! many points as the API serves, their mean and the naive level) and
//! Table 3 (the same numbers as `GET /api/v1/table`); a sweep's curves must
//! be drawn apart from that grid, grouped by configuration: one colour per
//! configuration for its seeds' lines and their mean, and a legend naming
//! each configuration's overrides in that colour. Then, with a job
//! still training, a page kept open (Chromium driven over the DevTools
//! protocol) must redraw its curve as points arrive, through the server-sent
//! events alone (its fallback poll set to 10 minutes, and no poll counted),
//! and must fit a phone's width.
//!
//! The server and worker are the real binaries (`rlflow_e2e` helpers).
//! Needs Debian's `chromium` (or `RLFLOW_CHROMIUM=/path/to/chrome`). Without
//! it the test prints why and passes, unless `CI` is set: in CI a missing
//! browser is a failure. `RLFLOW_SCREENSHOT_DIR=DIR` also saves screenshots
//! of the page at laptop and phone sizes there.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rlflow_api::{SubmitRequest, SubmitResponse, SweepRequest};
use rlflow_core::algo::Algo;
use rlflow_core::env::EnvName;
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

/// The flags every headless run gets.
fn headless_args(profile: &Path) -> Vec<String> {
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
    args.push(format!("--user-data-dir={}", profile.display()));
    args
}

/// A headless Chromium kept open and driven over the DevTools protocol on a
/// pipe (`--remote-debugging-pipe`: commands on its fd 3, answers and events
/// on its fd 4, each message JSON ended by a NUL byte), attached to one page.
/// `sh` maps the child's stdin and stdout onto fds 3 and 4, so no crate and
/// no port are needed.
struct Browser {
    child: std::process::Child,
    commands: std::process::ChildStdin,
    messages: std::sync::mpsc::Receiver<Value>,
    next_id: u64,
    session: String,
    _profile: tempfile::TempDir,
}

impl Browser {
    fn launch(binary: &Path) -> Browser {
        use std::io::{BufRead, BufReader};
        let profile = tempfile::tempdir().expect("a temporary Chromium profile");
        let mut args = headless_args(profile.path());
        args.push("--remote-debugging-pipe".into());
        args.push("about:blank".into());
        let mut child = std::process::Command::new("sh")
            .arg("-c")
            .arg(r#"exec "$0" "$@" 3<&0 4>&1 0</dev/null 1>&2"#)
            .arg(binary)
            .args(&args)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", binary.display()));
        let commands = child.stdin.take().unwrap();
        let out = child.stdout.take().unwrap();
        let (tx, messages) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for msg in BufReader::new(out).split(0) {
                let Ok(msg) = msg else { break };
                if let Ok(v) = serde_json::from_slice::<Value>(&msg) {
                    if tx.send(v).is_err() {
                        break;
                    }
                }
            }
        });
        let mut b = Browser { child, commands, messages, next_id: 0, session: String::new(), _profile: profile };
        let target = b.call(None, "Target.createTarget", json!({"url": "about:blank"}));
        let target_id = target["targetId"].as_str().expect("a target id").to_string();
        let attached = b.call(None, "Target.attachToTarget", json!({"targetId": target_id, "flatten": true}));
        b.session = attached["sessionId"].as_str().expect("a session id").to_string();
        b
    }

    /// One command (to the page's session, or to the browser); its result.
    fn call(&mut self, session: Option<&str>, method: &str, params: Value) -> Value {
        use std::io::Write;
        self.next_id += 1;
        let id = self.next_id;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if let Some(s) = session {
            msg["sessionId"] = json!(s);
        }
        let mut bytes = serde_json::to_vec(&msg).unwrap();
        bytes.push(0);
        self.commands.write_all(&bytes).and_then(|_| self.commands.flush()).expect("writing to chromium");
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let m = self.messages.recv_timeout(left).unwrap_or_else(|_| panic!("no answer from chromium to {method}"));
            if m["id"] == json!(id) {
                assert!(m.get("error").is_none(), "{method} failed: {m}");
                return m["result"].clone();
            }
        }
    }

    fn page(&mut self, method: &str, params: Value) -> Value {
        let session = self.session.clone();
        self.call(Some(&session), method, params)
    }

    /// The value of a JavaScript expression in the page.
    fn eval(&mut self, expression: &str) -> Value {
        let r = self.page("Runtime.evaluate", json!({"expression": expression, "returnByValue": true}));
        assert!(r.get("exceptionDetails").is_none(), "{expression} threw: {r}");
        r["result"]["value"].clone()
    }

    /// Evaluate `expression` every 100 ms until it is truthy, or panic
    /// (while the page loads it may throw: that counts as not yet).
    /// Switch to a 390 × 844 phone and check that the page's main layout
    /// does not scroll sideways (tables scroll inside their own box).
    fn assert_fits_a_phone(&mut self) {
        self.page(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": 390, "height": 844, "deviceScaleFactor": 2, "mobile": true}),
        );
        let widths = self.wait_until(
            "the phone layout",
            Duration::from_secs(5),
            "innerWidth === 390 && [document.documentElement.scrollWidth, document.body.scrollWidth]",
        );
        assert_eq!(widths, json!([390, 390]), "the page is wider than a 390 px phone");
    }

    fn wait_until(&mut self, what: &str, timeout: Duration, expression: &str) -> Value {
        let end = Instant::now() + timeout;
        let guarded = format!("(() => {{ try {{ return ({expression}); }} catch (e) {{ return null; }} }})()");
        loop {
            let v = self.eval(&guarded);
            if !(v.is_null() || v == json!(false) || v == json!(0) || v == json!("")) {
                return v;
            }
            assert!(Instant::now() < end, "timed out after {timeout:?} waiting for {what} ({expression})");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Browser {
    /// Save the page at a laptop's and a phone's size as `DIR/NAME.png` and
    /// `DIR/NAME-phone.png` (whole pages), then restore the window's size.
    fn screenshots(&mut self, dir: &Path, name: &str) {
        std::fs::create_dir_all(dir).unwrap();
        for (suffix, width, height, scale, mobile) in [("", 1440, 900, 1, false), ("-phone", 390, 844, 2, true)] {
            self.page(
                "Emulation.setDeviceMetricsOverride",
                json!({"width": width, "height": height, "deviceScaleFactor": scale, "mobile": mobile}),
            );
            self.wait_until("the new size", Duration::from_secs(5), &format!("innerWidth === {width}"));
            std::thread::sleep(Duration::from_millis(300));
            let shot = self.page("Page.captureScreenshot", json!({"format": "png", "captureBeyondViewport": true}));
            let png = base64_decode(shot["data"].as_str().expect("screenshot data"));
            assert!(png.starts_with(b"\x89PNG"), "not a PNG");
            let path = dir.join(format!("{name}{suffix}.png"));
            std::fs::write(&path, png).unwrap();
        }
        self.page("Emulation.clearDeviceMetricsOverride", json!({}));
    }
}

/// Standard base64 (what DevTools sends screenshots in).
fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {:?}", c as char),
    };
    let mut out = Vec::with_capacity(text.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0);
    for c in text.bytes().filter(|c| *c != b'=' && !c.is_ascii_whitespace()) {
        acc = (acc << 6) | value(c) as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    out
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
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

    // A finished experiment: Q-learning in TGV, two seeds; and a finished
    // sweep of it: two learning rates × two seeds.
    let created = submit(&http, &base, ql_tgv(2, 400, 200)).await;
    let id = created.experiment_id;
    let sweep_request = SubmitRequest {
        sweep: Some(SweepRequest::new(&["lr=0.5,0.8".parse().unwrap()], None, None, None)),
        ..ql_tgv(2, 300, 50)
    };
    let sweep_id = submit(&http, &base, sweep_request).await.experiment_id;
    let experiment = finished(&http, &base, id).await;
    finished(&http, &base, sweep_id).await;
    let curves: Value =
        http.get(format!("{base}/api/v1/experiments/{id}/curves")).send().await.unwrap().json().await.unwrap();
    // Ask for the table once before the browser does, so that the baselines
    // are computed and cached and the page gets them at once.
    let table: Value = http.get(format!("{base}/api/v1/table")).send().await.unwrap().json().await.unwrap();

    // One page, kept open for the whole test. Its fallback poll is every
    // 10 minutes: within this test only server-sent events make it refetch
    // (and it counts its polls: none is allowed).
    let mut b = tokio::task::block_in_place(|| Browser::launch(&browser));
    let dom = tokio::task::block_in_place(|| {
        b.page("Page.navigate", json!({"url": format!("{base}/?poll=600000")}));
        b.wait_until("the event stream", Duration::from_secs(20), "document.body.dataset.live === 'events'");
        b.wait_until(
            "the first render",
            Duration::from_secs(20),
            "document.body.dataset.loaded === '1' && document.querySelector('td.score[data-mean]')",
        );
        b.eval("document.documentElement.outerHTML").as_str().expect("the DOM").to_string()
    });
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
        tokio::task::block_in_place(|| b.screenshots(&out, "dashboard"));
    }

    sweep_grouped_by_configuration(&mut b, &http, &base, sweep_id).await;
    live_updates_and_phone_width(&mut b, &http, &base).await;
    server.terminate(Duration::from_secs(10));
}

/// A server beyond loopback keeps its reads behind the token. Opened
/// without it, the page says how to give it; opened as `/#token=…` it
/// loads, takes the token out of the address bar, and follows the event
/// stream (read with fetch, which can send the header): a cancel reaches
/// the open page with no poll.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_behind_the_token_in_headless_chromium() {
    let Some(browser) = find_chromium() else {
        if in_ci() {
            panic!("chromium not found, and CI is set: .ci/run must install Debian's chromium");
        }
        println!("SKIPPED dashboard_behind_the_token_in_headless_chromium: chromium not found");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (mut server, url) =
        start_server(&dir.path().join("server"), "0.0.0.0:0", TOKEN, &["--baseline-episodes", "50"]);
    let base = url.replace("0.0.0.0", "127.0.0.1");
    let http = reqwest::Client::new();
    let r = http.get(format!("{base}/api/v1/experiments")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 401, "a read without the token beyond loopback");
    // No worker: the experiment stays queued until it is cancelled.
    let id = submit(&http, &base, ql_tgv(1, 1000, 10)).await.experiment_id;
    let row = format!(r#"document.querySelector('tr.exp[data-experiment-id="{id}"]')"#);

    let mut b = tokio::task::block_in_place(|| Browser::launch(&browser));
    tokio::task::block_in_place(|| {
        b.page("Page.navigate", json!({"url": format!("{base}/?poll=600000")}));
        let status = "document.getElementById('status-text').textContent";
        let said = b.wait_until(
            "the page to ask for the token",
            Duration::from_secs(20),
            &format!("{status}.includes('#token=') && {status}"),
        );
        assert!(said.as_str().unwrap().contains("token"), "{said}");
        assert_eq!(b.eval(&format!("!!{row}")), json!(false), "no data without the token");

        // Another query string: a new document, not a jump within this one.
        b.page("Page.navigate", json!({"url": format!("{base}/?poll=600000&with=token#token={TOKEN}")}));
        b.wait_until(
            "the event stream with the token",
            Duration::from_secs(20),
            "document.body.dataset.live === 'events'",
        );
        b.wait_until("the experiment's row", Duration::from_secs(20), &format!("{row}?.dataset.state === 'queued'"));
        assert_eq!(b.eval("location.hash"), json!(""), "the token left the address bar");
    });
    http.post(format!("{base}/api/v1/experiments/{id}/cancel")).bearer_auth(TOKEN).send().await.unwrap();
    tokio::task::block_in_place(|| {
        b.wait_until(
            "the cancel on the open page",
            Duration::from_secs(20),
            &format!("{row}?.dataset.state === 'cancelled'"),
        );
        assert_eq!(b.eval("document.body.dataset.refreshPolls ?? '0'"), json!("0"), "updates from events alone");
    });
    server.terminate(Duration::from_secs(10));
}

/// Wait until every job of experiment `id` has succeeded; its view.
async fn finished(http: &reqwest::Client, base: &str, id: i64) -> Value {
    let started = Instant::now();
    loop {
        let e: Value = http.get(format!("{base}/api/v1/experiments/{id}")).send().await.unwrap().json().await.unwrap();
        let states: Vec<&str> = e["jobs"].as_array().unwrap().iter().map(|j| j["state"].as_str().unwrap()).collect();
        if states.iter().all(|s| *s == "succeeded") {
            return e;
        }
        assert!(!states.iter().any(|s| *s == "failed" || *s == "cancelled"), "a job did not succeed: {e}");
        assert!(started.elapsed() < Duration::from_secs(600), "experiment {id} did not finish in 600 s: {e}");
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

/// A sweep's curves are drawn in a panel of their own, grouped by
/// configuration: each job's line in its configuration's colour (the same
/// for its seeds, another for each other configuration), a mean line per
/// configuration in that colour, and a legend that names each
/// configuration's overrides beside the same colour; none of its jobs is in
/// the Fig. 4 grid.
async fn sweep_grouped_by_configuration(b: &mut Browser, http: &reqwest::Client, base: &str, id: i64) {
    let curves: Value =
        http.get(format!("{base}/api/v1/experiments/{id}/curves")).send().await.unwrap().json().await.unwrap();
    let jobs = curves["jobs"].as_array().unwrap();
    assert_eq!(jobs.len(), 4, "{curves}");
    let panel = format!(r#"div.cell.sweep[data-experiment-id="{id}"]"#);
    let drawn = tokio::task::block_in_place(|| {
        b.wait_until(
            "the sweep's panel",
            Duration::from_secs(20),
            &format!("!!document.querySelector('{panel} svg.sweep-cell')"),
        );
        b.eval(&format!(
            r#"JSON.stringify({{
                lines: [...document.querySelectorAll('{panel} svg.sweep-cell path.config-line')].map(p =>
                    ({{ job: +p.dataset.jobId, config: +p.dataset.config, seed: +p.dataset.seed, points: +p.dataset.points, stroke: p.getAttribute('stroke') }})),
                means: [...document.querySelectorAll('{panel} svg.sweep-cell path.config-mean')].map(p =>
                    ({{ config: +p.dataset.config, seeds: +p.dataset.seeds, stroke: p.getAttribute('stroke') }})),
                legend: [...document.querySelectorAll('{panel} .sweep-legend .config-key')].map(k =>
                    ({{ config: +k.dataset.config, color: k.dataset.color, text: k.textContent.trim(),
                        swatch: getComputedStyle(k.querySelector('i')).borderTopColor }})),
                inGrid: [...document.querySelectorAll('#curve-grid path[data-job-id]')].map(p => +p.dataset.jobId)
            }})"#
        ))
    });
    let drawn: Value = serde_json::from_str(drawn.as_str().expect("a JSON string")).unwrap();
    let (lines, means, legend) =
        (drawn["lines"].as_array().unwrap(), drawn["means"].as_array().unwrap(), drawn["legend"].as_array().unwrap());
    // The legend: one entry per configuration, named by its overrides, each
    // with its own colour, drawn in its swatch.
    let names: Vec<(u64, &str)> =
        legend.iter().map(|k| (k["config"].as_u64().unwrap(), k["text"].as_str().unwrap())).collect();
    assert_eq!(names, [(0, "lr=0.5"), (1, "lr=0.8")], "{drawn}");
    let color = |c: u64| legend[c as usize]["color"].as_str().unwrap().to_string();
    assert_ne!(color(0), color(1), "two configurations, one colour: {drawn}");
    for k in legend {
        assert_eq!(css_rgb(k["swatch"].as_str().unwrap()), css_rgb(k["color"].as_str().unwrap()), "swatch {k}");
    }
    // Every job: one line, its configuration's colour, all its points.
    for job in jobs {
        let (job_id, config) = (job["job_id"].as_i64().unwrap(), job["config"].as_u64().unwrap());
        let line = lines
            .iter()
            .find(|l| l["job"].as_i64() == Some(job_id))
            .unwrap_or_else(|| panic!("no line for sweep job {job_id}: {drawn}"));
        assert_eq!(line["config"].as_u64(), Some(config), "{line}");
        assert_eq!(line["seed"], job["seed"], "{line}");
        assert_eq!(line["points"].as_u64(), Some(job["points"].as_array().unwrap().len() as u64), "{line}");
        assert_eq!(
            line["stroke"].as_str().unwrap(),
            color(config),
            "job {job_id} is not in its configuration's colour"
        );
    }
    assert_eq!(lines.len(), 4, "{drawn}");
    // A mean per configuration, over its two seeds, in its colour.
    let mut m: Vec<(u64, u64, String)> = means
        .iter()
        .map(|m| {
            (m["config"].as_u64().unwrap(), m["seeds"].as_u64().unwrap(), m["stroke"].as_str().unwrap().to_string())
        })
        .collect();
    m.sort();
    assert_eq!(m, [(0, 2, color(0)), (1, 2, color(1))], "{drawn}");
    // And the configurations are not mixed into the Fig. 4 grid's seeds.
    let in_grid: Vec<i64> = drawn["inGrid"].as_array().unwrap().iter().map(|v| v.as_i64().unwrap()).collect();
    assert!(jobs.iter().all(|j| !in_grid.contains(&j["job_id"].as_i64().unwrap())), "a sweep job in the grid: {drawn}");
}

/// `#1f77b4` or `rgb(31, 119, 180)` as its three channels.
fn css_rgb(color: &str) -> [u8; 3] {
    if let Some(hex) = color.strip_prefix('#') {
        let c = |i: usize| u8::from_str_radix(&hex[i..i + 2], 16).unwrap();
        return [c(0), c(2), c(4)];
    }
    let inner = color.trim_start_matches("rgba(").trim_start_matches("rgb(").trim_end_matches(')');
    let v: Vec<u8> = inner.split(',').take(3).map(|x| x.trim().parse().unwrap()).collect();
    [v[0], v[1], v[2]]
}

/// The fixtures: Q-learning in TGV, a curve point every 20 episodes.
fn ql_tgv(seeds: u32, episodes: i64, eval_episodes: i64) -> SubmitRequest {
    SubmitRequest {
        episodes: Some(episodes),
        curve_every: Some(20),
        eval_episodes: Some(eval_episodes),
        ..SubmitRequest::new(Algo::Ql, EnvName::Tgv, seeds)
    }
}

/// Submit an experiment with the token; the server's answer.
async fn submit(http: &reqwest::Client, base: &str, body: SubmitRequest) -> SubmitResponse {
    http.post(format!("{base}/api/v1/experiments"))
        .bearer_auth(TOKEN)
        .json(&body)
        .send()
        .await
        .unwrap()
        .error_for_status()
        .expect("submission accepted")
        .json()
        .await
        .unwrap()
}

/// A page kept open follows a running job through server-sent events alone,
/// and fits a phone's width.
async fn live_updates_and_phone_width(b: &mut Browser, http: &reqwest::Client, base: &str) {
    // A long Q-learning run that streams points; it is cancelled below.
    let created = submit(http, base, ql_tgv(1, 1_000_000, 10)).await;
    let id = created.experiment_id;
    let job = created.jobs[0];
    let points_now = || async {
        let c: Value =
            http.get(format!("{base}/api/v1/experiments/{id}/curves")).send().await.ok()?.json().await.ok()?;
        c["jobs"][0]["points"].as_array().map(Vec::len)
    };
    rlflow_e2e::wait_for("the long job's first curve points", Duration::from_secs(60), || async {
        points_now().await.filter(|n| *n > 0)
    })
    .await;

    // The page was opened before this experiment existed.
    let line = format!(r#"document.querySelector('path.seed-line[data-job-id="{job}"]')"#);
    let first: u64 = tokio::task::block_in_place(|| {
        let n = b.wait_until("the running job's curve", Duration::from_secs(20), &format!("{line}?.dataset.points"));
        n.as_str().unwrap().parse().unwrap()
    });
    assert!(first > 0);
    // The worker keeps streaming: the open page must redraw a longer curve.
    let grown: u64 = tokio::task::block_in_place(|| {
        let n = b.wait_until(
            "the open page to draw new points",
            Duration::from_secs(30),
            &format!("(+{line}?.dataset.points > {first}) && {line}.dataset.points"),
        );
        n.as_str().unwrap().parse().unwrap()
    });
    assert!(grown > first);
    let served = points_now().await.unwrap();
    assert!(grown as usize <= served, "the page drew {grown} points, the API serves {served}");
    // Cancelling is an event too: the row turns cancelled without a reload.
    http.post(format!("{base}/api/v1/experiments/{id}/cancel")).bearer_auth(TOKEN).send().await.unwrap();
    tokio::task::block_in_place(|| {
        b.wait_until(
            "the cancelled state on the open page",
            Duration::from_secs(20),
            &format!(r#"document.querySelector('tr.exp[data-experiment-id="{id}"]')?.dataset.state === 'cancelled'"#),
        );
        let polls = b.eval("document.body.dataset.refreshPolls ?? '0'");
        assert_eq!(polls, json!("0"), "the page polled: the updates must come from events alone");
        let events: u64 = b.eval("document.body.dataset.refreshEvents").as_str().unwrap().parse().unwrap();
        assert!(events >= 2, "{events} refreshes on events");

        b.assert_fits_a_phone();
        let cells =
            b.eval("[...document.querySelectorAll('svg.curve-cell, svg.sweep-cell')].map(s => s.getBoundingClientRect().right)");
        assert!(
            cells.as_array().unwrap().iter().all(|r| r.as_f64().unwrap() <= 390.0),
            "a curve cell overflows the phone's width: {cells}"
        );
    });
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

#[test]
fn base64_decodes_what_devtools_sends() {
    assert_eq!(base64_decode("iVBORw0KGgo="), b"\x89PNG\r\n\x1a\n");
    assert_eq!(base64_decode("TWFu"), b"Man");
    assert_eq!(base64_decode("TWE="), b"Ma");
}

/// Not a test of this build but a tool that checks and photographs a running
/// server's dashboard (how docs/dashboard*.png were made):
/// `RLFLOW_DASHBOARD_URL=http://HOST:PORT RLFLOW_SCREENSHOT_DIR=$PWD/docs cargo test
/// -p rlflow-e2e --test dashboard_browser -- --ignored running_server`.
/// The page must go live on events, render every experiment's curves and a
/// filled Table 3, and fit a phone's width; then it is saved at 1440×900 and
/// 390×844 (whole pages).
#[test]
#[ignore = "needs RLFLOW_DASHBOARD_URL: a running server to photograph"]
fn screenshots_of_a_running_server() {
    let url = std::env::var("RLFLOW_DASHBOARD_URL").expect("RLFLOW_DASHBOARD_URL");
    let out = PathBuf::from(std::env::var_os("RLFLOW_SCREENSHOT_DIR").expect("RLFLOW_SCREENSHOT_DIR"));
    let browser = find_chromium().expect("chromium");
    let mut b = Browser::launch(&browser);
    b.page("Page.navigate", json!({"url": url}));
    b.wait_until("the event stream", Duration::from_secs(30), "document.body.dataset.live === 'events'");
    b.wait_until(
        "curves and a filled table",
        Duration::from_secs(120),
        "document.querySelector('svg.curve-cell') && !document.querySelector('td.score[data-empty]')",
    );
    b.assert_fits_a_phone();
    b.screenshots(&out, "dashboard");
}
