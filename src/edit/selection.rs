//! Sets of Gaussians, and where a cloud keeps its instance ids and features per mask level.
//!
//! `unilift train` writes one id property per trained level (`instance_id`, `instance_id_fine`,
//! `instance_id_coarse`) and 16 feature channels per level, levels in [`MaskLevel::ALL`] order
//! restricted to the levels the scene had: a run with object and coarse masks keeps the coarse
//! features at channels 16..32.

use std::collections::{BTreeMap, HashMap, HashSet};

use super::EditError;
use crate::model::GaussianCloud;
use crate::scene::MaskLevel;

/// Channels of one level's instance feature.
pub const FEATURE_DIM: usize = 16;

/// Id value for Gaussians whose stored id is negative or not an integer.
pub const NO_ID: u32 = u32::MAX;

/// The PLY vertex property holding a level's per-Gaussian instance ids.
pub fn instance_property(level: MaskLevel) -> &'static str {
    match level {
        MaskLevel::Object => "instance_id",
        MaskLevel::Fine => "instance_id_fine",
        MaskLevel::Coarse => "instance_id_coarse",
    }
}

/// Writes per-level ids as the `instance_id*` PLY properties, replacing existing ones.
pub fn set_instance_ids(cloud: &mut GaussianCloud, levels: &[MaskLevel], ids: &[Vec<u32>]) {
    for (level, ids) in levels.iter().zip(ids) {
        let name = instance_property(*level);
        cloud.passthrough.retain(|p| p.name != name);
        cloud.passthrough.push(crate::model::ply::PassthroughProperty {
            name: name.to_string(),
            scalar: crate::model::ply::PlyScalar::I32,
            data: ids.iter().flat_map(|&i| (i as i32).to_le_bytes()).collect(),
        });
    }
}

/// Levels that have an instance id property, in [`MaskLevel::ALL`] order.
pub fn present_levels(cloud: &GaussianCloud) -> Vec<MaskLevel> {
    MaskLevel::ALL.into_iter().filter(|&l| cloud.passthrough.iter().any(|p| p.name == instance_property(l))).collect()
}

/// The levels the feature channels belong to: those with ids, or (a file without ids) the first
/// `extra_channels / 16` levels, as training assigns them when every mask level is present.
fn feature_levels(cloud: &GaussianCloud) -> Vec<MaskLevel> {
    let with_ids = present_levels(cloud);
    if with_ids.is_empty() {
        MaskLevel::ALL.into_iter().take(cloud.extra_channels / FEATURE_DIM).collect()
    } else {
        with_ids
    }
}

/// First extra channel of `level`'s 16-d feature, if the cloud has that level's features.
pub fn feature_offset(cloud: &GaussianCloud, level: MaskLevel) -> Option<usize> {
    let offset = feature_levels(cloud).iter().position(|&l| l == level)? * FEATURE_DIM;
    (offset + FEATURE_DIM <= cloud.extra_channels).then_some(offset)
}

/// Per-Gaussian instance ids at `level`, or `None` when the cloud has no such property.
/// Negative or fractional stored values read as [`NO_ID`].
pub fn instance_ids(cloud: &GaussianCloud, level: MaskLevel) -> Option<Vec<u32>> {
    let prop = cloud.passthrough.iter().find(|p| p.name == instance_property(level))?;
    Some(
        (0..cloud.len())
            .map(|i| match prop.value(i) {
                Some(v) if v >= 0.0 && v <= u32::MAX as f64 && v.fract() == 0.0 => v as u32,
                _ => NO_ID,
            })
            .collect(),
    )
}

fn ids_or_error(cloud: &GaussianCloud, level: MaskLevel) -> Result<Vec<u32>, EditError> {
    instance_ids(cloud, level).ok_or_else(|| EditError::NoInstanceIds { level, property: instance_property(level), present: present_levels(cloud) })
}

/// How many Gaussians carry each id at `level`.
pub fn id_counts(cloud: &GaussianCloud, level: MaskLevel) -> Option<BTreeMap<u32, usize>> {
    let mut counts = BTreeMap::new();
    for id in instance_ids(cloud, level)? {
        *counts.entry(id).or_insert(0) += 1;
    }
    Some(counts)
}

