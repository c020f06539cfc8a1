//! The training loop (SPEC §5–§6): data from the loader and the VL mixture, the policy's losses, gradient
//! accumulation and the all-reduce to the global batch, AdamW with clipping and the schedule, optional EMA,
//! non-finite steps skipped and counted, atomic checkpoints, `metrics.jsonl` and loss plots.
//!
//! A run folder holds `recipe.toml` (the resolved recipe), `norm_stats.json`, `metrics.jsonl`, `loss.png`
//! and `checkpoints/step_<N>/`. Each checkpoint is a complete policy folder (what `eval` and `serve` load)
//! plus `optimizer.safetensors`, `trainer_state.json` and the `manifest.json` that seals it, so `--resume`
//! continues exactly where it stopped, from the newest checkpoint that verifies: on CPU an interrupted and
//! resumed run ends with the same bytes as an uninterrupted one.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use bridgevla_actions::{NormMode, NormStatsFile, Normalizer};
use bridgevla_data::loader::{Loader, LoaderConfig, Sample};
use bridgevla_data::stats::pooled_stats;
use bridgevla_model::layers::autocast;
use bridgevla_model::policy::{BridgePolicy, PolicyBundle, preset_config};
use candle_core::{Device, Tensor, Var};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{CheckpointDir, MANIFEST, Search, Verified, pause_point, verify};
use crate::distributed::{Collective, WorldConfig};
use crate::error::{Result, TrainError};
use crate::metrics::MetricsLog;
use crate::objective::{DrawSettings, LossParts, VlItem, action_loss, vl_loss};
use crate::optim::{AdamW, AdamWOptions, Ema, Grads, Shard};
use crate::plots::{plot_series, series_from_metrics};
use crate::recipe::{Split, TrainRecipe};
use crate::schedule::WarmupCosine;
use crate::vl_mixture::VlMixture;

const STATE_FILE: &str = "trainer_state.json";
const OPTIMIZER_FILE: &str = "optimizer.safetensors";
const PARAMS_FILE: &str = "params.safetensors";
const LOSS_KEYS: [&str; 4] = ["loss/wrist3d", "loss/eef6d", "loss/gripper", "loss/vl"];

/// What a checkpoint records besides the tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainerState {
    /// Optimizer steps completed (skipped ones included).
    step: u64,
    /// Updates the optimizer applied (its bias correction counts these).
    optimizer_steps: u64,
    nonfinite: u64,
    name: String,
    seed: u64,
}

/// The checkpoint a path names: a checkpoint folder itself (which must verify against its manifest), or the
/// newest checkpoint of a run folder that verifies; newer ones that do not are passed over with a warning
/// on stderr.
pub fn resolve_checkpoint(path: &Path) -> Result<PathBuf> {
    let (dir, notes) = resolve_checkpoint_noting(path)?;
    for n in notes {
        eprintln!("warning: {n}");
    }
    Ok(dir)
}

/// As [`resolve_checkpoint`], returning the warnings instead of printing them.
pub fn resolve_checkpoint_noting(path: &Path) -> Result<(PathBuf, Vec<String>)> {
    if path.join("policy.json").exists() {
        let notes = match verify(path)? {
            Verified::Manifest { .. } => Vec::new(),
            Verified::Unverified => vec![unverified_note(path)],
        };
        return Ok((path.to_path_buf(), notes));
    }
    let ckpts = CheckpointDir::new(path.join("checkpoints"), 1);
    match newest_good(&ckpts)? {
        (Some(p), notes) => Ok((p, notes)),
        (None, _) => Err(TrainError::Checkpoint {
            path: path.to_path_buf(),
            message: "neither a checkpoint folder (policy.json) nor a run folder with checkpoints/step_*"
                .into(),
        }),
    }
}

fn unverified_note(dir: &Path) -> String {
    format!(
        "{}: no {MANIFEST} (written by an older bridgevla, or by hand), so its files are not verified",
        dir.display()
    )
}

/// The newest checkpoint of `ckpts` that verifies, with a note for each newer one passed over (and for an
/// unverified pick). An error when there are checkpoints and none verifies: starting afresh would silently
/// throw the run away.
fn newest_good(ckpts: &CheckpointDir) -> Result<(Option<PathBuf>, Vec<String>)> {
    let Search { found, rejected } = ckpts
        .latest_verified()
        .map_err(|e| TrainError::io(ckpts.root(), e))?;
    let mut notes: Vec<String> = rejected
        .iter()
        .map(|r| format!("skipping checkpoint {}: {}", r.path.display(), r.error))
        .collect();
    match found {
        Some((step, dir, verified)) => {
            if verified == Verified::Unverified {
                notes.push(unverified_note(&dir));
            }
            if !rejected.is_empty() {
                notes.push(format!(
                    "using checkpoint {} (step {step}), the newest that verifies",
                    dir.display()
                ));
            }
            Ok((Some(dir), notes))
        }
        None if rejected.is_empty() => Ok((None, notes)),
        None => Err(TrainError::Checkpoint {
            path: ckpts.root().to_path_buf(),
            message: format!(
                "none of its {} checkpoints verifies ({}); move them away to start afresh",
                rejected.len(),
                notes.join("; ")
            ),
        }),
    }
}

