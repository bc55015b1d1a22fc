//! Adam on the GPU, one dispatch per parameter group (shaders/adam.wgsl).

use std::sync::{Arc, Mutex};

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
    check: Arc<Kernel>,
    guard: wgpu::Buffer,
    /// One parameter uniform per job of a step, reused from step to step.
    uniforms: Mutex<Vec<wgpu::Buffer>>,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Adam {
    pub fn new(ctx: &GpuContext, beta1: f32, beta2: f32, eps: f32) -> Adam {
        use Binding::{Read as R, ReadWrite as W, Uniform as U};
        let src = include_str!("../../shaders/adam.wgsl");
        let layout = [U, R, W, W, W, W];
        let kernel = Kernel::get(ctx, "adam", src, "adam_step", &layout);
        let check = Kernel::get(ctx, "adam", src, "check_finite", &layout);
        let guard = crate::gpu::kernel::storage_buffer(ctx, "adam guard", 16);
        Adam { ctx: ctx.clone(), kernel, check, guard, uniforms: Mutex::new(Vec::new()), beta1, beta2, eps }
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

    /// The guard word: non-zero after a step whose gradients held a NaN or an infinity (that
    /// step changed nothing). Read it back with the step's loss.
    pub fn guard(&self) -> &wgpu::Buffer {
        &self.guard
    }

    /// Records one guarded step of every job: the guard is cleared, every gradient checked, and
    /// only then any parameter touched (all of them or none).
    /// The parameter uniforms are rewritten on the queue, so submit the encoder before the next
    /// call.
    pub fn record_guarded(&self, encoder: &mut wgpu::CommandEncoder, jobs: &[AdamJob<'_>]) {
        encoder.clear_buffer(&self.guard, 0, None);
        let mut params = self.uniforms.lock().unwrap_or_else(|e| e.into_inner());
        while params.len() < jobs.len() {
            params.push(uniform_from(&self.ctx, "adam params", &AdamParams::default()));
        }
        for (job, p) in jobs.iter().zip(params.iter()) {
            self.ctx.queue.write_buffer(p, 0, bytemuck::bytes_of(&self.params_for(job.lr, job.step, job.count)));
        }
        for kernel in [&self.check, &self.kernel] {
            for (job, p) in jobs.iter().zip(params.iter()) {
                if job.count > 0 {
                    kernel.dispatch_1d(&self.ctx, encoder, &[p, job.grads, job.values, job.m, job.v, &self.guard], job.count);
                }
            }
        }
    }

    /// The jobs of every Gaussian parameter group whose learning rate is positive (advances the
    /// state's step).
    pub fn model_jobs<'a>(&self, model: &'a GpuGaussians, grads: &'a [wgpu::Buffer; 7], state: &'a mut AdamState, lrs: &[f32; 7]) -> Vec<AdamJob<'a>> {
        state.step += 1;
        let step = state.step;
        let state: &'a AdamState = state;
        ParamGroup::ALL
            .iter()
            .enumerate()
            .filter(|&(i, _)| lrs[i] > 0.0)
            .map(|(i, group)| AdamJob {
                values: model.buffer(*group),
                grads: &grads[i],
                m: &state.m[i],
                v: &state.v[i],
                count: (model.count * group.width(model.extra_channels)) as u32,
                lr: lrs[i],
                step,
            })
            .collect()
    }
}

/// One buffer's Adam step.
pub struct AdamJob<'a> {
    pub values: &'a wgpu::Buffer,
    pub grads: &'a wgpu::Buffer,
    pub m: &'a wgpu::Buffer,
    pub v: &'a wgpu::Buffer,
    pub count: u32,
    pub lr: f32,
    /// 1-based step of this buffer's optimiser (bias correction).
    pub step: u32,
}

#[cfg(test)]
mod tests {
    #[test]
    fn adam_params_size() {
        assert_eq!(std::mem::size_of::<super::AdamParams>(), 32);
    }
}
