//! `fame serve` on a lab network, against clients that try to lock the driver out, exhaust the
//! server or read what it did not write — over real loopback sockets. Each attacker speaks from
//! its own loopback address (127.0.0.2, .3, ...: Linux routes all of 127/8 to `lo`), so the
//! per-address caps are tested beside a well-behaved viewer from 127.0.0.1.

#[path = "common/ws.rs"]
mod ws;

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::{self, Message};

use fame::serve::listener::{CONNECTIONS_PER_PEER, HEADER_READ_TIMEOUT};
use fame::serve::session::limits;
use fame::serve::{ServeOptions, start};

type Ws = tokio_tungstenite::WebSocketStream<TcpStream>;

fn tmp(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name)
}

async fn server(name: &str) -> fame::serve::Server {
    start(&ServeOptions::loopback(tmp("no-policies"), tmp(&format!("recordings-{name}")))).await.expect("server starts")
}

/// 127.0.0.`k`.
fn loopback(k: u8) -> IpAddr {
    Ipv4Addr::new(127, 0, 0, k).into()
}

/// A TCP connection to `addr` from the loopback address `from`.
async fn tcp_from(from: IpAddr, addr: SocketAddr) -> TcpStream {
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.bind(SocketAddr::new(from, 0)).unwrap();
    socket.connect(addr).await.unwrap()
}

/// A WebSocket to the server from `from`, `query` after `/ws` (e.g. `?token=...`).
async fn ws_from(from: IpAddr, addr: SocketAddr, query: &str) -> Result<Ws, tungstenite::Error> {
    let tcp = tcp_from(from, addr).await;
    tokio_tungstenite::client_async(format!("ws://{addr}/ws{query}"), tcp).await.map(|(ws, _)| ws)
}

/// Reads until the server closes; the close frame's code, if it sent one.
async fn read_until_close(mut ws: Ws) -> Option<u16> {
    while let Some(message) = ws.next().await {
        match message {
            Ok(Message::Close(frame)) => return frame.map(|f| f.code.into()),
            Ok(_) => {}
            Err(_) => return None,
        }
    }
    None
}

/// The HTTP status a refused WebSocket handshake got.
fn refused_status(result: Result<Ws, tungstenite::Error>) -> u16 {
    match result {
        Err(tungstenite::Error::Http(response)) => response.status().as_u16(),
        Err(e) => panic!("refused without an HTTP status: {e}"),
        Ok(_) => panic!("the handshake was accepted"),
    }
}

/// Waits until `done` holds, for at most `limit`.
async fn eventually(limit: Duration, what: &str, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "{what}: not within {limit:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// 24 tokenless viewers fill their share and a 25th is refused (503), yet every token holder is
/// seated: the other 8 seats are theirs, and one more takes the seat of the tokenless viewer that
/// joined last, which is closed with 1013 (try again later) and the reason.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokenless_viewers_cannot_lock_the_driver_out() {
    let srv = server("seats").await;
    let addr = srv.addr;
    let mut watchers = Vec::new();
    for _ in 0..limits::TOKENLESS_VIEWERS {
        let ws = ws_from(loopback(2), addr, "").await.expect("a tokenless viewer within its share");
        watchers.push(tokio::spawn(read_until_close(ws)));
    }
    eventually(Duration::from_secs(5), "24 tokenless seats", || srv.viewers.count().1 == limits::TOKENLESS_VIEWERS)
        .await;
    assert_eq!(refused_status(ws_from(loopback(2), addr, "").await), 503);
    let token = format!("?token={}", srv.token);
    let mut drivers = Vec::new();
    for _ in limits::TOKENLESS_VIEWERS..limits::VIEWERS {
        let ws = ws_from(loopback(3), addr, &token).await.expect("a token holder in the reserved seats");
        drivers.push(tokio::spawn(read_until_close(ws)));
    }
    let ws = ws_from(loopback(3), addr, &token).await.expect("a token holder is seated on a full server");
    drivers.push(tokio::spawn(read_until_close(ws)));
    eventually(Duration::from_secs(5), "one tokenless viewer closed", || {
        watchers.iter().filter(|w| w.is_finished()).count() == 1
    })
    .await;
    let closed = watchers.iter().position(|w| w.is_finished()).unwrap();
    assert_eq!(closed, limits::TOKENLESS_VIEWERS - 1, "the tokenless viewer that joined last gives its seat");
    assert_eq!(watchers.remove(closed).await.unwrap(), Some(1013));
    assert_eq!(srv.viewers.count(), (limits::VIEWERS - limits::TOKENLESS_VIEWERS + 1, limits::TOKENLESS_VIEWERS - 1));
    assert_eq!(refused_status(ws_from(loopback(2), addr, "").await), 503, "a full server takes no tokenless viewer");
    for task in watchers.iter().chain(&drivers) {
        task.abort();
    }
}

