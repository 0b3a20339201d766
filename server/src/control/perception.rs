//! Perception: from the measured state to the hand forces a policy's encoder is given. One type,
//! [`Perception`], that the deployed control loop ([`super::ControlLoop`]) and the training
//! environment (`train::env`) both drive, so that a policy trains on exactly what it deploys on:
//!
//! sensor sample → both estimators at the sensor rate ([`Perception::sense`]) → at a control
//! tick the active estimator's latest estimate turned from the torso into the world frame → the
//! estimator's own encoder low-pass with its finite-value guard ([`Perception::perceive`]).
//!
//! The encoder's and the actor's inputs are then built from the [`Percept`] by the functions
//! beside the policy controller ([`super::encoder_input_into`],
//! [`super::policy_controller::observation_input`]), which training calls too.

use nalgebra::Vector3;

use crate::estimator::{EstimatorKind, ForceEstimate, HandForceEstimators};
use crate::model::{JointTables, RobotModel};
use crate::robot::RobotState;

/// What perception gives a control tick.
#[derive(Clone, Copy, Debug)]
pub struct Percept {
    /// The active estimator's view of both hands (torso frame, with conditioning).
    pub estimates: [ForceEstimate; 2],
    /// The estimated forces in the world frame, N.
    pub estimated_world_n: [Vector3<f64>; 2],
    /// The estimate low-passed for the encoder, world frame, N (finite always).
    pub encoder_world_n: [Vector3<f64>; 2],
    /// How far each hand's estimate can be trusted now, in [0, 1] ([`Confidence`]).
    pub confidence: [f64; 2],
}

/// When the estimate is not to be trusted: while the arm moves fast, a joint model that is off
/// (its damping, friction, rotor inertia) reads as hand force in proportion to the arm's speed
/// and acceleration, and near a singular pose the pseudo-inverse amplifies any error. The
/// confidence of a hand is 1 up to `trusted_speed_radps` of its fastest arm joint, falls linearly
/// to 0 at `untrusted_speed_radps`, and is 0 near a singular pose. The bounds (0.2, 0.6 rad/s)
/// are measured: with them an estimator whose joint model is off by 2x gives the encoder 8.0 N
/// of phantom force during the shaped C1 swing (17.0 N ungated; at 0.5, 1.5 rad/s: 13.8 N).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Confidence {
    /// Fastest arm-joint speed at which the estimate is fully trusted, rad/s.
    pub trusted_speed_radps: f64,
    /// Arm-joint speed from which the estimate is not trusted at all, rad/s.
    pub untrusted_speed_radps: f64,
    /// Hold the encoder's input while the estimate is not trusted: the encoder sees
    /// `c × estimate + (1 − c) × the last estimate seen while trusted`. Off by default (the
    /// shipped policies were trained and evaluated without it).
    pub gate_encoder: bool,
}

impl Default for Confidence {
    fn default() -> Self {
        Confidence { trusted_speed_radps: 0.2, untrusted_speed_radps: 0.6, gate_encoder: false }
    }
}

impl Confidence {
    /// The confidence of an estimate on an arm whose fastest joint turns at `speed_radps`.
    pub fn of(&self, speed_radps: f64, near_singular: bool) -> f64 {
        if near_singular || !speed_radps.is_finite() {
            return 0.0;
        }
        let span = (self.untrusted_speed_radps - self.trusted_speed_radps).max(1e-9);
        (1.0 - (speed_radps - self.trusted_speed_radps) / span).clamp(0.0, 1.0)
    }
}

/// The hand-force perception of one robot: both estimators, the choice between them and the
/// encoder's low-pass.
#[derive(Clone, Debug)]
pub struct Perception {
    estimators: HandForceEstimators,
    /// Sensor samples given to [`Perception::sense`] since the last [`Perception::perceive`].
    samples_since_tick: usize,
    /// The estimator whose output the controllers get.
    pub estimator: EstimatorKind,
    /// Time constant of the first-order low-pass on the estimate the encoder sees, s (0: none);
    /// `None`: the active estimator's own ([`EstimatorKind::encoder_force_filter_s`]). Not in the
    /// paper. The quasi-static estimate ignores the arm's own dynamics, so on a robot that sways
    /// under a trained policy it scatters by 7-15 N per axis around the true force (unbiased);
    /// measured on FAME standing under 25 N: RMS error 17.2 N raw, 5.6 N at 0.2 s, 4.6 N at
    /// 0.3 s, 4.9 N at 0.5 s.
    pub encoder_force_filter_s: Option<f64>,
    filtered_world_n: Option<[Vector3<f64>; 2]>,
    /// When to trust the estimate, and whether the encoder's input is held when not.
    pub confidence: Confidence,
    /// The encoder's input last seen with full confidence (world frame, N).
    trusted_world_n: Option<[Vector3<f64>; 2]>,
    arms: [Vec<usize>; 2],
    /// Whether each tick also explains its estimate (the UI's estimator debugger; off in
    /// training and evaluation, which never read it).
    pub explain: bool,
    explanation: Option<[crate::estimator::ArmExplanation; 2]>,
}

