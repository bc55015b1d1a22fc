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
