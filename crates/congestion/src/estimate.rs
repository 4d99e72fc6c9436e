//! The estimate: sends recorded, reports taken, the rate they allow.

use std::collections::VecDeque;

/// Keeps each second's least `value` (at `t_us`) for the last [`BASE_WINDOW_S`] seconds.
fn windowed_min<T: Ord + Copy>(w: &mut VecDeque<(u64, T)>, t_us: u64, value: T) {
    let second = t_us / 1_000_000;
    match w.back_mut() {
        Some((s, v)) if *s == second => *v = (*v).min(value),
        _ => w.push_back((second, value)),
    }
    while w.len() > BASE_WINDOW_S {
        w.pop_front();
    }
}

use serde::{Deserialize, Serialize};

/// Rate control's settings (`[video.rate_control]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RateConfig {
    /// Off: every stream at its configured rate, whatever the link carries (for comparison).
    pub enabled: bool,
    /// The estimate at the start, its floor and its ceiling (kbit/s).
    pub start_kbit_s: f64,
    pub min_kbit_s: f64,
    pub max_kbit_s: f64,
    /// The queue the control aims to keep under (ms): above it the rate stops growing, above
    /// one and a half times it the rate comes down.
    pub queue_aim_ms: f64,
    /// Each camera's share: at least this (below, fewer frames instead) and at most that
    /// (kbit/s).
    pub camera_min_kbit_s: f64,
    pub camera_max_kbit_s: f64,
    /// Each camera's weight in the sharing, by name (1 for one not named).
    pub priorities: std::collections::BTreeMap<String, f64>,
    /// Probe for room with short clusters of padding while the streams send less than the
    /// estimate (`crate::probe`).
    pub probing: bool,
}

impl Default for RateConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            start_kbit_s: 1500.0,
            min_kbit_s: 150.0,
            max_kbit_s: 8000.0,
            queue_aim_ms: 25.0,
            camera_min_kbit_s: 150.0,
            camera_max_kbit_s: 800.0,
            priorities: std::collections::BTreeMap::new(),
            probing: true,
        }
    }
}

impl RateConfig {
    /// Checks the numbers; names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("start_kbit_s", self.start_kbit_s),
            ("min_kbit_s", self.min_kbit_s),
            ("max_kbit_s", self.max_kbit_s),
            ("queue_aim_ms", self.queue_aim_ms),
            ("camera_min_kbit_s", self.camera_min_kbit_s),
            ("camera_max_kbit_s", self.camera_max_kbit_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 1e7) {
                return Err(format!("{name} = {v} is not in (0, 1e7]"));
            }
        }
        if !(self.min_kbit_s <= self.start_kbit_s && self.start_kbit_s <= self.max_kbit_s) {
            return Err(format!(
                "start_kbit_s = {} is not between min_kbit_s = {} and max_kbit_s = {}",
                self.start_kbit_s, self.min_kbit_s, self.max_kbit_s
            ));
        }
        if self.camera_min_kbit_s > self.camera_max_kbit_s {
            return Err(format!(
                "camera_min_kbit_s = {} exceeds camera_max_kbit_s = {}",
                self.camera_min_kbit_s, self.camera_max_kbit_s
            ));
        }
        if let Some((name, w)) = self
            .priorities
            .iter()
            .find(|(_, w)| !(w.is_finite() && **w > 0.0 && **w <= 1000.0))
        {
            return Err(format!("priorities.{name} = {w} is not in (0, 1000]"));
        }
        Ok(())
    }

    /// What camera `name` asks of the link.
    pub fn demand(&self, name: &str) -> crate::StreamDemand {
        crate::StreamDemand {
            weight: self.priorities.get(name).copied().unwrap_or(1.0),
            floor_bps: self.camera_min_kbit_s * 1e3,
            ceiling_bps: self.camera_max_kbit_s * 1e3,
        }
    }
}

/// What rate control took and refused.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RateStats {
    pub sent: u64,
    pub reports: u64,
    /// Packets reported arrived, and reported lost.
    pub acked: u64,
    pub lost: u64,
    /// Reports of packets never sent or already forgotten, or arriving before they were
    /// sent by more than the link could explain: not believed.
    pub unknown: u64,
    pub absurd: u64,
    /// Packets reported again (each report repeats the one before; or a report out of order,
    /// or a duplicate): taken once.
    pub repeated: u64,
    /// Times the rate came down, for a queue the reports showed, for loss, and for reports
    /// falling behind the sends.
    pub decreases: u64,
    pub queue_decreases: u64,
    pub loss_decreases: u64,
    pub late_report_decreases: u64,
}

/// Why the rate comes down.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum DecreaseCause {
    Queue,
    Loss,
    LateReports,
}

/// One packet as sent.
#[derive(Clone, Copy, Debug)]
struct SentPacket {
    seq: u64,
    send_us: u64,
    bytes: u32,
    reported: bool,
    /// A report has said it missing (it may yet be reported arrived).
    missing: bool,
    /// It left by a way other than the probes' sender (`RateControl::on_sent_apart`).
    apart: bool,
    /// The probe cluster it is padding of.
    probe: Option<u32>,
}

