//! TLS for the service, in one place: the server's certificate chain and
//! key ([`server_config`]), what its clients trust ([`client_config`]: a CA
//! file, else the system's roots), and the scheme rule every client follows
//! ([`Scheme::of`]: `https://` means TLS and only TLS, so a client never
//! falls back to clear text).
//!
//! One crypto provider, aws-lc-rs, is named here for the whole process:
//! rustls then needs no process-wide default, and the server and its
//! clients cannot disagree on one.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};

/// The first byte of every TLS connection (a handshake record). A server
/// with TLS answers a connection that starts otherwise with a clear-text
/// error instead of a failed handshake.
pub const HANDSHAKE_RECORD: u8 = 0x16;

/// Why TLS could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("cannot read {what} {}: {error}", .path.display())]
    Read { what: &'static str, path: PathBuf, error: String },
    #[error("{} holds no PEM certificate (expected `-----BEGIN CERTIFICATE-----` blocks)", .0.display())]
    NoCertificate(PathBuf),
    #[error("the certificate and key do not make a TLS identity: {0}")]
    Identity(String),
    #[error("no trusted roots: the system's store is empty or unreadable ({0}); pass a CA file (--ca-file or RLFLOW_CA_FILE)")]
    NoRoots(String),
    #[error("{0}")]
    Rustls(#[from] rustls::Error),
}

fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::aws_lc_rs::default_provider())
}

/// Every certificate in a PEM file, in order (a chain: leaf first).
pub fn read_certificates(what: &'static str, path: &Path) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let read = |error: String| TlsError::Read { what, path: path.to_path_buf(), error };
    let text = std::fs::read(path).map_err(|e| read(e.to_string()))?;
    let certs =
        CertificateDer::pem_slice_iter(&text).collect::<Result<Vec<_>, _>>().map_err(|e| read(e.to_string()))?;
    if certs.is_empty() {
        return Err(TlsError::NoCertificate(path.to_path_buf()));
    }
    Ok(certs)
}

/// The server's TLS configuration from a PEM certificate chain (leaf first)
/// and its PEM private key (PKCS#8, PKCS#1 or SEC1). ALPN offers HTTP/2
/// (gRPC workers) and HTTP/1.1 (REST clients, browsers).
pub fn server_config(cert: &Path, key: &Path) -> Result<Arc<rustls::ServerConfig>, TlsError> {
    let chain = read_certificates("the TLS certificate", cert)?;
    let key = PrivateKeyDer::from_pem_file(key).map_err(|e| TlsError::Read {
        what: "the TLS key",
        path: key.to_path_buf(),
        error: e.to_string(),
    })?;
    let mut cfg = rustls::ServerConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .map_err(|e| TlsError::Identity(e.to_string()))?;
    cfg.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
    Ok(Arc::new(cfg))
}

/// The roots a client trusts: the certificates of `ca_file` alone when
/// given (a private CA), else the system's store.
pub fn roots(ca_file: Option<&Path>) -> Result<rustls::RootCertStore, TlsError> {
    let mut roots = rustls::RootCertStore::empty();
    match ca_file {
        Some(path) => {
            for cert in read_certificates("the CA file", path)? {
                roots.add(cert).map_err(|e| TlsError::Read {
                    what: "the CA file",
                    path: path.to_path_buf(),
                    error: e.to_string(),
                })?;
            }
        }
        None => {
            let found = rustls_native_certs::load_native_certs();
            let (added, _) = roots.add_parsable_certificates(found.certs);
            if added == 0 {
                let why = found.errors.first().map(|e| e.to_string()).unwrap_or_else(|| "none found".into());
                return Err(TlsError::NoRoots(why));
            }
        }
    }
    Ok(roots)
}

/// A client's TLS configuration over [`roots`], offering `alpn` (empty:
/// none).
pub fn client_config(ca_file: Option<&Path>, alpn: &[&[u8]]) -> Result<rustls::ClientConfig, TlsError> {
    let mut cfg = rustls::ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()?
        .with_root_certificates(roots(ca_file)?)
        .with_no_client_auth();
    cfg.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
    Ok(cfg)
}

