//! Who may talk to the learner: a bearer token per run, a key per registered worker, and TLS.
//!
//! - **Run token** (`--token-file`, `MACA_TOKEN_FILE`): every `maca.v1.Learner` call must carry
//!   `authorization: Bearer <token>`; a missing or wrong token is `UNAUTHENTICATED`. The
//!   comparison takes the same time wherever the first difference is. The gRPC health service
//!   stays open (orchestrators probe it without credentials); it says nothing but "serving".
//! - **Worker key**: `Register` returns a fresh random key with the worker id. `PushExperience`
//!   and `SubscribePolicy` for a worker id must carry it in `x-maca-worker-key`, so a client
//!   can push only under the id it registered with, and cannot take over another worker's
//!   weight stream. This holds with or without a run token.
//! - **TLS** (`--tls-cert`/`--tls-key` on the learner, `--tls-ca` on clients, and for mutual
//!   TLS `--tls-client-ca` on the learner with `--tls-cert`/`--tls-key` on clients): rustls
//!   through tonic. Without TLS the token crosses the network in clear text, so use both
//!   beyond one host.
//!
//! [`Credentials`] is the client side: one interceptor that adds the token and the current
//! worker key to every request.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::transport::{Certificate, ClientTlsConfig, Identity, ServerTlsConfig};
use tonic::{Request, Status};

use crate::error::TransportError;

/// Metadata key of the worker key.
pub const WORKER_KEY_HEADER: &str = "x-maca-worker-key";
/// Shortest run token accepted (bytes, after trimming whitespace).
pub const MIN_TOKEN_BYTES: usize = 16;

/// `e` and every error below it, joined with ": " (tonic's transport errors say only
/// "transport error" at the top; the cause, such as a refused connection or a certificate
/// that does not match, is further down).
pub fn error_chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let t = c.to_string();
        // tonic and hyper repeat a cause at several levels ("tcp connect error: tcp connect
        // error: ..."): each text once.
        if !s.contains(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        cur = c.source();
    }
    if !s.contains(": ") {
        // Some of tonic's errors keep their cause only in the Debug form.
        s = format!("{s} ({e:?})");
    }
    s
}

/// What a failed connection to the learner says about its cause, for the hint that follows
/// the error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConnectFailure {
    /// Nothing listens at the address (the learner is not running, or another port).
    Refused,
    /// The TLS handshake failed (a certificate that does not match, TLS against plain gRPC).
    Tls,
    /// Anything else (a timeout, a name that does not resolve).
    Other,
}

impl ConnectFailure {
    /// Sorts `e` by the types in its source chain: an `std::io::Error` of kind
    /// `ConnectionRefused` (what hyper's connector keeps below tonic's "transport error"), a
    /// `rustls::Error` (itself in the chain, or inside an `io::Error`, as tokio-rustls hands
    /// handshake failures up).
    pub fn of(e: &(dyn std::error::Error + 'static)) -> Self {
        let mut cur = Some(e);
        while let Some(c) = cur {
            if c.downcast_ref::<rustls::Error>().is_some() {
                return ConnectFailure::Tls;
            }
            if let Some(io) = c.downcast_ref::<std::io::Error>() {
                if io.kind() == std::io::ErrorKind::ConnectionRefused {
                    return ConnectFailure::Refused;
                }
                // io::Error's source() skips the error it wraps: look at that one too.
                if io
                    .get_ref()
                    .is_some_and(|inner| inner.is::<rustls::Error>())
                {
                    return ConnectFailure::Tls;
                }
            }
            cur = c.source();
        }
        // Last resort, by the words: some of tonic's own TLS failures ("Connecting to HTTPS
        // without TLS enabled", "HTTP/2 was not negotiated", a certificate that does not
        // parse) are private types of tonic that cannot be downcast to.
        let why = error_chain(e);
        if why.contains("refused") {
            ConnectFailure::Refused
        } else if why.contains("certificate") || why.contains("tls") || why.contains("TLS") {
            ConnectFailure::Tls
        } else {
            ConnectFailure::Other
        }
    }
}

/// Equality of two byte strings in time that depends only on their lengths.
pub fn ct_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let diff = a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y));
    // Keep the compiler from turning the fold into an early exit.
    std::hint::black_box(diff) == 0
}

