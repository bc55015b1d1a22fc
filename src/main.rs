//! The `unilift` command line.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "unilift",
    version,
    about = "Segmented 3D Gaussian Splatting from posed photos and 2D instance masks",
    long_about = "Segmented 3D Gaussian Splatting from posed photos and 2D instance masks.\n\n\
        `demo` runs everything on a generated scene. Headless jobs: `train` a scene folder, `render` a trained model, `bench` the GPU kernels, \
        `bench-seg` every segmentation method against the others, `cluster` a run's features with HDBSCAN, \
        `synth` benchmark scenes with ground truth, `eval` segmentation metrics, \
        `export` instances (or everything but them) to a PLY, SPZ, SOG or .splat file, `paste` a moved copy of instances into the scene, `move` instances, \
        `recolour` instances. \
        GPU work runs through wgpu (Vulkan/Metal/DX12); without a GPU install lavapipe \
        (`apt-get install mesa-vulkan-drivers`)."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Train a Gaussian Splatting model from a scene folder.
    Train(unilift::cli::train::TrainArgs),
    /// Render a trained model from a scene's cameras to PNG files.
    Render(unilift::cli::render::RenderArgs),
    /// Time the rasterizer, the sort, a guarded Adam step and training.
    Bench(unilift::cli::bench::BenchArgs),
    /// Train every segmentation method on generated scenes, score the test views and write a
    /// Markdown table like the paper's (mIoU, F-score, PQ^scene, LERF mIoU/mBIoU, time, it/s).
    BenchSeg(unilift::cli::bench_seg::BenchSegArgs),
    /// Recompute a run's codebooks by HDBSCAN on its per-Gaussian features (the clustering
    /// baseline's post-processing).
    Cluster(unilift::cli::train::ClusterArgs),
    /// The main job on a built-in scene: generate a synthetic room, train it segmented, render and score its test views.
    Demo(unilift::cli::demo::DemoArgs),
    /// Open the viewer on a scene folder (trains it live), a run folder or a model file (PLY, SPZ, .splat, SOG).
    #[cfg(feature = "gui")]
    View(unilift::app::ViewArgs),
    /// Render the viewer offscreen to a PNG (after training a scene for `--iters`).
    #[cfg(feature = "gui")]
    Screenshot(unilift::app::ScreenshotArgs),
    /// Write the Gaussians of some instance ids (or all but them, or all) to a PLY, SPZ, SOG or .splat file.
    Export(unilift::cli::edit::ExportArgs),
    /// Copy the Gaussians of some instance ids, move/rotate/scale the copy, add it to the scene.
    Paste(unilift::cli::edit::PasteArgs),
    /// Move, rotate or scale the Gaussians of some instance ids in place (optionally onto the surface below).
    Move(unilift::cli::edit::MoveArgs),
    /// Give the Gaussians of some instance ids another colour, keeping their shading.
    #[command(alias = "recolor")]
    Recolour(unilift::cli::edit::RecolourArgs),
    /// List the GPU adapters wgpu can use (for `--adapter`).
    Adapters,
    Synth(unilift::synth::SynthArgs),
    Eval(unilift::eval::EvalArgs),
}

/// Headless commands on a machine without a login session (a server, CI): Mesa's Vulkan
/// loader looks for the Wayland socket under XDG_RUNTIME_DIR and prints an alarming but harmless
/// "error: XDG_RUNTIME_DIR is invalid or not set" when there is none. A private empty folder
/// stands in for it. Runs before any thread starts.
fn quiet_missing_runtime_dir() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some() {
        return;
    }
    let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
    let dir = std::env::temp_dir().join(format!("unilift-runtime-{user}"));
    let mut builder = std::fs::DirBuilder::new();
    #[cfg(unix)]
    std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
    if builder.create(&dir).is_ok() || dir.is_dir() {
        std::env::set_var("XDG_RUNTIME_DIR", dir);
    }
}

/// A headless command whose output goes to a pipe that closes (`unilift export … | head`) ends
/// quietly, as Unix tools do: Rust ignores SIGPIPE, so the next `println!` would panic on the
/// broken pipe instead. (The viewer keeps Rust's default: its display connection may be a socket.)
fn end_quietly_on_a_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: called first thing in main, before any thread starts; SIG_DFL is a valid action.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    #[cfg(feature = "gui")]
    let windowed = matches!(cli.command, None | Some(Command::View(_)));
    #[cfg(not(feature = "gui"))]
    let windowed = false;
    if !windowed {
        end_quietly_on_a_closed_pipe();
        quiet_missing_runtime_dir();
    }
    match cli.command {
        // Without arguments: the viewer on the demo scene (headless builds: a pointer to --help).
        #[cfg(feature = "gui")]
        None => unilift::app::run_default(),
        #[cfg(not(feature = "gui"))]
        None => {
            println!("unilift: run `unilift --help` for the commands");
            Ok(())
        }
        #[cfg(feature = "gui")]
        Some(Command::View(args)) => unilift::app::run_view(&args),
        #[cfg(feature = "gui")]
        Some(Command::Screenshot(args)) => unilift::app::screenshot::run(&args),
        Some(Command::Train(args)) => unilift::cli::train::run(&args),
        Some(Command::Render(args)) => unilift::cli::render::run(&args),
        Some(Command::Bench(args)) => unilift::cli::bench::run(&args),
        Some(Command::BenchSeg(args)) => unilift::cli::bench_seg::run(&args),
        Some(Command::Cluster(args)) => unilift::cli::train::run_cluster(&args),
        Some(Command::Demo(args)) => unilift::cli::demo::run(&args),
        Some(Command::Export(args)) => unilift::cli::edit::run_export(&args),
        Some(Command::Paste(args)) => unilift::cli::edit::run_paste(&args),
        Some(Command::Move(args)) => unilift::cli::edit::run_move(&args),
        Some(Command::Recolour(args)) => unilift::cli::edit::run_recolour(&args),
        Some(Command::Synth(args)) => unilift::synth::run_synth(&args),
        Some(Command::Eval(args)) => unilift::eval::run_eval(&args),
        Some(Command::Adapters) => {
            for (i, info) in unilift::gpu::GpuContext::list_adapters().iter().enumerate() {
                println!("{i}: {}", unilift::gpu::context::describe(info));
            }
            Ok(())
        }
    }
}
