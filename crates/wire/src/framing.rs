//! Serial and UDP framing: `version, type, payload, CRC-32` COBS-encoded and ended by a zero
//! byte, or with a key (version 2, [`crate::auth`]) `version, type, counter, ciphertext, tag,
//! CRC-32`. The stream decoder resynchronises at every zero byte, so garbage on the line costs
//! at most the frame it hit; every kind of error is counted. The CRC stays in version 2 so
//! that noise on a line is told apart from a forged frame.

#[cfg(feature = "std")]
use crate::auth::{AUTH_VERSION, LinkAuth, Opener, Sealer};
use crate::auth::{AuthError, COUNTER_LEN, TAG_LEN};
// A build without `std` has no authentication: no opener can exist, and the compiler knows.
use crate::protocol::{DecodeError, MAX_PAYLOAD, Message, VERSION};
#[cfg(not(feature = "std"))]
use core::convert::Infallible as Opener;

/// CRC-32/ISO-HDLC (the Ethernet, zlib and PNG CRC), over everything before it.
const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Longest unencoded frame (an authenticated one).
pub const MAX_RAW: usize = 2 + COUNTER_LEN + MAX_PAYLOAD + TAG_LEN + 4;
/// Longest encoded frame including the delimiter.
pub const MAX_ENCODED: usize = MAX_RAW + MAX_RAW / 254 + 2;

/// Encodes a message into `out` as a plain (version 1) frame; returns the encoded length
/// (delimiter included).
pub fn encode(msg: &Message, out: &mut [u8; MAX_ENCODED]) -> usize {
    let mut raw = [0u8; MAX_RAW];
    let mut payload = [0u8; MAX_PAYLOAD];
    let n = msg.encode_payload(&mut payload);
    raw[0] = VERSION;
    raw[1] = msg.kind();
    raw[2..2 + n].copy_from_slice(&payload[..n]);
    finish(&mut raw, 2 + n, out)
}

/// The CRC after the first `body` bytes of `raw`, COBS into `out`, the delimiter: its length.
fn finish(raw: &mut [u8; MAX_RAW], body: usize, out: &mut [u8; MAX_ENCODED]) -> usize {
    let crc = CRC.checksum(&raw[..body]);
    raw[body..body + 4].copy_from_slice(&crc.to_le_bytes());
    let len = cobs::encode(&raw[..body + 4], &mut out[..MAX_ENCODED - 1]);
    out[len] = 0;
    len + 1
}

/// Encodes a message, sealed (version 2) when given a sealer.
#[cfg(feature = "std")]
pub fn encode_with(
    msg: &Message,
    sealer: Option<&mut Sealer>,
    out: &mut [u8; MAX_ENCODED],
) -> usize {
    let Some(sealer) = sealer else {
        return encode(msg, out);
    };
    let mut raw = [0u8; MAX_RAW];
    let mut payload = [0u8; MAX_PAYLOAD];
    let n = msg.encode_payload(&mut payload);
    raw[1] = msg.kind();
    let body = {
        {
            raw[0] = AUTH_VERSION;
            let (counter, tag) = sealer.seal(msg.kind(), &mut payload[..n]);
            let c = 2 + COUNTER_LEN;
            raw[2..c].copy_from_slice(&counter);
            raw[c..c + n].copy_from_slice(&payload[..n]);
            raw[c + n..c + n + TAG_LEN].copy_from_slice(&tag);
            c + n + TAG_LEN
        }
    };
    finish(&mut raw, body, out)
}

