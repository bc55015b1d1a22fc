//! Unified-Lift's segmentation losses for one training view: per mask level, the contrastive
//! loss on the rendered features and the codebook (association, area-aware assignment, sparsity
//! and concentration). Masks are read from disk every step, so no view's mask stays in GPU memory.

use std::path::PathBuf;

use super::adam::AdamJob;
use super::codebook::{assign_codes, Codebook, CodebookKernels, CodebookLossWeights, MaskLayout, LOSS_PARTS};
use super::config::TrainConfig;
use super::contrastive::{ContrastiveLoss, SampleSet, FEATURE_DIM};
use crate::gpu::kernel::{read_buffers, submit_readback, PendingReadback, StageTimer};
use crate::gpu::{GpuContext, GpuError};
use crate::scene::MaskLevel;

/// Loss values of the segmentation terms, summed over levels.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SegmentationLosses {
    pub contrastive: f64,
    pub sparsity: f64,
    pub concentration: f64,
    /// Mean fraction of pixels the noisy-label filter kept.
    pub kept_fraction: f64,
}

/// A codebook's Adam state: its step and moments (codes × 16 each).
#[derive(Clone, Debug, PartialEq)]
pub struct CodebookMoments {
    pub step: u32,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

pub struct Segmentation {
    ctx: GpuContext,
    pub levels: Vec<MaskLevel>,
    pub codebooks: Vec<Codebook>,
    contrastive: ContrastiveLoss,
    kernels: CodebookKernels,
    filter: super::filter::NoisyLabelFilter,
    /// The last step's codebook gradients (level, gradient), for the trainer's guarded Adam step.
    pending_grads: Vec<(usize, wgpu::Buffer)>,
    /// Masks already reported for holding more ids than a codebook has codes (once each).
    overflow_reported: std::collections::HashSet<PathBuf>,
    warnings: Vec<String>,
}

/// A level's work in flight within one step.
struct LevelStep {
    level: usize,
    layout: MaskLayout,
    assoc: super::codebook::Association,
}

/// A step's segmentation work submitted up to the assignment (`Segmentation::associate`).
pub struct Associated {
    steps: Vec<LevelStep>,
    /// The levels' association sums, then the contrastive partial sums.
    readback: PendingReadback,
    timer: StageTimer,
}

/// A step's segmentation loss values, recorded on the GPU and read back with the caller's
/// encoder (the trainer's one readback at the end of the step).
pub struct PendingLosses {
    contrastive: f64,
    codebook: bool,
    codes: usize,
    levels: Vec<PendingLevel>,
}

struct PendingLevel {
    /// Per chunk `LOSS_PARTS` partial sums (cross-entropy, concentration, ...).
    losses: wgpu::Buffer,
    chunks: usize,
    /// `kept[0]`: pixels the noisy-label filter kept.
    kept: wgpu::Buffer,
    pixels: usize,
}

impl PendingLosses {
    /// Buffers to read back, in the order `finish` takes them.
    pub fn sources(&self) -> Vec<(&wgpu::Buffer, u64)> {
        let mut sources: Vec<(&wgpu::Buffer, u64)> = self.levels.iter().map(|l| (&l.losses, (l.chunks * LOSS_PARTS * 4) as u64)).collect();
        sources.extend(self.levels.iter().map(|l| (&l.kept, 4)));
        sources
    }

    /// The loss values from the bytes of `sources`, summed over levels.
    pub fn finish(&self, bytes: &[Vec<u8>]) -> SegmentationLosses {
        let mut out = SegmentationLosses { contrastive: self.contrastive, ..Default::default() };
        if self.levels.is_empty() {
            out.kept_fraction = if self.codebook { 0.0 } else { 1.0 };
            return out;
        }
        let n_levels = self.levels.len();
        let ln_codes = (self.codes as f64).ln();
        for (l, level) in self.levels.iter().enumerate() {
            let parts: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes[l]);
            let kept: Vec<u32> = bytemuck::pod_collect_to_vec(&bytes[n_levels + l]);
            out.kept_fraction += kept[0] as f64 / level.pixels.max(1) as f64 / n_levels as f64;
            let n = kept[0].max(1) as f64;
            out.sparsity += parts.chunks_exact(LOSS_PARTS).map(|p| p[0] as f64).sum::<f64>() / (n * ln_codes);
            out.concentration += parts.chunks_exact(LOSS_PARTS).map(|p| p[1] as f64).sum::<f64>() / n;
        }
        out
    }
}

