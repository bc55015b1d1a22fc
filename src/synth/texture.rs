//! Procedural solid textures and colour helpers.
//!
//! Textures are functions of the point in the surface's own frame, so a surface looks the same from
//! every view (a 3DGS trainer needs that) and nothing has to be stored.

use glam::Vec3;
use serde::Serialize;

/// Pattern of a material; colours mix between `base` and `alt`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Pattern {
    Plain,
    Checker,
    Stripes,
    Noise,
    Dots,
    Marble,
    /// Floor boards along x.
    Planks,
    /// Wallpaper: vertical stripes with a noisy print.
    Wallpaper,
}

impl Pattern {
    pub const OBJECT_PATTERNS: [Pattern; 6] =
        [Pattern::Plain, Pattern::Checker, Pattern::Stripes, Pattern::Noise, Pattern::Dots, Pattern::Marble];
}

#[derive(Clone, Debug, Serialize)]
pub struct Material {
    /// Linear RGB.
    pub base: Vec3,
    /// Linear RGB.
    pub alt: Vec3,
    pub pattern: Pattern,
    /// Pattern features per metre.
    pub frequency: f32,
    /// Strength of the specular highlight (0 = matte).
    pub specular: f32,
}

impl Material {
    /// Albedo (linear RGB) at a point in the surface's frame.
    pub fn albedo(&self, p: Vec3) -> Vec3 {
        let q = p * self.frequency;
        let w = match self.pattern {
            Pattern::Plain => 0.15 * fbm(q * 2.0, 2),
            Pattern::Checker => {
                let s = q.x.floor() + q.y.floor() + q.z.floor();
                if s.rem_euclid(2.0) < 1.0 { 0.0 } else { 1.0 }
            }
            Pattern::Stripes => smoothstep(-0.3, 0.3, (q.z * std::f32::consts::TAU + q.x).sin()),
            Pattern::Noise => smoothstep(0.3, 0.7, fbm(q, 4)),
            Pattern::Dots => {
                let f = q - q.round();
                1.0 - smoothstep(0.22, 0.3, f.length())
            }
            Pattern::Marble => 0.5 + 0.5 * (q.x * 3.0 + 6.0 * fbm(q, 4)).sin(),
            Pattern::Planks => {
                // Boards 1/frequency wide along y, each with its own tone and a wood grain.
                let board = q.y.floor();
                let offset = hash3(board as i32, 7, 13) * 10.0;
                let tone = hash3(board as i32, 3, 5);
                let grain = 0.5 + 0.5 * ((q.x + offset) * 1.3 + 4.0 * fbm(Vec3::new(q.x * 0.5, q.y * 8.0, 0.0), 3)).sin();
                let gap = if (q.y - board) < 0.04 { 1.0 } else { 0.0 };
                (0.35 * tone + 0.45 * grain + 0.6 * gap).min(1.0)
            }
            Pattern::Wallpaper => {
                let stripe = smoothstep(-0.2, 0.2, (q.x * std::f32::consts::TAU).sin());
                0.65 * stripe + 0.35 * fbm(q * 3.0, 3)
            }
        };
        self.base.lerp(self.alt, w.clamp(0.0, 1.0))
    }
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Integer hash to [0, 1).
pub fn hash3(x: i32, y: i32, z: i32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ (z as u32).wrapping_mul(0xcb1a_b31f);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Trilinear value noise in [0, 1).
pub fn value_noise(p: Vec3) -> f32 {
    let i = p.floor();
    let f = p - i;
    let u = f * f * (Vec3::splat(3.0) - 2.0 * f);
    let (x, y, z) = (i.x as i32, i.y as i32, i.z as i32);
    let c = |dx, dy, dz| hash3(x + dx, y + dy, z + dz);
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let x00 = lerp(c(0, 0, 0), c(1, 0, 0), u.x);
    let x10 = lerp(c(0, 1, 0), c(1, 1, 0), u.x);
    let x01 = lerp(c(0, 0, 1), c(1, 0, 1), u.x);
    let x11 = lerp(c(0, 1, 1), c(1, 1, 1), u.x);
    lerp(lerp(x00, x10, u.y), lerp(x01, x11, u.y), u.z)
}

/// Fractal sum of value noise, normalised to [0, 1).
pub fn fbm(p: Vec3, octaves: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut q) = (0.0, 0.5, 0.0, p);
    for _ in 0..octaves {
        sum += amp * value_noise(q);
        norm += amp;
        amp *= 0.5;
        q = q * 2.03 + Vec3::splat(17.1);
    }
    sum / norm
}

pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
}

pub fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 { c * 12.92 } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 }
}

/// HSV (all in 0..1) to sRGB.
pub fn hsv_to_srgb(h: f32, s: f32, v: f32) -> Vec3 {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let c = v * s;
    let x = c * (1.0 - (h6 % 2.0 - 1.0).abs());
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    Vec3::new(r, g, b) + Vec3::splat(v - c)
}

pub fn srgb_vec_to_linear(c: Vec3) -> Vec3 {
    Vec3::new(srgb_to_linear(c.x), srgb_to_linear(c.y), srgb_to_linear(c.z))
}
