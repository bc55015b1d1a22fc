//! The viewer's editing state: the edit history over the model the training thread handed over,
//! the selection, per-object names and visibility, and the display overlay (selection tint,
//! hidden objects) the viewport draws. All CPU work on the UI thread; every edit goes through
//! [`EditHistory`], so undo/redo cover all of them, and selection changes have their own undo
//! steps in the same stack.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::sync::Arc;

use glam::{EulerRot, Quat, Vec3};

use super::training_thread::Snapshot;
use super::viewport::{Overlay, Picked};
use crate::model::gaussians::SH_C0;
use crate::edit::raycast::drop_onto;
use crate::edit::selection::{FEATURE_DIM, NO_ID};
use crate::edit::{ops, Edit, EditHistory, GaussianBvh, RaycastOptions, RigidTransform, Selection};
use crate::model::GaussianCloud;
use crate::render::FlatParams;
use crate::scene::MaskLevel;

/// Pixels more transparent than this show no object: a click there selects nothing.
/// The viewport's id view uses the same threshold (shaders/present.wgsl).
pub const MIN_PICK_ALPHA: f32 = 0.3;
/// Colour the selected Gaussians are blended towards.
/// Opacity logit of hidden Gaussians (sigmoid ≈ 1e-13: the rasterizer culls them).
/// The selection tint (shaders/present.wgsl has the same for its instant tint).
const HIGHLIGHT: [f32; 3] = [1.0, 0.45, 0.05];
const HIDDEN_LOGIT: f32 = -30.0;

/// What a click does with the object under it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClickMode {
    Replace,
    /// Shift-click.
    Add,
    /// Ctrl-click.
    Remove,
}

/// The numeric translate / rotate / scale gizmo (rotation as XYZ Euler angles in degrees,
/// about the selection's centroid).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gizmo {
    pub translation: [f32; 3],
    pub rotation_deg: [f32; 3],
    pub scale: f32,
}

impl Default for Gizmo {
    fn default() -> Self {
        Gizmo { translation: [0.0; 3], rotation_deg: [0.0; 3], scale: 1.0 }
    }
}

impl Gizmo {
    pub fn transform(&self, pivot: Vec3) -> RigidTransform {
        let [x, y, z] = self.rotation_deg.map(f32::to_radians);
        RigidTransform::new(Vec3::from(self.translation), Quat::from_euler(EulerRot::XYZ, x, y, z), self.scale).with_pivot(pivot)
    }
}

/// One entry of the undo stack: a selection change, or an edit (with the selections around it).
#[derive(Clone, Debug)]
enum Step {
    Select { before: Selection, after: Selection },
    Edit { before: Selection, after: Selection },
}

/// A row of the object list.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectRow {
    pub id: u32,
    pub count: usize,
    pub selected: usize,
    pub hidden: bool,
}

/// Names and visibility the user gave objects, by (level, code id). Codes keep their meaning while
/// training goes on, so these outlive the editor: a new snapshot's editor takes them over.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObjectLabels {
    pub names: HashMap<(MaskLevel, u32), String>,
    pub hidden: HashSet<(MaskLevel, u32)>,
}

pub struct Editor {
    history: EditHistory,
    pub selection: Selection,
    /// Levels with features and codebooks, in feature-channel order.
    pub levels: Vec<MaskLevel>,
    pub codebooks: Vec<Arc<crate::segment::InferenceCodebook>>,
    pub level: MaskLevel,
    undo: Vec<Step>,
    redo: Vec<Step>,
    pub names: HashMap<(MaskLevel, u32), String>,
    hidden: HashSet<(MaskLevel, u32)>,
    /// Cosine-similarity threshold of "grow similar".
    pub similarity: f32,
    pub gizmo: Gizmo,
    /// The colour "recolour" gives the selection (linear RGB, 0..1).
    pub recolour_rgb: [f32; 3],
    /// Tint the selection in the viewport.
    pub highlight: bool,
    /// The copied Gaussians (a copy: later edits do not change what pastes).
    clipboard: Option<Arc<GaussianCloud>>,
    /// Bumps whenever the cloud changes (the viewport needs the new model).
    pub cloud_generation: u64,
    /// Bumps whenever the overlay changes (selection, visibility, highlight).
    pub display_generation: u64,
    flat: Arc<FlatParams>,
    ids: Vec<Option<Vec<u32>>>,
    /// `selection_box` for (cloud generation, display generation).
    box_cache: Option<((u64, u64), Option<(Vec3, Vec3, Vec3)>)>,
}

