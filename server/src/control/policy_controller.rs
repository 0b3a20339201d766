//! A learned policy from a bundle (Base, Base+Curr, FAME, or one brought from elsewhere) as a
//! [`Controller`]: encoder, observation history, actor, leg targets `q0 + scale * a`.

use nalgebra::{UnitQuaternion, Vector3};

use super::{ControlError, Controller, Targets, TickInput, TickOutput, pelvis_yaw};
use crate::model::JointTables;
use crate::policy::manifest::{EncoderSpec, ImuSource};
use crate::policy::observation::{ObservationBuilder, ObservationInput};
use crate::policy::{Actor, ForceFrame, PolicyBundle};
use crate::robot::{JointCommand, RobotState};

/// A policy bundle run as a [`Controller`]: it builds the observation history, runs the encoder and
/// actor, and turns actions into leg targets around the default pose at the bundle's gains.
pub struct PolicyController {
    name: String,
    bundle: PolicyBundle,
    observation: ObservationBuilder,
    upper_body: Vec<usize>,
    torso_joint: usize,
    base: JointCommand,
    action: Vec<f32>,
    last_action: Vec<f32>,
    latent: Vec<f32>,
    him: Vec<f32>,
    encoder_input: Vec<f32>,
    head_input: Vec<f32>,
}

impl PolicyController {
    /// `name` is how the UI and the CLI call it (e.g. `fame`, or the bundle's folder name).
    pub fn new(name: &str, bundle: PolicyBundle, tables: &JointTables) -> PolicyController {
        let m = &bundle.manifest;
        let base = JointCommand {
            q_target_rad: m.default_pose_rad.clone(),
            dq_target_radps: vec![0.0; m.joints.len()],
            kp: m.kp.clone(),
            kd: m.kd.clone(),
            tau_ff_nm: vec![0.0; m.joints.len()],
        };
        let actions = m.action.joints.len();
        let latent = m.encoder.as_ref().map_or(0, |e| e.latent_size);
        PolicyController {
            name: name.to_string(),
            observation: ObservationBuilder::new(m),
            upper_body: tables.groups.upper_body.clone(),
            torso_joint: tables.index("torso_joint").expect("H12 torso joint"),
            base,
            action: vec![0.0; actions],
            last_action: vec![0.0; actions],
            latent: vec![0.0; latent],
            him: Vec::new(),
            encoder_input: Vec::with_capacity(21),
            head_input: Vec::new(),
            bundle,
        }
    }

    /// The bundle this controller runs.
    pub fn bundle(&self) -> &PolicyBundle {
        &self.bundle
    }

    /// The encoder's input [q_ub, F_L, F_R] in the manifest's force frame.
    fn encoder_input(&mut self, input: &TickInput) -> &[f32] {
        let spec = self.bundle.manifest.encoder.as_ref().expect("an encoder");
        let s = input.state;
        let q_ub = self.upper_body.iter().map(|&j| s.q_rad[j]);
        let torso_rad = s.q_rad[self.torso_joint];
        encoder_input_into(
            spec,
            q_ub,
            &input.hand_forces_world_n,
            &s.imu.orientation,
            torso_rad,
            &mut self.encoder_input,
        );
        &self.encoder_input
    }
}

/// FAME's encoder input [q_ub (rad), F_L, F_R] with the forces (world frame, N) turned into the
/// spec's force frame and scaled, into `out` (cleared first). One function for the deployed
/// controller and the training environment, so both build it the same way.
pub fn encoder_input_into(
    spec: &EncoderSpec,
    q_ub_rad: impl Iterator<Item = f64>,
    forces_world_n: &[Vector3<f64>; 2],
    imu_orientation: &UnitQuaternion<f64>,
    torso_joint_rad: f64,
    out: &mut Vec<f32>,
) {
    let to_frame: UnitQuaternion<f64> = match spec.force_frame {
        ForceFrame::World => UnitQuaternion::identity(),
        ForceFrame::Heading => {
            UnitQuaternion::from_euler_angles(0.0, 0.0, -pelvis_yaw(imu_orientation, torso_joint_rad))
        }
        ForceFrame::Torso => imu_orientation.inverse(),
    };
    out.clear();
    out.extend(q_ub_rad.map(|q| q as f32));
    for f in forces_world_n {
        let f: Vector3<f64> = to_frame * f * spec.force_scale;
        out.extend(f.iter().map(|v| *v as f32));
    }
}

