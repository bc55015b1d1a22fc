//! The contrastive loss on rendered instance features (shaders/contrastive.wgsl): pixels are
//! sampled on the CPU, where the mask is, grouped by mask id; everything else runs on the GPU.

use std::collections::BTreeMap;
use std::sync::Arc;

use rand::Rng;

use crate::gpu::kernel::{groups_1d, preprocess, storage_buffer, storage_from, uniform_from, uniform_loop_flags, uniform_loop_wgsl, Binding, Kernel, LoopValue};
use crate::gpu::GpuContext;

/// Channels per level.
pub const FEATURE_DIM: usize = 16;
/// Clusters with at most this many draws take no part (released OmniSeg3D code).
pub const MIN_CLUSTER_SAMPLES: usize = 20;

/// Mirrors `ContrastParams` in shaders/contrastive.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ContrastParams {
    pub num_samples: u32,
    pub num_clusters: u32,
    pub channels: u32,
    pub offset: u32,
    pub loss_weight: f32,
    pub norm_weight: f32,
    /// Draws in all (Σ counts): the norm regulariser is a mean over draws.
    pub total_draws: f32,
    pub _pad: f32,
}

/// Sampled pixels grouped by cluster (mask id), as the kernels want them. Pixels are drawn with
/// replacement (the released loss), but each distinct pixel is one sample with a count: its
/// duplicates would repeat the same terms, and at low resolution most draws are duplicates
/// (32,768 draws over 128×96 pixels hit each about 2.7 times).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SampleSet {
    /// Pixel index per sample, cluster by cluster.
    pub pixels: Vec<u32>,
    /// Cluster index per sample.
    pub cluster: Vec<u32>,
    /// How many draws hit each sample's pixel.
    pub counts: Vec<u32>,
    /// `offsets[k]..offsets[k + 1]` are cluster k's samples.
    pub offsets: Vec<u32>,
    /// Mask id of each cluster.
    pub ids: Vec<u16>,
}

impl SampleSet {
    pub fn num_clusters(&self) -> usize {
        self.ids.len()
    }

    /// Draws `count` pixels uniformly with replacement and keeps the mask ids with more than
    /// `MIN_CLUSTER_SAMPLES` draws.
    pub fn draw(mask: &[u16], count: usize, rng: &mut impl Rng) -> SampleSet {
        if mask.is_empty() {
            return SampleSet::default();
        }
        let mut hits = vec![0u32; mask.len()];
        // Distinct pixels per mask id, in the order they were first drawn, and the id's draws.
        let mut by_id: BTreeMap<u16, (Vec<u32>, usize)> = BTreeMap::new();
        for _ in 0..count {
            let p = rng.random_range(0..mask.len());
            let entry = by_id.entry(mask[p]).or_default();
            if hits[p] == 0 {
                entry.0.push(p as u32);
            }
            hits[p] += 1;
            entry.1 += 1;
        }
        let mut set = SampleSet { offsets: vec![0], ..Default::default() };
        for (id, (pixels, draws)) in by_id {
            if draws <= MIN_CLUSTER_SAMPLES {
                continue;
            }
            let k = set.ids.len() as u32;
            set.cluster.extend(std::iter::repeat_n(k, pixels.len()));
            set.counts.extend(pixels.iter().map(|&p| hits[p as usize]));
            set.pixels.extend(pixels);
            set.offsets.push(set.pixels.len() as u32);
            set.ids.push(id);
        }
        set
    }

    /// Draws per cluster (Σ counts of its samples).
    pub fn cluster_draws(&self) -> Vec<u32> {
        self.offsets.windows(2).map(|w| self.counts[w[0] as usize..w[1] as usize].iter().sum()).collect()
    }

    /// Draws in all.
    pub fn total_draws(&self) -> u32 {
        self.counts.iter().sum()
    }

    /// The same draws with every duplicate spelled out (counts all 1): the form of the released
    /// loss, for reference implementations.
    pub fn expanded(&self) -> SampleSet {
        let mut set = SampleSet { offsets: vec![0], ids: self.ids.clone(), ..Default::default() };
        for k in 0..self.num_clusters() {
            for i in self.offsets[k] as usize..self.offsets[k + 1] as usize {
                let n = self.counts[i] as usize;
                set.pixels.extend(std::iter::repeat_n(self.pixels[i], n));
                set.cluster.extend(std::iter::repeat_n(k as u32, n));
                set.counts.extend(std::iter::repeat_n(1, n));
            }
            set.offsets.push(set.pixels.len() as u32);
        }
        set
    }

