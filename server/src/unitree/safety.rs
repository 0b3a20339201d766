//! The safety state machine between the controller and a real robot's motors. It runs at the
//! state rate (500 Hz) on the DDS thread, independent of the 50 Hz control loop, and decides
//! every command that goes out:
//!
//! ```text
//! waiting_for_state ──valid state──▶ zero_torque ──0.5 s of valid states──▶ soft_move (2 s to the
//! default pose) ──▶ hold ──operator "start"──▶ running (the controller's commands)
//!        any state but waiting ──fault──▶ damping (latched) ──operator "rearm"──▶ soft_move
//! ```
//!
//! Faults: no valid state for [`STALE_AFTER_S`]; [`CRC_ERROR_BURST`] bad CRCs in a row; the
//! controller's command non-finite or older than [`STALE_AFTER_S`] while running; a joint beyond
//! its limit by more than [`JOINT_LIMIT_MARGIN_RAD`]; the operator's e-stop; the last controlling
//! viewer gone; the server stopping. Damping is `kp = 0`, `kd = DAMPING_KD`: the robot sinks
//! slowly instead of falling at full speed or fighting a fault.

use crate::model::JointTables;
use crate::model::tables::GainSet;
use crate::robot::{JointCommand, OperatorRequest, RobotState, SafetyStatus};

/// No valid state for this long means the link (or the robot) is gone, s.
pub const STALE_AFTER_S: f64 = 0.1;
/// Bad CRCs in a row that count as a broken link.
pub const CRC_ERROR_BURST: u32 = 5;
/// Limp motors this long after the first valid state, before the soft move (the operator sees
/// the state stream is sane, the robot is in its gantry), s.
pub const ZERO_TORQUE_S: f64 = 0.5;
/// The soft move from wherever the joints are to the default pose, s.
pub const SOFT_MOVE_S: f64 = 2.0;
/// Damping gain on every motor, N m s/rad.
pub const DAMPING_KD: f64 = 8.0;
/// The hand-over from the hold command to the controller's at start, s: the controller's first
/// targets and gains may differ from the hold's.
pub const START_BLEND_S: f64 = 0.5;
/// How far past a URDF limit a joint may be before it counts as a fault, rad (the limits are the
/// mechanical ones; a controller's targets are clamped inside them).
pub const JOINT_LIMIT_MARGIN_RAD: f64 = 0.1;

/// Where the supervisor is (see the module's diagram).
#[derive(Clone, Debug, PartialEq)]
pub enum Phase {
    /// No valid state yet: nothing is sent.
    WaitingForState,
    /// Limp motors (zero torque) for [`ZERO_TORQUE_S`] after the first valid state.
    ZeroTorque {
        /// When the phase began, s.
        since_s: f64,
    },
    /// Moving from where the joints were to the default pose over [`SOFT_MOVE_S`], at the training
    /// gains.
    SoftMove {
        /// When the phase began, s.
        since_s: f64,
        /// The joint angles the move starts from, rad.
        from_rad: Vec<f64>,
    },
    /// Holding the default pose at the training gains until the operator's `start`.
    Hold,
    /// The controller's commands, blended in from the hold command over [`START_BLEND_S`].
    Running {
        /// When the phase began, s.
        since_s: f64,
    },
    /// Damping every motor (`kp = 0`, `kd = DAMPING_KD`), latched until `rearm`.
    Damping {
        /// Why the supervisor went to damping (the first reason).
        reason: String,
    },
}

impl Phase {
    /// The phase's name as the UI and the logs show it (`waiting_for_state`, `zero_torque`,
    /// `soft_move`, `hold`, `running`, `damping`).
    pub fn name(&self) -> &'static str {
        match self {
            Phase::WaitingForState => "waiting_for_state",
            Phase::ZeroTorque { .. } => "zero_torque",
            Phase::SoftMove { .. } => "soft_move",
            Phase::Hold => "hold",
            Phase::Running { .. } => "running",
            Phase::Damping { .. } => "damping",
        }
    }
}

