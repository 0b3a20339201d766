//! PPO as RSL-RL does it (SPEC 5): GAE, clipped surrogate, clipped value loss, entropy bonus,
//! an adaptive learning rate from the KL divergence, gradient-norm clipping, and a symmetry
//! (mirror) loss; plus the HIM estimator's velocity regression.

use candle_core::{Result, Tensor};
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::adam::Adam;
use super::mirror::VectorMirror;
use super::nets::ActorCritic;

/// PPO's settings (`[ppo]`), RSL-RL's names and defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PpoConfig {
    /// Initial learning rate (the adaptive schedule moves it within 1e-5 to 1e-2).
    pub learning_rate: f64,
    /// RSL-RL's "adaptive" schedule: keep the KL near `desired_kl`.
    pub adaptive_lr: bool,
    /// The KL divergence per update the adaptive schedule aims at.
    pub desired_kl: f64,
    /// Discount factor γ per control step.
    pub gamma: f64,
    /// GAE's λ.
    pub lambda: f64,
    /// The surrogate's clip range ε (the probability ratio within 1 ± ε).
    pub clip: f64,
    /// Weight of the value loss.
    pub value_loss_coef: f64,
    /// Clip the value's change per update to ± `clip`, as RSL-RL does.
    pub clipped_value_loss: bool,
    /// Weight of the entropy bonus.
    pub entropy_coef: f64,
    /// Gradients are scaled down to this global L2 norm.
    pub max_grad_norm: f64,
    /// Passes over the rollout per update.
    pub epochs: usize,
    /// Minibatches per pass.
    pub minibatches: usize,
    /// Initial standard deviation of the action noise (raw action units).
    pub init_noise_std: f64,
    /// Scale of the action layer's initial weights (1 = PyTorch's default init).
    pub action_init_scale: f64,
    /// Weight of the symmetry (mirror) loss on the action means.
    pub symmetry_coef: f64,
    /// Not in the paper: the weight of the estimator's velocity regression.
    pub estimator_coef: f64,
    /// Not in the paper: the weight of HIM's contrastive (swap) loss.
    pub swap_coef: f64,
    /// Fine-tuning a distilled policy (not in the paper): the first iterations of a run started
    /// with `init_from` train the critic alone, on the student's own rollouts, so that the first
    /// policy updates follow a critic that knows the policy instead of a random one.
    pub critic_warmup_iterations: usize,
    /// The warm-up's learning rate, where it is not `learning_rate`: a critic that starts fresh
    /// (a run from a bundle, which carries none) must fit returns of -200 at a fall, which the
    /// actor's gentle fine-tuning rate would take thousands of steps to reach.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub critic_warmup_learning_rate: Option<f64>,
    /// Fine-tuning: the weight of a regression of the action mean onto the force-aware expert's
    /// label of each state (kickstarting), falling linearly to 0 over `expert_decay_iterations`
    /// after the warm-up. 0: no expert (the paper's recipe).
    pub expert_coef: f64,
    /// Iterations over which the expert term's weight falls from `expert_coef` to 0 (0: no expert
    /// term).
    pub expert_decay_iterations: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            learning_rate: 1e-3,
            adaptive_lr: true,
            desired_kl: 0.01,
            gamma: 0.99,
            lambda: 0.95,
            clip: 0.2,
            value_loss_coef: 1.0,
            clipped_value_loss: true,
            entropy_coef: 0.01,
            max_grad_norm: 1.0,
            epochs: 5,
            minibatches: 4,
            init_noise_std: 1.0,
            action_init_scale: 1.0,
            symmetry_coef: 1.0,
            estimator_coef: 1.0,
            swap_coef: 1.0,
            critic_warmup_iterations: 0,
            critic_warmup_learning_rate: None,
            expert_coef: 0.0,
            expert_decay_iterations: 0,
        }
    }
}

/// What one update trains, by where the run stands (see [`PpoConfig::critic_warmup_iterations`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdatePhase {
    /// Only the value loss: the actor and its noise stay as they are.
    pub critic_only: bool,
    /// The weight of the regression onto the expert's labels (0: none).
    pub expert_weight: f64,
}

impl PpoConfig {
    /// The phase of the update `iterations_into_run` iterations after the run's start (its warm
    /// start, or 0).
    pub fn phase(&self, iterations_into_run: usize) -> UpdatePhase {
        let critic_only = iterations_into_run < self.critic_warmup_iterations;
        let after = iterations_into_run.saturating_sub(self.critic_warmup_iterations) as f64;
        let decay = if self.expert_decay_iterations == 0 {
            0.0
        } else {
            (1.0 - after / self.expert_decay_iterations as f64).clamp(0.0, 1.0)
        };
        // The expert term belongs to the actor's loss: none while the actor is frozen.
        let expert_weight = if critic_only { 0.0 } else { self.expert_coef * decay };
        UpdatePhase { critic_only, expert_weight }
    }
}