/// Seconds spent in each part of a step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StepTimes {
    pub data: f64,
    pub forward: f64,
    pub backward: f64,
    pub optimizer: f64,
}

impl StepTimes {
    fn add(&mut self, o: &StepTimes) {
        self.data += o.data;
        self.forward += o.forward;
        self.backward += o.backward;
        self.optimizer += o.optimizer;
    }

    pub fn total(&self) -> f64 {
        self.data + self.forward + self.backward + self.optimizer
    }
}

/// What one optimizer step did.
#[derive(Debug, Clone, Copy)]
pub struct StepOutcome {
    pub step: u64,
    /// `Σ w·loss / B_global` over the whole global batch.
    pub loss: f64,
    pub parts: LossParts,
    pub grad_norm: f64,
    pub lr: f64,
    /// False when the step was skipped for a non-finite loss or gradient.
    pub applied: bool,
    pub times: StepTimes,
}

/// The inputs of one optimizer step on this rank: one (action samples, VL samples) pair per micro-batch.
#[derive(Debug, Clone)]
pub struct StepInputs {
    pub micro: Vec<(Vec<Sample>, Vec<VlItem>)>,
}

/// Forward and backward of one micro-batch: gradients of `Σ w·loss · scale` and the loss parts.
#[allow(clippy::too_many_arguments)]
pub fn micro_step(
    policy: &BridgePolicy,
    params: &[(String, Var)],
    samples: &[Sample],
    vl: &[VlItem],
    step: u64,
    settings: &DrawSettings,
    vl_weight: f64,
    scale: f64,
) -> Result<(Grads, LossParts, f64, StepTimes)> {
    let t0 = Instant::now();
    let (a, mut parts) = action_loss(policy, samples, step, settings, scale)?;
    let (v, vparts) = vl_loss(policy, vl, vl_weight, scale)?;
    parts.add(&vparts);
    let loss = (a + v)?;
    let value = loss.to_scalar::<f32>()? as f64;
    let t1 = Instant::now();
    let store = loss.backward()?;
    let grads = Grads::from_store(&store, params);
    let times = StepTimes {
        forward: (t1 - t0).as_secs_f64(),
        backward: t1.elapsed().as_secs_f64(),
        ..StepTimes::default()
    };
    Ok((grads, parts, value, times))
}

/// A training run.
pub struct Trainer {
    pub recipe: TrainRecipe,
    pub bundle: PolicyBundle,
    opt: AdamW,
    ema: Option<Ema>,
    schedule: WarmupCosine,
    split: Split,
    settings: DrawSettings,
    collective: Collective,
    step: u64,
    nonfinite: u64,
    norm_stats: String,
    ckpts: CheckpointDir,
    loader: Option<Loader>,
    vl: Option<VlMixture>,
    resume_notes: Vec<String>,
}

fn load_tensors(path: &Path, device: &Device) -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, device).map_err(|e| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The trainable variables of a policy, sorted by name (so that every process and every resume reduces
/// and clips over them in the same order). Under LoRA the LLM's frozen weights are left out: they get no
/// gradient and no optimizer moments ([`PolicyBundle::is_trainable`]).
pub fn params_of(bundle: &PolicyBundle) -> Result<Vec<(String, Var)>> {
    let vars = bundle
        .varmap
        .data()
        .lock()
        .map_err(|_| TrainError::Config("the policy's variable map is poisoned".into()))?;
    let mut params: Vec<(String, Var)> = vars
        .iter()
        .filter(|(n, _)| bundle.is_trainable(n))
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    params.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(params)
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))
}

