//! Cylinder geometry: pin-to-pin length from joint angle and back, exactly, and the speed maps.
//!
//! Boom, arm and gripper cylinders span one revolute joint (a pin triangle, law of cosines).
//! The wrist cylinder drives the closed loop arm — knighthead — gripper rods — fixed plate (a
//! four-bar solved by two circle intersections with fixed assembly branches).

use nalgebra::{Matrix4, Vector2, Vector4};

use crate::description::CylinderDescription;

/// A length or stroke the cylinder cannot take, or a pose its linkage cannot assemble in.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CylinderError {
    #[error("{cylinder} cylinder length {length_m:.6} m is outside [{min_m:.6}, {max_m:.6}] m")]
    LengthOutOfRange {
        cylinder: &'static str,
        length_m: f64,
        min_m: f64,
        max_m: f64,
    },
    #[error("{cylinder} linkage cannot close at this {what}")]
    CannotClose {
        cylinder: &'static str,
        what: &'static str,
    },
    #[error("{cylinder} cylinder: {what} is not a finite number")]
    NotFinite {
        cylinder: &'static str,
        what: &'static str,
    },
}

/// The cylinder body: its length range and hydraulics-relevant sizes.
#[derive(Clone, Copy, Debug)]
pub struct CylinderBody {
    pub name: &'static str,
    pub retracted_length_m: f64,
    pub stroke_m: f64,
    pub max_speed_m_s: f64,
    pub bore_m: f64,
    pub rod_diameter_m: f64,
}

impl CylinderBody {
    pub fn new(name: &'static str, d: &CylinderDescription) -> Self {
        Self {
            name,
            retracted_length_m: d.retracted_length_m,
            stroke_m: d.stroke_m,
            max_speed_m_s: d.max_speed_m_s,
            bore_m: d.bore_m,
            rod_diameter_m: d.rod_diameter_m,
        }
    }

    pub fn extended_length_m(&self) -> f64 {
        self.retracted_length_m + self.stroke_m
    }

    /// Stroke (extension beyond retracted) of a pin-to-pin length; not checked.
    pub fn stroke_of(&self, length_m: f64) -> f64 {
        length_m - self.retracted_length_m
    }

    pub fn contains_length(&self, length_m: f64) -> bool {
        (self.retracted_length_m..=self.extended_length_m()).contains(&length_m)
    }

    /// The pin-to-pin length of a stroke, which must be within [0, stroke_m].
    pub fn length_of_stroke(&self, stroke_m: f64) -> Result<f64, CylinderError> {
        if !stroke_m.is_finite() {
            return Err(CylinderError::NotFinite {
                cylinder: self.name,
                what: "stroke",
            });
        }
        let length_m = self.retracted_length_m + stroke_m;
        if self.contains_length(length_m) {
            Ok(length_m)
        } else {
            Err(self.out_of_range(length_m))
        }
    }

    pub(crate) fn out_of_range(&self, length_m: f64) -> CylinderError {
        CylinderError::LengthOutOfRange {
            cylinder: self.name,
            length_m,
            min_m: self.retracted_length_m,
            max_m: self.extended_length_m(),
        }
    }
}

/// A cylinder across one revolute joint: L(θ)² = p + m·cos(θ − θ0), exactly.
///
/// `L²` is affine in (cos θ, sin θ) for any rotation about a fixed axis, so three samples of the
/// real transform (θ = 0, π/2, π) give p, m and θ0 with no separate geometry to drift from the
/// chain. The branch — which side of θ0 the joint works on — is fixed by the joint's range.
#[derive(Clone, Copy, Debug)]
pub struct PinTriangle {
    p_m2: f64,
    m_m2: f64,
    theta0_rad: f64,
    /// +1 when the working range lies in (θ0, θ0 + π), −1 when in (θ0 − π, θ0).
    branch: f64,
    /// Centre of the working range, used to pick the right turn when inverting.
    center_rad: f64,
}

impl PinTriangle {
    /// From the child-to-parent transform of the joint and the two pins (parent, child frame).
    pub fn new(
        parent_from_child: impl Fn(f64) -> Matrix4<f64>,
        barrel_parent_m: [f64; 2],
        rod_child_m: [f64; 2],
    ) -> Self {
        let a = Vector4::new(barrel_parent_m[0], barrel_parent_m[1], 0.0, 1.0);
        let b = Vector4::new(rod_child_m[0], rod_child_m[1], 0.0, 1.0);
        let l2 = |theta: f64| (parent_from_child(theta) * b - a).norm_squared();
        let (l0, l90, l180) = (
            l2(0.0),
            l2(core::f64::consts::FRAC_PI_2),
            l2(core::f64::consts::PI),
        );
        let p = 0.5 * (l0 + l180);
        let q = 0.5 * (l0 - l180);
        let r = l90 - p;
        Self {
            p_m2: p,
            m_m2: q.hypot(r),
            theta0_rad: r.atan2(q),
            branch: 1.0,
            center_rad: 0.0,
        }
    }

