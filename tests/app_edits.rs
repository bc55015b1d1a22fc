//! The viewer-editor's edits against what a user does with them (offscreen harness): edits and
//! training (made just after Resume, before Start, then saved), the order of clicks and queued
//! edits, the clipboard, hidden objects, exports and closing, models without features.

#![cfg(feature = "gui")]

mod common;

use common::app::*;

use std::path::PathBuf;
use std::time::Duration;

use eframe::egui;
use unilift::app::editor::ClickMode;
use unilift::app::offscreen::Harness;
use unilift::app::training_thread::{Command, RunState, Source};
use unilift::app::window::{AppOptions, EditAction, ExportKind};
use unilift::cli::render::Mode;

fn options(iterations: u32) -> AppOptions {
    let mut o = AppOptions { eval_every: 0, max_side: 96, ..AppOptions::default() };
    o.config.iterations = iterations;
    o
}

fn start_then_pause_for_editing(h: &mut Harness, scene: PathBuf) {
    let source = h.app.scene_source(scene);
    h.app.open(source);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Ready)));
    h.app.send(Command::Start);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() >= 2)));
    h.app.send(Command::Pause);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused && s.editor.is_some())), "{:?}", state(h));
}

// ---------------------------------------------------------------------------------------------
// Background edits and the order of commands

/// Delete runs on the helper thread, Undo waits behind it; an export asked for after both must
/// write the model after both (the user's order: delete, undo, export).
#[test]
fn export_waits_for_queued_edits_too() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("queued-export");
    let (mut h, cloud) = open_cubes(gpu, &dir, AppOptions { background_edits_from: 0, ..options(10) });
    let n = cloud.len();
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    let session = h.app.session.as_mut().unwrap();
    assert_eq!(session.edit(EditAction::Delete).unwrap(), "delete…");
    assert!(session.edit(EditAction::Undo).unwrap().starts_with("waiting for the delete"));
    let out = dir.join("after-delete-and-undo.ply");
    h.app.export(ExportKind::Scene, out.clone());
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting() && app.session.as_ref().is_some_and(|s| s.busy_with().is_none())));
    h.run_until(Duration::from_secs(2), TICK, |_| false);
    assert_eq!(editor_len(&h), n, "the undo ran in the end");
    assert_eq!(unilift::model::ply::read_ply(&out).unwrap().len(), n, "the export wrote the model before the queued undo");
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------------
// Copy / paste

/// Copy object 0, then move object 1 (any edit that changes the cloud), then paste: the paste
/// must be a copy of object 0 (what was copied), not of whatever is selected now.
#[test]
fn clipboard_survives_an_unrelated_edit() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("clipboard-move");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    let n = cloud.len();
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Copy);
    assert!(h.app.status.0.contains("copied 216"), "{:?}", h.app.status);
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    editor_mut(&mut h).gizmo.translation = [0.0, 0.0, 0.5];
    h.app.edit_with_status(EditAction::Transform);
    editor_mut(&mut h).gizmo = Default::default();
    h.app.edit_with_status(EditAction::Paste);
    assert_eq!(editor_len(&h), n + 216, "{:?}", h.app.status);
    let ids = ids_of(editor(&h).cloud());
    let pasted: Vec<u32> = selected(&h).iter().map(|&g| ids[g]).collect();
    assert!(pasted.iter().all(|&i| i == 0), "pasted object ids {:?}, but object 0 was copied", pasted.iter().collect::<std::collections::BTreeSet<_>>());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Copy object 0, delete object 1, paste: the copied object is pasted (not "nothing to paste").
#[test]
fn paste_after_copy_then_delete_of_another_object() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("clipboard-delete");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    let n = cloud.len();
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Copy);
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Delete);
    assert_eq!(editor_len(&h), n - 216);
    h.app.edit_with_status(EditAction::Paste);
    assert!(!h.app.status.1, "paste after copy failed: {:?}", h.app.status);
    assert_eq!(editor_len(&h), n, "{:?}", h.app.status);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Paste with nothing copied and nothing selected: an error that says what to do, no change.
#[test]
fn paste_with_nothing_copied() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("paste-nothing");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    h.app.edit_with_status(EditAction::Paste);
    assert!(h.app.status.1 && h.app.status.0.contains("nothing to paste"), "{:?}", h.app.status);
    assert_eq!(editor_len(&h), cloud.len());
    assert!(!editor(&h).can_undo());
    let _ = std::fs::remove_dir_all(&dir);
}

/// After "Move selection" the pending gizmo offset has been applied: it must not stay pending
/// (else the outline shows the selection moved twice, and a second Move doubles the offset).
#[test]
fn gizmo_resets_after_move() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("gizmo-reset");
    let (mut h, _) = open_cubes(gpu, &dir, options(10));
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    editor_mut(&mut h).gizmo.translation = [0.0, 0.0, 0.5];
    h.app.edit_with_status(EditAction::Transform);
    assert_eq!(editor(&h).gizmo.translation, [0.0; 3], "the applied offset is still pending after Move selection");
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------------
// Undo / redo

fn means_of(h: &Harness) -> Vec<[f32; 3]> {
    editor(h).cloud().means.clone()
}

