//! Authenticated framing (protocol version 2): a pre-shared 256-bit key, a ChaCha20-Poly1305
//! tag on every frame (RFC 8439, from `ring`), a per-direction counter as the nonce, and a
//! sliding window that rejects replays. `docs/protocol.md` specifies it, with test vectors.
//!
//! The direction is part of the nonce, not of the frame: both ends share one key, and a frame
//! reflected back to its sender fails its tag there.

#[cfg(feature = "std")]
use ring::aead::{Aad, CHACHA20_POLY1305, LessSafeKey, NONCE_LEN, Nonce, UnboundKey};

/// The protocol version of authenticated frames.
pub const AUTH_VERSION: u8 = 2;
/// Bytes of the key.
pub const KEY_LEN: usize = 32;
/// Bytes of the Poly1305 tag.
pub const TAG_LEN: usize = 16;
/// Bytes of the counter on the wire.
pub const COUNTER_LEN: usize = 8;
/// How far behind the highest counter seen a frame may arrive (reordered) and still be taken
/// once: the datagrams of 64 ticks.
pub const REPLAY_WINDOW: u64 = 64;

/// Which way a frame goes; the first byte of its nonce.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// Daemon to robot: commands, heartbeats, e-stops.
    Uplink = 0,
    /// Robot to daemon: telemetry.
    Downlink = 1,
    /// The site's cameras to the operator side: nothing is sealed that way now (the cameras
    /// are SRTP, each under a key [`Key::derive`] gives); it is the reverse of
    /// `VideoFeedback`, so that a two-way end there never shares another's nonces.
    Video = 2,
    /// The operator side back to the cameras: their receivers' RTCP feedback (a request for
    /// a key frame after a loss).
    VideoFeedback = 3,
    /// The site's depth sensor to the operator side: the registered world and the decimated
    /// depth, sealed whole.
    Depth = 4,
    /// The operator side back to the depth sensor: nothing is sent that way yet; it is the
    /// reverse of `Depth`, so that a two-way end there never shares another's nonces.
    DepthFeedback = 5,
}

impl Direction {
    pub fn reverse(self) -> Self {
        match self {
            Self::Uplink => Self::Downlink,
            Self::Downlink => Self::Uplink,
            Self::Video => Self::VideoFeedback,
            Self::VideoFeedback => Self::Video,
            Self::Depth => Self::DepthFeedback,
            Self::DepthFeedback => Self::Depth,
        }
    }
}

/// A key that could not be read.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum KeyError {
    #[error(
        "a link key is 32 raw bytes or 64 hexadecimal digits (a trailing newline is allowed); this has {0} bytes"
    )]
    Length(usize),
    #[error("a link key of 64 characters must be hexadecimal digits only")]
    NotHex,
    #[error("the system's random number generator failed")]
    Random,
    #[error("the cryptography library refused the key")]
    Refused,
}

/// The pre-shared link key. Its bytes are never printed (`Debug` shows only that it is one).
#[cfg(feature = "std")]
#[derive(Clone, PartialEq, Eq)]
pub struct Key([u8; KEY_LEN]);

#[cfg(feature = "std")]
impl core::fmt::Debug for Key {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("Key(..)")
    }
}

