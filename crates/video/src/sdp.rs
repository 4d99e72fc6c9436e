//! The SDP (RFC 8866) of one H.264 stream over RTP: what vcr writes so that a standard tool
//! can receive its cameras (`ffmpeg -i camera.sdp`), and what it reads to receive a real
//! camera's or encoder's stream — address and port, payload type, the 90 kHz clock, the
//! RFC 6184 format parameters, the capture-time extension's id and, for an SRTP stream, its
//! key (`RTP/SAVP` with RFC 4568's `a=crypto`).

use std::net::IpAddr;

use crate::VideoError;
use crate::srtp::{SUITE, SrtpKeys};
use crate::stream::{CAPTURE_TIME_URI, CLOCK_HZ};

/// One H.264 video stream, as its SDP describes it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StreamDescription {
    pub name: String,
    /// Where the stream is sent (the receiver listens there).
    pub address: IpAddr,
    pub port: u16,
    pub payload_type: u8,
    /// `profile-level-id` (hex), where given.
    pub profile_level_id: Option<String>,
    /// `packetization-mode` (0: single NAL units; 1: also STAP-A and FU-A).
    pub packetization_mode: u8,
    /// The capture-time extension's id, where the stream carries it.
    pub capture_time_id: Option<u8>,
    /// The SRTP key, where the stream is protected (`RTP/SAVP`).
    pub srtp: Option<SrtpKeys>,
    /// The sender's synchronisation source (`a=ssrc`, RFC 5576), where the sender states it:
    /// GStreamer's `srtpdec` takes a stream's key for its SSRC.
    pub ssrc: Option<u32>,
    /// Retransmissions (RFC 4588), where the sender answers generic NACKs (`a=rtcp-fb:PT
    /// nack`) with them.
    pub rtx: Option<Retransmission>,
}

/// How a stream's retransmissions come: their payload type (`a=rtpmap:PT rtx/90000`,
/// `a=fmtp:PT apt=MEDIA`) and, where stated, their SSRC (`a=ssrc-group:FID MEDIA RTX`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Retransmission {
    pub payload_type: u8,
    pub ssrc: Option<u32>,
}

impl StreamDescription {
    /// How vcr sends a camera's stream to `peer`: its payload type, packetization mode 1 and
    /// the capture-time extension.
    pub fn of_camera(name: &str, peer: std::net::SocketAddr) -> Self {
        Self {
            name: name.to_owned(),
            address: peer.ip(),
            port: peer.port(),
            payload_type: crate::stream::PAYLOAD_TYPE,
            profile_level_id: None,
            packetization_mode: 1,
            capture_time_id: Some(crate::stream::CAPTURE_TIME_ID),
            srtp: None,
            ssrc: None,
            rtx: None,
        }
    }

    /// The SDP text.
    pub fn write(&self) -> String {
        let ip = if self.address.is_ipv4() { "IP4" } else { "IP6" };
        let mut s = format!(
            "v=0\r\no=- 0 0 IN {ip} {a}\r\ns={n}\r\nc=IN {ip} {a}\r\nt=0 0\r\n\
             m=video {p} {profile} {pt}{rtx_pt}\r\na=rtpmap:{pt} H264/{CLOCK_HZ}\r\n\
             a=fmtp:{pt} packetization-mode={m}{pl}\r\n",
            rtx_pt = self
                .rtx
                .map_or(String::new(), |r| format!(" {}", r.payload_type)),
            a = self.address,
            n = self.name,
            p = self.port,
            pt = self.payload_type,
            m = self.packetization_mode,
            profile = if self.srtp.is_some() {
                "RTP/SAVP"
            } else {
                "RTP/AVP"
            },
            pl = self
                .profile_level_id
                .as_ref()
                .map_or(String::new(), |p| format!(";profile-level-id={p}")),
        );
        if let Some(r) = self.rtx {
            s.push_str(&format!(
                "a=rtpmap:{rt} rtx/{CLOCK_HZ}\r\na=fmtp:{rt} apt={pt}\r\n\
                 a=rtcp-fb:{pt} nack\r\na=rtcp-fb:{pt} nack pli\r\n",
                rt = r.payload_type,
                pt = self.payload_type,
            ));
        }
        if let Some(id) = self.capture_time_id {
            s.push_str(&format!("a=extmap:{id} {CAPTURE_TIME_URI}\r\n"));
        }
        if let Some(k) = &self.srtp {
            s.push_str(&format!("a={}\r\n", k.crypto_attribute()));
        }
        let rtx_ssrc = self.rtx.and_then(|r| r.ssrc);
        if let (Some(ssrc), Some(rtx)) = (self.ssrc, rtx_ssrc) {
            s.push_str(&format!("a=ssrc-group:FID {ssrc} {rtx}\r\n"));
        }
        for ssrc in self.ssrc.into_iter().chain(rtx_ssrc) {
            s.push_str(&format!("a=ssrc:{ssrc} cname:{}\r\n", self.name));
        }
        s.push_str("a=recvonly\r\n");
        s
    }