/// Every edit kind, undone back past the start and redone; a new edit clears redo; undo after
/// an export makes the scene unsaved again.
#[test]
fn undo_redo_chain_over_every_edit_kind() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("undo-chain");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    let n = cloud.len();
    let mut states = vec![means_of(&h)];
    // paste object 0 moved up
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Copy);
    editor_mut(&mut h).gizmo.translation = [0.0, 0.0, 2.0];
    h.app.edit_with_status(EditAction::Paste);
    editor_mut(&mut h).gizmo = Default::default();
    assert_eq!(editor_len(&h), n + 216, "{:?}", h.app.status);
    states.push(means_of(&h));
    // place the pasted copy on the surface below it
    h.app.edit_with_status(EditAction::PlaceOnSurface);
    assert!(!h.app.status.1, "{:?}", h.app.status);
    states.push(means_of(&h));
    // rotate + scale object 2
    h.app.edit_with_status(EditAction::SelectObject(2, ClickMode::Replace));
    editor_mut(&mut h).gizmo.rotation_deg = [0.0, 0.0, 45.0];
    editor_mut(&mut h).gizmo.scale = 0.5;
    h.app.edit_with_status(EditAction::Transform);
    editor_mut(&mut h).gizmo = Default::default();
    states.push(means_of(&h));
    // recolour, delete object 1, isolate object 2
    h.app.edit_with_status(EditAction::Recolour);
    states.push(means_of(&h));
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Delete);
    assert_eq!(editor_len(&h), n);
    states.push(means_of(&h));
    h.app.edit_with_status(EditAction::SelectObject(2, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Isolate);
    assert_eq!(editor_len(&h), 216);
    states.push(means_of(&h));
    h.settle(TIMEOUT);
    assert_eq!(h.app.viewport_info().unwrap().num_gaussians, 216);

    // Undo everything (selection steps included) and past the start.
    let mut guard = 0;
    while editor(&h).can_undo() {
        h.app.edit_with_status(EditAction::Undo);
        assert!(!h.app.status.1, "{:?}", h.app.status);
        guard += 1;
        assert!(guard < 100);
    }
    assert_eq!(means_of(&h), states[0]);
    assert!(!editor(&h).is_dirty(), "back at the loaded model");
    h.app.edit_with_status(EditAction::Undo);
    assert_eq!(h.app.status.0, "nothing to undo");
    h.settle(TIMEOUT);
    assert_eq!(h.app.viewport_info().unwrap().num_gaussians, n);
    // Redo all of it.
    while editor(&h).can_redo() {
        h.app.edit_with_status(EditAction::Redo);
        assert!(!h.app.status.1, "{:?}", h.app.status);
    }
    assert_eq!(means_of(&h), *states.last().unwrap());
    // Undo twice (isolate, its selection), a new selection clears the redo list.
    h.app.edit_with_status(EditAction::Undo);
    h.app.edit_with_status(EditAction::Undo);
    assert_eq!(means_of(&h), states[5]);
    h.app.edit_with_status(EditAction::SelectAll);
    assert!(!editor(&h).can_redo());
    h.app.edit_with_status(EditAction::Redo);
    assert_eq!(h.app.status.0, "nothing to redo");
    assert_eq!(means_of(&h), states[5]);
    // Export, then undo: unsaved again; redo back to the exported state: saved.
    let out = dir.join("saved.ply");
    h.app.export(ExportKind::Scene, out.clone());
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()));
    assert!(!h.app.session.as_ref().unwrap().has_unsaved_work(), "{:?}", h.app.status);
    h.app.edit_with_status(EditAction::Undo); // the select-all
    h.app.edit_with_status(EditAction::Undo); // the delete
    assert!(h.app.session.as_ref().unwrap().has_unsaved_work());
    h.app.edit_with_status(EditAction::Redo);
    assert!(!h.app.session.as_ref().unwrap().has_unsaved_work());
    assert_eq!(unilift::model::ply::read_ply(&out).unwrap().means, means_of(&h));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Typing an object name is work the user would lose: closing (or opening something else)
/// without having saved the names must ask.
#[test]
fn renaming_an_object_counts_as_unsaved_work() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("rename-unsaved");
    let (mut h, _) = open_cubes(gpu, &dir, options(10));
    assert!(!h.app.session.as_ref().unwrap().has_unsaved_work());
    let e = editor_mut(&mut h);
    e.names.insert((e.level, 1), "chair".into());
    assert!(h.app.session.as_ref().unwrap().has_unsaved_work(), "a typed object name is not unsaved work: closing loses it without asking");
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------------
// Selection

/// Select all / invert with an object hidden: the hidden object's Gaussians are not selected
/// (a Delete afterwards must not remove what the user cannot see).
#[test]
fn select_all_and_invert_skip_hidden_objects() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("hidden-select");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    let ids = ids_of(&cloud);
    editor_mut(&mut h).set_hidden(2, true);
    h.app.edit_with_status(EditAction::SelectAll);
    let hidden_selected = selected(&h).iter().filter(|&&g| ids[g] == 2).count();
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Invert);
    let hidden_inverted = selected(&h).iter().filter(|&&g| ids[g] == 2).count();
    assert_eq!((hidden_selected, hidden_inverted), (0, 0), "hidden object 2 selected by select all / invert");
    let _ = std::fs::remove_dir_all(&dir);
}

