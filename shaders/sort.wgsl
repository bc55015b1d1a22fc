// Stable LSD radix sort of (u32 key, u32 value) pairs, one 4-bit digit per pass
// (digit = (key >> shift) & mask), reduce-then-scan with a fixed number G of workgroups.
// Each entry point is compiled alone (preprocessor flag COUNT, SCAN, SCATTER or COPY, plus
// optionally SUBGROUPS for scatter), so every entry point's bindings are numbered 0.. in the
// order the Rust side passes them.
//
// count   (flag COUNT), G workgroups of 256 threads:
//           reads  src_keys[n] as vec4s (workgroup g: keys [g*chunk, min((g+1)*chunk, n)) )
//           writes hist[digit * G + g] = number of keys of that digit in the chunk (16 * G).
//           Per-thread packed 16-bit counters (two vec4<u32> = 16 digits), then a raking
//           reduction in workgroup memory (chunk < 65536 keeps the 16-bit fields exact).
// scan    (flag SCAN), 1 workgroup of 256 threads:
//           reads/writes hist[16 * G] in place: exclusive prefix sum, so hist[d * G + g] becomes
//           the first output slot of digit d from workgroup g (digit-major order = stable).
//           Each thread scans a contiguous segment serially; segment sums are scanned in
//           workgroup memory (Hillis-Steele).
// scatter (flag SCATTER), G workgroups of 256 threads:
//           reads  src_keys[n], src_vals[n] as vec4s, hist[16 * G] (scanned)
//           writes dst_keys[n], dst_vals[n] (every key to its stable rank for this digit).
//           A workgroup walks its chunk in order in blocks of BLOCK = 2048 keys; the thread in
//           slot t owns the 8 consecutive keys t*8 .. t*8+7 of a block. Ranks inside a block come from an
//           exclusive scan of packed per-digit counters (16 digits x 16 bits in 8 words per
//           thread): raking in workgroup memory (3 barriers), or with flag SUBGROUPS
//           subgroupExclusiveAdd plus a scan of the subgroup totals (threads then take their
//           block slot in subgroup-major order; needs full subgroups of 4..128). The block is
//           then reordered by digit in workgroup memory (keys, then values, through the same
//           9 KiB array) so global writes are contiguous per digit. No atomics: the result is
//           deterministic and the same with or without SUBGROUPS.
// copy    (flag COPY), ceil(n / 256) threads in 256-wide workgroups, 2-D folded:
//           reads src_keys[n], src_vals[n]; writes dst_keys[n], dst_vals[n] (a plain copy, used
//           after an odd number of passes when the caller's buffers lack COPY_DST).

