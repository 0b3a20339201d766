//! The paper's standing reward (Table "Standing reward components", adapted there from HOMIE for
//! the H12), one pure function per term over a [`RewardState`] that the training environment
//! fills from the simulator each control step. Weights live in the training config; every term's
//! unweighted value is logged.
//!
//! Where the table gives an expression but not its details, the choice made is written at the term.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Everything the terms read, for one control step (SI units, motor order for joints).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RewardState {
    /// Pelvis height above the ground, m.
    pub base_height_m: f64,
    /// Commanded base height h_cmd, m.
    pub base_height_command_m: f64,
    /// Pelvis linear and angular velocity in the pelvis frame.
    pub base_linvel_mps: Vector3<f64>,
    /// Pelvis angular velocity, pelvis frame, rad/s.
    pub base_angvel_radps: Vector3<f64>,
    /// Unit gravity direction in the pelvis frame.
    pub projected_gravity: Vector3<f64>,
    /// The velocity command (zero for standing).
    pub command: [f64; 3],
    /// Joint angles as measured, rad.
    pub q_rad: Vec<f64>,
    /// The default pose, rad.
    pub q_default_rad: Vec<f64>,
    /// The joint targets sent this step, rad.
    pub q_target_rad: Vec<f64>,
    /// Joint velocities, rad/s.
    pub dq_radps: Vec<f64>,
    /// Joint velocities of the previous step, rad/s.
    pub dq_previous_radps: Vec<f64>,
    /// Joint torques applied, N m.
    pub tau_nm: Vec<f64>,
    /// Control period, s.
    pub dt_s: f64,
    /// Actions a_t, a_{t-1}, a_{t-2}.
    pub action: Vec<f64>,
    /// a_{t-1}.
    pub action_previous: Vec<f64>,
    /// a_{t-2}.
    pub action_previous2: Vec<f64>,
    /// Leg targets before clamping to the joint limits, and after (for "action vanish").
    pub leg_target_unclamped_rad: Vec<f64>,
    /// Leg targets clamped to the joint limits, rad.
    pub leg_target_clamped_rad: Vec<f64>,
    /// Lower joint limits, rad.
    pub lower_rad: Vec<f64>,
    /// Upper joint limits, rad.
    pub upper_rad: Vec<f64>,
    /// Rated joint speeds, rad/s.
    pub velocity_limit_radps: Vec<f64>,
    /// Joint effort limits, N m.
    pub torque_limit_nm: Vec<f64>,
    /// Motor indices of hip yaw and roll, ankle roll, knees (both legs).
    pub hip_joints: Vec<usize>,
    /// Motor indices of the ankle roll joints.
    pub ankle_joints: Vec<usize>,
    /// Motor indices of the knees.
    pub knee_joints: Vec<usize>,
    /// Left and right foot: toe and heel points in the heading frame (x forward, y left, z up,
    /// origin under the pelvis), their world velocities, and the ground reaction force.
    pub foot_toe_m: [Vector3<f64>; 2],
    /// Heel points, heading frame, m.
    pub foot_heel_m: [Vector3<f64>; 2],
    /// Foot velocities, world frame, m/s.
    pub foot_velocity_mps: [Vector3<f64>; 2],
    /// Ground reaction force on each foot, world frame, N.
    pub foot_force_n: [Vector3<f64>; 2],
    /// Left and right knee positions in the heading frame.
    pub knee_m: [Vector3<f64>; 2],
}

/// A foot counts as in contact above this normal force, N.
pub const CONTACT_FORCE_N: f64 = 1.0;

/// Allowed lateral distance between the feet (and between the knees), m: the H12 stands with
/// its feet 0.4 m apart (hip roll joints 0.326 m apart plus the default pose).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LateralBand {
    /// Smallest distance without penalty, m.
    pub min_m: f64,
    /// Largest distance without penalty, m.
    pub max_m: f64,
}

fn sq(v: f64) -> f64 {
    v * v
}

fn variance(values: &[f64]) -> f64 {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    values.iter().map(|v| sq(v - mean)).sum::<f64>() / n
}

fn band(d: f64, b: LateralBand) -> f64 {
    // 0 inside the band, negative outside (by up to 0.5 m each side), as HOMIE's clamp.
    (d - b.min_m).clamp(-0.5, 0.0) + (b.max_m - d).clamp(-0.5, 0.0)
}

