//! Bundles brought from other code bases: every manifest field of the legged_gym-style HIM layout
//! changes the observation or the action exactly as `docs/reference/policy-bundle.md` documents (numbers
//! asserted on random-weight fixtures written by the project's ONNX writer), a 100 Hz bundle
//! ticks at 100 Hz, what the runtime cannot run is refused with a clear error, and in the
//! evaluation a trial the controller under test gave up on is a failure.

use std::path::{Path, PathBuf};

use fame::control::{Controller, PolicyController, Targets, TickInput, TickOutput};
use fame::eval::runner::PolicySource;
use fame::eval::{Protocol, run_trial_observed};
use fame::model::JointTables;
use fame::policy::manifest::{HistoryStart, ImuSource, Scale};
use fame::policy::{Manifest, PolicyBundle, Variant, fixture_graphs, write_bundle};
use fame::robot::RobotState;
use fame::sim::{SimConfig, Simulator};
use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Writes `manifest` with random-weight graphs of its layout into a fresh folder `name`.
fn write_fixture(name: &str, manifest: &Manifest) -> PathBuf {
    let dir = tmp(name);
    let graphs = fixture_graphs(manifest, &mut rand::rngs::StdRng::seed_from_u64(5));
    let graphs: Vec<(&str, Vec<u8>)> = graphs.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    write_bundle(&dir, manifest, &graphs).unwrap();
    dir
}

fn controller(dir: &Path) -> PolicyController {
    PolicyController::new("under-test", PolicyBundle::load(dir).unwrap(), JointTables::h12())
}

/// A state of the robot standing in its default pose, torso joint at 0.3 rad turning at
/// 0.5 rad/s, the pelvis pitched 0.2 rad and turning at [0.1, -0.2, 0.3] rad/s in its frame;
/// the torso IMU's reading follows from it.
fn moving_state() -> (RobotState, UnitQuaternion<f64>, Vector3<f64>) {
    let tables = JointTables::h12();
    let torso = tables.index("torso_joint").unwrap();
    let mut state = RobotState::at_rest(tables.default_pose());
    state.q_rad[torso] = 0.3;
    state.dq_radps[torso] = 0.5;
    for (j, dq) in state.dq_radps.iter_mut().enumerate() {
        if j != torso {
            *dq = 0.01 * j as f64;
        }
    }
    let pelvis = UnitQuaternion::from_euler_angles(0.0, 0.2, 0.0);
    let pelvis_gyro = Vector3::new(0.1, -0.2, 0.3);
    let waist = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3);
    state.imu.orientation = pelvis * waist;
    // ω_torso (torso frame) = Rz(q)ᵀ (ω_pelvis + q̇ z).
    state.imu.gyroscope_radps = waist.inverse() * (pelvis_gyro + Vector3::new(0.0, 0.0, 0.5));
    (state, pelvis, pelvis_gyro)
}

fn tick(c: &mut PolicyController, state: &RobotState, command: [f64; 3]) -> TickOutput {
    let tables = JointTables::h12();
    let targets = Targets {
        upper_body_rad: tables.groups.upper_body.iter().map(|&j| state.q_rad[j]).collect(),
        base_height_m: 0.9,
        velocity_command: command,
    };
    let input = TickInput { state, targets: &targets, hand_forces_world_n: [Vector3::zeros(); 2] };
    c.tick(&input).unwrap()
}

fn close(a: f32, b: f64, what: &str) {
    assert!((a as f64 - b).abs() < 1e-5, "{what}: {a} vs {b}");
}

