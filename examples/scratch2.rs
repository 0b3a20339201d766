use fame::sim::{SimConfig, Simulator};
fn main() {
    for (iters, pgs) in [(1usize, 1usize), (1, 4), (2, 1)] {
        let mut sim = Simulator::h12(SimConfig { solver_iterations: iters, ..Default::default() }).unwrap();
        let t0 = std::time::Instant::now();
        let mut fall_t = None;
        for _ in 0..500 { sim.step(); let s = sim.state(); if fall_t.is_none() && s.base_pose.translation.vector.z < 0.6 { fall_t = Some(s.time_s); } }
        println!("iters {iters} pgs {pgs}: {:.1} us/step fall at {:?}", t0.elapsed().as_secs_f64() / 500.0 * 1e6, fall_t);
    }
}