/// Packets remembered for their reports: a few seconds at the highest rates.
const REMEMBERED: usize = 8192;
/// The acked rate is measured over this long.
const ACKED_WINDOW_US: u64 = 250_000;
/// What the streams sent, against which a queue says the link carries less, is taken over
/// this long: their frames and the depth's images come in bursts a quarter second does not
/// average.
const SENT_WINDOW_US: u64 = 1_000_000;
/// The least one-way delay is taken over this long, in stretches of a second (a route that
/// gets longer is followed within it).
const BASE_WINDOW_S: usize = 10;
/// After a decrease, the next waits this long (the queue needs a round trip to answer).
const DECREASE_HOLD_US: u64 = 300_000;
/// Growth per second at an empty queue (×): up to the last decrease's rate, and past it.
const GROWTH_PER_S: f64 = 0.5;
const GROWTH_NEAR_PER_S: f64 = 0.03;
/// A packet a report said missing is lost only where no report says it arrived within this
/// long (µs): each stream meets the air on its own way, so a later number may arrive first,
/// and a report that says it missing may be followed by one that says it arrived (a few
/// reports' intervals, each report repeating the one before).
const REORDER_WINDOW_US: u64 = 250_000;
/// Packets unreported for this long are taken as lost with their report.
const IN_FLIGHT_HORIZON_US: u64 = 2_000_000;
/// The queue is the least a packet met over this long of arrivals (µs), and over at least
/// this many packets (at a low rate a few packets' jitter is not a queue).
const QUEUE_WINDOW_US: i64 = 100_000;
const QUEUE_WINDOW_PACKETS: usize = 20;
/// The share lost is taken over the reports of this long (µs): one report's few packets
/// say little.
const LOSS_WINDOW_US: u64 = 1_000_000;
/// What the in-flight watch lets the air's jitter and a report's interval add (µs).
const IN_FLIGHT_SLACK_US: u64 = 50_000;
/// Packets that took this many times longer to arrive than to be sent were held back by
/// the link.
const LINK_LIMITED: f64 = 1.1;
/// The estimate grows to at most this many times what got through lately.
const ACKED_HEADROOM: f64 = 1.3;
/// A share lost over this (lately) brings the rate down: more than a radio's random loss.
const LOSS_DECREASE: f64 = 0.1;
/// A queue this many times the aim brings the rate down.
const DECREASE_AT: f64 = 1.5;
/// A queue is to drain within about this long (s).
const DRAIN_S: f64 = 1.0;
/// A decrease's rate is remembered this long.
const CONGESTION_MEMORY_US: u64 = 10_000_000;
/// A queue the reports show within this long (µs) after a probe's last packet, beyond the
/// path's lag, is the probe's, where it is shorter than a cluster lasts (ms).
const PROBE_QUEUE_US: u64 = 200_000;
const PROBE_QUEUE_MS: f64 = 80.0;
/// Probing looks for room up to this many times what the streams could send together.
const PROBE_BEYOND_CEILING: f64 = 2.0;
/// A probe that got through puts the estimate at this share of what it showed: its
/// measure is of tens of milliseconds through the air's jitter.
const PROBED_ROOM: f64 = 0.9;
/// A probe sends this many times the estimate (the streams' packets and padding), where the
/// streams fill the estimate (libwebrtc's probes go at twice it).
const BUSY_PROBE: f64 = 1.5;
/// A probe that met the link's capacity puts the estimate at this share of it: where the
/// streams fill the estimate, they need room to drain what the cluster queued; where they
/// leave room, less.
const PROBED_CAPACITY: f64 = 0.8;
const PROBED_CAPACITY_IDLE: f64 = 0.9;
/// A probe's measure this many times the capacity known says the link has grown.
const ROOM_SHOWN: f64 = 1.5;
/// The streams are held back by what they have to send, not by the link, where they send
/// less than this share of the estimate: then only probing shows the room.
const APPLICATION_LIMITED: f64 = 0.8;
/// A one-way delay this much shorter than the least seen cannot be a delay: a clock step or
/// a forged report.
const ABSURD_US: i64 = 5_000_000;

/// The machine's rate control: what it sent, and the rate its reports allow.
#[derive(Debug)]
pub struct RateControl {
    config: RateConfig,
    next_seq: u64,
    sent: VecDeque<SentPacket>,
    /// Each second's least one-way delay (µs, the receiver's clock minus the sender's).
    base: VecDeque<(u64, i64)>,
    /// Packets acked: arrival on the receiver's clock, send on the sender's, and size; the
    /// rate they show, and whether it was the link's (they arrived slower than they were
    /// sent) or only what the sender had to send.
    acked: VecDeque<(i64, u64, u32)>,
    acked_bps: Option<f64>,
    link_limited: bool,
    /// The rate at the last decrease, where one was lately: growth slows near it.
    congested_bps: Option<(u64, f64)>,
    /// Each packet's queue lately, by its arrival (the receiver's clock, µs).
    recent_queue: VecDeque<(i64, f64)>,
    /// Each recent report: when, how many it said lost and how many arrived.
    recent_loss: VecDeque<(u64, u32, u32)>,
    /// Packets reported missing, by number, and when: lost where still missing after
    /// [`REORDER_WINDOW_US`].
    missing: VecDeque<(u64, u64)>,

    queue_ms: f64,
    target_bps: f64,
    last_update_us: Option<u64>,
    last_decrease_us: u64,
    /// The newest packet any report has covered (its send, µs), and each second's least lag
    /// of the reports behind the sends (a round trip and a report's interval): lag beyond
    /// that is a queue the reports have not shown yet.
    newest_reported_send_us: Option<u64>,
    least_lag: VecDeque<(u64, u64)>,
    /// The queue the last decrease answered (ms).
    queue_at_decrease_ms: f64,
    /// The time between reports (µs), smoothed: the reports fall behind by up to that much
    /// between two.
    report_gap_us: f64,
    last_report_us: Option<u64>,
    prober: crate::probe::Prober,
    /// The most the streams could send together (bit/s), where they have said.
    streams_ceiling_bps: Option<f64>,
    stats: RateStats,
}

