//! Playing the joystick's force feedback (`control::feedback` decides the strengths): two
//! gilrs effects on the active gamepad — a steady one on the strong motor for the grip force,
//! and pulses on the weak motor as the collision guard nears a stop — whose gains follow the
//! machine. A device that cannot play them is reported once and left alone; the machine never
//! depends on it.

use control::feedback::Feedback;

/// Steps the strengths are rounded to before they go to the device, so that a force that
/// wavers with sensor noise does not flood it with updates.
const STEPS: f32 = 32.0;

/// A device that plays the two effects.
pub trait Rumble: Send {
    fn play(&mut self, f: Feedback) -> Result<(), String>;
}

/// The effects on a gilrs gamepad with force feedback.
#[cfg(feature = "gamepad")]
pub struct GilrsRumble {
    grip: gilrs::ff::Effect,
    guard: gilrs::ff::Effect,
}

#[cfg(feature = "gamepad")]
impl std::fmt::Debug for GilrsRumble {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("GilrsRumble")
    }
}

#[cfg(feature = "gamepad")]
impl GilrsRumble {
    /// Both effects on gamepad `id`, playing at zero gain until there is something to feel.
    pub fn new(gilrs: &mut gilrs::Gilrs, id: gilrs::GamepadId) -> Result<Self, String> {
        use gilrs::ff::{BaseEffect, BaseEffectType, EffectBuilder, Replay, Ticks};
        if !gilrs.gamepad(id).is_ff_supported() {
            return Err("this gamepad has no force feedback".into());
        }
        let effect = |gilrs: &mut gilrs::Gilrs, kind, on_ms, off_ms| {
            EffectBuilder::new()
                .add_effect(BaseEffect {
                    kind,
                    scheduling: Replay {
                        after: Ticks::from_ms(0),
                        play_for: Ticks::from_ms(on_ms),
                        with_delay: Ticks::from_ms(off_ms),
                    },
                    envelope: Default::default(),
                })
                .gamepads(&[id])
                .repeat(gilrs::ff::Repeat::Infinitely)
                .gain(0.0)
                .finish(gilrs)
                .map_err(|e| e.to_string())
        };
        let grip = effect(
            gilrs,
            BaseEffectType::Strong {
                magnitude: u16::MAX,
            },
            100,
            0,
        )?;
        let guard = effect(
            gilrs,
            BaseEffectType::Weak {
                magnitude: u16::MAX,
            },
            60,
            120,
        )?;
        for e in [&grip, &guard] {
            e.play().map_err(|e| e.to_string())?;
        }
        Ok(Self { grip, guard })
    }
}

#[cfg(feature = "gamepad")]
impl Rumble for GilrsRumble {
    fn play(&mut self, f: Feedback) -> Result<(), String> {
        self.grip.set_gain(f.grip).map_err(|e| e.to_string())?;
        self.guard.set_gain(f.guard).map_err(|e| e.to_string())
    }
}

/// Sends the feedback to a device when it changes; gives up on a device that fails.
pub struct FeedbackDriver {
    device: Box<dyn Rumble>,
    last: Option<Feedback>,
    failed: Option<String>,
}

impl std::fmt::Debug for FeedbackDriver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FeedbackDriver")
            .field("last", &self.last)
            .field("failed", &self.failed)
            .finish()
    }
}

impl FeedbackDriver {
    pub fn new(device: Box<dyn Rumble>) -> Self {
        Self {
            device,
            last: None,
            failed: None,
        }
    }

    /// Plays `f` if it differs (after rounding) from what is playing. Returns the device's
    /// error the first time it fails; after that the device is left alone.
    pub fn update(&mut self, f: Feedback) -> Option<String> {
        if self.failed.is_some() {
            return None;
        }
        let round = |v: f32| (v.clamp(0.0, 1.0) * STEPS).round() / STEPS;
        let f = Feedback {
            grip: round(f.grip),
            guard: round(f.guard),
        };
        if self.last == Some(f) {
            return None;
        }
        match self.device.play(f) {
            Ok(()) => {
                self.last = Some(f);
                None
            }
            Err(e) => {
                self.failed = Some(e.clone());
                Some(e)
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // rounded to 1/32: exact in binary
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    /// Records what it was asked to play; fails from the `fail_after`th call on.
    struct Fake {
        played: Arc<Mutex<Vec<Feedback>>>,
        fail_after: usize,
    }

    impl Rumble for Fake {
        fn play(&mut self, f: Feedback) -> Result<(), String> {
            let mut p = self.played.lock().map_err(|e| e.to_string())?;
            if p.len() >= self.fail_after {
                return Err("unplugged".into());
            }
            p.push(f);
            Ok(())
        }
    }

    fn driver(fail_after: usize) -> (FeedbackDriver, Arc<Mutex<Vec<Feedback>>>) {
        let played = Arc::new(Mutex::new(Vec::new()));
        let fake = Fake {
            played: played.clone(),
            fail_after,
        };
        (FeedbackDriver::new(Box::new(fake)), played)
    }

    #[test]
    fn changes_are_played_and_noise_within_a_step_is_not() {
        let (mut d, played) = driver(usize::MAX);
        let f = |grip, guard| Feedback { grip, guard };
        assert_eq!(d.update(f(0.5, 0.0)), None);
        d.update(f(0.505, 0.0));
        d.update(f(0.5, 0.75));
        d.update(f(0.0, 0.0));
        let p = played.lock().map(|p| p.clone()).unwrap_or_default();
        assert_eq!(p, vec![f(0.5, 0.0), f(0.5, 0.75), f(0.0, 0.0)]);
    }

    #[test]
    fn a_failing_device_is_reported_once_and_then_left_alone() {
        let (mut d, played) = driver(1);
        let f = |grip| Feedback { grip, guard: 0.0 };
        assert_eq!(d.update(f(0.25)), None);
        assert_eq!(d.update(f(0.5)), Some("unplugged".into()));
        assert_eq!(d.update(f(0.75)), None);
        assert_eq!(played.lock().map(|p| p.len()).unwrap_or(0), 1);
    }
}
