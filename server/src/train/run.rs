//! `fame train`: the training loop with checkpoints and resume, the metrics log, the training
//! curve, and the export of the policy bundle.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::distill::DistillConfig;
use super::env::{EnvConfig, VecEnv};
use super::mirror::VectorMirror;
use super::nets::ActorCritic;
use super::ppo::{Ppo, PpoConfig, Rollout};
use crate::policy::manifest::EncoderSpec;
use crate::policy::onnx_writer::{HistoryOrder, him_actor_graph, mlp_graph};
use crate::policy::{ActorSpec, onnx_weights};
use crate::policy::{Manifest, Variant, write_bundle};

/// Everything a run is made of; every default is the paper's value or, where the paper gives
/// none, the choice documented in `assets/train.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    pub num_envs: usize,
    pub steps_per_env: usize,
    pub iterations: usize,
    pub seed: u64,
    /// Environment threads; 0 = all cores.
    pub threads: usize,
    pub checkpoint_every: usize,
    /// Also keep every checkpoint's bundle, in `bundles/iteration-NNNNN/`, for choosing among
    /// them on a validation set afterwards (a distilled student's closed-loop level moves from
    /// one checkpoint to the next far more than its loss says).
    pub keep_bundles: bool,
    pub history_order: HistoryOrder,
    /// FAME: the scale of the hand forces in the encoder's input (written to the manifest).
    /// Not in the paper: 0.05 per N brings the evaluation's forces (up to 41 N) to the joint
    /// angles' range of about +-2.
    pub encoder_force_scale: f64,
    /// Start a new run from this run folder's checkpoint (and continue its iteration count):
    /// Base+Curr and FAME fine-tune the trained Base. Layers that FAME widens by z keep Base's
    /// weights with zero weights for z, so the run starts from exactly Base's policy. A policy
    /// bundle's folder (no checkpoint) starts the run at iteration 0 from the bundle's actor and
    /// encoder ([`warm_start_from_bundle`]).
    pub init_from: Option<PathBuf>,
    /// How the policy learns: PPO from the paper's reward (the paper's recipe), or distillation
    /// from the force-aware expert (DAgger, [`super::distill`]).
    pub recipe: Recipe,
    pub env: EnvConfig,
    pub ppo: PpoConfig,
    pub distill: DistillConfig,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Recipe {
    #[default]
    Ppo,
    Distill,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            num_envs: 64,
            steps_per_env: 24,
            iterations: 3000,
            seed: 1,
            threads: 0,
            checkpoint_every: 25,
            keep_bundles: false,
            history_order: HistoryOrder::NewestFirst,
            encoder_force_scale: 0.05,
            init_from: None,
            recipe: Recipe::Ppo,
            env: EnvConfig::default(),
            ppo: PpoConfig::default(),
            distill: DistillConfig::default(),
        }
    }
}

/// One line of `metrics.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IterationMetrics {
    pub iteration: usize,
    pub env_steps: u64,
    pub wall_s: f64,
    pub env_steps_per_s: f64,
    /// Time spent collecting the rollout and in the PPO update, s.
    #[serde(default)]
    pub rollout_s: f64,
    #[serde(default)]
    pub update_s: f64,
    pub mean_reward: f64,
    /// Over the episodes that ended in this iteration (none may have).
    pub mean_episode_length: Option<f64>,
    pub mean_episode_return: Option<f64>,
    pub episodes: usize,
    pub reward_terms: Vec<(String, f64)>,
    /// Losses, KL, learning rate and noise of the PPO update (flattened into the same line).
    #[serde(flatten)]
    pub update: super::ppo::UpdateStats,
    /// The pose curriculum's ρ_a during this iteration.
    #[serde(default)]
    pub curriculum_ratio: f64,
    /// Distillation's figures (β, the student's gap to the expert, the imitation loss).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distill: Option<super::distill::DistillStats>,
}

/// A run's progress (`state.json`, beside the checkpoint).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct RunState {
    pub iteration: usize,
    pub env_steps: u64,
    pub wall_s: f64,
    pub learning_rate: f64,
    /// The pose curriculum's ρ_a.
    #[serde(default)]
    pub curriculum_ratio: f64,
    /// The iteration this run started at (a warm start's source iteration, else 0): fine-tuning's
    /// phases count from it.
    #[serde(default)]
    pub run_start_iteration: usize,
    /// CRC-32 of the checkpoint file written with this state: a resume takes only a checkpoint
    /// that matches (absent in runs from before it: then the checkpoint only has to load).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_crc32: Option<u32>,
}

/// What one iteration's steps did, for its metrics line: the episodes that ended and the reward
/// terms (both recipes). Episode returns run on across iterations (`EpisodeTally::returns`).
pub(super) struct EpisodeTally {
    /// The running return of each environment's episode.
    returns: Vec<f64>,
    lengths: Vec<f64>,
    finished_returns: Vec<f64>,
    term_sums: Vec<(String, f64)>,
    logged_reward: f64,
}

impl EpisodeTally {
    pub(super) fn new(envs: usize) -> EpisodeTally {
        EpisodeTally {
            returns: vec![0.0; envs],
            lengths: Vec::new(),
            finished_returns: Vec::new(),
            term_sums: Vec::new(),
            logged_reward: 0.0,
        }
    }

