//! One training run on the GPU: view sampling, forward, loss, backward, Adam, densification.
//! Owns every GPU buffer of the run; talks to nobody (callers poll `step` and read stats).

use std::sync::Arc;

use rand::seq::SliceRandom;

use super::adam::{Adam, AdamState};
use super::config::TrainConfig;
use super::densify::{densify_and_prune, reset_opacity, DensifyReport, DensifyStats};
use super::loss::{LossValues, PhotometricLoss};
use super::rng::TrainRng;
use super::segment::{Associated, CodebookMoments, PendingLosses, Segmentation, SegmentationLosses};
use crate::gpu::kernel::{read_buffers, storage_buffer, StageTimer};
use crate::gpu::{GpuContext, GpuError};
use crate::model::GaussianCloud;
use crate::render::gaussians_gpu::download_groups;
use crate::render::{FlatParams, GpuGaussians, GpuGradients, ParamGroup, Rasterizer, RenderSettings};
use crate::scene::{Camera, MaskLevel, RgbImage};

/// A training or test view with its photo in memory.
#[derive(Clone, Debug)]
pub struct ImageView {
    pub stem: String,
    pub camera: Camera,
    /// Shared: the trainer, the viewer's photo panel and a reopened run hold the same pixels.
    pub image: Arc<RgbImage>,
    /// Instance mask files per level (read from disk when the view is trained).
    pub masks: Vec<(crate::scene::MaskLevel, std::path::PathBuf)>,
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error("{skipped} iterations in a row up to {step} had a non-finite loss or gradient (last loss {value}, view {view}); each was skipped, so the model holds no NaN — try a lower learning rate")]
    NonFinite { step: u32, view: String, value: f64, skipped: u32 },
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("{0}")]
    Input(String),
}

/// What one iteration measured.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepStats {
    pub step: u32,
    pub loss: LossValues,
    pub num_gaussians: usize,
    pub num_intersections: u32,
    pub densified: Option<DensifyReport>,
    pub segmentation: Option<SegmentationLosses>,
    /// The step's loss or gradients were not finite, so the guard skipped its update.
    pub skipped: bool,
    /// Problems with the inputs that training works around (see `Segmentation::take_warnings`).
    pub warnings: Vec<String>,
}

/// Consecutive skipped (non-finite) iterations after which training stops with an error.
pub const MAX_SKIPPED_IN_A_ROW: u32 = 20;

/// Image quality over a set of views.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewMetrics {
    pub psnr: f64,
    pub ssim: f64,
    pub l1: f64,
    pub views: usize,
}

/// `extent = 1.1 × max camera distance from the cameras' mean` (3DGS's scene radius).
pub fn camera_extent(cameras: &[Camera]) -> f32 {
    if cameras.is_empty() {
        return 1.0;
    }
    let centers: Vec<glam::Vec3> = cameras.iter().map(|c| c.center()).collect();
    let mean = centers.iter().copied().sum::<glam::Vec3>() / centers.len() as f32;
    let max = centers.iter().map(|c| c.distance(mean)).fold(0.0f32, f32::max);
    (1.1 * max).max(1e-3)
}

pub struct Trainer {
    ctx: GpuContext,
    pub config: TrainConfig,
    pub extent: f32,
    views: Vec<ImageView>,
    order: Vec<usize>,
    rng: TrainRng,
    rasterizer: Rasterizer,
    loss: PhotometricLoss,
    adam: Adam,
    model: GpuGaussians,
    adam_state: AdamState,
    grads: GpuGradients,
    target: wgpu::Buffer,
    zero_extra_grad: wgpu::Buffer,
    segmentation: Option<Segmentation>,
    step: u32,
    skipped_in_a_row: u32,
    /// Iterations the non-finite guard skipped so far.
    pub skipped_total: u32,
    /// The loss and PSNR curves so far (a resumed run's from its `history.json`).
    pub history: super::history::TrainingHistory,
}

