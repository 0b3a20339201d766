//! The dynamic estimator (`dynamic`): hand forces from the arm rows of the floating-base
//! equations of motion, right while the robot moves.
//!
//! The quasi-static estimate `F = (J^T)^+ (tau_g - tau)` takes every torque the motors exert
//! beyond gravity's for the hand force. While the arm or the torso accelerates, part of that
//! torque accelerates the arm itself (about 5 kg of arm at 1-3 m/s^2 is 5-15 N at the hand). The
//! arm's rows of the whole robot's equations of motion hold that part exactly:
//!
//! `tau + J^T F = M_aa ddq + M_ab a_torso + h(q, dq, omega_torso)`,
//!
//! and the ground's contact forces do not enter them (they act on the feet). Newton-Euler over the
//! arm chain on the moving torso (`KinematicChain::inverse_dynamics`) evaluates the right-hand
//! side without forming M: the torso's motion comes from the IMU on it (gyroscope, its finite
//! difference, and the accelerometer, which already holds gravity), `ddq` from the finite
//! difference of the measured joint rates, plus the motors' rotor inertia (armature). The joint
//! model (`crate::model::JointModel`: armature, damping, friction per joint) says what the
//! motor's torque loses before it reaches the link: `tau_link = tau - damping dq - friction
//! tanh(dq / v_s)`, so the residual is taken on that.
//!
//! Differencing amplifies sensor noise, so the residual `r = ID(q, dq, ddq, torso) - tau_meas`
//! goes through a first-order low-pass before the same damped `(J^T)^+` as the paper's
//! estimator maps it to the hand: filtering the whole residual filters the measured torque and
//! the inertial torques it is compared with alike, so neither leads the other. This is the
//! transfer function of a generalized-momentum observer of the same bandwidth (Haddadin, De Luca,
//! Albu-Schäffer, T-RO 2017) with the arm's inertia frozen over one sample, at a fraction of the
//! bookkeeping (no integral of the Coriolis terms).
//!
//! Call it at the sensor rate (200 Hz in simulation, the state's rate on a robot): every
//! sample's finite differences span one sensor period.

use nalgebra::{Isometry3, Vector3};

use super::{EstimatorConfig, ForceEstimate, force_from_joint_residual};
use crate::dynamics::{ChainData, KinematicChain, RootMotion};
use crate::model::{JointDynamics, JointModel, JointTables, ModelError, RobotModel};
use crate::robot::ImuReading;

/// Tuning of the dynamic estimator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DynamicConfig {
    /// Time constant of the low-pass on the torque residual, s. 10 ms: with the sensor noise of
    /// a real H1_2 (README) it keeps the force noise near 1 N while a step of load reaches 90 %
    /// within about 30 ms.
    pub filter_s: f64,
    /// Longest sample interval whose finite differences are trusted, s: after a gap (a lost
    /// state message, a pause) the accelerations are taken as zero for one sample.
    pub max_sample_interval_s: f64,
    /// The damped pseudo-inverse, as for the quasi-static estimator.
    pub pseudo_inverse: EstimatorConfig,
}

impl Default for DynamicConfig {
    fn default() -> Self {
        DynamicConfig { filter_s: 0.01, max_sample_interval_s: 0.05, pseudo_inverse: EstimatorConfig::default() }
    }
}

/// One arm: its chain, the previous sample's rates, the filtered residual.
#[derive(Clone, Debug)]
struct ArmState {
    chain: KinematicChain,
    data: ChainData,
    q: Vec<f64>,
    dq: Vec<f64>,
    ddq: Vec<f64>,
    tau: Vec<f64>,
    previous_dq: Option<Vec<f64>>,
    residual: Vec<f64>,
    filtered: Option<Vec<f64>>,
    /// The joint model's figures for this arm's joints (chain order).
    armature_kgm2: Vec<f64>,
    losses: Vec<JointDynamics>,
}

impl ArmState {
    fn new(chain: KinematicChain) -> ArmState {
        let n = chain.len();
        ArmState {
            data: chain.data(),
            chain,
            q: vec![0.0; n],
            dq: vec![0.0; n],
            ddq: vec![0.0; n],
            tau: vec![0.0; n],
            previous_dq: None,
            residual: vec![0.0; n],
            filtered: None,
            armature_kgm2: vec![0.0; n],
            losses: Vec::new(),
        }
    }
}

