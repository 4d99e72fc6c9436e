//! The wgpu renderer: one device for every frame, meshes uploaded once, a shadow pass and a 4×
//! MSAA main pass, resolved into any colour target — an offscreen texture read back to an
//! [`Image`], or a window's surface texture (the same pipelines, built per target format).

use std::num::NonZeroU64;

use bytemuck::{Pod, Zeroable};
use collision::TriMesh;
use nalgebra::{Matrix4, Point3, Vector3};
use wgpu::util::DeviceExt as _;

use crate::camera::{CameraView, orthographic};
use crate::content::{Item, MESH_NAMES, UNIT_CYLINDER};
use crate::floor_cache::FloorPlan;
use crate::pixels::Image;

/// The offscreen frame's format (a window's surface brings its own).
const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// How far behind its true depth a translucent overlay (the delayed or the predicted robot) is
/// tested against the solid robot. Where the machine agrees with the model the surfaces
/// coincide, and without this each pixel went to whichever rounded nearer: a patchwork of tint
/// that changed with a tenth of a millimetre. Overlays now show only where they stand out from
/// the solid robot by more than this, far below what the operator can see at the site's scale.
const OVERLAY_DEPTH_PUSH_M: f32 = 0.01;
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
    viewport: [f32; 4],
}

struct GpuMesh {
    vertices: wgpu::Buffer,
    count: u32,
    /// The mesh's box in its own frame (least and greatest corner).
    bounds: (Point3<f64>, Point3<f64>),
    /// Its feature edges' quads, for drawing it as an outline.
    edges: wgpu::Buffer,
    edge_count: u32,
}

/// The MSAA colour and depth attachments for one target size, format and sample count.
struct Attachments {
    key: (wgpu::TextureFormat, u32, u32, u32),
    color_msaa: Option<wgpu::TextureView>,
    depth: wgpu::TextureView,
}

/// The offscreen frame and the buffer it is read back through.
struct OffscreenFrame {
    width: u32,
    height: u32,
    resolve: wgpu::Texture,
    resolve_view: wgpu::TextureView,
}

/// Where the main pass resolves to: a view of a `width`×`height` texture of `format` (an
/// offscreen frame or a window's surface texture).
#[derive(Clone, Copy, Debug)]
pub struct ColorTarget<'a> {
    pub view: &'a wgpu::TextureView,
    pub format: wgpu::TextureFormat,
    pub width: u32,
    pub height: u32,
}

/// The main pass's pipelines for one target.
struct Pipelines {
    /// The work surface (gridded).
    floor: wgpu::RenderPipeline,
    opaque: wgpu::RenderPipeline,
    translucent: wgpu::RenderPipeline,
    outline: wgpu::RenderPipeline,
}

/// What the adapter is, for logs and for tests that expect a particular one.
pub use wgpu::AdapterInfo;

/// The renderer: device, pipelines and meshes, reused for every frame.
pub struct Renderer {
    adapter: wgpu::Adapter,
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
    /// (format, samples) and their pipelines, built on first use per target.
    main_pipelines: Vec<(wgpu::TextureFormat, u32, Pipelines)>,
    /// The few targets in use (a window and its close-up), newest last.
    attachments: Vec<Attachments>,
    offscreen: Option<OffscreenFrame>,
    /// Reused while frames keep their size.
    readback: Option<wgpu::Buffer>,
    /// Whether the shadow pass draws (off: the shadow map stays clear, everything is lit).
    shadows: bool,
    staging: Vec<Instance>,
    /// A camera's picture behind the scene, once one has been given.
    backdrop: Option<crate::backdrop::Backdrop>,
    /// The floor kept while a view stands still (off: drawn every frame).
    floor_cache: Option<crate::floor_cache::FloorCache>,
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

/// Where a view's image goes in a `width`×`height` target: all of it, or for a view of a given
/// aspect (a camera's picture) the largest centred rectangle of that aspect, as x, y, w, h.
pub fn image_area(aspect: Option<f64>, width: u32, height: u32) -> [u32; 4] {
    let Some(a) = aspect.filter(|a| a.is_finite() && *a > 0.0) else {
        return [0, 0, width, height];
    };
    let target = f64::from(width) / f64::from(height);
    if a > target {
        let h = ((f64::from(width) / a).round() as u32).clamp(1, height);
        [0, (height - h) / 2, width, h]
    } else {
        let w = ((f64::from(height) * a).round() as u32).clamp(1, width);
        [(width - w) / 2, 0, w, height]
    }
}

/// The instance's settings for `backends`, without a display (a window adds its own).
pub fn instance_descriptor(backends: wgpu::Backends) -> wgpu::InstanceDescriptor {
    wgpu::InstanceDescriptor {
        backends,
        // No validation layers by default, even in debug builds: they need a display server
        // here and report its absence as errors; WGPU_VALIDATION=1 turns them on.
        flags: wgpu::InstanceFlags::empty().with_env(),
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    }
}

fn adapter_options<'a, 'b>(
    surface: Option<&'a wgpu::Surface<'b>>,
) -> wgpu::RequestAdapterOptions<'a, 'b> {
    wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        force_fallback_adapter: false,
        compatible_surface: surface,
        apply_limit_buckets: false,
    }
}

