//! Records to messages: Foxglove's well-known protobuf schemas where one fits (frames, joint
//! states, scenes, logs, images) and JSON with a JSON Schema for the daemon's own data, so
//! that the Foxglove app shows everything with no setup.

use std::sync::Arc;

use foxglove::messages::{
    CameraCalibration, Color, CompressedImage, CompressedVideo, CubePrimitive, CylinderPrimitive,
    FrameTransform, FrameTransforms, JointState, JointStates, Log, ModelPrimitive,
    PackedElementField, PointCloud, Pose as FgPose, Quaternion, SceneEntity, SceneUpdate,
    TextPrimitive, Timestamp, Vector3 as FgVector3,
};
use foxglove::{Channel, Context};
use kinematics::{MachineJoints, Pose, Robot};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use wire::protocol::{Command, Telemetry};

use collision::scene::base_from_brick;
use control::operator::OperatorInput;
use control::records::{
    CameraInfo, LogLevel, Marker, RawFrame, Record, SiteObject, TickRecord, frame_hex,
};
use control::safety::Reasons;

/// Joint names in the joint-state messages: the machine joints the operator drives.
pub const JOINT_NAMES: [&str; 5] = MachineJoints::NAMES;

/// Every topic the daemon writes.
pub mod topics {
    pub const TF: &str = "/tf";
    pub const SCENE_ROBOT: &str = "/scene/robot";
    pub const SCENE_WORLD: &str = "/scene/world";
    pub const LOG: &str = "/log";
    pub const OPERATOR: &str = "/operator";
    pub const COMMAND: &str = "/link/command";
    pub const TELEMETRY: &str = "/link/telemetry";
    pub const LINK_STATS: &str = "/link/stats";
    /// The machine's uplink as its rate control sees it.
    pub const UPLINK: &str = "/link/uplink";
    pub const LOOP: &str = "/loop";
    pub const PREDICTOR: &str = "/predictor";
    pub const SAFETY: &str = "/safety";
    pub const CONTACTS: &str = "/contacts";
    pub const GRASP: &str = "/grasp";
    pub const RECORDER: &str = "/recorder";
    pub const ROBOT_DESCRIPTION: &str = "/robot_description";
    pub const IMAGE: &str = "/predictive_display/compressed";
    pub const SCENARIO: &str = "/scenario";
    /// A human operator's move-and-wait cycles, one message as each ends.
    pub const OPERATOR_CYCLES: &str = "/scenario/cycles";
    pub const TRUTH_BRICK: &str = "/truth/brick";
    /// Each camera picture's overlay error, as it is measured.
    pub const VIDEO_OVERLAY: &str = "/video/overlay";
    /// The site's depth as points in the base frame (`foxglove.PointCloud`).
    pub const DEPTH_POINTS: &str = "/depth/points";
    /// The registered and the configured objects (`foxglove.SceneUpdate`).
    pub const WORLD_OBJECTS: &str = "/world/objects";
    /// The registration's figures and changes after each depth frame.
    pub const WORLD_REGISTRATION: &str = "/world/registration";

    /// A site camera's H.264 pictures (`foxglove.CompressedVideo`).
    pub fn camera_video(camera: &str) -> String {
        format!("/camera/{camera}/video")
    }

    /// A site camera's calibration (`foxglove.CameraCalibration`).
    pub fn camera_calibration(camera: &str) -> String {
        format!("/camera/{camera}/calibration")
    }

    /// A site camera's optical frame in `/tf`.
    pub fn camera_frame(camera: &str) -> String {
        format!("camera/{camera}")
    }
}

/// The four robots whose joints are recorded, each under its own topic and frame prefix.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointStatesTopic {
    Virtual,
    Predicted,
    Real,
    Truth,
}

impl JointStatesTopic {
    pub const ALL: [Self; 4] = [Self::Virtual, Self::Predicted, Self::Real, Self::Truth];

    pub fn topic(self) -> &'static str {
        match self {
            Self::Virtual => "/joint_states/virtual",
            Self::Predicted => "/joint_states/predicted",
            Self::Real => "/joint_states/real",
            Self::Truth => "/joint_states/truth",
        }
    }

    /// The frame prefix of this robot's links in `/tf`.
    pub fn prefix(self) -> &'static str {
        match self {
            Self::Virtual => "virtual",
            Self::Predicted => "predicted",
            Self::Real => "real",
            Self::Truth => "truth",
        }
    }
}

/// A command as sent: the wire message's fields, its flags spelled out, and the frame.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct CommandMsg {
    #[serde(flatten)]
    pub command: Command,
    pub enable: bool,
    pub estop: bool,
    pub estop_reset: bool,
    /// The encoded frame (COBS, CRC-32) as it goes out on serial and UDP.
    pub frame_hex: String,
}

/// Telemetry as received: the wire message's fields and the frame.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct TelemetryMsg {
    #[serde(flatten)]
    pub telemetry: Telemetry,
    pub frame_hex: String,
}

