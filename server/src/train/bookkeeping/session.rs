//! A run in progress, whichever its recipe: what starts it (the environments, the networks, the
//! resume or warm start, the logs), what each finished iteration hands back (its metrics line and,
//! when due, the checkpoint, the bundle and the curve), and what ends it.

use std::path::{Path, PathBuf};

use crate::policy::{Manifest, Variant};
use crate::train::env::VecEnv;
use crate::train::mirror::VectorMirror;
use crate::train::nets::{ActorCritic, WeightAverage};

use super::checkpoint::copy_metrics_up_to;
use super::checkpoint::{
    RunState, checkpoint_due, intact_checkpoint, is_bundle_without_checkpoint, load_checkpoint, save, source_recipe,
    source_state, warm_start, warm_start_from_bundle,
};
use super::config::{Recipe, TrainConfig, run_manifest};
use super::curve::plot_curve;
use super::export::export_bundle;
use super::metrics::MetricsLog;

/// A run between its start and its end: the recipe's loop takes the environments, the networks
/// and the state from here, and logs and checkpoints through [`MetricsLog::record`] and
/// [`checkpoint_if_due`].
pub(in crate::train) struct Session {
    /// The configuration as run (the variant's curriculum and hand forces switched on).
    pub config: TrainConfig,
    pub out: PathBuf,
    pub manifest: Manifest,
    /// Environment threads.
    pub threads: usize,
    pub venv: VecEnv,
    pub nets: ActorCritic,
    pub state: RunState,
    pub log: MetricsLog,
    pub bar: Option<indicatif::ProgressBar>,
    /// Nothing was left to run when it started.
    already_done: bool,
}

/// The mirrors for the symmetry loss: the proprioceptive history and, for FAME, the encoder's
/// input history (the mirrored z is recomputed from the mirrored input).
pub(in crate::train) fn mirrors(manifest: &Manifest) -> (VectorMirror, Option<VectorMirror>) {
    let obs = VectorMirror::paper_step().repeated(manifest.observation.history_length);
    let encoder = manifest.encoder.as_ref().map(|e| VectorMirror::encoder_input().repeated(e.latent_history));
    (obs, encoder)
}

impl Session {
    /// Starts (or resumes) a run into `out`: the variant's configuration, the environments and
    /// the networks, the state from `out`'s checkpoint or from `init_from`, `config.json`, the
    /// metrics log opened for appending, and the progress bar.
    pub fn start(variant: Variant, config: &TrainConfig, out: &Path, progress: bool) -> anyhow::Result<Session> {
        let mut config = config.clone();
        if variant != Variant::Base {
            // Base+Curr and FAME: the pose curriculum, and the hand forces (which FAME's encoder
            // sees); Base+Curr meets the same forces, so that the ablation isolates the encoder.
            config.env.curriculum.enabled = true;
            config.env.hand_forces.enabled = true;
        }
        let owned = config;
        let config = &owned;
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
        let mut state = RunState { learning_rate: config.ppo.learning_rate, ..Default::default() };
        if let Some((checkpoint, saved)) = intact_checkpoint(out)? {
            load_checkpoint(&nets, &checkpoint)?;
            state = saved;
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
            let from_distilled = source_recipe(source) == Some(Recipe::Distill);
            // Distillation trains no action noise and no learning-rate schedule: a PPO run from a
            // distilled policy starts both at its own configuration's values.
            if config.recipe == Recipe::Ppo && from_distilled {
                let actions = nets.log_std.as_tensor().dims1()?;
                let log_std = vec![config.ppo.init_noise_std.ln() as f32; actions];
                nets.log_std.set(&candle_core::Tensor::from_vec(log_std, actions, &nets.device)?)?;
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
        let log = MetricsLog::open(&out.join("metrics.jsonl"))?;
        let bar = progress.then(|| {
            let bar = indicatif::ProgressBar::new(config.iterations as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} iterations  ETA {eta}  {msg}")
                    .expect("template"),
            );
            bar.set_position(state.iteration as u64);
            bar
        });
        let already_done = state.iteration >= config.iterations;
        Ok(Session {
            config: owned,
            out: out.to_path_buf(),
            manifest,
            threads,
            venv,
            nets,
            state,
            log,
            bar,
            already_done,
        })
    }

    /// Ends the run: the progress bar finished and, where nothing was left to run, the curve
    /// redrawn from the log (the recipes' loops draw it at every checkpoint otherwise, the last
    /// iteration included).
    pub fn finish(self) -> anyhow::Result<()> {
        if let Some(bar) = self.bar {
            bar.finish();
        }
        if self.already_done
            && let Err(e) = plot_curve(&self.out.join("metrics.jsonl"), &self.out.join("curve.png"))
        {
            eprintln!("curve skipped: {e}");
        }
        Ok(())
    }
}

/// At the checkpoint interval and at the last iteration: the checkpoint (the trained weights),
/// the bundle (the weight average's, when one is kept) and the curve.
pub(in crate::train) fn checkpoint_if_due(
    nets: &ActorCritic,
    state: &RunState,
    config: &TrainConfig,
    manifest: &Manifest,
    out: &Path,
    threads: usize,
    average: Option<&WeightAverage>,
) -> anyhow::Result<()> {
    if !checkpoint_due(state, config) {
        return Ok(());
    }
    save(nets, state, out)?;
    let notes = serde_json::json!({
        "trained_by": "fame train",
        "recipe": config.recipe,
        "physics": config.env.physics.name(),
        "joint_model": config.env.joint_model,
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
