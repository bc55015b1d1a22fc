//! `unilift demo`: the main job on a built-in scene. Generates a synthetic room (cached), trains
//! it with its object masks (colour only with `--no-segment`), renders the held-out views'
//! colour and instance ids and scores both against the scene's ground truth. Needs nothing but
//! a GPU (or lavapipe).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use super::render::{Mode, RenderArgs, Split};
use super::train::TrainArgs;
use super::SceneArgs;

#[derive(clap::Args, Debug, Clone)]
pub struct DemoArgs {
    /// Synthetic scene preset (see `unilift synth --list`).
    #[arg(long, default_value = "messy-25")]
    pub preset: String,
    /// Training iterations.
    #[arg(long, default_value_t = 1000)]
    pub iters: u32,
    /// Train at this longer image side (the renders and scores are at the scene's own size).
    #[arg(long, default_value_t = 160, value_parser = crate::cli::parse_training_side)]
    pub max_side: u32,
    /// Colour only: no instance features, codebook or ids.
    #[arg(long)]
    pub no_segment: bool,
    /// Run folder.
    #[arg(long, default_value = "demo-run")]
    pub out: PathBuf,
    /// Where the generated scene is kept [default: $XDG_CACHE_HOME/unilift/demo-<preset>, else
    /// ~/.cache/unilift/demo-<preset>].
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// GPU adapter: index or part of the name (see `unilift adapters`).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// `$XDG_CACHE_HOME/unilift`, `~/.cache/unilift`, or `./.unilift-cache` without a home.
pub fn cache_dir() -> PathBuf {
    super::user_dir("XDG_CACHE_HOME", ".cache").unwrap_or_else(|| PathBuf::from(".unilift-cache"))
}

/// The demo scene folder, generated on first use.
pub fn demo_scene(preset: &str, dir: Option<PathBuf>) -> anyhow::Result<PathBuf> {
    let scene = dir.unwrap_or_else(|| cache_dir().join(format!("demo-{preset}")));
    let meta = scene.join("meta.json");
    if !meta.exists() {
        eprintln!("generating the demo scene `{preset}` in {}", scene.display());
        let config = crate::synth::SynthConfig::from_preset(preset, 0)?;
        crate::synth::generate(&config, &scene).with_context(|| format!("generating {}", scene.display()))?;
    } else if let Some(other) = std::fs::read_to_string(&meta).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok()).and_then(|v| v["preset"].as_str().map(str::to_string)) {
        if other != preset {
            eprintln!("warning: {} holds the `{other}` scene, not `{preset}`: the demo runs on it as it is (another --scene folder generates `{preset}`)", scene.display());
        }
    }
    Ok(scene)
}

/// Why the demo must not write into `out`: it replaces only an earlier demo run of `scene`
/// (a run of another scene, or a folder of other files, is someone's work).
fn foreign_out(out: &Path, scene: &Path) -> anyhow::Result<Option<String>> {
    if !out.exists() {
        return Ok(None);
    }
    if !out.is_dir() {
        return Ok(Some("is a file".into()));
    }
    if super::train::holds_run(out) {
        let source = super::train::RunSource::of_run(out)?;
        return Ok(match source {
            Some(s) if super::same_path(&s.scene, scene) => None,
            Some(s) => Some(format!("holds a run of another scene ({})", s.scene.display())),
            None => Some("holds a run that names no scene".into()),
        });
    }
    let mut entries = std::fs::read_dir(out).with_context(|| format!("{}: cannot list", out.display()))?;
    Ok(entries.next().is_some().then(|| "holds other files".into()))
}

pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let scene = demo_scene(&args.preset, args.scene.clone())?;
    run_on_scene(args, &scene).map_err(|e| {
        // A damaged cached scene (a file deleted or cut short) is generated again once removed.
        if args.scene.is_none() && format!("{e:#}").contains(&scene.display().to_string()) {
            e.context(format!("reading the cached demo scene {}: if it is damaged, delete that folder and the demo generates it again", scene.display()))
        } else {
            e
        }
    })
}

fn run_on_scene(args: &DemoArgs, scene: &Path) -> anyhow::Result<()> {
    let scene = scene.to_path_buf();
    if let Some(why) = foreign_out(&args.out, &scene)? {
        bail!("{}: {why}; the demo replaces only its own earlier run: pass another --out", args.out.display());
    }
    let train = TrainArgs {
        scene: scene.clone(),
        out: Some(args.out.clone()),
        iters: Some(args.iters),
        scene_args: SceneArgs { max_side: Some(args.max_side), ..Default::default() },
        no_segment: args.no_segment,
        // One mask level: the object masks the scores are about (each level costs a pass).
        levels: Some(vec![super::render::LevelArg::Object]),
        save_every: 500,
        // The demo's own folder: a second demo replaces the first.
        overwrite: true,
        adapter: args.adapter.clone(),
        ..Default::default()
    };
    // One GPU context for the training and the renders.
    let mut gpu = super::SharedGpu::default();
    super::train::run_on(&train, &mut gpu)?;
    let renders = args.out.join("renders");
    // The renders of an earlier demo in this folder (its ids, after a --no-segment run) go.
    if renders.is_dir() {
        std::fs::remove_dir_all(&renders).with_context(|| format!("removing the earlier demo's {}", renders.display()))?;
    }
    let mut render = |mode: Mode, colorize: bool, out: PathBuf| {
        let args = RenderArgs {
            model: args.out.clone(),
            scene: scene.clone(),
            split: Split::Test,
            out,
            mode,
            level: super::render::LevelArg::Object,
            colorize,
            min_usage: None,
            scene_args: SceneArgs::default(),
            background: vec![0.0, 0.0, 0.0],
            adapter: args.adapter.clone(),
        };
        super::render::run_on(&args, &mut gpu)
    };
    render(Mode::Rgb, false, renders.clone())?;
    let mut summary = format!("test renders in {}", renders.display());
    if args.no_segment {
        let m = crate::eval::image_metrics(&renders, &scene, &crate::eval::test_stems(&scene)?)?;
        summary = format!("{summary} (PSNR {:.2} dB, SSIM {:.4} against the photos)", m.psnr, m.ssim);
    } else {
        // 16-bit ids to score, and the same in the viewer's palette to look at.
        let ids = renders.join("ids");
        render(Mode::Ids, false, ids.clone())?;
        let coloured = renders.join("ids-coloured");
        render(Mode::Ids, true, coloured.clone())?;
        let opts = crate::eval::EvalOptions { rgb_dir: Some(renders.clone()), ..Default::default() };
        let report = crate::eval::evaluate(&ids, &scene, &opts)?;
        let (r, p) = (&report.replica, &report.panoptic);
        let psnr = report.image.map(|m| format!(" (PSNR {:.2} dB)", m.psnr)).unwrap_or_default();
        summary = format!(
            "{summary}{psnr}, their instance ids in {} ({} in colour): against the ground truth's {} ids (the room is one), {} ids predicted, mIoU {:.1} %, F-score {:.1} %, PQ^scene {:.1} % (`unilift eval` prints them as fractions)",
            ids.display(),
            coloured.display(),
            r.gt_ids,
            r.pred_ids,
            100.0 * r.miou,
            100.0 * r.f_score,
            100.0 * p.pq
        );
    }
    eprintln!("demo done: model {}; {summary}", args.out.join("point_cloud.ply").display());
    let click = if args.no_segment { "" } else { " (click an object to select it)" };
    eprintln!("open it in the viewer with `unilift view {}`{click}", args.out.display());
    Ok(())
}
