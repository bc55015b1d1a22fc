//! PlayCanvas's SOG ("spatially ordered Gaussians"): per-Gaussian values quantised into lossless
//! WebP images plus a `meta.json`, bundled as one ZIP (`.sog`) or kept as a folder; 5–15 times
//! smaller than a standard PLY (BENCHMARKS.md). SuperSplat and the PlayCanvas viewers open it.
//!
//! Writes version 2, which every PlayCanvas engine release and SuperSplat read (version 3 files
//! break the engines before it); reads versions 2 and 3, bundled or through a folder's
//! `meta.json`. Per Gaussian, in the 3DGS PLY's own axes (no flip):
//! - position: per axis `sign(v)·ln(|v|+1)`, 16 bits between the file's mins and maxs (the low
//!   and high bytes in two images);
//! - log-scales and DC colour: an index into a 256-entry codebook each (one per kind, shared by
//!   the three axes or channels), fitted by 1-D k-means;
//! - rotation: the smallest three components of the unit quaternion, 8 bits each, and the index
//!   of the largest (v2; v3 stores an exponential map);
//! - opacity: the activated value in 8 bits;
//! - higher SH bands: a label into a palette of coefficient vectors (each Gaussian its own entry
//!   up to 1024 Gaussians, two-level k-means beyond), the palette's values through a third
//!   256-entry codebook.
//!
//! The Gaussians are written in Morton order of their positions (what gives the images their
//! compression). Features, instance ids and other extra properties have no place in the format.

use std::io::Read;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::gaussians::{inverse_sigmoid, sh_coeffs, sigmoid, to_u8, GaussianCloud};

const WRITE_VERSION: u32 = 2;
const CODEBOOK_SIZE: usize = 256;
/// The palette of the higher SH bands: as PlayCanvas's writer sizes it, the largest power of two
/// times 1024 up to n, at most 65536 (v2 labels are 16 bits); up to 1024 Gaussians each get
/// their own entry.
pub fn sh_palette_size(n: usize) -> usize {
    if n <= 1024 {
        n
    } else {
        (1usize << (n / 1024).ilog2()).min(64) * 1024
    }
}
/// Vectors the coarse k-means iterations fit on (a Morton-strided sample of the Gaussians);
/// every Gaussian is then labelled with its nearest entry.
const KMEANS_SAMPLE: usize = 16384;
const KMEANS_ITERATIONS: usize = 6;
const CODEBOOK_ITERATIONS: usize = 20;
/// The largest side of a WebP image.
const MAX_SIDE: usize = 16383;
/// Palette entries per row of the centroid image (fixed by the format: readers infer the SH
/// bands from its width, 64 × coefficients per channel).
const CENTROIDS_PER_ROW: usize = 64;

/// The description beside the images: at the root of a bundle, or in a SOG folder.
pub const META: &str = "meta.json";

const NAMES: [&str; 7] = ["means_l.webp", "means_u.webp", "quats.webp", "scales.webp", "sh0.webp", "shN_centroids.webp", "shN_labels.webp"];

#[derive(Serialize, Deserialize)]
struct Meta {
    version: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    asset: Option<Asset>,
    count: usize,
    means: Means,
    scales: Coded,
    quats: Files,
    sh0: Coded,
    #[serde(rename = "shN", default, skip_serializing_if = "Option::is_none")]
    sh_rest: Option<ShPalette>,
}

#[derive(Serialize, Deserialize)]
struct Asset {
    #[serde(default)]
    generator: String,
}

#[derive(Serialize, Deserialize)]
struct Means {
    mins: [f64; 3],
    maxs: [f64; 3],
    files: Vec<String>,
}

#[derive(Serialize, Deserialize)]
struct Coded {
    codebook: Vec<f64>,
    files: Vec<String>,
}

#[derive(Serialize, Deserialize)]
struct Files {
    files: Vec<String>,
}

#[derive(Serialize, Deserialize)]
struct ShPalette {
    count: usize,
    bands: u32,
    codebook: Vec<f64>,
    files: Vec<String>,
}