/// The actor's one-step input from a measured state, read the way a bundle's manifest says
/// (`imu`: the torso IMU as it is, or turned into the pelvis frame through the waist joint).
/// One function for the deployed controller and the training environment (which adds its
/// observation noise to what this returns).
pub fn observation_input<'a>(
    imu: ImuSource,
    torso_joint: usize,
    state: &'a RobotState,
    targets: &Targets,
    last_action: &'a [f32],
) -> ObservationInput<'a> {
    let (orientation, gyroscope_radps) = match imu {
        ImuSource::Torso => (state.imu.orientation, state.imu.gyroscope_radps),
        ImuSource::Pelvis => pelvis_imu(
            &state.imu.orientation,
            &state.imu.gyroscope_radps,
            state.q_rad[torso_joint],
            state.dq_radps[torso_joint],
        ),
    };
    ObservationInput {
        command: targets.velocity_command,
        base_height_command_m: targets.base_height_m,
        gyroscope_radps,
        projected_gravity: orientation.inverse() * Vector3::new(0.0, 0.0, -1.0),
        q_rad: &state.q_rad,
        dq_radps: &state.dq_radps,
        last_action,
    }
}

/// The pelvis's orientation and angular velocity (its own frame) from the torso IMU and the torso
/// (waist yaw) joint between them: R_pelvis = R_torso Rz(q)^T, ω_pelvis = Rz(q) ω_torso − q̇ z.
pub fn pelvis_imu(
    torso_orientation: &UnitQuaternion<f64>,
    torso_gyroscope_radps: &Vector3<f64>,
    torso_joint_rad: f64,
    torso_joint_radps: f64,
) -> (UnitQuaternion<f64>, Vector3<f64>) {
    let waist = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), torso_joint_rad);
    let orientation = torso_orientation * waist.inverse();
    let gyroscope = waist * torso_gyroscope_radps - Vector3::new(0.0, 0.0, torso_joint_radps);
    (orientation, gyroscope)
}

impl Controller for PolicyController {
    fn name(&self) -> &str {
        &self.name
    }

    fn ticks_per_period(&self) -> usize {
        (self.bundle.manifest.control_rate_hz * super::CONTROL_DT_S).round().max(1.0) as usize
    }

    fn gates_encoder_on_confidence(&self) -> bool {
        self.bundle.manifest.encoder.as_ref().is_some_and(|e| e.gate_on_confidence)
    }

    fn reset(&mut self) {
        self.observation.reset();
        self.last_action.fill(0.0);
    }

    fn tick(&mut self, input: &TickInput) -> Result<TickOutput, ControlError> {
        if self.bundle.encoder.is_some() {
            let x = self.encoder_input(input).to_vec();
            let encoder = self.bundle.encoder.as_mut().expect("an encoder");
            encoder.run_into(&x, &mut [&mut self.latent])?;
        }
        let observation = observation_input(
            self.bundle.manifest.observation.imu,
            self.torso_joint,
            input.state,
            input.targets,
            &self.last_action,
        );
        let latent = if self.latent.is_empty() { None } else { Some(self.latent.as_slice()) };
        let actor_input = self.observation.push(&observation, latent).to_vec();
        match &mut self.bundle.actor {
            Actor::OneGraph { net, has_him } => {
                if *has_him {
                    self.him.resize(crate::policy::HIM_SIZE, 0.0);
                    net.run_into(&actor_input, &mut [&mut self.action, &mut self.him])?;
                } else {
                    net.run_into(&actor_input, &mut [&mut self.action])?;
                }
            }
            Actor::TwoGraphs { estimator, policy } => {
                self.him.resize(estimator.output_sizes[0], 0.0);
                estimator.run_into(&actor_input, &mut [&mut self.him])?;
                self.head_input.clear();
                self.head_input.extend_from_slice(self.observation.newest());
                self.head_input.extend_from_slice(&self.him);
                policy.run_into(&self.head_input, &mut [&mut self.action])?;
            }
        }
        if self.action.iter().any(|a| !a.is_finite()) {
            return Err(ControlError::NonFinite(format!("policy `{}`", self.name)));
        }
        let spec = &self.bundle.manifest.action;
        if let Some(clip) = spec.clip {
            let clip = clip as f32;
            for a in &mut self.action {
                *a = a.clamp(-clip, clip);
            }
        }
        self.last_action.copy_from_slice(&self.action);
        let mut command = self.base.clone();
        for (k, (&motor, a)) in self.bundle.action_motors.iter().zip(&self.action).enumerate() {
            let mut offset = spec.scale.at(k) * *a as f64;
            if let Some(ranges) = &spec.scaled_clip_rad {
                offset = offset.clamp(ranges[k][0], ranges[k][1]);
            }
            command.q_target_rad[motor] = self.base.q_target_rad[motor] + offset;
        }
        for (&j, &q) in self.upper_body.iter().zip(&input.targets.upper_body_rad) {
            command.q_target_rad[j] = q;
        }
        Ok(TickOutput {
            command,
            action: self.action.clone(),
            latent: self.latent.clone(),
            him: self.him.clone(),
            observation: actor_input,
            encoder_input: self.encoder_input.clone(),
        })
    }
}
