// `as Real` casts keep the one-line switch to rapier's f32 flavour compiling (see `sim::rapier`).
#![allow(clippy::unnecessary_cast)]

//! Building the rapier world from the [`RobotModel`], and reading and writing the robot's state
//! in it. Only this module and `sensors` know rapier's types.

use super::rapier::math::{Real, Rotation, Vector};
use super::rapier::prelude::*;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::SimConfig;
use crate::dynamics::{self, Data};
use crate::model::{Geometry, RobotModel, Shape};

pub fn to_glam(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as Real, v.y as Real, v.z as Real)
}

pub fn to_na(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

pub fn pose_to_glam(p: &Isometry3<f64>) -> Pose {
    let q = p.rotation.quaternion();
    Pose::from_parts(
        to_glam(&p.translation.vector),
        Rotation::from_xyzw(q.i as Real, q.j as Real, q.k as Real, q.w as Real),
    )
}

pub fn pose_to_na(p: &Pose) -> Isometry3<f64> {
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::from(to_na(p.translation)),
        UnitQuaternion::new_normalize(nalgebra::Quaternion::new(r.w as f64, r.x as f64, r.y as f64, r.z as f64)),
    )
}

/// A 3 x 3 inertia tensor in rapier's types.
pub fn inertia_matrix(m: &nalgebra::Matrix3<f64>) -> super::rapier::math::Matrix {
    super::rapier::math::Matrix::from_cols(
        to_glam(&m.column(0).into_owned()),
        to_glam(&m.column(1).into_owned()),
        to_glam(&m.column(2).into_owned()),
    )
}

/// Everything a simulation owns; cloned whole for snapshots.
#[derive(Clone)]
pub struct World {
    pub islands: IslandManager,
    pub broad_phase: DefaultBroadPhase,
    pub narrow_phase: NarrowPhase,
    pub bodies: RigidBodySet,
    pub colliders: ColliderSet,
    pub impulse_joints: ImpulseJointSet,
    pub multibody_joints: MultibodyJointSet,
    pub soft_bodies: SoftBodySet,
}

/// Where the model's bodies and joints live in the world.
#[derive(Clone, Debug)]
pub struct Links {
    /// Rigid body of each model body.
    pub bodies: Vec<RigidBodyHandle>,
    /// Multibody link id of each model body.
    link_ids: Vec<usize>,
    pub ground: ColliderHandle,
    /// Colliders of the left and right foot.
    pub foot_colliders: [Vec<ColliderHandle>; 2],
    /// Every robot collider that is not a foot's.
    pub other_colliders: Vec<ColliderHandle>,
    pub torso_body: usize,
    /// Which model body carries each collider (for contact reports).
    q: Vec<f64>,
    dq: Vec<f64>,
}

const ROBOT_GROUP: Group = Group::GROUP_1;
const GROUND_GROUP: Group = Group::GROUP_2;

/// A URDF shape as a rapier shape and its pose in the body (cylinders and capsules are along z
/// in URDF, along y in rapier).
fn shared_shape(shape: &Shape) -> Option<(Pose, SharedShape)> {
    let y_to_z = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
    );
    let (shared, local) = match &shape.geometry {
        Geometry::Box { size_m } => (
            SharedShape::cuboid((size_m.x / 2.0) as Real, (size_m.y / 2.0) as Real, (size_m.z / 2.0) as Real),
            shape.origin,
        ),
        Geometry::Cylinder { radius_m, length_m } => {
            (SharedShape::cylinder((length_m / 2.0) as Real, *radius_m as Real), shape.origin * y_to_z)
        }
        Geometry::Capsule { radius_m, length_m } => {
            (SharedShape::capsule_y((length_m / 2.0) as Real, *radius_m as Real), shape.origin * y_to_z)
        }
        Geometry::Sphere { radius_m } => (SharedShape::ball(*radius_m as Real), shape.origin),
        Geometry::Mesh { .. } => return None,
    };
    Some((pose_to_glam(&local), shared))
}

/// A rotation taking the x axis onto `axis` (rapier's revolute joints turn about their frames' x).
fn x_onto(axis: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::x(), axis)
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI))
}

