//! `fame virtual-h12`: the simulator behind Unitree's DDS interface, for `fame serve --robot dds`.

use anyhow::Result;

#[allow(clippy::too_many_arguments)]
pub fn run(
    domain: u16,
    iface: String,
    duration: Option<f64>,
    hand_forces: Option<Vec<f64>>,
    seed: u64,
    gantry: String,
    joint_model: fame::model::JointModel,
    physics: fame::sim::Physics,
) -> Result<()> {
    physics.require()?;
    let f = hand_forces.unwrap_or_else(|| vec![0.0; 6]);
    let options = fame::unitree::virtual_h12::VirtualOptions {
        dds: fame::unitree::DdsConfig { domain, interface: Some(iface.clone()) },
        duration_s: duration,
        hand_forces_n: [[f[0], f[1], f[2]], [f[3], f[4], f[5]]],
        seed,
        joint_model,
        physics,
        gantry: match gantry.as_str() {
            "off" => fame::unitree::virtual_h12::Gantry::Off,
            "fixed" => fame::unitree::virtual_h12::Gantry::Fixed,
            _ => fame::unitree::virtual_h12::Gantry::UntilRunning,
        },
    };
    eprintln!(
        "fame virtual-h12: rt/lowstate at 500 Hz on domain {domain}, {iface}{}",
        match options.gantry {
            fame::unitree::virtual_h12::Gantry::UntilRunning =>
                "; the robot hangs in its gantry until the controller runs",
            fame::unitree::virtual_h12::Gantry::Fixed => "; the pelvis is fixed in the air",
            fame::unitree::virtual_h12::Gantry::Off => "",
        }
    );
    let report = fame::unitree::virtual_h12::run(&options)?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
