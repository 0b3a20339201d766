//! Docs that cannot rot: every path the tracked markdown names exists (tools/check-doc-paths.py,
//! which must also catch a broken one), every ```` ```sh quick ```` block of the README and the
//! guides runs to success within a minute, and the WebSocket reference lists the client's
//! messages exactly as the protocol declares them.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn check_paths(files: &[&Path]) -> std::process::Output {
    Command::new("python3")
        .arg(root().join("tools/check-doc-paths.py"))
        .args(files)
        .current_dir(root())
        .output()
        .unwrap()
}

#[test]
fn every_path_the_docs_name_exists_and_a_broken_one_is_caught() {
    let out = check_paths(&[]);
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "broken paths in the docs:\n{text}");
    // The checker must fail on a file that names a path that is not there.
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("docs-check");
    std::fs::create_dir_all(&dir).unwrap();
    let broken = dir.join("broken.md");
    std::fs::write(&broken, "See `server/src/no_such_module.rs` and [the guide](docs/guide/nowhere.md).\n").unwrap();
    let out = check_paths(&[&broken]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success(), "the checker passed a broken file: {text}");
    assert!(text.contains("no_such_module.rs"), "{text}");
}

/// The commands of every `sh quick` block of the tracked markdown, in order.
fn quick_commands() -> Vec<(String, String)> {
    let listed = Command::new("git").args(["ls-files", "*.md"]).current_dir(root()).output().unwrap();
    let mut out = Vec::new();
    for file in String::from_utf8_lossy(&listed.stdout).lines() {
        let Ok(text) = std::fs::read_to_string(root().join(file)) else { continue };
        let mut inside = false;
        for line in text.lines() {
            if line.trim_start().starts_with("```") {
                inside = !inside && line.trim() == "```sh quick";
                continue;
            }
            if inside && !line.trim().is_empty() && !line.trim_start().starts_with('#') {
                out.push((file.to_string(), line.trim().to_string()));
            }
        }
    }
    out
}

#[test]
fn every_quick_command_of_the_docs_runs() {
    let commands = quick_commands();
    assert!(commands.len() >= 3, "the docs have only {} quick commands: {commands:?}", commands.len());
    // `cargo run --release --` is the binary this suite built (no second build inside a test).
    let fame = env!("CARGO_BIN_EXE_fame");
    for (file, command) in commands {
        let line = command.replace("cargo run --release --", fame);
        let started = Instant::now();
        let mut child = Command::new("sh")
            .args(["-c", &line])
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let status = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break status;
            }
            if started.elapsed() > Duration::from_secs(60) {
                let _ = child.kill();
                panic!("{file}: `{command}` ran past a minute");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut stderr = String::new();
        use std::io::Read;
        child.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
        assert!(status.success(), "{file}: `{command}` failed ({status}):\n{stderr}");
    }
}

#[test]
fn the_protocol_reference_lists_every_client_message_in_order() {
    let text = std::fs::read_to_string(root().join("docs/reference/protocol.md")).unwrap();
    let section = text.split("## Client → server").nth(1).expect("a client-to-server section");
    let section = section.split("\n## ").next().unwrap();
    let listed: Vec<&str> = section
        .lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .filter_map(|l| l.split('`').next())
        .filter(|name| *name != "type")
        .collect();
    assert_eq!(listed, fame::serve::protocol::MESSAGE_TYPES.to_vec());
}
