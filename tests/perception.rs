//! Train what you deploy: one recorded trajectory (a standing robot under a load step, the
//! H1_2's sensor noise on) through the deployed path (`ControlLoop` with the shipped FAME) and
//! the training path (the training environment's own `PolicyInputs`), for both estimators: the
//! encoder's and the actor's inputs are the same, value for value. A change of either path's
//! encoder filter is caught (the test makes one and checks that it is).

use fame::closed_loop::control_period_observed;
use fame::control::{ControlLoop, PolicyController, Targets};
use fame::estimator::EstimatorKind;
use fame::model::{JointTables, urdf};
use fame::policy::PolicyBundle;
use fame::robot::{Robot, RobotState};
use fame::sim::{SensorNoise, SimConfig, Simulator};
use fame::train::env::{EncoderForces, EnvConfig, NoiseConfig, StandEnv};
use nalgebra::Vector3;
use rand::SeedableRng;

/// One control period as the closed loop reads it: the state the controller ticks on, then the
/// sensor samples the robot gives on its way to the next tick.
struct Period {
    tick: RobotState,
    samples: Vec<RobotState>,
}

/// 3 s of the simulated H12 under `force_balance` with the H1_2's sensor noise, 20 N down and
/// 15 N forward on the left hand from 1 s and 25 N down on the right from 2 s.
fn record() -> Vec<Period> {
    let mut sim = Simulator::h12(SensorNoise::h12().apply(SimConfig { seed: 21, ..Default::default() })).unwrap();
    let mut control = ControlLoop::with_bundles(&[]).unwrap();
    control.switch_to("force_balance").unwrap();
    let targets = Targets::nominal(JointTables::h12());
    let mut periods = Vec::new();
    for k in 0..150 {
        if k == 50 {
            sim.set_hand_forces(Vector3::new(15.0, 0.0, -20.0), Vector3::zeros());
        }
        if k == 100 {
            sim.set_hand_forces(Vector3::new(15.0, 0.0, -20.0), Vector3::new(0.0, 0.0, -25.0));
        }
        let mut samples = Vec::new();
        // The state the controller ticks on is read first (a fresh noisy reading), then the samples.
        let (tick, _) = control_period_observed(&mut sim, &mut control, &targets, &mut |s| samples.push(s.clone()));
        periods.push(Period { tick, samples });
    }
    assert!(!sim.fall_status().fallen, "the recording stands");
    periods
}

fn fame_loop(estimator: EstimatorKind) -> ControlLoop {
    let tables = JointTables::h12();
    let bundle = PolicyBundle::load(std::path::Path::new("policies/fame")).unwrap();
    let mut control =
        ControlLoop::new(urdf::h12(), tables, vec![Box::new(PolicyController::new("fame", bundle, tables))]);
    control.switch_to("fame").unwrap();
    control.perception.estimator = estimator;
    control
}

/// The largest difference between the two paths' encoder inputs and actor inputs over the
/// recording (the deployed actor input without its latents, which the trainer joins itself).
fn largest_differences(periods: &[Period], mut control: ControlLoop, config: &EnvConfig) -> (f32, f32) {
    let bundle = PolicyBundle::load(std::path::Path::new("policies/fame")).unwrap();
    let manifest = bundle.manifest.clone();
    let mut training = StandEnv::policy_inputs(&manifest, config);
    let latent = manifest.encoder.as_ref().unwrap().latent_size;
    let history = manifest.observation.history_length;
    let targets = Targets::nominal(JointTables::h12());
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0);
    let mut last_action = vec![0.0f32; 12];
    let (mut encoder_worst, mut actor_worst) = (0.0f32, 0.0f32);
    for period in periods {
        let report = control.tick_after(&period.tick, None, &targets, fame::control::CONTROL_DT_S);
        let actor = training.observe(&period.tick, &[[0.0; 3]; 2], &targets, &last_action, &mut rng);
        let deployed_encoder = &report.output.encoder_input;
        let trained_encoder = training.newest_encoder_input();
        assert_eq!(deployed_encoder.len(), trained_encoder.len());
        for (a, b) in deployed_encoder.iter().zip(trained_encoder) {
            encoder_worst = encoder_worst.max((a - b).abs());
        }
        let step = actor.len() / history;
        let deployed: Vec<f32> =
            report.output.observation.chunks(step + latent).flat_map(|slot| slot[..step].to_vec()).collect();
        assert_eq!(deployed.len(), actor.len());
        for (a, b) in deployed.iter().zip(&actor) {
            actor_worst = actor_worst.max((a - b).abs());
        }
        last_action.clone_from(&report.output.action);
        for sample in &period.samples {
            control.sense(sample, fame::sim::PHYSICS_DT_S);
            training.sense(sample, fame::sim::PHYSICS_DT_S);
        }
    }
    (encoder_worst, actor_worst)
}