impl Trainer {
    pub fn new(ctx: &GpuContext, cloud: &GaussianCloud, views: Vec<ImageView>, config: TrainConfig) -> Result<Trainer, TrainError> {
        config.validate().map_err(TrainError::Config)?;
        if views.is_empty() {
            return Err(TrainError::Input("no training views".into()));
        }
        if cloud.is_empty() {
            return Err(TrainError::Input("the initial model has no Gaussians".into()));
        }
        let mut flat = FlatParams::from_cloud(cloud);
        if flat.extra_channels != config.extra_channels {
            return Err(TrainError::Config(format!(
                "the model has {} extra channels but the configuration asks for {}",
                flat.extra_channels, config.extra_channels
            )));
        }
        flat.count = cloud.len();
        let extent = camera_extent(&views.iter().map(|v| v.camera.clone()).collect::<Vec<_>>());
        let model = GpuGaussians::upload_flat(ctx, &flat)?;
        let adam = Adam::new(ctx, config.adam_beta1, config.adam_beta2, config.adam_eps);
        let adam_state = adam.new_state(model.count, model.extra_channels);
        let grads = GpuGradients::new(ctx, model.count, model.extra_channels);
        let rasterizer = Rasterizer::new(ctx, config.extra_channels);
        let rng = TrainRng::seed_from_u64(config.seed ^ 0x5eed);
        Ok(Trainer {
            ctx: ctx.clone(),
            extent,
            views,
            order: Vec::new(),
            rng,
            rasterizer,
            loss: PhotometricLoss::new(ctx),
            adam,
            model,
            adam_state,
            grads,
            target: storage_buffer(ctx, "target image", 16),
            zero_extra_grad: storage_buffer(ctx, "zero extra gradient", 16),
            segmentation: None,
            step: 0,
            skipped_in_a_row: 0,
            skipped_total: 0,
            history: Default::default(),
            config,
        })
    }

    /// Trains instance features (16 channels per level, the model's extra channels) and one
    /// codebook per level from the views' masks.
    pub fn with_segmentation(mut self, levels: Vec<MaskLevel>) -> Result<Trainer, TrainError> {
        if levels.is_empty() {
            return Ok(self);
        }
        let channels = levels.len() * super::contrastive::FEATURE_DIM;
        if self.config.extra_channels != channels {
            return Err(TrainError::Config(format!(
                "{} mask levels need {channels} extra channels, the model has {}",
                levels.len(),
                self.config.extra_channels
            )));
        }
        if let Some(v) = self.views.iter().find(|v| levels.iter().any(|l| !v.masks.iter().any(|(m, _)| m == l))) {
            return Err(TrainError::Input(format!("view {} lacks a mask for one of the levels {levels:?}", v.stem)));
        }
        self.segmentation = Some(Segmentation::new(&self.ctx, levels, &self.config));
        Ok(self)
    }