/// `id (count)` pairs for messages, the first 40 and a tally of the rest.
pub fn describe_ids(counts: &BTreeMap<u32, usize>) -> String {
    const SHOWN: usize = 40;
    let mut parts: Vec<String> =
        counts.iter().filter(|(&id, _)| id != NO_ID).take(SHOWN).map(|(id, n)| format!("{id} ({n} Gaussian{})", if *n == 1 { "" } else { "s" })).collect();
    let real = counts.keys().filter(|&&id| id != NO_ID).count();
    if real > SHOWN {
        parts.push(format!("… and {} more", real - SHOWN));
    }
    let mut text = if parts.is_empty() { "none".to_string() } else { parts.join(", ") };
    // A float property with fractional values (or negative ones) reads as no id at all: say so,
    // or "none" looks like a file without ids.
    if let Some(&n) = counts.get(&NO_ID) {
        text.push_str(&format!("; {n} Gaussian{} a negative or fractional id, which selects nothing", if n == 1 { " has" } else { "s have" }));
    }
    text
}

/// `Selection::without_strays` keeps clusters of at least this share of the selection.
pub const STRAY_CLUSTER_SHARE: f64 = 0.02;
/// `Selection::without_strays` leaves smaller selections alone (too few to tell strays apart).
pub const STRAY_MIN_SELECTION: usize = 50;
/// Cubes per side of the selection's bulk in `Selection::without_strays`.
const STRAY_CELLS_PER_SIDE: f32 = 16.0;
/// ... and a cube at least this many times the selection's median nearest-neighbour distance:
/// with n centres filling a volume (not spread over a surface) the cubes then hold about 2.6
/// centres each, and touch.
const STRAY_CELL_PER_NEIGHBOUR: f32 = 2.5;
/// Centres sampled for that median.
const STRAY_NEIGHBOUR_SAMPLES: usize = 2000;

/// A set of Gaussian indices, sorted and without repeats.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub struct Selection {
    indices: Vec<usize>,
}

impl Selection {
    pub fn none() -> Selection {
        Selection::default()
    }

    pub fn all(len: usize) -> Selection {
        Selection { indices: (0..len).collect() }
    }

    /// `start..end`.
    pub fn range(start: usize, end: usize) -> Selection {
        Selection { indices: (start..end).collect() }
    }

    pub fn from_indices(indices: impl IntoIterator<Item = usize>) -> Selection {
        let mut indices: Vec<usize> = indices.into_iter().collect();
        indices.sort_unstable();
        indices.dedup();
        Selection { indices }
    }

    /// The indices where `mask` is true.
    pub fn from_mask(mask: &[bool]) -> Selection {
        Selection { indices: mask.iter().enumerate().filter(|(_, &m)| m).map(|(i, _)| i).collect() }
    }

    /// The Gaussians whose id at `level` is one of `ids`. Every id must occur: a typo'd id is an
    /// error listing the ids the cloud has, not an empty selection.
    pub fn by_ids(cloud: &GaussianCloud, level: MaskLevel, ids: &[u32]) -> Result<Selection, EditError> {
        let per_gaussian = ids_or_error(cloud, level)?;
        let wanted: std::collections::BTreeSet<u32> = ids.iter().copied().collect();
        let sel = Selection { indices: (0..per_gaussian.len()).filter(|&i| wanted.contains(&per_gaussian[i])).collect() };
        let found: std::collections::BTreeSet<u32> = sel.indices.iter().map(|&i| per_gaussian[i]).collect();
        let missing: Vec<u32> = wanted.difference(&found).copied().collect();
        if !missing.is_empty() {
            let counts = id_counts(cloud, level).unwrap_or_default();
            return Err(EditError::UnknownIds { level, property: instance_property(level), missing, available: describe_ids(&counts) });
        }
        Ok(sel)
    }

