//! `force_balance`: the force-aware model-based balance controller (no learning).
//!
//! Every tick, from measured state only (joints, the torso IMU, the hand-force estimate the loop
//! hands every controller; the simulator's truth only with oracle forces):
//!
//! 1. the feet where they stand, and the stance frame between them (`crate::statics`); the legs
//!    hold the feet's placement taken on the first tick (re-taken only when a foot has clearly
//!    moved);
//! 2. the pelvis placed by leg IK so that gravity plus the two hand forces put the centre of
//!    pressure at the middle of the support polygon (a feed-forward centre-of-mass shift, carried
//!    out by the hips and knees with the torso upright), at the commanded height h_cmd (reached at
//!    a bounded rate), feet flat;
//! 3. the joint command: those leg angles and the operator's upper-body targets at the training
//!    gains, with the static holding torques as feed-forward (gravity, the hand loads and the
//!    ground's reaction through each joint: the arms hold their pose under the load,
//!    `tau_ff = tau_g - J^T F`, the knees do not sag at a low h_cmd);
//! 4. com_balance's ankle strategy on top, as feedback on the measured centre of mass against the
//!    stance's (stiffness and damping on the error and its velocity), bounded so that the centre
//!    of pressure stays inside the support polygon, each ankle taking what its own sole can and
//!    the hips the rest (the hip strategy).

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use super::com_balance::{AnkleStrategy, ComBalanceGains, ComOffset};
use crate::dynamics::{self, Data};
use crate::model::STANDARD_GRAVITY_MPS2;
use crate::model::tables::GainSet;
use crate::model::{JointTables, RobotModel};
use crate::robot::JointCommand;
use crate::statics::{self, StanceModel, StanceRequest};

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
    /// Pelvis height below which the forward lean starts, m.
    pub lean_from_height_m: f64,
    /// Largest forward lean of the pelvis, rad.
    pub max_lean_rad: f64,
    /// How far the ankle feedback may move each foot's centre of pressure from where the statics
    /// puts it (pitch: along the sole, roll: across it), m: the sole's half-length and half-width
    /// less a margin.
    pub ankle_lever_m: [f64; 2],
    /// How close the feedback may bring the centre of pressure to the support polygon's edge, m.
    pub cop_margin_m: f64,
    /// No memory of the past but the ankle feedback's velocity estimate: the hand forces as
    /// measured (no low-pass), the pelvis height at h_cmd (no ramp) and the feet where they are
    /// (no held placement). For labelling a student whose observation shows none of that state
    /// (distillation, `[distill] expert_memoryless`); off for control.
    pub memoryless: bool,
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
            ankle_lever_m: [0.10, 0.025],
            cop_margin_m: 0.03,
            memoryless: false,
        }
    }
}

/// The force-aware baseline as a [`Controller`](super::Controller): stance statics, leg IK for the
/// pelvis, static feed-forward torques and the ankle strategy on top (see the module docs).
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
    /// Hip pitch and roll, left and right.
    hips: [[usize; 2]; 2],
    default_q: Vec<f64>,
    forces_n: Option<[Vector3<f64>; 2]>,
    height_m: Option<f64>,
    /// The feet's placement in the stance frame that the legs hold.
    feet_m: Option<[Isometry3<f64>; 2]>,
}

/// Whether a foot is further than 8 cm or 0.3 rad from its held placement (each foot against
/// the held one, both in the stance frame of the moment).
fn feet_moved(held: &[Isometry3<f64>; 2], now: &[Isometry3<f64>; 2]) -> bool {
    held.iter().zip(now).any(|(a, b)| {
        let d = a.inverse() * b;
        d.translation.vector.norm() > 0.08 || d.rotation.angle() > 0.3
    })
}

