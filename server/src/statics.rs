//! Standing statics of the H12 under hand forces: where the centre of mass must go so that gravity
//! plus the two hand forces put the centre of pressure where it is wanted, the leg angles that put
//! the pelvis there at a commanded height with the feet flat where they stand, and the joint torques
//! that hold that posture still. The force-aware controller follows it every tick; the feasibility
//! check asks it whether a protocol trial can be stood at all.
//!
//! Frame: the *stance frame*, on the ground midway between the two sole centres, x along the
//! robot's heading, z up. The pelvis is kept upright (level, at the heading), so moving it moves
//! the whole upper body with it.
//!
//! The centre of pressure p on the ground (z = 0) of gravity m g at the centre of mass c and the
//! forces F_i at the hand points h_i satisfies `(p × W)_xy = M_xy` with `W = m g + Σ F_i` and
//! `M = c × m g + Σ h_i × F_i`. With the pelvis at (s_x, s_y, height) and c, h_i rigidly offset from
//! it, that is linear in s, so the shift that puts p at a target has a closed form (iterated
//! because the legs' own mass moves with the leg angles).

use nalgebra::{DMatrix, Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};

use crate::dynamics::{self, ChainData, Data, KinematicChain};
use crate::ik::{self, HandTarget, IkConfig};
use crate::model::{JointTables, ModelError, RobotModel, STANDARD_GRAVITY_MPS2};

/// The sole outline of each foot in its ankle-roll frame (SPEC 1: x -0.08 to +0.17 m, y ±0.038 m,
/// 0.045 m below the joint, with the outline cylinders' 5 mm radius).
pub const SOLE_X_M: [f64; 2] = [-0.085, 0.175];
/// Half the sole's width across the foot (y), with the outline's radius, m.
pub const SOLE_HALF_WIDTH_M: f64 = 0.043;
/// How far the sole lies below the ankle-roll joint, m.
pub const SOLE_DEPTH_M: f64 = 0.045;

/// What the statics is asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct StanceRequest<'a> {
    /// Upper-body angles q_ub (15, the tables' order), rad.
    pub upper_body_rad: &'a [f64],
    /// Forces on the left and right hand points, stance frame, N.
    pub hand_forces_n: [Vector3<f64>; 2],
    /// Pelvis height above the ground, m.
    pub pelvis_height_m: f64,
    /// Forward pitch of the pelvis (and with it the torso), rad: a deep squat with the feet flat
    /// needs the torso to lean forward, as people do, or the ankles run out of range.
    pub pelvis_pitch_rad: f64,
    /// Where the centre of pressure should be, stance frame (x, y), m.
    pub cop_target_m: Vector2<f64>,
    /// Largest pelvis shift from the stance frame's origin, per axis, m.
    pub max_shift_m: Vector2<f64>,
}

/// A solved stance.
#[derive(Clone, Debug, PartialEq)]
pub struct Stance {
    /// Every joint's angle (legs from IK, upper body as asked), model order, rad.
    pub q_rad: Vec<f64>,
    /// Pelvis position in the stance frame, m.
    pub pelvis_m: Vector3<f64>,
    /// The centre of mass in the stance frame, m.
    pub com_m: Vector3<f64>,
    /// Where the centre of pressure lands (it misses the target when the shift was clamped), m.
    pub cop_m: Vector2<f64>,
    /// Signed distance of the centre of pressure inside the support polygon (negative: outside), m.
    pub cop_margin_m: f64,
    /// Ground force on each foot, stance frame, N.
    pub foot_forces_n: [Vector3<f64>; 2],
    /// The joint torques that hold the stance still under gravity, the hand forces and the ground's
    /// reaction, model order, N m.
    pub tau_nm: Vec<f64>,
    /// Worst leg-IK residual (position, m, plus orientation, rad, weighted 0.1 m/rad).
    pub leg_ik_error: f64,
    /// Whether the pelvis shift hit `max_shift_m`.
    pub shift_clamped: bool,
}

impl Stance {
    /// The largest |tau| / effort limit over the joints.
    pub fn worst_torque_ratio(&self, model: &RobotModel) -> f64 {
        self.tau_nm.iter().zip(&model.joints).map(|(t, j)| t.abs() / j.limits.effort_nm).fold(0.0, f64::max)
    }
}

