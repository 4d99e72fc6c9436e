//! The delay-compensating predictor: a Smith-predictor structure around the nominal hydraulic
//! model.
//!
//! Every telemetry message carries the robot's sample time, its state, and the last command it
//! had applied (sequence number, the daemon's send time echoed, the robot's receive time).
//! From those four times (T1 send, T2 receive, T3 sample, T4 arrival) the [`DelayEstimator`]
//! keeps the round-trip link delay (T4 − T1) − (T3 − T2) and the clock offset
//! ((T2 − T1) + (T3 − T4)) / 2, minimum-delay filtered as NTP does, and from them the delay of
//! each direction.
//!
//! The prediction: take the measured state at T3 (in daemon time), and run the nominal model
//! forward to now through the commands the robot will have been acting on — the last one it
//! reported applying, then each later command from the moment it reaches the robot (send time
//! plus the uplink delay). Between telemetry the model keeps running with the commands as they
//! are sent. When a telemetry re-anchors the model, the jump between the old and the new
//! prediction is kept as an offset that decays with `SMOOTHING_S`, so the display never jumps.

use std::collections::VecDeque;

use kinematics::{ActuatorPositions, MachineJoints, Robot};
use serde::Serialize;
use wire::protocol::Telemetry;

use plant::{Params, Setpoint, State};

/// Model step for the forward runs.
const MODEL_STEP_US: u64 = 2000;
/// Time constant with which a re-anchoring's jump is blended out.
const SMOOTHING_S: f64 = 0.15;
/// Commands kept for re-running the model (8 s at 500 Hz).
const HISTORY: usize = 4096;
/// Samples the delay filter looks back over.
const DELAY_WINDOW: usize = 64;

/// Online estimate of the link delays and the robot's clock offset.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DelayEstimator {
    #[serde(skip)]
    window: VecDeque<(f64, f64)>,
    /// Robot clock minus daemon clock, µs.
    pub offset_us: Option<f64>,
    pub round_trip_us: Option<f64>,
    pub uplink_us: Option<f64>,
    pub downlink_us: Option<f64>,
}

impl DelayEstimator {
    /// One exchange: T1 send (daemon), T2 receive (robot), T3 sample (robot), T4 arrival (daemon).
    pub fn update(&mut self, t1: u64, t2: u64, t3: u64, t4: u64) {
        if t1 == 0 || t2 == 0 || t3 < t2 || t4 < t1 {
            return;
        }
        let (t1, t2, t3, t4) = (t1 as f64, t2 as f64, t3 as f64, t4 as f64);
        let rtt = (t4 - t1) - (t3 - t2);
        if rtt < 0.0 {
            return;
        }
        let offset = ((t2 - t1) + (t3 - t4)) / 2.0;
        if self.window.len() == DELAY_WINDOW {
            self.window.pop_front();
        }
        self.window.push_back((rtt, offset));
        // Offset from the least-delayed sample (least disturbed by queueing); delay as the mean.
        let best = self
            .window
            .iter()
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|s| s.1)
            .unwrap_or(offset);
        let mean_rtt = self.window.iter().map(|s| s.0).sum::<f64>() / self.window.len() as f64;
        self.offset_us = Some(best);
        self.round_trip_us = Some(mean_rtt);
        // With the offset known, each direction follows; clamp against a poor early offset.
        let up = ((t2 - t1) - best).clamp(0.0, rtt);
        let alpha = 0.1;
        let ewma = |old: Option<f64>, new: f64| Some(old.map_or(new, |o| o + alpha * (new - o)));
        self.uplink_us = ewma(self.uplink_us, up);
        self.downlink_us = ewma(self.downlink_us, rtt - up);
    }
}

/// A command as the predictor remembers it.
#[derive(Clone, Copy, Debug)]
struct Sent {
    seq: u32,
    send_us: u64,
    setpoint: Setpoint,
}

/// The predictor of the real machine's present state.
#[derive(Debug)]
pub struct Predictor {
    robot: Robot,
    params: Params,
    history: VecDeque<Sent>,
    pub delays: DelayEstimator,
    /// Used until the link has been measured.
    nominal_uplink_us: u64,
    model: State,
    model_us: u64,
    /// Sequence of the command the robot last reported applying.
    applied_seq: Option<u32>,
    /// Blended-out jump: strokes (4) and swing.
    offset: [f64; 5],
    payload_kg: f64,
    anchored: bool,
}

impl Predictor {
    pub fn new(robot: Robot, params: Params, start: State, nominal_uplink_us: u64) -> Self {
        Self {
            robot,
            params,
            history: VecDeque::with_capacity(HISTORY),
            delays: DelayEstimator::default(),
            nominal_uplink_us,
            model: start,
            model_us: 0,
            applied_seq: None,
            offset: [0.0; 5],
            payload_kg: 0.0,
            anchored: false,
        }
    }

    fn uplink_us(&self) -> u64 {
        self.delays
            .uplink_us
            .map_or(self.nominal_uplink_us, |u| u as u64)
    }

    /// Remembers a command as it is sent.
    pub fn on_command_sent(&mut self, seq: u32, send_us: u64, setpoint: Setpoint) {
        if self.history.len() == HISTORY {
            self.history.pop_front();
        }
        self.history.push_back(Sent {
            seq,
            send_us,
            setpoint,
        });
    }