#[cfg(feature = "std")]
impl Key {
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
        Self(bytes)
    }

    /// A key file's contents: 32 raw bytes, or 64 hex digits with optional surrounding
    /// whitespace (as `openssl rand -hex 32 > key` writes it).
    pub fn parse(file: &[u8]) -> Result<Self, KeyError> {
        if file.len() == KEY_LEN {
            let mut k = [0u8; KEY_LEN];
            k.copy_from_slice(file);
            return Ok(Self(k));
        }
        let text = file.trim_ascii();
        if text.len() != 2 * KEY_LEN {
            return Err(KeyError::Length(file.len()));
        }
        let digit = |c: u8| (c as char).to_digit(16).ok_or(KeyError::NotHex);
        let mut k = [0u8; KEY_LEN];
        for (i, pair) in text.chunks_exact(2).enumerate() {
            k[i] = (digit(pair[0])? * 16 + digit(pair[1])?) as u8;
        }
        Ok(Self(k))
    }

    /// A fresh key from the operating system's random number generator.
    pub fn generate() -> Result<Self, KeyError> {
        use ring::rand::SecureRandom as _;
        let mut k = [0u8; KEY_LEN];
        ring::rand::SystemRandom::new()
            .fill(&mut k)
            .map_err(|_| KeyError::Random)?;
        Ok(Self(k))
    }

    /// The key as 64 lowercase hex digits and a newline: a key file.
    pub fn to_hex_file(&self) -> String {
        let mut s: String = self.0.iter().map(|b| format!("{b:02x}")).collect();
        s.push('\n');
        s
    }

    /// `N` bytes of key material for one use of this key, named by `label` (HKDF-SHA256,
    /// RFC 5869, with the label as its info): a camera's SRTP master key and salt come from
    /// the link key this way, so that neither end needs a second secret and no two uses share
    /// key material.
    pub fn derive<const N: usize>(&self, label: &str) -> Result<[u8; N], KeyError> {
        struct Len(usize);
        impl ring::hkdf::KeyType for Len {
            fn len(&self) -> usize {
                self.0
            }
        }
        let salt = ring::hkdf::Salt::new(ring::hkdf::HKDF_SHA256, b"vcr link key derivation");
        let info = [label.as_bytes()];
        let mut out = [0u8; N];
        salt.extract(&self.0)
            .expand(&info, Len(N))
            .and_then(|okm| okm.fill(&mut out))
            .map_err(|_| KeyError::Refused)?;
        Ok(out)
    }

    fn aead(&self) -> Result<LessSafeKey, KeyError> {
        UnboundKey::new(&CHACHA20_POLY1305, &self.0)
            .map(LessSafeKey::new)
            .map_err(|_| KeyError::Refused)
    }
}

/// The 96-bit nonce: direction, three zero bytes, the counter little-endian.
#[cfg(feature = "std")]
pub fn nonce_bytes(direction: Direction, counter: u64) -> [u8; NONCE_LEN] {
    let mut n = [0u8; NONCE_LEN];
    n[0] = direction as u8;
    n[4..].copy_from_slice(&counter.to_le_bytes());
    n
}

/// Seals the frames one end sends, numbering them.
#[cfg(feature = "std")]
pub struct Sealer {
    key: LessSafeKey,
    direction: Direction,
    next: u64,
}

#[cfg(feature = "std")]
impl core::fmt::Debug for Sealer {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Sealer")
            .field("direction", &self.direction)
            .field("next", &self.next)
            .finish()
    }
}

#[cfg(feature = "std")]
impl Sealer {
    /// `first_counter` must never have been used with this key in this direction: a sender
    /// starts it from a clock that does not go back (the transports use UNIX time in µs, so a
    /// restarted sender continues above where it stopped).
    pub fn new(key: &Key, direction: Direction, first_counter: u64) -> Result<Self, KeyError> {
        Ok(Self {
            key: key.aead()?,
            direction,
            next: first_counter,
        })
    }

    /// A sealer whose counter starts from UNIX time in µs: a restarted sender continues above
    /// where it stopped, and so never reuses a nonce under the same key.
    #[cfg(feature = "std")]
    pub fn starting_now(key: &Key, direction: Direction) -> Result<Self, KeyError> {
        Self::new(key, direction, unix_counter())
    }

    /// Encrypts `payload` in place with `header` (version, type, counter) as associated data;
    /// returns the counter it used and the tag.
    pub fn seal(&mut self, kind: u8, payload: &mut [u8]) -> ([u8; COUNTER_LEN], [u8; TAG_LEN]) {
        let counter = self.next;
        self.next = self.next.wrapping_add(1);
        let header = header(kind, counter);
        let nonce = Nonce::assume_unique_for_key(nonce_bytes(self.direction, counter));
        let mut t = [0u8; TAG_LEN];
        // ring refuses only inputs beyond 256 GiB; were it to refuse, the frame would go out
        // with a zero tag, which every receiver drops.
        if let Ok(tag) = self
            .key
            .seal_in_place_separate_tag(nonce, Aad::from(&header), payload)
        {
            t.copy_from_slice(tag.as_ref());
        }
        (counter.to_le_bytes(), t)
    }
}

