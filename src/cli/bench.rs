//! `unilift bench`: timings of the rasterizer, the sort and training, printed as a table.
//! Numbers only: nothing here asserts a speed.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use rand::{Rng, SeedableRng};

use crate::gpu::GpuContext;
use crate::model::gaussians::{inverse_sigmoid, SH_C0};
use crate::model::GaussianCloud;
use crate::render::{GpuGaussians, GpuGradients, Rasterizer, RenderSettings};
use crate::scene::Camera;

#[derive(clap::Args, Debug, Clone)]
pub struct BenchArgs {
    /// Gaussian counts to time the rasterizer with.
    #[arg(long, value_delimiter = ',', default_value = "10000,100000,500000", value_parser = parse_gaussians)]
    pub gaussians: Vec<usize>,
    /// Square image sizes (16 to 8192).
    #[arg(long, value_delimiter = ',', default_value = "256,512", value_parser = crate::cli::parse_image_size)]
    pub sizes: Vec<u32>,
    /// Extra channel counts (multiples of 4, as the rasterizer blends them four at a time).
    #[arg(long, value_delimiter = ',', default_value = "0,16", value_parser = crate::cli::parse_channels)]
    pub channels: Vec<usize>,
    /// Timed repetitions per case (median reported).
    #[arg(long, default_value_t = 5, value_parser = parse_gaussians)]
    pub reps: usize,
    /// Also time training on this scene (e.g. ../shared/data/fox).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Longer image side while timing training on `--scene`.
    #[arg(long, default_value_t = 256)]
    pub train_max_side: u32,
    /// Iterations while timing training on `--scene`.
    #[arg(long, default_value_t = 500)]
    pub train_iters: u32,
    /// Extra channels while timing training.
    #[arg(long, value_delimiter = ',', default_value = "0,16", value_parser = crate::cli::parse_channels)]
    pub train_channels: Vec<usize>,
    /// GPU adapter: index or part of the name (see `unilift adapters`).
    #[arg(long)]
    pub adapter: Option<String>,
    /// Only time the viewer's click ⇒ id ⇒ selection ⇒ highlighted frame (needs the `gui`
    /// feature), on a synthetic segmented model of `--click-gaussians` at `--click-size`.
    #[arg(long)]
    pub click: bool,
    /// Gaussians of the `--click` model.
    #[arg(long, default_value_t = 100_000, value_parser = parse_gaussians)]
    pub click_gaussians: usize,
    /// Longer side of the `--click` viewport in pixels (16 to 8192).
    #[arg(long, default_value_t = 512, value_parser = crate::cli::parse_image_size)]
    pub click_size: u32,
    /// Only time the viewport while training runs (needs the `gui` feature): the app trains the
    /// demo scene from `--navigate-gaussians` points while the mouse orbits the camera at max
    /// side `--navigate-size`; with training yielding to the viewport and without.
    #[arg(long)]
    pub navigate: bool,
    /// Gaussians the `--navigate` training starts from (densification off, so it stays put).
    #[arg(long, default_value_t = 100_000)]
    pub navigate_gaussians: usize,
    /// Longer side of the `--navigate` viewport in pixels (moving frames render at half).
    #[arg(long, default_value_t = 512)]
    pub navigate_size: u32,
    /// Seconds with the camera still, then as many orbiting.
    #[arg(long, default_value_t = 10.0, value_parser = crate::cli::parse_seconds)]
    pub navigate_seconds: f64,
    /// The view shown while orbiting (the feature views show the object level).
    #[arg(long, value_enum, default_value = "rgb")]
    pub navigate_mode: crate::cli::render::Mode,
}

/// A camera at distance 4 looking at the origin down +z.
pub fn bench_camera(size: u32) -> Camera {
    Camera {
        width: size,
        height: size,
        fx: size as f32,
        fy: size as f32,
        cx: size as f32 / 2.0,
        cy: size as f32 / 2.0,
        rotation: glam::Mat3::IDENTITY,
        translation: glam::Vec3::new(0.0, 0.0, 4.0),
    }
}

/// A count of at least 1 (Gaussians, repetitions), at most 50 million (clap value parser).
fn parse_gaussians(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(n) if (1..=50_000_000).contains(&n) => Ok(n),
        Ok(n) => Err(format!("{n} is outside 1 to 50,000,000")),
        Err(e) => Err(format!("{text}: {e}")),
    }
}

