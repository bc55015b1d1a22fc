// Subgroup size probe: what compute shaders really run with, to check the size the adapter
// reports before kernels take it as a constant (GpuContext::confirm_fixed_subgroup_size).
// Reads:  nothing.
// Writes: sizes[64] = the subgroup_size builtin of each invocation.
// Layout: one 64-thread workgroup (the tile rasterizers' workgroup size).

@group(0) @binding(0) var<storage, read_write> sizes: array<u32>;

@compute @workgroup_size(64, 1, 1)
fn probe(@builtin(local_invocation_index) li: u32, @builtin(subgroup_size) size: u32) {
    sizes[li] = size;
}
