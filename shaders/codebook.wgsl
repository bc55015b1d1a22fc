// Object-level codebook (Unified-Lift Eq. 2, 5, 8) for one 16-channel level of a feature array
// (rendered pixels, or the Gaussians themselves for per-Gaussian ids).
// Pixels are grouped by mask id and cut into chunks of ≤ 256 pixels of one mask
// (chunks[3·c] = mask, start, end into `pixels`); keep[pixel] is the noisy-label filter's verdict
// and kept[0] the number kept (the losses are means over kept pixels).
// Entry points, in order within a step:
//  code_lse:     one thread per item: lse[n] = log Σ_k exp(F·c_k), argmax[n] = best code
//                (per-Gaussian ids and any lone argmax). Here the codebook carries one flag per
//                code after its values (1 = left out of the argmax: a code training never used).
//  associate:    one workgroup per chunk, before the assignment: lse/argmax of its pixels, then per
//                code k (a thread each): cost[c·L + k] = Σ_pixels P(k) (the area-aware association,
//                summed per mask on the CPU) and grad_part[(c·L + k)·16 + d] = Σ_kept P(k)·F_d,
//                the label-free half of the sparsity gradient. Every (pixel, code) logit is
//                computed twice here and never again.
//  label_terms:  one workgroup per chunk, after the assignment (labels[mask] = its code), a thread
//                per pixel: chunk_terms[c·32 + d] = Σ_kept F_d, [c·32 + 16 + d] = Σ_kept the
//                concentration direction; loss_part[4c..] = (Σ cross-entropy, Σ concentration,
//                #kept pixels whose argmax differs from the label); mismatches[0] += that count.
//  feature_grad: (only when codebook gradients reach the features) one thread per grouped pixel:
//                adds the codebook losses' gradient w.r.t. F to v_extra (each pixel is in one chunk,
//                so no atomics). Sparsity obeys the same skip rule as grad_reduce.
//  grad_reduce:  one thread per codebook scalar: grad[k·16 + d] from grad_part and chunk_terms.
//                The sparsity term is skipped when no kept pixel's argmax differs from its
//                label (released rule).
// Layout: 256 threads per workgroup (1-D); per-item kernels use 2-D folded dispatch.
// 16-d vectors live in a struct of four vec4 (never a loop-indexed private array: lavapipe turns
// those into memory gathers).

struct CodebookParams {
    count: u32,
    channels: u32,
    offset: u32,
    codes: u32,
    num_chunks: u32,
    // 1 = L1 concentration (paper), 0 = plain L2 norm (released)
    l1_concentration: u32,
    // 1 = skip the sparsity term when every kept argmax already equals its label (released)
    skip_agreeing: u32,
    _pad1: u32,
    sparsity_scale: f32,
    concentration_scale: f32,
    _pad2: f32,
    _pad3: f32,
}

struct V16 {
    a: vec4<f32>,
    b: vec4<f32>,
    c: vec4<f32>,
    d: vec4<f32>,
}

const CHUNK: u32 = 256u;

@group(0) @binding(0) var<uniform> params: CodebookParams;
@group(0) @binding(1) var<storage, read> features: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> codebook: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> pixels: array<u32>;
@group(0) @binding(4) var<storage, read> chunks: array<u32>;
@group(0) @binding(5) var<storage, read> labels: array<u32>;
@group(0) @binding(6) var<storage, read> keep: array<u32>;
@group(0) @binding(7) var<storage, read_write> lse: array<f32>;
@group(0) @binding(8) var<storage, read_write> argmax: array<u32>;
@group(0) @binding(9) var<storage, read_write> cost: array<f32>;
@group(0) @binding(10) var<storage, read_write> grad_part: array<vec4<f32>>;
@group(0) @binding(11) var<storage, read_write> loss_part: array<f32>;
@group(0) @binding(12) var<storage, read_write> grad: array<f32>;
@group(0) @binding(13) var<storage, read> kept: array<u32>;
@group(0) @binding(14) var<storage, read_write> chunk_terms: array<f32>;
@group(0) @binding(15) var<storage, read_write> mismatches: array<atomic<u32>>;
// d loss / d F per pixel (only written with FEATURE_GRAD; each pixel belongs to one chunk).
@group(0) @binding(16) var<storage, read_write> v_extra: array<vec4<f32>>;

