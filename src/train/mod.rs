//! Losses, optimizer, densification and the training loop.

pub mod adam;
pub mod codebook;
pub mod config;
pub mod contrastive;
pub mod densify;
pub mod filter;
pub mod segment;
pub mod loss;
pub mod trainer;

pub use config::TrainConfig;
pub use trainer::{Checkpoint, ImageView, StepStats, TrainError, Trainer, ViewMetrics};

/// A kernel's source with the shared 16-d vector helpers and workgroup sums (shaders/vec16.wgsl)
/// in front.
fn with_vec16(src: &str) -> String {
    format!("{}\n{src}", include_str!("../../shaders/vec16.wgsl"))
}

/// Preprocessor flags of the segmentation kernels: `SUBGROUPS` gives their entry points the lane
/// index that `uniform_loop_wgsl`'s broadcasting loops read.
fn loop_flags(caps: &crate::gpu::GpuCaps) -> Vec<&'static str> {
    if caps.subgroups { vec!["SUBGROUPS"] } else { Vec::new() }
}
