//! Retransmission of lost packets, where a round trip fits the time a frame may wait: the
//! receiver asks for the sequence numbers it misses with RTCP generic NACKs (RFC 4585
//! §6.2.1, the `rtcp` crate's packet), and the sender answers from the packets it keeps with
//! RTX packets (RFC 4588, SSRC-multiplexed: a stream of its own SSRC and payload type whose
//! payload is the original sequence number before the original payload). Where the round
//! trip is longer than the frame's deadline the receiver stops asking (the frames' repairs,
//! `fec`, are what recover them then) and asks once in a while to see whether it has shortened.

use std::collections::{HashMap, VecDeque};

use bytes::Bytes;
use rtcp::transport_feedbacks::transport_layer_nack::{
    TransportLayerNack, nack_pairs_from_sequence_numbers,
};
use rtp::header::Header;
use rtp::packet::Packet;
use webrtc_util::marshal::Marshal as _;

use crate::VideoError;

/// The payload type of a camera's retransmissions (`a=rtpmap:97 rtx/90000`, `apt=96`).
pub const RTX_PAYLOAD_TYPE: u8 = 97;

/// Sequence numbers one NACK names at most (a longer run is a lost burst no retransmission
/// is worth: the frame is asked for again as a key frame).
const MAX_ASKED: usize = 256;
/// A repeated request for one packet within this long is the same request (ms).
const REPEAT_GUARD_US: u64 = 10_000;
/// Where the round trip is longer than the deadline: how often the receiver still asks, to
/// measure it again.
const PROBE_EVERY_US: u64 = 2_000_000;
/// How often a missing packet is asked for at most.
const MAX_TRIES: u8 = 3;

/// `[video.nack]`: whether lost packets are asked for again, and for how long they are worth
/// it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NackConfig {
    pub enabled: bool,
    /// The longest a frame waits for a retransmission and is still worth showing (ms): where
    /// the round trip is longer, the receiver does not ask.
    pub deadline_ms: f64,
    /// How long the sender keeps what it sent, to answer with (ms).
    pub history_ms: f64,
    /// Retransmitted bytes at most, as a share of the media bytes sent: a storm of requests
    /// gets no more.
    pub max_share: f64,
}

impl Default for NackConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            deadline_ms: 150.0,
            history_ms: 1000.0,
            max_share: 0.5,
        }
    }
}

impl NackConfig {
    /// Checks the numbers; names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        let within = |v: f64, lo: f64, hi: f64| v.is_finite() && v > lo && v <= hi;
        if !within(self.deadline_ms, 0.0, 2000.0) {
            return Err(format!(
                "deadline_ms = {} is not in (0, 2000]",
                self.deadline_ms
            ));
        }
        if !within(self.history_ms, 0.0, 10_000.0) {
            return Err(format!(
                "history_ms = {} is not in (0, 10000]",
                self.history_ms
            ));
        }
        if !within(self.max_share, 0.0, 1.0) {
            return Err(format!("max_share = {} is not in (0, 1]", self.max_share));
        }
        Ok(())
    }
}

/// What a sender's retransmissions have counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RtxStats {
    /// NACK packets taken.
    pub nacks: u64,
    /// Sequence numbers they asked for.
    pub asked: u64,
    pub resent: u64,
    pub resent_bytes: u64,
    /// Asked for but no longer (or never) kept.
    pub unknown: u64,
    /// Asked for again within the same moment: answered once.
    pub repeated: u64,
    /// Not answered: the retransmissions had spent their share of the media.
    pub throttled: u64,
}

/// A packet kept to answer with: when it went, and when it was last resent.
#[derive(Debug)]
struct Kept {
    sent_us: u64,
    resent_us: Option<u64>,
    packet: Vec<u8>,
}

/// A camera's sending side: the media packets it sent in, RTX packets out for the ones a
/// NACK asks for.
#[derive(Debug)]
pub struct RtxSender {
    config: NackConfig,
    ssrc: u32,
    next_seq: u16,
    kept: HashMap<u16, Kept>,
    order: VecDeque<u16>,
    /// Bytes the retransmissions may still spend: each media byte adds `max_share`, up to a
    /// second's worth of the stream.
    budget: f64,
    sent_last_second: VecDeque<(u64, usize)>,
    pub stats: RtxStats,
}

