//! Rigid-body dynamics of the floating-base tree (the role Pinocchio plays in the paper).
//!
//! As in Pinocchio, algorithms are plain functions over an immutable [`RobotModel`] and a
//! reusable [`Data`] workspace sized once for the model: nothing allocates per call.
//!
//! Coordinates, identical to Pinocchio's free-flyer model so results compare directly:
//! - configuration: the base pose `world_from_base` (pelvis frame in the world) and the joint
//!   angles `q` (rad, model order = motor order for the H12);
//! - generalized velocity (nv = 6 + nq): base linear velocity of the pelvis origin and base
//!   angular velocity, both in the pelvis frame, then the joint rates; accelerations alike;
//! - generalized forces: base force then base moment in the pelvis frame, then joint torques.
//!
//! Kinematic Jacobians are "local world aligned": a point's world-frame velocity per unit of
//! each generalized velocity.

pub mod chain;
pub mod spatial;

use nalgebra::{DMatrix, DVector, Isometry3, Point3, UnitQuaternion, Vector3};

use crate::model::RobotModel;
use spatial::{Force, Motion, force_to_parent, momentum, motion_to_child};

pub use chain::{ChainData, KinematicChain, RootMotion};

/// The per-model workspace: results of the last algorithm run, and scratch space.
#[derive(Clone, Debug)]
pub struct Data {
    /// Pose of each body's frame in the world, after [`forward_kinematics`].
    pub world_from_body: Vec<Isometry3<f64>>,
    /// Pose of each body's frame in its parent's frame at the current joint angles.
    pub parent_from_body: Vec<Isometry3<f64>>,
    /// Generalized forces from [`rnea`] or [`gravity_torques`] (nv).
    pub tau: DVector<f64>,
    /// The joint-space mass matrix from [`mass_matrix`] (nv x nv).
    pub mass_matrix: DMatrix<f64>,
    /// Mass properties of each body's subtree as one rigid body, in the body's frame.
    composite: Vec<crate::model::Inertia>,
    velocity: Vec<Motion>,
    acceleration: Vec<Motion>,
    force: Vec<Force>,
}

impl Data {
    /// A workspace sized for `model`: identity poses, zero forces and mass matrix.
    pub fn new(model: &RobotModel) -> Data {
        let n = model.bodies.len();
        Data {
            world_from_body: vec![Isometry3::identity(); n],
            parent_from_body: vec![Isometry3::identity(); n],
            tau: DVector::zeros(model.nv()),
            mass_matrix: DMatrix::zeros(model.nv(), model.nv()),
            composite: vec![crate::model::Inertia::zero(); n],
            velocity: vec![Motion::ZERO; n],
            acceleration: vec![Motion::ZERO; n],
            force: vec![Force::default(); n],
        }
    }
}

/// Pose of `body`'s frame in its parent's frame with its joint at `q_rad`.
fn joint_placement(model: &RobotModel, body: usize, q: &[f64]) -> Isometry3<f64> {
    let b = &model.bodies[body];
    match model.body_joint(body) {
        None => b.placement_in_parent,
        Some(j) => b.placement_in_parent * UnitQuaternion::from_axis_angle(&model.joints[j].axis, q[j]),
    }
}

/// Places every body in the world.
pub fn forward_kinematics(model: &RobotModel, data: &mut Data, world_from_base: &Isometry3<f64>, q: &[f64]) {
    assert_eq!(q.len(), model.nq(), "forward_kinematics: q has the wrong length");
    data.world_from_body[0] = *world_from_base;
    data.parent_from_body[0] = *world_from_base;
    for body in 1..model.bodies.len() {
        let parent = model.bodies[body].parent.expect("non-root body has a parent");
        let placement = joint_placement(model, body, q);
        data.parent_from_body[body] = placement;
        data.world_from_body[body] = data.world_from_body[parent] * placement;
    }
}

/// World pose of frame `frame` (an index into `model.frames`), after [`forward_kinematics`].
pub fn frame_placement(model: &RobotModel, data: &Data, frame: usize) -> Isometry3<f64> {
    let f = &model.frames[frame];
    data.world_from_body[f.body] * f.placement
}

