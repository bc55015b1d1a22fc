//! Scene folders: COLMAP (`sparse/0`, bin or txt) or NeRF `transforms*.json`, images, instance
//! masks and the train/test split.

pub mod camera;
pub mod colmap;
pub mod masks;
mod resize;
pub mod split;
pub mod transforms;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub use camera::Camera;

/// Mask levels a scene folder can carry (`object_mask/`, `object_mask_fine/`, `object_mask_coarse/`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum MaskLevel {
    Object,
    Fine,
    Coarse,
}

impl MaskLevel {
    pub const ALL: [MaskLevel; 3] = [MaskLevel::Object, MaskLevel::Fine, MaskLevel::Coarse];
    pub fn folder(self) -> &'static str {
        match self {
            MaskLevel::Object => "object_mask",
            MaskLevel::Fine => "object_mask_fine",
            MaskLevel::Coarse => "object_mask_coarse",
        }
    }
}

/// One posed photo. `camera` already describes the image at the resolution it is trained at
/// (after `--max-side` / `--downscale`).
#[derive(Clone, Debug)]
pub struct View {
    pub stem: String,
    pub image_path: PathBuf,
    pub camera: Camera,
    /// Mask PNG per level present in the scene folder (validated at load time).
    pub masks: Vec<(MaskLevel, PathBuf)>,
}

/// SfM or sampled points used to initialise Gaussians.
#[derive(Clone, Debug, Default)]
pub struct PointCloud {
    pub positions: Vec<glam::Vec3>,
    /// sRGB colours in 0..1.
    pub colors: Vec<glam::Vec3>,
}

#[derive(Clone, Debug)]
pub struct Scene {
    pub root: PathBuf,
    pub train: Vec<View>,
    pub test: Vec<View>,
    pub points: Option<PointCloud>,
    /// Mask levels present for every view.
    pub mask_levels: Vec<MaskLevel>,
    /// Things the user should know (distortion ignored, frames skipped, masks resized...).
    pub warnings: Vec<String>,
}

impl Scene {
    pub fn all_views(&self) -> impl Iterator<Item = &View> {
        self.train.iter().chain(self.test.iter())
    }
}

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LoadOptions {
    /// Image folder name inside the scene (default `images`).
    pub images_dir: Option<String>,
    /// Resize so that the longer side is at most this many pixels.
    pub max_side: Option<u32>,
    /// Divide the resolution by this factor.
    pub downscale: Option<u32>,
    /// Without `splits.json` / `transforms_test.json`, every N-th image is a test view.
    pub eval_every: usize,
    /// Photos with transparency are composited over this colour (training sets it to its
    /// render background, so that a transparent pixel's target is what the render shows there).
    pub background: [f32; 3],
    /// The mask levels to attach and check (`None`: every level whose folder exists). Colour-only
    /// training asks for none, so a mask folder it does not use cannot stop it.
    pub mask_levels: Option<Vec<MaskLevel>>,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions { images_dir: None, max_side: None, downscale: None, eval_every: 8, background: [0.0; 3], mask_levels: None }
    }
}

/// An RGB image, row-major, interleaved, values in 0..1 (sRGB as stored: 3DGS trains on them).
#[derive(Clone, Debug)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

impl SceneError {
    pub fn invalid(path: impl AsRef<Path>, message: impl Into<String>) -> SceneError {
        SceneError::Invalid { path: path.as_ref().to_path_buf(), message: message.into() }
    }
}


impl SceneError {
    pub(crate) fn io(path: impl AsRef<Path>, source: std::io::Error) -> SceneError {
        SceneError::Io { path: path.as_ref().to_path_buf(), source }
    }
}

/// A posed photo as a scene format describes it, before sizes are checked and resized.
pub(crate) struct SourceView {
    /// Name the views are sorted by (COLMAP image name, or file_path relative to the json).
    pub name: String,
    pub image_path: PathBuf,
    /// Intrinsics at the size the format declares.
    pub camera: Camera,
    /// Where the camera came from, for error messages ("cameras.bin camera 3").
    pub camera_source: String,
}

