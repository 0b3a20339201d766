//! `fame probe`: the probes beyond the paper (force envelope, feasibility, stance, sweeps, step loads).

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

use super::default_jobs;

#[derive(Subcommand)]
pub enum ProbeKind {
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
        /// The joint model the simulated robot has (and the estimator assumes): `project`,
        /// `menagerie`, `unitree_mujoco`, a .toml file, or `random` (see `fame eval`).
        #[arg(long, default_value = "project")]
        joint_model: String,
        /// The physics engine: rapier, or mujoco (a build with the `mujoco` feature).
        #[arg(long, value_enum, default_value_t = fame::sim::Physics::Rapier)]
        physics: fame::sim::Physics,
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
        /// The joint model the simulated robot has (and the estimator assumes): `project`,
        /// `menagerie`, `unitree_mujoco`, a .toml file, or `random` (see `fame eval`).
        #[arg(long, default_value = "project")]
        joint_model: String,
        /// The physics engine: rapier, or mujoco (a build with the `mujoco` feature).
        #[arg(long, value_enum, default_value_t = fame::sim::Physics::Rapier)]
        physics: fame::sim::Physics,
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
    /// The UI's 5 kg demo as an operator runs it: standing at the nominal pose, the pose chosen at
    /// 1 s (the arms swing to it), the load arriving some seconds later; C1 with both hands loaded,
    /// C5 with either; per controller, load delay and joint-model draw, whether it stood.
    Demo {
        /// Controllers, comma-separated (built-in ones or bundle folders of --policies).
        #[arg(long, value_delimiter = ',', default_values_t = ["fame".to_string(), "force_balance".into()])]
        controllers: Vec<String>,
        /// Seconds from choosing the pose to the load, comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = [0.0, 1.5, 3.0])]
        delays: Vec<f64>,
        /// Trials per case (at least one per delay; trial k takes the k-th delay in turn and the
        /// k-th draw of `--joint-model random` or `--randomize`).
        #[arg(long, default_value_t = 1)]
        draws: usize,
        #[arg(long, default_value_t = 30.0)]
        horizon: f64,
        /// `paper`: the paper's domain randomization per draw.
        #[arg(long, value_parser = ["paper"])]
        randomize: Option<String>,
        /// The joint model the simulated robot has (and the estimator assumes): `project`,
        /// `menagerie`, `unitree_mujoco`, a .toml file, or `random` (see `fame eval`).
        #[arg(long, default_value = "project")]
        joint_model: String,
        /// The physics engine: rapier, or mujoco (a build with the `mujoco` feature).
        #[arg(long, value_enum, default_value_t = fame::sim::Physics::Rapier)]
        physics: fame::sim::Physics,
        /// The joint model the dynamic estimator assumes (default: the robot's; for `random`,
        /// `unitree_mujoco`).
        #[arg(long)]
        estimator_joint_model: Option<String>,
        #[arg(long, default_value = "policies")]
        policies: PathBuf,
        /// Also write the trials as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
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
        /// The joint model the simulated robot has (and the estimator assumes): `project`,
        /// `menagerie`, `unitree_mujoco`, a .toml file, or `random` (see `fame eval`).
        #[arg(long, default_value = "project")]
        joint_model: String,
        /// The physics engine: rapier, or mujoco (a build with the `mujoco` feature).
        #[arg(long, value_enum, default_value_t = fame::sim::Physics::Rapier)]
        physics: fame::sim::Physics,
        #[arg(long, default_value = "policies")]
        policies: PathBuf,
    },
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

/// Bundle folders by name, as `ControlLoop::with_bundles` takes them.
type BundleDirs = Vec<(String, PathBuf)>;

/// [`bundle_dirs`] of several controllers: their names, and every bundle folder they need.
fn bundles_of(controllers: &[String], policies: &std::path::Path) -> Result<(Vec<String>, BundleDirs)> {
    let (mut names, mut bundles) = (Vec::new(), Vec::new());
    for c in controllers {
        let (name, dirs) = bundle_dirs(c, policies)?;
        names.push(name);
        bundles.extend(dirs);
    }
    Ok((names, bundles))
}

pub fn run(probe: ProbeKind) -> Result<()> {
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
            joint_model,
            physics,
            policies,
        } => {
            let hands = parse_hands(&hands)?;
            let (controller, bundles) = bundle_dirs(&controller, &policies)?;
            physics.require()?;
            let protocol = Protocol { horizon_s: horizon, joint_model, physics, ..Default::default() };
            protocol.check_names().map_err(|e| anyhow::anyhow!(e))?;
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
        ProbeKind::Stance { controllers, config, load, horizon, joint_model, physics, policies, out } => {
            let (controllers, bundles) = bundles_of(&controllers, &policies)?;
            physics.require()?;
            let protocol = Protocol { horizon_s: horizon, joint_model, physics, ..Default::default() };
            protocol.check_names().map_err(|e| anyhow::anyhow!(e))?;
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
        ProbeKind::Demo {
            controllers,
            delays,
            draws,
            horizon,
            randomize,
            joint_model,
            physics,
            estimator_joint_model,
            policies,
            out,
        } => {
            anyhow::ensure!(
                !delays.is_empty() && delays.iter().all(|d| d.is_finite() && *d >= 0.0),
                "--delays takes times >= 0 s"
            );
            let (names, bundles) = bundles_of(&controllers, &policies)?;
            let protocol = Protocol {
                horizon_s: horizon,
                joint_model,
                estimator_joint_model,
                randomize,
                physics,
                ..Default::default()
            };
            protocol.check_names().map_err(|e| anyhow::anyhow!(e))?;
            let mut rig = probes::ProbeRig::new(&bundles).map_err(|e| anyhow::anyhow!(e))?;
            println!(
                "The 5 kg demo: nominal pose, the pose chosen at {} s, the load {delays:?} s later, {horizon} s, joint model {} \
                 (the estimator assumes {}){}\n",
                probes::DEMO_POSE_CHOSEN_AT_S,
                protocol.joint_model,
                protocol.assumed_joint_model(),
                if protocol.randomize.is_some() { ", the paper's randomization" } else { "" }
            );
            println!("| controller | case | stood | falls (delay s, draw: time s) |\n|---|---|---|---|");
            let mut trials = Vec::new();
            for c in &names {
                for (label, config, forces) in probes::demo_cases() {
                    let mut stood = 0;
                    let mut falls = Vec::new();
                    let total = draws.max(delays.len());
                    for draw in 0..total {
                        let delay = delays[draw % delays.len()];
                        let t = rig.demo(c, config, forces, delay, draw, &protocol).map_err(|e| anyhow::anyhow!(e))?;
                        if t.success {
                            stood += 1;
                        } else {
                            let when = match t.time_of_fall_s {
                                Some(s) => format!("{s:.1}"),
                                None => "fell back".into(),
                            };
                            falls.push(format!("{delay}, {draw}: {when}"));
                        }
                        trials.push(t);
                    }
                    println!("| {c} | {label} | {stood} of {total} | {} |", falls.join("; "));
                }
            }
            if let Some(out) = out {
                std::fs::create_dir_all(&out)?;
                std::fs::write(out.join("demo.json"), serde_json::to_string_pretty(&trials)?)?;
                println!("\nwrote {}", out.join("demo.json").display());
            }
        }
        ProbeKind::StepLoad {
            controller,
            config,
            hands,
            max_mass,
            tolerance,
            horizon,
            joint_model,
            physics,
            policies,
        } => {
            let hands = parse_hands(&hands)?;
            let (controller, bundles) = bundle_dirs(&controller, &policies)?;
            physics.require()?;
            let protocol = Protocol { horizon_s: horizon, joint_model, physics, ..Default::default() };
            protocol.check_names().map_err(|e| anyhow::anyhow!(e))?;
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
