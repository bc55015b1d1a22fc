//! Niantic's SPZ: a gzipped, quantised splat file (FORMATS.md), about a fifteenth of a standard PLY.
//!
//! Writes version 3 (smallest-three rotations) with the reference library's default precision:
//! positions as 24-bit fixed point (12 fractional bits when the scene fits, fewer for larger
//! coordinates), log-scales, opacity and DC colour in 8 bits, SH bands 1 / 2–3 rounded to 5 / 4
//! bits. Reads versions 1–3. SPZ stores its data in RUB axes (x right, y up, z back); the 3DGS PLY
//! convention is RDF (COLMAP / OpenCV), so positions, rotations and the SH coefficients are
//! converted both ways, as the reference library does for PLY input. Features, instance ids and
//! other extra properties have no place in the format.

use std::io::{Read, Write};

use super::gaussians::{inverse_sigmoid, sh_coeffs, sigmoid, to_u8, GaussianCloud};

const MAGIC: u32 = 0x5053_474e; // "NGSP"
const VERSION: u32 = 3;
const HEADER_BYTES: usize = 16;
const FLAG_EXTENSIONS: u8 = 0x2;
/// Extension records of the reference library (Adobe's), skipped on read.
const EXT_SH_QUANTIZATION: u32 = 0xADBE_0001;
const EXT_SAFE_ORBIT_CAMERA: u32 = 0xADBE_0002;
/// DC colour is stored as `dc · COLOR_SCALE · 255 + 127.5`, narrower than 3DGS's SH_C0 so that
/// slightly out-of-range base colours survive.
const COLOR_SCALE: f32 = 0.15;
/// The most fractional bits of a position (the reference library's choice, ~0.25 mm).
const MAX_FRACTIONAL_BITS: u32 = 12;
/// A sanity cap on the point count of a file (its header must not allocate gigabytes).
const MAX_POINTS: u64 = 200_000_000;
/// Sign of each SH basis function (3DGS order, DC first) under (x, y, z) → (x, −y, −z), the
/// change between RDF and RUB axes: the functions odd in y·z flip.
const SH_FLIP: [f32; 16] = [1., -1., -1., 1., -1., 1., 1., -1., 1., -1., 1., -1., -1., 1., -1., 1.];
const AXIS_FLIP: [f32; 3] = [1.0, -1.0, -1.0];

/// Encodes `cloud` as SPZ bytes (gzipped). Fails on non-finite values or coordinates beyond the
/// format's 24-bit fixed-point range.
pub fn encode(cloud: &GaussianCloud) -> Result<Vec<u8>, String> {
    cloud.validate()?;
    let n = cloud.len();
    let degree = cloud.sh_degree;
    let rest = sh_coeffs(degree) - 1;
    let mut max_abs = 0.0f32;
    for (i, m) in cloud.means.iter().enumerate() {
        if !m.iter().all(|v| v.is_finite()) {
            return Err(format!("Gaussian {i} has a non-finite position {m:?}"));
        }
        max_abs = m.iter().fold(max_abs, |a, v| a.max(v.abs()));
    }
    let limit = ((1u32 << 23) - 1) as f32;
    let fractional_bits = (0..=MAX_FRACTIONAL_BITS)
        .rev()
        .find(|&b| (max_abs * (1u32 << b) as f32).round() <= limit)
        .ok_or_else(|| format!("a coordinate of {max_abs} is beyond SPZ's 24-bit fixed-point range (±{limit})"))?;
    let fixed = (1u32 << fractional_bits) as f32;

    let mut raw = Vec::with_capacity(HEADER_BYTES + n * (20 + rest * 3));
    raw.extend_from_slice(&MAGIC.to_le_bytes());
    raw.extend_from_slice(&VERSION.to_le_bytes());
    raw.extend_from_slice(&(n as u32).to_le_bytes());
    raw.extend_from_slice(&[degree as u8, fractional_bits as u8, 0, 0]);
    for m in &cloud.means {
        for (axis, v) in m.iter().enumerate() {
            let q = (AXIS_FLIP[axis] * v * fixed).round() as i32;
            raw.extend_from_slice(&q.to_le_bytes()[..3]);
        }
    }
    raw.extend(cloud.opacity_logits.iter().map(|&o| to_u8(sigmoid(o) * 255.0)));
    let k = sh_coeffs(degree);
    for g in 0..n {
        for c in 0..3 {
            raw.push(to_u8(cloud.sh[g * k * 3 + c] * (COLOR_SCALE * 255.0) + 127.5));
        }
    }
    for s in &cloud.log_scales {
        raw.extend(s.iter().map(|&v| to_u8((v + 10.0) * 16.0)));
    }
    for (i, q) in cloud.rotations.iter().enumerate() {
        raw.extend_from_slice(&pack_rotation(*q).ok_or_else(|| format!("Gaussian {i} has a non-finite rotation {q:?}"))?);
    }
    for g in 0..n {
        for (j, flip) in SH_FLIP.iter().enumerate().take(k).skip(1) {
            // Band 1 keeps 5 bits, higher bands 4, rounded to bucket centres of the grid every
            // reader decodes, (q − 128) / 128.
            let bucket = if j < 4 { 8 } else { 16 };
            for c in 0..3 {
                raw.push(quantize_sh(flip * cloud.sh[(g * k + j) * 3 + c], bucket));
            }
        }
    }
    let mut gz = flate2::write::GzEncoder::new(Vec::with_capacity(raw.len() / 4), flate2::Compression::default());
    gz.write_all(&raw).and_then(|_| gz.finish()).map_err(|e| format!("compressing: {e}"))
}

