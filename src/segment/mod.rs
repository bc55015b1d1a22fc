//! Segmentation inference: the codebook argmax over the codes training used, and clustering of
//! per-Gaussian features (the clustering baseline).

pub mod codebook;
pub mod hdbscan;

pub use codebook::InferenceCodebook;