/// The supervisor. Times are the caller's clock (s, monotonic).
pub struct Supervisor {
    /// The current phase.
    pub phase: Phase,
    default_rad: Vec<f64>,
    hold_gains: JointCommand,
    lower_rad: Vec<f64>,
    upper_rad: Vec<f64>,
    last_valid_s: Option<f64>,
    last_q_rad: Vec<f64>,
    crc_errors_in_a_row: u32,
    /// Valid state messages received.
    pub states: u64,
    /// State messages refused (a bad CRC, or a non-finite value).
    pub crc_errors: u64,
    /// Phase changes, oldest first (for the log and the tests).
    pub transitions: Vec<(f64, &'static str, String)>,
}

impl Supervisor {
    /// A supervisor waiting for the first state, holding `tables`' default pose at the training
    /// gains, with `model`'s joint limits.
    pub fn new(model: &crate::model::RobotModel, tables: &JointTables) -> Supervisor {
        let default_rad = tables.default_pose();
        Supervisor {
            phase: Phase::WaitingForState,
            hold_gains: JointCommand::hold(&default_rad, &tables.gains(GainSet::Training)),
            last_q_rad: default_rad.clone(),
            default_rad,
            lower_rad: model.lower_limits(),
            upper_rad: model.upper_limits(),
            last_valid_s: None,
            crc_errors_in_a_row: 0,
            states: 0,
            crc_errors: 0,
            transitions: Vec::new(),
        }
    }

    fn enter(&mut self, now_s: f64, phase: Phase) {
        let detail = match &phase {
            Phase::Damping { reason } => reason.clone(),
            _ => String::new(),
        };
        self.transitions.push((now_s, phase.name(), detail));
        self.phase = phase;
    }

    /// Damping, unless already damping (the first reason stays).
    pub fn damp(&mut self, now_s: f64, reason: &str) {
        if !matches!(self.phase, Phase::Damping { .. }) {
            self.enter(now_s, Phase::Damping { reason: reason.to_string() });
        }
    }

    /// A state message whose CRC did not match (or that was unusable).
    pub fn bad_crc(&mut self, now_s: f64) {
        self.crc_errors += 1;
        self.crc_errors_in_a_row += 1;
        if self.crc_errors_in_a_row >= CRC_ERROR_BURST && self.phase != Phase::WaitingForState {
            self.damp(now_s, &format!("{CRC_ERROR_BURST} state messages in a row with a bad CRC"));
        }
    }

    /// A valid state message.
    /// A state message with a good CRC and a tick that moved on. A state with a non-finite
    /// value counts as a bad one (it is not kept: a soft move starting from it would command
    /// NaN targets with stiff gains).
    /// Whether the state was usable (only those go on to the estimators and the controller).
    pub fn valid_state(&mut self, now_s: f64, state: &RobotState) -> bool {
        let imu = &state.imu;
        let finite = state.q_rad.len() == self.default_rad.len()
            && state.q_rad.iter().chain(&state.dq_radps).chain(&state.tau_measured_nm).all(|v| v.is_finite())
            && imu
                .orientation
                .coords
                .iter()
                .chain(&imu.gyroscope_radps)
                .chain(&imu.accelerometer_mps2)
                .all(|v| v.is_finite());
        if !finite {
            self.bad_crc(now_s);
            return false;
        }
        self.states += 1;
        self.crc_errors_in_a_row = 0;
        self.last_valid_s = Some(now_s);
        self.last_q_rad.clone_from(&state.q_rad);
        if self.phase == Phase::WaitingForState {
            self.enter(now_s, Phase::ZeroTorque { since_s: now_s });
        }
        if matches!(self.phase, Phase::SoftMove { .. } | Phase::Hold | Phase::Running { .. }) {
            let beyond = state.q_rad.iter().enumerate().find(|&(j, q)| {
                *q < self.lower_rad[j] - JOINT_LIMIT_MARGIN_RAD || *q > self.upper_rad[j] + JOINT_LIMIT_MARGIN_RAD
            });
            if let Some((j, q)) = beyond {
                self.damp(now_s, &format!("joint {j} at {q:.3} rad is beyond its limit"));
            }
        }
        true
    }

