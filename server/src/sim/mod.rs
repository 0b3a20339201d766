// `as Real` casts keep the one-line switch to rapier's f32 flavour compiling (see `rapier` below).
#![allow(clippy::unnecessary_cast)]

//! The simulated H12: rapier3d (f64) with the robot as one multibody in reduced coordinates,
//! on a flat ground, actuated like the real motors.
//!
//! Every physics step (dt 5 ms, 200 Hz as in the paper) the project computes each joint's PD
//! torque `tau = kp (q* - q) - kd dq` from the current command, clips it at the URDF effort
//! limit and applies it as a joint torque (an equal and opposite pair of body torques about the
//! joint axis on child and parent, which the multibody maps to exactly that generalized force).
//! A motor armature (reflected rotor inertia, MuJoCo's `armature`) on every joint keeps this
//! explicit PD stable at 5 ms on the light wrist links. The torque applied is what the backend
//! reports as measured (the estimator's input), with optional sensor noise.
//!
//! Each [`Simulator`] owns its whole world: many run side by side in one process (evaluation,
//! training) without shared state, and a [`Snapshot`] restores one in microseconds.

/// The motors' law, shared by every engine.
pub mod actuation;
mod build;
/// The seam between the simulated robot and its physics engine.
pub mod engine;
/// The robot model written as MuJoCo's MJCF.
pub mod mjcf;
/// The H1_2 on MuJoCo (feature `mujoco`).
#[cfg(feature = "mujoco")]
pub mod mujoco;
/// Domain randomization: the ranges, a draw and how it acts.
pub mod randomization;
mod sensors;
/// The simulator's validation scenarios (`fame sim-check`, the tests).
pub mod validation;

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rapier::math::Real;
use rapier::prelude::*;

/// The rapier flavour: one line to switch precision (`rapier3d` is f32, `rapier3d_f64` f64).
pub(crate) use rapier3d_f64 as rapier;

use crate::model::{JointTables, ModelError, RobotModel};
pub use crate::robot::kinematics::standing_base;
pub use crate::robot::{ImuReading, JointCommand};
pub use engine::{EngineError, EngineSnapshot, MUJOCO_VERSION, Physics, PhysicsEngine};
pub use randomization::Randomization;
pub use sensors::{FALL_PELVIS_HEIGHT_M, FALL_TILT_RAD, FallReason, FallStatus, SimState};

/// The pelvis pose of a robot hanging in a gantry (`SimConfig::fixed_base`): upright, 0.3 m
/// above where it would stand with joint angles `q`, its feet swinging free.
pub fn hanging_base(model: &RobotModel, q: &[f64]) -> Isometry3<f64> {
    let mut base = standing_base(model, q, 0.0);
    base.translation.z += 0.3;
    base
}

/// The feet's bodies (left, right), whose ground contacts are the robot's support.
pub const FOOT_BODIES: [&str; 2] = ["left_ankle_roll_link", "right_ankle_roll_link"];
/// The body that carries the IMU and the torso payload of domain randomization.
pub const TORSO_BODY: &str = "torso_link";

/// Physics time step of the paper, s.
pub const PHYSICS_DT_S: f64 = 0.005;
/// A joint's hard stop is handed to the solver once the joint is this close to it (rad), plus
/// two steps of travel at its current speed.
const LIMIT_MARGIN_RAD: f64 = 0.05;
/// Physics steps per control step (50 Hz control).
pub const DECIMATION: usize = 4;

