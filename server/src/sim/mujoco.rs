//! The simulated H12 on MuJoCo 3.17 (cargo feature `mujoco`), behind the same seam as rapier
//! ([`PhysicsEngine`]): the project's own model written as MJCF ([`crate::sim::mjcf`]), the shared
//! motor law ([`crate::sim::actuation`]) applied as generalized forces (`qfrc_applied`; MuJoCo's own
//! actuators, damping and friction loss stay unused), hand forces as body wrenches
//! (`xfrc_applied`), the same sensors, noise, fall detector and domain randomization.
//!
//! Each physics step runs `mj_step2` (constraint solve and integration, with the torques of the
//! state it starts from), reads the contact forces of that solve, then `mj_step1` (kinematics
//! and velocities at the new state): so everything read between two steps (body poses, joint
//! state, IMU) is current, and the contact forces are those of the step just taken, as rapier's.
//!
//! What MuJoCo does not model as rapier does: restitution (MuJoCo's contacts are soft and
//! inelastic; the randomization's restitution draw is not applied, see docs/guide/mujoco.md),
//! and the joint limits, which MuJoCo holds with a soft constraint. A divergence (MuJoCo's
//! bad-acceleration warning, after which it resets its own state) is reported as a fall,
//! [`FallReason::SimulationDiverged`].

use std::sync::Once;

use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::MjtNum;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand::rngs::SmallRng;

use super::actuation::Motors;
use super::engine::{EngineError, EngineSnapshot, MUJOCO_VERSION, Physics, PhysicsEngine};
use super::sensors::{self, FallReason, FallStatus, SensorMemory, SimState};
use super::{JointCommand, Randomization, SimConfig, measured_with_noise, standing_base};
use crate::model::{JointModel, JointTables, ModelError, RobotModel};
use crate::robot::{GroundTruth, Robot, RobotState, SimulatedRobot};

/// What the steps need of MuJoCo's numbering: per model body its MuJoCo body, per model joint
/// its position and velocity addresses.
#[derive(Clone, Debug)]
struct Layout {
    bodies: Vec<usize>,
    qpos: Vec<usize>,
    dofs: Vec<usize>,
    /// Model body of each MuJoCo geom (`None`: the ground).
    geom_body: Vec<Option<usize>>,
    /// Which foot a model body is (left 0, right 1), if any.
    foot_of_body: Vec<Option<usize>>,
    torso_body: usize,
    /// Whether the pelvis hangs fixed (no free joint).
    fixed_base: bool,
}

/// What a step's contact solve left: the feet's ground reaction forces and centres of pressure,
/// and whether anything but a foot touches the ground.
#[derive(Clone, Debug, Default, PartialEq)]
struct ContactReading {
    foot_forces_world_n: [Vector3<f64>; 2],
    foot_cops_world_m: [Option<Vector3<f64>>; 2],
    non_foot_contact: bool,
}

/// The physical parameters randomization and the joint model change in MuJoCo's model.
#[derive(Clone, Debug, PartialEq)]
struct ModelParameters {
    body_mass: Vec<f64>,
    body_inertia: Vec<[f64; 3]>,
    body_ipos: Vec<[f64; 3]>,
    geom_friction: Vec<f64>,
    dof_armature: Vec<f64>,
    /// Where a pelvis hanging fixed is welded (the first body's placement in the world).
    pelvis_pos: [f64; 3],
    pelvis_quat: [f64; 4],
}

/// A full copy of a MuJoCo simulator's state.
#[derive(Clone)]
pub struct Snapshot {
    /// Whose layout the state has: a gantry's model (no free joint) or a free one.
    fixed_base: bool,
    state: Box<[MjtNum]>,
    parameters: ModelParameters,
    sensors: SensorMemory,
    contacts: ContactReading,
    time_s: f64,
    steps: u64,
    motors: Motors,
    hand_forces_world_n: [Vector3<f64>; 2],
    rng: SmallRng,
    diverged: bool,
}

/// Everything MuJoCo integrates, warm start included: a restore goes on bit for bit.
const STATE: u32 = MjtState::mjSTATE_INTEGRATION as u32;

