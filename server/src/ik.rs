//! Hand IK for dragging a hand in the UI: damped least squares over an arm's chain, in the torso
//! frame, within joint limits.
//!
//! Each iteration solves `dq = J^T (J J^T + lambda^2 I)^-1 e` for the task error `e` (position,
//! and orientation when asked), limits the step, and clamps the result to the joint range. For a
//! target out of reach the iteration settles at the closest pose it can reach (DLS minimises
//! |e|^2 + lambda^2 |dq|^2), and the result says so instead of failing.

use nalgebra::{DMatrix, DVector, Rotation3, Vector3};

use crate::dynamics::{ChainData, KinematicChain};

/// Tuning of the damped-least-squares hand IK.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkConfig {
    /// Iterations before the solver stops at the closest pose found.
    pub max_iterations: usize,
    /// Position error at which the target counts as reached, m.
    pub position_tolerance_m: f64,
    /// Orientation error at which the target counts as reached, rad.
    pub orientation_tolerance_rad: f64,
    /// Damping lambda, m (for orientation rows, m per rad of error weight 1).
    pub damping: f64,
    /// Largest joint change per iteration, rad: keeps the linearisation honest.
    pub max_step_rad: f64,
    /// Weight of orientation error against position error (m per rad).
    pub orientation_weight_m: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            max_iterations: 100,
            position_tolerance_m: 1e-4,
            orientation_tolerance_rad: 1e-3,
            damping: 0.01,
            max_step_rad: 0.2,
            orientation_weight_m: 0.1,
        }
    }
}

/// What the solver reached.
#[derive(Clone, Debug, PartialEq)]
pub struct IkResult {
    /// Joint angles in chain order, within the limits.
    pub q: Vec<f64>,
    /// Remaining hand-point position error, m.
    pub position_error_m: f64,
    /// Remaining orientation error, rad (0 when no orientation was asked for).
    pub orientation_error_rad: f64,
    /// True when both errors are within tolerance; false means the closest reachable pose.
    pub reached: bool,
    /// Iterations the solver ran.
    pub iterations: usize,
}

/// A target for the hand frame, in the torso frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandTarget {
    /// Where the hand frame's origin should be, torso frame, m.
    pub position_m: Vector3<f64>,
    /// The hand frame's orientation in the torso frame, if it matters; `None` solves for position
    /// only.
    pub orientation: Option<Rotation3<f64>>,
}

