// Exclusive prefix sum of u32 (wrapping), reduce-then-scan with a fixed number G of workgroups.
// Each entry point is compiled alone (preprocessor flag REDUCE, SCAN_SUMS or DOWNSWEEP, plus
// INPLACE for a downsweep whose input is its output), so every entry point's bindings are
// numbered 0.. in the order the Rust side passes them.
//
// reduce    (flag REDUCE), G workgroups of 256 threads:
//             reads  input[n] (workgroup g: [g*chunk, min((g+1)*chunk, n)) )
//             writes sums[g] = sum of the chunk. Strided per-thread sums, raking reduction.
// scan_sums (flag SCAN_SUMS), 1 workgroup of 256 threads:
//             reads/writes sums[G] in place (exclusive scan); writes total[0] = grand total.
//             Each thread scans a contiguous segment serially; segment sums are scanned in
//             workgroup memory (raking: 32 threads x 8, then one thread x 32).
// downsweep (flag DOWNSWEEP), G workgroups of 256 threads:
//             reads  input[n] (output[n] itself with INPLACE), sums[G] (scanned)
//             writes output[i] = sums[g] + input[chunk start .. i).
//             A workgroup walks its chunk in blocks of BLOCK = 2048 values: coalesced loads into
//             workgroup memory (padded against bank conflicts), thread t scans the 8 consecutive
//             values t*8 .. t*8+7 serially, the 256 thread sums are scanned in workgroup memory,
//             then coalesced stores.

struct Params {
    n: u32,      // values
    groups: u32, // G
    chunk: u32,  // values per workgroup, a multiple of BLOCK
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;

const WG: u32 = 256u;
const K: u32 = 8u;
const BLOCK: u32 = 2048u; // WG * K

// Per-thread values (one padding word every 8, against bank conflicts), then the 32 sums of
// 8 consecutive threads and the workgroup total.
var<workgroup> part: array<u32, 288>; // WG + WG / 8
var<workgroup> seg: array<u32, 33>;

fn pad8(i: u32) -> u32 {
    return i + (i >> 3u);
}

// Exclusive scan of `x` over the workgroup's threads in local_invocation_index order (raking,
// 3 barriers; uniform control flow only). The total is in seg[32] on return.
fn workgroup_exclusive(lid: u32, x: u32) -> u32 {
    part[pad8(lid)] = x;
    workgroupBarrier();
    if lid < 32u {
        var s = 0u;
        for (var i = 0u; i < 8u; i++) {
            let a = pad8(lid * 8u + i);
            s += part[a];
            part[a] = s;
        }
        seg[lid] = s;
    }
    workgroupBarrier();
    if lid == 0u {
        var s = 0u;
        for (var q = 0u; q < 32u; q++) {
            let v = seg[q];
            seg[q] = s;
            s += v;
        }
        seg[32] = s;
    }
    workgroupBarrier();
    return part[pad8(lid)] - x + seg[lid >> 3u];
}

//#if REDUCE
@group(0) @binding(1) var<storage, read> input: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;

@compute @workgroup_size(256, 1, 1)
fn reduce(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let g = wid.x;
    let start = g * P.chunk;
    let end = min(start + P.chunk, P.n);
    var s = 0u;
    for (var i = start + lid; i < end; i += WG) {
        s += input[i];
    }
    workgroup_exclusive(lid, s);
    if lid == 0u {
        sums[g] = seg[32];
    }
}
//#endif

//#if SCAN_SUMS
@group(0) @binding(1) var<storage, read_write> sums: array<u32>;
@group(0) @binding(2) var<storage, read_write> total: array<u32>;

@compute @workgroup_size(256, 1, 1)
fn scan_sums(@builtin(local_invocation_index) lid: u32) {
    let m = P.groups;
    let per = (m + WG - 1u) / WG;
    let b = min(lid * per, m);
    let e = min(b + per, m);
    var s = 0u;
    for (var i = b; i < e; i++) {
        s += sums[i];
    }
    var run = workgroup_exclusive(lid, s);
    for (var i = b; i < e; i++) {
        let v = sums[i];
        sums[i] = run;
        run += v;
    }
    if lid == 0u {
        total[0] = seg[32];
    }
}
//#endif

//#if DOWNSWEEP
@group(0) @binding(1) var<storage, read> sums: array<u32>;
@group(0) @binding(2) var<storage, read_write> output: array<u32>;
//#if INPLACE
fn load(i: u32) -> u32 {
    return output[i];
}
//#else
@group(0) @binding(3) var<storage, read> input: array<u32>;
fn load(i: u32) -> u32 {
    return input[i];
}
//#endif

// One block, one padding word every 32 so that both the coalesced (j * WG + t) and the
// per-thread (t * K + j) access patterns avoid bank conflicts.
var<workgroup> stage: array<u32, 2112>; // BLOCK + BLOCK / 32

fn pad(i: u32) -> u32 {
    return i + (i >> 5u);
}

@compute @workgroup_size(256, 1, 1)
fn downsweep(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let g = wid.x;
    let start = g * P.chunk;
    let end = min(start + P.chunk, P.n);
    var run = sums[g];
    for (var base = start; base < end; base += BLOCK) {
        let count = min(BLOCK, end - base);
        workgroupBarrier(); // the previous block is done with stage and part
        for (var j = 0u; j < K; j++) {
            let i = j * WG + lid;
            var x = 0u;
            if i < count {
                x = load(base + i);
            }
            stage[pad(i)] = x;
        }
        workgroupBarrier();
        var ex: array<u32, K>;
        var s = 0u;
        for (var j = 0u; j < K; j++) {
            ex[j] = s;
            s += stage[pad(lid * K + j)];
        }
        let offset = run + workgroup_exclusive(lid, s);
        for (var j = 0u; j < K; j++) {
            stage[pad(lid * K + j)] = offset + ex[j];
        }
        run += seg[32];
        workgroupBarrier();
        for (var j = 0u; j < K; j++) {
            let i = j * WG + lid;
            if i < count {
                output[base + i] = stage[pad(i)];
            }
        }
    }
}
//#endif
