//! One robot (simulated, or real over DDS) under the control loop, driven by operator commands:
//! what the server's control thread owns. Nothing here is asynchronous or knows about the
//! network, so it is tested (and benchmarked) directly. Which robot it drives it learns only
//! through [`Robot`]: simulator-only commands (forces, pushes, resets, pause) ask for
//! [`Robot::simulated`] and are refused on a real robot; the safety commands go to
//! [`Robot::supervisor`].
//!
//! By concern: `commands` applies the operator's commands, `tick` runs the control periods
//! and handles falls, `recording` starts and stops the record button's files, `frame` builds
//! what the viewers draw. The hand forces live in the simulator alone: a command sets them there
//! and whatever shows them reads them back from it.

mod commands;
mod frame;
mod recording;
mod tick;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use nalgebra::Vector3;

use super::protocol::Hands;
use crate::control::{ControlLoop, Targets, TickReport};
use crate::dynamics::{ChainData, KinematicChain};
use crate::model::{JointTables, urdf};
use crate::rerun_log::{Event, RerunLogger};
use crate::robot::{OperatorRequest, Robot, RobotState, RobotView, SafetyStatus};

pub use frame::{FootFrame, HandFrame, LoopStats, StateFrame};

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
    /// Most viewers without the control token among them: the other seats are kept for token
    /// holders, and a token holder who finds the server full takes the seat of the tokenless
    /// viewer that joined last.
    pub const TOKENLESS_VIEWERS: usize = 24;
    /// Messages per second one connection may send, sustained, and in a burst: a drag sends
    /// about 60/s; a flood beyond gets errors and never reaches the robot's loop.
    pub const MESSAGES_PER_S: f64 = 200.0;
    /// Messages one connection may send in a burst (the token bucket's size).
    pub const MESSAGE_BURST: f64 = 200.0;
    /// Most control ticks of one `step`.
    pub const STEP_TICKS: u32 = 500;
    /// A recording stops by itself after this long, s, or once its file is this large, bytes
    /// (the logger writes about 0.75 MB/s: 10 min is about 450 MB).
    pub const RECORDING_S: f64 = 600.0;
    /// A recording stops by itself once its file is this large, bytes.
    pub const RECORDING_BYTES: u64 = 500_000_000;
    /// Envelope probe: most directions, largest probe force, N.
    pub const PROBE_DIRECTIONS: usize = 64;
    /// Largest envelope probe force, N.
    pub const PROBE_FORCE_N: f64 = 200.0;
}

/// How the session was asked to start.
#[derive(Clone, Debug)]
pub struct SessionOptions {
    /// Bundles to offer: (name, folder).
    pub bundles: Vec<(String, std::path::PathBuf)>,
    /// The controller active at start (`com_balance` or a bundle's name).
    pub controller: String,
    /// The run's seed (the same seed opens the simulated robot; the session itself draws nothing
    /// from it).
    pub seed: u64,
    /// Where the record button writes its `.rrd` files.
    pub recordings: std::path::PathBuf,
    /// When a recording stops by itself: (seconds, bytes); default [`limits::RECORDING_S`],
    /// [`limits::RECORDING_BYTES`].
    pub recording_cap: (f64, u64),
    /// The joint model the dynamic estimator assumes (in simulation the simulator's own).
    pub joint_model: crate::model::JointModel,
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
    /// Bundles the probe's rig loads: (name, folder).
    pub bundles: Vec<(String, std::path::PathBuf)>,
    /// The controller probed (the active one).
    pub controller: String,
    /// The upper-body pose probed, q_ub (15), rad.
    pub upper_body_rad: Vec<f64>,
    /// Which hands the probe's force acts on.
    pub hands: Hands,
    /// Force directions over the sphere.
    pub directions: usize,
    /// Largest force magnitude tried, N.
    pub max_force_n: f64,
    /// The hand point(s) where the result is drawn, world frame, m.
    pub hand_points_m: [[f64; 3]; 2],
    /// Set to stop the probe (`probe_cancel`).
    pub cancel: Arc<AtomicBool>,
}

