//! The cameras' rate control on the machine: the estimate the send thread numbers each
//! packet for, the feedback thread hands the operator side's reports to, and the capture
//! thread takes each camera's share from; the depth image's part in it ([`DepthRate`]); and
//! its trace, each 100 ms.

use std::sync::{Arc, Mutex};

use congestion::{RateConfig, RateControl, RateStats, Share, StreamDemand, allocate};
use serde::Serialize;

use crate::CameraError;

/// Rate control's state at one moment.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RatePoint {
    /// On the cameras' clock (the radio's, where there is one).
    pub t_s: f64,
    pub estimate_kbit_s: f64,
    /// The queue the reports showed.
    pub queue_ms: f64,
    /// Each camera's encoder's aim, and the share of its frames it sends.
    pub cameras_kbit_s: Vec<f64>,
    pub frame_shares: Vec<f64>,
    /// The depth image's share and the share of its images it sends, where it takes part.
    pub depth_kbit_s: Option<f64>,
    pub depth_image_share: Option<f64>,
}

/// What rate control did over a run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RateReport {
    pub stats: RateStats,
    /// The probes for room: clusters sent and measured, their padding.
    pub probes: congestion::ProbeStats,
    /// The cameras' own queue in front of the radio: what it sent and what waited too long.
    pub pacer: congestion::MediaPacerStats,
    pub trace: Vec<RatePoint>,
}

/// The trace's interval, and how much of it is kept (an hour).
const TRACE_EVERY_US: u64 = 100_000;
const TRACE_KEPT: usize = 36_000;

#[derive(Debug)]
struct Inner {
    control: RateControl,
    /// The cameras' demands, then the depth image's where it takes part.
    demands: Vec<StreamDemand>,
    shares: Vec<Share>,
    /// How many of the demands are the cameras'.
    cameras: usize,
    trace: Vec<RatePoint>,
    /// The latest point (the trace stops growing after an hour; this does not).
    latest: Option<RatePoint>,
    next_trace_us: u64,
    pacer: congestion::MediaPacerStats,
}

impl Inner {
    fn reshare(&mut self) {
        self.shares = allocate(self.control.target_bps(), &self.demands);
    }

    /// A stream joined or asks for another rate: rate control learns what they could send
    /// together, and the estimate is shared again.
    fn demands_changed(&mut self) {
        let ceiling = self.demands.iter().map(|d| d.ceiling_bps).sum();
        self.control.set_streams_ceiling(ceiling);
        self.reshare();
    }

    /// The depth image's share, where it takes part (its demand follows the cameras').
    fn depth_share(&self) -> Option<Share> {
        self.shares.get(self.cameras).copied()
    }

    /// The cameras' pacer's rate: the estimate less the depth's part (its datagrams leave by
    /// the depth's own pacer).
    fn paced_bps(&self) -> f64 {
        let beside = self.shares.get(self.cameras..).unwrap_or_default();
        congestion::paced_bps(self.control.target_bps(), beside)
    }
}

/// Rate control's state as it goes, for the operator side's HUD, recording and metrics where
/// the cameras run beside it (the simulated site): each camera's name with its share.
#[derive(Clone, Debug)]
pub struct RateSampler {
    rate: SharedRate,
    names: Vec<String>,
}

impl RateSampler {
    pub(crate) fn new(rate: SharedRate, names: Vec<String>) -> Self {
        Self { rate, names }
    }

    /// The latest state (every 100 ms), where there is one yet.
    pub fn now(&self) -> Option<RatePoint> {
        self.rate.latest()
    }

    /// The cameras' names, in the order of the point's shares.
    pub fn names(&self) -> &[String] {
        &self.names
    }
}

/// Which frames go, where a stream may send only a share of them (a camera under its floor,
/// the depth's images under their need): each frame adds its share, and a frame goes each
/// time the sum reaches one, so that those sent are spread evenly (the sum held at one, so
/// that a share that comes back after a low one sends no burst).
#[derive(Debug)]
pub(crate) struct FrameShare {
    credit: f64,
}

impl Default for FrameShare {
    fn default() -> Self {
        Self { credit: 1.0 }
    }
}

impl FrameShare {
    /// Whether this frame goes, the stream's share being `share` (1: all).
    pub(crate) fn admit(&mut self, share: f64) -> bool {
        self.credit = (self.credit + share.clamp(0.0, 1.0)).min(1.0);
        let go = self.credit >= 1.0 - 1e-9;
        if go {
            self.credit -= 1.0;
        }
        go
    }
}

/// The depth image asks for what its images need, no more and no less: under it, it sends
/// fewer images (the world message goes with every frame, before the pictures).
fn depth_demand(weight: f64, need_bps: f64) -> StreamDemand {
    let need = need_bps.max(1.0);
    StreamDemand {
        weight,
        floor_bps: need,
        ceiling_bps: need,
    }
}

