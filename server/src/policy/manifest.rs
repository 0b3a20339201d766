//! The policy bundle's manifest (`manifest.json`): everything a runtime needs to run a policy
//! trained here or elsewhere (PyTorch / RSL-RL -> ONNX). See `docs/reference/policy-bundle.md` for a complete,
//! commented example.

use serde::{Deserialize, Serialize};

pub use super::onnx_writer::HistoryOrder;

/// The bundle format this runtime reads.
pub const FORMAT: &str = "fame-policy-bundle/1";

/// Which of the paper's recipes trained the policy (SPEC 2), or none of them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Upper body fixed at nominal in training, no curriculum, no encoder.
    Base,
    /// Pose curriculum, no encoder.
    BaseCurr,
    /// Curriculum and the upper-body context encoder.
    Fame,
    /// A policy of another recipe (brought from elsewhere): an encoder or not, compared with
    /// no paper figure in the evaluation's report.
    Custom,
}

impl Variant {
    /// The variant's name in the manifest and reports (`base`, `base_curr`, `fame`, `custom`).
    pub fn label(&self) -> &'static str {
        match self {
            Variant::Base => "base",
            Variant::BaseCurr => "base_curr",
            Variant::Fame => "fame",
            Variant::Custom => "custom",
        }
    }
}

/// One observation term of o_t (SPEC 3), in the order listed. Sizes are fixed by the term.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Term {
    /// Velocity command (vx, vy, yaw rate): zero for standing. 3.
    Command,
    /// Commanded base height h_cmd, m. 1.
    BaseHeightCommand,
    /// Torso IMU angular velocity in the IMU frame, rad/s. 3.
    AngularVelocity,
    /// Gravity's unit direction in the IMU frame. 3.
    ProjectedGravity,
    /// q - q0, motor order, rad. 27.
    JointPosition,
    /// dq, motor order, rad/s. 27.
    JointVelocity,
    /// The previous action (12).
    LastAction,
}

impl Term {
    /// The name in the manifest.
    pub fn label(&self) -> String {
        serde_json::to_value(self).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default()
    }

    /// Numbers the term adds to o_t, given the robot's `joints` and the policy's `actions`.
    pub fn size(&self, joints: usize, actions: usize) -> usize {
        match self {
            Term::Command | Term::AngularVelocity | Term::ProjectedGravity => 3,
            Term::BaseHeightCommand => 1,
            Term::JointPosition | Term::JointVelocity => joints,
            Term::LastAction => actions,
        }
    }
}

/// A scale: one number for every entry, or one per entry (e.g. a velocity command's
/// [2, 2, 0.25] for vx, vy and the yaw rate).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Scale {
    /// The same factor for every entry.
    Uniform(f64),
    /// One factor per entry, in the term's (or the action's) order.
    PerEntry(Vec<f64>),
}

impl Default for Scale {
    fn default() -> Self {
        Scale::Uniform(1.0)
    }
}

impl From<f64> for Scale {
    fn from(v: f64) -> Self {
        Scale::Uniform(v)
    }
}

impl Scale {
    /// The factor of entry `i` (validated to exist).
    pub fn at(&self, i: usize) -> f64 {
        match self {
            Scale::Uniform(v) => *v,
            Scale::PerEntry(v) => v[i],
        }
    }

    /// The factors of `n` entries.
    pub fn expand(&self, n: usize) -> Vec<f64> {
        (0..n).map(|i| self.at(i)).collect()
    }

    /// `Ok` when the scale fits `n` entries and every factor is finite.
    fn check(&self, n: usize, what: &str) -> Result<(), String> {
        match self {
            Scale::Uniform(v) if v.is_finite() => Ok(()),
            Scale::PerEntry(v) if v.len() == n && v.iter().all(|x| x.is_finite()) => Ok(()),
            Scale::PerEntry(v) if v.len() != n => {
                Err(format!("{what}: the scale has {} entries for {n} numbers (give one number or {n})", v.len()))
            }
            _ => Err(format!("{what}: the scale must be finite")),
        }
    }
}