/// How a simulator is built and what its sensors add (any engine).
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    /// Physics time step, s (the paper's 5 ms by default).
    pub physics_dt_s: f64,
    /// Each joint's rotor inertia, damping and friction (`assets/joint_models.toml`; the
    /// project's set by default: armature 0.01 kg m^2, no damping, no friction).
    pub joint_model: crate::model::JointModel,
    /// Hold the pelvis fixed in the air (for tests of the arms and of the standing PD).
    pub fixed_base: bool,
    /// Pelvis pose at reset; `None` stands the default pose with its soles flat on the ground.
    pub initial_base: Option<Isometry3<f64>>,
    /// Ground friction coefficient and restitution.
    pub friction: f64,
    /// Ground restitution (0: none; rapier only, MuJoCo's contacts have none).
    pub restitution: f64,
    /// Standard deviations of the Gaussian noise on what the sensors report (ground truth stays
    /// exact): joint torques (N m), joint rates (rad/s), the IMU's gyroscope (rad/s) and
    /// accelerometer (m/s^2). [`SensorNoise::h12`] has figures for a real H1_2.
    pub torque_noise_nm: f64,
    /// Joint-rate noise, rad/s.
    pub velocity_noise_radps: f64,
    /// Gyroscope noise, rad/s.
    pub gyroscope_noise_radps: f64,
    /// Accelerometer noise, m/s^2.
    pub accelerometer_noise_mps2: f64,
    /// Derate the motors' torque with speed up to the URDF's velocity limit (see `step`).
    pub torque_speed_limit: bool,
    /// Solver iterations per step (rapier's substeps).
    pub solver_iterations: usize,
    /// Passes of the constraint solver within a substep (rapier's internal PGS iterations; they
    /// reuse the substep's mass matrices, so they cost little).
    pub constraint_passes: usize,
    /// Experimental, off: the robot as two multibodies, the pelvis with the legs and the torso
    /// with the waist and the arms, joined at the waist yaw by an impulse joint (see `build`).
    /// It halves the step's cost, but `com_balance` falls with it (see docs/design/upstream-rapier.md
    /// and `fame bench sim`), so it fails the validation and stays off.
    pub split_at_waist: bool,
    /// Seed of the simulator's own draws (sensor noise, joint injection).
    pub seed: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            physics_dt_s: PHYSICS_DT_S,
            joint_model: crate::model::JointModel::project(),
            fixed_base: false,
            initial_base: None,
            friction: 1.0,
            restitution: 0.0,
            torque_noise_nm: 0.0,
            velocity_noise_radps: 0.0,
            gyroscope_noise_radps: 0.0,
            accelerometer_noise_mps2: 0.0,
            torque_speed_limit: true,
            // rapier's iterations are substeps, each rebuilding the 33-DoF mass matrix (most of a
            // step's cost); one is enough at 5 ms for this contact scene (see the README).
            solver_iterations: 1,
            constraint_passes: 1,
            split_at_waist: false,
            seed: 0,
        }
    }
}

/// Sensor noise levels (standard deviations) for [`SimConfig`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorNoise {
    /// Joint torque noise, N m.
    pub torque_nm: f64,
    /// Joint-rate noise, rad/s.
    pub velocity_radps: f64,
    /// Gyroscope noise, rad/s.
    pub gyroscope_radps: f64,
    /// Accelerometer noise, m/s^2.
    pub accelerometer_mps2: f64,
}

impl SensorNoise {
    /// Exact sensors.
    pub fn none() -> SensorNoise {
        SensorNoise { torque_nm: 0.0, velocity_radps: 0.0, gyroscope_radps: 0.0, accelerometer_mps2: 0.0 }
    }

    /// Figures for a real H1_2 (chosen, not measured on one; see the README's estimator section):
    /// `tau_est` is the motor current times a torque constant, about 0.2 N m of noise on the arm
    /// motors; joint rates from high-resolution encoders differentiated by the motor driver,
    /// 0.02 rad/s; a MEMS IMU at 500 Hz, 0.005 rad/s and 0.05 m/s^2.
    pub fn h12() -> SensorNoise {
        SensorNoise { torque_nm: 0.2, velocity_radps: 0.02, gyroscope_radps: 0.005, accelerometer_mps2: 0.05 }
    }

    /// `config` with these noise levels.
    pub fn apply(self, config: SimConfig) -> SimConfig {
        SimConfig {
            torque_noise_nm: self.torque_nm,
            velocity_noise_radps: self.velocity_radps,
            gyroscope_noise_radps: self.gyroscope_radps,
            accelerometer_noise_mps2: self.accelerometer_mps2,
            ..config
        }
    }
}

/// A full copy of a simulator's dynamic state.
#[derive(Clone)]
pub struct Snapshot {
    world: build::World,
    sensors: sensors::SensorMemory,
    time_s: f64,
    steps: u64,
    motors: actuation::Motors,
    hand_forces_world_n: [Vector3<f64>; 2],
    rng: SmallRng,
}