impl Segmentation {
    pub fn new(ctx: &GpuContext, levels: Vec<MaskLevel>, config: &TrainConfig) -> Segmentation {
        let codebooks = (0..levels.len()).map(|l| Codebook::new(ctx, config.codebook_size, config.seed + l as u64)).collect();
        Segmentation { ctx: ctx.clone(), levels, codebooks, contrastive: ContrastiveLoss::new(ctx), kernels: CodebookKernels::new(ctx), filter: super::filter::NoisyLabelFilter::new(ctx), pending_grads: Vec::new(), overflow_reported: Default::default(), warnings: Vec::new() }
    }

    pub fn channels(&self) -> usize {
        self.levels.len() * FEATURE_DIM
    }

    /// What the steps since the last call found worth telling the user (each once).
    pub fn take_warnings(&mut self) -> Vec<String> {
        std::mem::take(&mut self.warnings)
    }

    /// The first half of one view's segmentation losses: clears `v_extra` and records the
    /// contrastive loss into it, then the noisy-label filter and the association, and submits
    /// them with the readback of the association sums (which the CPU's assignment needs) without
    /// waiting for it. Work queued after this submission (the backward pass) reads a complete
    /// `v_extra` unless codebook gradients reach the features (`assign` adds those).
    #[allow(clippy::too_many_arguments)]
    pub fn associate(
        &mut self,
        features: &wgpu::Buffer,
        v_extra: &wgpu::Buffer,
        masks: &[(MaskLevel, PathBuf)],
        width: u32,
        height: u32,
        config: &TrainConfig,
        rng: &mut impl rand::Rng,
    ) -> Result<Associated, super::TrainError> {
        let ctx = self.ctx.clone();
        let channels = self.channels();
        let mut first = ctx.device.create_command_encoder(&Default::default());
        let mut timer = StageTimer::from_env();
        timer.mark(&ctx, &mut first, "seg start");
        first.clear_buffer(v_extra, 0, None);
        self.pending_grads.clear();
        let mut steps = Vec::with_capacity(self.levels.len());
        let mut contrastive_parts = Vec::new();
        for (l, level) in self.levels.clone().into_iter().enumerate() {
            let path = masks
                .iter()
                .find(|(lv, _)| *lv == level)
                .map(|(_, p)| p.clone())
                .ok_or_else(|| super::TrainError::Input(format!("a training view has no {} mask", level.folder())))?;
            let mask = crate::scene::masks::load_mask(&path, width, height).map_err(|e| super::TrainError::Input(e.to_string()))?;
            let mut samples = SampleSet::draw(&mask, config.contrastive_samples, rng);
            if config.ignore_mask_zero {
                samples = samples.without_id(0);
            }
            timer.mark(&ctx, &mut first, "mask load");
            let contrastive = if config.contrastive {
                self.contrastive.record(&mut first, features, v_extra, channels, l * FEATURE_DIM, &samples, config.contrastive_weight, config.norm_weight)
            } else {
                None
            };
            contrastive_parts.extend(contrastive);
            if !config.codebook {
                continue;
            }
            timer.mark(&ctx, &mut first, "contrastive");
            let layout = MaskLayout::sampled(&mask, config.codebook_pixels, config.ignore_mask_zero.then_some(0), rng);
            if layout.pixels.is_empty() {
                continue;
            }
            let masks = layout.areas.len();
            if masks > config.codebook_size && self.overflow_reported.insert(path.clone()) {
                self.warnings.push(format!(
                    "{}: {masks} masks, more than the {} codes of a codebook: the {} with the highest ids all map to code 0 (train with a larger --codebook-size)",
                    path.display(),
                    config.codebook_size,
                    masks - config.codebook_size
                ));
            }
            // The association keeps a 16-d sum per (pixel chunk, code).
            let sums_bytes = (layout.num_chunks() * config.codebook_size * FEATURE_DIM * 4) as u64;
            if sums_bytes > ctx.max_binding_bytes() {
                return Err(super::TrainError::Input(format!(
                    "{}: codebooks of {} codes over this view's {} pixel chunks need {} MiB for the association's sums, more than this GPU's {} MiB storage binding; train with a smaller --codebook-size or fewer --codebook-pixels",
                    path.display(),
                    config.codebook_size,
                    layout.num_chunks(),
                    sums_bytes >> 20,
                    ctx.max_binding_bytes() >> 20
                )));
            }
            let assoc = self.kernels.prepare(&layout, config.codebook_size);
            // The filter first: the association pass sums the kept pixels' gradient part.
            if config.noisy_label_filter {
                self.filter.record(&mut first, features, channels, l * FEATURE_DIM, &layout, &assoc, config.noisy_label_tau);
            }
            timer.mark(&ctx, &mut first, "filter");
            self.kernels.record_association(&mut first, features, channels, l * FEATURE_DIM, &assoc, &self.codebooks[l]);
            timer.mark(&ctx, &mut first, "association");
            steps.push(LevelStep { level: l, layout, assoc });
        }
        // One readback for every level: association sums (the assignment needs them) and the
        // contrastive partial sums (for the log).
        let codes = config.codebook_size;
        let mut sources: Vec<(&wgpu::Buffer, u64)> =
            steps.iter().map(|s| (&s.assoc.chunk_sums, (s.layout.num_chunks() * codes * 4) as u64)).collect();
        sources.extend(contrastive_parts.iter().map(|c| (&c.buffer, (c.len * 4) as u64)));
        let readback = submit_readback(&ctx, first, &sources);
        Ok(Associated { steps, readback, timer })
    }

