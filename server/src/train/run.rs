//! `fame train`: the choice between the recipes, above both runners. A run starts and ends in
//! the shared bookkeeping ([`super::bookkeeping`]); in between, the PPO runner
//! ([`super::ppo_runner`]) or the distillation runner ([`super::distill`]) runs its iterations,
//! each handed back to the bookkeeping to log and, when due, checkpoint and export.
//!
//! The bookkeeping's public items are re-exported here, where `fame train`'s callers find them.

use std::path::Path;

pub use super::bookkeeping::{
    IterationMetrics, Recipe, RunState, TrainConfig, actions_of, default_out, export_bundle, intact_checkpoint,
    load_config, plot_curve, run_manifest, warm_start, warm_start_from_bundle,
};
use super::bookkeeping::{Session, checkpoint_if_due, mirrors};
use super::nets::WeightAverage;
use crate::policy::Variant;

/// Runs (or resumes) training into `out`; exports the bundle to `out/bundle` at every checkpoint.
pub fn train(variant: Variant, config: &TrainConfig, out: &Path, progress: bool) -> anyhow::Result<()> {
    let mut session = Session::start(variant, config, out, progress)?;
    let Session { config, out, manifest, threads, venv, nets, state, log, bar, .. } = &mut session;
    let (config, out, manifest, threads, nets) = (&*config, out.as_path(), &*manifest, *threads, &*nets);
    let after_iteration =
        |state: &RunState, metrics: &IterationMetrics, average: Option<&WeightAverage>| -> anyhow::Result<()> {
            log.record(metrics)?;
            checkpoint_if_due(nets, state, config, manifest, out, threads, average)
        };
    match config.recipe {
        Recipe::Ppo => {
            super::ppo_runner::run(config, venv, nets, mirrors(manifest), state, after_iteration, bar.as_ref())?
        }
        Recipe::Distill => {
            super::distill::run(config, out, venv, nets, mirrors(manifest), state, after_iteration, bar.as_ref())?
        }
    }
    session.finish()
}
