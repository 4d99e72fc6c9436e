//! Serial and UDP framing: `version, type, payload, CRC-32` COBS-encoded and ended by a zero
//! byte. The stream decoder resynchronises at every zero byte, so garbage on the line costs at
//! most the frame it hit; every kind of error is counted.

use crate::protocol::{DecodeError, MAX_PAYLOAD, Message, VERSION};

/// CRC-32/ISO-HDLC (the Ethernet, zlib and PNG CRC), over version, type and payload.
const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Longest unencoded frame.
pub const MAX_RAW: usize = 2 + MAX_PAYLOAD + 4;
/// Longest encoded frame including the delimiter.
pub const MAX_ENCODED: usize = MAX_RAW + MAX_RAW / 254 + 2;

/// Encodes a message into `out`; returns the encoded length (delimiter included).
pub fn encode(msg: &Message, out: &mut [u8; MAX_ENCODED]) -> usize {
    let mut raw = [0u8; MAX_RAW];
    raw[0] = VERSION;
    raw[1] = msg.kind();
    let mut payload = [0u8; MAX_PAYLOAD];
    let n = msg.encode_payload(&mut payload);
    raw[2..2 + n].copy_from_slice(&payload[..n]);
    let crc = CRC.checksum(&raw[..2 + n]);
    raw[2 + n..6 + n].copy_from_slice(&crc.to_le_bytes());
    let len = cobs::encode(&raw[..6 + n], &mut out[..MAX_ENCODED - 1]);
    out[len] = 0;
    len + 1
}

/// Counts of everything the decoder saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, schemars::JsonSchema)]
pub struct DecoderStats {
    pub frames: u64,
    pub bytes: u64,
    pub cobs_errors: u64,
    pub short_frames: u64,
    pub crc_errors: u64,
    pub version_errors: u64,
    pub kind_errors: u64,
    pub length_errors: u64,
    pub value_errors: u64,
    /// Frames longer than any valid one (noise without a delimiter): dropped to the next zero.
    pub overflows: u64,
}

impl DecoderStats {
    /// Adds another decoder's counts to these.
    pub fn add(&mut self, o: &DecoderStats) {
        self.frames += o.frames;
        self.bytes += o.bytes;
        self.cobs_errors += o.cobs_errors;
        self.short_frames += o.short_frames;
        self.crc_errors += o.crc_errors;
        self.version_errors += o.version_errors;
        self.kind_errors += o.kind_errors;
        self.length_errors += o.length_errors;
        self.value_errors += o.value_errors;
        self.overflows += o.overflows;
    }

    pub fn errors(&self) -> u64 {
        self.cobs_errors
            + self.short_frames
            + self.crc_errors
            + self.version_errors
            + self.kind_errors
            + self.length_errors
            + self.value_errors
            + self.overflows
    }
}

/// A frame that was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("COBS decoding failed")]
    Cobs,
    #[error("frame too short")]
    Short,
    #[error("CRC mismatch")]
    Crc,
    #[error("frame too long: dropped up to the next delimiter")]
    Overflow,
    #[error(transparent)]
    Message(#[from] DecodeError),
}

/// Decodes one encoded frame (without its delimiter).
pub fn decode_frame(encoded: &[u8]) -> Result<Message, FrameError> {
    let mut raw = [0u8; MAX_ENCODED];
    let n = cobs::decode(encoded, &mut raw)
        .map_err(|_| FrameError::Cobs)?
        .frame_size();
    let raw = &raw[..n];
    if raw.len() < 6 {
        return Err(FrameError::Short);
    }
    let (body, crc) = raw.split_at(raw.len() - 4);
    let expected = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if CRC.checksum(body) != expected {
        return Err(FrameError::Crc);
    }
    if body[0] != VERSION {
        return Err(DecodeError::Version(body[0]).into());
    }
    Ok(Message::decode_payload(body[1], &body[2..])?)
}

