//! The operator's commands: each [`ClientMessage`] checked, clamped to the [`limits`] with a
//! warning, and applied to the session's targets, the controller or the simulator.

use std::sync::atomic::Ordering;

use nalgebra::{Point3, Vector3};

use super::{Effect, ProbeRequest, Session, limits, rate_fits};
use crate::eval::Protocol;
use crate::ik::{self, HandTarget, IkConfig};
use crate::model::STANDARD_GRAVITY_MPS2;
use crate::rerun_log::Event;
use crate::robot::OperatorRequest;
use crate::serve::protocol::{Ack, ClientMessage, Hands, SafetyAction};

impl Session {
    /// The simulator, or the error a simulator-only command gets on a real robot.
    fn simulator_only(&mut self, what: &str) -> Result<&mut dyn crate::robot::SimulatedRobot, String> {
        self.robot
            .simulated()
            .ok_or_else(|| format!("`{what}` needs the simulated robot; this server drives a real one"))
    }

    /// Applies one operator command; the error is for the client, the state is unchanged then.
    pub fn apply(&mut self, message: &ClientMessage) -> Result<(Ack, Effect), String> {
        let mut warnings = Vec::new();
        let mut effect = Effect::None;
        match message {
            ClientMessage::HandTarget { hand, position } => {
                let torso = self.last.as_ref().map_or_else(Default::default, |l| l.2.bodies[self.torso_body]);
                // A target far out of reach is pulled in along its direction first: a point at
                // 1e308 m would overflow the frame change and put NaN into the arm targets.
                let from_torso = clamp_norm(
                    Vector3::from(*position) - torso.translation.vector,
                    limits::HAND_TARGET_M,
                    "hand target distance from the torso",
                    "m",
                    &mut warnings,
                );
                let in_torso = torso.inverse() * Point3::from(torso.translation.vector + from_torso);
                let arm = &mut self.arms[hand.index()];
                let start: Vec<f64> = arm.upper_body_slots.iter().map(|&s| self.targets.upper_body_rad[s]).collect();
                let target = HandTarget { position_m: in_torso.coords, orientation: None };
                let result = ik::solve(&arm.chain, &mut arm.data, &start, &target, &IkConfig::default());
                if !result.q.iter().all(|q| q.is_finite()) {
                    return Err(format!("{hand:?} hand target gives no finite arm pose; the arm keeps its targets"));
                }
                for (&slot, q) in arm.upper_body_slots.iter().zip(&result.q) {
                    self.targets.upper_body_rad[slot] = *q;
                }
                if !result.reached {
                    warnings.push(format!(
                        "{hand:?} hand target out of reach: the closest pose is {:.0} mm away",
                        result.position_error_m * 1e3
                    ));
                }
            }
            ClientMessage::Joint { name, value } => {
                let k = self.upper_body_names.iter().position(|n| n == name).ok_or_else(|| {
                    format!("`{name}` is not an upper-body joint ({})", self.upper_body_names.join(", "))
                })?;
                self.targets.upper_body_rad[k] = self.clamp_joint(k, *value, &mut warnings);
            }
            ClientMessage::UpperBody { q } => {
                if q.len() != self.upper_body_names.len() {
                    return Err(format!("`upper_body` needs {} angles, got {}", self.upper_body_names.len(), q.len()));
                }
                let clamped: Vec<f64> =
                    q.iter().enumerate().map(|(k, v)| self.clamp_joint(k, *v, &mut warnings)).collect();
                self.targets.upper_body_rad = clamped;
            }
            ClientMessage::Preset { name } => {
                self.targets.upper_body_rad = self.preset(name)?;
                self.log_event(Event::Preset { name: name.clone() });
            }
            ClientMessage::Force { hand, force } => {
                self.simulator_only("force")?;
                let mut forces = self.hand_forces();
                forces[hand.index()] = clamp_force(Vector3::from(*force), &mut warnings);
                self.set_hand_forces(forces);
                self.log_forces();
            }
            ClientMessage::Load { hands, mass_kg } => {
                self.simulator_only("load")?;
                let mass = clamp(*mass_kg, 0.0, limits::MASS_KG, "mass (kg)", &mut warnings);
                let down = Vector3::new(0.0, 0.0, -mass * STANDARD_GRAVITY_MPS2);
                let mut forces = self.hand_forces();
                for (i, on) in hand_mask(*hands).into_iter().enumerate() {
                    if on {
                        forces[i] = down;
                    }
                }
                self.set_hand_forces(forces);
                self.log_forces();
            }
            ClientMessage::RandomForces {} => {
                self.simulator_only("random_forces")?;
                // The evaluation's draw for trial k of a "live" configuration: each press the next.
                let spec = Protocol::default().trial("live", self.random_draws);
                self.random_draws += 1;
                self.set_hand_forces(spec.forces_n.map(Vector3::from));
                self.log_forces();
            }
            ClientMessage::ClearForces {} => {
                self.simulator_only("clear_forces")?;
                self.set_hand_forces([Vector3::zeros(); 2]);
                self.log_forces();
            }
            ClientMessage::Push { velocity } => {
                let v = Vector3::from(*velocity);
                let v = clamp_norm(v, limits::PUSH_MPS, "push", "m/s", &mut warnings);
                self.simulator_only("push")?.push(v);
            }
            ClientMessage::Controller { name } => {
                rate_fits(&self.control, self.robot.as_ref(), name)?;
                self.control.switch_to(name)?;
                self.log_event(Event::ControllerSwitch { to: name.clone() });
            }
            ClientMessage::BaseHeight { value } => {
                let [lo, hi] = limits::BASE_HEIGHT_M;
                self.targets.base_height_m = clamp(*value, lo, hi, "h_cmd (m)", &mut warnings);
            }
            ClientMessage::Pause {} => {
                self.simulator_only("pause")?;
                self.paused = true
            }
            ClientMessage::Resume {} => {
                self.paused = false;
                self.pending_steps = 0;
            }
            ClientMessage::Step { ticks } => {
                if !self.paused {
                    return Err("`step` works while paused; send `pause` first".into());
                }
                let n = ticks.unwrap_or(1).max(1);
                if n > limits::STEP_TICKS {
                    warnings.push(format!("{n} ticks clamped to {}", limits::STEP_TICKS));
                }
                self.pending_steps = (self.pending_steps + n.min(limits::STEP_TICKS)).min(limits::STEP_TICKS);
            }
            ClientMessage::Speed { value } => {
                self.simulator_only("speed")?;
                let [lo, hi] = limits::SPEED;
                self.speed = clamp(*value, lo, hi, "speed", &mut warnings);
            }
            ClientMessage::Reset { preset, clear_forces } => {
                self.simulator_only("reset")?;
                let q_ub = match preset {
                    Some(name) => self.preset(name)?,
                    None => self.targets.upper_body_rad.clone(),
                };
                if clear_forces.unwrap_or(false) {
                    self.set_hand_forces([Vector3::zeros(); 2]);
                }
                self.reset_to(&q_ub);
                self.log_event(Event::Reset { preset: preset.clone() });
            }
            ClientMessage::OracleForces { enabled } => {
                if *enabled {
                    self.simulator_only("oracle_forces")?;
                }
                self.control.oracle_forces = *enabled
            }
            // The connection handles it before a command gets here.
            ClientMessage::TakeOver {} => {}
            ClientMessage::Safety { action } => {
                let request = match action {
                    SafetyAction::Start => OperatorRequest::Start,
                    SafetyAction::Damp => OperatorRequest::Damp("e-stop from the UI".into()),
                    SafetyAction::Rearm => OperatorRequest::Rearm,
                };
                let supervisor = self
                    .robot
                    .supervisor()
                    .ok_or("`safety` is for a real robot; the simulated one has no supervisor")?;
                supervisor.request(request)?;
                match action {
                    // The controller takes over from a fresh history (it ran on the hold meanwhile).
                    SafetyAction::Start => self.control.reset(),
                    // A new start: the standing clock and the fall start over.
                    SafetyAction::Rearm => {
                        self.standing_since_s = self.time_s;
                        self.fallen_at_s = None;
                        self.fall_reason = None;
                    }
                    SafetyAction::Damp => {}
                }
                self.log_event(Event::Note(format!("safety: {action:?}")));
            }
            ClientMessage::Estimator { name } => {
                let kind = crate::estimator::EstimatorKind::from_name(name)?;
                if kind != self.control.perception.estimator {
                    self.control.perception.estimator = kind;
                    self.log_event(Event::Note(format!("hand-force estimator -> {kind}")));
                }
            }
            ClientMessage::Record { enabled: true } => self.start_recording()?,
            ClientMessage::Record { enabled: false } => effect = self.stop_recording()?,
            ClientMessage::Probe { hands, directions, max_force } => {
                if self.probe_running.load(Ordering::SeqCst) {
                    return Err("an envelope probe is already running; wait for its result".into());
                }
                let directions = directions.unwrap_or(26);
                if directions == 0 || directions > limits::PROBE_DIRECTIONS {
                    return Err(format!("`directions` must be 1..={}", limits::PROBE_DIRECTIONS));
                }
                let max_force_n =
                    clamp(max_force.unwrap_or(120.0), 5.0, limits::PROBE_FORCE_N, "probe force (N)", &mut warnings);
                let points = self.last.as_ref().map_or([[0.0; 3]; 2], |l| l.2.hand_points_world_m.map(|p| p.into()));
                effect = Effect::StartProbe(ProbeRequest {
                    bundles: self.bundles.clone(),
                    controller: self.active_controller().to_string(),
                    upper_body_rad: self.targets.upper_body_rad.clone(),
                    hands: hands.unwrap_or(Hands::Left),
                    directions,
                    max_force_n,
                    hand_points_m: points,
                    cancel: {
                        self.probe_cancel.store(false, Ordering::SeqCst);
                        self.probe_cancel.clone()
                    },
                });
            }
            ClientMessage::ProbeCancel {} => {
                if !self.probe_running.load(Ordering::SeqCst) {
                    return Err("no envelope probe is running".into());
                }
                self.probe_cancel.store(true, Ordering::SeqCst);
            }
            ClientMessage::AutoReset { enabled } => {
                if *enabled {
                    self.simulator_only("auto_reset")?;
                }
                self.auto_reset = *enabled;
            }
        }
        self.command_seq += 1;
        Ok((Ack { warnings, seq: self.command_seq }, effect))
    }

