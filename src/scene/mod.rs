//! Scene folders: COLMAP (`sparse/0`, bin or txt) or NeRF `transforms*.json`, images, instance
//! masks and the train/test split.

pub mod camera;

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

#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// Image folder name inside the scene (default `images`).
    pub images_dir: Option<String>,
    /// Resize so that the longer side is at most this many pixels.
    pub max_side: Option<u32>,
    /// Divide the resolution by this factor.
    pub downscale: Option<u32>,
    /// Without `splits.json` / `transforms_test.json`, every N-th image is a test view.
    pub eval_every: usize,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions { images_dir: None, max_side: None, downscale: None, eval_every: 8 }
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

/// Loads a scene folder (COLMAP or transforms.json layout).
pub fn load_scene(root: &Path, opts: &LoadOptions) -> Result<Scene, SceneError> {
    let _ = opts;
    Err(SceneError::invalid(root, "scene loading is not written yet"))
}

/// Decodes a view's photo, resized (area filter) to the view's camera resolution.
pub fn load_image(view: &View) -> Result<RgbImage, SceneError> {
    Err(SceneError::invalid(&view.image_path, "image loading is not written yet"))
}
