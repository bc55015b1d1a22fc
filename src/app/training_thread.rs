//! The one narrow channel between the UI and training: a background thread owns the `Trainer`
//! (or, for a model opened to look at, the loaded cloud); the UI sends `Command`s and receives
//! `Message`s over `std::sync::mpsc`. Loading runs on the thread too, so nothing the user opens
//! can block or crash the UI: every failure arrives as `Message::Error`.

use crate::segment::InferenceCodebook;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

use crate::cli::train::{load_checkpoint, load_scene_views, holds_run, restore_run, save_resumable, scene_training_with, RunSource, SceneTraining, SceneViews, CHECKPOINT_FILE};
use crate::gpu::GpuContext;
use crate::model::GaussianCloud;
use crate::edit::selection::FEATURE_DIM;
use crate::render::{FlatParams, ParamGroup};
use crate::scene::{LoadOptions, MaskLevel};
use crate::train::{ImageView, TrainConfig, Trainer, ViewMetrics};

/// How often the model is copied to the viewer while training runs.
const SNAPSHOT_INTERVAL: Duration = Duration::from_millis(500);

/// What to open.
#[derive(Clone, Debug)]
pub enum Source {
    /// A scene folder: trained from scratch.
    Scene { path: PathBuf, options: LoadOptions, config: Box<TrainConfig> },
    /// A model file or a run folder (its `point_cloud.ply`): shown. A run folder with its
    /// checkpoint and a scene that still loads (`RunSource`) opens as a paused training session
    /// at the checkpoint instead, so that it can be trained further.
    Model { path: PathBuf },
}

impl Source {
    pub fn path(&self) -> &Path {
        match self {
            Source::Scene { path, .. } | Source::Model { path } => path,
        }
    }

    /// Whether opening it starts training (a reopened run waits for Resume).
    pub fn trains(&self) -> bool {
        matches!(self, Source::Scene { .. })
    }
}

/// UI → training.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    Start,
    Pause,
    Resume,
    /// Ends training for good (the model stays for saving and export).
    Stop,
    /// Writes a run folder: checkpoint.bin, config.json, point_cloud.ply.
    Save(PathBuf),
    /// Writes the current model as a PLY file.
    Export(PathBuf),
    SetIterations(u32),
    /// Training goes on from this model (the viewer's edits, sent right before the `Start`,
    /// `Resume` or `Save` they belong to; when it is refused, so is that command, with the
    /// reason).
    ReplaceModel(Arc<FlatParams>),
    /// While true, a running session takes no steps (it stays `Running`): the viewer asks for
    /// this while the camera moves on a GPU too slow for a frame and a step in 100 ms.
    YieldToViewer(bool),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunState {
    Loading,
    /// Loaded, waiting for `Start`.
    Ready,
    Running,
    Paused,
    /// Reached its iteration count (a larger `SetIterations` continues).
    Finished,
    Stopped,
    /// A model to look at: nothing to train.
    ViewOnly,
    /// Loading or training failed.
    Failed,
}

/// What was opened, for the camera list and the ground-truth images.
#[derive(Debug)]
pub struct Loaded {
    pub name: String,
    pub train: Vec<ImageView>,
    pub test: Vec<ImageView>,
    pub iterations: u32,
    pub warnings: Vec<String>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stats {
    pub iteration: u32,
    pub loss: f64,
    /// PSNR of the training view of this step.
    pub psnr: f64,
    pub num_gaussians: usize,
    pub iterations_per_second: f64,
    /// Wall time of this step, in ms.
    pub step_ms: f64,
    /// Device memory in buffers and textures after the step (the viewer's included: one device).
    pub gpu_memory: u64,
}

#[derive(Clone, Debug)]
pub struct Snapshot {
    pub iteration: u32,
    pub params: Arc<FlatParams>,
    pub sh_degree: u32,
    pub background: [f32; 3],
    /// The instance segmentation, when the model has one (trained with masks, or a file with
    /// `instance_id*` and features).
    pub segmentation: Option<Arc<SegmentationSnapshot>>,
}

/// Levels (16 feature channels each, in this order), their codebooks and per-Gaussian ids.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SegmentationSnapshot {
    pub levels: Vec<MaskLevel>,
    /// Per level, the codebook for inference (codes training never used left out).
    pub codebooks: Vec<InferenceCodebook>,
    /// Per level, `argmax_k F·c_k` of every Gaussian. Empty while training runs: they are only
    /// computed for the snapshots sent when training pauses, stops or finishes (selection and
    /// editing happen then), so live snapshots cost training nothing extra.
    pub ids: Vec<Vec<u32>>,
}

