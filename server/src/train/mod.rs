//! Training: the standing environment on the simulated H12, the paper's reward, PPO with the
//! HIM actor and the asymmetric critic (candle), distillation from the force-aware expert
//! (DAgger), symmetry, checkpoints, metrics and export.
//!
//! In roles, as rsl_rl separates them: [`bookkeeping`] (configuration, metrics, checkpoints,
//! curve, bundle export) below the two runners, [`ppo_runner`] and [`distill`], neither of which
//! imports the other; [`run`] above both picks the recipe. Nothing here imports evaluation, nor
//! evaluation anything here: what both need (the pose curriculum's draws, the figures' font) lies
//! below both, in [`crate::curriculum`] and [`crate::plots`].

pub mod adam;
pub mod alloc;
pub mod bookkeeping;
pub mod curriculum;
pub mod distill;
pub mod env;
pub mod fused;
pub mod mirror;
pub mod nets;
pub mod observe;
pub mod ppo;
pub mod ppo_runner;
pub mod rewards;
pub mod run;
