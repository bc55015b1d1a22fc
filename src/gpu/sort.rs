//! Stable LSD radix sort of (u32 key, u32 value) pairs on the GPU (`shaders/sort.wgsl`), 4 bits
//! per pass, reduce-then-scan with a fixed number of workgroups: per pass a per-workgroup digit
//! histogram (`count`), one workgroup's exclusive scan of the 16 x G histogram (`scan`), and an
//! in-order stable scatter of each workgroup's chunk (`scatter`). No global atomics; the result
//! is deterministic.

use std::sync::Arc;

use super::context::{GpuContext, GpuError};
use super::kernel::{groups_1d, prefix_binding, storage_buffer, uniform_from, Binding, Kernel};
use super::scan::chunking;

const SOURCE: &str = include_str!("../../shaders/sort.wgsl");

/// Keys per scatter block (256 threads x 8); chunks are multiples of it.
const BLOCK: u32 = 2048;
/// Workgroups per pass for large inputs.
const MAX_GROUPS: u32 = 1024;
/// Largest chunk: the count kernel's packed 16-bit counters must not overflow.
const MAX_CHUNK: u32 = 31 * BLOCK;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    shift: u32,
    mask: u32,
    groups: u32,
    chunk: u32,
    entries: u32,
    _pad: [u32; 2],
}

/// (workgroups, keys per workgroup) for sorting `n` keys in chunks of at least `min_chunk`.
fn layout(n: u32, min_chunk: u32) -> (u32, u32) {
    let max_groups = MAX_GROUPS.max(n.div_ceil(MAX_CHUNK));
    let (groups, chunk) = chunking(n, min_chunk.clamp(BLOCK, MAX_CHUNK), max_groups, BLOCK);
    debug_assert!(chunk <= MAX_CHUNK && groups <= 65_535);
    (groups, chunk)
}

fn kernel(ctx: &GpuContext, flags: &[&str], entry: &str, bindings: &[Binding]) -> Arc<Kernel> {
    Kernel::get(ctx, &format!("sort[{}]", flags.join(",")), &super::kernel::preprocess(SOURCE, flags, &[]), entry, bindings)
}

/// Whether the scatter kernel may use subgroup scans: the feature is on and subgroups are
/// full in 256-wide workgroups (a power of two from 4 to 128 lanes).
fn subgroups_usable(ctx: &GpuContext) -> bool {
    let (lo, hi) = (ctx.info.subgroup_min_size, ctx.info.subgroup_max_size);
    ctx.caps.subgroups && lo >= 4 && hi <= 128 && lo.is_power_of_two() && hi.is_power_of_two()
}

/// Smallest chunk per workgroup: a CPU adapter (lavapipe) pays per workgroup and has few
/// cores, so it gets fewer, longer chunks; a GPU wants many workgroups.
fn default_min_chunk(ctx: &GpuContext) -> u32 {
    if ctx.info.device_type == wgpu::DeviceType::Cpu {
        16 * BLOCK
    } else {
        BLOCK
    }
}

pub struct RadixSort {
    count: Arc<Kernel>,
    scan: Arc<Kernel>,
    scatter: Arc<Kernel>,
    copy: Arc<Kernel>,
    /// Ping-pong keys and values, `capacity` pairs each.
    tmp_keys: wgpu::Buffer,
    tmp_vals: wgpu::Buffer,
    capacity: u64,
    /// 16 x G digit counts, then their exclusive scan.
    hist: wgpu::Buffer,
    hist_entries: u64,
    min_chunk: u32,
}

impl RadixSort {
    pub fn new(ctx: &GpuContext) -> RadixSort {
        Self::with_options(ctx, subgroups_usable(ctx), default_min_chunk(ctx))
    }