/// A run token read from `path`: its content without surrounding whitespace, at least
/// [`MIN_TOKEN_BYTES`] long, printable ASCII (it travels in an HTTP header).
pub fn read_token_file(path: &Path) -> Result<String, TransportError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        TransportError::Security(format!("--token-file {}: cannot read: {e}", path.display()))
    })?;
    let token = text.trim();
    if token.len() < MIN_TOKEN_BYTES || !token.bytes().all(|b| (0x21..0x7f).contains(&b)) {
        return Err(TransportError::Security(format!(
            "--token-file {}: a token must be at least {MIN_TOKEN_BYTES} printable ASCII \
             characters without spaces (`maca certs` writes one)",
            path.display()
        )));
    }
    Ok(token.to_owned())
}

/// `n` random bytes from the operating system, hex-encoded.
pub fn random_hex(n: usize) -> Result<String, TransportError> {
    use std::io::Read;
    let mut buf = vec![0u8; n];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut buf))
        .map_err(|e| TransportError::Security(format!("reading /dev/urandom: {e}")))?;
    Ok(buf.iter().map(|b| format!("{b:02x}")).collect())
}

/// The server's check of the run token, as a tonic interceptor.
#[derive(Debug, Clone)]
pub struct TokenCheck {
    expected: Option<Arc<[u8]>>,
}

impl TokenCheck {
    /// Checks for `Bearer <token>`; `None` lets every request through.
    pub fn new(token: Option<&str>) -> Self {
        Self {
            expected: token.map(|t| Arc::from(format!("Bearer {t}").into_bytes())),
        }
    }
}

impl Interceptor for TokenCheck {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.expected else {
            return Ok(req);
        };
        match req.metadata().get("authorization") {
            Some(v) if ct_eq(v.as_bytes(), expected) => Ok(req),
            Some(_) => Err(Status::unauthenticated(
                "wrong token: pass the run's token file (--token-file or MACA_TOKEN_FILE)",
            )),
            None => Err(Status::unauthenticated(
                "this learner requires a token: pass --token-file (or MACA_TOKEN_FILE)",
            )),
        }
    }
}

/// The client's credentials: the run token, if any, and the worker key once registered.
#[derive(Debug, Clone, Default)]
pub struct Credentials {
    bearer: Option<MetadataValue<tonic::metadata::Ascii>>,
    worker_key: Arc<Mutex<Option<MetadataValue<tonic::metadata::Ascii>>>>,
}

impl Credentials {
    /// Credentials with `token` (`None`: none).
    pub fn new(token: Option<&str>) -> Result<Self, TransportError> {
        let bearer = token
            .map(|t| {
                format!("Bearer {t}")
                    .parse()
                    .map_err(|_| TransportError::Security("the token is not a valid header".into()))
            })
            .transpose()?;
        Ok(Self {
            bearer,
            worker_key: Arc::default(),
        })
    }

    /// From an optional token file.
    pub fn from_token_file(path: Option<&Path>) -> Result<Self, TransportError> {
        let token = path.map(read_token_file).transpose()?;
        Self::new(token.as_deref())
    }

    /// Sets the worker key every later request carries (`""`: none).
    pub fn set_worker_key(&self, key: &str) {
        let v = if key.is_empty() {
            None
        } else {
            key.parse().ok()
        };
        if let Ok(mut g) = self.worker_key.lock() {
            *g = v;
        }
    }
}

impl Interceptor for Credentials {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(b) = &self.bearer {
            req.metadata_mut().insert("authorization", b.clone());
        }
        if let Some(k) = self.worker_key.lock().ok().and_then(|g| g.clone()) {
            req.metadata_mut().insert(WORKER_KEY_HEADER, k);
        }
        Ok(req)
    }
}

/// TLS files of the learner.
#[derive(Debug, Clone, Default)]
pub struct ServerTls {
    /// PEM certificate chain.
    pub cert: Option<PathBuf>,
    /// PEM private key.
    pub key: Option<PathBuf>,
    /// PEM CA whose client certificates are required (mutual TLS).
    pub client_ca: Option<PathBuf>,
}

