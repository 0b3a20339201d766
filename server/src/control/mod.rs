//! The 50 Hz control side. Controllers (the learned policies from bundles and the model-based
//! `com_balance`) sit behind one interface, [`Controller`]; [`ControlLoop`] runs the estimator,
//! the active controller, live switching with blending, the NaN fallback and the safety limits.
//! Nothing here knows which robot backend it drives.

pub mod com_balance;
pub mod force_balance;
pub mod perception;
pub mod policy_controller;
pub mod targets;

use nalgebra::{UnitQuaternion, Vector3};

use crate::estimator::{EstimatorKind, ForceEstimate};
use crate::model::{JointTables, RobotModel};
use crate::robot::{JointCommand, RobotState};
pub use com_balance::ComBalanceController;
pub use force_balance::ForceBalanceController;
pub use perception::{Percept, Perception};
pub use policy_controller::{PolicyController, encoder_input_into, observation_input};
pub use targets::TargetShaper;

/// The controllers every loop has, with no bundle behind them (model-based).
pub const BUILT_IN: [&str; 2] = ["com_balance", "force_balance"];

/// Whether `name` is one of [`BUILT_IN`].
pub fn is_built_in(name: &str) -> bool {
    BUILT_IN.contains(&name)
}

/// Control period of the paper, s (50 Hz).
pub const CONTROL_DT_S: f64 = 0.02;
/// Controller switches blend the joint command over this long, s.
pub const SWITCH_BLEND_S: f64 = 0.25;

/// What the operator (or the curriculum, or the evaluation) asks for.
#[derive(Clone, Debug, PartialEq)]
pub struct Targets {
    /// Upper-body joint targets q_ub (torso, left arm, right arm), rad.
    pub upper_body_rad: Vec<f64>,
    /// Commanded base height h_cmd, m (the paper's nominal: 1.0).
    pub base_height_m: f64,
    /// Velocity command (zero for standing).
    pub velocity_command: [f64; 3],
}

impl Targets {
    /// The default pose's upper body, h_cmd = 1.0 m and a zero velocity command.
    pub fn nominal(tables: &JointTables) -> Targets {
        Targets {
            upper_body_rad: tables.upper_body_of(&tables.default_pose()),
            base_height_m: 1.0,
            velocity_command: [0.0; 3],
        }
    }
}

/// What a controller sees each tick.
#[derive(Clone, Copy, Debug)]
pub struct TickInput<'a> {
    /// What the robot measured.
    pub state: &'a RobotState,
    /// The targets, already made safe (finite, within joint limits) and shaped by the loop's
    /// [`TargetShaper`].
    pub targets: &'a Targets,
    /// The hand forces for the encoder, world frame: estimated, or true with oracle forces.
    pub hand_forces_world_n: [Vector3<f64>; 2],
}

/// What a controller returns each tick.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TickOutput {
    /// The joint command for the robot (targets, gains, feed-forward torques).
    pub command: JointCommand,
    /// The raw action a_t (12), for policies.
    pub action: Vec<f32>,
    /// The latent z_t (8), for FAME.
    pub latent: Vec<f32>,
    /// Î_t: estimated base velocity (3) and the HIM latent (32), for policies that give it.
    pub him: Vec<f32>,
    /// The actor's input this tick (the flattened observation history), for policies.
    pub observation: Vec<f32>,
    /// The encoder's input [q_ub, F_L, F_R] this tick, for FAME.
    pub encoder_input: Vec<f32>,
}

/// Why a controller's tick failed; the loop then falls back to `com_balance`.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// The named controller produced a non-finite value.
    #[error("{0} produced a non-finite value")]
    NonFinite(String),
    /// Running a bundle's network failed.
    #[error(transparent)]
    Inference(#[from] crate::policy::BundleError),
    /// The named controller (first) panicked with the message (second).
    #[error("{0} panicked: {1}")]
    Panicked(String, String),
}

/// The message a panic carried (`panic!` with a literal or a formatted string), for reports.
pub fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