impl SegmentationSnapshot {
    pub fn has_ids(&self) -> bool {
        !self.levels.is_empty() && self.ids.len() == self.levels.len()
    }

    pub fn codebook(&self, level: MaskLevel) -> Option<&InferenceCodebook> {
        let i = self.levels.iter().position(|&l| l == level)?;
        self.codebooks.get(i)
    }
}

impl Snapshot {
    /// The model as a cloud, with the instance ids as `instance_id*` properties (what
    /// `unilift train` writes), ready for editing and export.
    pub fn cloud(&self) -> GaussianCloud {
        let mut cloud = self.params.to_cloud(self.sh_degree);
        if let Some(seg) = self.segmentation.as_deref().filter(|s| s.has_ids()) {
            crate::edit::set_instance_ids(&mut cloud, &seg.levels, &seg.ids);
        }
        cloud
    }
}


/// Codebooks of a model opened from a file: the run folder's `codebook.json` when there is one,
/// else one code per instance id, the unit mean feature of that id's Gaussians (`direction_codes`,
/// so the argmax is a nearest-direction rule and reproduces the ids).
fn model_segmentation(path: &Path, cloud: &GaussianCloud) -> Option<SegmentationSnapshot> {
    let levels = crate::edit::present_levels(cloud);
    if levels.is_empty() {
        return None;
    }
    let ids: Vec<Vec<u32>> = levels.iter().map(|&l| crate::edit::instance_ids(cloud, l).unwrap_or_default()).collect();
    if cloud.extra_channels < levels.len() * FEATURE_DIM {
        // Ids without features (another tool's export): the object list and its selection
        // work; clicks and the feature views need codebooks, so there are none.
        return Some(SegmentationSnapshot { levels, codebooks: Vec::new(), ids });
    }
    // A model file put into another run's folder would take that run's codebook: it must give
    // the ids the file stores.
    let from_file = crate::cli::train::read_inference_codebooks(&crate::model::run_folder_of(path), &levels, None)
        .ok()
        .filter(|books| codebooks_reproduce_ids(cloud, books, &ids));
    let codebooks = from_file.unwrap_or_else(|| {
        levels
            .iter()
            .enumerate()
            .map(|(li, _)| {
                let max_id = ids[li].iter().copied().filter(|&i| i != crate::edit::selection::NO_ID).max().unwrap_or(0) as usize;
                let mut sums = vec![0.0f64; (max_id + 1) * FEATURE_DIM];
                for (g, &id) in ids[li].iter().enumerate() {
                    if id == crate::edit::selection::NO_ID {
                        continue;
                    }
                    let f = &cloud.extra[g * cloud.extra_channels + li * FEATURE_DIM..][..FEATURE_DIM];
                    for d in 0..FEATURE_DIM {
                        sums[id as usize * FEATURE_DIM + d] += f[d] as f64;
                    }
                }
                InferenceCodebook::new(crate::cli::train::direction_codes(&sums))
            })
            .collect()
    });
    Some(SegmentationSnapshot { levels, codebooks, ids })
}

/// Whether `codebooks` give (nearly: ≥ 90 %) the ids stored with the Gaussians, checked on up to
/// 10,000 of them per level.
fn codebooks_reproduce_ids(cloud: &GaussianCloud, codebooks: &[InferenceCodebook], ids: &[Vec<u32>]) -> bool {
    codebooks.len() == ids.len()
        && ids.iter().zip(codebooks).enumerate().all(|(li, (ids, book))| {
            let labelled: Vec<usize> = (0..ids.len()).filter(|&g| ids[g] != crate::edit::selection::NO_ID).collect();
            let step = labelled.len().div_ceil(10_000).max(1);
            let checked: Vec<usize> = labelled.into_iter().step_by(step).collect();
            let agree = checked
                .iter()
                .filter(|&&g| book.argmax(&cloud.extra[g * cloud.extra_channels + li * FEATURE_DIM..][..FEATURE_DIM]) == Some(ids[g]))
                .count();
            agree * 10 >= checked.len() * 9
        })
}