/// The simulated H12 on MuJoCo (see the module's notes).
pub struct MujocoSim {
    model: RobotModel,
    config: SimConfig,
    data: MjData<Box<MjModel>>,
    layout: Layout,
    /// The parameters as the model was written (randomization scales these).
    nominal: ModelParameters,
    randomization: Randomization,
    motors: Motors,
    hand_forces_world_n: [Vector3<f64>; 2],
    hand_frames: [usize; 2],
    sensors: SensorMemory,
    contacts: ContactReading,
    time_s: f64,
    steps: u64,
    rng: SmallRng,
    diverged: bool,
    initial: Option<Box<Snapshot>>,
    gravity: Vector3<f64>,
}

/// MuJoCo's log to the console only (no MUJOCO_LOG.TXT in the working folder), set once.
fn quiet_log_file() {
    static ONCE: Once = Once::new();
    // SAFETY: called before this process's first MuJoCo model is made, once.
    ONCE.call_once(|| unsafe { set_log_config(log_config().with_logto_file(false)) });
}

/// The linked library is the one the bindings were made for.
pub fn check_library() -> Result<(), EngineError> {
    let linked = mujoco_rs::mujoco_version();
    if linked == MUJOCO_VERSION {
        Ok(())
    } else {
        Err(EngineError::Mujoco(format!(
            "the MuJoCo library loaded is {linked}, this fame was built for {MUJOCO_VERSION} (tools/mujoco-lib.sh)"
        )))
    }
}

fn to_isometry(position: &[f64; 3], quaternion: &[f64; 4]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(position[0], position[1], position[2]),
        UnitQuaternion::new_normalize(Quaternion::new(quaternion[0], quaternion[1], quaternion[2], quaternion[3])),
    )
}

impl MujocoSim {
    /// The project's H12 on MuJoCo with `config`, in the default pose.
    pub fn h12(config: SimConfig) -> Result<MujocoSim, EngineError> {
        MujocoSim::new(crate::model::urdf::h12().clone(), JointTables::h12(), config)
    }

    /// `model` with its joint tables under `config`, in the default pose; a library of another
    /// release or a model MuJoCo refuses is an error.
    pub fn new(model: RobotModel, tables: &JointTables, config: SimConfig) -> Result<MujocoSim, EngineError> {
        check_library()?;
        quiet_log_file();
        tables.check_against(&model)?;
        if config.joint_model.joints.len() != model.nq() {
            return Err(EngineError::Mujoco(format!(
                "the joint model `{}` is not this robot's",
                config.joint_model.name
            )));
        }
        let q0 = tables.default_pose();
        let base = config.initial_base.unwrap_or_else(|| standing_base(&model, &q0, 0.0));
        let xml = super::mjcf::write(&model, &config, &base);
        let mj_model = MjModel::from_xml_string(&xml).map_err(|e| EngineError::Mujoco(e.to_string()))?;
        let layout = Layout::of(&model, &mj_model, config.fixed_base)?;
        let data = MjData::new(Box::new(mj_model));
        let nominal = ModelParameters::read(data.model());
        let frame = |name: &String| model.frame_index(name).ok_or_else(|| ModelError::MissingFrame(name.clone()));
        let hand_frames = [frame(&tables.frames.left_hand)?, frame(&tables.frames.right_hand)?];
        let imu = model.frame(&tables.frames.imu)?.clone();
        let nq = model.nq();
        let mut sim = MujocoSim {
            sensors: SensorMemory::new(imu),
            data,
            layout,
            nominal,
            randomization: Randomization::none(nq),
            motors: Motors::new(JointCommand::default_pose(tables)),
            hand_forces_world_n: [Vector3::zeros(); 2],
            hand_frames,
            contacts: ContactReading::default(),
            time_s: 0.0,
            steps: 0,
            rng: SmallRng::seed_from_u64(config.seed),
            diverged: false,
            initial: None,
            gravity: Vector3::new(0.0, 0.0, -crate::model::STANDARD_GRAVITY_MPS2),
            model,
            config,
        };
        sim.set_configuration(&base, &q0);
        sim.refresh_sensors();
        sim.initial = Some(Box::new(sim.snapshot()));
        Ok(sim)
    }

    /// The MJCF this simulator was made from (for `fame sim-check` and the tests).
    pub fn mjcf(model: &RobotModel, config: &SimConfig) -> String {
        let q0 = JointTables::h12().default_pose();
        let base = config.initial_base.unwrap_or_else(|| standing_base(model, &q0, 0.0));
        super::mjcf::write(model, config, &base)
    }

