//! Scene layout: the room, the objects (primitives and 2–3 part composites), their placement
//! (free, touching a neighbour or stacked on it), the light and the cameras.
//!
//! World axes: z up, the floor is z = 0, the room is centred on the origin.

use glam::{Mat3, Vec2, Vec3};
use rand::rngs::SmallRng;
use rand::Rng;
use serde::Serialize;

use super::geometry::{Aabb, Primitive, Shape};
use super::presets::Preset;
use super::texture::{hsv_to_srgb, linear_to_srgb, srgb_vec_to_linear, Material, Pattern};
use crate::scene::Camera;

/// Room surfaces; the index is the value in the renderer's `room` channel.
pub const ROOM_SURFACES: [&str; 6] = ["floor", "ceiling", "wall -x", "wall +x", "wall -y", "wall +y"];

#[derive(Clone, Debug, Serialize)]
pub struct Room {
    /// Half extents of the floor along x and y.
    pub half: Vec2,
    pub height: f32,
}

#[derive(Clone, Debug, Serialize)]
pub struct Light {
    pub position: Vec3,
    /// Radius of the spherical light (soft shadows).
    pub radius: f32,
    pub intensity: f32,
    /// Direction towards an unshadowed fill light.
    pub fill_dir: Vec3,
    pub fill_intensity: f32,
    pub ambient: f32,
}

#[derive(Clone, Debug, Serialize)]
pub struct PartInfo {
    /// Global part id (the value in `gt_part/`).
    pub id: u16,
    pub shape: &'static str,
    /// sRGB base colour.
    pub colour: [f32; 3],
    pub pattern: Pattern,
}

#[derive(Clone, Debug, Serialize)]
pub struct ObjectInfo {
    /// Instance id (the value in `gt_instance/`).
    pub id: u16,
    pub name: String,
    pub kind: &'static str,
    pub size_class: &'static str,
    /// Group id (the value in `gt_group/`; the unit of `object_mask_coarse/`).
    pub group: u16,
    /// sRGB colour of the first part.
    pub colour: [f32; 3],
    pub bbox_min: [f32; 3],
    pub bbox_max: [f32; 3],
    pub parts: Vec<PartInfo>,
    /// Id of the object this one stands on.
    pub on_top_of: Option<u16>,
    /// Id of the object this one was placed against.
    pub touching: Option<u16>,
}

pub struct Layout {
    pub room: Room,
    /// One material per room surface, in `ROOM_SURFACES` order.
    pub room_materials: Vec<Material>,
    pub materials: Vec<Material>,
    pub prims: Vec<Primitive>,
    pub objects: Vec<ObjectInfo>,
    pub light: Light,
    pub cameras: Vec<Camera>,
    /// "ring-high", "ring-low" or "inside", per camera.
    pub camera_kinds: Vec<&'static str>,
}

/// A part in its object's frame (base of the object at z = 0).
struct PartSpec {
    shape: Shape,
    rotation: Mat3,
    position: Vec3,
}

struct ObjectShape {
    kind: &'static str,
    parts: Vec<PartSpec>,
    /// Height and inscribed radius of a flat top that can carry a smaller object.
    top: Option<(f32, f32)>,
}

const PRIMITIVE_KINDS: [&str; 8] = ["ball", "egg", "crate", "block", "can", "disc", "cone", "log"];
const COMPOSITE_KINDS: [&str; 8] = ["snowman", "lamp", "mushroom", "table", "tree", "mug", "bottle", "crates"];

fn part(shape: Shape, position: Vec3) -> PartSpec {
    PartSpec { shape, rotation: Mat3::IDENTITY, position }
}

fn sphere(r: f32) -> Shape {
    Shape::Ellipsoid { radii: Vec3::splat(r) }
}

fn cyl(radius: f32, height: f32) -> Shape {
    Shape::Cylinder { radius, half_height: 0.5 * height }
}

fn cuboid(x: f32, y: f32, z: f32) -> Shape {
    Shape::Cuboid { half: Vec3::new(0.5 * x, 0.5 * y, 0.5 * z) }
}