/// Every mesh in [`MESH_NAMES`]' order and the unit cylinder after them, as vertex buffers.
fn upload_meshes(
    device: &wgpu::Device,
    mesh: impl Fn(&str) -> Option<TriMesh>,
) -> Result<Vec<GpuMesh>, RenderError> {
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
        let edges = crate::outline::edge_vertices(&m);
        let buffer = |contents: &[u8]| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(name),
                // wgpu refuses an empty buffer: a mesh without edges keeps one zeroed corner.
                contents: if contents.is_empty() {
                    &[0; 28]
                } else {
                    contents
                },
                usage: wgpu::BufferUsages::VERTEX,
            })
        };
        meshes.push(GpuMesh {
            vertices: buffer(bytemuck::cast_slice(&verts)),
            count: verts.len() as u32,
            bounds: m.bounds(),
            edges: buffer(bytemuck::cast_slice(&edges)),
            edge_count: edges.len() as u32,
        });
    }
    Ok(meshes)
}

/// The shadow map's depth texture (as the view the passes use) and its comparison sampler.
fn shadow_map(device: &wgpu::Device) -> (wgpu::TextureView, wgpu::Sampler) {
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
    (shadow_view, shadow_sampler)
}

/// The main pass's bindings (globals, shadow map, sampler) and the shadow pass's (globals).
struct Bindings {
    layout: wgpu::BindGroupLayout,
    bind_group: wgpu::BindGroup,
    shadow_layout: wgpu::BindGroupLayout,
    shadow_bind_group: wgpu::BindGroup,
}

impl Bindings {
    fn new(
        device: &wgpu::Device,
        globals: &wgpu::Buffer,
        shadow_view: &wgpu::TextureView,
        shadow_sampler: &wgpu::Sampler,
    ) -> Self {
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
                    resource: wgpu::BindingResource::TextureView(shadow_view),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::Sampler(shadow_sampler),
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
        Self {
            layout,
            bind_group,
            shadow_layout,
            shadow_bind_group,
        }
    }
}

/// The shadow pass: depth only, from the light, biased against acne.
fn shadow_pipeline(
    device: &wgpu::Device,
    shader: &wgpu::ShaderModule,
    shadow_layout: &wgpu::BindGroupLayout,
) -> wgpu::RenderPipeline {
    let shadow_pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("shadow"),
        bind_group_layouts: &[Some(shadow_layout)],
        immediate_size: 0,
    });
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("shadow"),
        layout: Some(&shadow_pipeline_layout),
        vertex: wgpu::VertexState {
            module: shader,
            entry_point: Some("vs_shadow"),
            compilation_options: Default::default(),
            buffers: &vertex_layouts(),
        },
        // Closed meshes: the faces turned to the light are the nearest to it.
        primitive: wgpu::PrimitiveState {
            cull_mode: Some(wgpu::Face::Back),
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
    })
}

/// The adapter a renderer without a window opens: Vulkan first (a GPU, or lavapipe), GL only
/// where no Vulkan adapter exists; `WGPU_BACKEND` names one instead.
fn find_adapter() -> Result<wgpu::Adapter, RenderError> {
    let backends = match wgpu::Backends::from_env() {
        Some(b) => vec![b],
        None => vec![wgpu::Backends::VULKAN, wgpu::Backends::GL],
    };
    let mut last_error = String::from("no backend tried");
    for backends in backends {
        let instance = wgpu::Instance::new(instance_descriptor(backends));
        match pollster::block_on(instance.request_adapter(&adapter_options(None))) {
            Ok(adapter) => return Ok(adapter),
            Err(e) => last_error = e.to_string(),
        }
    }
    Err(RenderError::NoAdapter(last_error))
}

