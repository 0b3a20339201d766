//! The standing task on the simulated H12: resets with domain randomization, the policy's
//! observation (the runtime's own builder, with training noise), the asymmetric critic's
//! observation, the paper's reward, terminations, pushes. [`VecEnv`] steps many on all cores.

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::curriculum::{self, CurriculumConfig, HandForceConfig, UpperBodyMotion};
use super::observe::PolicyInputs;
pub use super::observe::{EncoderForces, NoiseConfig};
use super::rewards::{RewardConfig, RewardState, evaluate};
use crate::control::{Controller, ForceBalanceController, Targets, TickInput};
use crate::model::tables::GainSet;
use crate::model::{JointTables, RobotModel};
use crate::policy::Manifest;
use crate::sim::randomization::{Randomization, RandomizationRanges};
use crate::sim::{JointCommand, Physics, PhysicsEngine, SimConfig, standing_base};

/// The training environment's settings (`[env]`): episodes, randomization, curriculum, hand forces,
/// noise and reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EnvConfig {
    /// Episode length before a time-out, s. Not in the paper: 20 s, twice the evaluation's horizon.
    pub episode_s: f64,
    /// h_cmd drawn per episode from this range, m (covers the evaluation's U(0.7, 1.0)).
    pub base_height_range_m: [f64; 2],
    /// Scale of the base linear velocity in the critic's observation (SPEC 3: 2.0).
    pub critic_linvel_scale: f64,
    /// Observation noise on the actor's input.
    pub noise: NoiseConfig,
    /// The reward's weights and shape parameters.
    pub rewards: RewardConfig,
    /// Domain randomization on (the paper's ranges, `sim::randomization`).
    pub randomize: bool,
    /// Clip the per-step reward at zero (legged_gym's `only_positive_rewards`).
    pub only_positive_rewards: bool,
    /// Added to the reward of the step that falls (legged_gym's `termination`), already per step.
    pub termination_penalty: f64,
    /// The upper-body pose curriculum (Base+Curr, FAME); off: the arms hold the nominal pose.
    pub curriculum: CurriculumConfig,
    /// Random hand forces (Base+Curr, FAME).
    pub hand_forces: HandForceConfig,
    /// Where FAME's encoder gets the hand forces.
    pub encoder_forces: EncoderForces,
    /// The joint model the simulator applies and the estimator assumes (`assets/joint_models.toml`
    /// or a file); `project` unless told. `random`: every episode draws the robot's own, every
    /// parameter within ±50 % of `unitree_mujoco`, which the estimator assumes (as it would on
    /// a real robot whose motors nobody has measured); on for the whole run.
    #[serde(default = "project_joints")]
    pub joint_model: String,
    /// FAME's encoder fed through the estimate's confidence gate (`control::perception::
    /// Confidence`): while an arm moves fast the encoder sees the last trusted estimate. The
    /// bundle records it and the deployed loop gates the same way. Off unless told.
    #[serde(default)]
    pub confidence_gate: bool,
    /// The physics engine the episodes run on: `rapier` (default) or `mujoco` (a build with the
    /// `mujoco` feature). The run's bundle records it in its manifest's notes.
    #[serde(default)]
    pub physics: Physics,
}

fn project_joints() -> String {
    "project".into()
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            episode_s: 20.0,
            base_height_range_m: [0.7, 1.0],
            critic_linvel_scale: 2.0,
            noise: NoiseConfig::default(),
            rewards: RewardConfig::default(),
            randomize: true,
            only_positive_rewards: false,
            termination_penalty: -200.0,
            curriculum: CurriculumConfig::default(),
            hand_forces: HandForceConfig::default(),
            encoder_forces: EncoderForces::Truth,
            joint_model: project_joints(),
            confidence_gate: false,
            physics: Physics::Rapier,
        }
    }
}

/// One transition's outcome.
#[derive(Clone, Debug)]
pub struct Step {
    /// The step's reward: the weighted terms times the control period, plus the termination penalty
    /// on a fall.
    pub reward: f64,
    /// Unweighted reward terms (for the metrics log).
    pub terms: Vec<(&'static str, f64)>,
    /// The episode ended (fall or time-out); the observations are then the new episode's.
    pub done: bool,
    /// It ended by time-out (bootstrap the value instead of zero).
    pub timeout: bool,
    /// Control steps of the episode so far (at `done`, of the episode that ended).
    pub episode_length: usize,
}

/// One standing environment: the simulated H12 with the upper-body curriculum, random hand forces,
/// pushes and randomization, observed as the policy would be.
pub struct StandEnv {
    /// The physics engine the episodes run on (rapier unless told otherwise).
    sim: Box<dyn PhysicsEngine>,
    model: RobotModel,
    tables: JointTables,
    config: EnvConfig,
    ranges: RandomizationRanges,
    /// The actor's and FAME's encoder inputs: the deployed perception and builders, with noise.
    inputs: PolicyInputs,
    manifest: Manifest,
    rng: SmallRng,
    /// With the `random` joint model: the reference set the draws scale and their stream.
    joint_model_draws: Option<(crate::model::JointModel, SmallRng)>,
    command: JointCommand,
    base_height_command_m: f64,
    action: Vec<f64>,
    action_previous: Vec<f64>,
    action_previous2: Vec<f64>,
    dq_previous: Vec<f64>,
    steps: usize,
    next_push_s: f64,
    /// The actor's input now: the proprioceptive observation history, with noise.
    pub actor_obs: Vec<f32>,
    /// The critic's input now: the noise-free one-step observation and the scaled pelvis-frame base
    /// velocity.
    pub critic_obs: Vec<f32>,
    /// The base linear velocity in the pelvis frame (the HIM estimator's target), m/s.
    pub base_linvel: [f32; 3],
    knees: [usize; 2],
    feet: [usize; 2],
    /// The curriculum's ρ_a (set by the trainer for all environments).
    pub curriculum_ratio: f64,
    upper_body: UpperBodyMotion,
    next_upper_target_s: f64,
    hand_forces_n: [[f64; 3]; 2],
    next_force_s: [f64; 2],
    /// When each hand's force was last redrawn (episode time, s).
    last_force_step_s: [f64; 2],
    /// Distillation: the force-aware expert, ticked on every state the environment visits
    /// (whoever acts), so that its filters and held stance follow the episode.
    expert: Option<ForceBalanceController>,
    /// The expert's action for the current state, as the policy's raw output (12; empty without
    /// an expert).
    pub expert_action: Vec<f32>,
    /// Non-finite values met since the environment was made: actions replaced by zero, and
    /// simulator states that ended an episode.
    pub nonfinite_actions: usize,
    /// Non-finite simulator states that ended an episode.
    pub nonfinite_states: usize,
}

/// The manifest of the part of a policy the environment observes for: the actor's
/// proprioceptive history, without FAME's encoder and latents (the trainer joins z).
fn proprioceptive(manifest: &Manifest) -> Manifest {
    let mut manifest = manifest.clone();
    manifest.encoder = None;
    manifest.observation.latent_in_step = false;
    manifest
}

/// Toe and heel of the sole outline in the ankle-roll frame (SPEC 1), m.
const TOE_M: [f64; 3] = [0.17, 0.0, -0.045];
const HEEL_M: [f64; 3] = [-0.08, 0.0, -0.045];

impl StandEnv {
    /// For FAME the environment builds the proprioceptive part of the actor's input (o_t
    /// history) and the encoder's input history; the trainer joins them with z.
    pub fn new(manifest: &Manifest, config: EnvConfig, seed: u64) -> StandEnv {
        StandEnv::on(config.physics, manifest, config, seed)
    }

