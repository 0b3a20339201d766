//! The commands' bodies, one module each (`main.rs` holds the command line and the dispatch),
//! and what several of them share.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

pub mod bench;
pub mod bundle;
pub mod eval;
pub mod identify;
pub mod model;
pub mod probe;
pub mod report;
pub mod serve;
pub mod sim_check;
pub mod train;
pub mod virtual_h12;

/// Which robot a command drives (`serve`, `identify`).
#[derive(clap::Args)]
pub struct RobotArgs {
    /// `sim`: the simulated H1_2 (`identify`: hanging in a gantry); `dds`: a real H1_2 (or `fame
    /// virtual-h12`) over Unitree's DDS interface, under the safety supervisor (see the README's
    /// real-robot section).
    #[arg(long, default_value = "sim", value_parser = ["sim", "dds"])]
    robot: String,
    /// With `--robot dds`: the network interface wired to the robot (`lo` for the virtual one).
    #[arg(long)]
    iface: Option<String>,
    /// With `--robot dds`: the DDS domain (0 on the robot, 1 for the virtual one).
    #[arg(long, default_value_t = 0)]
    domain: u16,
    /// With `--robot sim`: the physics engine, rapier or mujoco (a build with the `mujoco`
    /// feature; docs/guide/mujoco.md).
    #[arg(long, value_enum, default_value_t = fame::sim::Physics::Rapier)]
    pub physics: fame::sim::Physics,
}

impl RobotArgs {
    /// The DDS link to open, or `None` for the simulator.
    pub fn dds(&self) -> Option<fame::unitree::DdsConfig> {
        (self.robot == "dds").then(|| fame::unitree::DdsConfig { domain: self.domain, interface: self.iface.clone() })
    }
}

pub fn default_jobs(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
}

/// The policies folder: as given, or, for the default `policies` missing from the current
/// folder, the project's (beside the binary's `target/`, or where it was built); says where it
/// looked when none is found (the built-in controllers still run).
pub fn find_policies(given: PathBuf) -> PathBuf {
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

pub fn parse_variant(v: &str) -> Result<fame::policy::Variant> {
    serde_json::from_value(serde_json::Value::String(v.to_string()))
        .map_err(|_| anyhow::anyhow!("unknown variant `{v}` (base, base_curr, fame, custom)"))
}

/// Runs a script of tests/reference with the reference Python and parses its JSON output.
pub fn run_reference_script(python: Option<String>, script: &str, args: &[String]) -> Result<serde_json::Value> {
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

/// What every report-printing command ends with: `value` as pretty JSON under `--json`, else
/// the text that `table` writes.
pub fn print_report(
    json: bool,
    value: &impl Serialize,
    table: impl FnOnce(&mut String) -> std::fmt::Result,
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(value)?);
    } else {
        let mut text = String::new();
        table(&mut text).map_err(|_| anyhow::anyhow!("formatting the report"))?;
        print!("{text}");
    }
    Ok(())
}
