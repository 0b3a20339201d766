//! `fame identify`: each arm joint's rotor inertia, damping and friction from a recorded
//! excitation, written as a joint-model set (`assets/joint_models.toml`'s form) that the
//! simulator can apply and the dynamic estimator assume.
//!
//! The data flow: [`excitation::Excitation`] (the trajectory) → [`record`] (drives any
//! [`Robot`]: the simulator in a gantry, or a real H1_2 through the DDS client under its safety
//! supervisor, and keeps every sensor sample) → [`fit::fit`] (least squares per joint, the
//! links' inertias from the model) → [`fit::Identification::joint_model`] (the set).

pub mod excitation;
pub mod fit;
pub mod recording;

use std::time::{Duration, Instant};

use anyhow::{Result, bail};

use crate::control::CONTROL_DT_S;
use crate::model::tables::Gains;
use crate::robot::{JointCommand, OperatorRequest, Robot, RobotState};
pub use excitation::{Excitation, ExcitationConfig};
pub use fit::{FitConfig, Identification, JointFit, fit};

/// How the excitation is run.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordOptions {
    /// The move from where the robot is to the excitation's centre pose, s.
    pub approach_s: f64,
    /// The hold at the centre before the excitation starts, s.
    pub settle_s: f64,
    /// The PD gains the motors track the trajectory with (motor order).
    pub gains: Vec<Gains>,
    /// A measured torque above this share of a motor's effort limit stops the run.
    pub max_torque_fraction: f64,
    /// A joint faster than this stops the run, rad/s.
    pub max_speed_radps: f64,
    /// Keep the control period in wall-clock time (a real robot); a simulator runs flat out.
    pub real_time: bool,
    /// How long to wait for a real robot's supervisor to finish its soft move, s.
    pub supervisor_timeout_s: f64,
}

impl RecordOptions {
    /// Options tracking with `gains` and stopping above `max_speed_radps` (rad/s): a 3 s approach,
    /// 1 s settle, a stop at 80 % of any effort limit, no real-time pacing, a 60 s wait for a
    /// supervisor.
    pub fn new(gains: Vec<Gains>, max_speed_radps: f64) -> RecordOptions {
        RecordOptions {
            approach_s: 3.0,
            settle_s: 1.0,
            gains,
            max_torque_fraction: 0.8,
            max_speed_radps,
            real_time: false,
            supervisor_timeout_s: 60.0,
        }
    }
}

/// What a run recorded.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// Every sensor sample during the excitation (not the approach).
    pub samples: Vec<RobotState>,
    /// The largest share of its effort limit any motor's measured torque reached.
    pub peak_torque_fraction: f64,
    /// The largest joint speed measured, rad/s.
    pub peak_speed_radps: f64,
    /// Why the run stopped early (the motors were damped), if it did; the samples up to then
    /// are kept (a real robot's run is worth keeping even when cut short).
    pub stopped: Option<String>,
}

