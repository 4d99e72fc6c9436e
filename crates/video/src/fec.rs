//! Forward error correction for a camera's frames, where a round trip is too long to ask for
//! a lost packet again: each frame's packets are one Reed–Solomon block (the
//! `reed-solomon-simd` crate's code), and a share of repair packets follows them, so that the
//! receiver rebuilds up to as many lost packets of the frame as there are repairs, without a
//! round trip and without a key frame. The receiver's side holds packets behind a gap only
//! until the frame's repairs could have come ([`FecReceiver`]), and is also the jitter buffer
//! that puts reordered packets back in order.
//!
//! A repair is an RTP packet of its own payload type ([`FEC_PAYLOAD_TYPE`]) and SSRC, so that
//! a receiver that does not know it passes it over. Its payload is vcr's (no RTP FEC format
//! carries Reed–Solomon repairs of whole frames): the protected stream's SSRC (4 bytes), the
//! block's first sequence number (2), its packet count (2), its repair count (1), this
//! repair's index (1), and the repair shard. A packet's shard is its media, not its header as
//! sent — marker, timestamp, capture time and payload, behind their length — so that what the
//! sender's pacer adds later (the transport-wide number) changes nothing protected.

use std::collections::{BTreeMap, HashMap};

use bytes::Bytes;
use rtp::header::Header;
use rtp::packet::Packet;
use webrtc_util::marshal::{Marshal as _, Unmarshal as _};

use crate::VideoError;
use crate::stream::CAPTURE_TIME_ID;

/// The repairs' dynamic payload type.
pub const FEC_PAYLOAD_TYPE: u8 = 127;
/// The repair payload's header: SSRC, first sequence number, counts and index.
const REPAIR_HEADER: usize = 10;
/// Packets a block may have (a key frame of several hundred kilobytes is far fewer).
const MAX_BLOCK: usize = 1024;

/// How much repair each frame carries.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FecConfig {
    pub enabled: bool,
    /// Repair packets per media packet of a frame (rounded up; at least one a frame).
    pub overhead: f64,
    /// The same for a frame that no later frame is predicted from (`nal_ref_idc` 0): its loss
    /// costs that frame alone, so its repairs are worth less; 0 sends it none.
    pub non_reference_overhead: f64,
    /// How long the receiver holds the packets behind a gap for the frame's repairs (ms).
    pub hold_ms: f64,
}

impl Default for FecConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            overhead: 0.15,
            non_reference_overhead: 0.0,
            hold_ms: 80.0,
        }
    }
}

impl FecConfig {
    /// Checks the numbers; names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.overhead.is_finite() && self.overhead > 0.0 && self.overhead <= 1.0) {
            return Err(format!("overhead = {} is not in (0, 1]", self.overhead));
        }
        let n = self.non_reference_overhead;
        if !(n.is_finite() && (0.0..=1.0).contains(&n)) {
            return Err(format!("non_reference_overhead = {n} is not in [0, 1]"));
        }
        if !(self.hold_ms.is_finite() && self.hold_ms > 0.0 && self.hold_ms <= 2000.0) {
            return Err(format!("hold_ms = {} is not in (0, 2000]", self.hold_ms));
        }
        Ok(())
    }

    /// The repairs a frame of `packets` packets carries, a `reference` frame or not.
    pub fn repairs(&self, packets: usize, reference: bool) -> usize {
        let share = if reference {
            self.overhead
        } else {
            self.non_reference_overhead
        };
        if share == 0.0 {
            return 0;
        }
        ((packets as f64 * share).ceil() as usize).max(1)
    }
}

/// An RTP packet, where the datagram is one (checked first: the RTP crate's parser panics on
/// an extension element that runs past its block).
pub(crate) fn parsed(datagram: &[u8]) -> Option<Packet> {
    crate::stream::check_header(datagram).ok()?;
    Packet::unmarshal(&mut &datagram[..]).ok()
}