/// Jacobian of the world-frame velocity of a point fixed to `body` (given by its world position
/// `point_world`, after [`forward_kinematics`]): `out` (3 x nv) gets the linear rows and, when
/// `angular_out` is given, that gets the body's angular-velocity rows (3 x nv).
pub fn point_jacobian(
    model: &RobotModel,
    data: &Data,
    body: usize,
    point_world: &Vector3<f64>,
    out: &mut DMatrix<f64>,
    mut angular_out: Option<&mut DMatrix<f64>>,
) {
    assert_eq!(out.shape(), (3, model.nv()), "point_jacobian: out must be 3 x nv");
    out.fill(0.0);
    if let Some(a) = angular_out.as_deref_mut() {
        assert_eq!(a.shape(), (3, model.nv()), "point_jacobian: angular_out must be 3 x nv");
        a.fill(0.0);
    }
    let base = &data.world_from_body[0];
    let rotation = base.rotation.to_rotation_matrix();
    let lever = point_world - base.translation.vector;
    for c in 0..3 {
        let e = rotation.matrix().column(c).into_owned();
        // Base linear velocity is in the pelvis frame: its world direction is the column of R.
        out.fixed_view_mut::<3, 1>(0, c).copy_from(&e);
        out.fixed_view_mut::<3, 1>(0, 3 + c).copy_from(&e.cross(&lever));
        if let Some(a) = angular_out.as_deref_mut() {
            a.fixed_view_mut::<3, 1>(0, 3 + c).copy_from(&e);
        }
    }
    let mut b = body;
    while let Some(j) = model.body_joint(b) {
        let pose = &data.world_from_body[b];
        let axis = pose.rotation * model.joints[j].axis.into_inner();
        out.fixed_view_mut::<3, 1>(0, 6 + j).copy_from(&axis.cross(&(point_world - pose.translation.vector)));
        if let Some(a) = angular_out.as_deref_mut() {
            a.fixed_view_mut::<3, 1>(0, 6 + j).copy_from(&axis);
        }
        b = model.bodies[b].parent.expect("non-root body has a parent");
    }
}

/// Jacobian of frame `frame`: the linear rows are for the frame's origin, both world aligned.
pub fn frame_jacobian(
    model: &RobotModel,
    data: &Data,
    frame: usize,
    linear_out: &mut DMatrix<f64>,
    angular_out: Option<&mut DMatrix<f64>>,
) {
    let origin = frame_placement(model, data, frame).translation.vector;
    point_jacobian(model, data, model.frames[frame].body, &origin, linear_out, angular_out);
}

/// The recursive Newton-Euler algorithm: the generalized forces (into `data.tau`) that give
/// generalized acceleration `a` at velocity `v` under `gravity_world` (m/s^2, e.g. (0, 0, -9.81)),
/// i.e. `M(q) a + C(q, v) v + g(q)`. Runs forward kinematics on the way.
pub fn rnea<'d>(
    model: &RobotModel,
    data: &'d mut Data,
    world_from_base: &Isometry3<f64>,
    q: &[f64],
    v: &[f64],
    a: &[f64],
    gravity_world: &Vector3<f64>,
) -> &'d DVector<f64> {
    assert_eq!(v.len(), model.nv(), "rnea: v has the wrong length");
    assert_eq!(a.len(), model.nv(), "rnea: a has the wrong length");
    forward_kinematics(model, data, world_from_base, q);
    // Gravity enters as an upward acceleration of the base (Featherstone's trick).
    let gravity_in_base = world_from_base.rotation.inverse() * gravity_world;
    data.velocity[0] = Motion { linear: Vector3::new(v[0], v[1], v[2]), angular: Vector3::new(v[3], v[4], v[5]) };
    data.acceleration[0] =
        Motion { linear: Vector3::new(a[0], a[1], a[2]) - gravity_in_base, angular: Vector3::new(a[3], a[4], a[5]) };
    for body in 0..model.bodies.len() {
        if let Some(j) = model.body_joint(body) {
            let parent = model.bodies[body].parent.expect("non-root body has a parent");
            let placement = &data.parent_from_body[body];
            let axis = model.joints[j].axis.into_inner();
            let joint_motion = Motion::rotation(&axis, v[6 + j]);
            let vel = motion_to_child(placement, &data.velocity[parent]) + joint_motion;
            data.acceleration[body] = motion_to_child(placement, &data.acceleration[parent])
                + Motion::rotation(&axis, a[6 + j])
                + vel.cross_motion(&joint_motion);
            data.velocity[body] = vel;
        }
        let inertia = &model.bodies[body].inertia;
        let h = momentum(inertia, &data.velocity[body]);
        data.force[body] = momentum(inertia, &data.acceleration[body]) + data.velocity[body].cross_force(&h);
    }
    backward_pass(model, data);
    &data.tau
}

