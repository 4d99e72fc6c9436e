//! The daemon's state as ROS messages, without DDS: joint states with the URDF's names, the
//! links on `/tf` in the URDF's tree under per-robot prefixes, and diagnostics.

use control::records::TickRecord;
use kinematics::{MachineJoints, Robot};
use nalgebra::{Isometry3, UnitQuaternion};

use crate::msg::{
    DiagnosticArray, DiagnosticStatus, Header, JointState, KeyValue, Time, TransformStamped,
};

/// The three machines the daemon publishes, each with its topic and frame prefix.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Machine {
    /// What the operator commands, answering at once.
    Virtual,
    /// Where the real machine is predicted to be now.
    Predicted,
    /// The real machine as its latest (delayed) telemetry shows it.
    Real,
}

impl Machine {
    pub const ALL: [Self; 3] = [Self::Virtual, Self::Predicted, Self::Real];

    /// The topic under the machine's namespace: the real machine's is plain `joint_states`,
    /// where `robot_state_publisher` looks for it.
    pub fn joint_states_topic(self) -> &'static str {
        match self {
            Self::Virtual => "virtual/joint_states",
            Self::Predicted => "predicted/joint_states",
            Self::Real => "joint_states",
        }
    }

    /// The frame prefix below the namespace (`vcr_lab_1/real/base_link`).
    pub fn prefix(self) -> &'static str {
        match self {
            Self::Virtual => "virtual",
            Self::Predicted => "predicted",
            Self::Real => "real",
        }
    }

    pub fn of(self, t: &TickRecord) -> Option<MachineJoints> {
        match self {
            Self::Virtual => t.virtual_q,
            Self::Predicted => t.predicted_q,
            Self::Real => t.real_q,
        }
    }
}

/// Converts the daemon's state for one robot description and namespace.
#[derive(Debug)]
pub struct StateMessages {
    robot: Robot,
    namespace: String,
    /// Each named link's parent in the URDF tree.
    parents: Vec<(&'static str, String)>,
    /// UNIX time (ns) at the daemon clock's zero.
    epoch_ns: u64,
}

impl StateMessages {
    pub fn new(robot: Robot, namespace: &str, epoch_ns: u64) -> Self {
        let tree = kinematics::urdf::link_parents(&robot);
        let named = robot.frames_at(&MachineJoints::default()).named();
        let parents = named
            .iter()
            .filter_map(|(name, _)| {
                let parent = tree.iter().find(|(c, _)| c == name)?.1.clone();
                Some((*name, parent))
            })
            .collect();
        Self {
            robot,
            namespace: namespace.to_owned(),
            parents,
            epoch_ns,
        }
    }

    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    pub fn stamp(&self, t_us: u64) -> Time {
        Time::from_unix_ns(self.epoch_ns + t_us * 1000)
    }

    /// The frame of a link of one machine: `<namespace>/<prefix>/<link>`.
    pub fn frame(&self, which: Machine, link: &str) -> String {
        format!("{}/{}/{link}", self.namespace, which.prefix())
    }

    /// A machine's joint state with the URDF's joint names and values.
    pub fn joint_state(&self, q: &MachineJoints, t_us: u64) -> JointState {
        let (name, position) = kinematics::urdf::joint_positions(&self.robot, q)
            .into_iter()
            .unzip();
        JointState {
            header: Header {
                stamp: self.stamp(t_us),
                frame_id: String::new(),
            },
            name,
            position,
            velocity: Vec::new(),
            effort: Vec::new(),
        }
    }

    /// `world → base_link`, then every link from its URDF parent, for one machine.
    pub fn transforms(
        &self,
        which: Machine,
        q: &MachineJoints,
        t_us: u64,
    ) -> Vec<TransformStamped> {
        let stamp = self.stamp(t_us);
        let frames = self.robot.frames_at(q);
        let named = frames.named();
        let pose_of = |link: &str| {
            named
                .iter()
                .find(|(n, _)| *n == link)
                .map(|(_, p)| isometry(p))
        };
        let stamped = |parent: String, child: String, p: &Isometry3<f64>| {
            TransformStamped::new(parent, child, stamp, p)
        };
        let mut out = vec![stamped(
            "world".into(),
            self.frame(which, "base_link"),
            &kinematics::urdf::world_from_base(),
        )];
        for (link, parent) in &self.parents {
            let (Some(child_pose), Some(parent_pose)) = (pose_of(link), pose_of(parent)) else {
                continue;
            };
            out.push(stamped(
                self.frame(which, parent),
                self.frame(which, link),
                &(parent_pose.inverse() * child_pose),
            ));
        }
        out
    }
}

fn isometry(p: &kinematics::Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        p.translation,
        UnitQuaternion::from_rotation_matrix(&p.rotation),
    )
}

