//! Load benchmark of `fame serve` (not a timed test): N WebSocket viewers on loopback for a
//! while, one of them also sending commands. Reports the control loop's tick period (p50/p99,
//! from the server's own clock), state frames per second per viewer, and the end-to-end latency
//! from sending a command to the first state frame that reflects it.
//!
//! As a soak (issue 19: 10 viewers, a command every 100 ms, for an hour) it also reports the
//! process's resident memory over the run:
//!
//!   cargo bench --bench serve_load [-- --viewers 20 --seconds 10 --command-ms 500]
//!   cargo bench --bench serve_load -- --viewers 10 --seconds 3600 --command-ms 100

use std::time::{Duration, Instant};

use fame::serve::{ServeOptions, start};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

fn arg(name: &str, default: f64) -> f64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(((v.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(f64::NAN)
}

/// This process's resident memory, MB (Linux `/proc/self/statm`, 4 KiB pages).
fn resident_mb() -> f64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|t| t.split_whitespace().nth(1).and_then(|p| p.parse::<f64>().ok()))
        .map_or(f64::NAN, |pages| pages * 4096.0 / 1e6)
}

fn main() {
    let viewers = arg("--viewers", 20.0) as usize;
    let seconds = arg("--seconds", 10.0);
    let command_ms = arg("--command-ms", 500.0) as u64;
    // Resident memory every 10 s, from a thread of its own.
    let samples = std::sync::Arc::new(std::sync::Mutex::new(Vec::<(f64, f64)>::new()));
    {
        let samples = samples.clone();
        let began = Instant::now();
        std::thread::spawn(move || {
            loop {
                samples.lock().unwrap().push((began.elapsed().as_secs_f64(), resident_mb()));
                std::thread::sleep(Duration::from_secs(10));
            }
        });
    }
    // The server on its own runtime (as `fame serve` runs it), the viewers on another.
    let server_rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let server = server_rt
        .block_on(start(&ServeOptions::loopback("policies".into(), std::env::temp_dir().join("fame-bench-recordings"))))
        .expect("server starts");
    let addr = server.addr;
    let token = server.token.clone();
    println!("fame serve at {addr}, controller {}; {viewers} viewers for {seconds} s", server.controller);
    let client_rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let before = server.robot.timing();
    let (rates, latencies) = client_rt.block_on(async move {
        let mut tasks = Vec::new();
        for v in 0..viewers {
            let token = token.clone();
            tasks.push(tokio::spawn(async move {
                // As browsers do, with Nagle's algorithm off.
                let (mut ws, _) =
                    tokio_tungstenite::connect_async_with_config(format!("ws://{addr}/ws?token={token}"), None, true)
                        .await
                        .unwrap();
                // Viewer 0 drives: it takes the one controlling seat from whoever connected first.
                if v == 0 {
                    ws.send(Message::Text(r#"{"type":"take_over"}"#.into())).await.unwrap();
                }
                let start = Instant::now();
                let mut frames = 0usize;
                let mut latencies = Vec::new();
                // Viewer 0 also drives: a command every 0.5 s, timed to the first frame reflecting it.
                // (send time, command_seq of the last frame before sending): only viewer 0 sends,
                // so the first frame with a larger command_seq reflects the command.
                let mut pending: Option<(Instant, u64)> = None;
                let mut last_seq = 0u64;
                let mut next_command = start + Duration::from_millis(command_ms);
                let mut height = 1.0;
                while start.elapsed().as_secs_f64() < seconds {
                    if v == 0 && pending.is_none() && Instant::now() >= next_command {
                        height = if height > 0.95 { 0.9 } else { 1.0 };
                        ws.send(Message::Text(json!({"type": "base_height", "value": height}).to_string().into()))
                            .await
                            .unwrap();
                        pending = Some((Instant::now(), last_seq));
                        next_command += Duration::from_millis(command_ms);
                    }
                    let Ok(Some(Ok(Message::Text(text)))) =
                        tokio::time::timeout(Duration::from_millis(100), ws.next()).await
                    else {
                        continue;
                    };
                    let m: Value = serde_json::from_str(&text).unwrap();
                    if m["type"] == "state" {
                        frames += 1;
                        last_seq = m["command_seq"].as_u64().unwrap();
                        if let Some((sent, before)) = pending
                            && last_seq > before
                        {
                            latencies.push(sent.elapsed().as_secs_f64() * 1e3);
                            pending = None;
                        }
                    }
                }
                (frames as f64 / start.elapsed().as_secs_f64(), latencies)
            }));
        }
        let mut rates = Vec::new();
        let mut latencies = Vec::new();
        for t in tasks {
            let (rate, l) = t.await.unwrap();
            rates.push(rate);
            latencies.extend(l);
        }
        (rates, latencies)
    });
    let after = server.robot.timing();
    let mut rates = rates;
    let mut latencies = latencies;
    let min_rate = rates.iter().copied().fold(f64::INFINITY, f64::min);
    let mean_rate = rates.iter().sum::<f64>() / rates.len() as f64;
    println!(
        "control loop period: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; late (> 25 ms) {} of {} periods; compute p50 {:.2} ms, p99 {:.2} ms",
        after.period_p50_us / 1e3,
        after.period_p99_us / 1e3,
        after.period_max_us / 1e3,
        after.late_periods - before.late_periods,
        after.periods - before.periods,
        after.compute_p50_us / 1e3,
        after.compute_p99_us / 1e3,
    );
    println!(
        "state frames per viewer: min {min_rate:.1}/s, mean {mean_rate:.1}/s, median {:.1}/s (goal >= 45)",
        percentile(&mut rates, 0.5)
    );
    println!(
        "command -> first frame reflecting it: p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms over {} commands",
        percentile(&mut latencies, 0.5),
        percentile(&mut latencies, 0.99),
        percentile(&mut latencies, 1.0),
        latencies.len()
    );
    let samples = samples.lock().unwrap().clone();
    // Growth from the first sample after the warm-up (10 s) to the last.
    let (warm, end) = (samples.get(1).copied(), samples.last().copied());
    let growth_mb = match (warm, end) {
        (Some(a), Some(b)) if b.0 > a.0 => b.1 - a.1,
        _ => f64::NAN,
    };
    println!(
        "resident memory: {:.1} MB at 10 s, {:.1} MB at {:.0} s ({growth_mb:+.1} MB); samples every 10 s: {:?}",
        warm.map_or(f64::NAN, |w| w.1),
        end.map_or(f64::NAN, |e| e.1),
        end.map_or(0.0, |e| e.0),
        samples.iter().map(|(_, mb)| (mb * 10.0).round() / 10.0).collect::<Vec<_>>()
    );
    println!(
        "{}",
        json!({
            "viewers": viewers, "seconds": seconds, "command_ms": command_ms, "rss_growth_mb": growth_mb,
            "period_p50_ms": after.period_p50_us / 1e3, "period_p99_ms": after.period_p99_us / 1e3,
            "frames_per_viewer_min": min_rate, "frames_per_viewer_mean": mean_rate,
            "latency_p50_ms": percentile(&mut latencies, 0.5), "latency_p99_ms": percentile(&mut latencies, 0.99),
        })
    );
}
