// `as Real` casts keep the one-line switch to rapier's f32 flavour compiling (see `sim::rapier`).
#![allow(clippy::unnecessary_cast)]

//! Domain randomization (SPEC 5, the paper's table): what is drawn per episode and how it acts
//! on the simulator. Ranges default to the paper's; `Randomization::none` changes nothing.

use nalgebra::Vector3;
use rand::Rng;

use super::build::{Links, World, inertia_matrix, to_glam};
use super::rapier::math::Real;
use crate::model::RobotModel;

/// The ranges to draw from (the paper's values by default).
#[derive(Clone, Debug, PartialEq)]
pub struct RandomizationRanges {
    /// Ground and robot friction coefficient.
    pub friction: [f64; 2],
    /// Restitution (rapier only).
    pub restitution: [f64; 2],
    /// Scale of each link's mass and inertia.
    pub link_mass_scale: [f64; 2],
    /// Extra mass on the torso, kg.
    pub payload_kg: [f64; 2],
    /// Shift of the torso's centre of mass per axis, m.
    pub body_displacement_m: [f64; 2],
    /// Scale of each joint's PD stiffness.
    pub kp_scale: [f64; 2],
    /// Scale of each joint's PD damping.
    pub kd_scale: [f64; 2],
    /// Joint injection noise (the paper's q <- q + eps), rad, drawn uniformly per joint every
    /// physics step and seen by the PD.
    pub joint_injection_rad: [f64; 2],
    /// Actuation offset on the policy's actions (the paper's a <- a + delta), drawn per joint per
    /// episode; it acts as a target offset of `action_scale * delta` on the action joints.
    pub actuation_offset: [f64; 2],
    /// The policies' action scale, rad per unit action (for the actuation offset).
    pub action_scale: f64,
    /// The joints the policies act on (motor order).
    pub action_joints: Vec<usize>,
    /// Control delay, physics steps (0 = none); "control delay on" in the paper: 0-1 control ticks.
    pub control_delay_steps: [usize; 2],
    /// Push every `push_interval_s` with a horizontal velocity change up to this, m/s.
    pub push_velocity_mps: [f64; 2],
    /// Time between pushes, s.
    pub push_interval_s: f64,
    /// Initial joint positions: q0 * U(scale) + U(offset).
    pub initial_pose_scale: [f64; 2],
    /// Offset added to each initial joint angle, rad.
    pub initial_pose_offset_rad: [f64; 2],
}

impl Default for RandomizationRanges {
    fn default() -> Self {
        RandomizationRanges {
            friction: [0.1, 3.0],
            restitution: [0.0, 1.0],
            link_mass_scale: [0.8, 1.2],
            payload_kg: [-3.0, 5.0],
            body_displacement_m: [-0.1, 0.1],
            kp_scale: [0.9, 1.1],
            kd_scale: [0.9, 1.1],
            joint_injection_rad: [-0.05, 0.05],
            actuation_offset: [-0.05, 0.05],
            action_scale: 0.25,
            action_joints: (0..12).collect(),
            control_delay_steps: [0, 4],
            push_velocity_mps: [0.0, 0.5],
            push_interval_s: 4.0,
            initial_pose_scale: [0.8, 1.2],
            initial_pose_offset_rad: [-0.1, 0.1],
        }
    }
}

/// One draw.
#[derive(Clone, Debug, PartialEq)]
pub struct Randomization {
    /// Ground and robot friction (`None`: the configuration's).
    pub friction: Option<f64>,
    /// Restitution (`None`: the configuration's; rapier only).
    pub restitution: Option<f64>,
    /// Per model body.
    pub link_mass_scale: Vec<f64>,
    /// Mass added to the torso, kg (negative removes, at most half of it).
    pub payload_kg: f64,
    /// Shift of the torso's centre of mass, torso frame, m.
    pub body_displacement_m: Vector3<f64>,
    /// Per joint.
    pub kp_scale: Vec<f64>,
    /// Per joint.
    pub kd_scale: Vec<f64>,
    /// Target offset per joint, rad.
    pub actuation_offset_rad: Vec<f64>,
    /// Half-width of the uniform noise on the PD's joint angles, rad.
    pub joint_injection_rad: f64,
    /// Physics steps between a command and the motors following it.
    pub control_delay_steps: usize,
}

fn uniform(rng: &mut impl Rng, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo { rng.random_range(lo..hi) } else { lo }
}