/// The version, type and counter: the associated data of a frame's tag.
#[cfg(feature = "std")]
fn header(kind: u8, counter: u64) -> [u8; 2 + COUNTER_LEN] {
    let mut h = [0u8; 2 + COUNTER_LEN];
    h[0] = AUTH_VERSION;
    h[1] = kind;
    h[2..].copy_from_slice(&counter.to_le_bytes());
    h
}

/// Why an authenticated frame was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    #[error("authentication failed (forged, corrupted beyond the CRC, or a different key)")]
    Tag,
    #[error("replayed or too old (counter {counter}, highest seen {highest})")]
    Replay { counter: u64, highest: u64 },
    #[error("an unauthenticated frame, and this end requires a key")]
    Unauthenticated,
}

/// Which counters have been taken: the highest, and a bit for each of the 64 below it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReplayWindow {
    highest: Option<u64>,
    /// Bit i set: counter `highest - i` was taken (bit 0 is `highest` itself).
    taken: u64,
}

impl ReplayWindow {
    /// Whether `counter` may be taken (checked before the tag, so a flood costs no crypto).
    pub fn check(&self, counter: u64) -> Result<(), AuthError> {
        let Some(highest) = self.highest else {
            return Ok(());
        };
        if counter > highest {
            return Ok(());
        }
        let behind = highest - counter;
        if behind >= REPLAY_WINDOW || self.taken & (1 << behind) != 0 {
            return Err(AuthError::Replay { counter, highest });
        }
        Ok(())
    }

    /// Marks `counter` taken (after its tag verified).
    pub fn take(&mut self, counter: u64) {
        match self.highest {
            None => {
                self.highest = Some(counter);
                self.taken = 1;
            }
            Some(h) if counter > h => {
                let ahead = counter - h;
                self.taken = if ahead >= REPLAY_WINDOW {
                    0
                } else {
                    self.taken << ahead
                } | 1;
                self.highest = Some(counter);
            }
            Some(h) => self.taken |= 1 << (h - counter),
        }
    }

    pub fn highest(&self) -> Option<u64> {
        self.highest
    }
}

/// Verifies and decrypts the frames one end receives.
#[cfg(feature = "std")]
pub struct Opener {
    key: LessSafeKey,
    direction: Direction,
    window: ReplayWindow,
}

#[cfg(feature = "std")]
impl core::fmt::Debug for Opener {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Opener")
            .field("direction", &self.direction)
            .field("window", &self.window)
            .finish()
    }
}

#[cfg(feature = "std")]
impl Opener {
    /// Opens frames that travel in `direction` (the one the peer seals with).
    pub fn new(key: &Key, direction: Direction) -> Result<Self, KeyError> {
        Ok(Self {
            key: key.aead()?,
            direction,
            window: ReplayWindow::default(),
        })
    }

    /// Checks the counter and the tag of `ciphertext_and_tag` and decrypts it in place;
    /// returns the plaintext's length. Only a frame that passes both moves the window.
    pub fn open(
        &mut self,
        kind: u8,
        counter: u64,
        ciphertext_and_tag: &mut [u8],
    ) -> Result<usize, AuthError> {
        self.window.check(counter)?;
        let nonce = Nonce::assume_unique_for_key(nonce_bytes(self.direction, counter));
        let plain = self
            .key
            .open_in_place(nonce, Aad::from(&header(kind, counter)), ciphertext_and_tag)
            .map_err(|_| AuthError::Tag)?;
        let n = plain.len();
        self.window.take(counter);
        Ok(n)
    }

    pub fn window(&self) -> ReplayWindow {
        self.window
    }
}

/// Both halves of one end's authentication: what it seals and what it opens.
#[cfg(feature = "std")]
#[derive(Debug)]
pub struct LinkAuth {
    pub sealer: Sealer,
    pub opener: Opener,
}

