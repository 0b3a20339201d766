//! The paper's actor-critic (SPEC 4) in candle: FAME's upper-body context encoder mu, the HIM
//! actor (estimator E + policy head N) with a state-independent Gaussian action noise, and the
//! asymmetric critic C. For FAME the encoder runs inside the actor's graph during training: z of
//! each history slot is computed from the stored encoder inputs, so the PPO loss trains mu. Weights export to the
//! ONNX writer's [`Mlp`], so the bundle runs exactly the trained networks.
//!
//! Why candle: measured on this machine against burn (ndarray backend) on these networks, one
//! forward + backward + Adam step costs the same (batch 512: candle 68 ms, burn 64 ms; batch
//! 2048: 295 vs 298 ms), while candle builds in half the time and its tensors keep custom losses
//! (symmetry, estimator) short.

use candle_core::{D, DType, Device, Result, Tensor, Var};
use candle_nn::{Linear, VarBuilder, VarMap};

use crate::policy::Manifest;
use crate::policy::onnx_writer::{Dense, HistoryOrder, Mlp};

/// An MLP with ELU between layers.
pub struct MlpModule {
    layers: Vec<Linear>,
}

impl MlpModule {
    /// Layers registered in `vb`'s map, their values drawn afterwards by `initialise` (from the
    /// run's seed: candle's CPU generator cannot be seeded).
    pub fn new(vb: VarBuilder, sizes: &[usize]) -> Result<MlpModule> {
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                let vb = vb.pp(format!("layer{i}"));
                let weight = vb.get_with_hints((w[1], w[0]), "weight", candle_nn::Init::Const(0.0))?;
                let bias = vb.get_with_hints(w[1], "bias", candle_nn::Init::Const(0.0))?;
                Ok(Linear::new(weight, Some(bias)))
            })
            .collect::<Result<_>>()?;
        Ok(MlpModule { layers })
    }

    /// Each layer one node of candle's graph (`train::fused::dense`: the product, the bias and the
    /// ELU in one pass forward, their gradients in one backward).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            let bias = l.bias().expect("every layer has a bias");
            h = super::fused::dense(&h, l.weight(), bias, i + 1 < self.layers.len())?;
        }
        Ok(h)
    }

    /// Number of linear layers.
    pub fn layer_count(&self) -> usize {
        self.layers.len()
    }

    /// Multiply-adds of one forward pass for one sample (the weights' count).
    pub fn multiply_adds(&self) -> usize {
        self.layers.iter().map(|l| l.weight().elem_count()).sum()
    }

    /// The weights as the ONNX writer's MLP (same `[out, in]` layout as `nn.Linear`).
    pub fn to_mlp(&self) -> Result<Mlp> {
        let layers = self
            .layers
            .iter()
            .map(|l| {
                let w = l.weight();
                let (outputs, inputs) = w.dims2()?;
                Ok(Dense {
                    inputs,
                    outputs,
                    weight: w.flatten_all()?.to_vec1::<f32>()?,
                    bias: l.bias().expect("layers have biases").to_vec1::<f32>()?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Mlp { layers })
    }
}

/// Actor (FAME's context encoder, HIM estimator + head) and critic, with their variables in one map.
pub struct ActorCritic {
    /// Every trained variable, by name (what Adam steps and the checkpoint saves).
    pub vars: VarMap,
    /// FAME's upper-body context encoder mu (21 -> 256 -> 128 -> 8); none for Base and Base+Curr.
    pub encoder: Option<MlpModule>,
    /// H_z and the size of z (FAME).
    pub latent_history: usize,
    /// Size of z (FAME; 0 without an encoder).
    pub latent_size: usize,
    /// HIM's estimator E: the flattened history to Î (base velocity and latent).
    pub estimator: MlpModule,
    /// HIM's target encoder of the next one-step observation (training only).
    pub target: MlpModule,
    /// HIM's prototypes (SwAV), one per row (training only).
    pub prototypes: Var,
    /// The policy head N: the newest one-step observation and Î to the actions' means.
    pub head: MlpModule,
    /// The critic C: the critic's observation (and z for FAME) to the value.
    pub critic: MlpModule,
    /// log of the action noise's standard deviation, per action.
    pub log_std: Var,
    /// Size of one step of the actor's observation history (z included for FAME).
    pub step_size: usize,
    /// Steps in the actor's observation history.
    pub history: usize,
    /// Where the newest step sits in the flattened history.
    pub order: HistoryOrder,
    /// Where the tensors live (the CPU).
    pub device: Device,
}

/// The context encoder's input: q_ub (15), F_L (3), F_R (3).
pub const ENCODER_INPUT: usize = 21;
/// Size of Î: base velocity (3) + HIM latent (32).
pub const HIM: usize = crate::policy::HIM_SIZE;
/// HIM's prototype count (SPEC 4: Embedding(64, 32)).
pub const PROTOTYPES: usize = 64;
/// Swapped-prediction temperature and Sinkhorn-Knopp's entropy and iterations: SwAV's values
/// (the paper gives none).
const SWAP_TEMPERATURE: f64 = 0.1;
const SINKHORN_EPSILON: f64 = 0.05;
const SINKHORN_ITERATIONS: usize = 3;

/// Draws the initial values of every layer and of HIM's prototypes from `seed`, the variables
/// taken in the order of their names: weights and biases uniform in
/// ±1/√(inputs), as PyTorch's `nn.Linear` and so RSL-RL's networks start (candle's default,
/// Kaiming normal, starts 2.4 times larger, which made the first PPO steps' KL divergence
/// explode: measured KL 8–12 at learning rate 1e-3); the prototypes standard normal.
fn initialise(vars: &VarMap, seed: u64) -> Result<()> {
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};
    let data = vars.data().lock().expect("var map");
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    for (name, var) in in_name_order(&data) {
        let count = var.elem_count();
        // A layer's bias has the same bound as its weight: that of the layer's input width.
        let layer = name.strip_suffix(".weight").or_else(|| name.strip_suffix(".bias"));
        let inputs = layer.map_or(0, |layer| data[&format!("{layer}.weight")].dims()[1]);
        let values: Vec<f32> = if inputs > 0 {
            let bound = 1.0 / (inputs as f32).sqrt();
            (0..count).map(|_| rng.random_range(-bound..bound)).collect()
        } else if name == "him_prototypes" {
            (0..count).map(|_| StandardNormal.sample(&mut rng)).collect()
        } else {
            continue;
        };
        var.set(&Tensor::from_vec(values, var.shape(), var.device())?)?;
    }
    Ok(())
}

/// The variables of a var map in the order of their names (the map's own, hashed, order changes
/// from process to process).
fn in_name_order(data: &std::collections::HashMap<String, Var>) -> Vec<(&String, &Var)> {
    let mut named: Vec<(&String, &Var)> = data.iter().collect();
    named.sort_by(|a, b| a.0.cmp(b.0));
    named
}

impl ActorCritic {
    /// The paper's sizes for `manifest`; `critic_obs_size` is the environment's critic
    /// observation (o_t and the base velocity: 79), to which FAME's critic adds z_t (87).
    /// `seed` fixes every initial weight (the same seed, the same networks).
    pub fn new(manifest: &Manifest, critic_obs_size: usize, init_std: f64, seed: u64) -> Result<ActorCritic> {
        let device = Device::Cpu;
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &device);
        let actions = manifest.action.joints.len();
        let encoder = match &manifest.encoder {
            Some(e) => Some(MlpModule::new(vb.pp("encoder"), &[ENCODER_INPUT, 256, 128, e.latent_size])?),
            None => None,
        };
        let (latent_history, latent_size) =
            manifest.encoder.as_ref().map_or((0, 0), |e| (e.latent_history, e.latent_size));
        let estimator = MlpModule::new(vb.pp("estimator"), &[manifest.actor_input_size(), 256, 256, HIM])?;
        let target = MlpModule::new(vb.pp("him_target"), &[manifest.step_size(), 256, 256, HIM - 3])?;
        vb.get_with_hints((PROTOTYPES, HIM - 3), "him_prototypes", candle_nn::Init::Const(0.0))?;
        let head = MlpModule::new(vb.pp("head"), &[manifest.step_size() + HIM, 512, 256, 256, actions])?;
        let critic = MlpModule::new(vb.pp("critic"), &[critic_obs_size + latent_size, 512, 256, 256, 1])?;
        // Registered in the map (so it is optimised and checkpointed), then kept as a Var.
        vb.get_with_hints(actions, "log_std", candle_nn::Init::Const(init_std.ln()))?;
        initialise(&vars, seed)?;
        let (log_std, prototypes) = {
            let data = vars.data().lock().expect("var map");
            (data["log_std"].clone(), data["him_prototypes"].clone())
        };
        Ok(ActorCritic {
            vars,
            encoder,
            latent_history,
            latent_size,
            estimator,
            target,
            prototypes,
            head,
            critic,
            log_std,
            step_size: manifest.step_size(),
            history: manifest.observation.history_length,
            order: manifest.observation.history_order,
            device,
        })
    }

    /// Whether `layers` fit the module registered under `prefix` ("estimator", "head", "encoder",
    /// ...): the same count and every shape; the error says both.
    pub fn check_layers(&self, prefix: &str, layers: &[Dense]) -> anyhow::Result<()> {
        let data = self.vars.data().lock().expect("var map");
        let ours: Vec<(usize, usize)> = (0..)
            .map_while(|i| data.get(&format!("{prefix}.layer{i}.weight")))
            .map(|w| w.dims2())
            .collect::<Result<_>>()?;
        let theirs: Vec<(usize, usize)> = layers.iter().map(|d| (d.outputs, d.inputs)).collect();
        let shapes =
            |sizes: &[(usize, usize)]| sizes.iter().map(|(o, i)| format!("{i}->{o}")).collect::<Vec<_>>().join(", ");
        anyhow::ensure!(ours == theirs, "layers {} where the network has {}", shapes(&theirs), shapes(&ours));
        Ok(())
    }

    /// Sets the layers of the module registered under `prefix` from `layers` (the inverse of
    /// [`MlpModule::to_mlp`]), once [`ActorCritic::check_layers`] holds (else nothing is set).
    pub fn set_layers(&self, prefix: &str, layers: &[Dense]) -> anyhow::Result<()> {
        self.check_layers(prefix, layers).map_err(|e| anyhow::anyhow!("{prefix}: {e}"))?;
        let data = self.vars.data().lock().expect("var map");
        for (i, d) in layers.iter().enumerate() {
            let var = |part: &str| &data[&format!("{prefix}.layer{i}.{part}")];
            var("weight").set(&Tensor::from_vec(d.weight.clone(), (d.outputs, d.inputs), &self.device)?)?;
            var("bias").set(&Tensor::from_vec(d.bias.clone(), d.outputs, &self.device)?)?;
        }
        Ok(())
    }

    /// Every variable, in the order of their names: a sum over them (the gradient's norm) is
    /// then the same from run to run, which the map's own (hashed) order is not.
    pub fn vars_by_name(&self) -> Vec<Var> {
        let data = self.vars.data().lock().expect("var map");
        in_name_order(&data).into_iter().map(|(_, v)| v.clone()).collect()
    }

    /// Floating-point operations of one PPO minibatch step per sample, counted from the layers
    /// (2 per multiply-add; a trained layer's backward pass twice its forward: the input's and the
    /// weights' gradients): the actor with the estimator and the encoder, the mirrored actor for
    /// the symmetry loss (its estimator only forward: the head sees it detached), HIM's target
    /// encoder and the critic. Element-wise work is left out: this is what the GEMMs must do.
    pub fn update_flops_per_sample(&self) -> f64 {
        let trained = |m: &MlpModule| 6.0 * m.multiply_adds() as f64;
        let encoder = self.encoder.as_ref().map_or(0.0, |e| trained(e) * self.latent_history as f64);
        let actor = trained(&self.estimator) + trained(&self.head) + encoder;
        let mirrored = 2.0 * self.estimator.multiply_adds() as f64 + trained(&self.head) + encoder;
        actor + mirrored + trained(&self.target) + trained(&self.critic)
    }

    /// Multiplies the action layer's weights and biases by `scale`: with a small scale the
    /// initial policy commands (nearly) the default pose, as CleanRL and Stable-Baselines3
    /// start their actors (output-layer gain 0.01).
    pub fn scale_action_layer(&self, scale: f64) -> Result<()> {
        let last = self.head.layers.len() - 1;
        let data = self.vars.data().lock().expect("var map");
        for part in ["weight", "bias"] {
            let var = data.get(&format!("head.layer{last}.{part}")).expect("the head's last layer is registered");
            var.set(&(var.as_tensor() * scale)?)?;
        }
        Ok(())
    }

    /// Î = [velocity (3), L2-normalised latent (32)] from the flattened history.
    pub fn him(&self, obs: &Tensor) -> Result<Tensor> {
        let raw = self.estimator.forward(obs)?;
        let velocity = raw.narrow(1, 0, 3)?;
        let latent = raw.narrow(1, 3, HIM - 3)?;
        let norm = latent.sqr()?.sum_keepdim(1)?.sqrt()?.clamp(1e-12, f64::INFINITY)?;
        Tensor::cat(&[velocity, latent.broadcast_div(&norm)?], 1)
    }

    /// z for each row of encoder inputs `[x] x H_z` (batch, H_z * 21) -> (batch, H_z * 8).
    pub fn latents(&self, encoder_obs: &Tensor) -> Result<Tensor> {
        let encoder = self.encoder.as_ref().expect("latents need the FAME encoder");
        let batch = encoder_obs.dim(0)?;
        let z = encoder.forward(&encoder_obs.reshape((batch * self.latent_history, ENCODER_INPUT))?)?;
        z.reshape((batch, self.latent_history * self.latent_size))
    }

    /// The actor's input as the bundle sees it, and z_t (FAME). Base: `obs` itself. FAME: each
    /// history slot's o joined by its z, computed here from the encoder inputs so that the policy
    /// loss reaches the encoder ([o_t, z_t, o_t-1, z_t-1, ...] in the history's order).
    pub fn actor_input(&self, obs: &Tensor, encoder_obs: Option<&Tensor>) -> Result<(Tensor, Option<Tensor>)> {
        let Some(encoder_obs) = encoder_obs else { return Ok((obs.clone(), None)) };
        let batch = obs.dim(0)?;
        let (h, l) = (self.latent_history, self.latent_size);
        let z = self.latents(encoder_obs)?.reshape((batch, h, l))?;
        let o = obs.reshape((batch, h, self.step_size - l))?;
        let joined = Tensor::cat(&[o, z.clone()], 2)?.reshape((batch, h * self.step_size))?;
        Ok((joined, Some(z.narrow(1, self.newest_slot(), 1)?.squeeze(1)?)))
    }

    /// Where z_t sits among the history's slots.
    fn newest_slot(&self) -> usize {
        match self.order {
            HistoryOrder::NewestFirst => 0,
            HistoryOrder::NewestLast => self.latent_history - 1,
        }
    }

    /// z_t alone (batch, 8), as `actor_input` computes it, for the critic's input: the encoder
    /// on the newest slot's inputs only.
    pub fn latest_latent(&self, encoder_obs: &Tensor) -> Result<Tensor> {
        let encoder = self.encoder.as_ref().expect("latents need the FAME encoder");
        encoder.forward(&encoder_obs.narrow(1, self.newest_slot() * ENCODER_INPUT, ENCODER_INPUT)?.contiguous()?)
    }

    /// The action mean, Î and z_t (FAME) of the proprioceptive history `obs` and, for FAME, the
    /// encoder inputs. The head sees Î detached: the estimator learns from its own losses, as in
    /// HIMLoco, not from the policy gradient. The estimator sees z detached too: the encoder
    /// learns from the policy's objective (and the symmetry loss) only.
    pub fn actor(&self, obs: &Tensor, encoder_obs: Option<&Tensor>) -> Result<(Tensor, Tensor, Option<Tensor>)> {
        let (input, z) = self.actor_input(obs, encoder_obs)?;
        let him = self.him(&input.detach())?;
        Ok((self.head_mean(&input, &him)?, him, z))
    }

    /// The head's action mean from the actor's input (as `actor_input` builds it) and Î, which
    /// the head sees detached.
    pub fn head_mean(&self, input: &Tensor, him: &Tensor) -> Result<Tensor> {
        let newest = match self.order {
            HistoryOrder::NewestFirst => input.narrow(1, 0, self.step_size)?,
            HistoryOrder::NewestLast => input.narrow(1, self.step_size * (self.history - 1), self.step_size)?,
        };
        self.head.forward(&Tensor::cat(&[newest, him.detach()], 1)?)
    }

    /// HIM's target input: the next one-step observation, with its z for FAME (detached).
    pub fn next_step_input(&self, next_obs: &Tensor, next_encoder_input: Option<&Tensor>) -> Result<Tensor> {
        match next_encoder_input {
            None => Ok(next_obs.clone()),
            Some(x) => {
                let encoder = self.encoder.as_ref().expect("FAME encoder");
                Tensor::cat(&[next_obs, &encoder.forward(x)?.detach()], 1)
            }
        }
    }

    /// HIM's contrastive loss (swapped prediction over prototypes, as SwAV): the latent of the
    /// history and the target encoding of the next one-step observation must pick the same
    /// prototypes. `weights` (0/1 per sample) drop samples whose next observation is a reset.
    pub fn swap_loss(&self, him: &Tensor, next_step: &Tensor, weights: &Tensor) -> Result<Tensor> {
        let unit = |x: &Tensor| -> Result<Tensor> {
            let norm = x.sqr()?.sum_keepdim(1)?.sqrt()?.clamp(1e-12, f64::INFINITY)?;
            x.broadcast_div(&norm)
        };
        let source = him.narrow(1, 3, HIM - 3)?; // already unit length
        let target = unit(&self.target.forward(next_step)?)?;
        let prototypes = unit(self.prototypes.as_tensor())?;
        let scores_s = source.matmul(&prototypes.t()?)?;
        let scores_t = target.matmul(&prototypes.t()?)?;
        let q_s = sinkhorn(&scores_s.detach())?;
        let q_t = sinkhorn(&scores_t.detach())?;
        let log_p_s = candle_nn::ops::log_softmax(&(scores_s / SWAP_TEMPERATURE)?, D::Minus1)?;
        let log_p_t = candle_nn::ops::log_softmax(&(scores_t / SWAP_TEMPERATURE)?, D::Minus1)?;
        let per_sample = ((q_s * log_p_t)? + (q_t * log_p_s)?)?.sum(1)?;
        let total = weights.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
        (per_sample * weights)?.sum_all()? * (-0.5 / total)
    }

    /// V of the critic's observation [o_t, v] and, for FAME, z_t (inserted as [o_t, z_t, v],
    /// SPEC 3; detached: the value loss does not shape the encoder).
    pub fn value(&self, critic_obs: &Tensor, z: Option<&Tensor>) -> Result<Tensor> {
        let input = match z {
            None => critic_obs.clone(),
            Some(z) => {
                let o = self.step_size - self.latent_size;
                let rest = critic_obs.dim(1)? - o;
                Tensor::cat(&[critic_obs.narrow(1, 0, o)?, z.detach(), critic_obs.narrow(1, o, rest)?], 1)?
            }
        };
        self.critic.forward(&input)?.squeeze(D::Minus1)
    }

    /// The action noise's standard deviation, per action.
    pub fn std(&self) -> Result<Tensor> {
        self.log_std.as_tensor().exp()
    }

    /// Log-density of `actions` under N(mean, std^2), summed over actions (batch).
    pub fn log_prob(&self, mean: &Tensor, actions: &Tensor) -> Result<Tensor> {
        let log_std = self.log_std.as_tensor();
        let z = actions.broadcast_sub(mean)?.broadcast_div(&log_std.exp()?)?;
        let k = mean.dim(1)? as f64;
        let per = (z.sqr()? * -0.5)?.sum(1)?;
        per.broadcast_sub(&log_std.sum_all()?)? - 0.5 * k * (2.0 * std::f64::consts::PI).ln()
    }

    /// Entropy of the Gaussian (the same for every sample).
    pub fn entropy(&self) -> Result<Tensor> {
        let k = self.log_std.as_tensor().dim(0)? as f64;
        self.log_std.as_tensor().sum_all()? + 0.5 * k * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln()
    }

    /// A `rows × columns` f32 tensor on the networks' device from equal-length rows.
    pub fn tensor(&self, rows: &[Vec<f32>]) -> Result<Tensor> {
        let n = rows.len();
        let d = rows.first().map_or(0, |r| r.len());
        Tensor::from_vec(rows.iter().flatten().copied().collect::<Vec<f32>>(), (n, d), &self.device)
    }
}

