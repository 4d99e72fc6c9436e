//! A brick's pose fitted to the points a depth frame has of it: ICP against the known cuboid.
//! Each point's nearest spot on the cuboid's surface gives a point-to-plane residual; a
//! Gauss–Newton step moves the brick in x, y, z and turns it about +y (it rests on a surface,
//! so it neither pitches nor rolls), the points weighted by Huber's rule so that stray returns
//! pull little, until the step is below a tenth of a millimetre.

use nalgebra::{Matrix4, Point3, Vector3, Vector4};

use crate::BrickPose;

/// A fitted brick.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct BrickFit {
    pub pose: BrickPose,
    /// RMS point-to-surface distance of the points within the Huber threshold (m).
    pub residual_m: f64,
    /// Points within three Huber thresholds of the surface.
    pub inliers: usize,
    pub iterations: usize,
}

/// The fit's settings.
#[derive(Clone, Copy, Debug)]
pub struct FitParams {
    /// A residual beyond this (m) is weighted down (Huber).
    pub huber_m: f64,
    pub max_iterations: usize,
    /// The work surface (y = 0) is in view too: a point nearer to it than to the cuboid is
    /// the surface's and pulls nothing (so that cutting the surface off by height does not
    /// bias a low brick's sides).
    pub surface: bool,
}

impl Default for FitParams {
    fn default() -> Self {
        Self {
            huber_m: 0.01,
            max_iterations: 30,
            surface: false,
        }
    }
}

/// The cuboid's nearest surface point to `p` and its outward normal, in the brick's centre
/// frame (half extents `half`).
fn nearest_on_box(p: &Vector3<f64>, half: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let clamped = p.zip_map(half, |v, h| v.clamp(-h, h));
    let outside = p - clamped;
    if outside.norm() > 1e-9 {
        return (clamped, outside.normalize());
    }
    // Inside: the nearest face.
    let gaps = half - p.abs();
    let k = gaps.imin();
    let mut q = *p;
    let s = if p[k] >= 0.0 { 1.0 } else { -1.0 };
    q[k] = s * half[k];
    let mut n = Vector3::zeros();
    n[k] = s;
    (q, n)
}

/// Fits a brick of size `size_m` (length along its x, height, width) to `points` (base
/// frame), starting from `seed`.
pub fn fit_brick(
    points: &[Point3<f64>],
    size_m: [f64; 3],
    seed: BrickPose,
    params: &FitParams,
) -> BrickFit {
    let half = Vector3::new(size_m[0], size_m[1], size_m[2]) * 0.5;
    let mut pose = seed;
    let mut iterations = 0;
    for _ in 0..params.max_iterations {
        iterations += 1;
        let (h, g) = normal_equations(points, &half, &pose, params);
        // A little damping keeps an unseen direction (only the top face in view) still.
        let damped = h + Matrix4::identity() * (1e-6 * h.trace().max(1e-9));
        let Some(step) = damped.lu().solve(&(-g)) else {
            break;
        };
        pose[0] += step[0];
        pose[1] += step[1];
        pose[2] += step[2];
        pose[3] += step[3];
        if step.fixed_rows::<3>(0).norm() < 1e-4 && step[3].abs() < 1e-4 {
            break;
        }
    }
    let (residual_m, inliers) = residual(points, &half, &pose, params);
    BrickFit {
        pose,
        residual_m,
        inliers,
        iterations,
    }
}

/// The centre of the brick and its rotation's parts, for a pose.
fn centre(pose: &BrickPose, half: &Vector3<f64>) -> (Vector3<f64>, f64, f64) {
    let (s, c) = pose[3].sin_cos();
    (Vector3::new(pose[0], pose[1] + half.y, pose[2]), s, c)
}

/// A base-frame vector in the brick's frame (rotation by −yaw about +y), and back.
fn to_brick(v: &Vector3<f64>, s: f64, c: f64) -> Vector3<f64> {
    Vector3::new(c * v.x - s * v.z, v.y, s * v.x + c * v.z)
}
fn to_base(v: &Vector3<f64>, s: f64, c: f64) -> Vector3<f64> {
    Vector3::new(c * v.x + s * v.z, v.y, -s * v.x + c * v.z)
}

