// Shared declarations, prepended to every rasterizer kernel (not a kernel itself).
// Reads/writes nothing. Conventions (reference 3DGS, METHOD.md §1): OpenCV camera axes,
// pixel (i, j) centred at (i + 0.5, j + 0.5), 16x16 tiles, SH degree <= 3.

const TILE: u32 = 16u;
const NEAR: f32 = 0.01;
const LOW_PASS: f32 = 0.3;
const ALPHA_MAX: f32 = 0.99;
const ALPHA_MIN: f32 = 0.00392156862745098; // 1/255
const T_MIN: f32 = 0.0001;
const SH_REST: u32 = 45u; // 15 coefficients x 3 channels, always stored at degree 3

// Bound as a read-only storage buffer, not a uniform one: lavapipe specialises a shader on the
// uniform values that steer its control flow and compiles a new variant for each new set, and the
// camera changes every frame (an orbiting viewer paid a ~200 ms compile of `project` per frame).
struct RenderUniforms {
    // Rows of the world-to-camera [R | t].
    view0: vec4<f32>,
    view1: vec4<f32>,
    view2: vec4<f32>,
    // Camera centre in world space (xyz).
    center: vec4<f32>,
    // fx, fy, cx, cy.
    focal: vec4<f32>,
    // width, height, tiles_x, tiles_y.
    image: vec4<u32>,
    // Background colour (rgb).
    background: vec4<f32>,
    // num_gaussians, active SH degree, feature gradients reach geometry (0/1), first tile of the
    // forward blend (x | y << 16; 0 = the whole grid).
    counts: vec4<u32>,
}

// One projected Gaussian (48 bytes; mirrored by `Splat2D` in Rust).
struct Splat2D {
    // Pixel-space mean, view depth, radius in pixels (0 = culled).
    xy_depth_radius: vec4<f32>,
    // Conic (inverse 2-D covariance: a, b, c) and activated opacity.
    conic_opacity: vec4<f32>,
    // Clamped colour, and ln(1 / (255 · opacity)): a pixel with a smaller exponent has α < 1/255,
    // so blending can skip exp() for it.
    rgb_power_min: vec4<f32>,
}

const SH_C0: f32 = 0.28209479177387814;
const SH_C1: f32 = 0.4886025119029199;
const SH_C2_0: f32 = 1.0925484305920792;
const SH_C2_1: f32 = -1.0925484305920792;
const SH_C2_2: f32 = 0.31539156525252005;
const SH_C2_3: f32 = -1.0925484305920792;
const SH_C2_4: f32 = 0.5462742152960396;
const SH_C3_0: f32 = -0.5900435899266435;
const SH_C3_1: f32 = 2.890611442640554;
const SH_C3_2: f32 = -0.4570457994644658;
const SH_C3_3: f32 = 0.3731763325901154;
const SH_C3_4: f32 = -0.4570457994644658;
const SH_C3_5: f32 = 1.445305721320277;
const SH_C3_6: f32 = -0.5900435899266435;

// Real SH basis Y_k(d) for k < 16 (bands above `degree` are zero).
fn sh_basis(d: vec3<f32>, degree: u32) -> array<f32, 16> {
    var y: array<f32, 16>;
    y[0] = SH_C0;
    if degree >= 1u {
        y[1] = -SH_C1 * d.y;
        y[2] = SH_C1 * d.z;
        y[3] = -SH_C1 * d.x;
    }
    if degree >= 2u {
        let xx = d.x * d.x; let yy = d.y * d.y; let zz = d.z * d.z;
        y[4] = SH_C2_0 * d.x * d.y;
        y[5] = SH_C2_1 * d.y * d.z;
        y[6] = SH_C2_2 * (2.0 * zz - xx - yy);
        y[7] = SH_C2_3 * d.x * d.z;
        y[8] = SH_C2_4 * (xx - yy);
        if degree >= 3u {
            y[9] = SH_C3_0 * d.y * (3.0 * xx - yy);
            y[10] = SH_C3_1 * d.x * d.y * d.z;
            y[11] = SH_C3_2 * d.y * (4.0 * zz - xx - yy);
            y[12] = SH_C3_3 * d.z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
            y[13] = SH_C3_4 * d.x * (4.0 * zz - xx - yy);
            y[14] = SH_C3_5 * d.z * (xx - yy);
            y[15] = SH_C3_6 * d.x * (xx - 3.0 * yy);
        }
    }
    return y;
}

// Normalised quaternion (w, x, y, z) to a rotation matrix (columns).
fn quat_to_mat(q: vec4<f32>) -> mat3x3<f32> {
    let n = q / max(length(q), 1e-12);
    let w = n.x; let x = n.y; let y = n.z; let z = n.w;
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

fn view_rotation(u: RenderUniforms) -> mat3x3<f32> {
    // Columns of R from its rows.
    return transpose(mat3x3<f32>(u.view0.xyz, u.view1.xyz, u.view2.xyz));
}

fn linear_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

// Tile rectangle [min, max) touched by a splat with pixel mean `xy` and per-axis half extents
// `r` (3DGS uses 3·sqrt(λmax) on both axes).
fn tile_rect(xy: vec2<f32>, r: vec2<f32>, tiles: vec2<u32>) -> vec4<u32> {
    // Clamp in float first: splats just past the near plane have huge means and radii.
    let t = vec2<f32>(tiles);
    let lo = clamp((xy - r) / f32(TILE), vec2<f32>(0.0), t);
    let hi = clamp((xy + r + vec2<f32>(f32(TILE) - 1.0)) / f32(TILE), vec2<f32>(0.0), t);
    // Truncation toward zero matches 3DGS's (int) casts once clamped at 0.
    return vec4<u32>(u32(lo.x), u32(lo.y), u32(hi.x), u32(hi.y));
}
