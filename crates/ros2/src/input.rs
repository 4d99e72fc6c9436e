//! Operator input from ROS, as the other inputs give it: a `geometry_msgs/Twist` is a
//! Cartesian request (a zero twist releases the deadman, as teleop nodes send when their
//! enable button is let go; the same reading as the Foxglove Teleop panel's), a `sensor_msgs/Joy` maps axes to joint rates with a held deadman
//! button, and `std_msgs/Bool` true on the e-stop topic latches the e-stop. Nothing from ROS
//! ever resets an e-stop: that stays a local operator action.

use control::operator::{JoyMapping, OperatorInput};

use crate::msg::{Joy, Twist};

/// A Twist, as [`OperatorInput::from_twist`] reads it (world frame, a zero twist releases).
pub fn from_twist(t: &Twist) -> OperatorInput {
    OperatorInput::from_twist(
        [t.linear.x, t.linear.y, t.linear.z],
        [t.angular.x, t.angular.y, t.angular.z],
    )
}

/// A Joy message through the mapping: joint rates, the deadman button, the e-stop button.
pub fn from_joy(j: &Joy, map: &JoyMapping) -> OperatorInput {
    let axes: Vec<f64> = j.axes.iter().map(|a| f64::from(*a)).collect();
    let buttons: Vec<i64> = j.buttons.iter().map(|b| i64::from(*b)).collect();
    map.input(&axes, &buttons)
}

/// The sample an e-stop message gives, if any: only `true` acts.
pub fn from_estop(data: bool) -> Option<OperatorInput> {
    data.then_some(OperatorInput {
        estop: true,
        ..OperatorInput::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Vector3 as V3;
    use control::operator::Mode;

    #[test]
    fn a_twist_up_in_the_world_is_up_in_the_base_and_zero_releases_the_deadman() {
        let up = Twist {
            linear: V3 {
                x: 0.0,
                y: 0.0,
                z: 0.1,
            },
            ..Twist::default()
        };
        let i = from_twist(&up);
        assert_eq!(i.mode, Mode::Cartesian);
        assert!(i.deadman);
        // The base frame's y is up.
        assert!((i.rates[1] - 0.1).abs() < 1e-12 && i.rates[0].abs() < 1e-12);
        assert!(!from_twist(&Twist::default()).deadman);
        let bad = Twist {
            angular: V3 {
                x: f64::NAN,
                ..V3::default()
            },
            ..Twist::default()
        };
        // Refused where every input is: by safety's check.
        assert!(from_twist(&bad).validate().is_err());
    }

    #[test]
    fn joy_maps_axes_and_buttons_and_never_resets() {
        let map = crate::Ros2Config::default().joy;
        let mut j = Joy {
            axes: vec![1.0, 0.02, 0.0, 0.0, -0.5, 0.0, 0.0, 0.0],
            buttons: vec![0; 11],
            ..Joy::default()
        };
        let i = from_joy(&j, &map);
        assert!(!i.deadman && !i.estop && !i.reset);
        assert!((i.rates[0] - 0.5).abs() < 1e-12);
        assert!(i.rates[1] == 0.0, "inside the dead zone");
        assert!((i.rates[2] + 0.2).abs() < 1e-7);
        j.buttons[4] = 1;
        j.buttons[1] = 1;
        let i = from_joy(&j, &map);
        assert!(i.deadman && i.estop);
        j.axes[0] = f32::INFINITY;
        assert!(from_joy(&j, &map).validate().is_err());
        // A short message is read as released controls, not refused.
        let short = Joy::default();
        assert!(!from_joy(&short, &map).deadman);
    }

    #[test]
    fn only_true_latches() {
        assert!(from_estop(true).unwrap().estop);
        assert!(from_estop(false).is_none());
    }
}