/// The name of the adapter a renderer would open, or why there is none: asked once before
/// starting what renders, so that a machine without graphics runs on without it.
pub fn graphics_adapter() -> Result<String, RenderError> {
    find_adapter().map(|a| a.get_info().name)
}

fn matrix(m: &Matrix4<f64>) -> [[f32; 4]; 4] {
    // Column-major, as WGSL's mat4x4 expects.
    core::array::from_fn(|c| core::array::from_fn(|r| m[(r, c)] as f32))
}

impl Renderer {
    /// Opens a device (any adapter: a GPU, or lavapipe in software) and uploads the meshes,
    /// looked up by the names in [`MESH_NAMES`].
    pub fn new(mesh: impl Fn(&str) -> Option<TriMesh>) -> Result<Self, RenderError> {
        Self::open(&find_adapter()?, mesh)
    }

    /// Opens a device that can present to `surface` (made from `instance`, which a window
    /// creates with its display), for drawing into the surface's textures with [`Self::encode`].
    pub fn for_surface(
        mesh: impl Fn(&str) -> Option<TriMesh>,
        instance: &wgpu::Instance,
        surface: &wgpu::Surface<'_>,
    ) -> Result<Self, RenderError> {
        let adapter = pollster::block_on(instance.request_adapter(&adapter_options(Some(surface))))
            .map_err(|e| RenderError::NoAdapter(e.to_string()))?;
        Self::open(&adapter, mesh)
    }