    pub fn segmentation(&self) -> Option<&Segmentation> {
        self.segmentation.as_ref()
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    pub fn segmentation_mut(&mut self) -> Option<&mut Segmentation> {
        self.segmentation.as_mut()
    }

    pub fn step_count(&self) -> u32 {
        self.step
    }

    pub fn num_gaussians(&self) -> usize {
        self.model.count
    }

    pub fn model(&self) -> &GpuGaussians {
        &self.model
    }

    pub fn is_done(&self) -> bool {
        self.step >= self.config.iterations
    }

    fn settings(&self) -> RenderSettings {
        RenderSettings {
            background: self.config.background,
            sh_degree: self.config.active_sh_degree(self.step),
            feature_geometry: self.config.feature_geometry,
            blend_extra: true,
            reuse_sorted_frame: 0,
        }
    }

    fn learning_rates(&self) -> [f32; 7] {
        let c = &self.config;
        let mut lrs = [0.0; 7];
        lrs[ParamGroup::Means as usize] = c.position_lr(self.step, self.extent);
        lrs[ParamGroup::LogScales as usize] = c.scale_lr;
        lrs[ParamGroup::Quats as usize] = c.rotation_lr;
        lrs[ParamGroup::Opacity as usize] = c.opacity_lr;
        lrs[ParamGroup::ShDc as usize] = c.sh_dc_lr;
        lrs[ParamGroup::ShRest as usize] = c.sh_rest_lr;
        lrs[ParamGroup::Extra as usize] = c.feature_lr;
        lrs
    }

    fn upload_target(&mut self, image: &RgbImage) {
        let bytes = (image.data.len() * 4) as u64;
        if self.target.size() < bytes {
            self.target = storage_buffer(&self.ctx, "target image", bytes);
        }
        self.ctx.queue.write_buffer(&self.target, 0, bytemuck::cast_slice(&image.data));
    }

    /// The extra-channel gradient image: zeros without segmentation, else the segmentation
    /// losses' gradient (cleared and filled every step).
    fn ensure_zero_extra_grad(&mut self, pixels: u64) {
        let bytes = pixels * self.config.extra_channels as u64 * 4;
        if self.zero_extra_grad.size() < bytes.max(16) {
            self.zero_extra_grad = storage_buffer(&self.ctx, "zero extra gradient", bytes);
        }
    }

    fn next_view(&mut self) -> usize {
        if self.order.is_empty() {
            self.order = (0..self.views.len()).collect();
            self.order.shuffle(&mut self.rng);
        }
        self.order.pop().unwrap_or(0)
    }

    /// One iteration. Returns what it measured; a non-finite loss is an error.
    pub fn step(&mut self) -> Result<StepStats, TrainError> {
        self.step_with_breaks(&mut || {})
    }

    /// The segmentation's second half (`Segmentation::assign`) for the work `associate`
    /// submitted, recorded into `encoder`; `None` without segmentation.
    fn assign_segmentation(&mut self, associated: Option<Associated>, encoder: &mut wgpu::CommandEncoder, features: &wgpu::Buffer) -> Result<Option<PendingLosses>, TrainError> {
        match (self.segmentation.as_mut(), associated) {
            (Some(seg), Some(a)) => Ok(Some(seg.assign(a, encoder, features, &self.zero_extra_grad, &self.config)?)),
            _ => Ok(None),
        }
    }

    /// `step`, calling `between_phases` where the GPU queue holds no more than one phase of the
    /// step (after the forward pass; after the backward pass is queued, and before that after the
    /// segmentation's readback where the backward pass has to wait for it).
    /// A viewer sharing the queue can block there to get its frames in without waiting for the
    /// whole step.
    pub fn step_with_breaks(&mut self, between_phases: &mut dyn FnMut()) -> Result<StepStats, TrainError> {
        let vi = self.next_view();
        let view = self.views[vi].clone();
        let cam = &view.camera;
        self.upload_target(&view.image);
        let pixels = cam.width as u64 * cam.height as u64;
        self.ensure_zero_extra_grad(pixels);
        let settings = self.settings();
        let frame = self.rasterizer.forward(&self.model, cam, &settings)?;
        let out = self.rasterizer.outputs();
        between_phases();
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        let mut associated = match self.segmentation.as_mut() {
            Some(seg) => Some(seg.associate(&out.extra, &self.zero_extra_grad, &view.masks, cam.width, cam.height, &self.config, &mut self.rng)?),
            None => None,
        };
        let mut timer = StageTimer::from_env();
        // The backward pass needs nothing of the assignment unless codebook gradients reach the
        // features, so it is queued before the CPU solves it and the GPU never waits for the
        // CPU there. (Profiled steps keep the stages in order, so each stage's time is its own.)
        let assign_first = self.config.codebook_grad_to_features || timer.enabled();
        let mut segmentation = None;
        if assign_first {
            segmentation = self.assign_segmentation(associated.take(), &mut encoder, &out.extra)?;
            if segmentation.is_some() {
                between_phases();
            }
        }
        timer.mark(&self.ctx, &mut encoder, "forward+seg losses");
        self.loss.record(&mut encoder, &out.rgb, &self.target, cam.width, cam.height, self.config.ssim_weight);
        timer.mark(&self.ctx, &mut encoder, "loss");
        self.rasterizer.backward(&mut encoder, &self.model, &self.grads, &self.loss.grad, &self.zero_extra_grad);
        timer.mark(&self.ctx, &mut encoder, "backward");
        // Submitted here, so a break before Adam leaves only the backward pass on the queue.
        let backward = std::mem::replace(&mut encoder, self.ctx.device.create_command_encoder(&Default::default()));
        self.ctx.queue.submit([backward.finish()]);
        if !assign_first {
            segmentation = self.assign_segmentation(associated.take(), &mut encoder, &out.extra)?;
        }
        between_phases();
        let lrs = self.learning_rates();
        let mut jobs = self.adam.model_jobs(&self.model, &self.grads.params, &mut self.adam_state, &lrs, settings.sh_degree);
        if let Some(seg) = self.segmentation.as_mut() {
            jobs.extend(seg.adam_jobs(self.config.codebook_lr));
        }
        self.adam.record_guarded(&mut encoder, &jobs);
        drop(jobs);
        timer.mark(&self.ctx, &mut encoder, "adam");
        timer.report();
        let partials_len = self.loss.partials_len();
        let mut sources = vec![(&self.loss.partials, (partials_len * 4) as u64), (self.adam.guard(), 4)];
        let segmentation_at = sources.len();
        sources.extend(segmentation.iter().flat_map(|s| s.sources()));
        let bytes = read_buffers(&self.ctx, encoder, &sources)?;
        let segmentation = segmentation.map(|s| s.finish(&bytes[segmentation_at..]));
        let loss = LossValues::from_partials(&bytemuck::pod_collect_to_vec::<u8, f32>(&bytes[0]), cam.width * cam.height, self.config.ssim_weight);
        let guard_tripped = bytemuck::pod_collect_to_vec::<u8, u32>(&bytes[1])[0] != 0;
        self.step += 1;
        // The guard skipped the whole update: nothing non-finite reached a parameter.
        let skipped = guard_tripped || !loss.loss.is_finite();
        if guard_tripped {
            self.adam_state.step = self.adam_state.step.saturating_sub(1);
            if let Some(seg) = self.segmentation.as_mut() {
                seg.unstep();
            }
        }
        if skipped {
            self.skipped_in_a_row += 1;
            self.skipped_total += 1;
            if self.skipped_in_a_row >= MAX_SKIPPED_IN_A_ROW {
                return Err(TrainError::NonFinite { step: self.step, view: view.stem.clone(), value: loss.loss, skipped: self.skipped_in_a_row });
            }
        } else {
            self.skipped_in_a_row = 0;
        }
        if !skipped {
            self.history.record_step(self.step, loss.loss, loss.psnr());
        }
        let densified = if skipped { None } else { self.maybe_densify()? };
        let warnings = self.segmentation.as_mut().map(Segmentation::take_warnings).unwrap_or_default();
        Ok(StepStats { step: self.step, loss, num_gaussians: self.model.count, num_intersections: frame.num_intersections, densified, segmentation, skipped, warnings })
    }

    /// Whether 3DGS's schedule densifies and whether it resets opacity after step `it`, in a
    /// run of any length (the last step of a run does neither: `maybe_densify`).
    fn schedule_at(&self, it: u32) -> (bool, bool) {
        let c = &self.config;
        if it >= c.densify_until {
            return (false, false);
        }
        (it > c.densify_from && it.is_multiple_of(c.densify_interval), it.is_multiple_of(c.opacity_reset_interval))
    }

    /// 3DGS's schedule, with `step` counted from 1 after the iteration that just ran.
    fn maybe_densify(&mut self) -> Result<Option<DensifyReport>, TrainError> {
        let c = &self.config;
        let it = self.step;
        // Nothing after the last iteration: a reset there would hand back a transparent model
        // (a longer resumed run does it first: `Checkpoint::resume`).
        if it >= c.iterations {
            return Ok(None);
        }
        let (densify, reset) = self.schedule_at(it);
        if !densify && !reset {
            return Ok(None);
        }
        let n = self.model.count;
        let ch = self.model.extra_channels;
        let mut params = self.model.download_flat(&self.ctx)?;
        let mut m = download_groups(&self.ctx, &self.adam_state.m, n, ch)?;
        let mut v = download_groups(&self.ctx, &self.adam_state.v, n, ch)?;
        let mut report = None;
        if densify {
            let f = |b: &wgpu::Buffer| crate::gpu::kernel::read_f32(&self.ctx, b, n);
            let stats = DensifyStats { grad_accum: f(&self.grads.grad_accum)?, grad_count: f(&self.grads.grad_count)?, max_radius: f(&self.grads.max_radius)? };
            let prune_big = it > c.opacity_reset_interval;
            let (p2, [m2, v2], r) = densify_and_prune(&params, [&m, &v], &stats, c, self.extent, prune_big, &mut self.rng);
            params = p2;
            m = m2;
            v = v2;
            report = Some(r);
        }
        if reset {
            reset_opacity(&mut params, [&mut m, &mut v], c.opacity_reset_value);
        }
        self.replace_model(&params, &m, &v)?;
        Ok(report)
    }

    fn replace_model(&mut self, params: &FlatParams, m: &FlatParams, v: &FlatParams) -> Result<(), TrainError> {
        if params.count == 0 {
            return Err(TrainError::Input(format!("densification pruned every Gaussian at iteration {}", self.step)));
        }
        self.model = GpuGaussians::upload_flat(&self.ctx, params)?;
        self.adam_state.m = GpuGaussians::upload_groups(&self.ctx, m, "adam m");
        self.adam_state.v = GpuGaussians::upload_groups(&self.ctx, v, "adam v");
        self.grads = GpuGradients::new(&self.ctx, params.count, params.extra_channels);
        Ok(())
    }

    /// Goes on training from `params` (an edited model: Gaussians deleted, pasted or moved) at
    /// the same step. Adam's moments start again from zero, as for a fresh model.
    pub fn replace_params(&mut self, params: &FlatParams) -> Result<(), TrainError> {
        if params.extra_channels != self.model.extra_channels {
            return Err(TrainError::Input(format!(
                "the edited model has {} extra channels, the run {}",
                params.extra_channels, self.model.extra_channels
            )));
        }
        if params.count == 0 {
            return Err(TrainError::Input("the edited model has no Gaussians: nothing to train".into()));
        }
        if let Some((i, _)) = params.groups.iter().enumerate().find(|(_, g)| g.iter().any(|v| !v.is_finite())) {
            return Err(TrainError::Input(format!("the edited model has a non-finite value in parameter group {i}")));
        }
        let zeros = FlatParams::zeros(params.count, params.extra_channels);
        self.replace_model(params, &zeros, &zeros)
    }

    /// The current model (SH stored at the configured degree).
    pub fn cloud(&self) -> Result<GaussianCloud, GpuError> {
        self.model.download(&self.ctx, self.config.sh_degree)
    }

    /// PSNR / SSIM / L1 of renders against `views`' photos.
    pub fn evaluate(&mut self, views: &[ImageView]) -> Result<ViewMetrics, GpuError> {
        let mut total = ViewMetrics::default();
        let settings = self.settings();
        for view in views {
            self.upload_target(&view.image);
            self.rasterizer.forward(&self.model, &view.camera, &settings)?;
            let out = self.rasterizer.outputs();
            let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
            let (w, h) = (view.camera.width, view.camera.height);
            self.loss.record(&mut encoder, &out.rgb, &self.target, w, h, self.config.ssim_weight);
            let len = self.loss.partials_len();
            let bytes = read_buffers(&self.ctx, encoder, &[(&self.loss.partials, (len * 4) as u64)])?;
            let l = LossValues::from_partials(&bytemuck::pod_collect_to_vec::<u8, f32>(&bytes[0]), w * h, self.config.ssim_weight);
            total.psnr += l.psnr();
            total.ssim += l.ssim;
            total.l1 += l.l1;
            total.views += 1;
        }
        if total.views > 0 {
            let n = total.views as f64;
            total.psnr /= n;
            total.ssim /= n;
            total.l1 /= n;
        }
        Ok(total)
    }

    /// Everything needed to resume as if the run had not stopped: parameters, Adam moments, the
    /// step, and `ResumeState` (random state, views left in the round, densification statistics,
    /// whether this step's schedule is still due).
    pub fn checkpoint(&self) -> Result<Checkpoint, GpuError> {
        let n = self.model.count;
        let c = self.model.extra_channels;
        let f = |b: &wgpu::Buffer| crate::gpu::kernel::read_f32(&self.ctx, b, n);
        let (densify, reset) = self.schedule_at(self.step);
        Ok(Checkpoint {
            step: self.step,
            adam_step: self.adam_state.step,
            params: self.model.download_flat(&self.ctx)?,
            m: download_groups(&self.ctx, &self.adam_state.m, n, c)?,
            v: download_groups(&self.ctx, &self.adam_state.v, n, c)?,
            resume: Some(ResumeState {
                rng: self.rng.state(),
                order: self.order.iter().map(|&i| i as u32).collect(),
                skipped_total: self.skipped_total,
                // The step ended the run, so maybe_densify let its schedule go.
                schedule_pending: self.step >= self.config.iterations && (densify || reset),
                densify: DensifyStats { grad_accum: f(&self.grads.grad_accum)?, grad_count: f(&self.grads.grad_count)?, max_radius: f(&self.grads.max_radius)? },
                codebooks: match &self.segmentation {
                    Some(seg) => seg.codebook_moments()?,
                    None => Vec::new(),
                },
            }),
        })
    }

    /// Goes on from `ckpt`. With a version 3 checkpoint the run continues as if it had not
    /// stopped (the same views, samples and densification, up to the order of float atomics);
    /// a schedule step the checkpoint's run ended on is done now when this run goes further.
    pub fn restore(&mut self, ckpt: &Checkpoint) -> Result<(), TrainError> {
        if ckpt.params.extra_channels != self.config.extra_channels {
            return Err(TrainError::Config("the checkpoint has a different number of extra channels".into()));
        }
        self.replace_model(&ckpt.params, &ckpt.m, &ckpt.v)?;
        self.step = ckpt.step;
        self.adam_state.step = ckpt.adam_step;
        let Some(state) = &ckpt.resume else { return Ok(()) };
        self.rng = TrainRng::from_state(state.rng);
        self.order = state.order.iter().map(|&i| i as usize).filter(|&i| i < self.views.len()).collect();
        self.skipped_total = state.skipped_total;
        let stats = &state.densify;
        for (buffer, values) in [(&self.grads.grad_accum, &stats.grad_accum), (&self.grads.grad_count, &stats.grad_count), (&self.grads.max_radius, &stats.max_radius)] {
            if values.len() == ckpt.params.count {
                self.ctx.queue.write_buffer(buffer, 0, bytemuck::cast_slice(values));
            }
        }
        if let Some(seg) = &mut self.segmentation {
            seg.set_codebook_moments(&state.codebooks);
        }
        if state.schedule_pending {
            self.maybe_densify()?;
        }
        Ok(())
    }
}

/// A resumable snapshot of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub step: u32,
    pub adam_step: u32,
    pub params: FlatParams,
    pub m: FlatParams,
    pub v: FlatParams,
    /// What else the next steps depend on; `None` in files before version 3 (a resume from one
    /// restarts the view order, the random draws and the densification statistics).
    pub resume: Option<ResumeState>,
}

