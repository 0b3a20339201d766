//! The server's accept loop: which TCP connections are taken, for how long one may take to say
//! what it wants, and TLS when asked for. axum's own `serve` has neither a header-read timeout
//! nor a connection cap, so a handful of idle or one-byte-a-second (slowloris) sockets could
//! hold the server's file descriptors for good; here each connection is
//! - counted against [`CONNECTIONS`] in all and [`CONNECTIONS_PER_PEER`] per peer address (past
//!   either it is closed at once, and logged), its count held until the connection — or the
//!   WebSocket it became — ends;
//! - given [`HEADER_READ_TIMEOUT`] for each request's head, the first one and every one after
//!   it on a kept-alive connection (hyper starts the timer whenever it waits for a head), so an
//!   idle connection that never upgrades is closed after that long;
//! - with `--tls-cert/--tls-key`, given [`TLS_HANDSHAKE_TIMEOUT`] to finish the TLS handshake.

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use tokio::net::TcpListener;

use crate::security_event;

/// Open connections in all (HTTP, WebSocket and TLS handshakes): far below a default
/// file-descriptor limit of 1,024, far above what a lab's browsers open (a page uses about 7).
pub const CONNECTIONS: usize = 256;
/// Open connections from one peer address: a browser opens up to 6 HTTP/1.1 connections to a host
/// and one WebSocket per tab, so a person with a few tabs stays well inside it.
pub const CONNECTIONS_PER_PEER: usize = 32;
/// How long a client may take to send a request's head (slowloris), and how long a kept-alive
/// connection may sit idle between requests.
pub const HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a TLS client may take to finish its handshake.
pub const TLS_HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// Largest request head, bytes (hyper's own default is ~400 KB).
const MAX_HEAD_BYTES: usize = 64 * 1024;

/// Open connections per peer address and in all.
#[derive(Default)]
struct Table {
    total: usize,
    per_peer: HashMap<IpAddr, usize>,
}

/// One connection's place in the [`Table`], given back when the last clone is dropped. Every
/// request carries a clone (a request extension), so a WebSocket keeps its connection counted.
#[derive(Clone)]
pub struct Connection {
    /// The peer's address.
    pub peer: SocketAddr,
    /// The TCP socket's descriptor, open while this connection is (every clone of this value
    /// lives inside the connection's own task): for per-viewer socket options.
    fd: std::os::fd::RawFd,
    _slot: Arc<Slot>,
}

impl Connection {
    /// Sets how long sent data may stay unacknowledged, or the peer's receive window closed,
    /// before the kernel drops the connection (TCP_USER_TIMEOUT).
    pub fn set_dead_after(&self, limit: Duration) {
        let _ = socket2::SockRef::from(&self.socket()).set_tcp_user_timeout(Some(limit));
    }

    /// Caps the kernel's send buffer (SO_SNDBUF; Linux keeps twice this for its bookkeeping): a
    /// viewer that reads slowly then holds about a second of frames in flight and skips the rest,
    /// instead of the kernel's autotuned megabytes of ever older frames.
    pub fn set_send_buffer(&self, bytes: usize) {
        let _ = socket2::SockRef::from(&self.socket()).set_send_buffer_size(bytes);
    }

    fn socket(&self) -> std::os::fd::BorrowedFd<'_> {
        // The descriptor is open: this value lives only as long as the connection's task.
        unsafe { std::os::fd::BorrowedFd::borrow_raw(self.fd) }
    }
}

/// A connection whose peer neither acknowledges nor reads for this long is dropped, unless its
/// viewer sets its own limit: the 3 s a driver of a real robot needs (its seat empties and the
/// robot is damped), where a watching page may sit in a background tab for much longer.
pub const DEAD_AFTER_DRIVING: Duration = Duration::from_secs(3);

struct Slot {
    table: Arc<Mutex<Table>>,
    ip: IpAddr,
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut table = self.table.lock().unwrap_or_else(|e| e.into_inner());
        table.total -= 1;
        if let Some(n) = table.per_peer.get_mut(&self.ip) {
            *n -= 1;
            if *n == 0 {
                table.per_peer.remove(&self.ip);
            }
        }
    }
}

/// Why a connection was closed at once.
fn admit(table: &Arc<Mutex<Table>>, peer: SocketAddr, fd: std::os::fd::RawFd) -> Result<Connection, &'static str> {
    let mut t = table.lock().unwrap_or_else(|e| e.into_inner());
    if t.total >= CONNECTIONS {
        return Err("the server's connection cap is reached");
    }
    let from_peer = t.per_peer.entry(peer.ip()).or_insert(0);
    if *from_peer >= CONNECTIONS_PER_PEER {
        return Err("this address's connection cap is reached");
    }
    *from_peer += 1;
    t.total += 1;
    Ok(Connection { peer, fd, _slot: Arc::new(Slot { table: table.clone(), ip: peer.ip() }) })
}

