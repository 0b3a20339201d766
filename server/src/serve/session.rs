//! One robot (simulated, or real over DDS) under the control loop, driven by operator commands:
//! what the server's control thread owns. Nothing here is asynchronous or knows about the
//! network, so it is tested (and benchmarked) directly. Which robot it drives it learns only
//! through [`Robot`]: simulator-only commands (forces, pushes, resets, pause) ask for
//! [`Robot::simulated`] and are refused on a real robot; the safety commands go to
//! [`Robot::supervisor`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::{Point3, Vector3};
use serde::Serialize;

use super::protocol::{Ack, ClientMessage, Hands, SafetyAction};
use crate::control::{ControlLoop, Targets, TickReport};
use crate::dynamics::{ChainData, KinematicChain};
use crate::eval::Protocol;
use crate::ik::{self, HandTarget, IkConfig};
use crate::model::{JointTables, STANDARD_GRAVITY_MPS2, urdf};
use crate::rerun_log::{Event, RerunLogger, Sample};
use crate::robot::{OperatorRequest, Robot, RobotState, RobotView, SafetyStatus};

/// Operator limits: values beyond them are clamped, with a warning.
pub mod limits {
    /// Largest hand force magnitude, N: three times the largest the paper's protocol draws
    /// (|(20, 20, 30)| = 41 N), enough to topple every controller.
    pub const FORCE_N: f64 = 150.0;
    /// Largest "hold m kg" mass per hand, kg (15 kg x g = 147 N, within [`FORCE_N`]).
    pub const MASS_KG: f64 = 15.0;
    /// h_cmd range, m (the paper's evaluation range).
    pub const BASE_HEIGHT_M: [f64; 2] = [0.7, 1.0];
    /// Simulation speed range (simulated s per wall s).
    pub const SPEED: [f64; 2] = [0.25, 4.0];
    /// Largest pelvis velocity change of one push, m/s.
    pub const PUSH_MPS: f64 = 2.0;
    /// Farthest hand target from the torso, m (the arm reaches about 0.7 m).
    pub const HAND_TARGET_M: f64 = 2.0;
    /// Most viewers connected at once (each costs 50 frames/s of bandwidth and a task).
    pub const VIEWERS: usize = 32;
    /// Messages per second one connection may send, sustained, and in a burst: a drag sends
    /// about 60/s; a flood beyond gets errors and never reaches the robot's loop.
    pub const MESSAGES_PER_S: f64 = 200.0;
    pub const MESSAGE_BURST: f64 = 200.0;
    /// Most control ticks of one `step`.
    pub const STEP_TICKS: u32 = 500;
    /// A recording stops by itself after this long, s, or once its file is this large, bytes
    /// (the logger writes about 0.75 MB/s: 10 min is about 450 MB).
    pub const RECORDING_S: f64 = 600.0;
    pub const RECORDING_BYTES: u64 = 500_000_000;
    /// Envelope probe: most directions, largest probe force, N.
    pub const PROBE_DIRECTIONS: usize = 64;
    pub const PROBE_FORCE_N: f64 = 200.0;
}

/// How the session was asked to start.
#[derive(Clone, Debug)]
pub struct SessionOptions {
    /// Bundles to offer: (name, folder).
    pub bundles: Vec<(String, std::path::PathBuf)>,
    /// The controller active at start (`com_balance` or a bundle's name).
    pub controller: String,
    pub seed: u64,
    /// Where the record button writes its `.rrd` files.
    pub recordings: std::path::PathBuf,
    /// When a recording stops by itself: (seconds, bytes); default [`limits::RECORDING_S`],
    /// [`limits::RECORDING_BYTES`].
    pub recording_cap: (f64, u64),
}

/// Per hand: IK chain and workspace.
struct Arm {
    chain: KinematicChain,
    data: ChainData,
    /// Positions of the chain's joints in the 15-long upper-body vector.
    upper_body_slots: Vec<usize>,
}

