//! MuJoCo as the second physics engine (cargo feature `mujoco`): the same robot as rapier's,
//! the same figures within stated tolerances, the controllers standing in it.
#![cfg(feature = "mujoco")]

use fame::closed_loop::control_period;
use fame::control::{ControlLoop, Targets};
use fame::eval::Protocol;
use fame::eval::probes::{ProbeRig, demo_cases};
use fame::model::{JointModel, JointTables, STANDARD_GRAVITY_MPS2};
use fame::sim::{Physics, PhysicsEngine, SimConfig};
use nalgebra::Vector3;

fn open(physics: Physics, config: SimConfig) -> Box<dyn PhysicsEngine> {
    physics.open(config).unwrap()
}

fn total_mass_kg() -> f64 {
    fame::model::urdf::h12().bodies.iter().map(|b| b.inertia.mass_kg).sum()
}

/// Standing under `com_balance` (which does not know the hand forces, so a load moves the
/// centre of pressure) for 3 s, then `seconds` more with `load_kg` in each hand at nominal: the
/// ground reaction's mean over the last second (world, N) and the mean centre of pressure of
/// both feet (world x, m).
fn standing_reaction(physics: Physics, load_kg: f64, seconds: f64) -> (Vector3<f64>, f64, bool) {
    standing_reaction_randomized(physics, load_kg, seconds, None)
}

/// [`standing_reaction`] with a domain randomization installed from the start.
fn standing_reaction_randomized(
    physics: Physics,
    load_kg: f64,
    seconds: f64,
    randomization: Option<fame::sim::Randomization>,
) -> (Vector3<f64>, f64, bool) {
    let tables = JointTables::h12();
    let mut sim = open(physics, SimConfig::default());
    if let Some(r) = randomization {
        sim.set_randomization(r);
    }
    let mut control = ControlLoop::with_bundles(&[]).unwrap();
    control.switch_to("com_balance").unwrap();
    let nominal = Targets::nominal(tables);
    let periods = |s: f64| (s * 50.0).round() as usize;
    for _ in 0..periods(3.0) {
        control_period(sim.as_mut(), &mut control, &nominal);
    }
    let load = Vector3::new(0.0, 0.0, -load_kg * STANDARD_GRAVITY_MPS2);
    sim.set_hand_forces([load, load]);
    let (mut reaction, mut cop_x, mut samples) = (Vector3::zeros(), 0.0, 0.0);
    let total = periods(seconds);
    for k in 0..total {
        control_period(sim.as_mut(), &mut control, &nominal);
        if k >= total - 50 {
            let s = sim.sim_state();
            reaction += s.foot_forces_world_n[0] + s.foot_forces_world_n[1];
            let truth = sim.truth_of(&s);
            let cops: Vec<f64> = truth.foot_cops_world_m.iter().flatten().map(|c| c.x).collect();
            cop_x += cops.iter().sum::<f64>() / cops.len().max(1) as f64;
            samples += 1.0;
        }
    }
    (reaction / samples, cop_x / samples, sim.fall_status().fallen)
}

/// The feet carry the robot's weight (and the hands' loads) on both engines, and a load in the
/// hands moves the centre of pressure forward, by the same amount within 1 cm.
#[test]
fn the_feet_carry_the_weight_and_a_hand_load_moves_the_centre_of_pressure_alike() {
    let weight = total_mass_kg() * STANDARD_GRAVITY_MPS2;
    let mut shifts = Vec::new();
    for physics in [Physics::Rapier, Physics::Mujoco] {
        let (unloaded, cop_unloaded, fell) = standing_reaction(physics, 0.0, 3.0);
        assert!(!fell, "{physics:?}: com_balance fell unloaded");
        assert!(
            (unloaded.z - weight).abs() < 0.02 * weight,
            "{physics:?}: the feet carry {} N of {weight} N",
            unloaded.z
        );
        assert!(unloaded.xy().norm() < 5.0, "{physics:?}: {} N sideways at rest", unloaded.xy().norm());
        let (loaded, cop_loaded, fell) = standing_reaction(physics, 1.5, 3.0);
        assert!(!fell, "{physics:?}: com_balance fell with 1.5 kg per hand");
        let expected = weight + 2.0 * 1.5 * STANDARD_GRAVITY_MPS2;
        assert!((loaded.z - expected).abs() < 0.02 * expected, "{physics:?}: {} N of {expected} N loaded", loaded.z);
        shifts.push(cop_loaded - cop_unloaded);
    }
    eprintln!(
        "centre of pressure shift under 1.5 kg per hand: rapier {:.1} mm, MuJoCo {:.1} mm",
        shifts[0] * 1e3,
        shifts[1] * 1e3
    );
    assert!(shifts.iter().all(|s| *s > 0.005), "the load hardly moved the centre of pressure: {shifts:?} m");
    assert!((shifts[0] - shifts[1]).abs() < 0.01, "the shifts differ: {shifts:?} m");
}

