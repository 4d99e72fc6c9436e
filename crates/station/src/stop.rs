//! Stopping the station: the machine brought to a stop, then every thread joined and every
//! output closed, into the run's summary.

use std::sync::atomic::Ordering;
use std::time::Duration;

use control::stats::percentiles;
use wire::Clock as _;

use crate::outputs;
use crate::start::Running;
use crate::summary::{PredictorSummary, RunSummary, error_stats};
use crate::watch::{Watched, output_counters};

/// Stops the simulated machine; its link as its flows crossed it.
fn sim_link(
    thread: crate::sim::SimThread,
    (delays, rate): (
        Option<crate::link::TelemetryDelays>,
        Option<site_sensors::RateReport>,
    ),
    video: Option<&[site_view::streams::CameraSummary]>,
    clock: &wire::MonotonicClock,
) -> crate::summary::SimLinkSummary {
    let now_us = clock.now_us();
    let shown: Vec<&[u64]> = video
        .unwrap_or_default()
        .iter()
        .map(|c| c.shown_us.as_slice())
        .collect();
    let delays = delays.map(|d| d.taken()).unwrap_or_default();
    let mut summary = crate::summary::SimLinkSummary::of(&delays, thread.radio(), &shown, now_us);
    summary.rate_control = rate;
    thread.stop();
    summary
}

impl crate::start::LinkReadings {
    /// From the operator's input to the command on the wire: p50, p99, max (µs).
    fn input_to_wire_us(&self) -> [f64; 3] {
        let wire = self
            .wire_latency
            .lock()
            .map(|s| s.sorted())
            .unwrap_or_default();
        let (w50, w99, wmax) = percentiles(&wire);
        [w50, w99, wmax]
    }
}

impl Running {
    /// Brings the machine to a stop, then closes everything: the window first, so that its
    /// last frame shows the run as it ended; the recording is finished before a failed
    /// screenshot is reported.
    pub(crate) fn stop(
        self,
        watched: Watched,
        cpu_percent: std::collections::BTreeMap<String, f64>,
    ) -> crate::Result<RunSummary> {
        let Running {
            config,
            clock,
            outputs,
            record,
            window,
            sim,
            video,
            world,
            quit,
            link_thread,
            input_thread,
            control_thread,
            readings,
            metrics,
            service,
            cpu_idle,
            left_out,
            task,
            ..
        } = self;
        let display = window.map(window::Window::stop).transpose();
        crate::rt::restore_autogroup();
        quit.store(true, Ordering::SeqCst);
        let looped = control_thread.join().unwrap_or_default();
        service.stopping();
        let _ = input_thread.join();
        let (sent, link_stats) = link_thread.join().unwrap_or_default();
        let input_to_wire_us = readings.input_to_wire_us();
        let (video, rate) = video.map(site_view::streams::SiteVideo::stop).unzip();
        let world = world.map(site_view::world_in::SiteWorld::stop);
        let sim_link = sim.map(|(t, _)| {
            sim_link(
                t,
                (readings.telemetry_delays, rate.flatten()),
                video.as_deref(),
                &clock,
            )
        });
        let telemetry_received = readings.telemetry_count.load(Ordering::Relaxed);
        let (metrics_server, mut feed) = metrics.unzip();
        if let Some(f) = feed.as_mut() {
            f.finished(
                looped.ticks,
                telemetry_received,
                sent,
                looped.commands_dropped,
                output_counters(&record, &outputs),
            );
        }
        drop(record);
        let outputs::Finished {
            recording,
            live,
            ros2,
        } = outputs.finish();
        if let Some(m) = metrics_server {
            m.finish(Duration::from_secs_f64(config.metrics.final_scrape_s));
        }
        let display =
            display.map_err(|e| crate::StationError::refused(format!("the window: {e}")))?;
        Ok(RunSummary {
            duration_s: clock.now_us() as f64 * 1e-6,
            rate_hz: config.control.rate_hz,
            ticks: looped.ticks,
            tick_lateness_us: looped.lateness_us,
            input_to_wire_us,
            commands_sent: sent,
            commands_dropped: looped.commands_dropped,
            bad_inputs: looped.bad_inputs,
            telemetry_check: looped.telemetry_check,
            telemetry_received,
            prediction_error_mm: error_stats(watched.errors),
            predictor: watched.last.map(|s| PredictorSummary {
                adaptive: s.adaptive,
                uncertainty_mm: s.uncertainty_mm,
                estimates: s.estimates,
            }),
            robot_lost: watched.robot_lost,
            link: link_stats,
            recording,
            live_port: live.map(|(p, _)| p),
            live: live.map(|(_, s)| s),
            ros2,
            cpu_percent,
            cpu_idle,
            display,
            video,
            world,
            left_out,
            task: task.map(|t| crate::summary::TaskSummary::of(&t)),
            sim_link,
        })
    }
}