/// Both hands' dynamic estimator, from full motor-order vectors and the torso IMU.
#[derive(Clone, Debug)]
pub struct DynamicEstimator {
    arms: [ArmState; 2],
    /// The IMU frame in the torso frame.
    torso_from_imu: Isometry3<f64>,
    previous_angular_velocity: Option<Vector3<f64>>,
    config: DynamicConfig,
    joint_model: JointModel,
}

impl DynamicEstimator {
    /// The estimator for both arms of `model`: chains from the torso to the hand frames named by
    /// `tables`; fails unless the IMU frame is fixed to the torso. Assumes the project's joint
    /// model until [`DynamicEstimator::set_joint_model`].
    pub fn new(
        model: &RobotModel,
        tables: &JointTables,
        config: DynamicConfig,
    ) -> Result<DynamicEstimator, ModelError> {
        let f = &tables.frames;
        let imu = model.frame(&f.imu)?;
        let torso = model.body_index(&f.torso).ok_or_else(|| ModelError::MissingFrame(f.torso.clone()))?;
        if imu.body != torso {
            return Err(ModelError::Tables(format!("the IMU `{}` is not fixed to the torso `{}`", f.imu, f.torso)));
        }
        let arm = |hand: &str| KinematicChain::new(model, &f.torso, hand).map(ArmState::new);
        let mut estimator = DynamicEstimator {
            arms: [arm(&f.left_hand)?, arm(&f.right_hand)?],
            torso_from_imu: imu.placement,
            previous_angular_velocity: None,
            config,
            joint_model: JointModel::project(),
        };
        estimator.set_joint_model(&JointModel::project());
        Ok(estimator)
    }

    /// The joint model the estimate assumes (the project's until told otherwise).
    pub fn joint_model(&self) -> &JointModel {
        &self.joint_model
    }

    /// Assume `joint_model` (motor order) from the next sample on.
    pub fn set_joint_model(&mut self, joint_model: &JointModel) {
        for arm in &mut self.arms {
            // The chain's joints are motor indices, in chain order.
            arm.losses = arm.chain.joints.iter().map(|&j| joint_model.joints[j]).collect();
            arm.armature_kgm2 = arm.losses.iter().map(|d| d.armature_kgm2).collect();
        }
        self.joint_model = joint_model.clone();
    }

    /// The estimator on the built-in H12 model and tables, default tuning.
    pub fn h12() -> DynamicEstimator {
        DynamicEstimator::new(crate::model::urdf::h12(), JointTables::h12(), DynamicConfig::default())
            .expect("the H12 model and tables agree")
    }

    /// The tuning it runs with.
    pub fn config(&self) -> &DynamicConfig {
        &self.config
    }

    /// Forget the previous sample (after a reset or a jump of the state).
    pub fn reset(&mut self) {
        self.previous_angular_velocity = None;
        for arm in &mut self.arms {
            arm.previous_dq = None;
            arm.filtered = None;
        }
    }

    /// The torso's motion in torso axes from the IMU, differencing the gyroscope over `dt_s`
    /// (`None`: no previous sample, angular acceleration taken as zero).
    fn torso_motion(&mut self, imu: &ImuReading, dt_s: Option<f64>) -> RootMotion {
        let omega = self.torso_from_imu.rotation * imu.gyroscope_radps;
        let alpha = match (self.previous_angular_velocity, dt_s) {
            (Some(previous), Some(dt)) => (omega - previous) / dt,
            _ => Vector3::zeros(),
        };
        self.previous_angular_velocity = Some(omega);
        torso_motion_from_imu(&self.torso_from_imu, omega, &imu.accelerometer_mps2, alpha)
    }

