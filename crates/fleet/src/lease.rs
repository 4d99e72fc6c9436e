//! The lease: the machine gives itself to one operator station at a time, and decides so
//! itself, from the frames each station's own key authenticated — never from what a router or
//! another fleet member says.
//!
//! A free machine at rest is taken by the first station whose frame arrives; the holder's
//! frames renew the lease; a holder silent for the lease's time (the link's watchdog) loses
//! it, the machine holding meanwhile through its own watchdog. A new holder moves nothing
//! until its deadman has been seen released once, so that a station that takes a machine with
//! the deadman held, or takes it over from another, never starts it. Every station with a key
//! may stop the machine: an e-stop passes whoever holds the lease.

use std::time::Duration;

use wire::protocol::{Message, Telemetry, command_flags};

use crate::name::StationName;

/// Below these speeds the machine is at rest, and may change hands.
pub const REST_SWING_RAD_S: f32 = 0.01;
pub const REST_STROKE_M_S: f32 = 0.005;

/// Whether the machine's telemetry shows it at rest: no cylinder and no swing moving.
pub fn at_rest(t: &Telemetry) -> bool {
    t.swing_rate_rad_s.abs() < REST_SWING_RAD_S
        && t.cylinders
            .iter()
            .all(|c| c.speed_m_s.abs() < REST_STROKE_M_S)
}

/// Why a station's frame was not taken.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("held by station `{0}`")]
    HeldBy(StationName),
    #[error("still moving: the machine changes hands only at rest")]
    Moving,
    #[error("not yet measured: the machine changes hands once its sensors report it at rest")]
    Unmeasured,
}

/// A change of the lease, for the machine's log, its announcement and the station it concerns.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LeaseEvent {
    Granted(StationName),
    /// The holder fell silent for longer than the lease.
    Lost(StationName),
}

/// The machine's word to a station on its lease, on that station's lease key, sealed with that
/// station's key (but the word that its key is wrong). It moves nothing — the machine decides
/// the lease from sealed frames alone — but a false one would mislead the operator.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "lease", rename_all = "kebab-case")]
pub enum LeaseWord {
    Granted,
    Refused {
        why: String,
        holder: Option<StationName>,
    },
    /// The lease ran out: the station was silent for longer than the lease.
    Lost,
    /// Frames on the station's key failed their tag: not sealed with the key the machine
    /// holds for that station.
    Unauthenticated,
}

impl LeaseWord {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// What became of one authenticated frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Admission {
    /// Taken (possibly with its motion withheld); `Err` when refused.
    pub verdict: Result<(), Refusal>,
    /// The lease changed with it: a silent holder's ran out, then (or only) it was granted;
    /// in that order.
    pub events: [Option<LeaseEvent>; 2],
}

impl Admission {
    /// The changes of the lease, in order.
    pub fn events(&self) -> impl Iterator<Item = &LeaseEvent> {
        self.events.iter().flatten()
    }
}

#[derive(Clone, Debug)]
struct Holding {
    station: StationName,
    heard_us: u64,
    /// The holder's deadman has been seen released since the grant: its commands may move.
    armed: bool,
}

/// The machine's one lease.
#[derive(Clone, Debug)]
pub struct LeaseBook {
    timeout_us: u64,
    holder: Option<Holding>,
    /// The machine's latest telemetry said it is at rest; `None` before any.
    at_rest: Option<bool>,
}

impl LeaseBook {
    /// A lease that a holder keeps while its frames come at least every `timeout`.
    pub fn new(timeout: Duration) -> Self {
        Self {
            timeout_us: timeout.as_micros() as u64,
            holder: None,
            at_rest: None,
        }
    }

    pub fn holder(&self) -> Option<&StationName> {
        self.holder.as_ref().map(|h| &h.station)
    }

    /// What the machine measured of itself, from the telemetry it sends.
    pub fn measured(&mut self, t: &Telemetry) {
        self.at_rest = Some(at_rest(t));
    }

    /// Ends a holder's lease that has run out at `now_us`.
    pub fn expire(&mut self, now_us: u64) -> Option<LeaseEvent> {
        let h = self.holder.as_ref()?;
        if now_us.saturating_sub(h.heard_us) <= self.timeout_us {
            return None;
        }
        self.holder.take().map(|h| LeaseEvent::Lost(h.station))
    }

    /// Decides on a frame that `station`'s key opened at `now_us`; a taken command whose
    /// holder's deadman is not yet armed has its motion withheld (`ENABLE` cleared), in place.
    pub fn admit(&mut self, station: &StationName, msg: &mut Message, now_us: u64) -> Admission {
        let lost = self.expire(now_us);
        if matches!(msg, Message::EStop(_)) {
            return Admission {
                verdict: Ok(()),
                events: [lost, None],
            };
        }
        let mut granted = None;
        match &self.holder {
            Some(h) if &h.station == station => {}
            Some(h) => {
                return refused(Refusal::HeldBy(h.station.clone()), lost);
            }
            None => {
                match self.at_rest {
                    Some(true) => {}
                    Some(false) => return refused(Refusal::Moving, lost),
                    None => return refused(Refusal::Unmeasured, lost),
                }
                self.holder = Some(Holding {
                    station: station.clone(),
                    heard_us: now_us,
                    armed: false,
                });
                granted = Some(LeaseEvent::Granted(station.clone()));
            }
        }
        if let Some(h) = self.holder.as_mut() {
            h.heard_us = now_us;
            if let Message::Command(c) = msg {
                if c.flags & command_flags::ENABLE == 0 {
                    h.armed = true;
                } else if !h.armed {
                    c.flags &= !command_flags::ENABLE;
                }
            }
        }
        Admission {
            verdict: Ok(()),
            events: [lost, granted],
        }
    }
}