    fn preset(&self, name: &str) -> Result<Vec<f64>, String> {
        let ids: Vec<&str> = self.tables.presets.iter().map(|p| p.id.as_str()).collect();
        self.tables
            .preset(name)
            .map(|p| p.q_ub.clone())
            .ok_or_else(|| format!("unknown preset `{name}` ({})", ids.join(", ")))
    }

    fn clamp_joint(&self, k: usize, value: f64, warnings: &mut Vec<String>) -> f64 {
        clamp(value, self.lower_rad[k], self.upper_rad[k], &format!("{} (rad)", self.upper_body_names[k]), warnings)
    }
}

fn hand_mask(hands: Hands) -> [bool; 2] {
    match hands {
        Hands::Left => [true, false],
        Hands::Right => [false, true],
        Hands::Both => [true, true],
    }
}

fn clamp(value: f64, lo: f64, hi: f64, what: &str, warnings: &mut Vec<String>) -> f64 {
    let c = value.clamp(lo, hi);
    if c != value {
        warnings.push(format!("{what} {} clamped to {c} (range {lo}..{hi})", readable(value)));
    }
    c
}

fn clamp_force(f: Vector3<f64>, warnings: &mut Vec<String>) -> Vector3<f64> {
    clamp_norm(f, limits::FORCE_N, "force", "N", warnings)
}