    /// Fixes the branch and turn from the joint's working range; fails if the range crosses a
    /// dead point (the cylinder in line with the joint), where the angle is not a function of
    /// the length.
    pub fn with_range(mut self, lower_rad: f64, upper_rad: f64) -> Option<Self> {
        let side = |theta: f64| (theta - self.theta0_rad).sin();
        let (sl, su) = (side(lower_rad), side(upper_rad));
        let mid = side(0.5 * (lower_rad + upper_rad));
        if sl * su <= 0.0 || sl * mid <= 0.0 || upper_rad - lower_rad >= core::f64::consts::PI {
            return None;
        }
        self.branch = sl.signum();
        self.center_rad = 0.5 * (lower_rad + upper_rad);
        Some(self)
    }

    pub fn length_m(&self, theta_rad: f64) -> f64 {
        (self.p_m2 + self.m_m2 * (theta_rad - self.theta0_rad).cos())
            .max(0.0)
            .sqrt()
    }

    /// dL/dθ in m/rad.
    pub fn dlength_dangle(&self, theta_rad: f64) -> f64 {
        let l = self.length_m(theta_rad);
        -self.m_m2 * (theta_rad - self.theta0_rad).sin() / (2.0 * l)
    }

    /// The joint angle on the working branch that gives this length, if the pins can span it.
    pub fn angle_rad(&self, length_m: f64) -> Option<f64> {
        let cos = (length_m * length_m - self.p_m2) / self.m_m2;
        if !(-1.0..=1.0).contains(&cos) {
            return None;
        }
        let raw = self.theta0_rad + self.branch * cos.acos();
        // Nearest turn to the working range.
        let turns = ((self.center_rad - raw) / core::f64::consts::TAU).round();
        Some(raw + turns * core::f64::consts::TAU)
    }
}

/// The wrist four-bar in the arm frame's plane.
#[derive(Clone, Copy, Debug)]
pub struct WristFourBar {
    /// Wrist pin (fixed plate's pivot) in the arm frame.
    pub wrist_pin_m: Vector2<f64>,
    pub knighthead_pivot_m: Vector2<f64>,
    pub knighthead_length_m: f64,
    pub rod_length_m: f64,
    /// Gripper-rod pin on the fixed plate, in plate coordinates.
    pub rod_pin_plate_m: Vector2<f64>,
    /// Wrist cylinder's barrel pin on the arm.
    pub barrel_pin_m: Vector2<f64>,
    pub knuckle_side: f64,
    /// Branches of the inverse solution, fixed from the working range.
    cylinder_side: f64,
    plate_side: f64,
}

/// Where the wrist linkage's moving points are, in the arm frame.
#[derive(Clone, Copy, Debug)]
pub struct WristLinkagePose {
    pub length_m: f64,
    pub knuckle_m: Vector2<f64>,
    pub plate_pin_m: Vector2<f64>,
}

/// −1, 0 or +1; exact zero marks a dead point.
fn sign(v: f64) -> i8 {
    if v > 0.0 {
        1
    } else if v < 0.0 {
        -1
    } else {
        0
    }
}

