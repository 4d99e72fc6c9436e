//! The operator's panels (egui's output, as epaint's meshes and textures) drawn with wgpu: its
//! textures, its meshes in one vertex and one index buffer, a scissor per clip rectangle.
//!
//! Why not egui-wgpu's renderer: its one fragment shader carries a runtime branch for its
//! "predictable" texture filtering (four loads and integer wrap arithmetic). A GPU skips it; a
//! software rasterizer runs both sides under masks on every pixel, and on lavapipe the HUD
//! cost 12.6 ms a frame with it against 2.2 ms with this shader (`docs/window.md`). What is
//! drawn is the same: premultiplied gamma-space colours blended in gamma space, textures in
//! `Rgba8Unorm`, filtered by the sampler each texture asks for.

use std::collections::HashMap;

use epaint::textures::{TextureFilter, TextureOptions, TextureWrapMode};
use epaint::{Primitive, TextureId, Vertex};

const SHADER: &str = include_str!("ui.wgsl");

struct Texture {
    /// `None` for a texture the caller owns (registered by its view).
    texture: Option<wgpu::Texture>,
    bind_group: wgpu::BindGroup,
}

/// One mesh's place in the buffers and its scissor rectangle in pixels.
#[derive(Clone, Debug)]
struct Draw {
    texture: TextureId,
    scissor: [u32; 4],
    indices: std::ops::Range<u32>,
    base_vertex: i32,
}

/// Meshes staged for [`Painter::paint`], by [`Painter::prepare`].
#[derive(Debug, Default)]
pub struct Prepared {
    draws: Vec<Draw>,
}

/// egui's textures and pipeline for one target format.
pub struct Painter {
    pipeline: wgpu::RenderPipeline,
    screen: wgpu::Buffer,
    screen_bind_group: wgpu::BindGroup,
    texture_layout: wgpu::BindGroupLayout,
    samplers: HashMap<TextureOptions, wgpu::Sampler>,
    textures: HashMap<TextureId, Texture>,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    next_user_id: u64,
}

impl std::fmt::Debug for Painter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Painter")
            .field("textures", &self.textures.len())
            .finish()
    }
}

fn vertex_layout() -> wgpu::VertexBufferLayout<'static> {
    const ATTRIBUTES: [wgpu::VertexAttribute; 3] = [
        wgpu::VertexAttribute {
            format: wgpu::VertexFormat::Float32x2,
            offset: std::mem::offset_of!(Vertex, pos) as u64,
            shader_location: 0,
        },
        wgpu::VertexAttribute {
            format: wgpu::VertexFormat::Float32x2,
            offset: std::mem::offset_of!(Vertex, uv) as u64,
            shader_location: 1,
        },
        wgpu::VertexAttribute {
            format: wgpu::VertexFormat::Unorm8x4,
            offset: std::mem::offset_of!(Vertex, color) as u64,
            shader_location: 2,
        },
    ];
    wgpu::VertexBufferLayout {
        array_stride: size_of::<Vertex>() as u64,
        step_mode: wgpu::VertexStepMode::Vertex,
        attributes: &ATTRIBUTES,
    }
}

fn buffer(
    device: &wgpu::Device,
    label: &str,
    usage: wgpu::BufferUsages,
    size: u64,
) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size,
        usage: usage | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

fn filter(f: TextureFilter) -> wgpu::FilterMode {
    match f {
        TextureFilter::Nearest => wgpu::FilterMode::Nearest,
        TextureFilter::Linear => wgpu::FilterMode::Linear,
    }
}

fn address_mode(w: TextureWrapMode) -> wgpu::AddressMode {
    match w {
        TextureWrapMode::ClampToEdge => wgpu::AddressMode::ClampToEdge,
        TextureWrapMode::Repeat => wgpu::AddressMode::Repeat,
        TextureWrapMode::MirroredRepeat => wgpu::AddressMode::MirrorRepeat,
    }
}

/// The clip rectangle in pixels, inside the target; `None` where nothing of it is.
fn scissor(clip: epaint::Rect, pixels_per_point: f32, size: [u32; 2]) -> Option<[u32; 4]> {
    let px = |v: f32, max: u32| ((v * pixels_per_point).round().max(0.0) as u32).min(max);
    let (x0, y0) = (px(clip.min.x, size[0]), px(clip.min.y, size[1]));
    let (x1, y1) = (px(clip.max.x, size[0]), px(clip.max.y, size[1]));
    (x1 > x0 && y1 > y0).then_some([x0, y0, x1 - x0, y1 - y0])
}

/// The layout of a texture's bind group: the texture and its sampler, in the fragment stage
/// (the panels' textures and the video backdrop alike).
pub(crate) fn texture_layout(device: &wgpu::Device, label: &str) -> wgpu::BindGroupLayout {
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(label),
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
    })
}

