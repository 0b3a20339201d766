//! The actor's observation (SPEC 3): one step o_t from the robot's sensors, in the manifest's
//! term order and scales, and its history in the manifest's order.

use std::collections::VecDeque;

use nalgebra::Vector3;

use super::manifest::{HistoryOrder, HistoryStart, Manifest, Term};

/// What one observation step is made of (SI units, motor order).
#[derive(Clone, Copy, Debug)]
pub struct ObservationInput<'a> {
    /// Velocity command (vx, vy, yaw rate); zero for standing.
    pub command: [f64; 3],
    /// Commanded base height h_cmd, m.
    pub base_height_command_m: f64,
    /// Torso IMU angular velocity, IMU frame, rad/s.
    pub gyroscope_radps: Vector3<f64>,
    /// Unit gravity direction in the IMU frame.
    pub projected_gravity: Vector3<f64>,
    /// Joint angles, motor order, rad.
    pub q_rad: &'a [f64],
    /// Joint rates, motor order, rad/s.
    pub dq_radps: &'a [f64],
    /// The policy's previous action (raw, as the actor output it).
    pub last_action: &'a [f32],
}

/// Builds the actor's input from the sensors as a manifest lays it out: o_t's terms scaled and
/// clipped, the history of steps, and the latents (FAME).
#[derive(Clone, Debug)]
pub struct ObservationBuilder {
    /// Each term with its factor per entry.
    terms: Vec<(Term, Vec<f64>)>,
    /// o_t's entries clipped to +-clip after scaling, where the manifest says.
    clip: Option<f32>,
    default_pose: Vec<f64>,
    /// Latents appended to each step (FAME) or kept as a separate history.
    latent_in_step: bool,
    history: History,
    latents: History,
    flat: Vec<f32>,
}

/// The last `length` vectors, newest first inside, flattened in a history order. The first push
/// after a reset fills every slot with it (a steady history rather than zeros), or with zeros
/// where the history starts so.
#[derive(Clone, Debug)]
pub struct History {
    length: usize,
    order: HistoryOrder,
    start: HistoryStart,
    steps: VecDeque<Vec<f32>>,
}

impl History {
    /// An empty history of `length` steps in `order`; the first push fills every slot with that
    /// step.
    pub fn new(length: usize, order: HistoryOrder) -> History {
        History::starting(length, order, HistoryStart::FirstStep)
    }

    /// An empty history of `length` steps in `order`, started as `start` says on the first push.
    pub fn starting(length: usize, order: HistoryOrder, start: HistoryStart) -> History {
        History { length, order, start, steps: VecDeque::with_capacity(length + 1) }
    }

    /// Forgets every step: the next push starts the history anew.
    pub fn clear(&mut self) {
        self.steps.clear();
    }

    /// Adds `step` as the newest, dropping the oldest beyond `length`.
    pub fn push(&mut self, step: Vec<f32>) {
        if self.steps.is_empty() {
            let fill = match self.start {
                HistoryStart::FirstStep => step.clone(),
                HistoryStart::Zeros => vec![0.0; step.len()],
            };
            self.steps.extend(std::iter::repeat_n(fill, self.length));
        }
        self.steps.push_front(step);
        self.steps.truncate(self.length);
    }

    /// The newest vector (empty before the first push).
    pub fn newest(&self) -> &[f32] {
        self.steps.front().map(|s| s.as_slice()).unwrap_or(&[])
    }

    /// Appends the history to `out` in its order.
    pub fn extend_flat(&self, out: &mut Vec<f32>) {
        match self.order {
            HistoryOrder::NewestFirst => self.steps.iter().for_each(|s| out.extend_from_slice(s)),
            HistoryOrder::NewestLast => self.steps.iter().rev().for_each(|s| out.extend_from_slice(s)),
        }
    }
}

impl ObservationBuilder {
    /// The builder for `manifest`'s observation, with empty histories.
    pub fn new(manifest: &Manifest) -> ObservationBuilder {
        let separate_latents = match (&manifest.encoder, manifest.observation.latent_in_step) {
            (Some(e), false) => e.latent_history,
            _ => 0,
        };
        let spec = &manifest.observation;
        let (order, start) = (spec.history_order, spec.history_start);
        let (joints, actions) = (manifest.joints.len(), manifest.action.joints.len());
        ObservationBuilder {
            terms: spec.terms.iter().map(|t| (t.term, t.scale.expand(t.term.size(joints, actions)))).collect(),
            clip: spec.clip.map(|c| c as f32),
            default_pose: manifest.default_pose_rad.clone(),
            latent_in_step: spec.latent_in_step,
            history: History::starting(spec.history_length, order, start),
            latents: History::starting(separate_latents, order, start),
            flat: Vec::with_capacity(manifest.actor_input_size()),
        }
    }

    /// Forget the history: the next step fills every slot (so a policy starts from a steady
    /// history rather than zeros, which it never saw while standing), or zeros do.
    pub fn reset(&mut self) {
        self.history.clear();
        self.latents.clear();
    }

    /// o_t alone: each term's entries times their factors, then clipped where the manifest says.
    pub fn step(&self, input: &ObservationInput) -> Vec<f32> {
        let mut out = Vec::with_capacity(76);
        for (term, scale) in &self.terms {
            let raw: Box<dyn Iterator<Item = f64>> = match term {
                Term::Command => Box::new(input.command.iter().copied()),
                Term::BaseHeightCommand => Box::new(std::iter::once(input.base_height_command_m)),
                Term::AngularVelocity => Box::new(input.gyroscope_radps.iter().copied()),
                Term::ProjectedGravity => Box::new(input.projected_gravity.iter().copied()),
                Term::JointPosition => Box::new(input.q_rad.iter().zip(&self.default_pose).map(|(q, q0)| q - q0)),
                Term::JointVelocity => Box::new(input.dq_radps.iter().copied()),
                Term::LastAction => Box::new(input.last_action.iter().map(|a| *a as f64)),
            };
            out.extend(raw.zip(scale).map(|(v, s)| (v * s) as f32));
        }
        if let Some(clip) = self.clip {
            for v in &mut out {
                *v = v.clamp(-clip, clip);
            }
        }
        out
    }

    /// Adds a step (with its latent, for FAME) and returns the actor's input.
    pub fn push(&mut self, input: &ObservationInput, latent: Option<&[f32]>) -> &[f32] {
        let mut step = self.step(input);
        if self.latent_in_step {
            step.extend_from_slice(latent.expect("a latent for a latent-carrying step"));
        } else if self.latents.length > 0 {
            self.latents.push(latent.expect("a latent for the latent history").to_vec());
        }
        self.history.push(step);
        self.flat.clear();
        self.history.extend_flat(&mut self.flat);
        self.latents.extend_flat(&mut self.flat);
        &self.flat
    }

    /// The newest step as pushed (`[o_t]` or `[o_t, z_t]`).
    pub fn newest(&self) -> &[f32] {
        self.history.newest()
    }
}
