//! The object-level codebook (shaders/codebook.wgsl): association of rendered features with L
//! codes, the area-aware cost matrix and its one-to-one assignment (CPU, `lsap`), and the
//! sparsity and concentration losses that train the codebook.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::gpu::kernel::{groups_1d, preprocess, storage_buffer, storage_from, uniform_from, uniform_loop_flags, uniform_loop_wgsl, Binding, Kernel, LoopValue};
use crate::gpu::GpuContext;

pub const CODE_DIM: usize = 16;
const CHUNK: usize = 256;

/// Mirrors `CodebookParams` in shaders/codebook.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CodebookParams {
    pub count: u32,
    pub channels: u32,
    pub offset: u32,
    pub codes: u32,
    pub num_chunks: u32,
    pub l1_concentration: u32,
    pub skip_agreeing: u32,
    pub _pad: u32,
    pub sparsity_scale: f32,
    pub concentration_scale: f32,
    pub _pad2: [f32; 2],
}

/// A view's mask as the kernels want it: pixels grouped by mask id (ascending), cut into chunks
/// of at most 256 pixels of one mask.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MaskLayout {
    pub pixels: Vec<u32>,
    /// (mask index, start, end) per chunk, flattened.
    pub chunks: Vec<u32>,
    /// Mask ids in ascending order; mask index i is `ids[i]`.
    pub ids: Vec<u16>,
    pub areas: Vec<u32>,
}

impl MaskLayout {
    /// `count` pixels drawn uniformly without replacement (all of them when `count` is 0 or not
    /// smaller than the mask): sums over a mask then scale with its area, as the area-aware cost
    /// needs, and means over pixels stay unbiased.
    /// With `skip_id`, the pixels of that mask id take no part (and are never drawn).
    pub fn sampled(mask: &[u16], count: usize, skip_id: Option<u16>, rng: &mut impl rand::Rng) -> MaskLayout {
        let usable: Vec<u32> = match skip_id {
            Some(id) => (0..mask.len() as u32).filter(|&p| mask[p as usize] != id).collect(),
            None => Vec::new(),
        };
        let total = if skip_id.is_some() { usable.len() } else { mask.len() };
        let pixel = |i: usize| if skip_id.is_some() { usable[i] } else { i as u32 };
        if count == 0 || count >= total {
            return MaskLayout::from_pixels(mask, (0..total).map(pixel));
        }
        let mut picked: Vec<u32> = rand::seq::index::sample(rng, total, count).into_iter().map(pixel).collect();
        picked.sort_unstable();
        MaskLayout::from_pixels(mask, picked)
    }

    pub fn from_mask(mask: &[u16]) -> MaskLayout {
        MaskLayout::from_pixels(mask, 0..mask.len() as u32)
    }

    /// The layout of a subset of the mask's pixels (indices into `mask`).
    pub fn from_pixels(mask: &[u16], pixels: impl IntoIterator<Item = u32>) -> MaskLayout {
        let mut groups: BTreeMap<u16, Vec<u32>> = BTreeMap::new();
        for p in pixels {
            groups.entry(mask[p as usize]).or_default().push(p);
        }
        let mut layout = MaskLayout::default();
        for (m, (id, pixels)) in groups.into_iter().enumerate() {
            let base = layout.pixels.len();
            for start in (0..pixels.len()).step_by(CHUNK) {
                let end = (start + CHUNK).min(pixels.len());
                layout.chunks.extend_from_slice(&[m as u32, (base + start) as u32, (base + end) as u32]);
            }
            layout.ids.push(id);
            layout.areas.push(pixels.len() as u32);
            layout.pixels.extend(pixels);
        }
        layout
    }

    pub fn num_chunks(&self) -> usize {
        self.chunks.len() / 3
    }

    /// Mask index of every entry of `pixels`.
    pub fn pixel_masks(&self) -> Vec<u32> {
        self.areas.iter().enumerate().flat_map(|(m, &a)| std::iter::repeat_n(m as u32, a as usize)).collect()
    }

    /// `mask_chunks[m]..mask_chunks[m + 1]` are mask m's chunks.
    pub fn mask_chunks(&self) -> Vec<u32> {
        let mut out = vec![0u32; self.ids.len() + 1];
        for chunk in self.chunks.chunks_exact(3) {
            out[chunk[0] as usize + 1] += 1;
        }
        for m in 0..self.ids.len() {
            out[m + 1] += out[m];
        }
        out
    }

