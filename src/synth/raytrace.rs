//! The CPU ray tracer: one view's colours (4 rays a pixel, soft shadows from a spherical light) and
//! the exact labels of the surface seen through each pixel centre.

use glam::Vec3;
use rayon::prelude::*;

use super::geometry::{Bvh, Ray};
use super::layout::{Layout, Light, Room};
use super::texture::{hash3, linear_to_srgb, Material};
use crate::scene::Camera;

/// `room` value of pixels that see an object.
pub const NOT_ROOM: u8 = u8::MAX;

/// Everything the ray tracer needs, built once per scene.
pub struct Tracer {
    pub bvh: Bvh,
    pub materials: Vec<Material>,
    pub room: Room,
    pub room_materials: Vec<Material>,
    pub light: Light,
}

impl Tracer {
    pub fn new(layout: &Layout) -> Tracer {
        Tracer {
            bvh: Bvh::new(layout.prims.clone()),
            materials: layout.materials.clone(),
            room: layout.room.clone(),
            room_materials: layout.room_materials.clone(),
            light: layout.light.clone(),
        }
    }
}

/// One rendered view. Labels are those of the surface hit by the ray through the pixel centre.
pub struct ViewRender {
    pub width: u32,
    pub height: u32,
    /// sRGB, 3 bytes a pixel, row-major.
    pub rgb: Vec<u8>,
    /// Object instance id, 0 = room.
    pub object: Vec<u16>,
    /// Global part id, 0 = room.
    pub part: Vec<u16>,
    /// Room surface index (see `layout::ROOM_SURFACES`) or `NOT_ROOM`.
    pub room: Vec<u8>,
    /// World position of the centre hit.
    pub position: Vec<Vec3>,
}

struct SurfaceHit<'a> {
    t: f32,
    normal: Vec3,
    /// Point in the surface's texture frame.
    tex: Vec3,
    material: &'a Material,
    object: u16,
    part: u16,
    room: u8,
}

impl Tracer {
    fn trace(&self, ray: &Ray) -> SurfaceHit<'_> {
        let (t_room, surface) = self.room_exit(ray);
        if let Some(h) = self.bvh.intersect(ray, t_room) {
            let p = &self.bvh.prims[h.prim];
            let normal = if h.normal.dot(ray.dir) > 0.0 { -h.normal } else { h.normal };
            return SurfaceHit {
                t: h.t,
                normal,
                tex: h.local,
                material: &self.materials[p.material],
                object: p.object,
                part: p.part,
                room: NOT_ROOM,
            };
        }
        let p = ray.origin + ray.dir * t_room;
        let (normal, tex) = match surface {
            0 => (Vec3::Z, Vec3::new(p.x, p.y, 0.0)),
            1 => (-Vec3::Z, Vec3::new(p.x, p.y, 0.0)),
            2 => (Vec3::X, Vec3::new(p.y, p.z, 0.0)),
            3 => (-Vec3::X, Vec3::new(-p.y, p.z, 0.0)),
            4 => (Vec3::Y, Vec3::new(-p.x, p.z, 0.0)),
            _ => (-Vec3::Y, Vec3::new(p.x, p.z, 0.0)),
        };
        SurfaceHit { t: t_room, normal, tex, material: &self.room_materials[surface as usize], object: 0, part: 0, room: surface }
    }

    /// Distance to the room's inside and which surface it is (the camera is always inside).
    fn room_exit(&self, ray: &Ray) -> (f32, u8) {
        let (o, d) = (ray.origin, ray.dir);
        let mut best = (f32::INFINITY, 0u8);
        let mut test = |t: f32, s: u8| {
            if t > 0.0 && t < best.0 {
                best = (t, s);
            }
        };
        if d.z < 0.0 {
            test(-o.z / d.z, 0);
        } else if d.z > 0.0 {
            test((self.room.height - o.z) / d.z, 1);
        }
        if d.x < 0.0 {
            test((-self.room.half.x - o.x) / d.x, 2);
        } else if d.x > 0.0 {
            test((self.room.half.x - o.x) / d.x, 3);
        }
        if d.y < 0.0 {
            test((-self.room.half.y - o.y) / d.y, 4);
        } else if d.y > 0.0 {
            test((self.room.half.y - o.y) / d.y, 5);
        }
        best
    }

    /// Linear radiance leaving `hit` towards the viewer, with one light sample.
    fn shade(&self, ray: &Ray, hit: &SurfaceHit, light_offset: Vec3) -> Vec3 {
        let m = hit.material;
        let p = ray.origin + ray.dir * hit.t;
        let n = hit.normal;
        let albedo = m.albedo(hit.tex);
        let lt = &self.light;
        let mut c = albedo * lt.ambient * (0.75 + 0.25 * n.z);
        c += albedo * lt.fill_intensity * n.dot(lt.fill_dir).max(0.0);
        let to_light = lt.position + light_offset * lt.radius - p;
        let dist = to_light.length();
        let l = to_light / dist;
        let ndl = n.dot(l);
        if ndl > 0.0 {
            let shadow = Ray { origin: p + n * 1e-3, dir: l };
            if !self.bvh.occluded(&shadow, dist - 1e-3) {
                let falloff = 1.0 / (1.0 + 0.5 * (dist / self.room.height).powi(2));
                let e = lt.intensity * falloff;
                c += albedo * (e * ndl);
                if m.specular > 0.0 {
                    let h = (l - ray.dir).normalize();
                    c += Vec3::splat(m.specular * e * n.dot(h).max(0.0).powi(40));
                }
            }
        }
        c
    }
}

