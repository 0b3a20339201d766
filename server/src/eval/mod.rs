//! The paper's evaluation protocol (SPEC 7) and probes beyond it.
//!
//! A trial: the robot stands in one of the fixed upper-body configurations C1-C5, soles flat,
//! under one controller; a constant force acts on each hand for the whole horizon
//! (F_x, F_y ~ U(-20, 20) N, F_z ~ U(-30, 30) N, world frame) and the base-height command is
//! h_cmd ~ U(0.7, 1.0) m. Success: not fallen (see `sim::FallStatus`) for the horizon (10 s).
//!
//! The paper does not say when the forces start or how they ramp; here they act from the first
//! step, held constant. Trials are drawn from the seed, the configuration and the trial index
//! only, so every controller meets the same forces and commands (paired comparison), and a
//! trial's outcome does not depend on which worker ran it.

pub mod feasibility;
pub mod plots;
pub mod probes;
pub mod recording;
pub mod report;
pub mod runner;
pub mod sweep;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::control::{ControlLoop, Targets};
use crate::estimator::EstimatorKind;
use crate::model::{JointModel, JointTables, joint_model};
use crate::sim::randomization::RandomizationRanges;
use crate::sim::{PhysicsEngine, Randomization};

/// The protocol's parameters (the paper's by default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Protocol {
    /// Seed of the trial draws (each trial's from it, the configuration and the index).
    pub seed: u64,
    /// How long a trial must stand to succeed, s.
    pub horizon_s: f64,
    /// Half-widths of the uniform hand-force distributions per axis, N.
    pub force_range_n: [f64; 3],
    /// Range of the uniform h_cmd draw, m (low, high).
    pub base_height_range_m: [f64; 2],
    /// Feed the encoder the simulator's true hand forces instead of the estimate.
    pub oracle_forces: bool,
    /// The hand-force estimator that feeds the controllers (results written before it existed
    /// used the quasi-static one).
    #[serde(default = "quasi_static")]
    pub estimator: EstimatorKind,
    /// The low-pass on the estimate FAME's encoder sees, s ([`crate::control::ControlLoop`]);
    /// `None`: the estimator's own. Results written before the estimator was selectable used 0.3 s.
    #[serde(default = "quasi_static_filter")]
    pub encoder_force_filter_s: Option<f64>,
    /// The same forces in every trial (left, right hand; world frame, N) instead of the
    /// uniform draws (h_cmd is still drawn).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fixed_forces_n: Option<[[f64; 3]; 2]>,
    /// When the forces start, s (the paper: from the first step).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub force_onset_s: f64,
    /// The joint model the simulator applies (a set of `assets/joint_models.toml` or a file);
    /// results written before it existed ran on `project`, and it is left out of their reports.
    #[serde(default = "project_joints", skip_serializing_if = "is_project_joints")]
    pub joint_model: String,
    /// The joint model the dynamic estimator assumes; `None`: the simulator's (matched), or,
    /// for the `random` joint model, the reference set it is drawn around.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimator_joint_model: Option<String>,
    /// `paper`: each trial draws the paper's domain randomization (SPEC 5: friction,
    /// restitution, link masses, payload, centre of mass, PD gains, joint noise, actuation
    /// offsets, control delay; not the pushes) from its own seed; `None`: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub randomize: Option<String>,
    /// The physics engine the trials run on; results written before MuJoCo joined ran on rapier.
    #[serde(default, skip_serializing_if = "is_rapier")]
    pub physics: crate::sim::Physics,
}

fn is_rapier(physics: &crate::sim::Physics) -> bool {
    *physics == crate::sim::Physics::Rapier
}

/// The salt of the per-trial randomization stream beside the protocol's own draw (so that adding
/// it leaves the forces and h_cmd as they were; the joint model's is `joint_model::DRAW_STREAM_SALT`).
const RANDOMIZATION_SALT: u64 = 0x5241_4e44_4f4d_495a;

fn project_joints() -> String {
    "project".into()
}