    /// `new` with the scatter variant and the smallest chunk per workgroup chosen by hand
    /// (tests run both variants and GPU-like chunking on any adapter).
    pub fn with_options(ctx: &GpuContext, subgroups: bool, min_chunk: u32) -> RadixSort {
        use Binding::*;
        let scatter_flags: &[&str] = if subgroups { &["SCATTER", "SUBGROUPS"] } else { &["SCATTER"] };
        RadixSort {
            count: kernel(ctx, &["COUNT"], "count", &[Uniform, Read, ReadWrite]),
            scan: kernel(ctx, &["SCAN"], "scan", &[Uniform, ReadWrite]),
            scatter: kernel(ctx, scatter_flags, "scatter", &[Uniform, Read, Read, Read, ReadWrite, ReadWrite]),
            copy: kernel(ctx, &["COPY"], "copy", &[Uniform, Read, Read, ReadWrite, ReadWrite]),
            tmp_keys: storage_buffer(ctx, "sort tmp keys", 16),
            tmp_vals: storage_buffer(ctx, "sort tmp values", 16),
            capacity: 0,
            hist: storage_buffer(ctx, "sort histogram", 16 * MAX_GROUPS as u64 * 4),
            hist_entries: 16 * MAX_GROUPS as u64,
            min_chunk,
        }
    }

    /// Records a stable sort of the first `n` pairs of `keys`/`values` (in place: results end up
    /// in `keys`/`values`), by the low `bits` bits of each key (1..=32; 0 is a no-op). Keys keep
    /// their high bits. Params go in buffers created per call, so several sorts may be recorded
    /// into one encoder (they share the scratch buffers, which is fine in submission order).
    pub fn sort(
        &mut self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        keys: &wgpu::Buffer,
        values: &wgpu::Buffer,
        n: u32,
        bits: u32,
    ) -> Result<(), GpuError> {
        if bits > 32 {
            return Err(GpuError::Limit(format!("radix sort by {bits} bits: keys have only 32")));
        }
        if n == 0 || bits == 0 {
            return Ok(());
        }
        if keys == values {
            return Err(GpuError::Limit("radix sort: keys and values must be different buffers".into()));
        }
        let bytes = n as u64 * 4;
        let max = ctx.max_binding_bytes();
        if bytes > max {
            return Err(GpuError::Limit(format!(
                "radix sort of {n} pairs needs {bytes}-byte key and value buffers (and as much scratch each), \
                 over this device's storage binding limit of {max} bytes"
            )));
        }
        // The kernels read whole vec4s (see shaders/sort.wgsl); `storage_buffer` sizes allow that.
        let bound = bytes.next_multiple_of(16);
        for (name, buffer) in [("keys", keys), ("values", values)] {
            if buffer.size() < bound {
                return Err(GpuError::Limit(format!(
                    "radix sort of {n} pairs: the {name} buffer holds only {} bytes, it needs {bound} (whole 16-byte words)",
                    buffer.size()
                )));
            }
        }
        if (n as u64) > self.capacity {
            let grown = (n as u64).max(self.capacity + self.capacity / 2).min(max / 4);
            self.tmp_keys = storage_buffer(ctx, "sort tmp keys", grown * 4);
            self.tmp_vals = storage_buffer(ctx, "sort tmp values", grown * 4);
            self.capacity = grown;
        }
        let (groups, chunk) = layout(n, self.min_chunk);
        let entries = 16 * groups as u64;
        if entries > self.hist_entries {
            self.hist = storage_buffer(ctx, "sort histogram", entries * 4);
            self.hist_entries = entries;
        }

        let keys_b = prefix_binding(keys, bound);
        let vals_b = prefix_binding(values, bound);
        let tk_b = prefix_binding(&self.tmp_keys, bound);
        let tv_b = prefix_binding(&self.tmp_vals, bound);
        let hist_b = self.hist.as_entire_buffer_binding();
        let passes = bits.div_ceil(4);
        for pass in 0..passes {
            let shift = 4 * pass;
            let width = (bits - shift).min(4);
            let params = uniform_from(
                ctx,
                "sort params",
                &Params { n, shift, mask: (1 << width) - 1, groups, chunk, entries: entries as u32, _pad: [0; 2] },
            );
            let p = params.as_entire_buffer_binding();
            let (sk, sv, dk, dv) =
                if pass % 2 == 0 { (&keys_b, &vals_b, &tk_b, &tv_b) } else { (&tk_b, &tv_b, &keys_b, &vals_b) };
            self.count.dispatch_bindings(ctx, encoder, &[p.clone(), sk.clone(), hist_b.clone()], [groups, 1, 1]);
            self.scan.dispatch_bindings(ctx, encoder, &[p.clone(), hist_b.clone()], [1, 1, 1]);
            self.scatter.dispatch_bindings(
                ctx,
                encoder,
                &[p, sk.clone(), sv.clone(), hist_b.clone(), dk.clone(), dv.clone()],
                [groups, 1, 1],
            );
        }
        if passes % 2 == 1 {
            let copy_dst = wgpu::BufferUsages::COPY_DST;
            if keys.usage().contains(copy_dst) && values.usage().contains(copy_dst) {
                encoder.copy_buffer_to_buffer(&self.tmp_keys, 0, keys, 0, bytes);
                encoder.copy_buffer_to_buffer(&self.tmp_vals, 0, values, 0, bytes);
            } else {
                let params = uniform_from(ctx, "sort params", &Params { n, shift: 0, mask: 0, groups, chunk, entries: 0, _pad: [0; 2] });
                self.copy.dispatch_bindings(
                    ctx,
                    encoder,
                    &[params.as_entire_buffer_binding(), tk_b, tv_b, keys_b, vals_b],
                    groups_1d(n),
                );
            }
        }
        Ok(())
    }
}

