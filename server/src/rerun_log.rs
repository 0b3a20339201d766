//! Rerun logging of the robot: link transforms with their geometry, hand forces (true and
//! estimated) as arrows, named time series (joints, forces, z_t, Î_t, base, contacts), the
//! controller's name and events, on the `sim_time` timeline.
//!
//! A [`RerunLogger`] owns a thread: the control side hands it [`Sample`]s and [`Event`]s over a
//! bounded channel with `try_send`, so a slow viewer or disk drops samples (counted) and never
//! blocks control. The thread writes to a live sink (`--rerun connect|save|spawn`) and, while the
//! UI's record button is on, to a session file as well.
//!
//! Crate version: rerun 0.36.3, the newest whose Rust requirement (1.95) this project's toolchain
//! meets (0.41 wants 1.98). Its viewer is `pip install rerun-sdk==0.36.3` or
//! `cargo install rerun-cli@0.36.3 --locked`; Rerun's viewers read recordings of their own and the
//! previous minor version only.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};

use nalgebra::Vector3;
use rerun::{RecordingStream, RecordingStreamBuilder};

use crate::control::{Targets, TickReport};
use crate::model::{Geometry, RobotModel};
use crate::robot::{RobotState, RobotView};

/// Where the live log goes.
#[derive(Clone, Debug, PartialEq)]
pub enum RerunTarget {
    /// A running viewer's gRPC proxy (default `rerun+http://127.0.0.1:9876/proxy`).
    Connect(Option<String>),
    /// An `.rrd` file.
    Save(PathBuf),
    /// Start a viewer (`rerun` on PATH) and stream to it.
    Spawn,
}

impl std::str::FromStr for RerunTarget {
    type Err = String;

    fn from_str(s: &str) -> Result<RerunTarget, String> {
        match s.split_once('=') {
            None if s == "connect" => Ok(RerunTarget::Connect(None)),
            None if s == "spawn" => Ok(RerunTarget::Spawn),
            Some(("connect", addr)) if !addr.is_empty() => Ok(RerunTarget::Connect(Some(proxy_url(addr)))),
            Some(("save", file)) if !file.is_empty() => Ok(RerunTarget::Save(PathBuf::from(file))),
            _ => Err(format!("`{s}`: expected connect[=ADDR], save=FILE.rrd or spawn")),
        }
    }
}

/// `HOST:PORT` or a full URL to Rerun's gRPC proxy URL.
fn proxy_url(addr: &str) -> String {
    if addr.contains("://") { addr.to_string() } else { format!("rerun+http://{addr}/proxy") }
}

const APP_ID: &str = "fame";
const TIMELINE: &str = "sim_time";

/// Opens a stream to `target`.
pub fn open(target: &RerunTarget, recording: &str) -> anyhow::Result<RecordingStream> {
    // Chunks of 100 ms: the live sinks' default (8 ms) made one chunk per entity per tick, which
    // measured 10 MB/s where 100 ms chunks take a tenth of that; 0.1 s of lag is not noticeable.
    let batching =
        rerun::log::ChunkBatcherConfig { flush_tick: std::time::Duration::from_millis(100), ..Default::default() };
    let builder = RecordingStreamBuilder::new(APP_ID).recording_name(recording).batcher_config(batching);
    Ok(match target {
        RerunTarget::Connect(None) => builder.connect_grpc()?,
        RerunTarget::Connect(Some(url)) => builder.connect_grpc_opts(url.clone())?,
        RerunTarget::Save(path) => builder.save(path)?,
        RerunTarget::Spawn => builder.spawn()?,
    })
}

