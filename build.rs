//! Builds the browser UI (`web/`, Vite + three.js) into OUT_DIR and writes the table that embeds
//! it in the binary (`server/src/serve/assets.rs`), so no manual npm step is ever needed.
//!
//! `npm ci` runs when `web/node_modules` is missing or older than `web/package-lock.json`; then
//! `vite build`. Set FAME_WEB_DIST to a folder of already-built files to skip Node.js entirely.

use std::path::{Path, PathBuf};
use std::process::Command;

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let web = root.join("web");
    for watched in ["index.html", "src", "package.json", "package-lock.json", "vite.config.js"] {
        println!("cargo:rerun-if-changed=web/{watched}");
    }
    println!("cargo:rerun-if-env-changed=FAME_WEB_DIST");
    link_mujoco();
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    let dist = match std::env::var_os("FAME_WEB_DIST") {
        Some(dir) => PathBuf::from(dir),
        None => {
            let dist = out.join("web-dist");
            build_ui(&web, &dist);
            dist
        }
    };
    let mut files = Vec::new();
    collect(&dist, &dist, &mut files);
    files.sort();
    assert!(files.iter().any(|(p, _)| p == "/index.html"), "the UI build in {} has no index.html", dist.display());
    let mut table =
        String::from("/// Files of the built UI: (URL path, bytes).\npub static WEB_FILES: &[(&str, &[u8])] = &[\n");
    for (url, path) in &files {
        table.push_str(&format!("    ({url:?}, include_bytes!({:?})),\n", path.display().to_string()));
    }
    table.push_str("];\n");
    std::fs::write(out.join("web_assets.rs"), table).expect("write web_assets.rs");
}

/// With the `mujoco` feature, the binaries and tests find the MuJoCo library they were linked
/// against (mujoco-rs links it from MUJOCO_DYNAMIC_LINK_DIR but sets no run-time path), so they
/// run without LD_LIBRARY_PATH.
fn link_mujoco() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        return;
    }
    if let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", Path::new(&dir).display());
    }
}

fn build_ui(web: &Path, dist: &Path) {
    let npm = if cfg!(windows) { "npm.cmd" } else { "npm" };
    let modules = web.join("node_modules");
    let lock = web.join("package-lock.json");
    let stale = match (modified(&modules.join(".package-lock.json")), modified(&lock)) {
        (Some(installed), Some(locked)) => installed < locked,
        _ => true,
    };
    if stale {
        run(Command::new(npm).args(["ci", "--no-audit", "--no-fund", "--loglevel=error"]).current_dir(web), "npm ci");
    }
    run(
        Command::new(npm)
            .args(["exec", "--offline", "--", "vite", "build", "--logLevel", "warn", "--emptyOutDir", "--outDir"])
            .arg(dist)
            .current_dir(web),
        "vite build",
    );
}

fn run(command: &mut Command, what: &str) {
    let status = command.status().unwrap_or_else(|e| {
        panic!("{what}: could not start it ({e}). Building the UI needs Node.js >= 18 with npm on PATH (or FAME_WEB_DIST set to a built UI).")
    });
    assert!(status.success(), "{what} failed ({status}); see its output above");
}

fn modified(path: &Path) -> Option<std::time::SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

fn collect(base: &Path, dir: &Path, out: &mut Vec<(String, PathBuf)>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("read {}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            collect(base, &path, out);
        } else {
            let rel = path.strip_prefix(base).expect("under base").to_string_lossy().replace('\\', "/");
            out.push((format!("/{rel}"), path));
        }
    }
}