/// The legged_gym layout's step: command x [2, 2, 0.25], the pelvis's angular velocity x 0.25
/// and gravity in the pelvis frame (from the torso IMU and the waist joint), q - q0, q̇ x 0.05,
/// clipped at ±100; 6 steps newest last, the older five zeros after a reset.
#[test]
fn the_legged_gym_layout_builds_its_observation_as_documented() {
    let manifest = Manifest::legged_gym_him("lg");
    let dir = write_fixture("layout_lg", &manifest);
    let mut c = controller(&dir);
    let (mut state, pelvis, pelvis_gyro) = moving_state();
    // A joint rate that the clip must catch: 4000 rad/s x 0.05 = 200 -> 100.
    state.dq_radps[3] = 4000.0;
    let out = tick(&mut c, &state, [0.5, -0.4, 0.8]);
    assert_eq!(out.observation.len(), 456);
    let (old, step) = out.observation.split_at(5 * 76);
    assert!(old.iter().all(|v| *v == 0.0), "the history starts at zeros");
    for (k, expected) in [1.0, -0.8, 0.2].iter().enumerate() {
        close(step[k], *expected, "command per-axis scale");
    }
    close(step[3], 0.9, "h_cmd");
    for k in 0..3 {
        close(step[4 + k], 0.25 * pelvis_gyro[k], "pelvis angular velocity x 0.25");
    }
    let gravity = pelvis.inverse() * Vector3::new(0.0, 0.0, -1.0);
    for k in 0..3 {
        close(step[7 + k], gravity[k], "gravity in the pelvis frame");
    }
    let q0 = &manifest.default_pose_rad;
    for j in 0..27 {
        close(step[10 + j], state.q_rad[j] - q0[j], "q - q0");
        let dq = (0.05 * state.dq_radps[j]).clamp(-100.0, 100.0);
        close(step[37 + j], dq, "q̇ x 0.05, clipped");
    }
    assert_eq!(step[37 + 3], 100.0, "clipped at +100");
    assert!(step[64..76].iter().all(|v| *v == 0.0), "no last action yet");
    // The next tick: the first step moves one slot back and the last action is the raw action.
    let second = tick(&mut c, &state, [0.5, -0.4, 0.8]);
    assert_eq!(&second.observation[4 * 76..5 * 76], step, "newest last: the previous step before the newest");
    for k in 0..12 {
        close(second.observation[5 * 76 + 64 + k], out.action[k] as f64, "last action");
    }

    // The same with the torso IMU and the first step filling the history: the gyro and gravity
    // are the torso IMU's own, every slot is the first step.
    let mut torso = manifest.clone();
    torso.observation.imu = ImuSource::Torso;
    torso.observation.history_start = HistoryStart::FirstStep;
    let mut c = controller(&write_fixture("layout_lg_torso", &torso));
    let out = tick(&mut c, &state, [0.5, -0.4, 0.8]);
    let step = &out.observation[5 * 76..];
    for slot in 0..5 {
        assert_eq!(&out.observation[slot * 76..(slot + 1) * 76], step, "slot {slot} holds the first step");
    }
    for k in 0..3 {
        close(step[4 + k], 0.25 * state.imu.gyroscope_radps[k], "torso angular velocity");
        close(step[7 + k], (state.imu.orientation.inverse() * Vector3::new(0.0, 0.0, -1.0))[k], "torso gravity");
    }
}

/// The pelvis frame the runtime derives from the torso IMU agrees with the simulator's own pelvis
/// (an independent reference: its rigid-body state) while the waist swings, before the robot
/// (held, not balanced) tips over: the orientation to 1e-9 rad; the angular velocity to 0.01
/// rad/s with the waist rate of the step before (rapier's link velocities trail its joint rates
/// by about a step), and to 0.1 rad/s with the current one (that lag times the waist's
/// acceleration, 16 rad/s²).
#[test]
fn the_derived_pelvis_imu_matches_the_simulated_pelvis() {
    let tables = JointTables::h12();
    let torso = tables.index("torso_joint").unwrap();
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let q = tables.default_pose();
    sim.reset(Some((&fame::sim::standing_base(sim.model(), &q, 0.0), &q)));
    let gains = tables.gains(fame::model::tables::GainSet::Training);
    let mut command = fame::robot::JointCommand::hold(&q, &gains);
    let (mut angle, mut lagged, mut current, mut fastest) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut previous_rate = 0.0;
    for step in 0..240 {
        // The waist swings ±0.4 rad at 1 Hz.
        let t = step as f64 * fame::sim::PHYSICS_DT_S;
        command.q_target_rad[torso] = 0.4 * (std::f64::consts::TAU * t).sin();
        command.dq_target_radps[torso] = 0.4 * std::f64::consts::TAU * (std::f64::consts::TAU * t).cos();
        sim.set_command(command.clone());
        sim.step();
        let s = sim.state();
        let derive = |rate| {
            fame::control::policy_controller::pelvis_imu(
                &s.measured.imu.orientation,
                &s.measured.imu.gyroscope_radps,
                s.measured.q_rad[torso],
                rate,
            )
        };
        let pelvis = sim.body_pose(0).rotation;
        let pelvis_gyro = pelvis.inverse() * s.base_angvel_world_radps;
        let (orientation, gyro) = derive(s.dq_true_radps[torso]);
        // After the first 0.1 s (the start's jerk).
        if step >= 20 {
            angle = angle.max(orientation.angle_to(&pelvis));
            current = current.max((gyro - pelvis_gyro).norm());
            lagged = lagged.max((derive(previous_rate).1 - pelvis_gyro).norm());
        }
        fastest = fastest.max(s.dq_true_radps[torso].abs());
        previous_rate = s.dq_true_radps[torso];
    }
    println!(
        "waist up to {fastest:.2} rad/s; pelvis from the torso IMU: {angle:.1e} rad, {lagged:.1e} rad/s (rate of the \
         step before), {current:.3} rad/s (current rate)"
    );
    assert!(fastest > 1.5, "the waist moved: {fastest} rad/s");
    assert!(sim.body_pose(0).translation.z > 0.95, "still standing");
    assert!(angle < 1e-9 && lagged < 0.01 && current < 0.1, "{angle} {lagged} {current}");
}