    fn joint_state(&self) -> (Vec<f64>, Vec<f64>) {
        let (qpos, qvel) = (self.data.qpos(), self.data.qvel());
        (self.layout.qpos.iter().map(|&a| qpos[a]).collect(), self.layout.dofs.iter().map(|&a| qvel[a]).collect())
    }

    /// Pose of a model body in the world.
    pub fn body_pose(&self, body: usize) -> Isometry3<f64> {
        let id = self.layout.bodies[body];
        to_isometry(&self.data.xpos()[id], &self.data.xquat()[id])
    }

    /// World velocity of a point fixed to a model body (given in the body frame) and the body's
    /// angular velocity.
    pub fn body_velocity(&self, body: usize, point_in_body: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let id = self.layout.bodies[body];
        // [angular; linear] of the body frame's origin, world axes (XBODY: the body frame, not
        // the inertial frame that mjOBJ_BODY would mean).
        let v = self.data.object_velocity(MjtObjBase::mjOBJ_XBODY, id, false);
        let angular = Vector3::new(v[0], v[1], v[2]);
        let origin = Vector3::new(v[3], v[4], v[5]);
        let pose = self.body_pose(body);
        let offset = pose.rotation * point_in_body;
        (origin + angular.cross(&offset), angular)
    }

    fn refresh_sensors(&mut self) {
        let body = self.sensors.imu_body();
        let pose = self.body_pose(body);
        let (velocity, angular) = self.body_velocity(body, &self.sensors.imu_point_in_body());
        let (dt, gravity) = (self.config.physics_dt_s, self.gravity);
        self.sensors.update_with(&pose, velocity, angular, dt, &gravity);
    }

    /// The contact forces of the solve just done: per foot the sum and the centre of pressure.
    fn read_contacts(&self) -> ContactReading {
        let mut reading = ContactReading::default();
        let mut weighted = [Vector3::zeros(); 2];
        let mut normal_total = [0.0; 2];
        for (i, contact) in self.data.contact().iter().enumerate() {
            let (g1, g2) = (contact.geom[0] as usize, contact.geom[1] as usize);
            // A robot-ground pair (the only pairs the model lets collide): which side is the robot.
            let (body, robot_is_first) = match (self.layout.geom_body[g1], self.layout.geom_body[g2]) {
                (Some(b), None) => (b, true),
                (None, Some(b)) => (b, false),
                _ => continue,
            };
            let Some(foot) = self.layout.foot_of_body[body] else {
                reading.non_foot_contact = true;
                continue;
            };
            // Force in the contact frame (normal, two tangents): geom1 on geom2, the normal
            // pointing from geom1 to geom2.
            let f = self.data.contact_force(i);
            let frame = &contact.frame;
            let axis = |k: usize| Vector3::new(frame[3 * k], frame[3 * k + 1], frame[3 * k + 2]);
            let on_second = axis(0) * f[0] + axis(1) * f[1] + axis(2) * f[2];
            reading.foot_forces_world_n[foot] += if robot_is_first { -on_second } else { on_second };
            let normal = f[0].max(0.0);
            weighted[foot] += Vector3::from(contact.pos) * normal;
            normal_total[foot] += normal;
        }
        for foot in 0..2 {
            if normal_total[foot] > 1e-9 {
                reading.foot_cops_world_m[foot] = Some(weighted[foot] / normal_total[foot]);
            }
        }
        reading
    }

    /// One physics step: the motors' torques from the command, hand forces, integrate, sensors.
    pub fn step(&mut self) {
        let (q, dq) = self.joint_state();
        self.motors.torques(
            &self.model,
            &self.config.joint_model,
            &self.randomization,
            self.config.torque_speed_limit,
            &q,
            &dq,
            self.steps,
            &mut self.rng,
        );
        {
            let dofs = &self.layout.dofs;
            let qfrc = self.data.qfrc_applied_mut();
            qfrc.fill(0.0);
            for (j, tau) in self.motors.tau_link_nm().iter().enumerate() {
                qfrc[dofs[j]] = *tau;
            }
        }
        self.apply_hand_forces();
        // MuJoCo resets its own state when an acceleration, position or velocity goes bad, and
        // raises the matching warning: counted from zero each step, so a second divergence after
        // a reset is seen as well.
        let warnings = [MjtWarning::mjWARN_BADQACC, MjtWarning::mjWARN_BADQPOS, MjtWarning::mjWARN_BADQVEL];
        for w in warnings {
            self.data.warning_mut()[w as usize].number = 0;
        }
        self.data.step2();
        self.contacts = self.read_contacts();
        self.data.step1();
        if warnings.iter().any(|&w| self.data.warning()[w as usize].number > 0) {
            self.diverged = true;
        }
        self.time_s += self.config.physics_dt_s;
        self.steps += 1;
        self.refresh_sensors();
    }

