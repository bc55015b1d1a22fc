//! SAM-like masks made from exact labels: the kinds of error automatic mask generators make, at
//! rates set by [`NoiseParams`], and a measurement of those rates back from the masks.
//!
//! Per view and per unit (an object, a part or a group, by mask level), in this order:
//! small units are missed (0); units merge with a neighbour; whole units are over-segmented (along
//! the finer labels when there are some, else by a cut through the centroid). Then every boundary is
//! wobbled by a smooth displacement field, some segments get holes, room surfaces are sometimes
//! left out, and the ids are shuffled.

use std::collections::{BTreeMap, BTreeSet};

use rand::rngs::SmallRng;
use rand::seq::SliceRandom;
use rand::Rng;
use serde::Serialize;

use super::presets::NoiseParams;
use super::raytrace::NOT_ROOM;
use super::texture::value_noise;

/// Units smaller than this are never split.
pub const OVER_MIN_AREA: usize = 40;
/// Segments smaller than this never get holes.
pub const HOLE_MIN_AREA: usize = 150;
/// Units smaller than this are left out of the measured statistics (too few pixels to judge).
pub const MEASURE_MIN_AREA: usize = 8;

/// The exact labels of one view at one level.
pub struct UnitLabels<'a> {
    pub width: usize,
    pub height: usize,
    /// Unit per pixel; 0 = not a unit (the room).
    pub units: &'a [u32],
    /// Finer labels to over-segment along (parts of an object, objects of a group); 0 = none.
    pub sub: Option<&'a [u32]>,
    /// Room surface per pixel where `units` is 0, else `NOT_ROOM`.
    pub room: &'a [u8],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Event {
    Clean,
    Missed,
    Merged,
    Over,
}

/// What happened to one unit in one view.
#[derive(Clone, Debug)]
pub struct UnitLog {
    pub unit: u32,
    pub area: usize,
    pub small: bool,
    /// Whether it had a neighbour to merge with (not missed).
    pub merge_eligible: bool,
    /// Whether it started a merge.
    pub merge_initiator: bool,
    /// Whether it could have been over-segmented (not missed, not merged, large enough).
    pub over_eligible: bool,
    pub event: Event,
}