impl Randomization {
    /// Changes nothing.
    pub fn none(nq: usize) -> Randomization {
        Randomization {
            friction: None,
            restitution: None,
            link_mass_scale: Vec::new(),
            payload_kg: 0.0,
            body_displacement_m: Vector3::zeros(),
            kp_scale: vec![1.0; nq],
            kd_scale: vec![1.0; nq],
            actuation_offset_rad: vec![0.0; nq],
            joint_injection_rad: 0.0,
            control_delay_steps: 0,
        }
    }

    /// One draw from `ranges` for `model`.
    pub fn sample(ranges: &RandomizationRanges, model: &RobotModel, rng: &mut impl Rng) -> Randomization {
        let nq = model.nq();
        let mut actuation_offset_rad = vec![0.0; nq];
        for &j in &ranges.action_joints {
            actuation_offset_rad[j] = ranges.action_scale * uniform(rng, ranges.actuation_offset);
        }
        Randomization {
            friction: Some(uniform(rng, ranges.friction)),
            restitution: Some(uniform(rng, ranges.restitution)),
            link_mass_scale: (0..model.bodies.len()).map(|_| uniform(rng, ranges.link_mass_scale)).collect(),
            payload_kg: uniform(rng, ranges.payload_kg),
            body_displacement_m: Vector3::from_fn(|_, _| uniform(rng, ranges.body_displacement_m)),
            kp_scale: (0..nq).map(|_| uniform(rng, ranges.kp_scale)).collect(),
            kd_scale: (0..nq).map(|_| uniform(rng, ranges.kd_scale)).collect(),
            actuation_offset_rad,
            joint_injection_rad: ranges.joint_injection_rad[1].abs().max(ranges.joint_injection_rad[0].abs()),
            control_delay_steps: if ranges.control_delay_steps[1] > ranges.control_delay_steps[0] {
                rng.random_range(ranges.control_delay_steps[0]..=ranges.control_delay_steps[1])
            } else {
                ranges.control_delay_steps[0]
            },
        }
    }

    /// Initial joint positions around `q0`, within the joint limits.
    pub fn initial_pose(ranges: &RandomizationRanges, model: &RobotModel, q0: &[f64], rng: &mut impl Rng) -> Vec<f64> {
        q0.iter()
            .zip(&model.joints)
            .map(|(q, j)| {
                (q * uniform(rng, ranges.initial_pose_scale) + uniform(rng, ranges.initial_pose_offset_rad))
                    .clamp(j.limits.lower_rad, j.limits.upper_rad)
            })
            .collect()
    }

    /// A push: a horizontal velocity change of random direction and size.
    pub fn push(ranges: &RandomizationRanges, rng: &mut impl Rng) -> Vector3<f64> {
        let speed = uniform(rng, ranges.push_velocity_mps);
        let angle = rng.random_range(0.0..std::f64::consts::TAU);
        Vector3::new(speed * angle.cos(), speed * angle.sin(), 0.0)
    }

    /// Physical properties: masses, centre-of-mass shift, friction, restitution.
    pub(super) fn apply_to_world(&self, model: &RobotModel, world: &mut World, links: &Links) {
        for (index, body) in model.bodies.iter().enumerate() {
            let scale = self.link_mass_scale.get(index).copied().unwrap_or(1.0);
            let mut inertia = body.inertia.clone();
            inertia.mass_kg *= scale;
            inertia.rotational_kgm2 *= scale;
            if index == links.torso_body {
                // Payload and displacement act on the torso, as legged_gym's base randomization.
                let payload = self.payload_kg.max(-0.5 * inertia.mass_kg);
                let total = inertia.mass_kg + payload;
                inertia.com_m += self.body_displacement_m * (inertia.mass_kg.max(0.0) / total.max(1e-6));
                inertia.mass_kg = total;
            }
            let matrix = inertia_matrix(&inertia.rotational_kgm2);
            let props = super::rapier::prelude::MassProperties::with_inertia_matrix(
                to_glam(&inertia.com_m),
                inertia.mass_kg as Real,
                matrix,
            );
            world.bodies[links.bodies[index]].set_additional_mass_properties(props, true);
        }
        let colliders =
            links.foot_colliders.iter().flatten().chain(&links.other_colliders).chain(std::iter::once(&links.ground));
        for c in colliders {
            let collider = &mut world.colliders[*c];
            if let Some(f) = self.friction {
                collider.set_friction(f as Real);
            }
            if let Some(r) = self.restitution {
                collider.set_restitution(r as Real);
            }
        }
    }
}