var<workgroup> chunk_feat: array<V16, CHUNK>;
var<workgroup> chunk_lse: array<f32, CHUNK>;
var<workgroup> chunk_keep: array<u32, CHUNK>;
// label_terms reduces its 16-d sums in chunk_feat (free by then) and its scalars here.
var<workgroup> red_s: array<vec4<f32>, CHUNK>;
var<workgroup> red_max: array<f32, CHUNK>;

// max_k |c_k|, computed by the whole workgroup (call from uniform control flow).
fn max_code_norm(li: u32) -> f32 {
    var m = 0.0;
    for (var k = li; k < params.codes; k += CHUNK) {
        let c = code(k);
        m = max(m, dot16(c, c));
    }
    red_max[li] = m;
    workgroupBarrier();
    for (var stride = 128u; stride > 0u; stride >>= 1u) {
        if li < stride {
            red_max[li] = max(red_max[li], red_max[li + stride]);
        }
        workgroupBarrier();
    }
    return sqrt(red_max[0]);
}

fn feature(n: u32) -> V16 {
    let b = (n * params.channels + params.offset) / 4u;
    return V16(features[b], features[b + 1u], features[b + 2u], features[b + 3u]);
}

fn code(k: u32) -> V16 {
    let b = 4u * k;
    return V16(codebook[b], codebook[b + 1u], codebook[b + 2u], codebook[b + 3u]);
}

// The flag after the values (only `code_lse`'s codebook has them).
fn excluded(k: u32) -> bool {
    return codebook[4u * params.codes + k / 4u][k % 4u] > 0.5;
}

fn dot16(x: V16, y: V16) -> f32 {
    return dot(x.a, y.a) + dot(x.b, y.b) + dot(x.c, y.c) + dot(x.d, y.d);
}

fn scale16(x: V16, s: f32) -> V16 {
    return V16(x.a * s, x.b * s, x.c * s, x.d * s);
}

fn add16(x: V16, y: V16) -> V16 {
    return V16(x.a + y.a, x.b + y.b, x.c + y.c, x.d + y.d);
}

fn sub16(x: V16, y: V16) -> V16 {
    return V16(x.a - y.a, x.b - y.b, x.c - y.c, x.d - y.d);
}

fn zero16() -> V16 {
    return V16(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));
}

struct Lse {
    value: f32,
    best: u32,
}

// (log Σ_k exp(F·c_k), argmax). Fast path: one exp per code, shifted by the Cauchy–Schwarz bound
// |F|·max_k |c_k| ≥ every logit (never overflows). If that bound is so loose that the sum
// underflows, a second pass with a running maximum (rescaled sum) gives the exact value.
fn log_sum_exp(f: V16, max_code_norm: f32, skip_excluded: bool) -> Lse {
    let bound = sqrt(dot16(f, f)) * max_code_norm;
    var best = -3.0e38;
    var best_k = 0u;
    var sum = 0.0;
    for (var k = 0u; k < params.codes; k++) {
        let z = dot16(f, code(k));
        sum += exp(z - bound);
        if z > best && !(skip_excluded && excluded(k)) {
            best = z;
            best_k = k;
        }
    }
    if sum > 1e-30 {
        return Lse(bound + log(sum), best_k);
    }
    sum = 0.0;
    for (var k = 0u; k < params.codes; k++) {
        sum += exp(dot16(f, code(k)) - best);
    }
    return Lse(best + log(sum), best_k);
}

@compute @workgroup_size(256, 1, 1)
fn code_lse(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let n = gid.x + gid.y * nwg.x * 256u;
    let norm = max_code_norm(li);
    if n >= params.count {
        return;
    }
    let r = log_sum_exp(feature(n), norm, true);
    lse[n] = r.value;
    argmax[n] = r.best;
}

