//! The simulator's validation (issue: simulation, tests 7a-d), each asserting numbers, plus
//! determinism, snapshots and independent instances.

mod common;

use fame::model::{JointModel, JointTables};
use fame::sim::validation::{self, PASSIVE_FALL_HEIGHT_M};
use fame::sim::{JointCommand, SimConfig, Simulator};
use nalgebra::Vector3;

/// 7a: PD at the training gains cannot hold the default pose up; MuJoCo on Unitree's MJCF,
/// set up the same way by tests/reference/mujoco_reference.py, falls forward after 1.6-1.8 s.
/// The project's robot falls the same way, within 30 % of MuJoCo's time.
#[test]
fn passive_fall_matches_mujoco() {
    let mjcf = common::shared_dir().join("h1_2/h1_2_handless.xml");
    let out = common::run_reference("mujoco_reference.py", &[mjcf.to_str().unwrap(), "fall"]);
    let reference: serde_json::Value = serde_json::from_str(&out).unwrap();
    let mujoco_s = reference["time_to_fall_s"].as_f64().expect("MuJoCo's robot falls");
    let mujoco_dx = reference["displacement_at_fall_m"][0].as_f64().unwrap();
    let ours = validation::passive_fall(fame::sim::Physics::Rapier, 5.0, &JointModel::project());
    let ours_s = ours.time_to_fall_s.expect("the project's robot falls");
    let [dx, dy, _] = ours.displacement_at_fall_m.unwrap();
    eprintln!(
        "fall below {PASSIVE_FALL_HEIGHT_M} m: ours {ours_s:.3} s (dx {dx:.3} m), MuJoCo {mujoco_s:.3} s (dx {mujoco_dx:.3} m); \
         pelvis start {:.4} vs {:.4} m",
        ours.initial_pelvis_z_m,
        reference["initial_pelvis_z_m"].as_f64().unwrap()
    );
    assert!((1.3..=2.2).contains(&mujoco_s), "MuJoCo reference out of its measured range: {mujoco_s}");
    assert!((ours_s - mujoco_s).abs() <= 0.3 * mujoco_s, "ours {ours_s} s vs MuJoCo {mujoco_s} s");
    // Forward, like MuJoCo's: mostly along +x.
    assert!(dx > 0.3 && mujoco_dx > 0.3 && dy.abs() < 0.2 * dx, "dx {dx} dy {dy}");
    // Both start with the soles flat on the floor, so the pelvis heights agree.
    assert!((ours.initial_pelvis_z_m - reference["initial_pelvis_z_m"].as_f64().unwrap()).abs() < 1e-3);
}

/// 7a: pelvis fixed in the air: the PD settles at the default pose minus gravity's sag.
#[test]
fn fixed_base_pd_sags_as_gravity_predicts() {
    let comparisons = validation::fixed_base_sag(fame::sim::Physics::Rapier, 6.0, &JointModel::project());
    let mut worst = (0.0f64, String::new());
    for c in &comparisons {
        let tolerance = (0.1 * c.predicted.abs()).max(0.002);
        assert!(c.error() <= tolerance, "{}: sag {:.5} rad, predicted {:.5}", c.joint, c.measured, c.predicted);
        if c.error() > worst.0 {
            worst = (c.error(), c.joint.clone());
        }
    }
    // Something actually sags: the elbows carry the forearms at kp 40.
    assert!(comparisons.iter().any(|c| c.predicted.abs() > 0.02));
    eprintln!("sag: worst error {:.2e} rad at {}", worst.0, worst.1);
}

/// 7b: pelvis fixed, arms still in each of C1-C5: measured arm torques = gravity torques to 1 %.
#[test]
fn static_arm_torques_equal_gravity_torques() {
    let tables = JointTables::h12();
    let mut worst = 0.0f64;
    for preset in tables.presets.iter().filter(|p| p.id.starts_with('C')) {
        for c in validation::static_arm_torques(fame::sim::Physics::Rapier, &preset.q_ub, 2.0, &JointModel::project()) {
            // 1 % of the torque, with a floor of 1 % of a newton-metre for the wrists that carry
            // almost nothing (a few thousandths of a newton-metre).
            let tolerance = (0.01 * c.predicted.abs()).max(0.01);
            assert!(c.error() <= tolerance, "{} {}: {:.5} vs {:.5} N m", preset.id, c.joint, c.measured, c.predicted);
            if c.predicted.abs() > 1.0 {
                worst = worst.max(c.error() / c.predicted.abs());
            }
        }
    }
    eprintln!("static torques: worst relative error {:.3} % (joints over 1 N m)", worst * 100.0);
}

