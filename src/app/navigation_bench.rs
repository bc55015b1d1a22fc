//! `unilift bench --navigate`: viewport frame rate while training runs. The real app, driven
//! offscreen, trains the demo scene (with its three mask levels: 48 feature channels) from an
//! initial cloud of a fixed size (no densification, so the count stays put) while the mouse
//! orbits the camera; every UI frame that receives a new viewport frame is painted, as a window
//! would.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use eframe::egui;

use super::offscreen::Harness;
use super::training_thread::{RunState, Source};
use super::window::AppOptions;
use crate::cli::bench::percentile;
use crate::gpu::GpuContext;

pub struct NavigationTiming {
    pub gaussians: usize,
    /// Size of most frames rendered while orbiting.
    pub width: u32,
    pub height: u32,
    /// Training alone (camera still): iterations per second.
    pub idle_its: f64,
    /// While orbiting: viewport frames per second, the median and 90th percentile time
    /// between frames, and training iterations per second.
    pub fps: f64,
    pub median_interval_ms: f64,
    pub p90_interval_ms: f64,
    pub orbit_its: f64,
    /// From the first camera motion to the first frame of the new view: one frame, plus what
    /// training still had on the GPU queue when the motion began.
    pub first_frame_ms: f64,
    /// Frames rendered at less than full resolution while orbiting.
    pub reduced_frames: usize,
    pub frames: usize,
    /// Median time to paint the window (egui, offscreen, read back) and the render thread's
    /// smoothed frame time at the end.
    pub paint_ms: f64,
    pub render_ms: f64,
    /// Paused runs only: median time to paint the window with nothing else on the GPU queue
    /// (the orbiting paint above includes waiting behind the render thread's frames).
    pub idle_paint_ms: Option<f64>,
    /// While orbiting (Linux): the process's CPU time per viewport frame, every thread (the
    /// CPU driver's included), and the share of the machine's CPU time the host stole. On a
    /// shared VM the frame rate swings with the host's load; CPU time per frame far less.
    pub cpu_ms_per_frame: Option<f64>,
    pub steal_share: Option<f64>,
}

/// CPU seconds: this process's (user + system, every thread), and the whole machine's total
/// and stolen time (`/proc/stat`). Linux only.
#[derive(Clone, Copy)]
struct CpuClock {
    process: f64,
    machine: f64,
    steal: f64,
}

/// `/proc` counts in clock ticks of 1/100 s (USER_HZ) on every Linux architecture in use.
const TICKS_PER_SECOND: f64 = 100.0;

fn cpu_clock() -> Option<CpuClock> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may hold spaces) start at the state, field 3.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok());
    let process = (ticks(11)? + ticks(12)?) / TICKS_PER_SECOND;
    let all = std::fs::read_to_string("/proc/stat").ok()?;
    let cpu: Vec<f64> = all.lines().next()?.split_whitespace().skip(1).take(8).filter_map(|v| v.parse().ok()).collect();
    if cpu.len() < 8 {
        return None;
    }
    Some(CpuClock { process, machine: cpu.iter().sum::<f64>() / TICKS_PER_SECOND, steal: cpu[7] / TICKS_PER_SECOND })
}

/// A copy of `scene` (links to its folders) whose sparse points are replicated with a small
/// jitter up to `count` points: the initial cloud then has `count` Gaussians.
fn scene_with_points(scene: &Path, count: usize, dir: &Path) -> anyhow::Result<()> {
    let sparse = scene.join("sparse").join("0");
    let text = std::fs::read_to_string(sparse.join("points3D.txt")).with_context(|| format!("reading {}", sparse.join("points3D.txt").display()))?;
    let points: Vec<Vec<&str>> =
        text.lines().filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty()).map(|l| l.split_whitespace().collect()).collect();
    if points.is_empty() {
        bail!("{}: no points to replicate", sparse.display());
    }
    let out_sparse = dir.join("sparse").join("0");
    std::fs::create_dir_all(&out_sparse)?;
    for entry in std::fs::read_dir(scene)? {
        let entry = entry?;
        if entry.file_name() != "sparse" {
            link(&entry.path(), &dir.join(entry.file_name()))?;
        }
    }
    for name in ["cameras.txt", "images.txt"] {
        link(&sparse.join(name), &out_sparse.join(name))?;
    }
    let mut out = String::with_capacity(count * 48);
    for i in 0..count {
        let p = &points[i % points.len()];
        let copy = (i / points.len()) as f32;
        // A few millimetres apart, deterministic.
        let jitter = |axis: f32| 0.004 * ((copy * 12.9898 + axis * 78.233 + i as f32 * 0.618).sin());
        let coord = |k: usize| p.get(k).and_then(|v| v.parse::<f32>().ok()).unwrap_or(0.0);
        let colour = |k: usize| p.get(k).copied().unwrap_or("128");
        out.push_str(&format!(
            "{} {} {} {} {} {} {} 0\n",
            i + 1,
            coord(1) + jitter(1.0),
            coord(2) + jitter(2.0),
            coord(3) + jitter(3.0),
            colour(4),
            colour(5),
            colour(6)
        ));
    }
    std::fs::write(out_sparse.join("points3D.txt"), out)?;
    Ok(())
}

