//! `force_balance`: the force-aware model-based balance controller (no learning).
//!
//! Every tick, from measured state only (joints, the torso IMU, the hand-force estimate the loop
//! hands every controller; the simulator's truth only with oracle forces):
//!
//! 1. the feet where they stand, and the stance frame between them (`crate::statics`);
//! 2. the pelvis placed by leg IK so that gravity plus the two hand forces put the centre of
//!    pressure at the middle of the support polygon (a feed-forward centre-of-mass shift, carried
//!    out by the hips and knees with the torso upright), at the commanded height h_cmd (reached at
//!    a bounded rate), feet flat;
//! 3. the joint command: those leg angles and the operator's upper-body targets at the training
//!    gains, with the static holding torques as feed-forward (gravity, the hand loads and the
//!    ground's reaction through each joint: the arms hold their pose under the load,
//!    `tau_ff = tau_g - J^T F`, the knees do not sag at a low h_cmd);
//! 4. com_balance's ankle strategy on top, as feedback on the measured centre of mass against the
//!    stance's (stiffness and damping on the error and its velocity: a capture-point-style damping).

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use super::com_balance::{AnkleStrategy, ComBalanceGains, ComOffset};
use crate::dynamics::{self, Data};
use crate::model::tables::GainSet;
use crate::model::{JointTables, RobotModel};
use crate::sim::JointCommand;
use crate::statics::{StanceModel, StanceRequest};

/// Tuning that the physics does not fix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForceBalanceConfig {
    /// Low-pass on the hand forces the posture follows, s: the posture should not jitter with the
    /// estimate's noise.
    pub force_filter_s: f64,
    /// How fast the pelvis height follows h_cmd, m/s.
    pub height_rate_mps: f64,
    /// Pelvis height range, m (the legs' reach with the feet flat: IK below 0.66 m runs into the
    /// knee limit).
    pub height_range_m: [f64; 2],
    /// Largest pelvis shift over the stance centre, m (x, y).
    pub max_shift_m: [f64; 2],
    /// Forward lean of the pelvis per metre of squat below `lean_from_height_m`, rad/m, and its
    /// largest value: with an upright torso a squat to 0.7 m needs 0.86 rad of ankle flexion,
    /// next to the joint's 0.90 rad limit; leaning 0.3 rad brings it to 0.70.
    pub lean_per_m_rad: f64,
    pub lean_from_height_m: f64,
    pub max_lean_rad: f64,
}

impl Default for ForceBalanceConfig {
    fn default() -> Self {
        ForceBalanceConfig {
            force_filter_s: 0.1,
            height_rate_mps: 0.15,
            height_range_m: [0.66, 1.02],
            max_shift_m: [0.16, 0.10],
            lean_per_m_rad: 1.0,
            lean_from_height_m: 1.0,
            max_lean_rad: 0.3,
        }
    }
}

pub struct ForceBalanceController {
    config: ForceBalanceConfig,
    stance: StanceModel,
    ankle: AnkleStrategy,
    model: RobotModel,
    data: Data,
    imu_body: usize,
    imu_in_body: Isometry3<f64>,
    gains: JointCommand,
    upper_body: Vec<usize>,
    ankles: [[usize; 2]; 2],
    default_q: Vec<f64>,
    forces_n: Option<[Vector3<f64>; 2]>,
    height_m: Option<f64>,
}

impl ForceBalanceController {
    pub fn new(model: &RobotModel, tables: &JointTables) -> ForceBalanceController {
        let index = |n: &str| tables.index(n).expect("H12 ankle joint");
        let imu = model.frame(&tables.frames.imu).expect("IMU frame").clone();
        let mut stance = StanceModel::new(model, tables).expect("the model and tables agree");
        stance.seed_legs(&tables.default_pose());
        ForceBalanceController {
            config: ForceBalanceConfig::default(),
            stance,
            ankle: AnkleStrategy::new(ComBalanceGains::for_mass(model.total_mass_kg())),
            data: Data::new(model),
            imu_body: imu.body,
            imu_in_body: imu.placement,
            gains: JointCommand::hold(&tables.default_pose(), &tables.gains(GainSet::Training)),
            upper_body: tables.groups.upper_body.clone(),
            ankles: [
                [index("left_ankle_pitch_joint"), index("left_ankle_roll_joint")],
                [index("right_ankle_pitch_joint"), index("right_ankle_roll_joint")],
            ],
            default_q: tables.default_pose(),
            model: model.clone(),
            forces_n: None,
            height_m: None,
        }
    }

