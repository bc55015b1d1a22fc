// Workgroup sums of V16 vectors and of single floats (not a kernel itself; prepended after
// vec16.wgsl to codebook.wgsl, contrastive.wgsl, filter.wgsl and loss.wgsl).
// Reads and writes only its own workgroup arrays (sum16_*, sum1_*); no entry points.

var<workgroup> sum16_scratch: array<V16, 256>;
var<workgroup> sum16_rows: array<V16, 16>;
var<workgroup> sum1_scratch: array<f32, 256>;
var<workgroup> sum1_rows: array<f32, 16>;

// Rows of the two-level workgroup sums: `wg` threads' values as wg / len rows of len ≤ 16.
fn row_len(wg: u32) -> u32 {
    return min(wg, 16u);
}

// Sums v over a workgroup of `wg` threads (a power of two ≤ 256); every thread gets the total.
// Two levels (the first threads each sum a row of 16, then every thread the row sums) take 2
// barriers where a tree takes 9: CPU drivers switch between all of a workgroup's SIMD batches at
// every barrier. Call from uniform control flow; back-to-back calls are safe (the next call's
// first barrier waits until every thread has read this call's rows).
fn sum16(li: u32, wg: u32, v: V16) -> V16 {
    sum16_scratch[li] = v;
    workgroupBarrier();
    let len = row_len(wg);
    if li < wg / len {
        var row = zero16();
        for (var k = 0u; k < len; k++) {
            row = add16(row, sum16_scratch[li * len + k]);
        }
        sum16_rows[li] = row;
    }
    workgroupBarrier();
    var total = zero16();
    for (var r = 0u; r < wg / len; r++) {
        total = add16(total, sum16_rows[r]);
    }
    return total;
}

// The same for one float.
fn sum1(li: u32, wg: u32, v: f32) -> f32 {
    sum1_scratch[li] = v;
    workgroupBarrier();
    let len = row_len(wg);
    if li < wg / len {
        var row = 0.0;
        for (var k = 0u; k < len; k++) {
            row += sum1_scratch[li * len + k];
        }
        sum1_rows[li] = row;
    }
    workgroupBarrier();
    var total = 0.0;
    for (var r = 0u; r < wg / len; r++) {
        total += sum1_rows[r];
    }
    return total;
}
