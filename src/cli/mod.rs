//! The command-line front ends of the headless jobs (train, render, bench). Each parses its own
//! arguments and calls into the domain modules; errors carry context for the user (anyhow).

pub mod bench;
pub mod render;
pub mod train;

pub use crate::model::ply::write_atomic;

/// A GPU context with the adapter printed, or an error that says what to install.
pub fn gpu(adapter: Option<&str>) -> anyhow::Result<crate::gpu::GpuContext> {
    let ctx = crate::gpu::GpuContext::new(adapter)?;
    eprintln!("GPU: {}", ctx.describe());
    Ok(ctx)
}
