//! Distillation of the force-aware expert (`force_balance`) into the paper's networks by DAgger
//! (Ross, Gordon, Bagnell 2011): every iteration the environments run the mixture policy — each
//! step, each environment, the expert's action with probability β, else the student's — the
//! expert labels every visited state with its action, the labelled states join an aggregated
//! dataset, and the student is fitted to it by supervised regression. β falls from 1 to 0 over
//! `beta_decay_iterations`, so the student soon acts and the dataset holds the states *its own*
//! mistakes lead to, with the expert's correction for each (what behaviour cloning lacks).
//!
//! The student sees only what it sees at deployment: its noisy observation history and, for FAME,
//! the encoder's inputs as the environment builds them (with `env.encoder_forces = "dynamic"`:
//! the dynamic estimator on the simulated sensors). HIM's losses (velocity regression, swapped
//! prediction) stay on. The expert is privileged: exact sensors and the true hand forces.

use std::time::Instant;

use super::adam::Adam;
use candle_core::Tensor;
use candle_core::backprop::GradStore;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

pub use super::bookkeeping::{DistillConfig, DistillStats};
use super::bookkeeping::{EpisodeTally, IterationMetrics, RunState, TrainConfig, checkpoint_due};
use super::env::VecEnv;
use super::mirror::VectorMirror;
use super::nets::{ActorCritic, WeightAverage};

/// The aggregated dataset: fixed-width rows in flat ring buffers.
struct Dataset {
    capacity: usize,
    len: usize,
    next: usize,
    columns: Vec<Column>,
}

struct Column {
    width: usize,
    data: Vec<f32>,
}

/// The dataset's columns, by position.
const OBS: usize = 0;
const ENCODER: usize = 1;
const NEXT_STEP: usize = 2;
const NEXT_ENCODER: usize = 3;
const LABEL: usize = 4;
const VELOCITY: usize = 5;
const NEXT_VALID: usize = 6;

impl Dataset {
    fn new(capacity: usize, widths: [usize; 7]) -> Dataset {
        Dataset {
            capacity,
            len: 0,
            next: 0,
            columns: widths.iter().map(|&width| Column { width, data: Vec::new() }).collect(),
        }
    }

    fn push(&mut self, row: [&[f32]; 7]) {
        for (c, values) in self.columns.iter_mut().zip(row) {
            debug_assert_eq!(values.len(), c.width);
            if self.len < self.capacity {
                c.data.extend_from_slice(values);
            } else {
                c.data[self.next * c.width..(self.next + 1) * c.width].copy_from_slice(values);
            }
        }
        self.len = (self.len + 1).min(self.capacity);
        self.next = (self.next + 1) % self.capacity;
    }

