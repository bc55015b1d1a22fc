//! The Gaussian model on the GPU: one storage buffer per parameter group (structure of arrays,
//! so no single binding outgrows the 128 MiB limit long before the model does).

use crate::gpu::kernel::{read_buffers, storage_buffer, storage_from, storage_size};
use crate::gpu::{GpuContext, GpuError};
use crate::model::gaussians::sh_coeffs;
use crate::model::GaussianCloud;

/// SH rest coefficients stored per Gaussian on the GPU (degree 3 always, zero-filled).
pub const SH_REST_FLOATS: usize = 45;

/// Parameter groups in a fixed order (buffers, gradients and optimizer state use it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum ParamGroup {
    Means,
    LogScales,
    Quats,
    Opacity,
    ShDc,
    ShRest,
    Extra,
}

impl ParamGroup {
    pub const ALL: [ParamGroup; 7] =
        [ParamGroup::Means, ParamGroup::LogScales, ParamGroup::Quats, ParamGroup::Opacity, ParamGroup::ShDc, ParamGroup::ShRest, ParamGroup::Extra];

    /// Floats per Gaussian.
    pub fn width(self, extra_channels: usize) -> usize {
        match self {
            ParamGroup::Means | ParamGroup::LogScales | ParamGroup::ShDc => 3,
            ParamGroup::Quats => 4,
            ParamGroup::Opacity => 1,
            ParamGroup::ShRest => SH_REST_FLOATS,
            ParamGroup::Extra => extra_channels,
        }
    }
}

/// The model's parameters as flat per-group arrays in GPU layout.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FlatParams {
    pub count: usize,
    pub extra_channels: usize,
    /// Indexed like `ParamGroup::ALL`.
    pub groups: [Vec<f32>; 7],
}

impl FlatParams {
    pub fn from_cloud(cloud: &GaussianCloud) -> FlatParams {
        let n = cloud.len();
        let k = sh_coeffs(cloud.sh_degree);
        let mut sh_dc = Vec::with_capacity(n * 3);
        let mut sh_rest = vec![0.0f32; n * SH_REST_FLOATS];
        for g in 0..n {
            let base = g * k * 3;
            sh_dc.extend_from_slice(&cloud.sh[base..base + 3]);
            for j in 1..k {
                for ch in 0..3 {
                    sh_rest[g * SH_REST_FLOATS + (j - 1) * 3 + ch] = cloud.sh[base + j * 3 + ch];
                }
            }
        }
        FlatParams {
            count: n,
            extra_channels: cloud.extra_channels,
            groups: [
                cloud.means.iter().flatten().copied().collect(),
                cloud.log_scales.iter().flatten().copied().collect(),
                cloud.rotations.iter().flatten().copied().collect(),
                cloud.opacity_logits.clone(),
                sh_dc,
                sh_rest,
                cloud.extra.clone(),
            ],
        }
    }

    /// The Gaussians at `indices`, in that order.
    pub fn gather(&self, indices: &[usize]) -> FlatParams {
        let c = self.extra_channels;
        let groups = std::array::from_fn(|i| {
            let w = ParamGroup::ALL[i].width(c);
            let src = &self.groups[i];
            let mut out = Vec::with_capacity(indices.len() * w);
            for &g in indices {
                out.extend_from_slice(&src[g * w..(g + 1) * w]);
            }
            out
        });
        FlatParams { count: indices.len(), extra_channels: c, groups }
    }

    /// Appends `other` (same channel count) after these Gaussians.
    pub fn append(&mut self, other: &FlatParams) {
        assert_eq!(self.extra_channels, other.extra_channels);
        for (dst, src) in self.groups.iter_mut().zip(&other.groups) {
            dst.extend_from_slice(src);
        }
        self.count += other.count;
    }

    /// All-zero parameters for `count` Gaussians (fresh optimizer moments).
    pub fn zeros(count: usize, extra_channels: usize) -> FlatParams {
        let groups = std::array::from_fn(|i| vec![0.0; count * ParamGroup::ALL[i].width(extra_channels)]);
        FlatParams { count, extra_channels, groups }
    }

