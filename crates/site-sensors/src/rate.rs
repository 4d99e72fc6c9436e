//! The cameras' rate control on the machine: the estimate the send thread numbers each
//! packet for, the feedback thread hands the operator side's reports to, and the capture
//! thread takes each camera's share from; and its trace, each 100 ms.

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
    demands: Vec<StreamDemand>,
    shares: Vec<Share>,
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
            trace: Vec::new(),
            latest: None,
            next_trace_us: 0,
            pacer: congestion::MediaPacerStats::default(),
        };
        inner.reshare();
        Ok(Self(Arc::new(Mutex::new(inner))))
    }

    /// A packet of `bytes` on the air goes out at `now_us`: its transport-wide number.
    pub(crate) fn on_sent(&self, now_us: u64, bytes: usize) -> Option<u16> {
        self.0
            .lock()
            .ok()
            .map(|mut r| r.control.on_sent(now_us, bytes))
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
    /// the link has room for (bit/s) and, where `may_probe`, the probe cluster due now.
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
            let point = RatePoint {
                t_s: now_us as f64 * 1e-6,
                estimate_kbit_s: r.control.target_bps() * 1e-3,
                queue_ms: r.control.queue_ms(),
                cameras_kbit_s: r.shares.iter().map(|s| s.bps * 1e-3).collect(),
                frame_shares: r.shares.iter().map(|s| s.frame_share).collect(),
            };
            if r.trace.len() < TRACE_KEPT {
                r.trace.push(point.clone());
            }
            r.latest = Some(point);
        }
        (r.control.target_bps(), due)
    }

    /// The rate the link has room for now (bit/s).
    pub(crate) fn target_bps(&self) -> f64 {
        self.0.lock().map_or(0.0, |r| r.control.target_bps())
    }

    /// Camera `k`'s share now.
    pub(crate) fn share(&self, k: usize) -> Option<Share> {
        self.0.lock().ok().and_then(|r| r.shares.get(k).copied())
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
