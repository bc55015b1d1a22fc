//! The viewer offscreen (its own harness: egui painted by egui-wgpu on the shared device): a tiny
//! generated scene trains through the training channel, every render mode gives a real picture,
//! saving and exporting go through the channel, and bad input leaves an error, not a crash.

#![cfg(feature = "gui")]

mod common;

use common::app::*;

use std::path::{Path, PathBuf};

use eframe::egui;
use unilift::app::offscreen::Harness;
use unilift::app::training_thread::{Command, RunState, Source};
use unilift::app::window::{AppOptions, Confirm, ViewRef};
use unilift::cli::render::Mode;

fn options(iterations: u32) -> AppOptions {
    let mut o = AppOptions { eval_every: 10, max_side: 128, ..AppOptions::default() };
    o.config.iterations = iterations;
    o
}

#[test]
fn trains_live_and_every_render_mode_shows_the_scene() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("train");
    let scene = tiny_scene(&dir);
    let mut h = Harness::new(gpu, 900, 600, options(30));
    let source = h.app.scene_source(scene.clone());
    h.app.open(source);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Finished)), "training did not finish: {:?}", state(&h));
    h.step();
    let session = h.app.session.as_ref().unwrap();
    assert_eq!(session.iteration(), 30);
    assert_eq!(session.loss_history.len(), 30, "one stats message per iteration");
    assert!(session.loss_history.iter().all(|p| p[1].is_finite() && p[1] > 0.0));
    assert!(!session.test_psnr.is_empty(), "test PSNR was evaluated");
    assert!(session.stats.is_some_and(|s| s.num_gaussians > 0 && s.iterations_per_second > 0.0));
    assert!(session.snapshot.as_ref().is_some_and(|s| s.iteration == 30), "the final model reached the viewer");
    assert!(session.has_unsaved_work());

    // Closing the window with unsaved training asks first; "Cancel" keeps everything.
    assert!(h.request_close(), "the close was not cancelled");
    assert!(matches!(h.app.confirm, Some(Confirm::Quit)));
    h.app.confirm = None;

    let mut modes = Vec::new();
    for mode in [Mode::Rgb, Mode::Depth, Mode::Alpha] {
        h.app.options.mode = mode;
        h.settle(TIMEOUT);
        let info = h.app.viewport_info().unwrap();
        assert_eq!(info.error, None);
        assert!(info.width.max(info.height) <= 128 && info.width >= 16, "{}x{}", info.width, info.height);
        let img = h.viewport_pixels().unwrap();
        let (std, levels) = spread(&img);
        assert!(std > 8.0 && levels > 16, "{mode:?} viewport is degenerate: std {std:.1}, {levels} grey levels");
        modes.push(img);
    }
    assert_ne!(modes[0], modes[1], "depth differs from rgb");
    assert_ne!(modes[1], modes[2], "alpha differs from depth");

    // The scene has masks: training learned segmentation, and the final snapshot carries the
    // per-Gaussian ids and codebooks (so the model can be selected and edited).
    let seg = h.app.session.as_ref().unwrap().snapshot.as_ref().unwrap().segmentation.clone().expect("segmentation trained");
    assert!(seg.has_ids() && !seg.codebooks.is_empty(), "{:?}", seg.levels);
    assert!(h.app.session.as_ref().unwrap().editor.is_some());
    for mode in [Mode::Ids, Mode::Pca] {
        h.app.options.mode = mode;
        h.settle(TIMEOUT);
        let info = h.app.viewport_info().unwrap();
        assert_eq!((info.error.clone(), info.note.clone()), (None, None), "{mode:?}");
        assert!(spread(&h.viewport_pixels().unwrap()).0 > 4.0, "{mode:?} viewport is degenerate");
    }
    // Uncertainty needs a training view's mask: snapped to one, it is a map.
    h.app.options.mode = Mode::Uncertainty;
    h.app.session.as_mut().unwrap().snap_to(ViewRef { test: false, index: 0 });
    h.settle(TIMEOUT);
    let info = h.app.viewport_info().unwrap();
    assert_eq!((info.error.clone(), info.note.clone()), (None, None));
    assert!(spread(&h.viewport_pixels().unwrap()).0 > 1.0, "uncertainty viewport is degenerate");
    h.app.session.as_mut().unwrap().unsnap();
    h.app.options.mode = Mode::Rgb;

    // A left drag across the viewport orbits: the view turns about a fixed target.
    let before = h.app.session.as_ref().unwrap().camera.clone().unwrap();
    let p = egui::pos2(450.0, 300.0);
    let button = |pos, pressed| egui::Event::PointerButton { pos, button: egui::PointerButton::Primary, pressed, modifiers: Default::default() };
    h.step_with(vec![egui::Event::PointerMoved(p)]);
    h.step_with(vec![button(p, true)]);
    for dx in [20.0, 40.0, 60.0] {
        h.step_with(vec![egui::Event::PointerMoved(p + egui::vec2(dx, 0.0))]);
    }
    h.step_with(vec![button(p + egui::vec2(60.0, 0.0), false)]);
    let after = h.app.session.as_ref().unwrap().camera.clone().unwrap();
    assert!((after.yaw - before.yaw).abs() > 0.1, "yaw {} -> {}", before.yaw, after.yaw);
    assert!((after.target - before.target).length() < 1e-5);

    // The whole window: panels and viewport.
    h.settle(TIMEOUT);
    let ui = h.render().unwrap();
    assert_eq!(ui.dimensions(), (900, 600));
    assert!(spread(&ui).0 > 5.0, "the window picture is blank");
    // The viewport's frame is drawn into its image rect (by the app's own blit pipeline), and
    // the panels, which draw no fill, show the clear colour.
    let frame = h.viewport_pixels().unwrap();
    let rect = h.app.session.as_ref().unwrap().image_rect.unwrap();
    let (x0, y0) = (rect.min.x.ceil() as u32 + 1, rect.min.y.ceil() as u32 + 1);
    let (w, hgt) = (rect.width() as u32 - 3, rect.height() as u32 - 3);
    let shown = image::imageops::crop_imm(&ui, x0, y0, w, hgt).to_image();
    assert!(spread(&shown).0 > 4.0, "the viewport's image rect is flat in the window picture");
    let mean = |img: &image::RgbaImage, c: usize| img.pixels().map(|p| p[c] as f64).sum::<f64>() / img.pixels().len() as f64;
    for c in 0..3 {
        let (painted, rendered) = (mean(&shown, c), mean(&frame, c));
        assert!((painted - rendered).abs() < 12.0, "channel {c}: the window shows mean {painted:.1} where the frame has {rendered:.1}");
    }
    let fill = h.egui.global_style().visuals.panel_fill;
    let corner = ui.get_pixel(ui.width() - 3, ui.height() / 2);
    assert_eq!([corner[0], corner[1], corner[2]], [fill.r(), fill.g(), fill.b()], "the side panel's background is not the panel colour");

    // Snapping to a training camera renders at that camera's resolution.
    h.app.options.mode = Mode::Rgb;
    let cam = h.app.session.as_ref().unwrap().view(ViewRef { test: false, index: 1 }).unwrap().camera.clone();
    h.app.session.as_mut().unwrap().snap_to(ViewRef { test: false, index: 1 });
    h.settle(TIMEOUT);
    let info = h.app.viewport_info().unwrap();
    assert_eq!((info.width, info.height), (cam.width, cam.height));
    // Beside the render: the photo, or the view's instance masks in the ids palette.
    let photo_side = h.render().unwrap();
    h.app.session.as_mut().unwrap().beside_masks = true;
    h.settle(TIMEOUT);
    let masks_side = h.render().unwrap();
    assert_ne!(photo_side, masks_side);
    let view1 = ViewRef { test: false, index: 1 };
    let ctx = h.egui.clone();
    let (_, mask) = h.app.session.as_mut().unwrap().mask_image(&ctx, view1).expect("view 1 has masks");
    assert!(mask.is_ok(), "{:?}", mask.err());
    let (_, path) = h.app.session.as_ref().unwrap().view(view1).unwrap().masks[0].clone();
    let ids = unilift::scene::masks::load_mask(&path, cam.width, cam.height).unwrap();
    let palette: std::collections::HashSet<[u8; 3]> = ids.iter().filter(|&&i| i != 0).map(|&i| unilift::cli::render::palette(i as u32)).collect();
    let shown = masks_side.pixels().filter(|p| palette.contains(&[p[0], p[1], p[2]])).count();
    assert!(shown > (cam.width * cam.height / 4) as usize, "{shown} pixels in mask colours");
    h.app.session.as_mut().unwrap().beside_masks = false;

    // Save and export go through the channel; the run folder and PLY can be opened again.
    // An SPZ export through the channel is not a save: the features and ids are not in it.
    let spz = dir.join("export.spz");
    h.app.send(Command::Export(spz.clone()));
    assert!(h.run_until(TIMEOUT, TICK, |app| spz.exists() && app.status.0.contains("export.spz")), "{:?}", h.app.status);
    assert!(h.app.session.as_ref().unwrap().has_unsaved_work(), "an SPZ export counted as a save");
    // PlayCanvas's SOG the same way (opened again below).
    let sog = dir.join("export.sog");
    h.app.send(Command::Export(sog.clone()));
    assert!(h.run_until(TIMEOUT, TICK, |app| sog.exists() && app.status.0.contains("export.sog")), "{:?}", h.app.status);
    let run = dir.join("run");
    let ply = dir.join("export.ply");
    h.app.send(Command::Save(run.clone()));
    h.app.send(Command::Export(ply.clone()));
    assert!(h.run_until(TIMEOUT, TICK, |_| ply.exists() && run.join("point_cloud.ply").exists()));
    h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| !s.unsaved));
    assert!(!h.app.session.as_ref().unwrap().has_unsaved_work());
    assert!(!h.request_close(), "nothing to lose: the window closes");
    for f in ["checkpoint.bin", "config.json", "point_cloud.ply"] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let n = h.app.session.as_ref().unwrap().snapshot.as_ref().unwrap().params.count;
    assert_eq!(unilift::model::ply::read_ply(&ply).unwrap().len(), n);

    for model in [ply, sog] {
        h.app.open(Source::Model { path: model.clone() });
        assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::ViewOnly && s.snapshot.is_some())), "{}", model.display());
        h.settle(TIMEOUT);
        assert!(spread(&h.viewport_pixels().unwrap()).0 > 8.0, "{}", model.display());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Opens `scene` (not started), starts it through the channel, and pauses after a few steps.
