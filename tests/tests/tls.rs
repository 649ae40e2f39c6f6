//! TLS on the server's one port, with the real binaries and a test CA made
//! at run time: the CLI and a remote worker work over `https://` with
//! `--ca-file` (a job trains and reports), in-process workers of a TLS
//! server train too (over their clear-text loopback listener); a client
//! that trusts another CA, a clear-text `http://` request to the TLS port,
//! and `https://` to a clear-text server all fail with a clear error, and
//! nothing falls back to clear text.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair, KeyUsagePurpose};
use rlflow_e2e::{cli, start_server, start_worker_with, wait_for};
use serde_json::Value;

const TOKEN: &str = "tls-test-token-0123456789";

/// A CA (`ca.pem`) and a server certificate it signs for `localhost` and
/// 127.0.0.1 (`cert.pem`, `key.pem`), written to `dir`.
fn make_ca(dir: &Path, name: &str) -> (PathBuf, PathBuf, PathBuf) {
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    ca_params.distinguished_name.push(DnType::CommonName, format!("rlflow test CA {name}"));
    let ca_key = KeyPair::generate().unwrap();
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let issuer = Issuer::new(ca_params, ca_key);
    let key = KeyPair::generate().unwrap();
    let mut params = CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
    params.distinguished_name.push(DnType::CommonName, "rlflow test server");
    let cert = params.signed_by(&key, &issuer).unwrap();
    let paths =
        (dir.join(format!("{name}-ca.pem")), dir.join(format!("{name}-cert.pem")), dir.join(format!("{name}-key.pem")));
    std::fs::write(&paths.0, ca.pem()).unwrap();
    std::fs::write(&paths.1, cert.pem()).unwrap();
    std::fs::write(&paths.2, key.serialize_pem()).unwrap();
    paths
}

fn cli_at(url: &str, ca: Option<&Path>, args: &[&str]) -> Output {
    let mut c = Command::new(cli());
    c.args(["--server", url, "--token", TOKEN]).args(args).env_remove("RLFLOW_CA_FILE");
    if let Some(ca) = ca {
        c.arg("--ca-file").arg(ca);
    }
    c.output().expect("cannot run rlflow-cli")
}

fn ok_json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "rlflow-cli failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn failed(out: &Output) -> String {
    assert!(!out.status.success(), "expected a failure, got {}", String::from_utf8_lossy(&out.stdout));
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    err
}

const SUBMIT: [&str; 9] = ["submit", "ql", "TGV", "--seeds", "1", "--episodes", "200", "--eval-episodes", "50"];

fn submit(url: &str, ca: Option<&Path>) -> i64 {
    let mut args = SUBMIT.to_vec();
    args.push("--json");
    ok_json(&cli_at(url, ca, &args))["experiment_id"].as_i64().unwrap()
}