/// One entry of the observation's term list: the term and its scale.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TermSpec {
    /// Which quantity.
    pub term: Term,
    /// Multiplies the term (the paper: angular velocity 0.5, joint velocity 0.05, others 1); a
    /// list scales entry by entry.
    #[serde(default)]
    pub scale: Scale,
}

fn one() -> f64 {
    1.0
}

/// How the history starts after a reset.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HistoryStart {
    /// The first step fills every slot (a steady history; this project's training).
    #[default]
    FirstStep,
    /// Every slot starts at zero (common in deploy scripts).
    Zeros,
}

/// Which IMU the angular-velocity and projected-gravity terms read.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImuSource {
    /// The torso's IMU (the H1_2's `LowState` IMU, on the torso link).
    #[default]
    Torso,
    /// The pelvis's frame: the torso IMU turned back through the torso (waist) joint, as
    /// Unitree's deploy scripts do for H1_2 policies trained on the pelvis.
    Pelvis,
}

/// How the joints are driven while the policy runs.
pub const JOINT_DRIVES: [&str; 1] = ["explicit_pd"];

/// How the actor's observation is laid out: the terms of o_t, the history and its order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationSpec {
    /// The terms of o_t, in the order they are concatenated.
    pub terms: Vec<TermSpec>,
    /// Steps of history the actor sees (H_a).
    pub history_length: usize,
    /// Whether the newest step comes first or last in the flattened history.
    pub history_order: HistoryOrder,
    /// Whether each history step carries the latent z after o_t ([o_t, z_t], FAME).
    #[serde(default)]
    pub latent_in_step: bool,
    /// How the history starts after a reset (default: the first step fills it).
    #[serde(default)]
    pub history_start: HistoryStart,
    /// The IMU the angular-velocity and projected-gravity terms read (default: the torso's).
    #[serde(default)]
    pub imu: ImuSource,
    /// Every entry of o_t clipped to +-clip after scaling (legged_gym's `clip_observations`).
    #[serde(default)]
    pub clip: Option<f64>,
}

/// What the actor's output means: the joints it drives, its scale and clipping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionSpec {
    /// The joints the action drives, by name, in the action's order.
    pub joints: Vec<String>,
    /// Targets are q0 + scale * action; a list scales joint by joint.
    pub scale: Scale,
    /// Actions are clipped to +-clip before scaling (legged_gym's clip_actions), if given.
    #[serde(default)]
    pub clip: Option<f64>,
    /// The scaled action (scale * a, rad from q0) clipped to a [low, high] per action joint,
    /// after `clip`: the per-joint, asymmetric ranges of code bases that clip the target's
    /// offset. The last action the observation sees stays the raw (clipped) action.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scaled_clip_rad: Option<Vec<[f64; 2]>>,
}

/// The frame hand forces are expressed in for the encoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForceFrame {
    /// World axes.
    World,
    /// World axes turned by the pelvis's heading (x forward, z up): what a standing policy
    /// should see whichever way the robot faces.
    Heading,
    /// The torso's axes.
    Torso,
}

/// The upper-body context encoder (FAME): its graph, its input and output names and how its forces
/// are given.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncoderSpec {
    /// ONNX file name, relative to the bundle's folder.
    pub file: String,
    /// Input name; the input is [q_ub (15, torso then left then right arm), F_L (3), F_R (3)].
    pub input: String,
    /// Output name: the latent z.
    pub output: String,
    /// Numbers in the latent z (8 in the paper).
    pub latent_size: usize,
    /// How many latents the actor sees (H_z); with `latent_in_step` this equals the history length.
    pub latent_history: usize,
    /// The frame the hand forces are expressed in before the encoder.
    pub force_frame: ForceFrame,
    /// Multiplies the forces (N) before the encoder.
    #[serde(default = "one")]
    pub force_scale: f64,
    /// Trained with the estimate's confidence gate on (`[env] confidence_gate`): the encoder saw
    /// the last trusted estimate while the arms moved fast, so the deployed loop turns the same
    /// gate on for it (`control::perception::Confidence::gate_encoder`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub gate_on_confidence: bool,
}

