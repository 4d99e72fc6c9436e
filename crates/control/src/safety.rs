//! Safety: what may move, how fast, and when nothing may. Pure logic on an injected clock, so
//! each rule has a deterministic test that fails without it.
//!
//! In order: a latched e-stop (cleared only by an explicit reset with the deadman released),
//! the link watchdog (no telemetry: stop commanding, alarm, recover when it returns), stale
//! operator input, the deadman, soft joint limits with slow-down zones, speed and acceleration
//! limits, and the collision guard on the predicted state.

use serde::{Deserialize, Serialize};

use kinematics::robot::Range;

use crate::operator::OperatorInput;

/// Safety settings (the `[safety]` table of the daemon's config).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Input older than this stops motion.
    pub stale_input_ms: f64,
    /// No telemetry for this long: stop commanding and raise the link alarm.
    pub link_timeout_ms: f64,
    /// Width of the slow-down zone inside each joint limit.
    pub soft_zone_rad: f64,
    /// Joint rate limits: swing, boom, arm, wrist, opening.
    pub max_rate_rad_s: [f64; 5],
    pub max_accel_rad_s2: [f64; 5],
    /// Collision guard: motion that brings the gripper or arm closer to the work surface slows
    /// below `surface_slow_m` and stops at `surface_stop_m`; likewise for the machine itself.
    pub surface_slow_m: f64,
    pub surface_stop_m: f64,
    pub machine_slow_m: f64,
    pub machine_stop_m: f64,
    /// Telemetry whose values repeat bit for bit this long under an advancing sequence is
    /// frozen (a hung sensor task): rejected, the machine held. 0 turns the check off (for a
    /// simulated robot without sensor noise).
    pub telemetry_freeze_s: f64,
    /// The operator's display (where one is watched) not presenting a frame for this long
    /// stops motion: the operator cannot see the machine. 0 turns the check off.
    pub display_timeout_ms: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            stale_input_ms: 100.0,
            link_timeout_ms: 300.0,
            soft_zone_rad: 0.1,
            max_rate_rad_s: [0.5, 0.25, 0.35, 0.6, 1.0],
            max_accel_rad_s2: [1.5, 1.0, 1.2, 2.5, 5.0],
            surface_slow_m: 0.06,
            surface_stop_m: 0.005,
            machine_slow_m: 0.15,
            machine_stop_m: 0.03,
            telemetry_freeze_s: 1.0,
            display_timeout_ms: 500.0,
        }
    }
}

impl SafetyConfig {
    pub fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("safety.{name} = {v} must be a positive number"))
            }
        };
        positive("stale_input_ms", self.stale_input_ms)?;
        positive("link_timeout_ms", self.link_timeout_ms)?;
        positive("soft_zone_rad", self.soft_zone_rad)?;
        for v in self.max_rate_rad_s {
            positive("max_rate_rad_s", v)?;
        }
        for v in self.max_accel_rad_s2 {
            positive("max_accel_rad_s2", v)?;
        }
        positive("surface_slow_m", self.surface_slow_m)?;
        positive("surface_stop_m", self.surface_stop_m)?;
        positive("machine_slow_m", self.machine_slow_m)?;
        positive("machine_stop_m", self.machine_stop_m)?;
        if !(self.telemetry_freeze_s.is_finite() && self.telemetry_freeze_s >= 0.0) {
            return Err(format!(
                "safety.telemetry_freeze_s = {} must be 0 (off) or a positive number",
                self.telemetry_freeze_s
            ));
        }
        if !(self.display_timeout_ms.is_finite() && self.display_timeout_ms >= 0.0) {
            return Err(format!(
                "safety.display_timeout_ms = {} must be 0 (off) or a positive number",
                self.display_timeout_ms
            ));
        }
        if self.surface_stop_m >= self.surface_slow_m || self.machine_stop_m >= self.machine_slow_m
        {
            return Err("safety: each stop distance must be below its slow-down distance".into());
        }
        Ok(())
    }
}

