//! Helpers for the end-to-end tests: build and start the real `rlflow-server`,
//! `rlflow-worker` and `rlflow-cli` binaries as separate processes on
//! loopback, each server with its own SQLite file in a temporary directory.
//!
//! The binaries are built once per test run by the same cargo, with the
//! test profile (optimised, like the tests) into the same target directory,
//! so `cargo test --workspace` needs no earlier step.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The target directory this test binary was built into.
fn target_dir() -> PathBuf {
    if let Ok(d) = std::env::var("CARGO_TARGET_DIR") {
        return PathBuf::from(d);
    }
    // …/target/<profile>/deps/<test-binary>
    let exe = std::env::current_exe().expect("current exe");
    exe.ancestors().nth(3).expect("test binary lives in target/<profile>/deps").to_path_buf()
}

/// Paths of the server and worker binaries, built on first use (with the CLI).
pub fn binaries() -> &'static (PathBuf, PathBuf) {
    static BINS: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    BINS.get_or_init(|| {
        let target = target_dir();
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.toml");
        let status = Command::new(cargo)
            .args([
                "build",
                "--profile",
                "test",
                "-p",
                "rlflow-node",
                "-p",
                "rlflow-worker",
                "-p",
                "rlflow-cli",
                "--bins",
            ])
            .arg("--manifest-path")
            .arg(&manifest)
            .arg("--target-dir")
            .arg(&target)
            .status()
            .expect("cannot run cargo to build the binaries");
        assert!(status.success(), "building rlflow-server, rlflow-worker and rlflow-cli failed");
        // The test profile writes to the `debug` directory.
        let dir = target.join("debug");
        (dir.join("rlflow-server"), dir.join("rlflow-worker"))
    })
}

/// A child process killed when dropped.
#[derive(Debug)]
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    /// `kill -9`.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM, then wait up to `timeout` for a clean exit.
    pub fn terminate(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let _ = Command::new("kill").arg("-TERM").arg(self.child.id().to_string()).status();
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }

    /// Send a signal by name (`STOP`, `CONT`, …).
    pub fn signal(&self, name: &str) {
        let ok = Command::new("kill").arg(format!("-{name}")).arg(self.child.id().to_string()).status();
        assert!(ok.is_ok_and(|s| s.success()), "kill -{name} failed");
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The `rlflow-cli` binary, built with the others.
pub fn cli() -> PathBuf {
    binaries().0.with_file_name("rlflow-cli")
}

/// Start `rlflow-server` on `listen` (port 0: any) with `data_dir`; returns
/// the process and its URL, read from its first line on stdout.
pub fn start_server(data_dir: &Path, listen: &str, token: &str, extra: &[&str]) -> (Proc, String) {
    let (server, _) = binaries();
    std::fs::create_dir_all(data_dir).unwrap();
    let mut cmd = Command::new(server);
    cmd.args(["--listen", listen, "--workers", "0", "--data-dir"]).arg(data_dir).args(extra).env("RLFLOW_TOKEN", token);
    spawn_server(cmd, data_dir)
}

/// Start a prepared `rlflow-server` command, its log in `log_dir`; returns
/// the process and its URL, read from its first line on stdout.
pub fn spawn_server(mut cmd: Command, log_dir: &Path) -> (Proc, String) {
    let log = log_dir.join(format!("server-{}.log", Instant::now().elapsed().as_nanos() ^ rand_suffix()));
    let mut child = cmd
        .env("RUST_LOG", "info,sqlx=warn")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("cannot start rlflow-server");
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut lines = BufReader::new(stdout).lines();
        if let Some(Ok(line)) = lines.next() {
            let _ = tx.send(line);
        }
        for _ in lines {}
    });
    let proc = Proc { child, log };
    let line = rx
        .recv_timeout(Duration::from_secs(60))
        .unwrap_or_else(|_| panic!("rlflow-server did not start:\n{}", proc.log_text()));
    let url = line.rsplit(' ').next().unwrap().to_string();
    assert!(url.starts_with("http://") || url.starts_with("https://"), "unexpected first line {line:?}");
    (proc, url)
}

/// Start `rlflow-worker` against `url` with `slots` slots.
pub fn start_worker(dir: &Path, url: &str, token: &str, slots: u32, name: &str) -> Proc {
    start_worker_with(dir, url, token, slots, name, &[])
}

/// [`start_worker`] with more arguments.
pub fn start_worker_with(dir: &Path, url: &str, token: &str, slots: u32, name: &str, extra: &[&str]) -> Proc {
    let (_, worker) = binaries();
    let log = dir.join(format!("{name}.log"));
    let child = Command::new(worker)
        .args(["--server", url, "--token", token, "--slots", &slots.to_string(), "--data-dir"])
        .arg(dir.join(name))
        .args(extra)
        .env("RUST_LOG", "info")
        .env("HOSTNAME", name)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("cannot start rlflow-worker");
    Proc { child, log }
}

fn rand_suffix() -> u128 {
    std::process::id() as u128 * 1_000_003
        + std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos() as u128
}

/// Poll `f` every 100 ms until it returns `Some`, or panic after `timeout`.
pub async fn wait_for<T, F, Fut>(what: &str, timeout: Duration, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(Instant::now() < end, "timed out after {timeout:?} waiting for {what}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Run a command that must succeed; its output (else a panic with its stdout and stderr).
pub fn run(mut c: Command) -> Output {
    let out = c.output().expect("cannot run the command");
    assert!(
        out.status.success(),
        "{c:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The one JSON document a `--json` command printed.
pub fn json(out: &Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("not one JSON document ({e}): {:?}", out.stdout))
}
