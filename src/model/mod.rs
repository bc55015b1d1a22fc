//! The Gaussian model on the CPU, its initialisation and its file formats.

pub mod gaussians;
pub mod init;
pub mod ply;

pub use gaussians::GaussianCloud;