    /// One sensor sample: joint angles, rates and measured torques (motor order), the torso IMU,
    /// and the time since the previous sample. Returns [left, right], torso frame.
    pub fn sample(&mut self, q: &[f64], dq: &[f64], tau: &[f64], imu: &ImuReading, dt_s: f64) -> [ForceEstimate; 2] {
        let dt = (dt_s.is_finite() && dt_s > 0.0 && dt_s <= self.config.max_sample_interval_s).then_some(dt_s);
        let torso = self.torso_motion(imu, dt);
        let alpha = dt.map_or(1.0, |dt| dt / (self.config.filter_s.max(0.0) + dt));
        let config = self.config;
        self.arms.each_mut().map(|arm| {
            arm.chain.gather(q, &mut arm.q);
            arm.chain.gather(dq, &mut arm.dq);
            arm.chain.gather(tau, &mut arm.tau);
            match (&arm.previous_dq, dt) {
                (Some(previous), Some(dt)) => {
                    for ((a, v), p) in arm.ddq.iter_mut().zip(&arm.dq).zip(previous) {
                        *a = (v - p) / dt;
                    }
                }
                _ => arm.ddq.fill(0.0),
            }
            arm.previous_dq.get_or_insert_with(Vec::new).clone_from(&arm.dq);
            arm.chain.forward(&mut arm.data, &arm.q);
            arm.chain.inverse_dynamics(&mut arm.data, &arm.dq, &arm.ddq, &torso, &arm.armature_kgm2);
            // J^T F = ID - tau_link, with tau_link = tau - the joint's losses at its rate.
            let torques = arm.data.inverse_dynamics_torques.iter().zip(&arm.tau);
            for (((r, (id, t)), losses), dq) in arm.residual.iter_mut().zip(torques).zip(&arm.losses).zip(&arm.dq) {
                *r = if losses.damping_nms == 0.0 && losses.friction_nm == 0.0 {
                    id - t
                } else {
                    id - (t - losses.loss_torque_nm(*dq))
                };
            }
            // A non-finite sample (bad sensor data) leaves the filter as it was.
            if arm.residual.iter().all(|v| v.is_finite()) {
                match &mut arm.filtered {
                    Some(y) => {
                        for (y, r) in y.iter_mut().zip(&arm.residual) {
                            *y += alpha * (r - *y);
                        }
                    }
                    None => arm.filtered = Some(arm.residual.clone()),
                }
            }
            let filtered = arm.filtered.as_deref().unwrap_or(&arm.residual);
            force_from_joint_residual(&arm.data.linear_jacobian, filtered, &config.pseudo_inverse)
        })
    }
}

impl DynamicEstimator {
    /// Why the last [`sample`](Self::sample)'s estimates are what they are, [left, right]: per
    /// joint the measured torque, the model's (inverse dynamics on the torso's motion plus the
    /// joint's losses), the low-passed residual the force is solved from and each joint's share of
    /// the force (torso frame; the shares sum to the estimate).
    pub fn explain(&self) -> [super::ArmExplanation; 2] {
        let config = self.config;
        self.arms.each_ref().map(|arm| {
            let tau_model_nm = arm
                .data
                .inverse_dynamics_torques
                .iter()
                .zip(&arm.dq)
                .enumerate()
                .map(|(k, (id, dq))| id + arm.losses.get(k).map_or(0.0, |l| l.loss_torque_nm(*dq)))
                .collect();
            let residual = arm.filtered.as_deref().unwrap_or(&arm.residual).to_vec();
            super::ArmExplanation {
                joints: arm.chain.joints.clone(),
                tau_measured_nm: arm.tau.clone(),
                tau_model_nm,
                contribution_n: super::quasi_static::force_contributions(
                    &arm.data.linear_jacobian,
                    &residual,
                    &config.pseudo_inverse,
                ),
                residual_nm: residual,
            }
        })
    }
}

/// The torso's motion in torso axes from an IMU fixed to it (`torso_from_imu`): its angular
/// velocity and acceleration (the gyroscope turned into torso axes, and its difference) and the
/// accelerometer in the IMU's axes, as the arm chain's inverse dynamics takes it.
pub fn torso_motion_from_imu(
    torso_from_imu: &Isometry3<f64>,
    angular_velocity_radps: Vector3<f64>,
    accelerometer_mps2: &Vector3<f64>,
    angular_acceleration_radps2: Vector3<f64>,
) -> RootMotion {
    let to_torso = torso_from_imu.rotation;
    let (omega, alpha) = (angular_velocity_radps, angular_acceleration_radps2);
    // The accelerometer reads at the IMU; the torso origin is offset from it by -p on the same
    // rigid body.
    let offset = -torso_from_imu.translation.vector;
    let specific_force = to_torso * accelerometer_mps2 + alpha.cross(&offset) + omega.cross(&omega.cross(&offset));
    RootMotion {
        angular_velocity_radps: omega,
        angular_acceleration_radps2: alpha,
        specific_force_mps2: specific_force,
    }
}
