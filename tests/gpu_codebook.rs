//! The GPU codebook association (cost matrix) and the codebook losses' gradient against a CPU
//! f64 reference and central finite differences.

mod common;

use rand::{Rng, SeedableRng};
use unilift::gpu::kernel::read_buffers;
use unilift::train::codebook::{assign_codes, Codebook, CodebookKernels, CodebookLossWeights, MaskLayout, CODE_DIM as D, LOSS_PARTS};

fn softmax_row(f: &[f64], book: &[f64], codes: usize) -> Vec<f64> {
    let z: Vec<f64> = (0..codes).map(|k| (0..D).map(|d| f[d] * book[k * D + d]).sum()).collect();
    let m = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let s: f64 = z.iter().map(|v| (v - m).exp()).sum();
    z.iter().map(|v| (v - m).exp() / s).collect()
}

/// The codebook losses of a view; `norms` freezes the features' norms (the concentration term
/// holds them constant in the feature gradient), None uses the features' own.
#[allow(clippy::too_many_arguments)]
fn losses(features: &[f64], norms: Option<&[f64]>, book: &[f64], codes: usize, mask: &[u16], layout: &MaskLayout, labels: &[u32], w: &CodebookLossWeights, l1: bool) -> f64 {
    let n = layout.pixels.len() as f64;
    let mut total = 0.0;
    for &p in &layout.pixels {
        let p = p as usize;
        let m = layout.ids.iter().position(|&i| i == mask[p]).unwrap();
        let label = labels[m] as usize;
        let f = &features[p * D..(p + 1) * D];
        let prob = softmax_row(f, book, codes);
        total += w.sparsity as f64 * -prob[label].ln() / ((codes as f64).ln() * n);
        let norm = norms.map(|v| v[p]).unwrap_or_else(|| f.iter().map(|v| v * v).sum::<f64>().sqrt() + 1e-6);
        let diff: Vec<f64> = (0..D).map(|d| book[label * D + d] - f[d] / norm).collect();
        let dist = if l1 { diff.iter().map(|v| v.abs()).sum::<f64>() } else { diff.iter().map(|v| v * v).sum::<f64>().sqrt() };
        total += w.concentration as f64 * dist / n;
    }
    total
}

#[test]
fn association_and_codebook_gradients_match_reference() {
    let Some(ctx) = common::gpu::context() else { return };
    // Every pixel, 8 codes; then 13 codes (the kernels' blocks of four codes end part-full) with
    // mask 0 left out (the grouped pixels are then fewer than the image's).
    // Each with the broadcasting loops and with the plain ones (13 and 301 codes end a run of
    // eight codes part-full).
    for ctx in &common::gpu::loop_variants(ctx) {
        check_codebook(ctx, 8, None, true);
        check_codebook(ctx, 13, Some(0), true);
        // More codes than one round of the association's threads (256 codes a round, the last
        // part-full); the association only (finite differences over 300 × 16 codebook values
        // would be slow).
        check_codebook(ctx, 301, None, false);
    }
}

