//! `fame serve` against a client that breaks the WebSocket rules, spoken byte by byte over a raw
//! loopback TCP socket (a well-behaved library would refuse to send these): invalid UTF-8, an
//! oversized message and a frame header claiming 2^62 (or 16 Mi) bytes each get a close frame with the RFC
//! 6455 code and a reason; a client that sends without ever reading its replies is stopped being
//! read (TCP pushes back on it) instead of growing the server's memory.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use fame::serve::{ServeOptions, start};

async fn server() -> fame::serve::Server {
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    start(&ServeOptions::loopback(tmp.join("no-policies"), tmp.join("recordings-hostile")))
        .await
        .expect("server starts")
}

/// A WebSocket connection after the handshake, as raw TCP.
fn connect(addr: SocketAddr) -> TcpStream {
    let mut socket = TcpStream::connect(addr).unwrap();
    socket.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        socket,
        "GET /ws HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    .unwrap();
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        socket.read_exact(&mut byte).unwrap();
        head.push(byte[0]);
    }
    assert!(String::from_utf8_lossy(&head).starts_with("HTTP/1.1 101"), "{}", String::from_utf8_lossy(&head));
    socket
}

/// A client frame (FIN set, masked with a zero key, so the payload goes as is); `claimed_len`
/// overrides the length field.
fn frame(opcode: u8, payload: &[u8], claimed_len: Option<u64>) -> Vec<u8> {
    let len = claimed_len.unwrap_or(payload.len() as u64);
    let mut out = vec![0x80 | opcode];
    if len < 126 {
        out.push(0x80 | len as u8);
    } else if len < 65536 {
        out.push(0x80 | 126);
        out.extend_from_slice(&(len as u16).to_be_bytes());
    } else {
        out.push(0x80 | 127);
        out.extend_from_slice(&len.to_be_bytes());
    }
    out.extend_from_slice(&[0, 0, 0, 0]);
    out.extend_from_slice(payload);
    out
}

/// Reads server frames until a close frame; its code and reason.
fn read_close(socket: &mut TcpStream) -> (u16, String) {
    read_close_within(socket, Duration::from_secs(30))
}

