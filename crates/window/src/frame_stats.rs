//! What the window measures of itself: frames presented, the time between them and to draw
//! each, and input-to-photon — from the oldest operator input sample a frame is the first to
//! show, to that frame's present.

use control::stats::{Samples, percentiles};
use serde::Serialize;

/// The run summary's `display` object.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DisplaySummary {
    pub frames_presented: u64,
    /// Present to present: p50, p99, max.
    pub frame_time_ms: [f64; 3],
    /// From the start of a frame's work to its present: p50, p99, max.
    pub draw_time_ms: [f64; 3],
    /// Operator input sample to the present of the first frame that shows it: p50, p99, max
    /// (null where no input came while the window was open).
    pub input_to_photon_ms: [f64; 3],
    /// Where input-to-photon goes: from the input sample to the frame that takes the state
    /// showing it (the wait for the next frame), and in that frame, the wait for the surface's
    /// image before the state is taken; the rest is drawing and presenting. p50, p99, max.
    pub input_to_frame_ms: [f64; 3],
    pub acquire_ms: [f64; 3],
    pub adapter: String,
    pub present_mode: String,
    pub size: [u32; 2],
    pub msaa_samples: u32,
    /// The monitor's refresh rate, where the display says it.
    pub refresh_hz: Option<f64>,
    /// The display server the window opened on: `wayland` or `x11`.
    pub backend: String,
    pub screenshot: Option<String>,
    /// A site camera's pictures, capture to the present that first showed each (ms): p50,
    /// p95, max; the link's delay included.
    pub video_age_ms: Option<[f64; 3]>,
}

#[derive(Debug)]
pub struct FrameStats {
    frames: u64,
    last_present_us: Option<u64>,
    frame_ms: Samples,
    draw_ms: Samples,
    photon_ms: Samples,
    to_frame_ms: Samples,
    acquire_ms: Samples,
}

/// When one frame's steps happened (µs on the daemon's clock).
#[derive(Clone, Copy, Debug, Default)]
pub struct FrameTimes {
    pub start_us: u64,
    /// The surface's image acquired and the state taken.
    pub sampled_us: u64,
    pub present_us: u64,
}

impl Default for FrameStats {
    fn default() -> Self {
        Self {
            frames: 0,
            last_present_us: None,
            frame_ms: Samples::new(1 << 16),
            draw_ms: Samples::new(1 << 16),
            photon_ms: Samples::new(1 << 16),
            to_frame_ms: Samples::new(1 << 16),
            acquire_ms: Samples::new(1 << 16),
        }
    }
}

impl FrameStats {
    /// A frame was presented; it was the first to show the input sampled at `input_us`, if any.
    pub fn presented(&mut self, t: FrameTimes, input_us: Option<u64>) {
        let FrameTimes {
            start_us,
            sampled_us,
            present_us,
        } = t;
        self.frames += 1;
        self.acquire_ms
            .push(sampled_us.saturating_sub(start_us) as f64 * 1e-3);
        if let Some(last) = self.last_present_us {
            self.frame_ms
                .push(present_us.saturating_sub(last) as f64 * 1e-3);
        }
        self.last_present_us = Some(present_us);
        self.draw_ms
            .push(present_us.saturating_sub(start_us) as f64 * 1e-3);
        if let Some(i) = input_us {
            self.photon_ms
                .push(present_us.saturating_sub(i) as f64 * 1e-3);
            self.to_frame_ms
                .push(sampled_us.saturating_sub(i) as f64 * 1e-3);
        }
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The last second's frame rate, for the HUD: from the median frame time.
    pub fn summary(&self) -> DisplaySummary {
        let p = |s: &Samples| {
            let (a, b, c) = percentiles(&s.sorted());
            [a, b, c]
        };
        DisplaySummary {
            frames_presented: self.frames,
            frame_time_ms: p(&self.frame_ms),
            draw_time_ms: p(&self.draw_ms),
            input_to_photon_ms: p(&self.photon_ms),
            input_to_frame_ms: p(&self.to_frame_ms),
            acquire_ms: p(&self.acquire_ms),
            ..DisplaySummary::default()
        }
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // the values compared are exact in binary
mod tests {
    use super::*;

    #[test]
    fn frame_times_are_between_presents_and_latency_from_the_input() {
        let mut s = FrameStats::default();
        let at = |start_us, present_us| FrameTimes {
            start_us,
            sampled_us: start_us + 1_000,
            present_us,
        };
        s.presented(at(0, 10_000), None);
        s.presented(at(40_000, 50_000), Some(20_000));
        s.presented(at(80_000, 90_000), Some(85_000));
        let d = s.summary();
        assert_eq!(d.frames_presented, 3);
        assert_eq!(d.frame_time_ms[2], 40.0);
        assert_eq!(d.draw_time_ms[0], 10.0);
        assert_eq!(d.input_to_photon_ms[2], 30.0);
        assert!(FrameStats::default().summary().input_to_photon_ms[0].is_nan());
    }
}