/// What idle and slow sockets get: past [`CONNECTIONS_PER_PEER`] from one address they are closed
/// at once; within it, a socket that sends no request head, one that sends it a byte a second
/// (slowloris) and a kept-alive connection idle after its request are all closed after
/// [`HEADER_READ_TIMEOUT`]; meanwhile a viewer from another address streams on, and after the
/// attack the address is served again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_slow_and_excess_connections_are_closed() {
    let srv = server("timeouts").await;
    let addr = srv.addr;
    let start = Instant::now();
    let mut idle = Vec::new();
    for _ in 0..CONNECTIONS_PER_PEER + 8 {
        idle.push(tcp_from(loopback(2), addr).await);
    }
    // A socket closed by the server reads end-of-file; an open one has nothing to read.
    let mut open = Vec::new();
    let mut closed_at_once = 0;
    for mut socket in idle {
        let mut byte = [0u8; 1];
        match tokio::time::timeout(Duration::from_millis(200), socket.read(&mut byte)).await {
            Ok(Ok(0)) | Ok(Err(_)) => closed_at_once += 1,
            Ok(Ok(_)) => panic!("an idle socket got data"),
            Err(_) => open.push(socket),
        }
    }
    assert_eq!(closed_at_once, 8, "the connections past the per-address cap");
    let slowloris = tokio::spawn(async move {
        let socket = tcp_from(loopback(3), addr).await;
        let (mut read, mut write) = socket.into_split();
        let t0 = Instant::now();
        let writer = tokio::spawn(async move {
            let _ = write.write_all(b"GET / HTTP/1.1\r\n").await;
            while write.write_all(b"X").await.is_ok() {
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        });
        let mut buf = [0u8; 64];
        let _ = tokio::time::timeout(Duration::from_secs(30), read.read(&mut buf)).await;
        writer.abort();
        t0.elapsed()
    });
    let kept_alive = tokio::spawn(async move {
        let mut socket = tcp_from(loopback(4), addr).await;
        socket.write_all(format!("GET /api/stats HTTP/1.1\r\nHost: {addr}\r\n\r\n").as_bytes()).await.unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        let mut answered = None;
        loop {
            match tokio::time::timeout(Duration::from_secs(30), socket.read(&mut buf)).await {
                Ok(Ok(0)) | Ok(Err(_)) | Err(_) => break,
                Ok(Ok(n)) => {
                    got.extend_from_slice(&buf[..n]);
                    answered.get_or_insert_with(Instant::now);
                }
            }
        }
        assert!(String::from_utf8_lossy(&got).starts_with("HTTP/1.1 200"), "{}", String::from_utf8_lossy(&got));
        answered.unwrap().elapsed()
    });
    // A viewer from 127.0.0.1 streams through the attack.
    let mut viewer = ws_from(loopback(1), addr, "").await.expect("a viewer from another address");
    let mut frames = 0;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        if let Some(Ok(Message::Text(t))) = viewer.next().await {
            frames += usize::from(t.contains("\"type\":\"state\""));
        }
    }
    assert!(frames >= 80, "the viewer got {frames} frames in 2 s during the attack");
    let mut idle_closed = Vec::new();
    for mut socket in open {
        let mut byte = [0u8; 1];
        let r = tokio::time::timeout(Duration::from_secs(30), socket.read(&mut byte)).await;
        assert!(matches!(r, Ok(Ok(0)) | Ok(Err(_))), "an idle socket was never closed");
        idle_closed.push(start.elapsed());
    }
    let slowloris = slowloris.await.unwrap();
    let kept_alive = kept_alive.await.unwrap();
    let last_idle = idle_closed.iter().max().unwrap();
    eprintln!(
        "closed at once: {closed_at_once}; idle sockets closed by {:.1} s, slowloris after {:.1} s, idle keep-alive {:.1} s after its answer",
        last_idle.as_secs_f64(),
        slowloris.as_secs_f64(),
        kept_alive.as_secs_f64()
    );
    let timeout = HEADER_READ_TIMEOUT.as_secs_f64();
    for (what, t) in [("idle", *last_idle), ("slowloris", slowloris), ("kept-alive", kept_alive)] {
        assert!(t.as_secs_f64() > timeout - 0.5 && t.as_secs_f64() < timeout + 3.0, "{what} closed after {t:?}");
    }
    let again = ws_from(loopback(2), addr, "").await;
    assert!(again.is_ok(), "the address is served again once its sockets are gone");
}

