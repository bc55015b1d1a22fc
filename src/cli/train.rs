//! `unilift train`: train a scene folder headless, with progress, checkpoints and resume.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context};
use rayon::prelude::*;

use super::{write_atomic, SceneArgs};
use crate::gpu::context::format_memory;
use crate::model::{init, ply, GaussianCloud};
use crate::scene::{self, LoadOptions, Scene};
use crate::train::{Checkpoint, ImageView, TrainConfig, Trainer, ViewMetrics};

#[derive(clap::Args, Debug, Clone, Default)]
pub struct TrainArgs {
    /// Scene folder: COLMAP (`sparse/0` + `images/`) or NeRF (`transforms.json`), optionally with
    /// `object_mask*/` instance masks and `splits.json`.
    pub scene: PathBuf,
    /// Run folder to write (config.json, checkpoint, point_cloud.ply, metrics.json)
    /// [default: run]. With `--resume RUN`: a new folder to continue into, leaving RUN as it
    /// was (default: RUN itself).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Training iterations [default: 30000, or the config file's].
    #[arg(long)]
    pub iters: Option<u32>,
    #[command(flatten)]
    pub scene_args: SceneArgs,
    /// Random seed (initialisation, view order).
    #[arg(long)]
    pub seed: Option<u64>,
    /// JSON file with `TrainConfig` fields (any subset; see config.json of a run for all).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Extra per-Gaussian channels to blend when the scene has no masks, a multiple of 4 up to
    /// 256 (with masks: 16 per mask level, set automatically).
    #[arg(long, value_parser = crate::cli::parse_channels)]
    pub channels: Option<usize>,
    /// Segmentation method or ablation (used when the scene has `object_mask*/`).
    #[arg(long, value_enum)]
    pub method: Option<crate::train::config::Method>,
    /// Codes per mask level (L, 2 to 65536); should exceed the number of masks in a view (the
    /// masks beyond it share a code, with a warning).
    #[arg(long)]
    pub codebook_size: Option<usize>,
    /// Train RGB only, even when the scene has masks.
    #[arg(long)]
    pub no_segment: bool,
    /// Mask levels to train (default: every level the scene has), e.g. `--levels object`.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub levels: Option<Vec<super::render::LevelArg>>,
    /// Pixels per view for the codebook terms (0 = all, the released code); fewer is faster on
    /// slow devices.
    #[arg(long)]
    pub codebook_pixels: Option<usize>,
    /// Save a resumable checkpoint every N iterations (0 = only at the end and on Ctrl-C).
    #[arg(long, default_value_t = 0)]
    pub save_every: u32,
    /// Continue the run in this folder from its checkpoint (its config.json is reused);
    /// `--iters` is the total count, so it must exceed the checkpoint's iteration.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Train from scratch into `--out` even when it holds a run already, replacing it (without
    /// this, train refuses to write over a run).
    #[arg(long)]
    pub overwrite: bool,
    /// GPU adapter: index or part of the name (see `unilift adapters`).
    #[arg(long)]
    pub adapter: Option<String>,
    /// No progress bar (log lines every 100 iterations instead).
    #[arg(long)]
    pub quiet: bool,
}

/// The results a run writes to `metrics.json`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunMetrics {
    pub scene: String,
    pub iterations: u32,
    /// Iterations trained by this invocation (fewer than `iterations` when it resumed).
    pub iterations_this_run: u32,
    /// Training time of this invocation; `iterations_per_second` is over the same iterations.
    pub wall_seconds: f64,
    pub iterations_per_second: f64,
    /// Training time of all `iterations`, summed over the invocations that resumed one another;
    /// null when an earlier one left no metrics (saved from the viewer, or stopped with Ctrl-C).
    pub total_wall_seconds: Option<f64>,
    /// Mean wall time of this run's last tenth of iterations (at least one): the cost per
    /// iteration once densification has grown the model, which a short run's mean hides.
    pub tail_seconds_per_iteration: Option<f64>,
    pub num_gaussians: usize,
    /// Most device memory the run's buffers and textures held at the end of a step.
    pub peak_gpu_memory_bytes: u64,
    pub adapter: String,
    pub train_views: usize,
    pub test_views: usize,
    pub test: Option<ViewMetrics>,
    pub train: ViewMetrics,
    pub resolution: [u32; 2],
    /// Iterations whose non-finite loss or gradient made the guard skip the update.
    pub skipped_iterations: u32,
}

pub fn load_images(views: &[scene::View], background: [f32; 3]) -> anyhow::Result<Vec<ImageView>> {
    views
        .par_iter()
        .map(|v| {
            let image = scene::load_image(v, background)?;
            Ok(ImageView { stem: v.stem.clone(), camera: v.camera.clone(), image: Arc::new(image), masks: v.masks.clone() })
        })
        .collect()
}

/// Initial Gaussians: the scene's points, or random points in the cameras' frusta.
pub fn initial_cloud(scene: &Scene, config: &TrainConfig) -> GaussianCloud {
    let points = match &scene.points {
        Some(p) if !p.positions.is_empty() => p.clone(),
        _ => {
            let cams: Vec<_> = scene.train.iter().map(|v| v.camera.clone()).collect();
            eprintln!("no SfM points in the scene: {} random points inside the camera frusta", config.random_init_points);
            init::random_in_frusta(&cams, config.random_init_points, config.seed)
        }
    };
    let mut cloud = init::from_points(&points, config.sh_degree);
    if config.extra_channels > 0 {
        cloud.extra_channels = config.extra_channels;
        cloud.extra = random_features(cloud.len() * config.extra_channels, config.seed);
    }
    cloud
}

/// A scene read for training: its images and a trainer on its initial cloud, with segmentation
/// on every mask level `config` asks for (16 feature channels each, set in `config`).
pub struct SceneTraining {
    pub scene: Scene,
    pub config: TrainConfig,
    pub levels: Vec<crate::scene::MaskLevel>,
    pub train: Vec<ImageView>,
    pub test: Vec<ImageView>,
    pub trainer: Trainer,
}