/// The run's state besides its parameters (checkpoint version 3).
#[derive(Clone, Debug, PartialEq)]
pub struct ResumeState {
    pub rng: u64,
    /// Views still to come in this round of the shuffled order.
    pub order: Vec<u32>,
    pub skipped_total: u32,
    /// The checkpoint's step was its run's last and its schedule (densify, opacity reset) was
    /// skipped for that: a longer resumed run does it first.
    pub schedule_pending: bool,
    /// Gathered since the last densification, one value per Gaussian each.
    pub densify: DensifyStats,
    /// Each level's codebook Adam state (the values themselves are in the run's codebook.json).
    pub codebooks: Vec<CodebookMoments>,
}

/// A checkpoint file's iteration and size (`Checkpoint::read_header`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CheckpointHeader {
    pub step: u32,
    pub count: usize,
    pub extra_channels: usize,
}

/// Checkpoint files: the magic, four header words (step, Adam step, Gaussians, extra
/// channels); from version 3 the resume header (random state, skipped steps, views left, flags)
/// and the views left; the three parameter sets; from version 3 the densification statistics;
/// from version 2 a CRC-32 of everything before it, so a damaged file is refused before it
/// replaces a run.
const CHECKPOINT_MAGIC: &[u8; 8] = b"ULCKPT03";
/// Version 2: no resume state (still read).
const CHECKPOINT_MAGIC_V2: &[u8; 8] = b"ULCKPT02";
/// Version 1: no resume state and no checksum (still read).
const CHECKPOINT_MAGIC_V1: &[u8; 8] = b"ULCKPT01";
const CHECKSUM_BYTES: usize = 4;
/// Magic and the four words.
const BASE_HEADER_BYTES: usize = 24;
/// Version 3's resume header: random state (8), skipped steps, views left, flags, bytes of the
/// codebook section (4 each).
const RESUME_HEADER_BYTES: usize = 24;
const FLAG_SCHEDULE_PENDING: u32 = 1;