impl Perception {
    /// Perception for `model` with both estimators built from `tables` and `estimator` active;
    /// default confidence, the estimator's own encoder low-pass.
    pub fn new(model: &RobotModel, tables: &JointTables, estimator: EstimatorKind) -> Perception {
        Perception {
            estimators: HandForceEstimators::new(model, tables).expect("model and tables agree"),
            samples_since_tick: 0,
            estimator,
            encoder_force_filter_s: None,
            filtered_world_n: None,
            confidence: Confidence::default(),
            trusted_world_n: None,
            arms: [tables.groups.left_arm.clone(), tables.groups.right_arm.clone()],
            explain: false,
            explanation: None,
        }
    }

    /// The H12's perception with `estimator` active.
    pub fn h12(estimator: EstimatorKind) -> Perception {
        Perception::new(crate::model::urdf::h12(), JointTables::h12(), estimator)
    }

    /// After the robot was reset: the estimators' and the filter's memories go.
    pub fn reset(&mut self) {
        self.estimators.reset();
        self.samples_since_tick = 0;
        self.filtered_world_n = None;
        self.trusted_world_n = None;
        self.explanation = None;
    }

    /// The joint model the dynamic estimator assumes (armature, damping, friction per joint).
    pub fn set_joint_model(&mut self, joint_model: &crate::model::JointModel) {
        self.estimators.set_joint_model(joint_model);
    }

    /// The joint model the dynamic estimator assumes.
    pub fn joint_model(&self) -> &crate::model::JointModel {
        self.estimators.joint_model()
    }

    /// The encoder's low-pass in force now, s.
    pub fn effective_encoder_force_filter_s(&self) -> f64 {
        self.encoder_force_filter_s.unwrap_or(self.estimator.encoder_force_filter_s())
    }

    /// One sensor sample, `dt_s` after the previous one: the estimators run at the sensor rate
    /// (every physics step in simulation, every state message on a robot).
    pub fn sense(&mut self, state: &RobotState, dt_s: f64) {
        self.estimators.sample(state, dt_s);
        self.samples_since_tick += 1;
    }

    /// A control tick, `dt_s` after the previous one, on `state` (the latest sample): the
    /// estimate the encoder gets. A caller that did not [`sense`](Self::sense) since the last
    /// tick gets the estimators run here, once.
    pub fn perceive(&mut self, state: &RobotState, dt_s: f64) -> Percept {
        if self.samples_since_tick == 0 {
            self.sense(state, dt_s);
        }
        self.samples_since_tick = 0;
        let torso = state.imu.orientation;
        let estimates = self.estimators.latest(self.estimator).expect("sensed above");
        let estimated_world_n = estimates.map(|e| torso * e.force_n);
        let mut encoder_world_n = self.filter(estimated_world_n, dt_s);
        let confidence = [0, 1].map(|h| {
            let speed =
                self.arms[h].iter().map(|&j| state.dq_radps.get(j).map_or(f64::NAN, |v| v.abs())).fold(0.0, f64::max);
            self.confidence.of(speed, estimates[h].near_singular)
        });
        if self.confidence.gate_encoder {
            let trusted = self.trusted_world_n.get_or_insert(encoder_world_n);
            for h in 0..2 {
                let c = confidence[h];
                if c >= 1.0 {
                    trusted[h] = encoder_world_n[h];
                } else {
                    encoder_world_n[h] = encoder_world_n[h] * c + trusted[h] * (1.0 - c);
                }
            }
        }
        self.explanation = if self.explain {
            self.estimators.explain(self.estimator, &state.tau_measured_nm).map(|arms| {
                arms.map(|mut arm| {
                    for c in &mut arm.contribution_n {
                        *c = torso * *c;
                    }
                    arm
                })
            })
        } else {
            None
        };
        Percept { estimates, estimated_world_n, encoder_world_n, confidence }
    }

