//! Rays against the scene's Gaussians, each taken as the ellipsoid at `k` standard deviations,
//! for picking and "place on surface".
//!
//! An own bounding-volume hierarchy over the ellipsoids' AABBs with an exact ray–ellipsoid test
//! per leaf: a collision library would bring its own math stack into the build and still need the
//! ellipsoid test written here (non-uniformly scaled spheres are not among its primitives).

use glam::{Mat3, Quat, Vec3};

use super::{EditError, Selection};
use crate::model::gaussians::sigmoid;
use crate::model::GaussianCloud;

/// Gaussians per BVH leaf.
const LEAF_SIZE: usize = 4;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RaycastOptions {
    /// The ellipsoid of a Gaussian is its `k_sigma`-σ level set (2: close to the visible edge of a
    /// dense Gaussian; 3: the renderer's footprint).
    pub k_sigma: f32,
    /// Gaussians more transparent than this (after the sigmoid) do not stop rays: floaters and
    /// faint fill would otherwise hide the surface.
    pub min_opacity: f32,
}

impl Default for RaycastOptions {
    fn default() -> Self {
        RaycastOptions { k_sigma: 2.0, min_opacity: 0.1 }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance from the ray origin (Euclidean: the direction is normalised first).
    pub distance: f32,
    pub point: Vec3,
    /// Index of the Gaussian hit, in the cloud the BVH was built from.
    pub index: usize,
}

#[derive(Clone, Copy, Debug)]
struct Ellipsoid {
    center: Vec3,
    /// World to the unit sphere's frame: `diag(1 / (k·s)) · Rᵀ`.
    to_unit: Mat3,
    index: usize,
}

impl Ellipsoid {
    /// Entry distance along a unit direction; rays starting inside do not hit (a Gaussian around
    /// the camera would otherwise hide the whole scene).
    fn intersect(&self, origin: Vec3, dir: Vec3) -> Option<f32> {
        let o = self.to_unit * (origin - self.center);
        let d = self.to_unit * dir;
        let a = d.dot(d);
        if o.dot(o) <= 1.0 || a <= 0.0 {
            return None;
        }
        // From the closest approach rather than b² − ac: for a small Gaussian far away |o| is
        // huge in the unit frame and the textbook discriminant cancels catastrophically in f32.
        let t_closest = -o.dot(d) / a;
        let p = o + d * t_closest;
        let h2 = 1.0 - p.dot(p);
        if h2 < 0.0 {
            return None;
        }
        let t = t_closest - (h2 / a).sqrt();
        (t >= 0.0).then_some(t)
    }

    /// For an origin inside, the distance along a unit direction to where the ray leaves.
    fn exit(&self, origin: Vec3, dir: Vec3) -> Option<f32> {
        let o = self.to_unit * (origin - self.center);
        let d = self.to_unit * dir;
        let a = d.dot(d);
        if o.dot(o) > 1.0 || a <= 0.0 {
            return None;
        }
        let t_closest = -o.dot(d) / a;
        let p = o + d * t_closest;
        Some(t_closest + ((1.0 - p.dot(p)).max(0.0) / a).sqrt())
    }
}

#[derive(Clone, Copy, Debug)]
struct Node {
    min: Vec3,
    max: Vec3,
    /// Leaf: first entry in `order`; inner: index of the right child (the left one follows).
    first_or_right: u32,
    /// Entries in a leaf; 0 for an inner node.
    count: u32,
}

/// A ray-casting structure over a cloud's Gaussians.
#[derive(Clone, Debug)]
pub struct GaussianBvh {
    nodes: Vec<Node>,
    ellipsoids: Vec<Ellipsoid>,
}

/// The ellipsoid of Gaussian `i` and its AABB, or `None` for transparent or degenerate ones.
fn ellipsoid(cloud: &GaussianCloud, i: usize, opts: &RaycastOptions) -> Option<(Ellipsoid, Vec3, Vec3)> {
    if sigmoid(cloud.opacity_logits[i]) < opts.min_opacity {
        return None;
    }
    let q = cloud.rotations[i];
    let center = Vec3::from(cloud.means[i]);
    if !(q.iter().all(|c| c.is_finite()) && center.is_finite()) {
        return None;
    }
    let [w, x, y, z] = crate::model::gaussians::unit_rotation(q);
    let r = Mat3::from_quat(Quat::from_xyzw(x, y, z, w));
    // Very flat Gaussians stay valid ellipsoids; the floor keeps 1/s finite.
    let radii = Vec3::from(cloud.log_scales[i]).exp().max(Vec3::splat(1e-7)) * opts.k_sigma;
    if !radii.is_finite() {
        return None;
    }
    let to_unit = Mat3::from_diagonal(radii.recip()) * r.transpose();
    let m = Mat3::from_cols(r.x_axis * radii.x, r.y_axis * radii.y, r.z_axis * radii.z);
    let half = (m.x_axis * m.x_axis + m.y_axis * m.y_axis + m.z_axis * m.z_axis).sqrt();
    Some((Ellipsoid { center, to_unit, index: i }, center - half, center + half))
}

/// Entry and exit of a ray (with `inv_dir = 1/dir`) through an AABB, clipped to `[0, t_max]`.
fn slab(min: Vec3, max: Vec3, origin: Vec3, inv_dir: Vec3, t_max: f32) -> Option<f32> {
    let t1 = (min - origin) * inv_dir;
    let t2 = (max - origin) * inv_dir;
    // NaN (0·∞ on a slab boundary) falls out of min/max as the other operand.
    let near = t1.min(t2).max_element().max(0.0);
    let far = t1.max(t2).min_element().min(t_max);
    (near <= far).then_some(near)
}

impl GaussianBvh {
    pub fn build(cloud: &GaussianCloud, opts: &RaycastOptions) -> GaussianBvh {
        GaussianBvh::build_excluding(cloud, opts, &Selection::none())
    }