impl Trainer {
    /// Sets up a run: resumes from the newest checkpoint of the run folder when `resume` is set and one
    /// exists; otherwise starts from the recipe's `init` (and refuses a run folder that has checkpoints).
    pub fn new(recipe: TrainRecipe, world: &WorldConfig, resume: bool) -> Result<Self> {
        let device = bridgevla_model::device_for(world.local_rank)?;
        let split = recipe.split(world.world_size)?;
        let ckpts = CheckpointDir::new(recipe.out.join("checkpoints"), recipe.checkpoint.keep_last);
        let latest = ckpts.latest().map_err(|e| TrainError::io(ckpts.root(), e))?;
        if latest.is_some() && !resume {
            return Err(TrainError::Config(format!(
                "{} already has checkpoints: pass --resume to continue it, or choose another `out`",
                recipe.out.display()
            )));
        }
        let (resume_from, resume_notes) = if resume {
            newest_good(&ckpts)?
        } else {
            (None, Vec::new())
        };

        let (bundle, norm_stats, state) =
            match &resume_from {
                Some(dir) => {
                    let bundle = PolicyBundle::load(dir, &device)?;
                    let stats = read_text(&dir.join("norm_stats.json"))?;
                    let state: TrainerState = serde_json::from_str(&read_text(&dir.join(STATE_FILE))?)
                        .map_err(|e| TrainError::Checkpoint {
                            path: dir.join(STATE_FILE),
                            message: e.to_string(),
                        })?;
                    (bundle, stats, Some(state))
                }
                None => {
                    let (bundle, init_stats) = Self::initial_policy(&recipe, &device)?;
                    let stats = match (&recipe.norm_stats, init_stats) {
                        (Some(p), _) => read_text(p)?,
                        (None, Some(s)) => s,
                        (None, None) => Self::compute_stats(&recipe, bundle.policy.cfg.horizon)?,
                    };
                    (bundle, stats, None)
                }
            };
        let parsed = NormStatsFile::from_json(&norm_stats)?;
        let (parsed, norm_stats) = match recipe.normalization {
            Some(n) => {
                let p = parsed.with_normalization(n)?;
                let text = p.to_json();
                (p, text)
            }
            None => (parsed, norm_stats),
        };
        Self::check_policy(&recipe, &bundle)?;
        if let Some(k) = parsed.per_step_horizon()
            && k < bundle.policy.cfg.horizon
        {
            let source = match (&resume_from, &recipe.norm_stats) {
                (None, Some(p)) => p.display().to_string(),
                _ => "the checkpoint's norm_stats.json".into(),
            };
            return Err(TrainError::Config(format!(
                "{source} holds per-step statistics of {k} steps but the policy's horizon is {}: \
                 recompute them (`bridgevla stats`) for the recipe's horizon",
                bundle.policy.cfg.horizon
            )));
        }

        let params = params_of(&bundle)?;
        let mut opt = AdamW::with_options(
            params,
            recipe.optim.adamw(),
            Self::optimizer_options(&recipe, world)?,
        )?;
        let mut ema = match recipe.optim.ema {
            Some(decay) => Some(Ema::new(opt.params(), decay)?),
            None => None,
        };
        let (step, nonfinite) = match (&resume_from, state) {
            (Some(dir), Some(state)) => {
                let raw = dir.join(PARAMS_FILE);
                if raw.exists() {
                    // With EMA, model.safetensors holds the EMA weights; training resumes from the raw ones.
                    let t = load_tensors(&raw, &device)?;
                    if let Some(ema) = ema.as_mut() {
                        ema.load(
                            opt.params()
                                .iter()
                                .map(|(_, v)| v.as_tensor().copy())
                                .collect::<candle_core::Result<_>>()?,
                        );
                    }
                    for (name, var) in opt.params() {
                        let v = t.get(name).ok_or_else(|| TrainError::Checkpoint {
                            path: raw.clone(),
                            message: format!("missing {name}"),
                        })?;
                        var.set(v)?;
                    }
                }
                let moments = load_tensors(&dir.join(OPTIMIZER_FILE), &device)?;
                opt.load_state(&moments, state.optimizer_steps)
                    .map_err(|e| TrainError::Checkpoint {
                        path: dir.join(OPTIMIZER_FILE),
                        message: e.to_string(),
                    })?;
                (state.step, state.nonfinite)
            }
            _ => (0, 0),
        };

        let mut collective = Collective::connect(world, world.timeout)?;
        Self::agree_on_step(&mut collective, step)?;
        #[cfg(feature = "nccl")]
        if device.is_cuda() {
            collective.use_nccl(&device)?;
        }
        std::fs::create_dir_all(&recipe.out).map_err(|e| TrainError::io(&recipe.out, e))?;
        if collective.rank() == 0 {
            let p = recipe.out.join("recipe.toml");
            let text = recipe.with_absolute_paths().to_toml();
            std::fs::write(&p, text).map_err(|e| TrainError::io(&p, e))?;
            let p = recipe.out.join("norm_stats.json");
            std::fs::write(&p, &norm_stats).map_err(|e| TrainError::io(&p, e))?;
        }
        let schedule = WarmupCosine {
            peak_lr: recipe.optim.lr,
            warmup_steps: recipe.optim.warmup_steps,
            decay_steps: recipe.optim.decay_steps.unwrap_or(recipe.steps),
            end_lr: recipe.optim.end_lr,
        };
        let settings = DrawSettings {
            seed: recipe.seed,
            kv_repeat: recipe.kv_repeat,
            supervise: recipe.supervise,
            binding: recipe.binding,
        };
        Ok(Trainer {
            recipe,
            bundle,
            opt,
            ema,
            schedule,
            split,
            settings,
            collective,
            step,
            nonfinite,
            norm_stats,
            ckpts,
            loader: None,
            vl: None,
            resume_notes,
        })
    }

