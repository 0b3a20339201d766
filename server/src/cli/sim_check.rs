//! `fame sim-check`: the simulator's validation scenarios, as a short report (or JSON).

use std::fmt::Write;
use std::path::PathBuf;

use anyhow::Result;

use fame::model::JointTables;

use super::{print_report, run_reference_script};

pub fn run(json: bool, mujoco: bool, python: Option<String>, joint_model: fame::model::JointModel) -> Result<()> {
    use fame::sim::validation;
    let tables = JointTables::h12();
    let fall = validation::passive_fall(5.0, &joint_model);
    let mujoco_fall = if mujoco {
        let mjcf = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/h1_2/h1_2_handless.xml");
        Some(run_reference_script(python, "mujoco_reference.py", &[mjcf.display().to_string(), "fall".into()]))
    } else {
        None
    };
    let sag = validation::fixed_base_sag(6.0, &joint_model);
    let sag_worst = sag.iter().map(|c| c.error()).fold(0.0, f64::max);
    let mut static_worst = 0.0f64;
    let mut estimator_worst = [0.0f64; 2];
    for preset in tables.presets.iter().filter(|p| p.id.starts_with('C')) {
        for c in validation::static_arm_torques(&preset.q_ub, 2.0, &joint_model) {
            if c.predicted.abs() > 1.0 {
                static_worst = static_worst.max(c.error() / c.predicted.abs());
            }
        }
        for kind in fame::estimator::EstimatorKind::ALL {
            for case in validation::estimator_static(&preset.id, 40.0, 3.0, kind, &joint_model) {
                estimator_worst[kind as usize] = estimator_worst[kind as usize].max(case.max_axis_error_n);
            }
        }
    }
    let sweep = validation::estimator_sweep(nalgebra::Vector3::new(0.0, 12.0, -16.0), 1.0, 6.0, None, &joint_model);
    let (robustness, reset_exact) = validation::robustness(&joint_model);
    let report = serde_json::json!({
        "joint_model": joint_model.name,
        "passive_fall": fall,
        "mujoco_passive_fall": mujoco_fall.as_ref().map(|r| r.as_ref().map_err(|e| e.to_string()).ok()),
        "sag_worst_error_rad": sag_worst,
        "static_torque_worst_relative_error": static_worst,
        "estimator_static_worst_axis_error_n": {
            "quasi_static": estimator_worst[0],
            "dynamic": estimator_worst[1],
        },
        "estimator_sweep": sweep,
        "robustness": robustness,
        "reset_restores_initial_state": reset_exact,
    });
    print_report(json, &report, |out| {
        writeln!(out, "joint model: {} (the simulator applies it, the estimators assume it)", joint_model.name)?;
        let fall_s = fall.time_to_fall_s.map(|t| format!("{t:.3} s")).unwrap_or_else(|| "never".into());
        writeln!(out, "passive PD at the training gains, released standing: pelvis below 0.6 m after {fall_s}")?;
        if let Some(Ok(m)) = &mujoco_fall {
            writeln!(
                out,
                "  MuJoCo on Unitree's MJCF, same set-up: {:.3} s",
                m["time_to_fall_s"].as_f64().unwrap_or(f64::NAN)
            )?;
        }
        writeln!(out, "pelvis fixed, PD sag against gravity's prediction: worst error {sag_worst:.2e} rad")?;
        writeln!(out, "static arm torques in C1-C5 against gravity torques: worst {:.2e} %", static_worst * 100.0)?;
        writeln!(
            out,
            "estimators, C1-C5, 40 N in 26 directions, settled: worst per-axis error quasi_static {:.3} N, dynamic {:.3} N",
            estimator_worst[0], estimator_worst[1]
        )?;
        for s in &sweep {
            writeln!(
                out,
                "{} estimator during a {:.1} rad/s arm sweep under 20 N: RMSE {:.2} N, max {:.2} N",
                s.estimator, s.peak_joint_speed_radps, s.rmse_n, s.max_error_n
            )?;
        }
        for r in &robustness {
            writeln!(
                out,
                "{}: finite {}, worst past a limit {:.3} rad, pelvis speed <= {:.2} m/s",
                r.scenario, r.all_finite, r.worst_limit_violation_rad, r.max_pelvis_speed_mps
            )?;
        }
        writeln!(out, "reset restores the initial state exactly: {reset_exact}")?;
        Ok(())
    })
}
