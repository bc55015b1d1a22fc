// Noisy-label filter (Unified-Lift Eq. 7) for one 16-channel level of a rendered view: per-mask
// centroids of normalised features over ALL pixels of the view, temperatures
// clip(0.1·φ, 0.1, 1.0), and per pixel W = 1 − softmax probability of its own mask's centroid.
// Pixels with W ≤ τ are kept for the codebook losses.
// Entry points (pixels grouped by mask and cut into chunks as in codebook.wgsl):
//  chunk_sums:     one workgroup per chunk: part[c·16 + d] = Σ f̂ over the chunk.
//  mask_centroids: one thread per mask: centroids[m·16 + d] from its chunks
//                  (mask_chunks[m]..mask_chunks[m+1]).
//  chunk_spread:   one workgroup per chunk: spread[c] = Σ |f̂ − u_mask|.
//  mask_temps:     one thread per mask: temps[m] = clip(0.1·φ_m, 0.1, 1), φ as in Eq. 1.
//  weights:        four grouped pixels a thread, i (image pixel p = pixels[i]): w[p] = W (image
//                  order, for the uncertainty map), keep[i] = W ≤ τ (grouped order, as codebook.wgsl),
//                  kept[0] += number kept (atomic).
// Layout: 256 threads per workgroup (64 in `weights`, a workgroup still covering 256 pixels);
// per-item kernels use 2-D folded dispatch. The mask loop of `weights` ({{MASK_LOOP}}, from
// `gpu::kernel::uniform_loop_wgsl`) loads a run of masks one per lane and broadcasts them where
// the subgroup size is known.

struct FilterParams {
    count: u32,
    channels: u32,
    offset: u32,
    masks: u32,
    num_chunks: u32,
    tau: f32,
    _pad0: u32,
    _pad1: u32,
}

const D: u32 = 16u;

@group(0) @binding(0) var<uniform> params: FilterParams;
@group(0) @binding(1) var<storage, read> features: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> pixels: array<u32>;
@group(0) @binding(3) var<storage, read> chunks: array<u32>;
@group(0) @binding(4) var<storage, read> mask_chunks: array<u32>;
@group(0) @binding(5) var<storage, read> pixel_mask: array<u32>;
@group(0) @binding(6) var<storage, read_write> part: array<f32>;
@group(0) @binding(7) var<storage, read_write> centroids: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> spread: array<f32>;
@group(0) @binding(9) var<storage, read_write> temps: array<f32>;
@group(0) @binding(10) var<storage, read_write> w_out: array<f32>;
@group(0) @binding(11) var<storage, read_write> keep: array<u32>;
@group(0) @binding(12) var<storage, read_write> kept: array<atomic<u32>>;

// Features and centroids are read as vec4s: one gather per four floats on CPU drivers (channels
// and offsets are multiples of 16).
fn load16(b: u32) -> V16 {
    let q = b / 4u;
    return V16(features[q], features[q + 1u], features[q + 2u], features[q + 3u]);
}

// Image pixel p's feature, normalised.
fn fhat(p: u32) -> V16 {
    let f = load16(p * params.channels + params.offset);
    return scale16(f, 1.0 / (sqrt(dot16(f, f)) + 1e-6));
}

fn centroid(m: u32) -> V16 {
    return V16(centroids[4u * m], centroids[4u * m + 1u], centroids[4u * m + 2u], centroids[4u * m + 3u]);
}

@compute @workgroup_size(256, 1, 1)
fn chunk_sums(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let c = wid.x;
    let start = chunks[3u * c + 1u];
    let end = chunks[3u * c + 2u];
    var v = zero16();
    if start + li < end {
        v = fhat(pixels[start + li]);
    }
    let total = sum16(li, 256u, v);
    if li == 0u {
        for (var d = 0u; d < 4u; d++) {
            part[c * D + d] = total.a[d];
            part[c * D + 4u + d] = total.b[d];
            part[c * D + 8u + d] = total.c[d];
            part[c * D + 12u + d] = total.d[d];
        }
    }
}

fn mask_area(m: u32) -> f32 {
    let first = mask_chunks[m];
    let last = mask_chunks[m + 1u];
    return f32(chunks[3u * (last - 1u) + 2u] - chunks[3u * first + 1u]);
}

