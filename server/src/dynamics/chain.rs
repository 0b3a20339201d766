//! A serial sub-chain of the tree, from a root body (the torso) to a tip frame (a hand point),
//! with its kinematics and gravity torques expressed in the root body's frame.
//!
//! The arm's joints only carry the arm, so the torques gravity puts on them depend on nothing but
//! the arm's angles and the gravity direction seen from the torso. Working in the torso frame
//! needs neither the base pose nor the legs: exactly the inputs of the hand-force estimator and
//! of hand IK, and seven joints' worth of work instead of the whole tree's.

use nalgebra::{Isometry3, Matrix3xX, Point3, UnitQuaternion, Vector3};

use crate::model::{Inertia, ModelError, RobotModel};

#[derive(Clone, Debug)]
pub struct KinematicChain {
    /// Model joint indices along the chain, root side first.
    pub joints: Vec<usize>,
    pub lower_rad: Vec<f64>,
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

    pub fn len(&self) -> usize {
        self.joints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    pub fn data(&self) -> ChainData {
        let n = self.len();
        ChainData {
            root_from_body: vec![Isometry3::identity(); n],
            root_from_tip: Isometry3::identity(),
            linear_jacobian: Matrix3xX::zeros(n),
            angular_jacobian: Matrix3xX::zeros(n),
            gravity_torques: vec![0.0; n],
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
}
