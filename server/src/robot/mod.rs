//! The robot as the control side sees it, whichever backend is behind it: the simulator
//! (a [`crate::sim::PhysicsEngine`]) or a real H1_2 over Unitree's DDS interface
//! ([`crate::unitree::DdsRobot`]).
//!
//! [`RobotState`] is what a real H1_2 reports (per motor q, q̇, τ_est in motor order, the torso
//! IMU, a tick); [`JointCommand`] is what its motors take (per motor q*, q̇*, kp, kd, τ_ff, the
//! fields of LowCmd's MotorCmd). [`Robot`] reads the one, writes the other and advances time.
//! What only a simulator can do (hand forces, pushes, resets, ground truth) is behind
//! [`SimulatedRobot`], which a backend may offer through [`Robot::simulated`].

pub mod kinematics;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use crate::model::JointTables;
use crate::model::tables::GainSet;
use crate::model::tables::Gains;

/// The torso IMU (`imu_link`), as Unitree's LowState reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuReading {
    /// Orientation of the IMU frame in the world.
    pub orientation: UnitQuaternion<f64>,
    /// Angular velocity in the IMU frame, rad/s.
    pub gyroscope_radps: Vector3<f64>,
    /// Specific force in the IMU frame, m/s^2 (at rest: +9.81 along the frame's up).
    pub accelerometer_mps2: Vector3<f64>,
}

impl ImuReading {
    /// What the IMU of a robot at rest and level reads: identity orientation, no rotation, and
    /// +9.81 m/s^2 up on the accelerometer.
    pub fn level() -> ImuReading {
        ImuReading {
            orientation: UnitQuaternion::identity(),
            gyroscope_radps: Vector3::zeros(),
            accelerometer_mps2: Vector3::new(0.0, 0.0, crate::model::STANDARD_GRAVITY_MPS2),
        }
    }
}

/// What the joints are told: PD targets, gains and a feed-forward torque per motor (motor
/// order, the same fields as Unitree's LowCmd motor command). Each motor applies
/// `tau = kp (q* - q) + kd (dq* - dq) + tau_ff`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JointCommand {
    /// Position targets q*, rad.
    pub q_target_rad: Vec<f64>,
    /// Velocity targets q̇*, rad/s.
    pub dq_target_radps: Vec<f64>,
    /// Stiffness gains, N m/rad.
    pub kp: Vec<f64>,
    /// Damping gains, N m s/rad.
    pub kd: Vec<f64>,
    /// Feed-forward torques, N m.
    pub tau_ff_nm: Vec<f64>,
}

impl JointCommand {
    /// Hold `q` with the given gains.
    pub fn hold(q: &[f64], gains: &[Gains]) -> JointCommand {
        JointCommand {
            q_target_rad: q.to_vec(),
            dq_target_radps: vec![0.0; q.len()],
            kp: gains.iter().map(|g| g.kp).collect(),
            kd: gains.iter().map(|g| g.kd).collect(),
            tau_ff_nm: vec![0.0; q.len()],
        }
    }

    /// The default pose at the paper's training gains.
    pub fn default_pose(tables: &JointTables) -> JointCommand {
        JointCommand::hold(&tables.default_pose(), &tables.gains(GainSet::Training))
    }

    /// Motors limp: no stiffness, no damping, no torque (at `q`, which is then only informative).
    pub fn zero_torque(q: &[f64]) -> JointCommand {
        let n = q.len();
        JointCommand {
            q_target_rad: q.to_vec(),
            dq_target_radps: vec![0.0; n],
            kp: vec![0.0; n],
            kd: vec![0.0; n],
            tau_ff_nm: vec![0.0; n],
        }
    }

    /// Damping only (`kp` 0, `kd` per motor): the safe state of a real robot, which then sinks
    /// slowly instead of falling at full speed or fighting a fault.
    pub fn damping(q: &[f64], kd: f64) -> JointCommand {
        JointCommand { kd: vec![kd; q.len()], ..JointCommand::zero_torque(q) }
    }

    /// True when every target, gain and torque is finite (no NaN or infinity reaches the motors).
    pub fn is_finite(&self) -> bool {
        self.q_target_rad
            .iter()
            .chain(&self.dq_target_radps)
            .chain(&self.kp)
            .chain(&self.kd)
            .chain(&self.tau_ff_nm)
            .all(|v| v.is_finite())
    }
}

