//! A bounded fuzz run of `fame serve` over loopback: 10,000 generated hostile messages from ten
//! controlling connections (random JSON, wrong types, huge and tiny numbers, NaN and infinities
//! spelled every way JSON does not allow, deep nesting, strings over the message limit, unknown
//! types, binary frames, mutated valid commands). Every message gets a reply (an error or an ack,
//! with its clamp warnings), nothing panics, and a viewer watching throughout keeps its frames
//! while the loop keeps its period. The generator is seeded: a failure reproduces.
//!
//! Left out of the mutated commands: `probe` and `record`, which start minutes of background work
//! (their limits are tested in tests/serve.rs and tests/rerun.rs).

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use fame::serve::{ServeOptions, start};
use futures_util::{SinkExt, StreamExt};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

#[path = "common/ws.rs"]
mod ws;

static PANICS: AtomicUsize = AtomicUsize::new(0);

/// Every message type but the two that start background work.
fn types() -> Vec<&'static str> {
    fame::serve::protocol::MESSAGE_TYPES.iter().copied().filter(|t| !["probe", "record"].contains(t)).collect()
}

fn number(rng: &mut StdRng) -> Value {
    match rng.random_range(0..8) {
        0 => json!(1e308),
        1 => json!(-1e308),
        2 => json!(5e-324),
        3 => json!(u64::MAX),
        4 => json!(i64::MIN),
        5 => json!(0),
        6 => json!(rng.random_range(-1e6..1e6)),
        _ => json!(rng.random_range(-2.0..2.0)),
    }
}

fn value(rng: &mut StdRng, depth: usize) -> Value {
    match rng.random_range(0..if depth > 3 { 5 } else { 8 }) {
        0 => Value::Null,
        1 => json!(rng.random_bool(0.5)),
        2 | 3 => number(rng),
        4 => json!(["left", "right", "both", "C3", "fame", "", "\u{0}", "é🙂"][rng.random_range(0..8)]),
        5 => Value::Array((0..rng.random_range(0..20)).map(|_| value(rng, depth + 1)).collect()),
        _ => {
            let keys =
                ["type", "hand", "force", "q", "name", "value", "velocity", "position", "enabled", "id", "hands"];
            Value::Object(
                (0..rng.random_range(0..6))
                    .map(|_| (keys[rng.random_range(0..keys.len())].to_string(), value(rng, depth + 1)))
                    .collect(),
            )
        }
    }
}

