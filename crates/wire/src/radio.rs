//! A radio's capacity in one direction: a rate that changes on a schedule (an LTE or 5G
//! uplink's capacity moves minute by minute) and a drop-tail queue of a stated depth in front
//! of it. Every flow that crosses the radio — commands or telemetry, a camera's packets, the
//! depth stream — is handed to the same [`Radio`], so that pictures queued in front of
//! telemetry delay it as they would in the modem's one queue. Pure: time is given.

use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use crate::clock::{Clock as _, MonotonicClock};

/// A change of the rate during a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateChange {
    /// From the start of the run (s).
    pub at_s: f64,
    pub kbit_s: f64,
}

/// One direction's radio, as configured.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RadioConfig {
    /// The rate at the start (kbit/s); 0: no limit (no radio modelled).
    pub kbit_s: f64,
    /// The queue in front of it holds at most this much of sending (ms at the rate then).
    pub queue_ms: f64,
    /// Later rates, in time order.
    pub changes: Vec<RateChange>,
}

/// The most a modelled radio may carry (kbit/s): beyond, say none.
const MAX_KBIT_S: f64 = 10_000_000.0;

impl RadioConfig {
    /// Whether a radio is modelled at all.
    pub fn limited(&self) -> bool {
        self.kbit_s > 0.0
    }

    /// Checks the numbers; names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        let rate = |what: String, v: f64| {
            if v.is_finite() && v > 0.0 && v <= MAX_KBIT_S {
                Ok(())
            } else {
                Err(format!(
                    "{what} = {v} is not a rate in (0, {MAX_KBIT_S}] kbit/s"
                ))
            }
        };
        if !(self.kbit_s.is_finite() && (0.0..=MAX_KBIT_S).contains(&self.kbit_s)) {
            return Err(format!(
                "kbit_s = {} is outside [0, {MAX_KBIT_S}] (0: no limit)",
                self.kbit_s
            ));
        }
        if !self.limited() {
            return if self.changes.is_empty() {
                Ok(())
            } else {
                Err("changes need a rate to change from (kbit_s > 0)".into())
            };
        }
        if !(self.queue_ms.is_finite() && self.queue_ms > 0.0 && self.queue_ms <= 60_000.0) {
            return Err(format!(
                "queue_ms = {} is not a queue in (0, 60000] ms",
                self.queue_ms
            ));
        }
        let mut after = 0.0;
        for (k, c) in self.changes.iter().enumerate() {
            rate(format!("changes[{k}].kbit_s"), c.kbit_s)?;
            if !(c.at_s.is_finite() && c.at_s > after) {
                return Err(format!(
                    "changes[{k}].at_s = {} is not after {after} s",
                    c.at_s
                ));
            }
            after = c.at_s;
        }
        Ok(())
    }
}

/// What a radio did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RadioStats {
    pub sent: u64,
    pub bytes: u64,
    /// Refused at a full queue.
    pub dropped: u64,
    /// The longest wait in the queue (µs).
    pub max_queue_us: u64,
}

/// One stretch of [`TRACE_BIN_US`] of the run, as the radio saw it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TraceBin {
    /// The longest wait in the queue of a packet handed over in it.
    pub max_queue_ms: f32,
    /// What was handed over and taken (bytes), and refused (packets).
    pub bytes: u32,
    pub dropped: u32,
}

/// The trace's stretch: 100 ms.
pub const TRACE_BIN_US: u64 = 100_000;

/// The trace covers the first hour.
const TRACE_BINS: usize = 36_000;

/// One direction's radio: when each packet handed to it has been sent.
#[derive(Debug)]
pub struct Radio {
    config: RadioConfig,
    /// When the radio has sent everything handed to it so far.
    busy_until_us: u64,
    stats: RadioStats,
    trace: Vec<TraceBin>,
}

/// A radio every flow of its direction hands its packets to.
pub type SharedRadio = Arc<Mutex<Radio>>;

/// What a datagram of `payload` bytes takes on the air: its IPv4 and UDP headers added.
pub fn on_air_bytes(payload: usize) -> usize {
    payload + IP_UDP_HEADERS
}

/// IPv4's 20 bytes and UDP's 8.
const IP_UDP_HEADERS: usize = 28;

/// The radio between a machine and the network, both ways, as configured (`[sim.radio]`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RadioLinkConfig {
    /// The machine's uplink: telemetry, faults, the world message, video and depth.
    pub from_machine: RadioConfig,
    /// Towards the machine: commands and the operator side's feedback.
    pub to_machine: RadioConfig,
}

impl RadioLinkConfig {
    /// Whether either direction is modelled.
    pub fn limited(&self) -> bool {
        self.from_machine.limited() || self.to_machine.limited()
    }

