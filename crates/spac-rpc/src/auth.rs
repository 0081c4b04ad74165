//! Bearer tokens: where they come from ([`AuthConfig`], [`Tokens`]), how servers check them
//! ([`AuthLayer`]) and how clients send them ([`BearerToken`]).
//!
//! Two tokens, both optional: the *worker* token lets rollout workers (and read-only clients)
//! play, and the *admin* token additionally allows the league's writes (registering runs,
//! publishing policies, reporting ratings: the calls that decide which policy plays). A server
//! with neither token configured checks nothing (loopback and single-machine runs); a server with
//! any token configured refuses every call without a valid one, except the gRPC health service.
//!
//! Token values never come from the TOML config (it is logged): each is read from a file named
//! in the config (`net.auth.worker_token_file`, `net.auth.admin_token_file`, first line, trimmed)
//! or, when no file is named, from the environment ([`WORKER_TOKEN_ENV`], [`ADMIN_TOKEN_ENV`]).
//! Token values are never logged either.

use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};

use subtle::ConstantTimeEq;
use tonic::codegen::http;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::transport::server::{TcpConnectInfo, TlsConnectInfo};

use crate::error::RpcError;

/// Environment variable holding the worker token (when `worker_token_file` is not set).
pub const WORKER_TOKEN_ENV: &str = "SPAC_WORKER_TOKEN";
/// Environment variable holding the admin token (when `admin_token_file` is not set).
pub const ADMIN_TOKEN_ENV: &str = "SPAC_ADMIN_TOKEN";

/// Path prefix of the gRPC health service, which never needs a token.
const HEALTH_PREFIX: &str = "/grpc.health.v1.Health/";

/// Where the bearer tokens come from. Servers check calls against both; clients send the admin
/// token when they have one, otherwise the worker token.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// File holding the worker token (default: the `SPAC_WORKER_TOKEN` environment variable).
    pub worker_token_file: Option<PathBuf>,
    /// File holding the admin token (default: the `SPAC_ADMIN_TOKEN` environment variable).
    pub admin_token_file: Option<PathBuf>,
    /// Clients: send no token at all, whatever the files and environment hold (a `league://`
    /// reference to a host named on the command line gets no token unless asked for).
    #[serde(skip)]
    pub send_none: bool,
}

/// A token value; `Debug` never shows it.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    /// Wraps a token value (checked: non-empty, printable ASCII without spaces).
    pub fn new(value: impl Into<String>) -> Result<Secret, RpcError> {
        let value = value.into();
        if value.is_empty() || !value.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(RpcError::Auth(
                "a token must be non-empty printable ASCII without spaces".into(),
            ));
        }
        Ok(Secret(value))
    }

    fn as_bytes(&self) -> &[u8] {
        self.0.as_bytes()
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Secret(..)")
    }
}

/// The resolved tokens.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Tokens {
    /// Accepted on worker calls.
    pub worker: Option<Secret>,
    /// Accepted on every call; needed on admin calls.
    pub admin: Option<Secret>,
}

impl Tokens {
    /// Whether a server with these tokens checks calls at all.
    pub fn enabled(&self) -> bool {
        self.worker.is_some() || self.admin.is_some()
    }

    /// The token a client sends: the admin token if it has one, else the worker token.
    pub fn client_token(&self) -> Option<&Secret> {
        self.admin.as_ref().or(self.worker.as_ref())
    }
}

fn read_token(file: Option<&Path>, env: &str) -> Result<Option<Secret>, RpcError> {
    if let Some(path) = file {
        let text = std::fs::read_to_string(path).map_err(|e| {
            RpcError::Auth(format!("cannot read token file {}: {e}", path.display()))
        })?;
        let first = text.lines().next().unwrap_or("").trim();
        return Secret::new(first)
            .map(Some)
            .map_err(|e| RpcError::Auth(format!("token file {}: {e}", path.display())));
    }
    match std::env::var(env) {
        Ok(v) if v.trim().is_empty() => Ok(None),
        Ok(v) => Secret::new(v.trim())
            .map(Some)
            .map_err(|e| RpcError::Auth(format!("{env}: {e}"))),
        Err(std::env::VarError::NotPresent) => Ok(None),
        Err(std::env::VarError::NotUnicode(_)) => {
            Err(RpcError::Auth(format!("{env} is not valid UTF-8")))
        }
    }
}

impl AuthConfig {
    /// Reads the tokens: each from its file if one is named, otherwise from its environment
    /// variable (unset or empty: no token). A named file that is missing or empty is an error,
    /// never a silently open server.
    pub fn tokens(&self) -> Result<Tokens, RpcError> {
        if self.send_none {
            return Ok(Tokens::default());
        }
        Ok(Tokens {
            worker: read_token(self.worker_token_file.as_deref(), WORKER_TOKEN_ENV)?,
            admin: read_token(self.admin_token_file.as_deref(), ADMIN_TOKEN_ENV)?,
        })
    }
}

