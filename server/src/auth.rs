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

    /// Whether an `Authorization` header value carries this token.
    pub fn accepts_header(&self, header: Option<&str>) -> bool {
        match header.and_then(|h| h.strip_prefix("Bearer ")) {
            Some(given) => constant_time_eq(given.trim().as_bytes(), self.0.as_bytes()),
            None => false,
        }
    }

    /// `given` if set, else the token in `data_dir/token`, created (mode 0600)
    /// when missing.
    pub fn load_or_create(given: Option<String>, data_dir: &Path) -> std::io::Result<(Self, TokenSource)> {
        if let Some(t) = given.filter(|t| !t.trim().is_empty()) {
            return Ok((Self::new(t.trim()), TokenSource::Given));
        }
        let path = data_dir.join("token");
        if let Ok(text) = std::fs::read_to_string(&path) {
            if !text.trim().is_empty() {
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
        let mut f = options.open(&path)?;
        writeln!(f, "{secret}")?;
        Ok((Self::new(secret), TokenSource::Created(path)))
    }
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
        for h in [None, Some("s3cret"), Some("Bearer s3cre"), Some("Bearer s3cret2"), Some("Basic s3cret")] {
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
        let (given, _) = Token::load_or_create(Some("abc".into()), dir.path()).unwrap();
        assert_eq!(given.secret(), "abc");
    }
}
