// The viewer's display pass: turns the rasterizer's f32 outputs into the rgba8 texture that egui
// draws, on the GPU (no readback). `depth_range` first finds the frame's expected-depth range
// (bits of positive floats order like u32, so u32 atomics suffice), `present` then writes
// RGB, depth (near = bright, normalised per frame like `unilift render --mode depth`), alpha,
// or a feature view of one mask level: codebook ids (argmax_k F·c_k, coloured with the palette
// of `unilift render --colorize`), PCA of the features, or the uncertainty map W. With
// `highlight` set, pixels whose dominant Gaussian (the rasterizer's `out_dominant`) is in the
// `selected` bitset are tinted: a new selection shows without rendering the model again.
// In ids mode `code_ids` runs first and writes each pixel's code into pixel_ids.
// The float buffers are read as whole vec4s (lanes.wgsl and vec16.wgsl are prepended): a pixel's colour is two
// loads, its 16 features four, and a code four, instead of one load per float and lane.
// Layout: 16x16 threads, one per pixel (`code_ids`: 64 threads as 16x4, four pixels each, so that
// each code loaded serves four pixels; its code loop, template value CODE_LOOP from
// `gpu::kernel::uniform_loop_wgsl`, loads a run of codes one per lane and broadcasts them where
// the subgroup size is known).

struct Present {
    width: u32,
    height: u32,
    // 0 rgb, 1 depth, 2 alpha, 3 ids, 4 pca, 5 uncertainty
    mode: u32,
    // extra channels per pixel, first channel of the level, codes in its codebook
    channels: u32,
    offset: u32,
    codes: u32,
    // 1 = tint the selected Gaussians' pixels
    highlight: u32,
    // Gaussians the bitset covers
    gaussians: u32,
}

@group(0) @binding(0) var<uniform> params: Present;
@group(0) @binding(1) var<storage, read> rgb: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> depth: array<f32>;
@group(0) @binding(3) var<storage, read> transmittance: array<f32>;
// [min, max] of the expected depth as float bits; cleared to [0xffffffff, 0] before each frame.
@group(0) @binding(4) var<storage, read_write> depth_bits: array<atomic<u32>, 2>;
@group(0) @binding(5) var out_image: texture_storage_2d<rgba8unorm, write>;
@group(0) @binding(6) var<storage, read> extra: array<vec4<f32>>;
// codes × 16 values, then one flag per code (1 = left out of the argmax).
@group(0) @binding(7) var<storage, read> codebook: array<vec4<f32>>;
// The uncertainty map W of this frame (one float per pixel).
@group(0) @binding(8) var<storage, read> aux: array<f32>;
// mean[16], axes[3][16], lo[3] (+pad), hi[3] (+pad)
@group(0) @binding(9) var<storage, read> pca: array<vec4<f32>>;
// Per pixel, the Gaussian with the largest blending weight (0xffffffff: none).
@group(0) @binding(10) var<storage, read> dominant: array<u32>;
// One bit per Gaussian: selected.
@group(0) @binding(11) var<storage, read> selected: array<u32>;
// Per pixel, argmax_k F·c_k over the codes not left out (ids mode; written by `code_ids`).
@group(0) @binding(12) var<storage, read_write> pixel_ids: array<u32>;

// `editor::HIGHLIGHT`, mixed in as the editor's tint was.
const HIGHLIGHT: vec3<f32> = vec3<f32>(1.0, 0.45, 0.05);

fn is_selected(i: u32) -> bool {
    let g = dominant[i];
    return g < params.gaussians && (selected[g / 32u] & (1u << (g % 32u))) != 0u;
}

// `cli::render::palette`, bit for bit.
fn palette(id: u32) -> vec3<f32> {
    let m = id * 2654435761u;
    let h = ((m << 13u) | (m >> 19u)) ^ 0x9e3779b9u;
    return vec3<f32>(f32((h & 0xffu) | 0x20u), f32(((h >> 8u) & 0xffu) | 0x20u), f32(((h >> 16u) & 0xffu) | 0x20u)) / 255.0;
}

// The 16 channels of the shown level at pixel i (channels and offset are multiples of 4), or
// 16 floats of the codebook or the PCA basis, as V16 (vec16.wgsl, prepended).
fn pixel_features(i: u32) -> V16 {
    let v = (i * params.channels + params.offset) / 4u;
    return V16(extra[v], extra[v + 1u], extra[v + 2u], extra[v + 3u]);
}

fn code(k: u32) -> V16 {
    let v = 4u * k;
    return V16(codebook[v], codebook[v + 1u], codebook[v + 2u], codebook[v + 3u]);
}

