//! CPU f64 reference of the differentiable tile rasterizer (reference 3DGS, Kerbl et al. 2023).
//!
//! This is the oracle the GPU kernels are tested against, so it is written to be obviously
//! correct rather than fast: every Gaussian is projected on its own, every pixel walks the
//! depth-sorted list of the Gaussians whose tile rect contains the pixel's tile.
//!
//! Conventions (the GPU kernels implement exactly these):
//! - camera: OpenCV axes, `p_cam = R·p + t`, pixel (i, j) has its centre at (i + 0.5, j + 0.5)
//!   and a world point projects to `(fx·x/z + cx, fy·y/z + cy)`;
//! - a Gaussian is culled when `z ≤ NEAR`, when `det(Σ2D) ≤ 0` or when its tile rect is empty;
//! - colours come from real SH up to the *active* degree, `rgb = max(sh + 0.5, 0)` per channel;
//! - front-to-back blending by view-space depth (ties by index), α = min(0.99, o·exp(power)),
//!   α < 1/255 skipped, a pixel stops before the Gaussian that would make T < 1e-4.

use unilift::model::GaussianCloud;
use unilift::scene::Camera;

/// Gaussians with `p_cam.z ≤ NEAR` are culled.
pub const NEAR: f64 = 0.01;
/// Tile side in pixels.
pub const TILE: usize = 16;
/// Added to the diagonal of Σ2D (anti-aliasing dilation of the reference).
pub const DILATION: f64 = 0.3;
/// Contributions with α below this are skipped.
pub const ALPHA_MIN: f64 = 1.0 / 255.0;
/// α is clamped to at most this.
pub const ALPHA_MAX: f64 = 0.99;
/// A pixel stops before the Gaussian that would bring its transmittance below this.
pub const T_MIN: f64 = 1e-4;
/// The Jacobian clamps x/z and y/z to ±`FRUSTUM_CLAMP`·tan(fov/2).
pub const FRUSTUM_CLAMP: f64 = 1.3;

pub const SH_C0: f64 = 0.28209479177387814;
pub const SH_C1: f64 = 0.4886025119029199;
pub const SH_C2: [f64; 5] =
    [1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396];
pub const SH_C3: [f64; 7] = [
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
];

pub type Vec3 = [f64; 3];
/// Row-major: `m[row][col]`.
pub type Mat3 = [[f64; 3]; 3];

pub fn sh_coeffs(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

// ---------------------------------------------------------------------------------------------
// Small linear algebra on arrays (row-major), so nothing hides a convention.

pub fn mat_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            out[r][c] = (0..3).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    out
}

pub fn transpose(m: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            out[r][c] = m[c][r];
        }
    }
    out
}