/// A datagram's RTP timestamp, read off its fixed header.
fn timestamp_of(datagram: &[u8]) -> Option<u32> {
    let b = datagram.get(4..8)?;
    Some(u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
}

/// A media packet's protected part: its length (2 bytes) and marker, timestamp, capture
/// time and payload; None where it does not fit the lengths.
fn shard_of(p: &Packet) -> Option<Vec<u8>> {
    let capture = p.header.get_extension(CAPTURE_TIME_ID).unwrap_or_default();
    let mut s = Vec::with_capacity(8 + capture.len() + p.payload.len());
    s.extend_from_slice(&[0, 0, u8::from(p.header.marker)]);
    s.extend_from_slice(&p.header.timestamp.to_be_bytes());
    s.push(u8::try_from(capture.len()).ok()?);
    s.extend_from_slice(&capture);
    s.extend_from_slice(&p.payload);
    let len = u16::try_from(s.len() - 2).ok()?;
    s[..2].copy_from_slice(&len.to_be_bytes());
    Some(s)
}

/// The media packet a shard holds, as stream `ssrc`'s packet `seq` of `payload_type`.
fn packet_of(shard: &[u8], ssrc: u32, seq: u16, payload_type: u8) -> Option<Vec<u8>> {
    let len = usize::from(u16::from_be_bytes([*shard.first()?, *shard.get(1)?]));
    let body = shard.get(2..2 + len)?;
    let (&marker, rest) = body.split_first()?;
    let timestamp = u32::from_be_bytes(rest.get(..4)?.try_into().ok()?);
    let capture_len = usize::from(*rest.get(4)?);
    let capture = rest.get(5..5 + capture_len)?;
    let payload = rest.get(5 + capture_len..)?;
    let mut header = Header {
        version: 2,
        marker: marker != 0,
        payload_type,
        sequence_number: seq,
        timestamp,
        ssrc,
        ..Header::default()
    };
    if !capture.is_empty() {
        header
            .set_extension(CAPTURE_TIME_ID, Bytes::copy_from_slice(capture))
            .ok()?;
    }
    let packet = Packet {
        header,
        payload: Bytes::copy_from_slice(payload),
    };
    packet.marshal().ok().map(|b| b.to_vec())
}

/// Shards padded to one even length, as the code takes them.
fn padded(shards: &mut [Vec<u8>]) {
    let len = shards
        .iter()
        .map(Vec::len)
        .max()
        .unwrap_or(0)
        .next_multiple_of(2)
        .max(2);
    for s in shards {
        s.resize(len, 0);
    }
}

/// A camera's repair sender.
#[derive(Debug)]
pub struct FecSender {
    config: FecConfig,
    ssrc: u32,
    seq: u16,
}

impl FecSender {
    /// Repairs sent as stream `ssrc` (not the camera's own).
    pub fn new(config: FecConfig, ssrc: u32) -> Self {
        Self {
            config,
            ssrc,
            seq: 0,
        }
    }

    pub fn config(&self) -> &FecConfig {
        &self.config
    }

    /// The repair packets of one frame's media packets (in their order, as sent): as many as
    /// its kind deserves, which every packet's payload header says (RFC 6184 §5.3: the NAL
    /// unit's, a fragment's or an aggregate's `nal_ref_idc`, the highest of its units').
    pub fn protect(&mut self, media: &[Vec<u8>]) -> Result<Vec<Vec<u8>>, VideoError> {
        let bad = |why: String| VideoError::Packet(format!("protecting a frame: {why}"));
        if media.len() > MAX_BLOCK {
            return Err(bad(format!("{} packets in one frame", media.len())));
        }
        let packets = media
            .iter()
            .map(|p| parsed(p).ok_or_else(|| bad("a packet that is not RTP".into())))
            .collect::<Result<Vec<_>, _>>()?;
        let head = &packets
            .first()
            .ok_or_else(|| bad("no packet".into()))?
            .header;
        let mut shards = packets
            .iter()
            .map(|p| shard_of(p).ok_or_else(|| bad("a packet too long to protect".into())))
            .collect::<Result<Vec<_>, _>>()?;
        let reference = packets.iter().any(|p| {
            p.payload.first().is_some_and(|&b| {
                h264_reader::nal::NalHeader::new(b).is_ok_and(|h| h.nal_ref_idc() > 0)
            })
        });
        let repairs = self.config.repairs(media.len(), reference);
        if repairs == 0 {
            return Ok(Vec::new());
        }
        padded(&mut shards);
        let recovery = reed_solomon_simd::encode(media.len(), repairs, &shards)
            .map_err(|e| bad(e.to_string()))?;
        recovery
            .into_iter()
            .enumerate()
            .map(|(index, shard)| {
                let mut payload = Vec::with_capacity(REPAIR_HEADER + shard.len());
                payload.extend_from_slice(&head.ssrc.to_be_bytes());
                payload.extend_from_slice(&head.sequence_number.to_be_bytes());
                payload.extend_from_slice(&(media.len() as u16).to_be_bytes());
                payload.extend_from_slice(&[repairs as u8, index as u8]);
                payload.extend_from_slice(&shard);
                let header = Header {
                    version: 2,
                    payload_type: FEC_PAYLOAD_TYPE,
                    sequence_number: self.seq,
                    timestamp: head.timestamp,
                    ssrc: self.ssrc,
                    ..Header::default()
                };
                self.seq = self.seq.wrapping_add(1);
                Packet {
                    header,
                    payload: payload.into(),
                }
                .marshal()
                .map(|b| b.to_vec())
                .map_err(|e| bad(e.to_string()))
            })
            .collect()
    }
}

/// What the repairs did at a receiver.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct FecStats {
    /// Repair packets taken.
    pub repairs: u64,
    pub repair_bytes: u64,
    /// Media packets rebuilt from repairs.
    pub recovered: u64,
    /// Gaps given up on: more lost than the frame's repairs could rebuild, or the repairs
    /// lost too (the receiver behind then waits for a key frame as without repair).
    pub unrecovered: u64,
    /// Repairs refused: malformed, for another stream, or claiming a block that does not fit
    /// the packets they protect.
    pub refused: u64,
    /// Packets put back in order (they came after a later one, within the hold).
    pub reordered: u64,
}

