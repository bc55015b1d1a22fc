//! Named scene recipes (`unilift synth --preset NAME`, listed by `--list`).

use serde::Serialize;

/// How far the SAM-like masks stray from the ground truth. Probabilities are per unit (object, part
/// or group, by mask level) and per view; they are recorded in `meta.json`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct NoiseParams {
    /// A unit smaller than `small_fraction` of the image is left unlabelled (0) with this probability.
    pub p_miss_small: f32,
    /// Area fraction of the image under which a unit counts as small.
    pub small_fraction: f32,
    /// A unit is merged with one of its neighbours in the view with this probability.
    pub p_merge: f32,
    /// A unit (not missed, not merged) is split into 2–3 segments with this probability.
    pub p_over: f32,
    /// A segment of at least `HOLE_MIN_AREA` pixels gets an unlabelled hole with this probability.
    pub p_hole: f32,
    /// Amplitude, in pixels, of the smooth displacement field that wobbles every boundary.
    pub jitter_px: f32,
    /// A room surface (floor, a wall, the ceiling) is left unlabelled with this probability.
    pub p_room_miss: f32,
}

/// A named recipe. `res` is the image width; the height is `res · 3/4`.
#[derive(Clone, Debug, Serialize)]
pub struct Preset {
    pub name: &'static str,
    pub description: &'static str,
    pub objects: usize,
    pub views: usize,
    pub res: u32,
    /// Every `test_every`-th view (offset `test_every/2`) is a test view.
    pub test_every: usize,
    /// Fraction of the views placed among the objects instead of on the two rings.
    pub inside_fraction: f32,
    /// Horizontal field of view in degrees.
    pub fov_deg: f32,
    /// Multiplies every object size.
    pub size_scale: f32,
    /// Probabilities of small, medium and large objects.
    pub size_mix: [f32; 3],
    /// Fraction of the placement area covered by object footprints (higher = more clutter).
    pub fill: f32,
    /// Probability that an object is a composite of 2–3 parts.
    pub composite_fraction: f32,
    /// Probability that an object is placed touching an earlier one (or stacked on it).
    pub touch_fraction: f32,
    /// Initial points sampled from each view's visible surfaces.
    pub points_per_view: usize,
    pub noise: NoiseParams,
}

const MESSY_NOISE: NoiseParams = NoiseParams {
    p_miss_small: 0.3,
    small_fraction: 0.002,
    p_merge: 0.12,
    p_over: 0.15,
    p_hole: 0.06,
    jitter_px: 1.0,
    p_room_miss: 0.1,
};

fn messy(name: &'static str, description: &'static str, objects: usize, views: usize, res: u32, size_scale: f32) -> Preset {
    Preset {
        name,
        description,
        objects,
        views,
        res,
        test_every: 8,
        inside_fraction: 0.15,
        fov_deg: 60.0,
        size_scale,
        size_mix: [0.45, 0.4, 0.15],
        fill: 0.3,
        composite_fraction: 0.4,
        touch_fraction: 0.35,
        points_per_view: 400,
        noise: MESSY_NOISE,
    }
}

pub fn presets() -> Vec<Preset> {
    vec![
        Preset {
            name: "tiny",
            description: "unit tests: a handful of objects, a few low-resolution views, strong mask noise",
            objects: 6,
            views: 16,
            res: 64,
            test_every: 4,
            inside_fraction: 0.125,
            fov_deg: 60.0,
            size_scale: 1.3,
            size_mix: [0.3, 0.4, 0.3],
            fill: 0.3,
            composite_fraction: 0.5,
            touch_fraction: 0.4,
            points_per_view: 150,
            noise: NoiseParams {
                p_miss_small: 0.5,
                small_fraction: 0.01,
                p_merge: 0.2,
                p_over: 0.25,
                p_hole: 0.1,
                jitter_px: 0.75,
                p_room_miss: 0.1,
            },
        },
        messy("messy-25", "Messy-Rooms-like clutter, 25 objects", 25, 64, 320, 1.0),
        messy("messy-50", "Messy-Rooms-like clutter, 50 objects", 50, 80, 320, 0.9),
        messy("messy-100", "Messy-Rooms-like clutter, 100 objects", 100, 96, 384, 0.8),
        Preset {
            points_per_view: 600,
            ..messy("messy-500", "Messy-Rooms-like clutter, 500 objects (16-bit masks, needs L > 256)", 500, 160, 448, 0.6)
        },
        Preset {
            name: "replica-like",
            description: "room-scale: few large furniture-sized objects spread over the room, cameras inside",
            objects: 12,
            views: 96,
            res: 384,
            test_every: 8,
            inside_fraction: 0.35,
            fov_deg: 70.0,
            size_scale: 1.8,
            size_mix: [0.15, 0.35, 0.5],
            fill: 0.12,
            composite_fraction: 0.5,
            touch_fraction: 0.2,
            points_per_view: 400,
            noise: NoiseParams { p_miss_small: 0.3, small_fraction: 0.002, p_merge: 0.1, p_over: 0.2, ..MESSY_NOISE },
        },
    ]
}

pub fn find(name: &str) -> Option<Preset> {
    presets().into_iter().find(|p| p.name == name)
}

/// The text of `unilift synth --list`.
pub fn describe() -> String {
    let mut s = format!(
        "{:<13} {:>7} {:>5} {:>9}  {}\n",
        "preset", "objects", "views", "size", "description"
    );
    for p in presets() {
        s += &format!(
            "{:<13} {:>7} {:>5} {:>9}  {}\n",
            p.name,
            p.objects,
            p.views,
            format!("{}x{}", p.res, image_height(p.res)),
            p.description
        );
    }
    s += "noise (per unit and view): ";
    for p in presets() {
        let n = p.noise;
        s += &format!(
            "\n  {:<13} miss-small {:.2} (< {:.1}% of image), merge {:.2}, over-segment {:.2}, hole {:.2}, jitter {:.2} px, room-miss {:.2}",
            p.name,
            n.p_miss_small,
            100.0 * n.small_fraction,
            n.p_merge,
            n.p_over,
            n.p_hole,
            n.jitter_px,
            n.p_room_miss
        );
    }
    s.push('\n');
    s
}

/// Image height for a width (4:3).
pub fn image_height(width: u32) -> u32 {
    ((width as f32 * 0.75).round() as u32).max(1)
}
