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

/// A multibody of the world: a subtree of the model in reduced coordinates.
#[derive(Clone, Debug)]
struct Part {
    /// The model body at its root (the pelvis, or the child of a joint cut out of the tree).
    root_body: usize,
    multibody: MultibodyIndex,
}

/// How a model joint lives in the world.
#[derive(Clone, Debug)]
enum JointSlot {
    /// A degree of freedom of a multibody: its part and its link there.
    Reduced { part: usize, link: usize },
    /// An impulse joint between two parts, held by the constraint solver; `frame1`/`frame2` are
    /// the joint frames in the parent's and the child's body frames (the angle is about their x).
    Constraint { handle: ImpulseJointHandle, frame1: Isometry3<f64>, frame2: Isometry3<f64> },
}

/// Where the model's bodies and joints live in the world.
#[derive(Clone, Debug)]
pub struct Links {
    /// Rigid body of each model body.
    pub bodies: Vec<RigidBodyHandle>,
    /// The multibodies, the pelvis's first.
    parts: Vec<Part>,
    /// Each model joint's place (model joint order).
    joints: Vec<JointSlot>,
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
    let torso_body = model.body_index(super::TORSO_BODY).unwrap_or(0);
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
            match super::FOOT_BODIES.iter().position(|f| *f == body.name) {
                Some(foot) => foot_colliders[foot].push(c),
                None => other_colliders.push(c),
            }
        }
        bodies.push(handle);
    }
    // A joint cut out of the tree becomes an impulse joint; its child roots a multibody of its own.
    let cut: Vec<bool> =
        (0..model.joints.len()).map(|j| config.split_at_waist && model.joint_body(j) == torso_body).collect();
    let mut constraint_frames = Vec::new();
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
        if cut[j] {
            let handle = world.impulse_joints.insert(bodies[parent], bodies[child], builder.build(), true);
            constraint_frames.push((j, handle, frame1, align));
        } else {
            world
                .multibody_joints
                .insert(bodies[parent], bodies[child], builder.build(), true)
                .expect("the model is a tree");
        }
    }
    // The parts exist only once every joint is in (inserting joints merges multibodies).
    let root_bodies: Vec<usize> =
        std::iter::once(0).chain((0..model.joints.len()).filter(|&j| cut[j]).map(|j| model.joint_body(j))).collect();
    let parts: Vec<Part> = root_bodies
        .iter()
        .map(|&root_body| Part {
            root_body,
            multibody: world
                .multibody_joints
                .rigid_body_link(bodies[root_body])
                .expect("a root in a multibody")
                .multibody,
        })
        .collect();
    let mut joints: Vec<JointSlot> = (0..model.joints.len())
        .map(|j| {
            let link =
                *world.multibody_joints.rigid_body_link(bodies[model.joint_body(j)]).expect("a body in a multibody");
            let part = parts.iter().position(|p| p.multibody == link.multibody).expect("a known part");
            JointSlot::Reduced { part, link: link.id }
        })
        .collect();
    for (j, handle, frame1, frame2) in constraint_frames {
        joints[j] = JointSlot::Constraint { handle, frame1, frame2 };
    }
    let links = Links {
        torso_body,
        bodies,
        parts,
        joints,
        ground,
        foot_colliders,
        other_colliders,
        q: vec![0.0; model.nq()],
        dq: vec![0.0; model.nq()],
    };
    for p in 0..links.parts.len() {
        let (mb, bodies) = links.part_mut(&mut world, p);
        // Settle the root's degrees of freedom (free or fixed) before sizing per-DoF vectors.
        mb.forward_kinematics(bodies, true);
        mb.damping_mut().fill(0.0);
    }
    links.set_armature(&mut world, &config.joint_model.armatures_kgm2());
    (world, links)
}

