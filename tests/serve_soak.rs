//! A short soak of `fame serve` (the hour-long one is `cargo bench --bench serve_load -- --viewers
//! 10 --seconds 3600 --command-ms 100`): 10 viewers on loopback for 20 s, one of them holding the
//! controlling seat and sending a command every 100 ms. Every command is acknowledged, every viewer
//! keeps its 50 frames/s, the loop keeps its pace, and resident memory does not grow.

mod common;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

fn resident_mb() -> f64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("Linux /proc");
    statm.split_whitespace().nth(1).unwrap().parse::<f64>().unwrap() * 4096.0 / 1e6
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ten_viewers_and_a_command_every_100_ms_hold_pace_and_memory() {
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let srv = fame::serve::start(&fame::serve::ServeOptions::loopback(tmp.join("no-policies"), tmp.join("soak")))
        .await
        .unwrap();
    let url = format!("ws://{}/ws?token={}", srv.addr, srv.token);
    let seconds = 20.0;
    let mut tasks = Vec::new();
    for v in 0..10 {
        let url = url.clone();
        tasks.push(tokio::spawn(async move {
            let (mut ws, _) = tokio_tungstenite::connect_async_with_config(url, None, true).await.unwrap();
            if v == 0 {
                ws.send(Message::Text(r#"{"type":"take_over","id":0}"#.into())).await.unwrap();
            }
            let start = Instant::now();
            let (mut frames, mut sent, mut acked, mut errors) = (0u64, 0u64, 0u64, Vec::new());
            let mut next_command = start + Duration::from_millis(100);
            while start.elapsed().as_secs_f64() < seconds {
                if v == 0 && Instant::now() >= next_command {
                    sent += 1;
                    let height = if sent % 2 == 0 { 0.9 } else { 1.0 };
                    let m = json!({"type": "base_height", "value": height, "id": sent});
                    ws.send(Message::Text(m.to_string().into())).await.unwrap();
                    next_command += Duration::from_millis(100);
                }
                let Ok(Some(Ok(Message::Text(text)))) =
                    tokio::time::timeout(Duration::from_millis(20), ws.next()).await
                else {
                    continue;
                };
                let m: Value = serde_json::from_str(&text).unwrap();
                match m["type"].as_str() {
                    Some("state") => frames += 1,
                    Some("ack") if m["id"].as_u64().is_some_and(|id| id > 0) => acked += 1,
                    Some("error") => errors.push(m.to_string()),
                    _ => {}
                }
            }
            (frames as f64 / start.elapsed().as_secs_f64(), sent, acked, errors)
        }));
    }
    // Memory after the warm-up and at the end (this process: the server and the viewers).
    tokio::time::sleep(Duration::from_secs(5)).await;
    let warm_mb = resident_mb();
    let mut rates = Vec::new();
    let (mut sent, mut acked) = (0, 0);
    for t in tasks {
        let (rate, s, a, errors) = t.await.unwrap();
        assert!(errors.is_empty(), "errors: {errors:?}");
        rates.push(rate);
        sent += s;
        acked += a;
    }
    let end_mb = resident_mb();
    let timing = srv.robot.timing();
    println!(
        "frames/s per viewer {:?}; {acked}/{sent} commands acknowledged; loop p99 {:.1} ms; resident {warm_mb:.1} -> {end_mb:.1} MB",
        rates.iter().map(|r| (r * 10.0).round() / 10.0).collect::<Vec<_>>(),
        timing.period_p99_us / 1e3
    );
    assert!(sent >= 150, "{sent} commands sent");
    // The last few may still be in flight when the viewer stops reading.
    assert!(acked + 3 >= sent, "{acked} of {sent} commands acknowledged");
    assert!(rates.iter().all(|r| *r >= 42.0), "frames/s per viewer: {rates:?}");
    // Bounds with room for a loaded 2-core CI machine (measured here: p99 21.2 ms, 0 late).
    assert!(timing.period_p99_us < 30_000.0, "loop period p99 {} µs", timing.period_p99_us);
    assert!(timing.late_periods * 50 < timing.periods, "{} of {} periods late", timing.late_periods, timing.periods);
    assert!(end_mb - warm_mb < 20.0, "resident memory grew {:.1} MB in 15 s", end_mb - warm_mb);
}