@compute @workgroup_size(256, 1, 1)
fn mask_centroids(@builtin(global_invocation_id) gid: vec3<u32>) {
    let m = gid.x;
    if m >= params.masks {
        return;
    }
    let n = mask_area(m);
    for (var q = 0u; q < 4u; q++) {
        var s = vec4<f32>(0.0);
        for (var c = mask_chunks[m]; c < mask_chunks[m + 1u]; c++) {
            let b = c * D + 4u * q;
            s += vec4<f32>(part[b], part[b + 1u], part[b + 2u], part[b + 3u]);
        }
        centroids[4u * m + q] = s / n;
    }
}

@compute @workgroup_size(256, 1, 1)
fn chunk_spread(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let c = wid.x;
    let start = chunks[3u * c + 1u];
    let end = chunks[3u * c + 2u];
    var dist = 0.0;
    if start + li < end {
        let d = sub16(fhat(pixels[start + li]), centroid(chunks[3u * c]));
        dist = sqrt(dot16(d, d));
    }
    let total = sum1(li, 256u, dist);
    if li == 0u {
        spread[c] = total;
    }
}

@compute @workgroup_size(256, 1, 1)
fn mask_temps(@builtin(global_invocation_id) gid: vec3<u32>) {
    let m = gid.x;
    if m >= params.masks {
        return;
    }
    let n = mask_area(m);
    var s = 0.0;
    for (var c = mask_chunks[m]; c < mask_chunks[m + 1u]; c++) {
        s += spread[c];
    }
    let phi = clamp(10.0 * s / (n * log(n + 10.0)), 0.5, 1.0);
    temps[m] = clamp(0.1 * phi, 0.1, 1.0);
}

// Adds mask m (centroid u, temperature t) to the sums of four pixels (features f0..f3, own
// masks `own`); a mask that is not `valid` (padding) adds nothing.
fn weigh_mask(sum: ptr<function, vec4<f32>>, own_e: ptr<function, vec4<f32>>, f0: V16, f1: V16, f2: V16, f3: V16, own: vec4<u32>, m: u32, u: V16, t: f32, valid: bool) {
    let e = exp(vec4<f32>(dot16(f0, u), dot16(f1, u), dot16(f2, u), dot16(f3, u)) / t - 10.0) * f32(valid);
    *sum += e;
    *own_e += select(vec4<f32>(0.0), e, own == vec4<u32>(m));
}

// Pixel i's W stored (w at its image index, keep at i); returns 1 if kept. i past the end: 0.
fn store_weight(i: u32, w: f32) -> u32 {
    if i >= params.count {
        return 0u;
    }
    w_out[pixels[i]] = w;
    let k = u32(w <= params.tau);
    keep[i] = k;
    return k;
}

// Four grouped pixels a thread (64 threads, 256 pixels a workgroup): each centroid read serves
// four logits (CPU drivers turn even uniform loads into gathers).
// Threads past the last pixel run too (their pixels clamped, nothing stored): the mask loop's
// broadcasts need every lane.
@compute @workgroup_size(64, 1, 1)
fn weights(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
//#if SUBGROUPS
    @builtin(subgroup_invocation_id) lane: u32,
//#endif
) {
    let first = 4u * (gid.x + gid.y * nwg.x * 64u);
    let last = params.count - 1u;
    let ii = min(vec4<u32>(first, first + 1u, first + 2u, first + 3u), vec4<u32>(last));
    let f0 = fhat(pixels[ii.x]);
    let f1 = fhat(pixels[ii.y]);
    let f2 = fhat(pixels[ii.z]);
    let f3 = fhat(pixels[ii.w]);
    let own = vec4<u32>(pixel_mask[ii.x], pixel_mask[ii.y], pixel_mask[ii.z], pixel_mask[ii.w]);
    // |f̂·u| ≤ 1 (u is a mean of unit vectors) and temperatures are ≥ 0.1, so every logit lies in
    // [-10, 10]: a fixed shift of 10 can neither overflow nor lose the largest term.
    var sum = vec4<f32>(0.0);
    var own_e = vec4<f32>(0.0);
{{MASK_LOOP}}
    let w = 1.0 - own_e / sum;
    let k = store_weight(first, w.x) + store_weight(first + 1u, w.y) + store_weight(first + 2u, w.z) + store_weight(first + 3u, w.w);
    if k > 0u {
        atomicAdd(&kept[0], k);
    }
}
