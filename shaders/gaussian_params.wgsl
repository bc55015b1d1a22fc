// Per-Gaussian parameters as the projection kernels read them (not a kernel itself; prepended
// after common.wgsl to project.wgsl and project_backward.wgsl, which share bindings 1-6).
// Reads:  means[3N], log_scales[3N], quats[4N], opacity_logits[N], sh_dc[3N], sh_rest[45N], all
//         bound as arrays of vec4 (buffers are padded to whole vec4s plus one, see
//         gpu::kernel::storage_buffer). Writes nothing.
// Why vec4: CPU drivers gather one float per lane for each storage load whose address differs
// between lanes, so a Gaussian's 3 floats cost 2 loads (the two vec4s they lie in) instead of 3,
// and its 45 SH coefficients 12 instead of 45. The floats are then picked out by lane
// arithmetic: `component` / `shifted4` (lanes.wgsl, prepended before this file).

@group(0) @binding(1) var<storage, read> means: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> log_scales: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> quats: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> opacity_logits: array<f32>;
@group(0) @binding(5) var<storage, read> sh_dc: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> sh_rest: array<vec4<f32>>;

fn gaussian_mean(i: u32) -> vec3<f32> {
    let v = (3u * i) >> 2u;
    return triple(means[v], means[v + 1u], i);
}

fn gaussian_log_scale(i: u32) -> vec3<f32> {
    let v = (3u * i) >> 2u;
    return triple(log_scales[v], log_scales[v + 1u], i);
}

fn gaussian_sh_dc(i: u32) -> vec3<f32> {
    let v = (3u * i) >> 2u;
    return triple(sh_dc[v], sh_dc[v + 1u], i);
}

// The four rgb coefficients in twelve floats (three vec4s).
fn unpack4(a: vec4<f32>, b: vec4<f32>, c: vec4<f32>) -> array<vec3<f32>, 4> {
    return array<vec3<f32>, 4>(a.xyz, vec3<f32>(a.w, b.xy), vec3<f32>(b.zw, c.x), c.yzw);
}

// Stores the first n of four coefficients at coefs[at..] (at and n are constants at every call).
fn put(coefs: ptr<function, array<vec3<f32>, 15>>, at: u32, four: array<vec3<f32>, 4>, n: u32) {
    for (var k = 0u; k < n; k++) {
        (*coefs)[at + k] = four[k];
    }
}

// The SH coefficients of bands 1..degree of Gaussian i: coefficient k (1 ≤ k < 16) is
// coefs[k - 1] (rgb), and those of bands above `degree` are zero (never loaded).
fn gaussian_sh_rest(i: u32, degree: u32) -> array<vec3<f32>, 15> {
    var coefs: array<vec3<f32>, 15>;
    if degree == 0u {
        return coefs;
    }
    // The 45 floats start at lane r of vec4 v; shifted4(w_j, w_j+1, r) holds floats 4j .. 4j + 3.
    let v = (SH_REST * i) >> 2u;
    let r = (SH_REST * i) & 3u;
    let w0 = sh_rest[v];
    let w1 = sh_rest[v + 1u];
    let w2 = sh_rest[v + 2u];
    let s0 = shifted4(w0, w1, r);
    let s1 = shifted4(w1, w2, r);
    if degree == 1u {
        // Floats 0..8 (float 8 is lane r of w2).
        put(&coefs, 0u, unpack4(s0, s1, vec4<f32>(component(w2, r))), 3u);
        return coefs;
    }
    // Band 2: floats 9..23.
    let w3 = sh_rest[v + 3u];
    let w4 = sh_rest[v + 4u];
    let w5 = sh_rest[v + 5u];
    let w6 = sh_rest[v + 6u];
    put(&coefs, 0u, unpack4(s0, s1, shifted4(w2, w3, r)), 4u);
    put(&coefs, 4u, unpack4(shifted4(w3, w4, r), shifted4(w4, w5, r), shifted4(w5, w6, r)), 4u);
    if degree == 2u {
        return coefs;
    }
    // Band 3: floats 24..44 (float 44 is lane r of w11).
    let w7 = sh_rest[v + 7u];
    let w8 = sh_rest[v + 8u];
    let w9 = sh_rest[v + 9u];
    let w10 = sh_rest[v + 10u];
    let w11 = sh_rest[v + 11u];
    put(&coefs, 8u, unpack4(shifted4(w6, w7, r), shifted4(w7, w8, r), shifted4(w8, w9, r)), 4u);
    put(&coefs, 12u, unpack4(shifted4(w9, w10, r), shifted4(w10, w11, r), vec4<f32>(component(w11, r))), 3u);
    return coefs;
}

// Σ_k Y_k c_k over all 16 coefficients (those of unused bands are zero in both), with constant
// indices so that no private array is indexed per lane.
fn sh_colour(y: array<f32, 16>, dc: vec3<f32>, rest: array<vec3<f32>, 15>) -> vec3<f32> {
    var rgb = y[0] * dc;
    rgb += y[1] * rest[0] + y[2] * rest[1] + y[3] * rest[2];
    rgb += y[4] * rest[3] + y[5] * rest[4] + y[6] * rest[5] + y[7] * rest[6] + y[8] * rest[7];
    rgb += y[9] * rest[8] + y[10] * rest[9] + y[11] * rest[10] + y[12] * rest[11];
    rgb += y[13] * rest[12] + y[14] * rest[13] + y[15] * rest[14];
    return rgb;
}
