//! Probes the paper lacks: the directional envelope (for a pose and a controller, the smallest
//! force that topples the robot, over a sphere of directions on one or both hands) and step
//! loads (a sudden mass in one or both hands: the largest the robot survives).

use std::sync::atomic::{AtomicUsize, Ordering};

use serde::Serialize;

use super::{Protocol, TrialSpec, run_trial};
use crate::control::ControlLoop;
use crate::model::{JointTables, urdf};
use crate::sim::{Physics, PhysicsEngine, SimConfig};

/// Which hands a probe's force acts on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Hands {
    /// The left hand only.
    Left,
    /// The right hand only.
    Right,
    /// The same force on both hands.
    Both,
}

impl Hands {
    fn forces(&self, f: [f64; 3]) -> [[f64; 3]; 2] {
        match self {
            Hands::Left => [f, [0.0; 3]],
            Hands::Right => [[0.0; 3], f],
            Hands::Both => [f, f],
        }
    }
}

/// `n` directions spread evenly over the sphere (a Fibonacci lattice).
pub fn sphere_directions(n: usize) -> Vec<[f64; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            [r * phi.cos(), r * phi.sin(), z]
        })
        .collect()
}

/// One probe worker's robot and controllers.
pub struct ProbeRig {
    sim: Box<dyn PhysicsEngine>,
    control: ControlLoop,
    /// An upper-body pose that replaces the configuration's preset.
    pose_override: Option<Vec<f64>>,
}

impl ProbeRig {
    /// A rig with `com_balance` and the bundles at `bundles` (name, folder).
    pub fn new(bundles: &[(String, std::path::PathBuf)]) -> Result<ProbeRig, String> {
        Ok(ProbeRig {
            sim: Physics::Rapier.open(SimConfig::default()).map_err(|e| e.to_string())?,
            control: ControlLoop::with_bundles(bundles)?,
            pose_override: None,
        })
    }

    /// The rig's engine is the protocol's (opened anew when a protocol names another engine).
    fn engine_for(&mut self, protocol: &Protocol) -> Result<(), String> {
        if self.sim.physics() != protocol.physics {
            self.sim = protocol.physics.open(SimConfig::default()).map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    /// Probe this upper-body pose q_ub (15, rad) instead of the configurations' presets.
    pub fn set_pose(&mut self, upper_body_rad: Option<Vec<f64>>) {
        self.pose_override = upper_body_rad;
    }

    /// Whether the robot stands the horizon with these forces.
    pub fn stands(
        &mut self,
        controller: &str,
        config: &str,
        forces_n: [[f64; 3]; 2],
        onset_s: f64,
        protocol: &Protocol,
    ) -> Result<bool, String> {
        let spec = TrialSpec {
            config: config.into(),
            trial: 0,
            forces_n,
            base_height_m: 1.0,
            force_onset_s: onset_s,
            upper_body_rad: self.pose_override.clone(),
            pose_chosen_at_s: None,
        };
        self.engine_for(protocol)?;
        Ok(run_trial(self.sim.as_mut(), &mut self.control, controller, &spec, protocol)?.success)
    }
}

/// When the demo's pose is chosen after the start, s: the robot has settled at the nominal pose.
pub const DEMO_POSE_CHOSEN_AT_S: f64 = 1.0;

/// The UI's "hold 5 kg" demo: C1 with 5 kg in both hands, C5 with 5 kg in either hand (world
/// frame, N), and C1 chosen with nothing in the hands (the swing alone).
pub fn demo_cases() -> Vec<(&'static str, &'static str, [[f64; 3]; 2])> {
    let load = [0.0, 0.0, -5.0 * crate::model::STANDARD_GRAVITY_MPS2];
    vec![
        ("C1, unloaded", "C1", [[0.0; 3]; 2]),
        ("C1, 5 kg in both hands", "C1", [load, load]),
        ("C5, 5 kg in the left hand", "C5", [load, [0.0; 3]]),
        ("C5, 5 kg in the right hand", "C5", [[0.0; 3], load]),
    ]
}

impl ProbeRig {
    /// The demo as an operator runs it: the robot stands at the nominal pose, the pose `config`
    /// is chosen at [`DEMO_POSE_CHOSEN_AT_S`] (the arms swing to it on the shaped targets) and the
    /// load arrives `load_delay_s` later, h_cmd 1.0, for the protocol's horizon; `trial` picks the
    /// draw of a `random` joint model (or of `--randomize`).
    pub fn demo(
        &mut self,
        controller: &str,
        config: &str,
        forces_n: [[f64; 3]; 2],
        load_delay_s: f64,
        trial: usize,
        protocol: &Protocol,
    ) -> Result<super::TrialResult, String> {
        let spec = TrialSpec {
            config: config.into(),
            trial,
            forces_n,
            base_height_m: 1.0,
            force_onset_s: DEMO_POSE_CHOSEN_AT_S + load_delay_s,
            upper_body_rad: self.pose_override.clone(),
            pose_chosen_at_s: Some(DEMO_POSE_CHOSEN_AT_S),
        };
        self.engine_for(protocol)?;
        run_trial(self.sim.as_mut(), &mut self.control, controller, &spec, protocol)
    }
}

/// The envelope in one direction: the smallest force along it that topples the robot.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct EnvelopePoint {
    /// Unit direction of the force, world frame (x, y, z).
    pub direction: [f64; 3],
    /// The smallest magnitude found to topple the robot, N (or the probe's maximum if none did).
    pub critical_n: f64,
    /// Whether some magnitude up to the probe's maximum toppled the robot.
    pub toppled: bool,
}

/// Why an envelope probe gave no envelope.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EnvelopeError {
    /// The pose does not stand even without a load: there is no envelope to find.
    #[error("the robot falls in this pose with no load at all: there is no envelope to find")]
    FallsUnloaded,
    /// The probe was cancelled before it finished.
    #[error("the probe was cancelled")]
    Cancelled,
    /// A trial could not run (the message says why).
    #[error("{0}")]
    Failed(String),
}

