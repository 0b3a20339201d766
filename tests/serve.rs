//! `fame serve` over a real WebSocket: the server runs in this process on a free loopback port
//! and the tests talk to it as a browser does (tokio-tungstenite), checking the state stream,
//! replies to bad input, and that commands change the robot (arms move, estimates converge).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use fame::policy::onnx_writer::HistoryOrder;
use fame::policy::{Manifest, PaperNetworks, Variant, write_bundle};
use fame::serve::{ServeOptions, start};
use futures_util::SinkExt;
use rand::SeedableRng;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

#[path = "common/ws.rs"]
mod ws;
use ws::Client;

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn vec3(v: &Value) -> [f64; 3] {
    [f(&v[0]), f(&v[1]), f(&v[2])]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// A policies folder with one random-weight FAME bundle (it need not balance: it is for switching
/// and for the latent display).
fn policies_with_fixture(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    let manifest = Manifest::paper(Variant::Fame, "fame_fixture", HistoryOrder::NewestFirst);
    let nets = PaperNetworks::random(&manifest, &mut rand::rngs::StdRng::seed_from_u64(3));
    write_bundle(&dir.join("fame_fixture"), &manifest, &nets.graphs(&manifest)).unwrap();
    // A corrupt bundle beside it: the server must skip it and still start.
    std::fs::create_dir_all(dir.join("broken")).unwrap();
    std::fs::write(dir.join("broken/manifest.json"), "{ not json").unwrap();
    dir
}

async fn server(policies: PathBuf, controller: Option<&str>) -> fame::serve::Server {
    start(&ServeOptions {
        controller: controller.map(String::from),
        ..ServeOptions::loopback(policies, PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("recordings"))
    })
    .await
    .expect("server starts")
}

/// Frames arrive at 50 Hz with the robot's full state; the robot stands under com_balance.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_state_at_50_hz() {
    let srv = server(PathBuf::from("no-such-policies"), None).await;
    assert_eq!(srv.controller, "com_balance");
    let mut c = Client::connect(&srv).await;
    let bodies = c.hello["bodies"].as_array().unwrap().len();
    assert_eq!(c.hello["upper_body"].as_array().unwrap().len(), 15);
    assert_eq!(c.hello["presets"].as_array().unwrap().len(), 9, "nominal, C1-C5 and the held-out H1-H3");
    let first = c.frame().await;
    let start = Instant::now();
    let mut frames = 0;
    while start.elapsed() < Duration::from_secs(2) {
        if c.next_message().await["type"] == "state" {
            frames += 1;
        }
    }
    let rate = frames as f64 / start.elapsed().as_secs_f64();
    let last = c.latest.clone().unwrap();
    println!("frames/s {rate:.1}; sim time advanced {:.2} s", f(&last["time_s"]) - f(&first["time_s"]));
    assert!(rate > 45.0 && rate < 55.0, "{rate} frames/s");
    let advanced = f(&last["time_s"]) - f(&first["time_s"]);
    assert!((advanced - 2.0).abs() < 0.25, "real-time pace: {advanced} sim-s in 2 wall-s");
    assert_eq!(last["bodies"].as_array().unwrap().len(), bodies);
    assert_eq!(last["q_rad"].as_array().unwrap().len(), 27);
    assert_eq!(last["fallen"], false);
    assert!((f(&last["base_height_m"]) - 1.0).abs() < 0.1);
    assert!(last["feet"][0]["contact"].as_bool().unwrap() && last["feet"][1]["contact"].as_bool().unwrap());
    assert!(last["latent"].is_null(), "com_balance has no latent");
}

