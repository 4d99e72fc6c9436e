//! How far the robot a camera shows is from the robot the model puts there: the model's
//! silhouette, rasterized through the camera's pinhole model from the machine's pose at the
//! picture's capture time, against the strong edges of the picture itself (chamfer matching:
//! the distance from each outline pixel to the nearest picture edge). The overlay error is the
//! shift of the outline that lays it best on the picture's edges: 0 where the model sits on
//! the machine, and where the calibration is off by an angle, the focal length times it. The
//! distance at zero shift alone would understate it: a shifted outline finds the machine's own
//! inner edges (shading, cylinders) nearer than its true outline.

use collision::mesh::TriMesh;
use kinematics::frames::Part;
use kinematics::{MachineJoints, Robot};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector2};

use crate::camera::Intrinsics;

/// A triangle in the camera's optical frame (m).
pub type Triangle = [Point3<f64>; 3];

/// Where the model covers the image.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Silhouette {
    pub width: u32,
    pub height: u32,
    pub inside: Vec<bool>,
}

/// The overlay error of one picture.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct OverlayError {
    /// The shift (px, right and down) that lays the model's outline best on the picture.
    pub shift_px: [i32; 2],
    /// Its length: the overlay error (px).
    pub error_px: f64,
    /// The mean distance (px) from the shifted outline to the picture's edges: about a
    /// pixel where the model's shape is the machine's.
    pub residual_px: f64,
    /// The shifted outline's share with no picture edge within the search radius.
    pub unmatched: f64,
    pub outline_px: usize,
}

/// How far from the outline a picture edge is looked for, and the largest shift (px).
pub const SEARCH_RADIUS_PX: i32 = 24;
/// A picture edge: Sobel gradient magnitude of the luminance above this (0–255 scale, the
/// Sobel sum divided by 4).
pub const EDGE_THRESHOLD: f64 = 24.0;

/// Rasterizes triangles given in the camera's optical frame: the pixels whose centres fall
/// inside one in front of the camera.
pub fn silhouette(intrinsics: &Intrinsics, triangles: &[Triangle]) -> Silhouette {
    let (w, h) = (intrinsics.width_px, intrinsics.height_px);
    let mut inside = vec![false; (w * h) as usize];
    for t in triangles {
        let Some(p) = project_all(intrinsics, t) else {
            continue;
        };
        let (x0, x1) = span(p.iter().map(|q| q.x), w);
        let (y0, y1) = span(p.iter().map(|q| q.y), h);
        let area = cross(&(p[1] - p[0]), &(p[2] - p[0]));
        if area.abs() < 1e-12 {
            continue;
        }
        for y in y0..y1 {
            for x in x0..x1 {
                let c = Vector2::new(f64::from(x) + 0.5, f64::from(y) + 0.5);
                let e = [
                    cross(&(p[1] - p[0]), &(c - p[0])),
                    cross(&(p[2] - p[1]), &(c - p[1])),
                    cross(&(p[0] - p[2]), &(c - p[2])),
                ];
                if e.iter().all(|v| v * area >= 0.0) {
                    inside[(y * w + x) as usize] = true;
                }
            }
        }
    }
    Silhouette {
        width: w,
        height: h,
        inside,
    }
}

