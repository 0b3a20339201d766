//! The real-robot path over DDS, tested offline: each test moves its thread into a network
//! namespace of its own (only `lo`, multicast on), so everything it sends stays inside, and every
//! process it starts inherits that. Unitree's own Python SDK (PyPI `unitree_sdk2` on
//! `cyclonedds`, see tests/reference/unitree_sdk_peer.py) is the independent peer.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fame::robot::{JointCommand, OperatorRequest, Robot, Supervised};
use fame::unitree::client::{H12_MOTORS, state_from_message};
use fame::unitree::dds::{DdsConfig, RobotLink};
use fame::unitree::messages::{LowState, MOTOR_ENABLED};

/// One DDS test at a time: their timing figures are measured, and two at once on 2 cores would
/// measure each other.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// This thread (and what it starts) in a fresh network namespace with loopback up; holds the
/// one-at-a-time lock until the test ends.
fn isolated_network() -> std::sync::MutexGuard<'static, ()> {
    let guard = ONE_AT_A_TIME.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    // SAFETY: unshare(2) with CLONE_NEWNET affects the calling thread only; nothing is shared.
    let rc = unsafe { libc::unshare(libc::CLONE_NEWNET) };
    assert_eq!(
        rc,
        0,
        "unshare(CLONE_NEWNET) failed: {} (the DDS tests need root or CAP_SYS_ADMIN)",
        std::io::Error::last_os_error()
    );
    for args in [
        &["link", "set", "lo", "up"][..],
        &["link", "set", "lo", "multicast", "on"],
        &["route", "add", "224.0.0.0/4", "dev", "lo"],
    ] {
        let status = Command::new("ip").args(args).status().expect("ip (iproute2)");
        assert!(status.success(), "ip {args:?}");
    }
    guard
}

fn fame() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fame"))
}

