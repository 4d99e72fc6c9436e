//! One depth frame registered against the world model: its returns in the base frame, the
//! robot's own (its silhouette from its known pose, widened by a few pixels) and the work
//! surface's (within three σ of y = 0) removed, the rest clustered on the image grid (pixels
//! joined where their points are near), each cluster matched to the model's nearest brick
//! and the brick's pose fitted to it by ICP from the model's pose; a cluster no brick is near
//! is fitted from its own shape and is a new brick, or, where no brick fits it, points from
//! nothing the model knows. A model brick no cluster matched is absent where the sensor sees
//! the surface through where its top should be.

use nalgebra::{Isometry3, Point3, Vector3};
use optics::overlay::Triangle;

use crate::fit::{BrickFit, FitParams, fit_brick, pose_error};
use crate::image::DepthImage;
use crate::raster::pixel;
use crate::sensor::DepthSensor;
use crate::{BrickPose, DepthError};
use collision::scene::base_from_brick;

/// A model brick as registration takes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Known {
    pub id: u32,
    pub pose: BrickPose,
    /// In the gripper: neither fitted nor looked for (the robot's silhouette covers it).
    pub held: bool,
}

/// What the frame says of one model brick.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "seen", rename_all = "snake_case")]
pub enum Sighting {
    Fitted {
        fit: BrickFit,
    },
    /// The surface shows through where its top should be.
    Absent,
    /// Out of view, behind something, in the gripper, or too few points to say.
    Hidden,
}

/// Points that fit no brick.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Unexplained {
    pub centroid_m: [f64; 3],
    pub points: usize,
    /// The best brick's residual over them (m), where one was tried.
    pub residual_m: f64,
}

/// A frame's registration.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Observation {
    pub capture_us: u64,
    pub known: Vec<(u32, Sighting)>,
    pub new: Vec<BrickFit>,
    pub unexplained: Vec<Unexplained>,
    pub counts: Counts,
}

/// Where a frame's returns went.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Counts {
    pub returns: usize,
    pub robot: usize,
    pub surface: usize,
    pub clustered: usize,
    pub clusters: usize,
}

/// The registration's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct RegisterParams {
    /// The brick's mesh (its frame at the centre of its bottom face) and its size: length
    /// along its x, height, width.
    pub brick: collision::mesh::TriMesh,
    pub brick_size_m: [f64; 3],
    /// Pixels the robot's silhouette is widened by.
    pub robot_margin_px: u32,
    /// Fewer points than this are noise, not an object.
    pub min_points: usize,
    /// A cluster this near (m, across the surface) to a model brick is that brick's.
    pub match_m: f64,
    /// A fit this far (m) from its seed is not that brick.
    pub max_move_m: f64,
    /// A fit holds with this share of its points near the cuboid.
    pub min_inlier_share: f64,
}

impl RegisterParams {
    /// The settings for the bricks of `model`'s robot description.
    pub fn for_model(model: &crate::raster::SiteModel) -> Self {
        Self {
            brick: model.brick().clone(),
            brick_size_m: model.brick_size_m(),
            robot_margin_px: 4,
            min_points: 25,
            match_m: 0.2,
            max_move_m: 0.15,
            min_inlier_share: 0.7,
        }
    }
}

/// The robot's silhouette (its parts, and any brick it holds, as triangles in the sensor's
/// optical frame) widened by `margin_px`: at each pixel the nearest depth (m) of the robot
/// within the margin, NaN where the robot is not. A return there is the robot's.
pub fn robot_mask(sensor: &DepthSensor, triangles: &[Triangle], margin_px: u32) -> Vec<f32> {
    let i = &sensor.intrinsics;
    let mut depth = vec![f32::NAN; (i.width_px * i.height_px) as usize];
    crate::raster::rasterize(i, triangles, &mut depth);
    widen(&depth, i.width_px, i.height_px, margin_px)
}

/// Each pixel's nearest depth within `r` pixels each way (NaN where none is): along the rows,
/// then along the columns.
fn widen(depth: &[f32], w: u32, h: u32, r: u32) -> Vec<f32> {
    let rows = nearest_along(depth, w, h, r, (1, 0));
    nearest_along(&rows, w, h, r, (0, 1))
}

