//! The dynamic hand-force estimator against ground truth: its arm inverse dynamics against the
//! whole tree's (itself checked against Pinocchio), and its estimate in newtons on the simulated
//! robot while it moves — standing under com_balance and under the trained FAME with 25 N on a
//! hand, a 20 N step, with and without a real H1_2's sensor noise — beside the paper's
//! quasi-static estimate measured on the same samples.
//!
//! (The settled C1-C5 cases and the 1 rad/s arm sweep of both estimators are in tests/sim.rs.)

use std::path::PathBuf;

use fame::closed_loop::control_period_observed;
use fame::control::{ControlLoop, Controller, PolicyController, Targets};
use fame::dynamics::{self, Data, KinematicChain, RootMotion};
use fame::estimator::{EstimatorKind, HandForceEstimators};
use fame::model::{JointTables, urdf};
use fame::policy::PolicyBundle;
use fame::robot::RobotState;
use fame::sim::{SensorNoise, SimConfig, Simulator};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const GRAVITY: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);

/// The arm rows of the whole floating-base tree's RNEA equal the arm chain's Newton-Euler on the
/// moving torso, given the torso's motion as an IMU on it reads it: to 1e-9 N m over random
/// states (base pose, velocities, accelerations, every joint).
#[test]
fn arm_inverse_dynamics_equals_the_whole_tree_arm_rows() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let mut data = Data::new(model);
    let torso = model.body_index("torso_link").unwrap();
    let torso_joint = model.body_joint(torso).unwrap();
    let mut rng = StdRng::seed_from_u64(5);
    let mut worst = 0.0f64;
    for _ in 0..200 {
        let base = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 1.0),
            UnitQuaternion::from_euler_angles(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5), 1.0),
        );
        let q: Vec<f64> =
            model.joints.iter().map(|j| rng.random_range(j.limits.lower_rad..j.limits.upper_rad)).collect();
        let v: Vec<f64> = (0..model.nv()).map(|_| rng.random_range(-2.0..2.0)).collect();
        let a: Vec<f64> = (0..model.nv()).map(|_| rng.random_range(-10.0..10.0)).collect();
        let whole = dynamics::rnea(model, &mut data, &base, &q, &v, &a, &GRAVITY).clone();
        // The torso's motion from the pelvis's (Pinocchio's convention: velocities in the pelvis
        // frame, the base acceleration spatial, so the origin's classical acceleration adds
        // omega x v).
        let (v_lin, w) = (Vector3::new(v[0], v[1], v[2]), Vector3::new(v[3], v[4], v[5]));
        let (a_lin, dw) = (Vector3::new(a[0], a[1], a[2]), Vector3::new(a[3], a[4], a[5]));
        let pelvis_from_torso = data.parent_from_body[torso];
        let r = pelvis_from_torso.translation.vector;
        let axis = pelvis_from_torso.rotation * model.joints[torso_joint].axis.into_inner();
        let (rate, accel) = (v[6 + torso_joint], a[6 + torso_joint]);
        let origin_acc = a_lin + w.cross(&v_lin) + dw.cross(&r) + w.cross(&w.cross(&r));
        let gravity_in_pelvis = base.rotation.inverse() * GRAVITY;
        let to_torso = pelvis_from_torso.rotation.inverse();
        let motion = RootMotion {
            angular_velocity_radps: to_torso * (w + axis * rate),
            angular_acceleration_radps2: to_torso * (dw + axis * accel + w.cross(&(axis * rate))),
            specific_force_mps2: to_torso * (origin_acc - gravity_in_pelvis),
        };
        for hand in [&tables.frames.left_hand, &tables.frames.right_hand] {
            let chain = KinematicChain::new(model, "torso_link", hand).unwrap();
            let mut chain_data = chain.data();
            let gather = |x: &[f64], offset: usize| chain.joints.iter().map(|&j| x[offset + j]).collect::<Vec<_>>();
            chain.forward(&mut chain_data, &gather(&q, 0));
            chain.inverse_dynamics(&mut chain_data, &gather(&v, 6), &gather(&a, 6), &motion, &vec![0.0; chain.len()]);
            for (k, &j) in chain.joints.iter().enumerate() {
                let error = (chain_data.inverse_dynamics_torques[k] - whole[6 + j]).abs();
                worst = worst.max(error);
                assert!(
                    error < 1e-9,
                    "{hand} joint {j}: {} vs {}",
                    chain_data.inverse_dynamics_torques[k],
                    whole[6 + j]
                );
            }
        }
    }
    eprintln!("arm inverse dynamics vs the whole tree's RNEA: worst {worst:.2e} N m");
}

