//! The results table in the paper's layout (per configuration and the mean, per controller),
//! with 95 % confidence intervals and the paper's numbers beside ours, as markdown and CSV.

use std::collections::BTreeMap;
use std::fmt::Write;

use super::TrialResult;
use super::feasibility::Ceiling;
use crate::policy::Variant;

/// The paper's success rates (%), Table "success rates per configuration" (none for a policy
/// of another recipe).
pub fn paper_success_pct(variant: Variant, config: &str) -> Option<f64> {
    let (row, mean) = match variant {
        Variant::Base => ([0.0, 0.0, 31.8, 44.2, 71.2], 29.44),
        Variant::BaseCurr => ([61.2, 30.2, 52.4, 57.2, 56.0], 51.40),
        Variant::Fame => ([81.6, 50.0, 72.6, 79.6, 85.4], 73.84),
        Variant::Custom => return None,
    };
    match config {
        "mean" => Some(mean),
        c => {
            c.strip_prefix('C').and_then(|n| n.parse::<usize>().ok()).and_then(|n| row.get(n.wrapping_sub(1)).copied())
        }
    }
}

/// The Wilson score interval for `successes` of `n` at 95 %, in %.
pub fn wilson_95(successes: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 100.0);
    }
    let z = 1.959_964;
    let (n, p) = (n as f64, successes as f64 / n as f64);
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / (1.0 + z * z / n);
    (100.0 * (centre - half).max(0.0), 100.0 * (centre + half).min(1.0))
}

/// One controller's results on one configuration (or the mean over them).
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    /// Trials run.
    pub trials: usize,
    /// Trials stood without a fallback.
    pub successes: usize,
    /// Success rate, % (NaN with no trials; for `mean`, the mean of the per-configuration rates).
    pub success_pct: f64,
    /// Wilson 95 % interval of the success rate (low, high), %.
    pub ci_pct: (f64, f64),
}

/// (controller, config) -> cell; configs in the order given, and "mean" (of the per-config rates,
/// as the paper averages).
pub fn table(results: &[TrialResult], controllers: &[String], configs: &[String]) -> BTreeMap<(String, String), Cell> {
    let mut out = BTreeMap::new();
    for c in controllers {
        let mut rates = Vec::new();
        let (mut all_n, mut all_s) = (0, 0);
        for cfg in configs {
            let cell: Vec<&TrialResult> =
                results.iter().filter(|r| &r.controller == c && &r.spec.config == cfg).collect();
            let n = cell.len();
            // Results written before a fallback counted as a failure may say otherwise.
            let s = cell.iter().filter(|r| r.success && !r.fell_back).count();
            if n > 0 {
                rates.push(100.0 * s as f64 / n as f64);
            }
            all_n += n;
            all_s += s;
            out.insert(
                (c.clone(), cfg.clone()),
                Cell {
                    trials: n,
                    successes: s,
                    success_pct: if n > 0 { 100.0 * s as f64 / n as f64 } else { f64::NAN },
                    ci_pct: wilson_95(s, n),
                },
            );
        }
        let mean = if rates.is_empty() { f64::NAN } else { rates.iter().sum::<f64>() / rates.len() as f64 };
        out.insert(
            (c.clone(), "mean".into()),
            Cell { trials: all_n, successes: all_s, success_pct: mean, ci_pct: wilson_95(all_s, all_n) },
        );
    }
    out
}