/// One rollout, flattened as step-major (t * envs + e).
#[derive(Default)]
pub struct Rollout {
    /// Each sample's actor input (the flattened observation history).
    pub actor_obs: Vec<Vec<f32>>,
    /// Each sample's critic observation.
    pub critic_obs: Vec<Vec<f32>>,
    /// The actions taken (drawn from the policy's Gaussian).
    pub actions: Vec<Vec<f32>>,
    /// Log-density of each action under the policy that drew it.
    pub log_probs: Vec<f32>,
    /// The critic's value of each sample.
    pub values: Vec<f32>,
    /// The policy's action mean at each sample.
    pub means: Vec<Vec<f32>>,
    /// The reward of each step.
    pub rewards: Vec<f32>,
    /// Whether the episode ended at the step.
    pub dones: Vec<bool>,
    /// The pelvis-frame base velocity of each sample (HIM's regression target), m/s.
    pub velocity_targets: Vec<[f32; 3]>,
    /// The one-step observation that followed each sample (HIM's target), as the actor sees it
    /// (scaled, with its input noise).
    pub next_step_obs: Vec<Vec<f32>>,
    /// FAME: the encoder's input history of each sample, and the encoder input that followed
    /// (empty otherwise). z is recomputed from these in every update, so the encoder trains.
    pub encoder_obs: Vec<Vec<f32>>,
    /// The encoder input that followed each sample.
    pub next_step_encoder: Vec<Vec<f32>>,
    /// The action noise's std while the rollout was collected.
    pub noise_std: Vec<f32>,
    /// The force-aware expert's action for each sample (fine-tuning with an expert term; else
    /// empty).
    pub expert_labels: Vec<Vec<f32>>,
    /// Environments in the rollout (the stride between steps).
    pub envs: usize,
}

impl Rollout {
    /// Samples in the rollout (steps × environments).
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the rollout holds no sample.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Generalised advantage estimation; `last_values` are the critic's values after the last
    /// step. Returns (advantages, returns).
    pub fn gae(&self, last_values: &[f32], gamma: f64, lambda: f64) -> (Vec<f32>, Vec<f32>) {
        let n = self.len();
        let e = self.envs;
        let steps = n / e;
        let mut adv = vec![0.0f32; n];
        let mut next_adv = vec![0.0f64; e];
        for t in (0..steps).rev() {
            for k in 0..e {
                let i = t * e + k;
                let next_value = if t + 1 < steps { self.values[i + e] as f64 } else { last_values[k] as f64 };
                let not_done = if self.dones[i] { 0.0 } else { 1.0 };
                let delta = self.rewards[i] as f64 + gamma * next_value * not_done - self.values[i] as f64;
                next_adv[k] = delta + gamma * lambda * not_done * next_adv[k];
                adv[i] = next_adv[k] as f32;
            }
        }
        let returns = adv.iter().zip(&self.values).map(|(a, v)| a + v).collect();
        (adv, returns)
    }
}

/// What an update did (for the metrics log).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct UpdateStats {
    /// The clipped surrogate loss, mean over the minibatch steps.
    pub surrogate_loss: f64,
    /// The value loss, mean over the minibatch steps.
    pub value_loss: f64,
    /// The action distribution's entropy, mean over the minibatch steps.
    pub entropy: f64,
    /// The symmetry (mirror) loss, mean over the minibatch steps.
    pub symmetry_loss: f64,
    /// HIM's velocity regression loss, mean over the minibatch steps.
    pub estimator_loss: f64,
    /// HIM's swap loss (absent from logs written before it existed).
    #[serde(default)]
    pub swap_loss: f64,
    /// KL divergence between the rollout's policy and the updated one, mean over the minibatch
    /// steps.
    pub kl: f64,
    /// The learning rate at the end of the update.
    pub learning_rate: f64,
    /// The action noise's standard deviation after the update, mean over actions.
    pub noise_std: f64,
    /// Fine-tuning: the regression onto the expert's labels, and its weight.
    #[serde(default)]
    pub expert_loss: f64,
    /// The expert term's weight in this update.
    #[serde(default)]
    pub expert_weight: f64,
    /// This update trained the critic alone (then the actor's losses are not computed and read 0:
    /// only the value loss is).
    #[serde(default)]
    pub critic_only: bool,
    /// Minibatch steps dropped for a non-finite gradient.
    #[serde(default)]
    pub dropped_steps: usize,
}