async fn succeeded(url: &str, ca: &Path, id: i64) {
    wait_for("the job to succeed over TLS", Duration::from_secs(120), || async {
        let v = ok_json(&cli_at(url, Some(ca), &["status", &id.to_string(), "--json"]));
        (v["jobs"][0]["state"] == "succeeded").then_some(())
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_cli_and_workers_speak_tls_and_never_fall_back_to_clear_text() {
    let dir = tempfile::tempdir().unwrap();
    let (ca, cert, key) = make_ca(dir.path(), "good");
    let (other_ca, _, _) = make_ca(dir.path(), "other");
    let tls_args = ["--tls-cert", cert.to_str().unwrap(), "--tls-key", key.to_str().unwrap()];

    // A TLS server and a remote worker over https:// with the CA.
    let (_server, url) = start_server(&dir.path().join("tls"), "127.0.0.1:0", TOKEN, &tls_args);
    assert!(url.starts_with("https://127.0.0.1:"), "{url}");
    let url = url.replace("127.0.0.1", "localhost");
    let ca_arg = ["--ca-file", ca.to_str().unwrap()];
    let _worker = start_worker_with(dir.path(), &url, TOKEN, 1, "tls-worker", &ca_arg);
    let id = submit(&url, Some(&ca));
    succeeded(&url, &ca, id).await;
    let status = ok_json(&cli_at(&url, Some(&ca), &["status", &id.to_string(), "--json"]));
    assert!(status["jobs"][0]["eval_mean"].as_f64().is_some_and(f64::is_finite), "{status}");

    // Another CA's trust: refused at the handshake, named as a certificate problem.
    let e = failed(&cli_at(&url, Some(&other_ca), &["status", &id.to_string(), "--json"]));
    assert!(e.to_lowercase().contains("certificate"), "{e}");
    // No CA file: the system's roots do not hold the test CA either.
    let e = failed(&cli_at(&url, None, &["status", &id.to_string(), "--json"]));
    assert!(e.to_lowercase().contains("certificate") && e.contains("--ca-file"), "{e}");
    // Clear text to the TLS port: answered, in clear, with what to do.
    let plain = url.replace("https://", "http://");
    let e = failed(&cli_at(&plain, Some(&ca), &["status", &id.to_string(), "--json"]));
    assert!(e.contains("this port speaks TLS: use https://"), "{e}");
    let mut args = SUBMIT.to_vec();
    args.push("--json");
    let e = failed(&cli_at(&plain, Some(&ca), &args));
    assert!(e.contains("speaks TLS"), "{e}");
    // A worker told http:// for the TLS port stops and says why.
    let mut w = start_worker_with(dir.path(), &plain, TOKEN, 1, "plain-worker", &[]);
    let end = std::time::Instant::now() + Duration::from_secs(30);
    let stopped = loop {
        if let Some(status) = w.child.try_wait().unwrap() {
            break status;
        }
        assert!(std::time::Instant::now() < end, "the worker told http:// for a TLS port did not stop");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert!(!stopped.success());
    let log = w.log_text();
    assert!(log.contains("speaks TLS: use https://"), "{log}");
    // A bad CA file is named.
    let e = failed(&cli_at(&url, Some(&dir.path().join("missing.pem")), &["status", "1"]));
    assert!(e.contains("missing.pem"), "{e}");

    // https:// to a clear-text server: no downgrade. The CLI fails; a
    // worker pointed there never leases the queued job.
    let (_plain_server, plain_url) = start_server(&dir.path().join("plain"), "127.0.0.1:0", TOKEN, &[]);
    let queued = submit(&plain_url, None);
    let as_tls = plain_url.replace("http://", "https://");
    let e = failed(&cli_at(&as_tls, Some(&ca), &["status", &queued.to_string(), "--json"]));
    assert!(e.contains("cannot reach") && e.contains("clear text, not TLS"), "{e}");
    let mut w = start_worker_with(dir.path(), &as_tls, TOKEN, 1, "downgrade-worker", &ca_arg);
    tokio::time::sleep(Duration::from_secs(4)).await;
    let v = ok_json(&cli_at(&plain_url, None, &["status", &queued.to_string(), "--json"]));
    assert_eq!(v["jobs"][0]["state"], "queued", "a worker told https:// leased over clear text: {v}");
    w.terminate(Duration::from_secs(10));
    let log = w.log_text();
    assert!(!log.contains("training"), "{log}");
    assert!(log.contains("clear text, not TLS"), "the worker says why it cannot lease: {log}");

    // In-process workers of a TLS server train over their loopback listener.
    let mut cmd = Command::new(&rlflow_e2e::binaries().0);
    cmd.args(["--listen", "127.0.0.1:0", "--workers", "1", "--data-dir"])
        .arg(dir.path().join("node"))
        .args(tls_args)
        .env("RLFLOW_TOKEN", TOKEN);
    let (_node, node_url) = rlflow_e2e::spawn_server(cmd, dir.path());
    let node_url = node_url.replace("127.0.0.1", "localhost");
    let id = submit(&node_url, Some(&ca));
    succeeded(&node_url, &ca, id).await;

    // A server given a missing certificate stops at start, naming it.
    let out = Command::new(&rlflow_e2e::binaries().0)
        .args(["--listen", "127.0.0.1:0", "--workers", "0", "--data-dir"])
        .arg(dir.path().join("bad"))
        .args(["--tls-cert", "/nonexistent/cert.pem", "--tls-key", key.to_str().unwrap()])
        .env("RLFLOW_TOKEN", TOKEN)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/cert.pem"), "{err}");
}