/// Wrong tokens from one address: five are seated read-only (and logged), the sixth is refused
/// with 429 and a Retry-After — even when it is the right token, so a throttled guess learns
/// nothing; the right token from another address still drives.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_tokens_are_throttled_per_address() {
    let srv = server("guesses").await;
    let addr = srv.addr;
    for k in 0..fame::serve::access::FAILED_TOKEN_BURST as usize {
        let mut ws =
            ws_from(loopback(5), addr, &format!("?token=guess-{k:04}")).await.expect("a wrong token: read-only");
        let _hello = ws.next().await;
        let access: Value = match ws.next().await {
            Some(Ok(Message::Text(t))) => serde_json::from_str(&t).unwrap(),
            other => panic!("{other:?}"),
        };
        assert_eq!(access["control"], false);
    }
    let refused = ws_from(loopback(5), addr, "?token=guess-9999").await;
    match refused {
        Err(tungstenite::Error::Http(response)) => {
            assert_eq!(response.status(), 429);
            let retry: u64 = response.headers()["retry-after"].to_str().unwrap().parse().unwrap();
            assert!((1..=10).contains(&retry), "Retry-After {retry}");
        }
        other => panic!("the sixth guess was not throttled: {:?}", other.map(|_| ())),
    }
    let right = format!("?token={}", srv.token);
    assert_eq!(refused_status(ws_from(loopback(5), addr, &right).await), 429, "throttled before comparing");
    // A viewer without a token is no guess: still seated.
    assert!(ws_from(loopback(5), addr, "").await.is_ok());
    let mut driver = ws_from(loopback(1), addr, &right).await.expect("the token from another address");
    let _hello = driver.next().await;
    match driver.next().await {
        Some(Ok(Message::Text(t))) => assert!(t.contains("\"control\":true"), "{t}"),
        other => panic!("{other:?}"),
    }
}

/// `/recordings/` serves the recordings this server wrote and nothing else from the folder; a
/// recording that cannot start is an error reply that names no path on the server.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_this_servers_recordings_are_served() {
    let srv = server("files").await;
    let folder = tmp("recordings-files");
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::write(folder.join("notes.txt"), "private").unwrap();
    let addr = srv.addr;
    assert_eq!(http_get(addr, "/recordings/notes.txt").await.0, 404, "a file the server did not write");
    let mut driver = ws::Client::connect(&srv).await;
    driver.ok(serde_json::json!({"type": "record", "enabled": true})).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    driver.ok(serde_json::json!({"type": "record", "enabled": false})).await;
    let saved = loop {
        let m = driver.next_message().await;
        if m["event"] == "recording_saved" {
            break m;
        }
    };
    let url = saved["url"].as_str().unwrap().to_string();
    let (status, bytes) = http_get(addr, &url).await;
    assert_eq!(status, 200, "{url}");
    assert!(bytes > 1000, "{bytes} bytes");
    assert_eq!(srv.robot.saved_recordings(), [saved["file"].as_str().unwrap()]);
    assert_eq!(http_get(addr, "/recordings/notes.txt").await.0, 404);

    // A folder that cannot be made (a file is in its way): an error, no path in it.
    std::fs::write(tmp("not-a-folder"), "x").unwrap();
    let blocked =
        start(&ServeOptions::loopback(tmp("no-policies"), tmp("not-a-folder").join("recordings"))).await.unwrap();
    let mut driver = ws::Client::connect(&blocked).await;
    let reply = driver.request(serde_json::json!({"type": "record", "enabled": true})).await;
    assert_eq!(reply["type"], "error", "{reply}");
    let message = reply["message"].as_str().unwrap();
    assert!(message.contains("recordings folder") && !message.contains('/'), "{message}");
}