/// A background envelope probe's shared flag and what the session needs to start one.
pub struct ProbeRequest {
    pub bundles: Vec<(String, std::path::PathBuf)>,
    pub controller: String,
    pub upper_body_rad: Vec<f64>,
    pub hands: Hands,
    pub directions: usize,
    pub max_force_n: f64,
    /// The hand point(s) where the result is drawn, world frame, m.
    pub hand_points_m: [[f64; 3]; 2],
    /// Set to stop the probe (`probe_cancel`).
    pub cancel: Arc<AtomicBool>,
}

/// After a fall, the automatic reset waits this long (simulated time), s: long enough to see the
/// fall.
pub const AUTO_RESET_AFTER_S: f64 = 2.0;

pub struct Session {
    tables: &'static JointTables,
    robot: Box<dyn Robot>,
    control: ControlLoop,
    targets: Targets,
    forces_world_n: [Vector3<f64>; 2],
    arms: [Arm; 2],
    torso_body: usize,
    pelvis_body: usize,
    /// The ankle-roll links (the soles' bodies), left and right.
    feet_bodies: [usize; 2],
    bundles: Vec<(String, std::path::PathBuf)>,
    /// Upper-body joint names in q_ub order, with their limits.
    upper_body_names: Vec<String>,
    lower_rad: Vec<f64>,
    upper_rad: Vec<f64>,
    pub paused: bool,
    pub speed: f64,
    /// Ticks still to run while paused (from `step`).
    pending_steps: u32,
    /// Fractional ticks owed at speeds below 1.
    tick_credit: f64,
    /// Highest command sequence number applied.
    pub command_seq: u64,
    /// When the current standing stretch started (sim time), and when the robot fell.
    standing_since_s: f64,
    fallen_at_s: Option<f64>,
    fall_reason: Option<String>,
    random_draws: usize,
    last: Option<(RobotState, TickReport, RobotView)>,
    /// The robot's clock at the last tick, s.
    time_s: f64,
    /// Compute time of the last control tick (control + physics), s.
    pub last_tick_compute_s: f64,
    pub probe_running: Arc<AtomicBool>,
    probe_cancel: Arc<AtomicBool>,
    /// Restart standing [`AUTO_RESET_AFTER_S`] after a fall (simulation).
    auto_reset: bool,
    /// The centre of mass at the last frame (time, world position), for its velocity.
    last_com: Option<(f64, Vector3<f64>)>,
    /// The latest notice for every viewer (controller fallbacks), taken by the thread.
    pub notices: Vec<String>,
    logger: Option<RerunLogger>,
    recordings: std::path::PathBuf,
    /// The session file being written by the record button, and since when.
    pub recording: Option<std::path::PathBuf>,
    recording_since: Option<std::time::Instant>,
    recording_cap: (f64, u64),
    /// A recording that stopped at its cap: the robot thread announces it when flushed.
    pub capped_recording: Option<std::sync::mpsc::Receiver<Result<(std::path::PathBuf, u64), String>>>,
    /// A recording being opened by the logger: a failure ends it with a notice (see `tick`).
    recording_starting: Option<std::sync::mpsc::Receiver<Result<(), String>>>,
}

/// What a command asks beyond the session's state change.
pub enum Effect {
    None,
    StartProbe(ProbeRequest),
    /// A recording was stopped: the logger flushes it and reports on this channel.
    RecordingStopping(std::sync::mpsc::Receiver<Result<(std::path::PathBuf, u64), String>>),
}

/// `Ok` when the robot can run controller `name` at its rate (a 100 or 200 Hz policy needs the
/// simulator; the real robot's loop runs 50 Hz periods).
fn rate_fits(control: &ControlLoop, robot: &dyn Robot, name: &str) -> Result<(), String> {
    match control.ticks_per_period_of(name) {
        Some(ticks) if !robot.splits_period(ticks) => Err(format!(
            "`{name}` runs at {:.0} Hz; the {} backend runs the control loop at 50 Hz only",
            ticks as f64 / crate::control::CONTROL_DT_S,
            robot.kind()
        )),
        _ => Ok(()),
    }
}

