//! A serial sub-chain of the tree, from a root body (the torso) to a tip frame (a hand point),
//! with its kinematics and gravity torques expressed in the root body's frame.
//!
//! The arm's joints only carry the arm, so the torques gravity puts on them depend on nothing but
//! the arm's angles and the gravity direction seen from the torso. Working in the torso frame
//! needs neither the base pose nor the legs: exactly the inputs of the hand-force estimator and
//! of hand IK, and seven joints' worth of work instead of the whole tree's.

use nalgebra::{Isometry3, Matrix3xX, Point3, UnitQuaternion, Vector3};

use crate::model::{Inertia, ModelError, RobotModel};

/// A serial chain of the model's bodies from a root body to a tip frame, with what its kinematics
/// and dynamics need copied out of the model.
#[derive(Clone, Debug)]
pub struct KinematicChain {
    /// Model joint indices along the chain, root side first.
    pub joints: Vec<usize>,
    /// Lower position limit of each chain joint, rad.
    pub lower_rad: Vec<f64>,
    /// Upper position limit of each chain joint, rad.
    pub upper_rad: Vec<f64>,
    /// Joint frame of each chain body in the previous one's (the first in the root body's).
    placements: Vec<Isometry3<f64>>,
    axes: Vec<Vector3<f64>>,
    inertias: Vec<Inertia>,
    /// The tip frame in the last chain body.
    tip_in_last: Isometry3<f64>,
}

/// Workspace and results for one chain.
#[derive(Clone, Debug)]
pub struct ChainData {
    /// Each chain body's frame in the root body's frame.
    pub root_from_body: Vec<Isometry3<f64>>,
    /// The tip frame in the root body's frame.
    pub root_from_tip: Isometry3<f64>,
    /// d(tip position)/dq, in the root frame (3 x n).
    pub linear_jacobian: Matrix3xX<f64>,
    /// d(tip rotation vector)/dq, in the root frame (3 x n).
    pub angular_jacobian: Matrix3xX<f64>,
    /// Torques the joints must exert to hold the chain still against gravity, N m.
    pub gravity_torques: Vec<f64>,
    /// Torques the joints must exert for the motion given to [`KinematicChain::inverse_dynamics`]
    /// with nothing touching the chain, N m.
    pub inverse_dynamics_torques: Vec<f64>,
    /// Per body, root-frame axes: angular velocity, angular acceleration, and the origin's linear
    /// acceleration minus gravity (scratch of the inverse dynamics).
    angular_velocity: Vec<Vector3<f64>>,
    angular_acceleration: Vec<Vector3<f64>>,
    origin_acceleration: Vec<Vector3<f64>>,
}

/// How the chain's root body moves, in the root body's axes, as an IMU fixed to it measures it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RootMotion {
    /// Angular velocity (world, in root axes), rad/s.
    pub angular_velocity_radps: Vector3<f64>,
    /// Angular acceleration, rad/s^2.
    pub angular_acceleration_radps2: Vector3<f64>,
    /// The root origin's linear acceleration minus gravity (what an accelerometer there reads:
    /// at rest +9.81 upward), m/s^2. Gravity enters the dynamics only through this.
    pub specific_force_mps2: Vector3<f64>,
}

