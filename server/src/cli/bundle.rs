//! `fame bundle`: check a policy bundle, print a manifest template, or write a random-weight fixture.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;

use super::parse_variant;

#[derive(Subcommand)]
pub enum BundleAction {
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

pub fn run(action: BundleAction) -> Result<()> {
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
