//! The evaluation: the protocol's sampling (distribution and bounds), the success criterion,
//! determinism and resuming, the report's statistics, and a small protocol through `fame eval`.

use std::path::PathBuf;

use fame::control::ControlLoop;
use fame::eval::report::{by_height, markdown, paper_success_pct, wilson_95};
use fame::eval::runner::{EvalRequest, run};
use fame::eval::{Protocol, TrialResult, TrialSpec, run_trial};
use fame::model::{JointTables, urdf};
use fame::policy::Variant;
use fame::sim::{SimConfig, Simulator};

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn sampling_follows_the_papers_distributions() {
    let protocol = Protocol::default();
    let n = 20_000;
    let specs: Vec<TrialSpec> = (0..n).map(|i| protocol.trial("C2", i)).collect();
    let mut sums = [0.0; 3];
    let mut squares = [0.0; 3];
    let mut h = 0.0;
    for s in &specs {
        for hand in s.forces_n {
            for (axis, f) in hand.iter().enumerate() {
                assert!(f.abs() <= protocol.force_range_n[axis]);
                sums[axis] += f;
                squares[axis] += f * f;
            }
        }
        assert!((0.7..=1.0).contains(&s.base_height_m));
        h += s.base_height_m;
    }
    let samples = 2.0 * n as f64;
    for axis in 0..3 {
        let a = protocol.force_range_n[axis];
        let mean = sums[axis] / samples;
        let variance = squares[axis] / samples - mean * mean;
        // U(-a, a): mean 0, variance a^2 / 3; the standard error of the mean is a / sqrt(3 samples).
        assert!(mean.abs() < 4.0 * a / (3.0 * samples).sqrt(), "axis {axis} mean {mean}");
        assert!((variance / (a * a / 3.0) - 1.0).abs() < 0.03, "axis {axis} variance {variance}");
    }
    assert!((h / n as f64 - 0.85).abs() < 0.003);
    // Reproducible, distinct across trials and across configurations.
    assert_eq!(protocol.trial("C2", 17), specs[17]);
    assert_ne!(protocol.trial("C2", 18).forces_n, specs[17].forces_n);
    assert_ne!(protocol.trial("C3", 17).forces_n, specs[17].forces_n);
    let other = Protocol { seed: 8, ..Protocol::default() };
    assert_ne!(other.trial("C2", 17).forces_n, specs[17].forces_n);
}

#[test]
fn success_means_standing_the_whole_horizon() {
    let tables = JointTables::h12();
    let mut sim = Simulator::h12(SimConfig::default()).unwrap();
    let mut control = ControlLoop::new(urdf::h12(), tables, vec![]);
    let protocol = Protocol { horizon_s: 3.0, ..Default::default() };
    let calm = TrialSpec {
        config: "C4".into(),
        trial: 0,
        forces_n: [[0.0; 3]; 2],
        base_height_m: 1.0,
        force_onset_s: 0.0,
        upper_body_rad: None,
        pose_chosen_at_s: None,
    };
    let r = run_trial(&mut sim, &mut control, "com_balance", &calm, &protocol).unwrap();
    assert!(r.success && r.time_of_fall_s.is_none());
    assert!((r.sim_time_s - 3.0).abs() < 1e-6);
    let shove = TrialSpec { forces_n: [[150.0, 0.0, 0.0], [150.0, 0.0, 0.0]], ..calm.clone() };
    let r = run_trial(&mut sim, &mut control, "com_balance", &shove, &protocol).unwrap();
    assert!(!r.success);
    let t = r.time_of_fall_s.unwrap();
    assert!(t > 0.0 && t < 3.0 && r.fall_reason.is_some(), "{r:?}");
    assert!(
        matches!(run_trial(&mut sim, &mut control, "nobody", &calm, &protocol), Err(e) if e.contains("no controller"))
    );
}

fn request(out: PathBuf, jobs: usize) -> EvalRequest {
    EvalRequest {
        controllers: vec!["com_balance".into()],
        configs: vec!["C1".into(), "C3".into()],
        trials: 3,
        jobs,
        out,
        policies: fame::eval::runner::PolicySource::folder("policies"),
        protocol: Protocol { horizon_s: 2.0, ..Default::default() },
        progress: false,
        shard: None,
    }
}

