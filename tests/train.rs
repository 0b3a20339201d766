//! Training: the exported ONNX gives the training-time network's actions; runs resume.

use std::path::PathBuf;

use fame::policy::onnx_writer::HistoryOrder;
use fame::policy::{Actor, Manifest, PolicyBundle, Variant};
use fame::train::nets::ActorCritic;
use fame::train::run::{TrainConfig, actions_of, export_bundle, train};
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
    let expected = actions_of(&nets, &obs).unwrap();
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