/// The joint-space mass matrix M(q) (into `data.mass_matrix`, nv x nv, symmetric) by the
/// composite-rigid-body algorithm (Featherstone, ch. 6): each body's subtree inertia is gathered
/// toward the base once, and the entries of a joint's column are the projections of its
/// subtree's momentum under a unit joint rate onto the joints it hangs from, so only ancestor
/// pairs are ever visited (a hand joint touches at most the 6 + 14 coordinates above it). Base
/// rows and columns are the pelvis-frame force and moment, as Pinocchio's free flyer.
pub fn mass_matrix<'d>(
    model: &RobotModel,
    data: &'d mut Data,
    world_from_base: &Isometry3<f64>,
    q: &[f64],
) -> &'d DMatrix<f64> {
    forward_kinematics(model, data, world_from_base, q);
    // A subtree's inertia is again a rigid body's (mass, centre of mass, rotational inertia):
    // lumping keeps it three numbers and two small matrices instead of a 6 x 6 transform.
    for (body, c) in model.bodies.iter().zip(data.composite.iter_mut()) {
        c.clone_from(&body.inertia);
    }
    for body in (1..model.bodies.len()).rev() {
        let parent = model.bodies[body].parent.expect("non-root body has a parent");
        let lumped = data.composite[parent].lumped_with(&data.composite[body], &data.parent_from_body[body]);
        data.composite[parent] = lumped;
    }
    let m = &mut data.mass_matrix;
    m.fill(0.0);
    for body in 1..model.bodies.len() {
        let j = model.body_joint(body).expect("non-root body has a joint");
        let axis = model.joints[j].axis.into_inner();
        let mut force = momentum(&data.composite[body], &Motion::rotation(&axis, 1.0));
        m[(6 + j, 6 + j)] = axis.dot(&force.angular);
        let mut k = body;
        while let Some(parent) = model.bodies[k].parent {
            force = force_to_parent(&data.parent_from_body[k], &force);
            k = parent;
            match model.body_joint(k) {
                Some(jk) => {
                    let value = model.joints[jk].axis.dot(&force.angular);
                    m[(6 + jk, 6 + j)] = value;
                    m[(6 + j, 6 + jk)] = value;
                }
                None => {
                    for c in 0..3 {
                        m[(c, 6 + j)] = force.linear[c];
                        m[(6 + j, c)] = force.linear[c];
                        m[(3 + c, 6 + j)] = force.angular[c];
                        m[(6 + j, 3 + c)] = force.angular[c];
                    }
                }
            }
        }
    }
    // The base block: the whole robot's momentum per unit base motion.
    for k in 0..6 {
        let mut unit = Motion::ZERO;
        if k < 3 {
            unit.linear[k] = 1.0;
        } else {
            unit.angular[k - 3] = 1.0;
        }
        let h = momentum(&data.composite[0], &unit);
        for c in 0..3 {
            m[(c, k)] = h.linear[c];
            m[(3 + c, k)] = h.angular[c];
        }
    }
    m
}

/// Accumulates body wrenches toward the base and projects them on the joints.
fn backward_pass(model: &RobotModel, data: &mut Data) {
    for body in (1..model.bodies.len()).rev() {
        let j = model.body_joint(body).expect("non-root body has a joint");
        let parent = model.bodies[body].parent.expect("non-root body has a parent");
        data.tau[6 + j] = model.joints[j].axis.dot(&data.force[body].angular);
        let to_parent = force_to_parent(&data.parent_from_body[body], &data.force[body]);
        data.force[parent] += to_parent;
    }
    let f0 = data.force[0];
    for c in 0..3 {
        data.tau[c] = f0.linear[c];
        data.tau[3 + c] = f0.angular[c];
    }
}

/// The generalized gravity vector g(q) (into `data.tau`): what the joints (and, for the first six,
/// an external support of the base) must exert to hold the robot still. RNEA with v = a = 0,
/// without its velocity terms.
pub fn gravity_torques<'d>(
    model: &RobotModel,
    data: &'d mut Data,
    world_from_base: &Isometry3<f64>,
    q: &[f64],
    gravity_world: &Vector3<f64>,
) -> &'d DVector<f64> {
    forward_kinematics(model, data, world_from_base, q);
    for body in 0..model.bodies.len() {
        let up = -(data.world_from_body[body].rotation.inverse() * gravity_world);
        let acceleration = Motion { linear: up, angular: Vector3::zeros() };
        data.force[body] = momentum(&model.bodies[body].inertia, &acceleration);
    }
    backward_pass(model, data);
    &data.tau
}