#[cfg(feature = "std")]
impl LinkAuth {
    /// One end that sends in `sends` and receives the other way, its counter starting at
    /// `first_counter`.
    pub fn new(key: &Key, sends: Direction, first_counter: u64) -> Result<Self, KeyError> {
        Ok(Self {
            sealer: Sealer::new(key, sends, first_counter)?,
            opener: Opener::new(key, sends.reverse())?,
        })
    }

    /// One end as `new` makes it, its counter starting from UNIX time in µs
    /// ([`Sealer::starting_now`]).
    pub fn starting_now(key: &Key, sends: Direction) -> Result<Self, KeyError> {
        Self::new(key, sends, unix_counter())
    }
}

/// UNIX time in µs: where a sender's counter starts.
#[cfg(feature = "std")]
fn unix_counter() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// The first byte of a sealed datagram: never the first byte of an RTP packet (version 2 puts
/// it in 0x80–0xBF), so a receiver tells a sealed stream from a plain one by it.
pub const SEALED_DATAGRAM: u8 = 0x56;
/// The type byte a sealed datagram's tag covers.
#[cfg(feature = "std")]
const DATAGRAM_KIND: u8 = 0x56;

/// What sealing adds to a datagram: the marker, the counter and the tag.
#[cfg(feature = "std")]
pub const SEALED_DATAGRAM_OVERHEAD: usize = 1 + COUNTER_LEN + TAG_LEN;

/// Seals a whole datagram (a camera's RTP packet) with the link's key: the marker, the
/// counter, the ciphertext and the tag.
#[cfg(feature = "std")]
pub fn seal_datagram(sealer: &mut Sealer, plain: &[u8]) -> Vec<u8> {
    let mut body = plain.to_vec();
    let (counter, tag) = sealer.seal(DATAGRAM_KIND, &mut body);
    let mut out = Vec::with_capacity(SEALED_DATAGRAM_OVERHEAD + body.len());
    out.push(SEALED_DATAGRAM);
    out.extend_from_slice(&counter);
    out.extend_from_slice(&body);
    out.extend_from_slice(&tag);
    out
}

/// Opens a datagram [`seal_datagram`] made; anything else (a plain RTP packet, a short or
/// forged one, a replay) is refused.
#[cfg(feature = "std")]
pub fn open_datagram(opener: &mut Opener, sealed: &[u8]) -> Result<Vec<u8>, AuthError> {
    if sealed.first() != Some(&SEALED_DATAGRAM) {
        return Err(AuthError::Unauthenticated);
    }
    if sealed.len() < SEALED_DATAGRAM_OVERHEAD {
        return Err(AuthError::Tag);
    }
    let mut counter = [0u8; COUNTER_LEN];
    counter.copy_from_slice(&sealed[1..=COUNTER_LEN]);
    let mut body = sealed[1 + COUNTER_LEN..].to_vec();
    let n = opener.open(DATAGRAM_KIND, u64::from_le_bytes(counter), &mut body)?;
    body.truncate(n);
    Ok(body)
}