/// What the robot measured at one instant (motor order): the one declaration of the measured
/// state, which the estimators, the controllers and training read (as Pinocchio's algorithms
/// read one `Data`). What only a simulator knows stays apart ([`GroundTruth`],
/// [`crate::sim::SimState`]'s truth fields).
#[derive(Clone, Debug, PartialEq)]
pub struct RobotState {
    /// The backend's clock: simulated time, or the robot's tick (ms) since it started, s.
    pub time_s: f64,
    /// Joint angles q, rad.
    pub q_rad: Vec<f64>,
    /// Joint rates q̇, rad/s.
    pub dq_radps: Vec<f64>,
    /// The measured joint torques (on a real H1_2 the motors' `tau_est`), N m.
    pub tau_measured_nm: Vec<f64>,
    /// The torso IMU.
    pub imu: ImuReading,
}

impl RobotState {
    /// A robot at rest with joint angles `q`, level, at time 0 (before any measurement arrives).
    pub fn at_rest(q: Vec<f64>) -> RobotState {
        let n = q.len();
        RobotState {
            time_s: 0.0,
            q_rad: q,
            dq_radps: vec![0.0; n],
            tau_measured_nm: vec![0.0; n],
            imu: ImuReading::level(),
        }
    }
}

/// What only a simulator knows: where everything really is, for the UI's truth panels.
#[derive(Clone, Debug)]
pub struct GroundTruth {
    /// World pose of every model body, model order.
    pub body_poses: Vec<Isometry3<f64>>,
    /// The pelvis origin's linear velocity, world frame, m/s.
    pub base_linvel_world_mps: Vector3<f64>,
    /// The forces acting at the left and right hand points, world frame, N.
    pub hand_forces_world_n: [Vector3<f64>; 2],
    /// Where the left and right hand points are, world frame, m.
    pub hand_points_world_m: [Vector3<f64>; 2],
    /// The ground's total contact force on the left and right foot, world frame, N.
    pub foot_forces_world_n: [Vector3<f64>; 2],
    /// Each foot's centre of pressure, where it touches the ground, world frame, m.
    pub foot_cops_world_m: [Option<Vector3<f64>>; 2],
    /// Why the robot counts as fallen, in words, if it does (the evaluation's definition).
    pub fall_reason: Option<String>,
}

/// What the UI and Rerun draw of the robot: its bodies (in simulation where they are, on a real
/// robot where its measurement puts them, see [`kinematics`]) and the truth where there is one.
#[derive(Clone, Debug)]
pub struct RobotView {
    /// World pose of every model body, model order.
    pub bodies: Vec<Isometry3<f64>>,
    /// Where the left and right hand points are, world frame, m.
    pub hand_points_world_m: [Vector3<f64>; 2],
    /// The simulator's ground truth; `None` on a real robot.
    pub truth: Option<GroundTruth>,
}

impl RobotView {
    /// The torso's tilt from upright, degrees (of the torso body, so on both backends).
    pub fn torso_tilt_deg(&self) -> f64 {
        let tables = JointTables::h12();
        let model = crate::model::urdf::h12();
        let torso = model.body_index(&tables.frames.torso).unwrap_or(0);
        let up = self.bodies[torso].rotation * Vector3::z();
        up.z.clamp(-1.0, 1.0).acos().to_degrees()
    }
}

