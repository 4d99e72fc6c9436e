//! A recording's timeline in the window: play, pause, scrub and speed over the recorded ticks.

use control::records::TickRecord;

/// The speeds the timeline offers.
pub const SPEEDS: [f64; 6] = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0];

#[derive(Clone, Debug)]
pub struct Timeline {
    /// In time order.
    ticks: Vec<TickRecord>,
    position_s: f64,
    pub playing: bool,
    pub speed: f64,
}

impl Timeline {
    /// A timeline over `ticks` (sorted here), paused at the start; `None` when there are none.
    pub fn new(mut ticks: Vec<TickRecord>) -> Option<Self> {
        ticks.sort_by_key(|t| t.t_us);
        (!ticks.is_empty()).then_some(Self {
            ticks,
            position_s: 0.0,
            playing: true,
            speed: 1.0,
        })
    }

    fn start_us(&self) -> u64 {
        self.ticks.first().map_or(0, |t| t.t_us)
    }

    pub fn duration_s(&self) -> f64 {
        let end = self.ticks.last().map_or(0, |t| t.t_us);
        (end - self.start_us()) as f64 * 1e-6
    }

    pub fn position_s(&self) -> f64 {
        self.position_s
    }

    /// Plays on by `dt_s` of wall time at the speed; pauses at the end.
    pub fn advance(&mut self, dt_s: f64) {
        if self.playing && dt_s.is_finite() && dt_s > 0.0 {
            self.seek(self.position_s + dt_s * self.speed);
            if self.at_end() {
                self.playing = false;
            }
        }
    }

    pub fn at_end(&self) -> bool {
        self.position_s >= self.duration_s()
    }

    /// Jumps to `s` seconds from the start (clamped to the recording).
    pub fn seek(&mut self, s: f64) {
        if s.is_finite() {
            self.position_s = s.clamp(0.0, self.duration_s());
        }
    }

    /// Play from the start again once at the end; otherwise play or pause.
    pub fn toggle(&mut self) {
        if !self.playing && self.at_end() {
            self.position_s = 0.0;
        }
        self.playing = !self.playing;
    }

    /// The tick shown now: the last one at or before the position.
    pub fn current(&self) -> &TickRecord {
        let at = self.start_us() + (self.position_s * 1e6) as u64;
        let k = self.ticks.partition_point(|t| t.t_us <= at);
        &self.ticks[k.saturating_sub(1)]
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // the values compared are exact in binary
mod tests {
    use super::*;

    fn ticks() -> Vec<TickRecord> {
        (0..=10u64)
            .rev()
            .map(|k| TickRecord {
                t_us: 5_000_000 + k * 100_000,
                ..TickRecord::default()
            })
            .collect()
    }

    #[test]
    fn it_plays_at_its_speed_pauses_at_the_end_and_starts_again() {
        let mut t = Timeline::new(ticks()).expect("ticks");
        assert!((t.duration_s() - 1.0).abs() < 1e-9);
        assert_eq!(t.current().t_us, 5_000_000);
        t.advance(0.25);
        assert_eq!(t.current().t_us, 5_200_000);
        t.speed = 4.0;
        t.advance(1.0);
        assert!(t.at_end() && !t.playing);
        assert_eq!(t.current().t_us, 6_000_000);
        t.toggle();
        assert!(t.playing && t.position_s() == 0.0);
    }

    #[test]
    fn scrubbing_and_pausing_hold_the_picture() {
        let mut t = Timeline::new(ticks()).expect("ticks");
        t.seek(0.55);
        assert_eq!(t.current().t_us, 5_500_000);
        t.toggle();
        t.advance(0.3);
        assert_eq!(t.current().t_us, 5_500_000, "paused");
        t.seek(-3.0);
        assert_eq!(t.position_s(), 0.0);
        t.seek(f64::NAN);
        assert_eq!(t.position_s(), 0.0);
        assert!(Timeline::new(Vec::new()).is_none());
    }
}
