//! The link conditioner: a slow link in each direction — one-way delay, jitter, loss,
//! duplication and reordering, seeded — for the simulator, the demo and the tests (the
//! kernel's netem is not available everywhere, and is not deterministic).

use std::collections::VecDeque;
use std::time::Duration;

use rand::rngs::StdRng;
use rand::{Rng as _, SeedableRng as _};
use serde::{Deserialize, Serialize};

use crate::clock::Clock;
use crate::protocol::Message;
use crate::transport::{LinkError, LinkStats, Transport};

/// Impairments of one direction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Impairment {
    pub delay_ms: f64,
    /// Uniform jitter ±`jitter_ms` around the delay.
    pub jitter_ms: f64,
    /// Probability that a message is lost; with `loss_burst_ms`, the long-run share lost.
    pub loss: f64,
    /// Losses in bursts instead of one by one (Gilbert's model, in time so that every flow
    /// through the direction sees the same bursts): a bad state, in which everything is lost,
    /// lasts this long on average, and comes as often as `loss` needs. 0: independent losses.
    pub loss_burst_ms: f64,
    /// Probability that a message is delivered twice.
    pub duplicate: f64,
    /// Probability that a message may overtake earlier ones (otherwise jitter keeps order).
    pub reorder: f64,
    /// Probability, per message, that a delay burst starts (a radio fade): for `burst_ms`
    /// nothing gets through, then everything held comes at once.
    pub burst_probability: f64,
    pub burst_ms: f64,
}

impl Impairment {
    pub fn delay(delay_ms: f64) -> Self {
        Self {
            delay_ms,
            ..Self::default()
        }
    }

    /// Checks the numbers; names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v, hi) in [
            ("delay_ms", self.delay_ms, 60_000.0),
            ("jitter_ms", self.jitter_ms, 60_000.0),
            ("loss", self.loss, 1.0),
            ("duplicate", self.duplicate, 1.0),
            ("reorder", self.reorder, 1.0),
            ("burst_probability", self.burst_probability, 1.0),
            ("burst_ms", self.burst_ms, 60_000.0),
            ("loss_burst_ms", self.loss_burst_ms, 60_000.0),
        ] {
            if !(v.is_finite() && (0.0..=hi).contains(&v)) {
                return Err(format!("{name} = {v} is outside [0, {hi}]"));
            }
        }
        if self.loss_burst_ms > 0.0 && self.loss >= 1.0 {
            return Err(format!(
                "loss = {} with loss_burst_ms: bursts need a share below 1",
                self.loss
            ));
        }
        if self.jitter_ms > self.delay_ms {
            return Err(format!(
                "jitter_ms {} exceeds delay_ms {}",
                self.jitter_ms, self.delay_ms
            ));
        }
        Ok(())
    }
}

// Its counters are part of the link's (`transport::LinkStats`), which they are defined beside.
pub use crate::transport::ConditionerStats;

/// Messages in flight in one direction, released at their due time: the link's messages, or
/// any other datagram (a camera's RTP packets) that shares the link's impairment.
#[derive(Debug)]
pub struct DelayLine<M = Message> {
    impairment: Impairment,
    rng: StdRng,
    queue: VecDeque<(u64, M)>,
    capacity: usize,
    last_release_us: u64,
    /// The end of the delay burst in progress, if one is.
    burst_until_us: u64,
    /// Bursty loss: whether the link is in its bad state, and until when it stays in it.
    losing: bool,
    state_until_us: u64,
    stats: ConditionerStats,
    /// The radio the direction's flows share, where its capacity is modelled: a message
    /// waits in its queue and takes its size over the rate before the delay begins.
    radio: Option<crate::radio::SharedRadio>,
}

impl<M: Clone> DelayLine<M> {
    pub fn new(impairment: Impairment, seed: u64, capacity: usize) -> Self {
        Self {
            impairment,
            rng: StdRng::seed_from_u64(seed),
            queue: VecDeque::with_capacity(capacity),
            capacity,
            last_release_us: 0,
            burst_until_us: 0,
            // Bad until 0: the first message starts a good stretch.
            losing: true,
            state_until_us: 0,
            stats: ConditionerStats::default(),
            radio: None,
        }
    }

    /// The same, its messages sent through `radio`, which other flows may share. A radio
    /// without a rate takes nothing away: the line is left exactly as it was.
    #[must_use]
    pub fn through(mut self, radio: crate::radio::SharedRadio) -> Self {
        if radio.lock().is_ok_and(|r| r.limited()) {
            self.radio = Some(radio);
        }
        self
    }