    /// Writes the rows, oldest first, after a header (iteration, rows, the columns' widths) and
    /// before a CRC-32 of everything before it; to a temporary first, renamed into place.
    fn save(&self, path: &std::path::Path, iteration: usize) -> std::io::Result<()> {
        use std::io::Write;
        let tmp = path.with_extension("bin.tmp");
        let mut file = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&tmp)?);
        let mut crc = crc32fast::Hasher::new();
        let mut put = |file: &mut std::io::BufWriter<std::fs::File>, bytes: &[u8]| -> std::io::Result<()> {
            crc.update(bytes);
            file.write_all(bytes)
        };
        put(&mut file, DATASET_MAGIC)?;
        for v in [iteration, self.len].into_iter().chain(self.columns.iter().map(|c| c.width)) {
            put(&mut file, &(v as u64).to_le_bytes())?;
        }
        // Full, the ring's oldest row sits at `next`.
        let oldest = if self.len == self.capacity { self.next } else { 0 };
        let mut bytes = Vec::new();
        for c in &self.columns {
            let (newer, older) = c.data[..self.len * c.width].split_at(oldest * c.width);
            for part in [older, newer] {
                for chunk in part.chunks(1 << 16) {
                    bytes.clear();
                    bytes.extend(chunk.iter().flat_map(|v| v.to_le_bytes()));
                    put(&mut file, &bytes)?;
                }
            }
        }
        let crc = crc.finalize();
        file.write_all(&crc.to_le_bytes())?;
        file.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, path)
    }

    /// The dataset `save` wrote at `iteration` (`None`: at any), in a ring of `capacity` (the
    /// newest rows kept where it holds fewer). Errors say why it cannot be used: absent, torn,
    /// another iteration's, or rows of other widths.
    fn load(
        path: &std::path::Path,
        iteration: Option<usize>,
        capacity: usize,
        widths: [usize; 7],
    ) -> anyhow::Result<Dataset> {
        use anyhow::Context;
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let header = DATASET_MAGIC.len() + 9 * 8;
        anyhow::ensure!(
            bytes.len() >= header + 4 && bytes.starts_with(DATASET_MAGIC),
            "{}: not a dataset file",
            path.display()
        );
        let (body, stored_crc) = bytes.split_at(bytes.len() - 4);
        anyhow::ensure!(
            crc32fast::hash(body) == u32::from_le_bytes(stored_crc.try_into().expect("4 bytes")),
            "{}: torn (its checksum does not match)",
            path.display()
        );
        let word = |k: usize| {
            let at = DATASET_MAGIC.len() + 8 * k;
            u64::from_le_bytes(body[at..at + 8].try_into().expect("8 bytes")) as usize
        };
        let (saved_iteration, rows) = (word(0), word(1));
        let saved_widths: Vec<usize> = (0..7).map(|k| word(2 + k)).collect();
        if let Some(iteration) = iteration {
            anyhow::ensure!(
                saved_iteration == iteration,
                "{}: saved at iteration {saved_iteration}, the checkpoint is at {iteration}",
                path.display()
            );
        }
        anyhow::ensure!(
            saved_widths == widths,
            "{}: rows of widths {saved_widths:?}, this run's are {widths:?}",
            path.display()
        );
        let row_width: usize = widths.iter().sum();
        anyhow::ensure!(body.len() == header + 4 * rows * row_width, "{}: truncated", path.display());
        let kept = rows.min(capacity);
        let mut at = header;
        let columns = widths
            .iter()
            .map(|&width| {
                let column = &body[at..at + 4 * rows * width];
                at += column.len();
                let data = column[4 * (rows - kept) * width..]
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
                    .collect();
                Column { width, data }
            })
            .collect();
        Ok(Dataset { capacity, len: kept, next: kept % capacity, columns })
    }

    /// The rows `picks` of column `c` as a (rows, width) tensor (None for an empty column).
    fn gather(&self, c: usize, picks: &[usize], nets: &ActorCritic) -> candle_core::Result<Option<Tensor>> {
        let col = &self.columns[c];
        if col.width == 0 {
            return Ok(None);
        }
        let mut out = Vec::with_capacity(picks.len() * col.width);
        for &i in picks {
            out.extend_from_slice(&col.data[i * col.width..(i + 1) * col.width]);
        }
        Tensor::from_vec(out, (picks.len(), col.width), &nets.device).map(Some)
    }
}

/// The extra copies of a row whose state is `since_onset_s` after its episode's latest onset
/// ([`DistillConfig::onset_replay_s`]).
fn onset_copies(since_onset_s: f64, d: &DistillConfig) -> usize {
    if since_onset_s < d.onset_replay_s { d.onset_replay_copies } else { 0 }
}

/// Each environment's newest dataset rows, to push again when its episode falls
/// ([`DistillConfig::fall_replay_steps`]).
struct FallReplay {
    steps: usize,
    copies: usize,
    recent: Vec<std::collections::VecDeque<[Vec<f32>; 7]>>,
}

impl FallReplay {
    fn new(envs: usize, steps: usize, copies: usize) -> FallReplay {
        FallReplay { steps, copies, recent: vec![Default::default(); envs] }
    }

    fn on(&self) -> bool {
        self.steps > 0 && self.copies > 0
    }

    /// Environment `env` pushed `row` into the dataset.
    fn record(&mut self, env: usize, row: [&[f32]; 7]) {
        if !self.on() {
            return;
        }
        let recent = &mut self.recent[env];
        if recent.len() == self.steps {
            recent.pop_front();
        }
        recent.push_back(row.map(<[f32]>::to_vec));
    }

    /// Environment `env`'s episode ended; after a fall its recent rows go into `data` again.
    /// Returns the rows pushed.
    fn episode_ended(&mut self, env: usize, fell: bool, data: &mut Dataset) -> usize {
        let recent = std::mem::take(&mut self.recent[env]);
        if !fell {
            return 0;
        }
        for _ in 0..self.copies {
            for row in &recent {
                data.push([&row[0], &row[1], &row[2], &row[3], &row[4], &row[5], &row[6]]);
            }
        }
        recent.len() * self.copies
    }
}