/// What a format loader hands to the common part of `load_scene`.
pub(crate) struct Source {
    pub views: Vec<SourceView>,
    /// Names (`SourceView::name`) of the test views when the format defines a split
    /// (transforms_test.json).
    pub test_names: Option<Vec<String>>,
    pub points: Option<PointCloud>,
    pub warnings: Vec<String>,
}

/// Loads a scene folder (COLMAP or transforms.json layout).
pub fn load_scene(root: &Path, opts: &LoadOptions) -> Result<Scene, SceneError> {
    if root.is_file() {
        return Err(SceneError::invalid(root, "is a file, not a scene folder (render or view a model file instead)"));
    }
    if !root.is_dir() {
        return Err(SceneError::invalid(root, "scene folder does not exist"));
    }
    let images_dir = opts.images_dir.as_deref();
    let source = if let Some(sparse) = colmap::find_sparse_dir(root) {
        colmap::load(root, &sparse, images_dir)?
    } else if transforms::find(root).is_some() {
        transforms::load(root, images_dir)?
    } else {
        return Err(SceneError::invalid(
            root,
            "no scene found: expected sparse/0/cameras.bin|txt (COLMAP) or transforms.json / transforms_train.json (NeRF)",
        ));
    };
    finish(root, source, opts)
}

/// Per view: the sizes a mask may legitimately have besides the training size.
pub(crate) struct ViewSizes {
    /// Size the format declares and size of the image file (often equal).
    pub originals: [(u32, u32); 2],
}

fn finish(root: &Path, mut source: Source, opts: &LoadOptions) -> Result<Scene, SceneError> {
    let mut warnings = std::mem::take(&mut source.warnings);
    source.views.sort_by(|a, b| a.name.cmp(&b.name));
    let stems = unique_stems(&source.views, &mut warnings);
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = stems.iter().find(|s| !seen.insert(s.as_str())) {
        let listed: Vec<String> = source.views.iter().zip(&stems).filter(|(_, s)| *s == dup).map(|(v, _)| format!("{} (in {})", v.name, v.camera_source)).collect();
        return Err(SceneError::invalid(root, format!("two views are both named {dup}: {}; is one frame listed twice?", listed.join(" and "))));
    }
    let renamed = stems.iter().zip(&source.views).any(|(s, v)| *s != stem_of(&v.name));
    let test_stems: Option<Vec<String>> = source.test_names.as_ref().map(|names| {
        let names: std::collections::HashSet<&str> = names.iter().map(String::as_str).collect();
        source.views.iter().zip(&stems).filter(|(v, _)| names.contains(v.name.as_str())).map(|(_, s)| s.clone()).collect()
    });

    let mut views = Vec::with_capacity(source.views.len());
    let mut sizes = Vec::with_capacity(source.views.len());
    let mut rescaled: Vec<String> = Vec::new();
    for (sv, stem) in source.views.into_iter().zip(stems) {
        let (aw, ah) = image_dims(&sv.image_path)?;
        let declared = (sv.camera.width, sv.camera.height);
        let camera = if declared == (aw, ah) {
            sv.camera
        } else if let Some(k) = downscale_factor(declared, (aw, ah)) {
            // A pre-downscaled folder (images_2, ...): the camera describes the full-size photo.
            rescaled.push(format!("{} (1/{k})", sv.name));
            sv.camera.resized(aw, ah)
        } else {
            return Err(SceneError::invalid(
                &sv.image_path,
                format!("image is {aw}×{ah} but {} declares {}×{}", sv.camera_source, declared.0, declared.1),
            ));
        };
        let (fw, fh) = target_size(aw, ah, opts);
        if fw.max(fh) < MIN_TRAINING_SIDE && (fw, fh) != (aw, ah) {
            return Err(SceneError::invalid(
                &sv.image_path,
                format!("--downscale {} makes this {aw}×{ah} image {fw}×{fh}; the longer side must stay at least {MIN_TRAINING_SIDE} px", opts.downscale.unwrap_or(1)),
            ));
        }
        let camera = if (fw, fh) == (aw, ah) { camera } else { camera.resized(fw, fh) };
        views.push(View { stem, image_path: sv.image_path, camera, masks: Vec::new() });
        sizes.push(ViewSizes { originals: [declared, (aw, ah)] });
    }
    if !rescaled.is_empty() {
        warnings.push(format!(
            "{} images are smaller than their cameras declare by an integer factor (a pre-downscaled folder?); intrinsics were scaled to match: {}",
            rescaled.len(),
            list_some(&rescaled)
        ));
    }

    let mask_levels = masks::attach(root, &mut views, &sizes, opts.mask_levels.as_deref(), &mut warnings).map_err(|e| match e {
        // A mask looked for under a path-derived name: say why it has that name.
        SceneError::Invalid { path, message } if renamed => SceneError::Invalid {
            path,
            message: format!("{message} (two images share a file name, so every view is named by its path, e.g. {}; name the masks so)", views.first().map_or("", |v| v.stem.as_str())),
        },
        other => other,
    })?;
    let (train, test) = split::assign(root, views, test_stems.as_deref(), opts.eval_every, &mut warnings)?;
    Ok(Scene { root: root.to_path_buf(), train, test, points: source.points, mask_levels, warnings })
}