fn link(from: &Path, to: &Path) -> anyhow::Result<()> {
    #[cfg(unix)]
    std::os::unix::fs::symlink(from, to).with_context(|| format!("linking {} to {}", to.display(), from.display()))?;
    #[cfg(not(unix))]
    {
        if from.is_dir() {
            bail!("--navigate needs symbolic links (Unix)");
        }
        std::fs::copy(from, to)?;
    }
    Ok(())
}

/// How training runs while the bench orbits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Training {
    /// Training waits while the camera moves (the app's default).
    Yields,
    /// Training never waits.
    Competes,
    /// Paused before orbiting (the viewport alone).
    Paused,
}

/// Orbits for `seconds` after as long with the camera still.
pub fn time_navigation(ctx: &GpuContext, gaussians: usize, side: u32, seconds: f64, mode: crate::cli::render::Mode, training: Training) -> anyhow::Result<NavigationTiming> {
    let demo = crate::cli::demo::demo_scene("messy-25", None)?;
    let dir: PathBuf = std::env::temp_dir().join(format!("unilift-navigate-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    scene_with_points(&demo, gaussians, &dir)?;
    let result = run(ctx, &dir, side, seconds, mode, training);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn run(ctx: &GpuContext, scene: &Path, side: u32, seconds: f64, mode: crate::cli::render::Mode, training: Training) -> anyhow::Result<NavigationTiming> {
    let timeout = Duration::from_secs(600);
    let yield_training = training == Training::Yields;
    let mut options = AppOptions { max_side: side, autostart: true, eval_every: 0, yield_training, mode, ..AppOptions::default() };
    options.config.densify_until = 0;
    options.config.iterations = 10_000_000;
    let source = Source::Scene { path: scene.to_path_buf(), options: options.load.clone(), config: Box::new(options.config.clone()) };
    let mut h = Harness::new(ctx, 1160, 700, options);
    h.app.open(source);
    let running = h.run_until(timeout, Duration::from_millis(20), |app| {
        app.session.as_ref().is_some_and(|s| s.state == RunState::Running && s.iteration() >= 3) && app.viewport_info().is_some_and(|i| i.frames > 0)
    });
    if !running {
        bail!("training did not start: {}", h.app.status.0);
    }
    h.settle(timeout);
    let iteration = |h: &Harness| h.app.session.as_ref().map_or(0, |s| s.iteration());
    let frames = |h: &Harness| h.app.viewport_info().map_or(0, |i| i.frames);
    let gaussians = h.app.viewport_info().map_or(0, |i| i.num_gaussians);

    // Camera still: training alone (plus the snapshots it sends).
    let (t0, it0) = (Instant::now(), iteration(&h));
    while t0.elapsed().as_secs_f64() < seconds {
        h.step();
        std::thread::sleep(Duration::from_millis(30));
    }
    let idle_its = (iteration(&h) - it0) as f64 / t0.elapsed().as_secs_f64();
    let mut idle_paint_ms = None;
    if training == Training::Paused {
        if let Some(s) = h.app.session.as_mut() {
            s.send(super::training_thread::Command::Pause);
        }
        h.run_until(timeout, Duration::from_millis(20), |app| app.session.as_ref().is_some_and(|s| s.state == RunState::Paused));
        h.settle(timeout);
        let mut paints = Vec::new();
        for _ in 0..7 {
            let t = Instant::now();
            h.render()?;
            paints.push(t.elapsed().as_secs_f64() * 1e3);
        }
        idle_paint_ms = Some(percentile(paints, 0.5));
    }

    // Orbit: a held primary button moving a few pixels every UI frame (60 Hz at most).
    let rect = h.app.session.as_ref().and_then(|s| s.image_rect).context("no viewport image")?;
    let centre = rect.center();
    let button = |pos, pressed| egui::Event::PointerButton { pos, button: egui::PointerButton::Primary, pressed, modifiers: Default::default() };
    h.step_with(vec![egui::Event::PointerMoved(centre), button(centre, true)]);
    let full = h.app.viewport_info().map(|i| (i.width, i.height)).unwrap_or_default();
    let (t1, it1, f1) = (Instant::now(), iteration(&h), frames(&h));
    let clock_before = cpu_clock();
    let (mut last_frames, mut last_frame_at) = (f1, Instant::now());
    let mut first_frame_ms = f64::NAN;
    let (mut intervals, mut reduced, mut sizes) = (Vec::new(), 0usize, std::collections::HashMap::new());
    let mut k = 0u32;
    let mut paints = Vec::new();
    let mut steps = Vec::new();
    while t1.elapsed().as_secs_f64() < seconds {
        let ui_frame = Instant::now();
        k += 1;
        // Back and forth across the viewport's centre.
        let dx = 40.0 * ((k as f32) * 0.1).sin();
        h.step_with(vec![egui::Event::PointerMoved(centre + egui::vec2(dx, 0.0))]);
        steps.push(ui_frame.elapsed().as_secs_f64() * 1e3);
        let now_frames = frames(&h);
        if now_frames != last_frames {
            let now = Instant::now();
            if last_frames != f1 {
                intervals.push((now - last_frame_at).as_secs_f64() * 1e3 / (now_frames - last_frames) as f64);
            } else {
                first_frame_ms = (now - t1).as_secs_f64() * 1e3;
            }
            last_frames = now_frames;
            last_frame_at = now;
            if let Some(i) = h.app.viewport_info() {
                if (i.width, i.height) != full {
                    reduced += 1;
                }
                *sizes.entry((i.width, i.height)).or_insert(0usize) += 1;
            }
            // A window repaints when the viewport has a new frame.
            let paint = Instant::now();
            h.render()?;
            paints.push(paint.elapsed().as_secs_f64() * 1e3);
        }
        if let Some(rest) = Duration::from_millis(16).checked_sub(ui_frame.elapsed()) {
            std::thread::sleep(rest);
        }
    }
    let elapsed = t1.elapsed().as_secs_f64();
    let clock_after = cpu_clock();
    if std::env::var_os("UNILIFT_NAV_DEBUG").is_some() {
        eprintln!("ui steps: {} median {:.1} ms p90 {:.1} ms; paints {} median {:.1} ms", steps.len(), percentile(steps.clone(), 0.5), percentile(steps, 0.9), paints.len(), percentile(paints.clone(), 0.5));
    }
    let paint_ms = percentile(paints, 0.5);
    let render_ms = h.app.viewport_info().map_or(f64::NAN, |i| i.frame_ms);
    let frame_count = frames(&h) - f1;
    let cpu = clock_before.zip(clock_after).map(|(a, b)| (b.process - a.process, b.machine - a.machine, b.steal - a.steal));
    let cpu_ms_per_frame = cpu.filter(|_| frame_count > 0).map(|(process, _, _)| process * 1e3 / frame_count as f64);
    let steal_share = cpu.filter(|&(_, machine, _)| machine > 0.0).map(|(_, machine, steal)| steal / machine);
    let orbit_its = (iteration(&h) - it1) as f64 / elapsed;
    h.step_with(vec![button(centre, false)]);
    let ((width, height), _) = sizes.into_iter().max_by_key(|(_, n)| *n).unwrap_or((full, 0));
    Ok(NavigationTiming {
        gaussians,
        width,
        height,
        idle_its,
        fps: frame_count as f64 / elapsed,
        median_interval_ms: percentile(intervals.clone(), 0.5),
        p90_interval_ms: percentile(intervals, 0.9),
        orbit_its,
        first_frame_ms,
        reduced_frames: reduced,
        frames: frame_count as usize,
        paint_ms,
        render_ms,
        idle_paint_ms,
        cpu_ms_per_frame,
        steal_share,
    })
}