/// The distillation's learner: the optimiser and the mirrors for the symmetric samples.
pub struct Distiller {
    /// The distillation settings.
    pub config: DistillConfig,
    optimizer: Adam,
    obs_mirror: VectorMirror,
    encoder_mirror: Option<VectorMirror>,
    action_mirror: VectorMirror,
}

impl Distiller {
    /// A learner of `nets`' actor (the critic and the action noise are left out), with the mirrors
    /// of the observation history and (FAME) of the encoder's input history.
    pub fn new(
        config: DistillConfig,
        nets: &ActorCritic,
        obs_mirror: VectorMirror,
        encoder_mirror: Option<VectorMirror>,
    ) -> candle_core::Result<Distiller> {
        // The actor's variables only: the critic and the action noise are PPO's.
        let actor_vars: Vec<_> = {
            let data = nets.vars.data().lock().expect("var map");
            data.iter()
                .filter(|(name, _)| !name.starts_with("critic") && *name != "log_std")
                .map(|(_, v)| v.clone())
                .collect()
        };
        Ok(Distiller {
            optimizer: Adam::new(actor_vars, config.learning_rate),
            config,
            obs_mirror,
            encoder_mirror,
            action_mirror: VectorMirror::actions(),
        })
    }

    /// The gradient of the distillation loss on one batch, and its terms (imitation, velocity,
    /// swap; the symmetry loss's value).
    fn gradients(&self, nets: &ActorCritic, batch: &StepBatch) -> candle_core::Result<(GradStore, [Tensor; 3], f64)> {
        let c = &self.config;
        // Two halves on two threads, their parameters disjoint (the head sees Î detached, the
        // estimator its input detached): this one the policy's losses (imitation, symmetry) for the
        // head and the encoder, the other HIM's (velocity, swap) for the estimator, the target and
        // the prototypes. The other half sends Î over as a constant; the gradients are added.
        let (him_tx, him_rx) = std::sync::mpsc::channel::<Tensor>();
        let (policy, him_side) = std::thread::scope(|scope| {
            let him_side = scope.spawn(|| {
                let him_tx = him_tx;
                // The estimator's input: its values only (z's encoder learns on the other side).
                let (input, _) = nets.actor_input(batch.obs, batch.encoder)?;
                let him = nets.him(&input.detach())?;
                let _ = him_tx.send(him.detach());
                let estimator = (him.narrow(1, 0, 3)? - batch.velocity)?.sqr()?.mean_all()?;
                let swap = nets.swap_loss(&him, batch.next_step, batch.next_valid)?;
                let grads = ((&estimator * c.estimator_coef)? + (&swap * c.swap_coef)?)?.backward()?;
                Ok::<_, candle_core::Error>((estimator, swap, grads))
            });
            let policy = (|| {
                let (input, _) = nets.actor_input(batch.obs, batch.encoder)?;
                let him = him_rx.recv().map_err(|_| candle_core::Error::Msg("HIM's side failed".into()))?;
                let means = nets.head_mean(&input, &him)?;
                let imitation = (&means - batch.labels)?.sqr()?.mean_all()?;
                let mut loss = imitation.clone();
                let mut symmetry_value = 0.0;
                if c.symmetry_coef > 0.0 {
                    let rows = |t: &Tensor| t.to_vec2::<f32>();
                    let mirror_rows = |m: &VectorMirror, t: &Tensor| -> candle_core::Result<Tensor> {
                        let mirrored: Vec<Vec<f32>> = rows(t)?.iter().map(|r| m.apply(r)).collect();
                        nets.tensor(&mirrored)
                    };
                    let obs_m = mirror_rows(&self.obs_mirror, batch.obs)?;
                    let encoder_m = match (&self.encoder_mirror, batch.encoder) {
                        (Some(m), Some(x)) => Some(mirror_rows(m, x)?),
                        _ => None,
                    };
                    let labels_m = mirror_rows(&self.action_mirror, batch.labels)?;
                    let (means_m, _, _) = nets.actor(&obs_m, encoder_m.as_ref())?;
                    let symmetry = (means_m - labels_m)?.sqr()?.mean_all()?;
                    symmetry_value = symmetry.to_scalar::<f32>()? as f64;
                    loss = (loss + (symmetry * c.symmetry_coef)?)?;
                }
                Ok::<_, candle_core::Error>((imitation, symmetry_value, loss.backward()?))
            })();
            (policy, him_side.join().expect("HIM's thread"))
        });
        let ((imitation, symmetry_value, mut grads), (estimator, swap, him_grads)) = (policy?, him_side?);
        super::ppo::add_gradients(&mut grads, &him_grads, &nets.vars.all_vars())?;
        Ok((grads, [imitation, estimator, swap], symmetry_value))
    }

