//! A picture behind the scene: a camera's video frame drawn over the whole view before the
//! robot, so that the model is seen over the site as the camera saw it (the predictive
//! display over video). The picture is uploaded as sRGB, so the scene's sRGB target shows
//! its bytes unchanged.

struct Target {
    format: wgpu::TextureFormat,
    samples: u32,
    pipeline: wgpu::RenderPipeline,
}

/// The uploaded picture and the pipelines that draw it, per target format.
pub(crate) struct Backdrop {
    texture: wgpu::Texture,
    bind_group: wgpu::BindGroup,
    layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    shader: wgpu::ShaderModule,
    targets: Vec<Target>,
    rgba: Vec<u8>,
    /// Drawn in the next frames (off: the sky, as without video).
    pub(crate) shown: bool,
}

const SHADER: &str = r"
@group(0) @binding(0) var picture: texture_2d<f32>;
@group(0) @binding(1) var picture_sampler: sampler;

struct Out {
    @builtin(position) position: vec4<f32>,
    @location(0) uv: vec2<f32>,
};

// One triangle that covers the viewport.
@vertex
fn vs_backdrop(@builtin(vertex_index) i: u32) -> Out {
    let x = f32(i32(i & 1u) * 4 - 1);
    let y = f32(i32(i >> 1u) * 4 - 1);
    var o: Out;
    o.position = vec4<f32>(x, y, 0.0, 1.0);
    o.uv = vec2<f32>((x + 1.0) * 0.5, (1.0 - y) * 0.5);
    return o;
}

@fragment
fn fs_backdrop(in: Out) -> @location(0) vec4<f32> {
    return vec4<f32>(textureSample(picture, picture_sampler, in.uv).rgb, 1.0);
}
";

fn texture(device: &wgpu::Device, width: u32, height: u32) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some("backdrop"),
        size: wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba8UnormSrgb,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    })
}

fn bind_group(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    texture: &wgpu::Texture,
    sampler: &wgpu::Sampler,
) -> wgpu::BindGroup {
    let view = texture.create_view(&Default::default());
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("backdrop"),
        layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::TextureView(&view),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: wgpu::BindingResource::Sampler(sampler),
            },
        ],
    })
}

impl Backdrop {
    pub(crate) fn new(device: &wgpu::Device, width: u32, height: u32) -> Self {
        let layout = crate::ui::texture_layout(device, "backdrop");
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("backdrop"),
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        let texture = texture(device, width, height);
        let bind_group = bind_group(device, &layout, &texture, &sampler);
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("backdrop"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        Self {
            texture,
            bind_group,
            layout,
            sampler,
            shader,
            targets: Vec::new(),
            rgba: Vec::new(),
            shown: false,
        }
    }

    /// Uploads an RGB picture (rows top to bottom), replacing the texture if its size changed.
    pub(crate) fn upload(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        rgb: &[u8],
        width: u32,
        height: u32,
    ) {
        if (self.texture.width(), self.texture.height()) != (width, height) {
            self.texture = texture(device, width, height);
            self.bind_group = bind_group(device, &self.layout, &self.texture, &self.sampler);
        }
        self.rgba.clear();
        self.rgba.reserve(rgb.len() / 3 * 4);
        for p in rgb.chunks_exact(3) {
            self.rgba.extend_from_slice(&[p[0], p[1], p[2], 255]);
        }
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &self.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            &self.rgba,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(4 * width),
                rows_per_image: Some(height),
            },
            self.texture.size(),
        );
        self.shown = true;
    }

    /// The pipeline drawing it into a target of this format and sample count.
    fn pipeline(
        &mut self,
        device: &wgpu::Device,
        format: wgpu::TextureFormat,
        samples: u32,
        depth: wgpu::TextureFormat,
    ) -> &wgpu::RenderPipeline {
        let k = match self
            .targets
            .iter()
            .position(|t| t.format == format && t.samples == samples)
        {
            Some(k) => k,
            None => {
                let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("backdrop"),
                    bind_group_layouts: &[Some(&self.layout)],
                    immediate_size: 0,
                });
                let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some("backdrop"),
                    layout: Some(&layout),
                    vertex: wgpu::VertexState {
                        module: &self.shader,
                        entry_point: Some("vs_backdrop"),
                        compilation_options: Default::default(),
                        buffers: &[],
                    },
                    primitive: wgpu::PrimitiveState::default(),
                    // Behind everything: it neither tests nor writes depth.
                    depth_stencil: Some(crate::states::no_depth(depth)),
                    multisample: crate::states::samples(samples),
                    fragment: Some(wgpu::FragmentState {
                        module: &self.shader,
                        entry_point: Some("fs_backdrop"),
                        compilation_options: Default::default(),
                        targets: &[Some(wgpu::ColorTargetState {
                            format,
                            blend: None,
                            write_mask: wgpu::ColorWrites::ALL,
                        })],
                    }),
                    multiview_mask: None,
                    cache: None,
                });
                self.targets.push(Target {
                    format,
                    samples,
                    pipeline,
                });
                self.targets.len() - 1
            }
        };
        &self.targets[k].pipeline
    }

    /// Draws the picture over the pass's viewport.
    pub(crate) fn draw(
        &mut self,
        device: &wgpu::Device,
        pass: &mut wgpu::RenderPass<'_>,
        format: wgpu::TextureFormat,
        samples: u32,
        depth: wgpu::TextureFormat,
    ) {
        let pipeline = self.pipeline(device, format, samples, depth).clone();
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.draw(0..3, 0..1);
    }
}