    /// Checks both directions; names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        self.from_machine
            .validate()
            .map_err(|e| format!("from_machine: {e}"))?;
        self.to_machine
            .validate()
            .map_err(|e| format!("to_machine: {e}"))
    }
}

/// The radio both ways, shared by every flow that crosses it, and the one clock its times
/// are on: every flow through it takes its time from `clock`.
#[derive(Clone, Debug)]
pub struct RadioLink {
    pub from_machine: SharedRadio,
    pub to_machine: SharedRadio,
    pub clock: MonotonicClock,
}

impl RadioLink {
    /// The radio `config` describes (checked) on `clock`; a direction without a rate passes
    /// everything at once.
    pub fn new(config: &RadioLinkConfig, clock: MonotonicClock) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            from_machine: Radio::new(config.from_machine.clone())?.shared(),
            to_machine: Radio::new(config.to_machine.clone())?.shared(),
            clock,
        })
    }

    /// Each direction now.
    pub fn now(&self) -> [RadioNow; 2] {
        self.read(self.clock.now_us())
    }

    /// Each direction's counts and its queue's delay at `now_us`.
    pub fn read(&self, now_us: u64) -> [RadioNow; 2] {
        [&self.from_machine, &self.to_machine].map(|r| {
            r.lock()
                .map(|r| RadioNow {
                    kbit_s: r.kbit_s_at(now_us),
                    queue_ms: r.queue_delay_us(now_us) as f64 * 1e-3,
                    stats: r.stats(),
                })
                .unwrap_or_default()
        })
    }
}

/// One direction of the radio at a moment.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RadioNow {
    /// Its rate then (0: no limit).
    pub kbit_s: f64,
    /// What a packet handed over then would wait before its first bit is sent.
    pub queue_ms: f64,
    pub stats: RadioStats,
}

