//! `unilift render`: render a trained model from a scene's cameras to PNG files.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use super::{write_atomic, SceneArgs};
use crate::model::GaussianCloud;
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
    /// Codebook ids (argmax of the rendered feature against the level's codebook); `render`
    /// writes them as 16-bit PNG (with `--colorize`, an RGB picture of them, which `eval` does
    /// not read) and needs a run folder
    /// (or its model file) with codebook.json.
    Ids,
    /// First three principal components of the rendered features (fitted on the Gaussians'
    /// own features, so colours agree across views).
    Pca,
    /// The uncertainty W of each pixel's mask label (1 − softmax probability of its own mask's
    /// feature centroid, as the noisy-label filter computes it) as grey, white = uncertain.
    /// Needs the view's masks.
    Uncertainty,
}

impl Mode {
    /// Whether the mode reads the rendered extra channels (instance features).
    pub fn needs_features(self) -> bool {
        matches!(self, Mode::Ids | Mode::Pca | Mode::Uncertainty)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LevelArg {
    Object,
    Fine,
    Coarse,
}

impl LevelArg {
    pub fn level(self) -> crate::scene::MaskLevel {
        match self {
            LevelArg::Object => crate::scene::MaskLevel::Object,
            LevelArg::Fine => crate::scene::MaskLevel::Fine,
            LevelArg::Coarse => crate::scene::MaskLevel::Coarse,
        }
    }
}

#[derive(clap::Args, Debug, Clone)]
pub struct RenderArgs {
    /// A run folder (its point_cloud.ply), a SOG folder or a model file (PLY, SPZ, .splat or SOG).
    pub model: PathBuf,
    /// Scene folder whose cameras to render from.
    #[arg(long)]
    pub scene: PathBuf,
    /// Which of the scene's views to render.
    #[arg(long, value_enum, default_value_t = Split::Test)]
    pub split: Split,
    /// Output folder: one `<stem>.png` per view.
    #[arg(long)]
    pub out: PathBuf,
    /// What to write per pixel.
    #[arg(long, value_enum, default_value_t = Mode::Rgb)]
    pub mode: Mode,
    /// Mask level for `ids`, `pca` and `uncertainty` (the levels the run was trained with).
    #[arg(long, value_enum, default_value_t = LevelArg::Object)]
    pub level: LevelArg,
    /// With `--mode ids`, write an RGB picture of the ids (the viewer's palette) instead of
    /// 16-bit ids; `eval` reads only the 16-bit ones.
    #[arg(long)]
    pub colorize: bool,
    /// With `--mode ids`, leave out codes whose training usage (share of pixels assigned to
    /// them) is below this; default: the run's own (`min_code_usage`, saved in codebook.json);
    /// 0 = every code, as released.
    #[arg(long, value_parser = parse_share)]
    pub min_usage: Option<f32>,
    /// Read the scene as training did (same `--max-side` etc.).
    #[command(flatten)]
    pub scene_args: SceneArgs,
    /// Background colour as r,g,b in 0..1.
    #[arg(long, value_delimiter = ',', default_value = "0,0,0")]
    pub background: Vec<f32>,
    /// GPU adapter: index or part of the name (see `unilift adapters`).
    #[arg(long)]
    pub adapter: Option<String>,
}

pub use crate::model::model_path;

pub fn load_model(model: &Path) -> anyhow::Result<GaussianCloud> {
    let path = model_path(model);
    if !path.exists() {
        if model.join(super::train::CHECKPOINT_FILE).is_file() {
            bail!(
                "{}: the run has a checkpoint but no model file yet (it stopped before its end); continue it with `unilift train SCENE --resume {}`, or open it in `unilift view`, which trains on from the checkpoint",
                model.display(),
                model.display()
            );
        }
        bail!("{}: no such model (expected a PLY, SPZ, .splat or SOG file, a run folder with point_cloud.ply, or a SOG folder)", path.display());
    }
    Ok(crate::model::read_model_file(&path)?)
}

/// 8-bit RGB PNG bytes of a frame in the given mode.
pub fn frame_to_rgb8(frame: &FrameImages, mode: Mode) -> Vec<u8> {
    let n = (frame.width * frame.height) as usize;
    let to8 = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    match mode {
        Mode::Rgb => frame.rgb.iter().map(|&v| to8(v)).collect(),
        Mode::Alpha => frame.alpha.iter().flat_map(|&a| [to8(a); 3]).collect(),
        Mode::Ids | Mode::Pca | Mode::Uncertainty => unreachable!("feature modes are encoded by their own functions"),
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

/// A share in [0, 1] (clap value parser).
pub fn parse_share(text: &str) -> Result<f32, String> {
    match text.parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("{text} is not a share between 0 and 1")),
    }
}

/// The default reading of `scene` for a render of `model`: where the model is a run trained on
/// that scene, the run's own held-out views (its `--eval-every`; a scene's splits.json or
/// transforms_test.json decides anyway). Resolution stays the scene's: renders are full size.
fn run_split(model: &Path, scene: &Path) -> scene::LoadOptions {
    let run = crate::model::run_folder_of(model);
    let source = super::train::RunSource::of_run(&run).ok().flatten().filter(|s| super::same_path(&s.scene, scene));
    scene::LoadOptions { eval_every: source.map_or(scene::LoadOptions::default().eval_every, |s| s.options.eval_every), ..Default::default() }
}

pub fn run(args: &RenderArgs) -> anyhow::Result<()> {
    run_on(args, &mut super::SharedGpu::default())
}

/// `run` on `gpu`'s context (made here if it has none yet).
pub fn run_on(args: &RenderArgs, gpu: &mut super::SharedGpu) -> anyhow::Result<()> {
    let cloud = load_model(&args.model)?;
    // Only the uncertainty map reads masks (its level's): other masks cannot stop a render.
    let mask_levels = Some(if args.mode == Mode::Uncertainty { vec![args.level.level()] } else { Vec::new() });
    let scene = scene::load_scene(&args.scene, &scene::LoadOptions { mask_levels, ..args.scene_args.load_options_over(&run_split(&args.model, &args.scene)).0 })?;
    // The renders must not land on what the scene is made of (its photos, masks or ground truth).
    let inputs = scene.all_views().flat_map(|v| std::iter::once(v.image_path.clone()).chain(v.masks.iter().map(|(_, p)| p.clone())));
    // Also the mask levels this render does not read (the scene was loaded without them).
    let gt = std::fs::read_dir(&args.scene).into_iter().flatten().flatten().map(|e| e.path()).filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("gt_") || n.starts_with("object_mask") || n == "sparse"));
    if let Some(folder) = inputs.filter_map(|p| p.parent().map(Path::to_path_buf)).chain(gt).find(|d| super::same_path(d, &args.out)) {
        bail!("{}: --out is the scene's own {} folder; render somewhere else", args.out.display(), folder.file_name().map(|n| n.to_string_lossy()).unwrap_or_default());
    }
    let views: Vec<&scene::View> = match args.split {
        Split::Train => scene.train.iter().collect(),
        Split::Test => scene.test.iter().collect(),
        Split::All => scene.all_views().collect(),
    };
    if views.is_empty() {
        bail!("{}: the {:?} split has no views", args.scene.display(), args.split);
    }
    if args.background.len() != 3 || args.background.iter().any(|v| !(0.0..=1.0).contains(v)) {
        bail!("--background takes three numbers r,g,b in 0..1");
    }
    if cloud.is_empty() {
        eprintln!("warning: {} has no Gaussians: every image is the background", model_path(&args.model).display());
    }
    let ctx = gpu.get(args.adapter.as_deref())?;
    let model = GpuGaussians::upload(&ctx, &cloud)?;
    let mut rasterizer = Rasterizer::new(&ctx, cloud.extra_channels);
    let settings = RenderSettings {
        background: [args.background[0], args.background[1], args.background[2]],
        sh_degree: cloud.sh_degree,
        feature_geometry: false,
        blend_extra: args.mode.needs_features(),
        reuse_sorted_frame: 0,
    };
    let features = match args.mode {
        m if m.needs_features() => Some(FeatureLevel::load(&ctx, &args.model, &cloud, args.level.level(), args.min_usage)?),
        _ => None,
    };
    let level = args.level.level();
    if args.mode == Mode::Uncertainty {
        if let Some(view) = views.iter().find(|v| !v.masks.iter().any(|(l, _)| *l == level)) {
            bail!("view {}: no {} mask, which the uncertainty map needs", view.stem, level.folder());
        }
    }
    // Only now that the inputs are known to fit: a failed command leaves no empty folder.
    super::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let bar = indicatif::ProgressBar::new(views.len() as u64);
    for view in views {
        rasterizer.forward(&model, &view.camera, &settings)?;
        let frame = rasterizer.read_frame()?;
        let png = match (&features, args.mode) {
            (Some(f), Mode::Ids) => {
                let ids = f.pixel_ids(&ctx, &rasterizer, &frame)?;
                if args.colorize {
                    encode_png_rgb8(frame.width, frame.height, ids.iter().flat_map(|&i| palette(i)).collect())?
                } else {
                    encode_png_u16(frame.width, frame.height, ids.iter().map(|&i| i as u16).collect())?
                }
            }
            (Some(f), Mode::Pca) => encode_png_rgb8(frame.width, frame.height, f.pca_rgb(&frame))?,
            (Some(f), Mode::Uncertainty) => {
                let path = view.masks.iter().find(|(l, _)| *l == level).map(|(_, p)| p).ok_or_else(|| {
                    anyhow::anyhow!("view {}: no {} mask, which the uncertainty map needs", view.stem, level.folder())
                })?;
                let mask = scene::masks::load_mask(path, frame.width, frame.height)?;
                let w = crate::train::filter::uncertainty_map(&ctx, &rasterizer.outputs().extra, f.channels, f.offset, &mask)?;
                encode_png_rgb8(frame.width, frame.height, w.iter().flat_map(|&v| [(v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8; 3]).collect())?
            }
            _ => encode_png_rgb8(frame.width, frame.height, frame_to_rgb8(&frame, args.mode))?,
        };
        let path = args.out.join(format!("{}.png", view.stem));
        write_atomic(&path, &png).with_context(|| format!("writing {}", path.display()))?;
        bar.inc(1);
    }
    bar.finish();
    eprintln!("wrote {} images to {}", bar.position(), args.out.display());
    Ok(())
}

pub fn encode_png_u16(width: u32, height: u32, ids: Vec<u16>) -> anyhow::Result<Vec<u8>> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(width, height, ids).context("image buffer has the wrong size")?;
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)?;
    Ok(bytes)
}