/// SPZ stores a log-scale as `(v + 10) · 16` in 8 bits: this range, beyond which it clamps.
pub const LOG_SCALE_RANGE: (f32, f32) = (-10.0, 255.0 / 16.0 - 10.0);

/// How many Gaussians have a log-scale that SPZ's 8 bits clamp (more than half a step outside
/// [`LOG_SCALE_RANGE`]).
pub fn clamped_scales(cloud: &GaussianCloud) -> usize {
    let (lo, hi) = LOG_SCALE_RANGE;
    let half_step = 0.5 / 16.0;
    cloud.log_scales.iter().filter(|s| s.iter().any(|&v| v < lo - half_step || v > hi + half_step)).count()
}

/// Decodes SPZ bytes. Errors say what is wrong with the data.
pub fn decode(bytes: &[u8]) -> Result<GaussianCloud, String> {
    // The most a valid file holds: the header, MAX_POINTS points at the largest layout, a few
    // extension records. A gzip bomb stops there instead of exhausting memory.
    let limit = HEADER_BYTES as u64 + MAX_POINTS * (9 + 1 + 3 + 3 + 4 + 45) + 4096;
    let mut raw = Vec::new();
    let mut gz = flate2::bufread::GzDecoder::new(bytes).take(limit + 1);
    gz.read_to_end(&mut raw).map_err(|e| format!("not a gzip stream (SPZ files are gzipped): {e}"))?;
    if raw.len() as u64 > limit {
        return Err(format!("more than {limit} bytes after decompression: not an SPZ file this reader accepts"));
    }
    // An SPZ is one gzip member; anything after it (a second member, junk) would be dropped.
    let trailing = gz.into_inner().into_inner().len();
    if trailing > 0 {
        return Err(format!("{trailing} bytes follow the gzip stream: an SPZ file is one gzip stream and nothing else"));
    }
    if raw.len() < HEADER_BYTES {
        return Err(format!("{} bytes after decompression, shorter than the 16-byte SPZ header", raw.len()));
    }
    let u32_at = |o: usize| u32::from_le_bytes([raw[o], raw[o + 1], raw[o + 2], raw[o + 3]]);
    if u32_at(0) != MAGIC {
        return Err(format!("no SPZ magic (found {:#010x}, expected {MAGIC:#010x} \"NGSP\")", u32_at(0)));
    }
    let version = u32_at(4);
    if !(1..=3).contains(&version) {
        return Err(format!("SPZ version {version} is not supported (1 to 3 are)"));
    }
    let n = u32_at(8) as u64;
    if n > MAX_POINTS {
        return Err(format!("the header claims {n} points, more than the {MAX_POINTS} this reader accepts"));
    }
    let n = n as usize;
    let (degree, fractional_bits, flags) = (raw[12] as u32, raw[13] as u32, raw[14]);
    if degree > 3 {
        return Err(format!("SH degree {degree}: only degrees 0 to 3 are supported"));
    }
    if fractional_bits > 23 {
        return Err(format!("{fractional_bits} fractional position bits, more than a 24-bit value holds"));
    }
    let k = sh_coeffs(degree);
    let position_bytes = if version == 1 { 6 } else { 9 };
    let rotation_bytes = if version >= 3 { 4 } else { 3 };
    let per_point = position_bytes + 1 + 3 + 3 + rotation_bytes + (k - 1) * 3;
    let payload = n * per_point;
    let Some(extensions) = (raw.len() - HEADER_BYTES).checked_sub(payload) else {
        return Err(format!("{} bytes of data for {n} points at SH degree {degree}, expected {payload}: the file is truncated", raw.len() - HEADER_BYTES));
    };
    let (sh_min, sh_max) = if flags & FLAG_EXTENSIONS != 0 {
        read_extensions(&raw[HEADER_BYTES..HEADER_BYTES + extensions])?
    } else if extensions != 0 {
        return Err(format!("{extensions} bytes more than {n} points at SH degree {degree} take"));
    } else {
        (-1.0, 1.0)
    };
    // Flag 0x1 (trained with mip-splatting's 3-D filter) is not modelled here: such Gaussians load as
    // they are stored.

    let mut at = HEADER_BYTES + extensions;
    let mut take = |len: usize| {
        let s = &raw[at..at + len];
        at += len;
        s
    };
    let positions = take(n * position_bytes);
    let alphas = take(n);
    let colors = take(n * 3);
    let scales = take(n * 3);
    let rotations = take(n * rotation_bytes);
    let sh_rest = take(n * (k - 1) * 3);

    let fixed = 1.0 / (1u32 << fractional_bits) as f32;
    let means = (0..n)
        .map(|g| {
            std::array::from_fn(|axis| {
                let v = if version == 1 {
                    let o = (g * 3 + axis) * 2;
                    half_to_f32(u16::from_le_bytes([positions[o], positions[o + 1]]))
                } else {
                    let o = (g * 3 + axis) * 3;
                    // Sign-extend the 24-bit value through the top byte.
                    (i32::from_le_bytes([0, positions[o], positions[o + 1], positions[o + 2]]) >> 8) as f32 * fixed
                };
                AXIS_FLIP[axis] * v
            })
        })
        .collect();
    // Alpha 0 or 255 would give an infinite logit: keep half a step inside.
    let opacity_logits = alphas.iter().map(|&a| inverse_sigmoid((a as f32).clamp(0.5, 254.5) / 255.0)).collect();
    let log_scales = scales.chunks_exact(3).map(|s| std::array::from_fn(|i| s[i] as f32 / 16.0 - 10.0)).collect();
    let rotations = rotations.chunks_exact(rotation_bytes).map(unpack_rotation).collect();
    let mut sh = vec![0.0; n * k * 3];
    for g in 0..n {
        for c in 0..3 {
            sh[g * k * 3 + c] = (colors[g * 3 + c] as f32 / 255.0 - 0.5) / COLOR_SCALE;
        }
        for j in 1..k {
            for c in 0..3 {
                let q = sh_rest[(g * (k - 1) + j - 1) * 3 + c] as f32;
                let v = if (sh_min, sh_max) == (-1.0, 1.0) { (q - 128.0) / 128.0 } else { sh_min + q / 255.0 * (sh_max - sh_min) };
                sh[(g * k + j) * 3 + c] = SH_FLIP[j] * v;
            }
        }
    }
    let cloud = GaussianCloud { means, log_scales, rotations, opacity_logits, sh_degree: degree, sh, ..Default::default() };
    if let Some(g) = cloud.means.iter().position(|m| !m.iter().all(|v| v.is_finite())) {
        return Err(format!("point {g} has a non-finite position (a version 1 half float of infinity or NaN)"));
    }
    cloud.validate()?;
    Ok(cloud)
}