/// After a delete, the object list and clicks work on the new indices (no stale selection).
#[test]
fn object_list_and_selection_after_delete() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("after-delete");
    let (mut h, _) = open_cubes(gpu, &dir, options(10));
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Delete);
    assert!(selected(&h).is_empty());
    let rows = editor_mut(&mut h).objects();
    assert_eq!(rows.iter().map(|r| (r.id, r.count, r.selected)).collect::<Vec<_>>(), vec![(1, 216, 0), (2, 216, 0)]);
    h.app.edit_with_status(EditAction::SelectObject(2, ClickMode::Replace));
    assert_eq!(selected(&h), (216..432).collect::<Vec<_>>());
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Add));
    assert_eq!(selected(&h).len(), 216, "selecting a deleted object adds nothing");
    h.app.edit_with_status(EditAction::Invert);
    assert_eq!(selected(&h), (0..216).collect::<Vec<_>>());
    h.settle(TIMEOUT);
    assert_eq!(h.app.viewport_info().unwrap().error, None);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Select all, delete: an empty model; the viewport, object list, export and undo cope.
#[test]
fn delete_everything() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("delete-all");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    h.app.edit_with_status(EditAction::SelectAll);
    h.app.edit_with_status(EditAction::Delete);
    assert_eq!(editor_len(&h), 0, "{:?}", h.app.status);
    h.settle(TIMEOUT);
    let info = h.app.viewport_info().unwrap();
    let viewport_error = info.error.clone();
    // The viewport must not keep showing the deleted objects (the last good frame).
    let img = h.viewport_pixels().unwrap();
    let lit = img.pixels().filter(|p| p[0] as u32 + p[1] as u32 + p[2] as u32 > 30).count();
    h.render().unwrap();
    for a in [EditAction::SelectAll, EditAction::Invert, EditAction::GrowSimilar, EditAction::DropStrays, EditAction::Paste, EditAction::PlaceOnSurface] {
        h.app.edit_with_status(a);
    }
    assert!(editor_mut(&mut h).objects().is_empty());
    let out = dir.join("empty.ply");
    h.app.export(ExportKind::Scene, out.clone());
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()));
    h.step();
    // Whatever happens with the export, no crash; undo brings everything back.
    while editor(&h).can_undo() {
        h.app.edit_with_status(EditAction::Undo);
    }
    assert_eq!(editor_len(&h), cloud.len());
    h.settle(TIMEOUT);
    // An empty model is a legitimate result of an edit, not a viewport failure: no red error
    // (the status line shows the viewport error every frame, over the edit's own line).
    assert_eq!(lit, 0, "the viewport still shows the deleted model: {lit} lit pixels");
    assert_eq!(viewport_error, None, "deleting everything shows a viewport error");
    assert!(!h.app.status.1, "after undoing, the status line still shows {:?}", h.app.status);
    let _ = std::fs::remove_dir_all(&dir);
}

/// "Similar" grow with an empty selection, and a threshold of 0 and 1.
#[test]
fn grow_similar_edges() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("grow");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    h.app.edit_with_status(EditAction::GrowSimilar);
    assert!(selected(&h).is_empty(), "{:?}", h.app.status);
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    editor_mut(&mut h).similarity = 1.0;
    h.app.edit_with_status(EditAction::GrowSimilar);
    assert_eq!(selected(&h).len(), 216, "{:?}", h.app.status);
    editor_mut(&mut h).similarity = 0.0;
    h.app.edit_with_status(EditAction::GrowSimilar);
    // one-hot features: every other object has cosine 0 with object 1 (>= 0 passes)
    assert!(selected(&h).len() >= 216, "{:?}", h.app.status);
    let _ = cloud;
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------------
// Models without features or ids

