// Forward tile rasterizer: front-to-back alpha blending of colour, C extra channels and depth.
// Reads:  uniforms, splats[N], isect_ids[M] (tile-sorted, depth-ordered within a tile),
//         ranges[2 * tiles], extra[N * C].
// Writes: out_rgb[3 * pixels] (with background), out_extra[C * pixels] (no background),
//         out_depth[pixels] (sum of z·α·T), out_transmittance[pixels], out_count[pixels]
//         (position in the tile's list just past the last contributor, for the backward pass),
//         out_dominant[pixels] (the Gaussian with the largest blending weight α·T, or 0xffffffff:
//         the viewer tints a selection per pixel from it without rendering again).
//         uniforms.counts.w offsets the tile grid (one tile re-blended with the extra channels
//         for a viewer pick).
// Layout: one 64-thread workgroup per 16x16 tile; each thread owns 4 pixels of a column of an
//         8x4 block (tile_layout.wgsl), kept in separate variables (CPU drivers turn
//         loop-indexed private arrays into gathers). Gaussians are staged through workgroup
//         memory in batches of 64 (one record of REC vec4s each); each subgroup blends only
//         those that reach its pixels, its lanes loading a splat's record side by side and
//         broadcasting it ({{STAGED_LOAD}}, `staged_load_wgsl` in render/rasterizer.rs).

const C: u32 = {{C}}u;
const C_ALLOC: u32 = {{C_ALLOC}}u;
// Extra channels are handled as vec4 (C is a multiple of 4) so the loops stay short and unroll.
const C4: u32 = {{C4}}u;
const C4_ALLOC: u32 = {{C4_ALLOC}}u;
const BATCH: u32 = 64u;

@group(0) @binding(0) var<storage, read> u: RenderUniforms;
@group(0) @binding(1) var<storage, read> splats: array<Splat2D>;
@group(0) @binding(2) var<storage, read> isect_ids: array<u32>;
@group(0) @binding(3) var<storage, read> ranges: array<u32>;
@group(0) @binding(4) var<storage, read> extra: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> out_rgb: array<f32>;
@group(0) @binding(6) var<storage, read_write> out_extra: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> out_depth: array<f32>;
@group(0) @binding(8) var<storage, read_write> out_transmittance: array<f32>;
@group(0) @binding(9) var<storage, read_write> out_count: array<u32>;
@group(0) @binding(10) var<storage, read_write> out_dominant: array<u32>;

// The batch's records, REC vec4s each: (x, y, depth, id bits), conic + opacity, colour + power
// floor, then the extra channels (global loads at a per-splat address cost a gather per lane on
// CPU drivers, so they are staged too).
const REC: u32 = 3u + C4;
var<workgroup> batch_rec: array<vec4<f32>, BATCH * REC>;
var<workgroup> any_alive: array<u32, 2>;

struct Pixel {
    centre: vec2<f32>,
    T: f32,
    done: bool,
    rgb: vec3<f32>,
    depth: f32,
    last: u32,
    best_w: f32,
    best: u32,
    feat: array<vec4<f32>, C4_ALLOC>,
}

fn new_pixel(xy: vec2<u32>) -> Pixel {
    var q: Pixel;
    q.centre = vec2<f32>(xy) + 0.5;
    q.T = 1.0;
    q.best = 0xffffffffu;
    q.done = xy.x >= u.image.x || xy.y >= u.image.y;
    return q;
}

// Splat j of the batch, read from workgroup memory once for all four pixels of a thread (the
// compiler cannot share the loads between the pixels' guarded blends).
struct Staged {
    xyd: vec4<f32>,
    co: vec4<f32>,
    rgb_power_min: vec4<f32>,
    id: u32,
    feat: array<vec4<f32>, C4_ALLOC>,
}

fn staged(j: u32, lane: u32) -> Staged {
    var s: Staged;
    let base = j * REC;
{{STAGED_LOAD}}
    s.id = bitcast<u32>(s.xyd.w);
    return s;
}

// Blends splat s into pixel q (front to back).
fn blend(q: ptr<function, Pixel>, s: Staged, list_pos: u32) {
    if (*q).done {
        return;
    }
    let co = s.co;
    let d = s.xyd.xy - (*q).centre;
    let power = -0.5 * (co.x * d.x * d.x + co.z * d.y * d.y) - co.y * d.x * d.y;
    // power < ln(1/(255·o)) means α < 1/255: skip before paying for exp().
    if power > 0.0 || power < s.rgb_power_min.w {
        return;
    }
    let alpha = min(ALPHA_MAX, co.w * exp(power));
    if alpha < ALPHA_MIN {
        return;
    }
    let t = (*q).T;
    let next_T = t * (1.0 - alpha);
    if next_T < T_MIN {
        (*q).done = true;
        return;
    }
    let w = alpha * t;
    (*q).rgb += w * s.rgb_power_min.xyz;
    (*q).depth += w * s.xyd.z;
    if w > (*q).best_w {
        (*q).best_w = w;
        (*q).best = s.id;
    }
    for (var c = 0u; c < C4; c++) {
        (*q).feat[c] += w * s.feat[c];
    }
    (*q).T = next_T;
    (*q).last = list_pos + 1u;
}