    /// Every object at `level`: its id and its Gaussians, in id order (Gaussians without an id
    /// belong to none).
    pub fn per_object(cloud: &GaussianCloud, level: MaskLevel) -> Result<BTreeMap<u32, Selection>, EditError> {
        let mut objects: BTreeMap<u32, Selection> = BTreeMap::new();
        for (i, id) in ids_or_error(cloud, level)?.into_iter().enumerate() {
            if id != NO_ID {
                objects.entry(id).or_default().indices.push(i);
            }
        }
        Ok(objects)
    }

    /// Gaussians whose `level` feature has cosine similarity ≥ `threshold` with `feature`.
    pub fn similar(cloud: &GaussianCloud, level: MaskLevel, feature: &[f32; FEATURE_DIM], threshold: f32) -> Result<Selection, EditError> {
        let offset = feature_offset(cloud, level).ok_or(EditError::NoFeatures { level, channels: cloud.extra_channels })?;
        let c = cloud.extra_channels;
        let norm = |f: &[f32]| f.iter().map(|v| v * v).sum::<f32>().sqrt();
        let target_norm = norm(feature);
        let indices = (0..cloud.len())
            .filter(|&g| {
                let f = &cloud.extra[g * c + offset..g * c + offset + FEATURE_DIM];
                let dot: f32 = f.iter().zip(feature).map(|(a, b)| a * b).sum();
                // A zero vector is similar to nothing (its direction is undefined).
                let denom = norm(f) * target_norm;
                denom > 0.0 && dot / denom >= threshold
            })
            .collect();
        Ok(Selection { indices })
    }

    /// The mean `level` feature of the selection (the seed of a "select similar" grow).
    pub fn mean_feature(&self, cloud: &GaussianCloud, level: MaskLevel) -> Result<Option<[f32; FEATURE_DIM]>, EditError> {
        let offset = feature_offset(cloud, level).ok_or(EditError::NoFeatures { level, channels: cloud.extra_channels })?;
        self.check(cloud.len())?;
        if self.is_empty() {
            return Ok(None);
        }
        let c = cloud.extra_channels;
        let mut mean = [0.0f32; FEATURE_DIM];
        for &g in &self.indices {
            for (k, m) in mean.iter_mut().enumerate() {
                *m += cloud.extra[g * c + offset + k];
            }
        }
        mean.iter_mut().for_each(|m| *m /= self.len() as f32);
        Ok(Some(mean))
    }

    /// This selection plus every Gaussian similar (cosine ≥ `threshold`) to its mean feature.
    pub fn grow_similar(&self, cloud: &GaussianCloud, level: MaskLevel, threshold: f32) -> Result<Selection, EditError> {
        match self.mean_feature(cloud, level)? {
            Some(mean) => Ok(self.union(&Selection::similar(cloud, level, &mean, threshold)?)),
            None => Ok(self.clone()),
        }
    }