fn check_codebook(ctx: &unilift::gpu::GpuContext, codes: usize, skip_id: Option<u16>, gradients: bool) {
    let pixels = 300usize;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(4);
    let mask: Vec<u16> = (0..pixels).map(|p| [3u16, 0, 9][(p * 7 / pixels).min(2)]).collect();
    let features: Vec<f64> = (0..pixels * D).map(|_| rng.random_range(-1.0..1.0)).collect();
    let book: Vec<f64> = (0..codes * D).map(|_| rng.random_range(-0.5..0.5)).collect();
    let to32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let feature_buf = unilift::gpu::kernel::storage_from(ctx, "features", &to32(&features));
    let codebook = Codebook::from_values(ctx, &to32(&book));
    let layout = MaskLayout::sampled(&mask, 0, skip_id, &mut rng);
    let kernels = CodebookKernels::new(ctx);

    // GPU association of a feature set with the codebook, and its f64 reference.
    let association = |f: &[f64]| {
        let buf = unilift::gpu::kernel::storage_from(ctx, "features", &to32(f));
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let assoc = kernels.prepare(&layout, codes);
        kernels.record_association(&mut encoder, &buf, D, 0, &assoc, &codebook);
        let bytes = read_buffers(ctx, encoder, &[(&assoc.chunk_sums, (layout.num_chunks() * codes * 4) as u64)]).unwrap();
        let gpu = layout.mask_association(&bytemuck::pod_collect_to_vec::<u8, f32>(&bytes[0]), codes);
        let mut cpu = vec![0.0; layout.ids.len() * codes];
        for &p in &layout.pixels {
            let p = p as usize;
            let m = layout.ids.iter().position(|&i| i == mask[p]).unwrap();
            for (k, v) in softmax_row(&f[p * D..(p + 1) * D], &book, codes).into_iter().enumerate() {
                cpu[m * codes + k] += v;
            }
        }
        (gpu, cpu)
    };
    let (gpu_assoc, cpu_assoc) = association(&features);
    let err = common::max_abs_diff(&gpu_assoc, &cpu_assoc);
    assert!(err < 1e-3, "association differs by {err}");
    // Large features make the logits' bound loose enough to underflow the fast sum: the exact
    // fallback must give the same association.
    let big: Vec<f64> = features.iter().map(|v| v * 400.0).collect();
    let (gpu_big, cpu_big) = association(&big);
    let err = common::max_abs_diff(&gpu_big, &cpu_big);
    assert!(err < 1e-2 && gpu_big.iter().all(|v| v.is_finite()), "association with large features differs by {err}");

    if !gradients {
        return;
    }
    let labels = assign_codes(&gpu_assoc, &layout.areas, codes, true);
    for l1 in [false, true] {
        let weights = CodebookLossWeights { sparsity: 0.3, concentration: 0.7, l1_concentration: l1, skip_agreeing: true };
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let assoc = kernels.prepare(&layout, codes);
        kernels.record_association(&mut encoder, &feature_buf, D, 0, &assoc, &codebook);
        // The features' gradient image (codebook losses reaching the features).
        let v_extra = unilift::gpu::kernel::storage_buffer(ctx, "v_extra", (pixels * D * 4) as u64);
        let (grad, loss_part) = kernels.record_losses(&mut encoder, &feature_buf, D, 0, &assoc, &labels, &weights, &codebook, Some(&v_extra));
        let bytes = read_buffers(ctx, encoder, &[(&grad, (codes * D * 4) as u64), (&loss_part, (layout.num_chunks() * LOSS_PARTS * 4) as u64), (&v_extra, (pixels * D * 4) as u64)]).unwrap();
        let got: Vec<f64> = bytemuck::pod_collect_to_vec::<u8, f32>(&bytes[0]).iter().map(|&v| v as f64).collect();
        let fd = common::central_difference(|b| losses(&features, None, b, codes, &mask, &layout, &labels, &weights, l1), &book, 1e-5);
        let err = common::relative_error(&got, &fd, 1e-9);
        eprintln!("codebook gradient (L1 concentration: {l1}) relative error {err:.2e}");
        assert!(err < 1e-3, "codebook gradient relative error {err:.3e}");
        let sums: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes[1]);
        let ce: f64 = sums.chunks_exact(LOSS_PARTS).map(|s| s[0] as f64).sum();
        let disagreeing: f64 = sums.chunks_exact(LOSS_PARTS).map(|s| s[2] as f64).sum();
        assert!(ce > 0.0 && ce.is_finite());
        assert!(disagreeing > 0.0, "random features cannot all agree with their labels");
        // Feature gradient: the norm is held constant in the concentration term (as in the
        // contrastive loss), so the reference differentiates with the norm frozen.
        let got_f: Vec<f64> = bytemuck::pod_collect_to_vec::<u8, f32>(&bytes[2]).iter().map(|&v| v as f64).collect();
        let norms: Vec<f64> = (0..pixels).map(|p| features[p * D..(p + 1) * D].iter().map(|v| v * v).sum::<f64>().sqrt() + 1e-6).collect();
        let fd_f = common::central_difference(|f| losses(f, Some(&norms), &book, codes, &mask, &layout, &labels, &weights, l1), &features, 1e-5);
        let err = common::relative_error(&got_f, &fd_f, 1e-9);
        eprintln!("feature gradient (L1 concentration: {l1}) relative error {err:.2e}");
        assert!(err < 1e-3, "feature gradient relative error {err:.3e}");
    }
}