impl From<String> for EnvelopeError {
    fn from(e: String) -> Self {
        EnvelopeError::Failed(e)
    }
}

/// Bisection on the magnitude per direction, directions spread over `jobs` threads; first one
/// unloaded trial (a pose that falls without a load has no envelope). `cancel`, when set,
/// stops the probe at its next trial.
#[allow(clippy::too_many_arguments)]
pub fn directional_envelope(
    bundles: &[(String, std::path::PathBuf)],
    controller: &str,
    config: &str,
    upper_body_rad: Option<&[f64]>,
    hands: Hands,
    directions: usize,
    max_n: f64,
    tolerance_n: f64,
    protocol: &Protocol,
    jobs: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: Option<&std::sync::atomic::AtomicBool>,
) -> Result<Vec<EnvelopePoint>, EnvelopeError> {
    let cancelled = || cancel.is_some_and(|c| c.load(Ordering::Relaxed));
    {
        let mut rig = ProbeRig::new(bundles)?;
        rig.set_pose(upper_body_rad.map(<[f64]>::to_vec));
        if !rig.stands(controller, config, [[0.0; 3]; 2], 0.0, protocol)? {
            return Err(EnvelopeError::FallsUnloaded);
        }
    }
    let dirs = sphere_directions(directions);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Vec<Result<(usize, EnvelopePoint), String>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..jobs.max(1))
            .map(|_| {
                let (dirs, next, done) = (&dirs, &next, &done);
                s.spawn(move || {
                    let mut out = Vec::new();
                    let mut rig = match ProbeRig::new(bundles) {
                        Ok(mut rig) => {
                            rig.set_pose(upper_body_rad.map(<[f64]>::to_vec));
                            rig
                        }
                        Err(e) => {
                            out.push(Err(e));
                            return out;
                        }
                    };
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(d) = dirs.get(i) else { break };
                        let at = |m: f64| hands.forces(d.map(|c| c * m));
                        let point = (|| -> Result<EnvelopePoint, String> {
                            if cancelled() {
                                return Err(CANCELLED.into());
                            }
                            if rig.stands(controller, config, at(max_n), 0.0, protocol)? {
                                return Ok(EnvelopePoint { direction: *d, critical_n: max_n, toppled: false });
                            }
                            let (mut lo, mut hi) = (0.0, max_n);
                            while hi - lo > tolerance_n {
                                if cancelled() {
                                    return Err(CANCELLED.into());
                                }
                                let mid = 0.5 * (lo + hi);
                                if rig.stands(controller, config, at(mid), 0.0, protocol)? {
                                    lo = mid;
                                } else {
                                    hi = mid;
                                }
                            }
                            Ok(EnvelopePoint { direction: *d, critical_n: hi, toppled: true })
                        })();
                        out.push(point.map(|p| (i, p)));
                        progress(done.fetch_add(1, Ordering::Relaxed) + 1, dirs.len());
                    }
                    out
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("probe worker")).collect()
    });
    if cancelled() {
        return Err(EnvelopeError::Cancelled);
    }
    let mut points = results.into_iter().collect::<Result<Vec<_>, _>>()?;
    points.sort_by_key(|(i, _)| *i);
    Ok(points.into_iter().map(|(_, p)| p).collect())
}

/// A worker's error when it stopped for a cancel (the caller reports [`EnvelopeError::Cancelled`]).
const CANCELLED: &str = "cancelled";

