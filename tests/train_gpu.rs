//! Training end to end on the GPU: a small scene rendered by the CPU reference from 16 cameras
//! is learned from noisy points, and held-out views must come out sharp.

mod common;

use rand::{Rng, SeedableRng};
use unilift::model::init;
use unilift::scene::{PointCloud, RgbImage};
use unilift::train::{ImageView, TrainConfig, Trainer};

#[test]
fn three_hundred_iterations_reach_25_db_on_held_out_views() {
    let Some(ctx) = common::gpu::context() else { return };
    let scene = common::scenes::training_target_scene();
    let views: Vec<ImageView> = scene
        .cameras
        .iter()
        .enumerate()
        .map(|(i, cam)| ImageView {
            stem: format!("{i:02}"),
            camera: cam.clone(),
            image: std::sync::Arc::new(RgbImage { width: cam.width, height: cam.height, data: scene.image_f32(i) }),
            masks: Vec::new(),
        })
        .collect();
    let test_ids = [3usize, 12];
    let (test, train): (Vec<_>, Vec<_>) = views.into_iter().enumerate().partition(|(i, _)| test_ids.contains(i));
    let test: Vec<ImageView> = test.into_iter().map(|(_, v)| v).collect();
    let train: Vec<ImageView> = train.into_iter().map(|(_, v)| v).collect();

    // "SfM" points: three jittered samples around each true Gaussian, grey.
    let mut rng = rand::rngs::SmallRng::seed_from_u64(5);
    let mut points = PointCloud::default();
    for m in &scene.cloud.means {
        for _ in 0..3 {
            let jitter = glam::Vec3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05));
            points.positions.push(glam::Vec3::from_array(*m) + jitter);
            points.colors.push(glam::Vec3::splat(0.5));
        }
    }
    let cloud = init::from_points(&points, 0);
    let config = TrainConfig {
        iterations: 300,
        // An opacity reset due exactly at the last iteration must not happen (it would hand back
        // a transparent model).
        opacity_reset_interval: 300,
        sh_degree: 0,
        background: scene.background.map(|v| v as f32),
        ..TrainConfig::default()
    };
    let mut trainer = Trainer::new(ctx, &cloud, train, config).expect("trainer");
    let before = trainer.evaluate(&test).expect("evaluate");
    while !trainer.is_done() {
        let stats = trainer.step().expect("step");
        assert!(stats.loss.loss.is_finite());
    }
    let after = trainer.evaluate(&test).expect("evaluate");
    eprintln!("held-out PSNR {:.2} dB -> {:.2} dB, SSIM {:.3} -> {:.3}", before.psnr, after.psnr, before.ssim, after.ssim);
    assert!(after.psnr > 25.0, "held-out PSNR only {:.2} dB after 300 iterations", after.psnr);
    assert!(after.psnr > before.psnr + 5.0);
}

#[test]
fn a_non_finite_step_is_skipped_and_changes_nothing() {
    let Some(ctx) = common::gpu::context() else { return };
    let scene = common::scenes::training_target_scene();
    let cam = scene.cameras[0].clone();
    let mut poisoned = scene.image_f32(0);
    // One NaN pixel makes the loss and every gradient it reaches NaN.
    poisoned[7] = f32::NAN;
    let view = |data: Vec<f32>| ImageView { stem: "00".into(), camera: cam.clone(), image: std::sync::Arc::new(RgbImage { width: cam.width, height: cam.height, data }), masks: Vec::new() };
    let mut points = PointCloud::default();
    for m in &scene.cloud.means {
        points.positions.push(glam::Vec3::from_array(*m));
        points.colors.push(glam::Vec3::splat(0.5));
    }
    let cloud = init::from_points(&points, 0);
    let config = TrainConfig { iterations: 50, sh_degree: 0, ..TrainConfig::default() };
    let mut trainer = Trainer::new(ctx, &cloud, vec![view(poisoned)], config.clone()).expect("trainer");
    let before = trainer.cloud().expect("download");
    let stats = trainer.step().expect("a skipped step is not an error");
    assert!(stats.skipped, "the guard must report the skipped step");
    assert_eq!(trainer.skipped_total, 1);
    let after = trainer.cloud().expect("download");
    assert_eq!(before.means, after.means, "a skipped step must not move any Gaussian");
    assert_eq!(before.sh, after.sh);
    assert_eq!(before.opacity_logits, after.opacity_logits);
    assert!(after.means.iter().flatten().all(|v| v.is_finite()));
    // Many poisoned steps in a row stop training with an error that says what happened.
    let err = loop {
        match trainer.step() {
            Ok(s) => assert!(s.skipped),
            Err(e) => break e.to_string(),
        }
    };
    assert!(err.contains("in a row") && err.contains("non-finite"), "{err}");

    // A clean view trains normally.
    let mut clean = Trainer::new(ctx, &cloud, vec![view(scene.image_f32(0))], config).expect("trainer");
    let stats = clean.step().expect("step");
    assert!(!stats.skipped);
    assert_ne!(clean.cloud().expect("download").means, before.means, "a clean step moves the Gaussians");
}

