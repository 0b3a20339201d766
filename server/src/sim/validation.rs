//! The simulator's validation scenarios, as functions that measure and report (no thresholds
//! here): the test suite asserts on them, and `fame sim-check` prints them, on either physics
//! engine ([`Physics`]).

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use super::{JointCommand, Physics, PhysicsEngine, SimConfig};
use crate::dynamics::{self, Data};
use crate::estimator::{EstimatorKind, HandForceEstimators};
use crate::model::tables::GainSet;
use crate::model::{JointModel, JointTables};

/// The project's H12 on `physics` (validation has no use for a robot that does not build).
fn open(physics: Physics, config: SimConfig) -> Box<dyn PhysicsEngine> {
    physics.open(config).unwrap_or_else(|e| panic!("the H12 on {}: {e}", physics.name()))
}

fn gravity() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -crate::model::STANDARD_GRAVITY_MPS2)
}

/// Pelvis height that counts as fallen in the passive-fall comparison with MuJoCo, m.
pub const PASSIVE_FALL_HEIGHT_M: f64 = 0.6;

/// The passive fall: how long the PD alone keeps the pelvis up.
#[derive(Clone, Debug, Serialize)]
pub struct PassiveFall {
    /// Pelvis height at release, m.
    pub initial_pelvis_z_m: f64,
    /// First time the pelvis is below [`PASSIVE_FALL_HEIGHT_M`], s.
    pub time_to_fall_s: Option<f64>,
    /// Pelvis displacement from the start at that time, world frame, m.
    pub displacement_at_fall_m: Option<[f64; 3]>,
}

/// Joint PD at the training gains holding the default pose, released from rest with the soles
/// flat on the ground: the ankles cannot hold the robot up, and it tips over.
pub fn passive_fall(physics: Physics, horizon_s: f64, joint_model: &JointModel) -> PassiveFall {
    let mut sim = open(physics, SimConfig { joint_model: joint_model.clone(), ..Default::default() });
    let start = sim.body_pose(0).translation.vector;
    let mut out = PassiveFall { initial_pelvis_z_m: start.z, time_to_fall_s: None, displacement_at_fall_m: None };
    while sim.time_s() < horizon_s {
        sim.step();
        let p = sim.body_pose(0).translation.vector;
        if p.z < PASSIVE_FALL_HEIGHT_M {
            let d = p - start;
            out.time_to_fall_s = Some(sim.time_s());
            out.displacement_at_fall_m = Some([d.x, d.y, d.z]);
            break;
        }
    }
    out
}

/// A joint's settled angle against a prediction.
#[derive(Clone, Debug, Serialize)]
pub struct JointComparison {
    /// The joint's name.
    pub joint: String,
    /// What the simulator settled at.
    pub measured: f64,
    /// What the dynamics module predicts.
    pub predicted: f64,
}

impl JointComparison {
    /// |measured - predicted|.
    pub fn error(&self) -> f64 {
        (self.measured - self.predicted).abs()
    }
}

/// Where the PD at the training gains balances gravity with the pelvis at `base`:
/// `kp (q* - q) = tau_g(q)`, by fixed-point iteration on the dynamics module's gravity torques.
pub fn gravity_equilibrium(base: &Isometry3<f64>, q_target: &[f64]) -> Vec<f64> {
    let model = crate::model::urdf::h12();
    let gains = JointTables::h12().gains(GainSet::Training);
    let gravity = Vector3::new(0.0, 0.0, -crate::model::STANDARD_GRAVITY_MPS2);
    let mut data = Data::new(model);
    let mut q = q_target.to_vec();
    for _ in 0..60 {
        let tau_g = dynamics::gravity_torques(model, &mut data, base, &q, &gravity).clone();
        for j in 0..q.len() {
            q[j] = q_target[j] - tau_g[6 + j] / gains[j].kp;
        }
    }
    q
}

