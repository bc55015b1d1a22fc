//! The Gaussian model as plain CPU arrays (structure of arrays), the form files and edits use.

use super::ply::PassthroughProperty;

/// SH coefficients per colour channel for a degree.
pub const fn sh_coeffs(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// `C0` of the real SH basis: colour = 0.5 + SH_C0 · f_dc.
pub const SH_C0: f32 = 0.282_094_8;

/// `q` (w, x, y, z) normalised; a zero quaternion is the identity, as the renderer draws it
/// (`quat_to_mat` in common.wgsl), so writers and edits treat it the same way. `q` must be
/// finite ([`GaussianCloud::check_finite`]).
pub fn unit_rotation(q: [f32; 4]) -> [f32; 4] {
    let len = q.iter().map(|c| c * c).sum::<f32>().sqrt();
    if len < 1e-12 {
        [1.0, 0.0, 0.0, 0.0]
    } else {
        q.map(|c| c / len)
    }
}

/// Gaussians before activation, as 3DGS stores them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GaussianCloud {
    pub means: Vec<[f32; 3]>,
    /// ln of the per-axis standard deviations.
    pub log_scales: Vec<[f32; 3]>,
    /// Unnormalised quaternions (w, x, y, z).
    pub rotations: Vec<[f32; 4]>,
    /// Opacity before the sigmoid.
    pub opacity_logits: Vec<f32>,
    pub sh_degree: u32,
    /// `sh_coeffs(sh_degree) × 3` floats per Gaussian, coefficient-major: `sh[(g·K + k)·3 + c]`.
    pub sh: Vec<f32>,
    /// Per-Gaussian extra channels (instance features, `obj_dc_*` in PLY), `extra_channels` each.
    pub extra_channels: usize,
    pub extra: Vec<f32>,
    /// Vertex properties read from a file that the model does not interpret.
    pub passthrough: Vec<PassthroughProperty>,
}

impl GaussianCloud {
    pub fn len(&self) -> usize {
        self.means.len()
    }

    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    pub fn sh_per_gaussian(&self) -> usize {
        sh_coeffs(self.sh_degree) * 3
    }

    /// Checks that every array agrees with the Gaussian count.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.len();
        let check = |name: &str, got: usize, want: usize| {
            if got == want {
                Ok(())
            } else {
                Err(format!("{name} has {got} entries, expected {want}"))
            }
        };
        check("log_scales", self.log_scales.len(), n)?;
        check("rotations", self.rotations.len(), n)?;
        check("opacity_logits", self.opacity_logits.len(), n)?;
        check("sh", self.sh.len(), n * self.sh_per_gaussian())?;
        check("extra", self.extra.len(), n * self.extra_channels)?;
        if self.sh_degree > 3 {
            return Err(format!("SH degree {} is above 3", self.sh_degree));
        }
        Ok(())
    }

    /// The first Gaussian holding a NaN or an infinity, with what it is, as a message: no file
    /// format is written with one (the readers refuse them too).
    pub fn check_finite(&self) -> Result<(), String> {
        let k = self.sh_per_gaussian();
        let c = self.extra_channels;
        for g in 0..self.len() {
            let parts: [(&str, &[f32]); 6] = [
                ("position", &self.means[g]),
                ("log-scale", &self.log_scales[g]),
                ("rotation", &self.rotations[g]),
                ("opacity", std::slice::from_ref(&self.opacity_logits[g])),
                ("colour (SH)", &self.sh[g * k..(g + 1) * k]),
                ("feature", &self.extra[g * c..(g + 1) * c]),
            ];
            if let Some((what, values)) = parts.iter().find(|(_, v)| v.iter().any(|x| !x.is_finite())) {
                return Err(format!("Gaussian {g} has a non-finite {what} {values:?}"));
            }
        }
        Ok(())
    }

    /// The largest magnitude among the values that stay small in any trained model (log-scales,
    /// opacity logits, SH, features; not positions, which follow the scene's units): a model
    /// with one over about 1e6 has diverged, though every value is finite.
    pub fn largest_shape_value(&self) -> f32 {
        let flat = self.log_scales.iter().flatten().chain(&self.opacity_logits).chain(&self.sh).chain(&self.extra);
        flat.fold(0.0f32, |m, v| m.max(v.abs()))
    }

    /// The Gaussians at `indices`, in that order (indices may repeat).
    pub fn gather(&self, indices: &[usize]) -> GaussianCloud {
        let k = self.sh_per_gaussian();
        let c = self.extra_channels;
        GaussianCloud {
            means: indices.iter().map(|&i| self.means[i]).collect(),
            log_scales: indices.iter().map(|&i| self.log_scales[i]).collect(),
            rotations: indices.iter().map(|&i| self.rotations[i]).collect(),
            opacity_logits: indices.iter().map(|&i| self.opacity_logits[i]).collect(),
            sh_degree: self.sh_degree,
            sh: indices.iter().flat_map(|&i| self.sh[i * k..(i + 1) * k].iter().copied()).collect(),
            extra_channels: c,
            extra: indices.iter().flat_map(|&i| self.extra[i * c..(i + 1) * c].iter().copied()).collect(),
            passthrough: self.passthrough.iter().map(|p| p.gather(indices)).collect(),
        }
    }

    /// The same Gaussians with SH stored at another degree (higher bands zero-filled or dropped).
    pub fn with_sh_degree(&self, degree: u32) -> GaussianCloud {
        let old_k = sh_coeffs(self.sh_degree);
        let new_k = sh_coeffs(degree);
        let mut sh = vec![0.0; self.len() * new_k * 3];
        for g in 0..self.len() {
            for k in 0..old_k.min(new_k) {
                for ch in 0..3 {
                    sh[(g * new_k + k) * 3 + ch] = self.sh[(g * old_k + k) * 3 + ch];
                }
            }
        }
        GaussianCloud { sh, sh_degree: degree, ..self.clone() }
    }
}

/// `x` rounded to the nearest byte value, saturating at 0 and 255 (the 8-bit fields of the
/// compressed formats).
pub fn to_u8(x: f32) -> u8 {
    x.round().clamp(0.0, 255.0) as u8
}

pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

pub fn inverse_sigmoid(y: f32) -> f32 {
    let y = y.clamp(1e-6, 1.0 - 1e-6);
    (y / (1.0 - y)).ln()
}