impl ForceBalanceController {
    /// The controller for `model` with `ForceBalanceConfig::default()`, training gains and the legs
    /// seeded at the default pose.
    pub fn new(model: &RobotModel, tables: &JointTables) -> ForceBalanceController {
        let index = |n: &str| tables.index(n).expect("H12 leg joint");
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
            hips: [
                [index("left_hip_pitch_joint"), index("left_hip_roll_joint")],
                [index("right_hip_pitch_joint"), index("right_hip_roll_joint")],
            ],
            default_q: tables.default_pose(),
            model: model.clone(),
            forces_n: None,
            height_m: None,
            feet_m: None,
        }
    }

    /// The tuning in use.
    pub fn config(&self) -> &ForceBalanceConfig {
        &self.config
    }

    /// The same controller with `config` instead of its tuning.
    pub fn with_config(mut self, config: ForceBalanceConfig) -> ForceBalanceController {
        self.config = config;
        self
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
        self.feet_m = None;
        self.stance.seed_legs(&self.default_q);
    }

    fn tick(&mut self, input: &super::TickInput) -> Result<super::TickOutput, super::ControlError> {
        let dt = super::CONTROL_DT_S;
        let s = input.state;
        let (pelvis, yaw) = self.tilted_pelvis(&s.q_rad, &s.imu.orientation);
        let now = self.stance.measure(&pelvis, &s.q_rad);
        // The hand forces in the stance frame, low-passed.
        let to_stance = (UnitQuaternion::from_euler_angles(0.0, 0.0, yaw) * now.world_from_stance.rotation).inverse();
        let measured = input.hand_forces_world_n.map(|f| to_stance * f);
        let finite = measured.iter().all(|f| f.iter().all(|v| v.is_finite()));
        let alpha = dt / (self.config.force_filter_s + dt);
        let forces = match (self.forces_n, finite) {
            _ if self.config.memoryless && finite => measured,
            (Some(mut y), true) => {
                for (y, x) in y.iter_mut().zip(&measured) {
                    *y += alpha * (x - *y);
                }
                y
            }
            (Some(y), false) => y,
            // From zero: the first estimate comes before the estimator has a history.
            (None, true) => measured.map(|x| alpha * x),
            (None, false) => [Vector3::zeros(); 2],
        };
        self.forces_n = Some(forces);
        // The pelvis height follows h_cmd at a bounded rate, from where it stands.
        let [lo, hi] = self.config.height_range_m;
        let goal = input.targets.base_height_m.clamp(lo, hi);
        let height = self.height_m.unwrap_or(now.pelvis_height_m.clamp(lo, hi));
        let step = self.config.height_rate_mps * dt;
        let height = if self.config.memoryless { goal } else { height + (goal - height).clamp(-step, step) };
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
        // The feet where they were taken (a slipping or lifting foot is pulled back instead of
        // followed: following it would leave the leg without stiffness), unless they have clearly
        // moved.
        let feet = match self.feet_m {
            Some(feet) if !self.config.memoryless && !feet_moved(&feet, &now.feet) => feet,
            _ => {
                self.feet_m = Some(now.feet);
                now.feet
            }
        };
        let stance = self.stance.solve(&request, &feet);

        // Feedback: the measured centre of mass (the robot as it stands, tilt from the IMU)
        // against the stance's.
        let offset = ComOffset { offset_m: (now.com_m - stance.com_m).xy(), com_height_m: stance.com_m.z };
        let [pitch, roll] = self.ankle.torques(&offset, dt);
        // The feed-forward holds the stance with the centre of pressure at its target; the
        // feedback moves it from there by u / W, and may not move it out of the support polygon
        // (less a margin), or a foot lifts and the robot spins on the other.
        let weight = self.stance.mass_kg() * STANDARD_GRAVITY_MPS2 - forces[0].z - forces[1].z;
        let (lo, hi) = statics::support_box(&feet, self.config.cop_margin_m);
        let [pitch, roll] = if weight > 1.0 && stance.cop_m.iter().all(|v| v.is_finite()) {
            let u = Vector2::new(2.0 * pitch, -2.0 * roll);
            let cop = (stance.cop_m + u / weight).sup(&lo).inf(&hi);
            let u = weight * (cop - stance.cop_m);
            [u.x / 2.0, -u.y / 2.0]
        } else {
            [pitch, roll]
        };

        let mut command = self.gains.clone();
        command.q_target_rad.clone_from(&stance.q_rad);
        for (&j, &q) in self.upper_body.iter().zip(&input.targets.upper_body_rad) {
            command.q_target_rad[j] = q;
        }
        command.tau_ff_nm.clone_from(&stance.tau_nm);
        // Each foot takes only what keeps its centre of pressure on the sole, inside a margin: a
        // larger ankle torque tips the foot onto an edge, and the flat-foot stance is lost.
        // The rest goes to the hips (the hip strategy): with both feet flat, the legs and the
        // pelvis form a four-bar linkage whose sway is driven alike by a hip torque and the
        // opposite ankle torque, and a hip torque shifts the load between the feet instead of onto
        // one foot's edge.
        for (([p, r], [hp, hr]), ground) in self.ankles.into_iter().zip(self.hips).zip(&stance.foot_forces_n) {
            let normal = ground.z.max(0.0);
            let [pitch_lever, roll_lever] = self.config.ankle_lever_m;
            let ankle_pitch = pitch.clamp(-normal * pitch_lever, normal * pitch_lever);
            let ankle_roll = roll.clamp(-normal * roll_lever, normal * roll_lever);
            command.tau_ff_nm[p] += ankle_pitch;
            command.tau_ff_nm[r] += ankle_roll;
            command.tau_ff_nm[hp] -= pitch - ankle_pitch;
            command.tau_ff_nm[hr] -= roll - ankle_roll;
        }
        Ok(super::TickOutput { command, ..Default::default() })
    }
}
