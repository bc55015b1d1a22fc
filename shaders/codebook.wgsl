// Object-level codebook (Unified-Lift Eq. 2, 5, 8) for one 16-channel level of a feature array
// (rendered pixels, or the Gaussians themselves for per-Gaussian ids).
// Pixels are grouped by mask id and cut into chunks of ≤ 256 pixels of one mask
// (chunks[3·c] = mask, start, end into `pixels`). Per-pixel values (keep, lse, argmax) are in
// grouped order: index i stands for image pixel pixels[i]. keep[i] is the noisy-label filter's
// verdict and kept[0] the number kept (the losses are means over kept pixels).
// Entry points, in order within a step:
//  code_lse:     eight items a thread: lse[n] = log Σ_k exp(F·c_k), argmax[n] = best code
//                (per-Gaussian ids and any lone argmax). Here the codebook carries one flag per
//                code after its values (1 = left out of the argmax: a code training never used).
//  pixel_lse:    the same for the grouped pixels (lse[i], argmax[i]), before `associate`.
//  associate:    one workgroup per chunk, before the assignment, four codes a thread:
//                cost[c·L + k] = Σ_pixels P(k) (the area-aware association, summed per mask on
//                the CPU) and grad_part[(c·L + k)·16 + d] = Σ_kept P(k)·F_d, the label-free half
//                of the sparsity gradient. Every (pixel, code) logit is computed twice (here and
//                in pixel_lse) and never again.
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
// Layout: code_lse and pixel_lse run 32 threads per workgroup (eight items each: a workgroup
// covers 256 items), associate 64, the others 256; per-item kernels use 2-D folded dispatch.
// The loops every lane walks together (codes in the lse passes, pixels in associate) are
// generated: {{LSE_CODES}} and {{ASSOCIATE_PIXELS}}, by `gpu::kernel::uniform_loop_wgsl`, which
// with one known subgroup size loads a run of items one per lane and broadcasts them.
// 16-d vectors are V16 (vec16.wgsl, prepended, then workgroup_sums.wgsl).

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