@compute @workgroup_size(256, 1, 1)
fn associate(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let c = wid.x;
    let start = chunks[3u * c + 1u];
    let len = chunks[3u * c + 2u] - start;
    let norm = max_code_norm(li);
    if li < len {
        let p = pixels[start + li];
        let f = feature(p);
        let r = log_sum_exp(f, norm, false);
        lse[p] = r.value;
        argmax[p] = r.best;
        chunk_feat[li] = f;
        chunk_lse[li] = r.value;
        chunk_keep[li] = keep[p];
    }
    workgroupBarrier();
    for (var k = li; k < params.codes; k += CHUNK) {
        let ck = code(k);
        var sum = 0.0;
        var g = zero16();
        for (var i = 0u; i < len; i++) {
            let f = chunk_feat[i];
            let prob = exp(dot16(f, ck) - chunk_lse[i]);
            sum += prob;
            if chunk_keep[i] != 0u {
                g = add16(g, scale16(f, prob));
            }
        }
        cost[c * params.codes + k] = sum;
        let o = 4u * (c * params.codes + k);
        grad_part[o] = g.a;
        grad_part[o + 1u] = g.b;
        grad_part[o + 2u] = g.c;
        grad_part[o + 3u] = g.d;
    }
}

fn write16(base: u32, v: V16) {
    chunk_terms[base] = v.a.x;
    chunk_terms[base + 1u] = v.a.y;
    chunk_terms[base + 2u] = v.a.z;
    chunk_terms[base + 3u] = v.a.w;
    chunk_terms[base + 4u] = v.b.x;
    chunk_terms[base + 5u] = v.b.y;
    chunk_terms[base + 6u] = v.b.z;
    chunk_terms[base + 7u] = v.b.w;
    chunk_terms[base + 8u] = v.c.x;
    chunk_terms[base + 9u] = v.c.y;
    chunk_terms[base + 10u] = v.c.z;
    chunk_terms[base + 11u] = v.c.w;
    chunk_terms[base + 12u] = v.d.x;
    chunk_terms[base + 13u] = v.d.y;
    chunk_terms[base + 14u] = v.d.z;
    chunk_terms[base + 15u] = v.d.w;
}

@compute @workgroup_size(256, 1, 1)
fn label_terms(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let c = wid.x;
    let start = chunks[3u * c + 1u];
    let len = chunks[3u * c + 2u] - start;
    let label = labels[chunks[3u * c]];
    let inv_kept = 1.0 / f32(max(kept[0], 1u));
    var fsum = zero16();
    var dir = zero16();
    var s = vec4<f32>(0.0);
    if li < len {
        let p = pixels[start + li];
        if keep[p] != 0u {
            let f = feature(p);
            let cl = code(label);
            let inv_norm = 1.0 / (sqrt(dot16(f, f)) + 1e-6);
            let diff = sub16(cl, scale16(f, inv_norm));
            var dist = 0.0;
            if params.l1_concentration == 1u {
                let one = vec4<f32>(1.0);
                dist = dot(abs(diff.a), one) + dot(abs(diff.b), one) + dot(abs(diff.c), one) + dot(abs(diff.d), one);
                dir = V16(sign(diff.a), sign(diff.b), sign(diff.c), sign(diff.d));
            } else {
                dist = sqrt(dot16(diff, diff));
                dir = scale16(diff, 1.0 / max(dist, 1e-12));
            }
            fsum = f;
            s = vec4<f32>(lse[p] - dot16(f, cl), dist, f32(argmax[p] != label), 0.0);
        }
    }
    chunk_feat[li] = fsum;
    red_s[li] = s;
    workgroupBarrier();
    // The concentration direction shares chunk_feat in a second round, after the first is consumed.
    for (var stride = 128u; stride > 0u; stride >>= 1u) {
        if li < stride {
            chunk_feat[li] = add16(chunk_feat[li], chunk_feat[li + stride]);
            red_s[li] += red_s[li + stride];
        }
        workgroupBarrier();
    }
    if li == 0u {
        write16(32u * c, chunk_feat[0]);
        let t = red_s[0];
        loss_part[4u * c] = t.x;
        loss_part[4u * c + 1u] = t.y;
        loss_part[4u * c + 2u] = t.z;
        loss_part[4u * c + 3u] = 0.0;
        atomicAdd(&mismatches[0], u32(t.z + 0.5));
    }
    workgroupBarrier();
    chunk_feat[li] = dir;
    workgroupBarrier();
    for (var stride = 128u; stride > 0u; stride >>= 1u) {
        if li < stride {
            chunk_feat[li] = add16(chunk_feat[li], chunk_feat[li + stride]);
        }
        workgroupBarrier();
    }
    if li == 0u {
        write16(32u * c + 16u, chunk_feat[0]);
    }
}