/// A controller behind the loop: 50 Hz (or faster) from measured state and targets to a joint
/// command.
pub trait Controller: Send {
    /// The controller's name, as the UI, the CLI and [`ControlLoop::switch_to`] call it.
    fn name(&self) -> &str;
    /// Forget histories (after a reset, or when the controller takes over).
    fn reset(&mut self);
    /// One tick: the joint command (and, for policies, their internals) for `input`.
    fn tick(&mut self, input: &TickInput) -> Result<TickOutput, ControlError>;
    /// Ticks per 20 ms control period ([`CONTROL_DT_S`]): 1, or 2 and 4 for policies that run
    /// at 100 and 200 Hz (the period's physics steps split evenly between the ticks).
    fn ticks_per_period(&self) -> usize {
        1
    }
    /// Whether the controller's encoder was trained behind the estimate's confidence gate (a
    /// bundle's `encoder.gate_on_confidence`): the loop then gates its input the same way.
    fn gates_encoder_on_confidence(&self) -> bool {
        false
    }
}

/// Everything the loop did in one tick, for the UI, logs and tests.
#[derive(Clone, Debug)]
pub struct TickReport {
    /// Name of the controller that was active at the end of the tick (the fallback's if it took
    /// over).
    pub controller: String,
    /// The command sent: clamped to the joint limits and blended during a switch.
    pub command: JointCommand,
    /// The active controller's own output, before clamping and blending.
    pub output: TickOutput,
    /// Which estimator fed this tick.
    pub estimator: EstimatorKind,
    /// The active estimator's view of both hands (torso frame, with conditioning).
    pub estimates: [ForceEstimate; 2],
    /// The estimated forces in the world frame.
    pub estimated_forces_world_n: [Vector3<f64>; 2],
    /// What the encoder was given.
    pub encoder_forces_world_n: [Vector3<f64>; 2],
    /// How far each hand's estimate can be trusted this tick ([`perception::Confidence`]).
    pub confidence: [f64; 2],
    /// Set on the tick a controller failed and `com_balance` took over.
    pub fallback: Option<String>,
    /// Time left in a blend between controllers, s.
    pub blend_remaining_s: f64,
}

struct Blend {
    from: JointCommand,
    remaining_s: f64,
}

/// The control loop: one per robot.
pub struct ControlLoop {
    tables: JointTables,
    lower_rad: Vec<f64>,
    upper_rad: Vec<f64>,
    /// Sensor samples → hand-force estimates → what the encoder sees (the same pipeline that
    /// training drives); its `estimator` is the one whose output the controllers get.
    pub perception: Perception,
    /// The arms' targets on their way to the operator's, at bounded speed and acceleration.
    pub target_shaper: TargetShaper,
    controllers: Vec<Box<dyn Controller>>,
    active: usize,
    /// Where `com_balance` is among `controllers` (the fallback).
    fallback: usize,
    blend: Option<Blend>,
    last_command: Option<JointCommand>,
    /// Feed the encoder the true forces instead of the estimate (debugging, simulation only).
    pub oracle_forces: bool,
}

/// The quasi-static estimator's encoder low-pass, s (see [`Perception::encoder_force_filter_s`]).
pub const ENCODER_FORCE_FILTER_S: f64 = 0.3;

impl ControlLoop {
    /// A loop with the model-based `com_balance` and `force_balance` and the given controllers;
    /// `com_balance` is active first (and the fallback).
    pub fn new(model: &RobotModel, tables: &JointTables, mut controllers: Vec<Box<dyn Controller>>) -> ControlLoop {
        controllers.insert(0, Box::new(ComBalanceController::new(model, tables)));
        controllers.insert(1, Box::new(ForceBalanceController::new(model, tables)));
        ControlLoop {
            tables: tables.clone(),
            lower_rad: model.lower_limits(),
            upper_rad: model.upper_limits(),
            perception: Perception::new(model, tables, EstimatorKind::default()),
            target_shaper: TargetShaper::default(),
            controllers,
            active: 0,
            fallback: 0,
            blend: None,
            last_command: None,
            oracle_forces: false,
        }
    }

    /// The one way every user builds its loop from policy bundles (name, folder) on the H12:
    /// `com_balance`, `force_balance` and a [`PolicyController`] per bundle; the error names the
    /// bundle that did not load.
    pub fn with_bundles(bundles: &[(String, std::path::PathBuf)]) -> Result<ControlLoop, String> {
        let tables = JointTables::h12();
        let mut controllers: Vec<Box<dyn Controller>> = Vec::new();
        for (name, dir) in bundles {
            let bundle = crate::policy::PolicyBundle::load(dir).map_err(|e| format!("bundle `{name}`: {e}"))?;
            controllers.push(Box::new(PolicyController::new(name, bundle, tables)));
        }
        Ok(ControlLoop::new(crate::model::urdf::h12(), tables, controllers))
    }