/// The z of the cross product of two image vectors: twice the signed area they span.
pub fn cross(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

/// The pixel range a coordinate range covers, clipped to `0..n`.
pub fn span(v: impl Iterator<Item = f64> + Clone, n: u32) -> (u32, u32) {
    let lo = v.clone().fold(f64::INFINITY, f64::min).floor().max(0.0);
    let hi = v.fold(f64::NEG_INFINITY, f64::max).ceil().min(f64::from(n));
    if hi <= lo {
        return (0, 0);
    }
    (lo as u32, hi as u32)
}

/// A triangle's corners on the image, where all three are in front of the camera (a
/// triangle crossing the image plane is dropped: the robot is well in front of its cameras).
pub fn project_all(i: &Intrinsics, t: &Triangle) -> Option<[Vector2<f64>; 3]> {
    let mut out = [Vector2::zeros(); 3];
    for (o, p) in out.iter_mut().zip(t) {
        let [u, v] = i.project(p)?;
        *o = Vector2::new(u, v);
    }
    Some(out)
}

/// The robot's rigid parts at `q`, each mesh (by its name) posed in the camera's optical
/// frame, `camera_from_base` away from the robot's base.
pub fn robot_triangles<'m>(
    robot: &Robot,
    mesh: impl Fn(&str) -> Option<&'m TriMesh>,
    q: &MachineJoints,
    camera_from_base: &Isometry3<f64>,
) -> Vec<Triangle> {
    let frames = robot.frames_at(q);
    let mut out = Vec::new();
    for part in Part::ALL {
        let (Some(pose), Some(m)) = (part.base_from(&frames), mesh(part.mesh_name())) else {
            continue;
        };
        let base_from_part = Isometry3::from_parts(
            pose.translation,
            UnitQuaternion::from_rotation_matrix(&pose.rotation),
        );
        let camera_from_part = camera_from_base * base_from_part;
        for t in &m.triangles {
            out.push(t.map(|k| camera_from_part * m.positions[k as usize]));
        }
    }
    out
}

impl Silhouette {
    fn at(&self, x: i32, y: i32) -> bool {
        x >= 0
            && y >= 0
            && (x as u32) < self.width
            && (y as u32) < self.height
            && self.inside[(y as u32 * self.width + x as u32) as usize]
    }

    /// The outline: inside pixels with a 4-neighbour outside, away from the image's border;
    /// each with its outward normal (from the mask's gradient).
    pub fn outline(&self) -> Vec<(i32, i32, Vector2<f64>)> {
        let (w, h) = (self.width as i32, self.height as i32);
        let mut out = Vec::new();
        for y in 2..h - 2 {
            for x in 2..w - 2 {
                if !self.at(x, y) {
                    continue;
                }
                let edge = !self.at(x - 1, y)
                    || !self.at(x + 1, y)
                    || !self.at(x, y - 1)
                    || !self.at(x, y + 1);
                if !edge {
                    continue;
                }
                let f = |dx: i32, dy: i32| f64::from(u8::from(self.at(x + dx, y + dy)));
                let g = Vector2::new(
                    f(-1, -1) + 2.0 * f(-1, 0) + f(-1, 1) - f(1, -1) - 2.0 * f(1, 0) - f(1, 1),
                    f(-1, -1) + 2.0 * f(0, -1) + f(1, -1) - f(-1, 1) - 2.0 * f(0, 1) - f(1, 1),
                );
                if g.norm() > 0.0 {
                    out.push((x, y, g.normalize()));
                }
            }
        }
        out
    }
}

/// The picture's strong edges: Sobel gradient magnitude of the luminance.
pub fn edges(rgb: &[u8], width: u32, height: u32) -> Vec<bool> {
    let (w, h) = (width as usize, height as usize);
    let luma: Vec<f64> = rgb
        .chunks_exact(3)
        .map(|p| 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]))
        .collect();
    let mut out = vec![false; w * h];
    if luma.len() != w * h || w < 3 || h < 3 {
        return out;
    }
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let l = |dx: isize, dy: isize| {
                luma[(y as isize + dy) as usize * w + (x as isize + dx) as usize]
            };
            let gx = l(1, -1) + 2.0 * l(1, 0) + l(1, 1) - l(-1, -1) - 2.0 * l(-1, 0) - l(-1, 1);
            let gy = l(-1, 1) + 2.0 * l(0, 1) + l(1, 1) - l(-1, -1) - 2.0 * l(0, -1) - l(1, -1);
            out[y * w + x] = (gx * gx + gy * gy).sqrt() / 4.0 > EDGE_THRESHOLD;
        }
    }
    out
}