/// Encodes `cloud` as a bundled `.sog` (a ZIP of the images and `meta.json`). Fails on an empty
/// cloud or non-finite values, naming the Gaussian.
pub fn encode(cloud: &GaussianCloud) -> Result<Vec<u8>, String> {
    cloud.validate()?;
    let n = cloud.len();
    if n == 0 {
        return Err("no Gaussians to write: a SOG file cannot hold an empty scene".into());
    }
    cloud.check_finite()?;
    let order = morton_order(&cloud.means);
    let (width, height) = image_size(n)?;
    let rgba = || vec![0u8; width * height * 4];
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    let mut webp = |name: &str, pixels: &[u8], w: usize, h: usize| -> Result<(), String> {
        files.push((name.to_string(), encode_webp(pixels, w, h).map_err(|e| format!("{name}: {e}"))?));
        Ok(())
    };

    // Positions: 16 bits per axis of the log-transformed coordinate.
    let mut mins = [f64::INFINITY; 3];
    let mut maxs = [f64::NEG_INFINITY; 3];
    for m in &cloud.means {
        for a in 0..3 {
            mins[a] = mins[a].min(log_transform(m[a]));
            maxs[a] = maxs[a].max(log_transform(m[a]));
        }
    }
    let (mut low, mut high) = (rgba(), rgba());
    for (slot, &g) in order.iter().enumerate() {
        for a in 0..3 {
            let span = maxs[a] - mins[a];
            let q = if span > 0.0 { ((log_transform(cloud.means[g][a]) - mins[a]) / span * 65535.0).round().clamp(0.0, 65535.0) as u32 } else { 0 };
            low[slot * 4 + a] = (q & 0xff) as u8;
            high[slot * 4 + a] = (q >> 8) as u8;
        }
        low[slot * 4 + 3] = 255;
        high[slot * 4 + 3] = 255;
    }
    webp(NAMES[0], &low, width, height)?;
    webp(NAMES[1], &high, width, height)?;

    let mut quats = rgba();
    for (slot, &g) in order.iter().enumerate() {
        quats[slot * 4..slot * 4 + 4].copy_from_slice(&pack_rotation(cloud.rotations[g]));
    }
    webp(NAMES[2], &quats, width, height)?;

    let scale_book = Codebook1d::fit(cloud.log_scales.iter().flatten().copied().collect());
    let mut scales = rgba();
    for (slot, &g) in order.iter().enumerate() {
        for a in 0..3 {
            scales[slot * 4 + a] = scale_book.index(cloud.log_scales[g][a]);
        }
        scales[slot * 4 + 3] = 255;
    }
    webp(NAMES[3], &scales, width, height)?;

    let k = sh_coeffs(cloud.sh_degree);
    let dc = |g: usize, c: usize| cloud.sh[g * k * 3 + c];
    let dc_book = Codebook1d::fit((0..n).flat_map(|g| (0..3).map(move |c| dc(g, c))).collect());
    let mut sh0 = rgba();
    for (slot, &g) in order.iter().enumerate() {
        for c in 0..3 {
            sh0[slot * 4 + c] = dc_book.index(dc(g, c));
        }
        sh0[slot * 4 + 3] = to_u8(sigmoid(cloud.opacity_logits[g]) * 255.0);
    }
    webp(NAMES[4], &sh0, width, height)?;

    // Bands that hold only zeros (a model trained to a lower degree than it stores) are left out.
    let degree = (1..=cloud.sh_degree).rev().find(|&d| (0..n).any(|g| (sh_coeffs(d - 1)..sh_coeffs(d)).any(|j| (0..3).any(|c| cloud.sh[(g * k + j) * 3 + c] != 0.0)))).unwrap_or(0);
    let sh_rest = if degree > 0 {
        let coeffs = sh_coeffs(degree) - 1;
        let dim = 3 * coeffs;
        // The format's order: channel-major, f_rest_{c·coeffs + j}.
        let vectors: Vec<f32> = order.iter().flat_map(|&g| (0..3).flat_map(move |c| (0..coeffs).map(move |j| cloud.sh[(g * k + 1 + j) * 3 + c]))).collect();
        let (values, labels) = palette(&vectors, dim, sh_palette_size(n));
        let entries = values.len() / dim;
        if entries > 1 << 16 {
            return Err(format!("{entries} SH palette entries, more than the 65536 a version 2 label can name"));
        }
        let book = Codebook1d::fit(values.clone());
        let rows = entries.div_ceil(CENTROIDS_PER_ROW);
        let mut centroids = vec![0u8; CENTROIDS_PER_ROW * coeffs * rows * 4];
        for e in 0..entries {
            for j in 0..coeffs {
                let texel = (e * coeffs + j) * 4;
                for c in 0..3 {
                    centroids[texel + c] = book.index(values[e * dim + c * coeffs + j]);
                }
                centroids[texel + 3] = 255;
            }
        }
        webp(NAMES[5], &centroids, CENTROIDS_PER_ROW * coeffs, rows)?;
        let mut label_image = rgba();
        for (slot, &l) in labels.iter().enumerate() {
            label_image[slot * 4] = (l & 0xff) as u8;
            label_image[slot * 4 + 1] = (l >> 8) as u8;
            label_image[slot * 4 + 3] = 255;
        }
        webp(NAMES[6], &label_image, width, height)?;
        Some(ShPalette { count: entries, bands: degree, codebook: book.as_json(), files: vec![NAMES[5].into(), NAMES[6].into()] })
    } else {
        None
    };

    let meta = Meta {
        version: WRITE_VERSION,
        asset: Some(Asset { generator: format!("unilift {}", env!("CARGO_PKG_VERSION")) }),
        count: n,
        means: Means { mins, maxs, files: vec![NAMES[0].into(), NAMES[1].into()] },
        scales: Coded { codebook: scale_book.as_json(), files: vec![NAMES[3].into()] },
        quats: Files { files: vec![NAMES[2].into()] },
        sh0: Coded { codebook: dc_book.as_json(), files: vec![NAMES[4].into()] },
        sh_rest,
    };
    files.push((META.into(), serde_json::to_vec(&meta).map_err(|e| e.to_string())?));
    Ok(zip_stored(&files))
}

/// Decodes a bundled `.sog`.
pub fn decode(bytes: &[u8]) -> Result<GaussianCloud, String> {
    let entries = unzip(bytes)?;
    let find = |name: &str| entries.iter().find(|(n, _)| n == name).map(|(_, b)| b.as_slice());
    let meta = find(META).ok_or("no meta.json at the root of the archive (not a bundled SOG)")?;
    decode_with(meta, |name| find(name).map(<[u8]>::to_vec).ok_or_else(|| format!("the archive has no {name}, which meta.json names")))
}

/// Decodes a SOG folder through its `meta.json`: the images lie beside it.
pub fn decode_folder(meta_path: &std::path::Path) -> Result<GaussianCloud, String> {
    let meta = std::fs::read(meta_path).map_err(|e| e.to_string())?;
    let dir = meta_path.parent().unwrap_or(std::path::Path::new("."));
    decode_with(&meta, |name| std::fs::read(dir.join(name)).map_err(|e| format!("{}: {e}", dir.join(name).display())))
}

