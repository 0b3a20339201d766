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
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass in the body frame, m.
    pub com_m: Vector3<f64>,
    /// Rotational inertia about the centre of mass, in body-frame axes, kg m^2.
    pub rotational_kgm2: Matrix3<f64>,
}

impl Inertia {
    /// A massless body: zero mass, centre of mass at the origin, zero rotational inertia.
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
    /// The shape itself, in its own frame.
    pub geometry: Geometry,
    /// RGBA in 0..1, from the URDF material where it has one.
    pub rgba: Option<[f64; 4]>,
}

/// A shape's geometry in its local frame, as URDF describes it; lengths in m.
#[derive(Clone, Debug, PartialEq)]
pub enum Geometry {
    /// A box centred on its frame's origin.
    Box {
        /// Full side lengths along the local x, y and z axes, m.
        size_m: Vector3<f64>,
    },
    /// A cylinder along its local z axis, as URDF defines it.
    Cylinder {
        /// Radius, m.
        radius_m: f64,
        /// Length along the local z axis, m.
        length_m: f64,
    },
    /// A capsule along its local z axis; `length_m` is between the two sphere centres.
    Capsule {
        /// Radius of the two hemispheres and the cylinder between them, m.
        radius_m: f64,
        /// Distance between the two sphere centres, m.
        length_m: f64,
    },
    /// A sphere centred on its frame's origin.
    Sphere {
        /// Radius, m.
        radius_m: f64,
    },
    /// A mesh file (path as resolved by the loader) with a per-axis scale.
    Mesh {
        /// The mesh file's path (relative URDF names resolved against the URDF's folder).
        path: String,
        /// Scale factors along the mesh's x, y and z axes (1 where the URDF gives none).
        scale: Vector3<f64>,
    },
}

/// Range and actuator limits of a revolute joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    /// Lower position limit, rad (-inf for a continuous joint).
    pub lower_rad: f64,
    /// Upper position limit, rad (+inf for a continuous joint).
    pub upper_rad: f64,
    /// Largest torque the actuator gives, N m.
    pub effort_nm: f64,
    /// Largest joint speed, rad/s.
    pub velocity_radps: f64,
}

impl JointLimits {
    /// `q_rad` clamped into `[lower_rad, upper_rad]`.
    pub fn clamp(&self, q_rad: f64) -> f64 {
        q_rad.clamp(self.lower_rad, self.upper_rad)
    }
}

/// A revolute joint; it moves body `index + 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// The URDF joint name (the paper's aliases mapped onto Unitree's names).
    pub name: String,
    /// Unit rotation axis in the child body's frame (which is also the joint frame).
    pub axis: Unit<Vector3<f64>>,
    /// Position, torque and speed limits from the URDF.
    pub limits: JointLimits,
}

/// A rigid body of the tree: one URDF link that a revolute joint (or the floating base) moves, with
/// the fixed links below it lumped in.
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
    /// Shapes drawn for this body (URDF `<visual>`), in the body frame.
    pub visuals: Vec<Shape>,
    /// Contact shapes (URDF `<collision>`), in the body frame.
    pub collisions: Vec<Shape>,
}

/// A named frame fixed to a body: every URDF link is one (bodies at identity placement).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The URDF link name.
    pub name: String,
    /// Index of the body the frame is fixed to.
    pub body: usize,
    /// Pose of the frame in its body's frame.
    pub placement: Isometry3<f64>,
}

/// The immutable robot description.
#[derive(Clone, Debug)]
pub struct RobotModel {
    /// The URDF robot name.
    pub name: String,
    /// The rigid bodies, parents first; body 0 is the floating base.
    pub bodies: Vec<Body>,
    /// The revolute joints in motor order; joint `i` moves body `i + 1`.
    pub joints: Vec<Joint>,
    /// Every named frame: one per URDF link, plus those completed from the project's model.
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

    /// Index of the body (URDF link) named `name`, accepting the paper's aliases.
    pub fn body_index(&self, name: &str) -> Option<usize> {
        let name = urdf::canonical_name(name);
        self.bodies.iter().position(|b| b.name == name)
    }

    /// Index of the frame named `name`, accepting the paper's aliases.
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

    /// Mass of the whole robot, kg.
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

    /// Each joint's lower position limit, rad, in joint order.
    pub fn lower_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.limits.lower_rad).collect()
    }

    /// Each joint's upper position limit, rad, in joint order.
    pub fn upper_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.limits.upper_rad).collect()
    }
}

/// Why a robot model or its joint tables could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The URDF is not valid XML or not valid URDF; the parser's message.
    #[error("URDF could not be parsed: {0}")]
    Parse(String),
    /// No link is free of a parent joint, so there is no floating base.
    #[error("URDF has no root link (every link is some joint's child)")]
    NoRoot,
    /// More than one link has no parent joint; their names.
    #[error("URDF has several root links: {0:?}")]
    SeveralRoots(Vec<String>),
    /// A joint of a type other than revolute, continuous or fixed.
    #[error(
        "joint `{joint}` has type `{kind}`, which the model does not support (revolute, continuous and fixed only)"
    )]
    UnsupportedJoint {
        /// The joint's name.
        joint: String,
        /// Its URDF type (`prismatic`, `floating`, ...).
        kind: String,
    },
    /// A joint whose parent or child link does not exist; the joint's name.
    #[error("joint `{0}` names a link that does not exist")]
    DanglingJoint(String),
    /// No frame of that name in the model.
    #[error("the model has no frame `{0}`")]
    MissingFrame(String),
    /// No joint of that name in the model.
    #[error("the model has no joint `{0}`")]
    MissingJoint(String),
    /// The joint tables do not parse or do not match the model; what is wrong.
    #[error("joint tables: {0}")]
    Tables(String),
    /// A file could not be read.
    #[error("reading `{path}`: {source}")]
    Io {
        /// The file's path.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
}