    /// The hand forces as wrenches about each hand body's centre of mass (where MuJoCo applies
    /// `xfrc_applied`): the force, and its moment from the hand point.
    fn apply_hand_forces(&mut self) {
        // (Two hands, no allocation: this runs every physics step.)
        let hands = [0, 1].map(|h| {
            let frame = &self.model.frames[self.hand_frames[h]];
            let point = self.body_pose(frame.body) * Point3::from(frame.placement.translation.vector);
            let id = self.layout.bodies[frame.body];
            (id, point.coords, self.hand_forces_world_n[h], Vector3::from(self.data.xipos()[id]))
        });
        let wrenches = self.data.xfrc_applied_mut();
        for (id, _, _, _) in &hands {
            wrenches[*id] = [0.0; 6];
        }
        for (id, point, force, centre) in &hands {
            let moment = (point - centre).cross(force);
            let w = &mut wrenches[*id];
            for k in 0..3 {
                w[k] += force[k];
                w[3 + k] += moment[k];
            }
        }
    }

    /// Puts the robot at `world_from_base` with joint angles `q`, at rest.
    pub fn set_configuration(&mut self, world_from_base: &Isometry3<f64>, q: &[f64]) {
        let (t, r) = (world_from_base.translation.vector, world_from_base.rotation);
        if self.layout.fixed_base {
            // A hanging pelvis is welded to the world where the model says: move it there.
            let pelvis = self.layout.bodies[0];
            // SAFETY: values only, no size changes.
            let model = unsafe { self.data.model_mut() };
            model.body_pos_mut()[pelvis] = [t.x, t.y, t.z];
            model.body_quat_mut()[pelvis] = [r.w, r.i, r.j, r.k];
        } else {
            let qpos = self.data.qpos_mut();
            qpos[..7].copy_from_slice(&[t.x, t.y, t.z, r.w, r.i, r.j, r.k]);
        }
        for (j, &a) in self.layout.qpos.iter().enumerate() {
            self.data.qpos_mut()[a] = q[j];
        }
        self.data.qvel_mut().fill(0.0);
        self.data.qacc_warmstart_mut().fill(0.0);
        self.data.step1();
        self.contacts = ContactReading::default();
        // (As rapier's: the IMU reads the new configuration from the next step, or from `reset`.)
        self.sensors.forget_velocity();
    }

