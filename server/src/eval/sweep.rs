//! Probe sweeps: many envelope probes (controllers x poses x hands) from one sweep file, run
//! whole or as the K-th of N shards (one task of a Slurm array or a Kubernetes Indexed Job),
//! resumable, and merged into one report (`fame report`) that equals a one-machine run's.
//!
//! A sweep file (TOML):
//!
//! ```toml
//! directions = 26        # per probe, spread over the sphere
//! max_force_n = 120.0
//! tolerance_n = 2.0
//! horizon_s = 10.0
//! [[probe]]
//! controller = "com_balance"
//! config = "C1"           # a preset, or `upper_body_rad = [15 angles]` with `config` naming it
//! hands = "both"          # left, right or both
//! ```

use std::collections::{BTreeMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::Protocol;
use super::probes::{EnvelopePoint, Hands, directional_envelope};
use super::runner::{PolicySource, Shard};

fn default_directions() -> usize {
    26
}
fn default_max_force() -> f64 {
    120.0
}
fn default_tolerance() -> f64 {
    2.0
}
fn default_horizon() -> f64 {
    10.0
}

/// A sweep file: the probe settings shared by every probe, and the probes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// Force directions per probe, spread over the sphere (default 26).
    #[serde(default = "default_directions")]
    pub directions: usize,
    /// Largest force magnitude tried, N (default 120).
    #[serde(default = "default_max_force")]
    pub max_force_n: f64,
    /// Bisection stops when the toppling magnitude is known this closely, N (default 2).
    #[serde(default = "default_tolerance")]
    pub tolerance_n: f64,
    /// How long each trial runs, s (default 10, at most 600).
    #[serde(default = "default_horizon")]
    pub horizon_s: f64,
    /// The probes, `[[probe]]` tables in the file.
    #[serde(rename = "probe")]
    pub probes: Vec<ProbeEntry>,
}

/// One probe of a sweep: a controller, a pose and the hands the force acts on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProbeEntry {
    /// Name of the controller probed.
    pub controller: String,
    /// The configuration: a preset, or the name of the pose in `upper_body_rad`.
    pub config: String,
    /// Which hands the force acts on.
    pub hands: Hands,
    /// A pose of its own (15 upper-body angles, rad) instead of the preset `config` names.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upper_body_rad: Option<Vec<f64>>,
}

/// One finished probe (a line of `probes.jsonl`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProbeResult {
    /// The probe's place in the sweep file.
    pub index: usize,
    /// The probe as the sweep file gives it.
    pub entry: ProbeEntry,
    /// The pose does not stand even unloaded (then no points).
    #[serde(default)]
    pub falls_unloaded: bool,
    /// The envelope, one point per direction (none if it falls unloaded).
    pub points: Vec<EnvelopePoint>,
}

impl ProbeResult {
    /// The smallest toppling force over the directions, N (`None`: nothing toppled it).
    pub fn weakest_n(&self) -> Option<f64> {
        self.points.iter().filter(|p| p.toppled).map(|p| p.critical_n).min_by(f64::total_cmp)
    }
}

impl Sweep {
    /// Reads and checks a sweep file (TOML): at least one probe and one direction, positive finite
    /// force, tolerance and horizon.
    pub fn read(path: &Path) -> anyhow::Result<Sweep> {
        let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
        let sweep: Sweep = toml::from_str(&text).with_context(|| format!("sweep file {}", path.display()))?;
        anyhow::ensure!(!sweep.probes.is_empty(), "{}: no [[probe]]", path.display());
        anyhow::ensure!(sweep.directions > 0, "{}: directions must be at least 1", path.display());
        let positive = |v: f64| v.is_finite() && v > 0.0;
        anyhow::ensure!(
            positive(sweep.max_force_n) && positive(sweep.tolerance_n) && positive(sweep.horizon_s),
            "{}: max_force_n, tolerance_n and horizon_s must be finite and positive",
            path.display()
        );
        anyhow::ensure!(sweep.horizon_s <= 600.0, "{}: horizon_s above 600 s", path.display());
        Ok(sweep)
    }

