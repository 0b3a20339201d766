//! The joint model (armature, damping, friction per joint, `assets/joint_models.toml`) in the
//! simulator and in the dynamic estimator: the simulator applies a set's losses between motor and
//! link, and an estimator that assumes the robot's set reads no phantom force while the arms
//! swing, where one that assumes the project's lossless set does.

use fame::closed_loop::control_period_observed;
use fame::control::{ControlLoop, Targets};
use fame::estimator::{EstimatorKind, HandForceEstimators};
use fame::model::tables::GainSet;
use fame::model::{JointModel, JointTables};
use fame::robot::JointCommand;
use fame::sim::{SimConfig, Simulator};
use nalgebra::Vector3;

/// The waist (yaw, about the vertical: no gravity torque) driven by a constant motor torque with
/// no PD on it, the rest held: the joint's speed after `seconds`, rad/s.
fn waist_speed_under_torque(joint_model: JointModel, torque_nm: f64, seconds: f64) -> f64 {
    let tables = JointTables::h12();
    let mut sim = Simulator::h12(SimConfig { fixed_base: true, joint_model, ..Default::default() }).unwrap();
    let waist = tables.index("torso_joint").unwrap();
    let mut command = JointCommand::hold(&tables.default_pose(), &tables.gains(GainSet::Training));
    command.kp[waist] = 0.0;
    command.kd[waist] = 0.0;
    command.tau_ff_nm[waist] = torque_nm;
    sim.set_command(command);
    while sim.time_s() < seconds - 1e-9 {
        sim.step();
    }
    let s = sim.state();
    // The motor reports its own torque, not what reaches the link.
    assert!((s.measured.tau_measured_nm[waist] - torque_nm).abs() < 1e-9);
    s.dq_true_radps[waist]
}

/// Under Unitree's set (damping 1 N m s/rad, friction 0.2 N m) 0.7 N m on the waist settles at
/// the speed where the losses take all of it: 1.0 ω + 0.2 tanh(ω / 0.03) = 0.7, ω = 0.50 rad/s.
/// Without losses (the project's set) the waist keeps accelerating past it.
#[test]
fn the_simulator_applies_the_joints_damping_and_friction() {
    let unitree = waist_speed_under_torque(JointModel::named("unitree_mujoco").unwrap(), 0.7, 4.0);
    let project = waist_speed_under_torque(JointModel::project(), 0.7, 1.5);
    eprintln!(
        "waist under 0.7 N m: {unitree:.3} rad/s after 4 s (unitree_mujoco), {project:.3} rad/s after 1.5 s (project)"
    );
    assert!((unitree - 0.5).abs() < 0.03, "the damped waist turns at {unitree} rad/s, not 0.50");
    assert!(project > 0.6, "the lossless waist turns at only {project} rad/s after 1.5 s");
    // Friction holds most of a torque below it: 0.15 N m against 0.2 N m creeps at 0.022 rad/s
    // (the smooth law: 1.0 ω + 0.2 tanh(ω / 0.03) = 0.15), where damping alone would give 0.15.
    let held = waist_speed_under_torque(JointModel::named("unitree_mujoco").unwrap(), 0.15, 3.0);
    assert!((held - 0.0226).abs() < 0.003, "0.15 N m against 0.2 N m of friction turns the waist at {held} rad/s");
}

/// The largest estimated hand force (world frame, both hands) while the arms swing from the
/// nominal pose to C1, unloaded, on the fixed-base robot simulating `robot`, with the dynamic
/// estimator assuming `assumed`; the targets shaped by the control loop (bounded speed and
/// acceleration) or, with `step`, as a step.
fn phantom_during_the_c1_swing_n(robot: &JointModel, assumed: &JointModel, step: bool) -> f64 {
    let tables = JointTables::h12();
    let mut sim =
        Simulator::h12(SimConfig { fixed_base: true, joint_model: robot.clone(), ..Default::default() }).unwrap();
    let mut control = ControlLoop::with_bundles(&[]).unwrap();
    control.switch_to("com_balance").unwrap();
    if step {
        control.target_shaper.max_speed_radps = f64::INFINITY;
        control.target_shaper.max_acceleration_radps2 = f64::INFINITY;
    }
    let mut estimators = HandForceEstimators::h12();
    estimators.set_joint_model(assumed);
    let nominal = Targets::nominal(tables);
    for _ in 0..25 {
        control_period_observed(&mut sim, &mut control, &nominal, &mut |s| {
            estimators.sample(s, fame::sim::PHYSICS_DT_S);
        });
    }
    let c1 = Targets { upper_body_rad: tables.preset("C1").unwrap().q_ub.clone(), ..nominal };
    let mut peak = 0.0f64;
    for _ in 0..100 {
        control_period_observed(&mut sim, &mut control, &c1, &mut |s| {
            estimators.sample(s, fame::sim::PHYSICS_DT_S);
            let torso = s.imu.orientation;
            for e in estimators.latest(EstimatorKind::Dynamic).unwrap() {
                peak = peak.max((torso * e.force_n).norm());
            }
        });
    }
    assert_eq!(sim.hand_forces(), [Vector3::zeros(); 2]);
    peak
}

