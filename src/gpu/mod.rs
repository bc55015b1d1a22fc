//! The wgpu context and generic kernels.
