//! The tile rasterizer: projection, depth sort, tile binning, blending (forward), and the
//! matching backward pass. Knows cameras and Gaussians; nothing of losses or optimizers.

use std::sync::Arc;

use super::gaussians_gpu::{GpuGaussians, ParamGroup};
use crate::gpu::kernel::{groups_1d, preprocess, read_buffers, storage_buffer, storage_from, storage_size, uniform_from, Binding, Kernel, StageTimer};
use crate::gpu::scan::PrefixSum;
use crate::gpu::sort::RadixSort;
use crate::gpu::{GpuContext, GpuError};
use crate::scene::Camera;

pub const TILE: u32 = 16;

/// Bits of the depth sort key written by shaders/project.wgsl.
const DEPTH_KEY_BITS: u32 = 20;

/// Mirrors `RenderUniforms` in shaders/common.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RenderUniforms {
    pub view: [[f32; 4]; 3],
    pub center: [f32; 4],
    pub focal: [f32; 4],
    pub image: [u32; 4],
    pub background: [f32; 4],
    pub counts: [u32; 4],
}

/// Mirrors `Splat2D` in shaders/common.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Splat2D {
    pub xy: [f32; 2],
    pub depth: f32,
    pub radius: f32,
    pub conic: [f32; 3],
    pub opacity: f32,
    pub rgb: [f32; 3],
    /// ln(1 / (255 · opacity)): below this exponent a pixel gets α < 1/255.
    pub power_min: f32,
}

/// Mirrors `BinParams` in shaders/tiles.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct BinParams {
    num_gaussians: u32,
    num_intersections: u32,
    tiles_x: u32,
    tiles_y: u32,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    pub background: [f32; 3],
    /// Active SH degree (bands above are ignored).
    pub sh_degree: u32,
    /// Whether gradients of the extra channels reach opacity and geometry (backward only).
    pub feature_geometry: bool,
    /// Blend the extra channels (off: colour, depth, transmittance and the dominant Gaussian
    /// only, about half the blending work; the extra image is then stale). The viewer turns it
    /// off for colour frames and re-blends one tile when it needs a pixel's features.
    pub blend_extra: bool,
    /// Up to this many frames in a row may blend in the depth order of the last sorted frame,
    /// with that frame's view-dependent colours, instead of sorting and evaluating the SH again
    /// (0: every frame is exact). The kept frame must be of the same Gaussian count and SH
    /// degree, else the frame sorts; `Rasterizer::forget_sorted_frame` drops it when the model's
    /// values change. The viewer allows a few while the camera moves: the depth sort and most of
    /// the projection's loads are then left out of most moving frames, their order and colours
    /// lag the camera by a frame or two, and the frame after the motion is exact again.
    pub reuse_sorted_frame: u32,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings { background: [0.0; 3], sh_degree: 3, feature_geometry: false, blend_extra: true, reuse_sorted_frame: 0 }
    }
}

/// What the last forward pass did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameStats {
    pub width: u32,
    pub height: u32,
    pub num_gaussians: u32,
    pub num_intersections: u32,
}

pub fn render_uniforms(cam: &Camera, settings: &RenderSettings, num_gaussians: usize) -> RenderUniforms {
    let r = cam.rotation;
    let t = cam.translation;
    let row = |i: usize| [r.col(0)[i], r.col(1)[i], r.col(2)[i], t[i]];
    let c = cam.center();
    RenderUniforms {
        view: [row(0), row(1), row(2)],
        center: [c.x, c.y, c.z, 0.0],
        focal: [cam.fx, cam.fy, cam.cx, cam.cy],
        image: [cam.width, cam.height, cam.width.div_ceil(TILE), cam.height.div_ceil(TILE)],
        background: [settings.background[0], settings.background[1], settings.background[2], 0.0],
        counts: [num_gaussians as u32, settings.sh_degree.min(3), settings.feature_geometry as u32, 0],
    }
}

/// Forward outputs, valid after `forward` until the next call.
pub struct FrameBuffers {
    /// Interleaved RGB with background, `3 · pixels`.
    pub rgb: wgpu::Buffer,
    /// Blended extra channels, `C · pixels`.
    pub extra: wgpu::Buffer,
    pub depth: wgpu::Buffer,
    pub transmittance: wgpu::Buffer,
    pub count: wgpu::Buffer,
    /// Per pixel, the Gaussian with the largest blending weight (`u32::MAX` where none).
    pub dominant: wgpu::Buffer,
}