#[cfg(feature = "std")]
#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_key_file_is_raw_or_hex() {
        let raw: [u8; 32] = core::array::from_fn(|i| i as u8);
        let k = Key::parse(&raw).unwrap();
        assert_eq!(Key::parse(k.to_hex_file().as_bytes()).unwrap(), k);
        let upper = k.to_hex_file().to_uppercase();
        assert_eq!(Key::parse(upper.trim().as_bytes()).unwrap(), k);
        assert_eq!(Key::parse(b"00ff"), Err(KeyError::Length(4)));
        let bad = "zz".repeat(32);
        assert_eq!(Key::parse(bad.as_bytes()), Err(KeyError::NotHex));
        assert_eq!(format!("{k:?}"), "Key(..)");
    }

    #[test]
    fn generated_keys_differ() {
        assert_ne!(Key::generate().unwrap(), Key::generate().unwrap());
    }

    #[test]
    fn the_window_takes_each_counter_once() {
        let mut w = ReplayWindow::default();
        for c in [10, 12, 11, 9, 100] {
            assert!(w.check(c).is_ok(), "{c}");
            w.take(c);
            assert!(w.check(c).is_err(), "{c} twice");
        }
        // 100 moved the window past everything up to 36.
        assert!(w.check(36).is_err());
        assert!(w.check(37).is_ok());
        assert!(w.check(12).is_err());
    }

    #[test]
    fn a_sealed_datagram_opens_once_and_a_plain_one_never() {
        let key = Key::generate().unwrap();
        let mut tx = Sealer::new(&key, Direction::Video, 7).unwrap();
        let mut rx = Opener::new(&key, Direction::Video).unwrap();
        let rtp = [0x80u8, 96, 0, 1, 0, 0, 0, 0, 0, 0, 0, 9, 0x65, 1, 2, 3];
        let sealed = seal_datagram(&mut tx, &rtp);
        assert_eq!(sealed[0], SEALED_DATAGRAM);
        assert_eq!(open_datagram(&mut rx, &sealed).unwrap(), rtp);
        assert!(matches!(
            open_datagram(&mut rx, &sealed),
            Err(AuthError::Replay { .. })
        ));
        assert_eq!(
            open_datagram(&mut rx, &rtp),
            Err(AuthError::Unauthenticated)
        );
        assert_eq!(open_datagram(&mut rx, &sealed[..20]), Err(AuthError::Tag));
        // The telemetry's opener (same key, another direction) refuses it: no nonce is shared.
        let mut telemetry = Opener::new(&key, Direction::Downlink).unwrap();
        let again = seal_datagram(&mut tx, &rtp);
        assert_eq!(open_datagram(&mut telemetry, &again), Err(AuthError::Tag));
        let other = Key::generate().unwrap();
        let mut stranger = Opener::new(&other, Direction::Video).unwrap();
        assert_eq!(open_datagram(&mut stranger, &again), Err(AuthError::Tag));
    }

    proptest! {
        #[test]
        fn a_sealed_payload_opens_once_and_only_unchanged(
            payload in proptest::collection::vec(any::<u8>(), 0..120),
            start in any::<u64>(),
            flip in any::<(usize, u8)>(),
        ) {
            let key = Key::generate().unwrap();
            let mut tx = Sealer::new(&key, Direction::Uplink, start).unwrap();
            let mut rx = Opener::new(&key, Direction::Uplink).unwrap();
            let mut buf = payload.clone();
            let (counter, tag) = tx.seal(1, &mut buf);
            let counter = u64::from_le_bytes(counter);
            buf.extend_from_slice(&tag);
            // Any changed bit fails the tag.
            let mut bad = buf.clone();
            let i = flip.0 % bad.len();
            bad[i] ^= flip.1.max(1);
            prop_assert_eq!(rx.open(1, counter, &mut bad), Err(AuthError::Tag));
            // A different type or counter (associated data) fails too.
            prop_assert_eq!(rx.open(2, counter, &mut buf.clone()), Err(AuthError::Tag));
            prop_assert_eq!(rx.open(1, counter.wrapping_add(1), &mut buf.clone()), Err(AuthError::Tag));
            // The other direction's opener fails it (a reflected frame).
            let mut back = Opener::new(&key, Direction::Downlink).unwrap();
            prop_assert_eq!(back.open(1, counter, &mut buf.clone()), Err(AuthError::Tag));
            let mut good = buf.clone();
            let n = rx.open(1, counter, &mut good).unwrap();
            prop_assert_eq!(&good[..n], &payload[..]);
            let replay = rx.open(1, counter, &mut buf.clone());
            prop_assert!(matches!(replay, Err(AuthError::Replay { .. })), "{replay:?}");
        }
    }

    #[test]
    fn derived_keys_differ_by_label_and_link_key_and_are_stable() {
        let a = Key::from_bytes([7; KEY_LEN]);
        let b = Key::from_bytes([8; KEY_LEN]);
        let site: [u8; 30] = a.derive("srtp site").unwrap();
        assert_eq!(site, a.derive::<30>("srtp site").unwrap());
        assert_ne!(site, a.derive::<30>("srtp cab").unwrap());
        assert_ne!(site, b.derive::<30>("srtp site").unwrap());
        assert_ne!(&site[..], &[7; 30][..]);
    }
}