/// The pelvis fixed 0.5 m above its standing height, PD at the training gains holding an
/// upper-body preset (or the default pose). The arms' lightly damped modes take seconds to die
/// out from a step, so `start_at_equilibrium` starts them where gravity balances the PD.
fn fixed_base(
    physics: Physics,
    preset_q_ub: Option<&[f64]>,
    start_at_equilibrium: bool,
    joint_model: &JointModel,
) -> (Box<dyn PhysicsEngine>, Vec<f64>) {
    let tables = JointTables::h12();
    let q = match preset_q_ub {
        Some(q_ub) => tables.pose_with_upper_body(q_ub),
        None => tables.default_pose(),
    };
    let mut base = super::standing_base(crate::model::urdf::h12(), &q, 0.0);
    base.translation.vector.z += 0.5;
    let config = SimConfig {
        fixed_base: true,
        initial_base: Some(base),
        joint_model: joint_model.clone(),
        ..Default::default()
    };
    let mut sim = open(physics, config);
    let start = if start_at_equilibrium { gravity_equilibrium(&base, &q) } else { q.clone() };
    sim.set_configuration(&base, &start);
    sim.set_command(JointCommand::hold(&q, &tables.gains(GainSet::Training)));
    (sim, q)
}

fn run_for(sim: &mut dyn PhysicsEngine, duration_s: f64) {
    let end = sim.time_s() + duration_s;
    while sim.time_s() < end {
        sim.step();
    }
}

/// With the pelvis fixed in the air the PD settles where its torque balances gravity:
/// `kp (q0 - q) = tau_g(q)`. Predicted by iterating that on the dynamics module's gravity torques.
pub fn fixed_base_sag(physics: Physics, settle_s: f64, joint_model: &JointModel) -> Vec<JointComparison> {
    let model = crate::model::urdf::h12();
    let (mut sim, q0) = fixed_base(physics, None, false, joint_model);
    run_for(sim.as_mut(), settle_s);
    let state = sim.sim_state();
    let predicted = gravity_equilibrium(&state.base_pose, &q0);
    model
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| JointComparison {
            joint: joint.name.clone(),
            measured: state.measured.q_rad[j] - q0[j],
            predicted: predicted[j] - q0[j],
        })
        .collect()
}

/// Measured arm torques after settling in a preset, against the dynamics module's gravity
/// torques at the measured pose.
pub fn static_arm_torques(
    physics: Physics,
    q_ub: &[f64],
    settle_s: f64,
    joint_model: &JointModel,
) -> Vec<JointComparison> {
    let tables = JointTables::h12();
    let model = crate::model::urdf::h12();
    let (mut sim, _) = fixed_base(physics, Some(q_ub), true, joint_model);
    run_for(sim.as_mut(), settle_s);
    let state = sim.sim_state();
    let mut data = Data::new(model);
    let tau_g =
        dynamics::gravity_torques(model, &mut data, &state.base_pose, &state.measured.q_rad, &gravity()).clone();
    tables
        .groups
        .left_arm
        .iter()
        .chain(&tables.groups.right_arm)
        .map(|&j| JointComparison {
            joint: model.joints[j].name.clone(),
            measured: state.measured.tau_measured_nm[j],
            predicted: tau_g[6 + j],
        })
        .collect()
}

/// The 26 directions of the cube's faces, edges and corners, normalised.
pub fn cube_directions() -> Vec<Vector3<f64>> {
    let mut out = Vec::new();
    for x in -1..=1 {
        for y in -1..=1 {
            for z in -1..=1 {
                if (x, y, z) != (0, 0, 0) {
                    out.push(Vector3::new(x as f64, y as f64, z as f64).normalize());
                }
            }
        }
    }
    out
}

