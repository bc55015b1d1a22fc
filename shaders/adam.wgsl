// Adam step for one parameter group (torch.optim.Adam semantics, bias-corrected), behind a
// finiteness guard so that no NaN or infinity ever reaches a parameter.
// Built twice: with VEC4 every element is four scalars (the group's whole vec4s; CPU drivers
// load a lane's four contiguous floats at once instead of gathering one float per lane, about
// twice as fast on lavapipe), without it one scalar (the group's last count % 4 scalars).
// Elements first..count of the bindings are updated; or, for a row-prefix job (row_vec4s > 0,
// VEC4 only), elements e < count stand for vec4 e % row_vec4s of the row e / row_vec4s of
// row_floats floats (rows start mid-vec4): the SH bands of the active degree, a prefix of each
// Gaussian's 45 coefficients. The vec4s around a prefix hold floats of unused bands, whose
// gradients and moments are zero, so the step leaves them exactly as they are.
// Entry points:
//  check_finite: reads grads[n]; sets guard[0] = 1 if any is NaN or ±inf. Runs over every
//                group's gradient before any adam_step of the iteration.
//  adam_step:    reads params (lr, betas, eps, bias corrections, count), grads[n], guard[0];
//                writes values[n], m[n], v[n] in place, unless guard[0] != 0 (the whole step is
//                skipped; the trainer reads guard[0] back with the loss and reports it).
// Layout: one thread per element, 256 per workgroup, 2-D folded dispatch.

struct AdamParams {
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    // 1 − beta1^t, 1 − beta2^t
    bias1: f32,
    bias2: f32,
    // elements [first, count) of the bindings
    count: u32,
    first: u32,
    // row-prefix jobs: floats per row, vec4s of each row (0 = a contiguous job)
    row_floats: u32,
    row_vec4s: u32,
    _pad0: u32,
    _pad1: u32,
}

//#if VEC4
alias Elem = vec4<f32>;
fn non_finite(x: Elem) -> bool {
    return any((bitcast<vec4<u32>>(x) & vec4(0x7f800000u)) == vec4(0x7f800000u));
}
//#else
alias Elem = f32;
fn non_finite(x: Elem) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) == 0x7f800000u;
}
//#endif

@group(0) @binding(0) var<uniform> params: AdamParams;
@group(0) @binding(1) var<storage, read> grads: array<Elem>;
@group(0) @binding(2) var<storage, read_write> values: array<Elem>;
@group(0) @binding(3) var<storage, read_write> m: array<Elem>;
@group(0) @binding(4) var<storage, read_write> v: array<Elem>;
@group(0) @binding(5) var<storage, read_write> guard: array<atomic<u32>>;

// The binding index of this thread's element, or 0xffffffff past the job.
fn element(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    let e = params.first + gid.x + gid.y * nwg.x * 256u;
    if e >= params.count {
        return 0xffffffffu;
    }
    if params.row_vec4s == 0u {
        return e;
    }
    let row = e / params.row_vec4s;
    return (row * params.row_floats) / 4u + e % params.row_vec4s;
}

@compute @workgroup_size(256, 1, 1)
fn check_finite(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = element(gid, nwg);
    if i == 0xffffffffu {
        return;
    }
    // Exponent bits all set: NaN or infinity (WGSL has no isnan, and fast-math may fold x != x).
    if non_finite(grads[i]) {
        atomicOr(&guard[0], 1u);
    }
}

@compute @workgroup_size(256, 1, 1)
fn adam_step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = element(gid, nwg);
    if i == 0xffffffffu || atomicLoad(&guard[0]) != 0u {
        return;
    }
    let g = grads[i];
    let m_new = params.beta1 * m[i] + (1.0 - params.beta1) * g;
    let v_new = params.beta2 * v[i] + (1.0 - params.beta2) * g * g;
    m[i] = m_new;
    v[i] = v_new;
    let m_hat = m_new / params.bias1;
    let v_hat = v_new / params.bias2;
    values[i] -= params.lr * m_hat / (sqrt(v_hat) + params.eps);
}