/// The depth image's part in the cameras' rate control: its datagrams are numbered with the
/// cameras' packets as they leave for the radio, so that the operator side's reports cover
/// them, and it sends the share of its images that its part of the estimate carries.
#[derive(Clone, Debug)]
pub struct DepthRate(SharedRate);

impl DepthRate {
    pub(crate) fn new(rate: SharedRate, weight: f64) -> Self {
        rate.add_depth(weight);
        Self(rate)
    }

    /// A datagram of `bytes` on the air goes out at `now_us`: its transport-wide number. The
    /// depth's own thread sends it, not the cameras' send thread, so it is left out of the
    /// probes' measures.
    pub fn on_sent(&self, now_us: u64, bytes: usize) -> Option<u16> {
        self.0.on_sent_apart(now_us, bytes)
    }

    /// What the images need at the sensor's rate (bit/s), as the latest ones measure.
    pub fn set_need(&self, bps: f64) {
        self.0.set_depth_need(bps);
    }

    /// The share of its images the depth sends now (1: all).
    pub fn image_share(&self) -> f64 {
        self.0.depth_share().map_or(1.0, |s| s.frame_share)
    }
}

/// The cameras' rate control, shared by their threads.
#[derive(Clone, Debug)]
pub(crate) struct SharedRate(Arc<Mutex<Inner>>);

impl SharedRate {
    /// Rate control as `config` says for the cameras `names`.
    pub(crate) fn new(config: &RateConfig, names: &[&str]) -> Result<Self, CameraError> {
        let control = RateControl::new(config.clone())
            .map_err(|e| CameraError::Camera(format!("rate control: {e}")))?;
        let demands = names.iter().map(|n| config.demand(n)).collect();
        let mut inner = Inner {
            control,
            demands,
            shares: Vec::new(),
            cameras: names.len(),
            trace: Vec::new(),
            latest: None,
            next_trace_us: 0,
            pacer: congestion::MediaPacerStats::default(),
        };
        inner.demands_changed();
        Ok(Self(Arc::new(Mutex::new(inner))))
    }

    /// A packet of `bytes` on the air goes out at `now_us`: its transport-wide number.
    pub(crate) fn on_sent(&self, now_us: u64, bytes: usize) -> Option<u16> {
        self.0
            .lock()
            .ok()
            .map(|mut r| r.control.on_sent(now_us, bytes))
    }

    /// A packet of `bytes` of a stream with a way of its own to the radio goes out at
    /// `now_us`: its transport-wide number (`RateControl::on_sent_apart`).
    fn on_sent_apart(&self, now_us: u64, bytes: usize) -> Option<u16> {
        self.0
            .lock()
            .ok()
            .map(|mut r| r.control.on_sent_apart(now_us, bytes))
    }

    /// A padding packet of `bytes` of probe cluster `cluster` goes out at `now_us`: its
    /// transport-wide number.
    pub(crate) fn on_sent_probe(&self, now_us: u64, bytes: usize, cluster: u32) -> Option<u16> {
        self.0
            .lock()
            .ok()
            .map(|mut r| r.control.on_sent_probe(now_us, bytes, cluster))
    }

    /// The operator side's report of arrivals, taken at `now_us`.
    pub(crate) fn on_report(&self, now_us: u64, arrivals: &[(u16, Option<i64>)]) {
        if let Ok(mut r) = self.0.lock() {
            r.control.on_report(now_us, arrivals);
            r.reshare();
        }
    }

    /// Between reports, once a turn of the send thread (one lock): the control's watch on
    /// reports that fall behind, the trace, and the pacer's counts as they are now; the rate
    /// the cameras' pacer goes at (bit/s) and, where `may_probe`, the probe cluster due now.
    pub(crate) fn tick(
        &self,
        now_us: u64,
        pacer: congestion::MediaPacerStats,
        may_probe: bool,
    ) -> (f64, Option<congestion::ProbeCluster>) {
        let Ok(mut r) = self.0.lock() else {
            return (0.0, None);
        };
        r.pacer = pacer;
        r.control.tick(now_us);
        r.reshare();
        let due = may_probe.then(|| r.control.probe_due(now_us)).flatten();
        if now_us >= r.next_trace_us {
            r.next_trace_us = now_us + TRACE_EVERY_US;
            let cameras = &r.shares[..r.cameras.min(r.shares.len())];
            let depth = r.depth_share();
            let point = RatePoint {
                t_s: now_us as f64 * 1e-6,
                estimate_kbit_s: r.control.target_bps() * 1e-3,
                queue_ms: r.control.queue_ms(),
                cameras_kbit_s: cameras.iter().map(|s| s.bps * 1e-3).collect(),
                frame_shares: cameras.iter().map(|s| s.frame_share).collect(),
                depth_kbit_s: depth.map(|s| s.bps * 1e-3),
                depth_image_share: depth.map(|s| s.frame_share),
            };
            if r.trace.len() < TRACE_KEPT {
                r.trace.push(point.clone());
            }
            r.latest = Some(point);
        }
        (r.paced_bps(), due)
    }