/// Drives `robot` through `excitation` and keeps its sensor samples. A robot with a safety
/// supervisor is first waited on until its soft move holds the default pose, then started; the
/// run stops with the motors damped as soon as a torque or a speed passes its bound or the
/// supervisor leaves `running` (`Recording::stopped` says why; an error is only for a run that
/// could not start).
pub fn record(robot: &mut dyn Robot, excitation: &Excitation, options: &RecordOptions) -> Result<Recording> {
    let model = crate::model::urdf::h12();
    let effort: Vec<f64> = model.joints.iter().map(|j| j.limits.effort_nm).collect();
    let mut pace = Pace::new(options.real_time);
    if robot.supervisor().is_some() {
        wait_for_hold(robot, &mut pace, options.supervisor_timeout_s)?;
        let supervisor = robot.supervisor().expect("checked");
        supervisor.request(OperatorRequest::Start).map_err(|e| anyhow::anyhow!("the supervisor refused Start: {e}"))?;
    }
    robot.advance(&mut |_, _| {});
    let start = robot.state().q_rad;
    anyhow::ensure!(start.len() == excitation.center_rad.len(), "the robot has {} joints, not the H1_2's", start.len());
    let mut recording = Recording::default();
    let mut fault: Option<String> = None;
    let periods = |seconds: f64| (seconds / CONTROL_DT_S).round() as usize;
    let approach = periods(options.approach_s).max(1);
    let settle = periods(options.settle_s);
    let excite = periods(excitation.duration_s);
    for period in 0..approach + settle + excite {
        let (q, dq) = if period < approach + settle {
            let x = ((period + 1) as f64 / approach as f64).min(1.0);
            let s = x * x * (3.0 - 2.0 * x);
            let q = start.iter().zip(&excitation.center_rad).map(|(a, b)| a + s * (b - a)).collect();
            (q, vec![0.0; start.len()])
        } else {
            excitation.at((period - approach - settle + 1) as f64 * CONTROL_DT_S)
        };
        let mut command = JointCommand::hold(&q, &options.gains);
        command.dq_target_radps = dq;
        robot.command(&command);
        let excitation_running = period >= approach + settle;
        robot.advance(&mut |state, _| {
            for (j, (tau, dq)) in state.tau_measured_nm.iter().zip(&state.dq_radps).enumerate() {
                let share = tau.abs() / effort[j];
                recording.peak_torque_fraction = recording.peak_torque_fraction.max(share);
                recording.peak_speed_radps = recording.peak_speed_radps.max(dq.abs());
                if fault.is_none() && !(share <= options.max_torque_fraction && dq.abs() <= options.max_speed_radps) {
                    fault = Some(format!(
                        "joint {} at {tau:.1} N m ({:.0} % of its limit) and {dq:.2} rad/s: past the run's bounds \
                         ({:.0} %, {:.1} rad/s)",
                        model.joints[j].name,
                        100.0 * share,
                        100.0 * options.max_torque_fraction,
                        options.max_speed_radps
                    ));
                }
            }
            if excitation_running {
                recording.samples.push(state.clone());
            }
        });
        if fault.is_none()
            && let Some(supervisor) = robot.supervisor()
        {
            let status = supervisor.status();
            if status.state != "running" {
                fault = Some(format!("the supervisor is `{}`: {}", status.state, status.detail));
            }
        }
        if let Some(reason) = fault {
            let q = robot.state().q_rad;
            robot.command(&JointCommand::damping(&q, 2.0));
            if let Some(supervisor) = robot.supervisor() {
                let _ = supervisor.request(OperatorRequest::Damp(format!("fame identify: {reason}")));
            }
            recording.stopped = Some(reason);
            return Ok(recording);
        }
        pace.wait();
    }
    // Hold the centre pose; a supervised robot's motors go to damping when the client drops.
    let mut command = JointCommand::hold(&excitation.center_rad, &options.gains);
    command.dq_target_radps.fill(0.0);
    robot.command(&command);
    Ok(recording)
}

/// Advances a supervised robot until its soft move has brought it to `hold`.
fn wait_for_hold(robot: &mut dyn Robot, pace: &mut Pace, timeout_s: f64) -> Result<()> {
    let started = Instant::now();
    loop {
        robot.advance(&mut |_, _| {});
        let status = robot.supervisor().expect("a supervised robot").status();
        match status.state {
            "hold" => return Ok(()),
            "damping" => bail!("the supervisor is damping the motors: {}", status.detail),
            _ if started.elapsed().as_secs_f64() > timeout_s => {
                bail!(
                    "the supervisor did not reach `hold` in {timeout_s} s (it is `{}`: {})",
                    status.state,
                    status.detail
                )
            }
            _ => pace.wait(),
        }
    }
}

/// The control period in wall-clock time, where asked for.
struct Pace {
    next: Option<Instant>,
}

impl Pace {
    fn new(real_time: bool) -> Pace {
        Pace { next: real_time.then(Instant::now) }
    }

    fn wait(&mut self) {
        if let Some(next) = &mut self.next {
            *next += Duration::from_secs_f64(CONTROL_DT_S);
            let now = Instant::now();
            if *next > now {
                std::thread::sleep(*next - now);
            } else {
                *next = now;
            }
        }
    }
}