bitflags::bitflags! {
    /// Why motion was limited this tick: several at once, recorded as their bits
    /// ([`Reasons::bits`]) and named by [`Reasons::DESCRIBED`].
    #[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
    pub struct Reasons: u32 {
        const ESTOP = 1 << 0;
        const LINK = 1 << 1;
        const STALE_INPUT = 1 << 2;
        const DEADMAN = 1 << 3;
        const SOFT_LIMIT = 1 << 4;
        const SPEED = 1 << 5;
        const ACCEL = 1 << 6;
        const COLLISION = 1 << 7;
        const BAD_INPUT = 1 << 8;
        const NOT_ANCHORED = 1 << 9;
        /// The deadman was held through a stop (a link outage, stale input, an e-stop, a
        /// telemetry fault, the start): motion resumes only after it is released and pressed
        /// again, so that a gap never ends in a surge of motion.
        const REARM = 1 << 10;
        /// The telemetry froze, ran backwards or jumped: not taken as the machine's state.
        const TELEMETRY = 1 << 11;
        /// The operator's display has not presented a frame within its timeout: the operator
        /// cannot see what the machine does.
        const DISPLAY = 1 << 12;
    }
}

impl Reasons {
    /// Stops the status line says hold the machine (rather than limiting its motion), where no
    /// e-stop, link alarm or re-arm is the news.
    pub const HOLDS: Self = Self::TELEMETRY.union(Self::DISPLAY);

    /// Stops after which the deadman must be released before motion resumes.
    pub const NEEDS_REARM: Self = Self::ESTOP
        .union(Self::LINK)
        .union(Self::STALE_INPUT)
        .union(Self::NOT_ANCHORED)
        .union(Self::TELEMETRY)
        .union(Self::DISPLAY);

    /// Every reason with its name and its words on the operator's display, in the order they
    /// are reported.
    pub const DESCRIBED: [(Self, &'static str, &'static str); 13] = [
        (Self::ESTOP, "estop", "e-stop latched"),
        (Self::LINK, "link", "link to the machine lost"),
        (Self::STALE_INPUT, "stale_input", "operator input silent"),
        (Self::DEADMAN, "deadman", "deadman released"),
        (Self::SOFT_LIMIT, "soft_limit", "slowing at a joint limit"),
        (Self::SPEED, "speed", "speed limited"),
        (Self::ACCEL, "accel", "acceleration limited"),
        (
            Self::COLLISION,
            "collision",
            "collision guard slowing or stopping",
        ),
        (Self::BAD_INPUT, "bad_input", "corrupt input refused"),
        (
            Self::NOT_ANCHORED,
            "not_anchored",
            "no telemetry yet: machine pose unknown",
        ),
        (
            Self::REARM,
            "rearm",
            "release the deadman and press it again",
        ),
        (
            Self::TELEMETRY,
            "telemetry",
            "telemetry fault (frozen, backwards or jumping)",
        ),
        (Self::DISPLAY, "display", "operator's display frozen"),
    ];

    /// The names of the reasons set, in the order of [`Reasons::DESCRIBED`].
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        self.described().map(|(name, _)| name)
    }

    /// The reasons set, in words.
    pub fn words(self) -> impl Iterator<Item = &'static str> {
        self.described().map(|(_, words)| words)
    }

    /// The name and words of each reason set, in the table's order.
    fn described(self) -> impl Iterator<Item = (&'static str, &'static str)> {
        Self::DESCRIBED
            .iter()
            .filter(move |(r, _, _)| self.intersects(*r))
            .map(|(_, name, words)| (*name, *words))
    }
}

/// The safety state in words, as the status line, the log and the operator's display say it.
pub fn status_text(reasons: Reasons, estop_latched: bool, link_alarm: bool) -> String {
    if estop_latched {
        "E-STOP latched".to_owned()
    } else if link_alarm {
        "link alarm, machine held".to_owned()
    } else if reasons.is_empty() {
        "clear".to_owned()
    } else if reasons.intersects(Reasons::REARM) {
        "held: release the deadman and press it again to move".to_owned()
    } else if let Some(words) = (reasons & Reasons::HOLDS).words().next() {
        format!("{words}, machine held")
    } else {
        let names: Vec<&str> = reasons.names().collect();
        format!("limited by {}", names.join(", "))
    }
}

/// How close a clearance is to the guard's stop: 0 at or beyond the slow-down distance, 1 at
/// or inside the stop distance, linear between (0 where it is unknown).
pub fn closeness(clearance_m: f64, slow_m: f64, stop_m: f64) -> f64 {
    if clearance_m.is_nan() {
        return 0.0;
    }
    ((slow_m - clearance_m) / (slow_m - stop_m)).clamp(0.0, 1.0)
}