#[test]
fn sparsity_is_skipped_when_every_argmax_agrees() {
    let Some(ctx) = common::gpu::context() else { return };
    // Two masks, each pixel's feature a positive multiple of its code: argmax == label everywhere.
    let codes = 4usize;
    let mut book = vec![0.0f32; codes * D];
    for k in 0..codes {
        book[k * D + k] = 1.0;
    }
    let mask: Vec<u16> = (0..64).map(|p| if p < 40 { 1 } else { 2 }).collect();
    let mut features = vec![0.0f32; mask.len() * D];
    for (p, &id) in mask.iter().enumerate() {
        features[p * D + id as usize] = 3.0;
        features[p * D + 3] = 0.1;
    }
    let feature_buf = unilift::gpu::kernel::storage_from(ctx, "features", &features);
    let codebook = Codebook::from_values(ctx, &book);
    let layout = MaskLayout::from_mask(&mask);
    let kernels = CodebookKernels::new(ctx);
    let labels = vec![1u32, 2];
    let run = |skip: bool| {
        let weights = CodebookLossWeights { sparsity: 1.0, concentration: 0.0, l1_concentration: false, skip_agreeing: skip };
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let assoc = kernels.prepare(&layout, codes);
        kernels.record_association(&mut encoder, &feature_buf, D, 0, &assoc, &codebook);
        let (grad, _) = kernels.record_losses(&mut encoder, &feature_buf, D, 0, &assoc, &labels, &weights, &codebook, None);
        let bytes = read_buffers(ctx, encoder, &[(&grad, (codes * D * 4) as u64)]).unwrap();
        bytemuck::pod_collect_to_vec::<u8, f32>(&bytes[0]).iter().map(|v| v.abs()).fold(0.0f32, f32::max)
    };
    assert_eq!(run(true), 0.0, "every argmax agrees: the sparsity gradient must be skipped");
    assert!(run(false) > 1e-4, "without the rule the cross-entropy still pulls the codes");
}

#[test]
fn noisy_label_filter_matches_reference() {
    let Some(ctx) = common::gpu::context() else { return };
    // With the broadcasting mask loop and with the plain one (3 masks: a run of eight part-full).
    for ctx in &common::gpu::loop_variants(ctx) {
        check_filter(ctx);
    }
}

