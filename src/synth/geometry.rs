//! Ray–primitive intersection and a bounding-volume hierarchy for the synthetic-scene ray tracer.
//!
//! Every primitive is a canonical shape in its own frame (centred at the origin, axis `z` up) placed
//! by a rigid transform; rays are moved into the local frame, where the tests are simple. Rotations
//! are orthonormal, so the ray parameter `t` is the same in both frames.

use glam::{Mat3, Vec3};

/// Rays closer than this to their origin are ignored (avoids self-hits of shadow rays).
pub const T_MIN: f32 = 1e-4;

#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub origin: Vec3,
    /// Unit direction.
    pub dir: Vec3,
}

/// A canonical shape in its local frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Axis-aligned ellipsoid with these semi-axes (a sphere when all are equal).
    Ellipsoid { radii: Vec3 },
    /// Box with these half extents.
    Cuboid { half: Vec3 },
    /// Capped cylinder around `z`, from `-half_height` to `+half_height`.
    Cylinder { radius: f32, half_height: f32 },
    /// Capped cone around `z`: base of `radius` at `-half_height`, apex at `+half_height`.
    Cone { radius: f32, half_height: f32 },
}

impl Shape {
    pub fn name(&self) -> &'static str {
        match self {
            Shape::Ellipsoid { radii } if radii.x == radii.y && radii.y == radii.z => "sphere",
            Shape::Ellipsoid { .. } => "ellipsoid",
            Shape::Cuboid { .. } => "box",
            Shape::Cylinder { .. } => "cylinder",
            Shape::Cone { .. } => "cone",
        }
    }

    /// Half extents of the local axis-aligned bounding box.
    pub fn local_half_extent(&self) -> Vec3 {
        match *self {
            Shape::Ellipsoid { radii } => radii,
            Shape::Cuboid { half } => half,
            Shape::Cylinder { radius, half_height } | Shape::Cone { radius, half_height } => {
                Vec3::new(radius, radius, half_height)
            }
        }
    }

    /// Surface area, used to spread initial points evenly.
    pub fn area(&self) -> f32 {
        use std::f32::consts::PI;
        match *self {
            Shape::Ellipsoid { radii } => {
                // Knud Thomsen's approximation.
                let p = 1.6075f32;
                let (a, b, c) = (radii.x.powf(p), radii.y.powf(p), radii.z.powf(p));
                4.0 * PI * ((a * b + a * c + b * c) / 3.0).powf(1.0 / p)
            }
            Shape::Cuboid { half } => 8.0 * (half.x * half.y + half.x * half.z + half.y * half.z),
            Shape::Cylinder { radius, half_height } => 2.0 * PI * radius * (radius + 2.0 * half_height),
            Shape::Cone { radius, half_height } => {
                let slant = (radius * radius + 4.0 * half_height * half_height).sqrt();
                PI * radius * (radius + slant)
            }
        }
    }

    /// Nearest intersection with `t > T_MIN`: the distance and the local (unnormalised) normal.
    fn intersect_local(&self, o: Vec3, d: Vec3) -> Option<(f32, Vec3)> {
        match *self {
            Shape::Ellipsoid { radii } => {
                // Scale into the unit sphere; t is preserved because d is not renormalised.
                let inv = radii.recip();
                let (os, ds) = (o * inv, d * inv);
                let a = ds.dot(ds);
                let b = os.dot(ds);
                let c = os.dot(os) - 1.0;
                let t = smallest_root(a, b, c)?;
                let p = o + d * t;
                Some((t, p * inv * inv))
            }
            Shape::Cuboid { half } => {
                let inv = d.recip();
                let t0 = (-half - o) * inv;
                let t1 = (half - o) * inv;
                let tmin = t0.min(t1);
                let tmax = t0.max(t1);
                let t_near = tmin.max_element();
                let t_far = tmax.min_element();
                if t_near > t_far {
                    return None;
                }
                let t = if t_near > T_MIN { t_near } else if t_far > T_MIN { t_far } else { return None };
                let p = (o + d * t) / half;
                let a = p.abs();
                let n = if a.x >= a.y && a.x >= a.z {
                    Vec3::new(p.x.signum(), 0.0, 0.0)
                } else if a.y >= a.z {
                    Vec3::new(0.0, p.y.signum(), 0.0)
                } else {
                    Vec3::new(0.0, 0.0, p.z.signum())
                };
                Some((t, n))
            }
            Shape::Cylinder { radius, half_height } => {
                let mut best: Option<(f32, Vec3)> = None;
                let a = d.x * d.x + d.y * d.y;
                if a > 1e-12 {
                    let b = o.x * d.x + o.y * d.y;
                    let c = o.x * o.x + o.y * o.y - radius * radius;
                    for t in roots(a, b, c) {
                        let z = o.z + d.z * t;
                        if t > T_MIN && z.abs() <= half_height {
                            consider(&mut best, t, Vec3::new(o.x + d.x * t, o.y + d.y * t, 0.0));
                            break;
                        }
                    }
                }
                cap(&mut best, o, d, half_height, radius, Vec3::Z);
                cap(&mut best, o, d, -half_height, radius, -Vec3::Z);
                best
            }
            Shape::Cone { radius, half_height } => {
                // Side: x² + y² = k²·(h − z)², k = r / 2h, for −h ≤ z ≤ h.
                let mut best: Option<(f32, Vec3)> = None;
                let k = radius / (2.0 * half_height);
                let k2 = k * k;
                let hz = half_height - o.z;
                let a = d.x * d.x + d.y * d.y - k2 * d.z * d.z;
                let b = o.x * d.x + o.y * d.y + k2 * hz * d.z;
                let c = o.x * o.x + o.y * o.y - k2 * hz * hz;
                for t in roots(a, b, c) {
                    let p = o + d * t;
                    if t > T_MIN && p.z.abs() <= half_height {
                        consider(&mut best, t, Vec3::new(p.x, p.y, k2 * (half_height - p.z)));
                        break;
                    }
                }
                cap(&mut best, o, d, -half_height, radius, -Vec3::Z);
                best
            }
        }
    }
}

