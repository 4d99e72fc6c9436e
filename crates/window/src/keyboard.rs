//! Keyboard operator input, for users without a gamepad: joint rates from pairs of held keys,
//! motion only while the deadman key is held, and the E-STOP and reset keys. Keys are named as
//! winit's physical key codes (`Space`, `KeyQ`, `ArrowUp`), so the layout does not move them.

use std::collections::BTreeSet;

use control::operator::{Mode, OperatorInput};
use serde::{Deserialize, Serialize};

/// Which keys drive which joint, and how fast.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeyboardMapping {
    /// Held to allow motion.
    pub deadman: String,
    /// Latches the e-stop (the E-STOP button does the same).
    pub estop: String,
    /// Clears a latched e-stop, as the safety rules allow (deadman released).
    pub reset: String,
    /// For swing, boom, arm, wrist pitch and opening: the key that moves the joint positive
    /// and the key that moves it negative.
    pub axes: [[String; 2]; 5],
    /// The rate a held key asks for (rad/s).
    pub rate_rad_s: [f64; 5],
}

impl Default for KeyboardMapping {
    fn default() -> Self {
        let pair = |p: &str, n: &str| [p.to_owned(), n.to_owned()];
        Self {
            deadman: "Space".into(),
            estop: "Escape".into(),
            reset: "Enter".into(),
            axes: [
                pair("KeyQ", "KeyA"),
                pair("KeyW", "KeyS"),
                pair("KeyE", "KeyD"),
                pair("KeyR", "KeyF"),
                pair("KeyT", "KeyG"),
            ],
            rate_rad_s: [0.25, 0.15, 0.2, 0.3, 0.4],
        }
    }
}

impl KeyboardMapping {
    /// Refuses rates that are not finite or negative, and keys used twice.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(r) = self
            .rate_rad_s
            .iter()
            .find(|r| !(r.is_finite() && **r >= 0.0))
        {
            return Err(format!(
                "input.keyboard.rate_rad_s: {r} is not a non-negative number"
            ));
        }
        let mut seen = BTreeSet::new();
        let keys = [&self.deadman, &self.estop, &self.reset]
            .into_iter()
            .chain(self.axes.iter().flatten());
        for k in keys {
            if k.is_empty() {
                return Err("input.keyboard: a key name is empty".into());
            }
            if !seen.insert(k.as_str()) {
                return Err(format!("input.keyboard: key `{k}` is used twice"));
            }
        }
        Ok(())
    }

    /// The operator input while `held` keys are down. E-STOP and reset are edges, sent by the
    /// window when the key goes down, so they are not part of this.
    pub fn input(&self, held: &BTreeSet<String>) -> OperatorInput {
        let down = |k: &String| held.contains(k);
        let rates = core::array::from_fn(|k| {
            let [pos, neg] = &self.axes[k];
            let dir = f64::from(u8::from(down(pos))) - f64::from(u8::from(down(neg)));
            dir * self.rate_rad_s[k]
        });
        OperatorInput {
            mode: Mode::Joint,
            rates,
            deadman: down(&self.deadman),
            estop: false,
            reset: false,
        }
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // the values compared are exact in binary
mod tests {
    use super::*;

    fn held(keys: &[&str]) -> BTreeSet<String> {
        keys.iter().map(|k| (*k).to_owned()).collect()
    }

    #[test]
    fn keys_move_joints_only_with_the_deadman_held_in_the_input() {
        let m = KeyboardMapping::default();
        let i = m.input(&held(&["KeyQ", "KeyS"]));
        assert!(!i.deadman, "no deadman without its key");
        assert_eq!(i.rates, [0.25, -0.15, 0.0, 0.0, 0.0]);
        let i = m.input(&held(&["Space", "KeyT", "KeyG"]));
        assert!(i.deadman);
        assert_eq!(i.rates, [0.0; 5], "opposite keys cancel");
        assert_eq!(m.input(&held(&[])), OperatorInput::default());
    }

    #[test]
    fn a_mapping_with_a_key_twice_or_a_bad_rate_is_refused() {
        let mut m = KeyboardMapping::default();
        assert!(m.validate().is_ok());
        m.axes[1][0] = "Space".into();
        assert!(m.validate().unwrap_err().contains("`Space` is used twice"));
        let mut m = KeyboardMapping::default();
        m.rate_rad_s[2] = f64::NAN;
        assert!(m.validate().unwrap_err().contains("rate_rad_s"));
    }
}
