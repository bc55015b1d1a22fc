//! The viewer's state and per-frame logic, independent of the window system: `eframe` drives it
//! on screen, `offscreen::Harness` drives it for screenshots and tests.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::sync::Arc;
use std::time::Duration;

use eframe::egui;

use super::panels;
use super::recent::RecentFiles;
use super::training_thread::{Command, Loaded, Message, RunState, Snapshot, Source, Stats, TrainingHandle};
use super::viewer::{frame_scene, CameraMode, ViewerCamera};
use super::viewport::{FrameInfo, RenderRequest, SharedRenderer, Viewport};
use crate::cli::render::Mode;
use crate::gpu::GpuContext;
use crate::render::RenderSettings;
use crate::scene::{Camera, LoadOptions};
use crate::train::{ImageView, TrainConfig, ViewMetrics};

/// How scenes opened from the File menu are trained, and how the viewer starts.
#[derive(Clone, Debug)]
pub struct AppOptions {
    pub load: LoadOptions,
    pub config: TrainConfig,
    /// Start training as soon as a scene is loaded.
    pub autostart: bool,
    /// Test-view PSNR every this many iterations (0 = never).
    pub eval_every: u32,
    /// Longer side of the viewport render in free-camera mode, in pixels.
    pub max_side: u32,
    pub mode: Mode,
}

impl Default for AppOptions {
    fn default() -> Self {
        AppOptions { load: LoadOptions::default(), config: TrainConfig::default(), autostart: true, eval_every: 200, max_side: 512, mode: Mode::Rgb }
    }
}

/// How long after the last camera motion the viewport renders at half resolution.
const INTERACTIVE_SECONDS: f64 = 0.3;

/// Longest delay between a training message and the UI frame that shows it.
const TRAINING_REPAINT: Duration = Duration::from_millis(250);

/// A training or test view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ViewRef {
    pub test: bool,
    pub index: usize,
}

/// File dialogs the menus open (on their own thread, so the viewport keeps drawing).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pick {
    OpenScene,
    OpenPly,
    OpenRun,
    SaveRun,
    ExportPly,
}

/// Something the user must confirm before work is lost.
#[derive(Clone, Debug)]
pub enum Confirm {
    Quit,
    Open(Source),
}

/// Everything about the one thing that is open.
pub struct Session {
    pub source: Source,
    training: TrainingHandle,
    pub viewport: Viewport,
    pub loaded: Option<Arc<Loaded>>,
    pub state: RunState,
    pub stats: Option<Stats>,
    /// (iteration, loss) and (iteration, training-view PSNR) of every step.
    pub loss_history: Vec<[f64; 2]>,
    pub psnr_history: Vec<[f64; 2]>,
    /// (iteration, mean test PSNR).
    pub test_psnr: Vec<[f64; 2]>,
    pub last_eval: Option<(u32, ViewMetrics)>,
    pub snapshot: Option<Snapshot>,
    pub camera: Option<ViewerCamera>,
    pub snapped: Option<ViewRef>,
    /// The view shown in the camera panel (snapped or not).
    pub selected: ViewRef,
    /// Model changed since the last save or export.
    pub unsaved: bool,
    pub target_iterations: u32,
    /// egui time of the last camera motion (interactive resolution).
    last_motion: Option<f64>,
    gt_textures: HashMap<ViewRef, egui::TextureHandle>,
}

impl Session {
    pub fn send(&self, command: Command) {
        self.training.send(command);
    }

    /// Changes the iteration count of the run (not below the iterations already done).
    pub fn set_iterations(&mut self, n: u32) {
        self.target_iterations = n.max(self.iteration()).max(1);
        self.send(Command::SetIterations(n));
    }

    pub fn iteration(&self) -> u32 {
        self.stats.map(|s| s.iteration).or(self.snapshot.as_ref().map(|s| s.iteration)).unwrap_or(0)
    }

    pub fn views(&self, test: bool) -> &[ImageView] {
        match &self.loaded {
            Some(l) if test => &l.test,
            Some(l) => &l.train,
            None => &[],
        }
    }

    pub fn view(&self, r: ViewRef) -> Option<&ImageView> {
        self.views(r.test).get(r.index)
    }