/// A scene folder read with its photos (the masks stay on disk).
pub struct SceneViews {
    pub scene: Scene,
    pub train: Vec<ImageView>,
    pub test: Vec<ImageView>,
}

/// Reads `scene_path` and its photos (in parallel); the views share their pixels (`Arc`) with
/// the trainer and the viewer.
pub fn load_scene_views(scene_path: &Path, options: &LoadOptions) -> anyhow::Result<SceneViews> {
    let scene = scene::load_scene(scene_path, options)?;
    let train = load_images(&scene.train, options.background)?;
    let test = load_images(&scene.test, options.background)?;
    Ok(SceneViews { scene, train, test })
}

/// Loads `scene_path` and builds the trainer that `train`, the viewer and a reopened run share.
pub fn scene_training(ctx: &crate::gpu::GpuContext, scene_path: &Path, options: &LoadOptions, config: TrainConfig) -> anyhow::Result<SceneTraining> {
    scene_training_with(ctx, scene_path, load_scene_views(scene_path, &config.load_options(options))?, config)
}

/// `scene_training` on a scene already read from `scene_path` (a reopened run shown before it
/// trains on).
pub fn scene_training_with(ctx: &crate::gpu::GpuContext, scene_path: &Path, views: SceneViews, mut config: TrainConfig) -> anyhow::Result<SceneTraining> {
    let SceneViews { scene, train, test } = views;
    if scene.train.is_empty() {
        // The scene's warnings (skipped frames...) usually say why.
        let why: String = scene.warnings.iter().map(|w| format!("; {w}")).collect();
        bail!("{}: the scene has no training views{why}", scene_path.display());
    }
    // Segmentation whenever the scene has masks (every level it has, unless narrowed).
    let levels = if config.segment { config.levels_of(&scene.mask_levels).map_err(|e| anyhow::anyhow!("{}: {e}", scene_path.display()))? } else { Vec::new() };
    if !levels.is_empty() {
        config.extra_channels = levels.len() * crate::train::contrastive::FEATURE_DIM;
        check_masks_decode(&train, &levels)?;
    }
    let initial = initial_cloud(&scene, &config);
    if initial.is_empty() {
        bail!("{}: no initial Gaussians: the scene has no SfM points and the configuration's random_init_points is 0", scene_path.display());
    }
    let trainer = Trainer::new(ctx, &initial, train.clone(), config.clone())?.with_segmentation(levels.clone())?;
    Ok(SceneTraining { scene, config, levels, train, test, trainer })
}

/// Decodes every mask training will read (in parallel; they stay on disk): loading checked only
/// their headers, and a damaged one should stop training before it starts, not when its view
/// first comes up.
fn check_masks_decode(views: &[ImageView], levels: &[crate::scene::MaskLevel]) -> anyhow::Result<()> {
    let masks: Vec<(&Path, u32, u32)> = views
        .iter()
        .flat_map(|v| v.masks.iter().filter(|(l, _)| levels.contains(l)).map(move |(_, p)| (p.as_path(), v.camera.width, v.camera.height)))
        .collect();
    masks.par_iter().try_for_each(|&(path, w, h)| crate::scene::masks::load_mask(path, w, h).map(drop))?;
    Ok(())
}

/// The views' training sizes: "64x48", or the most common first and then the others with
/// their counts ("64x48 (3 views at 32x24)").
fn view_sizes(scene: &Scene) -> String {
    let mut counts: std::collections::BTreeMap<(u32, u32), usize> = Default::default();
    for v in scene.all_views() {
        *counts.entry((v.camera.width, v.camera.height)).or_default() += 1;
    }
    let mut sizes: Vec<((u32, u32), usize)> = counts.into_iter().collect();
    sizes.sort_by_key(|&(_, n)| std::cmp::Reverse(n));
    let Some((((w, h), _), others)) = sizes.split_first() else { return "no size".into() };
    let others: Vec<String> = others.iter().map(|((w, h), n)| format!("{n} view{} at {w}x{h}", if *n == 1 { "" } else { "s" })).collect();
    if others.is_empty() {
        format!("{w}x{h}")
    } else {
        format!("{w}x{h} ({})", others.join(", "))
    }
}

/// Instance features start uniform in ±1.7725 (released Unified-Lift code).
pub fn random_features(count: usize, seed: u64) -> Vec<f32> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed ^ 0xfea7);
    (0..count).map(|_| rng.random_range(-1.7725f32..1.7725)).collect()
}

/// A training configuration file (a run's `config.json`, or `--config`).
pub fn read_config(path: &Path) -> anyhow::Result<TrainConfig> {
    read_config_over(&TrainConfig::default(), path)
}

/// The fields of configuration file `path` laid over `base` (for `--config` on a resume, the
/// run's configuration): the fields it does not name keep `base`'s values.
pub fn read_config_over(base: &TrainConfig, path: &Path) -> anyhow::Result<TrainConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    // serde would also read a JSON array into the struct, field by field in order.
    let value: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", path.display()))?;
    let serde_json::Value::Object(fields) = value else {
        bail!("{}: a training configuration is a JSON object of `TrainConfig` fields", path.display());
    };
    let mut merged = serde_json::to_value(base)?;
    merged.as_object_mut().expect("a TrainConfig serialises to an object").extend(fields);
    serde_json::from_value(merged).with_context(|| format!("{}: not a valid training configuration", path.display()))
}