struct Params {
    n: u32,       // pairs to sort
    shift: u32,   // bit position of this pass's digit
    mask: u32,    // digit mask (15, or fewer bits in the last pass)
    groups: u32,  // G: workgroups of count / scatter
    chunk: u32,   // keys per workgroup, a multiple of BLOCK, < 65536
    entries: u32, // 16 * G, for scan
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;

const WG: u32 = 256u;
const K: u32 = 8u;          // keys per thread in a scatter block
const BLOCK: u32 = 2048u;   // WG * K
const INVALID: u32 = 0xFFFFFFFFu;

fn digit(key: u32) -> u32 {
    return (key >> P.shift) & P.mask;
}

// Packed counters: digits 0..7 live in `lo`, 8..15 in `hi`; digit d is the 16-bit field
// (d & 1) of component (d >> 1) & 3. inc(d) is the increment of `lo` for digit d;
// inc(d - 8u) (wrapping for d < 8) that of `hi`.
fn inc(d: u32) -> vec4<u32> {
    let one = 1u << ((d & 1u) * 16u);
    return select(vec4<u32>(0u), vec4<u32>(one), vec4<u32>(0u, 1u, 2u, 3u) == vec4<u32>(d >> 1u));
}

fn field(lo: vec4<u32>, hi: vec4<u32>, d: u32) -> u32 {
    // Selects rather than a dynamic component index, which some drivers spill to memory.
    let v = select(lo, hi, d >= 8u);
    let c = (d >> 1u) & 3u;
    let x = select(select(v.x, v.y, c == 1u), select(v.z, v.w, c == 3u), c >= 2u);
    return (x >> ((d & 1u) * 16u)) & 0xFFFFu;
}

// Per-thread packed counters in workgroup memory: word w (0..3 = lo, 4..7 = hi) of thread r at
// row(w, r). One padding word every 8 rows keeps the raking pattern (thread q of a word sums
// rows q*8 .. q*8+7) free of bank conflicts.
const ROWS: u32 = 288u; // WG + WG / 8

// Exclusive prefix over the 8 packed 16-bit fields of `t` (in digit order), plus `base`.
fn digit_starts(t: vec4<u32>, base: u32) -> vec4<u32> {
    let even = t & vec4<u32>(0xFFFFu);
    let pair = even + (t >> vec4<u32>(16u));
    let p = vec4<u32>(base, base + pair.x, base + pair.x + pair.y, base + pair.x + pair.y + pair.z);
    return p | ((p + even) << vec4<u32>(16u));
}

fn block_sum(t: vec4<u32>) -> u32 {
    let pair = (t & vec4<u32>(0xFFFFu)) + (t >> vec4<u32>(16u));
    return pair.x + pair.y + pair.z + pair.w;
}

fn row(w: u32, r: u32) -> u32 {
    return w * ROWS + r + (r >> 3u);
}

// Keys and values are read as vec4s (CPU drivers gather one word per lane and load, so this is
// a quarter of the loads); the caller binds whole vec4s (n rounded up to 4) and chunk starts are
// multiples of 4. Writes stay scalar: they scatter.

//#if COUNT
@group(0) @binding(1) var<storage, read> src_keys: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read_write> hist: array<u32>;

// Counts key k in the packed counters when `valid`.
fn count_key(lo: ptr<function, vec4<u32>>, hi: ptr<function, vec4<u32>>, k: u32, valid: bool) {
    let d = digit(k);
    *lo += select(vec4<u32>(0u), inc(d), valid);
    *hi += select(vec4<u32>(0u), inc(d - 8u), valid);
}

var<workgroup> red: array<u32, 2304>; // 8 * ROWS
var<workgroup> seg: array<u32, WG>;   // [w * 32 + q]: sum of rows q*8 .. q*8+7 of word w

@compute @workgroup_size(256, 1, 1)
fn count(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let g = wid.x;
    let start = g * P.chunk;
    let end = min(start + P.chunk, P.n);
    var lo = vec4<u32>(0u);
    var hi = vec4<u32>(0u);
    for (var v = start / 4u + lid; 4u * v < end; v += WG) {
        let k = src_keys[v];
        count_key(&lo, &hi, k.x, true);
        count_key(&lo, &hi, k.y, 4u * v + 1u < end);
        count_key(&lo, &hi, k.z, 4u * v + 2u < end);
        count_key(&lo, &hi, k.w, 4u * v + 3u < end);
    }
    for (var w = 0u; w < 4u; w++) {
        red[row(w, lid)] = lo[w];
        red[row(w + 4u, lid)] = hi[w];
    }
    workgroupBarrier();
    let w = lid >> 5u;
    let q = lid & 31u;
    var s = 0u;
    for (var i = 0u; i < 8u; i++) {
        s += red[row(w, q * 8u + i)];
    }
    seg[lid] = s;
    workgroupBarrier();
    if lid < 16u {
        var t = 0u;
        for (var i = 0u; i < 32u; i++) {
            t += seg[(lid >> 1u) * 32u + i];
        }
        hist[lid * P.groups + g] = (t >> ((lid & 1u) * 16u)) & 0xFFFFu;
    }
}
//#endif

//#if SCAN
@group(0) @binding(1) var<storage, read_write> hist: array<u32>;

var<workgroup> part: array<u32, WG>;

@compute @workgroup_size(256, 1, 1)
fn scan(@builtin(local_invocation_index) lid: u32) {
    let m = P.entries;
    let per = (m + WG - 1u) / WG;
    let b = min(lid * per, m);
    let e = min(b + per, m);
    var s = 0u;
    for (var i = b; i < e; i++) {
        s += hist[i];
    }
    part[lid] = s;
    var acc = s;
    for (var off = 1u; off < WG; off <<= 1u) {
        workgroupBarrier();
        var t = 0u;
        if lid >= off {
            t = part[lid - off];
        }
        workgroupBarrier();
        acc += t;
        part[lid] = acc;
    }
    var run = acc - s;
    for (var i = b; i < e; i++) {
        let v = hist[i];
        hist[i] = run;
        run += v;
    }
}
//#endif

//#if SCATTER
@group(0) @binding(1) var<storage, read> src_keys: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> src_vals: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read> hist: array<u32>;
@group(0) @binding(4) var<storage, read_write> dst_keys: array<u32>;
@group(0) @binding(5) var<storage, read_write> dst_vals: array<u32>;

// Packed per-thread counters (row(w, slot); not with SUBGROUPS), then the block's keys, then its
// values, in digit order.
var<workgroup> sh: array<u32, 2304>;    // 8 * ROWS >= BLOCK
var<workgroup> tot: array<u32, 8>;      // packed digit totals of the block
var<workgroup> sh_run: array<u32, 16>;  // next global slot of each digit for this workgroup
//#if SUBGROUPS
var<workgroup> sgt: array<u32, 512>;    // [s * 8 + w]: word w of subgroup s's counters, then scanned
//#else
var<workgroup> seg: array<u32, WG>;     // [w * 32 + q]: rows q*8 .. q*8+7 of word w, then scanned
//#endif

@compute @workgroup_size(256, 1, 1)
//#if SUBGROUPS
fn scatter(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(subgroup_invocation_id) sub_lane: u32,
    @builtin(subgroup_size) sub_size: u32,
    @builtin(subgroup_id) sub_id: u32,
    @builtin(num_subgroups) num_subs: u32,
) {
    // This thread's slot in block order is subgroup-major, so that subgroup scans follow the
    // key order whatever the driver's mapping of invocations to subgroups (full subgroups).
    let slot = sub_id * sub_size + sub_lane;
//#else
fn scatter(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let slot = lid;
//#endif
    let g = wid.x;
    let start = g * P.chunk;
    let end = min(start + P.chunk, P.n);
    if lid < 16u {
        sh_run[lid] = hist[lid * P.groups + g];
    }
    for (var base = start; base < end; base += BLOCK) {
        let count = min(BLOCK, end - base);
        var keys: array<u32, K>;
        var vals: array<u32, K>;
        // (digit << 16) | rank among this thread's earlier keys of the same digit; INVALID past n.
        var info: array<u32, K>;
        var lo = vec4<u32>(0u);
        var hi = vec4<u32>(0u);
        // This thread's 8 keys are two whole vec4s; past n the indices are clamped (and unused).
        let last = (P.n - 1u) / 4u;
        let v0 = min((base + slot * K) / 4u, last);
        let v1 = min(v0 + 1u, last);
        let keys_lo = src_keys[v0];
        let keys_hi = src_keys[v1];
        let vals_lo = src_vals[v0];
        let vals_hi = src_vals[v1];
        for (var j = 0u; j < K; j++) {
            let i = slot * K + j;
            info[j] = INVALID;
            if i < count {
                let k = select(keys_hi[j & 3u], keys_lo[j & 3u], j < 4u);
                let d = digit(k);
                keys[j] = k;
                vals[j] = select(vals_hi[j & 3u], vals_lo[j & 3u], j < 4u);
                info[j] = (d << 16u) | field(lo, hi, d);
                lo += inc(d);
                hi += inc(d - 8u);
            }
        }

        // Exclusive scan (ex_lo, ex_hi) of the packed counters over the slots, totals in tot.
//#if SUBGROUPS
        let sx_lo = subgroupExclusiveAdd(lo);
        let sx_hi = subgroupExclusiveAdd(hi);
        workgroupBarrier(); // the previous block is done with sh, sgt, tot
        if sub_lane == sub_size - 1u {
            let a_lo = sx_lo + lo;
            let a_hi = sx_hi + hi;
            for (var w = 0u; w < 4u; w++) {
                sgt[sub_id * 8u + w] = a_lo[w];
                sgt[sub_id * 8u + w + 4u] = a_hi[w];
            }
        }
        workgroupBarrier();
        if lid < 8u {
            var s = 0u;
            for (var q = 0u; q < num_subs; q++) {
                let v = sgt[q * 8u + lid];
                sgt[q * 8u + lid] = s;
                s += v;
            }
            tot[lid] = s;
        }
        workgroupBarrier();
        let o8 = sub_id * 8u;
        let ex_lo = sx_lo + vec4<u32>(sgt[o8], sgt[o8 + 1u], sgt[o8 + 2u], sgt[o8 + 3u]);
        let ex_hi = sx_hi + vec4<u32>(sgt[o8 + 4u], sgt[o8 + 5u], sgt[o8 + 6u], sgt[o8 + 7u]);
//#else
        // Raking: write, 256 threads scan 8 rows each, 8 threads scan the 32 segment sums.
        workgroupBarrier(); // the previous block is done with sh, seg, tot
        for (var w = 0u; w < 4u; w++) {
            sh[row(w, slot)] = lo[w];
            sh[row(w + 4u, slot)] = hi[w];
        }
        workgroupBarrier();
        {
            // Thread (w, q) scans rows q*8 .. q*8+7 of word w in place.
            let w = lid >> 5u;
            let q = lid & 31u;
            var s = 0u;
            for (var i = 0u; i < 8u; i++) {
                let a = row(w, q * 8u + i);
                s += sh[a];
                sh[a] = s;
            }
            seg[lid] = s;
        }
        workgroupBarrier();
        let in_lo = vec4<u32>(sh[row(0u, slot)], sh[row(1u, slot)], sh[row(2u, slot)], sh[row(3u, slot)]);
        let in_hi = vec4<u32>(sh[row(4u, slot)], sh[row(5u, slot)], sh[row(6u, slot)], sh[row(7u, slot)]);
        if lid < 8u {
            var s = 0u;
            for (var q = 0u; q < 32u; q++) {
                let v = seg[lid * 32u + q];
                seg[lid * 32u + q] = s;
                s += v;
            }
            tot[lid] = s;
        }
        workgroupBarrier();
        let sq = slot >> 3u;
        let ex_lo = in_lo - lo + vec4<u32>(seg[sq], seg[32u + sq], seg[64u + sq], seg[96u + sq]);
        let ex_hi = in_hi - hi + vec4<u32>(seg[128u + sq], seg[160u + sq], seg[192u + sq], seg[224u + sq]);
//#endif
        let t_lo = vec4<u32>(tot[0], tot[1], tot[2], tot[3]);
        let t_hi = vec4<u32>(tot[4], tot[5], tot[6], tot[7]);
        // First block-local slot of each digit, packed like the counters.
        let st_lo = digit_starts(t_lo, 0u);
        let st_hi = digit_starts(t_hi, block_sum(t_lo));

        // Reorder the block by digit in workgroup memory: keys first.
        var local_slot: array<u32, K>;
        for (var j = 0u; j < K; j++) {
            let inf = info[j];
            if inf != INVALID {
                let d = inf >> 16u;
                let p = field(st_lo, st_hi, d) + field(ex_lo, ex_hi, d) + (inf & 0xFFFFu);
                local_slot[j] = p;
                sh[p] = keys[j];
            }
        }
        workgroupBarrier();
        var dest: array<u32, K>;
        for (var j = 0u; j < K; j++) {
            let i = j * WG + lid;
            if i < count {
                let k = sh[i];
                let d = digit(k);
                let o = sh_run[d] + i - field(st_lo, st_hi, d);
                dest[j] = o;
                dst_keys[o] = k;
            }
        }
        workgroupBarrier();
        if lid < 16u {
            sh_run[lid] += field(t_lo, t_hi, lid);
        }
        // Then the values, through the same array.
        for (var j = 0u; j < K; j++) {
            if info[j] != INVALID {
                sh[local_slot[j]] = vals[j];
            }
        }
        workgroupBarrier();
        for (var j = 0u; j < K; j++) {
            let i = j * WG + lid;
            if i < count {
                dst_vals[dest[j]] = sh[i];
            }
        }
    }
}
//#endif

//#if COPY
@group(0) @binding(1) var<storage, read> src_keys: array<u32>;
@group(0) @binding(2) var<storage, read> src_vals: array<u32>;
@group(0) @binding(3) var<storage, read_write> dst_keys: array<u32>;
@group(0) @binding(4) var<storage, read_write> dst_vals: array<u32>;

@compute @workgroup_size(256, 1, 1)
fn copy(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i < P.n {
        dst_keys[i] = src_keys[i];
        dst_vals[i] = src_vals[i];
    }
}
//#endif
