//! The machine's uplink as `vcrd run --sim` runs it, on one virtual clock: telemetry sent
//! straight to the radio, two cameras whose frames leave a pacer at a multiple of the estimate,
//! the depth image's datagrams paced by their own thread and numbered apart, probe clusters;
//! one drop-tail radio queue for all of them; then the air's delay, jitter (order kept within
//! each way) and loss; the station's reports every 50 ms back over the downlink. The aims
//! docs/link.md states for the cut of 4 → 1 → 4 Mbit/s are judged here, where a run takes
//! milliseconds and every packet's fate is known.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::VecDeque;

use congestion::{MediaPacer, RateConfig, RateControl, Share, StreamDemand, allocate, paced_bps};

/// A small generator of the air's draws (the model's runs repeat exactly).
struct Draws(u64);

impl Draws {
    fn unit(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The radio: one queue in front of a rate, dropping what finds it longer than its depth.
struct Radio {
    busy_until_us: f64,
    depth_ms: f64,
}

impl Radio {
    /// When a packet of `bytes` handed over at `now_us` leaves the radio at `bps`, or `None`
    /// where the queue is full.
    fn pass(&mut self, now_us: u64, bytes: usize, bps: f64) -> Option<f64> {
        let now = now_us as f64;
        if self.busy_until_us - now > self.depth_ms * 1e3 {
            return None;
        }
        self.busy_until_us = self.busy_until_us.max(now) + bytes as f64 * 8.0 / bps * 1e6;
        Some(self.busy_until_us)
    }

    fn queue_ms(&self, now_us: u64) -> f64 {
        (self.busy_until_us - now_us as f64).max(0.0) * 1e-3
    }
}

/// One way across the air: 250 ms ± 20 ms, each way keeping its own order, 2 % lost.
#[derive(Default)]
struct Way {
    last_us: f64,
}

impl Way {
    fn cross(&mut self, draws: &mut Draws, leaves_us: f64, loss: f64) -> (u64, bool) {
        let jitter_us = (draws.unit() * 2.0 - 1.0) * 20_000.0;
        self.last_us = self.last_us.max(leaves_us + 250_000.0 + jitter_us);
        (self.last_us as u64, draws.unit() >= loss)
    }
}

/// The radio and the air behind it, with the numbered packets on their way: (when the
/// station knows of it, number, arrival).
struct Uplink {
    radio: Radio,
    draws: Draws,
    air: VecDeque<(u64, u16, Option<i64>)>,
}

impl Uplink {
    /// A numbered packet of `bytes` handed to the radio at `now_us` (at `bps`), across the
    /// air by `way`; one the full queue drops is known lost once those behind it arrive.
    fn numbered(&mut self, now_us: u64, bps: f64, way: &mut Way, seq: u16, bytes: usize) {
        match self.radio.pass(now_us, bytes, bps) {
            Some(leaves) => {
                let (at, arrived) = way.cross(&mut self.draws, leaves, 0.02);
                self.air.push_back((at, seq, arrived.then_some(at as i64)));
            }
            None => self.air.push_back((now_us + 250_000, seq, None)),
        }
    }
}

/// A camera of the simulated site: its frame rate, what its encoder makes of a picture that
/// changes little (bit/s), and when its next frame is due.
struct Camera {
    fps: f64,
    natural_bps: f64,
    next_us: f64,
    credit: f64,
    frames: u64,
    /// What its frames came to on the air against the encoder's bytes, lately.
    air_ratio: f64,
}

/// A station report: each packet's number and arrival (`None`: known lost).
type Report = Vec<(u16, Option<i64>)>;

/// A camera packet on the air, and the frame's bytes it carries (the rest: RTP, its
/// extensions, the seal, UDP and IP).
const PACKET: usize = 1200;
const PAYLOAD: usize = 1136;
const PROBE_PACKET: usize = 300;
const TELEMETRY_BYTES: usize = 120;
const DEPTH_HZ: f64 = 5.0;
const DEPTH_IMAGE_BYTES: usize = 7_900;

/// What one run showed: each 100 ms's radio queue (ms) and estimate (bit/s), and each
/// telemetry frame's send time and one-way delay (µs).
struct Run {
    trace: Vec<(f64, f64, f64)>,
    telemetry: Vec<(f64, f64)>,
    pacer_dropped: u64,
}

/// The uplink at `bps_at(t)` for `seconds`, with the air's draws from `seed`.
fn run(seed: u64, bps_at: impl Fn(u64) -> f64, seconds: u64) -> Run {
    let config = RateConfig::default();
    let mut rc = RateControl::new(config.clone()).unwrap();
    let mut up = Uplink {
        radio: Radio {
            busy_until_us: 0.0,
            depth_ms: 500.0,
        },
        draws: Draws(seed),
        air: VecDeque::new(),
    };
    let (mut telemetry_way, mut camera_way, mut depth_way, mut back_way) = (
        Way::default(),
        Way::default(),
        Way::default(),
        Way::default(),
    );
    let mut cameras = [
        Camera {
            fps: 15.0,
            natural_bps: 450e3,
            next_us: 0.0,
            credit: 0.0,
            frames: 0,
            air_ratio: 1.2,
        },
        Camera {
            fps: 7.5,
            natural_bps: 250e3,
            next_us: 17_000.0,
            credit: 0.0,
            frames: 0,
            air_ratio: 1.2,
        },
    ];
    let demands = [
        config.demand("site"),
        config.demand("cab"),
        StreamDemand {
            weight: 1.0,
            floor_bps: DEPTH_IMAGE_BYTES as f64 * 8.0 * DEPTH_HZ,
            ceiling_bps: DEPTH_IMAGE_BYTES as f64 * 8.0 * DEPTH_HZ,
        },
    ];
    rc.set_streams_ceiling(demands.iter().map(|d| d.ceiling_bps).sum());
    let mut pacer = MediaPacer::new(Some(rc.target_bps()), 500.0).draining_within(150.0);
    let mut depth_pacer = MediaPacer::new(Some(1.0), 500.0);
    let (mut depth_next_us, mut depth_credit) = (40_000.0, 0.0);
    // The probe being sent: its cluster, packets left, the next one's time, their gap.
    let mut probe: Option<(u32, usize, f64, f64)> = None;
    let mut reports: VecDeque<(u64, Report)> = VecDeque::new();
    let mut last_report: Report = Vec::new();
    let mut telemetry_air: Vec<(u64, f64)> = Vec::new();
    let mut out = Run {
        trace: Vec::new(),
        telemetry: Vec::new(),
        pacer_dropped: 0,
    };
    for ms in 0..seconds * 1000 {
        let now = ms * 1000;
        let bps = bps_at(now);
        let shares: Vec<Share> = allocate(rc.target_bps(), &demands);
        // Telemetry every 10 ms, first.
        if ms % 10 == 0
            && let Some(leaves) = up.radio.pass(now, TELEMETRY_BYTES, bps)
        {
            let (at, arrived) = telemetry_way.cross(&mut up.draws, leaves, 0.02);
            if arrived {
                telemetry_air.push((now, at as f64 - now as f64));
            }
        }
        // The cameras' frames into the pacer: what the encoder makes, within its share, for
        // the share of its frames it sends; every fourth second a key frame of three times.
        for (k, c) in cameras.iter_mut().enumerate() {
            if (now as f64) < c.next_us {
                continue;
            }
            c.next_us += 1e6 / c.fps;
            c.frames += 1;
            c.credit += shares[k].frame_share;
            if c.credit < 1.0 {
                continue;
            }
            c.credit -= 1.0;
            // The encoder aims at its share less its repairs; every other frame is one no
            // later frame refers to, sent without repairs; a reference frame's are 15 % of
            // its packets, at least one.
            let key = c.frames % (4 * c.fps as u64) == 1;
            let reference = key || c.frames % 2 == 0;
            let aim = shares[k].bps / c.air_ratio;
            let bps = c.natural_bps.min(aim) * if key { 3.0 } else { 1.0 };
            let media = (bps / c.fps / 8.0) as usize;
            let packets = media.div_ceil(PAYLOAD);
            let repairs = if reference {
                (packets as f64 * 0.15).ceil().max(1.0) as usize
            } else {
                0
            };
            for _ in 0..packets + repairs {
                pacer.push(now, (), PACKET);
            }
            let ratio = ((packets + repairs) * PACKET) as f64 / media.max(1) as f64;
            c.air_ratio += 0.1 * (ratio.clamp(1.0, 4.0) - c.air_ratio);
        }
        pacer.set_rate(paced_bps(rc.target_bps(), &shares[2..]));
        while pacer.pop_ready(now).is_some() {
            let seq = rc.on_sent(now, PACKET);
            up.numbered(now, bps, &mut camera_way, seq, PACKET);
        }
        // The depth image: the share of its images it sends, spread over nine tenths of the
        // sensor's period, numbered apart.
        if now as f64 >= depth_next_us {
            depth_next_us += 1e6 / DEPTH_HZ;
            depth_credit += shares[2].frame_share;
            if depth_credit >= 1.0 {
                depth_credit -= 1.0;
                depth_pacer.set_rate(DEPTH_IMAGE_BYTES as f64 * 8.0 / (0.9 / DEPTH_HZ));
                for _ in 0..DEPTH_IMAGE_BYTES.div_ceil(PACKET) {
                    depth_pacer.push(now, (), PACKET);
                }
            }
        }
        while depth_pacer.pop_ready(now).is_some() {
            let seq = rc.on_sent_apart(now, PACKET);
            up.numbered(now, bps, &mut depth_way, seq, PACKET);
        }
        // Probes, sent by the cameras' thread past the pacer.
        rc.tick(now);
        if probe.is_none()
            && let Some(c) = rc.probe_due(now)
        {
            let n = congestion::packets_for(c.bytes, PROBE_PACKET);
            probe = Some((
                c.id,
                n,
                now as f64,
                PROBE_PACKET as f64 * 8.0 / c.rate_bps * 1e6,
            ));
        }
        while let Some((id, left, at, gap)) = probe.as_mut()
            && *at <= now as f64
        {
            let seq = rc.on_sent_probe(now, PROBE_PACKET, *id);
            up.numbered(now, bps, &mut camera_way, seq, PROBE_PACKET);
            *at += *gap;
            *left -= 1;
            if *left == 0 {
                probe = None;
            }
        }
        // The station's report every 50 ms, repeating the one before, back over the air.
        if ms % 50 == 0 {
            let mut report = std::mem::take(&mut last_report);
            let fresh: Vec<_> = {
                let mut f = Vec::new();
                up.air.retain(|&(known, seq, arrival)| {
                    let known_now = known <= now;
                    if known_now {
                        f.push((seq, arrival));
                    }
                    !known_now
                });
                f
            };
            report.extend(fresh.iter().copied());
            last_report = fresh;
            let (at, arrived) = back_way.cross(&mut up.draws, now as f64, 0.02);
            if arrived {
                reports.push_back((at, report));
            }
        }
        while reports.front().is_some_and(|(t, _)| *t <= now) {
            let (_, r) = reports.pop_front().unwrap();
            rc.on_report(now, &r);
        }
        if ms % 100 == 0 {
            out.trace
                .push((now as f64 * 1e-6, up.radio.queue_ms(now), rc.target_bps()));
        }
    }
    out.pacer_dropped = pacer.stats().dropped;
    out.telemetry = telemetry_air
        .into_iter()
        .map(|(sent, delay)| (sent as f64 * 1e-6, delay * 1e-3))
        .collect();
    out
}

/// 4 Mbit/s, 1 Mbit/s for 15 s from `from_s`, 4 again.
fn cut(from_s: f64) -> impl Fn(u64) -> f64 {
    let from_us = (from_s * 1e6) as u64;
    move |t_us| {
        if (from_us..from_us + 15_000_000).contains(&t_us) {
            1e6
        } else {
            4e6
        }
    }
}

fn p(values: &mut [f64], q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    values[((values.len() - 1) as f64 * q) as usize]
}

/// The telemetry's delay p99 over `[from, to)` s (ms).
fn telemetry_p99(run: &Run, from: f64, to: f64) -> f64 {
    let mut d: Vec<f64> = run
        .telemetry
        .iter()
        .filter(|(t, _)| (from..to).contains(t))
        .map(|(_, d)| *d)
        .collect();
    p(&mut d, 0.99)
}

/// What one run of the cut showed, against the aims (`docs/link.md`): the radio's queue 2 s
/// after the cut and its p90 from then to the restore (ms); the telemetry's delay p99 over the
/// 5 s before the cut, and how much more it was over the cut and from 2 s after it (ms); the
/// estimate 5 s after the restore (kbit/s).
#[derive(Debug)]
struct CutFigures {
    queue_2s_ms: f64,
    queue_p90_ms: f64,
    telemetry_p99_ms: f64,
    telemetry_up_ms: f64,
    telemetry_up_from_2s_ms: f64,
    estimate_5s_after_kbit_s: f64,
    pacer_dropped: u64,
}

/// The cut at `cut_s` for 15 s, the air's draws from `seed`.
fn cut_figures(seed: u64, cut_s: f64) -> CutFigures {
    let run = run(seed, cut(cut_s), (cut_s + 22.0) as u64);
    let at = |s: f64| *run.trace.iter().find(|(t, ..)| *t >= s).unwrap();
    let mut queue: Vec<f64> = run
        .trace
        .iter()
        .filter(|(t, ..)| (cut_s + 2.0..cut_s + 15.0).contains(t))
        .map(|(_, q, _)| *q)
        .collect();
    let before = telemetry_p99(&run, cut_s - 5.0, cut_s);
    CutFigures {
        queue_2s_ms: at(cut_s + 2.0).1,
        queue_p90_ms: p(&mut queue, 0.9),
        telemetry_p99_ms: before,
        telemetry_up_ms: telemetry_p99(&run, cut_s, cut_s + 15.0) - before,
        telemetry_up_from_2s_ms: telemetry_p99(&run, cut_s + 2.0, cut_s + 15.0) - before,
        estimate_5s_after_kbit_s: at(cut_s + 20.0).2 * 1e-3,
        pacer_dropped: run.pacer_dropped,
    }
}

/// Twenty runs of the cut, each with its own draws and the cut at its own moment (10 to
/// 14.5 s: where the probes fall against the cut and the restore is chance on a real link):
/// the queue is back under 50 ms 2 s after the cut in most, and the estimate back over 80 % of
/// 4 Mbit/s 5 s after the restore in most, without the pacer dropping anything. With the
/// cameras paced at one and a half times the whole estimate (as vcr paced them), the same
/// runs met the first in 14 of 20 and the second in 11.
#[test]
fn a_cut_as_the_daemon_meets_it_queues_little_and_a_restore_is_found() {
    let runs: Vec<CutFigures> = (1..=20u64)
        .map(|seed| cut_figures(seed, 10.0 + (seed % 10) as f64 * 0.5))
        .collect();
    for (k, f) in runs.iter().enumerate() {
        eprintln!("{k:2} {f:?}");
    }
    let share = |f: &dyn Fn(&CutFigures) -> bool| {
        runs.iter().filter(|r| f(r)).count() as f64 / runs.len() as f64
    };
    let median = |f: &dyn Fn(&CutFigures) -> f64| {
        let mut v: Vec<f64> = runs.iter().map(f).collect();
        p(&mut v, 0.5)
    };
    eprintln!(
        "medians: queue p90 {:.0} ms, telemetry p99 {:.0} ms, +{:.0} over the cut, +{:.0} from 2 s after; estimate 5 s after the restore {:.0} kbit/s",
        median(&|f| f.queue_p90_ms),
        median(&|f| f.telemetry_p99_ms),
        median(&|f| f.telemetry_up_ms),
        median(&|f| f.telemetry_up_from_2s_ms),
        median(&|f| f.estimate_5s_after_kbit_s),
    );
    assert!(share(&|f| f.queue_2s_ms < 50.0) >= 0.8, "{runs:#?}");
    assert!(
        share(&|f| f.estimate_5s_after_kbit_s > 3200.0) >= 0.7,
        "{runs:#?}"
    );
    // The pacer lets a key frame go faster than the cameras' part rather than drop it.
    assert!(runs.iter().all(|f| f.pacer_dropped == 0), "{runs:#?}");
}
