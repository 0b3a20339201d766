//! Policy bundles: a folder with `manifest.json` and ONNX files (see [`manifest`]), loaded and
//! checked against each other and against the robot, then run with tract ([`runtime`]).
//! [`onnx_writer`] writes the paper's networks; [`observation`] builds the actor's input.

pub mod inspect;
pub mod manifest;
pub mod observation;
pub mod onnx_weights;
pub mod onnx_writer;
pub mod runtime;

use std::path::{Path, PathBuf};

pub use manifest::{ActorSpec, ForceFrame, Manifest, Variant};
pub use runtime::OnnxNet;

use crate::model::{JointTables, urdf::canonical_name};

/// Why a policy bundle could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    /// A file the bundle needs is not there; its path.
    #[error("policy bundle: `{0}` is missing")]
    MissingFile(String),
    /// A file exists but could not be read.
    #[error("policy bundle: cannot read `{path}`: {what}")]
    Read {
        /// The file's path.
        path: String,
        /// The operating system's error.
        what: String,
    },
    /// `manifest.json` does not parse or is inconsistent.
    #[error("policy bundle manifest `{path}`: {what}")]
    Manifest {
        /// The manifest's path.
        path: String,
        /// What is wrong.
        what: String,
    },
    /// An ONNX graph does not load or does not match the manifest.
    #[error("policy bundle graph `{path}` {what}")]
    Graph {
        /// The graph's path.
        path: String,
        /// What is wrong with it.
        what: String,
    },
    /// The manifest's joints are not the H12's, in motor order; what differs.
    #[error("policy bundle does not fit the robot: {0}")]
    Robot(String),
    /// Inference failed while the policy ran (a wrong input size, or tract's error).
    #[error("policy inference failed: {0}")]
    Runtime(String),
}

/// How the actor's networks are arranged once loaded.
#[derive(Clone, Debug)]
pub enum Actor {
    /// outputs: actions, and Î when the graph has it.
    OneGraph {
        /// The network: history in, actions (and Î) out.
        net: Box<OnnxNet>,
        /// Whether the graph outputs Î besides the actions.
        has_him: bool,
    },
    /// The HIM estimator and the policy as two graphs.
    TwoGraphs {
        /// The HIM estimator: history in, Î out.
        estimator: Box<OnnxNet>,
        /// The policy: [newest step, Î] in, actions out.
        policy: Box<OnnxNet>,
    },
}

/// A loaded bundle, ready to run.
#[derive(Clone, Debug)]
pub struct PolicyBundle {
    /// The bundle's folder.
    pub dir: PathBuf,
    /// The validated manifest.
    pub manifest: Manifest,
    /// The upper-body context encoder, where the manifest has one.
    pub encoder: Option<OnnxNet>,
    /// The actor's network or networks.
    pub actor: Actor,
    /// Motor index of each action entry.
    pub action_motors: Vec<usize>,
}

/// The size of Î: base velocity (3) and the HIM latent (32).
pub const HIM_SIZE: usize = 35;