fn load_config(args: &TrainArgs) -> anyhow::Result<TrainConfig> {
    let mut config = match (&args.resume, &args.config) {
        (Some(run), Some(p)) => read_config_over(&read_config(&run.join("config.json"))?, p)?,
        (None, Some(p)) => read_config(p)?,
        (Some(run), None) => read_config(&run.join("config.json"))?,
        (None, None) => TrainConfig::default(),
    };
    if let Some(i) = args.iters {
        config.iterations = i;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(c) = args.channels {
        config.extra_channels = c;
    }
    if let Some(m) = args.method {
        m.apply(&mut config);
    }
    if let Some(l) = args.codebook_size {
        config.codebook_size = l;
    }
    if args.no_segment {
        config.segment = false;
    }
    if let Some(levels) = &args.levels {
        config.mask_levels = levels.iter().map(|l| l.level()).collect();
    }
    if let Some(n) = args.codebook_pixels {
        config.codebook_pixels = n;
    }
    config.validate().map_err(|e| anyhow::anyhow!("invalid configuration: {e}"))?;
    Ok(config)
}

/// Beside every run: the scene it trains on and how that was read.
const RUN_SOURCE: &str = "source.json";

/// The scene a run folder was trained on and how it was read: `source.json`, which `train` and
/// the app's Save write; for older runs, `metrics.json` (the scene and the training
/// resolution). The viewer reopens a run with it as a training session.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct RunSource {
    pub scene: PathBuf,
    pub options: LoadOptions,
}

impl RunSource {
    /// Written with an absolute scene path, so that the run opens from anywhere.
    pub fn write(&self, run: &Path) -> anyhow::Result<()> {
        let scene = std::fs::canonicalize(&self.scene).unwrap_or_else(|_| self.scene.clone());
        let record = RunSource { scene, options: self.options.clone() };
        write_atomic(&run.join(RUN_SOURCE), serde_json::to_string_pretty(&record)?.as_bytes()).with_context(|| format!("writing {}", run.join(RUN_SOURCE).display()))
    }

    pub fn of_run(run: &Path) -> anyhow::Result<Option<RunSource>> {
        let source_path = run.join(RUN_SOURCE);
        if let Ok(text) = std::fs::read_to_string(&source_path) {
            return Ok(Some(serde_json::from_str(&text).with_context(|| format!("{}: not a valid run source", source_path.display()))?));
        }
        let metrics_path = run.join("metrics.json");
        let Ok(text) = std::fs::read_to_string(&metrics_path) else { return Ok(None) };
        let metrics: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", metrics_path.display()))?;
        let Some(scene) = metrics["scene"].as_str() else { return Ok(None) };
        let max_side = metrics["resolution"].as_array().and_then(|r| r.iter().filter_map(|v| v.as_u64()).max()).map(|v| v as u32);
        Ok(Some(RunSource { scene: PathBuf::from(scene), options: LoadOptions { max_side, ..LoadOptions::default() } }))
    }
}

/// Puts run `run`'s checkpoint `ckpt` (parameters, Adam moments, iteration; `load_checkpoint`)
/// and the codebooks of the trainer's mask levels into a trainer built for its scene and
/// configuration.
pub fn restore_run(trainer: &mut Trainer, run: &Path, ckpt: &Checkpoint) -> anyhow::Result<()> {
    let (history, warning) = crate::train::history::TrainingHistory::read(run);
    if let Some(w) = warning {
        eprintln!("warning: {w}");
    }
    trainer.history = history.until(ckpt.step);
    let channels = trainer.config().extra_channels;
    if ckpt.params.extra_channels != channels {
        let levels = trainer.segmentation().map(|s| format!(" ({:?})", s.levels)).unwrap_or_default();
        bail!(
            "{}: the checkpoint has {} feature channels per Gaussian, this scene and these flags give {channels}{levels}; resume it with the mask levels it was trained with",
            run.join(CHECKPOINT_FILE).display(),
            ckpt.params.extra_channels
        );
    }
    let codes = trainer.config().codebook_size;
    let trained_codebooks = trainer.config().codebook;
    let Some(seg) = trainer.segmentation_mut() else {
        // Going on without its masks would train the features of nothing and drop its ids.
        if CodebookFile::path(run).exists() {
            bail!(
                "{}: the run was trained with instance masks (it has codebook.json), but it would resume without segmentation (no object_mask* folders in the scene, or --no-segment); resume it on its scene with its masks",
                run.display()
            );
        }
        return trainer.restore(ckpt).map_err(Into::into);
    };
    if !trained_codebooks {
        // The clustering baseline: codebook.json holds the clusters of the run's end, which the
        // end of this run computes afresh; the training codebooks are never used.
        return trainer.restore(ckpt).map_err(Into::into);
    }
    let (values, usage) = read_codebooks(run, &seg.levels)?;
    if let Some(v) = values.iter().find(|v| v.len() != codes * crate::train::contrastive::FEATURE_DIM) {
        bail!(
            "{}: its codebooks have {} codes, the configuration {codes}; a resumed run keeps its codebook size",
            CodebookFile::path(run).display(),
            v.len() / crate::train::contrastive::FEATURE_DIM
        );
    }
    seg.set_codebooks(&values);
    seg.set_usage(&usage);
    trainer.restore(ckpt)?;
    Ok(())
}

/// The checkpoint's file in a run folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";

/// The codebooks' file in a run folder (`CodebookFile`).
pub const CODEBOOK_FILE: &str = "codebook.json";

pub fn save_checkpoint(out: &Path, ckpt: &Checkpoint) -> anyhow::Result<()> {
    write_atomic(&out.join(CHECKPOINT_FILE), &ckpt.to_bytes()).with_context(|| format!("writing {}", out.join(CHECKPOINT_FILE).display()))
}

/// What a run needs to be resumed where training stands, its checkpoint and its codebooks, and
/// the model they make (`point_cloud.ply` with its instance ids), so that the run's files agree
/// with one another whenever it stops.
pub fn save_resumable(out: &Path, trainer: &Trainer, min_usage: f32) -> anyhow::Result<()> {
    save_checkpoint(out, &trainer.checkpoint()?)?;
    save_codebooks(out, trainer, min_usage)?;
    trainer.history.write(out)?;
    // The clustering baseline has no ids before its clusters, computed at the end.
    let model = if trainer.config().codebook { trained_model(trainer, min_usage)? } else { trainer.cloud()? };
    ply::write_ply(&out.join(MODEL_FILE), &model).map_err(Into::into)
}