    /// The same samples without the cluster of mask id `id` (e.g. 0 when it marks "no mask").
    pub fn without_id(self, id: u16) -> SampleSet {
        let Some(k) = self.ids.iter().position(|&i| i == id) else { return self };
        let (from, to) = (self.offsets[k] as usize, self.offsets[k + 1] as usize);
        let removed = (to - from) as u32;
        let mut set = self;
        set.pixels.drain(from..to);
        set.cluster.drain(from..to);
        set.counts.drain(from..to);
        for c in set.cluster.iter_mut().skip(from) {
            *c -= 1;
        }
        set.offsets.remove(k + 1);
        for o in set.offsets.iter_mut().skip(k + 1) {
            *o -= removed;
        }
        set.ids.remove(k);
        set
    }
}

pub struct ContrastiveLoss {
    ctx: GpuContext,
    kernels: [Arc<Kernel>; 5],
}

/// Per-workgroup partial sums of the loss written by one `record` (their sum is the loss).
pub struct ContrastivePartials {
    pub buffer: wgpu::Buffer,
    pub len: usize,
}

impl ContrastiveLoss {
    pub fn new(ctx: &GpuContext) -> ContrastiveLoss {
        use Binding::{Read as R, ReadWrite as W, Uniform as U};
        let mut flags = uniform_loop_flags(&ctx.caps);
        if ctx.caps.float_atomics {
            flags.push("FLOAT_ATOMICS");
        }
        let values = [
            LoopValue { name: "u", ty: "V16", load: "centroid16({i})" },
            LoopValue { name: "inv_phi", ty: "f32", load: "1.0 / phi[{i}]" },
        ];
        let cluster_loop = uniform_loop_wgsl(&ctx.caps, "params.num_clusters", "k", &values, "logit_cluster(&acc, f0, f1, f2, f3, u, inv_phi, valid);");
        let src = preprocess(&super::with_vec16(include_str!("../../shaders/contrastive.wgsl")), &flags, &[("CLUSTER_LOOP", cluster_loop)]);
        let key = format!("contrastive_sg{}_{}", ctx.caps.fixed_subgroup_size, flags.join("_"));
        let b = [U, R, R, R, R, W, W, W, W, W, W, W, W, R, R];
        let kernels = ["normalize", "centroids_and_temperatures", "logits", "centroid_grad_kernel", "scatter"]
            .map(|e| Kernel::get(ctx, &key, &src, e, &b));
        ContrastiveLoss { ctx: ctx.clone(), kernels }
    }