#[test]
fn the_estimator_that_knows_the_joints_reads_no_phantom_force_while_the_arms_swing() {
    let unitree = JointModel::named("unitree_mujoco").unwrap();
    let project = JointModel::project();
    let mut figures = Vec::new();
    for step in [true, false] {
        let matched = phantom_during_the_c1_swing_n(&unitree, &unitree, step);
        let lossless = phantom_during_the_c1_swing_n(&unitree, &project, step);
        let doubled = phantom_during_the_c1_swing_n(&unitree, &unitree.scaled(2.0), step);
        let halved = phantom_during_the_c1_swing_n(&unitree, &unitree.scaled(0.5), step);
        let project_matched = phantom_during_the_c1_swing_n(&project, &project, step);
        eprintln!(
            "peak phantom force during the C1 swing ({}), unitree_mujoco robot: matched {matched:.1} N, \
             assuming project {lossless:.1} N, assuming x2 {doubled:.1} N, assuming x0.5 {halved:.1} N; \
             project robot, matched {project_matched:.1} N",
            if step { "a step of the targets" } else { "the shaped targets" }
        );
        figures.push((matched, lossless, doubled, halved, project_matched));
    }
    // Measured, step / shaped: matched 3.5 / 0.8 N; assuming the project's lossless set 73 / 17 N
    // (the phantom of issue 40); off by 2x 86 / 19 N, by 0.5x 38 / 8.7 N; the project's robot
    // with its own set 1.9 / 0.3 N. A model off by 2x still reads too much: what issue 40's
    // confidence flag is for.
    let (step, shaped) = (figures[0], figures[1]);
    assert!(step.1 > 10.0 * step.0, "assuming no losses {} N against matched {} N", step.1, step.0);
    assert!(shaped.0 <= 5.0 && shaped.4 <= 5.0, "matched estimators read {} N and {} N", shaped.0, shaped.4);
    assert!(shaped.3 <= 10.0, "an estimator assuming half the losses reads {} N", shaped.3);
    assert!(shaped.1 < 0.5 * step.1, "shaping the targets left {} N of {} N", shaped.1, step.1);
}

/// The largest hand force the encoder is given (world frame, both hands) during the shaped C1
/// swing, robot on `unitree_mujoco`, the estimator assuming `assumed`, with or without the
/// confidence gate holding the encoder's input while the arm moves fast.
fn encoder_phantom_during_the_c1_swing_n(assumed: &JointModel, gate: bool) -> (f64, f64) {
    let tables = JointTables::h12();
    let robot = JointModel::named("unitree_mujoco").unwrap();
    let mut sim = Simulator::h12(SimConfig { fixed_base: true, joint_model: robot, ..Default::default() }).unwrap();
    let mut control = ControlLoop::with_bundles(&[]).unwrap();
    control.switch_to("com_balance").unwrap();
    control.perception.set_joint_model(assumed);
    control.perception.confidence.gate_encoder = gate;
    let nominal = Targets::nominal(tables);
    for _ in 0..25 {
        fame::closed_loop::control_period(&mut sim, &mut control, &nominal);
    }
    let c1 = Targets { upper_body_rad: tables.preset("C1").unwrap().q_ub.clone(), ..nominal };
    let (mut peak, mut lowest_confidence) = (0.0f64, 1.0f64);
    for _ in 0..100 {
        let (_, report) = fame::closed_loop::control_period(&mut sim, &mut control, &c1);
        for f in report.encoder_forces_world_n {
            peak = peak.max(f.norm());
        }
        lowest_confidence = lowest_confidence.min(report.confidence[0].min(report.confidence[1]));
    }
    (peak, lowest_confidence)
}