    /// Training is running or paused with results that no file holds.
    pub fn has_unsaved_work(&self) -> bool {
        self.source.trains() && self.unsaved && matches!(self.state, RunState::Running | RunState::Paused | RunState::Finished | RunState::Stopped)
    }

    /// Snaps the viewport to a training or test camera.
    pub fn snap_to(&mut self, r: ViewRef) {
        if self.view(r).is_some() {
            self.selected = r;
            self.snapped = Some(r);
        }
    }

    /// Leaves a snapped camera for the free camera at the same pose.
    pub fn unsnap(&mut self) {
        let Some(r) = self.snapped.take() else { return };
        let Some(view) = self.view(r).map(|v| v.camera.clone()) else { return };
        if let Some(cam) = self.camera.as_mut() {
            let focus = cam.home.target.distance(view.center());
            cam.set_pose(&view, focus);
        }
    }

    pub fn reset_view(&mut self) {
        self.snapped = None;
        if let Some(cam) = self.camera.as_mut() {
            cam.reset();
        }
    }

    fn ground_truth(&mut self, ctx: &egui::Context, r: ViewRef) -> Option<egui::TextureHandle> {
        if let Some(t) = self.gt_textures.get(&r) {
            return Some(t.clone());
        }
        let view = self.view(r)?;
        let img = &view.image;
        let rgb: Vec<u8> = img.data.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8).collect();
        let color = egui::ColorImage::from_rgb([img.width as usize, img.height as usize], &rgb);
        let handle = ctx.load_texture(format!("gt-{}-{}", r.test, r.index), color, egui::TextureOptions::LINEAR);
        self.gt_textures.insert(r, handle.clone());
        Some(handle)
    }
}

pub struct ViewerApp {
    gpu: GpuContext,
    renderer: SharedRenderer,
    egui_ctx: egui::Context,
    pub options: AppOptions,
    pub session: Option<Session>,
    pub recent: RecentFiles,
    /// Status line; `true` marks an error.
    pub status: (String, bool),
    /// An error the user has to acknowledge.
    pub error_popup: Option<String>,
    pub confirm: Option<Confirm>,
    dialog: Option<Receiver<(Pick, Option<PathBuf>)>>,
    quit_confirmed: bool,
}

impl ViewerApp {
    pub fn new(gpu: &GpuContext, renderer: SharedRenderer, egui_ctx: &egui::Context, options: AppOptions, recent: RecentFiles) -> ViewerApp {
        ViewerApp {
            gpu: gpu.clone(),
            renderer,
            egui_ctx: egui_ctx.clone(),
            options,
            session: None,
            recent,
            status: (format!("GPU: {}", gpu.describe()), false),
            error_popup: None,
            confirm: None,
            dialog: None,
            quit_confirmed: false,
        }
    }

    pub fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    /// Opens a scene (trains it) or a model (shows it), replacing what was open. Asks first when
    /// that would discard training results.
    pub fn open(&mut self, source: Source) {
        if self.session.as_ref().is_some_and(|s| s.has_unsaved_work()) {
            self.confirm = Some(Confirm::Open(source));
            return;
        }
        self.open_now(source);
    }

    fn open_now(&mut self, source: Source) {
        // Dropping the old session ends its threads first.
        self.session = None;
        if let Some(msg) = self.recent.push(source.path()) {
            self.status = (msg, true);
        }
        // Training reports every step: coalesce those into at most ~4 UI frames a second, since
        // on a CPU GPU each UI frame costs as much as rendering part of a training step.
        let ctx = self.egui_ctx.clone();
        let wake_training: Arc<dyn Fn() + Send + Sync> = Arc::new(move || ctx.request_repaint_after(TRAINING_REPAINT));
        let ctx = self.egui_ctx.clone();
        let wake: Arc<dyn Fn() + Send + Sync> = Arc::new(move || ctx.request_repaint());
        let training = TrainingHandle::spawn(&self.gpu, source.clone(), self.options.eval_every, wake_training);
        if source.trains() && self.options.autostart {
            training.send(Command::Start);
        }
        let target_iterations = match &source {
            Source::Scene { config, .. } => config.iterations,
            Source::Model { .. } => 0,
        };
        self.status = (format!("opening {}", source.path().display()), false);
        self.session = Some(Session {
            source,
            training,
            viewport: Viewport::new(&self.gpu, self.renderer.clone(), wake),
            loaded: None,
            state: RunState::Loading,
            stats: None,
            loss_history: Vec::new(),
            psnr_history: Vec::new(),
            test_psnr: Vec::new(),
            last_eval: None,
            snapshot: None,
            camera: None,
            snapped: None,
            selected: ViewRef { test: false, index: 0 },
            unsaved: false,
            target_iterations,
            last_motion: None,
            gt_textures: HashMap::new(),
        });
    }