    /// Per-mask association with every code, `[masks × codes]`, from the per-chunk sums.
    pub fn mask_association(&self, chunk_sums: &[f32], codes: usize) -> Vec<f64> {
        let mut out = vec![0.0f64; self.ids.len() * codes];
        for (c, chunk) in self.chunks.chunks_exact(3).enumerate() {
            let m = chunk[0] as usize;
            for k in 0..codes {
                out[m * codes + k] += chunk_sums[c * codes + k] as f64;
            }
        }
        out
    }
}

/// One-to-one assignment of masks to codes maximising the association (`area_aware`: the
/// summed probability, Unified-Lift Eq. 5; otherwise divided by the mask area, as Panoptic
/// Lifting). Masks beyond the number of codes (by ascending id) map to code 0.
pub fn assign_codes(association: &[f64], areas: &[u32], codes: usize, area_aware: bool) -> Vec<u32> {
    let masks = areas.len();
    let rows = masks.min(codes);
    let mut score = Vec::with_capacity(rows * codes);
    for m in 0..rows {
        let scale = if area_aware { 1.0 } else { 1.0 / areas[m].max(1) as f64 };
        score.extend(association[m * codes..(m + 1) * codes].iter().map(|v| v * scale));
    }
    let mut labels = vec![0u32; masks];
    if let Ok((r, c)) = lsap::solve(rows, codes, &score, true) {
        for (m, k) in r.into_iter().zip(c) {
            labels[m] = k as u32;
        }
    }
    labels
}

/// Codebook values with their Adam moments.
pub struct Codebook {
    pub codes: usize,
    pub values: wgpu::Buffer,
    pub m: wgpu::Buffer,
    pub v: wgpu::Buffer,
    pub step: u32,
    /// Per code, a running mean (decay `USAGE_DECAY` per step) of the share of a view's pixels
    /// whose mask the assignment gave this code. Kept on the CPU: the assignment is there.
    pub usage: Vec<f64>,
}

/// Per-step decay of `Codebook::usage`: about the last 100 steps count.
pub const USAGE_DECAY: f64 = 0.99;

impl Codebook {
    /// Released initialisation: uniform in ±0.25.
    pub fn new(ctx: &GpuContext, codes: usize, seed: u64) -> Codebook {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed ^ 0xc0de);
        let init: Vec<f32> = (0..codes * CODE_DIM).map(|_| rng.random_range(-0.25..0.25)).collect();
        Codebook::from_values(ctx, &init)
    }

    pub fn from_values(ctx: &GpuContext, values: &[f32]) -> Codebook {
        let bytes = (values.len() * 4) as u64;
        Codebook {
            codes: values.len() / CODE_DIM,
            values: storage_from(ctx, "codebook", values),
            m: storage_buffer(ctx, "codebook m", bytes),
            v: storage_buffer(ctx, "codebook v", bytes),
            step: 0,
            usage: vec![0.0; values.len() / CODE_DIM],
        }
    }

    /// `usage` as stored in codebook.json and read by the inference rule.
    pub fn usage_f32(&self) -> Vec<f32> {
        self.usage.iter().map(|&u| u as f32).collect()
    }

    /// Folds one view's assignment (`labels[m]` for mask `m` of `areas[m]` pixels) into `usage`.
    pub fn record_usage(&mut self, labels: &[u32], areas: &[u32]) {
        let total = areas.iter().map(|&a| a as f64).sum::<f64>().max(1.0);
        for u in &mut self.usage {
            *u *= USAGE_DECAY;
        }
        for (&k, &a) in labels.iter().zip(areas) {
            if let Some(u) = self.usage.get_mut(k as usize) {
                *u += (1.0 - USAGE_DECAY) * a as f64 / total;
            }
        }
    }
}

/// One view's buffers for one level: the grouped layout, the filter's verdict and the
/// association pass's outputs.
pub struct Association {
    pub lse: wgpu::Buffer,
    pub argmax: wgpu::Buffer,
    /// Per chunk and code, Σ P(k) over the chunk's pixels (`[chunks × codes]`).
    pub chunk_sums: wgpu::Buffer,
    /// Per chunk and code, Σ_kept P(k)·F (`[chunks × codes × 16]`).
    pub grad_part: wgpu::Buffer,
    pub layout_pixels: wgpu::Buffer,
    pub layout_chunks: wgpu::Buffer,
    /// Per pixel 1 = used by the codebook losses (all, until the noisy-label filter runs).
    pub keep: wgpu::Buffer,
    /// `kept[0]` = number of kept pixels.
    pub kept: wgpu::Buffer,
    pub count: usize,
    pub num_chunks: usize,
}