/// Soft assignments of a batch to prototypes with equal use of every prototype (Sinkhorn-Knopp,
/// as SwAV): rows sum to 1.
fn sinkhorn(scores: &Tensor) -> Result<Tensor> {
    let (batch, prototypes) = scores.dims2()?;
    // Subtracting the maximum keeps exp finite; the normalisations remove the factor.
    let max = scores.max_all()?.to_scalar::<f32>()? as f64;
    let mut q = ((scores - max)? / SINKHORN_EPSILON)?.exp()?;
    q = (&q / q.sum_all()?.to_scalar::<f32>()? as f64)?;
    for _ in 0..SINKHORN_ITERATIONS {
        // Each prototype gets 1/K of the mass, then each sample 1/B.
        q = (q.broadcast_div(&q.sum_keepdim(0)?)? / prototypes as f64)?;
        q = (q.broadcast_div(&q.sum_keepdim(1)?)? / batch as f64)?;
    }
    q * batch as f64
}

/// An exponential moving average of a network's weights (Polyak averaging): the bundle a run
/// exports can be the average of its last iterates instead of the last one, whose closed-loop
/// level swings from one checkpoint to the next. Not checkpointed: a resumed run starts the
/// average afresh from its weights.
pub struct WeightAverage {
    /// Each variable with its average, by name (a stable order).
    entries: Vec<(String, Var, Tensor)>,
    /// The weight of the old average per update, in [0, 1).
    decay: f64,
}