/// The PPO learner: its settings, the optimiser, the adaptive learning rate and the mirrors of the
/// symmetry loss.
pub struct Ppo {
    /// The settings it was made with.
    pub config: PpoConfig,
    /// Adam over every variable of the actor-critic.
    pub optimizer: Adam,
    /// The current learning rate (moved by the adaptive schedule).
    pub learning_rate: f64,
    actor_mirror: VectorMirror,
    /// Whether the last update trained the critic alone (the optimiser starts afresh after it).
    last_critic_only: bool,
    /// FAME: mirrors the encoder's input history (z of the mirrored robot is recomputed).
    encoder_mirror: Option<VectorMirror>,
    action_mirror: VectorMirror,
}

impl Ppo {
    /// `actor_mirror` mirrors the proprioceptive history, `encoder_mirror` (FAME) the encoder's
    /// input history.
    pub fn new(
        config: PpoConfig,
        nets: &ActorCritic,
        actor_mirror: VectorMirror,
        encoder_mirror: Option<VectorMirror>,
    ) -> Result<Ppo> {
        Ok(Ppo {
            optimizer: Adam::new(nets.vars.all_vars(), config.learning_rate),
            learning_rate: config.learning_rate,
            config,
            last_critic_only: false,
            actor_mirror,
            encoder_mirror,
            action_mirror: VectorMirror::actions(),
        })
    }

