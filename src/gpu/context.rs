//! Adapter choice and device creation. One `GpuContext` owns the device; everything on the GPU
//! (kernels, buffers) is created from it.

use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no usable GPU adapter: {0}")]
    NoAdapter(String),
    #[error("could not create the GPU device on {adapter}: {message}")]
    Device { adapter: String, message: String },
    #[error("GPU readback failed: {0}")]
    Readback(String),
    #[error("{0}")]
    Limit(String),
    /// An error wgpu reported outside any error scope (out of memory, a failed validation),
    /// surfaced at the next readback instead of wgpu's default panic.
    #[error("GPU error: {0}")]
    Uncaptured(String),
}

/// Optional capabilities the kernels use when present.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GpuCaps {
    /// Native `atomic<f32>` add in storage memory (else a compare-exchange loop).
    pub float_atomics: bool,
    /// Subgroup reductions in the backward rasterizer (else per-thread atomics).
    pub subgroups: bool,
    pub timestamps: bool,
    /// The subgroup size when the device has only one (a power of two), else 0. Kernels take it
    /// as a constant: CPU drivers run subgroup reductions and scans as loops over the lanes, but
    /// compile shuffles by constant offsets to fixed permutations.
    pub fixed_subgroup_size: u32,
}

impl GpuCaps {
    /// What the kernels may use on a device created with `features` on adapter `info`.
    /// `UNILIFT_NO_FLOAT_ATOMICS` and `UNILIFT_NO_SUBGROUPS` hide those features (to test the
    /// portable variants).
    pub fn new(features: wgpu::Features, info: &wgpu::AdapterInfo) -> GpuCaps {
        let unset = |name: &str| std::env::var_os(name).is_none();
        let subgroups = features.contains(wgpu::Features::SUBGROUP) && unset("UNILIFT_NO_SUBGROUPS");
        let (lo, hi) = (info.subgroup_min_size, info.subgroup_max_size);
        GpuCaps {
            float_atomics: features.contains(wgpu::Features::SHADER_FLOAT32_ATOMIC) && unset("UNILIFT_NO_FLOAT_ATOMICS"),
            subgroups,
            timestamps: features.contains(wgpu::Features::TIMESTAMP_QUERY),
            fixed_subgroup_size: if subgroups && lo == hi && lo.is_power_of_two() { lo } else { 0 },
        }
    }
}

#[derive(Clone)]
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub caps: GpuCaps,
    pub limits: wgpu::Limits,
    /// Pipelines compiled so far, shared by everyone holding this context.
    pub(crate) kernel_cache: Arc<std::sync::Mutex<std::collections::HashMap<String, Arc<super::kernel::Kernel>>>>,
    /// The first uncaptured device error since the last readback (`take_uncaptured_error`).
    uncaptured: Arc<std::sync::Mutex<Option<String>>>,
}

/// Keeps the device's uncaptured errors (the first of them, until taken) instead of letting wgpu
/// panic, so that a failed allocation or a bad dispatch ends the command or training with an
/// error message.
fn catch_uncaptured_errors(device: &wgpu::Device) -> Arc<std::sync::Mutex<Option<String>>> {
    let slot: Arc<std::sync::Mutex<Option<String>>> = Default::default();
    let keep = slot.clone();
    device.on_uncaptured_error(Arc::new(move |error: wgpu::Error| {
        let mut first = keep.lock().unwrap_or_else(|e| e.into_inner());
        if first.is_none() {
            *first = Some(error.to_string());
        }
    }));
    slot
}

fn type_rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

/// "412 MiB", "1.3 GiB".
pub fn format_memory(bytes: u64) -> String {
    let mib = bytes as f64 / (1024.0 * 1024.0);
    if mib >= 1024.0 {
        format!("{:.1} GiB", mib / 1024.0)
    } else {
        format!("{mib:.0} MiB")
    }
}

