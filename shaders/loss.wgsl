// Photometric loss 0.8·L1 + 0.2·(1 − SSIM) (3DGS: 11x11 Gaussian window, σ = 1.5, zero padding)
// and its gradient with respect to the rendered image, in four separable passes. The scratch
// maps hold one vec4 per pixel and quantity (RGB, w unused): a tap loads its three channels at
// once, where CPU drivers would gather one float per lane and channel.
//  ssim_h:  reads pred, target [3·pixels]; writes maps5[5·pixels] = horizontal blur of x, y, x²,
//           y², xy.
//  ssim_v:  reads maps5; writes coef3[3·pixels] = per-pixel dSSIM/d(μx, σx², σxy) scaled by
//           d loss / d SSIM, and partials[4·wg + 1] = Σ SSIM of the workgroup.
//  grad_h:  reads coef3; writes maps3[3·pixels] = horizontal blur of coef3.
//  grad_v:  reads maps3, pred, target; writes v_pred [3·pixels] and partials[4·wg + 0] = Σ|x−y|,
//           partials[4·wg + 2] = Σ(x−y)².
// Layout: one thread per pixel (all three channels), 256 per workgroup, 2-D folded dispatch;
// each workgroup sums its partials with sum1 (workgroup_sums.wgsl, prepended).

struct LossParams {
    width: u32,
    height: u32,
    pixels: u32,
    _pad: u32,
    // weight of the D-SSIM term, 1 / (3·pixels), unused, unused
    ssim_weight: f32,
    inv_count: f32,
    _pad1: f32,
    _pad2: f32,
}

const WINDOW: array<f32, 11> = array<f32, 11>({{GAUSS}});
const C1: f32 = 0.0001;
const C2: f32 = 0.0009;

@group(0) @binding(0) var<uniform> params: LossParams;
@group(0) @binding(1) var<storage, read> pred: array<f32>;
@group(0) @binding(2) var<storage, read> target_rgb: array<f32>;
@group(0) @binding(3) var<storage, read_write> maps5: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> coef3: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> maps3: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> v_pred: array<f32>;
@group(0) @binding(7) var<storage, read_write> partials: array<f32>;

fn wg_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + wid.y * nwg.x;
}

fn pred_at(pix: u32) -> vec3<f32> {
    return vec3<f32>(pred[3u * pix], pred[3u * pix + 1u], pred[3u * pix + 2u]);
}

fn target_at(pix: u32) -> vec3<f32> {
    return vec3<f32>(target_rgb[3u * pix], target_rgb[3u * pix + 1u], target_rgb[3u * pix + 2u]);
}

@compute @workgroup_size(256, 1, 1)
fn ssim_h(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let pix = linear_id(gid, nwg);
    if pix >= params.pixels {
        return;
    }
    let w = params.width;
    let n = params.pixels;
    let px = i32(pix % w);
    let row = pix - pix % w;
    var m = array<vec3<f32>, 5>(vec3(0.0), vec3(0.0), vec3(0.0), vec3(0.0), vec3(0.0));
    for (var k = 0; k < 11; k++) {
        let x = px + k - 5;
        if x >= 0 && x < i32(w) {
            let q = row + u32(x);
            let a = pred_at(q);
            let b = target_at(q);
            let g = WINDOW[k];
            m[0] += g * a;
            m[1] += g * b;
            m[2] += g * a * a;
            m[3] += g * b * b;
            m[4] += g * a * b;
        }
    }
    for (var j = 0u; j < 5u; j++) {
        maps5[j * n + pix] = vec4<f32>(m[j], 0.0);
    }
}

