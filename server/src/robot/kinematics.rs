//! Where the robot's bodies are, from what it measures: forward kinematics of the joint angles,
//! the pelvis turned as the torso IMU says, and the pelvis as high as puts the lower sole on the
//! ground (a real robot has no position sensor; the UI draws it standing at the origin).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::RobotState;
use crate::model::{Geometry, JointTables, RobotModel};

/// The pelvis pose with orientation `rotation` that puts the lowest point of the feet's
/// collision shapes on the ground, for joint angles `q`.
pub fn standing_base_oriented(model: &RobotModel, q: &[f64], rotation: UnitQuaternion<f64>) -> Isometry3<f64> {
    let mut data = crate::dynamics::Data::new(model);
    let oriented = Isometry3::from_parts(Default::default(), rotation);
    crate::dynamics::forward_kinematics(model, &mut data, &oriented, q);
    let lowest = model
        .bodies
        .iter()
        .enumerate()
        .filter(|(_, b)| b.name.ends_with("ankle_roll_link"))
        .flat_map(|(i, b)| b.collisions.iter().map(move |s| (i, s)))
        .map(|(i, shape)| lowest_point(&(data.world_from_body[i] * shape.origin), &shape.geometry))
        .fold(f64::INFINITY, f64::min);
    let height = if lowest.is_finite() { -lowest } else { 1.0 };
    Isometry3::from_parts(Translation3::new(0.0, 0.0, height), rotation)
}

/// The upright pelvis pose (at heading `yaw_rad`) standing on the ground with joint angles `q`.
pub fn standing_base(model: &RobotModel, q: &[f64], yaw_rad: f64) -> Isometry3<f64> {
    standing_base_oriented(model, q, UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad))
}

/// The lowest world z of a shape placed at `pose`.
fn lowest_point(pose: &Isometry3<f64>, geometry: &Geometry) -> f64 {
    let z = pose.translation.vector.z;
    let axes = pose.rotation.to_rotation_matrix();
    // The world z components of the shape's local axes.
    let zc = |i: usize| axes.matrix()[(2, i)];
    match geometry {
        Geometry::Box { size_m } => z - (0..3).map(|i| 0.5 * size_m[i] * zc(i).abs()).sum::<f64>(),
        Geometry::Cylinder { radius_m, length_m } => {
            let a = zc(2).abs();
            z - 0.5 * length_m * a - radius_m * (1.0 - a * a).max(0.0).sqrt()
        }
        Geometry::Capsule { radius_m, length_m } => z - 0.5 * length_m * zc(2).abs() - radius_m,
        Geometry::Sphere { radius_m } => z - radius_m,
        Geometry::Mesh { .. } => f64::INFINITY,
    }
}

/// The world pose of every body as estimated from a measured state: the pelvis orientation is
/// the IMU's with the torso-to-IMU chain taken off, its height that of standing on the lower sole.
pub fn estimated_body_poses(model: &RobotModel, tables: &JointTables, state: &RobotState) -> Vec<Isometry3<f64>> {
    let mut data = crate::dynamics::Data::new(model);
    crate::dynamics::forward_kinematics(model, &mut data, &Isometry3::identity(), &state.q_rad);
    let imu_in_pelvis = match model.frame(&tables.frames.imu) {
        Ok(frame) => (data.world_from_body[frame.body] * frame.placement).rotation,
        Err(_) => UnitQuaternion::identity(),
    };
    let pelvis = state.imu.orientation * imu_in_pelvis.inverse();
    let base = standing_base_oriented(model, &state.q_rad, pelvis);
    crate::dynamics::forward_kinematics(model, &mut data, &base, &state.q_rad);
    data.world_from_body.clone()
}

/// The hand points (the tables' hand frames) for the given body poses.
pub fn hand_points(model: &RobotModel, tables: &JointTables, bodies: &[Isometry3<f64>]) -> [Vector3<f64>; 2] {
    [&tables.frames.left_hand, &tables.frames.right_hand].map(|name| match model.frame(name) {
        Ok(frame) => (bodies[frame.body] * frame.placement).translation.vector,
        Err(_) => Vector3::zeros(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::ImuReading;

    /// From the simulator's own measurement of a tilted, bent robot, the estimate puts every
    /// body where the simulator has it, up to the unknown horizontal position (within 1 mm and
    /// 0.1°, both soles on the ground).
    #[test]
    fn estimated_poses_match_the_simulators_when_standing() {
        let model = crate::model::urdf::h12();
        let tables = JointTables::h12();
        let mut q = tables.default_pose();
        q[12] = 0.3; // torso yaw
        q[16] = 1.0; // left elbow
        let yaw = 0.7;
        let truth_base = standing_base(model, &q, yaw);
        let mut truth = crate::dynamics::Data::new(model);
        crate::dynamics::forward_kinematics(model, &mut truth, &truth_base, &q);
        let imu_frame = model.frame(&tables.frames.imu).unwrap();
        let imu_pose = truth.world_from_body[imu_frame.body] * imu_frame.placement;
        let state = RobotState {
            time_s: 0.0,
            q_rad: q.clone(),
            dq_radps: vec![0.0; q.len()],
            tau_measured_nm: vec![0.0; q.len()],
            imu: ImuReading { orientation: imu_pose.rotation, ..ImuReading::level() },
        };
        let estimated = estimated_body_poses(model, tables, &state);
        for (b, (e, t)) in estimated.iter().zip(&truth.world_from_body).enumerate() {
            let dp = e.translation.vector - t.translation.vector;
            assert!(dp.norm() < 1e-3, "body {b}: {dp:?}");
            assert!(e.rotation.angle_to(&t.rotation) < 0.1f64.to_radians(), "body {b}");
        }
    }
}
