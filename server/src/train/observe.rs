//! What a policy in training is given: the deployed perception and input builders, with the
//! training noise on top. The hand forces come through [`Perception`] (the control loop's own
//! pipeline: estimators at the sensor rate, the encoder's low-pass and finite-value guard), the
//! actor's one-step input through [`observation_input`] and the encoder's through
//! [`encoder_input_into`], the functions the deployed [`crate::control::PolicyController`]
//! calls. Nothing of them is built again here; this module only adds the paper's observation
//! noise and keeps the histories the trainer needs (the encoder's *inputs*, so that z is
//! recomputed with the current encoder and trains end to end).

use nalgebra::Vector3;
use rand::Rng;
use rand::rngs::SmallRng;

use crate::control::{Perception, Targets, encoder_input_into, observation_input};
use crate::model::JointTables;
use crate::policy::Manifest;
use crate::policy::manifest::{EncoderSpec, ImuSource};
use crate::policy::observation::{History, ObservationBuilder, ObservationInput};
use crate::robot::RobotState;
use serde::{Deserialize, Serialize};

/// Uniform noise on the actor's inputs (SPEC 3), before scaling, at noise level 1.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NoiseConfig {
    /// Scale of every half-width below (0: no noise).
    pub level: f64,
    /// Half-width on each joint angle, rad.
    pub joint_position_rad: f64,
    /// Half-width on each joint velocity, rad/s.
    pub joint_velocity_radps: f64,
    /// Half-width on each gyroscope axis, rad/s.
    pub angular_velocity_radps: f64,
    /// Half-width on each component of the projected gravity (unit vector).
    pub gravity: f64,
    /// On each hand force the context encoder sees, N (not in the paper: at deployment the
    /// encoder sees the torque-based estimate, never the exact force).
    pub hand_force_n: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig {
            level: 1.0,
            joint_position_rad: 0.02,
            joint_velocity_radps: 2.0,
            angular_velocity_radps: 0.5,
            gravity: 0.05,
            hand_force_n: 2.0,
        }
    }
}

/// The hand forces FAME's encoder sees in training.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderForces {
    /// The forces applied, plus `noise.hand_force_n` (the paper's setting, as far as it says).
    #[default]
    Truth,
    /// An estimator run on the simulated sensors at the physics rate, as at deployment.
    QuasiStatic,
    /// The dynamic estimator (with the joints' rotor inertia, damping and friction), likewise.
    Dynamic,
}

impl EncoderForces {
    /// The estimator behind these forces (none for the truth).
    pub fn estimator(self) -> Option<crate::estimator::EstimatorKind> {
        match self {
            EncoderForces::Truth => None,
            EncoderForces::QuasiStatic => Some(crate::estimator::EstimatorKind::QuasiStatic),
            EncoderForces::Dynamic => Some(crate::estimator::EstimatorKind::Dynamic),
        }
    }
}

/// The context encoder's input history, flattened in the actor history's order.
struct EncoderInputs {
    spec: EncoderSpec,
    history: History,
    flat: Vec<f32>,
}

/// A training environment's policy inputs: the actor's observation history (proprioception; z
/// is joined by the trainer), FAME's encoder-input history and the perception that feeds it.
pub struct PolicyInputs {
    observation: ObservationBuilder,
    imu: ImuSource,
    encoder: Option<EncoderInputs>,
    /// FAME fed by an estimator (`encoder_forces` other than `truth`).
    perception: Option<Perception>,
    upper_body: Vec<usize>,
    torso_joint: usize,
    noise: NoiseConfig,
}

/// A uniform draw in ±`half_width` × `level` (no draw at 0: the random stream stays the same).
pub fn uniform_noise(rng: &mut SmallRng, level: f64, half_width: f64) -> f64 {
    let w = half_width * level;
    if w > 0.0 { rng.random_range(-w..w) } else { 0.0 }
}

impl PolicyInputs {
    /// For `manifest` (FAME's encoder from `encoder`; the actor's manifest without it, as the
    /// environment trains the proprioceptive part), the hand forces as `encoder_forces` says.
    pub fn new(
        manifest: &Manifest,
        encoder: Option<EncoderSpec>,
        encoder_forces: EncoderForces,
        noise: NoiseConfig,
        tables: &JointTables,
    ) -> PolicyInputs {
        let order = manifest.observation.history_order;
        let perception = (encoder.is_some()).then(|| encoder_forces.estimator()).flatten().map(Perception::h12);
        PolicyInputs {
            observation: ObservationBuilder::new(manifest),
            imu: manifest.observation.imu,
            encoder: encoder.map(|spec| EncoderInputs {
                history: History::new(spec.latent_history, order),
                spec,
                flat: Vec::new(),
            }),
            perception,
            upper_body: tables.groups.upper_body.clone(),
            torso_joint: tables.index("torso_joint").expect("H12 torso joint"),
            noise,
        }
    }

