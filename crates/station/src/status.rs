//! The status the control thread reports once per interval, and the line the daemon prints
//! from it.

/// A snapshot the control thread hands to the main thread once per status interval.
#[derive(Clone, Copy, Debug, Default)]
pub struct ControlStatus {
    pub t_us: u64,
    pub ticks: u64,
    pub late_p99_us: f64,
    pub late_max_us: f64,
    pub uplink_ms: Option<f64>,
    pub downlink_ms: Option<f64>,
    pub offset_us: Option<f64>,
    pub predicted_tip: Option<[f64; 3]>,
    pub link_alarm: bool,
    pub estop: bool,
    pub reasons: control::safety::Reasons,
    pub grasped: bool,
    pub clearance_m: f64,
    pub telemetry: u64,
    pub commands_dropped: u64,
    pub adaptive: bool,
    /// The predictor's running RMS fingertip error against the telemetry, mm.
    pub uncertainty_mm: Option<f64>,
    pub estimates: control::identify::Estimates,
    /// The interval's tick lateness per bucket of `control::stats::LATENESS_BOUNDS_US`, and
    /// its sum (µs).
    pub late_counts: [u32; control::stats::LATENESS_BOUNDS_US.len() + 1],
    pub late_sum_us: f64,
    /// Telemetry sequence numbers passed over (`TelemetryCheckStats::skipped`).
    pub telemetry_skipped: u64,
}