#[test]
fn deterministic_whatever_the_workers_and_resumable() {
    let a = run(&request(tmp("eval_a"), 2)).unwrap();
    assert_eq!((a.results.len(), a.new_trials), (6, 6));
    let b = run(&request(tmp("eval_b"), 1)).unwrap();
    assert_eq!(a.results, b.results);
    // Running again finds everything done.
    let again = run(&request(PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("eval_a"), 2)).unwrap();
    assert_eq!((again.new_trials, again.results.clone()), (0, a.results.clone()));
    // Interrupted after two trials, with a half-written third line: the rest are run, once.
    let dir = tmp("eval_c");
    std::fs::create_dir_all(&dir).unwrap();
    let lines =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("eval_a/trials.jsonl")).unwrap();
    let mut partial: String = lines.lines().take(2).map(|l| format!("{l}\n")).collect();
    partial += &lines.lines().nth(2).unwrap()[..20];
    std::fs::write(dir.join("trials.jsonl"), partial).unwrap();
    std::fs::copy(PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("eval_a/protocol.json"), dir.join("protocol.json"))
        .unwrap();
    let c = run(&request(dir.clone(), 2)).unwrap();
    assert_eq!(c.new_trials, 4);
    assert_eq!(c.results, a.results);
    // Another protocol in the same folder is refused.
    let mut other = request(dir, 2);
    other.protocol.seed = 99;
    assert!(run(&other).unwrap_err().to_string().contains("another protocol"));
}

#[test]
fn report_statistics() {
    let (lo, hi) = wilson_95(50, 100);
    assert!((lo - 40.38).abs() < 0.05 && (hi - 59.62).abs() < 0.05, "{lo} {hi}");
    let (lo, hi) = wilson_95(0, 500);
    assert!(lo < 1e-9 && (hi - 0.76).abs() < 0.01, "{lo} {hi}");
    assert_eq!(paper_success_pct(Variant::Fame, "C5"), Some(85.4));
    assert_eq!(paper_success_pct(Variant::BaseCurr, "mean"), Some(51.40));
    assert_eq!(paper_success_pct(Variant::Base, "C1"), Some(0.0));
    assert_eq!(paper_success_pct(Variant::Base, "nominal"), None);
}

/// The by-height table pools the configurations asked for, bins h_cmd by 5 cm (a height on an
/// edge in the band above it), and counts a fallback as a failure, as the main table does.
#[test]
fn success_by_commanded_height_is_binned_per_5_cm() {
    let trial = |config: &str, h: f64, success: bool, fell_back: bool| TrialResult {
        controller: "p".into(),
        spec: TrialSpec {
            config: config.into(),
            trial: 0,
            forces_n: [[0.0; 3]; 2],
            base_height_m: h,
            force_onset_s: 0.0,
            upper_body_rad: None,
            pose_chosen_at_s: None,
        },
        success,
        time_of_fall_s: (!success).then_some(2.0),
        fall_reason: None,
        sim_time_s: 10.0,
        fell_back,
        final_base_height_m: None,
    };
    let results = vec![
        trial("C1", 0.71, false, false),
        trial("C2", 0.74, true, false),
        trial("C1", 0.75, true, false),
        trial("C1", 0.93, true, false),
        trial("C2", 0.99, true, true),
        trial("C3", 0.72, true, false),
    ];
    let configs = vec!["C1".to_string(), "C2".to_string()];
    let bands = by_height(&results, "p", &configs);
    let edges: Vec<i64> = bands.iter().map(|b| (b.0 * 100.0).round() as i64).collect();
    assert_eq!(edges, [70, 75, 90, 95]);
    assert_eq!(bands.iter().map(|b| (b.1, b.2)).collect::<Vec<_>>(), [(1, 2), (1, 1), (1, 1), (0, 1)]);
    let md = markdown(&results, &[("p".into(), None)], &configs, "t", None);
    assert!(md.contains("| 0.70–0.75 | 50 (2) |"), "{md}");
    assert!(md.contains("| 0.95–1.00 | 0 (1) |"), "{md}");
}

