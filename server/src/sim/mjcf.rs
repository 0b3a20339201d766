//! The project's robot model written as MuJoCo's MJCF, so that the second engine simulates the
//! same robot as rapier: the same bodies and full inertias (about each centre of mass, in body
//! axes), hinge axes and limits, the joint model's armature, the URDF's collision primitives
//! (the four thin cylinders under each sole among them), contacts between the robot and the
//! ground only, the paper's 5 ms step. Joint damping and friction are not written: the shared
//! motor law ([`crate::sim::actuation`]) applies them between motor and link on both engines, so a
//! joint model means the same thing on each. Meshes are never collision geometry (as in rapier).

use std::fmt::Write;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use super::SimConfig;
use crate::model::{Geometry, RobotModel};

/// Collision bits: the robot's geoms touch the ground's and never each other's.
const ROBOT_CONTYPE: u32 = 1;
const GROUND_CONTYPE: u32 = 2;
/// The name of the ground plane's geom and of the floating base's joint.
pub const GROUND_GEOM: &str = "ground";
/// The name of the pelvis's free joint (absent when the pelvis hangs fixed).
pub const FREE_JOINT: &str = "floating_base";

fn vec3(v: &Vector3<f64>) -> String {
    format!("{} {} {}", v.x, v.y, v.z)
}

/// MuJoCo's quaternion order: w x y z.
fn quat(q: &UnitQuaternion<f64>) -> String {
    format!("{} {} {} {}", q.w, q.i, q.j, q.k)
}

fn pose_attributes(pose: &Isometry3<f64>) -> String {
    format!(r#"pos="{}" quat="{}""#, vec3(&pose.translation.vector), quat(&pose.rotation))
}

/// The MJCF of `model` under `config` (its joint model's armature, the ground's friction,
/// a fixed or floating pelvis at `base`).
pub fn write(model: &RobotModel, config: &SimConfig, base: &Isometry3<f64>) -> String {
    let mut xml = String::new();
    let g = crate::model::STANDARD_GRAVITY_MPS2;
    let _ = writeln!(xml, r#"<mujoco model="{}">"#, model.name);
    let _ = writeln!(xml, r#"  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>"#);
    let _ = writeln!(xml, r#"  <option timestep="{}" gravity="0 0 {}" integrator="Euler"/>"#, config.physics_dt_s, -g);
    let _ = writeln!(xml, "  <worldbody>");
    let _ = writeln!(
        xml,
        r#"    <geom name="{GROUND_GEOM}" type="plane" size="50 50 0.1" contype="{GROUND_CONTYPE}" conaffinity="{ROBOT_CONTYPE}" friction="{} 0.005 0.0001"/>"#,
        config.friction
    );
    write_body(&mut xml, model, config, 0, base, 2);
    let _ = writeln!(xml, "  </worldbody>");
    let _ = writeln!(xml, "</mujoco>");
    xml
}

/// Body `index` with its subtree, placed at `placement` in its parent (the world for the pelvis).
fn write_body(
    xml: &mut String,
    model: &RobotModel,
    config: &SimConfig,
    index: usize,
    placement: &Isometry3<f64>,
    depth: usize,
) {
    let pad = "  ".repeat(depth);
    let body = &model.bodies[index];
    let _ = writeln!(xml, r#"{pad}<body name="{}" {}>"#, body.name, pose_attributes(placement));
    match model.body_joint(index) {
        None if index == 0 && !config.fixed_base => {
            let _ = writeln!(xml, r#"{pad}  <freejoint name="{FREE_JOINT}"/>"#);
        }
        None => {}
        Some(j) => {
            let joint = &model.joints[j];
            let limits = &joint.limits;
            let mut range = if limits.lower_rad.is_finite() && limits.upper_rad.is_finite() {
                format!(r#" range="{} {}""#, limits.lower_rad, limits.upper_rad)
            } else {
                String::new()
            };
            // The effort limit, for a reference that drives the joint with MuJoCo's own actuators
            // (the project's motors clip their torque themselves).
            if limits.effort_nm.is_finite() && limits.effort_nm > 0.0 {
                range.push_str(&format!(r#" actuatorfrcrange="{} {}""#, -limits.effort_nm, limits.effort_nm));
            }
            let _ = writeln!(
                xml,
                r#"{pad}  <joint name="{}" type="hinge" axis="{}" armature="{}"{range}/>"#,
                joint.name,
                vec3(&joint.axis),
                config.joint_model.joints[j].armature_kgm2
            );
        }
    }
    let inertia = &body.inertia;
    let i = &inertia.rotational_kgm2;
    let _ = writeln!(
        xml,
        r#"{pad}  <inertial pos="{}" mass="{}" fullinertia="{} {} {} {} {} {}"/>"#,
        vec3(&inertia.com_m),
        inertia.mass_kg,
        i[(0, 0)],
        i[(1, 1)],
        i[(2, 2)],
        i[(0, 1)],
        i[(0, 2)],
        i[(1, 2)]
    );
    for (k, shape) in body.collisions.iter().enumerate() {
        // URDF cylinders and capsules lie along their z axis, as MuJoCo's do; MuJoCo's sizes are
        // half-lengths.
        let (kind, size) = match &shape.geometry {
            Geometry::Box { size_m } => ("box", vec3(&(size_m / 2.0))),
            Geometry::Cylinder { radius_m, length_m } => ("cylinder", format!("{radius_m} {}", length_m / 2.0)),
            Geometry::Capsule { radius_m, length_m } => ("capsule", format!("{radius_m} {}", length_m / 2.0)),
            Geometry::Sphere { radius_m } => ("sphere", format!("{radius_m}")),
            Geometry::Mesh { .. } => continue,
        };
        let _ = writeln!(
            xml,
            r#"{pad}  <geom name="{}_collision_{k}" type="{kind}" size="{size}" {} contype="{ROBOT_CONTYPE}" conaffinity="{GROUND_CONTYPE}" friction="{} 0.005 0.0001" mass="0"/>"#,
            body.name,
            pose_attributes(&shape.origin),
            config.friction
        );
    }
    for &child in &model.children[index] {
        write_body(xml, model, config, child, &model.bodies[child].placement_in_parent, depth + 1);
    }
    let _ = writeln!(xml, "{pad}</body>");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_body_joint_and_collision_primitive_is_written_once() {
        let model = crate::model::urdf::h12();
        let xml = write(model, &SimConfig::default(), &Isometry3::translation(0.0, 0.0, 1.0));
        assert_eq!(xml.matches("<body ").count(), model.bodies.len());
        assert_eq!(xml.matches(r#"type="hinge""#).count(), model.nq());
        let primitives: usize = model
            .bodies
            .iter()
            .map(|b| b.collisions.iter().filter(|s| !matches!(s.geometry, Geometry::Mesh { .. })).count())
            .sum();
        assert_eq!(xml.matches("_collision_").count(), primitives);
        assert_eq!(xml.matches("<freejoint").count(), 1);
        let fixed = write(model, &SimConfig { fixed_base: true, ..Default::default() }, &Isometry3::identity());
        assert_eq!(fixed.matches("<freejoint").count(), 0);
    }
}