/// The actor: one graph (HIM estimator + policy head) or two.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ActorSpec {
    /// `input` is the flattened history; outputs the actions and Î (estimated velocity + latent).
    OneGraph {
        /// ONNX file name, relative to the bundle's folder.
        graph: String,
        /// Input name.
        input: String,
        /// Name of the actions output.
        actions_output: String,
        /// Name of the Î output, if the graph exposes it.
        him_output: Option<String>,
    },
    /// The estimator maps the history to Î; the policy maps [newest step, Î] to the actions.
    TwoGraphs {
        /// The HIM estimator's ONNX file name, relative to the bundle's folder.
        estimator: String,
        /// The estimator's input name (the flattened history).
        estimator_input: String,
        /// The estimator's output name (Î).
        estimator_output: String,
        /// The policy's ONNX file name, relative to the bundle's folder.
        policy: String,
        /// The policy's input name ([newest step, Î]).
        policy_input: String,
        /// The policy's output name (the actions).
        policy_output: String,
    },
}

/// A policy bundle's manifest (`manifest.json`): the robot it was trained for, how its observation
/// and actions are laid out, and its graphs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The bundle format, [`FORMAT`] for this runtime.
    pub format: String,
    /// The policy's name.
    pub name: String,
    /// The recipe that trained it.
    pub variant: Variant,
    /// The rate the policy runs at, Hz: one of [`CONTROL_RATES_HZ`] (50 when absent).
    #[serde(default = "fifty")]
    pub control_rate_hz: f64,
    /// All joints, motor order: the order of `default_pose_rad`, `kp`, `kd`, and of the
    /// joint-position and joint-velocity terms.
    pub joints: Vec<String>,
    /// The default pose q0 per joint, rad: the action's and the joint-position term's origin.
    pub default_pose_rad: Vec<f64>,
    /// Gains of every joint, those the policy does not drive included: sent with every command.
    pub kp: Vec<f64>,
    /// Derivative (damping) gain of every joint, N m s/rad (`kp` is in N m/rad); sent with every
    /// command, as `kp` is.
    pub kd: Vec<f64>,
    /// How the gains act: `explicit_pd` (the motor's PD on the measured state, as the H1_2's
    /// motor drivers and this simulator do). Stiff implicit position drives (Isaac Gym's DOF
    /// drives) are refused with what to do instead.
    #[serde(default = "explicit_pd")]
    pub joint_drive: String,
    /// What the actor's output drives.
    pub action: ActionSpec,
    /// The actor's observation.
    pub observation: ObservationSpec,
    /// The upper-body context encoder, if the policy has one (FAME does).
    #[serde(default)]
    pub encoder: Option<EncoderSpec>,
    /// The actor's graph or graphs.
    pub actor: ActorSpec,
    /// Free-form: where it was trained, env-steps, wall time, ...
    #[serde(default)]
    pub notes: serde_json::Value,
}

fn fifty() -> f64 {
    50.0
}

fn explicit_pd() -> String {
    JOINT_DRIVES[0].into()
}

/// The control rates the loop runs a policy at: the 200 Hz physics (and the robot's 50 Hz loop)
/// divided evenly.
pub const CONTROL_RATES_HZ: [f64; 3] = [50.0, 100.0, 200.0];

impl Manifest {
    /// Numbers in one observation step (o_t, plus z_t when the step carries it).
    pub fn step_size(&self) -> usize {
        let o: usize =
            self.observation.terms.iter().map(|t| t.term.size(self.joints.len(), self.action.joints.len())).sum();
        o + if self.observation.latent_in_step { self.encoder.as_ref().map_or(0, |e| e.latent_size) } else { 0 }
    }

    /// The actor's input size: the history of steps, plus separate latents when not in the steps.
    pub fn actor_input_size(&self) -> usize {
        let latents = match (&self.encoder, self.observation.latent_in_step) {
            (Some(e), false) => e.latent_size * e.latent_history,
            _ => 0,
        };
        self.step_size() * self.observation.history_length + latents
    }

