//! FAME on the Unitree H1_2: the robot model, its rigid-body dynamics, the hand-force estimator
//! and hand IK, and (growing) the simulator, policies, control loop, server and tools.
//!
//! Data flows top to bottom: [`model`] (the description) → [`dynamics`] (kinematics, Jacobians,
//! RNEA) → [`estimator`] (hand forces from joint torques) and [`ik`] (hand targets → arm angles).
//! The simulator ([`sim`], on rapier or MuJoCo) and a real H1_2 ([`unitree`]) are both a
//! [`robot::Robot`]; [`control`] and [`policy`] drive it, [`eval`] and [`train`] run it many
//! times, [`serve`] puts it in a browser.

#![warn(missing_docs)]

pub mod backends;
pub mod bench;
pub mod closed_loop;
pub mod control;
pub mod curriculum;
pub mod dynamics;
pub mod estimator;
pub mod eval;
pub mod identify;
pub mod ik;
pub mod model;
pub mod plots;
pub mod policy;
pub mod rerun_log;
pub mod robot;
pub mod serve;
pub mod sim;
pub mod statics;
pub mod train;
pub mod unitree;