/// 7c: both estimators against the simulator's true hand forces: C1-C5, 40 N in 26 directions
/// on each hand, pelvis fixed: within 0.5 N per axis once settled.
#[test]
fn estimator_matches_true_forces_in_c1_to_c5() {
    let tables = JointTables::h12();
    let mut worst = 0.0f64;
    let mut cases = 0;
    for (preset, kind) in tables
        .presets
        .iter()
        .filter(|p| p.id.starts_with('C'))
        .flat_map(|p| fame::estimator::EstimatorKind::ALL.map(|k| (p, k)))
    {
        for case in validation::estimator_static(
            fame::sim::Physics::Rapier,
            &preset.id,
            40.0,
            3.0,
            kind,
            &JointModel::project(),
        ) {
            cases += 1;
            assert!(
                case.max_axis_error_n <= 0.5,
                "{} {kind}: applied {:?} estimated {:?}",
                case.preset,
                case.applied_n,
                case.estimated_n
            );
            worst = worst.max(case.max_axis_error_n);
        }
    }
    eprintln!("estimator vs truth: {cases} cases x 2 hands, worst per-axis error {worst:.4} N");
}

/// 7c: during a 1 rad/s arm sweep under a constant 20 N: the quasi-static estimate within an
/// RMSE of 3 N (the arm's own inertia is its error), the dynamic one within 2 N, exact sensors
/// and with a real H1_2's sensor noise.
#[test]
fn estimator_during_a_sweep() {
    for noise in [None, Some(fame::sim::SensorNoise::h12())] {
        let reports = validation::estimator_sweep(
            fame::sim::Physics::Rapier,
            Vector3::new(0.0, 12.0, -16.0),
            1.0,
            6.0,
            noise,
            &JointModel::project(),
        );
        for report in &reports {
            eprintln!("sweep, noise {noise:?}: {report:?}");
            assert!(report.peak_joint_speed_radps > 0.8, "the sweep moves: {report:?}");
        }
        let [quasi, dynamic] = [&reports[0], &reports[1]];
        assert!(quasi.rmse_n <= 3.0 && quasi.estimator == fame::estimator::EstimatorKind::QuasiStatic, "{quasi:?}");
        assert!(dynamic.rmse_n <= 2.0, "{dynamic:?}");
    }
}

/// 7d: no NaN or blow-up; a reset gives the initial state back exactly.
#[test]
fn robust_under_abuse() {
    let (reports, reset_exact) = validation::robustness(fame::sim::Physics::Rapier, &JointModel::project());
    for r in &reports {
        eprintln!("{r:?}");
        assert!(r.all_finite, "{}", r.scenario);
        // At most two steps of travel at rated speed past a hard stop (0.31 rad for the
        // wrists, 0.2 rad for the elbows), after which the stop pushes the joint back.
        assert!(
            r.worst_limit_violation_steps < 2.0,
            "{}: {} rad past a limit",
            r.scenario,
            r.worst_limit_violation_rad
        );
        assert!(r.max_pelvis_speed_mps < 10.0, "{}: pelvis at {} m/s", r.scenario, r.max_pelvis_speed_mps);
    }
    assert!(reset_exact);
}

#[test]
fn deterministic_and_snapshots_restore_exactly() {
    let run = |seed: u64| {
        let mut sim = Simulator::h12(SimConfig { seed, torque_noise_nm: 0.05, ..Default::default() }).unwrap();
        sim.set_hand_forces(Vector3::new(5.0, 0.0, -10.0), Vector3::zeros());
        for _ in 0..100 {
            sim.step();
        }
        sim.state()
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3).measured.tau_measured_nm, run(4).measured.tau_measured_nm);

    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    for _ in 0..50 {
        sim.step();
    }
    let snapshot = sim.snapshot();
    for _ in 0..50 {
        sim.step();
    }
    let straight = sim.state();
    sim.restore(&snapshot);
    for _ in 0..50 {
        sim.step();
    }
    assert_eq!(sim.state(), straight);
}

#[test]
fn independent_instances_in_threads_match_serial_runs() {
    let run = |push: f64| {
        let mut sim = Simulator::h12(SimConfig::default()).unwrap();
        sim.push_base(Vector3::new(push, 0.0, 0.0));
        for _ in 0..60 {
            sim.step();
        }
        sim.state().base_pose.translation.vector
    };
    let serial: Vec<_> = [0.0, 0.2, 0.4].iter().map(|p| run(*p)).collect();
    let threaded: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = [0.0, 0.2, 0.4].iter().map(|p| s.spawn(move || run(*p))).collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(serial, threaded);
    assert!(serial[2].x > serial[0].x + 0.005, "the push moves the pelvis");
}

