//! Diagnostic: where a distilled student parts from its teacher on the paper's protocol.
//!
//! Runs protocol trials of a policy bundle and ticks `force_balance` beside it on the same
//! sensors (the true hand forces, as in distillation's labelling), so that every control tick
//! gives the expert's label for the state the student is in. Prints, per configuration, the
//! student's squared error to the label (raw action units) per leg joint and per time window,
//! for trials that stood and trials that fell.
//!
//! `cargo run --release --example shadow_expert -- policies/fame 40` (bundle, trials per
//! configuration). Variations: `FAME_CONFIGS=C1,C3`, `FAME_ZERO_FORCES=1`, `FAME_ONSET_S=2`,
//! `FAME_TRACE=C3` (a time series of two trials), `FAME_MOVE_ARMS=1` (the arms start nominal
//! and move to the configuration's pose from t = 1 s; the student and the expert alone).

use fame::control::{Controller, ForceBalanceController, Targets, TickInput};
use fame::eval::{Protocol, run_trial_observed};
use fame::model::JointTables;
use fame::policy::PolicyBundle;
use fame::sim::{SimConfig, Simulator};
use fame::train::env::command_as_action;

const WINDOWS_S: [f64; 6] = [0.0, 0.5, 1.0, 1.5, 2.0, 3.0];

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).map(String::as_str).unwrap_or("policies/fame");
    let trials: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(40);
    let tables = JointTables::h12();
    let model = fame::model::urdf::h12();

    let bundle = PolicyBundle::load(std::path::Path::new(dir)).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut control =
        fame::control::ControlLoop::with_bundles(&[("student".into(), dir.into())]).map_err(|e| anyhow::anyhow!(e))?;
    // Variations for a diagnosis: FAME_CONFIGS=C1,C3  FAME_ZERO_FORCES=1  FAME_ONSET_S=2
    let mut protocol = Protocol::default();
    if std::env::var("FAME_ZERO_FORCES").is_ok() {
        protocol.fixed_forces_n = Some([[0.0; 3]; 2]);
    }
    if let Some(onset) = std::env::var("FAME_ONSET_S").ok().and_then(|v| v.parse().ok()) {
        protocol.force_onset_s = onset;
    }
    // FAME_TRACE=C3: the first two trials' knee, hip and ankle pitch, action against label.
    let trace = std::env::var("FAME_TRACE").ok();
    let configs: Vec<String> = std::env::var("FAME_CONFIGS")
        .unwrap_or_else(|_| "C1,C2,C3,C4,C5".into())
        .split(',')
        .map(String::from)
        .collect();
    let mut sim = Simulator::h12(SimConfig::default())?;
    if std::env::var("FAME_MOVE_ARMS").is_ok() {
        return move_arms(&mut sim, &mut control, &protocol, &configs, trials);
    }
    let names: Vec<&str> = tables.joints[..12].iter().map(|j| j.name.as_str()).collect();
    for config in configs.iter().map(String::as_str) {
        // [stood?][window] -> (sum of squared error per joint, ticks)
        let mut sums = vec![vec![(vec![0.0f64; 12], 0usize); WINDOWS_S.len()]; 2];
        let mut stood = 0;
        for trial in 0..trials {
            let spec = protocol.trial(config, trial);
            let mut expert = ForceBalanceController::new(model, tables);
            expert.reset();
            let mut errors: Vec<(f64, Vec<f64>)> = Vec::new();
            let result = run_trial_observed(&mut sim, &mut control, "student", &spec, &protocol, &mut |view| {
                let s = view.state;
                let input = TickInput {
                    state: &s.measured,
                    targets: view.targets,
                    hand_forces_world_n: s.hand_forces_world_n,
                };
                let Ok(out) = expert.tick(&input) else { return };
                let label = command_as_action(&out.command, tables, &bundle.manifest);
                let action = &view.report.output.action;
                if action.len() < 12 {
                    return;
                }
                let e: Vec<f64> = action.iter().zip(&label).map(|(a, l)| ((a - l) as f64).powi(2)).collect();
                let t = view.sim.time_s();
                if trace.as_deref() == Some(config) && trial < 2 && ((t * 50.0).round() as usize).is_multiple_of(5) && t < 2.5 {
                    println!(
                        "    t {t:.2} h {:.3} hcmd {:.2} knee a {:+.2} label {:+.2}  hip-p a {:+.2} label {:+.2}  ankle-p a {:+.2} label {:+.2}",
                        s.base_pose.translation.z,
                        view.targets.base_height_m,
                        action[3],
                        label[3],
                        action[1],
                        label[1],
                        action[4],
                        label[4]
                    );
                }
                errors.push((t, e));
            })
            .map_err(|e| anyhow::anyhow!(e))?;
            let k = usize::from(result.success);
            stood += k;
            for (t, e) in errors {
                let w = WINDOWS_S.iter().rposition(|&w| t >= w).unwrap_or(0);
                let cell = &mut sums[k][w];
                for (sum, error) in cell.0.iter_mut().zip(&e) {
                    *sum += error;
                }
                cell.1 += 1;
            }
        }
        println!("{config}: stood {stood}/{trials}");
        for (k, label) in [(0, "fell"), (1, "stood")] {
            for (w, cell) in sums[k].iter().enumerate() {
                if cell.1 == 0 {
                    continue;
                }
                let per: Vec<String> = cell.0.iter().map(|v| format!("{:.3}", v / cell.1 as f64)).collect();
                let mean = cell.0.iter().sum::<f64>() / (12.0 * cell.1 as f64);
                println!("  {label:5} t>={:.1}s n={:5} mean {mean:.3}  {}", WINDOWS_S[w], cell.1, per.join(" "));
            }
        }
    }
    println!("joints: {}", names.join(" "));
    Ok(())
}