/// A stable, well-spread colour per id.
pub fn palette(id: u32) -> [u8; 3] {
    let h = id.wrapping_mul(2_654_435_761).rotate_left(13) ^ 0x9e37_79b9;
    [(h & 0xff) as u8 | 0x20, ((h >> 8) & 0xff) as u8 | 0x20, ((h >> 16) & 0xff) as u8 | 0x20]
}

/// One trained feature level of a run: its channel offset, codebook and a PCA basis.
pub struct FeatureLevel {
    offset: usize,
    channels: usize,
    codebook: crate::train::codebook::Codebook,
    /// Codes left out of the argmax (see `InferenceCodebook`).
    excluded: Vec<bool>,
    kernels: crate::train::codebook::CodebookKernels,
    mean: [f32; 16],
    basis: [[f32; 16]; 3],
    lo: [f32; 3],
    hi: [f32; 3],
}

impl FeatureLevel {
    /// `model`: a run folder, or a model file with the run's codebook.json beside it.
    pub fn load(ctx: &crate::gpu::GpuContext, model: &Path, cloud: &GaussianCloud, level: crate::scene::MaskLevel, min_usage: Option<f32>) -> anyhow::Result<FeatureLevel> {
        let run = &crate::model::run_folder_of(model);
        let path = super::train::CodebookFile::path(run);
        if !path.exists() {
            bail!("{}: not found beside {}; feature modes need the codebooks of a run trained with masks (a run folder, or its model file beside its codebook.json)", path.display(), model.display());
        }
        let file = super::train::CodebookFile::read(run)?;
        let index = file.levels.iter().position(|l| l.level == level).ok_or_else(|| anyhow::anyhow!("{}: the run has no {level:?} level", path.display()))?;
        let offset = index * 16;
        let book = file.inference(run, level, min_usage)?;
        if book.codes() > 1 && book.active_codes() == 1 {
            eprintln!("warning: every code but the most used one has a usage below the minimum ({}), so every pixel gets the same id", path.display());
        }
        if cloud.extra_channels < offset + 16 {
            bail!("{}: the model has {} feature channels, too few for level {level:?} (trained colour only, or written without its features?)", model_path(model).display(), cloud.extra_channels);
        }
        let feats: Vec<[f32; 16]> = cloud.extra.chunks_exact(cloud.extra_channels).map(|f| std::array::from_fn(|c| f[offset + c])).collect();
        let (mean, basis) = crate::eval::pca::principal_components(&feats);
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for a in 0..3 {
            let mut proj: Vec<f32> = feats.iter().map(|f| (0..16).map(|c| (f[c] - mean[c]) * basis[a][c]).sum()).collect();
            proj.sort_by(|x, y| x.partial_cmp(y).unwrap_or(std::cmp::Ordering::Equal));
            if !proj.is_empty() {
                lo[a] = proj[proj.len() / 100];
                hi[a] = proj[proj.len() * 99 / 100];
            }
        }
        Ok(FeatureLevel {
            offset,
            channels: cloud.extra_channels,
            codebook: crate::train::codebook::Codebook::from_values(ctx, &book.values),
            excluded: book.excluded,
            kernels: crate::train::codebook::CodebookKernels::new(ctx),
            mean,
            basis,
            lo,
            hi,
        })
    }

