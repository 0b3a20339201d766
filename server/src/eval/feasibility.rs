//! Where the ceiling is: whether a protocol trial can be stood at all, by statics alone.
//!
//! A trial (upper-body pose, the two constant hand forces, h_cmd) is *statically feasible* when
//! some standing posture at that pelvis height, feet flat where the default pose puts them, the
//! upper body as the configuration fixes it, holds still under gravity plus the hand forces:
//!
//! - the legs reach it (leg IK within joint limits, residual ≤ 2 mm);
//! - the centre of pressure lies inside the support polygon with a margin (2 cm by default:
//!   about the sole outline's rounding plus what a controller needs to correct with);
//! - every joint's holding torque is within its effort limit;
//! - the ground's horizontal reaction is within friction (the simulator's μ).
//!
//! The posture search: the pelvis shift over the feet is solved in closed form for the centre of
//! pressure at the soles' middle (`crate::statics`), within ±20 cm forward and ±15 cm sideways,
//! for a few forward leans of the torso (a squat with the feet flat needs one). No controller can
//! stand a statically infeasible trial for long, so the fraction per configuration is an upper
//! bound on any controller's success rate under the protocol (dynamics can only lower it).

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Vector2, Vector3};
use serde::Serialize;

use super::{Protocol, TrialSpec};
use crate::model::JointTables;
use crate::statics::{Stance, StanceModel, StanceRequest};

/// The thresholds of the check.
#[derive(Clone, Debug, PartialEq)]
pub struct FeasibilityConfig {
    /// Smallest distance of the centre of pressure inside the support polygon's edge, m.
    pub cop_margin_m: f64,
    /// Friction coefficient the ground's reaction must stay within (default: the simulator's).
    pub friction: f64,
    /// Largest leg-IK residual a reachable posture may have (m, plus rad weighted 0.1 m/rad).
    pub max_leg_ik_error: f64,
    /// Forward leans of the pelvis tried, rad.
    pub leans_rad: Vec<f64>,
    /// Largest pelvis shift over the stance centre searched, m (forward, sideways).
    pub max_shift_m: Vector2<f64>,
}

impl Default for FeasibilityConfig {
    fn default() -> Self {
        FeasibilityConfig {
            cop_margin_m: 0.02,
            friction: crate::sim::SimConfig::default().friction,
            max_leg_ik_error: 0.002,
            leans_rad: vec![0.0, 0.1, 0.2, 0.3, 0.4],
            max_shift_m: Vector2::new(0.20, 0.15),
        }
    }
}

/// The verdict on one trial: the best posture found and what limits it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Verdict {
    /// Whether the best posture breaks no constraint.
    pub feasible: bool,
    /// The first constraint the best posture breaks (none when feasible).
    pub limited_by: Option<&'static str>,
    /// Signed distance of the centre of pressure inside the support polygon (negative: outside), m.
    pub cop_margin_m: f64,
    /// The largest holding torque over effort limit among the joints (above 1: over the limit).
    pub worst_torque_ratio: f64,
    /// |horizontal ground force| / vertical ground force.
    pub friction_ratio: f64,
    /// Worst leg-IK residual of the posture (m, plus rad weighted 0.1 m/rad).
    pub leg_ik_error: f64,
    /// Forward lean of the pelvis of the posture, rad.
    pub lean_rad: f64,
}

/// The check and its workspaces.
pub struct FeasibilityCheck {
    /// The thresholds and the search ranges.
    pub config: FeasibilityConfig,
    stance: StanceModel,
    feet: [Isometry3<f64>; 2],
    tables: &'static JointTables,
}

impl FeasibilityCheck {
    /// The check on the H12, feet where the default pose puts them.
    pub fn h12(config: FeasibilityConfig) -> FeasibilityCheck {
        let tables = JointTables::h12();
        let mut stance = StanceModel::h12();
        let (feet, _) = stance.default_feet(tables);
        FeasibilityCheck { config, stance, feet, tables }
    }

    /// The verdict for a posture that `solve` returned.
    fn judge(&self, stance: &Stance, lean_rad: f64) -> Verdict {
        let ground: Vector3<f64> = stance.foot_forces_n[0] + stance.foot_forces_n[1];
        let friction_ratio = if ground.z > 1e-9 { ground.xy().norm() / ground.z } else { f64::INFINITY };
        let worst_torque_ratio = stance.worst_torque_ratio(self.stance.model());
        let limited_by = if stance.leg_ik_error > self.config.max_leg_ik_error {
            Some("leg reach")
        } else if stance.cop_margin_m.is_nan() || stance.cop_margin_m < self.config.cop_margin_m {
            Some("centre of pressure")
        } else if worst_torque_ratio > 1.0 {
            Some("joint torque")
        } else if friction_ratio > self.config.friction {
            Some("friction")
        } else {
            None
        };
        Verdict {
            feasible: limited_by.is_none(),
            limited_by,
            cop_margin_m: stance.cop_margin_m,
            worst_torque_ratio,
            friction_ratio,
            leg_ik_error: stance.leg_ik_error,
            lean_rad,
        }
    }

