//! The control loop on the simulated robot: the com_balance baseline's acceptance, the
//! estimator standing under it, the NaN fallback, blended switching, and a fixture FAME bundle
//! end to end with its observation checked term by term against the simulator's state.

use std::path::PathBuf;

use fame::control::{ControlLoop, Controller, PolicyController, Targets, TickReport};
use fame::model::{JointTables, urdf};
use fame::policy::onnx_writer::HistoryOrder;
use fame::policy::{Manifest, PaperNetworks, PolicyBundle, Variant, write_bundle};
use fame::sim::{SimConfig, SimState, Simulator};
use nalgebra::Vector3;
use rand::SeedableRng;

/// One control period; the simulator's full state the controller saw (no sensor noise here, so
/// a second reading is the same).
fn tick(control: &mut ControlLoop, sim: &mut Simulator, targets: &Targets) -> (SimState, TickReport) {
    let state = sim.state();
    let (_, report) = fame::closed_loop::control_period(sim, control, targets);
    (state, report)
}

fn fixture_bundle(name: &str, variant: Variant, seed: u64, scale_weights: f32) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    let manifest = Manifest::paper(variant, name, HistoryOrder::NewestFirst);
    let mut nets = PaperNetworks::random(&manifest, &mut rand::rngs::StdRng::seed_from_u64(seed));
    // Small head weights keep the fixture's actions small (it need not balance).
    for layer in &mut nets.head.layers {
        layer.weight.iter_mut().for_each(|w| *w *= scale_weights);
    }
    write_bundle(&dir, &manifest, &nets.graphs(&manifest)).unwrap();
    dir
}

/// The baseline stands 10 s unloaded, with 30 N down on one hand and with 20 N forward on one
/// hand; pelvis drift after the first second < 2 cm unloaded, < 5 cm loaded (MuJoCo: 0.3, 0.4, 3.0).
#[test]
fn com_balance_stands_with_and_without_loads() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let targets = Targets::nominal(tables);
    for (label, left, limit_m) in [
        ("unloaded", Vector3::zeros(), 0.02),
        ("30 N down on the left hand", Vector3::new(0.0, 0.0, -30.0), 0.05),
        ("20 N forward on the left hand", Vector3::new(20.0, 0.0, 0.0), 0.05),
    ] {
        let mut sim = Simulator::h12(SimConfig::default()).unwrap();
        let mut control = ControlLoop::new(model, tables, vec![]);
        assert_eq!(control.active_name(), "com_balance");
        sim.set_hand_forces(left, Vector3::zeros());
        let mut after_1s = None;
        let mut drift = 0.0f64;
        while sim.time_s() < 10.0 {
            tick(&mut control, &mut sim, &targets);
            let p = sim.body_pose(0).translation.vector;
            assert!(!sim.fall_status().fallen, "{label}: fell at {:.2} s", sim.time_s());
            match after_1s {
                None if sim.time_s() >= 1.0 => after_1s = Some(p),
                Some(p1) => drift = drift.max((p - p1).xy().norm()),
                None => {}
            }
        }
        eprintln!("com_balance, {label}: stood 10 s, pelvis drift after 1 s {:.2} cm", drift * 100.0);
        assert!(drift < limit_m, "{label}: drift {drift} m");
    }
}

/// 7c, standing: the estimator against the true hand forces with the robot standing under
/// com_balance, arms in C1-C5, forces in 26 directions on each hand (20 N: what the baseline
/// stands up to in every direction; 40 N is checked with the pelvis fixed in tests/sim.rs).
#[test]
fn estimator_matches_true_forces_standing_under_com_balance() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let directions = fame::sim::validation::cube_directions();
    let (mut worst, mut cases) = (0.0f64, 0);
    for preset in tables.presets.iter().filter(|p| p.id.starts_with('C')) {
        let q = tables.pose_with_upper_body(&preset.q_ub);
        let mut sim = Simulator::h12(SimConfig::default()).unwrap();
        sim.set_configuration(&fame::sim::standing_base(model, &q, 0.0), &q);
        let targets = Targets { upper_body_rad: preset.q_ub.clone(), ..Targets::nominal(tables) };
        let mut control = ControlLoop::new(model, tables, vec![]);
        while sim.time_s() < 1.0 {
            tick(&mut control, &mut sim, &targets);
        }
        let start = sim.snapshot();
        for (i, d) in directions.iter().enumerate() {
            sim.restore(&start);
            control.reset();
            let forces = [d * 20.0, directions[directions.len() - 1 - i] * 20.0];
            sim.set_hand_forces(forces[0], forces[1]);
            let end = sim.time_s() + 3.0;
            let mut report = None;
            while sim.time_s() < end {
                report = Some(tick(&mut control, &mut sim, &targets).1);
            }
            assert!(!sim.fall_status().fallen, "{} direction {i}: fell", preset.id);
            // The estimate of the last tick, against the forces applied.
            let estimated = report.unwrap().estimated_forces_world_n;
            for h in 0..2 {
                let e = (estimated[h] - forces[h]).amax();
                worst = worst.max(e);
                cases += 1;
                assert!(e <= 0.5, "{} direction {i} hand {h}: {:?} vs {:?}", preset.id, estimated[h], forces[h]);
            }
        }
    }
    eprintln!("estimator standing under com_balance: {cases} hands, worst per-axis error {worst:.3} N");
}

