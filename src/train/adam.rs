//! Adam on the GPU, one dispatch per parameter group (shaders/adam.wgsl).

use std::sync::Arc;

use crate::gpu::kernel::{uniform_from, Binding, Kernel};
use crate::gpu::GpuContext;
use crate::render::{GpuGaussians, ParamGroup};

/// Mirrors `AdamParams` in shaders/adam.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct AdamParams {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub bias1: f32,
    pub bias2: f32,
    pub count: u32,
    pub _pad: u32,
}

/// First and second moments for every parameter group, and the step counter.
pub struct AdamState {
    pub m: [wgpu::Buffer; 7],
    pub v: [wgpu::Buffer; 7],
    pub step: u32,
}

pub struct Adam {
    ctx: GpuContext,
    kernel: Arc<Kernel>,
    params: Vec<wgpu::Buffer>,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Adam {
    pub fn new(ctx: &GpuContext, beta1: f32, beta2: f32, eps: f32) -> Adam {
        use Binding::{Read as R, ReadWrite as W, Uniform as U};
        let kernel = Kernel::get(ctx, "adam", include_str!("../../shaders/adam.wgsl"), "adam_step", &[U, R, W, W, W]);
        let params = (0..ParamGroup::ALL.len()).map(|_| uniform_from(ctx, "adam params", &AdamParams::default())).collect();
        Adam { ctx: ctx.clone(), kernel, params, beta1, beta2, eps }
    }

    pub fn new_state(&self, count: usize, extra_channels: usize) -> AdamState {
        AdamState {
            m: GpuGaussians::zeros_like(&self.ctx, count, extra_channels, "adam m"),
            v: GpuGaussians::zeros_like(&self.ctx, count, extra_channels, "adam v"),
            step: 0,
        }
    }

    /// Kernel parameters for step `step` (1-based; bias corrections 1 − β^t).
    fn params_for(&self, lr: f32, step: u32, count: u32) -> AdamParams {
        let t = step.max(1) as i32;
        AdamParams {
            lr,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            bias1: 1.0 - self.beta1.powi(t),
            bias2: 1.0 - self.beta2.powi(t),
            count,
            _pad: 0,
        }
    }

    /// Records one Adam step of a single buffer (e.g. a codebook) at its own step count.
    #[allow(clippy::too_many_arguments)]
    pub fn record_buffer(&self, encoder: &mut wgpu::CommandEncoder, values: &wgpu::Buffer, grads: &wgpu::Buffer, m: &wgpu::Buffer, v: &wgpu::Buffer, count: u32, lr: f32, step: u32) {
        let params = uniform_from(&self.ctx, "adam params", &self.params_for(lr, step, count));
        self.kernel.dispatch_1d(&self.ctx, encoder, &[&params, grads, values, m, v], count);
    }

    /// Records one step of every group whose learning rate is positive.
    pub fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        model: &GpuGaussians,
        grads: &[wgpu::Buffer; 7],
        state: &mut AdamState,
        lrs: &[f32; 7],
    ) {
        state.step += 1;
        for (i, group) in ParamGroup::ALL.iter().enumerate() {
            let count = (model.count * group.width(model.extra_channels)) as u32;
            if count == 0 || lrs[i] <= 0.0 {
                continue;
            }
            let p = self.params_for(lrs[i], state.step, count);
            self.ctx.queue.write_buffer(&self.params[i], 0, bytemuck::bytes_of(&p));
            self.kernel.dispatch_1d(&self.ctx, encoder, &[&self.params[i], &grads[i], model.buffer(*group), &state.m[i], &state.v[i]], count);
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn adam_params_size() {
        assert_eq!(std::mem::size_of::<super::AdamParams>(), 32);
    }
}
