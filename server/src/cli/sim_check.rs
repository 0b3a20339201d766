//! `fame sim-check`: the simulator's validation scenarios, as a short report (or JSON); with
//! `--physics mujoco`, MuJoCo's figures beside rapier's, each against a stated tolerance.

use std::fmt::Write;
use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;

use fame::model::{JointModel, JointTables};
use fame::sim::Physics;
use fame::sim::validation::{self, PassiveFall, RobustnessReport, SweepReport};

use super::{print_report, run_reference_script};

/// One engine's validation figures.
#[derive(Clone, Debug, Serialize)]
struct Figures {
    physics: Physics,
    passive_fall: PassiveFall,
    sag_worst_error_rad: f64,
    static_torque_worst_relative_error: f64,
    /// Worst per-axis error of the quasi-static and the dynamic estimator, settled, N.
    estimator_static_worst_axis_error_n: [f64; 2],
    estimator_sweep: Vec<SweepReport>,
    robustness: Vec<RobustnessReport>,
    reset_restores_initial_state: bool,
}

fn measure(physics: Physics, joint_model: &JointModel) -> Figures {
    let tables = JointTables::h12();
    let passive_fall = validation::passive_fall(physics, 5.0, joint_model);
    let sag = validation::fixed_base_sag(physics, 6.0, joint_model);
    let sag_worst_error_rad = sag.iter().map(|c| c.error()).fold(0.0, f64::max);
    let mut static_worst = 0.0f64;
    let mut estimator_worst = [0.0f64; 2];
    for preset in tables.presets.iter().filter(|p| p.id.starts_with('C')) {
        for c in validation::static_arm_torques(physics, &preset.q_ub, 2.0, joint_model) {
            if c.predicted.abs() > 1.0 {
                static_worst = static_worst.max(c.error() / c.predicted.abs());
            }
        }
        for kind in fame::estimator::EstimatorKind::ALL {
            for case in validation::estimator_static(physics, &preset.id, 40.0, 3.0, kind, joint_model) {
                estimator_worst[kind as usize] = estimator_worst[kind as usize].max(case.max_axis_error_n);
            }
        }
    }
    let estimator_sweep =
        validation::estimator_sweep(physics, nalgebra::Vector3::new(0.0, 12.0, -16.0), 1.0, 6.0, None, joint_model);
    let (robustness, reset_restores_initial_state) = validation::robustness(physics, joint_model);
    Figures {
        physics,
        passive_fall,
        sag_worst_error_rad,
        static_torque_worst_relative_error: static_worst,
        estimator_static_worst_axis_error_n: estimator_worst,
        estimator_sweep,
        robustness,
        reset_restores_initial_state,
    }
}

/// A figure of both engines and how far apart they may be.
#[derive(Clone, Debug, Serialize)]
struct Agreement {
    what: String,
    rapier: f64,
    mujoco: f64,
    tolerance: f64,
    within: bool,
}

fn agreement(what: &str, rapier: f64, mujoco: f64, tolerance: f64) -> Agreement {
    Agreement { what: what.into(), rapier, mujoco, tolerance, within: (rapier - mujoco).abs() <= tolerance }
}

/// The figures both engines must agree on, with their tolerances: the fall within 0.15 s (the
/// contact models differ: rapier's is rigid, MuJoCo's soft), the PD sag and the holding torques
/// to solver precision, the estimators' figures within 0.05 N settled and 0.1 N in the sweep.
fn agreements(rapier: &Figures, mujoco: &Figures) -> Vec<Agreement> {
    // (A robot that never fell is at the horizon: both never falling agree.)
    let fall = |f: &Figures| f.passive_fall.time_to_fall_s.unwrap_or(5.0);
    let mut out = vec![
        agreement("passive fall, s", fall(rapier), fall(mujoco), 0.15),
        agreement(
            "fixed-base PD sag, worst error against gravity's prediction, rad",
            rapier.sag_worst_error_rad,
            mujoco.sag_worst_error_rad,
            1e-5,
        ),
        agreement(
            "holding torques against gravity torques, worst relative error",
            rapier.static_torque_worst_relative_error,
            mujoco.static_torque_worst_relative_error,
            1e-3,
        ),
    ];
    for kind in fame::estimator::EstimatorKind::ALL {
        let k = kind as usize;
        out.push(agreement(
            &format!("{kind:?} estimator settled, 40 N in 26 directions, worst per-axis error, N"),
            rapier.estimator_static_worst_axis_error_n[k],
            mujoco.estimator_static_worst_axis_error_n[k],
            0.05,
        ));
    }
    for (r, m) in rapier.estimator_sweep.iter().zip(&mujoco.estimator_sweep) {
        out.push(agreement(
            &format!("{:?} estimator in the 1 rad/s arm sweep, RMSE, N", r.estimator),
            r.rmse_n,
            m.rmse_n,
            0.1,
        ));
    }
    out
}

