//! `vcrd eval-predictor`: scripted motions against the simulated robot through a slow, lossy,
//! jittery link and a machine 15 % off its model, at several one-way delays; the fingertip
//! error of the prediction against the simulator's ground truth at the same instant, beside
//! the error of showing the latest telemetry. Runs in-process on simulated time: deterministic.

use kinematics::{MachineJoints, Robot};
use nalgebra::Vector3;
use rand::{Rng as _, SeedableRng as _};
use serde::Serialize;
use wire::conditioner::{DelayLine, Impairment};
use wire::protocol::Message;

use control::operator::scripted_rates;
use control::predictor::Predictor;
use control::stats::{percentiles, rms};
use plant::convert::{command_for, setpoint_for, telemetry_joints};
use plant::{Params, PlantKind};
use robot_sim::{STEP_US, SimRobot};

/// Seconds of motion before the errors count: the identification's time to converge.
pub const CONVERGE_S: f64 = 30.0;

/// What `run` evaluates: each one-way delay for `duration_s` of scripted motion.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// A JSON array instead of a table.
    pub json: bool,
    pub duration_s: f64,
    pub delays_ms: Vec<f64>,
    pub loss: f64,
    /// Losses in bursts of this mean length (`loss` the long-run share); 0: one by one.
    pub loss_burst_ms: f64,
    pub mismatch: f64,
    pub seed: u64,
    /// The machine behind the link.
    pub plant: PlantKind,
    /// The robot's clock offset is known (synchronized clocks) instead of estimated.
    pub synchronized_clocks: bool,
}

/// One condition's result.
#[derive(Debug, Serialize)]
pub struct Condition {
    pub plant: PlantKind,
    /// Whether the predictor identified the machine online, or kept its nominal model.
    pub adaptive: bool,
    /// `estimated` (from the exchanges, NTP-style) or `synchronized` (known).
    pub clock: &'static str,
    pub one_way_delay_ms: f64,
    pub jitter_ms: f64,
    pub loss: f64,
    pub mismatch: f64,
    pub predicted_rms_mm: f64,
    pub predicted_p99_mm: f64,
    pub predicted_max_mm: f64,
    /// The predictor's own estimate of its error (RMS over the run of its running RMS
    /// against the telemetry), to set beside `predicted_rms_mm`.
    pub uncertainty_mm: f64,
    pub delayed_rms_mm: f64,
    pub delayed_p99_mm: f64,
    pub delayed_max_mm: f64,
    pub samples: usize,
}

fn tip(robot: &Robot, m: &MachineJoints) -> Vector3<f64> {
    robot.base_from_upper_tip(m).translation.vector
}

fn stats(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let (_, p99, max) = percentiles(&v);
    (rms(&v), p99, max)
}

/// What every condition of one evaluation shares.
#[derive(Clone, Copy, Debug)]
pub struct Setup {
    pub plant: PlantKind,
    pub adaptive: bool,
    pub synchronized_clocks: bool,
    pub loss: f64,
    pub loss_burst_ms: f64,
    pub mismatch: f64,
    pub duration_s: f64,
    pub seed: u64,
}

/// The robot's clock runs from another origin than the daemon's.
const ROBOT_CLOCK_OFFSET_US: u64 = 3_217_000;

/// The daemon's side (scripted commands, the predictor) and the robot's (the simulated
/// machine) of one condition, with the link between them, stepped on one simulated clock.
struct Lockstep<'a> {
    robot: &'a Robot,
    uplink: DelayLine,
    downlink: DelayLine,
    sim: SimRobot,
    predictor: Predictor,
    rng: rand::rngs::StdRng,
    /// The joints last commanded.
    q: MachineJoints,
    /// The joints of the latest telemetry.
    latest: Option<MachineJoints>,
    seq: u32,
    next_telemetry_us: u64,
}

/// The fingertip errors collected after the warm-up, mm.
#[derive(Default)]
struct Errors {
    predicted: Vec<f64>,
    delayed: Vec<f64>,
    uncertainty: Vec<f64>,
}

