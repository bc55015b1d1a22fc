//! Draws the viewport's frame inside egui's render pass with a pipeline of its own
//! (shaders/frame_blit.wgsl): one opaque quad, one filtered sample a pixel, no blending. egui's
//! image path blends every pixel of the image, and a software renderer (lavapipe) pays that at
//! every repaint: a 1160×700 window with a model open painted in 42–53 ms with egui's image and
//! in 17–25 ms with this blit.

use eframe::egui;
use eframe::egui_wgpu;

/// The pipeline, kept in the egui renderer's callback resources (one per renderer).
pub struct FrameBlit {
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    /// This paint's frame (set in `prepare`, which has the device).
    bind_group: Option<wgpu::BindGroup>,
}

impl FrameBlit {
    /// Makes the pipeline for render passes into `target` and hands it to `renderer`.
    pub fn install(renderer: &mut egui_wgpu::Renderer, device: &wgpu::Device, target: wgpu::TextureFormat) {
        renderer.callback_resources.insert(FrameBlit::new(device, target));
    }

    fn new(device: &wgpu::Device, target: wgpu::TextureFormat) -> FrameBlit {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("frame blit"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../shaders/frame_blit.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("frame blit"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: Some("frame blit"), bind_group_layouts: &[Some(&layout)], immediate_size: 0 });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("frame blit"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState { module: &module, entry_point: Some("vs_main"), compilation_options: Default::default(), buffers: &[] },
            primitive: wgpu::PrimitiveState { topology: wgpu::PrimitiveTopology::TriangleStrip, ..Default::default() },
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some(if target.is_srgb() { "fs_linear" } else { "fs_encoded" }),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState { format: target, blend: None, write_mask: wgpu::ColorWrites::ALL })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("frame blit"),
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        FrameBlit { pipeline, layout, sampler, bind_group: None }
    }
}

/// A paint callback that shows all of `texture` (an rgba8unorm frame) in `rect`.
pub fn frame_callback(rect: egui::Rect, texture: &wgpu::Texture) -> egui::PaintCallback {
    egui_wgpu::Callback::new_paint_callback(rect, FrameCallback { view: texture.create_view(&Default::default()) })
}

struct FrameCallback {
    view: wgpu::TextureView,
}

impl egui_wgpu::CallbackTrait for FrameCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        _queue: &wgpu::Queue,
        _screen: &egui_wgpu::ScreenDescriptor,
        _encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        if let Some(blit) = resources.get_mut::<FrameBlit>() {
            blit.bind_group = Some(device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("frame blit"),
                layout: &blit.layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::TextureView(&self.view) },
                    wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::Sampler(&blit.sampler) },
                ],
            }));
        }
        Vec::new()
    }

    fn paint(&self, _info: egui::PaintCallbackInfo, pass: &mut wgpu::RenderPass<'static>, resources: &egui_wgpu::CallbackResources) {
        let Some(FrameBlit { pipeline, bind_group: Some(bind_group), .. }) = resources.get::<FrameBlit>() else { return };
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, bind_group, &[]);
        pass.draw(0..4, 0..1);
    }
}