fn start_then_pause(h: &mut Harness, scene: PathBuf) {
    let source = h.app.scene_source(scene);
    h.app.open(source);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Ready)));
    h.app.send(Command::Start);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() >= 3)));
    h.app.send(Command::Pause);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused)));
}

#[test]
fn pause_resume_and_stop_through_the_channel() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("pause");
    let scene = tiny_scene(&dir);
    let mut h = Harness::new(gpu, 640, 480, AppOptions { autostart: false, ..options(100_000) });
    start_then_pause(&mut h, scene);
    // Paused: no more steps (after the one in flight).
    let paused_at = iterations_stop(&mut h).expect("training goes on while paused");
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() > paused_at)));
    assert!(h.app.session.as_ref().unwrap().editor.is_none(), "no editing while training runs");

    // Yielding to the viewer: still running, but no steps until it ends.
    h.app.send(Command::YieldToViewer(true));
    let yielded_at = iterations_stop(&mut h).expect("training goes on while yielding");
    assert_eq!(state(&h), Some(RunState::Running));
    // A command while yielding (a step may be held between its phases) is answered at once.
    h.app.send(Command::Pause);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused)));
    h.app.send(Command::YieldToViewer(false));
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() > yielded_at)));

    // A click while training runs pauses it, and the click is answered on the paused model.
    h.settle(TIMEOUT);
    let info = h.app.viewport_info().unwrap();
    h.app.session.as_mut().unwrap().click_pixel(info.width / 2, info.height / 2, unilift::app::editor::ClickMode::Replace);
    assert!(
        h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused && s.editor.is_some() && !s.clicks_pending())),
        "{:?} {}",
        state(&h),
        h.app.status.0
    );
    let status = h.app.status.0.clone();
    assert!(status.contains("selected") || status.contains("nothing under") || status.contains("no Gaussian"), "{status}");
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Running && s.editor.is_none())));
    h.app.send(Command::Stop);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Stopped)));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A click right after a Resume, before the session has heard that training runs again, still