    /// Checks the manifest's own consistency (the graphs are checked against it on loading).
    pub fn validate(&self) -> Result<(), String> {
        if self.format != FORMAT {
            return Err(format!("format is `{}`, this runtime reads `{FORMAT}`", self.format));
        }
        let n = self.joints.len();
        for (field, len) in
            [("default_pose_rad", self.default_pose_rad.len()), ("kp", self.kp.len()), ("kd", self.kd.len())]
        {
            if len != n {
                return Err(format!("`{field}` has {len} values for {n} joints"));
            }
        }
        if let Some(bad) = self.action.joints.iter().find(|j| !self.joints.contains(j)) {
            return Err(format!("action joint `{bad}` is not among `joints`"));
        }
        if self.action.joints.is_empty() {
            return Err("the action drives no joint".into());
        }
        let actions = self.action.joints.len();
        self.action.scale.check(actions, "action")?;
        if self.action.scale.expand(actions).iter().any(|v| *v <= 0.0) {
            return Err(format!("action scale {:?} must be positive", self.action.scale));
        }
        if let Some(ranges) = &self.action.scaled_clip_rad {
            if ranges.len() != actions {
                return Err(format!("`scaled_clip_rad` has {} ranges for {actions} action joints", ranges.len()));
            }
            if let Some((i, r)) =
                ranges.iter().enumerate().find(|(_, r)| !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]))
            {
                return Err(format!(
                    "`scaled_clip_rad` of `{}` is {r:?}: give finite [low, high] with low <= high",
                    self.action.joints[i]
                ));
            }
        }
        if self.action.clip.is_some_and(|c| !(c.is_finite() && c > 0.0)) {
            return Err("action `clip` must be positive".into());
        }
        for t in &self.observation.terms {
            t.scale.check(t.term.size(n, actions), &format!("observation term `{}`", t.term.label()))?;
        }
        if self.observation.clip.is_some_and(|c| !(c.is_finite() && c > 0.0)) {
            return Err("observation `clip` must be positive".into());
        }
        if self.observation.history_length == 0 {
            return Err("history_length must be at least 1".into());
        }
        if !CONTROL_RATES_HZ.contains(&self.control_rate_hz) {
            return Err(format!(
                "control_rate_hz {}: this runtime runs policies at {:?} Hz (the 200 Hz physics divided evenly; the \
                 server's frames stay at 50 Hz)",
                self.control_rate_hz, CONTROL_RATES_HZ
            ));
        }
        if !JOINT_DRIVES.contains(&self.joint_drive.as_str()) {
            return Err(format!(
                "joint_drive `{}`: this runtime drives joints by explicit PD only ({:?}), as the H1_2's motor \
                 drivers do; for joints trained under stiff implicit position drives (Isaac Gym), give the \
                 stiffest `kp`/`kd` the real motors hold in `kp`/`kd`",
                self.joint_drive, JOINT_DRIVES
            ));
        }
        match (self.variant, &self.encoder) {
            (Variant::Fame, None) => return Err("variant `fame` needs an `encoder`".into()),
            (Variant::Base | Variant::BaseCurr, Some(_)) => {
                return Err(format!("variant `{}` has no encoder, but the manifest gives one", self.variant.label()));
            }
            _ => {}
        }
        if self.observation.latent_in_step && self.encoder.is_none() {
            return Err("latent_in_step needs an encoder".into());
        }
        if let Some(e) = &self.encoder {
            if self.observation.latent_in_step && e.latent_history != self.observation.history_length {
                return Err(format!(
                    "latent_history {} differs from history_length {} although latents ride in the steps",
                    e.latent_history, self.observation.history_length
                ));
            }
            if e.latent_size == 0 {
                return Err("latent_size must be at least 1".into());
            }
        }
        let numbers = self.default_pose_rad.iter().chain(&self.kp).chain(&self.kd);
        if numbers.clone().any(|v| !v.is_finite()) || self.kp.iter().chain(&self.kd).any(|v| *v < 0.0) {
            return Err("default pose and gains must be finite, gains non-negative".into());
        }
        Ok(())
    }
}