/// Rotated-grid subpixel offsets (from the pixel centre) and matching light-sample directions.
const SUBPIXELS: [(f32, f32); 4] = [(-0.125, -0.375), (0.375, -0.125), (0.125, 0.375), (-0.375, 0.125)];
const LIGHT_SAMPLES: [Vec3; 4] = [
    Vec3::new(0.7, 0.0, 0.3),
    Vec3::new(0.0, 0.7, -0.3),
    Vec3::new(-0.7, 0.0, 0.3),
    Vec3::new(0.0, -0.7, -0.3),
];

fn camera_ray(cam: &Camera, u: f32, v: f32) -> Ray {
    let d_cam = Vec3::new((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
    Ray { origin: cam.center(), dir: (cam.rotation.transpose() * d_cam).normalize() }
}

struct Pixel {
    rgb: [u8; 3],
    object: u16,
    part: u16,
    room: u8,
    position: Vec3,
}

pub fn render_view(tracer: &Tracer, cam: &Camera) -> ViewRender {
    let (w, h) = (cam.width, cam.height);
    let pixels: Vec<Pixel> = (0..w as usize * h as usize)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % w as usize) as f32, (i / w as usize) as f32);
            let centre_ray = camera_ray(cam, x + 0.5, y + 0.5);
            let centre = tracer.trace(&centre_ray);
            // A per-pixel rotation of the light samples turns banding into fine noise.
            let angle = hash3(x as i32, y as i32, 91) * std::f32::consts::TAU;
            let (s, c) = angle.sin_cos();
            let mut sum = Vec3::ZERO;
            for (k, &(dx, dy)) in SUBPIXELS.iter().enumerate() {
                let ray = camera_ray(cam, x + 0.5 + dx, y + 0.5 + dy);
                let hit = tracer.trace(&ray);
                let l = LIGHT_SAMPLES[k];
                let offset = Vec3::new(c * l.x - s * l.y, s * l.x + c * l.y, l.z);
                sum += tracer.shade(&ray, &hit, offset);
            }
            let col = sum * 0.25;
            let to8 = |v: f32| (linear_to_srgb(v) * 255.0).round() as u8;
            Pixel {
                rgb: [to8(col.x), to8(col.y), to8(col.z)],
                object: centre.object,
                part: centre.part,
                room: centre.room,
                position: centre_ray.origin + centre_ray.dir * centre.t,
            }
        })
        .collect();
    let n = pixels.len();
    let mut out = ViewRender {
        width: w,
        height: h,
        rgb: Vec::with_capacity(3 * n),
        object: Vec::with_capacity(n),
        part: Vec::with_capacity(n),
        room: Vec::with_capacity(n),
        position: Vec::with_capacity(n),
    };
    for p in pixels {
        out.rgb.extend_from_slice(&p.rgb);
        out.object.push(p.object);
        out.part.push(p.part);
        out.room.push(p.room);
        out.position.push(p.position);
    }
    out
}
