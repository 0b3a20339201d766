//! `fame bench`: timings of the hot paths, printed as a table (or JSON).
//!
//! A small harness rather than criterion because the benchmarks ship in the binary: users run
//! them on the robot's own computer, and each can run its independent reference (Pinocchio,
//! MuJoCo, onnxruntime) side by side in the same invocation and print the ratio. Method: size
//! a batch to take about a millisecond, time many batches, report the median (robust on a
//! noisy machine) with the 10th and 90th percentiles.

use std::hint::black_box;
use std::time::{Duration, Instant};

use nalgebra::{DMatrix, Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::dynamics::{self, Data, KinematicChain};
use crate::estimator::{BimanualEstimator, DynamicEstimator};
use crate::ik::{self, HandTarget, IkConfig};
use crate::model::{JointTables, urdf};

/// One benchmark's timing: the median and spread of a call's time over many batches.
#[derive(Clone, Debug, Serialize)]
pub struct Measurement {
    /// What was timed.
    pub name: String,
    /// Median time of one call, ns.
    pub median_ns: f64,
    /// 10th percentile of one call's time, ns.
    pub p10_ns: f64,
    /// 90th percentile of one call's time, ns.
    pub p90_ns: f64,
    /// Calls made in all, calibration excluded.
    pub iterations: u64,
}

/// Times `f`, spending about `budget` in total.
pub fn measure(name: &str, budget: Duration, mut f: impl FnMut()) -> Measurement {
    // Calibrate: double the batch until one takes >= 1 ms.
    let mut batch: u64 = 1;
    loop {
        let start = Instant::now();
        for _ in 0..batch {
            f();
        }
        if start.elapsed() >= Duration::from_millis(1) || batch >= 1 << 30 {
            break;
        }
        batch *= 2;
    }
    let mut samples = Vec::new();
    let deadline = Instant::now() + budget;
    while samples.len() < 20 || (Instant::now() < deadline && samples.len() < 10_000) {
        let start = Instant::now();
        for _ in 0..batch {
            f();
        }
        samples.push(start.elapsed().as_nanos() as f64 / batch as f64);
    }
    samples.sort_by(f64::total_cmp);
    let at = |p: f64| samples[((samples.len() - 1) as f64 * p).round() as usize];
    Measurement {
        name: name.to_string(),
        median_ns: at(0.5),
        p10_ns: at(0.1),
        p90_ns: at(0.9),
        iterations: batch * samples.len() as u64,
    }
}

/// Renders measurements as an aligned table, in microseconds.
pub fn table(rows: &[Measurement]) -> String {
    let width = rows.iter().map(|r| r.name.len()).max().unwrap_or(0);
    let mut out = format!("{:width$}  {:>10}  {:>10}  {:>10}\n", "benchmark", "median µs", "p10 µs", "p90 µs");
    for r in rows {
        out += &format!(
            "{:width$}  {:>10.3}  {:>10.3}  {:>10.3}\n",
            r.name,
            r.median_ns / 1e3,
            r.p10_ns / 1e3,
            r.p90_ns / 1e3
        );
    }
    out
}

/// The dynamics and estimator benchmarks of one control tick, at configuration C1.
pub fn dynamics_benchmarks(budget: Duration) -> Vec<Measurement> {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let q = tables.pose_with_upper_body(&tables.preset("C1").expect("C1 preset").q_ub);
    let base =
        Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::from_euler_angles(0.02, 0.05, 0.3));
    let gravity = Vector3::new(0.0, 0.0, -9.81);
    let torso_from_world = UnitQuaternion::from_euler_angles(0.02, 0.05, 0.0).inverse();
    let g_torso = torso_from_world * gravity;
    let mut out = Vec::new();

    let chains = [
        KinematicChain::new(model, &tables.frames.torso, &tables.frames.left_hand).expect("left arm chain"),
        KinematicChain::new(model, &tables.frames.torso, &tables.frames.right_hand).expect("right arm chain"),
    ];
    let mut chain_data = [chains[0].data(), chains[1].data()];
    let mut q_arm = vec![0.0; chains[0].len()];
    out.push(measure("arms: FK + hand Jacobians + gravity torques (both)", budget, || {
        for (chain, data) in chains.iter().zip(chain_data.iter_mut()) {
            chain.gather(black_box(&q), &mut q_arm);
            chain.forward(data, &q_arm);
            chain.gravity_torques(data, black_box(&g_torso));
        }
        black_box(&chain_data);
    }));

    let mut estimator = BimanualEstimator::h12();
    let tau: Vec<f64> = (0..model.nq()).map(|i| 0.5 * (i as f64).sin()).collect();
    out.push(measure("estimator quasi_static: both hands", budget, || {
        black_box(estimator.estimate(black_box(&q), black_box(&tau), black_box(&g_torso)));
    }));
    // The dynamic estimator's sample: arm inverse dynamics on the moving torso + the same
    // pseudo-inverse. Rates and IMU readings alternate between two states so that the finite
    // differences are never zero.
    let mut dynamic = DynamicEstimator::h12();
    let dq: [Vec<f64>; 2] = [0.0, 1.0].map(|k| (0..model.nq()).map(|i| 0.3 * (i as f64 * 0.7 + k).cos()).collect());
    let imu = [0.0, 1.0].map(|k| crate::sim::ImuReading {
        orientation: UnitQuaternion::from_euler_angles(0.02, 0.05, 0.0),
        gyroscope_radps: Vector3::new(0.1, -0.2 + 0.01 * k, 0.05),
        accelerometer_mps2: Vector3::new(0.4, -0.3, 9.7 + 0.1 * k),
    });
    let mut flip = 0;
    out.push(measure("estimator dynamic: both hands", budget, || {
        flip ^= 1;
        black_box(dynamic.sample(black_box(&q), &dq[flip], black_box(&tau), &imu[flip], 0.005));
    }));

    let mut data = Data::new(model);
    let mut jac = DMatrix::zeros(3, model.nv());
    let frames = [
        model.frame_index(&tables.frames.left_hand).expect("left hand frame"),
        model.frame_index(&tables.frames.right_hand).expect("right hand frame"),
        model.frame_index(&tables.frames.torso).expect("torso frame"),
    ];
    out.push(measure("whole tree: FK + 3 frame Jacobians + gravity", budget, || {
        dynamics::gravity_torques(model, &mut data, black_box(&base), black_box(&q), &gravity);
        for &f in &frames {
            dynamics::frame_jacobian(model, &data, f, &mut jac, None);
        }
        black_box(&jac);
    }));

    let v: Vec<f64> = (0..model.nv()).map(|i| 0.3 * (i as f64 * 0.7).cos()).collect();
    let a: Vec<f64> = (0..model.nv()).map(|i| 0.5 * (i as f64 * 1.3).sin()).collect();
    out.push(measure("whole tree: RNEA", budget, || {
        black_box(dynamics::rnea(model, &mut data, black_box(&base), black_box(&q), &v, &a, &gravity));
    }));

    out.push(measure("whole tree: mass matrix (CRBA)", budget, || {
        black_box(dynamics::mass_matrix(model, &mut data, black_box(&base), black_box(&q)));
    }));

    let (chain, ik_data) = (&chains[0], &mut chain_data[0]);
    let mut q_start = vec![0.0; chain.len()];
    chain.gather(&q, &mut q_start);
    chain.forward(ik_data, &q_start);
    // A drag step: the hand target 2 cm away from where the hand is.
    let target = HandTarget {
        position_m: ik_data.root_from_tip.translation.vector + Vector3::new(0.02, -0.01, 0.01),
        orientation: None,
    };
    out.push(measure("hand IK: 2 cm drag step", budget, || {
        black_box(ik::solve(chain, ik_data, black_box(&q_start), &target, &IkConfig::default()));
    }));
    out
}