/// An object of the given kind whose footprint radius is about `s` metres.
fn make_object(kind: &'static str, s: f32, rng: &mut SmallRng) -> ObjectShape {
    let mut u = |a: f32, b: f32| rng.random_range(a..b);
    let (parts, top) = match kind {
        "ball" => (vec![part(sphere(s), Vec3::new(0.0, 0.0, s))], None),
        "egg" => {
            let r = Vec3::new(s, s * u(0.6, 1.0), s * u(0.6, 1.6));
            (vec![part(Shape::Ellipsoid { radii: r }, Vec3::Z * r.z)], None)
        }
        "crate" | "block" => {
            let tall = if kind == "block" { u(1.5, 3.0) } else { u(0.6, 1.2) };
            let (x, y) = (1.4 * s * u(0.7, 1.0), 1.4 * s * u(0.6, 1.0));
            let z = 1.4 * s * tall;
            (vec![part(cuboid(x, y, z), Vec3::Z * 0.5 * z)], Some((z, 0.5 * x.min(y))))
        }
        "can" | "disc" => {
            let h = if kind == "can" { s * u(1.0, 3.0) } else { s * u(0.2, 0.45) };
            (vec![part(cyl(s, h), Vec3::Z * 0.5 * h)], Some((h, s)))
        }
        "cone" => {
            let h = s * u(1.2, 3.0);
            (vec![part(Shape::Cone { radius: s, half_height: 0.5 * h }, Vec3::Z * 0.5 * h)], None)
        }
        "log" => {
            let r = s * u(0.3, 0.5);
            let mut p = part(cyl(r, 2.0 * s * 0.9), Vec3::Z * r);
            p.rotation = Mat3::from_rotation_x(std::f32::consts::FRAC_PI_2);
            (vec![p], None)
        }
        "snowman" => {
            let r1 = 0.9 * s;
            let r2 = r1 * u(0.6, 0.75);
            let mut parts = vec![part(sphere(r1), Vec3::Z * r1), part(sphere(r2), Vec3::Z * (1.8 * r1 + r2))];
            if u(0.0, 1.0) < 0.5 {
                let r3 = r2 * 0.65;
                parts.push(part(sphere(r3), Vec3::Z * (1.8 * r1 + 1.8 * r2 + r3)));
            }
            (parts, None)
        }
        "lamp" => {
            let pole = s * u(2.0, 4.0);
            let base = 0.12 * s;
            let mut parts = vec![part(cyl(0.8 * s, base), Vec3::Z * 0.5 * base), part(cyl(0.1 * s, pole), Vec3::Z * (base + 0.5 * pole))];
            let shade_h = 0.9 * s;
            parts.push(part(Shape::Cone { radius: s, half_height: 0.5 * shade_h }, Vec3::Z * (base + pole + 0.3 * shade_h)));
            (parts, None)
        }
        "mushroom" => {
            let stem = s * u(0.8, 1.6);
            let cap = Vec3::new(s, s, 0.55 * s);
            (vec![part(cyl(0.35 * s, stem), Vec3::Z * 0.5 * stem), part(Shape::Ellipsoid { radii: cap }, Vec3::Z * stem)], None)
        }
        "table" => {
            let (w, d) = (1.35 * s, 1.35 * s * u(0.5, 0.8));
            let h = s * u(0.8, 1.3);
            let t = 0.08 * s;
            let leg = |x: f32| part(cuboid(0.1 * s, 0.85 * d, h), Vec3::new(x, 0.0, 0.5 * h));
            let parts = vec![part(cuboid(w, d, t), Vec3::Z * (h + 0.5 * t)), leg(-0.4 * w), leg(0.4 * w)];
            (parts, Some((h + t, 0.5 * d)))
        }
        "tree" => {
            let trunk = s * u(0.5, 1.0);
            let crown = s * u(1.5, 2.8);
            (
                vec![
                    part(cyl(0.18 * s, trunk), Vec3::Z * 0.5 * trunk),
                    part(Shape::Cone { radius: s, half_height: 0.5 * crown }, Vec3::Z * (trunk + 0.5 * crown)),
                ],
                None,
            )
        }
        "mug" => {
            let r = 0.75 * s;
            let h = s * u(1.2, 2.0);
            let handle = part(cuboid(0.4 * s, 0.15 * s, 0.6 * h), Vec3::new(r + 0.15 * s, 0.0, 0.5 * h));
            (vec![part(cyl(r, h), Vec3::Z * 0.5 * h), handle], Some((h, r)))
        }
        "bottle" => {
            let r = 0.6 * s;
            let body = s * u(1.5, 3.0);
            let neck = body * 0.45;
            let mut parts = vec![part(cyl(r, body), Vec3::Z * 0.5 * body), part(cyl(0.3 * r, neck), Vec3::Z * (body + 0.5 * neck))];
            if u(0.0, 1.0) < 0.6 {
                parts.push(part(cyl(0.38 * r, 0.15 * neck), Vec3::Z * (body + neck + 0.075 * neck)));
            }
            (parts, None)
        }
        "crates" => {
            let a = 1.35 * s;
            let b = a * u(0.5, 0.8);
            let (ha, hb) = (a * u(0.5, 0.9), b * u(0.6, 1.0));
            let mut upper = part(cuboid(b, b, hb), Vec3::new(0.1 * a, 0.0, ha + 0.5 * hb));
            upper.rotation = Mat3::from_rotation_z(u(-0.6, 0.6));
            (vec![part(cuboid(a, a, ha), Vec3::Z * 0.5 * ha), upper], Some((ha + hb, 0.35 * b)))
        }
        _ => unreachable!("unknown object kind {kind}"),
    };
    ObjectShape { kind, parts, top }
}