/// `n` random Gaussians in a unit-radius ball, sized so the scene is covered several times.
pub fn bench_cloud(n: usize, extra_channels: usize, seed: u64) -> GaussianCloud {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let scale = (0.02 * (10_000.0 / n as f32).cbrt()).ln();
    let mut cloud = GaussianCloud { sh_degree: 3, extra_channels, ..Default::default() };
    for _ in 0..n {
        let p = loop {
            let v = glam::Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            if v.length_squared() <= 1.0 {
                break v;
            }
        };
        cloud.means.push(p.to_array());
        cloud.log_scales.push([scale + rng.random_range(-0.5..0.5), scale + rng.random_range(-0.5..0.5), scale + rng.random_range(-0.5..0.5)]);
        cloud.rotations.push([1.0, rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5)]);
        cloud.opacity_logits.push(inverse_sigmoid(rng.random_range(0.2..0.9)));
        for k in 0..16 {
            for _ in 0..3 {
                let v: f32 = rng.random_range(0.0..1.0);
                cloud.sh.push(if k == 0 { (v - 0.5) / SH_C0 } else { 0.1 * (v - 0.5) });
            }
        }
        for _ in 0..extra_channels {
            cloud.extra.push(rng.random_range(-1.0..1.0));
        }
    }
    cloud
}

fn wait(ctx: &GpuContext) {
    let _ = ctx.device.poll(wgpu::PollType::wait_indefinitely());
}

/// The `q`-quantile (0..=1) of timings, the nearest sample; NaN for none.
pub fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The middle sample (the upper one of an even count).
pub fn median(v: Vec<f64>) -> f64 {
    percentile(v, 0.5)
}

/// (forward ms, forward + backward ms, intersections) for one case.
pub fn time_rasterizer(ctx: &GpuContext, n: usize, size: u32, channels: usize, reps: usize) -> anyhow::Result<(f64, f64, u32)> {
    let cloud = bench_cloud(n, channels, 1);
    let model = GpuGaussians::upload(ctx, &cloud)?;
    let grads = GpuGradients::new(ctx, n, channels);
    let mut rasterizer = Rasterizer::new(ctx, channels);
    let cam = bench_camera(size);
    let settings = RenderSettings::default();
    let pixels = (size * size) as usize;
    let v_rgb = crate::gpu::kernel::storage_from(ctx, "bench v_rgb", &vec![1e-3f32; pixels * 3]);
    let v_extra = crate::gpu::kernel::storage_from(ctx, "bench v_extra", &vec![1e-3f32; pixels * channels.max(1)]);
    let mut fwd = Vec::new();
    let mut both = Vec::new();
    let mut isects = 0;
    for rep in 0..reps + 1 {
        let t = Instant::now();
        isects = rasterizer.forward(&model, &cam, &settings)?.num_intersections;
        wait(ctx);
        let f = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        rasterizer.forward(&model, &cam, &settings)?;
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        rasterizer.backward(&mut encoder, &model, &grads, &v_rgb, &v_extra);
        ctx.queue.submit([encoder.finish()]);
        wait(ctx);
        let b = t.elapsed().as_secs_f64() * 1e3;
        // The first repetition compiles pipelines.
        if rep > 0 {
            fwd.push(f);
            both.push(b);
        }
    }
    Ok((median(fwd), median(both), isects))
}

pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let ctx = super::gpu(args.adapter.as_deref())?;
    println!("adapter: {}", ctx.describe());
    println!("caps: {:?}", ctx.caps);
    println!();
    if args.click {
        return click(&ctx, args);
    }
    if args.navigate {
        return navigate(&ctx, args);
    }
    println!("| Gaussians | image | C | intersections | forward ms | forward+backward ms |");
    println!("|---:|---:|---:|---:|---:|---:|");
    for &n in &args.gaussians {
        for &size in &args.sizes {
            for &c in &args.channels {
                let (f, b, m) = time_rasterizer(&ctx, n, size, c, args.reps.max(1))
                    .with_context(|| format!("{n} Gaussians at {size}², C = {c}"))?;
                println!("| {n} | {size}² | {c} | {m} | {f:.1} | {b:.1} |");
            }
        }
    }
    println!();
    println!("| sort | keys | ms |");
    println!("|---|---:|---:|");
    for (n, bits) in [(1_000_000u32, 32u32), (4_000_000, 32), (4_000_000, 10)] {
        println!("| {bits}-bit | {n} | {:.1} |", crate::gpu::sort::bench_sort_bits(&ctx, n, bits));
    }
    println!();
    println!("| guarded Adam step | scalars | ms |");
    println!("|---|---:|---:|");
    for n in [1_000_000usize, 4_000_000] {
        println!("| 6 groups, finiteness check then update | {n} | {:.1} |", crate::train::adam::bench_adam(&ctx, n));
    }
    if let Some(scene) = &args.scene {
        println!();
        println!("| training (RGB loss; C channels blended and back-propagated) | C | iterations | it/s | Gaussians | test PSNR dB |");
        println!("|---|---:|---:|---:|---:|---:|");
        for &c in &args.train_channels {
            let t = time_training(&ctx, scene, args.train_max_side, args.train_iters, c)?;
            println!(
                "| {} at max side {} | {c} | {} | {:.2} | {} | {:.2} |",
                scene.display(),
                args.train_max_side,
                args.train_iters,
                t.iterations_per_second,
                t.num_gaussians,
                t.test_psnr
            );
        }
    }
    Ok(())
}