    /// A full copy of the dynamic state and of the physical parameters, to [`MujocoSim::restore`].
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            fixed_base: self.layout.fixed_base,
            state: self.data.state(STATE),
            parameters: ModelParameters::read(self.data.model()),
            sensors: self.sensors.clone(),
            contacts: self.contacts.clone(),
            time_s: self.time_s,
            steps: self.steps,
            motors: self.motors.clone(),
            hand_forces_world_n: self.hand_forces_world_n,
            rng: self.rng.clone(),
            diverged: self.diverged,
        }
    }

    /// Back to `snapshot` (the joint model's armature stays the current one).
    pub fn restore(&mut self, snapshot: &Snapshot) {
        // The snapshot's masses and friction, with this simulator's joint model's armature.
        let mut parameters = snapshot.parameters.clone();
        for (j, &dof) in self.layout.dofs.iter().enumerate() {
            parameters.dof_armature[dof] = self.config.joint_model.joints[j].armature_kgm2;
        }
        self.write_parameters(&parameters);
        self.data.set_state(&snapshot.state, STATE).expect("a snapshot of this model");
        // What the step after the snapshot started from: kinematics and velocities at its state.
        self.data.step1();
        self.sensors.clone_from(&snapshot.sensors);
        self.contacts.clone_from(&snapshot.contacts);
        self.time_s = snapshot.time_s;
        self.steps = snapshot.steps;
        self.motors.clone_from(&snapshot.motors);
        self.hand_forces_world_n = snapshot.hand_forces_world_n;
        self.rng = snapshot.rng.clone();
        self.diverged = snapshot.diverged;
    }

    /// Writes changed physical parameters into MuJoCo's model and lets it derive its constants
    /// again (`mj_setConst`), the dynamic state kept aside meanwhile.
    fn write_parameters(&mut self, parameters: &ModelParameters) {
        if ModelParameters::read(self.data.model()) == *parameters {
            return;
        }
        let kept = self.data.state(STATE);
        {
            // SAFETY: values only, no size changes.
            let model = unsafe { self.data.model_mut() };
            model.body_mass_mut().copy_from_slice(&parameters.body_mass);
            model.body_inertia_mut().copy_from_slice(&parameters.body_inertia);
            model.body_ipos_mut().copy_from_slice(&parameters.body_ipos);
            for (friction, &sliding) in model.geom_friction_mut().iter_mut().zip(&parameters.geom_friction) {
                friction[0] = sliding;
            }
            model.dof_armature_mut().copy_from_slice(&parameters.dof_armature);
            model.body_pos_mut()[1] = parameters.pelvis_pos;
            model.body_quat_mut()[1] = parameters.pelvis_quat;
        }
        self.data.set_const();
        self.data.set_state(&kept, STATE).expect("the state just read");
        self.data.step1();
    }

    /// Installs domain randomization; physical properties take effect now. Restitution is not
    /// applied (MuJoCo's contacts have none; see the module's notes).
    pub fn set_randomization(&mut self, randomization: Randomization) {
        let mut parameters = ModelParameters::read(self.data.model());
        for index in 0..self.model.bodies.len() {
            let id = self.layout.bodies[index];
            let scale = randomization.link_mass_scale.get(index).copied().unwrap_or(1.0);
            let nominal_mass = self.nominal.body_mass[id];
            let mut mass = nominal_mass * scale;
            parameters.body_inertia[id] = self.nominal.body_inertia[id].map(|i| i * scale);
            parameters.body_ipos[id] = self.nominal.body_ipos[id];
            if index == self.layout.torso_body {
                // Payload and displacement act on the torso, as in rapier (`Randomization::torso_load`).
                let payload = randomization.payload_kg.max(-0.5 * mass);
                let total = mass + payload;
                let shift = randomization.body_displacement_m * (mass.max(0.0) / total.max(1e-6));
                for k in 0..3 {
                    parameters.body_ipos[id][k] += shift[k];
                }
                mass = total;
            }
            parameters.body_mass[id] = mass;
        }
        let friction = randomization.friction.unwrap_or(self.config.friction);
        parameters.geom_friction.iter_mut().for_each(|f| *f = friction);
        self.write_parameters(&parameters);
        self.randomization = randomization;
    }

    /// The joints' rotor inertia, damping and friction from now on, resets included.
    pub fn set_joint_model(&mut self, joint_model: JointModel) {
        assert_eq!(
            joint_model.joints.len(),
            self.model.nq(),
            "the joint model `{}` is not this robot's",
            joint_model.name
        );
        let mut parameters = ModelParameters::read(self.data.model());
        for (j, &dof) in self.layout.dofs.iter().enumerate() {
            parameters.dof_armature[dof] = joint_model.joints[j].armature_kgm2;
        }
        self.write_parameters(&parameters);
        self.config.joint_model = joint_model;
    }

    /// Back to the state right after construction, or to a given configuration after that.
    pub fn reset(&mut self, configuration: Option<(&Isometry3<f64>, &[f64])>) {
        let initial = self.initial.take().expect("initial snapshot");
        self.restore(&initial);
        self.initial = Some(initial);
        if let Some((base, q)) = configuration {
            self.set_configuration(base, q);
            self.refresh_sensors();
        }
    }

    /// The evaluation's definition of fallen (and a divergence counts as one).
    pub fn fall_status(&self) -> FallStatus {
        if self.diverged {
            return FallStatus { fallen: true, reason: Some(FallReason::SimulationDiverged) };
        }
        let base = self.body_pose(0);
        let torso_up = self.body_pose(self.layout.torso_body).rotation * Vector3::z();
        sensors::fall_status(base.translation.vector.z, torso_up, self.contacts.non_foot_contact)
    }

    /// The sensors (their noise drawn anew each call) and the ground truth after the last step.
    pub fn state(&mut self) -> SimState {
        let (q, dq) = self.joint_state();
        let (tau_measured, dq_measured, imu) =
            measured_with_noise(&self.config, &mut self.rng, self.motors.tau_nm(), &dq, self.sensors.imu);
        let (base_linvel, base_angvel) = self.body_velocity(0, &Vector3::zeros());
        let hand_points = self.hand_frames.map(|f| {
            let frame = &self.model.frames[f];
            (self.body_pose(frame.body) * Point3::from(frame.placement.translation.vector)).coords
        });
        SimState {
            measured: RobotState {
                time_s: self.time_s,
                q_rad: q,
                dq_radps: dq_measured,
                tau_measured_nm: tau_measured,
                imu,
            },
            dq_true_radps: dq,
            tau_applied_nm: self.motors.tau_nm().to_vec(),
            base_pose: self.body_pose(0),
            base_linvel_world_mps: base_linvel,
            base_angvel_world_radps: base_angvel,
            foot_forces_world_n: self.contacts.foot_forces_world_n,
            hand_forces_world_n: self.hand_forces_world_n,
            hand_points_world_m: hand_points,
            fall: self.fall_status(),
        }
    }
}