    /// Whether `spec` can be stood (its pose from the configuration, or its own).
    pub fn check(&mut self, spec: &TrialSpec) -> Result<Verdict, String> {
        let q_ub = match &spec.upper_body_rad {
            Some(q) => q.clone(),
            None => self
                .tables
                .preset(&spec.config)
                .ok_or_else(|| format!("unknown configuration `{}`", spec.config))?
                .q_ub
                .clone(),
        };
        // The robot faces +x at the start, so the stance frame is the world's, shifted.
        let forces = spec.forces_n.map(Vector3::from);
        let mut best: Option<Verdict> = None;
        for &lean in &self.config.leans_rad.clone() {
            self.stance.seed_legs(&self.tables.default_pose());
            let request = StanceRequest {
                upper_body_rad: &q_ub,
                hand_forces_n: forces,
                pelvis_height_m: spec.base_height_m,
                pelvis_pitch_rad: lean,
                cop_target_m: Vector2::zeros(),
                max_shift_m: self.config.max_shift_m,
            };
            let stance = self.stance.solve(&request, &self.feet);
            let verdict = self.judge(&stance, lean);
            if verdict.feasible {
                return Ok(verdict);
            }
            // Keep the posture that comes closest: the larger centre-of-pressure margin among
            // those the legs reach.
            let better = match &best {
                None => true,
                Some(b) => {
                    let reach = |v: &Verdict| v.leg_ik_error <= self.config.max_leg_ik_error;
                    (reach(&verdict), verdict.cop_margin_m) > (reach(b), b.cop_margin_m)
                }
            };
            if better {
                best = Some(verdict);
            }
        }
        best.ok_or_else(|| "no lean to try".to_string())
    }
}

/// The feasible fraction per configuration (and over all of them, key `mean`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Ceiling {
    /// Trials checked.
    pub trials: usize,
    /// Trials found statically feasible.
    pub feasible: usize,
    /// `feasible` over `trials`, %.
    pub feasible_pct: f64,
    /// How many infeasible trials each constraint limits.
    pub limited_by: BTreeMap<String, usize>,
}

/// The ceiling per configuration (and `mean`) and each trial's verdict.
pub type CeilingReport = (BTreeMap<String, Ceiling>, Vec<(TrialSpec, Verdict)>);

/// The ceiling of the first `trials` trials of `protocol` for each configuration, and each
/// trial's verdict.
pub fn ceiling(
    check: &mut FeasibilityCheck,
    protocol: &Protocol,
    configs: &[String],
    trials: usize,
) -> Result<CeilingReport, String> {
    let mut cells = BTreeMap::new();
    let mut all = Ceiling::default();
    let mut verdicts = Vec::new();
    for config in configs {
        let mut cell = Ceiling::default();
        for trial in 0..trials {
            let spec = protocol.trial(config, trial);
            let verdict = check.check(&spec)?;
            for c in [&mut cell, &mut all] {
                c.trials += 1;
                if verdict.feasible {
                    c.feasible += 1;
                } else {
                    *c.limited_by.entry(verdict.limited_by.unwrap_or("?").to_string()).or_default() += 1;
                }
            }
            verdicts.push((spec, verdict));
        }
        cells.insert(config.clone(), cell);
    }
    cells.insert("mean".to_string(), all);
    for c in cells.values_mut() {
        c.feasible_pct = 100.0 * c.feasible as f64 / c.trials.max(1) as f64;
    }
    Ok((cells, verdicts))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(config: &str, forces_n: [[f64; 3]; 2], base_height_m: f64) -> TrialSpec {
        TrialSpec {
            config: config.into(),
            trial: 0,
            forces_n,
            base_height_m,
            force_onset_s: 0.0,
            upper_body_rad: None,
            pose_chosen_at_s: None,
        }
    }

    #[test]
    fn modest_loads_are_feasible_and_large_ones_are_not() {
        let mut check = FeasibilityCheck::h12(FeasibilityConfig::default());
        let easy = check.check(&trial("C1", [[0.0, 0.0, -20.0], [0.0, 0.0, -20.0]], 0.9)).unwrap();
        assert!(easy.feasible, "{easy:?}");
        assert!(easy.cop_margin_m >= 0.02 && easy.worst_torque_ratio < 1.0);
        // 150 N forward on each hand at shoulder height: the centre of pressure would have to
        // sit about 0.5 m ahead of the feet.
        let shove = check.check(&trial("C1", [[150.0, 0.0, 0.0], [150.0, 0.0, 0.0]], 1.0)).unwrap();
        assert!(!shove.feasible && shove.limited_by == Some("centre of pressure"), "{shove:?}");
        // Lifting more than the robot weighs leaves no ground reaction at all.
        let lift = check.check(&trial("C1", [[0.0, 0.0, 400.0], [0.0, 0.0, 400.0]], 1.0)).unwrap();
        assert!(!lift.feasible, "{lift:?}");
        // Below the legs' reach.
        let deep = check.check(&trial("nominal", [[0.0; 3]; 2], 0.45)).unwrap();
        assert!(!deep.feasible && deep.limited_by == Some("leg reach"), "{deep:?}");
    }
}
