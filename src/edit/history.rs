//! Undo/redo: the base cloud plus the list of edits applied to it.
//!
//! Edits are stored, not snapshots: a scene has millions of Gaussians and a selection is far
//! smaller than a copy. Undo replays the remaining edits (every edit is a pure function of the
//! cloud before it, so the replay reproduces the same cloud) from the latest checkpoint before
//! the target: a copy of the cloud kept every [`CHECKPOINT_EVERY`] edits, the last
//! [`MAX_CHECKPOINTS`] of them within [`CHECKPOINT_BYTES`], so undoing recent edits replays a
//! few edits, not all of them.

use super::ops::{self, RigidTransform};
use super::{EditError, Selection};
use crate::model::GaussianCloud;

/// One edit, with indices into the cloud as it was just before the edit.
#[derive(Clone, Debug, PartialEq)]
pub enum Edit {
    Delete(Selection),
    /// Keep only the selection.
    Isolate(Selection),
    /// Append a transformed copy of the selection.
    Paste { selection: Selection, transform: RigidTransform },
    /// Append a transformed copy of Gaussians copied earlier (the viewer's clipboard, which
    /// outlives the edits made after the copy).
    PasteCopy { copy: std::sync::Arc<GaussianCloud>, transform: RigidTransform },
    /// Move Gaussians in place (e.g. a pasted set being positioned).
    Transform { selection: Selection, transform: RigidTransform },
    /// Give the selection another colour, keeping its shading ([`ops::recolour`]).
    Recolour { selection: Selection, rgb: [f32; 3] },
}

impl Edit {
    /// The cloud after the edit, and the Gaussians the edit leaves "selected" (the pasted copy,
    /// the moved set; nothing after a delete, everything after an isolate).
    pub fn apply(&self, cloud: &GaussianCloud) -> Result<(GaussianCloud, Selection), EditError> {
        match self {
            Edit::Delete(sel) => Ok((ops::delete(cloud, sel)?, Selection::none())),
            Edit::Isolate(sel) => {
                let out = ops::isolate(cloud, sel)?;
                let all = Selection::all(out.len());
                Ok((out, all))
            }
            Edit::Paste { selection, transform } => ops::paste(cloud, selection, transform),
            Edit::PasteCopy { copy, transform } => ops::paste_copy(cloud, copy, transform),
            Edit::Transform { selection, transform } => Ok((ops::transform(cloud, selection, transform)?, selection.clone())),
            Edit::Recolour { selection, rgb } => Ok((ops::recolour(cloud, selection, *rgb)?, selection.clone())),
        }
    }

    /// A short description for an undo menu.
    pub fn label(&self) -> String {
        match self {
            Edit::Delete(s) => format!("delete {} Gaussians", s.len()),
            Edit::Isolate(s) => format!("isolate {} Gaussians", s.len()),
            Edit::Paste { selection, .. } => format!("paste {} Gaussians", selection.len()),
            Edit::PasteCopy { copy, .. } => format!("paste {} Gaussians", copy.len()),
            Edit::Transform { selection, .. } => format!("move {} Gaussians", selection.len()),
            Edit::Recolour { selection, .. } => format!("recolour {} Gaussians", selection.len()),
        }
    }
}

/// A checkpoint is kept after every this many applied edits.
pub const CHECKPOINT_EVERY: usize = 4;
/// At most this many checkpoints (each a full copy of the cloud) are kept; older ones go.
pub const MAX_CHECKPOINTS: usize = 3;
/// ... and no more than this much memory in all (a 3M-Gaussian scene is about 1 GB a copy).
pub const CHECKPOINT_BYTES: usize = 2 << 30;

/// Memory held by a cloud's arrays.
fn cloud_bytes(c: &GaussianCloud) -> usize {
    let f = std::mem::size_of::<f32>();
    f * (10 * c.len() + c.opacity_logits.len() + c.sh.len() + c.extra.len()) + c.passthrough.iter().map(|p| p.data.len()).sum::<usize>()
}

#[derive(Clone, Debug)]
pub struct EditHistory {
    base: GaussianCloud,
    edits: Vec<Edit>,
    /// How many of `edits` are applied; the rest can be redone.
    applied: usize,
    current: GaussianCloud,
    /// `applied` when the scene was last saved (`Some(0)` for a fresh history).
    saved_at: Option<usize>,
    /// (number of applied edits, the cloud after them), oldest first.
    checkpoints: Vec<(usize, GaussianCloud)>,
    /// How many edits the last undo replayed.
    last_replay: usize,
}