impl WeightAverage {
    /// An average of `vars` starting at their current values; `decay` is clamped to [0, 0.999999].
    pub fn new(vars: &VarMap, decay: f64) -> Result<WeightAverage> {
        let data = vars.data().lock().expect("var map");
        let mut entries: Vec<(String, Var, Tensor)> = data
            .iter()
            .map(|(name, var)| Ok((name.clone(), var.clone(), var.as_tensor().copy()?)))
            .collect::<Result<_>>()?;
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(WeightAverage { entries, decay: decay.clamp(0.0, 0.999_999) })
    }

    /// average <- decay · average + (1 − decay) · weights.
    pub fn update(&mut self) -> Result<()> {
        for (_, var, average) in &mut self.entries {
            *average = ((&*average * self.decay)? + (var.as_tensor() * (1.0 - self.decay))?)?;
        }
        Ok(())
    }

    /// Runs `f` with the averaged weights in the network, then puts the trained ones back.
    pub fn with_averaged<R>(&self, f: impl FnOnce() -> anyhow::Result<R>) -> anyhow::Result<R> {
        let mut trained = Vec::with_capacity(self.entries.len());
        for (_, var, average) in &self.entries {
            trained.push(var.as_tensor().copy()?);
            var.set(average)?;
        }
        let result = f();
        for ((_, var, _), weights) in self.entries.iter().zip(&trained) {
            var.set(weights)?;
        }
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::Variant;

    #[test]
    fn log_density_and_entropy_are_the_gaussians() {
        let manifest = Manifest::paper(Variant::Base, "t", HistoryOrder::NewestFirst);
        let nets = ActorCritic::new(&manifest, 79, 0.5, 1).unwrap();
        let mean = nets.tensor(&[vec![0.0; 12]]).unwrap();
        let actions = nets.tensor(&[vec![0.5; 12]]).unwrap();
        let lp = nets.log_prob(&mean, &actions).unwrap().to_vec1::<f32>().unwrap()[0] as f64;
        // 12 dims of N(0, 0.5^2) at 0.5: each -0.5 - ln 0.5 - 0.5 ln 2 pi.
        let per = -0.5 - 0.5f64.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((lp - 12.0 * per).abs() < 1e-4, "{lp}");
        let h = nets.entropy().unwrap().to_scalar::<f32>().unwrap() as f64;
        let per = 0.5f64.ln() + 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln();
        assert!((h - 12.0 * per).abs() < 1e-4, "{h}");
        // Î's latent is unit length.
        let obs = nets.tensor(&[vec![0.3; 228]]).unwrap();
        let him = nets.him(&obs).unwrap().to_vec2::<f32>().unwrap();
        let norm: f32 = him[0][3..].iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5);
    }