pub struct SamMask {
    /// Mask id per pixel, 0 = not covered; ids are 1..=segments in random order.
    pub ids: Vec<u32>,
    pub segments: u32,
    pub log: Vec<UnitLog>,
    pub holes: usize,
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Temporary segment keys: units and their pieces, then room surfaces; 0 = unlabelled.
fn unit_key(unit_index: usize, piece: u32) -> u64 {
    ((unit_index as u64 + 1) << 8) | piece as u64
}
fn room_key(surface: u8) -> u64 {
    (1u64 << 48) | surface as u64
}

pub fn sam_like(labels: &UnitLabels, noise: &NoiseParams, rng: &mut SmallRng) -> SamMask {
    let (w, h) = (labels.width, labels.height);
    let n = w * h;
    assert_eq!(labels.units.len(), n);

    // Units in id order, with areas and a dense index per pixel.
    let mut area_of: BTreeMap<u32, usize> = BTreeMap::new();
    for &u in labels.units.iter().filter(|&&u| u != 0) {
        *area_of.entry(u).or_default() += 1;
    }
    let units: Vec<u32> = area_of.keys().copied().collect();
    let index_of: BTreeMap<u32, usize> = units.iter().enumerate().map(|(i, &u)| (u, i)).collect();
    let dense: Vec<usize> = labels.units.iter().map(|u| if *u == 0 { usize::MAX } else { index_of[u] }).collect();
    let areas: Vec<usize> = units.iter().map(|u| area_of[u]).collect();

    // 4-neighbour adjacency between units.
    let mut adjacent: BTreeSet<(usize, usize)> = BTreeSet::new();
    for y in 0..h {
        for x in 0..w {
            let a = dense[y * w + x];
            if a == usize::MAX {
                continue;
            }
            for b in [(x + 1 < w).then(|| dense[y * w + x + 1]), (y + 1 < h).then(|| dense[(y + 1) * w + x])].into_iter().flatten() {
                if b != usize::MAX && b != a {
                    adjacent.insert((a.min(b), a.max(b)));
                }
            }
        }
    }
    let mut neighbours = vec![Vec::new(); units.len()];
    for &(a, b) in &adjacent {
        neighbours[a].push(b);
        neighbours[b].push(a);
    }

    // Events: three draws per unit, in id order, so that the stream does not depend on outcomes.
    let small_px = noise.small_fraction * n as f32;
    let draws: Vec<[f32; 3]> = units.iter().map(|_| [rng.random(), rng.random(), rng.random()]).collect();
    let small: Vec<bool> = areas.iter().map(|&a| (a as f32) < small_px).collect();
    let missed: Vec<bool> = (0..units.len()).map(|i| small[i] && draws[i][0] < noise.p_miss_small).collect();
    let mut parent: Vec<usize> = (0..units.len()).collect();
    let mut log: Vec<UnitLog> = (0..units.len())
        .map(|i| UnitLog {
            unit: units[i],
            area: areas[i],
            small: small[i],
            merge_eligible: false,
            merge_initiator: false,
            over_eligible: false,
            event: if missed[i] { Event::Missed } else { Event::Clean },
        })
        .collect();
    for i in 0..units.len() {
        if missed[i] {
            continue;
        }
        let partners: Vec<usize> = neighbours[i].iter().copied().filter(|&j| !missed[j]).collect();
        log[i].merge_eligible = !partners.is_empty();
        if !partners.is_empty() && draws[i][1] < noise.p_merge {
            let j = partners[rng.random_range(0..partners.len())];
            let (a, b) = (find(&mut parent, i), find(&mut parent, j));
            parent[a.max(b)] = a.min(b);
            log[i].merge_initiator = true;
        }
    }
    let roots: Vec<usize> = (0..units.len()).map(|i| find(&mut parent, i)).collect();
    let mut class_size = vec![0usize; units.len()];
    for &r in &roots {
        class_size[r] += 1;
    }
    // Pieces of over-segmented units: a piece number per pixel of the unit.
    let mut over = vec![false; units.len()];
    for i in 0..units.len() {
        if missed[i] {
            continue;
        }
        if class_size[roots[i]] > 1 {
            log[i].event = Event::Merged;
            continue;
        }
        log[i].over_eligible = areas[i] >= OVER_MIN_AREA;
        if log[i].over_eligible && draws[i][2] < noise.p_over {
            over[i] = true;
            log[i].event = Event::Over;
        }
    }
    let piece = split_pieces(labels, &dense, &areas, &over, rng);

    // Room surfaces each form a segment unless SAM "missed" them.
    let room_missed: Vec<bool> = (0..6).map(|_| rng.random::<f32>() < noise.p_room_miss).collect();
    let mut keys: Vec<u64> = (0..n)
        .map(|p| {
            let i = dense[p];
            if i == usize::MAX {
                let s = labels.room[p];
                return if s == NOT_ROOM || room_missed.get(s as usize).copied().unwrap_or(false) { 0 } else { room_key(s) };
            }
            if missed[i] {
                0
            } else if over[i] {
                unit_key(i, piece[p])
            } else {
                unit_key(roots[i], 0)
            }
        })
        .collect();

    if noise.jitter_px > 0.0 {
        keys = jitter(&keys, w, h, noise.jitter_px, rng);
    }
    let holes = punch_holes(&mut keys, w, h, noise.p_hole, rng);

    // Shuffle the ids: SAM's ids mean nothing across views.
    let distinct: BTreeSet<u64> = keys.iter().copied().filter(|&k| k != 0).collect();
    let mut new_ids: Vec<u32> = (1..=distinct.len() as u32).collect();
    new_ids.shuffle(rng);
    let remap: BTreeMap<u64, u32> = distinct.iter().copied().zip(new_ids).collect();
    let ids = keys.iter().map(|k| if *k == 0 { 0 } else { remap[k] }).collect();
    SamMask { ids, segments: remap.len() as u32, log, holes }
}

/// Piece number per pixel for the units to split (0 elsewhere).
fn split_pieces(labels: &UnitLabels, dense: &[usize], areas: &[usize], over: &[bool], rng: &mut SmallRng) -> Vec<u32> {
    let w = labels.width;
    let mut piece = vec![0u32; dense.len()];
    for (i, _) in over.iter().enumerate().filter(|(_, o)| **o) {
        let pixels: Vec<usize> = (0..dense.len()).filter(|&p| dense[p] == i).collect();
        // Along the finer labels when at least two of them are substantial.
        if let Some(sub) = labels.sub {
            let mut count: BTreeMap<u32, usize> = BTreeMap::new();
            for &p in &pixels {
                *count.entry(sub[p]).or_default() += 1;
            }
            let big: Vec<u32> = count.iter().filter(|(s, c)| **s != 0 && **c as f32 >= 0.2 * areas[i] as f32).map(|(s, _)| *s).collect();
            if big.len() >= 2 {
                let largest = *count.iter().max_by_key(|(s, c)| (**c, std::cmp::Reverse(**s))).map(|(s, _)| s).unwrap_or(&0);
                for &p in &pixels {
                    let s = if big.contains(&sub[p]) { sub[p] } else { largest };
                    piece[p] = big.iter().position(|&b| b == s).unwrap_or(0) as u32;
                }
                continue;
            }
        }
        // Else sectors around the centroid: 2 pieces (a straight cut) or 3.
        let k = if rng.random_bool(0.7) { 2 } else { 3 };
        let a0 = rng.random_range(0.0..std::f32::consts::TAU);
        let (mut cx, mut cy) = (0.0f64, 0.0f64);
        for &p in &pixels {
            cx += (p % w) as f64;
            cy += (p / w) as f64;
        }
        cx /= pixels.len() as f64;
        cy /= pixels.len() as f64;
        for &p in &pixels {
            let a = (((p / w) as f64 - cy).atan2((p % w) as f64 - cx) as f32 - a0).rem_euclid(std::f32::consts::TAU);
            piece[p] = ((a / (std::f32::consts::TAU / k as f32)) as u32).min(k - 1);
        }
    }
    piece
}

/// Resamples the labels through a smooth random displacement of up to `amp` pixels.
fn jitter(keys: &[u64], w: usize, h: usize, amp: f32, rng: &mut SmallRng) -> Vec<u64> {
    let cell = (w.min(h) as f32 / 24.0).max(3.0);
    let (ox, oy): (f32, f32) = (rng.random_range(0.0..1000.0), rng.random_range(0.0..1000.0));
    let mut out = vec![0u64; keys.len()];
    for y in 0..h {
        for x in 0..w {
            let q = glam::Vec3::new(x as f32 / cell, y as f32 / cell, 0.0);
            let dx = amp * (2.0 * value_noise(q + glam::Vec3::new(ox, 0.0, 0.0)) - 1.0);
            let dy = amp * (2.0 * value_noise(q + glam::Vec3::new(0.0, oy, 3.0)) - 1.0);
            let sx = ((x as f32 + dx).round() as isize).clamp(0, w as isize - 1) as usize;
            let sy = ((y as f32 + dy).round() as isize).clamp(0, h as isize - 1) as usize;
            out[y * w + x] = keys[sy * w + sx];
        }
    }
    out
}

/// Sets an elliptical patch inside some segments to 0; returns how many.
fn punch_holes(keys: &mut [u64], w: usize, h: usize, p_hole: f32, rng: &mut SmallRng) -> usize {
    let mut pixels_of: BTreeMap<u64, Vec<usize>> = BTreeMap::new();
    for (p, &k) in keys.iter().enumerate() {
        if k != 0 {
            pixels_of.entry(k).or_default().push(p);
        }
    }
    let mut holes = 0;
    for (key, pixels) in &pixels_of {
        if pixels.len() < HOLE_MIN_AREA || rng.random::<f32>() >= p_hole {
            continue;
        }
        let c = pixels[rng.random_range(0..pixels.len())];
        let (cx, cy) = ((c % w) as f32, (c / w) as f32);
        let s = (pixels.len() as f32).sqrt();
        let (rx, ry) = (s * rng.random_range(0.08..0.2), s * rng.random_range(0.08..0.2));
        let (x0, x1) = ((cx - rx).floor().max(0.0) as usize, ((cx + rx).ceil() as usize).min(w - 1));
        let (y0, y1) = ((cy - ry).floor().max(0.0) as usize, ((cy + ry).ceil() as usize).min(h - 1));
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (u, v) = ((x as f32 - cx) / rx, (y as f32 - cy) / ry);
                if u * u + v * v <= 1.0 && keys[y * w + x] == *key {
                    keys[y * w + x] = 0;
                }
            }
        }
        holes += 1;
    }
    holes
}