/// One hostile message: text, or a binary frame.
fn hostile(rng: &mut StdRng) -> Message {
    // One in twenty takes the controlling seat: the ten fuzzers pass it around, so each one's
    // commands reach the robot part of the time and are refused (with a clear error) otherwise.
    if rng.random_range(0..20) == 0 {
        return Message::Text(r#"{"type":"take_over"}"#.into());
    }
    let types = types();
    let kind = types[rng.random_range(0..types.len())];
    let text = match rng.random_range(0..10) {
        // Random JSON of any shape.
        0 => value(rng, 0).to_string(),
        // A known type with random fields.
        1 | 2 => {
            let mut v = value(rng, 1);
            if !v.is_object() {
                v = json!({});
            }
            v["type"] = json!(kind);
            v.to_string()
        }
        // A plausible command with one field mutated.
        3 | 4 => {
            let mut v = match kind {
                "force" => json!({"type": kind, "hand": "left", "force": [1.0, 2.0, 3.0]}),
                "hand_target" => json!({"type": kind, "hand": "right", "position": [0.3, -0.2, 1.0]}),
                "joint" => json!({"type": kind, "name": "left_elbow_joint", "value": 0.2}),
                "push" => json!({"type": kind, "velocity": [0.1, 0.0, 0.0]}),
                "step" => json!({"type": kind, "ticks": 3}),
                "load" => json!({"type": kind, "hands": "both", "mass_kg": 2.0}),
                _ => json!({"type": kind, "value": 0.5, "name": "C1", "enabled": true}),
            };
            let field =
                ["force", "position", "value", "velocity", "ticks", "mass_kg", "hand", "name"][rng.random_range(0..8)];
            v[field] = value(rng, 2);
            v.to_string()
        }
        // Non-finite numbers spelled as JS would write them, and overflowing literals.
        5 => {
            let bad =
                ["NaN", "-NaN", "Infinity", "-Infinity", "inf", "1e999", "-1e999", "0x10", "+1", ".5", "1.", "--1"];
            format!(
                r#"{{"type":"{kind}","value":{},"force":[{},0,0]}}"#,
                bad[rng.random_range(0..bad.len())],
                bad[rng.random_range(0..bad.len())]
            )
        }
        // Deep nesting.
        6 => {
            let depth = rng.random_range(100..5000);
            format!(r#"{{"type":"{kind}","q":{}{}}}"#, "[".repeat(depth), "]".repeat(depth))
        }
        // A string over the protocol's 16 KiB limit (but under the WebSocket's 64 KiB).
        7 => format!(r#"{{"type":"{kind}","name":"{}"}}"#, "x".repeat(rng.random_range(17_000..60_000))),
        // Torn JSON.
        8 => {
            let full = json!({"type": kind, "hand": "left", "force": [1, 2, 3]}).to_string();
            full[..rng.random_range(0..full.len())].to_string()
        }
        _ => {
            return Message::Binary(
                (0..rng.random_range(0..64)).map(|_| rng.random::<u8>()).collect::<Vec<u8>>().into(),
            );
        }
    };
    Message::Text(text.into())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ten_thousand_hostile_messages_each_get_a_reply_and_nothing_breaks() {
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        PANICS.fetch_add(1, Ordering::SeqCst);
        default_hook(info);
    }));
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let srv = start(&ServeOptions::loopback(tmp.join("no-policies"), tmp.join("recordings-fuzz"))).await.unwrap();
    let mut watcher = ws::Client::connect_read_only(&srv).await;
    let start_time = Instant::now();
    let mut fuzzers = Vec::new();
    for connection in 0..10u64 {
        let url = format!("ws://{}/ws?token={}", srv.addr, srv.token);
        fuzzers.push(tokio::spawn(async move {
            let mut rng = StdRng::seed_from_u64(20261215 + connection);
            let mut client = ws::Client::connect_url(&url, true).await;
            let (mut replies, mut warnings) = (0usize, 0usize);
            for k in 0..1000 {
                let message = hostile(&mut rng);
                let shown = match &message {
                    Message::Text(t) => t.chars().take(120).collect::<String>(),
                    _ => "<binary>".into(),
                };
                client.socket.send(message).await.unwrap();
                // Under the per-connection rate (200/s): the replies here are the parser's and the
                // session's, not the rate limiter's.
                tokio::time::sleep(Duration::from_millis(5)).await;
                let reply = loop {
                    let m = tokio::time::timeout(Duration::from_secs(10), client.socket.next())
                        .await
                        .unwrap_or_else(|_| panic!("connection {connection}, message {k}: no reply to {shown}"))
                        .expect("open")
                        .unwrap_or_else(|e| panic!("connection {connection}, message {k} ({shown}): {e}"));
                    if let Message::Text(t) = m {
                        let v: Value = serde_json::from_str(&t).unwrap();
                        if v["type"] == "ack" || v["type"] == "error" {
                            break v;
                        }
                    }
                };
                if reply["type"] == "error" {
                    let why = reply["message"].as_str().unwrap_or("");
                    assert!(!why.is_empty() && !why.contains("messages/s"), "{shown} -> {reply}");
                } else {
                    warnings += reply["warnings"].as_array().map_or(0, |w| w.len());
                }
                replies += 1;
            }
            (replies, warnings)
        }));
    }
    // The watcher counts frames while the fuzzers run.
    let mut frames = 0usize;
    let mut worst_period_us: f64 = 0.0;
    while !fuzzers.iter().all(|f| f.is_finished()) {
        let m = watcher.next_message().await;
        if m["type"] == "state" {
            frames += 1;
            worst_period_us = worst_period_us.max(m["loop_period_us"].as_f64().unwrap());
        }
    }
    let elapsed = start_time.elapsed().as_secs_f64();
    let (mut replies, mut warnings) = (0, 0);
    for f in fuzzers {
        let (r, w) = f.await.unwrap();
        replies += r;
        warnings += w;
    }
    let timing = srv.robot.timing();
    eprintln!(
        "{replies} replies ({warnings} clamp warnings) in {elapsed:.1} s; watcher {:.1} frames/s; loop period p99 {:.0} µs, worst seen {worst_period_us:.0} µs",
        frames as f64 / elapsed,
        timing.period_p99_us
    );
    assert_eq!(replies, 10_000);
    assert_eq!(PANICS.load(Ordering::SeqCst), 0, "something panicked");
    assert!(frames as f64 / elapsed >= 45.0, "the watcher got {frames} frames in {elapsed:.1} s");
    assert!(timing.period_p99_us < 25_000.0, "loop period p99 {} µs", timing.period_p99_us);
    // And the server still obeys a well-formed command.
    let mut driver = ws::Client::connect(&srv).await;
    driver.ok(json!({"type": "reset", "preset": "nominal", "clear_forces": true})).await;
    driver.ok(json!({"type": "resume"})).await;
    let frame = driver.frame_after(Duration::from_millis(300)).await;
    assert!(frame["upper_body_target_rad"].as_array().unwrap().iter().all(|v| v.as_f64().is_some_and(f64::is_finite)));
}

fn resident_mb() -> f64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("Linux /proc");
    statm.split_whitespace().nth(1).unwrap().parse::<f64>().unwrap() * 4096.0 / 1e6
}

