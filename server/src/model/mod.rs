//! The robot description: an immutable kinematic tree of rigid bodies with their inertias,
//! joint limits, named frames and geometry. Built once from a URDF (see [`urdf`]); every
//! algorithm in [`crate::dynamics`] reads it and writes into a separate `Data` workspace.
//!
//! Conventions (the same as Pinocchio's, so results compare one to one):
//! - body 0 is the floating base (the pelvis); every other body hangs from one revolute joint;
//! - bodies are stored parents first, and joint `i` moves body `i + 1`; joint order is the URDF's
//!   depth-first order, which for the H1_2 is Unitree's motor order;
//! - fixed links are not bodies: their inertia is lumped into the parent body and they remain
//!   as [`Frame`]s (imu_link, the hand points, ...).

pub mod joint_model;
pub mod tables;
pub mod urdf;

use nalgebra::{Isometry3, Matrix3, Point3, Unit, Vector3};

pub use joint_model::{JointDynamics, JointModel};
pub use tables::{JointTables, Preset};

/// Standard gravity, m/s^2, along -z of the world frame.
pub const STANDARD_GRAVITY_MPS2: f64 = 9.81;

/// A rigid body's mass properties, expressed in the body frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Inertia {
    pub mass_kg: f64,
    /// Centre of mass in the body frame, m.
    pub com_m: Vector3<f64>,
    /// Rotational inertia about the centre of mass, in body-frame axes, kg m^2.
    pub rotational_kgm2: Matrix3<f64>,
}

impl Inertia {
    pub fn zero() -> Self {
        Self { mass_kg: 0.0, com_m: Vector3::zeros(), rotational_kgm2: Matrix3::zeros() }
    }

    /// The inertia of `self` and `other` as one body; `other` is placed by `placement`
    /// (the pose of `other`'s frame in `self`'s frame).
    pub fn lumped_with(&self, other: &Inertia, placement: &Isometry3<f64>) -> Inertia {
        let mass_kg = self.mass_kg + other.mass_kg;
        if mass_kg <= 0.0 {
            return Inertia::zero();
        }
        let other_com = placement * Point3::from(other.com_m);
        let com_m = (self.com_m * self.mass_kg + other_com.coords * other.mass_kg) / mass_kg;
        let rotation = placement.rotation.to_rotation_matrix();
        let other_rot = rotation * other.rotational_kgm2 * rotation.transpose();
        // Parallel-axis theorem moves both inertias to the common centre of mass.
        let shift = |m: f64, d: Vector3<f64>| m * (Matrix3::identity() * d.dot(&d) - d * d.transpose());
        let rotational_kgm2 = self.rotational_kgm2
            + shift(self.mass_kg, self.com_m - com_m)
            + other_rot
            + shift(other.mass_kg, other_com.coords - com_m);
        Inertia { mass_kg, com_m, rotational_kgm2 }
    }
}

/// A primitive or mesh shape placed in its body's frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Shape {
    /// Pose of the shape in the body frame (the body frame is the joint frame of the URDF link).
    pub origin: Isometry3<f64>,
    pub geometry: Geometry,
    /// RGBA in 0..1, from the URDF material where it has one.
    pub rgba: Option<[f64; 4]>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Geometry {
    Box {
        size_m: Vector3<f64>,
    },
    /// A cylinder along its local z axis, as URDF defines it.
    Cylinder {
        radius_m: f64,
        length_m: f64,
    },
    /// A capsule along its local z axis; `length_m` is between the two sphere centres.
    Capsule {
        radius_m: f64,
        length_m: f64,
    },
    Sphere {
        radius_m: f64,
    },
    /// A mesh file (path as resolved by the loader) with a per-axis scale.
    Mesh {
        path: String,
        scale: Vector3<f64>,
    },
}

/// Range and actuator limits of a revolute joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    pub lower_rad: f64,
    pub upper_rad: f64,
    pub effort_nm: f64,
    pub velocity_radps: f64,
}

impl JointLimits {
    pub fn clamp(&self, q_rad: f64) -> f64 {
        q_rad.clamp(self.lower_rad, self.upper_rad)
    }
}

