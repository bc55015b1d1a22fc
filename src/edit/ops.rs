//! The edit operations: pure functions from a cloud (and a selection) to a new cloud.
//!
//! Every operation goes through [`GaussianCloud::gather`] or [`append`], which move all
//! per-Gaussian arrays together (SH, extra channels and every passthrough property), so ids and
//! features stay with their Gaussians.

use glam::{Quat, Vec3};

use super::sh_rotation::ShRotation;
use super::{EditError, Selection};
use crate::model::gaussians::SH_C0;
use crate::model::GaussianCloud;

/// Rotate and scale about `pivot`, then translate: `p' = pivot + rotation·(scale·(p − pivot)) +
/// translation`. Scaling is uniform (Gaussians stay the same shape, log-scales shift by ln s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidTransform {
    pub translation: Vec3,
    pub rotation: Quat,
    pub scale: f32,
    pub pivot: Vec3,
}

impl Default for RigidTransform {
    fn default() -> Self {
        RigidTransform::IDENTITY
    }
}

impl RigidTransform {
    pub const IDENTITY: RigidTransform = RigidTransform { translation: Vec3::ZERO, rotation: Quat::IDENTITY, scale: 1.0, pivot: Vec3::ZERO };

    pub fn from_translation(translation: Vec3) -> RigidTransform {
        RigidTransform { translation, ..RigidTransform::IDENTITY }
    }

    pub fn new(translation: Vec3, rotation: Quat, scale: f32) -> RigidTransform {
        RigidTransform { translation, rotation, scale, pivot: Vec3::ZERO }
    }

    pub fn with_pivot(self, pivot: Vec3) -> RigidTransform {
        RigidTransform { pivot, ..self }
    }

    pub fn apply_point(&self, p: Vec3) -> Vec3 {
        self.pivot + self.rotation.normalize() * (self.scale * (p - self.pivot)) + self.translation
    }

    /// Rejects what would corrupt the cloud: non-finite values, a zero rotation, scale ≤ 0.
    pub fn validate(&self) -> Result<(), EditError> {
        let finite = self.translation.is_finite() && self.pivot.is_finite() && self.rotation.is_finite() && self.scale.is_finite();
        if !finite {
            return Err(EditError::BadTransform("a value is not finite".into()));
        }
        if self.scale <= 0.0 {
            return Err(EditError::BadTransform(format!("scale must be positive, got {}", self.scale)));
        }
        if self.rotation.length_squared() < 1e-12 {
            return Err(EditError::BadTransform("the rotation quaternion is zero".into()));
        }
        Ok(())
    }
}