/// Simulator throughput, measured on the first second after releasing the H12 in the default
/// pose at the training gains (both feet on the ground), replayed from a snapshot.
#[derive(Clone, Debug, Serialize)]
pub struct SimThroughput {
    /// Time of one physics step on one core, µs.
    pub physics_step_us: f64,
    /// Simulated time per wall-clock time on one core (physics step over step time).
    pub real_time_factor: f64,
    /// Median time to restore a snapshot, µs.
    pub snapshot_restore_us: f64,
    /// Threads of the all-cores run: one simulator each, as many as the machine's cores.
    pub threads: usize,
    /// Physics steps per second of all threads together.
    pub steps_per_s_all_cores: f64,
    /// Simulated time per wall-clock time of all threads together.
    pub real_time_factor_all_cores: f64,
    /// The experiment of `SimConfig::split_at_waist` beside the shipped structure: its step time,
    /// and how long `com_balance` keeps each standing unloaded (10 s: it stood).
    pub split_at_waist_step_us: f64,
    /// How long `com_balance` keeps the robot standing, shipped structure, s (at most 10).
    pub com_balance_stands_s: f64,
    /// How long `com_balance` keeps the robot standing split at the waist, s (at most 10).
    pub com_balance_stands_split_s: f64,
}

/// How long `com_balance` keeps the simulated robot standing unloaded, up to `horizon_s`.
fn com_balance_standing_s(config: crate::sim::SimConfig, horizon_s: f64) -> f64 {
    use crate::control::{ControlLoop, Targets};
    let tables = JointTables::h12();
    let mut sim = crate::sim::Simulator::h12(config).expect("H12 simulator");
    let mut control = ControlLoop::new(urdf::h12(), tables, vec![]);
    let targets = Targets::nominal(tables);
    while sim.time_s() < horizon_s {
        crate::closed_loop::control_period(&mut sim, &mut control, &targets);
        if sim.fall_status().fallen {
            break;
        }
    }
    sim.time_s()
}

