//! The gamepad the operator holds, read through gilrs (the `gamepad` feature): gilrs's own
//! controls behind `control::gamepad::Controls`, whose names are gilrs's.

use control::gamepad::{Axis, Button, Controls};

/// One connected gamepad, read as the mapping names its controls.
pub struct Pad<'a>(pub gilrs::Gamepad<'a>);

fn axis(a: Axis) -> gilrs::Axis {
    match a {
        Axis::LeftStickX => gilrs::Axis::LeftStickX,
        Axis::LeftStickY => gilrs::Axis::LeftStickY,
        Axis::LeftZ => gilrs::Axis::LeftZ,
        Axis::RightStickX => gilrs::Axis::RightStickX,
        Axis::RightStickY => gilrs::Axis::RightStickY,
        Axis::RightZ => gilrs::Axis::RightZ,
        Axis::DPadX => gilrs::Axis::DPadX,
        Axis::DPadY => gilrs::Axis::DPadY,
    }
}

pub(crate) fn button(b: Button) -> gilrs::Button {
    match b {
        Button::South => gilrs::Button::South,
        Button::East => gilrs::Button::East,
        Button::North => gilrs::Button::North,
        Button::West => gilrs::Button::West,
        Button::C => gilrs::Button::C,
        Button::Z => gilrs::Button::Z,
        Button::LeftTrigger => gilrs::Button::LeftTrigger,
        Button::LeftTrigger2 => gilrs::Button::LeftTrigger2,
        Button::RightTrigger => gilrs::Button::RightTrigger,
        Button::RightTrigger2 => gilrs::Button::RightTrigger2,
        Button::Select => gilrs::Button::Select,
        Button::Start => gilrs::Button::Start,
        Button::Mode => gilrs::Button::Mode,
        Button::LeftThumb => gilrs::Button::LeftThumb,
        Button::RightThumb => gilrs::Button::RightThumb,
        Button::DPadUp => gilrs::Button::DPadUp,
        Button::DPadDown => gilrs::Button::DPadDown,
        Button::DPadLeft => gilrs::Button::DPadLeft,
        Button::DPadRight => gilrs::Button::DPadRight,
    }
}

impl Controls for Pad<'_> {
    fn axis(&self, a: Axis) -> f64 {
        f64::from(self.0.value(axis(a)))
    }
    fn pressed(&self, b: Button) -> bool {
        self.0.is_pressed(button(b))
    }
    fn button_value(&self, b: Button) -> f64 {
        self.0
            .button_data(button(b))
            .map_or(0.0, |d| f64::from(d.value()))
    }
}

impl std::fmt::Debug for Pad<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("Pad").field(&self.0.name()).finish()
    }
}