    /// The second half: waits for the association sums, solves each level's assignment on the
    /// CPU and records the codebook losses and gradients into `encoder` (ahead of the Adam step
    /// that reads the gradients). Their values come back with the caller's readback of that
    /// encoder (`PendingLosses::sources`, then `finish`).
    pub fn assign(&mut self, associated: Associated, encoder: &mut wgpu::CommandEncoder, features: &wgpu::Buffer, v_extra: &wgpu::Buffer, config: &TrainConfig) -> Result<PendingLosses, super::TrainError> {
        let ctx = self.ctx.clone();
        let channels = self.channels();
        let Associated { steps, readback, mut timer } = associated;
        let codes = config.codebook_size;
        let sums = readback.wait(&ctx)?;
        let contrastive: f64 = sums[steps.len()..]
            .iter()
            .flat_map(|b| bytemuck::pod_collect_to_vec::<u8, f32>(b))
            .map(|v| v as f64)
            .sum();
        // No level reached the codebook (not trained, or no usable pixels): nothing more to do.
        let mut pending = PendingLosses { contrastive, codebook: config.codebook, codes, levels: Vec::new() };
        if steps.is_empty() {
            return Ok(pending);
        }

        let weights = CodebookLossWeights {
            sparsity: config.sparsity_weight,
            concentration: if config.use_concentration { config.concentration_weight } else { 0.0 },
            l1_concentration: config.l1_concentration,
            skip_agreeing: config.skip_agreeing_sparsity,
        };
        for (i, s) in steps.into_iter().enumerate() {
            let association = s.layout.mask_association(&bytemuck::pod_collect_to_vec::<u8, f32>(&sums[i]), codes);
            let labels = assign_codes(&association, &s.layout.areas, codes, config.area_aware);
            self.codebooks[s.level].record_usage(&labels, &s.layout.areas);
            let offset = s.level * FEATURE_DIM;
            let feature_grad = config.codebook_grad_to_features.then_some(v_extra);
            let (grad, losses) = self.kernels.record_losses(encoder, features, channels, offset, &s.assoc, &labels, &weights, &self.codebooks[s.level], feature_grad);
            self.pending_grads.push((s.level, grad));
            pending.levels.push(PendingLevel { losses, chunks: s.layout.num_chunks(), kept: s.assoc.kept, pixels: s.layout.pixels.len() });
            timer.mark(&ctx, encoder, "assign+losses");
        }
        timer.report();
        Ok(pending)
    }

