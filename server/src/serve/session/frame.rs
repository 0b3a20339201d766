//! The frames sent to the viewers (one `state` message every period) and building them from the
//! last tick.

use std::sync::atomic::Ordering;

use nalgebra::Vector3;
use serde::Serialize;

use super::Session;
use crate::robot::SafetyStatus;
use crate::serve::balance::{BalanceFrame, balance_of};

impl Session {
    /// The state frame the browsers draw (world frame unless said otherwise).
    pub fn frame(&mut self, loop_stats: LoopStats) -> StateFrame {
        let safety = self.safety();
        let robot = self.robot.kind();
        let (state, report, view) = self.last.as_ref().expect("a tick ran at construction");
        let truth = view.truth.as_ref();
        let bodies = view
            .bodies
            .iter()
            .map(|p| {
                let (t, r) = (p.translation.vector, p.rotation);
                [t.x, t.y, t.z, r.i, r.j, r.k, r.w].map(|v| v as f32)
            })
            .collect();
        let explanation = self.control.perception.explanation();
        let model = crate::model::urdf::h12();
        let hands = [0, 1].map(|i| {
            let est = report.estimated_forces_world_n[i];
            let truth = truth.map(|t| t.hand_forces_world_n[i]);
            let explain = explanation.map(|arms| {
                let arm = &arms[i];
                let speed =
                    arm.joints.iter().map(|&j| state.dq_radps.get(j).map_or(0.0, |v| v.abs())).fold(0.0, f64::max);
                HandExplanation {
                    joints: arm
                        .joints
                        .iter()
                        .map(|&j| model.joints[j].name.trim_end_matches("_joint").to_string())
                        .collect(),
                    tau_measured_nm: arm.tau_measured_nm.iter().map(|&v| v as f32).collect(),
                    tau_model_nm: arm.tau_model_nm.iter().map(|&v| v as f32).collect(),
                    residual_nm: arm.residual_nm.iter().map(|&v| v as f32).collect(),
                    contribution_n: arm.contribution_n.iter().map(v3).collect(),
                    arm_speed_radps: speed as f32,
                    confidence: report.confidence[i] as f32,
                }
            });
            HandFrame {
                explain,
                point_m: v3(&view.hand_points_world_m[i]),
                force_true_n: truth.map(|t| v3(&t)),
                force_estimated_n: v3(&est),
                force_encoder_n: v3(&report.encoder_forces_world_n[i]),
                error_n: truth.map(|t| (est - t).norm() as f32),
                sigma_min_m: report.estimates[i].sigma_min_m as f32,
                near_singular: report.estimates[i].near_singular,
            }
        });
        let pelvis = view.bodies[self.pelvis_body];
        let feet = truth.map(|t| {
            [0, 1].map(|i| {
                let f = t.foot_forces_world_n[i];
                FootFrame { force_n: v3(&f), contact: f.z > 5.0 }
            })
        });
        let fallen = self.fallen_at_s.is_some();
        let (balance, com) = balance_of(model, self.feet_bodies, view, state.time_s, self.last_com);
        self.last_com = Some((state.time_s, com));
        StateFrame {
            kind: "state",
            robot,
            ground_truth: truth.is_some(),
            safety,
            time_s: state.time_s as f32,
            wall_time_ms: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64() * 1e3),
            command_seq: self.command_seq,
            paused: self.paused,
            speed: self.speed as f32,
            controller: report.controller.clone(),
            oracle_forces: self.control.oracle_forces,
            estimator: self.control.perception.estimator.name(),
            encoder_force_filter_s: self.control.effective_encoder_force_filter_s() as f32,
            fallen,
            fall_reason: self.fall_reason.clone(),
            standing_s: (self.fallen_at_s.unwrap_or(self.time_s) - self.standing_since_s) as f32,
            bodies,
            q_rad: state.q_rad.iter().map(|v| *v as f32).collect(),
            upper_body_target_rad: self.targets.upper_body_rad.iter().map(|v| *v as f32).collect(),
            hands,
            latent: (!report.output.latent.is_empty()).then(|| report.output.latent.clone()),
            base_velocity_estimated_mps: (report.output.him.len() >= 3)
                .then(|| [0, 1, 2].map(|i| report.output.him[i])),
            base_velocity_true_mps: truth.map(|t| v3(&(pelvis.rotation.inverse() * t.base_linvel_world_mps))),
            base_height_m: pelvis.translation.vector.z as f32,
            base_height_command_m: self.targets.base_height_m as f32,
            torso_tilt_deg: view.torso_tilt_deg() as f32,
            feet,
            balance,
            auto_reset: self.auto_reset,
            blend_remaining_s: report.blend_remaining_s as f32,
            tick_compute_us: (self.last_tick_compute_s * 1e6) as f32,
            loop_period_us: loop_stats.last_period_us,
            probe_running: self.probe_running.load(Ordering::Relaxed),
            recording: self.recording.as_ref().and_then(|p| p.file_name()).map(|f| f.to_string_lossy().into_owned()),
        }
    }
}

fn v3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// Timing of the server's loop, reported in each frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct LoopStats {
    /// Wall time between the last two loop wake-ups, µs (20,000 when on pace).
    pub last_period_us: f32,
}

