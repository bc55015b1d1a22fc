//! Compute kernels: WGSL preprocessing, pipelines with explicit layouts, buffers and dispatch.

use std::sync::Arc;

use wgpu::util::DeviceExt;

use super::context::GpuContext;

/// Threads per workgroup of every 1-D kernel.
pub const WG: u32 = 256;
/// Largest workgroup count per dispatch dimension (WebGPU's minimum limit).
const MAX_GROUPS_PER_DIM: u32 = 65_535;

/// How a kernel sees one binding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Binding {
    Uniform,
    Read,
    ReadWrite,
}

/// Expands `//#if NAME` (or `//#if !NAME`) / `//#else` / `//#endif` blocks (flags) and `{{KEY}}`
/// substitutions (outside comment lines).
pub fn preprocess(source: &str, flags: &[&str], values: &[(&str, String)]) -> String {
    let mut out = String::with_capacity(source.len());
    // Each entry: (this block is active, some enclosing block is inactive).
    let mut stack: Vec<(bool, bool)> = Vec::new();
    let active = |stack: &Vec<(bool, bool)>| stack.iter().all(|&(on, _)| on);
    for line in source.lines() {
        let t = line.trim();
        if let Some(name) = t.strip_prefix("//#if ") {
            let parent_off = !active(&stack);
            let name = name.trim();
            let on = match name.strip_prefix('!') {
                Some(negated) => !flags.contains(&negated),
                None => flags.contains(&name),
            };
            stack.push((on, parent_off));
            continue;
        }
        if t == "//#else" {
            if let Some(top) = stack.last_mut() {
                top.0 = !top.0;
            }
            continue;
        }
        if t == "//#endif" {
            stack.pop();
            continue;
        }
        if !active(&stack) {
            continue;
        }
        // Comment lines keep their text: a comment that names a `{{KEY}}` must not turn into
        // the (often multi-line) code behind it.
        let mut line = line.to_string();
        if !t.starts_with("//") {
            for (key, value) in values {
                line = line.replace(&format!("{{{{{key}}}}}"), value);
            }
        }
        out.push_str(&line);
        out.push('\n');
    }
    out
}

/// The 16-d vector type `V16` and its operations (shaders/vec16.wgsl), which
/// `uniform_loop_wgsl` broadcasts field by field.
pub const VEC16_WGSL: &str = include_str!("../../shaders/vec16.wgsl");

/// Preprocessor flags of kernels with `uniform_loop_wgsl` loops: `SUBGROUPS` gives their entry
/// points the lane index that the broadcasting loops read.
pub fn uniform_loop_flags(caps: &super::GpuCaps) -> Vec<&'static str> {
    if caps.subgroups { vec!["SUBGROUPS"] } else { Vec::new() }
}

/// The subgroup size that generated WGSL may broadcast across by constant lane indices: the
/// device's one subgroup size, when it has subgroups and only one size (of at least 2 lanes).
/// `None`: generate plain per-lane code.
pub fn broadcast_lanes(caps: &super::GpuCaps) -> Option<usize> {
    let sg = caps.fixed_subgroup_size as usize;
    (caps.subgroups && sg >= 2).then_some(sg)
}

/// A value that `uniform_loop_wgsl`'s body reads per item: its name in the body, its WGSL type
/// (`V16`, `bool` or one that `subgroupBroadcast` takes) and its load, with `{i}` for the item.
pub struct LoopValue<'a> {
    pub name: &'a str,
    pub ty: &'a str,
    pub load: &'a str,
}

