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
}