/// Noise rates: what the generator did (from its log) and what the masks show (measured against
/// the exact labels, independent of the log).
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct NoiseStats {
    /// Unit appearances (unit × view) with at least `MEASURE_MIN_AREA` pixels.
    pub units: usize,
    pub small_units: usize,
    pub logged_missed_small: usize,
    pub merge_eligible: usize,
    pub logged_merge_initiators: usize,
    pub over_eligible: usize,
    pub logged_over: usize,
    pub holes: usize,
    /// Small units whose pixels are mostly 0 in the mask.
    pub measured_missed_small: usize,
    /// Units whose main mask id is also the main id of another unit.
    pub measured_merged: usize,
    /// Units covered by two or more mask ids of at least 20 % of the unit each.
    pub measured_over: usize,
}

impl NoiseStats {
    pub fn add(&mut self, o: &NoiseStats) {
        self.units += o.units;
        self.small_units += o.small_units;
        self.logged_missed_small += o.logged_missed_small;
        self.merge_eligible += o.merge_eligible;
        self.logged_merge_initiators += o.logged_merge_initiators;
        self.over_eligible += o.over_eligible;
        self.logged_over += o.logged_over;
        self.holes += o.holes;
        self.measured_missed_small += o.measured_missed_small;
        self.measured_merged += o.measured_merged;
        self.measured_over += o.measured_over;
    }