    /// Names of every controller in the loop, built-in ones first.
    pub fn controller_names(&self) -> Vec<String> {
        self.controllers.iter().map(|c| c.name().to_string()).collect()
    }

    /// Name of the active controller.
    pub fn active_name(&self) -> &str {
        self.controllers[self.active].name()
    }

    /// How many ticks the active controller takes per control period (see
    /// [`Controller::ticks_per_period`]).
    pub fn ticks_per_period(&self) -> usize {
        self.controllers[self.active].ticks_per_period()
    }

    /// The ticks per period of the controller `name`, if there is one.
    pub fn ticks_per_period_of(&self, name: &str) -> Option<usize> {
        self.controllers.iter().find(|c| c.name() == name).map(|c| c.ticks_per_period())
    }

    /// Makes `name` the active controller; the command blends from the current one.
    pub fn switch_to(&mut self, name: &str) -> Result<(), String> {
        let index = self
            .controllers
            .iter()
            .position(|c| c.name() == name)
            .ok_or_else(|| format!("no controller `{name}` (available: {})", self.controller_names().join(", ")))?;
        if index != self.active {
            self.activate(index);
        }
        Ok(())
    }

    fn activate(&mut self, index: usize) {
        self.controllers[index].reset();
        self.active = index;
        // Deploy what the policy was trained on (training drives the same `Perception`).
        self.perception.confidence.gate_encoder = self.controllers[index].gates_encoder_on_confidence();
        if let Some(from) = self.last_command.clone() {
            self.blend = Some(Blend { from, remaining_s: SWITCH_BLEND_S });
        }
    }

    /// After the robot was reset: histories go, no blending from the old state.
    pub fn reset(&mut self) {
        for c in &mut self.controllers {
            c.reset();
        }
        self.blend = None;
        self.last_command = None;
        self.perception.reset();
        self.target_shaper.reset();
    }

    /// The encoder's low-pass in force now, s.
    pub fn effective_encoder_force_filter_s(&self) -> f64 {
        self.perception.effective_encoder_force_filter_s()
    }

    /// One sensor sample, `dt_s` after the previous one: the estimators run at the sensor rate
    /// (every physics step in simulation, every state message on a robot), the controllers at the
    /// next [`tick`](Self::tick), which uses the latest estimate.
    pub fn sense(&mut self, state: &RobotState, dt_s: f64) {
        self.perception.sense(state, dt_s);
    }

    /// One control tick on `state` (no ground truth at hand). Uses the estimate of the last
    /// [`sense`](Self::sense)d sample, which should be `state`; a caller that does not sense
    /// between ticks gets the estimators run here, once per tick.
    pub fn tick(&mut self, state: &RobotState, targets: &Targets) -> TickReport {
        self.tick_after(state, None, targets, CONTROL_DT_S)
    }

