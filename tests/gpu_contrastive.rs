//! The GPU contrastive loss (Unified-Lift Eq. 1, released form) and its gradient against a CPU
//! f64 reference: central finite differences with the feature norms and the temperatures held
//! at their current values, as the released code treats them.

mod common;

use rand::{Rng, SeedableRng};
use unilift::gpu::kernel::{read_buffers, storage_from};
use unilift::train::contrastive::{ContrastiveLoss, SampleSet, FEATURE_DIM as D};

struct Frozen {
    norms: Vec<f64>,
    phi: Vec<f64>,
}

fn sample_feature(f: &[f64], channels: usize, offset: usize, pixel: u32) -> &[f64] {
    let b = pixel as usize * channels + offset;
    &f[b..b + D]
}

fn normalised(f: &[f64], channels: usize, offset: usize, set: &SampleSet, norms: &[f64]) -> Vec<Vec<f64>> {
    set.pixels.iter().zip(norms).map(|(&p, &n)| sample_feature(f, channels, offset, p).iter().map(|v| v / (n + 1e-6)).collect()).collect()
}

fn centroids(fhat: &[Vec<f64>], set: &SampleSet) -> Vec<Vec<f64>> {
    (0..set.num_clusters())
        .map(|k| {
            let (lo, hi) = (set.offsets[k] as usize, set.offsets[k + 1] as usize);
            (0..D).map(|c| fhat[lo..hi].iter().map(|f| f[c]).sum::<f64>() / (hi - lo) as f64).collect()
        })
        .collect()
}

fn freeze(f: &[f64], channels: usize, offset: usize, set: &SampleSet) -> Frozen {
    let norms: Vec<f64> = set.pixels.iter().map(|&p| sample_feature(f, channels, offset, p).iter().map(|v| v * v).sum::<f64>().sqrt()).collect();
    let fhat = normalised(f, channels, offset, set, &norms);
    let u = centroids(&fhat, set);
    let phi = (0..set.num_clusters())
        .map(|k| {
            let (lo, hi) = (set.offsets[k] as usize, set.offsets[k + 1] as usize);
            let n = (hi - lo) as f64;
            let spread: f64 = fhat[lo..hi].iter().map(|x| x.iter().zip(&u[k]).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt()).sum();
            (10.0 * spread / (n * (n + 10.0).ln())).clamp(0.5, 1.0)
        })
        .collect();
    Frozen { norms, phi }
}

/// (1/K) Σ_samples −log(exp(f̂·u_own/φ_own) / (Σ_k exp(f̂·u_k/φ_k) + 1e-6)).
fn contrastive(f: &[f64], channels: usize, offset: usize, set: &SampleSet, frozen: &Frozen) -> f64 {
    let fhat = normalised(f, channels, offset, set, &frozen.norms);
    let u = centroids(&fhat, set);
    let k = set.num_clusters();
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let mut total = 0.0;
    for (s, x) in fhat.iter().enumerate() {
        let own = set.cluster[s] as usize;
        let denom: f64 = (0..k).map(|j| (dot(x, &u[j]) / frozen.phi[j]).exp()).sum::<f64>() + 1e-6;
        total += -(dot(x, &u[own]) / frozen.phi[own]) + denom.ln();
    }
    total / k as f64
}

fn norm_regulariser(f: &[f64], channels: usize, offset: usize, set: &SampleSet) -> f64 {
    let sum: f64 = set
        .pixels
        .iter()
        .map(|&p| {
            let n = sample_feature(f, channels, offset, p).iter().map(|v| v * v).sum::<f64>().sqrt();
            (n - 1.0) * (n - 1.0)
        })
        .sum();
    sum / set.pixels.len() as f64
}

#[test]
fn contrastive_loss_and_gradient_match_reference() {
    let Some(ctx) = common::gpu::context() else { return };
    // Four mask regions (quadrants) plus a sliver too small to form a cluster.
    let (w, h) = (16usize, 12usize);
    let quadrants: Vec<u16> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if x == 0 && y < 2 { 77 } else { (2 * (y >= h / 2) as u16 + (x >= w / 2) as u16) * 5 }
        })
        .collect();
    // Six stripes on an odd-sized image: the kernels' blocks of four clusters and four samples
    // end part-full.
    let (sw, sh) = (15usize, 13usize);
    let stripes: Vec<u16> = (0..sw * sh).map(|i| ((i % sw) * 6 / sw) as u16 + 1).collect();
    // With the broadcasting cluster loop and with the plain one.
    for ctx in &common::gpu::loop_variants(ctx) {
        check_contrastive(ctx, w, h, &quadrants, &[0, 5, 10, 15]);
        check_contrastive(ctx, sw, sh, &stripes, &[1, 2, 3, 4, 5, 6]);
    }
}

fn check_contrastive(ctx: &unilift::gpu::GpuContext, w: usize, h: usize, mask: &[u16], expected_ids: &[u16]) {
    let (channels, offset) = (32usize, 16usize);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(11);
    let set = SampleSet::draw(mask, 1200, &mut rng);
    assert_eq!(set.ids, expected_ids, "clusters (a sliver under 21 draws is dropped)");
    let features: Vec<f64> = (0..w * h * channels).map(|_| rng.random_range(-1.0..1.0)).collect();
    let (loss_weight, norm_weight) = (0.7f64, 0.3f64);

    let f32s: Vec<f32> = features.iter().map(|&v| v as f32).collect();
    let feature_buf = storage_from(ctx, "features", &f32s);
    let v_extra = storage_from(ctx, "v_extra", &vec![0.0f32; w * h * channels]);
    let loss = ContrastiveLoss::new(ctx);
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    let partials = loss.record(&mut encoder, &feature_buf, &v_extra, channels, offset, &set, loss_weight as f32, norm_weight as f32).expect("clusters");
    let bytes = read_buffers(ctx, encoder, &[(&v_extra, (w * h * channels * 4) as u64), (&partials.buffer, (partials.len * 4) as u64)]).unwrap();
    let grad: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes[0]);
    let partials: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes[1]);

    // The reference sums over every draw, duplicates spelled out (the GPU weights distinct pixels).
    assert!(set.counts.iter().any(|&c| c > 1), "the test must exercise duplicate draws");
    let set = set.expanded();
    let frozen = freeze(&features, channels, offset, &set);
    let reference = contrastive(&features, channels, offset, &set, &frozen);
    let gpu_loss: f64 = partials.iter().map(|&v| v as f64).sum();
    assert!((gpu_loss - reference).abs() < 1e-4 * reference.abs().max(1.0), "loss {gpu_loss} vs reference {reference}");

    let total = |f: &[f64]| loss_weight * contrastive(f, channels, offset, &set, &frozen) + norm_weight * norm_regulariser(f, channels, offset, &set);
    let fd = common::central_difference(total, &features, 1e-5);
    let got: Vec<f64> = grad.iter().map(|&v| v as f64).collect();
    // Channels outside the level get nothing.
    for p in 0..w * h {
        for c in (0..offset).chain(offset + D..channels) {
            assert_eq!(got[p * channels + c], 0.0);
        }
    }
    let err = common::relative_error(&got, &fd, 1e-9);
    eprintln!("contrastive loss {reference:.5}, gradient relative error {err:.2e}");
    assert!(err < 1e-3, "gradient relative error {err:.3e}");
}