/// File stems of the views; when two views share one (`cam1/0001.jpg`, `cam2/0001.jpg`, or
/// `train/r_0.png`, `test/r_0.png`), every view uses its name without extension, separators
/// replaced by `_` (one rule for the whole scene, so masks are named one way).
fn unique_stems(views: &[SourceView], warnings: &mut Vec<String>) -> Vec<String> {
    let plain: Vec<String> = views.iter().map(|v| stem_of(&v.name)).collect();
    let mut count: HashMap<&str, usize> = HashMap::new();
    for s in &plain {
        *count.entry(s.as_str()).or_default() += 1;
    }
    let clash = count.values().any(|&c| c > 1);
    let mut renamed = Vec::new();
    let stems = views
        .iter()
        .zip(&plain)
        .map(|(v, s)| {
            if clash {
                let p = Path::new(&v.name);
                let without_ext = p.with_extension("");
                let long = without_ext.to_string_lossy().trim_start_matches("./").replace(['/', '\\'], "_");
                renamed.push(long.clone());
                long
            } else {
                s.clone()
            }
        })
        .collect();
    if !renamed.is_empty() {
        warnings.push(format!(
            "images share a file name, so all {} are named by their path (masks and splits use these names): {}",
            renamed.len(),
            list_some(&renamed)
        ));
    }
    stems
}

/// File name without extension.
pub(crate) fn stem_of(name: &str) -> String {
    Path::new(name).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| name.to_string())
}

/// The first few items of a list, for warnings.
pub(crate) fn list_some(items: &[String]) -> String {
    const SHOWN: usize = 5;
    let mut s = items.iter().take(SHOWN).cloned().collect::<Vec<_>>().join(", ");
    if items.len() > SHOWN {
        s.push_str(&format!(", ... ({} more)", items.len() - SHOWN));
    }
    s
}

/// An integer k ≥ 2 with `actual ≈ declared / k` (within a pixel, either rounding), if any.
fn downscale_factor(declared: (u32, u32), actual: (u32, u32)) -> Option<u32> {
    // Within a pixel of every size is anything of a few pixels: not a photo's copy.
    if actual.0.min(actual.1) < 8 {
        return None;
    }
    (2..=64).find(|&k| {
        let close = |d: u32, a: u32| (d as f64 / k as f64 - a as f64).abs() <= 1.0;
        close(declared.0, actual.0) && close(declared.1, actual.1)
    })
}

/// The smallest longer side a training image may have (`--max-side`'s floor; `--downscale` may
/// not go below it either).
pub const MIN_TRAINING_SIDE: u32 = 16;

/// Training size for an image of `width × height`: `downscale` divides, then `max_side` caps the
/// longer side, keeping the aspect ratio.
pub fn target_size(width: u32, height: u32, opts: &LoadOptions) -> (u32, u32) {
    let (mut w, mut h) = (width as f64, height as f64);
    if let Some(k) = opts.downscale.filter(|&k| k > 1) {
        w = (w / k as f64).round().max(1.0);
        h = (h / k as f64).round().max(1.0);
    }
    if let Some(m) = opts.max_side.filter(|&m| m > 0) {
        let long = w.max(h);
        if long > m as f64 {
            let s = m as f64 / long;
            w = (w * s).round().max(1.0);
            h = (h * s).round().max(1.0);
        }
    }
    (w as u32, h as u32)
}