impl Session {
    /// A session driving `robot` (see [`crate::robot::open`]).
    pub fn new(options: &SessionOptions, robot: Box<dyn Robot>) -> anyhow::Result<Session> {
        let model = urdf::h12();
        let tables = JointTables::h12();
        let mut control = ControlLoop::with_bundles(&options.bundles).map_err(|e| anyhow::anyhow!(e))?;
        // A policy faster than the robot's loop (100 Hz on the real robot) does not start: the
        // session starts on com_balance and says why.
        let mut start_notice = None;
        let controller = match rate_fits(&control, robot.as_ref(), &options.controller) {
            Ok(()) => options.controller.clone(),
            Err(why) => {
                eprintln!("fame serve: {why}; starting with com_balance");
                start_notice = Some(format!("{why}; started with com_balance"));
                "com_balance".to_string()
            }
        };
        control.switch_to(&controller).map_err(|e| anyhow::anyhow!(e))?;
        let arm = |hand_frame: &str| -> anyhow::Result<Arm> {
            let chain = KinematicChain::new(model, &tables.frames.torso, hand_frame)?;
            let slots = chain
                .joints
                .iter()
                .map(|j| {
                    tables.groups.upper_body.iter().position(|u| u == j).expect("arm joints are upper-body joints")
                })
                .collect();
            Ok(Arm { data: chain.data(), chain, upper_body_slots: slots })
        };
        let body = |name: &str| model.body_index(name).ok_or_else(|| anyhow::anyhow!("the model has no body `{name}`"));
        let mut session = Session {
            tables,
            targets: Targets::nominal(tables),
            forces_world_n: [Vector3::zeros(); 2],
            arms: [arm(&tables.frames.left_hand)?, arm(&tables.frames.right_hand)?],
            torso_body: body(&tables.frames.torso)?,
            pelvis_body: 0,
            feet_bodies: [body("left_ankle_roll_link")?, body("right_ankle_roll_link")?],
            bundles: options.bundles.clone(),
            upper_body_names: tables.groups.upper_body.iter().map(|&j| model.joints[j].name.clone()).collect(),
            lower_rad: tables.groups.upper_body.iter().map(|&j| model.joints[j].limits.lower_rad).collect(),
            upper_rad: tables.groups.upper_body.iter().map(|&j| model.joints[j].limits.upper_rad).collect(),
            robot,
            control,
            paused: false,
            speed: 1.0,
            pending_steps: 0,
            tick_credit: 0.0,
            command_seq: 0,
            standing_since_s: 0.0,
            fallen_at_s: None,
            fall_reason: None,
            random_draws: 0,
            last: None,
            time_s: 0.0,
            last_tick_compute_s: 0.0,
            probe_running: Arc::new(AtomicBool::new(false)),
            probe_cancel: Arc::new(AtomicBool::new(false)),
            auto_reset: false,
            last_com: None,
            notices: start_notice.into_iter().collect(),
            logger: None,
            recordings: options.recordings.clone(),
            recording: None,
            recording_since: None,
            recording_cap: options.recording_cap,
            capped_recording: None,
            recording_starting: None,
        };
        if session.robot.simulated().is_some() {
            session.reset_to(&session.targets.upper_body_rad.clone());
        } else {
            // A real robot is where it is: no reset, the supervisor brings it to the default pose.
            session.tick();
        }
        Ok(session)
    }

    /// Logs every tick (and events) to Rerun from now on.
    pub fn set_logger(&mut self, logger: RerunLogger) {
        self.logger = Some(logger);
    }

    fn log_event(&self, event: Event) {
        if let Some(logger) = &self.logger {
            logger.event(self.time_s, event);
        }
    }

    fn log_forces(&self) {
        self.log_event(Event::ForceChange { forces_n: self.forces_world_n.map(|f| [f.x, f.y, f.z]) });
    }

    pub fn controller_names(&self) -> Vec<String> {
        self.control.controller_names()
    }

    pub fn active_controller(&self) -> &str {
        self.control.active_name()
    }

    pub fn targets(&self) -> &Targets {
        &self.targets
    }

    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Whether this session drives a simulator (with ground truth and its extra controls).
    pub fn is_simulated(&mut self) -> bool {
        self.robot.simulated().is_some()
    }