impl KinematicChain {
    /// The chain from `root_body` (excluded) to the frame `tip_frame`. Fails unless the bodies
    /// below the root along the way form an unbranched chain that ends at the tip's body.
    pub fn new(model: &RobotModel, root_body: &str, tip_frame: &str) -> Result<KinematicChain, ModelError> {
        let root = model.body_index(root_body).ok_or_else(|| ModelError::MissingFrame(root_body.to_string()))?;
        let tip = model.frame(tip_frame)?;
        let path = model.joint_path(tip.body);
        let start = path
            .iter()
            .position(|&j| model.bodies[model.joint_body(j)].parent == Some(root))
            .ok_or_else(|| ModelError::Tables(format!("`{tip_frame}` does not hang from `{root_body}`")))?;
        let joints: Vec<usize> = path[start..].to_vec();
        for (k, &j) in joints.iter().enumerate() {
            let body = model.joint_body(j);
            let children = &model.children[body];
            let next = joints.get(k + 1).map(|&n| model.joint_body(n));
            let unbranched = match next {
                Some(n) => children.as_slice() == [n],
                None => children.is_empty(),
            };
            if !unbranched {
                return Err(ModelError::Tables(format!(
                    "the chain `{root_body}` -> `{tip_frame}` branches at `{}`: its gravity torques would miss bodies",
                    model.bodies[body].name
                )));
            }
        }
        Ok(KinematicChain {
            lower_rad: joints.iter().map(|&j| model.joints[j].limits.lower_rad).collect(),
            upper_rad: joints.iter().map(|&j| model.joints[j].limits.upper_rad).collect(),
            placements: joints.iter().map(|&j| model.bodies[model.joint_body(j)].placement_in_parent).collect(),
            axes: joints.iter().map(|&j| model.joints[j].axis.into_inner()).collect(),
            inertias: joints.iter().map(|&j| model.bodies[model.joint_body(j)].inertia.clone()).collect(),
            tip_in_last: tip.placement,
            joints,
        })
    }

    /// Number of joints in the chain.
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// True when the chain has no joints.
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// A zeroed workspace sized for this chain, for the computations to write into.
    pub fn data(&self) -> ChainData {
        let n = self.len();
        ChainData {
            root_from_body: vec![Isometry3::identity(); n],
            root_from_tip: Isometry3::identity(),
            linear_jacobian: Matrix3xX::zeros(n),
            angular_jacobian: Matrix3xX::zeros(n),
            gravity_torques: vec![0.0; n],
            inverse_dynamics_torques: vec![0.0; n],
            angular_velocity: vec![Vector3::zeros(); n],
            angular_acceleration: vec![Vector3::zeros(); n],
            origin_acceleration: vec![Vector3::zeros(); n],
        }
    }

    /// The chain's joint angles out of a full model-order vector.
    pub fn gather(&self, q_model: &[f64], out: &mut [f64]) {
        for (o, &j) in out.iter_mut().zip(&self.joints) {
            *o = q_model[j];
        }
    }

    /// Kinematics of the chain at angles `q` (chain order): poses, tip, and both Jacobians.
    pub fn forward(&self, data: &mut ChainData, q: &[f64]) {
        assert_eq!(q.len(), self.len(), "chain forward: q has the wrong length");
        let mut pose = Isometry3::identity();
        for (k, angle) in q.iter().enumerate() {
            let rotation = UnitQuaternion::from_scaled_axis(self.axes[k] * *angle);
            pose = pose * self.placements[k] * rotation;
            data.root_from_body[k] = pose;
        }
        data.root_from_tip = pose * self.tip_in_last;
        let tip = data.root_from_tip.translation.vector;
        for k in 0..self.len() {
            let body = &data.root_from_body[k];
            let axis = body.rotation * self.axes[k];
            data.linear_jacobian.set_column(k, &axis.cross(&(tip - body.translation.vector)));
            data.angular_jacobian.set_column(k, &axis);
        }
    }

    /// Gravity torques for `gravity_in_root` (m/s^2, in the root body's frame), after
    /// [`forward`](Self::forward). Sign: the torques the motors apply to hold the pose, so that
    /// at rest with a force F on the tip the motors measure `gravity_torques - J^T F`.
    pub fn gravity_torques(&self, data: &mut ChainData, gravity_in_root: &Vector3<f64>) {
        // Sweeping from the tip, keep the mass and first mass moment of the bodies beyond each
        // joint: the gravity torque about joint k is axis_k . ((S_k - M_k o_k) x (-g)).
        let mut mass = 0.0;
        let mut moment = Vector3::zeros();
        for k in (0..self.len()).rev() {
            let body = &data.root_from_body[k];
            let inertia = &self.inertias[k];
            mass += inertia.mass_kg;
            moment += inertia.mass_kg * (body * Point3::from(inertia.com_m)).coords;
            let axis = body.rotation * self.axes[k];
            let lever_moment = moment - mass * body.translation.vector;
            data.gravity_torques[k] = axis.dot(&lever_moment.cross(&(-gravity_in_root)));
        }
    }