/// Total mass (kg) and world position of the centre of mass, after [`forward_kinematics`].
pub fn center_of_mass(model: &RobotModel, data: &Data) -> (f64, Vector3<f64>) {
    let mut mass = 0.0;
    let mut moment = Vector3::zeros();
    for (body, pose) in model.bodies.iter().zip(&data.world_from_body) {
        let m = body.inertia.mass_kg;
        mass += m;
        moment += m * (pose * Point3::from(body.inertia.com_m)).coords;
    }
    (mass, if mass > 0.0 { moment / mass } else { Vector3::zeros() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::urdf;

    fn sample_q(model: &RobotModel, k: f64) -> Vec<f64> {
        model
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| {
                let t = 0.5 + 0.45 * ((i as f64 + 1.0) * 1.7 + k).sin();
                j.limits.lower_rad + t * (j.limits.upper_rad - j.limits.lower_rad)
            })
            .collect()
    }

    /// M's columns are RNEA's torques for unit accelerations, at rest without gravity.
    #[test]
    fn mass_matrix_columns_are_rnea_of_unit_accelerations() {
        let model = urdf::h12();
        let mut data = Data::new(model);
        let base = Isometry3::from_parts(
            nalgebra::Translation3::new(0.2, 0.1, 0.9),
            UnitQuaternion::from_euler_angles(-0.3, 0.5, 1.0),
        );
        let q = sample_q(model, 1.1);
        let m = mass_matrix(model, &mut data, &base, &q).clone();
        assert!((&m - m.transpose()).amax() < 1e-12, "symmetric");
        let zeros = vec![0.0; model.nv()];
        let mut worst = 0.0f64;
        for c in 0..model.nv() {
            let mut a = zeros.clone();
            a[c] = 1.0;
            let column = rnea(model, &mut data, &base, &q, &zeros, &a, &Vector3::zeros()).clone();
            worst = worst.max((column - m.column(c)).amax());
        }
        assert!(worst < 1e-12, "worst difference {worst}");
        // The base block is the whole robot's inertia: its mass on the diagonal.
        assert!((m[(0, 0)] - model.total_mass_kg()).abs() < 1e-9);
        assert!(m.cholesky().is_some(), "positive definite");
    }

    #[test]
    fn gravity_torques_equal_rnea_at_rest() {
        let model = urdf::h12();
        let mut data = Data::new(model);
        let base = Isometry3::from_parts(
            nalgebra::Translation3::new(0.1, -0.3, 1.0),
            UnitQuaternion::from_euler_angles(0.4, -0.2, 2.0),
        );
        let q = sample_q(model, 0.3);
        let g = Vector3::new(0.0, 0.0, -9.81);
        let zeros = vec![0.0; model.nv()];
        let by_rnea = rnea(model, &mut data, &base, &q, &zeros, &zeros, &g).clone();
        let by_gravity = gravity_torques(model, &mut data, &base, &q, &g).clone();
        assert!((by_rnea - &by_gravity).amax() < 1e-10);
        // Holding the whole robot still takes its weight at the base: |f_base| = m g.
        let weight = model.total_mass_kg() * 9.81;
        assert!((by_gravity.fixed_rows::<3>(0).norm() - weight).abs() < 1e-9);
    }

    #[test]
    fn jacobian_matches_finite_differences_of_kinematics() {
        let model = urdf::h12();
        let mut data = Data::new(model);
        let base = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.2, 0.9),
            UnitQuaternion::from_euler_angles(-0.3, 0.5, 0.1),
        );
        let q = sample_q(model, 1.1);
        let frame = model.frame_index("left_hand_point").unwrap();
        forward_kinematics(model, &mut data, &base, &q);
        let p0 = frame_placement(model, &data, frame).translation.vector;
        let mut jac = DMatrix::zeros(3, model.nv());
        frame_jacobian(model, &data, frame, &mut jac, None);
        let h = 1e-7;
        for j in 0..model.nq() {
            let mut qh = q.clone();
            qh[j] += h;
            forward_kinematics(model, &mut data, &base, &qh);
            let ph = frame_placement(model, &data, frame).translation.vector;
            let numeric = (ph - p0) / h;
            assert!((numeric - jac.column(6 + j)).norm() < 1e-6, "joint {j}");
        }
    }
}
