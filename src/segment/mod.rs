//! Segmentation inference: clustering of per-Gaussian features.

pub mod hdbscan;