fn read(path: &Path, flag: &str) -> Result<Vec<u8>, TransportError> {
    std::fs::read(path).map_err(|e| {
        TransportError::Security(format!("{flag} {}: cannot read: {e}", path.display()))
    })
}

impl ServerTls {
    /// The rustls server config, `None` without a certificate; a key without a certificate
    /// (or the reverse) is an error.
    pub fn config(&self) -> Result<Option<ServerTlsConfig>, TransportError> {
        match (&self.cert, &self.key) {
            (None, None) => {
                if self.client_ca.is_some() {
                    return Err(TransportError::Security(
                        "--tls-client-ca needs --tls-cert and --tls-key".into(),
                    ));
                }
                Ok(None)
            }
            (Some(c), Some(k)) => {
                let id = Identity::from_pem(read(c, "--tls-cert")?, read(k, "--tls-key")?);
                let mut cfg = ServerTlsConfig::new().identity(id);
                if let Some(ca) = &self.client_ca {
                    cfg = cfg.client_ca_root(Certificate::from_pem(read(ca, "--tls-client-ca")?));
                }
                Ok(Some(cfg))
            }
            _ => Err(TransportError::Security(
                "--tls-cert and --tls-key go together".into(),
            )),
        }
    }
}

/// The security flags of every client (`rollout-worker`, `maca status`).
#[derive(Debug, Clone, Default)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct ClientFlags {
    /// File holding the run's token (the learner's --token-file).
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_TOKEN_FILE"))]
    pub token_file: Option<PathBuf>,
    /// CA (PEM) that signed the learner's TLS certificate; use an https:// learner URL.
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_TLS_CA"))]
    pub tls_ca: Option<PathBuf>,
    /// This client's certificate (PEM), for a learner that requires client certificates.
    #[cfg_attr(
        feature = "clap",
        arg(long, env = "MACA_TLS_CERT", requires = "tls_key")
    )]
    pub tls_cert: Option<PathBuf>,
    /// The key (PEM) of --tls-cert.
    #[cfg_attr(
        feature = "clap",
        arg(long, env = "MACA_TLS_KEY", requires = "tls_cert")
    )]
    pub tls_key: Option<PathBuf>,
    /// Name the learner's certificate must carry [default: the host of the URL].
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_TLS_DOMAIN"))]
    pub tls_domain: Option<String>,
}

impl ClientFlags {
    /// The token (read from its file) and an empty worker key.
    pub fn credentials(&self) -> Result<Credentials, TransportError> {
        Credentials::from_token_file(self.token_file.as_deref())
    }

    /// The TLS files.
    pub fn tls(&self) -> ClientTls {
        ClientTls {
            ca: self.tls_ca.clone(),
            cert: self.tls_cert.clone(),
            key: self.tls_key.clone(),
            domain: self.tls_domain.clone(),
        }
    }

    /// A connected client of the learner at `url` that sends these credentials.
    pub async fn connect(&self, url: &str) -> Result<Client, TransportError> {
        connect(url, &self.tls(), self.credentials()?).await
    }
}

/// A client of `maca.v1.Learner` whose every call carries [`Credentials`].
pub type Client = maca_proto::v1::learner_client::LearnerClient<
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, Credentials>,
>;