    pub fn config(&self) -> &ForceBalanceConfig {
        &self.config
    }

    /// The pelvis's orientation from the torso IMU and the joint angles, heading removed, and the
    /// heading (yaw) it had.
    fn tilted_pelvis(&mut self, q: &[f64], imu: &UnitQuaternion<f64>) -> (Isometry3<f64>, f64) {
        dynamics::forward_kinematics(&self.model, &mut self.data, &Isometry3::identity(), q);
        let imu_in_pelvis = (self.data.world_from_body[self.imu_body] * self.imu_in_body).rotation;
        let pelvis = imu * imu_in_pelvis.inverse();
        let (_, _, yaw) = pelvis.euler_angles();
        let tilt = UnitQuaternion::from_euler_angles(0.0, 0.0, -yaw) * pelvis;
        (Isometry3::from_parts(Default::default(), tilt), yaw)
    }
}

impl super::Controller for ForceBalanceController {
    fn name(&self) -> &str {
        "force_balance"
    }

    fn reset(&mut self) {
        self.ankle.reset();
        self.forces_n = None;
        self.height_m = None;
        self.stance.seed_legs(&self.default_q);
    }

    fn tick(&mut self, input: &super::TickInput) -> Result<super::TickOutput, super::ControlError> {
        let dt = super::CONTROL_DT_S;
        let s = &input.sensors;
        let (pelvis, yaw) = self.tilted_pelvis(s.q_rad, &s.imu.orientation);
        let now = self.stance.measure(&pelvis, s.q_rad);
        // The hand forces in the stance frame, low-passed.
        let to_stance = (UnitQuaternion::from_euler_angles(0.0, 0.0, yaw) * now.world_from_stance.rotation).inverse();
        let measured = input.hand_forces_world_n.map(|f| to_stance * f);
        let finite = measured.iter().all(|f| f.iter().all(|v| v.is_finite()));
        let alpha = dt / (self.config.force_filter_s + dt);
        let forces = match (self.forces_n, finite) {
            (Some(mut y), true) => {
                for (y, x) in y.iter_mut().zip(&measured) {
                    *y += alpha * (x - *y);
                }
                y
            }
            (Some(y), false) => y,
            (None, true) => measured,
            (None, false) => [Vector3::zeros(); 2],
        };
        self.forces_n = Some(forces);
        // The pelvis height follows h_cmd at a bounded rate, from where it stands.
        let [lo, hi] = self.config.height_range_m;
        let goal = input.targets.base_height_m.clamp(lo, hi);
        let height = self.height_m.unwrap_or(now.pelvis_height_m.clamp(lo, hi));
        let step = self.config.height_rate_mps * dt;
        let height = height + (goal - height).clamp(-step, step);
        self.height_m = Some(height);

        let [mx, my] = self.config.max_shift_m;
        let request = StanceRequest {
            upper_body_rad: &input.targets.upper_body_rad,
            hand_forces_n: forces,
            pelvis_height_m: height,
            pelvis_pitch_rad: (self.config.lean_per_m_rad * (self.config.lean_from_height_m - height))
                .clamp(0.0, self.config.max_lean_rad),
            cop_target_m: Vector2::zeros(),
            max_shift_m: Vector2::new(mx, my),
        };
        let stance = self.stance.solve(&request, &now.feet);

        // Feedback: the measured centre of mass (the robot as it stands, tilt from the IMU)
        // against the stance's.
        let offset = ComOffset { offset_m: (now.com_m - stance.com_m).xy(), com_height_m: stance.com_m.z };
        let [pitch, roll] = self.ankle.torques(&offset, dt);

        let mut command = self.gains.clone();
        command.q_target_rad.clone_from(&stance.q_rad);
        for (&j, &q) in self.upper_body.iter().zip(&input.targets.upper_body_rad) {
            command.q_target_rad[j] = q;
        }
        command.tau_ff_nm.clone_from(&stance.tau_nm);
        for [p, r] in self.ankles {
            command.tau_ff_nm[p] += pitch;
            command.tau_ff_nm[r] += roll;
        }
        Ok(super::TickOutput { command, ..Default::default() })
    }
}

