//! Probing for room: a sender whose streams send less than the estimate (a picture that
//! changes little, encoders at their ceiling) never shows the link's capacity, so after a cut
//! the estimate would stay low long after the link came back. Now and then, while the queue is
//! empty, the sender sends a short cluster of padding at twice the estimate (libwebrtc's
//! application-limited probing); the rate at which everything sent while the cluster went out
//! arrived (its padding and the streams' packets between) is a measurement of the room, and
//! the estimate rises to it. A cluster that got through whole at its rate is
//! followed at once by one at twice that, until the link or the ceiling stops it.

/// A cluster to send now: about `bytes` of padding at `rate_bps`, its packets marked `id`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbeCluster {
    pub id: u32,
    pub rate_bps: f64,
    pub bytes: usize,
}

/// What probing did.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ProbeStats {
    /// Clusters sent, and those whose reports measured a rate.
    pub clusters: u64,
    pub measured: u64,
    /// The last measured rate (kbit/s).
    pub last_kbit_s: f64,
    /// Packets and bytes of padding sent.
    pub packets: u64,
    pub bytes: u64,
}

/// A cluster lasts at least this long and has at least this many packets: shorter, the
/// report's resolution (250 µs) and the air's jitter make the rate up, and fewer, the jitter
/// hides the floor of the delays (a slow cluster lasts longer instead).
const CLUSTER_US: f64 = 80_000.0;
const CLUSTER_PACKETS: usize = 20;
/// A cluster is measured once this share of its packets is reported arrived.
const ARRIVED_SHARE: f64 = 0.8;
/// Probing at most this often, unless the last cluster got through at its rate: while the
/// streams send less than the estimate, and while they fill it (then the growth finds room,
/// slowly near the last decrease's rate, and a probe costs a short queue).
pub(crate) const PROBE_EVERY_US: u64 = 2_000_000;
pub(crate) const PROBE_EVERY_BUSY_US: u64 = 4_000_000;
/// After a cluster that met the link's capacity, the next waits this long: the link is full.
const PROBE_AFTER_FULL_US: u64 = 5_000_000;
/// A cluster got through where it arrived at this share of its rate: probe further.
const GOT_THROUGH: f64 = 0.8;

/// The packets a cluster of `bytes` is sent as, each at most `packet_bytes`.
pub fn packets_for(bytes: usize, packet_bytes: usize) -> usize {
    bytes.div_ceil(packet_bytes.max(1)).max(CLUSTER_PACKETS)
}

/// One cluster as sent, and its packets' arrivals as reported.
#[derive(Debug)]
struct Flight {
    id: u32,
    rate_bps: f64,
    sent_us: u64,
    /// Its last padding packet's send.
    last_sent_us: u64,
    /// Every packet sent while it went out, as reported: (send on the sender's clock,
    /// arrival on the receiver's, bytes).
    arrivals: Vec<(u64, i64, u32)>,
    /// The packets of the streams that leave by ways of their own (the depth's), sent while it
    /// went out: (send, bytes). They share the link with it but not its order.
    apart: Vec<(u64, u32)>,
    /// Its own padding packets: reported arrived, lost, and sent.
    arrived: usize,
    lost: usize,
    sent: usize,
}

/// The prober's state: the cluster in flight, and when the last ended.
#[derive(Debug, Default)]
pub(crate) struct Prober {
    next_id: u32,
    flight: Option<Flight>,
    last_end_us: Option<u64>,
    /// The last cluster got through at its rate: the next may follow at once; or it met the
    /// link's capacity: the next waits longer.
    pub(crate) further: bool,
    found_full: bool,
    /// When the last padding packet went.
    pub(crate) last_sent_us: Option<u64>,
    pub(crate) stats: ProbeStats,
}

impl Prober {
    /// Whether a cluster may start at `now_us`: none in flight (or the last given up on after
    /// `give_up_us`), and the last `every_us` ago unless it asked for a further one.
    pub(crate) fn may_start(&mut self, now_us: u64, give_up_us: u64, every_us: u64) -> bool {
        if let Some(f) = &self.flight {
            if now_us.saturating_sub(f.sent_us) < give_up_us {
                return false;
            }
            self.flight = None;
            self.further = false;
            self.last_end_us = Some(now_us);
        }
        let every_us = if self.found_full {
            every_us.max(PROBE_AFTER_FULL_US)
        } else {
            every_us
        };
        self.further
            || self
                .last_end_us
                .is_none_or(|t| now_us.saturating_sub(t) >= every_us)
    }

