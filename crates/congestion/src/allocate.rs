//! The estimate shared among the streams.

use serde::Serialize;

/// What one stream asks of the link.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamDemand {
    /// Its share against the others' (a camera's `priority`).
    pub weight: f64,
    /// Below this its frame rate comes down instead; above that it has no use for more
    /// (bit/s).
    pub floor_bps: f64,
    pub ceiling_bps: f64,
}

/// A stream's part of the rate.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Share {
    pub bps: f64,
    /// The share of its frames it sends (1: all; below its floor, fewer, so that each still
    /// has the floor's bits).
    pub frame_share: f64,
}

/// `target_bps` shared among `streams` by weight, each within its ceiling (what one cannot
/// use goes to the others); a stream whose part is under its floor sends the floor's bits for
/// fewer frames.
pub fn allocate(target_bps: f64, streams: &[StreamDemand]) -> Vec<Share> {
    let mut left = target_bps.max(0.0);
    let mut bps = vec![0.0; streams.len()];
    let mut open: Vec<usize> = (0..streams.len()).collect();
    // Water-filling: those that reach their ceiling are capped and the rest shared again.
    while !open.is_empty() && left > 1e-6 {
        let weights: f64 = open.iter().map(|&k| streams[k].weight.max(1e-9)).sum();
        let mut capped = Vec::new();
        let mut given = 0.0;
        for &k in &open {
            let part = left * streams[k].weight.max(1e-9) / weights;
            let room = streams[k].ceiling_bps - bps[k];
            let take = part.min(room);
            bps[k] += take;
            given += take;
            if part >= room {
                capped.push(k);
            }
        }
        left -= given;
        if capped.is_empty() {
            break;
        }
        open.retain(|k| !capped.contains(k));
    }
    streams
        .iter()
        .zip(bps)
        .map(|(s, b)| {
            if b >= s.floor_bps {
                Share {
                    bps: b,
                    frame_share: 1.0,
                }
            } else {
                Share {
                    bps: s.floor_bps.min(s.ceiling_bps),
                    frame_share: (b / s.floor_bps).clamp(0.1, 1.0),
                }
            }
        })
        .collect()
}

/// The least share of the estimate the paced streams keep, whatever the others take.
const LEAST_PACED_SHARE: f64 = 0.25;
/// The paced streams go this much faster than their part: their frames come in bursts, and
/// a pacer no faster than their mean falls behind and drops what waited too long.
const PACING_HEADROOM: f64 = 1.1;

/// The rate the streams that leave by one pacer go at (bit/s): a little over the estimate
/// less the parts of the streams `beside` them that leave by ways of their own (the depth
/// image's datagrams, paced by their own thread). Much faster would only move their wait from
/// the sender's queue, which the telemetry overtakes, to the radio's, where the telemetry
/// waits behind them.
pub fn paced_bps(target_bps: f64, beside: &[Share]) -> f64 {
    let taken: f64 = beside.iter().map(|s| s.bps * s.frame_share).sum();
    PACING_HEADROOM * (target_bps - taken).max(LEAST_PACED_SHARE * target_bps)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(weight: f64) -> StreamDemand {
        StreamDemand {
            weight,
            floor_bps: 200e3,
            ceiling_bps: 2e6,
        }
    }

    #[test]
    fn the_rate_is_shared_by_weight_within_each_ceiling() {
        let s = allocate(3.0e6, &[camera(2.0), camera(1.0)]);
        assert!((s[0].bps - 2e6).abs() < 1.0, "{s:?}");
        assert!((s[1].bps - 1e6).abs() < 1.0, "{s:?}");
        // More than both can use: each at its ceiling.
        let s = allocate(9.7e6, &[camera(2.0), camera(1.0)]);
        assert!(
            s.iter()
                .all(|x| (x.bps - 2e6).abs() < 1.0 && (x.frame_share - 1.0).abs() < 1e-9)
        );
        // Under the floor: the floor's bits for a share of the frames.
        let s = allocate(200e3, &[camera(1.0), camera(1.0)]);
        assert!(
            s.iter()
                .all(|x| (x.bps - 200e3).abs() < 1e-6 && (x.frame_share - 0.5).abs() < 1e-9)
        );
    }

    #[test]
    fn the_paced_streams_go_at_what_the_others_leave_of_the_estimate() {
        // The depth's 300 kbit/s part, sent for half its images: 150 kbit/s of 1 Mbit/s.
        let depth = Share {
            bps: 300e3,
            frame_share: 0.5,
        };
        assert!((paced_bps(1e6, &[depth]) - 1.1 * 850e3).abs() < 1e-6);
        assert!((paced_bps(1e6, &[]) - 1.1e6).abs() < 1e-6);
        // Whatever the others take, a quarter is left.
        let all = Share {
            bps: 2e6,
            frame_share: 1.0,
        };
        assert!((paced_bps(1e6, &[all]) - 1.1 * 250e3).abs() < 1e-6);
    }
}