/// The robot as it stands (see [`StanceModel::measure`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasuredStance {
    /// The ankle-roll frames, flat, in the stance frame.
    pub feet: [Isometry3<f64>; 2],
    /// The centre of mass in the stance frame, m.
    pub com_m: Vector3<f64>,
    /// The pelvis origin's height above the soles, m.
    pub pelvis_height_m: f64,
    /// The stance frame in the frame `world_from_pelvis` was given in.
    pub world_from_stance: Isometry3<f64>,
}

/// One leg: the chain pelvis -> ankle-roll link and its workspace.
#[derive(Clone, Debug)]
struct Leg {
    chain: KinematicChain,
    data: ChainData,
    q: Vec<f64>,
}

/// The statics model and its workspaces (nothing allocates per solve but the returned vectors).
#[derive(Clone, Debug)]
pub struct StanceModel {
    model: RobotModel,
    upper_body: Vec<usize>,
    data: Data,
    legs: [Leg; 2],
    feet: [usize; 2],
    hand_frames: [usize; 2],
    mass_kg: f64,
    jacobian: DMatrix<f64>,
    ik: IkConfig,
}

impl StanceModel {
    /// The statics of `model` with the upper-body order and hand frames of `tables`; the legs' IK
    /// starts from the default pose.
    pub fn new(model: &RobotModel, tables: &JointTables) -> Result<StanceModel, ModelError> {
        let leg = |foot: &str| -> Result<Leg, ModelError> {
            let chain = KinematicChain::new(model, &model.bodies[0].name, foot)?;
            Ok(Leg { data: chain.data(), q: vec![0.0; chain.len()], chain })
        };
        let body = |name: &str| model.body_index(name).ok_or_else(|| ModelError::MissingFrame(name.to_string()));
        let frame = |name: &str| model.frame_index(name).ok_or_else(|| ModelError::MissingFrame(name.to_string()));
        let mut stance = StanceModel {
            upper_body: tables.groups.upper_body.clone(),
            data: Data::new(model),
            legs: [leg("left_ankle_roll_link")?, leg("right_ankle_roll_link")?],
            feet: [body("left_ankle_roll_link")?, body("right_ankle_roll_link")?],
            hand_frames: [frame(&tables.frames.left_hand)?, frame(&tables.frames.right_hand)?],
            mass_kg: model.total_mass_kg(),
            jacobian: DMatrix::zeros(3, model.nv()),
            ik: IkConfig { max_iterations: 50, orientation_weight_m: 0.3, ..Default::default() },
            model: model.clone(),
        };
        let q0 = tables.default_pose();
        for leg in &mut stance.legs {
            leg.chain.gather(&q0, &mut leg.q);
        }
        Ok(stance)
    }

    /// The statics of the built-in H12 model and tables.
    pub fn h12() -> StanceModel {
        StanceModel::new(crate::model::urdf::h12(), JointTables::h12()).expect("the H12 model and tables agree")
    }

    /// The robot model it solves on.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// The robot's total mass, kg.
    pub fn mass_kg(&self) -> f64 {
        self.mass_kg
    }

    /// Warm-starts the leg IK from these joint angles (model order).
    pub fn seed_legs(&mut self, q: &[f64]) {
        for leg in &mut self.legs {
            leg.chain.gather(q, &mut leg.q);
        }
    }

    /// The default stance: both ankle-roll frames where the default pose puts them, in the stance
    /// frame, and the default pose's pelvis height.
    pub fn default_feet(&mut self, tables: &JointTables) -> ([Isometry3<f64>; 2], f64) {
        let q0 = tables.default_pose();
        let base = crate::sim::standing_base(&self.model, &q0, 0.0);
        let measured = self.measure(&base, &q0);
        (measured.feet, measured.pelvis_height_m)
    }