    /// The indices of the probes in `shard` (index mod N = K).
    pub fn indices(&self, shard: Shard) -> Vec<usize> {
        (0..self.probes.len()).filter(|i| i % shard.count == shard.index).collect()
    }
}

/// What a sweep folder holds beside `probes.jsonl`: the sweep and the slice (`sweep.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepRun {
    /// The sweep this folder runs.
    pub sweep: Sweep,
    /// The slice of the sweep's probes this folder runs.
    pub shard: Shard,
}

fn read_results(path: &Path) -> Vec<ProbeResult> {
    let Ok(text) = std::fs::read_to_string(path) else { return Vec::new() };
    // A line cut short by a kill is simply run again.
    text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
}

/// Runs (or resumes) the sweep's probes of `shard` into `out/probes.jsonl`, one line per probe
/// as it finishes; `progress` gets (probes done, probes of this slice).
pub fn run(
    sweep: &Sweep,
    shard: Shard,
    policies: &PolicySource,
    out: &Path,
    jobs: usize,
    progress: &dyn Fn(usize, usize),
) -> anyhow::Result<Vec<ProbeResult>> {
    std::fs::create_dir_all(out)?;
    let run_path = out.join("sweep.json");
    let this = SweepRun { sweep: sweep.clone(), shard };
    if let Ok(text) = std::fs::read_to_string(&run_path) {
        let previous: SweepRun = serde_json::from_str(&text)?;
        anyhow::ensure!(previous == this, "{} holds another sweep or shard; choose a new --out", out.display());
    } else {
        std::fs::write(&run_path, serde_json::to_string_pretty(&this)?)?;
    }
    let results_path = out.join("probes.jsonl");
    let mut results = read_results(&results_path);
    let done: HashSet<usize> = results.iter().map(|r| r.index).collect();
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(&results_path)?;
    if std::fs::read(&results_path).is_ok_and(|b| b.last().is_some_and(|&c| c != b'\n')) {
        writeln!(file)?;
    }
    let todo: Vec<usize> = sweep.indices(shard).into_iter().filter(|i| !done.contains(i)).collect();
    let total = sweep.indices(shard).len();
    let protocol = Protocol { horizon_s: sweep.horizon_s, ..Default::default() };
    for index in todo {
        let entry = &sweep.probes[index];
        let (names, source) = PolicySource::with_entries(&policies.folder, std::slice::from_ref(&entry.controller))
            .map_err(|e| anyhow::anyhow!("probe {index}: {e}"))?;
        let source = PolicySource { named: [policies.named.clone(), source.named].concat(), ..source };
        let bundles: Vec<(String, PathBuf)> = super::runner::load_bundles(&names, &source)?
            .into_iter()
            .map(|(name, bundle)| (name, bundle.dir))
            .collect();
        let points = directional_envelope(
            &bundles,
            &names[0],
            &entry.config,
            entry.upper_body_rad.as_deref(),
            entry.hands,
            sweep.directions,
            sweep.max_force_n,
            sweep.tolerance_n,
            &protocol,
            jobs,
            &|_, _| {},
            None,
        );
        let (points, falls_unloaded) = match points {
            Ok(points) => (points, false),
            Err(super::probes::EnvelopeError::FallsUnloaded) => (Vec::new(), true),
            Err(e) => anyhow::bail!("probe {index} ({} {}): {e}", entry.controller, entry.config),
        };
        let result = ProbeResult { index, entry: entry.clone(), falls_unloaded, points };
        file.write_all(format!("{}\n", serde_json::to_string(&result)?).as_bytes())?;
        file.flush()?;
        results.push(result);
        progress(results.len(), total);
    }
    let wanted: HashSet<usize> = sweep.indices(shard).into_iter().collect();
    results.retain(|r| wanted.contains(&r.index));
    results.sort_by_key(|r| r.index);
    Ok(results)
}

/// Whether `folder` is a sweep's (else an evaluation's).
pub fn is_sweep_folder(folder: &Path) -> bool {
    folder.join("sweep.json").is_file()
}