/// The same torso payload and centre-of-mass shift act alike on both engines: with the pelvis
/// fixed on its side (so the waist's vertical axis lies horizontal and feels the torso's weight)
/// under the PD, the joints hold the same torques (the masses and the shifted centre of
/// mass as rapier applies them, to solver precision); standing under `com_balance`, the feet
/// carry the extra weight and the centre of pressure moves forward by about the same amount
/// (within 1 cm: the engines' contacts differ, rigid against soft, and the robot leans on them);
/// a snapshot taken before the change restores the nominal robot.
#[test]
fn a_torso_payload_and_its_shift_act_alike_on_both_engines() {
    let model = fame::model::urdf::h12();
    let tables = JointTables::h12();
    let mut loaded = fame::sim::Randomization::none(model.nq());
    loaded.payload_kg = 5.0;
    loaded.body_displacement_m = Vector3::new(0.06, 0.0, 0.0);
    loaded.friction = Some(0.6);
    let q0 = tables.default_pose();
    let held_torques = |physics: Physics, randomization: Option<&fame::sim::Randomization>| {
        let on_its_side = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let base = nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(0.0, 0.0, 1.5), on_its_side);
        let mut sim = open(physics, SimConfig { fixed_base: true, initial_base: Some(base), ..Default::default() });
        if let Some(r) = randomization {
            sim.set_randomization(r.clone());
        }
        sim.set_command(fame::sim::JointCommand::hold(&q0, &tables.gains(fame::model::tables::GainSet::Training)));
        for _ in 0..600 {
            sim.step();
        }
        sim.sim_state().tau_applied_nm
    };
    let nominal = held_torques(Physics::Rapier, None);
    let rapier = held_torques(Physics::Rapier, Some(&loaded));
    let mujoco = held_torques(Physics::Mujoco, Some(&loaded));
    let changed = rapier.iter().zip(&nominal).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    let apart = rapier.iter().zip(&mujoco).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    eprintln!(
        "gantry: the payload changes a held torque by up to {changed:.2} N m; the engines differ by {apart:.2e} N m"
    );
    assert!(changed > 5.0, "the payload hardly loads the joints: {changed} N m");
    assert!(apart < 0.01, "the engines hold different torques under the same payload: {apart} N m");

    let weight = total_mass_kg() * STANDARD_GRAVITY_MPS2;
    let mut shifts = Vec::new();
    for physics in [Physics::Rapier, Physics::Mujoco] {
        let (_, nominal_cop, _) = standing_reaction_randomized(physics, 0.0, 3.0, None);
        let (reaction, cop, fell) = standing_reaction_randomized(physics, 0.0, 3.0, Some(loaded.clone()));
        assert!(!fell, "{physics:?}: com_balance fell with 5 kg on the torso");
        let expected = weight + loaded.payload_kg * STANDARD_GRAVITY_MPS2;
        assert!((reaction.z - expected).abs() < 0.02 * expected, "{physics:?}: {} N of {expected} N", reaction.z);
        shifts.push(cop - nominal_cop);
    }
    eprintln!(
        "centre of pressure shift, 5 kg on the torso 6 cm forward: rapier {:.1} mm, MuJoCo {:.1} mm",
        shifts[0] * 1e3,
        shifts[1] * 1e3
    );
    assert!(shifts.iter().all(|s| *s > 0.01), "the shifted payload hardly moved the centre of pressure: {shifts:?}");
    assert!((shifts[0] - shifts[1]).abs() < 0.01, "the shifts differ: {shifts:?} m");

    // A snapshot of the nominal robot brings its masses back after a randomization.
    let mut sim = open(Physics::Mujoco, SimConfig::default());
    let nominal = sim.snapshot_state();
    let before = sim.sim_state();
    sim.set_randomization(loaded);
    for _ in 0..10 {
        sim.step_control();
    }
    sim.restore_state(&nominal).unwrap();
    assert_eq!(sim.sim_state().measured.q_rad, before.measured.q_rad);
    let mut after = Vec::new();
    let mut reference = open(Physics::Mujoco, SimConfig::default());
    for _ in 0..10 {
        sim.step_control();
        reference.step_control();
        after.push((sim.sim_state().base_pose, reference.sim_state().base_pose));
    }
    assert!(after.iter().all(|(a, b)| a == b), "the restored robot moves as a fresh one");
}

