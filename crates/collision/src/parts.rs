//! The nine parts of the paper's section II, the brick and the work surface, generated as
//! closed meshes from the robot description, each in its own link frame with its joint point at
//! the origin.
//!
//! Every part is a union of closed shells: box sections between pins, a boss around every pin,
//! cheek plates, and gear blanks with teeth for the two fingers. Dimensions come from
//! `robot.toml` (`chain`, `linkage`, `cylinders`, `gripper`, `parts`), so geometry and
//! kinematics cannot drift apart.

use kinematics::{Part, RobotDescription};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::mesh::{TriMesh, bar, circle, rect};

/// Polygon resolution of bosses and round parts.
const ROUND_SEGMENTS: usize = 24;
/// How far a boss stands out of the plates or section it passes through, each side.
const BOSS_PROUD_M: f64 = 0.002;

/// The meshes: the robot's parts in the order of the paper's list ([`Part::ALL`]), then brick
/// and work surface.
pub const PART_NAMES: [&str; 11] = [
    Part::ALL[0].mesh_name(),
    Part::ALL[1].mesh_name(),
    Part::ALL[2].mesh_name(),
    Part::ALL[3].mesh_name(),
    Part::ALL[4].mesh_name(),
    Part::ALL[5].mesh_name(),
    Part::ALL[6].mesh_name(),
    Part::ALL[7].mesh_name(),
    Part::ALL[8].mesh_name(),
    "brick",
    "work_surface",
];

/// One generated mesh.
#[derive(Clone, Debug)]
pub struct PartMesh {
    pub name: &'static str,
    pub mesh: TriMesh,
}

/// Builds a part in the x–y plane of motion, z across it.
struct Builder {
    mesh: TriMesh,
}

impl Builder {
    fn new() -> Self {
        Self {
            mesh: TriMesh::default(),
        }
    }

    fn prism(&mut self, outline: &[[f64; 2]], z0: f64, z1: f64) -> &mut Self {
        self.mesh.add_prism(outline, z0, z1, &Isometry3::identity());
        self
    }

    /// A box section from a to b, centred across the plane.
    fn section(&mut self, a: [f64; 2], b: [f64; 2], height: f64, width: f64) -> &mut Self {
        self.prism(&bar(a, b, 0.5 * height), -0.5 * width, 0.5 * width)
    }

    /// A boss around a pin, standing `BOSS_PROUD_M` proud of the `width` it sits in. (Flush
    /// bosses would share edges with the section around them once STL merges vertices.)
    fn boss(&mut self, c: [f64; 2], radius: f64, width: f64) -> &mut Self {
        let half = 0.5 * width + BOSS_PROUD_M;
        self.prism(&circle(c, radius, ROUND_SEGMENTS), -half, half)
    }

    /// A pair of cheek plates from a to b, either side of a gap of `gap` across the plane.
    fn cheeks(&mut self, a: [f64; 2], b: [f64; 2], height: f64, gap: f64, t: f64) -> &mut Self {
        let outline = bar(a, b, 0.5 * height);
        self.prism(&outline, 0.5 * gap, 0.5 * gap + t);
        self.prism(&outline, -0.5 * gap - t, -0.5 * gap)
    }

    /// A box with its y axis along the given frame's y.
    fn block(&mut self, center: [f64; 3], size: [f64; 3]) -> &mut Self {
        let [cx, cy, cz] = center;
        let [sx, sy, sz] = size;
        self.prism(
            &rect(cx - 0.5 * sx, cx + 0.5 * sx, cy - 0.5 * sy, cy + 0.5 * sy),
            cz - 0.5 * sz,
            cz + 0.5 * sz,
        )
    }

