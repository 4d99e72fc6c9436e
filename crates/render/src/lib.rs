//! The wgpu headless renderer: the virtual robot drawn solid and, on request, the delayed real
//! robot as a translucent ghost (the predictive display), with bricks and the work surface.
//! No window, no display: frames are rendered offscreen and read back as images.

mod backdrop;
pub mod camera;
pub mod content;
pub mod edges;
mod floor_cache;
pub mod gpu;
mod outline;
pub mod pixels;
mod states;
pub mod ui;

pub use camera::CameraName;
pub use gpu::{
    ColorTarget, RenderError, Renderer, graphics_adapter, image_area, instance_descriptor,
};
pub use pixels::{Image, PngError};
pub use wgpu;
pub use wgpu::DeviceType;

use kinematics::{JointAngles, Robot};
use nalgebra::{Isometry3, Point3};

/// One frame of the predictive display.
#[derive(Clone, Debug)]
pub struct FrameSpec {
    pub width: u32,
    pub height: u32,
    /// 4 for the anti-aliased frame, 1 for none.
    pub msaa_samples: u32,
    pub camera: CameraName,
    /// The virtual (predicted) robot, drawn solid.
    pub joints_rad: JointAngles,
    pub opening_rad: f64,
    /// The delayed real robot, drawn as a ghost.
    pub ghost: Option<(JointAngles, f64)>,
    /// Brick frames (origin at the centre of the bottom face).
    pub bricks: Vec<Isometry3<f64>>,
}

/// Renders a frame of the robot, its ghost and the bricks.
pub fn render_frame(
    renderer: &mut Renderer,
    robot: &Robot,
    spec: &FrameSpec,
) -> Result<Image, RenderError> {
    let mut items = Vec::with_capacity(64);
    content::world_items(&spec.bricks, &mut items);
    content::robot_items(robot, &spec.joints_rad, spec.opening_rad, false, &mut items);
    if let Some((ghost, opening)) = &spec.ghost {
        content::robot_items(robot, ghost, *opening, true, &mut items);
    }
    let gripper: Point3<f64> = robot
        .frames(&spec.joints_rad, spec.opening_rad)
        .base_from_fixed_plate
        .translation
        .vector
        .into();
    let view = spec.camera.view(gripper);
    renderer.render(&items, &view, spec.width, spec.height, spec.msaa_samples)
}