impl PolicyBundle {
    /// Loads `dir/manifest.json` and its graphs; checks them against each other and against the
    /// H12's joint tables. Every failure is a [`BundleError`] that says what is wrong.
    ///
    /// ```rust
    /// use std::path::Path;
    ///
    /// use fame::policy::{PolicyBundle, Variant};
    ///
    /// let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/policies/fame"));
    /// let bundle = PolicyBundle::load(dir)?;
    /// assert_eq!(bundle.manifest.variant, Variant::Fame);
    /// // FAME's actor sees the upper-body context through its encoder.
    /// assert!(bundle.encoder.is_some());
    /// # Ok::<(), fame::policy::BundleError>(())
    /// ```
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
    /// The upper-body context encoder (FAME only).
    pub encoder: Option<onnx_writer::Mlp>,
    /// The HIM estimator: history to Î.
    pub estimator: onnx_writer::Mlp,
    /// The policy head: [newest step, Î] to the actions.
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
        let term = |term, scale: f64| TermSpec { term, scale: scale.into() };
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
            joint_drive: manifest::JOINT_DRIVES[0].into(),
            action: ActionSpec {
                joints: tables.groups.action.iter().map(|&i| tables.joints[i].name.clone()).collect(),
                scale: 0.25.into(),
                clip: Some(100.0),
                scaled_clip_rad: None,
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
                history_start: Default::default(),
                imu: Default::default(),
                clip: None,
            },
            encoder: fame.then(|| EncoderSpec {
                file: "encoder.onnx".into(),
                input: "x_enc".into(),
                output: "z".into(),
                latent_size: 8,
                latent_history: 3,
                force_frame: ForceFrame::Heading,
                force_scale: 1.0,
                gate_on_confidence: false,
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

/// The layouts `fame bundle template --layout` writes.
pub const LAYOUTS: [&str; 2] = ["paper", "legged_gym-him"];

impl Manifest {
    /// A legged_gym-style H1_2 HIM policy (HIMLoco, OpenHomie and their kin), as such code bases
    /// export it: two graphs, the HIM estimator over 6 steps of 76 numbers, newest last
    /// (456 -> 35: velocity and an L2-normalised latent), and the actor over [o_t, Î_t]
    /// (111 -> 12); the velocity command scaled per axis [2, 2, 0.25], the pelvis's angular
    /// velocity x 0.25, observations clipped to +-100, a history that starts at zeros; the scaled
    /// leg action clipped to the joint ranges about q0. The gains are this project's training
    /// gains: replace them with the ones the policy was trained with.
    pub fn legged_gym_him(name: &str) -> Manifest {
        use manifest::{HistoryStart, ImuSource, Scale, Term, TermSpec};
        let mut m = Manifest::paper(Variant::Custom, name, onnx_writer::HistoryOrder::NewestLast);
        let term = |term, scale: Scale| TermSpec { term, scale };
        m.observation.terms = vec![
            term(Term::Command, Scale::PerEntry(vec![2.0, 2.0, 0.25])),
            term(Term::BaseHeightCommand, 1.0.into()),
            term(Term::AngularVelocity, 0.25.into()),
            term(Term::ProjectedGravity, 1.0.into()),
            term(Term::JointPosition, 1.0.into()),
            term(Term::JointVelocity, 0.05.into()),
            term(Term::LastAction, 1.0.into()),
        ];
        m.observation.history_length = 6;
        m.observation.history_start = HistoryStart::Zeros;
        m.observation.imu = ImuSource::Pelvis;
        m.observation.clip = Some(100.0);
        let model = crate::model::urdf::h12();
        let (lower, upper) = (model.lower_limits(), model.upper_limits());
        let tables = JointTables::h12();
        m.action.scaled_clip_rad = Some(
            tables
                .groups
                .action
                .iter()
                .map(|&j| {
                    // To the µrad: a template a user reads.
                    let round = |v: f64| (v * 1e6).round() / 1e6;
                    [round(lower[j] - m.default_pose_rad[j]), round(upper[j] - m.default_pose_rad[j])]
                })
                .collect(),
        );
        m.actor = ActorSpec::TwoGraphs {
            estimator: "estimator.onnx".into(),
            estimator_input: "obs_history".into(),
            estimator_output: "him".into(),
            policy: "policy.onnx".into(),
            policy_input: "obs".into(),
            policy_output: "actions".into(),
        };
        m.notes = serde_json::json!("legged_gym-style HIM layout (fame bundle template --layout legged_gym-him)");
        m
    }

    /// The manifest of a named layout (see [`LAYOUTS`]).
    pub fn layout(
        layout: &str,
        variant: Variant,
        name: &str,
        order: onnx_writer::HistoryOrder,
    ) -> Result<Manifest, String> {
        match layout {
            "paper" => Ok(Manifest::paper(variant, name, order)),
            "legged_gym-him" => Ok(Manifest::legged_gym_him(name)),
            other => Err(format!("unknown layout `{other}` (one of {})", LAYOUTS.join(", "))),
        }
    }
}

/// Random-weight networks for any one- or two-graph manifest without an encoder, or the paper's
/// with one (fixtures: `fame bundle fixture`, the tests): the HIM estimator history -> 256 ->
/// 256 -> Î and the head [step, Î] -> 512 -> 256 -> 256 -> actions, as the manifest's graphs.
pub fn fixture_graphs(manifest: &Manifest, rng: &mut impl rand::Rng) -> Vec<(String, Vec<u8>)> {
    let nets = PaperNetworks::random(manifest, rng);
    match &manifest.actor {
        ActorSpec::OneGraph { .. } => nets.graphs(manifest).into_iter().map(|(n, b)| (n.to_string(), b)).collect(),
        ActorSpec::TwoGraphs { estimator, estimator_input, estimator_output, policy, policy_input, policy_output } => {
            let mut out = vec![
                (
                    estimator.clone(),
                    onnx_writer::mlp_graph(&nets.estimator, estimator_input, estimator_output, "HIM estimator"),
                ),
                (policy.clone(), onnx_writer::mlp_graph(&nets.head, policy_input, policy_output, "policy head")),
            ];
            if let (Some(e), Some(spec)) = (&nets.encoder, &manifest.encoder) {
                out.push((spec.file.clone(), onnx_writer::mlp_graph(e, &spec.input, &spec.output, "encoder")));
            }
            out
        }
    }
}
