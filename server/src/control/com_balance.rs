//! `com_balance`: the model-based balance baseline (no learning).
//!
//! The joint PD holds the default pose (any upper-body targets the operator sets), and an ankle
//! strategy feeds the centre of mass's horizontal offset from the middle of the feet, and its
//! velocity, back into ankle pitch and roll torques. The centre of mass comes from the dynamics
//! module with the measured joint angles and the torso IMU's orientation, so the same controller
//! runs on the real robot.
//!
//! Why it is needed: plain PD at the paper's gains cannot hold the H12 up. Tipping by a small
//! angle moves the centre of mass by h theta, which gravity turns into m g h theta of torque about
//! the ankles (about 650 N m per rad), while the ankles' PD resists with 2 x 60 N m per rad.

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector2, Vector3};

use crate::dynamics::{self, Data};
use crate::model::{JointTables, RobotModel};

/// Gains of the ankle strategy, summed over both ankles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ComBalanceGains {
    /// Ankle torque per metre of centre-of-mass offset, N m/m.
    pub stiffness_nm_per_m: f64,
    /// Ankle torque per m/s of centre-of-mass velocity, N m s/m.
    pub damping_nms_per_m: f64,
    /// Low-pass time constant of the velocity estimate, s.
    pub velocity_filter_s: f64,
}

impl ComBalanceGains {
    /// For a robot of `mass_kg`: twice the gravity stiffness m g (so the net stiffness is m g),
    /// and damping for a damping ratio of about 0.7 of the inverted pendulum about the ankles.
    pub fn for_mass(mass_kg: f64) -> ComBalanceGains {
        let mg = mass_kg * crate::model::STANDARD_GRAVITY_MPS2;
        let height_m = 1.0;
        let net = mg;
        let inertia = mass_kg * height_m * height_m;
        ComBalanceGains {
            stiffness_nm_per_m: 2.0 * mg,
            damping_nms_per_m: 2.0 * 0.7 * (net * inertia).sqrt() / height_m,
            velocity_filter_s: 0.04,
        }
    }
}

/// The centre of mass relative to the middle of the soles, in the heading frame (x forward,
/// y left, z up; yaw of the pelvis removed), m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ComOffset {
    /// Horizontal offset of the centre of mass from the soles' midpoint (x forward, y left), m.
    pub offset_m: Vector2<f64>,
    /// Height of the centre of mass above the soles' midpoint, m.
    pub com_height_m: f64,
}

/// Computes the centre of mass's offset from the joint angles and the torso IMU's orientation.
#[derive(Clone, Debug)]
pub struct ComEstimator {
    model: RobotModel,
    data: Data,
    imu_body: usize,
    imu_in_body: Isometry3<f64>,
    soles: [(usize, Vector3<f64>); 2],
}

impl ComEstimator {
    /// An estimator for `model`: the IMU frame named in `tables`, and the centres of the ankle-roll
    /// links' collision shapes as the soles.
    pub fn new(model: &RobotModel, tables: &JointTables) -> ComEstimator {
        let imu = model.frame(&tables.frames.imu).expect("IMU frame").clone();
        // The middle of each sole's outline, in its foot frame: the feet's collision shapes'
        // centre, or the ankle-roll frame's origin if the model has none.
        let sole = |name: &str| {
            let body = model.body_index(name).expect("foot body");
            let shapes = &model.bodies[body].collisions;
            let centre = if shapes.is_empty() {
                Vector3::zeros()
            } else {
                shapes.iter().map(|s| s.origin.translation.vector).sum::<Vector3<f64>>() / shapes.len() as f64
            };
            (body, centre)
        };
        ComEstimator {
            data: Data::new(model),
            imu_body: imu.body,
            imu_in_body: imu.placement,
            soles: [sole("left_ankle_roll_link"), sole("right_ankle_roll_link")],
            model: model.clone(),
        }
    }

