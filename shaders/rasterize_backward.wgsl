// Backward tile rasterizer: per-pixel gradients of the blended outputs, reduced per Gaussian.
// Reads:  uniforms, splats[N], isect_ids, ranges, extra[N * C], forward outputs (out_rgb with
//         background, out_extra, out_transmittance, out_count) and the loss gradients
//         v_rgb[3 * pixels], v_extra[C * pixels].
// Writes (atomic adds): grad2d[9 N] = d/d(mean x, mean y, conic a, b, c, opacity, r, g, b) and
//         grad_extra[C N].
// Layout: one 64-thread workgroup per 16x16 tile; each thread owns 4 pixels of a column of an
//         8x4 block (tile_layout.wgsl) and walks the tile's list front to back in batches of 64
//         staged in workgroup memory, each subgroup visiting only the splats that reach its
//         pixels (a splat's record loaded side by side by the lanes and broadcast, as in the
//         forward pass). A thread sums its pixels' gradients per Gaussian; with subgroups these are
//         summed across the subgroup too, by a transposing shuffle reduction of 16 values (the 9
//         geometry and colour gradients, then each 16 feature channels) that leaves 2 per lane
//         on 8-wide subgroups, so few lanes add them to global memory. The shuffle offsets are
//         constants where the device has one subgroup size (SG_FIXED, tile_layout.wgsl).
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

@group(0) @binding(0) var<storage, read> u: RenderUniforms;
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

// The batch's records, REC vec4s each: (x, y, id bits, unused), conic + opacity, colour + power
// floor.
const REC: u32 = 3u;
var<workgroup> batch_rec: array<vec4<f32>, BATCH * REC>;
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
    let xy = pixel_coords(wg, li, row_block);
    let px = xy.x;
    let py = xy.y;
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

// Splat j of the batch, read from workgroup memory once for all four pixels of a thread (the
// compiler cannot share the loads between the pixels' guarded contributions).
struct Staged {
    xy: vec2<f32>,
    co: vec4<f32>,
    rgb_power_min: vec4<f32>,
    id: u32,
}

fn staged(j: u32, lane: u32) -> Staged {
    var s: Staged;
    let base = j * REC;
    var xy_id: vec4<f32>;
{{STAGED_LOAD}}
    s.xy = xy_id.xy;
    s.id = bitcast<u32>(xy_id.z);
    return s;
}

