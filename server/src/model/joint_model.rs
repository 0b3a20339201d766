//! The joint model as data (`assets/joint_models.toml`): per joint the rotor's reflected inertia
//! (armature), viscous damping and Coulomb friction, in named sets: `project` (what everything
//! was built on up to issue 40), `menagerie` and `unitree_mujoco` (the field's reference models of
//! this robot), or a file of the same form (what `fame identify` writes). The simulator applies a
//! set, the dynamic estimator assumes one; the two need not be the same set (that is the point).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::JointTables;

/// The embedded named sets.
pub const JOINT_MODELS_TOML: &str = include_str!("../../../assets/joint_models.toml");

/// Joint speed over which the smooth Coulomb law turns from one sign to the other, rad/s: the
/// friction torque is `friction tanh(dq / this)` (95 % of it at 2 × this). Small enough to act
/// like dry friction at the arms' speeds, large enough that the explicit law stays stable at the
/// 5 ms physics step (an effective damping of friction / this = 6.7 N m s/rad at 0.2 N m).
pub const FRICTION_SMOOTHING_RADPS: f64 = 0.03;

/// The set the field's reference models of the H1_2 agree on (Unitree's own MJCF).
pub const REFERENCE: &str = "unitree_mujoco";
/// The name of a joint model drawn anew per trial or episode around [`REFERENCE`]
/// ([`JointModel::drawn`], within [`RANDOM_SPREAD`]).
pub const RANDOM: &str = "random";
/// How far a drawn joint model's parameters stray from the reference's: ±50 %, what a real
/// robot's unknown motors are allowed to differ by (issue 40's identification range).
pub const RANDOM_SPREAD: f64 = 0.5;
/// Mixed into a trial's or an episode's seed for its joint-model draw: a stream of its own, so
/// that drawing a joint model leaves every other draw as it was.
pub const DRAW_STREAM_SALT: u64 = 0x4a4f_494e_545f_4d44;

/// One joint's losses between its motor and its link.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointDynamics {
    /// The rotor's reflected inertia, kg m^2.
    pub armature_kgm2: f64,
    /// Viscous damping, N m s/rad.
    pub damping_nms: f64,
    /// Coulomb friction, N m.
    pub friction_nm: f64,
}

impl JointDynamics {
    /// The torque the joint loses at rate `dq_radps` (damping and friction), N m, along the
    /// motion: the link gets the motor's torque minus this.
    pub fn loss_torque_nm(&self, dq_radps: f64) -> f64 {
        self.damping_nms * dq_radps + self.friction_nm * (dq_radps / FRICTION_SMOOTHING_RADPS).tanh()
    }
}

/// A joint model of the whole robot, motor order.
#[derive(Clone, Debug, PartialEq)]
pub struct JointModel {
    /// The set's name (`project`, `menagerie`, `unitree_mujoco`, or a file's path).
    pub name: String,
    /// Each joint's armature, damping and friction, in motor order.
    pub joints: Vec<JointDynamics>,
}

/// A set as the TOML writes it: values for every joint, and overrides by joint name.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SetToml {
    #[serde(default, skip_serializing_if = "String::is_empty")]
    description: String,
    armature_kgm2: f64,
    damping_nms: f64,
    friction_nm: f64,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    joints: BTreeMap<String, PartialJoint>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PartialJoint {
    #[serde(skip_serializing_if = "Option::is_none")]
    armature_kgm2: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    damping_nms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    friction_nm: Option<f64>,
}

impl Default for JointModel {
    fn default() -> Self {
        JointModel::project()
    }
}

impl JointModel {
    /// The names of the embedded sets, in the file's order.
    pub fn names() -> Vec<String> {
        // The file's top-level tables, as written (a parsed table sorts its keys).
        JOINT_MODELS_TOML
            .lines()
            .filter_map(|line| line.trim().strip_prefix('[')?.strip_suffix(']').map(str::to_string))
            .filter(|name| !name.contains('.') && !name.starts_with('['))
            .collect()
    }

    /// `name` is a set [`JointModel::named`] reads, or [`RANDOM`] (a draw per trial or episode,
    /// where evaluation and training take one).
    pub fn check_choice(name: &str) -> Result<(), String> {
        if name == RANDOM { Ok(()) } else { JointModel::named(name).map(|_| ()) }
    }