/// The SH value range of the reference library's quantisation record, if the file has one; other
/// known records are skipped, an unknown one is an error (records carry no length).
fn read_extensions(bytes: &[u8]) -> Result<(f32, f32), String> {
    let (mut at, mut range) = (0, (-1.0, 1.0));
    let f32_at = |o: usize| f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    while at < bytes.len() {
        if at + 4 > bytes.len() {
            return Err(format!("{} stray bytes among the extension records", bytes.len() - at));
        }
        let tag = u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
        at += 4;
        let left = bytes.len() - at;
        match tag {
            // Bits per band (2 bytes), then, in the library's later layout, the value range.
            EXT_SH_QUANTIZATION if left >= 10 => {
                range = (f32_at(at + 2), f32_at(at + 6));
                at += 10;
            }
            EXT_SH_QUANTIZATION if left >= 2 => at += 2,
            EXT_SAFE_ORBIT_CAMERA if left >= 12 => at += 12,
            _ => return Err(format!("unknown or truncated SPZ extension record {tag:#010x}")),
        }
    }
    if !(range.0.is_finite() && range.1.is_finite() && range.1 > range.0) {
        return Err(format!("the SH quantisation range [{}, {}] is empty", range.0, range.1));
    }
    Ok(range)
}

fn quantize_sh(x: f32, bucket: i32) -> u8 {
    let q = (x * 128.0).round() as i32 + 128;
    ((q + bucket / 2) / bucket * bucket).clamp(0, 255) as u8
}