    pub fn stats(&self) -> ConditionerStats {
        self.stats
    }

    fn release_time(&mut self, now_us: u64) -> u64 {
        let i = &self.impairment;
        let jitter = if i.jitter_ms > 0.0 {
            self.rng.random_range(-i.jitter_ms..=i.jitter_ms)
        } else {
            0.0
        };
        let mut t = now_us + ((i.delay_ms + jitter).max(0.0) * 1000.0) as u64;
        if now_us < self.burst_until_us {
            // Held through the fade, then released with the rest.
            t = t.max(self.burst_until_us + (i.delay_ms * 1000.0) as u64);
        }
        let may_overtake = i.reorder > 0.0 && self.rng.random_bool(i.reorder);
        if may_overtake {
            t
        } else {
            t.max(self.last_release_us)
        }
    }

    fn insert(&mut self, at_us: u64, msg: M) {
        if self.queue.len() >= self.capacity {
            self.stats.overflowed += 1;
            return;
        }
        self.last_release_us = self.last_release_us.max(at_us);
        // Keep the queue sorted by release time; equal times keep their order.
        let pos = self.queue.partition_point(|(t, _)| *t <= at_us);
        self.queue.insert(pos, (at_us, msg));
    }

    /// Whether a message sent at `now_us` is lost: independently with probability `loss`, or
    /// in the bad state of the loss bursts, whose stretches (exponential, good ones as long as
    /// the share lost needs) are drawn as time passes.
    fn lost(&mut self, now_us: u64) -> bool {
        let i = self.impairment;
        if i.loss <= 0.0 {
            return false;
        }
        if i.loss_burst_ms <= 0.0 {
            return self.rng.random_bool(i.loss);
        }
        while now_us >= self.state_until_us {
            self.losing = !self.losing;
            let mean_ms = if self.losing {
                i.loss_burst_ms
            } else {
                i.loss_burst_ms * (1.0 - i.loss) / i.loss
            };
            let u: f64 = self.rng.random();
            let stretch_us = (-mean_ms * 1000.0 * (1.0 - u).ln()).max(1.0) as u64;
            self.state_until_us =
                self.state_until_us.max(now_us.saturating_sub(stretch_us)) + stretch_us;
        }
        self.losing
    }

    /// Takes a message in at `now_us` (one that costs the radio nothing: without a radio).
    pub fn push(&mut self, now_us: u64, msg: M) {
        self.push_sized(now_us, msg, 0);
    }

    /// Takes `msg` in at `now_us` as [`Self::push_sized`] does, its size on the air by
    /// `size`, worked out only where a radio has a rate to spend it on (nothing is worked out
    /// for nothing).
    pub fn push_on_air(&mut self, now_us: u64, msg: M, size: impl FnOnce(&M) -> usize) {
        let bytes = if self.radio.is_some() { size(&msg) } else { 0 };
        self.push_sized(now_us, msg, bytes);
    }

    /// Takes a message of `bytes` on the wire in at `now_us`: through the radio's queue
    /// first, where there is one, then the air's loss and delay from when it has been sent.
    pub fn push_sized(&mut self, now_us: u64, msg: M, bytes: usize) {
        let sent_us = match &self.radio {
            Some(r) => match r.lock().map(|mut r| r.send(now_us, bytes)) {
                Ok(Some(t)) => t,
                Ok(None) | Err(_) => {
                    self.stats.radio_dropped += 1;
                    return;
                }
            },
            None => now_us,
        };
        self.push_at(sent_us, msg);
    }

    fn push_at(&mut self, now_us: u64, msg: M) {
        let i = self.impairment;
        if self.lost(now_us) {
            self.stats.lost += 1;
            return;
        }
        if i.burst_probability > 0.0
            && now_us >= self.burst_until_us
            && self.rng.random_bool(i.burst_probability)
        {
            self.burst_until_us = now_us + (i.burst_ms * 1000.0) as u64;
            self.stats.bursts += 1;
        }
        let t = self.release_time(now_us);
        if i.duplicate > 0.0 && self.rng.random_bool(i.duplicate) {
            self.stats.duplicated += 1;
            self.insert(t, msg.clone());
            let t2 = self.release_time(now_us);
            self.insert(t2, msg);
        } else {
            self.insert(t, msg);
        }
    }

