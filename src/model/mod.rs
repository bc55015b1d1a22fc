//! The Gaussian model on the CPU, its initialisation and its file formats.

pub mod gaussians;
pub mod init;
pub mod ply;

pub use gaussians::GaussianCloud;

/// `point_cloud.ply` inside a run folder, or the file itself.
pub fn model_path(model: &std::path::Path) -> std::path::PathBuf {
    if model.is_dir() {
        model.join("point_cloud.ply")
    } else {
        model.to_path_buf()
    }
}