pub fn build_world(model: &RobotModel, config: &SimConfig) -> (World, Links) {
    let mut world = World {
        islands: IslandManager::new(),
        broad_phase: DefaultBroadPhase::new(),
        narrow_phase: NarrowPhase::new(),
        bodies: RigidBodySet::new(),
        colliders: ColliderSet::new(),
        impulse_joints: ImpulseJointSet::new(),
        multibody_joints: MultibodyJointSet::new(),
        soft_bodies: SoftBodySet::new(),
    };
    let ground_body = world.bodies.insert(RigidBodyBuilder::fixed());
    let ground = world.colliders.insert_with_parent(
        ColliderBuilder::cuboid(50.0, 50.0, 0.5)
            .translation(Vector::new(0.0, 0.0, -0.5))
            .friction(config.friction as Real)
            .restitution(config.restitution as Real)
            .collision_groups(InteractionGroups::new(GROUND_GROUP, ROBOT_GROUP, InteractionTestMode::And)),
        ground_body,
        &mut world.bodies,
    );

    // Bodies placed at the zero configuration; `set_configuration` moves them afterwards.
    let mut data = Data::new(model);
    let base = config.initial_base.unwrap_or_else(|| Isometry3::translation(0.0, 0.0, 1.0));
    dynamics::forward_kinematics(model, &mut data, &base, &vec![0.0; model.nq()]);
    let mut bodies = Vec::new();
    let mut foot_colliders = [Vec::new(), Vec::new()];
    let mut other_colliders = Vec::new();
    for (index, body) in model.bodies.iter().enumerate() {
        let builder =
            if index == 0 && config.fixed_base { RigidBodyBuilder::fixed() } else { RigidBodyBuilder::dynamic() };
        let i = &body.inertia;
        let m = &i.rotational_kgm2;
        let inertia = inertia_matrix(m);
        let handle = world.bodies.insert(
            builder
                .pose(pose_to_glam(&data.world_from_body[index]))
                .additional_mass_properties(MassProperties::with_inertia_matrix(
                    to_glam(&i.com_m),
                    i.mass_kg as Real,
                    inertia,
                ))
                .can_sleep(false),
        );
        // One collider per body (a compound for several shapes), so rapier's contact clustering
        // can merge a foot's contacts into one manifold of at most four points.
        let shapes: Vec<(Pose, SharedShape)> = body.collisions.iter().filter_map(shared_shape).collect();
        if !shapes.is_empty() {
            let collider = if shapes.len() == 1 {
                ColliderBuilder::new(shapes[0].1.clone()).position(shapes[0].0)
            } else {
                ColliderBuilder::compound(shapes)
            };
            let c = world.colliders.insert_with_parent(
                collider
                    .density(0.0)
                    .friction(config.friction as Real)
                    .restitution(config.restitution as Real)
                    .collision_groups(InteractionGroups::new(ROBOT_GROUP, GROUND_GROUP, InteractionTestMode::And)),
                handle,
                &mut world.bodies,
            );
            match body.name.as_str() {
                "left_ankle_roll_link" => foot_colliders[0].push(c),
                "right_ankle_roll_link" => foot_colliders[1].push(c),
                _ => other_colliders.push(c),
            }
        }
        bodies.push(handle);
    }
    for (j, joint) in model.joints.iter().enumerate() {
        let child = model.joint_body(j);
        let parent = model.bodies[child].parent.expect("joint child has a parent");
        let align = Isometry3::from_parts(Translation3::identity(), x_onto(&joint.axis));
        let frame1 = model.bodies[child].placement_in_parent * align;
        let limits = [joint.limits.lower_rad as Real, joint.limits.upper_rad as Real];
        let mut builder = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
            .local_frame1(pose_to_glam(&frame1))
            .local_frame2(pose_to_glam(&align))
            .contacts_enabled(false);
        if limits[0].is_finite() && limits[1].is_finite() {
            builder = builder.limits(JointAxis::AngX, limits);
        }
        world
            .multibody_joints
            .insert(bodies[parent], bodies[child], builder.build(), true)
            .expect("the model is a tree");
    }
    let link_ids = bodies
        .iter()
        .map(|h| world.multibody_joints.rigid_body_link(*h).expect("every body is in the multibody").id)
        .collect();
    let links = Links {
        torso_body: model.body_index("torso_link").unwrap_or(0),
        bodies,
        link_ids,
        ground,
        foot_colliders,
        other_colliders,
        q: vec![0.0; model.nq()],
        dq: vec![0.0; model.nq()],
    };
    {
        let mb = links.multibody_mut(&mut world);
        // Settle the root's degrees of freedom (free or fixed) before sizing per-DoF vectors.
        let (mb, bodies) = mb;
        mb.forward_kinematics(bodies, true);
        mb.damping_mut().fill(0.0);
    }
    links.set_armature(&mut world, config.armature_kgm2);
    (world, links)
}

