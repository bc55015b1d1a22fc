//! The 3D viewport's GPU side: a render thread that rasterizes the latest model snapshot from the
//! latest camera and turns the result into an rgba8 texture registered with egui-wgpu.
//!
//! The thread exists because a forward pass waits on the GPU queue (one readback between binning
//! and blending), and that queue also carries the training steps: on the UI thread every frame
//! would wait for training. Requests overwrite each other (only the newest camera matters), so
//! the viewport renders as fast as the GPU allows and the UI never waits for it.

use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use eframe::egui;
use eframe::egui_wgpu;

use crate::cli::render::Mode;
use crate::gpu::{GpuContext, GpuError};
use crate::gpu::kernel::{preprocess, read_buffers, storage_buffer, storage_from, uniform_loop_flags, uniform_loop_wgsl, LoopValue, VEC16_WGSL};
use crate::render::{FlatParams, GpuGaussians, ParamGroup, Rasterizer, RenderSettings};
use crate::scene::Camera;

pub type SharedRenderer = Arc<egui::mutex::RwLock<egui_wgpu::Renderer>>;

const PRESENT_SRC: &str = include_str!("../../shaders/present.wgsl");
const TEXTURE_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
/// Idle time after a frame, in frame times, before a new snapshot alone is drawn (see `share_gpu`).
const MODEL_FRAME_SPACING: u32 = 3;

/// What to draw.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderRequest {
    pub camera: Camera,
    pub mode: Mode,
    pub settings: RenderSettings,
    /// The level shown by the feature modes (ids, PCA, uncertainty); `None` without features.
    pub features: Option<FeatureView>,
    /// The instance mask of the snapped training view at that level (uncertainty mode).
    pub mask: Option<PathBuf>,
}

/// One mask level's 16 feature channels and its codebook.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureView {
    pub offset: usize,
    pub codebook: Arc<crate::segment::InferenceCodebook>,
}

/// Display-only replacements of the model's colour (SH DC) and opacity, for the selection tint
/// and hidden objects: two small buffers are rewritten instead of the whole model.
#[derive(Clone, Debug, PartialEq)]
pub struct Overlay {
    pub sh_dc: Vec<f32>,
    pub opacity: Vec<f32>,
    /// The selection tint is in `sh_dc` (frames rendered with it need no display-pass tint).
    pub tinted: bool,
}

/// The rendered feature of one pixel of the frame on screen (a click).
#[derive(Clone, Debug, PartialEq)]
pub struct Picked {
    pub ticket: u64,
    /// All extra channels of the pixel (empty when the pixel is outside the frame).
    pub features: Vec<f32>,
    /// Accumulated opacity at the pixel (≈ 0 over the background).
    pub alpha: f32,
}

/// What the render thread last produced.
#[derive(Clone, Debug, Default)]
pub struct FrameInfo {
    /// Request and model generations of the frame now in the texture.
    pub request: u64,
    pub model: u64,
    pub width: u32,
    pub height: u32,
    pub num_gaussians: usize,
    /// Generation of the selection tint in the texture (the instant display-pass tint, or a
    /// frame rendered with the tinted overlay).
    pub selection: u64,
    /// Display passes run for a selection alone (no rasterizer frame).
    pub tint_presents: u64,
    /// Smoothed time per frame (forward + present, GPU finished).
    pub frame_ms: f64,
    /// Time of the frame now in the texture alone.
    pub last_frame_ms: f64,
    pub frames: u64,
    pub error: Option<String>,
    /// Why the requested mode shows something else (e.g. uncertainty without a mask).
    pub note: Option<ModeNote>,
    /// The finished frame the UI shows (`frame_blit`); tests and screenshots read it back.
    pub texture: Option<wgpu::Texture>,
}

/// Why the viewport shows something other than the mode asked for.
#[derive(Clone, Debug, PartialEq)]
pub enum ModeNote {
    /// An empty model: the frame is the background.
    NoGaussians,
    /// A feature mode on a model without instance features: colour instead.
    NoFeatures,
    /// Uncertainty without a training view's masks: colour instead.
    NeedsTrainingView,
    /// Uncertainty with a mask that did not load: colour instead.
    NoUncertainty(String),
}

impl ModeNote {
    /// What is missing, without what the viewer does about it.
    pub fn reason(&self) -> String {
        match self {
            ModeNote::NoGaussians => "the model has no Gaussians".into(),
            ModeNote::NoFeatures => "this model has no instance features".into(),
            ModeNote::NeedsTrainingView => "uncertainty needs the masks of a training view".into(),
            ModeNote::NoUncertainty(e) => format!("no uncertainty map: {e}"),
        }
    }