    /// A vertical (y-axis) cylinder.
    fn column(&mut self, center_xz: [f64; 2], radius: f64, y0: f64, y1: f64) -> &mut Self {
        // A z-prism turned so that its axis is y: (x, y, z) ↦ (x, −z, y)... keeping it proper.
        let frame = Isometry3::from_parts(
            Translation3::new(center_xz[0], 0.0, center_xz[1]),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -core::f64::consts::FRAC_PI_2),
        );
        self.mesh.add_prism(
            &circle([0.0, 0.0], radius, ROUND_SEGMENTS * 2),
            y0,
            y1,
            &frame,
        );
        self
    }

    /// A gear blank with teeth, star-shaped about its centre.
    fn gear(&mut self, pitch_radius: f64, teeth: u32, phase: f64, width: f64) -> &mut Self {
        let module = 2.0 * pitch_radius / f64::from(teeth);
        let (r_root, r_tip) = (pitch_radius - 1.25 * module, pitch_radius + module);
        let mut outline = Vec::with_capacity(teeth as usize * 4);
        for k in 0..teeth {
            let a0 = phase + core::f64::consts::TAU * f64::from(k) / f64::from(teeth);
            let step = core::f64::consts::TAU / f64::from(teeth);
            for (frac, r) in [(0.0, r_root), (0.2, r_tip), (0.45, r_tip), (0.65, r_root)] {
                let a = a0 + frac * step;
                outline.push([r * a.cos(), r * a.sin()]);
            }
        }
        self.prism(&outline, -0.5 * width, 0.5 * width)
    }

    fn done(&mut self, name: &'static str) -> PartMesh {
        PartMesh {
            name,
            mesh: std::mem::take(&mut self.mesh),
        }
    }
}

fn xy(v: [f64; 3]) -> [f64; 2] {
    [v[0], v[1]]
}

/// Generates every part from a description: the robot's in [`Part::ALL`]'s order, then brick
/// and work surface.
pub fn generate(d: &RobotDescription) -> Vec<PartMesh> {
    type Build = fn(&RobotDescription, &mut Builder);
    let robot: [(Part, Build); 9] = [
        (Part::Base, base),
        (Part::Swing, swing),
        (Part::Boom, boom),
        (Part::Arm, arm),
        (Part::FixedPlate, fixed_plate),
        (Part::UpperGripper, upper_gripper),
        (Part::LowerGripper, lower_gripper),
        (Part::GripperRods, gripper_rods),
        (Part::Knighthead, knighthead),
    ];
    let mut b = Builder::new();
    let mut parts: Vec<PartMesh> = robot
        .iter()
        .map(|(part, build)| {
            build(d, &mut b);
            b.done(part.mesh_name())
        })
        .collect();
    // Brick: origin at the centre of its bottom face. Work surface: top face at y = 0.
    let p = &d.parts;
    let [bl, bh, bw] = p.brick_size_m;
    b.block([0.0, 0.5 * bh, 0.0], [bl, bh, bw]);
    parts.push(b.done("brick"));
    let [sx, sz] = p.surface_size_m;
    b.block(
        [0.0, -0.5 * p.surface_thickness_m, 0.0],
        [sx, p.surface_thickness_m, sz],
    );
    parts.push(b.done("work_surface"));
    parts
}

/// The clear width between the fixed plate's cheeks, where the fingers turn.
fn finger_gap_m(d: &RobotDescription) -> f64 {
    d.parts.finger_section_m[1] + 0.004
}

/// Base (frame 0, on the floor): undercarriage block and the slewing ring up to joint 1.
fn base(d: &RobotDescription, b: &mut Builder) {
    let p = &d.parts;
    let a1 = d.chain.a1_m;
    let base_h = p.base_size_m[1];
    b.block([a1[0], 0.5 * base_h, a1[2]], p.base_size_m);
    if a1[1] > base_h {
        b.column([a1[0], a1[2]], p.slew_ring_radius_m, base_h, a1[1]);
    }
}

