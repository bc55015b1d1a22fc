// Tile binning: after the depth sort, list every (tile, Gaussian) overlap in depth order, then
// (after a stable sort by tile) find each tile's range in that list.
// Entry points:
//  gather_counts: reads sorted_ids[N], tiles_touched[N]; writes counts[N] = tiles touched by the
//                 i-th nearest Gaussian.
//  emit:          reads rects, sorted_ids, offsets (exclusive scan of counts); writes
//                 isect_tiles[M] (tile id) and isect_ids[M] (Gaussian id), M intersections.
//  clear_ranges / tile_ranges: read isect_tiles[M]; write ranges[2 * tiles] = [start, end).
// Layout: one thread per Gaussian (or per intersection), 256 per workgroup, 2-D folded dispatch.

struct BinParams {
    num_gaussians: u32,
    num_intersections: u32,
    tiles_x: u32,
    tiles_y: u32,
}

@group(0) @binding(0) var<uniform> params: BinParams;
@group(0) @binding(1) var<storage, read> rects: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> sorted_ids: array<u32>;
@group(0) @binding(3) var<storage, read> tiles_touched: array<u32>;
// gather_counts writes per-Gaussian tile counts here; emit reads their exclusive scan here.
@group(0) @binding(4) var<storage, read_write> counts: array<u32>;
@group(0) @binding(5) var<storage, read_write> isect_tiles: array<u32>;
@group(0) @binding(6) var<storage, read_write> isect_ids: array<u32>;
@group(0) @binding(7) var<storage, read_write> ranges: array<u32>;

@compute @workgroup_size(256, 1, 1)
fn gather_counts(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i < params.num_gaussians {
        counts[i] = tiles_touched[sorted_ids[i]];
    }
}

@compute @workgroup_size(256, 1, 1)
fn emit(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i >= params.num_gaussians {
        return;
    }
    let g = sorted_ids[i];
    if tiles_touched[g] == 0u {
        return;
    }
    let rect = rects[g];
    var o = counts[i];
    for (var ty = rect.y; ty < rect.w; ty++) {
        for (var tx = rect.x; tx < rect.z; tx++) {
            isect_tiles[o] = ty * params.tiles_x + tx;
            isect_ids[o] = g;
            o++;
        }
    }
}

@compute @workgroup_size(256, 1, 1)
fn clear_ranges(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i < 2u * params.tiles_x * params.tiles_y {
        ranges[i] = 0u;
    }
}

@compute @workgroup_size(256, 1, 1)
fn tile_ranges(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    let m = params.num_intersections;
    if i >= m {
        return;
    }
    let tile = isect_tiles[i];
    if i == 0u || isect_tiles[i - 1u] != tile {
        ranges[2u * tile] = i;
    }
    if i + 1u == m || isect_tiles[i + 1u] != tile {
        ranges[2u * tile + 1u] = i + 1u;
    }
}