    /// The next message due at or before `now_us`.
    pub fn pop_due(&mut self, now_us: u64) -> Option<M> {
        if self.queue.front().is_some_and(|(t, _)| *t <= now_us) {
            self.stats.delivered += 1;
            return self.queue.pop_front().map(|(_, m)| m);
        }
        None
    }

    pub fn next_due_us(&self) -> Option<u64> {
        self.queue.front().map(|(t, _)| *t)
    }

    pub fn in_flight(&self) -> usize {
        self.queue.len()
    }
}

/// What a message takes on the air: its sealed frame in a UDP datagram.
pub fn message_bytes(msg: &Message) -> usize {
    let mut frame = [0u8; crate::framing::MAX_ENCODED];
    let plain = crate::framing::encode(msg, &mut frame);
    crate::radio::on_air_bytes(plain + crate::auth::COUNTER_LEN + crate::auth::TAG_LEN)
}

/// A transport seen through a conditioned link: what is sent waits in the uplink delay line,
/// what arrives waits in the downlink one. It must be polled (`recv`) to move messages.
#[derive(Debug)]
pub struct Conditioned<T, C> {
    inner: T,
    clock: C,
    outbound: DelayLine,
    inbound: DelayLine,
}

impl<T: Transport, C: Clock> Conditioned<T, C> {
    pub fn new(inner: T, clock: C, outbound: Impairment, inbound: Impairment, seed: u64) -> Self {
        Self {
            inner,
            clock,
            outbound: DelayLine::new(outbound, seed, 4096),
            inbound: DelayLine::new(inbound, seed ^ 0x9e37_79b9_7f4a_7c15, 4096),
        }
    }

    /// The same, what it sends taking its turn in `outbound`'s queue and what arrives in
    /// `inbound`'s (the radio each direction shares with the other flows that cross it).
    #[must_use]
    pub fn through(
        mut self,
        outbound: crate::radio::SharedRadio,
        inbound: crate::radio::SharedRadio,
    ) -> Self {
        self.outbound = self.outbound.through(outbound);
        self.inbound = self.inbound.through(inbound);
        self
    }

    pub fn inner(&self) -> &T {
        &self.inner
    }

    fn flush_outbound(&mut self, now: u64) -> Result<(), LinkError> {
        while let Some(m) = self.outbound.pop_due(now) {
            self.inner.send(&m)?;
        }
        Ok(())
    }
}

impl<T: Transport, C: Clock> Transport for Conditioned<T, C> {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        let now = self.clock.now_us();
        self.outbound.push_on_air(now, *msg, message_bytes);
        self.flush_outbound(now)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError> {
        let start = self.clock.now_us();
        let deadline = start + timeout.as_micros() as u64;
        loop {
            let now = self.clock.now_us();
            self.flush_outbound(now)?;
            if let Some(m) = self.inbound.pop_due(now) {
                return Ok(Some(m));
            }
            // Wait on the wire until the next thing is due on either side, or the deadline;
            // past the deadline (a zero timeout: a poll) it still takes what has arrived.
            let next = [
                self.inbound.next_due_us(),
                self.outbound.next_due_us(),
                Some(deadline),
            ]
            .into_iter()
            .flatten()
            .min()
            .unwrap_or(deadline);
            let wait = if now >= deadline {
                Duration::ZERO
            } else {
                Duration::from_micros(next.saturating_sub(now).max(1).min(deadline - now))
            };
            if let Some(m) = self.inner.recv(wait)? {
                let at = self.clock.now_us();
                self.inbound.push_on_air(at, m, message_bytes);
            }
            if now >= deadline {
                return Ok(self.inbound.pop_due(self.clock.now_us()));
            }
        }
    }

    fn stats(&self) -> LinkStats {
        let mut s = self.inner.stats();
        s.uplink = Some(self.outbound.stats());
        s.downlink = Some(self.inbound.stats());
        s
    }

    fn standing(&mut self) -> Option<String> {
        self.inner.standing()
    }
}

