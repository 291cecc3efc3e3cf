//! Who may call what, and over what: bearer tokens checked by a tonic interceptor, TLS with
//! rustls from PEM files, and the server's limits.
//!
//! Two tokens. The **write** token lets a caller change or consume the memory (push and
//! insert chunks, sample, take recent transitions, re-plan) and read everything; the **read**
//! token only reads (stats, trajectories, top-k, nearest, the learner's parameters). A call
//! without a token, or with one the server does not know, gets `UNAUTHENTICATED`; a read
//! token on a write gets `PERMISSION_DENIED`. Health and reflection stay open, for probes and
//! for discovering the API. A server with no token configured lets everyone do everything.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::service::Interceptor;
use tonic::transport::{
    Certificate, Channel, ClientTlsConfig, Endpoint, Identity, ServerTlsConfig,
};
use tonic::{Request, Status};

/// What a caller's token allows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    /// Queries only.
    Read,
    /// Everything.
    Write,
}

/// Byte-wise comparison whose time does not depend on where the strings differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The server side's interceptor: finds the caller's [`Role`] from `authorization: Bearer
/// <token>` and puts it in the request's extensions for [`require`].
#[derive(Clone, Debug, Default)]
pub struct Gate {
    write: Option<Arc<str>>,
    read: Option<Arc<str>>,
}

impl Gate {
    /// A gate for these tokens (None: no write token, so no authentication at all).
    pub fn new(write: Option<String>, read: Option<String>) -> Self {
        Self {
            write: write.map(Into::into),
            read: read.map(Into::into),
        }
    }

    /// Whether any token is required.
    pub fn enabled(&self) -> bool {
        self.write.is_some()
    }

    /// The role of a presented `authorization` header value.
    pub fn role_of(&self, header: Option<&str>) -> Result<Role, Status> {
        let Some(write) = &self.write else {
            return Ok(Role::Write);
        };
        let Some(header) = header else {
            return Err(Status::unauthenticated(
                "missing `authorization: Bearer <token>` metadata",
            ));
        };
        // The scheme's name is case-insensitive (RFC 7235 section 2.1), the token is not.
        let token = header
            .split_once(' ')
            .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
            .map(|(_, token)| token.trim())
            .ok_or_else(|| Status::unauthenticated("authorization must be `Bearer <token>`"))?;
        if same(token.as_bytes(), write.as_bytes()) {
            Ok(Role::Write)
        } else if self
            .read
            .as_ref()
            .is_some_and(|r| same(token.as_bytes(), r.as_bytes()))
        {
            Ok(Role::Read)
        } else {
            Err(Status::unauthenticated("unknown token"))
        }
    }
}

impl Interceptor for Gate {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        let header = request
            .metadata()
            .get("authorization")
            .map(|v| {
                v.to_str()
                    .map_err(|_| Status::unauthenticated("authorization is not ASCII"))
            })
            .transpose()?;
        let role = self.role_of(header)?;
        request.extensions_mut().insert(role);
        Ok(request)
    }
}

/// Checks that the caller of `request` (as the [`Gate`] found) may act as `needed`. A request
/// that did not pass a gate (in-process tests) counts as a writer.
pub fn require<T>(request: &Request<T>, needed: Role) -> Result<(), Status> {
    match request.extensions().get::<Role>() {
        Some(&role) if role < needed => Err(Status::permission_denied(
            "the read token cannot change the memory: this call needs the write token",
        )),
        _ => Ok(()),
    }
}

/// The client side's interceptor: adds the token, if any.
#[derive(Clone, Debug, Default)]
pub struct Bearer {
    header: Option<MetadataValue<Ascii>>,
}

impl Interceptor for Bearer {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(h) = &self.header {
            request.metadata_mut().insert("authorization", h.clone());
        }
        Ok(request)
    }
}

/// A channel that presents a token on every call.
pub type AuthChannel = InterceptedService<Channel, Bearer>;

/// How a client reaches a server: its token and, for TLS, the CA that signed the server's
/// certificate.
#[derive(Clone, Debug, Default)]
pub struct ClientSecurity {
    /// Token to present (None: none).
    pub token: Option<String>,
    /// PEM file of the CA to trust; set, the connection uses TLS.
    pub tls_ca: Option<PathBuf>,
    /// Name the server's certificate must carry (default: the address's host).
    pub tls_domain: Option<String>,
}