/// A robot the control loop drives: a control period is `state` → the controller → `command` →
/// `advance` (see [`crate::closed_loop::control_period`]).
///
/// One period on the simulator through this trait alone (a real robot's
/// [`crate::unitree::DdsRobot`] is driven the same way):
///
/// ```rust
/// use fame::robot::{JointCommand, Robot};
///
/// // Any backend: read the state, command the motors, move one control period on.
/// fn one_period(robot: &mut dyn Robot, command: &JointCommand) -> (f64, usize) {
///     let before = robot.state();
///     robot.command(command);
///     let mut samples = 0;
///     robot.advance(&mut |_sample, _dt_s| samples += 1);
///     (robot.state().time_s - before.time_s, samples)
/// }
///
/// let mut sim = fame::sim::Physics::Rapier.open(fame::sim::SimConfig::default())?;
/// let command = JointCommand::default_pose(fame::model::JointTables::h12());
/// let (elapsed_s, samples) = one_period(sim.as_mut(), &command);
/// // 50 Hz control: 0.02 s, one sensor sample per 5 ms physics step.
/// assert!((elapsed_s - 0.02).abs() < 1e-9);
/// assert_eq!(samples, fame::sim::DECIMATION);
/// # Ok::<(), fame::sim::EngineError>(())
/// ```
pub trait Robot: Send {
    /// `"simulation"` or the real robot's interface, for the UI.
    fn kind(&self) -> &'static str;
    /// The latest measured state.
    fn state(&mut self) -> RobotState;
    /// The command the motors follow from now on.
    fn command(&mut self, command: &JointCommand);
    /// Moves one control period on (simulation: the physics steps; a real robot: the states
    /// that arrived meanwhile), handing each sensor sample on the way to `on_sample` with the
    /// time since the previous one, s.
    fn advance(&mut self, on_sample: &mut dyn FnMut(&RobotState, f64));
    /// Whether the robot can move a control period on in `parts` equal shares (for policies
    /// faster than 50 Hz); a real robot's loop runs whole periods.
    fn splits_period(&self, parts: usize) -> bool {
        parts == 1
    }
    /// Moves `1 / parts` of a control period on (see [`Robot::splits_period`]).
    fn advance_part(&mut self, parts: usize, on_sample: &mut dyn FnMut(&RobotState, f64)) {
        debug_assert!(self.splits_period(parts), "{} cannot split a period into {parts}", self.kind());
        self.advance(on_sample)
    }
    /// The simulator's own abilities, where this is one.
    fn simulated(&mut self) -> Option<&mut dyn SimulatedRobot> {
        None
    }
    /// The safety supervisor between the controller and the motors, where the robot is real.
    fn supervisor(&mut self) -> Option<&mut dyn Supervised> {
        None
    }
}

/// What the operator asks of a real robot's safety supervisor.
#[derive(Clone, Debug, PartialEq)]
pub enum OperatorRequest {
    /// Hand the motors to the controller (from `hold` only).
    Start,
    /// Damping now, latched, with the reason.
    Damp(String),
    /// From damping back to the soft move to the default pose (with a valid state only).
    Rearm,
}

/// The supervisor's state, for the UI.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SafetyStatus {
    /// `waiting_for_state`, `zero_torque`, `soft_move`, `hold`, `running`, `damping`.
    pub state: &'static str,
    /// Why the supervisor is in this state (damping's reason, the soft move's progress).
    pub detail: String,
    /// Valid states received, and those dropped for a bad CRC.
    pub states: u64,
    /// State messages dropped for a bad CRC.
    pub crc_errors: u64,
    /// Time since the last valid state, ms (none before the first).
    pub state_age_ms: Option<f64>,
}

/// A robot whose motors a safety supervisor guards.
pub trait Supervised {
    /// Asks the supervisor for `request`; the error says why it was refused.
    fn request(&mut self, request: OperatorRequest) -> Result<(), String>;
    /// The supervisor's state now.
    fn status(&self) -> SafetyStatus;
}

/// What only a simulated robot can do.
pub trait SimulatedRobot {
    /// World-frame forces at the left and right hand points, N (held until changed). The
    /// simulator is their one owner: whoever shows them reads them back ([`Self::hand_forces`]).
    fn set_hand_forces(&mut self, forces_world_n: [Vector3<f64>; 2]);
    /// The forces acting at the hand points now, world frame, N (the truth the estimate is
    /// judged against).
    fn hand_forces(&self) -> [Vector3<f64>; 2];
    /// Adds to the pelvis's linear velocity (a push).
    fn push(&mut self, delta_mps: Vector3<f64>);
    /// Stands the robot at rest with joint angles `q`, soles on the ground.
    fn reset_standing(&mut self, q: &[f64]);
    /// The ground truth now ([`GroundTruth`]): body poses, base velocity, hand and foot forces,
    /// and why the robot has fallen if it has.
    fn truth(&mut self) -> GroundTruth;
}

/// The view of a robot after a control period: the simulator's truth, or the estimate from
/// the measured state.
pub fn view_of(robot: &mut dyn Robot, measured: &RobotState) -> RobotView {
    match robot.simulated() {
        Some(sim) => {
            let truth = sim.truth();
            RobotView {
                bodies: truth.body_poses.clone(),
                hand_points_world_m: truth.hand_points_world_m,
                truth: Some(truth),
            }
        }
        None => {
            let model = crate::model::urdf::h12();
            let tables = JointTables::h12();
            let bodies = kinematics::estimated_body_poses(model, tables, measured);
            let hand_points_world_m = kinematics::hand_points(model, tables, &bodies);
            RobotView { bodies, hand_points_world_m, truth: None }
        }
    }
}
