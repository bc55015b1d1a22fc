// 16-d vectors (one instance-feature level) as four named vec4, with the few operations the
// segmentation kernels need, and workgroup sums of them and of single floats. Prepended to
// codebook.wgsl, contrastive.wgsl, filter.wgsl and loss.wgsl (which sums floats only).
// Reads and writes only its own workgroup arrays (sum16, sum1); no entry points.
// Why a struct and not array<f32, 16>: CPU drivers (lavapipe) turn loop-indexed private arrays
// into per-lane memory gathers; named fields stay in registers.

struct V16 {
    a: vec4<f32>,
    b: vec4<f32>,
    c: vec4<f32>,
    d: vec4<f32>,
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

// x + s·y
fn fma16(x: V16, s: f32, y: V16) -> V16 {
    return V16(x.a + s * y.a, x.b + s * y.b, x.c + s * y.c, x.d + s * y.d);
}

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