/// How a client reaches a server: its URL's scheme, nothing else.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheme {
    Http,
    Https,
}

impl Scheme {
    /// The scheme of `url`; anything but `http://` and `https://` is
    /// refused with what is allowed.
    pub fn of(url: &str) -> Result<Scheme, String> {
        let lower = url.get(..8).unwrap_or(url).to_ascii_lowercase();
        if lower.starts_with("https://") {
            Ok(Scheme::Https)
        } else if lower.starts_with("http://") {
            Ok(Scheme::Http)
        } else {
            Err(format!(
                "invalid server URL {url:?} (expected http://HOST:PORT, or https://HOST:PORT for a server with TLS)"
            ))
        }
    }
}

/// What a connection error most likely means when its own words do not
/// say it, for a client of `scheme`: TLS met clear text, or a certificate
/// no trusted CA signed. `error` is the error with its sources.
pub fn hint(scheme: Scheme, error: &str) -> Option<&'static str> {
    let e = error.to_ascii_lowercase();
    match scheme {
        Scheme::Https if e.contains("invalidcontenttype") || e.contains("corrupt message") => {
            Some("the server answered in clear text, not TLS: use http:// for a server started without --tls-cert")
        }
        Scheme::Https if e.contains("certificate") || e.contains("unknownissuer") => Some(
            "the server's certificate is not signed by a CA this client trusts: pass that CA with --ca-file FILE (or RLFLOW_CA_FILE)",
        ),
        Scheme::Http if e.contains("speaks tls") || e.contains("http2 error") || e.contains("frame") => {
            Some("if the server was started with --tls-cert, use https://")
        }
        _ => None,
    }
}

/// `error` and its sources on one line (`a: b: c`), with its [`hint`].
pub fn describe(scheme: Scheme, error: &(dyn std::error::Error + 'static)) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(s) = source {
        let more = s.to_string();
        if !text.contains(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        source = s.source();
    }
    match hint(scheme, &text) {
        Some(h) => format!("{text} ({h})"),
        None => text,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scheme_is_read_and_nothing_else_is_taken() {
        assert_eq!(Scheme::of("https://h:1"), Ok(Scheme::Https));
        assert_eq!(Scheme::of("HTTPS://h:1"), Ok(Scheme::Https));
        assert_eq!(Scheme::of("http://127.0.0.1:7878"), Ok(Scheme::Http));
        for bad in ["ftp://h", "h:7878", "", "httpx://h", "http:/h"] {
            let e = Scheme::of(bad).unwrap_err();
            assert!(e.contains("expected http://"), "{bad}: {e}");
        }
    }

    #[test]
    fn the_usual_tls_mistakes_get_a_hint() {
        let plain = "received corrupt message of type InvalidContentType";
        assert!(hint(Scheme::Https, plain).unwrap().contains("use http://"));
        let untrusted = "invalid peer certificate: UnknownIssuer";
        assert!(hint(Scheme::Https, untrusted).unwrap().contains("--ca-file"));
        assert!(hint(Scheme::Http, "h2 protocol error: http2 error").unwrap().contains("use https://"));
        assert_eq!(hint(Scheme::Http, "Connection refused (os error 111)"), None);
        assert_eq!(hint(Scheme::Https, "Connection refused (os error 111)"), None);
    }

    #[test]
    fn bad_files_are_named_in_the_error() {
        let dir = std::env::temp_dir().join(format!("rlflow-tls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("missing.pem");
        let e = roots(Some(&missing)).unwrap_err().to_string();
        assert!(e.contains("the CA file") && e.contains("missing.pem"), "{e}");
        let empty = dir.join("empty.pem");
        std::fs::write(&empty, "not a certificate\n").unwrap();
        let e = roots(Some(&empty)).unwrap_err().to_string();
        assert!(e.contains("no PEM certificate"), "{e}");
        let e = server_config(&empty, &missing).unwrap_err().to_string();
        assert!(e.contains("no PEM certificate"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