/// A camera picture's overlay error.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct OverlayMsg {
    pub camera: String,
    #[serde(flatten)]
    pub measure: control::records::OverlayMeasure,
}

#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct SafetyMsg {
    pub reasons: u32,
    pub reason_names: Vec<String>,
    pub enable: bool,
    pub estop_latched: bool,
    pub link_alarm: bool,
    /// Present on ticks; absent on the change events.
    pub requested_rates: Option<[f64; 5]>,
    pub allowed_rates: Option<[f64; 5]>,
}

#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct ContactsMsg {
    pub clearance_m: f64,
    pub grasped: bool,
    pub contacts: u32,
    /// Brick positions in the base frame (centre of the bottom face).
    pub bricks_m: Vec<[f64; 3]>,
}

#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct GraspMsg {
    pub event: String,
    pub brick: usize,
    pub tipped: bool,
}

#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct LoopMsg {
    pub ticks: u64,
    pub late_p99_us: f64,
    pub late_max_us: f64,
    pub commands_dropped: u64,
    pub telemetry: u64,
}

/// One identified axis: factors on the nominal model's parameters.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct IdentifiedAxisMsg {
    pub name: String,
    pub flow_gain: f64,
    pub lag: f64,
    pub servo_gain: f64,
}

#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct PredictorMsg {
    /// Whether the predictor learns the machine online.
    pub adaptive: bool,
    /// Running RMS of the predicted fingertip's error against the telemetry.
    pub uncertainty_mm: Option<f64>,
    /// Updates that moved an estimate.
    pub updates: u64,
    pub axes: Vec<IdentifiedAxisMsg>,
}

#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct RecorderMsg {
    /// Records the full queue refused so far (the control loop never waits for the disk).
    pub dropped: u64,
}

#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct MarkerMsg {
    pub event: Marker,
    pub name: String,
}

/// The site's registered world after a depth frame.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct WorldMsg {
    pub objects: Vec<SiteObject>,
    /// What the frame changed, in words ("brick 2 moved 42 mm").
    pub changes: Vec<String>,
}

/// The simulated machine's bricks, as the machine itself and the site's changes moved them.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct TruthBrickMsg {
    /// The first brick: x, y, z of the bottom face's centre (m, base frame) and yaw (rad).
    pub brick: [f64; 4],
    pub grasped: bool,
    /// Every brick the site has, in its numbering's order.
    #[serde(default)]
    pub bricks: Vec<[f64; 4]>,
}

/// The URDF, as ROS's `std_msgs/String` carries `robot_description`.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
pub struct RobotDescriptionMsg {
    pub data: String,
}

/// The bytes of a `frame_hex` string.
pub fn parse_hex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

