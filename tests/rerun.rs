//! Rerun recordings read back by Rerun's own Python SDK (rerun-sdk 0.36.3 from PyPI,
//! tests/reference/rerun_read.py): an evaluation trial's recording and a session recorded with
//! the UI's record button over a real WebSocket. Checks the entities and their sample counts.

mod common;
#[path = "common/ws.rs"]
mod ws;

use std::path::{Path, PathBuf};
use std::time::Duration;

use fame::eval::Protocol;
use fame::eval::recording::record_trial;
use fame::model::{JointTables, urdf};
use serde_json::{Value, json};

fn read(path: &Path) -> Value {
    let out = common::run_reference("rerun_read.py", &[path.to_str().unwrap()]);
    serde_json::from_str(out.trim()).unwrap()
}

/// The raw response (head and body) to `GET path`.
async fn http_get(addr: std::net::SocketAddr, path: &str) -> Vec<u8> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    tcp.write_all(format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut response = Vec::new();
    tcp.read_to_end(&mut response).await.unwrap();
    response
}

fn rows(entities: &Value, path: &str) -> u64 {
    entities[path]["rows"].as_u64().unwrap_or_else(|| panic!("no entity {path} in the recording"))
}

/// A 3 s trial (150 control ticks): every body's transform, every link's static shape, both
/// force arrows, each joint's q/q̇/τ, forces per axis, base series, contacts and events.
#[test]
fn an_evaluation_trial_recording_reads_back() {
    let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rerun-trial.rrd");
    let _ = std::fs::remove_file(&path);
    let protocol = Protocol { horizon_s: 3.0, ..Default::default() };
    let spec = protocol.trial("C2", 0);
    let result =
        record_trial(&fame::eval::runner::PolicySource::folder("policies"), "com_balance", &spec, &protocol, &path)
            .unwrap();
    let ticks = (result.sim_time_s / 0.02).round() as u64;
    let recording = read(&path);
    println!(
        "read with rerun-sdk {}: {} entities",
        recording["rerun_version"],
        recording["entities"].as_object().unwrap().len()
    );
    assert!(recording["recordings"][0].as_str().unwrap().contains("application_id='fame'"));
    let e = &recording["entities"];
    let model = urdf::h12();
    for body in &model.bodies {
        assert_eq!(rows(e, &format!("/world/robot/{}", body.name)), ticks, "{} transforms", body.name);
        for k in 0..body.visuals.len() {
            assert_eq!(e[format!("/world/robot/{}/visual_{k}", body.name)]["static"], true, "{} shape {k}", body.name);
        }
    }
    for which in ["true", "estimated"] {
        assert_eq!(rows(e, &format!("/world/forces/{which}")), ticks);
        for hand in ["left", "right"] {
            assert_eq!(rows(e, &format!("/plots/hand_force/{hand}/{which}")), ticks);
            assert_eq!(e[format!("/plots/hand_force/{hand}/{which}")]["static"], true, "series names");
        }
    }
    // q, q̇, τ: one entity each, a series per joint (named statically, checked by the count).
    for series in ["q", "dq", "tau"] {
        let path = format!("/plots/joints/{series}");
        assert_eq!(rows(e, &path), ticks, "{series}");
        assert_eq!(e[&path]["static"], true, "{series} names");
        assert_eq!(e[&path]["instances"], model.joints.len(), "{series}: one value per joint");
    }
    for series in ["base/height", "base/h_cmd", "base/tilt_deg", "contact_fz", "base_velocity/true"] {
        assert_eq!(rows(e, &format!("/plots/{series}")), ticks, "{series}");
    }
    assert_eq!(rows(e, "/controller"), 1);
    assert!(rows(e, "/events") >= 2, "the trial's description and its forces");
    assert_eq!(JointTables::h12().len(), model.joints.len());
}

