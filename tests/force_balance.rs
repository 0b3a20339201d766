//! The force-aware model-based controller `force_balance`: the statics it follows (centre of
//! pressure, holding torques) against independent sums, and the robot standing under it, fed the
//! dynamic estimate as deployed, in the cases where `com_balance` falls: the UI's "hold 5 kg"
//! demo, sideways loads on both hands, a load at full reach, a low h_cmd.

use fame::closed_loop::control_period;
use fame::control::{ControlLoop, Targets, TickReport};
use fame::model::{JointTables, STANDARD_GRAVITY_MPS2, urdf};
use fame::sim::{SimConfig, SimState, Simulator};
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
    /// The last control period's state and report.
    last: Option<(SimState, TickReport)>,
}

impl std::fmt::Display for Run {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.fell_at_s {
            Some(t) => write!(f, "fell at {t:.2} s"),
            None => write!(f, "stood, pelvis at {:.3} m", self.final_height_m),
        }
    }
}

/// The robot standing at `preset` under `controller` with `forces` on the hands (world frame,
/// from the start) and h_cmd `height`, for `duration_s`, fed the default (dynamic) estimate.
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
    let mut last = None;
    while sim.time_s() < duration_s - 1e-9 {
        let state = sim.state();
        let (_, report) = control_period(&mut sim, &mut control, &targets);
        assert!(report.fallback.is_none(), "{controller} failed: {:?}", report.fallback);
        last = Some((state, report));
        if sim.fall_status().fallen {
            let height = sim.body_pose(0).translation.z;
            return Run { stood: false, fell_at_s: Some(sim.time_s()), final_height_m: height, last };
        }
    }
    Run { stood: true, fell_at_s: None, final_height_m: sim.body_pose(0).translation.z, last }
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
        eprintln!("{label}: com_balance {baseline}; force_balance {ours}");
        assert!(ours.stood, "{label}: force_balance {ours}");
    }
}

/// 20 N sideways on both hands the same way (com_balance's failure mode), every pose, each way.
#[test]
fn stands_20_n_sideways_on_both_hands_at_every_pose() {
    for preset in ["C1", "C2", "C3", "C4", "C5"] {
        for side in [1.0, -1.0] {
            let f = Vector3::new(0.0, 20.0 * side, 0.0);
            let ours = run("force_balance", preset, [f, f], 1.0, 10.0);
            eprintln!("{preset}, 20 N toward {:+} y on both hands: force_balance {ours}", side);
            assert!(ours.stood, "{preset}, 20 N sideways ({side:+}): {ours}");
        }
    }
}

/// 30 N down on one hand at full reach (the arm straight out sideways at C3, and at C5).
#[test]
fn stands_30_n_down_on_one_hand_at_full_reach() {
    for (label, preset, forces) in [
        ("C3, left hand", "C3", [down(30.0 / G), Vector3::zeros()]),
        ("C3, right hand", "C3", [Vector3::zeros(), down(30.0 / G)]),
        ("C5, right (full-reach) hand", "C5", [Vector3::zeros(), down(30.0 / G)]),
    ] {
        let ours = run("force_balance", preset, forces, 1.0, 10.0);
        eprintln!("{label}, 30 N down: force_balance {ours}");
        assert!(ours.stood, "{label}, 30 N down: {ours}");
    }
}

/// h_cmd 0.7 m (the protocol's lowest): the pelvis gets there within 3 cm and stays up, unloaded
/// and with 20 N down on both hands.
#[test]
fn squats_to_h_cmd_0_7_m() {
    for (label, preset, kg) in [("C1 unloaded", "C1", 0.0), ("C4, 2 kg in both hands", "C4", 2.0)] {
        let ours = run("force_balance", preset, [down(kg), down(kg)], 0.7, 10.0);
        eprintln!("{label} at h_cmd 0.7 m: force_balance {ours}");
        assert!(ours.stood, "{label}: {ours}");
        assert!(
            (ours.final_height_m - 0.7).abs() <= 0.03,
            "{label}: pelvis at {:.3} m for h_cmd 0.7",
            ours.final_height_m
        );
    }
}

