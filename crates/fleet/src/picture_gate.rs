//! Whether a station takes a machine's pictures now: the link first. Zenoh's priorities and
//! `Drop` do not keep a narrow uplink's queue off the telemetry (`docs/fleet.md`), and an IP
//! camera's bitrate is not vcr's to set, so the station watches the link's round trip as its
//! predictor measures it: when the round trip rises well above the lowest of the last half
//! minute, the uplink's queue is growing, and the station stops taking the pictures (Zenoh's
//! routers then stop sending them across the WAN) until the queue has drained and a pause has
//! passed. A pause that congestion follows soon after resuming doubles the next one, as TCP
//! backs off; a long clear spell brings it back to the first.

use std::collections::VecDeque;

/// A round trip this far above the floor is a queue growing (µs).
pub const CONGESTED_ABOVE_US: f64 = 150_000.0;
/// Back within this of the floor, the queue has drained (µs).
pub const DRAINED_WITHIN_US: f64 = 50_000.0;
/// The floor is the lowest round trip of this long (µs).
const FLOOR_WINDOW_US: u64 = 30_000_000;
/// The first pause, and the longest (µs).
const FIRST_PAUSE_US: u64 = 2_000_000;
const LONGEST_PAUSE_US: u64 = 32_000_000;
/// Congestion within this long of resuming doubles the next pause (µs).
const SOON_AFTER_US: u64 = 10_000_000;

/// Why the pictures are not being taken, for the camera's line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Paused {
    pub round_trip_ms: f64,
    pub floor_ms: f64,
    pub for_s: f64,
}

/// The gate's figures at the end of a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct GateStats {
    pub pauses: u32,
    pub paused_s: f64,
}

#[derive(Clone, Debug, Default)]
pub struct PictureGate {
    /// The lowest round trip of each second, the last half minute (µs, µs).
    floor: VecDeque<(u64, f64)>,
    /// While paused: until when at least, and since when.
    paused: Option<(u64, u64)>,
    pause_us: u64,
    resumed_us: Option<u64>,
    stats: GateStats,
}

impl PictureGate {
    /// Takes the link's round trip at `now_us` (None before it is measured) and says whether
    /// to take the pictures now.
    pub fn update(&mut self, now_us: u64, round_trip_us: Option<f64>) -> bool {
        let Some(rtt) = round_trip_us.filter(|r| r.is_finite() && *r >= 0.0) else {
            return self.paused.is_none();
        };
        let floor = self.note_floor(now_us, rtt);
        match self.paused {
            None if rtt > floor + CONGESTED_ABOVE_US => {
                let soon = self
                    .resumed_us
                    .is_some_and(|r| now_us.saturating_sub(r) < SOON_AFTER_US);
                self.pause_us = if soon {
                    (self.pause_us * 2).clamp(FIRST_PAUSE_US, LONGEST_PAUSE_US)
                } else {
                    FIRST_PAUSE_US
                };
                self.paused = Some((now_us + self.pause_us, now_us));
                self.stats.pauses += 1;
                false
            }
            None => true,
            Some((until, since)) if now_us >= until && rtt <= floor + DRAINED_WITHIN_US => {
                self.paused = None;
                self.resumed_us = Some(now_us);
                self.stats.paused_s += (now_us - since) as f64 * 1e-6;
                true
            }
            Some(_) => false,
        }
    }

    /// The lowest round trip of the last half minute, `rtt` at `now_us` taken into it.
    fn note_floor(&mut self, now_us: u64, rtt: f64) -> f64 {
        match self.floor.back_mut() {
            Some((t, r)) if now_us.saturating_sub(*t) < 1_000_000 => *r = r.min(rtt),
            _ => self.floor.push_back((now_us, rtt)),
        }
        while self
            .floor
            .front()
            .is_some_and(|(t, _)| now_us.saturating_sub(*t) > FLOOR_WINDOW_US)
        {
            self.floor.pop_front();
        }
        self.floor.iter().map(|(_, r)| *r).fold(rtt, f64::min)
    }

