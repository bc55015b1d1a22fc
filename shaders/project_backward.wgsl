// Backward of the projection: from per-Gaussian 2-D gradients to parameter gradients.
// Reads:  uniforms, means, log_scales, quats, opacity_logits, sh_dc, sh_rest, splats,
//         grad2d[9N] (from rasterize_backward; read as vec4s like the parameters).
// Writes: g_means[3N], g_log_scales[3N], g_quats[4N], g_opacity[N], g_sh_dc[3N], g_sh_rest[45N]
//         of visible Gaussians, and of g_sh_rest only the bands of the active degree (the caller
//         clears these buffers first, so culled Gaussians and unused bands stay zero without a
//         store per lane), and densification statistics: grad_accum[N]
//         += |d loss / d NDC mean|, grad_count[N] += 1 and max_radius[N] for visible Gaussians.
// Layout: one thread per Gaussian, 256 per workgroup, 2-D folded dispatch.

@group(0) @binding(0) var<storage, read> u: RenderUniforms;
// Bindings 1-6 (the parameters) are declared in gaussian_params.wgsl.
@group(0) @binding(7) var<storage, read> splats: array<Splat2D>;
@group(0) @binding(8) var<storage, read> grad2d: array<vec4<f32>>;
@group(0) @binding(9) var<storage, read_write> g_means: array<f32>;
@group(0) @binding(10) var<storage, read_write> g_log_scales: array<f32>;
@group(0) @binding(11) var<storage, read_write> g_quats: array<vec4<f32>>;
@group(0) @binding(12) var<storage, read_write> g_opacity: array<f32>;
@group(0) @binding(13) var<storage, read_write> g_sh_dc: array<f32>;
@group(0) @binding(14) var<storage, read_write> g_sh_rest: array<f32>;
@group(0) @binding(15) var<storage, read_write> grad_accum: array<f32>;
@group(0) @binding(16) var<storage, read_write> grad_count: array<f32>;
@group(0) @binding(17) var<storage, read_write> max_radius: array<f32>;

// d/d(direction) of sum_k w_k Y_k(d), direction components treated as independent.
fn sh_direction_grad(d: vec3<f32>, degree: u32, w: array<f32, 16>) -> vec3<f32> {
    var g = vec3<f32>(0.0);
    if degree >= 1u {
        g += vec3<f32>(-SH_C1 * w[3], -SH_C1 * w[1], SH_C1 * w[2]);
    }
    if degree >= 2u {
        let x = d.x; let y = d.y; let z = d.z;
        g += SH_C2_0 * w[4] * vec3<f32>(y, x, 0.0);
        g += SH_C2_1 * w[5] * vec3<f32>(0.0, z, y);
        g += SH_C2_2 * w[6] * vec3<f32>(-2.0 * x, -2.0 * y, 4.0 * z);
        g += SH_C2_3 * w[7] * vec3<f32>(z, 0.0, x);
        g += SH_C2_4 * w[8] * vec3<f32>(2.0 * x, -2.0 * y, 0.0);
        if degree >= 3u {
            let xx = x * x; let yy = y * y; let zz = z * z;
            g += SH_C3_0 * w[9] * vec3<f32>(6.0 * x * y, 3.0 * xx - 3.0 * yy, 0.0);
            g += SH_C3_1 * w[10] * vec3<f32>(y * z, x * z, x * y);
            g += SH_C3_2 * w[11] * vec3<f32>(-2.0 * x * y, 4.0 * zz - xx - 3.0 * yy, 8.0 * y * z);
            g += SH_C3_3 * w[12] * vec3<f32>(-6.0 * x * z, -6.0 * y * z, 6.0 * zz - 3.0 * xx - 3.0 * yy);
            g += SH_C3_4 * w[13] * vec3<f32>(4.0 * zz - 3.0 * xx - yy, -2.0 * x * y, 8.0 * x * z);
            g += SH_C3_5 * w[14] * vec3<f32>(2.0 * x * z, -2.0 * y * z, xx - yy);
            g += SH_C3_6 * w[15] * vec3<f32>(3.0 * xx - 3.0 * yy, -6.0 * x * y, 0.0);
        }
    }
    return g;
}