    /// A scene folder with the options the app was started with.
    pub fn scene_source(&self, path: PathBuf) -> Source {
        Source::Scene { path, options: self.options.load.clone(), config: Box::new(self.options.config.clone()) }
    }

    pub fn send(&self, command: Command) {
        if let Some(s) = &self.session {
            s.send(command);
        }
    }

    pub fn viewport_info(&self) -> Option<FrameInfo> {
        self.session.as_ref().map(|s| s.viewport.info())
    }

    /// Screenshots and tests: waits until the viewport shows the newest model and camera.
    pub fn wait_for_viewport(&self, timeout: Duration) -> Option<FrameInfo> {
        self.session.as_ref().map(|s| s.viewport.wait_until_current(timeout))
    }

    fn error(&mut self, message: String) {
        self.status = (message.lines().next().unwrap_or_default().to_string(), true);
        self.error_popup = Some(message);
    }

    /// Applies every message from the training thread.
    fn pump(&mut self) {
        let Some(session) = self.session.as_mut() else { return };
        let mut errors = Vec::new();
        for message in session.training.drain() {
            match message {
                Message::Loaded(loaded) => {
                    if session.source.trains() {
                        session.target_iterations = loaded.iterations;
                    }
                    if loaded.train.is_empty() && !loaded.test.is_empty() {
                        session.selected = ViewRef { test: true, index: 0 };
                    }
                    errors.push((format!("opened {}: {} training and {} test views", loaded.name, loaded.train.len(), loaded.test.len()), false));
                    // Warnings last: the status line keeps the last message.
                    for w in &loaded.warnings {
                        errors.push((format!("warning: {w}"), false));
                    }
                    session.loaded = Some(loaded);
                }
                Message::State(state) => {
                    session.state = state;
                    session.viewport.share_gpu(state == RunState::Running);
                }
                Message::Stats(stats) => {
                    session.loss_history.push([stats.iteration as f64, stats.loss]);
                    session.psnr_history.push([stats.iteration as f64, stats.psnr]);
                    session.stats = Some(stats);
                    session.unsaved = true;
                }
                Message::Snapshot(snapshot) => {
                    if session.camera.is_none() {
                        let cams: Vec<Camera> = session.views(false).iter().chain(session.views(true)).map(|v| v.camera.clone()).collect();
                        let means: Vec<[f32; 3]> = snapshot.params.groups[0].chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
                        session.camera = Some(ViewerCamera::new(frame_scene(&cams, &means)));
                    }
                    session.viewport.set_model(snapshot.params.clone());
                    session.snapshot = Some(snapshot);
                }
                Message::Eval { iteration, metrics } => {
                    session.test_psnr.push([iteration as f64, metrics.psnr]);
                    session.last_eval = Some((iteration, metrics));
                }
                Message::Saved(path) => {
                    session.unsaved = false;
                    errors.push((format!("saved {}", path.display()), false));
                }
                Message::Error(e) => errors.push((e, true)),
                Message::Finished { iteration } => errors.push((format!("training finished at iteration {iteration}"), false)),
            }
        }
        for (text, is_error) in errors {
            if is_error {
                self.error(text);
            } else {
                self.status = (text, false);
            }
        }
    }

    /// Draws one frame.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        self.pump();
        self.poll_dialog();
        self.handle_close(ui.ctx());