    /// The selection without its strays: Gaussians apart from the selection's main parts (a
    /// segmentation gives some Gaussians elsewhere in the scene an object's id, and an extracted
    /// object should not take them along). The centres `means[i]` are binned into cubes of 1/16
    /// of the longest side of the selection's bulk (the box from the 5th to the 95th percentile
    /// per axis), or larger for a sparse selection (twice the spacing of its centres spread over
    /// a face of the bulk, and 2.5 times their median nearest-neighbour distance, which decides
    /// for centres filling a volume); touching cubes (26-neighbours) form clusters, and clusters
    /// holding less than `STRAY_CLUSTER_SHARE` of the selection are left out. Selections of
    /// fewer than `STRAY_MIN_SELECTION` Gaussians stay as they are.
    pub fn without_strays(&self, means: &[[f32; 3]]) -> Selection {
        let n = self.len();
        if n < STRAY_MIN_SELECTION {
            return self.clone();
        }
        let spans = self.axis_ranks(means, n * 5 / 100, n * 95 / 100);
        let side = spans.iter().map(|(lo, hi)| hi - lo).fold(0.0f32, f32::max);
        if !(side.is_finite() && side > 0.0) {
            return self.clone();
        }
        // At least twice the spacing of n centres spread over a bulk's face, so that a sparse
        // object's cubes still touch.
        let bin = |cell: f32| {
            let key = move |p: &[f32; 3]| -> [i64; 3] { std::array::from_fn(|a| ((p[a] - spans[a].0) / cell).floor() as i64) };
            let mut cells: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
            for (k, &i) in self.indices.iter().enumerate() {
                cells.entry(key(&means[i])).or_default().push(k);
            }
            (cells, key)
        };
        let fine = (side / STRAY_CELLS_PER_SIDE).max(2.0 * side / (n as f32).sqrt());
        let (mut cells, key) = bin(fine);
        let spacing = self.median_neighbour_distance(means, &cells, &key);
        let cell = fine.max(STRAY_CELL_PER_NEIGHBOUR * spacing.unwrap_or(0.0));
        if cell > fine {
            cells = bin(cell).0;
        }
        let min_cluster = ((STRAY_CLUSTER_SHARE * n as f64).ceil() as usize).max(1);
        let mut visited: HashSet<[i64; 3]> = HashSet::with_capacity(cells.len());
        let mut kept = Vec::with_capacity(n);
        for &start in cells.keys() {
            if !visited.insert(start) {
                continue;
            }
            let (mut queue, mut members) = (vec![start], Vec::new());
            while let Some(c) = queue.pop() {
                members.extend_from_slice(&cells[&c]);
                for d in 0..27 {
                    let next = [c[0] + d % 3 - 1, c[1] + d / 3 % 3 - 1, c[2] + d / 9 - 1];
                    if cells.contains_key(&next) && visited.insert(next) {
                        queue.push(next);
                    }
                }
            }
            if members.len() >= min_cluster {
                kept.extend(members.into_iter().map(|k| self.indices[k]));
            }
        }
        Selection::from_indices(kept)
    }

    /// The median distance from a sample of the selected centres to their nearest selected
    /// neighbour, searched in the 27 cubes around each (`cells`: the selection binned by `key`);
    /// centres with no neighbour there do not count. `None` when none has one.
    fn median_neighbour_distance(&self, means: &[[f32; 3]], cells: &HashMap<[i64; 3], Vec<usize>>, key: &impl Fn(&[f32; 3]) -> [i64; 3]) -> Option<f32> {
        let step = self.len().div_ceil(STRAY_NEIGHBOUR_SAMPLES).max(1);
        let mut nearest: Vec<f32> = (0..self.len())
            .step_by(step)
            .filter_map(|k| {
                let p = means[self.indices[k]];
                let c = key(&p);
                let around = (0..27).filter_map(|d| cells.get(&[c[0] + d % 3 - 1, c[1] + d / 3 % 3 - 1, c[2] + d / 9 - 1])).flatten();
                around
                    .filter(|&&other| other != k)
                    .map(|&other| {
                        let q = means[self.indices[other]];
                        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                    })
                    .min_by(f32::total_cmp)
            })
            .collect();
        if nearest.is_empty() {
            return None;
        }
        let mid = nearest.len() / 2;
        Some(*nearest.select_nth_unstable_by(mid, f32::total_cmp).1)
    }

    /// Per axis, the selected centres' values at ranks `lo` and `hi` (0-based, ascending; both
    /// below `len()`): a box that a few outlying Gaussians do not stretch.
    pub fn axis_ranks(&self, means: &[[f32; 3]], lo: usize, hi: usize) -> [(f32, f32); 3] {
        std::array::from_fn(|axis| {
            let mut v: Vec<f32> = self.indices.iter().map(|&i| means[i][axis]).collect();
            let high = *v.select_nth_unstable_by(hi, f32::total_cmp).1;
            let low = *v.select_nth_unstable_by(lo, f32::total_cmp).1;
            (low, high)
        })
    }

    /// [`Selection::without_strays`] object by object: the selected Gaussians grouped by their
    /// instance id at `level` (one group where the cloud has no ids), so that a small object
    /// selected beside a large one is not taken for the large one's strays.
    pub fn without_strays_per_object(&self, cloud: &GaussianCloud, level: MaskLevel) -> Selection {
        let Some(ids) = instance_ids(cloud, level) else { return self.without_strays(&cloud.means) };
        let mut objects: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for &i in &self.indices {
            objects.entry(ids[i]).or_default().push(i);
        }
        let kept = objects.into_values().flat_map(|members| Selection { indices: members }.without_strays(&cloud.means).indices);
        Selection::from_indices(kept)
    }

