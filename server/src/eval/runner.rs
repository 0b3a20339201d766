//! Running the protocol: trials in parallel on all cores, one JSON line per finished trial
//! (flushed, so an interrupted run resumes where it stopped), a progress bar with ETA.

use std::collections::HashSet;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::{Protocol, TrialResult, run_trial};
use crate::control::ControlLoop;
use crate::policy::PolicyBundle;
use crate::sim::SimConfig;

/// What `fame eval` asks [`run`] for: the grid, where its bundles are, the protocol and the output
/// folder.
#[derive(Clone, Debug)]
pub struct EvalRequest {
    /// Controllers to evaluate, by name (built-in or bundle).
    pub controllers: Vec<String>,
    /// Configurations to run (presets, or [`CURRICULUM_POSES`](super::CURRICULUM_POSES)).
    pub configs: Vec<String>,
    /// Trials per configuration and controller.
    pub trials: usize,
    /// Worker threads (at least 1, at most one per remaining trial).
    pub jobs: usize,
    /// Run folder: `protocol.json`, `grid.json` and `trials.jsonl` go here, and a run there
    /// resumes.
    pub out: PathBuf,
    /// Where bundles are looked up by controller name (`policies/`, and bundles named by path).
    pub policies: PolicySource,
    /// The protocol the trials are drawn and run under (a resumed folder must hold the same).
    pub protocol: Protocol,
    /// Show a progress bar with the ETA.
    pub progress: bool,
    /// Run only this slice of the grid: (K, N), the K-th of N (0-based).
    pub shard: Option<Shard>,
}

/// The K-th of N disjoint slices of an evaluation's grid (`fame eval --shard K/N`): grid entry
/// i (configurations, then trials, then controllers, in that order) belongs to slice i mod N,
/// so slices differ by one trial at most and mix configurations and controllers alike.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This slice's index K, 0-based.
    pub index: usize,
    /// Number of slices N.
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(text: &str) -> Result<Shard, String> {
        let parsed = text.split_once('/').and_then(|(k, n)| Some((k.trim().parse().ok()?, n.trim().parse().ok()?)));
        match parsed {
            Some((index, count)) if count > 0 && index < count => Ok(Shard { index, count }),
            _ => Err(format!("`{text}`: a shard is K/N with 0 <= K < N (e.g. 0/4)")),
        }
    }
}

/// What a run folder holds, beside its `protocol.json` (`grid.json`): the grid, the controllers'
/// variants (for the paper's columns), and the slice, so that `fame report` can merge folders
/// without the bundles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// Controller names with their bundle's variant (none for a built-in one), in grid order.
    pub controllers: Vec<(String, Option<crate::policy::Variant>)>,
    /// Per controller, a CRC-32 of its bundle's files (none for a built-in one): shards that
    /// ran other weights under the same name do not merge.
    #[serde(default)]
    pub bundle_crc32: Vec<Option<u32>>,
    /// Configurations of the grid, in order.
    pub configs: Vec<String>,
    /// Trials per configuration and controller.
    pub trials: usize,
    /// The slice of the grid this folder ran (0/1: all of it).
    pub shard: Shard,
}

impl Grid {
    /// The grid's entries in order (configuration, trial, controller), this slice's only.
    pub fn entries(&self) -> Vec<(String, String, usize)> {
        let mut out = Vec::new();
        let mut i = 0;
        for config in &self.configs {
            for trial in 0..self.trials {
                for (controller, _) in &self.controllers {
                    if i % self.shard.count == self.shard.index {
                        out.push((controller.clone(), config.clone(), trial));
                    }
                    i += 1;
                }
            }
        }
        out
    }
}

/// What a run ([`run`]) did.
#[derive(Clone, Debug)]
pub struct EvalSummary {
    /// Every trial of the requested grid, resumed ones included.
    pub results: Vec<TrialResult>,
    /// Trials run now (not resumed from `trials.jsonl`).
    pub new_trials: usize,
    /// Wall-clock time of this run, s.
    pub wall_s: f64,
    /// Simulated seconds of the trials run now.
    pub sim_s: f64,
}

