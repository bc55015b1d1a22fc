//! `unilift screenshot`: trains a scene (or opens a model) in the offscreen viewer and writes a
//! PNG of the whole window. Optionally measures the viewport frame rate while training runs.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

use super::offscreen::Harness;
use super::training_thread::{Command, RunState};
use super::window::{AppOptions, ViewRef};
use crate::cli::render::Mode;

#[derive(clap::Args, Debug, Clone)]
pub struct ScreenshotArgs {
    /// Scene folder (trained first), run folder or model file [default: the demo scene].
    pub source: Option<PathBuf>,
    /// The viewport's view.
    #[arg(long, value_enum, default_value_t = Mode::Rgb)]
    pub mode: Mode,
    /// Training iterations before the picture (scene folders).
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..))]
    pub iters: u32,
    /// The PNG to write (missing folders are created).
    #[arg(long, default_value = "screenshots/app.png")]
    pub out: PathBuf,
    /// Window width in pixels (64 up to the GPU's largest texture side).
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    /// Window height in pixels (as `--width`).
    #[arg(long, default_value_t = 800)]
    pub height: u32,
    /// Snap the viewport to this training view (photo beside the render) instead of the free camera.
    #[arg(long)]
    pub view: Option<usize>,
    /// With `--view`: the view's instance masks beside the render instead of the photo.
    #[arg(long, requires = "view")]
    pub masks: bool,
    /// Longer side of the free-camera render in pixels (as the viewer's viewport; the training
    /// images are resized by `--image-max-side`; 16 to 8192).
    #[arg(long, default_value_t = 512, value_parser = crate::cli::parse_image_size)]
    pub max_side: u32,
    /// Resize training images so the longer side is at most this many pixels.
    #[arg(long, value_parser = crate::cli::parse_training_side)]
    pub image_max_side: Option<u32>,
    /// After the picture, keep training and print the viewport frame rate over this many seconds
    /// (the camera orbits every frame).
    #[arg(long, value_parser = crate::cli::parse_seconds, allow_hyphen_values = true)]
    pub measure_fps: Option<f64>,
    /// Select these object-level instance ids (highlighted) and show the Edit panel.
    #[arg(long, value_delimiter = ',')]
    pub select: Vec<u32>,
    /// With `--select`: then "Drop strays" (the Edit panel's button).
    #[arg(long, requires = "select")]
    pub drop_strays: bool,
    /// GPU adapter: index or part of the name (see `unilift adapters`).
    #[arg(long)]
    pub adapter: Option<String>,
}