/// Once settled under 30 N down on both hands at C1 (fed the estimate): the centre of mass has
/// moved back by what the moment balance about the soles' middle asks, and the arm joints'
/// feed-forward equals the holding torque summed body by body over each joint's subtree.
#[test]
fn settled_com_shift_and_arm_feed_forward_match_statics() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let load = 30.0;
    let unloaded = run("force_balance", "C1", [Vector3::zeros(); 2], 1.0, 6.0);
    let loaded = run("force_balance", "C1", [down(load / G), down(load / G)], 1.0, 6.0);
    assert!(unloaded.stood && loaded.stood, "{unloaded}; {loaded}");
    let com_x = |r: &Run| {
        let (state, _) = r.last.as_ref().unwrap();
        let mut data = fame::dynamics::Data::new(model);
        fame::dynamics::forward_kinematics(model, &mut data, &state.base_pose, &state.measured.q_rad);
        fame::dynamics::center_of_mass(model, &data).1.x
    };
    let (state, report) = loaded.last.as_ref().unwrap();
    // Vertical loads f at the hands: m g (c - c0) = sum f (p - h) along x, p the centre of pressure
    // at the soles' middle, where the unloaded stance already keeps the centre of mass.
    let mass = model.total_mass_kg();
    let sole_middle = {
        let mut data = fame::dynamics::Data::new(model);
        fame::dynamics::forward_kinematics(model, &mut data, &state.base_pose, &state.measured.q_rad);
        let mid = |b: &str| {
            let pose = data.world_from_body[model.body_index(b).unwrap()];
            (pose * nalgebra::Point3::new(fame::statics::SOLE_X_M.iter().sum::<f64>() / 2.0, 0.0, 0.0)).x
        };
        (mid("left_ankle_roll_link") + mid("right_ankle_roll_link")) / 2.0
    };
    let predicted: f64 = state.hand_points_world_m.iter().map(|h| load * (sole_middle - h.x) / (mass * G)).sum();
    let measured = com_x(&loaded) - com_x(&unloaded);
    eprintln!("COM shift under 2 x {load} N: predicted {:.1} mm, measured {:.1} mm", 1e3 * predicted, 1e3 * measured);
    assert!(predicted < -0.02, "the loads sit ahead of the feet: {predicted}");
    assert!((measured - predicted).abs() <= 0.1 * predicted.abs(), "COM shift {measured} vs statics {predicted}");

    // The arms' holding torques, joint by joint: -axis . sum over the subtree of r x f.
    let mut data = fame::dynamics::Data::new(model);
    fame::dynamics::forward_kinematics(model, &mut data, &state.base_pose, &state.measured.q_rad);
    let gravity = Vector3::new(0.0, 0.0, -G);
    let hands = [&tables.frames.left_hand, &tables.frames.right_hand].map(|f| model.frame(f).unwrap().body);
    let mut checked = 0;
    for &j in &tables.groups.upper_body {
        let body = model.joint_body(j);
        let joint_pose = data.world_from_body[body];
        let axis = joint_pose.rotation * model.joints[j].axis.into_inner();
        let origin = joint_pose.translation.vector;
        let mut moment = Vector3::zeros();
        for (b, info) in model.bodies.iter().enumerate() {
            if !model.joint_path(b).contains(&j) {
                continue;
            }
            let com = data.world_from_body[b] * nalgebra::Point3::from(info.inertia.com_m);
            moment += (com.coords - origin).cross(&(info.inertia.mass_kg * gravity));
            for (side, &hand_body) in hands.iter().enumerate() {
                if hand_body == b {
                    moment += (state.hand_points_world_m[side] - origin).cross(&state.hand_forces_world_n[side]);
                }
            }
        }
        let holding = -axis.dot(&moment);
        let ours = report.command.tau_ff_nm[j];
        if holding.abs() > 2.0 {
            checked += 1;
            eprintln!("{}: holding {holding:.2} N m, feed-forward {ours:.2} N m", model.joints[j].name);
            assert!((ours - holding).abs() <= 0.1 * holding.abs(), "{}: {ours} vs {holding}", model.joints[j].name);
        }
    }
    assert!(checked >= 4, "the loaded arms have at least two loaded joints each ({checked})");
}

/// The statics' own consistency: its ground forces balance gravity and the hand forces, and its
/// centre of pressure is where the moments about it vanish.
#[test]
fn stance_ground_forces_balance_gravity_and_hand_loads() {
    let tables = JointTables::h12();
    let mut stance = StanceModel::h12();
    let (feet, height) = stance.default_feet(tables);
    let forces = [Vector3::new(10.0, -15.0, -25.0), Vector3::new(-5.0, 20.0, 18.0)];
    let q_ub = tables.preset("C5").unwrap().q_ub.clone();
    let request = StanceRequest {
        upper_body_rad: &q_ub,
        hand_forces_n: forces,
        pelvis_height_m: height - 0.1,
        pelvis_pitch_rad: 0.1,
        cop_target_m: Vector2::new(0.01, -0.01),
        max_shift_m: Vector2::new(0.2, 0.15),
    };
    let s = stance.solve(&request, &feet);
    let mass = stance.mass_kg();
    let total = s.foot_forces_n[0] + s.foot_forces_n[1] + forces[0] + forces[1] + Vector3::new(0.0, 0.0, -mass * G);
    assert!(total.norm() < 1e-9, "net force {total:?}");
    assert!(s.leg_ik_error < 1e-3, "legs reach: {}", s.leg_ik_error);
    assert!((s.cop_m - request.cop_target_m).norm() < 2e-3, "COP {:?} at the target", s.cop_m);
    assert!(s.cop_margin_m > 0.02);
}
