// Backward tile rasterizer: per-pixel gradients of the blended outputs, reduced per Gaussian.
// Reads:  uniforms, splats[N], isect_ids, ranges, extra[N * C], forward outputs (out_rgb with
//         background, out_extra, out_transmittance, out_count) and the loss gradients
//         v_rgb[3 * pixels], v_extra[C * pixels].
// Writes (atomic adds): grad2d[9 N] = d/d(mean x, mean y, conic a, b, c, opacity, r, g, b) and
//         grad_extra[C N].
// Layout: one 256-thread workgroup per 16x16 tile, one thread per pixel, walking the tile's list front to
//         back in batches of 256 staged in workgroup memory. With subgroups, each Gaussian's
//         gradients are summed across a subgroup before one lane adds them to global memory.
// Feature gradients reach opacity and the 2-D geometry only when counts.z == 1.

const C: u32 = {{C}}u;
const C_ALLOC: u32 = {{C_ALLOC}}u;
const BATCH: u32 = 256u;
const G2D: u32 = 9u;

@group(0) @binding(0) var<uniform> u: RenderUniforms;
@group(0) @binding(1) var<storage, read> splats: array<Splat2D>;
@group(0) @binding(2) var<storage, read> isect_ids: array<u32>;
@group(0) @binding(3) var<storage, read> ranges: array<u32>;
@group(0) @binding(4) var<storage, read> extra: array<f32>;
@group(0) @binding(5) var<storage, read> out_rgb: array<f32>;
@group(0) @binding(6) var<storage, read> out_extra: array<f32>;
@group(0) @binding(7) var<storage, read> out_transmittance: array<f32>;
@group(0) @binding(8) var<storage, read> out_count: array<u32>;
@group(0) @binding(9) var<storage, read> v_rgb: array<f32>;
@group(0) @binding(10) var<storage, read> v_extra: array<f32>;
//#if FLOAT_ATOMICS
@group(0) @binding(11) var<storage, read_write> grad2d: array<atomic<f32>>;
@group(0) @binding(12) var<storage, read_write> grad_extra: array<atomic<f32>>;

fn add_grad2d(i: u32, v: f32) { atomicAdd(&grad2d[i], v); }
fn add_grad_extra(i: u32, v: f32) { atomicAdd(&grad_extra[i], v); }
//#else
@group(0) @binding(11) var<storage, read_write> grad2d: array<atomic<u32>>;
@group(0) @binding(12) var<storage, read_write> grad_extra: array<atomic<u32>>;

