//! The seam between the simulated H12 and the physics engine behind it. Everything that runs
//! the robot in simulation (the simulator robot of `serve`, the training environment, the
//! evaluation and the probes) reaches the engine through [`PhysicsEngine`]: step, state, hand
//! forces, pushes, snapshot/restore and randomization. rapier ([`crate::sim::Simulator`]) is the
//! default; MuJoCo (cargo feature `mujoco`) implements the same trait; [`Physics`] picks one.

use std::any::Any;
use std::sync::Arc;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use super::{FallStatus, JointCommand, Randomization, SimConfig, SimState, Simulator};
use crate::model::RobotModel;
use crate::robot::{GroundTruth, Robot, RobotView, SimulatedRobot};

/// Which physics engine simulates the robot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Physics {
    /// rapier3d (f64), embedded: the robot as one reduced-coordinate multibody.
    #[default]
    Rapier,
    /// MuJoCo 3.17 (the C library, behind the cargo feature `mujoco`), on an MJCF the project
    /// writes from its own model ([`super::mjcf`]).
    Mujoco,
}

/// The MuJoCo release the `mujoco` feature is built for (mujoco-rs 7.0.0+mj-3.17.0).
pub const MUJOCO_VERSION: &str = "3.17.0";

/// Why an engine could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The robot model or its tables are inconsistent.
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    #[error(
        "this fame was built without MuJoCo: build it with `export MUJOCO_DYNAMIC_LINK_DIR=$(bash tools/mujoco-lib.sh)` \
         and `cargo build --release --features mujoco` (docs/guide/mujoco.md)"
    )]
    /// `--physics mujoco` in a build without the `mujoco` feature.
    NotBuilt,
    /// MuJoCo refused the model, or the library is not the release the bindings were made for.
    #[error("MuJoCo: {0}")]
    Mujoco(String),
}

impl Physics {
    /// The engine's name as the command line and the reports write it.
    pub fn name(self) -> &'static str {
        match self {
            Physics::Rapier => "rapier",
            Physics::Mujoco => "mujoco",
        }
    }

    /// Whether this build can open the engine (MuJoCo needs the `mujoco` feature).
    pub fn available(self) -> bool {
        match self {
            Physics::Rapier => true,
            Physics::Mujoco => cfg!(feature = "mujoco"),
        }
    }

    /// `Ok` where this build can open the engine, else the error that says how to get it.
    pub fn require(self) -> Result<(), EngineError> {
        if self.available() { Ok(()) } else { Err(EngineError::NotBuilt) }
    }

    /// The project's H12 on this engine with `config`, in the default pose.
    pub fn open(self, config: SimConfig) -> Result<Box<dyn PhysicsEngine>, EngineError> {
        match self {
            Physics::Rapier => Ok(Box::new(Simulator::h12(config)?)),
            #[cfg(feature = "mujoco")]
            Physics::Mujoco => Ok(Box::new(super::mujoco::MujocoSim::h12(config)?)),
            #[cfg(not(feature = "mujoco"))]
            Physics::Mujoco => Err(EngineError::NotBuilt),
        }
    }
}

/// A full copy of an engine's dynamic state, to go back to ([`PhysicsEngine::restore_state`]); only
/// the engine that took it can read it.
#[derive(Clone)]
pub struct EngineSnapshot(Arc<dyn Any + Send + Sync>);

impl EngineSnapshot {
    /// Wraps an engine's own snapshot type.
    pub fn new<T: Any + Send + Sync>(state: T) -> EngineSnapshot {
        EngineSnapshot(Arc::new(state))
    }

    /// The engine's own snapshot, if this is one of `T`.
    pub fn get<T: Any>(&self) -> Option<&T> {
        self.0.downcast_ref()
    }
}