/// Roots of `a t² + 2 b t + c` in increasing order (empty when there are none).
fn roots(a: f32, b: f32, c: f32) -> impl Iterator<Item = f32> {
    let mut out = [f32::NAN; 2];
    if a.abs() < 1e-12 {
        if b.abs() > 1e-12 {
            out[0] = -c / (2.0 * b);
        }
    } else {
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let s = disc.sqrt();
            let (r0, r1) = ((-b - s) / a, (-b + s) / a);
            out = [r0.min(r1), r0.max(r1)];
        }
    }
    out.into_iter().filter(|t| !t.is_nan())
}

fn smallest_root(a: f32, b: f32, c: f32) -> Option<f32> {
    roots(a, b, c).find(|&t| t > T_MIN)
}

fn consider(best: &mut Option<(f32, Vec3)>, t: f32, n: Vec3) {
    if best.is_none_or(|(bt, _)| t < bt) {
        *best = Some((t, n));
    }
}

/// A disc cap at height `z` (used by cylinders and cones).
fn cap(best: &mut Option<(f32, Vec3)>, o: Vec3, d: Vec3, z: f32, radius: f32, normal: Vec3) {
    if d.z.abs() < 1e-12 {
        return;
    }
    let t = (z - o.z) / d.z;
    if t > T_MIN {
        let (x, y) = (o.x + d.x * t, o.y + d.y * t);
        if x * x + y * y <= radius * radius {
            consider(best, t, normal);
        }
    }
}

/// A shape placed in the world, with the labels the ground truth needs.
#[derive(Clone, Debug)]
pub struct Primitive {
    pub shape: Shape,
    /// Local-to-world rotation.
    pub rotation: Mat3,
    pub position: Vec3,
    /// Index into the scene's material list.
    pub material: usize,
    /// Object instance id (≥ 1).
    pub object: u16,
    /// Global part id (≥ 1).
    pub part: u16,
}

/// A hit on a primitive.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f32,
    /// World-space unit normal.
    pub normal: Vec3,
    /// Hit point in the primitive's local frame (for solid textures that stay put on the object).
    pub local: Vec3,
    pub prim: usize,
}

impl Primitive {
    pub fn intersect(&self, ray: &Ray, index: usize) -> Option<Hit> {
        let inv = self.rotation.transpose();
        let o = inv * (ray.origin - self.position);
        let d = inv * ray.dir;
        let (t, n) = self.shape.intersect_local(o, d)?;
        // The cone's apex has no normal; any direction will do for one point.
        Some(Hit { t, normal: (self.rotation * n).normalize_or(self.rotation.z_axis), local: o + d * t, prim: index })
    }

