//! The daemon in the ROS 2 graph, over DDS with no ROS installation: the virtual, predicted
//! and real machine as `sensor_msgs/JointState` with the URDF's joint names, their links on
//! `/tf`, the URDF on `robot_description`, the link, safety and recorder state on
//! `/diagnostics`, and operator input from `geometry_msgs/Twist`, `sensor_msgs/Joy` and an
//! e-stop topic; and a real depth camera's topics at the site for `vcrd depth-site`
//! (`site_sensor`, its fixed frames in `tf_static`). The conversions are pure (`state`,
//! `input`, `site_sensor`'s, `tf_static`); `node` and
//! `site_sensor::SiteSensorNode` run them on DDS.

pub mod input;
pub mod msg;
pub mod node;
pub mod site_sensor;
pub mod state;
pub mod tf_static;

use control::operator::JoyMapping;
use serde::{Deserialize, Serialize};

pub use node::{Ros2Node, Ros2Stats};

/// The `[ros2]` table of the daemon's configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    pub enabled: bool,
    /// The machine's ROS namespace; empty: from the robot's name (`vcr-lab-1` → `vcr_lab_1`).
    pub namespace: String,
    /// The DDS domain (`ROS_DOMAIN_ID`), 0 to 232.
    pub domain_id: u16,
    /// Joint states and `/tf` per second; diagnostics are published once a second.
    pub rate_hz: f64,
    /// Records queued for the publishing thread; beyond, they are dropped and counted.
    pub queue_len: usize,
    /// `sensor_msgs/Joy` mapping (with `input.kind = "ros2"`); its reset button must be
    /// none: a reset stays a local operator action.
    pub joy: JoyMapping,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            enabled: false,
            namespace: String::new(),
            domain_id: 0,
            rate_hz: 50.0,
            queue_len: 256,
            // The common layout of joy_node with an Xbox-style pad: left stick x/y, right
            // stick y/x, the d-pad's vertical axis for the gripper; LB is the deadman, B the
            // e-stop.
            joy: JoyMapping {
                axes: [0, 1, 4, 3, 7],
                scale: [0.5, 0.3, 0.4, 0.6, 0.8],
                deadman_button: 4,
                estop_button: 1,
                reset_button: -1,
                dead_zone: 0.05,
                ..JoyMapping::default()
            },
        }
    }
}

impl Ros2Config {
    /// Refuses a configuration that cannot work, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        if !self.namespace.is_empty() && namespace_from(&self.namespace) != self.namespace {
            return Err(format!(
                "ros2.namespace {:?} is not a ROS name (letters, digits and single underscores, not starting with a digit)",
                self.namespace
            ));
        }
        // Ports 7400 + 250·domain + … must stay below 65536 (the RTPS port mapping).
        if self.domain_id > 232 {
            return Err(format!(
                "ros2.domain_id {} is beyond 232, the highest the RTPS port mapping allows",
                self.domain_id
            ));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return Err(format!(
                "ros2.rate_hz {} must be within (0, 1000]",
                self.rate_hz
            ));
        }
        if self.queue_len == 0 {
            return Err("ros2.queue_len must be at least 1".into());
        }
        self.joy.validate("ros2.joy")?;
        if self.joy.reset_button != -1 {
            return Err(
                "ros2.joy.reset_button must be -1: an e-stop reset stays a local operator action"
                    .into(),
            );
        }
        Ok(())
    }

    /// The namespace in use: the configured one, or one made from the robot's name.
    pub fn namespace_for(&self, robot_name: &str) -> String {
        if self.namespace.is_empty() {
            namespace_from(robot_name)
        } else {
            self.namespace.clone()
        }
    }
}

/// A ROS name made from any text: lower-case letters, digits and single underscores, not
/// starting with a digit.
pub fn namespace_from(text: &str) -> String {
    let mut out = String::new();
    for c in text.chars() {
        let c = if c.is_ascii_alphanumeric() {
            c.to_ascii_lowercase()
        } else {
            '_'
        };
        if c == '_' && (out.is_empty() || out.ends_with('_')) {
            continue;
        }
        out.push(c);
    }
    while out.ends_with('_') {
        out.pop();
    }
    if out.is_empty() {
        out.push_str("vcr");
    } else if out.starts_with(|c: char| c.is_ascii_digit()) {
        out.insert_str(0, "vcr_");
    }
    out
}

/// What went wrong starting the node.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    #[error("starting DDS on domain {domain}: {why}")]
    Dds { domain: u16, why: String },
    #[error("ROS 2 name {name:?}: {why}")]
    Name { name: String, why: String },
    #[error("starting the ROS 2 thread: {0}")]
    Thread(#[from] std::io::Error),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn namespaces_are_ros_names() {
        assert_eq!(namespace_from("vcr-lab-1"), "vcr_lab_1");
        assert_eq!(namespace_from("  Site A // crane 2 "), "site_a_crane_2");
        assert_eq!(namespace_from("7th"), "vcr_7th");
        assert_eq!(namespace_from("---"), "vcr");
        assert!(
            Ros2Config {
                namespace: "Bad Name".into(),
                ..Ros2Config::default()
            }
            .validate()
            .unwrap_err()
            .contains("ros2.namespace")
        );
        assert!(Ros2Config::default().validate().is_ok());
    }
}
