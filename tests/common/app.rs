//! The viewer's offscreen harness in tests: scenes and models to open, clicks and keys, and what
//! the editor holds (tests/app.rs and tests/app_edits.rs).

use std::path::{Path, PathBuf};
use std::time::Duration;

use eframe::egui;
use unilift::app::offscreen::Harness;
use unilift::app::training_thread::{RunState, Source};
use unilift::app::window::AppOptions;
use unilift::synth::SynthConfig;

pub const TIMEOUT: Duration = Duration::from_secs(600);

/// Waits for interactive work (a click's pick), far longer than it takes on lavapipe.
pub const SHORT: Duration = Duration::from_secs(60);

pub const TICK: Duration = Duration::from_millis(20);

pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("unilift-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

pub fn tiny_scene(dir: &Path) -> PathBuf {
    let scene = dir.join("scene");
    unilift::synth::generate(&SynthConfig::from_preset("tiny", 0).unwrap(), &scene).unwrap();
    scene
}

pub fn state(h: &Harness) -> Option<RunState> {
    h.app.session.as_ref().map(|s| s.state)
}

/// Spread of the luminance over the image, and the share of distinct grey levels.
pub fn spread(img: &image::RgbaImage) -> (f64, usize) {
    let lum: Vec<f64> = img.pixels().map(|p| (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0).collect();
    let mean = lum.iter().sum::<f64>() / lum.len() as f64;
    let std = (lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lum.len() as f64).sqrt();
    let mut levels: Vec<u8> = lum.iter().map(|l| *l as u8).collect();
    levels.sort_unstable();
    levels.dedup();
    (std, levels.len())
}

/// The iteration count once it holds still for 0.5 s (a step in flight may still finish), or
/// None if it keeps moving for 30 s.
pub fn iterations_stop(h: &mut Harness) -> Option<u32> {
    let mut last = h.app.session.as_ref()?.iteration();
    for _ in 0..60 {
        h.run_until(Duration::from_millis(500), TICK, |_| false);
        let now = h.app.session.as_ref()?.iteration();
        if now == last {
            return Some(now);
        }
        last = now;
    }
    None
}

/// A run folder `dir/name` with `objects` tile objects of `per_object` Gaussians (ids 0, 1, ...;
/// see `app::synthetic`).
pub fn tiles_run(dir: &Path, name: &str, objects: usize, per_object: usize) -> (PathBuf, unilift::model::GaussianCloud) {
    let (cloud, codebook) = unilift::app::synthetic::segmented_tiles(objects, per_object);
    let run = dir.join(name);
    unilift::app::synthetic::write_run(&run, &cloud, &codebook).unwrap();
    (run, cloud)
}

/// A run folder with three tile objects of 216 Gaussians (ids 0, 1, 2).
pub fn cube_run(dir: &Path) -> (PathBuf, unilift::model::GaussianCloud) {
    tiles_run(dir, "cubes", 3, 216)
}

/// The viewer (1400×700) with the cube model of [`cube_run`] open and its editor ready.
pub fn open_cubes(gpu: &'static unilift::gpu::GpuContext, dir: &Path, options: AppOptions) -> (Harness, unilift::model::GaussianCloud) {
    let (run, cloud) = cube_run(dir);
    let mut h = Harness::new(gpu, 1400, 700, options);
    open_model(&mut h, run);
    (h, cloud)
}

pub fn ids_of(cloud: &unilift::model::GaussianCloud) -> Vec<u32> {
    unilift::edit::instance_ids(cloud, unilift::scene::MaskLevel::Object).unwrap()
}

pub fn selection_of(ids: &[u32], wanted: &[u32]) -> Vec<usize> {
    (0..ids.len()).filter(|&g| wanted.contains(&ids[g])).collect()
}

pub fn open_model(h: &mut Harness, path: PathBuf) {
    h.app.open(Source::Model { path });
    assert!(h.run_until(TIMEOUT, TICK, |app| app.session.as_ref().is_some_and(|s| s.editor.is_some())), "no editor: {:?}", state(h));
    h.settle(TIMEOUT);
}

/// An interior pixel of each object in the ids view (its 5×5 neighbourhood all shows the
/// object's palette colour).
pub fn object_pixels(img: &image::RgbaImage, objects: u32) -> Vec<(u32, u32)> {
    (0..objects)
        .map(|k| {
            let [r, g, b] = unilift::cli::render::palette(k);
            let is_k = |x: u32, y: u32| {
                let p = img.get_pixel(x, y);
                (p[0], p[1], p[2]) == (r, g, b)
            };
            let (w, h) = img.dimensions();
            (2..h - 2)
                .flat_map(|y| (2..w - 2).map(move |x| (x, y)))
                .find(|&(x, y)| (0..5).all(|dy| (0..5).all(|dx| is_k(x + dx - 2, y + dy - 2))))
                .unwrap_or_else(|| panic!("object {k} is not visible in the ids view"))
        })
        .collect()
}

pub fn click(h: &mut Harness, pixel: (u32, u32), modifiers: egui::Modifiers) {
    let info = h.app.viewport_info().unwrap();
    let rect = h.app.session.as_ref().unwrap().image_rect.unwrap();
    let pos = unilift::app::window::point_of(rect, (info.width, info.height), (pixel.0 as f32 + 0.5, pixel.1 as f32 + 0.5));
    let button = |pressed| egui::Event::PointerButton { pos, button: egui::PointerButton::Primary, pressed, modifiers };
    h.step_with(vec![egui::Event::PointerMoved(pos)]);
    h.step_with(vec![button(true)]);
    h.step_with(vec![button(false)]);
}

pub fn selected(h: &Harness) -> Vec<usize> {
    h.app.session.as_ref().and_then(|s| s.editor.as_ref()).map(|e| e.selection.indices().to_vec()).unwrap_or_default()
}

pub fn key(h: &mut Harness, key: egui::Key, modifiers: egui::Modifiers) {
    h.step_with(vec![egui::Event::Key { key, physical_key: None, pressed: true, repeat: false, modifiers }]);
}

pub fn editor_len(h: &Harness) -> usize {
    h.app.session.as_ref().unwrap().editor.as_ref().unwrap().cloud().len()
}

pub fn editor(h: &Harness) -> &unilift::app::editor::Editor {
    h.app.session.as_ref().unwrap().editor.as_ref().unwrap()
}

pub fn editor_mut(h: &mut Harness) -> &mut unilift::app::editor::Editor {
    h.app.session.as_mut().unwrap().editor.as_mut().unwrap()
}