    pub fn indices(&self) -> &[usize] {
        &self.indices
    }

    pub fn len(&self) -> usize {
        self.indices.len()
    }

    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    pub fn contains(&self, i: usize) -> bool {
        self.indices.binary_search(&i).is_ok()
    }

    pub fn union(&self, other: &Selection) -> Selection {
        let (a, b) = (&self.indices, &other.indices);
        let mut out = Vec::with_capacity(a.len() + b.len());
        let (mut i, mut j) = (0, 0);
        while i < a.len() && j < b.len() {
            match a[i].cmp(&b[j]) {
                std::cmp::Ordering::Less => {
                    out.push(a[i]);
                    i += 1;
                }
                std::cmp::Ordering::Greater => {
                    out.push(b[j]);
                    j += 1;
                }
                std::cmp::Ordering::Equal => {
                    out.push(a[i]);
                    i += 1;
                    j += 1;
                }
            }
        }
        out.extend_from_slice(&a[i..]);
        out.extend_from_slice(&b[j..]);
        Selection { indices: out }
    }

    pub fn subtract(&self, other: &Selection) -> Selection {
        Selection { indices: self.indices.iter().copied().filter(|&i| !other.contains(i)).collect() }
    }

    pub fn intersect(&self, other: &Selection) -> Selection {
        Selection { indices: self.indices.iter().copied().filter(|&i| other.contains(i)).collect() }
    }

    /// Every index below `len` not in the selection.
    pub fn invert(&self, len: usize) -> Selection {
        let mask = self.mask(len);
        Selection { indices: (0..len).filter(|&i| !mask[i]).collect() }
    }

    /// A `len`-long membership mask (indices at or past `len` are left out).
    pub fn mask(&self, len: usize) -> Vec<bool> {
        let mut mask = vec![false; len];
        for &i in self.indices.iter().take_while(|&&i| i < len) {
            mask[i] = true;
        }
        mask
    }

