// Lane arithmetic for kernels that read floats as whole vec4s (not a kernel itself; prepended
// where used). Reads and writes nothing. CPU drivers gather one float per lane for each storage
// load whose address differs between lanes, so loading the vec4s that hold a record and picking
// its floats out with selects costs a quarter of the loads.

// Component r (< 4) of v, by selects (a dynamic component index spills to memory on CPU drivers).
fn component(v: vec4<f32>, r: u32) -> f32 {
    return select(select(v.x, v.y, r == 1u), select(v.z, v.w, r == 3u), r >= 2u);
}

// Floats r .. r + 3 of the eight floats (a, b), r < 4.
fn shifted4(a: vec4<f32>, b: vec4<f32>, r: u32) -> vec4<f32> {
    return select(
        select(a, vec4<f32>(a.yzw, b.x), r == 1u),
        select(vec4<f32>(a.zw, b.xy), vec4<f32>(a.w, b.xyz), r == 3u),
        r >= 2u,
    );
}

// The three floats of record i in an array of 3-float records (floats 3i .. 3i + 2), given the
// vec4s (3i) / 4 and the one after it.
fn triple(a: vec4<f32>, b: vec4<f32>, i: u32) -> vec3<f32> {
    return shifted4(a, b, (3u * i) & 3u).xyz;
}