/// What a checkpoint's first bytes say.
struct Layout {
    step: u32,
    adam_step: u32,
    count: usize,
    extra_channels: usize,
    version: u8,
    /// Version 3: random state, skipped steps, views left, flags, bytes of the codebook
    /// section (per level: codes, Adam step, then m and v, codes × 16 floats each).
    resume: Option<(u64, u32, usize, u32, usize)>,
}

impl Layout {
    fn header_bytes(&self) -> usize {
        BASE_HEADER_BYTES + if self.version >= 3 { RESUME_HEADER_BYTES } else { 0 }
    }

    /// The whole file's length.
    fn file_len(&self) -> usize {
        let per: usize = ParamGroup::ALL.iter().map(|g| g.width(self.extra_channels)).sum();
        let order = self.resume.map_or(0, |r| 4 * r.2 + r.4);
        let stats = if self.version >= 3 { 3 * self.count * 4 } else { 0 };
        self.header_bytes() + order + 3 * self.count * per * 4 + stats + if self.version >= 2 { CHECKSUM_BYTES } else { 0 }
    }
}

impl Checkpoint {
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        let word = |out: &mut Vec<u8>, v: u32| out.extend_from_slice(&v.to_le_bytes());
        let zeros = DensifyStats { grad_accum: vec![0.0; self.params.count], grad_count: vec![0.0; self.params.count], max_radius: vec![0.0; self.params.count] };
        let empty = ResumeState { rng: 0, order: Vec::new(), skipped_total: 0, schedule_pending: false, densify: zeros, codebooks: Vec::new() };
        let resume = self.resume.as_ref().unwrap_or(&empty);
        out.extend_from_slice(CHECKPOINT_MAGIC);
        for v in [self.step, self.adam_step, self.params.count as u32, self.params.extra_channels as u32] {
            word(&mut out, v);
        }
        out.extend_from_slice(&resume.rng.to_le_bytes());
        word(&mut out, resume.skipped_total);
        word(&mut out, resume.order.len() as u32);
        word(&mut out, if resume.schedule_pending { FLAG_SCHEDULE_PENDING } else { 0 });
        let books: Vec<&CodebookMoments> = resume.codebooks.iter().filter(|b| b.v.len() == b.m.len() && b.m.len().is_multiple_of(16)).collect();
        word(&mut out, books.iter().map(|b| 8 + 8 * b.m.len()).sum::<usize>() as u32);
        out.extend_from_slice(bytemuck::cast_slice(&resume.order));
        for flat in [&self.params, &self.m, &self.v] {
            for g in &flat.groups {
                out.extend_from_slice(bytemuck::cast_slice(g));
            }
        }
        let count = self.params.count;
        for values in [&resume.densify.grad_accum, &resume.densify.grad_count, &resume.densify.max_radius] {
            // (Statistics of another length, which no trainer makes, are written as zeros.)
            if values.len() == count {
                out.extend_from_slice(bytemuck::cast_slice(values));
            } else {
                out.extend(std::iter::repeat_n(0u8, 4 * count));
            }
        }
        for book in books {
            word(&mut out, (book.m.len() / 16) as u32);
            word(&mut out, book.step);
            out.extend_from_slice(bytemuck::cast_slice(&book.m));
            out.extend_from_slice(bytemuck::cast_slice(&book.v));
        }
        let sum = crate::model::crc32(&out);
        out.extend_from_slice(&sum.to_le_bytes());
        out
    }

    /// What a checkpoint file holds (its iteration and Gaussian count), from its first bytes
    /// and its length, without reading it all (so without checking its checksum).
    pub fn read_header(path: &std::path::Path) -> Result<CheckpointHeader, String> {
        use std::io::Read;
        let mut head = Vec::with_capacity(BASE_HEADER_BYTES + RESUME_HEADER_BYTES);
        let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
        let len = file.metadata().map_err(|e| e.to_string())?.len();
        file.take((BASE_HEADER_BYTES + RESUME_HEADER_BYTES) as u64).read_to_end(&mut head).map_err(|e| e.to_string())?;
        let layout = Checkpoint::layout(&head)?;
        let expected = layout.file_len();
        if len != expected as u64 {
            return Err(format!("checkpoint is {len} bytes, expected {expected} for {} Gaussians (truncated or corrupt)", layout.count));
        }
        Ok(CheckpointHeader { step: layout.step, count: layout.count, extra_channels: layout.extra_channels })
    }

    /// The layout a checkpoint's first bytes describe.
    fn layout(bytes: &[u8]) -> Result<Layout, String> {
        let version = match bytes.get(..8) {
            Some(m) if m == CHECKPOINT_MAGIC => 3,
            Some(m) if m == CHECKPOINT_MAGIC_V2 => 2,
            Some(m) if m == CHECKPOINT_MAGIC_V1 => 1,
            _ => return Err("not a unilift checkpoint (bad magic)".into()),
        };
        let needed = BASE_HEADER_BYTES + if version >= 3 { RESUME_HEADER_BYTES } else { 0 };
        if bytes.len() < needed {
            return Err("not a unilift checkpoint (too short)".into());
        }
        let word = |at: usize| u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
        let resume = (version >= 3).then(|| {
            let rng = u64::from_le_bytes(std::array::from_fn(|i| bytes[24 + i]));
            (rng, word(32), word(36) as usize, word(40), word(44) as usize)
        });
        Ok(Layout { step: word(8), adam_step: word(12), count: word(16) as usize, extra_channels: word(20) as usize, version, resume })
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Checkpoint, String> {
        let layout = Checkpoint::layout(bytes)?;
        let (count, c) = (layout.count, layout.extra_channels);
        let expected = layout.file_len();
        if bytes.len() != expected {
            return Err(format!("checkpoint is {} bytes, expected {expected} for {count} Gaussians (truncated or corrupt)", bytes.len()));
        }
        if layout.version >= 2 {
            let (body, sum) = bytes.split_at(expected - CHECKSUM_BYTES);
            if crate::model::crc32(body) != u32::from_le_bytes([sum[0], sum[1], sum[2], sum[3]]) {
                return Err("checkpoint is corrupt (its checksum does not match its contents)".into());
            }
        }
        let mut offset = layout.header_bytes();
        let left = layout.resume.map_or(0, |r| r.2);
        let order: Vec<u32> = bytes[offset..offset + 4 * left].chunks_exact(4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        offset += 4 * left;
        let mut floats = |len: usize| -> Vec<f32> {
            let v = bytes[offset..offset + 4 * len].chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            offset += 4 * len;
            v
        };
        let mut read_flat = || FlatParams { count, extra_channels: c, groups: std::array::from_fn(|i| floats(count * ParamGroup::ALL[i].width(c))) };
        let params = read_flat();
        let m = read_flat();
        let v = read_flat();
        // A version 1 file has no checksum: a damaged one shows as values no step writes.
        if let Some(i) = [&params, &m, &v].iter().flat_map(|f| f.groups.iter()).position(|g| g.iter().any(|x| !x.is_finite())) {
            return Err(format!("checkpoint is corrupt (a non-finite value in parameter set {})", i / ParamGroup::ALL.len()));
        }
        let resume = match layout.resume {
            Some((rng, skipped_total, _, flags, mut book_bytes)) => {
                let densify = DensifyStats { grad_accum: floats(count), grad_count: floats(count), max_radius: floats(count) };
                let mut codebooks = Vec::new();
                while book_bytes >= 8 {
                    let [codes, step] = [floats(1)[0].to_bits(), floats(1)[0].to_bits()];
                    let len = 16 * codes as usize;
                    if 8 + 8 * len > book_bytes {
                        return Err("checkpoint is corrupt (its codebook section is shorter than it says)".into());
                    }
                    codebooks.push(CodebookMoments { step, m: floats(len), v: floats(len) });
                    book_bytes -= 8 + 8 * len;
                }
                Some(ResumeState { rng, order, skipped_total, schedule_pending: flags & FLAG_SCHEDULE_PENDING != 0, densify, codebooks })
            }
            None => None,
        };
        Ok(Checkpoint { step: layout.step, adam_step: layout.adam_step, params, m, v, resume })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkpoint as versions 1 and 2 wrote it: no resume state; version 2 with a checksum.
    fn legacy_bytes(ck: &Checkpoint, version: u8) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(if version == 1 { CHECKPOINT_MAGIC_V1 } else { CHECKPOINT_MAGIC_V2 });
        for v in [ck.step, ck.adam_step, ck.params.count as u32, ck.params.extra_channels as u32] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for flat in [&ck.params, &ck.m, &ck.v] {
            for g in &flat.groups {
                out.extend_from_slice(bytemuck::cast_slice(g));
            }
        }
        if version == 2 {
            let sum = crate::model::crc32(&out);
            out.extend_from_slice(&sum.to_le_bytes());
        }
        out
    }

    #[test]
    fn checkpoint_bytes_round_trip_and_reject_truncation() {
        let mut p = FlatParams::zeros(3, 2);
        p.groups[0][4] = 1.5;
        let densify = DensifyStats { grad_accum: vec![0.5, 0.0, 2.0], grad_count: vec![3.0, 0.0, 1.0], max_radius: vec![4.0, 1.0, 0.0] };
        let codebooks = vec![CodebookMoments { step: 9, m: (0..32).map(|i| i as f32).collect(), v: vec![0.25; 32] }, CodebookMoments { step: 9, m: vec![1.0; 16], v: vec![2.0; 16] }];
        let resume = ResumeState { rng: 0xdead_beef_0123_4567, order: vec![2, 0, 5], skipped_total: 4, schedule_pending: true, densify, codebooks };
        let ck = Checkpoint { step: 7, adam_step: 7, params: p.clone(), m: p.clone(), v: FlatParams::zeros(3, 2), resume: Some(resume) };
        let bytes = ck.to_bytes();
        assert_eq!(Checkpoint::from_bytes(&bytes).unwrap(), ck);
        assert!(Checkpoint::from_bytes(&bytes[..bytes.len() - 4]).is_err());
        assert!(Checkpoint::from_bytes(b"nope").is_err());

        let dir = crate::scene::test_util::temp_dir("checkpoint-header");
        let path = dir.join("checkpoint.bin");
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(Checkpoint::read_header(&path), Ok(CheckpointHeader { step: 7, count: 3, extra_channels: 2 }));
        std::fs::write(&path, &bytes[..bytes.len() - 4]).unwrap();
        assert!(Checkpoint::read_header(&path).unwrap_err().contains("truncated"));
        std::fs::write(&path, b"nope").unwrap();
        assert!(Checkpoint::read_header(&path).is_err());

        // A flipped byte anywhere fails the checksum.
        for at in [8, 30, bytes.len() / 2, bytes.len() - 1] {
            let mut damaged = bytes.clone();
            damaged[at] ^= 0x10;
            assert!(Checkpoint::from_bytes(&damaged).is_err(), "byte {at}");
        }
        // Files of versions 1 and 2 (no resume state; version 1 without a checksum) still read,
        // and version 1 refuses non-finite values.
        let old = Checkpoint { resume: None, ..ck.clone() };
        for version in [1, 2] {
            let legacy = legacy_bytes(&old, version);
            assert_eq!(Checkpoint::from_bytes(&legacy).unwrap(), old, "version {version}");
            std::fs::write(&path, &legacy).unwrap();
            assert_eq!(Checkpoint::read_header(&path).unwrap().step, 7, "version {version}");
        }
        let mut v1 = legacy_bytes(&old, 1);
        v1[24..28].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(Checkpoint::from_bytes(&v1).unwrap_err().contains("non-finite"));
    }

    #[test]
    fn extent_of_a_ring() {
        let cams: Vec<Camera> = (0..4)
            .map(|i| {
                let a = i as f32 * std::f32::consts::FRAC_PI_2;
                let c = glam::Vec3::new(a.cos() * 2.0, 0.0, a.sin() * 2.0);
                Camera { width: 4, height: 4, fx: 1.0, fy: 1.0, cx: 2.0, cy: 2.0, rotation: glam::Mat3::IDENTITY, translation: -c }
            })
            .collect();
        assert!((camera_extent(&cams) - 2.2).abs() < 1e-5);
    }
}
