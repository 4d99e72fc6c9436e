//! The daemon's health as an OpenMetrics page (`GET /metrics`, Prometheus' text format) on the
//! `vcr-metrics` thread: the control loop's lateness histogram, link delays and losses, the
//! safety state and its reasons, recorder and live-view counters, and CPU per thread.
//!
//! The daemon writes a [`Snapshot`] of plain numbers once per status interval; a scrape encodes
//! the newest one. Nothing here touches the control thread: the snapshot's lock is shared by
//! the main thread and this one only.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use prometheus_client::encoding::{DescriptorEncoder, NoLabelSet};
use prometheus_client::metrics::MetricType;
use prometheus_client::registry::{Registry, Unit};

/// Why the metrics server cannot run.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    #[error("metrics: cannot listen on {addr}: {why}")]
    Listen { addr: String, why: String },
    #[error("metrics: starting its thread: {0}")]
    Thread(#[from] std::io::Error),
}

/// The `[metrics]` configuration.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// Serve the page at all (off by default).
    pub enabled: bool,
    /// Where: loopback unless the site's monitoring asks for more.
    pub listen: String,
    /// At the end, wait up to this long for one scrape of the final figures (0: none).
    pub final_scrape_s: f64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            listen: "127.0.0.1:9465".into(),
            final_scrape_s: 0.0,
        }
    }
}

impl MetricsConfig {
    pub fn validate(&self) -> Result<(), String> {
        self.listen
            .parse::<std::net::SocketAddr>()
            .map_err(|e| format!("metrics.listen = {:?}: {e}", self.listen))?;
        if !(self.final_scrape_s.is_finite() && (0.0..=60.0).contains(&self.final_scrape_s)) {
            return Err(format!(
                "metrics.final_scrape_s = {} is outside [0, 60]",
                self.final_scrape_s
            ));
        }
        Ok(())
    }
}

/// A histogram as counts per bucket (not cumulative), the last for values above every bound.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Histogram {
    /// Upper bounds, ascending.
    pub bounds: Vec<f64>,
    /// One more than `bounds`: the last bucket is +Inf.
    pub counts: Vec<u64>,
    pub sum: f64,
}

