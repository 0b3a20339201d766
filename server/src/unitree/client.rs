//! [`DdsRobot`]: a real (or virtual) H1_2 as a [`Robot`], over rt/lowstate and rt/lowcmd.
//!
//! A thread of its own reads every state message (500 Hz on the robot), checks its CRC, runs the
//! [`Supervisor`] and answers each valid state with a LowCmd at once (and every 2 ms without
//! one, so that damping goes on when the states stop). The 50 Hz control loop sees the robot
//! only through [`Robot`]: it reads the states that arrived since its last tick and posts its
//! command, which reaches the motors only while the supervisor is `running`.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::dds::{ControllerLink, DdsConfig};
use super::messages::{LowCmd, LowState, MOTOR_ENABLED, MotorCmd};
use super::safety::Supervisor;
use crate::model::JointTables;
use crate::robot::{ImuReading, JointCommand, OperatorRequest, Robot, RobotState, SafetyStatus, Supervised};

/// Motors of the H1_2 (slots 0..27 of the message's 35, in the project's motor order).
pub const H12_MOTORS: usize = 27;
/// A command is re-sent this often without a new state (damping keeps going), s.
const RESEND_S: f64 = 0.002;
/// The DDS thread looks for new states this often.
const POLL: Duration = Duration::from_micros(250);
/// States the control loop may have waiting (three control periods at 500 Hz; the oldest go).
const SAMPLE_QUEUE: usize = 30;

/// The project's measured state from a LowState (the first [`H12_MOTORS`] slots).
pub fn state_from_message(m: &LowState) -> RobotState {
    let motors = &m.motor_state[..H12_MOTORS];
    let [w, x, y, z] = m.imu_state.quaternion.map(f64::from);
    let v = |a: [f32; 3]| nalgebra::Vector3::from(a.map(f64::from));
    RobotState {
        time_s: f64::from(m.tick) * 1e-3,
        q_rad: motors.iter().map(|s| f64::from(s.q)).collect(),
        dq_radps: motors.iter().map(|s| f64::from(s.dq)).collect(),
        tau_measured_nm: motors.iter().map(|s| f64::from(s.tau_est)).collect(),
        imu: ImuReading {
            orientation: nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
            gyroscope_radps: v(m.imu_state.gyroscope),
            accelerometer_mps2: v(m.imu_state.accelerometer),
        },
    }
}

/// `reserve[1]` of a command sent while the supervisor is `running` (the virtual robot's gantry
/// comes down then).
pub const PHASE_CODE_RUNNING: u32 = 4;

/// The code of a supervisor phase in `reserve[1]`.
pub fn phase_code(phase: &str) -> u32 {
    match phase {
        "waiting_for_state" => 0,
        "zero_torque" => 1,
        "soft_move" => 2,
        "hold" => 3,
        "running" => PHASE_CODE_RUNNING,
        _ => 5,
    }
}

/// A sealed LowCmd for `command`: the H1_2's slots enabled, the rest off; `mode_machine` echoes
/// the robot's (the firmware ignores a command for another machine type). The reserve words,
/// which the firmware ignores, carry the tick of the state it answers (`reserve[0]`, for the
/// latency benchmark) and the supervisor's phase (`reserve[1]`, see [`phase_code`]).
pub fn command_message(command: &JointCommand, mode_machine: u8, answers_tick: u32, phase: u32) -> LowCmd {
    let mut m = LowCmd { mode_pr: 0, mode_machine, ..LowCmd::default() };
    // A short vector leaves its motors at zero (limp) rather than panicking the 500 Hz thread;
    // the supervisor damps such a command before it gets here.
    let at = |v: &[f64], j: usize| v.get(j).copied().unwrap_or(0.0) as f32;
    for (j, slot) in m.motor_cmd.iter_mut().enumerate().take(command.q_target_rad.len().min(H12_MOTORS)) {
        *slot = MotorCmd {
            mode: MOTOR_ENABLED,
            q: at(&command.q_target_rad, j),
            dq: at(&command.dq_target_radps, j),
            tau: at(&command.tau_ff_nm, j),
            kp: at(&command.kp, j),
            kd: at(&command.kd, j),
            reserve: 0,
        };
    }
    m.reserve[0] = answers_tick;
    m.reserve[1] = phase;
    m.seal();
    m
}

/// What the DDS thread and the control loop share. The lock is held only to update or copy
/// these: no I/O under it (a blocked write or log must not stop the other side).
struct Shared {
    supervisor: Supervisor,
    /// The control loop's latest command and when it was posted (the thread's clock, s).
    controller: Option<(JointCommand, f64)>,
    /// States the control loop has not taken yet, with the time since the previous one; the
    /// oldest go first when the loop falls behind.
    samples: VecDeque<(RobotState, f64)>,
}

