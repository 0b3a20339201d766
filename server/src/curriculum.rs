//! The pose curriculum's draw of upper-body targets (SPEC 5), below both training (its
//! retargets and posed starts, `train::curriculum`) and evaluation (the `curriculum` validation
//! poses).
//!
//! Curriculum: a ratio ρ_a in [0, 1] starts at 0. Every T_ub a new target is drawn: u ~ U(0, 1),
//! ρ' = −ln(1 − u (1 − e^{−κ (1 − ρ_a)})) / (κ (1 − ρ_a)) with κ = 20 (mass near 0 while ρ_a is
//! small, uniform on [0, 1] at ρ_a = 1); per joint a_j ~ U(0, ρ') and
//! q*_j ~ U(q0_j − a_j (q0_j − qmin_j), q0_j + a_j (qmax_j − q0_j)).

use rand::Rng;
use serde::{Deserialize, Serialize};

/// The pose curriculum's settings (`[env.curriculum]` of a training config; absent keys take the
/// defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CurriculumConfig {
    /// Whether the curriculum runs (the `base_curr` and `fame` variants); off, the upper body holds
    /// its nominal pose.
    pub enabled: bool,
    /// κ of the ratio distribution [paper: 20].
    pub kappa: f64,
    /// T_ub, s [paper: 1].
    pub period_s: f64,
    /// δρ: the raise of ρ_a. Not given: 0.01, at least 100 iterations (about 0.3 M env-steps)
    /// from the nominal pose to the full range.
    pub raise_step: f64,
    /// Raise ρ_a when the iteration's mean height-tracking reward exp(−4|h − h_cmd|) exceeds this.
    /// Not given: 0.55 (|h − h_cmd| about 15 cm on average). Measured: the trained Base tracks
    /// at 0.56-0.61 under the training's hand forces, so at 0.8 ρ_a never left 0 (125
    /// iterations); at 0.55 it rises while tracking holds and stops when wider poses spoil it.
    pub raise_threshold: f64,
    /// The share of episodes whose arms start at a pose drawn from the curriculum, held until
    /// the first retarget, instead of the nominal pose. Not in the paper (0: every episode
    /// starts nominal). Measured on the distilled FAME: starting in C1-C5 costs it 15 points of
    /// the protocol against moving the arms there from nominal (the paper's protocol starts
    /// posed; `cargo run --release --example shadow_expert`).
    pub posed_start_share: f64,
    /// How long a posed start holds its pose before the curriculum's first retarget, s, drawn
    /// uniformly from this range. Not in the paper: [1, 1] (one T_ub, like a nominal start);
    /// longer holds are the protocol's and the UI's case, a pose held under a load.
    pub posed_hold_s: [f64; 2],
    /// The share of the posed starts whose pose is drawn with the joints out together
    /// ([`PoseDraw::Shared`], a_j = ρ' for every joint); the rest are drawn per joint as the
    /// curriculum's retargets (the paper's a_j ~ U(0, ρ')). Not in the paper: 0. Per joint, the
    /// joints' excursions average 1/8 of the way to their limits and are independent, so a pose
    /// with several joints far out at once (C2-C4: shoulders and elbows at 0.3-0.8 of their
    /// ranges) is all but never drawn; measured, the distilled FAME squats to 0.7 m at
    /// curriculum poses (83 %) and at H1-H3 (100 %) but at none of C2-C4 (0 of 20 each, no
    /// forces). Shared draws move the joints together (1/4 of the way on average).
    pub posed_start_shared_share: f64,
}

/// How the joints' ranges a_j of an upper-body draw relate (see
/// [`CurriculumConfig::posed_start_shared_share`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseDraw {
    /// a_j ~ U(0, ρ') independently per joint (the paper).
    PerJoint,
    /// a_j = ρ' for every joint: the joints move out together.
    Shared,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        CurriculumConfig {
            enabled: false,
            kappa: 20.0,
            period_s: 1.0,
            raise_step: 0.01,
            raise_threshold: 0.55,
            posed_start_share: 0.0,
            posed_hold_s: [1.0, 1.0],
            posed_start_shared_share: 0.0,
        }
    }
}

/// ρ' for a uniform draw `u` in [0, 1).
pub fn sample_ratio(ratio: f64, u: f64, kappa: f64) -> f64 {
    let spread = kappa * (1.0 - ratio.clamp(0.0, 1.0));
    if spread < 1e-9 {
        // The limit of the formula as ρ_a → 1: uniform.
        return u;
    }
    (-(1.0 - u * (1.0 - (-spread).exp())).ln() / spread).clamp(0.0, 1.0)
}

/// A new upper-body target: per joint within its range, widened by the curriculum ratio.
pub fn sample_targets(
    ratio: f64,
    kappa: f64,
    draw: PoseDraw,
    q0: &[f64],
    lower: &[f64],
    upper: &[f64],
    rng: &mut impl Rng,
) -> Vec<f64> {
    let r = sample_ratio(ratio, rng.random_range(0.0..1.0), kappa);
    q0.iter()
        .zip(lower.iter().zip(upper))
        .map(|(&q, (&lo, &hi))| {
            let a = match draw {
                PoseDraw::PerJoint if r > 0.0 => rng.random_range(0.0..=r),
                PoseDraw::PerJoint => 0.0,
                PoseDraw::Shared => r,
            };
            let (from, to) = (q - a * (q - lo), q + a * (hi - q));
            if to > from { rng.random_range(from..=to) } else { q }
        })
        .collect()
}