    /// ZeRO-1 when the recipe asks for it and there is more than one rank: this rank's share of the state.
    fn optimizer_options(recipe: &TrainRecipe, world: &WorldConfig) -> Result<AdamWOptions> {
        if !recipe.optim.shard_state {
            return Ok(AdamWOptions::default());
        }
        // The weight exchange runs over the TCP collective, through rank 0: fine on CPUs, a bottleneck
        // beside NCCL's device-to-device reductions, so it is refused there rather than made slow.
        #[cfg(feature = "nccl")]
        if world.world_size > 1 && bridgevla_model::device_for(world.local_rank)?.is_cuda() {
            return Err(TrainError::Config(
                "optim.shard_state is not supported with NCCL yet (its weight all-gather would go through \
                 rank 0 over TCP); train without it on GPUs"
                    .into(),
            ));
        }
        Ok(AdamWOptions {
            shard: Shard {
                rank: world.rank,
                world_size: world.world_size,
            },
            ..AdamWOptions::default()
        })
    }

    /// Every rank must resume from the same step (they read the same `checkpoints/` folder); rank 0's
    /// step goes to the others, which stop if theirs differs rather than train out of step.
    fn agree_on_step(collective: &mut Collective, step: u64) -> Result<()> {
        if collective.world_size() == 1 {
            return Ok(());
        }
        let mut bytes = step.to_le_bytes().to_vec();
        collective.broadcast_bytes(&mut bytes)?;
        let root = <[u8; 8]>::try_from(bytes.as_slice())
            .map(u64::from_le_bytes)
            .map_err(|_| TrainError::Config(format!("rank 0 sent a step of {} bytes", bytes.len())))?;
        if root != step {
            return Err(TrainError::Config(format!(
                "rank {} starts at step {step} but rank 0 at step {root}: every rank must see the same \
                 checkpoints folder",
                collective.rank()
            )));
        }
        Ok(())
    }

    /// What resuming had to say: checkpoints passed over because they did not verify (naming the folder and
    /// the file), and the one used instead. Empty for a fresh run or a clean resume.
    pub fn resume_notes(&self) -> &[String] {
        &self.resume_notes
    }

    /// The policy a fresh run starts from, and the norm stats its init checkpoint carries.
    fn initial_policy(recipe: &TrainRecipe, device: &Device) -> Result<(PolicyBundle, Option<String>)> {
        let lora = recipe.lora_config()?;
        if let Some(from) = &recipe.init.checkpoint {
            let dir = resolve_checkpoint(from)?;
            // A plain checkpoint gets fresh adapters; a LoRA one must have the recipe's.
            let bundle = PolicyBundle::load_lora(&dir, lora, recipe.seed, device)?;
            let stats = dir.join("norm_stats.json");
            let stats = if stats.exists() {
                Some(read_text(&stats)?)
            } else {
                None
            };
            return Ok((bundle, stats));
        }
        let mut cfg = preset_config(&recipe.preset)?;
        cfg.state_input = recipe.state_input.unwrap_or(false);
        // The rate and horizon of the data it learns (ALOHA's 50 Hz wants longer chunks than 15 Hz).
        cfg.horizon = recipe.horizon.unwrap_or(cfg.horizon);
        let mut bundle = PolicyBundle::init_lora(cfg, recipe.init.vlm.as_deref(), lora, recipe.seed, device)?;
        if let Some(size) = recipe.image_size {
            let v = &bundle.policy.vlm.config().vision;
            let unit = v.patch_size * v.spatial_merge_size;
            if size == 0 || !size.is_multiple_of(unit) {
                return Err(TrainError::Config(format!(
                    "image_size {size} must be a positive multiple of the vision tower's patch × merge ({unit})"
                )));
            }
            bundle.policy.cfg.image_size = size;
        }
        let cfg = &mut bundle.policy.cfg;
        cfg.action_hz = recipe.action_hz;
        if let Some(a) = recipe.suffix_attention {
            cfg.suffix_attention = a;
            bundle.policy.suffix.attention = a;
        }
        Ok((bundle, None))
    }

