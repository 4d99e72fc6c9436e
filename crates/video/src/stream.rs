//! A camera's frames as RTP: the H.264 payload format of RFC 6184 (single NAL units, STAP-A
//! for the parameter sets, FU-A for what exceeds the MTU), the 90 kHz media clock, the marker
//! bit on each frame's last packet, and each frame's capture time on the robot's clock in the
//! abs-capture-time header extension (RFC 8285 one-byte form, its 64-bit NTP-format time), so
//! that the operator side knows how old a picture is. The receiver puts frames back together,
//! counts what was lost, and after a loss goes on at the next frame that does not depend on
//! what was lost (`reference`), or waits for the next key frame, rather than show a broken
//! picture.

use bytes::Bytes;
use rtp::codecs::h264::{H264Packet, H264Payloader};
use rtp::header::Header;
use rtp::packet::Packet;
use rtp::packetizer::{Depacketizer as _, Payloader as _};
use webrtc_util::marshal::{Marshal as _, Unmarshal as _};

use crate::VideoError;
use crate::reference::ReferenceChain;

/// The media clock of video (RFC 6184).
pub const CLOCK_HZ: u64 = 90_000;
/// The dynamic payload type vcr's streams use (an SDP names it).
pub const PAYLOAD_TYPE: u8 = 96;
/// The one-byte extension id of the capture time (an SDP `extmap` names it).
pub const CAPTURE_TIME_ID: u8 = 1;
pub const CAPTURE_TIME_URI: &str = "http://www.webrtc.org/experiments/rtp-hdrext/abs-capture-time";
/// Payload bytes a packet may carry: well inside a 1500-byte Ethernet frame with IP, UDP,
/// RTP, the extension and the link's authentication.
pub const MTU: usize = 1200;

/// Microseconds as a 64-bit NTP-format time (seconds in the high 32 bits, the fraction in the
/// low), and back.
fn ntp_from_us(us: u64) -> u64 {
    let secs = us / 1_000_000;
    let frac = ((us % 1_000_000) << 32) / 1_000_000;
    (secs << 32) | frac
}

fn us_from_ntp(ntp: u64) -> u64 {
    let secs = ntp >> 32;
    let frac = ntp & 0xffff_ffff;
    secs * 1_000_000 + ((frac * 1_000_000 + (1 << 31)) >> 32)
}

/// One camera's sender: frames in, datagrams out.
#[derive(Debug)]
pub struct RtpSender {
    ssrc: u32,
    seq: u16,
    payloader: H264Payloader,
}

impl RtpSender {
    pub fn new(ssrc: u32) -> Self {
        Self {
            ssrc,
            seq: 0,
            payloader: H264Payloader::default(),
        }
    }

    /// The datagrams of one access unit (Annex B) captured at `capture_us` on the robot's
    /// clock.
    pub fn packetize(
        &mut self,
        annexb: &[u8],
        capture_us: u64,
    ) -> Result<Vec<Vec<u8>>, VideoError> {
        let payloads = self
            .payloader
            .payload(MTU, &Bytes::copy_from_slice(annexb))
            .map_err(|e| VideoError::Packet(e.to_string()))?;
        let timestamp = (capture_us * CLOCK_HZ / 1_000_000) as u32;
        let capture = Bytes::copy_from_slice(&ntp_from_us(capture_us).to_be_bytes());
        let last = payloads.len().saturating_sub(1);
        let mut out = Vec::with_capacity(payloads.len());
        for (k, payload) in payloads.into_iter().enumerate() {
            let mut header = Header {
                version: 2,
                marker: k == last,
                payload_type: PAYLOAD_TYPE,
                sequence_number: self.seq,
                timestamp,
                ssrc: self.ssrc,
                ..Header::default()
            };
            header
                .set_extension(CAPTURE_TIME_ID, capture.clone())
                .map_err(|e| VideoError::Packet(e.to_string()))?;
            self.seq = self.seq.wrapping_add(1);
            let bytes = Packet { header, payload }
                .marshal()
                .map_err(|e| VideoError::Packet(e.to_string()))?;
            out.push(bytes.to_vec());
        }
        Ok(out)
    }
}

