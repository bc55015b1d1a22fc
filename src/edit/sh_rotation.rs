//! Rotation of real spherical-harmonic coefficients (bands 1..3), in the renderer's basis.
//!
//! The renderer (`sh_basis` in `shaders/common.wgsl`) evaluates `colour(d) = Σ_k c_k Y_k(d)` with
//! the 3DGS constants and signs (`Y_1 = -C1·y`, `Y_2 = C1·z`, `Y_3 = -C1·x`, …). A Gaussian turned
//! by `R` must look from `R·d` as it did from `d`, so its band-`l` coefficients become `M·c` with
//! `Y_l(R·d)ᵀ M c = Y_l(d)ᵀ c` for every `d`. Rather than hand-deriving Wigner-D matrices (and
//! their sign conventions), `M` is fitted by least squares on fixed directions spread over the
//! sphere: the bands are rotation-invariant subspaces, so the fit is exact, and evaluating the
//! same basis the shader uses cannot disagree with it on signs or order.

use glam::{DMat3, DVec3, Quat};

use crate::model::gaussians::sh_coeffs;

const SH_C1: f64 = 0.4886025119029199;
const SH_C2: [f64; 5] = [1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396];
const SH_C3: [f64; 7] = [
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
];

/// Sample directions for the fit: far more than the 7 unknowns of band 3, so the normal
/// equations are well conditioned.
const FIT_DIRECTIONS: usize = 64;

/// The renderer's real SH basis `Y_k(d)` for k < 16 (`d` need not be normalised; the shader
/// normalises first, so callers should too when the magnitude matters).
pub fn sh_basis(d: DVec3) -> [f64; 16] {
    let (x, y, z) = (d.x, d.y, d.z);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    [
        0.28209479177387814,
        -SH_C1 * y,
        SH_C1 * z,
        -SH_C1 * x,
        SH_C2[0] * x * y,
        SH_C2[1] * y * z,
        SH_C2[2] * (2.0 * zz - xx - yy),
        SH_C2[3] * x * z,
        SH_C2[4] * (xx - yy),
        SH_C3[0] * y * (3.0 * xx - yy),
        SH_C3[1] * x * y * z,
        SH_C3[2] * y * (4.0 * zz - xx - yy),
        SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
        SH_C3[4] * x * (4.0 * zz - xx - yy),
        SH_C3[5] * z * (xx - yy),
        SH_C3[6] * x * (xx - 3.0 * yy),
    ]
}

/// The SH colour sum (before `+ 0.5`) of one Gaussian's coefficient-major `K × 3` coefficients.
pub fn eval_sh(degree: u32, sh: &[f32], d: DVec3) -> [f64; 3] {
    let y = sh_basis(d.normalize());
    let mut rgb = [0.0; 3];
    for (k, yk) in y.iter().enumerate().take(sh_coeffs(degree)) {
        for (ch, v) in rgb.iter_mut().enumerate() {
            *v += yk * sh[k * 3 + ch] as f64;
        }
    }
    rgb
}

/// Index of the first coefficient of band `l` (1, 4, 9).
const fn band_start(l: usize) -> usize {
    l * l
}

/// Per-band rotation matrices for one rotation (row-major `(2l+1)²`, applied as `c' = M·c`).
#[derive(Clone, Debug, PartialEq)]
pub struct ShRotation {
    bands: [Vec<f64>; 3],
}

impl ShRotation {
    pub fn new(rotation: Quat) -> ShRotation {
        ShRotation::from_matrix(DMat3::from_quat(rotation.as_dquat().normalize()))
    }

    pub fn from_matrix(r: DMat3) -> ShRotation {
        let dirs = fibonacci_sphere(FIT_DIRECTIONS);
        let a: Vec<[f64; 16]> = dirs.iter().map(|&d| sh_basis(d)).collect();
        let b: Vec<[f64; 16]> = dirs.iter().map(|&d| sh_basis(r * d)).collect();
        ShRotation { bands: [1, 2, 3].map(|l| fit_band(l, &a, &b)) }
    }