impl RateControl {
    /// Rate control as `config` says (checked).
    pub fn new(config: RateConfig) -> Result<Self, String> {
        config.validate()?;
        let start_bps = config.start_kbit_s * 1e3;
        Ok(Self {
            config,
            next_seq: 0,
            sent: VecDeque::with_capacity(REMEMBERED),
            base: VecDeque::new(),
            acked: VecDeque::new(),
            acked_bps: None,
            link_limited: false,
            congested_bps: None,
            recent_queue: VecDeque::new(),
            recent_loss: VecDeque::new(),
            missing: VecDeque::new(),

            queue_ms: 0.0,
            target_bps: start_bps,
            last_update_us: None,
            last_decrease_us: 0,
            newest_reported_send_us: None,
            least_lag: VecDeque::new(),
            queue_at_decrease_ms: 0.0,
            report_gap_us: 0.0,
            last_report_us: None,
            prober: crate::probe::Prober::default(),
            streams_ceiling_bps: None,
            stats: RateStats::default(),
        })
    }

    pub fn config(&self) -> &RateConfig {
        &self.config
    }

    /// The rate the link has room for now (bit/s).
    pub fn target_bps(&self) -> f64 {
        self.target_bps
    }

    /// The queue the latest report showed (ms).
    pub fn queue_ms(&self) -> f64 {
        self.queue_ms
    }

    pub fn stats(&self) -> RateStats {
        self.stats
    }

    pub fn probe_stats(&self) -> crate::ProbeStats {
        self.prober.stats
    }

    /// A packet of `bytes` goes out at `send_us`: its transport-wide number on the wire.
    pub fn on_sent(&mut self, send_us: u64, bytes: usize) -> u16 {
        self.record_sent(send_us, bytes, None, false)
    }

    /// A padding packet of `bytes` of probe cluster `cluster` goes out at `send_us`: its
    /// transport-wide number.
    pub fn on_sent_probe(&mut self, send_us: u64, bytes: usize, cluster: u32) -> u16 {
        self.prober.on_sent(cluster, send_us, bytes);
        self.record_sent(send_us, bytes, Some(cluster), false)
    }

    /// A packet of `bytes` of a stream that leaves by a way of its own (not the probes'
    /// sender) goes out at `send_us`: its transport-wide number. It counts for the estimate
    /// like any other, but not in a probe's measure, which reads the spacing of packets that
    /// left one after another and kept their order.
    pub fn on_sent_apart(&mut self, send_us: u64, bytes: usize) -> u16 {
        self.record_sent(send_us, bytes, None, true)
    }

    /// The most the streams could send together (bit/s: their ceilings' sum). Probing looks
    /// for room up to [`PROBE_BEYOND_CEILING`] times that, and no further: room the streams
    /// could not fill is not worth the queue a probe costs where the link has less.
    pub fn set_streams_ceiling(&mut self, bps: f64) {
        self.streams_ceiling_bps = (bps.is_finite() && bps > 0.0).then_some(bps);
    }

    /// A cluster of padding to send now, where one is due: the queue is short, no decrease
    /// is recent, none is in flight, and the last long enough ago (sooner where the streams
    /// lately sent less than the estimate).
    pub fn probe_due(&mut self, now_us: u64) -> Option<crate::ProbeCluster> {
        let aim = self.config.queue_aim_ms;
        let hi = (self.config.max_kbit_s * 1e3).min(
            self.streams_ceiling_bps
                .map_or(f64::INFINITY, |c| PROBE_BEYOND_CEILING * c),
        );
        let least_lag_us = self.least_lag_us()?;
        let settled =
            now_us.saturating_sub(self.last_decrease_us) > DECREASE_HOLD_US + least_lag_us;
        if !self.config.probing
            || self.acked_bps.is_none()
            || self.target_bps >= PROBED_ROOM * hi
            || self.queue_ms > aim
            || self.in_flight_queue_ms(now_us) > aim
            || !settled
        {
            return None;
        }
        // Where the streams fill the estimate, a probe only a little over it: at the link's
        // capacity it queues what it sends beyond.
        // A cluster that follows one that got through goes at twice the estimate, busy or not:
        // the room is being found, not tested.
        let sending = self.sent_bps(now_us, false);
        let (every_us, multiple) = if self.leaves_room(sending) {
            (crate::probe::PROBE_EVERY_US, 2.0)
        } else if self.prober.further {
            (crate::probe::PROBE_EVERY_BUSY_US, 2.0)
        } else {
            (crate::probe::PROBE_EVERY_BUSY_US, BUSY_PROBE)
        };
        if !self
            .prober
            .may_start(now_us, least_lag_us + 1_000_000, every_us)
        {
            return None;
        }
        // The padding fills what the streams leave of the probe's rate.
        let total = (multiple * self.target_bps).min(hi);
        let padding = (total - sending).max(0.25 * self.target_bps);
        Some(self.prober.start(now_us, padding))
    }

    /// Whether streams sending `sending_bps` leave room in the estimate: held back by what
    /// they have to send, not by the link (then only probing shows the room).
    fn leaves_room(&self, sending_bps: f64) -> bool {
        sending_bps < APPLICATION_LIMITED * self.target_bps
    }

    /// What the streams (and the probes, `with_probes`) sent over the last
    /// [`ACKED_WINDOW_US`] (bit/s).
    fn sent_bps(&self, now_us: u64, with_probes: bool) -> f64 {
        self.sent_bps_over(now_us, with_probes, ACKED_WINDOW_US)
    }

