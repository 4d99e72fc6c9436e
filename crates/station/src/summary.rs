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
