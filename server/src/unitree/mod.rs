//! The real H1_2 through Unitree's SDK2 interface: the "hg" low-level messages over DDS
//! (`rt/lowstate` from the robot, `rt/lowcmd` to it), with a pure-Rust DDS (rustdds).
//!
//! - [`messages`]: LowCmd_/LowState_ as in Unitree's IDL, and their CRC.
//! - [`dds`]: the two topics on a DDS domain and network interface.
//! - [`safety`]: the state machine between the controller and the motors.
//! - [`client`]: [`DdsRobot`], a [`crate::robot::Robot`] that drives a real (or virtual) H1_2.
//! - [`virtual_h12`]: the simulator behind the same interface, as Unitree's MuJoCo bridge does.

pub mod client;
pub mod dds;
pub mod messages;
pub mod safety;
pub mod virtual_h12;

pub use client::DdsRobot;
pub use dds::DdsConfig;