/// The record button over the WebSocket: record, change things, stop; the saved file holds the
/// session at 50 Hz and its events (preset, force change, controller switch, reset).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_record_button_saves_a_session() {
    let recordings = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rerun-recordings");
    let _ = std::fs::remove_dir_all(&recordings);
    let options = fame::serve::ServeOptions::loopback(PathBuf::from("no-such-policies"), recordings.clone());
    let server = fame::serve::start(&options).await.unwrap();
    let mut c = ws::Client::connect(&server).await;
    let stop_before = c.request(json!({"type": "record", "enabled": false})).await;
    assert!(stop_before["message"].as_str().unwrap().contains("not recording"));
    let start = c.apply(json!({"type": "record", "enabled": true})).await;
    assert!(start["recording"].as_str().unwrap().starts_with("session-"));
    let t0 = start["time_s"].as_f64().unwrap();
    c.ok(json!({"type": "preset", "name": "C3"})).await;
    c.ok(json!({"type": "force", "hand": "left", "force": [0.0, 0.0, -15.0]})).await;
    c.ok(json!({"type": "controller", "name": "com_balance"})).await;
    let last = c.frame_after(Duration::from_millis(1500)).await;
    c.ok(json!({"type": "reset", "preset": "C1"})).await;
    let reset = c.frame_after(Duration::from_millis(500)).await;
    c.ok(json!({"type": "record", "enabled": false})).await;
    let saved = loop {
        let m = c.next_message().await;
        if m["type"] == "event" && m["event"] == "recording_saved" {
            break m;
        }
        assert_ne!(m["event"], "recording_failed", "{m}");
    };
    // Viewers learn the file's name, not where the server keeps it.
    assert!(saved.get("path").is_none(), "{saved}");
    let file = saved["file"].as_str().unwrap();
    assert!(!file.contains('/') && file.ends_with(".rrd"), "{saved}");
    let path = recordings.join(file);
    assert!(path.is_file() && saved["bytes"].as_u64().unwrap() > 10_000, "{saved}");
    // The file is also offered for download.
    let response = http_get(server.addr, saved["url"].as_str().unwrap()).await;
    let split = response.windows(4).position(|w| w == b"\r\n\r\n").expect("an HTTP response") + 4;
    assert!(response.starts_with(b"HTTP/1.1 200"), "{}", String::from_utf8_lossy(&response[..split]));
    assert_eq!((response.len() - split) as u64, saved["bytes"].as_u64().unwrap(), "download of {}", path.display());

    let recording = read(&path);
    let e = &recording["entities"];
    // Ticks recorded: from the start to the reset, then after it.
    let ticks =
        ((last["time_s"].as_f64().unwrap() - t0) / 0.02) as u64 + (reset["time_s"].as_f64().unwrap() / 0.02) as u64;
    let pelvis = rows(e, "/world/robot/pelvis");
    println!("recorded {pelvis} ticks (frames suggest >= {ticks})");
    assert!(pelvis >= ticks && pelvis < ticks + 40, "{pelvis} pelvis transforms for about {ticks} ticks");
    assert_eq!(rows(e, "/plots/joints/q"), pelvis);
    // Events: the force set when recording started, preset, force, controller, reset.
    assert!(rows(e, "/events") >= 5, "{}", e["/events"]);
    assert_eq!(e["/world/robot/pelvis/visual_0"]["static"], true);
}