impl EditHistory {
    pub fn new(base: GaussianCloud) -> EditHistory {
        EditHistory { current: base.clone(), base, edits: Vec::new(), applied: 0, saved_at: Some(0), checkpoints: Vec::new(), last_replay: 0 }
    }

    pub fn base(&self) -> &GaussianCloud {
        &self.base
    }

    pub fn current(&self) -> &GaussianCloud {
        &self.current
    }

    /// Applies an edit to the current cloud and drops the redo list. A failing edit changes
    /// nothing. Returns the selection the edit leaves (see [`Edit::apply`]).
    pub fn apply(&mut self, edit: Edit) -> Result<Selection, EditError> {
        let (cloud, selected) = edit.apply(&self.current)?;
        self.edits.truncate(self.applied);
        // Checkpoints past this point belong to the dropped redo list.
        self.checkpoints.retain(|(n, _)| *n <= self.applied);
        if self.saved_at.is_some_and(|s| s > self.applied) {
            // The saved state was in the dropped redo list: it can no longer be reached.
            self.saved_at = None;
        }
        self.edits.push(edit);
        self.applied += 1;
        self.current = cloud;
        self.checkpoint();
        Ok(selected)
    }

    fn checkpoint(&mut self) {
        if self.applied.is_multiple_of(CHECKPOINT_EVERY) && !self.checkpoints.iter().any(|(n, _)| *n == self.applied) {
            self.checkpoints.push((self.applied, self.current.clone()));
            while self.checkpoints.len() > MAX_CHECKPOINTS || self.checkpoints.iter().map(|(_, c)| cloud_bytes(c)).sum::<usize>() > CHECKPOINT_BYTES {
                self.checkpoints.remove(0);
            }
        }
    }

    /// How many edits the last undo had to replay (at most `CHECKPOINT_EVERY - 1` within the
    /// kept checkpoints).
    pub fn last_replay(&self) -> usize {
        self.last_replay
    }

    pub fn can_undo(&self) -> bool {
        self.applied > 0
    }

    pub fn can_redo(&self) -> bool {
        self.applied < self.edits.len()
    }

    /// Undoes the last edit; `Ok(false)` when there is nothing to undo.
    pub fn undo(&mut self) -> Result<bool, EditError> {
        if !self.can_undo() {
            return Ok(false);
        }
        let target = self.applied - 1;
        let (from, cloud) = self.checkpoints.iter().rev().find(|(n, _)| *n <= target).map_or((0, &self.base), |(n, c)| (*n, c));
        self.current = replay(cloud, &self.edits[from..target])?;
        self.last_replay = target - from;
        self.applied = target;
        Ok(true)
    }

    /// Redoes the next edit; `Ok(false)` when there is nothing to redo.
    pub fn redo(&mut self) -> Result<bool, EditError> {
        if !self.can_redo() {
            return Ok(false);
        }
        let (cloud, _) = self.edits[self.applied].apply(&self.current)?;
        self.current = cloud;
        self.applied += 1;
        self.checkpoint();
        Ok(true)
    }

    /// The applied edits, oldest first.
    pub fn applied(&self) -> &[Edit] {
        &self.edits[..self.applied]
    }

    /// The undone edits that [`redo`](Self::redo) would reapply, next first.
    pub fn redoable(&self) -> &[Edit] {
        &self.edits[self.applied..]
    }

    /// Whether the current cloud differs from the last saved (or loaded) one.
    pub fn is_dirty(&self) -> bool {
        self.saved_at != Some(self.applied)
    }

    pub fn mark_saved(&mut self) {
        self.saved_at = Some(self.applied);
    }
}