/// A policy whose actor produces NaN: the loop falls back to com_balance and says so.
#[test]
fn nan_actions_fall_back_to_com_balance() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("nan_bundle");
    let _ = std::fs::remove_dir_all(&dir);
    let manifest = Manifest::paper(Variant::Base, "nan", HistoryOrder::NewestFirst);
    let mut nets = PaperNetworks::random(&manifest, &mut rand::rngs::StdRng::seed_from_u64(9));
    nets.head.layers.last_mut().unwrap().bias[3] = f32::NAN;
    write_bundle(&dir, &manifest, &nets.graphs(&manifest)).unwrap();
    let tables = JointTables::h12();
    let policy = PolicyController::new("nan", PolicyBundle::load(&dir).unwrap(), tables);
    let mut control = ControlLoop::new(urdf::h12(), tables, vec![Box::new(policy)]);
    control.switch_to("nan").unwrap();
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let (_, report) = tick(&mut control, &mut sim, &Targets::nominal(tables));
    assert!(report.fallback.as_deref().unwrap().contains("non-finite"), "{:?}", report.fallback);
    assert_eq!(report.controller, "com_balance");
    assert!(report.command.q_target_rad.iter().all(|q| q.is_finite()));
    // And it keeps standing on com_balance.
    while sim.time_s() < 3.0 {
        let (_, r) = tick(&mut control, &mut sim, &Targets::nominal(tables));
        assert!(r.fallback.is_none());
    }
    assert!(!sim.fall_status().fallen);
}

/// A controller that panics mid-run is treated as one that failed: the loop reports it, falls
/// back to com_balance and the robot keeps standing.
#[test]
fn a_panicking_controller_falls_back_to_com_balance() {
    struct Exploding {
        ticks: usize,
    }
    impl Controller for Exploding {
        fn name(&self) -> &str {
            "exploding"
        }
        fn reset(&mut self) {}
        fn tick(
            &mut self,
            _: &fame::control::TickInput,
        ) -> Result<fame::control::TickOutput, fame::control::ControlError> {
            self.ticks += 1;
            assert!(self.ticks < 3, "index out of range in a brought policy");
            Err(fame::control::ControlError::NonFinite("never reached".into()))
        }
    }
    let tables = JointTables::h12();
    let mut control = ControlLoop::new(urdf::h12(), tables, vec![Box::new(Exploding { ticks: 2 })]);
    control.switch_to("exploding").unwrap();
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let (_, report) = tick(&mut control, &mut sim, &Targets::nominal(tables));
    let why = report.fallback.as_deref().unwrap();
    assert!(why.contains("exploding panicked") && why.contains("brought policy"), "{why}");
    assert_eq!(report.controller, "com_balance");
    while sim.time_s() < 2.0 {
        let (_, r) = tick(&mut control, &mut sim, &Targets::nominal(tables));
        assert!(r.fallback.is_none());
    }
    assert!(!sim.fall_status().fallen);
}

/// Switching controllers live blends the command over 0.25 s: no jump.
#[test]
fn switching_blends_without_a_jump() {
    let tables = JointTables::h12();
    let dir = fixture_bundle("switch_bundle", Variant::Base, 10, 3.0);
    let policy = PolicyController::new("fixture", PolicyBundle::load(&dir).unwrap(), tables);
    let mut control = ControlLoop::new(urdf::h12(), tables, vec![Box::new(policy)]);
    let mut sim = Simulator::h12(SimConfig { fixed_base: true, ..Default::default() }).unwrap();
    let targets = Targets::nominal(tables);
    let before = tick(&mut control, &mut sim, &targets).1.command;
    // What the fixture alone would command at the switch, from the same state.
    let mut solo = PolicyController::new("solo", PolicyBundle::load(&dir).unwrap(), tables);
    let measured = sim.state().measured;
    let input =
        fame::control::TickInput { state: &measured, targets: &targets, hand_forces_world_n: [Vector3::zeros(); 2] };
    let alone = solo.tick(&input).unwrap().command;
    control.switch_to("fixture").unwrap();
    let first = tick(&mut control, &mut sim, &targets).1;
    let largest = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    let full = largest(&alone.q_target_rad, &before.q_target_rad);
    let jump = largest(&first.command.q_target_rad, &before.q_target_rad);
    eprintln!(
        "switch: the fixture alone would move a target {full:.3} rad; the first blended tick moves it {jump:.3} rad"
    );
    assert!(full > 0.05, "the fixture's command differs from com_balance's");
    // The first tick takes one twelfth of the way (0.02 s of 0.25 s), not all of it.
    assert!(jump < 0.15 * full, "{jump} of {full}");
    let mut remaining = vec![first.blend_remaining_s];
    for _ in 0..14 {
        remaining.push(tick(&mut control, &mut sim, &targets).1.blend_remaining_s);
    }
    assert_eq!(control.active_name(), "fixture");
    assert!(remaining[0] > 0.2 && remaining[12] == 0.0, "{remaining:?}");
}