    /// Applies an operator's request (`damp` anywhere; `start` from `hold`; `rearm` from `damping`
    /// with a fresh state); the error says why it does not apply now.
    pub fn request(&mut self, now_s: f64, request: OperatorRequest) -> Result<(), String> {
        match request {
            OperatorRequest::Damp(reason) => {
                self.damp(now_s, &reason);
                Ok(())
            }
            OperatorRequest::Start => match self.phase {
                Phase::Hold => {
                    self.enter(now_s, Phase::Running { since_s: now_s });
                    Ok(())
                }
                Phase::Running { .. } => Ok(()),
                _ => Err(format!("`start` works from `hold`; the robot is in `{}`", self.phase.name())),
            },
            OperatorRequest::Rearm => match self.phase {
                Phase::Damping { .. } if self.fresh(now_s) => {
                    let from_rad = self.last_q_rad.clone();
                    self.enter(now_s, Phase::SoftMove { since_s: now_s, from_rad });
                    Ok(())
                }
                Phase::Damping { .. } => Err("`rearm` needs a valid state from the robot; none is arriving".into()),
                _ => Err(format!("`rearm` works from `damping`; the robot is in `{}`", self.phase.name())),
            },
        }
    }

    fn fresh(&self, now_s: f64) -> bool {
        self.last_valid_s.is_some_and(|t| now_s - t <= STALE_AFTER_S)
    }

    /// The command to send now (none before the first valid state). `controller` is the control
    /// loop's latest command and when it was made.
    pub fn command(&mut self, now_s: f64, controller: Option<(&JointCommand, f64)>) -> Option<JointCommand> {
        if self.phase != Phase::WaitingForState && !matches!(self.phase, Phase::Damping { .. }) && !self.fresh(now_s) {
            let age_ms = self.last_valid_s.map_or(f64::INFINITY, |t| (now_s - t) * 1e3);
            self.damp(now_s, &format!("no valid rt/lowstate for {age_ms:.0} ms"));
        }
        if let Phase::ZeroTorque { since_s } = self.phase
            && now_s - since_s >= ZERO_TORQUE_S
        {
            let from_rad = self.last_q_rad.clone();
            self.enter(now_s, Phase::SoftMove { since_s: now_s, from_rad });
        }
        if let Phase::SoftMove { since_s, .. } = self.phase
            && now_s - since_s >= SOFT_MOVE_S
        {
            self.enter(now_s, Phase::Hold);
        }
        if matches!(self.phase, Phase::Running { .. }) {
            let n = self.default_rad.len();
            match controller {
                Some((_, made_s)) if now_s - made_s > STALE_AFTER_S => {
                    self.damp(now_s, &format!("the controller's command is {:.0} ms old", (now_s - made_s) * 1e3))
                }
                Some((c, _)) if !c.is_finite() => self.damp(now_s, "the controller's command is not finite"),
                Some((c, _))
                    if [&c.q_target_rad, &c.dq_target_radps, &c.kp, &c.kd, &c.tau_ff_nm]
                        .iter()
                        .any(|v| v.len() != n) =>
                {
                    self.damp(now_s, "the controller's command has the wrong number of motors")
                }
                Some(_) => {}
                None => self.damp(now_s, "no command from the controller"),
            }
        }
        let command = match &self.phase {
            Phase::WaitingForState => None,
            Phase::ZeroTorque { .. } => Some(JointCommand::zero_torque(&self.last_q_rad)),
            Phase::SoftMove { since_s, from_rad } => {
                let w = ((now_s - since_s) / SOFT_MOVE_S).clamp(0.0, 1.0);
                // Smoothstep: no jump in speed at either end.
                let w = w * w * (3.0 - 2.0 * w);
                let mut c = self.hold_gains.clone();
                for ((q, from), to) in c.q_target_rad.iter_mut().zip(from_rad).zip(&self.default_rad) {
                    *q = from + w * (to - from);
                }
                Some(c)
            }
            Phase::Hold => Some(self.hold_gains.clone()),
            Phase::Running { since_s } => controller.map(|(c, _)| {
                let w = ((now_s - since_s) / START_BLEND_S).clamp(0.0, 1.0);
                blend(&self.hold_gains, c, w)
            }),
            Phase::Damping { .. } => Some(JointCommand::damping(&self.last_q_rad, DAMPING_KD)),
        };
        // The last gate: nothing non-finite leaves, whatever the phase.
        match command {
            Some(c) if !c.is_finite() => {
                self.damp(now_s, "a non-finite command was about to be sent");
                Some(JointCommand::damping(&vec![0.0; self.default_rad.len()], DAMPING_KD))
            }
            other => other,
        }
    }

