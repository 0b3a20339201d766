//! The H12's joint tables as data (`assets/h12.toml`): motor order, the policy's action joints,
//! the paper's upper-body order, the default pose, training and real-robot gains, named frames
//! and the upper-body presets (nominal, the paper's C1-C5, the held-out H1-H3). Limits stay in the URDF, read through the model.

use std::sync::OnceLock;

use serde::Deserialize;

use super::{ModelError, RobotModel, urdf::canonical_name};

/// The built-in H12 joint tables (`assets/h12.toml`), embedded as TOML text.
pub const H12_TABLES: &str = include_str!("../../../assets/h12.toml");

/// PD gains of one joint: kp in N m/rad, kd in N m s/rad.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(from = "[f64; 2]")]
pub struct Gains {
    /// Proportional (stiffness) gain, N m/rad.
    pub kp: f64,
    /// Derivative (damping) gain, N m s/rad.
    pub kd: f64,
}

impl From<[f64; 2]> for Gains {
    fn from([kp, kd]: [f64; 2]) -> Self {
        Gains { kp, kd }
    }
}

/// One actuated joint's row of the tables, in motor order.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct JointEntry {
    /// Unitree's joint name (as in the URDF).
    pub name: String,
    /// The paper's name for the joint, where it differs.
    #[serde(default)]
    pub alias: Option<String>,
    /// Default pose q0, rad.
    pub default: f64,
    /// Gains of the paper's training configuration.
    pub train: Gains,
    /// Gains Unitree's H1_2 deployment example sends to the real robot.
    pub real: Gains,
}

/// Index lists into the motor order.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct Groups {
    /// The joints the policy's actions drive (the 12 leg joints).
    pub action: Vec<usize>,
    /// The paper's upper-body vector q_ub: torso and both arms (motors 12 to 26).
    pub upper_body: Vec<usize>,
    /// The left arm's 7 joints, shoulder to wrist.
    pub left_arm: Vec<usize>,
    /// The right arm's 7 joints, shoulder to wrist.
    pub right_arm: Vec<usize>,
}

/// The names of the model frames the project works with.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct FrameNames {
    /// The IMU's frame (`imu_link`).
    pub imu: String,
    /// The torso's frame, root of both arm chains (`torso_link`).
    pub torso: String,
    /// The left hand point, where the left hand force acts (`left_hand_point`).
    pub left_hand: String,
    /// The right hand point, where the right hand force acts (`right_hand_point`).
    pub right_hand: String,
}

/// An upper-body configuration, q_ub in the order of `groups.upper_body`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct Preset {
    /// Short id: `nominal`, `C1` ... `C5`.
    pub id: String,
    /// The paper's name (`forward_extended`, ...).
    pub name: String,
    /// The upper-body angles, rad, in the order of `groups.upper_body`.
    pub q_ub: Vec<f64>,
}

/// The H12's joint tables: per joint defaults and gains, index groups, frame names and upper-body
/// presets.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct JointTables {
    /// Every actuated joint, in motor order (`[[joint]]` in the TOML).
    #[serde(rename = "joint")]
    pub joints: Vec<JointEntry>,
    /// Index lists into the motor order.
    pub groups: Groups,
    /// Names of the frames the project uses.
    pub frames: FrameNames,
    /// The upper-body presets (`[[preset]]` in the TOML).
    #[serde(rename = "preset")]
    pub presets: Vec<Preset>,
}

/// Which set of gains.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GainSet {
    /// The paper's training gains ([`JointEntry::train`]).
    Training,
    /// The gains Unitree's deployment example sends to the real robot ([`JointEntry::real`]).
    RealRobot,
}