impl Editor {
    /// Editing starts from a snapshot (training paused, stopped or finished, or a model file).
    pub fn new(snapshot: &Snapshot) -> Editor {
        let cloud = snapshot.cloud();
        let (levels, codebooks) = match snapshot.segmentation.as_deref() {
            Some(s) => (s.levels.clone(), s.codebooks.iter().map(|c| Arc::new(c.clone())).collect()),
            None => (Vec::new(), Vec::new()),
        };
        let n_levels = levels.len();
        Editor {
            level: levels.first().copied().unwrap_or(MaskLevel::Object),
            levels,
            codebooks,
            selection: Selection::none(),
            undo: Vec::new(),
            redo: Vec::new(),
            names: HashMap::new(),
            hidden: HashSet::new(),
            similarity: 0.9,
            gizmo: Gizmo::default(),
            recolour_rgb: [0.85, 0.25, 0.2],
            highlight: true,
            clipboard: None,
            cloud_generation: 0,
            display_generation: 0,
            // The snapshot's own parameters: the viewport already has them, no second upload.
            flat: snapshot.params.clone(),
            ids: vec![None; n_levels],
            box_cache: None,
            history: EditHistory::new(cloud),
        }
    }

    pub fn cloud(&self) -> &GaussianCloud {
        self.history.current()
    }

    pub fn flat(&self) -> Arc<FlatParams> {
        self.flat.clone()
    }

    pub fn is_dirty(&self) -> bool {
        self.history.is_dirty()
    }

    pub fn mark_saved(&mut self) {
        self.history.mark_saved();
    }

    pub fn can_undo(&self) -> bool {
        !self.undo.is_empty()
    }

    /// Whether the cloud differs from the one the editor started from (edits applied and not
    /// undone; selection changes do not count).
    pub fn has_edits(&self) -> bool {
        !self.history.applied().is_empty()
    }

    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    pub fn has_ids(&self) -> bool {
        !self.levels.is_empty() && self.levels.iter().all(|&l| crate::edit::instance_ids(self.cloud(), l).is_some())
    }

    fn level_index(&self) -> Option<usize> {
        self.levels.iter().position(|&l| l == self.level)
    }

    /// Per-Gaussian ids at the current level (cached until the cloud changes).
    pub fn ids(&mut self) -> Option<&[u32]> {
        let li = self.level_index()?;
        if self.ids[li].is_none() {
            self.ids[li] = crate::edit::instance_ids(self.history.current(), self.level);
        }
        self.ids[li].as_deref()
    }

    /// The codebook id of a rendered feature: `argmax_k F·c_k` (ties to the lowest code, as the
    /// viewport's id view).
    pub fn id_of_feature(&self, features: &[f32]) -> Option<u32> {
        let li = self.level_index()?;
        let f = features.get(li * FEATURE_DIM..(li + 1) * FEATURE_DIM)?;
        self.codebooks.get(li)?.argmax(f)
    }

    /// The Gaussians with id `id` at the current level.
    pub fn select_ids(&mut self, id: u32) -> Selection {
        match self.ids() {
            Some(ids) => Selection::from_indices(ids.iter().enumerate().filter(|(_, &i)| i == id).map(|(g, _)| g)),
            None => Selection::none(),
        }
    }

