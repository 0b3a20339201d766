//! The policy bundle a run exports (the actor graph and FAME's encoder, with its manifest).

use std::path::Path;

use crate::policy::onnx_writer::{him_actor_graph, mlp_graph};
use crate::policy::{Manifest, write_bundle};
use crate::train::nets::ActorCritic;

/// Writes the bundle of the current networks to `dir`: the actor graph (estimator + head) and,
/// for FAME, the context encoder.
pub fn export_bundle(
    nets: &ActorCritic,
    manifest: &Manifest,
    dir: &Path,
    notes: serde_json::Value,
) -> anyhow::Result<()> {
    let estimator = nets.estimator.to_mlp()?;
    let head = nets.head.to_mlp()?;
    let actor = him_actor_graph(
        &estimator,
        &head,
        manifest.step_size(),
        manifest.observation.history_length,
        manifest.observation.history_order,
        "HIM actor trained by fame train",
    );
    let mut graphs = vec![("actor.onnx", actor)];
    if let (Some(spec), Some(encoder)) = (&manifest.encoder, &nets.encoder) {
        let graph = mlp_graph(&encoder.to_mlp()?, &spec.input, &spec.output, "upper-body context encoder mu");
        graphs.push((spec.file.as_str(), graph));
    }
    let annotated = Manifest { notes, ..manifest.clone() };
    write_bundle(dir, &annotated, &graphs)?;
    Ok(())
}

/// The networks' actions for `obs` (and FAME's encoder inputs) (for the export test).
pub fn actions_of(
    nets: &ActorCritic,
    obs: &[Vec<f32>],
    encoder_obs: Option<&[Vec<f32>]>,
) -> anyhow::Result<Vec<Vec<f32>>> {
    let encoder = encoder_obs.map(|x| nets.tensor(x)).transpose()?;
    let (means, _, _) = nets.actor(&nets.tensor(obs)?, encoder.as_ref())?;
    Ok(means.to_vec2::<f32>()?)
}