    #[test]
    fn sinkhorn_balances_prototypes_and_the_swap_loss_rewards_agreement() {
        let device = Device::Cpu;
        // Cosine-like similarities (seeded), as between unit latents and unit prototypes.
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let values: Vec<f32> = (0..32 * 64).map(|_| rng.random_range(-0.6f32..0.6)).collect();
        let scores = Tensor::from_vec(values, (32, 64), &device).unwrap();
        let q = sinkhorn(&scores).unwrap();
        let rows = q.sum(1).unwrap().to_vec1::<f32>().unwrap();
        assert!(rows.iter().all(|r| (r - 1.0).abs() < 1e-4), "{rows:?}");
        let cols = q.sum(0).unwrap().to_vec1::<f32>().unwrap();
        // Each of the 64 prototypes gets about 32/64 of the batch: far more evenly than a plain
        // softmax at the same sharpness would share it (3 iterations are approximate).
        let spread = |c: &[f32]| c.iter().fold(0.0f32, |m, v| m.max((v - 0.5).abs()));
        let softmax = candle_nn::ops::softmax(&(&scores / SINKHORN_EPSILON).unwrap(), D::Minus1).unwrap();
        let plain = softmax.sum(0).unwrap().to_vec1::<f32>().unwrap();
        assert!(spread(&cols) < 0.3 * spread(&plain), "sinkhorn {} vs softmax {}", spread(&cols), spread(&plain));
        // The loss falls when the target encoder is trained to agree with the source.
        let manifest = Manifest::paper(Variant::Base, "t", HistoryOrder::NewestFirst);
        let nets = ActorCritic::new(&manifest, 79, 1.0, 1).unwrap();
        let obs = Tensor::randn(0f32, 1.0, (64, 228), &device).unwrap();
        let next = obs.narrow(1, 0, 76).unwrap();
        let weights = Tensor::ones(64, DType::F32, &device).unwrap();
        let mut opt = candle_nn::AdamW::new(
            nets.vars.all_vars(),
            candle_nn::ParamsAdamW { lr: 1e-3, weight_decay: 0.0, ..Default::default() },
        )
        .unwrap();
        use candle_nn::Optimizer;
        let loss_at = |nets: &ActorCritic| {
            let him = nets.him(&obs).unwrap();
            nets.swap_loss(&him, &next, &weights).unwrap()
        };
        let first = loss_at(&nets).to_scalar::<f32>().unwrap();
        for _ in 0..50 {
            opt.backward_step(&loss_at(&nets)).unwrap();
        }
        let last = loss_at(&nets).to_scalar::<f32>().unwrap();
        assert!(last < first * 0.9, "swap loss {first} -> {last}");
        // A zero weight removes a sample.
        let none = Tensor::zeros(64, DType::F32, &device).unwrap();
        let him = nets.him(&obs).unwrap();
        assert_eq!(nets.swap_loss(&him, &next, &none).unwrap().to_scalar::<f32>().unwrap(), 0.0);
    }
}