/// The simulated H12 on rapier: one multibody on a flat ground (see the module's notes).
pub struct Simulator {
    model: RobotModel,
    config: SimConfig,
    world: build::World,
    links: build::Links,
    pipeline: PhysicsPipeline,
    ccd: CCDSolver,
    params: IntegrationParameters,
    randomization: Randomization,
    /// The command, the torques the motors produce and what reaches the links.
    motors: actuation::Motors,
    /// World-frame forces at the hand points (left, right), N; ground truth for the estimator.
    hand_forces_world_n: [Vector3<f64>; 2],
    sensors: sensors::SensorMemory,
    time_s: f64,
    steps: u64,
    rng: SmallRng,
    initial: Option<Box<Snapshot>>,
    hand_frames: [usize; 2],
    gravity: Vector3<f64>,
    lower_rad: Vec<f64>,
    upper_rad: Vec<f64>,
}

impl Simulator {
    /// The project's H12 with the default configuration, in the default pose.
    pub fn h12(config: SimConfig) -> Result<Simulator, ModelError> {
        Simulator::new(crate::model::urdf::h12().clone(), JointTables::h12(), config)
    }

    /// `model` with its joint tables under `config`, in the default pose.
    pub fn new(model: RobotModel, tables: &JointTables, config: SimConfig) -> Result<Simulator, ModelError> {
        tables.check_against(&model)?;
        assert_eq!(
            config.joint_model.joints.len(),
            model.nq(),
            "the joint model `{}` is not this robot's",
            config.joint_model.name
        );
        let (world, links) = build::build_world(&model, &config);
        let (lower_rad, upper_rad) = (model.lower_limits(), model.upper_limits());
        let mut params = IntegrationParameters { dt: config.physics_dt_s as Real, ..Default::default() };
        params.num_solver_iterations = config.solver_iterations;
        params.num_internal_pgs_iterations = config.constraint_passes;
        let hand_frames = [
            model
                .frame_index(&tables.frames.left_hand)
                .ok_or_else(|| ModelError::MissingFrame(tables.frames.left_hand.clone()))?,
            model
                .frame_index(&tables.frames.right_hand)
                .ok_or_else(|| ModelError::MissingFrame(tables.frames.right_hand.clone()))?,
        ];
        let imu = model.frame(&tables.frames.imu)?.clone();
        let nq = model.nq();
        let mut sim = Simulator {
            sensors: sensors::SensorMemory::new(imu),
            model,
            world,
            links,
            pipeline: PhysicsPipeline::new(),
            ccd: CCDSolver::new(),
            params,
            randomization: Randomization::none(nq),
            motors: actuation::Motors::new(JointCommand::default_pose(tables)),
            hand_forces_world_n: [Vector3::zeros(); 2],
            time_s: 0.0,
            steps: 0,
            rng: SmallRng::seed_from_u64(config.seed),
            initial: None,
            hand_frames,
            gravity: Vector3::new(0.0, 0.0, -crate::model::STANDARD_GRAVITY_MPS2),
            lower_rad,
            upper_rad,
            config,
        };
        let q0 = tables.default_pose();
        let base = sim.config.initial_base.unwrap_or_else(|| standing_base(&sim.model, &q0, 0.0));
        sim.set_configuration(&base, &q0);
        sim.refresh_sensors();
        sim.initial = Some(Box::new(sim.snapshot()));
        Ok(sim)
    }

    /// The robot model simulated.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// The configuration it was built with (the joint model as last set).
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Simulated time since the last reset, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Gravity, world frame, m/s^2.
    pub fn gravity(&self) -> Vector3<f64> {
        self.gravity
    }

    /// The command the motors follow now.
    pub fn command(&self) -> &JointCommand {
        self.motors.command()
    }

    /// The command the motors follow from now on, or after the randomized control delay.
    pub fn set_command(&mut self, command: JointCommand) {
        self.motors.set_command(command, self.randomization.control_delay_steps, self.steps);
    }

    /// The command being followed, to edit a few joints in place (bypasses the control delay).
    pub fn command_mut(&mut self) -> &mut JointCommand {
        self.motors.command_mut()
    }