    /// A BVH of every Gaussian not in `exclude` (e.g. the set being placed, so it does not land on
    /// itself).
    pub fn build_excluding(cloud: &GaussianCloud, opts: &RaycastOptions, exclude: &Selection) -> GaussianBvh {
        let mut items: Vec<(Ellipsoid, Vec3, Vec3)> = (0..cloud.len()).filter(|&i| !exclude.contains(i)).filter_map(|i| ellipsoid(cloud, i, opts)).collect();
        let mut nodes = Vec::with_capacity(2 * items.len() / LEAF_SIZE + 1);
        if !items.is_empty() {
            build_node(&mut items, 0, &mut nodes);
        }
        GaussianBvh { nodes, ellipsoids: items.into_iter().map(|(e, _, _)| e).collect() }
    }

    /// Gaussians in the structure (the opaque enough, well-formed ones).
    pub fn len(&self) -> usize {
        self.ellipsoids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ellipsoids.is_empty()
    }

    /// The nearest ellipsoid the ray enters (`dir` need not be normalised).
    pub fn raycast(&self, origin: Vec3, dir: Vec3) -> Option<Hit> {
        let dir = dir.try_normalize()?;
        if self.nodes.is_empty() || !origin.is_finite() {
            return None;
        }
        let inv_dir = dir.recip();
        let mut best: Option<(f32, usize)> = None;
        let mut stack = vec![0u32];
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            let t_max = best.map_or(f32::INFINITY, |b| b.0);
            if slab(node.min, node.max, origin, inv_dir, t_max).is_none() {
                continue;
            }
            if node.count > 0 {
                let first = node.first_or_right as usize;
                for (j, e) in self.ellipsoids[first..first + node.count as usize].iter().enumerate() {
                    if let Some(t) = e.intersect(origin, dir) {
                        if best.is_none_or(|b| t < b.0) {
                            best = Some((t, first + j));
                        }
                    }
                }
            } else {
                stack.push(node.first_or_right);
                stack.push(n + 1);
            }
        }
        best.map(|(t, j)| Hit { distance: t, point: origin + dir * t, index: self.ellipsoids[j].index })
    }
}