    /// Band `l` (1..=3) as a row-major `(2l+1) × (2l+1)` matrix.
    pub fn band(&self, l: usize) -> &[f64] {
        &self.bands[l - 1]
    }

    /// Rotates one Gaussian's coefficient-major `K × 3` coefficients in place (bands above
    /// `degree` are not touched; band 0 is rotation-invariant).
    pub fn rotate(&self, degree: u32, sh: &mut [f32]) {
        for l in 1..=degree.min(3) as usize {
            let m = 2 * l + 1;
            let start = band_start(l);
            let mat = self.band(l);
            for ch in 0..3 {
                let mut c = [0.0f64; 7];
                for (j, v) in c.iter_mut().enumerate().take(m) {
                    *v = sh[(start + j) * 3 + ch] as f64;
                }
                for i in 0..m {
                    let v: f64 = (0..m).map(|j| mat[i * m + j] * c[j]).sum();
                    sh[(start + i) * 3 + ch] = v as f32;
                }
            }
        }
    }
}

/// Least-squares `M` with `B·M = A` on the band's columns (A = Y(d_i), B = Y(R·d_i)).
fn fit_band(l: usize, a: &[[f64; 16]], b: &[[f64; 16]]) -> Vec<f64> {
    let m = 2 * l + 1;
    let s = band_start(l);
    // Normal equations: (BᵀB) M = BᵀA.
    let mut btb = vec![0.0; m * m];
    let mut bta = vec![0.0; m * m];
    for (ra, rb) in a.iter().zip(b) {
        for i in 0..m {
            for j in 0..m {
                btb[i * m + j] += rb[s + i] * rb[s + j];
                bta[i * m + j] += rb[s + i] * ra[s + j];
            }
        }
    }
    solve(m, &mut btb, &mut bta);
    bta
}

/// Solves `A X = B` in place (X overwrites B) by Gauss–Jordan with partial pivoting; `A` is the
/// Gram matrix of a basis sampled on a spread of directions, so it is well conditioned.
fn solve(n: usize, a: &mut [f64], b: &mut [f64]) {
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| a[i * n + col].abs().total_cmp(&a[j * n + col].abs())).unwrap_or(col);
        if pivot != col {
            for k in 0..n {
                a.swap(pivot * n + k, col * n + k);
                b.swap(pivot * n + k, col * n + k);
            }
        }
        let p = a[col * n + col];
        for k in 0..n {
            a[col * n + k] /= p;
            b[col * n + k] /= p;
        }
        for row in 0..n {
            if row != col {
                let f = a[row * n + col];
                if f != 0.0 {
                    for k in 0..n {
                        a[row * n + k] -= f * a[col * n + k];
                        b[row * n + k] -= f * b[col * n + k];
                    }
                }
            }
        }
    }
}

