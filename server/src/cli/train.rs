//! `fame train`: PPO (or distillation) on the simulated H12, and the process set-up training needs.

use std::path::PathBuf;

use anyhow::Result;

use super::parse_variant;

/// Training runs its tensor operations one thread each and two of them side by side (the PPO
/// update's actor and critic halves, `train::ppo`): at the update's sizes (minibatches of 384,
/// layers of 256-512) candle's own split of an operation over both cores costs more than it
/// gains, and two callers of its shared worker pool take turns (measured: update 1.78 s per
/// iteration with candle's threads, 1.21 s with one thread per operation and two halves). candle
/// and its GEMM read the thread count from RAYON_NUM_THREADS; a user's own setting is kept.
pub fn one_thread_per_tensor_operation() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() && std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: called first thing in main, before this process starts any other thread.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
}

#[allow(clippy::too_many_arguments)]
pub fn run(
    variant: String,
    config: Option<PathBuf>,
    out: Option<PathBuf>,
    iterations: Option<usize>,
    init_from: Option<PathBuf>,
    recipe: Option<String>,
    joint_model: Option<String>,
    physics: Option<fame::sim::Physics>,
) -> Result<()> {
    let variant = parse_variant(&variant)?;
    anyhow::ensure!(
        variant != fame::policy::Variant::Custom,
        "fame train trains the paper's variants: base, base_curr or fame"
    );
    let mut config = fame::train::run::load_config(config.as_deref())?;
    if let Some(recipe) = recipe {
        config.recipe = serde_json::from_value(serde_json::Value::String(recipe.clone()))
            .map_err(|_| anyhow::anyhow!("--recipe {recipe}: expected ppo or distill"))?;
    }
    if let Some(i) = iterations {
        config.iterations = i;
    }
    if init_from.is_some() {
        config.init_from = init_from;
    }
    if let Some(name) = joint_model {
        fame::model::JointModel::check_choice(&name).map_err(|e| anyhow::anyhow!("--joint-model: {e}"))?;
        config.env.joint_model = name;
    }
    if let Some(physics) = physics {
        config.env.physics = physics;
    }
    config.env.physics.require()?;
    let out = out.unwrap_or_else(|| fame::train::run::default_out(variant));
    fame::train::run::train(variant, &config, &out, true)
}