    /// Reads the first H.264 video stream of an SDP; the error names the line.
    pub fn parse(text: &str) -> Result<Self, VideoError> {
        let mut p = Parsed::default();
        for (k, raw) in text.lines().enumerate() {
            let line = raw.trim_end_matches('\r');
            if !line.is_empty() {
                p.line(k + 1, line)?;
            }
        }
        p.finish()
    }
}

fn bad(line: usize, why: &str) -> VideoError {
    VideoError::Sdp {
        line,
        why: why.to_owned(),
    }
}

/// What the lines have said so far.
#[derive(Default)]
struct Parsed {
    name: String,
    address: Option<IpAddr>,
    /// The first video medium's port and payload types, and whether it is SRTP.
    media: Option<(u16, Vec<u8>, bool)>,
    srtp: Option<SrtpKeys>,
    ssrc: Option<u32>,
    h264_pt: Option<u8>,
    capture: Option<u8>,
    /// Each `a=fmtp` line of the video medium: its number, payload type and parameters.
    fmtp: Vec<(usize, u8, String)>,
    /// The payload types `a=rtpmap` names `rtx`.
    rtx_pts: Vec<u8>,
    /// The payload types (`*` as none) whose receivers may send generic NACKs.
    nack_pts: Vec<Option<u8>>,
    /// `a=ssrc-group:FID media retransmissions`.
    fid: Option<(u32, u32)>,
}

impl Parsed {
    fn line(&mut self, n: usize, line: &str) -> Result<(), VideoError> {
        let Some((key, value)) = line.split_once('=') else {
            return Err(bad(n, "not a `type=value` line"));
        };
        match key {
            "s" => self.name = value.to_owned(),
            // A connection line in the media section overrides the session's.
            "c" => {
                let addr = value
                    .split_whitespace()
                    .nth(2)
                    .ok_or_else(|| bad(n, "c= needs `IN IP4 address`"))?;
                // A multicast address may carry a TTL after a slash.
                let addr = addr.split('/').next().unwrap_or(addr);
                self.address = Some(addr.parse().map_err(|_| bad(n, "c= has no IP address"))?);
            }
            "m" if self.media.is_none() => self.medium(n, value)?,
            "a" if self.media.is_some() => self.attribute(n, value)?,
            _ => {}
        }
        Ok(())
    }

