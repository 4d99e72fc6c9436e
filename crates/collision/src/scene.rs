//! The scene: robot, bricks and work surface, updated in place every control tick.
//!
//! Each tick poses the robot's shapes from the kinematic frames, finds the finger–brick
//! contacts, runs the grasp state machine and measures the clearances the daemon's guard
//! needs. After the first ticks nothing allocates: contact and event buffers are reused.
//!
//! Grasp rule: a free brick is grasped when, while the gripper is closing, both fingers touch
//! it (within `TOUCH_TOLERANCE_M`, no deeper than `MAX_GRASP_DEPTH_M`) on opposite faces —
//! contact normals anti-parallel to each other and along one brick axis. A grasped brick
//! moves rigidly with the fixed plate. It is released when the gripper opens past its grasp
//! opening by `RELEASE_MARGIN_RAD`, then settles: it turns onto the face nearest to down,
//! drops onto the highest surface beneath it (work surface or another brick), and tips over
//! the supporting brick's edge when its centre lies beyond it.

use kinematics::{Part, Robot, RobotFrames};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use parry3d_f64::bounding_volume::BoundingVolume;
use parry3d_f64::math::{Pose as ParryPose, Vector};
use parry3d_f64::query::epa::EPA;
use parry3d_f64::query::gjk::{self, CsoPoint, GJKResult, VoronoiSimplex};
use parry3d_f64::query::{self, ShapeCastOptions};
use parry3d_f64::shape::{Ball, Cuboid, HalfSpace, Shape, SupportMap};
use serde::Serialize;

use crate::mesh::{MeshError, TriMesh};
use crate::shapes::{PartShape, Piece, to_parry};

/// A finger touches the brick when closer than this.
pub const TOUCH_TOLERANCE_M: f64 = 1.0e-3;
/// Deeper than this is passing through, not pressing.
pub const MAX_GRASP_DEPTH_M: f64 = 0.015;
/// Normals closer than this to anti-parallel count as opposite faces (cos 30°).
const OPPOSITE_COS: f64 = 0.866;
pub const RELEASE_MARGIN_RAD: f64 = 0.5 * core::f64::consts::PI / 180.0;
/// Contacts are looked for this far out, so that distances are reported before touching.
const PREDICTION_M: f64 = 0.01;
/// Clearances are exact up to this distance; beyond it they are the (smaller) gap between
/// bounding boxes, which is all a guard that acts within centimetres needs.
pub const EXACT_CLEARANCE_M: f64 = 0.3;

/// One finger–brick contact.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Contact {
    pub finger: Part,
    pub brick: usize,
    /// On the brick's surface, base frame.
    pub point_m: [f64; 3],
    /// Brick's outward normal at the contact (pointing at the finger).
    pub normal: [f64; 3],
    /// Penetration depth; negative is a gap.
    pub depth_m: f64,
}

/// Clearances for the guard, metres (0 when touching or penetrating).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Clearances {
    pub gripper_surface_m: f64,
    pub arm_surface_m: f64,
    pub gripper_boom_m: f64,
    /// Fingertips to the arm.
    pub gripper_arm_m: f64,
    /// Gripper to the swing and base.
    pub gripper_base_m: f64,
    /// Arm to the swing and base.
    pub arm_base_m: f64,
}

impl Clearances {
    /// Nothing near: where no pose is known (before the first telemetry, or a replay that did
    /// not record them).
    pub const FAR: Self = Self {
        gripper_surface_m: f64::INFINITY,
        arm_surface_m: f64::INFINITY,
        gripper_boom_m: f64::INFINITY,
        gripper_arm_m: f64::INFINITY,
        gripper_base_m: f64::INFINITY,
        arm_base_m: f64::INFINITY,
    };

    /// The nearest approach to the work surface, by gripper or arm.
    pub fn surface_m(&self) -> f64 {
        self.gripper_surface_m.min(self.arm_surface_m)
    }

    /// The nearest approach of the machine to itself.
    pub fn machine_m(&self) -> f64 {
        self.gripper_boom_m
            .min(self.gripper_arm_m)
            .min(self.gripper_base_m)
            .min(self.arm_base_m)
    }