/// `n` nearly uniform unit directions (golden-angle spiral).
fn fibonacci_sphere(n: usize) -> Vec<DVec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            DVec3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_unit(rng: &mut rand::rngs::SmallRng) -> DVec3 {
        loop {
            let v = DVec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            if v.length_squared() > 0.01 && v.length_squared() <= 1.0 {
                return v.normalize();
            }
        }
    }

    fn random_rotation(rng: &mut rand::rngs::SmallRng) -> Quat {
        let axis = random_unit(rng).as_vec3();
        Quat::from_axis_angle(axis, rng.random_range(-3.1..3.1))
    }

    fn random_coeffs(rng: &mut rand::rngs::SmallRng) -> Vec<f32> {
        (0..16 * 3).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    /// Coefficients zero except band `l`.
    fn only_band(sh: &[f32], l: usize) -> Vec<f32> {
        let mut out = vec![0.0; sh.len()];
        for k in band_start(l)..band_start(l + 1) {
            out[k * 3..k * 3 + 3].copy_from_slice(&sh[k * 3..k * 3 + 3]);
        }
        out
    }

    #[test]
    fn rotated_coefficients_seen_from_the_rotated_direction_give_the_same_colour() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
        for _ in 0..20 {
            let q = random_rotation(&mut rng);
            let rot = ShRotation::new(q);
            let sh = random_coeffs(&mut rng);
            for l in 1..=3 {
                let band = only_band(&sh, l);
                let mut turned = band.clone();
                rot.rotate(3, &mut turned);
                for _ in 0..20 {
                    let d = random_unit(&mut rng);
                    let rd = q.as_dquat() * d;
                    let want = eval_sh(3, &band, d);
                    let got = eval_sh(3, &turned, rd);
                    for ch in 0..3 {
                        assert!((want[ch] - got[ch]).abs() < 1e-5, "band {l}: {want:?} vs {got:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn identity_rotation_is_the_identity() {
        let rot = ShRotation::new(Quat::IDENTITY);
        for l in 1..=3 {
            let m = 2 * l + 1;
            for i in 0..m {
                for j in 0..m {
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!((rot.band(l)[i * m + j] - want).abs() < 1e-12, "band {l} ({i},{j})");
                }
            }
        }
    }

    #[test]
    fn rotations_compose() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(11);
        for _ in 0..10 {
            let (q1, q2) = (random_rotation(&mut rng), random_rotation(&mut rng));
            let sh = random_coeffs(&mut rng);
            // Rotating by q2 then by q1 equals rotating by q1·q2 once.
            let mut twice = sh.clone();
            ShRotation::new(q2).rotate(3, &mut twice);
            ShRotation::new(q1).rotate(3, &mut twice);
            let mut once = sh.clone();
            ShRotation::new(q1 * q2).rotate(3, &mut once);
            for (a, b) in twice.iter().zip(&once) {
                assert!((a - b).abs() < 1e-5, "{a} vs {b}");
            }
            // Band 0 is untouched.
            assert_eq!(&once[..3], &sh[..3]);
        }
    }

    #[test]
    fn quarter_turn_about_z_moves_the_x_coefficient_into_the_y_coefficient() {
        // Y_3 = -C1·x, Y_1 = -C1·y: a Gaussian brightest towards -x, turned 90° about z, is
        // brightest towards -y, so coefficient 3 moves into coefficient 1 with the same sign.
        let mut sh = vec![0.0f32; 4 * 3];
        sh[3 * 3] = 1.0; // red, x-type
        sh[3 * 3 + 1] = 0.5; // green, x-type
        sh[2 * 3 + 2] = 0.25; // blue, z-type: invariant under a turn about z
        ShRotation::new(Quat::from_rotation_z(std::f32::consts::FRAC_PI_2)).rotate(1, &mut sh);
        // Coefficients 1, 2, 3 (y, z, x types), each r, g, b.
        let want = [1.0, 0.5, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0];
        for (k, (g, w)) in sh[3..].iter().zip(&want).enumerate() {
            assert!((g - w).abs() < 1e-6, "coefficient {}: {g} vs {w} ({sh:?})", k / 3 + 1);
        }
    }

    #[test]
    fn constants_match_the_shader() {
        let wgsl = include_str!("../../shaders/common.wgsl");
        let shader: Vec<f64> = wgsl
            .lines()
            .filter_map(|l| l.trim().strip_prefix("const SH_C"))
            .map(|l| l.split('=').nth(1).unwrap().trim().trim_end_matches(';').parse().unwrap())
            .collect();
        let ours: Vec<f64> = [0.28209479177387814, SH_C1].into_iter().chain(SH_C2).chain(SH_C3).collect();
        assert_eq!(shader, ours);
    }

    #[test]
    fn degree_limits_the_bands_touched() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
        let rot = ShRotation::new(random_rotation(&mut rng));
        let sh = random_coeffs(&mut rng);
        let mut deg1 = sh[..12].to_vec();
        rot.rotate(1, &mut deg1);
        let mut deg3 = sh.clone();
        rot.rotate(3, &mut deg3);
        for (a, b) in deg1.iter().zip(&deg3[..12]) {
            assert!((a - b).abs() < 1e-6);
        }
    }
}
