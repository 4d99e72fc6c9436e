//! What a gamepad's controls mean: two sticks in a stick pattern (`control::pattern`),
//! the gripper on the triggers, a deadman, an e-stop and a reset button, and a button that
//! switches joint and Cartesian mode at run time. A lost device sends nothing more, so the
//! input goes stale and the machine stops.
//!
//! The controls are named as gilrs names them, so that a configuration reads the same in every
//! build; the device itself is read by the station (gilrs, which needs libudev to build, comes
//! with its `gamepad` feature), through [`Controls`].

use serde::{Deserialize, Serialize};

/// A gamepad's axes, by gilrs's names: X positive to the right, Y positive up (forward).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Axis {
    LeftStickX,
    LeftStickY,
    LeftZ,
    RightStickX,
    RightStickY,
    RightZ,
    DPadX,
    DPadY,
}

/// A gamepad's buttons, by gilrs's names (the triggers' second stage is analog).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Button {
    South,
    East,
    North,
    West,
    C,
    Z,
    LeftTrigger,
    LeftTrigger2,
    RightTrigger,
    RightTrigger2,
    Select,
    Start,
    Mode,
    LeftThumb,
    RightThumb,
    DPadUp,
    DPadDown,
    DPadLeft,
    DPadRight,
}

use crate::operator::{Mode, OperatorInput};

/// Which control does what (the `[input.gamepad]` table). Names are gilrs's (`LeftStickX`,
/// `RightTrigger2`, `South`, …).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GamepadMapping {
    /// Axes for swing, boom, arm and wrist.
    pub axes: [Axis; 4],
    /// Sign of each axis (−1 to invert).
    pub signs: [f64; 4],
    /// Analog buttons that open and close the gripper.
    pub open: Button,
    pub close: Button,
    pub deadman: Button,
    pub estop: Button,
    pub reset: Button,
    pub mode_toggle: Button,
    /// Stick travel ignored around the centre.
    pub dead_zone: f64,
    /// Rate at full deflection: swing, boom, arm, wrist, opening (rad/s); in Cartesian mode
    /// the first three are m/s of the fingertip.
    pub full_scale: [f64; 5],
    /// The stick pattern (from `[input] pattern`); with `custom`, `axes` and `signs` say
    /// which stick does what. The gripper stays on `open` and `close` in every pattern.
    #[serde(skip)]
    pub pattern: crate::pattern::PatternSwitch,
}

impl Default for GamepadMapping {
    fn default() -> Self {
        Self {
            axes: [
                Axis::LeftStickX,
                Axis::LeftStickY,
                Axis::RightStickY,
                Axis::RightStickX,
            ],
            signs: [-1.0, 1.0, 1.0, 1.0],
            open: Button::RightTrigger2,
            close: Button::LeftTrigger2,
            deadman: Button::LeftTrigger,
            estop: Button::East,
            reset: Button::Select,
            mode_toggle: Button::North,
            dead_zone: 0.1,
            full_scale: [0.4, 0.2, 0.3, 0.5, 0.8],
            pattern: crate::pattern::PatternSwitch::new(crate::pattern::StickPattern::Custom),
        }
    }
}

/// What the mapping reads from a device (a gilrs gamepad, or a fake in tests).
pub trait Controls {
    fn axis(&self, a: Axis) -> f64;
    fn pressed(&self, b: Button) -> bool;
    /// Analog value of a button, 0..1.
    fn button_value(&self, b: Button) -> f64;
}

fn shaped(v: f64, dead_zone: f64) -> f64 {
    if !v.is_finite() || v.abs() <= dead_zone {
        return 0.0;
    }
    // Rescale past the dead zone so that full deflection is still full scale.
    (v.signum() * (v.abs() - dead_zone) / (1.0 - dead_zone)).clamp(-1.0, 1.0)
}