impl Radio {
    /// A radio as `config` says (checked: a bad one is refused with its reason).
    pub fn new(config: RadioConfig) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            config,
            busy_until_us: 0,
            stats: RadioStats::default(),
            trace: Vec::new(),
        })
    }

    /// Whether it has a rate at all (without, it passes everything at once).
    pub fn limited(&self) -> bool {
        self.config.limited()
    }

    pub fn shared(self) -> SharedRadio {
        Arc::new(Mutex::new(self))
    }

    pub fn stats(&self) -> RadioStats {
        self.stats
    }

    /// Each 100 ms from the clock's origin: the queue's longest wait, what was taken and
    /// what refused.
    pub fn trace(&self) -> &[TraceBin] {
        &self.trace
    }

    fn bin(&mut self, now_us: u64) -> Option<&mut TraceBin> {
        let k = usize::try_from(now_us / TRACE_BIN_US).ok()?;
        if k >= TRACE_BINS {
            return None;
        }
        if self.trace.len() <= k {
            self.trace.resize(k + 1, TraceBin::default());
        }
        self.trace.get_mut(k)
    }

    /// The rate at `t_us` (kbit/s; 0: no limit), and until when it holds.
    fn rate_at(&self, t_us: u64) -> (f64, u64) {
        let at_us = |c: &RateChange| (c.at_s * 1e6) as u64;
        let mut rate = self.config.kbit_s;
        for c in &self.config.changes {
            if at_us(c) > t_us {
                return (rate, at_us(c));
            }
            rate = c.kbit_s;
        }
        (rate, u64::MAX)
    }

    /// The rate now (kbit/s; 0: no limit).
    pub fn kbit_s_at(&self, t_us: u64) -> f64 {
        self.rate_at(t_us).0
    }

    /// How long a packet handed over at `now_us` would wait before its first bit is sent.
    pub fn queue_delay_us(&self, now_us: u64) -> u64 {
        self.busy_until_us.saturating_sub(now_us)
    }

    /// A packet of `bytes` handed over at `now_us`: when its last bit has been sent, or `None`
    /// where the queue is full (drop-tail: it is lost, those queued before it are not).
    pub fn send(&mut self, now_us: u64, bytes: usize) -> Option<u64> {
        if !self.config.limited() {
            return Some(now_us);
        }
        let wait_us = self.queue_delay_us(now_us);
        // The queue's depth is in time at the rate now: what a full queue takes to drain.
        if wait_us as f64 > self.config.queue_ms * 1e3 {
            self.stats.dropped += 1;
            if let Some(b) = self.bin(now_us) {
                b.dropped += 1;
            }
            return None;
        }
        let mut t = now_us.max(self.busy_until_us);
        let mut bits = bytes as f64 * 8.0;
        loop {
            let (kbit_s, until_us) = self.rate_at(t);
            // kbit/s is bits per ms: bits per µs is kbit/s / 1000.
            let need_us = bits / (kbit_s * 1e-3);
            if (t as f64 + need_us) <= until_us as f64 {
                t += need_us.ceil() as u64;
                break;
            }
            bits -= (until_us - t) as f64 * kbit_s * 1e-3;
            t = until_us;
        }
        self.busy_until_us = t;
        self.stats.sent += 1;
        self.stats.bytes += bytes as u64;
        self.stats.max_queue_us = self.stats.max_queue_us.max(wait_us);
        if let Some(b) = self.bin(now_us) {
            b.max_queue_ms = b.max_queue_ms.max(wait_us as f32 * 1e-3);
            b.bytes = b
                .bytes
                .saturating_add(u32::try_from(bytes).unwrap_or(u32::MAX));
        }
        Some(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(kbit_s: f64, queue_ms: f64, changes: &[(f64, f64)]) -> RadioConfig {
        RadioConfig {
            kbit_s,
            queue_ms,
            changes: changes
                .iter()
                .map(|&(at_s, kbit_s)| RateChange { at_s, kbit_s })
                .collect(),
        }
    }

    fn radio(kbit_s: f64, queue_ms: f64, changes: &[(f64, f64)]) -> Radio {
        Radio::new(config(kbit_s, queue_ms, changes)).unwrap()
    }

    #[test]
    fn a_packet_takes_its_size_over_the_rate_and_queues_behind_the_last() {
        // 1000 kbit/s: 1250 bytes are 10 ms on the air.
        let mut r = radio(1000.0, 100.0, &[]);
        assert_eq!(r.send(0, 1250), Some(10_000));
        assert_eq!(r.send(0, 1250), Some(20_000), "behind the first");
        assert_eq!(r.queue_delay_us(5_000), 15_000);
        // Idle again by 30 ms: sent at once.
        assert_eq!(r.send(30_000, 125), Some(31_000));
    }

    #[test]
    fn a_full_queue_drops_what_comes_and_keeps_what_it_holds() {
        // 100 ms of queue at 1000 kbit/s: about eleven 10 ms packets handed over at once.
        let mut r = radio(1000.0, 100.0, &[]);
        let sent = (0..20).filter(|_| r.send(0, 1250).is_some()).count();
        assert_eq!(sent, 11);
        assert_eq!(r.stats().dropped, 9);
        assert_eq!(r.stats().max_queue_us, 100_000);
    }

    #[test]
    fn a_packet_sent_across_a_rate_change_takes_each_rate_for_its_part() {
        // 4000 kbit/s until 1 s, then 1000: 1000 bytes handed over 1 ms before the cut send
        // 4000 bits at the first rate, the other 4000 at the second (4 ms).
        let mut r = radio(4000.0, 500.0, &[(1.0, 1000.0), (2.0, 4000.0)]);
        assert_eq!(r.send(999_000, 1000), Some(1_004_000));
        assert!((r.kbit_s_at(1_500_000) - 1000.0).abs() < 1e-9);
        assert!((r.kbit_s_at(2_000_000) - 4000.0).abs() < 1e-9);
    }

    #[test]
    fn the_trace_holds_each_stretchs_longest_wait_and_its_bytes() {
        let mut r = radio(1000.0, 100.0, &[]);
        r.send(0, 1250);
        r.send(0, 1250);
        r.send(250_000, 125);
        let t = r.trace();
        assert_eq!(t.len(), 3);
        assert_eq!((t[0].bytes, t[0].max_queue_ms), (2500, 10.0));
        assert_eq!(t[1], TraceBin::default());
        assert_eq!((t[2].bytes, t[2].max_queue_ms), (125, 0.0));
    }

    #[test]
    fn no_rate_is_no_radio() {
        let mut r = radio(0.0, 0.0, &[]);
        assert_eq!(r.send(7, 1_000_000), Some(7));
    }

    #[test]
    fn a_bad_schedule_is_refused_and_named() {
        let bad = |kbit_s: f64, queue_ms: f64, changes: &[(f64, f64)]| {
            Radio::new(config(kbit_s, queue_ms, changes)).unwrap_err()
        };
        assert!(bad(-1.0, 100.0, &[]).starts_with("kbit_s = -1"));
        assert!(bad(1000.0, 0.0, &[]).starts_with("queue_ms = 0"));
        assert!(bad(1000.0, 100.0, &[(10.0, -5.0)]).starts_with("changes[0].kbit_s = -5"));
        assert!(bad(1000.0, 100.0, &[(10.0, 5.0), (5.0, 9.0)]).starts_with("changes[1].at_s"));
        assert!(bad(0.0, 0.0, &[(1.0, 5.0)]).starts_with("changes need a rate"));
        assert!(bad(f64::NAN, 100.0, &[]).starts_with("kbit_s = NaN"));
    }
}