    /// The recipe must agree with the policy it trains (a chain cannot change rate or horizon midway, a
    /// resumed run its adapters).
    fn check_policy(recipe: &TrainRecipe, bundle: &PolicyBundle) -> Result<()> {
        let lora = recipe.lora_config()?;
        if lora != bundle.lora {
            return Err(TrainError::Config(format!(
                "the recipe's [lora] is {lora:?} but the policy's adapters are {:?}",
                bundle.lora
            )));
        }
        let cfg = &bundle.policy.cfg;
        let mismatch = |what: &str, recipe_v: String, policy_v: String| {
            TrainError::Config(format!(
                "the recipe's {what} is {recipe_v} but the policy's is {policy_v}"
            ))
        };
        if cfg.preset != recipe.preset {
            return Err(mismatch("preset", recipe.preset.clone(), cfg.preset.clone()));
        }
        if let Some(s) = recipe.state_input
            && s != cfg.state_input
        {
            return Err(mismatch(
                "state_input",
                s.to_string(),
                cfg.state_input.to_string(),
            ));
        }
        if (cfg.action_hz - recipe.action_hz).abs() > 1e-9 {
            return Err(mismatch(
                "action_hz",
                recipe.action_hz.to_string(),
                cfg.action_hz.to_string(),
            ));
        }
        if let Some(k) = recipe.horizon
            && k != cfg.horizon
        {
            return Err(mismatch("horizon", k.to_string(), cfg.horizon.to_string()));
        }
        if let Some(s) = recipe.image_size
            && s != cfg.image_size
        {
            return Err(mismatch("image_size", s.to_string(), cfg.image_size.to_string()));
        }
        Ok(())
    }

    fn compute_stats(recipe: &TrainRecipe, horizon: usize) -> Result<String> {
        let entries: Vec<_> = recipe.data.iter().collect();
        let report = pooled_stats(&entries, recipe.action_hz, horizon, &ProgressBar::hidden())?;
        Ok(report.stats.to_json())
    }

    pub fn step(&self) -> u64 {
        self.step
    }

    pub fn nonfinite(&self) -> u64 {
        self.nonfinite
    }

    pub fn split(&self) -> Split {
        self.split
    }

    pub fn params(&self) -> &[(String, Var)] {
        self.opt.params()
    }

    /// The optimizer (with ZeRO-1, this rank's share of its state).
    pub fn optimizer(&self) -> &AdamW {
        &self.opt
    }

    fn start_data(&mut self) -> Result<()> {
        if self.loader.is_some() {
            return Ok(());
        }
        let cfg = &self.bundle.policy.cfg;
        let mut lc = LoaderConfig::new(cfg.image_size, cfg.horizon, self.split.micro);
        lc.action_hz = cfg.action_hz;
        lc.seed = self.recipe.seed;
        lc.rank = self.collective.rank();
        lc.world_size = self.collective.world_size();
        lc.workers = self.recipe.workers;
        lc.stage_components = self.recipe.supervise;
        lc.human_actions = self.recipe.human_actions;
        lc.shuffle_targets = self.recipe.shuffle_targets;
        lc.augment = self.recipe.augment;
        let norm = Normalizer::new(NormStatsFile::from_json(&self.norm_stats)?, NormMode::Quantile);
        // Loader batch `s·accum + m` is micro-batch m of optimizer step s: the global ids of a step are the
        // same contiguous range for any split into ranks and micro-batches.
        let start = self.step * self.split.accum as u64;
        self.loader = Some(Loader::new(&self.recipe.data, lc, Some(norm), start)?);
        if self.recipe.vl_batch_size > 0 {
            self.vl = Some(VlMixture::open(
                &self.recipe.vl,
                self.recipe.seed,
                cfg.image_size,
            )?);
        }
        Ok(())
    }

    /// The inputs of the next optimizer step on this rank.
    pub fn next_inputs(&mut self) -> Result<StepInputs> {
        self.start_data()?;
        let (accum, vl_micro) = (self.split.accum as u64, self.split.vl_micro as u64);
        let (rank, world) = (self.collective.rank() as u64, self.collective.world_size() as u64);
        let mut micro = Vec::with_capacity(self.split.accum);
        for m in 0..accum {
            let batch = match self.loader.as_mut() {
                Some(l) => l.next_batch()?,
                None => return Err(TrainError::Config("the loader did not start".into())),
            };
            let base = (self.step * accum + m) * vl_micro * world + rank * vl_micro;
            let vl = match &self.vl {
                Some(mix) => (0..vl_micro).map(|j| mix.item(base + j)).collect::<Result<_>>()?,
                None => Vec::new(),
            };
            micro.push((batch.samples, vl));
        }
        Ok(StepInputs { micro })
    }

    /// Episodes the loader has left out (unreadable), for the user.
    pub fn skipped_episodes(&self) -> Vec<bridgevla_data::loader::SkippedEpisode> {
        self.loader.as_ref().map(Loader::skipped).unwrap_or_default()
    }

    /// Vision-language records the mixture has left out (unreadable images, no question or answer).
    pub fn skipped_vl_records(&self) -> Vec<crate::vl_mixture::SkippedVlRecord> {
        self.vl.as_ref().map(VlMixture::skipped).unwrap_or_default()
    }