    pub fn bounds(&self) -> Aabb {
        let abs = Mat3::from_cols(self.rotation.x_axis.abs(), self.rotation.y_axis.abs(), self.rotation.z_axis.abs());
        let half = abs * self.shape.local_half_extent();
        Aabb { min: self.position - half, max: self.position + half }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb { min: Vec3::splat(f32::INFINITY), max: Vec3::splat(f32::NEG_INFINITY) };

    pub fn union(self, o: Aabb) -> Aabb {
        Aabb { min: self.min.min(o.min), max: self.max.max(o.max) }
    }

    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }

    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    /// Entry distance of the ray into the box if it is hit before `t_max`.
    fn hit(&self, origin: Vec3, inv_dir: Vec3, t_max: f32) -> Option<f32> {
        let t0 = (self.min - origin) * inv_dir;
        let t1 = (self.max - origin) * inv_dir;
        let t_near = t0.min(t1).max_element().max(0.0);
        let t_far = t0.max(t1).min_element().min(t_max);
        (t_near <= t_far).then_some(t_near)
    }
}

#[derive(Clone, Debug)]
struct Node {
    bounds: Aabb,
    /// Leaf: first primitive in `order`; inner: index of the right child (left is next).
    start: u32,
    /// Leaf: number of primitives; 0 for an inner node.
    count: u32,
}

/// A binary BVH over primitives (median split on the longest centroid axis).
pub struct Bvh {
    pub prims: Vec<Primitive>,
    nodes: Vec<Node>,
    order: Vec<u32>,
}

const LEAF_SIZE: usize = 4;

impl Bvh {
    pub fn new(prims: Vec<Primitive>) -> Bvh {
        let bounds: Vec<Aabb> = prims.iter().map(Primitive::bounds).collect();
        let mut order: Vec<u32> = (0..prims.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * prims.len().max(1));
        if !prims.is_empty() {
            build(&mut nodes, &mut order, &bounds, 0, prims.len());
        }
        Bvh { prims, nodes, order }
    }

    /// Nearest primitive hit closer than `t_max`.
    pub fn intersect(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut limit = t_max;
        self.traverse(ray, |i| {
            if let Some(h) = self.prims[i].intersect(ray, i) {
                if h.t < limit {
                    limit = h.t;
                    best = Some(h);
                }
            }
            (false, limit)
        }, t_max);
        best
    }

    /// Whether anything blocks the ray before `t_max` (shadow rays).
    pub fn occluded(&self, ray: &Ray, t_max: f32) -> bool {
        let mut hit = false;
        self.traverse(ray, |i| {
            hit = self.prims[i].intersect(ray, i).is_some_and(|h| h.t < t_max);
            (hit, t_max)
        }, t_max);
        hit
    }

    /// Visits candidate primitives; `visit` returns (stop, current distance limit).
    fn traverse(&self, ray: &Ray, mut visit: impl FnMut(usize) -> (bool, f32), t_max: f32) {
        if self.nodes.is_empty() {
            return;
        }
        let inv_dir = ray.dir.recip();
        let mut limit = t_max;
        let mut stack = [0u32; 64];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if node.bounds.hit(ray.origin, inv_dir, limit).is_none() {
                continue;
            }
            if node.count > 0 {
                for k in node.start..node.start + node.count {
                    let (stop, l) = visit(self.order[k as usize] as usize);
                    if stop {
                        return;
                    }
                    limit = l;
                }
            } else {
                // Depth is at most ~log2(n / LEAF_SIZE) + a few, far below 64 for our scene sizes.
                let left = stack[sp] + 1;
                stack[sp] = node.start;
                stack[sp + 1] = left;
                sp += 2;
            }
        }
    }
}