/// torch.optim.Adam in f64: the reference for the GPU step.
fn adam_reference(values: &mut [f64], m: &mut [f64], v: &mut [f64], grads: &[f64], lr: f64, step: i32) {
    let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-15f64);
    for i in 0..values.len() {
        m[i] = b1 * m[i] + (1.0 - b1) * grads[i];
        v[i] = b2 * v[i] + (1.0 - b2) * grads[i] * grads[i];
        let m_hat = m[i] / (1.0 - b1.powi(step));
        let v_hat = v[i] / (1.0 - b2.powi(step));
        values[i] -= lr * m_hat / (v_hat.sqrt() + eps);
    }
}

/// The GPU Adam against the f64 reference over three steps, on buffer lengths around the
/// kernel's workgroup size and with every remainder mod 4 (whole vec4s, then the scalar tail:
/// every scalar must be updated exactly once); a NaN in one job's gradients, in a vec4 or in the
/// tail, skips every job's step.
#[test]
fn adam_steps_match_the_reference_and_a_nan_skips_all_jobs() {
    use unilift::gpu::kernel::{read_buffers, read_f32, storage_from};
    use unilift::train::adam::{Adam, AdamJob};
    let Some(ctx) = common::gpu::context() else { return };
    let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
    let lengths = [1usize, 255, 4096, 4097, 4098, 70_001];
    let adam = Adam::new(ctx, 0.9, 0.999, 1e-15);
    let mut want: Vec<[Vec<f64>; 3]> = Vec::new();
    let mut buffers = Vec::new();
    for &n in &lengths {
        let values: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let zeros = vec![0f32; n];
        buffers.push([values.clone(), zeros.clone(), zeros].map(|d| storage_from(ctx, "adam test", &d)));
        want.push([values.iter().map(|&x| x as f64).collect(), vec![0.0; n], vec![0.0; n]]);
    }
    let lrs = [1e-3f32, 5e-2, 2.5e-3, 1e-4, 3e-4, 1.6e-4];
    assert_eq!(lrs.len(), lengths.len());
    let run_step = |grads: &[Vec<f32>], step: u32| -> bool {
        let grad_buffers: Vec<wgpu::Buffer> = grads.iter().map(|g| storage_from(ctx, "adam test grads", g)).collect();
        let jobs: Vec<AdamJob> = buffers
            .iter()
            .zip(&grad_buffers)
            .zip(lrs.iter().zip(grads))
            .map(|((b, g), (&lr, host))| AdamJob { values: &b[0], grads: g, m: &b[1], v: &b[2], count: host.len() as u32, lr, step, rows: None })
            .collect();
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        adam.record_guarded(&mut encoder, &jobs);
        let guard = read_buffers(ctx, encoder, &[(adam.guard(), 4)]).expect("guard readback");
        bytemuck::pod_collect_to_vec::<u8, u32>(&guard[0])[0] != 0
    };
    let download = |b: &wgpu::Buffer, n: usize| read_f32(ctx, b, n).expect("readback");
    for step in 1..=3u32 {
        let grads: Vec<Vec<f32>> = lengths.iter().map(|&n| (0..n).map(|_| rng.random_range(-2.0..2.0)).collect()).collect();
        assert!(!run_step(&grads, step), "step {step}: the guard tripped on finite gradients");
        for ((w, g), &lr) in want.iter_mut().zip(&grads).zip(&lrs) {
            let g64: Vec<f64> = g.iter().map(|&x| x as f64).collect();
            let [values, m, v] = w;
            adam_reference(values, m, v, &g64, lr as f64, step as i32);
        }
        for (i, (&n, b)) in lengths.iter().zip(&buffers).enumerate() {
            for (k, name) in ["values", "m", "v"].iter().enumerate() {
                let got = download(&b[k], n);
                let worst = got.iter().zip(&want[i][k]).map(|(a, b)| (*a as f64 - b).abs() / b.abs().max(1e-3)).fold(0.0, f64::max);
                assert!(worst < 1e-4, "step {step}, length {n}: {name} differs from the reference by {worst:e} (relative)");
            }
        }
    }
    // One NaN, in the tail of the last job or in the last vec4 of the third: nothing moves anywhere.
    let before: Vec<Vec<f32>> = lengths.iter().zip(&buffers).map(|(&n, b)| download(&b[0], n)).collect();
    for (job, at) in [(lengths.len() - 1, 70_000), (2, 4095)] {
        let mut grads: Vec<Vec<f32>> = lengths.iter().map(|&n| vec![0.5f32; n]).collect();
        grads[job][at] = f32::NAN;
        assert!(run_step(&grads, 4), "the guard missed a NaN at scalar {at} of job {job}");
        for ((&n, b), old) in lengths.iter().zip(&buffers).zip(&before) {
            assert_eq!(&download(&b[0], n), old, "length {n}: a guarded step changed values");
        }
    }
}