/// The cube model without features and ids (a "clean" PLY): modes degrade to notes, clicks say
/// why nothing can be selected, edits of the whole model still work.
#[test]
fn model_without_features_degrades_gracefully() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("no-features");
    let (cloud, _) = unilift::app::synthetic::segmented_tiles(3, 216);
    let clean = dir.join("clean.ply");
    unilift::model::ply::write_ply(&clean, &unilift::edit::ops::strip_extensions(&cloud)).unwrap();
    let mut h = Harness::new(gpu, 1000, 600, options(10));
    open_model(&mut h, clean);
    for mode in [Mode::Ids, Mode::Pca, Mode::Uncertainty] {
        h.app.options.mode = mode;
        h.settle(TIMEOUT);
        let info = h.app.viewport_info().unwrap();
        assert_eq!(info.error, None, "{mode:?}");
        assert!(info.note.is_some(), "{mode:?}: no note says why the mode shows colour");
    }
    h.app.edit_with_status(EditAction::SelectAll);
    h.app.edit_with_status(EditAction::GrowSimilar);
    assert!(h.app.status.1, "grow without features is an error: {:?}", h.app.status);
    h.app.edit_with_status(EditAction::Invert);
    h.app.edit_with_status(EditAction::Invert);
    h.app.edit_with_status(EditAction::Isolate);
    assert_eq!(editor_len(&h), cloud.len());
    h.app.options.mode = Mode::Rgb;
    h.settle(TIMEOUT);
    let info = h.app.viewport_info().unwrap();
    h.app.session.as_mut().unwrap().click_pixel(info.width / 2, info.height / 2, ClickMode::Replace);
    assert!(h.run_until(SHORT, TICK, |app| !app.session.as_ref().unwrap().clicks_pending()));
    let status = h.app.status.0.clone();
    // The click landed on the model (the middle of the view shows a tile): "nothing under the
    // cursor" would be wrong; the status should say the model has no instance features.
    assert!(status.contains("feature") || status.contains("ids"), "click on a model without features: {status:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Instance ids without feature channels (another tool's export): the object list shows the
/// objects and selects them; a click says why it cannot select.
#[test]
fn model_with_ids_but_no_features_lists_its_objects() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("ids-no-features");
    let (cloud, _) = unilift::app::synthetic::segmented_tiles(3, 216);
    let mut plain = cloud.clone();
    plain.extra_channels = 0;
    plain.extra.clear();
    let path = dir.join("ids-only.ply");
    unilift::model::ply::write_ply(&path, &plain).unwrap();
    let mut h = Harness::new(gpu, 1000, 600, options(10));
    open_model(&mut h, path);
    let rows = editor_mut(&mut h).objects();
    assert_eq!(rows.iter().map(|r| (r.id, r.count)).collect::<Vec<_>>(), vec![(0, 216), (1, 216), (2, 216)]);
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    assert_eq!(selected(&h), (216..432).collect::<Vec<_>>());
    let info = h.app.viewport_info().unwrap();
    h.app.session.as_mut().unwrap().click_pixel(info.width / 2, info.height / 2, ClickMode::Replace);
    assert!(h.run_until(SHORT, TICK, |app| !app.session.as_ref().unwrap().clicks_pending()));
    assert!(h.app.status.0.contains("no features"), "{:?}", h.app.status);
    assert_eq!(selected(&h).len(), 216, "the refused click keeps the selection");
    // The ids view says it needs features, and nothing fails.
    h.app.options.mode = Mode::Ids;
    h.settle(TIMEOUT);
    let info = h.app.viewport_info().unwrap();
    assert!(info.error.is_none() && info.note.is_some(), "{info:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------------
// Export errors

#[test]
fn export_errors_say_what_went_wrong() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("export-errors");
    let (mut h, _) = open_cubes(gpu, &dir, options(10));
    // The selection alone with nothing selected.
    h.app.export(ExportKind::Selection, dir.join("sel.ply"));
    assert!(h.app.error_popup.as_deref().is_some_and(|e| e.contains("nothing selected")), "{:?}", h.app.error_popup);
    h.app.error_popup = None;
    // A folder that does not exist yet is made.
    let nested = dir.join("missing").join("x.ply");
    h.app.export(ExportKind::Scene, nested.clone());
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()));
    assert!(nested.is_file(), "{:?}", h.app.status);
    // An unwritable place: a path under a file, a place nobody may write.
    let blocker = dir.join("a-file");
    std::fs::write(&blocker, b"x").unwrap();
    for bad in [blocker.join("x.ply"), PathBuf::from("/proc/unilift-probe.ply")] {
        h.app.export(ExportKind::Scene, bad.clone());
        assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()));
        h.step();
        let popup = h.app.error_popup.clone();
        assert!(popup.as_deref().is_some_and(|e| e.contains("export failed") && e.contains(&bad.display().to_string())), "{}: {popup:?} {:?}", bad.display(), h.app.status);
        h.app.error_popup = None;
        assert!(!bad.exists());
    }
    // No extension / unknown extension.
    for odd in [dir.join("noext"), dir.join("x.obj")] {
        h.app.export(ExportKind::Scene, odd.clone());
        assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()));
        h.step();
        h.app.error_popup = None;
    }
    assert!(h.app.session.as_ref().unwrap().editor.is_some());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Copy-paste, then export the scene and the selection: counts and ids survive the file.
#[test]
fn paste_then_export_and_reimport() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("paste-export");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    let n = cloud.len();
    h.app.edit_with_status(EditAction::SelectObject(2, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Copy);
    editor_mut(&mut h).gizmo.translation = [3.0, 0.0, 0.0];
    h.app.edit_with_status(EditAction::Paste);
    let scene = dir.join("scene.ply");
    let part = dir.join("part.ply");
    let spz = dir.join("part.spz");
    h.app.export(ExportKind::Scene, scene.clone());
    h.app.export(ExportKind::Selection, part.clone());
    h.app.export(ExportKind::Selection, spz.clone());
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()));
    let back = unilift::model::ply::read_ply(&scene).unwrap();
    assert_eq!(back.len(), n + 216);
    assert_eq!(ids_of(&back).iter().filter(|&&i| i == 2).count(), 432);
    let p = unilift::model::ply::read_ply(&part).unwrap();
    assert_eq!((p.len(), ids_of(&p)), (216, vec![2; 216]));
    assert!((p.means[0][0] - cloud.means[432][0] - 3.0).abs() < 1e-4, "the exported selection is the moved copy");
    assert_eq!(unilift::model::read_model_file(&spz).map(|c| c.len()).unwrap_or(0), 216);
    // Reopen the scene: the editor has the pasted count.
    h.app.session.as_mut().unwrap().editor.as_mut().unwrap().mark_saved();
    open_model(&mut h, scene);
    assert_eq!(editor_len(&h), n + 216);
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------------
// Training and editing

