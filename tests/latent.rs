//! The trained FAME bundle's latent context means something: z_t moves with the hand force at a
//! fixed pose and with the pose at a fixed force, both through the encoder alone and on the
//! standing robot, where the encoder is fed the torque-based force estimate.

use std::path::PathBuf;

use fame::control::{ControlLoop, PolicyController};
use fame::eval::{Protocol, TrialSpec, run_trial_observed};
use fame::model::{JointTables, urdf};
use fame::policy::PolicyBundle;
use fame::sim::{SimConfig, Simulator};

fn fame_bundle() -> PolicyBundle {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("policies/fame");
    PolicyBundle::load(&dir).unwrap_or_else(|e| panic!("the trained FAME bundle in {}: {e}", dir.display()))
}

fn distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>().sqrt()
}

/// z of one encoder input: the pose q_ub (rad) and the forces (N, heading frame).
fn latent(bundle: &mut PolicyBundle, q_ub: &[f64], forces_n: [[f64; 3]; 2]) -> Vec<f32> {
    let scale = bundle.manifest.encoder.as_ref().unwrap().force_scale;
    let mut x: Vec<f32> = q_ub.iter().map(|q| *q as f32).collect();
    x.extend(forces_n.iter().flatten().map(|f| (f * scale) as f32));
    bundle.encoder.as_mut().unwrap().run(&x).unwrap().remove(0)
}

#[test]
fn the_encoder_separates_forces_and_poses() {
    let tables = JointTables::h12();
    let mut bundle = fame_bundle();
    let nominal = tables.upper_body_of(&tables.default_pose());
    let preset = |name: &str| tables.presets.iter().find(|p| p.id == name).unwrap().q_ub.clone();
    let none = [[0.0; 3]; 2];
    let z0 = latent(&mut bundle, &nominal, none);
    // The estimator's error at these poses is well under 1 N; the distance z moves for 1 N is
    // the yardstick a real change must clear many times over.
    let z_1n = latent(&mut bundle, &nominal, [[0.0, 0.0, -1.0], [0.0; 3]]);
    let per_newton = distance(&z0, &z_1n);
    let scale = z0.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
    eprintln!("|z| at the nominal pose unloaded: {scale:.3}; 1 N moves it {per_newton:.4}");
    let mut report = Vec::new();
    for (what, forces) in [
        ("left hand 30 N down", [[0.0, 0.0, -30.0], [0.0; 3]]),
        ("right hand 30 N down", [[0.0; 3], [0.0, 0.0, -30.0]]),
        ("both hands 20 N forward", [[20.0, 0.0, 0.0], [20.0, 0.0, 0.0]]),
    ] {
        let d = distance(&z0, &latent(&mut bundle, &nominal, forces));
        report.push(format!("{what}: {d:.3}"));
        assert!(d > 10.0 * per_newton && d > 0.05 * scale, "{what}: z moved {d:.4} (1 N: {per_newton:.4})");
    }
    // Left and right loads are told apart.
    let left = latent(&mut bundle, &nominal, [[0.0, 0.0, -30.0], [0.0; 3]]);
    let right = latent(&mut bundle, &nominal, [[0.0; 3], [0.0, 0.0, -30.0]]);
    assert!(distance(&left, &right) > 10.0 * per_newton, "left vs right: {}", distance(&left, &right));
    // At a fixed load, the pose moves z.
    let load = [[0.0, 0.0, -20.0], [0.0, 0.0, -20.0]];
    let at_nominal = latent(&mut bundle, &nominal, load);
    for config in ["C1", "C3", "C5"] {
        let d = distance(&at_nominal, &latent(&mut bundle, &preset(config), load));
        report.push(format!("nominal -> {config} at 20 N per hand: {d:.3}"));
        assert!(d > 0.05 * scale, "{config}: z moved {d:.4}");
    }
    eprintln!("z moves: {}", report.join("; "));
}

/// On the standing robot, z_t (computed from the *estimated* forces, low-passed as deployed)
/// shifts when a 25 N load arrives at the left hand. The torque-based estimate is noisy on a
/// swaying robot (it ignores the arm's dynamics: 7-15 N per axis from tick to tick under the
/// trained policy), so the test compares the mean z over a second before and after the load
/// with the standard error of that difference.
#[test]
fn z_follows_an_arriving_load_on_the_standing_robot() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let policy = PolicyController::new("fame", fame_bundle(), tables);
    let mut control = ControlLoop::new(model, tables, vec![Box::new(policy)]);
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let protocol = Protocol { horizon_s: 5.0, ..Default::default() };
    let spec = TrialSpec {
        config: "nominal".into(),
        trial: 0,
        forces_n: [[0.0, 0.0, -25.0], [0.0; 3]],
        base_height_m: 1.0,
        force_onset_s: 2.5,
        upper_body_rad: None,
        pose_chosen_at_s: None,
    };
    let mut before = Vec::new();
    let mut after = Vec::new();
    let result = run_trial_observed(&mut sim, &mut control, "fame", &spec, &protocol, &mut |tick| {
        let t = tick.state.measured.time_s;
        assert_eq!(tick.report.controller, "fame", "{:?}", tick.report.fallback);
        if (1.5..2.5).contains(&t) {
            before.push(tick.report.output.latent.clone());
        } else if (4.0..5.0).contains(&t) {
            after.push(tick.report.output.latent.clone());
        }
    })
    .unwrap();
    assert!(result.success, "FAME stands under 25 N on the left hand: {result:?}");
    assert!(before.len() >= 45 && after.len() >= 45);
    let mean = |rows: &[Vec<f32>]| -> Vec<f32> {
        (0..rows[0].len()).map(|k| rows.iter().map(|r| r[k]).sum::<f32>() / rows.len() as f32).collect()
    };
    let (m0, m1) = (mean(&before), mean(&after));
    // Per-tick scatter around the window's mean (RMS distance), then the difference's error.
    let rms = |rows: &[Vec<f32>], m: &[f32]| {
        (rows.iter().map(|r| distance(r, m).powi(2)).sum::<f64>() / rows.len() as f64).sqrt()
    };
    let standard_error =
        (rms(&before, &m0).powi(2) / before.len() as f64 + rms(&after, &m1).powi(2) / after.len() as f64).sqrt();
    let shift = distance(&m0, &m1);
    eprintln!(
        "z shift with the load {shift:.3}; per-tick scatter {:.3} / {:.3}; standard error {standard_error:.3}",
        rms(&before, &m0),
        rms(&after, &m1)
    );
    assert!(shift > 3.0 * standard_error, "shift {shift:.4} vs standard error {standard_error:.4}");
}
