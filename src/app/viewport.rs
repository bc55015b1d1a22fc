//! The 3D viewport's GPU side: a render thread that rasterizes the latest model snapshot from the
//! latest camera and turns the result into an rgba8 texture registered with egui-wgpu.
//!
//! The thread exists because a forward pass waits on the GPU queue (one readback between binning
//! and blending), and that queue also carries the training steps: on the UI thread every frame
//! would wait for training. Requests overwrite each other (only the newest camera matters), so
//! the viewport renders as fast as the GPU allows and the UI never waits for it.

use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use eframe::egui;
use eframe::egui_wgpu;

use crate::cli::render::Mode;
use crate::gpu::{GpuContext, GpuError};
use crate::render::{FlatParams, GpuGaussians, Rasterizer, RenderSettings};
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
    /// Smoothed time per frame (forward + present, GPU finished).
    pub frame_ms: f64,
    pub frames: u64,
    pub error: Option<String>,
    /// The texture egui shows (for tests and screenshots to read back).
    pub texture: Option<wgpu::Texture>,
}

#[derive(Default)]
struct Inbox {
    model: Option<(u64, Arc<FlatParams>)>,
    request: Option<(u64, RenderRequest)>,
    /// Something else (training) needs the GPU queue too.
    share_gpu: bool,
    shutdown: bool,
}

struct Shared {
    inbox: Mutex<Inbox>,
    wake: Condvar,
    info: Mutex<FrameInfo>,
    rendered: Condvar,
}

