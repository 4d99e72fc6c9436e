//! Pipeline states the renderer's pipelines share.

/// A pipeline's depth test: `compare`, writing depth where `write`.
pub(crate) fn depth_state(
    format: wgpu::TextureFormat,
    write: bool,
    compare: wgpu::CompareFunction,
) -> wgpu::DepthStencilState {
    wgpu::DepthStencilState {
        format,
        depth_write_enabled: Some(write),
        depth_compare: Some(compare),
        stencil: Default::default(),
        bias: Default::default(),
    }
}

/// For what is drawn over (or under) everything: it neither tests nor writes depth.
pub(crate) fn no_depth(format: wgpu::TextureFormat) -> wgpu::DepthStencilState {
    depth_state(format, false, wgpu::CompareFunction::Always)
}

/// `count` samples a pixel, every one covered.
pub(crate) fn samples(count: u32) -> wgpu::MultisampleState {
    wgpu::MultisampleState {
        count,
        ..Default::default()
    }
}
