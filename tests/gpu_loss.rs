//! The GPU photometric loss (0.8·L1 + 0.2·D-SSIM) and its image gradient against the CPU f64
//! reference and its finite differences.

mod common;

use rand::{Rng, SeedableRng};
use unilift::gpu::kernel::{read_buffers, storage_from};
use unilift::train::loss::{LossValues, PhotometricLoss};

#[test]
fn loss_and_gradient_match_reference() {
    let Some(ctx) = common::gpu::context() else { return };
    // Odd sizes so the 11x11 window's zero padding and partial workgroups are exercised.
    let (w, h) = (23usize, 17usize);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
    let target: Vec<f64> = (0..w * h * 3).map(|_| rng.random_range(0.0..1.0)).collect();
    // Keep |pred - target| away from 0 so L1's kink does not sit under a finite difference.
    let pred: Vec<f64> = target
        .iter()
        .map(|&t| {
            let d: f64 = rng.random_range(0.02..0.2);
            if rng.random::<bool>() { t + d } else { t - d }
        })
        .collect();
    let to32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let pred_buf = storage_from(ctx, "pred", &to32(&pred));
    let target_buf = storage_from(ctx, "target", &to32(&target));
    let mut loss = PhotometricLoss::new(ctx);
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    loss.record(&mut encoder, &pred_buf, &target_buf, w as u32, h as u32, 0.2);
    let n = loss.partials_len();
    let bytes = read_buffers(ctx, encoder, &[(&loss.partials, (n * 4) as u64), (&loss.grad, (w * h * 12) as u64)]).unwrap();
    let partials: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes[0]);
    let grad: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes[1]);
    let values = LossValues::from_partials(&partials, (w * h) as u32, 0.2);

    let reference = common::l1_dssim_loss(&pred, &target, w, h);
    assert!((values.loss - reference).abs() < 1e-5, "loss {} vs reference {reference}", values.loss);
    let ssim = common::ssim(&pred, &target, w, h);
    assert!((values.ssim - ssim).abs() < 1e-5, "ssim {} vs reference {ssim}", values.ssim);

    let fd = common::central_difference(|x| common::l1_dssim_loss(x, &target, w, h), &pred, 1e-6);
    let got: Vec<f64> = grad.iter().map(|&g| g as f64).collect();
    let err = common::relative_error(&got, &fd, 1e-12);
    eprintln!("loss {reference:.6}, gradient relative error {err:.2e}");
    assert!(err < 1e-3, "gradient relative error {err}");
}

#[test]
fn identical_images_have_zero_loss_and_infinite_psnr() {
    let Some(ctx) = common::gpu::context() else { return };
    let img: Vec<f32> = (0..40 * 30 * 3).map(|i| (i % 7) as f32 / 7.0).collect();
    let a = storage_from(ctx, "a", &img);
    let b = storage_from(ctx, "b", &img);
    let mut loss = PhotometricLoss::new(ctx);
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    loss.record(&mut encoder, &a, &b, 40, 30, 0.2);
    let n = loss.partials_len();
    let bytes = read_buffers(ctx, encoder, &[(&loss.partials, (n * 4) as u64)]).unwrap();
    let v = LossValues::from_partials(&bytemuck::pod_collect_to_vec::<u8, f32>(&bytes[0]), 1200, 0.2);
    assert!(v.loss.abs() < 1e-6 && (v.ssim - 1.0).abs() < 1e-6 && v.psnr() > 100.0, "{v:?}");
}
