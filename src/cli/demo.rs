//! `unilift demo`: the main job on a built-in scene. Generates a synthetic room (cached), trains
//! it (colour only unless `--segment`), renders the held-out views and reports their PSNR.
//! Needs nothing but a GPU (or lavapipe).

use std::path::PathBuf;

use anyhow::Context;

use super::render::{Mode, RenderArgs, Split};
use super::train::TrainArgs;
use super::SceneArgs;

#[derive(clap::Args, Debug, Clone)]
pub struct DemoArgs {
    /// Synthetic scene preset (see `unilift synth --list`).
    #[arg(long, default_value = "messy-25")]
    pub preset: String,
    /// Training iterations.
    #[arg(long, default_value_t = 500)]
    pub iters: u32,
    /// Also learn instance features and codebooks from the scene's masks (on lavapipe about
    /// 3× the time per iteration of colour-only training with the three mask levels).
    #[arg(long)]
    pub segment: bool,
    /// Run folder.
    #[arg(long, default_value = "demo-run")]
    pub out: PathBuf,
    /// Where the generated scene is kept [default: ~/.cache/unilift/demo-<preset>].
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// GPU adapter: index or part of the name (see `unilift adapters`).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// `$XDG_CACHE_HOME/unilift`, `~/.cache/unilift`, or `./.unilift-cache` without a home.
pub fn cache_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("XDG_CACHE_HOME").filter(|d| !d.is_empty()) {
        return PathBuf::from(dir).join("unilift");
    }
    match std::env::var_os("HOME").filter(|d| !d.is_empty()) {
        Some(home) => PathBuf::from(home).join(".cache").join("unilift"),
        None => PathBuf::from(".unilift-cache"),
    }
}

/// The demo scene folder, generated on first use.
pub fn demo_scene(preset: &str, dir: Option<PathBuf>) -> anyhow::Result<PathBuf> {
    let scene = dir.unwrap_or_else(|| cache_dir().join(format!("demo-{preset}")));
    if !scene.join("meta.json").exists() {
        eprintln!("generating the demo scene `{preset}` in {}", scene.display());
        let config = crate::synth::SynthConfig::from_preset(preset, 0)?;
        crate::synth::generate(&config, &scene).with_context(|| format!("generating {}", scene.display()))?;
    }
    Ok(scene)
}

pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let scene = demo_scene(&args.preset, args.scene.clone())?;
    let train = TrainArgs {
        scene: scene.clone(),
        out: Some(args.out.clone()),
        iters: Some(args.iters),
        scene_args: SceneArgs { eval_every: 8, ..Default::default() },
        no_segment: !args.segment,
        save_every: 500,
        adapter: args.adapter.clone(),
        ..Default::default()
    };
    super::train::run(&train)?;
    let renders = args.out.join("renders");
    super::render::run(&RenderArgs {
        model: args.out.clone(),
        scene,
        split: Split::Test,
        out: renders.clone(),
        mode: Mode::Rgb,
        level: super::render::LevelArg::Object,
        colorize: false,
        min_usage: None,
        scene_args: SceneArgs { eval_every: 8, ..Default::default() },
        background: vec![0.0, 0.0, 0.0],
        adapter: args.adapter.clone(),
    })?;
    eprintln!("demo done: model {}, test renders in {}", args.out.join("point_cloud.ply").display(), renders.display());
    Ok(())
}