/// Machine joints back from a joint-state message written here.
pub fn joints_from_states(robot: Option<&Robot>, m: &JointStates) -> Option<MachineJoints> {
    let position = |name: &str| m.joints.iter().find(|j| j.name == name)?.position;
    // The URDF's joints (as ROS carries them), or the machine's own five in recordings made
    // before they were.
    if let Some(robot) = robot
        && position("gripper_joint").is_some()
    {
        return kinematics::urdf::machine_from_positions(robot, position)
            .filter(|q| q.to_array().iter().all(|v| v.is_finite()));
    }
    let a = JOINT_NAMES.map(position);
    a.iter()
        .all(|v| v.is_some_and(f64::is_finite))
        .then(|| MachineJoints::from_array(a.map(|v| v.unwrap_or(f64::NAN))))
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn vector(v: &Vector3<f64>) -> FgVector3 {
    FgVector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

/// The renderer's colours, so that the app's 3D panel looks like the predictive display.
fn colour(m: &assets::palette::Material) -> Color {
    let [r, g, b, a] = m.color.map(f64::from);
    Color { r, g, b, a }
}

fn quaternion(q: &UnitQuaternion<f64>) -> Quaternion {
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn fg_pose(p: &Isometry3<f64>) -> FgPose {
    FgPose {
        position: Some(vector(&p.translation.vector)),
        orientation: Some(quaternion(&p.rotation)),
    }
}

fn isometry(p: &Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        p.translation,
        UnitQuaternion::from_rotation_matrix(&p.rotation),
    )
}

/// The robot parts drawn from meshes, and the link frame each is fixed in.
const MODEL_LINKS: [(&str, &str); 9] = [
    ("base", "base_link"),
    ("swing", "swing"),
    ("boom", "boom"),
    ("arm", "arm"),
    ("fixed_plate", "fixed_plate"),
    ("upper_gripper", "upper_gripper"),
    ("lower_gripper", "lower_gripper"),
    ("gripper_rods", "gripper_rods"),
    ("knighthead", "knighthead"),
];

/// Scene updates go out at most this often (the robot's meshes far less: they do not change).
const WORLD_PERIOD_NS: u64 = 100_000_000;
const ROBOT_PERIOD_NS: u64 = 5_000_000_000;

/// A JSON channel with a JSON Schema under a short name (`vcr.Safety`, not the Rust path).
pub struct JsonChannel<T> {
    raw: Arc<foxglove::RawChannel>,
    _message: std::marker::PhantomData<fn(&T)>,
}

impl<T: Serialize + JsonSchema> JsonChannel<T> {
    fn new(
        ctx: &Arc<Context>,
        topic: &str,
        schema_name: &str,
    ) -> Result<Self, foxglove::FoxgloveError> {
        let settings = schemars::generate::SchemaSettings::draft07().with(|o| {
            // Foxglove resolves no external references.
            o.inline_subschemas = true;
        });
        let schema = settings.into_generator().into_root_schema_for::<T>();
        let data = serde_json::to_vec(&schema).unwrap_or_default();
        let raw = ctx
            .channel_builder(topic)
            .message_encoding("json")
            .schema(foxglove::Schema::new(schema_name, "jsonschema", data))
            .build_raw()?;
        Ok(Self {
            raw,
            _message: std::marker::PhantomData,
        })
    }

    pub fn log_with_time(&self, msg: &T, ns: u64) {
        if let Ok(bytes) = serde_json::to_vec(msg) {
            self.raw
                .log_with_meta(&bytes, foxglove::PartialMetadata { log_time: Some(ns) });
        }
    }
}

/// Every channel, in one Foxglove context.
pub struct Writer {
    /// Channels hold their context weakly: without this, a recording with no live server
    /// would log into a context that no longer exists.
    _ctx: Arc<Context>,
    robot: Robot,
    epoch_ns: u64,
    tf: Channel<FrameTransforms>,
    joints: [Channel<JointStates>; 4],
    scene_robot: Channel<SceneUpdate>,
    scene_world: Channel<SceneUpdate>,
    log: Channel<Log>,
    operator: JsonChannel<OperatorInput>,
    command: JsonChannel<CommandMsg>,
    telemetry: JsonChannel<TelemetryMsg>,
    link_stats: JsonChannel<wire::LinkStats>,
    uplink: JsonChannel<control::records::UplinkRate>,
    loop_stats: JsonChannel<LoopMsg>,
    predictor: JsonChannel<PredictorMsg>,
    safety: JsonChannel<SafetyMsg>,
    contacts: JsonChannel<ContactsMsg>,
    grasp: JsonChannel<GraspMsg>,
    recorder: JsonChannel<RecorderMsg>,
    robot_description: JsonChannel<RobotDescriptionMsg>,
    scenario: JsonChannel<MarkerMsg>,
    cycles: JsonChannel<control::human::Cycle>,
    truth_brick: JsonChannel<TruthBrickMsg>,
    overlay: JsonChannel<OverlayMsg>,
    depth_points: Channel<PointCloud>,
    world_objects: Channel<SceneUpdate>,
    world_registration: JsonChannel<WorldMsg>,
    image: Channel<CompressedImage>,
    /// Each site camera's video and calibration channels, opened at its first picture.
    cameras: Vec<(
        Arc<str>,
        Channel<CompressedVideo>,
        Channel<CameraCalibration>,
    )>,
    urdf: String,
    next_world_ns: u64,
    next_robot_ns: u64,
}

impl std::fmt::Debug for Writer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Writer").finish_non_exhaustive()
    }
}

impl Writer {
    pub fn new(
        ctx: &Arc<Context>,
        robot: Robot,
        epoch_ns: u64,
        urdf: &str,
    ) -> Result<Self, foxglove::FoxgloveError> {
        let joints = JointStatesTopic::ALL.map(|t| ctx.channel_builder(t.topic()).build());
        let w = Self {
            _ctx: ctx.clone(),
            robot,
            epoch_ns,
            tf: ctx.channel_builder(topics::TF).build(),
            joints,
            scene_robot: ctx.channel_builder(topics::SCENE_ROBOT).build(),
            scene_world: ctx.channel_builder(topics::SCENE_WORLD).build(),
            log: ctx.channel_builder(topics::LOG).build(),
            operator: JsonChannel::new(ctx, topics::OPERATOR, "vcr.OperatorInput")?,
            command: JsonChannel::new(ctx, topics::COMMAND, "vcr.Command")?,
            telemetry: JsonChannel::new(ctx, topics::TELEMETRY, "vcr.Telemetry")?,
            link_stats: JsonChannel::new(ctx, topics::LINK_STATS, "vcr.LinkStats")?,
            uplink: JsonChannel::new(ctx, topics::UPLINK, "vcr.UplinkRate")?,
            loop_stats: JsonChannel::new(ctx, topics::LOOP, "vcr.Loop")?,
            predictor: JsonChannel::new(ctx, topics::PREDICTOR, "vcr.Predictor")?,
            safety: JsonChannel::new(ctx, topics::SAFETY, "vcr.Safety")?,
            contacts: JsonChannel::new(ctx, topics::CONTACTS, "vcr.Contacts")?,
            grasp: JsonChannel::new(ctx, topics::GRASP, "vcr.Grasp")?,
            recorder: JsonChannel::new(ctx, topics::RECORDER, "vcr.Recorder")?,
            robot_description: JsonChannel::new(ctx, topics::ROBOT_DESCRIPTION, "std_msgs/String")?,
            image: ctx.channel_builder(topics::IMAGE).build(),
            scenario: JsonChannel::new(ctx, topics::SCENARIO, "vcr.Marker")?,
            cycles: JsonChannel::new(ctx, topics::OPERATOR_CYCLES, "vcr.OperatorCycle")?,
            truth_brick: JsonChannel::new(ctx, topics::TRUTH_BRICK, "vcr.TruthBrick")?,
            overlay: JsonChannel::new(ctx, topics::VIDEO_OVERLAY, "vcr.VideoOverlay")?,
            depth_points: ctx.channel_builder(topics::DEPTH_POINTS).build(),
            world_objects: ctx.channel_builder(topics::WORLD_OBJECTS).build(),
            world_registration: JsonChannel::new(
                ctx,
                topics::WORLD_REGISTRATION,
                "vcr.WorldRegistration",
            )?,
            cameras: Vec::new(),
            urdf: urdf.to_owned(),
            next_world_ns: 0,
            next_robot_ns: 0,
        };
        w.robot_description.log_with_time(
            &RobotDescriptionMsg {
                data: w.urdf.clone(),
            },
            epoch_ns,
        );
        Ok(w)
    }