/// The largest mass (kg) that the robot survives when it is suddenly hung from the hands at
/// `onset_s` (a downward force m g on each chosen hand), by bisection.
#[allow(clippy::too_many_arguments)]
pub fn largest_step_load(
    rig: &mut ProbeRig,
    controller: &str,
    config: &str,
    hands: Hands,
    max_kg: f64,
    tolerance_kg: f64,
    onset_s: f64,
    protocol: &Protocol,
) -> Result<f64, String> {
    let g = crate::model::STANDARD_GRAVITY_MPS2;
    let at = |m: f64| hands.forces([0.0, 0.0, -m * g]);
    if rig.stands(controller, config, at(max_kg), onset_s, protocol)? {
        return Ok(max_kg);
    }
    let (mut lo, mut hi) = (0.0, max_kg);
    while hi - lo > tolerance_kg {
        let mid = 0.5 * (lo + hi);
        if rig.stands(controller, config, at(mid), onset_s, protocol)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(lo)
}

/// How a controller stands (what a user sees in a demo): where the feet end up against the
/// default pose's placement, how still the pelvis is, whether the feet shuffle.
#[derive(Clone, Debug, Serialize)]
pub struct StanceQuality {
    /// Name of the controller measured.
    pub controller: String,
    /// The configuration (upper-body preset) stood in.
    pub config: String,
    /// World-frame force on each hand, N.
    pub forces_n: [[f64; 3]; 2],
    /// Whether the robot stood the whole horizon.
    pub stood: bool,
    /// Each foot's (left, right) horizontal offset at the horizon from where the default pose
    /// puts it, both relative to the pelvis (in the pelvis's heading frame), m.
    pub foot_offset_m: [f64; 2],
    /// RMS of the pelvis's linear velocity over the horizon's second half, m/s (NaN if the robot
    /// fell before it).
    pub pelvis_velocity_rms_mps: f64,
    /// Each foot's horizontal path in the world after the first second, m (shuffling; a foot
    /// that holds its place travels millimetres).
    pub foot_travel_m: [f64; 2],
}

/// Runs `controller` for the protocol's horizon on `config` (h_cmd 1.0) with `forces_n` from the
/// start and measures [`StanceQuality`].
pub fn stance_quality(
    rig: &mut ProbeRig,
    controller: &str,
    config: &str,
    forces_n: [[f64; 3]; 2],
    protocol: &Protocol,
) -> Result<StanceQuality, String> {
    use nalgebra::{Isometry3, UnitQuaternion, Vector3};
    let model = urdf::h12();
    let tables = JointTables::h12();
    let feet = crate::sim::FOOT_BODIES.map(|n| model.body_index(n).ok_or_else(|| format!("the model has no {n}")));
    let feet = [feet[0].clone()?, feet[1].clone()?];
    // The default pose's feet relative to the pelvis (level, so the heading frame is the pelvis's).
    let mut data = crate::dynamics::Data::new(model);
    crate::dynamics::forward_kinematics(model, &mut data, &Isometry3::identity(), &tables.default_pose());
    let nominal = feet.map(|f| data.world_from_body[f].translation.vector);
    let horizon = protocol.horizon_s;
    let mut last_feet: Option<[Vector3<f64>; 2]> = None;
    let mut travel = [0.0f64; 2];
    let (mut sum_v2, mut samples) = (0.0f64, 0usize);
    let mut offsets = [f64::NAN; 2];
    let spec = TrialSpec {
        config: config.into(),
        trial: 0,
        forces_n,
        base_height_m: 1.0,
        force_onset_s: 0.0,
        upper_body_rad: rig.pose_override.clone(),
        pose_chosen_at_s: None,
    };
    rig.engine_for(protocol)?;
    let result =
        super::run_trial_observed(rig.sim.as_mut(), &mut rig.control, controller, &spec, protocol, &mut |view| {
            let t = view.sim.time_s();
            let pelvis = view.state.base_pose;
            let now = feet.map(|f| view.sim.body_pose(f).translation.vector);
            if t > 1.0 {
                if let Some(prev) = last_feet {
                    for k in 0..2 {
                        travel[k] += (now[k] - prev[k]).xy().norm();
                    }
                }
                last_feet = Some(now);
            }
            if t >= 0.5 * horizon {
                sum_v2 += view.state.base_linvel_world_mps.norm_squared();
                samples += 1;
            }
            // The feet in the pelvis's heading frame (yaw only), against the default pose's.
            let (_, _, yaw) = pelvis.rotation.euler_angles();
            let heading = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw).inverse();
            for k in 0..2 {
                offsets[k] = (heading * (now[k] - pelvis.translation.vector) - nominal[k]).xy().norm();
            }
        })?;
    Ok(StanceQuality {
        controller: controller.into(),
        config: config.into(),
        forces_n,
        stood: result.success,
        foot_offset_m: offsets,
        // NaN when the robot fell before the second half: no figure, not a still pelvis.
        pelvis_velocity_rms_mps: if samples > 0 { (sum_v2 / samples as f64).sqrt() } else { f64::NAN },
        foot_travel_m: travel,
    })
}
