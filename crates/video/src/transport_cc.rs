//! Transport-wide congestion control on the wire (draft-holmer-rmcat-transport-wide-cc-
//! extensions-01, as libwebrtc and browsers speak it): the sender's number in each RTP packet
//! (a one-byte header extension), the receiver's record of when each arrived as RTCP
//! transport feedback (the `interceptor` crate's recorder), and that feedback read back into
//! each number's arrival on the receiver's clock (the `rtcp` crate's packet).

use bytes::Bytes;
use rtcp::transport_feedbacks::transport_layer_cc::{
    PacketStatusChunk, SymbolTypeTcc, TransportLayerCc,
};
use rtp::packet::Packet;
use webrtc_util::marshal::{Marshal as _, Unmarshal as _};

use crate::VideoError;

/// The one-byte extension id of the transport-wide sequence number (an SDP `extmap` names it).
pub const TRANSPORT_CC_ID: u8 = 2;
pub const TRANSPORT_CC_URI: &str =
    "http://www.ietf.org/id/draft-holmer-rmcat-transport-wide-cc-extensions-01";

/// `packet` (RTP) with the transport-wide number `seq` in its header extension.
pub fn numbered(packet: &[u8], seq: u16) -> Result<Vec<u8>, VideoError> {
    crate::stream::check_header(packet).map_err(VideoError::Packet)?;
    let mut p =
        Packet::unmarshal(&mut &packet[..]).map_err(|e| VideoError::Packet(e.to_string()))?;
    p.header
        .set_extension(TRANSPORT_CC_ID, Bytes::copy_from_slice(&seq.to_be_bytes()))
        .map_err(|e| VideoError::Packet(e.to_string()))?;
    let bytes = p.marshal().map_err(|e| VideoError::Packet(e.to_string()))?;
    Ok(bytes.to_vec())
}

/// An RTP packet's stream and transport-wide number, where it carries one.
pub fn number_of(packet: &[u8]) -> Option<(u32, u16)> {
    // The RTP crate's parser panics on an extension element that runs past its block.
    crate::stream::check_header_fields(packet).ok()?;
    let header = rtp::header::Header::unmarshal(&mut &packet[..]).ok()?;
    let e = header.get_extension(TRANSPORT_CC_ID)?;
    (e.len() >= 2).then(|| (header.ssrc, u16::from_be_bytes([e[0], e[1]])))
}

/// The padding a probe packet carries at most (RTP's padding length is one byte).
pub const PROBE_PADDING: u8 = 255;

/// A padding-only RTP packet of stream `ssrc` (RFC 3550 §5.1: the P bit set, the padding's
/// length in its last byte, no payload) numbered `transport_seq`: what a sender probes the
/// link's room with. Receivers count it for the feedback and pass it over.
pub fn probe_packet(
    (ssrc, seq, timestamp): (u32, u16, u32),
    payload_type: u8,
    transport_seq: u16,
    padding: u8,
) -> Vec<u8> {
    let padding = padding.max(1);
    let mut p = Vec::with_capacity(20 + usize::from(padding));
    // V=2, P=1, X=1; no marker.
    p.push(0x80 | 0x20 | 0x10);
    p.push(payload_type & 0x7f);
    p.extend_from_slice(&seq.to_be_bytes());
    p.extend_from_slice(&timestamp.to_be_bytes());
    p.extend_from_slice(&ssrc.to_be_bytes());
    // The one-byte extension block (RFC 8285): one element of two bytes, one of padding.
    p.extend_from_slice(&[0xbe, 0xde, 0x00, 0x01]);
    p.push((TRANSPORT_CC_ID << 4) | 1);
    p.extend_from_slice(&transport_seq.to_be_bytes());
    p.push(0);
    p.resize(p.len() + usize::from(padding) - 1, 0);
    p.push(padding);
    p
}