/// Streaming decoder with a fixed buffer: feed it bytes, take messages out.
#[derive(Debug)]
pub struct Decoder {
    buf: [u8; MAX_ENCODED],
    len: usize,
    overflowed: bool,
    stats: DecoderStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Self {
            buf: [0; MAX_ENCODED],
            len: 0,
            overflowed: false,
            stats: DecoderStats::default(),
        }
    }
}

impl Decoder {
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Feeds one byte; returns a frame's outcome when the byte ends one.
    pub fn push(&mut self, byte: u8) -> Option<Result<Message, FrameError>> {
        self.stats.bytes += 1;
        if byte != 0 {
            if self.len < self.buf.len() {
                self.buf[self.len] = byte;
                self.len += 1;
            } else if !self.overflowed {
                self.overflowed = true;
                self.stats.overflows += 1;
            }
            return None;
        }
        let len = std::mem::take(&mut self.len);
        if std::mem::take(&mut self.overflowed) {
            return Some(Err(FrameError::Overflow));
        }
        if len == 0 {
            // Back-to-back delimiters are idle fill, not frames.
            return None;
        }
        let result = decode_frame(&self.buf[..len]);
        match &result {
            Ok(_) => self.stats.frames += 1,
            Err(FrameError::Cobs) => self.stats.cobs_errors += 1,
            Err(FrameError::Short) => self.stats.short_frames += 1,
            Err(FrameError::Crc) => self.stats.crc_errors += 1,
            Err(FrameError::Overflow) => {}
            Err(FrameError::Message(DecodeError::Version(_))) => self.stats.version_errors += 1,
            Err(FrameError::Message(DecodeError::Kind(_))) => self.stats.kind_errors += 1,
            Err(FrameError::Message(DecodeError::Length { .. })) => self.stats.length_errors += 1,
            Err(FrameError::Message(DecodeError::NotFinite)) => self.stats.value_errors += 1,
        }
        Some(result)
    }