/// An edit made right after Resume, before the UI has heard that training runs again (the
/// state shown lags the commands): it must not be silently dropped. Either training pauses for
/// it (as a click does) or it trains on with it.
#[test]
fn edit_just_after_resume_is_not_lost() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("edit-after-resume");
    let scene = tiny_scene(&dir);
    let mut o = AppOptions { autostart: false, ..options(100_000) };
    o.config.densify_until = 0;
    let mut h = Harness::new(gpu, 640, 480, o);
    start_then_pause_for_editing(&mut h, scene);
    let before = h.app.session.as_ref().unwrap().snapshot.as_ref().unwrap().params.count;
    h.app.send(Command::Resume);
    assert_eq!(state(&h), Some(RunState::Paused), "no frame in between: still shown paused");
    editor_mut(&mut h).set_selection(unilift::edit::selection::Selection::range(0, before / 10));
    h.app.edit_with_status(EditAction::Delete);
    assert_eq!(editor_len(&h), before - before / 10, "{:?}", h.app.status);
    // Let things run, then pause and look at the model.
    h.run_until(Duration::from_secs(5), TICK, |_| false);
    h.app.send(Command::Pause);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused && s.editor.is_some())));
    h.run_until(Duration::from_secs(1), TICK, |_| false);
    let count = editor_len(&h);
    assert_eq!(count, before - before / 10, "the delete made just after Resume was lost: {count} Gaussians (was {before})");
    let _ = std::fs::remove_dir_all(&dir);
}

/// "Save run…" while paused with edits: the saved run must hold the edited model (as Resume
/// trains on it), or the save must say it left them out.
#[test]
fn save_run_with_edits_saves_the_edits() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("save-run");
    let scene = tiny_scene(&dir);
    let mut o = AppOptions { autostart: false, ..options(100_000) };
    o.config.densify_until = 0;
    let mut h = Harness::new(gpu, 640, 480, o);
    start_then_pause_for_editing(&mut h, scene);
    let before = h.app.session.as_ref().unwrap().snapshot.as_ref().unwrap().params.count;
    editor_mut(&mut h).set_selection(unilift::edit::selection::Selection::range(0, before / 10));
    h.app.edit_with_status(EditAction::Delete);
    let edited = before - before / 10;
    let run = dir.join("run");
    h.app.send(Command::Save(run.clone()));
    assert!(h.run_until(TIMEOUT, TICK, |app| app.status.0.starts_with("saved") || app.status.1), "{:?}", h.app.status);
    let status = h.app.status.clone();
    let saved = unilift::model::ply::read_ply(&run.join("point_cloud.ply")).map(|c| c.len()).unwrap_or(0);
    let says = status.0.to_lowercase();
    assert!(saved == edited || says.contains("not saved") || says.contains("without the edits") || says.contains("left out"), "Save run wrote {saved} Gaussians (edited model: {edited}, unedited {before}); status {status:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Paste (more Gaussians) while paused, resume with densification on: training goes on with
/// the larger model, no crash.
#[test]
fn resume_after_paste_with_densification() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("paste-resume");
    let scene = tiny_scene(&dir);
    let mut o = AppOptions { autostart: false, ..options(100_000) };
    o.config.densify_from = 1;
    o.config.densify_interval = 2;
    o.config.densify_until = 100_000;
    let mut h = Harness::new(gpu, 640, 480, o);
    start_then_pause_for_editing(&mut h, scene);
    let before = h.app.session.as_ref().unwrap().snapshot.as_ref().unwrap().params.count;
    editor_mut(&mut h).set_selection(unilift::edit::selection::Selection::range(0, before / 4));
    h.app.edit_with_status(EditAction::Copy);
    editor_mut(&mut h).gizmo.translation = [0.05, 0.0, 0.0];
    h.app.edit_with_status(EditAction::Paste);
    assert_eq!(editor_len(&h), before + before / 4, "{:?}", h.app.status);
    let at = h.app.session.as_ref().unwrap().iteration();
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() >= at + 6 || s.state != RunState::Running && s.state != RunState::Paused)), "{:?} {:?}", state(&h), h.app.status);
    assert_eq!(state(&h), Some(RunState::Running), "{:?}", h.app.status);
    assert!(h.app.error_popup.is_none(), "{:?}", h.app.error_popup);
    h.app.send(Command::Pause);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused && s.editor.is_some())));
    let snap = h.app.session.as_ref().unwrap().snapshot.as_ref().unwrap();
    assert!(snap.params.groups.iter().all(|g| g.iter().all(|v| v.is_finite())));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Select all and delete while paused, then resume: an error, not a panic or a hang.
#[test]
fn resume_after_deleting_everything() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("delete-all-resume");
    let scene = tiny_scene(&dir);
    let mut h = Harness::new(gpu, 640, 480, AppOptions { autostart: false, ..options(100_000) });
    start_then_pause_for_editing(&mut h, scene);
    h.app.edit_with_status(EditAction::SelectAll);
    h.app.edit_with_status(EditAction::Delete);
    assert_eq!(editor_len(&h), 0);
    h.app.send(Command::Resume);
    h.run_until(Duration::from_secs(10), TICK, |app| app.error_popup.is_some());
    h.run_until(Duration::from_secs(3), TICK, |_| false);
    let popup = h.app.error_popup.clone().unwrap_or_default();
    assert!(!popup.is_empty(), "resuming an empty model says nothing: {:?} {:?}", state(&h), h.app.status);
    assert!(!popup.contains("densification"), "the error blames densification for the user's delete: {popup:?}");
    // The edit was refused: training must not go on from the model before the edit.
    let count = h.app.session.as_ref().unwrap().snapshot.as_ref().map(|s| s.params.count).unwrap_or(0);
    assert!(state(&h) != Some(RunState::Running), "training resumed on the unedited model ({count} Gaussians) after the edited one was refused");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A pick answered while a background edit runs, and an undo queued behind that edit: they are