/// Swing (frame 1, at the bearing): turntable, cab, boom-foot lugs and the boom cylinder's.
fn swing(d: &RobotDescription, b: &mut Builder) {
    let p = &d.parts;
    let (r, t) = (p.boss_radius_m, p.plate_thickness_m);
    let [tx, ty, tz] = p.turntable_size_m;
    b.block(
        [0.5 * tx - p.slew_ring_radius_m, 0.5 * ty, 0.0],
        [tx, ty, tz],
    );
    let [cx, cy, cz] = p.cab_size_m;
    b.block(
        [-p.slew_ring_radius_m + 0.5 * cx, ty + 0.5 * cy, 0.0],
        [cx, cy, cz],
    );
    let foot = xy(d.chain.a2_m);
    let boom_w = p.boom_section_m[1];
    b.cheeks([foot[0], ty * 0.5], foot, 2.0 * r, boom_w, t)
        .boss(foot, r, boom_w + 2.0 * t);
    let barrel = d.cylinders.boom.barrel_pin_m;
    b.cheeks([barrel[0], ty * 0.5], barrel, 2.0 * r, boom_w * 0.5, t)
        .boss(barrel, r, boom_w * 0.5 + 2.0 * t);
}

/// Boom (frame 2, at the foot pin) to the boom-tip pin, with the cylinder lugs.
fn boom(d: &RobotDescription, b: &mut Builder) {
    let (p, c) = (&d.parts, &d.cylinders);
    let (r, t) = (p.boss_radius_m, p.plate_thickness_m);
    let tip = xy(d.chain.a3_m);
    let [bh, bw] = p.boom_section_m;
    b.section([0.0, 0.0], tip, bh, bw)
        .boss([0.0, 0.0], 0.5 * bh, bw)
        .boss(tip, 0.5 * bh, bw);
    for pin in [c.boom.rod_pin_m.unwrap_or_default(), c.arm.barrel_pin_m] {
        let root = closest_on_segment([0.0, 0.0], tip, pin);
        b.section(root, pin, 2.0 * r, t * 2.0)
            .boss(pin, r, bw * 0.5);
    }
}

/// Arm (frame 3, at the boom-tip pin) to the wrist pin, with its lever and lugs.
fn arm(d: &RobotDescription, b: &mut Builder) {
    let (p, c) = (&d.parts, &d.cylinders);
    let (r, t) = (p.boss_radius_m, p.plate_thickness_m);
    let wrist = xy(d.chain.a4_m);
    let [ah, aw] = p.arm_section_m;
    let lever = c.arm.rod_pin_m.unwrap_or_default();
    b.section(lever, wrist, ah, aw)
        .boss([0.0, 0.0], 0.5 * ah + t, aw + 2.0 * t)
        .boss(lever, r, aw)
        .boss(wrist, 0.5 * ah, aw);
    for pin in [c.wrist.barrel_pin_m, d.linkage.knighthead_pivot_arm_m] {
        let root = closest_on_segment(lever, wrist, pin);
        b.section(root, pin, 2.0 * r, t * 2.0)
            .boss(pin, r, aw * 0.5);
    }
}

/// Fixed plate (plate frame, at the wrist pin): cheeks holding both finger hinges, the
/// gripper rods' pin and the gripper cylinder's barrel.
fn fixed_plate(d: &RobotDescription, b: &mut Builder) {
    let p = &d.parts;
    let (r, t) = (p.boss_radius_m, p.plate_thickness_m);
    let gap = finger_gap_m(d);
    let hinge_lower = [d.gripper.gear_center_distance_m, 0.0];
    let (rods, barrel) = (d.linkage.rod_pin_plate_m, d.cylinders.gripper.barrel_pin_m);
    for pin in [hinge_lower, rods, barrel] {
        b.cheeks([0.0, 0.0], pin, 2.0 * r, gap, t);
    }
    for pin in [[0.0, 0.0], hinge_lower, rods, barrel] {
        b.boss(pin, r, gap + 2.0 * t);
    }
}

