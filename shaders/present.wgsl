// The viewer's display pass: turns the rasterizer's f32 outputs into the rgba8 texture that egui
// draws, on the GPU (no readback). `depth_range` first finds the frame's expected-depth range
// (bits of positive floats order like u32, so u32 atomics suffice), `present` then writes
// RGB, depth (near = bright, normalised per frame like `unilift render --mode depth`) or alpha.

struct Present {
    width: u32,
    height: u32,
    // 0 rgb, 1 depth, 2 alpha
    mode: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Present;
@group(0) @binding(1) var<storage, read> rgb: array<f32>;
@group(0) @binding(2) var<storage, read> depth: array<f32>;
@group(0) @binding(3) var<storage, read> transmittance: array<f32>;
// [min, max] of the expected depth as float bits; cleared to [0xffffffff, 0] before each frame.
@group(0) @binding(4) var<storage, read_write> depth_bits: array<atomic<u32>, 2>;
@group(0) @binding(5) var out_image: texture_storage_2d<rgba8unorm, write>;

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
        default: {
            c = vec3<f32>(rgb[3u * i], rgb[3u * i + 1u], rgb[3u * i + 2u]);
        }
    }
    textureStore(out_image, vec2<i32>(gid.xy), vec4<f32>(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0));
}