    pub fn min_m(&self) -> f64 {
        [
            self.gripper_surface_m,
            self.arm_surface_m,
            self.gripper_boom_m,
            self.gripper_arm_m,
            self.gripper_base_m,
            self.arm_base_m,
        ]
        .into_iter()
        .fold(f64::INFINITY, f64::min)
    }
}

/// What happened to a brick this tick.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum GraspEvent {
    Grasped { brick: usize },
    Released { brick: usize, tipped: bool },
}

/// A brick's frame from its pose as configurations, the simulator and the site's registration
/// state it: x, y, z of its bottom face's centre (m, base frame, y up) and yaw about +y (rad).
pub fn base_from_brick(pose: &[f64; 4]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(pose[0], pose[1], pose[2]),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pose[3]),
    )
}

/// A brick's pose (x, y, z, yaw about +y) from its frame: the inverse of [`base_from_brick`]
/// for a brick that rests level.
pub fn brick_pose(base_from_brick: &Isometry3<f64>) -> [f64; 4] {
    let t = base_from_brick.translation.vector;
    let x = base_from_brick.rotation * Vector3::x();
    [t.x, t.y, t.z, (-x.z).atan2(x.x)]
}

/// A brick's state.
#[derive(Clone, Copy, Debug)]
pub struct Brick {
    /// Pose of the brick's frame (origin at the centre of its bottom face).
    pub base_from_brick: Isometry3<f64>,
    grasp: Option<Grasp>,
}

#[derive(Clone, Copy, Debug)]
struct Grasp {
    plate_from_brick: Isometry3<f64>,
    opening_rad: f64,
}

impl Brick {
    pub fn is_grasped(&self) -> bool {
        self.grasp.is_some()
    }
}

/// The result of one update, borrowed from the scene.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    pub contacts: Vec<Contact>,
    pub clearances: Clearances,
    pub grasped: Option<usize>,
    pub events: Vec<GraspEvent>,
}

/// Robot, bricks and work surface.
#[derive(Debug)]
pub struct Scene {
    links: [PartShape; 7],
    brick_half_m: Vector3<f64>,
    brick_shape: Cuboid,
    surface: HalfSpace,
    fingertip: Ball,
    bricks: Vec<Brick>,
    poses: [ParryPose; 7],
    last_opening_rad: Option<f64>,
    report: Report,
    query: ContactQuery,
}

/// GJK with EPA for penetration, keeping EPA's buffers between queries: parry's one-shot
/// `query::contact` builds a fresh EPA (and allocates) for every penetrating pair.
#[derive(Default)]
struct ContactQuery {
    simplex: VoronoiSimplex,
    epa: EPA,
}

impl core::fmt::Debug for ContactQuery {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("ContactQuery")
    }
}

impl ContactQuery {
    /// (point on shape 1, shape 1's outward normal, signed distance), world frame, when the
    /// shapes are within `prediction` of each other.
    fn contact<G1, G2>(
        &mut self,
        pos1: &ParryPose,
        g1: &G1,
        pos2: &ParryPose,
        g2: &G2,
        prediction: f64,
    ) -> Option<(Vector, Vector, f64)>
    where
        G1: SupportMap,
        G2: SupportMap,
    {
        let pos12 = pos1.inv_mul(pos2);
        let dir = pos12.translation.try_normalize().unwrap_or(Vector::X);
        self.simplex
            .reset(CsoPoint::from_shapes(&pos12, g1, g2, dir));
        let (p1, p2_1, n1) =
            match gjk::closest_points(&pos12, g1, g2, prediction, true, &mut self.simplex) {
                GJKResult::ClosestPoints(p1, p2_1, n1) => (p1, p2_1, n1),
                GJKResult::Intersection => {
                    self.epa.closest_points(&pos12, g1, g2, &self.simplex)?
                }
                GJKResult::NoIntersection(_) | GJKResult::Proximity(_) => return None,
            };
        let dist = (p2_1 - p1).dot(n1);
        Some((pos1 * p1, pos1.rotation * n1, dist))
    }
}

fn parry_iso(p: &Isometry3<f64>) -> ParryPose {
    let t = p.translation.vector;
    let q = p.rotation;
    ParryPose::from_parts(
        Vector::new(t.x, t.y, t.z),
        parry3d_f64::math::Rot3::from_xyzw(q.i, q.j, q.k, q.w),
    )
}

