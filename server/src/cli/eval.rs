//! `fame eval`: the paper's evaluation protocol, its options, the run and its reports.

use std::path::PathBuf;

use anyhow::Result;

use super::{default_jobs, find_policies};

#[derive(clap::Args)]
pub struct EvalArgs {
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
    /// The joint model the simulator applies: `project`, `menagerie`, `unitree_mujoco`
    /// (assets/joint_models.toml), a .toml file of one set (what `fame identify` writes), or
    /// `random`: each trial its own, every parameter within ±50 % of `unitree_mujoco`.
    #[arg(long, default_value = "project")]
    joint_model: String,
    /// The joint model the dynamic estimator assumes (default: the simulator's; for `random`,
    /// `unitree_mujoco`).
    #[arg(long)]
    estimator_joint_model: Option<String>,
    /// `paper`: every trial draws the paper's domain randomization from its seed (not the pushes).
    #[arg(long, value_parser = ["paper"])]
    randomize: Option<String>,
    /// The physics engine: rapier, or mujoco (a build with the `mujoco` feature). Written into
    /// protocol.json and the report; a folder of the other engine is not resumed.
    #[arg(long, value_enum, default_value_t = fame::sim::Physics::Rapier)]
    physics: fame::sim::Physics,
    /// Run only the K-th of N disjoint, balanced slices of the trials (0 <= K < N), e.g. one task
    /// of a Slurm job array; `fame report` merges the slices' folders.
    #[arg(long)]
    shard: Option<fame::eval::runner::Shard>,
}

pub fn run(mut args: EvalArgs) -> Result<()> {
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
        joint_model,
        estimator_joint_model,
        randomize,
        physics,
        shard,
    } = args;
    physics.require()?;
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
        joint_model,
        estimator_joint_model,
        randomize,
        physics,
    };
    protocol.check_names().map_err(|e| anyhow::anyhow!(e))?;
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
