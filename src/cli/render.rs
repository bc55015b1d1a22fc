//! `unilift render`: render a trained model from a scene's cameras to PNG files.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use super::{write_atomic, SceneArgs};
use crate::model::{ply, GaussianCloud};
use crate::render::{FrameImages, GpuGaussians, Rasterizer, RenderSettings};
use crate::scene;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Split {
    Train,
    Test,
    All,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Colour with the background.
    Rgb,
    /// Expected depth (Σ z·α·T / Σ α·T), grey, near = bright, normalised per image.
    Depth,
    /// Accumulated opacity.
    Alpha,
}

#[derive(clap::Args, Debug, Clone)]
pub struct RenderArgs {
    /// A run folder (its point_cloud.ply) or a PLY file.
    pub model: PathBuf,
    /// Scene folder whose cameras to render from.
    #[arg(long)]
    pub scene: PathBuf,
    #[arg(long, value_enum, default_value_t = Split::Test)]
    pub split: Split,
    /// Output folder: one `<stem>.png` per view.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = Mode::Rgb)]
    pub mode: Mode,
    /// Read the scene as training did (same `--max-side` etc.).
    #[command(flatten)]
    pub scene_args: SceneArgs,
    /// Background colour as r,g,b in 0..1.
    #[arg(long, value_delimiter = ',', default_value = "0,0,0")]
    pub background: Vec<f32>,
    #[arg(long)]
    pub adapter: Option<String>,
}

/// `point_cloud.ply` inside a run folder, or the file itself.
pub fn model_path(model: &Path) -> PathBuf {
    if model.is_dir() {
        model.join("point_cloud.ply")
    } else {
        model.to_path_buf()
    }
}

pub fn load_model(model: &Path) -> anyhow::Result<GaussianCloud> {
    let path = model_path(model);
    if !path.exists() {
        bail!("{}: no such model (expected a PLY file or a run folder with point_cloud.ply)", path.display());
    }
    Ok(ply::read_ply(&path)?)
}

/// 8-bit RGB PNG bytes of a frame in the given mode.
pub fn frame_to_rgb8(frame: &FrameImages, mode: Mode) -> Vec<u8> {
    let n = (frame.width * frame.height) as usize;
    let to8 = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    match mode {
        Mode::Rgb => frame.rgb.iter().map(|&v| to8(v)).collect(),
        Mode::Alpha => frame.alpha.iter().flat_map(|&a| [to8(a); 3]).collect(),
        Mode::Depth => {
            let depth: Vec<f32> = (0..n).map(|i| if frame.alpha[i] > 1e-3 { frame.depth[i] / frame.alpha[i] } else { f32::NAN }).collect();
            let valid = depth.iter().copied().filter(|d| d.is_finite());
            let (lo, hi) = valid.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), d| (lo.min(d), hi.max(d)));
            let span = (hi - lo).max(1e-6);
            depth.iter().flat_map(|&d| [if d.is_finite() { to8(1.0 - (d - lo) / span) } else { 0 }; 3]).collect()
        }
    }
}

pub fn encode_png_rgb8(width: u32, height: u32, rgb: Vec<u8>) -> anyhow::Result<Vec<u8>> {
    let img = image::RgbImage::from_raw(width, height, rgb).context("image buffer has the wrong size")?;
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)?;
    Ok(bytes)
}

pub fn run(args: &RenderArgs) -> anyhow::Result<()> {
    let cloud = load_model(&args.model)?;
    let scene = scene::load_scene(&args.scene, &args.scene_args.load_options())?;
    let views: Vec<&scene::View> = match args.split {
        Split::Train => scene.train.iter().collect(),
        Split::Test => scene.test.iter().collect(),
        Split::All => scene.all_views().collect(),
    };
    if views.is_empty() {
        bail!("{}: the {:?} split has no views", args.scene.display(), args.split);
    }
    if args.background.len() != 3 {
        bail!("--background takes three numbers r,g,b");
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let ctx = super::gpu(args.adapter.as_deref())?;
    let model = GpuGaussians::upload(&ctx, &cloud)?;
    let mut rasterizer = Rasterizer::new(&ctx, cloud.extra_channels);
    let settings = RenderSettings { background: [args.background[0], args.background[1], args.background[2]], sh_degree: cloud.sh_degree, feature_geometry: false };
    let bar = indicatif::ProgressBar::new(views.len() as u64);
    for view in views {
        rasterizer.forward(&model, &view.camera, &settings)?;
        let frame = rasterizer.read_frame()?;
        let png = encode_png_rgb8(frame.width, frame.height, frame_to_rgb8(&frame, args.mode))?;
        let path = args.out.join(format!("{}.png", view.stem));
        write_atomic(&path, &png).with_context(|| format!("writing {}", path.display()))?;
        bar.inc(1);
    }
    bar.finish();
    eprintln!("wrote {} images to {}", bar.position(), args.out.display());
    Ok(())
}
