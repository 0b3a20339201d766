//! `fame serve`: the simulated H12 under a controller, streamed to browsers.
//!
//! Data flow: browsers → WebSocket ([`http`]) → parsed [`protocol`] messages → command channel →
//! the robot thread ([`robot_thread`]) applies them to the [`session::Session`] between ticks and
//! publishes a state frame every 20 ms → every browser's WebSocket.
//!
//! Who may see and who may control (as Jupyter does it): `fame serve` prints a URL carrying a random
//! control token. A browser that opened that URL controls the robot; any other viewer sees
//! everything and is read-only (its commands get an error that says how to get control). The
//! WebSocket refuses a browser `Origin` other than the server's own, and every request whose
//! `Host` is not the server's (DNS rebinding). Binding an address other than loopback needs a
//! token chosen by the operator (`--token` or `FAME_TOKEN`), to share with the lab. Of the viewers
//! with the token one holds the controlling seat at a time (the first to connect; another sends
//! `take_over`, and every viewer is told); its commands are applied in arrival order and every
//! viewer sees the result in the next frame. On a real robot, the seat passing or emptying while
//! the controller runs means damping.

pub mod access;
pub mod assets;
pub mod audit;
pub mod balance;
pub mod http;
pub mod listener;
pub mod protocol;
pub mod robot_thread;
pub mod session;
pub mod viewers;

use std::net::SocketAddr;
use std::path::PathBuf;

use serde_json::json;

use crate::model::{Geometry, JointTables, RobotModel, urdf};
use session::{Session, SessionOptions, limits};

/// How `fame serve` was asked to run.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// Address to bind (port 0: any free port).
    pub addr: SocketAddr,
    /// Unitree's STL folder: the browser draws the links with those meshes.
    pub meshes: Option<PathBuf>,
    /// Folder of policy bundles offered as controllers.
    pub policies: PathBuf,
    /// The simulated robot, or a real one over DDS.
    pub robot: crate::backends::RobotChoice,
    /// Bundles outside `policies`, as `fame eval --controllers` reads them (`NAME=DIR` or a path).
    pub bundles: Vec<String>,
    /// The controller at start; default: [`default_controller`].
    pub controller: Option<String>,
    /// Seed of the simulator's own draws (sensor noise, joint injection).
    pub seed: u64,
    /// Live Rerun logging (off when none).
    pub rerun: Option<crate::rerun_log::RerunTarget>,
    /// Where the UI's record button writes `.rrd` files.
    pub recordings: PathBuf,
    /// When a recording stops by itself: (seconds, bytes).
    pub recording_cap: (f64, u64),
    /// The control token; none: a random one (loopback only).
    pub token: Option<String>,
    /// Host names besides the bound address, `localhost` and the loopback addresses under which
    /// browsers may reach the server (the `Host` and `Origin` checks).
    pub allowed_hosts: Vec<String>,
    /// The joint model: the simulator applies it and the estimator assumes it; on a real robot
    /// only the estimator (`--joint-model`, e.g. an identified set).
    pub joint_model: crate::model::JointModel,
    /// HTTPS and WSS with this certificate chain and private key (PEM files); none: plain HTTP.
    pub tls: Option<(PathBuf, PathBuf)>,
}

impl ServeOptions {
    /// A free loopback port, no meshes, no Rerun, seed 1 (tests and benchmarks).
    pub fn loopback(policies: PathBuf, recordings: PathBuf) -> ServeOptions {
        ServeOptions {
            addr: ([127, 0, 0, 1], 0).into(),
            meshes: None,
            policies,
            bundles: Vec::new(),
            robot: crate::backends::RobotChoice::Simulated(crate::sim::Physics::Rapier),
            recording_cap: (session::limits::RECORDING_S, session::limits::RECORDING_BYTES),
            controller: None,
            seed: 1,
            rerun: None,
            recordings,
            token: Some(LOOPBACK_TOKEN.to_string()),
            allowed_hosts: Vec::new(),
            joint_model: crate::model::JointModel::project(),
            tls: None,
        }
    }
}

