//! The differentiable tile rasterizer: the model on the GPU, forward and backward passes.

pub mod gaussians_gpu;
pub mod rasterizer;

pub use gaussians_gpu::{FlatParams, GpuGaussians, ParamGroup};
pub use rasterizer::{FrameImages, FrameStats, GpuGradients, Rasterizer, RenderSettings};