/// With the gate, an estimator whose joint model is off by a factor of 2 gives the encoder less
/// than 10 N of phantom force during the swing (without it, what the estimate reads). Measured:
/// 17.0 N ungated, 8.0 N gated, 0.4 N matched and gated.
#[test]
fn the_confidence_gate_holds_the_encoders_input_while_the_arms_swing() {
    let off = JointModel::named("unitree_mujoco").unwrap().scaled(2.0);
    let (ungated, lowest) = encoder_phantom_during_the_c1_swing_n(&off, false);
    let (gated, _) = encoder_phantom_during_the_c1_swing_n(&off, true);
    let (matched, _) = encoder_phantom_during_the_c1_swing_n(&JointModel::named("unitree_mujoco").unwrap(), true);
    eprintln!(
        "encoder's peak phantom force, C1 swing, estimator's model x2: {ungated:.1} N ungated, {gated:.1} N gated \
         (lowest confidence {lowest:.2}); matched and gated {matched:.1} N"
    );
    assert!(lowest < 0.5, "the swing never lowered the confidence ({lowest})");
    assert!(gated <= 10.0 && gated < 0.6 * ungated, "gated {gated} N against {ungated} N ungated");
    assert!(matched <= 5.0, "matched and gated {matched} N");
}

/// `fame identify`'s procedure on a simulated robot in its gantry whose arm joints each have
/// their own figures, every one drawn within ±50 % of Unitree's set, with a real H1_2's sensor
/// noise: every armature, damping and friction comes back within 10 %, and the estimator
/// assuming the identified set reads no more phantom force during the C1 swing than item 2's
/// matched bound (5 N).
#[test]
fn identification_recovers_a_known_joint_model() {
    use fame::identify::{self, Excitation, ExcitationConfig, FitConfig, RecordOptions};
    use rand::{Rng, SeedableRng};
    let tables = JointTables::h12();
    let model = fame::model::urdf::h12();
    let reference = JointModel::named("unitree_mujoco").unwrap();
    let mut truth = JointModel { name: "drawn".into(), ..reference.clone() };
    let mut rng = rand::rngs::SmallRng::seed_from_u64(40);
    let arms: Vec<usize> = tables.groups.left_arm.iter().chain(&tables.groups.right_arm).copied().collect();
    for &j in &arms {
        let d = &mut truth.joints[j];
        for value in [&mut d.armature_kgm2, &mut d.damping_nms, &mut d.friction_nm] {
            *value *= rng.random_range(0.5..1.5);
        }
    }
    let config = fame::sim::SensorNoise::h12().apply(SimConfig {
        fixed_base: true,
        initial_base: Some(fame::sim::hanging_base(model, &tables.default_pose())),
        joint_model: truth.clone(),
        seed: 3,
        ..Default::default()
    });
    let mut sim = Simulator::h12(config).unwrap();
    let excitation = Excitation::arms(model, tables, &ExcitationConfig::default());
    let options = RecordOptions::new(tables.gains(GainSet::RealRobot), 3.0);
    let recording = identify::record(&mut sim, &excitation, &options).unwrap();
    assert_eq!(recording.stopped, None, "the run stopped early");
    let fit = identify::fit(&recording.samples, model, tables, &FitConfig::default()).unwrap();
    eprintln!(
        "identify: {} samples, torque lag {} samples, peaks {:.0} % of effort, {:.2} rad/s",
        fit.samples,
        fit.lag_samples,
        100.0 * recording.peak_torque_fraction,
        recording.peak_speed_radps
    );
    let mut worst = [0.0f64; 3];
    for j in &fit.joints {
        let t = truth.joints[j.motor];
        let errors = [
            (j.armature_kgm2 - t.armature_kgm2) / t.armature_kgm2,
            (j.damping_nms - t.damping_nms) / t.damping_nms,
            (j.friction_nm - t.friction_nm) / t.friction_nm,
        ];
        eprintln!(
            "{:<28} armature {:.4} ({:.4}) damping {:.3} ({:.3}) friction {:.3} ({:.3})  errors {:+.1} {:+.1} {:+.1} %",
            j.name,
            j.armature_kgm2,
            t.armature_kgm2,
            j.damping_nms,
            t.damping_nms,
            j.friction_nm,
            t.friction_nm,
            100.0 * errors[0],
            100.0 * errors[1],
            100.0 * errors[2]
        );
        for (w, e) in worst.iter_mut().zip(errors) {
            *w = w.max(e.abs());
        }
    }
    assert_eq!(fit.joints.len(), 14);
    assert!(worst.iter().all(|w| *w <= 0.10), "worst relative errors (armature, damping, friction): {worst:?}");
    let identified = fit.joint_model(&reference, "identified");
    let with_identified = phantom_during_the_c1_swing_n(&truth, &identified, false);
    let with_reference = phantom_during_the_c1_swing_n(&truth, &reference, false);
    eprintln!(
        "C1 swing on the drawn robot: phantom {with_identified:.1} N assuming the identified set, \
         {with_reference:.1} N assuming Unitree's"
    );
    assert!(with_identified <= 5.0, "the identified set leaves {with_identified} N of phantom force");
}

