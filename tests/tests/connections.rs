//! End-to-end: the server's connection limit and timeouts. The real
//! `rlflow-server`, started with 512 file descriptors and short timeouts,
//! is sent 1000 connections that never finish a request (silent ones,
//! half-sent headers, event streams up to their limit): it keeps answering
//! REST and a worker's gRPC lease, never runs out of descriptors, closes
//! every idle connection within its timeout, keeps the event streams open
//! with their keep-alive comments, and still stops at once on SIGTERM.
//!
//! Before the limits, 300 such connections exhausted a server with 256
//! descriptors, and it answered nobody until restarted.

use std::os::unix::process::CommandExt;
use std::process::Command;
use std::time::{Duration, Instant};

use rlflow_e2e::{binaries, spawn_server, wait_for};
use rlflow_proto as pb;
use serde_json::{json, Value};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const TOKEN: &str = "e2e-connections-token-0123";
/// The server's RLIMIT_NOFILE: its default limit of 1024 connections is
/// lowered to fit.
const FDS: u64 = 512;
const HEADER_TIMEOUT: Duration = Duration::from_millis(1000);
const IDLE_TIMEOUT: Duration = Duration::from_millis(2000);
const SSE_STREAMS: usize = 8;
/// Connections opened in all (event streams included).
const CONNECTIONS: usize = 1000;
/// Added to every timeout that is waited for: a loaded 2-core machine.
const SLACK: Duration = Duration::from_secs(4);

/// Raise this process's soft descriptor limit to at least `n` (or its hard limit).
fn raise_own_fd_limit(n: u64) {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit and setrlimit read and write one valid `rlimit`.
    unsafe {
        assert_eq!(libc::getrlimit(libc::RLIMIT_NOFILE, &mut r), 0);
        if r.rlim_cur != libc::RLIM_INFINITY && r.rlim_cur < n {
            r.rlim_cur = if r.rlim_max == libc::RLIM_INFINITY { n } else { n.min(r.rlim_max) };
            assert_eq!(libc::setrlimit(libc::RLIMIT_NOFILE, &r), 0, "cannot raise the test's descriptor limit");
        }
    }
}

fn start_limited_server(dir: &std::path::Path) -> (rlflow_e2e::Proc, String) {
    let (server, _) = binaries();
    std::fs::create_dir_all(dir).unwrap();
    let mut cmd = Command::new(server);
    cmd.args(["--listen", "127.0.0.1:0", "--workers", "0", "--baseline-episodes", "64"])
        .args(["--header-timeout-ms", &HEADER_TIMEOUT.as_millis().to_string()])
        .args(["--idle-timeout-ms", &IDLE_TIMEOUT.as_millis().to_string()])
        .args(["--max-sse-streams", &SSE_STREAMS.to_string()])
        .arg("--data-dir")
        .arg(dir)
        .env("RLFLOW_TOKEN", TOKEN);
    // SAFETY: only setrlimit, async-signal-safe, runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let r = libc::rlimit { rlim_cur: FDS as libc::rlim_t, rlim_max: FDS as libc::rlim_t };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &r) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    spawn_server(cmd, dir)
}

async fn connect(addr: &str) -> TcpStream {
    tokio::time::timeout(Duration::from_secs(60), TcpStream::connect(addr))
        .await
        .expect("connect timed out")
        .expect("connect failed")
}

/// Read until `want` has arrived (panics after `within`); what was read.
async fn read_until(s: &mut TcpStream, want: &str, within: Duration) -> String {
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    let end = tokio::time::Instant::now() + within;
    while !String::from_utf8_lossy(&got).contains(want) {
        let n = tokio::time::timeout_at(end, s.read(&mut buf))
            .await
            .unwrap_or_else(|_| {
                panic!("{want:?} did not arrive within {within:?}: {:?}", String::from_utf8_lossy(&got))
            })
            .expect("read failed");
        assert!(n > 0, "closed before {want:?}: {:?}", String::from_utf8_lossy(&got));
        got.extend_from_slice(&buf[..n]);
    }
    String::from_utf8_lossy(&got).into_owned()
}

/// Read (and discard) until the server closes the connection; `None` if it
/// did not within `within`.
async fn closed_within(s: &mut TcpStream, within: Duration) -> Option<Instant> {
    let mut buf = [0u8; 4096];
    let end = tokio::time::Instant::now() + within;
    loop {
        match tokio::time::timeout_at(end, s.read(&mut buf)).await {
            Err(_) => return None,
            Ok(Ok(0)) | Ok(Err(_)) => return Some(Instant::now()),
            Ok(Ok(_)) => {}
        }
    }
}

const SSE_REQUEST: &[u8] = b"GET /api/v1/events HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: text/event-stream\r\n\r\n";