    /// A click's picked pixel: select (or add, or remove) the object under it. Returns a line
    /// for the status bar.
    pub fn click(&mut self, picked: &Picked, mode: ClickMode) -> String {
        let id = if picked.alpha < MIN_PICK_ALPHA { None } else { self.id_of_feature(&picked.features) };
        match self.level_index() {
            None => return "cannot select by clicking: this model has no instance features (train it with masks)".into(),
            Some(li) if self.codebooks.get(li).is_none() => {
                return "cannot select by clicking: this model has instance ids but no features; select objects in the object list".into()
            }
            Some(_) => {}
        }
        let Some(id) = id else {
            if mode == ClickMode::Replace {
                self.set_selection(Selection::none());
            }
            return "nothing under the cursor".into();
        };
        let object = self.select_ids(id);
        let level = crate::edit::level_name(self.level);
        if object.is_empty() {
            return format!("{level} id {id} is under the cursor, but no Gaussian has that id");
        }
        let (sel, verb) = match mode {
            ClickMode::Replace => (object.clone(), "selected"),
            ClickMode::Add => (self.selection.union(&object), "added"),
            ClickMode::Remove => (self.selection.subtract(&object), "removed"),
        };
        self.set_selection(sel);
        let which = if self.level == crate::scene::MaskLevel::Object { format!("object {id}") } else { format!("{level}-level object {id}") };
        format!("{verb} {which} ({} Gaussians); {} selected", object.len(), self.selection.len())
    }

    /// Changes the selection as one undo step (no step when nothing changes).
    pub fn set_selection(&mut self, sel: Selection) {
        if sel == self.selection {
            return;
        }
        let before = std::mem::replace(&mut self.selection, sel);
        self.undo.push(Step::Select { before, after: self.selection.clone() });
        self.redo.clear();
        self.display_generation += 1;
    }

    /// The Gaussians of hidden objects (at any level).
    fn hidden_gaussians(&self) -> Selection {
        let mut hidden = Vec::new();
        for &(level, id) in &self.hidden {
            if let Some(ids) = crate::edit::instance_ids(self.cloud(), level) {
                hidden.extend(ids.iter().enumerate().filter(|(_, &i)| i == id).map(|(g, _)| g));
            }
        }
        Selection::from_indices(hidden)
    }

    /// Selects every visible Gaussian (what is hidden cannot be seen, so a Delete must not
    /// take it along).
    pub fn select_all(&mut self) {
        let all = Selection::all(self.cloud().len()).subtract(&self.hidden_gaussians());
        self.set_selection(all);
    }

    pub fn select_none(&mut self) {
        self.set_selection(Selection::none());
    }

    /// The visible Gaussians that are not selected.
    pub fn invert(&mut self) {
        let inv = self.selection.invert(self.cloud().len()).subtract(&self.hidden_gaussians());
        self.set_selection(inv);
    }

    /// Adds every Gaussian whose feature is within the similarity threshold of the selection's
    /// mean feature.
    pub fn grow_similar(&mut self) -> Result<(), String> {
        let grown = self.selection.grow_similar(self.cloud(), self.level, self.similarity).map_err(|e| e.to_string())?;
        self.set_selection(grown);
        Ok(())
    }

    /// Leaves the strays of each selected object (at the editor's level) out of the selection:
    /// Gaussians apart from the object's main parts. Returns how many.
    pub fn drop_strays(&mut self) -> Result<usize, String> {
        self.need_selection("clean up")?;
        let kept = self.selection.without_strays_per_object(self.cloud(), self.level);
        let dropped = self.selection.len() - kept.len();
        self.set_selection(kept);
        Ok(dropped)
    }

    fn changed_cloud(&mut self) {
        self.cloud_generation += 1;
        self.display_generation += 1;
        self.flat = Arc::new(FlatParams::from_cloud(self.history.current()));
        self.ids.iter_mut().for_each(|i| *i = None);
    }

    /// Applies an edit as one undo step; the selection becomes what the edit leaves selected.
    pub fn apply(&mut self, edit: Edit) -> Result<String, String> {
        let label = edit.label();
        let after = self.history.apply(edit).map_err(|e| e.to_string())?;
        let before = std::mem::replace(&mut self.selection, after.clone());
        self.undo.push(Step::Edit { before, after });
        self.redo.clear();
        self.changed_cloud();
        Ok(label)
    }

