//! The paper's quasi-static estimator (`quasi_static`): hand forces from joint torques, without
//! wrist sensors (SPEC 6):
//!
//! `F = -(J^T)^+ (tau - tau_g)` per hand, over that arm's seven joints.
//!
//! Sign convention: `F` is the force the environment applies to the robot at the hand point
//! (a 2 kg load hanging from the hand is F = (0, 0, -19.6) N in the world), and `tau` the torques
//! the arm's motors apply. Holding still, the motors balance gravity and the load:
//! `tau = tau_g - J^T F`, where `tau_g` are the gravity torques and `J` the hand point's linear
//! Jacobian over the arm joints. The estimate inverts that through `(J^T)^+ = (J J^T)^-1 J`.
//!
//! Everything is in the torso frame: the inputs are the arm angles, the arm torques and gravity
//! as seen in the torso frame (from the IMU on the torso), and so is the force returned. Rotate it
//! with the torso's world orientation to compare with world-frame forces.
//!
//! Near singular arm poses (J J^T nearly rank deficient) `(J J^T)^-1` amplifies torque noise
//! without bound; there the pseudo-inverse is damped (Maciejewski & Klein's scheme: damping grows
//! smoothly from zero as the smallest singular value of J falls below a threshold) and the
//! estimate is flagged, with its conditioning reported so a UI can show how far to trust it.

use nalgebra::{Matrix3, Matrix3xX, SymmetricEigen, Vector3};

use crate::dynamics::{ChainData, KinematicChain};
use crate::model::{JointTables, ModelError, RobotModel};

/// Tuning of the damped pseudo-inverse.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorConfig {
    /// Below this smallest singular value of J (m/rad, a lever arm) damping starts and the
    /// estimate is flagged: a torque error of e N m becomes a force error of up to e / sigma N.
    pub singular_threshold_m: f64,
    /// Damping factor lambda (m) reached at a fully singular pose.
    pub max_damping_m: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        // 3 cm: the H12's wrists give the hand point lever arms of 2-10 cm about the wrist axes
        // and 20-50 cm about the shoulder; below 3 cm, 0.1 N m of torque error is > 3 N of force.
        EstimatorConfig { singular_threshold_m: 0.03, max_damping_m: 0.03 }
    }
}

/// One hand's estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForceEstimate {
    /// Estimated force on the hand point, torso frame, N.
    pub force_n: Vector3<f64>,
    /// Smallest singular value of the hand point's Jacobian, m/rad.
    pub sigma_min_m: f64,
    /// Inverse condition number sigma_min / sigma_max of J, in [0, 1]; 0 is singular.
    pub inverse_condition: f64,
    /// Damping lambda^2 used, m^2 (0 away from singular poses).
    pub damping_m2: f64,
    /// True when the pose is near singular and the estimate is damped.
    pub near_singular: bool,
}

/// The estimator for one arm: its chain and a workspace, so estimates do not allocate.
#[derive(Clone, Debug)]
pub struct HandForceEstimator {
    chain: KinematicChain,
    data: ChainData,
    config: EstimatorConfig,
    residual: Vec<f64>,
}

impl HandForceEstimator {
    /// For the arm from `torso_body` to the hand frame `hand_frame`.
    pub fn new(
        model: &RobotModel,
        torso_body: &str,
        hand_frame: &str,
        config: EstimatorConfig,
    ) -> Result<HandForceEstimator, ModelError> {
        let chain = KinematicChain::new(model, torso_body, hand_frame)?;
        Ok(HandForceEstimator { data: chain.data(), residual: vec![0.0; chain.len()], chain, config })
    }

    /// The arm's chain, torso to hand point.
    pub fn chain(&self) -> &KinematicChain {
        &self.chain
    }

    /// Estimate from the arm's angles and measured torques (chain order, rad and N m) and gravity
    /// in the torso frame (m/s^2).
    pub fn estimate(&mut self, q_arm: &[f64], tau_arm: &[f64], gravity_in_torso: &Vector3<f64>) -> ForceEstimate {
        assert_eq!(tau_arm.len(), self.chain.len(), "estimate: tau has the wrong length");
        self.chain.forward(&mut self.data, q_arm);
        self.chain.gravity_torques(&mut self.data, gravity_in_torso);
        // J^T F = tau_g - tau.
        for (r, (tau, tau_g)) in self.residual.iter_mut().zip(tau_arm.iter().zip(&self.data.gravity_torques)) {
            *r = tau_g - tau;
        }
        force_from_joint_residual(&self.data.linear_jacobian, &self.residual, &self.config)
    }