/// The paper's FAME when present, else the next best bundle, else `com_balance`.
pub fn default_controller(available: &[String]) -> String {
    for preferred in ["fame", "base_curr", "base"] {
        if available.iter().any(|a| a == preferred) {
            return preferred.to_string();
        }
    }
    available.iter().find(|a| !crate::control::is_built_in(a)).cloned().unwrap_or_else(|| "com_balance".to_string())
}

/// The control token of [`ServeOptions::loopback`] (tests and benchmarks).
pub const LOOPBACK_TOKEN: &str = "loopback-test-token";

/// A running server (for tests and benchmarks; `fame serve` waits on it forever).
pub struct Server {
    /// The address bound.
    pub addr: SocketAddr,
    /// The control token: `?token=` on the page and WebSocket URLs gives control.
    pub token: String,
    /// The controller active at start.
    pub controller: String,
    /// Every controller the session offers.
    pub controllers: Vec<String>,
    /// Handle to the robot thread.
    pub robot: robot_thread::RobotHandle,
    /// The viewer seats.
    pub viewers: std::sync::Arc<viewers::Viewers>,
    /// `http` or, with TLS, `https`.
    pub scheme: &'static str,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

impl Server {
    /// The page URL that gives control.
    pub fn control_url(&self) -> String {
        format!("{}://{}/?token={}", self.scheme, self.addr, self.token)
    }

