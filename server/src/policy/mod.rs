//! Policy bundles: a folder with `manifest.json` and ONNX files (see [`manifest`]), loaded and
//! checked against each other and against the robot, then run with tract ([`runtime`]).
//! [`onnx_writer`] writes the paper's networks; [`observation`] builds the actor's input.

pub mod manifest;
pub mod observation;
pub mod onnx_writer;
pub mod runtime;

use std::path::{Path, PathBuf};

pub use manifest::{ActorSpec, ForceFrame, Manifest, Variant};
pub use runtime::OnnxNet;

use crate::model::{JointTables, urdf::canonical_name};

#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    #[error("policy bundle: `{0}` is missing")]
    MissingFile(String),
    #[error("policy bundle: cannot read `{path}`: {what}")]
    Read { path: String, what: String },
    #[error("policy bundle manifest `{path}`: {what}")]
    Manifest { path: String, what: String },
    #[error("policy bundle graph `{path}` {what}")]
    Graph { path: String, what: String },
    #[error("policy bundle does not fit the robot: {0}")]
    Robot(String),
    #[error("policy inference failed: {0}")]
    Runtime(String),
}

/// How the actor's networks are arranged once loaded.
#[derive(Clone, Debug)]
pub enum Actor {
    /// outputs: actions, and Î when the graph has it.
    OneGraph {
        net: Box<OnnxNet>,
        has_him: bool,
    },
    TwoGraphs {
        estimator: Box<OnnxNet>,
        policy: Box<OnnxNet>,
    },
}

/// A loaded bundle, ready to run.
#[derive(Clone, Debug)]
pub struct PolicyBundle {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub encoder: Option<OnnxNet>,
    pub actor: Actor,
    /// Motor index of each action entry.
    pub action_motors: Vec<usize>,
}

/// The size of Î: base velocity (3) and the HIM latent (32).
pub const HIM_SIZE: usize = 35;

impl PolicyBundle {
    /// Loads `dir/manifest.json` and its graphs; checks them against each other and against the
    /// H12's joint tables. Every failure is a [`BundleError`] that says what is wrong.
    pub fn load(dir: &Path) -> Result<PolicyBundle, BundleError> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                BundleError::MissingFile(path.display().to_string())
            } else {
                BundleError::Read { path: path.display().to_string(), what: e.to_string() }
            }
        })?;
        let manifest_error = |what: String| BundleError::Manifest { path: path.display().to_string(), what };
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| manifest_error(e.to_string()))?;
        manifest.validate().map_err(manifest_error)?;
        let tables = JointTables::h12();
        let action_motors = check_against_robot(&manifest, tables)?;

        let encoder = match &manifest.encoder {
            Some(e) => {
                let net = OnnxNet::load(
                    &dir.join(&e.file),
                    &e.input,
                    tables.groups.upper_body.len() + 6,
                    &[(e.output.as_str(), Some(e.latent_size))],
                )?;
                Some(net)
            }
            None => None,
        };
        let actions = manifest.action.joints.len();
        let actor = match &manifest.actor {
            ActorSpec::OneGraph { graph, input, actions_output, him_output } => {
                let mut outputs = vec![(actions_output.as_str(), Some(actions))];
                if let Some(h) = him_output {
                    outputs.push((h.as_str(), Some(HIM_SIZE)));
                }
                let net = OnnxNet::load(&dir.join(graph), input, manifest.actor_input_size(), &outputs)?;
                Actor::OneGraph { net: Box::new(net), has_him: him_output.is_some() }
            }
            ActorSpec::TwoGraphs {
                estimator,
                estimator_input,
                estimator_output,
                policy,
                policy_input,
                policy_output,
            } => {
                let estimator = OnnxNet::load(
                    &dir.join(estimator),
                    estimator_input,
                    manifest.actor_input_size(),
                    &[(estimator_output.as_str(), None)],
                )?;
                let him = estimator.output_sizes[0];
                let policy = OnnxNet::load(
                    &dir.join(policy),
                    policy_input,
                    manifest.step_size() + him,
                    &[(policy_output.as_str(), Some(actions))],
                )?;
                Actor::TwoGraphs { estimator: Box::new(estimator), policy: Box::new(policy) }
            }
        };
        Ok(PolicyBundle { dir: dir.to_path_buf(), manifest, encoder, actor, action_motors })
    }
}

/// The manifest's joints must be the H12's, in motor order; returns the action's motor indices.
fn check_against_robot(manifest: &Manifest, tables: &JointTables) -> Result<Vec<usize>, BundleError> {
    if manifest.joints.len() != tables.len() {
        return Err(BundleError::Robot(format!(
            "the manifest lists {} joints, the H12 has {}",
            manifest.joints.len(),
            tables.len()
        )));
    }
    for (i, (name, entry)) in manifest.joints.iter().zip(&tables.joints).enumerate() {
        if canonical_name(name) != canonical_name(&entry.name) {
            return Err(BundleError::Robot(format!(
                "joint {i} is `{name}` in the manifest, `{}` on the H12 (motor order)",
                entry.name
            )));
        }
    }
    manifest
        .action
        .joints
        .iter()
        .map(|j| tables.index(j).ok_or_else(|| BundleError::Robot(format!("action joint `{j}` is not an H12 joint"))))
        .collect()
}