/// leaves training paused with the click answered on the paused model (the state the session
/// shows lags the commands it sent).
#[test]
fn a_click_just_after_resume_still_pauses_training() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("click-after-resume");
    let scene = tiny_scene(&dir);
    let mut h = Harness::new(gpu, 640, 480, AppOptions { autostart: false, ..options(100_000) });
    start_then_pause(&mut h, scene);
    h.settle(TIMEOUT);
    let info = h.app.viewport_info().unwrap();
    h.app.send(Command::Resume);
    // No UI frame in between: the session still shows Paused.
    assert_eq!(state(&h), Some(RunState::Paused));
    h.app.session.as_mut().unwrap().click_pixel(info.width / 2, info.height / 2, unilift::app::editor::ClickMode::Replace);
    // The click is answered, and training (which the Resume started) stops again and stays
    // paused with an editor.
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| !s.clicks_pending())), "{:?} {}", state(&h), h.app.status.0);
    iterations_stop(&mut h).expect("training goes on after the click");
    assert!(
        h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused && s.editor.is_some())),
        "{:?} {}",
        state(&h),
        h.app.status.0
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn resume_trains_on_the_edited_model() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("resume-edits");
    let scene = tiny_scene(&dir);
    let mut o = AppOptions { autostart: false, ..options(100_000) };
    // No densification: the Gaussian count only changes by the edit.
    o.config.densify_until = 0;
    let mut h = Harness::new(gpu, 640, 480, o);
    start_then_pause(&mut h, scene);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.editor.is_some())));
    let before = h.app.session.as_ref().unwrap().snapshot.as_ref().unwrap().params.count;
    // Delete the first tenth of the Gaussians.
    let session = h.app.session.as_mut().unwrap();
    session.editor.as_mut().unwrap().set_selection(unilift::edit::selection::Selection::range(0, before / 10));
    let status = session.edit(unilift::app::window::EditAction::Delete).unwrap_or_default();
    assert!(!status.starts_with("cannot"), "{status}");
    let edited = before - before / 10;
    let editor = session.editor.as_mut().unwrap();
    assert_eq!(editor.cloud().len(), edited);
    // Object names and visibility the user set survive the resume too.
    editor.names.insert((editor.level, 3), "lamp".into());
    editor.set_hidden(5, true);
    let paused_at = session.iteration();
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Running && s.iteration() > paused_at + 2)));
    // Training went on from the edited model: its snapshots have the edited count.
    h.app.send(Command::Pause);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused && s.snapshot.as_ref().is_some_and(|p| p.iteration > paused_at))));
    let snapshot = h.app.session.as_ref().unwrap().snapshot.as_ref().unwrap();
    assert_eq!(snapshot.params.count, edited, "training resumed from the model before the edit");
    assert!(snapshot.params.groups.iter().all(|g| g.iter().all(|v| v.is_finite())));
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.editor.is_some())));
    let editor = h.app.session.as_ref().unwrap().editor.as_ref().unwrap();
    assert_eq!(editor.name(3), "lamp", "the object's name was lost on resume");
    assert!(editor.is_hidden(5) && !editor.is_hidden(3));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Save run…, close, reopen the run folder: a paused training session at the checkpoint (the
/// scene recorded beside it), which Resume trains on from there.
/// Opens a saved run and waits until it shows, paused at its checkpoint.
fn open_paused(h: &mut Harness, run: &Path) {
    open_in_state(h, run, RunState::Paused);
}

/// Opens `run` and waits until it shows its model in `wanted` state.
fn open_in_state(h: &mut Harness, run: &Path, wanted: RunState) {
    h.app.open(Source::Model { path: run.to_path_buf() });
    assert!(
        h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == wanted && s.snapshot.is_some())),
        "{:?} {}",
        state(h),
        h.app.status.0
    );
}