    fn ns(&self, t_us: u64) -> u64 {
        self.epoch_ns + t_us * 1000
    }

    pub fn log(&self, level: LogLevel, text: &str) {
        let ns = unix_now_or(self.epoch_ns);
        self.log_at(ns, level, text);
    }

    fn log_at(&self, ns: u64, level: LogLevel, text: &str) {
        use foxglove::messages::log::Level as L;
        let level = match level {
            LogLevel::Info => L::Info,
            LogLevel::Warning => L::Warning,
            LogLevel::Error => L::Error,
        };
        self.log.log_with_time(
            &Log {
                timestamp: Some(timestamp(ns)),
                level: level as i32,
                message: text.to_owned(),
                name: "vcrd".into(),
                file: String::new(),
                line: 0,
            },
            ns,
        );
    }

    pub fn recorder_dropped(&self, dropped: u64) {
        self.recorder
            .log_with_time(&RecorderMsg { dropped }, unix_now_or(self.epoch_ns));
    }

    /// Writes one record to its channels (and the log where it says something).
    pub fn write(&mut self, r: &Record) {
        match r {
            Record::Tick(t) => self.tick(t),
            Record::Input { t_us, input } => self.operator.log_with_time(input, self.ns(*t_us)),
            Record::Command {
                t_us,
                command,
                frame,
            } => self.write_command(*t_us, command, frame),
            Record::Telemetry {
                t_us,
                telemetry,
                frame,
            } => self.write_telemetry(*t_us, telemetry, frame),
            Record::Safety {
                t_us,
                reasons,
                estop_latched,
                link_alarm,
            } => self.write_safety(*t_us, *reasons, *estop_latched, *link_alarm),
            Record::Grasp { t_us, event } => self.write_grasp(*t_us, event),
            Record::Loop {
                t_us,
                ticks,
                late_p99_us,
                late_max_us,
                commands_dropped,
                telemetry,
            } => self.loop_stats.log_with_time(
                &LoopMsg {
                    ticks: *ticks,
                    late_p99_us: *late_p99_us,
                    late_max_us: *late_max_us,
                    commands_dropped: *commands_dropped,
                    telemetry: *telemetry,
                },
                self.ns(*t_us),
            ),
            Record::Link { t_us, stats } => self.link_stats.log_with_time(stats, self.ns(*t_us)),
            Record::Predictor {
                t_us,
                adaptive,
                estimates,
                uncertainty_mm,
            } => self.write_predictor(*t_us, *adaptive, estimates, *uncertainty_mm),
            Record::Marker { t_us, marker, name } => self.write_marker(*t_us, *marker, name),
            Record::Truth {
                t_us,
                joints,
                bricks,
                grasped,
            } => self.write_truth(*t_us, joints, bricks, *grasped),
            Record::Cycle { t_us, cycle } => self.cycles.log_with_time(cycle, self.ns(*t_us)),
            Record::Log { t_us, level, text } => self.log_at(self.ns(*t_us), *level, text),
            Record::Image { t_us, png } => self.write_image(*t_us, png),
            Record::Video {
                t_us,
                camera,
                annexb,
                calibration,
            } => self.write_video(*t_us, camera, annexb, calibration.as_deref()),
            Record::SiteWorld {
                t_us,
                objects,
                changes,
            } => self.write_world(*t_us, objects, changes),
            Record::DepthPoints { t_us, points } => self.write_depth(*t_us, points),
            Record::Uplink { t_us, rate } => self.uplink.log_with_time(rate, self.ns(*t_us)),
            Record::Overlay {
                t_us,
                camera,
                measure,
            } => self.overlay.log_with_time(
                &OverlayMsg {
                    camera: camera.to_string(),
                    measure: *measure,
                },
                self.ns(*t_us),
            ),
        }
    }