/// One settled estimate against the forces applied.
#[derive(Clone, Debug, Serialize)]
pub struct EstimatorCase {
    /// The upper-body preset.
    pub preset: String,
    /// The forces applied at the left and right hand points, world frame, N.
    pub applied_n: [[f64; 3]; 2],
    /// The estimate, world frame, N.
    pub estimated_n: [[f64; 3]; 2],
    /// Largest per-axis error over both hands, N.
    pub max_axis_error_n: f64,
    /// Either arm was near a singular pose.
    pub near_singular: bool,
}

/// Feeds the estimators the simulator's sensors after a physics step, `dt_s` after the last sample.
pub fn sample_estimators(sim: &mut dyn PhysicsEngine, estimators: &mut HandForceEstimators, dt_s: f64) {
    estimators.sample(&sim.sim_state().measured, dt_s);
}

/// The latest estimate of `kind`, world frame, and whether either hand is near singular.
pub fn latest_world(
    sim: &dyn PhysicsEngine,
    estimators: &HandForceEstimators,
    kind: EstimatorKind,
) -> ([Vector3<f64>; 2], bool) {
    let e = estimators.latest(kind).expect("the estimators have sampled");
    let torso = sim.torso_orientation();
    ([torso * e[0].force_n, torso * e[1].force_n], e[0].near_singular || e[1].near_singular)
}

/// Physics steps for `duration_s`, the estimators sampling after each.
fn run_sampling(sim: &mut dyn PhysicsEngine, estimators: &mut HandForceEstimators, duration_s: f64) {
    let end = sim.time_s() + duration_s;
    let dt = sim.config().physics_dt_s;
    while sim.time_s() < end {
        sim.step();
        sample_estimators(sim, estimators, dt);
    }
}

/// Pelvis fixed, arms in a preset, a force on each hand: `kind`'s estimate once settled.
/// The left hand gets direction `i`, the right one the direction opposite in the list.
pub fn estimator_static(
    physics: Physics,
    preset: &str,
    magnitude_n: f64,
    settle_s: f64,
    kind: EstimatorKind,
    joint_model: &JointModel,
) -> Vec<EstimatorCase> {
    let tables = JointTables::h12();
    let q_ub = &tables.preset(preset).expect("known preset").q_ub;
    let (mut sim, _) = fixed_base(physics, Some(q_ub), true, joint_model);
    let start = sim.snapshot_state();
    let mut estimators = HandForceEstimators::h12();
    estimators.set_joint_model(joint_model);
    let directions = cube_directions();
    let n = directions.len();
    let mut out = Vec::new();
    for i in 0..n {
        sim.restore_state(&start).expect("the engine's own snapshot");
        estimators.reset();
        let forces = [directions[i] * magnitude_n, directions[n - 1 - i] * magnitude_n];
        sim.set_hand_forces(forces);
        run_sampling(sim.as_mut(), &mut estimators, settle_s);
        let (estimate, near_singular) = latest_world(sim.as_ref(), &estimators, kind);
        let error = (0..2).map(|h| (estimate[h] - forces[h]).amax()).fold(0.0, f64::max);
        out.push(EstimatorCase {
            preset: preset.to_string(),
            applied_n: forces.map(|f| [f.x, f.y, f.z]),
            estimated_n: estimate.map(|f| [f.x, f.y, f.z]),
            max_axis_error_n: error,
            near_singular,
        });
    }
    out
}

/// An estimator's error while the arms sweep.
#[derive(Clone, Debug, Serialize)]
pub struct SweepReport {
    /// Which estimator.
    pub estimator: EstimatorKind,
    /// RMS error per axis over the sweep, N.
    pub rmse_n: f64,
    /// Largest per-axis error, N.
    pub max_error_n: f64,
    /// The swept joints' peak speed, rad/s.
    pub peak_joint_speed_radps: f64,
    /// Estimates compared.
    pub samples: usize,
}