    fn rate(a: usize, b: usize) -> f32 {
        if b == 0 { 0.0 } else { a as f32 / b as f32 }
    }
    /// Logged rates comparable to `p_miss_small`, `p_merge`, `p_over`.
    pub fn logged_rates(&self) -> [f32; 3] {
        [
            Self::rate(self.logged_missed_small, self.small_units),
            Self::rate(self.logged_merge_initiators, self.merge_eligible),
            Self::rate(self.logged_over, self.over_eligible),
        ]
    }
    /// Measured rates: missed among small units, merged and over-segmented among all units.
    pub fn measured_rates(&self) -> [f32; 3] {
        [
            Self::rate(self.measured_missed_small, self.small_units),
            Self::rate(self.measured_merged, self.units),
            Self::rate(self.measured_over, self.units),
        ]
    }
}

/// Per-unit outcome as seen in a mask.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Measured {
    pub missed: bool,
    pub merged: bool,
    pub over: bool,
}

/// Measures, for every unit with at least `MEASURE_MIN_AREA` pixels, whether the mask missed,
/// merged or over-segmented it.
pub fn measure(units: &[u32], mask: &[u32]) -> BTreeMap<u32, Measured> {
    let mut counts: BTreeMap<u32, BTreeMap<u32, usize>> = BTreeMap::new();
    for (&u, &m) in units.iter().zip(mask) {
        if u != 0 {
            *counts.entry(u).or_default().entry(m).or_default() += 1;
        }
    }
    let mut dominant: BTreeMap<u32, u32> = BTreeMap::new();
    let mut out = BTreeMap::new();
    for (&u, c) in &counts {
        let area: usize = c.values().sum();
        if area < MEASURE_MIN_AREA {
            continue;
        }
        let zeros = c.get(&0).copied().unwrap_or(0);
        let missed = zeros as f32 >= 0.5 * area as f32;
        let big = c.iter().filter(|(m, n)| **m != 0 && **n as f32 >= 0.2 * area as f32).count();
        if let Some((&m, &k)) = c.iter().filter(|(m, _)| **m != 0).max_by_key(|(m, n)| (**n, std::cmp::Reverse(**m))) {
            if k as f32 >= 0.5 * area as f32 {
                dominant.insert(u, m);
            }
        }
        out.insert(u, Measured { missed, merged: false, over: !missed && big >= 2 });
    }
    let mut owners: BTreeMap<u32, usize> = BTreeMap::new();
    for m in dominant.values() {
        *owners.entry(*m).or_default() += 1;
    }
    for (u, m) in &dominant {
        if owners[m] > 1 {
            if let Some(e) = out.get_mut(u) {
                e.merged = true;
            }
        }
    }
    out
}