/// A physics engine simulating the H12, as the robot interface sees it ([`Robot`],
/// [`SimulatedRobot`]) and with what training and evaluation need beyond it. Units SI, joints in
/// motor order, frames as in [`SimState`].
pub trait PhysicsEngine: Robot + SimulatedRobot + Send {
    /// The engine's name as the command line writes it.
    fn physics(&self) -> Physics;
    /// The robot model simulated.
    fn model(&self) -> &RobotModel;
    /// The configuration it was built with (the joint model as last set).
    fn config(&self) -> &SimConfig;
    /// Simulated time since the last reset, s.
    fn time_s(&self) -> f64;
    /// The command the motors follow from now on, or after the randomized control delay.
    fn set_command(&mut self, command: JointCommand);
    /// The command being followed now.
    fn current_command(&self) -> &JointCommand;
    /// One physics step ([`SimConfig::physics_dt_s`]).
    fn step(&mut self);
    /// One control period: [`super::DECIMATION`] physics steps.
    fn step_control(&mut self) {
        for _ in 0..super::DECIMATION {
            self.step();
        }
    }
    /// The sensors (with their configured noise, drawn anew each call) and the ground truth.
    fn sim_state(&mut self) -> SimState;
    /// The evaluation's definition of fallen, now.
    fn fall_status(&self) -> FallStatus;
    /// Pose of a model body in the world.
    fn body_pose(&self, body: usize) -> Isometry3<f64>;
    /// World velocity of a point fixed to a model body (given in the body frame) and the body's
    /// angular velocity.
    fn body_velocity(&self, body: usize, point_in_body: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>);
    /// The torso's world orientation (noiseless).
    fn torso_orientation(&self) -> UnitQuaternion<f64>;
    /// The domain randomization in force.
    fn randomization(&self) -> &Randomization;
    /// Installs domain randomization; physical properties take effect now.
    fn set_randomization(&mut self, randomization: Randomization);
    /// The joints' rotor inertia, damping and friction from now on, resets included.
    fn set_joint_model(&mut self, joint_model: crate::model::JointModel);
    /// Puts the robot at `world_from_base` with joint angles `q`, at rest.
    fn set_configuration(&mut self, world_from_base: &Isometry3<f64>, q: &[f64]);
    /// Back to the state right after construction, or to a given configuration after that.
    fn reset(&mut self, configuration: Option<(&Isometry3<f64>, &[f64])>);
    /// A full copy of the dynamic state, for [`PhysicsEngine::restore_state`].
    fn snapshot_state(&self) -> EngineSnapshot;
    /// Back to `snapshot`; one taken by another engine is refused.
    fn restore_state(&mut self, snapshot: &EngineSnapshot) -> Result<(), String>;
    /// The ground truth of state `s` (taken of this engine now), as the UI and Rerun show it.
    fn truth_of(&self, s: &SimState) -> GroundTruth;
    /// How far joints held by constraints are from perfect revolute joints (m between their
    /// frames, rad off their axes); zero where every joint is exact by construction.
    fn joint_constraint_error(&self) -> (f64, f64) {
        (0.0, 0.0)
    }
    /// What the UI and Rerun draw: the bodies now, with the truth of `s`.
    fn view_of(&self, s: &SimState) -> RobotView {
        let truth = self.truth_of(s);
        RobotView {
            bodies: truth.body_poses.clone(),
            hand_points_world_m: truth.hand_points_world_m,
            truth: Some(truth),
        }
    }
}

/// rapier behind the seam (the inherent methods of [`Simulator`]).
impl PhysicsEngine for Simulator {
    fn physics(&self) -> Physics {
        Physics::Rapier
    }
    fn model(&self) -> &RobotModel {
        Simulator::model(self)
    }
    fn config(&self) -> &SimConfig {
        Simulator::config(self)
    }
    fn time_s(&self) -> f64 {
        Simulator::time_s(self)
    }
    fn set_command(&mut self, command: JointCommand) {
        Simulator::set_command(self, command)
    }
    fn current_command(&self) -> &JointCommand {
        Simulator::command(self)
    }
    fn step(&mut self) {
        Simulator::step(self)
    }
    fn step_control(&mut self) {
        Simulator::step_control(self)
    }
    fn sim_state(&mut self) -> SimState {
        Simulator::state(self)
    }
    fn fall_status(&self) -> FallStatus {
        Simulator::fall_status(self)
    }
    fn body_pose(&self, body: usize) -> Isometry3<f64> {
        Simulator::body_pose(self, body)
    }
    fn body_velocity(&self, body: usize, point_in_body: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        Simulator::body_velocity(self, body, point_in_body)
    }
    fn torso_orientation(&self) -> UnitQuaternion<f64> {
        Simulator::torso_orientation(self)
    }
    fn randomization(&self) -> &Randomization {
        Simulator::randomization(self)
    }
    fn set_randomization(&mut self, randomization: Randomization) {
        Simulator::set_randomization(self, randomization)
    }
    fn set_joint_model(&mut self, joint_model: crate::model::JointModel) {
        Simulator::set_joint_model(self, joint_model)
    }
    fn set_configuration(&mut self, world_from_base: &Isometry3<f64>, q: &[f64]) {
        Simulator::set_configuration(self, world_from_base, q)
    }
    fn reset(&mut self, configuration: Option<(&Isometry3<f64>, &[f64])>) {
        Simulator::reset(self, configuration)
    }
    fn snapshot_state(&self) -> EngineSnapshot {
        EngineSnapshot::new(Simulator::snapshot(self))
    }
    fn restore_state(&mut self, snapshot: &EngineSnapshot) -> Result<(), String> {
        let own = snapshot.get::<super::Snapshot>().ok_or("a snapshot of another physics engine")?;
        Simulator::restore(self, own);
        Ok(())
    }
    fn truth_of(&self, s: &SimState) -> GroundTruth {
        Simulator::truth_of(self, s)
    }
    fn joint_constraint_error(&self) -> (f64, f64) {
        self.waist_joint_error()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Through the seam the engine steps, snapshots and restores as the simulator itself does.
    #[test]
    fn rapier_behind_the_seam_restores_a_snapshot_exactly() {
        let mut engine = Physics::Rapier.open(SimConfig::default()).unwrap();
        assert_eq!(engine.physics().name(), "rapier");
        engine.step_control();
        let start = engine.snapshot_state();
        let before = engine.sim_state();
        engine.set_hand_forces([Vector3::new(0.0, 0.0, -30.0), Vector3::zeros()]);
        for _ in 0..10 {
            engine.step_control();
        }
        assert!((engine.time_s() - before.measured.time_s - 0.2).abs() < 1e-9);
        engine.restore_state(&start).unwrap();
        assert_eq!(engine.sim_state(), before);
        assert!(engine.restore_state(&EngineSnapshot::new(3u8)).is_err());
    }
}
