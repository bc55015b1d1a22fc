//! The photometric loss on the GPU: 0.8·L1 + 0.2·D-SSIM and its gradient (shaders/loss.wgsl).

use std::sync::Arc;

use crate::gpu::kernel::{groups_1d, preprocess, storage_buffer, uniform_from, Binding, Kernel};
use crate::gpu::GpuContext;

/// Mirrors `LossParams` in shaders/loss.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct LossParams {
    pub width: u32,
    pub height: u32,
    pub pixels: u32,
    pub _pad: u32,
    pub ssim_weight: f32,
    pub inv_count: f32,
    pub _pad1: f32,
    pub _pad2: f32,
}

/// The normalised 11-tap Gaussian window (σ = 1.5) of 3DGS's SSIM.
pub fn ssim_window() -> [f32; 11] {
    let mut w = [0.0f64; 11];
    for (i, v) in w.iter_mut().enumerate() {
        let x = i as f64 - 5.0;
        *v = (-(x * x) / (2.0 * 1.5 * 1.5)).exp();
    }
    let sum: f64 = w.iter().sum();
    w.map(|v| (v / sum) as f32)
}

/// Sums over one image, from the partial sums the kernels write.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossValues {
    pub loss: f64,
    pub l1: f64,
    pub ssim: f64,
    pub mse: f64,
}

impl LossValues {
    pub fn psnr(&self) -> f64 {
        -10.0 * self.mse.max(1e-20).log10()
    }

    /// Combines the per-workgroup partial sums `[l1, ssim, squared error, _]`.
    pub fn from_partials(partials: &[f32], pixels: u32, ssim_weight: f32) -> LossValues {
        let (mut l1, mut ssim, mut se) = (0.0f64, 0.0f64, 0.0f64);
        for p in partials.chunks_exact(4) {
            l1 += p[0] as f64;
            ssim += p[1] as f64;
            se += p[2] as f64;
        }
        let n = 3.0 * pixels as f64;
        let (l1, ssim, mse) = (l1 / n, ssim / n, se / n);
        let w = ssim_weight as f64;
        LossValues { loss: (1.0 - w) * l1 + w * (1.0 - ssim), l1, ssim, mse }
    }
}

pub struct PhotometricLoss {
    ctx: GpuContext,
    kernels: [Arc<Kernel>; 4],
    params: wgpu::Buffer,
    maps5: wgpu::Buffer,
    coef3: wgpu::Buffer,
    maps3: wgpu::Buffer,
    pub grad: wgpu::Buffer,
    pub partials: wgpu::Buffer,
    pixels: u32,
}

impl PhotometricLoss {
    pub fn new(ctx: &GpuContext) -> PhotometricLoss {
        use Binding::{Read as R, ReadWrite as W, Uniform as U};
        let window = ssim_window().iter().map(|v| format!("{v:.9}")).collect::<Vec<_>>().join(", ");
        let common = include_str!("../../shaders/common.wgsl");
        let src = preprocess(&format!("{common}\n{}", super::with_vec16(include_str!("../../shaders/loss.wgsl"))), &[], &[("GAUSS", window)]);
        let b = [U, R, R, W, W, W, W, W];
        let kernels = ["ssim_h", "ssim_v", "grad_h", "grad_v"].map(|e| Kernel::get(ctx, "loss", &src, e, &b));
        let empty = || storage_buffer(ctx, "loss scratch", 16);
        PhotometricLoss {
            ctx: ctx.clone(),
            kernels,
            params: uniform_from(ctx, "loss params", &LossParams::default()),
            maps5: empty(),
            coef3: empty(),
            maps3: empty(),
            grad: empty(),
            partials: empty(),
            pixels: 0,
        }
    }

    fn ensure(&mut self, pixels: u32) {
        if pixels == self.pixels {
            return;
        }
        let n3 = pixels as u64 * 3 * 4;
        // The scratch maps: one vec4 per pixel and quantity.
        let n4 = pixels as u64 * 16;
        self.maps5 = storage_buffer(&self.ctx, "ssim maps", 5 * n4);
        self.coef3 = storage_buffer(&self.ctx, "ssim coefficients", 3 * n4);
        self.maps3 = storage_buffer(&self.ctx, "ssim blurred coefficients", 3 * n4);
        self.grad = storage_buffer(&self.ctx, "image gradient", n3);
        let g = groups_1d(pixels);
        self.partials = storage_buffer(&self.ctx, "loss partials", (g[0] * g[1]) as u64 * 16);
        self.pixels = pixels;
    }

    /// Number of f32 in `partials` after `record`.
    pub fn partials_len(&self) -> usize {
        let g = groups_1d(self.pixels);
        (g[0] * g[1] * 4) as usize
    }

    /// Records loss and gradient of `pred` against `target` (both 3 · width · height floats);
    /// the gradient lands in `self.grad`, partial sums in `self.partials`.
    pub fn record(&mut self, encoder: &mut wgpu::CommandEncoder, pred: &wgpu::Buffer, target: &wgpu::Buffer, width: u32, height: u32, ssim_weight: f32) {
        let pixels = width * height;
        self.ensure(pixels);
        let params = LossParams { width, height, pixels, ssim_weight, inv_count: 1.0 / (3.0 * pixels as f32), ..Default::default() };
        self.ctx.queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&params));
        let buffers = [&self.params, pred, target, &self.maps5, &self.coef3, &self.maps3, &self.grad, &self.partials];
        for k in &self.kernels {
            k.dispatch_1d(&self.ctx, encoder, &buffers, pixels);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_is_normalised_and_symmetric() {
        let w = ssim_window();
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(w[0], w[10]);
        assert!(w[5] > w[4]);
        assert_eq!(std::mem::size_of::<LossParams>(), 32);
    }
}