/// One frame's block as the repairs describe it.
#[derive(Debug)]
struct Block {
    count: u16,
    repairs: u8,
    shards: BTreeMap<usize, Vec<u8>>,
}

/// A camera's receiving side of the repairs, in front of its RTP receiver: media packets and
/// repairs in, media packets out in sequence order, each gap filled from the frame's repairs
/// where they suffice, or given up on once the hold has passed.
#[derive(Debug)]
pub struct FecReceiver {
    media_payload_type: u8,
    hold_us: u64,
    ssrc: Option<u32>,
    /// The next sequence number to hand on.
    next: Option<u16>,
    /// Media packets waiting behind a gap, by sequence number, and since when the frames at
    /// the gap have had nothing new (the hold runs from their last packet or repair).
    waiting: BTreeMap<u16, Vec<u8>>,
    waiting_since_us: Option<u64>,
    /// The timestamp of the last packet handed on: a gap's frame, or the one before it.
    last_timestamp: Option<u32>,
    /// Recent media packets' shards by sequence number, for rebuilding a block.
    shards: HashMap<u16, Vec<u8>>,
    /// Blocks by first sequence number.
    blocks: HashMap<u16, Block>,
    pub stats: FecStats,
}

/// Media packets kept for the blocks still open: several key frames.
const SHARDS_KEPT: usize = 4096;

impl FecReceiver {
    pub fn new(media_payload_type: u8, config: &FecConfig) -> Self {
        Self {
            media_payload_type,
            hold_us: (config.hold_ms * 1e3) as u64,
            ssrc: None,
            next: None,
            waiting: BTreeMap::new(),
            waiting_since_us: None,
            last_timestamp: None,
            shards: HashMap::new(),
            blocks: HashMap::new(),
            stats: FecStats::default(),
        }
    }

    /// Holds a gap this long from now on: as long as a retransmission takes, where one can
    /// come in time.
    pub fn set_hold_us(&mut self, hold_us: u64) {
        self.hold_us = hold_us;
    }

    /// Whether a datagram (opened) is a repair rather than media.
    fn is_repair(datagram: &[u8]) -> bool {
        datagram.len() >= 2 && datagram[1] & 0x7f == FEC_PAYLOAD_TYPE
    }