pub struct CodebookKernels {
    ctx: GpuContext,
    kernels: [Arc<Kernel>; 6],
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CodebookLossWeights {
    pub sparsity: f32,
    pub concentration: f32,
    pub l1_concentration: bool,
    /// Skip the sparsity term when every kept pixel's argmax already equals its label (released).
    pub skip_agreeing: bool,
}

/// Number of floats per chunk in the losses' partial sums: (cross-entropy, concentration,
/// disagreeing pixels, unused).
pub const LOSS_PARTS: usize = 4;

/// The pixel loop of `associate` and the first code loop of `log_sum_exp8` (codebook.wgsl):
/// every thread of a subgroup walks the same pixels (codes), see `uniform_loop_wgsl`.
fn associate_pixels_wgsl(caps: &crate::gpu::GpuCaps) -> String {
    let values = [
        LoopValue { name: "f", ty: "V16", load: "chunk_feat[{i}]" },
        LoopValue { name: "z", ty: "f32", load: "chunk_lse[{i}]" },
        LoopValue { name: "kp", ty: "f32", load: "f32(chunk_keep[{i}])" },
    ];
    // A padding pixel gets an infinite log-sum-exp: its probabilities are 0.
    uniform_loop_wgsl(caps, "len", "i", &values, "associate_pixel(&acc, f, select(3.0e38, z, valid), kp, c0, c1, c2, c3);")
}

fn lse_codes_wgsl(caps: &crate::gpu::GpuCaps) -> String {
    let values = [
        LoopValue { name: "c", ty: "V16", load: "code({i})" },
        LoopValue { name: "ex", ty: "bool", load: "skip_excluded && excluded({i})" },
    ];
    uniform_loop_wgsl(caps, "params.codes", "k", &values, "lse_code(&run, x, c, k, valid, ex, bound_lo, bound_hi);")
}

impl CodebookKernels {
    pub fn new(ctx: &GpuContext) -> CodebookKernels {
        use Binding::{Read as R, ReadWrite as W, Uniform as U};
        let template = super::with_vec16(include_str!("../../shaders/codebook.wgsl"));
        let sg = ctx.caps.fixed_subgroup_size;
        let flags = uniform_loop_flags(&ctx.caps);
        let src = preprocess(&template, &flags, &[("ASSOCIATE_PIXELS", associate_pixels_wgsl(&ctx.caps)), ("LSE_CODES", lse_codes_wgsl(&ctx.caps))]);
        let b = [U, R, R, R, R, R, R, W, W, W, W, W, W, R, W, W, W];
        let key = format!("codebook_sg{sg}_{}", flags.join("_"));
        let kernels = ["code_lse", "associate", "label_terms", "grad_reduce", "feature_grad", "pixel_lse"].map(|e| Kernel::get(ctx, &key, &src, e, &b));
        CodebookKernels { ctx: ctx.clone(), kernels }
    }

    /// A placeholder for a binding the entry point does not touch (writable bindings may not
    /// alias, so each gets its own).
    fn dummy(&self) -> wgpu::Buffer {
        storage_buffer(&self.ctx, "unused", 16)
    }

    /// `argmax_k F_n · c_k` for `count` feature vectors of `channels` floats (16 used at `offset`),
    /// over the codes not `excluded` (all when `None`).
    #[allow(clippy::too_many_arguments)]
    pub fn record_argmax(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        features: &wgpu::Buffer,
        count: usize,
        channels: usize,
        offset: usize,
        codebook: &Codebook,
        excluded: Option<&[bool]>,
    ) -> (wgpu::Buffer, wgpu::Buffer) {
        let ctx = &self.ctx;
        // The values, then one flag per code (see `InferenceCodebook::gpu_words`).
        let value_bytes = (codebook.codes * CODE_DIM * 4) as u64;
        let flags: Vec<f32> = (0..codebook.codes.next_multiple_of(4)).map(|k| if excluded.and_then(|e| e.get(k)).copied().unwrap_or(false) { 1.0 } else { 0.0 }).collect();
        let with_flags = storage_buffer(ctx, "codebook with flags", value_bytes + flags.len() as u64 * 4);
        ctx.queue.write_buffer(&with_flags, value_bytes, bytemuck::cast_slice(&flags));
        encoder.copy_buffer_to_buffer(&codebook.values, 0, &with_flags, 0, value_bytes);
        let params = CodebookParams { count: count as u32, channels: channels as u32, offset: offset as u32, codes: codebook.codes as u32, ..Default::default() };
        let params = uniform_from(ctx, "codebook params", &params);
        let lse = storage_buffer(ctx, "lse", count as u64 * 4);
        let argmax = storage_buffer(ctx, "argmax", count as u64 * 4);
        let r = self.dummy();
        let w: [wgpu::Buffer; 7] = std::array::from_fn(|_| self.dummy());
        let b = [&params, features, &with_flags, &r, &r, &r, &r, &lse, &argmax, &w[0], &w[1], &w[2], &w[3], &r, &w[4], &w[5], &w[6]];
        self.kernels[0].dispatch(ctx, encoder, &b, groups_1d(count as u32));
        (lse, argmax)
    }

