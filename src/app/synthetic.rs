//! A segmented model built directly, with known instance ids: objects are tiles of Gaussians on
//! a plane, each with its own colour, a one-hot 16-d feature (channel `k`) and the codebook whose
//! code `k` is that direction, so `argmax_k F·c_k` of any pixel showing object `k` is `k`. The
//! app's tests and `unilift bench --click` use it (no training needed).

use std::path::Path;

use anyhow::Context;

use crate::cli::train::CodebookFile;
use crate::edit::selection::FEATURE_DIM;
use crate::model::gaussians::SH_C0;
use crate::model::{ply, GaussianCloud};
use crate::scene::MaskLevel;

/// `objects` tiles (at most 16) of `per_object` Gaussians each, in a grid on the z = 0 plane:
/// object `k` covers [1.5·(k mod c), +1] × [1.5·(k div c), +1] (c = ⌈√objects⌉), two Gaussian
/// layers thick, so a camera above the plane sees all of them. Returns the cloud (with
/// `instance_id`) and the codebook.
pub fn segmented_tiles(objects: usize, per_object: usize) -> (GaussianCloud, Vec<f32>) {
    let objects = objects.clamp(1, FEATURE_DIM);
    let per_object = per_object.max(1);
    let m = (((per_object as f64) / 2.0).sqrt().ceil() as usize).max(1);
    let cols = (objects as f64).sqrt().ceil() as usize;
    let spacing = 1.0 / m as f32;
    let mut cloud = GaussianCloud { sh_degree: 0, extra_channels: FEATURE_DIM, ..Default::default() };
    let mut ids = Vec::new();
    for k in 0..objects {
        let colour = crate::cli::render::palette(k as u32).map(|c| c as f32 / 255.0);
        let origin = [1.5 * (k % cols) as f32, 1.5 * (k / cols) as f32];
        for i in 0..per_object {
            let (a, b, c) = (i % m, (i / m) % m, i / (m * m));
            let p = [origin[0] + (a as f32 + 0.5) * spacing, origin[1] + (b as f32 + 0.5) * spacing, (c as f32 + 0.5) * spacing];
            cloud.means.push(p);
            cloud.log_scales.push([(spacing * 0.6).ln(); 3]);
            cloud.rotations.push([1.0, 0.0, 0.0, 0.0]);
            cloud.opacity_logits.push(3.0);
            cloud.sh.extend(colour.map(|v| (v - 0.5) / SH_C0));
            let mut f = [0.0f32; FEATURE_DIM];
            f[k] = 1.0;
            cloud.extra.extend_from_slice(&f);
            ids.push(k as u32);
        }
    }
    crate::edit::set_instance_ids(&mut cloud, &[MaskLevel::Object], &[ids]);
    let mut codebook = vec![0.0f32; objects * FEATURE_DIM];
    for k in 0..objects {
        codebook[k * FEATURE_DIM + k] = 10.0;
    }
    (cloud, codebook)
}

/// Writes a run folder the viewer opens: `point_cloud.ply` and `codebook.json`.
pub fn write_run(dir: &Path, cloud: &GaussianCloud, codebook: &[f32]) -> anyhow::Result<()> {
    crate::cli::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    ply::write_ply(&dir.join("point_cloud.ply"), cloud)?;
    CodebookFile::new(&[MaskLevel::Object], &[codebook.to_vec()]).write(dir)?;
    Ok(())
}