    /// What the streams (and the probes, `with_probes`) sent over the last `window_us`
    /// (bit/s).
    fn sent_bps_over(&self, now_us: u64, with_probes: bool, window_us: u64) -> f64 {
        let since = now_us.saturating_sub(window_us);
        let bytes: u64 = self
            .sent
            .iter()
            .rev()
            .take_while(|p| p.send_us >= since)
            .filter(|p| with_probes || p.probe.is_none())
            .map(|p| u64::from(p.bytes))
            .sum();
        bytes as f64 * 8.0 / (window_us as f64 * 1e-6)
    }

    fn record_sent(&mut self, send_us: u64, bytes: usize, probe: Option<u32>, apart: bool) -> u16 {
        let bytes = u32::try_from(bytes).unwrap_or(u32::MAX);
        if apart {
            self.prober.on_sent_apart(send_us, bytes);
        }
        let seq = self.next_seq;
        self.next_seq += 1;
        if self.sent.len() == REMEMBERED {
            self.sent.pop_front();
        }
        self.sent.push_back(SentPacket {
            seq,
            send_us,
            bytes,
            reported: false,
            missing: false,
            apart,
            probe,
        });
        self.stats.sent += 1;
        (seq & 0xffff) as u16
    }

    /// The packet sent last with the 16-bit number `wire` (the newest such: numbers wrap).
    fn find(&self, wire: u16) -> Option<usize> {
        let newest = self.sent.back()?.seq;
        let back = newest.wrapping_sub(u64::from(wire)) & 0xffff;
        let seq = newest.checked_sub(back)?;
        let first = self.sent.front()?.seq;
        (seq >= first).then(|| (seq - first) as usize)
    }

    /// A report taken at `now_us` (the sender's clock): each packet's number and its arrival
    /// on the receiver's clock (µs), or `None` where it was not received.
    pub fn on_report(&mut self, now_us: u64, packets: &[(u16, Option<i64>)]) {
        self.stats.reports += 1;
        if let Some(t) = self.last_report_us {
            let gap = now_us.saturating_sub(t) as f64;
            self.report_gap_us += 0.1 * (gap - self.report_gap_us);
        }
        self.last_report_us = Some(now_us);
        let mut newest_send_us = None;
        let (mut queued, mut taken) = (0u32, 0u32);

        for &(wire, arrival) in packets {
            let Some(k) = self.find(wire) else {
                self.stats.unknown += 1;
                continue;
            };
            if self.sent[k].reported {
                self.stats.repeated += 1;
                continue;
            }
            let sent = self.sent[k];
            let Some(arrival_us) = arrival else {
                // Reported missing: it may still be reported arrived later.
                if !sent.missing {
                    self.sent[k].missing = true;
                    self.missing.push_back((sent.seq, now_us));
                    if !sent.apart {
                        self.prober
                            .on_reported(sent.probe, sent.send_us, None, sent.bytes);
                    }
                }
                continue;
            };
            let owd = arrival_us - sent.send_us as i64;
            let base = self.base_us().unwrap_or(owd);
            if owd < base - ABSURD_US {
                self.stats.absurd += 1;
                continue;
            }
            self.sent[k].reported = true;
            if !sent.apart {
                self.prober
                    .on_reported(sent.probe, sent.send_us, Some(arrival_us), sent.bytes);
            }
            newest_send_us = newest_send_us.max(Some(sent.send_us));
            self.note_base(sent.send_us, owd);
            let queue_us = (owd - self.base_us().unwrap_or(owd)).max(0) as f64;
            self.recent_queue.push_back((arrival_us, queue_us));
            queued += 1;
            taken += 1;
            self.acked.push_back((arrival_us, sent.send_us, sent.bytes));
        }
        let lost = self.take_losses(now_us);
        self.stats.acked += u64::from(taken);
        self.stats.lost += u64::from(lost);
        if queued > 0 {
            // The least queue a packet met lately: a standing queue raises it; the air's
            // jitter and a burst of the sender's own (a frame's packets one behind the
            // other) do not.
            let newest = self.recent_queue.back().map_or(0, |(t, _)| *t);
            while self
                .recent_queue
                .front()
                .is_some_and(|(t, _)| newest - *t > QUEUE_WINDOW_US)
                && self.recent_queue.len() > QUEUE_WINDOW_PACKETS
            {
                self.recent_queue.pop_front();
            }
            let least = self
                .recent_queue
                .iter()
                .map(|(_, q)| *q)
                .fold(f64::INFINITY, f64::min);
            self.queue_ms = least * 1e-3;
        }

        if let Some(t) = newest_send_us {
            self.newest_reported_send_us = self.newest_reported_send_us.max(Some(t));
            windowed_min(&mut self.least_lag, now_us, now_us.saturating_sub(t));
        }
        let loss = self.loss_lately(now_us, lost, taken);
        if let Some((bps, limited)) = self.measure_acked() {
            self.acked_bps = Some(bps);
            self.link_limited = limited;
        }
        self.update(now_us, loss);
        self.take_probe(now_us);
    }