pub fn normalize(v: Vec3) -> Vec3 {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

/// Rotation matrix of the normalised quaternion `(w, x, y, z)`.
pub fn quat_to_mat(q: [f64; 4]) -> Mat3 {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Σ3D = M·Mᵀ with M = Rq·diag(exp(log_scale)).
pub fn covariance_3d(log_scale: Vec3, rotation: [f64; 4]) -> Mat3 {
    let r = quat_to_mat(rotation);
    let s = [log_scale[0].exp(), log_scale[1].exp(), log_scale[2].exp()];
    let mut m = [[0.0; 3]; 3];
    for row in 0..3 {
        for col in 0..3 {
            m[row][col] = r[row][col] * s[col];
        }
    }
    mat_mul(&m, &transpose(&m))
}

// ---------------------------------------------------------------------------------------------
// f64 copies of the inputs.

/// A camera with every field in f64 (`rotation` row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraF64 {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub rotation: Mat3,
    pub translation: Vec3,
}

impl CameraF64 {
    pub fn new(cam: &Camera) -> CameraF64 {
        let mut rotation = [[0.0; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                // glam is column-major: col(c)[r] is the entry in row r, column c.
                rotation[r][c] = cam.rotation.col(c)[r] as f64;
            }
        }
        CameraF64 {
            width: cam.width as usize,
            height: cam.height as usize,
            fx: cam.fx as f64,
            fy: cam.fy as f64,
            cx: cam.cx as f64,
            cy: cam.cy as f64,
            rotation,
            translation: [cam.translation.x as f64, cam.translation.y as f64, cam.translation.z as f64],
        }
    }

    pub fn world_to_camera(&self, p: Vec3) -> Vec3 {
        let r = mat_vec(&self.rotation, p);
        [r[0] + self.translation[0], r[1] + self.translation[1], r[2] + self.translation[2]]
    }

    /// Camera centre in world coordinates: −Rᵀ·t.
    pub fn center(&self) -> Vec3 {
        let c = mat_vec(&transpose(&self.rotation), self.translation);
        [-c[0], -c[1], -c[2]]
    }

    pub fn tiles_x(&self) -> usize {
        self.width.div_ceil(TILE)
    }

    pub fn tiles_y(&self) -> usize {
        self.height.div_ceil(TILE)
    }
}

/// A [`GaussianCloud`] with every parameter in f64, so finite differences are not limited by f32.
#[derive(Clone, Debug, PartialEq)]
pub struct CloudF64 {
    pub means: Vec<Vec3>,
    pub log_scales: Vec<Vec3>,
    /// Unnormalised quaternions (w, x, y, z).
    pub rotations: Vec<[f64; 4]>,
    pub opacity_logits: Vec<f64>,
    pub sh_degree: u32,
    /// Coefficient-major: `sh[(g·K + k)·3 + c]`, K = (sh_degree + 1)².
    pub sh: Vec<f64>,
    pub extra_channels: usize,
    /// `extra[g·C + c]`.
    pub extra: Vec<f64>,
}

impl CloudF64 {
    pub fn new(cloud: &GaussianCloud) -> CloudF64 {
        cloud.validate().expect("invalid GaussianCloud");
        let v3 = |a: &[f32; 3]| [a[0] as f64, a[1] as f64, a[2] as f64];
        CloudF64 {
            means: cloud.means.iter().map(v3).collect(),
            log_scales: cloud.log_scales.iter().map(v3).collect(),
            rotations: cloud.rotations.iter().map(|q| [q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64]).collect(),
            opacity_logits: cloud.opacity_logits.iter().map(|&o| o as f64).collect(),
            sh_degree: cloud.sh_degree,
            sh: cloud.sh.iter().map(|&v| v as f64).collect(),
            extra_channels: cloud.extra_channels,
            extra: cloud.extra.iter().map(|&v| v as f64).collect(),
        }
    }

    /// Back to f32 (rounding).
    pub fn to_cloud(&self) -> GaussianCloud {
        let v3 = |a: &Vec3| [a[0] as f32, a[1] as f32, a[2] as f32];
        GaussianCloud {
            means: self.means.iter().map(v3).collect(),
            log_scales: self.log_scales.iter().map(v3).collect(),
            rotations: self.rotations.iter().map(|q| [q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32]).collect(),
            opacity_logits: self.opacity_logits.iter().map(|&o| o as f32).collect(),
            sh_degree: self.sh_degree,
            sh: self.sh.iter().map(|&v| v as f32).collect(),
            extra_channels: self.extra_channels,
            extra: self.extra.iter().map(|&v| v as f32).collect(),
            passthrough: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.means.len()
    }

    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// The SH coefficients of Gaussian `g`: K·3 values, coefficient-major.
    pub fn sh_of(&self, g: usize) -> &[f64] {
        let n = sh_coeffs(self.sh_degree) * 3;
        &self.sh[g * n..(g + 1) * n]
    }

    pub fn extra_of(&self, g: usize) -> &[f64] {
        let c = self.extra_channels;
        &self.extra[g * c..(g + 1) * c]
    }
}

// ---------------------------------------------------------------------------------------------
// Spherical harmonics.

/// The SH sum of the reference `computeColorFromSH` for one Gaussian, before `+ 0.5` and the clamp.
/// `sh` holds K·3 values coefficient-major; only bands up to `degree` are used.
pub fn eval_sh(degree: u32, sh: &[f64], dir: Vec3) -> Vec3 {
    let coef = |k: usize| [sh[k * 3], sh[k * 3 + 1], sh[k * 3 + 2]];
    let mut terms: Vec<(f64, usize)> = vec![(SH_C0, 0)];
    let [x, y, z] = dir;
    if degree > 0 {
        terms.push((-SH_C1 * y, 1));
        terms.push((SH_C1 * z, 2));
        terms.push((-SH_C1 * x, 3));
        if degree > 1 {
            let (xx, yy, zz) = (x * x, y * y, z * z);
            let (xy, yz, xz) = (x * y, y * z, x * z);
            terms.push((SH_C2[0] * xy, 4));
            terms.push((SH_C2[1] * yz, 5));
            terms.push((SH_C2[2] * (2.0 * zz - xx - yy), 6));
            terms.push((SH_C2[3] * xz, 7));
            terms.push((SH_C2[4] * (xx - yy), 8));
            if degree > 2 {
                terms.push((SH_C3[0] * y * (3.0 * xx - yy), 9));
                terms.push((SH_C3[1] * xy * z, 10));
                terms.push((SH_C3[2] * y * (4.0 * zz - xx - yy), 11));
                terms.push((SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy), 12));
                terms.push((SH_C3[4] * x * (4.0 * zz - xx - yy), 13));
                terms.push((SH_C3[5] * z * (xx - yy), 14));
                terms.push((SH_C3[6] * x * (xx - 3.0 * yy), 15));
            }
        }
    }
    let mut result = [0.0; 3];
    for (basis, k) in terms {
        let c = coef(k);
        for ch in 0..3 {
            result[ch] += basis * c[ch];
        }
    }
    result
}

// ---------------------------------------------------------------------------------------------
// Per-Gaussian preprocessing.

/// A Gaussian after projection (the reference `preprocessCUDA` outputs).
#[derive(Clone, Debug, PartialEq)]
pub struct Projected {
    pub index: usize,
    /// View-space z (the sort key and the rendered depth).
    pub depth: f64,
    pub mean2d: [f64; 2],
    /// Σ2D (after the 0.3 dilation) as (a, b, c) = ([0][0], [0][1], [1][1]).
    pub cov2d: [f64; 3],
    /// Inverse of Σ2D as (A, B, C) = (c/det, −b/det, a/det).
    pub conic: [f64; 3],
    /// ceil(3·sqrt(λmax)).
    pub radius: f64,
    /// Tile rect, `rect_min` inclusive, `rect_max` exclusive, in tiles.
    pub rect_min: [usize; 2],
    pub rect_max: [usize; 2],
    /// The SH sum + 0.5 before the clamp at 0 (to check that a scene keeps the clamp inactive).
    pub rgb_unclamped: Vec3,
    /// max(rgb_unclamped, 0).
    pub rgb: Vec3,
    pub opacity: f64,
}

impl Projected {
    pub fn covers_tile(&self, tx: usize, ty: usize) -> bool {
        (self.rect_min[0]..self.rect_max[0]).contains(&tx) && (self.rect_min[1]..self.rect_max[1]).contains(&ty)
    }
}

/// C-style `(int)` cast (truncation toward zero) of `v`, then clamped to `0..=tiles`.
/// (Because of the clamp at 0 this equals `floor`-then-clamp.)
fn tile_coord(v: f64, tiles: usize) -> usize {
    v.trunc().clamp(0.0, tiles as f64) as usize
}

/// The tile rect of a screen-space disc: `[trunc((m − r)/16), trunc((m + r + 15)/16))` clamped.
pub fn tile_rect(mean2d: [f64; 2], radius: f64, tiles_x: usize, tiles_y: usize) -> ([usize; 2], [usize; 2]) {
    let t = TILE as f64;
    let rect_min = [tile_coord((mean2d[0] - radius) / t, tiles_x), tile_coord((mean2d[1] - radius) / t, tiles_y)];
    let rect_max = [
        tile_coord((mean2d[0] + radius + t - 1.0) / t, tiles_x),
        tile_coord((mean2d[1] + radius + t - 1.0) / t, tiles_y),
    ];
    (rect_min, rect_max)
}

/// Σ2D = J·R·Σ3D·Rᵀ·Jᵀ + 0.3·I with the reference frustum clamp in J; returns (a, b, c).
pub fn covariance_2d(cam: &CameraF64, p_cam: Vec3, cov3d: &Mat3) -> [f64; 3] {
    let [x, y, z] = p_cam;
    let limx = FRUSTUM_CLAMP * (0.5 * cam.width as f64 / cam.fx);
    let limy = FRUSTUM_CLAMP * (0.5 * cam.height as f64 / cam.fy);
    let tx = (x / z).clamp(-limx, limx) * z;
    let ty = (y / z).clamp(-limy, limy) * z;
    // J as a 3×3 with a zero last row.
    let j: Mat3 =
        [[cam.fx / z, 0.0, -cam.fx * tx / (z * z)], [0.0, cam.fy / z, -cam.fy * ty / (z * z)], [0.0, 0.0, 0.0]];
    let t = mat_mul(&j, &cam.rotation);
    let cov = mat_mul(&mat_mul(&t, cov3d), &transpose(&t));
    [cov[0][0] + DILATION, cov[0][1], cov[1][1] + DILATION]
}

/// Projects Gaussian `g`, or `None` when it is culled (near plane, det ≤ 0, empty tile rect).
pub fn project_gaussian(cloud: &CloudF64, g: usize, cam: &CameraF64, active_sh_degree: u32) -> Option<Projected> {
    let p = cloud.means[g];
    let p_cam = cam.world_to_camera(p);
    let [x, y, z] = p_cam;
    if z <= NEAR {
        return None;
    }
    let mean2d = [cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy];

    let cov3d = covariance_3d(cloud.log_scales[g], cloud.rotations[g]);
    let [a, b, c] = covariance_2d(cam, p_cam, &cov3d);
    let det = a * c - b * b;
    if det <= 0.0 {
        return None;
    }
    let conic = [c / det, -b / det, a / det];

    let mid = 0.5 * (a + c);
    let lambda_max = mid + (mid * mid - det).max(0.1).sqrt();
    let radius = (3.0 * lambda_max.sqrt()).ceil();
    let (rect_min, rect_max) = tile_rect(mean2d, radius, cam.tiles_x(), cam.tiles_y());
    if (rect_max[0] - rect_min[0]) * (rect_max[1] - rect_min[1]) == 0 {
        return None;
    }

    let center = cam.center();
    let dir = normalize([p[0] - center[0], p[1] - center[1], p[2] - center[2]]);
    let degree = active_sh_degree.min(cloud.sh_degree);
    let sh = eval_sh(degree, cloud.sh_of(g), dir);
    let rgb_unclamped = [sh[0] + 0.5, sh[1] + 0.5, sh[2] + 0.5];
    let rgb = rgb_unclamped.map(|v| v.max(0.0));

    Some(Projected {
        index: g,
        depth: z,
        mean2d,
        cov2d: [a, b, c],
        conic,
        radius,
        rect_min,
        rect_max,
        rgb_unclamped,
        rgb,
        opacity: sigmoid(cloud.opacity_logits[g]),
    })
}

/// Every Gaussian projected (`None` = culled), indexed like the cloud.
pub fn preprocess(cloud: &CloudF64, cam: &CameraF64, active_sh_degree: u32) -> Vec<Option<Projected>> {
    (0..cloud.len()).map(|g| project_gaussian(cloud, g, cam, active_sh_degree)).collect()
}

/// The visible Gaussians sorted front to back (depth ascending, ties by index).
pub fn depth_sorted(projected: &[Option<Projected>]) -> Vec<&Projected> {
    let mut list: Vec<&Projected> = projected.iter().flatten().collect();
    list.sort_by(|p, q| p.depth.total_cmp(&q.depth).then(p.index.cmp(&q.index)));
    list
}

/// For each tile (row-major, `ty·tiles_x + tx`), the depth-sorted Gaussians whose rect contains it.
pub fn tile_lists<'a>(sorted: &[&'a Projected], cam: &CameraF64) -> Vec<Vec<&'a Projected>> {
    let (tiles_x, tiles_y) = (cam.tiles_x(), cam.tiles_y());
    let mut lists = vec![Vec::new(); tiles_x * tiles_y];
    for ty in 0..tiles_y {
        for tx in 0..tiles_x {
            lists[ty * tiles_x + tx] = sorted.iter().copied().filter(|p| p.covers_tile(tx, ty)).collect();
        }
    }
    lists
}