    /// The line the viewer draws over its frame.
    pub fn viewer_text(&self) -> String {
        match self {
            ModeNote::NoGaussians => self.reason(),
            ModeNote::NeedsTrainingView => format!("{}: snap to a training camera", self.reason()),
            _ => format!("{}: showing colour", self.reason()),
        }
    }
}

#[derive(Default)]
struct Inbox {
    model: Option<(u64, Arc<FlatParams>)>,
    /// Applies to the newest model (generations count with the models').
    overlay: Option<(u64, Option<Arc<Overlay>>)>,
    request: Option<(u64, RenderRequest)>,
    /// One bit per Gaussian of the current model (`None`: no tint).
    selection: Option<(u64, Option<Arc<Vec<u32>>>)>,
    picks: Vec<(u64, u32, u32)>,
    /// Something else (training) needs the GPU queue too.
    share_gpu: bool,
    shutdown: bool,
}

struct Shared {
    inbox: Mutex<Inbox>,
    wake: Condvar,
    info: Mutex<FrameInfo>,
    rendered: Condvar,
    picked: Mutex<Vec<Picked>>,
}

pub struct Viewport {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    next_request: u64,
    next_model: u64,
    next_pick: u64,
    next_selection: u64,
    last_request: Option<RenderRequest>,
    /// What the render thread was last told (repeats are not sent).
    last_overlay: Option<Arc<Overlay>>,
    last_selection: Option<Arc<Vec<u32>>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic on the render thread must not take the UI down with it.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Viewport {
    /// Starts the render thread; `repaint` is called when a new frame is in the texture.
    pub fn new(gpu: &GpuContext, repaint: Arc<dyn Fn() + Send + Sync>) -> Viewport {
        let present = Present::new(gpu);
        let shared = Arc::new(Shared {
            inbox: Mutex::new(Inbox::default()),
            wake: Condvar::new(),
            info: Mutex::new(FrameInfo::default()),
            rendered: Condvar::new(),
            picked: Mutex::new(Vec::new()),
        });
        let worker = Worker { gpu: gpu.clone(), shared: shared.clone(), present, repaint };
        let thread = std::thread::Builder::new().name("unilift-viewport".into()).spawn(move || worker.run()).ok();
        if thread.is_none() {
            lock(&shared.info).error = Some("could not start the render thread".into());
        }
        Viewport { shared, thread, next_request: 0, next_model: 0, next_pick: 0, next_selection: 0, last_request: None, last_overlay: None, last_selection: None }
    }

    /// Hands a new model to the render thread (replacing any not yet uploaded).
    pub fn set_model(&mut self, params: Arc<FlatParams>) -> u64 {
        self.next_model += 1;
        // The new model shows its own colours until told otherwise.
        self.last_overlay = None;
        let mut inbox = lock(&self.shared.inbox);
        inbox.model = Some((self.next_model, params));
        self.shared.wake.notify_one();
        self.next_model
    }

    /// Replaces the display colour and opacity of the current model (`None`: the model's own).
    /// Ignored by the render thread when the sizes do not match the model.
    pub fn set_overlay(&mut self, overlay: Option<Arc<Overlay>>) -> u64 {
        if self.last_overlay == overlay {
            return self.next_model;
        }
        self.last_overlay = overlay.clone();
        self.next_model += 1;
        let mut inbox = lock(&self.shared.inbox);
        inbox.overlay = Some((self.next_model, overlay));
        self.shared.wake.notify_one();
        self.next_model
    }

    /// Tints the pixels whose dominant Gaussian is selected (one bit per Gaussian of the current
    /// model; `None`: no tint). Only the display pass runs again, not the rasterizer, so a click
    /// shows at once; a tinted overlay sent with it gives the exact look in the next full frame.
    /// Ignored by the render thread when the size does not match the model.
    pub fn set_selection(&mut self, bits: Option<Arc<Vec<u32>>>) -> u64 {
        if self.last_selection == bits {
            return self.next_selection;
        }
        self.last_selection = bits.clone();
        self.next_selection += 1;
        let mut inbox = lock(&self.shared.inbox);
        inbox.selection = Some((self.next_selection, bits));
        self.shared.wake.notify_one();
        self.next_selection
    }

    /// Asks for the rendered feature at pixel (x, y) of the frame now on screen; the answer
    /// arrives in [`take_picked`](Self::take_picked) with the returned ticket. Only that pixel is
    /// read back.
    pub fn pick(&mut self, x: u32, y: u32) -> u64 {
        self.next_pick += 1;
        let mut inbox = lock(&self.shared.inbox);
        inbox.picks.push((self.next_pick, x, y));
        self.shared.wake.notify_one();
        self.next_pick
    }

    pub fn take_picked(&self) -> Vec<Picked> {
        std::mem::take(&mut *lock(&self.shared.picked))
    }

    /// Asks for a frame; a request equal to the previous one is dropped. Returns its generation.
    pub fn request(&mut self, request: RenderRequest) -> u64 {
        if self.last_request.as_ref() == Some(&request) {
            return self.next_request;
        }
        self.next_request += 1;
        self.last_request = Some(request.clone());
        let mut inbox = lock(&self.shared.inbox);
        inbox.request = Some((self.next_request, request));
        self.shared.wake.notify_one();
        self.next_request
    }

    /// Training runs on the same queue: new snapshots alone are then drawn with idle gaps of
    /// `MODEL_FRAME_SPACING` frame times (camera changes still render at once), so a viewport
    /// nobody touches costs training at most a quarter of the GPU.
    pub fn share_gpu(&self, share: bool) {
        lock(&self.shared.inbox).share_gpu = share;
    }

    pub fn info(&self) -> FrameInfo {
        lock(&self.shared.info).clone()
    }

    /// Blocks until the texture shows the newest selection (the instant tint; or an error, or the
    /// timeout). For the click benchmark.
    pub fn wait_for_selection(&self, timeout: Duration) -> FrameInfo {
        let deadline = Instant::now() + timeout;
        let mut info = lock(&self.shared.info);
        loop {
            let now = Instant::now();
            if info.selection >= self.next_selection || info.error.is_some() || now >= deadline {
                return info.clone();
            }
            info = self.shared.rendered.wait_timeout(info, deadline - now).unwrap_or_else(|e| e.into_inner()).0;
        }
    }

    /// Blocks until the frame for the newest request and model is in the texture (or an error,
    /// or the timeout). For screenshots and tests; the UI never calls it.
    pub fn wait_until_current(&self, timeout: Duration) -> FrameInfo {
        let deadline = Instant::now() + timeout;
        let mut info = lock(&self.shared.info);
        loop {
            let current = info.request >= self.next_request && info.model >= self.next_model && info.selection >= self.next_selection;
            let now = Instant::now();
            if current || info.error.is_some() || now >= deadline {
                return info.clone();
            }
            info = self.shared.rendered.wait_timeout(info, deadline - now).unwrap_or_else(|e| e.into_inner()).0;
        }
    }
}

impl Drop for Viewport {
    fn drop(&mut self) {
        lock(&self.shared.inbox).shutdown = true;
        self.shared.wake.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Worker {
    gpu: GpuContext,
    shared: Arc<Shared>,
    present: Present,
    repaint: Arc<dyn Fn() + Send + Sync>,
}

impl Worker {
    fn run(self) {
        let mut model: Option<(u64, GpuGaussians)> = None;
        let mut params: Option<Arc<FlatParams>> = None;
        let mut request: Option<(u64, RenderRequest)> = None;
        let mut rasterizer: Option<Rasterizer> = None;
        let mut texture: Option<wgpu::Texture> = None;
        let mut features = FeatureState::new(&self.gpu);
        let mut selection = SelectionTint::default();
        // The model's display buffers hold a tinted overlay (no display-pass tint on top).
        let mut overlay_tinted = false;
        // The model's values changed since the last frame: moving frames must not reuse the
        // colours kept from before (`RenderSettings::reuse_sorted_frame`).
        let mut values_changed = false;
        // The mode of the frame in the texture (a selection change presents it again).
        let mut presented: Option<Mode> = None;
        // Size of the frame in the rasterizer's outputs (what a pick reads).
        let mut rendered_size: Option<(u32, u32)> = None;
        // When the last frame ended and how long it took (spacing of model-only frames).
        let mut last_frame = (Instant::now(), Duration::ZERO);
        loop {
            let new_model = {
                let mut inbox = lock(&self.shared.inbox);
                loop {
                    if inbox.shutdown {
                        return;
                    }
                    if inbox.request.is_some() || inbox.overlay.is_some() || inbox.selection.is_some() || !inbox.picks.is_empty() {
                        break;
                    }
                    if inbox.model.is_some() {
                        // A camera change renders at once; a new snapshot alone waits while
                        // training shares the queue, so an idle viewport takes little of it.
                        let due = last_frame.0 + last_frame.1 * MODEL_FRAME_SPACING;
                        let now = Instant::now();
                        if !inbox.share_gpu || now >= due {
                            break;
                        }
                        inbox = self.shared.wake.wait_timeout(inbox, due - now).unwrap_or_else(|e| e.into_inner()).0;
                        continue;
                    }
                    inbox = self.shared.wake.wait(inbox).unwrap_or_else(|e| e.into_inner());
                }
                (inbox.model.take(), inbox.overlay.take(), inbox.request.take(), inbox.selection.take(), std::mem::take(&mut inbox.picks))
            };
            let (new_model, new_overlay, new_request, new_selection, picks) = new_model;
            // Picks first: they refer to the frame on screen, which the next render replaces.
            for (ticket, x, y) in picks {
                let picked = match (rasterizer.as_mut(), rendered_size, model.as_ref()) {
                    (Some(r), Some(size), Some((_, m))) => self.pick(r, m, size, ticket, x, y),
                    _ => Ok(Picked { ticket, features: Vec::new(), alpha: 0.0 }),
                };
                match picked {
                    Ok(p) => lock(&self.shared.picked).push(p),
                    Err(e) => self.fail(e),
                }
            }
            let had_picks = lock(&self.shared.picked).len();
            // Woken only for picks: the frame on screen stays, nothing to render.
            let redraw = new_model.is_some() || new_overlay.is_some() || new_request.is_some();
            // The frame on screen indexes the previous model's Gaussians: no instant tint then.
            let model_changed = new_model.is_some();
            if let Some((generation, p)) = new_model {
                match GpuGaussians::upload_flat(&self.gpu, &p) {
                    Ok(m) => {
                        model = Some((generation, m));
                        params = Some(p);
                        overlay_tinted = false;
                        values_changed = true;
                    }
                    Err(e) => self.fail(e),
                }
            }
            // An overlay sent before the model that came with it belongs to an older model (both
            // count in one sequence): the new model shows its own values.
            let new_overlay = new_overlay.filter(|(generation, _)| model.as_ref().is_none_or(|(model_gen, _)| generation > model_gen));
            if let (Some((generation, overlay)), Some((model_gen, m)), Some(p)) = (new_overlay, model.as_mut(), params.as_ref()) {
                // No overlay: the model's own colour and opacity again.
                let (dc, opacity) = match overlay.as_deref() {
                    Some(o) if o.sh_dc.len() == m.count * 3 && o.opacity.len() == m.count => (o.sh_dc.as_slice(), o.opacity.as_slice()),
                    _ => (p.groups[4].as_slice(), p.groups[3].as_slice()),
                };
                if dc.len() == m.count * 3 {
                    self.gpu.queue.write_buffer(m.buffer(ParamGroup::ShDc), 0, bytemuck::cast_slice(dc));
                    self.gpu.queue.write_buffer(m.buffer(ParamGroup::Opacity), 0, bytemuck::cast_slice(opacity));
                    overlay_tinted = overlay.as_deref().is_some_and(|o| o.tinted && o.sh_dc.len() == m.count * 3);
                    values_changed = true;
                }
                *model_gen = generation;
            }
            if new_request.is_some() {
                request = new_request;
            }
            let selection_changed = new_selection.is_some();
            if let Some((generation, bits)) = new_selection {
                selection.set(&self.gpu, generation, bits);
            }
            if had_picks > 0 {
                (self.repaint)();
            }
            // A new selection shows at once: the frame on screen presented again with the
            // display-pass tint (the model's new overlay, if any, renders after).
            let mut tinted_now = false;
            if selection_changed && !model_changed {
                if let (Some(r), Some(mode), Some(tex), Some(m)) = (rasterizer.as_ref(), presented, texture.as_ref(), model.as_ref()) {
                    self.present.run(&self.gpu, r, tex, mode, &features, selection.bits_for(m.1.count));
                    match self.gpu.device.poll(wgpu::PollType::wait_indefinitely()) {
                        Ok(_) => {
                            let mut info = lock(&self.shared.info);
                            info.selection = selection.generation;
                            info.tint_presents += 1;
                        }
                        Err(e) => self.fail(GpuError::Readback(e.to_string())),
                    }
                    self.shared.rendered.notify_all();
                    (self.repaint)();
                    tinted_now = true;
                }
            }
            if !redraw && tinted_now {
                continue;
            }
            let (true, Some((model_gen, m)), Some((request_gen, req))) = (redraw || selection_changed, &model, &request) else {
                // Nothing on screen yet: the tint applies to the first frame.
                lock(&self.shared.info).selection = selection.generation;
                continue;
            };
            if rasterizer.as_ref().is_none_or(|r| r.extra_channels() != m.extra_channels) {
                rasterizer = Some(Rasterizer::new(&self.gpu, m.extra_channels));
                rendered_size = None;
            }
            let Some(r) = rasterizer.as_mut() else { continue };
            if std::mem::take(&mut values_changed) {
                r.forget_sorted_frame();
            }
            let started = Instant::now();
            let mut note = None;
            let tint = if overlay_tinted { None } else { selection.bits_for(m.count) };
            match self.render(r, m, params.as_deref(), req, &mut texture, &mut features, tint, &mut note) {
                Ok(mode) => {
                    presented = mode;
                    rendered_size = Some((req.camera.width, req.camera.height));
                    let ms = started.elapsed().as_secs_f64() * 1e3;
                    let mut info = lock(&self.shared.info);
                    info.frame_ms = if info.frames == 0 { ms } else { 0.8 * info.frame_ms + 0.2 * ms };
                    info.last_frame_ms = ms;
                    info.frames += 1;
                    info.request = *request_gen;
                    info.model = *model_gen;
                    info.selection = selection.generation;
                    info.width = req.camera.width;
                    info.height = req.camera.height;
                    info.num_gaussians = m.count;
                    info.error = None;
                    info.note = note;
                    info.texture = texture.clone();
                }
                Err(e) => self.fail(e),
            }
            last_frame = (Instant::now(), started.elapsed());
            self.shared.rendered.notify_all();
            (self.repaint)();
        }
    }

    fn fail(&self, e: GpuError) {
        lock(&self.shared.info).error = Some(format!("viewport: {e}"));
        self.shared.rendered.notify_all();
        (self.repaint)();
    }

    /// Copies one pixel's extra channels and transmittance out of the last frame's outputs
    /// (a colour frame has no extra channels: its tile is blended again with them first).
    fn pick(&self, r: &mut Rasterizer, model: &GpuGaussians, (w, h): (u32, u32), ticket: u64, x: u32, y: u32) -> Result<Picked, GpuError> {
        if x >= w || y >= h {
            return Ok(Picked { ticket, features: Vec::new(), alpha: 0.0 });
        }
        if model.extra_channels == r.extra_channels() {
            r.blend_extra_at(model, x, y);
        }
        let pixel = (y * w + x) as u64;
        let channels = r.extra_channels() as u64;
        let out = r.outputs();
        let bytes = (channels + 1) * 4;
        let dst = self.gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("picked pixel"),
            size: bytes.next_multiple_of(16),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let mut encoder = self.gpu.device.create_command_encoder(&Default::default());
        if channels > 0 {
            encoder.copy_buffer_to_buffer(&out.extra, pixel * channels * 4, &dst, 0, channels * 4);
        }
        encoder.copy_buffer_to_buffer(&out.transmittance, pixel * 4, &dst, channels * 4, 4);
        let read = read_buffers(&self.gpu, encoder, &[(&dst, bytes)])?;
        let values: Vec<f32> = bytemuck::pod_collect_to_vec(&read[0]);
        let alpha = 1.0 - values[channels as usize];
        Ok(Picked { ticket, features: values[..channels as usize].to_vec(), alpha })
    }

    #[allow(clippy::too_many_arguments)]
    fn render(
        &self,
        r: &mut Rasterizer,
        model: &GpuGaussians,
        params: Option<&FlatParams>,
        req: &RenderRequest,
        texture: &mut Option<wgpu::Texture>,
        features: &mut FeatureState,
        selected: Option<(&wgpu::Buffer, u32)>,
        note: &mut Option<ModeNote>,
    ) -> Result<Option<Mode>, GpuError> {
        let (w, h) = (req.camera.width, req.camera.height);
        if w == 0 || h == 0 {
            return Ok(None);
        }
        if model.count == 0 {
            // An empty picture (wgpu zero-fills a new texture), not the last model's.
            *texture = Some(self.present.texture(&self.gpu, w, h));
            *note = Some(ModeNote::NoGaussians);
            return Ok(Some(Mode::Rgb));
        }
        r.forward(model, &req.camera, &req.settings)?;
        let resized = texture.as_ref().is_none_or(|t| t.width() != w || t.height() != h);
        if resized {
            *texture = Some(self.present.texture(&self.gpu, w, h));
        }
        let Some(tex) = texture.as_ref() else { return Ok(None) };
        let mode = features.prepare(&self.gpu, r, params, req, note)?;
        self.present.run(&self.gpu, r, tex, mode, features, selected);
        // Wait for the frame: gives an honest frame time and never queues more than one frame.
        // The UI is handed the texture (`FrameInfo::texture`) only after this, so it never draws
        // an unwritten one.
        self.gpu.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Readback(e.to_string()))?;
        Ok(Some(mode))
    }
}

/// The present kernel (shaders/present.wgsl): storage buffers in, storage texture out.
struct Present {
    layout: wgpu::BindGroupLayout,
    depth_range: wgpu::ComputePipeline,
    code_ids: wgpu::ComputePipeline,
    present: wgpu::ComputePipeline,
    params: wgpu::Buffer,
    depth_bits: wgpu::Buffer,
}

impl Present {
    fn new(gpu: &GpuContext) -> Present {
        let device = &gpu.device;
        let buffer = |binding, ty| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer { ty, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        };
        let read = wgpu::BufferBindingType::Storage { read_only: true };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("present"),
            entries: &[
                buffer(0, wgpu::BufferBindingType::Uniform),
                buffer(1, read),
                buffer(2, read),
                buffer(3, read),
                buffer(4, wgpu::BufferBindingType::Storage { read_only: false }),
                buffer(6, read),
                buffer(7, read),
                buffer(8, read),
                buffer(9, read),
                buffer(10, read),
                buffer(11, read),
                buffer(12, wgpu::BufferBindingType::Storage { read_only: false }),
                wgpu::BindGroupLayoutEntry {
                    binding: 5,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::StorageTexture {
                        access: wgpu::StorageTextureAccess::WriteOnly,
                        format: TEXTURE_FORMAT,
                        view_dimension: wgpu::TextureViewDimension::D2,
                    },
                    count: None,
                },
            ],
        });
        // An explicit layout: both entry points share it although each uses only some bindings.
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: Some("present"), bind_group_layouts: &[Some(&layout)], immediate_size: 0 });
        // The flags follow the codes × 16 values.
        let values = [
            LoopValue { name: "c", ty: "V16", load: "code({i})" },
            LoopValue { name: "excluded", ty: "bool", load: "component(codebook[params.codes * 4u + {i} / 4u], {i} % 4u) > 0.5" },
        ];
        let code_loop = uniform_loop_wgsl(&gpu.caps, "params.codes", "k", &values, "consider_code(&best, &best_score, f0, f1, f2, f3, c, k, valid && !excluded);");
        let src = preprocess(&format!("{}\n{VEC16_WGSL}\n{PRESENT_SRC}", crate::render::rasterizer::LANES_WGSL), &uniform_loop_flags(&gpu.caps), &[("CODE_LOOP", code_loop)]);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("present"), source: wgpu::ShaderSource::Wgsl(src.into()) });
        let pipeline = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let uniform = |label, size| {
            device.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size, usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false })
        };
        Present {
            depth_range: pipeline("depth_range"),
            code_ids: pipeline("code_ids"),
            present: pipeline("present"),
            layout,
            params: uniform("present params", 32),
            depth_bits: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("depth range"),
                size: 8,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
        }
    }

    fn texture(&self, gpu: &GpuContext, width: u32, height: u32) -> wgpu::Texture {
        gpu.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("viewport"),
            size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: TEXTURE_FORMAT,
            usage: wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        })
    }

    fn run(&self, gpu: &GpuContext, r: &Rasterizer, texture: &wgpu::Texture, mode: Mode, f: &FeatureState, selected: Option<(&wgpu::Buffer, u32)>) {
        let (w, h) = (texture.width(), texture.height());
        let mode_id: u32 = match mode {
            Mode::Rgb => 0,
            Mode::Depth => 1,
            Mode::Alpha => 2,
            Mode::Ids => 3,
            Mode::Pca => 4,
            Mode::Uncertainty => 5,
        };
        let feature_mode = mode_id >= 3;
        let channels = r.extra_channels() as u32;
        let (highlight, gaussians) = selected.map_or((0, 0), |(_, n)| (1, n));
        gpu.queue.write_buffer(&self.params, 0, bytemuck::cast_slice(&[w, h, mode_id, channels, f.offset as u32, f.codes as u32, highlight, gaussians]));
        gpu.queue.write_buffer(&self.depth_bits, 0, bytemuck::cast_slice(&[u32::MAX, 0u32]));
        let out = r.outputs();
        let view = texture.create_view(&Default::default());
        let bind_group = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("present"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: self.params.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: out.rgb.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: out.depth.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: out.transmittance.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 4, resource: self.depth_bits.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 5, resource: wgpu::BindingResource::TextureView(&view) },
                wgpu::BindGroupEntry { binding: 6, resource: if feature_mode && channels > 0 { out.extra.as_entire_binding() } else { f.dummy.as_entire_binding() } },
                wgpu::BindGroupEntry { binding: 7, resource: f.codebook.as_ref().map(|c| &c.1).unwrap_or(&f.dummy).as_entire_binding() },
                wgpu::BindGroupEntry { binding: 8, resource: f.aux.as_ref().unwrap_or(&f.dummy).as_entire_binding() },
                wgpu::BindGroupEntry { binding: 9, resource: f.pca.as_ref().map(|p| &p.2).unwrap_or(&f.dummy).as_entire_binding() },
                wgpu::BindGroupEntry { binding: 10, resource: out.dominant.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 11, resource: selected.map_or(&f.dummy, |(b, _)| b).as_entire_binding() },
                // Written, so never the read-only dummy.
                wgpu::BindGroupEntry { binding: 12, resource: f.ids.as_ref().filter(|_| mode == Mode::Ids).unwrap_or(&f.dummy_ids).as_entire_binding() },
            ],
        });
        let mut encoder = gpu.device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("present"), timestamp_writes: None });
            pass.set_bind_group(0, &bind_group, &[]);
            let groups = (w.div_ceil(16), h.div_ceil(16), 1);
            if mode == Mode::Depth {
                pass.set_pipeline(&self.depth_range);
                pass.dispatch_workgroups(groups.0, groups.1, groups.2);
            }
            if mode == Mode::Ids {
                pass.set_pipeline(&self.code_ids);
                pass.dispatch_workgroups(groups.0, groups.1, groups.2);
            }
            pass.set_pipeline(&self.present);
            pass.dispatch_workgroups(groups.0, groups.1, groups.2);
        }
        gpu.queue.submit([encoder.finish()]);
    }
}