/// A whole frame as received.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReceivedFrame {
    pub annexb: Vec<u8>,
    pub rtp_timestamp: u32,
    /// On the sender's clock, where the sender says (abs-capture-time).
    pub capture_us: Option<u64>,
    /// Holds an IDR picture: decodable on its own.
    pub key: bool,
}

/// What a receiver has counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ReceiverStats {
    pub packets: u64,
    pub bytes: u64,
    /// Sequence numbers that never came.
    pub lost: u64,
    /// Packets refused: malformed, another payload type, another stream.
    pub refused: u64,
    /// Packets that came after later ones had (reordered beyond waiting for, or repeated):
    /// passed over.
    pub late: u64,
    pub frames: u64,
    /// Frames dropped because a packet of theirs (or of a frame they depend on) was lost.
    pub frames_dropped: u64,
    /// Frames shown after a loss without a key frame: only non-reference frames were lost.
    pub frames_recovered: u64,
}

/// One stream's receiver: datagrams in, whole frames out.
#[derive(Debug)]
pub struct RtpReceiver {
    payload_type: u8,
    ssrc: Option<u32>,
    depacketizer: H264Packet,
    next_seq: Option<u16>,
    frame: Vec<u8>,
    frame_timestamp: Option<u32>,
    frame_capture_us: Option<u64>,
    /// A packet of the current frame was lost.
    broken: bool,
    /// Which frames the decoder can take after a loss.
    chain: ReferenceChain,
    pub stats: ReceiverStats,
}

/// Checks a datagram's RTP header against RFC 3550 and RFC 8285 before it is parsed: the
/// fixed header, the CSRCs, the extension block and each of its elements, and the padding all
/// within the datagram. (The RTP parser underneath trusts an element's length and panics on
/// one that runs past the block: found by fuzzing.)
pub(crate) fn check_header(d: &[u8]) -> Result<(), String> {
    let at = check_header_fields(d)?;
    if d[0] & 0x20 != 0 {
        let pad = usize::from(d[d.len() - 1]);
        if pad == 0 || at + pad > d.len() {
            return Err(format!("padding of {pad} bytes does not fit"));
        }
    }
    Ok(())
}

/// As [`check_header`] without the padding, which an SRTP packet's tag hides until it is
/// opened; where the header ends.
pub(crate) fn check_header_fields(d: &[u8]) -> Result<usize, String> {
    let short = |what: &str| Err(format!("{} bytes: too short for {what}", d.len()));
    if d.len() < 12 {
        return short("the fixed header");
    }
    let extension = d[0] & 0x10 != 0;
    let mut at = 12 + 4 * usize::from(d[0] & 0x0f);
    if d.len() < at {
        return short("its CSRCs");
    }
    if extension {
        let Some(head) = d.get(at..at + 4) else {
            return short("the extension header");
        };
        let profile = u16::from_be_bytes([head[0], head[1]]);
        let end = at + 4 + 4 * usize::from(u16::from_be_bytes([head[2], head[3]]));
        if d.len() < end {
            return short("the extension block");
        }
        let block = &d[at + 4..end];
        let mut k = 0;
        while k < block.len() {
            let b = block[k];
            let len = match profile {
                0xbede if b == 0 => 0,
                // Id 15 ends the elements.
                0xbede if b >> 4 == 15 => break,
                0xbede => {
                    k += 1;
                    usize::from(b & 0x0f) + 1
                }
                p if p & 0xfff0 == 0x1000 && b == 0 => 0,
                p if p & 0xfff0 == 0x1000 => {
                    let Some(&l) = block.get(k + 1) else {
                        return Err("a two-byte extension element without its length".into());
                    };
                    k += 2;
                    usize::from(l)
                }
                _ => break,
            };
            if b == 0 {
                k += 1;
                continue;
            }
            if k + len > block.len() {
                return Err("a header extension element runs past its block".into());
            }
            k += len;
        }
        at = end;
    }
    Ok(at)
}