/// One hand in a state frame (world frame).
#[derive(Clone, Debug, Serialize)]
pub struct HandFrame {
    /// The hand point, m.
    pub point_m: [f32; 3],
    /// Simulation only.
    pub force_true_n: Option<[f32; 3]>,
    /// The active estimator's force on the hand, N.
    pub force_estimated_n: [f32; 3],
    /// What FAME's encoder is given: the low-passed estimate (or the truth with oracle forces).
    pub force_encoder_n: [f32; 3],
    /// Magnitude of the estimate's error against the true force, N (simulation only).
    pub error_n: Option<f32>,
    /// Smallest singular value of the hand point's Jacobian, m/rad (small near a singular pose).
    pub sigma_min_m: f32,
    /// Whether the pose is near singular and the estimate damped.
    pub near_singular: bool,
    /// Why the estimate is what it is (the estimator debugger).
    pub explain: Option<HandExplanation>,
}

/// One hand's estimate explained, per arm joint (torso to hand).
#[derive(Clone, Debug, Serialize)]
pub struct HandExplanation {
    /// The arm's joints (their names without `_joint`).
    pub joints: Vec<String>,
    /// The motors' measured torques, N m.
    pub tau_measured_nm: Vec<f32>,
    /// The torques the estimator's model expects with no hand force, N m.
    pub tau_model_nm: Vec<f32>,
    /// What the force is solved from, N m (the dynamic estimator's low-passed).
    pub residual_nm: Vec<f32>,
    /// Each joint's share of `force_estimated_n`, world frame, N: they sum to it.
    pub contribution_n: Vec<[f32; 3]>,
    /// The arm's fastest joint, rad/s.
    pub arm_speed_radps: f32,
    /// How far the estimate is trusted now, in [0, 1] (1 below 0.2 rad/s, 0 from 0.6 rad/s or
    /// near a singular pose).
    pub confidence: f32,
}

/// One foot's ground reaction in a state frame (simulation only).
#[derive(Clone, Debug, Serialize)]
pub struct FootFrame {
    /// Ground reaction force on the foot, world frame, N.
    pub force_n: [f32; 3],
    /// Whether the foot bears more than 5 N vertically.
    pub contact: bool,
}

/// One `state` message.
#[derive(Clone, Debug, Serialize)]
pub struct StateFrame {
    /// The message type, always `state`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// `simulation` or `unitree-dds`.
    pub robot: &'static str,
    /// Whether the truth fields are filled (simulation only).
    pub ground_truth: bool,
    /// A real robot's safety supervisor.
    pub safety: Option<SafetyStatus>,
    /// The robot's clock, s.
    pub time_s: f32,
    /// When the server built this frame, its wall clock, ms since 1970: a page tells from it how
    /// far behind it shows the robot (the badge).
    pub wall_time_ms: f64,
    /// Sequence number of the last command applied (see `Ack::seq`).
    pub command_seq: u64,
    /// Whether simulated time is stopped.
    pub paused: bool,
    /// Simulated seconds per wall second.
    pub speed: f32,
    /// Name of the active controller.
    pub controller: String,
    /// Whether the encoder gets the true hand forces instead of the estimate.
    pub oracle_forces: bool,
    /// The hand-force estimator feeding the controllers, and the low-pass the encoder adds, s.
    pub estimator: &'static str,
    /// Time constant of that low-pass, s.
    pub encoder_force_filter_s: f32,
    /// Whether the robot counts as fallen.
    pub fallen: bool,
    /// Why the robot counts as fallen, in words.
    pub fall_reason: Option<String>,
    /// Time standing since the last reset (until the fall), s.
    pub standing_s: f32,
    /// World pose of every body in model order: [x, y, z, qx, qy, qz, qw].
    pub bodies: Vec<[f32; 7]>,
    /// Joint angles, motor order.
    pub q_rad: Vec<f32>,
    /// The operator's upper-body targets q_ub (15), rad.
    pub upper_body_target_rad: Vec<f32>,
    /// Left and right hand.
    pub hands: [HandFrame; 2],
    /// z_t (8) for FAME controllers.
    pub latent: Option<Vec<f32>>,
    /// The HIM estimate of the pelvis velocity, pelvis frame (policies with an estimator).
    pub base_velocity_estimated_mps: Option<[f32; 3]>,
    /// The true pelvis velocity, pelvis frame, m/s (simulation only).
    pub base_velocity_true_mps: Option<[f32; 3]>,
    /// Pelvis height above the ground (world z), m.
    pub base_height_m: f32,
    /// Commanded base height h_cmd, m.
    pub base_height_command_m: f32,
    /// The torso's tilt from upright, degrees.
    pub torso_tilt_deg: f32,
    /// Ground reaction forces (simulation only).
    pub feet: Option<[FootFrame; 2]>,
    /// The centre of mass, support polygon, centre of pressure and capture point.
    pub balance: BalanceFrame,
    /// Whether the robot restarts standing by itself after a fall.
    pub auto_reset: bool,
    /// Time left in a blend between controllers, s.
    pub blend_remaining_s: f32,
    /// Compute time of the last control tick (control and physics), µs.
    pub tick_compute_us: f32,
    /// Wall time between the server loop's last two wake-ups, µs.
    pub loop_period_us: f32,
    /// Whether an envelope probe runs in the background.
    pub probe_running: bool,
    /// The `.rrd` file the record button is writing, if any.
    pub recording: Option<String>,
}
