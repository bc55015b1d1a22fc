// Contrastive loss on rendered instance features (Unified-Lift Eq. 1, OmniSeg3D's released form)
// for one 16-channel level, on pixels sampled on the CPU with replacement and grouped by mask id
// (clusters with more than 20 draws; others are dropped before upload). Each distinct pixel is one
// sample with a count (sample_count[S]; cluster_draws[K] sums them): every term of a sample is
// weighted by its count, which equals the released loss over all draws.
// Entry points, in order:
//  normalize:      reads features[pixels·C] at sample_pixels; writes fhat[S·16] = F/(|F|+1e-6).
//  centroids:      one workgroup per cluster: centroids[K·16] = mean fhat over draws, phi[K].
//  logits:         four samples a thread: sample_sum[S] = Σ_k exp(fhat·u_k/φ_k),
//                  sample_grad[S·16] = d loss / d fhat through the logits, partials[wg] = Σ loss.
//  centroid_grad:  one workgroup per four clusters: centroid_grad[K·16] = d loss / d u_k.
//  scatter:        one thread per sample: adds loss_weight · d loss / d F (norm held constant)
//                  plus the norm regulariser's gradient into v_extra[pixels·C] (each pixel once).
// Layout: 256 threads per workgroup, but 64 in `logits` (a workgroup still covers 256 samples);
// per-sample kernels use 2-D folded dispatch. Blocking four samples (or clusters) a thread lets
// each centroid (or sample) read from memory serve four dot products: CPU drivers turn even
// uniform loads into gathers, so loads bound a one-pair-per-load loop; for the same reason the
// per-sample and per-cluster vectors are stored as vec4s (one gather per four floats). The
// cluster loop of `logits` ({{CLUSTER_LOOP}}, from `gpu::kernel::uniform_loop_wgsl`) loads a run
// of clusters one per lane and broadcasts them where the subgroup size is known.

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
@group(0) @binding(5) var<storage, read_write> fhat: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> centroids: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> phi: array<f32>;
@group(0) @binding(8) var<storage, read_write> sample_sum: array<f32>;
@group(0) @binding(9) var<storage, read_write> sample_grad: array<vec4<f32>>;
@group(0) @binding(10) var<storage, read_write> centroid_grad: array<vec4<f32>>;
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

fn sample_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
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
    for (var q = 0u; q < 4u; q++) {
        let c = base + 4u * q;
        fhat[4u * s + q] = vec4<f32>(features[c], features[c + 1u], features[c + 2u], features[c + 3u]) * inv;
    }
}

@compute @workgroup_size(256, 1, 1)
fn centroids_and_temperatures(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let k = wid.x;
    let lo = cluster_offsets[k];
    let hi = cluster_offsets[k + 1u];
    var acc = zero16();
    for (var s = lo + li; s < hi; s += 256u) {
        acc = fma16(acc, f32(sample_count[s]), fhat16(s));
    }
    let n = f32(cluster_draws[k]);
    let u = scale16(sum16(li, 256u, acc), 1.0 / n);
    var spread = 0.0;
    for (var s = lo + li; s < hi; s += 256u) {
        let d = sub16(fhat16(s), u);
        spread += f32(sample_count[s]) * sqrt(dot16(d, d));
    }
    let spread_total = sum1(li, 256u, spread);
    if li == 0u {
        centroids[4u * k] = u.a;
        centroids[4u * k + 1u] = u.b;
        centroids[4u * k + 2u] = u.c;
        centroids[4u * k + 3u] = u.d;
        phi[k] = clamp(10.0 * spread_total / (n * log(n + 10.0)), 0.5, 1.0);
    }
}

fn fhat16(s: u32) -> V16 {
    return V16(fhat[4u * s], fhat[4u * s + 1u], fhat[4u * s + 2u], fhat[4u * s + 3u]);
}

fn centroid16(k: u32) -> V16 {
    return V16(centroids[4u * k], centroids[4u * k + 1u], centroids[4u * k + 2u], centroids[4u * k + 3u]);
}

fn store_sample_grad(s: u32, g: V16) {
    sample_grad[4u * s] = g.a;
    sample_grad[4u * s + 1u] = g.b;
    sample_grad[4u * s + 2u] = g.c;
    sample_grad[4u * s + 3u] = g.d;
}

// Sample s's loss (its draws counted) and gradient w.r.t. fhat, from its Σ_k exp and Σ_k
// exp·u_k/φ_k; stored when s is a real sample, else 0.
fn finish_sample(s: u32, f: V16, sum: f32, weighted: V16) -> f32 {
    if s >= params.num_samples {
        return 0.0;
    }
    let own = sample_cluster[s];
    let u = centroid16(own);
    let inv_phi = 1.0 / phi[own];
    let denom = sum + 1e-6;
    sample_sum[s] = sum;
    let inv_k = 1.0 / f32(params.num_clusters);
    store_sample_grad(s, scale16(sub16(scale16(weighted, 1.0 / denom), scale16(u, inv_phi)), inv_k));
    return f32(sample_count[s]) * (-dot16(f, u) * inv_phi + log(denom));
}

