//! `fame`: the command-line entry point. Each subcommand is a thin shell over the library.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use fame::bench;
use fame::model::{Geometry, JointTables, urdf};

#[derive(Parser)]
#[command(name = "fame", version, about = "Force-adaptive humanoid balance (FAME) on the Unitree H1_2")]
struct Cli {
    /// With no subcommand: `serve` with its defaults (the main job).
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// The simulated H12 under a controller, with the browser UI (http://127.0.0.1:8080);
    /// `--robot dds` drives a real (or virtual) one instead.
    Serve(ServeArgs),
    /// The simulator behind Unitree's DDS interface (rt/lowstate at 500 Hz, rt/lowcmd applied as
    /// the motors do), for `fame serve --robot dds --iface lo --domain 1`.
    VirtualH12 {
        #[arg(long, default_value_t = 1)]
        domain: u16,
        #[arg(long, default_value = "lo")]
        iface: String,
        /// Stop after this many seconds and print what was measured (JSON).
        #[arg(long)]
        duration: Option<f64>,
        /// Hand forces, world frame, N: `lx,ly,lz,rx,ry,rz`.
        #[arg(long, value_delimiter = ',', num_args = 6)]
        hand_forces: Option<Vec<f64>>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// `on`: the robot hangs still until the controller runs; `off`: the physics runs from the
        /// first command (a position hold topples it); `fixed`: the pelvis fixed in the air.
        #[arg(long, default_value = "on", value_parser = ["on", "off", "fixed"])]
        gantry: String,
    },
    /// Print a summary of the robot model (the project's, or a URDF of the robot).
    Model {
        /// A URDF of the H1_2 (Unitree's official one, or the FAME authors'); default: the project's.
        #[arg(long)]
        urdf: Option<PathBuf>,
        /// A folder of Unitree's STL meshes to draw the links with.
        #[arg(long)]
        meshes: Option<PathBuf>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Policy bundles: check one, print the paper's manifest, or write a random-weight fixture.
    Bundle {
        #[command(subcommand)]
        action: BundleAction,
    },
    /// The paper's evaluation protocol: trials in parallel, resumable; tables and figures.
    Eval(EvalArgs),
    /// Merge the folders of `fame eval --shard K/N` runs (or whole runs of the same protocol)
    /// into the reports one run would have written: refuses other protocols, names missing or
    /// duplicated trials.
    Report {
        /// The folder for the merged `trials.jsonl`, `results.md`, `results.csv` and figures.
        #[arg(long)]
        out: PathBuf,
        /// The shards' run folders.
        #[arg(required = true)]
        folders: Vec<PathBuf>,
        #[arg(long)]
        no_figures: bool,
    },
    /// Train a policy with PPO on the simulated H12 (checkpoints; rerun the same command to resume).
    Train {
        /// base, base_curr (pose curriculum and hand forces) or fame (and the context encoder).
        #[arg(long, default_value = "base")]
        variant: String,
        /// A TOML config (see assets/train.toml); values it omits take the defaults.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Run folder (checkpoint, metrics.jsonl, curve.png, bundle/); default runs/<variant>.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override the config's iteration count.
        #[arg(long)]
        iterations: Option<usize>,
        /// Start a new run from this run folder's checkpoint (e.g. the trained Base), or from a
        /// policy bundle's folder (e.g. policies/fame: its actor and encoder, the critic fresh);
        /// ignored when --out already holds a checkpoint (then the run resumes).
        #[arg(long)]
        init_from: Option<PathBuf>,
        /// Override the config's recipe: `ppo` (the paper's) or `distill` (DAgger from
        /// force_balance; see assets/distill.toml).
        #[arg(long)]
        recipe: Option<String>,
    },
    /// Probes beyond the paper: the directional force envelope and step loads.
    Probe {
        #[command(subcommand)]
        probe: ProbeKind,
    },
    /// Run the simulator's validation scenarios and print a short report.
    SimCheck {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Also run MuJoCo's passive fall on Unitree's MJCF (needs ../shared and the reference Python).
        #[arg(long)]
        mujoco: bool,
        #[arg(long)]
        python: Option<String>,
    },
    /// Time the hot paths (and their independent references, side by side).
    Bench {
        /// Which benchmarks: `dynamics` (kinematics, Jacobians, gravity, RNEA, estimator, IK)
        /// `sim` (the simulator's real-time factor, against MuJoCo) or `control` (one control
        /// tick of a FAME bundle, against onnxruntime) or `train` (training env-steps/s).
        #[arg(default_value = "dynamics")]
        which: String,
        /// Seconds spent on each benchmark.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// Skip the reference implementations.
        #[arg(long)]
        no_reference: bool,
        /// Python with the reference packages (Pinocchio); default $FAME_PYTHON or python3.
        #[arg(long)]
        python: Option<String>,
        #[arg(long)]
        json: bool,
    },
}

/// `fame serve`'s options (also parsed alone for the no-subcommand default).
#[derive(Parser)]
struct ServeArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: std::net::SocketAddr,
    /// A folder of Unitree's STL meshes (e.g. ../shared/h1_2/meshes) to draw the links with.
    #[arg(long)]
    meshes: Option<PathBuf>,
    /// Folder of policy bundles to offer.
    #[arg(long, default_value = "policies")]
    policies: PathBuf,
    /// A bundle outside --policies to offer as well: NAME=DIR, or a path (its folder names it);
    /// repeatable.
    #[arg(long = "bundle")]
    bundles: Vec<String>,
    /// Controller at start (default: fame, else the best bundle present, else com_balance).
    #[arg(long)]
    controller: Option<String>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Log to Rerun: connect[=HOST:PORT] (a running viewer), save=FILE.rrd, or spawn.
    #[arg(long)]
    rerun: Option<fame::rerun_log::RerunTarget>,
    /// Folder for the UI's recordings (record button).
    #[arg(long, default_value = "recordings")]
    recordings: PathBuf,
    /// A recording stops by itself after this many seconds ...
    #[arg(long, default_value_t = 600.0)]
    recording_max_s: f64,
    /// ... or once its file is this large, MB.
    #[arg(long, default_value_t = 500.0)]
    recording_max_mb: f64,
    /// The control token (default: a random one, printed in the control URL; required to bind an
    /// address other than loopback). Viewers without it only watch.
    #[arg(long, env = "FAME_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Host names besides the bound address and localhost under which browsers reach the server
    /// (e.g. the machine's name on a lab network).
    #[arg(long = "allow-host", value_delimiter = ',')]
    allowed_hosts: Vec<String>,
    /// `sim`: the simulated H1_2; `dds`: a real H1_2 (or `fame virtual-h12`) over Unitree's DDS
    /// interface, under the safety supervisor (see the README's real-robot section).
    #[arg(long, default_value = "sim", value_parser = ["sim", "dds"])]
    robot: String,
    /// With `--robot dds`: the network interface wired to the robot (`lo` for the virtual one).
    #[arg(long)]
    iface: Option<String>,
    /// With `--robot dds`: the DDS domain (0 on the robot, 1 for the virtual one).
    #[arg(long, default_value_t = 0)]
    domain: u16,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Controllers, comma-separated: the built-in `com_balance`, `force_balance`, bundle folders of
    /// --policies by name, and bundles anywhere as `NAME=DIR` or a path (`../mine/h12_him`).
    /// Default: the built-in ones and every bundle present.
    #[arg(long, value_delimiter = ',')]
    controllers: Vec<String>,
    #[arg(long, value_delimiter = ',', default_value = "C1,C2,C3,C4,C5")]
    configs: Vec<String>,
    #[arg(long, default_value_t = 500)]
    trials: usize,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    #[arg(long, default_value = "eval-out")]
    out: PathBuf,
    /// Feed FAME the simulator's true hand forces instead of the estimate.
    #[arg(long)]
    oracle_forces: bool,
    /// The hand-force estimator that feeds the controllers.
    #[arg(long, value_enum, default_value_t = fame::estimator::EstimatorKind::default())]
    estimator: fame::estimator::EstimatorKind,
    /// Time constant of the low-pass on the force estimate FAME's encoder sees, s (0: raw;
    /// default: the estimator's own, 0.3 s for quasi_static, none for dynamic).
    #[arg(long)]
    encoder_force_filter: Option<f64>,
    /// Trial horizon, s (the paper: 10).
    #[arg(long, default_value_t = 10.0)]
    horizon: f64,
    #[arg(long, default_value = "policies")]
    policies: PathBuf,
    /// Skip the PNG figures.
    #[arg(long)]
    no_figures: bool,
    /// Rerun recordings of these trials, CONFIG:TRIAL comma-separated (e.g. C1:0,C3:12), per
    /// controller, to OUT/recordings/<controller>_<config>_<trial>.rrd.
    #[arg(long)]
    record: Option<String>,
    /// Half-widths of the uniform hand-force draws per axis, N (the paper: 20,20,30; 0,0,0 for
    /// unloaded trials).
    #[arg(long, value_delimiter = ',', default_values_t = [20.0, 20.0, 30.0])]
    forces: Vec<f64>,
    /// Range of the commanded base height h_cmd, m (the paper: 0.7,1.0; 1.0,1.0 for nominal).
    #[arg(long, value_delimiter = ',', default_values_t = [0.7, 1.0])]
    heights: Vec<f64>,
    /// The same hand forces in every trial instead of the draws: FX,FY,FZ of the left hand, then
    /// of the right, world frame, N (e.g. 0,0,-49,0,0,-49 for 5 kg in each hand).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    fixed_forces: Vec<f64>,
    /// When the forces start, s (the paper: 0, from the first step).
    #[arg(long, default_value_t = 0.0)]
    force_onset: f64,
    /// Run only the K-th of N disjoint, balanced slices of the trials (0 <= K < N), e.g. one task
    /// of a Slurm job array; `fame report` merges the slices' folders.
    #[arg(long)]
    shard: Option<fame::eval::runner::Shard>,
}

