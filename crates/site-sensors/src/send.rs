//! The send thread: each camera's packets wait in the link's delay line (delay, jitter, loss,
//! bursts, as commands and telemetry do) and go out at their due time to the camera's port,
//! as SRTP under the camera's key (from the link's key) where there is one.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::Duration;

use video::rtx::RtxSender;
use video::srtp::SrtpSender;
use wire::auth::{Direction, Sealer};
use wire::conditioner::DelayLine;
use wire::{Clock as _, MonotonicClock};

use crate::capture::Datagram;
use crate::{CameraError, CameraOptions, CameraStats, on_air};

/// A socket to send to `peers` from (IPv6 where one of them is) and, with a key, the sealer
/// of `direction`: its counter starts from UNIX time in µs, as the link's does, so that a
/// restarted sender never reuses a nonce under the same key.
pub(crate) fn sending_socket(
    who: &str,
    peers: &[SocketAddr],
    key: Option<&wire::auth::Key>,
    direction: Direction,
) -> Result<(UdpSocket, Option<Sealer>), CameraError> {
    let socket = bind_for(who, peers)?;
    let sealer = key
        .map(|k| Sealer::starting_now(k, direction))
        .transpose()?;
    Ok((socket, sealer))
}

/// Camera `name`'s SRTP keys, derived from the link's key: the same on the operator side,
/// which states them in the camera's SDP.
pub fn camera_keys(
    key: &wire::auth::Key,
    name: &str,
) -> Result<video::srtp::SrtpKeys, wire::auth::KeyError> {
    key.derive(&video::srtp::SrtpKeys::label(name))
        .map(video::srtp::SrtpKeys::from_material)
}

/// A socket to send to `peers` from: IPv6 where one of them is.
fn bind_for(who: &str, peers: &[SocketAddr]) -> Result<UdpSocket, CameraError> {
    let bind = if peers.iter().any(SocketAddr::is_ipv6) {
        "[::]:0"
    } else {
        "0.0.0.0:0"
    };
    UdpSocket::bind(bind).map_err(|source| CameraError::Io {
        what: format!("binding {who}' socket at {bind}"),
        source,
    })
}

/// Which way a machine-side delay line carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Toward {
    Operator,
    Machine,
}

/// A delay line of `(impairment, seed, capacity)` on the machine's side, through the radio's
/// direction `toward` where one is modelled.
pub(crate) fn machine_line<M: Clone>(
    (impairment, seed, capacity): (wire::Impairment, u64, usize),
    radio: Option<&wire::radio::RadioLink>,
    toward: Toward,
) -> DelayLine<M> {
    let line = DelayLine::new(impairment, seed, capacity);
    match (radio, toward) {
        (Some(r), Toward::Operator) => line.through(r.from_machine.clone()),
        (Some(r), Toward::Machine) => line.through(r.to_machine.clone()),
        (None, _) => line,
    }
}

/// The clock a machine-side delay line's times are on: the radio's, where there is one.
pub(crate) fn machine_clock(radio: Option<&wire::radio::RadioLink>) -> MonotonicClock {
    radio.map_or_else(MonotonicClock::new, |r| r.clock)
}

/// A NACK once it has crossed the link: the camera, and the sequence numbers it asks for.
pub(crate) type NackRequest = (usize, Vec<u16>);

pub(crate) struct Send {
    socket: UdpSocket,
    peers: Vec<SocketAddr>,
    /// Each camera's SRTP context, where there is a key.
    srtp: Option<Vec<SrtpSender>>,
    line: DelayLine<Datagram>,
    /// The clock the delay line's times are on (the radio's, where there is one).
    clock: MonotonicClock,
    input: Receiver<Datagram>,
    /// Rate control, where it runs: each packet numbered for the operator side's reports.
    rate: Option<crate::rate::SharedRate>,
    /// The cameras' own queue in front of the radio, where rate control runs: a frame's
    /// packets leave it at a multiple of the estimate, not all at once.
    pacer: congestion::MediaPacer<Datagram>,
    /// Each camera's stream of probes' padding.
    probes: Vec<ProbeStream>,
    /// The probe cluster going out, where one is.
    probe: Option<Probing>,
    /// Each camera's retransmissions, where they are sent, and the NACKs that ask for them
    /// (camera, sequence numbers), once they have crossed the link.
    rtx: Vec<RtxSender>,
    nacks: Receiver<NackRequest>,
}

/// A camera's stream of probes' padding (its own SSRC, not signalled: receivers count its
/// packets for the feedback and pass them over).
#[derive(Debug)]
struct ProbeStream {
    ssrc: u32,
    next_seq: u16,
}