impl Layout {
    fn of(model: &RobotModel, mj: &MjModel, fixed_base: bool) -> Result<Layout, EngineError> {
        let missing = |what: &str, name: &str| EngineError::Mujoco(format!("the MJCF lacks the {what} `{name}`"));
        let bodies = model
            .bodies
            .iter()
            .map(|b| mj.name_to_id(MjtObjBase::mjOBJ_BODY, &b.name).ok_or_else(|| missing("body", &b.name)))
            .collect::<Result<Vec<_>, _>>()?;
        let joints = model
            .joints
            .iter()
            .map(|j| mj.name_to_id(MjtObjBase::mjOBJ_JOINT, &j.name).ok_or_else(|| missing("joint", &j.name)))
            .collect::<Result<Vec<_>, _>>()?;
        let qpos = joints.iter().map(|&j| mj.jnt_qposadr()[j] as usize).collect();
        let dofs = joints.iter().map(|&j| mj.jnt_dofadr()[j] as usize).collect();
        let body_of_mj: Vec<Option<usize>> =
            (0..mj.nbody() as usize).map(|id| bodies.iter().position(|&b| b == id)).collect();
        let geom_body = mj.geom_bodyid().iter().map(|&b| body_of_mj[b as usize]).collect();
        let foot_of_body = model.bodies.iter().map(|b| super::FOOT_BODIES.iter().position(|f| *f == b.name)).collect();
        let torso_body = model.body_index(super::TORSO_BODY).unwrap_or(0);
        Ok(Layout { bodies, qpos, dofs, geom_body, foot_of_body, torso_body, fixed_base })
    }
}

impl ModelParameters {
    fn read(mj: &MjModel) -> ModelParameters {
        ModelParameters {
            body_mass: mj.body_mass().to_vec(),
            body_inertia: mj.body_inertia().to_vec(),
            body_ipos: mj.body_ipos().to_vec(),
            geom_friction: mj.geom_friction().iter().map(|f| f[0]).collect(),
            dof_armature: mj.dof_armature().to_vec(),
            pelvis_pos: mj.body_pos()[1],
            pelvis_quat: mj.body_quat()[1],
        }
    }
}

/// The simulator as a robot: a control period is [`super::DECIMATION`] physics steps.
impl Robot for MujocoSim {
    fn kind(&self) -> &'static str {
        "simulation"
    }

    fn state(&mut self) -> RobotState {
        MujocoSim::state(self).measured
    }

    fn command(&mut self, command: &JointCommand) {
        PhysicsEngine::set_command(self, command.clone());
    }

    fn advance(&mut self, on_sample: &mut dyn FnMut(&RobotState, f64)) {
        self.advance_part(1, on_sample)
    }

    fn splits_period(&self, parts: usize) -> bool {
        parts >= 1 && super::DECIMATION.is_multiple_of(parts)
    }

    fn advance_part(&mut self, parts: usize, on_sample: &mut dyn FnMut(&RobotState, f64)) {
        for _ in 0..super::DECIMATION / parts.max(1) {
            self.step();
            let after = MujocoSim::state(self).measured;
            on_sample(&after, self.config.physics_dt_s);
        }
    }

    fn simulated(&mut self) -> Option<&mut dyn SimulatedRobot> {
        Some(self)
    }
}

