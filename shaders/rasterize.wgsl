// Forward tile rasterizer: front-to-back alpha blending of colour, C extra channels and depth.
// Reads:  uniforms, splats[N], isect_ids[M] (tile-sorted, depth-ordered within a tile),
//         ranges[2 * tiles], extra[N * C].
// Writes: out_rgb[3 * pixels] (with background), out_extra[C * pixels] (no background),
//         out_depth[pixels] (sum of z·α·T), out_transmittance[pixels], out_count[pixels]
//         (position in the tile's list just past the last contributor, for the backward pass).
// Layout: one 256-thread workgroup per 16x16 tile, one thread per pixel; Gaussians are staged through
//         workgroup memory in batches of 256.

const C: u32 = {{C}}u;
const C_ALLOC: u32 = {{C_ALLOC}}u;
// Extra channels are handled as vec4 (C is a multiple of 4) so the loops stay short and unroll.
const C4: u32 = {{C4}}u;
const C4_ALLOC: u32 = {{C4_ALLOC}}u;
const BATCH: u32 = 256u;

@group(0) @binding(0) var<uniform> u: RenderUniforms;
@group(0) @binding(1) var<storage, read> splats: array<Splat2D>;
@group(0) @binding(2) var<storage, read> isect_ids: array<u32>;
@group(0) @binding(3) var<storage, read> ranges: array<u32>;
@group(0) @binding(4) var<storage, read> extra: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> out_rgb: array<f32>;
@group(0) @binding(6) var<storage, read_write> out_extra: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> out_depth: array<f32>;
@group(0) @binding(8) var<storage, read_write> out_transmittance: array<f32>;
@group(0) @binding(9) var<storage, read_write> out_count: array<u32>;

var<workgroup> batch_xy_depth: array<vec4<f32>, BATCH>;
var<workgroup> batch_conic_opacity: array<vec4<f32>, BATCH>;
var<workgroup> batch_rgb: array<vec4<f32>, BATCH>;
var<workgroup> batch_ids: array<u32, BATCH>;
var<workgroup> any_alive: u32;

@compute @workgroup_size(256, 1, 1)
fn rasterize(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let tile = wg.y * u.image.z + wg.x;
    // 1-D workgroup (subgroup builtins need one): row-major 16x16 pixels of the tile.
    let px = wg.x * TILE + li % TILE;
    let py = wg.y * TILE + li / TILE;
    let inside = px < u.image.x && py < u.image.y;
    let centre = vec2<f32>(f32(px) + 0.5, f32(py) + 0.5);
    let start = ranges[2u * tile];
    let end = ranges[2u * tile + 1u];
    let batches = (end - start + BATCH - 1u) / BATCH;

    var T = 1.0;
    var done = !inside;
    var rgb = vec3<f32>(0.0);
    var depth = 0.0;
    var feat: array<vec4<f32>, C4_ALLOC>;
    var last = 0u;

    for (var b = 0u; b < batches; b++) {
        workgroupBarrier();
        if li == 0u {
            any_alive = 0u;
        }
        workgroupBarrier();
        if !done {
            any_alive = 1u;
        }
        if workgroupUniformLoad(&any_alive) == 0u {
            break;
        }
        let idx = start + b * BATCH + li;
        if idx < end {
            let g = isect_ids[idx];
            let s = splats[g];
            batch_xy_depth[li] = s.xy_depth_radius;
            batch_conic_opacity[li] = s.conic_opacity;
            batch_rgb[li] = s.rgb_power_min;
            batch_ids[li] = g;
        }
        workgroupBarrier();
        let count = min(BATCH, end - start - b * BATCH);
        for (var j = 0u; j < count; j++) {
            if done {
                break;
            }
            let xyd = batch_xy_depth[j];
            let co = batch_conic_opacity[j];
            let d = xyd.xy - centre;
            let power = -0.5 * (co.x * d.x * d.x + co.z * d.y * d.y) - co.y * d.x * d.y;
            // power < ln(1/(255·o)) means α < 1/255: skip before paying for exp().
            if power > 0.0 || power < batch_rgb[j].w {
                continue;
            }
            let alpha = min(ALPHA_MAX, co.w * exp(power));
            if alpha < ALPHA_MIN {
                continue;
            }
            let next_T = T * (1.0 - alpha);
            if next_T < T_MIN {
                done = true;
                break;
            }
            let w = alpha * T;
            rgb += w * batch_rgb[j].xyz;
            depth += w * xyd.z;
            let base = batch_ids[j] * C4;
            for (var c = 0u; c < C4; c++) {
                feat[c] += w * extra[base + c];
            }
            T = next_T;
            last = b * BATCH + j + 1u;
        }
    }

    if inside {
        let pix = py * u.image.x + px;
        let bg = u.background.xyz;
        out_rgb[3u * pix] = rgb.x + T * bg.x;
        out_rgb[3u * pix + 1u] = rgb.y + T * bg.y;
        out_rgb[3u * pix + 2u] = rgb.z + T * bg.z;
        out_depth[pix] = depth;
        out_transmittance[pix] = T;
        out_count[pix] = last;
        for (var c = 0u; c < C4; c++) {
            out_extra[pix * C4 + c] = feat[c];
        }
    }
}