/// A GET of `path`: the status and the response's length in bytes.
async fn http_get(addr: SocketAddr, path: &str) -> (u16, usize) {
    let mut socket = TcpStream::connect(addr).await.unwrap();
    socket
        .write_all(format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut response = Vec::new();
    socket.read_to_end(&mut response).await.unwrap();
    let status: u16 = String::from_utf8_lossy(&response[9..12]).parse().unwrap();
    (status, response.len())
}

/// A client's close frame is answered with a close frame of the same code (RFC 6455, 5.5.1),
/// not by dropping the connection.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn close_frames_are_answered_in_kind() {
    let srv = server("close").await;
    let mut ws = ws_from(loopback(1), srv.addr, "").await.unwrap();
    ws.send(Message::Close(Some(tungstenite::protocol::CloseFrame {
        code: tungstenite::protocol::frame::coding::CloseCode::Normal,
        reason: "bye".into(),
    })))
    .await
    .unwrap();
    let answer = tokio::time::timeout(Duration::from_secs(3), async {
        while let Some(m) = ws.next().await {
            match m {
                Ok(Message::Close(frame)) => return frame.map(|f| u16::from(f.code)),
                Ok(_) => {}
                Err(e) => panic!("the connection broke instead: {e}"),
            }
        }
        None
    })
    .await
    .expect("an answer within 3 s");
    assert_eq!(answer, Some(1000));
}

/// Every refusal is logged once per event as a JSON line on stderr (`--log-format json`), a
/// flood of one kind at most [`EVENTS_PER_WINDOW`](fame::serve::audit::EVENTS_PER_WINDOW) lines
/// a window; the token never appears in the log; and the token read from `--token-file`.
#[test]
fn security_events_are_logged_as_json_lines() {
    use std::io::{BufRead, Read, Write};
    let token_file = tmp("token-file");
    std::fs::write(&token_file, "file-token-1234\n").unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_fame"))
        .args(["serve", "--addr", "127.0.0.1:0", "--log-format", "json", "--token-file"])
        .arg(&token_file)
        .arg("--policies")
        .arg(tmp("no-policies"))
        .arg("--recordings")
        .arg(tmp("recordings-log"))
        .env_remove("FAME_TOKEN")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut banner = String::new();
    stdout.read_line(&mut banner).unwrap();
    assert!(banner.contains("?token=file-token-1234"), "{banner}");
    let addr: SocketAddr = banner.split("http://").nth(1).unwrap().split('/').next().unwrap().parse().unwrap();
    let raw = |request: String| {
        let mut s = std::net::TcpStream::connect(addr).unwrap();
        s.write_all(request.as_bytes()).unwrap();
        let mut out = String::new();
        let _ = s.read_to_string(&mut out);
        out
    };
    for _ in 0..50 {
        let out = raw("GET / HTTP/1.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n".into());
        assert!(out.starts_with("HTTP/1.1 403"), "{out}");
    }
    let ws = |query: &str, origin: &str| {
        format!(
            "GET /ws{query} HTTP/1.1\r\nHost: {addr}\r\n{origin}Upgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )
    };
    assert!(raw(ws("", "Origin: http://evil.example\r\n")).starts_with("HTTP/1.1 403"));
    let mut wrong = std::net::TcpStream::connect(addr).unwrap();
    wrong.write_all(ws("?token=not-the-token", "").as_bytes()).unwrap();
    let mut head = [0u8; 12];
    wrong.read_exact(&mut head).unwrap();
    assert_eq!(&head, b"HTTP/1.1 101");
    drop(wrong);
    std::thread::sleep(Duration::from_millis(500));
    child.kill().unwrap();
    let mut log = String::new();
    child.stderr.take().unwrap().read_to_string(&mut log).unwrap();
    let _ = child.wait();
    let events: Vec<Value> = log
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|v| v["target"] == "fame::security")
        .collect();
    let count = |kind: &str| events.iter().filter(|e| e["event"] == kind).count();
    eprintln!(
        "{} security lines: host_refused {}, origin_refused {}, token_refused {}, viewer_joined {}, viewer_left {}",
        events.len(),
        count("host_refused"),
        count("origin_refused"),
        count("token_refused"),
        count("viewer_joined"),
        count("viewer_left")
    );
    assert_eq!(count("host_refused"), fame::serve::audit::EVENTS_PER_WINDOW as usize, "50 refusals, throttled");
    assert_eq!(count("origin_refused"), 1);
    assert_eq!(count("token_refused"), 1);
    assert!(count("viewer_joined") >= 1 && count("viewer_left") >= 1, "{log}");
    let refused = events.iter().find(|e| e["event"] == "origin_refused").unwrap();
    assert_eq!(refused["peer"], "127.0.0.1");
    assert_eq!(refused["level"], "WARN");
    assert!(refused["timestamp"].is_string());
    assert!(!log.contains("file-token-1234"), "the token reached the log");
}