impl Links {
    fn multibody<'w>(&self, world: &'w World) -> &'w Multibody {
        let link = world.multibody_joints.rigid_body_link(self.bodies[0]).expect("root link");
        world.multibody_joints.get_multibody(link.multibody).expect("the robot multibody")
    }

    fn multibody_mut<'w>(&self, world: &'w mut World) -> (&'w mut Multibody, &'w mut RigidBodySet) {
        let link = *world.multibody_joints.rigid_body_link(self.bodies[0]).expect("root link");
        let mb = world.multibody_joints.get_multibody_mut(link.multibody).expect("the robot multibody");
        (mb, &mut world.bodies)
    }

    /// Generalized-coordinate index of each joint's degree of freedom.
    fn dof(&self, mb: &Multibody, joint: usize) -> usize {
        mb.link(self.link_ids[joint + 1]).expect("joint link").assembly_id()
    }

    pub fn set_armature(&self, world: &mut World, armature_kgm2: f64) {
        let (mb, _) = self.multibody_mut(world);
        let dofs: Vec<usize> = (0..self.q.len()).map(|j| self.dof(mb, j)).collect();
        let armature = mb.armature_mut();
        armature.fill(0.0);
        for d in dofs {
            armature[d] = armature_kgm2 as Real;
        }
    }

    /// rapier builds a constraint (and a solve against the 33 x 33 mass matrix) for every limited
    /// joint every step, active or not: that was a tenth of the step. Arm a joint's limit only
    /// while the joint is within `margin_rad` of it, which is all the solver needs to stop it.
    /// "Near" looks two steps ahead at the joint's current speed.
    pub fn arm_limits_near(&mut self, world: &mut World, margin_rad: f64, dt_s: f64, lower: &[f64], upper: &[f64]) {
        self.joint_state(world);
        let (q, dq) = (self.q.clone(), self.dq.clone());
        let link_ids = self.link_ids.clone();
        let (mb, _) = self.multibody_mut(world);
        for (j, angle) in q.iter().enumerate() {
            let reach = margin_rad + 2.0 * dt_s * dq[j].abs();
            let near = *angle < lower[j] + reach || *angle > upper[j] - reach;
            if !(lower[j].is_finite() && upper[j].is_finite()) {
                continue;
            }
            let joint = &mut mb.link_mut(link_ids[j + 1]).expect("joint link").joint.data;
            joint.limit_axes.set(JointAxesMask::ANG_X, near);
        }
    }

    /// Joint angles and rates, model order.
    pub fn joint_state(&mut self, world: &World) -> (&[f64], &[f64]) {
        let mb = self.multibody(world);
        let velocity = mb.generalized_velocity();
        for j in 0..self.q.len() {
            let link = mb.link(self.link_ids[j + 1]).expect("joint link");
            // A revolute joint's coordinate is the angle about its frame's x axis (index 3).
            self.q[j] = link.joint().coords()[3] as f64;
            self.dq[j] = velocity[link.assembly_id()] as f64;
        }
        (&self.q, &self.dq)
    }

    pub fn body_pose(&self, world: &World, body: usize) -> Isometry3<f64> {
        pose_to_na(world.bodies[self.bodies[body]].position())
    }

    pub fn base_pose(&self, world: &World) -> Isometry3<f64> {
        self.body_pose(world, 0)
    }

    /// Pelvis linear (of its frame origin) and angular velocity, world frame.
    pub fn base_velocity(&self, world: &World) -> (Vector3<f64>, Vector3<f64>) {
        self.body_velocity(world, 0, &Vector3::zeros())
    }

    /// Velocity of a point fixed to `body` (given in the body frame) and the body's angular
    /// velocity, world frame.
    pub fn body_velocity(
        &self,
        world: &World,
        body: usize,
        point_in_body: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let rb = &world.bodies[self.bodies[body]];
        let pose = pose_to_na(rb.position());
        let point = pose * Point3::from(*point_in_body);
        let com = to_na(rb.center_of_mass());
        let angular = to_na(rb.angvel());
        (to_na(rb.linvel()) + angular.cross(&(point.coords - com)), angular)
    }

    /// Places the robot and zeroes its velocities.
    pub fn set_configuration(&self, world: &mut World, world_from_base: &Isometry3<f64>, q: &[f64]) {
        world.bodies[self.bodies[0]].set_position(pose_to_glam(world_from_base), true);
        let link_ids = self.link_ids.clone();
        let (mb, bodies) = self.multibody_mut(world);
        mb.forward_kinematics(bodies, true);
        let mut displacement = vec![0.0; mb.ndofs()];
        for (j, target) in q.iter().enumerate() {
            let link = mb.link(link_ids[j + 1]).expect("joint link");
            displacement[link.assembly_id()] = *target as Real - link.joint().coords()[3];
        }
        mb.apply_displacements(&displacement);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(bodies, true);
        mb.update_rigid_bodies(bodies, true);
        for h in &self.bodies {
            let rb = &mut bodies[*h];
            rb.set_linvel(Vector::ZERO, true);
            rb.set_angvel(Vector::ZERO, true);
        }
    }

    /// After the root rigid body's velocity was changed, carry it into the multibody's
    /// generalized velocity (the multibody integrates from that).
    pub fn sync_root_velocity(&self, world: &mut World) {
        let rb = &world.bodies[self.bodies[0]];
        if !rb.is_dynamic() {
            return;
        }
        let (linvel, angvel) = (rb.linvel(), rb.angvel());
        let (mb, _) = self.multibody_mut(world);
        let mut v = mb.generalized_velocity_mut();
        for k in 0..3 {
            v[k] = linvel[k];
            v[3 + k] = angvel[k];
        }
    }

    pub fn clear_forces(&self, world: &mut World) {
        for h in &self.bodies {
            let rb = &mut world.bodies[*h];
            rb.reset_forces(false);
            rb.reset_torques(false);
        }
    }

    /// Each joint's torque as an equal and opposite pair of body torques about its world axis.
    pub fn apply_joint_torques(&self, world: &mut World, model: &RobotModel, tau: &[f64]) {
        for (j, joint) in model.joints.iter().enumerate() {
            let child = model.joint_body(j);
            let parent = model.bodies[child].parent.expect("joint child has a parent");
            let axis = world.bodies[self.bodies[child]].position().rotation * to_glam(&joint.axis);
            let torque = axis * tau[j] as Real;
            world.bodies[self.bodies[child]].add_torque(torque, false);
            world.bodies[self.bodies[parent]].add_torque(-torque, false);
        }
    }

    /// A world-frame force at a point fixed to `body` (given by its placement in the body).
    pub fn apply_force_at(&self, world: &mut World, body: usize, point: &Isometry3<f64>, force: &Vector3<f64>) {
        let rb = &mut world.bodies[self.bodies[body]];
        let at = pose_to_na(rb.position()) * Point3::from(point.translation.vector);
        rb.add_force_at_point(to_glam(force), to_glam(&at.coords), false);
    }

    /// Ground reaction force on each foot, world frame, N (contact impulses of the last step / dt).
    pub fn foot_forces(&self, world: &World, dt_s: f64) -> [Vector3<f64>; 2] {
        let mut out = [Vector3::zeros(); 2];
        for (foot, colliders) in self.foot_colliders.iter().enumerate() {
            for c in colliders {
                if let Some(pair) = world.narrow_phase.contact_pair(self.ground, *c) {
                    // The impulse pushes the pair apart along each manifold's normal, which
                    // points from collider1 to collider2: flip it when the foot is collider1.
                    let sign = if pair.collider1 == *c { -1.0 } else { 1.0 };
                    out[foot] += to_na(pair.total_impulse()) * (sign / dt_s);
                }
            }
        }
        out
    }

    /// Each foot's centre of pressure: its contact points weighted by their normal impulses of
    /// the last step, world frame (none for a foot off the ground).
    pub fn foot_cops(&self, world: &World) -> [Option<Vector3<f64>>; 2] {
        let mut out = [None; 2];
        for (foot, colliders) in self.foot_colliders.iter().enumerate() {
            let (mut weighted, mut total) = (Vector3::zeros(), 0.0);
            for c in colliders {
                let Some(pair) = world.narrow_phase.contact_pair(self.ground, *c) else { continue };
                // The points are kept in the first collider's frame, whichever of the two it is.
                let pose = pose_to_na(world.colliders[pair.collider1].position());
                for manifold in pair.solver_manifolds() {
                    for point in &manifold.points {
                        let impulse = point.data.impulse.max(0.0);
                        weighted += (pose * Point3::from(to_na(point.local_p1))).coords * impulse;
                        total += impulse;
                    }
                }
            }
            if total > 1e-9 {
                out[foot] = Some(weighted / total);
            }
        }
        out
    }

    /// True when a robot collider other than the feet's touches the ground.
    pub fn non_foot_ground_contact(&self, world: &World) -> bool {
        self.other_colliders
            .iter()
            .any(|c| world.narrow_phase.contact_pair(self.ground, *c).is_some_and(|pair| pair.has_any_active_contact()))
    }
}