    /// Takes one opened datagram at `now_us`; gives the media packets now due, in order.
    pub fn push(&mut self, datagram: &[u8], now_us: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        if Self::is_repair(datagram) {
            if self.take_repair(datagram, now_us).is_err() {
                self.stats.refused += 1;
            }
        } else if let Some(late) = self.take_media(datagram, now_us) {
            // Not RTP, or behind what was handed on: the RTP receiver refuses it or counts
            // it late, and says so.
            out.push(late);
        }
        out.extend(self.due(now_us));
        out
    }

    /// The media packets due at `now_us` with nothing new come: a gap given up on.
    pub fn poll(&mut self, now_us: u64) -> Vec<Vec<u8>> {
        self.due(now_us)
    }

    /// Files a media packet; gives it back where it is not one to wait for.
    fn take_media(&mut self, datagram: &[u8], now_us: u64) -> Option<Vec<u8>> {
        let Some(p) = parsed(datagram) else {
            return Some(datagram.to_vec());
        };
        let seq = p.header.sequence_number;
        if p.header.payload_type == self.media_payload_type {
            self.ssrc.get_or_insert(p.header.ssrc);
        }
        if let Some(s) = shard_of(&p) {
            if self.shards.len() >= SHARDS_KEPT {
                self.forget_before(seq.wrapping_sub(SHARDS_KEPT as u16 / 2));
            }
            self.shards.insert(seq, s);
        }
        let next = *self.next.get_or_insert(seq);
        if seq.wrapping_sub(next) >= 0x8000 || self.waiting.contains_key(&seq) {
            return Some(datagram.to_vec());
        }
        if seq != next {
            self.waiting_since_us.get_or_insert(now_us);
        } else if !self.waiting.is_empty() {
            self.stats.reordered += 1;
        }
        self.waiting.insert(seq, datagram.to_vec());
        self.note_progress(p.header.timestamp, now_us);
        None
    }

    /// A packet or repair of a frame at the gap came: its repairs may still be on their way
    /// (a large frame's packets are spread over its interval), so the hold starts again.
    fn note_progress(&mut self, timestamp: u32, now_us: u64) {
        let first_waiting = self
            .next
            .and_then(|n| {
                self.waiting
                    .range(n..)
                    .chain(self.waiting.range(..n))
                    .next()
            })
            .and_then(|(_, d)| timestamp_of(d));
        if self.waiting_since_us.is_some()
            && (Some(timestamp) == self.last_timestamp || Some(timestamp) == first_waiting)
        {
            self.waiting_since_us = Some(now_us);
        }
    }

    fn forget_before(&mut self, seq: u16) {
        self.shards.retain(|s, _| s.wrapping_sub(seq) < 0x8000);
        self.blocks.retain(|s, _| s.wrapping_sub(seq) < 0x8000);
    }

    fn take_repair(&mut self, datagram: &[u8], now_us: u64) -> Result<(), ()> {
        let p = parsed(datagram).ok_or(())?;
        self.note_progress(p.header.timestamp, now_us);
        let b = &p.payload;
        if b.len() < REPAIR_HEADER + 2 {
            return Err(());
        }
        let ssrc = u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
        let first = u16::from_be_bytes([b[4], b[5]]);
        let count = u16::from_be_bytes([b[6], b[7]]);
        let (repairs, index) = (b[8], b[9]);
        let shard = b[REPAIR_HEADER..].to_vec();
        if self.ssrc.is_some_and(|s| s != ssrc)
            || count == 0
            || usize::from(count) > MAX_BLOCK
            || index >= repairs
            || shard.len() % 2 != 0
        {
            return Err(());
        }
        self.stats.repairs += 1;
        self.stats.repair_bytes += datagram.len() as u64;
        let block = self.blocks.entry(first).or_insert_with(|| Block {
            count,
            repairs,
            shards: BTreeMap::new(),
        });
        let same_length = block
            .shards
            .values()
            .next()
            .is_none_or(|s| s.len() == shard.len());
        if block.count != count || block.repairs != repairs || !same_length {
            return Err(());
        }
        block.shards.insert(usize::from(index), shard);
        Ok(())
    }