impl EvalSummary {
    /// Simulated seconds per wall-clock second of this run (0 when no time passed).
    pub fn sim_seconds_per_wall_second(&self) -> f64 {
        if self.wall_s > 0.0 { self.sim_s / self.wall_s } else { 0.0 }
    }
}

/// The controller names `fame eval` can run: the built-in ones and every bundle folder.
pub fn available_controllers(policies_dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = crate::control::BUILT_IN.map(String::from).into();
    if let Ok(entries) = std::fs::read_dir(policies_dir) {
        let mut found: Vec<String> = entries
            .filter_map(|e| e.ok())
            .filter(|e| e.path().join("manifest.json").is_file())
            .filter_map(|e| e.file_name().to_str().map(String::from))
            .collect();
        found.sort();
        names.extend(found);
    }
    names
}

/// Where the bundles of policy controllers are: a folder of bundle folders (the folder's name is
/// the controller's), and bundles named on the command line by their own path.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PolicySource {
    /// Folder of bundle folders, each named as its controller.
    pub folder: PathBuf,
    /// (controller name, bundle folder) for bundles outside `folder`.
    pub named: Vec<(String, PathBuf)>,
}

impl PolicySource {
    /// Bundles from `folder` only, none named by path.
    pub fn folder(folder: impl Into<PathBuf>) -> PolicySource {
        PolicySource { folder: folder.into(), named: Vec::new() }
    }

    /// The bundle folder of controller `name`.
    pub fn dir_of(&self, name: &str) -> PathBuf {
        self.named.iter().find(|(n, _)| n == name).map_or_else(|| self.folder.join(name), |(_, d)| d.clone())
    }

    /// Reads controller entries as a user writes them: a built-in name or a bundle folder of
    /// `folder` by its name, `NAME=DIR` for a bundle anywhere, or a path (one with a `/`) whose
    /// last component names it. Returns the names, in order, and the source that finds them.
    pub fn with_entries(folder: impl Into<PathBuf>, entries: &[String]) -> Result<(Vec<String>, PolicySource), String> {
        let mut source = PolicySource::folder(folder);
        let mut names = Vec::new();
        for entry in entries {
            // NAME=DIR only where NAME is a plain name: `runs/lr=3e-4/bundle` is a path.
            let named = entry.split_once('=').filter(|(name, _)| !name.contains('/') && !name.contains('\\'));
            let (name, dir) = match named {
                Some((name, dir)) => (name.trim().to_string(), Some(PathBuf::from(dir))),
                None if entry.contains('/') => {
                    let dir = PathBuf::from(entry);
                    let name = dir
                        .file_name()
                        .and_then(|n| n.to_str())
                        .ok_or_else(|| format!("`{entry}`: a bundle path needs a folder name (or write NAME=DIR)"))?
                        .to_string();
                    (name, Some(dir))
                }
                None => (entry.clone(), None),
            };
            if name.is_empty() || names.contains(&name) {
                return Err(format!("`{entry}`: controller names must be given and distinct"));
            }
            // Names become file names (figures, recordings).
            if name.contains(['/', '\\', ',']) || name.starts_with('.') {
                return Err(format!("`{entry}`: `{name}` cannot name a controller (no /, \\, comma or leading dot)"));
            }
            if let Some(dir) = dir {
                if crate::control::is_built_in(&name) {
                    return Err(format!("`{entry}`: `{name}` is a built-in controller's name"));
                }
                source.named.push((name.clone(), dir));
            }
            names.push(name);
        }
        Ok((names, source))
    }
}