/// A revolute joint; it moves body `index + 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    pub name: String,
    /// Unit rotation axis in the child body's frame (which is also the joint frame).
    pub axis: Unit<Vector3<f64>>,
    pub limits: JointLimits,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    /// The URDF link name.
    pub name: String,
    /// Parent body index; `None` for the floating base.
    pub parent: Option<usize>,
    /// Pose of this body's joint frame in the parent body's frame at zero joint angle.
    pub placement_in_parent: Isometry3<f64>,
    /// Including every fixed link lumped into this body.
    pub inertia: Inertia,
    pub visuals: Vec<Shape>,
    pub collisions: Vec<Shape>,
}

/// A named frame fixed to a body: every URDF link is one (bodies at identity placement).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub name: String,
    pub body: usize,
    /// Pose of the frame in its body's frame.
    pub placement: Isometry3<f64>,
}

/// The immutable robot description.
#[derive(Clone, Debug)]
pub struct RobotModel {
    pub name: String,
    pub bodies: Vec<Body>,
    pub joints: Vec<Joint>,
    pub frames: Vec<Frame>,
    /// For each body, the indices of its child bodies.
    pub children: Vec<Vec<usize>>,
}

impl RobotModel {
    /// Number of actuated joints.
    pub fn nq(&self) -> usize {
        self.joints.len()
    }

    /// Number of generalized velocities: 6 for the floating base plus one per joint.
    pub fn nv(&self) -> usize {
        6 + self.joints.len()
    }

    /// Index of the joint, accepting the paper's aliases (`elbow_pitch`, `elbow_roll`).
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        let name = urdf::canonical_name(name);
        self.joints.iter().position(|j| j.name == name)
    }

    pub fn body_index(&self, name: &str) -> Option<usize> {
        let name = urdf::canonical_name(name);
        self.bodies.iter().position(|b| b.name == name)
    }

    pub fn frame_index(&self, name: &str) -> Option<usize> {
        let name = urdf::canonical_name(name);
        self.frames.iter().position(|f| f.name == name)
    }

    /// The frame, or an error naming it.
    pub fn frame(&self, name: &str) -> Result<&Frame, ModelError> {
        self.frame_index(name).map(|i| &self.frames[i]).ok_or_else(|| ModelError::MissingFrame(name.to_string()))
    }

    /// The body moved by joint `joint`.
    pub fn joint_body(&self, joint: usize) -> usize {
        joint + 1
    }

    /// The joint that moves `body`, `None` for the floating base.
    pub fn body_joint(&self, body: usize) -> Option<usize> {
        body.checked_sub(1)
    }

    pub fn total_mass_kg(&self) -> f64 {
        self.bodies.iter().map(|b| b.inertia.mass_kg).sum()
    }

    /// Joints from the floating base down to `body`, root first.
    pub fn joint_path(&self, body: usize) -> Vec<usize> {
        let mut path = Vec::new();
        let mut b = body;
        while let Some(joint) = self.body_joint(b) {
            path.push(joint);
            b = self.bodies[b].parent.expect("non-root body has a parent");
        }
        path.reverse();
        path
    }

    /// True when `ancestor` is `body` or lies on its path to the base.
    pub fn is_ancestor(&self, ancestor: usize, body: usize) -> bool {
        let mut b = Some(body);
        while let Some(i) = b {
            if i == ancestor {
                return true;
            }
            b = self.bodies[i].parent;
        }
        false
    }

    pub fn lower_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.limits.lower_rad).collect()
    }

    pub fn upper_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.limits.upper_rad).collect()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("URDF could not be parsed: {0}")]
    Parse(String),
    #[error("URDF has no root link (every link is some joint's child)")]
    NoRoot,
    #[error("URDF has several root links: {0:?}")]
    SeveralRoots(Vec<String>),
    #[error(
        "joint `{joint}` has type `{kind}`, which the model does not support (revolute, continuous and fixed only)"
    )]
    UnsupportedJoint { joint: String, kind: String },
    #[error("joint `{0}` names a link that does not exist")]
    DanglingJoint(String),
    #[error("the model has no frame `{0}`")]
    MissingFrame(String),
    #[error("the model has no joint `{0}`")]
    MissingJoint(String),
    #[error("joint tables: {0}")]
    Tables(String),
    #[error("reading `{path}`: {source}")]
    Io { path: String, source: std::io::Error },
}
