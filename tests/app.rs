//! The viewer offscreen (its own harness: egui painted by egui-wgpu on the shared device): a tiny
//! generated scene trains through the training channel, every render mode gives a real picture,
//! saving and exporting go through the channel, and bad input leaves an error, not a crash.

#![cfg(feature = "gui")]

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use eframe::egui;
use unilift::app::offscreen::Harness;
use unilift::app::training_thread::{Command, RunState, Source};
use unilift::app::window::{AppOptions, Confirm, ViewRef};
use unilift::cli::render::Mode;
use unilift::synth::SynthConfig;

const TIMEOUT: Duration = Duration::from_secs(600);
const TICK: Duration = Duration::from_millis(20);

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("unilift-app-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn tiny_scene(dir: &Path) -> PathBuf {
    let scene = dir.join("scene");
    unilift::synth::generate(&SynthConfig::from_preset("tiny", 0).unwrap(), &scene).unwrap();
    scene
}

fn options(iterations: u32) -> AppOptions {
    let mut o = AppOptions { eval_every: 10, max_side: 128, ..AppOptions::default() };
    o.config.iterations = iterations;
    o
}

fn state(h: &Harness) -> Option<RunState> {
    h.app.session.as_ref().map(|s| s.state)
}

/// Spread of the luminance over the image, and the share of distinct grey levels.
fn spread(img: &image::RgbaImage) -> (f64, usize) {
    let lum: Vec<f64> = img.pixels().map(|p| (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0).collect();
    let mean = lum.iter().sum::<f64>() / lum.len() as f64;
    let std = (lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lum.len() as f64).sqrt();
    let mut levels: Vec<u8> = lum.iter().map(|l| *l as u8).collect();
    levels.sort_unstable();
    levels.dedup();
    (std, levels.len())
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
    let ui = h.render().unwrap();
    assert_eq!(ui.dimensions(), (900, 600));
    assert!(spread(&ui).0 > 5.0, "the window picture is blank");

    // Snapping to a training camera renders at that camera's resolution.
    h.app.options.mode = Mode::Rgb;
    let cam = h.app.session.as_ref().unwrap().view(ViewRef { test: false, index: 1 }).unwrap().camera.clone();
    h.app.session.as_mut().unwrap().snap_to(ViewRef { test: false, index: 1 });
    h.settle(TIMEOUT);
    let info = h.app.viewport_info().unwrap();
    assert_eq!((info.width, info.height), (cam.width, cam.height));

    // Save and export go through the channel; the run folder and PLY can be opened again.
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

    h.app.open(Source::Model { path: ply });
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::ViewOnly && s.snapshot.is_some())));
    h.settle(TIMEOUT);
    assert!(spread(&h.viewport_pixels().unwrap()).0 > 8.0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn pause_resume_and_stop_through_the_channel() {
    let Some(gpu) = common::gpu::context() else { return };
    let dir = temp_dir("pause");
    let scene = tiny_scene(&dir);
    let mut h = Harness::new(gpu, 640, 480, AppOptions { autostart: false, ..options(100_000) });
    let source = h.app.scene_source(scene);
    h.app.open(source);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Ready)));
    h.app.send(Command::Start);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() >= 3)));
    h.app.send(Command::Pause);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused)));
    // Paused: no more steps (after the messages in flight).
    h.run_until(Duration::from_millis(300), TICK, |_| false);
    let paused_at = h.app.session.as_ref().unwrap().iteration();
    h.run_until(Duration::from_millis(500), TICK, |_| false);
    assert_eq!(h.app.session.as_ref().unwrap().iteration(), paused_at);
    h.app.send(Command::Resume);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.iteration() > paused_at)));
    h.app.send(Command::Stop);
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Stopped)));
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
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();

    let mut h = Harness::new(gpu, 640, 480, options(10));
    for source in [h.app.scene_source(bad_scene), Source::Model { path: bad_ply.clone() }, h.app.scene_source(empty)] {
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