/// One control tick as Rerun shows it (world frame unless said otherwise; SI units).
#[derive(Clone, Debug, Default)]
pub struct Sample {
    /// Time of the state the controller saw, s.
    pub time_s: f64,
    /// The active controller and the estimator feeding it, e.g. `fame (dynamic estimator)`.
    pub controller: String,
    /// World pose of every body: translation and unit quaternion (x, y, z, w).
    pub bodies: Vec<([f32; 3], [f32; 4])>,
    /// Joint angles, motor order, rad.
    pub q_rad: Vec<f32>,
    /// Joint rates, motor order, rad/s.
    pub dq_radps: Vec<f32>,
    /// Measured joint torques, motor order, N m.
    pub tau_nm: Vec<f32>,
    /// Where the left and right hand points are, m.
    pub hand_points_m: [[f32; 3]; 2],
    /// Simulation only (a real robot has no ground truth).
    pub hand_forces_true_n: Option<[[f32; 3]; 2]>,
    /// The estimated left and right hand forces, N.
    pub hand_forces_estimated_n: [[f32; 3]; 2],
    /// The encoder's latent z_t (FAME; empty for other controllers).
    pub latent: Vec<f32>,
    /// Î_t: the estimated pelvis velocity (3, pelvis frame) and the HIM latent.
    pub him: Vec<f32>,
    /// The pelvis's true linear velocity, pelvis frame, m/s (simulation only).
    pub base_velocity_true_mps: Option<[f32; 3]>,
    /// The pelvis origin's height, m.
    pub base_height_m: f32,
    /// The commanded base height, m.
    pub base_height_command_m: f32,
    /// The torso's tilt from upright, degrees.
    pub torso_tilt_deg: f32,
    /// The ground's force on the left and right foot, N (simulation only).
    pub foot_forces_n: Option<[[f32; 3]; 2]>,
}

impl Sample {
    /// The sample of a tick: `state` was the controller's input, `report` its output; `view`
    /// is the robot after the period (its bodies are drawn; the truth where there is one).
    pub fn from_tick(view: &RobotView, state: &RobotState, report: &TickReport, targets: &Targets) -> Sample {
        let f = |v: &Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        let pelvis = view.bodies[0];
        let truth = view.truth.as_ref();
        Sample {
            time_s: state.time_s,
            controller: format!("{} ({} estimator)", report.controller, report.estimator),
            bodies: view
                .bodies
                .iter()
                .map(|p| {
                    let r = p.rotation;
                    (f(&p.translation.vector), [r.i as f32, r.j as f32, r.k as f32, r.w as f32])
                })
                .collect(),
            q_rad: state.q_rad.iter().map(|v| *v as f32).collect(),
            dq_radps: state.dq_radps.iter().map(|v| *v as f32).collect(),
            tau_nm: state.tau_measured_nm.iter().map(|v| *v as f32).collect(),
            hand_points_m: view.hand_points_world_m.map(|p| f(&p)),
            hand_forces_true_n: truth.map(|t| t.hand_forces_world_n.map(|v| f(&v))),
            hand_forces_estimated_n: report.estimated_forces_world_n.map(|v| f(&v)),
            latent: report.output.latent.clone(),
            him: report.output.him.clone(),
            base_velocity_true_mps: truth.map(|t| f(&(pelvis.rotation.inverse() * t.base_linvel_world_mps))),
            base_height_m: pelvis.translation.vector.z as f32,
            base_height_command_m: targets.base_height_m as f32,
            torso_tilt_deg: view.torso_tilt_deg() as f32,
            foot_forces_n: truth.map(|t| t.foot_forces_world_n.map(|v| f(&v))),
        }
    }
}

/// Something that happened, shown in the `events` log.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// The robot was reset: standing in a preset, or (`None`) in its current pose.
    Reset {
        /// The preset's name, if it was one.
        preset: Option<String>,
    },
    /// The robot fell.
    Fall {
        /// Why it counts as fallen.
        reason: String,
    },
    /// Another controller took over.
    ControllerSwitch {
        /// The new controller's name.
        to: String,
    },
    /// The upper body was sent to a preset.
    Preset {
        /// The preset's name.
        name: String,
    },
    /// The hand forces were set.
    ForceChange {
        /// The new left and right hand forces, world frame, N.
        forces_n: [[f64; 3]; 2],
    },
    /// Free text.
    Note(String),
}