/// `power` of the reference: −0.5·(A·dx² + C·dy²) − B·dx·dy with d = mean2d − pixel centre.
pub fn gaussian_power(p: &Projected, px: usize, py: usize) -> f64 {
    let dx = p.mean2d[0] - (px as f64 + 0.5);
    let dy = p.mean2d[1] - (py as f64 + 0.5);
    let [a, b, c] = p.conic;
    -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
}

// ---------------------------------------------------------------------------------------------
// Rasterization.

/// A rendered image. All arrays are row-major (pixel index `py·width + px`).
#[derive(Clone, Debug, PartialEq)]
pub struct RefImage {
    pub width: usize,
    pub height: usize,
    /// Interleaved RGB, background included: `rgb[pix·3 + c]`.
    pub rgb: Vec<f64>,
    /// 1 − final transmittance.
    pub alpha: Vec<f64>,
    /// Σ z·α·T (not normalised by alpha, no background term).
    pub depth: Vec<f64>,
    /// Pixel-major extra channels, no background term: `extra[pix·C + c]`.
    pub extra: Vec<f64>,
    pub extra_channels: usize,
    /// How many Gaussians were blended into the pixel.
    pub count: Vec<u32>,
    /// The Gaussian with the largest weight α·T (`u32::MAX` where none), and the runner-up's
    /// weight (so tests can skip near ties).
    pub dominant: Vec<u32>,
    pub dominant_margin: Vec<f64>,
}