/// The gripper's and the arm's closeness to a guard stop, from each of their clearances: what
/// the display's cues and the joystick's feedback show before the guard stops a part.
pub fn guard_closeness(c: &collision::Clearances, config: &SafetyConfig) -> (f64, f64) {
    let surface = |m| closeness(m, config.surface_slow_m, config.surface_stop_m);
    let machine = |m| closeness(m, config.machine_slow_m, config.machine_stop_m);
    let gripper = surface(c.gripper_surface_m)
        .max(machine(c.gripper_boom_m))
        .max(machine(c.gripper_arm_m))
        .max(machine(c.gripper_base_m));
    let arm = surface(c.arm_surface_m).max(machine(c.arm_base_m));
    (gripper, arm)
}

/// Clearances now and a short look-ahead along the requested motion.
#[derive(Clone, Copy, Debug, Default)]
pub struct Clearance {
    pub surface_now_m: f64,
    pub surface_ahead_m: f64,
    pub machine_now_m: f64,
    pub machine_ahead_m: f64,
}

/// The outcome of one tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Decision {
    pub rates: [f64; 5],
    /// Valves may move at all.
    pub enable: bool,
    pub estop: bool,
    /// An e-stop reset is to be sent.
    pub reset: bool,
    pub reasons: Reasons,
}

/// Safety state between ticks.
#[derive(Clone, Debug, Default)]
pub struct Safety {
    pub config: SafetyConfig,
    estop_latched: bool,
    last_input: Option<(u64, OperatorInput)>,
    last_telemetry_us: Option<u64>,
    link_alarm: bool,
    last_rates: [f64; 5],
    bad_inputs: u64,
    /// Set by every stop in [`Reasons::NEEDS_REARM`] (and at the start), cleared by a tick
    /// that sees the deadman released.
    armed: bool,
    telemetry_fault: bool,
    /// The machine holds after a device fault until the deadman is released and pressed
    /// again (its telemetry's `REARM_NEEDED`, as of the commands it has seen).
    machine_rearm: bool,
    /// The deadman released while the machine waited for a re-arm: every command goes out not
    /// enabled until it is pressed again, so that the machine's own tick sees one.
    rearm_release: bool,
    display: DisplayWatch,
}

/// Whether safety watches an operator's display, and when it last presented a frame.
#[derive(Clone, Copy, Debug, Default)]
enum DisplayWatch {
    /// No window (headless, a replay): nothing to watch.
    #[default]
    Unwatched,
    Watched {
        last_presented_us: Option<u64>,
    },
}

fn guard(now: f64, ahead: f64, slow: f64, stop: f64) -> f64 {
    if ahead >= now || now >= slow {
        return 1.0;
    }
    ((now - stop) / (slow - stop)).clamp(0.0, 1.0)
}