    fn open(
        adapter: &wgpu::Adapter,
        mesh: impl Fn(&str) -> Option<TriMesh>,
    ) -> Result<Self, RenderError> {
        let info = adapter.get_info();
        let (device, queue) =
            pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
                label: Some("vcr"),
                required_features: wgpu::Features::empty(),
                required_limits:
                    wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
                ..Default::default()
            }))?;
        let meshes = upload_meshes(&device, mesh)?;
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
        let (shadow_view, shadow_sampler) = shadow_map(&device);
        let b = Bindings::new(&device, &globals, &shadow_view, &shadow_sampler);
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("vcr shader"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shader.wgsl").into()),
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("main"),
            bind_group_layouts: &[Some(&b.layout)],
            immediate_size: 0,
        });
        let shadow_pipeline = shadow_pipeline(&device, &shader, &b.shadow_layout);
        let floor_cache = Some(crate::floor_cache::FloorCache::default());
        Ok(Self {
            adapter: adapter.clone(),
            device,
            queue,
            info,
            meshes,
            globals,
            instances,
            bind_group: b.bind_group,
            shadow_bind_group: b.shadow_bind_group,
            shadow_view,
            pipeline_layout,
            shader,
            shadow_pipeline,
            main_pipelines: Vec::new(),
            attachments: Vec::new(),
            offscreen: None,
            readback: None,
            shadows: true,
            staging: Vec::with_capacity(MAX_ITEMS),
            backdrop: None,
            floor_cache,
        })
    }

    /// Draws this RGB picture (rows top to bottom) behind the scene of every view that asks for
    /// it, over the view's image area: a camera's video under the robot.
    pub fn set_backdrop(&mut self, rgb: &[u8], width: u32, height: u32) -> Result<(), RenderError> {
        check_size(width, height)?;
        if rgb.len() != (width * height * 3) as usize {
            return Err(RenderError::Readback(format!(
                "a backdrop of {} bytes is not {width}×{height} RGB",
                rgb.len()
            )));
        }
        let device = self.device.clone();
        let b = self
            .backdrop
            .get_or_insert_with(|| crate::backdrop::Backdrop::new(&device, width, height));
        b.upload(&self.device, &self.queue, rgb, width, height);
        Ok(())
    }

    /// Draws the sky behind the scene again.
    pub fn clear_backdrop(&mut self) {
        if let Some(b) = &mut self.backdrop {
            b.shown = false;
        }
    }

    pub fn adapter_info(&self) -> &AdapterInfo {
        &self.info
    }

    /// The device, for a window's own drawing (its HUD) on the same queue.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// Turns the shadow pass on or off (off saves a depth pass of every opaque part, which
    /// software rendering feels).
    pub fn set_shadows(&mut self, on: bool) {
        self.shadows = on;
    }

    /// Turns keeping the floor between frames of a still view on (the default) or off (it is
    /// then drawn in full every frame: the pictures are the same, only slower).
    pub fn set_floor_cache(&mut self, on: bool) {
        self.floor_cache = match self.floor_cache.take() {
            Some(cache) if on => Some(cache),
            _ if on => Some(crate::floor_cache::FloorCache::default()),
            _ => None,
        };
    }

    /// The adapter, for what a surface on it supports.
    pub fn adapter(&self) -> &wgpu::Adapter {
        &self.adapter
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    fn main_pipeline(&mut self, format: wgpu::TextureFormat, samples: u32) -> usize {
        if let Some(k) = self
            .main_pipelines
            .iter()
            .position(|(f, s, ..)| *f == format && *s == samples)
        {
            return k;
        }
        let make = |translucent: bool, fragment: &str| {
            self.device
                .create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some(fragment),
                    layout: Some(&self.pipeline_layout),
                    vertex: wgpu::VertexState {
                        module: &self.shader,
                        entry_point: Some("vs_main"),
                        compilation_options: Default::default(),
                        buffers: &vertex_layouts(),
                    },
                    primitive: wgpu::PrimitiveState {
                        // The meshes are closed and face outwards (the generated ones are
                        // built so, loaded ones are checked so): a back face is always behind
                        // a front one. Culled, the robot costs a third less in software
                        // rendering, and pictures differ by a few edge pixels.
                        cull_mode: Some(wgpu::Face::Back),
                        ..Default::default()
                    },
                    // Less-or-equal: the floor shaded again where shadows fall passes over the
                    // same floor's depth restored from the kept one.
                    depth_stencil: Some(crate::states::depth_state(
                        DEPTH_FORMAT,
                        !translucent,
                        wgpu::CompareFunction::LessEqual,
                    )),
                    multisample: crate::states::samples(samples),
                    fragment: Some(wgpu::FragmentState {
                        module: &self.shader,
                        entry_point: Some(fragment),
                        compilation_options: Default::default(),
                        targets: &[Some(wgpu::ColorTargetState {
                            format,
                            blend: translucent.then_some(wgpu::BlendState::ALPHA_BLENDING),
                            write_mask: wgpu::ColorWrites::ALL,
                        })],
                    }),
                    multiview_mask: None,
                    cache: None,
                })
        };
        let outline = crate::outline::pipeline(
            &self.device,
            (&self.pipeline_layout, &self.shader),
            instance_layout(),
            (format, samples, DEPTH_FORMAT),
        );
        let pipelines = Pipelines {
            floor: make(false, "fs_floor"),
            opaque: make(false, "fs_main"),
            translucent: make(true, "fs_ghost"),
            outline,
        };
        self.main_pipelines.push((format, samples, pipelines));
        self.main_pipelines.len() - 1
    }

    fn texture(
        &self,
        label: &str,
        (width, height): (u32, u32),
        format: wgpu::TextureFormat,
        samples: u32,
        usage: wgpu::TextureUsages,
    ) -> wgpu::Texture {
        self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: samples,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage,
            view_formats: &[],
        })
    }

    /// The attachments for a target, made unless they exist; at most four are kept.
    fn ensure_attachments(
        &mut self,
        format: wgpu::TextureFormat,
        w: u32,
        h: u32,
        samples: u32,
    ) -> usize {
        let key = (format, w, h, samples);
        if let Some(k) = self.attachments.iter().position(|a| a.key == key) {
            return k;
        }
        if self.attachments.len() == 4 {
            self.attachments.remove(0);
        }
        let color_msaa = (samples > 1).then(|| {
            self.texture(
                "frame msaa",
                (w, h),
                format,
                samples,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
            )
            .create_view(&Default::default())
        });
        let depth = self
            .texture(
                "depth",
                (w, h),
                DEPTH_FORMAT,
                samples,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_DST,
            )
            .create_view(&Default::default());
        self.attachments.push(Attachments {
            key,
            color_msaa,
            depth,
        });
        self.attachments.len() - 1
    }

    fn ensure_offscreen(&mut self, width: u32, height: u32) {
        if self
            .offscreen
            .as_ref()
            .is_some_and(|o| o.width == width && o.height == height)
        {
            return;
        }
        let resolve = self.texture(
            "frame",
            (width, height),
            COLOR_FORMAT,
            1,
            wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::COPY_DST,
        );
        let resolve_view = resolve.create_view(&Default::default());
        self.offscreen = Some(OffscreenFrame {
            width,
            height,
            resolve,
            resolve_view,
        });
    }

    /// Renders the items from a view into a `width`×`height` image with `samples` MSAA.
    pub fn render(
        &mut self,
        items: &[Item],
        view: &CameraView,
        width: u32,
        height: u32,
        samples: u32,
    ) -> Result<Image, RenderError> {
        check_size(width, height)?;
        self.ensure_offscreen(width, height);
        let Some(off) = self.offscreen.take() else {
            return Err(RenderError::Readback("no render target".into()));
        };
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        let target = ColorTarget {
            view: &off.resolve_view,
            format: COLOR_FORMAT,
            width,
            height,
        };
        let encoded = self.encode(&mut encoder, items, view, target, samples);
        let image = encoded.and_then(|()| {
            self.queue.submit([encoder.finish()]);
            self.read_back(&off.resolve)
        });
        self.offscreen = Some(off);
        image
    }

    /// Records the shadow and main passes drawing the items from a view into `target`, for
    /// the caller to submit (a window adds its HUD to the same encoder first).
    pub fn encode(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        items: &[Item],
        view: &CameraView,
        target: ColorTarget<'_>,
        samples: u32,
    ) -> Result<(), RenderError> {
        let ColorTarget {
            view: color,
            format,
            width,
            height,
        } = target;
        check_size(width, height)?;
        if samples != 1 && samples != 4 {
            return Err(RenderError::Samples(samples));
        }
        if items.len() > MAX_ITEMS {
            return Err(RenderError::TooManyItems(items.len()));
        }
        let (meshes, [n_floor, n_opaque, n_shaded]) = self.stage(items);
        let viewport = image_area(view.aspect, width, height);
        let globals = self.globals(view, [viewport[2], viewport[3]]);
        self.queue
            .write_buffer(&self.globals, 0, bytemuck::bytes_of(&globals));
        let backdrop = self.backdrop.as_ref().is_some_and(|b| b.shown) && view.backdrop;
        let floor = (samples == 1 && !backdrop)
            .then(|| {
                let target = (color, format, [width, height]);
                self.floor_plan((&meshes[..n_opaque], n_floor), &globals, target, viewport)
            })
            .flatten();

        let pipeline = self.main_pipeline(format, samples);
        // The kept floor is drawn under an empty shadow map (cleared of the last frame's):
        // the floor casts no shadow, as nothing stands under it and its own top is its
        // nearest surface to the light (cast, it would fill the whole map every frame).
        if let Some((FloorPlan::Build(entry), _)) = floor {
            self.shadow_pass(encoder, &meshes, 0..0);
            self.floor_pass(encoder, (pipeline, entry), &meshes, viewport);
        }
        self.shadow_pass(encoder, &meshes, n_floor..n_opaque);
        let attachments = self.ensure_attachments(format, width, height, samples);
        let attachments = &self.attachments[attachments];
        let restored = match (floor, &self.floor_cache) {
            (Some((FloorPlan::Build(entry) | FloorPlan::Restore(entry), _)), Some(cache)) => {
                cache.restore(
                    encoder,
                    entry,
                    (color.texture(), attachments.depth.texture()),
                );
                true
            }
            _ => false,
        };
        let (view_target, resolve_target) = match &attachments.color_msaa {
            Some(msaa) => (msaa, Some(color)),
            None => (color, None),
        };
        let mut pass = begin_main_pass(
            encoder,
            (view_target, resolve_target),
            (&attachments.depth, false),
            restored,
        );
        let [x, y, w, h] = viewport.map(|v| v as f32);
        pass.set_viewport(x, y, w, h, 0.0, 1.0);
        if let Some(b) = self.backdrop.as_mut().filter(|_| backdrop) {
            b.draw(&self.device, &mut pass, format, samples, DEPTH_FORMAT);
        }
        let pipelines = &self.main_pipelines[pipeline].2;
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.set_pipeline(&pipelines.floor);
        match floor {
            // Kept: shaded again only where shadows may fall.
            Some((_, Some([rx, ry, rw, rh]))) if restored => {
                pass.set_scissor_rect(rx, ry, rw, rh);
                self.draw_items(&mut pass, &meshes, 0..n_floor, false);
                pass.set_scissor_rect(0, 0, width, height);
            }
            Some(_) if restored => {}
            _ => self.draw_items(&mut pass, &meshes, 0..n_floor, false),
        }
        pass.set_pipeline(&pipelines.opaque);
        self.draw_items(&mut pass, &meshes, n_floor..n_opaque, false);
        pass.set_pipeline(&pipelines.translucent);
        self.draw_items(&mut pass, &meshes, n_opaque..n_shaded, false);
        pass.set_pipeline(&pipelines.outline);
        self.draw_items(&mut pass, &meshes, n_shaded..meshes.len(), true);
        Ok(())
    }

    /// Draws the staged items `range` (of meshes `meshes`) into `pass`, shaded or as edges.
    fn draw_items(
        &self,
        pass: &mut wgpu::RenderPass<'_>,
        meshes: &[usize],
        range: std::ops::Range<usize>,
        edges: bool,
    ) {
        let stride = size_of::<Instance>() as u64;
        for k in range {
            let mesh = &self.meshes[meshes[k]];
            let (buffer, count) = if edges {
                (&mesh.edges, mesh.edge_count)
            } else {
                (&mesh.vertices, mesh.count)
            };
            if count == 0 {
                continue;
            }
            pass.set_vertex_buffer(0, buffer.slice(..));
            pass.set_vertex_buffer(
                1,
                self.instances
                    .slice(k as u64 * stride..(k as u64 + 1) * stride),
            );
            pass.draw(0..count, 0..1);
        }
    }

    /// The shadow map drawn anew from the staged items `range` (none while shadows are off).
    fn shadow_pass(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        meshes: &[usize],
        range: std::ops::Range<usize>,
    ) {
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("shadow"),
            color_attachments: &[],
            depth_stencil_attachment: Some(depth_attachment(&self.shadow_view, false, true)),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.shadow_pipeline);
        pass.set_bind_group(0, &self.shadow_bind_group, &[]);
        if self.shadows {
            self.draw_items(&mut pass, meshes, range, false);
        }
    }

    /// The floor (the first staged item) alone into the kept floor `entry`, with no shadow on
    /// it.
    fn floor_pass(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        (pipeline, entry): (usize, usize),
        meshes: &[usize],
        viewport: [u32; 4],
    ) {
        let Some(cache) = &self.floor_cache else {
            return;
        };
        let (color, depth) = cache.targets(entry);
        let mut pass = begin_main_pass(encoder, (&color, None), (&depth, true), false);
        let [x, y, w, h] = viewport.map(|v| v as f32);
        pass.set_viewport(x, y, w, h, 0.0, 1.0);
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.set_pipeline(&self.main_pipelines[pipeline].2.floor);
        self.draw_items(&mut pass, meshes, 0..1, false);
    }

    /// Whether this frame keeps, restores or draws the floor (where the staged opaque items,
    /// `meshes`, begin with exactly one gridded one), with the rectangle where the others'
    /// shadows fall on it.
    fn floor_plan(
        &mut self,
        (meshes, n_floor): (&[usize], usize),
        globals: &Globals,
        (color, format, size): (&wgpu::TextureView, wgpu::TextureFormat, [u32; 2]),
        viewport: [u32; 4],
    ) -> Option<(FloorPlan, Option<[u32; 4]>)> {
        // The floor is kept only for targets it can be copied into.
        let copyable = color
            .texture()
            .usage()
            .contains(wgpu::TextureUsages::COPY_DST);
        if n_floor != 1 || !copyable {
            return None;
        }
        let texture_format = color.texture().format();
        let k = 0;
        let mut bytes = bytemuck::bytes_of(globals).to_vec();
        bytes.extend_from_slice(bytemuck::bytes_of(&self.staging[k]));
        bytes.push(u8::from(self.shadows));
        let key = crate::floor_cache::FloorKey {
            texture_format,
            format,
            size,
            viewport,
            bytes,
        };
        let plan = self
            .floor_cache
            .as_mut()?
            .plan(&self.device, key, DEPTH_FORMAT);
        if plan == FloorPlan::Draw {
            return Some((plan, None));
        }
        let world = |j: usize| -> [Point3<f64>; 8] {
            let model: Matrix4<f64> = nalgebra::convert(Matrix4::from(self.staging[j].model));
            let (lo, hi) = self.meshes[meshes[j]].bounds;
            core::array::from_fn(|c| {
                let pick = |bit: usize, a: f64, b: f64| if c & bit == 0 { a } else { b };
                model.transform_point(&Point3::new(
                    pick(1, lo.x, hi.x),
                    pick(2, lo.y, hi.y),
                    pick(4, lo.z, hi.z),
                ))
            })
        };
        let floor = world(k);
        let floor_y = floor
            .iter()
            .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], p| {
                [lo.min(p.y), hi.max(p.y)]
            });
        let casters: Vec<[Point3<f64>; 8]> = if self.shadows {
            (0..meshes.len()).filter(|&j| j != k).map(world).collect()
        } else {
            Vec::new()
        };
        let view_proj: Matrix4<f64> = nalgebra::convert(Matrix4::from(globals.view_proj));
        let light = Vector3::new(
            globals.light_dir[0],
            globals.light_dir[1],
            globals.light_dir[2],
        );
        let rect = crate::floor_cache::shadow_rect(
            &view_proj,
            &nalgebra::convert(light),
            &casters,
            [floor_y[1], floor_y[0]],
            viewport,
        );

        Some((plan, rect))
    }

    /// Uploads the items' instances, the gridded floor first, the other opaque ones, then
    /// translucent (the ghost, drawn over them without writing depth), then outlines; returns
    /// each one's mesh in that order, and where the other opaque, the translucent and the
    /// outlines begin.
    fn stage(&mut self, items: &[Item]) -> (Vec<usize>, [usize; 3]) {
        self.staging.clear();
        let (outlines, shaded): (Vec<&Item>, Vec<&Item>) = items.iter().partition(|i| i.outline);
        let (opaque, translucent): (Vec<&Item>, Vec<&Item>) = shaded
            .into_iter()
            .partition(|i| !i.material.is_translucent());
        let (floor, opaque): (Vec<&Item>, Vec<&Item>) =
            opaque.into_iter().partition(|i| i.material.grid);
        let ends = [
            floor.len(),
            floor.len() + opaque.len(),
            floor.len() + opaque.len() + translucent.len(),
        ];
        let order: Vec<&Item> = floor
            .into_iter()
            .chain(opaque)
            .chain(translucent)
            .chain(outlines)
            .collect();
        for item in &order {
            let n = item.normal;
            self.staging.push(Instance {
                model: core::array::from_fn(|c| core::array::from_fn(|r| item.model[(r, c)])),
                normal: core::array::from_fn(|c| core::array::from_fn(|r| n[(r, c)])),
                color: item.material.color,
                material: [
                    item.material.specular,
                    item.material.shininess,
                    if item.material.grid { 1.0 } else { 0.0 },
                    if item.material.is_translucent() && !item.outline {
                        OVERLAY_DEPTH_PUSH_M
                    } else {
                        0.0
                    },
                ],
            });
        }
        self.queue
            .write_buffer(&self.instances, 0, bytemuck::cast_slice(&self.staging));
        (order.iter().map(|i| i.mesh).collect(), ends)
    }

    /// The view's matrices and light for a viewport of `size_px`.
    fn globals(&self, view: &CameraView, size_px: [u32; 2]) -> Globals {
        let aspect = f64::from(size_px[0]) / f64::from(size_px[1]);
        let light_dir = Vector3::new(0.45, 1.0, 0.35).normalize();
        let center = Point3::new(0.7, 0.3, 0.0);
        let light_view = Matrix4::look_at_rh(&(center + light_dir * 6.0), &center, &Vector3::y());
        let light_view_proj = orthographic(2.6, 2.6, 0.5, 12.0) * light_view;
        Globals {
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
            viewport: [
                size_px[0] as f32,
                size_px[1] as f32,
                crate::outline::WIDTH_PX,
                0.0,
            ],
        }
    }

    /// Reads an 8-bit RGBA or BGRA texture made with `COPY_SRC` (an offscreen frame, or a
    /// window's surface texture before it is presented) back as an RGBA [`Image`].
    pub fn read_back(&mut self, texture: &wgpu::Texture) -> Result<Image, RenderError> {
        let (width, height) = (texture.width(), texture.height());
        let bgra = match texture.format() {
            wgpu::TextureFormat::Rgba8Unorm | wgpu::TextureFormat::Rgba8UnormSrgb => false,
            wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb => true,
            other => {
                return Err(RenderError::Readback(format!(
                    "cannot read a {other:?} texture back"
                )));
            }
        };
        let padded_row = (width * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
            * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let size = u64::from(padded_row) * u64::from(height);
        let readback = match self.readback.take() {
            Some(b) if b.size() == size => b,
            _ => self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size,
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            }),
        };
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded_row),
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
        let slice = readback.slice(..);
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
            for row in data.chunks_exact(padded_row as usize) {
                rgba.extend_from_slice(&row[..(width * 4) as usize]);
            }
        }
        readback.unmap();
        self.readback = Some(readback);
        if bgra {
            for px in rgba.chunks_exact_mut(4) {
                px.swap(0, 2);
            }
        }
        Ok(Image {
            width,
            height,
            rgba,
        })
    }
}

