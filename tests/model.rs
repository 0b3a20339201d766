//! The project's H12 model against Unitree's official URDF, and the loader's handling of the
//! official file, the paper's joint names and the official meshes.

mod common;

use fame::model::{Geometry, JointTables, RobotModel, urdf};

fn official() -> RobotModel {
    urdf::from_urdf_file(&common::official_urdf(), &Default::default()).unwrap()
}

#[test]
fn project_model_carries_the_official_figures() {
    let ours = urdf::h12();
    let theirs = official();
    assert_eq!(ours.bodies.len(), theirs.bodies.len());
    for (a, b) in ours.bodies.iter().zip(&theirs.bodies) {
        assert_eq!(a.name, b.name);
        assert_eq!(a.parent, b.parent);
        assert_eq!(a.placement_in_parent, b.placement_in_parent, "{}", a.name);
        assert_eq!(a.inertia, b.inertia, "{}", a.name);
    }
    for (a, b) in ours.joints.iter().zip(&theirs.joints) {
        assert_eq!(a, b);
    }
    for name in ["imu_link", "camera_link", "lidar_link", "logo_link"] {
        let (fa, fb) = (ours.frame(name).unwrap(), theirs.frame(name).unwrap());
        assert_eq!((fa.body, fa.placement), (fb.body, fb.placement), "{name}");
    }
    // SPEC 1: imu_link on torso_link at (-0.04452, -0.01891, 0.27756).
    let imu = ours.frame("imu_link").unwrap();
    assert_eq!(ours.bodies[imu.body].name, "torso_link");
    assert_eq!(imu.placement.translation.vector, nalgebra::Vector3::new(-0.04452, -0.01891, 0.27756));
    JointTables::h12().check_against(&theirs).unwrap();
}

#[test]
fn official_urdf_keeps_mesh_visuals_and_gets_primitive_collisions() {
    let theirs = official();
    let ours = urdf::h12();
    let mut mesh_visuals = 0;
    for (body, project_body) in theirs.bodies.iter().zip(&ours.bodies) {
        for visual in &body.visuals {
            if let Geometry::Mesh { path, .. } = &visual.geometry {
                assert!(std::path::Path::new(path).is_file(), "{path}");
                mesh_visuals += 1;
            }
        }
        assert!(body.collisions.iter().all(|c| !matches!(c.geometry, Geometry::Mesh { .. })), "{}", body.name);
        assert_eq!(body.collisions, project_body.collisions, "{}", body.name);
    }
    assert!(mesh_visuals >= 28, "{mesh_visuals}");
    // The project's hand points are grafted on, at the wrist_yaw links' centres of mass.
    for side in ["left", "right"] {
        let hand = theirs.frame(&format!("{side}_hand_point")).unwrap();
        let body = &theirs.bodies[hand.body];
        assert_eq!(body.name, format!("{side}_wrist_yaw_link"));
        assert_eq!(hand.placement.translation.vector, body.inertia.com_m);
    }
}

#[test]
fn paper_joint_names_load_as_aliases() {
    // The FAME authors' variant calls joints 16/17 (23/24) elbow_pitch / elbow_roll.
    let text = std::fs::read_to_string(common::official_urdf())
        .unwrap()
        .replace("_elbow_joint", "_elbow_pitch_joint")
        .replace("_elbow_link", "_elbow_pitch_link")
        .replace("_wrist_roll_joint", "_elbow_roll_joint")
        .replace("_wrist_roll_link", "_elbow_roll_link");
    assert!(text.contains("left_elbow_roll_joint"));
    let model = urdf::from_urdf_str(&text, &Default::default()).unwrap();
    assert_eq!(model.joints[16].name, "left_elbow_joint");
    assert_eq!(model.joints[17].name, "left_wrist_roll_joint");
    assert_eq!(model.joint_index("right_elbow_roll_joint"), Some(24));
    assert_eq!(model.frame_index("left_elbow_roll_link"), model.frame_index("left_wrist_roll_link"));
    JointTables::h12().check_against(&model).unwrap();
}

#[test]
fn official_meshes_become_the_visuals_on_request() {
    let dir = common::shared_dir().join("h1_2/meshes");
    let model = urdf::h12_with(&urdf::LoadOptions { mesh_dir: Some(dir), ..Default::default() }).unwrap();
    for body in &model.bodies {
        assert!(
            body.visuals
                .iter()
                .any(|v| matches!(&v.geometry, Geometry::Mesh { path, .. } if std::path::Path::new(path).is_file())),
            "{} has no mesh visual",
            body.name
        );
        // Collisions stay primitive.
        assert!(body.collisions.iter().all(|c| !matches!(c.geometry, Geometry::Mesh { .. })));
    }
    let wrist = &model.bodies[model.body_index("right_wrist_yaw_link").unwrap()];
    assert!(matches!(&wrist.visuals[0].geometry, Geometry::Mesh { path, .. } if path.ends_with("wrist_yaw_link.STL")));
    // The torso body draws its logo too (a fixed link lumped into it).
    let torso = &model.bodies[model.body_index("torso_link").unwrap()];
    assert_eq!(torso.visuals.len(), 2);
}

#[test]
fn feet_are_the_sole_outline() {
    // SPEC 1: per foot four thin cylinders on the outline x -0.08..0.17, y +-0.038, 0.04 below
    // the ankle-roll joint; their lowest points (radius 0.005) are where the official mesh ends.
    let model = urdf::h12();
    for side in ["left", "right"] {
        let foot = &model.bodies[model.body_index(&format!("{side}_ankle_roll_link")).unwrap()];
        assert_eq!(foot.collisions.len(), 4);
        let (mut min, mut max) =
            (nalgebra::Vector3::repeat(f64::INFINITY), nalgebra::Vector3::repeat(f64::NEG_INFINITY));
        for c in &foot.collisions {
            let Geometry::Cylinder { radius_m, length_m } = c.geometry else { panic!("foot shapes are cylinders") };
            let axis = c.origin.rotation * nalgebra::Vector3::z();
            for end in [-0.5, 0.5] {
                let p = c.origin.translation.vector + axis * (end * length_m);
                min = min.inf(
                    &(p - nalgebra::Vector3::repeat(radius_m)
                        .component_mul(&(nalgebra::Vector3::repeat(1.0) - axis.abs()))),
                );
                max = max.sup(&p);
            }
        }
        assert!((min.z + 0.045).abs() < 1e-9, "{side} sole at {}", min.z);
        assert!((max.x - 0.17).abs() < 1e-9 && (min.x + 0.08).abs() < 0.006);
        assert!((max.y - 0.038).abs() < 1e-9);
    }
}