    /// One gradient step on the rows `picks`; returns (imitation, symmetry, estimator, swap)
    /// losses, or none when the gradient was not finite and the step was dropped.
    fn step(&mut self, nets: &ActorCritic, data: &Dataset, picks: &[usize]) -> candle_core::Result<Option<[f64; 4]>> {
        let c = &self.config;
        let some = |t: candle_core::Result<Option<Tensor>>| t.map(|t| t.expect("a filled column"));
        let obs = some(data.gather(OBS, picks, nets))?;
        let encoder = data.gather(ENCODER, picks, nets)?;
        let labels = some(data.gather(LABEL, picks, nets))?;
        let velocity = some(data.gather(VELOCITY, picks, nets))?;
        let next_valid = some(data.gather(NEXT_VALID, picks, nets))?.squeeze(1)?;
        let next_step = some(data.gather(NEXT_STEP, picks, nets))?;
        let next_encoder = data.gather(NEXT_ENCODER, picks, nets)?;
        let next_step = nets.next_step_input(&next_step, next_encoder.as_ref())?;

        let batch = StepBatch {
            obs: &obs,
            encoder: encoder.as_ref(),
            labels: &labels,
            velocity: &velocity,
            next_step: &next_step,
            next_valid: &next_valid,
        };
        let (mut grads, [imitation, estimator, swap], symmetry_value) = self.gradients(nets, &batch)?;
        // A non-finite gradient would make every weight NaN for good: the step is dropped.
        let norm = super::ppo::clip_gradients(&mut grads, &nets.vars_by_name(), c.max_grad_norm)?;
        if !norm.is_finite() {
            return Ok(None);
        }
        self.optimizer.step(&grads)?;
        Ok(Some([
            imitation.to_scalar::<f32>()? as f64,
            symmetry_value,
            estimator.to_scalar::<f32>()? as f64,
            swap.to_scalar::<f32>()? as f64,
        ]))
    }
}

/// One batch of the dataset as tensors.
struct StepBatch<'t> {
    obs: &'t Tensor,
    encoder: Option<&'t Tensor>,
    labels: &'t Tensor,
    velocity: &'t Tensor,
    next_step: &'t Tensor,
    next_valid: &'t Tensor,
}

/// Iterations without updates after a resume or a warm start that found no dataset to go on with
/// (see [`DistillConfig::checkpoint_dataset`]).
pub const REFILL_ITERATIONS: usize = 16;

/// The aggregated dataset's file in a run folder, and its first bytes.
pub const DATASET_FILE: &str = "dataset.bin";
const DATASET_MAGIC: &[u8; 8] = b"FAMEDAT1";