    /// Steps the model from `from_us` to `to_us` under the setpoints the robot acts on then:
    /// at each step, the newest command that has reached it, or the one it reported applying
    /// if that is newer. Commands are kept in the order they were sent, so one forward pass
    /// finds them all.
    fn run_model(&self, state: &mut State, from_us: u64, to_us: u64) {
        let up = self.uplink_us();
        let applied = self
            .applied_seq
            .and_then(|a| self.history.iter().rposition(|s| s.seq == a));
        // One past the newest command that has reached the robot by `t`.
        let mut arrived = self.history.partition_point(|s| s.send_us + up <= from_us);
        let mut t = from_us;
        let loads = self
            .joints_of(state)
            .map(|m| plant::gravity_loads_n(&self.robot, &self.params, &m, self.payload_kg))
            .unwrap_or([0.0; 4]);
        while t < to_us {
            let dt_us = MODEL_STEP_US.min(to_us - t);
            t += dt_us;
            while self
                .history
                .get(arrived)
                .is_some_and(|s| s.send_us + up <= t)
            {
                arrived += 1;
            }
            let active = match (arrived.checked_sub(1), applied) {
                (Some(a), Some(b)) => Some(a.max(b)),
                (a, b) => a.or(b),
            };
            let sp = active.map_or(
                Setpoint {
                    enabled: false,
                    ..Setpoint::default()
                },
                |k| self.history[k].setpoint,
            );
            plant::step(&self.params, state, &sp, &loads, dt_us as f64 * 1e-6);
        }
    }

    fn joints_of(&self, s: &State) -> Option<MachineJoints> {
        self.robot
            .joints_from_actuators(&ActuatorPositions {
                swing_rad: s.swing_rad,
                strokes_m: core::array::from_fn(|k| s.axes[k].stroke_m),
            })
            .ok()
    }

    /// Forgets the link delay and clock offset measured so far (the robot restarted or its
    /// clock stepped: samples from before say nothing about after).
    pub fn restart_delays(&mut self) {
        self.delays = DelayEstimator::default();
        self.applied_seq = None;
    }

    /// Re-anchors the model on a telemetry message that arrived at daemon time `now`.
    pub fn on_telemetry(&mut self, now: u64, t: &Telemetry) {
        self.delays.update(
            t.last_command_send_time_us,
            t.last_command_receive_time_us,
            t.robot_time_us,
            now,
        );
        if t.last_command_seq > 0 {
            self.applied_seq = Some(t.last_command_seq);
        }
        let sample_us = match self.delays.offset_us {
            Some(offset) => (t.robot_time_us as f64 - offset).max(0.0) as u64,
            // Unmeasured link: assume the sample left just now less the nominal delay.
            None => now.saturating_sub(self.nominal_uplink_us),
        }
        .min(now);
        let mut anchored = plant::convert::state_from_telemetry(t, &self.params);
        self.run_model(&mut anchored, sample_us, now);
        // Bring the old prediction to now as well, and keep the difference as the offset.
        self.advance(now);
        if self.anchored {
            let old = self.model;
            for k in 0..4 {
                self.offset[k] += old.axes[k].stroke_m - anchored.axes[k].stroke_m;
            }
            self.offset[4] += old.swing_rad - anchored.swing_rad;
        }
        self.anchored = true;
        self.model = anchored;
        self.model_us = now;
    }

    /// Runs the model on to `now` and lets the offset decay.
    pub fn advance(&mut self, now: u64) {
        if now <= self.model_us {
            return;
        }
        let dt = (now - self.model_us) as f64 * 1e-6;
        let mut m = self.model;
        self.run_model(&mut m, self.model_us, now);
        self.model = m;
        self.model_us = now;
        let decay = (-dt / SMOOTHING_S).exp();
        for o in &mut self.offset {
            *o *= decay;
        }
    }

    /// The predicted present state of the real machine (with the blend offset).
    pub fn predicted(&self) -> State {
        let mut s = self.model;
        for k in 0..4 {
            s.axes[k].stroke_m =
                (s.axes[k].stroke_m + self.offset[k]).clamp(0.0, self.params.axes[k].stroke_m);
        }
        s.swing_rad += self.offset[4];
        s
    }

    pub fn predicted_joints(&self) -> Option<MachineJoints> {
        self.joints_of(&self.predicted())
    }

    pub fn is_anchored(&self) -> bool {
        self.anchored
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delay_estimator_recovers_asymmetric_delays_and_offset() {
        let mut d = DelayEstimator::default();
        // Robot clock 5 s ahead; uplink 120 ms, downlink 80 ms, robot holds 7 ms.
        for k in 0..50u64 {
            let t1 = 1_000_000 + k * 10_000;
            let t2 = t1 + 120_000 + 5_000_000;
            let t3 = t2 + 7_000;
            let t4 = t3 - 5_000_000 + 80_000;
            d.update(t1, t2, t3, t4);
        }
        assert!((d.round_trip_us.unwrap() - 200_000.0).abs() < 1.0);
        // A symmetric-exchange offset absorbs half the asymmetry: NTP's known limit.
        let offset = d.offset_us.unwrap();
        assert!((offset - (5_000_000.0 + 20_000.0)).abs() < 1.0, "{offset}");
        assert!((d.uplink_us.unwrap() + d.downlink_us.unwrap() - 200_000.0).abs() < 1.0);
    }
}