/// The 5 kg demo as an operator runs it, on Unitree's joint model with the estimator assuming it:
/// standing at nominal, C1 or C5 chosen at 1 s (the arms swing on the shaped targets), the load
/// 0 or 3 s later, 30 s; and C1 chosen with nothing in the hands. The shipped FAME and
/// `force_balance` stand every case (`fame probe demo --joint-model unitree_mujoco`: also at 1.5 s).
#[test]
fn the_demo_stands_on_unitrees_joint_model() {
    use fame::eval::Protocol;
    use fame::eval::probes::{ProbeRig, demo_cases};
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("policies/fame");
    let mut rig = ProbeRig::new(&[("fame".to_string(), dir)]).unwrap();
    let protocol = Protocol { horizon_s: 30.0, joint_model: "unitree_mujoco".into(), ..Protocol::default() };
    let mut fell = Vec::new();
    for controller in ["fame", "force_balance"] {
        for (label, config, forces) in demo_cases() {
            for delay in [0.0, 3.0] {
                let trial = rig.demo(controller, config, forces, delay, 0, &protocol).unwrap();
                if !trial.success {
                    fell.push(format!(
                        "{controller}, {label}, load {delay} s after: fell at {:?} s",
                        trial.time_of_fall_s
                    ));
                }
            }
        }
    }
    assert!(fell.is_empty(), "{fell:?}");
}

/// The RMS of the dynamic estimate (world frame, both hands) on the standing robot under
/// `force_balance`, unloaded, with a real H1_2's sensor noise, over 5 s after 1 s of settling:
/// the robot has `robot`, the estimator assumes `assumed`.
fn standing_estimate_rms_n(robot: &JointModel, assumed: &JointModel) -> f64 {
    let tables = JointTables::h12();
    let config =
        fame::sim::SensorNoise::h12().apply(SimConfig { joint_model: robot.clone(), seed: 5, ..Default::default() });
    let mut sim = Simulator::h12(config).unwrap();
    let mut control = ControlLoop::with_bundles(&[]).unwrap();
    control.switch_to("force_balance").unwrap();
    control.perception.set_joint_model(assumed);
    let mut estimators = HandForceEstimators::h12();
    estimators.set_joint_model(assumed);
    let nominal = Targets::nominal(tables);
    let (mut sum, mut count) = (0.0, 0usize);
    for period in 0..300 {
        control_period_observed(&mut sim, &mut control, &nominal, &mut |s| {
            estimators.sample(s, fame::sim::PHYSICS_DT_S);
            if period >= 50 {
                for e in estimators.latest(EstimatorKind::Dynamic).unwrap() {
                    sum += (s.imu.orientation * e.force_n).norm_squared();
                    count += 1;
                }
            }
        });
    }
    assert!(!sim.fall_status().fallen);
    (sum / count as f64).sqrt()
}

/// Issue 40's estimator table per joint-model set: settled under 40 N in 26 directions at C1
/// (pelvis fixed), standing under `force_balance` with sensor noise, and the shaped C1 swing
/// unloaded, the estimator matched and off by 2x. Matched: static <= 0.5 N, standing <= 3 N RMS,
/// swing <= 5 N on every set (the x2 swing is reported: above the 10 N; the confidence
/// gate is what brings the encoder's input under it, see above).
#[test]
fn the_estimator_table_per_joint_model() {
    let mut failures = Vec::new();
    eprintln!("| joint model | static, worst axis (N) | standing RMS (N) | C1 swing, matched (N) | C1 swing, x2 (N) |");
    eprintln!("|---|---|---|---|---|");
    for name in ["project", "menagerie", "unitree_mujoco"] {
        let set = JointModel::named(name).unwrap();
        let statics = fame::sim::validation::estimator_static(
            fame::sim::Physics::Rapier,
            "C1",
            40.0,
            3.0,
            EstimatorKind::Dynamic,
            &set,
        );
        let static_n = statics.iter().map(|c| c.max_axis_error_n).fold(0.0, f64::max);
        let standing = standing_estimate_rms_n(&set, &set);
        let matched = phantom_during_the_c1_swing_n(&set, &set, false);
        let doubled = phantom_during_the_c1_swing_n(&set, &set.scaled(2.0), false);
        eprintln!("| {name} | {static_n:.3} | {standing:.2} | {matched:.1} | {doubled:.1} |");
        if !(static_n <= 0.5 && standing <= 3.0 && matched <= 5.0) {
            failures.push(format!("{name}: static {static_n} N, standing {standing} N, swing {matched} N"));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}