#[derive(Subcommand)]
enum ProbeKind {
    /// For each of N directions on a sphere, the smallest hand force that topples the robot.
    Envelope {
        #[arg(long, default_value = "com_balance")]
        controller: String,
        #[arg(long, default_value = "C5")]
        config: String,
        /// left, right or both.
        #[arg(long, default_value = "left")]
        hands: String,
        #[arg(long, default_value_t = 32)]
        directions: usize,
        #[arg(long, default_value_t = 120.0)]
        max_force: f64,
        #[arg(long, default_value_t = 2.0)]
        tolerance: f64,
        #[arg(long, default_value_t = 10.0)]
        horizon: f64,
        #[arg(long)]
        jobs: Option<usize>,
        #[arg(long, default_value = "probe-out")]
        out: PathBuf,
        #[arg(long, default_value = "policies")]
        policies: PathBuf,
    },
    /// Which protocol trials are statically feasible at all (the ceiling of any controller).
    Feasibility {
        #[arg(long, value_delimiter = ',', default_values_t = ["C1".to_string(), "C2".into(), "C3".into(), "C4".into(), "C5".into()])]
        configs: Vec<String>,
        #[arg(long, default_value_t = 500)]
        trials: usize,
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Margin the centre of pressure needs inside the support polygon, m.
        #[arg(long, default_value_t = 0.02)]
        cop_margin: f64,
        /// Where to write feasibility.json and the per-trial verdicts.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// How each controller stands, unloaded and with a load in both hands: the feet's offset
    /// from the default placement, the pelvis's RMS velocity, the feet's travel (shuffling).
    Stance {
        /// Controllers, comma-separated (built-in ones or bundle folders of --policies).
        #[arg(long, value_delimiter = ',', default_values_t = ["force_balance".to_string()])]
        controllers: Vec<String>,
        #[arg(long, default_value = "nominal")]
        config: String,
        /// The loaded case's downward force on each hand, N.
        #[arg(long, default_value_t = 20.0)]
        load: f64,
        #[arg(long, default_value_t = 10.0)]
        horizon: f64,
        #[arg(long, default_value = "policies")]
        policies: PathBuf,
        /// Also write the figures as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Many envelope probes from a sweep file (controllers x poses x hands; see
    /// `assets/sweep-example.toml`), whole or as one shard; resumable; `fame report` merges shards.
    Sweep {
        /// The sweep file (TOML).
        #[arg(long)]
        file: PathBuf,
        /// Run only the K-th of N slices of the probes (0 <= K < N).
        #[arg(long)]
        shard: Option<fame::eval::runner::Shard>,
        #[arg(long)]
        out: PathBuf,
        /// Worker threads per probe (default: all cores).
        #[arg(long)]
        jobs: Option<usize>,
        #[arg(long, default_value = "policies")]
        policies: PathBuf,
    },
    /// The largest mass suddenly hung from the hands (at 1 s) that the robot survives.
    StepLoad {
        #[arg(long, default_value = "com_balance")]
        controller: String,
        #[arg(long, default_value = "C1")]
        config: String,
        #[arg(long, default_value = "both")]
        hands: String,
        #[arg(long, default_value_t = 20.0)]
        max_mass: f64,
        #[arg(long, default_value_t = 0.25)]
        tolerance: f64,
        #[arg(long, default_value_t = 10.0)]
        horizon: f64,
        #[arg(long, default_value = "policies")]
        policies: PathBuf,
    },
}

#[derive(Subcommand)]
enum BundleAction {
    /// Load a bundle as `fame serve` would and report what it holds, or exactly what is wrong;
    /// print the observation it builds, entry by entry, and the action it would command on a
    /// state (the simulated H12 standing still under `com_balance`, or --state).
    Check {
        dir: PathBuf,
        /// A state to run the tick on: JSON with `q_rad` (27, motor order) and optionally
        /// `dq_radps` (27), `imu_orientation_wxyz` (4), `gyroscope_radps` (3).
        #[arg(long)]
        state: Option<PathBuf>,
    },
    /// Print a manifest: the paper's for a variant, or a common layout of other code bases (a
    /// starting point for your own bundle).
    Template {
        /// `paper` or `legged_gym-him` (a legged_gym / HIMLoco-style H1_2 HIM policy).
        #[arg(long, default_value = "paper")]
        layout: String,
        #[arg(long, default_value = "fame")]
        variant: String,
        /// `newest_first` (the paper's [o_t, o_t-1, o_t-2]) or `newest_last`.
        #[arg(long, default_value = "newest_first")]
        history_order: String,
    },
    /// Write a bundle of the layout's networks with random weights (it will not balance).
    Fixture {
        dir: PathBuf,
        #[arg(long, default_value = "paper")]
        layout: String,
        #[arg(long, default_value = "fame")]
        variant: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

fn default_jobs(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
}

/// The policies folder: as given, or, for the default `policies` missing from the current
/// folder, the project's (beside the binary's `target/`, or where it was built); says where it
/// looked when none is found (the built-in controllers still run).
fn find_policies(given: PathBuf) -> PathBuf {
    if given.is_dir() || given != std::path::Path::new("policies") {
        if !given.is_dir() {
            eprintln!("--policies {}: no such folder; only the built-in controllers are offered", given.display());
        }
        return given;
    }
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        // target/release/fame -> the checkout holding target/.
        candidates.extend(exe.ancestors().skip(1).take(4).map(|dir| dir.join("policies")));
    }
    candidates.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("policies"));
    match candidates.iter().find(|c| c.is_dir()) {
        Some(found) => {
            eprintln!("policies: {} (none in the current folder)", found.display());
            found.clone()
        }
        None => {
            let looked: Vec<String> = std::iter::once("./policies".to_string())
                .chain(candidates.iter().map(|c| c.display().to_string()))
                .collect();
            eprintln!(
                "no policies folder (looked in {}): only the built-in controllers are offered; give one with --policies DIR",
                looked.join(", ")
            );
            given
        }
    }
}

fn eval_command(mut args: EvalArgs) -> Result<()> {
    args.policies = find_policies(args.policies);
    let EvalArgs {
        controllers,
        configs,
        trials,
        seed,
        jobs,
        out,
        oracle_forces,
        estimator,
        encoder_force_filter,
        horizon,
        policies,
        no_figures,
        record,
        forces,
        heights,
        fixed_forces,
        force_onset,
        shard,
    } = args;
    let (Ok(force_range_n), Ok(base_height_range_m)) = (<[f64; 3]>::try_from(forces), <[f64; 2]>::try_from(heights))
    else {
        anyhow::bail!("--forces takes three half-widths (FX,FY,FZ) and --heights two bounds (LO,HI)");
    };
    use fame::eval::{Protocol, recording, report, runner};
    let chosen = record.as_deref().map(recording::parse_choices).transpose().map_err(|e| anyhow::anyhow!(e))?;
    let entries = if controllers.is_empty() { runner::available_controllers(&policies) } else { controllers };
    let (controllers, policies) =
        runner::PolicySource::with_entries(&policies, &entries).map_err(|e| anyhow::anyhow!(e))?;
    let fixed_forces_n = match fixed_forces.as_slice() {
        [] => None,
        [a, b, c, d, e, f] if [a, b, c, d, e, f].iter().all(|v| v.is_finite()) => Some([[*a, *b, *c], [*d, *e, *f]]),
        _ => anyhow::bail!("--fixed-forces takes six finite numbers: FX,FY,FZ of the left hand, then of the right (N)"),
    };
    anyhow::ensure!(
        force_onset.is_finite() && (0.0..horizon).contains(&force_onset),
        "--force-onset takes a time in [0, horizon) s"
    );
    anyhow::ensure!(
        encoder_force_filter.is_none_or(|s| s.is_finite() && s >= 0.0),
        "--encoder-force-filter takes a time constant >= 0 s"
    );
    let protocol = Protocol {
        seed,
        horizon_s: horizon,
        oracle_forces,
        estimator,
        encoder_force_filter_s: encoder_force_filter,
        force_range_n,
        base_height_range_m,
        fixed_forces_n,
        force_onset_s: force_onset,
    };
    let request = runner::EvalRequest {
        controllers: controllers.clone(),
        configs: configs.clone(),
        trials,
        jobs: default_jobs(jobs),
        out: out.clone(),
        policies: policies.clone(),
        protocol: protocol.clone(),
        progress: true,
        shard,
    };
    let total = controllers.len() * configs.len() * trials;
    eprintln!(
        "fame eval: {} x {} x {trials} = {total} trials on {} workers -> {}",
        controllers.len(),
        configs.len(),
        request.jobs,
        out.display()
    );
    let summary = runner::run(&request)?;
    if let Some(shard) = shard {
        // A slice alone makes no table: `fame report` merges the slices into one.
        println!(
            "shard {}/{}: {} trials in {}; merge the shards with `fame report --out DIR SHARD_DIR...`",
            shard.index,
            shard.count,
            summary.results.len(),
            out.display()
        );
    } else {
        let grid: runner::Grid = serde_json::from_str(&std::fs::read_to_string(out.join("grid.json"))?)?;
        let md = report::write_run_reports(&out, &protocol, &grid, &summary.results, !no_figures)?;
        print!("{md}");
    }
    // A shard records only the trials it ran.
    let owned: Option<std::collections::HashSet<(String, String, usize)>> = shard.map(|_| {
        let grid: runner::Grid =
            serde_json::from_str(&std::fs::read_to_string(out.join("grid.json")).unwrap_or_default())
                .expect("the run wrote its grid");
        grid.entries().into_iter().collect()
    });
    for (config, trial) in chosen.unwrap_or_default() {
        for c in &controllers {
            if owned.as_ref().is_some_and(|o| !o.contains(&(c.clone(), config.clone(), trial))) {
                continue;
            }
            let spec = protocol.trial(&config, trial);
            let path = recording::recording_path(&out, c, &config, trial);
            std::fs::create_dir_all(path.parent().expect("recordings folder"))?;
            let result = recording::record_trial(&policies, c, &spec, &protocol, &path)?;
            println!(
                "recorded {c} {config} trial {trial} ({}) -> {}",
                if result.success {
                    "stood".to_string()
                } else {
                    format!("fell at {:.2} s", result.time_of_fall_s.unwrap_or(0.0))
                },
                path.display()
            );
        }
    }
    let sim_hours = summary.sim_s / 3600.0;
    println!(
        "\n{} new trials ({:.2} sim-hours) in {:.1} s wall: {:.1} sim-seconds per wall-second",
        summary.new_trials,
        sim_hours,
        summary.wall_s,
        summary.sim_seconds_per_wall_second()
    );
    // The throughput of the run that did the work: a rerun that only redraws the reports keeps it.
    if summary.new_trials > 0 {
        std::fs::write(
            out.join("summary.json"),
            serde_json::to_string_pretty(&serde_json::json!({
                "trials": summary.results.len(),
                "new_trials": summary.new_trials,
                "wall_s": summary.wall_s,
                "sim_s": summary.sim_s,
                "sim_seconds_per_wall_second": summary.sim_seconds_per_wall_second(),
                "jobs": request.jobs,
            }))?,
        )?;
    }
    Ok(())
}

/// `fame report`: shards merged into one run's folder.
fn report_command(out: &std::path::Path, folders: &[PathBuf], no_figures: bool) -> Result<()> {
    use fame::eval::{report, runner, sweep};
    let same = |a: &std::path::Path, b: &std::path::Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    };
    if let Some(input) = folders.iter().find(|f| same(f, out)) {
        anyhow::bail!("--out {} is one of the folders to merge: choose another", input.display());
    }
    if folders.iter().all(|f| sweep::is_sweep_folder(f)) {
        let (plan, results) = sweep::merge(folders)?;
        print!("{}", sweep::write_merged(out, &plan, &results)?);
        println!("\nmerged {} probes from {} folders into {}", results.len(), folders.len(), out.display());
        return Ok(());
    }
    anyhow::ensure!(
        !folders.iter().any(|f| sweep::is_sweep_folder(f)),
        "the folders mix evaluation runs and probe sweeps"
    );
    let (protocol, grid, results) = runner::merge(folders)?;
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join("protocol.json"), serde_json::to_string_pretty(&protocol)?)?;
    std::fs::write(out.join("grid.json"), serde_json::to_string_pretty(&grid)?)?;
    let mut lines = String::new();
    for r in &results {
        lines += &serde_json::to_string(r)?;
        lines.push('\n');
    }
    std::fs::write(out.join("trials.jsonl"), lines)?;
    let md = report::write_run_reports(out, &protocol, &grid, &results, !no_figures)?;
    print!("{md}");
    println!("\nmerged {} trials from {} folders into {}", results.len(), folders.len(), out.display());
    Ok(())
}