    pub fn pixel_ids(&self, ctx: &crate::gpu::GpuContext, rasterizer: &Rasterizer, frame: &FrameImages) -> anyhow::Result<Vec<u32>> {
        let pixels = (frame.width * frame.height) as usize;
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let (_, argmax) = self.kernels.record_argmax(&mut encoder, &rasterizer.outputs().extra, pixels, self.channels, self.offset, &self.codebook, Some(&self.excluded));
        let bytes = crate::gpu::kernel::read_buffers(ctx, encoder, &[(&argmax, (pixels * 4) as u64)])?;
        Ok(bytemuck::pod_collect_to_vec(&bytes[0]))
    }

    pub fn pca_rgb(&self, frame: &FrameImages) -> Vec<u8> {
        frame
            .extra
            .chunks_exact(self.channels)
            .flat_map(|f| {
                let f = &f[self.offset..self.offset + 16];
                std::array::from_fn::<u8, 3, _>(|a| {
                    let v: f32 = (0..16).map(|c| (f[c] - self.mean[c]) * self.basis[a][c]).sum();
                    let t = (v - self.lo[a]) / (self.hi[a] - self.lo[a]).max(1e-6);
                    (t.clamp(0.0, 1.0) * 255.0) as u8
                })
            })
            .collect()
    }
}