impl<'a> Lockstep<'a> {
    fn new(robot: &'a Robot, c: &Setup, imp: Impairment) -> Self {
        let uplink = DelayLine::new(imp, c.seed, 1 << 16);
        let downlink = DelayLine::new(imp, c.seed ^ 0xabcdef, 1 << 16);
        let nominal = Params::nominal(robot);
        let mut rng = rand::rngs::StdRng::seed_from_u64(c.seed);
        let real = nominal.perturbed(c.mismatch, || rng.random::<f64>());
        let sim = SimRobot::with_plant(robot.clone(), real, c.plant, 200_000);
        let mut predictor = Predictor::new(
            robot.clone(),
            nominal,
            *sim.state(),
            (imp.delay_ms * 1000.0) as u64,
        );
        predictor.adaptive = c.adaptive;
        if c.synchronized_clocks {
            predictor.delays.known_offset_us = Some(ROBOT_CLOCK_OFFSET_US as f64);
        }
        Self {
            q: sim.joints().unwrap_or_default(),
            robot,
            uplink,
            downlink,
            sim,
            predictor,
            rng,
            latest: None,
            seq: 0,
            next_telemetry_us: 0,
        }
    }

    /// The daemon at 500 Hz: the scripted rates kept well inside the working range, the
    /// command sent and the prediction advanced.
    fn command(&mut self, t: u64) {
        let lim = *self.robot.limits();
        let r = scripted_rates(t as f64 * 1e-6);
        let mut next = self.q.to_array();
        for k in 0..5 {
            let v = next[k] + r[k] * 0.002;
            let (lo, hi) = (lim[k].lower + 0.05, lim[k].upper - 0.05);
            next[k] = v.clamp(lo, hi);
        }
        let nq = MachineJoints::from_array(next);
        let rates = MachineJoints::from_array(core::array::from_fn(|k| {
            (next[k] - self.q.to_array()[k]) / 0.002
        }));
        if let Some(sp) = setpoint_for(self.robot, &nq, &rates) {
            self.q = nq;
            self.seq += 1;
            let c = command_for(self.seq, t, &sp);
            self.uplink.push(t, Message::Command(c));
            self.predictor.on_command_sent(self.seq, t, sp);
        }
        self.predictor.advance(t);
    }

    /// The predicted and the latest telemetry's fingertip against the truth, now.
    fn score(&self, errors: &mut Errors) {
        let (robot, predictor) = (self.robot, &self.predictor);
        if !predictor.is_anchored() {
            return;
        }
        let (Some(truth), Some(pred)) = (self.sim.tip_m(), predictor.predicted_joints()) else {
            return;
        };
        errors
            .predicted
            .push((tip(robot, &pred) - truth).norm() * 1e3);
        errors
            .uncertainty
            .extend(predictor.uncertainty_m().map(|u| u * 1e3));
        if let Some(m) = self.latest {
            errors.delayed.push((tip(robot, &m) - truth).norm() * 1e3);
        }
    }

    /// The robot: commands in, physics, telemetry out at 100 Hz; then the daemon takes the
    /// telemetry that has arrived.
    fn robot_and_telemetry(&mut self, t: u64) {
        let robot_t = t + ROBOT_CLOCK_OFFSET_US;
        while let Some(m) = self.uplink.pop_due(t) {
            self.sim.on_message(m, robot_t);
        }
        self.sim.step(robot_t);
        if t >= self.next_telemetry_us {
            self.next_telemetry_us += 10_000;
            let tel = self.sim.telemetry(robot_t, &mut self.rng);
            self.downlink.push(t, Message::Telemetry(tel));
        }
        while let Some(m) = self.downlink.pop_due(t) {
            if let Message::Telemetry(tel) = m {
                self.predictor.on_telemetry(t, &tel);
                self.latest = telemetry_joints(self.robot, &tel).or(self.latest);
            }
        }
    }
}