impl SimulatedRobot for MujocoSim {
    fn set_hand_forces(&mut self, forces_world_n: [Vector3<f64>; 2]) {
        self.hand_forces_world_n = forces_world_n;
    }

    fn hand_forces(&self) -> [Vector3<f64>; 2] {
        self.hand_forces_world_n
    }

    fn push(&mut self, delta_mps: Vector3<f64>) {
        if !self.layout.fixed_base {
            let qvel = self.data.qvel_mut();
            for k in 0..3 {
                qvel[k] += delta_mps[k];
            }
            self.data.step1();
        }
    }

    fn reset_standing(&mut self, q: &[f64]) {
        let base = standing_base(&self.model, q, 0.0);
        self.reset(Some((&base, q)));
    }

    fn truth(&mut self) -> GroundTruth {
        let s = MujocoSim::state(self);
        self.truth_of(&s)
    }
}

impl PhysicsEngine for MujocoSim {
    fn physics(&self) -> Physics {
        Physics::Mujoco
    }
    fn model(&self) -> &RobotModel {
        &self.model
    }
    fn config(&self) -> &SimConfig {
        &self.config
    }
    fn time_s(&self) -> f64 {
        self.time_s
    }
    fn set_command(&mut self, command: JointCommand) {
        self.motors.set_command(command, self.randomization.control_delay_steps, self.steps);
    }
    fn current_command(&self) -> &JointCommand {
        self.motors.command()
    }
    fn step(&mut self) {
        MujocoSim::step(self)
    }
    fn sim_state(&mut self) -> SimState {
        MujocoSim::state(self)
    }
    fn fall_status(&self) -> FallStatus {
        MujocoSim::fall_status(self)
    }
    fn body_pose(&self, body: usize) -> Isometry3<f64> {
        MujocoSim::body_pose(self, body)
    }
    fn body_velocity(&self, body: usize, point_in_body: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        MujocoSim::body_velocity(self, body, point_in_body)
    }
    fn torso_orientation(&self) -> UnitQuaternion<f64> {
        self.body_pose(self.layout.torso_body).rotation
    }
    fn randomization(&self) -> &Randomization {
        &self.randomization
    }
    fn set_randomization(&mut self, randomization: Randomization) {
        MujocoSim::set_randomization(self, randomization)
    }
    fn set_joint_model(&mut self, joint_model: JointModel) {
        MujocoSim::set_joint_model(self, joint_model)
    }
    fn set_configuration(&mut self, world_from_base: &Isometry3<f64>, q: &[f64]) {
        MujocoSim::set_configuration(self, world_from_base, q)
    }
    fn reset(&mut self, configuration: Option<(&Isometry3<f64>, &[f64])>) {
        MujocoSim::reset(self, configuration)
    }
    fn snapshot_state(&self) -> EngineSnapshot {
        EngineSnapshot::new(self.snapshot())
    }
    fn restore_state(&mut self, snapshot: &EngineSnapshot) -> Result<(), String> {
        let own = snapshot.get::<Snapshot>().ok_or("a snapshot of another physics engine")?;
        if own.fixed_base != self.layout.fixed_base || own.state.len() != self.data.model().state_size(STATE) {
            return Err("a snapshot of a MuJoCo model of another layout (a fixed or a free pelvis)".into());
        }
        self.restore(own);
        Ok(())
    }
    fn truth_of(&self, s: &SimState) -> GroundTruth {
        GroundTruth {
            body_poses: (0..self.model.bodies.len()).map(|b| self.body_pose(b)).collect(),
            base_linvel_world_mps: s.base_linvel_world_mps,
            hand_forces_world_n: s.hand_forces_world_n,
            hand_points_world_m: s.hand_points_world_m,
            foot_forces_world_n: s.foot_forces_world_n,
            fall_reason: s.fall.reason.map(|r| r.describe()),
            foot_cops_world_m: self.contacts.foot_cops_world_m,
        }
    }
}