#[test]
fn a_finished_run_reopens_finished_and_trains_on_to_a_raised_count() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("finished");
    let scene = tiny_scene(&dir);
    let run = dir.join("run");
    let trained = std::process::Command::new(env!("CARGO_BIN_EXE_unilift"))
        .args(["train", scene.to_str().unwrap(), "--out", run.to_str().unwrap(), "--iters", "12", "--max-side", "48", "--quiet"])
        .output()
        .unwrap();
    assert!(trained.status.success(), "{}", String::from_utf8_lossy(&trained.stderr));
    let mut h = Harness::new(gpu, 640, 480, AppOptions { autostart: false, ..options(100) });
    open_in_state(&mut h, &run, RunState::Finished);
    let session = h.app.session.as_mut().unwrap();
    assert_eq!((session.iteration(), session.target_iterations), (12, 12));
    assert_eq!(session.last_eval.map(|(i, _)| i), Some(12), "the run's recorded test PSNR is not shown");
    assert!(session.stats.is_none(), "a reopened run has no step of this session to show");
    assert!(session.snapshot.as_ref().unwrap().segmentation.as_ref().is_some_and(|s| s.has_ids()), "the finished run shows no instance ids");
    session.set_iterations(20);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused)), "{:?}", state(&h));
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Finished)), "{:?} {}", state(&h), h.app.status.0);
    assert_eq!(h.app.session.as_ref().unwrap().iteration(), 20, "training did not go on to the raised count");
    h.app.send(Command::Save(run.clone()));
    assert!(h.run_until(TIMEOUT, TICK, |app| app.status.0.starts_with("saved")), "{}", h.app.status.0);
    assert_eq!(unilift::train::Checkpoint::read_header(&run.join("checkpoint.bin")).unwrap().step, 20);

    // A run stopped before it wrote its model file (Ctrl-C or --save-every early on) is a run
    // all the same: it opens at its checkpoint.
    std::fs::remove_file(run.join("point_cloud.ply")).unwrap();
    assert!(matches!(unilift::app::classify(&run, &AppOptions::default()), Ok(Source::Model { .. })), "a checkpoint-only run was taken for a scene");
    open_in_state(&mut h, &run, RunState::Finished);
    assert_eq!(h.app.session.as_ref().unwrap().iteration(), 20);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_saved_run_reopens_paused_at_its_checkpoint_and_trains_on() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("reopen");
    let scene = tiny_scene(&dir);
    let mut h = Harness::new(gpu, 640, 480, AppOptions { autostart: false, ..options(100_000) });
    start_then_pause(&mut h, scene);
    let saved_at = iterations_stop(&mut h).expect("training goes on while paused");
    let run = dir.join("run");
    h.app.send(Command::Save(run.clone()));
    assert!(h.run_until(TIMEOUT, TICK, |app| app.status.0.starts_with("saved")), "{}", h.app.status.0);
    assert!(run.join("source.json").is_file());
    // Saving into a folder that holds another run is refused, and changes nothing there.
    let other = dir.join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("checkpoint.bin"), b"someone else's run").unwrap();
    h.app.send(Command::Save(other.clone()));
    assert!(h.run_until(TIMEOUT, TICK, |app| app.status.1 && app.status.0.contains("holds another run")), "{:?}", h.app.status);
    assert_eq!(std::fs::read(other.join("checkpoint.bin")).unwrap(), b"someone else's run");
    assert!(!other.join("point_cloud.ply").exists());
    h.app.error_popup = None;

    open_paused(&mut h, &run);
    let session = h.app.session.as_ref().unwrap();
    assert_eq!(session.iteration(), saved_at, "the reopened run is not at its checkpoint");
    assert_eq!(session.target_iterations, 100_000);
    assert!(!session.views(false).is_empty(), "the reopened run has no training cameras");
    // Its loss curve is the saved run's: a point per step up to the checkpoint.
    let steps: Vec<f64> = session.loss_history.iter().map(|p| p[0]).collect();
    assert_eq!(steps, (1..=saved_at).map(f64::from).collect::<Vec<_>>(), "the reopened run's loss curve");
    assert_eq!(session.psnr_history.len(), saved_at as usize);
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() > saved_at + 2)), "{:?}", state(&h));
    let steps: Vec<f64> = h.app.session.as_ref().unwrap().loss_history.iter().map(|p| p[0]).collect();
    assert!(steps.windows(2).all(|w| w[1] == w[0] + 1.0), "the curve goes on where it was saved: {steps:?}");
    h.app.send(Command::Stop);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Stopped)));

    // The steps since reopening are not saved: opening something else asks first.
    h.app.open(Source::Model { path: run.clone() });
    h.step();
    assert!(matches!(h.app.confirm, Some(Confirm::Open(_))), "opening over unsaved training did not ask");
    h.app.confirm = None;
    h.app.send(Command::Save(run.clone()));
    assert!(h.run_until(TIMEOUT, TICK, |app| app.status.0.starts_with("saved")), "{}", h.app.status.0);

    // A run is shown from its model file until it trains on, but only where that file is the
    // checkpoint's model: here it holds half the Gaussians, so the run opens at its checkpoint.
    let model = run.join("point_cloud.ply");
    let full = unilift::model::ply::read_ply(&model).unwrap();
    let half: Vec<usize> = (0..full.len() / 2).collect();
    unilift::model::ply::write_ply(&model, &full.gather(&half)).unwrap();
    open_paused(&mut h, &run);
    assert_eq!(h.app.session.as_ref().unwrap().snapshot.as_ref().unwrap().params.count, full.len(), "the stale model file was shown");
    h.app.send(Command::Save(run.clone()));
    assert!(h.run_until(TIMEOUT, TICK, |app| app.status.0.starts_with("saved")), "{}", h.app.status.0);
    assert_eq!(unilift::model::ply::read_ply(&model).unwrap().len(), full.len());

    // Without its scene the run is still shown, and says why it cannot train.
    std::fs::remove_dir_all(dir.join("scene")).unwrap();
    h.app.open(Source::Model { path: run });
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::ViewOnly && s.snapshot.is_some())), "{:?}", state(&h));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn malformed_scenes_and_models_give_an_error_state_not_a_crash() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("bad");
    let bad_scene = dir.join("bad-scene");
    std::fs::create_dir_all(&bad_scene).unwrap();
    std::fs::write(bad_scene.join("transforms.json"), b"{ this is not json").unwrap();
    let bad_ply = dir.join("bad.ply");
    std::fs::write(&bad_ply, b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nend_header\n\x00\x01").unwrap();
    let bad_sog = dir.join("bad.sog");
    std::fs::write(&bad_sog, b"PK\x03\x04 not really a zip").unwrap();
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();

    let mut h = Harness::new(gpu, 640, 480, options(10));
    for source in [h.app.scene_source(bad_scene), Source::Model { path: bad_ply.clone() }, Source::Model { path: bad_sog.clone() }, h.app.scene_source(empty)] {
        let name = source.path().file_name().unwrap().to_string_lossy().into_owned();
        h.app.open(source);
        assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Failed)), "{name}: {:?}", state(&h));
        h.step();
        let popup = h.app.error_popup.clone().expect("an error dialog");
        assert!(popup.contains(&name), "the error names {name}: {popup}");
        assert!(h.app.status.1, "the status line shows an error");
        h.render().unwrap();
        h.app.error_popup = None;
    }
    assert!(unilift::app::classify(&dir.join("missing"), &AppOptions::default()).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn without_a_display_the_viewer_points_to_the_headless_commands() {
    for args in [&[][..], &["view", "."][..]] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_unilift"))
            .args(args)
            .env_remove("DISPLAY")
            .env_remove("WAYLAND_DISPLAY")
            .env("RUST_BACKTRACE", "0")
            .output()
            .expect("run unilift");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded without a display");
        assert!(err.contains("needs a display") && err.contains("unilift train") && err.contains("unilift render"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn clicking_an_object_selects_its_gaussians_shift_adds_ctrl_removes_and_undo_restores() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("click");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    let ids = ids_of(&cloud);
    // The Edit tab (a click opens it) first, so the viewport keeps its size from here on.
    h.app.session.as_mut().unwrap().side_tab = unilift::app::window::SideTab::Edit;
    h.app.options.mode = Mode::Ids;
    h.settle(TIMEOUT);
    let pixels = object_pixels(&h.viewport_pixels().unwrap(), 3);
    h.app.options.mode = Mode::Rgb;
    h.settle(TIMEOUT);
    let plain = h.viewport_pixels().unwrap();

    // A click on object 1's pixel selects exactly the Gaussians with id 1.
    let presents = h.app.viewport_info().unwrap().tint_presents;
    click(&mut h, pixels[1], egui::Modifiers::NONE);
    assert!(h.run_until(SHORT, TICK, |app| !app.session.as_ref().unwrap().editor.as_ref().unwrap().selection.is_empty()), "the click selected nothing: {:?}", h.app.status);
    assert_eq!(selected(&h), selection_of(&ids, &[1]));
    h.settle(TIMEOUT);
    // Shown at once by the display pass alone, then exactly by a frame with the tinted overlay:
    // object 1's pixels mixed with the highlight colour, the others as they were.
    assert!(h.app.viewport_info().unwrap().tint_presents > presents, "the selection was not shown before the next full frame");
    let tinted = h.viewport_pixels().unwrap();
    let at = |img: &image::RgbaImage, (x, y): (u32, u32)| img.get_pixel(x, y).0;
    let (before, after) = (at(&plain, pixels[1]), at(&tinted, pixels[1]));
    for (c, h) in [255.0f32, 114.75, 12.75].into_iter().enumerate() {
        let expected = 0.35 * before[c] as f32 + 0.65 * h;
        assert!((after[c] as f32 - expected).abs() <= 6.0, "channel {c}: {} tinted to {}, expected {expected}", before[c], after[c]);
    }
    for k in [0, 2] {
        assert_eq!(at(&tinted, pixels[k]), at(&plain, pixels[k]), "object {k} is not selected");
    }

    // Shift-click adds object 2; ctrl-click removes object 1.
    click(&mut h, pixels[2], egui::Modifiers::SHIFT);
    let both = selection_of(&ids, &[1, 2]);
    assert!(h.run_until(SHORT, TICK, |app| app.session.as_ref().unwrap().editor.as_ref().unwrap().selection.indices() == both.as_slice()));
    click(&mut h, pixels[1], egui::Modifiers::CTRL | egui::Modifiers::COMMAND);
    let two = selection_of(&ids, &[2]);
    assert!(h.run_until(SHORT, TICK, |app| app.session.as_ref().unwrap().editor.as_ref().unwrap().selection.indices() == two.as_slice()));

    // Ctrl+Z restores the previous selection, Ctrl+Shift+Z redoes; a click on the background
    // clears the selection.
    key(&mut h, egui::Key::Z, egui::Modifiers::CTRL | egui::Modifiers::COMMAND);
    assert_eq!(selected(&h), both);
    key(&mut h, egui::Key::Z, egui::Modifiers::CTRL | egui::Modifiers::COMMAND | egui::Modifiers::SHIFT);
    assert_eq!(selected(&h), two);

    // The on-canvas gizmo: dragging the x handle along its screen direction moves the pending
    // translation along x only, and the camera stays.
    h.settle(TIMEOUT);
    let view = h.app.session.as_ref().unwrap().gizmo_view.clone().expect("a selection shows the gizmo");
    let camera = h.app.session.as_ref().unwrap().camera.clone();
    let along = view.tips[0] - view.origin;
    let start = view.origin + along * 0.8;
    let step = along.normalized() * 5.0;
    h.step_with(vec![egui::Event::PointerMoved(start)]);
    h.step_with(vec![egui::Event::PointerButton { pos: start, button: egui::PointerButton::Primary, pressed: true, modifiers: egui::Modifiers::NONE }]);
    for i in 1..=6 {
        h.step_with(vec![egui::Event::PointerMoved(start + step * i as f32)]);
    }
    h.step_with(vec![egui::Event::PointerButton { pos: start + step * 6.0, button: egui::PointerButton::Primary, pressed: false, modifiers: egui::Modifiers::NONE }]);
    let moved = h.app.session.as_ref().unwrap().editor.as_ref().unwrap().gizmo.translation;
    let full = 30.0 / along.length() * view.handle_world;
    assert!(moved[0] > 0.5 * full && moved[0] <= full * 1.01 && moved[1] == 0.0 && moved[2] == 0.0, "translation {moved:?}, a 30-point drag is {full}");
    assert_eq!(h.app.session.as_ref().unwrap().camera, camera, "the handle drag must not move the camera");
    assert_eq!(selected(&h), two, "a handle drag is not a click");

    click(&mut h, (1, 1), egui::Modifiers::NONE);
    assert!(h.run_until(SHORT, TICK, |app| app.session.as_ref().unwrap().editor.as_ref().unwrap().selection.is_empty()));

    // The object list: three objects of 216 Gaussians.
    let rows = h.app.session.as_mut().unwrap().editor.as_mut().unwrap().objects();
    assert_eq!(rows.iter().map(|r| (r.id, r.count)).collect::<Vec<_>>(), vec![(0, 216), (1, 216), (2, 216)]);
    h.render().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn edits_undo_and_export_through_the_editor() {
    use unilift::app::editor::ClickMode;
    use unilift::app::window::{EditAction, ExportKind};
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("edit");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    let n = cloud.len();

    // Copy-paste doubles object 0: the copy keeps its ids.
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    assert_eq!(selected(&h).len(), 216);
    h.app.edit_with_status(EditAction::Copy);
    h.app.session.as_mut().unwrap().editor.as_mut().unwrap().gizmo.translation = [0.0, 1.5, 0.0];
    h.app.edit_with_status(EditAction::Paste);
    assert_eq!(editor_len(&h), n + 216, "{:?}", h.app.status);
    assert_eq!(selected(&h), (n..n + 216).collect::<Vec<_>>(), "the pasted copy is selected");
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    assert_eq!(selected(&h).len(), 2 * 216);
    h.settle(TIMEOUT);
    assert_eq!(h.app.viewport_info().unwrap().num_gaussians, n + 216, "the viewport shows the edited model");

    // Undo (selection, then the paste) restores the cloud; redo reapplies it; undo again.
    h.app.edit_with_status(EditAction::Undo);
    h.app.edit_with_status(EditAction::Undo);
    assert_eq!(editor_len(&h), n);
    assert_eq!(selected(&h).len(), 216);
    h.app.edit_with_status(EditAction::Redo);
    assert_eq!(editor_len(&h), n + 216);
    h.app.edit_with_status(EditAction::Undo);

    // Recolour object 0 (the Edit tab's colour): its mean base colour becomes that colour, the
    // viewport shows it, undo brings the old colours back.
    let mean_dc = |h: &Harness| {
        let c = h.app.session.as_ref().unwrap().editor.as_ref().unwrap().cloud();
        let (k, sel) = (c.sh_per_gaussian(), selection_of(&ids_of(c), &[0]));
        std::array::from_fn::<f32, 3, _>(|ch| sel.iter().map(|&g| (0.5 + 0.2820948 * c.sh[g * k + ch]).clamp(0.0, 1.0)).sum::<f32>() / sel.len() as f32)
    };
    let original = mean_dc(&h);
    h.settle(TIMEOUT);
    let before = h.viewport_pixels().unwrap();
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    h.app.session.as_mut().unwrap().editor.as_mut().unwrap().recolour_rgb = [0.1, 0.7, 0.2];
    h.app.edit_with_status(EditAction::Recolour);
    let got = mean_dc(&h);
    assert!(got.iter().zip([0.1, 0.7, 0.2]).all(|(a, b)| (a - b).abs() < 0.02), "{got:?} (was {original:?}): {:?}", h.app.status);
    h.settle(TIMEOUT);
    assert_ne!(h.viewport_pixels().unwrap(), before, "the viewport shows the recoloured model");
    h.app.edit_with_status(EditAction::Undo);
    h.app.edit_with_status(EditAction::Undo);
    assert_eq!(mean_dc(&h), original, "undo restores the colours");
    assert_eq!(editor_len(&h), n);

    // Delete object 1 (the Delete key), export, re-import.
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    key(&mut h, egui::Key::Delete, egui::Modifiers::NONE);
    assert_eq!(editor_len(&h), n - 216);
    assert!(h.app.session.as_ref().unwrap().has_unsaved_work());
    assert!(h.request_close(), "closing with unsaved edits asks first");
    h.app.confirm = None;
    // A name typed in the object list is saved beside the exported model.
    let editor = h.app.session.as_mut().unwrap().editor.as_mut().unwrap();
    editor.names.insert((editor.level, 2), "blue cube".into());
    let edited = dir.join("edited.ply");
    let clean = dir.join("clean.ply");
    let part = dir.join("selection.ply");
    h.app.export(ExportKind::Scene, edited.clone());
    h.app.export(ExportKind::Clean, clean.clone());
    // For web viewers: SPZ beside the PLY (the PLY's names file stays; checked on reopening).
    let compact = dir.join("edited.spz");
    h.app.export(ExportKind::Compact, compact.clone());
    h.app.edit_with_status(EditAction::SelectObject(2, ClickMode::Replace));
    h.app.export(ExportKind::Selection, part.clone());
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()));
    assert!(!h.app.session.as_ref().unwrap().has_unsaved_work(), "the export saved the edits: {:?}", h.app.status);
    let back = unilift::model::ply::read_ply(&edited).unwrap();
    assert_eq!(back.len(), n - 216);
    assert_eq!(back.extra_channels, 16);
    assert!(!ids_of(&back).contains(&1));
    let c = unilift::model::ply::read_ply(&clean).unwrap();
    assert_eq!((c.len(), c.extra_channels, c.passthrough.len()), (n - 216, 0, 0));
    let p = unilift::model::ply::read_ply(&part).unwrap();
    assert_eq!(ids_of(&p), vec![2; 216]);

    // Isolate keeps only the selection.
    h.app.edit_with_status(EditAction::Isolate);
    assert_eq!(editor_len(&h), 216);

    h.app.open(Source::Model { path: edited });
    assert!(h.app.confirm.is_some(), "opening over unsaved edits asks");
    h.app.confirm = None;
    h.app.session.as_mut().unwrap().editor.as_mut().unwrap().mark_saved();
    open_model(&mut h, dir.join("edited.ply"));
    assert_eq!(editor_len(&h), n - 216);
    assert_eq!(h.app.session.as_ref().unwrap().editor.as_ref().unwrap().name(2), "blue cube", "the name came back with the model");
    assert!(!unilift::edit::names::names_path(&clean).exists(), "a clean export carries no names");
    // The SPZ opens in the viewer too, without ids.
    open_model(&mut h, compact);
    assert_eq!(editor_len(&h), n - 216);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn feature_views_of_a_segmented_model_are_not_degenerate() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("modes");
    let (mut h, _) = open_cubes(gpu, &dir, options(10));
    let mut images = Vec::new();
    for mode in [Mode::Rgb, Mode::Depth, Mode::Alpha, Mode::Ids, Mode::Pca] {
        h.app.options.mode = mode;
        h.settle(TIMEOUT);
        let info = h.app.viewport_info().unwrap();
        assert_eq!((info.error.clone(), info.note.clone()), (None, None), "{mode:?}");
        let img = h.viewport_pixels().unwrap();
        assert!(spread(&img).0 > 8.0, "{mode:?} is degenerate");
        images.push(img);
    }
    for i in 1..images.len() {
        assert_ne!(images[i - 1], images[i]);
    }
    // Ids: exactly the palette colours of the three objects and the black background.
    let mut colours: Vec<[u8; 3]> = images[3].pixels().map(|p| [p[0], p[1], p[2]]).collect();
    colours.sort_unstable();
    colours.dedup();
    let mut want: Vec<[u8; 3]> = (0..3).map(unilift::cli::render::palette).chain([[0, 0, 0]]).collect();
    want.sort_unstable();
    assert_eq!(colours, want);
    // Uncertainty without a snapped training view: a note, not a map.
    h.app.options.mode = Mode::Uncertainty;
    h.settle(TIMEOUT);
    assert!(h.app.viewport_info().unwrap().note.is_some_and(|n| n.viewer_text().contains("snap")));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn edits_of_large_clouds_run_in_the_background_and_later_commands_wait_in_order() {
    use unilift::app::editor::ClickMode;
    use unilift::app::window::EditAction;
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("background-edit");
    // Every cloud counts as large here: each rebuilding edit goes to the helper thread.
    let (mut h, cloud) = open_cubes(gpu, &dir, AppOptions { background_edits_from: 0, ..options(10) });
    let n = cloud.len();
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    assert_eq!(selected(&h).len(), 216, "selection changes stay on the UI thread");
    let session = h.app.session.as_mut().unwrap();
    let started = session.edit(EditAction::Delete).unwrap();
    assert_eq!(started, "delete…");
    assert_eq!(session.busy_with(), Some("delete"));
    assert!(session.editor.is_none() && session.has_unsaved_edits(), "the editor is away and its work counts as unsaved");
    // Commands meanwhile queue behind it and run in order: undo, then redo.
    assert!(session.edit(EditAction::Undo).unwrap().starts_with("waiting for the delete"));
    assert!(session.edit(EditAction::Redo).unwrap().starts_with("waiting for the delete"));
    // Done when the editor is back with the redo applied (nothing left to redo).
    let done = |app: &unilift::app::window::ViewerApp| {
        app.session.as_ref().is_some_and(|s| s.busy_with().is_none() && s.editor.as_ref().is_some_and(|e| e.can_undo() && !e.can_redo()))
    };
    assert!(h.run_until(TIMEOUT, TICK, done));
    let editor = h.app.session.as_ref().unwrap().editor.as_ref().unwrap();
    assert_eq!(editor.cloud().len(), n - 216, "delete, undo, redo: the object is gone again");
    assert!(!ids_of(editor.cloud()).contains(&1));
    // The viewport gets the edited model once the editor is back.
    h.settle(TIMEOUT);
    assert_eq!(h.app.viewport_info().unwrap().num_gaussians, n - 216);
    // Exporting waits for a running edit, so the file has the edited model.
    let out = dir.join("after-undo.ply");
    let session = h.app.session.as_mut().unwrap();
    session.edit(EditAction::Undo);
    h.app.export(unilift::app::window::ExportKind::Scene, out.clone());
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()));
    assert_eq!(unilift::model::ply::read_ply(&out).unwrap().len(), n);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn screenshot_of_a_run_folder_shows_the_model() {
    // The binary end to end. It once pictured a run as "loading…" when the state message came
    // before the model's snapshot; that race showed with a 69k-Gaussian trained run (256 codes,
    // SH degree 3), not with this small model, so this checks the picture, not the race.
    let Some(_gpu) = common::gpu::context() else { return };
    let dir = temp_dir("screenshot");
    let (run, _) = cube_run(&dir);
    let out = dir.join("shot.png");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_unilift"))
        .args(["screenshot", run.to_str().unwrap(), "--width", "800", "--height", "500", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let img = image::open(&out).unwrap().to_rgba8();
    // The middle of the window is the viewport: the cubes, not an empty panel.
    let middle = image::imageops::crop_imm(&img, 250, 150, 300, 200).to_image();
    let (std, levels) = spread(&middle);
    assert!(std > 8.0 && levels > 20, "the viewport is empty (std {std:.1}, {levels} grey levels)");
    // A mode the viewer can only show as colour here (no training view's masks) fails instead
    // of writing a colour picture under the mode's name.
    let out = dir.join("uncertainty.png");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_unilift"))
        .args(["screenshot", run.to_str().unwrap(), "--mode", "uncertainty", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&status.stderr);
    assert!(!status.status.success() && err.contains("--mode uncertainty") && err.contains("masks"), "{err}");
    assert!(!out.exists());
    // Masks beside the render of a scene without masks: an error, not the photo under that name.
    let scene = tiny_scene(&dir);
    for entry in std::fs::read_dir(&scene).unwrap() {
        let path = entry.unwrap().path();
        if path.file_name().unwrap().to_string_lossy().starts_with("object_mask") {
            std::fs::remove_dir_all(path).unwrap();
        }
    }
    let out = dir.join("masks.png");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_unilift"))
        .args(["screenshot", scene.to_str().unwrap(), "--iters", "2", "--view", "0", "--masks", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&status.stderr);
    assert!(!status.status.success() && err.contains("no instance masks"), "{err}");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_termination_signal_saves_the_unsaved_run_then_closes() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("signal-run");
    let scene = tiny_scene(&dir);
    let root = dir.join("recovered");
    let mut h = Harness::new(gpu, 900, 600, options(10_000));
    let flag = Arc::new(AtomicBool::new(false));
    h.app.end_on_signal(flag.clone(), root.clone());
    let source = h.app.scene_source(scene);
    h.app.open(source);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() >= 5)), "{:?}", state(&h));
    assert!(!h.app.is_closing(), "no signal, no close");

    // The signal arrives while training runs: the run is saved into a new folder, then the window closes.
    flag.store(true, Ordering::SeqCst);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.is_closing()), "{:?}", h.app.status);
    let saved: Vec<PathBuf> = std::fs::read_dir(&root).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(saved.len(), 1, "{saved:?}");
    assert!(saved[0].file_name().unwrap().to_string_lossy().starts_with("scene-"), "{saved:?}");
    for f in ["checkpoint.bin", "config.json", "point_cloud.ply", "source.json"] {
        assert!(saved[0].join(f).exists(), "{f} missing from the recovered run");
    }
    assert!(!h.request_close(), "the close goes through without asking");

    // The recovered run reopens at its checkpoint.
    let mut h = Harness::new(gpu, 900, 600, options(10_000));
    h.app.open(Source::Model { path: saved[0].clone() });
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused && s.iteration() >= 5)), "{:?} {:?}", state(&h), h.app.status);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_termination_signal_exports_unsaved_edits_and_closes_at_once_without_any() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use unilift::app::editor::ClickMode;
    use unilift::app::window::EditAction;
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("signal-edits");
    let root = dir.join("recovered");

    // Nothing unsaved: the window closes and no folder is made.
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    let flag = Arc::new(AtomicBool::new(false));
    h.app.end_on_signal(flag.clone(), root.clone());
    flag.store(true, Ordering::SeqCst);
    h.step();
    assert!(h.app.is_closing());
    assert!(!root.exists(), "nothing to save, nothing written");

    // A deleted object: the edited scene is exported into a new folder first.
    let (mut h, _) = open_cubes(gpu, &dir, options(10));
    let flag = Arc::new(AtomicBool::new(false));
    h.app.end_on_signal(flag.clone(), root.clone());
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Delete);
    assert!(h.app.session.as_ref().unwrap().has_unsaved_work());
    flag.store(true, Ordering::SeqCst);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.is_closing()), "{:?}", h.app.status);
    let saved: Vec<PathBuf> = std::fs::read_dir(&root).unwrap().map(|e| e.unwrap().path().join("edited.ply")).collect();
    assert_eq!(saved.len(), 1);
    assert_eq!(unilift::model::ply::read_ply(&saved[0]).unwrap().len(), cloud.len() - 216, "the export holds the edit");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_path_typed_in_place_of_a_file_dialog_saves_the_run() {
    use unilift::app::window::{Pick, TypedPath};
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("typed-path");
    let scene = tiny_scene(&dir);
    let mut h = Harness::new(gpu, 900, 600, options(8));
    let source = h.app.scene_source(scene);
    h.app.open(source);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Finished)), "{:?}", state(&h));
    let run = dir.join("typed-run");
    h.app.typed_path = Some(TypedPath::new(Pick::SaveRun, format!("  {}  ", run.display())));
    h.step();
    assert!(h.app.typed_path.is_some(), "the field waits for OK");
    h.app.answer_typed_path();
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| !s.has_unsaved_work())), "{:?}", h.app.status);
    assert!(run.join("checkpoint.bin").exists() && run.join("point_cloud.ply").exists());
    assert!(h.app.typed_path.is_none());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_typed_export_path_asks_before_replacing_a_file_and_makes_its_folder() {
    use unilift::app::editor::ClickMode;
    use unilift::app::window::{EditAction, ExportKind, Pick, TypedPath};
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("typed-export");
    let (mut h, cloud) = open_cubes(gpu, &dir, options(10));
    h.app.edit_with_status(EditAction::SelectObject(1, ClickMode::Replace));
    h.app.edit_with_status(EditAction::Delete);
    let edited = cloud.len() - 216;

    // Into folders that do not exist yet: they are made.
    let nested = dir.join("new/sub/edited.ply");
    h.app.typed_path = Some(TypedPath::new(Pick::Export(ExportKind::Scene), nested.to_str().unwrap()));
    h.app.answer_typed_path();
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()), "{:?}", h.app.status);
    assert_eq!(unilift::model::ply::read_ply(&nested).map(|c| c.len()).ok(), Some(edited), "{:?}", h.app.status);

    // Over an existing file: the first OK says so and writes nothing, the second replaces it.
    let existing = dir.join("existing.ply");
    std::fs::write(&existing, b"the user's file").unwrap();
    h.app.typed_path = Some(TypedPath::new(Pick::Export(ExportKind::Scene), existing.to_str().unwrap()));
    h.app.answer_typed_path();
    h.step();
    assert!(h.app.typed_path.as_ref().is_some_and(|t| t.replaces.as_deref() == Some(existing.as_path())), "{:?}", h.app.status);
    assert!(!h.app.exporting());
    assert_eq!(std::fs::read(&existing).unwrap(), b"the user's file");
    h.app.answer_typed_path();
    assert!(h.run_until(TIMEOUT, TICK, |app| !app.exporting()), "{:?}", h.app.status);
    assert_eq!(unilift::model::ply::read_ply(&existing).unwrap().len(), edited);

    // While a dialog is open the editing keys do nothing behind it.
    h.app.edit_with_status(EditAction::SelectObject(0, ClickMode::Replace));
    h.app.confirm = Some(Confirm::Quit);
    key(&mut h, egui::Key::Delete, egui::Modifiers::NONE);
    key(&mut h, egui::Key::Z, egui::Modifiers::COMMAND);
    assert_eq!(editor_len(&h), edited, "a key behind the dialog edited the model");
    h.app.confirm = None;
    key(&mut h, egui::Key::Delete, egui::Modifiers::NONE);
    assert_eq!(editor_len(&h), edited - 216, "without the dialog Delete deletes");
    let _ = std::fs::remove_dir_all(&dir);
}