/// Milliseconds per sort of `n` random 32-bit keys (median of a few runs; each run is one
/// submission waited on with `device.poll`, after a warm-up sort that compiles the pipelines).
pub fn bench_sort(ctx: &GpuContext, n: u32) -> f64 {
    bench_sort_bits(ctx, n, 32)
}

/// [`bench_sort`] with random keys of `bits` bits, sorted by those bits.
pub fn bench_sort_bits(ctx: &GpuContext, n: u32, bits: u32) -> f64 {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
    let mask = if bits >= 32 { u32::MAX } else { (1u32 << bits) - 1 };
    let keys: Vec<u32> = (0..n).map(|_| rng.random::<u32>() & mask).collect();
    let values: Vec<u32> = (0..n).collect();
    let source_keys = super::kernel::storage_from(ctx, "bench keys", &keys);
    let source_vals = super::kernel::storage_from(ctx, "bench values", &values);
    let bytes = (n as u64 * 4).max(4);
    let k = storage_buffer(ctx, "bench sort keys", bytes);
    let v = storage_buffer(ctx, "bench sort values", bytes);
    let mut sorter = RadixSort::new(ctx);
    super::kernel::median_submit_ms(ctx, 6, |_| {
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(&source_keys, 0, &k, 0, n as u64 * 4);
        encoder.copy_buffer_to_buffer(&source_vals, 0, &v, 0, n as u64 * 4);
        ctx.queue.submit([encoder.finish()]);
        ctx.device.poll(wgpu::PollType::wait_indefinitely()).expect("device poll failed");
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        sorter.sort(ctx, &mut encoder, &k, &v, n, bits).expect("bench sort");
        encoder
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::kernel::{read_u32, storage_from, STORAGE};
    use crate::gpu::test_context;
    use rand::{Rng, SeedableRng};

    fn cpu_sort(keys: &[u32], values: &[u32], bits: u32) -> (Vec<u32>, Vec<u32>) {
        let mask = if bits >= 32 { u32::MAX } else { (1u32 << bits) - 1 };
        let mut pairs: Vec<(u32, u32)> = keys.iter().copied().zip(values.iter().copied()).collect();
        pairs.sort_by_key(|&(k, _)| k & mask);
        pairs.into_iter().unzip()
    }

    /// Sorts on the GPU (values = 0..n, so they show stability) and compares with the CPU.
    fn check_with(ctx: &GpuContext, sorter: &mut RadixSort, keys: &[u32], bits: u32, usage: wgpu::BufferUsages, what: &str) {
        let n = keys.len();
        let values: Vec<u32> = (0..n as u32).collect();
        let make = |label: &str, data: &[u32]| {
            use wgpu::util::DeviceExt;
            // Exactly the whole 16-byte words the sort needs, so a read past them would show.
            let mut contents: Vec<u8> = bytemuck::cast_slice(data).to_vec();
            contents.resize(contents.len().max(1).next_multiple_of(16), 0);
            ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents: &contents, usage })
        };
        let kb = make("test keys", keys);
        let vb = make("test values", &values);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        sorter.sort(ctx, &mut encoder, &kb, &vb, n as u32, bits).unwrap();
        ctx.queue.submit([encoder.finish()]);
        let got_k = read_u32(ctx, &kb, n).unwrap();
        let got_v = read_u32(ctx, &vb, n).unwrap();
        let (want_k, want_v) = cpu_sort(keys, &values, bits);
        if let Some(i) = (0..n).find(|&i| got_k[i] != want_k[i] || got_v[i] != want_v[i]) {
            panic!(
                "{what} (n = {n}, bits = {bits}): first mismatch at {i}: got ({:#x}, {}), want ({:#x}, {})",
                got_k[i], got_v[i], want_k[i], want_v[i]
            );
        }
    }

    fn check(ctx: &GpuContext, sorter: &mut RadixSort, keys: &[u32], bits: u32, what: &str) {
        check_with(ctx, sorter, keys, bits, STORAGE, what);
    }

    /// The default sorter plus both scatter variants with GPU-sized (smallest) chunks.
    fn sorters(ctx: &GpuContext) -> Vec<(String, RadixSort)> {
        let mut v = vec![("default".to_string(), RadixSort::new(ctx)), ("scalar, 2048-key chunks".to_string(), RadixSort::with_options(ctx, false, BLOCK))];
        if subgroups_usable(ctx) {
            v.push(("subgroups, 2048-key chunks".to_string(), RadixSort::with_options(ctx, true, BLOCK)));
        } else {
            eprintln!("subgroup scatter variant not tested: no usable subgroups on {}", ctx.describe());
        }
        v
    }

    #[test]
    fn sort_small_and_edge_cases() {
        let Some(ctx) = test_context() else { return };
        for (name, mut sorter) in sorters(ctx) {
            eprintln!("edge cases: {name}");
            edge_cases(ctx, &mut sorter);
        }
    }

    fn edge_cases(ctx: &GpuContext, sorter: &mut RadixSort) {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(42);
        check(ctx, sorter, &[], 32, "empty");
        check(ctx, sorter, &[0xDEAD_BEEF], 32, "one key");
        check(ctx, sorter, &[5, 3], 32, "two keys");
        for n in [100usize, 2047, 2048, 2049, 5000, 70_001] {
            let keys: Vec<u32> = (0..n).map(|_| rng.random()).collect();
            check(ctx, sorter, &keys, 32, "random");
            let dup: Vec<u32> = (0..n).map(|_| rng.random_range(0..7u32) * 0x1111_1111).collect();
            check(ctx, sorter, &dup, 32, "many duplicates");
        }
        let n = 100_003;
        check(ctx, sorter, &vec![0xABCD_1234; n], 32, "all equal");
        check(ctx, sorter, &vec![0; n], 32, "all zero");
        let sorted: Vec<u32> = (0..n as u32).map(|i| i * 37).collect();
        check(ctx, sorter, &sorted, 32, "already sorted");
        let reversed: Vec<u32> = sorted.iter().rev().copied().collect();
        check(ctx, sorter, &reversed, 32, "reverse sorted");
        let floats: Vec<u32> = (0..n).map(|_| rng.random_range(0.1f32..100.0).to_bits()).collect();
        check(ctx, sorter, &floats, 32, "positive float depths");
    }

    #[test]
    fn sort_low_bits_ignores_high_bits() {
        let Some(ctx) = test_context() else { return };
        for (name, mut sorter) in sorters(ctx) {
            eprintln!("low bits: {name}");
            low_bits(ctx, &mut sorter);
        }
    }

    fn low_bits(ctx: &GpuContext, sorter: &mut RadixSort) {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
        for bits in [1u32, 4, 5, 10, 11, 16, 31] {
            // Tile-id-like keys with many duplicates in the low bits and junk above them.
            let keys: Vec<u32> = (0..50_000).map(|_| rng.random_range(0..600u32) | (rng.random::<u32>() << 11)).collect();
            check(ctx, sorter, &keys, bits, "junk high bits");
        }
        // Odd pass count into buffers without COPY_DST (copy kernel instead of a buffer copy).
        let keys: Vec<u32> = (0..30_000).map(|_| rng.random()).collect();
        check_with(ctx, sorter, &keys, 10, wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC, "no COPY_DST");
        check(ctx, sorter, &keys, 0, "bits = 0 (no-op)");
    }

    #[test]
    fn sort_one_million() {
        let Some(ctx) = test_context() else { return };
        let mut rng = rand::rngs::SmallRng::seed_from_u64(11);
        let keys: Vec<u32> = (0..1_000_000).map(|_| rng.random()).collect();
        let tiles: Vec<u32> = (0..1_000_000).map(|_| rng.random_range(0..1024u32) | (rng.random::<u32>() << 10)).collect();
        for (name, mut sorter) in sorters(ctx) {
            check(ctx, &mut sorter, &keys, 32, &format!("1M random, {name}"));
            check(ctx, &mut sorter, &tiles, 10, &format!("1M tile ids, {name}"));
        }
    }

    #[test]
    fn several_sorts_in_one_encoder_and_errors() {
        let Some(ctx) = test_context() else { return };
        let mut sorter = RadixSort::new(ctx);
        let a: Vec<u32> = (0..3000u32).map(|i| (i * 7919) % 1000).collect();
        let b: Vec<u32> = (0..9000u32).map(|i| (i * 104_729) % 5003).collect();
        let va: Vec<u32> = (0..3000).collect();
        let vb: Vec<u32> = (0..9000).collect();
        let (ka_buf, va_buf) = (storage_from(ctx, "ka", &a), storage_from(ctx, "va", &va));
        let (kb_buf, vb_buf) = (storage_from(ctx, "kb", &b), storage_from(ctx, "vb", &vb));
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        sorter.sort(ctx, &mut encoder, &ka_buf, &va_buf, 3000, 32).unwrap();
        // Grows the scratch buffers after the first sort was recorded.
        sorter.sort(ctx, &mut encoder, &kb_buf, &vb_buf, 9000, 13).unwrap();
        ctx.queue.submit([encoder.finish()]);
        let (wa, wva) = cpu_sort(&a, &va, 32);
        let (wb, wvb) = cpu_sort(&b, &vb, 13);
        assert_eq!(read_u32(ctx, &ka_buf, 3000).unwrap(), wa);
        assert_eq!(read_u32(ctx, &va_buf, 3000).unwrap(), wva);
        assert_eq!(read_u32(ctx, &kb_buf, 9000).unwrap(), wb);
        assert_eq!(read_u32(ctx, &vb_buf, 9000).unwrap(), wvb);

        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        // 3000 keys fill 12 000 bytes, padded to 12 016 (`storage_size`); 3005 need 12 032.
        let err = sorter.sort(ctx, &mut encoder, &ka_buf, &va_buf, 3005, 32).unwrap_err();
        assert!(err.to_string().contains("holds only"), "{err}");
        let huge = (ctx.max_binding_bytes() / 4 + 1).min(u32::MAX as u64) as u32;
        if (huge as u64) * 4 > ctx.max_binding_bytes() {
            let err = sorter.sort(ctx, &mut encoder, &ka_buf, &va_buf, huge, 32).unwrap_err();
            assert!(err.to_string().contains("binding limit"), "{err}");
        }
    }

    #[test]
    fn layout_limits() {
        assert_eq!(layout(1, BLOCK), (1, BLOCK));
        assert_eq!(layout(1_000_000, BLOCK), (489, BLOCK));
        assert_eq!(layout(1_000_000, 16 * BLOCK), (31, 16 * BLOCK));
        let (g, c) = layout(30_000_000, BLOCK);
        assert!(g <= MAX_GROUPS && c <= MAX_CHUNK && g as u64 * c as u64 >= 30_000_000);
        // 2 GiB of keys, the most any binding holds.
        let (g, c) = layout(1 << 29, BLOCK);
        assert!(c <= MAX_CHUNK && g <= 65_535 && g as u64 * c as u64 >= 1 << 29);
    }

    #[test]
    #[ignore = "benchmark: cargo test --lib gpu::sort::tests::bench -- --ignored --nocapture"]
    fn bench() {
        let Some(ctx) = test_context() else { return };
        for (n, bits) in [(1_000_000, 32), (4_000_000, 32), (4_000_000, 10)] {
            eprintln!("sort {n} keys, {bits} bits: {:.1} ms", bench_sort_bits(ctx, n, bits));
        }
    }
}