    /// Environment `k`'s step; `logged_reward` is what the iteration's mean reward counts for it
    /// (PPO: with the time-out's bootstrap).
    pub(super) fn record(&mut self, k: usize, step: &super::env::Step, logged_reward: f64) {
        self.returns[k] += step.reward;
        self.logged_reward += logged_reward;
        if step.done {
            self.lengths.push(step.episode_length as f64);
            self.finished_returns.push(self.returns[k]);
            self.returns[k] = 0.0;
        }
        if self.term_sums.is_empty() {
            self.term_sums = step.terms.iter().map(|(t, _)| (t.to_string(), 0.0)).collect();
        }
        for (sum, (_, v)) in self.term_sums.iter_mut().zip(&step.terms) {
            sum.1 += v;
        }
    }

    /// Closes an iteration of `samples` steps that took `wall_s` (`rollout_s` of it collecting):
    /// advances the run's state, builds the metrics line, applies the curriculum's raise rule to
    /// the state and the environments, and clears the iteration's figures.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn close_iteration(
        &mut self,
        state: &mut RunState,
        venv: &mut VecEnv,
        curriculum: &super::curriculum::CurriculumConfig,
        samples: usize,
        (wall_s, rollout_s): (f64, f64),
        learning_rate: f64,
        update: super::ppo::UpdateStats,
        distill: Option<super::distill::DistillStats>,
    ) -> IterationMetrics {
        state.iteration += 1;
        state.env_steps += samples as u64;
        state.wall_s += wall_s;
        state.learning_rate = learning_rate;
        let mean = |v: &[f64]| if v.is_empty() { None } else { Some(v.iter().sum::<f64>() / v.len() as f64) };
        let metrics = IterationMetrics {
            iteration: state.iteration,
            env_steps: state.env_steps,
            wall_s: state.wall_s,
            env_steps_per_s: samples as f64 / wall_s,
            rollout_s,
            update_s: wall_s - rollout_s,
            mean_reward: self.logged_reward / samples as f64,
            mean_episode_length: mean(&self.lengths),
            mean_episode_return: mean(&self.finished_returns),
            episodes: self.lengths.len(),
            reward_terms: std::mem::take(&mut self.term_sums)
                .into_iter()
                .map(|(t, s)| (t, s / samples as f64))
                .collect(),
            update,
            curriculum_ratio: state.curriculum_ratio,
            distill,
        };
        self.lengths.clear();
        self.finished_returns.clear();
        self.logged_reward = 0.0;
        // The curriculum's raise rule on this iteration's mean height-tracking reward.
        if let Some((_, height)) = metrics.reward_terms.iter().find(|(t, _)| t == "base_height") {
            state.curriculum_ratio = super::curriculum::next_ratio(state.curriculum_ratio, *height, curriculum);
            for env in &mut venv.envs {
                env.curriculum_ratio = state.curriculum_ratio;
            }
        }
        metrics
    }
}

/// The mirrors for the symmetry loss: the proprioceptive history and, for FAME, the encoder's
/// input history (the mirrored z is recomputed from the mirrored input).
fn mirrors(manifest: &Manifest) -> (VectorMirror, Option<VectorMirror>) {
    let obs = VectorMirror::paper_step().repeated(manifest.observation.history_length);
    let encoder = manifest.encoder.as_ref().map(|e| VectorMirror::encoder_input().repeated(e.latent_history));
    (obs, encoder)
}

/// Writes the bundle of the current networks to `dir`: the actor graph (estimator + head) and,
/// for FAME, the context encoder.
pub fn export_bundle(
    nets: &ActorCritic,
    manifest: &Manifest,
    dir: &Path,
    notes: serde_json::Value,
) -> anyhow::Result<()> {
    let estimator = nets.estimator.to_mlp()?;
    let head = nets.head.to_mlp()?;
    let actor = him_actor_graph(
        &estimator,
        &head,
        manifest.step_size(),
        manifest.observation.history_length,
        manifest.observation.history_order,
        "HIM actor trained by fame train",
    );
    let mut graphs = vec![("actor.onnx", actor)];
    if let (Some(spec), Some(encoder)) = (&manifest.encoder, &nets.encoder) {
        let graph = mlp_graph(&encoder.to_mlp()?, &spec.input, &spec.output, "upper-body context encoder mu");
        graphs.push((spec.file.as_str(), graph));
    }
    let annotated = Manifest { notes, ..manifest.clone() };
    write_bundle(dir, &annotated, &graphs)?;
    Ok(())
}

/// The manifest a run trains and exports.
pub fn run_manifest(variant: Variant, config: &TrainConfig) -> Manifest {
    let mut manifest = Manifest::paper(variant, variant.label(), config.history_order);
    if let Some(e) = &mut manifest.encoder {
        e.force_scale = config.encoder_force_scale;
    }
    manifest
}

/// What every environment shows the networks at one step (FAME's encoder inputs are empty
/// rows for the other variants).
struct Observations {
    obs: Vec<Vec<f32>>,
    critic_obs: Vec<Vec<f32>>,
    encoder_obs: Vec<Vec<f32>>,
}