impl Event {
    fn text(&self) -> (String, &'static str) {
        let info = rerun::TextLogLevel::INFO;
        match self {
            Event::Reset { preset } => (format!("reset ({})", preset.as_deref().unwrap_or("current pose")), info),
            Event::Fall { reason } => (format!("fall: {reason}"), rerun::TextLogLevel::WARN),
            Event::ControllerSwitch { to } => (format!("controller -> {to}"), info),
            Event::Preset { name } => (format!("preset {name}"), info),
            Event::ForceChange { forces_n: [l, r] } => (
                format!(
                    "hand forces: left [{:.1}, {:.1}, {:.1}] N, right [{:.1}, {:.1}, {:.1}] N",
                    l[0], l[1], l[2], r[0], r[1], r[2]
                ),
                info,
            ),
            Event::Note(text) => (text.clone(), info),
        }
    }
}

/// What the logger thread is asked to do.
enum Item {
    Sample(Box<Sample>),
    Event(f64, Event),
    StartFile(PathBuf, SyncSender<Result<(), String>>),
    StopFile(SyncSender<Result<(PathBuf, u64), String>>),
}

/// The logging thread's handle (cheap to clone).
#[derive(Clone)]
pub struct RerunLogger {
    tx: SyncSender<Item>,
    dropped: Arc<AtomicU64>,
    /// Whether any stream is open (so samples are worth building).
    active: Arc<AtomicBool>,
}

/// Samples queued at most (5 s at 50 Hz): beyond that, samples are dropped rather than waited for.
const QUEUE: usize = 250;

