//! Training (work in progress): the paper's standing reward so far; environments, PPO with the
//! HIM actor and the asymmetric critic, curriculum and export follow.

pub mod rewards;