impl Observations {
    fn of(venv: &VecEnv) -> Observations {
        Observations {
            obs: venv.envs.iter().map(|e| e.actor_obs.clone()).collect(),
            critic_obs: venv.envs.iter().map(|e| e.critic_obs.clone()).collect(),
            encoder_obs: venv.envs.iter().map(|e| e.encoder_obs().to_vec()).collect(),
        }
    }
}

/// Runs (or resumes) training into `out`; exports the bundle to `out/bundle` at every checkpoint.
pub fn train(variant: Variant, config: &TrainConfig, out: &Path, progress: bool) -> anyhow::Result<()> {
    let mut config = config.clone();
    if variant != Variant::Base {
        // Base+Curr and FAME: the pose curriculum, and the hand forces (which FAME's encoder
        // sees); Base+Curr meets the same forces, so that the ablation isolates the encoder.
        config.env.curriculum.enabled = true;
        config.env.hand_forces.enabled = true;
    }
    let config = &config;
    std::fs::create_dir_all(out)?;
    let manifest = run_manifest(variant, config);
    let threads = if config.threads == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        config.threads
    };
    let mut venv = VecEnv::new(&manifest, &config.env, config.num_envs, config.seed, threads);
    let nets = ActorCritic::new(&manifest, venv.envs[0].critic_size(), config.ppo.init_noise_std, config.seed)?;
    nets.scale_action_layer(config.ppo.action_init_scale)?;
    let (obs_mirror, encoder_mirror) = mirrors(&manifest);
    let mut ppo = Ppo::new(config.ppo.clone(), &nets, obs_mirror, encoder_mirror)?;
    let mut state = RunState { learning_rate: config.ppo.learning_rate, ..Default::default() };
    if let Some((checkpoint, saved)) = intact_checkpoint(out)? {
        load_checkpoint(&nets, &checkpoint)?;
        state = saved;
        ppo.learning_rate = state.learning_rate;
        for env in &mut venv.envs {
            env.curriculum_ratio = state.curriculum_ratio;
        }
        // Iterations logged after the last checkpoint are run again: drop their lines.
        copy_metrics_up_to(&out.join("metrics.jsonl"), &out.join("metrics.jsonl"), state.iteration)?;
        eprintln!("resuming from iteration {} ({} env-steps)", state.iteration, state.env_steps);
    } else if let Some(source) = config.init_from.as_deref().filter(|s| is_bundle_without_checkpoint(s)) {
        warm_start_from_bundle(&nets, &manifest, source)?;
        // A bundle is a trained policy: it goes on at the curriculum's full range (a distilled
        // student's ended there), from iteration 0 of this run with this configuration's
        // learning rate and action noise (a bundle carries neither).
        state.curriculum_ratio = if config.env.curriculum.enabled { 1.0 } else { 0.0 };
        for env in &mut venv.envs {
            env.curriculum_ratio = state.curriculum_ratio;
        }
        eprintln!(
            "starting from the bundle {} (its actor and encoder; the critic and HIM's target fresh)",
            source.display()
        );
    } else if let Some(source) = &config.init_from {
        state = warm_start(&nets, source, out)?;
        state.run_start_iteration = state.iteration;
        ppo.learning_rate = state.learning_rate;
        let from_distilled = source_recipe(source) == Some(Recipe::Distill);
        // Distillation trains no action noise and no learning-rate schedule: a PPO run from a
        // distilled policy starts both at its own configuration's values.
        if config.recipe == Recipe::Ppo && from_distilled {
            let actions = nets.log_std.as_tensor().dims1()?;
            let log_std = vec![config.ppo.init_noise_std.ln() as f32; actions];
            nets.log_std.set(&candle_core::Tensor::from_vec(log_std, actions, &nets.device)?)?;
            ppo.learning_rate = config.ppo.learning_rate;
            state.learning_rate = config.ppo.learning_rate;
        }
        // A distilled student already met its curriculum: fine-tuning or distilling on goes on
        // from there. (Restarted at zero, a continued distillation spent its first hundred
        // iterations on near-nominal poses and lost its posed stance: C3 65 -> 0-31 % on
        // validation.) A run from a PPO-trained Base starts the curriculum afresh, as the
        // paper's Base+Curr and FAME do.
        if from_distilled {
            state.curriculum_ratio = source_state(source)?.curriculum_ratio;
            for env in &mut venv.envs {
                env.curriculum_ratio = state.curriculum_ratio;
            }
        }
        eprintln!(
            "starting from {} at iteration {} ({} env-steps)",
            source.display(),
            state.iteration,
            state.env_steps
        );
    }
    std::fs::write(out.join("config.json"), serde_json::to_string_pretty(config)?)?;
    let mut metrics_file = std::fs::OpenOptions::new().create(true).append(true).open(out.join("metrics.jsonl"))?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(config.seed ^ state.iteration as u64);
    let bar = progress.then(|| {
        let bar = indicatif::ProgressBar::new(config.iterations as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} iterations  ETA {eta}  {msg}")
                .expect("template"),
        );
        bar.set_position(state.iteration as u64);
        bar
    });
    let n = venv.len();
    let fame = nets.encoder.is_some();
    let mut tally = EpisodeTally::new(n);
    let gamma = config.ppo.gamma;
    let already_done = state.iteration >= config.iterations;
    if config.recipe == Recipe::Distill {
        super::distill::run(
            config,
            out,
            &mut venv,
            &nets,
            mirrors(&manifest),
            &mut state,
            |state, metrics, average| {
                writeln!(metrics_file, "{}", serde_json::to_string(metrics)?)?;
                metrics_file.flush()?;
                checkpoint_if_due(&nets, state, config, &manifest, out, threads, average)
            },
            bar.as_ref(),
        )?;
    }
    // Fine-tuning with an expert term: the environments label every state with force_balance.
    let with_expert = config.recipe == Recipe::Ppo && config.ppo.expert_coef > 0.0;
    if with_expert {
        for env in &mut venv.envs {
            env.enable_expert(false);
        }
    }
    while config.recipe == Recipe::Ppo && state.iteration < config.iterations {
        let start = Instant::now();
        let std: Vec<f32> = nets.std()?.to_vec1::<f32>()?;
        let mut rollout = Rollout { envs: n, noise_std: std.clone(), ..Default::default() };
        for _ in 0..config.steps_per_env {
            let Observations { obs, critic_obs, encoder_obs } = Observations::of(&venv);
            let encoder_t = if fame { Some(nets.tensor(&encoder_obs)?) } else { None };
            let (means, _, z) = nets.actor(&nets.tensor(&obs)?, encoder_t.as_ref())?;
            let means = means.detach();
            let values = nets.value(&nets.tensor(&critic_obs)?, z.as_ref())?.detach().to_vec1::<f32>()?;
            let mean_rows = means.to_vec2::<f32>()?;
            let actions: Vec<Vec<f32>> = mean_rows
                .iter()
                .map(|m| {
                    m.iter()
                        .zip(&std)
                        .map(|(mu, s)| {
                            let e: f32 = StandardNormal.sample(&mut rng);
                            mu + s * e
                        })
                        .collect()
                })
                .collect();
            let log_probs = nets.log_prob(&means, &nets.tensor(&actions)?)?.to_vec1::<f32>()?;
            let velocities: Vec<[f32; 3]> = venv.envs.iter().map(|e| e.base_linvel).collect();
            let labels: Vec<Vec<f32>> =
                if with_expert { venv.envs.iter().map(|e| e.expert_action.clone()).collect() } else { Vec::new() };
            let steps = venv.step(&actions);
            for (k, s) in steps.iter().enumerate() {
                // Time-outs are not failures: bootstrap with the value of the state.
                let reward = s.reward + if s.timeout { gamma * values[k] as f64 } else { 0.0 };
                // The mean reward logs what the rollout stores (f32, with the bootstrap).
                tally.record(k, s, reward as f32 as f64);
                rollout.rewards.push(reward as f32);
                rollout.dones.push(s.done);
            }
            rollout.actor_obs.extend(obs);
            rollout.critic_obs.extend(critic_obs);
            rollout.actions.extend(actions);
            rollout.log_probs.extend(log_probs);
            rollout.values.extend(values);
            rollout.means.extend(mean_rows);
            rollout.velocity_targets.extend(velocities);
            if with_expert {
                rollout.expert_labels.extend(labels);
            }
            rollout.next_step_obs.extend(venv.envs.iter().map(|e| e.newest_step().to_vec()));
            if fame {
                rollout.encoder_obs.extend(encoder_obs);
                rollout.next_step_encoder.extend(venv.envs.iter().map(|e| e.newest_encoder_input().to_vec()));
            }
        }
        let rollout_s = start.elapsed().as_secs_f64();
        let Observations { obs, critic_obs, encoder_obs } = Observations::of(&venv);
        let z = if fame { nets.actor_input(&nets.tensor(&obs)?, Some(&nets.tensor(&encoder_obs)?))?.1 } else { None };
        let last_values = nets.value(&nets.tensor(&critic_obs)?, z.as_ref())?.detach().to_vec1::<f32>()?;
        let phase = config.ppo.phase(state.iteration - state.run_start_iteration);
        let stats = ppo.update(&nets, &rollout, &last_values, phase, &mut rng)?;
        let samples = rollout.len();
        let wall = start.elapsed().as_secs_f64();
        let metrics = tally.close_iteration(
            &mut state,
            &mut venv,
            &config.env.curriculum,
            samples,
            (wall, rollout_s),
            ppo.learning_rate,
            stats,
            None,
        );
        writeln!(metrics_file, "{}", serde_json::to_string(&metrics)?)?;
        metrics_file.flush()?;
        if let Some(bar) = &bar {
            bar.set_position(state.iteration as u64);
            bar.set_message(format!(
                "reward {:.3}  episode {:.0} steps  {:.0} steps/s",
                metrics.mean_reward,
                metrics.mean_episode_length.unwrap_or(f64::NAN),
                metrics.env_steps_per_s
            ));
        }
        checkpoint_if_due(&nets, &state, config, &manifest, out, threads, None)?;
    }
    if let Some(bar) = bar {
        bar.finish();
    }
    // With nothing left to run the curve is still redrawn from the log (the loop draws it at
    // every checkpoint otherwise, the last iteration included).
    if already_done && let Err(e) = plot_curve(&out.join("metrics.jsonl"), &out.join("curve.png")) {
        eprintln!("curve skipped: {e}");
    }
    Ok(())
}