/// WGSL for a loop over items `0 .. count` that every lane of a subgroup walks together (a
/// subgroup-uniform loop: no lane may have left it). The body sees the item as `index`, `valid`
/// (false for the padding items of the last run, which must add nothing) and `values`.
///
/// Why: CPU drivers load a value at a lane-uniform address once per lane (a gather). With
/// subgroups of one known size the lanes load a run of items side by side instead, one item
/// each, and the body runs once per item of the run on values broadcast from its lane (by
/// constant lanes, which CPU drivers compile to one extract). Without, a plain loop.
pub fn uniform_loop_wgsl(caps: &super::GpuCaps, count: &str, index: &str, values: &[LoopValue], body: &str) -> String {
    let mut out = String::new();
    let Some(sg) = broadcast_lanes(caps) else {
        out += &format!("for (var {index} = 0u; {index} < {count}; {index}++) {{\n    let valid = true;\n");
        for v in values {
            out += &format!("    let {} = {};\n", v.name, v.load.replace("{i}", index));
        }
        return out + &format!("    {body}\n}}\n");
    };
    out += &format!("for (var run_start = 0u; run_start < {count}; run_start += {sg}u) {{\n    let mine = min(run_start + lane, {count} - 1u);\n");
    for v in values {
        let load = v.load.replace("{i}", "mine");
        let load = if v.ty == "bool" { format!("u32({load})") } else { load };
        out += &format!("    let {}_of_lane = {load};\n", v.name);
    }
    for t in 0..sg {
        out += &format!("    {{\n        let {index} = run_start + {t}u;\n        let valid = {index} < {count};\n");
        for v in values {
            let n = format!("{}_of_lane", v.name);
            let value = match v.ty {
                "V16" => format!("V16(subgroupBroadcast({n}.a, {t}u), subgroupBroadcast({n}.b, {t}u), subgroupBroadcast({n}.c, {t}u), subgroupBroadcast({n}.d, {t}u))"),
                "bool" => format!("subgroupBroadcast({n}, {t}u) != 0u"),
                _ => format!("subgroupBroadcast({n}, {t}u)"),
            };
            out += &format!("        let {} = {value};\n", v.name);
        }
        out += &format!("        {body}\n    }}\n");
    }
    out + "}\n"
}

pub struct Kernel {
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    pub bindings: Vec<Binding>,
    pub name: String,
}

impl Kernel {
    /// Compiles `entry` of an already preprocessed WGSL source, cached on the context by
    /// `cache_key` so that tests and the app share pipelines (first dispatch compiles lazily).
    pub fn get(ctx: &GpuContext, cache_key: &str, source: &str, entry: &str, bindings: &[Binding]) -> Arc<Kernel> {
        let key = format!("{cache_key}::{entry}");
        if let Some(k) = ctx.kernel_cache.lock().expect("kernel cache poisoned").get(&key) {
            return k.clone();
        }
        let module = ctx.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(cache_key),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let entries: Vec<wgpu::BindGroupLayoutEntry> = bindings
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match b {
                        Binding::Uniform => wgpu::BufferBindingType::Uniform,
                        Binding::Read => wgpu::BufferBindingType::Storage { read_only: true },
                        Binding::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let layout = ctx.device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(&key), entries: &entries });
        let pipeline_layout = ctx.device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(&key),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(&key),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        let kernel = Arc::new(Kernel { pipeline, layout, bindings: bindings.to_vec(), name: key.clone() });
        ctx.kernel_cache.lock().expect("kernel cache poisoned").insert(key, kernel.clone());
        kernel
    }

    pub fn bind(&self, ctx: &GpuContext, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        assert_eq!(buffers.len(), self.bindings.len(), "{}: wrong number of bindings", self.name);
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        ctx.device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(&self.name), layout: &self.layout, entries: &entries })
    }

    /// Records one dispatch of `groups` workgroups (x, y, z as given).
    pub fn dispatch(&self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, buffers: &[&wgpu::Buffer], groups: [u32; 3]) {
        if groups.contains(&0) {
            return;
        }
        let bind_group = self.bind(ctx, buffers);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(&self.name), timestamp_writes: None });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
    }

    /// Like [`Kernel::dispatch`], but each binding may be a range of its buffer (for buffers larger
    /// than the data or than the binding limit); see [`prefix_binding`].
    pub fn dispatch_bindings(&self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, buffers: &[wgpu::BufferBinding<'_>], groups: [u32; 3]) {
        if groups.contains(&0) {
            return;
        }
        assert_eq!(buffers.len(), self.bindings.len(), "{}: wrong number of bindings", self.name);
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: wgpu::BindingResource::Buffer(b.clone()) })
            .collect();
        let bind_group =
            ctx.device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(&self.name), layout: &self.layout, entries: &entries });
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(&self.name), timestamp_writes: None });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
    }

    /// Dispatches enough `WG`-wide workgroups for `threads` threads, folded into 2-D when needed;
    /// kernels recover the linear index with `linear_id(gid, nwg)`.
    pub fn dispatch_1d(&self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, buffers: &[&wgpu::Buffer], threads: u32) {
        self.dispatch(ctx, encoder, buffers, groups_1d(threads));
    }
}

pub fn groups_1d(threads: u32) -> [u32; 3] {
    let groups = threads.div_ceil(WG);
    if groups <= MAX_GROUPS_PER_DIM {
        [groups, 1, 1]
    } else {
        [MAX_GROUPS_PER_DIM, groups.div_ceil(MAX_GROUPS_PER_DIM), 1]
    }
}

