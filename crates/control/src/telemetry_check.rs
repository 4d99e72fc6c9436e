//! The plausibility check every telemetry sample passes before it is taken as the machine's
//! state: a stream that freezes (the same values under an advancing sequence: a hung sensor
//! task), runs backwards in time, or jumps faster than the machine can move is alarmed and
//! never fed to the predictor. A robot that restarts (its sequence starts again) or whose clock
//! steps is told apart, so that the delay estimator starts afresh instead of averaging across
//! the step.

use kinematics::MachineJoints;
use serde::Serialize;
use wire::protocol::Telemetry;

/// A sequence this far below the last one is a restarted robot, not a reordered datagram.
const RESTART_SEQ_GAP: u32 = 1000;
/// The robot's clock and ours disagreeing about the time between two samples by more than this
/// is a step of the robot's clock (no link delay changes that fast).
const CLOCK_STEP_US: i64 = 1_000_000;
/// Joint travel between two samples beyond this many times the commanded rate limit (plus the
/// noise allowance) is a jump, not motion.
const JUMP_RATE_FACTOR: f64 = 4.0;
const JUMP_ALLOWANCE_RAD: f64 = 0.02;
/// Consecutive good samples that end a fault.
const CLEAR_AFTER: u32 = 20;

/// What was wrong with the stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TelemetryFault {
    /// The same values for longer than the freeze time while the sequence advanced.
    Frozen,
    /// The robot's time went backwards while its sequence advanced.
    Backwards,
    /// A joint moved between two samples faster than the machine can.
    Jump,
    /// The robot's clock stepped (its time and ours disagree by more than a second).
    ClockStep,
    /// The robot started again (its sequence restarted): held until its stream is steady.
    Restarted,
    /// The values describe no pose of the machine (a stroke outside its cylinder).
    Implausible,
}

impl TelemetryFault {
    pub fn describe(self) -> &'static str {
        match self {
            Self::Frozen => "telemetry frozen: the same values under an advancing sequence",
            Self::Backwards => "telemetry ran backwards in time",
            Self::Jump => "telemetry jumped faster than the machine can move",
            Self::ClockStep => "the robot's clock stepped; link delay estimate restarted",
            Self::Restarted => "the robot restarted; link delay estimate restarted",
            Self::Implausible => "telemetry describes no pose of the machine",
        }
    }
}

/// What to do with one sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Take it as the machine's state.
    Take,
    /// A duplicate or a late, reordered datagram: drop it, nothing is wrong.
    Stale,
    /// The robot started again: start the delay estimate afresh, then take it.
    Restarted,
    /// Reject it; the stream is at fault (`restart_delays` for a clock step).
    Fault(TelemetryFault),
}

/// Counts of what the check found, for the summary and the recording.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct TelemetryCheckStats {
    pub stale: u64,
    /// Sequence numbers passed over between samples taken in order: lost on the link, or
    /// come too late to be used (then also counted `stale`).
    pub skipped: u64,
    pub restarts: u64,
    pub frozen: u64,
    pub backwards: u64,
    pub jumps: u64,
    pub clock_steps: u64,
    pub implausible: u64,
}

#[derive(Clone, Copy, Debug)]
struct Sample {
    seq: u32,
    robot_us: u64,
    arrival_us: u64,
    joints: Option<MachineJoints>,
    /// The raw measured values, compared bit for bit.
    values: [u32; 18],
}

fn values(t: &Telemetry) -> [u32; 18] {
    let mut v = [0u32; 18];
    v[0] = t.swing_rad.to_bits();
    v[1] = t.swing_rate_rad_s.to_bits();
    for (k, c) in t.cylinders.iter().enumerate() {
        v[2 + 4 * k] = c.stroke_m.to_bits();
        v[3 + 4 * k] = c.speed_m_s.to_bits();
        v[4 + 4 * k] = c.pressure_a_pa.to_bits();
        v[5 + 4 * k] = c.pressure_b_pa.to_bits();
    }
    v
}

/// The check's state between samples.
#[derive(Clone, Debug)]
pub struct TelemetryCheck {
    /// How long identical values may repeat before the stream counts as frozen (0: never).
    freeze_us: u64,
    /// Per joint, the rate limit the jump test scales.
    max_rate_rad_s: [f64; 5],
    last: Option<Sample>,
    /// When the values last changed (arrival time).
    changed_us: u64,
    fault: Option<TelemetryFault>,
    good_run: u32,
    pub stats: TelemetryCheckStats,
}

impl TelemetryCheck {
    pub fn new(freeze_s: f64, max_rate_rad_s: [f64; 5]) -> Self {
        Self {
            freeze_us: (freeze_s.max(0.0) * 1e6) as u64,
            max_rate_rad_s,
            last: None,
            changed_us: 0,
            fault: None,
            good_run: 0,
            stats: TelemetryCheckStats::default(),
        }
    }