fn store_pixel(q: Pixel, xy: vec2<u32>) {
    if xy.x >= u.image.x || xy.y >= u.image.y {
        return;
    }
    let pix = xy.y * u.image.x + xy.x;
    let bg = u.background.xyz;
    out_rgb[3u * pix] = q.rgb.x + q.T * bg.x;
    out_rgb[3u * pix + 1u] = q.rgb.y + q.T * bg.y;
    out_rgb[3u * pix + 2u] = q.rgb.z + q.T * bg.z;
    out_depth[pix] = q.depth;
    out_transmittance[pix] = q.T;
    out_count[pix] = q.last;
    out_dominant[pix] = q.best;
    for (var c = 0u; c < C4; c++) {
        out_extra[pix * C4 + c] = q.feat[c];
    }
}

@compute @workgroup_size(64, 1, 1)
fn rasterize(
    @builtin(workgroup_id) wg_in: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
//#if SUBGROUPS
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(subgroup_size) sg_size: u32,
//#endif
) {
//#if SUBGROUPS
    let lanes = vec2<u32>(lane, sg_size);
//#else
    let lanes = vec2<u32>(0u, 1u);
//#endif
    // counts.w: the first tile (x | y << 16); 0 for whole frames, a tile for one-tile re-blends.
    let wg = wg_in + vec3<u32>(u.counts.w & 0xffffu, u.counts.w >> 16u, 0u);
    let tile = wg.y * u.image.z + wg.x;
    let start = ranges[2u * tile];
    let end = ranges[2u * tile + 1u];
    let batches = (end - start + BATCH - 1u) / BATCH;
    var q0 = new_pixel(pixel_coords(wg, li, 0u));
    var q1 = new_pixel(pixel_coords(wg, li, 1u));
    var q2 = new_pixel(pixel_coords(wg, li, 2u));
    var q3 = new_pixel(pixel_coords(wg, li, 3u));

    for (var b = 0u; b < batches; b++) {
        // Two barriers a batch (CPU drivers switch between all of a workgroup's SIMD batches at
        // each): the uniform load's barrier also orders the previous batch's reads of the staged
        // splats before this batch's writes. The flags alternate: in batch b, thread 0 clears
        // the flag of batch b + 1, which was last read in batch b - 1 (before its second barrier)
        // and is next set after this batch's second barrier.
        if !(q0.done && q1.done && q2.done && q3.done) {
            any_alive[b & 1u] = 1u;
        }
        if workgroupUniformLoad(&any_alive[b & 1u]) == 0u {
            break;
        }
        if li == 0u {
            any_alive[(b + 1u) & 1u] = 0u;
        }
        let idx = start + b * BATCH + li;
        if idx < end {
            let g = isect_ids[idx];
            let s = splats[g];
            batch_rec[li * REC] = vec4<f32>(s.xy_depth_radius.xyz, bitcast<f32>(g));
            batch_rec[li * REC + 1u] = s.conic_opacity;
            batch_rec[li * REC + 2u] = s.rgb_power_min;
            batch_bbox[li] = splat_bbox(s.xy_depth_radius.xy, s.conic_opacity, s.rgb_power_min.w);
            for (var c = 0u; c < C4; c++) {
                batch_rec[li * REC + 3u + c] = extra[g * C4 + c];
            }
        }
        workgroupBarrier();
        let count = min(BATCH, end - start - b * BATCH);
        // This thread's column of 4 pixel centres (an empty box once they are all done).
        let all_done = q0.done && q1.done && q2.done && q3.done;
        let lo = select(q0.centre, vec2<f32>(1e30), all_done);
        let hi = select(q3.centre, vec2<f32>(-1e30), all_done);
        let mask = batch_mask(count, lo, hi, lanes);
        // Front to back over the set bits (lowest first).
        for (var w = 0u; w < 2u; w++) {
            var m = mask[w];
            loop {
                if m == 0u || all_lanes(q0.done && q1.done && q2.done && q3.done) {
                    break;
                }
                let j = 32u * w + firstTrailingBit(m);
                m &= m - 1u;
                let list_pos = b * BATCH + j;
                let s = staged(j, lanes.x);
                blend(&q0, s, list_pos);
                blend(&q1, s, list_pos);
                blend(&q2, s, list_pos);
                blend(&q3, s, list_pos);
            }
        }
    }
    store_pixel(q0, pixel_coords(wg, li, 0u));
    store_pixel(q1, pixel_coords(wg, li, 1u));
    store_pixel(q2, pixel_coords(wg, li, 2u));
    store_pixel(q3, pixel_coords(wg, li, 3u));
}