impl RewardState {
    /// Whether the simulator state behind it is finite (a diverged simulation is not).
    pub fn is_finite(&self) -> bool {
        self.base_height_m.is_finite()
            && self.base_linvel_mps.iter().chain(&self.base_angvel_radps).all(|v| v.is_finite())
            && self.q_rad.iter().chain(&self.dq_radps).chain(&self.tau_nm).all(|v| v.is_finite())
    }

    fn in_contact(&self, foot: usize) -> bool {
        self.foot_force_n[foot].z > CONTACT_FORCE_N
    }

    fn joints_sq_dev(&self, joints: &[usize]) -> f64 {
        joints.iter().map(|&j| sq(self.q_rad[j] - self.q_default_rad[j])).sum()
    }
}

/// Each term's unweighted value. Signs follow the table: the weight carries the penalty's sign.
pub mod terms {
    use super::*;

    /// exp(-4 |h - h_cmd|): 1 at the commanded height.
    pub fn base_height(s: &RewardState) -> f64 {
        (-4.0 * (s.base_height_m - s.base_height_command_m).abs()).exp()
    }
    /// v_z^2 of the pelvis.
    pub fn vertical_velocity(s: &RewardState) -> f64 {
        sq(s.base_linvel_mps.z)
    }
    /// ω_x^2 + ω_y^2 of the pelvis (roll and pitch rates).
    pub fn angular_velocity_xy(s: &RewardState) -> f64 {
        sq(s.base_angvel_radps.x) + sq(s.base_angvel_radps.y)
    }
    /// g_x^2 + g_y^2 of the projected gravity: zero when the pelvis is upright.
    pub fn orientation(s: &RewardState) -> f64 {
        sq(s.projected_gravity.x) + sq(s.projected_gravity.y)
    }
    /// 1 when the robot moves although commanded to stand: the pelvis faster than 0.1 m/s
    /// horizontally or a leg joint faster than 1 rad/s (the table says "motion"; these are the
    /// thresholds chosen).
    pub fn stand_still(s: &RewardState) -> f64 {
        let commanded = s.command.iter().any(|c| c.abs() > 1e-3);
        let legs_moving =
            s.knee_joints.iter().chain(&s.hip_joints).chain(&s.ankle_joints).any(|&j| s.dq_radps[j].abs() > 1.0);
        let base_moving = Vector2::new(s.base_linvel_mps.x, s.base_linvel_mps.y).norm() > 0.1;
        if !commanded && (legs_moving || base_moving) { 1.0 } else { 0.0 }
    }
    /// Hip yaw and roll (the pitch is free for squatting to h_cmd).
    pub fn hip_deviation(s: &RewardState) -> f64 {
        s.joints_sq_dev(&s.hip_joints)
    }
    /// Ankle roll (the pitch is free for squatting).
    pub fn ankle_deviation(s: &RewardState) -> f64 {
        s.joints_sq_dev(&s.ankle_joints)
    }
    /// |(d_knee - 0.5)(h - h_cmd)| with d_knee the mean knee angle (rad): bending the knees while
    /// too high, stretching them while too low, both reduce it.
    pub fn knee_deviation(s: &RewardState) -> f64 {
        let knee = s.knee_joints.iter().map(|&j| s.q_rad[j]).sum::<f64>() / s.knee_joints.len().max(1) as f64;
        ((knee - 0.5) * (s.base_height_m - s.base_height_command_m)).abs()
    }
    /// Σ (q_target - q)^2 over the joints.
    pub fn joint_tracking(s: &RewardState) -> f64 {
        s.q_target_rad.iter().zip(&s.q_rad).map(|(t, q)| sq(t - q)).sum()
    }
    /// Σ ((dq - dq_previous) / dt)^2 over the joints.
    pub fn dof_acceleration(s: &RewardState) -> f64 {
        s.dq_radps.iter().zip(&s.dq_previous_radps).map(|(a, b)| sq((a - b) / s.dt_s)).sum()
    }
    /// The feet's lateral distance against the band `b`: 0 inside, negative outside (by up to 0.5 m
    /// each side).
    pub fn feet_lateral_distance(s: &RewardState, b: LateralBand) -> f64 {
        let d = ((s.foot_toe_m[0].y + s.foot_heel_m[0].y) - (s.foot_toe_m[1].y + s.foot_heel_m[1].y)) / 2.0;
        band(d, b)
    }
    /// The knees' lateral distance against the band `b`: 0 inside, negative outside (by up to 0.5 m
    /// each side).
    pub fn knee_lateral_distance(s: &RewardState, b: LateralBand) -> f64 {
        band(s.knee_m[0].y - s.knee_m[1].y, b)
    }
    /// The variance of the lateral gaps at toe and heel: zero when the feet are parallel.
    pub fn feet_parallel(s: &RewardState) -> f64 {
        variance(&[s.foot_toe_m[0].y - s.foot_toe_m[1].y, s.foot_heel_m[0].y - s.foot_heel_m[1].y])
    }
    /// The variance of toe and heel heights per foot, summed: zero when the soles are level.
    pub fn feet_ground_parallel(s: &RewardState) -> f64 {
        (0..2).map(|f| variance(&[s.foot_toe_m[f].z, s.foot_heel_m[f].z])).sum()
    }
    /// Horizontal speed of the feet in contact, summed, m/s.
    pub fn feet_slip(s: &RewardState) -> f64 {
        (0..2)
            .filter(|&f| s.in_contact(f))
            .map(|f| Vector2::new(s.foot_velocity_mps[f].x, s.foot_velocity_mps[f].y).norm())
            .sum()
    }
    /// 1 when a foot's horizontal ground force exceeds 3 times its vertical one.
    pub fn feet_stumble(s: &RewardState) -> f64 {
        let stumble = s.foot_force_n.iter().any(|f| Vector2::new(f.x, f.y).norm() > 3.0 * f.z.abs());
        if stumble { 1.0 } else { 0.0 }
    }
    /// Contact force beyond 900 N per foot, summed, N.
    pub fn feet_contact_forces(s: &RewardState) -> f64 {
        s.foot_force_n.iter().map(|f| (f.norm() - 900.0).max(0.0)).sum()
    }
    /// min(v_z, 0) (F_z - 50)^+ per foot: negative when a loaded foot moves down, so with the
    /// table's positive weight it rewards soft landings.
    pub fn contact_momentum(s: &RewardState) -> f64 {
        (0..2).map(|f| s.foot_velocity_mps[f].z.min(0.0) * (s.foot_force_n[f].z - 50.0).max(0.0)).sum()
    }
    /// 1 while at least one foot is on the ground (no flight phase): for standing, "no-fly"
    /// rewards keeping contact; the table's "single foot contact" wording is a walking task's.
    pub fn no_fly(s: &RewardState) -> f64 {
        if s.in_contact(0) || s.in_contact(1) { 1.0 } else { 0.0 }
    }
    /// Σ (a_t - a_{t-1})^2.
    pub fn action_rate(s: &RewardState) -> f64 {
        s.action.iter().zip(&s.action_previous).map(|(a, b)| sq(a - b)).sum()
    }
    /// Σ (a_t - 2 a_{t-1} + a_{t-2})^2.
    pub fn action_smoothness(s: &RewardState) -> f64 {
        s.action.iter().zip(&s.action_previous).zip(&s.action_previous2).map(|((a, b), c)| sq(a - 2.0 * b + c)).sum()
    }
    /// Σ |dq τ| over the joints, W.
    pub fn joint_power(s: &RewardState) -> f64 {
        s.dq_radps.iter().zip(&s.tau_nm).map(|(v, t)| (v * t).abs()).sum()
    }
    /// Σ τ^2 over the joints, N^2 m^2.
    pub fn torque(s: &RewardState) -> f64 {
        s.tau_nm.iter().map(|t| sq(*t)).sum()
    }
    /// How far the leg targets the actions ask for lie beyond the joint limits (rad).
    pub fn action_vanish(s: &RewardState) -> f64 {
        s.leg_target_unclamped_rad.iter().zip(&s.leg_target_clamped_rad).map(|(u, c)| (u - c).abs()).sum()
    }
    /// Beyond the soft limits (97.5 % of each range, centred), rad.
    pub fn dof_position_limits(s: &RewardState, soft: f64) -> f64 {
        s.q_rad
            .iter()
            .zip(s.lower_rad.iter().zip(&s.upper_rad))
            .filter(|(_, (lo, hi))| lo.is_finite() && hi.is_finite())
            .map(|(q, (lo, hi))| {
                let mid = 0.5 * (lo + hi);
                let half = 0.5 * (hi - lo) * soft;
                (q - (mid + half)).max(0.0) + ((mid - half) - q).max(0.0)
            })
            .sum()
    }
    /// Σ dq^2 over the joints.
    pub fn dof_velocity(s: &RewardState) -> f64 {
        s.dq_radps.iter().map(|v| sq(*v)).sum()
    }
    /// Speed beyond `soft` x the rated speed, clipped at 1 rad/s per joint (legged_gym's form).
    pub fn dof_velocity_limits(s: &RewardState, soft: f64) -> f64 {
        s.dq_radps.iter().zip(&s.velocity_limit_radps).map(|(v, l)| (v.abs() - soft * l).clamp(0.0, 1.0)).sum()
    }
    /// Torque beyond `soft` x the effort limit, N m.
    pub fn torque_limits(s: &RewardState, soft: f64) -> f64 {
        s.tau_nm.iter().zip(&s.torque_limit_nm).map(|(t, l)| (t.abs() - soft * l).max(0.0)).sum()
    }
}