    /// The project's own set (armature 0.01, no damping, no friction).
    pub fn project() -> JointModel {
        JointModel::named("project").expect("the embedded joint models have `project`")
    }

    /// An embedded set by name, or a file (a path ending in `.toml`) holding one set.
    pub fn named(name: &str) -> Result<JointModel, String> {
        if name.ends_with(".toml") {
            let text = std::fs::read_to_string(name).map_err(|e| format!("joint model file {name}: {e}"))?;
            let sets: BTreeMap<String, SetToml> =
                toml::from_str(&text).map_err(|e| format!("joint model file {name}: {e}"))?;
            let (_, set) = match sets.len() {
                1 => sets.into_iter().next().expect("one set"),
                n => return Err(format!("joint model file {name} holds {n} sets, not one")),
            };
            return JointModel::from_set(name, &set, JointTables::h12());
        }
        let sets: BTreeMap<String, SetToml> =
            toml::from_str(JOINT_MODELS_TOML).map_err(|e| format!("assets/joint_models.toml: {e}"))?;
        let set = sets.get(name).ok_or_else(|| {
            format!("no joint model `{name}` (available: {}, or a .toml file)", JointModel::names().join(", "))
        })?;
        JointModel::from_set(name, set, JointTables::h12())
    }

    fn from_set(name: &str, set: &SetToml, tables: &JointTables) -> Result<JointModel, String> {
        let all = JointDynamics {
            armature_kgm2: set.armature_kgm2,
            damping_nms: set.damping_nms,
            friction_nm: set.friction_nm,
        };
        let mut joints = vec![all; tables.joints.len()];
        for (joint, values) in &set.joints {
            let j = tables.index(joint).ok_or_else(|| format!("joint model `{name}`: no joint `{joint}`"))?;
            let d = &mut joints[j];
            d.armature_kgm2 = values.armature_kgm2.unwrap_or(d.armature_kgm2);
            d.damping_nms = values.damping_nms.unwrap_or(d.damping_nms);
            d.friction_nm = values.friction_nm.unwrap_or(d.friction_nm);
        }
        let model = JointModel { name: name.to_string(), joints };
        model.check()?;
        Ok(model)
    }

    /// Every value finite and non-negative, the armature positive (the explicit PD needs it).
    pub fn check(&self) -> Result<(), String> {
        for (j, d) in self.joints.iter().enumerate() {
            let ok = [d.armature_kgm2, d.damping_nms, d.friction_nm].iter().all(|v| v.is_finite() && *v >= 0.0);
            if !ok || d.armature_kgm2 <= 0.0 {
                return Err(format!(
                    "joint model `{}`: joint {j} has armature {} kg m², damping {} N m s/rad, friction {} N m \
                     (finite, non-negative, armature > 0)",
                    self.name, d.armature_kgm2, d.damping_nms, d.friction_nm
                ));
            }
        }
        Ok(())
    }

    /// Every parameter times `factor` (an estimator's model off by a factor, in tests and figures).
    pub fn scaled(&self, factor: f64) -> JointModel {
        JointModel {
            name: format!("{} x{factor}", self.name),
            joints: self
                .joints
                .iter()
                .map(|d| JointDynamics {
                    armature_kgm2: d.armature_kgm2 * factor,
                    damping_nms: d.damping_nms * factor,
                    friction_nm: d.friction_nm * factor,
                })
                .collect(),
        }
    }

    /// A robot whose joints nobody knows exactly: every parameter of every joint of `reference`
    /// times its own factor drawn uniformly from `1 ± spread` (named [`RANDOM`]).
    pub fn drawn(reference: &JointModel, spread: f64, rng: &mut impl rand::Rng) -> JointModel {
        let mut factor = || if spread > 0.0 { rng.random_range(1.0 - spread..1.0 + spread) } else { 1.0 };
        JointModel {
            name: RANDOM.to_string(),
            joints: reference
                .joints
                .iter()
                .map(|d| JointDynamics {
                    armature_kgm2: d.armature_kgm2 * factor(),
                    damping_nms: d.damping_nms * factor(),
                    friction_nm: d.friction_nm * factor(),
                })
                .collect(),
        }
    }