    /// A camera's picture; with a key frame its calibration, and its optical frame in `/tf`.
    fn write_video(
        &mut self,
        t_us: u64,
        camera: &Arc<str>,
        annexb: &[u8],
        calibration: Option<&CameraInfo>,
    ) {
        let ns = self.ns(t_us);
        let k = match self.cameras.iter().position(|(c, ..)| c == camera) {
            Some(k) => k,
            None => {
                let ctx = &self._ctx;
                self.cameras.push((
                    camera.clone(),
                    ctx.channel_builder(topics::camera_video(camera)).build(),
                    ctx.channel_builder(topics::camera_calibration(camera))
                        .build(),
                ));
                self.cameras.len() - 1
            }
        };
        let frame_id = topics::camera_frame(camera);
        let (_, video, calib) = &self.cameras[k];
        if let Some(c) = calibration {
            // The projection of a camera without distortion: K with a zero fourth column.
            let p = vec![
                c.k[0], c.k[1], c.k[2], 0.0, c.k[3], c.k[4], c.k[5], 0.0, c.k[6], c.k[7], c.k[8],
                0.0,
            ];
            calib.log_with_time(
                &CameraCalibration {
                    timestamp: Some(timestamp(ns)),
                    frame_id: frame_id.clone(),
                    width: c.width,
                    height: c.height,
                    distortion_model: "plumb_bob".into(),
                    d: vec![0.0; 5],
                    k: c.k.to_vec(),
                    r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    p,
                },
                ns,
            );
            let pose = &c.parent_from_camera;
            let tf = FrameTransform {
                timestamp: Some(timestamp(ns)),
                parent_frame_id: c.parent_frame.clone(),
                child_frame_id: frame_id.clone(),
                translation: Some(vector(&pose.translation.vector)),
                rotation: Some(quaternion(&pose.rotation)),
            };
            self.tf.log_with_time(
                &FrameTransforms {
                    transforms: vec![tf],
                },
                ns,
            );
        }
        video.log_with_time(
            &CompressedVideo {
                timestamp: Some(timestamp(ns)),
                frame_id,
                data: annexb.to_vec().into(),
                format: "h264".into(),
            },
            ns,
        );
    }

    fn write_command(&self, t_us: u64, c: &Command, frame: &RawFrame) {
        use wire::protocol::command_flags as f;
        let msg = CommandMsg {
            command: *c,
            enable: c.flags & f::ENABLE != 0,
            estop: c.flags & f::ESTOP != 0,
            estop_reset: c.flags & f::ESTOP_RESET != 0,
            frame_hex: frame_hex(frame.as_slice()),
        };
        self.command.log_with_time(&msg, self.ns(t_us));
    }

    fn write_telemetry(&self, t_us: u64, t: &Telemetry, frame: &RawFrame) {
        let msg = TelemetryMsg {
            telemetry: *t,
            frame_hex: frame_hex(frame.as_slice()),
        };
        self.telemetry.log_with_time(&msg, self.ns(t_us));
    }

    /// A change of the safety state: a log line at its level, and the safety channel.
    fn write_safety(&self, t_us: u64, reasons: Reasons, estop_latched: bool, link_alarm: bool) {
        let names = reason_names(reasons);
        let ns = self.ns(t_us);
        let text = format!(
            "safety: {}",
            control::safety::status_text(reasons, estop_latched, link_alarm)
        );
        let level = if estop_latched || link_alarm {
            LogLevel::Error
        } else if names.is_empty() {
            LogLevel::Info
        } else {
            LogLevel::Warning
        };
        self.log_at(ns, level, &text);
        self.safety.log_with_time(
            &SafetyMsg {
                reasons: reasons.bits(),
                reason_names: names,
                enable: false,
                estop_latched,
                link_alarm,
                requested_rates: None,
                allowed_rates: None,
            },
            ns,
        );
    }

    fn write_grasp(&self, t_us: u64, event: &collision::GraspEvent) {
        let (name, brick, tipped) = match event {
            collision::GraspEvent::Grasped { brick } => ("grasped", *brick, false),
            collision::GraspEvent::Released { brick, tipped } => ("released", *brick, *tipped),
        };
        let ns = self.ns(t_us);
        self.log_at(ns, LogLevel::Info, &format!("brick {brick} {name}"));
        self.grasp.log_with_time(
            &GraspMsg {
                event: name.into(),
                brick,
                tipped,
            },
            ns,
        );
    }

