//! Segmentation and image metrics (`unilift eval`), implemented as METHOD.md §5 describes them:
//! Replica-style matched mIoU / precision / recall / F (Gaga), PQ^scene (Panoptic Lifting /
//! Messy Rooms), LERF-Mask-style mIoU and boundary mIoU (Gaussian Grouping), PSNR and SSIM (3DGS).
//!
//! [`segmentation`] and [`image`] hold the pure metric functions; [`evaluate`] reads a prediction
//! folder against a scene folder's test split.

pub mod image;
pub mod pca;
pub mod segmentation;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};

use crate::model::ply::write_atomic;
use crate::scene::masks::{load_mask, palette_of, png_header};
use crate::scene::RgbImage;
pub use segmentation::{IdMap, LerfMetrics, PanopticMetrics, ReplicaMetrics};

/// Score predicted instance maps (and RGB renders) against a scene's ground truth.
///
/// Scores the scene's test views (`splits.json`) with Replica-style matched mIoU, precision,
/// recall and F-score at IoU 0.5; PQ^scene with SQ and RQ; LERF-style mIoU and boundary mIoU
/// (prompts from the first test view); PSNR and SSIM when RGB renders are given.
///
/// Prediction folder layout: one single-channel PNG (8- or 16-bit grayscale, or palette) per
/// test view, named `<stem>.png` after the view's image stem, holding any instance ids (only
/// equality matters; 0 is an ordinary id). Optional RGB renders go in `<PRED>/rgb/<stem>.png`
/// (or `--rgb DIR`) and are compared with the scene's `images/<stem>.*` for PSNR and SSIM. Every
/// test view must be present, at the ground truth's size; files for other views are ignored.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// Folder of predicted id maps, `<stem>.png` per test view.
    #[arg(long)]
    pub pred: PathBuf,
    /// Scene folder with `splits.json` and the ground truth (`gt_instance/` by default).
    #[arg(long)]
    pub scene: PathBuf,
    /// Also write the metrics as JSON to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Ground-truth id folder inside the scene (e.g. gt_part, gt_group for synthetic scenes).
    #[arg(long, default_value = "gt_instance")]
    pub gt: String,
    /// Folder of RGB renders (`<stem>.png`); defaults to `<PRED>/rgb` when that exists.
    #[arg(long)]
    pub rgb: Option<PathBuf>,
}