/// Reads the controls into an operator input.
pub fn read(c: &impl Controls, m: &GamepadMapping, mode: Mode) -> OperatorInput {
    let deadman = c.pressed(m.deadman);
    let sticks: [f64; 4] = match m.pattern.at(deadman).layout() {
        Some(layout) => layout.deflections(|s| {
            use crate::pattern::StickAxis::{LeftX, LeftY, RightX, RightY};
            // gilrs: X positive to the right, Y positive up (forward), as the layout reads.
            c.axis(match s {
                LeftX => Axis::LeftStickX,
                LeftY => Axis::LeftStickY,
                RightX => Axis::RightStickX,
                RightY => Axis::RightStickY,
            })
        }),
        None => core::array::from_fn(|k| m.signs[k] * c.axis(m.axes[k])),
    };
    let mut rates = [0.0; 5];
    for (k, r) in rates.iter_mut().take(4).enumerate() {
        *r = shaped(sticks[k], m.dead_zone) * m.full_scale[k];
    }
    let open = c.button_value(m.open).clamp(0.0, 1.0) - c.button_value(m.close).clamp(0.0, 1.0);
    rates[4] = open * m.full_scale[4];
    OperatorInput {
        mode,
        rates,
        deadman,
        estop: c.pressed(m.estop),
        reset: c.pressed(m.reset),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[derive(Default)]
    struct Fake {
        axes: HashMap<Axis, f64>,
        buttons: HashMap<Button, f64>,
    }

    impl Controls for Fake {
        fn axis(&self, a: Axis) -> f64 {
            self.axes.get(&a).copied().unwrap_or(0.0)
        }
        fn pressed(&self, b: Button) -> bool {
            self.buttons.get(&b).copied().unwrap_or(0.0) > 0.5
        }
        fn button_value(&self, b: Button) -> f64 {
            self.buttons.get(&b).copied().unwrap_or(0.0)
        }
    }

    #[test]
    fn sticks_triggers_and_buttons_map_to_the_operator_input() {
        let m = GamepadMapping::default();
        let mut pad = Fake::default();
        pad.axes.insert(Axis::LeftStickY, 1.0);
        pad.axes.insert(Axis::LeftStickX, 0.05); // inside the dead zone
        pad.axes.insert(Axis::RightStickY, -0.55);
        pad.buttons.insert(Button::RightTrigger2, 0.5);
        pad.buttons.insert(Button::LeftTrigger, 1.0);
        let i = read(&pad, &m, Mode::Joint);
        assert!(i.deadman && !i.estop);
        assert!(i.rates[0].abs() < 1e-12);
        assert!((i.rates[1] - 0.2).abs() < 1e-12);
        assert!((i.rates[2] + 0.15).abs() < 1e-12);
        assert!((i.rates[4] - 0.4).abs() < 1e-12);
        assert!(i.validate().is_ok());
        pad.buttons.insert(Button::East, 1.0);
        pad.axes.insert(Axis::LeftStickY, f64::NAN);
        let i = read(&pad, &m, Mode::Cartesian);
        assert!(i.estop && i.mode == Mode::Cartesian);
        assert!(i.rates[1].abs() < 1e-12, "a NaN axis reads as centred");
    }

    #[test]
    fn mappings_parse_by_gilrs_names() {
        let m: GamepadMapping = toml::from_str("deadman = \"RightTrigger\"\naxes = [\"LeftStickX\", \"LeftStickY\", \"RightStickY\", \"RightStickX\"]\n").unwrap();
        assert_eq!(m.deadman, Button::RightTrigger);
        assert!(toml::from_str::<GamepadMapping>("deadman = \"Elbow\"\n").is_err());
    }

    #[test]
    fn the_iso_and_sae_presets_put_boom_and_arm_on_the_standards_hands() {
        use crate::pattern::{PatternSwitch, StickPattern};
        let m = GamepadMapping {
            pattern: PatternSwitch::new(StickPattern::Iso),
            ..GamepadMapping::default()
        };
        let mut pad = Fake::default();
        // Right stick pushed forward, deadman released: under ISO, boom down.
        pad.axes.insert(Axis::RightStickY, 1.0);
        let i = read(&pad, &m, Mode::Joint);
        assert!(i.rates[1] < 0.0 && i.rates[2] == 0.0, "{:?}", i.rates);
        // Asked for SAE with the deadman held: ISO until it is released.
        m.pattern.request(StickPattern::Sae);
        pad.buttons.insert(Button::LeftTrigger, 1.0);
        assert!(
            read(&pad, &m, Mode::Joint).rates[1] < 0.0,
            "still ISO while held"
        );
        pad.buttons.insert(Button::LeftTrigger, 0.0);
        let i = read(&pad, &m, Mode::Joint);
        assert!(
            i.rates[2] > 0.0 && i.rates[1] == 0.0,
            "SAE: the right stick is the arm, out"
        );
        // The gripper stays on the triggers.
        pad.buttons.insert(Button::RightTrigger2, 1.0);
        assert!(read(&pad, &m, Mode::Joint).rates[4] > 0.0);
    }
}