    /// Several epochs of minibatch updates over the rollout.
    pub fn update(
        &mut self,
        nets: &ActorCritic,
        rollout: &Rollout,
        last_values: &[f32],
        phase: UpdatePhase,
        rng: &mut impl rand::Rng,
    ) -> Result<UpdateStats> {
        let c = self.config.clone();
        let with_expert = phase.expert_weight > 0.0 && !rollout.expert_labels.is_empty();
        // After the critic's warm-up the optimiser starts afresh: Adam's step count and the
        // critic's moments would otherwise make the actor's first steps several times the rate
        // (its moments are zero while the bias correction assumes hundreds of steps).
        if self.last_critic_only && !phase.critic_only {
            self.optimizer = Adam::new(nets.vars.all_vars(), self.learning_rate);
        }
        // The warm-up trains at its own rate where one is set, else at the run's current one.
        let step_rate = match (phase.critic_only, c.critic_warmup_learning_rate) {
            (true, Some(rate)) => rate,
            _ => self.learning_rate,
        };
        if phase.critic_only {
            self.optimizer.set_learning_rate(step_rate);
        }
        self.last_critic_only = phase.critic_only;
        let (advantages, returns) = rollout.gae(last_values, c.gamma, c.lambda);
        // Normalise advantages over the whole rollout.
        let n = advantages.len();
        let mean = advantages.iter().map(|a| *a as f64).sum::<f64>() / n as f64;
        let std = (advantages.iter().map(|a| (*a as f64 - mean).powi(2)).sum::<f64>() / n as f64).sqrt().max(1e-8);
        let advantages: Vec<f32> = advantages.iter().map(|a| ((*a as f64 - mean) / std) as f32).collect();
        let mut stats = UpdateStats::default();
        let mut count = 0.0;
        let mut order: Vec<usize> = (0..n).collect();
        let batch = n.div_ceil(c.minibatches.max(1));
        for _ in 0..c.epochs {
            order.shuffle(rng);
            for chunk in order.chunks(batch) {
                let pick = |v: &Vec<Vec<f32>>| chunk.iter().map(|&i| v[i].clone()).collect::<Vec<_>>();
                let obs = nets.tensor(&pick(&rollout.actor_obs))?;
                let critic_obs = nets.tensor(&pick(&rollout.critic_obs))?;
                let actions = nets.tensor(&pick(&rollout.actions))?;
                let old_means = nets.tensor(&pick(&rollout.means))?;
                let scalar = |v: &[f32]| {
                    Tensor::from_vec(chunk.iter().map(|&i| v[i]).collect::<Vec<f32>>(), chunk.len(), &nets.device)
                };
                let old_log_probs = scalar(&rollout.log_probs)?;
                let old_values = scalar(&rollout.values)?;
                let adv = scalar(&advantages)?;
                let ret = scalar(&returns)?;
                let targets: Vec<Vec<f32>> = chunk.iter().map(|&i| rollout.velocity_targets[i].to_vec()).collect();
                let velocity_targets = nets.tensor(&targets)?;
                let next_step = nets.tensor(&pick(&rollout.next_step_obs))?;
                // The observation after a termination belongs to the next episode: not a target.
                let weights = Tensor::from_vec(
                    chunk.iter().map(|&i| if rollout.dones[i] { 0.0f32 } else { 1.0 }).collect::<Vec<f32>>(),
                    chunk.len(),
                    &nets.device,
                )?;

                let fame = !rollout.encoder_obs.is_empty();
                let encoder_rows = if fame { pick(&rollout.encoder_obs) } else { Vec::new() };
                let encoder_obs = if fame { Some(nets.tensor(&encoder_rows)?) } else { None };
                let next_encoder = if fame { Some(nets.tensor(&pick(&rollout.next_step_encoder))?) } else { None };
                let next_step = nets.next_step_input(&next_step, next_encoder.as_ref())?;
                // The minibatch step runs on two threads with disjoint work: this one the actor's
                // forward pass, its losses and their backward pass, the other the critic's and
                // the symmetry loss's (the unmirrored action means, its targets, arrive from here
                // as constants). Their gradients add up to the one loss's, as one graph's would.
                let mirrored_obs = if phase.critic_only {
                    Vec::new()
                } else {
                    pick(&rollout.actor_obs).iter().map(|o| self.actor_mirror.apply(o)).collect()
                };
                let mirrored_encoder = match (&self.encoder_mirror, fame, phase.critic_only) {
                    (Some(m), true, false) => {
                        Some(nets.tensor(&encoder_rows.iter().map(|x| m.apply(x)).collect::<Vec<_>>())?)
                    }
                    _ => None,
                };
                let (means_tx, means_rx) = std::sync::mpsc::channel::<Tensor>();
                let critic_side = CriticSide {
                    critic_obs: &critic_obs,
                    old_values: &old_values,
                    returns: &ret,
                    encoder_obs: encoder_obs.as_ref(),
                    means: means_rx,
                    mirrored_obs: &mirrored_obs,
                    mirrored_encoder: mirrored_encoder.as_ref(),
                    action_mirror: &self.action_mirror,
                };
                let (actor_side, critic_side) = std::thread::scope(|scope| {
                    let other = scope.spawn(|| critic_and_symmetry(nets, critic_side, &c, phase.critic_only));
                    let actor_side = (|| {
                        // Dropped on every way out, so the other thread never waits in vain.
                        let means_tx = means_tx;
                        let (means, him, _) = nets.actor(&obs, encoder_obs.as_ref())?;
                        let _ = means_tx.send(means.detach());
                        let losses = if phase.critic_only {
                            None
                        } else {
                            Some(actor_losses(
                                nets,
                                ActorSide {
                                    means: &means,
                                    him: &him,
                                    actions: &actions,
                                    old_log_probs: &old_log_probs,
                                    advantages: &adv,
                                },
                                &velocity_targets,
                                &next_step,
                                &weights,
                                with_expert.then(|| pick(&rollout.expert_labels)),
                                &c,
                                phase.expert_weight,
                            )?)
                        };
                        Ok::<_, candle_core::Error>((means, losses))
                    })();
                    (actor_side, other.join().expect("the critic's thread"))
                });
                let ((means, actor_side), critic_side) = (actor_side?, critic_side?);
                let mut grads = critic_side.grads;
                if let Some(actor) = &actor_side {
                    add_gradients(&mut grads, &actor.grads, &nets.vars.all_vars())?;
                }
                let zero = || Tensor::zeros((), candle_core::DType::F32, &nets.device);
                let value_loss = critic_side.value_loss;
                let symmetry_loss = critic_side.symmetry_loss.map_or_else(zero, Ok)?;
                let (surrogate_loss, entropy, estimator_loss, swap_loss, expert_loss) = match actor_side {
                    Some(a) => (a.surrogate_loss, a.entropy, a.estimator_loss, a.swap_loss, a.expert_loss),
                    None => (zero()?, zero()?, zero()?, zero()?, zero()?),
                };
                // A non-finite gradient would make every weight NaN for good: the step is dropped
                // (and left out of the averages, which would be NaN too).
                if !clip_gradients(&mut grads, &nets.vars_by_name(), c.max_grad_norm)?.is_finite() {
                    stats.dropped_steps += 1;
                    continue;
                }
                self.optimizer.step(&grads)?;

                // KL(old || new) for the adaptive learning rate.
                let std_new = nets.std()?;
                let std_old = Tensor::from_vec(rollout.noise_std.clone(), rollout.noise_std.len(), &nets.device)?;
                let kl = kl_divergence(&old_means, &std_old, &means.detach(), &std_new.detach())?;
                // (Not while the actor is frozen: its KL is zero and would only raise the rate.)
                if c.adaptive_lr && !phase.critic_only {
                    if kl > 2.0 * c.desired_kl {
                        self.learning_rate = (self.learning_rate / 1.5).max(1e-5);
                    } else if kl < c.desired_kl / 2.0 && kl > 0.0 {
                        self.learning_rate = (self.learning_rate * 1.5).min(1e-2);
                    }
                    self.optimizer.set_learning_rate(self.learning_rate);
                }
                stats.surrogate_loss += surrogate_loss.to_scalar::<f32>()? as f64;
                stats.value_loss += value_loss.to_scalar::<f32>()? as f64;
                stats.entropy += entropy.to_scalar::<f32>()? as f64;
                stats.symmetry_loss += symmetry_loss.to_scalar::<f32>()? as f64;
                stats.estimator_loss += estimator_loss.to_scalar::<f32>()? as f64;
                stats.swap_loss += swap_loss.to_scalar::<f32>()? as f64;
                stats.expert_loss += expert_loss.to_scalar::<f32>()? as f64;
                stats.kl += kl;
                count += 1.0;
            }
        }
        for v in [
            &mut stats.surrogate_loss,
            &mut stats.value_loss,
            &mut stats.entropy,
            &mut stats.symmetry_loss,
            &mut stats.estimator_loss,
            &mut stats.swap_loss,
            &mut stats.expert_loss,
            &mut stats.kl,
        ] {
            *v /= f64::max(count, 1.0);
        }
        // (The rate the steps took: the warm-up's own while it lasts.)
        stats.learning_rate = if phase.critic_only { step_rate } else { self.learning_rate };
        stats.expert_weight = phase.expert_weight;
        stats.critic_only = phase.critic_only;
        stats.noise_std = nets.std()?.mean_all()?.to_scalar::<f32>()? as f64;
        Ok(stats)
    }
}