fn parse_hands(h: &str) -> Result<fame::eval::probes::Hands> {
    serde_json::from_value(serde_json::Value::String(h.to_string()))
        .map_err(|_| anyhow::anyhow!("unknown hands `{h}` (left, right, both)"))
}

/// The controller's name and its bundle folder (none for a built-in controller), checked by
/// loading it once; `controller` as `fame eval --controllers` reads it (a name, `NAME=DIR`, a path).
fn bundle_dirs(controller: &str, policies: &std::path::Path) -> Result<(String, Vec<(String, PathBuf)>)> {
    let (names, source) = fame::eval::runner::PolicySource::with_entries(policies, &[controller.to_string()])
        .map_err(|e| anyhow::anyhow!(e))?;
    let loaded = fame::eval::runner::load_bundles(&names, &source)?;
    Ok((names[0].clone(), loaded.into_iter().map(|(n, b)| (n, b.dir)).collect()))
}

fn probe_command(probe: ProbeKind) -> Result<()> {
    use fame::eval::{Protocol, plots, probes};
    match probe {
        ProbeKind::Envelope {
            controller,
            config,
            hands,
            directions,
            max_force,
            tolerance,
            horizon,
            jobs,
            out,
            policies,
        } => {
            let hands = parse_hands(&hands)?;
            let (controller, bundles) = bundle_dirs(&controller, &policies)?;
            let protocol = Protocol { horizon_s: horizon, ..Default::default() };
            let bar = indicatif::ProgressBar::new(directions as u64);
            let points = probes::directional_envelope(
                &bundles,
                &controller,
                &config,
                None,
                hands,
                directions,
                max_force,
                tolerance,
                &protocol,
                default_jobs(jobs),
                &|done, _| bar.set_position(done as u64),
                None,
            )
            .map_err(|e| anyhow::anyhow!("{controller}, {config}: {e}"))?;
            bar.finish_and_clear();
            std::fs::create_dir_all(&out)?;
            std::fs::write(out.join("envelope.json"), serde_json::to_string_pretty(&points)?)?;
            let cloud: Vec<([f64; 3], f64, bool)> =
                points.iter().map(|p| (p.direction, p.critical_n, p.toppled)).collect();
            let title = format!(
                "{controller}, {config}, {hands:?} hand(s): toppling force per direction (N; x fwd, y left, z up)"
            );
            if let Err(e) = plots::envelope_cloud(&out.join("envelope.png"), &cloud, max_force, &title) {
                eprintln!("figure skipped: {e}");
            }
            let toppled: Vec<f64> = points.iter().filter(|p| p.toppled).map(|p| p.critical_n).collect();
            let weakest = points.iter().min_by(|a, b| a.critical_n.total_cmp(&b.critical_n));
            println!("{} directions, {} toppled below {max_force} N", points.len(), toppled.len());
            if let Some(w) = weakest {
                println!(
                    "weakest direction ({:.2}, {:.2}, {:.2}): {:.1} N",
                    w.direction[0], w.direction[1], w.direction[2], w.critical_n
                );
            }
            println!("wrote {}", out.join("envelope.json").display());
        }
        ProbeKind::Feasibility { configs, trials, seed, cop_margin, out } => {
            use fame::eval::feasibility::{self, FeasibilityCheck, FeasibilityConfig};
            let protocol = Protocol { seed, ..Default::default() };
            let mut check = FeasibilityCheck::h12(FeasibilityConfig { cop_margin_m: cop_margin, ..Default::default() });
            let (cells, verdicts) =
                feasibility::ceiling(&mut check, &protocol, &configs, trials).map_err(|e| anyhow::anyhow!(e))?;
            println!(
                "Statically feasible trials of the paper's protocol (seed {seed}, {trials} per config, COP margin {:.0} mm)\n",
                1000.0 * cop_margin
            );
            println!("| config | feasible % | trials | limited by |\n|---|---|---|---|");
            for cfg in configs.iter().chain(std::iter::once(&"mean".to_string())) {
                let cell = &cells[cfg];
                let limits: Vec<String> = cell.limited_by.iter().map(|(k, n)| format!("{k} {n}")).collect();
                println!("| {cfg} | {:.1} | {} | {} |", cell.feasible_pct, cell.trials, limits.join(", "));
            }
            if let Some(out) = out {
                std::fs::create_dir_all(&out)?;
                std::fs::write(out.join("feasibility.json"), serde_json::to_string_pretty(&cells)?)?;
                let lines: Vec<String> = verdicts
                    .iter()
                    .map(|(spec, verdict)| serde_json::json!({ "trial": spec, "verdict": verdict }).to_string())
                    .collect();
                std::fs::write(out.join("feasibility_trials.jsonl"), lines.join("\n") + "\n")?;
                println!("wrote {}", out.join("feasibility.json").display());
            }
        }
        ProbeKind::Stance { controllers, config, load, horizon, policies, out } => {
            let mut bundles = Vec::new();
            let mut names = Vec::new();
            for c in &controllers {
                let (name, dirs) = bundle_dirs(c, &policies)?;
                names.push(name);
                bundles.extend(dirs);
            }
            let controllers = names;
            let protocol = Protocol { horizon_s: horizon, ..Default::default() };
            let mut rig = probes::ProbeRig::new(&bundles).map_err(|e| anyhow::anyhow!(e))?;
            let mut rows = Vec::new();
            println!(
                "Stance on {config} (h_cmd 1.0, {horizon} s): feet against the default placement, relative to the pelvis\n"
            );
            println!(
                "| controller | hand load | stood | foot offset L / R (cm) | pelvis RMS velocity, 2nd half (cm/s) | foot travel after 1 s L / R (cm) |"
            );
            println!("|---|---|---|---|---|---|");
            for c in &controllers {
                for (label, f) in [("none", 0.0), ("both hands", load)] {
                    let q = probes::stance_quality(&mut rig, c, &config, [[0.0, 0.0, -f]; 2], &protocol)
                        .map_err(|e| anyhow::anyhow!(e))?;
                    let load_label = if f > 0.0 { format!("{f:.0} N {label}") } else { label.to_string() };
                    println!(
                        "| {c} | {load_label} | {} | {:.1} / {:.1} | {:.2} | {:.1} / {:.1} |",
                        if q.stood { "yes" } else { "no" },
                        100.0 * q.foot_offset_m[0],
                        100.0 * q.foot_offset_m[1],
                        100.0 * q.pelvis_velocity_rms_mps,
                        100.0 * q.foot_travel_m[0],
                        100.0 * q.foot_travel_m[1]
                    );
                    rows.push(q);
                }
            }
            if let Some(out) = out {
                std::fs::create_dir_all(&out)?;
                std::fs::write(out.join("stance.json"), serde_json::to_string_pretty(&rows)?)?;
                println!("\nwrote {}", out.join("stance.json").display());
            }
        }
        ProbeKind::Sweep { file, shard, out, jobs, policies } => {
            use fame::eval::{runner, sweep};
            let plan = sweep::Sweep::read(&file)?;
            let whole = runner::Shard { index: 0, count: 1 };
            let slice = shard.unwrap_or(whole);
            let bar = indicatif::ProgressBar::new(plan.indices(slice).len() as u64);
            let results = sweep::run(
                &plan,
                slice,
                &runner::PolicySource::folder(&policies),
                &out,
                default_jobs(jobs),
                &|done, _| bar.set_position(done as u64),
            )?;
            bar.finish_and_clear();
            if shard.is_some() {
                println!(
                    "shard {}/{}: {} probes in {}; merge the shards with `fame report --out DIR SHARD_DIR...`",
                    slice.index,
                    slice.count,
                    results.len(),
                    out.display()
                );
            } else {
                print!("{}", sweep::write_merged(&out, &plan, &results)?);
            }
        }
        ProbeKind::StepLoad { controller, config, hands, max_mass, tolerance, horizon, policies } => {
            let hands = parse_hands(&hands)?;
            let (controller, bundles) = bundle_dirs(&controller, &policies)?;
            let protocol = Protocol { horizon_s: horizon, ..Default::default() };
            let mut rig = probes::ProbeRig::new(&bundles).map_err(|e| anyhow::anyhow!(e))?;
            let kg =
                probes::largest_step_load(&mut rig, &controller, &config, hands, max_mass, tolerance, 1.0, &protocol)
                    .map_err(|e| anyhow::anyhow!(e))?;
            println!(
                "{controller}, {config}: the largest mass hung suddenly from {hands:?} hand(s) at 1 s and survived: {kg:.2} kg"
            );
        }
    }
    Ok(())
}