/// `v` shortened to length `limit` if it is longer, with a warning. The norm is taken of `v`
/// divided by its largest component (between 1 and √3), so finite vectors whose plain norm would
/// overflow (components near 1e200) keep their direction instead of turning into NaN or zero.
fn clamp_norm(v: Vector3<f64>, limit: f64, what: &str, unit: &str, warnings: &mut Vec<String>) -> Vector3<f64> {
    let largest = v.amax();
    if largest == 0.0 {
        return v;
    }
    let direction = v / largest;
    let scaled_norm = direction.norm();
    let n = largest * scaled_norm;
    if n <= limit {
        return v;
    }
    let n = if n.abs() < 1e6 { format!("{n:.1}") } else { readable(n) };
    warnings.push(format!("{what} of {n} {unit} clamped to {limit} {unit}"));
    direction * (limit / scaled_norm)
}

/// A number as a person reads it: as typed while it is of everyday size, in scientific notation
/// with four significant digits beyond (1e308 in Rust's plain notation has 309 digits).
fn readable(x: f64) -> String {
    if x == 0.0 || (1e-4..1e6).contains(&x.abs()) { format!("{x}") } else { format!("{x:.3e}") }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use crate::eval::Protocol;
    use crate::model::{JointTables, STANDARD_GRAVITY_MPS2};
    use crate::serve::protocol::{Ack, ClientMessage, Hand, Hands};
    use crate::serve::session::{LoopStats, Session, SessionOptions, limits};

    /// A session over the simulator, opened as `fame serve` opens it (no bundles: `com_balance`
    /// and `force_balance`), one control period run.
    fn session() -> Session {
        let options = SessionOptions {
            bundles: Vec::new(),
            controller: "com_balance".into(),
            seed: 1,
            recordings: std::env::temp_dir().join("fame-session-command-tests"),
            recording_cap: (limits::RECORDING_S, limits::RECORDING_BYTES),
            joint_model: crate::model::JointModel::project(),
        };
        let robot = crate::backends::open(
            &crate::backends::RobotChoice::Simulated(crate::sim::Physics::Rapier),
            options.seed,
            &options.joint_model,
        )
        .expect("the simulator builds");
        Session::new(&options, robot).expect("a session over the simulator")
    }

    fn applied(session: &mut Session, message: ClientMessage) -> Ack {
        match session.apply(&message) {
            Ok((ack, _)) => ack,
            Err(why) => panic!("{message:?} refused: {why}"),
        }
    }

    fn refused(session: &mut Session, message: ClientMessage) -> String {
        match session.apply(&message) {
            Ok((ack, _)) => panic!("{message:?} applied: {ack:?}"),
            Err(why) => why,
        }
    }

    /// The hand forces the simulator applies, from its ground truth.
    fn true_forces(session: &mut Session) -> [Vector3<f64>; 2] {
        session.robot.simulated().expect("a simulated robot").truth().hand_forces_world_n
    }

    #[test]
    fn a_hand_force_is_clamped_to_its_limit_and_the_simulator_applies_it() {
        let mut s = session();
        assert_eq!(true_forces(&mut s), [Vector3::zeros(); 2]);
        let ack = applied(&mut s, ClientMessage::Force { hand: Hand::Left, force: [300.0, 0.0, 0.0] });
        assert_eq!(ack.warnings, ["force of 300.0 N clamped to 150 N"]);
        assert_eq!(true_forces(&mut s), [Vector3::new(limits::FORCE_N, 0.0, 0.0), Vector3::zeros()]);
        // In range: exactly as sent, and the other hand keeps its force.
        let ack = applied(&mut s, ClientMessage::Force { hand: Hand::Right, force: [10.0, -20.0, 30.0] });
        assert!(ack.warnings.is_empty(), "{:?}", ack.warnings);
        let expected = [Vector3::new(150.0, 0.0, 0.0), Vector3::new(10.0, -20.0, 30.0)];
        assert_eq!(true_forces(&mut s), expected);
        // The simulator holds them over control periods, and the frame shows them.
        for _ in 0..3 {
            s.tick();
        }
        assert_eq!(true_forces(&mut s), expected);
        let frame = s.frame(LoopStats::default());
        assert_eq!(frame.hands.map(|h| h.force_true_n), [Some([150.0, 0.0, 0.0]), Some([10.0, -20.0, 30.0])]);
    }

    #[test]
    fn a_force_too_large_for_a_plain_norm_is_clamped_along_its_direction() {
        let mut s = session();
        // |(1e200, -1e200, 0)| overflows as a plain norm: the clamp keeps the direction.
        let ack = applied(&mut s, ClientMessage::Force { hand: Hand::Right, force: [1e200, -1e200, 0.0] });
        assert_eq!(ack.warnings.len(), 1, "{:?}", ack.warnings);
        assert_eq!(ack.warnings, ["force of 1.414e200 N clamped to 150 N"]);
        let [left, right] = true_forces(&mut s);
        assert_eq!(left, Vector3::zeros());
        let side = limits::FORCE_N / 2f64.sqrt();
        assert!((right - Vector3::new(side, -side, 0.0)).norm() < 1e-9, "{right:?}");
        assert!((right.norm() - limits::FORCE_N).abs() < 1e-9, "{}", right.norm());
    }

    #[test]
    fn a_load_clamps_its_mass_and_clear_forces_zeroes_both_hands() {
        let mut s = session();
        let ack = applied(&mut s, ClientMessage::Load { hands: Hands::Both, mass_kg: 20.0 });
        assert_eq!(ack.warnings, ["mass (kg) 20 clamped to 15 (range 0..15)"]);
        let ack = applied(&mut s, ClientMessage::Load { hands: Hands::Both, mass_kg: 1e308 });
        assert_eq!(ack.warnings, ["mass (kg) 1.000e308 clamped to 15 (range 0..15)"]);
        let ack = applied(&mut s, ClientMessage::Load { hands: Hands::Both, mass_kg: 20.0 });
        assert_eq!(ack.warnings.len(), 1);
        let down = Vector3::new(0.0, 0.0, -limits::MASS_KG * STANDARD_GRAVITY_MPS2);
        assert_eq!(true_forces(&mut s), [down, down]);
        // One hand only: the other keeps its load.
        applied(&mut s, ClientMessage::Load { hands: Hands::Left, mass_kg: 2.0 });
        assert_eq!(true_forces(&mut s), [Vector3::new(0.0, 0.0, -2.0 * STANDARD_GRAVITY_MPS2), down]);
        s.tick();
        applied(&mut s, ClientMessage::ClearForces {});
        assert_eq!(true_forces(&mut s), [Vector3::zeros(); 2]);
        s.tick();
        assert_eq!(true_forces(&mut s), [Vector3::zeros(); 2]);
    }

    #[test]
    fn random_forces_are_the_protocols_draws_in_turn() {
        let mut s = session();
        for trial in 0..2 {
            applied(&mut s, ClientMessage::RandomForces {});
            let drawn = Protocol::default().trial("live", trial).forces_n;
            assert_eq!(true_forces(&mut s).map(|f| [f.x, f.y, f.z]), drawn, "press {trial}");
            assert_ne!(drawn, [[0.0; 3]; 2]);
        }
    }

    #[test]
    fn a_reset_keeps_the_forces_unless_told_to_clear_them() {
        let mut s = session();
        applied(&mut s, ClientMessage::Force { hand: Hand::Left, force: [10.0, 0.0, -20.0] });
        for _ in 0..3 {
            s.tick();
        }
        let before_s = s.time_s();
        // The simulator's own reset goes back to its state at construction (no forces): the
        // session puts the operator's back.
        applied(&mut s, ClientMessage::Reset { preset: None, clear_forces: None });
        assert!(s.time_s() < before_s, "{} s after the reset, {before_s} s before", s.time_s());
        let kept = [Vector3::new(10.0, 0.0, -20.0), Vector3::zeros()];
        assert_eq!(true_forces(&mut s), kept);
        s.tick();
        assert_eq!(true_forces(&mut s), kept);
        applied(&mut s, ClientMessage::Reset { preset: Some("C1".into()), clear_forces: Some(true) });
        assert_eq!(true_forces(&mut s), [Vector3::zeros(); 2]);
        assert_eq!(s.targets().upper_body_rad, JointTables::h12().preset("C1").expect("C1").q_ub);
    }

    #[test]
    fn a_preset_sets_the_arm_targets_to_its_joint_values() {
        let mut s = session();
        let c1 = JointTables::h12().preset("C1").expect("a preset C1").q_ub.clone();
        assert_ne!(s.targets().upper_body_rad, c1);
        let ack = applied(&mut s, ClientMessage::Preset { name: "C1".into() });
        assert_eq!(ack, Ack { warnings: Vec::new(), seq: 1 });
        assert_eq!(s.targets().upper_body_rad, c1);
        // C1's shoulder pitches (forward extended arms).
        assert_eq!((c1[1], c1[8]), (-0.9, -0.9));
        // An unknown preset changes nothing.
        let why = refused(&mut s, ClientMessage::Preset { name: "C9".into() });
        assert!(why.starts_with("unknown preset `C9`"), "{why}");
        assert_eq!(s.targets().upper_body_rad, c1);
        assert_eq!(s.command_seq, 1);
        s.tick();
        let frame = s.frame(LoopStats::default());
        assert_eq!(frame.upper_body_target_rad, c1.iter().map(|&q| q as f32).collect::<Vec<_>>());
    }

    #[test]
    fn an_unknown_controller_is_refused_and_the_active_one_stays() {
        let mut s = session();
        assert_eq!(s.active_controller(), "com_balance");
        let why = refused(&mut s, ClientMessage::Controller { name: "no_such_policy".into() });
        assert!(why.starts_with("no controller `no_such_policy`"), "{why}");
        assert_eq!(s.active_controller(), "com_balance");
        assert_eq!(s.command_seq, 0);
        s.tick();
        assert_eq!(s.frame(LoopStats::default()).controller, "com_balance");
        let ack = applied(&mut s, ClientMessage::Controller { name: "force_balance".into() });
        assert_eq!(ack.seq, 1);
        assert_eq!(s.active_controller(), "force_balance");
    }

    #[test]
    fn h_cmd_is_clamped_to_its_range() {
        let mut s = session();
        let ack = applied(&mut s, ClientMessage::BaseHeight { value: 1.5 });
        assert_eq!(ack.warnings, ["h_cmd (m) 1.5 clamped to 1 (range 0.7..1)"]);
        assert_eq!(s.targets().base_height_m, 1.0);
        let ack = applied(&mut s, ClientMessage::BaseHeight { value: 0.5 });
        assert_eq!(ack.warnings, ["h_cmd (m) 0.5 clamped to 0.7 (range 0.7..1)"]);
        assert_eq!(s.targets().base_height_m, 0.7);
        let ack = applied(&mut s, ClientMessage::BaseHeight { value: 0.85 });
        assert!(ack.warnings.is_empty(), "{:?}", ack.warnings);
        assert_eq!(s.targets().base_height_m, 0.85);
        s.tick();
        assert_eq!(s.frame(LoopStats::default()).base_height_command_m, 0.85_f64 as f32);
    }
}