impl Safety {
    pub fn new(config: SafetyConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    pub fn estop_latched(&self) -> bool {
        self.estop_latched
    }

    pub fn link_alarm(&self) -> bool {
        self.link_alarm
    }

    pub fn bad_inputs(&self) -> u64 {
        self.bad_inputs
    }

    pub fn on_telemetry(&mut self, now_us: u64) {
        self.last_telemetry_us = Some(now_us);
    }

    /// Whether the telemetry stream is at fault now (the caller's checks decide); motion
    /// stops while it is, and needs a fresh deadman press after.
    pub fn set_telemetry_fault(&mut self, fault: bool) {
        self.telemetry_fault = fault;
    }

    /// Whether the machine says it holds until a re-arm. While it does, the display asks for
    /// one (`REARM`), and a released deadman is sent as not enabled: the machine re-arms on a
    /// command that is not enabled followed by one that is.
    pub fn set_machine_rearm(&mut self, holds: bool) {
        self.machine_rearm = holds;
    }

    /// Watches the operator's display from now on: motion needs a frame presented within
    /// `display_timeout_ms` (and one at all).
    pub fn watch_display(&mut self) {
        if let DisplayWatch::Unwatched = self.display {
            self.display = DisplayWatch::Watched {
                last_presented_us: None,
            };
        }
    }

    /// The watched display presented a frame at `now_us` (the daemon's clock).
    pub fn on_display_presented(&mut self, now_us: u64) {
        if let DisplayWatch::Watched { last_presented_us } = &mut self.display {
            *last_presented_us = Some(last_presented_us.map_or(now_us, |t| t.max(now_us)));
        }
    }

    /// Whether the watched display is behind its timeout at `now_us`.
    fn display_frozen(&self, now_us: u64) -> bool {
        let timeout_us = (self.config.display_timeout_ms * 1000.0) as u64;
        match self.display {
            DisplayWatch::Watched { .. } if timeout_us == 0 => false,
            DisplayWatch::Watched {
                last_presented_us: Some(t),
            } => now_us.saturating_sub(t) > timeout_us,
            DisplayWatch::Watched {
                last_presented_us: None,
            } => true,
            DisplayWatch::Unwatched => false,
        }
    }

    /// Whether the deadman must be released and pressed again before motion resumes.
    pub fn needs_rearm(&self) -> bool {
        !self.armed
    }

    /// Takes an operator input; invalid ones are counted and refused.
    pub fn on_input(&mut self, now_us: u64, input: OperatorInput) -> bool {
        if input.validate().is_err() {
            self.bad_inputs += 1;
            return false;
        }
        if input.estop {
            self.estop_latched = true;
        }
        self.last_input = Some((now_us, input));
        true
    }

    /// Whether the link just recovered from an alarm (the caller re-synchronises its setpoint).
    pub fn link_ok(&mut self, now_us: u64) -> (bool, bool) {
        let timeout = (self.config.link_timeout_ms * 1000.0) as u64;
        let ok = self
            .last_telemetry_us
            .is_some_and(|t| now_us.saturating_sub(t) <= timeout);
        let recovered = ok && self.link_alarm;
        self.link_alarm = !ok;
        (ok, recovered)
    }

    /// The one reason motion stops altogether this tick, in order of precedence, if any.
    fn stop_reason(&self, now_us: u64, anchored: bool) -> Option<Reasons> {
        if self.estop_latched {
            return Some(Reasons::ESTOP);
        }
        if self.link_alarm {
            return Some(Reasons::LINK);
        }
        if !anchored {
            return Some(Reasons::NOT_ANCHORED);
        }
        if self.telemetry_fault {
            return Some(Reasons::TELEMETRY);
        }
        if self.display_frozen(now_us) {
            return Some(Reasons::DISPLAY);
        }
        let stale = (self.config.stale_input_ms * 1000.0) as u64;
        let Some((t_in, i)) = self.last_input else {
            return Some(Reasons::STALE_INPUT);
        };
        if now_us.saturating_sub(t_in) > stale {
            return Some(Reasons::STALE_INPUT);
        }
        if !i.deadman {
            return Some(Reasons::DEADMAN);
        }
        if !self.armed || self.machine_rearm {
            return Some(Reasons::REARM);
        }
        None
    }

    // The inputs are distinct quantities of one decision; a struct for them would only rename.
    #[allow(clippy::too_many_arguments)]
    /// Filters the operator's requested joint rates at joint position `q` (rad) for a tick of
    /// `dt_s`, given the joint `limits` and the clearances.
    pub fn filter(
        &mut self,
        now_us: u64,
        dt_s: f64,
        q: &[f64; 5],
        requested: [f64; 5],
        limits: &[Range; 5],
        clearance: &Clearance,
        anchored: bool,
    ) -> Decision {
        let mut d = Decision::default();
        let input = self.last_input.map(|(_, i)| i);
        // A reset clears the latch only with the deadman released.
        let mut reset = false;
        if let Some(i) = input
            && i.reset
            && !i.deadman
            && !i.estop
            && self.estop_latched
        {
            self.estop_latched = false;
            reset = true;
        }
        d.reset = reset;
        let stop = |d: &mut Decision, why: Reasons| {
            d.rates = [0.0; 5];
            d.reasons |= why;
        };
        let reason = self.stop_reason(now_us, anchored);
        if reason != Some(Reasons::DEADMAN) {
            self.rearm_release = false;
        } else if self.machine_rearm {
            self.rearm_release = true;
        }
        match reason {
            Some(why) => {
                d.estop = why == Reasons::ESTOP;
                // Where the machine's state is unknown or an e-stop holds, nothing is enabled
                // (the valves close); the others command zero rates with the machine enabled.
                let valves_closed =
                    Reasons::ESTOP | Reasons::LINK | Reasons::NOT_ANCHORED | Reasons::TELEMETRY;
                // A machine waiting for a re-arm is sent the release as not enabled.
                let rearming = why == Reasons::DEADMAN && self.rearm_release;
                d.enable = !(why.intersects(valves_closed) || rearming);
                // Input that fell silent after a release held nothing through the stop: the
                // next press is a press (a teleop stream stops after its zero twist).
                let released_then_silent =
                    why == Reasons::STALE_INPUT && self.last_input.is_some_and(|(_, i)| !i.deadman);
                if why.intersects(Reasons::NEEDS_REARM) && !released_then_silent {
                    self.armed = false;
                }
                if why == Reasons::DEADMAN {
                    self.armed = true;
                }
                stop(&mut d, why);
                self.last_rates = d.rates;
                return d;
            }
            None => d.enable = true,
        }
        let mut rates = requested;
        if rates.iter().any(|r| !r.is_finite()) {
            stop(&mut d, Reasons::BAD_INPUT);
            self.last_rates = d.rates;
            return d;
        }
        let c = &self.config;
        for k in 0..5 {
            // Soft limits: slow inside the zone, nothing past the limit, towards it.
            let (lo, hi) = (limits[k].lower, limits[k].upper);
            let room = if rates[k] > 0.0 { hi - q[k] } else { q[k] - lo };
            if rates[k] != 0.0 && room < c.soft_zone_rad {
                rates[k] *= (room / c.soft_zone_rad).clamp(0.0, 1.0);
                d.reasons |= Reasons::SOFT_LIMIT;
            }
            if rates[k].abs() > c.max_rate_rad_s[k] {
                rates[k] = rates[k].signum() * c.max_rate_rad_s[k];
                d.reasons |= Reasons::SPEED;
            }
        }
        // Collision guard on the predicted state, for motion that closes a clearance.
        let factor = guard(
            clearance.surface_now_m,
            clearance.surface_ahead_m,
            c.surface_slow_m,
            c.surface_stop_m,
        )
        .min(guard(
            clearance.machine_now_m,
            clearance.machine_ahead_m,
            c.machine_slow_m,
            c.machine_stop_m,
        ));
        if factor < 1.0 {
            for r in &mut rates {
                *r *= factor;
            }
            d.reasons |= Reasons::COLLISION;
        }
        // Acceleration limits last, so every change of rate is bounded (stops above are not).
        for ((r, last), accel) in rates
            .iter_mut()
            .zip(self.last_rates)
            .zip(c.max_accel_rad_s2)
        {
            let step = accel * dt_s;
            let delta = *r - last;
            if delta.abs() > step {
                *r = last + delta.signum() * step;
                d.reasons |= Reasons::ACCEL;
            }
        }
        d.rates = rates;
        self.last_rates = rates;
        d
    }
}

#[cfg(test)]
// Exact zeros and exact limits are what these tests check.
#[allow(clippy::float_cmp)]
mod tests {
    use super::*;