/// A log-scale, opacity logit, SH coefficient or feature this large means training diverged.
const DIVERGED_VALUE: f32 = 1e6;

/// The model file in a run folder.
pub const MODEL_FILE: &str = "point_cloud.ply";

/// The trainer's model with each Gaussian's instance id per level (the argmax of its feature
/// against the level's codebook, leaving out codes used less than `min_usage`).
pub fn trained_model(trainer: &Trainer, min_usage: f32) -> anyhow::Result<GaussianCloud> {
    let mut cloud = trainer.cloud()?;
    if let Some(seg) = trainer.segmentation() {
        let ids = seg.ids(trainer.model().buffer(crate::render::ParamGroup::Extra), cloud.len(), cloud.extra_channels, min_usage)?;
        crate::edit::set_instance_ids(&mut cloud, &seg.levels, &ids);
    }
    Ok(cloud)
}

/// What a run folder holds of its training (not its renders or the user's files): what a fresh
/// run with `--overwrite` removes before it starts, so that no file of the old run is taken for
/// one of the new (a checkpoint that the new config.json does not describe).
const RUN_FILES: [&str; 6] = [CHECKPOINT_FILE, MODEL_FILE, "point_cloud.names.json", "metrics.json", CODEBOOK_FILE, crate::train::history::HISTORY_FILE];

fn remove_run_files(dir: &Path) -> anyhow::Result<()> {
    for name in RUN_FILES {
        let path = dir.join(name);
        match std::fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e).with_context(|| format!("removing {} of the run replaced", path.display())),
            _ => {}
        }
    }
    Ok(())
}

/// Whether `dir` holds a run (its checkpoint or its model file), which a new run or a save of
/// another must not replace unasked.
pub fn holds_run(dir: &Path) -> bool {
    dir.join(CHECKPOINT_FILE).exists() || dir.join(MODEL_FILE).exists()
}