/// Scales all gradients so their global norm is at most `max_norm`; returns the norm before
/// (not finite: the caller must not apply the step).
pub(super) fn clip_gradients(
    grads: &mut candle_core::backprop::GradStore,
    vars: &[candle_core::Var],
    max_norm: f64,
) -> Result<f64> {
    let mut total = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            total += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
    }
    let norm = total.sqrt();
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * scale)?);
            }
        }
    }
    Ok(norm)
}

/// The actor's side of a minibatch step: its forward outputs and the sampled data.
struct ActorSide<'t> {
    means: &'t Tensor,
    him: &'t Tensor,
    actions: &'t Tensor,
    old_log_probs: &'t Tensor,
    advantages: &'t Tensor,
}

/// The actor's losses and the gradient of their weighted sum.
struct ActorLosses {
    surrogate_loss: Tensor,
    entropy: Tensor,
    estimator_loss: Tensor,
    swap_loss: Tensor,
    expert_loss: Tensor,
    grads: candle_core::backprop::GradStore,
}

#[allow(clippy::too_many_arguments)]
fn actor_losses(
    nets: &ActorCritic,
    side: ActorSide,
    velocity_targets: &Tensor,
    next_step: &Tensor,
    weights: &Tensor,
    expert_labels: Option<Vec<Vec<f32>>>,
    c: &PpoConfig,
    expert_weight: f64,
) -> Result<ActorLosses> {
    let log_probs = nets.log_prob(side.means, side.actions)?;
    let ratio = (log_probs - side.old_log_probs)?.exp()?;
    let surrogate = (&ratio * side.advantages)?;
    let clipped = (ratio.clamp(1.0 - c.clip, 1.0 + c.clip)? * side.advantages)?;
    let surrogate_loss = surrogate.minimum(&clipped)?.mean_all()?.neg()?;
    let entropy = nets.entropy()?;
    let estimator_loss = (side.him.narrow(1, 0, 3)? - velocity_targets)?.sqr()?.mean_all()?;
    let swap_loss = nets.swap_loss(side.him, next_step, weights)?;
    let expert_loss = match expert_labels {
        Some(labels) => (side.means - nets.tensor(&labels)?)?.sqr()?.mean_all()?,
        None => Tensor::zeros((), candle_core::DType::F32, &nets.device)?,
    };
    let loss = (&surrogate_loss
        + (&entropy * -c.entropy_coef)?
        + (&estimator_loss * c.estimator_coef)?
        + (&swap_loss * c.swap_coef)?
        + (&expert_loss * expert_weight)?)?;
    let grads = loss.backward()?;
    Ok(ActorLosses { surrogate_loss, entropy, estimator_loss, swap_loss, expert_loss, grads })
}