impl RtxSender {
    /// Retransmissions as stream `ssrc` (of its own, signalled beside the media's).
    pub fn new(config: NackConfig, ssrc: u32) -> Self {
        Self {
            config,
            ssrc,
            next_seq: rand::random(),
            kept: HashMap::new(),
            order: VecDeque::new(),
            budget: 0.0,
            sent_last_second: VecDeque::new(),
            stats: RtxStats::default(),
        }
    }

    pub fn ssrc(&self) -> u32 {
        self.ssrc
    }

    /// Keeps a media packet as it was sent at `now_us`.
    pub fn keep(&mut self, packet: &[u8], now_us: u64) {
        let Some(seq) = packet.get(2..4).map(|b| u16::from_be_bytes([b[0], b[1]])) else {
            return;
        };
        let history_us = (self.config.history_ms * 1e3) as u64;
        while let Some(old) = self.order.front().copied() {
            let expired = self
                .kept
                .get(&old)
                .is_none_or(|k| now_us.saturating_sub(k.sent_us) > history_us);
            if !expired && self.order.len() < 0x8000 {
                break;
            }
            self.order.pop_front();
            self.kept.remove(&old);
        }
        self.sent_last_second.push_back((now_us, packet.len()));
        while self
            .sent_last_second
            .front()
            .is_some_and(|(t, _)| now_us.saturating_sub(*t) > 1_000_000)
        {
            self.sent_last_second.pop_front();
        }
        let second: usize = self.sent_last_second.iter().map(|(_, n)| n).sum();
        self.budget = (self.budget + self.config.max_share * packet.len() as f64)
            .min(self.config.max_share * second as f64);
        self.order.push_back(seq);
        self.kept.insert(
            seq,
            Kept {
                sent_us: now_us,
                resent_us: None,
                packet: packet.to_vec(),
            },
        );
    }

    /// The RTX packets that answer a NACK for `seqs` at `now_us`.
    pub fn answer(&mut self, seqs: &[u16], now_us: u64) -> Vec<Vec<u8>> {
        self.stats.nacks += 1;
        let mut out = Vec::new();
        for &seq in seqs.iter().take(MAX_ASKED) {
            self.stats.asked += 1;
            let Some(k) = self.kept.get_mut(&seq) else {
                self.stats.unknown += 1;
                continue;
            };
            if k.resent_us
                .is_some_and(|t| now_us.saturating_sub(t) < REPEAT_GUARD_US)
            {
                self.stats.repeated += 1;
                continue;
            }
            if self.budget < k.packet.len() as f64 {
                self.stats.throttled += 1;
                continue;
            }
            let Ok(rtx) = rtx_of(&k.packet, self.ssrc, self.next_seq) else {
                self.stats.unknown += 1;
                continue;
            };
            self.budget -= k.packet.len() as f64;
            k.resent_us = Some(now_us);
            self.next_seq = self.next_seq.wrapping_add(1);
            self.stats.resent += 1;
            self.stats.resent_bytes += rtx.len() as u64;
            out.push(rtx);
        }
        out
    }
}

/// The RTX packet (RFC 4588 §4) that carries media packet `packet` again as stream `ssrc`'s
/// packet `seq`: its marker, timestamp and header extensions, the original sequence number,
/// then the original payload.
pub fn rtx_of(packet: &[u8], ssrc: u32, seq: u16) -> Result<Vec<u8>, VideoError> {
    let p = crate::fec::parsed(packet).ok_or_else(|| VideoError::Packet("not RTP".into()))?;
    let mut payload = Vec::with_capacity(2 + p.payload.len());
    payload.extend_from_slice(&p.header.sequence_number.to_be_bytes());
    payload.extend_from_slice(&p.payload);
    let header = Header {
        padding: false,
        payload_type: RTX_PAYLOAD_TYPE,
        sequence_number: seq,
        ssrc,
        ..p.header
    };
    marshal(header, payload)
}

