//! Adam on the GPU, one dispatch per parameter group (shaders/adam.wgsl).

use std::sync::{Arc, Mutex};

use crate::gpu::kernel::{groups_1d, prefix_binding, preprocess, uniform_from, Binding, Kernel};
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
    /// Elements `first..count` of the bindings are updated.
    pub count: u32,
    pub first: u32,
    /// Row-prefix jobs ([`RowPrefix`]): floats per row and vec4s per row (0: contiguous).
    pub row_floats: u32,
    pub row_vec4s: u32,
    pub _pad: [u32; 2],
}

/// Only the first `active` floats of each `row_floats`-float row take part in a job: the SH
/// bands of the active degree among a Gaussian's 45 coefficients. The rest of each row must have
/// zero gradients and moments, which Adam leaves exactly as they are, so the row's vec4s around
/// the prefix may be stepped too. Bands above the active degree have zero gradients, and zero
/// moments as long as the degree never went down (a run resumed with a slower degree schedule
/// keeps the moments of bands it no longer renders: those bands then stay put instead of
/// drifting on their old momentum).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RowPrefix {
    pub row_floats: u32,
    pub active: u32,
}

impl RowPrefix {
    /// The vec4s a prefix touches, whatever lane of a vec4 its row starts at.
    pub fn vec4s_per_row(self) -> u32 {
        (self.active + 3).div_ceil(4)
    }

    /// The prefix of `active` floats, when stepping it is cheaper than the whole row and rows
    /// cannot share a vec4 (`None`: step the whole buffer).
    pub fn of(row_floats: u32, active: u32) -> Option<RowPrefix> {
        let prefix = RowPrefix { row_floats, active };
        (active < row_floats && prefix.vec4s_per_row() < row_floats / 4).then_some(prefix)
    }
}

/// First and second moments for every parameter group, and the step counter.
pub struct AdamState {
    pub m: [wgpu::Buffer; 7],
    pub v: [wgpu::Buffer; 7],
    pub step: u32,
}