    /// The robot as it stands, for joint angles `q` with the pelvis at `world_from_pelvis` (its
    /// tilt from the IMU; any heading and position): the feet (assumed flat on the ground) and
    /// the centre of mass in the stance frame, which takes the pelvis's heading, and the pelvis
    /// height above the soles.
    pub fn measure(&mut self, world_from_pelvis: &Isometry3<f64>, q: &[f64]) -> MeasuredStance {
        dynamics::forward_kinematics(&self.model, &mut self.data, world_from_pelvis, q);
        let sole = Point3::new(0.5 * (SOLE_X_M[0] + SOLE_X_M[1]), 0.0, -SOLE_DEPTH_M);
        let centres = self.feet.map(|b| self.data.world_from_body[b] * sole);
        let mid = (centres[0].coords + centres[1].coords) / 2.0;
        let ground = mid.z.min(centres[0].z).min(centres[1].z);
        // The stance frame's heading is the feet's mean heading (not the pelvis's): the pelvis is
        // then steered to face the feet, and no yaw error can accumulate between them.
        let yaws = self.feet.map(|b| self.data.world_from_body[b].rotation.euler_angles().2);
        let heading = yaws[0] + wrap_angle(yaws[1] - yaws[0]) / 2.0;
        let world_from_stance = Isometry3::from_parts(
            Translation3::new(mid.x, mid.y, ground),
            UnitQuaternion::from_euler_angles(0.0, 0.0, heading),
        );
        let stance_from_world = world_from_stance.inverse();
        let feet = self.feet.map(|b| {
            let pose = stance_from_world * self.data.world_from_body[b];
            // Flat: keep only the foot's heading.
            let (_, _, foot_yaw) = pose.rotation.euler_angles();
            Isometry3::from_parts(pose.translation, UnitQuaternion::from_euler_angles(0.0, 0.0, foot_yaw))
        });
        let (_, com) = dynamics::center_of_mass(&self.model, &self.data);
        MeasuredStance {
            feet,
            com_m: (stance_from_world * Point3::from(com)).coords,
            pelvis_height_m: (stance_from_world * world_from_pelvis).translation.vector.z,
            world_from_stance,
        }
    }

    /// The stance for `request` with the feet at `feet` (ankle-roll frames, stance frame).
    pub fn solve(&mut self, request: &StanceRequest, feet: &[Isometry3<f64>; 2]) -> Stance {
        let g = STANDARD_GRAVITY_MPS2;
        let m = self.mass_kg;
        let forces = request.hand_forces_n;
        let mut q = vec![0.0; self.model.nq()];
        for (&j, &v) in self.upper_body.iter().zip(request.upper_body_rad) {
            q[j] = v;
        }
        let mut shift = Vector2::zeros();
        let mut clamped = false;
        let lean = UnitQuaternion::from_euler_angles(0.0, request.pelvis_pitch_rad, 0.0);
        let place = |shift: &Vector2<f64>| {
            Isometry3::from_parts(Translation3::new(shift.x, shift.y, request.pelvis_height_m), lean)
        };
        let mut pelvis;
        // Three passes: the legs' mass moves with the leg angles, which follow the shift.
        for _ in 0..3 {
            pelvis = place(&shift);
            self.place_legs(&pelvis, feet, &mut q);
            dynamics::forward_kinematics(&self.model, &mut self.data, &pelvis, &q);
            let (_, com) = dynamics::center_of_mass(&self.model, &self.data);
            let p = pelvis.translation.vector;
            let c_rel = com - p;
            let hands =
                self.hand_frames.map(|f| dynamics::frame_placement(&self.model, &self.data, f).translation.vector);
            let (mut num_x, mut num_y, mut fz) = (0.0, 0.0, 0.0);
            for (h, f) in hands.iter().zip(&forces) {
                let r = h - p;
                num_x += -h.z * f.x + r.x * f.z;
                num_y += r.y * f.z - h.z * f.y;
                fz += f.z;
            }
            let weight = m * g - fz;
            // The centre of pressure moves with the whole shifted body: put it at the target.
            let wanted = Vector2::new(
                (-m * g * c_rel.x + num_x) / weight + request.cop_target_m.x,
                (-m * g * c_rel.y + num_y) / weight + request.cop_target_m.y,
            );
            let limit = request.max_shift_m;
            let bounded = Vector2::new(wanted.x.clamp(-limit.x, limit.x), wanted.y.clamp(-limit.y, limit.y));
            clamped = bounded != wanted;
            shift = bounded;
        }
        // The final posture (the last pass solved the legs for the previous shift).
        pelvis = place(&shift);
        let ik_error = self.place_legs(&pelvis, feet, &mut q);
        self.hold(q, &pelvis, &forces, feet, ik_error, clamped)
    }