/// `--rerun connect`: a live session streamed over gRPC to Rerun's own viewer binary (from the
/// rerun-sdk package; run headless with `--save`, it receives what a viewer window would show).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_session_streams_to_the_rerun_viewer() {
    let python = PathBuf::from(common::python());
    let viewer = python.parent().map(|d| d.join("rerun")).filter(|p| p.is_file()).unwrap_or_else(|| {
        panic!("no `rerun` beside {}: run the suite with tests/run_all.sh (it installs rerun-sdk)", python.display())
    });
    let received = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rerun-live.rrd");
    let _ = std::fs::remove_file(&received);
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut viewer_command = std::process::Command::new(&viewer);
    viewer_command
        .args(["--port", &port.to_string(), "--save"])
        .arg(&received)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    // A suite started in the background (`cmd &` without job control, nohup) hands its children
    // SIGINT ignored, and the viewer would then never finish its file: restore the default.
    // SAFETY: signal(2) is async-signal-safe, and the closure touches nothing else.
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(&mut viewer_command, || {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        });
    }
    let mut child = viewer_command.spawn().expect("start the Rerun viewer");
    // Wait for its gRPC port.
    for _ in 0..100 {
        if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let server = fame::serve::start(&fame::serve::ServeOptions {
        rerun: Some(format!("connect=127.0.0.1:{port}").parse().unwrap()),
        ..fame::serve::ServeOptions::loopback(
            PathBuf::from("no-such-policies"),
            PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rerun-recordings-live"),
        )
    })
    .await
    .unwrap();
    let mut c = ws::Client::connect(&server).await;
    c.ok(json!({"type": "load", "hands": "both", "mass_kg": 2.0})).await;
    c.frame_after(Duration::from_secs(3)).await;
    // Let the last batches arrive, then stop the viewer (SIGINT finishes its file).
    tokio::time::sleep(Duration::from_millis(500)).await;
    let _ = std::process::Command::new("kill").args(["-INT", &child.id().to_string()]).status();
    let interrupted = std::time::Instant::now();
    while child.try_wait().expect("wait for the viewer").is_none() {
        if interrupted.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("the Rerun viewer did not finish its file within 20 s of SIGINT");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let recording = read(&received);
    let e = &recording["entities"];
    let pelvis = rows(e, "/world/robot/pelvis");
    println!("the viewer received {pelvis} ticks of the live session");
    assert!(pelvis >= 120, "{pelvis} ticks in about 3 s of streaming");
    assert_eq!(e["/world/robot/pelvis/visual_0"]["static"], true, "geometry arrived");
    assert!(rows(e, "/events") >= 1, "the load event arrived");
}

/// Reads messages until a recording is announced saved: the last notice before it (why it
/// stopped), and the `recording_saved` event.
async fn until_saved(c: &mut ws::Client, timeout: Duration) -> (Option<String>, serde_json::Value) {
    let began = std::time::Instant::now();
    let mut notice = None;
    loop {
        assert!(began.elapsed() < timeout, "the recording did not stop at its cap within {timeout:?}");
        let m = c.next_message().await;
        if m["type"] == "event" && m["event"] == "notice" {
            notice = m["message"].as_str().map(str::to_string);
        }
        if m["type"] == "event" && m["event"] == "recording_saved" {
            return (notice, m);
        }
    }
}

/// A recording stops by itself at its cap (here 1.5 s; by default 10 min or 500 MB): every viewer
/// is told why, the file is announced once flushed, and it holds about the capped time.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_stops_at_its_cap() {
    let recordings = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rerun-recordings-capped");
    let _ = std::fs::remove_dir_all(&recordings);
    let options = fame::serve::ServeOptions {
        recording_cap: (1.5, 500_000_000),
        ..fame::serve::ServeOptions::loopback(PathBuf::from("no-such-policies"), recordings.clone())
    };
    let server = fame::serve::start(&options).await.unwrap();
    let mut c = ws::Client::connect(&server).await;
    let start = c.apply(json!({"type": "record", "enabled": true})).await;
    assert!(start["recording"].as_str().unwrap().starts_with("session-"));
    let began = std::time::Instant::now();
    let (notice, saved) = until_saved(&mut c, Duration::from_secs(10)).await;
    let stopped_after = began.elapsed().as_secs_f64();
    let notice = notice.expect("a notice says why");
    assert!(notice.contains("time cap"), "{notice}");
    assert!((1.4..4.0).contains(&stopped_after), "stopped {stopped_after:.2} s after it began");
    let frame = c.frame_after(Duration::from_millis(100)).await;
    assert!(frame["recording"].is_null(), "the frame still shows a recording: {}", frame["recording"]);
    let recording = read(&recordings.join(saved["file"].as_str().unwrap()));
    let pelvis = rows(&recording["entities"], "/world/robot/pelvis");
    // 1.5 s at 50 Hz, give or take the ticks around the start and the stop.
    assert!((60..=90).contains(&pelvis), "{pelvis} ticks recorded");
    // Stopping again is refused: nothing is recording.
    let again = c.request(json!({"type": "record", "enabled": false})).await;
    assert!(again["message"].as_str().unwrap().contains("not recording"), "{again}");
}

