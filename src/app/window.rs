//! The viewer's state and per-frame logic, independent of the window system: `eframe` drives it
//! on screen, `offscreen::Harness` drives it for screenshots and tests.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use eframe::egui;

use super::editor::{ClickMode, Editor, ObjectLabels};
use super::panels;
use super::recent::RecentFiles;
use super::termination::{Phase, Termination};
use super::training_thread::{Command, Loaded, Message, RunState, Snapshot, Source, Stats, TrainingHandle};
use super::viewer::{frame_scene, CameraMode, ViewerCamera};
use super::viewport::{FeatureView, FrameInfo, Picked, RenderRequest, SharedRenderer, Viewport};
use crate::cli::render::Mode;
use crate::gpu::GpuContext;
use crate::render::RenderSettings;
use crate::scene::{Camera, LoadOptions, MaskLevel};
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
    /// Training waits while the camera moves if the GPU cannot do a frame and a step in 100 ms.
    pub yield_training: bool,
    /// Edits of clouds with at least this many Gaussians run on a helper thread (each copies the
    /// cloud: about 0.2 s per million Gaussians), so the window keeps drawing meanwhile.
    pub background_edits_from: usize,
}

impl Default for AppOptions {
    fn default() -> Self {
        // The codebook terms on 16k sampled pixels per view instead of all: the viewer trains
        // interactively on slow (CPU) GPUs; `unilift train` keeps the released default (all).
        let config = TrainConfig { codebook_pixels: APP_CODEBOOK_PIXELS, ..TrainConfig::default() };
        AppOptions {
            load: LoadOptions::default(),
            config,
            autostart: true,
            eval_every: 200,
            max_side: 512,
            mode: Mode::Rgb,
            yield_training: true,
            background_edits_from: 250_000,
        }
    }
}

/// `TrainConfig::codebook_pixels` of scenes the viewer trains.
pub const APP_CODEBOOK_PIXELS: usize = 16384;

/// While the camera moves, one frame in this many sorts the Gaussians by depth and evaluates their
/// view-dependent colours; the others blend in the last sorted order with those colours
/// (`RenderSettings::reuse_sorted_frame`), which lag the camera by at most this many frames less
/// one. The frame after the motion stops is exact.
const MOVING_FRAMES_PER_DEPTH_SORT: u32 = 3;

/// How long after the last camera motion counts as moving (interactive frames).
const INTERACTIVE_SECONDS: f64 = 0.3;

/// A frame time that still feels interactive (10 fps). While the camera moves: training waits
/// if a frame plus a step would not fit in it, and the view renders at half resolution if a
/// full-resolution frame alone does not.
const INTERACTIVE_FRAME_MS: f64 = 100.0;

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
    Export(ExportKind),
}

/// What File ▸ Export writes from the editor (atomically, on a helper thread). The file name's
/// extension picks the format (`crate::model::ModelFormat`): PLY keeps features and ids, SPZ,
/// SOG and `.splat` do not.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportKind {
    /// The edited scene: standard properties, features (`obj_dc_*`) and `instance_id*`.
    Scene,
    /// The selected Gaussians alone, with features and ids.
    Selection,
    /// The edited scene with the standard 3DGS properties only.
    Clean,
    /// The edited scene as compressed SPZ, SOG or `.splat`, for web viewers (not a save: it keeps
    /// no features or ids).
    Compact,
}

/// An export being written on its helper thread.
struct PendingExport {
    kind: ExportKind,
    /// The editor serial and cloud generation it wrote, and the object names.
    serial: u64,
    generation: u64,
    names: crate::edit::names::ObjectNames,
    written: Receiver<Result<PathBuf, String>>,
}

/// A click or an edit waiting its turn in `Session::queue`.
enum Queued {
    /// A click whose instance id the render thread reads back (`answer` once it has).
    Click { ticket: u64, mode: ClickMode, answer: Option<Picked> },
    Edit(EditAction),
}

/// What the right-hand panel shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SideTab {
    View,
    Edit,
}

/// An editing command (menus, panels, keys). While training runs, it pauses training and waits
/// for the paused model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EditAction {
    Undo,
    Redo,
    Delete,
    Isolate,
    Copy,
    Paste,
    /// Move the selection by the gizmo.
    Transform,
    PlaceOnSurface,
    /// Recolour the selection (to the Edit tab's colour).
    Recolour,
    SelectAll,
    SelectNone,
    Invert,
    GrowSimilar,
    /// Leave the selection's strays out (`Selection::without_strays`).
    DropStrays,
    /// An object-list click: that object alone, added or removed.
    SelectObject(u32, ClickMode),
}

impl EditAction {
    /// Whether the action builds a new cloud (the costly edits; selection changes are cheap).
    fn rebuilds_cloud(self) -> bool {
        matches!(
            self,
            EditAction::Undo | EditAction::Redo | EditAction::Delete | EditAction::Isolate | EditAction::Paste | EditAction::Transform | EditAction::PlaceOnSurface | EditAction::Recolour
        )
    }

    fn label(self) -> &'static str {
        match self {
            EditAction::Undo => "undo",
            EditAction::Redo => "redo",
            EditAction::Delete => "delete",
            EditAction::Isolate => "isolate",
            EditAction::Paste => "paste",
            EditAction::Transform => "move",
            EditAction::PlaceOnSurface => "place on surface",
            EditAction::Recolour => "recolour",
            _ => "edit",
        }
    }
}

/// An edit on a helper thread; it sends the editor back with the status line.
struct BusyEdit {
    label: String,
    done: std::sync::mpsc::Receiver<(Editor, String)>,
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
    /// Smoothed time of a full-resolution free-camera frame, its size, and the viewport's frame
    /// count when it was last updated.
    full_frame: Option<((u32, u32), f64, u64)>,
    /// Training was asked to wait for the viewport (`Command::YieldToViewer`).
    pub yielding: bool,
    gt_textures: HashMap<ViewRef, egui::TextureHandle>,
    /// Beside a snapped render: the view's instance masks (palette colours) instead of the photo.
    pub beside_masks: bool,
    /// A view's masks at a level as a palette image, or why they could not be read.
    mask_textures: HashMap<(ViewRef, MaskLevel), Result<egui::TextureHandle, String>>,
    /// Selection and edits; exists whenever training is not running (see `pump`).
    pub editor: Option<Editor>,
    /// Object names and visibility of the last editor, for the next one.
    labels: ObjectLabels,
    /// The last editor's selection, for the next one (see the `Snapshot` message).
    carried_selection: Option<crate::edit::Selection>,
    /// Level of the feature views and of clicks.
    pub level: MaskLevel,
    /// Clicks and edits waiting their turn (for a click's id, a background edit, an editor),
    /// applied in the order they were made.
    queue: VecDeque<Queued>,
    /// Warnings of the opening itself, shown once the model has loaded (after "opened …").
    open_warnings: Vec<String>,
    /// (editor serial, cloud generation) of the edited model last sent to training
    /// (`ReplaceModel`); `None` while training has the editor's own base.
    handed_over: Option<(u64, u64)>,
    /// The editor's (serial, cloud generation) when Save was sent: the saved run holds it.
    save_sent: Option<(u64, u64)>,
    /// The object names that the model's file (or the last save or scene export) holds.
    saved_names: crate::edit::names::ObjectNames,
    /// An edit running on a helper thread: the editor is away until it sends it back.
    busy: Option<BusyEdit>,
    background_edits_from: usize,
    /// Asks for a UI frame (a background edit finished).
    wake: Arc<dyn Fn() + Send + Sync>,
    /// (editor generation, cloud generation, display generation) the viewport shows.
    shown: Option<(u64, u64, u64)>,
    editor_serial: u64,
    /// Where the viewport image is drawn, in points (clicks map through it).
    pub image_rect: Option<egui::Rect>,
    pub side_tab: SideTab,
    /// The on-canvas gizmo as last drawn, and the handle being dragged.
    pub gizmo_view: Option<super::gizmo::GizmoView>,
    gizmo_drag: Option<super::gizmo::Handle>,
}

