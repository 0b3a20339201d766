//! Training: the exported ONNX gives the training-time network's actions; runs resume.

use std::path::PathBuf;

use fame::policy::onnx_writer::HistoryOrder;
use fame::policy::{Actor, Manifest, PolicyBundle, Variant};
use fame::train::nets::ActorCritic;
use fame::train::run::{TrainConfig, actions_of, export_bundle, intact_checkpoint, run_manifest, train, warm_start};
use rand::{Rng, SeedableRng};

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A fresh `tmp(dir)` holding `file` with `text`: the folder and the file's path.
fn config_in_fresh_dir(dir: &str, file: &str, text: &str) -> (PathBuf, PathBuf) {
    let dir = tmp(dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(file);
    std::fs::write(&path, text).unwrap();
    (dir, path)
}

#[test]
fn exported_onnx_gives_the_training_networks_actions() {
    let manifest = Manifest::paper(Variant::Base, "base", HistoryOrder::NewestFirst);
    let nets = ActorCritic::new(&manifest, 79, 1.0, 1).unwrap();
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

/// A run of `iterations` small iterations (4 environments x 6 steps), checkpointing each one.
fn tiny(iterations: usize) -> TrainConfig {
    TrainConfig { num_envs: 4, steps_per_env: 6, iterations, checkpoint_every: 1, ..Default::default() }
}

#[test]
fn training_runs_checkpoints_and_resumes() {
    let out = tmp("train_resume");
    let config = tiny(2);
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

/// A torn newest checkpoint (cut in half, as a full disk or a copy cut short leaves it) is
/// detected by its checksum and the run resumes from the previous one, each lost iteration run
/// again and logged once; with both torn, the run refuses to start and says why.
#[test]
fn a_torn_checkpoint_is_detected_and_the_previous_one_used() {
    let out = tmp("train_torn");
    let config = tiny(3);
    train(Variant::Base, &config, &out, false).unwrap();
    let newest = out.join("checkpoint.safetensors");
    let previous = out.join("checkpoint.prev.safetensors");
    assert!(previous.is_file(), "the save keeps the previous checkpoint");
    let (path, state) = intact_checkpoint(&out).unwrap().unwrap();
    assert_eq!((path, state.iteration), (newest.clone(), 3));
    let bytes = std::fs::read(&newest).unwrap();
    std::fs::write(&newest, &bytes[..bytes.len() / 2]).unwrap();
    let (path, state) = intact_checkpoint(&out).unwrap().unwrap();
    assert_eq!((path, state.iteration), (previous.clone(), 2), "the previous checkpoint, iteration 2");
    // The run resumes from iteration 2: iteration 3 runs again, every iteration logged once.
    train(Variant::Base, &TrainConfig { iterations: 4, ..config.clone() }, &out, false).unwrap();
    let seen: Vec<u64> = metrics_rows(&out).iter().map(|r| r["iteration"].as_u64().unwrap()).collect();
    assert_eq!(seen, vec![1, 2, 3, 4]);
    assert_eq!(metrics_rows(&out).last().unwrap()["env_steps"], 4 * 4 * 6);
    // The saves after that dropped the torn weights instead of moving them over the good ones:
    // both slots hold intact checkpoints again (4, and 3 before it).
    let bytes = std::fs::read(&newest).unwrap();
    std::fs::write(&newest, &bytes[..bytes.len() / 3]).unwrap();
    let (path, state) = intact_checkpoint(&out).unwrap().unwrap();
    assert_eq!((path, state.iteration), (previous.clone(), 3), "two deep again after the resume");
    std::fs::write(&newest, &bytes).unwrap();
    // Both slots torn (a flipped byte in each): a clear refusal, nothing overwritten.
    for path in [&newest, &previous] {
        let mut bytes = std::fs::read(path).unwrap();
        let middle = bytes.len() / 2;
        bytes[middle] ^= 0xff;
        std::fs::write(path, &bytes).unwrap();
    }
    let error = train(Variant::Base, &TrainConfig { iterations: 5, ..config }, &out, false).unwrap_err().to_string();
    assert!(error.contains("every checkpoint is torn"), "{error}");
    assert_eq!(metrics_rows(&out).len(), 4, "the log is untouched");
}

/// The lines of a run's `metrics.jsonl`.
fn metrics_rows(run: &std::path::Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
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
    let nets = ActorCritic::new(&manifest, 79, 1.0, 1).unwrap();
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
    let nets = ActorCritic::new(&manifest, 79, 1.0, 1).unwrap();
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

/// A FAME distillation small enough for a test: 4 environments x 24 steps per iteration,
/// minibatches of 64, the encoder fed the dynamic estimate as in `assets/distill.toml`.
fn small_fame_distillation(
    iterations: usize,
    checkpoint_every: usize,
    beta_decay_iterations: usize,
    updates_per_iteration: usize,
) -> TrainConfig {
    use fame::train::distill::DistillConfig;
    use fame::train::env::EncoderForces;
    use fame::train::run::Recipe;
    let mut config = TrainConfig {
        recipe: Recipe::Distill,
        num_envs: 4,
        steps_per_env: 24,
        iterations,
        checkpoint_every,
        distill: DistillConfig { beta_decay_iterations, updates_per_iteration, minibatch: 64, ..Default::default() },
        ..Default::default()
    };
    config.env.encoder_forces = EncoderForces::Dynamic;
    config
}

/// Distillation (DAgger from force_balance): β falls from 1 to 0, the expert acts exactly as
/// often as β says while it is 1 or 0, every row but the falls in progress joins the dataset, the
/// run checkpoints a loadable FAME bundle and resumes.
#[test]
fn distillation_anneals_beta_checkpoints_and_resumes() {
    let out = tmp("distill");
    let config = small_fame_distillation(6, 3, 4, 16);
    train(Variant::Fame, &config, &out, false).unwrap();
    let rows = metrics_rows(&out);
    assert_eq!(rows.len(), 6);
    let d = |k: usize, f: &str| rows[k]["distill"][f].as_f64().unwrap();
    let betas: Vec<f64> = (0..6).map(|k| d(k, "beta")).collect();
    assert_eq!(betas, vec![1.0, 0.75, 0.5, 0.25, 0.0, 0.0]);
    assert_eq!(d(0, "expert_share"), 1.0);
    assert_eq!(d(5, "expert_share"), 0.0);
    // Every row joins the dataset but the falls in progress (and non-finite ones).
    let left_out: f64 = (0..6).map(|k| d(k, "unrecoverable_rows") + d(k, "dropped_rows")).sum();
    assert_eq!(d(5, "dataset_samples"), 6.0 * 96.0 - left_out);
    let bundle = PolicyBundle::load(&out.join("bundle")).unwrap();
    assert!(bundle.encoder.is_some());
    let at_checkpoint = d(5, "dataset_samples") as u64;
    // The same run without its dataset file: resumed, it must refill first.
    let bare = tmp("distill_bare");
    std::fs::create_dir_all(&bare).unwrap();
    for entry in std::fs::read_dir(&out).unwrap() {
        let path = entry.unwrap().path();
        if path.is_file() && path.file_name().unwrap() != fame::train::distill::DATASET_FILE {
            std::fs::copy(&path, bare.join(path.file_name().unwrap())).unwrap();
        }
    }
    // Resume: two more iterations continue the count and go on with the checkpoint's dataset,
    // updating from the first.
    let resumed = TrainConfig { iterations: 8, ..config };
    train(Variant::Fame, &resumed, &out, false).unwrap();
    let rows = metrics_rows(&out);
    let last = rows.last().unwrap();
    assert_eq!(last["iteration"], 8);
    assert_eq!(last["distill"]["beta"], 0.0);
    let new_rows = |rows: &[serde_json::Value]| -> u64 {
        rows[6..]
            .iter()
            .map(|r| {
                96 - r["distill"]["unrecoverable_rows"].as_u64().unwrap()
                    - r["distill"]["dropped_rows"].as_u64().unwrap()
            })
            .sum()
    };
    assert_eq!(
        last["distill"]["dataset_samples"].as_u64().unwrap(),
        at_checkpoint + new_rows(&rows),
        "the resumed run goes on with the checkpoint's dataset"
    );
    assert!(rows[6]["distill"]["imitation_loss"].as_f64().unwrap() > 0.0, "it updates at once");
    // Without the file the dataset restarts empty and refills from the student before updates
    // resume (for `REFILL_ITERATIONS`, 16: neither of these two takes a gradient step).
    train(Variant::Fame, &resumed, &bare, false).unwrap();
    let rows = metrics_rows(&bare);
    let last = rows.last().unwrap();
    assert_eq!(last["iteration"], 8);
    assert_eq!(last["distill"]["dataset_samples"].as_u64().unwrap(), new_rows(&rows), "the dataset restarts empty");
    assert_eq!(last["distill"]["imitation_loss"], 0.0, "no update while it refills");
}

/// Onset weighting: the rows of an episode's first 0.31 s (16 control steps) go into the
/// dataset twice more, and no later row does.
#[test]
fn the_rows_near_an_episodes_start_are_pushed_again() {
    let out = tmp("distill_onset");
    let mut config = small_fame_distillation(2, 2, 4, 4);
    config.distill.onset_replay_s = 0.31;
    config.distill.onset_replay_copies = 2;
    train(Variant::Fame, &config, &out, false).unwrap();
    let rows = metrics_rows(&out);
    let d = |k: usize, f: &str| rows[k]["distill"][f].as_u64().unwrap();
    // Under β = 1 the expert acts and no episode falls in the first 48 steps.
    assert_eq!(d(0, "unrecoverable_rows") + d(1, "unrecoverable_rows"), 0);
    assert_eq!(d(0, "onset_rows"), 4 * 16 * 2);
    assert_eq!(d(1, "onset_rows"), 0, "steps 24-47 are 0.48 s and more after the start");
    assert_eq!(d(1, "dataset_samples"), 2 * 96 + 4 * 16 * 2);
}

/// A run is fixed by its seed: two distillation runs of the same configuration export the same
/// networks byte for byte and log the same losses (the initial weights are drawn from the seed,
/// the gradient's norm summed in a fixed order); another seed gives other networks.
#[test]
fn a_training_run_is_fixed_by_its_seed() {
    let run = |name: &str, seed: u64| {
        let out = tmp(name);
        let config = TrainConfig { seed, ..small_fame_distillation(3, 3, 2, 8) };
        train(Variant::Fame, &config, &out, false).unwrap();
        let mut graphs: Vec<(String, Vec<u8>)> = std::fs::read_dir(out.join("bundle"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "onnx"))
            .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
            .collect();
        graphs.sort();
        let losses: Vec<f64> =
            metrics_rows(&out).iter().map(|r| r["distill"]["imitation_loss"].as_f64().unwrap()).collect();
        (graphs, losses)
    };
    let (first, first_losses) = run("seeded_a", 5);
    let (again, again_losses) = run("seeded_b", 5);
    let (other, _) = run("seeded_c", 6);
    assert!(first.len() >= 2, "the FAME bundle's graphs: {:?}", first.iter().map(|g| &g.0).collect::<Vec<_>>());
    assert!(first_losses.iter().all(|l| *l > 0.0), "every iteration took gradient steps: {first_losses:?}");
    assert_eq!(first_losses, again_losses, "the same seed, the same losses");
    assert!(first == again, "the same seed, the same networks");
    assert!(first.iter().zip(&other).all(|(a, b)| a.1 != b.1), "another seed, other networks");
}

/// A misspelt or retired option is an error that names it (every option has a default, so it
/// would otherwise be ignored without a word); the shipped configurations all load.
#[test]
fn an_unknown_training_option_is_an_error_that_names_it() {
    use fame::train::run::load_config;
    let (_, path) = config_in_fresh_dir(
        "unknown_option",
        "typo.toml",
        "iterations = 3\nnum_env = 8\n[env.curriculum]\nposed_start_draw = \"shared\"\n",
    );
    let error = format!("{:#}", load_config(Some(&path)).unwrap_err());
    assert!(error.contains("unknown option(s)") && error.contains("num_env"), "{error}");
    assert!(error.contains("env.curriculum.posed_start_draw"), "{error}");
    std::fs::write(&path, "iterations = 3\n[env.curriculum]\nposed_start_shared_share = 0.25\n").unwrap();
    assert_eq!(load_config(Some(&path)).unwrap().env.curriculum.posed_start_shared_share, 0.25);
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    for shipped in [
        "assets/train.toml",
        "assets/distill.toml",
        "assets/finetune.toml",
        "assets/train-base-run.toml",
        "assets/train-curr-run.toml",
    ] {
        load_config(Some(&root.join(shipped))).unwrap_or_else(|e| panic!("{shipped}: {e:#}"));
    }
}

/// On the expert's own states (β near 1 throughout) the student's regression loss falls several
/// times within a few iterations: the student fits the labels.
#[test]
fn the_student_fits_the_experts_labels() {
    use fame::train::distill::DistillConfig;
    use fame::train::run::Recipe;
    let out = tmp("distill_fit");
    let config = TrainConfig {
        recipe: Recipe::Distill,
        num_envs: 4,
        steps_per_env: 24,
        iterations: 5,
        checkpoint_every: 5,
        distill: DistillConfig {
            beta_decay_iterations: 1000,
            updates_per_iteration: 32,
            minibatch: 128,
            ..Default::default()
        },
        ..Default::default()
    };
    train(Variant::Base, &config, &out, false).unwrap();
    let rows = metrics_rows(&out);
    let loss: Vec<f64> = rows.iter().map(|r| r["distill"]["imitation_loss"].as_f64().unwrap()).collect();
    eprintln!("imitation loss per iteration: {loss:?}");
    assert!(loss[4] < 0.35 * loss[0], "the student fits the expert's labels: {loss:?}");
}

/// assets/distill.toml is the default configuration but for the recipe, the iteration count, the
/// encoder's force source, the input noise and β's decay (the distillation's other values are the
/// built-in defaults).
#[test]
fn the_distillation_config_differs_from_the_default_only_where_it_says() {
    use fame::train::env::EncoderForces;
    use fame::train::run::Recipe;
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/distill.toml");
    let distill = fame::train::run::load_config(Some(&path)).unwrap();
    assert_eq!(distill.recipe, Recipe::Distill);
    assert_eq!(distill.env.encoder_forces, EncoderForces::Dynamic);
    let mut expected =
        TrainConfig { recipe: Recipe::Distill, iterations: 400, keep_bundles: true, ..Default::default() };
    expected.env.encoder_forces = EncoderForces::Dynamic;
    expected.env.noise.level = 0.2;
    expected.env.curriculum.posed_start_share = 0.5;
    expected.distill.beta_decay_iterations = 60;
    assert_eq!(distill, expected);
}

/// A distillation of a few seconds: 4 envs × 12 steps, the expert acting only in the first
/// iteration, a checkpoint at the end (a source for `init_from`).
fn small_distillation(iterations: usize) -> TrainConfig {
    use fame::train::distill::DistillConfig;
    use fame::train::run::Recipe;
    TrainConfig {
        recipe: Recipe::Distill,
        num_envs: 4,
        steps_per_env: 12,
        iterations,
        checkpoint_every: iterations,
        distill: DistillConfig {
            beta_decay_iterations: 1,
            updates_per_iteration: 4,
            minibatch: 32,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// PPO fine-tuning from a distilled run: the action noise starts at the fine-tuning's own std
/// (distillation never trains it), the first iterations train the critic alone (the actor's
/// actions do not move), then the expert term decays while PPO trains the actor.
#[test]
fn fine_tuning_a_distilled_policy_warms_the_critic_up_and_decays_the_expert_term() {
    use fame::train::ppo::PpoConfig;
    use fame::train::run::Recipe;
    let distilled = tmp("finetune_source");
    train(Variant::Base, &small_distillation(2), &distilled, false).unwrap();
    let actor_actions = |dir: &std::path::Path| {
        let bundle = PolicyBundle::load(&dir.join("bundle")).unwrap();
        let Actor::OneGraph { mut net, .. } = bundle.actor else { panic!("one graph") };
        let obs: Vec<f32> = (0..228).map(|k| ((k as f32) * 0.37).sin()).collect();
        net.run(&obs).unwrap().remove(0)
    };
    let before = actor_actions(&distilled);
    let out = tmp("finetune");
    let config = |iterations| TrainConfig {
        recipe: Recipe::Ppo,
        num_envs: 4,
        steps_per_env: 12,
        iterations,
        checkpoint_every: 1,
        init_from: Some(distilled.clone()),
        ppo: PpoConfig {
            init_noise_std: 0.2,
            critic_warmup_iterations: 1,
            expert_coef: 1.0,
            expert_decay_iterations: 2,
            ..Default::default()
        },
        ..Default::default()
    };
    // One iteration: the critic alone; the actor's actions are those of the distilled run.
    train(Variant::Base, &config(3), &out, false).unwrap();
    assert_eq!(actor_actions(&out), before, "a critic-only iteration leaves the actor as it was");
    train(Variant::Base, &config(5), &out, false).unwrap();
    let rows = metrics_rows(&out);
    // The distilled run's two lines, then fine-tuning's three.
    assert_eq!(rows.len(), 5);
    let phase: Vec<(bool, f64)> =
        rows[2..].iter().map(|r| (r["critic_only"].as_bool().unwrap(), r["expert_weight"].as_f64().unwrap())).collect();
    assert_eq!(phase, vec![(true, 0.0), (false, 1.0), (false, 0.5)]);
    assert!((rows[2]["noise_std"].as_f64().unwrap() - 0.2).abs() < 1e-6, "{}", rows[2]["noise_std"]);
    assert!(rows[3]["expert_loss"].as_f64().unwrap() > 0.0);
    assert_ne!(actor_actions(&out), before, "PPO moved the actor after the warm-up");
}

/// A run started from a policy bundle's folder (`--init-from policies/fame`; an averaged bundle
/// has no checkpoint) begins exactly at the bundle's policy — the same actions for the same
/// observations and encoder inputs — at iteration 0, the curriculum at its full range; a bundle
/// of another variant is refused with what differs, and nothing is trained.
#[test]
fn a_run_starts_from_a_bundle_at_its_exact_policy() {
    use fame::train::run::warm_start_from_bundle;
    let config = TrainConfig::default();
    let manifest = run_manifest(Variant::Fame, &config);
    let source = ActorCritic::new(&manifest, 79, 1.0, 11).unwrap();
    let bundle = tmp("bundle_source");
    export_bundle(&source, &manifest, &bundle, serde_json::Value::Null).unwrap();
    let nets = ActorCritic::new(&manifest, 79, 1.0, 12).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let obs = random_rows(&mut rng, 6, 228);
    let encoder_obs = random_rows(&mut rng, 6, 63);
    let wanted = actions_of(&source, &obs, Some(&encoder_obs)).unwrap();
    let differs = |a: &[Vec<f32>], b: &[Vec<f32>]| {
        a.iter().zip(b).flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs())).fold(0.0f32, f32::max)
    };
    assert!(
        differs(&actions_of(&nets, &obs, Some(&encoder_obs)).unwrap(), &wanted) > 1e-2,
        "another seed, other actions"
    );
    warm_start_from_bundle(&nets, &manifest, &bundle).unwrap();
    let worst = differs(&actions_of(&nets, &obs, Some(&encoder_obs)).unwrap(), &wanted);
    assert!(worst <= 1e-5, "started from the bundle: {worst}");
    // The critic is not in a bundle: it keeps the weights it started with.
    let critic = |n: &ActorCritic| n.critic.to_mlp().unwrap().layers[0].weight.clone();
    assert_eq!(critic(&nets), critic(&ActorCritic::new(&manifest, 79, 1.0, 12).unwrap()));

    // A Base bundle does not start a FAME run.
    let base_manifest = run_manifest(Variant::Base, &config);
    let base_dir = tmp("bundle_base");
    export_bundle(
        &ActorCritic::new(&base_manifest, 79, 1.0, 3).unwrap(),
        &base_manifest,
        &base_dir,
        serde_json::Value::Null,
    )
    .unwrap();
    let e = warm_start_from_bundle(&nets, &manifest, &base_dir).unwrap_err().to_string();
    assert!(e.contains("a `base` bundle, where the run trains `fame`"), "{e}");
    // Nor does a FAME bundle whose encoder scales the forces otherwise.
    let mut rescaled = manifest.clone();
    rescaled.encoder.as_mut().unwrap().force_scale = 1.0;
    let rescaled_dir = tmp("bundle_rescaled");
    export_bundle(&source, &rescaled, &rescaled_dir, serde_json::Value::Null).unwrap();
    let e = warm_start_from_bundle(&nets, &manifest, &rescaled_dir).unwrap_err().to_string();
    assert!(e.contains("encoder"), "{e}");
    assert!(differs(&actions_of(&nets, &obs, Some(&encoder_obs)).unwrap(), &wanted) <= 1e-5, "nothing was set");

    // Through `train`: a FAME distillation from the bundle starts at iteration 0 at the full curriculum.
    let out = tmp("bundle_distill");
    let run = TrainConfig { init_from: Some(bundle.clone()), ..small_distillation(1) };
    train(Variant::Fame, &run, &out, false).unwrap();
    let rows = metrics_rows(&out);
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["iteration"].as_u64(), Some(1));
    assert_eq!(rows[0]["curriculum_ratio"].as_f64(), Some(1.0));
    assert_eq!(rows[0]["distill"]["imitation_loss"].as_f64(), Some(0.0), "the refill iterations do not update");
    // Run again with more iterations, it resumes from its own checkpoint (not the bundle again).
    train(Variant::Fame, &TrainConfig { iterations: 2, ..run }, &out, false).unwrap();
    let iterations: Vec<u64> = metrics_rows(&out).iter().map(|r| r["iteration"].as_u64().unwrap()).collect();
    assert_eq!(iterations, vec![1, 2]);

    // A dataset put beside a bundle's manifest (here that run's, saved at its iteration 2) is
    // gone on with: no refill, updates from the first iteration.
    let with_data = tmp("bundle_with_dataset");
    std::fs::create_dir_all(&with_data).unwrap();
    for file in std::fs::read_dir(&bundle).unwrap() {
        let file = file.unwrap();
        std::fs::copy(file.path(), with_data.join(file.file_name())).unwrap();
    }
    std::fs::copy(out.join("dataset.bin"), with_data.join("dataset.bin")).unwrap();
    let saved = metrics_rows(&out)[1]["distill"]["dataset_samples"].as_u64().unwrap();
    let on = tmp("bundle_dataset_distill");
    train(Variant::Fame, &TrainConfig { init_from: Some(with_data), ..small_distillation(1) }, &on, false).unwrap();
    let row = &metrics_rows(&on)[0];
    let d = |f: &str| row["distill"][f].as_u64().unwrap();
    assert_eq!(d("dataset_samples"), saved + 48 - d("unrecoverable_rows") - d("dropped_rows"));
    assert!(row["distill"]["imitation_loss"].as_f64().unwrap() > 0.0, "it updates from its first iteration");
}

/// The critic's warm-up trains at its own rate where one is set (a fresh critic, under a gentle
/// fine-tuning rate): one critic-only iteration moves the critic's weights by about that rate
/// (Adam's steps are the rate in size), and the actor not at all.
#[test]
fn the_critic_warm_up_trains_at_its_own_rate() {
    use fame::train::ppo::PpoConfig;
    use fame::train::run::Recipe;
    let source = tmp("warmup_rate_source");
    train(Variant::Base, &small_distillation(1), &source, false).unwrap();
    let weights = |dir: &std::path::Path, name: &str| {
        let t = candle_core::safetensors::load(dir.join("checkpoint.safetensors"), &candle_core::Device::Cpu).unwrap();
        t[name].flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    let moved = |dir: &std::path::Path, name: &str| {
        weights(&source, name).iter().zip(weights(dir, name)).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max)
    };
    let run = |name: &str, warmup_rate: Option<f64>| {
        let out = tmp(name);
        let config = TrainConfig {
            recipe: Recipe::Ppo,
            num_envs: 4,
            steps_per_env: 12,
            iterations: 2,
            checkpoint_every: 1,
            init_from: Some(source.clone()),
            ppo: PpoConfig {
                learning_rate: 1e-6,
                adaptive_lr: false,
                critic_warmup_iterations: 1,
                critic_warmup_learning_rate: warmup_rate,
                ..Default::default()
            },
            ..Default::default()
        };
        train(Variant::Base, &config, &out, false).unwrap();
        let logged = metrics_rows(&out).last().unwrap()["learning_rate"].as_f64().unwrap();
        assert_eq!(logged, warmup_rate.unwrap_or(1e-6), "the log shows the rate the warm-up trained at");
        (moved(&out, "critic.layer1.weight"), moved(&out, "head.layer1.weight"))
    };
    let (gentle, actor_gentle) = run("warmup_rate_none", None);
    let (warm, actor_warm) = run("warmup_rate_set", Some(1e-3));
    eprintln!("critic moved {gentle:.2e} at the run's rate, {warm:.2e} at the warm-up's");
    // 20 Adam steps: at most about 20 x the rate each way (a few times that for spiky gradients).
    assert!(gentle <= 1e-4 && warm >= 5e-4, "critic moved {gentle:.2e} / {warm:.2e}");
    assert_eq!((actor_gentle, actor_warm), (0.0, 0.0), "the actor is frozen during the warm-up");
}

/// Distilling on from a distilled run (`--init-from`) keeps the pose curriculum where the source
/// left it (the continuation's first iteration trains at the source's last ratio, not at zero)
/// and goes on with the source's dataset.
#[test]
fn distilling_on_from_a_distilled_run_keeps_its_curriculum() {
    let mut config = small_distillation(3);
    // Raised after every iteration, whatever the height reward.
    config.env.curriculum.raise_threshold = -1.0;
    let step = config.env.curriculum.raise_step;
    let source = tmp("distill_on_source");
    train(Variant::BaseCurr, &config, &source, false).unwrap();
    let source_rows = metrics_rows(&source);
    let trained_at: Vec<f64> = source_rows.iter().map(|r| r["curriculum_ratio"].as_f64().unwrap()).collect();
    assert!((trained_at[2] - 2.0 * step).abs() < 1e-9, "the source trained at {trained_at:?}");
    let out = tmp("distill_on");
    let on = TrainConfig { iterations: 4, init_from: Some(source.clone()), ..config };
    train(Variant::BaseCurr, &on, &out, false).unwrap();
    let rows = metrics_rows(&out);
    assert_eq!(rows.len(), 4, "the source's three lines, then the continuation's one");
    let ratio = rows[3]["curriculum_ratio"].as_f64().unwrap();
    assert!(
        (ratio - 3.0 * step).abs() < 1e-9,
        "the continuation trains at {ratio}; the source ended at {}",
        3.0 * step
    );
    // It goes on with the source's dataset too, and updates from its first iteration.
    let d = |row: &serde_json::Value, f: &str| row["distill"][f].as_u64().unwrap();
    let added = 48 - d(&rows[3], "unrecoverable_rows") - d(&rows[3], "dropped_rows");
    assert_eq!(d(&rows[3], "dataset_samples"), d(&source_rows[2], "dataset_samples") + added);
    assert!(rows[3]["distill"]["imitation_loss"].as_f64().unwrap() > 0.0);
}

/// `fame train` killed with SIGKILL at five random moments, rerun each time, loses nothing: it
/// resumes from its last checkpoint (written to temporaries and renamed, so never torn), and
/// the finished run has every iteration's metrics exactly once, in order, with the env-steps of
/// an uninterrupted run, and a bundle that loads.
#[test]
fn training_killed_at_random_moments_resumes_and_loses_nothing() {
    let (out, config) = config_in_fresh_dir(
        "train_sigkill",
        "tiny.toml",
        "num_envs = 4\nsteps_per_env = 6\ncheckpoint_every = 1\nseed = 3\n",
    );
    let iterations = 20;
    let run = || {
        std::process::Command::new(env!("CARGO_BIN_EXE_fame"))
            .args(["train", "--variant", "base", "--iterations", &iterations.to_string(), "--config"])
            .arg(&config)
            .arg("--out")
            .arg(&out)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("fame train")
    };
    // The iteration a resume would start from (a kill between a save's renames leaves the
    // newest state in the previous slot).
    let done = |out: &std::path::Path| {
        ["state.json", "state.prev.json"]
            .iter()
            .filter_map(|name| std::fs::read_to_string(out.join(name)).ok())
            .filter_map(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .filter_map(|s| s["iteration"].as_u64())
            .max()
            .unwrap_or(0)
    };
    // Kill targets at random iterations (a kill lands while that iteration or the next runs),
    // found by watching the checkpoint, not by sleeping: the same on a fast or a loaded machine.
    let mut rng = rand::rngs::StdRng::seed_from_u64(19);
    let mut targets: Vec<u64> = (0..5).map(|_| rng.random_range(1..iterations - 1)).collect();
    targets.sort();
    let mut previous = 0;
    let mut progress = Vec::new();
    for target in &targets {
        let mut child = run();
        let began = std::time::Instant::now();
        while done(&out) < *target && child.try_wait().unwrap().is_none() {
            assert!(began.elapsed() < std::time::Duration::from_secs(120), "no progress to iteration {target}");
            std::thread::sleep(std::time::Duration::from_millis(rng.random_range(1..20)));
        }
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
        let now = done(&out);
        assert!(now >= previous, "the checkpoint went back from {previous} to {now}");
        assert!(now < iterations, "the run finished before the kill at {target}");
        previous = now;
        progress.push(now);
    }
    let kills = progress.len();
    // Killed in the middle of the run: the checkpoint moved between kills.
    let mut distinct = progress.clone();
    distinct.dedup();
    assert!(distinct.len() >= 3, "checkpoints at the kills: {progress:?}");
    let status = run().wait().unwrap();
    assert!(status.success());
    let rows = metrics_rows(&out);
    let seen: Vec<u64> = rows.iter().map(|r| r["iteration"].as_u64().unwrap()).collect();
    assert_eq!(seen, (1..=iterations).collect::<Vec<_>>(), "every iteration once, in order");
    assert_eq!(rows.last().unwrap()["env_steps"], iterations * 4 * 6);
    PolicyBundle::load(&out.join("bundle")).unwrap();
    println!("killed {kills} times (checkpoints then: {progress:?}); resumed to iteration {iterations}");
}
