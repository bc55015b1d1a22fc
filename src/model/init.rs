//! Initial Gaussians: from SfM points, or random inside the cameras' view frusta.

use glam::{DMat3, DVec3, Vec3};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use super::gaussians::{inverse_sigmoid, sh_coeffs, GaussianCloud, SH_C0};
use crate::scene::{Camera, PointCloud};

/// Smallest mean squared neighbour distance (as in reference 3DGS), so duplicates get a finite scale.
const MIN_DIST2: f32 = 1e-7;

/// Gaussians on the given points, initialised like reference 3DGS: isotropic scale from the mean
/// squared distance to the 3 nearest other points, opacity 0.1, colour in the DC band.
pub fn from_points(points: &PointCloud, sh_degree: u32) -> GaussianCloud {
    let n = points.positions.len();
    let kt = sh_coeffs(sh_degree);
    let dist2 = mean_knn_dist2(&points.positions, 3);
    let mut sh = vec![0.0; n * kt * 3];
    for i in 0..n {
        let rgb = points.colors.get(i).copied().unwrap_or(Vec3::splat(0.5));
        for ch in 0..3 {
            sh[i * kt * 3 + ch] = (rgb[ch] - 0.5) / SH_C0;
        }
    }
    GaussianCloud {
        means: points.positions.iter().map(|p| p.to_array()).collect(),
        log_scales: dist2.iter().map(|&d| [d.max(MIN_DIST2).sqrt().ln(); 3]).collect(),
        rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
        opacity_logits: vec![inverse_sigmoid(0.1); n],
        sh_degree,
        sh,
        extra_channels: 0,
        extra: Vec::new(),
        passthrough: Vec::new(),
    }
}

/// Mean squared distance from each point to its `k` nearest other points (fewer when the cloud
/// is smaller; a lone point gets 0.01² so it still has a visible size).
pub fn mean_knn_dist2(positions: &[Vec3], k: usize) -> Vec<f32> {
    let tree = KdTree::build(positions);
    (0..positions.len())
        .into_par_iter()
        .map(|i| {
            let mut best = Knn::new(k);
            tree.search(positions[i], i, &mut best);
            let found = &best.d2[..best.len];
            if found.is_empty() {
                1e-4
            } else {
                found.iter().sum::<f32>() / found.len() as f32
            }
        })
        .collect()
}

/// An implicit kd-tree: `order` is a permutation of the points where the median of each range is
/// the node splitting that range along `axis[mid]`.
struct KdTree<'a> {
    points: &'a [Vec3],
    order: Vec<u32>,
    axis: Vec<u8>,
}

impl<'a> KdTree<'a> {
    fn build(points: &'a [Vec3]) -> KdTree<'a> {
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        let mut axis = vec![0u8; points.len()];
        Self::build_range(points, &mut order, &mut axis);
        KdTree { points, order, axis }
    }

    fn build_range(points: &[Vec3], order: &mut [u32], axis: &mut [u8]) {
        if order.len() <= 1 {
            return;
        }
        // Split along the widest extent: robust to flat or elongated scenes.
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        for &i in order.iter() {
            let p = points[i as usize];
            lo = lo.min(p);
            hi = hi.max(p);
        }
        let ext = hi - lo;
        let a = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let mid = order.len() / 2;
        order.select_nth_unstable_by(mid, |&i, &j| points[i as usize][a].total_cmp(&points[j as usize][a]));
        axis[mid] = a as u8;
        let (ol, or) = order.split_at_mut(mid);
        let (al, ar) = axis.split_at_mut(mid);
        let (or, ar) = (&mut or[1..], &mut ar[1..]);
        if ol.len() > 4096 {
            rayon::join(|| Self::build_range(points, ol, al), || Self::build_range(points, or, ar));
        } else {
            Self::build_range(points, ol, al);
            Self::build_range(points, or, ar);
        }
    }

    fn search(&self, q: Vec3, skip: usize, best: &mut Knn) {
        self.search_range(0, self.order.len(), q, skip, best);
    }

    fn search_range(&self, lo: usize, hi: usize, q: Vec3, skip: usize, best: &mut Knn) {
        if lo >= hi {
            return;
        }
        let mid = lo + (hi - lo) / 2;
        let idx = self.order[mid] as usize;
        let p = self.points[idx];
        if idx != skip {
            best.offer(q.distance_squared(p));
        }
        if hi - lo == 1 {
            return;
        }
        let a = self.axis[mid] as usize;
        let diff = q[a] - p[a];
        let (near, far) = if diff < 0.0 { ((lo, mid), (mid + 1, hi)) } else { ((mid + 1, hi), (lo, mid)) };
        self.search_range(near.0, near.1, q, skip, best);
        if diff * diff < best.worst() {
            self.search_range(far.0, far.1, q, skip, best);
        }
    }
}

/// The k smallest squared distances seen so far (k is tiny: insertion into a sorted array).
struct Knn {
    d2: [f32; 8],
    len: usize,
    k: usize,
}

impl Knn {
    fn new(k: usize) -> Knn {
        Knn { d2: [f32::INFINITY; 8], len: 0, k: k.clamp(1, 8) }
    }