/// The first `bytes` bytes of `buffer` (at least 4, rounded up to 4, at most the whole buffer)
/// as a binding.
pub fn prefix_binding(buffer: &wgpu::Buffer, bytes: u64) -> wgpu::BufferBinding<'_> {
    let size = bytes.max(4).next_multiple_of(4).min(buffer.size());
    wgpu::BufferBinding { buffer, offset: 0, size: wgpu::BufferSize::new(size) }
}

pub const STORAGE: wgpu::BufferUsages =
    wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_SRC).union(wgpu::BufferUsages::COPY_DST);

/// The size of a storage buffer holding `bytes` bytes: whole vec4s, plus one. Kernels may then
/// read any data as an array of vec4 (one load instead of four per lane on CPU drivers, see
/// shaders/gaussian_params.wgsl), including the vec4 after the one holding the last float.
pub fn storage_size(bytes: u64) -> u64 {
    bytes.next_multiple_of(16) + 16
}

/// A zeroed storage buffer for `bytes` bytes (sized by `storage_size`, so never empty).
pub fn storage_buffer(ctx: &GpuContext, label: &str, bytes: u64) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size: storage_size(bytes), usage: STORAGE, mapped_at_creation: false })
}

/// A storage buffer holding `data`, zero-padded to `storage_size`.
pub fn storage_from<T: bytemuck::Pod>(ctx: &GpuContext, label: &str, data: &[T]) -> wgpu::Buffer {
    let bytes: &[u8] = bytemuck::cast_slice(data);
    let mut contents = Vec::with_capacity(storage_size(bytes.len() as u64) as usize);
    contents.extend_from_slice(bytes);
    contents.resize(storage_size(bytes.len() as u64) as usize, 0);
    ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents: &contents, usage: STORAGE })
}

pub fn uniform_from<T: bytemuck::Pod>(ctx: &GpuContext, label: &str, value: &T) -> wgpu::Buffer {
    ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytemuck::bytes_of(value),
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
    })
}

/// Copies `bytes` bytes from the start of each buffer to the CPU in one submission.
pub fn read_buffers(ctx: &GpuContext, encoder: wgpu::CommandEncoder, sources: &[(&wgpu::Buffer, u64)]) -> Result<Vec<Vec<u8>>, super::GpuError> {
    submit_readback(ctx, encoder, sources).wait(ctx)
}

/// Submits `encoder` with copies of the first `bytes` of each source into mappable buffers, and
/// returns without waiting: the caller can queue more work behind it, then `wait` for this
/// submission alone.
pub fn submit_readback(ctx: &GpuContext, encoder: wgpu::CommandEncoder, sources: &[(&wgpu::Buffer, u64)]) -> PendingReadback {
    let mut encoder = encoder;
    let staging: Vec<(wgpu::Buffer, u64)> = sources
        .iter()
        .map(|&(src, bytes)| {
            let size = bytes.max(4).next_multiple_of(4);
            let dst = ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            if bytes > 0 {
                encoder.copy_buffer_to_buffer(src, 0, &dst, 0, size.min(src.size()));
            }
            (dst, bytes)
        })
        .collect();
    submit_mapped(ctx, encoder, staging)
}

/// Submits `encoder` and reads back the first `bytes` of each `MAP_READ` buffer it fills.
pub fn read_mapped(ctx: &GpuContext, encoder: wgpu::CommandEncoder, staging: &[(wgpu::Buffer, u64)]) -> Result<Vec<Vec<u8>>, super::GpuError> {
    submit_mapped(ctx, encoder, staging.to_vec()).wait(ctx)
}

fn submit_mapped(ctx: &GpuContext, encoder: wgpu::CommandEncoder, staging: Vec<(wgpu::Buffer, u64)>) -> PendingReadback {
    let submission = ctx.queue.submit([encoder.finish()]);
    let (tx, results) = std::sync::mpsc::channel();
    for (dst, _) in &staging {
        let tx = tx.clone();
        dst.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
    }
    PendingReadback { staging, submission, results }
}

/// Buffers on their way back from a submission (`submit_readback`).
pub struct PendingReadback {
    staging: Vec<(wgpu::Buffer, u64)>,
    submission: wgpu::SubmissionIndex,
    results: std::sync::mpsc::Receiver<Result<(), wgpu::BufferAsyncError>>,
}