    /// Uploads a view's grouped layout (every pixel kept) and allocates the association outputs.
    pub fn prepare(&self, layout: &MaskLayout, codes: usize) -> Association {
        let ctx = &self.ctx;
        let count = layout.pixels.len();
        let chunks = layout.num_chunks();
        Association {
            lse: storage_buffer(ctx, "lse", count as u64 * 4),
            argmax: storage_buffer(ctx, "argmax", count as u64 * 4),
            chunk_sums: storage_buffer(ctx, "chunk code sums", (chunks * codes * 4) as u64),
            grad_part: storage_buffer(ctx, "chunk expected features", (chunks * codes * CODE_DIM * 4) as u64),
            layout_pixels: storage_from(ctx, "mask pixels", &layout.pixels),
            layout_chunks: storage_from(ctx, "mask chunks", &layout.chunks),
            keep: storage_from(ctx, "keep", &vec![1u32; count]),
            kept: storage_from(ctx, "kept count", &[count as u32, 0, 0, 0]),
            count,
            num_chunks: chunks,
        }
    }

    fn params(&self, assoc: &Association, channels: usize, offset: usize, codebook: &Codebook, weights: Option<&CodebookLossWeights>) -> wgpu::Buffer {
        let codes = codebook.codes;
        let mut p = CodebookParams {
            count: assoc.count as u32,
            channels: channels as u32,
            offset: offset as u32,
            codes: codes as u32,
            num_chunks: assoc.num_chunks as u32,
            ..Default::default()
        };
        if let Some(w) = weights {
            p.l1_concentration = w.l1_concentration as u32;
            p.skip_agreeing = w.skip_agreeing as u32;
            p.sparsity_scale = w.sparsity / (codes as f32).ln().max(1e-6);
            p.concentration_scale = w.concentration;
        }
        uniform_from(&self.ctx, "codebook params", &p)
    }

    /// Association pass over a view (after the noisy-label filter, whose verdict it reads):
    /// per-pixel lse/argmax, per-chunk code sums and the label-free part of the sparsity gradient.
    pub fn record_association(&self, encoder: &mut wgpu::CommandEncoder, features: &wgpu::Buffer, channels: usize, offset: usize, assoc: &Association, codebook: &Codebook) {
        let ctx = &self.ctx;
        let params = self.params(assoc, channels, offset, codebook, None);
        let r = self.dummy();
        let w: [wgpu::Buffer; 5] = std::array::from_fn(|_| self.dummy());
        let b = view_bindings(&params, features, codebook, assoc, [&r, &w[0], &w[1], &w[2], &w[3], &w[4]]);
        // A workgroup of the per-pixel pass covers 256 pixels (32 threads, eight each).
        self.kernels[5].dispatch(ctx, encoder, &b, groups_1d(assoc.count as u32));
        self.kernels[1].dispatch(ctx, encoder, &b, [assoc.num_chunks as u32, 1, 1]);
    }