pub fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?}, driver {} {})", info.name, info.device_type, info.backend, info.driver, info.driver_info)
}

impl GpuContext {
    /// Picks an adapter (discrete > integrated > virtual > CPU) or the one whose name contains
    /// `wanted` (case-insensitive), or the one with that index in `list_adapters()`.
    pub fn new(wanted: Option<&str>) -> Result<GpuContext, GpuError> {
        pollster::block_on(Self::new_async(wanted))
    }

    /// Every adapter wgpu can see, in the order `--adapter <index>` uses.
    pub fn list_adapters() -> Vec<wgpu::AdapterInfo> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
            .iter()
            .map(|a| a.get_info())
            .collect()
    }

    async fn new_async(wanted: Option<&str>) -> Result<GpuContext, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let mut adapters = instance.enumerate_adapters(wgpu::Backends::all()).await;
        if adapters.is_empty() {
            // The environment may have narrowed the search to a backend this machine lacks.
            let narrowed = std::env::var("WGPU_BACKEND").map(|b| format!(" (WGPU_BACKEND={b} limits the search to that backend; unset it or set it to vulkan)")).unwrap_or_default();
            return Err(GpuError::NoAdapter(format!(
                "wgpu found no Vulkan/Metal/DX12 adapter{narrowed}. On Debian/Ubuntu without a GPU install lavapipe: \
                 `apt-get install mesa-vulkan-drivers libvulkan1`"
            )));
        }
        let adapter = match wanted {
            Some(w) => {
                let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
                let idx = match w.parse::<usize>() {
                    Ok(i) if i < adapters.len() => Some(i),
                    _ => names.iter().position(|n| n.to_lowercase().contains(&w.to_lowercase())),
                };
                let Some(i) = idx else {
                    return Err(GpuError::NoAdapter(format!("no adapter matches `{w}`; available: {}", names.join(", "))));
                };
                adapters.swap_remove(i)
            }
            None => {
                adapters.sort_by_key(|a| type_rank(a.get_info().device_type));
                adapters.remove(0)
            }
        };
        let info = adapter.get_info();
        if info.backend == wgpu::Backend::Gl {
            return Err(GpuError::NoAdapter(format!(
                "{} runs on the OpenGL fallback, which lacks float atomics and is ~100x slower; \
                 install the Vulkan driver (`apt-get install mesa-vulkan-drivers libvulkan1`)",
                describe(&info)
            )));
        }
        let available = adapter.features();
        let wanted_features = wgpu::Features::SHADER_FLOAT32_ATOMIC
            | wgpu::Features::SUBGROUP
            | wgpu::Features::TIMESTAMP_QUERY
            | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS;
        let required_features = available & wanted_features;
        let caps = GpuCaps::new(required_features, &info);
        let limits = adapter.limits();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("unilift"),
                required_features,
                required_limits: limits.clone(),
                ..Default::default()
            })
            .await
            .map_err(|e| GpuError::Device { adapter: describe(&info), message: e.to_string() })?;
        let uncaptured = catch_uncaptured_errors(&device);
        let mut ctx = GpuContext {
            device,
            queue,
            info,
            caps,
            limits,
            kernel_cache: Default::default(),
            uncaptured,
        };
        ctx.confirm_fixed_subgroup_size();
        Ok(ctx)
    }

    /// Wraps a device someone else created (the viewer's window system), so training and display
    /// share one device. `features` are those the device was created with; the kernels use only
    /// what is in them.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo, features: wgpu::Features) -> Result<GpuContext, GpuError> {
        if info.backend == wgpu::Backend::Gl {
            return Err(GpuError::NoAdapter(format!(
                "{} runs on the OpenGL fallback, which lacks float atomics and is ~100x slower; \
                 install the Vulkan driver (`apt-get install mesa-vulkan-drivers libvulkan1`)",
                describe(&info)
            )));
        }
        let caps = GpuCaps::new(features, &info);
        let limits = device.limits();
        let uncaptured = catch_uncaptured_errors(&device);
        let mut ctx = GpuContext { device, queue, info, caps, limits, kernel_cache: Default::default(), uncaptured };
        ctx.confirm_fixed_subgroup_size();
        Ok(ctx)
    }

    /// Keeps `caps.fixed_subgroup_size` only if a compute shader really runs with that size (a
    /// kernel that takes a wrong size as a constant computes wrong sums); else 0, the run-time
    /// path. One 64-thread dispatch (shaders/probe.wgsl).
    pub fn confirm_fixed_subgroup_size(&mut self) {
        let reported = self.caps.fixed_subgroup_size;
        if reported == 0 {
            return;
        }
        let seen = self.probe_subgroup_sizes();
        if !seen.as_ref().is_ok_and(|sizes| sizes.iter().all(|&s| s == reported)) {
            eprintln!("{}: reports subgroups of {reported} but compute shaders see {seen:?}; using the run-time subgroup size", self.describe());
            self.caps.fixed_subgroup_size = 0;
        }
    }

    fn probe_subgroup_sizes(&self) -> Result<Vec<u32>, GpuError> {
        use super::kernel::{read_buffers, storage_buffer, Binding, Kernel};
        let kernel = Kernel::get(self, "subgroup_probe", include_str!("../../shaders/probe.wgsl"), "probe", &[Binding::ReadWrite]);
        let sizes = storage_buffer(self, "subgroup sizes", 64 * 4);
        let mut encoder = self.device.create_command_encoder(&Default::default());
        kernel.dispatch(self, &mut encoder, &[&sizes], [1, 1, 1]);
        let bytes = read_buffers(self, encoder, &[(&sizes, 64 * 4)])?;
        Ok(bytemuck::pod_collect_to_vec(&bytes[0]))
    }

    pub fn describe(&self) -> String {
        describe(&self.info)
    }

    /// The device error nothing captured since the last call, as an error (readbacks check it:
    /// results computed after such an error cannot be trusted).
    pub fn take_uncaptured_error(&self) -> Result<(), GpuError> {
        match self.uncaptured.lock().unwrap_or_else(|e| e.into_inner()).take() {
            Some(message) => Err(GpuError::Uncaptured(message)),
            None => Ok(()),
        }
    }

    /// Device memory held by this device's buffers and textures right now, in bytes (wgpu's
    /// allocation counters: what was allocated for them, not what the driver reserves besides).
    pub fn memory_in_use(&self) -> u64 {
        let hal = self.device.get_internal_counters().hal;
        (hal.buffer_memory.read() + hal.texture_memory.read()).max(0) as u64
    }

    /// Largest storage binding the kernels may use; bindings beyond it silently read garbage on
    /// some drivers, so buffer growth checks against it.
    pub fn max_binding_bytes(&self) -> u64 {
        self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::kernel::{read_u32, storage_from};

    #[test]
    fn an_uncaptured_device_error_is_an_error_at_the_next_readback() {
        if crate::gpu::test_context().is_none() {
            return;
        }
        // A device of its own, so that the error reaches none of the other tests' readbacks.
        let ctx = GpuContext::new(None).unwrap();
        let small = storage_from(&ctx, "small", &[7u32; 4]);
        let too_big = wgpu::BufferDescriptor { label: Some("too big"), size: ctx.limits.max_buffer_size + 4, usage: wgpu::BufferUsages::STORAGE, mapped_at_creation: false };
        let _ = ctx.device.create_buffer(&too_big);
        let err = read_u32(&ctx, &small, 4).unwrap_err();
        assert!(matches!(err, GpuError::Uncaptured(_)) && err.to_string().starts_with("GPU error: "), "{err}");
        // Reported once; the device goes on.
        assert_eq!(read_u32(&ctx, &small, 4).unwrap(), vec![7; 4]);
    }
}