/// The media packet an RTX packet carries, as stream `media_ssrc`'s of `media_payload_type`.
pub fn original_of(
    rtx: &[u8],
    media_ssrc: u32,
    media_payload_type: u8,
) -> Result<Vec<u8>, VideoError> {
    let p = crate::fec::parsed(rtx).ok_or_else(|| VideoError::Packet("not RTP".into()))?;
    if p.payload.len() < 2 {
        return Err(VideoError::Packet(format!(
            "an RTX packet of {} payload bytes has no original sequence number",
            p.payload.len()
        )));
    }
    let header = Header {
        padding: false,
        payload_type: media_payload_type,
        sequence_number: u16::from_be_bytes([p.payload[0], p.payload[1]]),
        ssrc: media_ssrc,
        ..p.header
    };
    marshal(header, p.payload[2..].to_vec())
}

fn marshal(header: Header, payload: Vec<u8>) -> Result<Vec<u8>, VideoError> {
    let packet = Packet {
        header,
        payload: Bytes::from(payload),
    };
    packet
        .marshal()
        .map(|b| b.to_vec())
        .map_err(|e| VideoError::Packet(e.to_string()))
}

/// A generic NACK (RTCP transport-layer feedback) asking stream `media_ssrc`'s sender for
/// `seqs`.
pub fn nack(sender_ssrc: u32, media_ssrc: u32, seqs: &[u16]) -> Vec<u8> {
    let mut seqs = seqs.to_vec();
    seqs.truncate(MAX_ASKED);
    let n = TransportLayerNack {
        sender_ssrc,
        media_ssrc,
        nacks: nack_pairs_from_sequence_numbers(&seqs),
    };
    n.marshal().map_or_else(|_| Vec::new(), |b| b.to_vec())
}

/// The generic NACKs an RTCP datagram (compound or not, as a standard receiver sends them
/// beside its reports) holds: each asked-of stream and its sequence numbers. Anything else in
/// it is passed over; a datagram the RTCP parser refuses holds none.
pub fn parse_nacks(datagram: &[u8]) -> Vec<(u32, Vec<u16>)> {
    crate::stream::rtcp_packets(datagram)
        .iter()
        .filter_map(|p| p.as_any().downcast_ref::<TransportLayerNack>())
        .map(|n| {
            let mut seqs: Vec<u16> = n.nacks.iter().flat_map(|p| p.packet_list()).collect();
            seqs.truncate(MAX_ASKED);
            (n.media_ssrc, seqs)
        })
        .collect()
}

/// What a receiver's requests have counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct NackStats {
    /// NACK packets sent.
    pub nacks: u64,
    /// Sequence numbers asked for (each try counted).
    pub asked: u64,
    /// Retransmissions that came.
    pub retransmitted: u64,
    pub retransmitted_bytes: u64,
    /// Missing packets given up on: their deadline passed.
    pub expired: u64,
    /// The round trip the retransmissions measured (ms), smoothed; none before the first.
    pub round_trip_ms: Option<f64>,
    /// Whether the round trip is longer than the deadline: then only a probe now and then.
    pub suspended: bool,
}

/// A missing packet: since when, and how often it has been asked for.
#[derive(Clone, Copy, Debug)]
struct Missing {
    since_us: u64,
    tries: u8,
    asked_us: Option<u64>,
}

/// A camera's receiving side of the requests: every media packet's arrival in, the sequence
/// numbers to ask for out, and the round trip its answers measure.
#[derive(Debug)]
pub struct NackList {
    deadline_us: u64,
    highest: Option<u16>,
    missing: HashMap<u16, Missing>,
    /// When each recent request went, past its packet's deadline too: a retransmission that
    /// comes too late to show still measures the round trip.
    asked_at: VecDeque<(u16, u64)>,
    last_probe_us: Option<u64>,
    pub stats: NackStats,
}

/// Requests remembered for measuring the round trip.
const ASKED_KEPT: usize = 1024;

impl NackList {
    pub fn new(config: &NackConfig) -> Self {
        Self {
            deadline_us: (config.deadline_ms * 1e3) as u64,
            highest: None,
            missing: HashMap::new(),
            asked_at: VecDeque::new(),
            last_probe_us: None,
            stats: NackStats::default(),
        }
    }