/// Errors of setting up a secure connection or server.
#[derive(Debug, thiserror::Error)]
pub enum SecurityError {
    /// A file could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A token that cannot travel in a header, or is empty.
    #[error("the token in {0} is empty or holds characters a header cannot carry")]
    BadToken(String),
    /// The transport refused the settings or the connection failed.
    #[error(transparent)]
    Transport(#[from] tonic::transport::Error),
    /// The address is not a URI.
    #[error("bad address `{0}` (expected host:port, http://host:port or https://host:port)")]
    BadAddress(String),
}

/// The URI of a server address given as `host:port` (plain, or TLS when `tls` is set),
/// `http://host:port` or `https://host:port` (TLS). A plain `http://` address becomes
/// `https://` when `tls` is set; any other scheme is refused.
pub fn server_uri(addr: &str, tls: bool) -> Result<String, SecurityError> {
    let addr = addr.trim();
    let (scheme, rest) = match addr.split_once("://") {
        Some((scheme, rest)) => (scheme.to_ascii_lowercase(), rest),
        None => (String::new(), addr),
    };
    let secure = match scheme.as_str() {
        "" => tls,
        "http" => tls,
        "https" => true,
        _ => return Err(SecurityError::BadAddress(addr.to_string())),
    };
    let rest = rest.trim_end_matches('/');
    if rest.is_empty() || rest.contains('/') {
        return Err(SecurityError::BadAddress(addr.to_string()));
    }
    Ok(format!(
        "{}://{rest}",
        if secure { "https" } else { "http" }
    ))
}

/// Reads a token file (surrounding whitespace dropped).
pub fn read_token(path: &Path) -> Result<String, SecurityError> {
    let t = std::fs::read_to_string(path).map_err(|source| SecurityError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let t = t.trim().to_string();
    if t.is_empty() || MetadataValue::<Ascii>::try_from(format!("Bearer {t}")).is_err() {
        return Err(SecurityError::BadToken(path.display().to_string()));
    }
    Ok(t)
}

fn read(path: &Path) -> Result<Vec<u8>, SecurityError> {
    std::fs::read(path).map_err(|source| SecurityError::Read {
        path: path.to_path_buf(),
        source,
    })
}

impl ClientSecurity {
    /// The interceptor presenting this token.
    pub fn bearer(&self) -> Result<Bearer, SecurityError> {
        let header = match &self.token {
            None => None,
            Some(t) => Some(
                MetadataValue::try_from(format!("Bearer {t}"))
                    .map_err(|_| SecurityError::BadToken("the token".into()))?,
            ),
        };
        Ok(Bearer { header })
    }

    /// The endpoint for `addr` (an `http://` address becomes `https://` under TLS).
    pub fn endpoint(&self, addr: &str) -> Result<Endpoint, SecurityError> {
        let addr = server_uri(addr, self.tls_ca.is_some())?;
        let mut e = Endpoint::from_shared(addr.clone())
            .map_err(|_| SecurityError::BadAddress(addr.clone()))?
            .tcp_nodelay(true)
            .initial_stream_window_size(crate::STREAM_WINDOW)
            .initial_connection_window_size(crate::CONNECTION_WINDOW)
            .http2_keep_alive_interval(Duration::from_secs(10))
            .keep_alive_timeout(Duration::from_secs(20))
            .connect_timeout(Duration::from_secs(5));
        if let Some(ca) = &self.tls_ca {
            let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca)?));
            if let Some(d) = &self.tls_domain {
                tls = tls.domain_name(d.clone());
            }
            e = e.tls_config(tls)?;
        }
        Ok(e)
    }

    /// Connects to `addr`.
    pub async fn connect(&self, addr: &str) -> Result<AuthChannel, SecurityError> {
        let bearer = self.bearer()?;
        let channel = self.endpoint(addr)?.connect().await?;
        Ok(InterceptedService::new(channel, bearer))
    }
}

/// A server's security and limits.
#[derive(Clone, Debug)]
pub struct ServerSecurity {
    /// The interceptor with the accepted tokens.
    pub gate: Gate,
    /// PEM files of the server's certificate chain and key; set, the server speaks only TLS.
    pub tls: Option<(PathBuf, PathBuf)>,
    /// Largest message accepted (larger requests get `RESOURCE_EXHAUSTED`) or sent (larger
    /// replies `OUT_OF_RANGE`), in bytes.
    pub max_message_bytes: usize,
    /// Concurrent calls (HTTP/2 streams) one client connection may hold open.
    pub max_streams_per_connection: u32,
    /// Longest a unary call may take before `DEADLINE_EXCEEDED` (a client's shorter
    /// `grpc-timeout` wins).
    pub deadline: Duration,
    /// A connection whose peer does not answer an HTTP/2 ping for this long is closed (a
    /// stopped or vanished client cannot hold streams open).
    pub keepalive: Duration,
    /// Open connections at most, how long a new one may stay silent, and how long one may
    /// hold no call.
    pub connections: crate::accept::ConnectionLimits,
    /// Limits on requests being received (their `max_message` is `max_message_bytes`).
    pub receive: crate::receive::ReceiveLimits,
    /// Bytes of streamed replies (SampleStream) sampled ahead of their readers, over all
    /// streams: a stream whose reader is slow, or never reads, waits for its share instead of
    /// growing the server.
    pub max_streamed_bytes: usize,
}