/// Width and height from an image file's header (no decoding).
pub(crate) fn image_dims(path: &Path) -> Result<(u32, u32), SceneError> {
    let reader = image::ImageReader::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => SceneError::invalid(path, "image file is missing"),
        _ => SceneError::io(path, e),
    })?;
    let reader = reader.with_guessed_format().map_err(|e| SceneError::io(path, e))?;
    let (w, h) = reader.into_dimensions().map_err(|e| SceneError::invalid(path, format!("cannot read image: {e}")))?;
    if w == 0 || h == 0 {
        return Err(SceneError::invalid(path, "image has zero size"));
    }
    Ok((w, h))
}

/// Decodes a view's photo, resized (area filter) to the view's camera resolution; transparent
/// pixels are composited over `background`.
pub fn load_image(view: &View, background: [f32; 3]) -> Result<RgbImage, SceneError> {
    let path = &view.image_path;
    let img = image::ImageReader::open(path)
        .map_err(|e| SceneError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| SceneError::io(path, e))?
        .decode()
        .map_err(|e| SceneError::invalid(path, format!("cannot decode image: {e}")))?;
    let rgb = to_rgb_f32(img, background);
    Ok(resize::resize(rgb, view.camera.width, view.camera.height))
}

/// Interleaved RGB in 0..1; transparent pixels are composited over black.
fn to_rgb_f32(img: image::DynamicImage, background: [f32; 3]) -> RgbImage {
    let (width, height) = (img.width(), img.height());
    let data = match img {
        image::DynamicImage::ImageRgb8(b) => b.into_raw().into_iter().map(|v| v as f32 / 255.0).collect(),
        other => {
            let has_alpha = other.color().has_alpha();
            let rgba = other.into_rgba32f();
            let mut data = Vec::with_capacity(width as usize * height as usize * 3);
            for p in rgba.pixels() {
                let a = if has_alpha { p[3] } else { 1.0 };
                data.extend_from_slice(&[p[0] * a + (1.0 - a) * background[0], p[1] * a + (1.0 - a) * background[1], p[2] * a + (1.0 - a) * background[2]]);
            }
            data
        }
    };
    RgbImage { width, height, data }
}

#[cfg(test)]
pub(crate) mod test_util {
    use std::path::PathBuf;

    /// A fresh, empty directory under the system temp dir, removed with everything in it when
    /// the guard is dropped (at the end of the test, passed or failed).
    pub fn temp_dir(name: &str) -> TempDir {
        static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("unilift-test-{}-{n}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    pub struct TempDir(PathBuf);

    impl std::ops::Deref for TempDir {
        type Target = std::path::Path;
        fn deref(&self) -> &std::path::Path {
            &self.0
        }
    }

    impl AsRef<std::path::Path> for TempDir {
        fn as_ref(&self) -> &std::path::Path {
            &self.0
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// An 8-bit palette PNG: `plte` colours, `idx` the `w × h` indices, row by row.
    pub fn palette_png(plte: &[[u8; 3]], w: u32, h: u32, idx: &[u8]) -> Vec<u8> {
        use std::io::Write;
        let chunk = |out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]| {
            out.extend_from_slice(&(data.len() as u32).to_be_bytes());
            let body: Vec<u8> = kind.iter().chain(data).copied().collect();
            out.extend_from_slice(&body);
            out.extend_from_slice(&crate::model::crc32(&body).to_be_bytes());
        };
        let mut raw = Vec::new();
        for row in idx.chunks(w as usize) {
            raw.push(0); // filter: none
            raw.extend_from_slice(row);
        }
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&raw).unwrap();
        let mut ihdr = Vec::new();
        ihdr.extend_from_slice(&w.to_be_bytes());
        ihdr.extend_from_slice(&h.to_be_bytes());
        ihdr.extend_from_slice(&[8, 3, 0, 0, 0]);
        let mut out = super::masks::PNG_SIGNATURE.to_vec();
        chunk(&mut out, b"IHDR", &ihdr);
        chunk(&mut out, b"PLTE", &plte.concat());
        chunk(&mut out, b"IDAT", &z.finish().unwrap());
        chunk(&mut out, b"IEND", &[]);
        out
    }

    /// Writes a small RGB PNG (a gradient, so resizes are checkable).
    pub fn write_png(path: &std::path::Path, w: u32, h: u32) {
        if let Some(p) = path.parent() {
            std::fs::create_dir_all(p).unwrap();
        }
        let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7 % 256) as u8, (y * 5 % 256) as u8, 128]));
        img.save(path).unwrap();
    }
}