/// Calls a server refused for want of a valid token, by reason.
#[derive(Debug, Default)]
pub struct Refusals {
    /// No token or an unknown one (`UNAUTHENTICATED`).
    pub unauthenticated: AtomicU64,
    /// The worker token on an admin call (`PERMISSION_DENIED`).
    pub permission_denied: AtomicU64,
}

impl Refusals {
    /// Both counts together.
    pub fn total(&self) -> u64 {
        self.unauthenticated.load(Ordering::Relaxed)
            + self.permission_denied.load(Ordering::Relaxed)
    }
}

/// What a server requires of each call.
#[derive(Debug, Clone, Default)]
pub struct Access {
    /// Full method paths (`/spac.v1.League/PublishPolicy`) that need the admin token; every
    /// other method accepts the worker token too.
    pub admin_methods: &'static [&'static str],
    /// Where refusals are counted (the role may export them).
    pub refusals: Arc<Refusals>,
}

impl Access {
    /// Only `admin_methods` need the admin token; refusals counted in a fresh counter.
    pub fn with_admin_methods(admin_methods: &'static [&'static str]) -> Access {
        Access {
            admin_methods,
            refusals: Arc::default(),
        }
    }
}

#[derive(Debug)]
struct Check {
    tokens: Tokens,
    access: Access,
}

impl Check {
    /// `Ok` or the refusal of a call to `path` with these headers.
    fn check(&self, path: &str, headers: &http::HeaderMap) -> Result<(), tonic::Status> {
        if !self.tokens.enabled() || path.starts_with(HEALTH_PREFIX) {
            return Ok(());
        }
        let presented = headers
            .get(http::header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| {
                v.strip_prefix("Bearer ")
                    .or_else(|| v.strip_prefix("bearer "))
            })
            .map(str::trim);
        let Some(presented) = presented else {
            self.access
                .refusals
                .unauthenticated
                .fetch_add(1, Ordering::Relaxed);
            return Err(tonic::Status::unauthenticated(
                "missing bearer token (authorization: Bearer <token>)",
            ));
        };
        // Both comparisons always run, each in constant time for equal lengths.
        let matches = |t: &Option<Secret>| match t {
            Some(t) => t.as_bytes().ct_eq(presented.as_bytes()).into(),
            None => false,
        };
        let (is_admin, is_worker) = (matches(&self.tokens.admin), matches(&self.tokens.worker));
        if !is_admin && !is_worker {
            self.access
                .refusals
                .unauthenticated
                .fetch_add(1, Ordering::Relaxed);
            return Err(tonic::Status::unauthenticated("invalid bearer token"));
        }
        if !is_admin && self.access.admin_methods.contains(&path) {
            self.access
                .refusals
                .permission_denied
                .fetch_add(1, Ordering::Relaxed);
            return Err(tonic::Status::permission_denied(format!(
                "{path} needs the admin token"
            )));
        }
        Ok(())
    }
}

/// The tower layer servers install (`Server::layer`): checks each call's bearer token against
/// the server's [`Tokens`] and [`Access`] before routing it (an interceptor alone cannot see
/// the method). A refused call is answered `UNAUTHENTICATED` (no or an unknown token) or
/// `PERMISSION_DENIED` (the worker token on an admin method), counted and logged with the peer
/// address; the health service is always open.
#[derive(Debug, Clone)]
pub struct AuthLayer {
    check: Arc<Check>,
}

impl AuthLayer {
    /// A layer checking against `tokens` (none configured: lets everything through).
    pub fn new(tokens: Tokens, access: Access) -> AuthLayer {
        AuthLayer {
            check: Arc::new(Check { tokens, access }),
        }
    }
}

impl<S> tower_layer::Layer<S> for AuthLayer {
    type Service = AuthService<S>;

    fn layer(&self, inner: S) -> AuthService<S> {
        AuthService {
            inner,
            check: self.check.clone(),
        }
    }
}

/// The service [`AuthLayer`] wraps around a server's routes.
#[derive(Debug, Clone)]
pub struct AuthService<S> {
    inner: S,
    check: Arc<Check>,
}

type BoxFuture<T, E> = Pin<Box<dyn std::future::Future<Output = Result<T, E>> + Send>>;

fn peer<B>(req: &http::Request<B>) -> Option<std::net::SocketAddr> {
    let ext = req.extensions();
    ext.get::<TcpConnectInfo>()
        .and_then(|i| i.remote_addr())
        .or_else(|| {
            ext.get::<TlsConnectInfo<TcpConnectInfo>>()
                .and_then(|i| i.get_ref().remote_addr())
        })
}

impl<S, B> tower_service::Service<http::Request<B>> for AuthService<S>
where
    S: tower_service::Service<http::Request<B>, Response = http::Response<tonic::body::Body>>,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
{
    type Response = http::Response<tonic::body::Body>;
    type Error = S::Error;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        match self.check.check(req.uri().path(), req.headers()) {
            Ok(()) => Box::pin(self.inner.call(req)),
            Err(status) => {
                let peer = peer(&req).map(|a| a.to_string()).unwrap_or_default();
                tracing::warn!(
                    %peer,
                    method = req.uri().path(),
                    code = ?status.code(),
                    reason = status.message(),
                    "refused a call"
                );
                let response = status.into_http();
                Box::pin(std::future::ready(Ok(response)))
            }
        }
    }
}