/// The weights (the paper's table) and the few shape parameters the table leaves open.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RewardConfig {
    /// Weight of [`terms::base_height`].
    pub base_height: f64,
    /// Weight of [`terms::vertical_velocity`].
    pub vertical_velocity: f64,
    /// Weight of [`terms::angular_velocity_xy`].
    pub angular_velocity_xy: f64,
    /// Weight of [`terms::orientation`].
    pub orientation: f64,
    /// Weight of [`terms::stand_still`].
    pub stand_still: f64,
    /// Weight of [`terms::hip_deviation`].
    pub hip_deviation: f64,
    /// Weight of [`terms::ankle_deviation`].
    pub ankle_deviation: f64,
    /// Weight of [`terms::knee_deviation`].
    pub knee_deviation: f64,
    /// Weight of [`terms::joint_tracking`].
    pub joint_tracking: f64,
    /// Weight of [`terms::dof_acceleration`].
    pub dof_acceleration: f64,
    /// Weight of [`terms::feet_lateral_distance`].
    pub feet_lateral_distance: f64,
    /// Weight of [`terms::knee_lateral_distance`].
    pub knee_lateral_distance: f64,
    /// Weight of [`terms::feet_parallel`].
    pub feet_parallel: f64,
    /// Weight of [`terms::feet_ground_parallel`].
    pub feet_ground_parallel: f64,
    /// Weight of [`terms::feet_slip`].
    pub feet_slip: f64,
    /// Weight of [`terms::feet_stumble`].
    pub feet_stumble: f64,
    /// Weight of [`terms::feet_contact_forces`].
    pub feet_contact_forces: f64,
    /// Weight of [`terms::contact_momentum`].
    pub contact_momentum: f64,
    /// Weight of [`terms::no_fly`].
    pub no_fly: f64,
    /// Weight of [`terms::action_rate`].
    pub action_rate: f64,
    /// Weight of [`terms::action_smoothness`].
    pub action_smoothness: f64,
    /// Weight of [`terms::joint_power`].
    pub joint_power: f64,
    /// Weight of [`terms::torque`].
    pub torque: f64,
    /// Weight of [`terms::action_vanish`].
    pub action_vanish: f64,
    /// Weight of [`terms::dof_position_limits`].
    pub dof_position_limits: f64,
    /// Weight of [`terms::dof_velocity`].
    pub dof_velocity: f64,
    /// Weight of [`terms::dof_velocity_limits`].
    pub dof_velocity_limits: f64,
    /// Weight of [`terms::torque_limits`].
    pub torque_limits: f64,
    /// Not in the paper: the feet and knee lateral bands (the H12 stands with its feet ~0.4 m apart).
    pub feet_band: LateralBand,
    /// The knees' lateral band.
    pub knee_band: LateralBand,
    /// The paper's soft limits: 0.975 of the position range, 0.95 of the torque limit; the
    /// velocity one is not given (legged_gym's default of 1.0 is kept).
    pub soft_position_limit: f64,
    /// Share of the rated speed beyond which [`terms::dof_velocity_limits`] counts.
    pub soft_velocity_limit: f64,
    /// Share of the effort limit beyond which [`terms::torque_limits`] counts.
    pub soft_torque_limit: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            base_height: 3.0,
            vertical_velocity: -5.0,
            angular_velocity_xy: -0.1,
            orientation: -3.0,
            stand_still: -0.8,
            hip_deviation: -0.2,
            ankle_deviation: -0.5,
            knee_deviation: -1.5,
            joint_tracking: -0.1,
            dof_acceleration: -2.5e-5,
            feet_lateral_distance: 0.5,
            knee_lateral_distance: 1.0,
            feet_parallel: -2.5,
            feet_ground_parallel: -2.0,
            feet_slip: -1.0,
            feet_stumble: -1.5,
            feet_contact_forces: -2.5e-4,
            contact_momentum: 2.5e-4,
            no_fly: 0.75,
            action_rate: -0.02,
            action_smoothness: -0.1,
            joint_power: -2e-5,
            torque: -2.5e-6,
            action_vanish: -1.0,
            dof_position_limits: -2.0,
            dof_velocity: -5e-3,
            dof_velocity_limits: -2e-3,
            torque_limits: -0.1,
            feet_band: LateralBand { min_m: 0.25, max_m: 0.55 },
            knee_band: LateralBand { min_m: 0.2, max_m: 0.5 },
            soft_position_limit: 0.975,
            soft_velocity_limit: 1.0,
            soft_torque_limit: 0.95,
        }
    }
}

