//! The simulated H12's motors, one law for every physics engine: the command (after the
//! randomized control delay), PD + feed-forward with the randomized gains, offsets and joint
//! injection noise, the effort limit and the torque-speed line, and the joint model's damping
//! and friction between motor and link. An engine reads the joint state, calls
//! [`Motors::torques`](crate::sim::actuation::Motors::torques) once per physics step and applies [`Motors::tau_link_nm`](crate::sim::actuation::Motors::tau_link_nm) to its links as
//! generalized forces; [`Motors::tau_nm`](crate::sim::actuation::Motors::tau_nm) is what the motors report (the estimator's input).

use std::collections::VecDeque;

use rand::Rng;
use rand::rngs::SmallRng;

use super::Randomization;
use crate::model::{JointModel, RobotModel};
use crate::robot::JointCommand;

/// The motors' state: what they follow, what waits out the delay, what they produced.
#[derive(Clone, Debug)]
pub struct Motors {
    command: JointCommand,
    /// Commands waiting out the control delay, with the step they take effect at.
    pending: VecDeque<(u64, JointCommand)>,
    /// Torques produced at the last step, motor order, N m.
    tau_nm: Vec<f64>,
    /// What reaches the links of that torque after the joints' damping and friction, N m.
    tau_link_nm: Vec<f64>,
}

impl Motors {
    /// Motors following `command`, having produced no torque yet.
    pub fn new(command: JointCommand) -> Motors {
        let nq = command.q_target_rad.len();
        Motors { command, pending: VecDeque::new(), tau_nm: vec![0.0; nq], tau_link_nm: vec![0.0; nq] }
    }

    /// The command being followed now.
    pub fn command(&self) -> &JointCommand {
        &self.command
    }

    /// The command being followed, to edit a few joints in place (bypasses the control delay).
    pub fn command_mut(&mut self) -> &mut JointCommand {
        &mut self.command
    }

    /// `command` from step `now_step + delay_steps` on (at once without a delay).
    pub fn set_command(&mut self, command: JointCommand, delay_steps: usize, now_step: u64) {
        assert_eq!(command.q_target_rad.len(), self.tau_nm.len(), "command has the wrong length");
        if delay_steps == 0 {
            self.pending.clear();
            self.command = command;
        } else {
            self.pending.push_back((now_step + delay_steps as u64, command));
        }
    }

    /// Torques the motors produced at the last step (what they report), N m.
    pub fn tau_nm(&self) -> &[f64] {
        &self.tau_nm
    }

    /// What reaches the links at the last step, N m.
    pub fn tau_link_nm(&self) -> &[f64] {
        &self.tau_link_nm
    }

    /// The motors' torques for physics step `step` at joint angles `q` and rates `dq`: takes the
    /// commands that are due, then fills [`Self::tau_nm`] and [`Self::tau_link_nm`].
    #[allow(clippy::too_many_arguments)]
    pub fn torques(
        &mut self,
        model: &RobotModel,
        joint_model: &JointModel,
        randomization: &Randomization,
        torque_speed_limit: bool,
        q: &[f64],
        dq: &[f64],
        step: u64,
        rng: &mut SmallRng,
    ) {
        while self.pending.front().is_some_and(|(due, _)| *due <= step) {
            self.command = self.pending.pop_front().expect("front exists").1;
        }
        let (c, r) = (&self.command, randomization);
        for j in 0..model.nq() {
            // Randomized motors: gains scaled, an offset on the actuated position.
            let kp = c.kp[j] * r.kp_scale[j];
            let kd = c.kd[j] * r.kd_scale[j];
            // Joint injection noise (the paper's q <- q + eps): the PD sees a perturbed angle.
            let injected = if r.joint_injection_rad > 0.0 {
                rng.random_range(-r.joint_injection_rad..r.joint_injection_rad)
            } else {
                0.0
            };
            let error = c.q_target_rad[j] + r.actuation_offset_rad[j] - (q[j] + injected);
            let tau = kp * error + kd * (c.dq_target_radps[j] - dq[j]) + c.tau_ff_nm[j];
            let limits = &model.joints[j].limits;
            let mut limit = limits.effort_nm;
            // A motor's torque-speed line: driving along its motion, the torque available falls
            // to zero at the rated speed (braking, against the motion, keeps the full torque).
            if torque_speed_limit && tau * dq[j] > 0.0 && limits.velocity_radps > 0.0 {
                limit *= (1.0 - dq[j].abs() / limits.velocity_radps).max(0.0);
            }
            self.tau_nm[j] = tau.clamp(-limit, limit);
            // The joint's losses (damping, friction) act between the motor and the link: the
            // motor's torque is what it reports, the link gets the rest.
            let losses = &joint_model.joints[j];
            self.tau_link_nm[j] = if losses.damping_nms == 0.0 && losses.friction_nm == 0.0 {
                self.tau_nm[j]
            } else {
                self.tau_nm[j] - losses.loss_torque_nm(dq[j])
            };
        }
    }
}