/// Per-joint action scales, the raw clip and the per-joint clip of the scaled action: the targets
/// are q0 + clamp(scale_k clip(a_k), low_k, high_k); the observation's last action is the raw
/// clipped one.
#[test]
fn action_scales_and_clips_act_joint_by_joint() {
    let mut manifest = Manifest::legged_gym_him("clips");
    let scales: Vec<f64> = (0..12).map(|k| 0.1 + 0.05 * k as f64).collect();
    manifest.action.scale = Scale::PerEntry(scales.clone());
    manifest.action.clip = Some(0.05);
    // Narrow, asymmetric ranges so that the clip acts; every other joint a wide one.
    let ranges: Vec<[f64; 2]> = (0..12).map(|k| if k % 2 == 0 { [-0.001, 0.002] } else { [-1.0, 1.0] }).collect();
    manifest.action.scaled_clip_rad = Some(ranges.clone());
    let mut c = controller(&write_fixture("layout_clips", &manifest));
    let (state, ..) = moving_state();
    let out = tick(&mut c, &state, [0.0; 3]);
    let tables = JointTables::h12();
    let mut clipped = 0;
    for (k, &motor) in tables.groups.action.iter().enumerate() {
        let a = out.action[k] as f64;
        assert!(a.abs() <= 0.05 + 1e-7, "raw clip: {a}");
        let expected = manifest.default_pose_rad[motor] + (scales[k] * a).clamp(ranges[k][0], ranges[k][1]);
        assert!((out.command.q_target_rad[motor] - expected).abs() < 1e-9, "joint {k}");
        clipped += usize::from((scales[k] * a) != (scales[k] * a).clamp(ranges[k][0], ranges[k][1]));
    }
    assert!(clipped >= 2, "the per-joint clip acted on {clipped} joints");
    let second = tick(&mut c, &state, [0.0; 3]);
    for k in 0..12 {
        close(second.observation[5 * 76 + 64 + k], out.action[k] as f64, "last action is the raw clipped action");
    }
}

/// A 100 Hz bundle ticks twice per 20 ms period (a 200 Hz one four times): the state it last saw
/// is 10 (15) ms into the period, and its history's previous step is the state 10 (5) ms before.
#[test]
fn a_100_hz_bundle_runs_at_100_hz() {
    for (rate, ticks) in [(100.0, 2), (200.0, 4), (50.0, 1)] {
        let mut manifest = Manifest::legged_gym_him("rate");
        manifest.control_rate_hz = rate;
        manifest.action.clip = Some(0.01);
        let dir = write_fixture(&format!("layout_rate_{rate}"), &manifest);
        let mut control = fame::control::ControlLoop::with_bundles(&[("fast".into(), dir)]).unwrap();
        control.switch_to("fast").unwrap();
        assert_eq!(control.ticks_per_period(), ticks);
        let mut sim = Simulator::h12(SimConfig::default()).unwrap();
        let tables = JointTables::h12();
        let q = tables.default_pose();
        sim.reset(Some((&fame::sim::standing_base(sim.model(), &q, 0.0), &q)));
        let targets = Targets {
            upper_body_rad: tables.groups.upper_body.iter().map(|&j| q[j]).collect(),
            base_height_m: 1.0,
            velocity_command: [0.0; 3],
        };
        // Every state in order: the one at the start, then each physics step's.
        let mut timeline = vec![fame::robot::Robot::state(&mut sim)];
        for period in 0..5 {
            let start = sim.time_s();
            let before = timeline.len();
            let (seen, report) =
                fame::closed_loop::control_period_observed(&mut sim, &mut control, &targets, &mut |s| {
                    timeline.push(s.clone())
                });
            assert!(report.fallback.is_none());
            assert_eq!(timeline.len() - before, 4, "4 physics steps a period");
            let last_tick_s = start + 0.020 * (ticks - 1) as f64 / ticks as f64;
            assert!(
                (seen.time_s - last_tick_s).abs() < 1e-9,
                "{rate} Hz: last tick at {} s, not {last_tick_s}",
                seen.time_s
            );
            if ticks > 1 {
                // The slot before the newest (newest last) holds the tick before's joint angles:
                // one share of the period earlier, in this period.
                let previous = &timeline[period * 4 + (ticks - 2) * 4 / ticks];
                let slot = &report.output.observation[4 * 76..5 * 76];
                for j in 0..27 {
                    close(slot[10 + j], previous.q_rad[j] - q[j], "the previous tick's q");
                }
            }
        }
    }
}