/// Measures the rapier simulator's throughput ([`SimThroughput`]), spending about `budget` on each
/// of its step timings.
pub fn sim_benchmarks(budget: Duration) -> SimThroughput {
    use crate::sim::{SimConfig, Simulator};
    let replay = |sim: &mut Simulator, start: &crate::sim::Snapshot, deadline: Instant| {
        let mut steps = 0u64;
        while Instant::now() < deadline {
            sim.restore(start);
            for _ in 0..200 {
                sim.step();
            }
            steps += 200;
        }
        steps
    };
    // The step and the all-cores throughput as every engine's are measured (through the seam).
    let engine = engine_benchmarks(crate::sim::Physics::Rapier, budget).expect("rapier opens");
    let mut sim = Simulator::h12(SimConfig::default()).expect("H12 simulator");
    let start = sim.snapshot();
    let restore = measure("snapshot restore", budget.min(Duration::from_millis(300)), || sim.restore(&start));
    let (step_s, threads, rate) = (engine.step_us * 1e-6, engine.threads, engine.steps_per_s_all_cores);
    let dt = crate::sim::PHYSICS_DT_S;
    let split = SimConfig { split_at_waist: true, constraint_passes: 4, ..SimConfig::default() };
    let mut split_sim = Simulator::h12(split.clone()).expect("H12 simulator");
    let split_start = split_sim.snapshot();
    let t0 = Instant::now();
    let split_steps = replay(&mut split_sim, &split_start, t0 + budget);
    let split_step_s = t0.elapsed().as_secs_f64() / split_steps as f64;
    SimThroughput {
        split_at_waist_step_us: split_step_s * 1e6,
        com_balance_stands_s: com_balance_standing_s(SimConfig::default(), 10.0),
        com_balance_stands_split_s: com_balance_standing_s(split, 10.0),
        physics_step_us: step_s * 1e6,
        real_time_factor: dt / step_s,
        snapshot_restore_us: restore.median_ns / 1e3,
        threads,
        steps_per_s_all_cores: rate,
        real_time_factor_all_cores: rate * dt,
    }
}

/// A physics engine's step behind the seam (the project's motors, sensors and contact reading
/// included), replaying the first second after release from a snapshot as `sim_benchmarks` does.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EngineThroughput {
    /// The engine measured.
    pub physics: crate::sim::Physics,
    /// Time of one physics step on one core, µs.
    pub step_us: f64,
    /// Every core one instance of its own.
    pub threads: usize,
    /// Physics steps per second of all threads together.
    pub steps_per_s_all_cores: f64,
    /// All cores' throughput over one core's.
    pub scaling: f64,
}