fn parse_variant(v: &str) -> Result<fame::policy::Variant> {
    serde_json::from_value(serde_json::Value::String(v.to_string()))
        .map_err(|_| anyhow::anyhow!("unknown variant `{v}` (base, base_curr, fame, custom)"))
}

/// A state for `fame bundle check`'s tick, from a JSON file (see `BundleAction::Check`).
fn read_state_file(path: &std::path::Path) -> Result<fame::robot::RobotState> {
    #[derive(serde::Deserialize)]
    struct StateFile {
        q_rad: Vec<f64>,
        #[serde(default)]
        dq_radps: Option<Vec<f64>>,
        #[serde(default)]
        imu_orientation_wxyz: Option<[f64; 4]>,
        #[serde(default)]
        gyroscope_radps: Option<[f64; 3]>,
    }
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    let file: StateFile = serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
    let n = fame::model::JointTables::h12().len();
    anyhow::ensure!(file.q_rad.len() == n, "{}: `q_rad` has {} angles, the H12 {n}", path.display(), file.q_rad.len());
    let mut state = fame::robot::RobotState::at_rest(file.q_rad);
    if let Some(dq) = file.dq_radps {
        anyhow::ensure!(dq.len() == n, "{}: `dq_radps` has {} rates, the H12 {n}", path.display(), dq.len());
        state.dq_radps = dq;
    }
    if let Some([w, x, y, z]) = file.imu_orientation_wxyz {
        state.imu.orientation = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    }
    if let Some(g) = file.gyroscope_radps {
        state.imu.gyroscope_radps = g.into();
    }
    anyhow::ensure!(
        state.q_rad.iter().chain(&state.dq_radps).all(|v| v.is_finite()),
        "{}: non-finite values",
        path.display()
    );
    Ok(state)
}