    /// The rate the cameras' pacer goes at now (bit/s).
    pub(crate) fn paced_bps(&self) -> f64 {
        self.0.lock().map_or(0.0, |r| r.paced_bps())
    }

    /// Camera `k`'s share now.
    pub(crate) fn share(&self, k: usize) -> Option<Share> {
        self.0
            .lock()
            .ok()
            .and_then(|r| r.shares[..r.cameras.min(r.shares.len())].get(k).copied())
    }

    /// The depth image takes part in the share with weight `weight`, from now on (once: a
    /// second call changes nothing).
    pub(crate) fn add_depth(&self, weight: f64) {
        if let Ok(mut r) = self.0.lock()
            && r.demands.len() == r.cameras
        {
            r.demands.push(depth_demand(weight, 0.0));
            r.demands_changed();
        }
    }

    /// What the depth's images need now (bit/s, as they are sent at the sensor's rate).
    fn set_depth_need(&self, bps: f64) {
        if let Ok(mut r) = self.0.lock() {
            let k = r.cameras;
            if let Some(d) = r.demands.get_mut(k) {
                *d = depth_demand(d.weight, bps);
                r.demands_changed();
            }
        }
    }

    fn depth_share(&self) -> Option<Share> {
        self.0.lock().ok().and_then(|r| r.depth_share())
    }

    /// The latest point of the trace.
    pub(crate) fn latest(&self) -> Option<RatePoint> {
        self.0.lock().ok().and_then(|r| r.latest.clone())
    }

    pub(crate) fn report(&self) -> RateReport {
        self.0
            .lock()
            .map(|r| RateReport {
                stats: r.control.stats(),
                probes: r.control.probe_stats(),
                pacer: r.pacer,
                trace: r.trace.clone(),
            })
            .unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_share_of_the_frames_goes_spread_evenly() {
        let mut s = FrameShare::default();
        let sent: Vec<bool> = (0..8).map(|_| s.admit(0.5)).collect();
        assert_eq!(sent, [true, false, true, false, true, false, true, false]);
        let mut s = FrameShare::default();
        assert_eq!((0..10).filter(|_| s.admit(0.3)).count(), 3);
        let mut s = FrameShare::default();
        assert!((0..5).all(|_| s.admit(1.0)));
        // A share that comes back after a long low one does not send a burst.
        let mut s = FrameShare::default();
        (0..20).for_each(|_| {
            s.admit(0.0);
        });
        assert_eq!((0..4).filter(|_| s.admit(1.0)).count(), 4);
    }

    #[test]
    fn the_depth_takes_its_part_of_the_estimate_and_sends_fewer_images_under_it() {
        let config = RateConfig {
            start_kbit_s: 600.0,
            min_kbit_s: 150.0,
            max_kbit_s: 600.0,
            ..RateConfig::default()
        };
        let rate = SharedRate::new(&config, &["site", "cab"]).unwrap();
        // The numbers run across the streams.
        assert_eq!(rate.on_sent(0, 1200), Some(0));
        let depth = DepthRate::new(rate.clone(), 1.0);
        assert_eq!(depth.on_sent(10, 1202), Some(1));
        assert_eq!(rate.on_sent(20, 1200), Some(2));
        // Images that need 100 kbit/s fit its third of 600; 400 do not: half of them.
        depth.set_need(100e3);
        assert!((depth.image_share() - 1.0).abs() < 1e-12);
        depth.set_need(400e3);
        assert!(
            (depth.image_share() - 0.5).abs() < 1e-9,
            "{}",
            depth.image_share()
        );
        // The cameras' shares stay the cameras', and the trace says the depth's.
        assert!(rate.share(2).is_none());
        assert!((rate.share(0).unwrap().bps - 200e3).abs() < 1.0);
        rate.tick(100_000, congestion::MediaPacerStats::default(), false);
        let p = rate.latest().unwrap();
        assert_eq!(p.cameras_kbit_s.len(), 2);
        assert!(
            p.depth_kbit_s.is_some_and(|k| (k - 400.0).abs() < 1e-9),
            "{p:?}"
        );
        assert!(p.depth_image_share.unwrap() <= 0.5 + 1e-9, "{p:?}");
    }
}
