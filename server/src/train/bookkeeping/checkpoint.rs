//! A run's checkpoints: the weights with the run's state ([`RunState`]), the two slots saved with
//! checksums and the newest intact one found for a resume, and the warm starts from another run's
//! checkpoint or from a policy bundle.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::policy::manifest::EncoderSpec;
use crate::policy::{ActorSpec, Manifest, onnx_weights};
use crate::train::nets::ActorCritic;

use super::config::{Recipe, TrainConfig};
use super::metrics::IterationMetrics;
pub use super::state::RunState;

/// Whether the iteration `state` just finished ends with a checkpoint: at the interval and at the
/// last iteration.
pub(in crate::train) fn checkpoint_due(state: &RunState, config: &TrainConfig) -> bool {
    state.iteration.is_multiple_of(config.checkpoint_every.max(1)) || state.iteration == config.iterations
}

/// The two checkpoints a run folder keeps, each a weights file and its state: the newest and the
/// one before it, so that a torn newest one (a full disk, a crash on a file system that does not
/// order renames after writes, a copy cut short) still leaves a good one to resume from.
const CHECKPOINT_FILES: [&str; 2] = ["checkpoint.safetensors", "checkpoint.prev.safetensors"];
const STATE_FILES: [&str; 2] = ["state.json", "state.prev.json"];