fn cross(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Intersection of circles (c0, r0) and (c1, r1) on the given side of the line c0 → c1.
fn circle_intersection(
    c0: Vector2<f64>,
    r0: f64,
    c1: Vector2<f64>,
    r1: f64,
    side: f64,
) -> Option<Vector2<f64>> {
    let d_vec = c1 - c0;
    let d = d_vec.norm();
    if d == 0.0 || d > r0 + r1 || d < (r0 - r1).abs() {
        return None;
    }
    let a = (r0 * r0 - r1 * r1 + d * d) / (2.0 * d);
    let h = (r0 * r0 - a * a).max(0.0).sqrt();
    let u = d_vec / d;
    let perp = Vector2::new(-u.y, u.x);
    Some(c0 + u * a + perp * (side * h))
}

/// Plate rotation in arm-frame coordinates: the plate frame is the arm frame turned by Rz(−ψ).
fn rotate_neg(v: Vector2<f64>, psi_rad: f64) -> Vector2<f64> {
    let (s, c) = psi_rad.sin_cos();
    Vector2::new(c * v.x + s * v.y, -s * v.x + c * v.y)
}

impl WristFourBar {
    pub fn new(
        wrist_pin_m: Vector2<f64>,
        knighthead_pivot_m: Vector2<f64>,
        knighthead_length_m: f64,
        rod_length_m: f64,
        rod_pin_plate_m: Vector2<f64>,
        barrel_pin_m: Vector2<f64>,
        knuckle_side: f64,
    ) -> Self {
        Self {
            wrist_pin_m,
            knighthead_pivot_m,
            knighthead_length_m,
            rod_length_m,
            rod_pin_plate_m,
            barrel_pin_m,
            knuckle_side,
            cylinder_side: 1.0,
            plate_side: 1.0,
        }
    }

    /// The linkage at wrist pitch ψ (plate relative to the arm), or `None` if it cannot close.
    pub fn pose(&self, psi_rad: f64) -> Option<WristLinkagePose> {
        let plate_pin = self.wrist_pin_m + rotate_neg(self.rod_pin_plate_m, psi_rad);
        let knuckle = circle_intersection(
            self.knighthead_pivot_m,
            self.knighthead_length_m,
            plate_pin,
            self.rod_length_m,
            self.knuckle_side,
        )?;
        Some(WristLinkagePose {
            length_m: (knuckle - self.barrel_pin_m).norm(),
            knuckle_m: knuckle,
            plate_pin_m: plate_pin,
        })
    }

    fn sides(&self, pose: &WristLinkagePose) -> (i8, i8) {
        let c = self.barrel_pin_m;
        let k = self.knighthead_pivot_m;
        let n = pose.knuckle_m;
        let w = self.wrist_pin_m;
        (
            sign(cross(k - c, n - c)),
            sign(cross(w - n, pose.plate_pin_m - n)),
        )
    }

    /// Fixes the inverse branches from the working range, sampled densely; fails if the linkage
    /// cannot close anywhere in it, passes a dead point, or its length is not monotonic.
    pub fn with_range(mut self, lower_rad: f64, upper_rad: f64) -> Result<Self, &'static str> {
        const SAMPLES: usize = 256;
        let mut sides = None;
        let mut previous_length: Option<f64> = None;
        let mut direction = 0_i8;
        for i in 0..=SAMPLES {
            let psi = lower_rad + (upper_rad - lower_rad) * (i as f64) / (SAMPLES as f64);
            let pose = self
                .pose(psi)
                .ok_or("cannot close within the wrist range")?;
            let s = self.sides(&pose);
            if s.0 == 0 || s.1 == 0 || sides.is_some_and(|prev| prev != s) {
                return Err("passes a dead point within the wrist range");
            }
            sides = Some(s);
            if let Some(prev) = previous_length {
                let step = sign(pose.length_m - prev);
                if step == 0 || (direction != 0 && step != direction) {
                    return Err("cylinder length is not monotonic over the wrist range");
                }
                direction = step;
            }
            previous_length = Some(pose.length_m);
        }
        let (cylinder_side, plate_side) = sides.ok_or("empty wrist range")?;
        self.cylinder_side = f64::from(cylinder_side);
        self.plate_side = f64::from(plate_side);
        Ok(self)
    }

    /// Wrist pitch ψ from the cylinder's pin-to-pin length, on the assembly branch.
    pub fn angle_rad(&self, length_m: f64) -> Option<f64> {
        // `circle_intersection`'s side is the sign of (c1 − c0) × (x − c0), the same convention
        // in which the branches were recorded.
        let knuckle = circle_intersection(
            self.barrel_pin_m,
            length_m,
            self.knighthead_pivot_m,
            self.knighthead_length_m,
            self.cylinder_side,
        )?;
        let plate_pin = circle_intersection(
            knuckle,
            self.rod_length_m,
            self.wrist_pin_m,
            self.rod_pin_plate_m.norm(),
            self.plate_side,
        )?;
        let rel = plate_pin - self.wrist_pin_m;
        // rel = Rz(−ψ)·u  ⇒  ψ = angle(u) − angle(rel).
        let psi = self.rod_pin_plate_m.y.atan2(self.rod_pin_plate_m.x) - rel.y.atan2(rel.x);
        Some(wrap_pi(psi))
    }

    /// dL/dψ in m/rad, from the linkage's instantaneous velocities.
    pub fn dlength_dangle(&self, psi_rad: f64) -> Option<f64> {
        let pose = self.pose(psi_rad)?;
        // Plate pin velocity for unit ψ̇: the plate turns by −ψ in arm coordinates.
        let r = pose.plate_pin_m - self.wrist_pin_m;
        let v_plate = Vector2::new(r.y, -r.x);
        let kn = pose.knuckle_m - self.knighthead_pivot_m;
        let kn_perp = Vector2::new(-kn.y, kn.x);
        let rod = pose.knuckle_m - pose.plate_pin_m;
        let denom = kn_perp.dot(&rod);
        if denom.abs() < 1e-12 {
            return None;
        }
        let lambda = v_plate.dot(&rod) / denom;
        let v_knuckle = kn_perp * lambda;
        let cyl = pose.knuckle_m - self.barrel_pin_m;
        Some(v_knuckle.dot(&cyl) / cyl.norm())
    }
}

/// Wraps an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let tau = core::f64::consts::TAU;
    let w = a - tau * (a / tau).round();
    if w <= -core::f64::consts::PI {
        w + tau
    } else {
        w
    }
}