/// applied in the order the user gave them (delete, undo, click), so the undo undoes the
/// delete, not the click.
#[test]
fn queued_undo_and_click_keep_their_order() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("queued-click");
    let (mut h, cloud) = open_cubes(gpu, &dir, AppOptions { background_edits_from: 0, ..options(10) });
    let n = cloud.len();
    let ids = ids_of(&cloud);
    h.app.session.as_mut().unwrap().side_tab = unilift::app::window::SideTab::Edit;
    h.app.options.mode = Mode::Ids;
    h.settle(TIMEOUT);
    let pixels = object_pixels(&h.viewport_pixels().unwrap(), 3);
    h.app.options.mode = Mode::Rgb;
    h.settle(TIMEOUT);
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    let session = h.app.session.as_mut().unwrap();
    assert_eq!(session.edit(EditAction::Delete).unwrap(), "delete…");
    assert!(session.edit(EditAction::Undo).unwrap().starts_with("waiting"));
    session.click_pixel(pixels[2].0, pixels[2].1, ClickMode::Replace);
    std::thread::sleep(Duration::from_millis(800));
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.busy_with().is_none() && !s.clicks_pending() && s.editor.is_some())));
    h.run_until(Duration::from_secs(1), TICK, |_| false);
    assert_eq!(editor_len(&h), n, "the queued undo did not undo the delete: {:?}", h.app.status);
    let want: Vec<usize> = (0..n).filter(|&g| ids[g] == 2).collect();
    assert_eq!(selected(&h), want, "object 2 (clicked last) is selected");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Ctrl+V in the window: egui-winit turns it into `Event::Paste(text)` only when the system
/// clipboard holds text, into `Event::PasteImage` when it holds an image, and into nothing when
/// it is empty (egui-winit 0.37 src/lib.rs:1136-1151); the app's Copy puts nothing on the
/// system clipboard. A paste of an image must paste the copied Gaussians all the same.
#[test]
fn ctrl_v_pastes_whatever_the_system_clipboard_holds() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("paste-image");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    h.step_with(vec![egui::Event::Copy]);
    assert!(h.app.status.0.contains("copied"), "{:?}", h.app.status);
    let image = egui::ColorImage::new([1, 1], vec![egui::Color32::WHITE]);
    h.step_with(vec![egui::Event::PasteImage(std::sync::Arc::new(image))]);
    assert_eq!(editor_len(&h), cloud.len() + 216, "Ctrl+V with an image on the system clipboard pasted nothing: {:?}", h.app.status);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The selection tint belongs to the editor: once Resume drops the editor, the live training
/// frames must show the model's own colours, not the last selection in orange.
#[test]
fn selection_tint_goes_when_training_resumes() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("tint-resume");
    let scene = tiny_scene(&dir);
    let mut o = AppOptions { autostart: false, ..options(100_000) };
    o.config.densify_until = 0;
    o.yield_training = false;
    let mut h = Harness::new(gpu, 1000, 600, o);
    start_then_pause_for_editing(&mut h, scene);
    // Orange-ness: mean red minus mean blue over the frame.
    let orange = |img: &image::RgbaImage| img.pixels().map(|p| p[0] as f64 - p[2] as f64).sum::<f64>() / img.pixels().len() as f64;
    h.settle(TIMEOUT);
    let plain = orange(&h.viewport_pixels().unwrap());
    h.app.edit_with_status(EditAction::SelectAll);
    h.settle(TIMEOUT);
    let tinted = orange(&h.viewport_pixels().unwrap());
    assert!(tinted > plain + 20.0, "select all tints the view: {plain:.1} -> {tinted:.1}");
    let at = h.app.session.as_ref().unwrap().iteration();
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Running && s.editor.is_none() && s.iteration() > at + 2)));
    // A live snapshot reaches the viewport.
    h.run_until(Duration::from_secs(2), TICK, |_| false);
    h.settle(TIMEOUT);
    let live = orange(&h.viewport_pixels().unwrap());
    h.app.send(Command::Pause);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused && s.editor.is_some())));
    h.settle(TIMEOUT);
    // The paused model again, nothing selected (a new editor): its own colours.
    let after = orange(&h.viewport_pixels().unwrap());
    assert!(selected(&h).is_empty());
    assert!((live - after).abs() < (tinted - plain).abs() / 3.0, "training frames still show the selection tint: plain {plain:.1}, tinted {tinted:.1}, live (running) {live:.1}, paused again untinted {after:.1}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A name typed while paused is unsaved work, and does not stop the live training view: the
/// snapshots of the resumed run still reach the viewport.
#[test]
fn a_typed_name_does_not_freeze_the_training_view() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("name-live");
    let scene = tiny_scene(&dir);
    let mut o = AppOptions { autostart: false, ..options(100_000) };
    o.config.densify_until = 0;
    o.yield_training = false;
    let mut h = Harness::new(gpu, 800, 500, o);
    start_then_pause_for_editing(&mut h, scene);
    use unilift::scene::MaskLevel;
    editor_mut(&mut h).names.insert((MaskLevel::Object, 1), "lamp".into());
    assert!(h.app.session.as_ref().unwrap().has_unsaved_work(), "a typed name counts as unsaved");
    h.settle(TIMEOUT);
    let shown = h.app.viewport_info().unwrap().model;
    let at = h.app.session.as_ref().unwrap().iteration();
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Running && s.iteration() > at + 3)));
    // Resuming shows the model once; live snapshots must keep coming after that.
    let resumed = h.app.viewport_info().unwrap().model.max(shown);
    assert!(
        h.run_until(SHORT, TICK, |app| app.viewport_info().is_some_and(|i| i.model > resumed)),
        "the viewport stopped taking training's snapshots"
    );
    assert_eq!(h.app.session.as_ref().unwrap().object_names().get(&(MaskLevel::Object, 1)).map(String::as_str), Some("lamp"));
    h.app.send(Command::Stop);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Copy object 0, paste twice with the gizmo at +x: both pastes are copies of object 0 moved by