/// The selection tint's bitset on the GPU and the generation it came with.
#[derive(Default)]
struct SelectionTint {
    generation: u64,
    /// (Gaussians covered, one bit each).
    bits: Option<(usize, wgpu::Buffer)>,
}

impl SelectionTint {
    fn set(&mut self, gpu: &GpuContext, generation: u64, bits: Option<Arc<Vec<u32>>>) {
        self.generation = generation;
        self.bits = bits.filter(|b| !b.is_empty()).map(|b| (b.len() * 32, storage_from(gpu, "selected Gaussians", &b)));
    }

    /// The bitset, when it covers a model of `count` Gaussians (and the count it covers).
    fn bits_for(&self, count: usize) -> Option<(&wgpu::Buffer, u32)> {
        self.bits.as_ref().filter(|(n, _)| count.div_ceil(32) * 32 == *n).map(|(_, b)| (b, count as u32))
    }
}

/// The feature modes' inputs on the GPU: the shown level's codebook, a PCA basis of the
/// per-Gaussian features (fitted once per model, so colours agree across views), and the
/// uncertainty map of the current frame.
struct FeatureState {
    dummy: wgpu::Buffer,
    offset: usize,
    codes: usize,
    codebook: Option<(Arc<crate::segment::InferenceCodebook>, wgpu::Buffer)>,
    /// (model identity, offset, [mean 16, basis 3×16, lo 3, pad, hi 3, pad]).
    pca: Option<(usize, usize, wgpu::Buffer)>,
    aux: Option<wgpu::Buffer>,
    /// Each pixel's code in ids mode (written by the display pass's `code_ids`).
    ids: Option<wgpu::Buffer>,
    dummy_ids: wgpu::Buffer,
    mask: Option<(PathBuf, u32, u32, Vec<u16>)>,
}