/// Runs the SDK peer; its JSON report.
fn sdk_peer(args: &[&str], timeout: Duration) -> serde_json::Value {
    let mut child = Command::new(common::python())
        .arg("tests/reference/unitree_sdk_peer.py")
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .expect("python");
    let start = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if start.elapsed() > timeout {
            let _ = child.kill();
            panic!("the SDK peer ran past {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().expect("output");
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().unwrap_or("")).unwrap_or_else(|e| panic!("peer said `{text}`: {e}"))
}

/// Unitree's SDK reads `fame virtual-h12`'s rt/lowstate (every CRC checks on its side) and holds
/// a pose with rt/lowcmd: every joint within 0.02 rad, the robot counting no bad command.
#[test]
fn unitrees_sdk_reads_and_drives_the_virtual_h12() {
    let _network = isolated_network();
    let robot_run_s = 12.0;
    let virtual_robot = fame()
        .args(["virtual-h12", "--gantry", "fixed", "--duration", &robot_run_s.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("fame virtual-h12");
    let peer = sdk_peer(&["drive", "5"], Duration::from_secs(30));
    let out = virtual_robot.wait_with_output().expect("virtual-h12 ends by itself");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("virtual-h12 report");
    println!("SDK: {peer}\nvirtual H1_2: {report}");
    assert_eq!(peer["bad_crc"], 0, "{peer}");
    assert_eq!(peer["sdk_crc_bad"], 0, "Unitree's own CRC disagrees: {peer}");
    assert!(peer["sdk_crc_checked"].as_u64().unwrap() > 10, "{peer}");
    assert!(peer["states"].as_u64().unwrap() > 500, "{peer}");
    assert_eq!(peer["mode_machine"], 6);
    assert!((peer["quaternion_norm"].as_f64().unwrap() - 1.0).abs() < 1e-5);
    // 500 Hz: the robot publishes a state every 2 ms of its run and its tick (ms) advances 2 a
    // state. The peer's own view lags on a loaded machine (Python, a callback a state, in order):
    // from it only that the stream is live (the tick advanced over at least half the wall time).
    assert!(report["states_published"].as_f64().unwrap() > 0.97 * robot_run_s * 500.0, "{report}");
    assert_eq!(peer["tick_step_median_ms"], 2, "{peer}");
    let watched_ms = peer["watched_s"].as_f64().unwrap() * 1e3;
    assert!(watched_ms > 4000.0, "{peer}");
    assert!(peer["ticks"].as_f64().unwrap() > 0.5 * watched_ms, "{peer}");
    assert!(peer["max_joint_error_rad"].as_f64().unwrap() < 0.02, "{peer}");
    assert_eq!(report["commands_bad_crc"], 0);
    assert!(report["commands_applied"].as_u64().unwrap() > 200, "{report}");
}

/// `fame serve --robot dds` against a robot played by Unitree's SDK: limp first, then a soft move
/// that ends on the default pose, every command sealed with a CRC the SDK side accepts and echoing
/// the robot's `mode_machine`; the robot falls silent for 0.4 s and damping comes within the
/// deadline (seen from Python, so with its latency) and stays latched.
#[test]
fn fame_serve_commands_an_sdk_robot_through_the_safety_sequence() {
    let _network = isolated_network();
    let mut server = fame()
        .args(["serve", "--robot", "dds", "--iface", "lo", "--domain", "1", "--addr", "127.0.0.1:0"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("fame serve");
    let peer = sdk_peer(&["robot", "5", "3.5", "0.4"], Duration::from_secs(40));
    let _ = server.kill();
    let _ = server.wait();
    println!("SDK robot: {peer}");
    assert!(peer["commands"].as_u64().unwrap() > 500, "{peer}");
    assert_eq!(peer["bad_crc"], 0, "{peer}");
    assert_eq!(peer["sdk_crc_bad"], 0, "Unitree's own CRC disagrees: {peer}");
    assert!(peer["sdk_crc_checked"].as_u64().unwrap() > 10, "{peer}");
    assert_eq!(peer["mode_machine_echoed"], true);
    assert_eq!(peer["enabled_slots"], H12_MOTORS);
    assert!(peer["zero_torque_commands"].as_u64().unwrap() > 20, "{peer}");
    let stiff = peer["first_stiff_s"].as_f64().expect("the soft move began");
    assert!((0.3..2.0).contains(&stiff), "{peer}");
    assert!(peer["hold_target_error_rad"].as_f64().unwrap() < 1e-4, "{peer}");
    let damping = peer["damping_after_silence_s"].as_f64().expect("damping after the silence");
    // Python's clock and scheduling are in this figure; the precise one is the watchdog test's.
    assert!((0.09..0.2).contains(&damping), "damping {damping} s after the last state: {peer}");
    assert_eq!(peer["damping_at_end"], true, "damping is latched: {peer}");
}

/// A valid state of a robot standing in the default pose.
fn standing_state(tick: u32) -> LowState {
    let q0 = fame::model::JointTables::h12().default_pose();
    let mut m = LowState { tick, mode_machine: 6, ..LowState::default() };
    m.imu_state.quaternion = [1.0, 0.0, 0.0, 0.0];
    m.imu_state.accelerometer = [0.0, 0.0, 9.81];
    for (j, q) in q0.iter().enumerate() {
        m.motor_state[j].mode = MOTOR_ENABLED;
        m.motor_state[j].q = *q as f32;
    }
    m.seal();
    m
}

/// The watchdog, measured in one process against a Rust robot peer: bad-CRC states are dropped
/// and counted without a fault; when the states stop, the first damping command leaves between
/// 100 ms (the deadline) and 120 ms after the last state received.
#[test]
fn the_watchdog_damps_within_20_ms_of_the_deadline_and_bad_crcs_are_counted() {
    let _network = isolated_network();
    let config = DdsConfig::loopback();
    let mut peer = RobotLink::robot(&config).expect("robot side");
    let mut robot = fame::unitree::DdsRobot::connect(&config).expect("controller side");
    let q0 = fame::model::JointTables::h12().default_pose();
    let controller = JointCommand::default_pose(fame::model::JointTables::h12());
    let mut tick = 0u32;
    let start = Instant::now();
    let publish = |peer: &mut RobotLink, tick: &mut u32, bad: bool| {
        *tick += 2;
        let mut m = standing_state(*tick);
        if bad {
            m.crc ^= 1;
        }
        peer.write(m).expect("write");
    };
    // Up to hold (0.5 s limp + 2 s soft move), the control loop posting at 50 Hz meanwhile.
    while start.elapsed() < Duration::from_secs(10) && robot.status().state != "hold" {
        publish(&mut peer, &mut tick, false);
        robot.advance(&mut |_, _| {});
        robot.command(&controller);
        std::thread::sleep(Duration::from_millis(2));
    }
    assert_eq!(robot.status().state, "hold", "{:?}", robot.status());
    robot.request(OperatorRequest::Start).unwrap();
    // Three bad states among good ones: counted, dropped, no fault.
    let t_bad = Instant::now();
    let mut k = 0;
    while t_bad.elapsed() < Duration::from_millis(300) {
        publish(&mut peer, &mut tick, k % 20 == 5 && k < 60);
        if k % 10 == 0 {
            robot.command(&controller);
        }
        robot.advance(&mut |s, _| assert!(s.q_rad.iter().zip(&q0).all(|(a, b)| (a - b).abs() < 1e-6)));
        k += 1;
        std::thread::sleep(Duration::from_millis(2));
    }
    let status = robot.status();
    // Three were sent; the reader keeps the last sample only, so one overwritten before the
    // thread read it is not seen at all.
    assert!((1..=3).contains(&status.crc_errors), "{status:?}");
    assert_eq!(status.state, "running", "{status:?}");
    // The states stop: watch the commands until damping.
    let _ = peer.take_all();
    // Two clocks. This test's, started *before* the last state goes out (the robot cannot have it
    // earlier, so damping sooner than 100 ms on it is an early watchdog, whatever the supervisor
    // recorded); started after the send instead, a preemption between the send and the clock read
    // made it read 98.5 ms under load. And the supervisor's own record of the last state received
    // (the same process's clock), from which the 20 ms past the deadline is counted.
    let before_last_sent = Instant::now();
    publish(&mut peer, &mut tick, false);
    let last_sent = Instant::now();
    let (since_sending, damping_after_ms) = loop {
        robot.command(&controller); // the control loop keeps posting: only the states are gone
        let damped = peer.take_all().iter().any(|c| {
            (0..H12_MOTORS).all(|j| c.motor_cmd[j].kp == 0.0 && c.motor_cmd[j].kd == 8.0) && c.crc == c.compute_crc()
        });
        if damped {
            break (before_last_sent.elapsed(), robot.status().state_age_ms.expect("states were received"));
        }
        assert!(last_sent.elapsed() < Duration::from_secs(1), "no damping within 1 s of the last state");
        std::thread::sleep(Duration::from_micros(200));
    };
    println!(
        "damping seen {damping_after_ms:.1} ms after the last state received, {:.1} ms after it was sent (deadline 100 ms)",
        since_sending.as_secs_f64() * 1e3
    );
    assert!(
        since_sending >= Duration::from_millis(100),
        "{since_sending:?} since sending: damping before the deadline"
    );
    assert!(damping_after_ms >= 100.0, "{damping_after_ms:.1} ms: damping before the deadline");
    assert!(damping_after_ms <= 120.0, "{damping_after_ms:.1} ms: more than 20 ms past the deadline");
    assert_eq!(robot.status().state, "damping");
}

/// The message's slots map to the project's motor order, the IMU quaternion is w-first, the tick
/// is ms.
#[test]
fn a_state_message_reads_in_the_projects_motor_order() {
    let mut m = standing_state(1234);
    m.motor_state[16].q = 1.25;
    m.motor_state[30].q = 9.0; // a slot the H1_2 does not use
    // w first: 90° about x (read x-first it would be a different rotation about another axis).
    let h = std::f32::consts::FRAC_1_SQRT_2;
    m.imu_state.quaternion = [h, h, 0.0, 0.0];
    let s = state_from_message(&m);
    assert_eq!(s.q_rad.len(), H12_MOTORS);
    assert_eq!(s.q_rad[16], 1.25);
    assert!((s.time_s - 1.234).abs() < 1e-12);
    let (axis, angle) = s.imu.orientation.axis_angle().expect("a rotation");
    assert!((angle - std::f64::consts::FRAC_PI_2).abs() < 1e-6, "{angle}");
    assert!((axis.x - 1.0).abs() < 1e-6, "{axis:?}");
}

/// The browser UI on the real-robot path, in Debian's Chromium (web/e2e/dds.e2e.mjs): the safety
/// panel reaches hold, the simulator's controls are disabled and no truth is shown, Start runs
/// FAME and the virtual H1_2 stands 3 s, E-stop damps.
#[test]
fn the_ui_drives_the_virtual_h12_through_the_safety_sequence() {
    let _network = isolated_network();
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    assert!(std::path::Path::new(&chromium).exists(), "no Chromium at {chromium}: `apt-get install chromium`");
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    // Chromium's software rendering takes a core: the robot and its server are given the CPU
    // first (as a real robot's link has its own), so that its 100 ms watchdog measures the link.
    let niced = || {
        let mut c = Command::new("nice");
        c.args(["-n", "-10", env!("CARGO_BIN_EXE_fame")]);
        c
    };
    let mut virtual_robot = niced()
        // Killed when the page is done; the duration only bounds it should the test die first
        // (long enough for a loaded CI machine, where this test has taken over a minute).
        .args(["virtual-h12", "--duration", "240"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("fame virtual-h12");
    let mut server = niced()
        .args(["serve", "--robot", "dds", "--iface", "lo", "--domain", "1", "--addr", "127.0.0.1:8093"])
        .args(["--token", "dds-e2e-token", "--policies"])
        .arg(root.join("policies"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("fame serve");
    // The server is up once its port answers.
    let start = Instant::now();
    while std::net::TcpStream::connect("127.0.0.1:8093").is_err() {
        assert!(start.elapsed() < Duration::from_secs(20), "fame serve did not start");
        std::thread::sleep(Duration::from_millis(100));
    }
    let artifacts = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dds-e2e");
    let output = Command::new("node")
        .arg(root.join("web/e2e/dds.e2e.mjs"))
        .current_dir(root.join("web"))
        .env("FAME_URL", "http://127.0.0.1:8093/?token=dds-e2e-token")
        .env("FAME_ARTIFACTS", &artifacts)
        .env("CHROMIUM", chromium)
        .output()
        .expect("node");
    let _ = server.kill();
    let _ = virtual_robot.kill();
    let _ = (server.wait(), virtual_robot.wait());
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    for check in [
        "real robot panel reaches hold",
        "simulator controls disabled",
        "no ground truth shown",
        "start runs the controller",
        "the virtual robot stands",
        "e-stop damps",
        "no page errors",
    ] {
        assert!(stdout.contains(&format!("ok   {check}")), "`{check}` did not pass:\n{stdout}");
    }
    assert!(output.status.success(), "{stdout}");
}

/// `fame identify` on the real-robot path: the virtual H1_2 in a fixed gantry, its arm joints
/// each with their own figures (drawn within ±50 % of Unitree's set), driven over DDS through
/// the safety supervisor (wait for `hold`, Start) at the robot's 500 Hz for 20 s of excitation:
/// every armature, damping and friction comes back within 10 %.
#[test]
fn fame_identify_recovers_the_virtual_robots_joints_over_dds() {
    use fame::model::JointModel;
    use rand::{Rng, SeedableRng};
    let _network = isolated_network();
    let tables = fame::model::JointTables::h12();
    let mut truth = JointModel::named("unitree_mujoco").unwrap();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(41);
    for &j in tables.groups.left_arm.iter().chain(&tables.groups.right_arm) {
        let d = &mut truth.joints[j];
        for value in [&mut d.armature_kgm2, &mut d.damping_nms, &mut d.friction_nm] {
            *value *= rng.random_range(0.5..1.5);
        }
    }
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("identify-dds");
    std::fs::create_dir_all(&dir).unwrap();
    let truth_file = dir.join("truth.toml");
    std::fs::write(&truth_file, truth.to_toml("truth", "drawn for the test")).unwrap();
    let mut virtual_robot = fame()
        .args(["virtual-h12", "--gantry", "fixed", "--duration", "120", "--joint-model"])
        .arg(&truth_file)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("fame virtual-h12");
    let start = Instant::now();
    let output = fame()
        .args(["identify", "--robot", "dds", "--iface", "lo", "--domain", "1", "--duration", "20", "--json", "--out"])
        .arg(dir.join("identified.toml"))
        .output()
        .expect("fame identify");
    let _ = virtual_robot.kill();
    let _ = virtual_robot.wait();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "fame identify failed: {}", String::from_utf8_lossy(&output.stderr));
    let report: serde_json::Value = serde_json::from_str(&stdout).expect("identify's JSON");
    let identified = JointModel::named(dir.join("identified.toml").to_str().unwrap()).unwrap();
    let mut worst = [0.0f64; 3];
    for j in report["fit"]["joints"].as_array().unwrap() {
        let motor = j["motor"].as_u64().unwrap() as usize;
        let (t, got) = (truth.joints[motor], identified.joints[motor]);
        let errors = [
            (got.armature_kgm2 - t.armature_kgm2) / t.armature_kgm2,
            (got.damping_nms - t.damping_nms) / t.damping_nms,
            (got.friction_nm - t.friction_nm) / t.friction_nm,
        ];
        for (w, e) in worst.iter_mut().zip(errors) {
            *w = w.max(e.abs());
        }
    }
    eprintln!(
        "identify over DDS: {} samples in {:.0} s, lag {}, worst errors armature {:.1} %, damping {:.1} %, friction {:.1} %",
        report["fit"]["samples"],
        start.elapsed().as_secs_f64(),
        report["fit"]["lag_samples"],
        100.0 * worst[0],
        100.0 * worst[1],
        100.0 * worst[2]
    );
    assert_eq!(report["fit"]["joints"].as_array().unwrap().len(), 14);
    assert!(worst.iter().all(|w| *w <= 0.10), "worst relative errors (armature, damping, friction): {worst:?}");
}