/// A TCP connection from the loopback address 127.0.0.`k` (each attacker its own address).
async fn tcp_from(k: u8, addr: std::net::SocketAddr) -> tokio::net::TcpStream {
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.bind(([127, 0, 0, k], 0).into()).unwrap();
    socket.connect(addr).await.unwrap()
}

/// The network attacks of issue 44 at once, for 12 s, against one server with a watching viewer
/// and a driver: 60 idle sockets and 20 slowloris clients (one header byte a second) from two
/// addresses, 22 tokenless viewers that never read, a stream of wrong-token handshakes, and
/// connections declaring 16 MiB frames. The watcher keeps its frames, the loop its period, the
/// driver's commands are answered, resident memory stays bounded and, once the attackers are
/// gone, every seat and connection is given back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_network_attacks_at_once_leave_the_loop_and_a_viewer_alone() {
    use tokio::io::AsyncWriteExt;
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let srv = start(&ServeOptions::loopback(tmp.join("no-policies"), tmp.join("recordings-attacks"))).await.unwrap();
    let addr = srv.addr;
    let mut watcher = ws::Client::connect_read_only(&srv).await;
    let mut driver = ws::Client::connect(&srv).await;
    let warm_mb = resident_mb();
    let seconds = 12.0;
    let mut attackers = Vec::new();
    // Idle sockets, past the per-address cap from 127.0.0.2 (the rest closed at once).
    attackers.push(tokio::spawn(async move {
        let mut held = Vec::new();
        for _ in 0..60 {
            held.push(tcp_from(2, addr).await);
        }
        tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
        held.len()
    }));
    // Slowloris from 127.0.0.3.
    for _ in 0..20 {
        attackers.push(tokio::spawn(async move {
            let mut s = tcp_from(3, addr).await;
            let _ = s.write_all(b"GET / HTTP/1.1\r\n").await;
            let t0 = Instant::now();
            while t0.elapsed().as_secs_f64() < seconds && s.write_all(b"X").await.is_ok() {
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
            0
        }));
    }
    // Tokenless viewers that never read, from 127.0.0.4, in every tokenless seat but the watcher's
    // and one left for the 16 MiB attacker.
    attackers.push(tokio::spawn(async move {
        let mut held = Vec::new();
        for _ in 0..fame::serve::session::limits::TOKENLESS_VIEWERS - 2 {
            let tcp = tcp_from(4, addr).await;
            if let Ok((ws, _)) = tokio_tungstenite::client_async(format!("ws://{addr}/ws"), tcp).await {
                held.push(ws);
            }
        }
        tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
        held.len()
    }));
    // Wrong tokens, as fast as they are answered, from 127.0.0.5 (throttled after five).
    attackers.push(tokio::spawn(async move {
        let t0 = Instant::now();
        let mut refused = 0;
        while t0.elapsed().as_secs_f64() < seconds {
            let tcp = tcp_from(5, addr).await;
            let url = format!("ws://{addr}/ws?token=guess{refused:06}");
            if let Err(tokio_tungstenite::tungstenite::Error::Http(r)) = tokio_tungstenite::client_async(url, tcp).await
            {
                // Throttled (429), or the tokenless seats are full (503) for the five it may try.
                assert!([429, 503].contains(&r.status().as_u16()), "{}", r.status());
                refused += usize::from(r.status() == 429);
            }
        }
        refused
    }));
    // 16 MiB frame headers, one connection after another, from 127.0.0.6.
    attackers.push(tokio::spawn(async move {
        let t0 = Instant::now();
        let mut sent = 0;
        while t0.elapsed().as_secs_f64() < seconds {
            let tcp = tcp_from(6, addr).await;
            let Ok((ws, _)) = tokio_tungstenite::client_async(format!("ws://{addr}/ws"), tcp).await else {
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            };
            let mut tcp = ws.into_inner();
            let mut header = vec![0x81u8, 0x80 | 127];
            header.extend_from_slice(&(16u64 << 20).to_be_bytes());
            header.extend_from_slice(&[0; 4]);
            let _ = tcp.write_all(&header).await;
            let _ = tcp.write_all(&vec![b' '; 256 * 1024]).await;
            sent += 1;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        sent
    }));
    let start_time = Instant::now();
    let (mut frames, mut acks, mut peak_mb) = (0usize, 0usize, warm_mb);
    let mut next_command = Instant::now();
    while start_time.elapsed().as_secs_f64() < seconds {
        if Instant::now() >= next_command {
            let height = if acks % 2 == 0 { 0.9 } else { 1.0 };
            driver.ok(json!({"type": "base_height", "value": height})).await;
            acks += 1;
            next_command += Duration::from_millis(200);
            peak_mb = peak_mb.max(resident_mb());
        }
        let m = watcher.next_message().await;
        frames += usize::from(m["type"] == "state");
    }
    let elapsed = start_time.elapsed().as_secs_f64();
    let mut outcomes = Vec::new();
    for a in attackers {
        outcomes.push(a.await.unwrap());
    }
    let timing = srv.robot.timing();
    eprintln!(
        "attacks for {elapsed:.1} s: watcher {:.1} frames/s, {acks} driver commands answered, loop p99 {:.1} ms, resident {warm_mb:.1} -> peak {peak_mb:.1} MB; idle sockets held {}, tokenless viewers seated {}, wrong tokens refused {}, 16 MiB headers sent {}",
        frames as f64 / elapsed,
        timing.period_p99_us / 1e3,
        outcomes[0],
        outcomes[21],
        outcomes[22],
        outcomes[23]
    );
    assert!(frames as f64 / elapsed >= 45.0, "the watcher got {frames} frames in {elapsed:.1} s");
    assert!(acks as f64 >= seconds * 5.0 - 2.0, "{acks} driver commands answered");
    assert!(timing.period_p99_us < 25_000.0, "loop period p99 {} µs", timing.period_p99_us);
    assert!(peak_mb - warm_mb < 40.0, "resident memory grew {:.1} MB", peak_mb - warm_mb);
    assert_eq!(outcomes[21], fame::serve::session::limits::TOKENLESS_VIEWERS - 2, "every seat they asked for");
    assert!(outcomes[22] > 5, "wrong tokens throttled: {}", outcomes[22]);
    assert!(outcomes[23] >= 20, "16 MiB headers sent: {}", outcomes[23]);
    // Every seat given back once the attackers are gone: the watcher and the driver remain.
    let t0 = Instant::now();
    while srv.viewers.total() > 2 {
        assert!(t0.elapsed() < Duration::from_secs(15), "{} viewers still seated", srv.viewers.total());
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}
