//! The headless wgpu renderer: one device for every frame, meshes uploaded once, a shadow pass
//! and a 4× MSAA main pass into an offscreen target, read back to an [`Image`].

use std::num::NonZeroU64;

use bytemuck::{Pod, Zeroable};
use collision::TriMesh;
use nalgebra::{Matrix4, Point3, Vector3};
use wgpu::util::DeviceExt as _;

use crate::camera::{View, orthographic};
use crate::content::{Item, MESH_NAMES, UNIT_CYLINDER};
use crate::image::Image;

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
const SHADOW_SIZE: u32 = 1024;
const MAX_ITEMS: usize = 512;
/// Plain sky background (sRGB-linear clear colour).
const SKY: [f64; 3] = [0.50, 0.66, 0.84];

/// Why a frame cannot be rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(
        "no GPU or software graphics adapter found ({0}); for software rendering install Mesa's \
         Vulkan drivers (Debian/Ubuntu: `apt-get install mesa-vulkan-drivers`, which provides lavapipe)"
    )]
    NoAdapter(String),
    #[error("the graphics device could not be opened: {0}")]
    Device(#[from] wgpu::RequestDeviceError),
    #[error("mesh `{0}` is missing")]
    MissingMesh(String),
    #[error("frame size {0}×{1} is outside 1..=8192")]
    Size(u32, u32),
    #[error("MSAA sample count {0} is not supported (use 1 or 4)")]
    Samples(u32),
    #[error("{0} items exceed the renderer's {MAX_ITEMS}")]
    TooManyItems(usize),
    #[error("reading the frame back failed: {0}")]
    Readback(String),
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Vertex {
    position: [f32; 3],
    normal: [f32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Instance {
    model: [[f32; 4]; 4],
    normal: [[f32; 3]; 3],
    color: [f32; 4],
    material: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Globals {
    view_proj: [[f32; 4]; 4],
    light_view_proj: [[f32; 4]; 4],
    light_dir: [f32; 4],
    camera_pos: [f32; 4],
    sky: [f32; 4],
}

struct GpuMesh {
    vertices: wgpu::Buffer,
    count: u32,
}

struct Targets {
    width: u32,
    height: u32,
    samples: u32,
    color_msaa: Option<wgpu::TextureView>,
    resolve: wgpu::Texture,
    resolve_view: wgpu::TextureView,
    depth: wgpu::TextureView,
    readback: wgpu::Buffer,
    padded_row: u32,
}

/// What the adapter is, for logs and for tests that expect a particular one.
pub use wgpu::AdapterInfo;

/// The renderer: device, pipelines and meshes, reused for every frame.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: AdapterInfo,
    meshes: Vec<GpuMesh>,
    globals: wgpu::Buffer,
    instances: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    shadow_bind_group: wgpu::BindGroup,
    shadow_view: wgpu::TextureView,
    pipeline_layout: wgpu::PipelineLayout,
    shader: wgpu::ShaderModule,
    shadow_pipeline: wgpu::RenderPipeline,
    /// (samples, opaque, translucent) pipelines, built on first use per sample count.
    main_pipelines: Vec<(u32, wgpu::RenderPipeline, wgpu::RenderPipeline)>,
    targets: Option<Targets>,
    staging: Vec<Instance>,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("adapter", &self.info.name)
            .finish()
    }
}

/// Flat-shaded triangle soup: every triangle gets its face normal, like the STL it came from.
fn flat_vertices(mesh: &TriMesh) -> Vec<Vertex> {
    let mut out = Vec::with_capacity(mesh.triangles.len() * 3);
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
        let n = (b - a).cross(&(c - a)).normalize();
        for p in [a, b, c] {
            out.push(Vertex {
                position: [p.x as f32, p.y as f32, p.z as f32],
                normal: [n.x as f32, n.y as f32, n.z as f32],
            });
        }
    }
    out
}

/// A unit cylinder (radius 1, z from 0 to 1), capped.
fn unit_cylinder() -> TriMesh {
    let mut m = TriMesh::default();
    m.add_prism(
        &collision::mesh::circle([0.0, 0.0], 1.0, 32),
        0.0,
        1.0,
        &nalgebra::Isometry3::identity(),
    );
    m
}

fn matrix(m: &Matrix4<f64>) -> [[f32; 4]; 4] {
    // Column-major, as WGSL's mat4x4 expects.
    core::array::from_fn(|c| core::array::from_fn(|r| m[(r, c)] as f32))
}

impl Renderer {
    /// Opens a device (any adapter: a GPU, or lavapipe in software) and uploads the meshes,
    /// looked up by the names in [`MESH_NAMES`].
    pub fn new(mesh: impl Fn(&str) -> Option<TriMesh>) -> Result<Self, RenderError> {
        // Vulkan first (a GPU, or lavapipe); GL only where no Vulkan adapter exists.
        let backends = match wgpu::Backends::from_env() {
            Some(b) => vec![b],
            None => vec![wgpu::Backends::VULKAN, wgpu::Backends::GL],
        };
        let mut last_error = String::from("no backend tried");
        let mut found = None;
        for backends in backends {
            let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
                backends,
                // No validation layers by default, even in debug builds: they need a display
                // server here and report its absence as errors; WGPU_VALIDATION=1 turns them on.
                flags: wgpu::InstanceFlags::empty().with_env(),
                ..wgpu::InstanceDescriptor::new_without_display_handle()
            });
            match pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: None,
                apply_limit_buckets: false,
            })) {
                Ok(adapter) => {
                    found = Some(adapter);
                    break;
                }
                Err(e) => last_error = e.to_string(),
            }
        }
        let adapter = found.ok_or(RenderError::NoAdapter(last_error))?;
        let info = adapter.get_info();
        let (device, queue) =
            pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
                label: Some("vcr"),
                required_features: wgpu::Features::empty(),
                required_limits:
                    wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
                ..Default::default()
            }))?;

        let mut meshes = Vec::with_capacity(MESH_NAMES.len() + 1);
        for (k, name) in MESH_NAMES
            .iter()
            .chain(["unit_cylinder"].iter())
            .enumerate()
        {
            let m = if k == UNIT_CYLINDER {
                unit_cylinder()
            } else {
                mesh(name).ok_or_else(|| RenderError::MissingMesh((*name).to_owned()))?
            };
            let verts = flat_vertices(&m);
            meshes.push(GpuMesh {
                vertices: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some(name),
                    contents: bytemuck::cast_slice(&verts),
                    usage: wgpu::BufferUsages::VERTEX,
                }),
                count: verts.len() as u32,
            });
        }

        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("globals"),
            size: size_of::<Globals>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let instances = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("instances"),
            size: (MAX_ITEMS * size_of::<Instance>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let shadow = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("shadow map"),
            size: wgpu::Extent3d {
                width: SHADOW_SIZE,
                height: SHADOW_SIZE,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: DEPTH_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let shadow_view = shadow.create_view(&wgpu::TextureViewDescriptor::default());
        let shadow_sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("shadow sampler"),
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            compare: Some(wgpu::CompareFunction::LessEqual),
            ..Default::default()
        });

        let globals_entry = wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: NonZeroU64::new(size_of::<Globals>() as u64),
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("main"),
            entries: &[
                globals_entry,
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Depth,
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Comparison),
                    count: None,
                },
            ],
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("main"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: globals.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&shadow_view),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::Sampler(&shadow_sampler),
                },
            ],
        });
        let shadow_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("shadow"),
            entries: &[globals_entry],
        });
        let shadow_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("shadow"),
            layout: &shadow_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: globals.as_entire_binding(),
            }],
        });
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("vcr shader"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shader.wgsl").into()),
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("main"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let shadow_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("shadow"),
                bind_group_layouts: &[Some(&shadow_layout)],
                immediate_size: 0,
            });
        let shadow_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("shadow"),
            layout: Some(&shadow_pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_shadow"),
                compilation_options: Default::default(),
                buffers: &vertex_layouts(),
            },
            primitive: wgpu::PrimitiveState {
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::LessEqual),
                stencil: Default::default(),
                bias: wgpu::DepthBiasState {
                    constant: 2,
                    slope_scale: 2.0,
                    clamp: 0.0,
                },
            }),
            multisample: Default::default(),
            fragment: None,
            multiview_mask: None,
            cache: None,
        });
        Ok(Self {
            device,
            queue,
            info,
            meshes,
            globals,
            instances,
            bind_group,
            shadow_bind_group,
            shadow_view,
            pipeline_layout,
            shader,
            shadow_pipeline,
            main_pipelines: Vec::new(),
            targets: None,
            staging: Vec::with_capacity(MAX_ITEMS),
        })
    }

    pub fn adapter_info(&self) -> &AdapterInfo {
        &self.info
    }

    fn main_pipeline(&mut self, samples: u32) -> usize {
        if let Some(k) = self.main_pipelines.iter().position(|(s, ..)| *s == samples) {
            return k;
        }
        let make = |translucent: bool| {
            self.device
                .create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some(if translucent { "ghost" } else { "opaque" }),
                    layout: Some(&self.pipeline_layout),
                    vertex: wgpu::VertexState {
                        module: &self.shader,
                        entry_point: Some("vs_main"),
                        compilation_options: Default::default(),
                        buffers: &vertex_layouts(),
                    },
                    primitive: wgpu::PrimitiveState {
                        cull_mode: if translucent {
                            Some(wgpu::Face::Back)
                        } else {
                            None
                        },
                        ..Default::default()
                    },
                    depth_stencil: Some(wgpu::DepthStencilState {
                        format: DEPTH_FORMAT,
                        depth_write_enabled: Some(!translucent),
                        depth_compare: Some(wgpu::CompareFunction::Less),
                        stencil: Default::default(),
                        bias: Default::default(),
                    }),
                    multisample: wgpu::MultisampleState {
                        count: samples,
                        ..Default::default()
                    },
                    fragment: Some(wgpu::FragmentState {
                        module: &self.shader,
                        entry_point: Some("fs_main"),
                        compilation_options: Default::default(),
                        targets: &[Some(wgpu::ColorTargetState {
                            format: COLOR_FORMAT,
                            blend: translucent.then_some(wgpu::BlendState::ALPHA_BLENDING),
                            write_mask: wgpu::ColorWrites::ALL,
                        })],
                    }),
                    multiview_mask: None,
                    cache: None,
                })
        };
        let (opaque, ghost) = (make(false), make(true));
        self.main_pipelines.push((samples, opaque, ghost));
        self.main_pipelines.len() - 1
    }

    fn targets(&mut self, width: u32, height: u32, samples: u32) -> &Targets {
        let fits = self
            .targets
            .as_ref()
            .is_some_and(|t| t.width == width && t.height == height && t.samples == samples);
        if !fits {
            let size = wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            };
            let texture = |label, format, samples, usage| {
                self.device.create_texture(&wgpu::TextureDescriptor {
                    label: Some(label),
                    size,
                    mip_level_count: 1,
                    sample_count: samples,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage,
                    view_formats: &[],
                })
            };
            let resolve = texture(
                "frame",
                COLOR_FORMAT,
                1,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            );
            let color_msaa = (samples > 1).then(|| {
                texture(
                    "frame msaa",
                    COLOR_FORMAT,
                    samples,
                    wgpu::TextureUsages::RENDER_ATTACHMENT,
                )
                .create_view(&Default::default())
            });
            let depth = texture(
                "depth",
                DEPTH_FORMAT,
                samples,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
            )
            .create_view(&Default::default());
            let padded_row = (width * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
                * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
            let readback = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size: u64::from(padded_row) * u64::from(height),
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            });
            let resolve_view = resolve.create_view(&Default::default());
            self.targets = Some(Targets {
                width,
                height,
                samples,
                color_msaa,
                resolve,
                resolve_view,
                depth,
                readback,
                padded_row,
            });
        }
        // Just set above when it did not fit.
        match &self.targets {
            Some(t) => t,
            None => unreachable!("targets are created above"),
        }
    }

    /// Renders the items from a view into a `width`×`height` image with `samples` MSAA.
    pub fn render(
        &mut self,
        items: &[Item],
        view: &View,
        width: u32,
        height: u32,
        samples: u32,
    ) -> Result<Image, RenderError> {
        if !(1..=8192).contains(&width) || !(1..=8192).contains(&height) {
            return Err(RenderError::Size(width, height));
        }
        if samples != 1 && samples != 4 {
            return Err(RenderError::Samples(samples));
        }
        if items.len() > MAX_ITEMS {
            return Err(RenderError::TooManyItems(items.len()));
        }
        // Opaque first, then translucent (the ghost) over them without writing depth.
        self.staging.clear();
        let (opaque, translucent): (Vec<&Item>, Vec<&Item>) =
            items.iter().partition(|i| i.material.color[3] >= 1.0);
        for item in opaque.iter().chain(&translucent) {
            let n = item.normal;
            self.staging.push(Instance {
                model: core::array::from_fn(|c| core::array::from_fn(|r| item.model[(r, c)])),
                normal: core::array::from_fn(|c| core::array::from_fn(|r| n[(r, c)])),
                color: item.material.color,
                material: [
                    item.material.specular,
                    item.material.shininess,
                    if item.material.grid { 1.0 } else { 0.0 },
                    0.0,
                ],
            });
        }
        let meshes: Vec<usize> = opaque.iter().chain(&translucent).map(|i| i.mesh).collect();
        let n_opaque = opaque.len();
        self.queue
            .write_buffer(&self.instances, 0, bytemuck::cast_slice(&self.staging));

        let aspect = f64::from(width) / f64::from(height);
        let light_dir = Vector3::new(0.45, 1.0, 0.35).normalize();
        let center = Point3::new(0.7, 0.3, 0.0);
        let light_view = Matrix4::look_at_rh(&(center + light_dir * 6.0), &center, &Vector3::y());
        let light_view_proj = orthographic(2.6, 2.6, 0.5, 12.0) * light_view;
        let globals = Globals {
            view_proj: matrix(&view.view_proj(aspect)),
            light_view_proj: matrix(&light_view_proj),
            light_dir: [
                light_dir.x as f32,
                light_dir.y as f32,
                light_dir.z as f32,
                1.0 / SHADOW_SIZE as f32,
            ],
            camera_pos: [view.eye.x as f32, view.eye.y as f32, view.eye.z as f32, 1.0],
            sky: [SKY[0] as f32, SKY[1] as f32, SKY[2] as f32, 1.0],
        };
        self.queue
            .write_buffer(&self.globals, 0, bytemuck::bytes_of(&globals));

        let pipeline = self.main_pipeline(samples);
        self.targets(width, height, samples);
        let Some(targets) = self.targets.as_ref() else {
            return Err(RenderError::Readback("no render target".into()));
        };
        let (_, opaque_pipeline, ghost_pipeline) = &self.main_pipelines[pipeline];
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        let stride = size_of::<Instance>() as u64;
        let draw = |pass: &mut wgpu::RenderPass<'_>, range: std::ops::Range<usize>| {
            for k in range {
                let mesh = &self.meshes[meshes[k]];
                pass.set_vertex_buffer(0, mesh.vertices.slice(..));
                pass.set_vertex_buffer(
                    1,
                    self.instances
                        .slice(k as u64 * stride..(k as u64 + 1) * stride),
                );
                pass.draw(0..mesh.count, 0..1);
            }
        };
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("shadow"),
                color_attachments: &[],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.shadow_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.shadow_pipeline);
            pass.set_bind_group(0, &self.shadow_bind_group, &[]);
            draw(&mut pass, 0..n_opaque);
        }
        {
            let (view_target, resolve_target) = match &targets.color_msaa {
                Some(msaa) => (msaa, Some(&targets.resolve_view)),
                None => (&targets.resolve_view, None),
            };
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("main"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: view_target,
                    depth_slice: None,
                    resolve_target,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: SKY[0],
                            g: SKY[1],
                            b: SKY[2],
                            a: 1.0,
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &targets.depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.set_pipeline(opaque_pipeline);
            draw(&mut pass, 0..n_opaque);
            pass.set_pipeline(ghost_pipeline);
            draw(&mut pass, n_opaque..meshes.len());
        }
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &targets.resolve,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &targets.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(targets.padded_row),
                    rows_per_image: Some(height),
                },
            },
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
        self.queue.submit([encoder.finish()]);

        let slice = targets.readback.slice(..);
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        rx.recv()
            .map_err(|e| RenderError::Readback(e.to_string()))?
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let mut rgba = Vec::with_capacity((width * height * 4) as usize);
        {
            let data = slice
                .get_mapped_range()
                .map_err(|e| RenderError::Readback(e.to_string()))?;
            for row in data.chunks_exact(targets.padded_row as usize) {
                rgba.extend_from_slice(&row[..(width * 4) as usize]);
            }
        }
        targets.readback.unmap();
        Ok(Image {
            width,
            height,
            rgba,
        })
    }
}

fn vertex_layouts() -> [Option<wgpu::VertexBufferLayout<'static>>; 2] {
    const VERTEX: [wgpu::VertexAttribute; 2] =
        wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
    const INSTANCE: [wgpu::VertexAttribute; 9] = wgpu::vertex_attr_array![
        2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4,
        6 => Float32x3, 7 => Float32x3, 8 => Float32x3,
        9 => Float32x4, 10 => Float32x4
    ];
    [
        Some(wgpu::VertexBufferLayout {
            array_stride: size_of::<Vertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &VERTEX,
        }),
        Some(wgpu::VertexBufferLayout {
            array_stride: size_of::<Instance>() as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes: &INSTANCE,
        }),
    ]
}
