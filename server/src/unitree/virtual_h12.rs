//! `fame virtual-h12`: the simulator behind the real robot's interface, as Unitree's MuJoCo
//! bridge does it. Every 2 ms of wall time it publishes rt/lowstate (tick in ms, CRC sealed) and
//! applies the newest valid rt/lowcmd the way the motors do (`tau = kp (q* - q) + kd (dq* - dq) +
//! tau`, per enabled motor; a motor with mode 0 is limp).
//!
//! The gantry: a real H1_2 hangs from one through the supervisor's zero-torque, soft-move and
//! hold phases (a position hold alone does not balance it on the ground: measured, the default
//! pose at the hold gains topples within 3 s) and is lowered once the controller runs. The
//! virtual one hangs still in the default pose (the physics does not run) until a command says
//! its supervisor is `running` (`reserve[1]`, see [`super::client::command_message`]; the
//! firmware ignores the reserve words); with `--gantry off` the physics runs from the first
//! command, with `--gantry fixed` the pelvis stays fixed in the air (for tests of the motors).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use super::client::H12_MOTORS;
use super::dds::{DdsConfig, RobotLink};
use super::messages::{ImuState, LowCmd, LowState, MOTOR_ENABLED, MotorState};
use crate::robot::JointCommand;
use crate::sim::{PhysicsEngine, SensorNoise, SimConfig, SimState};

/// Physics and state rate of the virtual robot (500 Hz, as the real one publishes).
pub const STATE_DT_S: f64 = 0.002;
/// The H1_2's `mode_machine` (its firmware's machine type), echoed by clients.
pub const H12_MODE_MACHINE: u8 = 6;

/// How `fame virtual-h12` runs the virtual robot.
#[derive(Clone, Debug)]
pub struct VirtualOptions {
    /// DDS domain and interface to publish on (`DdsConfig::loopback` for a local client).
    pub dds: DdsConfig,
    /// Stop after this long (benchmarks, tests); none: until killed.
    pub duration_s: Option<f64>,
    /// Hand forces, world frame, N (left, right), from the start of the physics.
    pub hand_forces_n: [[f64; 3]; 2],
    /// Seed of the simulator's own draws (sensor noise, joint injection).
    pub seed: u64,
    /// How the robot hangs before (and while) it runs.
    pub gantry: Gantry,
    /// The joints' armature, damping and friction (`assets/joint_models.toml`).
    pub joint_model: crate::model::JointModel,
    /// The physics engine behind the DDS interface.
    pub physics: crate::sim::Physics,
}

/// How the virtual robot hangs (see the module's doc).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gantry {
    /// Still in the default pose until the supervisor runs the controller.
    UntilRunning,
    /// No gantry: the physics runs from the first command.
    Off,
    /// The pelvis fixed in the air for good (tests of the motors).
    Fixed,
}

/// What a run measured.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct VirtualReport {
    /// `rt/lowstate` messages published.
    pub states_published: u64,
    /// Commands with a good CRC and finite values, applied to the simulator.
    pub commands_applied: u64,
    /// Commands refused: a bad CRC or a non-finite value.
    pub commands_bad_crc: u64,
    /// Wall time from publishing a state to receiving the command that answers it, ms.
    pub latency_p50_ms: f64,
    /// 99th percentile of that latency, ms.
    pub latency_p99_ms: f64,
    /// Commands whose answered tick was found, for the latency.
    pub latency_samples: usize,
    /// Where the pelvis ended, m, and whether the robot was standing.
    pub final_pelvis_height_m: f64,
    /// Whether the robot had fallen at the end (never with a fixed pelvis).
    pub fallen: bool,
    /// The physics ran (a command came).
    pub started: bool,
}

/// The LowState for a simulator state.
pub fn state_message(s: &SimState, tick: u32, enabled: &[bool]) -> LowState {
    let mut m = LowState { tick, mode_machine: H12_MODE_MACHINE, ..LowState::default() };
    let q = s.measured.imu.orientation;
    let (roll, pitch, yaw) = q.euler_angles();
    let f3 = |v: &nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
    m.imu_state = ImuState {
        quaternion: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        gyroscope: f3(&s.measured.imu.gyroscope_radps),
        accelerometer: f3(&s.measured.imu.accelerometer_mps2),
        rpy: [roll as f32, pitch as f32, yaw as f32],
        temperature: 40,
    };
    let motors = H12_MOTORS.min(s.measured.q_rad.len());
    for (j, (slot, on)) in m.motor_state.iter_mut().zip(enabled).enumerate().take(motors) {
        *slot = MotorState {
            mode: if *on { MOTOR_ENABLED } else { 0 },
            q: s.measured.q_rad[j] as f32,
            dq: s.measured.dq_radps[j] as f32,
            tau_est: s.measured.tau_measured_nm[j] as f32,
            temperature: [35, 35],
            vol: 58.0,
            ..MotorState::default()
        };
    }
    m.seal();
    m
}