// max_k |c_k|, computed by the whole workgroup of `wg` threads (a power of two ≤ CHUNK; call
// from uniform control flow).
fn max_code_norm(li: u32, wg: u32) -> f32 {
    var m = 0.0;
    for (var k = li; k < params.codes; k += wg) {
        let c = code(k);
        m = max(m, dot16(c, c));
    }
    red_max[li] = m;
    workgroupBarrier();
    for (var stride = wg / 2u; stride > 0u; stride >>= 1u) {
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

// Items (pixels or Gaussians) per thread in the per-item passes, and their workgroup size: each
// code read from memory serves ITEMS logits (CPU drivers turn even uniform loads into gathers,
// so the loads, not the arithmetic, bound a one-item-per-thread loop).
const ITEMS: u32 = 8u;
const ITEM_WG: u32 = 32u;
// Codes per thread in `associate` (64 threads cover 256 codes per round): each pixel feature read
// from workgroup memory serves CODES_PER_THREAD logits.
const CODES_PER_THREAD: u32 = 4u;
const ASSOC_WG: u32 = 64u;

struct Items {
    f0: V16,
    f1: V16,
    f2: V16,
    f3: V16,
    f4: V16,
    f5: V16,
    f6: V16,
    f7: V16,
}

struct Lse8 {
    value: array<vec4<f32>, 2>,
    best: array<vec4<u32>, 2>,
}

fn logits_lo(x: Items, c: V16) -> vec4<f32> {
    return vec4<f32>(dot16(x.f0, c), dot16(x.f1, c), dot16(x.f2, c), dot16(x.f3, c));
}

fn logits_hi(x: Items, c: V16) -> vec4<f32> {
    return vec4<f32>(dot16(x.f4, c), dot16(x.f5, c), dot16(x.f6, c), dot16(x.f7, c));
}

// The running sums and argmax of `log_sum_exp8`'s first pass.
struct LseRun {
    sum_lo: vec4<f32>,
    sum_hi: vec4<f32>,
    best_lo: vec4<f32>,
    best_hi: vec4<f32>,
    k_lo: vec4<u32>,
    k_hi: vec4<u32>,
}

// Adds code c (index k) to the run: a code that is not `valid` (past the last) adds nothing, an
// `excluded` one takes no part in the argmax.
fn lse_code(run: ptr<function, LseRun>, x: Items, c: V16, k: u32, valid: bool, excluded: bool, bound_lo: vec4<f32>, bound_hi: vec4<f32>) {
    let z_lo = logits_lo(x, c);
    let z_hi = logits_hi(x, c);
    let w = f32(valid);
    (*run).sum_lo += w * exp(z_lo - bound_lo);
    (*run).sum_hi += w * exp(z_hi - bound_hi);
    let eligible = vec4<bool>(valid && !excluded);
    let b_lo = (z_lo > (*run).best_lo) & eligible;
    let b_hi = (z_hi > (*run).best_hi) & eligible;
    (*run).best_lo = select((*run).best_lo, z_lo, b_lo);
    (*run).best_hi = select((*run).best_hi, z_hi, b_hi);
    (*run).k_lo = select((*run).k_lo, vec4<u32>(k), b_lo);
    (*run).k_hi = select((*run).k_hi, vec4<u32>(k), b_hi);
}

// (log Σ_k exp(F·c_k), argmax) of eight items (two vec4 of four). Fast path: one exp per code,
// shifted by the Cauchy–Schwarz bound |F|·max_k |c_k| ≥ every logit (never overflows). Where that
// bound is so loose that the sum underflows, a second pass with a running maximum (rescaled sum)
// gives the exact value. With `skip_excluded`, flagged codes take no part in the argmax.
fn log_sum_exp8(x: Items, max_code_norm: f32, skip_excluded: bool, lane: u32) -> Lse8 {
    let bound_lo = sqrt(vec4<f32>(dot16(x.f0, x.f0), dot16(x.f1, x.f1), dot16(x.f2, x.f2), dot16(x.f3, x.f3))) * max_code_norm;
    let bound_hi = sqrt(vec4<f32>(dot16(x.f4, x.f4), dot16(x.f5, x.f5), dot16(x.f6, x.f6), dot16(x.f7, x.f7))) * max_code_norm;
    var run = LseRun(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(-3.0e38), vec4<f32>(-3.0e38), vec4<u32>(0u), vec4<u32>(0u));
{{LSE_CODES}}
    let sum_lo = run.sum_lo;
    let sum_hi = run.sum_hi;
    var r: Lse8;
    r.value[0] = bound_lo + log(sum_lo);
    r.value[1] = bound_hi + log(sum_hi);
    r.best[0] = run.k_lo;
    r.best[1] = run.k_hi;
    if all(sum_lo > vec4<f32>(1e-30)) && all(sum_hi > vec4<f32>(1e-30)) {
        return r;
    }
    var top_lo = vec4<f32>(-3.0e38);
    var top_hi = vec4<f32>(-3.0e38);
    var res_lo = vec4<f32>(0.0);
    var res_hi = vec4<f32>(0.0);
    for (var k = 0u; k < params.codes; k++) {
        let c = code(k);
        let z_lo = logits_lo(x, c);
        let z_hi = logits_hi(x, c);
        let n_lo = max(top_lo, z_lo);
        let n_hi = max(top_hi, z_hi);
        res_lo = res_lo * exp(top_lo - n_lo) + exp(z_lo - n_lo);
        res_hi = res_hi * exp(top_hi - n_hi) + exp(z_hi - n_hi);
        top_lo = n_lo;
        top_hi = n_hi;
    }
    r.value[0] = select(top_lo + log(res_lo), r.value[0], sum_lo > vec4<f32>(1e-30));
    r.value[1] = select(top_hi + log(res_hi), r.value[1], sum_hi > vec4<f32>(1e-30));
    return r;
}

// The row of item n: feature row n (code_lse) or grouped pixel pixels[n] (pixel_lse), clamped to
// the last item (a clamped item's results are not stored).
fn item_row(n: u32, grouped: bool) -> u32 {
    let m = min(n, params.count - 1u);
    if grouped {
        return pixels[m];
    }
    return m;
}

fn items(first: u32, grouped: bool) -> Items {
    return Items(feature(item_row(first, grouped)), feature(item_row(first + 1u, grouped)), feature(item_row(first + 2u, grouped)), feature(item_row(first + 3u, grouped)),
                 feature(item_row(first + 4u, grouped)), feature(item_row(first + 5u, grouped)), feature(item_row(first + 6u, grouped)), feature(item_row(first + 7u, grouped)));
}

fn store_lse(first: u32, r: Lse8) {
    for (var j = 0u; j < ITEMS; j++) {
        if first + j < params.count {
            lse[first + j] = r.value[j / 4u][j % 4u];
            argmax[first + j] = r.best[j / 4u][j % 4u];
        }
    }
}

// The per-item pass: feature rows with excluded codes left out of the argmax (code_lse), or the
// grouped pixels over every code (pixel_lse). Call from the entry point (max_code_norm has
// barriers).
// The invocation ids of the per-item passes (the lane index only with subgroups).
struct ItemInvocation {
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
//#if SUBGROUPS
    @builtin(subgroup_invocation_id) lane: u32,
//#endif
}

// Threads past the last item run too (their items clamped, nothing stored): the code loop's
// broadcasts need every lane.
fn lse_pass(inv: ItemInvocation, grouped: bool) {
    let first = ITEMS * (inv.gid.x + inv.gid.y * inv.nwg.x * ITEM_WG);
    let norm = max_code_norm(inv.li, ITEM_WG);
//#if SUBGROUPS
    let lane = inv.lane;
//#else
    let lane = 0u;
//#endif
    store_lse(first, log_sum_exp8(items(first, grouped), norm, !grouped, lane));
}

@compute @workgroup_size(32, 1, 1)
fn code_lse(inv: ItemInvocation) {
    lse_pass(inv, false);
}

// lse[i], argmax[i] of the grouped pixels (i indexes `pixels`, like keep).
@compute @workgroup_size(32, 1, 1)
fn pixel_lse(inv: ItemInvocation) {
    lse_pass(inv, true);
}

fn store_association(c: u32, k: u32, sum: f32, g: V16) {
    if k >= params.codes {
        return;
    }
    cost[c * params.codes + k] = sum;
    let o = 4u * (c * params.codes + k);
    grad_part[o] = g.a;
    grad_part[o + 1u] = g.b;
    grad_part[o + 2u] = g.c;
    grad_part[o + 3u] = g.d;
}

// One pixel's share of a thread's four codes in `associate`.
struct AssocSums {
    sum: vec4<f32>,
    g0: V16,
    g1: V16,
    g2: V16,
    g3: V16,
}

// Adds pixel feature f (log-sum-exp lse, filter verdict keep = 0 or 1) to the sums of codes
// c0..c3. keep is a multiply, not a branch (CPU drivers run if-bodies regardless).
fn associate_pixel(acc: ptr<function, AssocSums>, f: V16, lse: f32, keep: f32, c0: V16, c1: V16, c2: V16, c3: V16) {
    let prob = exp(vec4<f32>(dot16(f, c0), dot16(f, c1), dot16(f, c2), dot16(f, c3)) - lse);
    (*acc).sum += prob;
    let kept_prob = prob * keep;
    (*acc).g0 = add16((*acc).g0, scale16(f, kept_prob.x));
    (*acc).g1 = add16((*acc).g1, scale16(f, kept_prob.y));
    (*acc).g2 = add16((*acc).g2, scale16(f, kept_prob.z));
    (*acc).g3 = add16((*acc).g3, scale16(f, kept_prob.w));
}

@compute @workgroup_size(64, 1, 1)
fn associate(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
//#if SUBGROUPS
    @builtin(subgroup_invocation_id) lane: u32,
//#endif
) {
    let c = wid.x;
    let start = chunks[3u * c + 1u];
    let len = chunks[3u * c + 2u] - start;
    for (var j = li; j < len; j += ASSOC_WG) {
        chunk_feat[j] = feature(pixels[start + j]);
        chunk_lse[j] = lse[start + j];
        chunk_keep[j] = keep[start + j];
    }
    workgroupBarrier();
    let last = params.codes - 1u;
    // Every thread runs every round (codes past the last are clamped and not stored), so the
    // pixel loop stays subgroup-uniform for its broadcasts.
    let per_round = CODES_PER_THREAD * ASSOC_WG;
    let rounds = (params.codes + per_round - 1u) / per_round;
    for (var r = 0u; r < rounds; r++) {
        let k = CODES_PER_THREAD * li + per_round * r;
        let c0 = code(min(k, last));
        let c1 = code(min(k + 1u, last));
        let c2 = code(min(k + 2u, last));
        let c3 = code(min(k + 3u, last));
        var acc = AssocSums(vec4<f32>(0.0), zero16(), zero16(), zero16(), zero16());
{{ASSOCIATE_PIXELS}}
        store_association(c, k, acc.sum.x, acc.g0);
        store_association(c, k + 1u, acc.sum.y, acc.g1);
        store_association(c, k + 2u, acc.sum.z, acc.g2);
        store_association(c, k + 3u, acc.sum.w, acc.g3);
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
        let i = start + li;
        let p = pixels[i];
        if keep[i] != 0u {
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
            s = vec4<f32>(lse[i] - dot16(f, cl), dist, f32(argmax[i] != label), 0.0);
        }
    }
    let first = chunk_sums(li, fsum, s, true);
    if li == 0u {
        write16(32u * c, first.f);
        let t = first.s;
        loss_part[4u * c] = t.x;
        loss_part[4u * c + 1u] = t.y;
        loss_part[4u * c + 2u] = t.z;
        loss_part[4u * c + 3u] = 0.0;
        atomicAdd(&mismatches[0], u32(t.z + 0.5));
    }
    // The concentration direction shares chunk_feat in a second round, after the first is consumed.
    workgroupBarrier();
    let second = chunk_sums(li, dir, vec4<f32>(0.0), false);
    if li == 0u {
        write16(32u * c + 16u, second.f);
    }
}

struct ChunkSums {
    f: V16,
    s: vec4<f32>,
}

// label_terms' sums of f (and, with `with_scores`, s) over its 256 threads, valid in thread 0. Two
// levels of 16 (3 barriers where a tree takes 9; see sum16 in workgroup_sums.wgsl) in chunk_feat and
// red_s, which the kernel already has: sum16's own scratch would not fit beside them. The first
// 16 threads sum a row each and write the row sums back; thread 0 adds those. Call from uniform
// control flow, after every thread's last read of chunk_feat / red_s.
fn chunk_sums(li: u32, f: V16, s: vec4<f32>, with_scores: bool) -> ChunkSums {
    chunk_feat[li] = f;
    if with_scores {
        red_s[li] = s;
    }
    workgroupBarrier();
    var row = ChunkSums(zero16(), vec4<f32>(0.0));
    if li < 16u {
        for (var k = 0u; k < 16u; k++) {
            row.f = add16(row.f, chunk_feat[16u * li + k]);
            if with_scores {
                row.s += red_s[16u * li + k];
            }
        }
    }
    workgroupBarrier();
    if li < 16u {
        chunk_feat[li] = row.f;
        if with_scores {
            red_s[li] = row.s;
        }
    }
    workgroupBarrier();
    var total = ChunkSums(zero16(), vec4<f32>(0.0));
    if li == 0u {
        for (var r = 0u; r < 16u; r++) {
            total.f = add16(total.f, chunk_feat[r]);
            if with_scores {
                total.s += red_s[r];
            }
        }
    }
    return total;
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
    if keep[i] == 0u {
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
    let l = lse[i];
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