// Adds the gradients of splat s at pixel q to g and advances q past it.
fn contribute(q: ptr<function, Pixel>, g: ptr<function, Grad>, s: Staged, list_pos: u32, with_feature_geometry: bool) {
    let co = s.co;
    let d = s.xy - (*q).centre;
    let power = -0.5 * (co.x * d.x * d.x + co.z * d.y * d.y) - co.y * d.x * d.y;
    // As in the forward pass, exp() only where α can reach 1/255.
    if list_pos >= (*q).last || power > 0.0 || power < s.rgb_power_min.w {
        return;
    }
    let G = exp(power);
    let raw_alpha = co.w * G;
    let alpha = min(ALPHA_MAX, raw_alpha);
    if alpha < ALPHA_MIN {
        return;
    }
    (*g).any = true;
    let c_j = s.rgb_power_min.xyz;
    let t = (*q).T;
    let w = alpha * t;
    (*g).rgb += w * (*q).dl_drgb;
    let behind = (*q).final_rgb - (*q).front_rgb - w * c_j;
    var dl_dalpha = dot((*q).dl_drgb, c_j * t - behind / (1.0 - alpha));
    for (var c = 0u; c < C4; c++) {
        (*g).feat[c] += w * (*q).dl_dfeat[c];
    }
    if with_feature_geometry {
        for (var c = 0u; c < C4; c++) {
            let f = extra[s.id * C4 + c];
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
    @builtin(subgroup_size) sg_size: u32,
//#endif
) {
    let tile = wg.y * u.image.z + wg.x;
    let start = ranges[2u * tile];
    let end = ranges[2u * tile + 1u];
    let with_feature_geometry = WITH_FEATURE_GEOMETRY;
//#if SUBGROUPS
    let lanes = vec2<u32>(lane, sg_size);
//#else
    let lanes = vec2<u32>(0u, 1u);
//#endif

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
            batch_rec[li * REC] = vec4<f32>(s.xy_depth_radius.xy, bitcast<f32>(g), 0.0);
            batch_rec[li * REC + 1u] = s.conic_opacity;
            batch_rec[li * REC + 2u] = s.rgb_power_min;
            batch_bbox[li] = splat_bbox(s.xy_depth_radius.xy, s.conic_opacity, s.rgb_power_min.w);
        }
        workgroupBarrier();
        let count = min(BATCH, tile_count - b * BATCH);
        // This thread's column of 4 pixel centres, empty once all 4 are past their last splat.
        let finished = max(max(q0.last, q1.last), max(q2.last, q3.last)) <= b * BATCH;
        let lo = select(q0.centre, vec2<f32>(1e30), finished);
        let hi = select(q3.centre, vec2<f32>(-1e30), finished);
        let mask = batch_mask(count, lo, hi, lanes);
        for (var w = 0u; w < 2u; w++) {
            var m = mask[w];
            loop {
                if m == 0u {
                    break;
                }
                let j = 32u * w + firstTrailingBit(m);
                m &= m - 1u;
                let list_pos = b * BATCH + j;
                var g: Grad;
                let s = staged(j, lanes.x);
                contribute(&q0, &g, s, list_pos, with_feature_geometry);
                contribute(&q1, &g, s, list_pos, with_feature_geometry);
                contribute(&q2, &g, s, list_pos, with_feature_geometry);
                contribute(&q3, &g, s, list_pos, with_feature_geometry);
                let gid = s.id;
//#if SUBGROUPS
                if subgroupAny(g.any) {
                    let zero = vec4<f32>(0.0);
                    reduce_add_16(TO_GRAD2D, gid * G2D, G2D, vec4<f32>(g.xy, g.conic.xy), vec4<f32>(g.conic.z, g.opacity, g.rgb.xy), vec4<f32>(g.rgb.z, 0.0, 0.0, 0.0), zero, lane, sg_size);
                    for (var l = 0u; l < C4 / 4u; l++) {
                        reduce_add_16(TO_GRAD_EXTRA, gid * C + 16u * l, 16u, g.feat[4u * l], g.feat[4u * l + 1u], g.feat[4u * l + 2u], g.feat[4u * l + 3u], lane, sg_size);
                    }
                    // Channels past the last whole group of 16 (C = 4, 8, 12).
                    for (var c = C4 / 4u * 4u; c < C4; c++) {
                        let sum = subgroupAdd(g.feat[c]);
                        if lane == 0u {
                            for (var k = 0u; k < 4u; k++) {
                                add_grad_extra(gid * C + 4u * c + k, sum[k]);
                            }
                        }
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
}

//#if !SUBGROUPS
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
//#endif

//#if SUBGROUPS
const TO_GRAD2D: u32 = 0u;
const TO_GRAD_EXTRA: u32 = 1u;

// Adds v to element i of grad2d or grad_extra (`dest` is a constant at every call, so the
// branch folds away).
fn add_to(dest: u32, i: u32, v: f32) {
    if dest == TO_GRAD2D {
        add_grad2d(i, v);
    } else {
        add_grad_extra(i, v);
    }
}

// Sums 16 channels (a0..a3) over the subgroup and adds the first n of them to
// grad2d / grad_extra [o ..]. A transposing reduction: each shuffle step halves the channels a
// lane carries (the lanes of one half keep the lower channels, the other half the upper), so the
// subgroup shuffles 14 floats per lane on 8-wide subgroups instead of 48, and up to 16 lanes
// share the atomics. It beats subgroupAdd even for the 9 geometry and colour gradients: CPU
// drivers run a subgroupAdd as a loop over the lanes, while shuffles by constant offsets
// become fixed permutations.
fn reduce_add_16(dest: u32, o: u32, n: u32, a0: vec4<f32>, a1: vec4<f32>, a2: vec4<f32>, a3: vec4<f32>, lane: u32, sg_runtime: u32) {
    let sg_size = subgroup_size(sg_runtime);
    var off = sg_size / 2u;
    var base = 0u;
    // 16 -> 8 channels per lane.
    var b0 = a0 + a2;
    var b1 = a1 + a3;
    if off > 0u {
        let hi = (lane & off) != 0u;
        b0 = select(a0, a2, hi) + subgroupShuffleXor(select(a2, a0, hi), off);
        b1 = select(a1, a3, hi) + subgroupShuffleXor(select(a3, a1, hi), off);
        base += select(0u, 8u, hi);
        off /= 2u;
    }
    // 8 -> 4.
    var c0 = b0 + b1;
    if off > 0u {
        let hi = (lane & off) != 0u;
        c0 = select(b0, b1, hi) + subgroupShuffleXor(select(b1, b0, hi), off);
        base += select(0u, 4u, hi);
        off /= 2u;
    }
    // 4 -> 2.
    var d0 = c0.xy + c0.zw;
    if off > 0u {
        let hi = (lane & off) != 0u;
        d0 = select(c0.xy, c0.zw, hi) + subgroupShuffleXor(select(c0.zw, c0.xy, hi), off);
        base += select(0u, 2u, hi);
        off /= 2u;
    }
    // 2 -> 1.
    var e0 = d0.x + d0.y;
    if off > 0u {
        let hi = (lane & off) != 0u;
        e0 = select(d0.x, d0.y, hi) + subgroupShuffleXor(select(d0.y, d0.x, hi), off);
        base += select(0u, 1u, hi);
        off /= 2u;
    }
    if sg_size < 2u {
        for (var k = 0u; k < 4u; k++) {
            if k < n { add_to(dest, o + k, a0[k]); }
            if 4u + k < n { add_to(dest, o + 4u + k, a1[k]); }
            if 8u + k < n { add_to(dest, o + 8u + k, a2[k]); }
            if 12u + k < n { add_to(dest, o + 12u + k, a3[k]); }
        }
        return;
    }
    if sg_size == 2u {
        // Lane 0 holds channels 0..7, lane 1 channels 8..15.
        for (var k = 0u; k < 4u; k++) {
            if base + k < n { add_to(dest, o + base + k, b0[k]); }
            if base + 4u + k < n { add_to(dest, o + base + 4u + k, b1[k]); }
        }
        return;
    }
    if sg_size == 4u {
        for (var k = 0u; k < 4u; k++) {
            if base + k < n { add_to(dest, o + base + k, c0[k]); }
        }
        return;
    }
    if sg_size == 8u {
        if base < n { add_to(dest, o + base, d0.x); }
        if base + 1u < n { add_to(dest, o + base + 1u, d0.y); }
        return;
    }
    // Wider subgroups: the lanes that differ only in the low bits hold partial sums of the same
    // channel; a plain butterfly finishes them and one lane per channel adds.
    for (; off > 0u; off /= 2u) {
        e0 += subgroupShuffleXor(e0, off);
    }
    if (lane & (sg_size / 16u - 1u)) == 0u && base < n {
        add_to(dest, o + base, e0);
    }
}
//#endif
