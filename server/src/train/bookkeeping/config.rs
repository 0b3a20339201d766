//! What a run is made of: [`TrainConfig`] (both recipes' settings, distillation's among them), its
//! loading from TOML, and the manifest a run trains and exports.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::policy::onnx_writer::HistoryOrder;
use crate::policy::{Manifest, Variant};
use crate::train::env::EnvConfig;
use crate::train::ppo::PpoConfig;

/// Everything a run is made of; every default is the paper's value or, where the paper gives
/// none, the choice documented in `assets/train.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    /// Environments run in parallel.
    pub num_envs: usize,
    /// Control steps each environment runs per iteration (the rollout's length).
    pub steps_per_env: usize,
    /// Iterations of the whole run (a resumed run counts on from its checkpoint).
    pub iterations: usize,
    /// Seed of the environments and the networks' initialisation.
    pub seed: u64,
    /// Environment threads; 0 = all cores.
    pub threads: usize,
    /// Iterations between checkpoints (the last iteration always writes one).
    pub checkpoint_every: usize,
    /// Also keep every checkpoint's bundle, in `bundles/iteration-NNNNN/`, for choosing among
    /// them on a validation set afterwards (a distilled student's closed-loop level moves from
    /// one checkpoint to the next far more than its loss says).
    pub keep_bundles: bool,
    /// Where the newest step sits in the flattened observation history (written to the manifest).
    pub history_order: HistoryOrder,
    /// FAME: the scale of the hand forces in the encoder's input (written to the manifest).
    /// Not in the paper: 0.05 per N brings the evaluation's forces (up to 41 N) to the joint
    /// angles' range of about +-2.
    pub encoder_force_scale: f64,
    /// Start a new run from this run folder's checkpoint (and continue its iteration count):
    /// Base+Curr and FAME fine-tune the trained Base. Layers that FAME widens by z keep Base's
    /// weights with zero weights for z, so the run starts from exactly Base's policy. A policy
    /// bundle's folder (no checkpoint) starts the run at iteration 0 from the bundle's actor and
    /// encoder ([`super::warm_start_from_bundle`]).
    pub init_from: Option<PathBuf>,
    /// How the policy learns: PPO from the paper's reward (the paper's recipe), or distillation
    /// from the force-aware expert (DAgger, `train::distill`).
    pub recipe: Recipe,
    /// The environment: episodes, randomization, curriculum, noise and reward.
    pub env: EnvConfig,
    /// The PPO recipe's settings (`[ppo]`).
    pub ppo: PpoConfig,
    /// The distillation recipe's settings (`[distill]`).
    pub distill: DistillConfig,
}

/// How a run trains the policy.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Recipe {
    /// PPO from the paper's reward (the paper's recipe).
    #[default]
    Ppo,
    /// Distillation from the force-aware model-based expert (DAgger).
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