    /// A probe cluster's measure, once its reports are in, where the queue is short: the
    /// estimate rises to nearly what got through. A cluster that arrived slower than it was sent
    /// met the link's capacity: the estimate stops short of it (a fifth, to drain what the
    /// cluster queued, where the streams fill the estimate; a tenth where they leave room) and
    /// grows slowly there, as after a decrease. A queue the reports show says the measure is of
    /// a link already full, unless the capacity it met is well past the one known: then the
    /// link has grown, and the queue is the cluster's own.
    fn take_probe(&mut self, now_us: u64) {
        let Some(m) = self.prober.measured(now_us) else {
            return;
        };
        let grown = m.at_capacity
            && self
                .congested_bps
                .is_none_or(|(_, c)| m.bps > ROOM_SHOWN * c);
        if self.queue_ms >= self.config.queue_aim_ms && !grown {
            return;
        }
        let hi = self.config.max_kbit_s * 1e3;
        if m.at_capacity {
            let share = if self.leaves_room(self.sent_bps(now_us, false)) {
                PROBED_CAPACITY_IDLE
            } else {
                PROBED_CAPACITY
            };
            self.congested_bps = Some((now_us, m.bps));
            self.target_bps = self.target_bps.max(share * m.bps).min(hi);
        } else if PROBED_ROOM * m.bps > self.target_bps {
            self.target_bps = (PROBED_ROOM * m.bps).min(hi);
            // Room well past the last decrease's rate (or a probe's measure of the capacity):
            // the link has grown, and growth need not creep there. Room near it says only that
            // the capacity is at least that much.
            if let Some((_, c)) = self.congested_bps {
                self.congested_bps = (m.bps <= ROOM_SHOWN * c).then_some((now_us, c.max(m.bps)));
            }
        }
    }

    /// The packets reported missing over [`REORDER_WINDOW_US`] ago that no report has said
    /// arrived since (or that are forgotten unreported): lost.
    fn take_losses(&mut self, now_us: u64) -> u32 {
        let mut lost = 0;
        while let Some(&(seq, since)) = self.missing.front() {
            if now_us.saturating_sub(since) < REORDER_WINDOW_US {
                break;
            }
            self.missing.pop_front();
            let first = self.sent.front().map_or(u64::MAX, |p| p.seq);
            let arrived = seq
                .checked_sub(first)
                .and_then(|k| self.sent.get(k as usize))
                .is_some_and(|p| p.reported);
            lost += u32::from(!arrived);
        }
        lost
    }

    /// The share of packets the reports of the last [`LOSS_WINDOW_US`] said lost, this
    /// report's `lost` and `taken` with them.
    fn loss_lately(&mut self, now_us: u64, lost: u32, taken: u32) -> f64 {
        self.recent_loss.push_back((now_us, lost, taken));
        while self
            .recent_loss
            .front()
            .is_some_and(|(t, ..)| now_us.saturating_sub(*t) > LOSS_WINDOW_US)
        {
            self.recent_loss.pop_front();
        }
        let (l, a) = self
            .recent_loss
            .iter()
            .fold((0u64, 0u64), |(l, a), (_, x, y)| {
                (l + u64::from(*x), a + u64::from(*y))
            });
        l as f64 / (l + a).max(1) as f64
    }

    /// Between reports (as often as the sender likes): where the reports fall behind the
    /// sends by more than they lately did, a queue holds them, and the rate comes down
    /// without waiting for the reports that show it.
    pub fn tick(&mut self, now_us: u64) {
        let behind = self.unreported_queue_ms(now_us);
        if behind > DECREASE_AT * self.config.queue_aim_ms {
            self.queue_ms = self.queue_ms.max(behind);
            self.decrease(now_us, self.acked_bps, DecreaseCause::LateReports);
        }
    }

    /// How far the reports run behind the sends beyond their least lag lately and a report's
    /// interval (ms): a queue the reports have not shown yet. Only a packet sent after the
    /// newest reported one can be behind: a sender that sent nothing has nothing queued.
    fn unreported_queue_ms(&self, now_us: u64) -> f64 {
        let (Some(newest), Some(least)) = (self.newest_reported_send_us, self.least_lag_us())
        else {
            return 0.0;
        };
        let Some(waiting) = self
            .sent
            .iter()
            .rev()
            .take_while(|p| p.send_us > newest)
            .filter(|p| !p.reported)
            .map(|p| p.send_us)
            .min()
        else {
            return 0.0;
        };
        // A report lost on its way, and the jitter of both ways, are not a queue.
        let allowance_us = (2.5 * self.report_gap_us) as u64 + IN_FLIGHT_SLACK_US;
        now_us
            .saturating_sub(waiting)
            .saturating_sub(least)
            .saturating_sub(allowance_us) as f64
            * 1e-3
    }

    /// The queue now as the sender knows it without waiting for a report: what it sent
    /// longer ago than the path's least lag and no report has covered is queued (or lost),
    /// in time at the rate that gets through (ms). Taken as a report arrives, it stops the
    /// growth at once, where the reports would show the queue only a round trip later. Only
    /// where what got through was the link's rate: a sender's own pace says nothing of how
    /// fast the link drains a key frame.
    fn in_flight_queue_ms(&self, now_us: u64) -> f64 {
        let (Some(rate), Some(least_us)) = (
            self.acked_bps.filter(|r| *r > 0.0 && self.link_limited),
            self.least_lag_us(),
        ) else {
            return 0.0;
        };
        let horizon_us = now_us.saturating_sub(IN_FLIGHT_HORIZON_US);
        let slack_us = (1.5 * self.report_gap_us) as u64 + IN_FLIGHT_SLACK_US;
        let in_path_us = now_us.saturating_sub(least_us + slack_us);
        let queued: u64 = self
            .sent
            .iter()
            .rev()
            .skip_while(|p| p.send_us >= in_path_us)
            .take_while(|p| p.send_us >= horizon_us)
            .filter(|p| !p.reported)
            .map(|p| u64::from(p.bytes))
            .sum();
        queued as f64 * 8.0 / rate * 1e3
    }

    /// The least the reports lately ran behind the sends: a round trip and a report's
    /// interval (µs).
    fn least_lag_us(&self) -> Option<u64> {
        self.least_lag.iter().map(|(_, l)| *l).min()
    }

    fn base_us(&self) -> Option<i64> {
        self.base.iter().map(|(_, b)| *b).min()
    }