    /// World-frame forces at the left and right hand points, N (held until changed).
    pub fn set_hand_forces(&mut self, left_n: Vector3<f64>, right_n: Vector3<f64>) {
        self.hand_forces_world_n = [left_n, right_n];
    }

    /// The forces at the left and right hand points, world frame, N.
    pub fn hand_forces(&self) -> [Vector3<f64>; 2] {
        self.hand_forces_world_n
    }

    /// Adds `delta_mps` to the pelvis's linear velocity (a push, as legged_gym's).
    pub fn push_base(&mut self, delta_mps: Vector3<f64>) {
        self.links.add_linear_velocity(&mut self.world, &delta_mps);
    }

    /// The domain randomization in force.
    pub fn randomization(&self) -> &Randomization {
        &self.randomization
    }

    /// Installs domain randomization; physical properties (masses, friction, ...) take effect now.
    pub fn set_randomization(&mut self, randomization: Randomization) {
        randomization.apply_to_world(&self.model, &mut self.world, &self.links);
        self.randomization = randomization;
    }

    /// The joints' rotor inertia, damping and friction from now on (and after a reset: a drawn
    /// joint model per episode or per trial).
    pub fn set_joint_model(&mut self, joint_model: crate::model::JointModel) {
        assert_eq!(
            joint_model.joints.len(),
            self.model.nq(),
            "the joint model `{}` is not this robot's",
            joint_model.name
        );
        // (`restore`, and so `reset`, apply the current set's armature to the world they bring back.)
        self.links.set_armature(&mut self.world, &joint_model.armatures_kgm2());
        self.config.joint_model = joint_model;
    }

    /// Puts the robot at `world_from_base` with joint angles `q`, at rest.
    pub fn set_configuration(&mut self, world_from_base: &Isometry3<f64>, q: &[f64]) {
        self.links.set_configuration(&mut self.world, &self.model, world_from_base, q);
        self.sensors.forget_velocity();
    }

    /// Back to the state right after construction (default pose, at rest, time 0), or to a
    /// given configuration after that.
    pub fn reset(&mut self, configuration: Option<(&Isometry3<f64>, &[f64])>) {
        let initial = self.initial.take().expect("initial snapshot");
        self.restore(&initial);
        self.initial = Some(initial);
        if let Some((base, q)) = configuration {
            self.set_configuration(base, q);
            self.refresh_sensors();
        }
    }

