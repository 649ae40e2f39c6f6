//! The bearer token that guards writes (REST) and every worker call (gRPC).

use std::io::Write;
use std::path::{Path, PathBuf};

use rand::Rng;

/// The server's secret.
#[derive(Clone)]
pub struct Token(String);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(…)")
    }
}

/// Shortest token accepted: 16 bytes (the created ones have 48 hex digits).
pub const MIN_TOKEN_BYTES: usize = 16;

/// Why the server has no token to start with.
#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    #[error("the token {source_name} is {len} bytes long; at least {MIN_TOKEN_BYTES} are needed (e.g. `openssl rand -hex 24`)")]
    TooShort { source_name: String, len: usize },
    #[error("cannot read or write the token file {path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
}

/// Where a token came from, for the startup log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TokenSource {
    Given,
    File(PathBuf),
    Created(PathBuf),
}

impl Token {
    pub fn new(secret: impl Into<String>) -> Self {
        let secret = secret.into();
        assert!(!secret.is_empty(), "a token must not be empty");
        Self(secret)
    }

    pub fn secret(&self) -> &str {
        &self.0
    }

    /// Whether an `Authorization` header value is exactly `Bearer TOKEN`
    /// (the scheme in any case, as HTTP defines it; one space, nothing
    /// around the token: a header that differs from it in any byte is refused).
    pub fn accepts_header(&self, header: Option<&str>) -> bool {
        let token = header.and_then(|h| h.get(..7).filter(|s| s.eq_ignore_ascii_case("bearer ")).map(|_| &h[7..]));
        match token {
            Some(given) => constant_time_eq(given.as_bytes(), self.0.as_bytes()),
            None => false,
        }
    }

    /// Whether a request's `Authorization` headers (each `None` when not
    /// text) are exactly one that carries this token: of two headers,
    /// neither is chosen.
    pub fn accepts_headers<'a>(&self, mut headers: impl Iterator<Item = Option<&'a str>>) -> bool {
        let first = headers.next();
        headers.next().is_none() && first.is_some_and(|h| self.accepts_header(h))
    }

    /// `given` if set, else the token in `data_dir/token`, created when
    /// missing. Tokens shorter than [`MIN_TOKEN_BYTES`] are refused; the file
    /// is made private (mode 0600) whatever mode it had.
    pub fn load_or_create(given: Option<String>, data_dir: &Path) -> Result<(Self, TokenSource), TokenError> {
        let check = |secret: &str, source_name: String| {
            if secret.len() < MIN_TOKEN_BYTES {
                return Err(TokenError::TooShort { source_name, len: secret.len() });
            }
            Ok(())
        };
        if let Some(t) = given.filter(|t| !t.trim().is_empty()) {
            check(t.trim(), "given (RLFLOW_TOKEN)".into())?;
            return Ok((Self::new(t.trim()), TokenSource::Given));
        }
        let path = data_dir.join("token");
        let io = |error| TokenError::Io { path: path.clone(), error };
        if let Ok(text) = std::fs::read_to_string(&path) {
            if !text.trim().is_empty() {
                check(text.trim(), format!("in {}", path.display()))?;
                make_private(&path).map_err(io)?;
                return Ok((Self::new(text.trim()), TokenSource::File(path)));
            }
        }
        let bytes: [u8; 24] = rand::rng().random();
        let secret: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        let mut options = std::fs::OpenOptions::new();
        options.write(true).create(true).truncate(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            options.mode(0o600);
        }
        let mut f = options.open(&path).map_err(io)?;
        // The mode above applies only to a file that did not exist.
        make_private(&path).map_err(io)?;
        writeln!(f, "{secret}").map_err(io)?;
        Ok((Self::new(secret), TokenSource::Created(path)))
    }
}

/// Owner read and write only.
fn make_private(path: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))?;
    }
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

/// Compare without leaking, through timing, how long a prefix matched.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_exact_bearer_token_is_accepted() {
        let t = Token::new("s3cret");
        assert!(t.accepts_header(Some("Bearer s3cret")));
        assert!(t.accepts_header(Some("bearer s3cret")), "the scheme is case-insensitive");
        assert!(t.accepts_headers([Some("Bearer s3cret")].into_iter()));
        // Two headers, even both right, or one right and one wrong: refused.
        assert!(!t.accepts_headers([Some("Bearer s3cret"), Some("Bearer s3cret")].into_iter()));
        assert!(!t.accepts_headers([Some("Bearer s3cret"), Some("Bearer wrong")].into_iter()));
        assert!(!t.accepts_headers([Some("Bearer wrong"), Some("Bearer s3cret")].into_iter()));
        assert!(!t.accepts_headers(std::iter::empty()));
        assert!(!t.accepts_headers([None].into_iter()));
        for h in [
            None,
            Some("s3cret"),
            Some("Bearer s3cre"),
            Some("Bearer s3cret2"),
            Some("Basic s3cret"),
            Some("Bearer  s3cret"),
            Some("Bearer s3cret "),
            Some(" Bearer s3cret"),
        ] {
            assert!(!t.accepts_header(h), "{h:?}");
        }
    }

    #[test]
    fn a_created_token_is_kept_in_the_data_dir() {
        let dir = tempfile::tempdir().unwrap();
        let (t, src) = Token::load_or_create(None, dir.path()).unwrap();
        assert_eq!(src, TokenSource::Created(dir.path().join("token")));
        let (again, src) = Token::load_or_create(None, dir.path()).unwrap();
        assert_eq!((again.secret(), src), (t.secret(), TokenSource::File(dir.path().join("token"))));
        let (given, _) = Token::load_or_create(Some("abcdefghijklmnop".into()), dir.path()).unwrap();
        assert_eq!(given.secret(), "abcdefghijklmnop");
    }

    #[test]
    fn short_tokens_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let e = Token::load_or_create(Some("x".into()), dir.path()).unwrap_err().to_string();
        assert!(e.contains("1 bytes") && e.contains("at least 16"), "{e}");
        std::fs::write(dir.path().join("token"), "short\n").unwrap();
        let e = Token::load_or_create(None, dir.path()).unwrap_err().to_string();
        assert!(e.contains("5 bytes") && e.contains("token"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn the_token_file_is_private_whatever_existed() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("token");
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        // An empty file left world-readable: the secret written into it is not.
        std::fs::write(&path, "").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let (t, src) = Token::load_or_create(None, dir.path()).unwrap();
        assert_eq!((src, mode(&path)), (TokenSource::Created(path.clone()), 0o600));
        // An existing token with a loose mode is made private as it is read.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o664)).unwrap();
        let (again, _) = Token::load_or_create(None, dir.path()).unwrap();
        assert_eq!((again.secret(), mode(&path)), (t.secret(), 0o600));
    }
}
