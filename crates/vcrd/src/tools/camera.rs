//! `vcrd camera --sdp FILE`: receive a site camera's RTP H.264 stream as its SDP describes it
//! (an IP camera, a hardware encoder, or vcr's own; SRTP where the SDP gives its key), decode it, and say what arrived — frames,
//! size, bitrate, loss, whether each frame carries its capture time — and keep the last
//! picture as a PNG. What the engineer wiring a real camera to vcr runs first.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use video::codec::H264Decoder;
use video::sdp::StreamDescription;
use video::stream::RtpReceiver;

use crate::args::CameraArgs;

/// What the stream did while it was received.
#[derive(Debug, Default, serde::Serialize)]
struct StreamReport {
    frames_decoded: u64,
    width: u32,
    height: u32,
    /// Frames that carried the capture-time extension.
    stamped: u64,
    kbit_s: f64,
    seconds: f64,
    stats: video::stream::ReceiverStats,
    /// Packets or frames refused, in words (the first few).
    refused: Vec<String>,
}

impl StreamReport {
    /// Notes why a packet or frame was refused (the first few).
    fn refuse(&mut self, why: &dyn std::fmt::Display) {
        if self.refused.len() < 5 {
            self.refused.push(why.to_string());
        }
    }
}

pub fn run(a: &CameraArgs) -> anyhow::Result<String> {
    let text =
        std::fs::read_to_string(&a.sdp).with_context(|| format!("reading {}", a.sdp.display()))?;
    let d = StreamDescription::parse(&text).with_context(|| a.sdp.display().to_string())?;
    // Listen where the stream is sent: its port, on every interface for a unicast stream to
    // this host, or the group's address for multicast.
    let bind: SocketAddr = if d.address.is_multicast() {
        (d.address, d.port).into()
    } else {
        ([0, 0, 0, 0], d.port).into()
    };
    let socket = UdpSocket::bind(bind).with_context(|| format!("listening on {bind}"))?;
    socket.set_read_timeout(Some(Duration::from_millis(200)))?;
    let mut rx = RtpReceiver::new(d.payload_type);
    // An SRTP stream (its key in the SDP's a=crypto): each packet checked and opened first.
    let mut srtp = d
        .srtp
        .as_ref()
        .map(video::srtp::SrtpReceiver::new)
        .transpose()?;
    let mut dec = H264Decoder::new()?;
    let mut out = StreamReport::default();
    let mut last = None;
    let start = Instant::now();
    let limit = Duration::from_secs_f64(a.timeout_s);
    let mut buf = vec![0u8; 65_536];
    while out.frames_decoded < a.frames && start.elapsed() < limit {
        let n = match socket.recv(&mut buf) {
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(e) => return Err(e).context("receiving the stream"),
        };
        let opened = match srtp.as_mut().map(|s| s.unprotect(&buf[..n])) {
            Some(Ok(plain)) => plain,
            Some(Err(e)) => {
                out.refuse(&e);
                continue;
            }
            None => buf[..n].to_vec(),
        };
        let frame = match rx.push(&opened) {
            Ok(Some(f)) => f,
            Ok(None) => continue,
            Err(e) => {
                out.refuse(&e);
                continue;
            }
        };
        out.stamped += u64::from(frame.capture_us.is_some());
        match dec.decode(&frame.annexb) {
            Ok(Some(pic)) => {
                out.frames_decoded += 1;
                (out.width, out.height) = (pic.width, pic.height);
                last = Some(pic);
            }
            Ok(None) => {}
            Err(e) => out.refuse(&e),
        }
    }
    out.seconds = start.elapsed().as_secs_f64();
    out.stats = rx.stats;
    out.kbit_s = rx.stats.bytes as f64 * 8.0 / out.seconds.max(1e-3) / 1e3;
    if let (Some(path), Some(pic)) = (&a.png, &last) {
        let image = render::Image {
            width: pic.width,
            height: pic.height,
            rgba: pic
                .rgb
                .chunks_exact(3)
                .flat_map(|p| [p[0], p[1], p[2], 255])
                .collect(),
        };
        std::fs::write(path, image.to_png()?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if out.frames_decoded == 0 {
        anyhow::bail!(
            "no picture from {}:{} within {:.0} s ({} packets, {} refused{})",
            d.address,
            d.port,
            a.timeout_s,
            rx.stats.packets,
            rx.stats.refused,
            out.refused
                .first()
                .map_or(String::new(), |r| format!(": {r}"))
        );
    }
    Ok(serde_json::to_string_pretty(&out)?)
}
