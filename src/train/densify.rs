//! Adaptive density control of 3DGS (clone, split, prune, opacity reset), on the CPU every
//! `densify_interval` iterations: the model and its Adam moments come back once, are edited as
//! flat arrays, and go up again.

use super::config::TrainConfig;
use crate::model::gaussians::{inverse_sigmoid, sigmoid};
use crate::render::{FlatParams, ParamGroup};

/// The per-Gaussian statistics gathered since the last densification.
#[derive(Clone, Debug, PartialEq)]
pub struct DensifyStats {
    pub grad_accum: Vec<f32>,
    pub grad_count: Vec<f32>,
    pub max_radius: Vec<f32>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DensifyReport {
    pub cloned: usize,
    pub split: usize,
    pub pruned: usize,
    pub before: usize,
    pub after: usize,
}

fn quat_rotate(q: [f32; 4], v: glam::Vec3) -> glam::Vec3 {
    let q = glam::Quat::from_xyzw(q[1], q[2], q[3], q[0]);
    if q.length_squared() < 1e-20 {
        return v;
    }
    q.normalize() * v
}

fn standard_normal(rng: &mut impl rand::Rng) -> f32 {
    // Box-Muller; u1 in (0, 1] so the log is finite.
    let u1: f32 = 1.0 - rng.random::<f32>();
    let u2: f32 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Clones small Gaussians with large view-space gradients, splits large ones in two (scale / 1.6,
/// positions sampled from the parent), prunes transparent and (when `prune_big`) oversized ones.
/// `moments` (Adam m and v) follow the Gaussians; new Gaussians start with zero moments.
pub fn densify_and_prune(
    params: &FlatParams,
    moments: [&FlatParams; 2],
    stats: &DensifyStats,
    config: &TrainConfig,
    extent: f32,
    prune_big: bool,
    rng: &mut impl rand::Rng,
) -> (FlatParams, [FlatParams; 2], DensifyReport) {
    let n = params.count;
    let scales = &params.groups[ParamGroup::LogScales as usize];
    let opacities = &params.groups[ParamGroup::Opacity as usize];
    let max_scale = |i: usize| scales[3 * i].max(scales[3 * i + 1]).max(scales[3 * i + 2]).exp();
    let dense_size = config.percent_dense * extent;

    let mut clone = Vec::new();
    let mut split = Vec::new();
    let mut keep = Vec::with_capacity(n);
    let mut pruned = 0;
    let budget = config.max_gaussians.saturating_sub(n);
    let mut added = 0usize;
    for i in 0..n {
        let transparent = sigmoid(opacities[i]) < config.prune_opacity;
        let too_big = prune_big && (stats.max_radius[i] > config.prune_screen_size || max_scale(i) > config.prune_world_size * extent);
        let grad = if stats.grad_count[i] > 0.0 { stats.grad_accum[i] / stats.grad_count[i] } else { 0.0 };
        let grows = grad.is_finite() && grad >= config.densify_grad_threshold && !transparent;
        if grows && added < budget {
            added += 1;
            if max_scale(i) <= dense_size {
                clone.push(i);
            } else {
                // The parent is replaced by its two children.
                split.push(i);
                continue;
            }
        }
        if transparent || too_big {
            pruned += 1;
        } else {
            keep.push(i);
        }
    }

    let mut out = params.gather(&keep);
    out.append(&params.gather(&clone));
    let mut children = params.gather(&split.iter().flat_map(|&i| [i, i]).collect::<Vec<_>>());
    let quats = &params.groups[ParamGroup::Quats as usize];
    for (c, &parent) in split.iter().flat_map(|i| [i, i]).enumerate() {
        let s = glam::Vec3::new(scales[3 * parent].exp(), scales[3 * parent + 1].exp(), scales[3 * parent + 2].exp());
        let sample = glam::Vec3::new(standard_normal(rng), standard_normal(rng), standard_normal(rng)) * s;
        let q = [quats[4 * parent], quats[4 * parent + 1], quats[4 * parent + 2], quats[4 * parent + 3]];
        let offset = quat_rotate(q, sample);
        let means = &mut children.groups[ParamGroup::Means as usize];
        for k in 0..3 {
            means[3 * c + k] += offset[k];
        }
        let ls = &mut children.groups[ParamGroup::LogScales as usize];
        for k in 0..3 {
            ls[3 * c + k] -= 1.6f32.ln();
        }
    }
    out.append(&children);

    let new_count = clone.len() + children.count;
    let moments_out = moments.map(|m| {
        let mut kept = m.gather(&keep);
        kept.append(&FlatParams::zeros(new_count, m.extra_channels));
        kept
    });
    let report = DensifyReport { cloned: clone.len(), split: split.len(), pruned, before: n, after: out.count };
    (out, moments_out, report)
}

/// Caps every opacity at `value` (3DGS's periodic reset) and zeroes the opacity moments.
pub fn reset_opacity(params: &mut FlatParams, moments: [&mut FlatParams; 2], value: f32) {
    let cap = inverse_sigmoid(value);
    for o in params.groups[ParamGroup::Opacity as usize].iter_mut() {
        *o = o.min(cap);
    }
    for m in moments {
        m.groups[ParamGroup::Opacity as usize].iter_mut().for_each(|v| *v = 0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn flat(n: usize) -> FlatParams {
        let mut f = FlatParams::zeros(n, 2);
        for i in 0..n {
            f.groups[ParamGroup::Quats as usize][4 * i] = 1.0;
            f.groups[ParamGroup::Means as usize][3 * i] = i as f32;
            f.groups[ParamGroup::Opacity as usize][i] = 0.0; // sigmoid = 0.5
        }
        f
    }

    #[test]
    fn clone_split_prune() {
        let mut p = flat(4);
        // 0: small + high grad -> clone; 1: large + high grad -> split; 2: transparent -> prune; 3: idle.
        let ls = &mut p.groups[ParamGroup::LogScales as usize];
        ls.iter_mut().for_each(|v| *v = 0.001f32.ln());
        ls[3..6].copy_from_slice(&[1.0f32.ln(); 3]);
        p.groups[ParamGroup::Opacity as usize][2] = -10.0;
        let mut m = FlatParams::zeros(4, 2);
        m.groups[ParamGroup::Means as usize].iter_mut().for_each(|v| *v = 7.0);
        let stats = DensifyStats { grad_accum: vec![1.0, 1.0, 1.0, 0.0], grad_count: vec![1.0; 4], max_radius: vec![1.0; 4] };
        let cfg = TrainConfig::default();
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        let (out, [m_out, _], r) = densify_and_prune(&p, [&m, &m], &stats, &cfg, 1.0, true, &mut rng);
        assert_eq!((r.cloned, r.split, r.pruned), (1, 1, 1));
        // kept: 0, 3; clone of 0; two children of 1.
        assert_eq!(out.count, 5);
        let means = &out.groups[ParamGroup::Means as usize];
        assert_eq!(means[0], 0.0);
        assert_eq!(means[3], 3.0);
        assert_eq!(means[6], 0.0);
        let child_scale = out.groups[ParamGroup::LogScales as usize][9].exp();
        assert!((child_scale - 1.0 / 1.6).abs() < 1e-5);
        // Old moments follow kept Gaussians, new ones start at zero.
        assert_eq!(m_out.groups[ParamGroup::Means as usize][0], 7.0);
        assert!(m_out.groups[ParamGroup::Means as usize][6..].iter().all(|&v| v == 0.0));
        assert_eq!(m_out.count, 5);
        assert_eq!(out.groups[ParamGroup::Extra as usize].len(), 10);
    }

    #[test]
    fn opacity_reset_caps() {
        let mut p = flat(2);
        p.groups[ParamGroup::Opacity as usize][1] = -8.0;
        let mut m = FlatParams::zeros(2, 2);
        m.groups[ParamGroup::Opacity as usize][0] = 3.0;
        let mut v = m.clone();
        reset_opacity(&mut p, [&mut m, &mut v], 0.01);
        assert!((sigmoid(p.groups[ParamGroup::Opacity as usize][0]) - 0.01).abs() < 1e-4);
        assert_eq!(p.groups[ParamGroup::Opacity as usize][1], -8.0);
        assert_eq!(m.groups[ParamGroup::Opacity as usize][0], 0.0);
    }
}
