//! Rerun recordings of chosen evaluation trials (`fame eval --record C1:0,C3:12`). Trials are
//! deterministic, so a trial is recorded by running it again on its own, after the evaluation.

use std::path::{Path, PathBuf};

use super::{Protocol, TrialResult, TrialSpec, run_trial_observed};
use crate::control::ControlLoop;
use crate::model::urdf;
use crate::rerun_log::{Event, Sample, write_file};
use crate::sim::{SimConfig, Simulator};

/// `CONFIG:TRIAL` pairs, comma-separated.
pub fn parse_choices(text: &str) -> Result<Vec<(String, usize)>, String> {
    text.split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|pair| {
            let (config, trial) =
                pair.trim().split_once(':').ok_or_else(|| format!("`{pair}`: expected CONFIG:TRIAL, e.g. C1:0"))?;
            let trial = trial.parse().map_err(|_| format!("`{pair}`: the trial must be a number"))?;
            Ok((config.to_string(), trial))
        })
        .collect()
}

/// Runs `spec` with `controller` (a bundle of `policies`, or a built-in controller) and writes
/// its recording to `path`.
pub fn record_trial(
    policies: &super::runner::PolicySource,
    controller: &str,
    spec: &TrialSpec,
    protocol: &Protocol,
    path: &Path,
) -> anyhow::Result<TrialResult> {
    let bundles: Vec<(String, std::path::PathBuf)> = if crate::control::is_built_in(controller) {
        Vec::new()
    } else {
        vec![(controller.to_string(), policies.dir_of(controller))]
    };
    let mut sim = Simulator::h12(SimConfig::default())?;
    let mut control = ControlLoop::with_bundles(&bundles).map_err(|e| anyhow::anyhow!(e))?;
    let mut samples = Vec::new();
    let result = run_trial_observed(&mut sim, &mut control, controller, spec, protocol, &mut |tick| {
        samples.push(Sample::from_tick(&tick.sim.view_of(tick.state), &tick.state.measured, tick.report, tick.targets));
    })
    .map_err(|e| anyhow::anyhow!(e))?;
    let mut events = vec![
        (
            0.0,
            Event::Note(format!(
                "{controller}, {} trial {}, h_cmd {:.3} m",
                spec.config, spec.trial, spec.base_height_m
            )),
        ),
        (spec.force_onset_s, Event::ForceChange { forces_n: spec.forces_n }),
    ];
    if let (Some(t), reason) = (result.time_of_fall_s, &result.fall_reason) {
        events.push((t, Event::Fall { reason: reason.clone().unwrap_or_default() }));
    }
    let name = format!("{controller} {} trial {}", spec.config, spec.trial);
    write_file(path, urdf::h12(), &name, &samples, &events)?;
    Ok(result)
}

/// Where `fame eval --out DIR` puts a trial's recording.
pub fn recording_path(out: &Path, controller: &str, config: &str, trial: usize) -> PathBuf {
    out.join("recordings").join(format!("{controller}_{config}_{trial}.rrd"))
}