/// Whether an (opened) RTP packet is padding only: a probe, with nothing to play.
pub fn is_padding_only(packet: &[u8]) -> bool {
    let Ok(at) = crate::stream::check_header_fields(packet) else {
        return false;
    };
    packet[0] & 0x20 != 0
        && packet
            .last()
            .is_some_and(|&pad| pad > 0 && at + usize::from(pad) == packet.len())
}

/// The receiver's record of arrivals, turned into feedback as often as it is asked. Each
/// report covers the arrivals of the one before it as well (RFC 8888 §3.1 lets a report
/// repeat what earlier ones said): a lost report costs the sender nothing, and a packet an
/// earlier report called missing that arrived late behind another stream's is reported
/// arrived even where the report that said so first is lost.
pub struct ArrivalRecorder {
    inner: interceptor::twcc::Recorder,
    /// What the last report covered, and what arrived since.
    reported: Vec<(u32, u16, i64)>,
    since: Vec<(u32, u16, i64)>,
}

impl std::fmt::Debug for ArrivalRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArrivalRecorder").finish_non_exhaustive()
    }
}

impl ArrivalRecorder {
    pub fn new(sender_ssrc: u32) -> Self {
        Self {
            inner: interceptor::twcc::Recorder::new(sender_ssrc),
            reported: Vec::new(),
            since: Vec::new(),
        }
    }

    /// A packet of stream `ssrc` numbered `seq` arrived at `arrival_us` (the receiver's clock).
    pub fn record(&mut self, ssrc: u32, seq: u16, arrival_us: u64) {
        self.since
            .push((ssrc, seq, i64::try_from(arrival_us).unwrap_or(i64::MAX)));
    }

    /// The feedback on what arrived since the last call and what the last call covered: RTCP
    /// packets, each marshalled; none where nothing arrived since.
    pub fn feedback(&mut self) -> Vec<Vec<u8>> {
        if self.since.is_empty() {
            return Vec::new();
        }
        for &(ssrc, seq, at) in self.reported.iter().chain(&self.since) {
            self.inner.record(ssrc, seq, at);
        }
        self.reported = std::mem::take(&mut self.since);
        self.inner
            .build_feedback_packet()
            .into_iter()
            .filter_map(|p| p.marshal().ok().map(|b| b.to_vec()))
            .collect()
    }
}