fn is_project_joints(name: &String) -> bool {
    name == "project"
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn quasi_static() -> EstimatorKind {
    EstimatorKind::QuasiStatic
}

fn quasi_static_filter() -> Option<f64> {
    Some(crate::control::ENCODER_FORCE_FILTER_S)
}

impl Default for Protocol {
    fn default() -> Self {
        Protocol {
            seed: 7,
            horizon_s: 10.0,
            force_range_n: [20.0, 20.0, 30.0],
            base_height_range_m: [0.7, 1.0],
            oracle_forces: false,
            estimator: EstimatorKind::default(),
            encoder_force_filter_s: None,
            fixed_forces_n: None,
            force_onset_s: 0.0,
            joint_model: project_joints(),
            estimator_joint_model: None,
            randomize: None,
            physics: crate::sim::Physics::Rapier,
        }
    }
}

/// What one trial meets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialSpec {
    /// The configuration: a preset (`nominal`, C1-C5, H1-H3) or [`CURRICULUM_POSES`].
    pub config: String,
    /// The trial's index within its configuration.
    pub trial: usize,
    /// World-frame force on the left and right hand points, N.
    pub forces_n: [[f64; 3]; 2],
    /// Commanded base height h_cmd, m.
    pub base_height_m: f64,
    /// When the forces start, s (0 in the paper's protocol; the step-load probe starts later).
    #[serde(default)]
    pub force_onset_s: f64,
    /// An upper-body pose q_ub (15, rad) that replaces the configuration's preset (the UI's
    /// probe of the pose on screen); `config` then only names the trial.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upper_body_rad: Option<Vec<f64>>,
    /// The trial starts at the nominal pose and its pose is chosen at this time, s (the UI's
    /// demo: a preset clicked while running); `None`: it starts at its pose (the paper).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_chosen_at_s: Option<f64>,
}

/// A trial's seed from the protocol's seed, the configuration and the index (SplitMix64 mixing,
/// so neighbouring indices give unrelated streams).
pub fn trial_seed(seed: u64, config: &str, trial: usize) -> u64 {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    for b in config.bytes().chain((trial as u64).to_le_bytes()) {
        h = (h ^ b as u64).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 31;
    }
    h
}

impl Protocol {
    /// Trial `trial` of configuration `config`, drawn as the paper's protocol draws it.
    pub fn trial(&self, config: &str, trial: usize) -> TrialSpec {
        let mut rng = rand::rngs::StdRng::seed_from_u64(trial_seed(self.seed, config, trial));
        let mut force = || {
            let r = self.force_range_n;
            [rng.random_range(-r[0]..=r[0]), rng.random_range(-r[1]..=r[1]), rng.random_range(-r[2]..=r[2])]
        };
        // Drawn even when fixed, so that h_cmd is the same draw either way.
        let drawn = [force(), force()];
        let forces_n = self.fixed_forces_n.unwrap_or(drawn);
        let [lo, hi] = self.base_height_range_m;
        let base_height_m = rng.random_range(lo..=hi);
        // Drawn after the forces and h_cmd, so that those are drawn as for a preset.
        let upper_body_rad = (config == CURRICULUM_POSES).then(|| curriculum_pose(&mut rng));
        TrialSpec {
            config: config.to_string(),
            trial,
            forces_n,
            base_height_m,
            force_onset_s: self.force_onset_s,
            upper_body_rad,
            pose_chosen_at_s: None,
        }
    }

    /// The joint model the simulated robot has in `spec`'s trial: the named set, or for
    /// `random` one drawn from the trial's own seed around the reference set.
    pub fn robot_joint_model(&self, spec: &TrialSpec) -> Result<JointModel, String> {
        if self.joint_model == joint_model::RANDOM {
            let reference = JointModel::named(joint_model::REFERENCE)?;
            let seed = trial_seed(self.seed ^ joint_model::DRAW_STREAM_SALT, &spec.config, spec.trial);
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            Ok(JointModel::drawn(&reference, joint_model::RANDOM_SPREAD, &mut rng))
        } else {
            JointModel::named(&self.joint_model)
        }
    }