/// An event stream, read up to its first event.
async fn event_stream(addr: &str) -> TcpStream {
    let mut s = connect(addr).await;
    s.write_all(SSE_REQUEST).await.unwrap();
    let head = read_until(&mut s, "event: hello", Duration::from_secs(30)).await;
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    s
}

/// Past the limit, a stream is answered 503 with a JSON error.
async fn one_event_stream_too_many(addr: &str) {
    let mut s = connect(addr).await;
    s.write_all(b"GET /api/v1/events HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").await.unwrap();
    let mut answer = String::new();
    tokio::time::timeout(Duration::from_secs(30), s.read_to_string(&mut answer)).await.unwrap().unwrap();
    assert!(answer.starts_with("HTTP/1.1 503"), "{answer}");
    let body: Value = serde_json::from_str(answer.split("\r\n\r\n").nth(1).unwrap()).unwrap();
    assert!(body["error"].as_str().unwrap().contains("too many event streams"), "{body}");
}

/// Read what has already arrived on `s` (panics if it was closed).
async fn drain(s: &mut TcpStream) {
    let mut buf = [0u8; 4096];
    while let Ok(r) = tokio::time::timeout(Duration::from_millis(100), s.read(&mut buf)).await {
        assert!(r.expect("read failed") > 0, "closed");
    }
}

/// A connection of the flood, and what it sends.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    /// Nothing at all.
    Silent,
    /// A request line and one header, never the blank line that ends them.
    HalfHeaders,
}

