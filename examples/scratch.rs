use fame::model::{JointTables, urdf};
use fame::sim::{SimConfig, Simulator};
fn main() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let arms: Vec<usize> = tables
        .groups
        .left_arm
        .iter()
        .chain(&tables.groups.right_arm)
        .copied()
        .collect();
    let mut sim = Simulator::h12(SimConfig {
        fixed_base: true,
        initial_base: Some(nalgebra::Isometry3::translation(0.0, 0.0, 1.6)),
        ..Default::default()
    })
    .unwrap();
    for k in 0..400u64 {
        if k % 50 == 0 {
            let to_upper = (k / 50) % 2 == 0;
            let c = sim.command_mut();
            for &j in &arms {
                let l = &model.joints[j].limits;
                c.q_target_rad[j] = if to_upper { l.upper_rad } else { l.lower_rad };
            }
        }
        sim.step();
        let s = sim.state();
        for (j, jt) in model.joints.iter().enumerate() {
            let beyond = (jt.limits.lower_rad - s.q_rad[j]).max(s.q_rad[j] - jt.limits.upper_rad);
            if beyond > 0.03 {
                println!(
                    "k {k} joint {} beyond {beyond:.3} dq {:.2} tau {:.2}",
                    jt.name, s.dq_radps[j], s.tau_applied_nm[j]
                );
            }
        }
    }
}