impl GaussianBvh {
    /// `origin` moved along unit `dir` until it lies in no ellipsoid: past the far side of each
    /// one it starts in, and of those it then lands in (at most `MAX_EXITS` of them).
    fn outside_along(&self, origin: Vec3, dir: Vec3) -> Vec3 {
        const MAX_EXITS: usize = 256;
        let mut p = origin;
        for _ in 0..MAX_EXITS {
            let mut furthest: Option<f32> = None;
            let mut stack = vec![0u32];
            while let Some(n) = stack.pop() {
                let Some(node) = self.nodes.get(n as usize) else { break };
                if p.cmplt(node.min).any() || p.cmpgt(node.max).any() {
                    continue;
                }
                if node.count > 0 {
                    let first = node.first_or_right as usize;
                    for e in &self.ellipsoids[first..first + node.count as usize] {
                        if let Some(t) = e.exit(p, dir) {
                            furthest = Some(furthest.map_or(t, |f| f.max(t)));
                        }
                    }
                } else {
                    stack.push(node.first_or_right);
                    stack.push(n + 1);
                }
            }
            match furthest {
                // A hair past the surface, relative to where it is.
                Some(t) => p += dir * (t * (1.0 + 1e-4) + 1e-6 * (1.0 + p.length())),
                None => break,
            }
        }
        p
    }
}

/// Builds the subtree over `items` (whose first entry sits at `offset` of the final order) and
/// returns its node index. Splits at the median along the longest axis of the centres.
fn build_node(items: &mut [(Ellipsoid, Vec3, Vec3)], offset: usize, nodes: &mut Vec<Node>) -> u32 {
    let (min, max) = items.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), (_, a, b)| (lo.min(*a), hi.max(*b)));
    let index = nodes.len() as u32;
    nodes.push(Node { min, max, first_or_right: offset as u32, count: items.len() as u32 });
    if items.len() <= LEAF_SIZE {
        return index;
    }
    let (cmin, cmax) = items.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), (e, _, _)| (lo.min(e.center), hi.max(e.center)));
    let extent = cmax - cmin;
    let axis = if extent.x >= extent.y && extent.x >= extent.z { 0 } else if extent.y >= extent.z { 1 } else { 2 };
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| a.0.center[axis].total_cmp(&b.0.center[axis]));
    let (left, right) = items.split_at_mut(mid);
    build_node(left, offset, nodes);
    let right_index = build_node(right, offset + mid, nodes);
    nodes[index as usize].first_or_right = right_index;
    nodes[index as usize].count = 0;
    index
}

/// The lowest and highest points of the selection's ellipsoids along the unit `up` (heights,
/// `p·up`), ignoring transparent Gaussians; `None` if nothing opaque is selected.
pub fn height_range(cloud: &GaussianCloud, sel: &Selection, up: Vec3, opts: &RaycastOptions) -> Result<Option<(f32, f32)>, EditError> {
    sel.check(cloud.len())?;
    let up = up.try_normalize().ok_or_else(|| EditError::BadTransform("the up direction is zero".into()))?;
    let mut range: Option<(f32, f32)> = None;
    for &i in sel.indices() {
        if let Some((e, _, _)) = ellipsoid(cloud, i, opts) {
            // The ellipsoid is {c + A·u : |u| ≤ 1} with A = to_unit⁻¹, so it reaches |Aᵀ·up| along up.
            let reach = (e.to_unit.inverse().transpose() * up).length();
            let h = e.center.dot(up);
            range = Some(match range {
                None => (h - reach, h + reach),
                Some((lo, hi)) => (lo.min(h - reach), hi.max(h + reach)),
            });
        }
    }
    Ok(range)
}