impl FeatureState {
    fn new(gpu: &GpuContext) -> FeatureState {
        FeatureState {
            dummy: storage_buffer(gpu, "unused", 16),
            offset: 0,
            codes: 0,
            codebook: None,
            pca: None,
            aux: None,
            ids: None,
            dummy_ids: storage_buffer(gpu, "unused ids", 16),
            mask: None,
        }
    }

    /// Uploads what `req.mode` needs and returns the mode to present (colour, with a note,
    /// when the model or view lacks what the feature mode needs).
    fn prepare(&mut self, gpu: &GpuContext, r: &Rasterizer, params: Option<&FlatParams>, req: &RenderRequest, note: &mut Option<ModeNote>) -> Result<Mode, GpuError> {
        if !req.mode.needs_features() {
            return Ok(req.mode);
        }
        let channels = r.extra_channels();
        let Some(fv) = req.features.as_ref().filter(|f| f.offset + 16 <= channels && f.codebook.codes() > 0) else {
            *note = Some(ModeNote::NoFeatures);
            return Ok(Mode::Rgb);
        };
        self.offset = fv.offset;
        if self.codebook.as_ref().is_none_or(|(c, _)| !Arc::ptr_eq(c, &fv.codebook) && **c != *fv.codebook) {
            self.codebook = Some((fv.codebook.clone(), storage_from(gpu, "viewport codebook", &fv.codebook.gpu_words())));
        }
        self.codes = fv.codebook.codes();
        match req.mode {
            Mode::Ids => {
                let bytes = req.camera.width as u64 * req.camera.height as u64 * 4;
                if self.ids.as_ref().is_none_or(|b| b.size() < bytes) {
                    self.ids = Some(storage_buffer(gpu, "pixel ids", bytes));
                }
            }
            Mode::Pca => {
                let Some(p) = params else { return Ok(Mode::Rgb) };
                let identity = p as *const FlatParams as usize ^ p.count;
                if self.pca.as_ref().is_none_or(|(id, off, _)| *id != identity || *off != fv.offset) {
                    self.pca = Some((identity, fv.offset, storage_from(gpu, "pca basis", &pca_basis(p, fv.offset))));
                }
            }
            Mode::Uncertainty => {
                let Some(path) = &req.mask else {
                    *note = Some(ModeNote::NeedsTrainingView);
                    return Ok(Mode::Rgb);
                };
                let (w, h) = (req.camera.width, req.camera.height);
                if self.mask.as_ref().is_none_or(|(p, mw, mh, _)| p != path || *mw != w || *mh != h) {
                    match crate::scene::masks::load_mask(path, w, h) {
                        Ok(m) => self.mask = Some((path.clone(), w, h, m)),
                        Err(e) => {
                            *note = Some(ModeNote::NoUncertainty(e.to_string()));
                            return Ok(Mode::Rgb);
                        }
                    }
                }
                let Some((_, _, _, mask)) = &self.mask else { return Ok(Mode::Rgb) };
                let map = crate::train::filter::uncertainty_map(gpu, &r.outputs().extra, channels, fv.offset, mask)?;
                if self.aux.as_ref().is_none_or(|b| b.size() < (map.len() * 4) as u64) {
                    self.aux = Some(storage_buffer(gpu, "uncertainty map", (map.len() * 4) as u64));
                }
                if let Some(b) = &self.aux {
                    gpu.queue.write_buffer(b, 0, bytemuck::cast_slice(&map));
                }
            }
            _ => {}
        }
        Ok(req.mode)
    }
}

