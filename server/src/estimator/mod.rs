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

/// Why one arm's estimate is what it is (the estimator debugger): per arm joint, in chain order.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmExplanation {
    /// The joints, motor indices, torso to hand.
    pub joints: Vec<usize>,
    /// The motors' measured torques, N m.
    pub tau_measured_nm: Vec<f64>,
    /// The torques the model expects with no hand force, N m.
    pub tau_model_nm: Vec<f64>,
    /// What the force is solved from (`J^T F`), N m: the model's torque less the measured one
    /// (the dynamic estimator's low-passed).
    pub residual_nm: Vec<f64>,
    /// Each joint's share of the estimated force, torso frame, N: they sum to the estimate.
    pub contribution_n: Vec<Vector3<f64>>,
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

    /// Why the last sample's estimates of `kind` are what they are ([left, right]); `tau` the
    /// last sample's measured torques (motor order; the quasi-static estimator keeps none).
    pub fn explain(&self, kind: EstimatorKind, tau: &[f64]) -> Option<[ArmExplanation; 2]> {
        self.latest?;
        Some(match kind {
            EstimatorKind::QuasiStatic => self.quasi_static.explain(tau),
            EstimatorKind::Dynamic => self.dynamic.explain(),
        })
    }

    /// The last sample's estimates of `kind` ([left, right], torso frame), if any.
    pub fn latest(&self, kind: EstimatorKind) -> Option<[ForceEstimate; 2]> {
        self.latest.map(|both| both[kind as usize])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{ImuReading, RobotState};

    /// For both estimators the joints' shares sum to the estimate, and the residual is the
    /// model's torque less the measured one, on a posed arm under a load.
    #[test]
    fn the_joints_shares_sum_to_the_estimate() {
        let model = crate::model::urdf::h12();
        let tables = JointTables::h12();
        let mut estimators = HandForceEstimators::h12();
        let mut q = vec![0.0; model.joints.len()];
        for (k, &j) in tables.groups.left_arm.iter().enumerate() {
            q[j] = 0.3 - 0.1 * k as f64;
        }
        for (k, &j) in tables.groups.right_arm.iter().enumerate() {
            q[j] = -0.2 + 0.15 * k as f64;
        }
        let tau: Vec<f64> = (0..model.joints.len()).map(|j| 0.7 * (j as f64).sin()).collect();
        let state = RobotState {
            time_s: 0.0,
            q_rad: q.clone(),
            dq_radps: vec![0.0; q.len()],
            tau_measured_nm: tau.clone(),
            imu: ImuReading::level(),
        };
        let both = estimators.sample(&state, 0.005);
        for kind in EstimatorKind::ALL {
            let explained = estimators.explain(kind, &tau).expect("sampled");
            for (arm, estimate) in explained.iter().zip(both[kind as usize]) {
                let sum: Vector3<f64> = arm.contribution_n.iter().sum();
                assert!((sum - estimate.force_n).norm() < 1e-9, "{kind}: {sum:?} vs {:?}", estimate.force_n);
                assert!(estimate.force_n.norm() > 1.0, "{kind}: a load to explain");
                for k in 0..arm.joints.len() {
                    assert_eq!(arm.tau_measured_nm[k], tau[arm.joints[k]]);
                    let r = arm.tau_model_nm[k] - arm.tau_measured_nm[k];
                    assert!((r - arm.residual_nm[k]).abs() < 1e-9, "{kind}: joint {k}");
                }
            }
        }
    }
}