/// Each pixel's nearest depth within `r` pixels along `step` (a row or a column).
fn nearest_along(depth: &[f32], w: u32, h: u32, r: u32, step: (i64, i64)) -> Vec<f32> {
    let (w, h, r) = (i64::from(w), i64::from(h), i64::from(r));
    let mut out = vec![f32::NAN; depth.len()];
    for y in 0..h {
        for x in 0..w {
            // The stretch of the row or column within `r` of the pixel, on the image.
            let (at, len) = if step.0 != 0 { (x, w) } else { (y, h) };
            let mut m = f32::NAN;
            for k in (-r).max(-at)..=r.min(len - 1 - at) {
                let (nx, ny) = (x + k * step.0, y + k * step.1);
                let v = depth[(ny * w + nx) as usize];
                if m.is_nan() || v < m {
                    m = v;
                }
            }
            out[(y * w + x) as usize] = m;
        }
    }
    out
}

/// A cluster of returns.
struct Cluster {
    points: Vec<Point3<f64>>,
    /// Its points and the surface's around it: what a brick is fitted to.
    fit_points: Vec<Point3<f64>>,
    centroid: Vector3<f64>,
    /// The robot is in front of it at its edge: part of it may be hidden.
    by_robot: bool,
}

/// Registers one frame against the model's bricks.
pub fn register(
    sensor: &DepthSensor,
    image: &DepthImage,
    robot: &[f32],
    known: &[Known],
    p: &RegisterParams,
) -> Result<Observation, DepthError> {
    let i = &sensor.intrinsics;
    if image.depth_m.len() != (i.width_px * i.height_px) as usize
        || robot.len() != image.depth_m.len()
    {
        return Err(DepthError::Size {
            got: image.depth_m.len(),
            width: i.width_px,
            height: i.height_px,
        });
    }
    let base_from_sensor = sensor.base_from_sensor();
    let (clusters, counts) = segment(sensor, image, robot, &base_from_sensor, p);
    if counts.returns == 0 {
        return Err(DepthError::Empty);
    }
    let mut taken = vec![false; clusters.len()];
    let mut out = Observation {
        capture_us: image.capture_us,
        counts,
        ..Observation::default()
    };
    for k in known {
        let seen = if k.held {
            Sighting::Hidden
        } else {
            match_known(
                sensor,
                image,
                robot,
                &base_from_sensor,
                k,
                &clusters,
                &mut taken,
                p,
            )
        };
        out.known.push((k.id, seen));
    }
    for (c, cluster) in clusters.iter().enumerate() {
        if taken[c] || cluster.by_robot {
            continue;
        }
        match fit_cluster(sensor, cluster, seed_from_shape(cluster, p), p) {
            (f, true) => out.new.push(f),
            (f, false) => out.unexplained.push(Unexplained {
                centroid_m: cluster.centroid.into(),
                points: cluster.points.len(),
                residual_m: f.residual_m,
            }),
        }
    }
    Ok(out)
}

/// Returns sorted into robot, surface and clusters.
fn segment(
    sensor: &DepthSensor,
    image: &DepthImage,
    robot: &[f32],
    base_from_sensor: &Isometry3<f64>,
    p: &RegisterParams,
) -> (Vec<Cluster>, Counts) {
    let i = &sensor.intrinsics;
    let (w, h) = (image.width, image.height);
    let mut counts = Counts::default();
    let mut points: Vec<Option<Point3<f64>>> = vec![None; image.depth_m.len()];
    let mut low = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let k = (y * w + x) as usize;
            let Some(local) = image.point(i, x, y) else {
                continue;
            };
            counts.returns += 1;
            if robot[k].is_finite() {
                counts.robot += 1;
                continue;
            }
            let q = base_from_sensor * local;
            if q.y < surface_band_m(sensor, local.z) {
                counts.surface += 1;
                if q.y < p.brick_size_m[1] {
                    low.push(q);
                }
                continue;
            }
            points[k] = Some(q);
        }
    }
    let mut sets = UnionFind::new(points.len());
    for y in 0..h {
        for x in 0..w {
            let k = (y * w + x) as usize;
            let Some(a) = points[k] else { continue };
            let z = f64::from(image.depth_m[k]);
            let join = 0.02 + 4.0 * sensor.sigma_m(z) + 2.0 * z / i.fx_px;
            for (dx, dy) in [(1, 0), (0, 1), (1, 1), (-1, 1)] {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if nx < 0 || nx >= i64::from(w) || ny >= i64::from(h) {
                    continue;
                }
                let n = (ny * i64::from(w) + nx) as usize;
                if points[n].is_some_and(|b| (b - a).norm() < join) {
                    sets.union(k, n);
                }
            }
        }
    }
    let mut by_root: std::collections::HashMap<usize, usize> = std::collections::HashMap::new();
    let mut clusters: Vec<Cluster> = Vec::new();
    for (k, q) in points.iter().enumerate() {
        let Some(q) = q else { continue };
        let root = sets.find(k);
        let c = *by_root.entry(root).or_insert_with(|| {
            clusters.push(Cluster {
                points: Vec::new(),
                fit_points: Vec::new(),
                centroid: Vector3::zeros(),
                by_robot: false,
            });
            clusters.len() - 1
        });
        clusters[c].points.push(*q);
        if occluded(robot, k, f64::from(image.depth_m[k]), w, h) {
            clusters[c].by_robot = true;
        }
    }
    clusters.retain(|c| c.points.len() >= p.min_points);
    for c in &mut clusters {
        c.centroid =
            c.points.iter().map(|q| q.coords).sum::<Vector3<f64>>() / c.points.len() as f64;
        counts.clustered += c.points.len();
        let reach = 0.5 * p.brick_size_m[0].hypot(p.brick_size_m[2]) + 0.05;
        c.fit_points = c.points.clone();
        c.fit_points.extend(
            low.iter()
                .filter(|q| (q.x - c.centroid.x).hypot(q.z - c.centroid.z) < reach),
        );
    }
    counts.clusters = clusters.len();
    (clusters, counts)
}