@compute @workgroup_size(256, 1, 1)
fn grad_reduce(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if i >= params.codes * 16u {
        return;
    }
    let k = i / 16u;
    let d = i % 16u;
    let inv_kept = 1.0 / f32(max(kept[0], 1u));
    var sparsity_on = 1.0;
    if params.skip_agreeing == 1u && atomicLoad(&mismatches[0]) == 0u {
        sparsity_on = 0.0;
    }
    var expected = 0.0;
    var labelled = 0.0;
    var concentration = 0.0;
    for (var c = 0u; c < params.num_chunks; c++) {
        let v = grad_part[(c * params.codes + k) * 4u + d / 4u];
        expected += v[d % 4u];
        if labels[chunks[3u * c]] == k {
            labelled += chunk_terms[32u * c + d];
            concentration += chunk_terms[32u * c + 16u + d];
        }
    }
    grad[i] = inv_kept * (sparsity_on * params.sparsity_scale * (expected - labelled) + params.concentration_scale * concentration);
}

@compute @workgroup_size(256, 1, 1)
fn feature_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if i >= params.count {
        return;
    }
    let p = pixels[i];
    if keep[p] == 0u {
        return;
    }
    let label = labels[pixel_mask(i)];
    let inv_kept = 1.0 / f32(max(kept[0], 1u));
    var sparsity_on = 1.0;
    if params.skip_agreeing == 1u && atomicLoad(&mismatches[0]) == 0u {
        sparsity_on = 0.0;
    }
    let f = feature(p);
    let cl = code(label);
    let inv_norm = 1.0 / (sqrt(dot16(f, f)) + 1e-6);
    let diff = sub16(cl, scale16(f, inv_norm));
    var dir: V16;
    if params.l1_concentration == 1u {
        dir = V16(sign(diff.a), sign(diff.b), sign(diff.c), sign(diff.d));
    } else {
        dir = scale16(diff, 1.0 / max(sqrt(dot16(diff, diff)), 1e-12));
    }
    // Sparsity: (Σ_k P_k c_k − c_label) · scale. Concentration: −dir / |F| (the norm held
    // constant, as in the contrastive loss).
    var expected = zero16();
    let l = lse[p];
    for (var k = 0u; k < params.codes; k++) {
        let ck = code(k);
        expected = add16(expected, scale16(ck, exp(dot16(f, ck) - l)));
    }
    let g = add16(scale16(sub16(expected, cl), sparsity_on * params.sparsity_scale * inv_kept), scale16(dir, -params.concentration_scale * inv_kept * inv_norm));
    let o = (p * params.channels + params.offset) / 4u;
    v_extra[o] += g.a;
    v_extra[o + 1u] += g.b;
    v_extra[o + 2u] += g.c;
    v_extra[o + 3u] += g.d;
}

// The mask index of grouped pixel i: the chunk containing it, by binary search over chunk starts.
fn pixel_mask(i: u32) -> u32 {
    var lo = 0u;
    var hi = params.num_chunks;
    while hi - lo > 1u {
        let mid = (lo + hi) / 2u;
        if chunks[3u * mid + 1u] <= i {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    return chunks[3u * lo];
}