    /// Serves until the process ends (or the server task fails).
    pub async fn wait(self) -> anyhow::Result<()> {
        self.task.await??;
        Ok(())
    }
}

/// Loads the bundles, starts the robot thread and binds the HTTP server (inside a Tokio runtime).
pub async fn start(options: &ServeOptions) -> anyhow::Result<Server> {
    let token = match &options.token {
        Some(t) => {
            anyhow::ensure!(
                t.len() >= 8 && t.chars().all(|c| c.is_ascii_alphanumeric() || "-_".contains(c)),
                "the control token needs at least 8 letters, digits, `-` or `_`"
            );
            t.clone()
        }
        None => {
            anyhow::ensure!(
                options.addr.ip().is_loopback(),
                "binding {} opens the robot to the network: choose a control token to share with the people \
                 who may drive it (`--token SECRET` or FAME_TOKEN=SECRET), or bind 127.0.0.1",
                options.addr
            );
            random_token()?
        }
    };
    let (cap_s, cap_bytes) = options.recording_cap;
    anyhow::ensure!(
        cap_s.is_finite() && cap_s > 0.0 && cap_bytes > 0,
        "the recording caps must be positive (--recording-max-s {cap_s}, --recording-max-mb {})",
        cap_bytes as f64 / 1e6
    );
    let available = crate::eval::runner::available_controllers(&options.policies);
    let mut bundles = Vec::new();
    let mut skipped = Vec::new();
    for name in available.iter().filter(|n| !crate::control::is_built_in(n)) {
        let dir = options.policies.join(name);
        // A broken bundle is reported and left out; the others (and com_balance) still serve.
        match crate::policy::PolicyBundle::load(&dir) {
            Ok(_) => bundles.push((name.clone(), dir)),
            Err(e) => skipped.push(format!("{name}: {e}")),
        }
    }
    for s in &skipped {
        eprintln!("fame serve: skipping bundle {s}");
    }
    // Bundles named by path were asked for: one that does not load stops the start.
    let (named, source) = crate::eval::runner::PolicySource::with_entries(&options.policies, &options.bundles)
        .map_err(|e| anyhow::anyhow!("--bundle {e}"))?;
    for name in named {
        anyhow::ensure!(
            !bundles.iter().any(|(n, _)| *n == name),
            "--bundle `{name}`: a bundle of that name is already in {}",
            options.policies.display()
        );
        let dir = source.dir_of(&name);
        crate::policy::PolicyBundle::load(&dir).map_err(|e| anyhow::anyhow!("--bundle `{name}`: {e}"))?;
        bundles.push((name, dir));
    }
    let names: Vec<String> =
        crate::control::BUILT_IN.iter().map(|n| n.to_string()).chain(bundles.iter().map(|(n, _)| n.clone())).collect();
    let controller = match &options.controller {
        Some(c) if names.contains(c) => c.clone(),
        Some(c) => anyhow::bail!("no controller `{c}` (available: {})", names.join(", ")),
        None => default_controller(&names),
    };
    let mut session = Session::new(
        &SessionOptions {
            bundles,
            controller: controller.clone(),
            seed: options.seed,
            recordings: options.recordings.clone(),
            recording_cap: options.recording_cap,
            joint_model: options.joint_model.clone(),
        },
        crate::backends::open(&options.robot, options.seed, &options.joint_model)?,
    )?;
    let controllers = session.controller_names();
    let model = urdf::h12_with(&urdf::LoadOptions { base_dir: None, mesh_dir: options.meshes.clone() })?;
    let live = match &options.rerun {
        Some(target) => {
            Some(crate::rerun_log::open(target, "fame serve").map_err(|e| anyhow::anyhow!("--rerun {target:?}: {e}"))?)
        }
        None => None,
    };
    session.set_logger(crate::rerun_log::RerunLogger::start(&model, live));
    let engine = match &options.robot {
        crate::backends::RobotChoice::Simulated(physics) => physics.name(),
        crate::backends::RobotChoice::Dds(_) => "dds",
    };
    // The reasons keep the bundle's name; where it lies on the server's disk is not the viewers'.
    let skipped_shown: Vec<String> = skipped.iter().map(|s| session::without_paths(s)).collect();
    let hello = hello(&model, JointTables::h12(), &controllers, &controller, &skipped_shown, engine);
    let (robot, _thread) = robot_thread::spawn(session);
    let state = http::AppState {
        robot: robot.clone(),
        hello: hello.into(),
        mesh_dir: options.meshes.clone(),
        recordings_dir: options.recordings.clone(),
        access: std::sync::Arc::new(access::Access::new(String::new(), Vec::new())),
        viewers: Default::default(),
        real_robot: matches!(options.robot, crate::backends::RobotChoice::Dds(_)),
    };
    // Read before binding: a wrong file stops the start with its name.
    let tls = match &options.tls {
        Some((cert, key)) => Some(listener::tls_acceptor(cert, key)?),
        None => None,
    };
    let viewers = state.viewers.clone();
    let listener = tokio::net::TcpListener::bind(options.addr).await?;
    let addr = listener.local_addr()?;
    let port = addr.port();
    let mut hosts =
        vec![addr.to_string(), format!("localhost:{port}"), format!("127.0.0.1:{port}"), format!("[::1]:{port}")];
    hosts.extend(options.allowed_hosts.iter().map(|h| if h.contains(':') { h.clone() } else { format!("{h}:{port}") }));
    let state = http::AppState { access: std::sync::Arc::new(access::Access::new(token.clone(), hosts)), ..state };
    let app = http::router(state);
    let scheme = if tls.is_some() { "https" } else { "http" };
    let task = tokio::spawn(listener::serve(listener, app, tls));
    Ok(Server { addr, token, controller, controllers, robot, viewers, scheme, task })
}

/// The description a browser needs to draw and drive the robot.
pub fn hello(
    model: &RobotModel,
    tables: &JointTables,
    controllers: &[String],
    active: &str,
    skipped_bundles: &[String],
    engine: &str,
) -> String {
    let pose = |p: &nalgebra::Isometry3<f64>| {
        let (t, r) = (p.translation.vector, p.rotation);
        [t.x, t.y, t.z, r.i, r.j, r.k, r.w]
    };
    let bodies: Vec<_> = model
        .bodies
        .iter()
        .map(|b| {
            let visuals: Vec<_> = b
                .visuals
                .iter()
                .map(|s| {
                    let mut v = match &s.geometry {
                        Geometry::Box { size_m } => json!({ "shape": "box", "size": [size_m.x, size_m.y, size_m.z] }),
                        Geometry::Cylinder { radius_m, length_m } => {
                            json!({ "shape": "cylinder", "radius": radius_m, "length": length_m })
                        }
                        Geometry::Capsule { radius_m, length_m } => {
                            json!({ "shape": "capsule", "radius": radius_m, "length": length_m })
                        }
                        Geometry::Sphere { radius_m } => json!({ "shape": "sphere", "radius": radius_m }),
                        Geometry::Mesh { path, scale } => {
                            let file = std::path::Path::new(path).file_name().and_then(|f| f.to_str()).unwrap_or("");
                            json!({ "shape": "mesh", "url": format!("/meshes/{file}"), "scale": [scale.x, scale.y, scale.z] })
                        }
                    };
                    v["origin"] = json!(pose(&s.origin));
                    v["rgba"] = json!(s.rgba.unwrap_or([0.7, 0.7, 0.72, 1.0]));
                    v
                })
                .collect();
            json!({ "name": b.name, "visuals": visuals })
        })
        .collect();
    let upper_body: Vec<_> = tables
        .groups
        .upper_body
        .iter()
        .map(|&j| {
            let joint = &model.joints[j];
            json!({ "name": joint.name, "index": j, "lower": joint.limits.lower_rad, "upper": joint.limits.upper_rad })
        })
        .collect();
    let presets: Vec<_> = tables.presets.iter().map(|p| json!({ "id": p.id, "name": p.name, "q": p.q_ub })).collect();
    json!({
        "type": "hello",
        "robot": model.name,
        // What moves the robot: the physics engine (`rapier`, `mujoco`) or `dds` (a real H1_2).
        "engine": engine,
        "bodies": bodies,
        "joints": model.joints.iter().map(|j| &j.name).collect::<Vec<_>>(),
        "upper_body": upper_body,
        "presets": presets,
        "controllers": controllers,
        "controller": active,
        "skipped_bundles": skipped_bundles,
        "estimators": crate::estimator::EstimatorKind::ALL.map(|k| k.name()),
        "period_s": robot_thread::PERIOD.as_secs_f64(),
        "limits": {
            "force_n": limits::FORCE_N,
            "mass_kg": limits::MASS_KG,
            "base_height_m": limits::BASE_HEIGHT_M,
            "speed": limits::SPEED,
            "push_mps": limits::PUSH_MPS,
            "probe_directions": limits::PROBE_DIRECTIONS,
            "probe_force_n": limits::PROBE_FORCE_N,
        },
        "protocol_force_range_n": crate::eval::Protocol::default().force_range_n,
    })
    .to_string()
}

/// 128 random bits as hex, from the operating system's generator.
fn random_token() -> anyhow::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .map_err(|e| anyhow::anyhow!("no random source for the control token ({e}); pass --token"))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// `fame serve`: blocks serving until interrupted.
pub fn run(options: ServeOptions) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    runtime.block_on(async move {
        let server = start(&options).await?;
        println!(
            "fame serve: open {} to control the robot ({}://{} without the token: view only) — controller {} (available: {})",
            server.control_url(),
            server.scheme,
            server.addr,
            server.controller,
            server.controllers.join(", ")
        );
        let robot = server.robot.clone();
        tokio::select! {
            r = server.wait() => r,
            _ = tokio::signal::ctrl_c() => {
                // A real robot goes to damping before the server ends: the robot thread tells the
                // supervisor at its next period, which keeps sending damping until the process is
                // gone. Nothing happens in simulation.
                robot.stopping.store(true, std::sync::atomic::Ordering::SeqCst);
                tokio::time::sleep(std::time::Duration::from_millis(150)).await;
                Ok(())
            }
        }
    })
}