    fn write_predictor(
        &self,
        t_us: u64,
        adaptive: bool,
        estimates: &control::identify::Estimates,
        uncertainty_mm: Option<f64>,
    ) {
        self.predictor.log_with_time(
            &PredictorMsg {
                adaptive,
                uncertainty_mm,
                updates: estimates.updates,
                axes: control::identify::AXIS_NAMES
                    .iter()
                    .zip(estimates.axes)
                    .map(|(name, a)| IdentifiedAxisMsg {
                        name: (*name).to_owned(),
                        flow_gain: a.flow_gain,
                        lag: a.lag,
                        servo_gain: a.servo_gain,
                    })
                    .collect(),
            },
            self.ns(t_us),
        );
    }

    fn write_marker(&self, t_us: u64, marker: Marker, name: &str) {
        let ns = self.ns(t_us);
        self.log_at(
            ns,
            LogLevel::Info,
            &format!("scenario: {} {name}", marker.as_str()),
        );
        self.scenario.log_with_time(
            &MarkerMsg {
                event: marker,
                name: name.into(),
            },
            ns,
        );
    }

    /// The simulated machine's truth: its brick, its joints and its frames.
    fn write_truth(&self, t_us: u64, joints: &MachineJoints, bricks: &[[f64; 4]], grasped: bool) {
        let ns = self.ns(t_us);
        if let Some(brick) = bricks.first().copied() {
            self.truth_brick.log_with_time(
                &TruthBrickMsg {
                    brick,
                    grasped,
                    bricks: bricks.to_vec(),
                },
                ns,
            );
        }
        self.joint_states(JointStatesTopic::Truth, joints, ns);
        let mut tf = Vec::with_capacity(12);
        self.robot_transforms(JointStatesTopic::Truth.prefix(), joints, ns, &mut tf);
        self.tf
            .log_with_time(&FrameTransforms { transforms: tf }, ns);
    }

    fn write_image(&self, t_us: u64, png: &[u8]) {
        let ns = self.ns(t_us);
        self.image.log_with_time(
            &CompressedImage {
                timestamp: Some(timestamp(ns)),
                frame_id: "predictive_display".into(),
                data: png.to_vec().into(),
                format: "png".into(),
            },
            ns,
        );
    }

    /// The URDF's joint names and values, as the ROS topics carry them, so that a URDF layer
    /// animates the model from these alone.
    fn joint_states(&self, which: JointStatesTopic, q: &MachineJoints, ns: u64) {
        let joints = kinematics::urdf::joint_positions(&self.robot, q)
            .into_iter()
            .map(|(name, position)| JointState {
                name,
                position: Some(position),
                ..JointState::default()
            })
            .collect();
        self.joints[which as usize].log_with_time(
            &JointStates {
                timestamp: Some(timestamp(ns)),
                joints,
            },
            ns,
        );
    }

    /// `world → prefix/base_link`, then every link from the base (each link's pose in the
    /// base frame, so one message fixes the whole robot).
    fn robot_transforms(
        &self,
        prefix: &str,
        q: &MachineJoints,
        ns: u64,
        out: &mut Vec<FrameTransform>,
    ) {
        let frames = self.robot.frames_at(q);
        let base = format!("{prefix}/base_link");
        let stamp = Some(timestamp(ns));
        let transform = |parent: &str, child: String, p: &Isometry3<f64>| FrameTransform {
            timestamp: stamp,
            parent_frame_id: parent.to_owned(),
            child_frame_id: child,
            translation: Some(vector(&p.translation.vector)),
            rotation: Some(quaternion(&p.rotation)),
        };
        out.push(transform(
            "world",
            base.clone(),
            &kinematics::urdf::world_from_base(),
        ));
        for (name, pose) in frames.named().into_iter().skip(1) {
            out.push(transform(
                &base,
                format!("{prefix}/{name}"),
                &isometry(&pose),
            ));
        }
    }

    fn tick(&mut self, t: &TickRecord) {
        let ns = self.ns(t.t_us);
        for (which, q) in [
            (JointStatesTopic::Virtual, t.virtual_q),
            (JointStatesTopic::Predicted, t.predicted_q),
            (JointStatesTopic::Real, t.real_q),
        ] {
            if let Some(q) = q {
                self.joint_states(which, &q, ns);
            }
        }
        let mut tf = Vec::with_capacity(24);
        for (which, q) in [
            (JointStatesTopic::Predicted, t.predicted_q),
            (JointStatesTopic::Real, t.real_q),
        ] {
            if let Some(q) = q {
                self.robot_transforms(which.prefix(), &q, ns, &mut tf);
            }
        }
        if !tf.is_empty() {
            self.tf
                .log_with_time(&FrameTransforms { transforms: tf }, ns);
        }
        self.safety.log_with_time(
            &SafetyMsg {
                reasons: t.decision.reasons.bits(),
                reason_names: reason_names(t.decision.reasons),
                enable: t.decision.enable,
                estop_latched: t.estop_latched,
                link_alarm: t.link_alarm,
                requested_rates: Some(t.requested_rates),
                allowed_rates: Some(t.decision.rates),
            },
            ns,
        );
        let bricks = &t.bricks[..usize::from(t.brick_count).min(t.bricks.len())];
        self.contacts.log_with_time(
            &ContactsMsg {
                clearance_m: t.clearance_m,
                grasped: t.grasped,
                contacts: t.contacts,
                bricks_m: bricks.iter().map(|b| b.translation.vector.into()).collect(),
            },
            ns,
        );
        if ns >= self.next_robot_ns {
            self.next_robot_ns = ns + ROBOT_PERIOD_NS;
            self.scene_robot.log_with_time(&self.robot_scene(ns), ns);
        }
        if ns >= self.next_world_ns {
            self.next_world_ns = ns + WORLD_PERIOD_NS;
            let mut entities = vec![self.world_entity(ns, bricks)];
            for (which, q) in [
                (JointStatesTopic::Predicted, t.predicted_q),
                (JointStatesTopic::Real, t.real_q),
            ] {
                if let Some(q) = q {
                    entities.push(self.cylinder_entity(which, &q, ns));
                }
            }
            self.scene_world.log_with_time(
                &SceneUpdate {
                    deletions: Vec::new(),
                    entities,
                },
                ns,
            );
        }
    }