/// Whether the iteration `state` just finished ends with a checkpoint: at the interval and at the
/// last iteration.
pub(super) fn checkpoint_due(state: &RunState, config: &TrainConfig) -> bool {
    state.iteration.is_multiple_of(config.checkpoint_every.max(1)) || state.iteration == config.iterations
}

/// At the checkpoint interval and at the last iteration: the checkpoint (the trained weights),
/// the bundle (the weight average's, when one is kept) and the curve.
fn checkpoint_if_due(
    nets: &ActorCritic,
    state: &RunState,
    config: &TrainConfig,
    manifest: &Manifest,
    out: &Path,
    threads: usize,
    average: Option<&super::nets::WeightAverage>,
) -> anyhow::Result<()> {
    if !checkpoint_due(state, config) {
        return Ok(());
    }
    save(nets, state, out)?;
    let notes = serde_json::json!({
        "trained_by": "fame train",
        "recipe": config.recipe,
        "iterations": state.iteration,
        "env_steps": state.env_steps,
        "wall_s": state.wall_s,
        "machine": format!("{} cores", threads),
        // Iterations, env-steps and wall time count from the start of that run.
        "started_from": config.init_from.as_ref().map(|p| p.display().to_string()),
        "weights": if average.is_some() { "moving average" } else { "last" },
    });
    let export = || -> anyhow::Result<()> {
        if config.keep_bundles {
            let kept = out.join("bundles").join(format!("iteration-{:05}", state.iteration));
            export_bundle(nets, manifest, &kept, notes.clone())?;
        }
        export_bundle(nets, manifest, &out.join("bundle"), notes.clone())
    };
    match average {
        Some(average) => average.with_averaged(export)?,
        None => export()?,
    }
    if let Err(e) = plot_curve(&out.join("metrics.jsonl"), &out.join("curve.png")) {
        eprintln!("curve skipped: {e}");
    }
    Ok(())
}

