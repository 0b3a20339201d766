//! A run's progress, saved beside each checkpoint and read by the metrics of each iteration.

use serde::{Deserialize, Serialize};

/// A run's progress (`state.json`, beside the checkpoint).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct RunState {
    /// Iterations done.
    pub iteration: usize,
    /// Environment steps done, over all environments.
    pub env_steps: u64,
    /// Wall time trained, s (over every resume).
    pub wall_s: f64,
    /// The learning rate of the last iteration.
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
