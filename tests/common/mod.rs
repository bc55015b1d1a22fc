//! Test support shared by the integration tests (`mod common;`): the CPU f64 reference of the
//! rasterizer and the training loss, finite differences, and deterministic test scenes.
//!
//! - [`reference`]: `render` / `render_f64` (forward oracle), per-Gaussian `preprocess`, `margins`.
//! - [`loss`]: `ssim_map`, `ssim`, `l1`, `l1_dssim_loss` (3DGS SSIM, zero padding).
//! - [`fd`]: `central_difference`, parameter `Group`s, `ImageWeights`, error measures.
//! - [`app`] (with the `gui` feature): the viewer's offscreen harness: scenes, clicks, the editor.
//! - [`scenes`]: `look_at_camera`, `random_scene` (stress / well-conditioned), `training_target_scene`.

#![allow(dead_code, unused_imports, clippy::needless_range_loop)]

#[cfg(feature = "gui")]
pub mod app;
pub mod fd;
pub mod gpu;
pub mod loss;
pub mod reference;
pub mod scenes;

pub use fd::{
    central_difference, group_gradient, max_abs_diff, max_relative_error, relative_error, Group, ImageWeights,
};
pub use loss::{l1, l1_dssim_loss, ssim, ssim_map};
pub use reference::{render, render_f64, CameraF64, CloudF64, RefImage};
pub use scenes::{look_at_camera, random_scene, training_target_scene, SceneKind, TestScene, TrainingScene};