    /// A media packet `seq` came at `now_us` (first sent or retransmitted).
    pub fn on_media(&mut self, seq: u16, now_us: u64) {
        let Some(highest) = self.highest else {
            self.highest = Some(seq);
            return;
        };
        let ahead = seq.wrapping_sub(highest);
        if ahead == 0 {
            return;
        }
        if ahead >= 0x8000 {
            // Behind the highest: a gap filled (reordered, rebuilt or retransmitted).
            self.missing.remove(&seq);
            return;
        }
        if usize::from(ahead) > MAX_ASKED {
            // A jump no request is worth (a burst, or the stream restarted).
            self.missing.clear();
        } else {
            for k in 1..ahead {
                self.missing.insert(
                    highest.wrapping_add(k),
                    Missing {
                        since_us: now_us,
                        tries: 0,
                        asked_us: None,
                    },
                );
            }
        }
        self.highest = Some(seq);
    }

    /// A retransmission of `seq` came at `now_us`: the round trip since it was last asked
    /// for.
    pub fn on_retransmission(&mut self, seq: u16, bytes: usize, now_us: u64) {
        self.stats.retransmitted += 1;
        self.stats.retransmitted_bytes += bytes as u64;
        if let Some(&(_, asked)) = self.asked_at.iter().rev().find(|(s, _)| *s == seq) {
            let sample_ms = now_us.saturating_sub(asked) as f64 * 1e-3;
            // While suspended only a rare probe measures it: each is the latest word.
            let rtt = match self.stats.round_trip_ms {
                Some(r) if !self.stats.suspended => 0.875 * r + 0.125 * sample_ms,
                _ => sample_ms,
            };
            self.stats.round_trip_ms = Some(rtt);
            self.stats.suspended = rtt > self.deadline_us as f64 * 1e-3;
        }
        self.on_media(seq, now_us);
    }

    /// How long the jitter buffer should hold a gap for its retransmission: the round trip
    /// and a margin where it fits the deadline; the deadline before any answer has measured
    /// it (so that a retry, where the first answer was lost, can still close the gap); else
    /// `otherwise_us`.
    pub fn hold_us(&self, otherwise_us: u64) -> u64 {
        let most_us = self.deadline_us.max(otherwise_us);
        match self.stats.round_trip_ms {
            Some(r) if !self.stats.suspended => {
                let want = (r * 1.5e3) as u64 + 10_000;
                want.clamp(otherwise_us, most_us)
            }
            Some(_) => otherwise_us,
            None => most_us,
        }
    }

    /// The sequence numbers to ask for at `now_us`, each marked asked; the ones past their
    /// deadline given up on.
    pub fn due(&mut self, now_us: u64) -> Vec<u16> {
        let deadline_us = self.deadline_us;
        let before = self.missing.len();
        self.missing
            .retain(|_, m| now_us.saturating_sub(m.since_us) <= deadline_us && m.tries < MAX_TRIES);
        self.stats.expired += (before - self.missing.len()) as u64;
        let retry_us = self
            .stats
            .round_trip_ms
            .map_or(100_000, |r| (r * 1.5e3) as u64 + 5_000);
        let probing = self.stats.suspended;
        if probing
            && self
                .last_probe_us
                .is_some_and(|t| now_us.saturating_sub(t) < PROBE_EVERY_US)
        {
            return Vec::new();
        }
        let mut due: Vec<u16> = self
            .missing
            .iter()
            .filter(|(_, m)| {
                m.asked_us
                    .is_none_or(|t| now_us.saturating_sub(t) >= retry_us)
            })
            .map(|(s, _)| *s)
            .collect();
        let highest = self.highest.unwrap_or(0);
        due.sort_by_key(|s| std::cmp::Reverse(highest.wrapping_sub(*s)));
        if probing {
            due.truncate(1);
        }
        due.truncate(MAX_ASKED);
        for s in &due {
            if let Some(m) = self.missing.get_mut(s) {
                m.tries += 1;
                m.asked_us = Some(now_us);
            }
            if self.asked_at.len() >= ASKED_KEPT {
                self.asked_at.pop_front();
            }
            self.asked_at.push_back((*s, now_us));
        }
        if !due.is_empty() {
            self.stats.nacks += 1;
            self.stats.asked += due.len() as u64;
            if probing {
                self.last_probe_us = Some(now_us);
            }
        }
        due
    }