/// A probe cluster going out: its packets left and when the next goes.
#[derive(Debug)]
struct Probing {
    cluster: u32,
    left: usize,
    next_us: f64,
    gap_us: f64,
    /// The camera whose probe stream carries it (each cluster the next camera's).
    camera: usize,
}

/// A probe packet: an RTP header, the transport-wide number's extension and the padding.
const PROBE_PACKET: usize = 12 + 8 + video::transport_cc::PROBE_PADDING as usize;

/// A packet that has waited this long in the pacer is stale for the display (ms).
const PACER_HOLD_MS: f64 = 500.0;
/// What waits in the pacer leaves within about this long (ms), faster than the cameras' part
/// of the estimate where it must: a key frame is many times the mean frame, and the display
/// has little use for one later.
const PACER_DRAIN_MS: f64 = 150.0;

/// Packets the delay line holds at most: a few seconds of two cameras at their bitrate.
const IN_FLIGHT: usize = 1 << 14;

impl Send {
    /// The send thread of the cameras `described` (their SRTP keys, where they have them),
    /// whose probes go as `probe_ssrcs`.
    pub(crate) fn new(
        o: &CameraOptions,
        (described, probe_ssrcs): (&[video::sdp::StreamDescription], &[u32]),
        (input, nacks): (Receiver<Datagram>, Receiver<NackRequest>),
        rate: Option<crate::rate::SharedRate>,
    ) -> Result<Self, CameraError> {
        let rtx = match o.nack.filter(|n| n.enabled) {
            Some(config) => described
                .iter()
                .filter_map(|d| d.rtx.and_then(|r| r.ssrc))
                .map(|ssrc| RtxSender::new(config, ssrc))
                .collect(),
            None => Vec::new(),
        };
        let srtp = o
            .key
            .is_some()
            .then(|| {
                described
                    .iter()
                    .filter_map(|d| d.srtp.as_ref())
                    .map(SrtpSender::new)
                    .collect::<Result<Vec<_>, _>>()
            })
            .transpose()?;
        Ok(Self {
            socket: bind_for("the cameras", &o.peers)?,
            peers: o.peers.clone(),
            srtp,
            line: machine_line(
                (o.impairment, o.seed ^ 0x00ca_3e7a, IN_FLIGHT),
                o.radio.as_ref(),
                Toward::Operator,
            ),
            clock: machine_clock(o.radio.as_ref()),
            pacer: congestion::MediaPacer::new(
                rate.as_ref().map(crate::rate::SharedRate::paced_bps),
                PACER_HOLD_MS,
            )
            .draining_within(PACER_DRAIN_MS),
            input,
            rate,
            probes: probe_ssrcs
                .iter()
                .map(|&ssrc| ProbeStream {
                    ssrc,
                    next_seq: rand::random(),
                })
                .collect(),
            probe: None,
            rtx,
            nacks,
        })
    }

    /// Where the cameras send from.
    pub(crate) fn local_address(&self) -> Result<SocketAddr, CameraError> {
        self.socket.local_addr().map_err(|source| CameraError::Io {
            what: "the cameras' socket's address".into(),
            source,
        })
    }

    /// The socket the cameras send from, where their receivers' feedback comes back.
    pub(crate) fn socket(&self) -> Result<UdpSocket, CameraError> {
        self.socket.try_clone().map_err(|source| CameraError::Io {
            what: "sharing the cameras' socket".into(),
            source,
        })
    }