/// Pelvis fixed, a constant force on both hands, the arms swept at `speed_radps` peak (shoulder
/// pitch and elbow, sinusoidally around the nominal pose), the estimators sampling every physics
/// step: each estimator's error at every sample, with `noise` on the sensors if given.
pub fn estimator_sweep(
    physics: Physics,
    force_n: Vector3<f64>,
    speed_radps: f64,
    duration_s: f64,
    noise: Option<super::SensorNoise>,
    joint_model: &JointModel,
) -> Vec<SweepReport> {
    let (mut sim, q_nominal) = fixed_base(physics, None, true, joint_model);
    if let Some(noise) = noise {
        let config = noise.apply(sim.config().clone());
        let start = sim.snapshot_state();
        sim = open(physics, config);
        sim.restore_state(&start).expect("a snapshot of the same engine");
    }
    sim.set_hand_forces([force_n, force_n]);
    let mut estimators = HandForceEstimators::h12();
    estimators.set_joint_model(joint_model);
    // Let the force settle before the sweep starts.
    run_sampling(sim.as_mut(), &mut estimators, 2.0);
    let amplitude = 0.5;
    let omega = speed_radps / amplitude;
    let swept = [13, 16, 20, 23];
    let t0 = sim.time_s();
    let dt = sim.config().physics_dt_s;
    let mut reports: Vec<SweepReport> = EstimatorKind::ALL
        .map(|estimator| SweepReport {
            estimator,
            rmse_n: 0.0,
            max_error_n: 0.0,
            peak_joint_speed_radps: 0.0,
            samples: 0,
        })
        .into();
    let mut peak = 0.0f64;
    while sim.time_s() - t0 < duration_s {
        let t = sim.time_s() - t0;
        let mut command = sim.current_command().clone();
        for &j in &swept {
            command.q_target_rad[j] = q_nominal[j] + amplitude * (omega * t).sin();
            command.dq_target_radps[j] = amplitude * omega * (omega * t).cos();
        }
        sim.set_command(command);
        sim.step();
        sample_estimators(sim.as_mut(), &mut estimators, dt);
        let state = sim.sim_state();
        peak = swept.iter().map(|&j| state.dq_true_radps[j].abs()).fold(peak, f64::max);
        for report in &mut reports {
            let (estimate, _) = latest_world(sim.as_ref(), &estimators, report.estimator);
            for e in estimate {
                let err = e - force_n;
                report.rmse_n += err.norm_squared() / 3.0;
                report.max_error_n = report.max_error_n.max(err.amax());
                report.samples += 1;
            }
        }
    }
    for r in &mut reports {
        r.rmse_n = (r.rmse_n / r.samples as f64).sqrt();
        r.peak_joint_speed_radps = peak;
    }
    reports
}

/// A violent scenario's outcome: finite, limits, speeds.
#[derive(Clone, Debug, Serialize)]
pub struct RobustnessReport {
    /// The scenario in words.
    pub scenario: String,
    /// Physics steps run.
    pub steps: u64,
    /// Every joint state, torque and pose stayed finite.
    pub all_finite: bool,
    /// The engine reported a divergence (MuJoCo resets its state then, so the numbers stay finite).
    pub diverged: bool,
    /// Largest excursion of any joint beyond its limits, rad.
    pub worst_limit_violation_rad: f64,
    /// The same in steps of travel at the joint's rated speed: rapier's joint limits engage
    /// once a joint is past them, so a joint at speed overshoots by a step or two of travel
    /// before the stop pushes it back.
    pub worst_limit_violation_steps: f64,
    /// The pelvis's largest speed, m/s.
    pub max_pelvis_speed_mps: f64,
    /// The waist joint's worst error (m between its frames, rad off its axis): the impulse
    /// joint that joins the two multibodies (see `SimConfig::split_at_waist`).
    pub worst_waist_offset_m: f64,
    /// (See `worst_waist_offset_m`.)
    pub worst_waist_turn_rad: f64,
}