fn refused(why: Refusal, lost: Option<LeaseEvent>) -> Admission {
    Admission {
        verdict: Err(why),
        events: [lost, None],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::protocol::{Command, EStop, Heartbeat};

    const LEASE: Duration = Duration::from_millis(500);

    fn st(n: &str) -> StationName {
        StationName::new(n).unwrap()
    }

    fn cmd(enable: bool) -> Message {
        Message::Command(Command {
            flags: if enable { command_flags::ENABLE } else { 0 },
            ..Command::default()
        })
    }

    fn enabled(m: &Message) -> bool {
        matches!(m, Message::Command(c) if c.flags & command_flags::ENABLE != 0)
    }

    fn book_at_rest() -> LeaseBook {
        let mut b = LeaseBook::new(LEASE);
        b.measured(&Telemetry::default());
        b
    }

    #[test]
    fn one_holder_at_a_time_and_the_second_is_told_who() {
        let mut b = book_at_rest();
        let a = b.admit(&st("a"), &mut cmd(false), 0);
        assert_eq!(a.verdict, Ok(()));
        assert_eq!(
            a.events().collect::<Vec<_>>(),
            [&LeaseEvent::Granted(st("a"))]
        );
        let second = b.admit(&st("b"), &mut cmd(false), 1_000);
        assert_eq!(second.verdict, Err(Refusal::HeldBy(st("a"))));
        assert_eq!(b.holder(), Some(&st("a")));
    }

    #[test]
    fn the_holders_frames_renew_and_silence_loses_it() {
        let mut b = book_at_rest();
        b.admit(&st("a"), &mut cmd(false), 0);
        // Heard every 400 ms for 4 s: still the holder.
        for k in 1..=10 {
            let hb = &mut Message::Heartbeat(Heartbeat::default());
            assert_eq!(b.admit(&st("a"), hb, k * 400_000).verdict, Ok(()));
        }
        assert_eq!(b.expire(4_000_000 + 500_000), None);
        assert_eq!(
            b.expire(4_000_000 + 500_001),
            Some(LeaseEvent::Lost(st("a")))
        );
        let b_takes = b.admit(&st("b"), &mut cmd(false), 4_600_000);
        assert_eq!(
            b_takes.events().collect::<Vec<_>>(),
            [&LeaseEvent::Granted(st("b"))]
        );
    }

    #[test]
    fn a_lease_that_runs_out_as_another_takes_the_machine_is_said_lost_then_granted() {
        let mut b = book_at_rest();
        b.admit(&st("a"), &mut cmd(false), 0);
        // Nothing looked at the lease between a's last frame and b's first, 1 s later.
        let b_takes = b.admit(&st("b"), &mut cmd(false), 1_000_000);
        assert_eq!(b_takes.verdict, Ok(()));
        assert_eq!(
            b_takes.events().collect::<Vec<_>>(),
            [&LeaseEvent::Lost(st("a")), &LeaseEvent::Granted(st("b"))]
        );
    }

    #[test]
    fn a_moving_or_unmeasured_machine_does_not_change_hands() {
        let mut b = LeaseBook::new(LEASE);
        assert_eq!(
            b.admit(&st("a"), &mut cmd(false), 0).verdict,
            Err(Refusal::Unmeasured)
        );
        let mut moving = Telemetry::default();
        moving.cylinders[1].speed_m_s = 0.02;
        b.measured(&moving);
        assert_eq!(
            b.admit(&st("a"), &mut cmd(false), 0).verdict,
            Err(Refusal::Moving)
        );
        assert_eq!(b.holder(), None);
    }

    #[test]
    fn a_new_holder_moves_nothing_before_its_deadman_is_released() {
        let mut b = book_at_rest();
        // Taken with the deadman held: the command passes, its motion withheld.
        let mut m = cmd(true);
        assert_eq!(b.admit(&st("a"), &mut m, 0).verdict, Ok(()));
        assert!(!enabled(&m));
        let mut m = cmd(true);
        b.admit(&st("a"), &mut m, 10_000);
        assert!(!enabled(&m), "still not released");
        b.admit(&st("a"), &mut cmd(false), 20_000);
        let mut m = cmd(true);
        b.admit(&st("a"), &mut m, 30_000);
        assert!(enabled(&m), "released and pressed again: moves");
    }

    #[test]
    fn any_keyed_station_may_stop_the_machine() {
        let mut b = book_at_rest();
        b.admit(&st("a"), &mut cmd(false), 0);
        let stop = &mut Message::EStop(EStop::default());
        assert_eq!(b.admit(&st("b"), stop, 1).verdict, Ok(()));
        assert_eq!(b.holder(), Some(&st("a")));
    }
}
