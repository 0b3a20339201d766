//! What the upper body does during training (SPEC 5): the pose curriculum that widens the arm
//! targets as the policy copes (its draws in [`crate::curriculum`], shared with evaluation; its
//! raise rule here), the smooth motion toward each new target, and the random hand forces.

use rand::Rng;
use serde::{Deserialize, Serialize};

pub use crate::curriculum::{CurriculumConfig, PoseDraw, sample_ratio, sample_targets, sample_upper_body};

/// The ratio's raise rule, applied once per training iteration.
pub fn next_ratio(ratio: f64, mean_height_reward: f64, config: &CurriculumConfig) -> f64 {
    if config.enabled && mean_height_reward > config.raise_threshold {
        (ratio + config.raise_step).min(1.0)
    } else {
        ratio
    }
}

/// Moves the upper-body targets from one pose to the next over a period with a smooth
/// (cosine) profile, so the arms start and arrive at rest.
#[derive(Clone, Debug, PartialEq)]
pub struct UpperBodyMotion {
    /// The targets the motion starts from, rad.
    pub from: Vec<f64>,
    /// The targets it arrives at, rad.
    pub to: Vec<f64>,
    /// When the motion starts, s (episode time).
    pub start_s: f64,
    /// How long the motion takes, s.
    pub period_s: f64,
}

impl UpperBodyMotion {
    /// Holds `q` (already arrived), with `period_s` for the next motion.
    pub fn hold(q: Vec<f64>, period_s: f64) -> UpperBodyMotion {
        UpperBodyMotion { from: q.clone(), to: q, start_s: 0.0, period_s }
    }

    /// The targets at time `t_s`.
    pub fn at(&self, t_s: f64) -> Vec<f64> {
        let x = ((t_s - self.start_s) / self.period_s).clamp(0.0, 1.0);
        let w = 0.5 - 0.5 * (std::f64::consts::PI * x).cos();
        self.from.iter().zip(&self.to).map(|(a, b)| a + w * (b - a)).collect()
    }

    /// Starts toward `to` from wherever the motion is at `t_s`.
    pub fn retarget(&mut self, t_s: f64, to: Vec<f64>) {
        self.from = self.at(t_s);
        self.to = to;
        self.start_s = t_s;
    }
}

/// Random hand forces in training (SPEC 5: isotropic direction, uniform magnitude).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HandForceConfig {
    /// Whether the hands get random forces at all.
    pub enabled: bool,
    /// Magnitude range per hand, N. Not given: 0 to 45 N, which covers the evaluation's largest
    /// force (|(20, 20, 30)| = 41 N).
    pub magnitude_n: [f64; 2],
    /// Each hand's force is redrawn after a time drawn from this range, s. Not given: 2 to 5 s,
    /// long enough for the force estimate (and the encoder's view of it) to settle.
    pub resample_s: [f64; 2],
    /// An episode's first forces come after a time drawn from this range, on both hands at once,
    /// with none before: a load that arrives while the robot still settles from its start, as a
    /// user's click in the UI does. Not in the paper (whose protocol loads from the first step):
    /// [0, 0], from the first step.
    pub first_draw_s: [f64; 2],
}

impl Default for HandForceConfig {
    fn default() -> Self {
        HandForceConfig { enabled: false, magnitude_n: [0.0, 45.0], resample_s: [2.0, 5.0], first_draw_s: [0.0, 0.0] }
    }
}

/// F = r u with u = g / |g|, g ~ N(0, I3), r ~ U(r_min, r_max).
pub fn sample_force(config: &HandForceConfig, rng: &mut impl Rng) -> [f64; 3] {
    use rand_distr::{Distribution, StandardNormal};
    let g: [f64; 3] = [0, 1, 2].map(|_| StandardNormal.sample(rng));
    let norm = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt().max(1e-12);
    let [lo, hi] = config.magnitude_n;
    let r = if hi > lo { rng.random_range(lo..=hi) } else { lo };
    g.map(|c| r * c / norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn raise_rule_motion_and_forces() {
        let c = CurriculumConfig { enabled: true, ..Default::default() };
        assert_eq!(next_ratio(0.0, 0.6, &c), 0.01);
        assert_eq!(next_ratio(0.0, 0.5, &c), 0.0);
        assert_eq!(next_ratio(0.995, 0.9, &c), 1.0);
        let mut m = UpperBodyMotion::hold(vec![0.0], 1.0);
        m.retarget(2.0, vec![1.0]);
        assert_eq!(m.at(2.0), vec![0.0]);
        assert!((m.at(2.5)[0] - 0.5).abs() < 1e-12);
        assert_eq!(m.at(3.5), vec![1.0]);
        // Zero velocity at both ends of the move.
        assert!((m.at(2.001)[0] - m.at(2.0)[0]).abs() < 1e-4);
        let f = HandForceConfig { enabled: true, ..Default::default() };
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut mean = [0.0; 3];
        for _ in 0..20000 {
            let v = sample_force(&f, &mut rng);
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            assert!(n <= 45.0 + 1e-9);
            for k in 0..3 {
                mean[k] += v[k] / n / 20000.0;
            }
        }
        assert!(mean.iter().all(|m| m.abs() < 0.02), "isotropic: mean direction {mean:?}");
    }
}