    /// The robot's meshes, fixed in their link frames: the predicted robot solid, the real
    /// robot a translucent ghost (as on the renderer's predictive display).
    fn robot_scene(&self, ns: u64) -> SceneUpdate {
        let entities = [
            (JointStatesTopic::Predicted, colour(&assets::palette::PAINT)),
            (JointStatesTopic::Real, colour(&assets::palette::GHOST)),
        ]
        .into_iter()
        .flat_map(|(which, color)| {
            MODEL_LINKS.iter().filter_map(move |(mesh, link)| {
                let data = assets::stl_bytes(mesh)?;
                Some(SceneEntity {
                    timestamp: Some(timestamp(ns)),
                    frame_id: format!("{}/{link}", which.prefix()),
                    id: format!("{}/{mesh}", which.prefix()),
                    frame_locked: true,
                    models: vec![ModelPrimitive {
                        pose: Some(fg_pose(&Isometry3::identity())),
                        scale: Some(FgVector3 {
                            x: 1.0,
                            y: 1.0,
                            z: 1.0,
                        }),
                        color: Some(color),
                        override_color: true,
                        url: String::new(),
                        media_type: "model/stl".into(),
                        data: data.to_vec().into(),
                    }],
                    ..SceneEntity::default()
                })
            })
        })
        .collect();
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }

