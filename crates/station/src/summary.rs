//! What a run did, as its summary prints it when it ends.

use control::stats::{percentiles, rms};
use serde::Serialize;

/// The predictor at the end of a run.
#[derive(Debug, Serialize)]
pub struct PredictorSummary {
    pub adaptive: bool,
    /// Running RMS of the predicted fingertip's error against the telemetry.
    pub uncertainty_mm: Option<f64>,
    /// Per axis (boom, arm, wrist, gripper, swing): factors on the nominal parameters.
    pub estimates: control::identify::Estimates,
}

/// What the run did, printed as JSON when it ends.
#[derive(Debug, Serialize)]
pub struct RunSummary {
    pub duration_s: f64,
    pub rate_hz: f64,
    pub ticks: u64,
    pub tick_lateness_us: [f64; 3],
    pub input_to_wire_us: [f64; 3],
    pub commands_sent: u64,
    pub commands_dropped: u64,
    /// Operator inputs refused as corrupt (NaN, out of range), whatever their source.
    pub bad_inputs: u64,
    pub telemetry_received: u64,
    /// Telemetry the plausibility check dropped (duplicates, reordered) or rejected (frozen,
    /// backwards, jumping), and the robot restarts and clock steps it saw.
    pub telemetry_check: control::telemetry_check::TelemetryCheckStats,
    pub prediction_error_mm: Option<[f64; 3]>,
    /// What the predictor had learnt of the machine at the end, and its own error estimate.
    pub predictor: Option<PredictorSummary>,
    /// Why the machine was lost during the run (the simulated robot stopped), if it was.
    pub robot_lost: Option<String>,
    pub link: wire::LinkStats,
    pub recording: Option<record::RecorderSummary>,
    pub live_port: Option<u16>,
    /// What the live server's gate refused or slowed: clients beyond the cap, bad tokens,
    /// oversized frames, frames over the rate.
    pub live: Option<live::gate::LiveStats>,
    /// What the ROS 2 node published and took, where it ran.
    pub ros2: Option<ros2::Ros2Stats>,
    /// Each thread's share of one core while the daemon ran (`vcr-control`, `vcr-link`,
    /// `vcr-sim`, …; the main thread is `vcrd`).
    pub cpu_percent: std::collections::BTreeMap<String, f64>,
    /// How the CPUs were let idle: `shallow` only where the PM QoS request was granted.
    pub cpu_idle: config::CpuIdle,
    /// What the operator's window presented and how fast, where it was open.
    pub display: Option<window::DisplaySummary>,
    /// Each site camera's stream: pictures, bitrate, loss, age; the simulated ones' rendering.
    pub video: Option<Vec<site_view::streams::CameraSummary>>,
    /// The site's world registered from depth: messages, changes, the bricks at the end.
    pub world: Option<site_view::world_in::WorldSummary>,
    /// What the run went without, each with why (`the window: no graphics adapter`).
    pub left_out: Vec<String>,
    /// The scripted task's trips, where the input was one.
    pub task: Option<TaskSummary>,
    /// The simulated machine's link: its telemetry's delay and its radio.
    pub sim_link: Option<SimLinkSummary>,
}

/// The scripted task's trips: each brick error (as the site showed the brick at rest, the
/// last trip's only once it is judged) and task time.
#[derive(Debug, Serialize)]
pub struct TaskSummary {
    pub trips: Vec<control::task::Trip>,
    /// Trips whose brick ended within `tolerance_mm` of its spot.
    pub placed: usize,
    pub tolerance_mm: f64,
}

impl TaskSummary {
    pub(crate) fn of(report: &crate::input::TaskReport) -> Self {
        let crate::input::TaskTrips { trips, tolerance_m } =
            report.lock().map(|t| t.clone()).unwrap_or_default();
        Self {
            placed: trips
                .iter()
                .filter(|t| t.brick_error_m.is_some_and(|e| e <= tolerance_m))
                .count(),
            tolerance_mm: tolerance_m * 1e3,
            trips,
        }
    }
}

/// RMS, p99 and max of the prediction errors, when there are any.
pub(crate) fn error_stats(mut errors: Vec<f64>) -> Option<[f64; 3]> {
    errors.sort_by(f64::total_cmp);
    (!errors.is_empty()).then(|| {
        let (_, p99, max) = percentiles(&errors);
        [rms(&errors), p99, max]
    })
}