/// CI's small protocol through the real command: tables, CSV, JSON lines and figures appear.
#[test]
fn fame_eval_writes_reports_and_figures() {
    let out = tmp("eval_cli");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_fame"))
        .args([
            "eval",
            "--controllers",
            "com_balance",
            "--configs",
            "C1,C4",
            "--trials",
            "4",
            "--horizon",
            "3",
            "--jobs",
            "2",
        ])
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("| C1 |") && md.contains("| mean |") && md.contains("com_balance"), "{md}");
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3);
    let lines = std::fs::read_to_string(out.join("trials.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 8);
    for cfg in ["C1", "C4"] {
        let png = out.join(format!("figures/envelope_{cfg}_com_balance.png"));
        let bytes = std::fs::read(&png).unwrap_or_default();
        assert!(bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG"), "{}", png.display());
    }
}

#[test]
fn probes_find_the_edges() {
    use fame::eval::probes::{Hands, ProbeRig, largest_step_load, sphere_directions};
    let dirs = sphere_directions(200);
    let mean = dirs.iter().fold([0.0; 3], |m, d| [m[0] + d[0], m[1] + d[1], m[2] + d[2]]);
    assert!(dirs.iter().all(|d| ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - 1.0).abs() < 1e-12));
    assert!(mean.iter().all(|m| (m / 200.0).abs() < 0.02), "{mean:?}");

    let protocol = Protocol { horizon_s: 3.0, ..Default::default() };
    let mut rig = ProbeRig::new(&[]).unwrap();
    let tolerance = 0.5;
    let kg = largest_step_load(&mut rig, "com_balance", "C4", Hands::Both, 20.0, tolerance, 1.0, &protocol).unwrap();
    assert!(kg > 0.0 && kg < 20.0, "{kg}");
    // The answer is an edge: that mass stands, a little more does not.
    let g = 9.81;
    let hang = |m: f64| [[0.0, 0.0, -m * g], [0.0, 0.0, -m * g]];
    assert!(rig.stands("com_balance", "C4", hang(kg), 1.0, &protocol).unwrap());
    assert!(!rig.stands("com_balance", "C4", hang(kg + 2.0 * tolerance), 1.0, &protocol).unwrap());
}

/// `fame eval` killed (SIGKILL) ten times at arbitrary moments, then run to the end, writes the
/// same trials as a run never interrupted: none lost, none counted twice.
#[test]
fn killed_and_rerun_evaluations_lose_nothing() {
    let args = |out: &PathBuf| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_fame"));
        cmd.args(["eval", "--controllers", "com_balance", "--configs", "C1,C3", "--trials", "10"])
            .args(["--horizon", "2", "--jobs", "2", "--no-figures"])
            .arg("--out")
            .arg(out)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        cmd
    };
    let read = |out: &PathBuf| -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(out.join("trials.jsonl")).unwrap();
        text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
    };
    let clean = tmp("eval_clean");
    assert!(args(&clean).status().unwrap().success());
    let killed = tmp("eval_killed");
    // Kill moments spread over start-up, the trials and the reports (a fixed pseudo-random draw).
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    for _ in 0..10 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let mut child = args(&killed).spawn().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(100 + x % 900));
        let _ = child.kill();
        let _ = child.wait();
    }
    assert!(args(&killed).status().unwrap().success());
    let key = |r: &serde_json::Value| format!("{}/{}/{}", r["controller"], r["config"], r["trial"]);
    let mut a = read(&clean);
    let mut b = read(&killed);
    let keys: std::collections::HashSet<String> = b.iter().map(key).collect();
    assert_eq!(keys.len(), b.len(), "a trial was written twice");
    a.sort_by_key(key);
    b.sort_by_key(key);
    assert_eq!(a.len(), 20);
    assert_eq!(a, b, "the interrupted evaluation differs from the clean one");
    let md = |out: &PathBuf| std::fs::read_to_string(out.join("results.md")).unwrap();
    assert_eq!(md(&clean), md(&killed));
}