impl JointTables {
    /// The built-in H12 tables.
    pub fn h12() -> &'static JointTables {
        static TABLES: OnceLock<JointTables> = OnceLock::new();
        TABLES.get_or_init(|| JointTables::from_toml(H12_TABLES).expect("the embedded assets/h12.toml is valid"))
    }

    /// Parses and checks the tables' own consistency (lengths, index ranges).
    pub fn from_toml(text: &str) -> Result<JointTables, ModelError> {
        let tables: JointTables = toml::from_str(text).map_err(|e| ModelError::Tables(e.to_string()))?;
        let n = tables.joints.len();
        let g = &tables.groups;
        for (group, indices) in [
            ("action", &g.action),
            ("upper_body", &g.upper_body),
            ("left_arm", &g.left_arm),
            ("right_arm", &g.right_arm),
        ] {
            if let Some(bad) = indices.iter().find(|&&i| i >= n) {
                return Err(ModelError::Tables(format!("group `{group}` names joint {bad}, but there are {n}")));
            }
        }
        for p in &tables.presets {
            if p.q_ub.len() != g.upper_body.len() {
                return Err(ModelError::Tables(format!(
                    "preset `{}` has {} values, the upper body has {} joints",
                    p.id,
                    p.q_ub.len(),
                    g.upper_body.len()
                )));
            }
        }
        Ok(tables)
    }

    /// Checks that `model`'s joint order is this table's motor order and every preset and the
    /// default pose lie within the model's limits.
    pub fn check_against(&self, model: &RobotModel) -> Result<(), ModelError> {
        if model.nq() != self.joints.len() {
            return Err(ModelError::Tables(format!(
                "the model has {} joints, the tables {}",
                model.nq(),
                self.joints.len()
            )));
        }
        for (i, (entry, joint)) in self.joints.iter().zip(&model.joints).enumerate() {
            if canonical_name(&entry.name) != joint.name {
                return Err(ModelError::Tables(format!(
                    "motor {i} is `{}` in the tables but `{}` in the model",
                    entry.name, joint.name
                )));
            }
        }
        let mut poses = vec![("default".to_string(), self.default_pose())];
        poses.extend(self.presets.iter().map(|p| (p.id.clone(), self.pose_with_upper_body(&p.q_ub))));
        for (id, pose) in poses {
            for (q, joint) in pose.iter().zip(&model.joints) {
                if *q < joint.limits.lower_rad || *q > joint.limits.upper_rad {
                    return Err(ModelError::Tables(format!(
                        "pose `{id}` puts `{}` at {q} rad, outside its limits",
                        joint.name
                    )));
                }
            }
        }
        for frame in [&self.frames.imu, &self.frames.torso, &self.frames.left_hand, &self.frames.right_hand] {
            model.frame(frame)?;
        }
        Ok(())
    }

    /// Number of joints (27 for the H12).
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// True when the tables list no joints.
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// Motor index of a joint, by Unitree's or the paper's name.
    pub fn index(&self, name: &str) -> Option<usize> {
        let name = canonical_name(name);
        self.joints.iter().position(|j| canonical_name(&j.name) == name)
    }

    /// The default pose q0 in motor order, rad.
    pub fn default_pose(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.default).collect()
    }

    /// Each joint's gains of the chosen set, in motor order.
    pub fn gains(&self, set: GainSet) -> Vec<Gains> {
        self.joints
            .iter()
            .map(|j| match set {
                GainSet::Training => j.train,
                GainSet::RealRobot => j.real,
            })
            .collect()
    }

    /// A preset by id (`C1`) or by the paper's name (`forward_extended`), case-insensitive.
    pub fn preset(&self, key: &str) -> Option<&Preset> {
        self.presets.iter().find(|p| p.id.eq_ignore_ascii_case(key) || p.name.eq_ignore_ascii_case(key))
    }

    /// The default pose with the upper body replaced by `q_ub`.
    pub fn pose_with_upper_body(&self, q_ub: &[f64]) -> Vec<f64> {
        let mut q = self.default_pose();
        for (&motor, &value) in self.groups.upper_body.iter().zip(q_ub) {
            q[motor] = value;
        }
        q
    }

    /// The upper-body vector q_ub of a full motor-order vector.
    pub fn upper_body_of(&self, q: &[f64]) -> Vec<f64> {
        self.groups.upper_body.iter().map(|&i| q[i]).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::urdf;

    #[test]
    fn tables_match_the_project_model() {
        let t = JointTables::h12();
        assert_eq!(t.len(), 27);
        t.check_against(urdf::h12()).unwrap();
        assert_eq!(t.groups.action.len(), 12);
        assert_eq!(t.groups.upper_body, (12..27).collect::<Vec<_>>());
        assert_eq!(t.index("left_elbow_pitch_joint"), Some(16));
        assert_eq!(t.index("right_elbow_roll_joint"), Some(24));
        // SPEC 2 spot checks.
        let q0 = t.default_pose();
        assert_eq!((q0[1], q0[3], q0[4], q0[13], q0[16]), (-0.16, 0.36, -0.2, 0.4, 0.3));
        let train = t.gains(GainSet::Training);
        assert_eq!((train[4].kp, train[4].kd, train[12].kp, train[26].kd), (60.0, 1.0, 600.0, 0.5));
        let real = t.gains(GainSet::RealRobot);
        assert_eq!((real[3].kp, real[3].kd, real[13].kp, real[19].kd), (300.0, 4.0, 120.0, 1.0));
        let c3 = t.preset("full_sideways").unwrap();
        assert_eq!(c3.id, "C3");
        assert_eq!(&c3.q_ub[..4], &[0.0, 1.3, 0.0, 1.2]);
        assert_eq!(t.preset("c5").unwrap().q_ub[8], 1.3);
        assert_eq!(t.upper_body_of(&t.pose_with_upper_body(&c3.q_ub)), c3.q_ub);
    }

    #[test]
    fn inconsistent_tables_are_rejected() {
        let bad = H12_TABLES.replacen("action = [0,", "action = [99,", 1);
        assert!(JointTables::from_toml(&bad).unwrap_err().to_string().contains("99"));
        let short = H12_TABLES.replacen("q_ub = [0.0, -0.9, 0.0, 0.0, 0.5,", "q_ub = [", 1);
        assert!(JointTables::from_toml(&short).unwrap_err().to_string().contains("C1"));
        assert!(JointTables::from_toml("joint = 3").is_err());
    }
}
