// Object-level codebook (Unified-Lift Eq. 2, 5, 8) for one 16-channel level of a feature array
// (rendered pixels, or the Gaussians themselves for per-Gaussian ids).
// Entry points:
//  code_lse:        one thread per item: lse[n] = log Σ_k exp(F·c_k), argmax[n] = best code.
//  cost_partials:   one workgroup per chunk of ≤ 256 pixels of one mask (chunks[3·c] = mask,
//                   start, end into `pixels`): cost[c·L + k] = Σ_pixels P(k), the area-aware
//                   association of that chunk with every code (summed per mask on the CPU).
//  grad_partials:   one workgroup per chunk, with labels[mask] = its pseudo-label code and
//                   keep[pixel] the noisy-label filter: codebook gradient of the sparsity loss
//                   (cross-entropy / ln L) and the concentration loss |c_label − F/|F|| per chunk,
//                   as means over the kept[0] kept pixels,
//                   grad_part[(c·L + k)·16 + d]; loss_part[2c], [2c + 1] = the two loss sums.
//  grad_reduce:     one thread per codebook scalar: grad[k·16 + d] = Σ_chunks grad_part.
// Features are detached: these losses train only the codebook (released code).
// Layout: 256 threads per workgroup; per-item kernels use 2-D folded dispatch.

struct CodebookParams {
    count: u32,
    channels: u32,
    offset: u32,
    codes: u32,
    num_chunks: u32,
    // 1 = L1 concentration (paper), 0 = plain L2 norm (released)
    l1_concentration: u32,
    _pad0: u32,
    _pad1: u32,
    sparsity_scale: f32,
    concentration_scale: f32,
    _pad2: f32,
    _pad3: f32,
}

const D: u32 = 16u;
const CHUNK: u32 = 256u;

@group(0) @binding(0) var<uniform> params: CodebookParams;
@group(0) @binding(1) var<storage, read> features: array<f32>;
@group(0) @binding(2) var<storage, read> codebook: array<f32>;
@group(0) @binding(3) var<storage, read> pixels: array<u32>;
@group(0) @binding(4) var<storage, read> chunks: array<u32>;
@group(0) @binding(5) var<storage, read> labels: array<u32>;
@group(0) @binding(6) var<storage, read> keep: array<u32>;
@group(0) @binding(7) var<storage, read_write> lse: array<f32>;
@group(0) @binding(8) var<storage, read_write> argmax: array<u32>;
@group(0) @binding(9) var<storage, read_write> cost: array<f32>;
@group(0) @binding(10) var<storage, read_write> grad_part: array<f32>;
@group(0) @binding(11) var<storage, read_write> loss_part: array<f32>;
@group(0) @binding(12) var<storage, read_write> grad: array<f32>;
// Number of pixels the noisy-label filter kept (the losses are means over them).
@group(0) @binding(13) var<storage, read> kept: array<u32>;

var<workgroup> chunk_feat: array<array<vec4<f32>, 4>, CHUNK>;
var<workgroup> chunk_lse: array<f32, CHUNK>;
var<workgroup> chunk_keep: array<u32, CHUNK>;
var<workgroup> red: array<f32, 256>;

fn feature(n: u32) -> array<vec4<f32>, 4> {
    let b = n * params.channels + params.offset;
    var f: array<vec4<f32>, 4>;
    for (var j = 0u; j < 4u; j++) {
        f[j] = vec4<f32>(features[b + 4u * j], features[b + 4u * j + 1u], features[b + 4u * j + 2u], features[b + 4u * j + 3u]);
    }
    return f;
}

fn code(k: u32) -> array<vec4<f32>, 4> {
    let b = k * D;
    var c: array<vec4<f32>, 4>;
    for (var j = 0u; j < 4u; j++) {
        c[j] = vec4<f32>(codebook[b + 4u * j], codebook[b + 4u * j + 1u], codebook[b + 4u * j + 2u], codebook[b + 4u * j + 3u]);
    }
    return c;
}

fn dot16(a: array<vec4<f32>, 4>, b: array<vec4<f32>, 4>) -> f32 {
    return dot(a[0], b[0]) + dot(a[1], b[1]) + dot(a[2], b[2]) + dot(a[3], b[3]);
}