/// Stepping only the active SH bands (a prefix of each 45-float row, rows starting at every lane
/// of a vec4) gives exactly what stepping the whole buffer gives when the other bands have no
/// gradient, as bands above the active degree never have; a NaN in a prefix still trips the guard.
#[test]
fn adam_row_prefix_jobs_match_whole_buffer_steps() {
    use unilift::gpu::kernel::{read_buffers, read_f32, storage_from};
    use unilift::train::adam::{Adam, AdamJob, RowPrefix};
    let Some(ctx) = common::gpu::context() else { return };
    let mut rng = rand::rngs::SmallRng::seed_from_u64(8);
    let adam = Adam::new(ctx, 0.9, 0.999, 1e-15);
    let (rows, width) = (1001usize, 45usize);
    for active in [9usize, 24] {
        let prefix = RowPrefix::of(width as u32, active as u32).expect("a prefix job");
        let values: Vec<f32> = (0..rows * width).map(|_| rng.random_range(-1.0..1.0)).collect();
        let zeros = vec![0f32; rows * width];
        let whole = [&values, &zeros, &zeros].map(|d| storage_from(ctx, "adam whole", d));
        let rowed = [&values, &zeros, &zeros].map(|d| storage_from(ctx, "adam rows", d));
        let run = |b: &[wgpu::Buffer; 3], grads: &wgpu::Buffer, rows_of: Option<RowPrefix>, step: u32| -> bool {
            let job = AdamJob { values: &b[0], grads, m: &b[1], v: &b[2], count: (rows * width) as u32, lr: 1e-2, step, rows: rows_of };
            let mut encoder = ctx.device.create_command_encoder(&Default::default());
            adam.record_guarded(&mut encoder, &[job]);
            let guard = read_buffers(ctx, encoder, &[(adam.guard(), 4)]).expect("guard readback");
            bytemuck::pod_collect_to_vec::<u8, u32>(&guard[0])[0] != 0
        };
        for step in 1..=3u32 {
            let grads: Vec<f32> = (0..rows * width).map(|i| if i % width < active { rng.random_range(-2.0..2.0) } else { 0.0 }).collect();
            let g = storage_from(ctx, "adam grads", &grads);
            assert!(!run(&whole, &g, None, step) && !run(&rowed, &g, Some(prefix), step), "the guard tripped on finite gradients");
            for k in 0..3 {
                let (a, b) = (read_f32(ctx, &whole[k], rows * width).unwrap(), read_f32(ctx, &rowed[k], rows * width).unwrap());
                let differ = a.iter().zip(&b).position(|(x, y)| x.to_bits() != y.to_bits());
                assert!(differ.is_none(), "{active} active floats, step {step}, buffer {k}: float {differ:?} differs");
            }
        }
        let moved = read_f32(ctx, &rowed[0], rows * width).unwrap();
        assert!(moved.iter().zip(&values).enumerate().all(|(i, (a, b))| (a != b) == (i % width < active)), "exactly the active floats move");
        let mut grads = vec![0f32; rows * width];
        grads[(rows - 1) * width + active - 1] = f32::NAN;
        assert!(run(&rowed, &storage_from(ctx, "adam nan", &grads), Some(prefix), 4), "the guard missed a NaN in the last row's prefix");
        assert_eq!(read_f32(ctx, &rowed[0], rows * width).unwrap(), moved, "a guarded step changed values");
    }
}

