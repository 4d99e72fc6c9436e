//! A real depth camera at the site, as its ROS 2 driver publishes it: the depth image
//! (`sensor_msgs/Image`, `16UC1` in millimetres or `32FC1` in metres, REP 118), its
//! calibration (`sensor_msgs/CameraInfo`) and the machine's joints (`sensor_msgs/JointState`
//! with the URDF's names), and where the camera stands (`/tf_static`). The conversions are
//! pure; [`SiteSensorNode`] takes the four topics on a thread of its own and hands them on
//! through a bounded channel.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use kinematics::{MachineJoints, Robot};
use ros2_client::Subscription;
use ros2_client::dds::rustdds::mio1::{Interest, Poll, Token};
use serde::{Deserialize, Serialize};

use crate::Ros2Error;
use crate::msg::{CameraInfoMsg, ImageMsg, JointState, TfMessage};
use crate::node::{join, latched_subscription, name, subscription, wake_loop};

/// An image or calibration that cannot be taken as depth.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SensorMsgError {
    #[error("a depth image in encoding {0:?}: only 16UC1 (mm) and 32FC1 (m) are depth")]
    Encoding(String),
    #[error(
        "a {width}x{height} {encoding} image needs {needed} bytes at step {step}, it has {got}"
    )]
    Size {
        width: u32,
        height: u32,
        encoding: String,
        step: u32,
        needed: usize,
        got: usize,
    },
}

/// A pixel's bytes (the first 2 or 4 of them) and whether they are big-endian, to metres.
type PixelToMetres = fn([u8; 4], bool) -> f32;

/// A depth image's returns in metres, row by row; no return (0 in `16UC1`, NaN, ±∞ or ≤ 0 in
/// `32FC1`, as REP 118 has them) is NaN.
pub fn depth_m_from_image(image: &ImageMsg) -> Result<Vec<f32>, SensorMsgError> {
    let (bytes, to_m): (usize, PixelToMetres) = match image.encoding.as_str() {
        "16UC1" | "mono16" => (2, |b, big| {
            let mm = if big {
                u16::from_be_bytes([b[0], b[1]])
            } else {
                u16::from_le_bytes([b[0], b[1]])
            };
            if mm == 0 {
                f32::NAN
            } else {
                f32::from(mm) / 1000.0
            }
        }),
        "32FC1" => (4, |b, big| {
            let m = if big {
                f32::from_be_bytes(b)
            } else {
                f32::from_le_bytes(b)
            };
            if m.is_finite() && m > 0.0 {
                m
            } else {
                f32::NAN
            }
        }),
        other => return Err(SensorMsgError::Encoding(other.to_owned())),
    };
    let (w, h, step) = (
        image.width as usize,
        image.height as usize,
        image.step as usize,
    );
    let needed = if h == 0 {
        0
    } else {
        step * (h - 1) + w * bytes
    };
    if step < w * bytes || image.data.len() < needed || w == 0 || h == 0 {
        return Err(SensorMsgError::Size {
            width: image.width,
            height: image.height,
            encoding: image.encoding.clone(),
            step: image.step,
            needed: needed.max(w * bytes * h),
            got: image.data.len(),
        });
    }
    let big = image.is_bigendian != 0;
    let mut out = Vec::with_capacity(w * h);
    for row in 0..h {
        let start = row * step;
        for px in image.data[start..start + w * bytes].chunks_exact(bytes) {
            let mut b = [0; 4];
            b[..bytes].copy_from_slice(px);
            out.push(to_m(b, big));
        }
    }
    Ok(out)
}

/// The machine's joints from a joint state with the URDF's names; `None` where a joint is
/// missing or a position is not a number.
pub fn joints_from_state(robot: &Robot, state: &JointState) -> Option<MachineJoints> {
    kinematics::urdf::machine_from_positions(robot, |joint| {
        let k = state.name.iter().position(|n| n == joint)?;
        state.position.get(k).copied().filter(|v| v.is_finite())
    })
}

/// A message's stamp in µs since the UNIX epoch.
pub fn stamp_us(header: &crate::msg::Header) -> u64 {
    u64::try_from(header.stamp.sec).unwrap_or(0) * 1_000_000
        + u64::from(header.stamp.nanosec / 1000)
}

/// The topics a site's depth camera and machine publish (full names).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SiteTopics {
    pub image: String,
    pub camera_info: String,
    pub joint_states: String,
    /// The fixed frames: where the camera stands on the machine's base.
    pub tf_static: String,
}

