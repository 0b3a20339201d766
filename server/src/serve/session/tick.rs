//! The per-period tick: the control loop over one control period of the robot, fall detection
//! (with damping on a real robot, the automatic reset in simulation) and restarting standing.

use super::{AUTO_RESET_AFTER_S, Session};
use crate::rerun_log::{Event, Sample};

impl Session {
    /// One wall-clock period (20 ms) of the server: runs as many control ticks as the speed,
    /// pause and pending single steps call for. Returns the ticks run.
    pub fn advance_wall_period(&mut self) -> u32 {
        let ticks = if self.paused {
            // Single steps go one per period so the browser sees each.
            let n = self.pending_steps.min(1);
            self.pending_steps -= n;
            n
        } else {
            self.tick_credit += self.speed;
            let n = self.tick_credit.floor();
            self.tick_credit -= n;
            n as u32
        };
        for _ in 0..ticks {
            self.tick();
        }
        // Also while paused (no ticks): the time cap holds.
        self.cap_recording();
        ticks
    }

    /// One control tick: sensors, control loop, one control period of the robot.
    pub fn tick(&mut self) {
        if self.auto_reset
            && self.robot.simulated().is_some()
            && self.fallen_at_s.is_some_and(|t| self.time_s - t >= AUTO_RESET_AFTER_S - 1e-9)
        {
            let fell = self.fallen_at_s.unwrap_or(0.0) - self.standing_since_s;
            self.notices.push(format!(
                "automatic reset {AUTO_RESET_AFTER_S:.0} s after the fall at {fell:.1} s (pose and forces kept)"
            ));
            let q_ub = self.targets.upper_body_rad.clone();
            // The reset runs one tick of its own.
            return self.reset_to(&q_ub);
        }
        let start = std::time::Instant::now();
        // The hand forces are the simulator's: set when the operator changes them, held since.
        let (state, report) = crate::closed_loop::control_period(&mut *self.robot, &mut self.control, &self.targets);
        if let Some(why) = &report.fallback {
            self.notices.push(why.clone());
            // On a real robot a failing controller means damping, not a stand-in controller.
            self.damp(&format!("controller fault: {why}"));
        }
        let measured_now = self.robot.state();
        let view = crate::robot::view_of(&mut *self.robot, &measured_now);
        self.time_s = measured_now.time_s;
        let fall_reason = match &view.truth {
            Some(truth) => truth.fall_reason.clone(),
            // A real robot: the evaluation's tilt criterion on the estimated torso.
            None => (view.torso_tilt_deg() > 60.0).then(|| "torso tilted past 60°".to_string()),
        };
        if let (Some(reason), None) = (&fall_reason, self.fallen_at_s) {
            self.fallen_at_s = Some(self.time_s);
            self.fall_reason = Some(reason.clone());
            self.log_event(Event::Fall { reason: reason.clone() });
            // A real robot that fell is put to damping (in simulation nothing happens).
            self.damp(&format!("fallen ({reason})"));
        }
        if let Some(logger) = self.logger.as_ref().filter(|l| l.is_active()) {
            logger.sample(Sample::from_tick(&view, &state, &report, &self.targets));
        }
        self.last = Some((state, report, view));
        self.check_recording_started();
        self.cap_recording();
        self.last_tick_compute_s = start.elapsed().as_secs_f64();
    }

    /// Restarts standing at the given upper-body pose, at rest; forces stay as they are.
    pub(super) fn reset_to(&mut self, q_ub: &[f64]) {
        let q = self.tables.pose_with_upper_body(q_ub);
        if let Some(sim) = self.robot.simulated() {
            // The simulator's reset restores its state at construction, hand forces (zero)
            // included: the operator's forces are put back right away.
            let forces = sim.hand_forces();
            sim.reset_standing(&q);
            sim.set_hand_forces(forces);
        }
        self.control.reset();
        self.targets.upper_body_rad = q_ub.to_vec();
        self.time_s = self.robot.state().time_s;
        self.standing_since_s = self.time_s;
        self.fallen_at_s = None;
        self.fall_reason = None;
        self.tick_credit = 0.0;
        self.last = None;
        // One tick so that a frame exists right away (also while paused).
        self.tick();
    }
}