    /// Newton-Euler inverse dynamics of the chain on a moving root, after
    /// [`forward`](Self::forward): the joint torques (into `data.inverse_dynamics_torques`) that
    /// give joint rates `dq` and accelerations `ddq` (chain order) while the root moves as `root`
    /// says, with nothing touching the chain; `armature_kgm2` (chain order) adds each joint's
    /// rotor inertia times its `ddq`. With a force F on the tip the motors exert these torques minus
    /// `J^T F`. At rest this equals [`gravity_torques`](Self::gravity_torques) for gravity
    /// `-root.specific_force_mps2`.
    ///
    /// Classical (not spatial) accelerations, every vector in the root's axes: a uniform motion
    /// of the root changes no force, so its linear velocity is not needed, only what an IMU on it
    /// reads.
    pub fn inverse_dynamics(
        &self,
        data: &mut ChainData,
        dq: &[f64],
        ddq: &[f64],
        root: &RootMotion,
        armature_kgm2: &[f64],
    ) {
        assert_eq!(dq.len(), self.len(), "chain inverse dynamics: dq has the wrong length");
        assert_eq!(ddq.len(), self.len(), "chain inverse dynamics: ddq has the wrong length");
        assert_eq!(armature_kgm2.len(), self.len(), "chain inverse dynamics: the armature has the wrong length");
        let (mut omega, mut alpha, mut acc) =
            (root.angular_velocity_radps, root.angular_acceleration_radps2, root.specific_force_mps2);
        let mut origin = Vector3::zeros();
        // Outward: each body's angular motion and its origin's acceleration. Joint k's origin is
        // fixed in body k-1, so it moves with that body.
        for k in 0..self.len() {
            let body = &data.root_from_body[k];
            let axis = body.rotation * self.axes[k];
            let r = body.translation.vector - origin;
            acc += alpha.cross(&r) + omega.cross(&omega.cross(&r));
            alpha += axis * ddq[k] + omega.cross(&(axis * dq[k]));
            omega += axis * dq[k];
            origin = body.translation.vector;
            data.angular_velocity[k] = omega;
            data.angular_acceleration[k] = alpha;
            data.origin_acceleration[k] = acc;
        }
        // Inward: the force and moment (about the joint) each joint carries.
        let mut force = Vector3::zeros();
        let mut moment = Vector3::zeros();
        let mut outer_origin = Vector3::zeros();
        for k in (0..self.len()).rev() {
            let body = &data.root_from_body[k];
            let inertia = &self.inertias[k];
            let o = body.translation.vector;
            let (w, dw) = (data.angular_velocity[k], data.angular_acceleration[k]);
            let c = body.rotation * inertia.com_m;
            let com_acc = data.origin_acceleration[k] + dw.cross(&c) + w.cross(&w.cross(&c));
            let rotational = body.rotation.to_rotation_matrix();
            let inertia_root = rotational.matrix() * inertia.rotational_kgm2 * rotational.matrix().transpose();
            let body_force = inertia.mass_kg * com_acc;
            let body_moment = inertia_root * dw + w.cross(&(inertia_root * w));
            // The outer joint's load acts at its origin.
            let lever = if k + 1 < self.len() { outer_origin - o } else { Vector3::zeros() };
            moment += lever.cross(&force) + body_moment + c.cross(&body_force);
            force += body_force;
            outer_origin = o;
            let axis = body.rotation * self.axes[k];
            data.inverse_dynamics_torques[k] = axis.dot(&moment) + armature_kgm2[k] * ddq[k];
        }
    }
}