#[cfg(test)]
mod weight_average_tests {
    use super::*;

    #[test]
    fn the_average_follows_the_weights_and_is_swapped_in_only_inside() {
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu);
        let w = vb.get_with_hints((2, 2), "w", candle_nn::init::Init::Const(1.0)).unwrap();
        let var = vars.data().lock().unwrap().get("w").unwrap().clone();
        let mut average = WeightAverage::new(&vars, 0.75).unwrap();
        let read = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Trained to 5, then to 9: 0.75 * 1 + 0.25 * 5 = 2, then 0.75 * 2 + 0.25 * 9 = 3.75.
        var.set(&Tensor::full(5.0f32, (2, 2), &Device::Cpu).unwrap()).unwrap();
        average.update().unwrap();
        var.set(&Tensor::full(9.0f32, (2, 2), &Device::Cpu).unwrap()).unwrap();
        average.update().unwrap();
        let inside = average.with_averaged(|| Ok(read(var.as_tensor()))).unwrap();
        assert!(inside.iter().all(|v| (v - 3.75).abs() < 1e-6), "{inside:?}");
        // The trained weights are back after it (the tensor a module holds sees them too).
        assert_eq!(read(var.as_tensor()), vec![9.0; 4]);
        assert_eq!(read(&w), vec![9.0; 4]);
    }
}
