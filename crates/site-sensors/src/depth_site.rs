//! The registration beside a real depth camera (`vcrd depth-site`), on a computer at the site.
//! The camera's ROS 2 driver publishes its depth and calibration, the machine its joint
//! states; each frame (at most at `[depth.sensor] rate_hz`) is registered with the joints
//! nearest its stamp, and the world message with the depth decimated for display goes to the
//! daemon's `[depth] listen`, sealed with the link's key, as the simulated sensor's side does.
//! The camera's pose comes from `[depth.sensor]`, as the daemon places the depth by it; where
//! `/tf_static` states it too, the two must agree. Frames that cannot be registered are
//! counted by their reason and the world keeps its state.

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::time::{Duration, Instant};

use collision::scene::Scene;
use depth::image::DepthImage;
use depth::message::ObjectReport;
use depth::raster::SiteModel;
use depth::site::{SiteRegistration, datagrams};
use kinematics::{MachineJoints, Robot};
use nalgebra::{Isometry3, Vector3};
use optics::camera::Intrinsics;
use ros2::msg::{CameraInfoMsg, Header, ImageMsg, JointState};
use ros2::site_sensor::{
    SiteSensorMessage, SiteSensorNode, SiteSensorStats, depth_m_from_image, joints_from_state,
    stamp_us,
};
use ros2::tf_static::StaticTree;
use serde::{Deserialize, Serialize};
use wire::auth::{Direction, Sealer, seal_datagram};

use depth::sensor::DepthSensor;
use wire::auth::Key;

/// Why the registration beside a real depth camera could not start.
#[derive(Debug, thiserror::Error)]
pub enum DepthSiteError {
    /// A setting it needs, in words.
    #[error("{0}")]
    Config(String),
    #[error("{0}")]
    Socket(String),
    #[error("the robot's collision model")]
    Scene(#[from] collision::mesh::MeshError),
    #[error("the world's sealer")]
    Key(#[from] wire::auth::KeyError),
    #[error("the ROS 2 node")]
    Ros2(#[from] ros2::Ros2Error),
}

/// `vcrd depth-site`, on a computer at the site: the depth camera's and the machine's ROS 2
/// topics (on `[ros2] domain_id`) in, the registered world out to the daemon's `[depth]
/// listen`, sealed with `link.key_file`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthSiteConfig {
    /// The daemon's `[depth] listen` (`host:port`).
    pub to: String,
    pub topics: ros2::site_sensor::SiteTopics,
    /// A depth frame is registered with the joint state nearest it in time, at most this far
    /// from its stamp; farther, the frame waits (the robot's silhouette would be off).
    pub max_joint_age_ms: f64,
    /// The machine's base frame on `/tf_static` (the URDF's root link): where the camera's
    /// optical frame is looked up, to check it against `[depth.sensor]` eye and target.
    pub base_frame: String,
}

impl Default for DepthSiteConfig {
    fn default() -> Self {
        Self {
            to: "127.0.0.1:9466".into(),
            topics: ros2::site_sensor::SiteTopics::default(),
            max_joint_age_ms: 100.0,
            base_frame: "base_link".into(),
        }
    }
}

/// Messages waiting for the registration: joint states come at the machine's rate (100 Hz and
/// more) between the camera's frames, and a frame's registration takes tens of ms.
const QUEUE: usize = 64;

/// Joint states kept to find the one nearest a frame's stamp: a few seconds at 100 Hz.
const JOINT_HISTORY: usize = 512;

/// How far the camera's pose on `/tf_static` may lie from `[depth.sensor]`'s eye and target:
/// the daemon places the decimated depth by the configuration, and the registration's aims
/// are a few millimetres and tenths of a degree.
const EXTRINSICS_TOLERANCE_M: f64 = 0.005;
const EXTRINSICS_TOLERANCE_DEG: f64 = 0.25;

/// Why frames were not registered, and what was.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SiteSideSummary {
    pub images: u64,
    /// Taken and registered (the world message sent).
    pub frames: u64,
    /// Beyond `[depth.sensor] rate_hz`: not taken.
    pub frames_skipped: u64,
    /// Not depth (an encoding or size the image cannot be read in).
    pub bad_images: u64,
    /// Before a camera_info came, or while it disagrees with `[depth.sensor] intrinsics`.
    pub without_calibration: u64,
    /// While the camera's pose on `/tf_static` disagrees with `[depth.sensor]`.
    pub wrong_extrinsics: u64,
    /// Where the camera's pose was last checked: against `/tf_static`, or why not.
    pub extrinsics: Option<String>,
    /// No joint state within `max_joint_age_ms` of the frame's stamp.
    pub without_joints: u64,
    /// Joint states that were not the machine's (a joint missing or not a number).
    pub bad_joint_states: u64,
    /// Registered but refused by the registration (empty, all no-return).
    pub refused: u64,
    pub last_error: Option<String>,
    pub changes: Vec<String>,
    pub objects: Vec<ObjectReport>,
}

/// The deciding part, without DDS or sockets: samples in, datagrams out.
#[derive(Debug)]
pub struct SiteSide {
    registration: SiteRegistration,
    robot: Robot,
    scene: Scene,
    calibration: Option<Result<(), String>>,
    tree: StaticTree,
    base_frame: String,
    joints: VecDeque<(u64, MachineJoints)>,
    max_joint_age_us: u64,
    last_frame_us: Option<u64>,
    frame_id: u32,
    pub summary: SiteSideSummary,
}

impl SiteSide {
    pub fn new(
        sensor: &DepthSensor,
        site: &DepthSiteConfig,
        bricks: &[[f64; 4]],
        robot: Robot,
    ) -> Result<Self, DepthSiteError> {
        sensor
            .validate()
            .map_err(|e| DepthSiteError::Config(format!("[depth.sensor]: {e}")))?;
        let age_ms = site.max_joint_age_ms;
        if !(age_ms.is_finite() && age_ms > 0.0) {
            return Err(DepthSiteError::Config(format!(
                "depth.site.max_joint_age_ms = {age_ms}: a positive number of milliseconds"
            )));
        }
        let mut scene = Scene::generated(&robot)?;
        scene.set_bricks(bricks);
        Ok(Self {
            registration: SiteRegistration::new(
                sensor.clone(),
                SiteModel::generated(robot.clone()),
                bricks,
            ),
            robot,
            scene,
            calibration: None,
            tree: StaticTree::default(),
            base_frame: site.base_frame.clone(),
            joints: VecDeque::new(),
            max_joint_age_us: (age_ms * 1e3) as u64,
            last_frame_us: None,
            frame_id: 0,
            summary: SiteSideSummary::default(),
        })
    }