fn decode_with(meta: &[u8], load: impl Fn(&str) -> Result<Vec<u8>, String>) -> Result<GaussianCloud, String> {
    let value: serde_json::Value = serde_json::from_slice(meta).map_err(|e| format!("meta.json is not JSON: {e}"))?;
    let version = match value.get("version") {
        None => return Err("meta.json has no version: a first-generation SOG (\"SOGS\"), which this reader does not take; convert it with PlayCanvas's splat-transform".into()),
        Some(v) => v.as_u64().ok_or_else(|| format!("meta.json: version {v} is not a whole number"))?,
    };
    if !(2..=3).contains(&version) {
        return Err(format!("SOG version {version} is not supported (2 and 3 are)"));
    }
    let meta: Meta = serde_json::from_value(value).map_err(|e| format!("meta.json: {e}"))?;
    let n = meta.count;
    if n == 0 {
        return Err("meta.json: count is 0".into());
    }
    let image = |files: &[String], i: usize, what: &str| -> Result<(usize, usize, Vec<u8>), String> {
        let name = files.get(i).ok_or_else(|| format!("meta.json: {what} names no file {}", i + 1))?;
        decode_image(&load(name)?).map_err(|e| format!("{name}: {e}"))
    };
    let per_gaussian = |files: &[String], i: usize, what: &str| -> Result<Vec<u8>, String> {
        let (w, h, pixels) = image(files, i, what)?;
        if w * h < n {
            return Err(format!("{}: {w}×{h} pixels, fewer than the {n} Gaussians meta.json counts", files[i]));
        }
        Ok(pixels)
    };
    let codebook = |values: &[f64], what: &str| -> Result<Vec<f32>, String> {
        if values.len() != CODEBOOK_SIZE || !values.iter().all(|v| v.is_finite()) {
            return Err(format!("meta.json: the {what} codebook has {} values, expected {CODEBOOK_SIZE} finite ones", values.len()));
        }
        Ok(values.iter().map(|&v| v as f32).collect())
    };
    let low = per_gaussian(&meta.means.files, 0, "means")?;
    let high = per_gaussian(&meta.means.files, 1, "means")?;
    let quats = per_gaussian(&meta.quats.files, 0, "quats")?;
    let scales = per_gaussian(&meta.scales.files, 0, "scales")?;
    let sh0 = per_gaussian(&meta.sh0.files, 0, "sh0")?;
    let scale_book = codebook(&meta.scales.codebook, "scales")?;
    let dc_book = codebook(&meta.sh0.codebook, "sh0")?;

    let degree = meta.sh_rest.as_ref().map_or(0, |s| s.bands);
    if degree > 3 {
        return Err(format!("meta.json: {degree} SH bands; this tool holds at most 3"));
    }
    let k = sh_coeffs(degree);
    let mut cloud = GaussianCloud { sh_degree: degree, sh: vec![0.0; n * k * 3], ..Default::default() };
    for g in 0..n {
        let p = g * 4;
        cloud.means.push(std::array::from_fn(|a| {
            let q = (high[p + a] as u32) << 8 | low[p + a] as u32;
            let t = meta.means.mins[a] + (meta.means.maxs[a] - meta.means.mins[a]) * q as f64 / 65535.0;
            (t.signum() * (t.abs().exp() - 1.0)) as f32
        }));
        cloud.log_scales.push(std::array::from_fn(|a| scale_book[scales[p + a] as usize]));
        let q = [quats[p], quats[p + 1], quats[p + 2], quats[p + 3]];
        cloud.rotations.push(if version == 2 { unpack_rotation_v2(q) } else { unpack_rotation_v3(q) });
        let alpha = sh0[p + 3] as f32;
        // Byte 0 or 255 would give an infinite logit: keep half a step inside.
        let opacity = if version == 2 { alpha.clamp(0.5, 254.5) / 255.0 } else { (alpha.max(0.5) / 204.0).powi(2).min(254.5 / 255.0) };
        cloud.opacity_logits.push(inverse_sigmoid(opacity));
        for c in 0..3 {
            cloud.sh[g * k * 3 + c] = dc_book[sh0[p + c] as usize];
        }
    }
    if let Some(rest) = &meta.sh_rest {
        let coeffs = k - 1;
        let book = codebook(&rest.codebook, "shN")?;
        let (w, h, centroids) = image(&rest.files, 0, "shN")?;
        if w != CENTROIDS_PER_ROW * coeffs || w * h < rest.count * coeffs {
            return Err(format!("{}: {w}×{h} pixels, expected {} wide and room for {} palette entries", rest.files[0], CENTROIDS_PER_ROW * coeffs, rest.count));
        }
        let labels = per_gaussian(&rest.files, 1, "shN")?;
        for g in 0..n {
            let p = g * 4;
            let mut label = labels[p] as usize | (labels[p + 1] as usize) << 8;
            if version == 3 {
                label |= (labels[p + 2] as usize) << 16;
            }
            if label >= rest.count {
                return Err(format!("{}: Gaussian {g} has palette label {label}, but the palette has {} entries", rest.files[1], rest.count));
            }
            for j in 0..coeffs {
                let texel = (label * coeffs + j) * 4;
                for c in 0..3 {
                    cloud.sh[(g * k + 1 + j) * 3 + c] = book[centroids[texel + c] as usize];
                }
            }
        }
    }
    cloud.validate()?;
    Ok(cloud)
}

fn log_transform(v: f32) -> f64 {
    let v = v as f64;
    v.signum() * (v.abs() + 1.0).ln()
}

/// Image sides for `n` Gaussians, both multiples of 4 and about square (as PlayCanvas's writer).
fn image_size(n: usize) -> Result<(usize, usize), String> {
    let width = ((n as f64).sqrt() / 4.0).ceil() as usize * 4;
    let height = n.div_ceil(width).div_ceil(4) * 4;
    if width > MAX_SIDE || height > MAX_SIDE {
        return Err(format!("{n} Gaussians need {width}×{height} images, beyond WebP's {MAX_SIDE} pixels a side"));
    }
    Ok((width, height))
}

/// Indices of `means` sorted by their 30-bit Morton code within the bounding box.
fn morton_order(means: &[[f32; 3]]) -> Vec<usize> {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for m in means {
        for a in 0..3 {
            lo[a] = lo[a].min(m[a]);
            hi[a] = hi[a].max(m[a]);
        }
    }
    let spread = |v: u32| {
        let mut x = v & 0x3ff;
        x = (x | (x << 16)) & 0x0300_00ff;
        x = (x | (x << 8)) & 0x0300_f00f;
        x = (x | (x << 4)) & 0x030c_30c3;
        (x | (x << 2)) & 0x0924_9249
    };
    let code = |m: &[f32; 3]| {
        let q: [u32; 3] = std::array::from_fn(|a| {
            let len = hi[a] - lo[a];
            if len > 0.0 {
                (((m[a] - lo[a]) / len * 1024.0) as u32).min(1023)
            } else {
                0
            }
        });
        spread(q[0]) | spread(q[1]) << 1 | spread(q[2]) << 2
    };
    let mut order: Vec<usize> = (0..means.len()).collect();
    order.sort_by_key(|&i| code(&means[i]));
    order
}

/// v2's smallest three: the other components of the unit quaternion (w, x, y, z), made
/// positive-largest and scaled by √2 into [-1, 1], in 8 bits each; alpha 252 + the index of the
/// largest.
fn pack_rotation(q: [f32; 4]) -> [u8; 4] {
    let v = crate::model::gaussians::unit_rotation(q);
    let largest = (0..4).fold(0, |best, i| if v[i].abs() > v[best].abs() { i } else { best });
    let scale = if v[largest] < 0.0 { -std::f32::consts::SQRT_2 } else { std::f32::consts::SQRT_2 };
    let mut out = [0u8; 4];
    for (o, i) in (0..4).filter(|&i| i != largest).enumerate() {
        out[o] = to_u8((v[i] * scale * 0.5 + 0.5) * 255.0);
    }
    out[3] = 252 + largest as u8;
    out
}

fn unpack_rotation_v2(p: [u8; 4]) -> [f32; 4] {
    if p[3] < 252 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    let c = [p[0], p[1], p[2]].map(|b| (b as f32 / 255.0 - 0.5) * std::f32::consts::SQRT_2);
    let d = (1.0 - c.iter().map(|x| x * x).sum::<f32>()).max(0.0).sqrt();
    let largest = (p[3] - 252) as usize;
    let mut q = [0.0; 4];
    let mut rest = c.iter();
    for (i, slot) in q.iter_mut().enumerate() {
        *slot = if i == largest { d } else { *rest.next().unwrap_or(&0.0) };
    }
    q
}

/// v3: the exponential map p = (2/π)·θ·axis (θ half the rotation angle), 8 bits per component.
fn unpack_rotation_v3(p: [u8; 4]) -> [f32; 4] {
    let v = [p[0], p[1], p[2]].map(|b| (b as f32 - 128.0) / 127.0);
    let r = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    let t = std::f32::consts::FRAC_PI_2 * r;
    let k = if r > 1e-12 { t.sin() / r } else { std::f32::consts::FRAC_PI_2 };
    [t.cos(), v[0] * k, v[1] * k, v[2] * k]
}