fn v3(v: Vector) -> [f64; 3] {
    [v.x, v.y, v.z]
}

impl Scene {
    /// Builds the scene's shapes from the robot's part meshes, looked up by name.
    pub fn new(robot: &Robot, mesh: impl Fn(&str) -> Option<TriMesh>) -> Result<Self, MeshError> {
        let shape = |part: Part| {
            let name = part.mesh_name();
            let m = mesh(name).ok_or_else(|| MeshError::Invalid {
                name: name.to_owned(),
                why: "mesh missing".into(),
            })?;
            PartShape::from_mesh(name, &m)
        };
        let links = [
            shape(Part::RIGID_CHAIN[0])?,
            shape(Part::RIGID_CHAIN[1])?,
            shape(Part::RIGID_CHAIN[2])?,
            shape(Part::RIGID_CHAIN[3])?,
            shape(Part::RIGID_CHAIN[4])?,
            shape(Part::RIGID_CHAIN[5])?,
            shape(Part::RIGID_CHAIN[6])?,
        ];
        let p = &robot.description().parts;
        let half = Vector3::new(p.brick_size_m[0], p.brick_size_m[1], p.brick_size_m[2]) * 0.5;
        let finger_pieces = links[5].pieces.len() + links[6].pieces.len();
        Ok(Self {
            links,
            brick_half_m: half,
            brick_shape: Cuboid::new(Vector::new(half.x, half.y, half.z)),
            surface: HalfSpace::new(Vector::new(0.0, 1.0, 0.0)),
            fingertip: Ball::new(0.5 * p.finger_section_m[0] + p.pad_height_m),
            bricks: Vec::new(),
            poses: [ParryPose::IDENTITY; 7],
            last_opening_rad: None,
            query: ContactQuery::default(),
            report: Report {
                contacts: Vec::with_capacity(finger_pieces * 4),
                ..Report::default()
            },
        })
    }

    /// The scene with the generated parts of the robot's own description.
    pub fn generated(robot: &Robot) -> Result<Self, MeshError> {
        let parts = crate::parts::generate(robot.description());
        Self::new(robot, |name| {
            parts
                .iter()
                .find(|p| p.name == name)
                .map(|p| p.mesh.clone())
        })
    }

    /// Adds a brick resting at (x, z) on the surface (or at height y) with a yaw about +y.
    pub fn add_brick(&mut self, position_m: [f64; 3], yaw_rad: f64) -> usize {
        let [x, y, z] = position_m;
        self.bricks.push(Brick {
            base_from_brick: base_from_brick(&[x, y, z, yaw_rad]),
            grasp: None,
        });
        // Room for every finger piece touching every brick, so updates never reallocate.
        let wanted = (self.links[5].pieces.len() + self.links[6].pieces.len()) * self.bricks.len();
        self.report
            .contacts
            .reserve(wanted.saturating_sub(self.report.contacts.len()));
        self.report.events.reserve(2 * self.bricks.len());
        self.bricks.len() - 1
    }

    /// Moves brick `k` to rest at `position_m` with `yaw_rad`, unless it is held or not there.
    pub fn move_brick(&mut self, k: usize, position_m: [f64; 3], yaw_rad: f64) -> bool {
        let Some(b) = self.bricks.get_mut(k).filter(|b| b.grasp.is_none()) else {
            return false;
        };
        let [x, y, z] = position_m;
        b.base_from_brick = base_from_brick(&[x, y, z, yaw_rad]);
        true
    }

    /// Removes brick `k` (later bricks move down one), unless it is held or not there.
    pub fn remove_brick(&mut self, k: usize) -> bool {
        if self.bricks.get(k).is_none_or(|b| b.grasp.is_some()) {
            return false;
        }
        self.bricks.remove(k);
        true
    }

    /// Makes the bricks those at `poses` (x, y, z, yaw each, in order), as a world model that
    /// follows the site has them. A held brick stays where the gripper has it: while one is
    /// held the number of bricks is not changed (false, nothing changed), so that it keeps
    /// its place in the order.
    pub fn set_bricks(&mut self, poses: &[[f64; 4]]) -> bool {
        let holding = self.bricks.iter().any(Brick::is_grasped);
        if holding && poses.len() != self.bricks.len() {
            return false;
        }
        for (k, p) in poses.iter().enumerate() {
            if k < self.bricks.len() {
                self.move_brick(k, [p[0], p[1], p[2]], p[3]);
            } else {
                self.add_brick([p[0], p[1], p[2]], p[3]);
            }
        }
        self.bricks.truncate(poses.len());
        true
    }