    /// One sample at `now_us` (UNIX µs, for messages that carry no stamp): a depth frame
    /// gives the datagrams to send.
    pub fn take(&mut self, sample: SiteSensorMessage, now_us: u64) -> Vec<Vec<u8>> {
        match sample {
            SiteSensorMessage::Calibration(info) => {
                self.calibration = Some(self.check_calibration(&info));
                Vec::new()
            }
            SiteSensorMessage::Joints(state) => {
                self.take_joints(&state, now_us);
                Vec::new()
            }
            SiteSensorMessage::StaticTransforms(tf) => {
                let refused = self.tree.take(&tf);
                if refused > 0 {
                    self.summary.last_error = Some(format!(
                        "{refused} of {} transforms on /tf_static are not poses (a frame its own parent, unnamed, or a rotation that is none)",
                        tf.transforms.len()
                    ));
                }
                Vec::new()
            }
            SiteSensorMessage::Depth(image) => {
                self.take_image(&image, now_us).unwrap_or_else(|why| {
                    self.summary.last_error = Some(why);
                    Vec::new()
                })
            }
        }
    }

    /// The camera's calibration must be the one the daemon reads the depth through (a NaN or
    /// a zero in it is as far off as any other).
    fn check_calibration(&self, info: &CameraInfoMsg) -> Result<(), String> {
        let p = Intrinsics::from_k(info.width, info.height, &info.k);
        let c = &self.registration.sensor.intrinsics;
        let near = |a: f64, b: f64| (a - b).abs() <= 0.5;
        if (p.width_px, p.height_px) == (c.width_px, c.height_px)
            && near(p.fx_px, c.fx_px)
            && near(p.fy_px, c.fy_px)
            && near(p.cx_px, c.cx_px)
            && near(p.cy_px, c.cy_px)
        {
            return Ok(());
        }
        let words = |i: &Intrinsics| {
            format!(
                "{}x{} fx {:.1} fy {:.1} cx {:.1} cy {:.1}",
                i.width_px, i.height_px, i.fx_px, i.fy_px, i.cx_px, i.cy_px
            )
        };
        Err(format!(
            "camera_info is {} but [depth.sensor] intrinsics are {}: make them the camera's",
            words(&p),
            words(c)
        ))
    }

