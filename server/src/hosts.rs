//! Which `Host` the REST API and the dashboard answer to: the defence
//! against DNS rebinding, where a web page makes the browser resolve its own
//! name to 127.0.0.1 and then reads a loopback server as if it were the
//! page's origin. A server on a loopback address answers only to loopback
//! names (`localhost`, `127.0.0.1`, `::1`, its own address) and to the names
//! given with `--allowed-host`; a server on a specific address adds that
//! address; one on every address (`0.0.0.0`, `::`) answers to any name
//! unless names are given. The gRPC queue is not behind this check: every
//! call of it needs the token, and a browser cannot make one.

use std::net::{IpAddr, SocketAddr};

use axum::extract::{Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::Json;

/// Most names that `--allowed-host` may add.
pub const MAX_ALLOWED_HOSTS: usize = 64;
/// The longest name (a DNS name's limit).
pub const MAX_HOST_LEN: usize = 253;

/// The names a server answers to; `None`: any.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AllowedHosts(Option<Vec<String>>);

impl AllowedHosts {
    /// The names for a server listening on `listen`, plus `extra` (checked
    /// with [`check_name`]).
    pub fn for_listen(listen: SocketAddr, extra: &[String]) -> Self {
        let ip = listen.ip();
        if ip.is_unspecified() && extra.is_empty() {
            return Self(None);
        }
        let mut names: Vec<String> = vec!["localhost".into(), "127.0.0.1".into(), "::1".into()];
        if !ip.is_unspecified() {
            names.push(ip.to_string());
        }
        names.extend(extra.iter().map(|n| normalise(n)));
        names.sort();
        names.dedup();
        Self(Some(names))
    }

    /// Any name (tests that build a router without a listener).
    pub fn any() -> Self {
        Self(None)
    }

    /// Whether a request whose `Host` is `host` (a name or address, with or
    /// without a port) is answered.
    pub fn allows(&self, host: &str) -> bool {
        match &self.0 {
            None => true,
            Some(names) => {
                let host = normalise(strip_port(host));
                names.contains(&host)
            }
        }
    }

    fn describe(&self) -> String {
        self.0.as_ref().map_or_else(|| "any".into(), |n| n.join(", "))
    }
}

/// `name` without the `:port` of a `Host` header, and without the brackets
/// of an IPv6 address.
fn strip_port(host: &str) -> &str {
    if let Some(rest) = host.strip_prefix('[') {
        return rest.split(']').next().unwrap_or(rest);
    }
    match host.rsplit_once(':') {
        // One colon: name:port. More: a bare IPv6 address.
        Some((name, port)) if !name.contains(':') && port.bytes().all(|b| b.is_ascii_digit()) => name,
        _ => host,
    }
}

/// Names compare without case and without a trailing dot; addresses in
/// their canonical form.
fn normalise(name: &str) -> String {
    let n = name.trim_end_matches('.').to_ascii_lowercase();
    match n.parse::<IpAddr>() {
        Ok(ip) => ip.to_string(),
        Err(_) => n,
    }
}

/// Check one `--allowed-host` value: a DNS name or an IP address, no port,
/// no scheme.
pub fn check_name(name: &str) -> Result<String, String> {
    let expected = "expected a host name or an IP address, without scheme or port (e.g. rlflow.lab.example)";
    let bare = name.strip_prefix('[').and_then(|n| n.strip_suffix(']')).unwrap_or(name);
    if bare.parse::<IpAddr>().is_ok() {
        return Ok(normalise(bare));
    }
    let ok = !bare.is_empty()
        && bare.len() <= MAX_HOST_LEN
        && bare.trim_end_matches('.').split('.').all(|label| {
            !label.is_empty()
                && label.len() <= 63
                && label.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
                && !label.starts_with('-')
                && !label.ends_with('-')
        });
    if ok {
        Ok(normalise(bare))
    } else {
        Err(format!("invalid host {name:?}: {expected}"))
    }
}

/// The middleware: a request naming another host is answered 403 with the
/// names this server answers to. A request without a `Host` (HTTP/1.0) is
/// not from a browser and goes on.
pub async fn check(State(allowed): State<std::sync::Arc<AllowedHosts>>, req: Request, next: Next) -> Response {
    let host = req
        .headers()
        .get(header::HOST)
        .map(|h| h.to_str().unwrap_or("\u{fffd}").to_string())
        .or_else(|| req.uri().authority().map(|a| a.as_str().to_string()));
    match host {
        // The API's error shape, `{"error": message}`, built here: the
        // check sits below the handlers' `ApiError` (http.rs holds this).
        Some(h) if !allowed.allows(&h) => {
            let error = format!(
                "Host {h:?} is not a name of this server (it answers to: {}; start it with --allowed-host NAME to add one)",
                allowed.describe()
            );
            (StatusCode::FORBIDDEN, Json(serde_json::json!({ "error": error }))).into_response()
        }
        _ => next.run(req).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(addr: &str, extra: &[&str]) -> AllowedHosts {
        let extra: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        AllowedHosts::for_listen(addr.parse().unwrap(), &extra)
    }

    #[test]
    fn a_loopback_server_answers_to_loopback_names_only() {
        let h = at("127.0.0.1:7878", &[]);
        for ok in ["localhost", "localhost:7878", "LOCALHOST.", "127.0.0.1:7878", "[::1]:7878", "::1", "[::1]"] {
            assert!(h.allows(ok), "{ok}");
        }
        for bad in ["evil.example", "evil.example:7878", "127.0.0.2:7878", "localhost.evil.example", "", "[::2]:1"] {
            assert!(!h.allows(bad), "{bad}");
        }
        assert!(at("127.0.0.1:7878", &["lab.example"]).allows("LAB.example:80"));
    }

    #[test]
    fn a_server_on_every_address_answers_to_any_name_unless_told() {
        assert!(at("0.0.0.0:7878", &[]).allows("whatever.example:1"));
        let h = at("0.0.0.0:7878", &["rlflow.lab.example"]);
        assert!(h.allows("rlflow.lab.example:7878") && h.allows("localhost:7878"));
        assert!(!h.allows("10.0.0.5:7878"));
        let h = at("10.0.0.5:7878", &[]);
        assert!(h.allows("10.0.0.5:7878") && h.allows("127.0.0.1") && !h.allows("other.example"));
        assert!(at("[::]:7878", &[]).allows("x"));
    }

    #[test]
    fn names_are_checked_at_the_edge() {
        assert_eq!(check_name("Lab.Example.").unwrap(), "lab.example");
        assert_eq!(check_name("[::1]").unwrap(), "::1");
        assert_eq!(check_name("10.0.0.5").unwrap(), "10.0.0.5");
        for bad in ["", "http://x", "x:80", "a..b", "-a.b", "a b", &"a".repeat(64), "é.example"] {
            let e = check_name(bad).unwrap_err();
            assert!(e.contains("expected a host name"), "{bad}: {e}");
        }
    }
}