@compute @workgroup_size(256, 1, 1)
fn code_lse(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let n = gid.x + gid.y * nwg.x * 256u;
    if n >= params.count {
        return;
    }
    let f = feature(n);
    // One pass: running maximum with the sum rescaled whenever it grows.
    var best = -3.0e38;
    var best_k = 0u;
    var sum = 0.0;
    for (var k = 0u; k < params.codes; k++) {
        let z = dot16(f, code(k));
        if z > best {
            sum = sum * exp(best - z) + 1.0;
            best = z;
            best_k = k;
        } else {
            sum += exp(z - best);
        }
    }
    lse[n] = best + log(sum);
    argmax[n] = best_k;
}

// Stages a chunk's features, lse and keep flags; returns (mask, pixel count).
fn stage_chunk(c: u32, li: u32) -> vec2<u32> {
    let mask = chunks[3u * c];
    let start = chunks[3u * c + 1u];
    let len = chunks[3u * c + 2u] - start;
    if li < len {
        let p = pixels[start + li];
        chunk_feat[li] = feature(p);
        chunk_lse[li] = lse[p];
        chunk_keep[li] = keep[p];
    }
    workgroupBarrier();
    return vec2<u32>(mask, len);
}

@compute @workgroup_size(256, 1, 1)
fn cost_partials(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let c = wid.x;
    let info = stage_chunk(c, li);
    for (var k = li; k < params.codes; k += 256u) {
        let ck = code(k);
        var sum = 0.0;
        for (var i = 0u; i < info.y; i++) {
            sum += exp(dot16(chunk_feat[i], ck) - chunk_lse[i]);
        }
        cost[c * params.codes + k] = sum;
    }
}

fn reduce(li: u32, v: f32) -> f32 {
    red[li] = v;
    workgroupBarrier();
    for (var stride = 128u; stride > 0u; stride >>= 1u) {
        if li < stride {
            red[li] += red[li + stride];
        }
        workgroupBarrier();
    }
    let total = red[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(256, 1, 1)
fn grad_partials(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let c = wid.x;
    let info = stage_chunk(c, li);
    let label = labels[info.x];
    let inv_kept = 1.0 / f32(max(kept[0], 1u));
    let sparsity_scale = params.sparsity_scale * inv_kept;
    let concentration_scale = params.concentration_scale * inv_kept;
    var ce_sum = 0.0;
    var conc_sum = 0.0;
    for (var k = li; k < params.codes; k += 256u) {
        let ck = code(k);
        var g: array<vec4<f32>, 4>;
        for (var i = 0u; i < info.y; i++) {
            if chunk_keep[i] == 0u {
                continue;
            }
            let f = chunk_feat[i];
            let z = dot16(f, ck);
            var w = exp(z - chunk_lse[i]);
            if k == label {
                w -= 1.0;
                ce_sum += chunk_lse[i] - z;
                // Concentration: the label's code moves towards the normalised feature.
                let inv = 1.0 / (sqrt(dot16(f, f)) + 1e-6);
                var diff: array<vec4<f32>, 4>;
                for (var j = 0u; j < 4u; j++) {
                    diff[j] = ck[j] - f[j] * inv;
                }
                if params.l1_concentration == 1u {
                    var l1 = 0.0;
                    for (var j = 0u; j < 4u; j++) {
                        l1 += dot(abs(diff[j]), vec4<f32>(1.0));
                        g[j] += concentration_scale * sign(diff[j]);
                    }
                    conc_sum += l1;
                } else {
                    let len = sqrt(dot16(diff, diff));
                    conc_sum += len;
                    for (var j = 0u; j < 4u; j++) {
                        g[j] += concentration_scale * diff[j] / max(len, 1e-12);
                    }
                }
            }
            for (var j = 0u; j < 4u; j++) {
                g[j] += (sparsity_scale * w) * f[j];
            }
        }
        for (var j = 0u; j < 4u; j++) {
            for (var d = 0u; d < 4u; d++) {
                grad_part[(c * params.codes + k) * D + 4u * j + d] = g[j][d];
            }
        }
    }
    let ce = reduce(li, ce_sum);
    let conc = reduce(li, conc_sum);
    if li == 0u {
        loss_part[2u * c] = ce;
        loss_part[2u * c + 1u] = conc;
    }
}

@compute @workgroup_size(256, 1, 1)
fn grad_reduce(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if i >= params.codes * D {
        return;
    }
    var sum = 0.0;
    for (var c = 0u; c < params.num_chunks; c++) {
        sum += grad_part[c * params.codes * D + i];
    }
    grad[i] = sum;
}
