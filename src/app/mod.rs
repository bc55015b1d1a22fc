//! The viewer (feature `gui`): watch a scene train live, look at any model, snap to the training
//! cameras. eframe/egui on the same wgpu device that trains.
//!
//! - [`training_thread`]: the one channel to training (commands in, stats and snapshots out).
//! - [`viewport`]: the render thread and the present kernel that feed the 3D view's texture.
//! - [`viewer`]: orbit / fly camera math.
//! - [`editor`]: selection, edits with undo/redo, object list state.
//! - [`window`]: the app's state and per-frame logic; `panels`: the UI around the viewport.
//! - [`offscreen`]: the app without a window (screenshots, tests); [`screenshot`]: the command.

pub mod click_bench;
pub mod editor;
pub mod gizmo;
pub mod navigation_bench;
pub mod offscreen;
mod frame_blit;
mod panels;
pub mod recent;
pub mod screenshot;
pub mod synthetic;
pub mod termination;
pub mod training_thread;
pub mod viewer;
pub mod viewport;
pub mod window;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::bail;
use eframe::egui;
use eframe::egui_wgpu;

use crate::gpu::GpuContext;
use training_thread::Source;
use window::{AppOptions, ViewerApp};

pub use screenshot::ScreenshotArgs;

/// The scene `unilift` opens without arguments.
pub const DEMO_PRESET: &str = "messy-25";

/// Device features the kernels use when the adapter has them (eframe's default device asks for none).
const WANTED_FEATURES: wgpu::Features = wgpu::Features::SHADER_FLOAT32_ATOMIC
    .union(wgpu::Features::SUBGROUP)
    .union(wgpu::Features::TIMESTAMP_QUERY)
    .union(wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS);