impl Session {
    /// Whether this session trains: a scene, or a reopened run with its checkpoint and scene
    /// (a model that is only shown stays `ViewOnly`).
    pub fn trains(&self) -> bool {
        self.source.trains() || !matches!(self.state, RunState::ViewOnly | RunState::Loading | RunState::Failed)
    }

    pub fn send(&mut self, command: Command) {
        // Training starts, resumes or saves the edited model: the edits go first.
        if matches!(command, Command::Start | Command::Resume | Command::Save(_)) && self.trains() {
            if let Some((key, params)) = self.edits_to_hand_over() {
                self.training.send(Command::ReplaceModel(params));
                self.handed_over = Some(key);
            }
            if matches!(command, Command::Save(_)) {
                self.save_sent = self.editor_key();
            }
        }
        self.training.send(command);
    }

    /// (editor serial, cloud generation): which edited model the editor holds.
    fn editor_key(&self) -> Option<(u64, u64)> {
        self.editor.as_ref().map(|e| (self.editor_serial, e.cloud_generation))
    }

    /// The editor's model and its key, when training does not have it yet.
    fn edits_to_hand_over(&self) -> Option<((u64, u64), Arc<crate::render::FlatParams>)> {
        let editor = self.editor.as_ref()?;
        let key = self.editor_key()?;
        // Once edits were handed over, undoing them is a change to hand over too.
        let changed = match self.handed_over {
            Some(handed) => handed != key,
            None => editor.has_edits(),
        };
        changed.then(|| (key, editor.flat()))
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

    /// Training results or edits that no file holds.
    pub fn has_unsaved_work(&self) -> bool {
        let training = self.trains() && self.unsaved && matches!(self.state, RunState::Running | RunState::Paused | RunState::Finished | RunState::Stopped);
        training || self.has_unsaved_edits()
    }

    /// Edits, queued edits or typed object names that no file holds.
    pub fn has_unsaved_edits(&self) -> bool {
        self.has_edited_model() || self.queue.iter().any(|q| matches!(q, Queued::Edit(_))) || self.object_names() != self.saved_names
    }

    /// The editor's model differs from the last one saved (or an edit is running): a new
    /// snapshot must not replace it. Names and visibility carry over to a new editor anyway.
    fn has_edited_model(&self) -> bool {
        self.busy.is_some() || self.editor.as_ref().is_some_and(Editor::is_dirty)
    }

    /// What the edit on the helper thread is doing, while it runs.
    pub fn busy_with(&self) -> Option<&str> {
        self.busy.as_ref().map(|b| b.label.as_str())
    }

    /// Takes the editor back from a finished background edit; its status line.
    fn poll_busy(&mut self) -> Option<String> {
        let answer = match self.busy.as_ref()?.done.try_recv() {
            Ok(answer) => Some(answer),
            Err(std::sync::mpsc::TryRecvError::Empty) => return None,
            Err(std::sync::mpsc::TryRecvError::Disconnected) => None,
        };
        let busy = self.busy.take()?;
        Some(self.finish_edit(&busy.label, answer))
    }

    /// The editor back from a finished background edit, and its status line. Without an answer
    /// the edit panicked and took the editor with it: a fresh one comes from the snapshot.
    fn finish_edit(&mut self, label: &str, answer: Option<(Editor, String)>) -> String {
        match answer {
            Some((editor, line)) => {
                self.editor = Some(editor);
                line
            }
            None => {
                self.shown = None;
                format!("cannot: the {label} failed; the edits since the last save are lost")
            }
        }
    }

    /// Waits for a background edit to finish (for commands that need the edited model now).
    pub fn wait_for_edit(&mut self) -> Option<String> {
        let busy = self.busy.take()?;
        let answer = busy.done.recv().ok();
        Some(self.finish_edit(&busy.label, answer))
    }

    /// Levels with features and codebooks (from the latest snapshot).
    pub fn levels(&self) -> Vec<MaskLevel> {
        self.snapshot.as_ref().and_then(|s| s.segmentation.as_ref()).map(|s| s.levels.clone()).unwrap_or_default()
    }

    /// The chosen level's channels and codebook, for the feature views.
    fn feature_view(&self) -> Option<FeatureView> {
        let seg = self.snapshot.as_ref()?.segmentation.as_ref()?;
        let index = seg.levels.iter().position(|&l| l == self.level)?;
        Some(FeatureView { offset: index * 16, codebook: Arc::new(seg.codebooks.get(index)?.clone()) })
    }

    /// The snapped view's mask at the chosen level (the uncertainty map needs it).
    fn mask_path(&self) -> Option<PathBuf> {
        self.mask_level(self.snapped?).filter(|(l, _)| *l == self.level).map(|(_, p)| p)
    }

    /// The object names typed so far (the editor's, or the last editor's).
    pub fn object_names(&self) -> crate::edit::names::ObjectNames {
        self.editor.as_ref().map_or_else(|| self.labels.names.clone(), |e| e.names.clone())
    }

    /// Ends the editor (keeping its object labels); whether there was one.
    fn drop_editor(&mut self) -> bool {
        match self.editor.take() {
            Some(editor) => {
                self.labels = editor.labels();
                true
            }
            None => false,
        }
    }

    /// Whenever training is not running, the latest snapshot is editable.
    fn ensure_editor(&mut self) {
        if self.editor.is_some() || self.busy.is_some() || matches!(self.state, RunState::Running | RunState::Loading | RunState::Failed) {
            return;
        }
        let Some(snapshot) = self.snapshot.as_ref() else { return };
        // A live snapshot has codebooks but no per-Gaussian ids: wait for the paused one.
        if snapshot.segmentation.as_ref().is_some_and(|s| !s.has_ids()) {
            return;
        }
        let mut editor = Editor::new(snapshot);
        editor.set_level(self.level);
        editor.set_labels(self.labels.clone());
        if let Some(sel) = self.carried_selection.take().filter(|sel| sel.check(editor.cloud().len()).is_ok()) {
            editor.set_selection(sel);
        }
        self.editor = Some(editor);
        self.editor_serial += 1;
        // Its base is training's model (the snapshot), edits handed over before included.
        self.handed_over = None;
        self.shown = None;
    }

    /// A click at render pixel (x, y) of the frame on screen. Training is paused first if it
    /// runs: selection and edits need a fixed model.
    pub fn click_pixel(&mut self, x: u32, y: u32, mode: ClickMode) {
        // Also when the state shown is Paused: it lags the commands, and a Resume sent just
        // before may still be on its way (the click must then pause the run it starts). The
        // training thread ignores a Pause when it is not running.
        if self.trains() {
            self.send(Command::Pause);
        }
        self.side_tab = SideTab::Edit;
        let ticket = self.viewport.pick(x, y);
        self.queue.push_back(Queued::Click { ticket, mode, answer: None });
    }

    /// Clicks not yet applied to the selection.
    pub fn clicks_pending(&self) -> bool {
        self.queue.iter().any(|q| matches!(q, Queued::Click { .. }))
    }

    /// Takes the render thread's answers to clicks and applies what waits in the queue, in
    /// order, as far as it can (a click without its answer yet, a background edit or no editor
    /// stops it); returns status lines.
    fn run_queue(&mut self) -> Vec<String> {
        for p in self.viewport.take_picked() {
            let slot = self.queue.iter_mut().find_map(|q| match q {
                Queued::Click { ticket, answer, .. } if *ticket == p.ticket => Some(answer),
                _ => None,
            });
            if let Some(slot) = slot {
                *slot = Some(p);
            }
        }
        let mut lines = Vec::new();
        while self.busy.is_none() {
            let Some(editor) = self.editor.as_mut() else { break };
            match self.queue.pop_front() {
                Some(Queued::Click { answer: Some(p), mode, .. }) => lines.push(editor.click(&p, mode)),
                Some(Queued::Edit(action)) => lines.push(self.edit_now(action)),
                Some(unanswered) => {
                    self.queue.push_front(unanswered);
                    break;
                }
                None => break,
            }
        }
        lines
    }

    /// Finishes the edit on the helper thread and runs what is queued behind it, for the
    /// commands that need the edited model now (export, resume, save); status lines.
    pub fn settle_edits(&mut self) -> Vec<String> {
        let mut lines = Vec::new();
        loop {
            lines.extend(self.wait_for_edit());
            let before = self.queue.len();
            lines.extend(self.run_queue());
            if self.busy.is_none() && (self.queue.is_empty() || self.queue.len() == before) {
                return lines;
            }
        }
    }

    /// Runs an editing command, or queues it behind earlier clicks and edits; returns a status
    /// line (errors start with "cannot"). Edits that rebuild a large cloud run on a helper
    /// thread (see `AppOptions::background_edits_from`).
    pub fn edit(&mut self, action: EditAction) -> Option<String> {
        // As a click: the state shown lags the commands, and a Resume may be on its way; the
        // edit pauses the run it starts (the training thread ignores a Pause otherwise).
        if self.trains() {
            self.send(Command::Pause);
        }
        if let Some(label) = self.busy_with() {
            let line = format!("waiting for the {label} to finish");
            self.queue.push_back(Queued::Edit(action));
            return Some(line);
        }
        if !self.queue.is_empty() {
            self.queue.push_back(Queued::Edit(action));
            return Some("waiting for the click before it".into());
        }
        if self.editor.is_none() {
            if self.state == RunState::Running {
                self.queue.push_back(Queued::Edit(action));
                return Some("training paused for editing".into());
            }
            return Some("cannot edit: no model yet".into());
        }
        Some(self.edit_now(action))
    }

    fn edit_now(&mut self, action: EditAction) -> String {
        let up = self.camera.as_ref().map(|c| c.home.up).unwrap_or(glam::Vec3::Z);
        if action.rebuilds_cloud() && self.editor.as_ref().is_some_and(|e| e.cloud().len() >= self.background_edits_from) {
            return self.edit_in_background(action, up);
        }
        match self.editor.as_mut() {
            Some(editor) => run_edit(editor, action, up),
            None => "cannot edit: no model yet".into(),
        }
    }

    fn edit_in_background(&mut self, action: EditAction, up: glam::Vec3) -> String {
        let label = action.label().to_string();
        // The editor goes over a channel, so a thread that cannot start leaves it here.
        let (give, take) = std::sync::mpsc::channel::<Editor>();
        let (tx, done) = std::sync::mpsc::channel();
        let wake = self.wake.clone();
        let spawned = std::thread::Builder::new().name("unilift-edit".into()).spawn(move || {
            if let Ok(mut editor) = take.recv() {
                let line = run_edit(&mut editor, action, up);
                let _ = tx.send((editor, line));
                wake();
            }
        });
        if let Err(e) = spawned {
            let editor = self.editor.as_mut().expect("checked by the caller");
            return format!("{} (on the UI thread: {e})", run_edit(editor, action, up));
        }
        let editor = self.editor.take().expect("checked by the caller");
        let _ = give.send(editor);
        self.busy = Some(BusyEdit { label: label.clone(), done });
        format!("{label}…")
    }

    /// Sends the editor's model and overlay to the viewport when they changed.
    fn sync_viewport(&mut self) {
        let Some(editor) = self.editor.as_mut() else { return };
        let key = (self.editor_serial, editor.cloud_generation, editor.display_generation);
        let Some(shown) = self.shown else {
            // A fresh editor shares the snapshot's parameters, which the viewport has.
            self.shown = Some(key);
            if let Some(o) = editor.overlay() {
                self.viewport.set_overlay(Some(Arc::new(o)));
            }
            self.viewport.set_selection(editor.selection_bits().map(Arc::new));
            return;
        };
        if shown == key {
            return;
        }
        if shown.0 != key.0 || shown.1 != key.1 {
            self.viewport.set_model(editor.flat());
        }
        // The selection first: the render thread shows it at once, before the overlay's frame.
        self.viewport.set_selection(editor.selection_bits().map(Arc::new));
        self.viewport.set_overlay(editor.overlay().map(Arc::new));
        self.shown = Some(key);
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

    /// The level whose masks show beside view `r`: the session's level if the view has it, else
    /// the view's first.
    fn mask_level(&self, r: ViewRef) -> Option<(MaskLevel, PathBuf)> {
        let masks = &self.view(r)?.masks;
        masks.iter().find(|(l, _)| *l == self.level).or(masks.first()).cloned()
    }

    /// View `r`'s instance masks as a palette image (the `render --mode ids --colorize`
    /// colours; 0, no mask, black), read from disk once, or why it could not be read.
    pub fn mask_image(&mut self, ctx: &egui::Context, r: ViewRef) -> Option<(MaskLevel, Result<egui::TextureHandle, String>)> {
        let (level, path) = self.mask_level(r)?;
        if let Some(t) = self.mask_textures.get(&(r, level)) {
            return Some((level, t.clone()));
        }
        let (w, h) = self.view(r).map(|v| (v.image.width, v.image.height))?;
        let image = crate::scene::masks::load_mask(&path, w, h).map_err(|e| e.to_string()).map(|ids| {
            let rgb: Vec<u8> = ids.iter().flat_map(|&id| if id == 0 { [0; 3] } else { crate::cli::render::palette(id as u32) }).collect();
            let colour = egui::ColorImage::from_rgb([w as usize, h as usize], &rgb);
            ctx.load_texture(format!("mask-{}-{}-{level:?}", r.test, r.index), colour, egui::TextureOptions::NEAREST)
        });
        self.mask_textures.insert((r, level), image.clone());
        Some((level, image))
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

/// Runs one editing command on the editor; the status line (errors start with "cannot").
fn run_edit(editor: &mut Editor, action: EditAction, up: glam::Vec3) -> String {
    let result = match action {
        EditAction::Undo => editor.undo().map(|t| t.unwrap_or_else(|| "nothing to undo".into())),
        EditAction::Redo => editor.redo().map(|t| t.unwrap_or_else(|| "nothing to redo".into())),
        EditAction::Delete => editor.delete(),
        EditAction::Isolate => editor.isolate(),
        EditAction::Copy => editor.copy(),
        EditAction::Paste => editor.paste(),
        EditAction::Transform => editor.transform_selection(),
        EditAction::PlaceOnSurface => editor.place_on_surface(up),
        EditAction::Recolour => editor.recolour(),
        EditAction::SelectAll => {
            editor.select_all();
            Ok(format!("{} selected", editor.selection.len()))
        }
        EditAction::SelectNone => {
            editor.select_none();
            Ok("selection cleared".into())
        }
        EditAction::Invert => {
            editor.invert();
            Ok(format!("{} selected", editor.selection.len()))
        }
        EditAction::GrowSimilar => editor.grow_similar().map(|_| format!("{} selected", editor.selection.len())),
        EditAction::DropStrays => editor.drop_strays().map(|dropped| format!("{dropped} strays left out, {} selected", editor.selection.len())),
        EditAction::SelectObject(id, mode) => {
            let object = editor.select_ids(id);
            let sel = match mode {
                ClickMode::Replace => object,
                ClickMode::Add => editor.selection.union(&object),
                ClickMode::Remove => editor.selection.subtract(&object),
            };
            editor.set_selection(sel);
            Ok(format!("{} selected", editor.selection.len()))
        }
    };
    result.unwrap_or_else(|e| format!("cannot: {e}"))
}

pub struct ViewerApp {
    gpu: GpuContext,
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
    /// When the file dialog in `dialog` was opened.
    dialog_opened: Option<std::time::Instant>,
    /// The path being typed where the desktop shows no file dialog.
    pub typed_path: Option<TypedPath>,
    /// Exports being written on helper threads: (kind, editor serial, cloud generation, answer).
    exports: Vec<PendingExport>,
    /// The window asked to close while an export was being written: it closes once written.
    close_when_written: bool,
    quit_confirmed: bool,
    /// The quit dialog's "Save run…" or "Export edited PLY…" was chosen: the window closes once
    /// that is written (a cancelled dialog or a failed write keeps it open).
    quit_when_saved: bool,
    /// Set by `end_on_signal`: a termination signal saves the unsaved work, then closes.
    termination: Option<Termination>,
}

/// What one `pump` saw that ending on a signal waits for.
#[derive(Default)]
struct Pumped {
    saved: Vec<PathBuf>,
    failed: bool,
}

impl ViewerApp {
    /// `renderer` paints into `target` textures (the window's surface format or the offscreen one).
    pub fn new(gpu: &GpuContext, renderer: &SharedRenderer, target: wgpu::TextureFormat, egui_ctx: &egui::Context, options: AppOptions, recent: RecentFiles) -> ViewerApp {
        super::frame_blit::FrameBlit::install(&mut renderer.write(), &gpu.device, target);
        ViewerApp {
            gpu: gpu.clone(),
            egui_ctx: egui_ctx.clone(),
            options,
            session: None,
            recent,
            status: (format!("GPU: {}", gpu.describe()), false),
            error_popup: None,
            confirm: None,
            dialog: None,
            dialog_opened: None,
            typed_path: None,
            exports: Vec::new(),
            close_when_written: false,
            quit_confirmed: false,
            quit_when_saved: false,
            termination: None,
        }
    }

    /// From now on `flag` (set by a termination signal) makes the app write its unsaved work,
    /// the run when it trains and the edited model otherwise, into a new folder under `root`,
    /// say where on stderr, and close the window.
    pub fn end_on_signal(&mut self, flag: Arc<AtomicBool>, root: PathBuf) {
        self.termination = Some(Termination::new(flag, root));
    }

    /// A signal was seen and the window was asked to close.
    pub fn is_closing(&self) -> bool {
        self.termination.as_ref().is_some_and(|t| matches!(t.phase, Phase::Closing))
    }

    fn check_termination(&mut self, ctx: &egui::Context, pumped: &Pumped) {
        let Some(t) = self.termination.as_ref().filter(|t| t.signalled()) else { return };
        let message = match &t.phase {
            Phase::Closing => return,
            Phase::Watching => match self.begin_saving_on_signal() {
                Some(message) => message,
                None => return,
            },
            Phase::Saving { dir, since, export } => {
                let done = if *export { !self.exporting() } else { pumped.saved.contains(dir) || pumped.failed };
                if done && self.status.1 {
                    format!("saving the unsaved work into {} failed: {}", dir.display(), self.status.0)
                } else if done {
                    format!("the unsaved work is in {} (open it with `unilift view {}`)", dir.display(), dir.display())
                } else if since.elapsed() > super::termination::SAVE_DEADLINE {
                    format!("the save into {} did not finish in {} s", dir.display(), super::termination::SAVE_DEADLINE.as_secs())
                } else {
                    return;
                }
            }
        };
        eprintln!("unilift: ended by a signal; {message}");
        if let Some(t) = self.termination.as_mut() {
            t.phase = Phase::Closing;
        }
        self.quit_confirmed = true;
        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
    }

    /// Starts writing the unsaved work; the message to close with now when there is none (or
    /// it cannot be written).
    fn begin_saving_on_signal(&mut self) -> Option<String> {
        let root = self.termination.as_ref()?.root.clone();
        let session = self.session.as_mut().filter(|s| s.has_unsaved_work());
        let Some(session) = session else { return Some("nothing was unsaved".into()) };
        let unix_seconds = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let dir = super::termination::recovery_folder(&root, session.source.path(), unix_seconds);
        // A training session saves a run (with its edits handed over); a model only shown
        // exports the edited scene.
        let export = !(session.trains() && session.state != RunState::Failed);
        eprintln!("unilift: ended by a signal; saving the unsaved work into {} (a second signal quits without it)", dir.display());
        if export {
            if let Err(e) = crate::cli::create_dir_all(&dir) {
                return Some(format!("could not create {}: {e:#}", dir.display()));
            }
            self.export(ExportKind::Scene, dir.join("edited.ply"));
        } else {
            session.send(Command::Save(dir.clone()));
        }
        if let Some(t) = self.termination.as_mut() {
            t.phase = Phase::Saving { dir, since: std::time::Instant::now(), export };
        }
        None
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
        let mut open_warnings = Vec::new();
        let names = match &source {
            Source::Model { path } => crate::edit::names::read_names(path).unwrap_or_else(|e| {
                open_warnings.push(format!("object names not loaded: {e}"));
                Default::default()
            }),
            Source::Scene { .. } => Default::default(),
        };
        self.session = Some(Session {
            source,
            training,
            viewport: Viewport::new(&self.gpu, wake.clone()),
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
            full_frame: None,
            yielding: false,
            gt_textures: HashMap::new(),
            beside_masks: false,
            mask_textures: HashMap::new(),
            editor: None,
            labels: ObjectLabels { names: names.clone(), hidden: Default::default() },
            level: MaskLevel::Object,
            queue: VecDeque::new(),
            open_warnings,
            carried_selection: None,
            handed_over: None,
            save_sent: None,
            saved_names: names.clone(),
            busy: None,
            background_edits_from: self.options.background_edits_from,
            wake: wake.clone(),
            shown: None,
            editor_serial: 0,
            image_rect: None,
            side_tab: SideTab::View,
            gizmo_view: None,
            gizmo_drag: None,
        });
    }

    /// A scene folder with the options the app was started with.
    pub fn scene_source(&self, path: PathBuf) -> Source {
        Source::Scene { path, options: self.options.load.clone(), config: Box::new(self.options.config.clone()) }
    }

    pub fn send(&mut self, command: Command) {
        if let Some(s) = self.session.as_mut() {
            // Training starts, resumes or saves the edited model: the edits still running or
            // queued finish first.
            if matches!(command, Command::Start | Command::Resume | Command::Save(_)) {
                if let Some(line) = s.settle_edits().pop() {
                    self.status = (line, false);
                }
            }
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

    /// The click benchmark: waits until the viewport shows the newest selection.
    pub fn wait_for_selection(&self, timeout: Duration) -> Option<FrameInfo> {
        self.session.as_ref().map(|s| s.viewport.wait_for_selection(timeout))
    }

    /// Writes the edited scene, the selection or a clean standard-only PLY on a helper thread
    /// (atomically: a reader never sees half a file). Without an editor (training runs), the
    /// scene export goes through the training thread.
    pub fn export(&mut self, kind: ExportKind, path: PathBuf) {
        let Some(session) = self.session.as_mut() else { return };
        // The export writes the edited model: the edits still running or queued finish first.
        session.settle_edits();
        let Some(editor) = session.editor.as_ref() else {
            match kind {
                ExportKind::Scene | ExportKind::Compact => session.send(Command::Export(path)),
                _ => self.error("pause or stop training to export a selection or a clean PLY".into()),
            }
            return;
        };
        // The names go with the scene or selection; a clean PLY has no ids to name (writing no
        // names also removes a stale names file at the target; SPZ, SOG and .splat files get none).
        let names: crate::edit::names::ObjectNames = if kind == ExportKind::Clean { Default::default() } else { editor.names.clone() };
        let names_written = names.clone();
        let cloud = match kind {
            ExportKind::Scene => editor.cloud().clone(),
            ExportKind::Selection if editor.selection.is_empty() => {
                self.error("nothing selected to export".into());
                return;
            }
            ExportKind::Selection => editor.cloud().gather(editor.selection.indices()),
            ExportKind::Clean | ExportKind::Compact => crate::edit::ops::strip_extensions(editor.cloud()),
        };
        // The file names the objects it has (the editor keeps every name for the session).
        let names = crate::edit::names::of_present_objects(&names, &cloud);
        let (tx, rx) = std::sync::mpsc::channel();
        let ctx = self.egui_ctx.clone();
        let target = path.clone();
        let write = move || {
            let folder = target.parent().filter(|d| !d.as_os_str().is_empty());
            let made = folder.map_or(Ok(()), |d| crate::cli::create_dir_all(d).map_err(|e| format!("{}: cannot create its folder {}: {e}", target.display(), d.display())));
            let written = made.and_then(|_| crate::model::write_model_file(&target, &cloud).map_err(|e| e.to_string()));
            let written = written.and_then(|_| crate::edit::names::write_names(&target, &names));
            let _ = tx.send(written.map(|_| target.clone()));
            ctx.request_repaint();
        };
        match std::thread::Builder::new().name("unilift-export".into()).spawn(write) {
            Ok(_) => {
                self.exports.push(PendingExport { kind, serial: session.editor_serial, generation: editor.cloud_generation, names: names_written, written: rx });
                self.status = (format!("writing {}", path.display()), false);
            }
            Err(e) => self.error(format!("could not start the export: {e}")),
        }
    }

    /// Whether exports are still being written.
    pub fn exporting(&self) -> bool {
        !self.exports.is_empty()
    }

    fn poll_exports(&mut self) {
        let mut done = Vec::new();
        let mut pending = Vec::new();
        for export in self.exports.drain(..) {
            match export.written.try_recv() {
                Ok(r) => done.push((export, r)),
                Err(std::sync::mpsc::TryRecvError::Empty) => pending.push(export),
                Err(std::sync::mpsc::TryRecvError::Disconnected) => done.push((export, Err("the export thread ended without an answer".into()))),
            }
        }
        self.exports = pending;
        for (export, result) in done {
            match result {
                Ok(path) => {
                    let format = crate::model::ModelFormat::of(&path);
                    if let Some(s) = self.session.as_mut() {
                        // The whole edited scene is in a file now (if nothing changed since).
                        // An SPZ, SOG or .splat (a name typed into the scene dialog) loses the ids: not a save.
                        let same = s.editor_serial == export.serial && s.editor.as_ref().is_some_and(|e| e.cloud_generation == export.generation);
                        if export.kind == ExportKind::Scene && format.keeps_extensions() {
                            s.saved_names = export.names;
                            if same {
                                if let Some(e) = s.editor.as_mut() {
                                    e.mark_saved();
                                }
                                s.unsaved = false;
                            }
                        }
                    }
                    self.status = (format!("saved {}{}", path.display(), format.losses_note()), false);
                }
                Err(e) => self.error(format!("export failed: {e}")),
            }
        }
    }

    fn error(&mut self, message: String) {
        self.quit_when_saved = false;
        self.status = (message.lines().next().unwrap_or_default().to_string(), true);
        self.error_popup = Some(message);
    }

    /// Applies every message from the training thread.
    fn pump(&mut self) -> Pumped {
        let mut pumped = Pumped::default();
        let Some(session) = self.session.as_mut() else { return pumped };
        let mut errors = Vec::new();
        for message in session.training.drain() {
            match message {
                Message::Loaded(loaded) => {
                    // A scene, or a reopened run that trains on (0 for a model only shown).
                    if loaded.iterations > 0 {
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
                    for w in session.open_warnings.drain(..) {
                        errors.push((format!("warning: {w}"), false));
                    }
                    session.loaded = Some(loaded);
                }
                Message::State(state) => {
                    session.state = state;
                    session.viewport.share_gpu(state == RunState::Running);
                    if state == RunState::Running {
                        session.carried_selection = None;
                        if session.edits_to_hand_over().is_some() {
                            // Edits made after the Resume or Start was sent (they sent a Pause,
                            // which follows): the editor stays, the next Resume hands them over.
                            session.training.send(Command::Pause);
                        } else if session.drop_editor() {
                            // Training goes on from the snapshot the edits (if any) were sent as.
                            session.shown = None;
                            session.viewport.set_selection(None);
                            session.viewport.set_overlay(None);
                            if let Some(s) = &session.snapshot {
                                session.viewport.set_model(s.params.clone());
                            }
                        }
                    }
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
                    let levels = snapshot.segmentation.as_ref().map(|s| s.levels.clone()).unwrap_or_default();
                    if !levels.contains(&session.level) {
                        session.level = levels.first().copied().unwrap_or(MaskLevel::Object);
                    }
                    // A new model replaces an editor without edits (`ensure_editor` makes a new
                    // one from it); edits are kept over a late snapshot.
                    if !session.has_edited_model() {
                        // The selection goes on to the new editor while the Gaussians are the
                        // same ones (the paused snapshot after the last live one, no
                        // densification between): a click just before it must not be undone.
                        let count = snapshot.params.count;
                        session.carried_selection = session.editor.as_ref().map(|e| e.selection.clone()).filter(|sel| !sel.is_empty() && session.snapshot.as_ref().is_some_and(|s| s.params.count == count));
                        session.drop_editor();
                        session.viewport.set_model(snapshot.params.clone());
                    }
                    session.snapshot = Some(snapshot);
                }
                Message::History(history) => {
                    session.loss_history = history.steps.iter().map(|s| [s[0] as f64, s[1] as f64]).collect();
                    session.psnr_history = history.steps.iter().map(|s| [s[0] as f64, s[2] as f64]).collect();
                    session.test_psnr = history.test_psnr.iter().map(|s| [s[0] as f64, s[1] as f64]).collect();
                }
                Message::Eval { iteration, metrics } => {
                    // A reopened run's recorded metrics repeat the history's last evaluation.
                    if session.test_psnr.last().is_some_and(|p| p[0] == iteration as f64) {
                        session.test_psnr.pop();
                    }
                    session.test_psnr.push([iteration as f64, metrics.psnr]);
                    session.last_eval = Some((iteration, metrics));
                }
                Message::Saved(path) => {
                    // A run folder or PLY holds the whole model; an SPZ, SOG or .splat lacks the
                    // features and ids, so it saves nothing.
                    let format = crate::model::ModelFormat::of(&crate::model::model_path(&path));
                    if format.keeps_extensions() {
                        session.unsaved = false;
                        // The training thread wrote the model the editor held when Save was sent
                        // (its edits were handed over first), or the unedited one for an Export.
                        let key = session.editor_key();
                        let saved = session.save_sent.take().or(key.filter(|k| k.1 == 0));
                        if let Some(e) = session.editor.as_mut().filter(|_| key.is_some() && key == saved) {
                            e.mark_saved();
                        }
                    }
                    match crate::edit::names::write_names(&path, &session.object_names()) {
                        Ok(()) => session.saved_names = session.object_names(),
                        Err(e) => errors.push((format!("could not save the object names: {e}"), true)),
                    }
                    errors.push((format!("saved {}{}", path.display(), format.losses_note()), false));
                    pumped.saved.push(path);
                }
                Message::Warning(w) => errors.push((format!("warning: {w}"), false)),
                Message::Error(e) => {
                    errors.push((e, true));
                    pumped.failed = true;
                }
                Message::Finished { iteration } => errors.push((format!("training finished at iteration {iteration}"), false)),
            }
        }
        session.ensure_editor();
        for (text, is_error) in errors {
            if is_error {
                self.error(text);
            } else {
                self.status = (text, false);
            }
        }
        pumped
    }

    /// Draws one frame.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        let pumped = self.pump();
        self.poll_dialog();
        self.poll_exports();
        self.check_termination(ui.ctx(), &pumped);
        self.shortcuts(ui.ctx());
        if let Some(session) = self.session.as_mut() {
            let mut lines: Vec<String> = session.poll_busy().into_iter().collect();
            lines.extend(session.run_queue());
            session.sync_viewport();
            if let Some(last) = lines.into_iter().last() {
                self.status = (last, false);
            }
        }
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
            let actions = panels::side_panel(ui, session, &mut self.options);
            for a in actions {
                self.edit_with_status(a);
            }
            if let Some(s) = self.session.as_mut() {
                s.sync_viewport();
            }
        }
        egui::CentralPanel::default().frame(panels::unfilled_central_panel(ui)).show(ui, |ui| self.viewport_ui(ui));
        self.modals(ui.ctx());
        self.typed_path_modal(ui.ctx());
        if let Some(err) = self.session.as_ref().and_then(|s| s.viewport.info().error) {
            self.status = (err, true);
        }
    }

    fn viewport_ui(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        let mode = self.options.mode;
        let max_side = self.options.max_side;
        let Some(session) = self.session.as_mut() else {
            ui.centered_and_justified(|ui| ui.label("Open a scene folder, a run folder or a PLY file from the File menu"));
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
        let settings = RenderSettings { background: snapshot.background, sh_degree: snapshot.sh_degree, feature_geometry: false, blend_extra: mode.needs_features(), reuse_sorted_frame: 0 };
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
        // A press on a handle of the gizmo drags the pending translation, not the camera.
        if response.drag_started() && session.side_tab == SideTab::Edit {
            let origin = ui.input(|i| i.pointer.press_origin());
            session.gizmo_drag = session.gizmo_view.as_ref().zip(origin).and_then(|(v, p)| super::gizmo::hit(v, p));
        }
        if let Some(handle) = session.gizmo_drag {
            let delta = response.drag_delta();
            let to = response.interact_pointer_pos();
            if let (Some(view), Some(editor), Some(to)) = (session.gizmo_view.as_ref(), session.editor.as_mut(), to) {
                super::gizmo::drag(view, handle, &mut editor.gizmo, to - delta, to);
            }
            if !response.dragged() {
                session.gizmo_drag = None;
            }
        } else if camera_input(ui, &response, session, input_h, input_h as f32 / input_rect.height().max(1.0)) {
            session.last_motion = Some(now);
            // Come back for the full-resolution frame once the motion stops.
            ctx.request_repaint_after(Duration::from_secs_f64(INTERACTIVE_SECONDS + 0.02));
        }

        let moving = session.last_motion.is_some_and(|t| now - t < INTERACTIVE_SECONDS);
        // With a snapped camera: the render at the photo's resolution, the photo beside it.
        let snapped = session.snapped.and_then(|r| session.view(r).map(|v| (r, v.camera.clone())));
        let (camera, render_rect, gt_rect) = match &snapped {
            Some((_, cam)) => {
                let half = left_half(avail);
                let aspect = cam.width as f32 / cam.height.max(1) as f32;
                (cam.clone(), fit(half, aspect), Some(fit(half.translate(egui::vec2(half.width(), 0.0)), aspect)))
            }
            None => {
                // Half resolution while the camera moves, if full-resolution frames are too
                // slow for that: then they come about three times as often.
                let full = free_size(max_side);
                let slow = session.full_frame.is_some_and(|(size, ms, _)| size == full && ms > INTERACTIVE_FRAME_MS);
                let (w, h) = if moving && slow { free_size((max_side / 2).max(64)) } else { full };
                let Some(cam) = session.camera.as_ref().map(|c| c.camera(w, h)) else { return };
                (cam, avail, None)
            }
        };
        let features = session.feature_view();
        let mask = if mode == Mode::Uncertainty { session.mask_path() } else { None };
        let settings = RenderSettings { reuse_sorted_frame: if moving { MOVING_FRAMES_PER_DEPTH_SORT - 1 } else { 0 }, ..settings };
        session.viewport.request(RenderRequest { camera, mode, settings, features, mask });

        let info = session.viewport.info();
        let size = (info.width, info.height);
        if snapped.is_none() && info.frames > 0 && size == free_size(max_side) {
            session.full_frame = match session.full_frame {
                Some((s, ms, frames)) if s == size && frames != info.frames => Some((size, 0.7 * ms + 0.3 * info.last_frame_ms, info.frames)),
                Some(same) if same.0 == size => Some(same),
                _ => Some((size, info.last_frame_ms, info.frames)),
            };
        }
        // Frames first while the camera moves, on a GPU too slow for a frame and a step at 10 fps.
        let step_ms = session.stats.map_or(0.0, |s| s.step_ms);
        let frame_ms = session.full_frame.map_or(info.frame_ms, |f| f.1);
        let yield_now = moving && self.options.yield_training && session.state == RunState::Running && frame_ms + step_ms > INTERACTIVE_FRAME_MS;
        if yield_now != session.yielding {
            session.yielding = yield_now;
            session.send(Command::YieldToViewer(yield_now));
        }
        let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
        // The render thread hands over the texture with its first finished frame.
        if let Some(texture) = &info.texture {
            let rect = fit(render_rect, info.width as f32 / info.height.max(1) as f32);
            ui.painter().add(super::frame_blit::frame_callback(rect, texture));
            session.image_rect = Some(rect);
            if let Some(note) = &info.note {
                ui.painter().text(rect.left_bottom() + egui::vec2(4.0, -4.0), egui::Align2::LEFT_BOTTOM, note.viewer_text(), egui::FontId::proportional(13.0), egui::Color32::YELLOW);
            }
            session.gizmo_view = None;
            let frame_camera = session.camera.as_ref().map(|c| c.camera(info.width, info.height));
            let snapped_camera = snapped.as_ref().map(|(_, c)| c.resized(info.width, info.height));
            if let (SideTab::Edit, Some(cam), Some(editor)) = (session.side_tab, snapped_camera.or(frame_camera), session.editor.as_mut()) {
                if let Some((pivot, lo, hi)) = editor.selection_box() {
                    session.gizmo_view = super::gizmo::layout(&cam, rect, (info.width, info.height), pivot, lo, hi, &editor.gizmo);
                }
            }
            if let Some(view) = &session.gizmo_view {
                // Clipped to the image: box edges that run off it stop at its border.
                draw_gizmo(&ui.painter().with_clip_rect(rect), view, session.gizmo_drag);
            }
            // A click (not a drag) picks the object under the cursor.
            if response.clicked() {
                let modifiers = ui.input(|i| i.modifiers);
                let click_mode = if modifiers.shift {
                    ClickMode::Add
                } else if modifiers.command || modifiers.ctrl {
                    ClickMode::Remove
                } else {
                    ClickMode::Replace
                };
                if let Some(pos) = response.interact_pointer_pos().filter(|p| rect.contains(*p)) {
                    let (x, y) = pixel_of(rect, (info.width, info.height), pos);
                    session.click_pixel(x, y, click_mode);
                }
            }
        } else {
            ui.painter().text(render_rect.center(), egui::Align2::CENTER_CENTER, "rendering…", egui::FontId::proportional(16.0), ui.visuals().text_color());
        }
        if let (Some(rect), Some((r, _))) = (gt_rect, snapped) {
            let label = if session.trains() { format!("render: iteration {}", session.iteration()) } else { "render".to_string() };
            ui.painter().text(render_rect.left_top() + egui::vec2(4.0, 4.0), egui::Align2::LEFT_TOP, label, egui::FontId::proportional(13.0), egui::Color32::WHITE);
            let stem = session.view(r).map(|v| v.stem.clone()).unwrap_or_default();
            let masks = if session.beside_masks { session.mask_image(&ctx, r) } else { None };
            let (texture, label) = match masks {
                Some((level, Ok(tex))) => (Some(tex), format!("masks ({}): {stem}", crate::edit::level_name(level))),
                Some((_, Err(e))) => (None, format!("masks: {e}")),
                None => (session.ground_truth(&ctx, r), format!("photo: {stem}")),
            };
            if let Some(tex) = texture {
                ui.painter().image(tex.id(), rect, uv, egui::Color32::WHITE);
            }
            ui.painter().text(rect.left_top() + egui::vec2(4.0, 4.0), egui::Align2::LEFT_TOP, label, egui::FontId::proportional(13.0), egui::Color32::WHITE);
        }
    }

    pub fn edit_with_status(&mut self, action: EditAction) {
        let Some(session) = self.session.as_mut() else { return };
        if let Some(line) = session.edit(action) {
            let is_error = line.starts_with("cannot");
            if action == EditAction::Copy && line.starts_with("copied") {
                // Something on the system clipboard, so that Ctrl+V reaches the app as a paste.
                self.egui_ctx.copy_text(format!("unilift: {line}"));
            }
            self.status = (line, is_error);
        }
    }

    /// Ctrl+Z / Ctrl+Shift+Z (or Ctrl+Y) undo / redo, Delete deletes, Ctrl+C / Ctrl+V copy and
    /// paste (egui turns those two into copy / paste events), unless a text field has the keys.
    fn shortcuts(&mut self, ctx: &egui::Context) {
        // A dialog blocks the editing keys as it blocks the mouse.
        let dialog_open = self.confirm.is_some() || self.error_popup.is_some() || self.typed_path.is_some();
        if ctx.egui_wants_keyboard_input() || self.session.is_none() || dialog_open {
            return;
        }
        let mut actions = Vec::new();
        ctx.input_mut(|i| {
            if i.consume_key(egui::Modifiers::COMMAND | egui::Modifiers::SHIFT, egui::Key::Z) || i.consume_key(egui::Modifiers::COMMAND, egui::Key::Y) {
                actions.push(EditAction::Redo);
            }
            if i.consume_key(egui::Modifiers::COMMAND, egui::Key::Z) {
                actions.push(EditAction::Undo);
            }
            if i.consume_key(egui::Modifiers::NONE, egui::Key::Delete) {
                actions.push(EditAction::Delete);
            }
            for e in &i.events {
                match e {
                    egui::Event::Copy => actions.push(EditAction::Copy),
                    // egui-winit turns Ctrl+V into Paste only while the system clipboard holds
                    // text (Copy puts a line there), or PasteImage for an image.
                    egui::Event::Paste(_) | egui::Event::PasteImage(_) => actions.push(EditAction::Paste),
                    _ => {}
                }
            }
        });
        for a in actions {
            self.edit_with_status(a);
        }
    }

    fn handle_close(&mut self, ctx: &egui::Context) {
        let saved = !self.session.as_ref().is_some_and(Session::has_unsaved_work);
        if self.quit_when_saved && saved && self.dialog.is_none() && self.typed_path.is_none() && !self.exporting() {
            self.quit_when_saved = false;
            self.quit_confirmed = true;
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        }
        if self.close_when_written && !self.exporting() {
            self.close_when_written = false;
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        }
        if !ctx.input(|i| i.viewport().close_requested()) || self.quit_confirmed {
            return;
        }
        // A file being written would be cut off (and its temporary left behind).
        if self.exporting() {
            ctx.send_viewport_cmd(egui::ViewportCommand::CancelClose);
            self.close_when_written = true;
            self.status = ("closing once the export is written".into(), false);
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
            Confirm::Quit => "Quit and discard the training results or edits that are not saved?",
            Confirm::Open(_) => "Open another file and discard the training results or edits that are not saved?",
        };
        let mut answer = None;
        let r = egui::Modal::new(egui::Id::unique("unilift confirm dialog")).show(ctx, |ui| {
            ui.heading("Unsaved work");
            ui.label(question);
            ui.horizontal(|ui| {
                if ui.button("Discard").clicked() {
                    answer = Some(true);
                }
                let edits = self.session.as_ref().is_some_and(Session::has_unsaved_edits);
                let quitting = matches!(confirm, Confirm::Quit);
                if edits && ui.button("Export edited PLY…").clicked() {
                    answer = Some(false);
                    self.quit_when_saved = quitting;
                    self.pick(Pick::Export(ExportKind::Scene));
                } else if !edits && ui.button("Save run…").clicked() {
                    answer = Some(false);
                    self.quit_when_saved = quitting;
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
            Action::Edit(a) => self.edit_with_status(a),
            Action::Quit => self.egui_ctx.send_viewport_cmd(egui::ViewportCommand::Close),
        }
    }

    /// Opens a native file dialog on a helper thread; the answer arrives in `poll_dialog`.
    fn pick(&mut self, pick: Pick) {
        if self.dialog.is_some() || self.typed_path.is_some() {
            return;
        }
        let (tx, rx) = std::sync::mpsc::channel();
        let ctx = self.egui_ctx.clone();
        let ask = move || {
            let mut d = rfd::FileDialog::new().set_title(pick.title());
            if let Some(name) = pick.default_name() {
                d = d.set_file_name(name);
            }
            for (label, extensions) in pick.filters() {
                d = d.add_filter(*label, extensions);
            }
            let path = match pick {
                Pick::OpenScene | Pick::OpenRun | Pick::SaveRun => d.pick_folder(),
                Pick::OpenPly => d.pick_file(),
                Pick::ExportPly | Pick::Export(_) => d.save_file(),
            };
            let _ = tx.send((pick, path));
            ctx.request_repaint();
        };
        // macOS dialogs must run on the main thread (they block the UI there, and a desktop
        // without a dialog does not occur); elsewhere a helper thread keeps the viewport drawing
        // while the dialog is open.
        if cfg!(target_os = "macos") {
            ask();
            self.dialog = Some(rx);
            return;
        }
        match std::thread::Builder::new().name("unilift-file-dialog".into()).spawn(ask) {
            Ok(_) => {
                self.dialog = Some(rx);
                self.dialog_opened = Some(std::time::Instant::now());
            }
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
        let opened = self.dialog_opened.take();
        let Some(path) = path else {
            // An answer this fast came from no dialog at all (no file-dialog service on this
            // desktop, as under a bare X server): ask for the path in the window instead.
            if opened.is_some_and(|t| t.elapsed() < NO_DIALOG_WITHIN) {
                self.typed_path = Some(TypedPath::new(pick, pick.default_name().unwrap_or_default()));
                self.status = ("this desktop shows no file dialog: type the path".into(), false);
            } else {
                self.status = ("no file chosen".into(), false);
                self.quit_when_saved = false;
            }
            return;
        };
        self.answer_pick(pick, path);
    }

    /// Goes on with a path chosen for `pick`.
    fn answer_pick(&mut self, pick: Pick, path: PathBuf) {
        match pick {
            Pick::OpenScene => self.open(self.scene_source(path)),
            Pick::OpenRun | Pick::OpenPly => self.open(Source::Model { path }),
            Pick::SaveRun => self.send(Command::Save(path)),
            Pick::ExportPly => self.export(ExportKind::Scene, path),
            Pick::Export(kind) => self.export(kind, path),
        }
    }

    /// Takes the path typed in place of a file dialog (`~/` is the home folder).
    pub fn answer_typed_path(&mut self) {
        let Some(mut typed) = self.typed_path.take() else { return };
        let text = typed.text.trim();
        if text.is_empty() {
            self.status = ("no path typed".into(), false);
            self.quit_when_saved = false;
            return;
        }
        let home = std::env::var_os("HOME").filter(|h| !h.is_empty());
        let path = match (text.strip_prefix("~/"), home) {
            (Some(rest), Some(home)) => PathBuf::from(home).join(rest),
            _ => PathBuf::from(text),
        };
        // A file dialog asks before it replaces a file; so does the typed path, once.
        let writes_file = matches!(typed.pick, Pick::ExportPly | Pick::Export(_));
        if writes_file && path.is_file() && typed.replaces.as_ref() != Some(&path) {
            self.status = (format!("{} exists: OK again replaces it", path.display()), false);
            typed.replaces = Some(path);
            self.typed_path = Some(typed);
            return;
        }
        self.answer_pick(typed.pick, path);
    }

    fn typed_path_modal(&mut self, ctx: &egui::Context) {
        let Some(typed) = self.typed_path.as_mut() else { return };
        let mut answer = None;
        let r = egui::Modal::new(egui::Id::unique("unilift typed path")).show(ctx, |ui| {
            ui.heading(typed.pick.title());
            ui.label("No file dialog opened on this desktop (no file-dialog service). Type the path:");
            let field = ui.add(egui::TextEdit::singleline(&mut typed.text).desired_width(480.0));
            // Enter gives up the focus: read that before the focus is asked for again.
            if field.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter)) {
                answer = Some(true);
            } else if ui.memory(|m| m.focused().is_none()) {
                field.request_focus();
            }
            if let Some(existing) = &typed.replaces {
                ui.colored_label(ui.visuals().warn_fg_color, format!("{} exists: OK replaces it", existing.display()));
            }
            ui.horizontal(|ui| {
                if ui.button("OK").clicked() {
                    answer = Some(true);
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
            Some(true) => self.answer_typed_path(),
            Some(false) => {
                self.typed_path = None;
                self.quit_when_saved = false;
            }
            None => {}
        }
    }
}

/// A file dialog that answers "nothing chosen" sooner than this never showed.
const NO_DIALOG_WITHIN: Duration = Duration::from_millis(400);

/// The path asked for in the window where the desktop shows no file dialog.
#[derive(Clone, Debug)]
pub struct TypedPath {
    pub pick: Pick,
    pub text: String,
    /// An existing file the user was told this export replaces (a second OK goes ahead).
    pub replaces: Option<PathBuf>,
}

impl TypedPath {
    pub fn new(pick: Pick, text: impl Into<String>) -> TypedPath {
        TypedPath { pick, text: text.into(), replaces: None }
    }
}

impl Pick {
    pub fn title(self) -> &'static str {
        match self {
            Pick::OpenScene => "Open a scene folder",
            Pick::OpenRun => "Open a run folder",
            Pick::OpenPly => "Open a model (PLY, SPZ, .splat or SOG)",
            Pick::SaveRun => "Save the run into a folder",
            Pick::ExportPly => "Export PLY",
            Pick::Export(ExportKind::Scene) => "Export the edited scene",
            Pick::Export(ExportKind::Selection) => "Export the selection",
            Pick::Export(ExportKind::Compact) => "Export the scene for web viewers",
            Pick::Export(ExportKind::Clean) => "Export a standard 3DGS PLY",
        }
    }

    /// The file name a save dialog starts with.
    pub fn default_name(self) -> Option<&'static str> {
        match self {
            Pick::OpenScene | Pick::OpenRun | Pick::OpenPly | Pick::SaveRun => None,
            Pick::ExportPly => Some("point_cloud.ply"),
            Pick::Export(ExportKind::Scene) => Some("edited.ply"),
            Pick::Export(ExportKind::Selection) => Some("selection.ply"),
            Pick::Export(ExportKind::Compact) => Some("scene.spz"),
            Pick::Export(ExportKind::Clean) => Some("clean.ply"),
        }
    }

    fn filters(self) -> &'static [(&'static str, &'static [&'static str])] {
        const PLY: (&str, &[&str]) = ("PLY", &["ply"]);
        const SPZ: (&str, &[&str]) = ("SPZ (compressed)", &["spz"]);
        const SOG: (&str, &[&str]) = ("SOG (PlayCanvas, SuperSplat)", &["sog"]);
        match self {
            Pick::OpenScene | Pick::OpenRun | Pick::SaveRun => &[],
            Pick::OpenPly => &[("Splat models", &crate::model::ModelFormat::EXTENSIONS), ("SOG folder (meta.json)", &["json"])],
            Pick::ExportPly | Pick::Export(ExportKind::Scene) | Pick::Export(ExportKind::Clean) => &[PLY],
            Pick::Export(ExportKind::Selection) => &[("PLY (features + ids)", &["ply"]), SPZ, SOG, (".splat (web viewers)", &["splat"])],
            Pick::Export(ExportKind::Compact) => &[SPZ, SOG, (".splat", &["splat"])],
        }
    }
}

/// The selection's moved box (orange) and the x / y / z handles (red / green / blue; the one being
/// dragged brighter).
fn draw_gizmo(painter: &egui::Painter, view: &super::gizmo::GizmoView, dragging: Option<super::gizmo::Handle>) {
    use super::gizmo::Handle;
    let outline = egui::Stroke::new(1.0, egui::Color32::from_rgb(255, 140, 20));
    for &(a, b) in &view.box_edges {
        painter.line_segment([a, b], outline);
    }
    let scale_width = if dragging == Some(Handle::Scale) { 2.5 } else { 1.0 };
    painter.circle_stroke(view.origin, view.scale_radius, egui::Stroke::new(scale_width, egui::Color32::from_gray(220)));
    let colours = [egui::Color32::from_rgb(230, 60, 60), egui::Color32::from_rgb(60, 200, 60), egui::Color32::from_rgb(70, 110, 255)];
    for (axis, ring) in view.rings.iter().enumerate() {
        if view.ring_turn[axis] != 0.0 && ring.len() > 2 {
            let width = if dragging == Some(Handle::Rotate(axis)) { 3.0 } else { 1.2 };
            let mut closed = ring.clone();
            closed.push(ring[0]);
            painter.add(egui::Shape::line(closed, egui::Stroke::new(width, colours[axis])));
        }
    }
    for (axis, tip) in view.tips.iter().enumerate() {
        let width = if dragging == Some(Handle::Move(axis)) { 4.0 } else { 2.5 };
        painter.line_segment([view.origin, *tip], egui::Stroke::new(width, colours[axis]));
        painter.circle_filled(*tip, 4.0, colours[axis]);
    }
    painter.circle_filled(view.origin, 3.0, egui::Color32::WHITE);
}

pub fn pixel_of(rect: egui::Rect, (w, h): (u32, u32), pos: egui::Pos2) -> (u32, u32) {
    let u = ((pos.x - rect.min.x) / rect.width().max(1e-3)).clamp(0.0, 0.9999);
    let v = ((pos.y - rect.min.y) / rect.height().max(1e-3)).clamp(0.0, 0.9999);
    ((u * w as f32) as u32, (v * h as f32) as u32)
}

/// The centre of render pixel (x, y) on screen (tests click through it).
pub fn point_of(rect: egui::Rect, (w, h): (u32, u32), (x, y): (f32, f32)) -> egui::Pos2 {
    egui::pos2(rect.min.x + x / w as f32 * rect.width(), rect.min.y + y / h as f32 * rect.height())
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