    /// A cluster of padding at `rate_bps` starts at `now_us`.
    pub(crate) fn start(&mut self, now_us: u64, rate_bps: f64) -> ProbeCluster {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        self.flight = Some(Flight {
            id,
            rate_bps,
            sent_us: now_us,
            last_sent_us: now_us,
            arrivals: Vec::new(),
            apart: Vec::new(),
            arrived: 0,
            lost: 0,
            sent: 0,
        });
        self.further = false;
        self.stats.clusters += 1;
        ProbeCluster {
            id,
            rate_bps,
            bytes: (rate_bps * CLUSTER_US * 1e-6 / 8.0) as usize,
        }
    }

    /// A padding packet of cluster `id` went out at `send_us`.
    pub(crate) fn on_sent(&mut self, id: u32, send_us: u64, bytes: usize) {
        if let Some(f) = self.flight.as_mut().filter(|f| f.id == id) {
            f.sent += 1;
            f.last_sent_us = f.last_sent_us.max(send_us);
        }
        self.last_sent_us = self.last_sent_us.max(Some(send_us));
        self.stats.packets += 1;
        self.stats.bytes += bytes as u64;
    }

    /// A packet of `bytes` of a stream that leaves by a way of its own went out at `send_us`.
    pub(crate) fn on_sent_apart(&mut self, send_us: u64, bytes: u32) {
        if let Some(f) = self.flight.as_mut()
            && send_us >= f.sent_us
        {
            f.apart.push((send_us, bytes));
        }
    }

    /// A packet of `bytes` sent at `send_us` (padding of cluster `probe`, or a stream's) was
    /// reported arrived at `arrival_us` (`None`: reported lost).
    pub(crate) fn on_reported(
        &mut self,
        probe: Option<u32>,
        send_us: u64,
        arrival_us: Option<i64>,
        bytes: u32,
    ) {
        let Some(f) = self.flight.as_mut() else {
            return;
        };
        let own = probe == Some(f.id);
        if let Some(a) = arrival_us
            && (f.sent_us..=f.last_sent_us).contains(&send_us)
            && (own || probe.is_none())
        {
            f.arrivals.push((send_us, a, bytes));
        }
        match (own, arrival_us) {
            (true, Some(_)) => f.arrived += 1,
            (true, None) => f.lost += 1,
            _ => {}
        }
    }

    /// What the cluster in flight measured, once enough of it is reported; the cluster is
    /// then done.
    pub(crate) fn measured(&mut self, now_us: u64) -> Option<Measure> {
        let f = self.flight.as_ref()?;
        let needed = ((f.sent.max(1) as f64) * ARRIVED_SHARE).ceil() as usize;
        if f.arrived < needed || f.arrived + f.lost < f.sent {
            return None;
        }
        let f = self.flight.take()?;
        self.last_end_us = Some(now_us);
        let mut m = cluster_rate(&f.arrivals)?;
        // What the streams apart sent while it went out took the link's room beside it.
        let span_us = f.last_sent_us.saturating_sub(f.sent_us);
        if span_us > 0 {
            let apart: u64 = f
                .apart
                .iter()
                .filter(|(t, _)| *t <= f.last_sent_us)
                .map(|(_, b)| u64::from(*b))
                .sum();
            m.bps += apart as f64 * 8.0 / (span_us as f64 * 1e-6);
        }
        self.stats.measured += 1;
        self.stats.last_kbit_s = m.bps * 1e-3;
        self.further = !m.at_capacity && m.bps >= GOT_THROUGH * f.rate_bps;
        self.found_full = m.at_capacity;
        Some(m)
    }
}

/// What a probe cluster measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Measure {
    pub(crate) bps: f64,
    /// It arrived slower than it was sent: `bps` is the link's capacity.
    pub(crate) at_capacity: bool,
}

/// What a cluster's arrivals show: the least of the rate it was sent at and the rate it
/// arrived at, each over its packets less the one that opened (or closed) its span. The air
/// keeps order, so a packet held by its jitter holds those behind it: a dense cluster's first
/// packets arrive early and the rest near the jitter's top, in a sawtooth. The rate it arrived
/// at is taken past its first quarter, where only the sawtooth's depth (a few ms against the
/// cluster's tens) is left of the jitter.
fn cluster_rate(arrivals: &[(u64, i64, u32)]) -> Option<Measure> {
    let mut a = arrivals.to_vec();
    a.sort_by_key(|p| p.0);
    if a.len() < 8 {
        return None;
    }
    let send_span_us = a[a.len() - 1].0 - a[0].0;
    let settled = &a[a.len() / 4..];
    let first = settled.iter().min_by_key(|p| p.1)?;
    let arrival_span_us = settled.iter().map(|p| p.1).max()? - first.1;
    // Spans under a millisecond are the report's resolution, not a rate.
    if send_span_us < 1000 || arrival_span_us < 1000 {
        return None;
    }
    let total: u64 = a.iter().map(|p| u64::from(p.2)).sum();
    let send_bps =
        (total - u64::from(a[a.len() - 1].2)) as f64 * 8.0 / (send_span_us as f64 * 1e-6);
    let settled_bytes: u64 = settled.iter().map(|p| u64::from(p.2)).sum();
    let arrival_bps =
        (settled_bytes - u64::from(first.2)) as f64 * 8.0 / (arrival_span_us as f64 * 1e-6);
    Some(Measure {
        bps: send_bps.min(arrival_bps),
        at_capacity: arrival_bps < LINK_LIMITED * send_bps,
    })
}