@compute @workgroup_size(256, 1, 1)
fn project_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i >= u.counts.x {
        return;
    }
    let radius = splats[i].xy_depth_radius.w;
    if radius <= 0.0 {
        return;
    }
    // The 9 floats at 9i lie in three vec4s from lane (9i) % 4 = i % 4 on.
    let o2 = (9u * i) >> 2u;
    let r2 = i & 3u;
    let g0 = grad2d[o2];
    let g1 = grad2d[o2 + 1u];
    let g2 = grad2d[o2 + 2u];
    let head = shifted4(g0, g1, r2);
    let mid = shifted4(g1, g2, r2);
    let v_xy = head.xy;
    let v_conic = vec3<f32>(head.zw, mid.x);
    let v_opacity = mid.y;
    var v_rgb = vec3<f32>(mid.zw, component(g2, r2));

    // Recompute the forward quantities.
    let p = gaussian_mean(i);
    let R = view_rotation(u);
    let t = R * p + vec3<f32>(u.view0.w, u.view1.w, u.view2.w);
    let fx = u.focal.x; let fy = u.focal.y;
    let W = f32(u.image.x); let H = f32(u.image.y);
    let s = exp(gaussian_log_scale(i));
    let q = quats[i];
    let Rq = quat_to_mat(q);
    let M = Rq * mat3x3<f32>(vec3<f32>(s.x, 0.0, 0.0), vec3<f32>(0.0, s.y, 0.0), vec3<f32>(0.0, 0.0, s.z));
    let sigma = M * transpose(M);
    let limx = 1.3 * 0.5 * W / fx;
    let limy = 1.3 * 0.5 * H / fy;
    let rx = t.x / t.z;
    let ry = t.y / t.z;
    let tx = clamp(rx, -limx, limx) * t.z;
    let ty = clamp(ry, -limy, limy) * t.z;
    var x_mul = 1.0;
    if rx < -limx || rx > limx { x_mul = 0.0; }
    var y_mul = 1.0;
    if ry < -limy || ry > limy { y_mul = 0.0; }
    let z2 = t.z * t.z;
    let z3 = z2 * t.z;
    let J = mat3x2<f32>(vec2<f32>(fx / t.z, 0.0), vec2<f32>(0.0, fy / t.z), vec2<f32>(-fx * tx / z2, -fy * ty / z2));
    let T = J * R;
    let cov = T * sigma * transpose(T);
    let a = cov[0][0] + LOW_PASS;
    let b = cov[0][1];
    let c = cov[1][1] + LOW_PASS;
    let det = a * c - b * b;
    let Q = mat2x2<f32>(vec2<f32>(c / det, -b / det), vec2<f32>(-b / det, a / det));

    // Opacity.
    let opacity = sigmoid(opacity_logits[i]);
    g_opacity[i] = v_opacity * opacity * (1.0 - opacity);

    // Colour: SH coefficients and the view direction.
    let degree = u.counts.y;
    let kmax = (degree + 1u) * (degree + 1u);
    let view_vec = p - u.center.xyz;
    let view_len = length(view_vec);
    let dir = view_vec / view_len;
    let y = sh_basis(dir, degree);
    let dc = gaussian_sh_dc(i);
    let rest = gaussian_sh_rest(i, degree);
    let raw = sh_colour(y, dc, rest) + 0.5;
    v_rgb = select(v_rgb, vec3<f32>(0.0), raw < vec3<f32>(0.0));
    for (var k = 0u; k < 3u; k++) {
        g_sh_dc[3u * i + k] = y[0] * v_rgb[k];
    }
    for (var k = 1u; k < kmax; k++) {
        let o = i * SH_REST + (k - 1u) * 3u;
        g_sh_rest[o] = y[k] * v_rgb.x;
        g_sh_rest[o + 1u] = y[k] * v_rgb.y;
        g_sh_rest[o + 2u] = y[k] * v_rgb.z;
    }
    // d loss / d Y_k (zero for the unused bands, whose coefficients are zero here).
    var coef_w: array<f32, 16>;
    coef_w[0] = dot(v_rgb, dc);
    coef_w[1] = dot(v_rgb, rest[0]);
    coef_w[2] = dot(v_rgb, rest[1]);
    coef_w[3] = dot(v_rgb, rest[2]);
    coef_w[4] = dot(v_rgb, rest[3]);
    coef_w[5] = dot(v_rgb, rest[4]);
    coef_w[6] = dot(v_rgb, rest[5]);
    coef_w[7] = dot(v_rgb, rest[6]);
    coef_w[8] = dot(v_rgb, rest[7]);
    coef_w[9] = dot(v_rgb, rest[8]);
    coef_w[10] = dot(v_rgb, rest[9]);
    coef_w[11] = dot(v_rgb, rest[10]);
    coef_w[12] = dot(v_rgb, rest[11]);
    coef_w[13] = dot(v_rgb, rest[12]);
    coef_w[14] = dot(v_rgb, rest[13]);
    coef_w[15] = dot(v_rgb, rest[14]);
    let v_dir = sh_direction_grad(dir, degree, coef_w);
    var v_p = (v_dir - dir * dot(dir, v_dir)) / view_len;

    // Conic -> 2-D covariance -> (3-D covariance, Jacobian).
    let V = mat2x2<f32>(vec2<f32>(v_conic.x, 0.5 * v_conic.y), vec2<f32>(0.5 * v_conic.y, v_conic.z));
    let G = (Q * V * Q) * -1.0;
    let v_sigma = transpose(T) * G * T;
    let v_T = 2.0 * (G * T * sigma);
    let v_J = v_T * transpose(R);
    var v_t = vec3<f32>(
        x_mul * v_J[2][0] * (-fx / z2),
        y_mul * v_J[2][1] * (-fy / z2),
        v_J[0][0] * (-fx / z2) + v_J[1][1] * (-fy / z2) + v_J[2][0] * (2.0 * fx * tx / z3) + v_J[2][1] * (2.0 * fy * ty / z3),
    );
    // Pixel mean.
    v_t += vec3<f32>(v_xy.x * fx / t.z, v_xy.y * fy / t.z, -v_xy.x * fx * t.x / z2 - v_xy.y * fy * t.y / z2);
    v_p += transpose(R) * v_t;
    for (var k = 0u; k < 3u; k++) {
        g_means[3u * i + k] = v_p[k];
    }

    // 3-D covariance -> scales and rotation.
    let v_M = 2.0 * (v_sigma * M);
    for (var k = 0u; k < 3u; k++) {
        g_log_scales[3u * i + k] = s[k] * dot(v_M[k], Rq[k]);
    }
    // v_R[col][row] = d loss / d Rq[row][col].
    let v_R = mat3x3<f32>(v_M[0] * s.x, v_M[1] * s.y, v_M[2] * s.z);
    let n = q / max(length(q), 1e-12);
    let w = n.x; let x = n.y; let yq = n.z; let z = n.w;
    // Gr(r, c) = v_R[c][r].
    let g00 = v_R[0][0]; let g01 = v_R[1][0]; let g02 = v_R[2][0];
    let g10 = v_R[0][1]; let g11 = v_R[1][1]; let g12 = v_R[2][1];
    let g20 = v_R[0][2]; let g21 = v_R[1][2]; let g22 = v_R[2][2];
    let v_n = 2.0 * vec4<f32>(
        -z * g01 + yq * g02 + z * g10 - x * g12 - yq * g20 + x * g21,
        yq * g01 + z * g02 + yq * g10 - 2.0 * x * g11 - w * g12 + z * g20 + w * g21 - 2.0 * x * g22,
        -2.0 * yq * g00 + x * g01 + w * g02 + x * g10 + z * g12 - w * g20 + z * g21 - 2.0 * yq * g22,
        -2.0 * z * g00 - w * g01 + x * g02 + w * g10 - 2.0 * z * g11 + yq * g12 + x * g20 + yq * g21,
    );
    let v_q = (v_n - n * dot(n, v_n)) / max(length(q), 1e-12);
    g_quats[i] = v_q;

    // Densification statistics (gradient w.r.t. the NDC mean, as 3DGS thresholds it).
    grad_accum[i] += length(vec2<f32>(v_xy.x * 0.5 * W, v_xy.y * 0.5 * H));
    grad_count[i] += 1.0;
    max_radius[i] = max(max_radius[i], radius);
}
