// Contrastive loss on rendered instance features (Unified-Lift Eq. 1, OmniSeg3D's released form)
// for one 16-channel level, on pixels sampled on the CPU with replacement and grouped by mask id
// (clusters with more than 20 draws; others are dropped before upload). Each distinct pixel is one
// sample with a count (sample_count[S]; cluster_draws[K] sums them): every term of a sample is
// weighted by its count, which equals the released loss over all draws.
// Entry points, in order:
//  normalize:      reads features[pixels·C] at sample_pixels; writes fhat[S·16] = F/(|F|+1e-6).
//  centroids:      one workgroup per cluster: centroids[K·16] = mean fhat over draws, phi[K].
//  logits:         one thread per sample: sample_sum[S] = Σ_k exp(fhat·u_k/φ_k),
//                  sample_grad[S·16] = d loss / d fhat through the logits, partials[wg] = Σ loss.
//  centroid_grad:  one workgroup per cluster: centroid_grad[K·16] = d loss / d u_k.
//  scatter:        one thread per sample: adds loss_weight · d loss / d F (norm held constant)
//                  plus the norm regulariser's gradient into v_extra[pixels·C] (each pixel once).
// Layout: 256 threads per workgroup; per-sample kernels use 2-D folded dispatch.

struct ContrastParams {
    num_samples: u32,
    num_clusters: u32,
    channels: u32,
    offset: u32,
    loss_weight: f32,
    norm_weight: f32,
    total_draws: f32,
    _pad: f32,
}

const D: u32 = 16u;