    /// [`tick`](Self::tick), `dt_s` after the previous one (a share of the period for a faster
    /// policy: the closed loop says how it split the period), with the true hand forces where
    /// the backend has them (the oracle switch feeds them to the encoder instead of the estimate).
    pub fn tick_after(
        &mut self,
        state: &RobotState,
        true_hand_forces_world_n: Option<[Vector3<f64>; 2]>,
        targets: &Targets,
        dt_s: f64,
    ) -> TickReport {
        let percept = self.perception.perceive(state, dt_s);
        let encoder_forces = match (self.oracle_forces, true_hand_forces_world_n) {
            (true, Some(truth)) => truth,
            _ => percept.encoder_world_n,
        };
        let mut targets = self.safe_targets(targets);
        targets.upper_body_rad = self.target_shaper.follow(&targets.upper_body_rad, dt_s);
        let input = TickInput { state, targets: &targets, hand_forces_world_n: encoder_forces };
        let mut fallback = None;
        // A controller that panics (a bug in a brought policy's code path, a library assertion)
        // is treated as one that failed: the loop falls back instead of dying with it.
        let active = &mut self.controllers[self.active];
        let ticked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| active.tick(&input)))
            .unwrap_or_else(|panic| Err(ControlError::Panicked(active.name().to_string(), panic_message(&*panic))));
        let output = match ticked {
            Ok(out) if finite(&out) => out,
            failed => {
                let why = match failed {
                    Err(e) => e.to_string(),
                    Ok(_) => format!("{} produced a non-finite command", self.active_name()),
                };
                fallback = Some(format!("{why}; falling back to com_balance"));
                self.activate(self.fallback);
                self.controllers[self.fallback].tick(&input).expect("com_balance does not fail")
            }
        };
        let mut command = output.command.clone();
        self.clamp(&mut command);
        let mut blend_remaining_s = 0.0;
        if let Some(blend) = &mut self.blend {
            blend.remaining_s -= dt_s;
            let w = (blend.remaining_s / SWITCH_BLEND_S).clamp(0.0, 1.0);
            mix(&mut command, &blend.from, w);
            blend_remaining_s = blend.remaining_s.max(0.0);
            if blend.remaining_s <= 0.0 {
                self.blend = None;
            }
        }
        self.last_command = Some(command.clone());
        TickReport {
            controller: self.active_name().to_string(),
            command,
            output,
            estimator: self.perception.estimator,
            estimates: percept.estimates,
            estimated_forces_world_n: percept.estimated_world_n,
            confidence: percept.confidence,
            encoder_forces_world_n: encoder_forces,
            fallback,
            blend_remaining_s,
        }
    }

    /// Upper-body targets within the joint limits, finite; h_cmd within the paper's range.
    fn safe_targets(&self, targets: &Targets) -> Targets {
        let ub = &self.tables.groups.upper_body;
        let default = self.tables.default_pose();
        Targets {
            upper_body_rad: ub
                .iter()
                .enumerate()
                .map(|(k, &j)| {
                    let v = targets.upper_body_rad.get(k).copied().filter(|v| v.is_finite()).unwrap_or(default[j]);
                    v.clamp(self.lower_rad[j], self.upper_rad[j])
                })
                .collect(),
            base_height_m: if targets.base_height_m.is_finite() { targets.base_height_m.clamp(0.6, 1.05) } else { 1.0 },
            velocity_command: targets.velocity_command.map(|v| if v.is_finite() { v } else { 0.0 }),
        }
    }

    fn clamp(&self, command: &mut JointCommand) {
        for (j, q) in command.q_target_rad.iter_mut().enumerate() {
            *q = q.clamp(self.lower_rad[j], self.upper_rad[j]);
        }
    }
}

fn finite(out: &TickOutput) -> bool {
    let c = &out.command;
    c.q_target_rad.iter().chain(&c.dq_target_radps).chain(&c.kp).chain(&c.kd).chain(&c.tau_ff_nm).all(|v| v.is_finite())
        && out.action.iter().chain(&out.latent).chain(&out.him).all(|v| v.is_finite())
}

/// `command = (1 - w) command + w from`, field by field.
fn mix(command: &mut JointCommand, from: &JointCommand, w: f64) {
    let lerp = |a: &mut Vec<f64>, b: &Vec<f64>| {
        for (x, y) in a.iter_mut().zip(b) {
            *x = (1.0 - w) * *x + w * y;
        }
    };
    lerp(&mut command.q_target_rad, &from.q_target_rad);
    lerp(&mut command.dq_target_radps, &from.dq_target_radps);
    lerp(&mut command.kp, &from.kp);
    lerp(&mut command.kd, &from.kd);
    lerp(&mut command.tau_ff_nm, &from.tau_ff_nm);
}

/// The pelvis heading (yaw) from the torso IMU and the torso joint angle.
pub fn pelvis_yaw(imu_orientation: &UnitQuaternion<f64>, torso_joint_rad: f64) -> f64 {
    let (_, _, torso_yaw) = imu_orientation.euler_angles();
    torso_yaw - torso_joint_rad
}

/// One tick of the bundle in `dir` on `state` through the control loop the server runs
/// (targets: the upper body where the state has it, h_cmd 1.0 m, no hand forces): the action
/// and the command it would send.
pub fn dry_run(dir: &std::path::Path, state: &crate::robot::RobotState) -> Result<TickReport, String> {
    let name = "bundle-under-check".to_string();
    let mut control = ControlLoop::with_bundles(&[(name.clone(), dir.to_path_buf())])?;
    control.switch_to(&name)?;
    let tables = crate::model::JointTables::h12();
    let targets = Targets {
        upper_body_rad: tables.groups.upper_body.iter().map(|&j| state.q_rad[j]).collect(),
        base_height_m: 1.0,
        velocity_command: [0.0; 3],
    };
    let report = control.tick(state, &targets);
    match &report.fallback {
        Some(why) => Err(why.clone()),
        None => Ok(report),
    }
}
