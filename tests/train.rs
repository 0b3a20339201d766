//! Training: the exported ONNX gives the training-time network's actions; runs resume.

use std::path::PathBuf;

use fame::policy::onnx_writer::HistoryOrder;
use fame::policy::{Actor, Manifest, PolicyBundle, Variant};
use fame::train::nets::ActorCritic;
use fame::train::run::{TrainConfig, actions_of, export_bundle, run_manifest, train, warm_start};
use rand::{Rng, SeedableRng};

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn exported_onnx_gives_the_training_networks_actions() {
    let manifest = Manifest::paper(Variant::Base, "base", HistoryOrder::NewestFirst);
    let nets = ActorCritic::new(&manifest, 79, 1.0).unwrap();
    let dir = tmp("export");
    export_bundle(&nets, &manifest, &dir, serde_json::Value::Null).unwrap();
    let bundle = PolicyBundle::load(&dir).unwrap();
    let Actor::OneGraph { mut net, .. } = bundle.actor else { panic!("one graph") };
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let obs: Vec<Vec<f32>> = (0..16).map(|_| (0..228).map(|_| rng.random_range(-1.5..1.5)).collect()).collect();
    let expected = actions_of(&nets, &obs, None).unwrap();
    let mut worst = 0.0f32;
    for (o, e) in obs.iter().zip(&expected) {
        let got = net.run(o).unwrap();
        for (a, b) in got[0].iter().zip(e) {
            worst = worst.max((a - b).abs());
        }
    }
    eprintln!("exported vs training-time actions: worst |diff| {worst:.2e}");
    assert!(worst <= 1e-5);
}

#[test]
fn training_runs_checkpoints_and_resumes() {
    let out = tmp("train_resume");
    let config =
        TrainConfig { num_envs: 4, steps_per_env: 6, iterations: 2, checkpoint_every: 1, ..Default::default() };
    train(Variant::Base, &config, &out, false).unwrap();
    let lines = |p: &std::path::Path| std::fs::read_to_string(p.join("metrics.jsonl")).unwrap().lines().count();
    assert_eq!(lines(&out), 2);
    assert!(out.join("checkpoint.safetensors").is_file() && out.join("bundle/actor.onnx").is_file());
    // The same command with more iterations continues from the checkpoint (2 -> 3).
    let more = TrainConfig { iterations: 3, ..config };
    train(Variant::Base, &more, &out, false).unwrap();
    assert_eq!(lines(&out), 3);
    let last: serde_json::Value =
        serde_json::from_str(std::fs::read_to_string(out.join("metrics.jsonl")).unwrap().lines().last().unwrap())
            .unwrap();
    assert_eq!(last["iteration"], 3);
    assert_eq!(last["env_steps"], 3 * 4 * 6);
    PolicyBundle::load(&out.join("bundle")).unwrap();
    assert!(last["reward_terms"].as_array().unwrap().len() == 28);
}

fn random_rows(rng: &mut impl Rng, rows: usize, width: usize) -> Vec<Vec<f32>> {
    (0..rows).map(|_| (0..width).map(|_| rng.random_range(-1.5..1.5)).collect()).collect()
}

/// FAME's bundle (encoder.onnx + actor.onnx, run as the runtime runs them: z per history slot
/// joined to each o) gives the training-time network's actions, with z recomputed from the
/// encoder inputs as in the PPO update.
#[test]
fn fame_bundle_runs_the_training_networks_encoder_and_actor() {
    let config = TrainConfig::default();
    let manifest = run_manifest(Variant::Fame, &config);
    assert_eq!(manifest.actor_input_size(), 252);
    let nets = ActorCritic::new(&manifest, 79, 1.0).unwrap();
    let dir = tmp("export_fame");
    export_bundle(&nets, &manifest, &dir, serde_json::Value::Null).unwrap();
    let mut bundle = PolicyBundle::load(&dir).unwrap();
    assert_eq!(bundle.manifest.encoder.as_ref().unwrap().force_scale, 0.05);
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let obs = random_rows(&mut rng, 8, 228);
    let encoder_obs = random_rows(&mut rng, 8, 63);
    let expected = actions_of(&nets, &obs, Some(&encoder_obs)).unwrap();
    let encoder = bundle.encoder.as_mut().unwrap();
    let Actor::OneGraph { net, .. } = &mut bundle.actor else { panic!("one graph") };
    let mut worst = 0.0f32;
    for ((o, x), e) in obs.iter().zip(&encoder_obs).zip(&expected) {
        let mut input = Vec::with_capacity(252);
        for slot in 0..3 {
            let z = encoder.run(&x[slot * 21..(slot + 1) * 21]).unwrap().remove(0);
            assert_eq!(z.len(), 8);
            input.extend_from_slice(&o[slot * 76..(slot + 1) * 76]);
            input.extend_from_slice(&z);
        }
        for (a, b) in net.run(&input).unwrap()[0].iter().zip(e) {
            worst = worst.max((a - b).abs());
        }
    }
    eprintln!("FAME exported vs training-time actions: worst |diff| {worst:.2e}");
    assert!(worst <= 1e-5, "{worst}");
    // The actions depend on z: another encoder input changes them.
    let other = random_rows(&mut rng, 8, 63);
    let moved = actions_of(&nets, &obs, Some(&other)).unwrap();
    let change: f32 = moved.iter().zip(&expected).flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs())).sum();
    assert!(change > 1e-3, "{change}");
}