/// Smallest three of the unit quaternion in SPZ's (x, y, z, w) order, in RUB axes: the index of
/// the largest component (2 bits), then per other component a sign bit and a 9-bit magnitude of
/// |q_i| / √½ (the largest component is made positive, so it is implied).
fn pack_rotation(q: [f32; 4]) -> Option<[u8; 4]> {
    if !q.iter().all(|c| c.is_finite()) {
        return None;
    }
    let [w, x, y, z] = crate::model::gaussians::unit_rotation(q);
    let v = [x * AXIS_FLIP[0], y * AXIS_FLIP[1], z * AXIS_FLIP[2], w];
    let largest = (0..4).fold(0, |best, i| if v[i].abs() > v[best].abs() { i } else { best });
    let negate = v[largest] < 0.0;
    let mut packed = largest as u32;
    for (i, &c) in v.iter().enumerate() {
        if i != largest {
            let sign = ((c < 0.0) != negate) as u32;
            let magnitude = ((511.0 * c.abs() / std::f32::consts::FRAC_1_SQRT_2 + 0.5) as u32).min(511);
            packed = (packed << 10) | (sign << 9) | magnitude;
        }
    }
    Some(packed.to_le_bytes())
}

/// Inverse of [`pack_rotation`] (4 bytes) or version 2's x, y, z in 8 bits each (w ≥ 0 implied);
/// returns (w, x, y, z) in RDF axes.
fn unpack_rotation(bytes: &[u8]) -> [f32; 4] {
    let mut v = [0.0f32; 4];
    if let [a, b, c, d] = *bytes {
        let mut packed = u32::from_le_bytes([a, b, c, d]);
        let largest = (packed >> 30) as usize;
        let mut sum = 0.0;
        for i in (0..4).rev() {
            if i != largest {
                let magnitude = (packed & 511) as f32 / 511.0 * std::f32::consts::FRAC_1_SQRT_2;
                v[i] = if (packed >> 9) & 1 == 1 { -magnitude } else { magnitude };
                sum += v[i] * v[i];
                packed >>= 10;
            }
        }
        v[largest] = (1.0 - sum).max(0.0).sqrt();
    } else {
        for i in 0..3 {
            v[i] = bytes[i] as f32 / 127.5 - 1.0;
        }
        v[3] = (1.0 - v[..3].iter().map(|c| c * c).sum::<f32>()).max(0.0).sqrt();
    }
    [v[3], v[0] * AXIS_FLIP[0], v[1] * AXIS_FLIP[1], v[2] * AXIS_FLIP[2]]
}

