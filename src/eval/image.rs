//! Image metrics as the 3DGS evaluation computes them: PSNR on [0, 1] values, SSIM with an 11×11
//! Gaussian window (σ = 1.5), zero padding, per channel, averaged over pixels and channels.

use crate::scene::RgbImage;

/// PSNR values are capped here (identical images).
pub const PSNR_CAP_DB: f64 = 100.0;

fn check(a: &RgbImage, b: &RgbImage) {
    assert_eq!((a.width, a.height), (b.width, b.height), "image sizes differ");
    assert_eq!(a.data.len(), b.data.len());
}

/// PSNR in dB over all pixels and channels of one image pair.
pub fn psnr(a: &RgbImage, b: &RgbImage) -> f64 {
    check(a, b);
    let mse = a.data.iter().zip(&b.data).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>() / a.data.len().max(1) as f64;
    if mse <= 0.0 { PSNR_CAP_DB } else { (-10.0 * mse.log10()).min(PSNR_CAP_DB) }
}

const WINDOW: usize = 11;
const SIGMA: f64 = 1.5;

fn gaussian() -> [f64; WINDOW] {
    let mut g = [0.0; WINDOW];
    let c = (WINDOW / 2) as f64;
    for (i, v) in g.iter_mut().enumerate() {
        *v = (-((i as f64 - c).powi(2)) / (2.0 * SIGMA * SIGMA)).exp();
    }
    let s: f64 = g.iter().sum();
    g.map(|v| v / s)
}

/// Separable Gaussian filter with zero padding ("same" output size, like `conv2d(padding=5)`).
fn blur(x: &[f64], w: usize, h: usize, g: &[f64; WINDOW]) -> Vec<f64> {
    let r = (WINDOW / 2) as isize;
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        for xx in 0..w {
            let mut s = 0.0;
            for (k, gk) in g.iter().enumerate() {
                let sx = xx as isize + k as isize - r;
                if sx >= 0 && (sx as usize) < w {
                    s += gk * x[y * w + sx as usize];
                }
            }
            tmp[y * w + xx] = s;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for xx in 0..w {
            let mut s = 0.0;
            for (k, gk) in g.iter().enumerate() {
                let sy = y as isize + k as isize - r;
                if sy >= 0 && (sy as usize) < h {
                    s += gk * tmp[sy as usize * w + xx];
                }
            }
            out[y * w + xx] = s;
        }
    }
    out
}

/// Mean SSIM over pixels and channels.
pub fn ssim(a: &RgbImage, b: &RgbImage) -> f64 {
    check(a, b);
    let (w, h) = (a.width as usize, a.height as usize);
    if w == 0 || h == 0 {
        return 1.0;
    }
    let g = gaussian();
    const C1: f64 = 0.01 * 0.01;
    const C2: f64 = 0.03 * 0.03;
    let mut total = 0.0;
    for c in 0..3 {
        let x: Vec<f64> = a.data.iter().skip(c).step_by(3).map(|&v| v as f64).collect();
        let y: Vec<f64> = b.data.iter().skip(c).step_by(3).map(|&v| v as f64).collect();
        let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
        let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
        let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
        let (mx, my) = (blur(&x, w, h, &g), blur(&y, w, h, &g));
        let (sxx, syy, sxy) = (blur(&xx, w, h, &g), blur(&yy, w, h, &g), blur(&xy, w, h, &g));
        for i in 0..w * h {
            let (m1, m2) = (mx[i], my[i]);
            let s11 = sxx[i] - m1 * m1;
            let s22 = syy[i] - m2 * m2;
            let s12 = sxy[i] - m1 * m2;
            total += ((2.0 * m1 * m2 + C1) * (2.0 * s12 + C2)) / ((m1 * m1 + m2 * m2 + C1) * (s11 + s22 + C2));
        }
    }
    total / (3 * w * h) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(w: u32, h: u32, f: impl Fn(u32, u32, usize) -> f32) -> RgbImage {
        let mut data = Vec::new();
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    data.push(f(x, y, c));
                }
            }
        }
        RgbImage { width: w, height: h, data }
    }

    #[test]
    fn psnr_of_known_errors() {
        let a = img(8, 6, |x, y, _| ((x + y) % 2) as f32);
        assert_eq!(psnr(&a, &a), PSNR_CAP_DB);
        // A constant error of 0.1 everywhere: MSE 0.01, PSNR 20 dB.
        let b = img(8, 6, |x, y, _| ((x + y) % 2) as f32 * 0.8 + 0.1);
        assert!((psnr(&a, &b) - 20.0).abs() < 1e-4);
    }

    fn naive_ssim(a: &RgbImage, b: &RgbImage) -> f64 {
        let g = gaussian();
        let (w, h) = (a.width as i64, a.height as i64);
        let at = |im: &RgbImage, x: i64, y: i64, c: usize| -> f64 {
            if x < 0 || y < 0 || x >= w || y >= h { 0.0 } else { im.data[((y * w + x) * 3) as usize + c] as f64 }
        };
        let mut total = 0.0;
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    let (mut m1, mut m2, mut s11, mut s22, mut s12) = (0.0, 0.0, 0.0, 0.0, 0.0);
                    for dy in -5..=5i64 {
                        for dx in -5..=5i64 {
                            let k = g[(dy + 5) as usize] * g[(dx + 5) as usize];
                            let (p, q) = (at(a, x + dx, y + dy, c), at(b, x + dx, y + dy, c));
                            m1 += k * p;
                            m2 += k * q;
                            s11 += k * p * p;
                            s22 += k * q * q;
                            s12 += k * p * q;
                        }
                    }
                    let (v1, v2, v12) = (s11 - m1 * m1, s22 - m2 * m2, s12 - m1 * m2);
                    total += ((2.0 * m1 * m2 + 1e-4) * (2.0 * v12 + 9e-4)) / ((m1 * m1 + m2 * m2 + 1e-4) * (v1 + v2 + 9e-4));
                }
            }
        }
        total / (3 * w * h) as f64
    }

    #[test]
    fn ssim_properties() {
        let a = img(32, 24, |x, y, c| ((x * 7 + y * 3 + c as u32 * 5) % 11) as f32 / 10.0);
        assert!((ssim(&a, &a) - 1.0).abs() < 1e-9);
        // Against a direct 11×11 window sum with zero padding (the 3DGS conv2d).
        let b = img(13, 9, |x, y, c| ((x * 5 + y * 11 + c as u32 * 3) % 7) as f32 / 6.0);
        let c = img(13, 9, |x, y, c| ((x * 3 + y * 7 + c as u32) % 5) as f32 / 4.0);
        assert!((ssim(&b, &c) - naive_ssim(&b, &c)).abs() < 1e-9);
        // Noise lowers SSIM, more noise lowers it more.
        let n1 = img(32, 24, |x, y, c| (((x * 7 + y * 3 + c as u32 * 5) % 11) as f32 / 10.0 + if (x * 13 + y * 7) % 3 == 0 { 0.1 } else { 0.0 }).min(1.0));
        let n2 = img(32, 24, |x, y, c| (((x * 7 + y * 3 + c as u32 * 5) % 11) as f32 / 10.0 + if (x * 13 + y * 7) % 3 == 0 { 0.4 } else { 0.0 }).min(1.0));
        let (s1, s2) = (ssim(&a, &n1), ssim(&a, &n2));
        assert!(1.0 > s1 && s1 > s2, "{s1} {s2}");
        // Symmetric.
        assert!((ssim(&a, &n1) - ssim(&n1, &a)).abs() < 1e-12);
    }
}