    /// Codebook gradient of the sparsity and concentration losses for the given pseudo-labels
    /// (one code per mask), and with `feature_grad` the same losses' gradient w.r.t. the features
    /// added into it. Returns (gradient [codes × 16], loss sums [LOSS_PARTS · chunks]).
    #[allow(clippy::too_many_arguments)]
    pub fn record_losses(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        features: &wgpu::Buffer,
        channels: usize,
        offset: usize,
        assoc: &Association,
        labels: &[u32],
        weights: &CodebookLossWeights,
        codebook: &Codebook,
        feature_grad: Option<&wgpu::Buffer>,
    ) -> (wgpu::Buffer, wgpu::Buffer) {
        let ctx = &self.ctx;
        let chunks = assoc.num_chunks;
        let codes = codebook.codes;
        let params = self.params(assoc, channels, offset, codebook, Some(weights));
        let labels = storage_from(ctx, "mask labels", labels);
        let loss_part = storage_buffer(ctx, "codebook loss partials", (chunks * LOSS_PARTS * 4) as u64);
        let grad = storage_buffer(ctx, "codebook gradient", (codes * CODE_DIM * 4) as u64);
        let chunk_terms = storage_buffer(ctx, "chunk label terms", (chunks * 2 * CODE_DIM * 4) as u64);
        let mismatches = storage_buffer(ctx, "disagreeing pixels", 16);
        let unused = self.dummy();
        let v_extra = feature_grad.unwrap_or(&unused);
        let b = view_bindings(&params, features, codebook, assoc, [&labels, &loss_part, &grad, &chunk_terms, &mismatches, v_extra]);
        self.kernels[2].dispatch(ctx, encoder, &b, [chunks as u32, 1, 1]);
        self.kernels[3].dispatch_1d(ctx, encoder, &b, (codes * CODE_DIM) as u32);
        if feature_grad.is_some() {
            self.kernels[4].dispatch_1d(ctx, encoder, &b, assoc.count as u32);
        }
        (grad, loss_part)
    }
}

/// The bindings of the per-view entry points: the view's buffers and the label step's
/// [labels, loss_part, grad, chunk_terms, mismatches, v_extra] (placeholders before the
/// assignment).
fn view_bindings<'a>(params: &'a wgpu::Buffer, features: &'a wgpu::Buffer, codebook: &'a Codebook, assoc: &'a Association, step: [&'a wgpu::Buffer; 6]) -> [&'a wgpu::Buffer; 17] {
    let [labels, loss_part, grad, chunk_terms, mismatches, v_extra] = step;
    [
        params,
        features,
        &codebook.values,
        &assoc.layout_pixels,
        &assoc.layout_chunks,
        labels,
        &assoc.keep,
        &assoc.lse,
        &assoc.argmax,
        &assoc.chunk_sums,
        &assoc.grad_part,
        loss_part,
        grad,
        &assoc.kept,
        chunk_terms,
        mismatches,
        v_extra,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_groups_and_chunks() {
        let mut mask = vec![7u16; 600];
        mask[5] = 2;
        mask[599] = 2;
        let l = MaskLayout::from_mask(&mask);
        assert_eq!(l.ids, vec![2, 7]);
        assert_eq!(l.areas, vec![2, 598]);
        assert_eq!(&l.pixels[..2], &[5, 599]);
        // mask 2: one chunk; mask 7: 598 pixels -> 3 chunks.
        assert_eq!(l.num_chunks(), 4);
        assert_eq!(&l.chunks[3..6], &[1, 2, 258]);
        assert_eq!(std::mem::size_of::<CodebookParams>(), 48);
    }

    #[test]
    fn sampled_layout_keeps_area_proportions() {
        use rand::SeedableRng;
        let mask: Vec<u16> = (0..10_000).map(|p| if p < 7_500 { 3 } else { 9 }).collect();
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        let l = MaskLayout::sampled(&mask, 2_000, None, &mut rng);
        assert_eq!(l.pixels.len(), 2_000);
        assert_eq!(l.ids, vec![3, 9]);
        let share = l.areas[0] as f64 / 2_000.0;
        assert!((share - 0.75).abs() < 0.05, "share {share}");
        let mut unique = l.pixels.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), 2_000, "sampled without replacement");
        assert!(l.pixels.iter().all(|&p| mask[p as usize] == l.ids[if p < 7_500 { 0 } else { 1 }]));
        assert_eq!(MaskLayout::sampled(&mask, 0, None, &mut rng), MaskLayout::from_mask(&mask));
        // Skipping an id: the full budget is drawn from the other pixels.
        let l = MaskLayout::sampled(&mask, 2_000, Some(3), &mut rng);
        assert_eq!((l.pixels.len(), l.ids.clone()), (2_000, vec![9]));
        assert_eq!(MaskLayout::sampled(&mask, 0, Some(9), &mut rng).pixels.len(), 7_500);
    }

    #[test]
    fn assignment_is_one_to_one_and_area_aware() {
        // Mask 0 is large and spreads over codes 0 and 1; mask 1 is small and sure of code 0.
        let association = vec![60.0, 40.0, 0.0, 9.0, 1.0, 0.0];
        let areas = [100, 10];
        let aware = assign_codes(&association, &areas, 3, true);
        assert_eq!(aware, vec![0, 1]);
        let normalised = assign_codes(&association, &areas, 3, false);
        assert_eq!(normalised, vec![1, 0]);
        // More masks than codes: the extra ones map to code 0.
        let labels = assign_codes(&[1.0, 0.0, 0.0, 1.0, 0.5, 0.5], &[1, 1, 1], 2, true);
        assert_eq!(labels, vec![0, 1, 0]);
    }
}
