// Adam step for one parameter group (torch.optim.Adam semantics, bias-corrected), behind a
// finiteness guard so that no NaN or infinity ever reaches a parameter.
// Entry points:
//  check_finite: reads grads[n]; sets guard[0] = 1 if any is NaN or ±inf. Runs over every
//                group's gradient before any adam_step of the iteration.
//  adam_step:    reads params (lr, betas, eps, bias corrections, count), grads[n], guard[0];
//                writes values[n], m[n], v[n] in place, unless guard[0] != 0 (the whole step is
//                skipped; the trainer reads guard[0] back with the loss and reports it).
// Layout: one thread per scalar, 256 per workgroup, 2-D folded dispatch.

struct AdamParams {
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    // 1 − beta1^t, 1 − beta2^t
    bias1: f32,
    bias2: f32,
    count: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: AdamParams;
@group(0) @binding(1) var<storage, read> grads: array<f32>;
@group(0) @binding(2) var<storage, read_write> values: array<f32>;
@group(0) @binding(3) var<storage, read_write> m: array<f32>;
@group(0) @binding(4) var<storage, read_write> v: array<f32>;
@group(0) @binding(5) var<storage, read_write> guard: array<atomic<u32>>;

@compute @workgroup_size(256, 1, 1)
fn check_finite(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if i >= params.count {
        return;
    }
    // Exponent bits all set: NaN or infinity (WGSL has no isnan, and fast-math may fold x != x).
    if (bitcast<u32>(grads[i]) & 0x7f800000u) == 0x7f800000u {
        atomicOr(&guard[0], 1u);
    }
}

@compute @workgroup_size(256, 1, 1)
fn adam_step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if i >= params.count || atomicLoad(&guard[0]) != 0u {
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
