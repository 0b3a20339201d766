//! Running the protocol: trials in parallel on all cores, one JSON line per finished trial
//! (flushed, so an interrupted run resumes where it stopped), a progress bar with ETA.

use std::collections::HashSet;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use super::{Protocol, TrialResult, run_trial};
use crate::control::ControlLoop;
use crate::model::JointTables;
use crate::policy::PolicyBundle;
use crate::sim::{SimConfig, Simulator};

#[derive(Clone, Debug)]
pub struct EvalRequest {
    pub controllers: Vec<String>,
    pub configs: Vec<String>,
    pub trials: usize,
    pub jobs: usize,
    pub out: PathBuf,
    /// Where bundles are looked up by controller name (`policies/`, and bundles named by path).
    pub policies: PolicySource,
    pub protocol: Protocol,
    pub progress: bool,
}

#[derive(Clone, Debug)]
pub struct EvalSummary {
    /// Every trial of the requested grid, resumed ones included.
    pub results: Vec<TrialResult>,
    pub new_trials: usize,
    pub wall_s: f64,
    /// Simulated seconds of the trials run now.
    pub sim_s: f64,
}

impl EvalSummary {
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
    pub folder: PathBuf,
    /// (controller name, bundle folder) for bundles outside `folder`.
    pub named: Vec<(String, PathBuf)>,
}

impl PolicySource {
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
            let (name, dir) = match entry.split_once('=') {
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
    let tables = JointTables::h12();
    for c in &request.configs {
        anyhow::ensure!(tables.preset(c).is_some(), "unknown configuration `{c}` (C1..C5, nominal)");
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
        let temporary = request.out.join("protocol.json.tmp");
        std::fs::write(&temporary, serde_json::to_string_pretty(&request.protocol)?)?;
        std::fs::rename(&temporary, &protocol_path)?;
    }
    let trials_path = request.out.join("trials.jsonl");
    let previous = read_done(&trials_path)?;
    let key = |c: &str, cfg: &str, t: usize| format!("{c}/{cfg}/{t}");
    let done: HashSet<String> = previous.iter().map(|r| key(&r.controller, &r.spec.config, r.spec.trial)).collect();
    let mut jobs = Vec::new();
    for config in &request.configs {
        for trial in 0..request.trials {
            for controller in &request.controllers {
                if !done.contains(&key(controller, config, trial)) {
                    jobs.push((controller.clone(), request.protocol.trial(config, trial)));
                }
            }
        }
    }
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
                let mut sim = match Simulator::h12(SimConfig::default()) {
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
                    if tx.send(run_trial(&mut sim, &mut control, controller, spec, protocol)).is_err() {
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
    let wanted: HashSet<String> = request
        .configs
        .iter()
        .flat_map(|cfg| (0..request.trials).flat_map(move |t| request.controllers.iter().map(move |c| key(c, cfg, t))))
        .collect();
    let mut results: Vec<TrialResult> = previous
        .into_iter()
        .chain(fresh)
        .filter(|r| wanted.contains(&key(&r.controller, &r.spec.config, r.spec.trial)))
        .collect();
    results.sort_by(|a, b| {
        (a.spec.config.as_str(), a.spec.trial, a.controller.as_str()).cmp(&(
            b.spec.config.as_str(),
            b.spec.trial,
            b.controller.as_str(),
        ))
    });
    Ok(EvalSummary { results, new_trials, wall_s: start.elapsed().as_secs_f64(), sim_s })
}
