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
            image: RgbImage { width: cam.width, height: cam.height, data: scene.image_f32(i) },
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
    let view = |data: Vec<f32>| ImageView { stem: "00".into(), camera: cam.clone(), image: RgbImage { width: cam.width, height: cam.height, data }, masks: Vec::new() };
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
