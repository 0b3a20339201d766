use fame::dynamics::{self, Data};
use fame::model::{JointTables, urdf};
use fame::sim::{SimConfig, Simulator, JointCommand};
use nalgebra::{Isometry3, Vector3};

fn main() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let mut sim = Simulator::h12(SimConfig { fixed_base: true, ..Default::default() }).unwrap();
    let base = Isometry3::translation(0.0, 0.0, 1.2);
    let q: Vec<f64> = model.joints.iter().enumerate().map(|(i, j)| (j.limits.lower_rad + j.limits.upper_rad) * 0.5 + 0.1 * (i as f64).sin()).collect();
    sim.set_configuration(&base, &q);
    let mut data = Data::new(model);
    dynamics::forward_kinematics(model, &mut data, &sim.body_pose(0), &q);
    let mut worst = 0.0f64;
    for b in 0..model.bodies.len() {
        let d = (sim.body_pose(b).translation.vector - data.world_from_body[b].translation.vector).norm();
        let r = sim.body_pose(b).rotation.angle_to(&data.world_from_body[b].rotation);
        worst = worst.max(d).max(r);
    }
    let st = sim.state();
    let qerr = st.q_rad.iter().zip(&q).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    println!("fk worst {worst:e}, q err {qerr:e}, base {:?}", sim.body_pose(0).translation.vector);
    // hold default with fixed base
    let q0 = tables.default_pose();
    sim.reset(Some((&base, &q0)));
    sim.set_command(JointCommand::default_pose(tables));
    let t0 = std::time::Instant::now();
    for _ in 0..400 { sim.step(); }
    println!("400 fixed steps: {:?}", t0.elapsed());
    let st = sim.state();
    let g = dynamics::gravity_torques(model, &mut data, &st.base_pose, &st.q_rad, &Vector3::new(0.0, 0.0, -9.81)).clone();
    for j in [3, 4, 13, 16, 19, 24] {
        println!("joint {j}: q-q0 {:+.5} tau {:+.4} tau_g {:+.4} sag pred {:+.5} dq {:+.2e}", st.q_rad[j]-q0[j], st.tau_applied_nm[j], g[6+j], -g[6+j]/sim.command().kp[j], st.dq_radps[j]);
    }
    // free standing fall
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    // put soles on the ground: find foot height
    let st = sim.state();
    println!("init base z {:.4}", st.base_pose.translation.vector.z);
    let t0 = std::time::Instant::now();
    for k in 0..600 {
        sim.step();
        if k % 40 == 0 {
            let st = sim.state();
            println!("t {:.2} z {:.3} x {:.3} feet {:.0} {:.0} fall {:?}", st.time_s, st.base_pose.translation.vector.z, st.base_pose.translation.vector.x, st.foot_forces_world_n[0].z, st.foot_forces_world_n[1].z, st.fall.reason);
        }
    }
    println!("600 free steps {:?}", t0.elapsed());
}