/// A sorted 256-entry codebook of scalars: weighted 1-D k-means over a histogram of the values
/// (`HISTOGRAM_BINS` even bins between the extremes, each weighing √count, as PlayCanvas's
/// quantiser weighs them) with `TAIL_ENTRIES` of the entries kept back, then given one by one to
/// the value farthest from every entry. K-means alone pulls a sparse tail (the few largest
/// Gaussians' log-scales) into one mean far from its ends; the held-back entries keep the
/// worst error near that of an even grid over the range.
struct Codebook1d {
    centres: Vec<f32>,
}

const HISTOGRAM_BINS: usize = 2048;
const TAIL_ENTRIES: usize = 32;

impl Codebook1d {
    fn fit(mut values: Vec<f32>) -> Codebook1d {
        values.sort_by(f32::total_cmp);
        // The histogram weighs every occurrence, so only a set of few distinct values is
        // deduplicated (it is its own codebook).
        if values.windows(2).filter(|w| w[0] != w[1]).count() < CODEBOOK_SIZE {
            values.dedup();
            let last = *values.last().unwrap_or(&0.0);
            values.resize(CODEBOOK_SIZE, last);
            return Codebook1d { centres: values };
        }
        let (lo, hi) = (values[0] as f64, values[values.len() - 1] as f64);
        let mut sums = vec![0.0f64; HISTOGRAM_BINS];
        let mut counts = vec![0usize; HISTOGRAM_BINS];
        for &v in &values {
            let b = (((v as f64 - lo) / (hi - lo) * HISTOGRAM_BINS as f64) as usize).min(HISTOGRAM_BINS - 1);
            sums[b] += v as f64;
            counts[b] += 1;
        }
        // (position, weight) of each bin in use, in increasing order.
        let bins: Vec<(f64, f64)> = sums.iter().zip(&counts).filter(|(_, &c)| c > 0).map(|(&s, &c)| (s / c as f64, (c as f64).sqrt())).collect();
        if bins.len() <= CODEBOOK_SIZE {
            let mut centres: Vec<f32> = bins.iter().map(|b| b.0 as f32).collect();
            let last = *centres.last().unwrap_or(&0.0);
            centres.resize(CODEBOOK_SIZE, last);
            return Codebook1d { centres };
        }
        // Start at weighted quantiles, then Lloyd: bins and centres are sorted, so each centre's
        // bins are a run.
        let fitted = CODEBOOK_SIZE - TAIL_ENTRIES;
        let total: f64 = bins.iter().map(|b| b.1).sum();
        let mut centres = Vec::with_capacity(CODEBOOK_SIZE);
        let mut acc = 0.0;
        for &(x, w) in &bins {
            acc += w;
            while centres.len() < fitted && acc >= (centres.len() as f64 + 0.5) * total / fitted as f64 {
                centres.push(x);
            }
        }
        centres.dedup();
        for _ in 0..CODEBOOK_ITERATIONS {
            let mut next: Vec<f64> = Vec::with_capacity(CODEBOOK_SIZE);
            let (mut c, mut sum, mut weight) = (0, 0.0, 0.0);
            for &(x, w) in &bins {
                while c + 1 < centres.len() && x > 0.5 * (centres[c] + centres[c + 1]) {
                    if weight > 0.0 {
                        next.push(sum / weight);
                    }
                    (c, sum, weight) = (c + 1, 0.0, 0.0);
                }
                sum += w * x;
                weight += w;
            }
            next.push(sum / weight);
            next.dedup();
            let converged = next == centres;
            centres = next;
            if converged {
                break;
            }
        }
        // The held-back entries (and any k-means merged away) go to the worst-served bins.
        while centres.len() < CODEBOOK_SIZE {
            let gap = |x: f64| {
                let i = centres.partition_point(|&c| c < x);
                let below = if i > 0 { x - centres[i - 1] } else { f64::INFINITY };
                let above = if i < centres.len() { centres[i] - x } else { f64::INFINITY };
                below.min(above)
            };
            let (worst, error) = bins.iter().map(|b| (b.0, gap(b.0))).fold((0.0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
            if error <= 0.0 {
                break;
            }
            let at = centres.partition_point(|&c| c < worst);
            centres.insert(at, worst);
        }
        let mut centres: Vec<f32> = centres.iter().map(|&c| c as f32).collect();
        centres.dedup();
        let last = *centres.last().unwrap_or(&0.0);
        centres.resize(CODEBOOK_SIZE, last);
        Codebook1d { centres }
    }

    fn index(&self, v: f32) -> u8 {
        let i = self.centres.partition_point(|&c| c < v);
        let best = if i == 0 {
            0
        } else if i == self.centres.len() || v - self.centres[i - 1] <= self.centres[i] - v {
            i - 1
        } else {
            i
        };
        best as u8
    }

    fn as_json(&self) -> Vec<f64> {
        self.centres.iter().map(|&c| c as f64).collect()
    }
}

/// A palette of at most `k` entries for `dim`-vectors, and each vector's entry: two levels of
/// k-means (about √k coarse cells, then each cell's share of the `k` entries within it), so that
/// labelling a vector compares it with about 2√k entries instead of `k`.
fn palette(vectors: &[f32], dim: usize, k: usize) -> (Vec<f32>, Vec<u32>) {
    let n = vectors.len() / dim;
    // Few distinct vectors (copies, pastes, constant bands) are their own palette, exactly; and
    // no cell is given more entries than it has distinct vectors, which k-means could not use
    // and would pay for on every member.
    let (distinct, copy_of) = distinct_vectors(vectors, dim);
    if distinct.len() <= k {
        let entries = distinct.iter().flat_map(|&i| vectors[i as usize * dim..(i as usize + 1) * dim].iter().copied()).collect();
        return (entries, copy_of);
    }
    let coarse = ((k as f64).sqrt().ceil() as usize).max(1);
    let (_, cells) = kmeans(vectors, dim, coarse, KMEANS_SAMPLE);
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); coarse];
    for (i, &c) in cells.iter().enumerate() {
        members[c as usize].push(i);
    }
    let sizes: Vec<usize> = members.iter().map(Vec::len).collect();
    let mut counts = entries_per_cell(&sizes, k);
    for (count, idx) in counts.iter_mut().zip(&members) {
        let distinct_here: std::collections::HashSet<u32> = idx.iter().map(|&i| copy_of[i]).collect();
        *count = (*count).min(distinct_here.len());
    }
    let mut entries = Vec::with_capacity(k * dim);
    let mut labels = vec![0u32; n];
    for (cell, idx) in members.iter().enumerate() {
        if idx.is_empty() {
            continue;
        }
        let cell_vectors: Vec<f32> = idx.iter().flat_map(|&i| vectors[i * dim..(i + 1) * dim].iter().copied()).collect();
        let (centres, cell_labels) = kmeans(&cell_vectors, dim, counts[cell], 8 * counts[cell]);
        let offset = (entries.len() / dim) as u32;
        entries.extend_from_slice(&centres);
        for (&i, &l) in idx.iter().zip(&cell_labels) {
            labels[i] = offset + l;
        }
    }
    (entries, labels)
}