/// The size cap (here 300 kB, about half a second of a session): the recording stops with a
/// notice that names it, and the saved file is readable and not much past the cap (the cap is
/// checked every tick against what has reached the disk).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_stops_at_its_size_cap() {
    let recordings = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rerun-recordings-size-capped");
    let _ = std::fs::remove_dir_all(&recordings);
    let cap_bytes = 300_000;
    let options = fame::serve::ServeOptions {
        recording_cap: (600.0, cap_bytes),
        ..fame::serve::ServeOptions::loopback(PathBuf::from("no-such-policies"), recordings.clone())
    };
    let server = fame::serve::start(&options).await.unwrap();
    let mut c = ws::Client::connect(&server).await;
    c.apply(json!({"type": "record", "enabled": true})).await;
    let began = std::time::Instant::now();
    let (notice, saved) = until_saved(&mut c, Duration::from_secs(20)).await;
    let notice = notice.expect("a notice says why");
    assert!(notice.contains("size cap"), "{notice}");
    let file = recordings.join(saved["file"].as_str().unwrap());
    let bytes = std::fs::metadata(&file).unwrap().len();
    println!("stopped after {:.2} s at {bytes} bytes (cap {cap_bytes})", began.elapsed().as_secs_f64());
    assert!(bytes >= cap_bytes, "{bytes} bytes: stopped before the cap");
    assert!(bytes < 4 * cap_bytes, "{bytes} bytes: far past the cap");
    let recording = read(&file);
    assert!(rows(&recording["entities"], "/world/robot/pelvis") >= 10, "the capped file is readable");
}

/// Starting a recording with Unitree's meshes (27 MB of static geometry for the file) does not
/// stall the 50 Hz loop: the logger opens the file on its own thread while frames keep coming
/// (a stalled loop would also starve a real robot's command stream into the watchdog's damping,
/// 100 ms). Measured here: longest gap between frames 24 ms; 42 ms when the loop waited for the
/// logger (before the start became asynchronous), longer with a slow disk or a long queue.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn starting_a_recording_does_not_stall_the_loop() {
    let meshes = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/h1_2/meshes");
    assert!(meshes.is_dir(), "tests need ../shared beside the checkout");
    let recordings = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rerun-recordings-no-stall");
    let _ = std::fs::remove_dir_all(&recordings);
    let options = fame::serve::ServeOptions {
        meshes: Some(meshes),
        ..fame::serve::ServeOptions::loopback(PathBuf::from("no-such-policies"), recordings.clone())
    };
    let server = fame::serve::start(&options).await.unwrap();
    let mut c = ws::Client::connect(&server).await;
    c.frame_after(Duration::from_millis(200)).await;
    // The gaps between frames counted from before the command: a loop that waited on the logger
    // would show it as one long gap before the acknowledgement.
    c.next_message().await;
    let began = std::time::Instant::now();
    let mut last = began;
    c.send_raw(&json!({"type": "record", "enabled": true, "id": 77}).to_string()).await;
    let mut worst = Duration::ZERO;
    let mut frames = 0;
    while began.elapsed() < Duration::from_secs(2) {
        let m = c.next_message().await;
        if m["type"] == "state" {
            let now = std::time::Instant::now();
            worst = worst.max(now - last);
            last = now;
            frames += 1;
        }
    }
    println!("{frames} frames in the 2 s after the record button, longest gap {worst:?}");
    assert!(frames >= 80, "{frames} frames in 2 s");
    assert!(worst < Duration::from_millis(150), "the loop stalled for {worst:?}");
    c.apply(json!({"type": "record", "enabled": false})).await;
}