#[cfg(feature = "gui")]
fn click(ctx: &GpuContext, args: &BenchArgs) -> anyhow::Result<()> {
    let t = crate::app::click_bench::time_clicks(ctx, args.click_gaussians, args.click_size, args.reps.max(3))?;
    println!("| viewer click (median of {}) | Gaussians | viewport | click ⇒ selection ms | selection ⇒ highlighted frame ms | click ⇒ highlight ms | click ⇒ exact frame ms | render thread frame ms |", t.reps);
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    println!(
        "| one-pixel pick, CPU argmax, id match, selection bitset upload, display pass; then the tinted overlay's full frame | {} | {}×{} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
        t.gaussians, t.width, t.height, t.pick_ms, t.frame_ms, t.total_ms, t.exact_ms, t.render_ms
    );
    Ok(())
}

#[cfg(feature = "gui")]
fn navigate(ctx: &GpuContext, args: &BenchArgs) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    use crate::app::navigation_bench::{time_navigation, Training};
    for training in [Training::Yields, Training::Competes, Training::Paused] {
        rows.push((training, time_navigation(ctx, args.navigate_gaussians, args.navigate_size, args.navigate_seconds, args.navigate_mode, training)?));
    }
    println!("| viewport while training (demo scene: its 3 mask levels, 48 feature channels; {:?} view) | Gaussians | frame size | training it/s, camera still | **fps while orbiting** | median / p90 ms between frames | first frame after the motion starts, ms | reduced-resolution frames | training it/s while orbiting | render-thread frame ms | window paint ms | idle window paint ms | process CPU ms per frame | host steal |", args.navigate_mode);
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    // A window too short for one frame leaves its means undefined: a dash, not NaN.
    let ms = |v: f64| if v.is_finite() { format!("{v:.0}") } else { "–".to_string() };
    for (training, t) in rows {
        println!(
            "| {} | {} | {}×{} | {:.2} | **{:.1}** | {} / {} | {} | {} of {} | {:.2} | {} | {} | {} | {} | {} |",
            match training {
                Training::Yields => "training waits while the camera moves (default)",
                Training::Competes => "training never waits",
                Training::Paused => "training paused",
            },
            t.gaussians,
            t.width,
            t.height,
            t.idle_its,
            t.fps,
            ms(t.median_interval_ms),
            ms(t.p90_interval_ms),
            ms(t.first_frame_ms),
            t.reduced_frames,
            t.frames,
            t.orbit_its,
            ms(t.render_ms),
            ms(t.paint_ms),
            t.idle_paint_ms.map_or("–".to_string(), |ms| format!("{ms:.0}")),
            t.cpu_ms_per_frame.map_or("–".to_string(), |ms| format!("{ms:.0}")),
            t.steal_share.map_or("–".to_string(), |s| format!("{:.0}%", 100.0 * s))
        );
    }
    Ok(())
}

#[cfg(not(feature = "gui"))]
fn navigate(_: &GpuContext, _: &BenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("--navigate times the viewer: build with the `gui` feature")
}

#[cfg(not(feature = "gui"))]
fn click(_: &GpuContext, _: &BenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("--click times the viewer: build with the `gui` feature")
}

pub struct TrainingTiming {
    pub iterations_per_second: f64,
    pub num_gaussians: usize,
    pub test_psnr: f64,
}

/// Training speed over `iters` iterations from the start (pipeline compilation excluded by
/// rendering each view once first), and the test PSNR reached.
pub fn time_training(ctx: &GpuContext, scene_dir: &std::path::Path, max_side: u32, iters: u32, channels: usize) -> anyhow::Result<TrainingTiming> {
    let opts = crate::scene::LoadOptions { max_side: Some(max_side), ..Default::default() };
    let scene = crate::scene::load_scene(scene_dir, &opts)?;
    let views = super::train::load_images(&scene.train, [0.0; 3])?;
    let test = super::train::load_images(&scene.test, [0.0; 3])?;
    let config = crate::train::TrainConfig { iterations: iters, extra_channels: channels, ..Default::default() };
    let cloud = super::train::initial_cloud(&scene, &config);
    let mut trainer = crate::train::Trainer::new(ctx, &cloud, views, config)?;
    trainer.evaluate(&test)?;
    let t = Instant::now();
    while !trainer.is_done() {
        trainer.step()?;
    }
    let rate = iters as f64 / t.elapsed().as_secs_f64();
    let test_psnr = trainer.evaluate(&test)?.psnr;
    Ok(TrainingTiming { iterations_per_second: rate, num_gaussians: trainer.num_gaussians(), test_psnr })
}