/// Counts of everything the decoder saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, schemars::JsonSchema))]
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
    /// Authenticated frames whose tag failed: forged, or sealed with another key.
    pub auth_failures: u64,
    /// Authenticated frames already taken, or older than the replay window.
    pub replays: u64,
    /// Plain frames refused because this end requires a key.
    pub unauthenticated: u64,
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
        self.auth_failures += o.auth_failures;
        self.replays += o.replays;
        self.unauthenticated += o.unauthenticated;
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
            + self.rejected()
    }

    /// Frames refused by authentication: forged, replayed or unauthenticated.
    pub fn rejected(&self) -> u64 {
        self.auth_failures + self.replays + self.unauthenticated
    }

    /// Counts one outcome.
    fn count(&mut self, result: &Result<Message, FrameError>) {
        match result {
            Ok(_) => self.frames += 1,
            Err(FrameError::Cobs) => self.cobs_errors += 1,
            Err(FrameError::Short) => self.short_frames += 1,
            Err(FrameError::Crc) => self.crc_errors += 1,
            Err(FrameError::Overflow) => {}
            Err(FrameError::Message(DecodeError::Version(_))) => self.version_errors += 1,
            Err(FrameError::Message(DecodeError::Kind(_))) => self.kind_errors += 1,
            Err(FrameError::Message(DecodeError::Length { .. })) => self.length_errors += 1,
            Err(FrameError::Message(DecodeError::NotFinite)) => self.value_errors += 1,
            Err(FrameError::Auth(AuthError::Tag)) => self.auth_failures += 1,
            Err(FrameError::Auth(AuthError::Replay { .. })) => self.replays += 1,
            Err(FrameError::Auth(AuthError::Unauthenticated)) => self.unauthenticated += 1,
        }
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
    #[error(transparent)]
    Auth(#[from] AuthError),
}

/// Decodes one plain encoded frame (without its delimiter).
pub fn decode_frame(encoded: &[u8]) -> Result<Message, FrameError> {
    decode_frame_with(encoded, None)
}

/// Decodes one encoded frame (without its delimiter); with an opener, only authenticated
/// frames it verifies are taken. Without one, an authenticated frame is a version error.
pub fn decode_frame_with(
    encoded: &[u8],
    opener: Option<&mut Opener>,
) -> Result<Message, FrameError> {
    let mut raw = [0u8; MAX_ENCODED];
    let n = cobs::decode(encoded, &mut raw)
        .map_err(|_| FrameError::Cobs)?
        .frame_size();
    let raw = &mut raw[..n];
    if raw.len() < 6 {
        return Err(FrameError::Short);
    }
    let (body, crc) = raw.split_at_mut(n - 4);
    let expected = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if CRC.checksum(body) != expected {
        return Err(FrameError::Crc);
    }
    match (body[0], opener) {
        (VERSION, None) => Ok(Message::decode_payload(body[1], &body[2..])?),
        (VERSION, Some(_)) => Err(AuthError::Unauthenticated.into()),
        #[cfg(feature = "std")]
        (AUTH_VERSION, Some(opener)) => {
            let c = 2 + COUNTER_LEN;
            if body.len() < c + TAG_LEN {
                return Err(FrameError::Short);
            }
            let kind = body[1];
            let mut counter = [0u8; COUNTER_LEN];
            counter.copy_from_slice(&body[2..c]);
            let sealed = &mut body[c..];
            let len = opener.open(kind, u64::from_le_bytes(counter), sealed)?;
            Ok(Message::decode_payload(kind, &sealed[..len])?)
        }
        (v, _) => Err(DecodeError::Version(v).into()),
    }
}

/// Streaming decoder with a fixed buffer: feed it bytes, take messages out.
#[derive(Debug)]
pub struct FrameDecoder {
    buf: [u8; MAX_ENCODED],
    len: usize,
    overflowed: bool,
    stats: DecoderStats,
    opener: Option<Opener>,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self {
            buf: [0; MAX_ENCODED],
            len: 0,
            overflowed: false,
            stats: DecoderStats::default(),
            opener: None,
        }
    }
}

impl FrameDecoder {
    /// A decoder that takes only the frames this opener verifies.
    #[cfg(feature = "std")]
    pub fn authenticated(opener: Opener) -> Self {
        Self {
            opener: Some(opener),
            ..Self::default()
        }
    }

    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Decodes one whole frame (a datagram, without its delimiter), counted as if fed.
    pub fn decode(&mut self, encoded: &[u8]) -> Result<Message, FrameError> {
        let result = decode_frame_with(encoded, self.opener.as_mut());
        self.stats.count(&result);
        result
    }