    /// Rebuilds what the block starting at `first` can of its lost packets.
    fn repair(&mut self, first: u16) {
        let Some(block) = self.blocks.get(&first) else {
            return;
        };
        let Some(len) = block.shards.values().next().map(Vec::len) else {
            return;
        };
        // A packet longer than the block's shards is not of this block.
        let held = |i: u16| {
            self.shards
                .get(&first.wrapping_add(i))
                .filter(|s| s.len() <= len)
        };
        let missing = (0..block.count).filter(|&i| held(i).is_none()).count();
        if missing == 0 || missing > block.shards.len() {
            return;
        }
        let have: Vec<(usize, Vec<u8>)> = (0..block.count)
            .filter_map(|i| {
                let mut shard = held(i)?.clone();
                shard.resize(len, 0);
                Some((usize::from(i), shard))
            })
            .collect();
        let restored = reed_solomon_simd::decode(
            usize::from(block.count),
            usize::from(block.repairs),
            have,
            block.shards.iter().map(|(i, s)| (*i, s)),
        );
        let (Ok(restored), Some(ssrc)) = (restored, self.ssrc) else {
            self.stats.refused += 1;
            self.blocks.remove(&first);
            return;
        };
        for (i, shard) in restored {
            let seq = first.wrapping_add(i as u16);
            match packet_of(&shard, ssrc, seq, self.media_payload_type) {
                Some(packet) => {
                    self.stats.recovered += 1;
                    self.shards.insert(seq, shard);
                    self.waiting.insert(seq, packet);
                }
                // Repairs that rebuild no packet protected something else.
                None => self.stats.refused += 1,
            }
        }
        self.blocks.remove(&first);
    }

    /// Hands on what is in order; at a gap, repairs from the block that covers it, and gives
    /// the gap up once the hold has passed.
    fn due(&mut self, now_us: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let Some(mut next) = self.next else {
            return out;
        };
        loop {
            while let Some(p) = self.waiting.remove(&next) {
                self.last_timestamp = timestamp_of(&p).or(self.last_timestamp);
                out.push(p);
                next = next.wrapping_add(1);
            }
            // A frame's lost tail shows as a gap only once its repairs have come.
            if let Some(first) = self.block_covering(next) {
                self.repair(first);
                if self.waiting.contains_key(&next) {
                    continue;
                }
            }
            if self.waiting.is_empty() {
                self.waiting_since_us = None;
                break;
            }
            let since = *self.waiting_since_us.get_or_insert(now_us);
            if now_us.saturating_sub(since) < self.hold_us {
                break;
            }
            // Given up: on to the first packet that came.
            self.stats.unrecovered += 1;
            let first_waiting = self
                .waiting
                .keys()
                .copied()
                .min_by_key(|s| s.wrapping_sub(next))
                .unwrap_or(next);
            next = first_waiting;
            self.waiting_since_us = Some(now_us);
        }
        self.next = Some(next);
        out
    }