/// A finger (its own frame, at its hinge): blade along −y to the fingertip, a pad on the
/// inner (+x) side at the tip, and its gear.
fn finger(d: &RobotDescription, b: &mut Builder, pitch_radius: f64, teeth: u32, phase: f64) {
    let p = &d.parts;
    let [ft, fw] = p.finger_section_m;
    let tip = xy(d.chain.a5_m);
    let pad_y0 = tip[1];
    let pad_y1 = tip[1] + p.pad_length_m.copysign(-tip[1]);
    b.section([0.0, 0.0], tip, ft, fw)
        .prism(
            &rect(
                0.0,
                0.5 * ft + p.pad_height_m,
                pad_y0.min(pad_y1),
                pad_y0.max(pad_y1),
            ),
            -0.5 * fw,
            0.5 * fw,
        )
        .gear(pitch_radius, teeth, phase, fw * 0.6);
}

/// The upper finger, with the gripper cylinder's lever.
fn upper_gripper(d: &RobotDescription, b: &mut Builder) {
    let p = &d.parts;
    let g = d.gripper.gear_ratio;
    let d_gear = d.gripper.gear_center_distance_m;
    finger(d, b, d_gear * g / (1.0 + g), p.gear_teeth, 0.0);
    let lever_pin = d.cylinders.gripper.rod_pin_m.unwrap_or_default();
    b.section(
        [0.0, 0.0],
        lever_pin,
        2.0 * p.boss_radius_m,
        p.plate_thickness_m,
    )
    .boss(
        lever_pin,
        p.boss_radius_m * 0.8,
        p.finger_section_m[1] * 0.5,
    );
}

/// The lower finger, its gear meshing with the upper's.
fn lower_gripper(d: &RobotDescription, b: &mut Builder) {
    let g = d.gripper.gear_ratio;
    let teeth = ((f64::from(d.parts.gear_teeth) / g).round() as u32).max(6);
    finger(
        d,
        b,
        d.gripper.gear_center_distance_m / (1.0 + g),
        teeth,
        core::f64::consts::PI / f64::from(teeth),
    );
}

/// Paired plates of `length` with bosses at both pins, `spread` apart across the plane.
fn link_plates(d: &RobotDescription, b: &mut Builder, length: f64, spread: f64) {
    let (r, t) = (d.parts.boss_radius_m, d.parts.plate_thickness_m);
    let end = [length, 0.0];
    b.cheeks([0.0, 0.0], end, 1.6 * r, spread, t)
        .boss([0.0, 0.0], 0.8 * r, spread + 2.0 * t)
        .boss(end, 0.8 * r, spread + 2.0 * t);
}

/// Gripper rods (at the knuckle, x towards the plate pin), outside the fixed plate's cheeks.
fn gripper_rods(d: &RobotDescription, b: &mut Builder) {
    let spread = finger_gap_m(d) + 4.0 * d.parts.plate_thickness_m;
    link_plates(d, b, d.linkage.rod_length_m, spread);
}

/// Knighthead (at its pivot, x towards the knuckle), either side of the arm.
fn knighthead(d: &RobotDescription, b: &mut Builder) {
    let spread = d.parts.arm_section_m[1] + 2.0 * d.parts.plate_thickness_m;
    link_plates(d, b, d.linkage.knighthead_length_m, spread);
}

fn closest_on_segment(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> [f64; 2] {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let s = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    [a[0] + s * dx, a[1] + s * dy]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_part_is_closed_and_named() {
        let robot = kinematics::Robot::builtin().unwrap();
        let parts = generate(robot.description());
        let names: Vec<_> = parts.iter().map(|p| p.name).collect();
        assert_eq!(names, PART_NAMES);
        for part in &parts {
            part.mesh.check_closed(part.name).unwrap();
            assert!(part.mesh.signed_volume_m3() > 0.0, "{}", part.name);
        }
    }
}