/// Sweep folders (shards, or whole runs) of one sweep merged: every probe exactly once; other
/// sweeps, missing and duplicated probes refused by name.
pub fn merge(folders: &[PathBuf]) -> anyhow::Result<(Sweep, Vec<ProbeResult>)> {
    let mut sweep: Option<Sweep> = None;
    let mut shards = HashSet::new();
    let mut results = Vec::new();
    for folder in folders {
        let path = folder.join("sweep.json");
        let run: SweepRun = serde_json::from_str(
            &std::fs::read_to_string(&path).with_context(|| format!("{}: not a sweep folder", path.display()))?,
        )?;
        match &sweep {
            Some(first) if *first != run.sweep => {
                anyhow::bail!("{} ran another sweep than {}", folder.display(), folders[0].display())
            }
            _ => sweep = Some(run.sweep.clone()),
        }
        anyhow::ensure!(
            shards.insert((run.shard.index, run.shard.count)),
            "{}: shard {}/{} given twice",
            folder.display(),
            run.shard.index,
            run.shard.count
        );
        let wanted: HashSet<usize> = run.sweep.indices(run.shard).into_iter().collect();
        results.extend(read_results(&folder.join("probes.jsonl")).into_iter().filter(|r| wanted.contains(&r.index)));
    }
    let sweep = sweep.context("no sweep folders to merge")?;
    let mut count: BTreeMap<usize, usize> = BTreeMap::new();
    for r in &results {
        *count.entry(r.index).or_default() += 1;
    }
    let duplicated: Vec<usize> = count.iter().filter(|(_, n)| **n > 1).map(|(i, _)| *i).collect();
    anyhow::ensure!(duplicated.is_empty(), "probes found more than once: {duplicated:?}");
    let missing: Vec<usize> = (0..sweep.probes.len()).filter(|i| !count.contains_key(i)).collect();
    anyhow::ensure!(
        missing.is_empty(),
        "probes missing: {missing:?} (an unfinished or absent shard: rerun it, it resumes)"
    );
    results.sort_by_key(|r| r.index);
    Ok((sweep, results))
}

/// The sweep's table: per probe the smallest toppling force and how many directions toppled it.
pub fn markdown(sweep: &Sweep, results: &[ProbeResult]) -> String {
    let mut s = format!(
        "# Envelope sweep: {} probes, {} directions each, up to {} N, {} s\n\n\
         | # | controller | pose | hands | smallest toppling force (N) | directions toppled |\n|---|---|---|---|---|---|\n",
        sweep.probes.len(),
        sweep.directions,
        sweep.max_force_n,
        sweep.horizon_s
    );
    for r in results {
        let toppled = r.points.iter().filter(|p| p.toppled).count();
        let weakest = match r.weakest_n() {
            _ if r.falls_unloaded => "falls with no load".to_string(),
            Some(f) => format!("{f:.1}"),
            None => format!("none up to {}", sweep.max_force_n),
        };
        s += &format!(
            "| {} | {} | {} | {:?} | {weakest} | {toppled} of {} |\n",
            r.index,
            r.entry.controller,
            r.entry.config,
            r.entry.hands,
            r.points.len()
        );
    }
    s
}

/// Writes a merged (or whole) sweep's `probes.jsonl`, `sweep.json` (as one whole run) and
/// `sweep.md` into `out`; returns the table.
pub fn write_merged(out: &Path, sweep: &Sweep, results: &[ProbeResult]) -> anyhow::Result<String> {
    std::fs::create_dir_all(out)?;
    let run = SweepRun { sweep: sweep.clone(), shard: Shard { index: 0, count: 1 } };
    std::fs::write(out.join("sweep.json"), serde_json::to_string_pretty(&run)?)?;
    let mut lines = String::new();
    for r in results {
        lines += &serde_json::to_string(r)?;
        lines.push('\n');
    }
    std::fs::write(out.join("probes.jsonl"), lines)?;
    let md = markdown(sweep, results);
    std::fs::write(out.join("sweep.md"), &md)?;
    Ok(md)
}