impl Links {
    fn part_mut<'w>(&self, world: &'w mut World, part: usize) -> (&'w mut Multibody, &'w mut RigidBodySet) {
        let mb = world.multibody_joints.get_multibody_mut(self.parts[part].multibody).expect("a part's multibody");
        (mb, &mut world.bodies)
    }

    /// Each joint's rotor inertia (motor order, kg m^2) on its degree of freedom of the
    /// multibody (a joint held by a constraint, the split waist, has none).
    pub fn set_armature(&self, world: &mut World, armature_kgm2: &[f64]) {
        for p in 0..self.parts.len() {
            let (mb, _) = self.part_mut(world, p);
            let dofs: Vec<(usize, f64)> = self
                .joints
                .iter()
                .zip(armature_kgm2)
                .filter_map(|(slot, armature)| match slot {
                    JointSlot::Reduced { part, link } if *part == p => {
                        Some((mb.link(*link).expect("joint link").assembly_id(), *armature))
                    }
                    _ => None,
                })
                .collect();
            let armature = mb.armature_mut();
            armature.fill(0.0);
            for (d, value) in dofs {
                armature[d] = value as Real;
            }
        }
    }

    /// rapier builds a constraint (and a solve against the multibody's mass matrix) for every
    /// limited joint every step, active or not: that was a tenth of the step. Arm a joint's limit
    /// only while the joint is within `margin_rad` of it, which is all the solver needs to stop
    /// it. "Near" looks two steps ahead at the joint's current speed, as `joint_state` last read.
    pub fn arm_limits_near(&self, world: &mut World, margin_rad: f64, dt_s: f64, (lower, upper): (&[f64], &[f64])) {
        let (q, dq) = (&self.q, &self.dq);
        for (j, slot) in self.joints.iter().enumerate() {
            if !(lower[j].is_finite() && upper[j].is_finite()) {
                continue;
            }
            let reach = margin_rad + 2.0 * dt_s * dq[j].abs();
            let near = q[j] < lower[j] + reach || q[j] > upper[j] - reach;
            let data = match slot {
                JointSlot::Reduced { part, link } => {
                    let (mb, _) = self.part_mut(world, *part);
                    &mut mb.link_mut(*link).expect("joint link").joint.data
                }
                JointSlot::Constraint { handle, .. } => {
                    // `get_mut` marks the joint modified (rapier then rebuilds its bookkeeping):
                    // only when the limit really changes.
                    let armed = world.impulse_joints.get(*handle).expect("a cut joint").data.limit_axes;
                    if armed.contains(JointAxesMask::ANG_X) == near {
                        continue;
                    }
                    &mut world.impulse_joints.get_mut(*handle, false).expect("a cut joint").data
                }
            };
            if data.limit_axes.contains(JointAxesMask::ANG_X) != near {
                data.limit_axes.set(JointAxesMask::ANG_X, near);
            }
        }
    }

    /// Joint angles and rates, model order.
    pub fn joint_state(&mut self, world: &World, model: &RobotModel) -> (&[f64], &[f64]) {
        for (j, slot) in self.joints.iter().enumerate() {
            (self.q[j], self.dq[j]) = match slot {
                JointSlot::Reduced { part, link } => {
                    let mb = world.multibody_joints.get_multibody(self.parts[*part].multibody).expect("a part");
                    let link = mb.link(*link).expect("joint link");
                    // A revolute joint's coordinate is the angle about its frame's x axis (index 3).
                    (link.joint().coords()[3] as f64, mb.generalized_velocity()[link.assembly_id()] as f64)
                }
                JointSlot::Constraint { frame1, frame2, .. } => {
                    let child = model.joint_body(j);
                    let parent = model.bodies[child].parent.expect("joint child has a parent");
                    let (parent_rb, child_rb) = (&world.bodies[self.bodies[parent]], &world.bodies[self.bodies[child]]);
                    let in_parent = pose_to_na(parent_rb.position()).rotation * frame1.rotation;
                    let in_child = pose_to_na(child_rb.position()).rotation * frame2.rotation;
                    // The child's joint frame turned about the parent's joint frame's x: the
                    // angle of that turn (what the solver leaves off-axis is its error).
                    let turn = in_parent.inverse() * in_child;
                    let (x, w) = if turn.w < 0.0 { (-turn.i, -turn.w) } else { (turn.i, turn.w) };
                    let axis = pose_to_na(child_rb.position()).rotation * model.joints[j].axis.into_inner();
                    (2.0 * x.atan2(w), to_na(child_rb.angvel() - parent_rb.angvel()).dot(&axis))
                }
            };
        }
        (&self.q, &self.dq)
    }

    /// How far the cut joints are from what they should be: the largest distance between the
    /// two joint frames' origins (m) and the largest turn about any axis but the joint's (rad).
    pub fn constraint_error(&self, world: &World) -> (f64, f64) {
        let mut worst: (f64, f64) = (0.0, 0.0);
        for slot in &self.joints {
            let JointSlot::Constraint { handle, frame1, frame2 } = slot else { continue };
            let joint = world.impulse_joints.get(*handle).expect("a cut joint");
            let in_parent = pose_to_na(world.bodies[joint.body1()].position()) * frame1;
            let in_child = pose_to_na(world.bodies[joint.body2()].position()) * frame2;
            let offset = (in_child.translation.vector - in_parent.translation.vector).norm();
            let turn = (in_parent.rotation.inverse() * in_child.rotation).scaled_axis();
            worst = (worst.0.max(offset), worst.1.max(turn.yz().norm()));
        }
        worst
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
    pub fn set_configuration(
        &self,
        world: &mut World,
        model: &RobotModel,
        world_from_base: &Isometry3<f64>,
        q: &[f64],
    ) {
        // Each part's root goes where the whole tree's kinematics puts it; its own joints follow.
        let mut data = Data::new(model);
        dynamics::forward_kinematics(model, &mut data, world_from_base, q);
        for p in 0..self.parts.len() {
            let root = self.parts[p].root_body;
            world.bodies[self.bodies[root]].set_position(pose_to_glam(&data.world_from_body[root]), true);
            let (mb, bodies) = self.part_mut(world, p);
            mb.forward_kinematics(bodies, true);
            let mut displacement = vec![0.0; mb.ndofs()];
            for (j, slot) in self.joints.iter().enumerate() {
                if let JointSlot::Reduced { part, link } = slot
                    && *part == p
                {
                    let link = mb.link(*link).expect("joint link");
                    displacement[link.assembly_id()] = q[j] as Real - link.joint().coords()[3];
                }
            }
            mb.apply_displacements(&displacement);
            mb.generalized_velocity_mut().fill(0.0);
            mb.forward_kinematics(bodies, true);
            mb.update_rigid_bodies(bodies, true);
        }
        for h in &self.bodies {
            let rb = &mut world.bodies[*h];
            rb.set_linvel(Vector::ZERO, true);
            rb.set_angvel(Vector::ZERO, true);
        }
    }

    /// Adds `delta` to the linear velocity of the whole robot (every part's root; the joint rates
    /// are relative and stay), as a push.
    pub fn add_linear_velocity(&self, world: &mut World, delta: &Vector3<f64>) {
        for p in 0..self.parts.len() {
            let rb = &mut world.bodies[self.bodies[self.parts[p].root_body]];
            if !rb.is_dynamic() {
                continue;
            }
            let linvel = rb.linvel() + to_glam(delta);
            rb.set_linvel(linvel, true);
            // The multibody integrates from its generalized velocity: carry the push there.
            let angvel = rb.angvel();
            let (mb, _) = self.part_mut(world, p);
            let mut v = mb.generalized_velocity_mut();
            for k in 0..3 {
                v[k] = linvel[k];
                v[3 + k] = angvel[k];
            }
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