/// Distillation's settings (`[distill]`, read by the distillation runner, `train::distill`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DistillConfig {
    /// β (the expert's share of the actions) falls linearly from 1 to 0 over these iterations.
    pub beta_decay_iterations: usize,
    /// Capacity of the aggregated dataset, samples (the oldest go first beyond it).
    pub dataset_samples: usize,
    /// Gradient steps per iteration, and the minibatch of each (drawn from the whole dataset).
    pub updates_per_iteration: usize,
    /// Samples per minibatch.
    pub minibatch: usize,
    /// The learning rate falls linearly from `learning_rate` at the run's first iteration to
    /// `learning_rate * final_learning_rate_ratio` at its last (a run extended with a larger
    /// iteration count follows the new count: its rate steps back up).
    pub learning_rate: f64,
    /// The last iteration's learning rate over `learning_rate`.
    pub final_learning_rate_ratio: f64,
    /// Gradients are scaled down to this global L2 norm.
    pub max_grad_norm: f64,
    /// Gaussian noise on the student's executed action (raw action units): a little, so that
    /// the dataset also holds states just beside the student's path.
    pub student_noise_std: f64,
    /// Weight of the mirrored samples (the left-right mirror of each state with the mirror of
    /// its label): the paper's symmetry, as data.
    pub symmetry_coef: f64,
    /// Label with a memoryless expert (`ForceBalanceConfig::memoryless`): its labels are then a
    /// function of the state the student observes (an experiment; off).
    pub expert_memoryless: bool,
    /// HIM's velocity regression and swapped-prediction losses, as in PPO.
    pub estimator_coef: f64,
    /// Weight of HIM's swapped-prediction loss.
    pub swap_coef: f64,
    /// Bundles export an exponential moving average of the student's weights, updated after
    /// each iteration's gradient steps with this decay (0: off, the last weights; 0.96: about
    /// the last 25 iterations). The student that acts and the checkpoint keep the trained
    /// weights.
    pub weight_average_decay: f64,
    /// Keep the aggregated dataset with each checkpoint (`dataset.bin` in the run folder, written
    /// whole and renamed; ~650 MB at 400,000 samples), so that a resumed run, or one started from
    /// this run with `--init-from`, goes on with it. Off (or the file missing, torn or of another
    /// iteration): the run refills an empty dataset from the current student first (see
    /// `distill::REFILL_ITERATIONS`), and its first updates fit a few thousand fresh samples only.
    pub checkpoint_dataset: bool,
    /// Falls weigh more: when an episode ends in a fall, the dataset rows of its last
    /// `fall_replay_steps` control steps (the states that led to it, each with the expert's
    /// correction) are pushed `fall_replay_copies` more times. Not in DAgger (0: off): the states
    /// where the student goes wrong are a small share of what it visits, and the uniform draw of
    /// the minibatches weighs them by that share.
    pub fall_replay_steps: usize,
    /// Extra copies of each of those rows.
    pub fall_replay_copies: usize,
    /// Onsets weigh more: a row whose state is within `onset_replay_s` of its episode's latest
    /// onset (the episode's start, where every evaluation trial meets its loads and pose; with
    /// `onset_replay_force_steps` also each hand's force redrawn) is pushed `onset_replay_copies`
    /// more times: the evaluation's falls come in a trial's first 3 s (0: off). An episode may last
    /// 20 s, but the students' end sooner (3.1 s on average under the randomization), so most rows
    /// already lie near a start (measured 78 %: results/experiments-2026-12-22c/README.md).
    pub onset_replay_s: f64,
    /// Extra copies of each row near an onset.
    pub onset_replay_copies: usize,
    /// Also count each hand's force redraw as an onset.
    pub onset_replay_force_steps: bool,
}

impl Default for DistillConfig {
    fn default() -> Self {
        DistillConfig {
            beta_decay_iterations: 80,
            dataset_samples: 400_000,
            updates_per_iteration: 64,
            minibatch: 256,
            learning_rate: 1e-3,
            final_learning_rate_ratio: 0.1,
            max_grad_norm: 1.0,
            student_noise_std: 0.1,
            symmetry_coef: 0.0,
            expert_memoryless: false,
            estimator_coef: 1.0,
            swap_coef: 1.0,
            weight_average_decay: 0.0,
            checkpoint_dataset: true,
            fall_replay_steps: 0,
            fall_replay_copies: 0,
            onset_replay_s: 0.0,
            onset_replay_copies: 0,
            onset_replay_force_steps: false,
        }
    }
}

impl DistillConfig {
    /// β at (0-based) `iteration`.
    pub fn beta(&self, iteration: usize) -> f64 {
        if self.beta_decay_iterations == 0 {
            return 0.0;
        }
        (1.0 - iteration as f64 / self.beta_decay_iterations as f64).clamp(0.0, 1.0)
    }
}

/// The manifest a run trains and exports.
pub fn run_manifest(variant: Variant, config: &TrainConfig) -> Manifest {
    let mut manifest = Manifest::paper(variant, variant.label(), config.history_order);
    if let Some(e) = &mut manifest.encoder {
        e.force_scale = config.encoder_force_scale;
        e.gate_on_confidence = config.env.confidence_gate;
    }
    manifest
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
            crate::model::JointModel::check_choice(&config.env.joint_model)
                .map_err(|e| anyhow::anyhow!("{}: env.joint_model: {e}", p.display()))?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_falls_linearly_to_zero_and_stays() {
        let d = DistillConfig { beta_decay_iterations: 4, ..Default::default() };
        let betas: Vec<f64> = (0..6).map(|i| d.beta(i)).collect();
        assert_eq!(betas, vec![1.0, 0.75, 0.5, 0.25, 0.0, 0.0]);
        assert_eq!(DistillConfig { beta_decay_iterations: 0, ..Default::default() }.beta(0), 0.0);
    }
}
