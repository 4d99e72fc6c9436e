//! Outlines: a part drawn as its feature edges (`edges`), lines of a fixed width in pixels in
//! the item's colour, over whatever is behind them — over a camera's picture the overlays
//! then cover a thin line of the machine the picture shows instead of all of it.

use bytemuck::{Pod, Zeroable};
use collision::TriMesh;

use crate::edges::{CREASE_RAD, feature_edges};

/// The lines' width (pixels): seen at a glance on a 720-line picture, thin beside a part.
pub const WIDTH_PX: f32 = 2.0;

/// One corner of an edge's quad: the end it sits at, the other end (the line's direction on
/// the screen comes from both), and which side of the line it is pushed to.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(crate) struct EdgeVertex {
    position: [f32; 3],
    other: [f32; 3],
    side: f32,
}

/// Each feature edge of `mesh` as two triangles, widened on the screen by the vertex shader.
pub(crate) fn edge_vertices(mesh: &TriMesh) -> Vec<EdgeVertex> {
    let edges = feature_edges(mesh, CREASE_RAD);
    let mut out = Vec::with_capacity(edges.len() * 6);
    for [a, b] in edges {
        let (a, b) = (
            [a.x as f32, a.y as f32, a.z as f32],
            [b.x as f32, b.y as f32, b.z as f32],
        );
        let at = |position, other, side| EdgeVertex {
            position,
            other,
            side,
        };
        // a + n, a − n, b − n; a + n, b − n, b + n (n: the normal from a towards b's left;
        // b's own normal, towards a, is the opposite one).
        out.extend([
            at(a, b, 1.0),
            at(a, b, -1.0),
            at(b, a, 1.0),
            at(a, b, 1.0),
            at(b, a, 1.0),
            at(b, a, -1.0),
        ]);
    }
    out
}

const EDGE: [wgpu::VertexAttribute; 3] =
    wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 11 => Float32];

/// The outline pipeline for a target: the items' instances as the main pass has them, drawn
/// blended over what is there, tested against no depth.
pub(crate) fn pipeline(
    device: &wgpu::Device,
    (layout, shader): (&wgpu::PipelineLayout, &wgpu::ShaderModule),
    instance: wgpu::VertexBufferLayout<'static>,
    (format, samples, depth_format): (wgpu::TextureFormat, u32, wgpu::TextureFormat),
) -> wgpu::RenderPipeline {
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("outline"),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module: shader,
            entry_point: Some("vs_outline"),
            compilation_options: Default::default(),
            buffers: &[
                Some(wgpu::VertexBufferLayout {
                    array_stride: size_of::<EdgeVertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &EDGE,
                }),
                Some(instance),
            ],
        },
        primitive: wgpu::PrimitiveState::default(),
        depth_stencil: Some(crate::states::no_depth(depth_format)),
        multisample: crate::states::samples(samples),
        fragment: Some(wgpu::FragmentState {
            module: shader,
            entry_point: Some("fs_outline"),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format,
                blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    })
}