fn check_filter(ctx: &unilift::gpu::GpuContext) {
    let (pixels, channels, offset) = (700usize, 32usize, 16usize);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(8);
    // Three masks whose features cluster around different directions, with some outliers.
    let dirs: Vec<Vec<f64>> = (0..3).map(|_| (0..D).map(|_| rng.random_range(-1.0..1.0)).collect()).collect();
    let mask: Vec<u16> = (0..pixels).map(|p| [4u16, 1, 8][p % 3]).collect();
    let mut features = vec![0.0f64; pixels * channels];
    for p in 0..pixels {
        let m = p % 3;
        let src = if rng.random::<f64>() < 0.15 { (m + 1) % 3 } else { m };
        for d in 0..D {
            features[p * channels + offset + d] = dirs[src][d] + rng.random_range(-0.3..0.3);
        }
    }
    let layout = MaskLayout::from_mask(&mask);
    let to32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let feature_buf = unilift::gpu::kernel::storage_from(ctx, "features", &to32(&features));
    let kernels = CodebookKernels::new(ctx);
    let filter = unilift::train::filter::NoisyLabelFilter::new(ctx);
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    let assoc = kernels.prepare(&layout, 8);
    let w = filter.record(&mut encoder, &feature_buf, channels, offset, &layout, &assoc, 0.8);
    let bytes = read_buffers(ctx, encoder, &[(&w, (pixels * 4) as u64), (&assoc.keep, (pixels * 4) as u64), (&assoc.kept, 4)]).unwrap();
    let gpu_w: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes[0]);
    let keep: Vec<u32> = bytemuck::pod_collect_to_vec(&bytes[1]);
    let kept: Vec<u32> = bytemuck::pod_collect_to_vec(&bytes[2]);

    // Reference: centroids of normalised features over all of a mask's pixels, temperatures
    // clip(0.1·φ, 0.1, 1), W = 1 − softmax probability of the own mask.
    let fhat: Vec<Vec<f64>> = (0..pixels)
        .map(|p| {
            let f = &features[p * channels + offset..p * channels + offset + D];
            let n = f.iter().map(|v| v * v).sum::<f64>().sqrt() + 1e-6;
            f.iter().map(|v| v / n).collect()
        })
        .collect();
    let ids = &layout.ids;
    let groups: Vec<Vec<usize>> = ids.iter().map(|&id| (0..pixels).filter(|&p| mask[p] == id).collect()).collect();
    let members = |m: usize| groups[m].iter().copied();
    let cents: Vec<Vec<f64>> = (0..ids.len()).map(|m| (0..D).map(|d| members(m).map(|p| fhat[p][d]).sum::<f64>() / members(m).count() as f64).collect()).collect();
    let temps: Vec<f64> = (0..ids.len())
        .map(|m| {
            let n = members(m).count() as f64;
            let s: f64 = members(m).map(|p| (0..D).map(|d| (fhat[p][d] - cents[m][d]).powi(2)).sum::<f64>().sqrt()).sum();
            (0.1 * (10.0 * s / (n * (n + 10.0).ln())).clamp(0.5, 1.0)).clamp(0.1, 1.0)
        })
        .collect();
    let mut expected_kept = 0;
    for p in 0..pixels {
        let own = ids.iter().position(|&i| i == mask[p]).unwrap();
        let z: Vec<f64> = (0..ids.len()).map(|m| (0..D).map(|d| fhat[p][d] * cents[m][d]).sum::<f64>() / temps[m]).collect();
        let mx = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let sum: f64 = z.iter().map(|v| (v - mx).exp()).sum();
        let w = 1.0 - (z[own] - mx).exp() / sum;
        assert!((gpu_w[p] as f64 - w).abs() < 1e-4, "pixel {p}: W {} vs {w}", gpu_w[p]);
        if w <= 0.8 {
            expected_kept += 1;
        }
        // keep is in grouped order: entry i is image pixel layout.pixels[i].
        let i = layout.pixels.iter().position(|&q| q as usize == p).unwrap();
        if (w - 0.8).abs() > 1e-4 {
            assert_eq!(keep[i], (w <= 0.8) as u32, "pixel {p}");
        }
    }
    assert!((kept[0] as i64 - expected_kept as i64).abs() <= 2, "kept {} vs {expected_kept}", kept[0]);
    assert!(kept[0] > 0 && (kept[0] as usize) < pixels, "the filter should drop the outliers only");
}

#[test]
fn gpu_argmax_leaves_out_unused_codes_like_the_cpu_rule() {
    let Some(ctx) = common::gpu::context() else { return };
    let (count, codes) = (500usize, 13usize);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(9);
    let features: Vec<f32> = (0..count * D).map(|_| rng.random_range(-1.0..1.0)).collect();
    let values: Vec<f32> = (0..codes * D).map(|_| rng.random_range(-0.5..0.5)).collect();
    // Codes 0, 3, 4 and 12 barely used: left out at 1e-3.
    let usage: Vec<f32> = (0..codes).map(|k| if [0, 3, 4, 12].contains(&k) { 1e-4 } else { 0.05 }).collect();
    let kernels = CodebookKernels::new(ctx);
    let feature_buf = unilift::gpu::kernel::storage_from(ctx, "features", &features);
    let codebook = Codebook::from_values(ctx, &values);
    for min_usage in [0.0, 1e-3] {
        let book = unilift::segment::InferenceCodebook::with_usage(values.clone(), Some(&usage), min_usage);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let (_, argmax) = kernels.record_argmax(&mut encoder, &feature_buf, count, D, 0, &codebook, Some(&book.excluded));
        let gpu: Vec<u32> = bytemuck::pod_collect_to_vec(&read_buffers(ctx, encoder, &[(&argmax, (count * 4) as u64)]).unwrap()[0]);
        let cpu: Vec<u32> = features.chunks_exact(D).map(|f| book.argmax(f).unwrap()).collect();
        assert_eq!(gpu, cpu, "min usage {min_usage}");
        let hits_excluded = gpu.iter().any(|&k| [0, 3, 4, 12].contains(&k));
        assert_eq!(hits_excluded, min_usage == 0.0, "min usage {min_usage}: the rarely used codes win some items only when kept");
    }
}