/// Connects to the learner at `url` with the service's endpoint settings, `tls` when set, and
/// `credentials` on every call. The error names the cause (a refused connection, a certificate
/// that does not match), not only tonic's "transport error".
pub async fn connect(
    url: &str,
    tls: &ClientTls,
    credentials: Credentials,
) -> Result<Client, TransportError> {
    if !url.contains("://") {
        return Err(TransportError::Security(format!(
            "the learner URL '{url}' has no scheme: write http://{url} (or https://{url} when \
             the learner serves TLS)"
        )));
    }
    let mut ep = crate::grpc::endpoint(url)
        .map_err(|e| TransportError::Security(format!("bad learner URL '{url}': {e}")))?;
    if let Some(tls) = tls.config()? {
        ep = ep
            .tls_config(tls)
            .map_err(|e| TransportError::Security(format!("TLS: {e}")))?;
    }
    let ch = ep.connect().await.map_err(|e| {
        let why = error_chain(&e);
        let hint = match ConnectFailure::of(&e) {
            ConnectFailure::Refused => {
                "; is it running? start one with `learner --listen ADDR ...` or `maca train \
                 --workers N --listen ADDR`, or check the address and port"
            }
            ConnectFailure::Tls => {
                "; check --tls-ca (the CA that signed the learner's certificate) and --tls-domain"
            }
            ConnectFailure::Other => "",
        };
        TransportError::Security(format!("no learner answers at {url}: {why}{hint}"))
    })?;
    Ok(maca_proto::v1::learner_client::LearnerClient::with_interceptor(ch, credentials))
}

/// TLS files of a client (worker, `maca status`).
#[derive(Debug, Clone, Default)]
pub struct ClientTls {
    /// PEM CA that signed the learner's certificate.
    pub ca: Option<PathBuf>,
    /// PEM client certificate (mutual TLS).
    pub cert: Option<PathBuf>,
    /// PEM client key (mutual TLS).
    pub key: Option<PathBuf>,
    /// Name the learner's certificate must carry [default: the URL's host].
    pub domain: Option<String>,
}

impl ClientTls {
    /// The rustls client config, `None` when no TLS flag is set.
    pub fn config(&self) -> Result<Option<ClientTlsConfig>, TransportError> {
        if self.ca.is_none() && self.cert.is_none() && self.key.is_none() {
            return Ok(None);
        }
        let mut cfg = ClientTlsConfig::new();
        if let Some(ca) = &self.ca {
            cfg = cfg.ca_certificate(Certificate::from_pem(read(ca, "--tls-ca")?));
        }
        match (&self.cert, &self.key) {
            (Some(c), Some(k)) => {
                cfg = cfg.identity(Identity::from_pem(
                    read(c, "--tls-cert")?,
                    read(k, "--tls-key")?,
                ));
            }
            (None, None) => {}
            _ => {
                return Err(TransportError::Security(
                    "--tls-cert and --tls-key go together".into(),
                ));
            }
        }
        if let Some(d) = &self.domain {
            cfg = cfg.domain_name(d.clone());
        }
        Ok(Some(cfg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An error with an optional cause, as hyper and tonic nest them.
    #[derive(Debug)]
    struct Nested(&'static str, Option<Box<Nested>>);

    impl std::fmt::Display for Nested {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(self.0)
        }
    }

    impl std::error::Error for Nested {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            self.1.as_deref().map(|e| e as _)
        }
    }

    #[test]
    fn an_error_chain_names_each_cause_once() {
        let refused = Nested("Connection refused (os error 111)", None);
        let inner = Nested("tcp connect error", Some(Box::new(refused)));
        let e = Nested(
            "transport error",
            Some(Box::new(Nested("tcp connect error", Some(Box::new(inner))))),
        );
        assert_eq!(
            error_chain(&e),
            "transport error: tcp connect error: Connection refused (os error 111)"
        );
    }

    /// A layer that names no cause in its text: only its type says what went wrong below.
    #[derive(Debug)]
    struct Layer(Box<dyn std::error::Error + Send + Sync + 'static>);

    impl std::fmt::Display for Layer {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("transport error")
        }
    }

    impl std::error::Error for Layer {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&*self.0)
        }
    }