/// A step hands the queue over between its phases (a viewer sharing the GPU blocks there), and
/// the segmentation losses, now read back with the step's last readback, still come through.
#[test]
fn a_step_breaks_between_its_phases_and_reports_the_segmentation_losses() {
    let Some(ctx) = common::gpu::context() else { return };
    let dir = std::env::temp_dir().join(format!("unilift-breaks-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    unilift::synth::generate(&unilift::synth::SynthConfig::from_preset("tiny", 0).unwrap(), &dir).unwrap();
    let scene = unilift::scene::load_scene(&dir, &unilift::scene::LoadOptions { max_side: Some(64), ..Default::default() }).unwrap();
    let views = unilift::cli::train::load_images(&scene.train, [0.0; 3]).unwrap();
    let levels = vec![unilift::scene::MaskLevel::Object];
    let config = TrainConfig { iterations: 10, extra_channels: 16, sh_degree: 0, ..TrainConfig::default() };
    let cloud = unilift::cli::train::initial_cloud(&scene, &config);

    // Released default: the backward pass is queued before the CPU's assignment, so the step
    // breaks after the forward and after the backward. With codebook gradients reaching the
    // features the backward waits for the assignment: a break after its readback too.
    for (grad_to_features, expected) in [(false, 2), (true, 3)] {
        let config = TrainConfig { codebook_grad_to_features: grad_to_features, ..config.clone() };
        let mut segmented = Trainer::new(ctx, &cloud, views.clone(), config).unwrap().with_segmentation(levels.clone()).unwrap();
        for _ in 0..3 {
            let mut breaks = 0;
            let stats = segmented.step_with_breaks(&mut || breaks += 1).unwrap();
            assert_eq!(breaks, expected, "codebook gradients to the features: {grad_to_features}");
            let seg = stats.segmentation.expect("segmentation losses");
            assert!(seg.contrastive.is_finite() && seg.contrastive != 0.0, "{seg:?}");
            assert!(seg.sparsity > 0.0 && seg.sparsity.is_finite(), "{seg:?}");
            assert!(seg.concentration > 0.0 && seg.concentration.is_finite(), "{seg:?}");
            assert!(seg.kept_fraction > 0.0 && seg.kept_fraction <= 1.0, "{seg:?}");
            assert!(!stats.skipped && stats.loss.loss.is_finite());
        }
    }

    let config = TrainConfig { extra_channels: 0, ..config };
    let cloud = unilift::cli::train::initial_cloud(&scene, &config);
    let mut colour = Trainer::new(ctx, &cloud, views, config).unwrap();
    let mut breaks = 0;
    let stats = colour.step_with_breaks(&mut || breaks += 1).unwrap();
    assert_eq!(breaks, 2, "no segmentation: after the forward and the backward pass");
    assert!(stats.segmentation.is_none());
    let _ = std::fs::remove_dir_all(&dir);
}
