// Projection of every Gaussian into the current camera (EWA splatting, 3DGS conventions).
// Reads:  uniforms, means[3N], log_scales[3N], quats[4N], opacity_logits[N], sh_dc[3N], sh_rest[45N]
//         (bindings 1-6, declared in gaussian_params.wgsl).
// Writes: splats[N] (pixel mean, depth, radius, conic, opacity, colour; of a culled Gaussian
//         only the radius, 0), depth_keys[N] (20-bit depth key, 0xffffffff when culled),
//         depth_vals[N] (= index), tiles_touched[N] (0 when culled), rects[N] (tiles
//         [x0, y0, x1, y1) the splat is binned into; not written when culled).
// The rect is 3DGS's 3σ square intersected with the bounding box of the ellipse where α ≥ 1/255:
// tiles outside it receive nothing in either case, so the output is the same with fewer pairs.
// Variants for the viewer's moving frames, which blend in the depth order of the last frame that
// sorted (RenderSettings::reuse_sorted_frame): KEEP_COLOURS also writes every Gaussian's
// view-dependent colour, culled or not, to kept_colours[N] (binding 12); REUSE_COLOURS reads it
// there instead of evaluating the SH (about two thirds of the kernel's loads), so those frames'
// colours lag the camera like their order does.
// Layout: one thread per Gaussian, 256 per workgroup, 2-D folded dispatch.

@group(0) @binding(0) var<storage, read> u: RenderUniforms;
@group(0) @binding(7) var<storage, read_write> splats: array<Splat2D>;
@group(0) @binding(8) var<storage, read_write> depth_keys: array<u32>;
@group(0) @binding(9) var<storage, read_write> depth_vals: array<u32>;
@group(0) @binding(10) var<storage, read_write> tiles_touched: array<u32>;
@group(0) @binding(11) var<storage, read_write> rects: array<vec4<u32>>;
//#if KEEP_COLOURS
@group(0) @binding(12) var<storage, read_write> kept_colours: array<vec4<f32>>;
//#endif
//#if REUSE_COLOURS
@group(0) @binding(12) var<storage, read> kept_colours: array<vec4<f32>>;
//#endif

// The colour of Gaussian i (mean p) seen from the camera centre, clamped at 0 as in 3DGS.
fn view_colour(i: u32, p: vec3<f32>) -> vec3<f32> {
    let dir = normalize(p - u.center.xyz);
    let y = sh_basis(dir, u.counts.y);
    return max(sh_colour(y, gaussian_sh_dc(i), gaussian_sh_rest(i, u.counts.y)) + 0.5, vec3<f32>(0.0));
}

// A culled Gaussian touches no tile, so only its radius (0: project_backward skips it), sort key
// and tile count are read again; its rect and the rest of its splat are left as they were.
fn culled(i: u32) {
    splats[i].xy_depth_radius = vec4<f32>(0.0);
    depth_keys[i] = 0xffffffffu;
    depth_vals[i] = i;
    tiles_touched[i] = 0u;
}

@compute @workgroup_size(256, 1, 1)
fn project(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    let n = u.counts.x;
    if i >= n {
        return;
    }
    let p = gaussian_mean(i);
//#if KEEP_COLOURS
    // Before any culling: a Gaussian culled here may be seen in a frame that reuses the colours.
    let kept = view_colour(i, p);
    kept_colours[i] = vec4<f32>(kept, 0.0);
//#endif
    let R = view_rotation(u);
    let t = R * p + vec3<f32>(u.view0.w, u.view1.w, u.view2.w);
    if !(t.z > NEAR) {
        culled(i);
        return;
    }
    let fx = u.focal.x; let fy = u.focal.y;
    let W = f32(u.image.x); let H = f32(u.image.y);
    let xy = vec2<f32>(fx * t.x / t.z + u.focal.z, fy * t.y / t.z + u.focal.w);

    // 3-D covariance from scale and rotation.
    let s = exp(gaussian_log_scale(i));
    let q = quats[i];
    let M = quat_to_mat(q) * mat3x3<f32>(vec3<f32>(s.x, 0.0, 0.0), vec3<f32>(0.0, s.y, 0.0), vec3<f32>(0.0, 0.0, s.z));
    let sigma = M * transpose(M);

    // EWA: Jacobian of the perspective projection, clamped as in 3DGS.
    let limx = 1.3 * 0.5 * W / fx;
    let limy = 1.3 * 0.5 * H / fy;
    let tx = clamp(t.x / t.z, -limx, limx) * t.z;
    let ty = clamp(t.y / t.z, -limy, limy) * t.z;
    // J as 3 columns of a 2x3 matrix: mat3x2 (3 columns, 2 rows).
    let J = mat3x2<f32>(vec2<f32>(fx / t.z, 0.0), vec2<f32>(0.0, fy / t.z), vec2<f32>(-fx * tx / (t.z * t.z), -fy * ty / (t.z * t.z)));
    let T = J * R; // 2x3
    let cov = T * sigma * transpose(T); // 2x2
    let a = cov[0][0] + LOW_PASS;
    let b = cov[0][1];
    let c = cov[1][1] + LOW_PASS;
    let det = a * c - b * b;
    if !(det > 0.0) {
        culled(i);
        return;
    }
    let conic = vec3<f32>(c / det, -b / det, a / det);
    let mid = 0.5 * (a + c);
    let lambda = mid + sqrt(max(0.1, mid * mid - det));
    let radius = ceil(3.0 * sqrt(lambda));
    let opacity = sigmoid(opacity_logits[i]);
    // Where o·exp(-q/2) ≥ 1/255: q ≤ tau, an ellipse with half extents sqrt(tau·Σxx), sqrt(tau·Σyy).
    let tau = 2.0 * log(255.0 * opacity);
    if !(tau > 0.0) {
        culled(i);
        return;
    }
    let r3 = tile_rect(xy, vec2<f32>(radius), u.image.zw);
    let re = tile_rect(xy, vec2<f32>(sqrt(tau * a), sqrt(tau * c)), u.image.zw);
    let rect = vec4<u32>(max(r3.xy, re.xy), min(r3.zw, re.zw));
    if rect.z <= rect.x || rect.w <= rect.y {
        culled(i);
        return;
    }
    let touched = (rect.z - rect.x) * (rect.w - rect.y);

//#if KEEP_COLOURS
    let rgb = kept;
//#else
//#if REUSE_COLOURS
    let rgb = kept_colours[i].xyz;
//#else
    let rgb = view_colour(i, p);
//#endif
//#endif

    splats[i] = Splat2D(vec4<f32>(xy, t.z, radius), vec4<f32>(conic, opacity), vec4<f32>(rgb, -0.5 * tau));
    // Positive floats order like their bits: the sort key is the bits above NEAR's, less the 8
    // lowest (relative depth resolution 2^-15), in DEPTH_KEY_BITS = 20 bits (the radix sort then
    // needs 5 passes, not 8; depths up to ~4e7 fit).
    depth_keys[i] = min((bitcast<u32>(t.z) - bitcast<u32>(NEAR)) >> 8u, 0xfffffu);
    depth_vals[i] = i;
    tiles_touched[i] = touched;
    rects[i] = rect;
}