/// Returns this near the surface's plane are the surface's: three σ at their depth, and never
/// less than a centimetre.
fn surface_band_m(sensor: &DepthSensor, z_m: f64) -> f64 {
    (2.0 * sensor.sigma_m(z_m)).max(0.01)
}

/// Whether the robot is in front of the return at `k` next to it: part of what lies there may
/// be hidden behind the robot.
fn occluded(robot: &[f32], k: usize, z_m: f64, w: u32, h: u32) -> bool {
    let (x, y) = ((k as u32 % w) as i64, (k as u32 / w) as i64);
    [(1, 0), (-1, 0), (0, 1), (0, -1)].iter().any(|(dx, dy)| {
        let (nx, ny) = (x + dx, y + dy);
        nx >= 0
            && ny >= 0
            && nx < i64::from(w)
            && ny < i64::from(h)
            && f64::from(robot[(ny * i64::from(w) + nx) as usize]) < z_m - 0.02
    })
}

/// The fit's Huber threshold from the cluster's depth: twice the sensor's σ there, at least
/// 5 mm.
fn fit_params(sensor: &DepthSensor, c: &Cluster) -> FitParams {
    let z = (c.centroid - sensor.base_from_sensor().translation.vector).norm();
    FitParams {
        huber_m: (2.0 * sensor.sigma_m(z)).max(0.005),
        surface: true,
        ..FitParams::default()
    }
}

/// A brick fitted to a cluster from `seed`, and whether it holds: most points near the cuboid.
fn fit_cluster(
    sensor: &DepthSensor,
    c: &Cluster,
    seed: BrickPose,
    p: &RegisterParams,
) -> (BrickFit, bool) {
    let f = fit_brick(&c.fit_points, p.brick_size_m, seed, &fit_params(sensor, c));
    let share = f.inliers as f64 / c.fit_points.len() as f64;
    let holds = share >= p.min_inlier_share && f.pose.iter().all(|v| v.is_finite());
    (f, holds)
}

/// A seed from a cluster's own shape: its spread's long axis across the surface, its middle,
/// resting on whatever is under its top.
fn seed_from_shape(c: &Cluster, p: &RegisterParams) -> BrickPose {
    let (mut sxx, mut sxz, mut szz) = (0.0, 0.0, 0.0);
    for q in &c.points {
        let (dx, dz) = (q.x - c.centroid.x, q.z - c.centroid.z);
        sxx += dx * dx;
        sxz += dx * dz;
        szz += dz * dz;
    }
    // The long axis of the 2×2 covariance, and yaw as the scene states it.
    let angle = 0.5 * (2.0 * sxz).atan2(sxx - szz);
    let (ax, az) = (angle.cos(), angle.sin());
    let top = c
        .points
        .iter()
        .map(|q| q.y)
        .fold(f64::NEG_INFINITY, f64::max);
    let y = (top - p.brick_size_m[1]).max(0.0);
    [
        c.centroid.x,
        if y < 0.02 { 0.0 } else { y },
        c.centroid.z,
        (-az).atan2(ax),
    ]
}