/// Whether `source` is a policy bundle (a folder with `manifest.json`) rather than a run folder
/// with a checkpoint.
fn is_bundle_without_checkpoint(source: &Path) -> bool {
    source.join("manifest.json").is_file() && !CHECKPOINT_FILES.iter().any(|f| source.join(f).is_file())
}

/// Starts a run from a policy bundle in the layout [`export_bundle`] writes (`manifest.json`, the
/// one-graph HIM actor, FAME's encoder): an averaged bundle, a shipped one, or one of this layout
/// from elsewhere. Its estimator, head and encoder weights are set; the critic, HIM's target
/// network and prototypes keep their fresh initial values (a bundle has none). The bundle must be
/// the run's variant with the same observation, action and encoder layout.
pub fn warm_start_from_bundle(nets: &ActorCritic, manifest: &Manifest, bundle: &Path) -> anyhow::Result<()> {
    // Loaded as the runtime loads it: the manifest validated, its graphs read and checked
    // against it and against the robot, so that only a bundle that runs can be trained on.
    let theirs = crate::policy::PolicyBundle::load(bundle)?.manifest;
    anyhow::ensure!(
        theirs.variant == manifest.variant,
        "{}: a `{}` bundle, where the run trains `{}`",
        bundle.display(),
        theirs.variant.label(),
        manifest.variant.label()
    );
    // Everything that decides what the weights mean: the inputs, their scaling, the actions and
    // the gains they act through (the names and notes aside).
    let encoder_layout = |m: &Manifest| m.encoder.clone().map(|e| EncoderSpec { file: String::new(), ..e });
    let layouts = [
        ("observation", theirs.observation == manifest.observation),
        ("action", theirs.action == manifest.action),
        ("encoder (its inputs, force frame and scale, latent)", encoder_layout(&theirs) == encoder_layout(manifest)),
        ("joints", theirs.joints == manifest.joints),
        ("default pose", theirs.default_pose_rad == manifest.default_pose_rad),
        ("gains", theirs.kp == manifest.kp && theirs.kd == manifest.kd),
        ("control rate", theirs.control_rate_hz == manifest.control_rate_hz),
    ];
    if let Some((what, _)) = layouts.iter().find(|(_, same)| !same) {
        anyhow::bail!(
            "{}: its {what} differs from the run's `{}` networks",
            bundle.display(),
            manifest.variant.label()
        );
    }
    let ActorSpec::OneGraph { graph, .. } = &theirs.actor else {
        anyhow::bail!("{}: a two-graph actor cannot be trained on (the run's actor is one graph)", bundle.display());
    };
    let graph = bundle.join(graph);
    let layers = onnx_weights::dense_layers(&graph)?;
    let estimator_layers = nets.estimator.layer_count();
    anyhow::ensure!(
        layers.len() > estimator_layers,
        "{}: {} dense layers, too few for the estimator and the head",
        graph.display(),
        layers.len()
    );
    let encoder = match &theirs.encoder {
        Some(spec) => {
            let file = bundle.join(&spec.file);
            Some((onnx_weights::dense_layers(&file)?, file))
        }
        None => None,
    };
    // Every shape checked before any weight is set: a refused bundle leaves the networks as they were.
    let mut parts = vec![
        ("estimator", &layers[..estimator_layers], graph.clone()),
        ("head", &layers[estimator_layers..], graph.clone()),
    ];
    if let Some((encoder_layers, file)) = &encoder {
        parts.push(("encoder", encoder_layers.as_slice(), file.clone()));
    }
    for (net, part, file) in &parts {
        nets.check_layers(net, part).with_context(|| format!("{}: the {net}", file.display()))?;
    }
    for (net, part, _) in &parts {
        nets.set_layers(net, part)?;
    }
    Ok(())
}