    const DT: f64 = 0.002;

    fn limits() -> [Range; 5] {
        [Range {
            lower: -1.0,
            upper: 1.0,
        }; 5]
    }

    fn clear() -> Clearance {
        Clearance {
            surface_now_m: 1.0,
            surface_ahead_m: 1.0,
            machine_now_m: 1.0,
            machine_ahead_m: 1.0,
        }
    }

    fn moving() -> OperatorInput {
        OperatorInput {
            rates: [0.2; 5],
            deadman: true,
            ..OperatorInput::default()
        }
    }

    fn released() -> OperatorInput {
        OperatorInput {
            deadman: false,
            ..moving()
        }
    }

    /// Releases and presses the deadman at `t`, as the operator does to re-arm.
    fn rearm(s: &mut Safety, t: u64) {
        s.on_input(t, released());
        tick(s, t, [0.0; 5], &clear());
        s.on_input(t, moving());
    }

    /// A safety with a live link, armed (the deadman pressed after a release) at t = 0.
    fn running() -> Safety {
        let mut s = Safety::new(SafetyConfig::default());
        s.on_telemetry(0);
        s.link_ok(0);
        rearm(&mut s, 0);
        s
    }

    fn tick(s: &mut Safety, t: u64, q: [f64; 5], c: &Clearance) -> Decision {
        s.filter(t, DT, &q, moving().rates, &limits(), c, true)
    }