    /// The selection's centroid and the box of its Gaussians' centres (the on-canvas gizmo): per
    /// axis from the 1st to the 99th percentile, so a few stray Gaussians of an object (a
    /// segmentation always has some) do not stretch the outline across the view. Cached until
    /// the selection or the cloud changes.
    pub fn selection_box(&mut self) -> Option<(Vec3, Vec3, Vec3)> {
        let key = (self.cloud_generation, self.display_generation);
        if let Some((k, b)) = self.box_cache {
            if k == key {
                return b;
            }
        }
        let cloud = self.history.current();
        let pivot = ops::centroid(cloud, &self.selection).ok().flatten();
        let b = pivot.map(|pivot| {
            let n = self.selection.len();
            let cut = n / 100;
            let [x, y, z] = self.selection.axis_ranks(&cloud.means, cut, n - 1 - cut);
            (pivot, Vec3::new(x.0, y.0, z.0), Vec3::new(x.1, y.1, z.1))
        });
        self.box_cache = Some((key, b));
        b
    }

    fn need_selection(&self, what: &str) -> Result<(), String> {
        if self.selection.is_empty() {
            return Err(format!("nothing to {what}: select something first (click an object)"));
        }
        Ok(())
    }

    pub fn delete(&mut self) -> Result<String, String> {
        self.need_selection("delete")?;
        self.apply(Edit::Delete(self.selection.clone()))
    }

    pub fn isolate(&mut self) -> Result<String, String> {
        self.need_selection("isolate")?;
        self.apply(Edit::Isolate(self.selection.clone()))
    }

    pub fn copy(&mut self) -> Result<String, String> {
        self.need_selection("copy")?;
        self.clipboard = Some(Arc::new(ops::extract(self.cloud(), &self.selection).map_err(|e| e.to_string())?));
        Ok(format!("copied {} Gaussians", self.selection.len()))
    }

    /// How many Gaussians are copied.
    pub fn copied(&self) -> Option<usize> {
        self.clipboard.as_ref().map(|c| c.len())
    }

    /// Pastes the copied set (or, with nothing copied, the selection) moved by the gizmo, about
    /// its centroid. The copy is selected afterwards, ready to be moved.
    pub fn paste(&mut self) -> Result<String, String> {
        if let Some(copy) = self.clipboard.clone() {
            let pivot = ops::centroid(&copy, &Selection::all(copy.len())).map_err(|e| e.to_string())?.unwrap_or(Vec3::ZERO);
            let transform = self.gizmo.transform(pivot);
            return self.apply(Edit::PasteCopy { copy, transform });
        }
        if self.selection.is_empty() {
            return Err("nothing to paste: select and copy something first".into());
        }
        let pivot = ops::centroid(self.cloud(), &self.selection).map_err(|e| e.to_string())?.unwrap_or(Vec3::ZERO);
        let transform = self.gizmo.transform(pivot);
        self.apply(Edit::Paste { selection: self.selection.clone(), transform })
    }

    /// Moves the selection by the gizmo (about its centroid); the gizmo then starts again from
    /// no offset (the move is done: the outline would show it a second time). Paste keeps it,
    /// so that pasting again lands the next copy at the same offset.
    pub fn transform_selection(&mut self) -> Result<String, String> {
        self.need_selection("move")?;
        let pivot = ops::centroid(self.cloud(), &self.selection).map_err(|e| e.to_string())?.unwrap_or(Vec3::ZERO);
        let transform = self.gizmo.transform(pivot);
        let line = self.apply(Edit::Transform { selection: self.selection.clone(), transform })?;
        self.gizmo = Gizmo::default();
        Ok(line)
    }

