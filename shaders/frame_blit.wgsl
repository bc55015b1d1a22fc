// Draws the viewport's finished frame into egui's render pass as one opaque quad.
// Reads:  frame (the viewport texture, rgba8unorm holding sRGB-encoded colour) through a linear
//         sampler.
// Writes: the render pass's colour attachment inside the paint callback's viewport (egui sets the
//         viewport to the image rect and the scissor to its clip rect); no blending.
// Layout: a render pipeline, no vertex buffers: four vertices of a triangle strip made from
//         vertex_index cover the viewport. fs_encoded serves targets that store encoded values
//         (rgba8unorm, bgra8unorm: egui's default), fs_linear sRGB targets (the hardware encodes).

@group(0) @binding(0) var frame: texture_2d<f32>;
@group(0) @binding(1) var frame_sampler: sampler;

struct VertexOut {
    @builtin(position) position: vec4<f32>,
    @location(0) uv: vec2<f32>,
}

@vertex
fn vs_main(@builtin(vertex_index) index: u32) -> VertexOut {
    let uv = vec2<f32>(f32(index & 1u), f32(index >> 1u));
    var out: VertexOut;
    out.position = vec4<f32>(2.0 * uv.x - 1.0, 1.0 - 2.0 * uv.y, 0.0, 1.0);
    out.uv = uv;
    return out;
}

@fragment
fn fs_encoded(in: VertexOut) -> @location(0) vec4<f32> {
    return vec4<f32>(textureSample(frame, frame_sampler, in.uv).rgb, 1.0);
}

fn linear_from_srgb(c: vec3<f32>) -> vec3<f32> {
    let low = c / 12.92;
    let high = pow((c + vec3<f32>(0.055)) / 1.055, vec3<f32>(2.4));
    return select(high, low, c <= vec3<f32>(0.04045));
}

@fragment
fn fs_linear(in: VertexOut) -> @location(0) vec4<f32> {
    return vec4<f32>(linear_from_srgb(textureSample(frame, frame_sampler, in.uv).rgb), 1.0);
}