/// Malformed, unknown, non-finite and out-of-range input gets a clear reply; the loop goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_clear_errors_and_the_loop_goes_on() {
    let srv = server(PathBuf::from("no-such-policies"), None).await;
    let mut c = Client::connect(&srv).await;
    let t0 = f(&c.frame().await["time_s"]);
    let cases = [
        ("{oops", "malformed JSON"),
        ("42", "JSON object"),
        (r#"{"type":"teleport"}"#, "unknown message type `teleport`"),
        (r#"{"type":"speed","value":1e999}"#, "not a finite number"),
        (r#"{"type":"force","hand":"left","force":[0,null,0]}"#, "force[1] is not a finite number"),
        (r#"{"type":"force","hand":"left"}"#, "missing field `force`"),
        (r#"{"type":"joint","name":"left_knee_joint","value":0.1}"#, "not an upper-body joint"),
        (r#"{"type":"controller","name":"nope"}"#, "no controller `nope`"),
        (r#"{"type":"preset","name":"C9"}"#, "unknown preset `C9`"),
        (r#"{"type":"upper_body","q":[0,0]}"#, "needs 15 angles"),
        (r#"{"type":"step"}"#, "while paused"),
    ];
    for (text, expected) in cases {
        let reply = c.raw_reply(text).await;
        assert_eq!(reply["type"], "error", "{text} -> {reply}");
        let message = reply["message"].as_str().unwrap();
        assert!(message.contains(expected), "{text}: `{message}` lacks `{expected}`");
    }
    // Replies keep the order of the messages: first the binary message's error, then the ack.
    c.socket.send(Message::Binary(vec![1, 2, 3].into())).await.unwrap();
    let reply = c.raw_reply(r#"{"type":"clear_forces"}"#).await;
    assert!(reply["message"].as_str().is_some_and(|m| m.contains("binary")), "{reply}");
    let ack = loop {
        let m = c.next_message().await;
        if m["type"] == "ack" || m["type"] == "error" {
            break m;
        }
    };
    assert_eq!(ack["type"], "ack", "clear_forces after the binary message: {ack}");

    // Out of range: clamped, with a warning, and the clamped value is what the robot gets.
    let reply = c.ok(json!({"type": "speed", "value": 10.0})).await;
    assert!(reply["warnings"][0].as_str().unwrap().contains("clamped to 4"), "{reply}");
    let reply = c.ok(json!({"type": "force", "hand": "right", "force": [0.0, 0.0, -1000.0]})).await;
    assert!(reply["warnings"][0].as_str().unwrap().contains("150"), "{reply}");
    let frame = c.frame_where(Duration::from_secs(2), |s| f(&s["speed"]) == 4.0).await;
    assert!((f(&frame["hands"][1]["force_true_n"][2]) + 150.0).abs() < 1e-3);
    let reply = c.ok(json!({"type": "joint", "name": "left_elbow_joint", "value": 99.0})).await;
    assert!(reply["warnings"][0].as_str().unwrap().contains("clamped"), "{reply}");
    // Huge but finite values: the norm would overflow to infinity; the clamp keeps the direction
    // (a force of 1e200 N along x is applied as 150 N along x, not as zero).
    let reply = c.ok(json!({"type": "force", "hand": "left", "force": [1e200, 0.0, 0.0]})).await;
    assert!(reply["warnings"][0].as_str().unwrap().contains("clamped to 150"), "{reply}");
    let frame = c.frame_where(Duration::from_secs(2), |s| f(&s["hands"][0]["force_true_n"][0]) > 1.0).await;
    assert!((f(&frame["hands"][0]["force_true_n"][0]) - 150.0).abs() < 1e-3, "{}", frame["hands"][0]);
    let reply = c.ok(json!({"type": "push", "velocity": [0.0, -1e300, 1e300]})).await;
    assert!(reply["warnings"][0].as_str().unwrap().contains("clamped to 2"), "{reply}");
    // A hand target at 1e308 m is pulled in to reach: the arm targets stay finite.
    let reply = c.ok(json!({"type": "hand_target", "hand": "right", "position": [1e308, 0.0, 1.0]})).await;
    assert!(reply["warnings"].as_array().is_some_and(|w| !w.is_empty()), "{reply}");
    let frame = c.frame_after(Duration::from_millis(100)).await;
    let targets = frame["upper_body_target_rad"].as_array().unwrap();
    assert!(targets.iter().all(|v| v.as_f64().is_some_and(f64::is_finite)), "{targets:?}");
    c.ok(json!({"type": "clear_forces"})).await;
    // The loop never stopped: time kept going (at real-time pace, then 4x).
    let t1 = f(&c.frame_after(Duration::from_millis(400)).await["time_s"]);
    assert!(t1 > t0 + 0.4, "time went {t0} -> {t1}");
}

/// Dragging a hand (IK on the server) moves that arm's joints and hand; the estimate converges to
/// a set force; pause, step, speed and reset act; a second viewer sees the first one's commands.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_move_the_robot_and_every_viewer_sees_it() {
    let srv = server(PathBuf::from("no-such-policies"), None).await;
    let mut c = Client::connect(&srv).await;
    let mut watcher = Client::connect(&srv).await;
    let before = c.frame().await;
    let hand0 = vec3(&before["hands"][0]["point_m"]);
    let q_left0: Vec<f64> = (13..20).map(|j| f(&before["q_rad"][j])).collect();
    let target = [hand0[0] + 0.12, hand0[1] + 0.05, hand0[2] + 0.15];
    let ack = c.ok(json!({"type": "hand_target", "hand": "left", "position": target})).await;
    let seq = ack["seq"].as_u64().unwrap();
    let sent = Instant::now();
    c.frame_where(Duration::from_secs(1), |s| s["command_seq"].as_u64().unwrap() >= seq).await;
    println!("command -> first frame reflecting it: {:.1} ms", sent.elapsed().as_secs_f64() * 1e3);
    // The arm's targets move there at bounded speed (the control loop's shaper) and the arm's PD
    // sags under gravity by up to 0.07 rad at the elbow (com_balance's arm gains), so the hand
    // settles about 5 cm short of the IK's point (48 mm measured); it no longer overshoots through it.
    let after = c.frame_where(Duration::from_secs(3), |s| dist(vec3(&s["hands"][0]["point_m"]), target) < 0.06).await;
    println!("hand settled {:.1} mm from its target", dist(vec3(&after["hands"][0]["point_m"]), target) * 1e3);
    let q_left1: Vec<f64> = (13..20).map(|j| f(&after["q_rad"][j])).collect();
    let moved = q_left0.iter().zip(&q_left1).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(moved > 0.1, "left arm joints moved {moved} rad");
    // Only the left arm's targets changed (q_ub slots 1..8); torso and right arm kept theirs.
    for k in (0..1).chain(8..15) {
        assert_eq!(after["upper_body_target_rad"][k], before["upper_body_target_rad"][k], "slot {k}");
    }
    // The other viewer sees the moved arm too.
    watcher.frame_where(Duration::from_secs(1), |s| dist(vec3(&s["hands"][0]["point_m"]), target) < 0.06).await;

    // A force: the torque-based estimate converges to it (within 2 N).
    c.ok(json!({"type": "force", "hand": "left", "force": [5.0, 0.0, -20.0]})).await;
    let converged = c
        .frame_where(Duration::from_secs(3), |s| {
            let h = &s["hands"][0];
            dist(vec3(&h["force_true_n"]), [5.0, 0.0, -20.0]) < 1e-3 && f(&h["error_n"]) < 2.0
        })
        .await;
    println!("estimate {:?} for [5, 0, -20] N", converged["hands"][0]["force_estimated_n"]);
    // "Hold 3 kg in both hands".
    let held = c.apply(json!({"type": "load", "hands": "both", "mass_kg": 3.0})).await;
    for h in 0..2 {
        assert!(
            (f(&held["hands"][h]["force_true_n"][2]) + 3.0 * fame::model::STANDARD_GRAVITY_MPS2).abs() < 1e-3,
            "{}",
            held["hands"]
        );
    }
    let drawn = c.apply(json!({"type": "random_forces"})).await;
    let fl = vec3(&drawn["hands"][0]["force_true_n"]);
    assert!(fl[0].abs() <= 20.0 && fl[1].abs() <= 20.0 && fl[2].abs() <= 30.0 && dist(fl, [0.0; 3]) > 0.0);
    c.ok(json!({"type": "clear_forces"})).await;

    // Pause freezes time; a step advances one 20 ms tick; resume continues.
    let paused = c.apply(json!({"type": "pause"})).await;
    let still = c.frame_after(Duration::from_millis(200)).await;
    assert_eq!(f(&paused["time_s"]), f(&still["time_s"]));
    c.ok(json!({"type": "step", "ticks": 1})).await;
    let stepped = c.frame_where(Duration::from_secs(1), |s| f(&s["time_s"]) > f(&still["time_s"])).await;
    assert!((f(&stepped["time_s"]) - f(&still["time_s"]) - 0.02).abs() < 1e-4);
    c.ok(json!({"type": "resume"})).await;
    c.ok(json!({"type": "speed", "value": 2.0})).await;
    let a = c.frame_where(Duration::from_secs(1), |s| f(&s["speed"]) == 2.0).await;
    let wall = Instant::now();
    let b = c.frame_after(Duration::from_millis(1000)).await;
    let ratio = (f(&b["time_s"]) - f(&a["time_s"])) / wall.elapsed().as_secs_f64();
    assert!(ratio > 1.6 && ratio < 2.5, "speed 2: {ratio} sim-s per wall-s");

    // Reset to C2 at rest: time restarts, the arms go to the preset.
    c.ok(json!({"type": "reset", "preset": "C2"})).await;
    let reset = c.frame_where(Duration::from_secs(1), |s| f(&s["time_s"]) < 0.2).await;
    let c2 = srv_preset(&c.hello, "C2");
    for (k, q) in c2.iter().enumerate() {
        assert!((f(&reset["upper_body_target_rad"][k]) - q).abs() < 1e-5);
    }
    assert_eq!(reset["fallen"], false);
}

fn srv_preset(hello: &Value, id: &str) -> Vec<f64> {
    let p = hello["presets"].as_array().unwrap().iter().find(|p| p["id"] == id).unwrap();
    p["q"].as_array().unwrap().iter().map(f).collect()
}

/// Bundles in the policies folder become controllers (a corrupt one is skipped and reported);
/// switching blends, a FAME bundle streams its latent z_t; the probe runs in the background and
/// reports progress and a result.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn controllers_switch_and_the_probe_reports() {
    let srv = server(policies_with_fixture("serve-policies"), Some("com_balance")).await;
    let mut c = Client::connect(&srv).await;
    assert_eq!(c.hello["controllers"], json!(["com_balance", "force_balance", "fame_fixture"]));
    let skipped = c.hello["skipped_bundles"][0].as_str().unwrap();
    assert!(skipped.starts_with("broken"), "{skipped}");
    // Where the bundle lies on the server's disk is not the viewers' (issue 44).
    assert!(!skipped.contains(env!("CARGO_TARGET_TMPDIR")), "{skipped}");
    c.ok(json!({"type": "controller", "name": "fame_fixture"})).await;
    let s = c.frame_where(Duration::from_secs(1), |s| s["controller"] == "fame_fixture").await;
    assert!(f(&s["blend_remaining_s"]) > 0.0, "the switch blends");
    let s = c.frame_where(Duration::from_secs(1), |s| s["latent"].is_array()).await;
    assert_eq!(s["latent"].as_array().unwrap().len(), 8);
    assert!(s["base_velocity_estimated_mps"].is_array());
    c.ok(json!({"type": "oracle_forces", "enabled": true})).await;
    c.frame_where(Duration::from_secs(1), |s| s["oracle_forces"] == true).await;
    // The estimator is selectable live, with the encoder's low-pass that goes with it.
    let s = c.frame_where(Duration::from_secs(1), |s| s["estimator"] == "dynamic").await;
    assert_eq!(s["encoder_force_filter_s"], 0.0);
    c.ok(json!({"type": "estimator", "name": "quasi_static"})).await;
    let s = c.frame_where(Duration::from_secs(1), |s| s["estimator"] == "quasi_static").await;
    assert!((s["encoder_force_filter_s"].as_f64().unwrap() - 0.3).abs() < 1e-6, "{}", s["encoder_force_filter_s"]);
    let unknown = c.request(json!({"type": "estimator", "name": "kalman"})).await;
    assert!(unknown["message"].as_str().unwrap().contains("available: quasi_static, dynamic"), "{unknown}");
    c.ok(json!({"type": "estimator", "name": "dynamic"})).await;
    c.ok(json!({"type": "controller", "name": "com_balance"})).await;
    c.ok(json!({"type": "reset", "preset": "nominal", "clear_forces": true})).await;

    // A tiny probe (4 directions, 2 s horizon is not configurable here: 10 s trials, coarse force).
    c.ok(json!({"type": "probe", "hands": "left", "directions": 2, "max_force": 40.0})).await;
    let busy = c.request(json!({"type": "probe", "directions": 2})).await;
    assert!(busy["message"].as_str().unwrap().contains("already running"), "{busy}");
    let end = Instant::now() + Duration::from_secs(240);
    let mut progress = 0;
    let result = loop {
        assert!(Instant::now() < end, "probe did not finish");
        let m = c.next_message().await;
        if m["type"] == "event" {
            match m["event"].as_str().unwrap() {
                "probe_progress" => progress += 1,
                "probe_result" => break m,
                other => panic!("unexpected event {other}: {m}"),
            }
        }
    };
    assert!(progress >= 2, "progress was reported ({progress})");
    let points = result["points"].as_array().unwrap();
    assert_eq!(points.len(), 2);
    for p in points {
        let n = f(&p["critical_n"]);
        assert!(n > 0.0 && n <= 40.0, "{p}");
    }
    // The live robot kept real time while the probe ran.
    let timing: Value = serde_json::from_str(&serde_json::to_string(&srv.robot.timing()).unwrap()).unwrap();
    println!("loop timing during the probe: {timing}");
    assert!(f(&timing["period_p50_us"]) < 21_000.0, "{timing}");
}

/// Who may drive: the token holder. A viewer without it (or with a wrong one) sees frames but its
/// commands are refused with how to get control; a page from another origin cannot open the
/// WebSocket at all; a request naming another host is refused (DNS rebinding); binding a
/// non-loopback address without a chosen token does not start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_token_holder_drives_and_foreign_pages_are_refused() {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let srv = server(PathBuf::from("no-such-policies"), None).await;
    let mut watcher = Client::connect_read_only(&srv).await;
    watcher.frame().await;
    let reply = watcher.raw_reply(r#"{"type":"force","hand":"left","force":[0,0,-50]}"#).await;
    assert_eq!(reply["type"], "error", "{reply}");
    assert!(reply["message"].as_str().unwrap().contains("read-only"), "{reply}");
    let frame = watcher.frame_after(Duration::from_millis(100)).await;
    assert_eq!(f(&frame["hands"][0]["force_true_n"][2]), 0.0, "the read-only command changed nothing");
    let mut wrong = Client::connect_url(&format!("ws://{}/ws?token={}x", srv.addr, srv.token), false).await;
    let reply = wrong.raw_reply(r#"{"type":"pause"}"#).await;
    assert!(reply["message"].as_str().unwrap().contains("read-only"), "{reply}");
    // The token holder drives, and the watcher sees it.
    let mut driver = Client::connect(&srv).await;
    driver.ok(json!({"type": "force", "hand": "left", "force": [0.0, 0.0, -50.0]})).await;
    watcher.frame_where(Duration::from_secs(2), |s| f(&s["hands"][0]["force_true_n"][2]) == -50.0).await;

    // A browser on another origin: refused at the upgrade; the server's own origin is fine.
    let url = format!("ws://{}/ws?token={}", srv.addr, srv.token);
    let mut foreign = url.as_str().into_client_request().unwrap();
    foreign.headers_mut().insert("origin", "http://evil.example".parse().unwrap());
    match tokio_tungstenite::connect_async(foreign).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(response)) => assert_eq!(response.status(), 403),
        other => panic!("a cross-origin WebSocket was not refused: {:?}", other.map(|_| ())),
    }
    let mut own = url.as_str().into_client_request().unwrap();
    own.headers_mut().insert("origin", format!("http://{}", srv.addr).parse().unwrap());
    assert!(tokio_tungstenite::connect_async(own).await.is_ok(), "the server's own origin is refused");

    // DNS rebinding: a page of evil.example resolved to 127.0.0.1 names its own host.
    let addr = srv.addr;
    let response = tokio::task::spawn_blocking(move || {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(addr).unwrap();
        write!(s, "GET /api/hello HTTP/1.1\r\nHost: evil.example:{}\r\nConnection: close\r\n\r\n", addr.port())
            .unwrap();
        let mut text = String::new();
        s.read_to_string(&mut text).unwrap();
        text
    })
    .await
    .unwrap();
    assert!(response.starts_with("HTTP/1.1 403"), "{response}");
    assert!(response.contains("--allow-host"), "{response}");

    // The whole network without a chosen token: refused, with how.
    let open = ServeOptions {
        addr: ([0, 0, 0, 0], 0).into(),
        token: None,
        ..ServeOptions::loopback(PathBuf::from("no-such-policies"), PathBuf::from(env!("CARGO_TARGET_TMPDIR")))
    };
    let why = start(&open).await.err().expect("a non-loopback bind without a token is refused").to_string();
    assert!(why.contains("--token"), "{why}");
}

/// One client flooding 10,000 messages as fast as it can (ones the parser answers at once; commands
/// are held to one in flight per connection by their round trip through the loop anyway): beyond
/// the per-connection rate they get a rate error, every one gets a reply; another viewer keeps its
/// 50 frames/s and the loop its period.
/// The viewer count is capped: one past the cap is refused, and a seat frees when a viewer leaves.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn floods_are_rate_limited_and_viewers_capped() {
    use fame::serve::session::limits;
    let srv = server(PathBuf::from("no-such-policies"), None).await;
    let mut watcher = Client::connect_read_only(&srv).await;
    let flooder = Client::connect(&srv).await;
    let (mut sink, mut stream) = futures_util::StreamExt::split(flooder.socket);
    let start = Instant::now();
    let sender = tokio::spawn(async move {
        for _ in 0..10_000 {
            sink.send(Message::Text(r#"{"type":"nope"}"#.into())).await.unwrap();
        }
        sink
    });
    let counter = tokio::spawn(async move {
        let (mut parsed, mut limited) = (0usize, 0usize);
        while parsed + limited < 10_000 {
            let Some(Ok(Message::Text(t))) = futures_util::StreamExt::next(&mut stream).await else { break };
            let v: Value = serde_json::from_str(&t).unwrap();
            let message = v["message"].as_str().unwrap_or("");
            if message.contains("messages/s") {
                limited += 1;
            } else if message.contains("unknown message type") {
                parsed += 1;
            }
        }
        (parsed, limited)
    });
    // Meanwhile the watcher counts frames for a second and checks the loop's period.
    let t0 = Instant::now();
    let mut frames = 0;
    let mut worst_period_us: f64 = 0.0;
    while t0.elapsed() < Duration::from_secs(1) {
        let m = watcher.next_message().await;
        if m["type"] == "state" {
            frames += 1;
            worst_period_us = worst_period_us.max(f(&m["loop_period_us"]));
        }
    }
    let _sink = sender.await.unwrap();
    let (parsed, limited) = counter.await.unwrap();
    let elapsed = start.elapsed().as_secs_f64();
    eprintln!(
        "flood: {parsed} parsed, {limited} rate-limited in {elapsed:.2} s; watcher {frames} frames/s, worst period {worst_period_us:.0} µs"
    );
    assert_eq!(parsed + limited, 10_000, "every message got a reply");
    assert!(
        parsed as f64 <= limits::MESSAGE_BURST + limits::MESSAGES_PER_S * elapsed + 1.0,
        "{parsed} parsed in {elapsed} s"
    );
    assert!(limited > 5_000, "{limited}");
    assert!(frames >= 40, "the watcher got {frames} frames in a second");
    assert!(worst_period_us < 60_000.0, "a loop period of {worst_period_us} µs");

    // The tokenless viewers' cap (the other seats are kept for token holders: see
    // tests/serve_lab_network.rs): the watcher holds one of them.
    let mut held = Vec::new();
    for _ in 1..limits::TOKENLESS_VIEWERS {
        held.push(Client::connect_read_only(&srv).await);
    }
    let url = format!("ws://{}/ws", srv.addr);
    match tokio_tungstenite::connect_async(url.as_str()).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(response)) => assert_eq!(response.status(), 503),
        other => panic!("a viewer past the cap was let in: {:?}", other.map(|_| ())),
    }
    drop(held.pop());
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        match tokio_tungstenite::connect_async(url.as_str()).await {
            Ok(_) => break,
            Err(_) if Instant::now() < deadline => tokio::time::sleep(Duration::from_millis(20)).await,
            Err(e) => panic!("the freed seat was not given back: {e}"),
        }
    }
}

/// One controlling seat: of two viewers with the token the first drives and the second is told
/// how to take over; after `take_over` the roles swap and both hear of it; when the holder leaves,
/// the other's next command takes the free seat.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_viewer_controls_at_a_time_and_another_may_take_over() {
    let srv = server(PathBuf::from("no-such-policies"), None).await;
    let mut first = Client::connect(&srv).await;
    let mut second = Client::connect(&srv).await;
    // A read-only viewer hears every change of the seat.
    let mut watcher = Client::connect_read_only(&srv).await;
    first.ok(json!({"type": "base_height", "value": 0.9})).await;
    let refused = second.request(json!({"type": "base_height", "value": 0.8})).await;
    assert_eq!(refused["type"], "error", "{refused}");
    assert!(refused["message"].as_str().unwrap().contains("take_over"), "{refused}");
    let frame = second.frame_after(Duration::from_millis(100)).await;
    assert!((f(&frame["base_height_command_m"]) - 0.9).abs() < 1e-6, "the refused command changed h_cmd");

    second.ok(json!({"type": "take_over"})).await;
    // The previous holder hears who took over.
    let told = loop {
        let m = first.next_message().await;
        if m["type"] == "event" && m["event"] == "control" {
            break m;
        }
    };
    assert!(told["holder"].is_u64() && told["previous"].is_u64() && told["holder"] != told["previous"], "{told}");
    second.ok(json!({"type": "base_height", "value": 0.8})).await;
    let now_refused = first.request(json!({"type": "base_height", "value": 1.0})).await;
    assert!(now_refused["message"].as_str().unwrap().contains("take_over"), "{now_refused}");

    // The holder leaves: the seat is free, and the other viewer's next command takes it; every
    // viewer hears both.
    drop(second);
    tokio::time::sleep(Duration::from_millis(200)).await;
    first.ok(json!({"type": "base_height", "value": 1.0})).await;
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut changes = Vec::new();
    while changes.len() < 3 {
        assert!(Instant::now() < deadline, "the watcher heard only {changes:?}");
        let m = watcher.next_message().await;
        if m["type"] == "event" && m["event"] == "control" {
            changes.push((m["holder"].as_u64(), m["previous"].as_u64()));
        }
    }
    let (a, b) = (told["previous"].as_u64(), told["holder"].as_u64());
    assert_eq!(changes, [(b, a), (None, b), (a, None)], "take-over, release, claim");
}

/// A bundle outside the policies folder is offered with `--bundle NAME=DIR`; a 100 Hz one runs
/// in the simulated session (its frames still at 50 Hz); a named bundle that does not load stops
/// the start with its error.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bundles_named_by_path_are_offered() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("serve-named-bundle");
    let _ = std::fs::remove_dir_all(&dir);
    let mut manifest = Manifest::legged_gym_him("mine");
    manifest.control_rate_hz = 100.0;
    manifest.action.clip = Some(0.01);
    let graphs = fame::policy::fixture_graphs(&manifest, &mut rand::rngs::StdRng::seed_from_u64(2));
    let graphs: Vec<(&str, Vec<u8>)> = graphs.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    write_bundle(&dir, &manifest, &graphs).unwrap();
    let recordings = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("recordings");
    let options = ServeOptions {
        bundles: vec![format!("mine={}", dir.display())],
        controller: Some("mine".into()),
        ..ServeOptions::loopback(PathBuf::from("no-such-policies"), recordings.clone())
    };
    let srv = start(&options).await.expect("server starts");
    let mut c = Client::connect(&srv).await;
    assert_eq!(c.hello["controllers"], json!(["com_balance", "force_balance", "mine"]));
    let first = c.frame_where(Duration::from_secs(2), |s| s["controller"] == "mine").await;
    let began = Instant::now();
    let mut frames = 0;
    let mut last = first;
    while began.elapsed() < Duration::from_secs(1) {
        last = c.frame_where(Duration::from_secs(1), |_| true).await;
        frames += 1;
    }
    assert_eq!(last["controller"], "mine", "no fallback");
    assert!((40..=60).contains(&frames), "{frames} frames in 1 s");
    let broken = ServeOptions {
        bundles: vec!["other=/no/such/bundle".into()],
        ..ServeOptions::loopback(PathBuf::from("no-such-policies"), recordings)
    };
    let error = start(&broken).await.err().expect("refused").to_string();
    assert!(error.contains("--bundle `other`") && error.contains("missing"), "{error}");
}

/// `--meshes`: an STL is sent gzip-compressed to a browser that takes it (and whole to one that
/// does not), with a day of caching; the bytes are the file's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn meshes_are_sent_compressed_with_caching() {
    let meshes = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/h1_2/meshes");
    assert!(meshes.is_dir(), "tests need ../shared beside the checkout");
    let file = "pelvis.STL";
    let original = std::fs::read(meshes.join(file)).unwrap();
    let options = ServeOptions {
        meshes: Some(meshes),
        ..ServeOptions::loopback(
            PathBuf::from("no-such-policies"),
            PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("recordings"),
        )
    };
    let srv = start(&options).await.unwrap();
    let addr = srv.addr;
    let get = move |encoding: &'static str| {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(addr).unwrap();
        write!(
            s,
            "GET /meshes/{file} HTTP/1.1\r\nHost: {addr}\r\nAccept-Encoding: {encoding}\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        let mut bytes = Vec::new();
        s.read_to_end(&mut bytes).unwrap();
        let split = bytes.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
        (String::from_utf8_lossy(&bytes[..split]).to_lowercase(), bytes[split + 4..].to_vec())
    };
    let (head, body) = tokio::task::spawn_blocking(move || get("gzip, deflate")).await.unwrap();
    assert!(head.contains("content-encoding: gzip") && head.contains("cache-control: public, max-age=86400"), "{head}");
    let mut unzipped = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&body[..]), &mut unzipped).unwrap();
    assert_eq!(unzipped, original);
    println!("{file}: {} bytes sent for {}", body.len(), original.len());
    assert!(body.len() * 2 < original.len(), "compressed at least 2x");
    let (head, body) = tokio::task::spawn_blocking(move || get("identity")).await.unwrap();
    assert!(!head.contains("content-encoding") && head.contains("cache-control"), "{head}");
    assert_eq!(body, original);
}