/// The TLS side of `--tls-cert FILE --tls-key FILE` (PEM: the certificate chain, the private key).
pub fn tls_acceptor(cert: &Path, key: &Path) -> anyhow::Result<tokio_rustls::TlsAcceptor> {
    use rustls_pki_types::pem::PemObject;
    use rustls_pki_types::{CertificateDer, PrivateKeyDer};
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(cert)
        .and_then(|certs| certs.collect::<Result<_, _>>())
        .map_err(|e| anyhow::anyhow!("--tls-cert {}: {e}", cert.display()))?;
    anyhow::ensure!(!certs.is_empty(), "--tls-cert {}: no certificate in the file", cert.display());
    let key = PrivateKeyDer::from_pem_file(key).map_err(|e| anyhow::anyhow!("--tls-key {}: {e}", key.display()))?;
    let provider = Arc::new(tokio_rustls::rustls::crypto::aws_lc_rs::default_provider());
    let mut config = tokio_rustls::rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| anyhow::anyhow!("--tls-cert/--tls-key: {e}"))?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(config)))
}

/// Accepts connections until the listener fails, each served by `app` in its own task.
pub async fn serve(listener: TcpListener, app: Router, tls: Option<tokio_rustls::TlsAcceptor>) -> std::io::Result<()> {
    let table = Arc::new(Mutex::new(Table::default()));
    loop {
        let (tcp, peer) = match listener.accept().await {
            Ok(accepted) => accepted,
            Err(e) => {
                // Out of file descriptors (or another passing error): wait a little and go on;
                // the cap above is meant to keep this from happening.
                security_event!(WARN, "accept_failed", error = %e, "cannot accept a connection");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let connection = match admit(&table, peer, std::os::fd::AsRawFd::as_raw_fd(&tcp)) {
            Ok(connection) => connection,
            Err(why) => {
                security_event!(WARN, "connection_refused", peer = %peer.ip(), why, "connection closed at once");
                drop(tcp);
                continue;
            }
        };
        // Frames are small and sent at once: Nagle's algorithm would hold them back (measured:
        // +40 ms from command to reflecting frame) waiting for the viewer's delayed ACKs.
        let _ = tcp.set_nodelay(true);
        // A peer that stopped acknowledging (its network died without a FIN), or that stopped
        // reading (a zero window), is cut after 3 s until its request says who it is (a viewer
        // that only watches then gets longer: `http::viewer_dead_after`).
        let _ = socket2::SockRef::from(&tcp).set_tcp_user_timeout(Some(DEAD_AFTER_DRIVING));
        let app = app.clone();
        let tls = tls.clone();
        tokio::spawn(async move {
            match tls {
                None => serve_connection(tcp, app, connection).await,
                Some(acceptor) => match tokio::time::timeout(TLS_HANDSHAKE_TIMEOUT, acceptor.accept(tcp)).await {
                    Ok(Ok(stream)) => serve_connection(stream, app, connection).await,
                    Ok(Err(e)) => {
                        security_event!(INFO, "tls_failed", peer = %peer.ip(), error = %e, "TLS handshake failed")
                    }
                    Err(_) => {
                        security_event!(INFO, "tls_timeout", peer = %peer.ip(), "TLS handshake timed out")
                    }
                },
            }
        });
    }
}

/// One HTTP/1.1 connection (and the WebSocket it may become).
async fn serve_connection<S>(stream: S, app: Router, connection: Connection)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let peer = connection.peer;
    let service = hyper::service::service_fn(move |mut request: hyper::Request<hyper::body::Incoming>| {
        request.extensions_mut().insert(connection.clone());
        let mut app = app.clone();
        async move { tower_service::Service::call(&mut app, request).await }
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(HEADER_READ_TIMEOUT)
        .max_buf_size(MAX_HEAD_BYTES);
    let served = builder.serve_connection(hyper_util::rt::TokioIo::new(stream), service).with_upgrades().await;
    if let Err(e) = served {
        // A browser's idle keep-alive ends this way too: logged, throttled, at `info`.
        let why = if e.is_timeout() { "no request head within the header-read timeout" } else { "a broken request" };
        security_event!(INFO, "connection_dropped", peer = %peer.ip(), why, error = %e, "HTTP connection closed");
    }
}