pub fn load_checkpoint(run: &Path) -> anyhow::Result<Checkpoint> {
    let path = run.join(CHECKPOINT_FILE);
    if !path.exists() && run.join("config.json").is_file() {
        bail!("{}: the run has no checkpoint: it stopped before saving one (killed, or ended before its first save); train it afresh with `--overwrite`", path.display());
    }
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    Checkpoint::from_bytes(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// A line above the progress bar, or on stderr when the bar is hidden (`--quiet`, no
/// terminal), where indicatif would drop it.
fn print_line(bar: &indicatif::ProgressBar, line: &str) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

/// Where the run is written: `--out`, else the resumed run, else `run`. A fresh run goes into
/// a folder holding a run only with `--overwrite`; a different folder to resume into must not
/// hold one at all.
fn run_folder(args: &TrainArgs) -> anyhow::Result<PathBuf> {
    let out = match (&args.out, &args.resume) {
        (Some(out), _) => out.clone(),
        (None, Some(run)) => run.clone(),
        (None, None) => PathBuf::from("run"),
    };
    let Some(run) = &args.resume else {
        if holds_run(&out) && !args.overwrite {
            bail!(
                "{}: holds a run already; continue it with `--resume {}`, pass `--overwrite` to replace it, or choose another --out",
                out.display(),
                out.display()
            );
        }
        return Ok(out);
    };
    if super::same_path(run, &out) {
        return Ok(run.clone());
    }
    if holds_run(&out) {
        bail!("{}: holds a run already; to continue {} into it, choose an empty or new folder (or resume {} itself)", out.display(), run.display(), out.display());
    }
    Ok(out)
}

/// Copies the files of run folder `from` (not its subfolders, such as renders) into `to`, so
/// that a resumed run written there starts as a copy and `from` stays as it was.
fn copy_run(from: &Path, to: &Path) -> anyhow::Result<()> {
    super::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for entry in std::fs::read_dir(from).with_context(|| format!("reading {}", from.display()))? {
        let path = entry?.path();
        if path.is_file() {
            let name = path.file_name().context("a file without a name")?;
            let target = to.join(name);
            // Copied under another name, then renamed: a copy cut short is never taken for the file.
            let partial = to.join(format!(".{}.partial", name.to_string_lossy()));
            std::fs::copy(&path, &partial).with_context(|| format!("copying {} to {}", path.display(), partial.display()))?;
            std::fs::rename(&partial, &target).with_context(|| format!("renaming {} to {}", partial.display(), target.display()))?;
        }
    }
    Ok(())
}

pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    run_on(args, &mut super::SharedGpu::default())
}

/// `run` on `gpu`'s context (made here if it has none yet).
pub fn run_on(args: &TrainArgs, gpu: &mut super::SharedGpu) -> anyhow::Result<()> {
    let config = load_config(args)?;
    let out = run_folder(args)?;
    // Nothing written before the inputs are known to load: a failed run leaves no empty folder.
    let ctx = gpu.get(args.adapter.as_deref())?;

    // A resumed run reads its scene as it was read (source.json) unless a flag says otherwise.
    let recorded = match &args.resume {
        Some(run) => RunSource::of_run(run).ok().flatten().map(|s| s.options),
        None => None,
    };
    let (scene_options, changed) = args.scene_args.load_options_over(&recorded.clone().unwrap_or_default());
    if recorded.is_some() {
        for note in changed {
            eprintln!("warning: the resumed run reads its scene differently: {note}");
        }
    }
    // Transparent photos are composited over the background the renders have.
    let load_options = LoadOptions { background: config.background, ..scene_options };
    let SceneTraining { scene, config, levels, train: train_views, test: test_views, mut trainer } = scene_training(&ctx, &args.scene, &load_options, config)?;
    for w in &scene.warnings {
        eprintln!("warning: {w}");
    }
    let first = &scene.train[0].camera;
    eprintln!("scene: {} training and {} test views at {}", scene.train.len(), scene.test.len(), view_sizes(&scene));
    if !levels.is_empty() {
        eprintln!("segmentation: masks {:?}, {} feature channels, codebooks of {}", levels, config.extra_channels, config.codebook_size);
    }
    if let Some(run) = &args.resume {
        if let Ok(Some(source)) = RunSource::of_run(run) {
            if !super::same_path(&source.scene, &args.scene) {
                eprintln!("warning: {} was trained on {}; it goes on on {}", run.display(), source.scene.display(), args.scene.display());
            }
        }
        let ckpt = load_checkpoint(run)?;
        if ckpt.step >= config.iterations {
            bail!(
                "{}: the checkpoint is at iteration {} already; `--iters` counts from the start, so pass more than {} to train further",
                run.display(),
                ckpt.step,
                ckpt.step
            );
        }
        restore_run(&mut trainer, run, &ckpt)?;
        let into = if out != *run {
            copy_run(run, &out)?;
            format!(" from {}, into {} ({} stays as it was)", run.display(), out.display(), run.display())
        } else {
            String::new()
        };
        eprintln!("resumed at iteration {} with {} Gaussians{into}", ckpt.step, ckpt.params.count);
    }
    super::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    if args.resume.is_none() && holds_run(&out) {
        // `--overwrite` (run_folder refused it otherwise).
        eprintln!("replacing the run in {} (--overwrite)", out.display());
        remove_run_files(&out)?;
    }
    write_atomic(&out.join("config.json"), serde_json::to_string_pretty(&config)?.as_bytes()).with_context(|| format!("writing {}", out.join("config.json").display()))?;
    RunSource { scene: args.scene.clone(), options: load_options }.write(&out)?;

    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupted.clone();
        // A second handler registration (tests calling run twice) is harmless to ignore.
        let _ = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst));
    }

    let start_step = trainer.step_count();
    let bar = if args.quiet { indicatif::ProgressBar::hidden() } else { indicatif::ProgressBar::new(config.iterations as u64) };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}] {msg}")
            .expect("valid template"),
    );
    bar.set_position(start_step as u64);
    let started = Instant::now();
    let mut last_psnr = 0.0;
    let mut peak_memory = ctx.memory_in_use();
    // (Grows as needed: a huge --iters must not reserve its memory up front.)
    let mut step_ends = Vec::with_capacity(config.iterations.saturating_sub(start_step).min(1 << 16) as usize);
    while !trainer.is_done() {
        if interrupted.load(Ordering::SeqCst) {
            bar.abandon_with_message("interrupted");
            save_resumable(&out, &trainer, config.min_code_usage)?;
            eprintln!("interrupted at iteration {}: checkpoint saved; continue with `unilift train {} --resume {}`",
                trainer.step_count(), args.scene.display(), out.display());
            // Unfinished: a script's `train && render` must stop here (130 = ended by SIGINT).
            std::process::exit(130);
        }
        let stats = match trainer.step() {
            Ok(stats) => stats,
            Err(e) => {
                bar.abandon_with_message("stopped");
                // A step that fails has updated nothing (its inputs are read, and non-finite
                // steps skipped, before Adam), so what was trained so far is kept.
                // A step through with finite but enormous values (a learning rate of 1e38)
                // makes every later step non-finite: resuming that model cannot help.
                let diverged = matches!(e, crate::train::trainer::TrainError::NonFinite { .. })
                    .then(|| trainer.cloud().ok().map(|c| c.largest_shape_value()))
                    .flatten()
                    .filter(|&v| v > DIVERGED_VALUE);
                if let Some(value) = diverged {
                    return Err(anyhow::Error::new(e).context(format!(
                        "training diverged by iteration {}: the model holds values up to {value:e}, so resuming it fails the same way; train afresh (`--overwrite`) with lower learning rates",
                        trainer.step_count()
                    )));
                }
                if trainer.step_count() > start_step && save_resumable(&out, &trainer, config.min_code_usage).is_ok() {
                    return Err(anyhow::Error::new(e).context(format!(
                        "training stopped at iteration {}; its checkpoint is saved: fix the cause, then continue with `unilift train {} --resume {}`",
                        trainer.step_count(),
                        args.scene.display(),
                        out.display()
                    )));
                }
                return Err(e.into());
            }
        };
        step_ends.push(started.elapsed().as_secs_f64());
        for w in &stats.warnings {
            print_line(&bar, &format!("warning: {w}"));
        }
        if stats.skipped {
            print_line(&bar, &format!("iteration {}: non-finite loss or gradient (loss {}); the step was skipped", stats.step, stats.loss.loss));
        }
        last_psnr = 0.9 * last_psnr + 0.1 * stats.loss.psnr();
        let memory = ctx.memory_in_use();
        peak_memory = peak_memory.max(memory);
        let done = (stats.step - start_step) as f64;
        let rate = done / started.elapsed().as_secs_f64().max(1e-9);
        bar.set_position(stats.step as u64);
        if stats.step % 10 == 0 || stats.step == config.iterations {
            let seg = stats.segmentation.map(|s| format!(" contrastive {:.1} sparsity {:.3} concentration {:.3}", s.contrastive, s.sparsity, s.concentration)).unwrap_or_default();
            bar.set_message(format!(
                "loss {:.4} psnr {:.2} gaussians {} {:.2} it/s gpu {}{seg}",
                stats.loss.loss,
                last_psnr,
                stats.num_gaussians,
                rate,
                format_memory(memory)
            ));
        }
        if args.quiet && stats.step % 100 == 0 {
            eprintln!("iteration {} loss {:.4} psnr {:.2} gaussians {} {:.2} it/s gpu {}", stats.step, stats.loss.loss, last_psnr, stats.num_gaussians, rate, format_memory(memory));
        }
        if args.save_every > 0 && stats.step % args.save_every == 0 {
            save_resumable(&out, &trainer, config.min_code_usage)?;
        }
    }
    bar.finish();
    let wall = started.elapsed().as_secs_f64();
    let iterations_done = trainer.step_count() - start_step;
    let previous_metrics = std::fs::read_to_string(out.join("metrics.json")).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());

    save_checkpoint(&out, &trainer.checkpoint()?)?;
    if !config.codebook && !levels.is_empty() {
        let cloud = trainer.cloud()?;
        let books = cluster_codebooks(&cloud, levels.len(), config.cluster_min_size, config.seed);
        if let Some(seg) = trainer.segmentation_mut() {
            seg.set_codebooks(&books);
        }
    }
    save_codebooks(&out, &trainer, config.min_code_usage)?;
    ply::write_ply(&out.join(MODEL_FILE), &trained_model(&trainer, config.min_code_usage)?)?;
    let test = if test_views.is_empty() { None } else { Some(trainer.evaluate(&test_views)?) };
    if let Some(t) = &test {
        let step = trainer.step_count();
        trainer.history.record_test(step, t.psnr);
    }
    trainer.history.write(&out)?;
    let train_subset: Vec<ImageView> = train_views.iter().step_by((train_views.len() / 16).max(1)).cloned().collect();
    let train = trainer.evaluate(&train_subset)?;
    let metrics = RunMetrics {
        scene: args.scene.display().to_string(),
        iterations: trainer.step_count(),
        iterations_this_run: iterations_done,
        wall_seconds: wall,
        iterations_per_second: iterations_done as f64 / wall.max(1e-9),
        total_wall_seconds: total_wall_seconds(previous_metrics.as_ref(), start_step, wall),
        tail_seconds_per_iteration: tail_seconds_per_iteration(&step_ends),
        num_gaussians: trainer.num_gaussians(),
        peak_gpu_memory_bytes: peak_memory,
        adapter: ctx.describe(),
        train_views: scene.train.len(),
        test_views: scene.test.len(),
        test,
        train,
        resolution: [first.width, first.height],
        skipped_iterations: trainer.skipped_total,
    };
    write_atomic(&out.join("metrics.json"), serde_json::to_string_pretty(&metrics)?.as_bytes()).with_context(|| format!("writing {}", out.join("metrics.json").display()))?;
    match test {
        Some(t) => eprintln!("test views: PSNR {:.2} dB, SSIM {:.4} ({} views)", t.psnr, t.ssim, t.views),
        None => eprintln!("no test views; training views: PSNR {:.2} dB", train.psnr),
    }
    // Steps skipped now and then, never 20 in a row, can still end in a model that renders
    // nothing: the run is written, but not reported as a success.
    let psnr = test.map_or(train.psnr, |t| t.psnr);
    if !psnr.is_finite() {
        bail!(
            "training diverged: its renders have a PSNR of {psnr} ({} of {iterations_done} steps were skipped as non-finite); {} is written but not usable: train afresh (`--overwrite`) with lower learning rates",
            trainer.skipped_total,
            out.display()
        );
    }
    eprintln!(
        "{} iterations in {:.1} s ({:.2} it/s), {} Gaussians, at most {} of GPU memory; wrote {}",
        iterations_done,
        wall,
        metrics.iterations_per_second,
        metrics.num_gaussians,
        format_memory(peak_memory),
        out.display()
    );
    Ok(())
}