#[test]
fn sensors_read_gravity_and_weight_at_rest() {
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let mass = sim.model().total_mass_kg();
    // Standing (it tips only after ~1 s): averaged over 0.2-0.6 s the feet carry the weight.
    let (mut load, mut n) = (0.0, 0);
    while sim.time_s() < 0.6 {
        sim.step();
        if sim.time_s() > 0.2 {
            let s = sim.state();
            load += s.foot_forces_world_n[0].z + s.foot_forces_world_n[1].z;
            n += 1;
        }
    }
    let load = load / n as f64;
    assert!((load - mass * 9.81).abs() < 0.03 * mass * 9.81, "feet carry {load:.1} N of {:.1}", mass * 9.81);
    assert!(!sim.state().fall.fallen);
    // Pelvis fixed, at rest: the torso IMU reads +g up and no rotation.
    let mut fixed = Simulator::h12(SimConfig {
        fixed_base: true,
        initial_base: Some(nalgebra::Isometry3::translation(0.0, 0.0, 1.5)),
        ..Default::default()
    })
    .unwrap();
    for _ in 0..400 {
        fixed.step();
    }
    let s = fixed.state();
    let specific_force_world = s.measured.imu.orientation * s.measured.imu.accelerometer_mps2;
    assert!((specific_force_world - Vector3::new(0.0, 0.0, 9.81)).norm() < 0.01, "{specific_force_world:?}");
    assert!(s.measured.imu.gyroscope_radps.norm() < 1e-3);
    // The applied command is the default pose at the training gains.
    assert_eq!(sim.command(), &JointCommand::default_pose(JointTables::h12()));
}

/// Domain randomization hooks (SPEC 5): draws stay in the paper's ranges, and each one acts.
#[test]
fn randomization_draws_within_ranges_and_acts() {
    use fame::sim::randomization::{Randomization, RandomizationRanges};
    use rand::SeedableRng;
    let model = fame::model::urdf::h12();
    let ranges = RandomizationRanges::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for _ in 0..200 {
        let r = Randomization::sample(&ranges, model, &mut rng);
        assert!((0.1..=3.0).contains(&r.friction.unwrap()));
        assert!((0.0..=1.0).contains(&r.restitution.unwrap()));
        assert!(r.link_mass_scale.iter().all(|s| (0.8..=1.2).contains(s)));
        assert!((-3.0..=5.0).contains(&r.payload_kg));
        assert!(r.body_displacement_m.iter().all(|d| d.abs() <= 0.1));
        assert!(r.kp_scale.iter().chain(&r.kd_scale).all(|s| (0.9..=1.1).contains(s)));
        // a <- a + delta, delta in +-0.05, on the 12 action joints: a target offset of 0.25 delta.
        assert!(r.actuation_offset_rad[..12].iter().all(|o| o.abs() <= 0.0125));
        assert!(r.actuation_offset_rad[12..].iter().all(|o| *o == 0.0));
        assert_eq!(r.joint_injection_rad, 0.05);
        assert!(r.control_delay_steps <= 4);
        let push = Randomization::push(&ranges, &mut rng);
        assert!(push.z == 0.0 && push.norm() <= 0.5);
        let q = Randomization::initial_pose(&ranges, model, &JointTables::h12().default_pose(), &mut rng);
        for (v, j) in q.iter().zip(&model.joints) {
            assert!(*v >= j.limits.lower_rad && *v <= j.limits.upper_rad);
        }
    }

    // A 5 kg payload and 1.2x link masses: the feet carry the heavier robot.
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let mut heavy = Randomization::none(model.nq());
    heavy.payload_kg = 5.0;
    heavy.link_mass_scale = vec![1.2; model.bodies.len()];
    sim.set_randomization(heavy);
    let (mut load, mut n) = (0.0, 0);
    while sim.time_s() < 0.5 {
        sim.step();
        if sim.time_s() > 0.2 {
            let s = sim.state();
            load += s.foot_forces_world_n[0].z + s.foot_forces_world_n[1].z;
            n += 1;
        }
    }
    let expected = (model.total_mass_kg() * 1.2 + 5.0) * 9.81;
    assert!((load / n as f64 - expected).abs() < 0.03 * expected, "{} vs {expected}", load / n as f64);

    // Weaker gains sag more; a control delay holds the old command for its steps.
    let mut fixed = Simulator::h12(SimConfig {
        fixed_base: true,
        initial_base: Some(nalgebra::Isometry3::translation(0.0, 0.0, 1.5)),
        ..Default::default()
    })
    .unwrap();
    let start = fixed.snapshot();
    let mut elbow_after = |r: Randomization| {
        fixed.restore(&start);
        fixed.set_randomization(r);
        for _ in 0..600 {
            fixed.step();
        }
        fixed.state().measured.q_rad[16]
    };
    let mut soft = Randomization::none(model.nq());
    soft.kp_scale = vec![0.9; model.nq()];
    let q_nominal = elbow_after(Randomization::none(model.nq()));
    let q_soft = elbow_after(soft);
    let q0 = JointTables::h12().default_pose()[16];
    assert!((q_soft - q0).abs() > (q_nominal - q0).abs() * 1.05, "{q_soft} vs {q_nominal}");

    fixed.restore(&start);
    let mut delayed = Randomization::none(model.nq());
    delayed.control_delay_steps = 3;
    fixed.set_randomization(delayed);
    let mut command = fixed.command().clone();
    command.q_target_rad[16] += 0.5;
    let before = fixed.command().clone();
    fixed.set_command(command.clone());
    for _ in 0..3 {
        assert_eq!(fixed.command(), &before);
        fixed.step();
    }
    fixed.step();
    assert_eq!(fixed.command(), &command);
}