/// HTTPS and WSS with a self-signed certificate made by `openssl`: the page, the API and the
/// WebSocket work through TLS for a client that trusts the certificate; plain HTTP to the port
/// gets no page.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn https_and_wss_with_a_self_signed_certificate() {
    use rustls_pki_types::pem::PemObject;
    let dir = tmp("tls");
    std::fs::create_dir_all(&dir).unwrap();
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    // A server's certificate, not a CA's (rustls refuses a CA certificate as the server's own).
    let config = dir.join("openssl.cnf");
    std::fs::write(
        &config,
        "[req]\ndistinguished_name = dn\n[dn]\n[server]\nbasicConstraints = critical,CA:FALSE\n\
         subjectAltName = DNS:localhost,IP:127.0.0.1\nkeyUsage = critical,digitalSignature\nextendedKeyUsage = serverAuth\n",
    )
    .unwrap();
    let made = std::process::Command::new("openssl")
        .args(["req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "2"])
        .args(["-subj", "/CN=localhost", "-extensions", "server", "-config"])
        .arg(&config)
        .arg("-keyout")
        .arg(&key)
        .arg("-out")
        .arg(&cert)
        .output()
        .expect("openssl (Debian's openssl package) makes the test certificate");
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let mut options = ServeOptions::loopback(tmp("no-policies"), tmp("recordings-tls"));
    options.tls = Some((cert.clone(), key.clone()));
    let srv = start(&options).await.unwrap();
    assert!(srv.control_url().starts_with("https://"), "{}", srv.control_url());
    let mut roots = tokio_rustls::rustls::RootCertStore::empty();
    roots.add(rustls_pki_types::CertificateDer::from_pem_file(&cert).unwrap()).unwrap();
    let provider = std::sync::Arc::new(tokio_rustls::rustls::crypto::aws_lc_rs::default_provider());
    let config = tokio_rustls::rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let connector = tokio_rustls::TlsConnector::from(std::sync::Arc::new(config));
    let name = rustls_pki_types::ServerName::try_from("localhost").unwrap();
    let port = srv.addr.port();
    let tls =
        connector.connect(name.clone(), TcpStream::connect(srv.addr).await.unwrap()).await.expect("TLS handshake");
    let mut tls = tls;
    tls.write_all(format!("GET /api/hello HTTP/1.1\r\nHost: localhost:{port}\r\nConnection: close\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut response = Vec::new();
    tls.read_to_end(&mut response).await.unwrap_or_default();
    let text = String::from_utf8_lossy(&response);
    assert!(
        text.starts_with("HTTP/1.1 200") && text.contains("\"type\":\"hello\""),
        "{}",
        &text[..text.len().min(200)]
    );
    let tls = connector.connect(name, TcpStream::connect(srv.addr).await.unwrap()).await.unwrap();
    let url = format!("wss://localhost:{port}/ws?token={}", srv.token);
    let (mut ws, _) = tokio_tungstenite::client_async(url, tls).await.expect("a WebSocket over TLS");
    let mut types = Vec::new();
    while types.len() < 3 {
        if let Some(Ok(Message::Text(t))) = ws.next().await {
            types.push(serde_json::from_str::<Value>(&t).unwrap()["type"].as_str().unwrap().to_string());
        }
    }
    assert_eq!(types, ["hello", "access", "history"]);
    // Plain HTTP to the TLS port: no page comes back.
    let mut plain = TcpStream::connect(srv.addr).await.unwrap();
    plain.write_all(format!("GET / HTTP/1.1\r\nHost: localhost:{port}\r\n\r\n").as_bytes()).await.unwrap();
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(5), plain.read_to_end(&mut out)).await;
    assert!(!String::from_utf8_lossy(&out).contains("<html"), "a page over plain HTTP");
}

/// The text messages of `ws` for `limit`, parsed.
async fn messages_for(ws: &mut Ws, limit: Duration) -> Vec<Value> {
    let mut out = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        match tokio::time::timeout(limit.saturating_sub(t0.elapsed()), ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => out.push(serde_json::from_str(&t).unwrap()),
            Ok(Some(Ok(_))) => {}
            _ => break,
        }
    }
    out
}

/// A viewer that joins 12 s into a session gets those 12 s at once, right after `hello` and
/// `access`: one `history` message of every fifth frame, in order; twenty viewers joining one
/// after another leave the 50 Hz loop's period as it was.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_viewer_gets_what_happened_before_at_once() {
    let srv = server("history").await;
    tokio::time::sleep(Duration::from_secs(12)).await;
    let t0 = Instant::now();
    let mut ws = ws_from(loopback(1), srv.addr, "").await.unwrap();
    let mut first = Vec::new();
    while first.len() < 3 {
        if let Some(Ok(Message::Text(t))) = ws.next().await {
            first.push((t.len(), serde_json::from_str::<Value>(&t).unwrap()));
        }
    }
    let took = t0.elapsed();
    let types: Vec<&str> = first.iter().map(|(_, m)| m["type"].as_str().unwrap()).collect();
    assert_eq!(types, ["hello", "access", "history"]);
    let (bytes, history) = &first[2];
    let frames = history["frames"].as_array().unwrap();
    let times: Vec<f64> = frames.iter().map(|f| f["time_s"].as_f64().unwrap()).collect();
    let span = times.last().unwrap() - times[0];
    eprintln!(
        "backlog: {} frames spanning {span:.1} s, {:.0} kB, received {:.0} ms after connecting",
        frames.len(),
        *bytes as f64 / 1e3,
        took.as_secs_f64() * 1e3
    );
    assert!(span >= 11.0, "the backlog spans {span} s");
    assert!((110..=125).contains(&frames.len()), "{} frames for 12 s at 10 Hz", frames.len());
    assert!(times.windows(2).all(|w| (w[1] - w[0] - 0.1).abs() < 0.03), "every fifth frame, in order");
    assert!(frames.iter().all(|f| f["type"] == "state"));
    let live = messages_for(&mut ws, Duration::from_millis(300)).await;
    let newest =
        live.iter().filter(|m| m["type"] == "state").map(|m| m["time_s"].as_f64().unwrap()).fold(0.0, f64::max);
    assert!(newest >= *times.last().unwrap(), "the live stream goes on from the backlog");
    let before = srv.robot.timing();
    for _ in 0..20 {
        let mut v = ws_from(loopback(2), srv.addr, "").await.unwrap();
        let _ = messages_for(&mut v, Duration::from_millis(150)).await;
    }
    let after = srv.robot.timing();
    eprintln!(
        "loop period p99 {:.1} ms before, {:.1} ms after 20 late viewers",
        before.period_p99_us / 1e3,
        after.period_p99_us / 1e3
    );
    assert!(after.period_p99_us < 25_000.0, "loop period p99 {} µs", after.period_p99_us);
}

