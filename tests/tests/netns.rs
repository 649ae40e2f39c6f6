//! End-to-end on several "hosts": the server in one Linux network namespace,
//! two workers in two others, joined by veth links (and one more link for
//! the test itself). Worker A's link is cut for longer than the lease, then
//! healed: the job moves to worker B, nothing is lost or duplicated, and A's
//! late writes are refused by fencing.
//!
//! Needs root and `ip` (iproute2; .ci/run installs it). Where network
//! namespaces cannot be made, the test says so and passes without running.

use std::process::{Command, Stdio};
use std::time::Duration;

use rlflow_e2e::{binaries, spawn_server, wait_for, Proc};
use serde_json::{json, Value};

const TOKEN: &str = "e2e-netns-token-0123";
const TTL_MS: u64 = 2000;
const BUDGET: u64 = 4000;

fn ip(args: &[&str]) -> bool {
    Command::new("ip").args(args).stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
}

fn ip_ok(args: &[&str]) {
    assert!(ip(args), "ip {}", args.join(" "));
}

/// Three namespaces and their links, deleted on drop.
struct Net {
    names: Vec<String>,
}

impl Drop for Net {
    fn drop(&mut self) {
        for n in &self.names {
            ip(&["netns", "del", n]);
        }
        // The root end of the test's link goes with its peer.
    }
}

/// `ns`: server, a, b. Links: root 10.77.3.1 — server 10.77.3.2; server
/// 10.77.1.1 — a 10.77.1.2; server 10.77.2.1 — b 10.77.2.2.
fn make_net(tag: &str) -> Option<Net> {
    let names: Vec<String> = ["s", "a", "b"].iter().map(|n| format!("rlf{tag}{n}")).collect();
    if !ip(&["netns", "add", &names[0]]) {
        return None;
    }
    let net = Net { names: names.clone() };
    for n in &names[1..] {
        ip_ok(&["netns", "add", n]);
    }
    let (s, a, b) = (&names[0], &names[1], &names[2]);
    let link = |left_ns: Option<&str>, left: &str, left_ip: &str, right_ns: &str, right: &str, right_ip: &str| {
        ip_ok(&["link", "add", left, "type", "veth", "peer", "name", right]);
        ip_ok(&["link", "set", right, "netns", right_ns]);
        match left_ns {
            Some(ns) => {
                ip_ok(&["link", "set", left, "netns", ns]);
                ip_ok(&["-n", ns, "addr", "add", left_ip, "dev", left]);
                ip_ok(&["-n", ns, "link", "set", left, "up"]);
            }
            None => {
                ip_ok(&["addr", "add", left_ip, "dev", left]);
                ip_ok(&["link", "set", left, "up"]);
            }
        }
        ip_ok(&["-n", right_ns, "addr", "add", right_ip, "dev", right]);
        ip_ok(&["-n", right_ns, "link", "set", right, "up"]);
    };
    for n in &names {
        ip_ok(&["-n", n, "link", "set", "lo", "up"]);
    }
    link(None, &format!("rlf{tag}t0"), "10.77.3.1/24", s, "t1", "10.77.3.2/24");
    link(Some(s), "a0", "10.77.1.1/24", a, "a1", "10.77.1.2/24");
    link(Some(s), "b0", "10.77.2.1/24", b, "b1", "10.77.2.2/24");
    Some(net)
}

fn worker_in(ns: &str, dir: &std::path::Path, server: &str, name: &str) -> Proc {
    let (_, worker) = binaries();
    let log = dir.join(format!("{name}.log"));
    let child = Command::new("ip")
        .args(["netns", "exec", ns])
        .arg(worker)
        .args(["--server", server, "--token", TOKEN, "--slots", "1", "--data-dir"])
        .arg(dir.join(name))
        .env("RUST_LOG", "info")
        .env("HOSTNAME", name)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    Proc { child, log }
}