/// The critic's and the symmetry loss's inputs: the actor's outputs arrive as constants.
struct CriticSide<'t> {
    critic_obs: &'t Tensor,
    old_values: &'t Tensor,
    returns: &'t Tensor,
    /// FAME's encoder inputs: the critic sees z_t (detached).
    encoder_obs: Option<&'t Tensor>,
    /// The action means of the unmirrored batch, from the actor's thread: the symmetry loss's
    /// targets, mirrored.
    means: std::sync::mpsc::Receiver<Tensor>,
    mirrored_obs: &'t [Vec<f32>],
    mirrored_encoder: Option<&'t Tensor>,
    action_mirror: &'t VectorMirror,
}

struct CriticLosses {
    value_loss: Tensor,
    /// None while the critic trains alone.
    symmetry_loss: Option<Tensor>,
    grads: candle_core::backprop::GradStore,
}

/// The clipped value loss and, unless the critic trains alone, the symmetry loss (the policy of
/// the mirrored observation is the mirror of the policy), and the gradient of their weighted sum.
fn critic_and_symmetry(nets: &ActorCritic, side: CriticSide, c: &PpoConfig, critic_only: bool) -> Result<CriticLosses> {
    let z = side.encoder_obs.map(|x| nets.latest_latent(x)).transpose()?;
    let values = nets.value(side.critic_obs, z.as_ref())?;
    let value_loss = if c.clipped_value_loss {
        let clipped_values = (side.old_values + (&values - side.old_values)?.clamp(-c.clip, c.clip)?)?;
        let a = (&values - side.returns)?.sqr()?;
        let b = (clipped_values - side.returns)?.sqr()?;
        a.maximum(&b)?.mean_all()?
    } else {
        (&values - side.returns)?.sqr()?.mean_all()?
    };
    if critic_only {
        let grads = (&value_loss * c.value_loss_coef)?.backward()?;
        return Ok(CriticLosses { value_loss, symmetry_loss: None, grads });
    }
    let (mirrored_means, _, _) = nets.actor(&nets.tensor(side.mirrored_obs)?, side.mirrored_encoder)?;
    let means = side.means.recv().map_err(|_| candle_core::Error::Msg("the actor's side failed".into()))?;
    let means_rows: Vec<Vec<f32>> = means.to_vec2::<f32>()?;
    let mirrored_targets: Vec<Vec<f32>> = means_rows.iter().map(|m| side.action_mirror.apply(m)).collect();
    let symmetry_loss = (mirrored_means - nets.tensor(&mirrored_targets)?)?.sqr()?.mean_all()?;
    let loss = ((&value_loss * c.value_loss_coef)? + (&symmetry_loss * c.symmetry_coef)?)?;
    let grads = loss.backward()?;
    Ok(CriticLosses { value_loss, symmetry_loss: Some(symmetry_loss), grads })
}

/// `into` += `from`, variable by variable (a variable in only one of them keeps its gradient).
pub(super) fn add_gradients(
    into: &mut candle_core::backprop::GradStore,
    from: &candle_core::backprop::GradStore,
    vars: &[candle_core::Var],
) -> Result<()> {
    for v in vars {
        let Some(g) = from.get(v.as_tensor()) else { continue };
        let sum = match into.remove(v.as_tensor()) {
            Some(mine) => (mine + g)?,
            None => g.clone(),
        };
        into.insert(v.as_tensor(), sum);
    }
    Ok(())
}

/// Mean KL(N(mu_old, s_old) || N(mu_new, s_new)) over the batch, diagonal Gaussians.
fn kl_divergence(mu_old: &Tensor, std_old: &Tensor, mu_new: &Tensor, std_new: &Tensor) -> Result<f64> {
    let var_old = std_old.sqr()?;
    let var_new = std_new.sqr()?;
    let log_ratio = std_new.log()?.broadcast_sub(&std_old.log()?)?;
    let diff = (mu_old - mu_new)?.sqr()?;
    let term = diff.broadcast_add(&var_old)?.broadcast_div(&(var_new * 2.0)?)?;
    let kl = (term.broadcast_add(&log_ratio)? - 0.5)?.sum(1)?.mean_all()?;
    Ok(kl.to_scalar::<f32>()? as f64)
}

