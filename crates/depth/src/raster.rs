//! A depth image rendered from a pose of the site: the robot's parts and the bricks as
//! triangles through a z-buffer, over the work surface's plane (y = 0) intersected per pixel,
//! which stretches behind the sensor where a triangle would not project. What the simulated
//! sensor sees, and what the registration expects the robot to hide.

use collision::mesh::TriMesh;
use collision::scene::base_from_brick;
use nalgebra::{Isometry3, Point3, Vector2, Vector3};
use optics::camera::Intrinsics;
use optics::overlay::{Triangle, cross, project_all, span};

use crate::BrickPose;
use crate::sensor::DepthSensor;

/// Depths (z along the optical axis, m) of the nearest triangle at each pixel's centre, NaN
/// where none is; `depth` is the image's size, and a triangle behind what is already there is
/// hidden by it.
pub fn rasterize(i: &Intrinsics, triangles: &[Triangle], depth: &mut [f32]) {
    let w = i.width_px;
    let h = i.height_px;
    for t in triangles {
        let Some(p) = project_all(i, t) else { continue };
        let area = cross(&(p[1] - p[0]), &(p[2] - p[0]));
        if area.abs() < 1e-12 {
            continue;
        }
        let inv_z = [1.0 / t[0].z, 1.0 / t[1].z, 1.0 / t[2].z];
        let (x0, x1) = span(p.iter().map(|q| q.x), w);
        let (y0, y1) = span(p.iter().map(|q| q.y), h);
        for y in y0..y1 {
            for x in x0..x1 {
                let c = Vector2::new(f64::from(x) + 0.5, f64::from(y) + 0.5);
                // Barycentric weights; 1/z is linear on the image for a planar triangle.
                let b0 = cross(&(p[1] - c), &(p[2] - c)) / area;
                let b1 = cross(&(p[2] - c), &(p[0] - c)) / area;
                let b2 = 1.0 - b0 - b1;
                if b0 < 0.0 || b1 < 0.0 || b2 < 0.0 {
                    continue;
                }
                let z = 1.0 / (b0 * inv_z[0] + b1 * inv_z[1] + b2 * inv_z[2]);
                let slot = &mut depth[(y * w + x) as usize];
                if slot.is_nan() || z < f64::from(*slot) {
                    *slot = z as f32;
                }
            }
        }
    }
}

/// The work surface's plane (y = 0 in the base frame) seen from `base_from_sensor`: each
/// pixel's ray's depth where it meets it, NaN where it looks above the horizon.
pub fn surface(i: &Intrinsics, base_from_sensor: &Isometry3<f64>) -> Vec<f32> {
    let eye = base_from_sensor.translation.vector;
    let mut out = Vec::with_capacity((i.width_px * i.height_px) as usize);
    for y in 0..i.height_px {
        for x in 0..i.width_px {
            // The ray through the pixel at z = 1 in the optical frame.
            let ray = Vector3::new(
                (f64::from(x) + 0.5 - i.cx_px) / i.fx_px,
                (f64::from(y) + 0.5 - i.cy_px) / i.fy_px,
                1.0,
            );
            let d = base_from_sensor.rotation * ray;
            let t = -eye.y / d.y;
            out.push(if d.y < -1e-9 && eye.y > 0.0 {
                t as f32
            } else {
                f32::NAN
            });
        }
    }
    out
}

/// The brick mesh's triangles at each pose, in the sensor's optical frame.
pub fn brick_triangles(
    brick: &TriMesh,
    poses: &[BrickPose],
    sensor_from_base: &Isometry3<f64>,
) -> Vec<Triangle> {
    let mut out = Vec::with_capacity(poses.len() * brick.triangles.len());
    for b in poses {
        let sensor_from_brick = sensor_from_base * base_from_brick(b);
        for t in &brick.triangles {
            out.push(t.map(|k| sensor_from_brick * brick.positions[k as usize]));
        }
    }
    out
}

/// The robot and the bricks as the depth sensor sees them: the parts' meshes generated from
/// the robot's description.
#[derive(Debug)]
pub struct SiteModel {
    pub robot: kinematics::Robot,
    parts: Vec<collision::parts::PartMesh>,
    brick: TriMesh,
}