/// Hamilton product of (w, x, y, z) quaternions; no normalisation, so the cloud's stored
/// magnitudes survive a unit rotation.
fn quat_mul(a: [f32; 4], b: [f32; 4]) -> [f32; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// Mean position of the selected Gaussians (`None` for an empty selection).
pub fn centroid(cloud: &GaussianCloud, sel: &Selection) -> Result<Option<Vec3>, EditError> {
    sel.check(cloud.len())?;
    if sel.is_empty() {
        return Ok(None);
    }
    let sum = sel.indices().iter().fold(glam::DVec3::ZERO, |s, &i| s + Vec3::from(cloud.means[i]).as_dvec3());
    Ok(Some((sum / sel.len() as f64).as_vec3()))
}

/// The cloud without the selected Gaussians.
pub fn delete(cloud: &GaussianCloud, sel: &Selection) -> Result<GaussianCloud, EditError> {
    sel.check(cloud.len())?;
    Ok(cloud.gather(sel.invert(cloud.len()).indices()))
}

/// Keeps only the selected Gaussians (the scene reduced to the selection).
pub fn isolate(cloud: &GaussianCloud, sel: &Selection) -> Result<GaussianCloud, EditError> {
    extract(cloud, sel)
}

/// The selected Gaussians as a cloud of their own (same layout: SH degree, channels, properties).
pub fn extract(cloud: &GaussianCloud, sel: &Selection) -> Result<GaussianCloud, EditError> {
    sel.check(cloud.len())?;
    Ok(cloud.gather(sel.indices()))
}

/// Moves the selected Gaussians in place: positions, orientations, log-scales and SH bands ≥ 1.
pub fn transform_in_place(cloud: &mut GaussianCloud, sel: &Selection, t: &RigidTransform) -> Result<(), EditError> {
    t.validate()?;
    sel.check(cloud.len())?;
    let rotation = t.rotation.normalize();
    let q = [rotation.w, rotation.x, rotation.y, rotation.z];
    let ln_scale = t.scale.ln();
    // Band rotation is skipped for exact identities so an untouched SH stays bit-identical.
    let sh_rotation = (cloud.sh_degree > 0 && rotation != Quat::IDENTITY).then(|| ShRotation::new(rotation));
    let k = cloud.sh_per_gaussian();
    for &i in sel.indices() {
        cloud.means[i] = t.apply_point(Vec3::from(cloud.means[i])).to_array();
        cloud.rotations[i] = quat_mul(q, crate::model::gaussians::unit_rotation(cloud.rotations[i]));
        cloud.log_scales[i].iter_mut().for_each(|s| *s += ln_scale);
        if let Some(r) = &sh_rotation {
            r.rotate(cloud.sh_degree, &mut cloud.sh[i * k..(i + 1) * k]);
        }
    }
    Ok(())
}

/// The cloud with the selected Gaussians moved by `t`.
pub fn transform(cloud: &GaussianCloud, sel: &Selection, t: &RigidTransform) -> Result<GaussianCloud, EditError> {
    let mut out = cloud.clone();
    transform_in_place(&mut out, sel, t)?;
    Ok(out)
}

/// Appends `other` to `cloud`; both must have the same layout. Returns the new indices.
pub fn append(cloud: &mut GaussianCloud, other: &GaussianCloud) -> Result<Selection, EditError> {
    if cloud.sh_degree != other.sh_degree {
        return Err(EditError::Layout(format!("SH degree {} vs {}", cloud.sh_degree, other.sh_degree)));
    }
    if cloud.extra_channels != other.extra_channels {
        return Err(EditError::Layout(format!("{} vs {} feature channels", cloud.extra_channels, other.extra_channels)));
    }
    let names = |c: &GaussianCloud| c.passthrough.iter().map(|p| (p.name.clone(), p.scalar)).collect::<Vec<_>>();
    if names(cloud) != names(other) {
        return Err(EditError::Layout("the extra vertex properties differ".into()));
    }
    let start = cloud.len();
    cloud.means.extend_from_slice(&other.means);
    cloud.log_scales.extend_from_slice(&other.log_scales);
    cloud.rotations.extend_from_slice(&other.rotations);
    cloud.opacity_logits.extend_from_slice(&other.opacity_logits);
    cloud.sh.extend_from_slice(&other.sh);
    cloud.extra.extend_from_slice(&other.extra);
    for (p, q) in cloud.passthrough.iter_mut().zip(&other.passthrough) {
        p.data.extend_from_slice(&q.data);
    }
    Ok(Selection::range(start, cloud.len()))
}

/// Appends a copy of the selection moved by `t`; returns the new cloud and the copy's indices.
/// The copy keeps its instance ids and features (it is the same kind of object).
pub fn paste(cloud: &GaussianCloud, sel: &Selection, t: &RigidTransform) -> Result<(GaussianCloud, Selection), EditError> {
    paste_copy(cloud, &extract(cloud, sel)?, t)
}

/// Appends `copy` (Gaussians copied earlier, maybe from another state of the cloud) moved by
/// `t`; the cloud and the pasted Gaussians.
pub fn paste_copy(cloud: &GaussianCloud, copy: &GaussianCloud, t: &RigidTransform) -> Result<(GaussianCloud, Selection), EditError> {
    let mut copy = copy.clone();
    let everything = Selection::all(copy.len());
    transform_in_place(&mut copy, &everything, t)?;
    let mut out = cloud.clone();
    let pasted = append(&mut out, &copy)?;
    Ok((out, pasted))
}

/// Relative luminance of a linear RGB colour (Rec. 709 weights).
fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// Recolours the selection to `rgb` (each 0..1) and keeps its shading: each Gaussian's base colour
/// becomes `rgb` scaled by its own luminance over the selection's mean luminance (so the set's
/// mean colour is `rgb` and its texture stays), clamped to 0..1. The view-dependent bands keep
/// their strength but lose the old hue (each coefficient's three channels become their mean).
pub fn recolour(cloud: &GaussianCloud, sel: &Selection, rgb: [f32; 3]) -> Result<GaussianCloud, EditError> {
    sel.check(cloud.len())?;
    if !rgb.iter().all(|c| c.is_finite() && (0.0..=1.0).contains(c)) {
        return Err(EditError::BadColour(format!("each channel must be in 0..1, got {rgb:?}")));
    }
    let k = cloud.sh_per_gaussian();
    let base = |i: usize| std::array::from_fn::<f32, 3, _>(|c| (0.5 + SH_C0 * cloud.sh[i * k + c]).clamp(0.0, 1.0));
    let mean = if sel.is_empty() { 0.0 } else { sel.indices().iter().map(|&i| luminance(base(i)) as f64).sum::<f64>() / sel.len() as f64 };
    let mut out = cloud.clone();
    for &i in sel.indices() {
        // A black selection has no shading to keep: it takes the colour flat.
        let shade = if mean > 1e-6 { luminance(base(i)) / mean as f32 } else { 1.0 };
        for (dc, target) in out.sh[i * k..i * k + 3].iter_mut().zip(rgb) {
            *dc = ((target * shade).clamp(0.0, 1.0) - 0.5) / SH_C0;
        }
        for j in (3..k).step_by(3) {
            let grey = (out.sh[i * k + j] + out.sh[i * k + j + 1] + out.sh[i * k + j + 2]) / 3.0;
            out.sh[i * k + j..i * k + j + 3].fill(grey);
        }
    }
    Ok(out)
}

/// Only the standard 3DGS properties: no features (`obj_dc_*`), ids or unknown properties, for
/// viewers that reject extra vertex properties.
pub fn strip_extensions(cloud: &GaussianCloud) -> GaussianCloud {
    GaussianCloud { extra_channels: 0, extra: Vec::new(), passthrough: Vec::new(), ..cloud.clone() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ply::{PassthroughProperty, PlyScalar};
    use std::f32::consts::FRAC_PI_2;

    /// A cloud in which every per-Gaussian value encodes its Gaussian's index, so a misaligned
    /// array shows as a mismatch.
    fn tagged(n: usize) -> GaussianCloud {
        let degree = 2;
        let k = crate::model::gaussians::sh_coeffs(degree) * 3;
        GaussianCloud {
            means: (0..n).map(|i| [i as f32, 1.0, 2.0]).collect(),
            log_scales: (0..n).map(|i| [i as f32 * 0.01; 3]).collect(),
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
            opacity_logits: (0..n).map(|i| i as f32).collect(),
            sh_degree: degree,
            sh: (0..n).flat_map(|i| (0..k).map(move |j| (i * 1000 + j) as f32)).collect(),
            extra_channels: 3,
            extra: (0..n).flat_map(|i| (0..3).map(move |c| (i * 10 + c) as f32)).collect(),
            passthrough: vec![
                PassthroughProperty { name: "instance_id".into(), scalar: PlyScalar::I32, data: (0..n as i32).flat_map(|i| i.to_le_bytes()).collect() },
                PassthroughProperty { name: "tag".into(), scalar: PlyScalar::U16, data: (0..n as u16).flat_map(|i| (i * 3).to_le_bytes()).collect() },
            ],
        }
    }

    #[test]
    fn recolour_sets_the_mean_colour_keeps_shading_and_greys_the_view_dependent_bands() {
        let k = crate::model::gaussians::sh_coeffs(2) * 3;
        let mut cloud = tagged(5);
        // Base colours: a dark and a bright grey-green in the selection, others untouched.
        let colour = |c: [f32; 3]| c.map(|v| (v - 0.5) / SH_C0);
        for (i, c) in [(1, [0.2, 0.3, 0.2]), (3, [0.4, 0.6, 0.4]), (4, [0.9, 0.1, 0.1])] {
            cloud.sh[i * k..i * k + 3].copy_from_slice(&colour(c));
        }
        let sel = Selection::from_indices([1, 3]);
        let target = [0.2, 0.3, 0.6];
        let out = recolour(&cloud, &sel, target).unwrap();
        let base = |c: &GaussianCloud, i: usize| std::array::from_fn::<f32, 3, _>(|ch| 0.5 + SH_C0 * c.sh[i * k + ch]);
        let (a, b) = (base(&out, 1), base(&out, 3));
        for ch in 0..3 {
            assert!(((a[ch] + b[ch]) / 2.0 - target[ch]).abs() < 1e-5, "the mean colour is the target: {a:?} {b:?}");
            // Gaussian 3 was twice as bright as 1 and still is.
            assert!((b[ch] - 2.0 * a[ch]).abs() < 1e-5, "{a:?} {b:?}");
        }
        for j in (3..k).step_by(3) {
            let grey = |c: &GaussianCloud| (c.sh[3 * k + j] + c.sh[3 * k + j + 1] + c.sh[3 * k + j + 2]) / 3.0;
            assert_eq!(out.sh[3 * k + j..3 * k + j + 3], [grey(&cloud); 3], "coefficient {}", j / 3);
        }
        for i in [0, 2, 4] {
            assert_eq!(out.sh[i * k..(i + 1) * k], cloud.sh[i * k..(i + 1) * k], "Gaussian {i} is not selected");
        }
        assert_eq!((out.means.clone(), out.extra.clone(), out.passthrough.clone()), (cloud.means.clone(), cloud.extra.clone(), cloud.passthrough.clone()));
        assert!(matches!(recolour(&cloud, &sel, [1.5, 0.0, 0.0]), Err(EditError::BadColour(_))));
        assert!(matches!(recolour(&cloud, &Selection::from_indices([9]), target), Err(EditError::OutOfRange { .. })));
        // A black selection takes the colour flat.
        let mut black = cloud.clone();
        black.sh[k..k + 3].copy_from_slice(&colour([0.0; 3]));
        let flat = recolour(&black, &Selection::from_indices([1]), target).unwrap();
        assert!(base(&flat, 1).iter().zip(target).all(|(a, b)| (a - b).abs() < 1e-5));
    }

    /// The original index of Gaussian `g`, read from every array; fails if they disagree.
    fn origin(cloud: &GaussianCloud, g: usize) -> usize {
        let from_opacity = cloud.opacity_logits[g] as usize;
        let k = cloud.sh_per_gaussian();
        let checks = [
            ("sh", (cloud.sh[g * k] / 1000.0).round() as usize),
            ("extra", (cloud.extra[g * 3] / 10.0).round() as usize),
            ("instance_id", cloud.passthrough[0].value(g).unwrap() as usize),
            ("tag", cloud.passthrough[1].value(g).unwrap() as usize / 3),
            ("log_scales", (cloud.log_scales[g][0] * 100.0).round() as usize),
        ];
        for (name, v) in checks {
            assert_eq!(v, from_opacity, "{name} of Gaussian {g} is misaligned");
        }
        // Extra channels within a Gaussian stay in order.
        assert_eq!(cloud.extra[g * 3 + 2] - cloud.extra[g * 3], 2.0);
        from_opacity
    }

    fn origins(cloud: &GaussianCloud) -> Vec<usize> {
        cloud.validate().unwrap();
        cloud.passthrough.iter().for_each(|p| assert_eq!(p.len(), cloud.len()));
        (0..cloud.len()).map(|g| origin(cloud, g)).collect()
    }

    #[test]
    fn every_array_stays_aligned_after_every_op() {
        let cloud = tagged(10);
        let sel = Selection::from_indices([1, 4, 5, 9]);
        assert_eq!(origins(&delete(&cloud, &sel).unwrap()), vec![0, 2, 3, 6, 7, 8]);
        assert_eq!(origins(&isolate(&cloud, &sel).unwrap()), vec![1, 4, 5, 9]);
        assert_eq!(origins(&extract(&cloud, &sel).unwrap()), vec![1, 4, 5, 9]);
        // A translation leaves SH, scales and everything else untouched.
        let (pasted, new) = paste(&cloud, &sel, &RigidTransform::from_translation(Vec3::X)).unwrap();
        assert_eq!(new, Selection::range(10, 14));
        assert_eq!(origins(&pasted), [(0..10).collect::<Vec<_>>(), vec![1, 4, 5, 9]].concat());
        assert_eq!(pasted.means[12], [6.0, 1.0, 2.0]);
        let moved = transform(&pasted, &new, &RigidTransform::from_translation(Vec3::Y)).unwrap();
        assert_eq!(origins(&moved), origins(&pasted));
        let after = delete(&moved, &Selection::from_indices([0, 11])).unwrap();
        assert_eq!(origins(&after), vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 1, 5, 9]);
    }

    #[test]
    fn out_of_range_selections_are_errors_not_panics() {
        let cloud = tagged(3);
        let sel = Selection::from_indices([1, 3]);
        assert!(matches!(delete(&cloud, &sel), Err(EditError::OutOfRange { index: 3, len: 3 })));
        assert!(paste(&cloud, &sel, &RigidTransform::IDENTITY).is_err());
        assert!(transform(&cloud, &Selection::all(1), &RigidTransform { scale: 0.0, ..RigidTransform::IDENTITY }).is_err());
        assert!(transform(&cloud, &Selection::all(1), &RigidTransform { translation: Vec3::NAN, ..RigidTransform::IDENTITY }).is_err());
    }

    #[test]
    fn transform_moves_rotates_and_scales_about_the_pivot() {
        let mut cloud = tagged(2);
        cloud.means[0] = [2.0, 0.0, 5.0];
        cloud.rotations[0] = [2.0, 0.0, 0.0, 0.0]; // unnormalised identity
        let k = cloud.sh_per_gaussian();
        cloud.sh[..k].fill(0.0);
        cloud.sh[3 * 3] = 1.0; // x-type band-1 coefficient, red
        let t = RigidTransform::new(Vec3::new(0.0, 0.0, 1.0), Quat::from_rotation_z(FRAC_PI_2), 2.0).with_pivot(Vec3::new(1.0, 0.0, 5.0));
        let out = transform(&cloud, &Selection::from_indices([0]), &t).unwrap();
        // (2,0,5) − pivot = (1,0,0) → scaled (2,0,0) → rotated (0,2,0) → + pivot + t.
        let m = Vec3::from(out.means[0]);
        assert!((m - Vec3::new(1.0, 2.0, 6.0)).length() < 1e-5, "{m}");
        let q = out.rotations[0];
        // Moved rotations come out normalised.
        let s = std::f32::consts::FRAC_1_SQRT_2;
        assert!((q[0] - s).abs() < 1e-5 && (q[3] - s).abs() < 1e-5 && q[1].abs() < 1e-6 && q[2].abs() < 1e-6, "{q:?}");
        assert!((out.log_scales[0][1] - (0.0 + 2f32.ln())).abs() < 1e-6);
        // The x-type coefficient moved into the y-type one (coefficient 1).
        assert!((out.sh[3] - 1.0).abs() < 1e-5 && out.sh[3 * 3].abs() < 1e-5);
        // The other Gaussian is untouched.
        assert_eq!(out.means[1], cloud.means[1]);
        assert_eq!(out.sh[k..], cloud.sh[k..]);
        // A zero rotation is drawn as the identity, so it turns as one.
        cloud.rotations[0] = [0.0; 4];
        let q = transform(&cloud, &Selection::from_indices([0]), &t).unwrap().rotations[0];
        assert!((q[0] - s).abs() < 1e-5 && (q[3] - s).abs() < 1e-5, "{q:?}");
    }

    #[test]
    fn rotation_composes_with_the_stored_quaternion() {
        let mut cloud = tagged(1);
        let q0 = Quat::from_rotation_x(0.3);
        cloud.rotations[0] = [q0.w, q0.x, q0.y, q0.z];
        let r = Quat::from_rotation_y(0.7);
        let out = transform(&cloud, &Selection::all(1), &RigidTransform::new(Vec3::ZERO, r, 1.0)).unwrap();
        let want = r * q0;
        let got = out.rotations[0];
        assert!((Quat::from_xyzw(got[1], got[2], got[3], got[0]) - want).length() < 1e-6);
    }

    #[test]
    fn append_rejects_other_layouts_and_strip_removes_extensions() {
        let mut a = tagged(2);
        let b = strip_extensions(&tagged(2));
        assert!(b.passthrough.is_empty() && b.extra_channels == 0 && b.extra.is_empty());
        assert_eq!(b.means, a.means);
        assert!(matches!(append(&mut a, &b), Err(EditError::Layout(_))));
        assert_eq!(a.len(), 2);
    }

    #[test]
    fn centroid_of_a_selection() {
        let cloud = tagged(4);
        assert_eq!(centroid(&cloud, &Selection::from_indices([1, 3])).unwrap(), Some(Vec3::new(2.0, 1.0, 2.0)));
        assert_eq!(centroid(&cloud, &Selection::none()).unwrap(), None);
    }
}