    /// Recolours the selection to `recolour_rgb`, keeping its shading.
    pub fn recolour(&mut self) -> Result<String, String> {
        self.need_selection("recolour")?;
        self.apply(Edit::Recolour { selection: self.selection.clone(), rgb: self.recolour_rgb })
    }

    /// Drops the selection along −`up` onto the rest of the scene.
    pub fn place_on_surface(&mut self, up: Vec3) -> Result<String, String> {
        self.need_selection("place")?;
        let opts = RaycastOptions::default();
        let bvh = GaussianBvh::build_excluding(self.cloud(), &opts, &self.selection);
        match drop_onto(&bvh, self.cloud(), &self.selection, up, &opts).map_err(|e| e.to_string())? {
            Some((offset, _)) => self.apply(Edit::Transform { selection: self.selection.clone(), transform: RigidTransform::from_translation(offset) }),
            None => Err("nothing below the selection to place it on".into()),
        }
    }

    pub fn undo(&mut self) -> Result<Option<String>, String> {
        let Some(step) = self.undo.pop() else { return Ok(None) };
        let text = match &step {
            Step::Select { before, .. } => {
                self.selection = before.clone();
                self.display_generation += 1;
                "undid a selection change".to_string()
            }
            Step::Edit { before, .. } => {
                let label = self.history.applied().last().map(Edit::label).unwrap_or_default();
                self.history.undo().map_err(|e| e.to_string())?;
                self.selection = before.clone();
                self.changed_cloud();
                format!("undid {label}")
            }
        };
        self.redo.push(step);
        Ok(Some(text))
    }

    pub fn redo(&mut self) -> Result<Option<String>, String> {
        let Some(step) = self.redo.pop() else { return Ok(None) };
        let text = match &step {
            Step::Select { after, .. } => {
                self.selection = after.clone();
                self.display_generation += 1;
                "redid a selection change".to_string()
            }
            Step::Edit { after, .. } => {
                let label = self.history.redoable().first().map(Edit::label).unwrap_or_default();
                self.history.redo().map_err(|e| e.to_string())?;
                self.selection = after.clone();
                self.changed_cloud();
                format!("redid {label}")
            }
        };
        self.undo.push(step);
        Ok(Some(text))
    }

    pub fn is_hidden(&self, id: u32) -> bool {
        self.hidden.contains(&(self.level, id))
    }

    pub fn set_hidden(&mut self, id: u32, hidden: bool) {
        let changed = if hidden { self.hidden.insert((self.level, id)) } else { self.hidden.remove(&(self.level, id)) };
        if changed {
            self.display_generation += 1;
        }
    }

    pub fn set_highlight(&mut self, on: bool) {
        if self.highlight != on {
            self.highlight = on;
            self.display_generation += 1;
        }
    }

    pub fn set_level(&mut self, level: MaskLevel) {
        if self.levels.contains(&level) && self.level != level {
            self.level = level;
            self.display_generation += 1;
        }
    }

    /// The objects at the current level: id, size, how much of it is selected, visibility.
    pub fn objects(&mut self) -> Vec<ObjectRow> {
        let selection = self.selection.clone();
        let level = self.level;
        let hidden: BTreeSet<u32> = self.hidden.iter().filter(|(l, _)| *l == level).map(|(_, i)| *i).collect();
        let Some(ids) = self.ids() else { return Vec::new() };
        let mut counts: BTreeMap<u32, (usize, usize)> = BTreeMap::new();
        for (g, &id) in ids.iter().enumerate() {
            if id == NO_ID {
                continue;
            }
            let e = counts.entry(id).or_default();
            e.0 += 1;
            if selection.contains(g) {
                e.1 += 1;
            }
        }
        counts.into_iter().map(|(id, (count, selected))| ObjectRow { id, count, selected, hidden: hidden.contains(&id) }).collect()
    }

    /// The names and visibility, for the next editor (see [`ObjectLabels`]).
    pub fn labels(&self) -> ObjectLabels {
        ObjectLabels { names: self.names.clone(), hidden: self.hidden.clone() }
    }