/// Checks an RFC 6184 payload's aggregation structure before it is taken apart: each NAL unit
/// of a STAP-A has its two length bytes and that many bytes. (The depacketizer underneath
/// reads past the end of a STAP-A with a stray byte after its last unit: found by fuzzing.)
fn check_payload(p: &[u8]) -> Result<(), String> {
    const STAP_A: u8 = 24;
    if p.first().is_some_and(|b| b & 0x1f == STAP_A) {
        let mut at = 1;
        while at < p.len() {
            let Some(len) = p.get(at..at + 2) else {
                return Err("a STAP-A unit without its length".into());
            };
            at += 2 + usize::from(u16::from_be_bytes([len[0], len[1]]));
            if at > p.len() {
                return Err("a STAP-A unit runs past the packet".into());
            }
        }
    }
    Ok(())
}

/// Whether an Annex B access unit holds an IDR slice (NAL unit type 5).
pub fn has_idr(annexb: &[u8]) -> bool {
    crate::reference::nal_units(annexb).any(|nal| nal[0] & 0x1f == 5)
}

/// Feedback `packet` as RFC 3550 §6.1 has RTCP go, compound: behind a receiver report of
/// `receiver_ssrc` (with no report blocks), which standard senders (GStreamer's session)
/// require before they read what follows.
pub fn compound(receiver_ssrc: u32, packet: &[u8]) -> Vec<u8> {
    let rr = rtcp::receiver_report::ReceiverReport {
        ssrc: receiver_ssrc,
        ..Default::default()
    };
    let mut out = rr.marshal().map_or_else(|_| Vec::new(), |b| b.to_vec());
    out.extend_from_slice(packet);
    out
}

/// A picture loss indication (RFC 4585, RTCP payload-specific feedback): the receiver of
/// stream `media_ssrc` asks its sender for a key frame, having lost a picture.
pub fn picture_loss_indication(sender_ssrc: u32, media_ssrc: u32) -> Vec<u8> {
    use webrtc_util::marshal::Marshal as _;
    let pli = rtcp::payload_feedbacks::picture_loss_indication::PictureLossIndication {
        sender_ssrc,
        media_ssrc,
    };
    pli.marshal().map_or_else(|_| Vec::new(), |b| b.to_vec())
}

/// The streams a datagram asks key frames of: its picture loss indications, alone or in a
/// compound packet as a standard receiver sends them.
pub fn parse_picture_loss_indication(d: &[u8]) -> Option<u32> {
    rtcp_packets(d).iter().find_map(|p| {
        p.as_any()
            .downcast_ref::<rtcp::payload_feedbacks::picture_loss_indication::PictureLossIndication>()
            .map(|pli| pli.media_ssrc)
    })
}

/// The RTCP packets of a datagram (compound or not); none where it is not RTCP (version 2, a
/// first packet type of 200–206, RFC 5761 §4) or the RTCP parser refuses it.
pub(crate) fn rtcp_packets(d: &[u8]) -> Vec<Box<dyn rtcp::packet::Packet + Send + Sync>> {
    if d.len() < 8 || d.len() > 1500 || d[0] >> 6 != 2 || !(200..=206).contains(&d[1]) {
        return Vec::new();
    }
    let mut bytes = Bytes::copy_from_slice(d);
    rtcp::packet::unmarshal(&mut bytes).unwrap_or_default()
}

impl RtpReceiver {
    /// The stream it takes, once it has heard one.
    pub fn ssrc(&self) -> Option<u32> {
        self.ssrc
    }

    /// Whether it shows nothing until a key frame (at the start, and since a reference frame
    /// was lost): the time to ask the sender for one.
    pub fn awaiting_key(&self) -> bool {
        self.chain.awaiting_key()
    }