impl Default for SiteTopics {
    /// As the RealSense driver names its aligned depth, and the machine's joint states.
    fn default() -> Self {
        Self {
            image: "/camera/depth/image_rect_raw".into(),
            camera_info: "/camera/depth/camera_info".into(),
            joint_states: "/joint_states".into(),
            tf_static: "/tf_static".into(),
        }
    }
}

/// One message from the site's topics.
#[derive(Clone, Debug)]
pub enum SiteSensorMessage {
    Depth(ImageMsg),
    /// Boxed: the calibration's matrices are the largest of the three, and the rarest.
    Calibration(Box<CameraInfoMsg>),
    Joints(JointState),
    StaticTransforms(TfMessage),
}

/// What the node took, and what a full queue refused.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SiteSensorStats {
    pub images: u64,
    pub camera_infos: u64,
    pub joint_states: u64,
    pub tf_static: u64,
    pub dropped: u64,
}

/// The site's topics on DDS: one node (`/vcrd_site`), one thread (`vcr-ros2-site`).
#[derive(Debug)]
pub struct SiteSensorNode {
    quit: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    stats: Arc<Mutex<SiteSensorStats>>,
}

struct SiteSubscriptions {
    image: Subscription<ImageMsg>,
    info: Subscription<CameraInfoMsg>,
    joints: Subscription<JointState>,
    tf_static: Subscription<TfMessage>,
}

const IMAGE: Token = Token(0);
const INFO: Token = Token(1);
const JOINTS: Token = Token(2);
const TF_STATIC: Token = Token(3);

impl SiteSensorNode {
    /// Joins `domain` and subscribes to `topics`; samples arrive on the receiver, at most
    /// `queue` waiting (beyond, they are dropped and counted: a slow registration takes the
    /// newest frames, not a growing backlog).
    pub fn start(
        domain: u16,
        topics: &SiteTopics,
        queue: usize,
    ) -> Result<(Self, Receiver<SiteSensorMessage>), Ros2Error> {
        let (context, mut node) = join(domain, "/", "vcrd_site")?;
        let topic = |t: &str| name("", t.trim_start_matches('/'));
        let subs = SiteSubscriptions {
            image: subscription(&mut node, &topic(&topics.image)?, domain)?,
            info: subscription(&mut node, &topic(&topics.camera_info)?, domain)?,
            joints: subscription(&mut node, &topic(&topics.joint_states)?, domain)?,
            tf_static: latched_subscription(&mut node, &topic(&topics.tf_static)?, domain)?,
        };
        let (tx, rx) = sync_channel(queue.max(1));
        let quit = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Mutex::new(SiteSensorStats::default()));
        let thread = {
            let (quit, stats) = (quit.clone(), stats.clone());
            std::thread::Builder::new()
                .name("vcr-ros2-site".into())
                .spawn(move || {
                    let _node = node;
                    let _context = context;
                    take_loop(subs, &tx, &quit, &stats);
                })?
        };
        Ok((
            Self {
                quit,
                thread: Some(thread),
                stats,
            },
            rx,
        ))
    }

    pub fn stats(&self) -> SiteSensorStats {
        self.stats.lock().map(|s| *s).unwrap_or_default()
    }

    /// Stops the thread and leaves the domain.
    pub fn stop(mut self) -> SiteSensorStats {
        self.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.stats()
    }
}

