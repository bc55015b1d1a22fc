// Backward tile rasterizer: per-pixel gradients of the blended outputs, reduced per Gaussian.
// Reads:  uniforms, splats[N], isect_ids, ranges, extra[N * C], forward outputs (out_rgb with
//         background, out_extra, out_transmittance, out_count) and the loss gradients
//         v_rgb[3 * pixels], v_extra[C * pixels].
// Writes (atomic adds): grad2d[9 N] = d/d(mean x, mean y, conic a, b, c, opacity, r, g, b) and
//         grad_extra[C N].
// Layout: one 64-thread workgroup per 16x16 tile; each thread owns 4 pixels (rows y, y+4, y+8,
//         y+12) and walks the tile's list front to back in batches of 64 staged in workgroup
//         memory. A thread sums its pixels' gradients per Gaussian; with subgroups these are summed
//         across the subgroup too, so one lane adds them to global memory (a global atomic per
//         Gaussian per 32 pixels on 8-wide subgroups, not per pixel).
// Feature gradients reach opacity and the 2-D geometry only in the FEATURE_GEOMETRY variant
// (a compile-time switch: without it the per-pixel feature state behind them is never kept,
// which on CPU drivers keeps 16 channels × 4 pixels out of spilled registers).

const C: u32 = {{C}}u;
const C_ALLOC: u32 = {{C_ALLOC}}u;
const BATCH: u32 = 64u;
const PPT: u32 = 4u; // pixels per thread
// Extra channels are handled as vec4 (C is a multiple of 4) so the loops stay short and unroll.
const C4: u32 = {{C4}}u;
const C4_ALLOC: u32 = {{C4_ALLOC}}u;
const G2D: u32 = 9u;
//#if FEATURE_GEOMETRY
const WITH_FEATURE_GEOMETRY: bool = true;
//#else
const WITH_FEATURE_GEOMETRY: bool = false;
//#endif

@group(0) @binding(0) var<uniform> u: RenderUniforms;
@group(0) @binding(1) var<storage, read> splats: array<Splat2D>;
@group(0) @binding(2) var<storage, read> isect_ids: array<u32>;
@group(0) @binding(3) var<storage, read> ranges: array<u32>;
@group(0) @binding(4) var<storage, read> extra: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> out_rgb: array<f32>;
@group(0) @binding(6) var<storage, read> out_extra: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> out_transmittance: array<f32>;
@group(0) @binding(8) var<storage, read> out_count: array<u32>;
@group(0) @binding(9) var<storage, read> v_rgb: array<f32>;
@group(0) @binding(10) var<storage, read> v_extra: array<vec4<f32>>;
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

// One pixel's state. Each thread keeps four in separate variables (not an array indexed by a
// loop counter): CPU drivers turn dynamically indexed private arrays into per-lane gathers.
struct Pixel {
    centre: vec2<f32>,
    last: u32,
    T: f32,
    final_rgb: vec3<f32>,
    dl_drgb: vec3<f32>,
    front_rgb: vec3<f32>,
    final_feat: array<vec4<f32>, C4_ALLOC>,
    dl_dfeat: array<vec4<f32>, C4_ALLOC>,
    front_feat: array<vec4<f32>, C4_ALLOC>,
}

// Gradients of one Gaussian summed over a thread's pixels.
struct Grad {
    xy: vec2<f32>,
    conic: vec3<f32>,
    opacity: f32,
    rgb: vec3<f32>,
    feat: array<vec4<f32>, C4_ALLOC>,
    any: bool,
}

fn load_pixel(wg: vec3<u32>, li: u32, row_block: u32) -> Pixel {
    var q: Pixel;
    let px = wg.x * TILE + li % TILE;
    let py = wg.y * TILE + li / TILE + 4u * row_block;
    q.centre = vec2<f32>(f32(px) + 0.5, f32(py) + 0.5);
    q.T = 1.0;
    q.last = 0u;
    if px < u.image.x && py < u.image.y {
        let pix = py * u.image.x + px;
        q.last = out_count[pix];
        q.final_rgb = vec3<f32>(out_rgb[3u * pix], out_rgb[3u * pix + 1u], out_rgb[3u * pix + 2u]);
        q.dl_drgb = vec3<f32>(v_rgb[3u * pix], v_rgb[3u * pix + 1u], v_rgb[3u * pix + 2u]);
        for (var c = 0u; c < C4; c++) {
            q.dl_dfeat[c] = v_extra[pix * C4 + c];
        }
        if WITH_FEATURE_GEOMETRY {
            for (var c = 0u; c < C4; c++) {
                q.final_feat[c] = out_extra[pix * C4 + c];
            }
        }
    }
    return q;
}