    /// [`StandEnv::new`] on the physics engine `physics`.
    pub fn on(physics: Physics, manifest: &Manifest, config: EnvConfig, seed: u64) -> StandEnv {
        use crate::model::joint_model::{RANDOM, REFERENCE};
        let random_joints = config.joint_model == RANDOM;
        let joint_model = crate::model::JointModel::named(if random_joints { REFERENCE } else { &config.joint_model })
            .expect("a known joint model");
        let mut inputs = StandEnv::policy_inputs(manifest, &config);
        inputs.set_joint_model(&joint_model);
        let manifest = &proprioceptive(manifest);
        let model = crate::model::urdf::h12().clone();
        let tables = JointTables::h12().clone();
        let body = |n: &str| model.body_index(n).expect("H12 body");
        let mut env = StandEnv {
            sim: physics
                .open(SimConfig { seed, joint_model: joint_model.clone(), ..Default::default() })
                .expect("H12 simulator"),
            knees: [body("left_knee_link"), body("right_knee_link")],
            feet: [body("left_ankle_roll_link"), body("right_ankle_roll_link")],
            command: JointCommand::hold(&tables.default_pose(), &tables.gains(GainSet::Training)),
            inputs,
            manifest: manifest.clone(),
            ranges: RandomizationRanges::default(),
            rng: SmallRng::seed_from_u64(seed),
            joint_model_draws: random_joints.then(|| {
                (joint_model.clone(), SmallRng::seed_from_u64(seed ^ crate::model::joint_model::DRAW_STREAM_SALT))
            }),
            base_height_command_m: 1.0,
            action: vec![0.0; 12],
            action_previous: vec![0.0; 12],
            action_previous2: vec![0.0; 12],
            dq_previous: vec![0.0; model.nq()],
            steps: 0,
            next_push_s: 0.0,
            actor_obs: Vec::new(),
            critic_obs: Vec::new(),
            base_linvel: [0.0; 3],
            curriculum_ratio: 0.0,
            upper_body: UpperBodyMotion::hold(tables.upper_body_of(&tables.default_pose()), 1.0),
            next_upper_target_s: 0.0,
            hand_forces_n: [[0.0; 3]; 2],
            next_force_s: [0.0; 2],
            last_force_step_s: [0.0; 2],
            expert: None,
            expert_action: Vec::new(),
            nonfinite_actions: 0,
            nonfinite_states: 0,
            model,
            tables,
            config,
        };
        env.reset();
        env
    }

    /// The policy inputs an environment with `config` builds for `manifest`'s policy: the
    /// proprioceptive actor history, and FAME's encoder inputs from the hand forces that
    /// `config.encoder_forces` names (public so that a test can drive the training path on a
    /// recorded trajectory and hold it against the deployed one).
    pub fn policy_inputs(manifest: &Manifest, config: &EnvConfig) -> PolicyInputs {
        let mut inputs = PolicyInputs::new(
            &proprioceptive(manifest),
            manifest.encoder.clone(),
            config.encoder_forces,
            config.noise.clone(),
            JointTables::h12(),
        );
        if let Some(perception) = inputs.perception_mut() {
            perception.confidence.gate_encoder = config.confidence_gate;
        }
        inputs
    }

    /// Length of the actor's proprioceptive input ([`StandEnv::actor_obs`]).
    pub fn actor_size(&self) -> usize {
        self.manifest.actor_input_size()
    }

    /// The newest one-step observation of the actor's history (what HIM's target encodes).
    pub fn newest_step(&self) -> &[f32] {
        let step = self.manifest.step_size();
        match self.manifest.observation.history_order {
            crate::policy::onnx_writer::HistoryOrder::NewestFirst => &self.actor_obs[..step],
            crate::policy::onnx_writer::HistoryOrder::NewestLast => &self.actor_obs[self.actor_obs.len() - step..],
        }
    }

    /// The critic's input as the environment builds it: o_t and the base velocity (FAME's z_t
    /// is inserted by the networks).
    pub fn critic_size(&self) -> usize {
        self.manifest.step_size() + 3
    }