/// The identification's factors, in one short field: flow gain and lag per axis.
fn identified(s: &ControlStatus) -> String {
    if !s.adaptive {
        return "nominal model".into();
    }
    let list = |f: &dyn Fn(&control::identify::AxisFactors) -> f64| {
        s.estimates
            .axes
            .iter()
            .map(|a| format!("{:.2}", f(a)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "learnt gain {} lag {}",
        list(&|a| a.flow_gain),
        list(&|a| a.lag)
    )
}

pub fn status_line(s: &ControlStatus, err_mm: Option<f64>) -> String {
    let ms = |v: Option<f64>| v.map_or("  ?".to_owned(), |v| format!("{v:3.0}"));
    let safety = control::safety::status_text(s.reasons, s.estop, s.link_alarm);
    format!(
        "t {:6.1} s | loop {} ticks, late p99 {:.0} µs max {:.0} µs | delay up {} ms down {} ms | prediction error {}, ±{} | {} | telemetry {}, dropped commands {} | grasp {} | clearance {:.3} m | safety {}",
        s.t_us as f64 * 1e-6,
        s.ticks,
        s.late_p99_us,
        s.late_max_us,
        ms(s.uplink_ms),
        ms(s.downlink_ms),
        err_mm.map_or("n/a".into(), |e| format!("{e:.1} mm")),
        s.uncertainty_mm
            .map_or("?".into(), |e| format!("{e:.1} mm")),
        identified(s),
        s.telemetry,
        s.commands_dropped,
        if s.grasped { "holding" } else { "none" },
        s.clearance_m,
        safety,
    )
}

/// The daemon's figures for the metrics page, built by the main thread from each status
/// report and the link's and outputs' counters.
#[derive(Debug)]
pub struct MetricsFeed {
    shared: metrics::SnapshotSlot,
    /// The run's tick lateness so far, in seconds.
    lateness_s: metrics::Histogram,
    link: crate::link::LatestStats,
    last: metrics::Snapshot,
}

/// What the report's counters do not say: the recorder's and the live view's.
#[derive(Clone, Debug, Default)]
pub struct OutputCounters {
    pub recorder_dropped: u64,
    pub live: Option<(usize, live::gate::LiveStats)>,
    /// The simulated cameras' rate control, where it runs.
    pub uplink: Option<control::records::UplinkRate>,
}

impl MetricsFeed {
    /// The feed of `shared`, its figures labelled with `machine` where the station drives a
    /// fleet's.
    pub fn new(
        shared: metrics::SnapshotSlot,
        link: crate::link::LatestStats,
        machine: Option<String>,
    ) -> Self {
        let bounds = control::stats::LATENESS_BOUNDS_US
            .iter()
            .map(|b| b / 1e6)
            .collect();
        let lateness_s = metrics::Histogram {
            bounds,
            counts: vec![0; control::stats::LATENESS_BOUNDS_US.len() + 1],
            sum: 0.0,
        };
        // Before the first report: running, nothing counted yet.
        let last = metrics::Snapshot {
            running: true,
            lateness_s: lateness_s.clone(),
            machine,
            ..metrics::Snapshot::default()
        };
        shared.set(last.clone());
        Self {
            shared,
            lateness_s,
            link,
            last,
        }
    }

    /// A status report from the control loop; `ready` as the service manager was told.
    pub fn on_status(&mut self, s: &ControlStatus, outputs: OutputCounters, ready: bool) {
        for (total, n) in self.lateness_s.counts.iter_mut().zip(s.late_counts) {
            *total += u64::from(n);
        }
        self.lateness_s.sum += s.late_sum_us * 1e-6;
        let (sent, link) = self.link.lock().map(|l| *l).unwrap_or_default();
        let framing = link.framing.unwrap_or_default();
        let snapshot = metrics::Snapshot {
            running: true,
            ready,
            ticks: s.ticks,
            lateness_s: self.lateness_s.clone(),
            uplink_s: s.uplink_ms.map(|m| m * 1e-3),
            downlink_s: s.downlink_ms.map(|m| m * 1e-3),
            telemetry_received: s.telemetry,
            telemetry_skipped: s.telemetry_skipped,
            commands_sent: sent,
            commands_dropped: s.commands_dropped,
            frames_refused: vec![
                ("crc", framing.crc_errors),
                ("auth", framing.auth_failures),
                (
                    "malformed",
                    framing.cobs_errors + framing.short_frames + framing.length_errors,
                ),
                ("foreign", link.foreign),
            ],
            estop_latched: s.estop,
            link_alarm: s.link_alarm,
            safety_reasons: control::safety::Reasons::DESCRIBED
                .iter()
                .map(|(bit, name, _)| (*name, s.reasons.intersects(*bit)))
                .collect(),
            recorder_dropped: outputs.recorder_dropped,
            live_clients: outputs.live.map_or(0, |(n, _)| n as u64),
            live_refused: outputs.live.map_or_else(Vec::new, |(_, l)| {
                vec![
                    ("clients", l.clients_refused),
                    ("bad_token", l.bad_tokens),
                    ("frame_too_large", l.frames_too_large),
                    ("throttled", l.frames_throttled),
                ]
            }),
            thread_cpu_s: crate::rt::thread_cpu_s().into_iter().collect(),
            uplink_estimate_bps: outputs.uplink.as_ref().map(|u| u.estimate_kbit_s * 1e3),
            uplink_queue_s: outputs.uplink.as_ref().map(|u| u.queue_ms * 1e-3),
            camera_target_bps: outputs
                .uplink
                .iter()
                .flat_map(|u| &u.cameras)
                .map(|c| (c.camera.clone(), c.kbit_s * 1e3))
                .collect(),
            depth_target_bps: outputs
                .uplink
                .as_ref()
                .and_then(|u| u.depth.as_ref())
                .map(|d| d.kbit_s * 1e3),
            machine: self.last.machine.clone(),
        };
        self.last = snapshot.clone();
        self.shared.set(snapshot);
    }

    /// The run has ended: its final counters, as the run summary gives them.
    pub fn finished(
        &mut self,
        ticks: u64,
        telemetry: u64,
        sent: u64,
        dropped: u64,
        outputs: OutputCounters,
    ) {
        let mut s = std::mem::take(&mut self.last);
        s.running = false;
        s.ticks = ticks;
        s.telemetry_received = telemetry;
        s.commands_sent = sent;
        s.commands_dropped = dropped;
        s.recorder_dropped = outputs.recorder_dropped;
        // The threads that have ended keep their last figures.
        let mut cpu: std::collections::BTreeMap<String, f64> = s.thread_cpu_s.drain(..).collect();
        cpu.extend(crate::rt::thread_cpu_s());
        s.thread_cpu_s = cpu.into_iter().collect();
        self.shared.set(s);
    }
}