    fn note_base(&mut self, send_us: u64, owd: i64) {
        windowed_min(&mut self.base, send_us, owd);
    }

    /// What got through lately (bit/s): the bytes that arrived in the last quarter second
    /// of arrivals over the time they took; and whether they arrived slower than they were
    /// sent (then it is the link's rate, not the sender's).
    fn measure_acked(&mut self) -> Option<(f64, bool)> {
        let newest = self.acked.iter().map(|(t, ..)| *t).max()?;
        self.acked
            .retain(|(t, ..)| newest - *t <= ACKED_WINDOW_US as i64);
        let (oldest, _, first_bytes) = self.acked.iter().copied().min_by_key(|(t, ..)| *t)?;
        let least_span_us = ACKED_WINDOW_US as f64 / 5.0;
        let arrival_span_us = ((newest - oldest) as f64).max(least_span_us);
        let (first_send, last_send) = self
            .acked
            .iter()
            .fold((u64::MAX, 0), |(a, b), (_, s, _)| (a.min(*s), b.max(*s)));
        let send_span_us = (last_send.saturating_sub(first_send) as f64).max(least_span_us);
        // The first packet's bytes arrived before the span began.
        let bytes: u64 =
            self.acked.iter().map(|(.., b)| u64::from(*b)).sum::<u64>() - u64::from(first_bytes);
        // The air's jitter spreads arrivals a little whatever the link's rate.
        let link_limited = arrival_span_us > LINK_LIMITED * send_span_us;
        Some((bytes as f64 * 8.0 / (arrival_span_us * 1e-6), link_limited))
    }

    /// The control law, once a report: down to what got through where the queue is over
    /// one and a half times the aim (or a tenth is lost), held over the aim, grown below it: fast far from
    /// the rate of the last decrease, slowly near it.
    fn update(&mut self, now_us: u64, loss: f64) {
        let dt_s = self
            .last_update_us
            .map_or(0.0, |t| now_us.saturating_sub(t) as f64 * 1e-6)
            .min(0.5);
        self.last_update_us = Some(now_us);
        let aim = self.config.queue_aim_ms;
        let acked = self.acked_bps;
        let (lo, hi) = (self.config.min_kbit_s * 1e3, self.config.max_kbit_s * 1e3);
        if self
            .congested_bps
            .is_some_and(|(t, _)| now_us.saturating_sub(t) > CONGESTION_MEMORY_US)
        {
            self.congested_bps = None;
        }
        if self.queue_ms > DECREASE_AT * aim {
            self.decrease(now_us, acked, DecreaseCause::Queue);
        } else if loss > LOSS_DECREASE {
            self.decrease(now_us, acked, DecreaseCause::Loss);
        } else if self.queue_ms.max(self.in_flight_queue_ms(now_us)) < aim {
            let room = 1.0 - self.queue_ms / aim;
            // From the rate of the last decrease (or a probe's measure of the capacity) the
            // link is at its capacity: grow slowly past it (a probe finds more room sooner),
            // fast up to it.
            let near = self
                .congested_bps
                .is_some_and(|(_, c)| self.target_bps > 0.95 * c);
            let per_s = if near {
                GROWTH_NEAR_PER_S
            } else {
                GROWTH_PER_S
            };
            let mut grown = self.target_bps * (1.0 + per_s * room * dt_s);
            // Fast up to the last decrease's rate, then slowly past it.
            if let Some((_, c)) = self
                .congested_bps
                .filter(|(_, c)| self.target_bps < 0.95 * c)
            {
                grown = grown.min(0.95 * c);
            }
            // Never far beyond what has been seen to get through: an estimate is a
            // measurement, not a hope.
            let ceiling = acked.map_or(hi, |a| (ACKED_HEADROOM * a).max(lo));
            self.target_bps = grown.min(ceiling.max(self.target_bps)).clamp(lo, hi);
        }
    }

