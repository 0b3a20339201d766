use fame::control::com_balance::*;
use fame::model::{JointTables, urdf};
use fame::sim::{JointCommand, SimConfig, Simulator};
use nalgebra::Vector3;

fn main() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    for (label, left) in [
        ("none", Vector3::zeros()),
        ("30N down", Vector3::new(0.0, 0.0, -30.0)),
        ("20N fwd", Vector3::new(20.0, 0.0, 0.0)),
    ] {
        let mut sim = Simulator::h12(SimConfig::default()).unwrap();
        let mut com = ComEstimator::new(model, tables);
        let mut ankle = AnkleStrategy::new(ComBalanceGains::for_mass(model.total_mass_kg()));
        sim.set_hand_forces(left, Vector3::zeros());
        let base_cmd = JointCommand::default_pose(tables);
        let mut p1 = None;
        let mut drift = 0.0f64;
        for k in 0..500 {
            let s = sim.state();
            let off = com.offset(&s.q_rad, &s.imu.orientation);
            let [pitch, roll] = ankle.torques(&off, 0.02);
            let mut cmd = base_cmd.clone();
            for a in [4, 10] {
                cmd.tau_ff_nm[a] = pitch;
            }
            for a in [5, 11] {
                cmd.tau_ff_nm[a] = roll;
            }
            sim.set_command(cmd);
            sim.step_control();
            let p = sim.body_pose(0).translation.vector;
            if k == 50 {
                p1 = Some(p);
            }
            if let Some(p1) = p1 {
                drift = drift.max(((p - p1).xy()).norm());
            }
            if k % 100 == 0 {
                println!(
                    "{label} t {:.1} off {:?} z {:.3} fallen {}",
                    sim.time_s(),
                    off.offset_m.as_slice(),
                    p.z,
                    s.fall.fallen
                );
            }
        }
        let s = sim.state();
        println!("{label}: fallen {} drift {:.4} m z {:.3}", s.fall.fallen, drift, s.base_pose.translation.vector.z);
    }
}
