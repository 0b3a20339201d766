//! `fame`: the command-line entry point. Each subcommand is a thin shell over the library.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use fame::bench;
use fame::model::{Geometry, JointTables, urdf};

#[derive(Parser)]
#[command(
    name = "fame",
    version,
    about = "Force-adaptive humanoid balance (FAME) on the Unitree H1_2"
)]
struct Cli {
    /// With no subcommand: the main job (today the model summary; the server once it exists).
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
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
    /// Time the hot paths (and their independent references, side by side).
    Bench {
        /// Which benchmarks: `dynamics` (kinematics, Jacobians, gravity, RNEA, estimator, IK).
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

fn main() -> Result<()> {
    let command = Cli::parse().command.unwrap_or(Command::Model {
        urdf: None,
        meshes: None,
        json: false,
    });
    match command {
        Command::Model {
            urdf: path,
            meshes,
            json,
        } => model_summary(path, meshes, json),
        Command::Bench {
            which,
            seconds,
            no_reference,
            python,
            json,
        } => run_bench(&which, seconds, !no_reference, python, json),
    }
}

fn model_summary(path: Option<PathBuf>, meshes: Option<PathBuf>, json: bool) -> Result<()> {
    let options = urdf::LoadOptions {
        mesh_dir: meshes,
        ..Default::default()
    };
    let model = match &path {
        Some(p) => {
            urdf::from_urdf_file(p, &options).with_context(|| format!("loading {}", p.display()))?
        }
        None => urdf::h12_with(&options)?,
    };
    let tables = JointTables::h12();
    let tables_ok = tables.check_against(&model);
    let mesh_visuals = model
        .bodies
        .iter()
        .flat_map(|b| &b.visuals)
        .filter(|v| matches!(v.geometry, Geometry::Mesh { .. }))
        .count();
    let hands: Vec<_> = ["left_hand_point", "right_hand_point"]
        .iter()
        .filter_map(|h| {
            model.frame(h).ok().map(|f| {
                (
                    h.to_string(),
                    model.bodies[f.body].name.clone(),
                    f.placement.translation.vector,
                )
            })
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
    println!(
        "{:>3}  {:28} {:>8} {:>8} {:>8} {:>8}",
        "#", "joint", "lower", "upper", "effort", "vel"
    );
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

fn run_bench(
    which: &str,
    seconds: f64,
    reference: bool,
    python: Option<String>,
    json: bool,
) -> Result<()> {
    anyhow::ensure!(
        which == "dynamics",
        "unknown benchmark `{which}` (available: dynamics)"
    );
    let budget = Duration::from_secs_f64(seconds.max(0.05));
    let rows = bench::dynamics_benchmarks(budget);
    let reference = if reference {
        pinocchio_reference(python, seconds)
    } else {
        Err(anyhow::anyhow!("skipped"))
    };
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
            let version = reference
                .get("pinocchio_version")
                .and_then(|v| v.as_str())
                .unwrap_or("?");
            println!(
                "\nside by side with Pinocchio {version} (from Python, the paper's way of calling it):"
            );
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

/// Runs tests/reference/pinocchio_bench.py on the project's URDF.
fn pinocchio_reference(python: Option<String>, seconds: f64) -> Result<serde_json::Value> {
    let python = python
        .or_else(|| std::env::var("FAME_PYTHON").ok())
        .unwrap_or_else(|| "python3".into());
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let script = root.join("tests/reference/pinocchio_bench.py");
    anyhow::ensure!(
        script.is_file(),
        "{} not found (run from a checkout)",
        script.display()
    );
    let dir = std::env::temp_dir().join(format!("fame-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let urdf_path = dir.join("h12.urdf");
    std::fs::write(&urdf_path, urdf::H12_URDF)?;
    let output = std::process::Command::new(&python)
        .arg(&script)
        .arg(&urdf_path)
        .arg(seconds.to_string())
        .output()
        .with_context(|| format!("running {python}"))?;
    let _ = std::fs::remove_dir_all(&dir);
    anyhow::ensure!(
        output.status.success(),
        "pinocchio_bench.py failed (pip install -r tests/reference/requirements.txt): {}",
        String::from_utf8_lossy(&output.stderr)
            .lines()
            .last()
            .unwrap_or("")
    );
    Ok(serde_json::from_slice(&output.stdout)?)
}