/// Solves for `target` starting from `q_start` (chain order).
pub fn solve(
    chain: &KinematicChain,
    data: &mut ChainData,
    q_start: &[f64],
    target: &HandTarget,
    config: &IkConfig,
) -> IkResult {
    let n = chain.len();
    let rows = if target.orientation.is_some() { 6 } else { 3 };
    let mut q: Vec<f64> =
        q_start.iter().enumerate().map(|(k, v)| v.clamp(chain.lower_rad[k], chain.upper_rad[k])).collect();
    let mut jac = DMatrix::zeros(rows, n);
    let mut error = DVector::zeros(rows);
    let mut iterations = 0;
    let errors = |data: &ChainData| {
        let position = target.position_m - data.root_from_tip.translation.vector;
        let rotation = target
            .orientation
            .map(|r| (r * data.root_from_tip.rotation.to_rotation_matrix().inverse()).scaled_axis())
            .unwrap_or_else(Vector3::zeros);
        (position, rotation)
    };
    let tolerance_met = |p: &Vector3<f64>, r: &Vector3<f64>| {
        p.norm() <= config.position_tolerance_m && r.norm() <= config.orientation_tolerance_rad
    };
    chain.forward(data, &q);
    let (mut position, mut rotation) = errors(data);
    while iterations < config.max_iterations && !tolerance_met(&position, &rotation) {
        iterations += 1;
        jac.view_mut((0, 0), (3, n)).copy_from(&data.linear_jacobian);
        error.fixed_rows_mut::<3>(0).copy_from(&position);
        if rows == 6 {
            let w = config.orientation_weight_m;
            jac.view_mut((3, 0), (3, n)).copy_from(&(&data.angular_jacobian * w));
            error.fixed_rows_mut::<3>(3).copy_from(&(rotation * w));
        }
        let jjt = &jac * jac.transpose() + DMatrix::identity(rows, rows) * config.damping.powi(2);
        let Some(step) = jjt.cholesky().map(|c| jac.transpose() * c.solve(&error)) else {
            break;
        };
        let scale = (config.max_step_rad / step.amax()).min(1.0);
        let mut moved = 0.0f64;
        for k in 0..n {
            let next = (q[k] + scale * step[k]).clamp(chain.lower_rad[k], chain.upper_rad[k]);
            moved = moved.max((next - q[k]).abs());
            q[k] = next;
        }
        chain.forward(data, &q);
        (position, rotation) = errors(data);
        // Stuck against limits or at the closest reachable point: further iterations add nothing.
        if moved < 1e-9 {
            break;
        }
    }
    IkResult {
        reached: tolerance_met(&position, &rotation),
        position_error_m: position.norm(),
        orientation_error_rad: rotation.norm(),
        q,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{JointTables, urdf};

    fn left_arm() -> (KinematicChain, ChainData, Vec<f64>) {
        let chain = KinematicChain::new(urdf::h12(), "torso_link", "left_hand_point").unwrap();
        let data = chain.data();
        let mut q = vec![0.0; chain.len()];
        chain.gather(&JointTables::h12().default_pose(), &mut q);
        (chain, data, q)
    }

    #[test]
    fn reaches_a_reachable_target_within_limits() {
        let (chain, mut data, q0) = left_arm();
        // A target made by a known pose is reachable by construction.
        let q_goal = [-0.6, 0.4, 0.2, 0.8, 0.1, 0.2, -0.1];
        chain.forward(&mut data, &q_goal);
        let target = HandTarget { position_m: data.root_from_tip.translation.vector, orientation: None };
        let result = solve(&chain, &mut data, &q0, &target, &IkConfig::default());
        assert!(result.reached, "{result:?}");
        assert!(result.position_error_m < 1e-4);
        for (k, q) in result.q.iter().enumerate() {
            assert!(*q >= chain.lower_rad[k] && *q <= chain.upper_rad[k]);
        }
    }

    #[test]
    fn reaches_position_and_orientation() {
        let (chain, mut data, q0) = left_arm();
        let q_goal = [-0.3, 0.6, -0.4, 0.9, 0.5, -0.2, 0.3];
        chain.forward(&mut data, &q_goal);
        let goal = data.root_from_tip;
        let target =
            HandTarget { position_m: goal.translation.vector, orientation: Some(goal.rotation.to_rotation_matrix()) };
        let result = solve(&chain, &mut data, &q0, &target, &IkConfig { max_iterations: 300, ..Default::default() });
        assert!(result.reached, "{result:?}");
        assert!(result.orientation_error_rad < 1e-3);
    }

    #[test]
    fn unreachable_target_gives_the_closest_pose_and_a_flag() {
        let (chain, mut data, q0) = left_arm();
        // 3 m out in front of the torso: far beyond the arm's ~0.6 m reach.
        let target = HandTarget { position_m: Vector3::new(3.0, 0.3, 0.3), orientation: None };
        let result = solve(&chain, &mut data, &q0, &target, &IkConfig::default());
        assert!(!result.reached);
        chain.forward(&mut data, &result.q);
        let reach = data.root_from_tip.translation.vector;
        // The arm points at the target: the residual is the distance minus the arm's reach.
        let shoulder = data.root_from_body[0].translation.vector;
        let ideal = (target.position_m - shoulder).norm() - (reach - shoulder).norm();
        assert!(result.position_error_m < ideal + 0.05, "{} vs {}", result.position_error_m, ideal);
        for (k, q) in result.q.iter().enumerate() {
            assert!(*q >= chain.lower_rad[k] - 1e-12 && *q <= chain.upper_rad[k] + 1e-12);
        }
    }
}
