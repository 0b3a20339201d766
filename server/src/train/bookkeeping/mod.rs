//! The bookkeeping both recipes share, below the PPO runner (`train::ppo_runner`) and the
//! distillation runner (`train::distill`), neither of which imports the other: the configuration
//! ([`config`]), the metrics log ([`metrics`]), checkpoints, resume and warm starts
//! ([`checkpoint`]), the run's progress ([`state`]), the training curve ([`curve`]), the bundle export ([`export`]), and the run in
//! progress that ties them together ([`session`]).

pub mod checkpoint;
pub mod config;
pub mod curve;
pub mod export;
pub mod metrics;
pub mod session;
pub mod state;

pub(in crate::train) use checkpoint::checkpoint_due;
pub use checkpoint::{RunState, intact_checkpoint, warm_start, warm_start_from_bundle};
pub use config::{DistillConfig, Recipe, TrainConfig, default_out, load_config, run_manifest};
pub use curve::plot_curve;
pub use export::{actions_of, export_bundle};
pub(in crate::train) use metrics::EpisodeTally;
pub use metrics::{DistillStats, IterationMetrics, MetricsLog, is_distillation};
pub(in crate::train) use session::{Session, checkpoint_if_due, mirrors};
