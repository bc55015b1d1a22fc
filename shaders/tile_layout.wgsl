// Tile layout and batch culling shared by the forward and backward tile rasterizers (included in
// both, after common.wgsl; BATCH comes from the including kernel).
// Reads:  batch_bbox[BATCH] (workgroup memory, staged by the caller with splat_bbox).
// Writes: nothing; batch_mask returns a 64-bit mask (vec2<u32>) of the batch entries that can
//         reach the calling subgroup's pixels.
// Layout: one 64-thread workgroup per 16x16 tile; eight consecutive threads own an 8x4 block,
//         4 rows per thread, so a subgroup covers a compact patch of the tile.
// Why cull per subgroup: CPU drivers (lavapipe) run an if-body for every lane even when no lane
// takes it, so per-pixel early-outs save nothing there; a loop over the set bits of a
// subgroup-uniform mask really skips the splats that miss the subgroup's pixels.

// The device's subgroup size when it has only one, else 0 (read at run time). As a constant it
// turns shuffles by size-derived offsets into fixed permutations (GpuCaps::fixed_subgroup_size).
const SG_FIXED: u32 = {{SG_FIXED}}u;

fn subgroup_size(runtime: u32) -> u32 {
    return select(runtime, SG_FIXED, SG_FIXED != 0u);
}

var<workgroup> batch_bbox: array<vec4<f32>, BATCH>;

// The pixel that thread `li` of a tile's workgroup owns as its `row` (0..3).
fn pixel_coords(wg: vec3<u32>, li: u32, row: u32) -> vec2<u32> {
    let block = li / 8u;
    return vec2<u32>(wg.x * TILE + 8u * (block % 2u) + li % 8u, wg.y * TILE + 4u * (block / 2u) + row);
}

// A box (min xy, max xy, in pixels) holding every pixel centre where the splat's α can reach
// 1/255: the bounding box of the ellipse dᵀ·conic·d ≤ tau (half extents sqrt(tau·Σxx),
// sqrt(tau·Σyy)), widened a little against rounding. The per-pixel test stays exact; this only
// has to be conservative.
fn splat_bbox(xy: vec2<f32>, conic_opacity: vec4<f32>, power_min: f32) -> vec4<f32> {
    let co = conic_opacity;
    let det = co.x * co.z - co.y * co.y;
    let tau = -2.0 * power_min;
    let ext = sqrt(max(tau * vec2<f32>(co.z, co.x) / det, vec2<f32>(0.0))) * 1.01 + 0.05;
    return vec4<f32>(xy - ext, xy + ext);
}

// Bits j < count of the batch: with subgroups, those whose box overlaps the box spanned by the
// boxes [lo, hi] of the subgroup's lanes (lo > hi: a lane with nothing left to do), a
// conservative superset that the per-pixel test makes exact; without, all of them. Each lane
// tests every `lanes.y`-th entry from its own `lanes.x` (subgroup invocation id, subgroup size),
// so the batch's boxes are read once per subgroup, not once per lane. The result is the same on
// every lane of a subgroup, so loops over it keep subgroup ops legal.
fn batch_mask(count: u32, lo: vec2<f32>, hi: vec2<f32>, lanes: vec2<u32>) -> vec2<u32> {
//#if SUBGROUPS
    let block_lo = subgroupMin(lo);
    let block_hi = subgroupMax(hi);
    var m = vec2<u32>(0u);
    for (var j = lanes.x; j < count; j += lanes.y) {
        let bb = batch_bbox[j];
        let hit = bb.x <= block_hi.x && bb.z >= block_lo.x && bb.y <= block_hi.y && bb.w >= block_lo.y;
        let bit = select(0u, 1u << (j & 31u), hit);
        m |= select(vec2<u32>(bit, 0u), vec2<u32>(0u, bit), j >= 32u);
    }
    return vec2<u32>(subgroupOr(m.x), subgroupOr(m.y));
//#else
    let low = select((1u << min(count, 31u)) - 1u, 0xffffffffu, count >= 32u);
    let high = select(select(0u, (1u << (count - 32u)) - 1u, count > 32u), 0xffffffffu, count >= 64u);
    return vec2<u32>(low, high);
//#endif
}

// Whether b holds on every lane of the subgroup (on the one thread without subgroups): a loop
// that breaks on it stays subgroup-uniform, as the staged loads' broadcasts need.
fn all_lanes(b: bool) -> bool {
//#if SUBGROUPS
    return subgroupAll(b);
//#else
    return b;
//#endif
}