#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Ground-truth folder name inside the scene.
    pub gt_dir: String,
    /// RGB renders; None = `<pred>/rgb` if it exists.
    pub rgb_dir: Option<PathBuf>,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions { gt_dir: "gt_instance".into(), rgb_dir: None }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImageMetrics {
    /// Mean over test views of the per-view PSNR (dB, capped at 100).
    pub psnr: f64,
    /// Mean over test views of the per-view SSIM.
    pub ssim: f64,
    pub rgb_dir: PathBuf,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalReport {
    pub scene: PathBuf,
    pub pred: PathBuf,
    pub gt_dir: String,
    pub test_views: Vec<String>,
    /// PNG files in the prediction folder for views outside the test split (not scored).
    pub ignored_files: usize,
    pub replica: ReplicaMetrics,
    pub panoptic: PanopticMetrics,
    pub lerf: LerfMetrics,
    pub image: Option<ImageMetrics>,
}

#[derive(Deserialize)]
struct Splits {
    #[allow(dead_code)]
    train: Vec<String>,
    test: Vec<String>,
}

/// The scene's test stems, from `splits.json`.
pub fn test_stems(scene: &Path) -> anyhow::Result<Vec<String>> {
    let path = scene.join(crate::scene::split::SPLITS_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: cannot read the split (evaluation scores the test views it lists)", path.display()))?;
    let splits: Splits = serde_json::from_str(&text).with_context(|| format!("{}: not a {{\"train\": [...], \"test\": [...]}} file", path.display()))?;
    if splits.test.is_empty() {
        bail!("{}: the test split is empty; nothing to evaluate", path.display());
    }
    // A view listed twice would count twice in every mean.
    let mut seen = BTreeSet::new();
    if let Some(dup) = splits.test.iter().find(|s| !seen.insert(s.as_str())) {
        bail!("{}: the test split lists {dup} twice", path.display());
    }
    Ok(splits.test)
}

fn list_some(items: &[String]) -> String {
    const SHOWN: usize = 5;
    let mut s = items.iter().take(SHOWN).cloned().collect::<Vec<_>>().join(", ");
    if items.len() > SHOWN {
        s += &format!(", ... ({} more)", items.len() - SHOWN);
    }
    s
}

/// Reads an id PNG, which must be `expect` in size when given.
fn read_ids(path: &Path, expect: Option<(u32, u32)>, what: &str) -> anyhow::Result<IdMap> {
    let header = png_header(path).with_context(|| format!("{what} is unreadable"))?;
    if let Some((w, h)) = expect {
        if (header.width, header.height) != (w, h) {
            bail!("{}: {what} is {}×{}, the ground truth is {w}×{h}", path.display(), header.width, header.height);
        }
    }
    // The usual mistake: `render --mode ids --colorize`, a picture of the ids, not the ids.
    if what == "prediction" && (header.color_type == 2 || header.color_type == 6) {
        bail!("{}: {what} is an RGB(A) PNG; id maps are single-channel (8- or 16-bit grayscale, or palette): render them with `--mode ids` without --colorize", path.display());
    }
    let ids = load_mask(path, header.width, header.height).with_context(|| format!("{what} is unreadable"))?;
    Ok(IdMap::new(header.width, header.height, ids.into_iter().map(u32::from).collect()))
}

fn read_rgb(path: &Path) -> anyhow::Result<RgbImage> {
    let img = ::image::open(path).with_context(|| format!("{}: cannot read the image", path.display()))?.to_rgb8();
    let (width, height) = img.dimensions();
    Ok(RgbImage { width, height, data: img.into_raw().into_iter().map(|v| v as f32 / 255.0).collect() })
}

/// The scene photo of a stem (`images/<stem>.png|jpg|jpeg`).
fn scene_photo(scene: &Path, stem: &str) -> anyhow::Result<PathBuf> {
    for ext in ["png", "jpg", "jpeg", "PNG", "JPG", "JPEG"] {
        let p = scene.join("images").join(format!("{stem}.{ext}"));
        if p.is_file() {
            return Ok(p);
        }
    }
    bail!("{}: no photo for test view {stem} (looked for {stem}.png/.jpg/.jpeg) to compare the RGB render with", scene.join("images").display())
}

/// Scores `pred_dir` against the test views of `scene_dir`.
pub fn evaluate(pred_dir: &Path, scene_dir: &Path, opts: &EvalOptions) -> anyhow::Result<EvalReport> {
    anyhow::ensure!(!pred_dir.is_file(), "{}: --pred is a file; name the folder of <stem>.png id maps", pred_dir.display());
    anyhow::ensure!(pred_dir.is_dir(), "{}: prediction folder does not exist", pred_dir.display());
    let stems = test_stems(scene_dir)?;
    let gt_dir = scene_dir.join(&opts.gt_dir);
    anyhow::ensure!(gt_dir.is_dir(), "{}: ground-truth folder does not exist", gt_dir.display());
    // Scoring the ground truth against itself is a perfect score that means nothing.
    anyhow::ensure!(!crate::cli::same_path(pred_dir, &gt_dir), "{}: --pred is the scene's ground truth ({}), not a prediction", pred_dir.display(), opts.gt_dir);

    // Every test view needs a prediction: list all the missing ones at once.
    let missing: Vec<String> = stems.iter().filter(|s| !pred_dir.join(format!("{s}.png")).is_file()).cloned().collect();
    if !missing.is_empty() {
        bail!(
            "{}: missing predictions for {} of {} test views: {} (expected <stem>.png for every test view in splits.json)",
            pred_dir.display(),
            missing.len(),
            stems.len(),
            list_some(&missing.iter().map(|s| format!("{s}.png")).collect::<Vec<_>>())
        );
    }
    let test: BTreeSet<&str> = stems.iter().map(String::as_str).collect();
    let mut ignored = 0;
    for entry in std::fs::read_dir(pred_dir).with_context(|| format!("{}: cannot list", pred_dir.display()))? {
        let p = entry.with_context(|| format!("{}: cannot list", pred_dir.display()))?.path();
        let is_png = p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"));
        if p.is_file() && is_png && !p.file_stem().and_then(|s| s.to_str()).is_some_and(|s| test.contains(s)) {
            ignored += 1;
        }
    }

    let mut gt = Vec::with_capacity(stems.len());
    let mut pred = Vec::with_capacity(stems.len());
    // Palette PNGs hold palette indices: views saved with different palettes would give one
    // object different ids (PQ^scene and the matching across views would silently change).
    let mut first_palette: Option<(String, Vec<u8>)> = None;
    for s in &stems {
        let g = read_ids(&gt_dir.join(format!("{s}.png")), None, "ground truth")?;
        let path = pred_dir.join(format!("{s}.png"));
        let p = read_ids(&path, Some((g.width, g.height)), "prediction")?;
        if let Some(palette) = palette_of(&path) {
            match &first_palette {
                None => first_palette = Some((format!("{s}.png"), palette)),
                Some((first, other)) if *other != palette => bail!(
                    "{}: its palette differs from {first}'s; palette PNGs are read by index, so every view must share one palette (or save 16-bit grayscale ids)",
                    path.display()
                ),
                Some(_) => {}
            }
        }
        gt.push(g);
        pred.push(p);
    }

    let image = match rgb_render_dir(pred_dir, opts.rgb_dir.as_deref()) {
        None => None,
        Some(dir) => Some(image_metrics(&dir, scene_dir, &stems)?),
    };

    let ((replica, panoptic), lerf) = rayon::join(
        || rayon::join(|| segmentation::replica(&gt, &pred), || segmentation::panoptic(&gt, &pred)),
        || segmentation::lerf(&gt, &pred),
    );
    Ok(EvalReport {
        scene: scene_dir.to_path_buf(),
        pred: pred_dir.to_path_buf(),
        gt_dir: opts.gt_dir.clone(),
        test_views: stems,
        ignored_files: ignored,
        replica,
        panoptic,
        lerf,
        image,
    })
}

/// Mean PSNR / SSIM of the RGB renders `<dir>/<stem>.png` against the scene's photos of the
/// views `stems`.
pub fn image_metrics(dir: &Path, scene_dir: &Path, stems: &[String]) -> anyhow::Result<ImageMetrics> {
    anyhow::ensure!(dir.is_dir(), "{}: RGB render folder does not exist", dir.display());
    let (mut psnr, mut ssim) = (0.0, 0.0);
    for s in stems {
        let path = dir.join(format!("{s}.png"));
        anyhow::ensure!(path.is_file(), "{}: missing RGB render for test view {s} ({} has renders, so every test view needs one)", path.display(), dir.display());
        let render = read_rgb(&path)?;
        let photo_path = scene_photo(scene_dir, s)?;
        let photo = read_rgb(&photo_path)?;
        if (render.width, render.height) != (photo.width, photo.height) {
            bail!("{}: render is {}×{}, the photo {} is {}×{}", path.display(), render.width, render.height, photo_path.display(), photo.width, photo.height);
        }
        psnr += image::psnr(&render, &photo);
        ssim += image::ssim(&render, &photo);
    }
    let n = stems.len().max(1) as f64;
    Ok(ImageMetrics { psnr: psnr / n, ssim: ssim / n, rgb_dir: dir.to_path_buf() })
}

/// The metrics as a text table.
pub fn format_table(r: &EvalReport) -> String {
    let mut rows: Vec<(String, String)> = Vec::new();
    let mut add = |k: &str, v: String| rows.push((k.to_string(), v));
    let f = |v: f64| format!("{v:.4}");
    let rp = &r.replica;
    add("Replica mIoU", f(rp.miou));
    add("Replica precision@0.5", f(rp.precision));
    add("Replica recall@0.5", f(rp.recall));
    add("Replica F-score@0.5", f(rp.f_score));
    add("  ids (gt / pred / matched)", format!("{} / {} / {}", rp.gt_ids, rp.pred_ids, rp.matches));
    let pq = &r.panoptic;
    add("PQ^scene", f(pq.pq));
    add("SQ", f(pq.sq));
    add("RQ", f(pq.rq));
    for (name, c) in [("  things", &pq.things), ("  stuff", &pq.stuff)] {
        add(
            name,
            match c {
                Some(c) => format!("PQ {:.4}  SQ {:.4}  RQ {:.4}  (TP {} FP {} FN {})", c.pq, c.sq, c.rq, c.tp, c.fp, c.fn_),
                None => "dropped (absent or under 0.5 % of the pixels)".into(),
            },
        );
    }
    let opt = |v: Option<f64>| v.map_or("n/a".to_string(), f);
    add("LERF-style mIoU", opt(r.lerf.miou));
    add("LERF-style boundary mIoU", opt(r.lerf.mbiou));
    add("  prompts", r.lerf.prompts.to_string());
    if let Some(im) = &r.image {
        add("PSNR (dB)", format!("{:.3}", im.psnr));
        add("SSIM", f(im.ssim));
    }
    let width = rows.iter().map(|(k, _)| k.chars().count()).max().unwrap_or(0);
    let mut s = String::new();
    for (k, v) in rows {
        s += &format!("{k:<width$}  {v}\n");
    }
    s
}

/// The RGB renders scored with the predictions: `--rgb`, else `<pred>/rgb` when it exists.
fn rgb_render_dir(pred_dir: &Path, rgb: Option<&Path>) -> Option<PathBuf> {
    rgb.map(Path::to_path_buf).or_else(|| Some(pred_dir.join("rgb")).filter(|d| d.is_dir()))
}

/// Refuses an `--out` that would replace an input (checked before any work, so a long
/// evaluation does not end in a refusal).
fn check_out(args: &EvalArgs) -> anyhow::Result<()> {
    let Some(out) = &args.out else { return Ok(()) };
    let rgb_dir = rgb_render_dir(&args.pred, args.rgb.as_deref());
    // The scene is the evaluation's input: its splits.json or ground truth are not replaced.
    if crate::cli::lies_within(out, &args.scene) {
        bail!("{}: --out is inside the scene folder {}; write the metrics elsewhere", out.display(), args.scene.display());
    }
    // Nor over a prediction or a render: a PNG in their folders is one of the inputs.
    let is_png = out.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"));
    let folder = out.parent().map(|p| if p.as_os_str().is_empty() { Path::new(".") } else { p });
    for (input, what) in [(Some(&args.pred), "--pred"), (rgb_dir.as_ref(), "RGB render")] {
        if let (true, Some(dir), Some(folder)) = (is_png, input, folder) {
            if crate::cli::same_path(folder, dir) {
                bail!("{}: --out would replace a PNG of the {what} folder {}, which eval reads; write the metrics (JSON) elsewhere", out.display(), dir.display());
            }
        }
    }
    if out.is_dir() {
        bail!("{}: --out is a folder; name the JSON file to write (e.g. {})", out.display(), out.join("metrics.json").display());
    }
    Ok(())
}

/// `unilift eval`.
pub fn run_eval(args: &EvalArgs) -> anyhow::Result<()> {
    check_out(args)?;
    let opts = EvalOptions { gt_dir: args.gt.clone(), rgb_dir: args.rgb.clone() };
    let r = evaluate(&args.pred, &args.scene, &opts)?;
    println!(
        "{} vs {}/{}: {} test views",
        r.pred.display(),
        r.scene.display(),
        r.gt_dir,
        r.test_views.len()
    );
    if r.ignored_files > 0 {
        println!("ignored {} prediction files for views outside the test split", r.ignored_files);
    }
    print!("{}", format_table(&r));
    if let Some(out) = &args.out {
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            crate::model::ply::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        write_atomic(out, &serde_json::to_vec_pretty(&r)?).with_context(|| format!("{}: cannot write", out.display()))?;
        println!("wrote {}", out.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests;
