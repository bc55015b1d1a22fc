//! Reference of the 3DGS training loss: 0.8·L1 + 0.2·(1 − SSIM).
//!
//! SSIM as in the 3DGS `utils/loss_utils.py`: per channel, 11×11 Gaussian window with σ = 1.5
//! (separable, normalised 1D kernel), zero padding of 5 (torch `conv2d(padding = 5)`, so the
//! statistics near the border see zeros), C1 = 0.01², C2 = 0.03², then the mean of the map.

pub const SSIM_WINDOW: usize = 11;
pub const SSIM_SIGMA: f64 = 1.5;
pub const SSIM_C1: f64 = 0.01 * 0.01;
pub const SSIM_C2: f64 = 0.03 * 0.03;
/// Weight of the D-SSIM term.
pub const LAMBDA_DSSIM: f64 = 0.2;

/// The normalised 1D window: `exp(−(x − 5)² / (2σ²))` for x in 0..11, divided by its sum.
pub fn gaussian_window() -> Vec<f64> {
    let half = (SSIM_WINDOW / 2) as f64;
    let g: Vec<f64> =
        (0..SSIM_WINDOW).map(|x| (-((x as f64 - half).powi(2)) / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp()).collect();
    let sum: f64 = g.iter().sum();
    g.iter().map(|v| v / sum).collect()
}

/// Window-weighted average of one channel plane (`w × h`, row-major) with zero padding.
pub fn filter_plane(plane: &[f64], w: usize, h: usize) -> Vec<f64> {
    let k = gaussian_window();
    let half = (SSIM_WINDOW / 2) as isize;
    // Horizontal pass (out-of-image samples are zero).
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let xx = x as isize + i as isize - half;
                if xx >= 0 && (xx as usize) < w {
                    s += kv * plane[y * w + xx as usize];
                }
            }
            tmp[y * w + x] = s;
        }
    }
    // Vertical pass on the horizontally filtered plane (rows outside the image are zero too).
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let yy = y as isize + i as isize - half;
                if yy >= 0 && (yy as usize) < h {
                    s += kv * tmp[yy as usize * w + x];
                }
            }
            out[y * w + x] = s;
        }
    }
    out
}

/// SSIM map of interleaved images with `channels` channels; same layout as the input.
pub fn ssim_map_channels(x: &[f64], y: &[f64], w: usize, h: usize, channels: usize) -> Vec<f64> {
    assert_eq!(x.len(), w * h * channels);
    assert_eq!(y.len(), w * h * channels);
    let mut out = vec![0.0; w * h * channels];
    for ch in 0..channels {
        let plane = |img: &[f64]| -> Vec<f64> { (0..w * h).map(|p| img[p * channels + ch]).collect() };
        let (a, b) = (plane(x), plane(y));
        let aa: Vec<f64> = a.iter().map(|v| v * v).collect();
        let bb: Vec<f64> = b.iter().map(|v| v * v).collect();
        let ab: Vec<f64> = a.iter().zip(&b).map(|(u, v)| u * v).collect();
        let (mu1, mu2) = (filter_plane(&a, w, h), filter_plane(&b, w, h));
        let (e11, e22, e12) = (filter_plane(&aa, w, h), filter_plane(&bb, w, h), filter_plane(&ab, w, h));
        for p in 0..w * h {
            let sigma1_sq = e11[p] - mu1[p] * mu1[p];
            let sigma2_sq = e22[p] - mu2[p] * mu2[p];
            let sigma12 = e12[p] - mu1[p] * mu2[p];
            let num = (2.0 * mu1[p] * mu2[p] + SSIM_C1) * (2.0 * sigma12 + SSIM_C2);
            let den = (mu1[p] * mu1[p] + mu2[p] * mu2[p] + SSIM_C1) * (sigma1_sq + sigma2_sq + SSIM_C2);
            out[p * channels + ch] = num / den;
        }
    }
    out
}

/// SSIM map of interleaved RGB images (`w·h·3` values), same layout.
pub fn ssim_map(x: &[f64], y: &[f64], w: usize, h: usize) -> Vec<f64> {
    ssim_map_channels(x, y, w, h, 3)
}

/// Mean of the SSIM map over pixels and channels.
pub fn ssim(x: &[f64], y: &[f64], w: usize, h: usize) -> f64 {
    let map = ssim_map(x, y, w, h);
    map.iter().sum::<f64>() / map.len() as f64
}

/// mean |pred − target| over all values.
pub fn l1(pred: &[f64], target: &[f64]) -> f64 {
    assert_eq!(pred.len(), target.len());
    pred.iter().zip(target).map(|(p, t)| (p - t).abs()).sum::<f64>() / pred.len() as f64
}

/// 0.8·mean|pred − target| + 0.2·(1 − mean SSIM), interleaved RGB.
pub fn l1_dssim_loss(pred: &[f64], target: &[f64], w: usize, h: usize) -> f64 {
    (1.0 - LAMBDA_DSSIM) * l1(pred, target) + LAMBDA_DSSIM * (1.0 - ssim(pred, target, w, h))
}