#[cfg(test)]
mod tests {
    /// Losses in bursts: the share lost is the one asked for, in runs of about the mean burst
    /// (at 1 kHz, 30 ms of loss is 30 messages), where independent losses come one by one.
    #[test]
    fn bursty_loss_loses_the_share_asked_for_in_runs_of_the_burst_length() {
        let runs = |burst_ms: f64| {
            let imp = Impairment {
                loss: 0.02,
                loss_burst_ms: burst_ms,
                ..Impairment::default()
            };
            imp.validate().unwrap();
            let mut line = DelayLine::<u32>::new(imp, 7, 8);
            let (mut lost, mut runs, mut in_run) = (0u32, 0u32, false);
            for k in 0..2_000_000u64 {
                let before = line.stats().lost;
                line.push(k * 1000, 0);
                let now_lost = line.stats().lost > before;
                lost += u32::from(now_lost);
                runs += u32::from(now_lost && !in_run);
                in_run = now_lost;
                while line.pop_due(u64::MAX).is_some() {}
            }
            (
                f64::from(lost) / 2e6,
                f64::from(lost) / f64::from(runs.max(1)),
            )
        };
        let (share, run) = runs(30.0);
        assert!((share - 0.02).abs() < 0.004, "{share}");
        assert!((20.0..40.0).contains(&run), "mean run {run} messages");
        let (share, run) = runs(0.0);
        assert!((share - 0.02).abs() < 0.001, "{share}");
        assert!(run < 1.1, "mean run {run} messages");
        let bad = Impairment {
            loss: 1.0,
            loss_burst_ms: 30.0,
            ..Impairment::default()
        };
        assert!(bad.validate().unwrap_err().contains("loss_burst_ms"));
    }

    use super::*;
    use crate::protocol::Heartbeat;

    fn hb(seq: u32) -> Message {
        Message::Heartbeat(Heartbeat { seq, time_us: 0 })
    }

    fn seq(m: Message) -> u32 {
        match m {
            Message::Heartbeat(h) => h.seq,
            _ => u32::MAX,
        }
    }

    /// A link whose messages are all there at once.
    struct Waiting(VecDeque<Message>);

    impl Transport for Waiting {
        fn send(&mut self, _: &Message) -> Result<(), LinkError> {
            Ok(())
        }
        fn recv(&mut self, _: Duration) -> Result<Option<Message>, LinkError> {
            Ok(self.0.pop_front())
        }
        fn stats(&self) -> LinkStats {
            LinkStats::default()
        }
    }

    #[test]
    fn a_zero_timeout_polls_the_link_underneath_and_delays_what_it_finds() {
        let clock = crate::clock::ManualClock::default();
        let inner = Waiting(VecDeque::from([hb(1), hb(2)]));
        let delay = Impairment::delay(50.0);
        let mut c = Conditioned::new(inner, clock.clone(), delay, delay, 1);
        // Polled: taken off the wire, held for its delay.
        assert!(c.recv(Duration::ZERO).unwrap().is_none());
        assert!(c.recv(Duration::ZERO).unwrap().is_none());
        clock.advance_us(50_000);
        assert_eq!(c.recv(Duration::ZERO).unwrap().map(seq), Some(1));
        assert_eq!(c.recv(Duration::ZERO).unwrap().map(seq), Some(2));
    }

    #[test]
    fn fixed_delay_releases_exactly_on_time_and_in_order() {
        let mut d = DelayLine::new(Impairment::delay(250.0), 1, 64);
        for k in 0..10 {
            d.push(k * 10_000, hb(k as u32));
        }
        assert!(d.pop_due(249_999).is_none());
        assert_eq!(d.pop_due(250_000).map(seq), Some(0));
        assert!(d.pop_due(259_999).is_none());
        let rest: Vec<u32> = (0..20)
            .filter_map(|k| d.pop_due(260_000 + k * 10_000))
            .map(seq)
            .collect();
        assert_eq!(rest, (1..10).collect::<Vec<_>>());
    }

    #[test]
    fn loss_duplication_and_reordering_follow_their_rates_and_the_seed() {
        let imp = Impairment {
            delay_ms: 100.0,
            jitter_ms: 40.0,
            loss: 0.05,
            duplicate: 0.02,
            reorder: 0.5,
            ..Impairment::default()
        };
        let run = |seed| {
            let mut d = DelayLine::new(imp, seed, 100_000);
            for k in 0..20_000u64 {
                d.push(k * 1000, hb(k as u32));
            }
            let out: Vec<u32> = (0..40_000u64)
                .flat_map(|t| {
                    let mut v = Vec::new();
                    while let Some(m) = d.pop_due(t * 1000) {
                        v.push(seq(m));
                    }
                    v
                })
                .collect();
            (d.stats(), out)
        };
        let (s, out) = run(7);
        assert_eq!(run(7).1, out, "same seed, same run");
        let lost = s.lost as f64 / 20_000.0;
        let dup = s.duplicated as f64 / 20_000.0;
        assert!((lost - 0.05).abs() < 0.01, "{lost}");
        assert!((dup - 0.02).abs() < 0.006, "{dup}");
        let inversions = out.windows(2).filter(|w| w[1] < w[0]).count();
        assert!(inversions > 100, "reordering happened: {inversions}");
    }