/// PCA of the per-Gaussian features at `offset` (as `unilift render --mode pca`), packed for the
/// present kernel: mean, three axes, and the 1st / 99th percentile of each projection.
fn pca_basis(p: &FlatParams, offset: usize) -> Vec<f32> {
    let c = p.extra_channels;
    let feats: Vec<[f32; 16]> = p.groups[6].chunks_exact(c.max(1)).map(|f| std::array::from_fn(|k| f.get(offset + k).copied().unwrap_or(0.0))).collect();
    let (mean, basis) = crate::eval::pca::principal_components(&feats);
    let mut out = vec![0.0f32; 72];
    out[..16].copy_from_slice(&mean);
    for a in 0..3 {
        out[16 + a * 16..32 + a * 16].copy_from_slice(&basis[a]);
        let mut proj: Vec<f32> = feats.iter().map(|f| (0..16).map(|k| (f[k] - mean[k]) * basis[a][k]).sum()).collect();
        proj.sort_by(|x, y| x.partial_cmp(y).unwrap_or(std::cmp::Ordering::Equal));
        if !proj.is_empty() {
            out[64 + a] = proj[proj.len() / 100];
            out[68 + a] = proj[proj.len() * 99 / 100];
        }
    }
    out
}

/// Reads an rgba8 texture back (tests, screenshots, the offscreen window): `width × height × 4`
/// bytes, rows unpadded. One copy into a mappable buffer: the offscreen harness reads every
/// window frame this way, so this stands in for a window's present and should cost no more.
pub fn read_texture(gpu: &GpuContext, texture: &wgpu::Texture) -> Result<Vec<u8>, GpuError> {
    let (w, h) = (texture.width() as usize, texture.height() as usize);
    let row = (w * 4).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT as usize);
    let staging = gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("texture readback"),
        size: (row * h) as u64,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    encoder.copy_texture_to_buffer(
        texture.as_image_copy(),
        wgpu::TexelCopyBufferInfo { buffer: &staging, layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row as u32), rows_per_image: Some(h as u32) } },
        texture.size(),
    );
    let padded = crate::gpu::kernel::read_mapped(gpu, encoder, &[(staging, (row * h) as u64)])?.remove(0);
    let mut pixels = Vec::with_capacity(w * h * 4);
    for y in 0..h {
        pixels.extend_from_slice(&padded[y * row..y * row + w * 4]);
    }
    Ok(pixels)
}