/// Runs one condition.
pub fn evaluate(robot: &Robot, c: &Setup, one_way_ms: f64) -> Condition {
    let jitter_ms = (0.1 * one_way_ms).min(25.0);
    let imp = Impairment {
        delay_ms: one_way_ms,
        jitter_ms,
        loss: c.loss,
        loss_burst_ms: c.loss_burst_ms,
        ..Impairment::default()
    };
    let mut world = Lockstep::new(robot, c, imp);
    let mut errors = Errors::default();
    let warmup_us = (CONVERGE_S * 1e6) as u64 + (4.0 * one_way_ms * 1000.0) as u64;
    let end_us = (c.duration_s * 1.0e6) as u64 + warmup_us;
    let mut t = 0u64;
    while t < end_us {
        t += STEP_US;
        if t.is_multiple_of(2000) {
            world.command(t);
            if t > warmup_us {
                world.score(&mut errors);
            }
        }
        world.robot_and_telemetry(t);
    }
    let samples = errors.predicted.len();
    let (prms, pp99, pmax) = stats(errors.predicted);
    let (drms, dp99, dmax) = stats(errors.delayed);
    Condition {
        plant: c.plant,
        adaptive: c.adaptive,
        clock: if c.synchronized_clocks {
            "synchronized"
        } else {
            "estimated"
        },
        one_way_delay_ms: one_way_ms,
        jitter_ms,
        loss: c.loss,
        mismatch: c.mismatch,
        predicted_rms_mm: prms,
        predicted_p99_mm: pp99,
        predicted_max_mm: pmax,
        uncertainty_mm: stats(errors.uncertainty).0,
        delayed_rms_mm: drms,
        delayed_p99_mm: dp99,
        delayed_max_mm: dmax,
        samples,
    }
}

/// Evaluates every condition and prints the table (or JSON).
pub fn run(robot: &Robot, a: &EvalOptions) -> Result<String, crate::ExperimentError> {
    let invalid = |m: String| Err(crate::ExperimentError::Invalid(m));
    if !(a.duration_s.is_finite() && a.duration_s > 0.0 && a.duration_s <= 3600.0) {
        return invalid(format!(
            "--duration {} is outside (0, 3600] s",
            a.duration_s
        ));
    }
    for d in &a.delays_ms {
        if !(d.is_finite() && (0.0..=10_000.0).contains(d)) {
            return invalid(format!("delay {d} ms is outside [0, 10000]"));
        }
    }
    if !(0.0..=0.9).contains(&a.loss) || !(0.0..=0.9).contains(&a.mismatch) {
        return invalid("--loss and --mismatch must be within [0, 0.9]".into());
    }
    if !(0.0..=10_000.0).contains(&a.loss_burst_ms) {
        return invalid(format!(
            "--loss-burst-ms {} is outside [0, 10000]",
            a.loss_burst_ms
        ));
    }
    let mut results = Vec::new();
    for adaptive in [true, false] {
        let setup = Setup {
            plant: a.plant,
            adaptive,
            synchronized_clocks: a.synchronized_clocks,
            loss: a.loss,
            loss_burst_ms: a.loss_burst_ms,
            mismatch: a.mismatch,
            duration_s: a.duration_s,
            seed: a.seed,
        };
        for &d in &a.delays_ms {
            results.push(evaluate(robot, &setup, d));
        }
    }
    if a.json {
        return Ok(serde_json::to_string_pretty(&results)?);
    }
    let mut out = String::from(
        "adaptive  one-way  jitter   predicted rms / p99 / max (mm)   latest telemetry rms / p99 / max (mm)   ratio\n",
    );
    for c in &results {
        out.push_str(&format!(
            "{:>8}  {:6.0} ms {:4.0} ms   {:7.2} {:7.2} {:7.2}             {:7.2} {:7.2} {:7.2}              {:5.1}×\n",
            if c.adaptive { "yes" } else { "no" },
            c.one_way_delay_ms,
            c.jitter_ms,
            c.predicted_rms_mm,
            c.predicted_p99_mm,
            c.predicted_max_mm,
            c.delayed_rms_mm,
            c.delayed_p99_mm,
            c.delayed_max_mm,
            c.delayed_rms_mm / c.predicted_rms_mm
        ));
    }
    out.push_str(&format!(
        "{} plant, {} clock offset; {} s of scripted motion per condition after {} s to converge, {:.0} % loss each way, machine parameters {:.0} % off the model, seed {}\n",
        a.plant.name(),
        if a.synchronized_clocks {
            "synchronized"
        } else {
            "estimated"
        },
        a.duration_s,
        CONVERGE_S,
        a.loss * 100.0,
        a.mismatch * 100.0,
        a.seed
    ));
    Ok(out)
}