/// A real (or virtual) H1_2 over DDS as a [`Robot`]: a 500 Hz DDS thread runs
/// the safety [`Supervisor`] between the control loop's commands and the motors.
pub struct DdsRobot {
    shared: Arc<Mutex<Shared>>,
    latest: RobotState,
    clock: Instant,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl DdsRobot {
    /// Opens the link and starts the DDS thread; the supervisor waits for the first valid state.
    pub fn connect(config: &DdsConfig) -> anyhow::Result<DdsRobot> {
        let tables = JointTables::h12();
        let model = crate::model::urdf::h12();
        let mut link = ControllerLink::controller(config)?;
        let shared = Arc::new(Mutex::new(Shared {
            supervisor: Supervisor::new(model, tables),
            controller: None,
            samples: VecDeque::with_capacity(SAMPLE_QUEUE),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let clock = Instant::now();
        // Phase changes go to stderr from a thread of their own: a blocked terminal must not
        // hold up the 500 Hz loop.
        let (log_tx, log_rx) = sync_channel::<String>(64);
        std::thread::Builder::new().name("fame-dds-log".into()).spawn(move || {
            for line in log_rx {
                eprintln!("{line}");
            }
        })?;
        let thread = {
            let (shared, stop) = (shared.clone(), stop.clone());
            std::thread::Builder::new()
                .name("fame-dds".into())
                .spawn(move || dds_loop(&mut link, &shared, &stop, clock, &log_tx))?
        };
        let latest = RobotState::at_rest(tables.default_pose());
        Ok(DdsRobot { shared, latest, clock, stop, thread: Some(thread) })
    }

    fn now_s(&self) -> f64 {
        self.clock.elapsed().as_secs_f64()
    }
}

/// The DDS thread: states in, supervisor, commands out.
fn dds_loop(
    link: &mut ControllerLink,
    shared: &Mutex<Shared>,
    stop: &AtomicBool,
    clock: Instant,
    log: &SyncSender<String>,
) {
    let mut last_sent_s = f64::NEG_INFINITY;
    let mut previous_tick: Option<u32> = None;
    let (mut mode_machine, mut answers_tick) = (0u8, 0u32);
    loop {
        let stopping = stop.load(Ordering::SeqCst);
        let messages = link.take_all();
        let now_s = clock.elapsed().as_secs_f64();
        let (outgoing, transitions) = {
            let mut guard = shared.lock().expect("dds lock");
            let shared = &mut *guard;
            let mut fresh = false;
            for m in messages {
                if !m.crc_ok() || m.tick == 0 {
                    shared.supervisor.bad_crc(now_s);
                    continue;
                }
                // A state whose tick did not move on is a robot (or a bridge) that froze: it
                // must not keep the watchdog fed.
                if previous_tick == Some(m.tick) {
                    continue;
                }
                let state = state_from_message(&m);
                // The time since the previous state, from the robot's own tick (ms).
                let dt_s =
                    previous_tick.map_or(0.002, |p| f64::from(m.tick.wrapping_sub(p)) * 1e-3).clamp(0.0005, 0.02);
                previous_tick = Some(m.tick);
                if !shared.supervisor.valid_state(now_s, &state) {
                    continue;
                }
                (mode_machine, answers_tick) = (m.mode_machine, m.tick);
                fresh = true;
                if shared.samples.len() == SAMPLE_QUEUE {
                    shared.samples.pop_front();
                }
                shared.samples.push_back((state, dt_s));
            }
            if stopping {
                shared.supervisor.damp(now_s, "the server is stopping");
            }
            let mut outgoing = None;
            if fresh || now_s - last_sent_s >= RESEND_S {
                let controller = shared.controller.as_ref().map(|(c, t)| (c, *t));
                if let Some(command) = shared.supervisor.command(now_s, controller) {
                    let phase = phase_code(shared.supervisor.phase.name());
                    outgoing = Some(command_message(&command, mode_machine, answers_tick, phase));
                }
            }
            (outgoing, std::mem::take(&mut shared.supervisor.transitions))
        };
        if let Some(message) = outgoing {
            let _ = link.write(message);
            last_sent_s = now_s;
        }
        for (t, phase, detail) in transitions {
            let why = if detail.is_empty() { String::new() } else { format!(": {detail}") };
            let _ = log.try_send(format!("fame: safety -> {phase} at {t:.3} s{why}"));
        }
        if stopping {
            // A few more damping commands, then the link closes (best effort: each is a fresh
            // full command, none depends on another arriving).
            for _ in 0..10 {
                std::thread::sleep(Duration::from_millis(2));
                let command = JointCommand::damping(&[0.0; H12_MOTORS], super::safety::DAMPING_KD);
                let _ = link.write(command_message(&command, mode_machine, answers_tick, phase_code("damping")));
            }
            return;
        }
        std::thread::sleep(POLL);
    }
}

impl Robot for DdsRobot {
    fn kind(&self) -> &'static str {
        "unitree-dds"
    }

    fn state(&mut self) -> RobotState {
        self.latest.clone()
    }

    fn command(&mut self, command: &JointCommand) {
        let now = self.now_s();
        self.shared.lock().expect("dds lock").controller = Some((command.clone(), now));
    }

    fn advance(&mut self, on_sample: &mut dyn FnMut(&RobotState, f64)) {
        let samples = std::mem::take(&mut self.shared.lock().expect("dds lock").samples);
        for (state, dt_s) in samples {
            on_sample(&state, dt_s);
            self.latest = state;
        }
    }

    fn supervisor(&mut self) -> Option<&mut dyn Supervised> {
        Some(self)
    }
}

impl Supervised for DdsRobot {
    fn request(&mut self, request: OperatorRequest) -> Result<(), String> {
        let now = self.now_s();
        self.shared.lock().expect("dds lock").supervisor.request(now, request)
    }

    fn status(&self) -> SafetyStatus {
        let now = self.now_s();
        self.shared.lock().expect("dds lock").supervisor.status(now)
    }
}

impl Drop for DdsRobot {
    /// Damping before the link goes (Ctrl-C, the server ending).
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}