/// A FAME run started from a Base run begins exactly at Base's policy (z's weights zero), then
/// its PPO updates train the encoder (its weights move), and it exports a loadable FAME bundle.
#[test]
fn fame_starts_from_base_and_trains_its_encoder() {
    let base_out = tmp("warm_base");
    let small = TrainConfig { num_envs: 4, steps_per_env: 6, iterations: 1, checkpoint_every: 1, ..Default::default() };
    train(Variant::Base, &small, &base_out, false).unwrap();
    // The warm start alone: any z gives Base's actions.
    let manifest = run_manifest(Variant::Fame, &small);
    let nets = ActorCritic::new(&manifest, 79, 1.0).unwrap();
    let scratch = tmp("warm_scratch");
    std::fs::create_dir_all(&scratch).unwrap();
    let state = warm_start(&nets, &base_out, &scratch).unwrap();
    assert_eq!(state.iteration, 1);
    let base = PolicyBundle::load(&base_out.join("bundle")).unwrap();
    let Actor::OneGraph { net: mut base_net, .. } = base.actor else { panic!("one graph") };
    let mut rng = rand::rngs::StdRng::seed_from_u64(8);
    let obs = random_rows(&mut rng, 6, 228);
    let encoder_obs = random_rows(&mut rng, 6, 63);
    let fame = actions_of(&nets, &obs, Some(&encoder_obs)).unwrap();
    let mut worst = 0.0f32;
    for (o, f) in obs.iter().zip(&fame) {
        for (a, b) in base_net.run(o).unwrap()[0].iter().zip(f) {
            worst = worst.max((a - b).abs());
        }
    }
    assert!(worst <= 1e-5, "warm-started FAME vs Base: {worst}");

    // Two FAME iterations from the Base run; the encoder's weights change between them.
    let fame_out = tmp("warm_fame");
    let config = TrainConfig { iterations: 2, init_from: Some(base_out.clone()), ..small.clone() };
    train(Variant::Fame, &config, &fame_out, false).unwrap();
    let encoder_weights = |dir: &std::path::Path| {
        let t = candle_core::safetensors::load(dir.join("checkpoint.safetensors"), &candle_core::Device::Cpu).unwrap();
        t["encoder.layer0.weight"].flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    let after_two = encoder_weights(&fame_out);
    let more = TrainConfig { iterations: 3, ..config };
    train(Variant::Fame, &more, &fame_out, false).unwrap();
    let after_three = encoder_weights(&fame_out);
    let moved: f32 = after_two.iter().zip(&after_three).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(moved > 1e-7, "the encoder did not train: max |dW| {moved}");
    let lines = std::fs::read_to_string(fame_out.join("metrics.jsonl")).unwrap().lines().count();
    assert_eq!(lines, 3, "Base's iteration and FAME's two");
    let bundle = PolicyBundle::load(&fame_out.join("bundle")).unwrap();
    assert!(bundle.encoder.is_some());
    assert_eq!(bundle.manifest.variant, Variant::Fame);
}

/// assets/train.toml documents the built-in defaults: it must hold exactly them.
#[test]
fn the_documented_config_is_the_default() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/train.toml");
    let documented = fame::train::run::load_config(Some(&path)).unwrap();
    assert_eq!(documented, TrainConfig::default());
}