async fn idle_connection(addr: String, kind: Kind) -> TcpStream {
    let mut s = connect(&addr).await;
    if kind == Kind::HalfHeaders {
        s.write_all(b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\n").await.unwrap();
    }
    s
}

/// Time from `t0` until the server closes `s`; panics past `limit`.
async fn closes(mut s: TcpStream, t0: Instant, limit: Duration, what: &str) -> Duration {
    match closed_within(&mut s, limit).await {
        Some(t) => t - t0,
        None => panic!("{what}: still open after {limit:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_connections_neither_exhaust_the_server_nor_stay_open() {
    raise_own_fd_limit(CONNECTIONS as u64 + 1024);
    let dir = tempfile::tempdir().unwrap();
    let (mut server, url) = start_limited_server(&dir.path().join("server"));
    let addr = url.trim_start_matches("http://").to_string();
    let log = server.log_text();
    assert!(log.contains("connection limit lowered") && log.contains(&format!("fd_limit={FDS}")), "{log}");

    // Event streams up to the limit; one more is refused with a JSON error.
    let mut streams = Vec::new();
    for _ in 0..SSE_STREAMS {
        streams.push(event_stream(&addr).await);
    }
    one_event_stream_too_many(&addr).await;

    // The flood: more connections than the server has descriptors, none of
    // them ever finishing a request. Past the connection limit they wait in
    // the listen backlog and are served as the timeouts close the others.
    let t_flood = Instant::now();
    let flood: Vec<_> = (0..CONNECTIONS - SSE_STREAMS - 1)
        .map(|i| {
            let kind = if i % 2 == 0 { Kind::Silent } else { Kind::HalfHeaders };
            tokio::spawn(idle_connection(addr.clone(), kind))
        })
        .collect();
    let mut flood_conns = Vec::new();
    for c in flood {
        flood_conns.push(c.await.unwrap());
    }
    eprintln!("{} idle connections open after {:?}", flood_conns.len(), t_flood.elapsed());
    // Every one of them is closed by the server, however long it waited to be accepted.
    let drained = tokio::spawn(async move {
        let all: Vec<_> = flood_conns
            .into_iter()
            .map(|s| tokio::spawn(closes(s, t_flood, Duration::from_secs(60), "a connection of the flood")))
            .collect();
        for c in all {
            c.await.unwrap();
        }
        t_flood.elapsed()
    });

    // REST answers meanwhile (after at most a few header timeouts in the backlog) …
    let http = reqwest::Client::builder().timeout(Duration::from_secs(10)).build().unwrap();
    let health = wait_for("REST health during the flood", Duration::from_secs(60), || async {
        let r = http.get(format!("{url}/api/v1/health")).send().await.ok()?;
        r.status().is_success().then_some(())?;
        r.json::<Value>().await.ok()
    })
    .await;
    eprintln!("health answered {:?} after the flood began: {health}", t_flood.elapsed());
    // … and so does gRPC: a worker leases a job.
    let body = json!({"algo": "ppo", "env": "TGV", "seeds": 1, "episodes": 1000, "curve_every": 100});
    let r = http.post(format!("{url}/api/v1/experiments")).bearer_auth(TOKEN).json(&body).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let job = r.json::<Value>().await.unwrap()["jobs"][0].as_i64().unwrap();
    let mut client = rlflow_worker::client(&url, TOKEN, None).unwrap();
    let leased = tokio::time::timeout(
        Duration::from_secs(60),
        client.lease(pb::LeaseRequest { worker_id: "probe".into(), wait_ms: 5000, experiment_id: None }),
    )
    .await
    .expect("the lease did not answer")
    .expect("the lease failed");
    assert_eq!(leased.into_inner().job.unwrap().lease.unwrap().job_id, job);
    eprintln!("gRPC lease answered {:?} after the flood began", t_flood.elapsed());

    let drained = drained.await.unwrap();
    eprintln!("all {} idle connections closed {drained:?} after the flood began", CONNECTIONS - SSE_STREAMS - 1);

    // On a quiet server, each kind of idle connection closes at its timeout.
    let t0 = Instant::now();
    let silent = idle_connection(addr.clone(), Kind::Silent).await;
    let half = idle_connection(addr.clone(), Kind::HalfHeaders).await;
    // A keep-alive connection after a complete exchange waits for the next
    // request's headers: the header timeout.
    let mut kept = connect(&addr).await;
    kept.write_all(b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n").await.unwrap();
    read_until(&mut kept, "\"ok\"", Duration::from_secs(10)).await;
    let t_kept = Instant::now();
    // A request whose body stops: its handler waits for the client, so
    // only the idle timeout closes it.
    let mut body_stalled = connect(&addr).await;
    body_stalled
        .write_all(
            format!(
                "POST /api/v1/experiments HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\n\
                 Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{{\"algo\": "
            )
            .as_bytes(),
        )
        .await
        .unwrap();
    let t_body = Instant::now();
    // HTTP/2 (prior knowledge, as gRPC clients speak) that never answers a ping.
    let mut h2 = connect(&addr).await;
    h2.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\x00\x00\x00\x04\x00\x00\x00\x00\x00").await.unwrap();
    let t_h2 = Instant::now();
    let limit = IDLE_TIMEOUT + SLACK;
    let (silent, half, kept, body_stalled, h2) = tokio::join!(
        closes(silent, t0, limit, "a silent connection"),
        closes(half, t0, limit, "half-sent headers"),
        closes(kept, t_kept, limit, "an idle keep-alive connection"),
        closes(body_stalled, t_body, limit, "a stalled request body"),
        closes(h2, t_h2, limit, "a silent HTTP/2 connection"),
    );
    eprintln!("closed after: silent {silent:?}, half-sent headers {half:?}, keep-alive {kept:?}, stalled body {body_stalled:?}, HTTP/2 {h2:?}");
    // The lower bounds: what the timeout cannot undercut, less what this
    // process may lose between the server's last byte and its own clock
    // (t0 precedes the connections; the keep-alive's timer starts before
    // its response has been read here); the stalled body's must stay above
    // the header timeout.
    for (what, took, timeout, at_least) in [
        ("silent", silent, HEADER_TIMEOUT, 0.95),
        ("half-sent headers", half, HEADER_TIMEOUT, 0.95),
        ("keep-alive", kept, HEADER_TIMEOUT, 0.5),
        ("stalled body", body_stalled, IDLE_TIMEOUT, 0.75),
    ] {
        assert!(took >= timeout.mul_f64(at_least), "{what}: closed after {took:?}, before its timeout {timeout:?}");
        assert!(took <= timeout + SLACK, "{what}: closed after {took:?}, long past its timeout {timeout:?}");
    }
    assert!(h2 <= IDLE_TIMEOUT + SLACK, "HTTP/2: {h2:?}");

    // The event streams outlived all that (more than an idle timeout), still
    // get new keep-alive comments, and still count against their limit.
    assert!(t_flood.elapsed() > IDLE_TIMEOUT);
    for s in &mut streams {
        drain(s).await;
    }
    for s in &mut streams {
        read_until(s, ": keep-alive", IDLE_TIMEOUT + SLACK).await;
    }
    one_event_stream_too_many(&addr).await;

    let log = server.log_text();
    assert!(!log.contains("Too many open files") && !log.contains("accept error"), "{log}");
    assert!(log.contains("connection limit reached"), "the flood went past the limit: {log}");

    // SIGTERM with the event streams open: the server exits promptly and cleanly.
    let t_term = Instant::now();
    let status = server.terminate(Duration::from_secs(15)).expect("the server did not exit after SIGTERM");
    assert!(status.success(), "{status}: {}", server.log_text());
    eprintln!("exited {:?} after SIGTERM", t_term.elapsed());
    for s in &mut streams {
        assert!(closed_within(s, Duration::from_secs(5)).await.is_some(), "an event stream outlived the server");
    }
}
