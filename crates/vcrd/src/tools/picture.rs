//! `vcrd render`: one frame of the predictive display to a PNG.

use anyhow::Context as _;
use nalgebra::{Isometry3, Vector3};
use render::{FrameSpec, Renderer};

use super::load_robot;
use crate::args::RenderArgs;
use assets::Meshes;

pub fn run(args: &RenderArgs) -> anyhow::Result<String> {
    let robot = load_robot(&args.robot)?;
    let meshes = Meshes::load(args.meshes.as_deref())?;
    let to_rad = |v: f64| args.pose.rad(v);
    let opening = args.pose.opening_rad(&robot);
    let spec = FrameSpec {
        width: args.width,
        height: args.height,
        msaa_samples: args.msaa,
        camera: args.camera,
        joints_rad: args.pose.joints_rad(),
        opening_rad: opening,
        ghost: args.ghost_joints.map(|g| {
            (
                g.map(to_rad),
                args.ghost_opening.map(to_rad).unwrap_or(opening),
            )
        }),
        bricks: args
            .bricks
            .iter()
            .map(|[x, y, z, yaw]| {
                Isometry3::new(Vector3::new(*x, *y, *z), Vector3::y() * to_rad(*yaw))
            })
            .collect(),
    };
    let mut renderer = Renderer::new(|n| meshes.get(n).cloned())?;
    let image = render::render_frame(&mut renderer, &robot, &spec)?;
    let png = image.to_png()?;
    std::fs::write(&args.out, png).with_context(|| format!("writing {}", args.out.display()))?;
    let info = renderer.adapter_info();
    Ok(format!(
        "wrote {} ({}×{}, {} on {:?})",
        args.out.display(),
        spec.width,
        spec.height,
        info.name,
        info.backend
    ))
}