/// A fixture FAME bundle runs 10 s in the 50 Hz loop with the estimator feeding the encoder
/// (pelvis held: fixture networks do not balance); every tick the actor's input is checked term
/// by term against values computed here from the simulator's ground truth.
#[test]
fn fixture_fame_bundle_end_to_end_with_observations_checked() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let dir = fixture_bundle("e2e_fame", Variant::Fame, 11, 0.3);
    let bundle = PolicyBundle::load(&dir).unwrap();
    let q0 = bundle.manifest.default_pose_rad.clone();
    let policy = PolicyController::new("fame", bundle, tables);
    let mut control = ControlLoop::new(model, tables, vec![Box::new(policy)]);
    control.switch_to("fame").unwrap();
    let mut sim = Simulator::h12(SimConfig {
        fixed_base: true,
        initial_base: Some(nalgebra::Isometry3::translation(0.0, 0.0, 1.4)),
        ..Default::default()
    })
    .unwrap();
    sim.set_hand_forces(Vector3::new(5.0, -3.0, -15.0), Vector3::new(0.0, 8.0, -10.0));
    let targets = Targets { base_height_m: 0.85, ..Targets::nominal(tables) };
    let imu = model.frame("imu_link").unwrap().clone();
    let mut last_action = vec![0.0f32; 12];
    let mut ticks = 0;
    let mut filtered: Option<[Vector3<f64>; 2]> = None;
    while sim.time_s() < 10.0 {
        // Ground truth, independently of the controller: the torso body's pose and twist.
        let truth = sim.state();
        let torso = sim.body_pose(imu.body);
        let imu_pose = torso * imu.placement;
        let (report_state, report) = tick(&mut control, &mut sim, &targets);
        assert_eq!(report.controller, "fame", "{:?}", report.fallback);
        let obs = &report.output.observation;
        assert_eq!(obs.len(), 252);
        let o = &obs[..84]; // newest first: [o_t (76), z_t (8)]
        let close = |got: &[f32], want: &[f64], tol: f64, what: &str| {
            for (k, (g, w)) in got.iter().zip(want).enumerate() {
                assert!((*g as f64 - w).abs() <= tol, "tick {ticks} {what}[{k}]: {g} vs {w}");
            }
        };
        close(&o[0..3], &[0.0; 3], 0.0, "command");
        close(&o[3..4], &[0.85], 1e-6, "h_cmd");
        let gravity = imu_pose.rotation.inverse() * Vector3::new(0.0, 0.0, -1.0);
        close(&o[7..10], gravity.as_slice(), 1e-6, "projected gravity");
        let gyro = report_state.measured.imu.gyroscope_radps * 0.5;
        close(&o[4..7], gyro.as_slice(), 1e-5, "angular velocity");
        let dq_scaled: Vec<f64> = truth.measured.dq_radps.iter().map(|v| v * 0.05).collect();
        let q_rel: Vec<f64> = truth.measured.q_rad.iter().zip(&q0).map(|(q, d)| q - d).collect();
        close(&o[10..37], &q_rel, 1e-6, "q - q0");
        close(&o[37..64], &dq_scaled, 1e-5, "dq");
        let last: Vec<f64> = last_action.iter().map(|a| *a as f64).collect();
        close(&o[64..76], &last, 0.0, "last action");
        close(&o[76..84], &report.output.latent.iter().map(|v| *v as f64).collect::<Vec<_>>(), 0.0, "latent");
        // The encoder saw q_ub and the low-passed estimate, in the heading frame (yaw 0 here);
        // the filter is recomputed here from the raw estimates.
        let enc = &report.output.encoder_input;
        close(&enc[..15], &tables.upper_body_of(&truth.measured.q_rad), 1e-6, "q_ub");
        let alpha = 0.02 / (control.effective_encoder_force_filter_s() + 0.02);
        let raw = report.estimated_forces_world_n;
        let low_passed = filtered.get_or_insert(raw);
        if ticks > 0 {
            for h in 0..2 {
                low_passed[h] += alpha * (raw[h] - low_passed[h]);
            }
        }
        let f: Vec<f64> = low_passed.iter().flat_map(|v| v.iter().copied()).collect();
        close(&enc[15..21], &f, 1e-4, "forces");
        let reported: Vec<f64> = report.encoder_forces_world_n.iter().flat_map(|v| v.iter().copied()).collect();
        close(&enc[15..21], &reported, 1e-4, "reported encoder forces");
        last_action = report.output.action.clone();
        ticks += 1;
    }
    assert_eq!(ticks, 500);
    // Once the arms have settled the estimate is the applied force.
    let (state, report) = tick(&mut control, &mut sim, &targets);
    for h in 0..2 {
        assert!((report.estimated_forces_world_n[h] - state.hand_forces_world_n[h]).amax() < 0.5);
    }
}