    #[test]
    fn without_reorder_jitter_keeps_order() {
        let imp = Impairment {
            delay_ms: 100.0,
            jitter_ms: 40.0,
            ..Impairment::default()
        };
        let mut d = DelayLine::new(imp, 3, 100_000);
        for k in 0..5000u64 {
            d.push(k * 1000, hb(k as u32));
        }
        let out: Vec<u32> = (0..10_000u64)
            .filter_map(|t| d.pop_due(t * 1000))
            .map(seq)
            .collect();
        assert!(out.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn bad_impairments_are_refused_with_the_field() {
        assert!(
            Impairment {
                loss: 1.5,
                ..Impairment::default()
            }
            .validate()
            .unwrap_err()
            .contains("loss")
        );
        assert!(
            Impairment {
                delay_ms: f64::NAN,
                ..Impairment::default()
            }
            .validate()
            .unwrap_err()
            .contains("delay_ms")
        );
        assert!(
            Impairment {
                delay_ms: 10.0,
                jitter_ms: 20.0,
                ..Impairment::default()
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn a_delay_burst_holds_everything_then_releases_it_at_once() {
        let imp = Impairment {
            delay_ms: 10.0,
            burst_probability: 1.0,
            burst_ms: 500.0,
            ..Impairment::default()
        };
        let mut d = DelayLine::new(imp, 1, 1000);
        // One message a millisecond for 100 ms, all inside the burst the first one began.
        for k in 0..100u64 {
            d.push(k * 1000, hb(k as u32));
        }
        assert!(
            d.pop_due(509_000).is_none(),
            "nothing gets through the fade"
        );
        let mut out = Vec::new();
        while let Some(m) = d.pop_due(510_000) {
            out.push(m);
        }
        assert_eq!(out.len(), 100, "everything held comes at once, in order");
        assert_eq!(d.stats().bursts, 1);
    }

    #[test]
    fn flows_through_one_radio_queue_behind_each_other_and_a_full_queue_drops_the_latecomers() {
        use crate::radio::{Radio, RadioConfig};
        // 1000 kbit/s with 200 ms of queue, 250 ms each way.
        let radio = Radio::new(RadioConfig {
            kbit_s: 1000.0,
            queue_ms: 200.0,
            changes: Vec::new(),
        })
        .unwrap()
        .shared();
        let imp = Impairment::delay(250.0);
        let mut video = DelayLine::<u32>::new(imp, 1, 1024).through(radio.clone());
        let mut telemetry = DelayLine::<u32>::new(imp, 2, 1024).through(radio.clone());
        let mut alone = DelayLine::<u32>::new(imp, 3, 1024);
        // A picture of 30 packets of 1250 bytes (10 ms each on the air) handed over at once,
        // then one telemetry sample.
        for k in 0..30 {
            video.push_sized(0, k, 1250);
        }
        telemetry.push_sized(0, 99, 100);
        alone.push_sized(0, 99, 100);
        // The queue held 200 ms: 21 packets went, 9 were dropped at its tail, and so was the
        // sample behind them; one 15 ms later waits for the 21 (until 210 ms) and takes its
        // own 0.8 ms on the air.
        assert_eq!(video.stats().radio_dropped, 9);
        assert_eq!(video.in_flight(), 21);
        assert_eq!(
            telemetry.stats().radio_dropped,
            1,
            "the queue was full for it too"
        );
        let mut telemetry = DelayLine::<u32>::new(imp, 2, 1024).through(radio.clone());
        telemetry.push_sized(15_000, 7, 100);
        assert_eq!(telemetry.next_due_us(), Some(210_000 + 800 + 250_000));
        assert_eq!(
            alone.next_due_us(),
            Some(250_000),
            "without the radio: the delay alone"
        );
        assert_eq!(radio.lock().unwrap().stats().sent, 22);
    }
}
