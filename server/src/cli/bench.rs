//! `fame bench`: the hot paths timed, each beside its independent reference where one exists.

use std::fmt::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;

use fame::bench;
use fame::model::{JointTables, urdf};

use super::{print_report, run_reference_script};

pub fn run(
    which: &str,
    seconds: f64,
    reference: bool,
    python: Option<String>,
    json: bool,
    physics: fame::sim::Physics,
) -> Result<()> {
    let budget = Duration::from_secs_f64(seconds.max(0.05));
    match which {
        "dynamics" => dynamics_bench(budget, seconds, reference, python, json),
        "sim" => sim_bench(budget, reference, python, json, physics),
        "control" => control_bench(budget, reference, python, json),
        "train" => train_bench(json, physics),
        "dds" => dds_bench(seconds, json),
        other => anyhow::bail!("unknown benchmark `{other}` (available: dynamics, sim, control, train, dds)"),
    }
}

/// The kinematics, dynamics, estimators and IK of one control tick, beside Pinocchio's.
fn dynamics_bench(budget: Duration, seconds: f64, reference: bool, python: Option<String>, json: bool) -> Result<()> {
    let rows = bench::dynamics_benchmarks(budget);
    let reference = if reference { pinocchio_reference(python, seconds) } else { Err(anyhow::anyhow!("skipped")) };
    let value = serde_json::json!({
        "rows": rows,
        "reference": reference.as_ref().ok(),
        "reference_error": reference.as_ref().err().map(|e| e.to_string()),
    });
    print_report(json, &value, |out| {
        out.push_str(&bench::table(&rows));
        match &reference {
            Ok(reference) => {
                let version = reference.get("pinocchio_version").and_then(|v| v.as_str()).unwrap_or("?");
                writeln!(out, "\nside by side with Pinocchio {version} (from Python, the paper's way of calling it):")?;
                for row in &rows {
                    if let Some(ns) = reference.get(&row.name).and_then(|v| v.as_f64()) {
                        writeln!(
                            out,
                            "  {:48} fame {:>8.3} µs  pinocchio {:>8.3} µs  ratio {:>6.1}x",
                            row.name,
                            row.median_ns / 1e3,
                            ns / 1e3,
                            ns / row.median_ns
                        )?;
                    }
                }
            }
            Err(e) => writeln!(out, "\n(reference not run: {e})")?,
        }
        Ok(())
    })
}