impl SiteModel {
    pub fn generated(robot: kinematics::Robot) -> Self {
        let parts = collision::parts::generate(robot.description());
        let brick = parts
            .iter()
            .find(|p| p.name == "brick")
            .map(|p| p.mesh.clone())
            .unwrap_or_default();
        Self {
            robot,
            parts,
            brick,
        }
    }

    /// The brick's mesh, its frame at the centre of its bottom face.
    pub fn brick(&self) -> &TriMesh {
        &self.brick
    }

    pub fn brick_size_m(&self) -> [f64; 3] {
        self.robot.description().parts.brick_size_m
    }

    /// The robot at `q` and the bricks at `held` (those in its gripper), in the sensor's
    /// optical frame: what hides the site from it.
    pub fn robot_triangles(
        &self,
        sensor: &DepthSensor,
        q: &kinematics::MachineJoints,
        held: &[BrickPose],
    ) -> Vec<Triangle> {
        self.triangles(&sensor.base_from_sensor().inverse(), q, held)
    }

    /// The robot at `q` and bricks at `bricks`, `sensor_from_base` away.
    fn triangles(
        &self,
        sensor_from_base: &Isometry3<f64>,
        q: &kinematics::MachineJoints,
        bricks: &[BrickPose],
    ) -> Vec<Triangle> {
        let mesh = |n: &str| self.parts.iter().find(|p| p.name == n).map(|p| &p.mesh);
        let mut t = optics::overlay::robot_triangles(&self.robot, mesh, q, sensor_from_base);
        t.extend(brick_triangles(&self.brick, bricks, sensor_from_base));
        t
    }

    /// The exact depth image of the site: the robot at `q`, the bricks, the surface.
    pub fn depth(
        &self,
        sensor: &DepthSensor,
        q: &kinematics::MachineJoints,
        bricks: &[BrickPose],
    ) -> Vec<f32> {
        let i = &sensor.intrinsics;
        let base_from_sensor = sensor.base_from_sensor();
        let mut depth = surface(i, &base_from_sensor);
        rasterize(
            i,
            &self.triangles(&base_from_sensor.inverse(), q, bricks),
            &mut depth,
        );
        depth
    }
}

/// A point's pixel, if on the image.
pub fn pixel(i: &Intrinsics, p: &Point3<f64>) -> Option<(u32, u32)> {
    let [u, v] = i.project(p)?;
    (u >= 0.0 && v >= 0.0 && u < f64::from(i.width_px) && v < f64::from(i.height_px))
        .then_some((u as u32, v as u32))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_surface_and_a_brick_lie_where_the_pinhole_puts_them() {
        let s = DepthSensor::default();
        let i = s.intrinsics;
        let base_from_sensor = s.base_from_sensor();
        let mut depth = surface(&i, &base_from_sensor);
        // A pixel's point lies on y = 0.
        let img = crate::image::DepthImage {
            width: i.width_px,
            height: i.height_px,
            capture_us: 0,
            depth_m: depth.clone(),
        };
        let p = base_from_sensor * img.point(&i, 160, 200).unwrap();
        assert!(p.y.abs() < 1e-5, "{p}");
        let robot = kinematics::Robot::builtin().unwrap();
        let parts = collision::parts::generate(robot.description());
        let brick = &parts.iter().find(|p| p.name == "brick").unwrap().mesh;
        let pose = [1.2, 0.0, 0.0, 0.3];
        let t = brick_triangles(brick, &[pose], &base_from_sensor.inverse());
        rasterize(&i, &t, &mut depth);
        // The top face's centre, seen at its pixel at its depth.
        let top = Point3::new(1.2, 0.053, 0.0);
        let (x, y) = pixel(&i, &(base_from_sensor.inverse() * top)).unwrap();
        let img = crate::image::DepthImage {
            depth_m: depth,
            ..img
        };
        let seen = base_from_sensor * img.point(&i, x, y).unwrap();
        assert!((seen.y - 0.053).abs() < 1e-4, "{seen}");
        assert!((seen - top).norm() < 0.02, "{seen}");
    }
}