impl Painter {
    /// A painter drawing into targets of `format` (a gamma-space, non-sRGB format).
    pub fn new(device: &wgpu::Device, format: wgpu::TextureFormat) -> Self {
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("egui"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let screen = buffer(device, "egui screen", wgpu::BufferUsages::UNIFORM, 16);
        let screen_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("egui screen"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: std::num::NonZeroU64::new(16),
                },
                count: None,
            }],
        });
        let screen_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("egui screen"),
            layout: &screen_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: screen.as_entire_binding(),
            }],
        });
        let texture_layout = texture_layout(device, "egui texture");
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("egui"),
            bind_group_layouts: &[Some(&screen_layout), Some(&texture_layout)],
            immediate_size: 0,
        });
        // Premultiplied colours over the target; the panels' own alpha accumulates so that a
        // screenshot keeps them opaque.
        let blend = wgpu::BlendState {
            color: wgpu::BlendComponent {
                src_factor: wgpu::BlendFactor::One,
                dst_factor: wgpu::BlendFactor::OneMinusSrcAlpha,
                operation: wgpu::BlendOperation::Add,
            },
            alpha: wgpu::BlendComponent {
                src_factor: wgpu::BlendFactor::OneMinusDstAlpha,
                dst_factor: wgpu::BlendFactor::One,
                operation: wgpu::BlendOperation::Add,
            },
        };
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("egui"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(vertex_layout())],
            },
            primitive: wgpu::PrimitiveState {
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: None,
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format,
                    blend: Some(blend),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        Self {
            pipeline,
            screen,
            screen_bind_group,
            texture_layout,
            samplers: HashMap::new(),
            textures: HashMap::new(),
            vertices: buffer(device, "egui vertices", wgpu::BufferUsages::VERTEX, 1 << 16),
            indices: buffer(device, "egui indices", wgpu::BufferUsages::INDEX, 1 << 16),
            next_user_id: 0,
        }
    }

    fn sampler(&mut self, device: &wgpu::Device, options: TextureOptions) -> wgpu::Sampler {
        self.samplers
            .entry(options)
            .or_insert_with(|| {
                let address = address_mode(options.wrap_mode);
                device.create_sampler(&wgpu::SamplerDescriptor {
                    label: Some("egui"),
                    mag_filter: filter(options.magnification),
                    min_filter: filter(options.minification),
                    address_mode_u: address,
                    address_mode_v: address,
                    ..Default::default()
                })
            })
            .clone()
    }

    fn bind_group(
        &self,
        device: &wgpu::Device,
        view: &wgpu::TextureView,
        sampler: &wgpu::Sampler,
    ) -> wgpu::BindGroup {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("egui texture"),
            layout: &self.texture_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(sampler),
                },
            ],
        })
    }

    /// Applies egui's texture changes: new and replaced textures, patches, and frees.
    pub fn update_textures(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        mut delta: epaint::textures::TexturesDelta,
    ) {
        for (id, deltas) in &delta.set {
            for d in deltas {
                self.set_texture(device, queue, *id, d);
            }
        }
        for id in &delta.free {
            self.textures.remove(id);
        }
        // egui checks in debug builds that every change was taken.
        delta.clear();
    }

    fn set_texture(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        id: TextureId,
        delta: &epaint::ImageDelta,
    ) {
        let epaint::ImageData::Color(image) = &delta.image;
        let [w, h] = image.resolution().map(|n| n as u32);
        if w == 0 || h == 0 {
            return;
        }
        let size = wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: 1,
        };
        let (texture, origin) = match (delta.pos, self.textures.get(&id)) {
            (
                Some([x, y]),
                Some(Texture {
                    texture: Some(t), ..
                }),
            ) => (t.clone(), [x as u32, y as u32]),
            // A patch of a texture that is gone, or a whole image: a texture of its own.
            _ => {
                let t = device.create_texture(&wgpu::TextureDescriptor {
                    label: Some("egui"),
                    size,
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format: wgpu::TextureFormat::Rgba8Unorm,
                    usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                    view_formats: &[],
                });
                let sampler = self.sampler(device, delta.options);
                let bind_group =
                    self.bind_group(device, &t.create_view(&Default::default()), &sampler);
                self.textures.insert(
                    id,
                    Texture {
                        texture: Some(t.clone()),
                        bind_group,
                    },
                );
                (t, [0, 0])
            }
        };
        if origin[0] + w > texture.width() || origin[1] + h > texture.height() {
            return;
        }
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &texture,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: origin[0],
                    y: origin[1],
                    z: 0,
                },
                aspect: wgpu::TextureAspect::All,
            },
            bytemuck::cast_slice(image.pixels()),
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(4 * w),
                rows_per_image: Some(h),
            },
            size,
        );
    }

    /// A texture drawn elsewhere (the gripper close-up), for `egui::Image`.
    pub fn register_native_texture(
        &mut self,
        device: &wgpu::Device,
        view: &wgpu::TextureView,
        filtering: TextureFilter,
    ) -> TextureId {
        let options = TextureOptions {
            magnification: filtering,
            minification: filtering,
            ..TextureOptions::default()
        };
        let sampler = self.sampler(device, options);
        let bind_group = self.bind_group(device, view, &sampler);
        let id = TextureId::User(self.next_user_id);
        self.next_user_id += 1;
        self.textures.insert(
            id,
            Texture {
                texture: None,
                bind_group,
            },
        );
        id
    }

    /// Uploads the meshes of `primitives` for a target of `size` pixels.
    pub fn prepare(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        primitives: &[epaint::ClippedPrimitive],
        size: [u32; 2],
        pixels_per_point: f32,
    ) -> Prepared {
        let size_points = [
            size[0] as f32 / pixels_per_point,
            size[1] as f32 / pixels_per_point,
            0.0,
            0.0,
        ];
        queue.write_buffer(&self.screen, 0, bytemuck::cast_slice(&size_points));
        let mut vertices: Vec<Vertex> = Vec::new();
        let mut indices: Vec<u32> = Vec::new();
        let mut draws = Vec::new();
        for p in primitives {
            let Primitive::Mesh(mesh) = &p.primitive else {
                continue; // paint callbacks: the panels use none
            };
            let Some(scissor) = scissor(p.clip_rect, pixels_per_point, size) else {
                continue;
            };
            if mesh.indices.is_empty() || !self.textures.contains_key(&mesh.texture_id) {
                continue;
            }
            let first = indices.len() as u32;
            draws.push(Draw {
                texture: mesh.texture_id,
                scissor,
                indices: first..first + mesh.indices.len() as u32,
                base_vertex: vertices.len() as i32,
            });
            indices.extend_from_slice(&mesh.indices);
            vertices.extend_from_slice(&mesh.vertices);
        }
        // Index data must fill whole words of four bytes: u32 indices always do.
        let grow = |b: &mut wgpu::Buffer, label: &str, usage, bytes: u64| {
            if b.size() < bytes {
                *b = buffer(device, label, usage, bytes.next_power_of_two());
            }
        };
        let vertex_bytes: &[u8] = bytemuck::cast_slice(&vertices);
        let index_bytes: &[u8] = bytemuck::cast_slice(&indices);
        grow(
            &mut self.vertices,
            "egui vertices",
            wgpu::BufferUsages::VERTEX,
            vertex_bytes.len() as u64,
        );
        grow(
            &mut self.indices,
            "egui indices",
            wgpu::BufferUsages::INDEX,
            index_bytes.len() as u64,
        );
        if !vertex_bytes.is_empty() {
            queue.write_buffer(&self.vertices, 0, vertex_bytes);
            queue.write_buffer(&self.indices, 0, index_bytes);
        }
        Prepared { draws }
    }

    /// Draws what [`Painter::prepare`] staged.
    pub fn paint(&self, pass: &mut wgpu::RenderPass<'_>, prepared: &Prepared) {
        if prepared.draws.is_empty() {
            return;
        }
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.screen_bind_group, &[]);
        pass.set_vertex_buffer(0, self.vertices.slice(..));
        pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
        for d in &prepared.draws {
            let Some(t) = self.textures.get(&d.texture) else {
                continue;
            };
            let [x, y, w, h] = d.scissor;
            pass.set_scissor_rect(x, y, w, h);
            pass.set_bind_group(1, &t.bind_group, &[]);
            pass.draw_indexed(d.indices.clone(), d.base_vertex, 0..1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clip_rectangle_is_cut_to_the_target_and_scaled_to_pixels() {
        let r =
            |x0, y0, x1, y1| epaint::Rect::from_min_max(epaint::pos2(x0, y0), epaint::pos2(x1, y1));
        assert_eq!(
            scissor(r(10.0, 20.0, 110.0, 70.0), 1.0, [1280, 720]),
            Some([10, 20, 100, 50])
        );
        assert_eq!(
            scissor(r(10.0, 20.0, 110.0, 70.0), 2.0, [1280, 720]),
            Some([20, 40, 200, 100])
        );
        // egui's "everything" clip is infinite.
        assert_eq!(
            scissor(epaint::Rect::EVERYTHING, 1.0, [1280, 720]),
            Some([0, 0, 1280, 720])
        );
        assert_eq!(
            scissor(r(1300.0, 0.0, 1400.0, 10.0), 1.0, [1280, 720]),
            None
        );
        assert_eq!(
            scissor(r(-50.0, -50.0, -10.0, -10.0), 1.0, [1280, 720]),
            None
        );
    }
}