    /// A full copy of the dynamic state, to [`Simulator::restore`].
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            world: self.world.clone(),
            sensors: self.sensors.clone(),
            time_s: self.time_s,
            steps: self.steps,
            motors: self.motors.clone(),
            hand_forces_world_n: self.hand_forces_world_n,
            rng: self.rng.clone(),
        }
    }

    /// Back to `snapshot` (the joint model's armature stays the current one).
    pub fn restore(&mut self, snapshot: &Snapshot) {
        self.world.clone_from(&snapshot.world);
        // A snapshot taken under another joint model keeps this one's rotor inertia.
        self.links.set_armature(&mut self.world, &self.config.joint_model.armatures_kgm2());
        self.sensors.clone_from(&snapshot.sensors);
        self.time_s = snapshot.time_s;
        self.steps = snapshot.steps;
        self.motors.clone_from(&snapshot.motors);
        self.hand_forces_world_n = snapshot.hand_forces_world_n;
        self.rng = snapshot.rng.clone();
    }

    /// One physics step: PD torques from the command, hand forces, integrate, sensors.
    pub fn step(&mut self) {
        let (q, dq) = self.links.joint_state(&self.world, &self.model);
        self.motors.torques(
            &self.model,
            &self.config.joint_model,
            &self.randomization,
            self.config.torque_speed_limit,
            q,
            dq,
            self.steps,
            &mut self.rng,
        );
        self.links.arm_limits_near(
            &mut self.world,
            LIMIT_MARGIN_RAD,
            self.config.physics_dt_s,
            (&self.lower_rad, &self.upper_rad),
        );
        self.links.clear_forces(&mut self.world);
        self.links.apply_joint_torques(&mut self.world, &self.model, self.motors.tau_link_nm());
        for (hand, force) in self.hand_frames.iter().zip(self.hand_forces_world_n) {
            if force != Vector3::zeros() {
                let frame = &self.model.frames[*hand];
                self.links.apply_force_at(&mut self.world, frame.body, &frame.placement, &force);
            }
        }
        let w = &mut self.world;
        self.pipeline.step(
            build::to_glam(&self.gravity),
            &self.params,
            &mut w.islands,
            &mut w.broad_phase,
            &mut w.narrow_phase,
            &mut w.bodies,
            &mut w.colliders,
            &mut w.impulse_joints,
            &mut w.multibody_joints,
            &mut w.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
        self.time_s += self.config.physics_dt_s;
        self.steps += 1;
        self.refresh_sensors();
    }

    /// `DECIMATION` physics steps: one control period.
    pub fn step_control(&mut self) {
        for _ in 0..DECIMATION {
            self.step();
        }
    }

    fn refresh_sensors(&mut self) {
        self.sensors.update(&self.world, &self.links, self.config.physics_dt_s, &self.gravity);
    }

    /// The sensors and ground truth after the last step. Joint torques carry the configured
    /// noise (drawn anew each call); `tau_applied_nm` is the noiseless truth.
    pub fn state(&mut self) -> SimState {
        let (q, dq) = {
            let (q, dq) = self.links.joint_state(&self.world, &self.model);
            (q.to_vec(), dq.to_vec())
        };
        let (tau_measured, dq_measured, imu) =
            measured_with_noise(&self.config, &mut self.rng, self.motors.tau_nm(), &dq, self.sensors.imu);
        let base = self.links.base_pose(&self.world);
        let (base_linvel, base_angvel) = self.links.base_velocity(&self.world);
        let hand_points = self.hand_frames.map(|f| {
            let frame = &self.model.frames[f];
            (self.links.body_pose(&self.world, frame.body) * Point3::from(frame.placement.translation.vector)).coords
        });
        SimState {
            measured: crate::robot::RobotState {
                time_s: self.time_s,
                q_rad: q,
                dq_radps: dq_measured,
                tau_measured_nm: tau_measured,
                imu,
            },
            dq_true_radps: dq,
            tau_applied_nm: self.motors.tau_nm().to_vec(),
            base_pose: base,
            base_linvel_world_mps: base_linvel,
            base_angvel_world_radps: base_angvel,
            foot_forces_world_n: self.links.foot_forces(&self.world, self.config.physics_dt_s),
            hand_forces_world_n: self.hand_forces_world_n,
            hand_points_world_m: hand_points,
            fall: self.fall_status(),
        }
    }

    /// How far the waist joint (when split) is from a perfect revolute joint: the distance
    /// between its two frames' origins (m) and their turn about any axis but the joint's (rad).
    /// Zero for one multibody, whose joints are exact by construction.
    pub fn waist_joint_error(&self) -> (f64, f64) {
        self.links.constraint_error(&self.world)
    }

    /// Fallen when the pelvis is low, the torso tilts far, or anything but a foot touches the ground.
    pub fn fall_status(&self) -> FallStatus {
        let base = self.links.base_pose(&self.world);
        let torso_up = self.links.body_pose(&self.world, self.links.torso_body).rotation * Vector3::z();
        sensors::fall_status(base.translation.vector.z, torso_up, self.links.non_foot_ground_contact(&self.world))
    }

    /// Pose of a model body in the world.
    pub fn body_pose(&self, body: usize) -> Isometry3<f64> {
        self.links.body_pose(&self.world, body)
    }

    /// World velocity of a point fixed to a model body (given in the body frame) and the body's
    /// angular velocity.
    pub fn body_velocity(&self, body: usize, point_in_body: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        self.links.body_velocity(&self.world, body, point_in_body)
    }

    /// Physics steps since the last reset.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The torso's world orientation (what its IMU reports, noiseless).
    pub fn torso_orientation(&self) -> UnitQuaternion<f64> {
        self.links.body_pose(&self.world, self.links.torso_body).rotation
    }
}