    /// The fault in force: set by a bad sample, cleared by [`CLEAR_AFTER`] good ones.
    pub fn fault(&self) -> Option<TelemetryFault> {
        self.fault
    }

    /// Judges the sample `t` that arrived at daemon time `now_us`, whose joints are `joints`.
    pub fn judge(&mut self, now_us: u64, t: &Telemetry, joints: Option<MachineJoints>) -> Verdict {
        let sample = Sample {
            seq: t.seq,
            robot_us: t.robot_time_us,
            arrival_us: now_us,
            joints,
            values: values(t),
        };
        let verdict = self.classify(&sample);
        if let (Some(last), Verdict::Take | Verdict::Fault(_)) = (self.last, verdict) {
            // Past `classify`, a sample that is neither stale nor a restart comes after the last.
            self.stats.skipped += u64::from(sample.seq.wrapping_sub(last.seq).saturating_sub(1));
        }
        match verdict {
            Verdict::Stale => {
                self.stats.stale += 1;
                return verdict;
            }
            Verdict::Restarted => {
                self.stats.restarts += 1;
                self.changed_us = now_us;
                // The machine was lost and is back: held until the stream proves steady.
                self.fault = Some(TelemetryFault::Restarted);
                self.good_run = 0;
            }
            Verdict::Take => {
                self.good_run += 1;
                if self.good_run >= CLEAR_AFTER {
                    self.fault = None;
                }
            }
            Verdict::Fault(f) => {
                let counter = match f {
                    TelemetryFault::Frozen => &mut self.stats.frozen,
                    TelemetryFault::Backwards => &mut self.stats.backwards,
                    TelemetryFault::Jump => &mut self.stats.jumps,
                    TelemetryFault::ClockStep => &mut self.stats.clock_steps,
                    TelemetryFault::Implausible => &mut self.stats.implausible,
                    // Verdict::Restarted, never a fault verdict.
                    TelemetryFault::Restarted => &mut self.stats.restarts,
                };
                *counter += 1;
                self.fault = Some(f);
                self.good_run = 0;
            }
        }
        // A frozen sample keeps the old "changed" time; every other sample moves the baseline.
        if self.last.is_none_or(|l| l.values != sample.values) {
            self.changed_us = now_us;
        }
        self.last = Some(sample);
        match (verdict, self.fault) {
            // Good, but the stream has not yet shown itself steady again.
            (Verdict::Take, Some(f)) => Verdict::Fault(f),
            _ => verdict,
        }
    }