/// Training → UI.
#[derive(Debug)]
pub enum Message {
    Loaded(Arc<Loaded>),
    State(RunState),
    Stats(Stats),
    Snapshot(Snapshot),
    /// Mean test-view metrics at an iteration.
    Eval { iteration: u32, metrics: ViewMetrics },
    Saved(PathBuf),
    /// A reopened run's loss and PSNR curves up to its checkpoint.
    History(Arc<crate::train::history::TrainingHistory>),
    /// A problem with the inputs that training works around (shown in the status line).
    Warning(String),
    Error(String),
    Finished { iteration: u32 },
}

/// The UI's end of the channel. Dropping it closes the channel: the thread ends by itself after
/// the step (or the loading) in flight, without the UI waiting for it.
pub struct TrainingHandle {
    commands: Sender<Command>,
    messages: Receiver<Message>,
}

impl TrainingHandle {
    /// Starts the thread on `source`; `wake` is called after every message (egui's
    /// `request_repaint`). Test metrics are computed every `eval_every` iterations (0 = never).
    pub fn spawn(gpu: &GpuContext, source: Source, eval_every: u32, wake: Arc<dyn Fn() + Send + Sync>) -> TrainingHandle {
        let (commands, command_rx) = mpsc::channel();
        let (message_tx, messages) = mpsc::channel();
        let out = Outbox { tx: message_tx, wake };
        let gpu = gpu.clone();
        let thread = std::thread::Builder::new()
            .name("unilift-training".into())
            .spawn(move || {
                let mut worker = match load(&gpu, &source, &out) {
                    Ok(w) => w,
                    Err(e) => {
                        out.send(Message::Error(format!("{e:#}")));
                        out.send(Message::State(RunState::Failed));
                        return;
                    }
                };
                worker.eval_every = eval_every;
                worker.run(&command_rx, &out);
            });
        if let Err(e) = thread {
            // No thread, so no one else will say so: queue the error on our own receiver.
            let (tx, rx) = mpsc::channel();
            let _ = tx.send(Message::Error(format!("could not start the training thread: {e}")));
            let _ = tx.send(Message::State(RunState::Failed));
            return TrainingHandle { commands, messages: rx };
        }
        TrainingHandle { commands, messages }
    }

    pub fn send(&self, command: Command) {
        // A finished thread has nothing to do with commands; its last messages say why.
        let _ = self.commands.send(command);
    }

    /// Every message that arrived since the last call.
    pub fn drain(&self) -> Vec<Message> {
        self.messages.try_iter().collect()
    }
}

struct Outbox {
    tx: Sender<Message>,
    wake: Arc<dyn Fn() + Send + Sync>,
}

impl Outbox {
    fn send(&self, message: Message) {
        let _ = self.tx.send(message);
        (self.wake)();
    }
}

enum Job {
    /// `source`: the scene and how it was read, saved with the run so that it can be trained
    /// further after reopening (`RunSource`).
    Train { trainer: Box<Trainer>, test: Vec<ImageView>, config: TrainConfig, source: RunSource },
    /// A saved run whose model file matches its checkpoint, shown from its files. Its trainer
    /// (pipelines, GPU buffers, the checkpoint's Adam moments) is built only when a command
    /// needs it (`Worker::ensure_trainer`), so a run opened to look at, select and export opens
    /// as fast as its PLY and holds no training state. `views`: its scene as read for display,
    /// which the trainer then takes over.
    Resumable { cloud: GaussianCloud, segmentation: Option<Arc<SegmentationSnapshot>>, run: PathBuf, name: String, config: TrainConfig, step: u32, views: Box<Option<SceneViews>> },
    View { cloud: GaussianCloud, segmentation: Option<Arc<SegmentationSnapshot>> },
}

struct Worker {
    gpu: GpuContext,
    job: Job,
    state: RunState,
    eval_every: u32,
    last_snapshot: Instant,
    rate: RateMeter,
    /// `Command::YieldToViewer`.
    yielding: bool,
    /// Commands that arrived while a step was between its phases, handled after the step.
    deferred: VecDeque<Command>,
    /// The run folder this session was opened from or last saved into: Save writes over a run
    /// only there.
    home: Option<PathBuf>,
    /// Why the last `ReplaceModel` failed: the Start, Resume or Save sent right behind it (the
    /// viewer sends the edits first) is refused with this reason, rather than run on the model
    /// without the edits.
    edits_refused: Option<String>,
}