    /// Whether anything is still missing (the caller polls [`NackList::due`] while it is).
    pub fn waiting(&self) -> bool {
        !self.missing.is_empty()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use crate::stream::{PAYLOAD_TYPE, RtpSender};
    use webrtc_util::marshal::Unmarshal as _;

    /// A frame's packets from the stream's own sender.
    fn frame_packets(sender: &mut RtpSender, capture_us: u64, bytes: usize) -> Vec<Vec<u8>> {
        let mut annexb = vec![0, 0, 0, 1, 0x65];
        annexb.extend((0..bytes).map(|i| (i % 251) as u8 + 1));
        sender.packetize(&annexb, capture_us).unwrap()
    }

    fn seq_of(p: &[u8]) -> u16 {
        u16::from_be_bytes([p[2], p[3]])
    }

    #[test]
    fn an_rtx_packet_carries_the_original_back_byte_for_byte() {
        let mut sender = RtpSender::new(0x1234);
        let packets = frame_packets(&mut sender, 1_000_000, 3000);
        for p in &packets {
            let rtx = rtx_of(p, 0xbeef, 7).unwrap();
            let r = Packet::unmarshal(&mut &rtx[..]).unwrap();
            assert_eq!(
                (
                    r.header.ssrc,
                    r.header.payload_type,
                    r.header.sequence_number
                ),
                (0xbeef, RTX_PAYLOAD_TYPE, 7)
            );
            assert_eq!(u16::from_be_bytes([r.payload[0], r.payload[1]]), seq_of(p));
            assert_eq!(&original_of(&rtx, 0x1234, PAYLOAD_TYPE).unwrap(), p);
        }
        assert!(original_of(&rtx_of(&packets[0], 1, 1).unwrap()[..12], 1, 96).is_err());
        assert!(original_of(b"not rtp", 1, 96).is_err());
    }

    #[test]
    fn a_nack_names_each_lost_number_and_survives_a_compound_packet() {
        let seqs = [65_534, 65_535, 0, 3, 40, 41];
        let n = nack(1, 0x1234, &seqs);
        assert_eq!(parse_nacks(&n), vec![(0x1234, seqs.to_vec())]);
        // As a standard receiver sends it: behind a receiver report.
        let rr = rtcp::receiver_report::ReceiverReport {
            ssrc: 1,
            ..Default::default()
        };
        let mut compound = rr.marshal().unwrap().to_vec();
        compound.extend_from_slice(&n);
        assert_eq!(parse_nacks(&compound), vec![(0x1234, seqs.to_vec())]);
        for bad in [
            &b""[..],
            &n[..7],
            &[0x81, 205, 0, 9, 0, 0, 0, 0],
            &[0u8; 16][..],
        ] {
            assert!(parse_nacks(bad).is_empty(), "{bad:?}");
        }
    }

    #[test]
    fn the_sender_answers_what_it_kept_once_a_moment_and_within_its_share() {
        let config = NackConfig::default();
        let mut rtx = RtxSender::new(config, 0xbeef);
        let mut sender = RtpSender::new(0x1234);
        let packets = frame_packets(&mut sender, 0, 20_000);
        for p in &packets {
            rtx.keep(p, 0);
        }
        let asked: Vec<u16> = packets.iter().take(3).map(|p| seq_of(p)).collect();
        let answer = rtx.answer(&asked, 1_000);
        let back: Vec<Vec<u8>> = answer
            .iter()
            .map(|r| original_of(r, 0x1234, PAYLOAD_TYPE).unwrap())
            .collect();
        assert_eq!(back, packets[..3]);
        // The same request again at once is one request; a while later it is answered again.
        assert!(rtx.answer(&asked, 2_000).is_empty());
        assert_eq!(rtx.stats.repeated, 3);
        assert_eq!(rtx.answer(&asked, 50_000).len(), 3);
        // What was never sent, or is past the history, is not.
        assert!(
            rtx.answer(&[seq_of(&packets[0]).wrapping_sub(5)], 60_000)
                .is_empty()
        );
        assert_eq!(rtx.stats.unknown, 1);
        // A storm asking for everything again and again gets at most its share of the media.
        let all: Vec<u16> = packets.iter().map(|p| seq_of(p)).collect();
        let mut resent_bytes = 0;
        for k in 0..20 {
            resent_bytes += rtx
                .answer(&all, 100_000 + k * 20_000)
                .iter()
                .map(Vec::len)
                .sum::<usize>();
        }
        let media: usize = packets.iter().map(Vec::len).sum();
        assert!(rtx.stats.throttled > 0);
        assert!(
            (resent_bytes as f64) < config.max_share * media as f64,
            "{resent_bytes} of {media}"
        );
        let later = 2_000_000 + (config.history_ms * 1e3) as u64;
        let fresh = frame_packets(&mut sender, later, 100);
        rtx.keep(&fresh[0], later);
        assert!(
            rtx.answer(&asked, later).is_empty(),
            "kept past the history"
        );
    }

    #[test]
    fn the_receiver_asks_for_a_gap_again_after_a_round_trip_and_gives_up_at_the_deadline() {
        let config = NackConfig::default();
        let mut list = NackList::new(&config);
        list.on_media(10, 0);
        list.on_media(14, 1_000);
        let mut first = list.due(1_000);
        first.sort_unstable();
        assert_eq!(first, [11, 12, 13]);
        // No answer has measured the round trip yet: the gap is held until the deadline, so
        // that a retry's answer can still close it.
        assert_eq!(list.hold_us(80_000), 150_000);
        assert!(
            list.due(2_000).is_empty(),
            "asked once until a retry is due"
        );
        // 11 comes back after 30 ms: the round trip, and the hold it allows.
        list.on_retransmission(11, 1200, 31_000);
        assert_eq!(list.stats.round_trip_ms, Some(30.0));
        assert_eq!(list.hold_us(20_000), 55_000);
        assert_eq!(list.hold_us(80_000), 80_000);
        // 12 and 13 again one and a half round trips after they were asked for.
        assert!(list.due(40_000).is_empty());
        let mut again = list.due(51_000);
        again.sort_unstable();
        assert_eq!(again, [12, 13]);
        list.on_media(12, 52_000);
        // 13 is given up on once the deadline has passed.
        assert!(list.waiting());
        assert!(
            list.due(1_000 + (config.deadline_ms * 1e3) as u64 + 1)
                .is_empty()
        );
        assert!(!list.waiting());
        assert_eq!(list.stats.expired, 1);
        assert_eq!((list.stats.nacks, list.stats.asked), (2, 5));
    }

    #[test]
    fn a_round_trip_longer_than_the_deadline_stops_the_requests_but_a_probe_now_and_then() {
        let mut list = NackList::new(&NackConfig::default());
        list.on_media(0, 0);
        list.on_media(2, 0);
        assert_eq!(list.due(0), [1]);
        // The answer comes a half-second round trip later, past the packet's deadline.
        assert!(list.due(200_000).is_empty());
        list.on_retransmission(1, 1200, 500_000);
        assert!(list.stats.suspended);
        assert_eq!(list.hold_us(80_000), 80_000);
        // Every loss now: one probe per interval, not every number.
        let mut asked = 0;
        let mut seq = 2u16;
        for k in 1..=100u64 {
            let now = 500_000 + k * 40_000;
            seq = seq.wrapping_add(3);
            list.on_media(seq, now);
            asked += list.due(now).len();
        }
        assert!((1..=3).contains(&asked), "{asked} asked in 4 s");
        // A probe answered quickly: the link has shortened, and every loss is asked again.
        list.on_media(seq.wrapping_add(2), 4_600_000);
        let probe = list.due(4_600_000);
        assert_eq!(probe.len(), 1);
        list.on_retransmission(probe[0], 1200, 4_620_000);
        assert!(!list.stats.suspended);
        list.on_media(seq.wrapping_add(6), 4_700_000);
        // 303, asked with the probe's packet, and 305–307; 301 is past its deadline.
        assert_eq!(list.due(4_700_000).len(), 4);
    }

    #[test]
    fn a_jump_past_what_a_request_is_worth_asks_for_nothing() {
        let mut list = NackList::new(&NackConfig::default());
        list.on_media(0, 0);
        list.on_media(5000, 0);
        assert!(list.due(0).is_empty());
        list.on_media(5002, 0);
        assert_eq!(list.due(0), [5001]);
    }

    /// What one side gets at a time on the simulated link.
    enum Event {
        /// A datagram reaches the receiver.
        Media(Vec<u8>),
        /// A NACK reaches the sender.
        Nack(Vec<u16>),
    }

    /// Frames of a 30 frames/s camera over a link `one_way_ms` each way that loses every
    /// seventh packet the first time (and no retransmission), through the sender's history,
    /// the receiver's requests and the jitter buffer: the frames the receiver put together
    /// of those sent, the packets lost, and its requests' counts.
    fn over_a_lossy_link(one_way_ms: u64, frames: u64) -> (u64, u64, u64, NackStats) {
        use crate::fec::{FecConfig, FecReceiver};
        use crate::stream::RtpReceiver;
        let config = NackConfig::default();
        let mut sender = RtpSender::new(0x1234);
        let mut rtx = RtxSender::new(config, 0xbeef);
        let mut asked = NackList::new(&config);
        let fec = FecConfig::default();
        let base_hold_us = (fec.hold_ms * 1e3) as u64;
        let mut jitter = FecReceiver::new(PAYLOAD_TYPE, &fec);
        let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
        let mut events: Vec<(u64, u64, Event)> = Vec::new();
        let (mut order, mut sent_packets) = (0u64, 0u64);
        let delay_us = one_way_ms * 1000;
        let mut pending_frame = 0u64;
        let end_us = frames * 33_333 + 2_000_000;
        let mut now_us = 0u64;
        while now_us <= end_us {
            if pending_frame < frames && now_us >= pending_frame * 33_333 {
                let key = pending_frame == 0;
                let size = if key { 6000 } else { 2500 };
                let mut annexb = vec![0, 0, 0, 1, if key { 0x65 } else { 0x41 }];
                annexb.extend((0..size).map(|i| (i % 251) as u8 + 1));
                for p in sender.packetize(&annexb, now_us).unwrap() {
                    rtx.keep(&p, now_us);
                    sent_packets += 1;
                    if sent_packets % 7 != 0 {
                        order += 1;
                        events.push((now_us + delay_us, order, Event::Media(p)));
                    }
                }
                pending_frame += 1;
            }
            events.sort_by_key(|(t, o, _)| (std::cmp::Reverse(*t), std::cmp::Reverse(*o)));
            while events.last().is_some_and(|(t, _, _)| *t <= now_us) {
                let (_, _, e) = events.pop().unwrap();
                match e {
                    Event::Media(d) => {
                        let d = if d[1] & 0x7f == RTX_PAYLOAD_TYPE {
                            let o = original_of(&d, 0x1234, PAYLOAD_TYPE).unwrap();
                            asked.on_retransmission(seq_of(&o), d.len(), now_us);
                            o
                        } else {
                            asked.on_media(seq_of(&d), now_us);
                            d
                        };
                        for p in jitter.push(&d, now_us) {
                            let _ = rx.push(&p);
                        }
                    }
                    Event::Nack(seqs) => {
                        for r in rtx.answer(&seqs, now_us) {
                            order += 1;
                            events.push((now_us + delay_us, order, Event::Media(r)));
                        }
                    }
                }
            }
            for p in jitter.poll(now_us) {
                let _ = rx.push(&p);
            }
            jitter.set_hold_us(asked.hold_us(base_hold_us));
            let due = asked.due(now_us);
            if !due.is_empty() {
                order += 1;
                events.push((now_us + delay_us, order, Event::Nack(due)));
            }
            now_us += 1_000;
        }
        (rx.stats.frames, frames, sent_packets / 7, asked.stats)
    }

    #[test]
    fn over_a_short_link_every_lost_packet_comes_back_in_time_and_every_frame_is_whole() {
        let (whole, sent, lost, stats) = over_a_lossy_link(15, 90);
        // The last frame's tail, where it is lost, has nothing after it to show the gap.
        assert!(whole + 1 >= sent, "{whole} of {sent}: {stats:?}");
        assert!(
            stats.retransmitted + 1 >= lost && stats.expired == 0,
            "{stats:?}"
        );
        assert!(
            !stats.suspended && stats.round_trip_ms.is_some_and(|r| r < 40.0),
            "{stats:?}"
        );
    }

    #[test]
    fn over_a_long_link_the_requests_stand_aside_and_the_losses_stay_lost() {
        // 250 ms each way: an answer comes far past the deadline, and the frames it would
        // have completed are given up on (the repairs are what recover them there).
        let (whole, sent, lost, stats) = over_a_lossy_link(250, 90);
        assert!(whole < sent / 2, "{whole} of {sent}: {stats:?}");
        assert!(stats.suspended, "{stats:?}");
        // Asked for until the first answer showed the round trip, then a probe now and then.
        assert!(stats.asked * 2 < lost, "{lost} lost: {stats:?}");
    }
}