pub struct Adam {
    ctx: GpuContext,
    /// (check_finite, adam_step) over whole vec4s, then over the last `count % 4` scalars.
    vec4: [Arc<Kernel>; 2],
    tail: [Arc<Kernel>; 2],
    guard: wgpu::Buffer,
    /// Two parameter uniforms per job of a step (its vec4s, its tail), reused from step to step.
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
        let build = |name: &str, flags: &[&str]| {
            let source = preprocess(src, flags, &[]);
            ["check_finite", "adam_step"].map(|entry| Kernel::get(ctx, name, &source, entry, &layout))
        };
        let guard = crate::gpu::kernel::storage_buffer(ctx, "adam guard", 16);
        Adam { ctx: ctx.clone(), vec4: build("adam_vec4", &["VEC4"]), tail: build("adam_tail", &[]), guard, uniforms: Mutex::new(Vec::new()), beta1, beta2, eps }
    }

    pub fn new_state(&self, count: usize, extra_channels: usize) -> AdamState {
        AdamState {
            m: GpuGaussians::zeros_like(&self.ctx, count, extra_channels, "adam m"),
            v: GpuGaussians::zeros_like(&self.ctx, count, extra_channels, "adam v"),
            step: 0,
        }
    }

    /// Kernel parameters for step `step` (1-based; bias corrections 1 − β^t).
    fn params_for(&self, lr: f32, step: u32, first: u32, count: u32) -> AdamParams {
        let t = step.max(1) as i32;
        AdamParams {
            lr,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            bias1: 1.0 - self.beta1.powi(t),
            bias2: 1.0 - self.beta2.powi(t),
            count,
            first,
            ..AdamParams::default()
        }
    }

    /// The uniforms of a job (its vec4s, its scalar tail) and the vec4 elements of its dispatch.
    fn job_params(&self, job: &AdamJob<'_>) -> ([AdamParams; 2], u32) {
        let whole = job.count / 4;
        match job.rows {
            Some(rows) => {
                let elements = job.count / rows.row_floats * rows.vec4s_per_row();
                let params = AdamParams { row_floats: rows.row_floats, row_vec4s: rows.vec4s_per_row(), ..self.params_for(job.lr, job.step, 0, elements) };
                // The prefix vec4s cover every active float: no tail.
                ([params, self.params_for(job.lr, job.step, job.count, job.count)], elements)
            }
            None => ([self.params_for(job.lr, job.step, 0, whole), self.params_for(job.lr, job.step, 4 * whole, job.count)], whole),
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
        while params.len() < 2 * jobs.len() {
            params.push(uniform_from(&self.ctx, "adam params", &AdamParams::default()));
        }
        let prepared: Vec<([AdamParams; 2], u32)> = jobs.iter().map(|job| self.job_params(job)).collect();
        for ((job_params, _), p) in prepared.iter().zip(params.chunks_exact(2)) {
            self.ctx.queue.write_buffer(&p[0], 0, bytemuck::bytes_of(&job_params[0]));
            self.ctx.queue.write_buffer(&p[1], 0, bytemuck::bytes_of(&job_params[1]));
        }
        for stage in 0..2 {
            for ((job, (job_params, elements)), p) in jobs.iter().zip(&prepared).zip(params.chunks_exact(2)) {
                let elements = *elements;
                if elements > 0 {
                    // The vec4 view ends at the last whole vec4 (the buffer may end mid-vec4).
                    let bytes = (job.count / 4) as u64 * 16;
                    let bindings = [
                        p[0].as_entire_buffer_binding(),
                        prefix_binding(job.grads, bytes),
                        prefix_binding(job.values, bytes),
                        prefix_binding(job.m, bytes),
                        prefix_binding(job.v, bytes),
                        self.guard.as_entire_buffer_binding(),
                    ];
                    self.vec4[stage].dispatch_bindings(&self.ctx, encoder, &bindings, groups_1d(elements));
                }
                // The scalar tail, where the job has one (row-prefix jobs have none).
                if job_params[1].first < job_params[1].count {
                    self.tail[stage].dispatch(&self.ctx, encoder, &[&p[1], job.grads, job.values, job.m, job.v, &self.guard], [1, 1, 1]);
                }
            }
        }
    }

    /// The jobs of every Gaussian parameter group whose learning rate is positive (advances the
    /// state's step). Of the SH coefficients only the bands up to `active_sh_degree` (the degree
    /// the gradients were rendered with) are stepped: the others have had no gradient yet.
    pub fn model_jobs<'a>(&self, model: &'a GpuGaussians, grads: &'a [wgpu::Buffer; 7], state: &'a mut AdamState, lrs: &[f32; 7], active_sh_degree: u32) -> Vec<AdamJob<'a>> {
        state.step += 1;
        let step = state.step;
        let state: &'a AdamState = state;
        let sh_rest_floats = (crate::model::gaussians::sh_coeffs(active_sh_degree.min(3)) - 1) as u32 * 3;
        ParamGroup::ALL
            .iter()
            .enumerate()
            .filter(|&(i, group)| lrs[i] > 0.0 && !(*group == ParamGroup::ShRest && sh_rest_floats == 0))
            .map(|(i, group)| {
                let width = group.width(model.extra_channels) as u32;
                AdamJob {
                    values: model.buffer(*group),
                    grads: &grads[i],
                    m: &state.m[i],
                    v: &state.v[i],
                    count: model.count as u32 * width,
                    lr: lrs[i],
                    step,
                    rows: if *group == ParamGroup::ShRest { RowPrefix::of(width, sh_rest_floats) } else { None },
                }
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
    /// Step only a prefix of each row (`count` is then a whole number of rows).
    pub rows: Option<RowPrefix>,
}

/// Median wall time (ms, of 5 after a warm-up) of one guarded Adam step over `scalars` values in
/// groups shaped like a model's (`bench`).
pub fn bench_adam(ctx: &GpuContext, scalars: usize) -> f64 {
    let adam = Adam::new(ctx, 0.9, 0.999, 1e-15);
    let buffers: Vec<(u32, [wgpu::Buffer; 4])> = [0.05f64, 0.05, 0.07, 0.02, 0.05, 0.76]
        .iter()
        .map(|share| {
            let n = ((scalars as f64 * share) as usize).max(1);
            let grad: Vec<f32> = (0..n).map(|i| ((i % 97) as f32 - 48.0) * 1e-4).collect();
            let zeros = || crate::gpu::kernel::storage_buffer(ctx, "bench adam state", n as u64 * 4);
            (n as u32, [crate::gpu::kernel::storage_from(ctx, "bench adam grads", &grad), zeros(), zeros(), zeros()])
        })
        .collect();
    crate::gpu::kernel::median_submit_ms(ctx, 6, |run| {
        let jobs: Vec<AdamJob<'_>> = buffers
            .iter()
            .map(|(n, [g, p, m, v])| AdamJob { values: p, grads: g, m, v, count: *n, lr: 1e-3, step: run + 1, rows: None })
            .collect();
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        adam.record_guarded(&mut encoder, &jobs);
        encoder
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn adam_params_size() {
        assert_eq!(std::mem::size_of::<super::AdamParams>(), 48);
    }
}