/// The simulated H12 after one second standing at its default pose under `com_balance`.
fn standing_state() -> fame::robot::RobotState {
    let mut sim = fame::sim::Simulator::h12(Default::default()).expect("the project's H12");
    let tables = fame::model::JointTables::h12();
    let q = tables.default_pose();
    fame::robot::SimulatedRobot::reset_standing(&mut sim, &q);
    let mut control = fame::control::ControlLoop::with_bundles(&[]).expect("built-in controllers");
    let targets = fame::control::Targets {
        upper_body_rad: tables.groups.upper_body.iter().map(|&j| q[j]).collect(),
        base_height_m: 1.0,
        velocity_command: [0.0; 3],
    };
    for _ in 0..50 {
        fame::closed_loop::control_period(&mut sim, &mut control, &targets);
    }
    fame::robot::Robot::state(&mut sim)
}

fn bundle_command(action: BundleAction) -> Result<()> {
    use fame::policy::onnx_writer::HistoryOrder;
    use fame::policy::{Manifest, PolicyBundle, write_bundle};
    match action {
        BundleAction::Check { dir, state } => {
            let bundle = PolicyBundle::load(&dir)?;
            let m = &bundle.manifest;
            println!(
                "bundle `{}` ({}): variant {}, {} Hz",
                m.name,
                dir.display(),
                m.variant.label(),
                m.control_rate_hz
            );
            println!("  observation step, entry by entry:");
            for line in fame::policy::inspect::observation_layout(m) {
                println!("{line}");
            }
            let scale = match &m.action.scale {
                fame::policy::manifest::Scale::Uniform(v) => format!("{v}"),
                fame::policy::manifest::Scale::PerEntry(v) => format!("{v:?}"),
            };
            println!(
                "  action: {} joints, target q0 + {scale} x a{}{}",
                m.action.joints.len(),
                m.action.clip.map_or(String::new(), |c| format!(", a clipped to ±{c}")),
                if m.action.scaled_clip_rad.is_some() { ", scaled action clipped per joint" } else { "" }
            );
            match &m.encoder {
                Some(e) => println!(
                    "  encoder: {} -> {} latents, forces in the {:?} frame",
                    e.file, e.latent_size, e.force_frame
                ),
                None => println!("  no encoder"),
            }
            println!("  loads and matches the H12: ok");
            let (state, source) = match state {
                Some(path) => (read_state_file(&path)?, path.display().to_string()),
                None => (standing_state(), "the simulated H12 after 1 s standing under com_balance".to_string()),
            };
            let report = fame::control::dry_run(&dir, &state).map_err(|e| anyhow::anyhow!(e))?;
            println!("  one tick on {source}:");
            println!("    {:<28} {:>9} {:>11} {:>11}", "action joint", "a", "q0 (rad)", "target (rad)");
            for (k, (joint, &motor)) in m.action.joints.iter().zip(&bundle.action_motors).enumerate() {
                println!(
                    "    {joint:<28} {:>9.4} {:>11.4} {:>11.4}",
                    report.output.action[k], m.default_pose_rad[motor], report.command.q_target_rad[motor]
                );
            }
        }
        BundleAction::Template { layout, variant, history_order } => {
            let order: HistoryOrder = serde_json::from_value(serde_json::Value::String(history_order.clone()))
                .map_err(|_| anyhow::anyhow!("unknown history order `{history_order}`"))?;
            let name = if layout == "paper" { &variant } else { &layout };
            let manifest =
                Manifest::layout(&layout, parse_variant(&variant)?, name, order).map_err(|e| anyhow::anyhow!(e))?;
            println!("{}", serde_json::to_string_pretty(&manifest)?);
        }
        BundleAction::Fixture { dir, layout, variant, seed } => {
            use rand::SeedableRng;
            let manifest = Manifest::layout(
                &layout,
                parse_variant(&variant)?,
                &format!("{variant}-fixture"),
                HistoryOrder::NewestFirst,
            )
            .map_err(|e| anyhow::anyhow!(e))?;
            let graphs = fame::policy::fixture_graphs(&manifest, &mut rand::rngs::StdRng::seed_from_u64(seed));
            let graphs: Vec<(&str, Vec<u8>)> = graphs.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
            write_bundle(&dir, &manifest, &graphs)?;
            PolicyBundle::load(&dir)?;
            println!("wrote a random-weight {layout} bundle to {}", dir.display());
        }
    }
    Ok(())
}

impl From<ServeArgs> for fame::serve::ServeOptions {
    fn from(a: ServeArgs) -> Self {
        fame::serve::ServeOptions {
            addr: a.addr,
            meshes: a.meshes,
            bundles: a.bundles,
            policies: a.policies,
            controller: a.controller,
            seed: a.seed,
            rerun: a.rerun,
            recordings: a.recordings,
            recording_cap: (a.recording_max_s, (a.recording_max_mb * 1e6) as u64),
            token: a.token,
            allowed_hosts: a.allowed_hosts,
            robot: match a.robot.as_str() {
                "dds" => {
                    fame::backends::RobotChoice::Dds(fame::unitree::DdsConfig { domain: a.domain, interface: a.iface })
                }
                _ => fame::backends::RobotChoice::Simulated,
            },
        }
    }
}

fn main() -> Result<()> {
    // No subcommand: `serve` with every default, exactly as `fame serve` parses it.
    let command = Cli::parse().command.unwrap_or_else(|| Command::Serve(ServeArgs::parse_from(["serve"])));
    let trains = match &command {
        Command::Train { .. } => true,
        Command::Bench { which, .. } => which == "train",
        _ => false,
    };
    if trains {
        one_thread_per_tensor_operation();
    }
    if matches!(command, Command::Train { .. }) {
        // (`fame bench train` times the update both ways and applies it in between.)
        fame::train::alloc::keep_tensor_buffers_on_the_heap();
    }
    match command {
        Command::Serve(mut args) => {
            if let Some(dir) = &args.meshes {
                anyhow::ensure!(dir.is_dir(), "--meshes {}: no such folder", dir.display());
            }
            args.policies = find_policies(args.policies);
            fame::serve::run(args.into())
        }
        Command::VirtualH12 { domain, iface, duration, hand_forces, seed, gantry } => {
            let f = hand_forces.unwrap_or_else(|| vec![0.0; 6]);
            let options = fame::unitree::virtual_h12::VirtualOptions {
                dds: fame::unitree::DdsConfig { domain, interface: Some(iface.clone()) },
                duration_s: duration,
                hand_forces_n: [[f[0], f[1], f[2]], [f[3], f[4], f[5]]],
                seed,
                gantry: match gantry.as_str() {
                    "off" => fame::unitree::virtual_h12::Gantry::Off,
                    "fixed" => fame::unitree::virtual_h12::Gantry::Fixed,
                    _ => fame::unitree::virtual_h12::Gantry::UntilRunning,
                },
            };
            eprintln!(
                "fame virtual-h12: rt/lowstate at 500 Hz on domain {domain}, {iface}{}",
                match options.gantry {
                    fame::unitree::virtual_h12::Gantry::UntilRunning =>
                        "; the robot hangs in its gantry until the controller runs",
                    fame::unitree::virtual_h12::Gantry::Fixed => "; the pelvis is fixed in the air",
                    fame::unitree::virtual_h12::Gantry::Off => "",
                }
            );
            let report = fame::unitree::virtual_h12::run(&options)?;
            println!("{}", serde_json::to_string(&report)?);
            Ok(())
        }
        Command::Model { urdf: path, meshes, json } => model_summary(path, meshes, json),
        Command::SimCheck { json, mujoco, python } => sim_check(json, mujoco, python),
        Command::Bundle { action } => bundle_command(action),
        Command::Eval(args) => eval_command(args),
        Command::Report { out, folders, no_figures } => report_command(&out, &folders, no_figures),
        Command::Probe { probe } => probe_command(probe),
        Command::Train { variant, config, out, iterations, init_from, recipe } => {
            let variant = parse_variant(&variant)?;
            anyhow::ensure!(
                variant != fame::policy::Variant::Custom,
                "fame train trains the paper's variants: base, base_curr or fame"
            );
            let mut config = fame::train::run::load_config(config.as_deref())?;
            if let Some(recipe) = recipe {
                config.recipe = serde_json::from_value(serde_json::Value::String(recipe.clone()))
                    .map_err(|_| anyhow::anyhow!("--recipe {recipe}: expected ppo or distill"))?;
            }
            if let Some(i) = iterations {
                config.iterations = i;
            }
            if init_from.is_some() {
                config.init_from = init_from;
            }
            let out = out.unwrap_or_else(|| fame::train::run::default_out(variant));
            fame::train::run::train(variant, &config, &out, true)
        }
        Command::Bench { which, seconds, no_reference, python, json } => {
            run_bench(&which, seconds, !no_reference, python, json)
        }
    }
}