fn take_loop(
    mut subs: SiteSubscriptions,
    tx: &SyncSender<SiteSensorMessage>,
    quit: &AtomicBool,
    stats: &Mutex<SiteSensorStats>,
) {
    let Ok(mut poll) = Poll::new() else {
        return;
    };
    let registry = poll.registry();
    if registry
        .register(&mut subs.image, IMAGE, Interest::READABLE)
        .and_then(|()| registry.register(&mut subs.info, INFO, Interest::READABLE))
        .and_then(|()| registry.register(&mut subs.joints, JOINTS, Interest::READABLE))
        .and_then(|()| registry.register(&mut subs.tf_static, TF_STATIC, Interest::READABLE))
        .is_err()
    {
        return;
    }
    let give = |sample: SiteSensorMessage| {
        let Ok(mut s) = stats.lock() else {
            return;
        };
        match &sample {
            SiteSensorMessage::Depth(_) => s.images += 1,
            SiteSensorMessage::Calibration(_) => s.camera_infos += 1,
            SiteSensorMessage::Joints(_) => s.joint_states += 1,
            SiteSensorMessage::StaticTransforms(_) => s.tf_static += 1,
        }
        if let SiteSensorMessage::StaticTransforms(_) = sample {
            // Latched and sent once: waiting for room is better than losing where the camera is.
            drop(s);
            let _ = tx.send(sample);
        } else if let Err(TrySendError::Full(_)) = tx.try_send(sample) {
            s.dropped += 1;
        }
    };
    wake_loop(&mut poll, quit, || {
        while let Ok(Some((m, _))) = subs.tf_static.take() {
            give(SiteSensorMessage::StaticTransforms(m));
        }
        while let Ok(Some((m, _))) = subs.info.take() {
            give(SiteSensorMessage::Calibration(Box::new(m)));
        }
        while let Ok(Some((m, _))) = subs.joints.take() {
            give(SiteSensorMessage::Joints(m));
        }
        while let Ok(Some((m, _))) = subs.image.take() {
            give(SiteSensorMessage::Depth(m));
        }
    });
}

#[cfg(test)]
mod tests {
    // The depths compared are exact: millimetres divided by 1000, metres as written.
    #![allow(clippy::unwrap_used, clippy::float_cmp)]
    use super::*;

    fn image(encoding: &str, w: u32, h: u32, step: u32, big: bool, data: Vec<u8>) -> ImageMsg {
        ImageMsg {
            encoding: encoding.into(),
            width: w,
            height: h,
            step,
            is_bigendian: u8::from(big),
            data,
            ..ImageMsg::default()
        }
    }

    #[test]
    fn depth_in_millimetres_or_metres_either_byte_order_with_padded_rows() {
        // 2×2, 16UC1 little-endian, rows padded to 6 bytes: 1500 mm, no return; 2000, 65535.
        let mut data = Vec::new();
        for row in [[1500u16, 0], [2000, 65535]] {
            for v in row {
                data.extend_from_slice(&v.to_le_bytes());
            }
            data.extend_from_slice(&[0xaa, 0xbb]);
        }
        let d = depth_m_from_image(&image("16UC1", 2, 2, 6, false, data)).unwrap();
        assert_eq!(d[0], 1.5);
        assert!(d[1].is_nan());
        assert_eq!(d[2], 2.0);
        assert_eq!(d[3], 65.535);

        let mut data = Vec::new();
        for v in [2.25f32, f32::NAN, -1.0, f32::INFINITY] {
            data.extend_from_slice(&v.to_be_bytes());
        }
        let d = depth_m_from_image(&image("32FC1", 4, 1, 16, true, data)).unwrap();
        assert_eq!(d[0], 2.25);
        assert!(d[1..].iter().all(|v| v.is_nan()), "{d:?}");
    }

    #[test]
    fn colour_short_or_empty_images_are_named() {
        let e = depth_m_from_image(&image("rgb8", 2, 2, 6, false, vec![0; 12])).unwrap_err();
        assert!(e.to_string().contains("rgb8"), "{e}");
        let e = depth_m_from_image(&image("16UC1", 4, 4, 8, false, vec![0; 30])).unwrap_err();
        assert!(e.to_string().contains("needs 32 bytes"), "{e}");
        let e = depth_m_from_image(&image("16UC1", 4, 2, 6, false, vec![0; 16])).unwrap_err();
        assert!(
            matches!(e, SensorMsgError::Size { .. }),
            "a step shorter than a row: {e}"
        );
        assert!(depth_m_from_image(&image("16UC1", 0, 0, 0, false, Vec::new())).is_err());
    }

    #[test]
    fn the_machine_from_its_urdf_joint_state() {
        let robot = Robot::builtin().unwrap();
        let m = MachineJoints {
            swing_rad: 0.3,
            ..robot.home()
        };
        let state = crate::state::StateMessages::new(robot.clone(), "m", 0).joint_state(&m, 0);
        let back = joints_from_state(&robot, &state).unwrap();
        for (a, b) in back.to_array().iter().zip(m.to_array()) {
            assert!((a - b).abs() < 1e-9, "{back:?} {m:?}");
        }
        let mut missing = state.clone();
        missing.name.retain(|n| n != "gripper_joint");
        assert!(joints_from_state(&robot, &missing).is_none());
        let mut nan = state;
        nan.position[0] = f64::NAN;
        assert!(joints_from_state(&robot, &nan).is_none());
    }
}