/// `fame sim-check --physics mujoco`: every figure within its tolerance of rapier's, on the
/// project's joint model and on Unitree's.
#[test]
fn sim_check_passes_on_mujoco() {
    for joint_model in ["project", "unitree_mujoco"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_fame"))
            .args(["sim-check", "--physics", "mujoco", "--json", "--joint-model", joint_model])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let report: serde_json::Value = serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("{e}: {text}\n{}", String::from_utf8_lossy(&out.stderr)));
        for a in report["agreement"].as_array().unwrap() {
            eprintln!(
                "{joint_model}: {} rapier {:.4} MuJoCo {:.4} (tolerance {})",
                a["what"], a["rapier"], a["mujoco"], a["tolerance"]
            );
        }
        assert_eq!(report["passed"], true, "{joint_model}: {text}");
        assert!(out.status.success());
    }
}

/// A MuJoCo snapshot restores bit for bit: the same steps after it give the same states.
#[test]
fn a_mujoco_snapshot_restores_exactly() {
    let mut sim =
        open(Physics::Mujoco, fame::sim::SensorNoise::h12().apply(SimConfig { seed: 3, ..Default::default() }));
    sim.step_control();
    let start = sim.snapshot_state();
    sim.set_hand_forces([Vector3::new(0.0, 0.0, -30.0), Vector3::zeros()]);
    let mut first = Vec::new();
    for _ in 0..20 {
        sim.step_control();
        first.push(sim.sim_state());
    }
    sim.restore_state(&start).unwrap();
    sim.set_hand_forces([Vector3::new(0.0, 0.0, -30.0), Vector3::zeros()]);
    for expected in &first {
        sim.step_control();
        assert_eq!(&sim.sim_state(), expected);
    }
    let rapier = open(Physics::Rapier, SimConfig::default());
    assert!(sim.restore_state(&rapier.snapshot_state()).is_err(), "a rapier snapshot must be refused");
}

/// The 5 kg demo as an operator runs it stands on MuJoCo for `force_balance` and the shipped
/// FAME: C1 with both hands loaded and C5 with the left, the load 0 s after the pose is chosen,
/// 30 s, on Unitree's joint model.
#[test]
fn the_demo_stands_on_mujoco() {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("policies/fame");
    let mut rig = ProbeRig::new(&[("fame".to_string(), dir)]).unwrap();
    let protocol = Protocol {
        horizon_s: 30.0,
        joint_model: "unitree_mujoco".into(),
        physics: Physics::Mujoco,
        ..Protocol::default()
    };
    let mut fell = Vec::new();
    for controller in ["fame", "force_balance"] {
        for (label, config, forces) in demo_cases().into_iter().filter(|(l, _, _)| !l.contains("right")) {
            let trial = rig.demo(controller, config, forces, 0.0, 0, &protocol).unwrap();
            if !trial.success {
                fell.push(format!("{controller}, {label}: fell at {:?} s", trial.time_of_fall_s));
            }
        }
    }
    assert!(fell.is_empty(), "{fell:?}");
}

/// Randomization and joint models reach MuJoCo's model: heavier links weigh more on the feet,
/// and a larger armature slows an arm's response to the same torque.
#[test]
fn randomization_and_the_joint_model_change_mujocos_model() {
    let mut sim = open(Physics::Mujoco, SimConfig::default());
    let model = fame::model::urdf::h12().clone();
    let mut heavier = fame::sim::Randomization::none(model.nq());
    heavier.link_mass_scale = vec![1.1; model.bodies.len()];
    sim.set_randomization(heavier);
    let mut control = ControlLoop::with_bundles(&[]).unwrap();
    control.switch_to("force_balance").unwrap();
    let nominal = Targets::nominal(JointTables::h12());
    for _ in 0..100 {
        control_period(sim.as_mut(), &mut control, &nominal);
    }
    let s = sim.sim_state();
    let carried = (s.foot_forces_world_n[0] + s.foot_forces_world_n[1]).z;
    let expected = 1.1 * total_mass_kg() * STANDARD_GRAVITY_MPS2;
    assert!((carried - expected).abs() < 0.03 * expected, "the feet carry {carried} N of {expected} N");

    // The same torque on the left elbow, fixed base, from rest: after 50 ms the two engines turn
    // it equally fast under each joint model (armature, damping and friction as the set says),
    // and ten times the armature (Unitree's set) turns it visibly slower.
    let elbow = model.joint_index("left_elbow_joint").unwrap();
    let speed_after = |physics: Physics, joint_model: JointModel| {
        let mut sim = open(physics, SimConfig { fixed_base: true, joint_model, ..Default::default() });
        let mut command = fame::sim::JointCommand::hold(
            &JointTables::h12().default_pose(),
            &JointTables::h12().gains(fame::model::tables::GainSet::Training),
        );
        command.kp[elbow] = 0.0;
        command.kd[elbow] = 0.0;
        command.tau_ff_nm[elbow] = 8.0;
        sim.set_command(command);
        for _ in 0..10 {
            sim.step();
        }
        sim.sim_state().dq_true_radps[elbow]
    };
    let mut speeds = Vec::new();
    for joint_model in ["project", "unitree_mujoco"] {
        let rapier = speed_after(Physics::Rapier, JointModel::named(joint_model).unwrap());
        let mujoco = speed_after(Physics::Mujoco, JointModel::named(joint_model).unwrap());
        eprintln!("{joint_model}: the elbow at {rapier:.4} rad/s on rapier, {mujoco:.4} on MuJoCo after 50 ms");
        assert!((rapier - mujoco).abs() < 0.05 * rapier.abs(), "{joint_model}: {rapier} against {mujoco} rad/s");
        speeds.push(mujoco);
    }
    assert!(speeds[0] > 1.3 * speeds[1], "armature 0.01 turns at {} rad/s, Unitree's set at {}", speeds[0], speeds[1]);
}