    /// FAME: the encoder's inputs [q_ub, F_L, F_R] x H_z, in the history's order (else empty).
    pub fn encoder_obs(&self) -> &[f32] {
        self.inputs.encoder_obs()
    }

    /// FAME: the newest encoder input (else empty).
    pub fn newest_encoder_input(&self) -> &[f32] {
        self.inputs.newest_encoder_input()
    }

    /// A new episode: randomization, initial pose, h_cmd; fills the observations.
    pub fn reset(&mut self) {
        let q0 = self.tables.default_pose();
        let q = if self.config.randomize {
            let r = Randomization::sample(&self.ranges, &self.model, &mut self.rng);
            self.sim.reset(None);
            self.sim.set_randomization(r);
            Randomization::initial_pose(&self.ranges, &self.model, &q0, &mut self.rng)
        } else {
            self.sim.reset(None);
            q0.clone()
        };
        if let Some((reference, rng)) = &mut self.joint_model_draws {
            let spread = crate::model::joint_model::RANDOM_SPREAD;
            self.sim.set_joint_model(crate::model::JointModel::drawn(reference, spread, rng));
        }
        // Episodes start at the nominal arm pose, or (a share of them) at a curriculum pose
        // held until the first retarget after T_ub.
        let nominal_ub = self.tables.upper_body_of(&q0);
        let c = &self.config.curriculum;
        let (start_ub, first_retarget_s) =
            if c.enabled && c.posed_start_share > 0.0 && self.rng.random::<f64>() < c.posed_start_share {
                // (No draw for the kind at a share of 0: the random stream stays the paper's.)
                let draw = if c.posed_start_shared_share > 0.0 && self.rng.random::<f64>() < c.posed_start_shared_share
                {
                    curriculum::PoseDraw::Shared
                } else {
                    curriculum::PoseDraw::PerJoint
                };
                let pose = curriculum::sample_upper_body(
                    self.curriculum_ratio,
                    c.kappa,
                    draw,
                    &self.model,
                    &self.tables,
                    &mut self.rng,
                );
                let [lo, hi] = c.posed_hold_s;
                (pose, if hi > lo { self.rng.random_range(lo..=hi) } else { lo })
            } else {
                (nominal_ub, c.period_s)
            };
        let mut q = q;
        for (k, &j) in self.tables.groups.upper_body.iter().enumerate() {
            // The randomized offset about the nominal pose carries over to the drawn one.
            q[j] = (q[j] - q0[j] + start_ub[k])
                .clamp(self.model.joints[j].limits.lower_rad, self.model.joints[j].limits.upper_rad);
        }
        let yaw = self.rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        self.sim.set_configuration(&standing_base(&self.model, &q, yaw), &q);
        let [lo, hi] = self.config.base_height_range_m;
        self.base_height_command_m = if hi > lo { self.rng.random_range(lo..hi) } else { lo };
        self.action.fill(0.0);
        self.action_previous.fill(0.0);
        self.action_previous2.fill(0.0);
        self.dq_previous.fill(0.0);
        self.steps = 0;
        self.next_push_s = self.ranges.push_interval_s;
        self.inputs.reset();
        if let Some(expert) = &mut self.expert {
            expert.reset();
        }
        self.command = JointCommand::hold(&q0, &self.tables.gains(GainSet::Training));
        self.sim.set_command(self.command.clone());
        // The first curriculum target comes after T_ub (a posed start: after its hold).
        self.upper_body = UpperBodyMotion::hold(start_ub, self.config.curriculum.period_s);
        self.next_upper_target_s = first_retarget_s;
        self.hand_forces_n = [[0.0; 3]; 2];
        let [lo, hi] = self.config.hand_forces.first_draw_s;
        let first_draw_s = if hi > lo { self.rng.random_range(lo..hi) } else { lo };
        self.next_force_s = [first_draw_s; 2];
        self.last_force_step_s = [0.0; 2];
        self.update_upper_body();
        self.observe();
    }

    /// The curriculum's arm targets and the random hand forces at the current time.
    fn update_upper_body(&mut self) {
        let t = self.sim.time_s();
        let c = &self.config.curriculum;
        if c.enabled {
            if t >= self.next_upper_target_s - 1e-9 {
                let target = curriculum::sample_upper_body(
                    self.curriculum_ratio,
                    c.kappa,
                    curriculum::PoseDraw::PerJoint,
                    &self.model,
                    &self.tables,
                    &mut self.rng,
                );
                self.upper_body.retarget(t, target);
                self.next_upper_target_s += c.period_s;
            }
            for (k, q) in self.upper_body.at(t).into_iter().enumerate() {
                self.command.q_target_rad[self.tables.groups.upper_body[k]] = q;
            }
        }
        let f = self.config.hand_forces.clone();
        if f.enabled {
            for h in 0..2 {
                if t >= self.next_force_s[h] - 1e-9 {
                    self.hand_forces_n[h] = curriculum::sample_force(&f, &mut self.rng);
                    self.last_force_step_s[h] = t;
                    let [lo, hi] = f.resample_s;
                    self.next_force_s[h] = t + if hi > lo { self.rng.random_range(lo..hi) } else { lo };
                }
            }
            let [l, r] = self.hand_forces_n;
            self.sim.set_hand_forces([Vector3::from(l), Vector3::from(r)]);
        }
    }

    /// Builds the actor's (noisy) and the critic's (clean, privileged) observations.
    fn observe(&mut self) {
        let s = self.sim.sim_state();
        self.label(&s);
        let last_action: Vec<f32> = self.action.iter().map(|a| *a as f32).collect();
        let targets = self.policy_targets();
        self.actor_obs = self.inputs.observe(&s.measured, &self.hand_forces_n, &targets, &last_action, &mut self.rng);
        let pelvis = s.base_pose.rotation;
        let v = pelvis.inverse() * s.base_linvel_world_mps;
        self.base_linvel = [v.x as f32, v.y as f32, v.z as f32];
        self.critic_obs = self.inputs.clean_step(&s.measured, &s.dq_true_radps, &targets, &last_action);
        self.critic_obs.extend(v.iter().map(|x| (x * self.config.critic_linvel_scale) as f32));
    }

