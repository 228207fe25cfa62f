//! Bearer-token authentication of the API (`--auth-token-file`).
//!
//! An interceptor in front of `uav_env.v1.UavEnv` and reflection checks the
//! `authorization: Bearer <token>` metadata of every call; a call without it, or with a token not
//! in the file, gets UNAUTHENTICATED before any handler runs. Health is not behind it, so load
//! balancers and Kubernetes' gRPC probes (which cannot send metadata) keep working.
//!
//! The file holds one accepted token per line (blank lines and `#` comments ignored), so a token
//! can be rotated by adding the new one, moving clients over, then removing the old one.

use std::path::Path;
use std::sync::Arc;

use tonic::service::Interceptor;
use tonic::{Request, Status};

/// Why the token file was refused.
#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    /// The file could not be read.
    #[error("cannot read the auth token file `{path}`")]
    Read {
        /// Its path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file holds no token.
    #[error("the auth token file holds no token (one token per line; `#` starts a comment)")]
    Empty,
    /// A token contains characters an HTTP/2 header value cannot carry, or whitespace.
    #[error("token on line {line} of the auth token file is not printable ASCII without spaces")]
    BadToken {
        /// 1-based line number.
        line: usize,
    },
}

/// The accepted bearer tokens.
#[derive(Clone, PartialEq, Eq)]
pub struct AuthTokens(Arc<[String]>);

impl std::fmt::Debug for AuthTokens {
    // Never print the tokens.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AuthTokens(<{} redacted>)", self.0.len())
    }
}

impl AuthTokens {
    /// Parses the token file's text: one token per line, blank lines and `#` comments ignored.
    ///
    /// # Errors
    /// [`AuthError::Empty`] or [`AuthError::BadToken`].
    pub fn parse(text: &str) -> Result<Self, AuthError> {
        let mut tokens = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let token = line.trim();
            if token.is_empty() || token.starts_with('#') {
                continue;
            }
            if !token.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(AuthError::BadToken { line: i + 1 });
            }
            tokens.push(token.to_owned());
        }
        if tokens.is_empty() {
            return Err(AuthError::Empty);
        }
        Ok(Self(tokens.into()))
    }

    /// Reads and parses the token file.
    ///
    /// # Errors
    /// [`AuthError::Read`] and those of [`AuthTokens::parse`].
    pub fn from_file(path: &Path) -> Result<Self, AuthError> {
        let text = std::fs::read_to_string(path).map_err(|source| AuthError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text)
    }

    /// Whether `presented` is one of the tokens. Every token is compared in full whatever the
    /// outcome, so the time taken does not tell how much of a guess was right.
    #[must_use]
    pub fn accepts(&self, presented: &[u8]) -> bool {
        self.0.iter().fold(false, |found, token| {
            found | constant_time_eq(token.as_bytes(), presented)
        })
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The tonic interceptor: lets every call through when no tokens are configured, otherwise only
/// calls carrying `authorization: Bearer <one of the tokens>`.
#[derive(Debug, Clone, Default)]
pub struct AuthInterceptor {
    tokens: Option<AuthTokens>,
}

impl AuthInterceptor {
    /// An interceptor accepting `tokens`, or everything for `None`.
    #[must_use]
    pub fn new(tokens: Option<AuthTokens>) -> Self {
        Self { tokens }
    }
}

impl Interceptor for AuthInterceptor {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(tokens) = &self.tokens else {
            return Ok(request);
        };
        let Some(value) = request.metadata().get("authorization") else {
            return Err(Status::unauthenticated(
                "this server requires `authorization: Bearer <token>` metadata",
            ));
        };
        let value = value.as_bytes();
        // The scheme is case-insensitive (RFC 7235); the token is compared exactly.
        let token = match value.get(..7) {
            Some(scheme) if scheme.eq_ignore_ascii_case(b"bearer ") => &value[7..],
            _ => {
                return Err(Status::unauthenticated(
                    "the authorization metadata must be `Bearer <token>`",
                ));
            }
        };
        if tokens.accepts(token.trim_ascii()) {
            Ok(request)
        } else {
            Err(Status::unauthenticated("invalid bearer token"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn call(i: &mut AuthInterceptor, header: Option<&str>) -> Result<(), tonic::Code> {
        let mut r = Request::new(());
        if let Some(h) = header {
            r.metadata_mut()
                .insert("authorization", h.parse().expect("ascii"));
        }
        i.call(r).map(|_| ()).map_err(|s| s.code())
    }

    #[test]
    fn parses_tokens_skipping_blanks_and_comments() {
        let t = AuthTokens::parse("# rotated 2024-05\n\n  alpha  \nbeta\n").expect("tokens");
        assert!(t.accepts(b"alpha") && t.accepts(b"beta"));
        assert!(!t.accepts(b"alph") && !t.accepts(b"") && !t.accepts(b"# rotated"));
        assert!(matches!(
            AuthTokens::parse("\n# none\n"),
            Err(AuthError::Empty)
        ));
        assert!(matches!(
            AuthTokens::parse("ok\nwith space\n"),
            Err(AuthError::BadToken { line: 2 })
        ));
        assert_eq!(format!("{t:?}"), "AuthTokens(<2 redacted>)");
    }

    #[test]
    fn interceptor_checks_the_bearer_token() {
        let mut open = AuthInterceptor::new(None);
        assert_eq!(call(&mut open, None), Ok(()));
        let mut closed = AuthInterceptor::new(Some(AuthTokens::parse("s3cret").expect("token")));
        assert_eq!(call(&mut closed, Some("Bearer s3cret")), Ok(()));
        assert_eq!(call(&mut closed, Some("bearer s3cret")), Ok(()));
        let denied = Err(tonic::Code::Unauthenticated);
        assert_eq!(call(&mut closed, None), denied);
        assert_eq!(call(&mut closed, Some("Bearer s3cre")), denied);
        assert_eq!(call(&mut closed, Some("Bearer s3crett")), denied);
        assert_eq!(call(&mut closed, Some("Basic s3cret")), denied);
        assert_eq!(call(&mut closed, Some("s3cret")), denied);
    }
}