/// Markdown: a row per configuration and the mean; per controller our rate with its interval,
/// and the paper's rate for the variant that controller is (where it is one of the paper's).
///
/// With `ceiling`, a last column gives the statically feasible fraction of the same trials (no
/// controller can do better); below the table, each controller's h_cmd tracking in the trials it
/// stood.
pub fn markdown(
    results: &[TrialResult],
    controllers: &[(String, Option<Variant>)],
    configs: &[String],
    title: &str,
    ceiling: Option<&BTreeMap<String, Ceiling>>,
) -> String {
    let controllers = &with_paper_figures(controllers);
    let names: Vec<String> = controllers.iter().map(|c| c.0.clone()).collect();
    let cells = table(results, &names, configs);
    let mut s = format!(
        "# {title}\n\nSuccess rate (%), 95 % Wilson interval in brackets; trials per cell in the CSV.\n\n| config |"
    );
    for (name, variant) in controllers {
        let _ = write!(s, " {name} |");
        if let Some(v) = variant {
            let _ = write!(s, " paper {} |", v.label());
        }
    }
    if ceiling.is_some() {
        s += " statically feasible |";
    }
    s += "\n|---|";
    for (_, variant) in controllers {
        s += "---|";
        if variant.is_some() {
            s += "---|";
        }
    }
    if ceiling.is_some() {
        s += "---|";
    }
    s += "\n";
    for cfg in configs.iter().map(String::as_str).chain(std::iter::once("mean")) {
        let _ = write!(s, "| {cfg} |");
        for (name, variant) in controllers {
            let c = &cells[&(name.clone(), cfg.to_string())];
            let _ = write!(s, " {:.1} [{:.1}, {:.1}] |", c.success_pct, c.ci_pct.0, c.ci_pct.1);
            if let Some(v) = variant {
                match paper_success_pct(*v, cfg) {
                    Some(p) => {
                        let _ = write!(s, " {p:.1} |");
                    }
                    None => s += " |",
                }
            }
        }
        if let Some(ceiling) = ceiling {
            match ceiling.get(cfg) {
                Some(c) => {
                    let _ = write!(s, " {:.1} |", c.feasible_pct);
                }
                None => s += " |",
            }
        }
        s += "\n";
    }
    let fallbacks: Vec<String> = names
        .iter()
        .filter_map(|c| {
            let n = results.iter().filter(|r| &r.controller == c && r.fell_back).count();
            (n > 0).then(|| format!("{c} {n}"))
        })
        .collect();
    if !fallbacks.is_empty() {
        s += "\nTrials in which the controller failed and `com_balance` took over (counted as failures): ";
        s += &fallbacks.join("; ");
        s += ".\n";
    }
    let tracking: Vec<String> = names.iter().filter_map(|c| height_tracking(results, c)).collect();
    if !tracking.is_empty() {
        s += "\nh_cmd tracking at the end, trials that stood: ";
        s += &tracking.join("; ");
        s += ".\n";
    }
    s += &by_height_markdown(results, &names, configs);
    s
}

/// Width of a commanded-height band in the by-height table, m.
const HEIGHT_BAND_M: f64 = 0.05;

/// Success per 5 cm band of the commanded height h_cmd, all configurations given pooled:
/// (band's lower edge in m, successes, trials) per controller, bands in ascending order. Where a
/// policy fails is mostly how deep it squats (the distilled FAME: 40 % below 0.75 m, 91 % at
/// 0.90-0.95 m), which the per-configuration table hides.
pub fn by_height(results: &[TrialResult], controller: &str, configs: &[String]) -> Vec<(f64, usize, usize)> {
    let mut bands: BTreeMap<i64, (usize, usize)> = BTreeMap::new();
    for r in results.iter().filter(|r| r.controller == controller && configs.contains(&r.spec.config)) {
        // A small epsilon keeps a height on a band's edge (0.75 m) in the band above it.
        let band = ((r.spec.base_height_m + 1e-9) / HEIGHT_BAND_M).floor() as i64;
        let cell = bands.entry(band).or_default();
        cell.0 += usize::from(r.success && !r.fell_back);
        cell.1 += 1;
    }
    bands.into_iter().map(|(band, (s, n))| (band as f64 * HEIGHT_BAND_M, s, n)).collect()
}

/// The by-height table in markdown (empty when no trial is in it).
fn by_height_markdown(results: &[TrialResult], controllers: &[String], configs: &[String]) -> String {
    let columns: Vec<Vec<(f64, usize, usize)>> = controllers.iter().map(|c| by_height(results, c, configs)).collect();
    let mut edges: Vec<f64> = columns.iter().flatten().map(|b| b.0).collect();
    edges.sort_by(f64::total_cmp);
    edges.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    if edges.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "\nSuccess (%) by commanded height h_cmd, all configurations pooled (trials in brackets):\n\n| h_cmd (m) |",
    );
    for c in controllers {
        let _ = write!(s, " {c} |");
    }
    s += "\n|---|";
    s += &"---|".repeat(controllers.len());
    s += "\n";
    for edge in edges {
        let _ = write!(s, "| {edge:.2}–{:.2} |", edge + HEIGHT_BAND_M);
        for column in &columns {
            match column.iter().find(|b| (b.0 - edge).abs() < 1e-9) {
                Some(&(_, ok, n)) => {
                    let _ = write!(s, " {:.0} ({n}) |", 100.0 * ok as f64 / n as f64);
                }
                None => s += " |",
            }
        }
        s += "\n";
    }
    s
}

/// "`controller`: median |h - h_cmd| X cm, Y % within 3 cm", over the trials it stood that
/// recorded their final height.
pub fn height_tracking(results: &[TrialResult], controller: &str) -> Option<String> {
    let mut errors: Vec<f64> = results
        .iter()
        .filter(|r| r.controller == controller && r.success)
        .filter_map(|r| r.final_base_height_m.map(|h| (h - r.spec.base_height_m).abs()))
        .collect();
    if errors.is_empty() {
        return None;
    }
    errors.sort_by(f64::total_cmp);
    let within = errors.iter().filter(|&&e| e <= 0.03).count();
    Some(format!(
        "{controller} median {:.1} cm, {:.0} % within 3 cm",
        100.0 * errors[errors.len() / 2],
        100.0 * within as f64 / errors.len() as f64
    ))
}

