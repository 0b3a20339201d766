//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;

/// `../shared` beside the checkout (Unitree's official files; read only by tests and benchmarks).
pub fn shared_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared");
    assert!(dir.join("h1_2").is_dir(), "tests need ../shared beside the checkout (looked in {})", dir.display());
    dir
}

pub fn official_urdf() -> PathBuf {
    shared_dir().join("h1_2/h1_2_handless.urdf")
}

/// The Python that has the reference packages: $FAME_PYTHON (set by tests/run_all.sh), else python3.
pub fn python() -> String {
    std::env::var("FAME_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// Runs a reference script from tests/reference; panics with its stderr when it fails, and says
/// how to install the references when the module is missing.
pub fn run_reference(script: &str, args: &[&str]) -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/reference").join(script);
    let output = Command::new(python())
        .arg(&path)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {} ({e}); run the suite with tests/run_all.sh", python()));
    let stderr = String::from_utf8_lossy(&output.stderr).to_string();
    if !output.status.success() {
        panic!(
            "{script} failed (is the reference installed? `bash tests/run_all.sh` sets it up, or pip install -r tests/reference/requirements.txt):\n{stderr}"
        );
    }
    String::from_utf8_lossy(&output.stdout).to_string()
}

/// Compares two numbers to the suite's reference tolerance: 1e-6 relative or 1e-9 absolute.
pub fn agree(ours: f64, reference: f64) -> bool {
    let diff = (ours - reference).abs();
    diff <= 1e-9 || diff <= 1e-6 * reference.abs()
}

/// Tracks the worst disagreement seen, for a readable failure message.
#[derive(Default, Debug)]
pub struct Worst {
    pub failures: Vec<String>,
    pub max_abs: f64,
    pub compared: usize,
}

impl Worst {
    pub fn check(&mut self, what: impl FnOnce() -> String, ours: f64, reference: f64) {
        self.compared += 1;
        let diff = (ours - reference).abs();
        self.max_abs = self.max_abs.max(diff);
        if !agree(ours, reference) && self.failures.len() < 20 {
            self.failures.push(format!("{}: ours {ours:.12e} reference {reference:.12e}", what()));
        }
    }

    pub fn assert_ok(&self, label: &str) {
        assert!(
            self.failures.is_empty(),
            "{label}: {} disagreements, e.g.\n{}",
            self.failures.len(),
            self.failures.join("\n")
        );
        eprintln!("{label}: {} values agree, max |diff| {:.2e}", self.compared, self.max_abs);
    }
}