    pub fn bricks(&self) -> &[Brick] {
        &self.bricks
    }

    pub fn report(&self) -> &Report {
        &self.report
    }

    fn brick_center(&self, b: &Isometry3<f64>) -> ParryPose {
        parry_iso(&(b * Translation3::new(0.0, self.brick_half_m.y, 0.0)))
    }

    fn pose_links(&mut self, frames: &RobotFrames) {
        for (k, part) in Part::RIGID_CHAIN.iter().enumerate() {
            self.poses[k] = to_parry(&part.base_from_rigid(frames));
        }
    }

    /// Clearances of the robot at a pose, leaving contacts, grasps and bricks as they are: for
    /// looking ahead along a motion without acting it out.
    pub fn clearances_at(&mut self, frames: &RobotFrames) -> Clearances {
        self.pose_links(frames);
        self.clearances(frames)
    }

    /// One tick: pose, contacts, grasp and release, clearances.
    pub fn update(&mut self, frames: &RobotFrames, opening_rad: f64) -> &Report {
        self.pose_links(frames);
        let closing = self
            .last_opening_rad
            .is_some_and(|last| opening_rad < last - 1e-9);
        self.last_opening_rad = Some(opening_rad);
        self.report.contacts.clear();
        self.report.events.clear();

        // Grasped bricks follow the fixed plate.
        let plate = frames.base_from_fixed_plate;
        let plate_iso = Isometry3::from_parts(
            plate.translation,
            UnitQuaternion::from_rotation_matrix(&plate.rotation),
        );
        for b in &mut self.bricks {
            if let Some(g) = b.grasp {
                b.base_from_brick = plate_iso * g.plate_from_brick;
            }
        }

        self.find_contacts();
        self.grasp_and_release(&plate_iso, opening_rad, closing);
        self.report.clearances = self.clearances(frames);
        self.report.grasped = self.bricks.iter().position(Brick::is_grasped);
        &self.report
    }

    fn find_contacts(&mut self) {
        let Self {
            links,
            brick_shape,
            bricks,
            poses,
            report,
            query,
            brick_half_m,
            ..
        } = self;
        for (bi, brick) in bricks.iter().enumerate() {
            let center = brick.base_from_brick * Translation3::new(0.0, brick_half_m.y, 0.0);
            let brick_pose = parry_iso(&center);
            let brick_aabb = brick_shape.compute_aabb(&brick_pose).loosened(PREDICTION_M);
            for (li, link) in [(5, Part::UpperGripper), (6, Part::LowerGripper)] {
                let pose = &poses[li];
                for piece in &links[li].pieces {
                    if !piece.local_aabb.transform_by(pose).intersects(&brick_aabb) {
                        continue;
                    }
                    let Some((point, normal, dist)) =
                        query.contact(&brick_pose, brick_shape, pose, &piece.shape, PREDICTION_M)
                    else {
                        continue;
                    };
                    report.contacts.push(Contact {
                        finger: link,
                        brick: bi,
                        point_m: v3(point),
                        normal: v3(normal),
                        depth_m: -dist,
                    });
                }
            }
        }
    }

    /// The deepest contact of a finger on a brick.
    fn deepest(&self, brick: usize, finger: Part) -> Option<&Contact> {
        self.report
            .contacts
            .iter()
            .filter(|c| c.brick == brick && c.finger == finger)
            .max_by(|a, b| a.depth_m.total_cmp(&b.depth_m))
    }

    fn grasp_and_release(&mut self, plate: &Isometry3<f64>, opening_rad: f64, closing: bool) {
        let holding = self.bricks.iter().any(Brick::is_grasped);
        for bi in 0..self.bricks.len() {
            match self.bricks[bi].grasp {
                Some(g) if opening_rad > g.opening_rad + RELEASE_MARGIN_RAD => {
                    self.bricks[bi].grasp = None;
                    let tipped = self.settle(bi);
                    self.report
                        .events
                        .push(GraspEvent::Released { brick: bi, tipped });
                }
                Some(_) => {}
                None if closing && !holding && self.opposing_grip(bi) => {
                    self.bricks[bi].grasp = Some(Grasp {
                        plate_from_brick: plate.inverse() * self.bricks[bi].base_from_brick,
                        opening_rad,
                    });
                    self.report.events.push(GraspEvent::Grasped { brick: bi });
                    return;
                }
                None => {}
            }
        }
    }