/// Reads server frames (state frames among them) until a close frame, for at most `limit`.
fn read_close_within(socket: &mut TcpStream, limit: Duration) -> (u16, String) {
    let start = Instant::now();
    loop {
        assert!(start.elapsed() < limit, "no close frame within {limit:?}");
        let mut head = [0u8; 2];
        socket.read_exact(&mut head).expect("a close frame before the connection ends");
        let len = match head[1] & 0x7f {
            126 => {
                let mut b = [0u8; 2];
                socket.read_exact(&mut b).unwrap();
                u16::from_be_bytes(b) as usize
            }
            127 => {
                let mut b = [0u8; 8];
                socket.read_exact(&mut b).unwrap();
                u64::from_be_bytes(b) as usize
            }
            n => n as usize,
        };
        let mut payload = vec![0u8; len];
        socket.read_exact(&mut payload).unwrap();
        if head[0] & 0x0f == 0x8 {
            assert!(payload.len() >= 2, "a close frame with a code");
            return (u16::from_be_bytes([payload[0], payload[1]]), String::from_utf8_lossy(&payload[2..]).into());
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn broken_messages_get_a_close_frame_with_the_reason() {
    let srv = server().await;
    let addr = srv.addr;
    tokio::task::spawn_blocking(move || {
        // Invalid UTF-8 in a text message: 1007.
        let mut s = connect(addr);
        s.write_all(&frame(0x1, &[0x7b, 0xff, 0xfe, 0x7d], None)).unwrap();
        let (code, reason) = read_close(&mut s);
        assert_eq!(code, 1007, "{reason}");
        assert!(reason.contains("UTF-8"), "{reason}");
        // A message over the size limit (64 KiB): 1009.
        let mut s = connect(addr);
        s.write_all(&frame(0x1, &vec![b' '; 70 * 1024], None)).unwrap();
        let (code, reason) = read_close(&mut s);
        assert_eq!(code, 1009, "{reason}");
        // A frame header claiming 2^62 bytes, with none of them sent: 1009 at once.
        let mut s = connect(addr);
        s.write_all(&frame(0x1, &[], Some(1 << 62))).unwrap();
        let (code, reason) = read_close(&mut s);
        assert_eq!(code, 1009, "{reason}");
        // The server still serves a well-formed client.
        let mut s = connect(addr);
        s.write_all(&frame(0x1, br#"{"type":"clear_forces"}"#, None)).unwrap();
        let mut buf = [0u8; 256];
        assert!(s.read(&mut buf).unwrap() > 0);
    })
    .await
    .unwrap();
}

/// A client that writes small messages as fast as it can and never reads: each gets a reply four
/// times its size; once the client's receive buffer and the reply queue are full the server stops
/// reading it, so the client's writes block (within a few MB of socket buffers) instead of the
/// server queueing a reply for each of a million messages.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_never_reads_is_pushed_back() {
    let srv = server().await;
    let addr = srv.addr;
    tokio::task::spawn_blocking(move || {
        let mut s = connect(addr);
        s.set_nonblocking(true).unwrap();
        // Valid JSON the parser refuses (an unknown type): each gets an error reply.
        let message = frame(0x1, br#"{"type":"nope"}"#, None);
        let (mut sent_bytes, mut blocked_since) = (0usize, None::<Instant>);
        let start = Instant::now();
        let mut pending: &[u8] = &[];
        let mut owned;
        while start.elapsed() < Duration::from_secs(20) {
            if pending.is_empty() {
                owned = message.clone();
                pending = &owned[..];
                if sent_bytes > 1_000_000 * message.len() {
                    break;
                }
            }
            match s.write(pending) {
                Ok(n) => {
                    sent_bytes += n;
                    pending = &pending[n..];
                    blocked_since = None;
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    let since = *blocked_since.get_or_insert_with(Instant::now);
                    // Blocked for 2 s on end: the server has stopped reading this client.
                    if since.elapsed() > Duration::from_secs(2) {
                        eprintln!("pushed back after {:.1} MB", sent_bytes as f64 / 1e6);
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                // Blocked, then reset: the server stopped reading and then dropped the client
                // (its send timeout, 3 s, can fire first on a loaded machine). Pushed back too.
                Err(e) if e.kind() == ErrorKind::ConnectionReset && blocked_since.is_some() => {
                    eprintln!("dropped while blocked, after {:.1} MB", sent_bytes as f64 / 1e6);
                    return;
                }
                Err(e) => panic!("write failed: {e}"),
            }
        }
        panic!("the server kept reading a client that never reads: {:.1} MB accepted", sent_bytes as f64 / 1e6);
    })
    .await
    .unwrap();
}

/// A viewer that connects and then never reads anything holds its seat only until the frames it
/// does not take have filled the socket buffers and the connection has made no progress for its
/// dead-connection limit (30 s for a watching viewer: TCP's user timeout and the send's own
/// timeout; a real robot's driver gets 3 s): then the server drops it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_viewer_is_let_go() {
    let srv = server().await;
    let addr = srv.addr;
    let viewers = srv.viewers.clone();
    let start = Instant::now();
    let socket = tokio::task::spawn_blocking(move || connect(addr)).await.unwrap();
    while viewers.total() == 0 {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // Never read; wait for the server to give up (the buffers take some seconds of frames).
    while viewers.total() != 0 {
        assert!(start.elapsed() < Duration::from_secs(90), "the stalled viewer still holds its seat");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    eprintln!("stalled viewer dropped after {:.1} s", start.elapsed().as_secs_f64());
    assert!(start.elapsed() >= fame::serve::http::VIEWER_DEAD_AFTER, "dropped before its limit");
    drop(socket);
}

fn resident_mb() -> f64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("Linux /proc");
    statm.split_whitespace().nth(1).unwrap().parse::<f64>().unwrap() * 4096.0 / 1e6
}

/// A frame header declaring 16 MiB (within tungstenite's default frame limit, past the server's
/// 64 KiB) is refused at the header: 1009 comes back before any of its payload is sent, so eight
/// such connections sending 4 MiB each cost the server nothing (while the limit was checked only
/// after a whole frame had been read, eight held 47 → 171 MB of resident memory, issue 44; with
/// the header check removed this test fails: no close frame comes).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_past_the_limit_is_refused_at_its_header() {
    let srv = server().await;
    let addr = srv.addr;
    let before_mb = resident_mb();
    let grew_mb = tokio::task::spawn_blocking(move || {
        let mut sockets: Vec<TcpStream> = (0..8).map(|_| connect(addr)).collect();
        for s in &mut sockets {
            s.write_all(&frame(0x1, &[], Some(16 << 20))).unwrap();
            let (code, reason) = read_close_within(s, Duration::from_secs(3));
            assert_eq!(code, 1009, "{reason}");
        }
        // Whatever of the payload still goes in is not kept.
        let chunk = vec![b' '; 64 * 1024];
        for s in &mut sockets {
            s.set_write_timeout(Some(Duration::from_millis(200))).unwrap();
            for _ in 0..64 {
                if s.write_all(&chunk).is_err() {
                    break;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(300));
        let grew = resident_mb() - before_mb;
        drop(sockets);
        grew
    })
    .await
    .unwrap();
    eprintln!("resident memory grew {grew_mb:.1} MB with 8 connections declaring 16 MiB frames");
    assert!(grew_mb < 16.0, "resident memory grew {grew_mb:.1} MB");
}
