//! Losses, optimizer, densification and the training loop.

pub mod adam;
pub mod codebook;
pub mod config;
pub mod contrastive;
pub mod densify;
pub mod filter;
pub mod history;
pub mod segment;
pub mod loss;
pub mod rng;
pub mod trainer;

pub use config::TrainConfig;
pub use trainer::{Checkpoint, ImageView, StepStats, TrainError, Trainer, ViewMetrics};

/// A kernel's source with the shared 16-d vector helpers (shaders/vec16.wgsl) and workgroup sums
/// (shaders/workgroup_sums.wgsl) in front.
fn with_vec16(src: &str) -> String {
    format!("{}\n{}\n{src}", crate::gpu::kernel::VEC16_WGSL, include_str!("../../shaders/workgroup_sums.wgsl"))
}