    /// Both fingers press on opposite faces of the brick.
    pub fn opposing_grip(&self, brick: usize) -> bool {
        let (Some(u), Some(l)) = (
            self.deepest(brick, Part::UpperGripper),
            self.deepest(brick, Part::LowerGripper),
        ) else {
            return false;
        };
        let touching =
            |c: &Contact| c.depth_m >= -TOUCH_TOLERANCE_M && c.depth_m <= MAX_GRASP_DEPTH_M;
        if !touching(u) || !touching(l) {
            return false;
        }
        let (nu, nl) = (Vector3::from(u.normal), Vector3::from(l.normal));
        if nu.dot(&nl) > -OPPOSITE_COS {
            return false;
        }
        let rot = self.bricks[brick].base_from_brick.rotation;
        (0..3).any(|k| {
            let axis = rot * Vector3::ith(k, 1.0);
            nu.dot(&axis).abs() > OPPOSITE_COS && nl.dot(&axis).abs() > OPPOSITE_COS
        })
    }

    /// Lets a released brick come to rest; returns whether it tipped off a supporting brick.
    fn settle(&mut self, bi: usize) -> bool {
        let mut snapped = self.snap_upright(&self.bricks[bi].base_from_brick);
        // Pressed into the work surface while held (nothing stops a finger in this model): it
        // comes to rest on the surface, not in it.
        snapped.translation.vector.y = snapped.translation.vector.y.max(0.0);
        let (rest, support) = self.drop(bi, &snapped);
        self.bricks[bi].base_from_brick = rest;
        let Some(under) = support else {
            return false;
        };
        // On another brick: stable if the centre is over the supporter's top face.
        let base = self.bricks[under].base_from_brick;
        let local = base.inverse() * Point3::from(rest.translation.vector);
        let h = self.brick_half_m;
        let supporter_top = Vector3::new(h.x, h.y * 2.0, h.z);
        if local.x.abs() <= supporter_top.x && local.z.abs() <= supporter_top.z {
            return false;
        }
        // Tip over the edge: a quarter turn about the edge, away from the supporter, and drop.
        let outward = (rest.translation.vector - base.translation.vector)
            .component_mul(&Vector3::new(1.0, 0.0, 1.0));
        let axis = Unit::new_normalize(Vector3::y().cross(&outward));
        let tipped = Isometry3::from_parts(
            rest.translation,
            UnitQuaternion::from_axis_angle(&axis, -core::f64::consts::FRAC_PI_2) * rest.rotation,
        );
        let shifted = Isometry3::from_parts(
            Translation3::from(rest.translation.vector + outward.normalize() * h.y),
            tipped.rotation,
        );
        let (again, _) = self.drop(bi, &self.snap_upright(&shifted));
        self.bricks[bi].base_from_brick = again;
        true
    }

