// 16-d vectors (one instance-feature level) as four named vec4, with the few operations the
// segmentation kernels and the viewer's display pass need (not a kernel itself). Prepended to
// codebook.wgsl, contrastive.wgsl, filter.wgsl and loss.wgsl (with workgroup_sums.wgsl after
// it) and to present.wgsl. Reads and writes nothing; no entry points.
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