/// The distillation loop (see the module's documentation), from `state` to `config.iterations`;
/// `after_iteration` gets each iteration's metrics and the weight average, if one is kept (it
/// logs them, and saves and exports at the run's checkpoint interval).
#[allow(clippy::too_many_arguments)]
pub fn run(
    config: &TrainConfig,
    out: &std::path::Path,
    venv: &mut VecEnv,
    nets: &ActorCritic,
    mirrors: (VectorMirror, Option<VectorMirror>),
    state: &mut RunState,
    mut after_iteration: impl FnMut(&RunState, &IterationMetrics, Option<&WeightAverage>) -> anyhow::Result<()>,
    progress: Option<&indicatif::ProgressBar>,
) -> anyhow::Result<()> {
    let d = config.distill.clone();
    for env in &mut venv.envs {
        env.enable_expert(d.expert_memoryless);
    }
    let mut learner = Distiller::new(d.clone(), nets, mirrors.0, mirrors.1)?;
    let mut average =
        if d.weight_average_decay > 0.0 { Some(WeightAverage::new(&nets.vars, d.weight_average_decay)?) } else { None };
    let n = venv.len();
    let fame = nets.encoder.is_some();
    let e0 = &venv.envs[0];
    let widths = [
        e0.actor_obs.len(),
        e0.encoder_obs().len(),
        e0.newest_step().len(),
        e0.newest_encoder_input().len(),
        e0.expert_action.len(),
        3,
        1,
    ];
    let capacity = d.dataset_samples.max(config.num_envs);
    let mut data = Dataset::new(capacity, widths);
    let mut refill_until = 0;
    // (A start from a bundle is at iteration 0 with `init_from` set, and has no dataset either.)
    if (state.iteration > 0 || config.init_from.is_some()) && state.iteration < config.iterations {
        // A resume goes on with the dataset of its own checkpoint; a warm start with its source's.
        // Without one, the run refills the dataset from the current student for
        // `REFILL_ITERATIONS` before it updates again: fitted to a few thousand fresh samples,
        // the student would forget the rest.
        // A run's own dataset and a warm start's must be of the checkpoint's iteration; a bundle
        // has no iteration, so a `dataset.bin` put beside its manifest (another run's, its rows
        // labelled by the same expert) is taken as it is.
        let bundle_start = state.iteration == 0;
        let mut folders = vec![(out, Some(state.iteration))];
        if let Some(source) = config.init_from.as_deref() {
            folders.push((source, (!bundle_start).then_some(state.iteration)));
        }
        let found = if d.checkpoint_dataset {
            folders.into_iter().find_map(|(folder, at)| {
                let path = folder.join(DATASET_FILE);
                match Dataset::load(&path, at, capacity, widths) {
                    Ok(loaded) => Some((path, loaded)),
                    Err(e) => {
                        if path.exists() {
                            eprintln!("the dataset is not used: {e:#}");
                        }
                        None
                    }
                }
            })
        } else {
            None
        };
        match found {
            Some((path, loaded)) => {
                eprintln!("going on with the {} samples of {}", loaded.len, path.display());
                data = loaded;
            }
            None => {
                eprintln!("no dataset to go on with: refilling it for {REFILL_ITERATIONS} iterations before updating");
                refill_until = state.iteration + REFILL_ITERATIONS;
            }
        }
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(config.seed ^ 0xd15 ^ state.iteration as u64);
    let mut tally = EpisodeTally::new(n);
    let mut replay = FallReplay::new(n, d.fall_replay_steps, d.fall_replay_copies);
    while state.iteration < config.iterations {
        let start = Instant::now();
        // β and the learning rate count from this run's start (a warm start's source iteration).
        let into_run = state.iteration - state.run_start_iteration;
        let beta = d.beta(into_run);
        let (mut expert_steps, mut gap) = (0usize, 0.0f64);
        let (mut dropped_rows, mut gap_rows, mut unrecoverable_rows, mut replayed_rows, mut onset_rows) =
            (0usize, 0usize, 0usize, 0usize, 0usize);
        for _ in 0..config.steps_per_env {
            let obs: Vec<Vec<f32>> = venv.envs.iter().map(|e| e.actor_obs.clone()).collect();
            let encoder_obs: Vec<Vec<f32>> = venv.envs.iter().map(|e| e.encoder_obs().to_vec()).collect();
            let labels: Vec<Vec<f32>> = venv.envs.iter().map(|e| e.expert_action.clone()).collect();
            let encoder_t = if fame { Some(nets.tensor(&encoder_obs)?) } else { None };
            let (means, _, _) = nets.actor(&nets.tensor(&obs)?, encoder_t.as_ref())?;
            let means = means.detach().to_vec2::<f32>()?;
            let actions: Vec<Vec<f32>> = means
                .iter()
                .zip(&labels)
                .map(|(mean, label)| {
                    let error = mean.iter().zip(label).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>();
                    if error.is_finite() {
                        gap += error / mean.len() as f64;
                        gap_rows += 1;
                    }
                    if rng.random::<f64>() < beta {
                        expert_steps += 1;
                        label.clone()
                    } else {
                        mean.iter()
                            .map(|m| {
                                let e: f32 = StandardNormal.sample(&mut rng);
                                m + d.student_noise_std as f32 * e
                            })
                            .collect()
                    }
                })
                .collect();
            let velocities: Vec<[f32; 3]> = venv.envs.iter().map(|e| e.base_linvel).collect();
            let recoverable: Vec<bool> = venv.envs.iter().map(|e| e.recoverable()).collect();
            let onset_copies: Vec<usize> =
                venv.envs.iter().map(|e| onset_copies(e.since_onset_s(d.onset_replay_force_steps), &d)).collect();
            let steps = venv.step(&actions);
            for (k, s) in steps.iter().enumerate() {
                tally.record(k, s, s.reward);
                let env = &venv.envs[k];
                // The observation after a termination belongs to the next episode: not HIM's target.
                let valid = [if s.done { 0.0f32 } else { 1.0 }];
                let row: [&[f32]; 7] = [
                    &obs[k],
                    &encoder_obs[k],
                    env.newest_step(),
                    env.newest_encoder_input(),
                    &labels[k],
                    &velocities[k],
                    &valid,
                ];
                // A row with a non-finite value (a state gone wild) would poison every later step.
                if row.iter().any(|r| r.iter().any(|v| !v.is_finite())) {
                    dropped_rows += 1;
                } else if !recoverable[k] {
                    // A fall in progress teaches nothing about balance (see `StandEnv::recoverable`).
                    unrecoverable_rows += 1;
                } else {
                    for _ in 0..=onset_copies[k] {
                        data.push(row);
                    }
                    onset_rows += onset_copies[k];
                    replay.record(k, row);
                }
                if s.done {
                    replayed_rows += replay.episode_ended(k, !s.timeout, &mut data);
                }
            }
        }
        let rollout_s = start.elapsed().as_secs_f64();

        let span = config.iterations.saturating_sub(state.run_start_iteration + 1).max(1);
        let progress_ratio = (into_run as f64 / span as f64).min(1.0);
        let learning_rate = d.learning_rate * (1.0 - (1.0 - d.final_learning_rate_ratio) * progress_ratio);
        learner.optimizer.set_learning_rate(learning_rate);
        let mut losses = [0.0f64; 4];
        let (mut applied, mut dropped_steps) = (0usize, 0usize);
        let updates = if state.iteration < refill_until { 0 } else { d.updates_per_iteration };
        for _ in 0..updates {
            let picks: Vec<usize> = (0..d.minibatch.min(data.len)).map(|_| rng.random_range(0..data.len)).collect();
            match learner.step(nets, &data, &picks)? {
                Some(step) => {
                    applied += 1;
                    for (sum, v) in losses.iter_mut().zip(step) {
                        *sum += v;
                    }
                }
                None => dropped_steps += 1,
            }
        }
        for v in &mut losses {
            *v /= applied.max(1) as f64;
        }
        if let Some(average) = average.as_mut().filter(|_| applied > 0) {
            average.update()?;
        }
        let nonfinite_actions: usize = venv.envs.iter().map(|e| e.nonfinite_actions).sum();
        let nonfinite_states: usize = venv.envs.iter().map(|e| e.nonfinite_states).sum();
        let samples = n * config.steps_per_env;
        let wall = start.elapsed().as_secs_f64();
        let metrics = tally.close_iteration(
            state,
            venv,
            &config.env.curriculum,
            samples,
            (wall, rollout_s),
            learning_rate,
            super::ppo::UpdateStats {
                symmetry_loss: losses[1],
                estimator_loss: losses[2],
                swap_loss: losses[3],
                learning_rate,
                noise_std: d.student_noise_std,
                ..Default::default()
            },
            Some(DistillStats {
                beta,
                expert_share: expert_steps as f64 / samples as f64,
                student_gap: gap / gap_rows.max(1) as f64,
                imitation_loss: losses[0],
                dataset_samples: data.len,
                dropped_rows,
                unrecoverable_rows,
                dropped_steps,
                nonfinite_actions,
                nonfinite_states,
                replayed_rows,
                onset_rows,
            }),
        );
        if let Some(bar) = progress {
            bar.set_position(state.iteration as u64);
            bar.set_message(format!(
                "β {beta:.2}  gap {:.4}  imitation {:.4}  episode {:.0} steps  {:.0} steps/s",
                gap / gap_rows.max(1) as f64,
                losses[0],
                metrics.mean_episode_length.unwrap_or(f64::NAN),
                metrics.env_steps_per_s
            ));
        }
        after_iteration(state, &metrics, average.as_ref())?;
        if d.checkpoint_dataset && checkpoint_due(state, config) {
            data.save(&out.join(DATASET_FILE), state.iteration)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dataset_is_a_ring_of_rows() {
        let mut data = Dataset::new(3, [2, 0, 1, 0, 1, 3, 1]);
        for k in 0..5 {
            let v = k as f32;
            data.push([&[v, v], &[], &[v], &[], &[v], &[v; 3], &[1.0]]);
        }
        assert_eq!(data.len, 3);
        // Rows 3 and 4 overwrote rows 0 and 1.
        assert_eq!(data.columns[OBS].data, vec![3.0, 3.0, 4.0, 4.0, 2.0, 2.0]);
        assert_eq!(data.columns[LABEL].data, vec![3.0, 4.0, 2.0]);
    }

    /// A fall pushes the rows of its episode's last steps again, as many times as asked; a
    /// time-out pushes nothing, and an episode's rows are not replayed after the next one's fall.
    #[test]
    fn a_fall_pushes_its_last_rows_again() {
        let widths = [1, 0, 1, 0, 1, 3, 1];
        let mut data = Dataset::new(100, widths);
        let mut replay = FallReplay::new(2, 3, 2);
        let push = |data: &mut Dataset, replay: &mut FallReplay, env: usize, v: f32| {
            let (obs, label, velocity) = ([v], [10.0 * v], [v; 3]);
            let row: [&[f32]; 7] = [&obs, &[], &obs, &[], &label, &velocity, &[1.0]];
            data.push(row);
            replay.record(env, row);
        };
        for v in 1..=5 {
            push(&mut data, &mut replay, 0, v as f32);
            push(&mut data, &mut replay, 1, -v as f32);
        }
        // Environment 1 times out: nothing again, and its rows are forgotten.
        assert_eq!(replay.episode_ended(1, false, &mut data), 0);
        push(&mut data, &mut replay, 1, -6.0);
        assert_eq!(data.len, 11);
        // Environment 0 falls: its last three rows (3, 4, 5) twice, labels with them.
        assert_eq!(replay.episode_ended(0, true, &mut data), 6);
        assert_eq!(data.columns[OBS].data[11..], [3.0, 4.0, 5.0, 3.0, 4.0, 5.0]);
        assert_eq!(data.columns[LABEL].data[11..], [30.0, 40.0, 50.0, 30.0, 40.0, 50.0]);
        // Environment 1 falls: only the row of its new episode.
        assert_eq!(replay.episode_ended(1, true, &mut data), 2);
        assert_eq!(data.columns[OBS].data[17..], [-6.0, -6.0]);
        // Off: nothing is kept or pushed.
        let mut off = FallReplay::new(1, 0, 2);
        off.record(0, [&[1.0], &[], &[1.0], &[], &[1.0], &[1.0; 3], &[1.0]]);
        assert_eq!(off.episode_ended(0, true, &mut data), 0);
    }

    /// The dataset a checkpoint keeps comes back row for row, oldest first, into a ring of the
    /// same or a smaller capacity (the newest rows then); a torn file, another iteration's or
    /// another width's is refused with the reason.
    #[test]
    fn the_checkpointed_dataset_comes_back_row_for_row() {
        let widths = [2, 0, 1, 0, 1, 3, 1];
        let mut data = Dataset::new(4, widths);
        for k in 0..6 {
            let v = k as f32 + 0.25;
            data.push([&[v, -v], &[], &[v], &[], &[2.0 * v], &[v; 3], &[1.0]]);
        }
        let dir = std::env::temp_dir().join(format!("fame-dataset-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(DATASET_FILE);
        data.save(&path, 7).unwrap();
        let same = Dataset::load(&path, Some(7), 4, widths).unwrap();
        assert_eq!((same.len, same.next), (4, 0));
        // Oldest first: rows 2, 3, 4, 5.
        assert_eq!(same.columns[OBS].data, vec![2.25, -2.25, 3.25, -3.25, 4.25, -4.25, 5.25, -5.25]);
        assert_eq!(same.columns[LABEL].data, vec![4.5, 6.5, 8.5, 10.5]);
        // Pushing on overwrites the oldest, as in the ring it was saved from.
        let mut same = same;
        same.push([&[9.0, 9.0], &[], &[9.0], &[], &[9.0], &[9.0; 3], &[1.0]]);
        assert_eq!(same.columns[LABEL].data, vec![9.0, 6.5, 8.5, 10.5]);
        let smaller = Dataset::load(&path, Some(7), 3, widths).unwrap();
        assert_eq!((smaller.len, smaller.next), (3, 0));
        assert_eq!(smaller.columns[LABEL].data, vec![6.5, 8.5, 10.5]);
        let larger = Dataset::load(&path, Some(7), 10, widths).unwrap();
        assert_eq!((larger.len, larger.next), (4, 4));

        let refused = |iteration, widths| Dataset::load(&path, Some(iteration), 4, widths).err().unwrap().to_string();
        assert!(refused(8, widths).contains("saved at iteration 7"), "{}", refused(8, widths));
        assert!(refused(7, [3, 0, 1, 0, 1, 3, 1]).contains("widths"));
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[60] ^= 1;
        std::fs::write(&path, &bytes).unwrap();
        assert!(refused(7, widths).contains("torn"), "{}", refused(7, widths));
        std::fs::write(&path, &bytes[..20]).unwrap();
        assert!(refused(7, widths).contains("not a dataset file"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The two halves' gradient (policy losses on one thread, HIM's on the other) equals the
    /// gradient of the distillation loss computed as one graph through `ActorCritic::actor`, for
    /// every variable, with and without the symmetry term (FAME: the encoder gets gradient).
    #[test]
    fn the_two_halves_give_the_one_graphs_gradient() {
        use crate::policy::onnx_writer::HistoryOrder;
        use crate::policy::{Manifest, Variant};
        use rand::{Rng, SeedableRng};
        let manifest = Manifest::paper(Variant::Fame, "test", HistoryOrder::NewestFirst);
        let nets = ActorCritic::new(&manifest, manifest.step_size() + 3, 0.5, 1).unwrap();
        let latent = manifest.encoder.as_ref().unwrap();
        let (obs_mirror, encoder_mirror) = (
            VectorMirror::paper_step().repeated(manifest.observation.history_length),
            VectorMirror::encoder_input().repeated(latent.latent_history),
        );
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let batch = 10;
        let mut rows = |width: usize| -> Tensor {
            let r: Vec<Vec<f32>> =
                (0..batch).map(|_| (0..width).map(|_| rng.random_range(-1.0f32..1.0)).collect()).collect();
            nets.tensor(&r).unwrap()
        };
        let plain = manifest.step_size() - latent.latent_size;
        let obs = rows(manifest.observation.history_length * plain);
        let encoder = rows(latent.latent_history * crate::train::nets::ENCODER_INPUT);
        let labels = rows(12);
        let velocity = rows(3);
        let next_step = nets.next_step_input(&rows(plain), Some(&rows(21))).unwrap();
        let next_valid = Tensor::ones(batch, candle_core::DType::F32, &nets.device).unwrap();
        let step = StepBatch {
            obs: &obs,
            encoder: Some(&encoder),
            labels: &labels,
            velocity: &velocity,
            next_step: &next_step,
            next_valid: &next_valid,
        };
        for symmetry_coef in [0.0, 0.5] {
            let config = DistillConfig { symmetry_coef, ..Default::default() };
            let distiller =
                Distiller::new(config.clone(), &nets, obs_mirror.clone(), Some(encoder_mirror.clone())).unwrap();
            let (halves, _, _) = distiller.gradients(&nets, &step).unwrap();

            let (means, him, _) = nets.actor(&obs, Some(&encoder)).unwrap();
            let imitation = (&means - &labels).unwrap().sqr().unwrap().mean_all().unwrap();
            let estimator = (him.narrow(1, 0, 3).unwrap() - &velocity).unwrap().sqr().unwrap().mean_all().unwrap();
            let swap = nets.swap_loss(&him, &next_step, &next_valid).unwrap();
            let mut loss =
                (&imitation + (&estimator * config.estimator_coef).unwrap() + (&swap * config.swap_coef).unwrap())
                    .unwrap();
            if symmetry_coef > 0.0 {
                let mirror = |m: &VectorMirror, t: &Tensor| {
                    let r: Vec<Vec<f32>> = t.to_vec2::<f32>().unwrap().iter().map(|x| m.apply(x)).collect();
                    nets.tensor(&r).unwrap()
                };
                let (means_m, _, _) =
                    nets.actor(&mirror(&obs_mirror, &obs), Some(&mirror(&encoder_mirror, &encoder))).unwrap();
                let labels_m = mirror(&VectorMirror::actions(), &labels);
                let symmetry = (means_m - labels_m).unwrap().sqr().unwrap().mean_all().unwrap();
                loss = (loss + (symmetry * symmetry_coef).unwrap()).unwrap();
            }
            let one_graph = loss.backward().unwrap();
            let context = format!("symmetry {symmetry_coef}: ");
            let compared =
                super::super::ppo::assert_same_gradients(&halves, &one_graph, &nets.vars.all_vars(), &context);
            // Encoder, estimator, head, HIM target and prototypes (the critic and log_std get none).
            assert!(compared >= 15, "only {compared} variables carry gradient");
        }
    }
}