    /// The nearest resting orientation: the brick axis closest to vertical made vertical,
    /// keeping the heading of the next axis. The frame's origin moves to the face now down.
    fn snap_upright(&self, b: &Isometry3<f64>) -> Isometry3<f64> {
        let rot = b.rotation;
        let axes = [0, 1, 2].map(|k| rot * Vector3::ith(k, 1.0));
        let (k, _) =
            axes.iter()
                .enumerate()
                .map(|(k, a)| (k, a.y.abs()))
                .fold(
                    (1, -1.0),
                    |best, cur| if cur.1 > best.1 { cur } else { best },
                );
        let up_sign = axes[k].y.signum();
        let j = (k + 1) % 3;
        let mut heading = axes[j] - Vector3::y() * axes[j].y;
        if heading.norm() < 1e-9 {
            heading = Vector3::x();
        }
        let heading = heading.normalize();
        // Columns of the new rotation: axis k → ±y, axis j → heading, the third by the right hand.
        let mut cols = [Vector3::zeros(); 3];
        cols[k] = Vector3::y() * up_sign;
        cols[j] = heading;
        let i = (k + 2) % 3;
        cols[i] = cols[k].cross(&cols[j]);
        let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&cols));
        let center = b * Point3::new(0.0, self.brick_half_m.y, 0.0);
        let q = UnitQuaternion::from_rotation_matrix(&r);
        // Keep the centre where it was; the frame origin follows from the new attitude.
        Isometry3::from_parts(
            Translation3::from(center.coords - q * Vector3::new(0.0, self.brick_half_m.y, 0.0)),
            q,
        )
    }

    /// Drops a brick straight down onto the surface or the highest free brick beneath it.
    fn drop(&self, bi: usize, from: &Isometry3<f64>) -> (Isometry3<f64>, Option<usize>) {
        let pose = self.brick_center(from);
        let down = Vector::new(0.0, -1.0, 0.0);
        let opts = ShapeCastOptions {
            max_time_of_impact: 100.0,
            target_distance: 0.0,
            stop_at_penetration: false,
            compute_impact_geometry_on_penetration: false,
        };
        let mut best = (f64::INFINITY, None);
        if let Ok(Some(hit)) = query::cast_shapes(
            &pose,
            down,
            &self.brick_shape,
            &ParryPose::IDENTITY,
            Vector::ZERO,
            &self.surface,
            opts,
        ) {
            best = (hit.time_of_impact, None);
        }
        for (oi, other) in self.bricks.iter().enumerate() {
            if oi == bi || other.is_grasped() {
                continue;
            }
            let other_pose = self.brick_center(&other.base_from_brick);
            if let Ok(Some(hit)) = query::cast_shapes(
                &pose,
                down,
                &self.brick_shape,
                &other_pose,
                Vector::ZERO,
                &self.brick_shape,
                opts,
            ) && hit.time_of_impact < best.0
            {
                best = (hit.time_of_impact, Some(oi));
            }
        }
        let fall = if best.0.is_finite() { best.0 } else { 0.0 };
        (
            Isometry3::from_parts(
                Translation3::from(from.translation.vector - Vector3::y() * fall),
                from.rotation,
            ),
            best.1,
        )
    }

    /// The box gap between two links' hulls: a lower bound of their distance, and the value
    /// reported beyond [`EXACT_CLEARANCE_M`].
    fn hull_gap(&self, a: usize, b: usize) -> f64 {
        let (ha, hb) = (&self.links[a].hull, &self.links[b].hull);
        aabb_gap(
            &ha.local_aabb.transform_by(&self.poses[a]),
            &hb.local_aabb.transform_by(&self.poses[b]),
        )
    }

    /// The least hull distance over link pairs: each pair's exact distance (or its box gap
    /// beyond [`EXACT_CLEARANCE_M`]), the same as taking every pair, but a pair whose box gap
    /// is already no less than the least found is never queried exactly.
    fn min_distance<const N: usize>(&self, pairs: [(usize, usize); N]) -> f64 {
        let mut gaps = pairs.map(|(a, b)| (self.hull_gap(a, b), a, b));
        gaps.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
        let mut best = f64::INFINITY;
        for &(gap, a, b) in gaps.iter() {
            if gap >= best {
                break;
            }
            let d = if gap > EXACT_CLEARANCE_M {
                gap
            } else {
                hull_distance(
                    &self.poses[a],
                    &self.links[a].hull,
                    &self.poses[b],
                    &self.links[b].hull,
                )
            };
            best = best.min(d);
        }
        best
    }

    fn clearances(&self, frames: &RobotFrames) -> Clearances {
        let to_surface = |k: usize| {
            // The box's lowest corner bounds the hull's height above the surface from below.
            let low = self.links[k]
                .hull
                .local_aabb
                .transform_by(&self.poses[k])
                .mins
                .y;
            if low > EXACT_CLEARANCE_M {
                return low;
            }
            query::distance(
                &self.poses[k],
                &self.links[k].hull.shape,
                &ParryPose::IDENTITY,
                &self.surface,
            )
            .map(|d| d.distance)
            .unwrap_or(f64::INFINITY)
        };
        let gripper = [4, 5, 6];
        let min_over =
            |f: &dyn Fn(usize) -> f64| gripper.iter().map(|&k| f(k)).fold(f64::INFINITY, f64::min);
        let tips = [frames.chain[4], frames.base_from_lower_tip].map(|p| to_parry(&p));
        let arm_box = self.links[3].hull.local_aabb.transform_by(&self.poses[3]);
        // Nearer tip first: the other is queried only if its box bound could be less.
        let mut bounds = tips.map(|t| {
            let c = t.translation;
            let outside = (arm_box.mins - c).max(c - arm_box.maxs).max(Vector::ZERO);
            (outside.length() - self.fingertip.radius, t)
        });
        if bounds[1].0 < bounds[0].0 {
            bounds.swap(0, 1);
        }
        let mut tip_to_arm = f64::INFINITY;
        for (bound, t) in bounds {
            if bound >= tip_to_arm {
                break;
            }
            let d = query::distance(
                &t,
                &self.fingertip,
                &self.poses[3],
                &self.links[3].hull.shape,
            )
            .map(|d| d.distance)
            .unwrap_or(f64::INFINITY);
            tip_to_arm = tip_to_arm.min(d);
        }
        Clearances {
            gripper_surface_m: min_over(&to_surface),
            arm_surface_m: to_surface(3),
            gripper_boom_m: self.min_distance([(4, 2), (5, 2), (6, 2)]),
            gripper_arm_m: tip_to_arm,
            gripper_base_m: self.min_distance([(4, 0), (5, 0), (6, 0), (4, 1), (5, 1), (6, 1)]),
            arm_base_m: self.min_distance([(3, 0), (3, 1)]),
        }
    }
}

