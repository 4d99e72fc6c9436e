//! The ROS 2 message types vcr speaks, field for field as their `.msg` files define them (the
//! order is the CDR layout, so it must not change), and their DDS type names.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the UNIX epoch (saturating in 2038, as the message does).
    pub fn from_unix_ns(ns: u64) -> Self {
        Self {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

impl Transform {
    pub fn from_isometry(p: &Isometry3<f64>) -> Self {
        let (t, q) = (p.translation.vector, p.rotation.quaternion());
        Self {
            translation: Vector3 {
                x: t.x,
                y: t.y,
                z: t.z,
            },
            rotation: Quaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            },
        }
    }

    /// The pose, where it is one: finite, and a quaternion of more than zero length
    /// (normalized, as tf2 does).
    pub fn to_isometry(&self) -> Option<Isometry3<f64>> {
        let (v, r) = (self.translation, self.rotation);
        let q = nalgebra::Quaternion::new(r.w, r.x, r.y, r.z);
        let finite = [v.x, v.y, v.z, r.x, r.y, r.z, r.w]
            .iter()
            .all(|x| x.is_finite());
        (finite && q.norm() > 1e-6).then(|| {
            Isometry3::from_parts(
                Translation3::new(v.x, v.y, v.z),
                UnitQuaternion::from_quaternion(q),
            )
        })
    }
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

impl TransformStamped {
    /// `child`'s pose `parent_from_child` in `parent`, at `stamp`.
    pub fn new(
        parent: String,
        child: String,
        stamp: Time,
        parent_from_child: &Isometry3<f64>,
    ) -> Self {
        Self {
            header: Header {
                stamp,
                frame_id: parent,
            },
            child_frame_id: child,
            transform: Transform::from_isometry(parent_from_child),
        }
    }
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// `std_msgs/msg/String`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StringMsg {
    pub data: String,
}

/// `std_msgs/msg/Bool`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BoolMsg {
    pub data: bool,
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`; `level` is one of the `DiagnosticStatus::*` levels.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    pub const OK: u8 = 0;
    pub const WARN: u8 = 1;
    pub const ERROR: u8 = 2;
    pub const STALE: u8 = 3;
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `sensor_msgs/msg/Joy`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Joy {
    pub header: Header,
    pub axes: Vec<f32>,
    pub buttons: Vec<i32>,
}

/// `sensor_msgs/msg/Image`: a depth camera's driver publishes its depth as `16UC1` (mm) or
/// `32FC1` (m), z along the optical axis (REP 118).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImageMsg {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    /// Bytes a row.
    pub step: u32,
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`: the camera's calibration (`k`, row-major: fx, 0, cx; 0, fy,
/// cy; 0, 0, 1).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfoMsg {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

macro_rules! messages {
    ($($t:ty => $package:literal / $name:literal),* $(,)?) => {
        $(
            impl ros2_client::Message for $t {}
            impl RosType for $t {
                const PACKAGE: &'static str = $package;
                const NAME: &'static str = $name;
            }
        )*
    };
}

/// A message with its ROS 2 package and type name (`sensor_msgs`, `JointState`); on DDS it is
/// `sensor_msgs::msg::dds_::JointState_`.
pub trait RosType: ros2_client::Message {
    const PACKAGE: &'static str;
    const NAME: &'static str;

    fn type_name() -> ros2_client::MessageTypeName {
        ros2_client::MessageTypeName::new(Self::PACKAGE, Self::NAME)
    }
}

messages! {
    JointState => "sensor_msgs" / "JointState",
    TfMessage => "tf2_msgs" / "TFMessage",
    StringMsg => "std_msgs" / "String",
    BoolMsg => "std_msgs" / "Bool",
    DiagnosticArray => "diagnostic_msgs" / "DiagnosticArray",
    Twist => "geometry_msgs" / "Twist",
    Joy => "sensor_msgs" / "Joy",
    ImageMsg => "sensor_msgs" / "Image",
    CameraInfoMsg => "sensor_msgs" / "CameraInfo",
}