/// Writes a bundle: the manifest and the given ONNX files (name, bytes) into `dir`.
pub fn write_bundle(dir: &Path, manifest: &Manifest, graphs: &[(&str, Vec<u8>)]) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join("manifest.json"), serde_json::to_string_pretty(manifest).map_err(std::io::Error::other)?)?;
    for (name, bytes) in graphs {
        std::fs::write(dir.join(name), bytes)?;
    }
    Ok(())
}

/// The paper's networks with random weights (fixtures, and the initial state of training).
pub struct PaperNetworks {
    pub encoder: Option<onnx_writer::Mlp>,
    pub estimator: onnx_writer::Mlp,
    pub head: onnx_writer::Mlp,
}

impl PaperNetworks {
    /// SPEC 4: encoder 21 -> 256 -> 128 -> 8 (FAME only); HIM estimator history -> 256 -> 256 -> 35;
    /// policy head [step, Î] -> 512 -> 256 -> 256 -> 12.
    pub fn random(manifest: &Manifest, rng: &mut impl rand::Rng) -> PaperNetworks {
        use onnx_writer::Mlp;
        let encoder = manifest.encoder.as_ref().map(|e| Mlp::random(&[21, 256, 128, e.latent_size], rng));
        let estimator = Mlp::random(&[manifest.actor_input_size(), 256, 256, HIM_SIZE], rng);
        let head = Mlp::random(&[manifest.step_size() + HIM_SIZE, 512, 256, 256, manifest.action.joints.len()], rng);
        PaperNetworks { encoder, estimator, head }
    }

    /// The ONNX files for a one-graph actor bundle, named as [`Manifest::paper`] names them.
    pub fn graphs(&self, manifest: &Manifest) -> Vec<(&'static str, Vec<u8>)> {
        let mut out = vec![(
            "actor.onnx",
            onnx_writer::him_actor_graph(
                &self.estimator,
                &self.head,
                manifest.step_size(),
                manifest.observation.history_length,
                manifest.observation.history_order,
                "HIM actor: estimator + policy head",
            ),
        )];
        if let Some(e) = &self.encoder {
            out.push(("encoder.onnx", onnx_writer::mlp_graph(e, "x_enc", "z", "upper-body context encoder mu")));
        }
        out
    }
}

impl Manifest {
    /// The paper's configuration for `variant` on the H12 (SPEC 2-4): 76-number steps, history 3,
    /// scales 0.5 (angular velocity) and 0.05 (joint velocity), action scale 0.25, training gains;
    /// FAME adds the encoder with H_z = 3 latents riding in the steps ([o_t, z_t] x 3 = 252).
    pub fn paper(variant: Variant, name: &str, order: onnx_writer::HistoryOrder) -> Manifest {
        use manifest::{ActionSpec, EncoderSpec, ObservationSpec, Term, TermSpec};
        let tables = JointTables::h12();
        let gains = tables.gains(crate::model::tables::GainSet::Training);
        let term = |term, scale| TermSpec { term, scale };
        let fame = variant == Variant::Fame;
        Manifest {
            format: manifest::FORMAT.into(),
            name: name.into(),
            variant,
            control_rate_hz: 50.0,
            joints: tables.joints.iter().map(|j| j.name.clone()).collect(),
            default_pose_rad: tables.default_pose(),
            kp: gains.iter().map(|g| g.kp).collect(),
            kd: gains.iter().map(|g| g.kd).collect(),
            action: ActionSpec {
                joints: tables.groups.action.iter().map(|&i| tables.joints[i].name.clone()).collect(),
                scale: 0.25,
                clip: Some(100.0),
            },
            observation: ObservationSpec {
                terms: vec![
                    term(Term::Command, 1.0),
                    term(Term::BaseHeightCommand, 1.0),
                    term(Term::AngularVelocity, 0.5),
                    term(Term::ProjectedGravity, 1.0),
                    term(Term::JointPosition, 1.0),
                    term(Term::JointVelocity, 0.05),
                    term(Term::LastAction, 1.0),
                ],
                history_length: 3,
                history_order: order,
                latent_in_step: fame,
            },
            encoder: fame.then(|| EncoderSpec {
                file: "encoder.onnx".into(),
                input: "x_enc".into(),
                output: "z".into(),
                latent_size: 8,
                latent_history: 3,
                force_frame: ForceFrame::Heading,
                force_scale: 1.0,
            }),
            actor: ActorSpec::OneGraph {
                graph: "actor.onnx".into(),
                input: "obs".into(),
                actions_output: "actions".into(),
                him_output: Some("him".into()),
            },
            notes: serde_json::Value::Null,
        }
    }
}