fn random_material(rng: &mut SmallRng, size: f32) -> Material {
    let h: f32 = rng.random_range(0.0..1.0);
    let s: f32 = rng.random_range(0.35..0.9);
    let v: f32 = rng.random_range(0.35..0.95);
    let pattern = Pattern::OBJECT_PATTERNS[rng.random_range(0..Pattern::OBJECT_PATTERNS.len())];
    // The second colour is a shifted hue with another brightness, so patterns stay visible.
    let h2 = h + rng.random_range(-0.15..0.15) + if rng.random_bool(0.3) { 0.5 } else { 0.0 };
    let v2 = if v > 0.6 { v * rng.random_range(0.4..0.7) } else { (v * rng.random_range(1.4..2.0)).min(1.0) };
    Material {
        base: srgb_vec_to_linear(hsv_to_srgb(h, s, v)),
        alt: srgb_vec_to_linear(hsv_to_srgb(h2, s * rng.random_range(0.6..1.0), v2)),
        pattern,
        frequency: rng.random_range(1.5..4.0) / (2.0 * size.max(0.02)),
        specular: if rng.random_bool(0.5) { rng.random_range(0.1..0.5) } else { 0.0 },
    }
}

fn room_materials(rng: &mut SmallRng) -> Vec<Material> {
    let wood_h = rng.random_range(0.05..0.11);
    let floor = Material {
        base: srgb_vec_to_linear(hsv_to_srgb(wood_h, 0.55, 0.55)),
        alt: srgb_vec_to_linear(hsv_to_srgb(wood_h + 0.02, 0.65, 0.3)),
        pattern: Pattern::Planks,
        frequency: 4.0,
        specular: 0.15,
    };
    let ceiling = Material {
        base: srgb_vec_to_linear(Vec3::splat(0.92)),
        alt: srgb_vec_to_linear(Vec3::splat(0.78)),
        pattern: Pattern::Noise,
        frequency: 2.0,
        specular: 0.0,
    };
    let mut out = vec![floor, ceiling];
    let wall_h = rng.random_range(0.0..1.0);
    for k in 0..4 {
        // Pastel walls, each a little different so that views can be told apart.
        let h = wall_h + 0.08 * k as f32;
        out.push(Material {
            base: srgb_vec_to_linear(hsv_to_srgb(h, 0.25, 0.85)),
            alt: srgb_vec_to_linear(hsv_to_srgb(h + 0.5, 0.35, 0.6)),
            pattern: Pattern::Wallpaper,
            frequency: rng.random_range(2.5..4.0),
            specular: 0.0,
        });
    }
    out
}