    /// Feeds bytes, calling `on_message` for every valid message.
    pub fn feed(&mut self, bytes: &[u8], mut on_message: impl FnMut(Message)) {
        for &b in bytes {
            if let Some(Ok(m)) = self.push(b) {
                on_message(m);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{Command, CylinderState, Heartbeat, Telemetry};
    use proptest::prelude::*;

    pub(crate) fn arb_message() -> impl Strategy<Value = Message> {
        let f = || -1.0e3f32..1.0e3;
        prop_oneof![
            (
                any::<u32>(),
                any::<u64>(),
                any::<u8>(),
                f(),
                f(),
                proptest::array::uniform8(f())
            )
                .prop_map(|(seq, t, flags, a, b, c)| Message::Command(Command {
                    seq,
                    send_time_us: t,
                    flags,
                    swing_target_rad: a,
                    swing_rate_rad_s: b,
                    cylinders: core::array::from_fn(|k| crate::protocol::CylinderTarget {
                        stroke_m: c[2 * k],
                        speed_m_s: c[2 * k + 1],
                    }),
                })),
            (
                any::<u32>(),
                any::<u64>(),
                any::<u16>(),
                proptest::array::uniform16(f())
            )
                .prop_map(|(seq, t, status, v)| Message::Telemetry(Telemetry {
                    seq,
                    robot_time_us: t,
                    last_command_seq: seq.wrapping_sub(3),
                    last_command_send_time_us: t / 2,
                    last_command_receive_time_us: t / 3,
                    status,
                    faults: status.rotate_left(3),
                    swing_rad: v[0],
                    swing_rate_rad_s: v[1],
                    cylinders: core::array::from_fn(|k| CylinderState {
                        stroke_m: v[4 * k],
                        speed_m_s: v[4 * k + 1],
                        pressure_a_pa: v[4 * k + 2],
                        pressure_b_pa: v[4 * k + 3],
                    }),
                })),
            (any::<u32>(), any::<u64>())
                .prop_map(|(seq, t)| Message::Heartbeat(Heartbeat { seq, time_us: t })),
        ]
    }

    fn encoded(m: &Message) -> Vec<u8> {
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(m, &mut out);
        out[..n].to_vec()
    }

    proptest! {
        #[test]
        fn round_trip(m in arb_message()) {
            let bytes = encoded(&m);
            prop_assert_eq!(bytes.iter().filter(|&&b| b == 0).count(), 1);
            let mut d = Decoder::default();
            let mut got = Vec::new();
            d.feed(&bytes, |x| got.push(x));
            prop_assert_eq!(got, vec![m]);
        }

        #[test]
        fn random_bytes_never_panic_and_are_counted(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
            let mut d = Decoder::default();
            let mut n = 0;
            d.feed(&bytes, |_| n += 1);
            let s = d.stats();
            prop_assert_eq!(s.bytes, bytes.len() as u64);
            prop_assert!(s.frames + s.errors() <= bytes.len() as u64 + 1);
            prop_assert_eq!(s.frames, n);
        }

        #[test]
        fn valid_frames_embedded_in_garbage_are_all_recovered(
            messages in proptest::collection::vec(arb_message(), 1..20),
            garbage in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 20),
        ) {
            let mut stream = Vec::new();
            for (m, g) in messages.iter().zip(&garbage) {
                stream.extend_from_slice(g);
                // The frame starts after a delimiter, as a sender that lost sync would resend.
                stream.push(0);
                stream.extend(encoded(m));
            }
            let mut d = Decoder::default();
            let mut got = Vec::new();
            d.feed(&stream, |x| got.push(x));
            // Garbage may itself decode only if it carries a valid CRC: vanishingly unlikely,
            // and never a frame we sent. Every sent frame comes back in order.
            let mut it = got.iter();
            for m in &messages {
                prop_assert!(it.any(|x| x == m), "lost {m:?}");
            }
        }
    }

    #[test]
    fn each_error_kind_is_counted() {
        let good = encoded(&Message::Heartbeat(Heartbeat { seq: 7, time_us: 9 }));
        let mut d = Decoder::default();
        // Corrupt one byte: CRC (or COBS) error.
        let mut bad = good.clone();
        bad[3] ^= 0x5a;
        d.feed(&bad, |_| {});
        // Too short.
        d.feed(&[3, 1, 2, 0], |_| {});
        // Overflow: a long run without a delimiter.
        d.feed(&[0x11; MAX_ENCODED + 10], |_| {});
        d.feed(&[0], |_| {});
        // Good frame afterwards is still recovered.
        let mut n = 0;
        d.feed(&good, |_| n += 1);
        let s = d.stats();
        assert_eq!(n, 1);
        assert_eq!(s.crc_errors + s.cobs_errors, 1, "{s:?}");
        assert_eq!(s.short_frames, 1, "{s:?}");
        assert_eq!(s.overflows, 1, "{s:?}");
    }

    #[test]
    fn wrong_version_and_nan_are_rejected() {
        let mut raw = vec![VERSION + 1, crate::protocol::kind::HEARTBEAT];
        raw.extend_from_slice(&[0; 12]);
        let crc = CRC.checksum(&raw);
        raw.extend_from_slice(&crc.to_le_bytes());
        let mut enc = [0u8; MAX_ENCODED];
        let n = cobs::encode(&raw, &mut enc);
        assert_eq!(
            decode_frame(&enc[..n]),
            Err(FrameError::Message(DecodeError::Version(VERSION + 1)))
        );

        let cmd = Command {
            swing_target_rad: f32::NAN,
            ..Command::default()
        };
        let bytes = encoded(&Message::Command(cmd));
        assert_eq!(
            decode_frame(&bytes[..bytes.len() - 1]),
            Err(FrameError::Message(DecodeError::NotFinite))
        );
    }
}