/// At rest the chain's inverse dynamics is its gravity torques, and the armature adds I_a ddq.
#[test]
fn arm_inverse_dynamics_at_rest_is_gravity_and_armature_adds_rotor_inertia() {
    let model = urdf::h12();
    let chain = KinematicChain::new(model, "torso_link", "left_hand_point").unwrap();
    let mut data = chain.data();
    let q = [0.3, 0.2, -0.1, 0.8, 0.1, -0.2, 0.05];
    let g = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3).inverse() * GRAVITY;
    chain.forward(&mut data, &q);
    chain.gravity_torques(&mut data, &g);
    let at_rest = RootMotion { specific_force_mps2: -g, ..Default::default() };
    let zeros = [0.0; 7];
    chain.inverse_dynamics(&mut data, &zeros, &zeros, &at_rest, &vec![0.01; chain.len()]);
    for k in 0..7 {
        assert!((data.inverse_dynamics_torques[k] - data.gravity_torques[k]).abs() < 1e-12, "joint {k}");
    }
    let ddq = [1.0, -2.0, 0.5, 3.0, 0.0, 1.5, -1.0];
    chain.inverse_dynamics(&mut data, &zeros, &ddq, &at_rest, &vec![0.0; chain.len()]);
    let without: Vec<f64> = data.inverse_dynamics_torques.clone();
    chain.inverse_dynamics(&mut data, &zeros, &ddq, &at_rest, &vec![0.01; chain.len()]);
    for k in 0..7 {
        assert!((data.inverse_dynamics_torques[k] - without[k] - 0.01 * ddq[k]).abs() < 1e-12);
    }
}

/// Per-axis error statistics of one estimator over a run, both hands.
#[derive(Debug, Default, Clone, Copy)]
struct Errors {
    sum_sq: [f64; 3],
    worst_axis_rms_n: f64,
    samples: usize,
}

impl Errors {
    fn add(&mut self, error: &Vector3<f64>) {
        for k in 0..3 {
            self.sum_sq[k] += error[k] * error[k];
        }
        self.samples += 1;
    }

    fn finish(mut self) -> Errors {
        self.worst_axis_rms_n = self.sum_sq.iter().map(|s| (s / self.samples as f64).sqrt()).fold(0.0, f64::max);
        self
    }
}

/// The robot standing at `preset` under `control`'s active controller; `force` on the left hand
/// from the start. After `settle_s`, every physics step for `measure_s`: both estimators (fed
/// the same sensor samples as the control loop) against the truth. Returns [quasi_static,
/// dynamic] and whether the robot stood.
fn standing_errors(
    control: &mut ControlLoop,
    config: SimConfig,
    preset: &str,
    force: Vector3<f64>,
    settle_s: f64,
    measure_s: f64,
) -> ([Errors; 2], bool) {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let q_ub = tables.preset(preset).unwrap().q_ub.clone();
    let q = tables.pose_with_upper_body(&q_ub);
    let mut sim = Simulator::h12(config).unwrap();
    sim.set_configuration(&fame::sim::standing_base(model, &q, 0.0), &q);
    control.reset();
    sim.set_hand_forces(force, Vector3::zeros());
    let targets = Targets { upper_body_rad: q_ub, ..Targets::nominal(tables) };
    let mut estimators = HandForceEstimators::h12();
    let mut errors = [Errors::default(); 2];
    let dt = sim.config().physics_dt_s;
    // The truth the estimates are judged against: the simulator's own (held all along).
    let applied = sim.hand_forces();
    while sim.time_s() < settle_s + measure_s {
        control_period_observed(&mut sim, control, &targets, &mut |s| {
            sample(&mut estimators, s, dt);
            if s.time_s > settle_s {
                for kind in EstimatorKind::ALL {
                    let e = world_estimates(&estimators, s, kind);
                    for (estimate, truth) in e.iter().zip(&applied) {
                        errors[kind as usize].add(&(estimate - truth));
                    }
                }
            }
        });
        if sim.fall_status().fallen {
            return (errors.map(Errors::finish), false);
        }
    }
    (errors.map(Errors::finish), true)
}

fn sample(estimators: &mut HandForceEstimators, s: &RobotState, dt: f64) {
    estimators.sample(s, dt);
}

fn world_estimates(estimators: &HandForceEstimators, s: &RobotState, kind: EstimatorKind) -> [Vector3<f64>; 2] {
    estimators.latest(kind).unwrap().map(|e| s.imu.orientation * e.force_n)
}

fn com_balance() -> ControlLoop {
    ControlLoop::new(urdf::h12(), JointTables::h12(), vec![])
}

fn trained_fame() -> ControlLoop {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("policies/fame");
    let bundle =
        PolicyBundle::load(&dir).unwrap_or_else(|e| panic!("the trained FAME bundle in {}: {e}", dir.display()));
    let tables = JointTables::h12();
    let fame: Box<dyn Controller> = Box::new(PolicyController::new("fame", bundle, tables));
    let mut control = ControlLoop::new(urdf::h12(), tables, vec![fame]);
    control.switch_to("fame").unwrap();
    control
}