/// The distance (px) from each pixel to the nearest edge, truncated at `cap`: two passes of
/// the 3-4 chamfer metric (within 8 % of Euclid).
fn distance_to_edges(edges: &[bool], width: usize, height: usize, cap: f64) -> Vec<f64> {
    let mut d: Vec<f64> = edges.iter().map(|e| if *e { 0.0 } else { cap }).collect();
    let (a, b) = (1.0, 4.0 / 3.0);
    for y in 0..height {
        for x in 0..width {
            let mut v = d[y * width + x];
            if x > 0 {
                v = v.min(d[y * width + x - 1] + a);
            }
            if y > 0 {
                v = v.min(d[(y - 1) * width + x] + a);
                if x > 0 {
                    v = v.min(d[(y - 1) * width + x - 1] + b);
                }
                if x + 1 < width {
                    v = v.min(d[(y - 1) * width + x + 1] + b);
                }
            }
            d[y * width + x] = v;
        }
    }
    for y in (0..height).rev() {
        for x in (0..width).rev() {
            let mut v = d[y * width + x];
            if x + 1 < width {
                v = v.min(d[y * width + x + 1] + a);
            }
            if y + 1 < height {
                v = v.min(d[(y + 1) * width + x] + a);
                if x + 1 < width {
                    v = v.min(d[(y + 1) * width + x + 1] + b);
                }
                if x > 0 {
                    v = v.min(d[(y + 1) * width + x - 1] + b);
                }
            }
            d[y * width + x] = v.min(cap);
        }
    }
    d
}

/// The overlay error of a picture against the model's silhouette of it: the shift of the
/// model's outline on the image that best lays it on the picture's edges (the least mean
/// distance from the outline to the edges, each capped at the search radius), found over
/// every shift within the radius. Its length is the error: 0 where the model sits on the
/// machine in the picture, the focal length times the angle where the calibration is off by
/// one. None where the model shows too little of the robot (out of view) or the sizes differ.
pub fn overlay_error(s: &Silhouette, rgb: &[u8], width: u32, height: u32) -> Option<OverlayError> {
    if (s.width, s.height) != (width, height) || rgb.len() != (width * height * 3) as usize {
        return None;
    }
    let (w, h) = (width as usize, height as usize);
    let cap = f64::from(SEARCH_RADIUS_PX);
    let d = distance_to_edges(&edges(rgb, width, height), w, h, cap);
    let outline = s.outline();
    if outline.len() < 20 {
        return None;
    }
    let at = |x: i32, y: i32| {
        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
            d[y as usize * w + x as usize]
        } else {
            cap
        }
    };
    let mean_at = |dx: i32, dy: i32| {
        outline
            .iter()
            .map(|(x, y, _)| at(x + dx, y + dy))
            .sum::<f64>()
            / outline.len() as f64
    };
    let r = SEARCH_RADIUS_PX;
    let mut best = (f64::INFINITY, 0, 0);
    for dy in -r..=r {
        for dx in -r..=r {
            if dx * dx + dy * dy > r * r {
                continue;
            }
            let m = mean_at(dx, dy);
            // Ties go to the smaller shift.
            let nearer = dx * dx + dy * dy < best.1 * best.1 + best.2 * best.2;
            if m < best.0 - 1e-9 || ((m - best.0).abs() <= 1e-9 && nearer) {
                best = (m, dx, dy);
            }
        }
    }
    let (residual, dx, dy) = best;
    let unmatched = outline
        .iter()
        .filter(|(x, y, _)| at(x + dx, y + dy) >= cap)
        .count();
    Some(OverlayError {
        shift_px: [dx, dy],
        error_px: f64::from(dx * dx + dy * dy).sqrt(),
        residual_px: residual,
        unmatched: unmatched as f64 / outline.len() as f64,
        outline_px: outline.len(),
    })
}