    /// Why the pictures are paused, where they are, at `now_us`.
    pub fn paused(&self, now_us: u64, round_trip_us: f64) -> Option<Paused> {
        let (_, since) = self.paused?;
        let floor = self
            .floor
            .iter()
            .map(|(_, r)| *r)
            .fold(f64::INFINITY, f64::min);
        Some(Paused {
            round_trip_ms: round_trip_us * 1e-3,
            floor_ms: floor * 1e-3,
            for_s: now_us.saturating_sub(since) as f64 * 1e-6,
        })
    }

    /// Its figures so far, a pause still running counted to `now_us`.
    pub fn stats(&self, now_us: u64) -> GateStats {
        let mut s = self.stats;
        if let Some((_, since)) = self.paused {
            s.paused_s += now_us.saturating_sub(since) as f64 * 1e-6;
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000;

    /// The gate fed `rtt_ms(t)` every 100 ms from `from_s` to `to_s`; whether it took the
    /// pictures at each step.
    fn run(g: &mut PictureGate, from_s: u64, to_s: u64, rtt_ms: impl Fn(u64) -> f64) -> Vec<bool> {
        (from_s * 10..to_s * 10)
            .map(|k| {
                let t = k * S / 10;
                g.update(t, Some(rtt_ms(t) * 1e3))
            })
            .collect()
    }

    #[test]
    fn a_steady_link_takes_every_picture() {
        let mut g = PictureGate::default();
        let taken = run(&mut g, 0, 60, |t| 170.0 + (t % 7) as f64);
        assert!(taken.iter().all(|&t| t));
        assert_eq!(g.stats(60 * S), GateStats::default());
    }

    #[test]
    fn a_growing_queue_pauses_the_pictures_until_it_has_drained() {
        let mut g = PictureGate::default();
        run(&mut g, 0, 10, |_| 170.0);
        // The queue grows 100 ms a second from 10 s: paused once it is 150 ms over.
        let taken = run(&mut g, 10, 12, |t| 170.0 + (t - 10 * S) as f64 * 1e-4);
        let paused_at = taken.iter().position(|&t| !t).expect("paused");
        assert!(
            (14..=16).contains(&paused_at),
            "paused after {paused_at} steps"
        );
        assert!(g.paused(12 * S, 400_000.0).is_some());
        // Still high after the pause's 2 s: still paused. Drained: taken again.
        assert!(!g.update(14 * S, Some(300_000.0)));
        assert!(!g.update(15 * S, Some(200_000.0 + DRAINED_WITHIN_US)));
        assert!(g.update(16 * S, Some(190_000.0)));
        let stats = g.stats(16 * S);
        assert_eq!(stats.pauses, 1);
        assert!((4.0..5.0).contains(&stats.paused_s), "{stats:?}");
    }

    #[test]
    fn congestion_soon_after_resuming_doubles_the_pause_and_a_clear_spell_resets_it() {
        let mut g = PictureGate::default();
        run(&mut g, 0, 5, |_| 100.0);
        let pause_for = |g: &mut PictureGate, at_s: u64| {
            assert!(!g.update(at_s * S, Some(400_000.0)), "paused at {at_s} s");
            let until = (at_s..at_s + 40)
                .find(|&s| g.update(s * S + S / 2, Some(100_000.0)))
                .expect("resumed");
            until - at_s
        };
        assert_eq!(pause_for(&mut g, 5), 2);
        assert_eq!(pause_for(&mut g, 9), 4);
        assert_eq!(pause_for(&mut g, 15), 8);
        // Twenty clear seconds: the next pause is the first again.
        run(&mut g, 24, 44, |_| 100.0);
        assert_eq!(pause_for(&mut g, 44), 2);
    }

    #[test]
    fn no_measurement_and_nonsense_leave_the_gate_as_it_is() {
        let mut g = PictureGate::default();
        assert!(g.update(0, None));
        assert!(g.update(S, Some(f64::NAN)));
        assert!(g.update(2 * S, Some(-5.0)));
        assert_eq!(g.stats(3 * S).pauses, 0);
    }
}