/// Distance between two boxes (0 when they overlap): a lower bound of the shapes' distance.
fn aabb_gap(a: &parry3d_f64::bounding_volume::Aabb, b: &parry3d_f64::bounding_volume::Aabb) -> f64 {
    let d = (a.mins - b.maxs).max(b.mins - a.maxs).max(Vector::ZERO);
    d.length()
}

fn hull_distance(pa: &ParryPose, a: &Piece, pb: &ParryPose, b: &Piece) -> f64 {
    query::distance(pa, &a.shape, pb, &b.shape)
        .map(|d| d.distance)
        .unwrap_or(f64::INFINITY)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Every pair queried, as the bounded minimum must reproduce.
    fn every_pair(s: &Scene, frames: &RobotFrames) -> [f64; 4] {
        let value = |a: usize, b: usize| {
            let gap = s.hull_gap(a, b);
            if gap > EXACT_CLEARANCE_M {
                gap
            } else {
                hull_distance(&s.poses[a], &s.links[a].hull, &s.poses[b], &s.links[b].hull)
            }
        };
        let min = |pairs: &[(usize, usize)]| {
            pairs
                .iter()
                .map(|&(a, b)| value(a, b))
                .fold(f64::INFINITY, f64::min)
        };
        let tips = [frames.chain[4], frames.base_from_lower_tip].map(|p| to_parry(&p));
        let tip = tips
            .iter()
            .map(|t| {
                query::distance(t, &s.fingertip, &s.poses[3], &s.links[3].hull.shape)
                    .map_or(f64::INFINITY, |d| d.distance)
            })
            .fold(f64::INFINITY, f64::min);
        [
            min(&[(4, 2), (5, 2), (6, 2)]),
            tip,
            min(&[(4, 0), (5, 0), (6, 0), (4, 1), (5, 1), (6, 1)]),
            min(&[(3, 0), (3, 1)]),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        #[test]
        fn the_bounded_minimum_is_the_minimum_over_every_pair(
            u in proptest::array::uniform5(0.0..1.0f64)
        ) {
            let robot = Robot::builtin().unwrap();
            let mut scene = Scene::generated(&robot).unwrap();
            let lim = robot.limits();
            let m = kinematics::MachineJoints::from_array(core::array::from_fn(|k| {
                lim[k].lower + u[k] * (lim[k].upper - lim[k].lower)
            }));
            let frames = robot.frames_at(&m);
            let c = scene.clearances_at(&frames);
            let want = every_pair(&scene, &frames);
            let got = [c.gripper_boom_m, c.gripper_arm_m, c.gripper_base_m, c.arm_base_m];
            // Bit for bit: the same queries on the same poses.
            prop_assert!(got.iter().zip(&want).all(|(g, w)| g.to_bits() == w.to_bits()), "{got:?} != {want:?}");
        }
    }
}