/// The latest link, safety, loop and recorder state, as the records report it.
#[derive(Clone, Debug, Default)]
pub struct RecordedHealth {
    /// The newest tick: the machines, the delays and the safety state.
    pub tick: Option<TickRecord>,
    pub link: Option<wire::LinkStats>,
    pub late_p99_us: f64,
    pub commands_dropped: u64,
    pub recorder_enabled: bool,
    pub recorder_dropped: u64,
    /// Records the ROS thread's own queue refused.
    pub ros_dropped: u64,
}

fn kv(key: &str, value: impl std::fmt::Display) -> KeyValue {
    KeyValue {
        key: key.to_owned(),
        value: value.to_string(),
    }
}

fn ms(v: Option<f64>) -> String {
    v.map_or_else(|| "unknown".into(), |v| format!("{v:.1}"))
}

impl RecordedHealth {
    /// `diagnostic_msgs/DiagnosticArray`: one status each for the link, safety, the control
    /// loop and the recorder, named `vcrd/<namespace>: …` with the namespace as hardware id.
    /// The link's figures as diagnostic values: the delays, and the link's counters where
    /// they are known.
    fn link_values(&self, up: Option<f64>, down: Option<f64>) -> Vec<KeyValue> {
        let mut values = vec![kv("uplink_ms", ms(up)), kv("downlink_ms", ms(down))];
        if let Some(l) = &self.link {
            values.extend([
                kv("frames_sent", l.sent),
                kv("frames_received", l.received),
                kv("write_errors", l.write_errors),
                kv("reopens", l.reopens),
                kv("foreign_datagrams", l.foreign),
            ]);
            if let Some(f) = &l.framing {
                values.extend([
                    kv("crc_errors", f.crc_errors),
                    kv("auth_failures", f.auth_failures),
                    kv("replays", f.replays),
                ]);
            }
        }
        values
    }