    /// Why the last [`estimate`](Self::estimate) is what it is: per joint the measured torque,
    /// the model's (gravity alone) and each joint's share of the force (torso frame).
    pub fn explain(&self, tau_arm: &[f64]) -> super::ArmExplanation {
        super::ArmExplanation {
            joints: self.chain.joints.clone(),
            tau_measured_nm: tau_arm.to_vec(),
            tau_model_nm: self.data.gravity_torques.clone(),
            residual_nm: self.residual.clone(),
            contribution_n: force_contributions(&self.data.linear_jacobian, &self.residual, &self.config),
        }
    }

    /// The torques the arm's motors measure at rest under a hand force `force_in_torso`:
    /// `tau_g - J^T F` (the forward model the estimator inverts; used by tests and tools).
    pub fn static_torques(
        &mut self,
        q_arm: &[f64],
        force_in_torso: &Vector3<f64>,
        gravity_in_torso: &Vector3<f64>,
    ) -> Vec<f64> {
        self.chain.forward(&mut self.data, q_arm);
        self.chain.gravity_torques(&mut self.data, gravity_in_torso);
        let jt_f = self.data.linear_jacobian.transpose() * force_in_torso;
        self.data.gravity_torques.iter().zip(jt_f.iter()).map(|(g, f)| g - f).collect()
    }
}

/// Both hands, from full motor-order vectors.
#[derive(Clone, Debug)]
pub struct BimanualEstimator {
    /// The left arm's estimator.
    pub left: HandForceEstimator,
    /// The right arm's estimator.
    pub right: HandForceEstimator,
    q_arm: Vec<f64>,
    tau_arm: Vec<f64>,
}

impl BimanualEstimator {
    /// Both arms' estimators, torso to the hand frames named by `tables`; fails unless each chain's
    /// joints are the arm group `tables` lists.
    pub fn new(
        model: &RobotModel,
        tables: &JointTables,
        config: EstimatorConfig,
    ) -> Result<BimanualEstimator, ModelError> {
        let f = &tables.frames;
        let left = HandForceEstimator::new(model, &f.torso, &f.left_hand, config)?;
        let right = HandForceEstimator::new(model, &f.torso, &f.right_hand, config)?;
        for (arm, chain, listed) in
            [("left", left.chain(), &tables.groups.left_arm), ("right", right.chain(), &tables.groups.right_arm)]
        {
            if &chain.joints != listed {
                return Err(ModelError::Tables(format!(
                    "the {arm} hand's chain is joints {:?}, the tables list {listed:?}",
                    chain.joints
                )));
            }
        }
        let n = left.chain().len();
        Ok(BimanualEstimator { left, right, q_arm: vec![0.0; n], tau_arm: vec![0.0; n] })
    }

    /// The H12's estimator with default tuning.
    pub fn h12() -> BimanualEstimator {
        BimanualEstimator::new(crate::model::urdf::h12(), JointTables::h12(), EstimatorConfig::default())
            .expect("the H12 model and tables agree")
    }

    /// Why the last [`estimate`](Self::estimate) (with the same `tau`, motor order) is what it is,
    /// [left, right].
    pub fn explain(&self, tau: &[f64]) -> [super::ArmExplanation; 2] {
        [&self.left, &self.right].map(|hand| {
            let tau_arm: Vec<f64> =
                hand.chain.joints.iter().map(|&j| tau.get(j).copied().unwrap_or(f64::NAN)).collect();
            hand.explain(&tau_arm)
        })
    }

    /// [left, right] estimates from joint angles `q` and measured torques `tau` (motor order).
    pub fn estimate(&mut self, q: &[f64], tau: &[f64], gravity_in_torso: &Vector3<f64>) -> [ForceEstimate; 2] {
        let mut out = [None, None];
        for (slot, hand) in out.iter_mut().zip([&mut self.left, &mut self.right]) {
            hand.chain.gather(q, &mut self.q_arm);
            hand.chain.gather(tau, &mut self.tau_arm);
            *slot = Some(hand.estimate(&self.q_arm, &self.tau_arm, gravity_in_torso));
        }
        out.map(|e| e.expect("both hands estimated"))
    }
}