/// The distinct vectors (the index of each one's first occurrence) and, per vector, which of
/// them it equals (bit for bit).
fn distinct_vectors(vectors: &[f32], dim: usize) -> (Vec<u32>, Vec<u32>) {
    use std::hash::{Hash, Hasher};
    let n = vectors.len() / dim;
    let bits = |i: usize| vectors[i * dim..(i + 1) * dim].iter().map(|v| v.to_bits());
    let mut buckets: std::collections::HashMap<u64, Vec<u32>> = Default::default();
    let mut distinct: Vec<u32> = Vec::new();
    let mut copy_of = Vec::with_capacity(n);
    for i in 0..n {
        let mut hasher = std::collections::hash_map::DefaultHasher::new();
        bits(i).for_each(|b| b.hash(&mut hasher));
        let bucket = buckets.entry(hasher.finish()).or_default();
        let label = match bucket.iter().find(|&&d| bits(distinct[d as usize] as usize).eq(bits(i))) {
            Some(&d) => d,
            None => {
                distinct.push(i as u32);
                bucket.push(distinct.len() as u32 - 1);
                distinct.len() as u32 - 1
            }
        };
        copy_of.push(label);
    }
    (distinct, copy_of)
}

/// Each cell's share of `k` entries by its size (largest remainders): at least one for a cell in
/// use, never more than its size, and no more than `k` in all where there are no more cells
/// in use than `k`.
fn entries_per_cell(sizes: &[usize], k: usize) -> Vec<usize> {
    let n: usize = sizes.iter().sum();
    let shares: Vec<f64> = sizes.iter().map(|&len| k as f64 * len as f64 / n.max(1) as f64).collect();
    let mut counts: Vec<usize> = sizes.iter().zip(&shares).map(|(&len, &share)| if len == 0 { 0 } else { (share.floor() as usize).clamp(1, len) }).collect();
    // Cells given one entry for less than a share can push the sum past k: take those back
    // from the largest (v2 labels have 16 bits).
    while counts.iter().sum::<usize>() > k {
        match (0..sizes.len()).filter(|&c| counts[c] > 1).max_by_key(|&c| counts[c]) {
            Some(c) => counts[c] -= 1,
            None => break,
        }
    }
    let mut by_remainder: Vec<usize> = (0..sizes.len()).collect();
    by_remainder.sort_by(|&a, &b| (shares[b] - shares[b].floor()).total_cmp(&(shares[a] - shares[a].floor())));
    let mut left = k.saturating_sub(counts.iter().sum());
    while left > 0 {
        let before = left;
        for &c in &by_remainder {
            if left > 0 && counts[c] < sizes[c] {
                counts[c] += 1;
                left -= 1;
            }
        }
        if left == before {
            break;
        }
    }
    counts
}

/// k-means of `dim`-vectors into `k` entries (each vector its own where there are no more than
/// `k`): fitted on an evenly strided sample of at most `sample_cap` vectors, then every vector
/// labelled with its nearest entry. Returns (entries, labels).
fn kmeans(vectors: &[f32], dim: usize, k: usize, sample_cap: usize) -> (Vec<f32>, Vec<u32>) {
    let n = vectors.len() / dim;
    if n <= k {
        return (vectors.to_vec(), (0..n as u32).collect());
    }
    let row = |data: &[f32], i: usize| data[i * dim..(i + 1) * dim].to_vec();
    let strided = |from: usize, count: usize| -> Vec<usize> { (0..count).map(|i| i * from / count).collect() };
    let sample: Vec<f32> = strided(n, sample_cap.clamp(k, n)).into_iter().flat_map(|i| row(vectors, i)).collect();
    let s = sample.len() / dim;
    let mut centroids: Vec<f32> = strided(s, k).into_iter().flat_map(|i| row(&sample, i)).collect();
    for _ in 0..KMEANS_ITERATIONS {
        let labels = nearest(&sample, &centroids, dim);
        let mut sums = vec![0.0f64; k * dim];
        let mut counts = vec![0usize; k];
        for (i, &l) in labels.iter().enumerate() {
            counts[l as usize] += 1;
            for d in 0..dim {
                sums[l as usize * dim + d] += sample[i * dim + d] as f64;
            }
        }
        for c in 0..k {
            // An empty entry keeps its place.
            if counts[c] > 0 {
                for d in 0..dim {
                    centroids[c * dim + d] = (sums[c * dim + d] / counts[c] as f64) as f32;
                }
            }
        }
    }
    let labels = nearest(vectors, &centroids, dim);
    (centroids, labels)
}

/// The nearest centroid (squared distance) of every vector, in parallel.
fn nearest(vectors: &[f32], centroids: &[f32], dim: usize) -> Vec<u32> {
    vectors
        .par_chunks_exact(dim)
        .map(|v| {
            let mut best = (f32::INFINITY, 0u32);
            for (c, centre) in centroids.chunks_exact(dim).enumerate() {
                let d = squared_distance(v, centre);
                if d < best.0 {
                    best = (d, c as u32);
                }
            }
            best.1
        })
        .collect()
}

/// Σ (a − b)², summed in eight independent lanes: a single running sum is a chain of dependent
/// adds that the compiler may not reorder, and it made labelling 100k Gaussians take seconds.
fn squared_distance(a: &[f32], b: &[f32]) -> f32 {
    let (a8, a_rest) = a.as_chunks::<8>();
    let (b8, b_rest) = b.as_chunks::<8>();
    let mut lanes = [0.0f32; 8];
    for (x, y) in a8.iter().zip(b8) {
        for i in 0..8 {
            let d = x[i] - y[i];
            lanes[i] += d * d;
        }
    }
    lanes.iter().sum::<f32>() + a_rest.iter().zip(b_rest).map(|(x, y)| (x - y) * (x - y)).sum::<f32>()
}

fn encode_webp(rgba: &[u8], width: usize, height: usize) -> Result<Vec<u8>, String> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::webp::WebPEncoder::new_lossless(&mut out)
        .write_image(rgba, width as u32, height as u32, image::ExtendedColorType::Rgba8)
        .map_err(|e| format!("WebP encoding failed: {e}"))?;
    Ok(out)
}