/// Loads the source, reports what it found, and sends the first snapshot.
fn load(gpu: &GpuContext, source: &Source, out: &Outbox) -> anyhow::Result<Worker> {
    out.send(Message::State(RunState::Loading));
    let name = source.path().file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| source.path().display().to_string());
    let (job, loaded) = match source {
        Source::Scene { path, options, config } => training_job(gpu, RunSource { scene: path.clone(), options: options.clone() }, (**config).clone(), name, None)?,
        Source::Model { path } if path.join(CHECKPOINT_FILE).is_file() => match resumable_run(path, &name).and_then(|lazy| match lazy {
            Some(job) => Ok(Some(job)),
            None => resume_run(gpu, path, &name, None, None),
        }) {
            Ok(Some(resumed)) => resumed,
            // Not resumable (no scene recorded, or it moved): shown as a model, saying why.
            other => {
                let (job, mut loaded) = view_model(path, name)?;
                // A scene that did not load has been reported with the cameras already.
                if let (Err(e), true) = (other, loaded.warnings.is_empty()) {
                    loaded.warnings.push(format!("this run cannot be trained further here: {e:#}"));
                }
                (job, loaded)
            }
        },
        Source::Model { path } => view_model(path, name)?,
    };
    out.send(Message::Loaded(Arc::new(loaded)));
    if let (Source::Model { path }, Some(step)) = (source, job_step(&job)) {
        // The curves so far: a reopened run's plots show its whole training (a resumed trainer
        // read them already).
        let history = match &job {
            Job::Train { trainer, .. } => trainer.history.clone(),
            _ => {
                let (history, warning) = crate::train::history::TrainingHistory::read(path);
                if let Some(w) = warning {
                    out.send(Message::Warning(w));
                }
                history.until(step)
            }
        };
        out.send(Message::History(Arc::new(history)));
        // A reopened run shows the test metrics `train` recorded at its checkpoint's iteration.
        if let Some(metrics) = recorded_test_metrics(path, step) {
            out.send(Message::Eval { iteration: step, metrics });
        }
    }
    let state = match (&job, source) {
        (Job::View { .. }, _) => RunState::ViewOnly,
        // A reopened run waits, paused at its checkpoint (or finished: more iterations go on).
        (Job::Resumable { config, step, .. }, _) if *step >= config.iterations => RunState::Finished,
        (Job::Resumable { .. }, _) => RunState::Paused,
        (Job::Train { trainer, .. }, Source::Model { .. }) if trainer.is_done() => RunState::Finished,
        (Job::Train { .. }, Source::Model { .. }) => RunState::Paused,
        (Job::Train { .. }, Source::Scene { .. }) => RunState::Ready,
    };
    let home = match source {
        Source::Model { path } if path.is_dir() => Some(path.clone()),
        _ => None,
    };
    let mut worker = Worker { gpu: gpu.clone(), job, state, eval_every: 0, last_snapshot: Instant::now(), rate: RateMeter::default(), yielding: false, deferred: VecDeque::new(), home, edits_refused: None };
    out.send(Message::State(worker.state));
    worker.snapshot(out)?;
    Ok(worker)
}

/// The iteration a training job is at (`None` for a model only shown).
fn job_step(job: &Job) -> Option<u32> {
    match job {
        Job::Train { trainer, .. } => Some(trainer.step_count()),
        Job::Resumable { step, .. } => Some(*step),
        Job::View { .. } => None,
    }
}

/// The test-view metrics in a run's metrics.json, if they were measured at iteration `step`.
fn recorded_test_metrics(run: &Path, step: u32) -> Option<ViewMetrics> {
    let metrics: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).ok()?).ok()?;
    if metrics.get("iterations")?.as_u64()? != step as u64 {
        return None;
    }
    serde_json::from_value(metrics.get("test")?.clone()).ok()
}

/// A file or run folder shown as it is, not trained.
fn view_model(path: &Path, name: String) -> anyhow::Result<(Job, Loaded)> {
    let cloud = crate::cli::render::load_model(path)?;
    if cloud.is_empty() {
        bail!("{}: the model has no Gaussians", path.display());
    }
    let (train, test, warnings) = run_scene_views(path);
    let segmentation = model_segmentation(path, &cloud).map(Arc::new);
    Ok((Job::View { cloud, segmentation }, Loaded { name, train, test, iterations: 0, warnings }))
}