fn add_grad2d(i: u32, v: f32) {
    var old = atomicLoad(&grad2d[i]);
    loop {
        let r = atomicCompareExchangeWeak(&grad2d[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged { break; }
        old = r.old_value;
    }
}
fn add_grad_extra(i: u32, v: f32) {
    var old = atomicLoad(&grad_extra[i]);
    loop {
        let r = atomicCompareExchangeWeak(&grad_extra[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged { break; }
        old = r.old_value;
    }
}
//#endif

var<workgroup> batch_xy: array<vec2<f32>, BATCH>;
var<workgroup> batch_conic_opacity: array<vec4<f32>, BATCH>;
var<workgroup> batch_rgb: array<vec4<f32>, BATCH>;
var<workgroup> batch_ids: array<u32, BATCH>;
var<workgroup> max_count_atomic: atomic<u32>;
var<workgroup> max_count: u32;

@compute @workgroup_size(256, 1, 1)
fn rasterize_backward(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
//#if SUBGROUPS
    @builtin(subgroup_invocation_id) lane: u32,
//#endif
) {
    let tile = wg.y * u.image.z + wg.x;
    // 1-D workgroup (subgroup builtins need one): row-major 16x16 pixels of the tile.
    let px = wg.x * TILE + li % TILE;
    let py = wg.y * TILE + li / TILE;
    let inside = px < u.image.x && py < u.image.y;
    let pix = py * u.image.x + px;
    let centre = vec2<f32>(f32(px) + 0.5, f32(py) + 0.5);
    let start = ranges[2u * tile];
    let end = ranges[2u * tile + 1u];
    let with_feature_geometry = u.counts.z == 1u;

    var last = 0u;
    var final_rgb = vec3<f32>(0.0);
    var dl_drgb = vec3<f32>(0.0);
    var final_feat: array<f32, C_ALLOC>;
    var dl_dfeat: array<f32, C_ALLOC>;
    var front_feat: array<f32, C_ALLOC>;
    if inside {
        last = out_count[pix];
        final_rgb = vec3<f32>(out_rgb[3u * pix], out_rgb[3u * pix + 1u], out_rgb[3u * pix + 2u]);
        dl_drgb = vec3<f32>(v_rgb[3u * pix], v_rgb[3u * pix + 1u], v_rgb[3u * pix + 2u]);
        for (var c = 0u; c < C; c++) {
            final_feat[c] = out_extra[pix * C + c];
            dl_dfeat[c] = v_extra[pix * C + c];
        }
    }
    if li == 0u {
        atomicStore(&max_count_atomic, 0u);
    }
    workgroupBarrier();
    atomicMax(&max_count_atomic, last);
    workgroupBarrier();
    if li == 0u {
        max_count = atomicLoad(&max_count_atomic);
    }
    let tile_count = workgroupUniformLoad(&max_count);
    let batches = (tile_count + BATCH - 1u) / BATCH;

    var T = 1.0;
    var front_rgb = vec3<f32>(0.0);

    for (var b = 0u; b < batches; b++) {
        workgroupBarrier();
        let idx = start + b * BATCH + li;
        if idx < end {
            let g = isect_ids[idx];
            let s = splats[g];
            batch_xy[li] = s.xy_depth_radius.xy;
            batch_conic_opacity[li] = s.conic_opacity;
            batch_rgb[li] = s.rgb;
            batch_ids[li] = g;
        }
        workgroupBarrier();
        let count = min(BATCH, tile_count - b * BATCH);
        for (var j = 0u; j < count; j++) {
            let co = batch_conic_opacity[j];
            let d = batch_xy[j] - centre;
            let power = -0.5 * (co.x * d.x * d.x + co.z * d.y * d.y) - co.y * d.x * d.y;
            let G = exp(power);
            let raw_alpha = co.w * G;
            let alpha = min(ALPHA_MAX, raw_alpha);
            let contributes = b * BATCH + j < last && power <= 0.0 && alpha >= ALPHA_MIN;

            var g_xy = vec2<f32>(0.0);
            var g_conic = vec3<f32>(0.0);
            var g_opacity = 0.0;
            var g_rgb = vec3<f32>(0.0);
            var w = 0.0;
            let gid = batch_ids[j];
            if contributes {
                w = alpha * T;
                let c_j = batch_rgb[j].xyz;
                g_rgb = w * dl_drgb;
                let behind = final_rgb - front_rgb - w * c_j;
                var dl_dalpha = dot(dl_drgb, c_j * T - behind / (1.0 - alpha));
                if with_feature_geometry {
                    for (var c = 0u; c < C; c++) {
                        let f = extra[gid * C + c];
                        let behind_f = final_feat[c] - front_feat[c] - w * f;
                        dl_dalpha += dl_dfeat[c] * (f * T - behind_f / (1.0 - alpha));
                    }
                }
                if raw_alpha > ALPHA_MAX {
                    dl_dalpha = 0.0;
                }
                g_opacity = G * dl_dalpha;
                let dl_dpower = raw_alpha * dl_dalpha;
                g_xy = dl_dpower * vec2<f32>(-(co.x * d.x + co.y * d.y), -(co.z * d.y + co.y * d.x));
                g_conic = dl_dpower * vec3<f32>(-0.5 * d.x * d.x, -d.x * d.y, -0.5 * d.y * d.y);
            }
//#if SUBGROUPS
            if subgroupAny(contributes) {
                let s_xy = subgroupAdd(g_xy);
                let s_conic = subgroupAdd(g_conic);
                let s_opacity = subgroupAdd(g_opacity);
                let s_rgb = subgroupAdd(g_rgb);
                if lane == 0u {
                    let o = gid * G2D;
                    add_grad2d(o, s_xy.x);
                    add_grad2d(o + 1u, s_xy.y);
                    add_grad2d(o + 2u, s_conic.x);
                    add_grad2d(o + 3u, s_conic.y);
                    add_grad2d(o + 4u, s_conic.z);
                    add_grad2d(o + 5u, s_opacity);
                    add_grad2d(o + 6u, s_rgb.x);
                    add_grad2d(o + 7u, s_rgb.y);
                    add_grad2d(o + 8u, s_rgb.z);
                }
                for (var c = 0u; c < C; c++) {
                    let s_f = subgroupAdd(w * dl_dfeat[c]);
                    if lane == 0u {
                        add_grad_extra(gid * C + c, s_f);
                    }
                }
            }
//#else
            if contributes {
                let o = gid * G2D;
                add_grad2d(o, g_xy.x);
                add_grad2d(o + 1u, g_xy.y);
                add_grad2d(o + 2u, g_conic.x);
                add_grad2d(o + 3u, g_conic.y);
                add_grad2d(o + 4u, g_conic.z);
                add_grad2d(o + 5u, g_opacity);
                add_grad2d(o + 6u, g_rgb.x);
                add_grad2d(o + 7u, g_rgb.y);
                add_grad2d(o + 8u, g_rgb.z);
                for (var c = 0u; c < C; c++) {
                    add_grad_extra(gid * C + c, w * dl_dfeat[c]);
                }
            }
//#endif
            if contributes {
                front_rgb += w * batch_rgb[j].xyz;
                for (var c = 0u; c < C; c++) {
                    front_feat[c] += w * extra[gid * C + c];
                }
                T *= 1.0 - alpha;
            }
        }
    }
}