/// The training time of a run's first `start_step` iterations plus this invocation's `wall`:
/// the previous `metrics.json` counts only when it ended exactly at `start_step` (else the
/// checkpoint came from elsewhere, and the earlier time is unknown).
pub fn total_wall_seconds(previous: Option<&serde_json::Value>, start_step: u32, wall: f64) -> Option<f64> {
    if start_step == 0 {
        return Some(wall);
    }
    let previous = previous?;
    if previous["iterations"].as_u64() != Some(start_step as u64) {
        return None;
    }
    // Runs from before `total_wall_seconds` existed trained all their iterations in one go
    // (they did not record a resume).
    let earlier = match previous.get("total_wall_seconds") {
        Some(total) => total.as_f64()?,
        None => previous["wall_seconds"].as_f64()?,
    };
    Some(earlier + wall)
}

/// Mean duration of the last tenth (at least one) of the iterations whose end times, in seconds
/// from the start of the loop, are `ends`.
pub fn tail_seconds_per_iteration(ends: &[f64]) -> Option<f64> {
    let last = *ends.last()?;
    let tail = (ends.len() / 10).max(1);
    let start = if tail == ends.len() { 0.0 } else { ends[ends.len() - 1 - tail] };
    Some((last - start) / tail as f64)
}

/// `codebook.json`: `{"min_usage": u, "levels": [{"level": "Object", "codes": L, "dim": 16,
/// "values": [L·16], "usage": [L]}]}`.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct CodebookFile {
    /// Inference leaves out codes with usage below this (`TrainConfig::min_code_usage`); 0 or
    /// absent = every code.
    #[serde(default)]
    pub min_usage: f32,
    pub levels: Vec<CodebookLevel>,
}

#[derive(serde::Serialize, serde::Deserialize)]
pub struct CodebookLevel {
    pub level: crate::scene::MaskLevel,
    pub codes: usize,
    pub dim: usize,
    pub values: Vec<f32>,
    /// Per code, the running share of training pixels assigned to it (`Codebook::usage`);
    /// absent for codebooks that were not trained by assignment (clustering, older runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub usage: Option<Vec<f32>>,
}

impl CodebookFile {
    /// One 16-d codebook per level, `values[i]` for `levels[i]`.
    pub fn new(levels: &[crate::scene::MaskLevel], values: &[Vec<f32>]) -> CodebookFile {
        CodebookFile { min_usage: 0.0, levels: levels.iter().zip(values).map(|(level, v)| CodebookLevel { level: *level, codes: v.len() / 16, dim: 16, values: v.clone(), usage: None }).collect() }
    }

    /// Attaches each level's code usage and the inference threshold.
    pub fn with_usage(mut self, usage: &[Vec<f64>], min_usage: f32) -> CodebookFile {
        for (level, u) in self.levels.iter_mut().zip(usage) {
            level.usage = Some(u.iter().map(|&x| x as f32).collect());
        }
        self.min_usage = min_usage;
        self
    }

