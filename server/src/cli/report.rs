//! `fame report`: the folders of sharded `fame eval` runs or probe sweeps merged into one.

use std::path::PathBuf;

use anyhow::Result;

/// `fame report`: shards merged into one run's folder.
pub fn run(out: &std::path::Path, folders: &[PathBuf], no_figures: bool) -> Result<()> {
    use fame::eval::{report, runner, sweep};
    let same = |a: &std::path::Path, b: &std::path::Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    };
    if let Some(input) = folders.iter().find(|f| same(f, out)) {
        anyhow::bail!("--out {} is one of the folders to merge: choose another", input.display());
    }
    if folders.iter().all(|f| sweep::is_sweep_folder(f)) {
        let (plan, results) = sweep::merge(folders)?;
        print!("{}", sweep::write_merged(out, &plan, &results)?);
        println!("\nmerged {} probes from {} folders into {}", results.len(), folders.len(), out.display());
        return Ok(());
    }
    anyhow::ensure!(
        !folders.iter().any(|f| sweep::is_sweep_folder(f)),
        "the folders mix evaluation runs and probe sweeps"
    );
    let (protocol, grid, results) = runner::merge(folders)?;
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join("protocol.json"), serde_json::to_string_pretty(&protocol)?)?;
    std::fs::write(out.join("grid.json"), serde_json::to_string_pretty(&grid)?)?;
    let mut lines = String::new();
    for r in &results {
        lines += &serde_json::to_string(r)?;
        lines.push('\n');
    }
    std::fs::write(out.join("trials.jsonl"), lines)?;
    let md = report::write_run_reports(out, &protocol, &grid, &results, !no_figures)?;
    print!("{md}");
    println!("\nmerged {} trials from {} folders into {}", results.len(), folders.len(), out.display());
    Ok(())
}