    /// Whether the controller's commands go to the motors.
    pub fn is_running(&self) -> bool {
        matches!(self.phase, Phase::Running { .. })
    }

    /// The supervisor's state for the UI at `now_s`: the phase, its detail, the message counts and
    /// the age of the last valid state.
    pub fn status(&self, now_s: f64) -> SafetyStatus {
        let detail = match &self.phase {
            Phase::Damping { reason } => reason.clone(),
            Phase::SoftMove { since_s, .. } => format!("{:.0} %", ((now_s - since_s) / SOFT_MOVE_S * 100.0).min(100.0)),
            Phase::Hold => "press start to hand the motors to the controller".into(),
            _ => String::new(),
        };
        SafetyStatus {
            state: self.phase.name(),
            detail,
            states: self.states,
            crc_errors: self.crc_errors,
            state_age_ms: self.last_valid_s.map(|t| (now_s - t) * 1e3),
        }
    }
}

/// `(1 - w) from + w to`, field by field.
fn blend(from: &JointCommand, to: &JointCommand, w: f64) -> JointCommand {
    let mix = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (1.0 - w) * x + w * y).collect();
    JointCommand {
        q_target_rad: mix(&from.q_target_rad, &to.q_target_rad),
        dq_target_radps: mix(&from.dq_target_radps, &to.dq_target_radps),
        kp: mix(&from.kp, &to.kp),
        kd: mix(&from.kd, &to.kd),
        tau_ff_nm: mix(&from.tau_ff_nm, &to.tau_ff_nm),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(q: Vec<f64>) -> RobotState {
        RobotState::at_rest(q)
    }

    fn supervisor() -> (Supervisor, Vec<f64>) {
        let tables = JointTables::h12();
        (Supervisor::new(crate::model::urdf::h12(), tables), tables.default_pose())
    }

    /// Every transition of the sequence, at 500 Hz: nothing before a state, limp, the soft move
    /// ending exactly on the default pose, hold, start, then damping 100 ms after the last state.
    #[test]
    fn the_sequence_runs_in_order_and_a_lost_state_means_damping() {
        let (mut s, q0) = supervisor();
        assert_eq!(s.command(0.0, None), None);
        assert!(s.request(0.0, OperatorRequest::Start).is_err());
        let bent: Vec<f64> = q0.iter().map(|q| q + 0.2).collect();
        let mut t = 0.0;
        let controller = JointCommand { kp: vec![1.0; q0.len()], ..JointCommand::zero_torque(&q0) };
        let mut seen = Vec::new();
        while t < 3.0 {
            s.valid_state(t, &state(bent.clone()));
            let c = s.command(t, Some((&controller, t))).expect("a command once a state came");
            if seen.last() != Some(&s.phase.name()) {
                seen.push(s.phase.name());
            }
            if s.phase.name() == "zero_torque" {
                assert!(c.kp.iter().chain(&c.kd).all(|g| *g == 0.0));
            }
            t += 0.002;
        }
        assert_eq!(seen, ["zero_torque", "soft_move", "hold"]);
        let hold = s.command(t, None).unwrap();
        assert_eq!(hold.q_target_rad, q0);
        assert!(hold.kp.iter().all(|k| *k > 0.0));
        s.request(t, OperatorRequest::Start).unwrap();
        // The hand-over blends from the hold command: halfway at 0.25 s, the controller's at 0.5 s.
        s.valid_state(t + 0.25, &state(q0.clone()));
        let half = s.command(t + 0.25, Some((&controller, t + 0.25))).unwrap();
        assert!((half.kp[0] - 0.5 * (hold.kp[0] + 1.0)).abs() < 1e-9, "{}", half.kp[0]);
        let t = t + START_BLEND_S;
        s.valid_state(t, &state(q0.clone()));
        assert_eq!(s.command(t, Some((&controller, t))).unwrap(), controller);
        // The state stops at `t`: still running at 98 ms, damping by 102 ms.
        let last = t;
        assert_eq!(s.command(last + 0.098, Some((&controller, last + 0.098))).unwrap(), controller);
        let damped = s.command(last + 0.102, Some((&controller, last + 0.102))).unwrap();
        assert_eq!(s.phase.name(), "damping");
        assert!(damped.kp.iter().all(|k| *k == 0.0) && damped.kd.iter().all(|k| *k == DAMPING_KD));
        // Latched: a returning state does not undo it; rearm does, with a fresh state.
        s.valid_state(last + 0.2, &state(q0.clone()));
        assert_eq!(s.command(last + 0.2, None).map(|c| c.kp[0]), Some(0.0));
        s.request(last + 0.2, OperatorRequest::Rearm).unwrap();
        assert_eq!(s.phase.name(), "soft_move");
    }

    /// The other faults: a CRC burst, a joint past its limit, a non-finite or old controller
    /// command, the e-stop; start is refused outside hold.
    #[test]
    fn every_fault_ends_in_damping() {
        let run_to_hold = || {
            let (mut s, q0) = supervisor();
            let mut t = 0.0;
            while s.phase != Phase::Hold {
                s.valid_state(t, &state(q0.clone()));
                s.command(t, None);
                t += 0.002;
            }
            (s, q0, t)
        };
        let (mut s, _, t) = run_to_hold();
        for k in 0..CRC_ERROR_BURST {
            assert_eq!(s.phase.name(), "hold", "after {k} bad CRCs");
            s.bad_crc(t);
        }
        assert!(matches!(&s.phase, Phase::Damping { reason } if reason.contains("CRC")));

        let (mut s, mut q, t) = run_to_hold();
        q[3] = 10.0;
        s.valid_state(t, &state(q));
        assert!(matches!(&s.phase, Phase::Damping { reason } if reason.contains("joint 3")));

        let (mut s, q0, t) = run_to_hold();
        s.request(t, OperatorRequest::Start).unwrap();
        let mut bad = JointCommand::zero_torque(&q0);
        bad.kp[0] = f64::NAN;
        s.command(t, Some((&bad, t)));
        assert!(matches!(&s.phase, Phase::Damping { reason } if reason.contains("not finite")));

        let (mut s, q0, t) = run_to_hold();
        s.request(t, OperatorRequest::Start).unwrap();
        s.command(t, Some((&JointCommand::zero_torque(&q0), t - 0.15)));
        assert!(matches!(&s.phase, Phase::Damping { reason } if reason.contains("ms old")));

        let (mut s, q0, t) = run_to_hold();
        s.request(t, OperatorRequest::Start).unwrap();
        s.command(t, Some((&JointCommand::zero_torque(&q0[..12]), t)));
        assert!(matches!(&s.phase, Phase::Damping { reason } if reason.contains("number of motors")));

        // A state with NaN is not kept: the soft move after a rearm starts from the last good one.
        let (mut s, q0, t) = run_to_hold();
        s.request(t, OperatorRequest::Damp("test".into())).unwrap();
        let mut broken = q0.clone();
        broken[5] = f64::NAN;
        s.valid_state(t, &state(broken));
        assert_eq!(s.crc_errors, 1);
        s.request(t, OperatorRequest::Rearm).unwrap();
        let c = s.command(t + 0.05, None).unwrap();
        assert_eq!(s.phase.name(), "soft_move");
        assert!(c.is_finite() && c.kp[5] > 0.0);

        let (mut s, _, t) = run_to_hold();
        s.request(t, OperatorRequest::Damp("e-stop".into())).unwrap();
        assert!(matches!(&s.phase, Phase::Damping { reason } if reason == "e-stop"));
        assert!(s.request(t, OperatorRequest::Start).is_err());
    }
}