    /// The real robot's safety supervisor state (none in simulation).
    pub fn safety(&mut self) -> Option<SafetyStatus> {
        self.robot.supervisor().map(|s| s.status())
    }

    /// Damping now on a real robot whose controller is running (nobody could stop it otherwise).
    pub fn damp_if_running(&mut self, why: &str) {
        if self.safety().is_some_and(|s| s.state == "running") {
            self.damp(why);
        }
    }

    /// Damping now on a real robot (the last controlling viewer left, the server stops).
    pub fn damp(&mut self, why: &str) {
        if let Some(supervisor) = self.robot.supervisor() {
            let _ = supervisor.request(OperatorRequest::Damp(why.to_string()));
        }
    }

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
        if let Some(sim) = self.robot.simulated() {
            sim.set_hand_forces(self.forces_world_n);
        }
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

    /// The logger's answer to the record button, when it has come: a file that could not be
    /// opened ends the recording and every viewer is told why.
    fn check_recording_started(&mut self) {
        let Some(answer) = &self.recording_starting else { return };
        let failed = match answer.try_recv() {
            Err(std::sync::mpsc::TryRecvError::Empty) => return,
            Ok(Ok(())) => None,
            Ok(Err(why)) => Some(why),
            Err(std::sync::mpsc::TryRecvError::Disconnected) => Some("the Rerun thread is gone".to_string()),
        };
        self.recording_starting = None;
        if let Some(why) = failed {
            self.recording = None;
            self.recording_since = None;
            self.notices.push(format!("the recording could not start: {why}"));
        }
    }