/// Starts a run from another run's checkpoint (see [`TrainConfig::init_from`]): its weights,
/// with FAME's widened first layers embedded; its iteration count, env-steps, wall time and
/// learning rate; its metrics log (so the curve shows the whole history). ρ_a starts at 0 (the
/// caller carries a distilled source's on).
pub fn warm_start(nets: &ActorCritic, source: &Path, out: &Path) -> anyhow::Result<RunState> {
    let (path, mut state) =
        intact_checkpoint(source)?.with_context(|| format!("{}: no checkpoint to start from", source.display()))?;
    let saved =
        candle_core::safetensors::load(&path, &nets.device).with_context(|| format!("loading {}", path.display()))?;
    let o = nets.step_size - nets.latent_size;
    let l = nets.latent_size;
    let data = nets.vars.data().lock().expect("var map");
    for (name, var) in data.iter() {
        let Some(t) = saved.get(name) else { continue };
        if t.dims() == var.dims() {
            var.set(t)?;
            continue;
        }
        // Where the old input column lands: the estimator's history interleaves z after each
        // o; the head, critic and HIM target take z right after o_t.
        let column: Box<dyn Fn(usize) -> usize> = match name.as_str() {
            "estimator.layer0.weight" => Box::new(move |j| (j / o) * (o + l) + j % o),
            "head.layer0.weight" | "critic.layer0.weight" | "him_target.layer0.weight" => {
                Box::new(move |j| if j < o { j } else { j + l })
            }
            _ => anyhow::bail!("{}: `{name}` has shape {:?}, the network {:?}", path.display(), t.dims(), var.dims()),
        };
        let (rows, old_cols) = t.dims2()?;
        let (new_rows, new_cols) = var.dims2()?;
        anyhow::ensure!(
            rows == new_rows && old_cols > 0 && column(old_cols - 1) < new_cols,
            "{}: `{name}` {:?} does not embed in {:?}",
            path.display(),
            t.dims(),
            var.dims()
        );
        let old = t.to_vec2::<f32>()?;
        let mut new = vec![0.0f32; rows * new_cols];
        for (r, row) in old.iter().enumerate() {
            for (j, w) in row.iter().enumerate() {
                new[r * new_cols + column(j)] = *w;
            }
        }
        var.set(&candle_core::Tensor::from_vec(new, (rows, new_cols), &nets.device)?)?;
    }
    drop(data);
    state.curriculum_ratio = 0.0;
    state.checkpoint_crc32 = None;
    copy_metrics_up_to(&source.join("metrics.jsonl"), &out.join("metrics.jsonl"), state.iteration)?;
    Ok(state)
}

/// The state of a run folder's newest intact checkpoint.
fn source_state(source: &Path) -> anyhow::Result<RunState> {
    let (_, state) =
        intact_checkpoint(source)?.with_context(|| format!("{}: no checkpoint to start from", source.display()))?;
    Ok(state)
}

/// The two checkpoints a run folder keeps, each a weights file and its state: the newest and the
/// one before it, so that a torn newest one (a full disk, a crash on a file system that does not
/// order renames after writes, a copy cut short) still leaves a good one to resume from.
const CHECKPOINT_FILES: [&str; 2] = ["checkpoint.safetensors", "checkpoint.prev.safetensors"];
const STATE_FILES: [&str; 2] = ["state.json", "state.prev.json"];