    /// A receiver of `payload_type`, taking the first stream (SSRC) it hears.
    pub fn new(payload_type: u8) -> Self {
        Self {
            payload_type,
            ssrc: None,
            depacketizer: H264Packet::default(),
            next_seq: None,
            frame: Vec::new(),
            frame_timestamp: None,
            frame_capture_us: None,
            broken: false,
            chain: ReferenceChain::default(),
            stats: ReceiverStats::default(),
        }
    }

    fn refuse(&mut self, why: String) -> VideoError {
        self.stats.refused += 1;
        VideoError::Packet(why)
    }

    /// Takes one datagram; returns the frame it completed, if any. A malformed packet is an
    /// error and changes nothing else.
    pub fn push(&mut self, datagram: &[u8]) -> Result<Option<ReceivedFrame>, VideoError> {
        check_header(datagram).map_err(|why| self.refuse(why))?;
        let packet = Packet::unmarshal(&mut &datagram[..])
            .map_err(|e| self.refuse(format!("{} bytes: {e}", datagram.len())))?;
        let h = &packet.header;
        if h.version != 2 || h.payload_type != self.payload_type {
            return Err(self.refuse(format!(
                "version {} payload type {} (expected 2 and {})",
                h.version, h.payload_type, self.payload_type
            )));
        }
        if *self.ssrc.get_or_insert(h.ssrc) != h.ssrc {
            return Err(self.refuse(format!("another stream (SSRC {:#x})", h.ssrc)));
        }
        self.stats.packets += 1;
        self.stats.bytes += datagram.len() as u64;
        let Some(gap) = self.gap(h.sequence_number) else {
            self.stats.late += 1;
            return Ok(None);
        };
        let first_of_frame = self.frame_timestamp != Some(h.timestamp);
        if first_of_frame {
            // A new frame began before the last one's marker: that one is incomplete.
            if self.frame_timestamp.is_some() {
                self.drop_frame();
            }
            self.frame_timestamp = Some(h.timestamp);
            self.frame_capture_us = h
                .get_extension(CAPTURE_TIME_ID)
                .filter(|e| e.len() >= 8)
                .map(|e| us_from_ntp(u64::from_be_bytes(e[..8].try_into().unwrap_or([0; 8]))));
        }
        if gap > 0 {
            self.stats.lost += u64::from(gap);
            self.chain.lost();
            // Lost before a frame's first packet: whose they were, its head says. A frame
            // that starts with the head of a NAL unit lost nothing of its own.
            self.broken |= !first_of_frame || !self.depacketizer.is_partition_head(&packet.payload);
        }
        let depacketized = check_payload(&packet.payload)
            .map_err(|why| VideoError::Packet(format!("the H.264 payload: {why}")))
            .and_then(|()| {
                self.depacketizer
                    .depacketize(&packet.payload)
                    .map_err(|e| VideoError::Packet(format!("the H.264 payload: {e}")))
            });
        match depacketized {
            Ok(nal) => self.frame.extend_from_slice(&nal),
            Err(e) => {
                self.broken = true;
                self.stats.refused += 1;
                return Err(e);
            }
        }
        if !h.marker {
            return Ok(None);
        }
        Ok(self.finish(h.timestamp))
    }

    /// The packets missing before `seq` (none for the next one), or none at all where `seq` is
    /// late or repeated: already given up on, or already taken.
    fn gap(&mut self, seq: u16) -> Option<u16> {
        let ahead = self.next_seq.map_or(0, |want| seq.wrapping_sub(want));
        if ahead >= 0x8000 {
            return None;
        }
        self.next_seq = Some(seq.wrapping_add(1));
        Some(ahead)
    }

    fn drop_frame(&mut self) {
        self.stats.frames_dropped += 1;
        self.chain.lost();
        self.frame.clear();
        self.broken = false;
        self.frame_timestamp = None;
        self.depacketizer = H264Packet::default();
    }