    /// Stops the recording once it has run or grown past its cap (default [`limits::RECORDING_S`],
    /// [`limits::RECORDING_BYTES`]); every viewer is told, and the file is announced once flushed.
    fn cap_recording(&mut self) {
        let (Some(path), Some(since), Some(logger)) = (&self.recording, self.recording_since, &self.logger) else {
            return;
        };
        let (cap_s, cap_bytes) = self.recording_cap;
        let elapsed_s = since.elapsed().as_secs_f64();
        // One stat a tick: a few µs.
        let bytes = std::fs::metadata(path).map_or(0, |m| m.len());
        if elapsed_s < cap_s && bytes < cap_bytes {
            return;
        }
        let why = if elapsed_s >= cap_s {
            format!("the recording stopped at its time cap ({cap_s:.0} s)")
        } else {
            format!("the recording stopped at its size cap ({} MB)", cap_bytes / 1_000_000)
        };
        self.capped_recording = Some(logger.stop_file());
        self.recording = None;
        self.recording_since = None;
        self.notices.push(why);
    }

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
                self.forces_world_n[hand.index()] = clamp_force(Vector3::from(*force), &mut warnings);
                self.log_forces();
            }
            ClientMessage::Load { hands, mass_kg } => {
                self.simulator_only("load")?;
                let mass = clamp(*mass_kg, 0.0, limits::MASS_KG, "mass (kg)", &mut warnings);
                let down = Vector3::new(0.0, 0.0, -mass * STANDARD_GRAVITY_MPS2);
                for (i, on) in hand_mask(*hands).into_iter().enumerate() {
                    if on {
                        self.forces_world_n[i] = down;
                    }
                }
                self.log_forces();
            }
            ClientMessage::RandomForces {} => {
                self.simulator_only("random_forces")?;
                // The evaluation's draw for trial k of a "live" configuration: each press the next.
                let spec = Protocol::default().trial("live", self.random_draws);
                self.random_draws += 1;
                self.forces_world_n = spec.forces_n.map(Vector3::from);
                self.log_forces();
            }
            ClientMessage::ClearForces {} => {
                self.simulator_only("clear_forces")?;
                self.forces_world_n = [Vector3::zeros(); 2];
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
                    self.forces_world_n = [Vector3::zeros(); 2];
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
                if kind != self.control.estimator {
                    self.control.estimator = kind;
                    self.log_event(Event::Note(format!("hand-force estimator -> {kind}")));
                }
            }
            ClientMessage::Record { enabled: true } => {
                let logger = self.logger.as_ref().ok_or("this server has no Rerun logger")?;
                if let Some(path) = &self.recording {
                    let file = path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
                    return Err(format!("already recording to {file}"));
                }
                std::fs::create_dir_all(&self.recordings)
                    .map_err(|e| format!("cannot create {}: {e}", self.recordings.display()))?;
                let stamp =
                    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis());
                let path = self.recordings.join(format!("session-{stamp}.rrd"));
                self.recording_starting = Some(logger.start_file(path.clone()));
                self.log_forces();
                self.recording = Some(path);
                self.recording_since = Some(std::time::Instant::now());
            }
            ClientMessage::Record { enabled: false } => {
                let logger = self.logger.as_ref().ok_or("this server has no Rerun logger")?;
                if self.recording.take().is_none() {
                    return Err("not recording".into());
                }
                self.recording_since = None;
                effect = Effect::RecordingStopping(logger.stop_file());
            }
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

    /// Restarts standing at the given upper-body pose, at rest; forces stay as they are.
    fn reset_to(&mut self, q_ub: &[f64]) {
        let q = self.tables.pose_with_upper_body(q_ub);
        if let Some(sim) = self.robot.simulated() {
            sim.reset_standing(&q);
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

    /// The state frame the browsers draw (world frame unless said otherwise).
    pub fn frame(&mut self, loop_stats: LoopStats) -> StateFrame {
        let safety = self.safety();
        let robot = self.robot.kind();
        let (state, report, view) = self.last.as_ref().expect("a tick ran at construction");
        let truth = view.truth.as_ref();
        let bodies = view
            .bodies
            .iter()
            .map(|p| {
                let (t, r) = (p.translation.vector, p.rotation);
                [t.x, t.y, t.z, r.i, r.j, r.k, r.w].map(|v| v as f32)
            })
            .collect();
        let hands = [0, 1].map(|i| {
            let est = report.estimated_forces_world_n[i];
            let truth = truth.map(|t| t.hand_forces_world_n[i]);
            HandFrame {
                point_m: v3(&view.hand_points_world_m[i]),
                force_true_n: truth.map(|t| v3(&t)),
                force_estimated_n: v3(&est),
                force_encoder_n: v3(&report.encoder_forces_world_n[i]),
                error_n: truth.map(|t| (est - t).norm() as f32),
                sigma_min_m: report.estimates[i].sigma_min_m as f32,
                near_singular: report.estimates[i].near_singular,
            }
        });
        let pelvis = view.bodies[self.pelvis_body];
        let feet = truth.map(|t| {
            [0, 1].map(|i| {
                let f = t.foot_forces_world_n[i];
                FootFrame { force_n: v3(&f), contact: f.z > 5.0 }
            })
        });
        let fallen = self.fallen_at_s.is_some();
        let model = crate::model::urdf::h12();
        let (balance, com) = super::balance::balance_of(model, self.feet_bodies, view, state.time_s, self.last_com);
        self.last_com = Some((state.time_s, com));
        StateFrame {
            kind: "state",
            robot,
            ground_truth: truth.is_some(),
            safety,
            time_s: state.time_s as f32,
            command_seq: self.command_seq,
            paused: self.paused,
            speed: self.speed as f32,
            controller: report.controller.clone(),
            oracle_forces: self.control.oracle_forces,
            estimator: self.control.estimator.name(),
            encoder_force_filter_s: self.control.effective_encoder_force_filter_s() as f32,
            fallen,
            fall_reason: self.fall_reason.clone(),
            standing_s: (self.fallen_at_s.unwrap_or(self.time_s) - self.standing_since_s) as f32,
            bodies,
            q_rad: state.q_rad.iter().map(|v| *v as f32).collect(),
            upper_body_target_rad: self.targets.upper_body_rad.iter().map(|v| *v as f32).collect(),
            hands,
            latent: (!report.output.latent.is_empty()).then(|| report.output.latent.clone()),
            base_velocity_estimated_mps: (report.output.him.len() >= 3)
                .then(|| [0, 1, 2].map(|i| report.output.him[i])),
            base_velocity_true_mps: truth.map(|t| v3(&(pelvis.rotation.inverse() * t.base_linvel_world_mps))),
            base_height_m: pelvis.translation.vector.z as f32,
            base_height_command_m: self.targets.base_height_m as f32,
            torso_tilt_deg: view.torso_tilt_deg() as f32,
            feet,
            balance,
            auto_reset: self.auto_reset,
            blend_remaining_s: report.blend_remaining_s as f32,
            tick_compute_us: (self.last_tick_compute_s * 1e6) as f32,
            loop_period_us: loop_stats.last_period_us,
            probe_running: self.probe_running.load(Ordering::Relaxed),
            recording: self.recording.as_ref().and_then(|p| p.file_name()).map(|f| f.to_string_lossy().into_owned()),
        }
    }
}

fn v3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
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
        warnings.push(format!("{what} {value} clamped to {c} (range {lo}..{hi})"));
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
    warnings.push(format!("{what} of {n:.1} {unit} clamped to {limit} {unit}"));
    direction * (limit / scaled_norm)
}