/// Transport feedback (RTCP): each number it reports and when that packet arrived (µs, the
/// receiver's clock), or `None` where it did not. `None` where `d` is not such feedback or
/// does not add up (more deltas claimed than it carries).
pub fn arrivals(d: &[u8]) -> Option<Vec<(u16, Option<i64>)>> {
    let fb = TransportLayerCc::unmarshal(&mut &d[..]).ok()?;
    let mut statuses = Vec::with_capacity(usize::from(fb.packet_status_count));
    for chunk in &fb.packet_chunks {
        match chunk {
            PacketStatusChunk::RunLengthChunk(r) => {
                statuses.extend(std::iter::repeat_n(
                    r.packet_status_symbol,
                    usize::from(r.run_length),
                ));
            }
            PacketStatusChunk::StatusVectorChunk(v) => {
                statuses.extend(v.symbol_list.iter().copied())
            }
        }
    }
    statuses.truncate(usize::from(fb.packet_status_count));
    let mut deltas = fb.recv_deltas.iter();
    let mut t = i64::from(fb.reference_time) * 64_000;
    let mut out = Vec::with_capacity(statuses.len());
    for (k, status) in statuses.into_iter().enumerate() {
        let seq = fb.base_sequence_number.wrapping_add(k as u16);
        let arrival = match status {
            SymbolTypeTcc::PacketReceivedSmallDelta | SymbolTypeTcc::PacketReceivedLargeDelta => {
                t += deltas.next()?.delta;
                Some(t)
            }
            _ => None,
        };
        out.push((seq, arrival));
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_probe_packet_is_rtp_padding_with_its_number_and_nothing_to_play() {
        let p = probe_packet((0x1234_5678, 7, 9000), 127, 4242, PROBE_PADDING);
        assert_eq!(p.len(), 12 + 8 + 255);
        assert!(is_padding_only(&p));
        assert_eq!(number_of(&p), Some((0x1234_5678, 4242)));
        // The RTP crate reads it as a packet of no payload.
        let parsed = Packet::unmarshal(&mut &p[..]).unwrap();
        assert!(parsed.header.padding && parsed.payload.is_empty());
        assert_eq!(parsed.header.sequence_number, 7);
        // A media packet is not padding, nor is one whose padding claims more than it has.
        let mut s = crate::stream::RtpSender::new(0x1234);
        let media = s
            .packetize(&[0, 0, 0, 1, 0x65, 1, 2, 3], 0)
            .unwrap()
            .remove(0);
        let media = numbered(&media, 1).unwrap();
        assert!(!is_padding_only(&media));
        let mut bad = p.clone();
        *bad.last_mut().unwrap() = 254;
        assert!(!is_padding_only(&bad));
    }

    #[test]
    fn each_report_repeats_the_last_so_that_a_lost_one_costs_nothing() {
        let mut r = ArrivalRecorder::new(7);
        // 10 (another stream's) arrives before 3..9: the first report calls them missing.
        for seq in [0u16, 1, 2, 10] {
            r.record(1, seq, 5_000_000 + u64::from(seq) * 1000);
        }
        let first = arrivals(&r.feedback()[0]).unwrap();
        assert!(
            first
                .iter()
                .filter(|(s, _)| (3..10).contains(s))
                .all(|(_, a)| a.is_none())
        );
        for seq in 3u16..10 {
            r.record(1, seq, 5_020_000 + u64::from(seq) * 1000);
        }
        let _lost_on_its_way = r.feedback();
        r.record(1, 11, 5_040_000);
        let third = arrivals(&r.feedback()[0]).unwrap();
        // The third says what the lost second said: 3..9 arrived, and 11.
        for seq in (3u16..10).chain([11]) {
            assert!(
                third.iter().any(|&(s, a)| s == seq && a.is_some()),
                "{seq} in {third:?}"
            );
        }
        assert_eq!(third.first().map(|p| p.0), Some(3));
        // Nothing new: no report.
        assert!(r.feedback().is_empty());
    }

    #[test]
    fn arrivals_recorded_come_back_from_the_feedback_with_the_losses_between() {
        let mut r = ArrivalRecorder::new(7);
        // 0..10 arrive 1 ms apart from 5 s on, except 3 and 4.
        for seq in (0u16..10).filter(|s| !matches!(s, 3 | 4)) {
            r.record(0xcafe, seq, 5_000_000 + u64::from(seq) * 1000);
        }
        let fb = r.feedback();
        assert_eq!(fb.len(), 1);
        let got = arrivals(&fb[0]).unwrap();
        assert_eq!(got.len(), 10);
        for (seq, arrival) in got {
            if matches!(seq, 3 | 4) {
                assert_eq!(arrival, None);
            } else {
                // The wire's unit is 250 µs.
                let want = 5_000_000 + i64::from(seq) * 1000;
                assert!((arrival.unwrap() - want).abs() <= 250, "{seq}: {arrival:?}");
            }
        }
        assert!(arrivals(&[0x80, 0xcd, 0, 1]).is_none(), "a short packet");
        assert!(r.feedback().is_empty(), "nothing new");
    }

    #[test]
    fn a_numbered_packet_says_its_number() {
        let mut s = crate::stream::RtpSender::new(0x1234);
        let p = s
            .packetize(&[0, 0, 0, 1, 0x65, 1, 2, 3], 0)
            .unwrap()
            .remove(0);
        assert_eq!(number_of(&p), None);
        let n = numbered(&p, 65_000).unwrap();
        assert_eq!(number_of(&n), Some((0x1234, 65_000)));
    }
}