    /// The depth's points as `foxglove.PointCloud` in the base frame: x, y, z as float32.
    fn write_depth(&self, t_us: u64, points: &[[f32; 3]]) {
        let ns = self.ns(t_us);
        let mut data = Vec::with_capacity(points.len() * 12);
        for p in points {
            for v in p {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
        let field = |name: &str, offset: u32| PackedElementField {
            name: name.into(),
            offset,
            r#type: foxglove::messages::packed_element_field::NumericType::Float32 as i32,
        };
        self.depth_points.log_with_time(
            &PointCloud {
                timestamp: Some(timestamp(ns)),
                frame_id: "real/base_link".into(),
                pose: Some(fg_pose(&Isometry3::identity())),
                point_stride: 12,
                fields: vec![field("x", 0), field("y", 4), field("z", 8)],
                data: data.into(),
            },
            ns,
        );
    }

    /// The registered objects as solid cubes, the configured ones as faint ones with their
    /// names, and the figures as JSON.
    fn write_world(&self, t_us: u64, objects: &[SiteObject], changes: &[String]) {
        let ns = self.ns(t_us);
        let bh = self.robot.description().parts.brick_size_m[1];
        let cube = |pose: &[f64; 4], color: Color| self.brick_cube(&base_from_brick(pose), color);
        let label = |o: &SiteObject| TextPrimitive {
            pose: Some(fg_pose(&Isometry3::translation(
                o.pose[0],
                o.pose[1] + bh + 0.05,
                o.pose[2],
            ))),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: Some(Color {
                r: 1.0,
                g: 1.0,
                b: 1.0,
                a: 1.0,
            }),
            text: format!("brick {}", o.id),
        };
        let registered = Color {
            r: 0.2,
            g: 0.8,
            b: 0.3,
            a: 0.9,
        };
        let configured = Color {
            r: 0.7,
            g: 0.7,
            b: 0.7,
            a: 0.3,
        };
        let entity = |id: &str, cubes: Vec<CubePrimitive>, texts: Vec<TextPrimitive>| SceneEntity {
            timestamp: Some(timestamp(ns)),
            frame_id: "real/base_link".into(),
            id: id.into(),
            cubes,
            texts,
            ..SceneEntity::default()
        };
        let present: Vec<&SiteObject> = objects.iter().filter(|o| o.present).collect();
        self.world_objects.log_with_time(
            &SceneUpdate {
                deletions: Vec::new(),
                entities: vec![
                    entity(
                        "registered",
                        present.iter().map(|o| cube(&o.pose, registered)).collect(),
                        present.iter().map(|o| label(o)).collect(),
                    ),
                    entity(
                        "configured",
                        objects
                            .iter()
                            .filter_map(|o| o.configured.as_ref())
                            .map(|p| cube(p, configured))
                            .collect(),
                        Vec::new(),
                    ),
                ],
            },
            ns,
        );
        self.world_registration.log_with_time(
            &WorldMsg {
                objects: objects.to_vec(),
                changes: changes.to_vec(),
            },
            ns,
        );
    }

    /// A brick of the description's size at `base_from_brick` (its bottom face's centre).
    fn brick_cube(&self, base_from_brick: &Isometry3<f64>, color: Color) -> CubePrimitive {
        let [bl, bh, bw] = self.robot.description().parts.brick_size_m;
        CubePrimitive {
            pose: Some(fg_pose(
                &(base_from_brick * Isometry3::translation(0.0, 0.5 * bh, 0.0)),
            )),
            size: Some(FgVector3 {
                x: bl,
                y: bh,
                z: bw,
            }),
            color: Some(color),
        }
    }

    fn world_entity(&self, ns: u64, bricks: &[Isometry3<f64>]) -> SceneEntity {
        let parts = &self.robot.description().parts;
        let mut cubes: Vec<CubePrimitive> = bricks
            .iter()
            .map(|b| self.brick_cube(b, colour(&assets::palette::BRICK)))
            .collect();
        let [sx, sz] = parts.surface_size_m;
        let th = parts.surface_thickness_m;
        cubes.push(CubePrimitive {
            pose: Some(fg_pose(&Isometry3::translation(0.0, -0.5 * th, 0.0))),
            size: Some(FgVector3 {
                x: sx,
                y: th,
                z: sz,
            }),
            color: Some(colour(&assets::palette::SURFACE)),
        });
        SceneEntity {
            timestamp: Some(timestamp(ns)),
            frame_id: "predicted/base_link".into(),
            id: "world".into(),
            cubes,
            ..SceneEntity::default()
        }
    }

    /// The cylinders, barrel and rod, rebuilt from their pins at this pose.
    fn cylinder_entity(&self, which: JointStatesTopic, q: &MachineJoints, ns: u64) -> SceneEntity {
        let frames = self.robot.frames_at(q);
        let color = colour(match which {
            JointStatesTopic::Real => &assets::palette::GHOST,
            _ => &assets::palette::CHROME,
        });
        let mut cylinders = Vec::with_capacity(8);
        for (state, body) in self
            .robot
            .cylinders(&frames, q)
            .iter()
            .zip(self.robot.cylinder_bodies())
        {
            if let Some(solid) = collision::cylinders::solid(state, body) {
                for s in [solid.barrel, solid.rod] {
                    cylinders.push(segment_cylinder(s.from_m, s.to_m, s.radius_m, color));
                }
            }
        }
        SceneEntity {
            timestamp: Some(timestamp(ns)),
            frame_id: format!("{}/base_link", which.prefix()),
            id: format!("{}/cylinders", which.prefix()),
            cylinders,
            ..SceneEntity::default()
        }
    }
}

/// A Foxglove cylinder (axis along its z) from one point to another.
fn segment_cylinder(
    from: Point3<f64>,
    to: Point3<f64>,
    radius_m: f64,
    color: Color,
) -> CylinderPrimitive {
    let axis = to - from;
    let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let centre = nalgebra::center(&from, &to);
    CylinderPrimitive {
        pose: Some(fg_pose(&Isometry3::from_parts(
            centre.coords.into(),
            rotation,
        ))),
        size: Some(FgVector3 {
            x: 2.0 * radius_m,
            y: 2.0 * radius_m,
            z: axis.norm(),
        }),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Some(color),
    }
}

fn unix_now_or(fallback: u64) -> u64 {
    match super::unix_now_ns() {
        0 => fallback,
        t => t,
    }
}

/// The names of the safety reasons set.
pub fn reason_names(reasons: Reasons) -> Vec<String> {
    reasons.names().map(str::to_owned).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trips() {
        let b = [0u8, 1, 0xab, 0xff];
        assert_eq!(parse_hex(&frame_hex(&b)).unwrap(), b);
        assert!(parse_hex("abc").is_none());
        assert!(parse_hex("zz").is_none());
    }

    #[test]
    fn segments_become_cylinders_along_them() {
        let c = segment_cylinder(
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.0, 2.0, 0.0),
            0.1,
            colour(&assets::palette::PAINT),
        );
        let p = c.pose.unwrap();
        let q = p.orientation.unwrap();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        let z = q * Vector3::z();
        assert!((z - Vector3::y()).norm() < 1e-12);
        assert!((p.position.unwrap().y - 1.0).abs() < 1e-12);
        assert!((c.size.unwrap().z - 2.0).abs() < 1e-12);
    }
}