/// Gradients the backward pass produces, indexed like `ParamGroup::ALL`, plus the
/// densification statistics it accumulates.
pub struct GpuGradients {
    pub params: [wgpu::Buffer; 7],
    pub grad2d: wgpu::Buffer,
    pub grad_accum: wgpu::Buffer,
    pub grad_count: wgpu::Buffer,
    pub max_radius: wgpu::Buffer,
}

impl GpuGradients {
    pub fn new(ctx: &GpuContext, count: usize, extra_channels: usize) -> GpuGradients {
        let n = count as u64;
        GpuGradients {
            params: GpuGaussians::zeros_like(ctx, count, extra_channels, "grad"),
            grad2d: storage_buffer(ctx, "grad2d", n * 9 * 4),
            grad_accum: storage_buffer(ctx, "grad_accum", n * 4),
            grad_count: storage_buffer(ctx, "grad_count", n * 4),
            max_radius: storage_buffer(ctx, "max_radius", n * 4),
        }
    }

    pub fn param(&self, group: ParamGroup) -> &wgpu::Buffer {
        &self.params[group as usize]
    }
}

/// A buffer that is replaced by a larger one when a frame needs more room.
struct Scratch {
    label: &'static str,
    buffer: wgpu::Buffer,
}

impl Scratch {
    fn new(ctx: &GpuContext, label: &'static str) -> Scratch {
        Scratch { label, buffer: storage_buffer(ctx, label, 16) }
    }

    fn ensure(&mut self, ctx: &GpuContext, bytes: u64) -> Result<(), GpuError> {
        let bytes = bytes.max(16);
        if self.buffer.size() >= bytes {
            return Ok(());
        }
        let max = ctx.max_binding_bytes();
        if storage_size(bytes) > max {
            return Err(GpuError::Limit(format!(
                "{} needs {bytes} bytes, above this GPU's {max}-byte storage binding limit (fewer Gaussians or a smaller image)",
                self.label
            )));
        }
        // storage_size pads by up to 32 bytes, and the whole buffer is bound.
        let grown = (bytes + bytes / 2).min(max - 32).max(bytes);
        self.buffer = storage_buffer(ctx, self.label, grown);
        Ok(())
    }
}

struct Kernels {
    project: Arc<Kernel>,
    gather_counts: Arc<Kernel>,
    emit: Arc<Kernel>,
    clear_ranges: Arc<Kernel>,
    tile_ranges: Arc<Kernel>,
    rasterize: Arc<Kernel>,
    /// The forward blend without extra channels (`RenderSettings::blend_extra` off).
    rasterize_colour: Arc<Kernel>,
    rasterize_backward: Arc<Kernel>,
    /// The variant where feature gradients also reach opacity and the 2-D geometry.
    rasterize_backward_geometry: Arc<Kernel>,
    project_backward: Arc<Kernel>,
}

const COMMON: &str = include_str!("../../shaders/common.wgsl");

fn with_common(src: &str) -> String {
    format!("{COMMON}\n{src}")
}

const TILE_LAYOUT: &str = include_str!("../../shaders/tile_layout.wgsl");
const GAUSSIAN_PARAMS: &str = include_str!("../../shaders/gaussian_params.wgsl");
/// Picking floats out of whole vec4s (also used by the viewer's display pass).
pub const LANES_WGSL: &str = include_str!("../../shaders/lanes.wgsl");

/// The projection kernels share the parameter bindings and their vec4 loads.
fn with_gaussian_params(src: &str) -> String {
    format!("{COMMON}\n{LANES_WGSL}\n{GAUSSIAN_PARAMS}\n{src}")
}

/// The tile rasterizers also share their pixel layout and batch culling.
fn with_tile_layout(src: &str) -> String {
    format!("{COMMON}\n{TILE_LAYOUT}\n{src}")
}