/// The controllers with the variant kept only where the paper has figures for it.
fn with_paper_figures(controllers: &[(String, Option<Variant>)]) -> Vec<(String, Option<Variant>)> {
    controllers.iter().map(|(name, v)| (name.clone(), v.filter(|v| *v != Variant::Custom))).collect()
}

/// CSV: a row per configuration (and `mean`) and controller with trials, successes, the rate and
/// its 95 % interval, the paper's rate where it has one, and the fallbacks.
pub fn csv(results: &[TrialResult], controllers: &[(String, Option<Variant>)], configs: &[String]) -> String {
    let controllers = &with_paper_figures(controllers);
    let names: Vec<String> = controllers.iter().map(|c| c.0.clone()).collect();
    let cells = table(results, &names, configs);
    let mut s =
        String::from("config,controller,trials,successes,success_pct,ci95_low_pct,ci95_high_pct,paper_pct,fallbacks\n");
    for cfg in configs.iter().map(String::as_str).chain(std::iter::once("mean")) {
        for (name, variant) in controllers {
            let c = &cells[&(name.clone(), cfg.to_string())];
            let paper = variant.and_then(|v| paper_success_pct(v, cfg)).map(|p| format!("{p:.2}")).unwrap_or_default();
            let fallbacks = results
                .iter()
                .filter(|r| &r.controller == name && (cfg == "mean" || r.spec.config == cfg) && r.fell_back)
                .filter(|r| cfg != "mean" || configs.contains(&r.spec.config))
                .count();
            let _ = writeln!(
                s,
                "{cfg},{name},{},{},{:.2},{:.2},{:.2},{paper},{fallbacks}",
                c.trials, c.successes, c.success_pct, c.ci_pct.0, c.ci_pct.1
            );
        }
    }
    s
}

/// Writes a run's reports into `out` from its results (one run, or merged shards: the same
/// files either way): `results.md` (returned), `results.csv`, and with `figures` the force
/// envelopes `figures/envelope_<config>_<controller>.png`.
pub fn write_run_reports(
    out: &std::path::Path,
    protocol: &super::Protocol,
    grid: &super::runner::Grid,
    results: &[TrialResult],
    figures: bool,
) -> anyhow::Result<String> {
    let assumed = protocol.assumed_joint_model();
    let mut joints = match protocol.joint_model.as_str() {
        "project" if assumed == "project" => String::new(),
        model if model == assumed => format!(", joint model {model}"),
        model => format!(", joint model {model} (the estimator assumes {assumed})"),
    };
    if let Some(randomize) = &protocol.randomize {
        joints.push_str(&format!(", {randomize}'s domain randomization"));
    }
    if protocol.physics != crate::sim::Physics::Rapier {
        joints.push_str(&format!(", on {}", protocol.physics.name()));
    }
    let title = format!(
        "Standing success under the paper's protocol ({} trials per cell, seed {}{}{joints})",
        grid.trials,
        protocol.seed,
        if protocol.oracle_forces { ", oracle forces" } else { "" }
    );
    // The statically feasible fraction of the same trials (a few ms per trial).
    let mut check = super::feasibility::FeasibilityCheck::h12(Default::default());
    let (ceiling, _) = super::feasibility::ceiling(&mut check, protocol, &grid.configs, grid.trials)
        .map_err(|e| anyhow::anyhow!(e))?;
    let md = markdown(results, &grid.controllers, &grid.configs, &title, Some(&ceiling));
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join("results.md"), &md)?;
    std::fs::write(out.join("results.csv"), csv(results, &grid.controllers, &grid.configs))?;
    if figures {
        let dir = out.join("figures");
        std::fs::create_dir_all(&dir)?;
        'figures: for cfg in &grid.configs {
            for (c, _) in &grid.controllers {
                let cell: Vec<&TrialResult> =
                    results.iter().filter(|r| &r.controller == c && &r.spec.config == cfg).collect();
                let path = dir.join(format!("envelope_{cfg}_{c}.png"));
                let title = format!(
                    "{cfg} {}: {} of {} trials stood {} s (green)",
                    c,
                    cell.iter().filter(|r| r.success).count(),
                    cell.len(),
                    protocol.horizon_s
                );
                if let Err(e) = super::plots::force_envelope(&path, &cell, &title) {
                    eprintln!("figures skipped: {e}");
                    break 'figures;
                }
            }
        }
    }
    Ok(md)
}
