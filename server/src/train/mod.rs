//! Training (work in progress): the paper's standing reward, the left-right mirror, the standing
//! environment; PPO with the HIM actor and the asymmetric critic, curriculum and export follow.

pub mod env;
pub mod mirror;
pub mod rewards;