/// A saved run shown from its model file until it trains on (`Job::Resumable`), when that file
/// is the checkpoint's model: written after it and with its Gaussian count (a run stopped with
/// Ctrl-C or saved with `--save-every` has a newer checkpoint than model file, and is resumed
/// at once instead). `None` then, and when the run names no scene; an error when its scene
/// does not load.
fn resumable_run(run: &Path, name: &str) -> anyhow::Result<Option<(Job, Loaded)>> {
    let Some(source) = RunSource::of_run(run)? else { return Ok(None) };
    let checkpoint = run.join(CHECKPOINT_FILE);
    let model = crate::model::model_path(run);
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let header = crate::train::Checkpoint::read_header(&checkpoint).map_err(|e| anyhow::anyhow!("{}: {e}", checkpoint.display()))?;
    match (modified(&model), modified(&checkpoint)) {
        (Some(m), Some(c)) if m >= c => {}
        _ => return Ok(None),
    }
    let cloud = crate::cli::render::load_model(&model)?;
    if cloud.len() != header.count || cloud.extra_channels != header.extra_channels {
        return Ok(None);
    }
    let config = crate::cli::train::read_config(&run.join("config.json"))?;
    let views = load_scene_views(&source.scene, &config.load_options(&source.options))?;
    let segmentation = model_segmentation(run, &cloud).map(Arc::new);
    let loaded = Loaded { name: name.to_string(), train: views.train.clone(), test: views.test.clone(), iterations: config.iterations, warnings: views.scene.warnings.clone() };
    let job = Job::Resumable { cloud, segmentation, run: run.to_path_buf(), name: name.to_string(), config, step: header.step, views: Box::new(Some(views)) };
    Ok(Some((job, loaded)))
}

/// A saved run with its scene at hand, as a training session at its checkpoint (what
/// `unilift train SCENE --resume RUN` continues from), with the run's own configuration or
/// `config`, on its scene as already read (`views`) or read now; `None` when the run names no
/// scene.
fn resume_run(gpu: &GpuContext, run: &Path, name: &str, config: Option<TrainConfig>, views: Option<SceneViews>) -> anyhow::Result<Option<(Job, Loaded)>> {
    let Some(source) = RunSource::of_run(run)? else { return Ok(None) };
    let config = match config {
        Some(c) => c,
        None => crate::cli::train::read_config(&run.join("config.json"))?,
    };
    let (mut job, loaded) = training_job(gpu, source, config, name.to_string(), views)?;
    if let Job::Train { trainer, .. } = &mut job {
        restore_run(trainer, run, &load_checkpoint(run)?)?;
    }
    Ok(Some((job, loaded)))
}

/// A training session on `source`'s scene (as already read, or read now) from its initial cloud
/// (`cli::train::scene_training`).
fn training_job(gpu: &GpuContext, mut source: RunSource, config: TrainConfig, name: String, views: Option<SceneViews>) -> anyhow::Result<(Job, Loaded)> {
    // Transparent photos are composited over the background the renders have.
    source.options.background = config.background;
    let views = match views {
        Some(v) => v,
        None => load_scene_views(&source.scene, &config.load_options(&source.options))?,
    };
    let SceneTraining { scene, config, train, test, trainer, .. } = scene_training_with(gpu, &source.scene, views, config)?;
    let loaded = Loaded { name, train, test: test.clone(), iterations: config.iterations, warnings: scene.warnings };
    Ok((Job::Train { trainer: Box::new(trainer), test, config, source }, loaded))
}

/// A run folder names the scene it was trained on (`RunSource`): its cameras and photos make
/// "snap to training camera" work for a finished run too. Any problem only costs the cameras.
fn run_scene_views(model: &Path) -> (Vec<ImageView>, Vec<ImageView>, Vec<String>) {
    let attempt = || -> anyhow::Result<(Vec<ImageView>, Vec<ImageView>)> {
        if !model.is_dir() {
            return Ok((Vec::new(), Vec::new()));
        }
        let Some(source) = RunSource::of_run(model)? else { return Ok((Vec::new(), Vec::new())) };
        let views = load_scene_views(&source.scene, &source.options)?;
        Ok((views.train, views.test))
    };
    match attempt() {
        Ok((train, test)) => (train, test, Vec::new()),
        Err(e) => (Vec::new(), Vec::new(), vec![format!("no cameras for this run: {e:#}")]),
    }
}