/// The newest intact checkpoint in `run`: the weights file and its state, the pair whose
/// recorded CRC-32 matches (any of the two weights files: a crash between the renames of a save
/// leaves a state beside the other slot's weights). `None` when the folder holds no checkpoint
/// at all; an error naming what was found when it holds only torn ones.
pub fn intact_checkpoint(run: &Path) -> anyhow::Result<Option<(PathBuf, RunState)>> {
    let weights: Vec<(PathBuf, Option<u32>)> = CHECKPOINT_FILES
        .iter()
        .map(|name| run.join(name))
        .filter(|path| path.is_file())
        .map(|path| {
            let crc = std::fs::read(&path).ok().map(|bytes| crc32fast::hash(&bytes));
            (path, crc)
        })
        .collect();
    // (slot, path, state): the slot pairs a state with its own weights where it has no checksum.
    let states: Vec<(usize, PathBuf, Option<RunState>)> = STATE_FILES
        .iter()
        .enumerate()
        .map(|(slot, name)| (slot, run.join(name)))
        .filter(|(_, path)| path.is_file())
        .map(|(slot, path)| {
            let state = std::fs::read_to_string(&path).ok().and_then(|text| serde_json::from_str(&text).ok());
            (slot, path, state)
        })
        .collect();
    if weights.is_empty() && states.is_empty() {
        return Ok(None);
    }
    let mut best: Option<(PathBuf, RunState)> = None;
    for (slot, state_path, state) in &states {
        let slot = *slot;
        let Some(state) = state else {
            eprintln!("{}: unreadable, skipped", state_path.display());
            continue;
        };
        let matching = match state.checkpoint_crc32 {
            Some(crc) => weights.iter().find(|(_, c)| *c == Some(crc)).map(|(p, _)| p.clone()),
            // A run from before the checksum: its own slot's weights, if they load.
            None => {
                let path = run.join(CHECKPOINT_FILES[slot]);
                candle_core::safetensors::load(&path, &candle_core::Device::Cpu).is_ok().then_some(path)
            }
        };
        match matching {
            Some(path) if best.as_ref().is_none_or(|(_, b)| state.iteration > b.iteration) => {
                best = Some((path, state.clone()))
            }
            Some(_) => {}
            None => eprintln!(
                "{}: iteration {}, but no checkpoint file matches its checksum (torn), skipped",
                state_path.display(),
                state.iteration
            ),
        }
    }
    match best {
        Some((path, state)) => {
            if path.file_name() != Some(std::ffi::OsStr::new(CHECKPOINT_FILES[0])) {
                eprintln!("the newest checkpoint is torn: using {} (iteration {})", path.display(), state.iteration);
            }
            Ok(Some((path, state)))
        }
        None => anyhow::bail!(
            "{}: every checkpoint is torn or unreadable ({}); move the folder aside to start afresh",
            run.display(),
            weights
                .iter()
                .map(|(p, _)| p.display().to_string())
                .chain(states.iter().map(|(_, p, _)| p.display().to_string()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The recipe a run folder was trained with (its `config.json`), if it says.
fn source_recipe(source: &Path) -> Option<Recipe> {
    let text = std::fs::read_to_string(source.join("config.json")).ok()?;
    serde_json::from_str::<TrainConfig>(&text).ok().map(|c| c.recipe)
}

/// Writes to `to` the lines of the metrics log `from` up to `iteration` (none if `from` is absent).
fn copy_metrics_up_to(from: &Path, to: &Path, iteration: usize) -> anyhow::Result<()> {
    if let Ok(text) = std::fs::read_to_string(from) {
        let kept: String = text
            .lines()
            .filter(|l| serde_json::from_str::<IterationMetrics>(l).is_ok_and(|m| m.iteration <= iteration))
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(to, kept)?;
    }
    Ok(())
}

/// Loads the checkpoint's tensors into the networks by name. Variables the checkpoint lacks (it
/// predates them: HIM's target encoder and prototypes came later) keep their fresh values, said.
fn load_checkpoint(nets: &ActorCritic, path: &Path) -> anyhow::Result<()> {
    let saved =
        candle_core::safetensors::load(path, &nets.device).with_context(|| format!("loading {}", path.display()))?;
    let data = nets.vars.data().lock().expect("var map");
    let mut fresh = Vec::new();
    for (name, var) in data.iter() {
        match saved.get(name) {
            Some(t) => var.set(t).with_context(|| format!("{}: `{name}` has another shape", path.display()))?,
            None => fresh.push(name.clone()),
        }
    }
    if !fresh.is_empty() {
        fresh.sort();
        eprintln!("{}: not in the checkpoint, starting fresh: {}", path.display(), fresh.join(", "));
    }
    Ok(())
}

fn save(nets: &ActorCritic, state: &RunState, out: &Path) -> anyhow::Result<()> {
    // Both files written whole to temporaries and flushed to the disk first, then the newest
    // checkpoint moved to the previous slot and the temporaries renamed into place (atomic on one
    // file system). The state records the weights' CRC-32, so that whatever a crash or a bad disk
    // leaves, a resume finds a matching pair (see `intact_checkpoint`).
    let tmp = out.join("checkpoint.safetensors.tmp");
    let state_tmp = out.join("state.json.tmp");
    nets.vars.save(&tmp)?;
    let crc = crc32fast::hash(&std::fs::read(&tmp)?);
    std::fs::File::open(&tmp)?.sync_all()?;
    let state = RunState { checkpoint_crc32: Some(crc), ..state.clone() };
    let mut file = std::fs::File::create(&state_tmp)?;
    file.write_all(serde_json::to_string_pretty(&state)?.as_bytes())?;
    file.sync_all()?;
    // The newest pair moves to the previous slot only when it is intact: a torn newest (or the
    // weights of a save cut before its state was renamed) is dropped, and the good previous
    // pair stays where it is.
    let newest_intact = std::fs::read_to_string(out.join(STATE_FILES[0]))
        .ok()
        .and_then(|text| serde_json::from_str::<RunState>(&text).ok())
        .and_then(|s| s.checkpoint_crc32)
        .is_some_and(|crc| std::fs::read(out.join(CHECKPOINT_FILES[0])).is_ok_and(|b| crc32fast::hash(&b) == crc));
    for pair in [CHECKPOINT_FILES, STATE_FILES] {
        if out.join(pair[0]).is_file() {
            if newest_intact {
                std::fs::rename(out.join(pair[0]), out.join(pair[1]))?;
            } else {
                std::fs::remove_file(out.join(pair[0]))?;
            }
        }
    }
    std::fs::rename(&tmp, out.join(CHECKPOINT_FILES[0]))?;
    std::fs::rename(&state_tmp, out.join(STATE_FILES[0]))?;
    // The renames themselves reach the disk with the folder.
    std::fs::File::open(out)?.sync_all()?;
    Ok(())
}

/// Mean reward and episode length per iteration (and the curriculum and the distillation's
/// figures where the run has them), as a PNG.
pub fn plot_curve(metrics: &Path, png: &Path) -> Result<(), String> {
    use plotters::prelude::*;
    crate::eval::plots::ensure_font()?;
    let text = std::fs::read_to_string(metrics).map_err(|e| e.to_string())?;
    let rows: Vec<IterationMetrics> = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    if rows.is_empty() {
        return Err("no metrics yet".into());
    }
    let last = rows.last().map_or(1, |r| r.iteration) as f64;
    type Series = Box<dyn Fn(&IterationMetrics) -> f64>;
    let mut series: Vec<(&str, Series)> = vec![
        ("mean reward per step", Box::new(|r| r.mean_reward)),
        ("mean episode length (steps)", Box::new(|r| r.mean_episode_length.unwrap_or(f64::NAN))),
    ];
    // Runs with the pose curriculum also show its ratio.
    if rows.iter().any(|r| r.curriculum_ratio > 0.0) {
        series.push(("curriculum ratio", Box::new(|r| r.curriculum_ratio)));
    }
    // Distillation: the student's gap to the expert on its own states, and β.
    if super::distill::is_distillation(&rows) {
        series.push((
            "student's gap to the expert (log10 MSE)",
            Box::new(|r| r.distill.as_ref().map_or(f64::NAN, |d| d.student_gap.max(1e-6).log10())),
        ));
        series.push(("β (expert's share)", Box::new(|r| r.distill.as_ref().map_or(f64::NAN, |d| d.beta))));
    }
    let root = BitMapBackend::new(png, (500 * series.len() as u32, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((1, series.len()));
    for (panel, (label, pick)) in panels.iter().zip(series) {
        let values: Vec<(f64, f64)> =
            rows.iter().map(|r| (r.iteration as f64, pick(r))).filter(|(_, v)| v.is_finite()).collect();
        let (lo, hi) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, v)| (a.min(*v), b.max(*v)));
        let (lo, hi) = if lo.is_finite() && hi > lo { (lo, hi) } else { (0.0, 1.0) };
        let mut chart = ChartBuilder::on(panel)
            .caption(label, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..last.max(1.0), lo..hi + 1e-9)
            .map_err(|e| e.to_string())?;
        chart.configure_mesh().x_desc("iteration").label_style(("sans-serif", 13)).draw().map_err(|e| e.to_string())?;
        chart.draw_series(LineSeries::new(values, BLUE.stroke_width(2))).map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Where a run writes by default.
pub fn default_out(variant: Variant) -> PathBuf {
    PathBuf::from(format!("runs/{}", variant.label()))
}

/// Loads a TOML config; a missing field takes its default.
pub fn load_config(path: Option<&Path>) -> anyhow::Result<TrainConfig> {
    match path {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let config: TrainConfig = toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
            // Every option has a default, so a misspelt or retired key would be ignored without a
            // word: each key must come back when the parsed configuration is written out again.
            let given: toml::Value = toml::from_str(&text)?;
            let known = toml::Value::try_from(&config)?;
            let mut unknown = Vec::new();
            unknown_keys(&given, &known, "", &mut unknown);
            if !unknown.is_empty() {
                anyhow::bail!("{}: unknown option(s) {}", p.display(), unknown.join(", "));
            }
            Ok(config)
        }
        None => Ok(TrainConfig::default()),
    }
}

/// The dotted paths of the keys of `given` that `known` lacks, tables followed down.
fn unknown_keys(given: &toml::Value, known: &toml::Value, prefix: &str, out: &mut Vec<String>) {
    let (Some(given), Some(known)) = (given.as_table(), known.as_table()) else { return };
    for (key, value) in given {
        let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        match known.get(key) {
            Some(k) => unknown_keys(value, k, &path, out),
            None => out.push(path),
        }
    }
}

/// The networks' actions for `obs` (and FAME's encoder inputs) (for the export test).
pub fn actions_of(
    nets: &ActorCritic,
    obs: &[Vec<f32>],
    encoder_obs: Option<&[Vec<f32>]>,
) -> anyhow::Result<Vec<Vec<f32>>> {
    let encoder = encoder_obs.map(|x| nets.tensor(x)).transpose()?;
    let (means, _, _) = nets.actor(&nets.tensor(obs)?, encoder.as_ref())?;
    Ok(means.to_vec2::<f32>()?)
}
