//! The wgpu context and generic kernels (sort, scan).

pub mod context;
pub mod kernel;
pub mod scan;
pub mod sort;

pub use context::{GpuCaps, GpuContext, GpuError};
pub use kernel::{Binding, Kernel};
pub use scan::PrefixSum;
pub use sort::{bench_sort, bench_sort_bits, RadixSort};

/// One GPU context shared by every test of this test binary (pipelines compile once), or `None`
/// (with the reason on stderr) where no usable adapter exists, so GPU tests skip.
#[cfg(test)]
pub fn test_context() -> Option<&'static GpuContext> {
    static CTX: std::sync::OnceLock<Option<GpuContext>> = std::sync::OnceLock::new();
    CTX.get_or_init(|| match GpuContext::new(None) {
        Ok(ctx) => {
            eprintln!("GPU tests run on {}", ctx.describe());
            Some(ctx)
        }
        Err(e) => {
            eprintln!("skipping GPU tests: {e}");
            None
        }
    })
    .as_ref()
}