    /// The camera's pose on `/tf_static`, where it is there, must be `[depth.sensor]`'s: the
    /// daemon places the depth by the configuration. Disagreeing, the error gives the eye and
    /// target that would agree.
    fn check_extrinsics(&mut self, frame_id: &str) -> Result<(), String> {
        let base = &self.base_frame;
        let stated = if frame_id.is_empty() {
            Err("the depth image names no frame".to_owned())
        } else {
            self.tree
                .parent_from_child(base, frame_id)
                .map_err(|e| e.to_string())
        };
        let base_from_stated = match stated {
            Ok(pose) => pose,
            Err(why) => {
                self.summary.extrinsics = Some(format!("[depth.sensor] alone: {why}"));
                return Ok(());
            }
        };
        let sensor = &self.registration.sensor;
        let configured = sensor.base_from_sensor();
        let off_m = (base_from_stated.translation.vector - configured.translation.vector).norm();
        let off_deg = configured
            .rotation
            .angle_to(&base_from_stated.rotation)
            .to_degrees();
        if off_m <= EXTRINSICS_TOLERANCE_M && off_deg <= EXTRINSICS_TOLERANCE_DEG {
            self.summary.extrinsics = Some(format!(
                "/tf_static {base} → {frame_id} agrees with [depth.sensor] to {:.1} mm, {off_deg:.2}°",
                off_m * 1e3
            ));
            return Ok(());
        }
        Err(extrinsics_disagree(
            sensor,
            &base_from_stated,
            base,
            frame_id,
            off_m,
            off_deg,
        ))
    }

    fn take_joints(&mut self, state: &JointState, now_us: u64) {
        let Some(q) = joints_from_state(&self.robot, state) else {
            self.summary.bad_joint_states += 1;
            self.summary.last_error = Some(format!(
                "a joint state without the machine's joints (it has {:?})",
                state.name
            ));
            return;
        };
        if self.joints.len() == JOINT_HISTORY {
            self.joints.pop_front();
        }
        self.joints.push_back((stamped(&state.header, now_us), q));
    }

    /// The joint state nearest `t_us`, where one is near enough.
    fn joints_at(&self, t_us: u64) -> Option<MachineJoints> {
        self.joints
            .iter()
            .map(|(t, q)| (t.abs_diff(t_us), *q))
            .filter(|(d, _)| *d <= self.max_joint_age_us)
            .min_by_key(|(d, _)| *d)
            .map(|(_, q)| q)
    }

    fn take_image(&mut self, image: &ImageMsg, now_us: u64) -> Result<Vec<Vec<u8>>, String> {
        self.summary.images += 1;
        let depth_m = depth_m_from_image(image).map_err(|e| {
            self.summary.bad_images += 1;
            e.to_string()
        })?;
        let t_us = stamped(&image.header, now_us);
        let period_us = self.registration.sensor.period_us();
        if self
            .last_frame_us
            .is_some_and(|last| t_us < last.saturating_add(period_us * 9 / 10))
        {
            self.summary.frames_skipped += 1;
            return Ok(Vec::new());
        }
        match &self.calibration {
            Some(Ok(())) => {}
            Some(Err(why)) => {
                self.summary.without_calibration += 1;
                return Err(why.clone());
            }
            None => {
                self.summary.without_calibration += 1;
                return Err("no camera_info yet: the depth cannot be read without it".into());
            }
        }
        if let Err(why) = self.check_extrinsics(&image.header.frame_id) {
            self.summary.wrong_extrinsics += 1;
            return Err(why);
        }
        let i = &self.registration.sensor.intrinsics;
        if (image.width, image.height) != (i.width_px, i.height_px) {
            self.summary.bad_images += 1;
            return Err(format!(
                "a {}x{} depth image from a {}x{} camera",
                image.width, image.height, i.width_px, i.height_px
            ));
        }
        let Some(q) = self.joints_at(t_us) else {
            self.summary.without_joints += 1;
            return Err(format!(
                "no joint state within {} ms of the frame: the robot's own points cannot be told apart",
                self.max_joint_age_us / 1000
            ));
        };
        self.last_frame_us = Some(t_us);
        Ok(self.register(
            &DepthImage {
                width: image.width,
                height: image.height,
                capture_us: t_us,
                depth_m,
            },
            &q,
        ))
    }