/// Any image the `image` crate reads (lossless WebP in files PlayCanvas writes), as RGBA8.
fn decode_image(bytes: &[u8]) -> Result<(usize, usize, Vec<u8>), String> {
    let image = image::load_from_memory(bytes).map_err(|e| format!("not a readable image: {e}"))?.to_rgba8();
    Ok((image.width() as usize, image.height() as usize, image.into_raw()))
}

/// A ZIP of stored (uncompressed) entries: WebP is compressed already. No archive comment and no
/// Zip64, as PlayCanvas's readers expect (they look for the end record 22 bytes from the end).
fn zip_stored(files: &[(String, Vec<u8>)]) -> Vec<u8> {
    const UTF8_NAMES: u16 = 0x0800;
    const VERSION_NEEDED: u16 = 20;
    // 1980-01-01 00:00 in MS-DOS form: the same bytes for the same model.
    const DOS_DATE: u16 = 0x0021;
    let mut out = Vec::new();
    let mut central = Vec::new();
    let u16le = |v: &mut Vec<u8>, x: u16| v.extend_from_slice(&x.to_le_bytes());
    let u32le = |v: &mut Vec<u8>, x: u32| v.extend_from_slice(&x.to_le_bytes());
    for (name, data) in files {
        let (crc, size, offset) = (super::crc32(data), data.len() as u32, out.len() as u32);
        u32le(&mut out, 0x0403_4b50);
        for x in [VERSION_NEEDED, UTF8_NAMES, 0, 0, DOS_DATE] {
            u16le(&mut out, x);
        }
        for x in [crc, size, size] {
            u32le(&mut out, x);
        }
        u16le(&mut out, name.len() as u16);
        u16le(&mut out, 0);
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(data);

        u32le(&mut central, 0x0201_4b50);
        for x in [VERSION_NEEDED, VERSION_NEEDED, UTF8_NAMES, 0, 0, DOS_DATE] {
            u16le(&mut central, x);
        }
        for x in [crc, size, size] {
            u32le(&mut central, x);
        }
        for x in [name.len() as u16, 0, 0, 0, 0] {
            u16le(&mut central, x);
        }
        u32le(&mut central, 0);
        u32le(&mut central, offset);
        central.extend_from_slice(name.as_bytes());
    }
    let (central_offset, central_size) = (out.len() as u32, central.len() as u32);
    out.extend_from_slice(&central);
    u32le(&mut out, 0x0605_4b50);
    for x in [0, 0, files.len() as u16, files.len() as u16] {
        u16le(&mut out, x);
    }
    u32le(&mut out, central_size);
    u32le(&mut out, central_offset);
    u16le(&mut out, 0);
    out
}