/// After a fall, the automatic reset waits this long (simulated time), s: long enough to see the
/// fall.
pub const AUTO_RESET_AFTER_S: f64 = 2.0;

/// `text` with every absolute path cut to its last component: where the server keeps its files
/// is not the viewers' to know (a notice or an error from a library may name the full path).
pub fn without_paths(text: &str) -> String {
    text.split(' ')
        .map(|word| {
            let start = word.find(['/', '~']).filter(|&i| word[..i].chars().all(|c| "\"'`(".contains(c)));
            match start {
                Some(i) if word[i..].contains('/') => {
                    let (head, path) = word.split_at(i);
                    let end = path.find(['"', '\'', '`', ')', ':', ',']).unwrap_or(path.len());
                    let (path, tail) = path.split_at(end);
                    let last = path.trim_end_matches('/').rsplit('/').next().unwrap_or("");
                    format!("{head}{last}{tail}")
                }
                _ => word.to_string(),
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// One robot under the control loop with the operator's targets, hand forces, pause and recording:
/// what the robot thread owns.
pub struct Session {
    tables: &'static JointTables,
    robot: Box<dyn Robot>,
    control: ControlLoop,
    targets: Targets,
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
    /// Whether simulated time is stopped (`pause`).
    pub paused: bool,
    /// Simulated seconds per wall second.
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
    /// Set while a background envelope probe runs.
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
    /// Nothing beyond the state change.
    None,
    /// Start this envelope probe in the background.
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
    /// A session driving `robot` (see [`crate::backends::open`]).
    pub fn new(options: &SessionOptions, robot: Box<dyn Robot>) -> anyhow::Result<Session> {
        let model = urdf::h12();
        let tables = JointTables::h12();
        let mut control = ControlLoop::with_bundles(&options.bundles).map_err(|e| anyhow::anyhow!(e))?;
        control.perception.set_joint_model(&options.joint_model);
        // The UI's estimator debugger reads every tick's estimate explained.
        control.perception.explain = true;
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

    /// Logs the hand forces as the simulator applies them now (zero on a real robot).
    fn log_forces(&mut self) {
        let forces = self.hand_forces();
        self.log_event(Event::ForceChange { forces_n: forces.map(|f| [f.x, f.y, f.z]) });
    }

    /// The hand forces the simulator applies, world frame, N, read back from it (zero on a real
    /// robot, which takes none).
    fn hand_forces(&mut self) -> [Vector3<f64>; 2] {
        self.robot.simulated().map_or([Vector3::zeros(); 2], |sim| sim.hand_forces())
    }

    /// Sets the hand forces on the simulator, which holds them until they are changed (nothing
    /// on a real robot: the force commands are refused there before they get here).
    fn set_hand_forces(&mut self, forces_world_n: [Vector3<f64>; 2]) {
        if let Some(sim) = self.robot.simulated() {
            sim.set_hand_forces(forces_world_n);
        }
    }

    /// Names of every controller the loop offers.
    pub fn controller_names(&self) -> Vec<String> {
        self.control.controller_names()
    }

    /// Name of the active controller.
    pub fn active_controller(&self) -> &str {
        self.control.active_name()
    }

    /// The operator's targets now (before the loop's shaping).
    pub fn targets(&self) -> &Targets {
        &self.targets
    }

    /// The robot's clock at the last tick, s.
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
}

#[cfg(test)]
mod tests {
    /// Absolute paths are cut to their file names, the rest of the message kept.
    #[test]
    fn messages_lose_their_paths() {
        assert_eq!(
            super::without_paths("cannot open /home/lab/recordings/session-1.rrd: Permission denied (os error 13)"),
            "cannot open session-1.rrd: Permission denied (os error 13)"
        );
        assert_eq!(super::without_paths("file \"/tmp/x/a.rrd\" failed"), "file \"a.rrd\" failed");
        assert_eq!(super::without_paths("at ~/r/, 3 N/m"), "at r, 3 N/m");
        assert_eq!(super::without_paths("no path here"), "no path here");
    }
}