impl Worker {
    fn run(&mut self, commands: &Receiver<Command>, out: &Outbox) {
        loop {
            // Block while idle or yielding; between steps only look.
            let command = if let Some(c) = self.deferred.pop_front() {
                Some(c)
            } else if self.state == RunState::Running && !self.yielding {
                match commands.try_recv() {
                    Ok(c) => Some(c),
                    Err(TryRecvError::Empty) => None,
                    Err(TryRecvError::Disconnected) => return,
                }
            } else {
                match commands.recv() {
                    Ok(c) => Some(c),
                    Err(_) => return,
                }
            };
            if let Some(c) = command {
                if let Some(why) = self.edits_refused.take() {
                    let refused = match c {
                        Command::Start | Command::Resume => Some("training did not go on"),
                        Command::Save(_) => Some("nothing was saved"),
                        _ => None,
                    };
                    match refused {
                        Some(what) => {
                            out.send(Message::Error(format!("{what}: {why}")));
                            continue;
                        }
                        None => out.send(Message::Error(why)),
                    }
                }
                let replaces = matches!(c, Command::ReplaceModel(_));
                if let Err(e) = self.handle(c, out) {
                    if replaces {
                        self.edits_refused = Some(format!("{e:#}"));
                    } else {
                        out.send(Message::Error(format!("{e:#}")));
                    }
                }
                continue;
            }
            if let Err(e) = self.step(commands, out) {
                out.send(Message::Error(format!("training stopped: {e:#}")));
                self.set_state(RunState::Stopped, out);
            }
        }
    }

    fn set_state(&mut self, state: RunState, out: &Outbox) {
        if self.state != state {
            self.state = state;
            out.send(Message::State(state));
        }
    }

    /// A `Job::Resumable` becomes the training session it stands for (what the commands that
    /// train or save need), on the scene and photos read when it was opened; its checkpoint is
    /// read now.
    fn ensure_trainer(&mut self) -> anyhow::Result<()> {
        let Job::Resumable { run, name, config, views, .. } = &mut self.job else { return Ok(()) };
        let views = views.take();
        let Some((job, _)) = resume_run(&self.gpu, run, name, Some(config.clone()), views)? else {
            bail!("{}: the run no longer names its scene (source.json)", run.display());
        };
        self.job = job;
        Ok(())
    }

    fn handle(&mut self, command: Command, out: &Outbox) -> anyhow::Result<()> {
        let trains = matches!(self.job, Job::Train { .. } | Job::Resumable { .. });
        let needs_trainer = match &command {
            Command::Start | Command::Resume => self.state == RunState::Paused,
            Command::ReplaceModel(_) | Command::Save(_) => true,
            _ => false,
        };
        if needs_trainer {
            self.ensure_trainer()?;
        }
        match command {
            Command::Start | Command::Resume if trains && matches!(self.state, RunState::Ready | RunState::Paused) => {
                self.rate = RateMeter::default();
                self.set_state(RunState::Running, out);
            }
            Command::Pause if self.state == RunState::Running => {
                self.set_state(RunState::Paused, out);
                self.snapshot(out)?;
            }
            Command::Stop if trains && matches!(self.state, RunState::Ready | RunState::Running | RunState::Paused) => {
                self.set_state(RunState::Stopped, out);
                self.snapshot(out)?;
            }
            Command::ReplaceModel(params) => {
                let Job::Train { trainer, .. } = &mut self.job else {
                    bail!("this model is not being trained: nothing to continue from the edits");
                };
                trainer.replace_params(&params)?;
                // The viewer sees the model it will now watch train.
                self.snapshot(out)?;
            }
            Command::YieldToViewer(on) => set_yielding(&mut self.yielding, &mut self.rate, on),
            Command::SetIterations(n) => match &mut self.job {
                Job::Train { trainer, config, .. } => {
                    let n = n.max(trainer.step_count()).max(1);
                    trainer.config.iterations = n;
                    config.iterations = n;
                    if self.state == RunState::Finished && !trainer.is_done() {
                        self.set_state(RunState::Paused, out);
                    }
                }
                Job::Resumable { config, step, .. } => {
                    config.iterations = n.max(*step).max(1);
                    if self.state == RunState::Finished && *step < config.iterations {
                        self.set_state(RunState::Paused, out);
                    }
                }
                Job::View { .. } => {}
            },
            Command::Save(dir) => {
                let Job::Train { trainer, config, source, .. } = &self.job else {
                    bail!("nothing to save: this model is not being trained (use Export PLY)");
                };
                if holds_run(&dir) && !self.home.as_deref().is_some_and(|home| crate::cli::same_path(home, &dir)) {
                    bail!("{}: holds another run; save into an empty folder, or into this run's own folder", dir.display());
                }
                crate::cli::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
                save_resumable(&dir, trainer, config.min_code_usage)?;
                crate::cli::write_atomic(&dir.join("config.json"), serde_json::to_string_pretty(config)?.as_bytes())
                    .with_context(|| format!("writing {}", dir.join("config.json").display()))?;
                source.write(&dir)?;
                self.home = Some(dir.clone());
                out.send(Message::Saved(dir));
            }
            Command::Export(path) => {
                match &self.job {
                    Job::Train { trainer, config, .. } => crate::model::write_model_file(&path, &crate::cli::train::trained_model(trainer, config.min_code_usage)?)?,
                    Job::Resumable { cloud, .. } | Job::View { cloud, .. } => crate::model::write_model_file(&path, cloud)?,
                }
                out.send(Message::Saved(path));
            }
            // Commands that do not apply in this state (pause while paused...) change nothing.
            _ => {}
        }
        Ok(())
    }