    /// Fails if any index is not below `len`.
    pub fn check(&self, len: usize) -> Result<(), EditError> {
        match self.indices.last() {
            Some(&index) if index >= len => Err(EditError::OutOfRange { index, len }),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::model::ply::{PassthroughProperty, PlyScalar};

    /// `n` Gaussians with `ids` as `instance_id` and 32 feature channels (object, fine).
    pub fn cloud_with_ids(ids: &[i32]) -> GaussianCloud {
        let n = ids.len();
        GaussianCloud {
            means: (0..n).map(|i| [i as f32, 0.0, 0.0]).collect(),
            log_scales: vec![[-2.0; 3]; n],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
            opacity_logits: vec![2.0; n],
            sh_degree: 0,
            sh: vec![0.1; n * 3],
            extra_channels: 32,
            extra: (0..n * 32).map(|i| ((i * 7919) % 13) as f32 - 6.0).collect(),
            passthrough: vec![
                PassthroughProperty { name: "instance_id".into(), scalar: PlyScalar::I32, data: ids.iter().flat_map(|v| v.to_le_bytes()).collect() },
                PassthroughProperty { name: "instance_id_fine".into(), scalar: PlyScalar::I32, data: ids.iter().flat_map(|v| (v * 10).to_le_bytes()).collect() },
            ],
        }
    }

    #[test]
    fn set_operations() {
        let a = Selection::from_indices([5, 1, 3, 3]);
        let b = Selection::from_indices([3, 4]);
        assert_eq!(a.indices(), &[1, 3, 5]);
        assert_eq!(a.union(&b).indices(), &[1, 3, 4, 5]);
        assert_eq!(a.subtract(&b).indices(), &[1, 5]);
        assert_eq!(a.intersect(&b).indices(), &[3]);
        assert_eq!(a.invert(7).indices(), &[0, 2, 4, 6]);
        assert_eq!(Selection::all(3).invert(3), Selection::none());
        assert_eq!(Selection::from_mask(&a.mask(6)), a);
        assert!(a.check(6).is_ok());
        assert_eq!(a.check(5), Err(EditError::OutOfRange { index: 5, len: 5 }));
        assert!(a.contains(3) && !a.contains(4));
    }

    #[test]
    fn select_by_instance_ids_per_level() {
        let cloud = cloud_with_ids(&[3, 7, 3, 1, -1]);
        assert_eq!(instance_ids(&cloud, MaskLevel::Object), Some(vec![3, 7, 3, 1, NO_ID]));
        assert_eq!(Selection::by_ids(&cloud, MaskLevel::Object, &[3, 1]).unwrap().indices(), &[0, 2, 3]);
        assert_eq!(Selection::by_ids(&cloud, MaskLevel::Fine, &[70]).unwrap().indices(), &[1]);
        match Selection::by_ids(&cloud, MaskLevel::Object, &[3, 99]) {
            Err(e @ EditError::UnknownIds { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains("99") && msg.contains("1 (1 Gaussian), 3 (2 Gaussians), 7 (1 Gaussian)"), "{msg}");
            }
            other => panic!("{other:?}"),
        }
        let err = Selection::by_ids(&cloud, MaskLevel::Coarse, &[1]).unwrap_err().to_string();
        assert!(err.contains("instance_id_coarse") && err.contains("levels present: object, fine"), "{err}");
    }

    #[test]
    fn ids_that_are_not_whole_numbers_are_named_in_the_error() {
        // A float property holding 0.5, 1.5: no valid id, which "none" alone would hide.
        let mut cloud = cloud_with_ids(&[0, 0]);
        cloud.passthrough[0] = PassthroughProperty { name: "instance_id".into(), scalar: PlyScalar::F32, data: [0.5f32, 1.5].iter().flat_map(|v| v.to_le_bytes()).collect() };
        let msg = Selection::by_ids(&cloud, MaskLevel::Object, &[1]).unwrap_err().to_string();
        assert!(msg.contains("available ids: none; 2 Gaussians have a negative or fractional id"), "{msg}");
    }

    #[test]
    fn feature_offsets_follow_the_trained_levels() {
        let mut cloud = cloud_with_ids(&[0, 1]);
        assert_eq!(feature_offset(&cloud, MaskLevel::Object), Some(0));
        assert_eq!(feature_offset(&cloud, MaskLevel::Fine), Some(16));
        assert_eq!(feature_offset(&cloud, MaskLevel::Coarse), None);
        // Object and coarse trained: coarse follows object directly.
        cloud.passthrough[1].name = "instance_id_coarse".into();
        assert_eq!(feature_offset(&cloud, MaskLevel::Coarse), Some(16));
        assert_eq!(feature_offset(&cloud, MaskLevel::Fine), None);
        // No ids: channels are assigned in level order.
        cloud.passthrough.clear();
        assert_eq!(feature_offset(&cloud, MaskLevel::Fine), Some(16));
        assert_eq!(feature_offset(&cloud, MaskLevel::Coarse), None);
    }

    #[test]
    fn similar_selects_by_cosine_of_the_level_feature() {
        let mut cloud = cloud_with_ids(&[0, 1, 2, 3]);
        let c = cloud.extra_channels;
        let set = |cloud: &mut GaussianCloud, g: usize, f: [f32; 2]| {
            let feat = &mut cloud.extra[g * c + 16..g * c + 32];
            feat.fill(0.0);
            feat[0] = f[0];
            feat[1] = f[1];
        };
        set(&mut cloud, 0, [1.0, 0.0]);
        set(&mut cloud, 1, [5.0, 0.5]); // cos ≈ 0.995
        set(&mut cloud, 2, [0.0, 1.0]); // cos 0
        set(&mut cloud, 3, [0.0, 0.0]); // undefined: never similar
        let mut target = [0.0; 16];
        target[0] = 2.0;
        let sel = Selection::similar(&cloud, MaskLevel::Fine, &target, 0.99).unwrap();
        assert_eq!(sel.indices(), &[0, 1]);
        let grown = Selection::from_indices([0]).grow_similar(&cloud, MaskLevel::Fine, 0.99).unwrap();
        assert_eq!(grown.indices(), &[0, 1]);
        assert!(matches!(Selection::similar(&cloud, MaskLevel::Coarse, &target, 0.9), Err(EditError::NoFeatures { .. })));
    }

    /// A 20 × 20 grid of centres in the unit square at height `z`, offset by `x0`.
    fn tile(x0: f32, z: f32) -> Vec<[f32; 3]> {
        (0..400).map(|i| [x0 + (i % 20) as f32 / 19.0, (i / 20) as f32 / 19.0, z]).collect()
    }

    #[test]
    fn strays_far_from_the_selection_s_parts_are_dropped() {
        // An object of two tiles a little apart (its parts), plus five strays across the room.
        let mut means = tile(0.0, 0.0);
        means.extend(tile(1.3, 0.0));
        let strays = [[9.0, 9.0, 0.0], [-7.0, 2.0, 1.0], [4.0, -6.0, 2.0], [3.0, 3.0, 3.0], [0.5, 0.5, 4.0]];
        means.extend(strays);
        // An unselected Gaussian in the middle of nothing changes nothing.
        means.push([50.0, 50.0, 50.0]);
        let selected = Selection::range(0, 805);
        let kept = selected.without_strays(&means);
        assert_eq!(kept, Selection::range(0, 800), "the strays went, both parts stayed");
        // A cluster of strays larger than the share stays (it may be a part).
        let mut means = tile(0.0, 0.0);
        means.extend(tile(5.0, 0.0).into_iter().take(40));
        assert_eq!(Selection::range(0, 440).without_strays(&means).len(), 440);
        // A sparse object (64 centres 0.14 apart) is not cut into pieces.
        let sparse: Vec<[f32; 3]> = (0..64).map(|i| [(i % 8) as f32 / 7.0, (i / 8) as f32 / 7.0, 0.0]).collect();
        assert_eq!(Selection::range(0, 64).without_strays(&sparse).len(), 64);
        // Object by object: a small object (60 Gaussians) selected with a large one (2000)
        // far away is under 2% of the two together, but not of itself.
        let big: Vec<[f32; 3]> = (0..2000).map(|i| [(i % 45) as f32 / 44.0, (i / 45) as f32 / 44.0, 0.0]).collect();
        let small: Vec<[f32; 3]> = (0..60).map(|i| [20.0 + (i % 8) as f32 / 7.0, (i / 8) as f32 / 7.0, 0.0]).collect();
        let mut two = cloud_with_ids(&[[1; 2000].as_slice(), &[2; 60]].concat());
        two.means = [big, small].concat();
        let both = Selection::all(2060);
        assert_eq!(both.without_strays(&two.means).len(), 2000, "together, the small object counts as strays");
        assert_eq!(both.without_strays_per_object(&two, MaskLevel::Object), both);
        // Centres filling a volume (1000 uniform in a cube) are one part; three far strays go.
        let mut state = 12345u64;
        let mut uniform = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut cube: Vec<[f32; 3]> = (0..1000).map(|_| [uniform(), uniform(), uniform()]).collect();
        assert_eq!(Selection::range(0, 1000).without_strays(&cube).len(), 1000, "a filled object lost Gaussians");
        cube.extend([[8.0, 0.0, 0.0], [0.0, -9.0, 0.0], [5.0, 5.0, 5.0]]);
        assert_eq!(Selection::range(0, 1003).without_strays(&cube), Selection::range(0, 1000));
        // Small selections and degenerate bulks are left alone.
        let few = Selection::range(0, STRAY_MIN_SELECTION - 1);
        assert_eq!(few.without_strays(&vec![[0.0; 3]; 100]), few);
        let flat = Selection::range(0, 100);
        assert_eq!(flat.without_strays(&vec![[1.0, 2.0, 3.0]; 100]), flat);
    }
}