    /// The last tick's estimate explained ([left, right], the shares in the world frame like the
    /// tick's `estimated_world_n`), when [`explain`](Self::explain) is on.
    pub fn explanation(&self) -> Option<&[crate::estimator::ArmExplanation; 2]> {
        self.explanation.as_ref()
    }

    /// The low-passed estimate; a non-finite estimate is skipped so that it cannot poison the
    /// filter (before the first finite one the encoder sees zero).
    fn filter(&mut self, estimated: [Vector3<f64>; 2], dt_s: f64) -> [Vector3<f64>; 2] {
        let alpha = dt_s / (self.effective_encoder_force_filter_s().max(0.0) + dt_s);
        let finite = |f: &Vector3<f64>| f.iter().all(|v| v.is_finite());
        let filtered = match self.filtered_world_n {
            None => estimated.map(|f| if finite(&f) { f } else { Vector3::zeros() }),
            Some(mut y) => {
                for (y, x) in y.iter_mut().zip(&estimated) {
                    if finite(x) {
                        *y += alpha * (x - *y);
                    }
                }
                y
            }
        };
        self.filtered_world_n = Some(filtered);
        filtered
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Full trust up to 0.2 rad/s, none from 0.6 rad/s or near a singular pose.
    #[test]
    fn confidence_falls_with_the_arms_speed_and_near_singular_poses() {
        let c = Confidence::default();
        assert_eq!(c.of(0.0, false), 1.0);
        assert_eq!(c.of(0.2, false), 1.0);
        assert!((c.of(0.4, false) - 0.5).abs() < 1e-12);
        assert_eq!(c.of(0.6, false), 0.0);
        assert_eq!(c.of(0.1, true), 0.0);
        assert_eq!(c.of(f64::NAN, false), 0.0);
    }

    fn at_rest() -> RobotState {
        let tables = JointTables::h12();
        RobotState::at_rest(tables.default_pose())
    }

    /// The quasi-static estimator's filter (0.3 s) moves 1/16 of the way per 20 ms tick; the
    /// dynamic estimator's (none) passes the estimate through.
    #[test]
    fn the_encoder_low_pass_follows_the_active_estimator() {
        let mut p = Perception::h12(EstimatorKind::QuasiStatic);
        assert_eq!(p.effective_encoder_force_filter_s(), 0.3);
        p.encoder_force_filter_s = Some(0.0);
        assert_eq!(p.effective_encoder_force_filter_s(), 0.0);
        let mut p = Perception::h12(EstimatorKind::Dynamic);
        assert_eq!(p.effective_encoder_force_filter_s(), 0.0);
        let first = p.filter([Vector3::new(10.0, 0.0, 0.0), Vector3::zeros()], 0.02);
        assert_eq!(first[0].x, 10.0);
        p.encoder_force_filter_s = Some(0.3);
        let next = p.filter([Vector3::new(26.0, 0.0, 0.0), Vector3::zeros()], 0.02);
        assert!((next[0].x - (10.0 + 16.0 * 0.02 / 0.32)).abs() < 1e-12, "{}", next[0].x);
    }

    /// A non-finite estimate never reaches the encoder: zero before any finite one, the last
    /// filtered value after.
    #[test]
    fn a_non_finite_estimate_is_held_out_of_the_filter() {
        let mut p = Perception::h12(EstimatorKind::Dynamic);
        let nan = Vector3::new(f64::NAN, 0.0, 0.0);
        assert_eq!(p.filter([nan, Vector3::new(1.0, 2.0, 3.0)], 0.02), [Vector3::zeros(), Vector3::new(1.0, 2.0, 3.0)]);
        let held = p.filter([Vector3::new(5.0, 5.0, 5.0), nan], 0.02);
        assert_eq!(held, [Vector3::new(5.0, 5.0, 5.0), Vector3::new(1.0, 2.0, 3.0)]);
    }

    /// A tick with no sample since the last one samples once itself; after a reset the first
    /// tick starts from the estimate, not from the filter's old state.
    #[test]
    fn a_tick_without_samples_senses_once_and_a_reset_forgets() {
        let state = at_rest();
        let mut p = Perception::h12(EstimatorKind::QuasiStatic);
        let first = p.perceive(&state, 0.02);
        assert!(first.estimated_world_n.iter().all(|f| f.iter().all(|v| v.is_finite())));
        assert_eq!(p.samples_since_tick, 0);
        p.filtered_world_n = Some([Vector3::new(100.0, 0.0, 0.0); 2]);
        p.reset();
        let after = p.perceive(&state, 0.02);
        assert_eq!(after.encoder_world_n, after.estimated_world_n);
    }
}
