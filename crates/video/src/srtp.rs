//! SRTP (RFC 3711) for a camera's stream, with webrtc-rs's `srtp` crate: the suite
//! AES_CM_128_HMAC_SHA1_80, which GStreamer's `srtpdec` and ffmpeg's `srtp` input both take;
//! its master key and salt stated in the SDP as RFC 4568's `a=crypto` line, so that any
//! receiver given the SDP can play the camera, and nothing without the key can forge a
//! packet or replay one to vcr's receiver.

use base64::Engine as _;
use webrtc_srtp::context::Context;
use webrtc_srtp::option::srtp_replay_protection;
use webrtc_srtp::protection_profile::ProtectionProfile;

use crate::VideoError;

/// The suite's name in an SDP's `a=crypto` line.
pub const SUITE: &str = "AES_CM_128_HMAC_SHA1_80";
const PROFILE: ProtectionProfile = ProtectionProfile::Aes128CmHmacSha1_80;
const KEY_LEN: usize = 16;
const SALT_LEN: usize = 14;
/// The master key and salt together, as `a=crypto`'s `inline:` carries them.
pub const MATERIAL_LEN: usize = KEY_LEN + SALT_LEN;
/// What SRTP adds to an RTP packet: the 80-bit authentication tag.
pub const OVERHEAD: usize = 10;
/// Packets behind the newest that the receiver still takes (once each): a jittery link
/// reorders a key frame's packets by far fewer.
const REPLAY_WINDOW: usize = 1024;

/// A stream's SRTP master key and salt. `Debug` never shows them.
#[derive(Clone, PartialEq, Eq)]
pub struct SrtpKeys([u8; MATERIAL_LEN]);

impl std::fmt::Debug for SrtpKeys {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SrtpKeys(..)")
    }
}

impl SrtpKeys {
    pub fn from_material(material: [u8; MATERIAL_LEN]) -> Self {
        Self(material)
    }

    /// The label a camera's keys are derived from the link key under: one per camera, so
    /// that two cameras never share a key stream whatever their SSRCs.
    pub fn label(camera: &str) -> String {
        format!("vcr srtp master key and salt, camera {camera}")
    }

    /// `a=crypto`'s key parameter: `inline:` and the key and salt in base64.
    pub fn inline(&self) -> String {
        format!(
            "inline:{}",
            base64::engine::general_purpose::STANDARD.encode(self.0)
        )
    }

    /// Reads `a=crypto`'s key parameter (a lifetime or MKI after `|` is not taken).
    pub fn from_inline(param: &str) -> Result<Self, String> {
        let b64 = param
            .strip_prefix("inline:")
            .ok_or("the key parameter must start with inline:")?;
        if b64.contains('|') {
            return Err("a key lifetime or MKI (after |) is not supported".into());
        }
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(b64)
            .map_err(|e| format!("the key is not base64: {e}"))?;
        let material: [u8; MATERIAL_LEN] = bytes.try_into().map_err(|b: Vec<u8>| {
            format!(
                "{SUITE} takes a {MATERIAL_LEN}-byte key and salt, not {} bytes",
                b.len()
            )
        })?;
        Ok(Self(material))
    }

    /// The SDP attribute's value after `a=`, with tag 1.
    pub fn crypto_attribute(&self) -> String {
        format!("crypto:1 {SUITE} {}", self.inline())
    }

    fn context(&self, replay: bool) -> Result<Context, VideoError> {
        let option = replay.then(|| srtp_replay_protection(REPLAY_WINDOW));
        Context::new(
            &self.0[..KEY_LEN],
            &self.0[KEY_LEN..],
            PROFILE,
            option,
            None,
        )
        .map_err(|e| VideoError::Srtp(e.to_string()))
    }
}

/// Protects a camera's RTP packets. Its SSRCs must be fresh for each start of the sender
/// under one key (RFC 3711 §9.1): the cameras draw theirs at random.
pub struct SrtpSender(Context);

impl SrtpSender {
    pub fn new(keys: &SrtpKeys) -> Result<Self, VideoError> {
        keys.context(false).map(Self)
    }