    /// The name of the joint model the estimator assumes.
    pub fn assumed_joint_model(&self) -> &str {
        match (&self.estimator_joint_model, self.joint_model.as_str()) {
            (Some(assumed), _) => assumed,
            (None, joint_model::RANDOM) => joint_model::REFERENCE,
            (None, robot) => robot,
        }
    }

    /// Every name the protocol holds resolves (a wrong one stops a run before its trials).
    pub fn check_names(&self) -> Result<(), String> {
        JointModel::check_choice(&self.joint_model)?;
        JointModel::named(self.assumed_joint_model())?;
        match self.randomize.as_deref() {
            None | Some("paper") => Ok(()),
            Some(other) => Err(format!("unknown randomization `{other}` (paper, or none)")),
        }
    }

    /// The domain randomization of `spec`'s trial (none unless the protocol asks for it).
    pub fn randomization(&self, spec: &TrialSpec, model: &crate::model::RobotModel) -> Option<Randomization> {
        self.randomize.as_ref()?;
        let seed = trial_seed(self.seed ^ RANDOMIZATION_SALT, &spec.config, spec.trial);
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        Some(Randomization::sample(&RandomizationRanges::default(), model, &mut rng))
    }
}

/// The pseudo-configuration whose trials each draw their own upper-body pose from the training
/// curriculum's full range (ratio 1): a validation set of poses that are neither C1-C5 nor the
/// held-out H1-H3, for choosing among a run's checkpoints (`fame eval --configs curriculum
/// --seed 13`).
pub const CURRICULUM_POSES: &str = "curriculum";

/// Whether `config` names a preset or the curriculum's poses.
pub fn is_configuration(config: &str) -> bool {
    config == CURRICULUM_POSES || JointTables::h12().preset(config).is_some()
}

fn curriculum_pose(rng: &mut impl Rng) -> Vec<f64> {
    use crate::curriculum::{CurriculumConfig, PoseDraw, sample_upper_body};
    sample_upper_body(
        1.0,
        CurriculumConfig::default().kappa,
        PoseDraw::PerJoint,
        crate::model::urdf::h12(),
        JointTables::h12(),
        rng,
    )
}

/// One trial's outcome (a line of `trials.jsonl`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialResult {
    /// Name of the controller under test.
    pub controller: String,
    /// The trial it met.
    #[serde(flatten)]
    pub spec: TrialSpec,
    /// Stood the horizon under the controller under test: a trial in which it failed and
    /// `com_balance` took over is a failure whether or not the robot then stood (`fell_back`).
    pub success: bool,
    /// When the robot fell, s (none if it stood).
    pub time_of_fall_s: Option<f64>,
    /// Why the fall was declared (the simulator's fall reason, debug-printed); none if it stood.
    pub fall_reason: Option<String>,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Whether the controller failed and `com_balance` finished the trial (reported apart).
    pub fell_back: bool,
    /// The pelvis height above the ground at the end, m (h_cmd tracking; results written before
    /// it was recorded have none).
    #[serde(default)]
    pub final_base_height_m: Option<f64>,
}

/// Runs one trial on `sim` with `control` (whose controller `controller` becomes active).
pub fn run_trial(
    sim: &mut dyn PhysicsEngine,
    control: &mut ControlLoop,
    controller: &str,
    spec: &TrialSpec,
    protocol: &Protocol,
) -> Result<TrialResult, String> {
    run_trial_observed(sim, control, controller, spec, protocol, &mut |_: &TickView| {})
}

/// One tick of a trial, for observers (recordings): the controller's input state, its report,
/// the targets, and the simulator after the step. (For a 100 or 200 Hz policy, one per 20 ms
/// period: the state at the period's start, the report of its last tick.)
pub struct TickView<'a> {
    /// The simulator after the period's steps.
    pub sim: &'a dyn PhysicsEngine,
    /// The simulator's state at the period's start, as the controller saw it.
    pub state: &'a crate::sim::SimState,
    /// The control loop's report of the period's last tick.
    pub report: &'a crate::control::TickReport,
    /// The targets the controller was given.
    pub targets: &'a Targets,
}

