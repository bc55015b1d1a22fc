//! unilift: segmented 3D Gaussian Splatting (Unified-Lift) on wgpu.
//!
//! Domains, one folder each:
//! - [`scene`]: scene folders (COLMAP, transforms.json, masks, splits) and cameras.
//! - [`model`]: the Gaussian model on the CPU, its initialisation and file formats (PLY).
//! - [`gpu`]: the wgpu context and the generic kernels (sort, scan).
//! - [`render`]: the differentiable tile rasterizer (forward and backward).
//! - [`train`]: losses, optimizer, densification and the training loop.
//! - [`synth`]: generated benchmark scenes with ground-truth instances.
//! - [`eval`]: the published segmentation and image metrics.
//! - [`segment`]: segmentation inference (HDBSCAN clustering of per-Gaussian features).
//! - [`edit`]: selecting, deleting, copy-pasting and placing Gaussians, with undo.

#[cfg(feature = "gui")]
pub mod app;
pub mod cli;
pub mod edit;
pub mod eval;
pub mod gpu;
pub mod model;
pub mod render;
pub mod scene;
pub mod segment;
pub mod synth;
pub mod train;