    /// `m=video port RTP/AVP types…`; other media are passed over.
    fn medium(&mut self, n: usize, value: &str) -> Result<(), VideoError> {
        let f: Vec<&str> = value.split_whitespace().collect();
        if f.first() != Some(&"video") {
            return Ok(());
        }
        if f.len() < 4 || !f[2].starts_with("RTP/") {
            return Err(bad(n, "m=video needs a port, RTP/AVP and a payload type"));
        }
        let port = f[1]
            .split('/')
            .next()
            .unwrap_or("")
            .parse()
            .map_err(|_| bad(n, "m=video has no port"))?;
        let types = f[3..]
            .iter()
            .map(|t| {
                t.parse::<u8>()
                    .map_err(|_| bad(n, "a payload type must be a number 0–127"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        self.media = Some((port, types, f[2] == "RTP/SAVP"));
        Ok(())
    }

    /// The video medium's `rtpmap`, `fmtp` and `extmap` attributes.
    fn attribute(&mut self, n: usize, value: &str) -> Result<(), VideoError> {
        if let Some(rest) = value.strip_prefix("rtpmap:") {
            let (pt, enc) = rest
                .split_once(' ')
                .ok_or_else(|| bad(n, "rtpmap needs `pt encoding/clock`"))?;
            let pt: u8 = pt
                .parse()
                .map_err(|_| bad(n, "rtpmap's payload type is not a number"))?;
            let (enc, clock) = enc.split_once('/').unwrap_or((enc, ""));
            if enc.eq_ignore_ascii_case("H264") {
                if clock != CLOCK_HZ.to_string() {
                    return Err(bad(n, "H.264 over RTP runs a 90000 Hz clock"));
                }
                self.h264_pt = self.h264_pt.or(Some(pt));
            } else if enc.eq_ignore_ascii_case("rtx") {
                self.rtx_pts.push(pt);
            }
        } else if let Some(rest) = value.strip_prefix("rtcp-fb:") {
            let (pt, kind) = rest.split_once(' ').unwrap_or((rest, ""));
            if kind.trim() == "nack" {
                match pt {
                    "*" => self.nack_pts.push(None),
                    pt => self.nack_pts.extend(pt.parse().ok().map(Some)),
                }
            }
        } else if let Some(rest) = value.strip_prefix("ssrc-group:FID ") {
            let ids: Vec<u32> = rest
                .split_whitespace()
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|_| bad(n, "a=ssrc-group's sources are not 32-bit numbers"))?;
            if let [media, rtx] = ids[..] {
                self.fid = self.fid.or(Some((media, rtx)));
            }
        } else if let Some(rest) = value.strip_prefix("fmtp:") {
            let (pt, params) = rest.split_once(' ').unwrap_or((rest, ""));
            let pt: u8 = pt
                .parse()
                .map_err(|_| bad(n, "fmtp's payload type is not a number"))?;
            self.fmtp.push((n, pt, params.to_owned()));
        } else if let Some(rest) = value.strip_prefix("ssrc:") {
            let id = rest.split_whitespace().next().unwrap_or("");
            let ssrc = id
                .parse()
                .map_err(|_| bad(n, "a=ssrc's source is not a 32-bit number"))?;
            self.ssrc = self.ssrc.or(Some(ssrc));
        } else if let Some(rest) = value.strip_prefix("crypto:") {
            self.crypto(n, rest)?;
        } else if let Some(rest) = value.strip_prefix("extmap:") {
            let (id, uri) = rest.split_once(' ').unwrap_or((rest, ""));
            let id = id.split('/').next().unwrap_or(id);
            if uri.trim() == CAPTURE_TIME_URI {
                self.capture = Some(
                    id.parse()
                        .map_err(|_| bad(n, "extmap's id is not a number"))?,
                );
            }
        }
        Ok(())
    }

    /// `a=crypto:tag suite key-params`: the first line of the one suite vcr speaks is taken.
    fn crypto(&mut self, n: usize, rest: &str) -> Result<(), VideoError> {
        let f: Vec<&str> = rest.split_whitespace().collect();
        let [_tag, suite, params, ..] = f[..] else {
            return Err(bad(n, "a=crypto needs `tag suite inline:key`"));
        };
        if suite != SUITE {
            return Err(bad(
                n,
                &format!("the SRTP suite {suite} is not received: {SUITE} is"),
            ));
        }
        if self.srtp.is_none() {
            self.srtp = Some(SrtpKeys::from_inline(params).map_err(|why| bad(n, &why))?);
        }
        Ok(())
    }

    fn finish(self) -> Result<StreamDescription, VideoError> {
        let (port, types, savp) = self
            .media
            .clone()
            .ok_or_else(|| bad(0, "no m=video line"))?;
        // ffmpeg writes its SRTP streams as RTP/AVP with an a=crypto line: the key decides.
        if savp && self.srtp.is_none() {
            return Err(bad(
                0,
                "RTP/SAVP without an a=crypto line: the stream's key is not given",
            ));
        }
        let payload_type = self.h264_pt.ok_or_else(|| bad(0, "no a=rtpmap for H264"))?;
        if !types.contains(&payload_type) {
            return Err(bad(0, "the H264 payload type is not in the m=video line"));
        }
        let (mut profile, mut mode) = (None, 0);
        for (n, _, params) in self.fmtp.iter().filter(|(_, pt, _)| *pt == payload_type) {
            for p in params.split(';') {
                let (k, v) = p.trim().split_once('=').unwrap_or((p.trim(), ""));
                match k {
                    "profile-level-id" => profile = Some(v.to_owned()),
                    "packetization-mode" => {
                        mode = v
                            .parse()
                            .map_err(|_| bad(*n, "packetization-mode must be 0, 1 or 2"))?;
                        if mode > 1 {
                            return Err(bad(
                                *n,
                                "packetization-mode 2 (interleaved) is not received",
                            ));
                        }
                    }
                    _ => {}
                }
            }
        }
        let rtx = self.retransmission(payload_type, &types);
        Ok(StreamDescription {
            rtx,
            name: self.name,
            address: self.address.ok_or_else(|| bad(0, "no c= line"))?,
            port,
            payload_type,
            profile_level_id: profile,
            packetization_mode: mode,
            capture_time_id: self.capture,
            srtp: self.srtp,
            ssrc: self.fid.map(|(m, _)| m).or(self.ssrc),
        })
    }

    /// The retransmissions of media `payload_type`, where the medium lists an `rtx` type for
    /// it and its receivers may ask for them.
    fn retransmission(&self, payload_type: u8, types: &[u8]) -> Option<Retransmission> {
        let apt = format!("apt={payload_type}");
        let rtx = self.rtx_pts.iter().copied().find(|pt| {
            types.contains(pt)
                && self
                    .fmtp
                    .iter()
                    .any(|(_, p, params)| p == pt && params.split(';').any(|kv| kv.trim() == apt))
        })?;
        let asks = self
            .nack_pts
            .iter()
            .any(|p| p.is_none_or(|p| p == payload_type));
        asks.then_some(Retransmission {
            payload_type: rtx,
            ssrc: self.fid.map(|(_, r)| r),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ours() -> StreamDescription {
        StreamDescription {
            name: "vcr site camera".into(),
            address: "127.0.0.1".parse().unwrap(),
            port: 5004,
            payload_type: 96,
            profile_level_id: Some("42c01f".into()),
            packetization_mode: 1,
            capture_time_id: Some(1),
            srtp: None,
            ssrc: None,
            rtx: None,
        }
    }

    #[test]
    fn retransmissions_are_written_and_read_as_a_browser_states_them() {
        let d = StreamDescription {
            ssrc: Some(11),
            rtx: Some(Retransmission {
                payload_type: 97,
                ssrc: Some(12),
            }),
            ..ours()
        };
        let text = d.write();
        for line in [
            "m=video 5004 RTP/AVP 96 97",
            "a=rtpmap:97 rtx/90000",
            "a=fmtp:97 apt=96",
            "a=rtcp-fb:96 nack\r\n",
            "a=ssrc-group:FID 11 12",
            "a=ssrc:12 cname:",
        ] {
            assert!(text.contains(line), "{line} in {text}");
        }
        assert_eq!(StreamDescription::parse(&text).unwrap(), d);
        // As libwebrtc offers it: several codecs, rtx for each, feedback for all (`*`).
        let offer = "v=0\r\no=- 1 2 IN IP4 10.0.0.2\r\ns=-\r\nc=IN IP4 10.0.0.2\r\nt=0 0\r\n\
            m=video 6000 RTP/AVP 102 103 96 97\r\na=rtpmap:102 H264/90000\r\n\
            a=fmtp:102 packetization-mode=1;profile-level-id=42e01f\r\n\
            a=rtpmap:103 rtx/90000\r\na=fmtp:103 apt=102\r\na=rtpmap:96 VP8/90000\r\n\
            a=rtpmap:97 rtx/90000\r\na=fmtp:97 apt=96\r\na=rtcp-fb:* nack\r\n\
            a=ssrc-group:FID 5 6\r\na=ssrc:5 cname:x\r\na=ssrc:6 cname:x\r\n";
        let o = StreamDescription::parse(offer).unwrap();
        assert_eq!((o.payload_type, o.ssrc), (102, Some(5)));
        assert_eq!(
            o.rtx,
            Some(Retransmission {
                payload_type: 103,
                ssrc: Some(6)
            })
        );
        // No receiver feedback stated, or an rtx type for another codec: no retransmissions.
        let quiet = offer.replace("a=rtcp-fb:* nack\r\n", "a=rtcp-fb:* nack pli\r\n");
        assert_eq!(StreamDescription::parse(&quiet).unwrap().rtx, None);
        let other = offer.replace("apt=102", "apt=101");
        assert_eq!(StreamDescription::parse(&other).unwrap().rtx, None);
    }

    #[test]
    fn what_is_written_reads_back() {
        let d = ours();
        assert_eq!(StreamDescription::parse(&d.write()).unwrap(), d);
        let protected = StreamDescription {
            srtp: Some(SrtpKeys::from_material([3; 30])),
            ssrc: Some(0xdead_beef),
            ..ours()
        };
        let text = protected.write();
        assert!(
            text.contains("a=ssrc:3735928559 cname:vcr site camera"),
            "{text}"
        );
        assert!(text.contains("m=video 5004 RTP/SAVP 96"), "{text}");
        assert!(
            text.contains("a=crypto:1 AES_CM_128_HMAC_SHA1_80 inline:"),
            "{text}"
        );
        assert_eq!(StreamDescription::parse(&text).unwrap(), protected);
    }

    #[test]
    fn an_srtp_sdp_without_its_key_or_with_another_suite_is_refused_and_ffmpegs_is_read() {
        let protected = StreamDescription {
            srtp: Some(SrtpKeys::from_material([3; 30])),
            ..ours()
        }
        .write();
        let keyless: String = protected
            .lines()
            .filter(|l| !l.starts_with("a=crypto"))
            .map(|l| format!("{l}\n"))
            .collect();
        let e = StreamDescription::parse(&keyless).unwrap_err();
        assert!(e.to_string().contains("without an a=crypto"), "{e}");
        // As ffmpeg writes an SRTP stream's SDP: RTP/AVP, and the key.
        let as_ffmpeg = StreamDescription::parse(&protected.replace("RTP/SAVP", "RTP/AVP"));
        assert!(as_ffmpeg.unwrap().srtp.is_some());
        let gcm = protected.replace("AES_CM_128_HMAC_SHA1_80", "AEAD_AES_256_GCM");
        let e = StreamDescription::parse(&gcm).unwrap_err();
        assert!(
            e.to_string().contains("AEAD_AES_256_GCM is not received"),
            "{e}"
        );
        let short = protected.replace("inline:", "inline:AAAA");
        let e = StreamDescription::parse(&short).unwrap_err();
        assert!(e.to_string().contains("line"), "{e}");
    }

    #[test]
    fn an_ip_cameras_sdp_is_read() {
        // As ffmpeg's RTP muxer writes one (`-sdp_file`), with a second medium after it.
        let text = "v=0\no=- 0 0 IN IP4 127.0.0.1\ns=No Name\nt=0 0\na=tool:libavformat\n\
                    m=video 6000 RTP/AVP 96\nc=IN IP4 127.0.0.1\nb=AS:200\n\
                    a=rtpmap:96 H264/90000\n\
                    a=fmtp:96 packetization-mode=1; sprop-parameter-sets=Z0LAHtkBQHsBEAAAAwAQAAADA8DxYuSA,aMuMsg==; profile-level-id=42C01E\n\
                    m=audio 6002 RTP/AVP 97\na=rtpmap:97 opus/48000/2\n";
        let d = StreamDescription::parse(text).unwrap();
        assert_eq!(
            (d.port, d.payload_type, d.packetization_mode),
            (6000, 96, 1)
        );
        assert_eq!(d.profile_level_id.as_deref(), Some("42C01E"));
        assert_eq!(d.capture_time_id, None);
    }

    #[test]
    fn a_wrong_sdp_is_refused_naming_the_line() {
        let e = StreamDescription::parse("v=0\nc=IN IP4 nowhere\n").unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        let e =
            StreamDescription::parse("v=0\nc=IN IP4 127.0.0.1\nm=audio 5 RTP/AVP 0\n").unwrap_err();
        assert!(e.to_string().contains("no m=video"), "{e}");
        let text = ours().write().replace("H264/90000", "H264/8000");
        let e = StreamDescription::parse(&text).unwrap_err();
        assert!(e.to_string().contains("90000"), "{e}");
        let text = ours()
            .write()
            .replace("packetization-mode=1", "packetization-mode=2");
        assert!(
            StreamDescription::parse(&text)
                .unwrap_err()
                .to_string()
                .contains("interleaved")
        );
        assert!(StreamDescription::parse("garbage").is_err());
    }
}
