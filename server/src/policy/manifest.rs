//! The policy bundle's manifest (`manifest.json`): everything a runtime needs to run a policy
//! trained here or elsewhere (PyTorch / RSL-RL -> ONNX). See `policies/README.md` for a complete,
//! commented example.

use serde::{Deserialize, Serialize};

pub use super::onnx_writer::HistoryOrder;

/// The bundle format this runtime reads.
pub const FORMAT: &str = "fame-policy-bundle/1";

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Upper body fixed at nominal in training, no curriculum, no encoder.
    Base,
    /// Pose curriculum, no encoder.
    BaseCurr,
    /// Curriculum and the upper-body context encoder.
    Fame,
}

impl Variant {
    pub fn label(&self) -> &'static str {
        match self {
            Variant::Base => "base",
            Variant::BaseCurr => "base_curr",
            Variant::Fame => "fame",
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
    pub fn size(&self, joints: usize, actions: usize) -> usize {
        match self {
            Term::Command | Term::AngularVelocity | Term::ProjectedGravity => 3,
            Term::BaseHeightCommand => 1,
            Term::JointPosition | Term::JointVelocity => joints,
            Term::LastAction => actions,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TermSpec {
    pub term: Term,
    /// Multiplies the term (the paper: angular velocity 0.5, joint velocity 0.05, others 1).
    #[serde(default = "one")]
    pub scale: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationSpec {
    pub terms: Vec<TermSpec>,
    /// Steps of history the actor sees (H_a).
    pub history_length: usize,
    pub history_order: HistoryOrder,
    /// Whether each history step carries the latent z after o_t ([o_t, z_t], FAME).
    #[serde(default)]
    pub latent_in_step: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionSpec {
    /// The joints the action drives, by name, in the action's order.
    pub joints: Vec<String>,
    /// Targets are q0 + scale * action.
    pub scale: f64,
    /// Actions are clipped to +-clip before scaling (legged_gym's clip_actions), if given.
    #[serde(default)]
    pub clip: Option<f64>,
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

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncoderSpec {
    pub file: String,
    /// Input name; the input is [q_ub (15, torso then left then right arm), F_L (3), F_R (3)].
    pub input: String,
    pub output: String,
    pub latent_size: usize,
    /// How many latents the actor sees (H_z); with `latent_in_step` this equals the history length.
    pub latent_history: usize,
    pub force_frame: ForceFrame,
    /// Multiplies the forces (N) before the encoder.
    #[serde(default = "one")]
    pub force_scale: f64,
}

/// The actor: one graph (HIM estimator + policy head) or two.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ActorSpec {
    /// `input` is the flattened history; outputs the actions and Î (estimated velocity + latent).
    OneGraph { graph: String, input: String, actions_output: String, him_output: Option<String> },
    /// The estimator maps the history to Î; the policy maps [newest step, Î] to the actions.
    TwoGraphs {
        estimator: String,
        estimator_input: String,
        estimator_output: String,
        policy: String,
        policy_input: String,
        policy_output: String,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub name: String,
    pub variant: Variant,
    #[serde(default = "fifty")]
    pub control_rate_hz: f64,
    /// All joints, motor order: the order of `default_pose_rad`, `kp`, `kd`, and of the
    /// joint-position and joint-velocity terms.
    pub joints: Vec<String>,
    pub default_pose_rad: Vec<f64>,
    pub kp: Vec<f64>,
    pub kd: Vec<f64>,
    pub action: ActionSpec,
    pub observation: ObservationSpec,
    #[serde(default)]
    pub encoder: Option<EncoderSpec>,
    pub actor: ActorSpec,
    /// Free-form: where it was trained, env-steps, wall time, ...
    #[serde(default)]
    pub notes: serde_json::Value,
}

fn fifty() -> f64 {
    50.0
}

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
        if !(self.action.scale.is_finite() && self.action.scale > 0.0) {
            return Err(format!("action scale {} must be positive", self.action.scale));
        }
        if self.observation.history_length == 0 {
            return Err("history_length must be at least 1".into());
        }
        if !(self.control_rate_hz > 0.0 && self.control_rate_hz <= 1000.0) {
            return Err(format!("control_rate_hz {} is out of range", self.control_rate_hz));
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