fn replay(base: &GaussianCloud, edits: &[Edit]) -> Result<GaussianCloud, EditError> {
    let mut cloud = base.clone();
    for e in edits {
        cloud = e.apply(&cloud)?.0;
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edit::selection::tests::cloud_with_ids;
    use glam::{Quat, Vec3};

    #[test]
    fn undo_and_redo_walk_the_edits() {
        let base = cloud_with_ids(&[1, 2, 3, 4, 5]);
        let mut h = EditHistory::new(base.clone());
        assert!(!h.is_dirty() && !h.can_undo() && !h.can_redo());
        assert!(!h.undo().unwrap());

        let pasted = h
            .apply(Edit::Paste { selection: Selection::from_indices([0, 1]), transform: RigidTransform::from_translation(Vec3::Z) })
            .unwrap();
        assert_eq!(pasted, Selection::range(5, 7));
        let after_paste = h.current().clone();
        assert_eq!(after_paste.len(), 7);
        h.apply(Edit::Transform { selection: pasted.clone(), transform: RigidTransform::new(Vec3::X, Quat::from_rotation_z(0.5), 1.5) })
            .unwrap();
        let after_move = h.current().clone();
        h.apply(Edit::Delete(Selection::from_indices([2]))).unwrap();
        assert_eq!(h.current().len(), 6);
        assert!(h.is_dirty());
        assert_eq!(h.applied().len(), 3);

        assert!(h.undo().unwrap());
        assert_eq!(h.current(), &after_move);
        assert!(h.undo().unwrap());
        assert_eq!(h.current(), &after_paste);
        assert!(h.redo().unwrap());
        assert_eq!(h.current(), &after_move);
        assert!(h.undo().unwrap() && h.undo().unwrap());
        assert_eq!(h.current(), &base);
        assert!(!h.is_dirty(), "back at the loaded state");
        assert!(!h.undo().unwrap());
        assert_eq!(h.redoable().len(), 3);

        // A new edit drops the redo list.
        h.apply(Edit::Isolate(Selection::from_indices([4]))).unwrap();
        assert!(!h.can_redo());
        assert_eq!(h.current().means, vec![[4.0, 0.0, 0.0]]);
        h.mark_saved();
        assert!(!h.is_dirty());
        h.undo().unwrap();
        assert!(h.is_dirty());
    }

    #[test]
    fn undo_replays_from_the_nearest_checkpoint_and_matches_every_state() {
        let mut h = EditHistory::new(cloud_with_ids(&[1, 2, 3, 4, 5, 6]));
        let mut states = vec![h.current().clone()];
        for k in 0..14 {
            let edit = match k % 4 {
                0 => Edit::Paste { selection: Selection::from_indices([k % 5]), transform: RigidTransform::from_translation(Vec3::Z * k as f32) },
                1 => Edit::Transform { selection: Selection::from_indices([0, 2]), transform: RigidTransform::from_translation(Vec3::X) },
                2 => Edit::Delete(Selection::from_indices([1])),
                _ => Edit::Recolour { selection: Selection::from_indices([0, 3]), rgb: [0.1 * k as f32 / 14.0, 0.5, 0.9] },
            };
            h.apply(edit).unwrap();
            states.push(h.current().clone());
        }
        assert_eq!(h.checkpoints.iter().map(|(n, _)| *n).collect::<Vec<_>>(), vec![4, 8, 12], "every 4th edit, the last 3");
        // Back through all 14: each state reproduced; within the checkpoints a short replay.
        for k in (0..14).rev() {
            assert!(h.undo().unwrap());
            assert_eq!(h.current(), &states[k], "state after {k} edits");
            if k >= 4 {
                assert!(h.last_replay() < CHECKPOINT_EVERY, "undo to {k} replayed {} edits", h.last_replay());
            }
        }
        // Redo re-creates checkpoints; a new edit after undoing drops those past it.
        for k in 1..=9 {
            assert!(h.redo().unwrap());
            assert_eq!(h.current(), &states[k]);
        }
        h.undo().unwrap();
        h.undo().unwrap();
        h.apply(Edit::Delete(Selection::from_indices([0]))).unwrap();
        assert!(h.checkpoints.iter().all(|(n, _)| *n <= 8), "{:?}", h.checkpoints.iter().map(|(n, _)| *n).collect::<Vec<_>>());
        let after = h.current().clone();
        h.undo().unwrap();
        assert_eq!(h.current(), &states[7]);
        h.redo().unwrap();
        assert_eq!(h.current(), &after);
    }

    #[test]
    fn a_failing_edit_changes_nothing() {
        let mut h = EditHistory::new(cloud_with_ids(&[1, 2]));
        h.apply(Edit::Delete(Selection::from_indices([0]))).unwrap();
        assert!(h.apply(Edit::Delete(Selection::from_indices([5]))).is_err());
        assert_eq!(h.applied().len(), 1);
        assert_eq!(h.current().len(), 1);
    }

    #[test]
    fn saved_state_dropped_from_the_redo_list_stays_dirty() {
        let mut h = EditHistory::new(cloud_with_ids(&[1, 2, 3]));
        h.apply(Edit::Delete(Selection::from_indices([0]))).unwrap();
        h.mark_saved();
        h.undo().unwrap();
        h.apply(Edit::Delete(Selection::from_indices([1]))).unwrap();
        assert!(h.is_dirty());
        h.undo().unwrap();
        assert!(h.is_dirty(), "the base is not what was saved");
    }
}