/// The arms start at the nominal pose and move to the configuration's over 1 s from t = 1 s
/// (the curriculum's cosine profile), the forces on from the start: does the student stand in
/// a pose it fails to start in?
fn move_arms(
    sim: &mut Simulator,
    control: &mut fame::control::ControlLoop,
    protocol: &Protocol,
    configs: &[String],
    trials: usize,
) -> anyhow::Result<()> {
    let tables = JointTables::h12();
    let nominal = tables.preset("nominal").expect("nominal").q_ub.clone();
    for controller in ["student", "force_balance"] {
        for config in configs {
            let pose = tables.preset(config).ok_or_else(|| anyhow::anyhow!("no preset {config}"))?.q_ub.clone();
            let mut stood = 0;
            for trial in 0..trials {
                let spec = protocol.trial(config, trial);
                let q = tables.pose_with_upper_body(&nominal);
                sim.reset(Some((&fame::sim::standing_base(sim.model(), &q, 0.0), &q)));
                control.reset();
                control.switch_to(controller).map_err(|e| anyhow::anyhow!(e))?;
                control.perception.estimator = protocol.estimator;
                let [l, r] = spec.forces_n;
                sim.set_hand_forces(l.into(), r.into());
                let motion = fame::train::curriculum::UpperBodyMotion {
                    from: nominal.clone(),
                    to: pose.clone(),
                    start_s: 1.0,
                    period_s: 1.0,
                };
                let mut fallen = false;
                while sim.time_s() < protocol.horizon_s - 1e-9 {
                    let targets = Targets {
                        upper_body_rad: motion.at(sim.time_s()),
                        base_height_m: spec.base_height_m,
                        velocity_command: [0.0; 3],
                    };
                    fame::closed_loop::control_period(sim, control, &targets);
                    if sim.fall_status().fallen {
                        fallen = true;
                        break;
                    }
                }
                stood += usize::from(!fallen);
            }
            println!("{controller} {config} arms moved in from nominal: stood {stood}/{trials}");
        }
    }
    Ok(())
}
