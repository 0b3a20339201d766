//! The force-aware model-based controller `force_balance`: the statics it follows (centre of
//! pressure, holding torques) against independent sums, and the robot standing under it, fed the
//! dynamic estimate as deployed, in the cases where `com_balance` falls: the UI's "hold 5 kg"
//! demo, sideways loads on both hands, a load at full reach, a low h_cmd.

use fame::closed_loop::control_period;
use fame::control::{ControlLoop, Targets};
use fame::model::{JointTables, STANDARD_GRAVITY_MPS2, urdf};
use fame::sim::{SimConfig, Simulator};
use fame::statics::{StanceModel, StanceRequest};
use nalgebra::{Vector2, Vector3};

const G: f64 = STANDARD_GRAVITY_MPS2;

/// How a run under a controller went.
#[derive(Debug)]
struct Run {
    stood: bool,
    fell_at_s: Option<f64>,
    /// Pelvis height at the end, m.
    final_height_m: f64,
}

/// The robot standing at `preset` under `controller` with `forces` on the hands (world frame,
/// from the start) and h_cmd `height`, for `duration_s`.
fn run(controller: &str, preset: &str, forces: [Vector3<f64>; 2], height: f64, duration_s: f64) -> Run {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let q_ub = tables.preset(preset).unwrap().q_ub.clone();
    let q = tables.pose_with_upper_body(&q_ub);
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    sim.set_configuration(&fame::sim::standing_base(model, &q, 0.0), &q);
    sim.set_hand_forces(forces[0], forces[1]);
    let mut control = ControlLoop::new(model, tables, vec![]);
    control.switch_to(controller).unwrap();
    let targets = Targets { upper_body_rad: q_ub, base_height_m: height, velocity_command: [0.0; 3] };
    while sim.time_s() < duration_s - 1e-9 {
        let (_, report) = control_period(&mut sim, &mut control, &targets);
        assert!(report.fallback.is_none(), "{controller} failed: {:?}", report.fallback);
        if sim.fall_status().fallen {
            return Run { stood: false, fell_at_s: Some(sim.time_s()), final_height_m: sim.body_pose(0).translation.z };
        }
    }
    Run { stood: true, fell_at_s: None, final_height_m: sim.body_pose(0).translation.z }
}

fn down(kg: f64) -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -kg * G)
}

/// The UI's demo: C1 with 5 kg in both hands, and C5 with 5 kg in one hand, 30 s.
#[test]
fn holds_5_kg_in_the_hands_for_30_s() {
    for (label, preset, forces) in [
        ("C1, 5 kg in both hands", "C1", [down(5.0), down(5.0)]),
        ("C5, 5 kg in the left hand", "C5", [down(5.0), Vector3::zeros()]),
        ("C5, 5 kg in the right hand", "C5", [Vector3::zeros(), down(5.0)]),
    ] {
        let baseline = run("com_balance", preset, forces, 1.0, 30.0);
        let ours = run("force_balance", preset, forces, 1.0, 30.0);
        eprintln!("{label}: com_balance {baseline:?}; force_balance {ours:?}");
        assert!(ours.stood, "{label}: {ours:?}");
    }
}
