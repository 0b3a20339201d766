//! What the simulated robot's sensors read, and the ground truth beside it.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use super::build::{Links, World};
use crate::model::Frame;
use crate::robot::{ImuReading, RobotState};

/// Why the robot counts as fallen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FallReason {
    /// The pelvis dropped below [`FALL_PELVIS_HEIGHT_M`].
    PelvisLow,
    /// The torso tilted more than [`FALL_TILT_RAD`] from upright.
    TorsoTilt,
    /// Something other than a foot touches the ground.
    NonFootContact,
    /// The physics engine's accelerations went out of bounds (MuJoCo's bad-acceleration
    /// warning): what followed is not physics, so the trial counts as fallen.
    SimulationDiverged,
}

impl FallReason {
    /// In words, for people (the UI, the logs).
    pub fn describe(&self) -> String {
        match self {
            FallReason::PelvisLow => format!("pelvis below {FALL_PELVIS_HEIGHT_M} m"),
            FallReason::TorsoTilt => format!("torso tilted past {:.0}°", FALL_TILT_RAD.to_degrees()),
            FallReason::NonFootContact => "a body other than the feet touched the ground".into(),
            FallReason::SimulationDiverged => "the physics engine diverged".into(),
        }
    }
}

/// The evaluation's definition of fallen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FallStatus {
    /// Whether the robot counts as fallen.
    pub fallen: bool,
    /// The first reason that applies.
    pub reason: Option<FallReason>,
}

/// Below this the pelvis is down: the lowest commanded base height of the paper's protocol is
/// 0.7 m, a standing H12's pelvis is at about 1.0 m.
pub const FALL_PELVIS_HEIGHT_M: f64 = 0.5;
/// Beyond this tilt of the torso's up axis from the vertical, the robot is not upright (60°).
pub const FALL_TILT_RAD: f64 = std::f64::consts::FRAC_PI_3;

/// The fall detector from the pelvis height (m), the torso's up axis (world) and whether
/// anything but a foot touches the ground.
pub fn fall_status(pelvis_height_m: f64, torso_up_world: Vector3<f64>, non_foot_contact: bool) -> FallStatus {
    let reason = if non_foot_contact {
        Some(FallReason::NonFootContact)
    } else if pelvis_height_m < FALL_PELVIS_HEIGHT_M {
        Some(FallReason::PelvisLow)
    } else if torso_up_world.z < FALL_TILT_RAD.cos() {
        Some(FallReason::TorsoTilt)
    } else {
        None
    };
    FallStatus { fallen: reason.is_some(), reason }
}

/// What the sensors read after a physics step, and the ground truth beside it (motor order for
/// joints). The measured part is the robot interface's own [`RobotState`], as a real H1_2 would
/// report it; the fields after it are what only a simulator knows.
#[derive(Clone, Debug, PartialEq)]
pub struct SimState {
    /// What the sensors report: joint rates, torques and the IMU with the configured noise.
    pub measured: RobotState,
    /// Ground truth: the joint rates.
    pub dq_true_radps: Vec<f64>,
    /// Ground truth: the torques applied (the measured ones without their noise), N m.
    pub tau_applied_nm: Vec<f64>,
    /// Ground truth: the pelvis's pose in the world.
    pub base_pose: Isometry3<f64>,
    /// Ground truth: the pelvis frame origin's velocity, world frame, m/s.
    pub base_linvel_world_mps: Vector3<f64>,
    /// Ground truth: the pelvis's angular velocity, world frame, rad/s.
    pub base_angvel_world_radps: Vector3<f64>,
    /// Ground reaction force on the left and right foot, world frame.
    pub foot_forces_world_n: [Vector3<f64>; 2],
    /// Ground truth: the forces applied at the hand points, world frame.
    pub hand_forces_world_n: [Vector3<f64>; 2],
    /// Ground truth: where the hand points are, world frame, m.
    pub hand_points_world_m: [Vector3<f64>; 2],
    /// The fall detector's verdict after the step.
    pub fall: FallStatus,
}

/// The IMU needs the previous step's velocity for its accelerometer.
#[derive(Clone, Debug)]
pub struct SensorMemory {
    imu_frame: Frame,
    previous_velocity: Option<Vector3<f64>>,
    pub imu: ImuReading,
}

impl SensorMemory {
    pub fn new(imu_frame: Frame) -> SensorMemory {
        SensorMemory {
            imu_frame,
            previous_velocity: None,
            imu: ImuReading {
                orientation: UnitQuaternion::identity(),
                gyroscope_radps: Vector3::zeros(),
                accelerometer_mps2: Vector3::zeros(),
            },
        }
    }

    pub fn forget_velocity(&mut self) {
        self.previous_velocity = None;
    }

    pub fn update(&mut self, world: &World, links: &Links, dt_s: f64, gravity: &Vector3<f64>) {
        let body = self.imu_body();
        let body_pose = links.body_pose(world, body);
        let (velocity, angular) = links.body_velocity(world, body, &self.imu_point_in_body());
        self.update_with(&body_pose, velocity, angular, dt_s, gravity);
    }

    /// The IMU's body, which any engine reads the pose and velocities of for [`Self::update_with`].
    pub fn imu_body(&self) -> usize {
        self.imu_frame.body
    }

    /// The IMU's position in its body, m.
    pub fn imu_point_in_body(&self) -> Vector3<f64> {
        self.imu_frame.placement.translation.vector
    }

    /// The IMU's readings from its body's pose, the world velocity of the IMU's point and the
    /// body's angular velocity (world frame), after a step of `dt_s`.
    pub fn update_with(
        &mut self,
        body_pose: &Isometry3<f64>,
        velocity: Vector3<f64>,
        angular: Vector3<f64>,
        dt_s: f64,
        gravity: &Vector3<f64>,
    ) {
        let pose = body_pose * self.imu_frame.placement;
        let acceleration = match self.previous_velocity {
            Some(previous) => (velocity - previous) / dt_s,
            None => Vector3::zeros(),
        };
        self.previous_velocity = Some(velocity);
        let to_imu = pose.rotation.inverse();
        self.imu = ImuReading {
            orientation: pose.rotation,
            gyroscope_radps: to_imu * angular,
            accelerometer_mps2: to_imu * (acceleration - gravity),
        };
    }
}
