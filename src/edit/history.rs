//! Undo/redo: the base cloud plus the list of edits applied to it.
//!
//! Edits are stored, not snapshots: a scene has millions of Gaussians and a selection is far
//! smaller than a copy. Undo replays the remaining edits from the base (every edit is a pure
//! function of the cloud before it, so the replay reproduces the same cloud).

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
    /// Move Gaussians in place (e.g. a pasted set being positioned).
    Transform { selection: Selection, transform: RigidTransform },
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
            Edit::Transform { selection, transform } => Ok((ops::transform(cloud, selection, transform)?, selection.clone())),
        }
    }

    /// A short description for an undo menu.
    pub fn label(&self) -> String {
        match self {
            Edit::Delete(s) => format!("delete {} Gaussians", s.len()),
            Edit::Isolate(s) => format!("isolate {} Gaussians", s.len()),
            Edit::Paste { selection, .. } => format!("paste {} Gaussians", selection.len()),
            Edit::Transform { selection, .. } => format!("move {} Gaussians", selection.len()),
        }
    }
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
}

impl EditHistory {
    pub fn new(base: GaussianCloud) -> EditHistory {
        EditHistory { current: base.clone(), base, edits: Vec::new(), applied: 0, saved_at: Some(0) }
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
        if self.saved_at.is_some_and(|s| s > self.applied) {
            // The saved state was in the dropped redo list: it can no longer be reached.
            self.saved_at = None;
        }
        self.edits.push(edit);
        self.applied += 1;
        self.current = cloud;
        Ok(selected)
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
        self.current = replay(&self.base, &self.edits[..self.applied - 1])?;
        self.applied -= 1;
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