/// A viewer that stops reading for 6 s (a background tab) is kept — frames skipped meanwhile,
/// one held for it — and when it reads again it is sent the history it missed; a watching viewer
/// gets 30 s before it is dropped as dead.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_viewer_that_pauses_is_kept_and_sent_what_it_missed() {
    let srv = server("pause").await;
    // A small receive buffer, so that the pause shows as a closed window within a second (on
    // loopback the kernel would otherwise buffer megabytes of frames for the viewer).
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    let tcp = socket.connect(srv.addr).await.unwrap();
    let (mut ws, _) = tokio_tungstenite::client_async(format!("ws://{}/ws", srv.addr), tcp).await.unwrap();
    let _ = messages_for(&mut ws, Duration::from_millis(500)).await;
    tokio::time::sleep(Duration::from_secs(6)).await;
    assert_eq!(srv.viewers.total(), 1, "the pausing viewer keeps its seat");
    let after = messages_for(&mut ws, Duration::from_secs(3)).await;
    let history = after.iter().find(|m| m["type"] == "history").expect("the history it missed");
    let frames = history["frames"].as_array().unwrap();
    let span = frames.last().unwrap()["time_s"].as_f64().unwrap() - frames[0]["time_s"].as_f64().unwrap();
    eprintln!("after a 6 s pause: {} messages, a backlog of {} frames spanning {span:.1} s", after.len(), frames.len());
    assert!(span >= 5.0, "the backlog spans {span} s");
    assert_eq!(fame::serve::http::VIEWER_DEAD_AFTER, Duration::from_secs(30));
    assert_eq!(fame::serve::http::viewer_dead_after(true, true), Duration::from_secs(3), "a real robot's driver");
}