#[cfg(test)]
mod tests {
    use super::test_util::*;
    use super::*;
    use glam::{Mat3, Vec3};

    #[test]
    fn resize_option_math() {
        let o = |max_side, downscale| LoadOptions { max_side, downscale, ..LoadOptions::default() };
        assert_eq!(target_size(1080, 1920, &o(None, None)), (1080, 1920));
        assert_eq!(target_size(1080, 1920, &o(None, Some(2))), (540, 960));
        assert_eq!(target_size(1081, 1921, &o(None, Some(2))), (541, 961));
        assert_eq!(target_size(1000, 667, &o(None, Some(4))), (250, 167));
        assert_eq!(target_size(1080, 1920, &o(Some(1600), None)), (900, 1600));
        assert_eq!(target_size(1920, 1080, &o(Some(1000), None)), (1000, 563));
        assert_eq!(target_size(800, 600, &o(Some(1600), None)), (800, 600));
        assert_eq!(target_size(4000, 3000, &o(Some(1000), Some(2))), (1000, 750));
        assert_eq!(target_size(3, 1, &o(Some(1), None)), (1, 1));
        assert_eq!(downscale_factor((1000, 667), (500, 334)), Some(2));
        assert_eq!(downscale_factor((1000, 667), (500, 400)), None);
        assert_eq!(downscale_factor((64, 48), (1, 1)), None, "a 1×1 image is no copy of a 64×48 one");
        assert_eq!(downscale_factor((64, 48), (8, 6)), None);
        assert_eq!(downscale_factor((64, 48), (16, 12)), Some(4));
    }

    #[test]
    fn load_image_area_resizes_and_composites_alpha() {
        let dir = temp_dir("loadimg");
        let path = dir.join("a.png");
        // 4×2 RGBA: left half white opaque, right half white at alpha 0 (→ black).
        let img = image::RgbaImage::from_fn(4, 2, |x, _| image::Rgba([255, 255, 255, if x < 2 { 255 } else { 0 }]));
        img.save(&path).unwrap();
        let camera = Camera { width: 2, height: 1, fx: 1.0, fy: 1.0, cx: 1.0, cy: 0.5, rotation: Mat3::IDENTITY, translation: Vec3::ZERO };
        let view = View { stem: "a".into(), image_path: path.clone(), camera, masks: vec![] };
        let out = load_image(&view, [0.0; 3]).unwrap();
        assert_eq!((out.width, out.height), (2, 1));
        assert_eq!(out.data, vec![1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        // Over another background the transparent half takes its colour.
        let out = load_image(&view, [0.25, 0.5, 1.0]).unwrap();
        assert_eq!(out.data, vec![1.0, 1.0, 1.0, 0.25, 0.5, 1.0]);

        // 16-bit grayscale decodes too.
        let g16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(3, 3, image::Luma([65535]));
        g16.save(&path).unwrap();
        let view = View { camera: Camera { width: 3, height: 3, ..view.camera.clone() }, ..view };
        assert!(load_image(&view, [0.0; 3]).unwrap().data.iter().all(|&v| (v - 1.0).abs() < 1e-6));

        std::fs::write(&path, b"not a png").unwrap();
        let err = load_image(&view, [0.0; 3]).unwrap_err().to_string();
        assert!(err.contains("a.png"), "{err}");
    }

    #[test]
    fn missing_scene_is_an_error() {
        let dir = temp_dir("empty");
        let err = load_scene(&dir, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("no scene found"), "{err}");
    }
}
