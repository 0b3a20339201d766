//! The PPO runner (the paper's recipe): rollouts of the stochastic policy in the environments,
//! the time-outs bootstrapped, and PPO's update with HIM's losses and the symmetry loss, one
//! iteration after another. What a run shares with distillation (configuration, metrics,
//! checkpoints, curve, bundle) is [`super::bookkeeping`]'s.

use std::time::Instant;

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use super::bookkeeping::{EpisodeTally, IterationMetrics, RunState, TrainConfig};
use super::env::VecEnv;
use super::mirror::VectorMirror;
use super::nets::{ActorCritic, WeightAverage};
use super::ppo::{Ppo, Rollout};

/// What every environment shows the networks at one step (FAME's encoder inputs are empty
/// rows for the other variants).
struct Observations {
    obs: Vec<Vec<f32>>,
    critic_obs: Vec<Vec<f32>>,
    encoder_obs: Vec<Vec<f32>>,
}

impl Observations {
    fn of(venv: &VecEnv) -> Observations {
        Observations {
            obs: venv.envs.iter().map(|e| e.actor_obs.clone()).collect(),
            critic_obs: venv.envs.iter().map(|e| e.critic_obs.clone()).collect(),
            encoder_obs: venv.envs.iter().map(|e| e.encoder_obs().to_vec()).collect(),
        }
    }
}

/// The PPO loop, from `state` to `config.iterations`; `after_iteration` gets each iteration's
/// metrics (it logs them, and saves and exports at the run's checkpoint interval).
pub fn run(
    config: &TrainConfig,
    venv: &mut VecEnv,
    nets: &ActorCritic,
    (obs_mirror, encoder_mirror): (VectorMirror, Option<VectorMirror>),
    state: &mut RunState,
    mut after_iteration: impl FnMut(&RunState, &IterationMetrics, Option<&WeightAverage>) -> anyhow::Result<()>,
    progress: Option<&indicatif::ProgressBar>,
) -> anyhow::Result<()> {
    let mut ppo = Ppo::new(config.ppo.clone(), nets, obs_mirror, encoder_mirror)?;
    // The run's learning rate where it stands (a resume's or a warm start's; else the
    // configuration's).
    ppo.learning_rate = state.learning_rate;
    let mut rng = rand::rngs::StdRng::seed_from_u64(config.seed ^ state.iteration as u64);
    let n = venv.len();
    let fame = nets.encoder.is_some();
    let mut tally = EpisodeTally::new(n);
    let gamma = config.ppo.gamma;
    // Fine-tuning with an expert term: the environments label every state with force_balance.
    let with_expert = config.ppo.expert_coef > 0.0;
    if with_expert {
        for env in &mut venv.envs {
            env.enable_expert(false);
        }
    }
    while state.iteration < config.iterations {
        let start = Instant::now();
        let std: Vec<f32> = nets.std()?.to_vec1::<f32>()?;
        let mut rollout = Rollout { envs: n, noise_std: std.clone(), ..Default::default() };
        for _ in 0..config.steps_per_env {
            let Observations { obs, critic_obs, encoder_obs } = Observations::of(venv);
            let encoder_t = if fame { Some(nets.tensor(&encoder_obs)?) } else { None };
            let (means, _, z) = nets.actor(&nets.tensor(&obs)?, encoder_t.as_ref())?;
            let means = means.detach();
            let values = nets.value(&nets.tensor(&critic_obs)?, z.as_ref())?.detach().to_vec1::<f32>()?;
            let mean_rows = means.to_vec2::<f32>()?;
            let actions: Vec<Vec<f32>> = mean_rows
                .iter()
                .map(|m| {
                    m.iter()
                        .zip(&std)
                        .map(|(mu, s)| {
                            let e: f32 = StandardNormal.sample(&mut rng);
                            mu + s * e
                        })
                        .collect()
                })
                .collect();
            let log_probs = nets.log_prob(&means, &nets.tensor(&actions)?)?.to_vec1::<f32>()?;
            let velocities: Vec<[f32; 3]> = venv.envs.iter().map(|e| e.base_linvel).collect();
            let labels: Vec<Vec<f32>> =
                if with_expert { venv.envs.iter().map(|e| e.expert_action.clone()).collect() } else { Vec::new() };
            let steps = venv.step(&actions);
            for (k, s) in steps.iter().enumerate() {
                // Time-outs are not failures: bootstrap with the value of the state.
                let reward = s.reward + if s.timeout { gamma * values[k] as f64 } else { 0.0 };
                // The mean reward logs what the rollout stores (f32, with the bootstrap).
                tally.record(k, s, reward as f32 as f64);
                rollout.rewards.push(reward as f32);
                rollout.dones.push(s.done);
            }
            rollout.actor_obs.extend(obs);
            rollout.critic_obs.extend(critic_obs);
            rollout.actions.extend(actions);
            rollout.log_probs.extend(log_probs);
            rollout.values.extend(values);
            rollout.means.extend(mean_rows);
            rollout.velocity_targets.extend(velocities);
            if with_expert {
                rollout.expert_labels.extend(labels);
            }
            rollout.next_step_obs.extend(venv.envs.iter().map(|e| e.newest_step().to_vec()));
            if fame {
                rollout.encoder_obs.extend(encoder_obs);
                rollout.next_step_encoder.extend(venv.envs.iter().map(|e| e.newest_encoder_input().to_vec()));
            }
        }
        let rollout_s = start.elapsed().as_secs_f64();
        let Observations { obs, critic_obs, encoder_obs } = Observations::of(venv);
        let z = if fame { nets.actor_input(&nets.tensor(&obs)?, Some(&nets.tensor(&encoder_obs)?))?.1 } else { None };
        let last_values = nets.value(&nets.tensor(&critic_obs)?, z.as_ref())?.detach().to_vec1::<f32>()?;
        let phase = config.ppo.phase(state.iteration - state.run_start_iteration);
        let stats = ppo.update(nets, &rollout, &last_values, phase, &mut rng)?;
        let samples = rollout.len();
        let wall = start.elapsed().as_secs_f64();
        let metrics = tally.close_iteration(
            state,
            venv,
            &config.env.curriculum,
            samples,
            (wall, rollout_s),
            ppo.learning_rate,
            stats,
            None,
        );
        if let Some(bar) = progress {
            bar.set_position(state.iteration as u64);
            bar.set_message(format!(
                "reward {:.3}  episode {:.0} steps  {:.0} steps/s",
                metrics.mean_reward,
                metrics.mean_episode_length.unwrap_or(f64::NAN),
                metrics.env_steps_per_s
            ));
        }
        after_iteration(state, &metrics, None)?;
    }
    Ok(())
}