impl RefImage {
    pub fn pixel_rgb(&self, px: usize, py: usize) -> [f64; 3] {
        let i = (py * self.width + px) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

/// Renders with the reference rasterizer. `active_sh_degree` above `cloud.sh_degree` is clamped to it.
pub fn render(cloud: &GaussianCloud, cam: &Camera, active_sh_degree: u32, background: [f64; 3]) -> RefImage {
    render_f64(&CloudF64::new(cloud), cam, active_sh_degree, background)
}

/// [`render`] on f64 parameters (what finite differences perturb).
pub fn render_f64(cloud: &CloudF64, cam: &Camera, active_sh_degree: u32, background: [f64; 3]) -> RefImage {
    let cam = CameraF64::new(cam);
    let (w, h, nc) = (cam.width, cam.height, cloud.extra_channels);
    let projected = preprocess(cloud, &cam, active_sh_degree);
    let sorted = depth_sorted(&projected);
    let lists = tile_lists(&sorted, &cam);

    let mut out = RefImage {
        width: w,
        height: h,
        rgb: vec![0.0; w * h * 3],
        alpha: vec![0.0; w * h],
        depth: vec![0.0; w * h],
        extra: vec![0.0; w * h * nc],
        extra_channels: nc,
        count: vec![0; w * h],
        dominant: vec![u32::MAX; w * h],
        dominant_margin: vec![f64::INFINITY; w * h],
    };
    for py in 0..h {
        for px in 0..w {
            let pix = py * w + px;
            let list = &lists[(py / TILE) * cam.tiles_x() + px / TILE];
            let mut t = 1.0;
            let mut color = [0.0; 3];
            let mut feature = vec![0.0; nc];
            let mut depth = 0.0;
            let mut count = 0;
            let (mut best, mut best_w, mut second_w) = (u32::MAX, 0.0f64, 0.0f64);
            for p in list {
                let power = gaussian_power(p, px, py);
                if power > 0.0 {
                    continue;
                }
                let alpha = ALPHA_MAX.min(p.opacity * power.exp());
                if alpha < ALPHA_MIN {
                    continue;
                }
                if t * (1.0 - alpha) < T_MIN {
                    break;
                }
                let weight = alpha * t;
                if weight > best_w {
                    second_w = best_w;
                    best_w = weight;
                    best = p.index as u32;
                } else if weight > second_w {
                    second_w = weight;
                }
                for ch in 0..3 {
                    color[ch] += p.rgb[ch] * weight;
                }
                for (f, e) in feature.iter_mut().zip(cloud.extra_of(p.index)) {
                    *f += e * weight;
                }
                depth += p.depth * weight;
                t *= 1.0 - alpha;
                count += 1;
            }
            for ch in 0..3 {
                out.rgb[pix * 3 + ch] = color[ch] + t * background[ch];
            }
            out.alpha[pix] = 1.0 - t;
            out.depth[pix] = depth;
            out.extra[pix * nc..(pix + 1) * nc].copy_from_slice(&feature);
            out.count[pix] = count;
            out.dominant[pix] = best;
            out.dominant_margin[pix] = best_w - second_w;
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// How far a scene is from the discontinuities of the rasterizer (for gradient checks).

/// Distances of a rendering from the places where the rendered function is not smooth.
/// Finite differences are trustworthy when every perturbation moves the corresponding quantity
/// by less than these margins.
#[derive(Clone, Debug, PartialEq)]
pub struct Margins {
    /// Gaussians culled (near plane, det, empty rect).
    pub culled: usize,
    /// min |ln(255·o·exp(power))| over every (pixel, Gaussian) pair the pixel loop reaches:
    /// how far α is from the 1/255 cutoff, in log units.
    pub alpha_cutoff: f64,
    /// Largest unclamped α = o·exp(power) reached (the clamp at 0.99 must stay inactive).
    pub max_alpha: f64,
    /// Smallest transmittance a pixel would reach after its last Gaussian (must stay ≫ 1e-4).
    pub min_transmittance: f64,
    /// Smallest unclamped colour channel (the clamp at 0 must stay inactive).
    pub min_rgb: f64,
    /// min over Gaussians of limx − |x/z| and limy − |y/z| (Jacobian clamp inactive when > 0).
    pub frustum_clamp: f64,
    /// Whether every tile rect stays the same when the mean moves by ±`rect_slack` px and the
    /// radius is recomputed from 3·sqrt(λmax) ± `rect_slack`.
    pub rects_stable: bool,
}

/// Computes [`Margins`]; `rect_slack` is the screen-space slack (px) the rect test uses.
pub fn margins(cloud: &CloudF64, cam: &Camera, active_sh_degree: u32, rect_slack: f64) -> Margins {
    let cam = CameraF64::new(cam);
    let projected = preprocess(cloud, &cam, active_sh_degree);
    let sorted = depth_sorted(&projected);
    let lists = tile_lists(&sorted, &cam);
    let limx = FRUSTUM_CLAMP * (0.5 * cam.width as f64 / cam.fx);
    let limy = FRUSTUM_CLAMP * (0.5 * cam.height as f64 / cam.fy);

    let mut m = Margins {
        culled: projected.iter().filter(|p| p.is_none()).count(),
        alpha_cutoff: f64::INFINITY,
        max_alpha: 0.0,
        min_transmittance: 1.0,
        min_rgb: f64::INFINITY,
        frustum_clamp: f64::INFINITY,
        rects_stable: true,
    };
    for p in &sorted {
        m.min_rgb = m.min_rgb.min(p.rgb_unclamped.into_iter().fold(f64::INFINITY, f64::min));
        let [x, y, z] = cam.world_to_camera(cloud.means[p.index]);
        m.frustum_clamp = m.frustum_clamp.min(limx - (x / z).abs()).min(limy - (y / z).abs());
        let [a, _, c] = p.cov2d;
        let det = a * c - p.cov2d[1] * p.cov2d[1];
        let mid = 0.5 * (a + c);
        let s = 3.0 * (mid + (mid * mid - det).max(0.1).sqrt()).sqrt();
        for ds in [-rect_slack, rect_slack] {
            for dx in [-rect_slack, rect_slack] {
                for dy in [-rect_slack, rect_slack] {
                    let moved = [p.mean2d[0] + dx, p.mean2d[1] + dy];
                    let rect = tile_rect(moved, (s + ds).ceil(), cam.tiles_x(), cam.tiles_y());
                    if rect != (p.rect_min, p.rect_max) {
                        m.rects_stable = false;
                    }
                }
            }
        }
    }
    for py in 0..cam.height {
        for px in 0..cam.width {
            let list = &lists[(py / TILE) * cam.tiles_x() + px / TILE];
            let mut t: f64 = 1.0;
            for p in list {
                let power = gaussian_power(p, px, py);
                if power > 0.0 {
                    continue;
                }
                let raw = p.opacity * power.exp();
                m.alpha_cutoff = m.alpha_cutoff.min((255.0 * raw).ln().abs());
                m.max_alpha = m.max_alpha.max(raw);
                let alpha = ALPHA_MAX.min(raw);
                if alpha < ALPHA_MIN {
                    continue;
                }
                if t * (1.0 - alpha) < T_MIN {
                    t *= 1.0 - alpha;
                    break;
                }
                t *= 1.0 - alpha;
            }
            m.min_transmittance = m.min_transmittance.min(t);
        }
    }
    m
}

/// Pixels whose value can legitimately differ between this f64 reference and an f32 rasterizer
/// because a discontinuous decision is within rounding distance of its threshold:
/// a reached (pixel, Gaussian) pair with |ln(255·α)| < `log_margin` (1/255 cutoff), a pixel where
/// |ln(T·(1−α)/1e-4)| < `log_margin` (early termination), or a pixel in a tile that a Gaussian's
/// rect gains or loses when its mean moves by ±`rect_slack_px` and its radius is recomputed from
/// 3·sqrt(λmax) ± `rect_slack_px`. Forward comparisons can skip these (there should be very few).
pub fn fragile_pixels(
    cloud: &CloudF64,
    cam: &Camera,
    active_sh_degree: u32,
    log_margin: f64,
    rect_slack_px: f64,
) -> Vec<bool> {
    let cam = CameraF64::new(cam);
    let (w, h) = (cam.width, cam.height);
    let projected = preprocess(cloud, &cam, active_sh_degree);
    let sorted = depth_sorted(&projected);
    let lists = tile_lists(&sorted, &cam);
    let mut fragile = vec![false; w * h];

    let mut fragile_tiles = vec![false; cam.tiles_x() * cam.tiles_y()];
    for p in &sorted {
        let [a, b, c] = p.cov2d;
        let mid = 0.5 * (a + c);
        let s = 3.0 * (mid + (mid * mid - (a * c - b * b)).max(0.1).sqrt()).sqrt();
        for ds in [-rect_slack_px, rect_slack_px] {
            for dx in [-rect_slack_px, rect_slack_px] {
                for dy in [-rect_slack_px, rect_slack_px] {
                    let moved = [p.mean2d[0] + dx, p.mean2d[1] + dy];
                    let (lo, hi) = tile_rect(moved, (s + ds).ceil(), cam.tiles_x(), cam.tiles_y());
                    for ty in 0..cam.tiles_y() {
                        for tx in 0..cam.tiles_x() {
                            let in_moved = (lo[0]..hi[0]).contains(&tx) && (lo[1]..hi[1]).contains(&ty);
                            if in_moved != p.covers_tile(tx, ty) {
                                fragile_tiles[ty * cam.tiles_x() + tx] = true;
                            }
                        }
                    }
                }
            }
        }
    }

    for py in 0..h {
        for px in 0..w {
            let tile = (py / TILE) * cam.tiles_x() + px / TILE;
            let mut t: f64 = 1.0;
            let mut near_threshold = fragile_tiles[tile];
            for p in &lists[tile] {
                let power = gaussian_power(p, px, py);
                if power > 0.0 {
                    continue;
                }
                let raw = p.opacity * power.exp();
                if (255.0 * raw).ln().abs() < log_margin {
                    near_threshold = true;
                }
                let alpha = ALPHA_MAX.min(raw);
                if alpha < ALPHA_MIN {
                    continue;
                }
                let next = t * (1.0 - alpha);
                if (next / T_MIN).ln().abs() < log_margin {
                    near_threshold = true;
                }
                if next < T_MIN {
                    break;
                }
                t = next;
            }
            fragile[py * w + px] = near_threshold;
        }
    }
    fragile
}