/// What the runtime cannot run is refused by name: an unsupported rate, a scale of the wrong
/// length, implicit drives, an empty or inverted clip range.
#[test]
fn what_the_runtime_cannot_run_is_refused_with_a_clear_error() {
    let base = Manifest::legged_gym_him("bad");
    type Edit = Box<dyn Fn(&mut Manifest)>;
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|m| m.control_rate_hz = 75.0), "control_rate_hz 75"),
        (
            Box::new(|m| m.observation.terms[0].scale = Scale::PerEntry(vec![2.0, 2.0])),
            "observation term `command`: the scale has 2 entries for 3 numbers",
        ),
        (Box::new(|m| m.joint_drive = "implicit_position".into()), "explicit PD only"),
        (Box::new(|m| m.action.scaled_clip_rad.as_mut().unwrap()[3] = [0.2, -0.2]), "left_knee_joint"),
        (Box::new(|m| m.action.scale = Scale::PerEntry(vec![0.25; 11])), "action: the scale has 11 entries"),
        (Box::new(|m| m.observation.clip = Some(0.0)), "observation `clip` must be positive"),
    ];
    for (k, (edit, expected)) in cases.iter().enumerate() {
        let mut m = base.clone();
        edit(&mut m);
        let dir = tmp(&format!("layout_bad_{k}"));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("manifest.json"), serde_json::to_string(&m).unwrap()).unwrap();
        let error = PolicyBundle::load(&dir).unwrap_err().to_string();
        assert!(error.contains(expected), "case {k}: `{error}` lacks `{expected}`");
    }
}

/// A bundle whose actions are NaN falls back to `com_balance`, which stands: the trial is a
/// failure of the controller under test, reported as a fallback.
#[test]
fn a_fallback_trial_counts_as_a_failure() {
    let manifest = Manifest::legged_gym_him("nan");
    let dir = tmp("layout_nan");
    let mut graphs = fixture_graphs(&manifest, &mut rand::rngs::StdRng::seed_from_u64(1));
    // The policy graph with NaN weights: written by the same writer.
    let mut head = fame::policy::PaperNetworks::random(&manifest, &mut rand::rngs::StdRng::seed_from_u64(1)).head;
    head.layers[0].weight.iter_mut().for_each(|w| *w = f32::NAN);
    graphs[1].1 = fame::policy::onnx_writer::mlp_graph(&head, "obs", "actions", "NaN policy");
    let graphs: Vec<(&str, Vec<u8>)> = graphs.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    write_bundle(&dir, &manifest, &graphs).unwrap();
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let mut control = fame::control::ControlLoop::with_bundles(&[("nan".into(), dir)]).unwrap();
    let protocol = Protocol { horizon_s: 2.0, ..Default::default() };
    let mut spec = protocol.trial("C1", 0);
    spec.forces_n = [[0.0; 3]; 2];
    let result = run_trial_observed(&mut sim, &mut control, "nan", &spec, &protocol, &mut |_| {}).unwrap();
    assert!(result.fell_back && result.time_of_fall_s.is_none(), "com_balance took over and stood: {result:?}");
    assert!(!result.success, "a fallback is not a success");
    let controllers = vec![("nan".to_string(), Some(Variant::Custom))];
    let configs = vec!["C1".to_string()];
    let md = fame::eval::report::markdown(std::slice::from_ref(&result), &controllers, &configs, "t", None);
    assert!(md.contains("| C1 | 0.0 ["), "{md}");
    assert!(md.contains("counted as failures): nan 1"), "{md}");
    assert!(!md.contains("paper custom"), "no paper figure for a custom policy: {md}");
    let csv = fame::eval::report::csv(&[result], &controllers, &configs);
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(
        (row[0], row[3], row[7], row[8]),
        ("C1", "0", "", "1"),
        "successes 0, no paper figure, 1 fallback: {csv}"
    );
}