/// Test helper: `a` and `b` hold gradients for the same variables (none on one side only), each
/// equal to 1e-4 of its largest entry; returns how many variables carry one.
#[cfg(test)]
pub(super) fn assert_same_gradients(
    a: &candle_core::backprop::GradStore,
    b: &candle_core::backprop::GradStore,
    vars: &[candle_core::Var],
    context: &str,
) -> usize {
    let mut compared = 0;
    for v in vars {
        let (Some(x), Some(y)) = (a.get(v.as_tensor()), b.get(v.as_tensor())) else {
            assert!(
                a.get(v.as_tensor()).is_none() && b.get(v.as_tensor()).is_none(),
                "{context}a gradient on one side only"
            );
            continue;
        };
        let scale = y.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1e-6);
        let diff = (x - y).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff <= 1e-4 * scale, "{context}gradient differs by {diff} (scale {scale})");
        compared += 1;
    }
    compared
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_a_hand_computation() {
        // Two envs, three steps; env 1 falls at step 1 (its next value must not be used there).
        let r = Rollout {
            rewards: vec![1.0, 2.0, 0.5, -1.0, 1.0, 0.0],
            values: vec![0.2, 0.4, 0.3, 0.1, 0.6, 0.5],
            dones: vec![false, false, false, true, false, false],
            envs: 2,
            ..Default::default()
        };
        let (g, l) = (0.9, 0.8);
        let (adv, ret) = r.gae(&[0.7, 0.9], g, l);
        // Env 0: steps 0, 2, 4 with values 0.2, 0.3, 0.6, bootstrap 0.7.
        let d4 = 1.0 + g * 0.7 - 0.6;
        let d2 = 0.5 + g * 0.6 - 0.3;
        let d0 = 1.0 + g * 0.3 - 0.2;
        let a4 = d4;
        let a2 = d2 + g * l * a4;
        let a0 = d0 + g * l * a2;
        // Env 1: steps 1 (done), 3, 5 with values 0.4, 0.1, 0.5, bootstrap 0.9.
        let a5 = 0.0 + g * 0.9 - 0.5;
        let a3 = -1.0 - 0.1; // done: no bootstrap, no carry
        let a1 = 2.0 + g * 0.1 - 0.4 + g * l * a3;
        let expected = [a0, a1, a2, a3, a4, a5];
        for (k, (a, e)) in adv.iter().zip(expected).enumerate() {
            assert!((*a as f64 - e).abs() < 1e-6, "step {k}: {a} vs {e}");
            assert!((ret[k] - (adv[k] + r.values[k])).abs() < 1e-6);
        }
    }

    #[test]
    fn kl_of_gaussians_matches_the_closed_form() {
        let d = candle_core::Device::Cpu;
        let mu_old = Tensor::from_vec(vec![0.0f32, 1.0], (1, 2), &d).unwrap();
        let mu_new = Tensor::from_vec(vec![0.5f32, 1.0], (1, 2), &d).unwrap();
        let s_old = Tensor::from_vec(vec![1.0f32, 2.0], 2, &d).unwrap();
        let s_new = Tensor::from_vec(vec![2.0f32, 2.0], 2, &d).unwrap();
        let kl = kl_divergence(&mu_old, &s_old, &mu_new, &s_new).unwrap();
        // Dim 0: ln 2 + (1 + 0.25) / 8 - 0.5; dim 1: 0.
        let expected = 2f64.ln() + 1.25 / 8.0 - 0.5;
        assert!((kl - expected).abs() < 1e-6, "{kl} vs {expected}");
    }

    #[test]
    fn fine_tuning_warms_the_critic_up_then_decays_the_expert_term() {
        let c = PpoConfig {
            critic_warmup_iterations: 2,
            expert_coef: 0.5,
            expert_decay_iterations: 4,
            ..Default::default()
        };
        let phases: Vec<(bool, f64)> = (0..8).map(|i| c.phase(i)).map(|p| (p.critic_only, p.expert_weight)).collect();
        assert_eq!(
            phases,
            vec![
                (true, 0.0),
                (true, 0.0),
                (false, 0.5),
                (false, 0.375),
                (false, 0.25),
                (false, 0.125),
                (false, 0.0),
                (false, 0.0)
            ]
        );
        // The paper's recipe: neither.
        assert_eq!(PpoConfig::default().phase(0), UpdatePhase { critic_only: false, expert_weight: 0.0 });
    }

    /// The minibatch step's two halves (actor losses on one thread, critic and symmetry on the
    /// other) give the gradient of the whole loss built as one graph, for every variable (FAME:
    /// the encoder gets gradient from both halves, the head from both, the critic from one).
    #[test]
    fn the_two_halves_give_the_one_graphs_gradient() {
        use crate::policy::onnx_writer::HistoryOrder;
        use crate::policy::{Manifest, Variant};
        use rand::{Rng, SeedableRng};
        let manifest = Manifest::paper(Variant::Fame, "test", HistoryOrder::NewestFirst);
        let nets = ActorCritic::new(&manifest, manifest.step_size() + 3, 0.7, 1).unwrap();
        let c = PpoConfig::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let batch = 12;
        let latent = manifest.encoder.as_ref().unwrap();
        let mut rows = |width: usize| -> Vec<Vec<f32>> {
            (0..batch).map(|_| (0..width).map(|_| rng.random_range(-1.0f32..1.0)).collect()).collect()
        };
        let history = manifest.observation.history_length;
        let obs_rows = rows(history * (manifest.step_size() - latent.latent_size));
        let encoder_rows = rows(latent.latent_history * crate::train::nets::ENCODER_INPUT);
        let t = |r: &Vec<Vec<f32>>| nets.tensor(r).unwrap();
        let (obs, encoder_obs) = (t(&obs_rows), t(&encoder_rows));
        let critic_obs = t(&rows(manifest.step_size() + 3));
        let actions = t(&rows(12));
        let next_step =
            nets.next_step_input(&t(&rows(manifest.step_size() - latent.latent_size)), Some(&t(&rows(21)))).unwrap();
        let column = |r: Vec<Vec<f32>>| {
            Tensor::from_vec(r.into_iter().map(|x| x[0]).collect::<Vec<_>>(), batch, &nets.device).unwrap()
        };
        let (old_log_probs, old_values, advantages, returns) =
            (column(rows(1)), column(rows(1)), column(rows(1)), column(rows(1)));
        let velocity_targets = t(&rows(3));
        let weights = Tensor::ones(batch, candle_core::DType::F32, &nets.device).unwrap();
        let (obs_mirror, encoder_mirror) = (
            VectorMirror::paper_step().repeated(history),
            VectorMirror::encoder_input().repeated(latent.latent_history),
        );
        let mirrored_obs: Vec<Vec<f32>> = obs_rows.iter().map(|o| obs_mirror.apply(o)).collect();
        let mirrored_encoder = t(&encoder_rows.iter().map(|x| encoder_mirror.apply(x)).collect());
        let action_mirror = VectorMirror::actions();

        let (means, him, z) = nets.actor(&obs, Some(&encoder_obs)).unwrap();
        // The critic's side computes z_t itself, from the newest slot alone: the same z_t.
        let z_gap = (z.unwrap() - nets.latest_latent(&encoder_obs).unwrap()).unwrap().abs().unwrap();
        assert!(z_gap.max_all().unwrap().to_scalar::<f32>().unwrap() < 1e-6, "the critic sees another z_t");
        let side = || ActorSide {
            means: &means,
            him: &him,
            actions: &actions,
            old_log_probs: &old_log_probs,
            advantages: &advantages,
        };
        let actor = actor_losses(&nets, side(), &velocity_targets, &next_step, &weights, None, &c, 0.0).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        tx.send(means.detach()).unwrap();
        let critic_side = CriticSide {
            critic_obs: &critic_obs,
            old_values: &old_values,
            returns: &returns,
            encoder_obs: Some(&encoder_obs),
            means: rx,
            mirrored_obs: &mirrored_obs,
            mirrored_encoder: Some(&mirrored_encoder),
            action_mirror: &action_mirror,
        };
        let critic = critic_and_symmetry(&nets, critic_side, &c, false).unwrap();
        let vars = nets.vars.all_vars();
        let mut halves = critic.grads;
        add_gradients(&mut halves, &actor.grads, &vars).unwrap();

        // The whole loss as one graph, from the same terms.
        let whole = (&actor.surrogate_loss
            + (&actor.entropy * -c.entropy_coef).unwrap()
            + (&actor.estimator_loss * c.estimator_coef).unwrap()
            + (&actor.swap_loss * c.swap_coef).unwrap()
            + (&critic.value_loss * c.value_loss_coef).unwrap()
            + (critic.symmetry_loss.as_ref().unwrap() * c.symmetry_coef).unwrap())
        .unwrap();
        let one_graph = whole.backward().unwrap();
        let compared = assert_same_gradients(&halves, &one_graph, &vars, "");
        // Encoder, estimator, head, HIM target, prototypes, critic, log_std: every trained variable.
        assert!(compared >= 20, "only {compared} variables carry gradient");
        assert!(critic.symmetry_loss.unwrap().to_scalar::<f32>().unwrap() > 0.0);
    }
}
