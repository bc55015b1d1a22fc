//! One GPU context per test binary, and helpers to run the real rasterizer on a cloud.
//! Without an adapter the GPU tests skip with a printed reason, unless `UNILIFT_REQUIRE_GPU` is
//! set (CI sets it), in which case they fail.

use std::sync::OnceLock;

use unilift::gpu::GpuContext;
use unilift::model::GaussianCloud;
use unilift::render::gaussians_gpu::download_groups;
use unilift::render::{FlatParams, FrameImages, GpuGaussians, GpuGradients, Rasterizer, RenderSettings};
use unilift::scene::Camera;

pub fn context() -> Option<&'static GpuContext> {
    static CTX: OnceLock<Option<GpuContext>> = OnceLock::new();
    CTX.get_or_init(|| match GpuContext::new(None) {
        Ok(ctx) => {
            eprintln!("GPU: {}", ctx.describe());
            Some(ctx)
        }
        Err(e) => {
            if std::env::var_os("UNILIFT_REQUIRE_GPU").is_some() {
                panic!("UNILIFT_REQUIRE_GPU is set but no GPU is usable: {e}");
            }
            eprintln!("skipping GPU test: {e}");
            None
        }
    })
    .as_ref()
}

/// The context, and where it has one known subgroup size also a copy that takes the size as
/// unknown: the segmentation kernels then compile their plain loops instead of the broadcasting
/// ones (`gpu::kernel::uniform_loop_wgsl`), and a test run on both checks both.
#[allow(dead_code)]
pub fn loop_variants(ctx: &GpuContext) -> Vec<GpuContext> {
    let mut variants = vec![ctx.clone()];
    if ctx.caps.fixed_subgroup_size != 0 {
        let mut plain = ctx.clone();
        plain.caps.fixed_subgroup_size = 0;
        variants.push(plain);
    }
    variants
}

pub fn settings(sh_degree: u32, background: [f64; 3], feature_geometry: bool) -> RenderSettings {
    RenderSettings { background: background.map(|v| v as f32), sh_degree, feature_geometry, blend_extra: true, reuse_sorted_frame: 0 }
}

pub fn render(ctx: &GpuContext, cloud: &GaussianCloud, cam: &Camera, settings: &RenderSettings) -> FrameImages {
    let model = GpuGaussians::upload(ctx, cloud).expect("upload");
    let mut r = Rasterizer::new(ctx, cloud.extra_channels);
    r.forward(&model, cam, settings).expect("forward");
    r.read_frame().expect("readback")
}

/// [`gradients`] of a test scene with the colour and feature weights of `weights` as upstream
/// gradients (the backward takes no alpha or depth ones).
pub fn gradients_for(ctx: &GpuContext, scene: &super::TestScene, settings: &RenderSettings, weights: &super::ImageWeights) -> FlatParams {
    let v_rgb: Vec<f32> = weights.rgb.iter().map(|&v| v as f32).collect();
    let v_extra: Vec<f32> = weights.extra.iter().map(|&v| v as f32).collect();
    gradients(ctx, &scene.cloud, &scene.camera, settings, &v_rgb, &v_extra)
}

/// Forward + backward with the given output gradients; returns parameter gradients (GPU layout).
/// The gradient buffers start out holding a stale non-zero value, as after an earlier step: the
/// backward must overwrite all of them, culled Gaussians and unused SH bands included.
pub fn gradients(ctx: &GpuContext, cloud: &GaussianCloud, cam: &Camera, settings: &RenderSettings, v_rgb: &[f32], v_extra: &[f32]) -> FlatParams {
    gradients_over(ctx, cloud, cam, settings, v_rgb, v_extra, 7.0)
}

/// [`gradients`] into buffers that hold `stale` in every scalar before the backward.
pub fn gradients_over(ctx: &GpuContext, cloud: &GaussianCloud, cam: &Camera, settings: &RenderSettings, v_rgb: &[f32], v_extra: &[f32], stale: f32) -> FlatParams {
    let model = GpuGaussians::upload(ctx, cloud).expect("upload");
    let mut r = Rasterizer::new(ctx, cloud.extra_channels);
    r.forward(&model, cam, settings).expect("forward");
    let grads = GpuGradients::new(ctx, cloud.len(), cloud.extra_channels);
    for g in &grads.params {
        ctx.queue.write_buffer(g, 0, bytemuck::cast_slice(&vec![stale; (g.size() / 4) as usize]));
    }
    let v_rgb = unilift::gpu::kernel::storage_from(ctx, "v_rgb", v_rgb);
    let v_extra = unilift::gpu::kernel::storage_from(ctx, "v_extra", v_extra);
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    r.backward(&mut encoder, &model, &grads, &v_rgb, &v_extra);
    ctx.queue.submit([encoder.finish()]);
    download_groups(ctx, &grads.params, cloud.len(), cloud.extra_channels).expect("readback")
}
