//! The dynamics module against Pinocchio (the library the paper uses), on Unitree's official
//! URDF and on the project's own model: link placements, hand-point and torso Jacobians,
//! generalized gravity, RNEA, the mass matrix (CRBA) and centre of mass at >= 200 random
//! floating-base configurations.

mod common;

use fame::dynamics::{self, Data};
use fame::model::{RobotModel, urdf};
use nalgebra::{DMatrix, Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use std::collections::HashMap;

#[derive(Deserialize)]
struct Reference {
    gravity: [f64; 3],
    joint_names: Vec<String>,
    samples: Vec<Sample>,
}

#[derive(Deserialize)]
struct Placement {
    translation: [f64; 3],
    rotation: [[f64; 3]; 3],
}

#[derive(Deserialize)]
struct Sample {
    base_position: [f64; 3],
    base_quaternion_wxyz: [f64; 4],
    q: Vec<f64>,
    v: Vec<f64>,
    a: Vec<f64>,
    placements: HashMap<String, Placement>,
    hand_points: HashMap<String, [f64; 3]>,
    jacobians: HashMap<String, Vec<Vec<f64>>>,
    gravity: Vec<f64>,
    rnea: Vec<f64>,
    mass_matrix: Vec<Vec<f64>>,
    com: [f64; 3],
    mass: f64,
}

fn reference() -> Reference {
    let out = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("pinocchio_reference.json");
    let urdf = common::official_urdf();
    common::run_reference(
        "pinocchio_reference.py",
        &[urdf.to_str().unwrap(), "--count", "200", "--seed", "20261213", "--out", out.to_str().unwrap()],
    );
    serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap()
}

fn compare(model: &RobotModel, reference: &Reference, label: &str) {
    assert_eq!(model.joints.iter().map(|j| j.name.clone()).collect::<Vec<_>>(), reference.joint_names);
    assert!(reference.samples.len() >= 200);
    let gravity = Vector3::from(reference.gravity);
    let mut data = Data::new(model);
    let nv = model.nv();
    let mut linear = DMatrix::zeros(3, nv);
    let mut angular = DMatrix::zeros(3, nv);
    let mut worst: HashMap<&str, common::Worst> = HashMap::new();
    for (s, sample) in reference.samples.iter().enumerate() {
        let [w, x, y, z] = sample.base_quaternion_wxyz;
        let base = Isometry3::from_parts(
            Translation3::from(Vector3::from(sample.base_position)),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        );
        dynamics::forward_kinematics(model, &mut data, &base, &sample.q);
        let placements = worst.entry("link placements").or_default();
        for (name, expected) in &sample.placements {
            let frame = model.frame_index(name).unwrap_or_else(|| panic!("{label} lacks frame {name}"));
            let pose = dynamics::frame_placement(model, &data, frame);
            let rotation = pose.rotation.to_rotation_matrix();
            for r in 0..3 {
                placements.check(
                    || format!("{name} sample {s} p[{r}]"),
                    pose.translation.vector[r],
                    expected.translation[r],
                );
                for c in 0..3 {
                    placements.check(
                        || format!("{name} sample {s} R[{r}{c}]"),
                        rotation[(r, c)],
                        expected.rotation[r][c],
                    );
                }
            }
        }
        for (name, expected) in &sample.jacobians {
            let frame = model.frame_index(name).unwrap();
            if let Some(point) = sample.hand_points.get(name) {
                let ours = dynamics::frame_placement(model, &data, frame).translation.vector;
                let points = worst.entry("hand points").or_default();
                for r in 0..3 {
                    points.check(|| format!("{name} sample {s} [{r}]"), ours[r], point[r]);
                }
            }
            dynamics::frame_jacobian(model, &data, frame, &mut linear, Some(&mut angular));
            let jac = worst.entry("frame jacobians").or_default();
            for r in 0..6 {
                for c in 0..nv {
                    let ours = if r < 3 { linear[(r, c)] } else { angular[(r - 3, c)] };
                    jac.check(|| format!("{name} sample {s} J[{r},{c}]"), ours, expected[r][c]);
                }
            }
        }
        let (mass, com) = dynamics::center_of_mass(model, &data);
        let com_worst = worst.entry("centre of mass").or_default();
        com_worst.check(|| "mass".into(), mass, sample.mass);
        for r in 0..3 {
            com_worst.check(|| format!("sample {s} com[{r}]"), com[r], sample.com[r]);
        }
        let tau = dynamics::gravity_torques(model, &mut data, &base, &sample.q, &gravity).clone();
        let g_worst = worst.entry("generalized gravity").or_default();
        for i in 0..nv {
            g_worst.check(|| format!("sample {s} g[{i}]"), tau[i], sample.gravity[i]);
        }
        let tau = dynamics::rnea(model, &mut data, &base, &sample.q, &sample.v, &sample.a, &gravity).clone();
        let r_worst = worst.entry("rnea").or_default();
        for i in 0..nv {
            r_worst.check(|| format!("sample {s} tau[{i}]"), tau[i], sample.rnea[i]);
        }
        let m = dynamics::mass_matrix(model, &mut data, &base, &sample.q).clone();
        let m_worst = worst.entry("mass matrix (CRBA)").or_default();
        for r in 0..nv {
            for c in 0..nv {
                m_worst.check(|| format!("sample {s} M[{r},{c}]"), m[(r, c)], sample.mass_matrix[r][c]);
            }
        }
    }
    let mut labels: Vec<_> = worst.keys().copied().collect();
    labels.sort();
    for what in labels {
        worst[what].assert_ok(&format!("{label} / {what}"));
    }
}

#[test]
fn official_urdf_and_project_model_match_pinocchio() {
    let reference = reference();
    let official = urdf::from_urdf_file(&common::official_urdf(), &Default::default()).unwrap();
    compare(&official, &reference, "official URDF");
    compare(urdf::h12(), &reference, "project model");
}