    /// What the policy is asked for: h_cmd of the episode, standing still (the upper body is
    /// driven by the environment, not through the policy's input).
    fn policy_targets(&self) -> Targets {
        Targets { upper_body_rad: Vec::new(), base_height_m: self.base_height_command_m, velocity_command: [0.0; 3] }
    }

    /// Seconds since this episode's latest onset: its start (the first loads with the first
    /// pose, as in every evaluation trial), or, with `force_steps`, a hand's force redrawn.
    pub fn since_onset_s(&self, force_steps: bool) -> f64 {
        let t = self.sim.time_s();
        let onset = if force_steps { self.last_force_step_s.iter().fold(0.0, |a: f64, &b| a.max(b)) } else { 0.0 };
        t - onset
    }

    /// Whether the robot is still in a state a balance controller can hold: the torso within 20°
    /// of upright and the pelvis above 0.55 m. Beyond that the expert's labels are those of a fall
    /// in progress (clamped, switching), not a balance strategy, and distillation leaves them out.
    pub fn recoverable(&self) -> bool {
        let up = self.sim.torso_orientation() * Vector3::z();
        up.z >= 20f64.to_radians().cos() && self.sim.body_pose(0).translation.z >= 0.55
    }

    /// Distillation: gives the environment the force-aware expert (`force_balance`) whose
    /// action labels every state from now on (see [`StandEnv::expert_action`]).
    pub fn enable_expert(&mut self, memoryless: bool) {
        let config = crate::control::force_balance::ForceBalanceConfig { memoryless, ..Default::default() };
        self.expert = Some(ForceBalanceController::new(&self.model, &self.tables).with_config(config));
        let s = self.sim.sim_state();
        self.label(&s);
    }

    /// The expert's command for the current state as the policy's action. The expert is
    /// privileged (the simulator's sensors without the actor's noise, the true hand forces: a
    /// teacher may see what the student cannot). A policy commands position targets only, at the
    /// same gains, so the expert's feed-forward torque on each leg joint becomes the target
    /// offset that gives the same PD torque (`q* + tau_ff / kp`); on the arms the student's
    /// environment drives the operator's targets without feed-forward, as it does for any policy.
    fn label(&mut self, s: &crate::sim::SimState) {
        let Some(expert) = &mut self.expert else { return };
        let targets = Targets {
            upper_body_rad: self.tables.upper_body_of(&self.command.q_target_rad),
            base_height_m: self.base_height_command_m,
            velocity_command: [0.0; 3],
        };
        let input = TickInput { state: &s.measured, targets: &targets, hand_forces_world_n: s.hand_forces_world_n };
        match expert.tick(&input) {
            Ok(out) => self.expert_action = command_as_action(&out.command, &self.tables, &self.manifest),
            // force_balance does not fail; should it, the student is told to hold its last action.
            Err(_) => self.expert_action = self.action.iter().map(|a| *a as f32).collect(),
        }
    }