    /// Adam jobs for the codebooks' gradients of the last `step` (advances their step counts).
    pub fn adam_jobs(&mut self, lr: f32) -> Vec<AdamJob<'_>> {
        let mut jobs = Vec::new();
        // Each level appears at most once among the pending gradients.
        for (level, _) in &self.pending_grads {
            self.codebooks[*level].step += 1;
        }
        for (level, grad) in &self.pending_grads {
            let book = &self.codebooks[*level];
            jobs.push(AdamJob { values: &book.values, grads: grad, m: &book.m, v: &book.v, count: (book.codes * FEATURE_DIM) as u32, lr, step: book.step, rows: None });
        }
        jobs
    }

    /// Takes back the step counts of a step the guard skipped.
    pub fn unstep(&mut self) {
        for (level, _) in &self.pending_grads {
            let book = &mut self.codebooks[*level];
            book.step = book.step.saturating_sub(1);
        }
    }

    /// Codebook id per item of a feature array (`count` vectors of `channels` floats), level by
    /// level: `argmax_k F · c_k` over the codes with usage ≥ `min_usage`, with no clustering.
    pub fn ids(&self, features: &wgpu::Buffer, count: usize, channels: usize, min_usage: f32) -> Result<Vec<Vec<u32>>, GpuError> {
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        let argmax: Vec<wgpu::Buffer> = (0..self.levels.len())
            .map(|l| {
                let excluded = crate::segment::codebook::exclusions(&self.codebooks[l].usage_f32(), min_usage);
                self.kernels.record_argmax(&mut encoder, features, count, channels, l * FEATURE_DIM, &self.codebooks[l], Some(&excluded)).1
            })
            .collect();
        let sources: Vec<(&wgpu::Buffer, u64)> = argmax.iter().map(|b| (b, (count * 4) as u64)).collect();
        let bytes = read_buffers(&self.ctx, encoder, &sources)?;
        Ok(bytes.iter().map(|b| bytemuck::pod_collect_to_vec(b)).collect())
    }

    /// The codebooks' values, level by level (`codes × 16` each).
    pub fn codebook_values(&self) -> Result<Vec<Vec<f32>>, GpuError> {
        self.codebooks.iter().map(|b| crate::gpu::kernel::read_f32(&self.ctx, &b.values, b.codes * FEATURE_DIM)).collect()
    }

    /// Each level's Adam state for its codebook (moments and step), for a checkpoint.
    pub fn codebook_moments(&self) -> Result<Vec<CodebookMoments>, GpuError> {
        let read = |b: &wgpu::Buffer, n: usize| crate::gpu::kernel::read_f32(&self.ctx, b, n);
        self.codebooks.iter().map(|b| Ok(CodebookMoments { step: b.step, m: read(&b.m, b.codes * FEATURE_DIM)?, v: read(&b.v, b.codes * FEATURE_DIM)? })).collect()
    }

    /// Puts back [`Self::codebook_moments`] (levels whose size differs keep theirs).
    pub fn set_codebook_moments(&mut self, moments: &[CodebookMoments]) {
        for (book, saved) in self.codebooks.iter_mut().zip(moments) {
            if saved.m.len() == book.codes * FEATURE_DIM && saved.v.len() == saved.m.len() {
                self.ctx.queue.write_buffer(&book.m, 0, bytemuck::cast_slice(&saved.m));
                self.ctx.queue.write_buffer(&book.v, 0, bytemuck::cast_slice(&saved.v));
                book.step = saved.step;
            }
        }
    }

    pub fn set_codebooks(&mut self, values: &[Vec<f32>]) {
        self.codebooks = values.iter().map(|v| Codebook::from_values(&self.ctx, v)).collect();
    }

    /// Each level's codebook for inference: codes with usage below `min_usage` left out.
    pub fn inference_codebooks(&self, min_usage: f32) -> Result<Vec<crate::segment::InferenceCodebook>, GpuError> {
        let values = self.codebook_values()?;
        Ok(values
            .into_iter()
            .zip(&self.codebooks)
            .map(|(v, b)| crate::segment::InferenceCodebook::with_usage(v, Some(&b.usage_f32()), min_usage))
            .collect())
    }

    /// Each level's code usage (see `Codebook::usage`).
    pub fn usage(&self) -> Vec<Vec<f64>> {
        self.codebooks.iter().map(|b| b.usage.clone()).collect()
    }

    /// Restores usage saved with the codebooks (resumed runs).
    pub fn set_usage(&mut self, usage: &[Vec<f64>]) {
        for (book, u) in self.codebooks.iter_mut().zip(usage) {
            if u.len() == book.codes {
                book.usage = u.clone();
            }
        }
    }
}
