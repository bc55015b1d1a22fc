//! Finite differences over parameter groups of a Gaussian cloud, and helpers to compare gradients.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use unilift::model::GaussianCloud;

use super::reference::{CloudF64, RefImage};

/// `(f(x + eps·e_i) − f(x − eps·e_i)) / (2·eps)` for every i.
pub fn central_difference(f: impl Fn(&[f64]) -> f64, x: &[f64], eps: f64) -> Vec<f64> {
    let mut probe = x.to_vec();
    (0..x.len())
        .map(|i| {
            probe[i] = x[i] + eps;
            let plus = f(&probe);
            probe[i] = x[i] - eps;
            let minus = f(&probe);
            probe[i] = x[i];
            (plus - minus) / (2.0 * eps)
        })
        .collect()
}

/// A parameter group of a Gaussian cloud, flattened Gaussian-major in storage order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Group {
    /// 3 per Gaussian.
    Means,
    /// 3 per Gaussian.
    LogScales,
    /// 4 per Gaussian, unnormalised (w, x, y, z).
    Rotations,
    /// 1 per Gaussian: the opacity logits (before the sigmoid).
    Opacity,
    /// K·3 per Gaussian, coefficient-major as stored.
    Sh,
    /// `extra_channels` per Gaussian.
    Extra,
}

impl Group {
    pub const ALL: [Group; 6] =
        [Group::Means, Group::LogScales, Group::Rotations, Group::Opacity, Group::Sh, Group::Extra];

    /// The group's values, flattened.
    pub fn get(self, cloud: &CloudF64) -> Vec<f64> {
        match self {
            Group::Means => cloud.means.iter().flatten().copied().collect(),
            Group::LogScales => cloud.log_scales.iter().flatten().copied().collect(),
            Group::Rotations => cloud.rotations.iter().flatten().copied().collect(),
            Group::Opacity => cloud.opacity_logits.clone(),
            Group::Sh => cloud.sh.clone(),
            Group::Extra => cloud.extra.clone(),
        }
    }

    /// A copy of `cloud` with the group replaced by `values` (same layout as [`Group::get`]).
    pub fn set(self, cloud: &CloudF64, values: &[f64]) -> CloudF64 {
        assert_eq!(values.len(), self.get(cloud).len(), "{self:?}: wrong number of values");
        let mut out = cloud.clone();
        match self {
            Group::Means => out.means = values.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
            Group::LogScales => out.log_scales = values.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
            Group::Rotations => out.rotations = values.chunks(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
            Group::Opacity => out.opacity_logits = values.to_vec(),
            Group::Sh => out.sh = values.to_vec(),
            Group::Extra => out.extra = values.to_vec(),
        }
        out
    }

    /// [`Group::get`] on an f32 cloud.
    pub fn get_f32(self, cloud: &GaussianCloud) -> Vec<f64> {
        self.get(&CloudF64::new(cloud))
    }

    /// [`Group::set`] on an f32 cloud (values are rounded to f32; prefer the f64 form for FD).
    pub fn set_f32(self, cloud: &GaussianCloud, values: &[f64]) -> GaussianCloud {
        let mut out = self.set(&CloudF64::new(cloud), values).to_cloud();
        out.passthrough = cloud.passthrough.clone();
        out
    }
}

/// Central-difference gradient of `f` with respect to one group of `cloud`.
pub fn group_gradient(cloud: &CloudF64, group: Group, eps: f64, f: impl Fn(&CloudF64) -> f64) -> Vec<f64> {
    central_difference(|v| f(&group.set(cloud, v)), &group.get(cloud), eps)
}

/// Fixed random weights on every rendered output, defining the scalar
/// `L = Σ w_rgb·rgb + Σ w_alpha·alpha + Σ w_depth·depth + Σ w_extra·extra`.
/// Its gradient with respect to each output is the weight itself, so a GPU backward pass fed with
/// these weights as upstream gradients must reproduce the FD gradient of [`ImageWeights::dot`].
#[derive(Clone, Debug, PartialEq)]
pub struct ImageWeights {
    pub rgb: Vec<f64>,
    pub alpha: Vec<f64>,
    pub depth: Vec<f64>,
    pub extra: Vec<f64>,
}

impl ImageWeights {
    /// Uniform weights in [−1, 1) for every output; set a field to zeros to leave an output out.
    pub fn random(seed: u64, width: usize, height: usize, extra_channels: usize) -> ImageWeights {
        let mut rng = SmallRng::seed_from_u64(seed);
        let mut draw = |n: usize| -> Vec<f64> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let n = width * height;
        ImageWeights { rgb: draw(n * 3), alpha: draw(n), depth: draw(n), extra: draw(n * extra_channels) }
    }

    /// Weights on the RGB output only.
    pub fn random_rgb(seed: u64, width: usize, height: usize, extra_channels: usize) -> ImageWeights {
        let mut w = ImageWeights::random(seed, width, height, extra_channels);
        w.alpha.fill(0.0);
        w.depth.fill(0.0);
        w.extra.fill(0.0);
        w
    }

    pub fn dot(&self, img: &RefImage) -> f64 {
        let d = |w: &[f64], v: &[f64]| -> f64 {
            assert_eq!(w.len(), v.len());
            w.iter().zip(v).map(|(a, b)| a * b).sum()
        };
        d(&self.rgb, &img.rgb) + d(&self.alpha, &img.alpha) + d(&self.depth, &img.depth) + d(&self.extra, &img.extra)
    }
}

/// ‖got − want‖₂ / max(‖want‖₂, floor): one number per gradient group.
pub fn relative_error(got: &[f64], want: &[f64], floor: f64) -> f64 {
    assert_eq!(got.len(), want.len());
    let diff = got.iter().zip(want).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
    let norm = want.iter().map(|b| b * b).sum::<f64>().sqrt();
    diff / norm.max(floor)
}

/// max_i |got_i − want_i| / max(|want_i|, floor): element-wise, `floor` stops tiny entries dominating.
pub fn max_relative_error(got: &[f64], want: &[f64], floor: f64) -> f64 {
    assert_eq!(got.len(), want.len());
    got.iter().zip(want).map(|(a, b)| (a - b).abs() / b.abs().max(floor)).fold(0.0, f64::max)
}

/// max_i |a_i − b_i|.
pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}