/// the gizmo (the clipboard holds what was copied), not a copy of the first copy.
#[test]
fn paste_twice_pastes_the_copied_set_again() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("paste-twice");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    let n = cloud.len();
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Copy);
    editor_mut(&mut h).gizmo.translation = [0.0, 0.0, 1.0];
    h.app.edit_with_status(EditAction::Paste);
    h.app.edit_with_status(EditAction::Paste);
    assert_eq!(editor_len(&h), n + 432, "{:?}", h.app.status);
    let c = editor(&h).cloud();
    let z = |g: usize| c.means[g][2] - cloud.means[g % 216][2];
    let (first, second) = (z(n), z(n + 216));
    assert!((first - 1.0).abs() < 1e-4, "{first}");
    assert!((second - 1.0).abs() < 1e-4, "the second paste is {second} above object 0 (a copy of the copy), not 1.0");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A model of one Gaussian: opens, renders, a click selects it, delete, undo.
#[test]
fn single_gaussian_model() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("single");
    let (run, _) = tiles_run(&dir, "one", 1, 1);
    let mut h = Harness::new(gpu, 1000, 600, options(10));
    open_model(&mut h, run);
    let info = h.app.viewport_info().unwrap();
    assert_eq!((info.error.clone(), info.num_gaussians), (None, 1));
    h.app.session.as_mut().unwrap().click_pixel(info.width / 2, info.height / 2, ClickMode::Replace);
    assert!(h.run_until(SHORT, TICK, |app| !app.session.as_ref().unwrap().clicks_pending()));
    h.app.edit_with_status(EditAction::SelectAll);
    h.app.edit_with_status(EditAction::Delete);
    h.app.edit_with_status(EditAction::Undo);
    h.app.edit_with_status(EditAction::Undo);
    h.settle(TIMEOUT);
    assert_eq!(h.app.viewport_info().unwrap().num_gaussians, 1);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Two levels (object and coarse) in a PLY: the level switch offers both, the object list,
/// object selection and clicks follow the chosen level.
#[test]
fn two_level_model_switches_levels() {
    use unilift::scene::MaskLevel;
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("two-levels");
    let (base, _) = unilift::app::synthetic::segmented_tiles(3, 216);
    let mut cloud = base.clone();
    cloud.extra_channels = 32;
    cloud.extra = Vec::new();
    let object = ids_of(&base);
    let coarse: Vec<u32> = object.iter().map(|&i| if i < 2 { 0 } else { 1 }).collect();
    for g in 0..base.len() {
        cloud.extra.extend_from_slice(&base.extra[g * 16..g * 16 + 16]);
        let mut f = [0.0f32; 16];
        f[coarse[g] as usize] = 1.0;
        cloud.extra.extend_from_slice(&f);
    }
    unilift::edit::set_instance_ids(&mut cloud, &[MaskLevel::Object, MaskLevel::Coarse], &[object.clone(), coarse.clone()]);
    let path = dir.join("two.ply");
    unilift::model::ply::write_ply(&path, &cloud).unwrap();
    let mut h = Harness::new(gpu, 1000, 600, options(10));
    open_model(&mut h, path);
    assert_eq!(h.app.session.as_ref().unwrap().levels(), vec![MaskLevel::Object, MaskLevel::Coarse]);
    let s = h.app.session.as_mut().unwrap();
    s.side_tab = unilift::app::window::SideTab::Edit;
    s.level = MaskLevel::Coarse;
    h.step();
    assert_eq!(editor(&h).level, MaskLevel::Coarse);
    let rows = editor_mut(&mut h).objects();
    assert_eq!(rows.iter().map(|r| (r.id, r.count)).collect::<Vec<_>>(), vec![(0, 432), (1, 216)]);
    h.app.options.mode = Mode::Ids;
    h.settle(TIMEOUT);
    let info = h.app.viewport_info().unwrap();
    assert_eq!((info.error.clone(), info.note.clone()), (None, None));
    let img = h.viewport_pixels().unwrap();
    let mut colours: Vec<[u8; 3]> = img.pixels().map(|p| [p[0], p[1], p[2]]).collect();
    colours.sort_unstable();
    colours.dedup();
    let mut want: Vec<[u8; 3]> = (0..2).map(unilift::cli::render::palette).chain([[0, 0, 0]]).collect();
    want.sort_unstable();
    assert_eq!(colours, want, "the ids view at the coarse level");
    let pixels = object_pixels(&img, 2);
    h.app.options.mode = Mode::Rgb;
    h.settle(TIMEOUT);
    click(&mut h, pixels[0], egui::Modifiers::NONE);
    assert!(h.run_until(SHORT, TICK, |app| !app.session.as_ref().unwrap().clicks_pending()));
    h.step();
    assert_eq!(selected(&h).len(), 432, "a click at the coarse level selects coarse object 0: {:?}", h.app.status);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A scene opened without autostart is Ready with an editor on its initial cloud: edits made
/// there must be what Start trains (as Resume trains the edited model), not silently dropped.
#[test]
fn edits_before_start_are_trained_or_refused() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("edit-before-start");
    let scene = tiny_scene(&dir);
    let mut o = AppOptions { autostart: false, ..options(100_000) };
    o.config.densify_until = 0;
    let mut h = Harness::new(gpu, 640, 480, o);
    let source = h.app.scene_source(scene);
    h.app.open(source);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Ready && s.snapshot.is_some())));
    h.step();
    assert!(h.app.session.as_ref().unwrap().editor.is_some(), "a scene waiting for Start is editable");
    let before = editor_len(&h);
    editor_mut(&mut h).set_selection(unilift::edit::selection::Selection::range(0, before / 10));
    h.app.edit_with_status(EditAction::Delete);
    let edited = before - before / 10;
    assert_eq!(editor_len(&h), edited, "{:?}", h.app.status);
    h.app.send(Command::Start);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() >= 2)));
    h.app.send(Command::Pause);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused && s.editor.is_some())));
    let count = editor_len(&h);
    assert_eq!(count, edited, "Start trained the model from before the edit ({count} Gaussians; edited {edited}, initial {before})");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A PLY file in a folder that holds another run's codebook.json (say, a selection exported