/// rapier (always), and with `physics` MuJoCo, the MuJoCo engine behind the seam beside it.
fn sim_bench(
    budget: Duration,
    reference: bool,
    python: Option<String>,
    json: bool,
    physics: fame::sim::Physics,
) -> Result<()> {
    physics.require()?;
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
    // The MuJoCo engine behind the seam (a build with the `mujoco` feature), and MuJoCo's own
    // `mujoco.rollout` on the same MJCF (the project's, with the PD as servo actuators): the
    // seam's cost is their ratio.
    let engines = (physics == fame::sim::Physics::Mujoco)
        .then(|| bench::engine_benchmarks(physics, budget).map_err(|e| anyhow::anyhow!(e)));
    let project_native = if reference && engines.is_some() {
        let mjcf = std::env::temp_dir().join(format!("fame-bench-h12-{}.xml", std::process::id()));
        let model = fame::model::urdf::h12();
        std::fs::write(
            &mjcf,
            fame::sim::mjcf::write(
                model,
                &Default::default(),
                &fame::sim::standing_base(model, &fame::model::JointTables::h12().default_pose(), 0.0),
            ),
        )?;
        let out = run_reference_script(
            python.clone(),
            "mujoco_reference.py",
            &[mjcf.display().to_string(), "native".into(), budget.as_secs_f64().to_string()],
        );
        let _ = std::fs::remove_file(&mjcf);
        Some(out)
    } else {
        None
    };
    let value = serde_json::json!({
        "fame": ours,
        "mujoco": mujoco.as_ref().ok(),
        "mujoco_native": native.as_ref().ok(),
        "mujoco_error": mujoco.as_ref().err().map(|e| e.to_string()),
        "mujoco_engine": engines.as_ref().and_then(|e| e.as_ref().ok()),
        "mujoco_native_project_mjcf": project_native.as_ref().and_then(|n| n.as_ref().ok()),
    });
    print_report(json, &value, |out| {
        writeln!(out, "H12, both feet on the ground, first second after release, dt 5 ms, PD every step:")?;
        writeln!(
            out,
            "  fame (rapier 0.36, f64): {:.1} µs/step, {:.1}x real time on one core",
            ours.physics_step_us, ours.real_time_factor
        )?;
        writeln!(out, "  snapshot restore: {:.1} µs", ours.snapshot_restore_us)?;
        let stood = |s: f64| if s >= 10.0 { "stands 10 s".to_string() } else { format!("falls at {s:.2} s") };
        writeln!(
            out,
            "  experiment, split at the waist (two multibodies + an impulse joint): {:.1} µs/step ({:.2}x faster); \
             com_balance unloaded: {} (one multibody: {})",
            ours.split_at_waist_step_us,
            ours.physics_step_us / ours.split_at_waist_step_us,
            stood(ours.com_balance_stands_split_s),
            stood(ours.com_balance_stands_s)
        )?;
        writeln!(
            out,
            "  {} instances on {} cores: {:.0} steps/s, {:.1}x real time",
            ours.threads, ours.threads, ours.steps_per_s_all_cores, ours.real_time_factor_all_cores
        )?;
        match &mujoco {
            Ok(m) => {
                let us = m["us_per_step"].as_f64().unwrap_or(f64::NAN);
                writeln!(
                    out,
                    "  MuJoCo {} (Unitree's MJCF, PD in Python): {:.1} µs/step, {:.1}x real time",
                    m["mujoco_version"].as_str().unwrap_or("?"),
                    us,
                    m["real_time_factor"].as_f64().unwrap_or(f64::NAN)
                )?;
                writeln!(out, "  ratio fame / MuJoCo step time: {:.2}", ours.physics_step_us / us)?;
            }
            Err(e) => writeln!(out, "  (MuJoCo not run: {e})")?,
        }
        if let Ok(n) = &native {
            let one = n["threads_1"]["us_per_step"].as_f64().unwrap_or(f64::NAN);
            let two = n["threads_2"]["steps_per_s"].as_f64().unwrap_or(f64::NAN);
            writeln!(
                out,
                "  MuJoCo {} native (PD as servo actuators, mujoco.rollout): {one:.1} µs/step on one thread; {two:.0} steps/s on 2 threads",
                n["mujoco_version"].as_str().unwrap_or("?")
            )?;
            writeln!(
                out,
                "  ratio fame / MuJoCo native: {:.2} (one core), {:.2} (2 cores, throughput)",
                ours.physics_step_us / one,
                two / ours.steps_per_s_all_cores
            )?;
        }
        match &engines {
            Some(Ok(e)) => {
                writeln!(
                    out,
                    "the project's H12 behind the engine seam (motors, sensors and contacts read every step):"
                )?;
                writeln!(out, "  rapier: {:.1} µs/step", ours.physics_step_us)?;
                writeln!(
                    out,
                    "  MuJoCo {}: {:.1} µs/step ({:.1}x rapier); {} instances on {} cores: {:.0} steps/s ({:.2}x one)",
                    fame::sim::MUJOCO_VERSION,
                    e.step_us,
                    ours.physics_step_us / e.step_us,
                    e.threads,
                    e.threads,
                    e.steps_per_s_all_cores,
                    e.scaling
                )?;
                match &project_native {
                    Some(Ok(n)) => {
                        let one = n["threads_1"]["us_per_step"].as_f64().unwrap_or(f64::NAN);
                        writeln!(
                            out,
                            "  MuJoCo {} native on the same MJCF (PD as servo actuators, mujoco.rollout): {one:.1} µs/step; the seam at {:.2}x native",
                            n["mujoco_version"].as_str().unwrap_or("?"),
                            e.step_us / one
                        )?;
                    }
                    Some(Err(err)) => {
                        writeln!(out, "  (MuJoCo's native rollout on the project's MJCF not run: {err})")?
                    }
                    None => {}
                }
            }
            Some(Err(e)) => writeln!(out, "(the MuJoCo engine did not open: {e})")?,
            None => {
                writeln!(out, "(the MuJoCo engine beside it: --physics mujoco, a build with the `mujoco` feature)")?
            }
        }
        Ok(())
    })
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
    let value = serde_json::json!({"rows": rows, "onnxruntime": ort.as_ref().ok().map(|(v, _, _)| v)});
    print_report(json, &value, |out| {
        out.push_str(&bench::table(&rows));
        match &ort {
            Ok((v, encoder, actor)) => {
                writeln!(
                    out,
                    "\nside by side with onnxruntime {} (one thread, called from Python):",
                    v["onnxruntime_version"].as_str().unwrap_or("?")
                )?;
                for (row, file) in rows.iter().take(2).zip([encoder, actor]) {
                    let us = v[&file].as_f64().unwrap_or(f64::NAN);
                    writeln!(
                        out,
                        "  {:32} tract {:>7.2} µs  onnxruntime {:>7.2} µs  ratio {:.2}",
                        row.name,
                        row.median_ns / 1e3,
                        us,
                        row.median_ns / 1e3 / us
                    )?;
                }
            }
            Err(e) => writeln!(out, "\n(onnxruntime not run: {e})")?,
        }
        Ok(())
    })
}