/// The entries of a ZIP (stored or deflated), each checked against its CRC.
fn unzip(bytes: &[u8]) -> Result<Vec<(String, Vec<u8>)>, String> {
    const END: u32 = 0x0605_4b50;
    let u16_at = |o: usize| -> Result<usize, String> { bytes.get(o..o + 2).map(|b| u16::from_le_bytes([b[0], b[1]]) as usize).ok_or_else(|| "the archive is truncated".to_string()) };
    let u32_at = |o: usize| -> Result<u32, String> { bytes.get(o..o + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])).ok_or_else(|| "the archive is truncated".to_string()) };
    // The end record is 22 bytes plus a comment of up to 65535.
    let end = (0..=bytes.len().saturating_sub(22)).rev().take(65536).find(|&o| u32_at(o) == Ok(END)).ok_or("not a ZIP archive (no end-of-archive record): a bundled .sog is a ZIP")?;
    let entries = u16_at(end + 10)?;
    let mut at = u32_at(end + 16)? as usize;
    if at == 0xffff_ffff || entries == 0xffff {
        return Err("a Zip64 archive, which SOG bundles are not".into());
    }
    let mut out = Vec::with_capacity(entries);
    for _ in 0..entries {
        if u32_at(at)? != 0x0201_4b50 {
            return Err(format!("a broken central directory at byte {at}"));
        }
        let method = u16_at(at + 10)?;
        let crc = u32_at(at + 16)?;
        let packed = u32_at(at + 20)? as usize;
        let size = u32_at(at + 24)? as usize;
        let (name_len, extra_len, comment_len) = (u16_at(at + 28)?, u16_at(at + 30)?, u16_at(at + 32)?);
        let local = u32_at(at + 42)? as usize;
        let name = String::from_utf8_lossy(bytes.get(at + 46..at + 46 + name_len).ok_or("the archive is truncated")?).into_owned();
        at += 46 + name_len + extra_len + comment_len;
        if u32_at(local)? != 0x0403_4b50 {
            return Err(format!("{name}: no local header where the directory points"));
        }
        let start = local + 30 + u16_at(local + 26)? + u16_at(local + 28)?;
        let raw = bytes.get(start..start + packed).ok_or_else(|| format!("{name}: the archive is truncated"))?;
        let data = match method {
            0 => raw.to_vec(),
            8 => {
                let mut data = Vec::with_capacity(size);
                flate2::read::DeflateDecoder::new(raw).take(size as u64 + 1).read_to_end(&mut data).map_err(|e| format!("{name}: {e}"))?;
                data
            }
            m => return Err(format!("{name}: compression method {m}; only stored and deflated entries are read")),
        };
        if data.len() != size || super::crc32(&data) != crc {
            return Err(format!("{name}: the entry's data does not match its size or CRC (a damaged archive)"));
        }
        out.push((name, data));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::spz::tests::{quat, varied};

    /// The original Gaussians in the file's order.
    fn in_file_order(cloud: &GaussianCloud) -> GaussianCloud {
        cloud.gather(&morton_order(&cloud.means))
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn round_trip_within_the_quantisation_steps() {
        let cloud = varied(700);
        let bytes = encode(&cloud).unwrap();
        let back = decode(&bytes).unwrap();
        let want = in_file_order(&cloud);
        assert_eq!((back.len(), back.sh_degree), (700, 3));
        for g in 0..want.len() {
            for a in 0..3 {
                // 16 bits of ln(|v| + 1): |dv| ≈ (|v| + 1) · span / 65535.
                let v = want.means[g][a];
                assert!((back.means[g][a] - v).abs() <= (v.abs() + 1.0) * 4.0 / 65535.0, "position {g}: {} vs {v}", back.means[g][a]);
            }
            // 256 codes over the 2100 log-scales, spread over 2 to 4 units.
            assert!(max_abs_diff(&back.log_scales[g], &want.log_scales[g]) < 0.03, "scale {g}: {:?} vs {:?}", back.log_scales[g], want.log_scales[g]);
            let (a, b) = (quat(want.rotations[g]), quat(back.rotations[g]));
            assert!(a.dot(b).abs() > 0.999, "rotation {g}: {a} vs {b}");
            assert!((sigmoid(back.opacity_logits[g]) - sigmoid(want.opacity_logits[g])).abs() <= 0.5 / 255.0 + 1e-4, "opacity {g}");
        }
        // 700 Gaussians fit the palette: every SH coefficient is only one codebook step away.
        assert!(max_abs_diff(&back.sh, &want.sh) < 0.01, "SH differ by {}", max_abs_diff(&back.sh, &want.sh));
    }

    #[test]
    fn reads_a_file_that_playcanvas_splat_transform_wrote() {
        // tests/data: 256 random Gaussians at SH degree 3 and the SOG that PlayCanvas's
        // splat-transform 2.7.1 wrote of them (`splat-transform -g cpu X.ply X.sog`), in its own
        // Morton order.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
        let want = crate::model::ply::read_ply(&dir.join("splat-transform-256.ply")).unwrap();
        let got = decode(&std::fs::read(dir.join("splat-transform-256.sog")).unwrap()).unwrap();
        assert_eq!((got.len(), got.sh_degree), (256, 3));
        let k = 48;
        for g in 0..got.len() {
            let distance = |i: usize| (0..3).map(|a| (got.means[g][a] - want.means[i][a]).powi(2)).sum::<f32>().sqrt();
            let w = (0..want.len()).min_by(|&a, &b| distance(a).total_cmp(&distance(b))).unwrap();
            assert!(distance(w) < 5e-4, "Gaussian {g}: nearest source {w} at {}", distance(w));
            assert!(max_abs_diff(&got.log_scales[g], &want.log_scales[w]) < 0.01, "scale {g}");
            assert!((sigmoid(got.opacity_logits[g]) - sigmoid(want.opacity_logits[w])).abs() < 0.005, "opacity {g}");
            assert!(quat(got.rotations[g]).dot(quat(want.rotations[w])).abs() > 0.9998, "rotation {g}");
            assert!(max_abs_diff(&got.sh[g * k..g * k + 3], &want.sh[w * k..w * k + 3]) < 0.01, "DC {g}");
            assert!(max_abs_diff(&got.sh[g * k + 3..(g + 1) * k], &want.sh[w * k + 3..(w + 1) * k]) < 0.005, "SH {g}");
        }
    }

    #[test]
    fn a_folder_of_the_bundle_s_files_reads_the_same() {
        let cloud = varied(50).with_sh_degree(1);
        let bytes = encode(&cloud).unwrap();
        let dir = crate::scene::test_util::temp_dir("sog-folder");
        assert!(!crate::model::is_sog_folder(&dir));
        for (name, data) in unzip(&bytes).unwrap() {
            std::fs::write(dir.join(name), data).unwrap();
        }
        // The folder, or its meta.json, is the model.
        assert!(crate::model::is_sog_folder(&dir));
        assert_eq!(crate::model::model_path(&dir), dir.join("meta.json"));
        let from_folder = crate::model::read_model_file(&crate::model::model_path(&dir)).unwrap();
        assert_eq!(from_folder, decode(&bytes).unwrap());
        std::fs::remove_file(dir.join("sh0.webp")).unwrap();
        let err = crate::model::read_model_file(&dir.join("meta.json")).unwrap_err().to_string();
        assert!(err.contains("meta.json") && err.contains("sh0.webp"), "{err}");
    }

    #[test]
    fn the_bundle_is_a_stored_zip_with_meta_json_last_and_no_comment() {
        let cloud = varied(40).with_sh_degree(0);
        let bytes = encode(&cloud).unwrap();
        assert_eq!(u32::from_le_bytes(bytes[bytes.len() - 22..bytes.len() - 18].try_into().unwrap()), 0x0605_4b50);
        let entries = unzip(&bytes).unwrap();
        let names: Vec<&str> = entries.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["means_l.webp", "means_u.webp", "quats.webp", "scales.webp", "sh0.webp", "meta.json"]);
        let meta: serde_json::Value = serde_json::from_slice(&entries[5].1).unwrap();
        assert_eq!(meta["version"], 2);
        assert_eq!(meta["count"], 40);
        assert!(meta.get("shN").is_none());
        assert_eq!(meta["scales"]["codebook"].as_array().unwrap().len(), 256);
        // 40 Gaussians: 8 × 8 images (sides multiples of 4, about square).
        let (w, h, pixels) = decode_image(&entries[0].1).unwrap();
        assert_eq!((w, h), (8, 8));
        // Pixels past the count stay zero; the others carry alpha 255.
        assert_eq!(&pixels[40 * 4..], &[0u8; 24 * 4][..]);
        assert!(pixels[..40 * 4].chunks(4).all(|p| p[3] == 255));
        let back = decode(&bytes).unwrap();
        assert_eq!((back.len(), back.sh_degree), (40, 0));
    }

    #[test]
    fn large_clouds_share_a_k_means_palette() {
        let n = 2 * 1024 + 500;
        let mut cloud = varied(n).with_sh_degree(1);
        // Eight colour families of view-dependence (plus noise): the palette captures them.
        let k = sh_coeffs(1) * 3;
        for g in 0..n {
            for j in 3..k {
                cloud.sh[g * k + j] = ((g % 8) as f32 - 3.5) * 0.1 + 0.002 * ((g * 31 + j) % 7) as f32;
            }
        }
        let back = decode(&encode(&cloud).unwrap()).unwrap();
        let want = in_file_order(&cloud);
        assert_eq!(back.sh_degree, 1);
        assert!(max_abs_diff(&back.sh, &want.sh) < 0.02, "SH differ by {}", max_abs_diff(&back.sh, &want.sh));
    }

    #[test]
    fn palette_entries_are_shared_by_cell_size_and_never_exceed_k() {
        // One large cell and many single vectors: each single one keeps its entry, the large
        // cell gives up what they take.
        let mut sizes = vec![1000];
        sizes.extend([1; 40]);
        sizes.push(0);
        let counts = entries_per_cell(&sizes, 64);
        assert_eq!(counts.iter().sum::<usize>(), 64);
        assert_eq!((counts[0], counts[1], counts[41]), (24, 1, 0));
        // Exactly by size where the shares are whole; never more than a cell holds.
        assert_eq!(entries_per_cell(&[300, 100, 0, 600], 10), vec![3, 1, 0, 6]);
        assert_eq!(entries_per_cell(&[2, 3], 100), vec![2, 3]);
        // A palette of a skewed set keeps to its size and every label names an entry.
        let mut vectors: Vec<f32> = (0..2900).flat_map(|i| [(i % 7) as f32 * 1e-3, (i % 11) as f32 * 1e-3, (i % 13) as f32 * 1e-3]).collect();
        vectors.extend((0..100).flat_map(|i| [10.0 * (i as f32 * 0.7).cos(), 10.0 * (i as f32 * 0.7).sin(), i as f32]));
        for k in [64, 1024] {
            let (entries, labels) = palette(&vectors, 3, k);
            assert!(entries.len() / 3 <= k, "{} entries for k = {k}", entries.len() / 3);
            assert!(labels.iter().all(|&l| (l as usize) < entries.len() / 3));
        }
    }

    #[test]
    fn few_distinct_vectors_are_their_own_palette() {
        // 20,000 vectors, three distinct: exact entries, at once (k-means over the copies used
        // to take minutes).
        let three = [[0.1f32, 0.2, 0.3], [0.5, -0.5, 0.0], [1.0, 1.0, 1.0]];
        let vectors: Vec<f32> = (0..20_000).flat_map(|i| three[(i * 7) % 3]).collect();
        let (entries, labels) = palette(&vectors, 3, 4096);
        assert_eq!(entries.len(), 9);
        for (i, &l) in labels.iter().enumerate() {
            assert_eq!(&entries[l as usize * 3..l as usize * 3 + 3], &three[(i * 7) % 3]);
        }
        // More distinct vectors than entries, most of them copies of one: every label is valid
        // and the copies' entry is exact.
        let mut skewed: Vec<f32> = (0..5000).flat_map(|_| three[0]).collect();
        skewed.extend((0..300).flat_map(|i| [i as f32, (i * i) as f32 * 1e-3, -(i as f32)]));
        let (entries, labels) = palette(&skewed, 3, 64);
        assert!(entries.len() / 3 <= 64);
        assert_eq!(&entries[labels[0] as usize * 3..labels[0] as usize * 3 + 3], &three[0]);
    }

    #[test]
    fn a_codebook_weighs_every_occurrence_of_a_value() {
        // 1000 values spread evenly over [0, 1) and 100,000 copies of one value between them:
        // weighed by its occurrences, that value gets an entry of its own (counted once, it
        // would share an entry with its neighbours, about 0.004 wide).
        let mut values: Vec<f32> = (0..1000).map(|i| i as f32 / 1000.0).collect();
        values.extend(std::iter::repeat_n(0.5017f32, 100_000));
        let book = Codebook1d::fit(values);
        let err = (book.centres[book.index(0.5017) as usize] - 0.5017).abs();
        assert!(err < 1e-4, "the repeated value is {err} from its entry");
    }

    #[test]
    fn codebooks_are_exact_for_few_values_and_close_for_many() {
        let few = Codebook1d::fit(vec![3.0, -1.0, 3.0, 0.5]);
        assert_eq!(few.centres.len(), 256);
        for v in [3.0, -1.0, 0.5] {
            assert_eq!(few.centres[few.index(v) as usize], v);
        }
        let values: Vec<f32> = (0..10_000).map(|i| ((i * 7919) % 10_000) as f32 / 1000.0).collect();
        let many = Codebook1d::fit(values.clone());
        assert!(many.centres.windows(2).all(|w| w[0] <= w[1]));
        let worst = values.iter().map(|&v| (many.centres[many.index(v) as usize] - v).abs()).fold(0.0, f32::max);
        // Uniform on [0, 10): 256 cells of about 0.04.
        assert!(worst < 0.03, "worst error {worst}");

        // A dense run and two sparse tails of three values each (a scene's few largest and
        // smallest Gaussians): each tail value keeps an entry of its own.
        let mut values: Vec<f32> = (0..3000).map(|i| -3.0 + 0.8 * ((i * 7919) % 3000) as f32 / 3000.0).collect();
        let tails = [-0.10f32, -0.15, -0.20, -6.3, -6.4, -6.5];
        values.extend(tails);
        let book = Codebook1d::fit(values);
        for v in tails {
            let err = (book.centres[book.index(v) as usize] - v).abs();
            assert!(err < 1e-4, "tail value {v} is {err} from its entry");
        }
    }

    #[test]
    fn rotations_of_both_versions_decode() {
        for q in [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, -1.0], [0.5, -0.5, 0.5, 0.5], [0.1, 0.7, -0.2, 0.3]] {
            let back = unpack_rotation_v2(pack_rotation(q));
            assert!(quat(q).dot(quat(back)).abs() > 0.9995, "{q:?} → {back:?}");
        }
        // v3's identity is (128, 128, 128); a half turn about z lies on the unit sphere.
        assert_eq!(unpack_rotation_v3([128, 128, 128, 255]), [1.0, 0.0, 0.0, 0.0]);
        let half_turn = unpack_rotation_v3([128, 128, 255, 255]);
        assert!(half_turn[0].abs() < 1e-6 && (half_turn[3] - 1.0).abs() < 1e-6, "{half_turn:?}");
    }

    #[test]
    fn a_position_range_that_decodes_to_infinity_is_refused() {
        // Finite in meta.json, infinite once un-log-transformed: read_model_file names the file.
        let dir = crate::scene::test_util::temp_dir("sog-inf");
        for (name, data) in unzip(&encode(&varied(30)).unwrap()).unwrap() {
            let data = if name == "meta.json" {
                let mut meta: serde_json::Value = serde_json::from_slice(&data).unwrap();
                meta["means"]["maxs"][0] = serde_json::json!(1e308);
                serde_json::to_vec(&meta).unwrap()
            } else {
                data
            };
            std::fs::write(dir.join(name), data).unwrap();
        }
        let err = crate::model::read_model_file(&dir.join("meta.json")).unwrap_err().to_string();
        assert!(err.contains("meta.json") && err.contains("non-finite position"), "{err}");
    }

    #[test]
    fn damaged_files_are_named_errors() {
        let cloud = varied(30).with_sh_degree(1);
        let bytes = encode(&cloud).unwrap();
        assert!(decode(b"not a zip").unwrap_err().contains("not a ZIP"));
        let mut flipped = bytes.clone();
        flipped[100] ^= 0xff;
        let err = decode(&flipped).unwrap_err();
        assert!(err.contains("CRC") || err.contains("means_l.webp"), "{err}");
        let truncated = &bytes[..bytes.len() / 2];
        assert!(decode(truncated).is_err());
        let v1 = zip_stored(&[("meta.json".into(), br#"{"means":{"shape":[1,3]}}"#.to_vec())]);
        assert!(decode(&v1).unwrap_err().contains("no version"));
        let v9 = zip_stored(&[("meta.json".into(), br#"{"version":9}"#.to_vec())]);
        assert!(decode(&v9).unwrap_err().contains("version 9"));
        let mut bad = cloud.clone();
        bad.log_scales[4][1] = f32::NAN;
        assert!(encode(&bad).unwrap_err().contains("Gaussian 4"));
        assert!(encode(&GaussianCloud::default()).unwrap_err().contains("empty"));
    }
}
