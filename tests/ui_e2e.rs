//! The UI end to end in a real headless Chromium (Debian's `chromium`, installed by .ci/run),
//! driven by playwright-core (web/e2e/ui.e2e.mjs) against a live server with the trained FAME
//! bundle (policies/fame) beside com_balance. Screenshots and results go to target/tmp/ui-e2e-<engine>/.

use std::path::PathBuf;
use std::process::Command;

/// The UI runs take turns: side by side on 2 cores both servers miss their real-time deadlines.
static ONE_UI_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The UI checks (web/e2e/ui.e2e.mjs) against a server on `physics`, in a folder of its own;
/// returns what the script printed, having asserted that it passed.
async fn run_ui(physics: fame::sim::Physics, engine_title: &str) -> String {
    let _turn = ONE_UI_AT_A_TIME.lock().await;
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    assert!(
        std::path::Path::new(&chromium).exists(),
        "no Chromium at {chromium}: `apt-get install chromium` (.ci/run does), or set CHROMIUM"
    );
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let policies = tmp.join(format!("ui-e2e-policies-{}", physics.name()));
    let _ = std::fs::remove_dir_all(&policies);
    // The trained FAME bundle: the latent panel is checked on a policy that stands.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let trained = policies.join("fame");
    std::fs::create_dir_all(&trained).unwrap();
    for entry in std::fs::read_dir(root.join("policies/fame")).expect("the trained FAME bundle in policies/fame") {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), trained.join(entry.file_name())).unwrap();
    }
    let server = fame::serve::start(&fame::serve::ServeOptions {
        controller: Some("com_balance".into()),
        robot: fame::backends::RobotChoice::Simulated(physics),
        ..fame::serve::ServeOptions::loopback(policies, tmp.join(format!("recordings-{}", physics.name())))
    })
    .await
    .unwrap();
    let artifacts = tmp.join(format!("ui-e2e-{}", physics.name()));
    let shot = artifacts.join("ui.png");
    let control_url = server.control_url();
    let engine_title = engine_title.to_string();
    let envs = [
        ("FAME_URL", control_url),
        ("FAME_ARTIFACTS", artifacts.display().to_string()),
        ("FAME_SWITCH_TO", "fame".to_string()),
        ("FAME_ENGINE", engine_title),
        ("CHROMIUM", chromium),
    ];
    let stdout = run_script("web/e2e/ui.e2e.mjs", envs.to_vec()).await;
    assert!(std::fs::metadata(&shot).map(|m| m.len() > 10_000).unwrap_or(false), "no screenshot at {}", shot.display());
    stdout
}

/// Runs an end-to-end script of `web/e2e/` with node (from `web/`, where playwright-core is);
/// prints what it printed and returns its stdout, having asserted that it passed.
async fn run_script(script: &'static str, envs: Vec<(&'static str, String)>) -> String {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let output = tokio::task::spawn_blocking(move || {
        Command::new("node").arg(root.join(script)).current_dir(root.join("web")).envs(envs).output().expect("run node")
    })
    .await
    .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    println!("{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    assert!(output.status.success(), "{script} failed:\n{stdout}");
    stdout
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ui_draws_drags_applies_forces_switches_and_resets() {
    let stdout = run_ui(fame::sim::Physics::Rapier, "rapier").await;
    for check in [
        "engine named",
        "robot drawn",
        "drag moves the left arm",
        "estimate converges",
        "drag pulls a force",
        "switch controller",
        "latent panel follows a load",
        "dynamic estimate near the truth",
        "estimator menu switches to quasi_static",
        "force_balance holds 5 kg in both hands",
        "fame holds 5 kg 30 s at C1 and C5",
        "control needs the token",
        "probe cloud follows the hand",
        "COM and support polygon drawn and moving",
        "legend and read-outs",
        "keyboard shortcuts",
        "history scrub",
        "fall said plainly, auto-reset",
        "reset to C3",
        "envelope probe draws a cloud",
        "record button saves",
    ] {
        assert!(stdout.contains(&format!("ok   {check}")), "`{check}` did not pass:\n{stdout}");
    }
}

/// `fame serve --physics mujoco`: the same page on MuJoCo, the robot stands and a 5 kg load
/// shows true and estimated forces (the whole script runs and passes; these are the checks the
/// engine decides).
#[cfg(feature = "mujoco")]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ui_runs_on_mujoco_and_holds_a_load() {
    let stdout = run_ui(fame::sim::Physics::Mujoco, "MuJoCo").await;
    for check in [
        "engine named",
        "robot drawn",
        "estimate converges",
        "dynamic estimate near the truth",
        "force_balance holds 5 kg in both hands",
        "fame holds 5 kg 30 s at C1 and C5",
    ] {
        assert!(stdout.contains(&format!("ok   {check}")), "`{check}` did not pass on MuJoCo:\n{stdout}");
    }
}

/// Unitree's meshes (`--meshes ../shared/h1_2/meshes`) with one download reset every time
/// (web/e2e/meshes.e2e.mjs): retried three times, then an orange stand-in and a note naming the
/// link; every other mesh drawn.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mesh_that_will_not_load_is_retried_then_stood_in_for() {
    let _turn = ONE_UI_AT_A_TIME.lock().await;
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let meshes = root.join("../shared/h1_2/meshes");
    assert!(meshes.is_dir(), "tests need ../shared beside the checkout (looked in {})", meshes.display());
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let server = fame::serve::start(&fame::serve::ServeOptions {
        meshes: Some(meshes),
        controller: Some("com_balance".into()),
        ..fame::serve::ServeOptions::loopback(tmp.join("no-policies"), tmp.join("recordings-meshes"))
    })
    .await
    .unwrap();
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    run_script("web/e2e/meshes.e2e.mjs", vec![("FAME_URL", server.control_url()), ("CHROMIUM", chromium)]).await;
}