    /// Records the loss for the 16 channels at `offset` of a `channels`-channel feature image,
    /// adding `loss_weight · dL/dF` (+ the norm regulariser) into `v_extra`. Returns the loss's
    /// partial sums, or `None` when no cluster is large enough.
    #[allow(clippy::too_many_arguments)]
    pub fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        features: &wgpu::Buffer,
        v_extra: &wgpu::Buffer,
        channels: usize,
        offset: usize,
        samples: &SampleSet,
        loss_weight: f32,
        norm_weight: f32,
    ) -> Option<ContrastivePartials> {
        let s = samples.pixels.len();
        let k = samples.num_clusters();
        if s == 0 || k == 0 {
            return None;
        }
        let ctx = &self.ctx;
        let params = ContrastParams {
            num_samples: s as u32,
            num_clusters: k as u32,
            channels: channels as u32,
            offset: offset as u32,
            loss_weight,
            norm_weight,
            total_draws: samples.total_draws() as f32,
            _pad: 0.0,
        };
        let params = uniform_from(ctx, "contrastive params", &params);
        let pixels = storage_from(ctx, "sample pixels", &samples.pixels);
        let cluster = storage_from(ctx, "sample clusters", &samples.cluster);
        let offsets = storage_from(ctx, "cluster offsets", &samples.offsets);
        let counts = storage_from(ctx, "sample counts", &samples.counts);
        let cluster_draws = storage_from(ctx, "cluster draws", &samples.cluster_draws());
        let d = FEATURE_DIM as u64 * 4;
        let fhat = storage_buffer(ctx, "normalised samples", s as u64 * d);
        let centroids = storage_buffer(ctx, "centroids", k as u64 * d);
        let phi = storage_buffer(ctx, "temperatures", k as u64 * 4);
        let sums = storage_buffer(ctx, "sample sums", s as u64 * 4);
        let sample_grad = storage_buffer(ctx, "sample gradients", s as u64 * d);
        let centroid_grad = storage_buffer(ctx, "centroid gradients", k as u64 * d);
        let g = groups_1d(s as u32);
        let len = (g[0] * g[1]) as usize;
        let partials = storage_buffer(ctx, "contrastive partials", (len * 4) as u64);
        let b = [&params, features, &pixels, &cluster, &offsets, &fhat, &centroids, &phi, &sums, &sample_grad, &centroid_grad, v_extra, &partials, &counts, &cluster_draws];
        self.kernels[0].dispatch(ctx, encoder, &b, g);
        self.kernels[1].dispatch(ctx, encoder, &b, [k as u32, 1, 1]);
        self.kernels[2].dispatch(ctx, encoder, &b, g);
        self.kernels[3].dispatch(ctx, encoder, &b, [k.div_ceil(4) as u32, 1, 1]);
        self.kernels[4].dispatch(ctx, encoder, &b, g);
        Some(ContrastivePartials { buffer: partials, len })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn draw_groups_by_id_and_drops_small_clusters() {
        // 90% id 3, 10% id 9 over 1000 pixels; 8 samples of id 9 expected from 80 draws → dropped.
        let mask: Vec<u16> = (0..1000).map(|i| if i < 900 { 3 } else { 9 }).collect();
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        let set = SampleSet::draw(&mask, 80, &mut rng);
        assert_eq!(set.ids, vec![3]);
        assert_eq!(*set.offsets.last().unwrap() as usize, set.pixels.len());
        assert!(set.pixels.iter().all(|&p| mask[p as usize] == 3));
        let big = SampleSet::draw(&mask, 4000, &mut rng);
        // Dropping a cluster keeps the others' samples, offsets and cluster numbers consistent.
        let first = big.ids[0];
        let dropped = big.clone().without_id(first);
        assert_eq!(dropped.ids, big.ids[1..].to_vec());
        assert_eq!(dropped.offsets.len(), dropped.ids.len() + 1);
        assert_eq!(*dropped.offsets.last().unwrap() as usize, dropped.pixels.len());
        for (k, w) in dropped.offsets.windows(2).enumerate() {
            for i in w[0] as usize..w[1] as usize {
                assert_eq!(dropped.cluster[i], k as u32);
                assert_eq!(mask[dropped.pixels[i] as usize], dropped.ids[k]);
            }
        }
        assert_eq!(big.ids, vec![3, 9]);
        let k9 = &big.pixels[big.offsets[1] as usize..big.offsets[2] as usize];
        assert!(k9.iter().all(|&p| mask[p as usize] == 9));
        assert!(big.cluster[..big.offsets[1] as usize].iter().all(|&c| c == 0));
        assert_eq!(std::mem::size_of::<ContrastParams>(), 32);
        // Distinct pixels with counts: the draws add up, and spelled out they are the same draws.
        let dense = SampleSet::draw(&mask, 5000, &mut rng);
        assert_eq!(dense.total_draws(), 5000);
        assert!(dense.pixels.len() < 5000, "duplicates must merge");
        let mut seen = dense.pixels.clone();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), dense.pixels.len(), "a pixel appears once");
        let draws = dense.cluster_draws();
        for k in 0..dense.num_clusters() {
            let (lo, hi) = (dense.offsets[k] as usize, dense.offsets[k + 1] as usize);
            assert_eq!(dense.counts[lo..hi].iter().sum::<u32>(), draws[k]);
            assert!(draws[k] as usize > MIN_CLUSTER_SAMPLES);
        }
        let spelled = dense.expanded();
        assert_eq!(spelled.pixels.len(), 5000);
        assert_eq!(spelled.cluster_draws(), draws);
        assert!(spelled.counts.iter().all(|&c| c == 1));
        let dropped = dense.clone().without_id(dense.ids[0]);
        assert_eq!(dropped.total_draws(), 5000 - draws[0]);
        assert_eq!(dropped.counts.len(), dropped.pixels.len());
    }
}
