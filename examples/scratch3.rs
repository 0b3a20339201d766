use fame::sim::{SimConfig, Simulator};
fn main() {
    let mut sim = Simulator::h12(SimConfig { solver_iterations: 1, ..Default::default() }).unwrap();
    for _ in 0..3000 { sim.step(); }
}
