//! `fame probe stance`: how a controller stands (issue 17's "a stance people expect"): each
//! foot's offset from the default pose's placement relative to the pelvis after 10 s, the pelvis's
//! RMS velocity, the feet's travel. The expert `force_balance` stands as people expect; the
//! paper-recipe FAME bundle (PPO from scratch) stands in a lunge and steps, and the probe says so;
//! the shipped (distilled) three stand as the expert does. And the UI's "hold 5 kg" demo under the
//! shipped FAME, the load from the start and arriving later, as a user's click does.

use std::path::PathBuf;

use fame::eval::Protocol;
use fame::eval::probes::{ProbeRig, StanceQuality, stance_quality};

fn measure(rig: &mut ProbeRig, controller: &str, load_n: f64) -> StanceQuality {
    let q = stance_quality(rig, controller, "nominal", [[0.0, 0.0, -load_n]; 2], &Protocol::default()).unwrap();
    eprintln!("{controller}, {load_n} N per hand: {q:?}");
    assert!(q.stood, "{controller}, {load_n} N: fell");
    q
}

#[test]
fn force_balance_stands_with_the_feet_in_place_and_the_pelvis_still() {
    let mut rig = ProbeRig::new(&[]).unwrap();
    for load in [0.0, 20.0] {
        let q = measure(&mut rig, "force_balance", load);
        for k in 0..2 {
            // Measured: 2.5 cm unloaded, 2.0 cm under 20 N (the feed-forward shift of the pelvis).
            assert!(q.foot_offset_m[k] <= 0.05, "{load} N: foot {k} {:.3} m from its place", q.foot_offset_m[k]);
            assert!(q.foot_travel_m[k] <= 0.01, "{load} N: foot {k} travelled {:.3} m", q.foot_travel_m[k]);
        }
        assert!(
            q.pelvis_velocity_rms_mps <= 0.01,
            "{load} N: pelvis RMS velocity {:.4} m/s",
            q.pelvis_velocity_rms_mps
        );
    }
}

/// The probe sees what a user sees in the UI: the paper-recipe FAME lunges (feet 28-33 cm from
/// the default placement, measured) and steps in place (1.7-2.0 m of foot travel in 10 s).
#[test]
fn the_probe_sees_the_paper_recipe_fames_lunge() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("policies/fame_ppo");
    let mut rig = ProbeRig::new(&[("fame_ppo".to_string(), dir)]).unwrap();
    let q = measure(&mut rig, "fame_ppo", 0.0);
    assert!(q.foot_offset_m.iter().all(|d| *d > 0.15), "{:?}", q.foot_offset_m);
    assert!(q.foot_travel_m.iter().all(|d| *d > 0.5), "{:?}", q.foot_travel_m);
    assert!(q.pelvis_velocity_rms_mps > 0.1, "{}", q.pelvis_velocity_rms_mps);
}

/// The shipped FAME (`policies/fame`) in a probe rig, and the demo's load: 5 kg hung from a hand.
fn shipped_fame_and_5_kg() -> (ProbeRig, [f64; 3]) {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("policies/fame");
    let rig = ProbeRig::new(&[("fame".to_string(), dir)]).unwrap();
    (rig, [0.0, 0.0, -5.0 * fame::model::STANDARD_GRAVITY_MPS2])
}

/// The UI's demo (issue 17), 30 s at h_cmd 1.0 fed the dynamic estimate as deployed, under the
/// shipped FAME (`policies/fame`: three continuations under hand forces to 55 N without the domain
/// randomization, weights averaged): it holds 5 kg (49 N) in both hands at C1 and in either hand
/// at C5. (A FAME trained to 45 N held only C5's right hand; the average of three seeds falls with
/// the left hand loaded.)
#[test]
fn the_shipped_fame_holds_5_kg_in_the_hands_for_30_s() {
    let (mut rig, load) = shipped_fame_and_5_kg();
    let protocol = Protocol { horizon_s: 30.0, ..Protocol::default() };
    for (label, config, forces_n) in [
        ("C1, 5 kg in both hands", "C1", [load, load]),
        ("C5, 5 kg in the left hand", "C5", [load, [0.0; 3]]),
        ("C5, 5 kg in the right hand", "C5", [[0.0; 3], load]),
    ] {
        // The stance probe's trial: h_cmd 1.0, the forces from the start, the protocol's horizon.
        let q = stance_quality(&mut rig, "fame", config, forces_n, &protocol).unwrap();
        eprintln!("{label}: {q:?}");
        assert!(q.stood, "{label}: fell within {} s", protocol.horizon_s);
    }
}

/// Every shipped policy stands with the feet near the default placement (goal <= 5 cm), without
/// stepping, the pelvis still, unloaded and under 20 N down on each hand (measured on the set
/// shipped since 2026-12-22, evening: 2.0-4.0 cm, travel <= 1.3 cm, pelvis <= 0.83 cm/s; README).
#[test]
fn the_shipped_policies_stand_with_the_feet_in_place_and_the_pelvis_still() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("policies");
    let names = ["fame", "base_curr", "base"];
    let bundles: Vec<(String, PathBuf)> = names.iter().map(|n| (n.to_string(), root.join(n))).collect();
    let mut rig = ProbeRig::new(&bundles).unwrap();
    for name in names {
        for load in [0.0, 20.0] {
            let q = measure(&mut rig, name, load);
            for k in 0..2 {
                assert!(
                    q.foot_offset_m[k] <= 0.05,
                    "{name}, {load} N: foot {k} {:.3} m from its place",
                    q.foot_offset_m[k]
                );
                assert!(q.foot_travel_m[k] <= 0.02, "{name}, {load} N: foot {k} travelled {:.3} m", q.foot_travel_m[k]);
            }
            assert!(q.pelvis_velocity_rms_mps <= 0.01, "{name}, {load} N: pelvis {:.4} m/s", q.pelvis_velocity_rms_mps);
        }
    }
}

/// The demo's load as a user applies it: a click some time after a reset, not at the first step.
/// 5 kg in both hands at C1 from 0.3 to 2.0 s after the reset (the FAME shipped until 2026-12-22,
/// evening, fell with the load arriving at 0.7-1.2 s: `results/demo_onset_sweep.sh`), 12 s each.
#[test]
fn the_shipped_fame_holds_5_kg_arriving_after_the_start() {
    let (mut rig, load) = shipped_fame_and_5_kg();
    let protocol = Protocol { horizon_s: 12.0, ..Protocol::default() };
    let fell: Vec<f64> = [0.3, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 2.0]
        .into_iter()
        .filter(|&onset_s| !rig.stands("fame", "C1", [load, load], onset_s, &protocol).unwrap())
        .collect();
    assert!(fell.is_empty(), "C1, 5 kg in both hands from these onsets (s) fell: {fell:?}");
}
