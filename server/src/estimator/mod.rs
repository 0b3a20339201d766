//! Hand forces without wrist sensors, from what the robot reports: joint angles, rates and
//! torques and the torso IMU. Two estimators, selectable by name everywhere (control loop, UI,
//! `fame eval --estimator`, training):
//!
//! - [`quasi_static`] (`quasi_static`): the paper's `F = -(J^T)^+ (tau - tau_g)`, exact at rest;
//! - [`dynamic`] (`dynamic`): the arm rows of the floating-base equations of motion, with the
//!   torso's motion from the IMU, right while the robot moves.
//!
//! Both run at the sensor rate on every sample ([`HandForceEstimators::sample`]), so switching
//! between them is seamless and either can be shown beside the other.

pub mod dynamic;
pub mod quasi_static;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use dynamic::{DynamicConfig, DynamicEstimator};
pub use quasi_static::{
    BimanualEstimator, EstimatorConfig, ForceEstimate, HandForceEstimator, force_from_joint_residual, gravity_in_frame,
};

use crate::model::{JointTables, RobotModel, STANDARD_GRAVITY_MPS2};
use crate::robot::RobotState;

/// Which estimator feeds the controllers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorKind {
    /// The paper's quasi-static estimate.
    QuasiStatic,
    /// The arm's dynamics on the moving torso.
    #[default]
    Dynamic,
}

impl EstimatorKind {
    /// Both estimators, in the order [`HandForceEstimators::sample`] returns them.
    pub const ALL: [EstimatorKind; 2] = [EstimatorKind::QuasiStatic, EstimatorKind::Dynamic];

    /// The estimator's name on the command line, in the UI and in files (`quasi_static`,
    /// `dynamic`).
    pub fn name(self) -> &'static str {
        match self {
            EstimatorKind::QuasiStatic => "quasi_static",
            EstimatorKind::Dynamic => "dynamic",
        }
    }

    /// The estimator called `name`, or an error listing the known names.
    pub fn from_name(name: &str) -> Result<EstimatorKind, String> {
        EstimatorKind::ALL.into_iter().find(|k| k.name() == name).ok_or_else(|| {
            let known: Vec<_> = EstimatorKind::ALL.iter().map(|k| k.name()).collect();
            format!("no estimator `{name}` (available: {})", known.join(", "))
        })
    }

    /// The low-pass FAME's encoder needs on this estimator's output, s (measured, README):
    /// the quasi-static estimate scatters by 7-15 N per axis on a swaying robot and needs 0.3 s;
    /// the dynamic one is filtered at the sensor rate already.
    pub fn encoder_force_filter_s(self) -> f64 {
        match self {
            EstimatorKind::QuasiStatic => 0.3,
            EstimatorKind::Dynamic => 0.0,
        }
    }
}

impl std::fmt::Display for EstimatorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Both estimators over both hands, sampled together.
#[derive(Clone, Debug)]
pub struct HandForceEstimators {
    quasi_static: BimanualEstimator,
    dynamic: DynamicEstimator,
    latest: Option<[[ForceEstimate; 2]; 2]>,
}

impl HandForceEstimators {
    /// Both estimators for `model`'s arms, with the chains and frames named by `tables`; the
    /// dynamic one assumes the project's joint model.
    pub fn new(model: &RobotModel, tables: &JointTables) -> Result<HandForceEstimators, crate::model::ModelError> {
        Ok(HandForceEstimators {
            quasi_static: BimanualEstimator::new(model, tables, EstimatorConfig::default())?,
            dynamic: DynamicEstimator::new(model, tables, DynamicConfig::default())?,
            latest: None,
        })
    }

    /// Both estimators on the built-in H12 model and tables.
    pub fn h12() -> HandForceEstimators {
        HandForceEstimators::new(crate::model::urdf::h12(), JointTables::h12()).expect("the H12 model and tables agree")
    }

    /// Forgets the previous sample and the latest estimates (after a reset or a jump of the state).
    pub fn reset(&mut self) {
        self.dynamic.reset();
        self.latest = None;
    }

    /// The joint model the dynamic estimator assumes (the quasi-static one models no joint).
    pub fn set_joint_model(&mut self, joint_model: &crate::model::JointModel) {
        self.dynamic.set_joint_model(joint_model);
    }

    /// The joint model the dynamic estimator assumes.
    pub fn joint_model(&self) -> &crate::model::JointModel {
        self.dynamic.joint_model()
    }

    /// One sample, `dt_s` after the previous one: both estimators' [left, right], torso frame.
    pub fn sample(&mut self, s: &RobotState, dt_s: f64) -> [[ForceEstimate; 2]; 2] {
        let g_torso = s.imu.orientation.inverse() * Vector3::new(0.0, 0.0, -STANDARD_GRAVITY_MPS2);
        let quasi = self.quasi_static.estimate(&s.q_rad, &s.tau_measured_nm, &g_torso);
        let dynamic = self.dynamic.sample(&s.q_rad, &s.dq_radps, &s.tau_measured_nm, &s.imu, dt_s);
        let both = [quasi, dynamic];
        self.latest = Some(both);
        both
    }

    /// The last sample's estimates of `kind` ([left, right], torso frame), if any.
    pub fn latest(&self, kind: EstimatorKind) -> Option<[ForceEstimate; 2]> {
        self.latest.map(|both| both[kind as usize])
    }
}