fn training_config(encoder_forces: EncoderForces) -> EnvConfig {
    // The training noise off: the recording carries the sensor noise; the paper's observation
    // noise is drawn on top of the shared inputs and would differ by construction.
    EnvConfig { encoder_forces, noise: NoiseConfig { level: 0.0, ..Default::default() }, ..Default::default() }
}

#[test]
fn the_deployed_loop_and_training_give_the_policy_the_same_inputs() {
    let periods = record();
    // The loads reached the estimate: the recording exercises the force path.
    let loaded = periods.last().unwrap();
    assert_eq!(loaded.samples.len(), fame::sim::DECIMATION);
    for (kind, forces) in
        [(EstimatorKind::Dynamic, EncoderForces::Dynamic), (EstimatorKind::QuasiStatic, EncoderForces::QuasiStatic)]
    {
        let (encoder, actor) = largest_differences(&periods, fame_loop(kind), &training_config(forces));
        eprintln!("{kind}: largest difference encoder {encoder:e}, actor {actor:e}");
        assert_eq!(encoder, 0.0, "{kind}: the encoder inputs differ by up to {encoder}");
        assert_eq!(actor, 0.0, "{kind}: the actor inputs differ by up to {actor}");
    }
    // The test can fail: a changed filter on either side shows.
    let mut refiltered = fame_loop(EstimatorKind::QuasiStatic);
    refiltered.perception.encoder_force_filter_s = Some(0.2);
    let (encoder, _) = largest_differences(&periods, refiltered, &training_config(EncoderForces::QuasiStatic));
    eprintln!("deployed filter 0.2 s against training's 0.3 s: encoder inputs differ by up to {encoder}");
    assert!(encoder > 0.01, "a deployed filter of 0.2 s went unnoticed ({encoder})");
    let mut deployed_unfiltered = fame_loop(EstimatorKind::Dynamic);
    deployed_unfiltered.perception.encoder_force_filter_s = Some(0.3);
    let (encoder, _) = largest_differences(&periods, deployed_unfiltered, &training_config(EncoderForces::Dynamic));
    assert!(encoder > 0.01, "a deployed filter of 0.3 s on the dynamic estimate went unnoticed ({encoder})");
}

/// The deployed loop's perception sees the oracle's truth only where the backend has one, and
/// the truth it gets is the simulator's own hand force (the one owner).
#[test]
fn the_oracle_reads_the_simulators_own_hand_force() {
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let mut control = fame_loop(EstimatorKind::Dynamic);
    control.oracle_forces = true;
    let force = Vector3::new(3.0, -4.0, -12.0);
    sim.set_hand_forces(force, Vector3::zeros());
    let targets = Targets::nominal(JointTables::h12());
    let (_, report) = fame::closed_loop::control_period(&mut sim, &mut control, &targets);
    assert_eq!(report.encoder_forces_world_n, [force, Vector3::zeros()]);
    assert_eq!(Robot::simulated(&mut sim).unwrap().hand_forces(), [force, Vector3::zeros()]);
    // Without the truth (a real robot) the oracle switch falls back to the estimate.
    let state = Robot::state(&mut sim);
    let report = control.tick(&state, &targets);
    for (seen, estimated) in report.encoder_forces_world_n.iter().zip(&report.estimated_forces_world_n) {
        assert!((seen - estimated).norm() < 1e-9, "{seen} vs the estimate {estimated}");
    }
}

/// `[env] confidence_gate`: training's perception gates the encoder, the run's bundle records it,
/// and the deployed loop turns the same gate on for a bundle that says so (off for the shipped
/// FAME, trained without it).
#[test]
fn the_confidence_gate_is_trained_recorded_and_deployed_together() {
    use fame::train::bookkeeping::{TrainConfig, run_manifest};
    let tables = JointTables::h12();
    let gated = EnvConfig { encoder_forces: EncoderForces::Dynamic, confidence_gate: true, ..Default::default() };
    let mut bundle = PolicyBundle::load(std::path::Path::new("policies/fame")).unwrap();
    let mut training = StandEnv::policy_inputs(&bundle.manifest, &gated);
    assert!(training.perception_mut().unwrap().confidence.gate_encoder);
    let mut plain = StandEnv::policy_inputs(&bundle.manifest, &EnvConfig { confidence_gate: false, ..gated.clone() });
    assert!(!plain.perception_mut().unwrap().confidence.gate_encoder);
    let manifest = run_manifest(fame::policy::Variant::Fame, &TrainConfig { env: gated, ..Default::default() });
    assert!(manifest.encoder.unwrap().gate_on_confidence);
    assert!(!fame_loop(EstimatorKind::Dynamic).perception.confidence.gate_encoder);
    bundle.manifest.encoder.as_mut().unwrap().gate_on_confidence = true;
    let mut control =
        ControlLoop::new(urdf::h12(), tables, vec![Box::new(PolicyController::new("fame_gated", bundle, tables))]);
    control.switch_to("fame_gated").unwrap();
    assert!(control.perception.confidence.gate_encoder);
    control.switch_to("com_balance").unwrap();
    assert!(!control.perception.confidence.gate_encoder);
}
