//! `fame`: the command-line entry point: the commands and their options, and the dispatch. Each
//! command's body is a module of `cli/`, a thin shell over the library.

mod cli;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

use cli::bundle::BundleAction;
use cli::eval::EvalArgs;
use cli::identify::IdentifyArgs;
use cli::probe::ProbeKind;
use cli::serve::ServeArgs;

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
        /// The joint model the simulated robot has (`project`, `menagerie`, `unitree_mujoco`, or a
        /// .toml file): a stand-in for a real H1_2 whose joints are not the project's.
        #[arg(long, default_value = "project", value_parser = cli::serve::parse_joint_model)]
        joint_model: fame::model::JointModel,
        /// The physics engine: rapier, or mujoco (a build with the `mujoco` feature).
        #[arg(long, value_enum, default_value_t = fame::sim::Physics::Rapier)]
        physics: fame::sim::Physics,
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
        /// Override the config's `[env] joint_model`: the joint model the simulator applies and
        /// the estimator assumes (`project`, `menagerie`, `unitree_mujoco`, or a .toml file), or
        /// `random`: one drawn per episode within ±50 % of `unitree_mujoco`.
        #[arg(long)]
        joint_model: Option<String>,
        /// Override the config's `[env] physics`: rapier, or mujoco (a build with the feature).
        #[arg(long, value_enum)]
        physics: Option<fame::sim::Physics>,
    },
    /// Identify each arm joint's rotor inertia, damping and friction from an excitation (the
    /// simulator in a gantry, or a real H1_2 over DDS) and write the set for `--joint-model FILE`.
    Identify(IdentifyArgs),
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
        /// The joint model the simulator applies and the estimators assume (`project`,
        /// `menagerie`, `unitree_mujoco` or a .toml file).
        #[arg(long, default_value = "project", value_parser = cli::serve::parse_joint_model)]
        joint_model: fame::model::JointModel,
        /// The physics engine checked: rapier, or mujoco (a build with the `mujoco` feature),
        /// whose figures are then printed beside rapier's.
        #[arg(long, value_enum, default_value_t = fame::sim::Physics::Rapier)]
        physics: fame::sim::Physics,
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
        /// `train`: the physics engine of the environments (rapier or mujoco).
        #[arg(long, value_enum, default_value_t = fame::sim::Physics::Rapier)]
        physics: fame::sim::Physics,
    },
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
        cli::train::one_thread_per_tensor_operation();
    }
    if matches!(command, Command::Train { .. }) {
        // (`fame bench train` times the update both ways and applies it in between.)
        fame::train::alloc::keep_tensor_buffers_on_the_heap();
    }
    match command {
        Command::Serve(args) => cli::serve::run(args),
        Command::VirtualH12 { domain, iface, duration, hand_forces, seed, gantry, joint_model, physics } => {
            cli::virtual_h12::run(domain, iface, duration, hand_forces, seed, gantry, joint_model, physics)
        }
        Command::Model { urdf, meshes, json } => cli::model::run(urdf, meshes, json),
        Command::SimCheck { json, mujoco, python, joint_model, physics } => {
            cli::sim_check::run(json, mujoco, python, joint_model, physics)
        }
        Command::Bundle { action } => cli::bundle::run(action),
        Command::Eval(args) => cli::eval::run(args),
        Command::Report { out, folders, no_figures } => cli::report::run(&out, &folders, no_figures),
        Command::Identify(args) => cli::identify::run(args),
        Command::Probe { probe } => cli::probe::run(probe),
        Command::Train { variant, config, out, iterations, init_from, recipe, joint_model, physics } => {
            cli::train::run(variant, config, out, iterations, init_from, recipe, joint_model, physics)
        }
        Command::Bench { which, seconds, no_reference, python, json, physics } => {
            cli::bench::run(&which, seconds, !no_reference, python, json, physics)
        }
    }
}