impl Histogram {
    pub fn count(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// `(upper bound, count)` per bucket, as the encoder takes them (it sums them up).
    fn buckets(&self) -> Vec<(f64, u64)> {
        self.bounds
            .iter()
            .copied()
            .chain([f64::INFINITY])
            .zip(self.counts.iter().copied())
            .collect()
    }
}

/// The daemon's figures at one moment.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Snapshot {
    /// 1 while the control loop runs, 0 once it has stopped the machine.
    pub running: bool,
    /// Whether the link is up and telemetry has arrived.
    pub ready: bool,
    pub ticks: u64,
    /// Tick lateness, seconds.
    pub lateness_s: Histogram,
    pub uplink_s: Option<f64>,
    pub downlink_s: Option<f64>,
    pub telemetry_received: u64,
    /// Telemetry sequence numbers passed over: lost, or too late to use.
    pub telemetry_skipped: u64,
    pub commands_sent: u64,
    pub commands_dropped: u64,
    /// Frames refused by framing or authentication, by reason.
    pub frames_refused: Vec<(&'static str, u64)>,
    pub estop_latched: bool,
    pub link_alarm: bool,
    /// Every safety reason and whether it holds now.
    pub safety_reasons: Vec<(&'static str, bool)>,
    pub recorder_dropped: u64,
    pub live_clients: u64,
    /// What the live view's gate refused or slowed, by kind.
    pub live_refused: Vec<(&'static str, u64)>,
    /// CPU time of each named thread, seconds.
    pub thread_cpu_s: Vec<(String, f64)>,
    /// The machine's uplink as the cameras' rate control sees it, where it runs: the room
    /// (bit/s), the queue (s) and each camera's aim (bit/s).
    pub uplink_estimate_bps: Option<f64>,
    pub uplink_queue_s: Option<f64>,
    pub camera_target_bps: Vec<(String, f64)>,
    /// The depth image's share (bit/s), where it takes part.
    pub depth_target_bps: Option<f64>,
    /// The machine the station drives where it is a fleet's (`site-a/exc-3`): every figure
    /// carries it as the label `machine`, so that one Prometheus tells the fleet's apart.
    pub machine: Option<String>,
}

/// The newest snapshot, shared by the daemon and the server.
#[derive(Clone, Debug, Default)]
pub struct SnapshotSlot(Arc<Mutex<Snapshot>>);

impl SnapshotSlot {
    pub fn set(&self, s: Snapshot) {
        if let Ok(mut slot) = self.0.lock() {
            *slot = s;
        }
    }

    fn get(&self) -> Snapshot {
        self.0.lock().map(|s| s.clone()).unwrap_or_default()
    }
}

/// Encodes the snapshot behind a registry as the OpenMetrics text format.
#[derive(Debug)]
struct Collector(SnapshotSlot);

fn gauge(
    e: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    unit: Option<&Unit>,
    v: f64,
) -> std::fmt::Result {
    e.encode_descriptor(name, help, unit, MetricType::Gauge)?
        .encode_gauge(&v)
}

fn counter(e: &mut DescriptorEncoder, name: &str, help: &str, v: u64) -> std::fmt::Result {
    e.encode_descriptor(name, help, None, MetricType::Counter)?
        .encode_counter::<NoLabelSet, _, u64>(&v, None)
}

fn labelled_counters(
    e: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    label: &str,
    values: &[(&'static str, u64)],
) -> std::fmt::Result {
    let mut m = e.encode_descriptor(name, help, None, MetricType::Counter)?;
    for (kind, v) in values {
        m.encode_family(&[(label, *kind)])?
            .encode_counter::<NoLabelSet, _, u64>(v, None)?;
    }
    Ok(())
}

fn flag(b: bool) -> f64 {
    if b { 1.0 } else { 0.0 }
}

impl prometheus_client::collector::Collector for Collector {
    fn encode(&self, mut e: DescriptorEncoder) -> std::fmt::Result {
        let s = self.0.get();
        loop_figures(&mut e, &s)?;
        link_figures(&mut e, &s)?;
        uplink_figures(&mut e, &s)?;
        safety_figures(&mut e, &s)?;
        output_figures(&mut e, &s)
    }
}

/// Whether the loop runs and is ready, its ticks and their lateness.
fn loop_figures(e: &mut DescriptorEncoder, s: &Snapshot) -> std::fmt::Result {
    gauge(
        e,
        "vcr_running",
        "1 while the control loop runs",
        None,
        flag(s.running),
    )?;
    gauge(
        e,
        "vcr_ready",
        "1 once the link is up and telemetry arrives",
        None,
        flag(s.ready),
    )?;
    counter(e, "vcr_control_ticks", "control loop ticks", s.ticks)?;
    // A histogram needs its +Inf bucket: none before the daemon states its buckets.
    if s.lateness_s.counts.len() == s.lateness_s.bounds.len() + 1 {
        let buckets = s.lateness_s.buckets();
        e.encode_descriptor(
            "vcr_control_tick_lateness",
            "how late each control tick started after its deadline",
            Some(&Unit::Seconds),
            MetricType::Histogram,
        )?
        .encode_histogram::<NoLabelSet>(
            s.lateness_s.sum,
            s.lateness_s.count(),
            &buckets,
            None,
        )?;
    }
    Ok(())
}

/// The link's delays, telemetry, commands and refused frames.
fn link_figures(e: &mut DescriptorEncoder, s: &Snapshot) -> std::fmt::Result {
    for (name, help, v) in [
        (
            "vcr_link_uplink_delay",
            "estimated one-way delay to the machine",
            s.uplink_s,
        ),
        (
            "vcr_link_downlink_delay",
            "estimated one-way delay from the machine",
            s.downlink_s,
        ),
    ] {
        if let Some(v) = v {
            gauge(e, name, help, Some(&Unit::Seconds), v)?;
        }
    }
    counter(
        e,
        "vcr_telemetry_received",
        "telemetry samples received",
        s.telemetry_received,
    )?;
    counter(
        e,
        "vcr_telemetry_skipped",
        "telemetry sequence numbers passed over: lost, or too late to use",
        s.telemetry_skipped,
    )?;
    counter(
        e,
        "vcr_commands_sent",
        "commands sent to the machine",
        s.commands_sent,
    )?;
    counter(
        e,
        "vcr_commands_dropped",
        "commands the link queue refused",
        s.commands_dropped,
    )?;
    labelled_counters(
        e,
        "vcr_link_frames_refused",
        "frames refused by framing or authentication",
        "reason",
        &s.frames_refused,
    )?;
    Ok(())
}

/// The uplink's room and queue, each camera's aim and the depth image's share, where rate
/// control runs.
fn uplink_figures(e: &mut DescriptorEncoder, s: &Snapshot) -> std::fmt::Result {
    let bits_per_second = Unit::Other("bits_per_second".into());
    if let Some(v) = s.uplink_estimate_bps {
        gauge(
            e,
            "vcr_uplink_estimate",
            "the room on the machine's uplink its rate control estimates",
            Some(&bits_per_second),
            v,
        )?;
    }
    if let Some(v) = s.uplink_queue_s {
        gauge(
            e,
            "vcr_uplink_queue",
            "the queue the rate control's reports show on the machine's uplink",
            Some(&Unit::Seconds),
            v,
        )?;
    }
    if let Some(v) = s.depth_target_bps {
        gauge(
            e,
            "vcr_depth_target",
            "the depth image's share of the machine's uplink under rate control",
            Some(&bits_per_second),
            v,
        )?;
    }
    if !s.camera_target_bps.is_empty() {
        let mut m = e.encode_descriptor(
            "vcr_camera_target",
            "each camera's encoder aim under rate control",
            Some(&bits_per_second),
            MetricType::Gauge,
        )?;
        for (camera, v) in &s.camera_target_bps {
            m.encode_family(&[("camera", camera.as_str())])?
                .encode_gauge(v)?;
        }
    }
    Ok(())
}

/// The e-stop, the link alarm and each safety reason.
fn safety_figures(e: &mut DescriptorEncoder, s: &Snapshot) -> std::fmt::Result {
    gauge(
        e,
        "vcr_safety_estop_latched",
        "1 while the e-stop is latched",
        None,
        flag(s.estop_latched),
    )?;
    gauge(
        e,
        "vcr_safety_link_alarm",
        "1 while the link watchdog holds the machine",
        None,
        flag(s.link_alarm),
    )?;
    let mut m = e.encode_descriptor(
        "vcr_safety_reason",
        "1 where the reason limits or stops motion now",
        None,
        MetricType::Gauge,
    )?;
    for (reason, on) in &s.safety_reasons {
        m.encode_family(&[("reason", *reason)])?
            .encode_gauge(&flag(*on))?;
    }
    Ok(())
}

/// The recorder's and the live view's counters, and CPU per thread.
fn output_figures(e: &mut DescriptorEncoder, s: &Snapshot) -> std::fmt::Result {
    counter(
        e,
        "vcr_recorder_dropped",
        "records the recorder queue refused",
        s.recorder_dropped,
    )?;
    gauge(
        e,
        "vcr_live_clients",
        "Foxglove clients connected",
        None,
        s.live_clients as f64,
    )?;
    labelled_counters(
        e,
        "vcr_live_refused",
        "what the live view's gate refused or slowed",
        "kind",
        &s.live_refused,
    )?;
    let mut m = e.encode_descriptor(
        "vcr_thread_cpu",
        "CPU time of each of the daemon's threads",
        Some(&Unit::Seconds),
        MetricType::Counter,
    )?;
    for (thread, v) in &s.thread_cpu_s {
        m.encode_family(&[("thread", thread.as_str())])?
            .encode_counter::<NoLabelSet, _, u64>(v, None)?;
    }
    Ok(())
}

/// The page for a snapshot, as a scrape gets it.
pub fn encode(shared: &SnapshotSlot) -> String {
    let machine = shared.get().machine;
    let labels = machine.map(|m| (std::borrow::Cow::Borrowed("machine"), m.into()));
    let mut registry = Registry::with_labels(labels.into_iter());
    registry.register_collector(Box::new(Collector(shared.clone())));
    let mut text = String::new();
    // Writing to a String cannot fail.
    let _ = prometheus_client::encoding::text::encode(&mut text, &registry);
    text
}

/// The running server.
pub struct MetricsServer {
    server: Arc<tiny_http::Server>,
    thread: Option<std::thread::JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    scrapes: Arc<AtomicU64>,
    addr: std::net::SocketAddr,
}

impl std::fmt::Debug for MetricsServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MetricsServer")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

impl MetricsServer {
    /// Listens on `config.listen` and serves `shared` on the `vcr-metrics` thread.
    pub fn start(config: &MetricsConfig, shared: SnapshotSlot) -> Result<Self, MetricsError> {
        let server = tiny_http::Server::http(&config.listen).map_err(|e| MetricsError::Listen {
            addr: config.listen.clone(),
            why: e.to_string(),
        })?;
        let addr = server
            .server_addr()
            .to_ip()
            .ok_or_else(|| MetricsError::Listen {
                addr: config.listen.clone(),
                why: "not an IP address".into(),
            })?;
        let server = Arc::new(server);
        let stop = Arc::new(AtomicBool::new(false));
        let scrapes = Arc::new(AtomicU64::new(0));
        let thread = {
            let (server, stop, scrapes) = (server.clone(), stop.clone(), scrapes.clone());
            std::thread::Builder::new()
                .name("vcr-metrics".into())
                .spawn(move || serve(&server, &shared, &stop, &scrapes))?
        };
        Ok(Self {
            server,
            thread: Some(thread),
            stop,
            scrapes,
            addr,
        })
    }

    pub fn addr(&self) -> std::net::SocketAddr {
        self.addr
    }

    /// Waits up to `wait` for one more scrape (of the final figures), then stops.
    pub fn finish(mut self, wait: Duration) {
        let seen = self.scrapes.load(Ordering::SeqCst);
        let deadline = std::time::Instant::now() + wait;
        while self.scrapes.load(Ordering::SeqCst) == seen && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.shut();
    }

    fn shut(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.server.unblock();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for MetricsServer {
    fn drop(&mut self) {
        self.shut();
    }
}

const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

fn serve(
    server: &tiny_http::Server,
    shared: &SnapshotSlot,
    stop: &AtomicBool,
    scrapes: &AtomicU64,
) {
    while !stop.load(Ordering::SeqCst) {
        let Ok(request) = server.recv() else { return };
        let found = request.method() == &tiny_http::Method::Get
            && request.url().split('?').next() == Some("/metrics");
        let response = if found {
            let response = tiny_http::Response::from_string(encode(shared));
            // The header is a constant that parses.
            match tiny_http::Header::from_bytes("Content-Type", CONTENT_TYPE) {
                Ok(h) => response.with_header(h),
                Err(()) => response,
            }
        } else {
            tiny_http::Response::from_string("only GET /metrics\n").with_status_code(404)
        };
        // A client that went away loses its answer; the server goes on.
        let _ = request.respond(response);
        if found {
            scrapes.fetch_add(1, Ordering::SeqCst);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fleets_machine_labels_every_figure() {
        let shared = SnapshotSlot::default();
        shared.set(Snapshot {
            running: true,
            safety_reasons: vec![("deadman", true)],
            machine: Some("site-a/exc-3".into()),
            ..Snapshot::default()
        });
        let page = encode(&shared);
        let samples: Vec<&str> = page.lines().filter(|l| !l.starts_with('#')).collect();
        assert!(samples.len() > 5, "{page}");
        for line in samples {
            assert!(line.contains("machine=\"site-a/exc-3\""), "{line}");
        }
    }

    #[test]
    fn the_page_holds_a_cumulative_histogram_and_labelled_families() {
        let shared = SnapshotSlot::default();
        shared.set(Snapshot {
            running: true,
            ticks: 10,
            lateness_s: Histogram {
                bounds: vec![1e-5, 1e-4],
                counts: vec![6, 3, 1],
                sum: 2e-4,
            },
            safety_reasons: vec![("deadman", true), ("link", false)],
            uplink_estimate_bps: Some(2.5e6),
            uplink_queue_s: Some(0.004),
            camera_target_bps: vec![("site".into(), 8e5), ("cab".into(), 6e5)],
            depth_target_bps: Some(2.4e5),
            ..Snapshot::default()
        });
        let page = encode(&shared);
        for figure in [
            "vcr_uplink_estimate_bits_per_second 2500000",
            "vcr_uplink_queue_seconds 0.004",
            "vcr_camera_target_bits_per_second{camera=\"cab\"} 600000",
            "vcr_depth_target_bits_per_second 240000",
        ] {
            assert!(page.contains(figure), "{figure} in {page}");
        }
        assert!(
            page.contains("vcr_control_tick_lateness_seconds_bucket{le=\"0.0001\"} 9"),
            "{page}"
        );
        assert!(
            page.contains("vcr_control_tick_lateness_seconds_bucket{le=\"+Inf\"} 10"),
            "{page}"
        );
        assert!(
            page.contains("vcr_safety_reason{reason=\"deadman\"} 1"),
            "{page}"
        );
        assert!(page.trim_end().ends_with("# EOF"), "{page}");
    }
}