fn write_figures(out: &mut String, f: &Figures) -> std::fmt::Result {
    let name = f.physics.name();
    let fall_s = f.passive_fall.time_to_fall_s.map(|t| format!("{t:.3} s")).unwrap_or_else(|| "never".into());
    writeln!(out, "[{name}] passive PD at the training gains, released standing: pelvis below 0.6 m after {fall_s}")?;
    writeln!(
        out,
        "[{name}] pelvis fixed, PD sag against gravity's prediction: worst error {:.2e} rad",
        f.sag_worst_error_rad
    )?;
    writeln!(
        out,
        "[{name}] static arm torques in C1-C5 against gravity torques: worst {:.2e} %",
        f.static_torque_worst_relative_error * 100.0
    )?;
    writeln!(
        out,
        "[{name}] estimators, C1-C5, 40 N in 26 directions, settled: worst per-axis error quasi_static {:.3} N, dynamic {:.3} N",
        f.estimator_static_worst_axis_error_n[0], f.estimator_static_worst_axis_error_n[1]
    )?;
    for s in &f.estimator_sweep {
        writeln!(
            out,
            "[{name}] {} estimator during a {:.1} rad/s arm sweep under 20 N: RMSE {:.2} N, max {:.2} N",
            s.estimator, s.peak_joint_speed_radps, s.rmse_n, s.max_error_n
        )?;
    }
    for r in &f.robustness {
        writeln!(
            out,
            "[{name}] {}: finite {}, diverged {}, worst past a limit {:.3} rad, pelvis speed <= {:.2} m/s",
            r.scenario, r.all_finite, r.diverged, r.worst_limit_violation_rad, r.max_pelvis_speed_mps
        )?;
    }
    writeln!(out, "[{name}] reset restores the initial state exactly: {}", f.reset_restores_initial_state)
}

pub fn run(json: bool, mujoco: bool, python: Option<String>, joint_model: JointModel, physics: Physics) -> Result<()> {
    physics.require()?;
    let mujoco_fall = if mujoco {
        let mjcf = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/h1_2/h1_2_handless.xml");
        Some(run_reference_script(python, "mujoco_reference.py", &[mjcf.display().to_string(), "fall".into()]))
    } else {
        None
    };
    let rapier = measure(Physics::Rapier, &joint_model);
    let other = (physics != Physics::Rapier).then(|| measure(physics, &joint_model));
    let compared = other.as_ref().map(|o| agreements(&rapier, o)).unwrap_or_default();
    let sound =
        |f: &Figures| f.robustness.iter().all(|r| r.all_finite && !r.diverged) && f.reset_restores_initial_state;
    let passed = compared.iter().all(|a| a.within) && sound(&rapier) && other.as_ref().is_none_or(sound);
    let report = serde_json::json!({
        "joint_model": joint_model.name,
        "rapier": rapier,
        "other_engine": other,
        "agreement": compared,
        "mujoco_passive_fall_on_unitrees_mjcf": mujoco_fall.as_ref().map(|r| r.as_ref().map_err(|e| e.to_string()).ok()),
        "passed": passed,
    });
    print_report(json, &report, |out| {
        writeln!(out, "joint model: {} (the simulator applies it, the estimators assume it)", joint_model.name)?;
        write_figures(out, &rapier)?;
        if let Some(other) = &other {
            write_figures(out, other)?;
            writeln!(out, "side by side (rapier | {} | tolerance):", physics.name())?;
            for a in &compared {
                let verdict = if a.within { "ok" } else { "BEYOND" };
                writeln!(
                    out,
                    "  {:<80} {:>10.4} | {:>10.4} | {:.2e}  {verdict}",
                    a.what, a.rapier, a.mujoco, a.tolerance
                )?;
            }
        }
        if let Some(Ok(m)) = &mujoco_fall {
            writeln!(
                out,
                "MuJoCo's Python on Unitree's MJCF, same set-up: passive fall {:.3} s",
                m["time_to_fall_s"].as_f64().unwrap_or(f64::NAN)
            )?;
        }
        Ok(())
    })?;
    anyhow::ensure!(passed, "sim-check: a figure is beyond its tolerance or a robustness scenario failed (above)");
    Ok(())
}