impl Default for ServerSecurity {
    fn default() -> Self {
        Self {
            gate: Gate::default(),
            tls: None,
            max_message_bytes: crate::MAX_MESSAGE_BYTES,
            max_streams_per_connection: 256,
            deadline: Duration::from_secs(60),
            keepalive: Duration::from_secs(10),
            connections: crate::accept::ConnectionLimits::default(),
            receive: crate::receive::ReceiveLimits::default(),
            max_streamed_bytes: 4 * crate::MAX_MESSAGE_BYTES,
        }
    }
}

impl ServerSecurity {
    /// The receive limits with this server's message size.
    pub fn receive_limits(&self) -> crate::receive::ReceiveLimits {
        crate::receive::ReceiveLimits {
            max_message: self.max_message_bytes,
            max_receiving: self.receive.max_receiving.max(self.max_message_bytes),
            ..self.receive
        }
    }

    /// A tonic server builder with these limits and TLS.
    pub fn builder(
        &self,
    ) -> Result<
        tonic::transport::Server<
            tower_layer::Stack<crate::receive::ReceiveLayer, tower_layer::Identity>,
        >,
        SecurityError,
    > {
        let mut b = crate::server()
            .max_concurrent_streams(self.max_streams_per_connection)
            .http2_keepalive_interval(Some(self.keepalive))
            .http2_keepalive_timeout(Some(self.keepalive * 2));
        if let Some((cert, key)) = &self.tls {
            b = b.tls_config(
                ServerTlsConfig::new().identity(Identity::from_pem(read(cert)?, read(key)?)),
            )?;
        }
        Ok(b.layer(crate::receive::ReceiveLayer::new(self.receive_limits())))
    }

    /// Runs a unary call's body under the deadline.
    pub async fn within<T>(
        &self,
        body: impl std::future::Future<Output = Result<T, Status>>,
    ) -> Result<T, Status> {
        tokio::time::timeout(self.deadline, body)
            .await
            .unwrap_or_else(|_| {
                Err(Status::deadline_exceeded(format!(
                    "the call took longer than the server's deadline of {:?}",
                    self.deadline
                )))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_address_may_come_with_or_without_its_scheme() {
        let ok = |a: &str, tls: bool| server_uri(a, tls).unwrap();
        assert_eq!(ok("127.0.0.1:50051", false), "http://127.0.0.1:50051");
        assert_eq!(
            ok("http://127.0.0.1:50051", false),
            "http://127.0.0.1:50051"
        );
        assert_eq!(ok("HTTP://memory:50051/", false), "http://memory:50051");
        assert_eq!(ok("memory:50051", true), "https://memory:50051");
        assert_eq!(ok("http://memory:50051", true), "https://memory:50051");
        assert_eq!(ok("https://memory:50051", false), "https://memory:50051");
        assert_eq!(ok("[::1]:50051", false), "http://[::1]:50051");
        for bad in [
            "ftp://memory:50051",
            "",
            "http://",
            "memory:50051/hec.v1.Memory/Stats",
        ] {
            let e = server_uri(bad, false).unwrap_err();
            assert!(
                matches!(e, SecurityError::BadAddress(_)) && e.to_string().contains("host:port"),
                "{bad:?}: {e}"
            );
        }
    }

    #[test]
    fn roles_from_tokens() {
        let g = Gate::new(Some("w-secret".into()), Some("r-secret".into()));
        assert_eq!(g.role_of(Some("Bearer w-secret")).unwrap(), Role::Write);
        assert_eq!(g.role_of(Some("Bearer r-secret")).unwrap(), Role::Read);
        for scheme in ["bearer", "BEARER", "BeArEr"] {
            let h = format!("{scheme} w-secret");
            assert_eq!(g.role_of(Some(&h)).unwrap(), Role::Write, "{h}");
        }
        assert!(
            g.role_of(Some("Bearer W-SECRET")).is_err(),
            "the token is case-sensitive"
        );
        assert!(g.role_of(Some("Basic w-secret")).is_err());
        for bad in [
            None,
            Some("Bearer nope"),
            Some("w-secret"),
            Some("Bearer w-secre"),
            Some("Bearer "),
        ] {
            assert_eq!(
                g.role_of(bad).unwrap_err().code(),
                tonic::Code::Unauthenticated,
                "{bad:?}"
            );
        }
        let open = Gate::default();
        assert_eq!(open.role_of(None).unwrap(), Role::Write);
    }

    #[test]
    fn the_read_role_cannot_write() {
        let mut r = Request::new(());
        r.extensions_mut().insert(Role::Read);
        assert_eq!(
            require(&r, Role::Write).unwrap_err().code(),
            tonic::Code::PermissionDenied
        );
        assert!(require(&r, Role::Read).is_ok());
        r.extensions_mut().insert(Role::Write);
        assert!(require(&r, Role::Write).is_ok());
    }
}
