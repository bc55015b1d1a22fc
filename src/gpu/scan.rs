//! Exclusive prefix sum of u32 on the GPU (`shaders/scan.wgsl`): reduce-then-scan with a fixed
//! number of workgroups (chunk sums, one-workgroup scan of the sums, per-chunk scan with offset).

use std::sync::Arc;

use super::context::{GpuContext, GpuError};
use super::kernel::{prefix_binding, storage_buffer, uniform_from, Binding, Kernel};

const SOURCE: &str = include_str!("../../shaders/scan.wgsl");

/// Values per block of the downsweep kernel (256 threads x 8).
const BLOCK: u32 = 2048;
/// Most workgroups per dispatch (the sums are scanned by one workgroup).
const MAX_GROUPS: u32 = 1024;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    groups: u32,
    chunk: u32,
    _pad: u32,
}

/// Workgroup count and values per workgroup (a multiple of `BLOCK`) for `n` values.
pub(crate) fn chunking(n: u32, min_chunk: u32, max_groups: u32, block: u32) -> (u32, u32) {
    if n == 0 {
        return (0, block);
    }
    let groups = n.div_ceil(min_chunk).clamp(1, max_groups);
    let chunk = n.div_ceil(groups).next_multiple_of(block);
    (n.div_ceil(chunk), chunk)
}

fn kernel(ctx: &GpuContext, flags: &[&str], entry: &str, bindings: &[Binding]) -> Arc<Kernel> {
    let key = format!("scan[{}]", flags.join(","));
    Kernel::get(ctx, &key, &super::kernel::preprocess(SOURCE, flags, &[]), entry, bindings)
}

pub struct PrefixSum {
    /// Smallest chunk per workgroup (larger on CPU adapters, which pay per workgroup).
    min_chunk: u32,
    reduce: Arc<Kernel>,
    scan_sums: Arc<Kernel>,
    downsweep: Arc<Kernel>,
    downsweep_inplace: Arc<Kernel>,
    sums: wgpu::Buffer,
}

impl PrefixSum {
    pub fn new(ctx: &GpuContext) -> PrefixSum {
        use Binding::*;
        let min_chunk = if ctx.info.device_type == wgpu::DeviceType::Cpu { 16 * BLOCK } else { BLOCK };
        PrefixSum {
            min_chunk,
            reduce: kernel(ctx, &["REDUCE"], "reduce", &[Uniform, Read, ReadWrite]),
            scan_sums: kernel(ctx, &["SCAN_SUMS"], "scan_sums", &[Uniform, ReadWrite, ReadWrite]),
            downsweep: kernel(ctx, &["DOWNSWEEP"], "downsweep", &[Uniform, Read, ReadWrite, Read]),
            downsweep_inplace: kernel(ctx, &["DOWNSWEEP", "INPLACE"], "downsweep", &[Uniform, Read, ReadWrite]),
            sums: storage_buffer(ctx, "scan sums", MAX_GROUPS as u64 * 4),
        }
    }

