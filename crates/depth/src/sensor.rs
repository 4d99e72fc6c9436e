//! The depth sensor a site has: a stereo camera's depth image (z along the optical axis, the
//! ROS depth image convention, REP 118), its pinhole model and pose at the site, its rate and
//! range, and its noise. A stereo camera measures disparity d = f·b/z with a roughly constant
//! error σ_d (pixels), so its depth error grows with the square of the distance:
//! σ_z = z²·σ_d / (f·b).

use nalgebra::Isometry3;
use optics::camera::{Camera, Intrinsics, Mount};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// A stereo pair's depth noise.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoNoise {
    /// The distance between the pair's optical centres.
    pub baseline_m: f64,
    /// The matcher's disparity error, RMS (pixels).
    pub disparity_sigma_px: f64,
}

impl StereoNoise {
    /// The RMS depth error at `z_m` for a focal length of `fx_px`.
    pub fn sigma_m(&self, fx_px: f64, z_m: f64) -> f64 {
        z_m * z_m * self.disparity_sigma_px / (fx_px * self.baseline_m)
    }
}

/// One depth sensor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthSensor {
    pub name: String,
    pub intrinsics: Intrinsics,
    /// Fixed at the site (a sensor on the cab would see the world turn with the swing).
    pub eye_m: [f64; 3],
    pub target_m: [f64; 3],
    pub rate_hz: f64,
    /// Nearer or farther than this: no return.
    pub range_m: [f64; 2],
    /// None: exact depth (a noise-free sensor, for measuring the registration alone).
    pub noise: Option<StereoNoise>,
}

impl Default for DepthSensor {
    /// 320×240 at 5 Hz, 60° across, 2.2 m above the surface beyond the place the brick goes,
    /// looking over it and the brick (about 2.5 and 2.75 m away) past the robot at home, which
    /// hides neither; σ_d = 0.05 px over a 12 cm baseline: 6 mm RMS at 2 m, 14 mm at 3 m.
    fn default() -> Self {
        Self {
            name: "depth".into(),
            intrinsics: Intrinsics::from_horizontal_fov(320, 240, 60.0),
            eye_m: [1.6, 2.2, -1.6],
            target_m: [0.9, 0.0, -0.5],
            rate_hz: 5.0,
            range_m: [0.3, 6.0],
            noise: Some(StereoNoise {
                baseline_m: 0.12,
                disparity_sigma_px: 0.05,
            }),
        }
    }
}

impl DepthSensor {
    /// The sensor as a camera (its projection and optical frame).
    pub fn camera(&self) -> Camera {
        Camera {
            name: self.name.clone(),
            intrinsics: self.intrinsics,
            mount: Mount::Site {
                eye_m: self.eye_m,
                target_m: self.target_m,
            },
            rate_hz: self.rate_hz,
            sdp: None,
        }
    }

    /// The optical frame in the robot's base frame.
    pub fn base_from_sensor(&self) -> Isometry3<f64> {
        self.camera().base_from_camera(0.0)
    }

    /// The time between frames (µs).
    pub fn period_us(&self) -> u64 {
        (1e6 / self.rate_hz) as u64
    }

    /// The RMS depth error at `z_m` (0 without noise).
    pub fn sigma_m(&self, z_m: f64) -> f64 {
        self.noise
            .map_or(0.0, |n| n.sigma_m(self.intrinsics.fx_px, z_m))
    }

    /// Checks the numbers; names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        self.camera()
            .validate()
            .map_err(|e| format!("depth sensor {e}"))?;
        let [near, far] = self.range_m;
        if !(near.is_finite() && far.is_finite() && 0.05 <= near && near < far && far <= 60.0) {
            return Err(format!(
                "depth sensor {}: range_m {:?} must rise within [0.05, 60]",
                self.name, self.range_m
            ));
        }
        if let Some(n) = self.noise {
            let ok =
                (0.01..=2.0).contains(&n.baseline_m) && (0.0..=5.0).contains(&n.disparity_sigma_px);
            if !ok {
                return Err(format!(
                    "depth sensor {}: noise needs baseline_m in [0.01, 2] and disparity_sigma_px in [0, 5]",
                    self.name
                ));
            }
        }
        Ok(())
    }

    /// Adds the sensor's noise to exact depths (z, m; NaN: no return) and drops what lies
    /// outside its range. The error lies along each pixel's ray, as a stereo camera's does.
    pub fn measure(&self, exact_m: &mut [f32], rng: &mut impl Rng) {
        let [near, far] = self.range_m;
        for z in exact_m.iter_mut() {
            let mut v = f64::from(*z);
            if v.is_finite() {
                v += self.sigma_m(v) * normal(rng);
            }
            *z = if v.is_finite() && (near..=far).contains(&v) {
                v as f32
            } else {
                f32::NAN
            };
        }
    }
}

/// One standard normal draw (Box–Muller).
fn normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng as _;

    #[test]
    fn the_error_grows_with_the_square_of_the_distance() {
        let s = DepthSensor::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for z in [1.5f32, 3.0] {
            let mut v = vec![z; 20_000];
            s.measure(&mut v, &mut rng);
            let rms = (v
                .iter()
                .map(|x| (f64::from(*x) - f64::from(z)).powi(2))
                .sum::<f64>()
                / v.len() as f64)
                .sqrt();
            let want = s.sigma_m(f64::from(z));
            assert!(
                (rms / want - 1.0).abs() < 0.03,
                "{z} m: {rms} against {want}"
            );
        }
        assert!((s.sigma_m(3.0) / s.sigma_m(1.5) - 4.0).abs() < 1e-9);
    }

    #[test]
    fn out_of_range_and_bad_numbers_are_refused() {
        let mut s = DepthSensor::default();
        assert!(s.validate().is_ok());
        s.range_m = [2.0, 1.0];
        assert!(s.validate().unwrap_err().contains("range_m"));
        let s = DepthSensor {
            noise: Some(StereoNoise {
                baseline_m: f64::NAN,
                disparity_sigma_px: 0.1,
            }),
            ..DepthSensor::default()
        };
        assert!(s.validate().unwrap_err().contains("baseline_m"));
    }
}
