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
}

impl Perception {
    pub fn new(model: &RobotModel, tables: &JointTables, estimator: EstimatorKind) -> Perception {
        Perception {
            estimators: HandForceEstimators::new(model, tables).expect("model and tables agree"),
            samples_since_tick: 0,
            estimator,
            encoder_force_filter_s: None,
            filtered_world_n: None,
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
        let encoder_world_n = self.filter(estimated_world_n, dt_s);
        Percept { estimates, estimated_world_n, encoder_world_n }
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