fn check_size(width: u32, height: u32) -> Result<(), RenderError> {
    if (1..=8192).contains(&width) && (1..=8192).contains(&height) {
        Ok(())
    } else {
        Err(RenderError::Size(width, height))
    }
}

fn vertex_layouts() -> [Option<wgpu::VertexBufferLayout<'static>>; 2] {
    const VERTEX: [wgpu::VertexAttribute; 2] =
        wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
    [
        Some(wgpu::VertexBufferLayout {
            array_stride: size_of::<Vertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &VERTEX,
        }),
        Some(instance_layout()),
    ]
}

/// Each item's instance: its model and normal matrices, colour and material.
fn instance_layout() -> wgpu::VertexBufferLayout<'static> {
    const INSTANCE: [wgpu::VertexAttribute; 9] = wgpu::vertex_attr_array![
        2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4,
        6 => Float32x3, 7 => Float32x3, 8 => Float32x3,
        9 => Float32x4, 10 => Float32x4
    ];
    wgpu::VertexBufferLayout {
        array_stride: size_of::<Instance>() as u64,
        step_mode: wgpu::VertexStepMode::Instance,
        attributes: &INSTANCE,
    }
}

fn sky_color() -> wgpu::Color {
    wgpu::Color {
        r: SKY[0],
        g: SKY[1],
        b: SKY[2],
        a: 1.0,
    }
}