pub fn run(args: &ScreenshotArgs) -> anyhow::Result<()> {
    let gpu = crate::cli::gpu(args.adapter.as_deref())?;
    if !args.out.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
        bail!("{}: screenshots are PNG files; name it .png", args.out.display());
    }
    let largest = gpu.limits.max_texture_dimension_2d;
    if !(64..=largest).contains(&args.width) || !(64..=largest).contains(&args.height) {
        bail!("--width and --height must be between 64 and {largest} pixels on this GPU (got {}×{})", args.width, args.height);
    }
    let path = match &args.source {
        Some(p) => p.clone(),
        None => crate::cli::demo::demo_scene(super::DEMO_PRESET, None)?,
    };
    let mut options = AppOptions { eval_every: 100, max_side: args.max_side, mode: args.mode, ..AppOptions::default() };
    options.config.iterations = args.iters.max(1);
    options.load.max_side = args.image_max_side;
    let source = super::classify(&path, &options)?;
    let trains = source.trains();
    let mut h = Harness::new(&gpu, args.width, args.height, options);
    h.app.open(source);

    let started = Instant::now();
    // Done loading or training, and the model itself has arrived (the state message can come
    // before the snapshot: a picture then would show "loading…").
    let settled = h.run_until(Duration::from_secs(3600), Duration::from_millis(50), |app| {
        app.session.as_ref().is_some_and(|s| {
            // A reopened run that was not finished waits, paused at its checkpoint.
            let settled = matches!(s.state, RunState::Finished | RunState::ViewOnly | RunState::Stopped) || (!trains && s.state == RunState::Paused);
            s.state == RunState::Failed || (settled && s.snapshot.is_some())
        })
    });
    let session = h.app.session.as_ref().context("nothing was opened")?;
    if !settled || session.state == RunState::Failed {
        let why = h.app.error_popup.clone().unwrap_or_else(|| "did not load in time".into());
        // Most load errors name the file already.
        let name = path.display().to_string();
        if why.starts_with(&name) {
            bail!("{why}");
        }
        bail!("{name}: {why}");
    }
    if trains {
        eprintln!("trained {} iterations in {:.1} s", session.iteration(), started.elapsed().as_secs_f64());
    }
    // The last test-PSNR evaluation lands with the final snapshot; one more frame shows both.
    h.step();
    if let Some(index) = args.view {
        let session = h.app.session.as_mut().context("nothing is open")?;
        if session.view(ViewRef { test: false, index }).is_none() {
            match session.views(false).len() {
                0 => bail!("--view {index}: {} has no training views (a model file has no cameras: open its run, or a scene)", path.display()),
                n => bail!("--view {index}: there are {n} training views (--view 0 to {}, in file-name order)", n - 1),
            }
        }
        if args.masks && session.view(ViewRef { test: false, index }).is_some_and(|v| v.masks.is_empty()) {
            bail!("--masks: training view {index} of {} has no instance masks (the scene has no object_mask* folder); nothing written", path.display());
        }
        session.snap_to(ViewRef { test: false, index });
        session.beside_masks = args.masks;
        if args.masks {
            // A mask file that does not read would picture its error text.
            let ctx = h.egui.clone();
            if let Some((_, Err(e))) = h.app.session.as_mut().and_then(|s| s.mask_image(&ctx, ViewRef { test: false, index })) {
                bail!("--masks: {e}; nothing written");
            }
        }
    }
    if !args.select.is_empty() {
        let session = h.app.session.as_mut().context("nothing is open")?;
        // As `export --ids`: unknown ids are an error that lists the ids there are.
        let editor = session.editor.as_ref().context("--select: the model is not open for editing")?;
        crate::edit::Selection::by_ids(editor.cloud(), crate::scene::MaskLevel::Object, &args.select).context("--select")?;
        session.side_tab = super::window::SideTab::Edit;
        for (i, &id) in args.select.iter().enumerate() {
            let mode = if i == 0 { super::editor::ClickMode::Replace } else { super::editor::ClickMode::Add };
            h.app.edit_with_status(super::window::EditAction::SelectObject(id, mode));
        }
        if args.drop_strays {
            h.app.edit_with_status(super::window::EditAction::DropStrays);
        }
        h.step();
    }
    h.settle(Duration::from_secs(60));
    // A viewport that could not draw the model (a GPU limit) would picture only a placeholder.
    if let Some(err) = h.app.session.as_ref().and_then(|s| s.viewport.info().error) {
        bail!("{}: {err}", path.display());
    }
    // A mode the model cannot show (ids without features, uncertainty without a snapped view)
    // falls back to colour in the viewer; a screenshot asked for that mode must not pass for it.
    if let Some(note) = h.app.session.as_ref().and_then(|s| s.viewport.info().note) {
        let mode = if args.mode == Mode::Rgb { String::new() } else { format!("--mode {}: ", format!("{:?}", args.mode).to_lowercase()) };
        let has_views = h.app.session.as_ref().is_some_and(|s| !s.views(false).is_empty());
        let hint = match note {
            super::viewport::ModeNote::NeedsTrainingView if has_views => " (--view N snaps to training view N)",
            super::viewport::ModeNote::NeedsTrainingView => " (a model file has no training views: open its run, or a scene, with --view N)",
            _ => "",
        };
        bail!("{}: {mode}{}{hint}; nothing written", path.display(), note.reason());
    }
    let image = h.render()?;
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        crate::cli::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut png = Vec::new();
    image.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    crate::cli::write_atomic(&args.out, &png).with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!("wrote {}", args.out.display());

    if let Some(seconds) = args.measure_fps {
        measure_fps(&mut h, seconds, trains)?;
    }
    Ok(())
}

/// Orbits the camera every frame for `seconds` while training continues, and reports how many
/// viewport frames the render thread finished.
fn measure_fps(h: &mut Harness, seconds: f64, trains: bool) -> anyhow::Result<()> {
    let session = h.app.session.as_mut().context("nothing is open")?;
    if trains {
        session.set_iterations(10_000_000);
        session.send(Command::Resume);
    }
    session.unsnap();
    let start_iteration = session.iteration();
    let frames_before = session.viewport.info().frames;
    let started = Instant::now();
    let mut ui_frames = 0u64;
    while started.elapsed().as_secs_f64() < seconds {
        if let Some(cam) = h.app.session.as_mut().and_then(|s| s.camera.as_mut()) {
            cam.rotate(3.0, 0.0);
        }
        h.step();
        ui_frames += 1;
        // Like a display's frame pacing: the UI does not wait for the viewport.
        std::thread::sleep(Duration::from_millis(10));
    }
    let elapsed = started.elapsed().as_secs_f64();
    let session = h.app.session.as_ref().context("nothing is open")?;
    let info = session.viewport.info();
    let frames = info.frames - frames_before;
    let iterations = session.iteration() - start_iteration;
    println!(
        "viewport: {frames} frames in {elapsed:.1} s = {:.1} fps at {}x{} with {} Gaussians ({:.0} ms per frame); UI {:.0} frames/s; training {:.2} it/s meanwhile",
        frames as f64 / elapsed,
        info.width,
        info.height,
        info.num_gaussians,
        info.frame_ms,
        ui_frames as f64 / elapsed,
        iterations as f64 / elapsed
    );
    if let Some(err) = &h.app.error_popup {
        eprintln!("while measuring: {err}");
    }
    if trains {
        h.app.send(Command::Stop);
    }
    Ok(())
}