impl RerunLogger {
    /// Starts the thread with an optional live stream; the model's geometry is logged (static) to
    /// every stream as it opens.
    pub fn start(model: &RobotModel, live: Option<RecordingStream>) -> RerunLogger {
        let (tx, rx) = sync_channel(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let active = Arc::new(AtomicBool::new(live.is_some()));
        let statics = Statics::new(model);
        let flag = active.clone();
        std::thread::Builder::new()
            .name("fame-rerun".into())
            .spawn(move || run(rx, statics, live, flag))
            .expect("spawn the Rerun thread");
        RerunLogger { tx, dropped, active }
    }

    /// True while a live stream or a session file is open.
    pub fn is_active(&self) -> bool {
        self.active.load(Ordering::Relaxed)
    }

    /// Queues a sample; false (and counted) when the queue is full.
    pub fn sample(&self, sample: Sample) -> bool {
        match self.tx.try_send(Item::Sample(Box::new(sample))) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Queues an event at `time_s` (s) for the `events` log; dropped (and counted) when the queue
    /// is full.
    pub fn event(&self, time_s: f64, event: Event) {
        if self.tx.try_send(Item::Event(time_s, event)).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Samples dropped because the logger fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Starts writing the session to `path` as well (the UI's record button); waits for the file.
    /// Starts a session file without waiting (opening it and logging the static geometry, meshes
    /// included, can take the logger seconds behind its queue; the caller's loop must not stall):
    /// whether it opened arrives on the returned channel.
    pub fn start_file(&self, path: PathBuf) -> Receiver<Result<(), String>> {
        let (reply, answer) = sync_channel(1);
        if let Err(std::sync::mpsc::SendError(Item::StartFile(_, reply))) = self.tx.send(Item::StartFile(path, reply)) {
            let _ = reply.send(Err("the Rerun thread is gone".to_string()));
        }
        answer
    }

    /// Stops the session file without waiting: its path and size arrive on the returned channel
    /// once it is flushed.
    pub fn stop_file(&self) -> Receiver<Result<(PathBuf, u64), String>> {
        let (reply, answer) = sync_channel(1);
        if let Err(std::sync::mpsc::SendError(Item::StopFile(reply))) = self.tx.send(Item::StopFile(reply)) {
            let _ = reply.send(Err("the Rerun thread is gone".to_string()));
        }
        answer
    }
}

fn run(rx: Receiver<Item>, statics: Statics, live: Option<RecordingStream>, active: Arc<AtomicBool>) {
    let mut live = live.inspect(|rec| statics.log(rec));
    let mut file: Option<(PathBuf, RecordingStream)> = None;
    let mut last_controller = String::new();
    while let Ok(item) = rx.recv() {
        let streams: Vec<&RecordingStream> = live.iter().chain(file.iter().map(|(_, r)| r)).collect();
        match item {
            Item::Sample(sample) => {
                for rec in &streams {
                    log_sample(rec, &statics, &sample, sample.controller != last_controller);
                }
                last_controller = sample.controller.clone();
            }
            Item::Event(time_s, event) => {
                let (text, level) = event.text();
                for rec in &streams {
                    rec.set_duration_secs(TIMELINE, time_s);
                    let _ = rec.log("events", &rerun::TextLog::new(text.clone()).with_level(level));
                }
            }
            Item::StartFile(path, reply) => {
                let opened = if file.is_some() {
                    Err("a recording is already being written".to_string())
                } else {
                    open(&RerunTarget::Save(path.clone()), "fame session").map_err(|e| e.to_string())
                };
                let _ = reply.send(opened.map(|rec| {
                    statics.log(&rec);
                    file = Some((path, rec));
                    last_controller.clear();
                    active.store(true, Ordering::Relaxed);
                }));
            }
            Item::StopFile(reply) => {
                let result = match file.take() {
                    None => Err("no recording is being written".to_string()),
                    Some((path, rec)) => rec.flush_blocking().map_err(|e| e.to_string()).and_then(|_| {
                        drop(rec);
                        std::fs::metadata(&path).map(|m| (path.clone(), m.len())).map_err(|e| e.to_string())
                    }),
                };
                active.store(live.is_some(), Ordering::Relaxed);
                let _ = reply.send(result);
            }
        }
    }
    if let Some(rec) = live.take() {
        let _ = rec.flush_blocking();
    }
}

/// A link's shape as logged: entity path, origin translation and rotation (x, y, z, w) in the
/// link frame, geometry, colour (RGBA 0..1).
type Visual = (String, [f32; 3], [f32; 4], Geometry, [f32; 4]);

/// Entity paths and the static geometry, computed once.
struct Statics {
    body_paths: Vec<String>,
    visuals: Vec<Visual>,
    joint_names: Vec<String>,
}

impl Statics {
    fn new(model: &RobotModel) -> Statics {
        let body_paths: Vec<String> = model.bodies.iter().map(|b| format!("world/robot/{}", b.name)).collect();
        let mut visuals = Vec::new();
        for (b, body) in model.bodies.iter().enumerate() {
            for (k, shape) in body.visuals.iter().enumerate() {
                let t = shape.origin.translation.vector;
                let r = shape.origin.rotation;
                visuals.push((
                    format!("{}/visual_{k}", body_paths[b]),
                    [t.x as f32, t.y as f32, t.z as f32],
                    [r.i as f32, r.j as f32, r.k as f32, r.w as f32],
                    shape.geometry.clone(),
                    shape.rgba.unwrap_or([0.7, 0.7, 0.72, 1.0]).map(|c| c as f32),
                ));
            }
        }
        Statics { body_paths, visuals, joint_names: model.joints.iter().map(|j| j.name.clone()).collect() }
    }

    /// The world's axes convention, the ground, every link's shapes and the plots' series names
    /// (static).
    fn log(&self, rec: &RecordingStream) {
        let names = |path: &str, names: Vec<String>| {
            let _ = rec.log_static(path, &rerun::SeriesLines::new().with_names(names));
        };
        for series in ["q", "dq", "tau"] {
            names(&format!("plots/joints/{series}"), self.joint_names.clone());
        }
        let xyz = || ["x", "y", "z"].map(String::from).to_vec();
        for hand in ["left", "right"] {
            for which in ["true", "estimated"] {
                names(&format!("plots/hand_force/{hand}/{which}"), xyz());
            }
        }
        for which in ["true", "estimated"] {
            names(&format!("plots/base_velocity/{which}"), xyz());
        }
        names("plots/latent", (0..8).map(|k| format!("z{k}")).collect());
        names("plots/contact_fz", vec!["left".into(), "right".into()]);
        let _ = rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP());
        let _ = rec.log_static(
            "world/ground",
            &rerun::Boxes3D::from_centers_and_sizes([[0.0, 0.0, -0.005]], [[6.0, 6.0, 0.01]])
                .with_colors([rerun::Color::from_unmultiplied_rgba(200, 204, 210, 255)])
                .with_fill_mode(rerun::FillMode::Solid),
        );
        for (path, t, r, geometry, rgba) in &self.visuals {
            let color = rerun::Color::from_unmultiplied_rgba(
                (rgba[0] * 255.0) as u8,
                (rgba[1] * 255.0) as u8,
                (rgba[2] * 255.0) as u8,
                (rgba[3] * 255.0) as u8,
            );
            let mut translation = *t;
            // Rerun's capsules start at the origin and run +z; URDF's are centred.
            if let Geometry::Capsule { length_m, .. } = geometry {
                let half = rotate(*r, [0.0, 0.0, -(*length_m as f32) / 2.0]);
                translation = [t[0] + half[0], t[1] + half[1], t[2] + half[2]];
            }
            let _ = rec.log_static(
                path.as_str(),
                &rerun::Transform3D::from_translation_rotation(translation, rerun::Quaternion::from_xyzw(*r)),
            );
            let solid = rerun::FillMode::Solid;
            let _ = match geometry {
                Geometry::Box { size_m } => rec.log_static(
                    path.as_str(),
                    &rerun::Boxes3D::from_sizes([[size_m.x as f32, size_m.y as f32, size_m.z as f32]])
                        .with_colors([color])
                        .with_fill_mode(solid),
                ),
                Geometry::Cylinder { radius_m, length_m } => rec.log_static(
                    path.as_str(),
                    &rerun::Cylinders3D::from_lengths_and_radii([*length_m as f32], [*radius_m as f32])
                        .with_colors([color])
                        .with_fill_mode(solid),
                ),
                Geometry::Capsule { radius_m, length_m } => rec.log_static(
                    path.as_str(),
                    &rerun::Capsules3D::from_lengths_and_radii([*length_m as f32], [*radius_m as f32])
                        .with_colors([color])
                        .with_fill_mode(solid),
                ),
                Geometry::Sphere { radius_m } => rec.log_static(
                    path.as_str(),
                    &rerun::Ellipsoids3D::from_radii([*radius_m as f32]).with_colors([color]).with_fill_mode(solid),
                ),
                Geometry::Mesh { path: file, .. } => match rerun::Asset3D::from_file_path(Path::new(file)) {
                    Ok(asset) => rec.log_static(
                        path.as_str(),
                        &asset.with_albedo_factor(rerun::datatypes::Rgba32::from_unmultiplied_rgba(
                            (rgba[0] * 255.0) as u8,
                            (rgba[1] * 255.0) as u8,
                            (rgba[2] * 255.0) as u8,
                            (rgba[3] * 255.0) as u8,
                        )),
                    ),
                    Err(_) => Ok(()),
                },
            };
        }
    }
}

/// Rotates `v` by the unit quaternion `q` (x, y, z, w).
fn rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
    let r = q * nalgebra::Vector3::new(v[0], v[1], v[2]);
    [r.x, r.y, r.z]
}

fn log_sample(rec: &RecordingStream, statics: &Statics, s: &Sample, controller_changed: bool) {
    rec.set_duration_secs(TIMELINE, s.time_s);
    for (path, (t, q)) in statics.body_paths.iter().zip(&s.bodies) {
        let _ = rec
            .log(path.as_str(), &rerun::Transform3D::from_translation_rotation(*t, rerun::Quaternion::from_xyzw(*q)));
    }
    let series = |path: String, values: &[f32]| {
        let _ = rec.log(path, &rerun::Scalars::new(values.iter().map(|v| *v as f64)));
    };
    let hands = ["left", "right"];
    for (which, forces, color) in [
        ("true", s.hand_forces_true_n.as_ref(), rerun::Color::from_rgb(245, 158, 11)),
        ("estimated", Some(&s.hand_forces_estimated_n), rerun::Color::from_rgb(6, 182, 212)),
    ] {
        let Some(forces) = forces else { continue };
        // 1 cm per newton, as in the browser UI.
        let vectors: Vec<[f32; 3]> = forces.iter().map(|f| f.map(|c| c * 0.01)).collect();
        let _ = rec.log(
            format!("world/forces/{which}"),
            &rerun::Arrows3D::from_vectors(vectors)
                .with_origins(s.hand_points_m)
                .with_colors([color])
                .with_labels(hands.map(|h| format!("{h} {which}"))),
        );
        for (h, f) in hands.iter().zip(forces.iter()) {
            series(format!("plots/hand_force/{h}/{which}"), f);
        }
    }
    // One entity per quantity, a named series per joint: 3 chunks per batch instead of 81.
    series("plots/joints/q".into(), &s.q_rad);
    series("plots/joints/dq".into(), &s.dq_radps);
    series("plots/joints/tau".into(), &s.tau_nm);
    if !s.latent.is_empty() {
        series("plots/latent".into(), &s.latent);
    }
    if s.him.len() >= 3 {
        series("plots/base_velocity/estimated".into(), &s.him[..3]);
        series("plots/him_latent".into(), &s.him[3..]);
    }
    if let Some(v) = &s.base_velocity_true_mps {
        series("plots/base_velocity/true".into(), v);
    }
    series("plots/base/height".into(), &[s.base_height_m]);
    series("plots/base/h_cmd".into(), &[s.base_height_command_m]);
    series("plots/base/tilt_deg".into(), &[s.torso_tilt_deg]);
    if let Some(f) = &s.foot_forces_n {
        series("plots/contact_fz".into(), &[f[0][2], f[1][2]]);
    }
    if controller_changed {
        let _ = rec.log("controller", &rerun::TextDocument::new(s.controller.clone()));
    }
}

/// Writes one recording of a sequence of samples and events (for `fame eval --record`).
pub fn write_file(
    path: &Path,
    model: &RobotModel,
    name: &str,
    samples: &[Sample],
    events: &[(f64, Event)],
) -> anyhow::Result<()> {
    let rec = open(&RerunTarget::Save(path.to_path_buf()), name)?;
    let statics = Statics::new(model);
    statics.log(&rec);
    let mut last = String::new();
    for s in samples {
        log_sample(&rec, &statics, s, s.controller != last);
        last = s.controller.clone();
    }
    for (t, e) in events {
        let (text, level) = e.text();
        rec.set_duration_secs(TIMELINE, *t);
        rec.log("events", &rerun::TextLog::new(text).with_level(level))?;
    }
    rec.flush_blocking()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_parse() {
        assert_eq!("connect".parse(), Ok(RerunTarget::Connect(None)));
        assert_eq!(
            "connect=10.0.0.2:9876".parse(),
            Ok(RerunTarget::Connect(Some("rerun+http://10.0.0.2:9876/proxy".into())))
        );
        assert_eq!("save=out.rrd".parse(), Ok(RerunTarget::Save("out.rrd".into())));
        assert_eq!("spawn".parse(), Ok(RerunTarget::Spawn));
        assert!("save=".parse::<RerunTarget>().is_err());
        assert!("stream".parse::<RerunTarget>().is_err());
    }
}