/// Loads the bundles behind `names` (all but the built-in controllers), failing with the
/// bundle's error.
pub fn load_bundles(names: &[String], policies: &PolicySource) -> anyhow::Result<Vec<(String, PolicyBundle)>> {
    let mut out = Vec::new();
    for name in names.iter().filter(|n| !crate::control::is_built_in(n)) {
        let dir = policies.dir_of(name);
        let bundle = PolicyBundle::load(&dir).map_err(|e| anyhow::anyhow!("controller `{name}`: {e}"))?;
        out.push((name.clone(), bundle));
    }
    Ok(out)
}

fn read_done(path: &Path) -> anyhow::Result<Vec<TrialResult>> {
    let Ok(file) = std::fs::File::open(path) else { return Ok(Vec::new()) };
    let mut out = Vec::new();
    for line in std::io::BufReader::new(file).lines() {
        let line = line?;
        // A line cut short by an interruption is simply run again.
        if let Ok(result) = serde_json::from_str::<TrialResult>(&line) {
            out.push(result);
        }
    }
    Ok(out)
}

/// Runs (or resumes) the grid controllers x configs x trials.
pub fn run(request: &EvalRequest) -> anyhow::Result<EvalSummary> {
    for c in &request.configs {
        anyhow::ensure!(
            super::is_configuration(c),
            "unknown configuration `{c}` (C1..C5, nominal, H1..H3, {})",
            super::CURRICULUM_POSES
        );
    }
    let bundles = load_bundles(&request.controllers, &request.policies)?;
    std::fs::create_dir_all(&request.out)?;
    let protocol_path = request.out.join("protocol.json");
    if protocol_path.is_file() {
        let previous: Protocol = serde_json::from_str(&std::fs::read_to_string(&protocol_path)?)?;
        anyhow::ensure!(
            previous == request.protocol,
            "{} holds a run of another protocol ({previous:?}); choose a new --out to start afresh",
            request.out.display()
        );
    } else {
        // Written whole or not at all: a kill mid-write must not leave a torn protocol behind.
        write_whole(&protocol_path, &serde_json::to_string_pretty(&request.protocol)?)?;
    }
    let grid = Grid {
        controllers: request
            .controllers
            .iter()
            .map(|c| (c.clone(), bundles.iter().find(|(n, _)| n == c).map(|(_, b)| b.manifest.variant)))
            .collect(),
        bundle_crc32: request
            .controllers
            .iter()
            .map(|c| bundles.iter().find(|(n, _)| n == c).map(|(_, b)| bundle_crc32(&b.dir)))
            .collect(),
        configs: request.configs.clone(),
        trials: request.trials,
        shard: request.shard.unwrap_or(Shard { index: 0, count: 1 }),
    };
    write_whole(&request.out.join("grid.json"), &serde_json::to_string_pretty(&grid)?)?;
    let trials_path = request.out.join("trials.jsonl");
    let previous = read_done(&trials_path)?;
    let key = |c: &str, cfg: &str, t: usize| format!("{c}/{cfg}/{t}");
    let done: HashSet<String> = previous.iter().map(|r| key(&r.controller, &r.spec.config, r.spec.trial)).collect();
    let entries = grid.entries();
    let jobs: Vec<(String, crate::eval::TrialSpec)> = entries
        .iter()
        .filter(|(controller, config, trial)| !done.contains(&key(controller, config, *trial)))
        .map(|(controller, config, trial)| (controller.clone(), request.protocol.trial(config, *trial)))
        .collect();
    let bar = if request.progress {
        let bar = indicatif::ProgressBar::new(jobs.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} trials  {elapsed} elapsed, ETA {eta}  {msg}")
                .expect("valid progress template"),
        );
        Some(bar)
    } else {
        None
    };
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(&trials_path)?;
    // A run killed mid-line left a fragment without its newline: end it, so the next result
    // starts a line of its own instead of being glued to the fragment (and lost with it).
    if std::fs::read(&trials_path).is_ok_and(|bytes| bytes.last().is_some_and(|&b| b != b'\n')) {
        writeln!(file)?;
    }
    let start = Instant::now();
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel::<Result<TrialResult, String>>();
    let workers = request.jobs.max(1).min(jobs.len().max(1));
    let mut fresh = Vec::new();
    let mut sim_s = 0.0;
    std::thread::scope(|s| -> anyhow::Result<()> {
        for _ in 0..workers {
            let tx = tx.clone();
            let (jobs, next, protocol) = (&jobs, &next, &request.protocol);
            let dirs: Vec<(String, PathBuf)> = bundles.iter().map(|(n, b)| (n.clone(), b.dir.clone())).collect();
            s.spawn(move || {
                // (A `random` joint model is drawn per trial; the worker starts on the reference.)
                let joint_model = match crate::model::JointModel::named(match protocol.joint_model.as_str() {
                    crate::model::joint_model::RANDOM => crate::model::joint_model::REFERENCE,
                    name => name,
                }) {
                    Ok(model) => model,
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                };
                let mut sim = match protocol.physics.open(SimConfig { joint_model, ..Default::default() }) {
                    Ok(sim) => sim,
                    Err(e) => {
                        let _ = tx.send(Err(e.to_string()));
                        return;
                    }
                };
                // Each worker loads its own copy (tract's run state is per thread); the main
                // thread has already loaded each once, so errors were reported there.
                let mut control = match ControlLoop::with_bundles(&dirs) {
                    Ok(control) => control,
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                };
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some((controller, spec)) = jobs.get(i) else { break };
                    if tx.send(run_trial(sim.as_mut(), &mut control, controller, spec, protocol)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for result in rx {
            let result = result.map_err(|e| anyhow::anyhow!(e))?;
            // One write per line: a kill leaves whole lines and at most one fragment.
            file.write_all(format!("{}\n", serde_json::to_string(&result)?).as_bytes())?;
            file.flush()?;
            sim_s += result.sim_time_s;
            if let Some(bar) = &bar {
                bar.inc(1);
                bar.set_message(format!("{:.0}x real time", sim_s / start.elapsed().as_secs_f64().max(1e-9)));
            }
            fresh.push(result);
        }
        Ok(())
    })?;
    if let Some(bar) = bar {
        bar.finish();
    }
    let new_trials = fresh.len();
    let wanted: HashSet<String> = entries.iter().map(|(c, cfg, t)| key(c, cfg, *t)).collect();
    let mut results: Vec<TrialResult> = previous
        .into_iter()
        .chain(fresh)
        .filter(|r| wanted.contains(&key(&r.controller, &r.spec.config, r.spec.trial)))
        .collect();
    sort_results(&mut results);
    Ok(EvalSummary { results, new_trials, wall_s: start.elapsed().as_secs_f64(), sim_s })
}

/// A CRC-32 of a bundle's manifest and ONNX graphs (names and bytes, in name order).
fn bundle_crc32(dir: &Path) -> u32 {
    let mut files: Vec<PathBuf> =
        std::fs::read_dir(dir).map(|e| e.filter_map(|e| e.ok()).map(|e| e.path()).collect()).unwrap_or_default();
    // What the runtime loads decides a bundle's identity: its manifest and graphs. A model card,
    // curves or notes beside them may change without making evaluations of the bundle stale.
    files.retain(|p| {
        p.is_file()
            && (p.file_name().is_some_and(|n| n == "manifest.json") || p.extension().is_some_and(|e| e == "onnx"))
    });
    files.sort();
    let mut hasher = crc32fast::Hasher::new();
    for f in files {
        hasher.update(f.file_name().map(|n| n.as_encoded_bytes()).unwrap_or_default());
        hasher.update(&std::fs::read(&f).unwrap_or_default());
    }
    hasher.finalize()
}

/// Results in one order whatever ran them: configuration, trial, controller.
pub fn sort_results(results: &mut [TrialResult]) {
    results.sort_by(|a, b| {
        (a.spec.config.as_str(), a.spec.trial, a.controller.as_str()).cmp(&(
            b.spec.config.as_str(),
            b.spec.trial,
            b.controller.as_str(),
        ))
    });
}

/// Writes `text` to `path` whole or not at all (a temporary, then a rename).
fn write_whole(path: &Path, text: &str) -> std::io::Result<()> {
    let temporary = path.with_extension("tmp");
    std::fs::write(&temporary, text)?;
    std::fs::rename(&temporary, path)
}

/// Run folders of one protocol (shards, or whole runs) merged: every trial of the grid exactly
/// once. Refuses folders of different protocols or grids, and says which trials are missing or
/// duplicated. Returns the protocol, the whole grid and the results in [`sort_results`] order.
pub fn merge(folders: &[PathBuf]) -> anyhow::Result<(Protocol, Grid, Vec<TrialResult>)> {
    anyhow::ensure!(!folders.is_empty(), "no run folders to merge");
    let read = |folder: &Path, name: &str| -> anyhow::Result<String> {
        let path = folder.join(name);
        std::fs::read_to_string(&path).with_context(|| format!("{}: not a run folder of `fame eval`", path.display()))
    };
    let mut protocol: Option<Protocol> = None;
    let mut whole: Option<Grid> = None;
    let mut shards = HashSet::new();
    let mut results = Vec::new();
    for folder in folders {
        let p: Protocol = serde_json::from_str(&read(folder, "protocol.json")?)?;
        let g: Grid = serde_json::from_str(&read(folder, "grid.json")?)?;
        match &protocol {
            Some(first) if *first != p => anyhow::bail!(
                "{} ran another protocol than {} ({p:?} vs {first:?})",
                folder.display(),
                folders[0].display()
            ),
            _ => protocol = Some(p),
        }
        let unsliced = Grid { shard: Shard { index: 0, count: 1 }, ..g.clone() };
        match &whole {
            Some(first) if first.bundle_crc32 != unsliced.bundle_crc32 => anyhow::bail!(
                "{} ran other bundle files under the same controller names than {}",
                folder.display(),
                folders[0].display()
            ),
            Some(first) if *first != unsliced => anyhow::bail!(
                "{} holds another grid (controllers, configurations or trials) than {}",
                folder.display(),
                folders[0].display()
            ),
            _ => whole = Some(unsliced),
        }
        anyhow::ensure!(
            shards.insert((g.shard.index, g.shard.count)),
            "{}: shard {}/{} given twice",
            folder.display(),
            g.shard.index,
            g.shard.count
        );
        let wanted: HashSet<(String, String, usize)> = g.entries().into_iter().collect();
        results.extend(
            read_done(&folder.join("trials.jsonl"))?
                .into_iter()
                .filter(|r| wanted.contains(&(r.controller.clone(), r.spec.config.clone(), r.spec.trial))),
        );
    }
    let (protocol, whole) = (protocol.expect("one folder at least"), whole.expect("one folder at least"));
    let mut seen: std::collections::HashMap<(String, String, usize), usize> = Default::default();
    for r in &results {
        *seen.entry((r.controller.clone(), r.spec.config.clone(), r.spec.trial)).or_default() += 1;
    }
    let describe = |keys: Vec<&(String, String, usize)>| -> String {
        let shown: Vec<String> = keys.iter().take(5).map(|(c, cfg, t)| format!("{c} {cfg} #{t}")).collect();
        format!("{} ({}{})", keys.len(), shown.join(", "), if keys.len() > 5 { ", …" } else { "" })
    };
    let expected = whole.entries();
    let missing: Vec<&(String, String, usize)> = expected.iter().filter(|k| !seen.contains_key(*k)).collect();
    let mut duplicated: Vec<&(String, String, usize)> = seen.iter().filter(|(_, n)| **n > 1).map(|(k, _)| k).collect();
    duplicated.sort();
    anyhow::ensure!(duplicated.is_empty(), "trials found more than once: {}", describe(duplicated));
    anyhow::ensure!(
        missing.is_empty(),
        "trials missing: {} (an unfinished or absent shard: rerun it, it resumes)",
        describe(missing)
    );
    sort_results(&mut results);
    Ok((protocol, whole, results))
}