    pub fn diagnostics(&self, namespace: &str, stamp: Time) -> DiagnosticArray {
        let status =
            |level: u8, what: &str, message: String, values: Vec<KeyValue>| DiagnosticStatus {
                level,
                name: format!("vcrd/{namespace}: {what}"),
                message,
                hardware_id: namespace.to_owned(),
                values,
            };
        let t = self.tick.unwrap_or_default();
        let (reasons, estop_latched, link_alarm) =
            (t.decision.reasons, t.estop_latched, t.link_alarm);
        let link_values = self.link_values(t.uplink_ms, t.downlink_ms);
        let link = if self.tick.is_none() {
            status(
                DiagnosticStatus::STALE,
                "link",
                "no state yet".into(),
                link_values,
            )
        } else if link_alarm {
            status(
                DiagnosticStatus::ERROR,
                "link",
                "alarm: no telemetry, machine held".into(),
                link_values,
            )
        } else {
            status(
                DiagnosticStatus::OK,
                "link",
                "telemetry arriving".into(),
                link_values,
            )
        };
        let safety_level = if estop_latched || link_alarm {
            DiagnosticStatus::ERROR
        } else if !reasons.is_empty() {
            DiagnosticStatus::WARN
        } else {
            DiagnosticStatus::OK
        };
        let safety = status(
            safety_level,
            "safety",
            control::safety::status_text(reasons, estop_latched, link_alarm),
            vec![
                kv("reasons", reasons.names().collect::<Vec<_>>().join(", ")),
                kv("estop_latched", estop_latched),
            ],
        );
        let control_loop = status(
            DiagnosticStatus::OK,
            "control loop",
            format!("tick lateness p99 {:.0} µs", self.late_p99_us),
            vec![
                kv("tick_late_p99_us", format!("{:.0}", self.late_p99_us)),
                kv("commands_dropped", self.commands_dropped),
            ],
        );
        let dropped = self.recorder_dropped + self.ros_dropped;
        let recorder = status(
            if dropped > 0 {
                DiagnosticStatus::WARN
            } else {
                DiagnosticStatus::OK
            },
            "recorder",
            match (self.recorder_enabled, dropped) {
                (false, _) => "not recording".into(),
                (true, 0) => "recording".into(),
                (true, n) => format!("recording, {n} records dropped"),
            },
            vec![
                kv("recording", self.recorder_enabled),
                kv("recorder_dropped", self.recorder_dropped),
                kv("ros_dropped", self.ros_dropped),
            ],
        );
        DiagnosticArray {
            header: Header {
                stamp,
                frame_id: String::new(),
            },
            status: vec![link, safety, control_loop, recorder],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn messages() -> StateMessages {
        StateMessages::new(
            Robot::builtin().unwrap(),
            "vcr_lab_1",
            1_700_000_000_000_000_000,
        )
    }

    #[test]
    fn joint_states_carry_the_urdf_names_and_the_gripper_joint_by_the_gear() {
        let m = messages();
        let q = MachineJoints {
            swing_rad: 0.2,
            boom_rad: 0.3,
            arm_rad: -0.4,
            wrist_pitch_rad: 0.1,
            opening_rad: 0.5,
        };
        let js = m.joint_state(&q, 2_000_000);
        assert_eq!(js.header.stamp.sec, 1_700_000_002);
        assert_eq!(&js.name[..3], ["swing_joint", "boom_joint", "arm_joint"]);
        let at = |n: &str| js.position[js.name.iter().position(|x| x == n).unwrap()];
        let g = m.robot.gear_ratio();
        assert!((at("gripper_joint") - 0.5 / (1.0 + g)).abs() < 1e-12);
        let back = kinematics::urdf::machine_from_positions(&m.robot, |n| {
            js.name.iter().position(|x| x == n).map(|k| js.position[k])
        })
        .unwrap();
        assert!((back.wrist_pitch_rad - 0.1).abs() < 1e-12);
        assert!((back.opening_rad - 0.5).abs() < 1e-12);
    }

    #[test]
    fn tf_follows_the_urdf_tree_under_the_machine_prefix() {
        let m = messages();
        let q = MachineJoints::default();
        let tf = m.transforms(Machine::Predicted, &q, 0);
        assert_eq!(tf[0].header.frame_id, "world");
        assert_eq!(tf[0].child_frame_id, "vcr_lab_1/predicted/base_link");
        let boom = tf
            .iter()
            .find(|t| t.child_frame_id == "vcr_lab_1/predicted/boom")
            .unwrap();
        assert_eq!(boom.header.frame_id, "vcr_lab_1/predicted/swing");
        // Chaining the tree from base_link reproduces the upper tip's pose in the base.
        let robot = &m.robot;
        let want = robot.frames_at(&q).chain[4];
        let mut tree = crate::tf_static::StaticTree::default();
        let refused = tree.take(&crate::msg::TfMessage {
            transforms: tf.clone(),
        });
        assert_eq!(refused, 0);
        let pose = tree
            .parent_from_child(
                "vcr_lab_1/predicted/base_link",
                "vcr_lab_1/predicted/upper_tip",
            )
            .unwrap();
        assert!((pose.translation.vector - want.translation.vector).norm() < 1e-9);
    }

    #[test]
    fn diagnostics_say_the_safety_state_in_words() {
        let mut tick = TickRecord {
            estop_latched: true,
            ..TickRecord::default()
        };
        tick.decision.reasons = control::safety::Reasons::ESTOP;
        let h = RecordedHealth {
            tick: Some(tick),
            ..RecordedHealth::default()
        };
        let d = h.diagnostics("m1", Time::default());
        let safety = d
            .status
            .iter()
            .find(|s| s.name == "vcrd/m1: safety")
            .unwrap();
        assert_eq!(safety.level, DiagnosticStatus::ERROR);
        assert_eq!(safety.message, "E-STOP latched");
        assert!(d.status.iter().all(|s| s.hardware_id == "m1"));
    }
}
