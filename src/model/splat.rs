//! The `.splat` format of the web viewers (FORMATS.md): no header, 32 bytes a Gaussian —
//! position and linear scale as 3 × f32 each, RGBA as 4 × u8 (colour from the DC term, alpha the
//! activated opacity), the normalised (w, x, y, z) rotation as 4 × u8 (`q · 128 + 128`).
//! It has no view-dependent colour (SH degree 0) and no extra properties.

use super::gaussians::{inverse_sigmoid, sh_coeffs, sigmoid, to_u8, GaussianCloud, SH_C0};

const BYTES_PER_SPLAT: usize = 32;

/// Encodes `cloud` as `.splat` bytes (SH bands above 0, features and ids are left out).
pub fn encode(cloud: &GaussianCloud) -> Result<Vec<u8>, String> {
    cloud.validate()?;
    let k = sh_coeffs(cloud.sh_degree);
    let mut out = Vec::with_capacity(cloud.len() * BYTES_PER_SPLAT);
    for g in 0..cloud.len() {
        let m = cloud.means[g];
        if !m.iter().all(|v| v.is_finite()) {
            return Err(format!("Gaussian {g} has a non-finite position {m:?}"));
        }
        for v in m {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for s in cloud.log_scales[g] {
            // The reader takes the log of a finite, positive scale; exp outside this range gives
            // infinity or zero.
            out.extend_from_slice(&s.clamp(LOG_SCALE_RANGE.0, LOG_SCALE_RANGE.1).exp().to_le_bytes());
        }
        for c in 0..3 {
            out.push(to_u8((0.5 + SH_C0 * cloud.sh[g * k * 3 + c]) * 255.0));
        }
        out.push(to_u8(sigmoid(cloud.opacity_logits[g]) * 255.0));
        let q = cloud.rotations[g];
        if !q.iter().all(|c| c.is_finite()) {
            return Err(format!("Gaussian {g} has a non-finite rotation {q:?}"));
        }
        out.extend(crate::model::gaussians::unit_rotation(q).iter().map(|c| to_u8(c * 128.0 + 128.0)));
    }
    Ok(out)
}

/// The log-scales a `.splat` holds: their exp is a finite, normal, positive f32.
pub const LOG_SCALE_RANGE: (f32, f32) = (-80.0, 80.0);

/// How many Gaussians have a log-scale that [`encode`] clamps into [`LOG_SCALE_RANGE`].
pub fn clamped_scales(cloud: &GaussianCloud) -> usize {
    let (lo, hi) = LOG_SCALE_RANGE;
    cloud.log_scales.iter().filter(|s| s.iter().any(|&v| v < lo || v > hi)).count()
}

/// Decodes `.splat` bytes into a degree-0 cloud.
pub fn decode(bytes: &[u8]) -> Result<GaussianCloud, String> {
    if bytes.is_empty() {
        // The format has no header: an empty file is a failed write more often than a model.
        return Err("the file is empty (0 bytes): no splats".into());
    }
    if !bytes.len().is_multiple_of(BYTES_PER_SPLAT) {
        return Err(format!("{} bytes is not a whole number of 32-byte splats", bytes.len()));
    }
    let mut cloud = GaussianCloud::default();
    for (g, s) in bytes.chunks_exact(BYTES_PER_SPLAT).enumerate() {
        let f = |i: usize| f32::from_le_bytes([s[4 * i], s[4 * i + 1], s[4 * i + 2], s[4 * i + 3]]);
        let mean = [f(0), f(1), f(2)];
        let scale = [f(3), f(4), f(5)];
        if !mean.iter().chain(&scale).all(|v| v.is_finite()) || scale.iter().any(|&v| v <= 0.0) {
            return Err(format!("splat {g} has a non-finite position or a scale that is not positive: {mean:?}, {scale:?}"));
        }
        cloud.means.push(mean);
        cloud.log_scales.push(scale.map(f32::ln));
        cloud.sh.extend((0..3).map(|c| (s[24 + c] as f32 / 255.0 - 0.5) / SH_C0));
        // Alpha 0 or 255 would give an infinite logit: keep half a step inside.
        cloud.opacity_logits.push(inverse_sigmoid((s[27] as f32).clamp(0.5, 254.5) / 255.0));
        let q = [s[28], s[29], s[30], s[31]].map(|b| (b as f32 - 128.0) / 128.0);
        cloud.rotations.push(if q.iter().all(|&c| c == 0.0) { [1.0, 0.0, 0.0, 0.0] } else { q });
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_geometry_and_the_base_colour() {
        let cloud = super::super::spz::tests::varied(300);
        let bytes = encode(&cloud).unwrap();
        assert_eq!(bytes.len(), 300 * 32);
        let back = decode(&bytes).unwrap();
        assert_eq!(back.sh_degree, 0);
        let k = sh_coeffs(3);
        for g in 0..cloud.len() {
            assert_eq!(back.means[g], cloud.means[g]);
            for a in 0..3 {
                assert!((back.log_scales[g][a] - cloud.log_scales[g][a]).abs() < 1e-5);
                let colour = |dc: f32| (0.5 + SH_C0 * dc).clamp(0.0, 1.0);
                let (x, y) = (colour(cloud.sh[g * k * 3 + a]), colour(back.sh[g * 3 + a]));
                assert!((x - y).abs() <= 0.5 / 255.0 + 1e-6, "colour {g}: {x} vs {y}");
            }
            assert!((sigmoid(back.opacity_logits[g]) - sigmoid(cloud.opacity_logits[g])).abs() <= 0.5 / 255.0 + 1e-6);
            let n = |q: [f32; 4]| glam::Quat::from_xyzw(q[1], q[2], q[3], q[0]).normalize();
            assert!(n(back.rotations[g]).dot(n(cloud.rotations[g])).abs() > 0.999, "rotation {g}");
        }
    }

    #[test]
    fn bad_sizes_and_values_are_named() {
        assert!(decode(&[0; 33]).unwrap_err().contains("33 bytes"));
        let mut bytes = encode(&super::super::spz::tests::varied(2)).unwrap();
        bytes[32 + 12..32 + 16].copy_from_slice(&(-1.0f32).to_le_bytes());
        assert!(decode(&bytes).unwrap_err().contains("splat 1"));
        let mut cloud = super::super::spz::tests::varied(2);
        cloud.means[1][0] = f32::INFINITY;
        assert!(encode(&cloud).unwrap_err().contains("Gaussian 1"));
    }
}