/// `fame eval --physics mujoco` writes the engine into the protocol and the report, and a folder
/// of one engine is not resumed on the other.
#[test]
fn an_evaluation_records_its_engine_and_refuses_the_other() {
    use fame::eval::runner::{EvalRequest, PolicySource, run};
    let out = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mujoco-eval-engine");
    let _ = std::fs::remove_dir_all(&out);
    let request = |physics: Physics| EvalRequest {
        controllers: vec!["force_balance".into()],
        configs: vec!["C1".into()],
        trials: 2,
        jobs: 1,
        out: out.clone(),
        policies: PolicySource::folder("policies"),
        protocol: Protocol { horizon_s: 2.0, physics, ..Default::default() },
        progress: false,
        shard: None,
    };
    let summary = run(&request(Physics::Mujoco)).unwrap();
    assert_eq!(summary.results.len(), 2);
    assert!(summary.results.iter().all(|r| r.success), "force_balance stands 2 s of C1 on MuJoCo");
    let protocol = std::fs::read_to_string(out.join("protocol.json")).unwrap();
    assert!(protocol.contains("\"physics\": \"mujoco\""), "{protocol}");
    let refused = run(&request(Physics::Rapier)).unwrap_err().to_string();
    assert!(refused.contains("another protocol"), "{refused}");
}

/// `fame train --physics mujoco`: PPO runs, checkpoints and resumes on MuJoCo, its bundle loads and
/// its manifest's notes name the engine; a run is fixed by its seed on MuJoCo too.
#[test]
fn training_runs_on_mujoco_checkpoints_resumes_and_records_the_engine() {
    use fame::policy::{PolicyBundle, Variant};
    use fame::train::run::{TrainConfig, train};
    let out = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mujoco-train");
    let _ = std::fs::remove_dir_all(&out);
    let mut config =
        TrainConfig { num_envs: 4, steps_per_env: 6, iterations: 2, checkpoint_every: 1, ..Default::default() };
    config.env.physics = Physics::Mujoco;
    train(Variant::Base, &config, &out, false).unwrap();
    let metrics = |dir: &std::path::Path| std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics(&out).lines().count(), 2);
    train(Variant::Base, &TrainConfig { iterations: 3, ..config.clone() }, &out, false).unwrap();
    assert_eq!(metrics(&out).lines().count(), 3, "the run resumed from its checkpoint");
    let bundle = PolicyBundle::load(&out.join("bundle")).unwrap();
    assert_eq!(bundle.manifest.notes["physics"], "mujoco", "{:?}", bundle.manifest.notes);
    // The same seed and the same runs again (2 iterations, then resumed to 3): the same rewards,
    // iteration by iteration.
    let again = out.with_file_name("mujoco-train-again");
    let _ = std::fs::remove_dir_all(&again);
    train(Variant::Base, &config, &again, false).unwrap();
    train(Variant::Base, &TrainConfig { iterations: 3, ..config }, &again, false).unwrap();
    let rewards = |text: String| -> Vec<serde_json::Value> {
        text.lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["mean_reward"].clone()).collect()
    };
    assert_eq!(rewards(metrics(&out)), rewards(metrics(&again)));
}