    /// Solves each leg's IK (warm-started from its last solution) for the feet at `feet` with the
    /// pelvis at `pelvis`, writes the leg angles into `q`, and returns the worse leg's residual
    /// (position plus weighted orientation).
    fn place_legs(&mut self, pelvis: &Isometry3<f64>, feet: &[Isometry3<f64>; 2], q: &mut [f64]) -> f64 {
        let mut worst = 0.0f64;
        for (leg, foot) in self.legs.iter_mut().zip(feet) {
            let target = pelvis.inverse() * foot;
            let goal = HandTarget {
                position_m: target.translation.vector,
                orientation: Some(target.rotation.to_rotation_matrix()),
            };
            let result = ik::solve(&leg.chain, &mut leg.data, &leg.q, &goal, &self.ik);
            worst = worst.max(result.position_error_m + self.ik.orientation_weight_m * result.orientation_error_rad);
            leg.q.copy_from_slice(&result.q);
            for (&j, &v) in leg.chain.joints.iter().zip(&leg.q) {
                q[j] = v;
            }
        }
        worst
    }

    /// Centre of pressure, ground forces and holding torques of the posture `q` at `pelvis`.
    fn hold(
        &mut self,
        q: Vec<f64>,
        pelvis: &Isometry3<f64>,
        forces: &[Vector3<f64>; 2],
        feet: &[Isometry3<f64>; 2],
        leg_ik_error: f64,
        shift_clamped: bool,
    ) -> Stance {
        let gravity = Vector3::new(0.0, 0.0, -STANDARD_GRAVITY_MPS2);
        let m = self.mass_kg;
        let tau_g = dynamics::gravity_torques(&self.model, &mut self.data, pelvis, &q, &gravity).clone();
        let (_, com) = dynamics::center_of_mass(&self.model, &self.data);
        let hands = self.hand_frames.map(|f| dynamics::frame_placement(&self.model, &self.data, f).translation.vector);
        let applied = m * gravity + forces[0] + forces[1];
        let cop = center_of_pressure(m, &com, &hands, forces);
        // The ground's reaction, split between the feet by the lever of the centre of pressure
        // across them; each foot's force acts at its own centreline, at the pressure's x.
        let reaction = -applied;
        let centre =
            |f: &Isometry3<f64>| (f * Point3::new(0.5 * (SOLE_X_M[0] + SOLE_X_M[1]), 0.0, -SOLE_DEPTH_M)).coords;
        let centres = feet.map(|f| centre(&f));
        let across = centres[0] - centres[1];
        let share_left = if across.xy().norm_squared() > 1e-12 {
            ((Vector3::new(cop.x, cop.y, 0.0) - centres[1]).xy().dot(&across.xy()) / across.xy().norm_squared())
                .clamp(0.0, 1.0)
        } else {
            0.5
        };
        let foot_forces = [reaction * share_left, reaction * (1.0 - share_left)];
        let mut tau: Vec<f64> = (0..self.model.nq()).map(|j| tau_g[6 + j]).collect();
        let contacts: [(usize, Vector3<f64>, Vector3<f64>); 4] = [
            (self.feet[0], Vector3::new(cop.x, centres[0].y, 0.0), foot_forces[0]),
            (self.feet[1], Vector3::new(cop.x, centres[1].y, 0.0), foot_forces[1]),
            (self.model.frames[self.hand_frames[0]].body, hands[0], forces[0]),
            (self.model.frames[self.hand_frames[1]].body, hands[1], forces[1]),
        ];
        for (body, point, force) in contacts {
            if !point.iter().all(|v| v.is_finite()) {
                continue;
            }
            dynamics::point_jacobian(&self.model, &self.data, body, &point, &mut self.jacobian, None);
            for (j, t) in tau.iter_mut().enumerate() {
                *t -= self.jacobian.column(6 + j).dot(&force);
            }
        }
        Stance {
            cop_margin_m: support_margin(feet, &cop),
            q_rad: q,
            pelvis_m: pelvis.translation.vector,
            com_m: com,
            cop_m: cop,
            foot_forces_n: foot_forces,
            tau_nm: tau,
            leg_ik_error,
            shift_clamped,
        }
    }
}