/// A pass's depth attachment: cleared to the far plane or, where `load`, as it was; kept after
/// the pass where `store`.
fn depth_attachment(
    view: &wgpu::TextureView,
    load: bool,
    store: bool,
) -> wgpu::RenderPassDepthStencilAttachment<'_> {
    wgpu::RenderPassDepthStencilAttachment {
        view,
        depth_ops: Some(wgpu::Operations {
            load: if load {
                wgpu::LoadOp::Load
            } else {
                wgpu::LoadOp::Clear(1.0)
            },
            store: if store {
                wgpu::StoreOp::Store
            } else {
                wgpu::StoreOp::Discard
            },
        }),
        stencil_ops: None,
    }
}

/// The main pass (or the kept floor's): the sky cleared and a fresh depth buffer, or where
/// `restored` what the kept floor's copy left in them; the depth kept after it where the
/// depth's flag says; the picture resolved into the second target where the first is
/// multisampled.
fn begin_main_pass<'e>(
    encoder: &'e mut wgpu::CommandEncoder,
    (view_target, resolve_target): (&wgpu::TextureView, Option<&wgpu::TextureView>),
    (depth, keep_depth): (&wgpu::TextureView, bool),
    restored: bool,
) -> wgpu::RenderPass<'e> {
    encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
        label: Some("main"),
        color_attachments: &[Some(wgpu::RenderPassColorAttachment {
            view: view_target,
            depth_slice: None,
            resolve_target,
            ops: wgpu::Operations {
                load: if restored {
                    wgpu::LoadOp::Load
                } else {
                    wgpu::LoadOp::Clear(sky_color())
                },
                store: wgpu::StoreOp::Store,
            },
        })],
        depth_stencil_attachment: Some(depth_attachment(depth, restored, keep_depth)),
        timestamp_writes: None,
        occlusion_query_set: None,
        multiview_mask: None,
    })
}