    /// The checked entry of `level`.
    pub fn level(&self, run: &Path, level: crate::scene::MaskLevel) -> anyhow::Result<&CodebookLevel> {
        let path = CodebookFile::path(run);
        let entry = self.levels.iter().find(|e| e.level == level).ok_or_else(|| anyhow::anyhow!("{}: no codebook for {level:?}", path.display()))?;
        if entry.dim != 16 || entry.values.len() != entry.codes * 16 {
            bail!("{}: the {level:?} codebook has {} values for {} codes", path.display(), entry.values.len(), entry.codes);
        }
        if entry.usage.as_ref().is_some_and(|u| u.len() != entry.codes) {
            bail!("{}: the {level:?} codebook has usage for {} of {} codes", path.display(), entry.usage.as_ref().map_or(0, Vec::len), entry.codes);
        }
        Ok(entry)
    }

    /// The codebook of `level` for inference: codes below the file's `min_usage` (or
    /// `min_usage`, when given) left out.
    pub fn inference(&self, run: &Path, level: crate::scene::MaskLevel, min_usage: Option<f32>) -> anyhow::Result<crate::segment::InferenceCodebook> {
        let entry = self.level(run, level)?;
        Ok(crate::segment::InferenceCodebook::with_usage(entry.values.clone(), entry.usage.as_deref(), min_usage.unwrap_or(self.min_usage)))
    }

    /// `<run>/codebook.json`.
    pub fn path(run: &Path) -> PathBuf {
        run.join(CODEBOOK_FILE)
    }

    /// Reads `<run>/codebook.json`.
    pub fn read(run: &Path) -> anyhow::Result<CodebookFile> {
        let path = CodebookFile::path(run);
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: not a codebook file", path.display()))
    }

    /// Writes `<run>/codebook.json` (atomically).
    pub fn write(&self, run: &Path) -> anyhow::Result<()> {
        let path = CodebookFile::path(run);
        write_atomic(&path, serde_json::to_string(self)?.as_bytes()).with_context(|| format!("writing {}", path.display()))
    }
}

/// Writes the trainer's codebooks with their usage (when the assignment recorded any) and the
/// inference threshold `min_usage`.
pub fn save_codebooks(out: &Path, trainer: &Trainer, min_usage: f32) -> anyhow::Result<()> {
    let Some(seg) = trainer.segmentation() else {
        // A colour-only run written over a segmented one: its codebooks would describe features
        // the new model does not have.
        let stale = CodebookFile::path(out);
        if stale.exists() {
            std::fs::remove_file(&stale).with_context(|| format!("removing the stale {}", stale.display()))?;
        }
        return Ok(());
    };
    let file = CodebookFile::new(&seg.levels, &seg.codebook_values()?);
    let usage = seg.usage();
    let file = if usage.iter().flatten().any(|&u| u > 0.0) { file.with_usage(&usage, min_usage) } else { file };
    file.write(out)
}

/// The run's codebook values and usage (empty when none was recorded), level by level.
pub fn read_codebooks(run: &Path, levels: &[crate::scene::MaskLevel]) -> anyhow::Result<(Vec<Vec<f32>>, Vec<Vec<f64>>)> {
    let file = CodebookFile::read(run)?;
    let entries = levels.iter().map(|&l| file.level(run, l)).collect::<anyhow::Result<Vec<_>>>()?;
    let values = entries.iter().map(|e| e.values.clone()).collect();
    let usage = entries.iter().map(|e| e.usage.iter().flatten().map(|&u| f64::from(u)).collect()).collect();
    Ok((values, usage))
}

/// The run's codebooks for inference (see `CodebookFile::inference`), level by level.
pub fn read_inference_codebooks(run: &Path, levels: &[crate::scene::MaskLevel], min_usage: Option<f32>) -> anyhow::Result<Vec<crate::segment::InferenceCodebook>> {
    let file = CodebookFile::read(run)?;
    levels.iter().map(|&l| file.inference(run, l, min_usage)).collect()
}

/// Per-Gaussian features (of the Gaussians with opacity above ½) clustered with HDBSCAN (the
/// contrastive-clustering baseline), one
/// codebook per level: code k is the unit mean direction of cluster k, so that rendering with
/// the usual argmax assigns each pixel its most similar cluster. Code 0 collects noise-free
/// Gaussians when no cluster is found.
pub fn cluster_codebooks(cloud: &GaussianCloud, levels: usize, min_cluster_size: usize, seed: u64) -> Vec<Vec<f32>> {
    use crate::segment::hdbscan::{hdbscan_subsampled, HdbscanParams};
    const D: usize = crate::train::contrastive::FEATURE_DIM;
    // Only Gaussians that show: the many faint ones a short run leaves behind carry untrained
    // features and would drown the clusters in noise.
    let opaque: Vec<usize> = (0..cloud.len()).filter(|&i| cloud.opacity_logits[i] > 0.0).collect();
    let members: Vec<usize> = if opaque.len() >= 2 * min_cluster_size.max(2) { opaque } else { (0..cloud.len()).collect() };
    (0..levels)
        .map(|l| {
            let n = members.len();
            let mut unit = vec![0.0f32; n * D];
            for (row, &i) in members.iter().enumerate() {
                let f = &cloud.extra[i * cloud.extra_channels + l * D..i * cloud.extra_channels + (l + 1) * D];
                let norm = f.iter().map(|v| v * v).sum::<f32>().sqrt() + 1e-6;
                for d in 0..D {
                    unit[row * D + d] = f[d] / norm;
                }
            }
            let params = HdbscanParams { min_cluster_size, min_samples: min_cluster_size.min(16) };
            let labels = hdbscan_subsampled(&unit, D, &params, 8_000, seed);
            let clusters = labels.iter().flatten().map(|&c| c as usize + 1).max().unwrap_or(0).max(1);
            let mut sums = vec![0.0f64; clusters * D];
            let found = labels.iter().any(Option::is_some);
            for (i, label) in labels.iter().enumerate() {
                // Noise joins nothing, unless no cluster was found at all (then one code).
                let c = match (label, found) {
                    (Some(c), _) => *c as usize,
                    (None, false) => 0,
                    (None, true) => continue,
                };
                for d in 0..D {
                    sums[c * D + d] += unit[i * D + d] as f64;
                }
            }
            direction_codes(&sums)
        })
        .collect()
}