        if let Some(action) = panels::menu_bar(ui, self) {
            self.apply(action);
        }
        panels::status_bar(ui, self);
        if let Some(session) = self.session.as_mut() {
            let actions = panels::training_panel(ui, session);
            for a in actions {
                self.apply(a);
            }
        }
        if let Some(session) = self.session.as_mut() {
            panels::camera_panel(ui, session, &mut self.options);
        }
        egui::CentralPanel::default().show(ui, |ui| self.viewport_ui(ui));
        self.modals(ui.ctx());
        if let Some(err) = self.session.as_ref().and_then(|s| s.viewport.info().error) {
            self.status = (err, true);
        }
    }

    fn viewport_ui(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        let mode = self.options.mode;
        let max_side = self.options.max_side;
        let Some(session) = self.session.as_mut() else {
            ui.centered_and_justified(|ui| ui.label("File ▸ Open a scene folder, a run folder or a PLY file"));
            return;
        };
        let (Some(snapshot), Some(_)) = (session.snapshot.as_ref(), session.camera.as_ref()) else {
            let text = match session.state {
                RunState::Failed => "could not open this: see the error",
                _ => "loading…",
            };
            ui.centered_and_justified(|ui| ui.label(text));
            return;
        };
        let settings = RenderSettings { background: snapshot.background, sh_degree: snapshot.sh_degree, feature_geometry: false };
        let avail = ui.available_rect_before_wrap();
        let response = ui.allocate_rect(avail, egui::Sense::click_and_drag());
        let now = ui.input(|i| i.time);

        // Input first, so this frame's request already has the new camera. Render pixels per
        // point: of the photo-sized render when snapped, else of the free-camera render.
        let snapped_size = session.snapped.and_then(|r| session.view(r)).map(|v| (v.camera.width, v.camera.height));
        let free_size = |side: u32| {
            let px = avail.size() * ctx.pixels_per_point();
            let scale = (side as f32 / px.x.max(px.y)).min(1.0);
            (((px.x * scale) as u32).max(16), ((px.y * scale) as u32).max(16))
        };
        let (_, input_h) = snapped_size.unwrap_or_else(|| free_size(max_side));
        let input_rect = match snapped_size {
            Some((w, h)) => fit(left_half(avail), w as f32 / h.max(1) as f32),
            None => avail,
        };
        if camera_input(ui, &response, session, input_h, input_h as f32 / input_rect.height().max(1.0)) {
            session.last_motion = Some(now);
            // Come back for the full-resolution frame once the motion stops.
            ctx.request_repaint_after(Duration::from_secs_f64(INTERACTIVE_SECONDS + 0.02));
        }

        // With a snapped camera: the render at the photo's resolution, the photo beside it.
        let snapped = session.snapped.and_then(|r| session.view(r).map(|v| (r, v.camera.clone())));
        let (camera, render_rect, gt_rect) = match &snapped {
            Some((_, cam)) => {
                let half = left_half(avail);
                let aspect = cam.width as f32 / cam.height.max(1) as f32;
                (cam.clone(), fit(half, aspect), Some(fit(half.translate(egui::vec2(half.width(), 0.0)), aspect)))
            }
            None => {
                // Half resolution while the camera moves: frames come about twice as often.
                let moving = session.last_motion.is_some_and(|t| now - t < INTERACTIVE_SECONDS);
                let (w, h) = free_size(if moving { (max_side / 2).max(64) } else { max_side });
                let Some(cam) = session.camera.as_ref().map(|c| c.camera(w, h)) else { return };
                (cam, avail, None)
            }
        };
        session.viewport.request(RenderRequest { camera, mode, settings });

        let info = session.viewport.info();
        let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
        if info.frames > 0 {
            let rect = fit(render_rect, info.width as f32 / info.height.max(1) as f32);
            ui.painter().image(session.viewport.texture_id(), rect, uv, egui::Color32::WHITE);
        } else {
            ui.painter().text(render_rect.center(), egui::Align2::CENTER_CENTER, "rendering…", egui::FontId::proportional(16.0), ui.visuals().text_color());
        }
        if let (Some(rect), Some((r, _))) = (gt_rect, snapped) {
            let label = format!("render: iteration {}", session.iteration());
            ui.painter().text(render_rect.left_top() + egui::vec2(4.0, 4.0), egui::Align2::LEFT_TOP, label, egui::FontId::proportional(13.0), egui::Color32::WHITE);
            if let Some(tex) = session.ground_truth(&ctx, r) {
                ui.painter().image(tex.id(), rect, uv, egui::Color32::WHITE);
                let label = format!("photo: {}", session.view(r).map(|v| v.stem.as_str()).unwrap_or(""));
                ui.painter().text(rect.left_top() + egui::vec2(4.0, 4.0), egui::Align2::LEFT_TOP, label, egui::FontId::proportional(13.0), egui::Color32::WHITE);
            }
        }
    }

    fn handle_close(&mut self, ctx: &egui::Context) {
        if !ctx.input(|i| i.viewport().close_requested()) || self.quit_confirmed {
            return;
        }
        if self.session.as_ref().is_some_and(|s| s.has_unsaved_work()) {
            ctx.send_viewport_cmd(egui::ViewportCommand::CancelClose);
            self.confirm = Some(Confirm::Quit);
        }
    }

    fn modals(&mut self, ctx: &egui::Context) {
        if let Some(message) = self.error_popup.clone() {
            let r = egui::Modal::new(egui::Id::unique("unilift error dialog")).show(ctx, |ui| {
                ui.heading("Error");
                ui.label(message);
                ui.button("OK").clicked()
            });
            if r.inner || r.should_close() {
                self.error_popup = None;
            }
        }
        let Some(confirm) = self.confirm.clone() else { return };
        let question = match &confirm {
            Confirm::Quit => "Quit and discard the training results that are not saved?",
            Confirm::Open(_) => "Open another file and discard the training results that are not saved?",
        };
        let mut answer = None;
        let r = egui::Modal::new(egui::Id::unique("unilift confirm dialog")).show(ctx, |ui| {
            ui.heading("Unsaved training");
            ui.label(question);
            ui.horizontal(|ui| {
                if ui.button("Discard").clicked() {
                    answer = Some(true);
                }
                if ui.button("Save run…").clicked() {
                    answer = Some(false);
                    self.pick(Pick::SaveRun);
                }
                if ui.button("Cancel").clicked() {
                    answer = Some(false);
                }
            });
        });
        if r.should_close() && answer.is_none() {
            answer = Some(false);
        }
        match answer {
            Some(true) => {
                self.confirm = None;
                match confirm {
                    Confirm::Quit => {
                        self.quit_confirmed = true;
                        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
                    }
                    Confirm::Open(source) => self.open_now(source),
                }
            }
            Some(false) => self.confirm = None,
            None => {}
        }
    }

    pub fn apply(&mut self, action: panels::Action) {
        use panels::Action;
        match action {
            Action::Pick(p) => self.pick(p),
            Action::OpenPath(path) => match super::classify(&path, &self.options) {
                Ok(source) => self.open(source),
                Err(e) => self.error(format!("{e:#}")),
            },
            Action::Command(c) => self.send(c),
            Action::Quit => self.egui_ctx.send_viewport_cmd(egui::ViewportCommand::Close),
        }
    }

    /// Opens a native file dialog on a helper thread; the answer arrives in `poll_dialog`.
    fn pick(&mut self, pick: Pick) {
        if self.dialog.is_some() {
            return;
        }
        let (tx, rx) = std::sync::mpsc::channel();
        let ctx = self.egui_ctx.clone();
        let ask = move || {
            let d = rfd::FileDialog::new();
            let path = match pick {
                Pick::OpenScene => d.set_title("Open a scene folder").pick_folder(),
                Pick::OpenRun => d.set_title("Open a run folder").pick_folder(),
                Pick::OpenPly => d.set_title("Open a PLY model").add_filter("PLY", &["ply"]).pick_file(),
                Pick::SaveRun => d.set_title("Save the run into a folder").pick_folder(),
                Pick::ExportPly => d.set_title("Export PLY").add_filter("PLY", &["ply"]).set_file_name("point_cloud.ply").save_file(),
            };
            let _ = tx.send((pick, path));
            ctx.request_repaint();
        };
        // macOS dialogs must run on the main thread (they block the UI there); elsewhere a
        // helper thread keeps the viewport drawing while the dialog is open.
        if cfg!(target_os = "macos") {
            ask();
            self.dialog = Some(rx);
            return;
        }
        match std::thread::Builder::new().name("unilift-file-dialog".into()).spawn(ask) {
            Ok(_) => self.dialog = Some(rx),
            Err(e) => self.error(format!("could not open a file dialog: {e}")),
        }
    }

    fn poll_dialog(&mut self) {
        let Some(rx) = &self.dialog else { return };
        let (pick, path) = match rx.try_recv() {
            Ok(answer) => answer,
            Err(std::sync::mpsc::TryRecvError::Empty) => return,
            Err(std::sync::mpsc::TryRecvError::Disconnected) => (Pick::OpenScene, None),
        };
        self.dialog = None;
        let Some(path) = path else {
            self.status = (
                "no file chosen (if no dialog appeared, this desktop has no file-dialog service: pass the path instead, `unilift view PATH`)".into(),
                false,
            );
            return;
        };
        match pick {
            Pick::OpenScene => self.open(self.scene_source(path)),
            Pick::OpenRun | Pick::OpenPly => self.open(Source::Model { path }),
            Pick::SaveRun => self.send(Command::Save(path)),
            Pick::ExportPly => self.send(Command::Export(path)),
        }
    }
}