    /// A new episode: the histories and the perception's memories go.
    pub fn reset(&mut self) {
        self.observation.reset();
        if let Some(e) = &mut self.encoder {
            e.history.clear();
        }
        if let Some(p) = &mut self.perception {
            p.reset();
        }
    }

    /// Whether the hand forces come from an estimator that wants every sensor sample.
    pub fn senses(&self) -> bool {
        self.perception.is_some()
    }

    /// One sensor sample (every physics step), `dt_s` after the previous one.
    pub fn sense(&mut self, measured: &RobotState, dt_s: f64) {
        if let Some(p) = &mut self.perception {
            p.sense(measured, dt_s);
        }
    }

    /// A control step's inputs on `measured` (the simulator's sensors): the actor's observation
    /// with the paper's noise, and FAME's encoder input from the perceived hand forces (or, with
    /// `encoder_forces = "truth"`, the applied ones plus noise). Noise draws in a fixed order: the
    /// joint angles, the joint rates, the gyroscope, the projected gravity, the hand forces.
    /// Returns the actor's (noisy) input history, flattened.
    pub fn observe(
        &mut self,
        measured: &RobotState,
        applied_forces_world_n: &[[f64; 3]; 2],
        targets: &Targets,
        last_action: &[f32],
        rng: &mut SmallRng,
    ) -> Vec<f32> {
        let n = &self.noise;
        let level = n.level;
        let mut noisy = measured.clone();
        for q in &mut noisy.q_rad {
            *q += uniform_noise(rng, level, n.joint_position_rad);
        }
        for dq in &mut noisy.dq_radps {
            *dq += uniform_noise(rng, level, n.joint_velocity_radps);
        }
        let mut input = observation_input(self.imu, self.torso_joint, &noisy, targets, last_action);
        input.gyroscope_radps = input.gyroscope_radps.map(|v| v + uniform_noise(rng, level, n.angular_velocity_radps));
        input.projected_gravity = input.projected_gravity.map(|v| v + uniform_noise(rng, level, n.gravity));
        let actor_obs = self.observation.push(&input, None).to_vec();
        let Some(e) = &mut self.encoder else { return actor_obs };
        // As the deployed controller builds it, from the measured upper-body joints (here with
        // the actor's noise) and the hand forces the perception gives (or the truth with noise).
        let forces = match &mut self.perception {
            Some(p) => p.perceive(measured, crate::control::CONTROL_DT_S).encoder_world_n,
            None => [0, 1].map(|h| {
                Vector3::from(applied_forces_world_n[h]).map(|f| f + uniform_noise(rng, level, n.hand_force_n))
            }),
        };
        let q_ub = self.upper_body.iter().map(|&j| noisy.q_rad[j]);
        let torso_rad = measured.q_rad[self.torso_joint];
        let mut x = Vec::with_capacity(21);
        encoder_input_into(&e.spec, q_ub, &forces, &measured.imu.orientation, torso_rad, &mut x);
        e.history.push(x);
        e.flat.clear();
        e.history.extend_flat(&mut e.flat);
        actor_obs
    }

    /// The critic's one-step input: the clean (privileged) state, as the actor's would be.
    pub fn clean_step(
        &self,
        measured: &RobotState,
        dq_true_radps: &[f64],
        targets: &Targets,
        last_action: &[f32],
    ) -> Vec<f32> {
        let clean = ObservationInput {
            dq_radps: dq_true_radps,
            ..observation_input(self.imu, self.torso_joint, measured, targets, last_action)
        };
        self.observation.step(&clean)
    }

    /// FAME: the encoder's inputs [q_ub, F_L, F_R] x H_z, in the history's order (else empty).
    pub fn encoder_obs(&self) -> &[f32] {
        self.encoder.as_ref().map_or(&[], |e| e.flat.as_slice())
    }

    /// FAME: the newest encoder input (else empty).
    pub fn newest_encoder_input(&self) -> &[f32] {
        self.encoder.as_ref().map_or(&[], |e| e.history.newest())
    }

    /// The joint model the estimator assumes (the simulator's, in training).
    pub fn set_joint_model(&mut self, joint_model: &crate::model::JointModel) {
        if let Some(p) = &mut self.perception {
            p.set_joint_model(joint_model);
        }
    }

    /// FAME fed by an estimator: the perception, for its settings (the estimator, the filter).
    pub fn perception_mut(&mut self) -> Option<&mut Perception> {
        self.perception.as_mut()
    }
}