/// The centre of pressure on the ground (z = 0) that holds a body of mass `mass_kg` with its
/// centre of mass at `com_m` still under gravity and `forces_n` at `hands_m` (infinite when the
/// forces lift it): `p x W = M` on the ground plane, `p_y W_z = M_x`, `-p_x W_z = M_y`.
pub fn center_of_pressure(
    mass_kg: f64,
    com_m: &Vector3<f64>,
    hands_m: &[Vector3<f64>; 2],
    forces_n: &[Vector3<f64>; 2],
) -> Vector2<f64> {
    let weight = Vector3::new(0.0, 0.0, -mass_kg * STANDARD_GRAVITY_MPS2);
    let applied = weight + forces_n[0] + forces_n[1];
    let moment = com_m.cross(&weight) + hands_m[0].cross(&forces_n[0]) + hands_m[1].cross(&forces_n[1]);
    if applied.z < -1e-9 {
        Vector2::new(-moment.y / applied.z, moment.x / applied.z)
    } else {
        Vector2::new(f64::INFINITY, f64::INFINITY)
    }
}

/// The box, in the stance frame, that the two soles' corners span, shrunk by `margin_m` on every
/// side: (lower corner, upper corner).
pub fn support_box(feet: &[Isometry3<f64>; 2], margin_m: f64) -> (Vector2<f64>, Vector2<f64>) {
    let mut lo = Vector2::repeat(f64::INFINITY);
    let mut hi = Vector2::repeat(f64::NEG_INFINITY);
    for f in feet {
        for x in SOLE_X_M {
            for side in [-1.0, 1.0] {
                let c = (f * Point3::new(x, side * SOLE_HALF_WIDTH_M, 0.0)).coords.xy();
                lo = lo.inf(&c);
                hi = hi.sup(&c);
            }
        }
    }
    (lo.add_scalar(margin_m), hi.add_scalar(-margin_m))
}

/// `angle` wrapped to (-pi, pi].
fn wrap_angle(angle: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    angle - two_pi * ((angle + std::f64::consts::PI) / two_pi).floor()
}

/// Signed distance of `point` inside the convex hull of the two soles (negative: outside), m.
pub fn support_margin(feet: &[Isometry3<f64>; 2], point: &Vector2<f64>) -> f64 {
    let corners: Vec<Vector2<f64>> = feet.iter().flat_map(|f| sole_corners(f, 0.0)).collect();
    support_margin_of(&convex_hull(&corners), point)
}

/// Signed distance of `point` inside a counter-clockwise convex polygon (negative: outside), m.
pub fn support_margin_of(hull: &[Vector2<f64>], point: &Vector2<f64>) -> f64 {
    let mut margin = f64::INFINITY;
    for k in 0..hull.len() {
        let (a, b) = (hull[k], hull[(k + 1) % hull.len()]);
        let edge = b - a;
        // Counter-clockwise hull: the inside is to the left of each edge.
        let inward = Vector2::new(-edge.y, edge.x).normalize();
        margin = margin.min((point - a).dot(&inward));
    }
    margin
}

/// The support polygon: the convex hull of the soles in contact (the ankle-roll links' poses;
/// both when `in_contact` says so), counter-clockwise, on the ground; empty with no foot down.
pub fn support_polygon(feet: &[Isometry3<f64>; 2], in_contact: [bool; 2]) -> Vec<Vector2<f64>> {
    let corners: Vec<Vector2<f64>> = feet
        .iter()
        .zip(in_contact)
        .filter(|(_, down)| *down)
        .flat_map(|(f, _)| sole_corners(f, SOLE_DEPTH_M))
        .collect();
    if corners.is_empty() { corners } else { convex_hull(&corners) }
}

/// A sole's four corners on the ground plane, from its ankle-roll link's pose, `depth_m` below it.
fn sole_corners(foot: &Isometry3<f64>, depth_m: f64) -> [Vector2<f64>; 4] {
    [(0, -1.0), (0, 1.0), (1, -1.0), (1, 1.0)]
        .map(|(x, side)| (foot * Point3::new(SOLE_X_M[x], side * SOLE_HALF_WIDTH_M, -depth_m)).coords.xy())
}

/// The convex hull of a few points, counter-clockwise (Andrew's monotone chain).
fn convex_hull(points: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
    let mut p: Vec<Vector2<f64>> = points.to_vec();
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let cross = |o: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>| (a - o).perp(&(b - o));
    let mut hull: Vec<Vector2<f64>> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Vector2<f64>>> =
            if pass == 0 { Box::new(p.iter()) } else { Box::new(p.iter().rev()) };
        for point in iter {
            while hull.len() >= start + 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], point) <= 0.0 {
                hull.pop();
            }
            hull.push(*point);
        }
        hull.pop();
    }
    hull
}