fn left_half(r: egui::Rect) -> egui::Rect {
    egui::Rect::from_min_size(r.min, egui::vec2(r.width() * 0.5, r.height()))
}

/// The largest rect of the given aspect ratio centred in `outer`.
fn fit(outer: egui::Rect, aspect: f32) -> egui::Rect {
    let (w, h) = (outer.width(), outer.height());
    let size = if w / h.max(1e-3) > aspect { egui::vec2(h * aspect, h) } else { egui::vec2(w, w / aspect.max(1e-3)) };
    egui::Rect::from_center_size(outer.center(), size)
}

/// Mouse and keys on the viewport: left drag orbits (looks, in fly mode), right / middle drag or
/// shift + left drag pans, the wheel zooms, WASD / QE fly (shift: faster), R resets.
/// `render_px_per_point` converts mouse motion to pixels of the `render_height`-tall render.
/// Returns whether the camera moved.
fn camera_input(ui: &egui::Ui, response: &egui::Response, session: &mut Session, render_height: u32, render_px_per_point: f32) -> bool {
    // `Response` methods read the input state themselves: calling them inside `ui.input` would
    // nest the context's read lock, which deadlocks as soon as another thread waits to write
    // (`request_repaint` from the render thread).
    let drag = response.drag_delta();
    let hovered = response.hovered();
    let (primary, pan_button, shift, scroll, dt) = ui.input(|i| {
        (
            i.pointer.primary_down(),
            i.pointer.secondary_down() || i.pointer.middle_down(),
            i.modifiers.shift,
            if hovered { i.smooth_scroll_delta.y } else { 0.0 },
            i.stable_dt.min(0.1),
        )
    });
    let keys_allowed = hovered && !ui.ctx().egui_wants_keyboard_input();
    let key = |k: egui::Key| keys_allowed && ui.input(|i| i.key_down(k));
    let mut fly = glam::Vec3::ZERO;
    for (k, v) in [
        (egui::Key::W, glam::Vec3::Z),
        (egui::Key::S, -glam::Vec3::Z),
        (egui::Key::D, glam::Vec3::X),
        (egui::Key::A, -glam::Vec3::X),
        (egui::Key::E, -glam::Vec3::Y),
        (egui::Key::Q, glam::Vec3::Y),
    ] {
        if key(k) {
            fly += v;
        }
    }
    if keys_allowed && ui.input(|i| i.key_pressed(egui::Key::R)) {
        session.reset_view();
        return true;
    }
    let moved = drag != egui::Vec2::ZERO || scroll != 0.0 || fly != glam::Vec3::ZERO;
    if !moved {
        return false;
    }
    session.unsnap();
    let Some(cam) = session.camera.as_mut() else { return false };
    if drag != egui::Vec2::ZERO {
        if pan_button || (primary && shift) {
            // In render pixels, so the point under the cursor follows it.
            cam.pan(drag.x * render_px_per_point, drag.y * render_px_per_point, render_height);
        } else {
            cam.rotate(drag.x, drag.y);
        }
    }
    if scroll != 0.0 {
        cam.zoom(scroll);
    }
    if fly != glam::Vec3::ZERO {
        let speed = if shift { 2.0 } else { 0.5 };
        cam.fly(fly, speed * dt);
        // Keys held down: keep frames coming without input events.
        ui.ctx().request_repaint();
    }
    if cam.mode == CameraMode::Fly && scroll != 0.0 {
        ui.ctx().request_repaint();
    }
    true
}