/// Each point's nearest surface spot and normal in the base frame, and its residual.
fn correspond<'a>(
    points: &'a [Point3<f64>],
    half: &'a Vector3<f64>,
    pose: &BrickPose,
    surface: bool,
) -> impl Iterator<Item = (Vector3<f64>, Vector3<f64>, f64)> + 'a {
    let (c0, s, c) = centre(pose, half);
    points.iter().filter_map(move |p| {
        let local = to_brick(&(p.coords - c0), s, c);
        let (q, n) = nearest_on_box(&local, half);
        let (q_rel, n) = (to_base(&q, s, c), to_base(&n, s, c));
        let r = n.dot(&(p.coords - c0 - q_rel));
        (!surface || p.y.abs() >= (p.coords - c0 - q_rel).norm()).then_some((q_rel, n, r))
    })
}

fn huber(r: f64, k: f64) -> f64 {
    if r.abs() <= k { 1.0 } else { k / r.abs() }
}

/// JᵀWJ and JᵀWr of the point-to-plane residuals: moving the brick by δt and turning it by
/// δθ about +y through its centre moves a surface spot q by δt + δθ·(ŷ × (q − c)).
fn normal_equations(
    points: &[Point3<f64>],
    half: &Vector3<f64>,
    pose: &BrickPose,
    params: &FitParams,
) -> (Matrix4<f64>, Vector4<f64>) {
    let mut h = Matrix4::zeros();
    let mut g = Vector4::zeros();
    for (q_rel, n, r) in correspond(points, half, pose, params.surface) {
        let turn = Vector3::y().cross(&q_rel);
        let j = Vector4::new(-n.x, -n.y, -n.z, -n.dot(&turn));
        let w = huber(r, params.huber_m);
        h += w * j * j.transpose();
        g += w * j * r;
    }
    (h, g)
}

/// The RMS residual of the points within the Huber threshold, and how many lie within three
/// of it (the surface's own points count as explained).
fn residual(
    points: &[Point3<f64>],
    half: &Vector3<f64>,
    pose: &BrickPose,
    params: &FitParams,
) -> (f64, usize) {
    let huber_m = params.huber_m;
    let (mut sum, mut n) = (0.0, 0usize);
    let mut inliers = points.len();
    for (_, _, r) in correspond(points, half, pose, params.surface) {
        inliers -= 1;
        if r.abs() <= 3.0 * huber_m {
            inliers += 1;
        }
        if r.abs() <= huber_m {
            sum += r * r;
            n += 1;
        }
    }
    ((sum / n.max(1) as f64).sqrt(), inliers)
}

/// The difference between two brick poses: distance (m) and turn (rad), the cuboid's half-turn
/// symmetry taken into account.
pub fn pose_error(a: &BrickPose, b: &BrickPose) -> (f64, f64) {
    let d = Vector3::new(a[0] - b[0], a[1] - b[1], a[2] - b[2]).norm();
    let turn = (a[3] - b[3]).rem_euclid(core::f64::consts::PI);
    (d, turn.min(core::f64::consts::PI - turn))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on the top face and two sides of a brick, as a sensor above one corner sees.
    fn seen(pose: &BrickPose, size: [f64; 3]) -> Vec<Point3<f64>> {
        let (s, c) = pose[3].sin_cos();
        let at = |x: f64, y: f64, z: f64| {
            let v = to_base(&Vector3::new(x, y, z), s, c);
            Point3::new(pose[0] + v.x, pose[1] + y, pose[2] + v.z)
        };
        let [l, h, w] = size;
        let mut out = Vec::new();
        for a in 0..20 {
            for b in 0..10 {
                let (u, v) = (f64::from(a) / 19.0 - 0.5, f64::from(b) / 9.0 - 0.5);
                out.push(at(u * l, h, v * w));
                out.push(at(u * l, (v + 0.5) * h, 0.5 * w));
                out.push(at(0.5 * l, (u + 0.5) * h, v * w));
            }
        }
        out
    }

    #[test]
    fn a_brick_is_found_from_a_seed_a_few_centimetres_and_degrees_off() {
        let size = [0.24, 0.053, 0.115];
        let truth = [1.2, 0.0, 0.05, 0.4];
        let points = seen(&truth, size);
        let seed = [1.16, 0.01, 0.02, 0.4 + 5f64.to_radians()];
        let f = fit_brick(&points, size, seed, &FitParams::default());
        let (d, turn) = pose_error(&f.pose, &truth);
        assert!(d < 1e-4 && turn < 1e-4, "{f:?}: {d} m, {turn} rad");
        assert!(f.residual_m < 1e-6);
        assert_eq!(f.inliers, points.len());
    }

    #[test]
    fn the_half_turn_is_the_same_brick() {
        let (d, turn) = pose_error(
            &[0.0, 0.0, 0.0, 0.1],
            &[0.0, 0.0, 0.0, 0.1 + core::f64::consts::PI],
        );
        assert!(d < 1e-12 && turn < 1e-9);
    }
}