fn watch(
    sim: &mut dyn PhysicsEngine,
    scenario: &str,
    steps: u64,
    mut each: impl FnMut(&mut dyn PhysicsEngine, u64),
) -> RobustnessReport {
    let model = sim.model().clone();
    let mut report = RobustnessReport {
        scenario: scenario.to_string(),
        steps,
        all_finite: true,
        diverged: false,
        worst_limit_violation_rad: 0.0,
        worst_limit_violation_steps: 0.0,
        max_pelvis_speed_mps: 0.0,
        worst_waist_offset_m: 0.0,
        worst_waist_turn_rad: 0.0,
    };
    for k in 0..steps {
        each(sim, k);
        sim.step();
        let s = sim.sim_state();
        let finite = s
            .measured
            .q_rad
            .iter()
            .chain(&s.measured.dq_radps)
            .chain(&s.measured.tau_measured_nm)
            .all(|v| v.is_finite())
            && s.base_pose.translation.vector.iter().all(|v| v.is_finite());
        report.all_finite &= finite;
        report.diverged |= s.fall.reason == Some(super::FallReason::SimulationDiverged);
        for (q, j) in s.measured.q_rad.iter().zip(&model.joints) {
            let beyond = (j.limits.lower_rad - q).max(q - j.limits.upper_rad).max(0.0);
            report.worst_limit_violation_rad = report.worst_limit_violation_rad.max(beyond);
            let step_travel = j.limits.velocity_radps * sim.config().physics_dt_s;
            report.worst_limit_violation_steps = report.worst_limit_violation_steps.max(beyond / step_travel);
        }
        report.max_pelvis_speed_mps = report.max_pelvis_speed_mps.max(s.base_linvel_world_mps.norm());
        let (offset, turn) = sim.joint_constraint_error();
        report.worst_waist_offset_m = report.worst_waist_offset_m.max(offset);
        report.worst_waist_turn_rad = report.worst_waist_turn_rad.max(turn);
    }
    report
}

/// No NaN or blow-up: +-60 N on the hands, full-speed sweeps across the arm limits, a fall,
/// and a reset afterwards (which must give back the initial state exactly).
pub fn robustness(physics: Physics, joint_model: &JointModel) -> (Vec<RobustnessReport>, bool) {
    let tables = JointTables::h12();
    let mut reports = Vec::new();
    let mut sim = open(physics, SimConfig { joint_model: joint_model.clone(), ..Default::default() });
    let initial = sim.sim_state();
    // 60 N each way on both hands while standing (it may fall: that is allowed, NaN is not).
    reports.push(watch(sim.as_mut(), "hand forces +-60 N", 800, |sim, k| {
        let sign = if (k / 100) % 2 == 0 { 1.0 } else { -1.0 };
        let f = Vector3::new(60.0, -60.0, 60.0) * sign;
        sim.set_hand_forces([f, -f]);
    }));
    sim.reset(None);
    // Arm targets jumping between the joint limits every 0.25 s: full-speed sweeps.
    let model = sim.model().clone();
    let arms: Vec<usize> = tables.groups.left_arm.iter().chain(&tables.groups.right_arm).copied().collect();
    let mut fixed = open(
        physics,
        SimConfig {
            fixed_base: true,
            initial_base: Some(Isometry3::translation(0.0, 0.0, 1.6)),
            joint_model: joint_model.clone(),
            ..Default::default()
        },
    );
    reports.push(watch(fixed.as_mut(), "arm sweeps across the limits", 800, |sim, k| {
        if k % 50 == 0 {
            let to_upper = (k / 50) % 2 == 0;
            let mut command = sim.current_command().clone();
            for &j in &arms {
                let l = &model.joints[j].limits;
                command.q_target_rad[j] = if to_upper { l.upper_rad } else { l.lower_rad };
            }
            sim.set_command(command);
        }
    }));
    // A fall to the ground (the passive PD cannot stand), then a reset.
    reports.push(watch(sim.as_mut(), "fall to the ground", 800, |_, _| {}));
    sim.reset(None);
    let after_reset = sim.sim_state();
    let reset_exact = after_reset == initial;
    (reports, reset_exact)
}