/// The simulated machine's link as its flows crossed it.
#[derive(Debug, Serialize)]
pub struct SimLinkSummary {
    /// Each telemetry's one-way delay (ms): p50, p99, max (the machine reads the station's
    /// clock, so it is read directly).
    pub telemetry_delay_ms: Option<[f64; 3]>,
    /// The radio each way, where `[sim.radio]` models one.
    pub radio: Option<RadioSummary>,
    /// What the simulated cameras' rate control did, where it ran: its counts and its
    /// estimate, queue and each camera's aim each 100 ms.
    pub rate_control: Option<site_sensors::RateReport>,
}

/// The radio each way, and its run in stretches of 100 ms.
#[derive(Debug, Serialize)]
pub struct RadioSummary {
    pub from_machine: wire::radio::RadioStats,
    pub to_machine: wire::radio::RadioStats,
    pub timeline: Vec<LinkSample>,
}

/// 100 ms of the run, as the machine's uplink and the operator's side saw them.
#[derive(Debug, Serialize, PartialEq)]
pub struct LinkSample {
    /// Its start, from the run's (s).
    pub t_s: f64,
    /// The uplink's rate then, and what was handed to it (kbit/s).
    pub rate_kbit_s: f64,
    pub offered_kbit_s: f64,
    /// The longest wait in its queue, and the packets it refused.
    pub queue_ms: f64,
    pub dropped: u32,
    /// The longest one-way delay of a telemetry that arrived in it (ms).
    pub telemetry_delay_ms: Option<f64>,
    /// Pictures shown, each camera.
    pub pictures: Vec<u32>,
}

impl SimLinkSummary {
    /// From the telemetry's `(arrival, delay)` (µs), the radio and each camera's shown
    /// pictures' times (µs).
    pub(crate) fn of(
        delays: &[(u64, u32)],
        radio: Option<&wire::radio::RadioLink>,
        shown_us: &[&[u64]],
        until_us: u64,
    ) -> Self {
        let mut sorted: Vec<f64> = delays.iter().map(|(_, d)| f64::from(*d) * 1e-3).collect();
        sorted.sort_by(f64::total_cmp);
        let (p50, p99, max) = percentiles(&sorted);
        Self {
            telemetry_delay_ms: (!sorted.is_empty()).then_some([p50, p99, max]),
            radio: radio.map(|r| RadioSummary::of(r, delays, shown_us, until_us)),
            rate_control: None,
        }
    }
}

impl RadioSummary {
    fn of(
        radio: &wire::radio::RadioLink,
        delays: &[(u64, u32)],
        shown_us: &[&[u64]],
        until_us: u64,
    ) -> Self {
        use wire::radio::TRACE_BIN_US;
        let stats = |r: &wire::radio::SharedRadio| r.lock().map(|r| r.stats()).unwrap_or_default();
        let bins = usize::try_from(until_us / TRACE_BIN_US).unwrap_or(0);
        let mut timeline: Vec<LinkSample> = (0..bins)
            .map(|k| LinkSample {
                t_s: (k as u64 * TRACE_BIN_US) as f64 * 1e-6,
                rate_kbit_s: 0.0,
                offered_kbit_s: 0.0,
                queue_ms: 0.0,
                dropped: 0,
                telemetry_delay_ms: None,
                pictures: vec![0; shown_us.len()],
            })
            .collect();
        if let Ok(r) = radio.from_machine.lock() {
            for (k, s) in timeline.iter_mut().enumerate() {
                s.rate_kbit_s = r.kbit_s_at(k as u64 * TRACE_BIN_US);
                if let Some(b) = r.trace().get(k) {
                    s.offered_kbit_s = f64::from(b.bytes) * 8.0 / (TRACE_BIN_US as f64 * 1e-3);
                    s.queue_ms = f64::from(b.max_queue_ms);
                    s.dropped = b.dropped;
                }
            }
        }
        let bin = |t: u64| usize::try_from(t / TRACE_BIN_US).ok().filter(|k| *k < bins);
        for (at, d) in delays {
            if let Some(s) = bin(*at).map(|k| &mut timeline[k]) {
                let d = f64::from(*d) * 1e-3;
                s.telemetry_delay_ms = Some(s.telemetry_delay_ms.map_or(d, |m| m.max(d)));
            }
        }
        for (c, shown) in shown_us.iter().enumerate() {
            for t in *shown {
                if let Some(s) = bin(*t).map(|k| &mut timeline[k]) {
                    s.pictures[c] += 1;
                }
            }
        }
        Self {
            from_machine: stats(&radio.from_machine),
            to_machine: stats(&radio.to_machine),
            timeline,
        }
    }
}