    #[test]
    fn a_machine_that_holds_for_a_rearm_is_asked_for_one_and_told_of_the_release() {
        let mut s = running();
        s.set_machine_rearm(true);
        let d = tick(&mut s, 500, [0.0; 5], &clear());
        assert_eq!(d.reasons, Reasons::REARM, "the display asks for a re-press");
        assert!(d.enable && d.rates == [0.0; 5]);
        s.on_input(1_000, released());
        let d = tick(&mut s, 1_000, [0.0; 5], &clear());
        assert_eq!(d.reasons, Reasons::DEADMAN);
        assert!(!d.enable, "the release goes to the machine as not enabled");
        // The command sent, the machine's word is old news; the release still goes out so.
        s.set_machine_rearm(false);
        assert!(!tick(&mut s, 1_200, [0.0; 5], &clear()).enable);
        // Pressed again: motion resumes.
        s.on_input(1_500, moving());
        let d = tick(&mut s, 2_000, [0.0; 5], &clear());
        assert!(!d.reasons.contains(Reasons::REARM), "{:?}", d.reasons);
        assert!(
            d.rates.iter().all(|r| *r > 0.0),
            "moving again: {:?}",
            d.rates
        );
        // Without the machine's word, a released deadman leaves it enabled, holding.
        s.on_input(2_500, released());
        assert!(tick(&mut s, 2_500, [0.0; 5], &clear()).enable);
    }

    #[test]
    fn motion_passes_when_all_is_well() {
        let mut s = running();
        let mut d = Decision::default();
        for k in 0..100 {
            d = tick(&mut s, k * 500, [0.0; 5], &clear());
            s.on_input(k * 500, moving());
            s.on_telemetry(k * 500);
        }
        assert_eq!(d.rates, [0.2; 5]);
        assert!(d.enable && !d.estop);
    }

    #[test]
    fn deadman_released_stops_at_once() {
        let mut s = running();
        s.on_input(
            0,
            OperatorInput {
                deadman: false,
                ..moving()
            },
        );
        let d = tick(&mut s, 1000, [0.0; 5], &clear());
        assert_eq!(d.rates, [0.0; 5]);
        assert!(d.reasons.intersects(Reasons::DEADMAN));
    }

    #[test]
    fn stale_input_stops_within_100_ms() {
        let mut s = running();
        assert!(
            tick(&mut s, 99_000, [0.0; 5], &clear())
                .rates
                .iter()
                .any(|r| *r != 0.0)
        );
        let d = tick(&mut s, 100_001, [0.0; 5], &clear());
        assert_eq!(d.rates, [0.0; 5]);
        assert!(d.reasons.intersects(Reasons::STALE_INPUT));
    }

    #[test]
    fn link_watchdog_stops_commanding_and_recovers() {
        let mut s = running();
        assert_eq!(s.link_ok(300_000), (true, false));
        assert_eq!(s.link_ok(300_001), (false, false));
        s.on_input(300_001, moving());
        let d = tick(&mut s, 300_001, [0.0; 5], &clear());
        assert!(!d.enable && d.rates == [0.0; 5] && d.reasons.intersects(Reasons::LINK));
        assert!(s.link_alarm());
        s.on_telemetry(400_000);
        assert_eq!(
            s.link_ok(400_000),
            (true, true),
            "recovery is reported once"
        );
        assert_eq!(s.link_ok(400_100), (true, false));
        // The deadman held through the outage: enabled, but still, until it is re-pressed.
        s.on_input(400_100, moving());
        let d = tick(&mut s, 400_100, [0.0; 5], &clear());
        assert!(d.enable && d.rates == [0.0; 5] && d.reasons.intersects(Reasons::REARM));
        assert!(s.needs_rearm());
        rearm(&mut s, 400_200);
        let d = tick(&mut s, 400_300, [0.0; 5], &clear());
        assert!(d.rates[0] > 0.0, "{d:?}");
    }

    #[test]
    fn input_silent_after_a_release_needs_only_a_press() {
        let mut s = running();
        s.on_input(10_000, released());
        assert!(
            tick(&mut s, 10_000, [0.0; 5], &clear())
                .reasons
                .intersects(Reasons::DEADMAN)
        );
        let d = tick(&mut s, 500_000, [0.0; 5], &clear());
        assert!(d.reasons.intersects(Reasons::STALE_INPUT));
        // Pressed again after the silence: the release came before it, so it moves.
        s.on_input(500_100, moving());
        assert!(tick(&mut s, 500_100, [0.0; 5], &clear()).rates[0] > 0.0);
    }