    /// The gradient of the global batch's loss (accumulated over this rank's micro-batches and summed
    /// over ranks), with the loss parts and `Σ w·loss / B_global`.
    pub fn gradients(&mut self, inputs: &StepInputs) -> Result<(Grads, LossParts, f64, StepTimes)> {
        let _autocast = autocast(self.recipe.precision.compute_dtype());
        let b_global = (self.recipe.batch_size + self.recipe.vl_batch_size) as f64;
        let params: Vec<(String, Var)> = self.opt.params().to_vec();
        let mut grads: Option<Grads> = None;
        let mut parts = LossParts::default();
        let mut loss = 0.0;
        let mut times = StepTimes::default();
        for (samples, vl) in &inputs.micro {
            let (g, p, l, t) = micro_step(
                &self.bundle.policy,
                &params,
                samples,
                vl,
                self.step,
                &self.settings,
                self.recipe.vl_weight,
                1.0 / b_global,
            )?;
            match grads.as_mut() {
                Some(acc) => acc.accumulate(&g)?,
                None => grads = Some(g),
            }
            parts.add(&p);
            loss += l;
            times.add(&t);
        }
        let mut grads = grads.unwrap_or_else(|| Grads(vec![None; params.len()]));
        if self.collective.world_size() > 1 {
            let t0 = Instant::now();
            (grads, parts, loss) = self.all_reduce(&params, grads, parts, loss)?;
            times.backward += t0.elapsed().as_secs_f64();
        }
        Ok((grads, parts, loss, times))
    }

    /// One optimizer step on `inputs` (this rank's share of the global batch). A non-finite loss or
    /// gradient skips the update and counts; past `max_nonfinite` such steps the run stops.
    pub fn train_step(&mut self, inputs: &StepInputs) -> Result<StepOutcome> {
        let (grads, parts, loss, mut times) = self.gradients(inputs)?;
        let t0 = Instant::now();
        let lr = self.schedule.lr(self.step);
        let (grad_norm, applied) = if loss.is_finite() {
            let r = self.opt.step_clipped(&grads, lr, self.recipe.optim.clip)?;
            (r.grad_norm, r.applied)
        } else {
            (f64::NAN, false)
        };
        // Every rank saw the same reduced loss and gradients, so all of them applied the step or none did.
        if applied && self.opt.shard().world_size > 1 {
            self.share_updated_weights()?;
        }
        if applied {
            if let Some(ema) = self.ema.as_mut() {
                ema.update(self.opt.params())?;
            }
        } else {
            self.nonfinite += 1;
        }
        times.optimizer = t0.elapsed().as_secs_f64();
        let outcome = StepOutcome {
            step: self.step,
            loss,
            parts,
            grad_norm,
            lr,
            applied,
            times,
        };
        self.step += 1;
        if self.nonfinite > self.recipe.max_nonfinite {
            return Err(TrainError::NonFinite {
                step: outcome.step,
                count: self.nonfinite,
                max: self.recipe.max_nonfinite,
            });
        }
        Ok(outcome)
    }

    /// Sums gradients (with which parameters got one anywhere), losses and loss parts over the ranks, as
    /// one flat f32 buffer on the parameters' device: `[present flags | gradients | loss parts, loss]`.
    fn all_reduce(
        &mut self,
        params: &[(String, Var)],
        grads: Grads,
        parts: LossParts,
        loss: f64,
    ) -> Result<(Grads, LossParts, f64)> {
        let device = params
            .first()
            .map(|(_, v)| v.device().clone())
            .unwrap_or(Device::Cpu);
        let present: Vec<f32> = grads.0.iter().map(|g| g.is_some() as u8 as f32).collect();
        let mut tail: Vec<f32> = parts.to_vec().iter().map(|v| *v as f32).collect();
        tail.push(loss as f32);
        let mut pieces = Vec::with_capacity(params.len() + 2);
        pieces.push(Tensor::from_vec(present, params.len(), &device)?);
        for ((_, var), g) in params.iter().zip(&grads.0) {
            pieces.push(match g {
                Some(g) => g.flatten_all()?,
                None => Tensor::zeros(var.elem_count(), candle_core::DType::F32, &device)?,
            });
        }
        let tail_len = tail.len();
        pieces.push(Tensor::from_vec(tail, tail_len, &device)?);
        let flat = self.collective.all_reduce_tensor(&Tensor::cat(&pieces, 0)?)?;

        let present = flat.narrow(0, 0, params.len())?.to_vec1::<f32>()?;
        let mut offset = params.len();
        let mut out = Vec::with_capacity(params.len());
        for ((_, var), got) in params.iter().zip(&present) {
            let n = var.elem_count();
            let g = flat.narrow(0, offset, n)?.reshape(var.dims())?;
            offset += n;
            out.push((*got > 0.0).then_some(g));
        }
        let rest: Vec<f64> = flat
            .narrow(0, offset, tail_len)?
            .to_vec1::<f32>()?
            .iter()
            .map(|v| *v as f64)
            .collect();
        let parts = LossParts::from_slice(&rest);
        let loss = rest.last().copied().unwrap_or(f64::NAN);
        Ok((Grads(out), parts, loss))
    }