/// [`sample_targets`] for the H12's upper body: about its nominal pose, within its joint limits.
pub fn sample_upper_body(
    ratio: f64,
    kappa: f64,
    draw: PoseDraw,
    model: &crate::model::RobotModel,
    tables: &crate::model::JointTables,
    rng: &mut impl Rng,
) -> Vec<f64> {
    let ub = &tables.groups.upper_body;
    let nominal = tables.upper_body_of(&tables.default_pose());
    let lower: Vec<f64> = ub.iter().map(|&j| model.joints[j].limits.lower_rad).collect();
    let upper: Vec<f64> = ub.iter().map(|&j| model.joints[j].limits.upper_rad).collect();
    sample_targets(ratio, kappa, draw, &nominal, &lower, &upper, rng)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_ratio_distribution_follows_the_curriculum() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mean = |ratio: f64, rng: &mut rand::rngs::StdRng| {
            (0..20000).map(|_| sample_ratio(ratio, rng.random_range(0.0..1.0), 20.0)).sum::<f64>() / 20000.0
        };
        // At ρ_a = 0: an exponential of rate 20 truncated to [0, 1], mean ≈ 1/20.
        let m0 = mean(0.0, &mut rng);
        assert!((m0 - 0.05).abs() < 0.003, "{m0}");
        // The mean grows with ρ_a and reaches the uniform's 1/2 at ρ_a = 1.
        let m_half = mean(0.5, &mut rng);
        let m1 = mean(1.0, &mut rng);
        assert!(m0 < m_half && m_half < m1, "{m0} {m_half} {m1}");
        assert!((m1 - 0.5).abs() < 0.01, "{m1}");
        // The closed form at u: the inverse CDF of the truncated exponential.
        let k: f64 = 20.0 * 0.5;
        let u: f64 = 0.7;
        let expected = -(1.0 - u * (1.0 - (-k).exp())).ln() / k;
        assert!((sample_ratio(0.5, u, 20.0) - expected).abs() < 1e-12);
    }

    #[test]
    fn targets_stay_in_range_and_widen_with_the_ratio() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        let (q0, lo, hi) = (vec![0.0, 0.5], vec![-1.0, -2.0], vec![2.0, 1.0]);
        let spread = |ratio: f64, rng: &mut rand::rngs::StdRng| {
            let mut worst = 0.0f64;
            for _ in 0..5000 {
                let t = sample_targets(ratio, 20.0, PoseDraw::PerJoint, &q0, &lo, &hi, rng);
                for j in 0..2 {
                    assert!(t[j] >= lo[j] - 1e-12 && t[j] <= hi[j] + 1e-12);
                    worst = worst.max((t[j] - q0[j]).abs());
                }
            }
            worst
        };
        assert_eq!(sample_targets(0.0, 20.0, PoseDraw::PerJoint, &q0, &lo, &hi, &mut rng).len(), 2);
        let (narrow, wide) = (spread(0.0, &mut rng), spread(1.0, &mut rng));
        assert!(narrow < 1.0 && wide > 1.8, "{narrow} {wide}");
    }

    /// The mean excursion toward a limit, as a fraction of the way there, is a_j / 2 for either
    /// draw: 1/8 per joint (a_j ~ U(0, ρ'), ρ' ~ U(0, 1) at the full ratio), 1/4 shared; and a
    /// shared draw moves the joints together.
    #[test]
    fn a_shared_draw_moves_the_joints_out_together() {
        let (q0, lo, hi) = (vec![0.0, 0.5, 0.0], vec![-1.0, -2.0, -0.5], vec![2.0, 1.0, 0.5]);
        let fraction = |t: &[f64], j: usize| {
            if t[j] >= q0[j] { (t[j] - q0[j]) / (hi[j] - q0[j]) } else { (q0[j] - t[j]) / (q0[j] - lo[j]) }
        };
        for (draw, expected_mean) in [(PoseDraw::PerJoint, 0.125), (PoseDraw::Shared, 0.25)] {
            let mut rng = rand::rngs::StdRng::seed_from_u64(4);
            let n = 20_000;
            let (mut sum, mut all_far) = (0.0, 0usize);
            for _ in 0..n {
                let t = sample_targets(1.0, 20.0, draw, &q0, &lo, &hi, &mut rng);
                let f: Vec<f64> = (0..3).map(|j| fraction(&t, j)).collect();
                assert!(f.iter().all(|&x| (0.0..=1.0 + 1e-12).contains(&x)));
                sum += f.iter().sum::<f64>() / 3.0;
                all_far += usize::from(f.iter().all(|&x| x > 0.4));
            }
            let mean = sum / n as f64;
            assert!((mean - expected_mean).abs() < 0.005, "{draw:?}: mean excursion {mean}");
            // All three joints beyond 0.4 of their ranges at once: per joint 0.2 %, shared 5.2 %.
            let share = all_far as f64 / n as f64;
            let expected = if draw == PoseDraw::Shared { 0.052 } else { 0.002 };
            assert!((share - expected).abs() < 0.4 * expected, "{draw:?}: {share} against {expected}");
        }
    }
}