/// Fixed forces and an onset: every trial meets the same forces, which start at the onset.
#[test]
fn fixed_forces_start_at_their_onset() {
    let forces = [[0.0, 0.0, -20.0], [5.0, 0.0, -20.0]];
    let protocol = Protocol { horizon_s: 1.0, fixed_forces_n: Some(forces), force_onset_s: 0.5, ..Default::default() };
    let drawn = Protocol { horizon_s: 1.0, ..Default::default() };
    for trial in 0..3 {
        let spec = protocol.trial("C2", trial);
        assert_eq!(spec.forces_n, forces);
        assert_eq!(spec.base_height_m, drawn.trial("C2", trial).base_height_m, "h_cmd drawn as before");
        assert_eq!(spec.force_onset_s, 0.5);
    }
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let mut control = fame::control::ControlLoop::with_bundles(&[]).unwrap();
    let spec = protocol.trial("C2", 0);
    let mut seen = Vec::new();
    run_trial_observed(&mut sim, &mut control, "com_balance", &spec, &protocol, &mut |tick| {
        seen.push((tick.state.measured.time_s, tick.state.hand_forces_world_n))
    })
    .unwrap();
    for (t, f) in &seen {
        let expected = if *t >= 0.5 - 1e-9 { forces } else { [[0.0; 3]; 2] };
        assert_eq!(f.map(|v| [v.x, v.y, v.z]), expected, "at {t:.2} s");
    }
}

/// Controllers named as a user writes them: by folder name, `NAME=DIR`, or a path.
#[test]
fn bundles_are_found_by_name_or_by_path() {
    let entries: Vec<String> =
        ["com_balance", "fame", "mine=/data/h12_him", "../elsewhere/other_policy"].map(String::from).into();
    let (names, source) = PolicySource::with_entries("policies", &entries).unwrap();
    assert_eq!(names, ["com_balance", "fame", "mine", "other_policy"]);
    assert_eq!(source.dir_of("fame"), PathBuf::from("policies/fame"));
    assert_eq!(source.dir_of("mine"), PathBuf::from("/data/h12_him"));
    assert_eq!(source.dir_of("other_policy"), PathBuf::from("../elsewhere/other_policy"));
    let twice: Vec<String> = ["a=/x", "a=/y"].map(String::from).into();
    assert!(PolicySource::with_entries("policies", &twice).unwrap_err().contains("distinct"));
    let built_in: Vec<String> = ["com_balance=/x".to_string()].into();
    assert!(PolicySource::with_entries("policies", &built_in).unwrap_err().contains("built-in"));
}

/// `fame bundle template --layout legged_gym-him` prints a manifest that loads with fixture
/// graphs; `fame bundle check` prints the layout entry by entry and one tick's action.
#[test]
fn the_cli_writes_the_template_and_checks_it() {
    let dir = tmp("layout_cli");
    let fame = env!("CARGO_BIN_EXE_fame");
    let out =
        std::process::Command::new(fame).args(["bundle", "template", "--layout", "legged_gym-him"]).output().unwrap();
    assert!(out.status.success());
    let printed: Manifest = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(printed, Manifest::legged_gym_him("legged_gym-him"));
    let status = std::process::Command::new(fame)
        .args(["bundle", "fixture", "--layout", "legged_gym-him", "--variant", "custom"])
        .arg(&dir)
        .status()
        .unwrap();
    assert!(status.success());
    let out = std::process::Command::new(fame).args(["bundle", "check"]).arg(&dir).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("actor input 456 = 6 steps x 76 (newest last; the history starts at zeros"), "{text}");
    assert!(text.contains("     2  command              yaw rate (rad/s)"), "{text}");
    assert!(text.contains("x 0.25"), "{text}");
    let rows =
        text.lines().filter(|l| l.trim_start().starts_with("right_") || l.trim_start().starts_with("left_")).count();
    assert!(rows >= 12, "one row per action joint:\n{text}");
}

/// The two complete manifests in `docs/reference/policy-bundle.md` are what the templates print: the paper's
/// FAME and the legged_gym-style layout (the documentation cannot drift from the code).
#[test]
fn the_documented_manifests_are_the_templates() {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/reference/policy-bundle.md")).unwrap();
    let blocks: Vec<Manifest> = readme
        .split("```json")
        .skip(1)
        .map(|rest| serde_json::from_str(rest.split("```").next().unwrap()).unwrap())
        .collect();
    assert_eq!(blocks.len(), 2);
    let paper = Manifest::paper(Variant::Fame, "fame", fame::policy::onnx_writer::HistoryOrder::NewestFirst);
    assert_eq!(blocks[0], paper);
    assert_eq!(blocks[1], Manifest::legged_gym_him("legged_gym-him"));
}