    /// The first sequence number of a block with repairs that covers `seq`.
    fn block_covering(&self, seq: u16) -> Option<u16> {
        self.blocks
            .iter()
            .find(|(first, b)| seq.wrapping_sub(**first) < b.count)
            .map(|(first, _)| *first)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stream::{PAYLOAD_TYPE, RtpReceiver, RtpSender};

    /// `frames` access units (the first a key frame) of `bytes` each, as packets.
    fn frames(frames: usize, bytes: usize) -> Vec<Vec<Vec<u8>>> {
        let mut tx = RtpSender::new(0xcafe);
        (0..frames)
            .map(|k| {
                let nal = if k == 0 { 0x65 } else { 0x41 };
                let mut au = vec![0, 0, 0, 1, nal];
                au.extend((0..bytes).map(|i| (i * 7 + k * 13) as u8 | 1));
                tx.packetize(&au, 1_000_000 + k as u64 * 66_667).unwrap()
            })
            .collect()
    }

    /// Each frame's packets and then its repairs, the packets `lost` says left out, through a
    /// repair receiver (a millisecond a packet) into an RTP receiver.
    fn through(
        frames: &[Vec<Vec<u8>>],
        lost: impl Fn(usize, usize) -> bool,
    ) -> (FecStats, crate::stream::ReceiverStats) {
        spread(frames, lost, 1_000)
    }

    /// As [`through`], a packet every `spacing_us`.
    fn spread(
        frames: &[Vec<Vec<u8>>],
        lost: impl Fn(usize, usize) -> bool,
        spacing_us: u64,
    ) -> (FecStats, crate::stream::ReceiverStats) {
        let config = FecConfig::default();
        let mut fec = FecSender::new(config, 0xfec);
        let mut rx = FecReceiver::new(PAYLOAD_TYPE, &config);
        let mut rtp = RtpReceiver::new(PAYLOAD_TYPE);
        let mut now = 0;
        for (f, media) in frames.iter().enumerate() {
            let repairs = fec.protect(media).unwrap();
            assert_eq!(repairs.len(), config.repairs(media.len(), true));
            for (i, p) in media.iter().chain(&repairs).enumerate() {
                now += spacing_us;
                if lost(f, i) {
                    continue;
                }
                for out in rx.push(p, now) {
                    let _ = rtp.push(&out);
                }
            }
        }
        for out in rx.poll(now + 1_000_000) {
            let _ = rtp.push(&out);
        }
        (rx.stats, rtp.stats)
    }

    #[test]
    fn as_many_lost_packets_as_repairs_come_back_and_every_frame_is_shown() {
        let frames = frames(12, 9_000);
        let per_frame = frames[0].len();
        let repairs = FecConfig::default().repairs(per_frame, true);
        assert!(repairs >= 2, "{per_frame} packets, {repairs} repairs");
        // The first `repairs` packets of every frame but the first and the last (its head,
        // its tail included where the repairs reach it); of the last, one packet fewer and a
        // repair.
        let (fec, rtp) = through(&frames, |f, i| match f {
            0 => false,
            11 => i + 1 < repairs || i == per_frame,
            _ => i < repairs,
        });
        assert_eq!(
            fec.recovered,
            10 * repairs as u64 + repairs as u64 - 1,
            "{fec:?}"
        );
        assert_eq!((fec.unrecovered, fec.refused), (0, 0), "{fec:?}");
        assert_eq!(
            (rtp.frames, rtp.frames_dropped, rtp.lost),
            (12, 0, 0),
            "{rtp:?}"
        );
        // A frame's last packet (its marker) comes back from the repairs too.
        let (fec, rtp) = through(&frames, |f, i| f == 3 && i == per_frame - 1);
        assert_eq!(
            (fec.recovered, rtp.frames, rtp.frames_dropped),
            (1, 12, 0),
            "{fec:?} {rtp:?}"
        );
    }

    #[test]
    fn a_large_frame_spread_over_longer_than_the_hold_is_still_repaired() {
        // A key frame of some 30 packets, a packet every 10 ms: its repairs come 300 ms after
        // its first packet, lost here, long past the 80 ms hold.
        let frames = frames(3, 34_000);
        assert!(frames[0].len() >= 25, "{}", frames[0].len());
        let (fec, rtp) = spread(&frames, |f, i| f == 0 && i == 1, 10_000);
        assert_eq!((fec.recovered, fec.unrecovered), (1, 0), "{fec:?}");
        assert_eq!((rtp.frames, rtp.frames_dropped), (3, 0), "{rtp:?}");
    }

    #[test]
    fn more_lost_than_repairs_is_given_up_after_the_hold_and_the_receiver_waits_for_a_key() {
        let frames = frames(6, 9_000);
        let repairs = FecConfig::default().repairs(frames[0].len(), true);
        let (fec, rtp) = through(&frames, |f, i| f == 2 && i <= repairs);
        assert_eq!(fec.recovered, 0, "{fec:?}");
        assert!(fec.unrecovered >= 1, "{fec:?}");
        assert_eq!(rtp.lost, repairs as u64 + 1, "{rtp:?}");
        // The frame and those after it (no key frame follows) are not shown.
        assert_eq!((rtp.frames, rtp.frames_dropped), (2, 4), "{rtp:?}");
    }

    #[test]
    fn packets_out_of_order_are_put_back_in_order() {
        let frames = frames(2, 4_000);
        let config = FecConfig::default();
        let mut rx = FecReceiver::new(PAYLOAD_TYPE, &config);
        let mut rtp = RtpReceiver::new(PAYLOAD_TYPE);
        let mut media: Vec<&Vec<u8>> = frames.iter().flatten().collect();
        media.swap(1, 2);
        media.swap(4, 6);
        for (k, p) in media.into_iter().enumerate() {
            for out in rx.push(p, k as u64 * 1_000) {
                rtp.push(&out).unwrap();
            }
        }
        assert_eq!(rx.stats.reordered, 2, "{:?}", rx.stats);
        assert_eq!(
            (rtp.stats.frames, rtp.stats.lost, rtp.stats.late),
            (2, 0, 0),
            "{:?}",
            rtp.stats
        );
    }

    #[test]
    fn repairs_that_do_not_fit_their_block_are_refused_and_change_nothing() {
        let frames = frames(3, 6_000);
        let config = FecConfig::default();
        let mut fec = FecSender::new(config, 0xfec);
        let good = fec.protect(&frames[1]).unwrap().remove(0);
        let mut rx = FecReceiver::new(PAYLOAD_TYPE, &config);
        for p in &frames[0] {
            rx.push(p, 0);
        }
        let header = 12;
        let mut bad = Vec::new();
        let mut other_stream = good.clone();
        other_stream[header] ^= 0xff;
        bad.push(other_stream);
        let mut no_packets = good.clone();
        no_packets[header + 6..header + 8].copy_from_slice(&[0, 0]);
        bad.push(no_packets);
        let mut index_past = good.clone();
        index_past[header + 9] = 200;
        bad.push(index_past);
        let mut odd = good.clone();
        odd.push(0);
        bad.push(odd);
        bad.push(good[..header + 4].to_vec());
        for b in &bad {
            assert!(rx.push(b, 1).is_empty());
        }
        assert_eq!(rx.stats.refused, bad.len() as u64, "{:?}", rx.stats);
        assert_eq!(rx.stats.repairs, 0);
        // The good one still fits.
        rx.push(&good, 2);
        assert_eq!(rx.stats.repairs, 1);
    }

    #[test]
    fn a_bad_configuration_is_named() {
        for (c, says) in [
            (
                FecConfig {
                    overhead: 0.0,
                    ..FecConfig::default()
                },
                "overhead",
            ),
            (
                FecConfig {
                    overhead: f64::NAN,
                    ..FecConfig::default()
                },
                "overhead",
            ),
            (
                FecConfig {
                    hold_ms: -1.0,
                    ..FecConfig::default()
                },
                "hold_ms",
            ),
        ] {
            assert!(c.validate().unwrap_err().contains(says));
        }
        assert_eq!(FecConfig::default().repairs(1, true), 1);
        assert_eq!(FecConfig::default().repairs(30, true), 5);
        assert_eq!(FecConfig::default().repairs(30, false), 0);
    }

    #[test]
    fn a_frame_nothing_is_predicted_from_carries_its_own_share_of_repairs() {
        let mut tx = RtpSender::new(0xcafe);
        // nal_ref_idc 0 (a non-reference slice), in one packet and in FU-A fragments.
        let small = tx.packetize(&[0, 0, 0, 1, 0x01, 7, 7, 7], 0).unwrap();
        let mut au = vec![0, 0, 0, 1, 0x01];
        au.extend(std::iter::repeat_n(9u8, 3000));
        let large = tx.packetize(&au, 66_667).unwrap();
        assert!(large.len() > 2);
        let mut fec = FecSender::new(FecConfig::default(), 0xfec);
        assert!(fec.protect(&small).unwrap().is_empty());
        assert!(fec.protect(&large).unwrap().is_empty());
        let mut fec = FecSender::new(
            FecConfig {
                non_reference_overhead: 0.5,
                ..FecConfig::default()
            },
            0xfec,
        );
        assert_eq!(fec.protect(&large).unwrap().len(), large.len().div_ceil(2));
        // A reference frame (nal_ref_idc 2) keeps the frame's share.
        let reference = tx.packetize(&[0, 0, 0, 1, 0x41, 7, 7, 7], 133_333).unwrap();
        assert_eq!(fec.protect(&reference).unwrap().len(), 1);
    }
}