/// Three iterations of the default training configuration; prints env-steps/s and where the time
/// goes, first with the C library's default allocation thresholds, then with training's
/// (`train::alloc`), side by side.
fn train_bench(json: bool, physics: fame::sim::Physics) -> Result<()> {
    use fame::train::run::{IterationMetrics, TrainConfig, train};
    physics.require()?;
    let mut config = TrainConfig { iterations: 3, checkpoint_every: 1000, ..Default::default() };
    config.env.physics = physics;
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
    let value = serde_json::json!({"env_steps_per_s": steps_per_s, "rollout_s": rollout, "update_s": update,
        "default_allocation": {"env_steps_per_s": default_steps_per_s, "rollout_s": default_rollout,
            "update_s": default_update},
        "heap_settings_taken": heap_settings_taken,
        "samples_per_iteration": config.num_envs * config.steps_per_env,
        "update_gflop": update_gflop, "update_gflops": update_gflop / update,
        "mlp_pass_s": {"candle": candle_layers_s, "fused_elu": fused_elu_s, "fused_dense": fused_dense_s},
        "gemm": gemm});
    print_report(json, &value, |out| {
        writeln!(
            out,
            "training on {}, {} envs x {} steps per iteration: {steps_per_s:.0} env-steps/s (rollout {rollout:.2} s, PPO update {update:.2} s per iteration)",
            config.env.physics.name(),
            config.num_envs,
            config.steps_per_env
        )?;
        writeln!(
            out,
            "  with the C library's default allocation thresholds, same run: {default_steps_per_s:.0} env-steps/s (rollout {default_rollout:.2} s, PPO update {default_update:.2} s); update {:.2}x faster with training's{}",
            default_update / update,
            if heap_settings_taken { "" } else { " (not taken by this C library)" }
        )?;
        for g in &gemm {
            writeln!(
                out,
                "  candle f32 matmul {}: {:.1} GFLOP/s on one thread, {:.1} GFLOP/s for two side by side",
                g.shape, g.one_thread_gflops, g.two_threads_gflops
            )?;
        }
        writeln!(
            out,
            "  an MLP of the head's widths, forward + backward over 384 rows: {:.2} ms from candle's nodes, {:.2} ms with the fused ELU ({:.2}x), {:.2} ms with the fused dense layer ({:.2}x; training's)",
            candle_layers_s * 1e3,
            fused_elu_s * 1e3,
            candle_layers_s / fused_elu_s,
            fused_dense_s * 1e3,
            candle_layers_s / fused_dense_s
        )?;
        writeln!(
            out,
            "  PPO update: {update_gflop:.1} GFLOP of layer products per iteration ({} epochs), {:.1} GFLOP/s = {:.0} % of the best two-thread matmul rate above",
            config.ppo.epochs,
            update_gflop / update,
            100.0 * update_gflop / update / peak
        )?;
        Ok(())
    })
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
        joint_model: fame::model::JointModel::project(),
        physics: fame::sim::Physics::Rapier,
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
    let value = serde_json::json!({ "virtual": report, "supervisor": status, "control_ticks": ticks, "control_tick_p50_us": tick_p50 });
    print_report(json, &value, |out| {
        writeln!(
            out,
            "rt/lowstate -> rt/lowcmd answering it, through fame virtual-h12 and the DDS client on lo ({} pairs over {duration_s:.1} s):\n  p50 {:.2} ms   p99 {:.2} ms\n  states published {}, commands applied {}, bad CRC {}; supervisor {} after {ticks} control ticks (p50 {tick_p50:.0} µs); robot {}\n",
            report.latency_samples,
            report.latency_p50_ms,
            report.latency_p99_ms,
            report.states_published,
            report.commands_applied,
            report.commands_bad_crc,
            status.state,
            if report.fallen { "fell" } else { "standing" },
        )
    })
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
