//! The registration as it runs beside the sensor: each frame, the robot's silhouette from its
//! own joints at the frame's instant (the machine's sensors, not the delayed telemetry), the
//! frame registered against the site's world model, and the world's state as the small
//! message the operator side takes. Beside the sensor, because a depth frame is about 120 kB
//! with the noise in it (a hundred datagrams: at the link's 2 % loss one frame in eight would
//! arrive whole) and a serial or CAN link cannot carry it at all, where the world message is a
//! few dozen bytes a brick.

use kinematics::MachineJoints;

use crate::BrickPose;
use crate::image::{DepthImage, decimate, encode, fragments};
use crate::message::WorldMessage;
use crate::raster::SiteModel;
use crate::register::{RegisterParams, register, robot_mask};
use crate::sensor::DepthSensor;
use crate::world::{WorldModel, WorldParams};

/// The site's registration: its sensor, its model of the robot, and the world it keeps.
#[derive(Debug)]
pub struct SiteRegistration {
    pub sensor: DepthSensor,
    pub model: SiteModel,
    pub world: WorldModel,
    params: RegisterParams,
    frame: u32,
    /// The brick in the gripper and where it sits on the fixed plate, so that the model
    /// carries it with the gripper: once let go it is fitted where it was put, as the same
    /// brick moved, not as one gone and another come.
    carried: Option<(u32, kinematics::Pose)>,
}

/// The depth sent for display is every this many pixels each way.
pub const DISPLAY_DECIMATION: u32 = 4;

/// How near the fingertips a brick must be to be the one the gripper holds (m).
const HELD_M: f64 = 0.15;

impl SiteRegistration {
    /// Registration against the configured bricks.
    pub fn new(sensor: DepthSensor, model: SiteModel, configured: &[BrickPose]) -> Self {
        let params = RegisterParams::for_model(&model);
        Self {
            sensor,
            world: WorldModel::configured(configured, WorldParams::default()),
            params,
            model,
            frame: 0,
            carried: None,
        }
    }

    /// What the sensor measures of a site with the robot at `q` and `bricks`, at `capture_us`:
    /// the exact depth rendered, the sensor's noise added.
    pub fn measure(
        &self,
        q: &MachineJoints,
        bricks: &[BrickPose],
        capture_us: u64,
        rng: &mut impl rand::Rng,
    ) -> DepthImage {
        let mut depth_m = self.model.depth(&self.sensor, q, bricks);
        self.sensor.measure(&mut depth_m, rng);
        DepthImage {
            width: self.sensor.intrinsics.width_px,
            height: self.sensor.intrinsics.height_px,
            capture_us,
            depth_m,
        }
    }

    /// One frame at the robot's joints `q`; `grasping` where the gripper holds a brick (the
    /// model's brick nearest its fingertips is then the held one).
    pub fn frame(&mut self, image: &DepthImage, q: &MachineJoints, grasping: bool) -> WorldMessage {
        self.frame = self.frame.wrapping_add(1);
        let held = if grasping { self.held(q) } else { Vec::new() };
        self.carry(q, held.first().copied());
        let held_poses: Vec<BrickPose> = self
            .world
            .present()
            .filter(|o| held.contains(&o.id))
            .map(|o| o.pose)
            .collect();
        let triangles = self.model.robot_triangles(&self.sensor, q, &held_poses);
        let mask = robot_mask(&self.sensor, &triangles, self.params.robot_margin_px);
        match register(
            &self.sensor,
            image,
            &mask,
            &self.world.known(&held),
            &self.params,
        ) {
            Ok(obs) => {
                let changes = self.world.apply(&obs);
                WorldMessage::of(
                    &self.world,
                    self.frame,
                    image.capture_us,
                    &changes,
                    obs.counts,
                )
            }
            Err(e) => WorldMessage {
                refused: Some(e.to_string()),
                ..WorldMessage::of(
                    &self.world,
                    self.frame,
                    image.capture_us,
                    &[],
                    Default::default(),
                )
            },
        }
    }

    /// Moves the held brick `id` with the fixed plate since the last frame (none: nothing held).
    fn carry(&mut self, q: &MachineJoints, id: Option<u32>) {
        let Some(id) = id else {
            self.carried = None;
            return;
        };
        let base_from_plate = self.model.robot.frames_at(q).base_from_fixed_plate;
        let Some(pose) = self.world.present().find(|o| o.id == id).map(|o| o.pose) else {
            return;
        };
        match self.carried {
            Some((held, plate_from_brick)) if held == id => {
                let base_from_brick = base_from_plate * plate_from_brick;
                let moved = collision::scene::brick_pose(&nalgebra::convert(base_from_brick));
                self.world.carried(id, moved);
            }
            _ => {
                let base_from_brick: kinematics::Pose =
                    nalgebra::convert(collision::scene::base_from_brick(&pose));
                self.carried = Some((id, base_from_plate.inverse() * base_from_brick));
            }
        }
    }

    /// The model's brick between the fingers, where one is near enough.
    fn held(&self, q: &MachineJoints) -> Vec<u32> {
        let tip = self.model.robot.base_from_upper_tip(q).translation.vector;
        self.world
            .present()
            .map(|o| {
                (
                    o.id,
                    (nalgebra::Vector3::new(o.pose[0], o.pose[1], o.pose[2]) - tip).norm(),
                )
            })
            .filter(|(_, d)| *d < HELD_M)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(id, _)| vec![id])
            .unwrap_or_default()
    }
}

/// What the sensor's side sends of one frame, in order: the world message, then the depth
/// decimated for display (by [`DISPLAY_DECIMATION`]) in the pieces of frame `frame_id`.
pub fn datagrams(
    message: &WorldMessage,
    image: &DepthImage,
    sensor: &DepthSensor,
    frame_id: u32,
) -> Vec<Vec<u8>> {
    let (small, _) = decimate(image, &sensor.intrinsics, DISPLAY_DECIMATION);
    let mut out = vec![crate::message::encode(message)];
    out.extend(fragments(frame_id, &encode(&small)));
    out
}