    /// Back to a cloud at `sh_degree` (higher stored bands are dropped). The GPU model carries no
    /// passthrough PLY properties.
    pub fn to_cloud(&self, sh_degree: u32) -> GaussianCloud {
        let n = self.count;
        let k = sh_coeffs(sh_degree);
        let g = &self.groups;
        let mut sh = Vec::with_capacity(n * k * 3);
        for i in 0..n {
            sh.extend_from_slice(&g[4][i * 3..i * 3 + 3]);
            sh.extend_from_slice(&g[5][i * SH_REST_FLOATS..i * SH_REST_FLOATS + (k - 1) * 3]);
        }
        GaussianCloud {
            means: g[0].chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            log_scales: g[1].chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            rotations: g[2].chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
            opacity_logits: g[3].clone(),
            sh_degree,
            sh,
            extra_channels: self.extra_channels,
            extra: g[6].clone(),
            passthrough: Vec::new(),
        }
    }
}

/// The model's parameter buffers. Capacity may exceed `count` (buffers are reused on growth).
pub struct GpuGaussians {
    pub count: usize,
    pub extra_channels: usize,
    /// Indexed like `ParamGroup::ALL`.
    pub buffers: [wgpu::Buffer; 7],
}

impl GpuGaussians {
    pub fn upload(ctx: &GpuContext, cloud: &GaussianCloud) -> Result<GpuGaussians, GpuError> {
        Self::upload_flat(ctx, &FlatParams::from_cloud(cloud))
    }

    pub fn upload_flat(ctx: &GpuContext, flat: &FlatParams) -> Result<GpuGaussians, GpuError> {
        let max = ctx.max_binding_bytes();
        for (group, data) in ParamGroup::ALL.iter().zip(&flat.groups) {
            let bytes = (data.len() * 4) as u64;
            if storage_size(bytes) > max {
                return Err(GpuError::Limit(format!(
                    "{} Gaussians need {bytes} bytes for {group:?}, above this GPU's {max}-byte storage binding limit",
                    flat.count
                )));
            }
        }
        let buffers = std::array::from_fn(|i| storage_from(ctx, &format!("{:?}", ParamGroup::ALL[i]), &flat.groups[i]));
        Ok(GpuGaussians { count: flat.count, extra_channels: flat.extra_channels, buffers })
    }

    pub fn buffer(&self, group: ParamGroup) -> &wgpu::Buffer {
        &self.buffers[group as usize]
    }

    /// The groups projection reads, in the binding order of project.wgsl and
    /// project_backward.wgsl (means, log-scales, quaternions, opacity, SH DC, SH rest).
    pub fn projection_inputs(&self) -> &[wgpu::Buffer] {
        &self.buffers[..6]
    }

    pub fn download_flat(&self, ctx: &GpuContext) -> Result<FlatParams, GpuError> {
        download_groups(ctx, &self.buffers, self.count, self.extra_channels)
    }

    pub fn download(&self, ctx: &GpuContext, sh_degree: u32) -> Result<GaussianCloud, GpuError> {
        Ok(self.download_flat(ctx)?.to_cloud(sh_degree))
    }

    /// Buffers holding `flat` (parameters, gradients or optimizer moments).
    pub fn upload_groups(ctx: &GpuContext, flat: &FlatParams, label: &str) -> [wgpu::Buffer; 7] {
        std::array::from_fn(|i| storage_from(ctx, &format!("{label} {:?}", ParamGroup::ALL[i]), &flat.groups[i]))
    }

    /// Zeroed buffers shaped like the parameters (gradients, optimizer moments).
    pub fn zeros_like(ctx: &GpuContext, count: usize, extra_channels: usize, label: &str) -> [wgpu::Buffer; 7] {
        std::array::from_fn(|i| {
            let g = ParamGroup::ALL[i];
            storage_buffer(ctx, &format!("{label} {g:?}"), (count * g.width(extra_channels) * 4) as u64)
        })
    }
}

/// Reads parameter-shaped buffers (parameters, gradients, optimizer moments) back in one submission.
pub fn download_groups(ctx: &GpuContext, buffers: &[wgpu::Buffer; 7], count: usize, extra_channels: usize) -> Result<FlatParams, GpuError> {
    let encoder = ctx.device.create_command_encoder(&Default::default());
    let sources: Vec<(&wgpu::Buffer, u64)> = ParamGroup::ALL
        .iter()
        .zip(buffers)
        .map(|(g, b)| (b, (count * g.width(extra_channels) * 4) as u64))
        .collect();
    let bytes = read_buffers(ctx, encoder, &sources)?;
    let groups = std::array::from_fn(|i| bytemuck::pod_collect_to_vec::<u8, f32>(&bytes[i]));
    Ok(FlatParams { count, extra_channels, groups })
}