    fn worst(&self) -> f32 {
        if self.len < self.k {
            f32::INFINITY
        } else {
            self.d2[self.len - 1]
        }
    }

    fn offer(&mut self, d: f32) {
        // Also rejects NaN distances.
        if d.is_nan() || d >= self.worst() {
            return;
        }
        let mut i = self.len.min(self.k - 1);
        self.len = (self.len + 1).min(self.k);
        while i > 0 && self.d2[i - 1] > d {
            self.d2[i] = self.d2[i - 1];
            i -= 1;
        }
        self.d2[i] = d;
    }
}

/// `count` random points inside the cameras' view frusta, at depths around the scene centre,
/// with random colours. Deterministic per seed.
pub fn random_in_frusta(cameras: &[Camera], count: usize, seed: u64) -> PointCloud {
    if cameras.is_empty() || count == 0 {
        return PointCloud::default();
    }
    let centre = scene_centre(cameras);
    // Per camera, the depth of the centre (its distance if the centre is behind the camera).
    let depths: Vec<f32> = cameras
        .iter()
        .map(|c| {
            let z = c.world_to_camera(centre).z;
            let d = if z > 1e-6 { z } else { c.center().distance(centre) };
            d.max(1e-3)
        })
        .collect();
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut cloud = PointCloud { positions: Vec::with_capacity(count), colors: Vec::with_capacity(count) };
    for _ in 0..count {
        let i = rng.random_range(0..cameras.len());
        let cam = &cameras[i];
        let u = rng.random::<f32>() * cam.width as f32;
        let v = rng.random::<f32>() * cam.height as f32;
        let z = depths[i] * (0.3 + 1.4 * rng.random::<f32>());
        let p_cam = Vec3::new((u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z);
        cloud.positions.push(cam.rotation.transpose() * (p_cam - cam.translation));
        cloud.colors.push(Vec3::new(rng.random(), rng.random(), rng.random()));
    }
    cloud
}

/// The point closest (least squares) to all optical axes. When the axes are nearly parallel
/// (forward-facing captures, a single camera) it is ill-defined; then fall back to a point ahead
/// of the cameras by about their spread.
pub fn scene_centre(cameras: &[Camera]) -> Vec3 {
    let mut a = DMat3::ZERO;
    let mut b = DVec3::ZERO;
    let mut mean_c = DVec3::ZERO;
    let mut mean_d = DVec3::ZERO;
    for cam in cameras {
        let c = cam.center().as_dvec3();
        // Optical axis in world space: the third row of world-to-camera rotation.
        let d = (cam.rotation.transpose() * Vec3::Z).as_dvec3().normalize_or_zero();
        let m = DMat3::IDENTITY - DMat3::from_cols(d * d.x, d * d.y, d * d.z);
        a += m;
        b += m * c;
        mean_c += c;
        mean_d += d;
    }
    let n = cameras.len().max(1) as f64;
    mean_c /= n;
    let spread = cameras.iter().map(|c| c.center().as_dvec3().distance(mean_c)).sum::<f64>() / n;

    // Conditioning: det relative to the cube of the mean eigenvalue (1 for isotropic, 0 singular).
    let scale = a.x_axis.x + a.y_axis.y + a.z_axis.z;
    let well_posed = scale > 0.0 && a.determinant() / (scale / 3.0).powi(3) > 1e-3;
    if well_posed {
        let p = a.inverse() * b;
        let in_front = cameras.iter().filter(|c| c.world_to_camera(p.as_vec3()).z > 0.0).count();
        if p.is_finite() && in_front * 2 >= cameras.len() {
            return p.as_vec3();
        }
    }
    let dir = mean_d.normalize_or(DVec3::Z);
    (mean_c + dir * spread.max(1.0)).as_vec3()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Mat3;

    fn brute_mean_knn(p: &[Vec3], k: usize) -> Vec<f32> {
        (0..p.len())
            .map(|i| {
                let mut d: Vec<f32> = (0..p.len()).filter(|&j| j != i).map(|j| p[i].distance_squared(p[j])).collect();
                d.sort_by(f32::total_cmp);
                let m = d.len().min(k);
                d[..m].iter().sum::<f32>() / m as f32
            })
            .collect()
    }

    #[test]
    fn knn_matches_brute_force() {
        let mut rng = SmallRng::seed_from_u64(3);
        let mut pts: Vec<Vec3> = (0..800).map(|_| Vec3::new(rng.random(), rng.random::<f32>() * 5.0, rng.random::<f32>() * 0.01)).collect();
        pts.push(pts[5]); // a duplicate
        let fast = mean_knn_dist2(&pts, 3);
        let slow = brute_mean_knn(&pts, 3);
        for (a, b) in fast.iter().zip(&slow) {
            assert!((a - b).abs() <= 1e-6 * b.max(1e-6), "{a} vs {b}");
        }
    }

    #[test]
    fn from_points_matches_reference_init() {
        let pc = PointCloud {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z, Vec3::splat(10.0)],
            colors: vec![Vec3::splat(0.5), Vec3::ONE, Vec3::ZERO, Vec3::new(0.2, 0.4, 0.6), Vec3::ONE],
        };
        let g = from_points(&pc, 3);
        g.validate().unwrap();
        assert_eq!(g.len(), 5);
        // The origin's three neighbours are all at distance 1.
        assert!(g.log_scales[0][0].abs() < 1e-6);
        assert_eq!(g.rotations[2], [1.0, 0.0, 0.0, 0.0]);
        assert!((crate::model::gaussians::sigmoid(g.opacity_logits[0]) - 0.1).abs() < 1e-6);
        let kt = sh_coeffs(3);
        assert!((g.sh[3 * kt * 3 + 1] * SH_C0 + 0.5 - 0.4).abs() < 1e-6);
        assert!(g.sh[3 * kt * 3 + 3..4 * kt * 3].iter().all(|&v| v == 0.0));
        assert!(from_points(&PointCloud::default(), 0).is_empty());
    }

    #[test]
    fn from_points_is_fast_on_500k_points() {
        let mut rng = SmallRng::seed_from_u64(1);
        let pc = PointCloud {
            positions: (0..500_000).map(|_| Vec3::new(rng.random(), rng.random(), rng.random()) * 10.0).collect(),
            colors: vec![Vec3::splat(0.3); 500_000],
        };
        let t = std::time::Instant::now();
        let g = from_points(&pc, 0);
        assert_eq!(g.len(), 500_000);
        assert!(g.log_scales.iter().all(|s| s[0].is_finite()));
        // Generous: debug builds on a loaded 2-core machine.
        assert!(t.elapsed().as_secs_f32() < 20.0, "took {:?}", t.elapsed());
    }

    fn ring_cameras(n: usize) -> Vec<Camera> {
        (0..n)
            .map(|i| {
                let a = i as f32 / n as f32 * std::f32::consts::TAU;
                let centre = Vec3::new(4.0 * a.cos(), 0.5, 4.0 * a.sin()) + Vec3::new(1.0, 2.0, 3.0);
                let target = Vec3::new(1.0, 2.0, 3.0);
                let z = (target - centre).normalize();
                let x = z.cross(Vec3::Y).normalize();
                let y = z.cross(x);
                let rotation = Mat3::from_cols(x, y, z).transpose();
                Camera { width: 64, height: 48, fx: 50.0, fy: 50.0, cx: 32.0, cy: 24.0, rotation, translation: -(rotation * centre) }
            })
            .collect()
    }

    #[test]
    fn random_points_lie_in_some_frustum() {
        let cams = ring_cameras(8);
        let c = scene_centre(&cams);
        assert!(c.distance(Vec3::new(1.0, 2.0, 3.0)) < 0.6, "centre {c}");
        let pc = random_in_frusta(&cams, 2000, 7);
        assert_eq!(pc.positions.len(), 2000);
        for p in &pc.positions {
            let seen = cams.iter().any(|cam| {
                cam.project(*p).is_some_and(|uv| uv.x >= -0.01 && uv.y >= -0.01 && uv.x <= cam.width as f32 + 0.01 && uv.y <= cam.height as f32 + 0.01)
            });
            assert!(seen, "{p} is in no frustum");
        }
        assert!(pc.colors.iter().all(|c| c.min_element() >= 0.0 && c.max_element() <= 1.0));
        assert_eq!(random_in_frusta(&cams, 50, 7).positions, pc.positions[..50].to_vec());
        assert!(random_in_frusta(&cams[..1], 10, 1).positions.len() == 10);
    }

    #[test]
    fn random_points_on_fox() {
        let root = std::path::Path::new("/work/shared/data/fox");
        if !root.join("transforms.json").exists() {
            eprintln!("skipping: {} is absent", root.display());
            return;
        }
        let scene = crate::scene::load_scene(root, &crate::scene::LoadOptions::default()).unwrap();
        let cams: Vec<Camera> = scene.all_views().map(|v| v.camera.clone()).collect();
        let pc = random_in_frusta(&cams, 2000, 1);
        let mut in_front = 0usize;
        for p in &pc.positions {
            in_front += cams.iter().filter(|c| c.world_to_camera(*p).z > 0.0).count();
        }
        let frac = in_front as f32 / (pc.positions.len() * cams.len()) as f32;
        assert!(frac > 0.6, "only {frac} of point/camera pairs are in front");
    }
}