    /// The centre of mass's offset for joint angles `q` (rad) and the torso IMU's world
    /// orientation: kinematics with the pelvis tilted as the IMU says, heading removed.
    pub fn offset(&mut self, q: &[f64], imu_orientation: &UnitQuaternion<f64>) -> ComOffset {
        // Pelvis orientation from the IMU: run kinematics with an identity base, then rotate so
        // the IMU frame gets the measured orientation.
        dynamics::forward_kinematics(&self.model, &mut self.data, &Isometry3::identity(), q);
        let imu_in_pelvis = (self.data.world_from_body[self.imu_body] * self.imu_in_body).rotation;
        let pelvis = imu_orientation * imu_in_pelvis.inverse();
        // Remove the heading: offsets are wanted along the robot's forward and left axes.
        let (_, _, yaw) = pelvis.euler_angles();
        let tilt_only = UnitQuaternion::from_euler_angles(0.0, 0.0, -yaw) * pelvis;
        let base = Isometry3::from_parts(Default::default(), tilt_only);
        dynamics::forward_kinematics(&self.model, &mut self.data, &base, q);
        let (_, com) = dynamics::center_of_mass(&self.model, &self.data);
        let mid = self
            .soles
            .iter()
            .map(|(body, point)| (self.data.world_from_body[*body] * Point3::from(*point)).coords)
            .sum::<Vector3<f64>>()
            / 2.0;
        ComOffset { offset_m: Vector2::new(com.x - mid.x, com.y - mid.y), com_height_m: com.z - mid.z }
    }
}

/// The ankle strategy's state: the filtered offset velocity.
#[derive(Clone, Debug)]
pub struct AnkleStrategy {
    /// The stiffness, damping and velocity filter in use.
    pub gains: ComBalanceGains,
    previous: Option<Vector2<f64>>,
    velocity: Vector2<f64>,
}

impl AnkleStrategy {
    /// A strategy with `gains` and no velocity history.
    pub fn new(gains: ComBalanceGains) -> AnkleStrategy {
        AnkleStrategy { gains, previous: None, velocity: Vector2::zeros() }
    }

    /// Forget the previous offset and the filtered velocity (after a reset or a switch).
    pub fn reset(&mut self) {
        self.previous = None;
        self.velocity = Vector2::zeros();
    }

    /// Ankle (pitch, roll) torque for each ankle, N m, from the offset measured every `dt_s`.
    pub fn torques(&mut self, offset: &ComOffset, dt_s: f64) -> [f64; 2] {
        let e = offset.offset_m;
        if let Some(previous) = self.previous {
            let raw = (e - previous) / dt_s;
            let alpha = dt_s / (self.gains.velocity_filter_s + dt_s);
            self.velocity += alpha * (raw - self.velocity);
        }
        self.previous = Some(e);
        let u = e * self.gains.stiffness_nm_per_m + self.velocity * self.gains.damping_nms_per_m;
        // Centre of mass ahead (+x): push the toes down, a positive pitch torque on the foot
        // about +y; to the left (+y): press the left edges down, a negative roll torque about +x.
        [u.x / 2.0, -u.y / 2.0]
    }
}

/// The baseline as a [`Controller`](super::Controller): default-pose PD at the training gains,
/// the operator's upper-body targets, and the ankle strategy on top.
pub struct ComBalanceController {
    com: ComEstimator,
    ankle: AnkleStrategy,
    base: crate::robot::JointCommand,
    upper_body: Vec<usize>,
    ankles: [[usize; 2]; 2],
}

impl ComBalanceController {
    /// The baseline for `model`: default-pose PD, and ankle gains from the model's total mass
    /// ([`ComBalanceGains::for_mass`]).
    pub fn new(model: &RobotModel, tables: &JointTables) -> ComBalanceController {
        let index = |n: &str| tables.index(n).expect("H12 ankle joint");
        ComBalanceController {
            com: ComEstimator::new(model, tables),
            ankle: AnkleStrategy::new(ComBalanceGains::for_mass(model.total_mass_kg())),
            base: crate::robot::JointCommand::default_pose(tables),
            upper_body: tables.groups.upper_body.clone(),
            ankles: [
                [index("left_ankle_pitch_joint"), index("left_ankle_roll_joint")],
                [index("right_ankle_pitch_joint"), index("right_ankle_roll_joint")],
            ],
        }
    }
}

impl super::Controller for ComBalanceController {
    fn name(&self) -> &str {
        "com_balance"
    }

    fn reset(&mut self) {
        self.ankle.reset();
    }

    fn tick(&mut self, input: &super::TickInput) -> Result<super::TickOutput, super::ControlError> {
        let s = input.state;
        let offset = self.com.offset(&s.q_rad, &s.imu.orientation);
        let [pitch, roll] = self.ankle.torques(&offset, super::CONTROL_DT_S);
        let mut command = self.base.clone();
        for (&j, &q) in self.upper_body.iter().zip(&input.targets.upper_body_rad) {
            command.q_target_rad[j] = q;
        }
        for [p, r] in self.ankles {
            command.tau_ff_nm[p] = pitch;
            command.tau_ff_nm[r] = roll;
        }
        Ok(super::TickOutput { command, ..Default::default() })
    }
}