/// Measures `physics`'s throughput behind the engine seam ([`EngineThroughput`]), spending about
/// `budget` on each timing; the error says why the engine did not open.
pub fn engine_benchmarks(physics: crate::sim::Physics, budget: Duration) -> Result<EngineThroughput, String> {
    use crate::sim::{PhysicsEngine, SimConfig};
    let replay = |sim: &mut dyn PhysicsEngine, deadline: Instant| {
        let start = sim.snapshot_state();
        let mut steps = 0u64;
        while Instant::now() < deadline {
            sim.restore_state(&start).expect("the engine's own snapshot");
            for _ in 0..200 {
                sim.step();
            }
            steps += 200;
        }
        steps
    };
    let mut sim = physics.open(SimConfig::default()).map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    let steps = replay(sim.as_mut(), t0 + budget);
    let step_s = t0.elapsed().as_secs_f64() / steps as f64;
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let t0 = Instant::now();
    let deadline = t0 + budget;
    let total: u64 = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(move || {
                    let mut sim = physics.open(SimConfig::default()).expect("opened once already");
                    replay(sim.as_mut(), deadline)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("bench thread")).sum()
    });
    let rate = total as f64 / t0.elapsed().as_secs_f64();
    Ok(EngineThroughput {
        physics,
        step_us: step_s * 1e6,
        threads,
        steps_per_s_all_cores: rate,
        scaling: rate * step_s,
    })
}

/// One control tick of a FAME bundle (estimator, observation history, encoder, actor) and its
/// networks alone, on a fixture bundle of the paper's sizes written to `dir`.
pub fn control_benchmarks(budget: Duration, dir: &std::path::Path) -> Vec<Measurement> {
    use crate::control::{ControlLoop, PolicyController, Targets};
    use crate::policy::onnx_writer::HistoryOrder;
    use crate::policy::{Manifest, PaperNetworks, PolicyBundle, Variant, write_bundle};
    use rand::SeedableRng;
    let tables = JointTables::h12();
    let manifest = Manifest::paper(Variant::Fame, "bench", HistoryOrder::NewestFirst);
    let nets = PaperNetworks::random(&manifest, &mut rand::rngs::StdRng::seed_from_u64(1));
    write_bundle(dir, &manifest, &nets.graphs(&manifest)).expect("bench bundle written");
    let bundle = PolicyBundle::load(dir).expect("bench bundle loads");
    let mut encoder = bundle.encoder.clone().expect("FAME has an encoder");
    let mut actor = match &bundle.actor {
        crate::policy::Actor::OneGraph { net, .. } => (**net).clone(),
        crate::policy::Actor::TwoGraphs { .. } => unreachable!("paper bundles are one graph"),
    };
    let mut out = Vec::new();
    let x_enc = vec![0.1f32; 21];
    out.push(measure("encoder mu (21 -> 8), tract", budget, || {
        black_box(encoder.run(black_box(&x_enc)).expect("encoder runs"));
    }));
    let x_actor = vec![0.1f32; manifest.actor_input_size()];
    out.push(measure("actor (252 -> 12 + 35), tract", budget, || {
        black_box(actor.run(black_box(&x_actor)).expect("actor runs"));
    }));
    let model = urdf::h12();
    let mut control = ControlLoop::new(model, tables, vec![Box::new(PolicyController::new("fame", bundle, tables))]);
    control.switch_to("fame").expect("fame controller");
    let q = tables.pose_with_upper_body(&tables.preset("C1").expect("C1").q_ub);
    let n = q.len();
    let mut state = crate::robot::RobotState::at_rest(q);
    state.tau_measured_nm = (0..n).map(|i| 0.3 * (i as f64).sin()).collect();
    state.imu = crate::sim::ImuReading {
        orientation: UnitQuaternion::from_euler_angles(0.01, 0.03, 0.2),
        gyroscope_radps: Vector3::new(0.01, -0.02, 0.0),
        accelerometer_mps2: Vector3::new(0.0, 0.0, 9.81),
    };
    let targets = Targets::nominal(tables);
    out.push(measure("control tick: estimator + observation + encoder + actor", budget, || {
        black_box(control.tick(black_box(&state), &targets));
    }));
    out
}

