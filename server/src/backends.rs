//! Which robot a server drives: the simulator, or a real H1_2 over Unitree's DDS interface. The
//! one place that knows both backends; everything above it sees a [`Robot`].

use crate::robot::Robot;

/// Which robot a server drives.
#[derive(Clone, Debug, PartialEq)]
pub enum RobotChoice {
    /// The simulator (with ground truth, forces, pushes) on a physics engine.
    Simulated(crate::sim::Physics),
    /// A real H1_2 (or `fame virtual-h12`) over Unitree's DDS interface.
    Dds(crate::unitree::DdsConfig),
}

/// Opens the chosen robot (`seed` and `joint_model`: the simulator's).
pub fn open(choice: &RobotChoice, seed: u64, joint_model: &crate::model::JointModel) -> anyhow::Result<Box<dyn Robot>> {
    Ok(match choice {
        RobotChoice::Simulated(physics) => {
            let config = crate::sim::SimConfig { seed, joint_model: joint_model.clone(), ..Default::default() };
            let engine = physics.open(config)?;
            engine as Box<dyn Robot>
        }
        RobotChoice::Dds(config) => Box::new(crate::unitree::DdsRobot::connect(config)?),
    })
}