    /// Down to what got through, less what drains the queue within about a second (a queue
    /// of a second at the rate that got through is that rate for a second); once a decrease
    /// has had the time to show in the reports, unless the queue has grown since.
    fn decrease(&mut self, now_us: u64, acked: Option<f64>, cause: DecreaseCause) {
        let least_lag_us = self.least_lag_us().unwrap_or(0);
        let hold_us = (DECREASE_HOLD_US + least_lag_us) as f64 + self.queue_at_decrease_ms * 1e3;
        let grown = self.queue_ms > 1.5 * self.queue_at_decrease_ms + self.config.queue_aim_ms;
        if (now_us.saturating_sub(self.last_decrease_us) as f64) < hold_us && !grown {
            return;
        }
        // A queue a probe made is the probe's to measure: its measure sets the rate. A
        // longer one than a cluster could make is the link's.
        let probed = self.queue_ms < PROBE_QUEUE_MS
            && self
                .prober
                .last_sent_us
                .is_some_and(|t| now_us.saturating_sub(t) < least_lag_us + PROBE_QUEUE_US);
        if probed && cause != DecreaseCause::Loss {
            return;
        }
        let (lo, hi) = (self.config.min_kbit_s * 1e3, self.config.max_kbit_s * 1e3);
        // What got through is the link's capacity only where the link held the packets back
        // and the reports showed it; where the sender sent less than its target, or only the
        // reports are late, it says nothing of the link, and the rate comes down by a step.
        // And a queue that formed while the streams sent less than the estimate says the
        // link carries less than what they sent.
        let capacity = acked
            .filter(|_| self.link_limited && cause == DecreaseCause::Queue)
            .unwrap_or(self.target_bps)
            .min(self.sent_bps_over(now_us, true, SENT_WINDOW_US).max(lo));
        let through = capacity.min(self.target_bps);
        let drain = (self.queue_ms * 1e-3 / DRAIN_S).min(0.65);
        self.target_bps = (through * (0.9 - drain)).clamp(lo, hi);
        self.congested_bps = Some((now_us, capacity));
        self.last_decrease_us = now_us;
        self.queue_at_decrease_ms = self.queue_ms;
        self.stats.decreases += 1;
        *match cause {
            DecreaseCause::Queue => &mut self.stats.queue_decreases,
            DecreaseCause::Loss => &mut self.stats.loss_decreases,
            DecreaseCause::LateReports => &mut self.stats.late_report_decreases,
        } += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bottleneck of `bps` with a queue in front, as the machine's radio, then 250 ms on the
    /// air: each packet's arrival on the sender's clock, or `None` where the queue (at most
    /// `queue_ms`) is full.
    struct Bottleneck {
        bps: f64,
        queue_ms: f64,
        busy_until_us: f64,
    }

    impl Bottleneck {
        fn pass(&mut self, now_us: u64, bytes: usize) -> Option<u64> {
            let now = now_us as f64;
            if self.busy_until_us - now > self.queue_ms * 1e3 {
                return None;
            }
            self.busy_until_us = self.busy_until_us.max(now) + bytes as f64 * 8.0 / self.bps * 1e6;
            Some(self.busy_until_us as u64 + 250_000)
        }
    }

    /// A report: each packet's number and arrival.
    type Report = Vec<(u16, Option<i64>)>;

    /// The receiver's clock is 3 s ahead of the sender's.
    const OFFSET_US: i64 = 3_000_000;

    /// A sender that sends what the control allows, up to `demand_bps` (1200-byte packets),
    /// and the probes it asks for (300-byte padding at the cluster's rate), through a
    /// bottleneck of `bps_at`; the receiver reports every 50 ms what has arrived (and what a
    /// later packet shows lost), each report 250 ms on its way back. Each 100 ms's queue and
    /// target.
    fn run(
        config: RateConfig,
        demand_bps: f64,
        bps_at: impl Fn(u64) -> f64,
        seconds: u64,
    ) -> Vec<(u64, f64, f64)> {
        let mut rc = RateControl::new(config).unwrap();
        let mut link = Bottleneck {
            bps: bps_at(0),
            queue_ms: 500.0,
            busy_until_us: 0.0,
        };
        // (when the receiver knows of it, number, arrival)
        let mut air: VecDeque<(u64, u16, Option<i64>)> = VecDeque::new();
        let mut back: VecDeque<(u64, Report)> = VecDeque::new();
        let (mut credit, mut out) = (0.0, Vec::new());
        // The probe being sent: its cluster, packets left, the next one's time, their gap.
        let mut probe: Option<(u32, usize, f64, f64)> = None;
        for ms in 0..seconds * 1000 {
            let now = ms * 1000;
            link.bps = bps_at(now);
            let mut send = |bytes: usize, seq: u16| match link.pass(now, bytes) {
                Some(at) => air.push_back((at, seq, Some(at as i64 + OFFSET_US))),
                // Known lost once the packets behind it arrive: about now + 250 ms.
                None => air.push_back((now + 250_000, seq, None)),
            };
            credit += rc.target_bps().min(demand_bps) * 1e-3 / 8.0;
            while credit >= 1200.0 {
                credit -= 1200.0;
                let seq = rc.on_sent(now, 1200);
                send(1200, seq);
            }
            if probe.is_none()
                && let Some(c) = rc.probe_due(now)
            {
                let n = crate::packets_for(c.bytes, 300);
                probe = Some((c.id, n, now as f64, 300.0 * 8.0 / c.rate_bps * 1e6));
            }
            while let Some((id, left, at, gap)) = probe.as_mut()
                && *at <= now as f64 + 1000.0
            {
                let seq = rc.on_sent_probe(now, 300, *id);
                send(300, seq);
                *at += *gap;
                *left -= 1;
                if *left == 0 {
                    probe = None;
                }
            }
            if ms % 50 == 0 {
                let mut report = Vec::new();
                air.retain(|&(known, seq, arrival)| {
                    let arrived = known <= now;
                    if arrived {
                        report.push((seq, arrival));
                    }
                    !arrived
                });
                back.push_back((now + 250_000, report));
            }
            while back.front().is_some_and(|(t, _)| *t <= now) {
                let (_, r) = back.pop_front().unwrap();
                rc.on_report(now, &r);
            }
            rc.tick(now);
            if ms % 100 == 0 {
                let queue = (link.busy_until_us - now as f64).max(0.0) * 1e-3;
                out.push((now, queue, rc.target_bps()));
            }
        }
        out
    }

    /// 4 Mbit/s, 1 Mbit/s from 10 s to 25 s, 4 again.
    fn cut(t: u64) -> f64 {
        if (10_000_000..25_000_000).contains(&t) {
            1e6
        } else {
            4e6
        }
    }

    fn at(trace: &[(u64, f64, f64)], s: f64) -> (u64, f64, f64) {
        *trace.iter().find(|(t, ..)| *t as f64 * 1e-6 >= s).unwrap()
    }

    #[test]
    fn a_cut_brings_the_queue_back_under_the_aim_and_a_restore_the_rate_back() {
        let trace = run(RateConfig::default(), f64::INFINITY, cut, 35);
        let at = |s: f64| at(&trace, s);
        // Settled before the cut: near the capacity, the queue short.
        assert!(at(9.5).2 > 2.5e6, "before the cut {:?}", at(9.5));
        // Within 2 s of the cut the queue is back under 50 ms, and mostly stays there (the
        // probing for room brings it over now and then, for a report's round trip).
        let mut during: Vec<f64> = trace
            .iter()
            .filter(|(t, ..)| (12_000_000..25_000_000).contains(t))
            .map(|(_, q, _)| *q)
            .collect();
        during.sort_by(f64::total_cmp);
        let p90 = during[during.len() * 9 / 10];
        let worst = during[during.len() - 1];
        assert!(at(12.0).1 < 50.0, "2 s after the cut {:?}", at(12.0));
        assert!(
            p90 < 50.0 && worst < 100.0,
            "queue p90 {p90} ms, max {worst} ms"
        );
        // The rate back over 80 % of 4 Mbit/s within 5 s of the restore.
        assert!(at(30.0).2 > 3.2e6, "5 s after the restore {:?}", at(30.0));
    }

    #[test]
    fn streams_that_send_less_than_the_link_carries_find_its_room_by_probing() {
        // The streams want at most 1.6 Mbit/s (two cameras at their ceiling): only the
        // probes can show that the link carries 4.
        let probing = run(RateConfig::default(), 1.6e6, cut, 35);
        let at_p = |s: f64| at(&probing, s);
        assert!(at_p(9.5).2 > 3.2e6, "before the cut {:?}", at_p(9.5));
        assert!(at_p(12.0).1 < 50.0, "2 s after the cut {:?}", at_p(12.0));
        assert!(
            at_p(30.0).2 > 3.2e6,
            "5 s after the restore {:?}",
            at_p(30.0)
        );
        // The probes' own queue stays short.
        let worst = probing
            .iter()
            .filter(|(t, ..)| (12_000_000..25_000_000).contains(t))
            .map(|(_, q, _)| *q)
            .fold(0.0, f64::max);
        assert!(worst < 100.0, "queue during the cut up to {worst} ms");
        // Without probing, the estimate stays near what the streams send.
        let config = RateConfig {
            probing: false,
            ..RateConfig::default()
        };
        let plain = run(config, 1.6e6, cut, 35);
        assert!(at(&plain, 30.0).2 < 3.2e6, "{:?}", at(&plain, 30.0));
    }

    #[test]
    fn a_packet_that_left_by_another_way_counts_in_a_probes_measure_by_its_bytes_not_its_arrival() {
        let mut rc = RateControl::new(RateConfig::default()).unwrap();
        let c = rc.prober.start(0, 2.4e6);
        // Twenty 300-byte packets 1 ms apart (2.4 Mbit/s), arriving as sent; a depth datagram
        // sent among them by its own thread arrives 40 ms behind them. Its arrival says
        // nothing of the cluster's spacing (counted, the cluster would read as 960 kbit/s, a
        // link that held it back), but its bytes went beside the cluster's: 1200 bytes over
        // the cluster's 19 ms is another 505 kbit/s of room.
        let mut report = Vec::new();
        for k in 0..20u64 {
            let seq = rc.on_sent_probe(k * 1000, 300, c.id);
            report.push((seq, Some(250_000 + k as i64 * 1000)));
            if k == 10 {
                let seq = rc.on_sent_apart(k * 1000 + 500, 1200);
                report.push((seq, Some(300_000)));
            }
        }
        rc.on_report(600_000, &report);
        let p = rc.probe_stats();
        assert_eq!(p.measured, 1);
        let expected = 2400.0 + 1200.0 * 8.0 / 19.0;
        assert!((p.last_kbit_s - expected).abs() < 150.0, "{p:?}");
    }

    #[test]
    fn a_packet_reported_missing_and_then_arrived_is_not_lost() {
        let mut rc = RateControl::new(RateConfig::default()).unwrap();
        for k in 0..6 {
            rc.on_sent(k * 1000, 1200);
        }
        // 2 arrives after 3 and 4 (another stream's way through the air); 5 never does.
        rc.on_report(
            300_000,
            &[
                (0, Some(250_000)),
                (1, Some(251_000)),
                (2, None),
                (3, Some(253_000)),
                (4, Some(254_000)),
            ],
        );
        rc.on_report(
            350_000,
            &[(2, Some(290_000)), (3, None), (4, None), (5, None)],
        );
        assert_eq!(rc.stats().lost, 0, "nothing is lost before the window");
        rc.on_report(400_000, &[]);
        rc.on_report(620_000, &[]);
        let s = rc.stats();
        // 3 and 4 were reported once arrived, and are not lost for a later report's gap.
        assert_eq!((s.acked, s.lost, s.repeated), (5, 1, 2), "{s:?}");
    }

    #[test]
    fn reports_of_packets_never_sent_or_from_another_clock_are_counted_not_believed() {
        let mut rc = RateControl::new(RateConfig::default()).unwrap();
        for k in 0..10 {
            rc.on_sent(k * 1000, 1200);
        }
        let before = rc.target_bps();
        // Number 500 was never sent; 3 arrives 20 s before it was sent.
        rc.on_report(20_000, &[(0, Some(300_000)), (500, Some(301_000))]);
        rc.on_report(21_000, &[(3, Some(-20_000_000))]);
        // 0 again: a report out of order or repeated.
        rc.on_report(22_000, &[(0, Some(300_000))]);
        let s = rc.stats();
        assert_eq!((s.acked, s.unknown, s.absurd, s.repeated), (1, 1, 1, 1));
        assert!(
            rc.target_bps() >= before * 0.99,
            "a bad report moved the rate"
        );
        assert!(
            RateConfig {
                min_kbit_s: -1.0,
                ..RateConfig::default()
            }
            .validate()
            .unwrap_err()
            .starts_with("min_kbit_s = -1")
        );
    }
}