    /// Records `output[i] = input[0] + .. + input[i - 1]` for `i < n` (wrapping u32) and
    /// `total[0] = input[0] + .. + input[n - 1]` (0 for `n = 0`). `input` and `output` may be the
    /// same buffer. Params go in buffers created per call, so several scans may be recorded into
    /// one encoder.
    pub fn scan(
        &mut self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        input: &wgpu::Buffer,
        output: &wgpu::Buffer,
        n: u32,
        total: &wgpu::Buffer,
    ) -> Result<(), GpuError> {
        let bytes = n as u64 * 4;
        if bytes > ctx.max_binding_bytes() {
            return Err(GpuError::Limit(format!(
                "prefix sum of {n} values needs {bytes} bytes per binding, over this device's limit of {} bytes",
                ctx.max_binding_bytes()
            )));
        }
        for (name, buffer) in [("input", input), ("output", output)] {
            if buffer.size() < bytes {
                return Err(GpuError::Limit(format!("prefix sum of {n} values: {name} buffer holds only {} bytes", buffer.size())));
            }
        }
        if total.size() < 4 {
            return Err(GpuError::Limit("prefix sum: total buffer is empty".into()));
        }
        let (groups, chunk) = chunking(n, self.min_chunk, MAX_GROUPS, BLOCK);
        let params = uniform_from(ctx, "scan params", &Params { n, groups, chunk, _pad: 0 });
        fn whole(b: &wgpu::Buffer) -> wgpu::BufferBinding<'_> {
            b.as_entire_buffer_binding()
        }
        let input_b = prefix_binding(input, bytes);
        let output_b = prefix_binding(output, bytes);
        let total_b = prefix_binding(total, 4);
        self.reduce.dispatch_bindings(ctx, encoder, &[whole(&params), input_b.clone(), whole(&self.sums)], [groups, 1, 1]);
        self.scan_sums.dispatch_bindings(ctx, encoder, &[whole(&params), whole(&self.sums), total_b], [1, 1, 1]);
        if input == output {
            self.downsweep_inplace.dispatch_bindings(ctx, encoder, &[whole(&params), whole(&self.sums), output_b], [groups, 1, 1]);
        } else {
            self.downsweep.dispatch_bindings(ctx, encoder, &[whole(&params), whole(&self.sums), output_b, input_b], [groups, 1, 1]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::kernel::{read_u32, storage_buffer, storage_from};
    use crate::gpu::test_context;
    use rand::{Rng, SeedableRng};

    fn check(ctx: &GpuContext, scan: &mut PrefixSum, data: &[u32], inplace: bool) {
        let n = data.len() as u32;
        let input = storage_from(ctx, "scan input", data);
        let output = if inplace { input.clone() } else { storage_buffer(ctx, "scan output", n as u64 * 4) };
        let total = storage_from(ctx, "scan total", &[0xDEAD_BEEFu32]);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        scan.scan(ctx, &mut encoder, &input, &output, n, &total).unwrap();
        ctx.queue.submit([encoder.finish()]);
        let got = read_u32(ctx, &output, data.len()).unwrap();
        let got_total = read_u32(ctx, &total, 1).unwrap()[0];
        let mut want = Vec::with_capacity(data.len());
        let mut s = 0u32;
        for &x in data {
            want.push(s);
            s = s.wrapping_add(x);
        }
        assert_eq!(got_total, s, "total, n = {n}");
        if let Some(i) = (0..data.len()).find(|&i| got[i] != want[i]) {
            panic!("n = {n} (inplace {inplace}): first mismatch at {i}: got {}, want {}", got[i], want[i]);
        }
        if !inplace {
            assert_eq!(read_u32(ctx, &input, data.len()).unwrap(), data, "input changed");
        }
    }

    #[test]
    fn scan_matches_cpu() {
        let Some(ctx) = test_context() else { return };
        let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
        let mut gpu_like = PrefixSum::new(ctx);
        gpu_like.min_chunk = BLOCK;
        for mut scan in [PrefixSum::new(ctx), gpu_like] {
            for n in [0usize, 1, 255, 256, 257, 2047, 2048, 2049, 100_000, 3_000_000] {
                let data: Vec<u32> = (0..n).map(|_| rng.random_range(0..1000)).collect();
                check(ctx, &mut scan, &data, false);
            }
            // Wrapping sums and a scan in place.
            let data: Vec<u32> = (0..50_000).map(|_| rng.random()).collect();
            check(ctx, &mut scan, &data, false);
            check(ctx, &mut scan, &data, true);
        }
    }

    #[test]
    fn several_scans_in_one_encoder() {
        let Some(ctx) = test_context() else { return };
        let mut scan = PrefixSum::new(ctx);
        let a: Vec<u32> = (0..5000).map(|i| i % 7).collect();
        let b: Vec<u32> = (0..300).map(|i| i * 3).collect();
        let (ia, ib) = (storage_from(ctx, "a", &a), storage_from(ctx, "b", &b));
        let (oa, ob) = (storage_buffer(ctx, "oa", 5000 * 4), storage_buffer(ctx, "ob", 300 * 4));
        let (ta, tb) = (storage_buffer(ctx, "ta", 4), storage_buffer(ctx, "tb", 4));
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        scan.scan(ctx, &mut encoder, &ia, &oa, 5000, &ta).unwrap();
        scan.scan(ctx, &mut encoder, &ib, &ob, 300, &tb).unwrap();
        ctx.queue.submit([encoder.finish()]);
        let excl = |v: &[u32]| v.iter().scan(0u32, |s, &x| { let o = *s; *s += x; Some(o) }).collect::<Vec<_>>();
        assert_eq!(read_u32(ctx, &oa, 5000).unwrap(), excl(&a));
        assert_eq!(read_u32(ctx, &ob, 300).unwrap(), excl(&b));
        assert_eq!(read_u32(ctx, &ta, 1).unwrap()[0], a.iter().sum::<u32>());
        assert_eq!(read_u32(ctx, &tb, 1).unwrap()[0], b.iter().sum::<u32>());
    }
}