    /// Opens a datagram this end's peer sealed beside its frames (`Framing::seal_datagram`),
    /// under the same key, counter and replay window; refused where this end has no key.
    #[cfg(feature = "std")]
    pub fn open_datagram(&mut self, sealed: &[u8]) -> Result<Vec<u8>, AuthError> {
        match self.opener.as_mut() {
            Some(o) => crate::auth::open_datagram(o, sealed),
            None => Err(AuthError::Unauthenticated),
        }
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
        let len = core::mem::take(&mut self.len);
        if core::mem::take(&mut self.overflowed) {
            return Some(Err(FrameError::Overflow));
        }
        if len == 0 {
            // Back-to-back delimiters are idle fill, not frames.
            return None;
        }
        let result = decode_frame_with(&self.buf[..len], self.opener.as_mut());
        self.stats.count(&result);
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

/// One end's framing: the encoder's sealer (if keyed) and the stream decoder.
#[cfg(feature = "std")]
#[derive(Debug, Default)]
pub struct Framing {
    sealer: Option<Sealer>,
    pub decoder: FrameDecoder,
}

#[cfg(feature = "std")]
impl Framing {
    /// Plain frames both ways (version 1).
    pub fn plain() -> Self {
        Self::default()
    }

    /// Authenticated frames both ways (version 2); plain ones are refused.
    pub fn authenticated(auth: LinkAuth) -> Self {
        Self {
            sealer: Some(auth.sealer),
            decoder: FrameDecoder::authenticated(auth.opener),
        }
    }

    pub fn is_authenticated(&self) -> bool {
        self.sealer.is_some()
    }

    /// Encodes one message for this end.
    pub fn encode(&mut self, msg: &Message, out: &mut [u8; MAX_ENCODED]) -> usize {
        encode_with(msg, self.sealer.as_mut(), out)
    }

    /// Seals bytes that are not a message (a word beside the link) with this end's sealer,
    /// its counter shared with the frames so that no nonce is used twice; None where the
    /// framing is plain.
    pub fn seal_datagram(&mut self, plain: &[u8]) -> Option<Vec<u8>> {
        self.sealer
            .as_mut()
            .map(|s| crate::auth::seal_datagram(s, plain))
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
            (
                any::<u32>(),
                any::<u64>(),
                any::<[u8; 3]>(),
                any::<u16>(),
                any::<bool>()
            )
                .prop_map(|(seq, time_us, [node, what, register], code, active)| {
                    Message::MachineFault(crate::protocol::MachineFault {
                        seq,
                        time_us,
                        node,
                        what,
                        code,
                        register,
                        active,
                    })
                }),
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
            let mut d = FrameDecoder::default();
            let mut got = Vec::new();
            d.feed(&bytes, |x| got.push(x));
            prop_assert_eq!(got, vec![m]);
        }

        #[test]
        fn random_bytes_never_panic_and_are_counted(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
            let mut d = FrameDecoder::default();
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
            let mut d = FrameDecoder::default();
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
        let mut d = FrameDecoder::default();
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

    mod authenticated {
        use super::super::*;
        use super::{arb_message, encoded};
        use crate::auth::{Direction, Key, LinkAuth, Opener, Sealer};
        use crate::protocol::Heartbeat;
        use proptest::prelude::*;

        fn pair(key: &Key) -> (Framing, Framing) {
            (
                Framing::authenticated(LinkAuth::new(key, Direction::Uplink, 1_000).unwrap()),
                Framing::authenticated(LinkAuth::new(key, Direction::Downlink, 5_000).unwrap()),
            )
        }

        fn frame(f: &mut Framing, m: &Message) -> Vec<u8> {
            let mut out = [0u8; MAX_ENCODED];
            let n = f.encode(m, &mut out);
            out[..n].to_vec()
        }

        fn take(f: &mut Framing, bytes: &[u8]) -> Vec<Message> {
            let mut got = Vec::new();
            f.decoder.feed(bytes, |m| got.push(m));
            got
        }

        proptest! {
            #[test]
            fn both_directions_round_trip(up in arb_message(), down in arb_message()) {
                let key = Key::generate().unwrap();
                let (mut daemon, mut robot) = pair(&key);
                let f = frame(&mut daemon, &up);
                prop_assert_eq!(take(&mut robot, &f), vec![up]);
                let f = frame(&mut robot, &down);
                prop_assert_eq!(take(&mut daemon, &f), vec![down]);
                prop_assert_eq!(robot.decoder.stats().errors(), 0);
            }
        }

        #[test]
        fn forged_replayed_reflected_plain_and_wrong_key_frames_are_refused_and_counted() {
            let key = Key::generate().unwrap();
            let (mut daemon, mut robot) = pair(&key);
            let hb = Message::Heartbeat(Heartbeat { seq: 7, time_us: 9 });
            let good = frame(&mut daemon, &hb);
            assert_eq!(take(&mut robot, &good), vec![hb]);
            // The same frame again.
            assert!(take(&mut robot, &good).is_empty());
            // A plain frame with a valid CRC.
            assert!(take(&mut robot, &encoded(&hb)).is_empty());
            // Sealed with another key (its counter ahead, so that the tag is what refuses it).
            let mut stranger = Framing::authenticated(
                LinkAuth::new(&Key::generate().unwrap(), Direction::Uplink, 1 << 40).unwrap(),
            );
            assert!(take(&mut robot, &frame(&mut stranger, &hb)).is_empty());
            // The daemon's own frame sent back to it.
            let fresh = frame(&mut daemon, &hb);
            assert!(take(&mut daemon, &fresh).is_empty());
            let s = robot.decoder.stats();
            assert_eq!(
                (s.replays, s.unauthenticated, s.auth_failures),
                (1, 1, 1),
                "{s:?}"
            );
            assert_eq!(daemon.decoder.stats().auth_failures, 1);
            // A keyed frame at a plain end is a version error, not a message.
            let mut plain = FrameDecoder::default();
            assert_eq!(
                plain.decode(&fresh[..fresh.len() - 1]),
                Err(FrameError::Message(DecodeError::Version(2)))
            );
            // And the robot still takes what the daemon sends next.
            assert_eq!(take(&mut robot, &fresh), vec![hb]);
        }

        /// The vector in docs/protocol.md ("Authenticated frames"), checked here and against an
        /// independent ChaCha20-Poly1305 in the robot-sim tests.
        pub(crate) const VECTOR_KEY_HEX: &str =
            "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";
        pub(crate) const VECTOR_COUNTER: u64 = 0x0102_0304_0506_0708;

        fn hex(b: &[u8]) -> String {
            b.iter().map(|x| format!("{x:02x}")).collect()
        }

        #[test]
        fn the_documented_test_vector_holds() {
            let key = Key::parse(VECTOR_KEY_HEX.as_bytes()).unwrap();
            let mut sealer = Sealer::new(&key, Direction::Uplink, VECTOR_COUNTER).unwrap();
            let hb = Message::Heartbeat(Heartbeat {
                seq: 1,
                time_us: 1_000_000,
            });
            let mut out = [0u8; MAX_ENCODED];
            let n = encode_with(&hb, Some(&mut sealer), &mut out);
            let encoded = hex(&out[..n]);
            let mut raw = [0u8; MAX_ENCODED];
            let r = cobs::decode(&out[..n - 1], &mut raw).unwrap().frame_size();
            let raw = hex(&raw[..r]);
            let doc = include_str!("../../../docs/protocol.md");
            assert!(doc.contains(&raw), "docs/protocol.md lacks the frame {raw}");
            assert!(
                doc.contains(&encoded),
                "docs/protocol.md lacks the encoding {encoded}"
            );
            let mut rx = FrameDecoder::authenticated(Opener::new(&key, Direction::Uplink).unwrap());
            assert_eq!(rx.decode(&out[..n - 1]), Ok(hb));
        }
    }
}