/// [`run_trial`], calling `observe` after every control tick.
pub fn run_trial_observed(
    sim: &mut dyn PhysicsEngine,
    control: &mut ControlLoop,
    controller: &str,
    spec: &TrialSpec,
    protocol: &Protocol,
    observe: &mut dyn FnMut(&TickView),
) -> Result<TrialResult, String> {
    let tables = JointTables::h12();
    let q_ub = match &spec.upper_body_rad {
        Some(q_ub) if q_ub.len() == tables.groups.upper_body.len() => q_ub.clone(),
        Some(q_ub) => {
            return Err(format!(
                "an upper-body pose has {} angles, not {}",
                q_ub.len(),
                tables.groups.upper_body.len()
            ));
        }
        None => {
            tables.preset(&spec.config).ok_or_else(|| format!("unknown configuration `{}`", spec.config))?.q_ub.clone()
        }
    };
    // The operator's demo: the robot starts at the nominal pose and the pose is chosen later (the
    // arms then swing to it along the control loop's shaped targets).
    if spec.pose_chosen_at_s.is_some_and(|t| !(t.is_finite() && (0.0..protocol.horizon_s).contains(&t))) {
        return Err(format!("the pose is chosen at {:?} s: not within the horizon", spec.pose_chosen_at_s));
    }
    let posed = Targets { upper_body_rad: q_ub, base_height_m: spec.base_height_m, velocity_command: [0.0; 3] };
    let waiting = match spec.pose_chosen_at_s {
        Some(_) => Targets { upper_body_rad: Targets::nominal(tables).upper_body_rad, ..posed.clone() },
        None => posed.clone(),
    };
    let q = tables.pose_with_upper_body(&waiting.upper_body_rad);
    sim.reset(Some((&crate::sim::standing_base(sim.model(), &q, 0.0), &q)));
    control.reset();
    control.switch_to(controller)?;
    control.oracle_forces = protocol.oracle_forces;
    control.perception.estimator = protocol.estimator;
    control.perception.encoder_force_filter_s = protocol.encoder_force_filter_s;
    // The robot's joints as the protocol has them (a `random` set drawn anew for every trial).
    if protocol.joint_model == joint_model::RANDOM || sim.config().joint_model.name != protocol.joint_model {
        sim.set_joint_model(protocol.robot_joint_model(spec)?);
    }
    let assumed = protocol.assumed_joint_model();
    if control.perception.joint_model().name != assumed {
        control.perception.set_joint_model(&JointModel::named(assumed)?);
    }
    match protocol.randomization(spec, sim.model()) {
        Some(randomization) => sim.set_randomization(randomization),
        // A simulator reused from a randomized protocol keeps no gains, offsets or delay of it.
        None if *sim.randomization() != Randomization::none(sim.model().nq()) => {
            sim.set_randomization(Randomization::none(sim.model().nq()))
        }
        None => {}
    }
    let [l, r] = spec.forces_n;
    let mut forces_on = false;
    let mut fell_back = false;
    let mut fall = None;
    while sim.time_s() < protocol.horizon_s - 1e-9 {
        if !forces_on && sim.time_s() >= spec.force_onset_s - 1e-9 {
            sim.set_hand_forces([Vector3::from(l), Vector3::from(r)]);
            forces_on = true;
        }
        // The state the controller sees, with the simulator's truth for observers (sensor noise
        // is off in the evaluation, so this reading and the controller's are the same).
        let state = sim.sim_state();
        let targets = match spec.pose_chosen_at_s {
            Some(t) if sim.time_s() < t - 1e-9 => &waiting,
            _ => &posed,
        };
        let (_, report) = crate::closed_loop::control_period(sim, control, targets);
        fell_back |= report.fallback.is_some();
        observe(&TickView { sim, state: &state, report: &report, targets });
        let status = sim.fall_status();
        if status.fallen {
            fall = Some((sim.time_s(), status.reason.map(|r| format!("{r:?}"))));
            break;
        }
    }
    Ok(TrialResult {
        controller: controller.to_string(),
        spec: spec.clone(),
        success: fall.is_none() && !fell_back,
        time_of_fall_s: fall.as_ref().map(|f| f.0),
        fall_reason: fall.and_then(|f| f.1),
        sim_time_s: sim.time_s(),
        fell_back,
        final_base_height_m: Some(sim.body_pose(0).translation.z),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The curriculum's pseudo-configuration: each trial its own pose, within the joint limits,
    /// the same for the same trial; forces and h_cmd drawn as for a preset of that name would be.
    #[test]
    fn curriculum_trials_draw_their_own_pose_within_the_limits() {
        let protocol = Protocol::default();
        let model = crate::model::urdf::h12();
        let ub = &JointTables::h12().groups.upper_body;
        let poses: Vec<Vec<f64>> =
            (0..20).map(|k| protocol.trial(CURRICULUM_POSES, k).upper_body_rad.expect("a pose per trial")).collect();
        for pose in &poses {
            assert_eq!(pose.len(), ub.len());
            for (q, &j) in pose.iter().zip(ub) {
                let limits = &model.joints[j].limits;
                assert!((limits.lower_rad..=limits.upper_rad).contains(q), "joint {j} at {q}");
            }
        }
        assert_ne!(poses[0], poses[1]);
        assert_eq!(protocol.trial(CURRICULUM_POSES, 3).upper_body_rad.unwrap(), poses[3]);
        assert!(protocol.trial("C1", 0).upper_body_rad.is_none());
        assert!(is_configuration(CURRICULUM_POSES) && is_configuration("C3") && !is_configuration("C9"));
    }

    /// `--joint-model random` and `--randomize paper`: each trial its own draw, the same draw for
    /// the same trial, within the stated ranges, and the protocol's forces and h_cmd as without them.
    #[test]
    fn the_random_joint_model_and_the_papers_randomization_are_drawn_per_trial() {
        let protocol =
            Protocol { joint_model: joint_model::RANDOM.into(), randomize: Some("paper".into()), ..Default::default() };
        protocol.check_names().unwrap();
        assert_eq!(protocol.assumed_joint_model(), joint_model::REFERENCE);
        let (a, b) = (protocol.trial("C1", 0), protocol.trial("C1", 1));
        assert_eq!(a, Protocol::default().trial("C1", 0), "the forces and h_cmd are the protocol's own draw");
        let (ja, jb) = (protocol.robot_joint_model(&a).unwrap(), protocol.robot_joint_model(&b).unwrap());
        assert_eq!(ja, protocol.robot_joint_model(&a).unwrap());
        assert_ne!(ja.joints, jb.joints);
        let reference = JointModel::named(joint_model::REFERENCE).unwrap();
        let ratios: Vec<f64> = ja
            .joints
            .iter()
            .zip(&reference.joints)
            .flat_map(|(d, r)| {
                [d.armature_kgm2 / r.armature_kgm2, d.damping_nms / r.damping_nms, d.friction_nm / r.friction_nm]
            })
            .collect();
        assert!(ratios.iter().all(|r| (0.5..1.5).contains(r)), "{ratios:?}");
        assert!(ratios.iter().any(|r| *r < 0.7) && ratios.iter().any(|r| *r > 1.3), "the draw spans the range");
        let model = crate::model::urdf::h12();
        let (ra, rb) = (protocol.randomization(&a, model).unwrap(), protocol.randomization(&b, model).unwrap());
        assert_eq!(ra, protocol.randomization(&a, model).unwrap());
        assert_ne!(ra.kp_scale, rb.kp_scale);
        assert!(Protocol::default().randomization(&a, model).is_none());
        let unknown = Protocol { randomize: Some("legged_gym".into()), ..Default::default() };
        assert!(unknown.check_names().unwrap_err().contains("unknown randomization"));
        let missing = Protocol { joint_model: "nope".into(), ..Default::default() };
        assert!(missing.check_names().is_err());
    }
}