    fn step(&mut self, commands: &Receiver<Command>, out: &Outbox) -> anyhow::Result<()> {
        let Job::Train { trainer, test, .. } = &mut self.job else {
            self.state = RunState::ViewOnly;
            return Ok(());
        };
        if trainer.is_done() {
            // Final metrics and model first, so whoever sees `Finished` sees them too.
            let iteration = trainer.step_count();
            self.evaluate(out)?;
            self.snapshot(out)?;
            self.set_state(RunState::Finished, out);
            out.send(Message::Finished { iteration });
            return Ok(());
        }
        let started = Instant::now();
        let (yielding, rate, deferred) = (&mut self.yielding, &mut self.rate, &mut self.deferred);
        let mut waited = Duration::ZERO;
        let stats = trainer.step_with_breaks(&mut || waited += between_phases(commands, yielding, rate, deferred))?;
        let step_ms = (started.elapsed() - waited).as_secs_f64() * 1e3;
        let rate = self.rate.tick(stats.step);
        for w in stats.warnings {
            out.send(Message::Warning(w));
        }
        out.send(Message::Stats(Stats {
            iteration: stats.step,
            loss: stats.loss.loss,
            psnr: stats.loss.psnr(),
            num_gaussians: stats.num_gaussians,
            iterations_per_second: rate,
            step_ms,
            gpu_memory: self.gpu.memory_in_use(),
        }));
        let eval_due = self.eval_every > 0 && !test.is_empty() && stats.step % self.eval_every == 0;
        if eval_due {
            self.evaluate(out)?;
        }
        if self.last_snapshot.elapsed() >= SNAPSHOT_INTERVAL {
            self.snapshot(out)?;
        }
        Ok(())
    }

    fn evaluate(&mut self, out: &Outbox) -> anyhow::Result<()> {
        if let Job::Train { trainer, test, .. } = &mut self.job {
            if !test.is_empty() {
                let metrics = trainer.evaluate(test)?;
                let iteration = trainer.step_count();
                trainer.history.record_test(iteration, metrics.psnr);
                out.send(Message::Eval { iteration, metrics });
            }
        }
        Ok(())
    }

    fn snapshot(&mut self, out: &Outbox) -> anyhow::Result<()> {
        self.last_snapshot = Instant::now();
        let snapshot = match &self.job {
            Job::Train { trainer, config, .. } => {
                let segmentation = match trainer.segmentation() {
                    Some(seg) => {
                        let ids = if self.state == RunState::Running && !trainer.is_done() {
                            Vec::new()
                        } else {
                            seg.ids(trainer.model().buffer(ParamGroup::Extra), trainer.num_gaussians(), config.extra_channels, config.min_code_usage)?
                        };
                        Some(Arc::new(SegmentationSnapshot { levels: seg.levels.clone(), codebooks: seg.inference_codebooks(config.min_code_usage)?, ids }))
                    }
                    None => None,
                };
                Snapshot {
                    iteration: trainer.step_count(),
                    params: Arc::new(trainer.model().download_flat(&self.gpu)?),
                    sh_degree: config.active_sh_degree(trainer.step_count()),
                    background: config.background,
                    segmentation,
                }
            }
            Job::Resumable { cloud, segmentation, config, step, .. } => Snapshot {
                iteration: *step,
                params: Arc::new(FlatParams::from_cloud(cloud)),
                sh_degree: config.active_sh_degree(*step),
                background: config.background,
                segmentation: segmentation.clone(),
            },
            Job::View { cloud, segmentation } => Snapshot {
                iteration: 0,
                params: Arc::new(FlatParams::from_cloud(cloud)),
                sh_degree: cloud.sh_degree,
                background: [0.0; 3],
                segmentation: segmentation.clone(),
            },
        };
        out.send(Message::Snapshot(snapshot));
        Ok(())
    }
}