    fn register(&mut self, image: &DepthImage, q: &MachineJoints) -> Vec<Vec<u8>> {
        let present: Vec<[f64; 4]> = self.registration.world.present().map(|o| o.pose).collect();
        self.scene.set_bricks(&present);
        let grasping = self
            .scene
            .update(&self.robot.frames_at(q), q.opening_rad)
            .grasped
            .is_some();
        let message = self.registration.frame(image, q, grasping);
        self.summary.frames += 1;
        if let Some(why) = &message.refused {
            self.summary.refused += 1;
            self.summary.last_error = Some(why.clone());
        }
        for c in &message.changes {
            tracing::info!("the site: {c}");
            self.summary.changes.push(c.to_string());
        }
        self.summary.objects = message.objects.clone();
        self.frame_id = self.frame_id.wrapping_add(1);
        datagrams(&message, image, &self.registration.sensor, self.frame_id)
    }
}

/// Why the camera's pose on `/tf_static` is not `[depth.sensor]`'s, and the eye and target
/// that would be (the target as far from the eye as the configured one); a camera rolled about
/// its optical axis is said to be, as eye and target cannot state a roll.
fn extrinsics_disagree(
    sensor: &DepthSensor,
    base_from_stated: &Isometry3<f64>,
    base: &str,
    frame_id: &str,
    off_m: f64,
    off_deg: f64,
) -> String {
    let eye = base_from_stated.translation.vector;
    let reach_m = (Vector3::from(sensor.target_m) - Vector3::from(sensor.eye_m)).norm();
    let target = eye + base_from_stated.rotation * Vector3::z() * reach_m;
    let level = optics::camera::looking_at(&eye.into(), &target.into());
    let roll_deg = level
        .rotation
        .angle_to(&base_from_stated.rotation)
        .to_degrees();
    let metres = |v: &Vector3<f64>| format!("[{:.3}, {:.3}, {:.3}]", v.x, v.y, v.z);
    let mut why = format!(
        "/tf_static puts {frame_id} {:.1} mm and {off_deg:.2}° from [depth.sensor] (in {base}): eye_m = {}, target_m = {} would agree",
        off_m * 1e3,
        metres(&eye),
        metres(&target),
    );
    if roll_deg > EXTRINSICS_TOLERANCE_DEG {
        why.push_str(&format!(
            "; the camera is rolled {roll_deg:.1}° about its optical axis, which eye and target cannot state: level it"
        ));
    }
    why
}

/// A message's stamp, or `now_us` where it has none.
fn stamped(header: &Header, now_us: u64) -> u64 {
    match stamp_us(header) {
        0 => now_us,
        t => t,
    }
}

fn unix_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// What the run sent.
#[derive(Debug, Default, Serialize)]
struct WorldSent {
    datagrams: u64,
    bytes: u64,
    send_errors: u64,
    last_send_error: Option<String>,
}

/// The daemon's address, and the sealer for it: without a key only one on this host.
fn daemon_end(
    site: &DepthSiteConfig,
    key: Option<&Key>,
) -> Result<(SocketAddr, Option<Sealer>), DepthSiteError> {
    let to: SocketAddr = site
        .to
        .parse()
        .map_err(|e| DepthSiteError::Config(format!("depth.site.to = {:?}: {e}", site.to)))?;
    let Some(key) = key else {
        if !to.ip().is_loopback() {
            return Err(DepthSiteError::Config(format!(
                "depth.site.to = {to} is beyond loopback and there is no link.key_file to seal the world with"
            )));
        }
        return Ok((to, None));
    };
    Ok((to, Some(Sealer::starting_now(key, Direction::Depth)?)))
}

/// What a run of the registration beside a real depth camera takes.
#[derive(Debug)]
pub struct DepthSiteRun {
    pub robot: Robot,
    pub sensor: DepthSensor,
    pub site: DepthSiteConfig,
    /// The configured bricks, `[x, y, z, yaw]`, which the registration starts from.
    pub bricks: Vec<[f64; 4]>,
    /// The link's key, which seals the world; without one only a daemon on this host.
    pub key: Option<Key>,
    pub domain_id: u16,
    /// Stop after this long.
    pub duration_s: Option<f64>,
}

/// Runs the registration beside a real depth camera until `stop` or the run's duration: the
/// camera's and the machine's topics in, the world to the daemon out. Returns the summary.
pub fn run(a: DepthSiteRun, stop: &AtomicBool) -> Result<serde_json::Value, DepthSiteError> {
    let mut side = SiteSide::new(&a.sensor, &a.site, &a.bricks, a.robot)?;
    let (to, mut sealer) = daemon_end(&a.site, a.key.as_ref())?;
    let socket = UdpSocket::bind(if to.is_ipv6() { "[::]:0" } else { "0.0.0.0:0" })
        .map_err(|e| DepthSiteError::Socket(format!("binding the world's socket: {e}")))?;
    let (node, samples) = SiteSensorNode::start(a.domain_id, &a.site.topics, QUEUE)?;
    let end = a
        .duration_s
        .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let mut sent = WorldSent::default();
    while !stop.load(Ordering::SeqCst) && end.is_none_or(|e| Instant::now() < e) {
        let sample = match samples.recv_timeout(Duration::from_millis(100)) {
            Ok(s) => s,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        for d in side.take(sample, unix_us()) {
            let sealed = sealer.as_mut().map(|s| seal_datagram(s, &d));
            match socket.send_to(sealed.as_deref().unwrap_or(&d), to) {
                Ok(n) => {
                    sent.datagrams += 1;
                    sent.bytes += n as u64;
                }
                Err(e) => {
                    sent.send_errors += 1;
                    sent.last_send_error = Some(format!("sending to {to}: {e}"));
                }
            }
        }
    }
    let ros: SiteSensorStats = node.stop();
    Ok(serde_json::json!({
        "depth_site": side.summary,
        "sent": sent,
        "ros2": ros,
    }))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use ros2::msg::Time;

    const CONFIGURED: [f64; 4] = [0.9, 0.0, -0.6, 0.5];
    const SITE: [f64; 4] = [0.94, 0.0, -0.6, 0.55];

    fn side() -> SiteSide {
        let site = DepthSiteConfig::default();
        SiteSide::new(
            &DepthSensor::default(),
            &site,
            &[CONFIGURED],
            Robot::builtin().unwrap(),
        )
        .unwrap()
    }

    fn header(t_us: u64) -> Header {
        Header {
            stamp: Time::from_unix_ns(t_us * 1000),
            frame_id: String::new(),
        }
    }

    fn info(side: &SiteSide) -> CameraInfoMsg {
        let i = side.registration.sensor.intrinsics;
        CameraInfoMsg {
            width: i.width_px,
            height: i.height_px,
            k: [i.fx_px, 0.0, i.cx_px, 0.0, i.fy_px, i.cy_px, 0.0, 0.0, 1.0],
            ..CameraInfoMsg::default()
        }
    }

    fn joints(side: &SiteSide, t_us: u64) -> JointState {
        let names = ros2::state::StateMessages::new(side.robot.clone(), "m", 0);
        JointState {
            header: header(t_us),
            ..names.joint_state(&side.robot.home(), 0)
        }
    }

    /// The site's depth at the robot's home pose, as a camera driver's 16UC1 image.
    fn image(side: &SiteSide, t_us: u64) -> ImageMsg {
        let depth_m =
            side.registration
                .model
                .depth(&side.registration.sensor, &side.robot.home(), &[SITE]);
        let i = side.registration.sensor.intrinsics;
        ImageMsg {
            header: header(t_us),
            width: i.width_px,
            height: i.height_px,
            encoding: "16UC1".into(),
            is_bigendian: 0,
            step: 2 * i.width_px,
            data: depth_m
                .iter()
                .flat_map(|z| {
                    let mm = if z.is_finite() {
                        (z * 1e3).round() as u16
                    } else {
                        0
                    };
                    mm.to_le_bytes()
                })
                .collect(),
        }
    }

    const T0: u64 = 1_800_000_000_000_000;

    #[test]
    fn the_cameras_frames_register_the_site_at_the_joints_of_their_instant() {
        let mut s = side();
        let i = info(&s);
        assert!(
            s.take(SiteSensorMessage::Calibration(Box::new(i)), T0)
                .is_empty()
        );
        let mut sent = Vec::new();
        for k in 0..3 {
            let t = T0 + k * 200_000;
            let j = joints(&s, t - 10_000);
            s.take(SiteSensorMessage::Joints(j), t);
            sent.push(s.take(SiteSensorMessage::Depth(image(&s, t)), t));
            // A frame 50 ms later is beyond the sensor's 5 Hz: not taken.
            let extra = s.take(SiteSensorMessage::Depth(image(&s, t + 50_000)), t);
            assert!(extra.is_empty());
        }
        let sm = &s.summary;
        assert_eq!((sm.frames, sm.frames_skipped), (3, 3), "{sm:?}");
        assert!(
            sent.iter().all(|d| d.len() > 1),
            "the world message and the depth's pieces"
        );
        assert!(depth::message::is_world_message(&sent[0][0]));
        assert!(
            sm.changes.iter().any(|c| c.starts_with("brick 1 moved 4")),
            "{sm:?}"
        );
        let pose = sm.objects[0].pose;
        let off_mm = ((pose[0] - SITE[0]).powi(2) + (pose[2] - SITE[2]).powi(2)).sqrt() * 1e3;
        assert!(
            off_mm < 2.0 && (pose[3] - SITE[3]).abs() < 0.5f64.to_radians(),
            "{pose:?}"
        );
    }

    #[test]
    fn frames_without_calibration_joints_or_depth_are_named_and_register_nothing() {
        let mut s = side();
        let image_at = |s: &SiteSide, t| SiteSensorMessage::Depth(image(s, t));
        assert!(s.take(image_at(&s, T0), T0).is_empty());
        assert_eq!(s.summary.without_calibration, 1);
        assert!(
            s.summary
                .last_error
                .as_ref()
                .unwrap()
                .contains("camera_info")
        );

        let mut wrong = info(&s);
        wrong.k[0] = 600.0;
        s.take(SiteSensorMessage::Calibration(Box::new(wrong)), T0);
        assert!(s.take(image_at(&s, T0), T0).is_empty());
        let why = s.summary.last_error.clone().unwrap();
        assert!(
            why.contains("fx 600.0") && why.contains("fx 277.1"),
            "{why}"
        );

        let mut nan = info(&s);
        nan.k[4] = f64::NAN;
        s.take(SiteSensorMessage::Calibration(Box::new(nan)), T0);
        assert!(s.take(image_at(&s, T0), T0).is_empty());
        assert_eq!(s.summary.without_calibration, 3);

        let i = info(&s);
        s.take(SiteSensorMessage::Calibration(Box::new(i)), T0);
        // Joints a second before the frame: too old for its silhouette.
        let old = joints(&s, T0 - 1_000_000);
        s.take(SiteSensorMessage::Joints(old), T0);
        assert!(s.take(image_at(&s, T0), T0).is_empty());
        assert_eq!(s.summary.without_joints, 1);

        let mut partial = joints(&s, T0);
        partial.name.truncate(2);
        s.take(SiteSensorMessage::Joints(partial), T0);
        assert_eq!(s.summary.bad_joint_states, 1);

        let colour = ImageMsg {
            encoding: "bgr8".into(),
            ..image(&s, T0)
        };
        assert!(s.take(SiteSensorMessage::Depth(colour), T0).is_empty());
        assert_eq!(s.summary.bad_images, 1);
        assert!(s.summary.last_error.as_ref().unwrap().contains("bgr8"));
        assert_eq!(s.summary.frames, 0);
        assert_eq!(s.summary.objects, Vec::new(), "no world message was made");
    }

    const OPTICAL: &str = "camera_depth_optical_frame";

    /// `/tf_static` as a camera's driver and a static publisher state it: `base_link →
    /// camera_link` (REP 103: x along the view, z up) and `camera_link → OPTICAL`.
    fn tf_static(base_from_optical: &Isometry3<f64>) -> ros2::msg::TfMessage {
        let link_from_optical = Isometry3::from_parts(
            nalgebra::Translation3::identity(),
            nalgebra::UnitQuaternion::from_euler_angles(
                -90f64.to_radians(),
                0.0,
                -90f64.to_radians(),
            ),
        );
        let stamped = |parent: &str, child: &str, p: &Isometry3<f64>| {
            ros2::msg::TransformStamped::new(parent.into(), child.into(), Time::default(), p)
        };
        ros2::msg::TfMessage {
            transforms: vec![
                stamped(
                    "base_link",
                    "camera_link",
                    &(base_from_optical * link_from_optical.inverse()),
                ),
                stamped("camera_link", OPTICAL, &link_from_optical),
            ],
        }
    }

    /// A side with its calibration and joints, and one frame of `OPTICAL` at `t_us` taken.
    fn frame_with_tf(s: &mut SiteSide, tf: Option<ros2::msg::TfMessage>, t_us: u64) -> usize {
        let i = info(s);
        s.take(SiteSensorMessage::Calibration(Box::new(i)), t_us);
        if let Some(tf) = tf {
            s.take(SiteSensorMessage::StaticTransforms(tf), t_us);
        }
        let j = joints(s, t_us);
        s.take(SiteSensorMessage::Joints(j), t_us);
        let mut frame = image(s, t_us);
        frame.header.frame_id = OPTICAL.into();
        s.take(SiteSensorMessage::Depth(frame), t_us).len()
    }

    #[test]
    fn the_cameras_pose_on_tf_static_is_checked_against_the_configuration() {
        let mut s = side();
        assert!(frame_with_tf(&mut s, None, T0) > 0);
        let said = s.summary.extrinsics.clone().unwrap();
        assert!(
            said.starts_with("[depth.sensor] alone: no /tf_static"),
            "{said}"
        );

        let configured = s.registration.sensor.base_from_sensor();
        let mut s = side();
        assert!(frame_with_tf(&mut s, Some(tf_static(&configured)), T0) > 0);
        let said = s.summary.extrinsics.clone().unwrap();
        assert!(
            said.contains("agrees with [depth.sensor] to 0.0 mm, 0.00°"),
            "{said}"
        );

        // 40 mm off: refused, with the eye and target that would agree.
        let mut s = side();
        let off = Isometry3::translation(0.04, 0.0, 0.0) * configured;
        assert_eq!(frame_with_tf(&mut s, Some(tf_static(&off)), T0), 0);
        assert_eq!((s.summary.wrong_extrinsics, s.summary.frames), (1, 0));
        let why = s.summary.last_error.clone().unwrap();
        let eye = off.translation.vector;
        let eye = format!(
            "(in base_link): eye_m = [{:.3}, {:.3}, {:.3}]",
            eye.x, eye.y, eye.z
        );
        assert!(why.contains("40.0 mm") && why.contains(&eye), "{why}");
        assert!(!why.contains("rolled"), "{why}");

        // Rolled 5° about its optical axis: said so.
        let mut s = side();
        let rolled = configured * Isometry3::rotation(Vector3::z() * 5f64.to_radians());
        assert_eq!(frame_with_tf(&mut s, Some(tf_static(&rolled)), T0), 0);
        let why = s.summary.last_error.clone().unwrap();
        assert!(why.contains("rolled 5.0°"), "{why}");
    }
}
