//! The daemon under a service manager (systemd's `Type=notify`): `READY=1` once the link is up
//! and telemetry arrives, the status line as `STATUS=`, `WATCHDOG=1` only for a status that
//! shows the control loop ticking, and `STOPPING=1` once the machine is brought to a stop.
//!
//! The pings ride on the control thread's own status reports (the main thread sends one for
//! each report that shows new ticks), so a stuck control loop stops them and the manager
//! restarts the daemon; no thread pings on its own.

use std::time::Duration;

use sd_notify::NotifyState;

/// What one status report from the control loop asks of the service manager.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Notice {
    /// The first report with the link up and telemetry flowing.
    pub ready: bool,
    /// The loop ticked since the last report.
    pub watchdog: bool,
}

/// Decides the notices from the control loop's reports: pure, so that each rule is tested
/// without a service manager.
#[derive(Clone, Copy, Debug, Default)]
pub struct ServiceHealth {
    ready: bool,
    last_ticks: Option<u64>,
}

impl ServiceHealth {
    /// Whether a report has shown the link up with telemetry (it stays so).
    pub fn ready(&self) -> bool {
        self.ready
    }

    /// A report at `ticks` ticks, with telemetry received so far and the link alarm.
    pub fn on_report(&mut self, ticks: u64, telemetry: u64, link_alarm: bool) -> Notice {
        let ready = !self.ready && telemetry > 0 && !link_alarm;
        self.ready |= ready;
        let watchdog = self.last_ticks.is_none_or(|last| ticks > last);
        self.last_ticks = Some(ticks);
        Notice { ready, watchdog }
    }
}

/// The daemon's side of the notification protocol; silent where no manager listens.
#[derive(Debug)]
pub struct Service {
    listening: bool,
    health: ServiceHealth,
}

impl Service {
    /// Listens where `NOTIFY_SOCKET` names a socket; `status_interval_s` is checked against the
    /// manager's watchdog, which must hear from the loop more often than it expires.
    pub fn from_env(status_interval_s: f64) -> Self {
        let listening = std::env::var_os("NOTIFY_SOCKET").is_some();
        if let Some(w) = sd_notify::watchdog_enabled()
            && Duration::from_secs_f64(status_interval_s * 2.0) > w
        {
            tracing::warn!(
                watchdog_s = w.as_secs_f64(),
                status_interval_s,
                "the service's WatchdogSec is shorter than two status intervals: it may \
                 restart a healthy daemon"
            );
        }
        Self {
            listening,
            health: ServiceHealth::default(),
        }
    }

    /// A status report from the control loop, with its line.
    pub fn on_report(&mut self, ticks: u64, telemetry: u64, link_alarm: bool, line: &str) {
        let n = self.health.on_report(ticks, telemetry, link_alarm);
        if !self.listening {
            return;
        }
        let mut states = vec![NotifyState::Status(line)];
        if n.ready {
            states.push(NotifyState::Ready);
        }
        if n.watchdog {
            states.push(NotifyState::Watchdog);
        }
        self.send(&states);
    }

    /// Whether the daemon has been ready (link up, telemetry arriving), as the manager heard.
    pub fn ready(&self) -> bool {
        self.health.ready()
    }

    /// The machine is stopped and the daemon is closing down.
    pub fn stopping(&self) {
        if self.listening {
            self.send(&[
                NotifyState::Stopping,
                NotifyState::Status("stopping: the machine is held"),
            ]);
        }
    }

    fn send(&self, states: &[NotifyState<'_>]) {
        if let Err(e) = sd_notify::notify(states) {
            tracing::warn!(error = %e, "the service manager's socket refused a notification");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ready_once_with_telemetry_and_the_link_up_and_pings_only_while_the_loop_ticks() {
        let mut h = ServiceHealth::default();
        // The link is not up yet: alive, not ready.
        assert_eq!(
            h.on_report(500, 0, true),
            Notice {
                ready: false,
                watchdog: true
            }
        );
        assert!(
            !h.on_report(1000, 3, true).ready,
            "telemetry with the link alarm"
        );
        assert!(h.on_report(1500, 9, false).ready);
        assert!(!h.on_report(2000, 20, false).ready, "said once");
        // A report whose tick count has not moved: the loop is stuck, no ping.
        assert!(!h.on_report(2000, 20, false).watchdog);
        assert!(h.on_report(2500, 30, false).watchdog);
    }
}