    pub fn set_labels(&mut self, labels: ObjectLabels) {
        if labels.hidden != self.hidden {
            self.display_generation += 1;
        }
        self.names = labels.names;
        self.hidden = labels.hidden;
    }

    pub fn name(&self, id: u32) -> String {
        self.names.get(&(self.level, id)).cloned().unwrap_or_else(|| format!("object {id}"))
    }

    /// The selection tint: one bit per Gaussian (the viewport tints the pixels each selected
    /// Gaussian dominates). `None` when nothing is tinted.
    pub fn selection_bits(&self) -> Option<Vec<u32>> {
        if !self.highlight || self.selection.is_empty() {
            return None;
        }
        let mut bits = vec![0u32; self.cloud().len().div_ceil(32)];
        for &g in self.selection.indices() {
            bits[g / 32] |= 1 << (g % 32);
        }
        Some(bits)
    }

    /// The display colour and opacity: selected Gaussians tinted, hidden objects transparent.
    /// `None` when nothing changes the model's own look. (The viewport shows a new selection at
    /// once from `selection_bits`, then renders this for the exact look.)
    pub fn overlay(&mut self) -> Option<Overlay> {
        let tint = self.highlight && !self.selection.is_empty();
        let hidden: Vec<(MaskLevel, u32)> = self.hidden.iter().copied().collect();
        if !tint && hidden.is_empty() {
            return None;
        }
        let mut sh_dc = self.flat.groups[4].clone();
        let mut opacity = self.flat.groups[3].clone();
        if tint {
            for &g in self.selection.indices() {
                for c in 0..3 {
                    let colour = 0.5 + SH_C0 * sh_dc[g * 3 + c];
                    let mixed = 0.35 * colour + 0.65 * HIGHLIGHT[c];
                    sh_dc[g * 3 + c] = (mixed - 0.5) / SH_C0;
                }
            }
        }
        for (level, id) in hidden {
            if let Some(ids) = crate::edit::instance_ids(self.cloud(), level) {
                for (g, &i) in ids.iter().enumerate() {
                    if i == id {
                        opacity[g] = HIDDEN_LOGIT;
                    }
                }
            }
        }
        Some(Overlay { sh_dc, opacity, tinted: tint })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::training_thread::SegmentationSnapshot;

    fn editor() -> Editor {
        let (cloud, codebook) = crate::app::synthetic::segmented_tiles(3, 10);
        editor_of(&cloud, codebook)
    }

    fn editor_of(cloud: &GaussianCloud, codebook: Vec<f32>) -> Editor {
        let ids = crate::edit::instance_ids(cloud, MaskLevel::Object).unwrap();
        let snapshot = Snapshot {
            iteration: 0,
            params: Arc::new(FlatParams::from_cloud(cloud)),
            sh_degree: 0,
            background: [0.0; 3],
            segmentation: Some(Arc::new(SegmentationSnapshot { levels: vec![MaskLevel::Object], codebooks: vec![crate::segment::InferenceCodebook::new(codebook)], ids: vec![ids] })),
        };
        Editor::new(&snapshot)
    }

    fn pick(k: usize, alpha: f32) -> Picked {
        let mut features = vec![0.0; 16];
        features[k] = 0.7 * alpha;
        Picked { ticket: 1, features, alpha }
    }

    #[test]
    fn clicks_select_add_and_remove_objects_and_undo_walks_back() {
        let mut e = editor();
        assert_eq!(e.id_of_feature(&pick(2, 1.0).features), Some(2));
        e.click(&pick(1, 0.9), ClickMode::Replace);
        assert_eq!(e.selection.indices(), (10..20).collect::<Vec<_>>());
        e.click(&pick(2, 0.9), ClickMode::Add);
        assert_eq!(e.selection.len(), 20);
        e.click(&pick(1, 0.9), ClickMode::Remove);
        assert_eq!(e.selection.indices(), (20..30).collect::<Vec<_>>());
        // A faint pixel is background: a plain click there clears, a shift-click keeps.
        e.click(&pick(0, 0.1), ClickMode::Add);
        assert_eq!(e.selection.len(), 10);
        e.undo().unwrap();
        assert_eq!(e.selection.len(), 20);
        e.redo().unwrap();
        assert_eq!(e.selection.len(), 10);
        e.click(&pick(0, 0.1), ClickMode::Replace);
        assert!(e.selection.is_empty());
    }

    #[test]
    fn dropping_strays_is_an_undoable_selection_change() {
        let (mut cloud, codebook) = crate::app::synthetic::segmented_tiles(1, 300);
        for g in [7, 70, 170] {
            cloud.means[g] = [100.0 + g as f32, -50.0, 0.5];
        }
        let mut e = editor_of(&cloud, codebook);
        assert!(e.drop_strays().is_err(), "nothing selected: nothing to clean up");
        e.select_all();
        assert_eq!(e.drop_strays(), Ok(3));
        assert_eq!(e.selection.len(), 297);
        assert!(![7, 70, 170].iter().any(|&g| e.selection.contains(g)));
        e.undo().unwrap();
        assert_eq!(e.selection.len(), 300);
    }

    #[test]
    fn the_gizmo_box_ignores_a_few_stray_gaussians() {
        // Object 0 is a tile in [0, 1]² (300 Gaussians); one of them strays far away.
        let (mut cloud, codebook) = crate::app::synthetic::segmented_tiles(1, 300);
        cloud.means[7] = [100.0, -50.0, 0.5];
        let mut e = editor_of(&cloud, codebook);
        e.select_all();
        let (pivot, lo, hi) = e.selection_box().unwrap();
        assert!(lo.x >= 0.0 && hi.x <= 1.0 && lo.y >= 0.0 && hi.y <= 1.0, "{lo} {hi}");
        assert!(hi.x - lo.x > 0.9 && hi.y - lo.y > 0.9, "the box still spans the tile: {lo} {hi}");
        // The pivot is still the centroid of every selected Gaussian.
        assert!(pivot.x > 0.6, "{pivot}");
    }

    #[test]
    fn edits_undo_with_their_selection_and_the_overlay_tints_and_hides() {
        let mut e = editor();
        assert!(e.overlay().is_none() && e.selection_bits().is_none(), "nothing to change");
        let zero = e.select_ids(0);
        e.set_selection(zero);
        let o = e.overlay().unwrap();
        assert!(o.tinted);
        assert_ne!(o.sh_dc[..3], e.flat().groups[4][..3], "selected: tinted");
        assert_eq!(o.sh_dc[30..], e.flat().groups[4][30..], "others untouched");
        let bits = e.selection_bits().unwrap();
        assert_eq!(bits.len(), 1);
        assert_eq!(bits[0], (0..30).filter(|g| e.selection.indices().contains(g)).map(|g| 1u32 << g).sum::<u32>());
        assert_eq!(bits[0].count_ones(), 10, "selected: tinted, others not");
        e.set_highlight(false);
        assert!(e.selection_bits().is_none());
        e.set_highlight(true);
        e.paste().unwrap();
        assert_eq!((e.cloud().len(), e.selection.indices()), (40, (30..40).collect::<Vec<_>>().as_slice()));
        assert!(e.is_dirty());
        e.undo().unwrap();
        assert_eq!((e.cloud().len(), e.selection.len()), (30, 10));
        e.delete().unwrap();
        assert_eq!(e.cloud().len(), 20);
        assert!(e.select_ids(0).is_empty());
        e.set_hidden(1, true);
        let o = e.overlay().unwrap();
        assert!(o.opacity[..10].iter().all(|&l| l == HIDDEN_LOGIT) && o.opacity[10..].iter().all(|&l| l > 0.0));
        assert_eq!(e.objects().iter().map(|r| (r.id, r.count, r.hidden)).collect::<Vec<_>>(), vec![(1, 10, true), (2, 10, false)]);
        assert!(e.delete().is_err(), "nothing selected after a delete");
    }
}
