//! What a run logs: one [`IterationMetrics`] line per iteration in `metrics.jsonl` (with
//! distillation's [`DistillStats`] where it has them), gathered by `EpisodeTally` from the
//! environments' steps.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::curriculum::CurriculumConfig;
use crate::train::curriculum::next_ratio;
use crate::train::env::{Step, VecEnv};
use crate::train::ppo::UpdateStats;

use super::state::RunState;

/// One line of `metrics.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// The iteration this line closes (1-based, counted over the whole run).
    pub iteration: usize,
    /// Environment steps so far, over all environments.
    pub env_steps: u64,
    /// Wall time of the run so far, s.
    pub wall_s: f64,
    /// Environment steps per wall second in this iteration.
    pub env_steps_per_s: f64,
    /// Time spent collecting the rollout and in the PPO update, s.
    #[serde(default)]
    pub rollout_s: f64,
    /// Time spent in the update (the rest of the iteration), s.
    #[serde(default)]
    pub update_s: f64,
    /// Mean weighted reward per step in this iteration (PPO: with the time-outs' bootstrap).
    pub mean_reward: f64,
    /// Over the episodes that ended in this iteration (none may have).
    pub mean_episode_length: Option<f64>,
    /// Mean return of those episodes.
    pub mean_episode_return: Option<f64>,
    /// Episodes that ended in this iteration.
    pub episodes: usize,
    /// Each reward term's unweighted value, mean per step in this iteration.
    pub reward_terms: Vec<(String, f64)>,
    /// Losses, KL, learning rate and noise of the PPO update (flattened into the same line).
    #[serde(flatten)]
    pub update: UpdateStats,
    /// The pose curriculum's ρ_a during this iteration.
    #[serde(default)]
    pub curriculum_ratio: f64,
    /// Distillation's figures (β, the student's gap to the expert, the imitation loss).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distill: Option<DistillStats>,
}

/// What a distillation iteration did (in `metrics.jsonl`, beside the shared fields).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct DistillStats {
    /// β: the probability that the expert's action is the one executed.
    pub beta: f64,
    /// Share of the executed actions that were the expert's.
    pub expert_share: f64,
    /// Mean squared difference between the student's mean action and the expert's label over the
    /// states of this rollout (before the update; raw action units): the student's gap.
    pub student_gap: f64,
    /// The regression loss of the update (mean over its minibatches).
    pub imitation_loss: f64,
    /// Samples in the aggregated dataset after this iteration.
    pub dataset_samples: usize,
    /// Rollout rows left out of the dataset for a non-finite value, and gradient steps dropped
    /// for a non-finite gradient (this iteration).
    #[serde(default)]
    pub dropped_rows: usize,
    /// Gradient steps dropped for a non-finite gradient.
    #[serde(default)]
    pub dropped_steps: usize,
    /// Rollout rows of falls in progress, left out of the dataset.
    #[serde(default)]
    pub unrecoverable_rows: usize,
    /// Since the run (re)started: non-finite actions replaced by zero, and non-finite simulator
    /// states that ended an episode.
    #[serde(default)]
    pub nonfinite_actions: usize,
    /// Non-finite simulator states that ended an episode.
    #[serde(default)]
    pub nonfinite_states: usize,
    /// Rows pushed again because their episode fell (`fall_replay_steps`), this iteration.
    #[serde(default)]
    pub replayed_rows: usize,
    /// Rows pushed again for being near an onset (`onset_replay_s`), this iteration.
    #[serde(default)]
    pub onset_rows: usize,
}

/// What one iteration's steps did, for its metrics line: the episodes that ended and the reward
/// terms (both recipes). Episode returns run on across iterations (`EpisodeTally::returns`).
pub(in crate::train) struct EpisodeTally {
    /// The running return of each environment's episode.
    returns: Vec<f64>,
    lengths: Vec<f64>,
    finished_returns: Vec<f64>,
    term_sums: Vec<(String, f64)>,
    logged_reward: f64,
}

impl EpisodeTally {
    pub(in crate::train) fn new(envs: usize) -> EpisodeTally {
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
    pub(in crate::train) fn record(&mut self, k: usize, step: &Step, logged_reward: f64) {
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
    pub(in crate::train) fn close_iteration(
        &mut self,
        state: &mut RunState,
        venv: &mut VecEnv,
        curriculum: &CurriculumConfig,
        samples: usize,
        (wall_s, rollout_s): (f64, f64),
        learning_rate: f64,
        update: UpdateStats,
        distill: Option<DistillStats>,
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
            state.curriculum_ratio = next_ratio(state.curriculum_ratio, *height, curriculum);
            for env in &mut venv.envs {
                env.curriculum_ratio = state.curriculum_ratio;
            }
        }
        metrics
    }
}

/// The open `metrics.jsonl` of a run, appended to line by line.
pub struct MetricsLog(std::fs::File);

impl MetricsLog {
    /// Opens `path` for appending (created if absent).
    pub fn open(path: &Path) -> std::io::Result<MetricsLog> {
        Ok(MetricsLog(std::fs::OpenOptions::new().create(true).append(true).open(path)?))
    }

    /// Appends an iteration's line and flushes it.
    pub fn record(&mut self, metrics: &IterationMetrics) -> anyhow::Result<()> {
        writeln!(self.0, "{}", serde_json::to_string(metrics)?)?;
        self.0.flush()?;
        Ok(())
    }
}

/// Whether a run folder's metrics come from distillation (for the curve).
pub fn is_distillation(rows: &[IterationMetrics]) -> bool {
    rows.iter().any(|r| r.distill.is_some())
}