    /// The SRTP packet of an RTP packet.
    pub fn protect(&mut self, rtp: &[u8]) -> Result<Vec<u8>, VideoError> {
        crate::stream::check_header(rtp).map_err(VideoError::Srtp)?;
        self.0
            .encrypt_rtp(rtp)
            .map(|b| b.to_vec())
            .map_err(|e| VideoError::Srtp(e.to_string()))
    }
}

impl std::fmt::Debug for SrtpSender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SrtpSender")
    }
}

/// Checks and decrypts a camera's SRTP packets: a packet that fails its tag (forged, under
/// another key, or damaged) or that was taken before (a replay) is refused.
pub struct SrtpReceiver(Context);

impl SrtpReceiver {
    pub fn new(keys: &SrtpKeys) -> Result<Self, VideoError> {
        keys.context(true).map(Self)
    }

    /// The RTP packet inside an SRTP packet.
    pub fn unprotect(&mut self, srtp: &[u8]) -> Result<Vec<u8>, VideoError> {
        // The SRTP crate parses the header with the RTP crate's parser, which panics on an
        // extension element that runs past its block.
        crate::stream::check_header_fields(srtp).map_err(VideoError::Srtp)?;
        self.0
            .decrypt_rtp(srtp)
            .map(|b| b.to_vec())
            .map_err(|e| VideoError::Srtp(e.to_string()))
    }
}

impl std::fmt::Debug for SrtpReceiver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SrtpReceiver")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stream::RtpSender;

    fn keys(b: u8) -> SrtpKeys {
        SrtpKeys::from_material([b; MATERIAL_LEN])
    }

    fn packets() -> Vec<Vec<u8>> {
        let au = [0, 0, 0, 1, 0x65, 1, 2, 3, 4, 5, 6, 7];
        RtpSender::new(0xfeed).packetize(&au, 5).unwrap()
    }

    #[test]
    fn a_protected_packet_opens_once_under_its_key_only() {
        let rtp = packets().remove(0);
        let mut tx = SrtpSender::new(&keys(1)).unwrap();
        let srtp = tx.protect(&rtp).unwrap();
        assert_eq!(srtp.len(), rtp.len() + OVERHEAD);
        assert_ne!(&srtp[12..rtp.len()], &rtp[12..], "the payload is encrypted");
        let mut other = SrtpReceiver::new(&keys(2)).unwrap();
        assert!(other.unprotect(&srtp).is_err(), "another key");
        let mut rx = SrtpReceiver::new(&keys(1)).unwrap();
        let mut forged = srtp.clone();
        forged[14] ^= 1;
        assert!(rx.unprotect(&forged).is_err(), "a changed byte");
        assert_eq!(rx.unprotect(&srtp).unwrap(), rtp);
        let replay = rx.unprotect(&srtp).unwrap_err();
        assert!(replay.to_string().contains("SRTP"), "{replay}");
    }

    #[test]
    fn a_header_whose_extension_runs_past_its_block_is_refused_not_a_panic() {
        // Found by fuzzing: the SRTP crate's header parser panicked on it.
        let d: Vec<u8> = (0..39)
            .map(|i| {
                let hex = "906000000000000000000001bede0003170000000000000000000c004267000078c00d8c684720";
                u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap()
            })
            .collect();
        let mut rx = SrtpReceiver::new(&keys(1)).unwrap();
        assert!(rx.unprotect(&d).is_err());
        assert!(SrtpSender::new(&keys(1)).unwrap().protect(&d).is_err());
    }

    #[test]
    fn the_sdps_key_reads_back_and_a_wrong_one_is_named() {
        let k = keys(9);
        let attr = k.crypto_attribute();
        let param = attr.rsplit(' ').next().unwrap();
        assert_eq!(SrtpKeys::from_inline(param).unwrap(), k);
        assert!(format!("{k:?}").contains(".."));
        for (bad, says) in [
            ("AAAA", "inline:"),
            ("inline:!!", "base64"),
            ("inline:AAAA", "30-byte"),
            ("inline:AAAA|2^20|1:4", "lifetime"),
        ] {
            let e = SrtpKeys::from_inline(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