/// Between a training step's phases: takes the commands that arrived. A yield to the viewer is
/// waited out here, so the viewer's frames do not queue behind the rest of the step; any other
/// command is kept in `deferred` for after the step, and ends the wait. Returns the time waited.
fn between_phases(commands: &Receiver<Command>, yielding: &mut bool, rate: &mut RateMeter, deferred: &mut VecDeque<Command>) -> Duration {
    let mut waited = Duration::ZERO;
    loop {
        let next = if *yielding && deferred.is_empty() {
            let t = Instant::now();
            let c = commands.recv().ok();
            waited += t.elapsed();
            c
        } else {
            commands.try_recv().ok()
        };
        match next {
            Some(Command::YieldToViewer(on)) => set_yielding(yielding, rate, on),
            Some(other) => deferred.push_back(other),
            None => return waited,
        }
    }
}

fn set_yielding(yielding: &mut bool, rate: &mut RateMeter, on: bool) {
    if *yielding && !on {
        // The pause is not training speed.
        rate.restart();
    }
    *yielding = on;
}

/// Iterations per second over roughly the last second.
#[derive(Default)]
struct RateMeter {
    window_start: Option<(Instant, u32)>,
    rate: f64,
}

impl RateMeter {
    /// Starts a new window at the next tick, keeping the last rate until then.
    fn restart(&mut self) {
        self.window_start = None;
    }

    fn tick(&mut self, step: u32) -> f64 {
        let now = Instant::now();
        match self.window_start {
            None => self.window_start = Some((now, step)),
            Some((t0, s0)) => {
                let dt = now.duration_since(t0).as_secs_f64();
                if dt >= 1.0 || self.rate == 0.0 && dt > 0.0 {
                    self.rate = (step - s0) as f64 / dt;
                }
                if dt >= 1.0 {
                    self.window_start = Some((now, step));
                }
            }
        }
        self.rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_yield_between_phases_holds_the_step_until_it_ends_or_another_command_comes() {
        let (tx, rx) = mpsc::channel();
        let (mut yielding, mut rate, mut deferred) = (false, RateMeter::default(), VecDeque::new());
        // Nothing waiting: the step goes on at once.
        assert_eq!(between_phases(&rx, &mut yielding, &mut rate, &mut deferred), Duration::ZERO);

        // A yield holds the step until the viewer lets go.
        tx.send(Command::YieldToViewer(true)).unwrap();
        let sender = tx.clone();
        let release = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(150));
            sender.send(Command::YieldToViewer(false)).unwrap();
        });
        let waited = between_phases(&rx, &mut yielding, &mut rate, &mut deferred);
        release.join().unwrap();
        assert!(waited >= Duration::from_millis(100), "waited only {waited:?}");
        assert!(!yielding && deferred.is_empty());

        // Any other command during a yield ends the wait and is kept for after the step; the
        // yield itself stays on. (A wrong wait would last until the release a second later.)
        tx.send(Command::YieldToViewer(true)).unwrap();
        let pause = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(100));
            tx.send(Command::Pause).unwrap();
            std::thread::sleep(Duration::from_millis(1000));
            let _ = tx.send(Command::YieldToViewer(false));
        });
        let waited = between_phases(&rx, &mut yielding, &mut rate, &mut deferred);
        assert!(waited < Duration::from_millis(900), "waited {waited:?} past the pause");
        assert!(yielding);
        assert_eq!(deferred.iter().collect::<Vec<_>>(), vec![&Command::Pause]);
        pause.join().unwrap();

        // With a command waiting for the step's end, later breaks do not block, yielding or not.
        let (tx, rx) = mpsc::channel();
        let late = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(500));
            let _ = tx.send(Command::YieldToViewer(false));
        });
        assert_eq!(between_phases(&rx, &mut yielding, &mut rate, &mut deferred), Duration::ZERO);
        late.join().unwrap();
    }
}