fn half_to_f32(h: u16) -> f32 {
    let sign = if h >> 15 == 1 { -1.0 } else { 1.0 };
    let exponent = ((h >> 10) & 0x1f) as i32;
    let mantissa = (h & 0x3ff) as f32 / 1024.0;
    match exponent {
        0 => sign * mantissa * 2f32.powi(-14),
        31 => f32::NAN,
        e => sign * (1.0 + mantissa) * 2f32.powi(e - 15),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use glam::{Quat, Vec3};

    /// A cloud with every field varied, SH degree 3.
    pub(crate) fn varied(n: usize) -> GaussianCloud {
        let k = sh_coeffs(3) * 3;
        let r = |i: usize, j: usize| (((i * 7919 + j * 104_729) % 1000) as f32 / 1000.0) * 2.0 - 1.0;
        GaussianCloud {
            means: (0..n).map(|i| [3.0 * r(i, 0), 2.0 * r(i, 1), 5.0 * r(i, 2)]).collect(),
            log_scales: (0..n).map(|i| [-4.0 + r(i, 3), -3.0 + r(i, 4), -5.0 + 2.0 * r(i, 5)]).collect(),
            rotations: (0..n).map(|i| [r(i, 6), r(i, 7), r(i, 8), 0.1 + r(i, 9)]).collect(),
            opacity_logits: (0..n).map(|i| 3.0 * r(i, 10)).collect(),
            sh_degree: 3,
            sh: (0..n * k).map(|j| 0.8 * r(j, 11)).collect(),
            ..Default::default()
        }
    }

    /// A file's (w, x, y, z) rotation as a unit quaternion, for comparing rotations.
    pub(crate) fn quat(q: [f32; 4]) -> Quat {
        Quat::from_xyzw(q[1], q[2], q[3], q[0]).normalize()
    }

    #[test]
    fn log_scales_beyond_the_8_bit_range_are_counted_as_clamped() {
        let mut cloud = varied(4);
        assert_eq!(clamped_scales(&cloud), 0);
        cloud.log_scales[1] = [-12.0, -3.0, -3.0];
        cloud.log_scales[3] = [0.0, 6.5, 0.0];
        // Within half a step of the ends rounds to the end: not clamped.
        cloud.log_scales[2] = [-10.02, LOG_SCALE_RANGE.1 + 0.02, 0.0];
        assert_eq!(clamped_scales(&cloud), 2);
        let back = decode(&encode(&cloud).unwrap()).unwrap();
        assert_eq!(back.log_scales[1][0], LOG_SCALE_RANGE.0);
        assert_eq!(back.log_scales[3][1], LOG_SCALE_RANGE.1);
    }

    #[test]
    fn round_trip_within_the_quantisation_steps() {
        let cloud = varied(500);
        let bytes = encode(&cloud).unwrap();
        let back = decode(&bytes).unwrap();
        assert_eq!(back.len(), cloud.len());
        assert_eq!(back.sh_degree, 3);
        for g in 0..cloud.len() {
            for a in 0..3 {
                assert!((back.means[g][a] - cloud.means[g][a]).abs() <= 0.6 / 4096.0, "position {g}");
                assert!((back.log_scales[g][a] - cloud.log_scales[g][a]).abs() <= 0.5 / 16.0 + 1e-6, "scale {g}");
            }
            let (a, b) = (quat(cloud.rotations[g]), quat(back.rotations[g]));
            assert!(a.dot(b).abs() > 0.9999, "rotation {g}: {a:?} vs {b:?}");
            let (oa, ob) = (sigmoid(cloud.opacity_logits[g]), sigmoid(back.opacity_logits[g]));
            assert!((oa - ob).abs() <= 0.5 / 255.0 + 1e-6, "opacity {g}");
            let k = sh_coeffs(3);
            for j in 0..k {
                // DC: half a step of 1/(0.15·255); band 1: 4 steps of 1/128; higher bands 8.
                let tolerance = match j {
                    0 => 0.5 / (COLOR_SCALE * 255.0),
                    1..=3 => 4.5 / 128.0,
                    _ => 8.5 / 128.0,
                };
                for c in 0..3 {
                    let (x, y) = (cloud.sh[(g * k + j) * 3 + c], back.sh[(g * k + j) * 3 + c]);
                    assert!((x - y).abs() <= tolerance, "sh {g} coefficient {j} channel {c}: {x} vs {y}");
                }
            }
        }
        assert!(bytes.len() < cloud.len() * 62 * 4 / 3, "SPZ is not smaller than a third of the PLY payload: {} bytes", bytes.len());
    }

    #[test]
    fn file_axes_are_rub_and_colour_is_unchanged_by_the_flip() {
        let mut cloud = varied(1);
        cloud.means[0] = [1.0, 2.0, 3.0];
        let bytes = encode(&cloud).unwrap();
        let mut raw = Vec::new();
        flate2::read::GzDecoder::new(&bytes[..]).read_to_end(&mut raw).unwrap();
        let coord = |a: usize| (i32::from_le_bytes([0, raw[16 + 3 * a], raw[17 + 3 * a], raw[18 + 3 * a]]) >> 8) as f32 / 4096.0;
        assert_eq!([coord(0), coord(1), coord(2)], [1.0, -2.0, -3.0]);

        // The SH signs follow the axes: the colour seen along a direction in RDF is the colour
        // the flipped coefficients give along the flipped direction.
        let eval = |sh: &[f32], d: glam::DVec3| crate::edit::sh_rotation::eval_sh(3, &sh[..16 * 3], d);
        let flipped: Vec<f32> = (0..16 * 3).map(|i| SH_FLIP[i / 3] * cloud.sh[i]).collect();
        for d in [glam::DVec3::new(0.3, -0.5, 0.8), glam::DVec3::new(-0.9, 0.2, 0.1), glam::DVec3::new(0.1, 0.7, -0.4)] {
            let (a, b) = (eval(&cloud.sh, d), eval(&flipped, glam::DVec3::new(d.x, -d.y, -d.z)));
            assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-5), "{d}: {a:?} vs {b:?}");
        }
    }

    #[test]
    fn large_scenes_lose_fractional_bits_and_bad_values_are_refused() {
        let mut cloud = varied(4);
        cloud.means[2] = [5000.0, -3.25, 0.5];
        let back = decode(&encode(&cloud).unwrap()).unwrap();
        // 5000 needs 13 integer bits: 10 fractional bits remain.
        assert!((back.means[2][0] - 5000.0).abs() <= 0.5 / 1024.0);
        assert!((back.means[2][1] + 3.25).abs() <= 0.5 / 1024.0);
        cloud.means[1][2] = 1e7;
        assert!(encode(&cloud).unwrap_err().contains("24-bit"));
        cloud.means[1][2] = f32::NAN;
        assert!(encode(&cloud).unwrap_err().contains("Gaussian 1"));
        let mut zero = varied(3);
        zero.rotations[2] = [0.0; 4];
        zero.rotations[1][3] = f32::INFINITY;
        assert!(encode(&zero).unwrap_err().contains("Gaussian 1"));
        // A zero rotation is the identity, as the renderer draws it (and every writer writes it).
        zero.rotations[1] = [1.0, 0.0, 0.0, 0.0];
        let back = decode(&encode(&zero).unwrap()).unwrap();
        let q = back.rotations[2];
        assert!((q[0].abs() - 1.0).abs() < 1e-3 && q[1..].iter().all(|c| c.abs() < 1e-3), "{q:?}");
        for bytes in [crate::model::splat::encode(&zero).unwrap()] {
            let q = crate::model::splat::decode(&bytes).unwrap().rotations[2];
            assert!((q[0] - 1.0).abs() < 0.01 && q[1..].iter().all(|c| c.abs() < 0.01), "{q:?}");
        }
        // SOG reorders the Gaussians: find Gaussian 2 by its position.
        let sog = crate::model::sog::decode(&crate::model::sog::encode(&zero).unwrap()).unwrap();
        let near = |m: [f32; 3]| (0..3).map(|a| (m[a] - zero.means[2][a]).abs()).sum::<f32>();
        let g = (0..sog.len()).min_by(|&a, &b| near(sog.means[a]).total_cmp(&near(sog.means[b]))).unwrap();
        let q = sog.rotations[g];
        assert!((q[0].abs() - 1.0).abs() < 0.01 && q[1..].iter().all(|c| c.abs() < 0.01), "{q:?}");
    }

    #[test]
    fn malformed_files_say_what_is_wrong() {
        assert!(decode(b"not gzip at all").unwrap_err().contains("gzip"));
        assert!(decode(&compress(b"short")).unwrap_err().contains("header"));
        let mut raw = decompress(&encode(&varied(10)).unwrap());
        raw[0] ^= 1;
        assert!(decode(&compress(&raw)).unwrap_err().contains("magic"));
        raw[0] ^= 1;
        raw[4] = 9;
        assert!(decode(&compress(&raw)).unwrap_err().contains("version 9"));
        raw[4] = 3;
        assert!(decode(&compress(&raw[..raw.len() - 5])).unwrap_err().contains("truncated"));
        let mut long = raw.clone();
        long.push(0);
        assert!(decode(&compress(&long)).unwrap_err().contains("1 bytes more"));
        raw[12] = 4;
        assert!(decode(&compress(&raw)).unwrap_err().contains("SH degree 4"));
    }

    #[test]
    fn version_2_rotations_and_extension_records_decode() {
        // Version 2 stores x, y, z of the quaternion in 8 bits (w ≥ 0 implied).
        let mut cloud = varied(1);
        cloud.sh_degree = 0;
        cloud.sh.truncate(3);
        let mut raw = decompress(&encode(&cloud).unwrap());
        raw[4] = 2;
        let rot_at = HEADER_BYTES + 9 + 1 + 3 + 3;
        let q = Quat::from_axis_angle(Vec3::new(1.0, 2.0, 3.0).normalize(), 0.7);
        // Stored in RUB axes: y and z negated.
        let stored = [q.x, -q.y, -q.z].map(|c| to_u8(c * 127.5 + 127.5));
        raw.splice(rot_at..rot_at + 4, stored);
        // An SH quantisation record (bits per band, then the range) before the data.
        let mut ext = EXT_SH_QUANTIZATION.to_le_bytes().to_vec();
        ext.extend_from_slice(&[5, 4]);
        ext.extend_from_slice(&(-2.0f32).to_le_bytes());
        ext.extend_from_slice(&2.0f32.to_le_bytes());
        raw[14] |= FLAG_EXTENSIONS;
        raw.splice(HEADER_BYTES..HEADER_BYTES, ext);
        let back = decode(&compress(&raw)).unwrap();
        let got = quat(back.rotations[0]);
        assert!(got.dot(q).abs() > 0.9999, "{got:?} vs {q:?}");
        assert!((back.means[0][1] - cloud.means[0][1]).abs() < 1e-3);
    }

    #[test]
    fn version_1_half_float_positions_decode() {
        // One point at (1.5, -2, 0.25) in the file's RUB axes: halfs 0x3e00, 0xc000, 0x3400.
        let file = |z_half: u16| {
            let mut raw = MAGIC.to_le_bytes().to_vec();
            raw.extend_from_slice(&1u32.to_le_bytes());
            raw.extend_from_slice(&1u32.to_le_bytes());
            raw.extend_from_slice(&[0, 0, 0, 0]);
            for h in [0x3e00u16, 0xc000, z_half] {
                raw.extend_from_slice(&h.to_le_bytes());
            }
            raw.extend_from_slice(&[128, 128, 128, 128, 96, 96, 96, 128, 128, 128]);
            compress(&raw)
        };
        let cloud = decode(&file(0x3400)).unwrap();
        assert_eq!(cloud.means, vec![[1.5, 2.0, -0.25]]);
        assert_eq!(cloud.log_scales, vec![[-4.0; 3]]);
        assert!(decode(&file(0x7c00)).unwrap_err().contains("non-finite"), "an infinite half");
    }

    fn compress(raw: &[u8]) -> Vec<u8> {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        e.write_all(raw).unwrap();
        e.finish().unwrap()
    }

    fn decompress(bytes: &[u8]) -> Vec<u8> {
        let mut raw = Vec::new();
        flate2::read::GzDecoder::new(bytes).read_to_end(&mut raw).unwrap();
        raw
    }
}
