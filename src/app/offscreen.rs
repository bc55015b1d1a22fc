//! The viewer without a window: drives `ViewerApp` frame by frame with synthetic input and paints
//! egui into an offscreen texture with egui-wgpu, on the same device that trains and rasterizes.
//! Screenshots (`unilift screenshot`) and the app's tests run through it.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use eframe::egui;
use eframe::egui_wgpu;

use super::recent::RecentFiles;
use super::viewport::{read_texture, SharedRenderer};
use super::window::{AppOptions, ViewerApp};
use crate::gpu::GpuContext;

const TARGET_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

pub struct Harness {
    pub egui: egui::Context,
    pub app: ViewerApp,
    gpu: GpuContext,
    renderer: SharedRenderer,
    size: [u32; 2],
    time: f64,
    last_output: Option<egui::FullOutput>,
    pending_free: Vec<egui::TextureId>,
}

impl Harness {
    /// A `width × height` pixel "window" (1 pixel per point). Recent files are not persisted.
    pub fn new(gpu: &GpuContext, width: u32, height: u32, options: AppOptions) -> Harness {
        let renderer = egui_wgpu::Renderer::new(&gpu.device, TARGET_FORMAT, egui_wgpu::RendererOptions { dithering: false, ..Default::default() });
        let renderer: SharedRenderer = Arc::new(egui::mutex::RwLock::new(renderer));
        let egui = egui::Context::default();
        let app = ViewerApp::new(gpu, &renderer, TARGET_FORMAT, &egui, options, RecentFiles::in_memory());
        Harness { egui, app, gpu: gpu.clone(), renderer, size: [width.max(64), height.max(64)], time: 0.0, last_output: None, pending_free: Vec::new() }
    }

    /// Runs one frame with the given input events (1/30 s later than the last).
    pub fn step_with(&mut self, events: Vec<egui::Event>) {
        self.frame(events, Vec::new());
    }

    /// Runs one frame in which the window system asks to close the window (the title bar's
    /// close button); returns whether the app cancelled the close.
    pub fn request_close(&mut self) -> bool {
        self.frame(Vec::new(), vec![egui::ViewportEvent::Close]);
        let cancelled = |o: &egui::FullOutput| {
            o.viewport_output.get(&egui::ViewportId::ROOT).is_some_and(|v| v.commands.contains(&egui::ViewportCommand::CancelClose))
        };
        self.last_output.as_ref().is_some_and(cancelled)
    }

    fn frame(&mut self, events: Vec<egui::Event>, viewport_events: Vec<egui::ViewportEvent>) {
        let dt = 1.0 / 30.0;
        self.time += dt as f64;
        // Held modifiers as a window system reports them: those of this frame's button and key
        // events (so a shift-click or Ctrl+Z in a test is what the app sees).
        let modifiers = events
            .iter()
            .find_map(|e| match e {
                egui::Event::PointerButton { modifiers, .. } | egui::Event::Key { modifiers, .. } => Some(*modifiers),
                _ => None,
            })
            .unwrap_or_default();
        let mut events = events;
        events.insert(0, egui::Event::ModifiersChanged(modifiers));
        let mut input = egui::RawInput {
            screen_rect: Some(egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(self.size[0] as f32, self.size[1] as f32))),
            time: Some(self.time),
            predicted_dt: dt,
            events,
            focused: true,
            max_texture_side: Some(self.gpu.limits.max_texture_dimension_2d as usize),
            ..Default::default()
        };
        let root = input.viewports.entry(egui::ViewportId::ROOT).or_default();
        root.native_pixels_per_point = Some(1.0);
        root.events = viewport_events;
        // Textures the previous frame released are no longer drawn: free them now.
        {
            let mut r = self.renderer.write();
            for id in self.pending_free.drain(..) {
                r.free_texture(&id);
            }
        }
        let app = &mut self.app;
        let mut output = self.egui.run_ui(input, |ui| app.ui(ui));
        self.apply_textures(&mut output.textures_delta);
        self.last_output = Some(output);
    }

    pub fn step(&mut self) {
        self.step_with(Vec::new());
    }

    /// Steps frames (pausing `interval` between them, so background threads run) until `done`
    /// holds or `timeout` passes; returns whether `done` held.
    pub fn run_until(&mut self, timeout: Duration, interval: Duration, mut done: impl FnMut(&ViewerApp) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            self.step();
            if done(&self.app) {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(interval);
        }
    }

    /// Waits until the viewport shows the newest model and camera, then runs two more frames so
    /// the UI reflects it (sizes, status line).
    pub fn settle(&mut self, timeout: Duration) {
        self.step();
        self.app.wait_for_viewport(timeout);
        self.step();
        self.app.wait_for_viewport(timeout);
        self.step();
    }

    /// Uploads new textures now; frees wait for the next frame (this one may still draw them).
    fn apply_textures(&mut self, delta: &mut egui::TexturesDelta) {
        let mut r = self.renderer.write();
        for (id, images) in delta.set.drain() {
            for image in images {
                r.update_texture(&self.gpu.device, &self.gpu.queue, id, &image);
            }
        }
        self.pending_free.extend(delta.free.drain());
    }

    /// Paints the last frame: RGBA8 pixels, `width × height`.
    pub fn render(&mut self) -> anyhow::Result<image::RgbaImage> {
        let output = self.last_output.as_ref().context("no frame to render: call step first")?;
        let [width, height] = self.size;
        let primitives = self.egui.tessellate(output.shapes.clone(), output.pixels_per_point);
        let screen = egui_wgpu::ScreenDescriptor { size_in_pixels: [width, height], pixels_per_point: output.pixels_per_point };
        let target = self.gpu.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("offscreen ui"),
            size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: TARGET_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = target.create_view(&Default::default());
        // As eframe clears a window: to the app's clear colour (the panels draw no fill).
        let [r, g, b, a] = super::panels::clear_color(&self.egui.global_style().visuals).map(f64::from);
        let clear = wgpu::Color { r, g, b, a };
        let mut encoder = self.gpu.device.create_command_encoder(&Default::default());
        {
            let mut renderer = self.renderer.write();
            let user = renderer.update_buffers(&self.gpu.device, &self.gpu.queue, &mut encoder, &primitives, &screen);
            {
                let mut pass = encoder
                    .begin_render_pass(&wgpu::RenderPassDescriptor {
                        label: Some("offscreen ui"),
                        color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                            view: &view,
                            resolve_target: None,
                            ops: wgpu::Operations { load: wgpu::LoadOp::Clear(clear), store: wgpu::StoreOp::Store },
                            depth_slice: None,
                        })],
                        ..Default::default()
                    })
                    .forget_lifetime();
                renderer.render(&mut pass, &primitives, &screen);
            }
            self.gpu.queue.submit(user.into_iter().chain(std::iter::once(encoder.finish())));
        }
        let pixels = read_texture(&self.gpu, &target)?;
        image::RgbaImage::from_raw(width, height, pixels).context("offscreen frame has the wrong size")
    }

    /// The viewport's own texture (the 3D render alone), RGBA8.
    pub fn viewport_pixels(&self) -> anyhow::Result<image::RgbaImage> {
        let info = self.app.viewport_info().context("nothing is open")?;
        let texture = info.texture.context("the viewport has not rendered yet")?;
        let pixels = read_texture(&self.gpu, &texture)?;
        image::RgbaImage::from_raw(texture.width(), texture.height(), pixels).context("viewport texture has the wrong size")
    }
}
