//! `unilift bench --click`: click ⇒ instance id ⇒ selection ⇒ highlighted frame, through the
//! real app (offscreen harness, render thread, one-pixel pick, selection bitset, display pass), on a synthetic
//! segmented model.

use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use eframe::egui;

use super::offscreen::Harness;
use super::training_thread::Source;
use super::window::AppOptions;
use crate::cli::bench::median;
use crate::gpu::GpuContext;

pub struct ClickTiming {
    pub gaussians: usize,
    pub width: u32,
    pub height: u32,
    /// Medians in ms: release ⇒ selection made; selection ⇒ highlighted frame finished; total.
    pub pick_ms: f64,
    pub frame_ms: f64,
    pub total_ms: f64,
    /// The render thread's own smoothed frame time (forward + present) for comparison.
    pub render_ms: f64,
    /// Median click ⇒ the exact frame (rendered with the tinted overlay).
    pub exact_ms: f64,
    pub reps: usize,
}

pub fn time_clicks(ctx: &GpuContext, gaussians: usize, side: u32, reps: usize) -> anyhow::Result<ClickTiming> {
    const OBJECTS: usize = 8;
    let (cloud, codebook) = super::synthetic::segmented_tiles(OBJECTS, gaussians.div_ceil(OBJECTS));
    let dir = std::env::temp_dir().join(format!("unilift-click-bench-{}", std::process::id()));
    super::synthetic::write_run(&dir, &cloud, &codebook)?;
    let timeout = Duration::from_secs(600);
    let click_timeout = Duration::from_secs(60);
    // A window whose viewport area is about square, so the free camera renders side × side.
    let options = AppOptions { max_side: side, autostart: false, ..AppOptions::default() };
    let mut h = Harness::new(ctx, 1160, 700, options);
    h.app.open(Source::Model { path: dir.clone() });
    let opened = h.run_until(timeout, Duration::from_millis(20), |app| app.session.as_ref().is_some_and(|s| s.editor.is_some()));
    if !opened {
        bail!("the synthetic model did not open: {}", h.app.status.0);
    }
    // A click opens the Edit panel; open it now so the viewport keeps its size while timing.
    if let Some(session) = h.app.session.as_mut() {
        session.side_tab = super::window::SideTab::Edit;
    }
    h.settle(timeout);
    eprintln!("opened {} Gaussians; timing {reps} clicks", cloud.len());
    // Where each object is: the ids view.
    h.app.options.mode = crate::cli::render::Mode::Ids;
    h.settle(timeout);
    let ids = h.viewport_pixels()?;
    h.app.options.mode = crate::cli::render::Mode::Rgb;
    h.settle(timeout);
    // Interior pixels (a 5×5 block of one id), so no click lands on an object's faint rim.
    let (w, hgt) = ids.dimensions();
    let targets: Vec<(u32, u32)> = (0..OBJECTS as u32)
        .filter_map(|k| {
            let [r, g, b] = crate::cli::render::palette(k);
            let is_k = |x: u32, y: u32| {
                let p = ids.get_pixel(x, y);
                (p[0], p[1], p[2]) == (r, g, b)
            };
            (2..hgt.saturating_sub(2)).flat_map(|y| (2..w.saturating_sub(2)).map(move |x| (x, y))).find(|&(x, y)| (0..5).all(|dy| (0..5).all(|dx| is_k(x + dx - 2, y + dy - 2))))
        })
        .collect();
    if targets.len() < 2 {
        bail!("fewer than two objects are visible");
    }
    let info = h.app.viewport_info().context("no viewport")?;
    let rect = h.app.session.as_ref().and_then(|s| s.image_rect).context("no viewport image")?;
    let (mut picks, mut frames, mut totals, mut exact) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for rep in 0..reps + 1 {
        let (x, y) = targets[rep % targets.len()];
        let pos = super::window::point_of(rect, (info.width, info.height), (x as f32 + 0.5, y as f32 + 0.5));
        let button = |pressed| egui::Event::PointerButton { pos, button: egui::PointerButton::Primary, pressed, modifiers: Default::default() };
        h.step_with(vec![egui::Event::PointerMoved(pos)]);
        h.step_with(vec![button(true)]);
        let before = selection(&h);
        let frames0 = h.app.viewport_info().map(|i| i.frames).unwrap_or(0);
        let t0 = Instant::now();
        // The release frame registers the click and sends the pick.
        h.step_with(vec![button(false)]);
        while selection(&h) == before {
            if t0.elapsed() > click_timeout {
                bail!("the click selected nothing: {}", h.app.status.0);
            }
            std::thread::sleep(Duration::from_micros(200));
            h.step();
        }
        let t1 = Instant::now();
        // That frame handed the highlight to the render thread: wait for the frame showing it
        // (the instant display-pass tint), then for the exact frame rendered with the overlay.
        h.app.wait_for_selection(timeout);
        let t2 = Instant::now();
        h.app.wait_for_viewport(timeout);
        let t3 = Instant::now();
        if std::env::var_os("UNILIFT_CLICK_DEBUG").is_some() {
            let frames = h.app.viewport_info().map(|i| i.frames).unwrap_or(0) - frames0;
            let i = h.app.viewport_info().unwrap_or_default();
            eprintln!("click {rep} at {x},{y}: {:.1} + {:.1} ms, {frames} frames rendered, frame {}x{}", (t1 - t0).as_secs_f64() * 1e3, (t2 - t1).as_secs_f64() * 1e3, i.width, i.height);
        }
        // The first click compiles nothing new, but skip it anyway (first overlay upload).
        if rep > 0 {
            picks.push((t1 - t0).as_secs_f64() * 1e3);
            frames.push((t2 - t1).as_secs_f64() * 1e3);
            totals.push((t2 - t0).as_secs_f64() * 1e3);
            exact.push((t3 - t0).as_secs_f64() * 1e3);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(ClickTiming { gaussians: cloud.len(), width: info.width, height: info.height, pick_ms: median(picks), frame_ms: median(frames), total_ms: median(totals), render_ms: h.app.viewport_info().map(|i| i.frame_ms).unwrap_or(f64::NAN), exact_ms: median(exact), reps })
}

fn selection(h: &Harness) -> Vec<usize> {
    h.app.session.as_ref().and_then(|s| s.editor.as_ref()).map(|e| e.selection.indices().to_vec()).unwrap_or_default()
}