impl PendingReadback {
    /// Waits for the submission that filled the buffers (not for work queued after it) and
    /// returns their bytes.
    pub fn wait(self, ctx: &GpuContext) -> Result<Vec<Vec<u8>>, super::GpuError> {
        let polled = ctx.device.poll(wgpu::PollType::Wait { submission_index: Some(self.submission), timeout: None });
        // The device's own message first: it names what failed (a later map error would not).
        ctx.take_uncaptured_error()?;
        polled.map_err(|e| super::GpuError::Readback(e.to_string()))?;
        for _ in &self.staging {
            self.results
                .recv()
                .map_err(|_| super::GpuError::Readback("a buffer was never mapped".into()))?
                .map_err(|e| super::GpuError::Readback(e.to_string()))?;
        }
        let mut out = Vec::with_capacity(self.staging.len());
        for (dst, bytes) in &self.staging {
            let view = dst.slice(..).get_mapped_range().map_err(|e| super::GpuError::Readback(e.to_string()))?;
            out.push(view[..*bytes as usize].to_vec());
            drop(view);
            dst.unmap();
        }
        Ok(out)
    }
}

pub fn read_f32(ctx: &GpuContext, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<f32>, super::GpuError> {
    let encoder = ctx.device.create_command_encoder(&Default::default());
    let bytes = read_buffers(ctx, encoder, &[(buffer, (count * 4) as u64)])?;
    Ok(bytemuck::pod_collect_to_vec(&bytes[0]))
}

pub fn read_u32(ctx: &GpuContext, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<u32>, super::GpuError> {
    let encoder = ctx.device.create_command_encoder(&Default::default());
    let bytes = read_buffers(ctx, encoder, &[(buffer, (count * 4) as u64)])?;
    Ok(bytemuck::pod_collect_to_vec(&bytes[0]))
}

/// Per-stage wall-clock timing for development (`UNILIFT_PROFILE=1`): each mark submits the
/// encoder so far, waits for the GPU and records the time since the previous mark. Disabled, it
/// costs nothing and changes nothing.
pub struct StageTimer {
    enabled: bool,
    last: std::time::Instant,
    pub stages: Vec<(&'static str, f64)>,
}

/// Median wall time (ms) of `runs - 1` submissions, each waited for, after one warm-up run
/// (pipelines compile lazily). `record(run)` returns the encoder to time; untimed set-up it
/// submits itself is not counted.
pub fn median_submit_ms(ctx: &GpuContext, runs: u32, mut record: impl FnMut(u32) -> wgpu::CommandEncoder) -> f64 {
    let mut times = Vec::new();
    for run in 0..runs.max(2) {
        let encoder = record(run);
        let t = std::time::Instant::now();
        ctx.queue.submit([encoder.finish()]);
        let _ = ctx.device.poll(wgpu::PollType::wait_indefinitely());
        if run > 0 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

impl StageTimer {
    pub fn from_env() -> StageTimer {
        StageTimer { enabled: std::env::var_os("UNILIFT_PROFILE").is_some(), last: std::time::Instant::now(), stages: Vec::new() }
    }

    /// Whether stages are timed (`UNILIFT_PROFILE` is set).
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    pub fn mark(&mut self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, label: &'static str) {
        if !self.enabled {
            return;
        }
        let done = std::mem::replace(encoder, ctx.device.create_command_encoder(&Default::default()));
        ctx.queue.submit([done.finish()]);
        let _ = ctx.device.poll(wgpu::PollType::wait_indefinitely());
        let now = std::time::Instant::now();
        self.stages.push((label, (now - self.last).as_secs_f64() * 1e3));
        self.last = now;
    }

    pub fn report(&self) {
        if self.enabled {
            let parts: Vec<String> = self.stages.iter().map(|(l, ms)| format!("{l} {ms:.1}")).collect();
            eprintln!("profile ms: {}", parts.join(", "));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preprocess_flags_and_values() {
        let src = "a\n//#if X\nb {{N}}\n//#else\nc\n//#endif\n//#if Y\nd\n//#endif\n";
        assert_eq!(preprocess(src, &["X"], &[("N", "3".into())]), "a\nb 3\n");
        assert_eq!(preprocess(src, &["Y"], &[]), "a\nc\nd\n");
        // A comment that names a key keeps it.
        assert_eq!(preprocess("// see {{N}}\nx {{N}}\n", &[], &[("N", "a\nb".into())]), "// see {{N}}\nx a\nb\n");
        let negated = "//#if !X\nn\n//#endif\n";
        assert_eq!(preprocess(negated, &[], &[]), "n\n");
        assert_eq!(preprocess(negated, &["X"], &[]), "");
    }

    #[test]
    fn groups_fold_into_2d() {
        assert_eq!(groups_1d(1), [1, 1, 1]);
        assert_eq!(groups_1d(256 * 65_535), [65_535, 1, 1]);
        assert_eq!(groups_1d(256 * 65_536), [65_535, 2, 1]);
    }
}