/// The tile rasterizers' template values: the channel counts for `extra_channels` channels, and
/// the subgroup size when the device has only one (0: read at run time; see tile_layout.wgsl).
fn template_values(ctx: &GpuContext, extra_channels: usize) -> [(&'static str, String); 5] {
    [
        ("C", extra_channels.to_string()),
        ("C_ALLOC", extra_channels.max(1).to_string()),
        ("C4", (extra_channels / 4).to_string()),
        ("C4_ALLOC", (extra_channels / 4).max(1).to_string()),
        ("SG_FIXED", ctx.caps.fixed_subgroup_size.to_string()),
    ]
}

/// WGSL statements that fill the fields `fields` of a staged splat (`s`), in record order, from
/// the workgroup array `batch_rec[base ..]` (one vec4 per field). The loops over a batch are
/// subgroup-uniform, so with subgroups of one known size the lanes load the record's vec4s side
/// by side and broadcast them: CPU drivers otherwise gather every lane's copy of each load.
fn staged_load_wgsl(fields: &[String], caps: &crate::gpu::GpuCaps) -> String {
    let last = fields.len() - 1;
    let Some(sg) = crate::gpu::kernel::broadcast_lanes(caps) else {
        return fields.iter().enumerate().map(|(k, f)| format!("    {f} = batch_rec[base + {k}u];\n")).collect();
    };
    let mut out = String::new();
    for (round, group) in fields.chunks(sg).enumerate() {
        let first = round * sg;
        out += &format!("    let v{round} = batch_rec[base + min({first}u + lane, {last}u)];\n");
        for (k, f) in group.iter().enumerate() {
            out += &format!("    {f} = subgroupBroadcast(v{round}, {k}u);\n");
        }
    }
    out
}

/// The forward rasterizer's staged record: position, conic, colour, then the extra channels.
fn forward_staged_fields(extra_channels: usize) -> Vec<String> {
    let mut fields: Vec<String> = ["s.xyd", "s.co", "s.rgb_power_min"].map(String::from).to_vec();
    fields.extend((0..extra_channels / 4).map(|c| format!("s.feat[{c}]")));
    fields
}

impl Kernels {
    fn new(ctx: &GpuContext, extra_channels: usize) -> Kernels {
        use Binding::{Read as R, ReadWrite as W, Uniform as U};
        // The camera block (`RenderUniforms`) is read as storage: see shaders/common.wgsl.
        let cam = R;
        let project_src = preprocess(&with_gaussian_params(include_str!("../../shaders/project.wgsl")), &[], &[]);
        let tiles_src = with_common(include_str!("../../shaders/tiles.wgsl"));
        // Kernel names carry every template value (the cache is keyed by name).
        let sg = ctx.caps.fixed_subgroup_size;
        let c = format!("{extra_channels}_sg{sg}");
        let values = template_values(ctx, extra_channels);
        let mut flags = Vec::new();
        if ctx.caps.float_atomics {
            flags.push("FLOAT_ATOMICS");
        }
        if ctx.caps.subgroups {
            flags.push("SUBGROUPS");
        }
        let raster_flags: Vec<&str> = flags.iter().copied().filter(|f| *f == "SUBGROUPS").collect();
        let raster_template = with_tile_layout(include_str!("../../shaders/rasterize.wgsl"));
        let raster_values = |channels: usize| {
            let mut v = template_values(ctx, channels).to_vec();
            v.push(("STAGED_LOAD", staged_load_wgsl(&forward_staged_fields(channels), &ctx.caps)));
            v
        };
        let raster_src = preprocess(&raster_template, &raster_flags, &raster_values(extra_channels));
        let colour_src = preprocess(&raster_template, &raster_flags, &raster_values(0));
        let raster_bindings = [cam, R, R, R, R, W, W, W, W, W, W];
        let bwd_template = with_tile_layout(include_str!("../../shaders/rasterize_backward.wgsl"));
        let mut bwd_values = values.to_vec();
        bwd_values.push(("STAGED_LOAD", staged_load_wgsl(&["xy_id", "s.co", "s.rgb_power_min"].map(String::from), &ctx.caps)));
        let bwd_src = preprocess(&bwd_template, &flags, &bwd_values);
        let geometry_flags: Vec<&str> = flags.iter().copied().chain(["FEATURE_GEOMETRY"]).collect();
        let bwd_geometry_src = preprocess(&bwd_template, &geometry_flags, &bwd_values);
        let bwd_bindings = [cam, R, R, R, R, R, R, R, R, R, R, W, W];
        let pbwd_src = with_gaussian_params(include_str!("../../shaders/project_backward.wgsl"));
        let tiles_bindings = [U, R, R, R, W, W, W, W];
        Kernels {
            project: Kernel::get(ctx, "project", &project_src, "project", &[cam, R, R, R, R, R, R, W, W, W, W, W]),
            gather_counts: Kernel::get(ctx, "tiles", &tiles_src, "gather_counts", &tiles_bindings),
            emit: Kernel::get(ctx, "tiles", &tiles_src, "emit", &tiles_bindings),
            clear_ranges: Kernel::get(ctx, "tiles", &tiles_src, "clear_ranges", &tiles_bindings),
            tile_ranges: Kernel::get(ctx, "tiles", &tiles_src, "tile_ranges", &tiles_bindings),
            rasterize: Kernel::get(ctx, &format!("rasterize_c{c}_{}", raster_flags.join("_")), &raster_src, "rasterize", &raster_bindings),
            rasterize_colour: Kernel::get(ctx, &format!("rasterize_c0_sg{sg}_{}", raster_flags.join("_")), &colour_src, "rasterize", &raster_bindings),
            rasterize_backward: Kernel::get(ctx, &format!("rasterize_backward_c{c}_{}", flags.join("_")), &bwd_src, "rasterize_backward", &bwd_bindings),
            rasterize_backward_geometry: Kernel::get(
                ctx,
                &format!("rasterize_backward_c{c}_{}", geometry_flags.join("_")),
                &bwd_geometry_src,
                "rasterize_backward",
                &bwd_bindings,
            ),
            project_backward: Kernel::get(
                ctx,
                "project_backward",
                &pbwd_src,
                "project_backward",
                &[cam, R, R, R, R, R, R, R, R, W, W, W, W, W, W, W, W, W],
            ),
        }
    }
}

pub struct Rasterizer {
    ctx: GpuContext,
    extra_channels: usize,
    kernels: Kernels,
    depth_sort: RadixSort,
    tile_sort: RadixSort,
    scan: PrefixSum,
    uniforms: wgpu::Buffer,
    bin_params: wgpu::Buffer,
    splats: Scratch,
    depth_keys: Scratch,
    depth_vals: Scratch,
    /// The last sorted depth order and that frame's view-dependent colours, kept for frames that
    /// reuse them (`RenderSettings::reuse_sorted_frame`), and the (Gaussian count, SH degree)
    /// they are for.
    depth_order: Scratch,
    kept_colours: Scratch,
    depth_order_of: Option<(u64, u32)>,
    /// Frames blended in `depth_order` since it was sorted.
    depth_order_age: u32,
    /// The projection variants that keep and reuse colours (`project.wgsl`'s KEEP_COLOURS,
    /// REUSE_COLOURS), built on first use: training never needs them.
    colour_projections: Option<[Arc<Kernel>; 2]>,
    tiles_touched: Scratch,
    rects: Scratch,
    counts: Scratch,
    offsets: Scratch,
    total: Scratch,
    isect_tiles: Scratch,
    isect_ids: Scratch,
    ranges: Scratch,
    out_rgb: Scratch,
    out_extra: Scratch,
    out_depth: Scratch,
    out_transmittance: Scratch,
    out_count: Scratch,
    out_dominant: Scratch,
    last: FrameStats,
    /// `RenderSettings::feature_geometry` of the last forward (picks the backward variant).
    last_feature_geometry: bool,
    /// Whether the last forward blended the extra channels.
    last_blend_extra: bool,
}

impl Rasterizer {
    /// A rasterizer for models with `extra_channels` channels per Gaussian.
    pub fn new(ctx: &GpuContext, extra_channels: usize) -> Rasterizer {
        assert!(extra_channels.is_multiple_of(4), "extra channels must be a multiple of 4 (got {extra_channels})");
        Rasterizer {
            ctx: ctx.clone(),
            extra_channels,
            kernels: Kernels::new(ctx, extra_channels),
            depth_sort: RadixSort::new(ctx),
            tile_sort: RadixSort::new(ctx),
            scan: PrefixSum::new(ctx),
            // Read as storage, not uniform: see shaders/common.wgsl.
            uniforms: storage_from(ctx, "render uniforms", &[RenderUniforms::default()]),
            bin_params: uniform_from(ctx, "bin params", &BinParams::default()),
            splats: Scratch::new(ctx, "splats"),
            depth_keys: Scratch::new(ctx, "depth keys"),
            depth_vals: Scratch::new(ctx, "depth values"),
            depth_order: Scratch::new(ctx, "kept depth order"),
            kept_colours: Scratch::new(ctx, "kept colours"),
            depth_order_of: None,
            depth_order_age: 0,
            colour_projections: None,
            tiles_touched: Scratch::new(ctx, "tiles touched"),
            rects: Scratch::new(ctx, "tile rects"),
            counts: Scratch::new(ctx, "tile counts"),
            offsets: Scratch::new(ctx, "tile offsets"),
            total: Scratch::new(ctx, "intersection total"),
            isect_tiles: Scratch::new(ctx, "intersection tiles"),
            isect_ids: Scratch::new(ctx, "intersection ids"),
            ranges: Scratch::new(ctx, "tile ranges"),
            out_rgb: Scratch::new(ctx, "rgb image"),
            out_extra: Scratch::new(ctx, "extra image"),
            out_depth: Scratch::new(ctx, "depth image"),
            out_transmittance: Scratch::new(ctx, "transmittance image"),
            out_count: Scratch::new(ctx, "count image"),
            out_dominant: Scratch::new(ctx, "dominant Gaussian image"),
            last: FrameStats::default(),
            last_feature_geometry: false,
            last_blend_extra: false,
        }
    }

    pub fn extra_channels(&self) -> usize {
        self.extra_channels
    }

    /// Drops the kept sorted frame (`RenderSettings::reuse_sorted_frame`): call when the model's
    /// values change under the same Gaussian count, so no frame blends stale colours.
    pub fn forget_sorted_frame(&mut self) {
        self.depth_order_of = None;
    }

    /// The projection that keeps (`false`) or reuses (`true`) the view-dependent colours.
    fn colour_projection(&mut self, reuse: bool) -> Arc<Kernel> {
        let ctx = &self.ctx;
        let kernels = self.colour_projections.get_or_insert_with(|| {
            use Binding::{Read as R, ReadWrite as W};
            let src = with_gaussian_params(include_str!("../../shaders/project.wgsl"));
            let outputs = [R, R, R, R, R, R, R, W, W, W, W, W];
            let variant = |flag: &str, colours: Binding| {
                let bindings: Vec<Binding> = outputs.iter().copied().chain([colours]).collect();
                Kernel::get(ctx, &format!("project_{flag}"), &preprocess(&src, &[flag], &[]), "project", &bindings)
            };
            [variant("KEEP_COLOURS", W), variant("REUSE_COLOURS", R)]
        });
        kernels[reuse as usize].clone()
    }

    pub fn last_frame(&self) -> FrameStats {
        self.last
    }

    pub fn outputs(&self) -> FrameBuffers {
        FrameBuffers {
            rgb: self.out_rgb.buffer.clone(),
            extra: self.out_extra.buffer.clone(),
            depth: self.out_depth.buffer.clone(),
            transmittance: self.out_transmittance.buffer.clone(),
            count: self.out_count.buffer.clone(),
            dominant: self.out_dominant.buffer.clone(),
        }
    }

    /// Renders `model` from `cam`. Submits its work; one small readback (the intersection count)
    /// sits between binning and blending.
    pub fn forward(&mut self, model: &GpuGaussians, cam: &Camera, settings: &RenderSettings) -> Result<FrameStats, GpuError> {
        assert_eq!(model.extra_channels, self.extra_channels, "rasterizer built for another channel count");
        let ctx = self.ctx.clone();
        let n = model.count as u64;
        let pixels = cam.width as u64 * cam.height as u64;
        let tiles_x = cam.width.div_ceil(TILE);
        let tiles_y = cam.height.div_ceil(TILE);
        let tiles = (tiles_x * tiles_y) as u64;
        let c = self.extra_channels as u64;
        // Room for one Gaussian at least: a binding must hold one whole element even when an
        // empty model (an export of nothing) renders to the background.
        let n_alloc = n.max(1);
        self.splats.ensure(&ctx, n_alloc * 48)?;
        self.rects.ensure(&ctx, n_alloc * 16)?;
        for s in [&mut self.depth_keys, &mut self.depth_vals, &mut self.tiles_touched, &mut self.counts, &mut self.offsets] {
            s.ensure(&ctx, n_alloc * 4)?;
        }
        self.total.ensure(&ctx, 16)?;
        self.ranges.ensure(&ctx, tiles * 8)?;
        self.out_rgb.ensure(&ctx, pixels * 12)?;
        self.out_extra.ensure(&ctx, pixels * c * 4)?;
        for s in [&mut self.out_depth, &mut self.out_transmittance, &mut self.out_count, &mut self.out_dominant] {
            s.ensure(&ctx, pixels * 4)?;
        }

        ctx.queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&render_uniforms(cam, settings, model.count)));
        let mut bin = BinParams { num_gaussians: n as u32, num_intersections: 0, tiles_x, tiles_y };
        ctx.queue.write_buffer(&self.bin_params, 0, bytemuck::bytes_of(&bin));

        let kept_for = (n, settings.sh_degree.min(3));
        let reuse = self.depth_order_of == Some(kept_for) && self.depth_order_age < settings.reuse_sorted_frame;
        // A frame that sorts while reuse is allowed keeps its order and colours for the next.
        let keep = !reuse && settings.reuse_sorted_frame > 0 && n > 0;
        if keep {
            self.kept_colours.ensure(&ctx, n * 16)?;
        }
        let project = if reuse || keep { self.colour_projection(reuse) } else { self.kernels.project.clone() };
        let mut project_buffers: Vec<wgpu::Buffer> = [
            std::slice::from_ref(&self.uniforms),
            model.projection_inputs(),
            &[
                self.splats.buffer.clone(),
                self.depth_keys.buffer.clone(),
                self.depth_vals.buffer.clone(),
                self.tiles_touched.buffer.clone(),
                self.rects.buffer.clone(),
            ],
        ]
        .concat();
        if reuse || keep {
            project_buffers.push(self.kept_colours.buffer.clone());
        }

        let mut timer = StageTimer::from_env();
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        timer.mark(&ctx, &mut encoder, "start");
        project.dispatch_1d(&ctx, &mut encoder, &project_buffers.iter().collect::<Vec<_>>(), n as u32);
        timer.mark(&ctx, &mut encoder, "project");
        let order = if reuse {
            self.depth_order_age += 1;
            self.depth_order.buffer.clone()
        } else {
            self.depth_sort.sort(&ctx, &mut encoder, &self.depth_keys.buffer, &self.depth_vals.buffer, n as u32, DEPTH_KEY_BITS)?;
            if keep {
                self.depth_order.ensure(&ctx, n * 4)?;
                encoder.copy_buffer_to_buffer(&self.depth_vals.buffer, 0, &self.depth_order.buffer, 0, n * 4);
                self.depth_order_of = Some(kept_for);
                self.depth_order_age = 0;
            } else {
                self.depth_order_of = None;
            }
            self.depth_vals.buffer.clone()
        };
        timer.mark(&ctx, &mut encoder, "depth sort");
        let tiles_bind = |counts: &wgpu::Buffer, s: &Self| {
            [
                s.bin_params.clone(),
                s.rects.buffer.clone(),
                order.clone(),
                s.tiles_touched.buffer.clone(),
                counts.clone(),
                s.isect_tiles.buffer.clone(),
                s.isect_ids.buffer.clone(),
                s.ranges.buffer.clone(),
            ]
        };
        let b = tiles_bind(&self.counts.buffer, self);
        self.kernels.gather_counts.dispatch_1d(&ctx, &mut encoder, &b.iter().collect::<Vec<_>>(), n as u32);
        self.scan.scan(&ctx, &mut encoder, &self.counts.buffer, &self.offsets.buffer, n as u32, &self.total.buffer)?;
        timer.mark(&ctx, &mut encoder, "count+scan");
        let total = read_buffers(&ctx, encoder, &[(&self.total.buffer, 4)])?;
        timer.mark(&ctx, &mut ctx.device.create_command_encoder(&Default::default()), "readback");
        let m = u32::from_le_bytes([total[0][0], total[0][1], total[0][2], total[0][3]]);

        self.isect_tiles.ensure(&ctx, m as u64 * 4)?;
        self.isect_ids.ensure(&ctx, m as u64 * 4)?;
        bin.num_intersections = m;
        ctx.queue.write_buffer(&self.bin_params, 0, bytemuck::bytes_of(&bin));
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let b = tiles_bind(&self.offsets.buffer, self);
        let b: Vec<&wgpu::Buffer> = b.iter().collect();
        self.kernels.emit.dispatch_1d(&ctx, &mut encoder, &b, n as u32);
        timer.mark(&ctx, &mut encoder, "emit");
        let tile_bits = (32 - (tiles as u32).saturating_sub(1).leading_zeros()).max(1);
        self.tile_sort.sort(&ctx, &mut encoder, &self.isect_tiles.buffer, &self.isect_ids.buffer, m, tile_bits)?;
        timer.mark(&ctx, &mut encoder, "tile sort");
        self.kernels.clear_ranges.dispatch_1d(&ctx, &mut encoder, &b, 2 * tiles as u32);
        self.kernels.tile_ranges.dispatch_1d(&ctx, &mut encoder, &b, m);
        let blend_extra = settings.blend_extra && c > 0;
        self.blend(&mut encoder, model, blend_extra, [tiles_x, tiles_y, 1]);
        timer.mark(&ctx, &mut encoder, "ranges+rasterize");
        timer.report();
        ctx.queue.submit([encoder.finish()]);
        self.last = FrameStats { width: cam.width, height: cam.height, num_gaussians: n as u32, num_intersections: m };
        self.last_feature_geometry = settings.feature_geometry;
        self.last_blend_extra = blend_extra;
        Ok(self.last)
    }

    fn blend(&self, encoder: &mut wgpu::CommandEncoder, model: &GpuGaussians, extra: bool, groups: [u32; 3]) {
        let kernel = if extra { &self.kernels.rasterize } else { &self.kernels.rasterize_colour };
        kernel.dispatch(
            &self.ctx,
            encoder,
            &[
                &self.uniforms,
                &self.splats.buffer,
                &self.isect_ids.buffer,
                &self.ranges.buffer,
                model.buffer(ParamGroup::Extra),
                &self.out_rgb.buffer,
                &self.out_extra.buffer,
                &self.out_depth.buffer,
                &self.out_transmittance.buffer,
                &self.out_count.buffer,
                &self.out_dominant.buffer,
            ],
            groups,
        );
    }

    /// Whether the extra image of the last forward is current everywhere.
    pub fn extra_blended(&self) -> bool {
        self.last_blend_extra || self.extra_channels == 0
    }

    /// After a forward without extra channels: blends the tile holding pixel (x, y) again with
    /// them (the same model and camera, the last frame's sorted lists), so that pixel's extra
    /// channels can be read. Submits one workgroup's work.
    pub fn blend_extra_at(&mut self, model: &GpuGaussians, x: u32, y: u32) {
        let FrameStats { width, height, .. } = self.last;
        if self.extra_blended() || x >= width || y >= height {
            return;
        }
        assert_eq!(model.extra_channels, self.extra_channels, "rasterizer built for another channel count");
        // The uniforms still hold the last frame's camera: only the first-tile field changes.
        let origin = (x / TILE) | ((y / TILE) << 16);
        let counts_offset = std::mem::offset_of!(RenderUniforms, counts) as u64;
        let write_origin = |origin: u32| self.ctx.queue.write_buffer(&self.uniforms, counts_offset + 12, bytemuck::bytes_of(&origin));
        write_origin(origin);
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        self.blend(&mut encoder, model, true, [1, 1, 1]);
        self.ctx.queue.submit([encoder.finish()]);
        write_origin(0);
    }

    /// Records the backward pass of the last `forward` into `encoder`: `v_rgb` (3 · pixels) and
    /// `v_extra` (C · pixels) are the loss gradients of the outputs. Parameter gradients are
    /// overwritten; densification statistics accumulate.
    pub fn backward(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        model: &GpuGaussians,
        grads: &GpuGradients,
        v_rgb: &wgpu::Buffer,
        v_extra: &wgpu::Buffer,
    ) {
        assert!(self.extra_blended(), "backward after a forward that did not blend the extra channels");
        let ctx = &self.ctx;
        let p = |g: ParamGroup| model.buffer(g);
        let tiles = [self.last.width.div_ceil(TILE), self.last.height.div_ceil(TILE), 1];
        let mut timer = StageTimer::from_env();
        timer.mark(ctx, encoder, "start");
        encoder.clear_buffer(&grads.grad2d, 0, None);
        // The blending backward adds into the extra channels' gradient; project_backward writes
        // only visible Gaussians' gradients and only the SH bands in use. A memset per buffer is
        // cheaper than per-lane zero stores.
        for g in &grads.params {
            encoder.clear_buffer(g, 0, None);
        }
        let kernel = if self.last_feature_geometry { &self.kernels.rasterize_backward_geometry } else { &self.kernels.rasterize_backward };
        kernel.dispatch(
            ctx,
            encoder,
            &[
                &self.uniforms,
                &self.splats.buffer,
                &self.isect_ids.buffer,
                &self.ranges.buffer,
                p(ParamGroup::Extra),
                &self.out_rgb.buffer,
                &self.out_extra.buffer,
                &self.out_transmittance.buffer,
                &self.out_count.buffer,
                v_rgb,
                v_extra,
                &grads.grad2d,
                grads.param(ParamGroup::Extra),
            ],
            tiles,
        );
        timer.mark(ctx, encoder, "rasterize backward");
        self.kernels.project_backward.dispatch(
            ctx,
            encoder,
            &[
                std::slice::from_ref(&self.uniforms),
                model.projection_inputs(),
                &[self.splats.buffer.clone(), grads.grad2d.clone()],
                // Gradients in the same group order as the inputs.
                &grads.params[..6],
                &[grads.grad_accum.clone(), grads.grad_count.clone(), grads.max_radius.clone()],
            ]
            .concat()
            .iter()
            .collect::<Vec<_>>(),
            groups_1d(model.count as u32),
        );
        timer.mark(ctx, encoder, "project backward");
        timer.report();
    }

    /// Reads the last frame's images back: (rgb, extra, depth, alpha).
    pub fn read_frame(&self) -> Result<FrameImages, GpuError> {
        let pixels = self.last.width as u64 * self.last.height as u64;
        // A frame without extra channels reads none (the extra image is stale).
        let c = if self.last_blend_extra { self.extra_channels as u64 } else { 0 };
        let encoder = self.ctx.device.create_command_encoder(&Default::default());
        let bytes = read_buffers(
            &self.ctx,
            encoder,
            &[
                (&self.out_rgb.buffer, pixels * 12),
                (&self.out_extra.buffer, pixels * c * 4),
                (&self.out_depth.buffer, pixels * 4),
                (&self.out_transmittance.buffer, pixels * 4),
                (&self.out_count.buffer, pixels * 4),
                (&self.out_dominant.buffer, pixels * 4),
            ],
        )?;
        let f = |b: &Vec<u8>| bytemuck::pod_collect_to_vec::<u8, f32>(b);
        Ok(FrameImages {
            width: self.last.width,
            height: self.last.height,
            rgb: f(&bytes[0]),
            extra: f(&bytes[1]),
            depth: f(&bytes[2]),
            alpha: f(&bytes[3]).iter().map(|t| 1.0 - t).collect(),
            count: bytemuck::pod_collect_to_vec::<u8, u32>(&bytes[4]),
            dominant: bytemuck::pod_collect_to_vec::<u8, u32>(&bytes[5]),
        })
    }
}

/// A frame read back to the CPU.
#[derive(Clone, Debug)]
pub struct FrameImages {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<f32>,
    pub extra: Vec<f32>,
    pub depth: Vec<f32>,
    pub alpha: Vec<f32>,
    pub count: Vec<u32>,
    /// Per pixel, the Gaussian with the largest blending weight (`u32::MAX` where none).
    pub dominant: Vec<u32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_struct_sizes_match_wgsl() {
        assert_eq!(std::mem::size_of::<RenderUniforms>(), 128);
        assert_eq!(std::mem::size_of::<Splat2D>(), 48);
        assert_eq!(std::mem::size_of::<BinParams>(), 16);
    }
}