    /// ZeRO-1: each rank updated only the weights it owns; after this every rank holds all of them, bit for
    /// bit. One all-gather per rank's share (the others contribute nothing to it), so the buffers in flight
    /// are the size of a share, not of the whole model.
    fn share_updated_weights(&mut self) -> Result<()> {
        let params = self.opt.params();
        let (rank, world) = (self.collective.rank(), self.collective.world_size());
        for (r, range) in self.opt.shard_ranges().into_iter().enumerate() {
            let mut lens = vec![0; world];
            lens[r] = params[range.clone()].iter().map(|(_, v)| v.elem_count()).sum();
            let mut mine = Vec::new();
            if r == rank {
                for (_, var) in &params[range.clone()] {
                    mine.extend(var.as_tensor().flatten_all()?.to_vec1::<f32>()?);
                }
            }
            let share = self.collective.all_gather(&mine, &lens)?;
            if r == rank {
                continue;
            }
            let mut offset = 0;
            for (_, var) in &params[range] {
                let n = var.elem_count();
                let t = Tensor::from_slice(&share[offset..offset + n], var.dims(), var.device())?;
                var.set(&t)?;
                offset += n;
            }
        }
        Ok(())
    }

    /// The optimizer state of every parameter for rank 0's checkpoint: its own, or with ZeRO-1 every rank's
    /// share gathered to rank 0 (so that the file is the one an unsharded run writes, and resumes at any
    /// world size). None on the other ranks, after they sent their share.
    fn full_optimizer_state(&mut self) -> Result<Option<HashMap<String, Tensor>>> {
        if self.opt.shard().world_size == 1 {
            return Ok((self.collective.rank() == 0)
                .then(|| self.opt.state_tensors())
                .transpose()?);
        }
        let mine = self.opt.flat_state()?;
        match self.collective.gather(&mine, &self.opt.flat_state_lens())? {
            Some(all) => Ok(Some(self.opt.state_from_flat(&all)?)),
            None => Ok(None),
        }
    }

    /// Writes a checkpoint of the current step (rank 0 writes; other ranks return None, with ZeRO-1 once
    /// they sent rank 0 their share of the optimizer state).
    pub fn save_checkpoint(&mut self) -> Result<Option<PathBuf>> {
        let Some(opt_state) = self.full_optimizer_state()? else {
            return Ok(None);
        };
        let state = TrainerState {
            step: self.step,
            optimizer_steps: self.opt.steps(),
            nonfinite: self.nonfinite,
            name: self.recipe.name.clone(),
            seed: self.recipe.seed,
        };
        let other = |e: &dyn std::fmt::Display| std::io::Error::other(e.to_string());
        let path = self
            .ckpts
            .save(self.step, |dir| {
                self.bundle
                    .save(dir, Some(&self.norm_stats))
                    .map_err(|e| other(&e))?;
                pause_point(self.step, "files");
                let named = |ts: Vec<Tensor>| -> HashMap<String, Tensor> {
                    self.opt.params().iter().map(|(n, _)| n.clone()).zip(ts).collect()
                };
                if let Some(ema) = &self.ema {
                    // Deployed weights are the EMA; the raw ones are kept for resuming.
                    let raw = named(
                        self.opt
                            .params()
                            .iter()
                            .map(|(_, v)| v.as_tensor().clone())
                            .collect(),
                    );
                    candle_core::safetensors::save(&raw, dir.join(PARAMS_FILE)).map_err(|e| other(&e))?;
                    candle_core::safetensors::save(
                        &named(ema.tensors().to_vec()),
                        dir.join("model.safetensors"),
                    )
                    .map_err(|e| other(&e))?;
                }
                candle_core::safetensors::save(&opt_state, dir.join(OPTIMIZER_FILE))
                    .map_err(|e| other(&e))?;
                let text = serde_json::to_string_pretty(&state).map_err(|e| other(&e))?;
                std::fs::write(dir.join(STATE_FILE), text)
            })
            .map_err(|e| TrainError::io(self.ckpts.root(), e))?;
        Ok(Some(path))
    }