/// 25 N on the left hand, the robot standing for 5 s after a 1 s settle, every physics step
/// compared: under com_balance (nominal and C4, where it holds this load) and under the trained
/// FAME (nominal, where it stands), with exact sensors and with a real H1_2's sensor noise: the
/// dynamic estimate within 3 N RMS per axis; the quasi-static figure is printed beside.
#[test]
fn dynamic_estimate_within_3_n_on_the_standing_robot() {
    let force = Vector3::<f64>::new(10.0, 8.0, -21.5); // 25 N
    assert!((force.norm() - 25.0).abs() < 0.1);
    let noisy = SensorNoise::h12().apply(SimConfig::default());
    type Case = (&'static str, fn() -> ControlLoop, SimConfig, &'static str);
    let cases: [Case; 5] = [
        ("com_balance", com_balance, SimConfig::default(), "nominal"),
        ("com_balance", com_balance, SimConfig::default(), "C4"),
        ("com_balance, H1_2 sensor noise", com_balance, noisy.clone(), "nominal"),
        ("trained FAME", trained_fame, SimConfig::default(), "nominal"),
        ("trained FAME, H1_2 sensor noise", trained_fame, noisy, "nominal"),
    ];
    for (label, make, config, preset) in cases {
        let mut control = make();
        let ([quasi, dynamic], stood) = standing_errors(&mut control, config, preset, force, 1.0, 5.0);
        eprintln!(
            "{label} at {preset}, 25 N on the left hand: worst per-axis RMS error quasi_static {:.2} N, dynamic {:.2} N ({} samples)",
            quasi.worst_axis_rms_n, dynamic.worst_axis_rms_n, dynamic.samples
        );
        assert!(stood, "{label} at {preset}: the robot fell");
        assert!(dynamic.worst_axis_rms_n <= 3.0, "{label} at {preset}: dynamic {dynamic:?}");
    }
}

/// A 20 N step on the left hand of the robot standing under com_balance: the dynamic estimate
/// reaches half the step within 50 ms (its lag) and 90 % within 100 ms, exact sensors and with
/// sensor noise. The quasi-static figures are printed beside.
#[test]
fn dynamic_estimate_follows_a_20_n_step() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let step = Vector3::new(0.0, 12.0, -16.0);
    for config in [SimConfig::default(), SensorNoise::h12().apply(SimConfig::default())] {
        let q_ub = tables.preset("C1").unwrap().q_ub.clone();
        let q = tables.pose_with_upper_body(&q_ub);
        let mut sim = Simulator::h12(config.clone()).unwrap();
        sim.set_configuration(&fame::sim::standing_base(model, &q, 0.0), &q);
        let mut control = com_balance();
        let targets = Targets { upper_body_rad: q_ub, ..Targets::nominal(tables) };
        let mut estimators = HandForceEstimators::h12();
        let dt = sim.config().physics_dt_s;
        let onset = 1.0;
        // Per estimator: the times the estimate along the step first passes 50 % and 90 %.
        let mut crossings = [[None::<f64>; 2]; 2];
        while sim.time_s() < onset + 0.5 {
            if sim.time_s() >= onset - 1e-9 {
                sim.set_hand_forces(step, Vector3::zeros());
            }
            control_period_observed(&mut sim, &mut control, &targets, &mut |s| {
                sample(&mut estimators, s, dt);
                if s.time_s <= onset {
                    return;
                }
                for kind in EstimatorKind::ALL {
                    let along = world_estimates(&estimators, s, kind)[0].dot(&step) / step.norm_squared();
                    for (c, level) in crossings[kind as usize].iter_mut().zip([0.5, 0.9]) {
                        if c.is_none() && along >= level {
                            *c = Some(s.time_s - onset);
                        }
                    }
                }
            });
        }
        let ms = |t: Option<f64>| t.map(|t| format!("{:.0} ms", t * 1e3)).unwrap_or_else(|| "never".into());
        let noise = if config.torque_noise_nm > 0.0 { "with sensor noise" } else { "exact sensors" };
        for kind in EstimatorKind::ALL {
            let [half, ninety] = crossings[kind as usize];
            eprintln!("20 N step, {noise}, {kind}: 50 % after {}, 90 % after {}", ms(half), ms(ninety));
        }
        let [half, ninety] = crossings[EstimatorKind::Dynamic as usize];
        assert!(half.is_some_and(|t| t <= 0.05), "{noise}: 50 % after {}", ms(half));
        assert!(ninety.is_some_and(|t| t <= 0.1), "{noise}: 90 % after {}", ms(ninety));
    }
}