#[derive(clap::Args, Debug, Clone)]
pub struct ViewArgs {
    /// A scene folder (trained live), a run folder (paused at its checkpoint, ready to train
    /// on, when the scene it names is found; else its point_cloud.ply is shown) or a model file
    /// (PLY, SPZ, .splat or SOG; a SOG folder, or its meta.json).
    pub path: PathBuf,
    /// Training iterations [default: 30000, or the config file's].
    #[arg(long)]
    pub iters: Option<u32>,
    /// JSON file with `TrainConfig` fields (as `unilift train --config`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Resize training images so the longer side is at most this many pixels.
    #[arg(long, value_parser = crate::cli::parse_training_side)]
    pub max_side: Option<u32>,
    /// Image folder inside the scene (e.g. `images_4`).
    #[arg(long)]
    pub images: Option<String>,
    /// Test-view PSNR every N training iterations (0 = never). Unlike `train --eval-every`,
    /// which holds out every N-th view, the test views here are `train`'s defaults
    /// (`splits.json`, `transforms_test.json`, else every 8th view).
    #[arg(long, default_value_t = 200)]
    pub eval_every: u32,
    /// Load the scene but wait for Start.
    #[arg(long)]
    pub paused: bool,
    /// GPU adapter: index or part of the name (see `unilift adapters`).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// A run folder (with a model file or a checkpoint), SOG folder or model file is shown; any
/// other folder is a scene to train.
pub fn classify(path: &Path, options: &AppOptions) -> anyhow::Result<Source> {
    if !path.exists() {
        bail!("{}: no such file or folder", path.display());
    }
    // A folder's model file (a run's point_cloud.ply or a SOG folder's meta.json), or a run
    // stopped before it wrote one (its checkpoint only).
    if path.is_file() || crate::model::model_path(path).is_file() || path.join(crate::cli::train::CHECKPOINT_FILE).is_file() {
        return Ok(Source::Model { path: path.to_path_buf() });
    }
    Ok(Source::Scene { path: path.to_path_buf(), options: options.load.clone(), config: Box::new(options.config.clone()) })
}

/// `unilift view PATH`.
pub fn run_view(args: &ViewArgs) -> anyhow::Result<()> {
    // A wrong path is the first thing to say, display or not.
    if !args.path.exists() {
        bail!("{}: no such file or folder", args.path.display());
    }
    check_display()?;
    let mut options = AppOptions { eval_every: args.eval_every, autostart: !args.paused, ..AppOptions::default() };
    if let Some(p) = &args.config {
        // Over the viewer's defaults (codebook terms on sampled pixels), not `train`'s.
        options.config = crate::cli::train::read_config_over(&options.config, p)?;
    }
    if let Some(i) = args.iters {
        options.config.iterations = i;
    }
    options.config.validate().map_err(|e| anyhow::anyhow!("invalid configuration: {e}"))?;
    options.load.max_side = args.max_side;
    options.load.images_dir = args.images.clone();
    let source = classify(&args.path, &options)?;
    run_window(source, options, args.adapter.clone())
}

/// `unilift` without arguments: the demo scene, training.
pub fn run_default() -> anyhow::Result<()> {
    check_display()?;
    let scene = crate::cli::demo::demo_scene(DEMO_PRESET, None)?;
    let options = AppOptions::default();
    let source = classify(&scene, &options)?;
    run_window(source, options, None)
}

/// Winit would fail later with a less helpful message.
fn check_display() -> anyhow::Result<()> {
    let unix_desktop = cfg!(all(unix, not(target_os = "macos"), not(target_os = "android")));
    let set = |v: &str| std::env::var_os(v).is_some_and(|s| !s.is_empty());
    if unix_desktop && !set("DISPLAY") && !set("WAYLAND_DISPLAY") {
        bail!("{}", no_display_help("neither DISPLAY nor WAYLAND_DISPLAY is set"));
    }
    Ok(())
}

fn no_display_help(reason: &str) -> String {
    format!(
        "the viewer needs a display ({reason}).\n\
         Without one, use the headless commands:\n  \
         unilift train SCENE --out RUN      train a scene folder\n  \
         unilift render RUN --scene SCENE --out DIR   render a trained model to PNG\n  \
         unilift demo                       generate, train and render the demo scene\n  \
         unilift screenshot [SCENE|RUN]     a PNG of the viewer, rendered offscreen"
    )
}

fn run_window(source: Source, options: AppOptions, adapter: Option<String>) -> anyhow::Result<()> {
    let mut setup = egui_wgpu::WgpuSetupCreateNew::without_display_handle();
    setup.native_adapter_selector = Some(Arc::new(move |adapters, surface| pick_adapter(adapters, surface, adapter.as_deref())));
    // The kernels' features and the adapter's full limits (storage bindings, workgroup memory).
    setup.device_descriptor = Arc::new(|adapter| wgpu::DeviceDescriptor {
        label: Some("unilift viewer"),
        required_features: adapter.features() & WANTED_FEATURES,
        required_limits: adapter.limits(),
        ..Default::default()
    });
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default().with_title("unilift").with_inner_size([1400.0, 860.0]),
        wgpu_options: egui_wgpu::WgpuConfiguration { wgpu_setup: egui_wgpu::WgpuSetup::CreateNew(setup), ..Default::default() },
        // Dithering is per-pixel work at every repaint, which a software renderer pays in full.
        dithering: false,
        ..Default::default()
    };
    // The signal flag, once the window's creator installed it: a run ended by one exits 130.
    let signalled: Arc<std::sync::Mutex<Option<Arc<std::sync::atomic::AtomicBool>>>> = Arc::default();
    let seen = signalled.clone();
    let result = eframe::run_native(
        "unilift",
        native,
        Box::new(move |cc| {
            let rs = cc.wgpu_render_state.as_ref().ok_or("eframe started without its wgpu renderer")?;
            let gpu = GpuContext::from_device(rs.device.clone(), rs.queue.clone(), rs.adapter.get_info(), rs.device.features())?;
            eprintln!("GPU: {}", gpu.describe());
            let mut app = ViewerApp::new(&gpu, &rs.renderer, rs.target_format, &cc.egui_ctx, options, recent::RecentFiles::load_default());
            let ctx = cc.egui_ctx.clone();
            if let Some(flag) = termination::install(move || ctx.request_repaint()) {
                *signalled.lock().unwrap_or_else(|e| e.into_inner()) = Some(flag.clone());
                app.end_on_signal(flag, termination::recovery_root());
            }
            app.open(source);
            Ok(Box::new(WindowApp(app)))
        }),
    );
    let result = result.map_err(|e| anyhow::anyhow!("{}", no_display_help(&format!("opening the window failed: {e}"))));
    let flag = seen.lock().unwrap_or_else(|e| e.into_inner()).clone();
    if result.is_ok() && flag.is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst)) {
        std::process::exit(termination::EXIT_STATUS);
    }
    result
}

/// Vulkan/Metal/DX12 adapters that can present to the window, best first (as `GpuContext::new`);
/// `wanted` matches an index or part of the name.
fn pick_adapter(adapters: &[wgpu::Adapter], surface: Option<&wgpu::Surface<'_>>, wanted: Option<&str>) -> Result<wgpu::Adapter, String> {
    let rank = |t: wgpu::DeviceType| match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    let mut usable: Vec<&wgpu::Adapter> = adapters
        .iter()
        .filter(|a| a.get_info().backend != wgpu::Backend::Gl)
        .filter(|a| surface.is_none_or(|s| a.is_surface_supported(s)))
        .collect();
    if let Some(w) = wanted {
        let by_index = w.parse::<usize>().ok().and_then(|i| usable.get(i).copied());
        let found = by_index.or_else(|| usable.iter().copied().find(|a| a.get_info().name.to_lowercase().contains(&w.to_lowercase())));
        return found.cloned().ok_or_else(|| format!("no adapter that can show a window matches `{w}`"));
    }
    usable.sort_by_key(|a| rank(a.get_info().device_type));
    usable.first().map(|a| (*a).clone()).ok_or_else(|| {
        "no Vulkan/Metal/DX12 adapter can show a window; on Debian/Ubuntu without a GPU install lavapipe: \
         `apt-get install mesa-vulkan-drivers libvulkan1`"
            .to_string()
    })
}

struct WindowApp(ViewerApp);

impl eframe::App for WindowApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.0.ui(ui);
    }

    fn clear_color(&self, visuals: &egui::Visuals) -> [f32; 4] {
        panels::clear_color(visuals)
    }
}