/// Each term's unweighted value and the weighted total.
#[derive(Clone, Debug, PartialEq)]
pub struct RewardBreakdown {
    /// Each term's name and unweighted value.
    pub terms: Vec<(&'static str, f64)>,
    /// The weighted sum, the step's reward.
    pub total: f64,
}

/// All terms, weighted and summed.
pub fn evaluate(s: &RewardState, c: &RewardConfig) -> RewardBreakdown {
    use terms::*;
    let values: [(&'static str, f64, f64); 28] = [
        ("base_height", base_height(s), c.base_height),
        ("vertical_velocity", vertical_velocity(s), c.vertical_velocity),
        ("angular_velocity_xy", angular_velocity_xy(s), c.angular_velocity_xy),
        ("orientation", orientation(s), c.orientation),
        ("stand_still", stand_still(s), c.stand_still),
        ("hip_deviation", hip_deviation(s), c.hip_deviation),
        ("ankle_deviation", ankle_deviation(s), c.ankle_deviation),
        ("knee_deviation", knee_deviation(s), c.knee_deviation),
        ("joint_tracking", joint_tracking(s), c.joint_tracking),
        ("dof_acceleration", dof_acceleration(s), c.dof_acceleration),
        ("feet_lateral_distance", feet_lateral_distance(s, c.feet_band), c.feet_lateral_distance),
        ("knee_lateral_distance", knee_lateral_distance(s, c.knee_band), c.knee_lateral_distance),
        ("feet_parallel", feet_parallel(s), c.feet_parallel),
        ("feet_ground_parallel", feet_ground_parallel(s), c.feet_ground_parallel),
        ("feet_slip", feet_slip(s), c.feet_slip),
        ("feet_stumble", feet_stumble(s), c.feet_stumble),
        ("feet_contact_forces", feet_contact_forces(s), c.feet_contact_forces),
        ("contact_momentum", contact_momentum(s), c.contact_momentum),
        ("no_fly", no_fly(s), c.no_fly),
        ("action_rate", action_rate(s), c.action_rate),
        ("action_smoothness", action_smoothness(s), c.action_smoothness),
        ("joint_power", joint_power(s), c.joint_power),
        ("torque", torque(s), c.torque),
        ("action_vanish", action_vanish(s), c.action_vanish),
        ("dof_position_limits", dof_position_limits(s, c.soft_position_limit), c.dof_position_limits),
        ("dof_velocity", dof_velocity(s), c.dof_velocity),
        ("dof_velocity_limits", dof_velocity_limits(s, c.soft_velocity_limit), c.dof_velocity_limits),
        ("torque_limits", torque_limits(s, c.soft_torque_limit), c.torque_limits),
    ];
    let total = values.iter().map(|(_, v, w)| v * w).sum();
    RewardBreakdown { terms: values.iter().map(|(n, v, _)| (*n, *v)).collect(), total }
}

#[cfg(test)]
mod tests {
    use super::terms::*;
    use super::*;

    /// A robot standing still in the default pose at the commanded height, feet flat 0.4 m apart.
    fn standing() -> RewardState {
        let n = 27;
        let q0 = crate::model::JointTables::h12().default_pose();
        let model = crate::model::urdf::h12();
        let foot = |y: f64| (Vector3::new(0.17, y, 0.0), Vector3::new(-0.08, y, 0.0));
        let (lt, lh) = foot(0.2);
        let (rt, rh) = foot(-0.2);
        RewardState {
            base_height_m: 1.0,
            base_height_command_m: 1.0,
            projected_gravity: Vector3::new(0.0, 0.0, -1.0),
            q_rad: q0.clone(),
            q_default_rad: q0.clone(),
            q_target_rad: q0.clone(),
            dq_radps: vec![0.0; n],
            dq_previous_radps: vec![0.0; n],
            tau_nm: vec![0.0; n],
            dt_s: 0.02,
            action: vec![0.0; 12],
            action_previous: vec![0.0; 12],
            action_previous2: vec![0.0; 12],
            leg_target_unclamped_rad: q0[..12].to_vec(),
            leg_target_clamped_rad: q0[..12].to_vec(),
            lower_rad: model.lower_limits(),
            upper_rad: model.upper_limits(),
            velocity_limit_radps: model.joints.iter().map(|j| j.limits.velocity_radps).collect(),
            torque_limit_nm: model.joints.iter().map(|j| j.limits.effort_nm).collect(),
            hip_joints: vec![0, 2, 6, 8],
            ankle_joints: vec![5, 11],
            knee_joints: vec![3, 9],
            foot_toe_m: [lt, rt],
            foot_heel_m: [lh, rh],
            foot_force_n: [Vector3::new(0.0, 0.0, 330.0), Vector3::new(0.0, 0.0, 330.0)],
            knee_m: [Vector3::new(0.05, 0.18, 0.5), Vector3::new(0.05, -0.18, 0.5)],
            ..Default::default()
        }
    }

    #[test]
    fn a_still_standing_robot_scores_only_the_positive_terms() {
        let s = standing();
        let r = evaluate(&s, &RewardConfig::default());
        for (name, v) in &r.terms {
            match *name {
                "base_height" | "no_fly" => assert!((v - 1.0).abs() < 1e-12, "{name} {v}"),
                // The knee angle (0.36) is not 0.5, but at the commanded height the product is 0.
                _ => assert!(v.abs() < 1e-12, "{name} = {v}"),
            }
        }
        assert!((r.total - (3.0 + 0.75)).abs() < 1e-12);
    }

    #[test]
    fn each_term_reacts_to_what_it_measures() {
        let base = standing();
        let with = |f: &dyn Fn(&mut RewardState)| {
            let mut s = base.clone();
            f(&mut s);
            s
        };
        // 10 cm too low: exp(-0.4); knees at 0.36 vs 0.5 while 0.1 m low: |(-0.14)(-0.1)|.
        let low = with(&|s| s.base_height_m = 0.9);
        assert!((base_height(&low) - (-0.4f64).exp()).abs() < 1e-12);
        assert!((knee_deviation(&low) - 0.014).abs() < 1e-12);
        assert!((vertical_velocity(&with(&|s| s.base_linvel_mps.z = 0.3)) - 0.09).abs() < 1e-12);
        assert!(
            (angular_velocity_xy(&with(&|s| s.base_angvel_radps = Vector3::new(0.3, 0.4, 5.0))) - 0.25).abs() < 1e-12
        );
        assert!((orientation(&with(&|s| s.projected_gravity = Vector3::new(0.1, 0.2, -0.97))) - 0.05).abs() < 1e-12);
        assert_eq!(stand_still(&with(&|s| s.dq_radps[3] = 1.5)), 1.0);
        assert_eq!(
            stand_still(&with(&|s| {
                s.dq_radps[3] = 1.5;
                s.command = [0.5, 0.0, 0.0];
            })),
            0.0
        );
        assert!((hip_deviation(&with(&|s| s.q_rad[2] += 0.2)) - 0.04).abs() < 1e-12);
        // Hip pitch is free (squatting).
        assert_eq!(hip_deviation(&with(&|s| s.q_rad[1] += 0.2)), 0.0);
        assert!((ankle_deviation(&with(&|s| s.q_rad[5] -= 0.1)) - 0.01).abs() < 1e-12);
        assert!((joint_tracking(&with(&|s| s.q_target_rad[0] += 0.1)) - 0.01).abs() < 1e-12);
        assert!((dof_acceleration(&with(&|s| s.dq_radps[4] = 0.2)) - 100.0).abs() < 1e-9);
        let narrow = with(&|s| {
            s.foot_toe_m[0].y = 0.05;
            s.foot_heel_m[0].y = 0.05;
        });
        // Feet 0.25 m apart: on the band's edge, no penalty; with a 0.35 m minimum, 0.1 m short.
        assert_eq!(feet_lateral_distance(&narrow, LateralBand { min_m: 0.25, max_m: 0.55 }), 0.0);
        assert!(
            (feet_lateral_distance(&narrow, LateralBand { min_m: 0.35, max_m: 0.55 }) - (0.25 - 0.35)).abs() < 1e-12
        );
        let toed_in = with(&|s| s.foot_toe_m[0].y = 0.1);
        assert!((feet_parallel(&toed_in) - 0.0025).abs() < 1e-12);
        let tipped = with(&|s| s.foot_toe_m[1].z = 0.02);
        assert!((feet_ground_parallel(&tipped) - 1e-4).abs() < 1e-12);
        assert!((feet_slip(&with(&|s| s.foot_velocity_mps[0] = Vector3::new(0.3, 0.4, 0.0))) - 0.5).abs() < 1e-12);
        // A lifted foot does not slip.
        assert_eq!(
            feet_slip(&with(&|s| {
                s.foot_velocity_mps[0] = Vector3::new(0.3, 0.4, 0.0);
                s.foot_force_n[0] = Vector3::zeros();
            })),
            0.0
        );
        assert_eq!(feet_stumble(&with(&|s| s.foot_force_n[1] = Vector3::new(100.0, 0.0, 30.0))), 1.0);
        assert!((feet_contact_forces(&with(&|s| s.foot_force_n[0].z = 1000.0)) - 100.0).abs() < 1e-9);
        assert!((contact_momentum(&with(&|s| s.foot_velocity_mps[0].z = -0.1)) + 28.0).abs() < 1e-9);
        assert_eq!(no_fly(&with(&|s| s.foot_force_n = [Vector3::zeros(); 2])), 0.0);
        assert!((action_rate(&with(&|s| s.action[0] = 0.5)) - 0.25).abs() < 1e-12);
        assert!((action_smoothness(&with(&|s| s.action_previous[0] = 0.5)) - 1.0).abs() < 1e-12);
        assert!(
            (joint_power(&with(&|s| {
                s.dq_radps[0] = 2.0;
                s.tau_nm[0] = -3.0;
            })) - 6.0)
                .abs()
                < 1e-12
        );
        assert!((torque(&with(&|s| s.tau_nm[3] = 10.0)) - 100.0).abs() < 1e-12);
        assert!((action_vanish(&with(&|s| s.leg_target_unclamped_rad[4] = 1.0)) - (1.0 - -0.2)).abs() < 1e-12);
        // Knee range -0.12..2.19: soft upper limit 1.035 + 0.975 * 1.155 = 2.161; at 2.18: 0.019 beyond.
        let v = dof_position_limits(&with(&|s| s.q_rad[3] = 2.18), 0.975);
        assert!((v - (2.18 - (1.035 + 0.975 * 1.155))).abs() < 1e-9, "{v}");
        assert!((dof_velocity(&with(&|s| s.dq_radps[26] = 3.0)) - 9.0).abs() < 1e-12);
        assert!((dof_velocity_limits(&with(&|s| s.dq_radps[3] = 14.5), 1.0) - 0.5).abs() < 1e-12);
        assert!((torque_limits(&with(&|s| s.tau_nm[4] = 59.0), 0.95) - 2.0).abs() < 1e-9);
    }
}
