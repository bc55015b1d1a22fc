//! The noisy-label filter (shaders/filter.wgsl): which pixels' pseudo-labels the codebook
//! losses may trust, and the per-pixel uncertainty W that the uncertainty view shows.

use std::sync::Arc;

use super::codebook::{Association, MaskLayout};
use crate::gpu::kernel::{groups_1d, preprocess, storage_buffer, storage_from, uniform_from, uniform_loop_flags, uniform_loop_wgsl, Binding, Kernel, LoopValue};
use crate::gpu::GpuContext;

/// Mirrors `FilterParams` in shaders/filter.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct FilterParams {
    pub count: u32,
    pub channels: u32,
    pub offset: u32,
    pub masks: u32,
    pub num_chunks: u32,
    pub tau: f32,
    pub _pad: [u32; 2],
}

pub struct NoisyLabelFilter {
    ctx: GpuContext,
    kernels: [Arc<Kernel>; 5],
}

impl NoisyLabelFilter {
    pub fn new(ctx: &GpuContext) -> NoisyLabelFilter {
        use Binding::{Read as R, ReadWrite as W, Uniform as U};
        let flags = uniform_loop_flags(&ctx.caps);
        let values = [LoopValue { name: "u", ty: "V16", load: "centroid({i})" }, LoopValue { name: "t", ty: "f32", load: "temps[{i}]" }];
        let mask_loop = uniform_loop_wgsl(&ctx.caps, "params.masks", "m", &values, "weigh_mask(&sum, &own_e, f0, f1, f2, f3, own, m, u, t, valid);");
        let src = preprocess(&super::with_vec16(include_str!("../../shaders/filter.wgsl")), &flags, &[("MASK_LOOP", mask_loop)]);
        let key = format!("filter_sg{}_{}", ctx.caps.fixed_subgroup_size, flags.join("_"));
        let b = [U, R, R, R, R, R, W, W, W, W, W, W, W];
        let kernels = ["chunk_sums", "mask_centroids", "chunk_spread", "mask_temps", "weights"].map(|e| Kernel::get(ctx, &key, &src, e, &b));
        NoisyLabelFilter { ctx: ctx.clone(), kernels }
    }

    /// Records the filter for one level: overwrites `assoc.keep` and `assoc.kept`, and returns
    /// the per-pixel uncertainty W (image order).
    pub fn record(&self, encoder: &mut wgpu::CommandEncoder, features: &wgpu::Buffer, channels: usize, offset: usize, layout: &MaskLayout, assoc: &Association, tau: f32) -> wgpu::Buffer {
        let ctx = &self.ctx;
        let chunks = layout.num_chunks();
        let masks = layout.ids.len();
        let count = layout.pixels.len();
        let params = FilterParams {
            count: count as u32,
            channels: channels as u32,
            offset: offset as u32,
            masks: masks as u32,
            num_chunks: chunks as u32,
            tau,
            _pad: [0; 2],
        };
        let params = uniform_from(ctx, "filter params", &params);
        let mask_chunks = storage_from(ctx, "mask chunks", &layout.mask_chunks());
        let pixel_mask = storage_from(ctx, "pixel masks", &layout.pixel_masks());
        let part = storage_buffer(ctx, "filter chunk sums", (chunks * 16 * 4) as u64);
        let centroids = storage_buffer(ctx, "filter centroids", (masks * 16 * 4) as u64);
        let spread = storage_buffer(ctx, "filter spread", (chunks * 4) as u64);
        let temps = storage_buffer(ctx, "filter temperatures", (masks * 4) as u64);
        // Image order: a layout that leaves pixels out (sampled, or mask 0 ignored) still writes
        // at their image index.
        let image_pixels = layout.pixels.iter().max().map_or(1, |&p| p as usize + 1);
        let w = storage_buffer(ctx, "uncertainty", (image_pixels * 4) as u64);
        encoder.clear_buffer(&assoc.kept, 0, None);
        let b = [&params, features, &assoc.layout_pixels, &assoc.layout_chunks, &mask_chunks, &pixel_mask, &part, &centroids, &spread, &temps, &w, &assoc.keep, &assoc.kept];
        self.kernels[0].dispatch(ctx, encoder, &b, [chunks as u32, 1, 1]);
        self.kernels[1].dispatch_1d(ctx, encoder, &b, masks as u32);
        self.kernels[2].dispatch(ctx, encoder, &b, [chunks as u32, 1, 1]);
        self.kernels[3].dispatch_1d(ctx, encoder, &b, masks as u32);
        self.kernels[4].dispatch(ctx, encoder, &b, groups_1d(count as u32));
        w
    }
}

/// The uncertainty map W (METHOD.md §4) of a rendered feature image (`channels` floats per pixel,
/// the level's 16 at `offset`) against the view's mask: one value in [0, 1] per pixel, image order.
pub fn uncertainty_map(ctx: &GpuContext, features: &wgpu::Buffer, channels: usize, offset: usize, mask: &[u16]) -> Result<Vec<f32>, crate::gpu::GpuError> {
    let layout = MaskLayout::from_mask(mask);
    let assoc = super::codebook::CodebookKernels::new(ctx).prepare(&layout, 1);
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    let w = NoisyLabelFilter::new(ctx).record(&mut encoder, features, channels, offset, &layout, &assoc, 0.8);
    let bytes = crate::gpu::kernel::read_buffers(ctx, encoder, &[(&w, (mask.len() * 4) as u64)])?;
    Ok(bytemuck::pod_collect_to_vec(&bytes[0]))
}

#[cfg(test)]
mod tests {
    #[test]
    fn params_size() {
        assert_eq!(std::mem::size_of::<super::FilterParams>(), 32);
    }
}