/// The client side: a tonic interceptor adding `authorization: Bearer <token>` to every call
/// (nothing when there is no token).
#[derive(Clone, Default)]
pub struct BearerToken {
    header: Option<MetadataValue<Ascii>>,
}

impl std::fmt::Debug for BearerToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BearerToken")
            .field("set", &self.header.is_some())
            .finish()
    }
}

impl BearerToken {
    /// Sends `token` (none: sends nothing).
    pub fn new(token: Option<&Secret>) -> Result<BearerToken, RpcError> {
        let header = match token {
            Some(t) => {
                let mut v: MetadataValue<Ascii> = format!("Bearer {}", t.0)
                    .parse()
                    .map_err(|_| RpcError::Auth("the token is not a valid header value".into()))?;
                v.set_sensitive(true);
                Some(v)
            }
            None => None,
        };
        Ok(BearerToken { header })
    }
}

impl tonic::service::Interceptor for BearerToken {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(h) = &self.header {
            req.metadata_mut().insert("authorization", h.clone());
        }
        Ok(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check() -> Check {
        Check {
            tokens: Tokens {
                worker: Some(Secret::new("w0rker").unwrap()),
                admin: Some(Secret::new("adm1n").unwrap()),
            },
            access: Access::with_admin_methods(&["/spac.v1.League/PublishPolicy"]),
        }
    }

    fn headers(v: Option<&str>) -> http::HeaderMap {
        let mut h = http::HeaderMap::new();
        if let Some(v) = v {
            h.insert(http::header::AUTHORIZATION, v.parse().unwrap());
        }
        h
    }

    #[test]
    fn tokens_are_classified() {
        use tonic::Code;
        let c = check();
        let code = |path: &str, h: Option<&str>| c.check(path, &headers(h)).err().map(|s| s.code());
        let admin = "/spac.v1.League/PublishPolicy";
        let worker = "/spac.v1.League/ReportResult";
        assert_eq!(code(worker, None), Some(Code::Unauthenticated));
        assert_eq!(
            code(worker, Some("Bearer nope")),
            Some(Code::Unauthenticated)
        );
        assert_eq!(code(worker, Some("w0rker")), Some(Code::Unauthenticated));
        assert_eq!(code(worker, Some("Bearer w0rker")), None);
        assert_eq!(code(worker, Some("Bearer adm1n")), None);
        assert_eq!(
            code(admin, Some("Bearer w0rker")),
            Some(Code::PermissionDenied)
        );
        assert_eq!(code(admin, Some("Bearer adm1n")), None);
        assert_eq!(code("/grpc.health.v1.Health/Check", None), None);
        assert_eq!(
            code("/grpc.reflection.v1.ServerReflection/X", None),
            Some(Code::Unauthenticated)
        );
        assert_eq!(c.access.refusals.unauthenticated.load(Ordering::Relaxed), 4);
        assert_eq!(
            c.access.refusals.permission_denied.load(Ordering::Relaxed),
            1
        );
        assert_eq!(c.access.refusals.total(), 5);
    }

    #[test]
    fn no_tokens_no_checks_and_secrets_stay_hidden() {
        let open = Check {
            tokens: Tokens::default(),
            access: Access::default(),
        };
        assert!(
            open.check("/spac.v1.League/RegisterRun", &headers(None))
                .is_ok()
        );
        let s = Secret::new("hunter2").unwrap();
        assert!(!format!("{s:?}").contains("hunter2"));
        assert!(Secret::new("").is_err() && Secret::new("a b").is_err());
        let t = Tokens {
            worker: Some(Secret::new("w").unwrap()),
            admin: None,
        };
        assert_eq!(t.client_token(), Some(&Secret::new("w").unwrap()));
    }

    #[test]
    fn token_files_are_read_and_must_not_be_empty() {
        let dir = std::env::temp_dir().join(format!("spac-rpc-auth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good");
        std::fs::write(&good, "  s3cret \nignored\n").unwrap();
        let empty = dir.join("empty");
        std::fs::write(&empty, "\n").unwrap();
        let cfg = AuthConfig {
            worker_token_file: Some(good),
            admin_token_file: None,
            send_none: false,
        };
        let t = cfg.tokens().unwrap();
        assert_eq!(t.worker, Some(Secret::new("s3cret").unwrap()));
        // A client told to send none sends none, whatever the files say.
        let none = AuthConfig {
            send_none: true,
            ..cfg.clone()
        };
        assert!(none.tokens().unwrap().client_token().is_none());
        let cfg = AuthConfig {
            worker_token_file: Some(empty),
            admin_token_file: Some(dir.join("missing")),
            send_none: false,
        };
        assert!(cfg.tokens().is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