// Adds the gradients of splat j at pixel q to g and advances q past it.
fn contribute(q: ptr<function, Pixel>, g: ptr<function, Grad>, j: u32, list_pos: u32, with_feature_geometry: bool) {
    let co = batch_conic_opacity[j];
    let d = batch_xy[j] - (*q).centre;
    let power = -0.5 * (co.x * d.x * d.x + co.z * d.y * d.y) - co.y * d.x * d.y;
    // As in the forward pass, exp() only where α can reach 1/255.
    if list_pos >= (*q).last || power > 0.0 || power < batch_rgb[j].w {
        return;
    }
    let G = exp(power);
    let raw_alpha = co.w * G;
    let alpha = min(ALPHA_MAX, raw_alpha);
    if alpha < ALPHA_MIN {
        return;
    }
    (*g).any = true;
    let c_j = batch_rgb[j].xyz;
    let t = (*q).T;
    let w = alpha * t;
    (*g).rgb += w * (*q).dl_drgb;
    let behind = (*q).final_rgb - (*q).front_rgb - w * c_j;
    var dl_dalpha = dot((*q).dl_drgb, c_j * t - behind / (1.0 - alpha));
    for (var c = 0u; c < C4; c++) {
        (*g).feat[c] += w * (*q).dl_dfeat[c];
    }
    if with_feature_geometry {
        let gid = batch_ids[j];
        for (var c = 0u; c < C4; c++) {
            let f = extra[gid * C4 + c];
            let behind_f = (*q).final_feat[c] - (*q).front_feat[c] - w * f;
            dl_dalpha += dot((*q).dl_dfeat[c], f * t - behind_f / (1.0 - alpha));
            (*q).front_feat[c] += w * f;
        }
    }
    if raw_alpha > ALPHA_MAX {
        dl_dalpha = 0.0;
    }
    (*g).opacity += G * dl_dalpha;
    let dl_dpower = raw_alpha * dl_dalpha;
    (*g).xy += dl_dpower * vec2<f32>(-(co.x * d.x + co.y * d.y), -(co.z * d.y + co.y * d.x));
    (*g).conic += dl_dpower * vec3<f32>(-0.5 * d.x * d.x, -d.x * d.y, -0.5 * d.y * d.y);
    (*q).front_rgb += w * c_j;
    (*q).T = t * (1.0 - alpha);
}

@compute @workgroup_size(64, 1, 1)
fn rasterize_backward(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
//#if SUBGROUPS
    @builtin(subgroup_invocation_id) lane: u32,
//#endif
) {
    let tile = wg.y * u.image.z + wg.x;
    let start = ranges[2u * tile];
    let end = ranges[2u * tile + 1u];
    let with_feature_geometry = WITH_FEATURE_GEOMETRY;

    var q0 = load_pixel(wg, li, 0u);
    var q1 = load_pixel(wg, li, 1u);
    var q2 = load_pixel(wg, li, 2u);
    var q3 = load_pixel(wg, li, 3u);
    if li == 0u {
        atomicStore(&max_count_atomic, 0u);
    }
    workgroupBarrier();
    atomicMax(&max_count_atomic, max(max(q0.last, q1.last), max(q2.last, q3.last)));
    workgroupBarrier();
    if li == 0u {
        max_count = atomicLoad(&max_count_atomic);
    }
    let tile_count = workgroupUniformLoad(&max_count);
    let batches = (tile_count + BATCH - 1u) / BATCH;

    for (var b = 0u; b < batches; b++) {
        workgroupBarrier();
        let idx = start + b * BATCH + li;
        if idx < end {
            let g = isect_ids[idx];
            let s = splats[g];
            batch_xy[li] = s.xy_depth_radius.xy;
            batch_conic_opacity[li] = s.conic_opacity;
            batch_rgb[li] = s.rgb_power_min;
            batch_ids[li] = g;
        }
        workgroupBarrier();
        let count = min(BATCH, tile_count - b * BATCH);
        for (var j = 0u; j < count; j++) {
            let list_pos = b * BATCH + j;
            var g: Grad;
            contribute(&q0, &g, j, list_pos, with_feature_geometry);
            contribute(&q1, &g, j, list_pos, with_feature_geometry);
            contribute(&q2, &g, j, list_pos, with_feature_geometry);
            contribute(&q3, &g, j, list_pos, with_feature_geometry);
            let gid = batch_ids[j];
//#if SUBGROUPS
            if subgroupAny(g.any) {
                g.xy = subgroupAdd(g.xy);
                g.conic = subgroupAdd(g.conic);
                g.opacity = subgroupAdd(g.opacity);
                g.rgb = subgroupAdd(g.rgb);
                for (var c = 0u; c < C4; c++) {
                    g.feat[c] = subgroupAdd(g.feat[c]);
                }
                if lane == 0u {
                    accumulate(gid, g);
                }
            }
//#else
            if g.any {
                accumulate(gid, g);
            }
//#endif
        }
    }
}

fn accumulate(gid: u32, g: Grad) {
    let o = gid * G2D;
    add_grad2d(o, g.xy.x);
    add_grad2d(o + 1u, g.xy.y);
    add_grad2d(o + 2u, g.conic.x);
    add_grad2d(o + 3u, g.conic.y);
    add_grad2d(o + 4u, g.conic.z);
    add_grad2d(o + 5u, g.opacity);
    add_grad2d(o + 6u, g.rgb.x);
    add_grad2d(o + 7u, g.rgb.y);
    add_grad2d(o + 8u, g.rgb.z);
    for (var c = 0u; c < C4; c++) {
        for (var k = 0u; k < 4u; k++) {
            add_grad_extra(gid * C + 4u * c + k, g.feat[c][k]);
        }
    }
}
