//! The actor's observation (SPEC 3): one step o_t from the robot's sensors, in the manifest's
//! term order and scales, and its history in the manifest's order.

use std::collections::VecDeque;

use nalgebra::Vector3;

use super::manifest::{HistoryOrder, Manifest, Term};

/// What one observation step is made of (SI units, motor order).
#[derive(Clone, Copy, Debug)]
pub struct ObservationInput<'a> {
    /// Velocity command (vx, vy, yaw rate); zero for standing.
    pub command: [f64; 3],
    pub base_height_command_m: f64,
    /// Torso IMU angular velocity, IMU frame, rad/s.
    pub gyroscope_radps: Vector3<f64>,
    /// Unit gravity direction in the IMU frame.
    pub projected_gravity: Vector3<f64>,
    pub q_rad: &'a [f64],
    pub dq_radps: &'a [f64],
    pub last_action: &'a [f32],
}

#[derive(Clone, Debug)]
pub struct ObservationBuilder {
    terms: Vec<(Term, f64)>,
    default_pose: Vec<f64>,
    order: HistoryOrder,
    length: usize,
    /// Latents appended to each step (FAME) or kept as a separate history.
    latent_in_step: bool,
    latent_history: usize,
    history: VecDeque<Vec<f32>>,
    latents: VecDeque<Vec<f32>>,
    flat: Vec<f32>,
}

impl ObservationBuilder {
    pub fn new(manifest: &Manifest) -> ObservationBuilder {
        let separate_latents = match (&manifest.encoder, manifest.observation.latent_in_step) {
            (Some(e), false) => e.latent_history,
            _ => 0,
        };
        ObservationBuilder {
            terms: manifest.observation.terms.iter().map(|t| (t.term, t.scale)).collect(),
            default_pose: manifest.default_pose_rad.clone(),
            order: manifest.observation.history_order,
            length: manifest.observation.history_length,
            latent_in_step: manifest.observation.latent_in_step,
            latent_history: separate_latents,
            history: VecDeque::new(),
            latents: VecDeque::new(),
            flat: Vec::with_capacity(manifest.actor_input_size()),
        }
    }

    /// Forget the history: the next step fills every slot (so a policy starts from a steady
    /// history rather than zeros, which it never saw while standing).
    pub fn reset(&mut self) {
        self.history.clear();
        self.latents.clear();
    }

    /// o_t alone.
    pub fn step(&self, input: &ObservationInput) -> Vec<f32> {
        let mut out = Vec::with_capacity(76);
        for (term, scale) in &self.terms {
            let s = *scale;
            match term {
                Term::Command => out.extend(input.command.iter().map(|v| (v * s) as f32)),
                Term::BaseHeightCommand => out.push((input.base_height_command_m * s) as f32),
                Term::AngularVelocity => out.extend(input.gyroscope_radps.iter().map(|v| (v * s) as f32)),
                Term::ProjectedGravity => out.extend(input.projected_gravity.iter().map(|v| (v * s) as f32)),
                Term::JointPosition => {
                    out.extend(input.q_rad.iter().zip(&self.default_pose).map(|(q, q0)| ((q - q0) * s) as f32))
                }
                Term::JointVelocity => out.extend(input.dq_radps.iter().map(|v| (v * s) as f32)),
                Term::LastAction => out.extend(input.last_action.iter().map(|a| (*a as f64 * s) as f32)),
            }
        }
        out
    }

    /// Adds a step (with its latent, for FAME) and returns the actor's input.
    pub fn push(&mut self, input: &ObservationInput, latent: Option<&[f32]>) -> &[f32] {
        let mut step = self.step(input);
        if self.latent_in_step {
            step.extend_from_slice(latent.expect("a latent for a latent-carrying step"));
        } else if self.latent_history > 0 {
            let z = latent.expect("a latent for the latent history").to_vec();
            if self.latents.is_empty() {
                self.latents.extend(std::iter::repeat_n(z.clone(), self.latent_history));
            }
            self.latents.push_front(z);
            self.latents.truncate(self.latent_history);
        }
        if self.history.is_empty() {
            self.history.extend(std::iter::repeat_n(step.clone(), self.length));
        }
        // Newest at the front; flattened below in the manifest's order.
        self.history.push_front(step);
        self.history.truncate(self.length);
        self.flat.clear();
        let ordered: Box<dyn Iterator<Item = &Vec<f32>>> = match self.order {
            HistoryOrder::NewestFirst => Box::new(self.history.iter()),
            HistoryOrder::NewestLast => Box::new(self.history.iter().rev()),
        };
        for s in ordered {
            self.flat.extend_from_slice(s);
        }
        let latents: Box<dyn Iterator<Item = &Vec<f32>>> = match self.order {
            HistoryOrder::NewestFirst => Box::new(self.latents.iter()),
            HistoryOrder::NewestLast => Box::new(self.latents.iter().rev()),
        };
        for z in latents {
            self.flat.extend_from_slice(z);
        }
        &self.flat
    }

    /// The newest step as pushed ([o_t] or [o_t, z_t]).
    pub fn newest(&self) -> &[f32] {
        self.history.front().map(|s| s.as_slice()).unwrap_or(&[])
    }
}