pub struct Viewport {
    shared: Arc<Shared>,
    texture_id: egui::TextureId,
    renderer: SharedRenderer,
    thread: Option<JoinHandle<()>>,
    next_request: u64,
    next_model: u64,
    last_request: Option<RenderRequest>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic on the render thread must not take the UI down with it.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Viewport {
    /// Starts the render thread; `repaint` is called when a new frame is in the texture.
    pub fn new(gpu: &GpuContext, renderer: SharedRenderer, repaint: Arc<dyn Fn() + Send + Sync>) -> Viewport {
        let present = Present::new(gpu);
        let placeholder = present.texture(gpu, 1, 1);
        let view = placeholder.create_view(&Default::default());
        let texture_id = renderer.write().register_native_texture(&gpu.device, &view, wgpu::FilterMode::Linear);
        let shared = Arc::new(Shared { inbox: Mutex::new(Inbox::default()), wake: Condvar::new(), info: Mutex::new(FrameInfo::default()), rendered: Condvar::new() });
        let worker = Worker { gpu: gpu.clone(), shared: shared.clone(), renderer: renderer.clone(), texture_id, present, repaint };
        let thread = std::thread::Builder::new().name("unilift-viewport".into()).spawn(move || worker.run()).ok();
        if thread.is_none() {
            lock(&shared.info).error = Some("could not start the render thread".into());
        }
        Viewport { shared, texture_id, renderer, thread, next_request: 0, next_model: 0, last_request: None }
    }

    pub fn texture_id(&self) -> egui::TextureId {
        self.texture_id
    }

    /// Hands a new model to the render thread (replacing any not yet uploaded).
    pub fn set_model(&mut self, params: Arc<FlatParams>) -> u64 {
        self.next_model += 1;
        let mut inbox = lock(&self.shared.inbox);
        inbox.model = Some((self.next_model, params));
        self.shared.wake.notify_one();
        self.next_model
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

    /// Blocks until the frame for the newest request and model is in the texture (or an error,
    /// or the timeout). For screenshots and tests; the UI never calls it.
    pub fn wait_until_current(&self, timeout: Duration) -> FrameInfo {
        let deadline = Instant::now() + timeout;
        let mut info = lock(&self.shared.info);
        loop {
            let current = info.request >= self.next_request && info.model >= self.next_model;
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
        self.renderer.write().free_texture(&self.texture_id);
    }
}

struct Worker {
    gpu: GpuContext,
    shared: Arc<Shared>,
    renderer: SharedRenderer,
    texture_id: egui::TextureId,
    present: Present,
    repaint: Arc<dyn Fn() + Send + Sync>,
}

impl Worker {
    fn run(self) {
        let mut model: Option<(u64, GpuGaussians)> = None;
        let mut request: Option<(u64, RenderRequest)> = None;
        let mut rasterizer: Option<Rasterizer> = None;
        let mut texture: Option<wgpu::Texture> = None;
        // When the last frame ended and how long it took (spacing of model-only frames).
        let mut last_frame = (Instant::now(), Duration::ZERO);
        loop {
            let (new_model, new_request) = {
                let mut inbox = lock(&self.shared.inbox);
                loop {
                    if inbox.shutdown {
                        return;
                    }
                    if inbox.request.is_some() {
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
                (inbox.model.take(), inbox.request.take())
            };
            if let Some((generation, params)) = new_model {
                match GpuGaussians::upload_flat(&self.gpu, &params) {
                    Ok(m) => model = Some((generation, m)),
                    Err(e) => self.fail(e),
                }
            }
            if new_request.is_some() {
                request = new_request;
            }
            let (Some((model_gen, m)), Some((request_gen, req))) = (&model, &request) else {
                continue;
            };
            if rasterizer.as_ref().is_none_or(|r| r.extra_channels() != m.extra_channels) {
                rasterizer = Some(Rasterizer::new(&self.gpu, m.extra_channels));
            }
            let Some(r) = rasterizer.as_mut() else { continue };
            let started = Instant::now();
            match self.render(r, m, req, &mut texture) {
                Ok(()) => {
                    let ms = started.elapsed().as_secs_f64() * 1e3;
                    let mut info = lock(&self.shared.info);
                    info.frame_ms = if info.frames == 0 { ms } else { 0.8 * info.frame_ms + 0.2 * ms };
                    info.frames += 1;
                    info.request = *request_gen;
                    info.model = *model_gen;
                    info.width = req.camera.width;
                    info.height = req.camera.height;
                    info.num_gaussians = m.count;
                    info.error = None;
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

    fn render(&self, r: &mut Rasterizer, model: &GpuGaussians, req: &RenderRequest, texture: &mut Option<wgpu::Texture>) -> Result<(), GpuError> {
        let (w, h) = (req.camera.width, req.camera.height);
        if w == 0 || h == 0 {
            return Ok(());
        }
        if model.count == 0 {
            return Err(GpuError::Limit("the model has no Gaussians".into()));
        }
        r.forward(model, &req.camera, &req.settings)?;
        let resized = texture.as_ref().is_none_or(|t| t.width() != w || t.height() != h);
        if resized {
            *texture = Some(self.present.texture(&self.gpu, w, h));
        }
        let Some(tex) = texture.as_ref() else { return Ok(()) };
        self.present.run(&self.gpu, r, tex, req.mode);
        // Wait for the frame: gives an honest frame time and never queues more than one frame.
        self.gpu.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Readback(e.to_string()))?;
        if resized {
            // Re-pointed only after the new texture's first frame was submitted, so egui never
            // samples an unwritten texture.
            let view = tex.create_view(&Default::default());
            self.renderer.write().update_egui_texture_from_wgpu_texture(&self.gpu.device, &view, wgpu::FilterMode::Linear, self.texture_id);
        }
        Ok(())
    }
}

/// The present kernel (shaders/present.wgsl): storage buffers in, storage texture out.
struct Present {
    layout: wgpu::BindGroupLayout,
    depth_range: wgpu::ComputePipeline,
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
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("present"), source: wgpu::ShaderSource::Wgsl(PRESENT_SRC.into()) });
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
            present: pipeline("present"),
            layout,
            params: uniform("present params", 16),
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

    fn run(&self, gpu: &GpuContext, r: &Rasterizer, texture: &wgpu::Texture, mode: Mode) {
        let (w, h) = (texture.width(), texture.height());
        let mode_id: u32 = match mode {
            Mode::Rgb => 0,
            Mode::Depth => 1,
            Mode::Alpha => 2,
            // Feature views (ids, PCA) are not shown by the viewport yet: fall back to colour.
            Mode::Ids | Mode::Pca | Mode::Uncertainty => 0,
        };
        gpu.queue.write_buffer(&self.params, 0, bytemuck::cast_slice(&[w, h, mode_id, 0]));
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
            pass.set_pipeline(&self.present);
            pass.dispatch_workgroups(groups.0, groups.1, groups.2);
        }
        gpu.queue.submit([encoder.finish()]);
    }
}

/// Reads an rgba8 texture back (tests, screenshots): `width × height × 4` bytes, rows unpadded.
pub fn read_texture(gpu: &GpuContext, texture: &wgpu::Texture) -> Result<Vec<u8>, GpuError> {
    let (w, h) = (texture.width(), texture.height());
    let row = (w * 4).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
    let staging = gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("texture readback"),
        size: (row * h) as u64,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    encoder.copy_texture_to_buffer(
        texture.as_image_copy(),
        wgpu::TexelCopyBufferInfo { buffer: &staging, layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row), rows_per_image: Some(h) } },
        texture.size(),
    );
    let bytes = crate::gpu::kernel::read_buffers(gpu, encoder, &[(&staging, (row * h) as u64)])?;
    let padded = &bytes[0];
    Ok((0..h as usize).flat_map(|y| padded[y * row as usize..y * row as usize + w as usize * 4].iter().copied()).collect())
}
