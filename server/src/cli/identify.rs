//! `fame identify`: run the arm excitation on the simulated robot in a gantry (or a real H1_2
//! over DDS), fit each arm joint's armature, damping and friction, and write the set.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use fame::identify::{self, ExcitationConfig, FitConfig, RecordOptions};
use fame::model::tables::GainSet;
use fame::model::{JointModel, JointTables};

#[derive(Args)]
pub struct IdentifyArgs {
    /// The robot: the simulator with its pelvis fixed in the air, or over DDS a real H1_2 in its
    /// gantry (or `fame virtual-h12 --gantry fixed`).
    #[command(flatten)]
    robot: super::RobotArgs,
    /// With `--robot sim`: the joint model the simulated robot has (what the fit should find).
    #[arg(long, default_value = "unitree_mujoco", value_parser = super::serve::parse_joint_model)]
    joint_model: JointModel,
    /// With `--robot sim`: `h12` (the sensor noise of a real H1_2) or `none`.
    #[arg(long, default_value = "h12", value_parser = ["h12", "none"])]
    noise: String,
    /// The excitation's length, s (fades included).
    #[arg(long, default_value_t = 40.0)]
    duration: f64,
    /// Peak joint speed of the excitation, rad/s.
    #[arg(long, default_value_t = 1.5)]
    max_speed: f64,
    /// The seed of the excitation's phases and of the simulator's noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The set the joints that are not identified (legs, waist) keep.
    #[arg(long, default_value = "unitree_mujoco", value_parser = super::serve::parse_joint_model)]
    prior: JointModel,
    /// Where to write the identified set (a joint-model .toml, for `--joint-model FILE`).
    #[arg(long, default_value = "identified.toml")]
    out: PathBuf,
    /// Keep the recorded samples (JSON lines) here.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Fit a recording made before instead of running the excitation.
    #[arg(long, conflicts_with = "record")]
    from_recording: Option<PathBuf>,
    /// The fit's zero-phase low-pass cut-off, Hz (above the excitation's 2.2 Hz).
    #[arg(long, default_value_t = FitConfig::default().cutoff_hz)]
    cutoff: f64,
    /// Print the fit as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: IdentifyArgs) -> Result<()> {
    let defaults = ExcitationConfig::default();
    anyhow::ensure!(
        args.duration.is_finite() && args.duration >= 2.0 * defaults.fade_s + 10.0,
        "--duration takes at least {} s (the fades and 10 s of excitation)",
        2.0 * defaults.fade_s + 10.0
    );
    anyhow::ensure!(
        args.max_speed.is_finite() && args.max_speed > 0.0 && args.max_speed <= 3.0,
        "--max-speed takes a speed in (0, 3] rad/s"
    );
    anyhow::ensure!(args.cutoff.is_finite() && args.cutoff > 0.0, "--cutoff takes a frequency > 0 Hz");
    let model = fame::model::urdf::h12();
    let tables = JointTables::h12();
    let excitation_config = ExcitationConfig {
        duration_s: args.duration,
        max_speed_radps: args.max_speed,
        seed: args.seed,
        ..Default::default()
    };
    let excitation = identify::Excitation::arms(model, tables, &excitation_config);
    let (samples, peaks) = match &args.from_recording {
        Some(path) => (identify::recording::load(path, model.nq())?, None),
        None => {
            let mut options = RecordOptions::new(tables.gains(GainSet::RealRobot), 2.0 * args.max_speed);
            let mut robot: Box<dyn fame::robot::Robot> = match args.robot.dds() {
                Some(config) => {
                    options.real_time = true;
                    Box::new(fame::unitree::DdsRobot::connect(&config)?)
                }
                None => {
                    let noise = match args.noise.as_str() {
                        "h12" => fame::sim::SensorNoise::h12(),
                        _ => fame::sim::SensorNoise::none(),
                    };
                    let config = fame::sim::SimConfig {
                        fixed_base: true,
                        initial_base: Some(fame::sim::hanging_base(model, &tables.default_pose())),
                        joint_model: args.joint_model.clone(),
                        seed: args.seed,
                        ..Default::default()
                    };
                    args.robot.physics.open(noise.apply(config))? as Box<dyn fame::robot::Robot>
                }
            };
            eprintln!(
                "identify: {} s of excitation on the {} ({} arm joints, peak speed {:.2} rad/s)",
                excitation.duration_s,
                robot.kind(),
                excitation.joints.len(),
                excitation.peaks().0
            );
            let recording = identify::record(robot.as_mut(), &excitation, &options)?;
            if let Some(path) = &args.record {
                identify::recording::save(path, &recording.samples)?;
                eprintln!("identify: {} samples written to {}", recording.samples.len(), path.display());
            }
            if let Some(reason) = &recording.stopped {
                anyhow::bail!("identification stopped, the motors damped: {reason}");
            }
            let peaks = (recording.peak_torque_fraction, recording.peak_speed_radps);
            (recording.samples, Some(peaks))
        }
    };
    let fit = identify::fit(&samples, model, tables, &FitConfig { cutoff_hz: args.cutoff, ..Default::default() })?;
    // The set's key in the file (its name, once read back, is the file's path).
    let set_key = args.out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "identified".into());
    let identified = fit.joint_model(&args.prior, &args.out.display().to_string());
    let source = match &args.from_recording {
        Some(path) => format!("the recording {}", path.display()),
        None if args.robot.dds().is_none() => format!("the simulator with `{}`", args.joint_model.name),
        None => "the robot over DDS".to_string(),
    };
    let description = format!(
        "fame identify from {source}: the arm joints fitted ({} samples at {:.1} ms, torque lag {} samples), the rest from `{}`",
        fit.samples,
        1e3 * fit.sample_interval_s,
        fit.lag_samples,
        args.prior.name
    );
    std::fs::write(&args.out, identified.to_toml(&set_key, &description))
        .with_context(|| format!("writing {}", args.out.display()))?;
    // A fit of the simulator's own run is printed against the joint model it simulated.
    let truth_known = args.robot.dds().is_none() && args.from_recording.is_none();
    if args.json {
        let truth =
            truth_known.then(|| fit.joints.iter().map(|j| args.joint_model.joints[j.motor]).collect::<Vec<_>>());
        let report = serde_json::json!({ "fit": fit, "truth": truth, "peaks": peaks, "out": args.out });
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_fit(&fit, truth_known.then_some(&args.joint_model));
        if let Some((torque, speed)) = peaks {
            println!("peaks: {:.0} % of a motor's effort limit, {speed:.2} rad/s", 100.0 * torque);
        }
        println!("wrote {} (use it with --joint-model {})", args.out.display(), args.out.display());
    }
    Ok(())
}

fn print_fit(fit: &identify::Identification, truth: Option<&JointModel>) {
    println!(
        "{:<28} {:>10} {:>10} {:>10}   {:>8} {:>8}",
        "joint", "armature", "damping", "friction", "rms N m", "before"
    );
    println!("{:<28} {:>10} {:>10} {:>10}", "", "kg m^2", "N m s/rad", "N m");
    for j in &fit.joints {
        println!(
            "{:<28} {:>10.4} {:>10.3} {:>10.3}   {:>8.3} {:>8.3}{}",
            j.name,
            j.armature_kgm2,
            j.damping_nms,
            j.friction_nm,
            j.rms_after_nm,
            j.rms_before_nm,
            if j.held_at_zero.is_empty() {
                String::new()
            } else {
                format!("  (held at 0: {})", j.held_at_zero.join(", "))
            }
        );
        if let Some(truth) = truth {
            let t = truth.joints[j.motor];
            println!(
                "{:<28} {:>10.4} {:>10.3} {:>10.3}   (the simulated robot's)",
                "", t.armature_kgm2, t.damping_nms, t.friction_nm
            );
        }
    }
    println!("torque lag: {} samples of {:.1} ms", fit.lag_samples, 1e3 * fit.sample_interval_s);
}