// The sums of a thread's four samples in `logits`.
struct LogitSums {
    sum: vec4<f32>,
    w0: V16,
    w1: V16,
    w2: V16,
    w3: V16,
}

// Adds cluster centroid u (1/φ = inv_phi) to the sums of samples f0..f3; a cluster that is not
// `valid` (padding) adds nothing.
fn logit_cluster(acc: ptr<function, LogitSums>, f0: V16, f1: V16, f2: V16, f3: V16, u: V16, inv_phi: f32, valid: bool) {
    let e = exp(vec4<f32>(dot16(f0, u), dot16(f1, u), dot16(f2, u), dot16(f3, u)) * inv_phi) * f32(valid);
    (*acc).sum += e;
    let ew = e * inv_phi;
    (*acc).w0 = fma16((*acc).w0, ew.x, u);
    (*acc).w1 = fma16((*acc).w1, ew.y, u);
    (*acc).w2 = fma16((*acc).w2, ew.z, u);
    (*acc).w3 = fma16((*acc).w3, ew.w, u);
}

@compute @workgroup_size(64, 1, 1)
fn logits(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
//#if SUBGROUPS
    @builtin(subgroup_invocation_id) lane: u32,
//#endif
) {
    let first = 4u * (gid.x + gid.y * nwg.x * 64u);
    let last = params.num_samples - 1u;
    let f0 = fhat16(min(first, last));
    let f1 = fhat16(min(first + 1u, last));
    let f2 = fhat16(min(first + 2u, last));
    let f3 = fhat16(min(first + 3u, last));
    var acc = LogitSums(vec4<f32>(0.0), zero16(), zero16(), zero16(), zero16());
{{CLUSTER_LOOP}}
    var loss = finish_sample(first, f0, acc.sum.x, acc.w0);
    loss += finish_sample(first + 1u, f1, acc.sum.y, acc.w1);
    loss += finish_sample(first + 2u, f2, acc.sum.z, acc.w2);
    loss += finish_sample(first + 3u, f3, acc.sum.w, acc.w3);
    let total = sum1(li, 64u, loss);
    if li == 0u {
        partials[wid.x + wid.y * nwg.x] = total / f32(params.num_clusters);
    }
}

fn store_centroid_grad(k: u32, g: V16) {
    if k >= params.num_clusters {
        return;
    }
    centroid_grad[4u * k] = g.a;
    centroid_grad[4u * k + 1u] = g.b;
    centroid_grad[4u * k + 2u] = g.c;
    centroid_grad[4u * k + 3u] = g.d;
}

@compute @workgroup_size(256, 1, 1)
fn centroid_grad_kernel(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let k0 = 4u * wid.x;
    let ks = vec4<u32>(k0, k0 + 1u, k0 + 2u, k0 + 3u);
    let kc = min(ks, vec4<u32>(params.num_clusters - 1u));
    let u0 = centroid16(kc.x);
    let u1 = centroid16(kc.y);
    let u2 = centroid16(kc.z);
    let u3 = centroid16(kc.w);
    let inv_phi = 1.0 / vec4<f32>(phi[kc.x], phi[kc.y], phi[kc.z], phi[kc.w]);
    var a0 = zero16();
    var a1 = zero16();
    var a2 = zero16();
    var a3 = zero16();
    for (var s = li; s < params.num_samples; s += 256u) {
        let f = fhat16(s);
        let z = vec4<f32>(dot16(f, u0), dot16(f, u1), dot16(f, u2), dot16(f, u3)) * inv_phi;
        let own = select(vec4<f32>(0.0), vec4<f32>(1.0), vec4<u32>(sample_cluster[s]) == ks);
        let w = (exp(z) / (sample_sum[s] + 1e-6) - own) * f32(sample_count[s]);
        a0 = fma16(a0, w.x, f);
        a1 = fma16(a1, w.y, f);
        a2 = fma16(a2, w.z, f);
        a3 = fma16(a3, w.w, f);
    }
    let scale = inv_phi / f32(params.num_clusters);
    let t0 = sum16(li, 256u, a0);
    let t1 = sum16(li, 256u, a1);
    let t2 = sum16(li, 256u, a2);
    let t3 = sum16(li, 256u, a3);
    if li == 0u {
        store_centroid_grad(ks.x, scale16(t0, scale.x));
        store_centroid_grad(ks.y, scale16(t1, scale.y));
        store_centroid_grad(ks.z, scale16(t2, scale.z));
        store_centroid_grad(ks.w, scale16(t3, scale.w));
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
    for (var q = 0u; q < 4u; q++) {
        let g_hat = sample_grad[4u * s + q] + centroid_grad[4u * k + q] / n_k;
        for (var j = 0u; j < 4u; j++) {
            let c = base + 4u * q + j;
            // Distinct pixels: no other sample adds here (atomic only for the bindings' type).
            add_v_extra(c, draws * (params.loss_weight * g_hat[j] * inv + reg * features[c]));
        }
    }
}