    pub(crate) fn run(mut self, stats: &Mutex<Vec<CameraStats>>) {
        let clock = self.clock;
        let now_us = || clock.now_us();
        loop {
            let now = now_us();
            while let Some((k, packet)) = self.line.pop_due(now) {
                self.send(k, &packet, stats);
            }
            if let Some(r) = &self.rate {
                let (paced_bps, due) = r.tick(now, self.pacer.stats(), self.probe.is_none());
                self.pacer.set_rate(paced_bps);
                if let Some(c) = due {
                    self.probe = Some(self.probing(c, now));
                }
            }
            self.send_probes(now);
            self.answer_nacks(now, stats);
            while let Some((d, _)) = self.pacer.pop_ready(now) {
                if let Some(r) = self.rtx.get_mut(d.0)
                    && d.1
                        .get(1)
                        .is_some_and(|b| b & 0x7f == video::stream::PAYLOAD_TYPE)
                {
                    r.keep(&d.1, now);
                }
                let d = self.numbered(now, d);
                let bytes = on_air(d.1.len(), self.protection());
                self.line.push_sized(now, d, bytes);
            }
            // With rate control, awake often enough to watch for reports falling behind; with
            // retransmissions, to answer a NACK within a few ms.
            let idle = if self.rate.is_some() || !self.rtx.is_empty() {
                10
            } else {
                50
            };
            let probe_us = self.probe.as_ref().map(|p| p.next_us as u64);
            let due = [
                self.line.next_due_us(),
                self.pacer.next_ready_us(),
                probe_us,
            ]
            .into_iter()
            .flatten()
            .min();
            let wait = due.map_or(Duration::from_millis(idle), |t| {
                Duration::from_micros(t.saturating_sub(now)).min(Duration::from_millis(idle))
            });
            match self.input.recv_timeout(wait) {
                Ok(d) => {
                    let bytes = on_air(d.1.len(), self.protection());
                    self.pacer.push(now_us(), d, bytes);
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return,
            }
        }
    }

    /// Each NACK that has crossed the link answered: the packets it asks for sent again, as
    /// retransmissions, straight to the radio (past the pacer: they are late already).
    fn answer_nacks(&mut self, now_us: u64, stats: &Mutex<Vec<CameraStats>>) {
        while let Ok((k, seqs)) = self.nacks.try_recv() {
            let Some(r) = self.rtx.get_mut(k) else {
                continue;
            };
            let answer = r.answer(&seqs, now_us);
            let counts = r.stats;
            for packet in answer {
                let d = self.numbered(now_us, (k, packet));
                let bytes = on_air(d.1.len(), self.protection());
                self.line.push_sized(now_us, d, bytes);
            }
            if let Ok(mut all) = stats.lock() {
                all[k].retransmissions = counts;
            }
        }
    }

    /// Cluster `c` as it starts at `now_us`: on the next camera's probe stream.
    fn probing(&self, c: congestion::ProbeCluster, now_us: u64) -> Probing {
        let n = self.probes.len().max(1);
        Probing {
            cluster: c.id,
            left: congestion::packets_for(c.bytes, PROBE_PACKET),
            next_us: now_us as f64,
            gap_us: on_air(PROBE_PACKET, self.protection()) as f64 * 8.0 / c.rate_bps * 1e6,
            camera: c.id as usize % n,
        }
    }

    /// The probe packets whose time has come, straight to the radio (past the pacer: they
    /// go at the cluster's rate).
    fn send_probes(&mut self, now_us: u64) {
        let bytes = on_air(PROBE_PACKET, self.protection());
        let (Some(rate), Some(p)) = (&self.rate, self.probe.as_mut()) else {
            return;
        };
        let Some(stream) = self.probes.get_mut(p.camera) else {
            self.probe = None;
            return;
        };
        while p.left > 0 && p.next_us <= now_us as f64 {
            let Some(transport_seq) = rate.on_sent_probe(now_us, bytes, p.cluster) else {
                break;
            };
            let packet = video::transport_cc::probe_packet(
                (stream.ssrc, stream.next_seq, 0),
                video::fec::FEC_PAYLOAD_TYPE,
                transport_seq,
                video::transport_cc::PROBE_PADDING,
            );
            stream.next_seq = stream.next_seq.wrapping_add(1);
            self.line.push_sized(now_us, (p.camera, packet), bytes);
            p.next_us += p.gap_us;
            p.left -= 1;
        }
        if p.left == 0 {
            self.probe = None;
        }
    }

    /// The packet with its transport-wide number, where rate control runs (as it goes out:
    /// the number's send time is the moment it is handed to the link).
    fn numbered(&self, now_us: u64, (k, packet): Datagram) -> Datagram {
        let Some(rate) = &self.rate else {
            return (k, packet);
        };
        // The extension's 8 bytes (its block's header and the element) count on the air.
        let bytes = on_air(packet.len() + 8, self.protection());
        match rate.on_sent(now_us, bytes) {
            Some(seq) => match video::transport_cc::numbered(&packet, seq) {
                Ok(p) => (k, p),
                Err(_) => (k, packet),
            },
            None => (k, packet),
        }
    }

    /// What protection adds to each packet.
    fn protection(&self) -> usize {
        crate::srtp_protection(self.srtp.is_some())
    }

    fn send(&mut self, k: usize, packet: &[u8], stats: &Mutex<Vec<CameraStats>>) {
        let protected;
        let bytes = match self.srtp.as_mut().map(|s| s[k].protect(packet)) {
            Some(Ok(p)) => {
                protected = p;
                &protected[..]
            }
            // Not an RTP packet SRTP can take: nothing goes out unprotected.
            Some(Err(_)) => {
                if let Ok(mut all) = stats.lock() {
                    all[k].send_errors += 1;
                }
                return;
            }
            None => packet,
        };
        let sent = self.socket.send_to(bytes, self.peers[k]);
        if let Ok(mut all) = stats.lock() {
            let c = &mut all[k];
            match sent {
                Ok(n) => {
                    c.packets += 1;
                    c.bytes += n as u64;
                }
                // Nobody listening yet, or a full buffer: the packet is lost, as on a link.
                Err(_) => c.send_errors += 1,
            }
        }
    }
}