/// The joint command a LowCmd asks of the motors (a disabled slot: limp).
pub fn joint_command(m: &LowCmd) -> (JointCommand, Vec<bool>) {
    let slots = &m.motor_cmd[..H12_MOTORS];
    let enabled: Vec<bool> = slots.iter().map(|c| c.mode == MOTOR_ENABLED).collect();
    let pick = |f: &dyn Fn(&super::messages::MotorCmd) -> f32| -> Vec<f64> {
        slots.iter().zip(&enabled).map(|(c, on)| if *on { f64::from(f(c)) } else { 0.0 }).collect()
    };
    let command = JointCommand {
        q_target_rad: slots.iter().map(|c| f64::from(c.q)).collect(),
        dq_target_radps: pick(&|c| c.dq),
        kp: pick(&|c| c.kp),
        kd: pick(&|c| c.kd),
        tau_ff_nm: pick(&|c| c.tau),
    };
    (command, enabled)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Runs the virtual robot until `duration_s` (or forever).
pub fn run(options: &VirtualOptions) -> anyhow::Result<VirtualReport> {
    let fixed_base = options.gantry == Gantry::Fixed;
    // A fixed pelvis hangs 0.3 m above standing height: the feet swing free.
    let initial_base = fixed_base
        .then(|| crate::sim::hanging_base(crate::model::urdf::h12(), &crate::model::JointTables::h12().default_pose()));
    let config = SensorNoise::h12().apply(SimConfig {
        physics_dt_s: STATE_DT_S,
        seed: options.seed,
        fixed_base,
        initial_base,
        joint_model: options.joint_model.clone(),
        ..SimConfig::default()
    });
    let mut sim: Box<dyn PhysicsEngine> = options.physics.open(config)?;
    let [l, r] = options.hand_forces_n;
    sim.set_hand_forces([l.into(), r.into()]);
    let mut link = RobotLink::robot(&options.dds)?;
    let mut report = VirtualReport::default();
    let mut enabled = vec![false; H12_MOTORS];
    // Publish times of recent ticks, for the latency of the commands that answer them.
    let mut published: VecDeque<(u32, Instant)> = VecDeque::with_capacity(512);
    let mut latencies_ms = Vec::new();
    let start = Instant::now();
    let mut next = start;
    let mut tick: u32 = 0;
    // Commands with the instant they were read: the loop looks for them every 200 µs while it
    // waits for the next state, so the latency is not rounded up to the 2 ms period.
    let mut received: Vec<(LowCmd, Instant)> = Vec::new();
    loop {
        let now = Instant::now();
        received.extend(link.take_all().into_iter().map(|m| (m, now)));
        for (m, received_at) in received.drain(..) {
            if m.crc != m.compute_crc() {
                report.commands_bad_crc += 1;
                continue;
            }
            let (command, on) = joint_command(&m);
            if !command.is_finite() {
                report.commands_bad_crc += 1;
                continue;
            }
            if let Some((_, at)) = published.iter().find(|(t, _)| *t == m.reserve[0]) {
                latencies_ms.push((received_at - *at).as_secs_f64() * 1e3);
            }
            let lowered = options.gantry != Gantry::UntilRunning || m.reserve[1] == super::client::PHASE_CODE_RUNNING;
            sim.set_command(command);
            enabled = on;
            report.commands_applied += 1;
            report.started |= lowered;
        }
        if report.started {
            sim.step();
        }
        tick = tick.wrapping_add((STATE_DT_S * 1e3) as u32).max(1);
        let state = sim.sim_state();
        link.write(state_message(&state, tick, &enabled))?;
        report.states_published += 1;
        if report.states_published % 500 == 0 {
            eprintln!(
                "fame virtual-h12: {:.0} s, pelvis at {:.3} m{}",
                start.elapsed().as_secs_f64(),
                state.base_pose.translation.z,
                if report.started { "" } else { " (in the gantry until the controller runs)" }
            );
        }
        if published.len() == published.capacity() {
            published.pop_front();
        }
        published.push_back((tick, Instant::now()));
        if options.duration_s.is_some_and(|d| start.elapsed().as_secs_f64() >= d) {
            break;
        }
        next += Duration::from_secs_f64(STATE_DT_S);
        let now = Instant::now();
        if now > next + Duration::from_millis(20) {
            next = now; // far behind (the machine stalled): no burst to catch up
        }
        loop {
            let now = Instant::now();
            if now >= next {
                break;
            }
            std::thread::sleep((next - now).min(Duration::from_micros(200)));
            let at = Instant::now();
            received.extend(link.take_all().into_iter().map(|m| (m, at)));
        }
    }
    latencies_ms.sort_by(f64::total_cmp);
    report.latency_p50_ms = percentile(&latencies_ms, 0.5);
    report.latency_p99_ms = percentile(&latencies_ms, 0.99);
    report.latency_samples = latencies_ms.len();
    let end = sim.sim_state();
    report.final_pelvis_height_m = end.base_pose.translation.z;
    report.fallen = end.fall.fallen && !fixed_base;
    Ok(report)
}