fn pca_row(v: u32) -> V16 {
    return V16(pca[v], pca[v + 1u], pca[v + 2u], pca[v + 3u]);
}

// Code k (excluded codes are not `eligible`) against the four pixels' best so far; strictly
// greater, so ties go to the lowest code, as the CPU argmax of a click.
fn consider_code(best: ptr<function, vec4<u32>>, best_score: ptr<function, vec4<f32>>, f0: V16, f1: V16, f2: V16, f3: V16, c: V16, k: u32, eligible: bool) {
    let s = vec4<f32>(dot16(f0, c), dot16(f1, c), dot16(f2, c), dot16(f3, c));
    let better = (s > *best_score) & vec4<bool>(eligible);
    *best_score = select(*best_score, s, better);
    *best = select(*best, vec4<u32>(k), better);
}

// One-dimensional (64 threads as 16x4), as the subgroup lane index requires.
@compute @workgroup_size(64)
fn code_ids(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
//#if SUBGROUPS
    @builtin(subgroup_invocation_id) lane: u32,
//#endif
) {
    let x = wg.x * 16u + li % 16u;
    let y = wg.y * 16u + li / 16u;
    let w = params.width;
    let h = params.height;
    // Rows y, y + 4, y + 8, y + 12 of the block, clamped into the image (those not in it are
    // not stored).
    let xc = min(x, w - 1u);
    let f0 = pixel_features(min(y, h - 1u) * w + xc);
    let f1 = pixel_features(min(y + 4u, h - 1u) * w + xc);
    let f2 = pixel_features(min(y + 8u, h - 1u) * w + xc);
    let f3 = pixel_features(min(y + 12u, h - 1u) * w + xc);
    var best = vec4<u32>(0u);
    var best_score = vec4<f32>(-3.4e38);
{{CODE_LOOP}}
    for (var r = 0u; r < 4u; r++) {
        if x < w && y + 4u * r < h {
            pixel_ids[(y + 4u * r) * w + x] = best[r];
        }
    }
}

// Σ z·α·T / Σ α·T where something was hit, else -1.
fn expected_depth(i: u32) -> f32 {
    let alpha = 1.0 - transmittance[i];
    if alpha > 1e-3 {
        return depth[i] / alpha;
    }
    return -1.0;
}

@compute @workgroup_size(16, 16)
fn depth_range(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= params.width || gid.y >= params.height {
        return;
    }
    let d = expected_depth(gid.y * params.width + gid.x);
    if d > 0.0 {
        atomicMin(&depth_bits[0], bitcast<u32>(d));
        atomicMax(&depth_bits[1], bitcast<u32>(d));
    }
}

@compute @workgroup_size(16, 16)
fn present(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= params.width || gid.y >= params.height {
        return;
    }
    let i = gid.y * params.width + gid.x;
    var c = vec3<f32>(0.0);
    switch params.mode {
        case 1u: {
            let d = expected_depth(i);
            let lo = bitcast<f32>(atomicLoad(&depth_bits[0]));
            let hi = bitcast<f32>(atomicLoad(&depth_bits[1]));
            if d > 0.0 {
                c = vec3<f32>(1.0 - (d - lo) / max(hi - lo, 1e-6));
            }
        }
        case 2u: {
            c = vec3<f32>(1.0 - transmittance[i]);
        }
        case 3u: {
            // Pixels a click would find empty (`editor::MIN_PICK_ALPHA`) show no object: black.
            if 1.0 - transmittance[i] >= 0.3 {
                c = palette(pixel_ids[i]);
            }
        }
        case 4u: {
            // pca: mean (vec4s 0-3), three axes (4-7, 8-11, 12-15), lo (16), hi (17).
            let f = sub16(pixel_features(i), pca_row(0u));
            let v = vec3<f32>(dot16(f, pca_row(4u)), dot16(f, pca_row(8u)), dot16(f, pca_row(12u)));
            let lo = pca[16].xyz;
            let hi = pca[17].xyz;
            c = (v - lo) / max(hi - lo, vec3<f32>(1e-6));
        }
        case 5u: {
            c = vec3<f32>(aux[i]);
        }
        default: {
            let v = (3u * i) >> 2u;
            c = triple(rgb[v], rgb[v + 1u], i);
        }
    }
    if params.highlight == 1u && is_selected(i) {
        c = 0.35 * clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)) + 0.65 * HIGHLIGHT;
    }
    textureStore(out_image, vec2<i32>(gid.xy), vec4<f32>(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0));
}
