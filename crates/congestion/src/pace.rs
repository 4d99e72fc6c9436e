//! The sender's own queue for media: a frame's packets (or a depth image's) leave it spread
//! at a pacing rate instead of all at once, so that the radio's one queue never holds a
//! burst of pictures in front of the telemetry, which goes to the radio straight. Time is
//! given.

use std::collections::VecDeque;

use serde::Serialize;

/// What the pacer did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MediaPacerStats {
    pub sent: u64,
    /// Dropped because they had waited longer than the pacer holds anything.
    pub dropped: u64,
    /// The longest any packet waited (ms).
    pub max_wait_ms: f64,
}

/// Packets of `M` waiting to go out at a rate.
#[derive(Debug)]
pub struct MediaPacer<M> {
    queue: VecDeque<(u64, M, usize)>,
    /// Bits per second; `None`: no pacing (each packet out at once).
    rate_bps: Option<f64>,
    /// When the next packet may go.
    next_us: u64,
    /// A packet that has waited longer than this is dropped (µs).
    max_wait_us: u64,
    /// Where set, what waits leaves within about this long (µs), faster than the rate where
    /// it must: a key frame is many times the mean frame.
    drain_within_us: Option<u64>,
    /// The bytes waiting.
    queued_bytes: usize,
    stats: MediaPacerStats,
}

/// How far behind a late wake the pacer may catch up in one go (µs): the thread that runs
/// it wakes a little late now and then, and should not lose its rate by it.
const CATCH_UP_US: u64 = 5_000;

impl<M> MediaPacer<M> {
    /// A pacer at `rate_bps` (`None`: unpaced) that holds nothing longer than `max_wait_ms`.
    pub fn new(rate_bps: Option<f64>, max_wait_ms: f64) -> Self {
        Self {
            queue: VecDeque::new(),
            rate_bps: rate_bps.filter(|r| r.is_finite() && *r > 0.0),
            next_us: 0,
            max_wait_us: (max_wait_ms.max(0.0) * 1e3) as u64,
            drain_within_us: None,
            queued_bytes: 0,
            stats: MediaPacerStats::default(),
        }
    }

    /// What waits leaves within about `ms`, going faster than the rate where it must.
    #[must_use]
    pub fn draining_within(mut self, ms: f64) -> Self {
        self.drain_within_us = (ms.is_finite() && ms > 0.0).then_some((ms * 1e3) as u64);
        self
    }

    /// The rate from now on (a rate that is not a positive number leaves it as it was, and
    /// an unpaced pacer stays unpaced).
    pub fn set_rate(&mut self, rate_bps: f64) {
        if let Some(r) = &mut self.rate_bps
            && rate_bps.is_finite()
            && rate_bps > 0.0
        {
            *r = rate_bps;
        }
    }

    pub fn stats(&self) -> MediaPacerStats {
        self.stats
    }

    /// A packet of `bytes` on the air, handed over at `now_us`.
    pub fn push(&mut self, now_us: u64, packet: M, bytes: usize) {
        self.queued_bytes += bytes;
        self.queue.push_back((now_us, packet, bytes));
    }

    /// The next packet whose time has come at `now_us`, and its size; what has waited too
    /// long is dropped on the way (counted).
    pub fn pop_ready(&mut self, now_us: u64) -> Option<(M, usize)> {
        while self
            .queue
            .front()
            .is_some_and(|(t, ..)| now_us.saturating_sub(*t) > self.max_wait_us)
        {
            if let Some((.., bytes)) = self.queue.pop_front() {
                self.queued_bytes -= bytes;
            }
            self.stats.dropped += 1;
        }
        if self.rate_bps.is_some() && self.next_us > now_us {
            return None;
        }
        let (queued_us, packet, bytes) = self.queue.pop_front()?;
        // What waits, in the time the oldest has left.
        let rate = self.rate_bps.map(|r| match self.drain_within_us {
            Some(within_us) => {
                let left_us = within_us
                    .saturating_sub(now_us.saturating_sub(queued_us))
                    .max(within_us / 10);
                r.max(self.queued_bytes as f64 * 8.0 / (left_us as f64 * 1e-6))
            }
            None => r,
        });
        self.queued_bytes -= bytes;
        if let Some(rate) = rate {
            let gap_us = (bytes as f64 * 8.0 / rate * 1e6) as u64;
            self.next_us = self.next_us.max(now_us.saturating_sub(CATCH_UP_US)) + gap_us;
        }
        let waited_ms = now_us.saturating_sub(queued_us) as f64 * 1e-3;
        self.stats.max_wait_ms = self.stats.max_wait_ms.max(waited_ms);
        self.stats.sent += 1;
        Some((packet, bytes))
    }

    /// When the next packet may go, where one waits.
    pub fn next_ready_us(&self) -> Option<u64> {
        if self.queue.is_empty() {
            return None;
        }
        Some(if self.rate_bps.is_some() {
            self.next_us
        } else {
            0
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Twenty 1250-byte packets handed over at once, and when each left `p` (ms).
    fn burst_through(p: &mut MediaPacer<i32>) -> Vec<(u64, i32)> {
        for k in 0..20 {
            p.push(0, k, 1250);
        }
        let mut out = Vec::new();
        for ms in 0..300u64 {
            while let Some((k, _)) = p.pop_ready(ms * 1000) {
                out.push((ms, k));
            }
        }
        out
    }

    #[test]
    fn a_burst_leaves_at_the_rate_and_nothing_waits_too_long() {
        // 1 Mbit/s: a 1250-byte packet each 10 ms.
        let mut p = MediaPacer::new(Some(1e6), 100.0);
        let out = burst_through(&mut p);
        // Eleven went (at 0, 10, … 100 ms); the rest had waited over 100 ms by their turn.
        assert_eq!(out.len(), 11, "{out:?}");
        assert!(out.windows(2).all(|w| w[1].0 - w[0].0 == 10), "{out:?}");
        assert_eq!(p.stats().dropped, 9);
        // Unpaced, everything at once.
        let mut p = MediaPacer::new(None, 100.0);
        p.push(0, 1, 1250);
        p.push(0, 2, 1250);
        assert!(p.pop_ready(0).is_some() && p.pop_ready(0).is_some());
        assert_eq!(p.next_ready_us(), None);
    }

    #[test]
    fn a_pacer_that_drains_within_a_time_goes_faster_for_a_burst() {
        // 1 Mbit/s, but what waits leaves within 50 ms: twenty 1250-byte packets (200 kbit)
        // start at 4 Mbit/s, and none waits its 100 ms out.
        let mut p = MediaPacer::new(Some(1e6), 100.0).draining_within(50.0);
        let out = burst_through(&mut p);
        assert_eq!(out.len(), 20, "{out:?}");
        assert_eq!(p.stats().dropped, 0);
        assert!(out[19].0 < 100, "{out:?}");
        // Two packets alone go at the rate: 10 ms apart, less the 5 ms a late wake catches up.
        p.push(300_000, 20, 1250);
        p.push(300_000, 21, 1250);
        assert!(p.pop_ready(300_000).is_some());
        assert!(p.pop_ready(304_000).is_none() && p.pop_ready(305_000).is_some());
    }
}