fn build(nodes: &mut Vec<Node>, order: &mut [u32], bounds: &[Aabb], start: usize, end: usize) -> usize {
    let idx = nodes.len();
    let mut bb = Aabb::EMPTY;
    let mut cb = Aabb::EMPTY;
    for &i in &order[start..end] {
        bb = bb.union(bounds[i as usize]);
        let c = bounds[i as usize].center();
        cb = cb.union(Aabb { min: c, max: c });
    }
    nodes.push(Node { bounds: bb, start: start as u32, count: (end - start) as u32 });
    if end - start <= LEAF_SIZE {
        return idx;
    }
    let ext = cb.max - cb.min;
    let axis = if ext.x >= ext.y && ext.x >= ext.z { 0 } else if ext.y >= ext.z { 1 } else { 2 };
    let mid = (start + end) / 2;
    order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
        let (ca, cb) = (bounds[a as usize].center()[axis], bounds[b as usize].center()[axis]);
        ca.total_cmp(&cb).then(a.cmp(&b))
    });
    build(nodes, order, bounds, start, mid);
    let right = build(nodes, order, bounds, mid, end);
    nodes[idx].start = right as u32;
    nodes[idx].count = 0;
    idx
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prim(shape: Shape, position: Vec3) -> Primitive {
        Primitive { shape, rotation: Mat3::IDENTITY, position, material: 0, object: 1, part: 1 }
    }

    #[test]
    fn shapes_are_hit_where_expected() {
        let ray = Ray { origin: Vec3::new(0.0, 0.0, 5.0), dir: -Vec3::Z };
        let cases = [
            (Shape::Ellipsoid { radii: Vec3::splat(1.0) }, 4.0),
            (Shape::Ellipsoid { radii: Vec3::new(2.0, 2.0, 0.5) }, 4.5),
            (Shape::Cuboid { half: Vec3::new(1.0, 1.0, 2.0) }, 3.0),
            (Shape::Cylinder { radius: 1.0, half_height: 1.5 }, 3.5),
            (Shape::Cone { radius: 1.0, half_height: 1.0 }, 4.0),
        ];
        for (shape, t) in cases {
            let h = prim(shape, Vec3::ZERO).intersect(&ray, 0).expect("hit");
            assert!((h.t - t).abs() < 1e-4, "{shape:?}: t = {}", h.t);
            assert!((h.normal - Vec3::Z).length() < 1e-3, "{shape:?}: n = {}", h.normal);
        }
        // From the side: the cone's slanted surface at z = 0 has radius 0.5.
        let side = Ray { origin: Vec3::new(5.0, 0.0, 0.0), dir: -Vec3::X };
        let h = prim(Shape::Cone { radius: 1.0, half_height: 1.0 }, Vec3::ZERO).intersect(&side, 0).unwrap();
        assert!((h.t - 4.5).abs() < 1e-4);
        let h = prim(Shape::Cylinder { radius: 1.0, half_height: 1.0 }, Vec3::ZERO).intersect(&side, 0).unwrap();
        assert!((h.t - 4.0).abs() < 1e-4 && (h.normal - Vec3::X).length() < 1e-4);
        // A miss above the cylinder.
        let above = Ray { origin: Vec3::new(5.0, 0.0, 1.5), dir: -Vec3::X };
        assert!(prim(Shape::Cylinder { radius: 1.0, half_height: 1.0 }, Vec3::ZERO).intersect(&above, 0).is_none());
    }

    #[test]
    fn bvh_matches_brute_force() {
        let mut prims = Vec::new();
        for i in 0..40 {
            let x = (i % 7) as f32 * 0.9 - 3.0;
            let y = (i / 7) as f32 * 0.8 - 2.0;
            let shape = match i % 4 {
                0 => Shape::Ellipsoid { radii: Vec3::splat(0.3) },
                1 => Shape::Cuboid { half: Vec3::new(0.2, 0.3, 0.4) },
                2 => Shape::Cylinder { radius: 0.25, half_height: 0.5 },
                _ => Shape::Cone { radius: 0.3, half_height: 0.4 },
            };
            let mut p = prim(shape, Vec3::new(x, y, 0.5));
            p.rotation = Mat3::from_rotation_z(i as f32 * 0.3) * Mat3::from_rotation_x(i as f32 * 0.1);
            prims.push(p);
        }
        let bvh = Bvh::new(prims.clone());
        for k in 0..200 {
            let a = k as f32 * 0.0314;
            let ray = Ray {
                origin: Vec3::new(6.0 * a.cos(), 6.0 * a.sin(), 2.0),
                dir: Vec3::new(-a.cos() + 0.1 * (k as f32).sin(), -a.sin(), -0.3).normalize(),
            };
            let brute = prims
                .iter()
                .enumerate()
                .filter_map(|(i, p)| p.intersect(&ray, i))
                .min_by(|a, b| a.t.total_cmp(&b.t));
            let fast = bvh.intersect(&ray, f32::INFINITY);
            assert_eq!(brute.map(|h| h.prim), fast.map(|h| h.prim));
            assert_eq!(brute.is_some(), bvh.occluded(&ray, f32::INFINITY));
        }
    }
}