/// A read, with the token: the server listens beyond loopback.
async fn get(http: &reqwest::Client, url: &str) -> Option<Value> {
    let r = http.get(url).bearer_auth(TOKEN).send().await.ok()?;
    r.status().is_success().then_some(())?;
    r.json().await.ok()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cut_link_moves_the_job_and_fencing_refuses_the_late_writes() {
    let tag = format!("{}", std::process::id() % 100_000);
    let Some(net) = make_net(&tag) else {
        eprintln!("skipped: network namespaces cannot be made here (not root, or no `ip`)");
        return;
    };
    let (s, a, b) = (net.names[0].clone(), net.names[1].clone(), net.names[2].clone());
    let dir = tempfile::tempdir().unwrap();
    let (server_bin, _) = binaries();
    let data = dir.path().join("server");
    std::fs::create_dir_all(&data).unwrap();
    let mut cmd = Command::new("ip");
    cmd.args(["netns", "exec", &s])
        .arg(server_bin)
        .args(["--listen", "0.0.0.0:7878", "--workers", "0", "--lease-ttl-ms", &TTL_MS.to_string()])
        .args(["--baseline-episodes", "64", "--data-dir"])
        .arg(&data)
        .env("RLFLOW_TOKEN", TOKEN);
    let (_server, _) = spawn_server(cmd, dir.path());
    let url = "http://10.77.3.2:7878";
    let http = reqwest::Client::new();
    let body = json!({"algo": "ppo", "env": "TGV", "seeds": 1, "episodes": BUDGET,
                      "curve_every": 100, "checkpoint_every": 500, "eval_episodes": 100});
    let r = http.post(format!("{url}/api/v1/experiments")).bearer_auth(TOKEN).json(&body).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let job = r.json::<Value>().await.unwrap()["jobs"][0].as_i64().unwrap();
    let job_url = format!("{url}/api/v1/jobs/{job}");
    // Beyond loopback, reads without the token are refused.
    let r = http.get(&job_url).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 401, "a read without the token on 0.0.0.0");

    let wa = worker_in(&a, dir.path(), "http://10.77.1.1:7878", "wa");
    wait_for("worker A to hold the job past a checkpoint", Duration::from_secs(120), || async {
        let j = get(&http, &job_url).await?;
        (j["worker"].as_str()?.starts_with("wa-") && j["episodes_done"].as_u64()? >= 600).then_some(())
    })
    .await;
    let wb = worker_in(&b, dir.path(), "http://10.77.2.1:7878", "wb");

    // Cut A off for three TTLs, then heal the link.
    ip_ok(&["-n", &a, "link", "set", "a1", "down"]);
    wait_for("worker B to take the job over", Duration::from_secs(60), || async {
        let j = get(&http, &job_url).await?;
        (j["worker"].as_str()?.starts_with("wb-") && j["attempts"] == 2).then_some(())
    })
    .await;
    tokio::time::sleep(Duration::from_millis(3 * TTL_MS)).await;
    ip_ok(&["-n", &a, "link", "set", "a1", "up"]);

    let done = wait_for("the job to succeed", Duration::from_secs(300), || async {
        let j = get(&http, &job_url).await?;
        assert_ne!(j["state"], "failed", "{j}");
        (j["state"] == "succeeded").then_some(j)
    })
    .await;
    assert_eq!(done["episodes_done"], BUDGET, "{done}");
    let curves = get(&http, &format!("{url}/api/v1/experiments/{}/curves", done["experiment_id"])).await.unwrap();
    let episodes: Vec<u64> =
        curves["jobs"][0]["points"].as_array().unwrap().iter().map(|p| p["episode"].as_u64().unwrap()).collect();
    let grid: Vec<u64> = (1..=BUDGET / 100).map(|k| k * 100).collect();
    assert_eq!(episodes, grid, "every point once");
    // A, back on the network, was told its lease is gone.
    wait_for("worker A to hear that its lease is lost", Duration::from_secs(120), || async {
        wa.log_text()
            .lines()
            .any(|l| l.contains("lease lost") || l.contains("lease lost to another worker"))
            .then_some(())
    })
    .await;
    assert!(wb.log_text().contains("resume_from="), "B resumed from A's checkpoint:\n{}", wb.log_text());
    drop((wa, wb));
    drop(net);
}