/// The newest intact checkpoint in `run`: the weights file and its state, the pair whose
/// recorded CRC-32 matches (any of the two weights files: a crash between the renames of a save
/// leaves a state beside the other slot's weights). `None` when the folder holds no checkpoint
/// at all; an error naming what was found when it holds only torn ones.
pub fn intact_checkpoint(run: &Path) -> anyhow::Result<Option<(PathBuf, RunState)>> {
    let weights: Vec<(PathBuf, Option<u32>)> = CHECKPOINT_FILES
        .iter()
        .map(|name| run.join(name))
        .filter(|path| path.is_file())
        .map(|path| {
            let crc = std::fs::read(&path).ok().map(|bytes| crc32fast::hash(&bytes));
            (path, crc)
        })
        .collect();
    // (slot, path, state): the slot pairs a state with its own weights where it has no checksum.
    let states: Vec<(usize, PathBuf, Option<RunState>)> = STATE_FILES
        .iter()
        .enumerate()
        .map(|(slot, name)| (slot, run.join(name)))
        .filter(|(_, path)| path.is_file())
        .map(|(slot, path)| {
            let state = std::fs::read_to_string(&path).ok().and_then(|text| serde_json::from_str(&text).ok());
            (slot, path, state)
        })
        .collect();
    if weights.is_empty() && states.is_empty() {
        return Ok(None);
    }
    let mut best: Option<(PathBuf, RunState)> = None;
    for (slot, state_path, state) in &states {
        let slot = *slot;
        let Some(state) = state else {
            eprintln!("{}: unreadable, skipped", state_path.display());
            continue;
        };
        let matching = match state.checkpoint_crc32 {
            Some(crc) => weights.iter().find(|(_, c)| *c == Some(crc)).map(|(p, _)| p.clone()),
            // A run from before the checksum: its own slot's weights, if they load.
            None => {
                let path = run.join(CHECKPOINT_FILES[slot]);
                candle_core::safetensors::load(&path, &candle_core::Device::Cpu).is_ok().then_some(path)
            }
        };
        match matching {
            Some(path) if best.as_ref().is_none_or(|(_, b)| state.iteration > b.iteration) => {
                best = Some((path, state.clone()))
            }
            Some(_) => {}
            None => eprintln!(
                "{}: iteration {}, but no checkpoint file matches its checksum (torn), skipped",
                state_path.display(),
                state.iteration
            ),
        }
    }
    match best {
        Some((path, state)) => {
            if path.file_name() != Some(std::ffi::OsStr::new(CHECKPOINT_FILES[0])) {
                eprintln!("the newest checkpoint is torn: using {} (iteration {})", path.display(), state.iteration);
            }
            Ok(Some((path, state)))
        }
        None => anyhow::bail!(
            "{}: every checkpoint is torn or unreadable ({}); move the folder aside to start afresh",
            run.display(),
            weights
                .iter()
                .map(|(p, _)| p.display().to_string())
                .chain(states.iter().map(|(_, p, _)| p.display().to_string()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

pub(super) fn save(nets: &ActorCritic, state: &RunState, out: &Path) -> anyhow::Result<()> {
    // Both files written whole to temporaries and flushed to the disk first, then the newest
    // checkpoint moved to the previous slot and the temporaries renamed into place (atomic on one
    // file system). The state records the weights' CRC-32, so that whatever a crash or a bad disk
    // leaves, a resume finds a matching pair (see `intact_checkpoint`).
    let tmp = out.join("checkpoint.safetensors.tmp");
    let state_tmp = out.join("state.json.tmp");
    nets.vars.save(&tmp)?;
    let crc = crc32fast::hash(&std::fs::read(&tmp)?);
    std::fs::File::open(&tmp)?.sync_all()?;
    let state = RunState { checkpoint_crc32: Some(crc), ..state.clone() };
    let mut file = std::fs::File::create(&state_tmp)?;
    file.write_all(serde_json::to_string_pretty(&state)?.as_bytes())?;
    file.sync_all()?;
    // The newest pair moves to the previous slot only when it is intact: a torn newest (or the
    // weights of a save cut before its state was renamed) is dropped, and the good previous
    // pair stays where it is.
    let newest_intact = std::fs::read_to_string(out.join(STATE_FILES[0]))
        .ok()
        .and_then(|text| serde_json::from_str::<RunState>(&text).ok())
        .and_then(|s| s.checkpoint_crc32)
        .is_some_and(|crc| std::fs::read(out.join(CHECKPOINT_FILES[0])).is_ok_and(|b| crc32fast::hash(&b) == crc));
    for pair in [CHECKPOINT_FILES, STATE_FILES] {
        if out.join(pair[0]).is_file() {
            if newest_intact {
                std::fs::rename(out.join(pair[0]), out.join(pair[1]))?;
            } else {
                std::fs::remove_file(out.join(pair[0]))?;
            }
        }
    }
    std::fs::rename(&tmp, out.join(CHECKPOINT_FILES[0]))?;
    std::fs::rename(&state_tmp, out.join(STATE_FILES[0]))?;
    // The renames themselves reach the disk with the folder.
    std::fs::File::open(out)?.sync_all()?;
    Ok(())
}

/// Loads the checkpoint's tensors into the networks by name. Variables the checkpoint lacks (it
/// predates them: HIM's target encoder and prototypes came later) keep their fresh values, said.
pub(super) fn load_checkpoint(nets: &ActorCritic, path: &Path) -> anyhow::Result<()> {
    let saved =
        candle_core::safetensors::load(path, &nets.device).with_context(|| format!("loading {}", path.display()))?;
    let data = nets.vars.data().lock().expect("var map");
    let mut fresh = Vec::new();
    for (name, var) in data.iter() {
        match saved.get(name) {
            Some(t) => var.set(t).with_context(|| format!("{}: `{name}` has another shape", path.display()))?,
            None => fresh.push(name.clone()),
        }
    }
    if !fresh.is_empty() {
        fresh.sort();
        eprintln!("{}: not in the checkpoint, starting fresh: {}", path.display(), fresh.join(", "));
    }
    Ok(())
}

/// Whether `source` is a policy bundle (a folder with `manifest.json`) rather than a run folder
/// with a checkpoint.
pub(super) fn is_bundle_without_checkpoint(source: &Path) -> bool {
    source.join("manifest.json").is_file() && !CHECKPOINT_FILES.iter().any(|f| source.join(f).is_file())
}

/// Starts a run from a policy bundle in the layout [`super::export_bundle`] writes (`manifest.json`, the
/// one-graph HIM actor, FAME's encoder): an averaged bundle, a shipped one, or one of this layout
/// from elsewhere. Its estimator, head and encoder weights are set; the critic, HIM's target
/// network and prototypes keep their fresh initial values (a bundle has none). The bundle must be
/// the run's variant with the same observation, action and encoder layout.
pub fn warm_start_from_bundle(nets: &ActorCritic, manifest: &Manifest, bundle: &Path) -> anyhow::Result<()> {
    // Loaded as the runtime loads it: the manifest validated, its graphs read and checked
    // against it and against the robot, so that only a bundle that runs can be trained on.
    let theirs = crate::policy::PolicyBundle::load(bundle)?.manifest;
    anyhow::ensure!(
        theirs.variant == manifest.variant,
        "{}: a `{}` bundle, where the run trains `{}`",
        bundle.display(),
        theirs.variant.label(),
        manifest.variant.label()
    );
    // Everything that decides what the weights mean: the inputs, their scaling, the actions and
    // the gains they act through (the names and notes aside).
    let encoder_layout = |m: &Manifest| m.encoder.clone().map(|e| EncoderSpec { file: String::new(), ..e });
    let layouts = [
        ("observation", theirs.observation == manifest.observation),
        ("action", theirs.action == manifest.action),
        ("encoder (its inputs, force frame and scale, latent)", encoder_layout(&theirs) == encoder_layout(manifest)),
        ("joints", theirs.joints == manifest.joints),
        ("default pose", theirs.default_pose_rad == manifest.default_pose_rad),
        ("gains", theirs.kp == manifest.kp && theirs.kd == manifest.kd),
        ("control rate", theirs.control_rate_hz == manifest.control_rate_hz),
    ];
    if let Some((what, _)) = layouts.iter().find(|(_, same)| !same) {
        anyhow::bail!(
            "{}: its {what} differs from the run's `{}` networks",
            bundle.display(),
            manifest.variant.label()
        );
    }
    let ActorSpec::OneGraph { graph, .. } = &theirs.actor else {
        anyhow::bail!("{}: a two-graph actor cannot be trained on (the run's actor is one graph)", bundle.display());
    };
    let graph = bundle.join(graph);
    let layers = onnx_weights::dense_layers(&graph)?;
    let estimator_layers = nets.estimator.layer_count();
    anyhow::ensure!(
        layers.len() > estimator_layers,
        "{}: {} dense layers, too few for the estimator and the head",
        graph.display(),
        layers.len()
    );
    let encoder = match &theirs.encoder {
        Some(spec) => {
            let file = bundle.join(&spec.file);
            Some((onnx_weights::dense_layers(&file)?, file))
        }
        None => None,
    };
    // Every shape checked before any weight is set: a refused bundle leaves the networks as they were.
    let mut parts = vec![
        ("estimator", &layers[..estimator_layers], graph.clone()),
        ("head", &layers[estimator_layers..], graph.clone()),
    ];
    if let Some((encoder_layers, file)) = &encoder {
        parts.push(("encoder", encoder_layers.as_slice(), file.clone()));
    }
    for (net, part, file) in &parts {
        nets.check_layers(net, part).with_context(|| format!("{}: the {net}", file.display()))?;
    }
    for (net, part, _) in &parts {
        nets.set_layers(net, part)?;
    }
    Ok(())
}

/// Starts a run from another run's checkpoint (see [`TrainConfig::init_from`]): its weights,
/// with FAME's widened first layers embedded; its iteration count, env-steps, wall time and
/// learning rate; its metrics log (so the curve shows the whole history). ρ_a starts at 0 (the
/// caller carries a distilled source's on).
pub fn warm_start(nets: &ActorCritic, source: &Path, out: &Path) -> anyhow::Result<RunState> {
    let (path, mut state) =
        intact_checkpoint(source)?.with_context(|| format!("{}: no checkpoint to start from", source.display()))?;
    let saved =
        candle_core::safetensors::load(&path, &nets.device).with_context(|| format!("loading {}", path.display()))?;
    let o = nets.step_size - nets.latent_size;
    let l = nets.latent_size;
    let data = nets.vars.data().lock().expect("var map");
    for (name, var) in data.iter() {
        let Some(t) = saved.get(name) else { continue };
        if t.dims() == var.dims() {
            var.set(t)?;
            continue;
        }
        // Where the old input column lands: the estimator's history interleaves z after each
        // o; the head, critic and HIM target take z right after o_t.
        let column: Box<dyn Fn(usize) -> usize> = match name.as_str() {
            "estimator.layer0.weight" => Box::new(move |j| (j / o) * (o + l) + j % o),
            "head.layer0.weight" | "critic.layer0.weight" | "him_target.layer0.weight" => {
                Box::new(move |j| if j < o { j } else { j + l })
            }
            _ => anyhow::bail!("{}: `{name}` has shape {:?}, the network {:?}", path.display(), t.dims(), var.dims()),
        };
        let (rows, old_cols) = t.dims2()?;
        let (new_rows, new_cols) = var.dims2()?;
        anyhow::ensure!(
            rows == new_rows && old_cols > 0 && column(old_cols - 1) < new_cols,
            "{}: `{name}` {:?} does not embed in {:?}",
            path.display(),
            t.dims(),
            var.dims()
        );
        let old = t.to_vec2::<f32>()?;
        let mut new = vec![0.0f32; rows * new_cols];
        for (r, row) in old.iter().enumerate() {
            for (j, w) in row.iter().enumerate() {
                new[r * new_cols + column(j)] = *w;
            }
        }
        var.set(&candle_core::Tensor::from_vec(new, (rows, new_cols), &nets.device)?)?;
    }
    drop(data);
    state.curriculum_ratio = 0.0;
    state.checkpoint_crc32 = None;
    copy_metrics_up_to(&source.join("metrics.jsonl"), &out.join("metrics.jsonl"), state.iteration)?;
    Ok(state)
}

/// The state of a run folder's newest intact checkpoint.
pub(super) fn source_state(source: &Path) -> anyhow::Result<RunState> {
    let (_, state) =
        intact_checkpoint(source)?.with_context(|| format!("{}: no checkpoint to start from", source.display()))?;
    Ok(state)
}

/// The recipe a run folder was trained with (its `config.json`), if it says.
pub(super) fn source_recipe(source: &Path) -> Option<Recipe> {
    let text = std::fs::read_to_string(source.join("config.json")).ok()?;
    serde_json::from_str::<TrainConfig>(&text).ok().map(|c| c.recipe)
}

/// Writes to `to` the lines of the metrics log `from` up to `iteration` (none if `from` is absent).
pub(super) fn copy_metrics_up_to(from: &Path, to: &Path, iteration: usize) -> anyhow::Result<()> {
    if let Ok(text) = std::fs::read_to_string(from) {
        let kept: String = text
            .lines()
            .filter(|l| serde_json::from_str::<IterationMetrics>(l).is_ok_and(|m| m.iteration <= iteration))
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(to, kept)?;
    }
    Ok(())
}