    fn classify(&self, s: &Sample) -> Verdict {
        let Some(last) = self.last else {
            return match s.joints {
                Some(_) => Verdict::Take,
                None => Verdict::Fault(TelemetryFault::Implausible),
            };
        };
        if s.seq.wrapping_add(RESTART_SEQ_GAP) < last.seq {
            return Verdict::Restarted;
        }
        if s.seq <= last.seq {
            return Verdict::Stale;
        }
        let robot_dt = s.robot_us as i64 - last.robot_us as i64;
        let arrival_dt = s.arrival_us as i64 - last.arrival_us as i64;
        if (robot_dt - arrival_dt).abs() > CLOCK_STEP_US {
            return Verdict::Fault(TelemetryFault::ClockStep);
        }
        if robot_dt <= 0 {
            return Verdict::Fault(TelemetryFault::Backwards);
        }
        let Some(q) = s.joints else {
            return Verdict::Fault(TelemetryFault::Implausible);
        };
        if let Some(p) = last.joints {
            let dt_s = robot_dt as f64 * 1e-6;
            let (a, b) = (q.to_array(), p.to_array());
            let jumped = (0..5).any(|k| {
                (a[k] - b[k]).abs()
                    > JUMP_RATE_FACTOR * self.max_rate_rad_s[k] * dt_s + JUMP_ALLOWANCE_RAD
            });
            if jumped {
                return Verdict::Fault(TelemetryFault::Jump);
            }
        }
        if self.freeze_us > 0
            && s.values == last.values
            && s.arrival_us.saturating_sub(self.changed_us) >= self.freeze_us
        {
            return Verdict::Fault(TelemetryFault::Frozen);
        }
        Verdict::Take
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinematics::Robot;
    use plant::Params;
    use plant::convert::telemetry_joints;
    use rand::SeedableRng as _;
    use robot_sim::SimRobot;

    /// A stream from the simulated robot moving its swing, sampled every 10 ms.
    fn stream(n: usize) -> (Robot, Vec<Telemetry>) {
        let robot = Robot::builtin().unwrap();
        let mut sim = SimRobot::new(robot.clone(), Params::nominal(&robot), 200_000);
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut out = Vec::new();
        let start = *sim.state();
        let mut t = 0;
        for i in 0..n {
            for _ in 0..10 {
                t += 1000;
                sim.step(t);
            }
            let c = plant::convert::command_for(
                i as u32 + 1,
                t,
                &plant::Setpoint {
                    enabled: true,
                    swing_rad: start.swing_rad + 0.3,
                    strokes_m: core::array::from_fn(|k| start.axes[k].stroke_m),
                    ..plant::Setpoint::default()
                },
            );
            sim.on_message(wire::Message::Command(c), t);
            out.push(sim.telemetry(t, &mut rng));
        }
        (robot, out)
    }

    fn check() -> TelemetryCheck {
        TelemetryCheck::new(0.5, [0.5, 0.25, 0.35, 0.6, 1.0])
    }

    fn feed(c: &mut TelemetryCheck, robot: &Robot, t: &Telemetry, arrival: u64) -> Verdict {
        c.judge(arrival, t, telemetry_joints(robot, t))
    }

    #[test]
    fn a_live_stream_passes_with_duplicates_and_reordering_dropped() {
        let (robot, s) = stream(200);
        let mut c = check();
        for (i, t) in s.iter().enumerate() {
            let arrival = t.robot_time_us + 250_000;
            assert_eq!(
                feed(&mut c, &robot, t, arrival),
                Verdict::Take,
                "sample {i}"
            );
            // The link delivers each twice, and an old one late.
            assert_eq!(feed(&mut c, &robot, t, arrival + 10), Verdict::Stale);
            if i > 2 {
                assert_eq!(
                    feed(&mut c, &robot, &s[i - 2], arrival + 20),
                    Verdict::Stale
                );
            }
        }
        assert_eq!(c.fault(), None);
        assert_eq!(c.stats.skipped, 0, "duplicates and late ones skip nothing");
        // Three samples lost on the link: passed over, then one of them comes late.
        let mut late = s[199];
        late.seq += 2;
        let mut next = s[199];
        next.seq += 4;
        next.robot_time_us += 40_000;
        feed(&mut c, &robot, &next, next.robot_time_us + 250_000);
        assert_eq!(c.stats.skipped, 3);
        assert_eq!(
            feed(&mut c, &robot, &late, next.robot_time_us + 250_010),
            Verdict::Stale
        );
        assert_eq!(c.stats.skipped, 3);
    }

    #[test]
    fn frozen_backwards_and_jumping_streams_are_faults_until_steady_again() {
        let (robot, s) = stream(300);
        let mut c = check();
        for t in &s[..50] {
            feed(&mut c, &robot, t, t.robot_time_us);
        }
        // Frozen: the values of sample 49 under advancing sequence and time.
        let mut verdicts = Vec::new();
        for k in 1..=80u64 {
            let mut t = s[49];
            t.seq += k as u32;
            t.robot_time_us += k * 10_000;
            verdicts.push(feed(&mut c, &robot, &t, t.robot_time_us));
        }
        assert!(
            verdicts[..40].iter().all(|v| *v == Verdict::Take),
            "{verdicts:?}"
        );
        assert!(
            verdicts[60..]
                .iter()
                .all(|v| *v == Verdict::Fault(TelemetryFault::Frozen))
        );
        // Live again: held for CLEAR_AFTER samples, then taken.
        let resume = |i: usize| {
            let mut t = s[i];
            t.seq += 80;
            t.robot_time_us += 800_000;
            t
        };
        let mut held = 0;
        for i in 50..100 {
            let t = resume(i);
            if feed(&mut c, &robot, &t, t.robot_time_us) != Verdict::Take {
                held += 1;
            }
        }
        assert_eq!(held, CLEAR_AFTER - 1, "held until steady");
        // Backwards: time goes back 50 ms under an advancing sequence.
        let mut t = resume(100);
        t.robot_time_us -= 60_000;
        let arrival = resume(99).robot_time_us + 10_000;
        assert_eq!(
            c.judge(arrival, &t, telemetry_joints(&robot, &t)),
            Verdict::Fault(TelemetryFault::Backwards)
        );
        // A jump: the swing 0.5 rad away 10 ms later.
        let mut t = resume(101);
        t.swing_rad += 0.5;
        assert_eq!(
            feed(&mut c, &robot, &t, t.robot_time_us),
            Verdict::Fault(TelemetryFault::Jump)
        );
        assert!(c.stats.frozen > 0 && c.stats.backwards == 1 && c.stats.jumps == 1);
    }

    #[test]
    fn a_restart_and_a_clock_step_are_told_apart_from_faults() {
        let (robot, s) = stream(2000);
        let mut c = check();
        for t in &s[..1500] {
            feed(&mut c, &robot, t, t.robot_time_us + 5_000_000);
        }
        // The robot's clock steps back by 10 s, its sequence going on.
        let mut t = s[1500];
        t.robot_time_us -= 10_000_000;
        assert_eq!(
            feed(&mut c, &robot, &t, s[1500].robot_time_us + 5_000_000),
            Verdict::Fault(TelemetryFault::ClockStep)
        );
        // A restarted robot: sequence and clock from the start again.
        let t = s[3];
        assert_eq!(feed(&mut c, &robot, &t, 99_000_000), Verdict::Restarted);
        assert_eq!(c.stats.restarts, 1);
    }
}