fn model_summary(path: Option<PathBuf>, meshes: Option<PathBuf>, json: bool) -> Result<()> {
    let options = urdf::LoadOptions { mesh_dir: meshes, ..Default::default() };
    let model = match &path {
        Some(p) => urdf::from_urdf_file(p, &options).with_context(|| format!("loading {}", p.display()))?,
        None => urdf::h12_with(&options)?,
    };
    let tables = JointTables::h12();
    let tables_ok = tables.check_against(&model);
    let mesh_visuals =
        model.bodies.iter().flat_map(|b| &b.visuals).filter(|v| matches!(v.geometry, Geometry::Mesh { .. })).count();
    let hands: Vec<_> = ["left_hand_point", "right_hand_point"]
        .iter()
        .filter_map(|h| {
            model
                .frame(h)
                .ok()
                .map(|f| (h.to_string(), model.bodies[f.body].name.clone(), f.placement.translation.vector))
        })
        .collect();
    if json {
        let value = serde_json::json!({
            "name": model.name,
            "bodies": model.bodies.len(),
            "joints": model.joints.iter().map(|j| serde_json::json!({
                "name": j.name, "lower_rad": j.limits.lower_rad, "upper_rad": j.limits.upper_rad,
                "effort_nm": j.limits.effort_nm, "velocity_radps": j.limits.velocity_radps,
            })).collect::<Vec<_>>(),
            "frames": model.frames.iter().map(|f| &f.name).collect::<Vec<_>>(),
            "total_mass_kg": model.total_mass_kg(),
            "mesh_visuals": mesh_visuals,
            "hand_points": hands.iter().map(|(h, b, p)| serde_json::json!({"frame": h, "body": b, "offset_m": [p.x, p.y, p.z]})).collect::<Vec<_>>(),
            "matches_h12_tables": tables_ok.is_ok(),
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    println!(
        "model `{}`: {} bodies, {} joints, {} frames, {:.3} kg",
        model.name,
        model.bodies.len(),
        model.nq(),
        model.frames.len(),
        model.total_mass_kg()
    );
    println!("{:>3}  {:28} {:>8} {:>8} {:>8} {:>8}", "#", "joint", "lower", "upper", "effort", "vel");
    for (i, j) in model.joints.iter().enumerate() {
        let l = &j.limits;
        println!(
            "{i:>3}  {:28} {:>8.3} {:>8.3} {:>8.1} {:>8.1}",
            j.name, l.lower_rad, l.upper_rad, l.effort_nm, l.velocity_radps
        );
    }
    for (h, b, p) in &hands {
        println!("{h}: on {b} at ({:.6}, {:.6}, {:.6}) m", p.x, p.y, p.z);
    }
    println!("visuals from meshes: {mesh_visuals}");
    match tables_ok {
        Ok(()) => println!("joint order and presets agree with the H12 tables"),
        Err(e) => println!("does not match the H12 tables: {e}"),
    }
    Ok(())
}

/// The real-robot path on loopback: `fame virtual-h12` (in a thread) and the DDS client under
/// `com_balance` through the whole safety sequence to `running`; the virtual robot measures the
/// time from publishing a state to receiving the command that answers it.
fn dds_bench(seconds: f64, json: bool) -> Result<()> {
    use fame::robot::{OperatorRequest, Supervised};
    use fame::unitree::virtual_h12::{self, Gantry, VirtualOptions};
    // The supervisor needs 2.5 s to reach hold; the measurement covers the whole run.
    let duration_s = seconds.max(1.0) + 3.0;
    let dds = fame::unitree::DdsConfig::loopback();
    let options = VirtualOptions {
        dds: dds.clone(),
        duration_s: Some(duration_s),
        hand_forces_n: [[0.0; 3]; 2],
        seed: 1,
        gantry: Gantry::UntilRunning,
    };
    let virtual_robot = std::thread::spawn(move || virtual_h12::run(&options).map_err(|e| e.to_string()));
    let mut robot = fame::unitree::DdsRobot::connect(&dds)?;
    let mut control = fame::control::ControlLoop::with_bundles(&[]).map_err(|e| anyhow::anyhow!(e))?;
    let targets = fame::control::Targets::nominal(JointTables::h12());
    let start = std::time::Instant::now();
    let mut next = start;
    let mut ticks = 0u64;
    let mut tick_us = Vec::new();
    while !virtual_robot.is_finished() {
        let t = std::time::Instant::now();
        fame::closed_loop::control_period(&mut robot, &mut control, &targets);
        tick_us.push(t.elapsed().as_secs_f64() * 1e6);
        ticks += 1;
        if robot.status().state == "hold" {
            let _ = robot.request(OperatorRequest::Start);
        }
        next += Duration::from_millis(20);
        if let Some(wait) = next.checked_duration_since(std::time::Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    let status = robot.status();
    let report = virtual_robot
        .join()
        .map_err(|_| anyhow::anyhow!("the virtual robot panicked"))?
        .map_err(|e| anyhow::anyhow!(e))?;
    tick_us.sort_by(f64::total_cmp);
    let tick_p50 = tick_us.get(tick_us.len() / 2).copied().unwrap_or(f64::NAN);
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "virtual": report, "supervisor": status, "control_ticks": ticks, "control_tick_p50_us": tick_p50 })
            )?
        );
    } else {
        println!(
            "rt/lowstate -> rt/lowcmd answering it, through fame virtual-h12 and the DDS client on lo ({} pairs over {duration_s:.1} s):\n  p50 {:.2} ms   p99 {:.2} ms\n  states published {}, commands applied {}, bad CRC {}; supervisor {} after {ticks} control ticks (p50 {tick_p50:.0} µs); robot {}\n",
            report.latency_samples,
            report.latency_p50_ms,
            report.latency_p99_ms,
            report.states_published,
            report.commands_applied,
            report.commands_bad_crc,
            status.state,
            if report.fallen { "fell" } else { "standing" },
        );
    }
    Ok(())
}