/// What the sensors report of the motors' torques, the joint rates and the IMU: the truth with
/// the configuration's noise, drawn in one order on every engine (torques, rates, gyroscope,
/// accelerometer).
fn measured_with_noise(
    config: &SimConfig,
    rng: &mut SmallRng,
    tau_nm: &[f64],
    dq_radps: &[f64],
    mut imu: ImuReading,
) -> (Vec<f64>, Vec<f64>, ImuReading) {
    let (mut tau, mut dq) = (tau_nm.to_vec(), dq_radps.to_vec());
    add_noise(rng, config.torque_noise_nm, tau.iter_mut());
    add_noise(rng, config.velocity_noise_radps, dq.iter_mut());
    add_noise(rng, config.gyroscope_noise_radps, imu.gyroscope_radps.iter_mut());
    add_noise(rng, config.accelerometer_noise_mps2, imu.accelerometer_mps2.iter_mut());
    (tau, dq, imu)
}

/// Adds zero-mean Gaussian noise of standard deviation `sigma` to each value (none at 0).
fn add_noise<'v>(rng: &mut SmallRng, sigma: f64, values: impl Iterator<Item = &'v mut f64>) {
    if sigma > 0.0 {
        let noise = rand_distr::Normal::new(0.0, sigma).expect("finite noise level");
        for v in values {
            *v += rng.sample(noise);
        }
    }
}

/// The simulator as a robot: a control period is [`DECIMATION`] physics steps, the sensors
/// sampled after each.
impl crate::robot::Robot for Simulator {
    fn kind(&self) -> &'static str {
        "simulation"
    }

    fn state(&mut self) -> crate::robot::RobotState {
        Simulator::state(self).measured
    }

    fn command(&mut self, command: &JointCommand) {
        self.set_command(command.clone());
    }

    fn advance(&mut self, on_sample: &mut dyn FnMut(&crate::robot::RobotState, f64)) {
        self.advance_part(1, on_sample)
    }

    fn splits_period(&self, parts: usize) -> bool {
        parts >= 1 && DECIMATION.is_multiple_of(parts)
    }

    fn advance_part(&mut self, parts: usize, on_sample: &mut dyn FnMut(&crate::robot::RobotState, f64)) {
        for _ in 0..DECIMATION / parts.max(1) {
            self.step();
            let after = Simulator::state(self).measured;
            on_sample(&after, self.config.physics_dt_s);
        }
    }

    fn simulated(&mut self) -> Option<&mut dyn crate::robot::SimulatedRobot> {
        Some(self)
    }
}

impl crate::robot::SimulatedRobot for Simulator {
    fn set_hand_forces(&mut self, forces_world_n: [Vector3<f64>; 2]) {
        Simulator::set_hand_forces(self, forces_world_n[0], forces_world_n[1]);
    }

    fn hand_forces(&self) -> [Vector3<f64>; 2] {
        Simulator::hand_forces(self)
    }

    fn push(&mut self, delta_mps: Vector3<f64>) {
        self.push_base(delta_mps);
    }

    fn reset_standing(&mut self, q: &[f64]) {
        let base = standing_base(&self.model, q, 0.0);
        self.reset(Some((&base, q)));
    }

    fn truth(&mut self) -> crate::robot::GroundTruth {
        let s = Simulator::state(self);
        self.truth_of(&s)
    }
}

impl Simulator {
    /// The ground truth of state `s` (taken of this simulator now), as the UI and Rerun show it.
    pub fn truth_of(&self, s: &SimState) -> crate::robot::GroundTruth {
        crate::robot::GroundTruth {
            body_poses: (0..self.model.bodies.len()).map(|b| self.body_pose(b)).collect(),
            base_linvel_world_mps: s.base_linvel_world_mps,
            hand_forces_world_n: s.hand_forces_world_n,
            hand_points_world_m: s.hand_points_world_m,
            foot_forces_world_n: s.foot_forces_world_n,
            fall_reason: s.fall.reason.map(|r| r.describe()),
            // From the contacts now, like the body poses: only the UI's balance overlay needs it,
            // so it is not computed at every physics step with the rest of `SimState`.
            foot_cops_world_m: self.links.foot_cops(&self.world),
        }
    }

    /// What the UI and Rerun draw: the bodies now, with the truth of `s`.
    pub fn view_of(&self, s: &SimState) -> crate::robot::RobotView {
        let truth = self.truth_of(s);
        crate::robot::RobotView {
            bodies: truth.body_poses.clone(),
            hand_points_world_m: truth.hand_points_world_m,
            truth: Some(truth),
        }
    }
}