@compute @workgroup_size(256, 1, 1)
fn ssim_v(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let pix = linear_id(gid, nwg);
    let w = params.width;
    let h = params.height;
    let n = params.pixels;
    var ssim_sum = 0.0;
    if pix < params.pixels {
        let py = i32(pix / w);
        let px = pix % w;
        let dl_ds = -params.ssim_weight * params.inv_count;
        var m = array<vec3<f32>, 5>(vec3(0.0), vec3(0.0), vec3(0.0), vec3(0.0), vec3(0.0));
        for (var k = 0; k < 11; k++) {
            let y = py + k - 5;
            if y >= 0 && y < i32(h) {
                let q = u32(y) * w + px;
                let g = WINDOW[k];
                for (var j = 0u; j < 5u; j++) {
                    m[j] += g * maps5[j * n + q].xyz;
                }
            }
        }
        let mu_x = m[0];
        let mu_y = m[1];
        let sxx = m[2] - mu_x * mu_x;
        let syy = m[3] - mu_y * mu_y;
        let sxy = m[4] - mu_x * mu_y;
        let a1 = 2.0 * mu_x * mu_y + C1;
        let a2 = 2.0 * sxy + C2;
        let b1 = mu_x * mu_x + mu_y * mu_y + C1;
        let b2 = sxx + syy + C2;
        let s = (a1 * a2) / (b1 * b2);
        ssim_sum = s.x + s.y + s.z;
        let ds_dmux = 2.0 * mu_y * a2 / (b1 * b2) - s * 2.0 * mu_x / b1;
        let ds_dsxx = -s / b2;
        let ds_dsxy = 2.0 * a1 / (b1 * b2);
        // d S / d x_p = Σ_q w(q-p) [A(q) + 2 B(q) x_p + C(q) y_p]
        coef3[pix] = vec4<f32>(dl_ds * (ds_dmux - 2.0 * mu_x * ds_dsxx - mu_y * ds_dsxy), 0.0);
        coef3[n + pix] = vec4<f32>(dl_ds * ds_dsxx, 0.0);
        coef3[2u * n + pix] = vec4<f32>(dl_ds * ds_dsxy, 0.0);
    }
    let total = sum1(li, 256u, ssim_sum);
    if li == 0u {
        partials[4u * wg_index(wid, nwg) + 1u] = total;
    }
}

@compute @workgroup_size(256, 1, 1)
fn grad_h(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let pix = linear_id(gid, nwg);
    if pix >= params.pixels {
        return;
    }
    let w = params.width;
    let n = params.pixels;
    let px = i32(pix % w);
    let row = pix - pix % w;
    var m = array<vec4<f32>, 3>(vec4(0.0), vec4(0.0), vec4(0.0));
    for (var k = 0; k < 11; k++) {
        let x = px + k - 5;
        if x >= 0 && x < i32(w) {
            let q = row + u32(x);
            let g = WINDOW[k];
            for (var j = 0u; j < 3u; j++) {
                m[j] += g * coef3[j * n + q];
            }
        }
    }
    for (var j = 0u; j < 3u; j++) {
        maps3[j * n + pix] = m[j];
    }
}

@compute @workgroup_size(256, 1, 1)
fn grad_v(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let pix = linear_id(gid, nwg);
    let w = params.width;
    let h = params.height;
    let n = params.pixels;
    var l1_sum = 0.0;
    var se_sum = 0.0;
    if pix < params.pixels {
        let py = i32(pix / w);
        let px = pix % w;
        let l1_weight = (1.0 - params.ssim_weight) * params.inv_count;
        var m = array<vec3<f32>, 3>(vec3(0.0), vec3(0.0), vec3(0.0));
        for (var k = 0; k < 11; k++) {
            let y = py + k - 5;
            if y >= 0 && y < i32(h) {
                let q = u32(y) * w + px;
                let g = WINDOW[k];
                for (var j = 0u; j < 3u; j++) {
                    m[j] += g * maps3[j * n + q].xyz;
                }
            }
        }
        let x = pred_at(pix);
        let y = target_at(pix);
        let diff = x - y;
        let ad = abs(diff);
        l1_sum = ad.x + ad.y + ad.z;
        se_sum = dot(diff, diff);
        let v = l1_weight * sign(diff) + m[0] + 2.0 * x * m[1] + y * m[2];
        v_pred[3u * pix] = v.x;
        v_pred[3u * pix + 1u] = v.y;
        v_pred[3u * pix + 2u] = v.z;
    }
    let l1_total = sum1(li, 256u, l1_sum);
    let se_total = sum1(li, 256u, se_sum);
    if li == 0u {
        let o = 4u * wg_index(wid, nwg);
        partials[o] = l1_total;
        partials[o + 2u] = se_total;
    }
}