    #[test]
    fn a_held_deadman_never_starts_motion_at_start_or_after_stale_input_or_a_telemetry_fault() {
        let mut s = Safety::new(SafetyConfig::default());
        s.on_telemetry(0);
        s.link_ok(0);
        s.on_input(0, moving());
        let d = tick(&mut s, 0, [0.0; 5], &clear());
        assert_eq!(d.reasons, Reasons::REARM, "held from the start");
        rearm(&mut s, 1_000);
        assert!(tick(&mut s, 2_000, [0.0; 5], &clear()).rates[0] > 0.0);
        // Input goes stale (a gamepad thread stalls) and comes back held.
        let d = tick(&mut s, 200_000, [0.0; 5], &clear());
        assert!(d.reasons.intersects(Reasons::STALE_INPUT));
        s.on_input(200_100, moving());
        assert_eq!(
            tick(&mut s, 200_100, [0.0; 5], &clear()).reasons,
            Reasons::REARM
        );
        rearm(&mut s, 200_200);
        assert!(tick(&mut s, 200_300, [0.0; 5], &clear()).rates[0] > 0.0);
        // A telemetry fault: valves closed while it lasts, a re-press after.
        s.set_telemetry_fault(true);
        s.on_input(200_400, moving());
        let d = tick(&mut s, 200_400, [0.0; 5], &clear());
        assert!(!d.enable && d.reasons.intersects(Reasons::TELEMETRY));
        s.set_telemetry_fault(false);
        assert_eq!(
            tick(&mut s, 200_500, [0.0; 5], &clear()).reasons,
            Reasons::REARM
        );
    }

    #[test]
    fn estop_latches_until_an_explicit_reset_with_the_deadman_released() {
        let mut s = running();
        s.on_input(
            1000,
            OperatorInput {
                estop: true,
                ..moving()
            },
        );
        // Releasing the button does not clear it.
        s.on_input(2000, moving());
        let d = tick(&mut s, 2000, [0.0; 5], &clear());
        assert!(d.estop && d.rates == [0.0; 5]);
        // A reset while holding the deadman is refused.
        s.on_input(
            3000,
            OperatorInput {
                reset: true,
                ..moving()
            },
        );
        assert!(tick(&mut s, 3000, [0.0; 5], &clear()).estop);
        s.on_input(
            4000,
            OperatorInput {
                reset: true,
                deadman: false,
                ..moving()
            },
        );
        let d = tick(&mut s, 4000, [0.0; 5], &clear());
        assert!(d.reset && !d.estop);
    }

    #[test]
    fn soft_limits_slow_then_stop_motion_towards_the_limit() {
        let mut s = running();
        for k in 0..200 {
            s.on_input(k * 500, moving());
            s.on_telemetry(k * 500);
            tick(&mut s, k * 500, [0.0; 5], &clear());
        }
        let near = tick(&mut s, 100_000, [0.95; 5], &clear());
        assert!(
            near.rates.iter().all(|r| *r > 0.0 && *r < 0.2)
                && near.reasons.intersects(Reasons::SOFT_LIMIT)
        );
        let at = tick(&mut s, 100_500, [1.0; 5], &clear());
        assert!(at.rates.iter().all(|r| *r <= near.rates[0]));
        // Away from the limit is free (after the acceleration limit has turned the rate round).
        let mut away = at;
        for k in 0..200 {
            let t = 101_000 + k * 500;
            s.on_input(
                t,
                OperatorInput {
                    rates: [-0.2; 5],
                    ..moving()
                },
            );
            s.on_telemetry(t);
            away = s.filter(t, DT, &[1.0; 5], [-0.2; 5], &limits(), &clear(), true);
        }
        assert!(away.rates.iter().all(|r| *r < 0.0));
    }

    #[test]
    fn speed_and_acceleration_are_limited() {
        let mut s = running();
        let fast = s.filter(500, DT, &[0.0; 5], [4.0; 5], &limits(), &clear(), true);
        // One tick from rest: bounded by the acceleration.
        for (r, a) in fast
            .rates
            .iter()
            .zip(SafetyConfig::default().max_accel_rad_s2)
        {
            assert!((*r - a * DT).abs() < 1e-12);
        }
        let mut last = fast;
        for k in 0..2000 {
            last = s.filter(
                1000 + k * 10,
                DT,
                &[0.0; 5],
                [4.0; 5],
                &limits(),
                &clear(),
                true,
            );
        }
        assert_eq!(last.rates, SafetyConfig::default().max_rate_rad_s);
    }