/// Where the selection lands when dropped along `-up` onto `scene`: a ray from the top of the
/// selection (above its centroid) straight down; the returned offset moves the selection so its
/// lowest point sits on the hit. A top sunk into the scene's Gaussians (an object pushed into
/// the floor) starts the ray above them instead, so the object is lifted onto their surface.
/// `None` when there is nothing below; an error when the selection has no opaque Gaussian (it
/// has no extent to rest on anything).
pub fn drop_onto(scene: &GaussianBvh, cloud: &GaussianCloud, sel: &Selection, up: Vec3, opts: &RaycastOptions) -> Result<Option<(Vec3, Hit)>, EditError> {
    let up = up.try_normalize().ok_or_else(|| EditError::BadTransform("the up direction is zero".into()))?;
    let Some((low, high)) = height_range(cloud, sel, up, opts)? else { return Err(EditError::NothingOpaque("place")) };
    let Some(center) = super::ops::centroid(cloud, sel)? else { return Err(EditError::NothingOpaque("place")) };
    let origin = scene.outside_along(center + up * (high - center.dot(up)), up);
    Ok(scene.raycast(origin, -up).map(|hit| (up * (hit.point.dot(up) - low), hit)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edit::{ops, RigidTransform};
    use rand::{Rng, SeedableRng};

    fn gaussian(cloud: &mut GaussianCloud, mean: Vec3, scales: Vec3, rot: Quat) {
        cloud.means.push(mean.to_array());
        cloud.log_scales.push(scales.to_array().map(f32::ln));
        cloud.rotations.push([rot.w, rot.x, rot.y, rot.z]);
        cloud.opacity_logits.push(3.0);
        cloud.sh.extend([0.0; 3]);
    }

    #[test]
    fn ray_hits_a_rotated_gaussian_at_its_k_sigma_surface() {
        let mut cloud = GaussianCloud::default();
        // Turned 90° about x: the 0.5 axis (local y) points along world z.
        gaussian(&mut cloud, Vec3::new(0.0, 0.0, 5.0), Vec3::new(1.0, 0.5, 0.25), Quat::from_rotation_x(std::f32::consts::FRAC_PI_2));
        gaussian(&mut cloud, Vec3::new(10.0, 0.0, 0.0), Vec3::splat(0.1), Quat::IDENTITY);
        let bvh = GaussianBvh::build(&cloud, &RaycastOptions::default());
        let hit = bvh.raycast(Vec3::ZERO, Vec3::Z * 3.0).expect("hit");
        assert_eq!(hit.index, 0);
        assert!((hit.distance - 4.0).abs() < 1e-5, "{hit:?}");
        assert!((hit.point - Vec3::new(0.0, 0.0, 4.0)).length() < 1e-5);
        // At 3σ, from the side: the 1.0 axis still lies along world x.
        let bvh3 = GaussianBvh::build(&cloud, &RaycastOptions { k_sigma: 3.0, ..Default::default() });
        let side = bvh3.raycast(Vec3::new(-10.0, 0.0, 5.0), Vec3::X).unwrap();
        assert!((side.distance - 7.0).abs() < 1e-5, "{side:?}");
        // Missing everything, pointing away, starting inside.
        assert!(bvh.raycast(Vec3::ZERO, -Vec3::Z).is_none());
        assert!(bvh.raycast(Vec3::new(0.0, 3.0, 0.0), Vec3::Z).is_none());
        assert!(bvh.raycast(Vec3::new(0.0, 0.0, 5.0), Vec3::Z).is_none());
        assert!(bvh.raycast(Vec3::ZERO, Vec3::ZERO).is_none());
        // Transparent Gaussians are not in the structure.
        cloud.opacity_logits[0] = -5.0;
        assert!(GaussianBvh::build(&cloud, &RaycastOptions::default()).raycast(Vec3::ZERO, Vec3::Z).is_none());
    }

    #[test]
    fn bvh_agrees_with_brute_force() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(5);
        let mut cloud = GaussianCloud::default();
        let mut r = |lo: f32, hi: f32| rng.random_range(lo..hi);
        for _ in 0..500 {
            let axis = Vec3::new(r(-1.0, 1.0), r(-1.0, 1.0), r(-1.0, 1.0)).try_normalize().unwrap_or(Vec3::Z);
            gaussian(&mut cloud, Vec3::new(r(-5.0, 5.0), r(-5.0, 5.0), r(-5.0, 5.0)), Vec3::new(r(0.01, 0.3), r(0.01, 0.3), r(0.01, 0.3)), Quat::from_axis_angle(axis, r(-3.0, 3.0)));
        }
        let opts = RaycastOptions::default();
        let bvh = GaussianBvh::build(&cloud, &opts);
        let all: Vec<Ellipsoid> = (0..cloud.len()).filter_map(|i| ellipsoid(&cloud, i, &opts)).map(|e| e.0).collect();
        let mut hits = 0;
        for _ in 0..300 {
            let origin = Vec3::new(r(-8.0, 8.0), r(-8.0, 8.0), r(-8.0, 8.0));
            let dir = (Vec3::new(r(-3.0, 3.0), r(-3.0, 3.0), r(-3.0, 3.0)) - origin).normalize();
            let brute = all.iter().filter_map(|e| e.intersect(origin, dir).map(|t| (t, e.index))).min_by(|a, b| a.0.total_cmp(&b.0));
            let got = bvh.raycast(origin, dir).map(|h| (h.distance, h.index));
            // raycast normalises `dir` again, which may move it by an ulp.
            match (got, brute) {
                (Some(g), Some(b)) => assert!(g.1 == b.1 && (g.0 - b.0).abs() < 1e-5, "{g:?} vs {b:?}"),
                (g, b) => assert_eq!(g, b),
            }
            hits += got.is_some() as usize;
        }
        assert!(hits > 30, "only {hits} rays hit: the test says little");
    }

    #[test]
    fn a_pasted_set_is_placed_with_its_lowest_point_on_the_surface() {
        let mut cloud = GaussianCloud::default();
        // A floor of flat discs at z = 0 …
        for x in -5..=5 {
            for y in -5..=5 {
                gaussian(&mut cloud, Vec3::new(x as f32 * 0.5, y as f32 * 0.5, 0.0), Vec3::new(0.4, 0.4, 0.01), Quat::IDENTITY);
            }
        }
        let floor = cloud.len();
        // … and an object of three Gaussians floating above it.
        gaussian(&mut cloud, Vec3::new(3.0, 3.0, 2.0), Vec3::splat(0.1), Quat::IDENTITY);
        gaussian(&mut cloud, Vec3::new(3.0, 3.2, 2.3), Vec3::new(0.2, 0.05, 0.3), Quat::from_rotation_y(0.4));
        gaussian(&mut cloud, Vec3::new(3.1, 3.0, 2.6), Vec3::splat(0.1), Quat::IDENTITY);
        let object = Selection::range(floor, cloud.len());
        let (scene, pasted) = ops::paste(&cloud, &object, &RigidTransform::from_translation(Vec3::new(-3.0, -3.0, 1.0))).unwrap();
        let opts = RaycastOptions::default();
        let bvh = GaussianBvh::build_excluding(&scene, &opts, &pasted);
        let (offset, hit) = drop_onto(&bvh, &scene, &pasted, Vec3::Z, &opts).unwrap().expect("lands on the floor");
        assert!(hit.index < floor, "hit {hit:?}");
        // The disc tops are at 2σ = 0.02, a little lower off a disc's centre.
        assert!((hit.point.z - 0.02).abs() < 5e-4, "{hit:?}");
        let placed = ops::transform(&scene, &pasted, &RigidTransform::from_translation(offset)).unwrap();
        let (low, _) = height_range(&placed, &pasted, Vec3::Z, &opts).unwrap().unwrap();
        assert!((low - hit.point.z).abs() < 1e-5, "lowest point at {low}, hit at {}", hit.point.z);
        // A set sunk into the floor (its top inside the floor's discs) is lifted onto it.
        let (_, top) = height_range(&scene, &pasted, Vec3::Z, &opts).unwrap().unwrap();
        let sunk = ops::transform(&scene, &pasted, &RigidTransform::from_translation(Vec3::new(0.0, 0.0, 0.01 - top))).unwrap();
        let (offset, hit) = drop_onto(&bvh, &sunk, &pasted, Vec3::Z, &opts).unwrap().expect("a sunk set lands on the floor's top");
        assert!(hit.index < floor && (hit.point.z - 0.02).abs() < 5e-4, "{hit:?}");
        assert!(offset.z > 0.0, "it moves up: {offset}");
        // Nothing below a set placed off the floor's edge.
        let (far, far_sel) = ops::paste(&cloud, &object, &RigidTransform::from_translation(Vec3::new(20.0, 0.0, 0.0))).unwrap();
        let far_bvh = GaussianBvh::build_excluding(&far, &opts, &far_sel);
        assert!(drop_onto(&far_bvh, &far, &far_sel, Vec3::Z, &opts).unwrap().is_none());
        // A transparent set cannot be placed; a zero up is an error, not NaNs.
        let mut clear = far.clone();
        far_sel.indices().iter().for_each(|&i| clear.opacity_logits[i] = -9.0);
        assert_eq!(drop_onto(&far_bvh, &clear, &far_sel, Vec3::Z, &opts), Err(EditError::NothingOpaque("place")));
        assert!(drop_onto(&far_bvh, &far, &far_sel, Vec3::ZERO, &opts).is_err());
    }
}