/// Arriving slower than this share of the send rate is the link's doing, not the jitter's.
const LINK_LIMITED: f64 = 0.8;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cluster_through_a_narrower_link_measures_the_link() {
        // Ten 1000-byte packets sent 1 ms apart (8 Mbit/s), arriving 2 ms apart (4 Mbit/s).
        let arrivals: Vec<_> = (0..10u64)
            .map(|k| (k * 1000, 5_000_000 + 2000 * k as i64, 1000))
            .collect();
        let r = cluster_rate(&arrivals).unwrap();
        assert!((r.bps - 4e6).abs() < 1e3 && r.at_capacity, "{r:?}");
        // Arriving as sent: the send rate.
        let arrivals: Vec<_> = (0..10u64)
            .map(|k| (k * 1000, 5_000_000 + 1000 * k as i64, 1000))
            .collect();
        let r = cluster_rate(&arrivals).unwrap();
        assert!((r.bps - 8e6).abs() < 1e3 && !r.at_capacity, "{r:?}");
        // All at one instant: no rate at all.
        assert!(cluster_rate(&[(0, 9, 1000); 8]).is_none());
        // Through ±20 ms of jitter (order kept, as the air does): the arrivals scatter over
        // three times the cluster's span, and still it got through at its rate.
        let mut seed = 7u64;
        let mut last = 0i64;
        let arrivals: Vec<_> = (0..60u64)
            .map(|k| {
                seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                let jitter = ((seed >> 33) % 40_001) as i64 - 20_000;
                last = last.max(k as i64 * 333 + 250_000 + jitter);
                (k * 333, last, 300)
            })
            .collect();
        let r = cluster_rate(&arrivals).unwrap();
        assert!(!r.at_capacity && (r.bps - 7.2e6).abs() < 0.1e6, "{r:?}");
        // Sent at 5 Mbit/s into a 4 Mbit/s link, through the same jitter: the floor rises
        // with the queue, and the link is found within a quarter.
        let (mut busy, mut last) = (0.0f64, 0i64);
        let arrivals: Vec<_> = (0..100u64)
            .map(|k| {
                seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                let jitter = ((seed >> 33) % 40_001) as i64 - 20_000;
                let send = k * 480;
                busy = busy.max(send as f64) + 600.0;
                last = last.max(busy as i64 + 250_000 + jitter);
                (send, last, 300)
            })
            .collect();
        let r = cluster_rate(&arrivals).unwrap();
        assert!(r.at_capacity && (r.bps - 4e6).abs() < 1e6, "{r:?}");
    }

    #[test]
    fn a_cluster_is_measured_once_reported_and_given_up_on_when_not() {
        let mut p = Prober::default();
        assert!(p.may_start(0, 1_000_000, PROBE_EVERY_US));
        let c = p.start(0, 1e6);
        assert_eq!(c.bytes, 10_000);
        for k in 0..10u64 {
            p.on_sent(c.id, k * 4000, 1000);
        }
        for k in 0..9u64 {
            p.on_reported(Some(c.id), k * 4000, Some(100_000 + 4000 * k as i64), 1000);
        }
        // A stream's packet sent between counts; one sent after the cluster does not.
        p.on_reported(None, 10_000, Some(110_000), 1000);
        p.on_reported(None, 50_000, Some(150_000), 1000);
        // Nine of ten arrived: more are owed (one may only be late).
        assert_eq!(p.measured(300_000), None);
        p.on_reported(Some(c.id), 36_000, None, 1000);
        let r = p.measured(300_000).unwrap().bps;
        // 10 000 bytes less the last over 32 ms sent, arriving as sent.
        assert!((r - 2.25e6).abs() < 1e3, "{r}");
        // It got through at its rate: the next may follow at once.
        assert!(p.may_start(300_000, 1_000_000, PROBE_EVERY_US));
        // One never reported stops probing until given up on, then the interval holds.
        let c = p.start(300_000, 4e6);
        p.on_sent(c.id, 300_000, 1000);
        assert!(!p.may_start(900_000, 1_000_000, PROBE_EVERY_US));
        assert!(!p.may_start(1_400_000, 1_000_000, PROBE_EVERY_US));
        assert!(p.may_start(3_400_000, 1_000_000, PROBE_EVERY_US));
        assert_eq!(p.stats.clusters, 2);
        assert_eq!(p.stats.measured, 1);
    }
}