@group(0) @binding(0) var<uniform> params: ContrastParams;
@group(0) @binding(1) var<storage, read> features: array<f32>;
@group(0) @binding(2) var<storage, read> sample_pixels: array<u32>;
@group(0) @binding(3) var<storage, read> sample_cluster: array<u32>;
@group(0) @binding(4) var<storage, read> cluster_offsets: array<u32>;
@group(0) @binding(5) var<storage, read_write> fhat: array<f32>;
@group(0) @binding(6) var<storage, read_write> centroids: array<f32>;
@group(0) @binding(7) var<storage, read_write> phi: array<f32>;
@group(0) @binding(8) var<storage, read_write> sample_sum: array<f32>;
@group(0) @binding(9) var<storage, read_write> sample_grad: array<f32>;
@group(0) @binding(10) var<storage, read_write> centroid_grad: array<f32>;
//#if FLOAT_ATOMICS
@group(0) @binding(11) var<storage, read_write> v_extra: array<atomic<f32>>;
fn add_v_extra(i: u32, v: f32) { atomicAdd(&v_extra[i], v); }
//#else
@group(0) @binding(11) var<storage, read_write> v_extra: array<atomic<u32>>;
fn add_v_extra(i: u32, v: f32) {
    var old = atomicLoad(&v_extra[i]);
    loop {
        let r = atomicCompareExchangeWeak(&v_extra[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged { break; }
        old = r.old_value;
    }
}
//#endif
@group(0) @binding(12) var<storage, read_write> partials: array<f32>;
@group(0) @binding(13) var<storage, read> sample_count: array<u32>;
@group(0) @binding(14) var<storage, read> cluster_draws: array<u32>;

var<workgroup> red: array<array<vec4<f32>, 4>, 256>;
var<workgroup> red_scalar: array<f32, 256>;

fn sample_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

fn load4(buf_base: u32, k: u32) -> vec4<f32> {
    return vec4<f32>(fhat[buf_base + 4u * k], fhat[buf_base + 4u * k + 1u], fhat[buf_base + 4u * k + 2u], fhat[buf_base + 4u * k + 3u]);
}

fn centroid4(c: u32, k: u32) -> vec4<f32> {
    let b = c * D + 4u * k;
    return vec4<f32>(centroids[b], centroids[b + 1u], centroids[b + 2u], centroids[b + 3u]);
}

// Sums a 16-vector over the workgroup; every thread gets the total.
fn reduce16(li: u32, v: array<vec4<f32>, 4>) -> array<vec4<f32>, 4> {
    red[li] = v;
    workgroupBarrier();
    for (var stride = 128u; stride > 0u; stride >>= 1u) {
        if li < stride {
            for (var k = 0u; k < 4u; k++) {
                red[li][k] += red[li + stride][k];
            }
        }
        workgroupBarrier();
    }
    let total = red[0];
    workgroupBarrier();
    return total;
}

fn reduce1(li: u32, v: f32) -> f32 {
    red_scalar[li] = v;
    workgroupBarrier();
    for (var stride = 128u; stride > 0u; stride >>= 1u) {
        if li < stride {
            red_scalar[li] += red_scalar[li + stride];
        }
        workgroupBarrier();
    }
    let total = red_scalar[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(256, 1, 1)
fn normalize(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let s = sample_id(gid, nwg);
    if s >= params.num_samples {
        return;
    }
    let base = sample_pixels[s] * params.channels + params.offset;
    var n2 = 0.0;
    for (var c = 0u; c < D; c++) {
        let f = features[base + c];
        n2 += f * f;
    }
    let inv = 1.0 / (sqrt(n2) + 1e-6);
    for (var c = 0u; c < D; c++) {
        fhat[s * D + c] = features[base + c] * inv;
    }
}

@compute @workgroup_size(256, 1, 1)
fn centroids_and_temperatures(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let k = wid.x;
    let lo = cluster_offsets[k];
    let hi = cluster_offsets[k + 1u];
    var acc: array<vec4<f32>, 4>;
    for (var s = lo + li; s < hi; s += 256u) {
        let w = f32(sample_count[s]);
        for (var j = 0u; j < 4u; j++) {
            acc[j] += w * load4(s * D, j);
        }
    }
    let total = reduce16(li, acc);
    let n = f32(cluster_draws[k]);
    var u: array<vec4<f32>, 4>;
    for (var j = 0u; j < 4u; j++) {
        u[j] = total[j] / n;
    }
    var spread = 0.0;
    for (var s = lo + li; s < hi; s += 256u) {
        var d2 = 0.0;
        for (var j = 0u; j < 4u; j++) {
            let d = load4(s * D, j) - u[j];
            d2 += dot(d, d);
        }
        spread += f32(sample_count[s]) * sqrt(d2);
    }
    let spread_total = reduce1(li, spread);
    if li == 0u {
        for (var j = 0u; j < 4u; j++) {
            for (var c = 0u; c < 4u; c++) {
                centroids[k * D + 4u * j + c] = u[j][c];
            }
        }
        phi[k] = clamp(10.0 * spread_total / (n * log(n + 10.0)), 0.5, 1.0);
    }
}

@compute @workgroup_size(256, 1, 1)
fn logits(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let s = sample_id(gid, nwg);
    var loss = 0.0;
    if s < params.num_samples {
        var f: array<vec4<f32>, 4>;
        for (var j = 0u; j < 4u; j++) {
            f[j] = load4(s * D, j);
        }
        let own = sample_cluster[s];
        var sum = 0.0;
        var weighted: array<vec4<f32>, 4>;
        for (var k = 0u; k < params.num_clusters; k++) {
            var dotp = 0.0;
            for (var j = 0u; j < 4u; j++) {
                dotp += dot(f[j], centroid4(k, j));
            }
            let e = exp(dotp / phi[k]);
            sum += e;
            for (var j = 0u; j < 4u; j++) {
                weighted[j] += (e / phi[k]) * centroid4(k, j);
            }
        }
        var own_dot = 0.0;
        for (var j = 0u; j < 4u; j++) {
            own_dot += dot(f[j], centroid4(own, j));
        }
        let denom = sum + 1e-6;
        loss = f32(sample_count[s]) * (-own_dot / phi[own] + log(denom));
        sample_sum[s] = sum;
        let inv_k = 1.0 / f32(params.num_clusters);
        for (var j = 0u; j < 4u; j++) {
            let g = inv_k * (weighted[j] / denom - centroid4(own, j) / phi[own]);
            for (var c = 0u; c < 4u; c++) {
                sample_grad[s * D + 4u * j + c] = g[c];
            }
        }
    }
    let total = reduce1(li, loss);
    if li == 0u {
        partials[wid.x + wid.y * nwg.x] = total / f32(params.num_clusters);
    }
}

@compute @workgroup_size(256, 1, 1)
fn centroid_grad_kernel(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let k = wid.x;
    var u: array<vec4<f32>, 4>;
    for (var j = 0u; j < 4u; j++) {
        u[j] = centroid4(k, j);
    }
    let inv_phi = 1.0 / phi[k];
    var acc: array<vec4<f32>, 4>;
    for (var s = li; s < params.num_samples; s += 256u) {
        let f0 = load4(s * D, 0u);
        let f1 = load4(s * D, 1u);
        let f2 = load4(s * D, 2u);
        let f3 = load4(s * D, 3u);
        let dotp = dot(f0, u[0]) + dot(f1, u[1]) + dot(f2, u[2]) + dot(f3, u[3]);
        var w = exp(dotp * inv_phi) / (sample_sum[s] + 1e-6);
        w -= select(0.0, 1.0, sample_cluster[s] == k);
        w *= f32(sample_count[s]);
        acc[0] += w * f0;
        acc[1] += w * f1;
        acc[2] += w * f2;
        acc[3] += w * f3;
    }
    let total = reduce16(li, acc);
    if li == 0u {
        let scale = inv_phi / f32(params.num_clusters);
        for (var j = 0u; j < 4u; j++) {
            for (var c = 0u; c < 4u; c++) {
                centroid_grad[k * D + 4u * j + c] = scale * total[j][c];
            }
        }
    }
}

@compute @workgroup_size(256, 1, 1)
fn scatter(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let s = sample_id(gid, nwg);
    if s >= params.num_samples {
        return;
    }
    let k = sample_cluster[s];
    let n_k = f32(cluster_draws[k]);
    let draws = f32(sample_count[s]);
    let base = sample_pixels[s] * params.channels + params.offset;
    var n2 = 0.0;
    for (var c = 0u; c < D; c++) {
        let f = features[base + c];
        n2 += f * f;
    }
    let norm = sqrt(n2);
    let inv = 1.0 / (norm + 1e-6);
    // Norm regulariser: the mean over draws of (|F| - 1)^2.
    let reg = params.norm_weight * 2.0 * (norm - 1.0) / (max(norm, 1e-12) * params.total_draws);
    for (var c = 0u; c < D; c++) {
        let g_hat = sample_grad[s * D + c] + centroid_grad[k * D + c] / n_k;
        // Distinct pixels: no other sample adds here (atomic only for the bindings' type).
        add_v_extra(base + c, draws * (params.loss_weight * g_hat * inv + reg * features[base + c]));
    }
}