    #[test]
    fn connect_failures_are_sorted_by_the_types_of_their_causes() {
        // A rustls error inside an io::Error (as tokio-rustls reports a failed handshake),
        // worded so that no substring would find it.
        let tls = Layer(Box::new(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            rustls::Error::General("peer sent garbage".into()),
        )));
        assert_eq!(ConnectFailure::of(&tls), ConnectFailure::Tls);
        let tls = Layer(Box::new(rustls::Error::DecryptError));
        assert_eq!(ConnectFailure::of(&tls), ConnectFailure::Tls);
        let refused = Layer(Box::new(std::io::Error::from(
            std::io::ErrorKind::ConnectionRefused,
        )));
        assert_eq!(ConnectFailure::of(&refused), ConnectFailure::Refused);
        let other = Layer(Box::new(std::io::Error::from(std::io::ErrorKind::TimedOut)));
        assert_eq!(ConnectFailure::of(&other), ConnectFailure::Other);
        // The words, only where no type tells (tonic's private TLS errors).
        let https_without_tls = Nested("Connecting to HTTPS without TLS enabled", None);
        assert_eq!(ConnectFailure::of(&https_without_tls), ConnectFailure::Tls);
    }

    /// What tonic really reports: a refused port, and TLS against a server that answers
    /// plain bytes.
    #[tokio::test]
    async fn real_connect_failures_are_sorted_by_type() {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let free = l.local_addr().unwrap();
        drop(l);
        let e = crate::grpc::endpoint(&format!("http://{free}"))
            .unwrap()
            .connect()
            .await
            .unwrap_err();
        assert_eq!(ConnectFailure::of(&e), ConnectFailure::Refused, "{e:?}");

        let plain = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = plain.local_addr().unwrap();
        tokio::spawn(async move {
            while let Ok((s, _)) = plain.accept().await {
                if s.writable().await.is_ok() {
                    let _ = s.try_write(b"HTTP/1.1 400 Bad Request\r\n\r\n");
                }
                // Keep it open: the client must fail on the bytes, not on a closed socket.
                tokio::time::sleep(std::time::Duration::from_secs(2)).await;
            }
        });
        let e = crate::grpc::endpoint(&format!("https://{addr}"))
            .unwrap()
            .tls_config(ClientTlsConfig::new().domain_name("localhost"))
            .unwrap()
            .connect()
            .await
            .unwrap_err();
        assert_eq!(ConnectFailure::of(&e), ConnectFailure::Tls, "{e:?}");
    }

    #[tokio::test]
    async fn a_url_without_scheme_says_how_to_write_it() {
        let err = connect(
            "127.0.0.1:1",
            &ClientTls::default(),
            Credentials::new(None).unwrap(),
        )
        .await
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
        assert!(err.contains("write http://127.0.0.1:1"), "{err}");
    }

    #[test]
    fn constant_time_equality_is_equality() {
        assert!(ct_eq(b"abc", b"abc"));
        assert!(!ct_eq(b"abc", b"abd"));
        assert!(!ct_eq(b"abc", b"ab"));
        assert!(ct_eq(b"", b""));
    }

    #[test]
    fn tokens_are_checked() {
        let mut check = TokenCheck::new(Some("0123456789abcdef"));
        let mut creds = Credentials::new(Some("0123456789abcdef")).unwrap();
        let ok = creds.call(Request::new(())).unwrap();
        assert!(check.call(ok).is_ok());
        let bare = Request::new(());
        assert_eq!(
            check.call(bare).unwrap_err().code(),
            tonic::Code::Unauthenticated
        );
        let mut wrong = Credentials::new(Some("0123456789abcdeX")).unwrap();
        let req = wrong.call(Request::new(())).unwrap();
        assert_eq!(
            check.call(req).unwrap_err().code(),
            tonic::Code::Unauthenticated
        );
        // No token configured: everything passes.
        assert!(TokenCheck::new(None).call(Request::new(())).is_ok());
        // The worker key rides along once set.
        creds.set_worker_key("feed");
        let req = creds.call(Request::new(())).unwrap();
        assert_eq!(req.metadata().get(WORKER_KEY_HEADER).unwrap(), "feed");
    }

    #[test]
    fn short_or_odd_token_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t");
        std::fs::write(&p, "short\n").unwrap();
        assert!(read_token_file(&p).is_err());
        std::fs::write(&p, "has a space in it, long enough\n").unwrap();
        assert!(read_token_file(&p).is_err());
        std::fs::write(&p, "  0123456789abcdef0123\n").unwrap();
        assert_eq!(read_token_file(&p).unwrap(), "0123456789abcdef0123");
        assert_eq!(random_hex(16).unwrap().len(), 32);
    }
}
