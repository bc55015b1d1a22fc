//! The wgpu context and generic kernels (sort, scan).

pub mod context;
pub mod kernel;

pub use context::{GpuCaps, GpuContext, GpuError};
pub use kernel::{Binding, Kernel};
