//! The UI end to end in a real headless Chromium (Debian's `chromium`, installed by .ci/run),
//! driven by playwright-core (web/e2e/ui.e2e.mjs) against a live server with a fixture FAME
//! bundle beside com_balance. Screenshots and results go to target/tmp/ui-e2e/.

use std::path::PathBuf;
use std::process::Command;

use fame::policy::onnx_writer::HistoryOrder;
use fame::policy::{Manifest, PaperNetworks, Variant, write_bundle};
use rand::SeedableRng;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ui_draws_drags_applies_forces_switches_and_resets() {
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    assert!(
        std::path::Path::new(&chromium).exists(),
        "no Chromium at {chromium}: `apt-get install chromium` (.ci/run does), or set CHROMIUM"
    );
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let policies = tmp.join("ui-e2e-policies");
    let _ = std::fs::remove_dir_all(&policies);
    let manifest = Manifest::paper(Variant::Fame, "fame_fixture", HistoryOrder::NewestFirst);
    let mut nets = PaperNetworks::random(&manifest, &mut rand::rngs::StdRng::seed_from_u64(5));
    // Small head weights: the fixture's actions stay small, so the switch does not topple it at once.
    for layer in &mut nets.head.layers {
        layer.weight.iter_mut().for_each(|w| *w *= 0.05);
    }
    write_bundle(&policies.join("fame_fixture"), &manifest, &nets.graphs(&manifest)).unwrap();
    let server = fame::serve::start(&fame::serve::ServeOptions {
        controller: Some("com_balance".into()),
        ..fame::serve::ServeOptions::loopback(policies, tmp.join("recordings"))
    })
    .await
    .unwrap();
    let artifacts = tmp.join("ui-e2e");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let addr = server.addr;
    let output = tokio::task::spawn_blocking(move || {
        Command::new("node")
            .arg(root.join("web/e2e/ui.e2e.mjs"))
            .current_dir(root.join("web"))
            .env("FAME_URL", format!("http://{addr}"))
            .env("FAME_ARTIFACTS", &artifacts)
            .env("FAME_SWITCH_TO", "fame_fixture")
            .env("CHROMIUM", chromium)
            .output()
            .expect("run node")
    })
    .await
    .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    assert!(output.status.success(), "UI checks failed:\n{stdout}");
    for check in [
        "robot drawn",
        "drag moves the left arm",
        "estimate converges",
        "drag pulls a force",
        "switch controller",
        "reset to C3",
        "envelope probe draws a cloud",
        "record button saves",
    ] {
        assert!(stdout.contains(&format!("ok   {check}")), "`{check}` did not pass:\n{stdout}");
    }
    let shot = tmp.join("ui-e2e/ui.png");
    assert!(std::fs::metadata(&shot).map(|m| m.len() > 10_000).unwrap_or(false), "no screenshot at {}", shot.display());
}