    /// The frame is complete: shown unless broken or predicted from a frame that was lost.
    fn finish(&mut self, timestamp: u32) -> Option<ReceivedFrame> {
        let annexb = std::mem::take(&mut self.frame);
        let key = has_idr(&annexb);
        let broken = self.broken;
        self.broken = false;
        self.frame_timestamp = None;
        if broken {
            self.chain.lost();
        }
        if broken || !self.chain.take(&annexb, key) {
            self.stats.frames_dropped += 1;
            return None;
        }
        self.stats.frames_recovered = self.chain.recovered;
        self.stats.frames += 1;
        Some(ReceivedFrame {
            annexb,
            rtp_timestamp: timestamp,
            capture_us: self.frame_capture_us,
            key,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{EncoderSettings, H264Decoder, H264Encoder, psnr_db, tests::picture};

    #[test]
    fn a_picture_loss_indication_names_its_stream_and_nothing_else_passes_for_one() {
        let pli = picture_loss_indication(7, 0xdead_beef);
        assert_eq!(pli.len(), 12);
        assert_eq!(parse_picture_loss_indication(&pli), Some(0xdead_beef));
        let mut other = pli.clone();
        other[0] = 0x82; // FMT 2: another feedback message
        assert_eq!(parse_picture_loss_indication(&other), None);
        assert_eq!(parse_picture_loss_indication(&pli[..8]), None);
        assert_eq!(parse_picture_loss_indication(&[0x80; 12]), None);
        // As GStreamer's session sends it: behind a receiver report, beside a NACK.
        use webrtc_util::marshal::Marshal as _;
        let rr = rtcp::receiver_report::ReceiverReport {
            ssrc: 7,
            ..Default::default()
        };
        let nack = crate::rtx::nack(7, 0xdead_beef, &[3, 4]);
        let mut compound = rr.marshal().unwrap().to_vec();
        compound.extend_from_slice(&nack);
        assert_eq!(parse_picture_loss_indication(&compound), None);
        compound.extend_from_slice(&pli);
        assert_eq!(parse_picture_loss_indication(&compound), Some(0xdead_beef));
        let ours = super::compound(7, &pli);
        assert_eq!(ours.len(), 8 + 12);
        assert_eq!(parse_picture_loss_indication(&ours), Some(0xdead_beef));
        assert_eq!(crate::rtx::parse_nacks(&super::compound(7, &nack)).len(), 1);
    }

    fn encoded(frames: u32) -> Vec<(Vec<u8>, Vec<u8>)> {
        let (w, h) = (320, 240);
        let mut enc = H264Encoder::new(w, h, &EncoderSettings::for_rate(15.0)).unwrap();
        (0..frames)
            .map(|k| {
                let rgb = picture(w, h, k);
                let au = enc.encode(&rgb, false).unwrap().expect("no frame skipped");
                (rgb, au.annexb)
            })
            .collect()
    }

    #[test]
    fn capture_time_survives_the_ntp_format() {
        for us in [
            0,
            1,
            999_999,
            1_000_000,
            123_456_789_012,
            u64::from(u32::MAX) * 1000,
        ] {
            assert_eq!(us_from_ntp(ntp_from_us(us)), us);
        }
    }

    #[test]
    fn frames_cross_as_packets_and_come_back_whole_with_their_capture_time() {
        let mut tx = RtpSender::new(0x1234);
        let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
        let mut dec = H264Decoder::new().unwrap();
        let mut fragmented = false;
        for (k, (rgb, au)) in encoded(20).into_iter().enumerate() {
            let capture = 5_000_000 + k as u64 * 66_667;
            let packets = tx.packetize(&au, capture).unwrap();
            fragmented |= packets.len() > 2;
            assert!(packets.iter().all(|p| p.len() <= MTU + 40));
            let mut got = None;
            for p in &packets {
                if let Some(f) = rx.push(p).unwrap() {
                    got = Some(f);
                }
            }
            let f = got.expect("the frame came back on its last packet");
            assert_eq!(f.capture_us, Some(capture));
            assert_eq!(f.rtp_timestamp, (capture * 9 / 100) as u32);
            let pic = dec.decode(&f.annexb).unwrap().unwrap();
            assert!(psnr_db(&rgb, &pic.rgb).unwrap() > 30.0);
        }
        assert!(fragmented, "the key frame needed FU-A");
        assert_eq!((rx.stats.lost, rx.stats.frames), (0, 20));
    }

    /// The frames shown of `frames` where `lose(frame, packet, packets)` says which packets
    /// are lost, and the receiver's counts.
    fn shown_losing(
        frames: u32,
        lose: impl Fn(usize, usize, usize) -> bool,
    ) -> (Vec<(usize, bool)>, ReceiverStats) {
        let mut tx = RtpSender::new(7);
        let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
        let mut shown = Vec::new();
        for (k, (_, au)) in encoded(frames).into_iter().enumerate() {
            let packets = tx.packetize(&au, k as u64 * 66_667).unwrap();
            for (n, p) in packets.iter().enumerate() {
                if lose(k, n, packets.len()) {
                    continue;
                }
                if let Some(f) = rx.push(p).unwrap() {
                    shown.push((k, f.key));
                }
            }
        }
        (shown, rx.stats)
    }

    #[test]
    fn after_a_lost_reference_frame_nothing_is_shown_until_the_next_key_frame() {
        // Two temporal layers: the odd frames are non-reference frames, the even ones
        // reference frames; key frames every 16.
        let (shown, stats) = shown_losing(40, |k, n, len| k == 4 && n == len - 1);
        let ks: Vec<usize> = shown.iter().map(|(k, _)| *k).collect();
        // 0..=3 shown, 4 lost, 5..=15 depend on it, 16 is the next key frame.
        assert_eq!(&ks[..4], &[0, 1, 2, 3]);
        assert_eq!(ks[4], 16, "{ks:?}");
        assert!(shown[4].1);
        assert_eq!(stats.lost, 1, "{stats:?}");
        assert_eq!(ks.len(), 40 - 12, "{ks:?}");
        assert_eq!(stats.frames_recovered, 0);
    }

    #[test]
    fn a_lost_non_reference_frame_costs_that_frame_alone() {
        // Frames 3 and 7 lost (a packet each at this size).
        let (shown, stats) = shown_losing(12, |k, _, _| k == 3 || k == 7);
        let ks: Vec<usize> = shown.iter().map(|(k, _)| *k).collect();
        assert_eq!(ks, [0, 1, 2, 4, 5, 6, 8, 9, 10, 11], "{stats:?}");
        assert_eq!((stats.lost, stats.frames_recovered), (2, 2), "{stats:?}");
    }

    #[test]
    fn a_repeated_or_late_packet_is_passed_over_and_the_frame_comes_back_whole() {
        let rgb = picture(640, 480, 0);
        let mut enc = H264Encoder::new(640, 480, &EncoderSettings::for_rate(15.0)).unwrap();
        let au = enc.encode(&rgb, true).unwrap().unwrap().annexb;
        let packets = RtpSender::new(5).packetize(&au, 0).unwrap();
        assert!(packets.len() >= 4, "a key frame in several FU-A fragments");
        let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
        let mut got = None;
        for (k, p) in packets.iter().enumerate() {
            got = rx.push(p).unwrap().or(got);
            if k == 2 {
                // A fragment before again, as a network may repeat or hold one back.
                assert!(rx.push(&packets[1]).unwrap().is_none());
            }
        }
        let f = got.expect("the frame came back");
        let pic = H264Decoder::new()
            .unwrap()
            .decode(&f.annexb)
            .unwrap()
            .unwrap();
        assert!(psnr_db(&rgb, &pic.rgb).unwrap() > 30.0);
        assert_eq!((rx.stats.late, rx.stats.lost, rx.stats.frames), (1, 0, 1));
    }

    #[test]
    fn a_key_frame_after_a_frame_that_lost_its_tail_is_shown_at_once() {
        let (w, h) = (320, 240);
        let mut enc = H264Encoder::new(w, h, &EncoderSettings::for_rate(15.0)).unwrap();
        let mut tx = RtpSender::new(8);
        let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
        let mut shown = Vec::new();
        for k in 0..6u32 {
            let au = enc.encode(&picture(w, h, k), k == 4).unwrap().unwrap();
            let packets = tx.packetize(&au.annexb, u64::from(k) * 66_667).unwrap();
            for (n, p) in packets.iter().enumerate() {
                // Frame 3 loses its last packet; frame 4 is a key frame.
                if k == 3 && n == packets.len() - 1 {
                    continue;
                }
                if let Some(f) = rx.push(p).unwrap() {
                    shown.push(k);
                    assert_eq!(f.key, k == 0 || k == 4);
                }
            }
        }
        assert_eq!(shown, [0, 1, 2, 4, 5], "{:?}", rx.stats);
    }

    #[test]
    fn malformed_and_foreign_packets_are_refused_and_change_nothing() {
        let mut tx = RtpSender::new(9);
        let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
        let frames = encoded(2);
        let packets = tx.packetize(&frames[0].1, 0).unwrap();
        assert!(rx.push(&[0x80, 96]).is_err(), "truncated");
        assert!(rx.push(&[]).is_err(), "empty");
        let mut other = packets[0].clone();
        other[1] = (other[1] & 0x80) | 97;
        assert!(rx.push(&other).is_err(), "payload type 97");
        // The stream itself is untouched by them: the frame comes back whole.
        let mut got = None;
        for p in &packets {
            got = rx.push(p).unwrap().or(got);
        }
        assert!(got.is_some_and(|f| f.key), "{:?}", rx.stats);
        assert_eq!((rx.stats.lost, rx.stats.frames_dropped), (0, 0));
        assert!(rx.stats.refused >= 3, "{:?}", rx.stats);
    }

    #[test]
    fn an_extension_element_running_past_its_block_is_refused_not_a_panic() {
        // As the fuzzer found it: a 12-byte block whose first element takes 9 bytes and whose
        // second claims 16.
        let mut d = vec![
            0x90, 96, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0xbe, 0xde, 0, 3, 0x17,
        ];
        d.extend_from_slice(&[0; 8]);
        d.extend_from_slice(&[0x1f, 0, 0]);
        d.extend_from_slice(&[0x78, 0, 12]);
        let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
        let err = rx.push(&d).unwrap_err();
        assert!(err.to_string().contains("runs past its block"), "{err}");
        let fuzzed = [
            49, 144, 96, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 190, 222, 0, 3, 23, 0, 0, 0, 0, 0, 0, 0, 0,
            0, 0, 0, 120, 0, 12, 103, 66, 192, 13, 140, 104, 71, 32, 30, 17, 8, 212, 0, 4, 104,
            206, 60, 128, 255, 144, 224, 0, 1, 0, 108, 31, 0, 0, 0, 0, 1, 190, 222, 0, 3, 23, 0, 0,
            0, 0, 4, 9, 248, 148, 71, 230, 55, 210, 49,
        ];
        // A STAP-A with a stray byte after its last unit.
        let mut tx = RtpSender::new(3);
        let mut stap = tx
            .packetize(
                &[
                    0, 0, 0, 1, 0x67, 1, 2, 0, 0, 0, 1, 0x68, 3, 4, 0, 0, 0, 1, 0x65, 9, 9,
                ],
                0,
            )
            .unwrap()[0]
            .clone();
        stap.push(7);
        let err = RtpReceiver::new(PAYLOAD_TYPE).push(&stap).unwrap_err();
        assert!(err.to_string().contains("STAP-A"), "{err}");
        let mut rest = &fuzzed[..];
        while let Some((&n, tail)) = rest.split_first() {
            let (datagram, after) = tail.split_at(usize::from(n).min(tail.len()));
            let _ = rx.push(datagram);
            rest = after;
        }
    }
}