    fn reward_state(&mut self) -> RewardState {
        let s_q = self.sim.sim_state();
        let base = s_q.base_pose;
        let pelvis = base.rotation;
        let (_, _, yaw) = pelvis.euler_angles();
        let heading = Isometry3::from_parts(
            nalgebra::Translation3::new(base.translation.x, base.translation.y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
        .inverse();
        let point = |body: usize, p: [f64; 3]| heading * (self.sim.body_pose(body) * Point3::from(Vector3::from(p)));
        let feet = self.feet;
        let q_target = &self.command.q_target_rad;
        let unclamped: Vec<f64> = (0..12)
            .map(|j| self.tables.joints[j].default + self.manifest.action.scale.at(j) * self.action[j])
            .collect();
        let clamped: Vec<f64> = unclamped.iter().zip(&self.model.joints).map(|(t, j)| j.limits.clamp(*t)).collect();
        RewardState {
            base_height_m: base.translation.z,
            base_height_command_m: self.base_height_command_m,
            base_linvel_mps: pelvis.inverse() * s_q.base_linvel_world_mps,
            base_angvel_radps: pelvis.inverse() * s_q.base_angvel_world_radps,
            projected_gravity: pelvis.inverse() * Vector3::new(0.0, 0.0, -1.0),
            command: [0.0; 3],
            q_default_rad: self.tables.default_pose(),
            q_target_rad: q_target.clone(),
            dq_previous_radps: self.dq_previous.clone(),
            tau_nm: s_q.tau_applied_nm.clone(),
            dt_s: crate::control::CONTROL_DT_S,
            action: self.action.clone(),
            action_previous: self.action_previous.clone(),
            action_previous2: self.action_previous2.clone(),
            leg_target_unclamped_rad: unclamped,
            leg_target_clamped_rad: clamped,
            lower_rad: self.model.lower_limits(),
            upper_rad: self.model.upper_limits(),
            velocity_limit_radps: self.model.joints.iter().map(|j| j.limits.velocity_radps).collect(),
            torque_limit_nm: self.model.joints.iter().map(|j| j.limits.effort_nm).collect(),
            hip_joints: vec![0, 2, 6, 8],
            ankle_joints: vec![5, 11],
            knee_joints: vec![3, 9],
            foot_toe_m: feet.map(|f| point(f, TOE_M).coords),
            foot_heel_m: feet.map(|f| point(f, HEEL_M).coords),
            foot_velocity_mps: feet.map(|f| self.sim.body_velocity(f, &Vector3::new(0.045, 0.0, -0.045)).0),
            foot_force_n: s_q.foot_forces_world_n,
            knee_m: self.knees.map(|k| point(k, [0.0; 3]).coords),
            q_rad: s_q.measured.q_rad,
            dq_radps: s_q.dq_true_radps,
        }
    }

    /// One control step with `action` (12, the policy's raw output).
    pub fn step(&mut self, action: &[f32]) -> Step {
        let clip = self.manifest.action.clip.unwrap_or(f64::INFINITY);
        self.action_previous2.copy_from_slice(&self.action_previous);
        self.action_previous.copy_from_slice(&self.action);
        // A non-finite action (a student gone wrong) commands the default pose on that joint.
        for (a, v) in self.action.iter_mut().zip(action) {
            *a = if v.is_finite() {
                (*v as f64).clamp(-clip, clip)
            } else {
                self.nonfinite_actions += 1;
                0.0
            };
        }
        self.dq_previous = self.sim.sim_state().dq_true_radps;
        for j in 0..12 {
            self.command.q_target_rad[j] =
                self.tables.joints[j].default + self.manifest.action.scale.at(j) * self.action[j];
        }
        self.update_upper_body();
        self.sim.set_command(self.command.clone());
        if self.inputs.senses() {
            let dt = self.sim.config().physics_dt_s;
            for _ in 0..crate::sim::DECIMATION {
                self.sim.step();
                self.inputs.sense(&self.sim.sim_state().measured, dt);
            }
        } else {
            self.sim.step_control();
        }
        self.steps += 1;
        if self.config.randomize && self.sim.time_s() >= self.next_push_s {
            let push = Randomization::push(&self.ranges, &mut self.rng);
            self.sim.push(push);
            self.next_push_s += self.ranges.push_interval_s;
        }
        // A simulator state that is not finite ends the episode as a fall; its reward terms are
        // not counted (they would poison the logs and the returns).
        let reward_state = self.reward_state();
        let broken = !reward_state.is_finite();
        let mut breakdown = evaluate(&reward_state, &self.config.rewards);
        if broken {
            self.nonfinite_states += 1;
            breakdown.total = 0.0;
            for (_, v) in &mut breakdown.terms {
                *v = 0.0;
            }
        }
        // legged_gym (and so the paper's weights) scales every weight by the control period:
        // the reward is a rate, per second. Without it the returns are 50 times larger and the
        // critic's gradient swamps the actor's under the global gradient-norm clip.
        let mut reward = breakdown.total * crate::control::CONTROL_DT_S;
        // legged_gym's `only_positive_rewards`. Off by default: with the paper's weights and its
        // exploration noise (std 1) every step's reward is negative (action smoothness and DoF
        // acceleration alone outweigh the positive terms ten times), so clipping left no signal
        // at all (measured: mean reward exactly 0 for 75 iterations).
        if self.config.only_positive_rewards {
            reward = reward.max(0.0);
        }
        if broken {
            reward = 0.0;
        }
        let fallen = broken || self.sim.fall_status().fallen;
        let timeout = !fallen && self.sim.time_s() >= self.config.episode_s - 1e-9;
        // legged_gym's termination term: without it a negative per-step reward teaches the policy
        // to end episodes by falling (measured: episode length fell from 60 to 10 steps in 130
        // iterations). It must clearly outweigh the discounted penalties of staying up (about
        // -0.6 per step early on, -60 over the horizon): -50 still let episodes shorten, -200 not.
        if fallen {
            reward += self.config.termination_penalty;
        }
        let episode_length = self.steps;
        let done = fallen || timeout;
        if done {
            self.reset();
        } else {
            self.observe();
        }
        Step { reward, terms: breakdown.terms, done, timeout, episode_length }
    }
}

/// Many environments stepped on all cores.
pub struct VecEnv {
    /// The environments, in order.
    pub envs: Vec<StandEnv>,
    threads: usize,
}

impl VecEnv {
    /// `count` environments for `manifest`, seeded `seed × 1000 + i`, stepped on `threads` threads
    /// (at least 1).
    pub fn new(manifest: &Manifest, config: &EnvConfig, count: usize, seed: u64, threads: usize) -> VecEnv {
        let envs = (0..count)
            .map(|i| StandEnv::new(manifest, config.clone(), seed.wrapping_mul(1000).wrapping_add(i as u64)))
            .collect();
        VecEnv { envs, threads: threads.max(1) }
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are no environments.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Steps every environment with its row of `actions` (count x 12).
    pub fn step(&mut self, actions: &[Vec<f32>]) -> Vec<Step> {
        let chunk = self.envs.len().div_ceil(self.threads);
        let mut results: Vec<Vec<Step>> = Vec::new();
        std::thread::scope(|s| {
            let handles: Vec<_> = self
                .envs
                .chunks_mut(chunk)
                .zip(actions.chunks(chunk))
                .map(|(envs, acts)| {
                    s.spawn(move || envs.iter_mut().zip(acts).map(|(e, a)| e.step(a)).collect::<Vec<_>>())
                })
                .collect();
            results = handles.into_iter().map(|h| h.join().expect("env thread")).collect();
        });
        results.into_iter().flatten().collect()
    }
}

/// A leg command (position targets with feed-forward, at the policy's gains) as the policy's
/// raw action: each target offset by the feed-forward torque over the stiffness, so that the PD
/// torque is the same (`q* + tau_ff / kp`), then scaled and clipped as the manifest says.
pub fn command_as_action(command: &JointCommand, tables: &JointTables, manifest: &Manifest) -> Vec<f32> {
    let clip = manifest.action.clip.unwrap_or(f64::INFINITY);
    (0..12)
        .map(|j| {
            let target = command.q_target_rad[j] + command.tau_ff_nm[j] / command.kp[j];
            ((target - tables.joints[j].default) / manifest.action.scale.at(j)).clamp(-clip, clip) as f32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::Variant;
    use crate::policy::onnx_writer::HistoryOrder;

    #[test]
    fn zero_actions_give_sized_observations_and_rewards_until_a_fall() {
        let manifest = Manifest::paper(Variant::Base, "t", HistoryOrder::NewestFirst);
        let mut env = StandEnv::new(&manifest, EnvConfig { randomize: false, ..Default::default() }, 1);
        assert_eq!(env.actor_obs.len(), 228);
        assert_eq!(env.critic_obs.len(), 79);
        let mut fell_at = None;
        for k in 0..200 {
            let step = env.step(&[0.0; 12]);
            assert_eq!(step.terms.len(), 28);
            assert!(step.reward.is_finite());
            if step.done {
                fell_at = Some(k);
                assert!(!step.timeout);
                break;
            }
        }
        // With the default pose held (zero actions) the robot tips over in about 1.7 s (85 steps).
        let k = fell_at.expect("zero actions cannot stand");
        assert!((60..130).contains(&k), "{k}");
        // After the automatic reset the episode starts afresh.
        assert_eq!(env.steps, 0);
    }

    #[test]
    fn the_curriculum_moves_the_arms_and_forces_act_on_the_hands() {
        let manifest = Manifest::paper(Variant::BaseCurr, "t", HistoryOrder::NewestFirst);
        let config = EnvConfig {
            randomize: false,
            curriculum: CurriculumConfig { enabled: true, ..Default::default() },
            hand_forces: HandForceConfig { enabled: true, ..Default::default() },
            ..Default::default()
        };
        let mut env = StandEnv::new(&manifest, config, 4);
        env.curriculum_ratio = 1.0;
        let ub = env.tables.groups.upper_body.clone();
        let nominal = env.tables.upper_body_of(&env.tables.default_pose());
        let mut moved = 0.0f64;
        let mut largest_force = 0.0f64;
        for _ in 0..60 {
            // Fixed by the step: the robot may fall and reset, which restarts at the nominal pose.
            env.step(&[0.0; 12]);
            for (k, &j) in ub.iter().enumerate() {
                let q = env.command.q_target_rad[j];
                assert!(
                    q >= env.model.joints[j].limits.lower_rad - 1e-9
                        && q <= env.model.joints[j].limits.upper_rad + 1e-9
                );
                moved = moved.max((q - nominal[k]).abs());
            }
            let [l, r] = env.sim.hand_forces();
            largest_force = largest_force.max(l.norm()).max(r.norm());
            assert!(l.norm() <= 45.0 + 1e-9 && r.norm() <= 45.0 + 1e-9);
        }
        // Within 1.2 s: the first target (drawn at 1 s, ratio 1) is on its way; forces from the start.
        assert!(moved > 0.05, "the arms left the nominal pose by {moved} rad");
        assert!(largest_force > 1.0, "hand forces act ({largest_force} N)");
        // Without the curriculum the arms hold the nominal pose.
        let mut still = StandEnv::new(&manifest, EnvConfig { randomize: false, ..Default::default() }, 4);
        for _ in 0..60 {
            still.step(&[0.0; 12]);
        }
        for (k, &j) in ub.iter().enumerate() {
            assert_eq!(still.command.q_target_rad[j], nominal[k]);
        }
    }

    /// `[env] joint_model` reaches the simulator and the estimator the encoder is fed by.
    #[test]
    fn the_joint_model_of_the_config_is_the_simulators_and_the_estimators() {
        let manifest = Manifest::paper(Variant::Fame, "t", HistoryOrder::NewestFirst);
        let config = EnvConfig {
            randomize: false,
            encoder_forces: EncoderForces::Dynamic,
            joint_model: "unitree_mujoco".into(),
            ..Default::default()
        };
        let mut env = StandEnv::new(&manifest, config, 3);
        assert_eq!(env.sim.config().joint_model.name, "unitree_mujoco");
        assert_eq!(env.sim.config().joint_model.joints[20].damping_nms, 1.0);
        assert_eq!(env.inputs.perception_mut().unwrap().joint_model().name, "unitree_mujoco");
        assert!(!env.step(&[0.0; 12]).done);
    }

    /// The time since the episode's onset counts from its start, and, when asked, from the
    /// latest hand force redrawn (here every 0.3 s); a new episode starts it again.
    #[test]
    fn the_onset_clock_restarts_with_the_episode_and_the_force_steps() {
        let manifest = Manifest::paper(Variant::Fame, "t", HistoryOrder::NewestFirst);
        let config = EnvConfig {
            randomize: false,
            hand_forces: HandForceConfig { enabled: true, resample_s: [0.3, 0.3], ..Default::default() },
            ..Default::default()
        };
        let mut env = StandEnv::new(&manifest, config, 5);
        env.enable_expert(false);
        assert_eq!(env.since_onset_s(false), 0.0);
        assert_eq!(env.since_onset_s(true), 0.0);
        let mut longest_since_force_step = 0.0f64;
        for _ in 0..40 {
            let action = env.expert_action.clone();
            assert!(!env.step(&action).done, "the expert stands under these loads");
            let t = env.sim.time_s();
            assert!((env.since_onset_s(false) - t).abs() < 1e-12);
            let since_step = env.since_onset_s(true);
            // A force due at t acts from the step that starts at t: the state at t is the old force's.
            assert!((0.0..=0.3 + 1e-9).contains(&since_step), "{since_step} s since a force step at t = {t} s");
            longest_since_force_step = longest_since_force_step.max(since_step);
        }
        assert!(env.sim.time_s() > 0.79 && longest_since_force_step > 0.27);
        env.reset();
        assert_eq!((env.since_onset_s(false), env.since_onset_s(true)), (0.0, 0.0));
    }

    /// A delayed first draw: no force on either hand before it, forces on both from it.
    #[test]
    fn the_first_forces_can_wait_for_a_drawn_onset() {
        let manifest = Manifest::paper(Variant::Fame, "t", HistoryOrder::NewestFirst);
        let config = EnvConfig {
            randomize: false,
            hand_forces: HandForceConfig {
                enabled: true,
                magnitude_n: [10.0, 20.0],
                first_draw_s: [0.4, 0.4],
                ..Default::default()
            },
            ..Default::default()
        };
        let mut env = StandEnv::new(&manifest, config, 6);
        env.enable_expert(false);
        for _ in 0..30 {
            // The forces of a control step are those due at its start.
            let t = env.sim.time_s();
            let action = env.expert_action.clone();
            assert!(!env.step(&action).done);
            let [l, r] = env.sim.hand_forces();
            if t < 0.4 - 1e-9 {
                assert_eq!((l.norm(), r.norm()), (0.0, 0.0), "no force in the step from {t} s");
            } else {
                assert!(l.norm() >= 10.0 - 1e-9 && r.norm() >= 10.0 - 1e-9, "{l} and {r} N from {t} s");
            }
        }
        assert!(env.since_onset_s(true) < 0.21 && env.since_onset_s(false) > 0.59);
    }

    #[test]
    fn a_posed_start_begins_the_episode_still_at_a_curriculum_pose() {
        let manifest = Manifest::paper(Variant::Fame, "t", HistoryOrder::NewestFirst);
        let curriculum = |share| CurriculumConfig { enabled: true, posed_start_share: share, ..Default::default() };
        let config = |share| EnvConfig { randomize: false, curriculum: curriculum(share), ..Default::default() };
        let mut env = StandEnv::new(&manifest, config(1.0), 5);
        env.curriculum_ratio = 1.0;
        let ub = env.tables.groups.upper_body.clone();
        let nominal = env.tables.upper_body_of(&env.tables.default_pose());
        let mut far = 0;
        for _ in 0..6 {
            env.reset();
            let start: Vec<f64> = ub.iter().map(|&j| env.sim.sim_state().measured.q_rad[j]).collect();
            // Placed where it is commanded, feet on the ground: the pelvis at a standing height.
            for (k, &j) in ub.iter().enumerate() {
                assert!((start[k] - env.command.q_target_rad[j]).abs() < 1e-9, "joint {j}");
            }
            let pelvis_z = env.sim.body_pose(0).translation.z;
            assert!((0.95..1.1).contains(&pelvis_z), "pelvis at {pelvis_z} m");
            let distance = start.iter().zip(&nominal).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            far += usize::from(distance > 0.3);
            // Held until the first retarget at T_ub = 1 s (40 ticks: 0.8 s).
            for _ in 0..40 {
                env.step(&[0.0; 12]);
                if env.steps == 0 {
                    break; // fell and restarted: a new draw
                }
                for (k, &j) in ub.iter().enumerate() {
                    assert_eq!(env.command.q_target_rad[j], start[k]);
                }
            }
        }
        assert!(far >= 5, "only {far} of 6 starts left the nominal pose by 0.3 rad");
        // With the share at 0 (the paper) every episode starts at the nominal pose.
        let mut paper = StandEnv::new(&manifest, config(0.0), 5);
        paper.curriculum_ratio = 1.0;
        for _ in 0..3 {
            paper.reset();
            for (k, &j) in ub.iter().enumerate() {
                assert_eq!(paper.command.q_target_rad[j], nominal[k]);
            }
        }
    }

    #[test]
    fn fame_sees_the_upper_body_and_the_hand_forces_in_the_heading_frame() {
        let mut manifest = Manifest::paper(Variant::Fame, "t", HistoryOrder::NewestFirst);
        manifest.encoder.as_mut().unwrap().force_scale = 0.05;
        let config = EnvConfig {
            randomize: false,
            hand_forces: HandForceConfig { enabled: true, ..Default::default() },
            ..Default::default()
        };
        let mut env = StandEnv::new(&manifest, config, 11);
        // The proprioceptive part is Base's; the encoder inputs ride beside it.
        assert_eq!(env.actor_obs.len(), 228);
        assert_eq!(env.critic_size(), 79);
        assert_eq!(env.encoder_obs().len(), 63);
        for _ in 0..20 {
            env.step(&[0.0; 12]);
            let x = env.newest_encoder_input().to_vec();
            assert_eq!(&env.encoder_obs()[..21], x.as_slice(), "newest first");
            let s = env.sim.sim_state();
            for (k, &j) in env.tables.groups.upper_body.iter().enumerate() {
                assert!((x[k] as f64 - s.measured.q_rad[j]).abs() <= 0.02 + 1e-6, "joint noise within 0.02 rad");
            }
            let (_, _, yaw) = s.base_pose.rotation.euler_angles();
            let to_heading = UnitQuaternion::from_euler_angles(0.0, 0.0, -yaw);
            for h in 0..2 {
                let f = to_heading * Vector3::from(env.hand_forces_n[h]) * 0.05;
                for a in 0..3 {
                    // 2 N of noise per world axis, turned by the yaw (at most 2 sqrt 2 N on a
                    // heading axis), times the scale.
                    let tolerance = if a == 2 { 0.1 } else { 0.1 * 2f64.sqrt() };
                    assert!((x[15 + 3 * h + a] as f64 - f[a]).abs() <= tolerance + 1e-6, "hand {h} axis {a}");
                }
            }
        }
        assert!(env.hand_forces_n.iter().any(|f| Vector3::from(*f).norm() > 1.0));
    }

    /// With `encoder_forces = "dynamic"` the encoder sees the dynamic estimator's output on the
    /// simulated sensors (here against the applied forces: within 3 N on a robot that holds its
    /// default pose under a zero action), not the truth plus noise.
    #[test]
    fn fame_can_see_the_estimate_instead_of_the_truth() {
        let mut manifest = Manifest::paper(Variant::Fame, "t", HistoryOrder::NewestFirst);
        manifest.encoder.as_mut().unwrap().force_scale = 0.05;
        let config = EnvConfig {
            randomize: false,
            hand_forces: HandForceConfig { enabled: true, ..Default::default() },
            encoder_forces: EncoderForces::Dynamic,
            ..Default::default()
        };
        let mut env = StandEnv::new(&manifest, config, 11);
        let mut worst = 0.0f64;
        let mut exact = 0;
        for step in 0..25 {
            env.step(&[0.0; 12]);
            let x = env.newest_encoder_input().to_vec();
            let s = env.sim.sim_state();
            let (_, _, yaw) = s.base_pose.rotation.euler_angles();
            let to_heading = UnitQuaternion::from_euler_angles(0.0, 0.0, -yaw);
            for h in 0..2 {
                let f = to_heading * Vector3::from(env.hand_forces_n[h]);
                for a in 0..3 {
                    let seen = x[15 + 3 * h + a] as f64 / 0.05;
                    exact += usize::from((seen - f[a]).abs() < 1e-9);
                    // The first steps after a force is redrawn are the estimator's transient.
                    if step >= 5 {
                        worst = worst.max((seen - f[a]).abs());
                    }
                }
            }
        }
        assert!(worst <= 3.0, "the estimate is within 3 N of the truth after its transient: {worst} N");
        assert!(exact < 10, "the encoder sees an estimate, not the truth ({exact} exact entries)");
    }

    /// Falls and steps of 4 x 500 control steps (4 x 10 s, seeds 100-103) with the expert's labels
    /// executed as the policy's actions, under the full curriculum's poses and hand forces up to
    /// 45 N, without the domain randomization (see `the_experts_labels_stand_as_actions`).
    fn expert_labels_executed(manifest: &Manifest, memoryless: bool) -> (usize, usize) {
        let config = EnvConfig {
            curriculum: CurriculumConfig { enabled: true, ..Default::default() },
            hand_forces: HandForceConfig { enabled: true, ..Default::default() },
            randomize: false,
            ..Default::default()
        };
        let (mut falls, mut steps) = (0, 0);
        for seed in 0..4 {
            let mut env = StandEnv::new(manifest, config.clone(), 100 + seed);
            env.curriculum_ratio = 1.0;
            env.enable_expert(memoryless);
            for _ in 0..500 {
                let action = env.expert_action.clone();
                let step = env.step(&action);
                steps += 1;
                if step.done && !step.timeout {
                    falls += 1;
                }
            }
        }
        (falls, steps)
    }

    /// The expert's labels, executed as the policy's actions (position targets only, no arm
    /// feed-forward), stand under the full curriculum's poses and hand forces up to 45 N: the
    /// label is realisable in the student's action space.
    #[test]
    fn the_experts_labels_stand_as_actions() {
        let manifest = Manifest::paper(Variant::Fame, "t", HistoryOrder::NewestFirst);
        // Without the domain randomization: with it (friction down to 0.1, the torso's centre of
        // mass 10 cm off, pushes) the expert, which knows only the nominal model, falls about
        // once per 13 s (3 falls in 40 s measured), and so will a student that only imitates it.
        let start = std::time::Instant::now();
        let (falls, steps) = expert_labels_executed(&manifest, false);
        eprintln!("{falls} falls in {steps} steps ({:.0} steps/s)", steps as f64 / start.elapsed().as_secs_f64());
        assert_eq!(falls, 0, "{falls} falls in 4 x 10 s");
    }

    /// The memoryless expert (`[distill] expert_memoryless`) answers each state alone: fed the
    /// same input ten times, its first command is its tenth, where the filtering expert's moves
    /// on (the hand forces low-passed, the height ramped); and its labels, executed as actions,
    /// mostly stand under the full curriculum and 45 N forces: 2 falls in 4 x 10 s measured (the
    /// filtering expert: none), the price of stepping to h_cmd and to each new force at once.
    #[test]
    fn a_memoryless_expert_answers_the_state_alone_and_its_labels_stand() {
        use crate::control::Controller;
        let manifest = Manifest::paper(Variant::Fame, "t", HistoryOrder::NewestFirst);
        let mut env = StandEnv::new(&manifest, EnvConfig::default(), 3);
        let mut s = env.sim.sim_state();
        s.hand_forces_world_n = [Vector3::new(0.0, 0.0, -40.0), Vector3::new(10.0, 0.0, 0.0)];
        let targets = Targets {
            upper_body_rad: env.tables.upper_body_of(&env.command.q_target_rad),
            base_height_m: 0.8,
            velocity_command: [0.0; 3],
        };
        let commands = |memoryless: bool| {
            let config = crate::control::force_balance::ForceBalanceConfig { memoryless, ..Default::default() };
            let mut expert = ForceBalanceController::new(&env.model, &env.tables).with_config(config);
            let input = TickInput { state: &s.measured, targets: &targets, hand_forces_world_n: s.hand_forces_world_n };
            let out: Vec<Vec<f64>> = (0..10).map(|_| expert.tick(&input).unwrap().command.q_target_rad).collect();
            out[0].iter().zip(&out[9]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
        };
        let (memoryless, filtering) = (commands(true), commands(false));
        eprintln!(
            "command change over 10 identical ticks: memoryless {memoryless:.2e} rad, filtering {filtering:.3} rad"
        );
        // (What is left is the stance solver iterating from its last solution: 2e-7 rad.)
        assert!(memoryless < 1e-5, "the memoryless expert remembers: {memoryless} rad");
        assert!(filtering > 0.01, "the filtering expert should move on: {filtering} rad");

        let (falls, steps) = expert_labels_executed(&manifest, true);
        eprintln!("memoryless expert's labels: {falls} falls in {steps} steps");
        assert!(falls <= 2, "{falls} falls in 4 x 10 s");
    }
}