/// A codebook from per-code sums of features (16 floats each): each code is its sum's unit
/// direction, scaled up so that the argmax is a nearest-direction rule whatever |F|.
pub fn direction_codes(sums: &[f64]) -> Vec<f32> {
    sums.chunks_exact(crate::train::contrastive::FEATURE_DIM)
        .flat_map(|c| {
            let norm = c.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
            c.iter().map(move |v| (v / norm * 10.0) as f32)
        })
        .collect()
}

#[derive(clap::Args, Debug, Clone)]
pub struct ClusterArgs {
    /// A run folder (point_cloud.ply with feature channels, codebook.json naming its levels), or
    /// a model file with the run's codebook.json beside it.
    pub run: PathBuf,
    /// HDBSCAN min-cluster size (at least 2).
    #[arg(long, default_value_t = 50, value_parser = crate::cli::parse_cluster_size)]
    pub min_cluster_size: usize,
    /// Seed of the random subsample HDBSCAN clusters on large models.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `unilift cluster`: (re)computes a run's codebooks by HDBSCAN on its per-Gaussian features,
/// the post-processing of the contrastive-clustering baseline, e.g. to try another min-cluster
/// size without retraining. Rewrites codebook.json; render with `--mode ids` afterwards.
pub fn run_cluster(args: &ClusterArgs) -> anyhow::Result<()> {
    let cloud = super::render::load_model(&args.run)?;
    let run = crate::model::run_folder_of(&args.run);
    if !CodebookFile::path(&run).exists() {
        bail!("{}: no codebook.json; cluster needs a run trained with instance masks (this one was trained colour only, or is not a run folder)", run.display());
    }
    let file = CodebookFile::read(&run)?;
    let levels: Vec<crate::scene::MaskLevel> = file.levels.iter().map(|l| l.level).collect();
    if cloud.extra_channels < levels.len() * 16 {
        bail!("{}: {} feature channels, too few for {} levels", super::render::model_path(&args.run).display(), cloud.extra_channels, levels.len());
    }
    let books = cluster_codebooks(&cloud, levels.len(), args.min_cluster_size, args.seed);
    for (level, book) in levels.iter().zip(&books) {
        eprintln!("{level:?}: {} clusters", book.len() / crate::train::contrastive::FEATURE_DIM);
    }
    let model_file = super::render::model_path(&args.run);
    write_clusters(&run, &model_file, cloud, &levels, &books)?;
    eprintln!("wrote {} and the instance ids of {}", CodebookFile::path(&run).display(), model_file.display());
    Ok(())
}

/// Writes cluster codebooks `books` (one per level of `levels`) as run `run`'s codebook.json,
/// and the per-Gaussian ids they give (the argmax of each Gaussian's feature: what export and
/// the viewer select by) into its model file `model_file`.
pub fn write_clusters(run: &Path, model_file: &Path, mut model: GaussianCloud, levels: &[crate::scene::MaskLevel], books: &[Vec<f32>]) -> anyhow::Result<()> {
    const D: usize = crate::train::contrastive::FEATURE_DIM;
    let ids: Vec<Vec<u32>> = books
        .iter()
        .enumerate()
        .map(|(l, book)| {
            let book = crate::segment::InferenceCodebook::new(book.clone());
            (0..model.len()).map(|g| book.argmax(&model.extra[g * model.extra_channels + l * D..][..D]).unwrap_or(0)).collect()
        })
        .collect();
    crate::edit::set_instance_ids(&mut model, levels, &ids);
    crate::model::write_model_file(model_file, &model)?;
    CodebookFile::new(levels, books).write(run)
}

#[cfg(test)]
mod tests {
    use super::{tail_seconds_per_iteration, total_wall_seconds};

    #[test]
    fn resumed_runs_add_up_their_training_time_when_the_metrics_join() {
        assert_eq!(total_wall_seconds(None, 0, 5.0), Some(5.0));
        let first = serde_json::json!({ "iterations": 100, "wall_seconds": 20.0, "total_wall_seconds": 20.0 });
        assert_eq!(total_wall_seconds(Some(&first), 100, 5.0), Some(25.0));
        // A checkpoint saved later than the metrics (the viewer, Ctrl-C): the earlier time is unknown.
        assert_eq!(total_wall_seconds(Some(&first), 150, 5.0), None);
        assert_eq!(total_wall_seconds(None, 150, 5.0), None);
        let unknown = serde_json::json!({ "iterations": 100, "wall_seconds": 2.0, "total_wall_seconds": null });
        assert_eq!(total_wall_seconds(Some(&unknown), 100, 5.0), None);
        let old_format = serde_json::json!({ "iterations": 100, "wall_seconds": 20.0 });
        assert_eq!(total_wall_seconds(Some(&old_format), 100, 5.0), Some(25.0));
    }

    #[test]
    fn the_tail_is_the_last_tenth_of_the_iterations() {
        // 20 iterations: 18 of 1 s, then 2 of 3 s; the tail is the last two.
        let mut ends = Vec::new();
        let mut t = 0.0;
        for i in 0..20 {
            t += if i < 18 { 1.0 } else { 3.0 };
            ends.push(t);
        }
        assert_eq!(tail_seconds_per_iteration(&ends), Some(3.0));
        assert_eq!(tail_seconds_per_iteration(&[2.5]), Some(2.5), "one iteration is its own tail");
        assert_eq!(tail_seconds_per_iteration(&[]), None);
    }
}