/// Footprint radius (xy) of an object around its own origin, from its parts' bounding boxes.
fn footprint(parts: &[PartSpec]) -> f32 {
    parts
        .iter()
        .map(|p| {
            let b = Primitive { shape: p.shape, rotation: p.rotation, position: p.position, material: 0, object: 0, part: 0 }.bounds();
            let corners = [Vec2::new(b.min.x, b.min.y), Vec2::new(b.min.x, b.max.y), Vec2::new(b.max.x, b.min.y), Vec2::new(b.max.x, b.max.y)];
            corners.iter().map(|c| c.length()).fold(0.0, f32::max)
        })
        .fold(0.0, f32::max)
}

fn find_root(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Where an object stands: floor position, height of its base, and how it relates to others.
#[derive(Clone, Copy)]
struct Placement {
    xy: Vec2,
    z: f32,
    on_top_of: Option<usize>,
    touching: Option<usize>,
}

pub fn build(preset: &Preset, objects: usize, views: usize, width: u32, height: u32, rng: &mut SmallRng) -> Layout {
    // 1. Object shapes and sizes.
    let mut shapes = Vec::with_capacity(objects);
    let mut size_classes = Vec::with_capacity(objects);
    for _ in 0..objects {
        let r: f32 = rng.random_range(0.0..1.0);
        let (class, lo, hi) = if r < preset.size_mix[0] {
            ("small", 0.05, 0.1)
        } else if r < preset.size_mix[0] + preset.size_mix[1] {
            ("medium", 0.12, 0.22)
        } else {
            ("large", 0.25, 0.45)
        };
        let s = rng.random_range(lo..hi) * preset.size_scale;
        let kind = if rng.random_bool(preset.composite_fraction as f64) {
            COMPOSITE_KINDS[rng.random_range(0..COMPOSITE_KINDS.len())]
        } else {
            PRIMITIVE_KINDS[rng.random_range(0..PRIMITIVE_KINDS.len())]
        };
        shapes.push(make_object(kind, s, rng));
        size_classes.push(class);
    }
    let radii: Vec<f32> = shapes.iter().map(|o| footprint(&o.parts)).collect();

    // 2. Placement, largest first so that small objects can stand on or lean against big ones.
    let area: f32 = radii.iter().map(|r| std::f32::consts::PI * r * r).sum();
    let mut region = (area / preset.fill).sqrt() * 0.5;
    let mut order: Vec<usize> = (0..objects).collect();
    order.sort_by(|&a, &b| radii[b].total_cmp(&radii[a]).then(a.cmp(&b)));
    let mut placed: Vec<Option<Placement>> = vec![None; objects];
    let mut carrying = vec![false; objects];
    let mut floor_objs: Vec<usize> = Vec::new();
    for &i in &order {
        let r = radii[i];
        let free = |xy: Vec2, placed: &[Option<Placement>], floor_objs: &[usize], region: f32| {
            xy.abs().max_element() + r <= region
                && floor_objs.iter().all(|&j| placed[j].is_some_and(|p| p.xy.distance(xy) >= r + radii[j] + 1e-3))
        };
        let mut chosen = None;
        if rng.random_bool(preset.touch_fraction as f64) && !floor_objs.is_empty() {
            // Stack on a flat top when there is room, else lean against a neighbour.
            let supports: Vec<usize> = floor_objs
                .iter()
                .copied()
                .filter(|&j| !carrying[j] && shapes[j].top.is_some_and(|(_, tr)| tr >= r))
                .collect();
            if !supports.is_empty() && rng.random_bool(0.4) {
                let j = supports[rng.random_range(0..supports.len())];
                let (tz, tr) = shapes[j].top.unwrap_or_default();
                let base = placed[j].map(|p| p.xy).unwrap_or_default();
                let off = Vec2::from_angle(rng.random_range(0.0..std::f32::consts::TAU)) * rng.random_range(0.0..=(tr - r).max(0.0));
                carrying[j] = true;
                chosen = Some(Placement { xy: base + off, z: tz, on_top_of: Some(j), touching: None });
            } else {
                for _ in 0..12 {
                    let j = floor_objs[rng.random_range(0..floor_objs.len())];
                    let base = placed[j].map(|p| p.xy).unwrap_or_default();
                    let xy = base + Vec2::from_angle(rng.random_range(0.0..std::f32::consts::TAU)) * (r + radii[j] + 2e-3);
                    if free(xy, &placed, &floor_objs, region) {
                        chosen = Some(Placement { xy, z: 0.0, on_top_of: None, touching: Some(j) });
                        break;
                    }
                }
            }
        }
        while chosen.is_none() {
            for _ in 0..300 {
                let xy = Vec2::new(rng.random_range(-region..region), rng.random_range(-region..region));
                if free(xy, &placed, &floor_objs, region) {
                    chosen = Some(Placement { xy, z: 0.0, on_top_of: None, touching: None });
                    break;
                }
            }
            if chosen.is_none() {
                region *= 1.05;
            }
        }
        let p = chosen.unwrap_or(Placement { xy: Vec2::ZERO, z: 0.0, on_top_of: None, touching: None });
        if p.on_top_of.is_none() {
            floor_objs.push(i);
        }
        placed[i] = Some(p);
    }

    // 3. Groups: objects that touch or stand on each other, plus close neighbours.
    let mut parent: Vec<usize> = (0..objects).collect();
    for (i, p) in placed.iter().enumerate() {
        let Some(p) = p else { continue };
        for j in [p.on_top_of, p.touching].into_iter().flatten() {
            let (a, b) = (find_root(&mut parent, i), find_root(&mut parent, j));
            parent[a.max(b)] = a.min(b);
        }
    }
    let mut group_of_root = std::collections::HashMap::new();
    let mut groups = vec![0u16; objects];
    for (i, g) in groups.iter_mut().enumerate() {
        let root = find_root(&mut parent, i);
        let next = group_of_root.len() as u16 + 1;
        *g = *group_of_root.entry(root).or_insert(next);
    }

    // 4. Primitives, materials and the object list.
    let mut materials = Vec::new();
    let mut prims = Vec::new();
    let mut infos = Vec::with_capacity(objects);
    let mut next_part = 1u16;
    let mut max_top = 0.0f32;
    for (i, shape) in shapes.iter().enumerate() {
        let p = placed[i].unwrap_or(Placement { xy: Vec2::ZERO, z: 0.0, on_top_of: None, touching: None });
        let yaw = Mat3::from_rotation_z(rng.random_range(0.0..std::f32::consts::TAU));
        let origin = Vec3::new(p.xy.x, p.xy.y, p.z);
        let mut bbox = Aabb::EMPTY;
        let mut parts = Vec::new();
        for spec in &shape.parts {
            let material = materials.len();
            let m = random_material(rng, radii[i]);
            let colour = m.base.to_array().map(linear_to_srgb);
            parts.push(PartInfo { id: next_part, shape: spec.shape.name(), colour, pattern: m.pattern });
            materials.push(m);
            let prim = Primitive {
                shape: spec.shape,
                rotation: yaw * spec.rotation,
                position: origin + yaw * spec.position,
                material,
                object: i as u16 + 1,
                part: next_part,
            };
            bbox = bbox.union(prim.bounds());
            prims.push(prim);
            next_part += 1;
        }
        max_top = max_top.max(bbox.max.z);
        infos.push(ObjectInfo {
            id: i as u16 + 1,
            name: format!("{}_{:03}", shape.kind, i + 1),
            kind: shape.kind,
            size_class: size_classes[i],
            group: groups[i],
            colour: parts[0].colour,
            bbox_min: bbox.min.to_array(),
            bbox_max: bbox.max.to_array(),
            parts,
            on_top_of: p.on_top_of.map(|j| j as u16 + 1),
            touching: p.touching.map(|j| j as u16 + 1),
        });
    }

    // 5. Room, light and cameras.
    let ring = region * 1.05 + 0.9;
    let room = Room { half: Vec2::splat(ring + 0.6), height: (max_top + 1.3).max(2.7) };
    let light = Light {
        position: Vec3::new(0.3 * region, -0.2 * region, room.height - 0.3),
        radius: 0.25,
        intensity: 1.4,
        fill_dir: Vec3::new(-0.6, 0.5, 0.6).normalize(),
        fill_intensity: 0.3,
        ambient: 0.22,
    };
    let (cameras, camera_kinds) = place_cameras(preset, views, width, height, region, ring, &room, &prims, &infos, rng);
    Layout { room, room_materials: room_materials(rng), materials, prims, objects: infos, light, cameras, camera_kinds }
}

/// A pinhole camera at `eye` looking at `target`, world z up, in COLMAP axes.
pub fn look_at(eye: Vec3, target: Vec3, width: u32, height: u32, fov_deg: f32) -> Camera {
    let f = (target - eye).normalize();
    let right = f.cross(Vec3::Z).normalize();
    let down = f.cross(right);
    let rotation = Mat3::from_cols(right, down, f).transpose();
    let focal = 0.5 * width as f32 / (0.5 * fov_deg.to_radians()).tan();
    Camera {
        width,
        height,
        fx: focal,
        fy: focal,
        cx: 0.5 * width as f32,
        cy: 0.5 * height as f32,
        rotation,
        translation: -(rotation * eye),
    }
}

#[allow(clippy::too_many_arguments)]
fn place_cameras(
    preset: &Preset,
    views: usize,
    width: u32,
    height: u32,
    region: f32,
    ring: f32,
    room: &Room,
    prims: &[Primitive],
    objects: &[ObjectInfo],
    rng: &mut SmallRng,
) -> (Vec<Camera>, Vec<&'static str>) {
    let inside = ((views as f32 * preset.inside_fraction).round() as usize).min(views.saturating_sub(2));
    let n_ring = views - inside;
    let high_z = (0.55 * ring).clamp(1.6, room.height - 0.35);
    let low_z = (0.45 * high_z).max(0.6);
    let mut cams = Vec::with_capacity(views);
    let mut kinds = Vec::with_capacity(views);
    let step = std::f32::consts::TAU / n_ring.max(1) as f32;
    for k in 0..n_ring {
        // Alternate heights around the ring so that both rings cover every side.
        let high = k % 2 == 0;
        let a = k as f32 * step + rng.random_range(-0.3..0.3) * step;
        let rad = ring * rng.random_range(0.92..1.05);
        let z = if high { high_z } else { low_z } * rng.random_range(0.9..1.1);
        let eye = Vec3::new(rad * a.cos(), rad * a.sin(), z);
        let t = Vec2::new(rng.random_range(-0.4..0.4), rng.random_range(-0.4..0.4)) * region;
        let target = Vec3::new(t.x, t.y, rng.random_range(0.05..0.4));
        cams.push(look_at(eye, target, width, height, preset.fov_deg));
        kinds.push(if high { "ring-high" } else { "ring-low" });
    }
    let boxes: Vec<Aabb> = prims.iter().map(|p| p.bounds()).collect();
    for _ in 0..inside {
        let mut eye = Vec3::new(0.0, 0.0, high_z);
        for _ in 0..200 {
            let e = Vec3::new(
                rng.random_range(-region..region) * 0.8,
                rng.random_range(-region..region) * 0.8,
                rng.random_range(1.1..1.7f32).min(room.height - 0.4),
            );
            let clear = boxes.iter().all(|b| !Aabb { min: b.min - Vec3::splat(0.15), max: b.max + Vec3::splat(0.15) }.contains(e));
            if clear {
                eye = e;
                break;
            }
        }
        // Look at an object not straight below, so that the view has depth.
        let mut target = Vec3::new(0.0, 0.0, 0.2);
        for _ in 0..if objects.is_empty() { 0 } else { 50 } {
            let o = &objects[rng.random_range(0..objects.len())];
            let c = 0.5 * (Vec3::from(o.bbox_min) + Vec3::from(o.bbox_max));
            if (c - eye).truncate().length() > 0.8 {
                target = c;
                break;
            }
        }
        if (target - eye).truncate().length() < 0.3 {
            target = eye + Vec3::new(1.0, 0.0, -0.8);
        }
        cams.push(look_at(eye, target, width, height, preset.fov_deg));
        kinds.push("inside");
    }
    (cams, kinds)
}
