//! The feedback thread: the operator side's requests for a key frame (RTCP picture loss
//! indications, RFC 4585) come back on the cameras' socket, wait in the link's delay line as
//! everything sent to the robot does, and then ask the capture thread for a key frame of that
//! camera, so that a lost picture is replaced within a round trip instead of at the next
//! periodic key frame; its NACKs (RFC 4585) cross the same way to the send thread, which
//! sends the packets they name again.

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use video::stream::parse_picture_loss_indication;
use wire::auth::{Direction, Opener, open_datagram};
use wire::conditioner::DelayLine;
use wire::{Clock as _, MonotonicClock};

use crate::send::NackRequest;
use crate::{CameraError, CameraOptions, CameraStats};

/// What the operator side's feedback asks, once it has crossed the link.
#[derive(Clone, Debug)]
enum FeedbackMessage {
    /// A key frame of camera k.
    KeyFrame(usize),
    /// The arrivals a transport-wide report gives, for rate control.
    Arrivals(Vec<(u16, Option<i64>)>),
    /// Camera k's packets of these sequence numbers, again.
    Nack(usize, Vec<u16>),
}

pub(crate) struct KeyRequests {
    socket: UdpSocket,
    opener: Option<Opener>,
    ssrcs: Vec<u32>,
    line: DelayLine<FeedbackMessage>,
    rate: Option<crate::rate::SharedRate>,
    /// The clock the delay line's times are on (the radio's, where there is one).
    clock: MonotonicClock,
    force_key: Arc<Vec<AtomicBool>>,
    /// Where NACKs go once they have crossed: the send thread, which keeps what it sent.
    nacks: SyncSender<NackRequest>,
}

impl KeyRequests {
    pub(crate) fn new(
        o: &CameraOptions,
        socket: UdpSocket,
        (ssrcs, force_key, rate, nacks): (
            Vec<u32>,
            Arc<Vec<AtomicBool>>,
            Option<crate::rate::SharedRate>,
            SyncSender<NackRequest>,
        ),
    ) -> Result<Self, CameraError> {
        let opener = o
            .key
            .as_ref()
            .map(|k| Opener::new(k, Direction::VideoFeedback))
            .transpose()?;
        Ok(Self {
            socket,
            opener,
            ssrcs,
            line: crate::send::machine_line(
                (o.impairment, o.seed ^ 0xfeed_bacc, 256),
                o.radio.as_ref(),
                crate::send::Toward::Machine,
            ),
            clock: crate::send::machine_clock(o.radio.as_ref()),
            force_key,
            rate,
            nacks,
        })
    }

    pub(crate) fn run(mut self, stop: &AtomicBool, stats: &Mutex<Vec<CameraStats>>) {
        let clock = self.clock;
        let now_us = || clock.now_us();
        let mut buf = [0u8; 1500];
        while !stop.load(Ordering::SeqCst) {
            let now = now_us();
            while let Some(f) = self.line.pop_due(now) {
                match f {
                    FeedbackMessage::KeyFrame(k) => self.force_key[k].store(true, Ordering::SeqCst),
                    FeedbackMessage::Arrivals(a) => {
                        if let Some(r) = &self.rate {
                            r.on_report(now, &a);
                        }
                    }
                    // A full queue drops it: the receiver asks again.
                    FeedbackMessage::Nack(k, seqs) => drop(self.nacks.try_send((k, seqs))),
                }
            }
            let wait = self
                .line
                .next_due_us()
                .map_or(100_000, |t| t.saturating_sub(now).clamp(1_000, 100_000));
            let _ = self
                .socket
                .set_read_timeout(Some(Duration::from_micros(wait)));
            let Ok(n) = self.socket.recv(&mut buf) else {
                continue;
            };
            let plain = match &mut self.opener {
                Some(o) => match open_datagram(o, &buf[..n]) {
                    Ok(p) => p,
                    // Forged, replayed or unsealed: not acted on.
                    Err(_) => continue,
                },
                None => buf[..n].to_vec(),
            };
            // `n` is what crossed, its seal included.
            let bytes = crate::on_air(n, 0);
            let camera = parse_picture_loss_indication(&plain)
                .and_then(|ssrc| self.ssrcs.iter().position(|s| *s == ssrc));
            // A standard receiver's compound packet may hold a key frame's request and NACKs.
            if let Some(k) = camera {
                if let Ok(mut all) = stats.lock() {
                    all[k].key_requests += 1;
                }
                self.line
                    .push_sized(now_us(), FeedbackMessage::KeyFrame(k), bytes);
            }
            if self.rate.is_some()
                && let Some(a) = video::transport_cc::arrivals(&plain)
            {
                self.line
                    .push_sized(now_us(), FeedbackMessage::Arrivals(a), bytes);
            }
            for (ssrc, seqs) in video::rtx::parse_nacks(&plain) {
                if let Some(k) = self.ssrcs.iter().position(|s| *s == ssrc) {
                    self.line
                        .push_sized(now_us(), FeedbackMessage::Nack(k, seqs), bytes);
                }
            }
        }
    }
}