/// The experiment of `SimConfig::split_at_waist` (off by default, see docs/design/upstream-rapier.md):
/// the robot as two multibodies joined at the waist by an impulse joint reads back the joint
/// state it was given (the waist angle from the two bodies' poses), is placed with its joint
/// closed, and a push moves both multibodies. What it does not do is hold the joint closed (it
/// opens by about a millimetre) nor carry com_balance (`fame bench sim` prints when that falls).
#[test]
fn split_at_the_waist_reads_and_places_the_joints_like_one_multibody() {
    let tables = JointTables::h12();
    let waist = fame::model::urdf::h12().joint_index("torso_joint").unwrap();
    let split = SimConfig { split_at_waist: true, constraint_passes: 4, ..Default::default() };
    let mut one = Simulator::h12(SimConfig::default()).unwrap();
    let mut two = Simulator::h12(split).unwrap();
    let mut q = tables.pose_with_upper_body(&tables.preset("C3").unwrap().q_ub);
    q[waist] = 0.4;
    let base = fame::sim::standing_base(one.model(), &q, 0.0);
    for sim in [&mut one, &mut two] {
        sim.set_configuration(&base, &q);
    }
    let (a, b) = (one.state(), two.state());
    let worst = a.measured.q_rad.iter().zip(&b.measured.q_rad).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-12, "joint angles read back differ by {worst} rad");
    assert!((b.measured.q_rad[waist] - 0.4).abs() < 1e-12, "waist {}", b.measured.q_rad[waist]);
    let (open_m, turn_rad) = two.waist_joint_error();
    assert!(open_m < 1e-12 && turn_rad < 1e-12, "placed open by {open_m} m, {turn_rad} rad");
    assert_eq!(one.waist_joint_error(), (0.0, 0.0));
    // The same torso pose (hence hands and IMU) from either structure.
    let torso = one.model().body_index("torso_link").unwrap();
    let gap = (one.body_pose(torso).translation.vector - two.body_pose(torso).translation.vector).norm();
    assert!(gap < 1e-12, "torso {gap} m apart");

    for sim in [&mut one, &mut two] {
        sim.push_base(Vector3::new(0.3, 0.0, 0.0));
        for _ in 0..20 {
            sim.step();
        }
    }
    let (a, b) = (one.state(), two.state());
    let pelvis_gap = (a.base_pose.translation.vector - b.base_pose.translation.vector).norm();
    let torso_gap = (one.body_pose(torso).translation.vector - two.body_pose(torso).translation.vector).norm();
    let (offset, turn) = two.waist_joint_error();
    eprintln!(
        "split at the waist, 0.1 s after a 0.3 m/s push: pelvis {:.2} mm and torso {:.2} mm from the one multibody's; \
         waist joint open by {:.1} µm, {turn:.1e} rad; waist angle {:.4} vs {:.4} rad",
        pelvis_gap * 1e3,
        torso_gap * 1e3,
        offset * 1e6,
        b.measured.q_rad[waist],
        a.measured.q_rad[waist]
    );
    assert!(a.base_pose.translation.vector.x > base.translation.vector.x + 0.01, "the push moved the robot");
    // Both multibodies move with the push (were only the pelvis pushed, the torso would lag by
    // centimetres); the impulse joint opens by about a millimetre, which is what the experiment
    // measured (docs/design/upstream-rapier.md): it is soft.
    assert!(pelvis_gap < 5e-3 && torso_gap < 5e-3, "the push moves both multibodies alike");
    assert!(offset < 2e-3 && turn < 1e-3, "waist joint open by {offset} m, {turn} rad");
    assert!((a.measured.q_rad[waist] - b.measured.q_rad[waist]).abs() < 1e-2);
}