/// The model brick `k` against the clusters: fitted to the nearest one not yet taken, or
/// absent where the surface shows through its top, or hidden.
#[allow(clippy::too_many_arguments)]
fn match_known(
    sensor: &DepthSensor,
    image: &DepthImage,
    robot: &[f32],
    base_from_sensor: &Isometry3<f64>,
    k: &Known,
    clusters: &[Cluster],
    taken: &mut [bool],
    p: &RegisterParams,
) -> Sighting {
    let middle = base_from_brick(&k.pose) * Point3::new(0.0, 0.5 * p.brick_size_m[1], 0.0);
    let near = clusters
        .iter()
        .enumerate()
        .filter(|(c, _)| !taken[*c])
        .map(|(c, cl)| {
            (
                c,
                (cl.centroid.x - middle.x).hypot(cl.centroid.z - middle.z),
            )
        })
        .filter(|(_, d)| *d < p.match_m)
        .min_by(|a, b| a.1.total_cmp(&b.1));
    if let Some((c, _)) = near {
        // Much of it behind the robot: its points would pull the fit off; say nothing of it.
        if clusters[c].by_robot && hidden_share(sensor, robot, &k.pose, p) > MAX_HIDDEN_SHARE {
            taken[c] = true;
            return Sighting::Hidden;
        }
        let (f, holds) = fit_cluster(sensor, &clusters[c], k.pose, p);
        if holds && pose_error(&f.pose, &k.pose).0 < p.max_move_m {
            taken[c] = true;
            return Sighting::Fitted { fit: f };
        }
    }
    if see_through(sensor, image, robot, base_from_sensor, &k.pose, p) {
        Sighting::Absent
    } else {
        Sighting::Hidden
    }
}

/// A brick fitted with more of it than this behind the robot is not fitted.
const MAX_HIDDEN_SHARE: f64 = 0.1;

/// The share of a brick at `pose` that the robot hides from the sensor: of the pixels it
/// would cover above the surface's band, those where the robot is nearer.
fn hidden_share(sensor: &DepthSensor, robot: &[f32], pose: &BrickPose, p: &RegisterParams) -> f64 {
    let i = &sensor.intrinsics;
    let sensor_from_base = sensor.base_from_sensor().inverse();
    let triangles = crate::raster::brick_triangles(&p.brick, &[*pose], &sensor_from_base);
    let mut depth = vec![f32::NAN; robot.len()];
    crate::raster::rasterize(i, &triangles, &mut depth);
    let base_from_sensor = sensor.base_from_sensor();
    let (mut seen, mut hidden) = (0usize, 0usize);
    for (k, z) in depth.iter().enumerate() {
        if !z.is_finite() {
            continue;
        }
        let (x, y) = (k as u32 % i.width_px, k as u32 / i.width_px);
        let ray = Point3::new(
            (f64::from(x) + 0.5 - i.cx_px) / i.fx_px,
            (f64::from(y) + 0.5 - i.cy_px) / i.fy_px,
            1.0,
        );
        let at = base_from_sensor * (ray * f64::from(*z));
        if at.y < surface_band_m(sensor, f64::from(*z)) {
            continue;
        }
        if robot[k] < *z {
            hidden += 1;
        } else {
            seen += 1;
        }
    }
    hidden as f64 / (seen + hidden).max(1) as f64
}

/// Whether the sensor sees past where the brick's top should be: at four of five spots on
/// the top (its middle and toward its corners) the return is farther than the top by more
/// than the noise, none of them covered by the robot.
fn see_through(
    sensor: &DepthSensor,
    image: &DepthImage,
    robot: &[f32],
    base_from_sensor: &Isometry3<f64>,
    pose: &BrickPose,
    p: &RegisterParams,
) -> bool {
    let [l, h, w] = p.brick_size_m;
    let sensor_from_brick = base_from_sensor.inverse() * base_from_brick(pose);
    let mut past = 0;
    for (u, v) in [
        (0.0, 0.0),
        (0.3, 0.3),
        (-0.3, 0.3),
        (0.3, -0.3),
        (-0.3, -0.3),
    ] {
        let spot = sensor_from_brick * Point3::new(u * l, h, v * w);
        let Some((x, y)) = pixel(&sensor.intrinsics, &spot) else {
            return false;
        };
        let k = (y * image.width + x) as usize;
        let z = f64::from(image.depth_m[k]);
        if robot[k].is_finite() || !z.is_finite() {
            return false;
        }
        if z > spot.z + 0.02 + 3.0 * sensor.sigma_m(spot.z) {
            past += 1;
        }
    }
    past >= 4
}

/// Disjoint sets over pixel indices.
struct UnionFind(Vec<usize>);

impl UnionFind {
    fn new(n: usize) -> Self {
        Self((0..n).collect())
    }
    fn find(&mut self, mut k: usize) -> usize {
        while self.0[k] != k {
            self.0[k] = self.0[self.0[k]];
            k = self.0[k];
        }
        k
    }
    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.0[ra.max(rb)] = ra.min(rb);
        }
    }
}