/// from run A into run B's folder): the codebook there does not belong to this model. Clicks
/// (argmax against the codebook) must still give the model's own stored ids.
#[test]
fn model_beside_a_foreign_codebook_keeps_its_ids() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("foreign-codebook");
    let (run, cloud) = cube_run(&dir);
    // The same tiles, but object k's feature is one-hot at channel (k + 1) mod 3.
    let mut other = cloud.clone();
    let ids = ids_of(&cloud);
    for g in 0..other.len() {
        let f = &mut other.extra[g * 16..g * 16 + 16];
        f.fill(0.0);
        f[(ids[g] as usize + 1) % 3] = 1.0;
    }
    let path = run.join("other.ply");
    unilift::model::ply::write_ply(&path, &other).unwrap();
    let mut h = Harness::new(gpu, 1000, 600, options(10));
    open_model(&mut h, path);
    let e = editor(&h);
    let feature_of = |g: usize| other.extra[g * 16..g * 16 + 16].to_vec();
    let got: Vec<Option<u32>> = [0, 216, 432].iter().map(|&g| e.id_of_feature(&feature_of(g))).collect();
    assert_eq!(got, vec![Some(0), Some(1), Some(2)], "a click on object k selects another object: the folder's codebook.json was used for a model it does not belong to");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A names file that does not parse: the user is told (status line or dialog) once the model
/// is open, not in a status line the next message overwrites at once.
#[test]
fn unreadable_names_file_is_reported() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("bad-names");
    let (run, _) = cube_run(&dir);
    std::fs::write(unilift::edit::names::names_path(&run), b"{ not json").unwrap();
    let mut h = Harness::new(gpu, 1000, 600, options(10));
    h.app.open(Source::Model { path: run });
    let mut seen = false;
    assert!(h.run_until(TIMEOUT, TICK, |app| {
        seen |= app.status.0.contains("names") || app.error_popup.as_deref().is_some_and(|p| p.contains("names"));
        app.session.as_ref().is_some_and(|s| s.editor.is_some())
    }));
    h.settle(TIMEOUT);
    let now = h.app.status.0.contains("names") || h.app.error_popup.as_deref().is_some_and(|p| p.contains("names"));
    assert!(now, "the unreadable names file was reported only before the first frame (seen in a frame: {seen}); now the status is {:?}", h.app.status);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Closing the window while an export is still being written (nothing else unsaved): the close
/// must wait or ask, else the process ends and the file the user asked for is never written.
#[test]
fn close_during_an_export_waits_or_asks() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("close-exporting");
    let (run, _) = tiles_run(&dir, "big", 16, 12_000);
    let mut h = Harness::new(gpu, 800, 500, AppOptions { max_side: 64, ..options(10) });
    open_model(&mut h, run);
    h.app.edit_with_status(EditAction::SelectObject(3, ClickMode::Replace));
    let out = dir.join("part.ply");
    h.app.export(ExportKind::Scene, out.clone());
    let cancelled = h.request_close();
    let still = h.app.exporting();
    if still {
        assert!(cancelled || h.app.confirm.is_some(), "the window closes while {} is still being written", out.display());
    }
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()));
    let _ = std::fs::remove_dir_all(&dir);
}