    #[test]
    fn collision_guard_slows_and_stops_motion_that_closes_a_clearance() {
        let mut s = running();
        for k in 0..200 {
            s.on_input(k * 500, moving());
            s.on_telemetry(k * 500);
            tick(&mut s, k * 500, [0.0; 5], &clear());
        }
        let closing = Clearance {
            surface_now_m: 0.03,
            surface_ahead_m: 0.02,
            ..clear()
        };
        let slowed = tick(&mut s, 100_000, [0.0; 5], &closing);
        assert!(slowed.reasons.intersects(Reasons::COLLISION) && slowed.rates[0] < 0.2);
        let touching = Clearance {
            surface_now_m: 0.004,
            surface_ahead_m: 0.0,
            ..clear()
        };
        let mut d = slowed;
        for k in 0..100 {
            let t = 100_500 + k * 500;
            s.on_input(t, moving());
            s.on_telemetry(t);
            d = tick(&mut s, t, [0.0; 5], &touching);
        }
        assert_eq!(d.rates, [0.0; 5]);
        // Moving away from the surface is allowed.
        let opening = Clearance {
            surface_now_m: 0.004,
            surface_ahead_m: 0.01,
            ..clear()
        };
        let mut d = slowed;
        for k in 0..100 {
            let t = 200_000 + k * 500;
            s.on_input(t, moving());
            s.on_telemetry(t);
            d = tick(&mut s, t, [0.0; 5], &opening);
        }
        assert!(d.rates[0] > 0.0);
    }

    #[test]
    fn nan_and_out_of_range_inputs_are_refused() {
        let mut s = running();
        assert!(!s.on_input(
            1000,
            OperatorInput {
                rates: [f64::NAN, 0.0, 0.0, 0.0, 0.0],
                ..moving()
            }
        ));
        assert!(!s.on_input(
            1000,
            OperatorInput {
                rates: [100.0, 0.0, 0.0, 0.0, 0.0],
                ..moving()
            }
        ));
        assert_eq!(s.bad_inputs(), 2);
        // The refused inputs did not refresh the input: it goes stale.
        let d = tick(&mut s, 150_000, [0.0; 5], &clear());
        assert!(d.reasons.intersects(Reasons::STALE_INPUT));
    }

    #[test]
    fn a_display_that_stops_presenting_stops_motion_until_a_fresh_press() {
        let mut s = running();
        let t = |s: &mut Safety, at: u64| {
            s.on_input(at, moving());
            s.on_telemetry(at);
            s.link_ok(at);
            tick(s, at, [0.0; 5], &clear())
        };
        // Unwatched (no window), a display never matters.
        assert!(t(&mut s, 1_000).rates[0] > 0.0);
        // Watched but nothing presented yet: the operator sees nothing.
        s.watch_display();
        let d = t(&mut s, 2_000);
        assert!(
            d.rates == [0.0; 5] && d.reasons.intersects(Reasons::DISPLAY),
            "{d:?}"
        );
        s.on_display_presented(3_000);
        assert_eq!(t(&mut s, 3_000).reasons, Reasons::REARM);
        rearm(&mut s, 3_100);
        assert!(t(&mut s, 4_000).rates[0] > 0.0);
        // Presents stop: fine up to the timeout, a stop after it.
        assert!(t(&mut s, 503_000).rates[0] > 0.0);
        let d = t(&mut s, 503_001);
        assert!(d.enable && d.rates == [0.0; 5] && d.reasons.intersects(Reasons::DISPLAY));
        assert!(status_text(d.reasons, false, false).contains("display frozen"));
        // It presents again with the deadman held through: still, until it is re-pressed.
        s.on_display_presented(900_000);
        assert_eq!(t(&mut s, 900_000).reasons, Reasons::REARM);
        rearm(&mut s, 900_100);
        assert!(t(&mut s, 900_200).rates[0] > 0.0);
        // 0 turns the check off.
        let mut off = Safety::new(SafetyConfig {
            display_timeout_ms: 0.0,
            ..SafetyConfig::default()
        });
        off.watch_display();
        off.on_telemetry(0);
        off.link_ok(0);
        rearm(&mut off, 0);
        assert!(t(&mut off, 10_000_000).rates[0] > 0.0);
    }
}