fn run_bench(which: &str, seconds: f64, reference: bool, python: Option<String>, json: bool) -> Result<()> {
    let budget = Duration::from_secs_f64(seconds.max(0.05));
    match which {
        "dynamics" => {}
        "sim" => return sim_bench(budget, reference, python, json),
        "control" => return control_bench(budget, reference, python, json),
        "train" => return train_bench(json),
        "dds" => return dds_bench(seconds, json),
        other => anyhow::bail!("unknown benchmark `{other}` (available: dynamics, sim, control, train, dds)"),
    }
    let rows = bench::dynamics_benchmarks(budget);
    let reference = if reference { pinocchio_reference(python, seconds) } else { Err(anyhow::anyhow!("skipped")) };
    if json {
        let value = serde_json::json!({
            "rows": rows,
            "reference": reference.as_ref().ok(),
            "reference_error": reference.as_ref().err().map(|e| e.to_string()),
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    print!("{}", bench::table(&rows));
    match reference {
        Ok(reference) => {
            let version = reference.get("pinocchio_version").and_then(|v| v.as_str()).unwrap_or("?");
            println!("\nside by side with Pinocchio {version} (from Python, the paper's way of calling it):");
            for row in &rows {
                if let Some(ns) = reference.get(&row.name).and_then(|v| v.as_f64()) {
                    println!(
                        "  {:48} fame {:>8.3} µs  pinocchio {:>8.3} µs  ratio {:>6.1}x",
                        row.name,
                        row.median_ns / 1e3,
                        ns / 1e3,
                        ns / row.median_ns
                    );
                }
            }
        }
        Err(e) => println!("\n(reference not run: {e})"),
    }
    Ok(())
}

/// Training runs its tensor operations one thread each and two of them side by side (the PPO
/// update's actor and critic halves, `train::ppo`): at the update's sizes (minibatches of 384,
/// layers of 256-512) candle's own split of an operation over both cores costs more than it
/// gains, and two callers of its shared worker pool take turns (measured: update 1.78 s per
/// iteration with candle's threads, 1.21 s with one thread per operation and two halves). candle
/// and its GEMM read the thread count from RAYON_NUM_THREADS; a user's own setting is kept.
fn one_thread_per_tensor_operation() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() && std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: called first thing in main, before this process starts any other thread.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
}

/// Three iterations of the default training configuration; prints env-steps/s and where the time
/// goes, first with the C library's default allocation thresholds, then with training's
/// (`train::alloc`), side by side.
fn train_bench(json: bool) -> Result<()> {
    use fame::train::run::{IterationMetrics, TrainConfig, train};
    let config = TrainConfig { iterations: 3, checkpoint_every: 1000, ..Default::default() };
    // env-steps/s, rollout s and update s per iteration, averaged over the iterations after the
    // first (which warms caches and allocators).
    let run = |label: &str| -> Result<(f64, f64, f64)> {
        let dir = std::env::temp_dir().join(format!("fame-bench-train-{}-{label}", std::process::id()));
        train(fame::policy::Variant::Base, &config, &dir, false)?;
        let rows: Vec<IterationMetrics> = std::fs::read_to_string(dir.join("metrics.jsonl"))?
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect();
        let _ = std::fs::remove_dir_all(&dir);
        let steady: Vec<&IterationMetrics> = rows.iter().skip(1).collect();
        let n = steady.len().max(1) as f64;
        Ok((
            steady.iter().map(|r| r.env_steps_per_s).sum::<f64>() / n,
            steady.iter().map(|r| r.rollout_s).sum::<f64>() / n,
            steady.iter().map(|r| r.update_s).sum::<f64>() / n,
        ))
    };
    let (default_steps_per_s, default_rollout, default_update) = run("default")?;
    let heap_settings_taken = fame::train::alloc::keep_tensor_buffers_on_the_heap();
    let (steps_per_s, rollout, update) = run("heap")?;
    // What the update's matrix products amount to, against candle's own GEMM rate here.
    let manifest = fame::train::run::run_manifest(fame::policy::Variant::Base, &config);
    // The critic sees o_t and the base velocity (as `TrainEnv::critic_size`).
    let nets = fame::train::nets::ActorCritic::new(&manifest, manifest.step_size() + 3, 1.0, 1)?;
    let samples = (config.num_envs * config.steps_per_env) as f64;
    let update_gflop = nets.update_flops_per_sample() * samples * config.ppo.epochs as f64 / 1e9;
    let gemm = bench::gemm_rates(Duration::from_millis(500));
    let [candle_layers_s, fused_elu_s, fused_dense_s] = bench::layer_pass_times(Duration::from_secs(3));
    let peak = gemm.iter().map(|g| g.two_threads_gflops).fold(0.0, f64::max);
    if json {
        println!(
            "{}",
            serde_json::json!({"env_steps_per_s": steps_per_s, "rollout_s": rollout, "update_s": update,
                "default_allocation": {"env_steps_per_s": default_steps_per_s, "rollout_s": default_rollout,
                    "update_s": default_update},
                "heap_settings_taken": heap_settings_taken,
                "samples_per_iteration": config.num_envs * config.steps_per_env,
                "update_gflop": update_gflop, "update_gflops": update_gflop / update,
                "mlp_pass_s": {"candle": candle_layers_s, "fused_elu": fused_elu_s, "fused_dense": fused_dense_s},
                "gemm": gemm})
        );
    } else {
        println!(
            "training, {} envs x {} steps per iteration: {steps_per_s:.0} env-steps/s (rollout {rollout:.2} s, PPO update {update:.2} s per iteration)",
            config.num_envs, config.steps_per_env
        );
        println!(
            "  with the C library's default allocation thresholds, same run: {default_steps_per_s:.0} env-steps/s (rollout {default_rollout:.2} s, PPO update {default_update:.2} s); update {:.2}x faster with training's{}",
            default_update / update,
            if heap_settings_taken { "" } else { " (not taken by this C library)" }
        );
        for g in &gemm {
            println!(
                "  candle f32 matmul {}: {:.1} GFLOP/s on one thread, {:.1} GFLOP/s for two side by side",
                g.shape, g.one_thread_gflops, g.two_threads_gflops
            );
        }
        println!(
            "  an MLP of the head's widths, forward + backward over 384 rows: {:.2} ms from candle's nodes, {:.2} ms with the fused ELU ({:.2}x), {:.2} ms with the fused dense layer ({:.2}x; training's)",
            candle_layers_s * 1e3,
            fused_elu_s * 1e3,
            candle_layers_s / fused_elu_s,
            fused_dense_s * 1e3,
            candle_layers_s / fused_dense_s
        );
        println!(
            "  PPO update: {update_gflop:.1} GFLOP of layer products per iteration ({} epochs), {:.1} GFLOP/s = {:.0} % of the best two-thread matmul rate above",
            config.ppo.epochs,
            update_gflop / update,
            100.0 * update_gflop / update / peak
        );
    }
    Ok(())
}

fn control_bench(budget: Duration, reference: bool, python: Option<String>, json: bool) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("fame-bench-control-{}", std::process::id()));
    let rows = bench::control_benchmarks(budget, &dir);
    let ort = if reference {
        let seconds = budget.as_secs_f64().to_string();
        let encoder = dir.join("encoder.onnx").display().to_string();
        let actor = dir.join("actor.onnx").display().to_string();
        let args = [
            "bench".to_string(),
            seconds,
            encoder.clone(),
            "x_enc".into(),
            "21".into(),
            actor.clone(),
            "obs".into(),
            "252".into(),
        ];
        run_reference_script(python, "onnxruntime_run.py", &args).map(|v| (v, encoder, actor))
    } else {
        Err(anyhow::anyhow!("skipped"))
    };
    let _ = std::fs::remove_dir_all(&dir);
    if json {
        let value = serde_json::json!({"rows": rows, "onnxruntime": ort.as_ref().ok().map(|(v, _, _)| v)});
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    print!("{}", bench::table(&rows));
    match ort {
        Ok((v, encoder, actor)) => {
            println!(
                "\nside by side with onnxruntime {} (one thread, called from Python):",
                v["onnxruntime_version"].as_str().unwrap_or("?")
            );
            for (row, file) in rows.iter().take(2).zip([encoder, actor]) {
                let us = v[&file].as_f64().unwrap_or(f64::NAN);
                println!(
                    "  {:32} tract {:>7.2} µs  onnxruntime {:>7.2} µs  ratio {:.2}",
                    row.name,
                    row.median_ns / 1e3,
                    us,
                    row.median_ns / 1e3 / us
                );
            }
        }
        Err(e) => println!("\n(onnxruntime not run: {e})"),
    }
    Ok(())
}

fn sim_check(json: bool, mujoco: bool, python: Option<String>) -> Result<()> {
    use fame::sim::validation;
    let tables = JointTables::h12();
    let fall = validation::passive_fall(5.0);
    let mujoco_fall = if mujoco {
        let mjcf = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/h1_2/h1_2_handless.xml");
        Some(run_reference_script(python, "mujoco_reference.py", &[mjcf.display().to_string(), "fall".into()]))
    } else {
        None
    };
    let sag = validation::fixed_base_sag(6.0);
    let sag_worst = sag.iter().map(|c| c.error()).fold(0.0, f64::max);
    let mut static_worst = 0.0f64;
    let mut estimator_worst = [0.0f64; 2];
    for preset in tables.presets.iter().filter(|p| p.id.starts_with('C')) {
        for c in validation::static_arm_torques(&preset.q_ub, 2.0) {
            if c.predicted.abs() > 1.0 {
                static_worst = static_worst.max(c.error() / c.predicted.abs());
            }
        }
        for kind in fame::estimator::EstimatorKind::ALL {
            for case in validation::estimator_static(&preset.id, 40.0, 3.0, kind) {
                estimator_worst[kind as usize] = estimator_worst[kind as usize].max(case.max_axis_error_n);
            }
        }
    }
    let sweep = validation::estimator_sweep(nalgebra::Vector3::new(0.0, 12.0, -16.0), 1.0, 6.0, None);
    let (robustness, reset_exact) = validation::robustness();
    let report = serde_json::json!({
        "passive_fall": fall,
        "mujoco_passive_fall": mujoco_fall.as_ref().map(|r| r.as_ref().map_err(|e| e.to_string()).ok()),
        "sag_worst_error_rad": sag_worst,
        "static_torque_worst_relative_error": static_worst,
        "estimator_static_worst_axis_error_n": {
            "quasi_static": estimator_worst[0],
            "dynamic": estimator_worst[1],
        },
        "estimator_sweep": sweep,
        "robustness": robustness,
        "reset_restores_initial_state": reset_exact,
    });
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let fall_s = fall.time_to_fall_s.map(|t| format!("{t:.3} s")).unwrap_or_else(|| "never".into());
    println!("passive PD at the training gains, released standing: pelvis below 0.6 m after {fall_s}");
    if let Some(Ok(m)) = &mujoco_fall {
        println!("  MuJoCo on Unitree's MJCF, same set-up: {:.3} s", m["time_to_fall_s"].as_f64().unwrap_or(f64::NAN));
    }
    println!("pelvis fixed, PD sag against gravity's prediction: worst error {sag_worst:.2e} rad");
    println!("static arm torques in C1-C5 against gravity torques: worst {:.2e} %", static_worst * 100.0);
    println!(
        "estimators, C1-C5, 40 N in 26 directions, settled: worst per-axis error quasi_static {:.3} N, dynamic {:.3} N",
        estimator_worst[0], estimator_worst[1]
    );
    for s in &sweep {
        println!(
            "{} estimator during a {:.1} rad/s arm sweep under 20 N: RMSE {:.2} N, max {:.2} N",
            s.estimator, s.peak_joint_speed_radps, s.rmse_n, s.max_error_n
        );
    }
    for r in &robustness {
        println!(
            "{}: finite {}, worst past a limit {:.3} rad, pelvis speed <= {:.2} m/s",
            r.scenario, r.all_finite, r.worst_limit_violation_rad, r.max_pelvis_speed_mps
        );
    }
    println!("reset restores the initial state exactly: {reset_exact}");
    Ok(())
}

fn sim_bench(budget: Duration, reference: bool, python: Option<String>, json: bool) -> Result<()> {
    let ours = bench::sim_benchmarks(budget);
    // MuJoCo twice: with the PD in a Python loop as the validation runs it, and natively (the PD as
    // servo actuators, stepped by `mujoco.rollout` in C on 1 and 2 threads).
    let mjcf = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/h1_2/h1_2_handless.xml");
    let run_mujoco = |mode: &str| {
        if !reference {
            return Err(anyhow::anyhow!("skipped"));
        }
        anyhow::ensure!(mjcf.is_file(), "MuJoCo's reference needs Unitree's MJCF at {}", mjcf.display());
        run_reference_script(
            python.clone(),
            "mujoco_reference.py",
            &[mjcf.display().to_string(), mode.into(), budget.as_secs_f64().to_string()],
        )
    };
    let mujoco = run_mujoco("bench");
    let native = run_mujoco("native");
    if json {
        let value = serde_json::json!({
            "fame": ours,
            "mujoco": mujoco.as_ref().ok(),
            "mujoco_native": native.as_ref().ok(),
            "mujoco_error": mujoco.as_ref().err().map(|e| e.to_string()),
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    println!("H12, both feet on the ground, first second after release, dt 5 ms, PD every step:");
    println!(
        "  fame (rapier 0.36, f64): {:.1} µs/step, {:.1}x real time on one core",
        ours.physics_step_us, ours.real_time_factor
    );
    println!("  snapshot restore: {:.1} µs", ours.snapshot_restore_us);
    let stood = |s: f64| if s >= 10.0 { "stands 10 s".to_string() } else { format!("falls at {s:.2} s") };
    println!(
        "  experiment, split at the waist (two multibodies + an impulse joint): {:.1} µs/step ({:.2}x faster); \
         com_balance unloaded: {} (one multibody: {})",
        ours.split_at_waist_step_us,
        ours.physics_step_us / ours.split_at_waist_step_us,
        stood(ours.com_balance_stands_split_s),
        stood(ours.com_balance_stands_s)
    );
    println!(
        "  {} instances on {} cores: {:.0} steps/s, {:.1}x real time",
        ours.threads, ours.threads, ours.steps_per_s_all_cores, ours.real_time_factor_all_cores
    );
    match mujoco {
        Ok(m) => {
            let us = m["us_per_step"].as_f64().unwrap_or(f64::NAN);
            println!(
                "  MuJoCo {} (Unitree's MJCF, PD in Python): {:.1} µs/step, {:.1}x real time",
                m["mujoco_version"].as_str().unwrap_or("?"),
                us,
                m["real_time_factor"].as_f64().unwrap_or(f64::NAN)
            );
            println!("  ratio fame / MuJoCo step time: {:.2}", ours.physics_step_us / us);
        }
        Err(e) => println!("  (MuJoCo not run: {e})"),
    }
    if let Ok(n) = native {
        let one = n["threads_1"]["us_per_step"].as_f64().unwrap_or(f64::NAN);
        let two = n["threads_2"]["steps_per_s"].as_f64().unwrap_or(f64::NAN);
        println!(
            "  MuJoCo {} native (PD as servo actuators, mujoco.rollout): {one:.1} µs/step on one thread; {two:.0} steps/s on 2 threads",
            n["mujoco_version"].as_str().unwrap_or("?")
        );
        println!(
            "  ratio fame / MuJoCo native: {:.2} (one core), {:.2} (2 cores, throughput)",
            ours.physics_step_us / one,
            two / ours.steps_per_s_all_cores
        );
    }
    Ok(())
}

/// Runs a script of tests/reference with the reference Python and parses its JSON output.
fn run_reference_script(python: Option<String>, script: &str, args: &[String]) -> Result<serde_json::Value> {
    let python = python.or_else(|| std::env::var("FAME_PYTHON").ok()).unwrap_or_else(|| "python3".into());
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/reference").join(script);
    anyhow::ensure!(path.is_file(), "{} not found (run from a checkout)", path.display());
    let output = std::process::Command::new(&python)
        .arg(&path)
        .args(args)
        .output()
        .with_context(|| format!("running {python}"))?;
    anyhow::ensure!(
        output.status.success(),
        "{script} failed (pip install -r tests/reference/requirements.txt): {}",
        String::from_utf8_lossy(&output.stderr).lines().last().unwrap_or("")
    );
    Ok(serde_json::from_slice(&output.stdout)?)
}

/// Runs tests/reference/pinocchio_bench.py on the project's URDF.
fn pinocchio_reference(python: Option<String>, seconds: f64) -> Result<serde_json::Value> {
    let dir = std::env::temp_dir().join(format!("fame-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let urdf_path = dir.join("h12.urdf");
    std::fs::write(&urdf_path, urdf::H12_URDF)?;
    let result =
        run_reference_script(python, "pinocchio_bench.py", &[urdf_path.display().to_string(), seconds.to_string()]);
    let _ = std::fs::remove_dir_all(&dir);
    result
}