/// Timing of the server's loop, reported in each frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct LoopStats {
    /// Wall time between the last two loop wake-ups, µs (20,000 when on pace).
    pub last_period_us: f32,
}

#[derive(Clone, Debug, Serialize)]
pub struct HandFrame {
    pub point_m: [f32; 3],
    /// Simulation only.
    pub force_true_n: Option<[f32; 3]>,
    pub force_estimated_n: [f32; 3],
    /// What FAME's encoder is given: the low-passed estimate (or the truth with oracle forces).
    pub force_encoder_n: [f32; 3],
    pub error_n: Option<f32>,
    pub sigma_min_m: f32,
    pub near_singular: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct FootFrame {
    pub force_n: [f32; 3],
    pub contact: bool,
}

/// One `state` message.
#[derive(Clone, Debug, Serialize)]
pub struct StateFrame {
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// `simulation` or `unitree-dds`.
    pub robot: &'static str,
    /// Whether the truth fields are filled (simulation only).
    pub ground_truth: bool,
    /// A real robot's safety supervisor.
    pub safety: Option<SafetyStatus>,
    pub time_s: f32,
    pub command_seq: u64,
    pub paused: bool,
    pub speed: f32,
    pub controller: String,
    pub oracle_forces: bool,
    /// The hand-force estimator feeding the controllers, and the low-pass the encoder adds, s.
    pub estimator: &'static str,
    pub encoder_force_filter_s: f32,
    pub fallen: bool,
    /// Why the robot counts as fallen, in words.
    pub fall_reason: Option<String>,
    /// Time standing since the last reset (until the fall), s.
    pub standing_s: f32,
    /// World pose of every body in model order: [x, y, z, qx, qy, qz, qw].
    pub bodies: Vec<[f32; 7]>,
    /// Joint angles, motor order.
    pub q_rad: Vec<f32>,
    pub upper_body_target_rad: Vec<f32>,
    pub hands: [HandFrame; 2],
    /// z_t (8) for FAME controllers.
    pub latent: Option<Vec<f32>>,
    /// The HIM estimate of the pelvis velocity, pelvis frame (policies with an estimator).
    pub base_velocity_estimated_mps: Option<[f32; 3]>,
    pub base_velocity_true_mps: Option<[f32; 3]>,
    pub base_height_m: f32,
    pub base_height_command_m: f32,
    pub torso_tilt_deg: f32,
    /// Ground reaction forces (simulation only).
    pub feet: Option<[FootFrame; 2]>,
    /// The centre of mass, support polygon, centre of pressure and capture point.
    pub balance: super::balance::BalanceFrame,
    /// Whether the robot restarts standing by itself after a fall.
    pub auto_reset: bool,
    pub blend_remaining_s: f32,
    pub tick_compute_us: f32,
    pub loop_period_us: f32,
    pub probe_running: bool,
    /// The `.rrd` file the record button is writing, if any.
    pub recording: Option<String>,
}
