//! Training: the standing environment on the simulated H12, the paper's reward, PPO with the
//! HIM actor and the asymmetric critic (candle), distillation from the force-aware expert
//! (DAgger), symmetry, checkpoints, metrics and export.

pub mod adam;
pub mod alloc;
pub mod curriculum;
pub mod distill;
pub mod env;
pub mod fused;
pub mod mirror;
pub mod nets;
pub mod ppo;
pub mod rewards;
pub mod run;