    /// Runs to the recipe's last step: logging every `log_every` steps (interval means), a checkpoint
    /// every `checkpoint.every` steps and at the end, the loss plot with each checkpoint.
    pub fn run(&mut self, progress: &ProgressBar) -> Result<RunSummary> {
        let rank0 = self.collective.rank() == 0;
        let metrics_path = self.recipe.out.join("metrics.jsonl");
        let resumed_at = (self.step > 0).then_some(self.step);
        let mut log = if rank0 {
            Some(MetricsLog::open(&metrics_path, resumed_at).map_err(|e| TrainError::io(&metrics_path, e))?)
        } else {
            None
        };
        progress.set_length(self.recipe.steps);
        progress.set_position(self.step);
        let samples_per_step = (self.recipe.batch_size + self.recipe.vl_batch_size) as f64;
        let mut interval = Interval::default();
        let started = Instant::now();
        let first = self.step;
        while self.step < self.recipe.steps {
            let t0 = Instant::now();
            let inputs = self.next_inputs()?;
            let data = t0.elapsed().as_secs_f64();
            let mut out = self.train_step(&inputs)?;
            out.times.data = data;
            interval.push(&out);
            progress.set_position(self.step);
            let done = self.step == self.recipe.steps;
            if self.step.is_multiple_of(self.recipe.log_every.max(1)) || done {
                let values = interval.values(samples_per_step, self.nonfinite);
                progress.set_message(interval.message(samples_per_step));
                if let Some(log) = log.as_mut() {
                    log.write(self.step, &values)
                        .map_err(|e| TrainError::io(&metrics_path, e))?;
                }
                interval = Interval::default();
            }
            if self.step.is_multiple_of(self.recipe.checkpoint.every.max(1)) || done {
                self.save_checkpoint()?;
                if rank0 {
                    self.plot()?;
                }
            }
        }
        progress.finish();
        let steps = self.step - first;
        Ok(RunSummary {
            steps,
            seconds: started.elapsed().as_secs_f64(),
            nonfinite: self.nonfinite,
            checkpoint: resolve_checkpoint(&self.recipe.out).ok(),
        })
    }

    /// `loss.png`: the per-component losses of `metrics.jsonl` (the paper's training-loss figure).
    pub fn plot(&self) -> Result<()> {
        let metrics = self.recipe.out.join("metrics.jsonl");
        let lines = MetricsLog::read(&metrics).map_err(|e| TrainError::io(&metrics, e))?;
        let series = series_from_metrics(&lines, &LOSS_KEYS);
        if series.is_empty() {
            return Ok(());
        }
        let png = self.recipe.out.join("loss.png");
        plot_series(&series, &self.recipe.name, "loss", &png).map_err(|e| TrainError::Checkpoint {
            path: png.clone(),
            message: e.to_string(),
        })
    }
}

/// What a finished run reports.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Steps this invocation ran (fewer than the recipe's when it resumed).
    pub steps: u64,
    pub seconds: f64,
    pub nonfinite: u64,
    pub checkpoint: Option<PathBuf>,
}

/// Running sums between two log lines.
#[derive(Default)]
struct Interval {
    steps: f64,
    loss: f64,
    grad_norm: f64,
    lr: f64,
    parts: LossParts,
    times: StepTimes,
}

impl Interval {
    fn push(&mut self, o: &StepOutcome) {
        self.steps += 1.0;
        self.loss += o.loss;
        self.grad_norm += o.grad_norm;
        self.lr = o.lr;
        self.parts.add(&o.parts);
        self.times.add(&o.times);
    }

    fn values(&self, samples_per_step: f64, nonfinite: u64) -> Vec<(&'static str, f64)> {
        let n = self.steps.max(1.0);
        let ms = |s: f64| 1000.0 * s / n;
        let mut v = vec![
            ("loss", self.loss / n),
            ("lr", self.lr),
            ("grad_norm", self.grad_norm / n),
            (
                "samples_per_s",
                samples_per_step * n / self.times.total().max(1e-9),
            ),
            ("time/data_ms", ms(self.times.data)),
            ("time/forward_ms", ms(self.times.forward)),
            ("time/backward_ms", ms(self.times.backward)),
            ("time/optimizer_ms", ms(self.times.optimizer)),
            ("nonfinite", nonfinite as f64),
        ];
        for c in bridgevla_actions::Component::ALL {
            if let Some(l) = self.parts.component(c) {
                v.push((LOSS_KEYS[c.index()], l));
            }
        }
        if self.parts.vl.1 > 0.0 {
            v.push(("loss/vl", self.parts.vl.0 / self.parts.vl.1));
        }
        v
    }

    fn message(&self, samples_per_step: f64) -> String {
        let mut s = format!("loss {:.4}", self.loss / self.steps.max(1.0));
        for c in bridgevla_actions::Component::ALL {
            if let Some(l) = self.parts.component(c) {
                s.push_str(&format!(" {c} {l:.4}"));
            }
        }
        if self.parts.vl.1 > 0.0 {
            s.push_str(&format!(" vl {:.3}", self.parts.vl.0 / self.parts.vl.1));
        }
        let rate = samples_per_step * self.steps / self.times.total().max(1e-9);
        s.push_str(&format!(" · {rate:.1} samples/s"));
        s
    }
}