    /// The armature of every joint, motor order, kg m^2.
    pub fn armatures_kgm2(&self) -> Vec<f64> {
        self.joints.iter().map(|d| d.armature_kgm2).collect()
    }

    /// The set as a file `named` can read back, every joint written out (what `fame identify`
    /// saves).
    pub fn to_toml(&self, set_name: &str, description: &str) -> String {
        let tables = JointTables::h12();
        let first = self.joints.first().copied().unwrap_or(JointDynamics {
            armature_kgm2: 0.0,
            damping_nms: 0.0,
            friction_nm: 0.0,
        });
        let joints = self
            .joints
            .iter()
            .zip(&tables.joints)
            .map(|(d, t)| {
                let j = PartialJoint {
                    armature_kgm2: Some(d.armature_kgm2),
                    damping_nms: Some(d.damping_nms),
                    friction_nm: Some(d.friction_nm),
                };
                (t.name.clone(), j)
            })
            .collect();
        let set = SetToml {
            description: description.to_string(),
            armature_kgm2: first.armature_kgm2,
            damping_nms: first.damping_nms,
            friction_nm: first.friction_nm,
            joints,
        };
        let mut sets = BTreeMap::new();
        sets.insert(set_name.to_string(), set);
        toml::to_string(&sets).expect("a joint model serializes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_named_sets_carry_the_reference_models_values() {
        assert_eq!(JointModel::names(), ["project", "menagerie", "unitree_mujoco"]);
        let n = JointTables::h12().joints.len();
        let project = JointModel::project();
        assert_eq!(project.joints.len(), n);
        assert!(
            project
                .joints
                .iter()
                .all(|d| *d == JointDynamics { armature_kgm2: 0.01, damping_nms: 0.0, friction_nm: 0.0 })
        );
        let unitree = JointModel::named("unitree_mujoco").unwrap();
        assert!(
            unitree
                .joints
                .iter()
                .all(|d| *d == JointDynamics { armature_kgm2: 0.1, damping_nms: 1.0, friction_nm: 0.2 })
        );
        let menagerie = JointModel::named("menagerie").unwrap();
        assert!(menagerie.joints.iter().all(|d| d.friction_nm == 0.0 && d.damping_nms == 1.0));
        let err = JointModel::named("nope").unwrap_err();
        assert!(err.contains("available: project, menagerie, unitree_mujoco"), "{err}");
    }

    #[test]
    fn a_written_set_reads_back_with_its_per_joint_values() {
        let mut model = JointModel::named("unitree_mujoco").unwrap();
        model.joints[17].armature_kgm2 = 0.137;
        model.joints[20].friction_nm = 0.31;
        let dir = std::env::temp_dir().join(format!("fame-joint-model-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("identified.toml");
        std::fs::write(&path, model.to_toml("identified", "a test")).unwrap();
        let back = JointModel::named(path.to_str().unwrap()).unwrap();
        assert_eq!(back.joints, model.joints);
        std::fs::write(&path, "[x]\narmature_kgm2 = -1.0\ndamping_nms = 0.0\nfriction_nm = 0.0\n").unwrap();
        assert!(JointModel::named(path.to_str().unwrap()).unwrap_err().contains("armature > 0"));
    }

    /// The loss torque: viscous plus a smooth Coulomb term that is odd in the rate and saturates.
    #[test]
    fn the_loss_torque_is_damping_plus_a_smooth_coulomb_term() {
        let d = JointDynamics { armature_kgm2: 0.1, damping_nms: 1.0, friction_nm: 0.2 };
        assert_eq!(d.loss_torque_nm(0.0), 0.0);
        assert!((d.loss_torque_nm(1.0) - 1.2).abs() < 1e-9);
        assert!((d.loss_torque_nm(-1.0) + 1.2).abs() < 1e-9);
        let near_zero = d.loss_torque_nm(FRICTION_SMOOTHING_RADPS);
        assert!((near_zero - (0.03 + 0.2 * 1f64.tanh())).abs() < 1e-12);
    }
}