/// candle's f32 matrix product at one shape, GFLOP/s.
#[derive(Clone, Debug, Serialize)]
pub struct GemmRate {
    /// The product's shape, `m x k . k x n`.
    pub shape: String,
    /// One thread's rate, GFLOP/s.
    pub one_thread_gflops: f64,
    /// Two threads each multiplying their own matrices at once (the training's way of using
    /// both cores): the sum of their rates.
    pub two_threads_gflops: f64,
}

/// candle's f32 matrix product at the PPO update's shapes and a larger one (the peak the
/// update's achieved rate is compared with in `fame bench train`); candle's threads as the
/// process has them (one per operation under `fame bench train`).
pub fn gemm_rates(budget: Duration) -> Vec<GemmRate> {
    use candle_core::{Device, Tensor};
    let rate = |(m, k, n): (usize, usize, usize), budget: Duration| {
        let a = Tensor::ones((m, k), candle_core::DType::F32, &Device::Cpu).expect("tensor");
        let b = Tensor::ones((k, n), candle_core::DType::F32, &Device::Cpu).expect("tensor");
        let t = measure("gemm", budget, || {
            black_box(a.matmul(&b).expect("matmul"));
        });
        2.0 * (m * k * n) as f64 / t.median_ns
    };
    // (rows, inner, outputs): a minibatch through the head's widest layer, the critic's first
    // layer, and a whole rollout through a 512 x 512 layer.
    let shapes = [(384, 512, 256), (384, 79, 512), (1536, 512, 512)];
    shapes
        .iter()
        .map(|&shape| {
            let one = rate(shape, budget);
            let two = std::thread::scope(|s| {
                let a = s.spawn(|| rate(shape, budget));
                let b = s.spawn(|| rate(shape, budget));
                a.join().expect("gemm thread") + b.join().expect("gemm thread")
            });
            GemmRate {
                shape: format!("{} x {} . {} x {}", shape.0, shape.1, shape.1, shape.2),
                one_thread_gflops: one,
                two_threads_gflops: two,
            }
        })
        .collect()
}

/// One forward and backward pass of an MLP of the policy head's widths (252 -> 512 -> 256 -> 256
/// -> 12, ELU between) over a PPO minibatch of 384 rows, built three ways in alternating rounds:
/// candle's own nodes (matmul, transpose, bias, ELU), with the fused ELU, and with the fused
/// dense layer (`train::fused`). Median seconds, in that order.
pub fn layer_pass_times(budget: Duration) -> [f64; 3] {
    use crate::train::fused;
    use candle_core::{DType, Device, Tensor, Var};
    let device = Device::Cpu;
    let widths = [252, 512, 256, 256, 12];
    let layers: Vec<(Var, Var)> = widths
        .windows(2)
        .map(|w| {
            let weight = Tensor::randn(0.0f32, 0.05, (w[1], w[0]), &device).expect("weights");
            let bias = Tensor::zeros(w[1], DType::F32, &device).expect("bias");
            (Var::from_tensor(&weight).expect("var"), Var::from_tensor(&bias).expect("var"))
        })
        .collect();
    let x = Tensor::randn(0.0f32, 1.0, (384, widths[0]), &device).expect("input");
    let pass = |how: usize| {
        let mut h = x.clone();
        for (k, (w, b)) in layers.iter().enumerate() {
            let (w, b, elu) = (w.as_tensor(), b.as_tensor(), k + 1 < layers.len());
            h = if how == 2 {
                fused::dense(&h, w, b, elu).expect("dense")
            } else {
                let pre = h.matmul(&w.t().expect("t")).and_then(|h| h.broadcast_add(b)).expect("layer");
                match (elu, how) {
                    (false, _) => pre,
                    (true, 0) => pre.elu(1.0).expect("elu"),
                    (true, _) => fused::elu(&pre).expect("elu"),
                }
            };
        }
        black_box(h.sqr().and_then(|s| s.mean_all()).and_then(|l| l.backward()).expect("backward"));
    };
    let mut times = [Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..5 {
        for (how, t) in times.iter_mut().enumerate() {
            t.push(measure("mlp pass", budget / 15, || pass(how)).median_ns * 1e-9);
        }
    }
    times.map(|mut v| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    })
}