/// Gravity in the torso frame from the torso's world orientation (e.g. the torso IMU's quaternion).
pub fn gravity_in_frame(
    world_from_frame: &nalgebra::UnitQuaternion<f64>,
    gravity_world: &Vector3<f64>,
) -> Vector3<f64> {
    world_from_frame.inverse() * gravity_world
}

/// Each joint's share of [`force_from_joint_residual`]'s force: the estimate is linear in the
/// residual, `F = W J r` with `W = (J J^T + lambda^2 I)^-1`, so joint k contributes `W J_k r_k`
/// and the shares sum to the estimate (the estimator debugger shows which joint carries an error).
pub fn force_contributions(jac: &Matrix3xX<f64>, residual: &[f64], config: &EstimatorConfig) -> Vec<Vector3<f64>> {
    let mut jjt = Matrix3::zeros();
    for k in 0..residual.len() {
        let column = jac.fixed_view::<3, 1>(0, k);
        jjt += column * column.transpose();
    }
    let damped = DampedInverse::of(jjt, config);
    let mut w = Matrix3::zeros();
    for i in 0..3 {
        if let Some(denominator) = damped.denominator(i) {
            let u = damped.eigen.eigenvectors.column(i);
            w += u * u.transpose() / denominator;
        }
    }
    residual.iter().enumerate().map(|(k, r)| w * jac.fixed_view::<3, 1>(0, k) * *r).collect()
}

/// `(J J^T + lambda^2 I)^-1` as its eigen-decomposition and the damping `lambda^2` chosen from
/// the smallest singular value (Maciejewski & Klein): the one place both the estimate and its
/// per-joint shares take it from.
struct DampedInverse {
    eigen: SymmetricEigen<f64, nalgebra::U3>,
    sigma_min_m: f64,
    inverse_condition: f64,
    damping_m2: f64,
    near_singular: bool,
}

impl DampedInverse {
    fn of(jjt: Matrix3<f64>, config: &EstimatorConfig) -> DampedInverse {
        let eigen = SymmetricEigen::new(jjt);
        let sigma_sq_min = eigen.eigenvalues.min().max(0.0);
        let sigma_sq_max = eigen.eigenvalues.max().max(f64::MIN_POSITIVE);
        let sigma_min_m = sigma_sq_min.sqrt();
        let threshold = config.singular_threshold_m;
        let near_singular = sigma_min_m < threshold;
        let damping_m2 =
            if near_singular { (1.0 - (sigma_min_m / threshold).powi(2)) * config.max_damping_m.powi(2) } else { 0.0 };
        DampedInverse {
            eigen,
            sigma_min_m,
            inverse_condition: (sigma_sq_min / sigma_sq_max).sqrt(),
            damping_m2,
            near_singular,
        }
    }

    /// `sigma_i^2 + lambda^2` of eigen-direction `i`, none where it is zero.
    fn denominator(&self, i: usize) -> Option<f64> {
        let denominator = self.eigen.eigenvalues[i].max(0.0) + self.damping_m2;
        (denominator > 0.0).then_some(denominator)
    }
}

/// The hand force F whose joint torques `J^T F` are `residual` (chain order, N m), through the
/// damped pseudo-inverse `(J J^T + lambda^2 I)^-1 J` of the hand point's linear Jacobian `jac`:
/// shared by every estimator, which differ only in how they get the residual.
pub fn force_from_joint_residual(jac: &Matrix3xX<f64>, residual: &[f64], config: &EstimatorConfig) -> ForceEstimate {
    // J r and J J^T, accumulated column by column: no temporaries.
    let mut j_residual = Vector3::zeros();
    let mut jjt = Matrix3::zeros();
    for (k, r) in residual.iter().enumerate() {
        let column = jac.fixed_view::<3, 1>(0, k);
        j_residual += column * *r;
        jjt += column * column.transpose();
    }
    // (J J^T + lambda^2 I)^-1 through its eigen-decomposition.
    let damped = DampedInverse::of(jjt, config);
    let mut force_n = Vector3::zeros();
    for i in 0..3 {
        if let Some(denominator) = damped.denominator(i) {
            let u = damped.eigen.eigenvectors.column(i);
            force_n += u * (u.dot(&j_residual) / denominator);
        }
    }
    ForceEstimate {
        force_n,
        sigma_min_m: damped.sigma_min_m,
        inverse_condition: damped.inverse_condition,
        damping_m2: damped.damping_m2,
        near_singular: damped.near_singular,
    }
}