/// Statistics of one view: the log of `sam_like` and the measurement of its mask.
pub fn view_stats(units: &[u32], result: &SamMask) -> NoiseStats {
    let measured = measure(units, &result.ids);
    let mut s = NoiseStats { holes: result.holes, ..Default::default() };
    for l in &result.log {
        let Some(m) = measured.get(&l.unit) else { continue };
        s.units += 1;
        if l.small {
            s.small_units += 1;
            s.logged_missed_small += (l.event == Event::Missed) as usize;
            s.measured_missed_small += m.missed as usize;
        }
        s.merge_eligible += l.merge_eligible as usize;
        s.logged_merge_initiators += l.merge_initiator as usize;
        s.over_eligible += l.over_eligible as usize;
        s.logged_over += (l.event == Event::Over) as usize;
        s.measured_merged += m.merged as usize;
        s.measured_over += m.over as usize;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A view of rectangles of varied sizes on a background of two "room" surfaces; each rectangle
    /// has two halves as finer labels.
    fn grid_view(w: usize, h: usize, seed: u64) -> (Vec<u32>, Vec<u32>, Vec<u8>) {
        let mut rng = SmallRng::seed_from_u64(seed);
        let mut units = vec![0u32; w * h];
        let mut sub = vec![0u32; w * h];
        let room: Vec<u8> = (0..w * h).map(|p| if p / w < h / 2 { 2 } else { 0 }).collect();
        let mut id = 1;
        let mut y = 2;
        while y + 4 < h {
            let rh = rng.random_range(3..14).min(h - y - 1);
            let mut x = 2;
            while x + 4 < w {
                let rw = rng.random_range(3..20).min(w - x - 1);
                if rng.random_bool(0.8) {
                    for yy in y..y + rh {
                        for xx in x..x + rw {
                            units[yy * w + xx] = id;
                            sub[yy * w + xx] = 2 * id + (xx >= x + rw / 2) as u32;
                        }
                    }
                    id += 1;
                }
                // Touching neighbours half of the time.
                x += rw + if rng.random_bool(0.5) { 0 } else { 2 };
            }
            y += rh + if rng.random_bool(0.5) { 0 } else { 2 };
        }
        let room = room.iter().zip(&units).map(|(r, u)| if *u == 0 { *r } else { NOT_ROOM }).collect();
        (units, sub, room)
    }

    #[test]
    fn noise_statistics_match_the_parameters() {
        let noise = NoiseParams {
            p_miss_small: 0.4,
            small_fraction: 0.004,
            p_merge: 0.15,
            p_over: 0.3,
            p_hole: 0.2,
            jitter_px: 0.8,
            p_room_miss: 0.0,
        };
        let (w, h) = (160, 120);
        let mut total = NoiseStats::default();
        let mut agree = [0usize; 3];
        let mut logged = [0usize; 3];
        for v in 0..60 {
            let (units, sub, room) = grid_view(w, h, v);
            let labels = UnitLabels { width: w, height: h, units: &units, sub: Some(&sub), room: &room };
            let mut rng = SmallRng::seed_from_u64(1000 + v);
            let r = sam_like(&labels, &noise, &mut rng);
            total.add(&view_stats(&units, &r));
            // The mask must realise what the log says.
            let m = measure(&units, &r.ids);
            for l in &r.log {
                let Some(m) = m.get(&l.unit) else { continue };
                let (i, ok) = match l.event {
                    Event::Missed => (0, m.missed),
                    Event::Merged => (1, m.merged),
                    Event::Over => (2, m.over),
                    Event::Clean => continue,
                };
                logged[i] += 1;
                agree[i] += ok as usize;
            }
            assert!(r.ids.iter().all(|&i| i <= r.segments));
        }
        let lr = total.logged_rates();
        assert!(total.small_units > 200 && total.merge_eligible > 500 && total.over_eligible > 500, "{total:?}");
        assert!((lr[0] - noise.p_miss_small).abs() < 0.06, "missed {lr:?}");
        assert!((lr[1] - noise.p_merge).abs() < 0.04, "merge {lr:?}");
        assert!((lr[2] - noise.p_over).abs() < 0.05, "over {lr:?}");
        for i in 0..3 {
            assert!(agree[i] as f32 >= 0.85 * logged[i] as f32, "event {i}: {} of {} visible in the masks", agree[i], logged[i]);
        }
        // Clean units stay mostly clean: the measured rates are not far above the logged ones.
        let mr = total.measured_rates();
        assert!(mr[2] < 1.3 * total.logged_over as f32 / total.units as f32 + 0.03, "{mr:?} {total:?}");
        assert!(total.holes > 0);
    }

    #[test]
    fn no_noise_is_a_relabelling() {
        let noise = NoiseParams { p_miss_small: 0.0, small_fraction: 0.0, p_merge: 0.0, p_over: 0.0, p_hole: 0.0, jitter_px: 0.0, p_room_miss: 0.0 };
        let (units, sub, room) = grid_view(80, 60, 3);
        let labels = UnitLabels { width: 80, height: 60, units: &units, sub: Some(&sub), room: &room };
        let r = sam_like(&labels, &noise, &mut SmallRng::seed_from_u64(5));
        // A bijection between (unit or room surface) and mask id.
        let mut fwd: BTreeMap<(u32, u8), u32> = BTreeMap::new();
        for p in 0..units.len() {
            let key = (units[p], room[p]);
            assert_eq!(*fwd.entry(key).or_insert(r.ids[p]), r.ids[p]);
        }
        let inv: BTreeSet<u32> = fwd.values().copied().collect();
        assert_eq!(inv.len(), fwd.len());
        assert!(!inv.contains(&0));
    }
}
