//! One end of a link behind one trait, its error and its counters: what every transport, real
//! or simulated, and the link conditioner implement; and the raw CAN bus a CANopen master or
//! node uses, behind one of its own.

use std::time::Duration;

use serde::Serialize;

use crate::can::AssemblerStats;
use crate::framing::DecoderStats;
use crate::protocol::Message;
use crate::slcan::SlcanStats;

impl LinkError {
    /// Whether this is a write or read that merely ran out of time (a slow or stalled peer),
    /// rather than a device that failed.
    pub fn is_timeout(&self) -> bool {
        matches!(self, Self::Io { source, .. }
            if matches!(source.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock))
    }
}

/// A link that failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("{device}: {source}")]
    Io {
        device: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{device}: cannot open: {why}")]
    Open { device: String, why: String },
}

/// Counters of a link, for the status line and the recording.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, schemars::JsonSchema)]
pub struct LinkStats {
    pub sent: u64,
    pub received: u64,
    /// Decoded but dropped because nobody took them in time.
    pub pending_dropped: u64,
    /// UDP datagrams from an address other than the peer's, fleet frames from a station
    /// the machine holds no key for, or lease words the station's key does not open, dropped
    /// unread.
    pub foreign: u64,
    /// Authenticated frames of a station that does not hold the machine's lease (a fleet
    /// link), refused.
    pub refused: u64,
    /// Times the device was opened again after it failed (an unplugged adapter back).
    pub reopens: u64,
    /// Frames that could not be written in time (a peer that does not read): dropped.
    pub write_errors: u64,
    pub framing: Option<DecoderStats>,
    pub slcan: Option<SlcanStats>,
    pub can: Option<AssemblerStats>,
    pub uplink: Option<ConditionerStats>,
    pub downlink: Option<ConditionerStats>,
}

/// What a link conditioner (`conditioner`) did to one direction's messages.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, schemars::JsonSchema)]
pub struct ConditionerStats {
    pub delivered: u64,
    pub lost: u64,
    pub duplicated: u64,
    /// Dropped because the delay line was full.
    pub overflowed: u64,
    /// Delay bursts begun.
    pub bursts: u64,
    /// Refused by the radio's full queue.
    pub radio_dropped: u64,
}

/// One end of the link to the robot (or, in the simulator, to the daemon).
pub trait Transport: Send {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError>;
    /// Waits up to `timeout` for the next message.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError>;
    fn stats(&self) -> LinkStats;
    /// A file descriptor that becomes readable when `recv` has something, for waiting on the
    /// link together with other events; `None` where there is none to offer.
    #[cfg(unix)]
    fn readiness_fd(&self) -> Option<std::os::fd::BorrowedFd<'_>> {
        None
    }
    /// Whether `send` returns at once whatever the peer does (a non-blocking socket), so that
    /// a thread that must never wait may call it itself; `false` where a send can wait on the
    /// device (a serial line's write timeout).
    fn sends_without_waiting(&self) -> bool {
        false
    }
    /// What the far end last said of this end's standing that its operator must see, in
    /// words (a fleet machine held by another station); `None` where it said nothing.
    fn standing(&mut self) -> Option<String> {
        None
    }
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        (**self).send(msg)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError> {
        (**self).recv(timeout)
    }
    fn stats(&self) -> LinkStats {
        (**self).stats()
    }
    #[cfg(unix)]
    fn readiness_fd(&self) -> Option<std::os::fd::BorrowedFd<'_>> {
        (**self).readiness_fd()
    }
    fn sends_without_waiting(&self) -> bool {
        (**self).sends_without_waiting()
    }
    fn standing(&mut self) -> Option<String> {
        (**self).standing()
    }
}

/// A raw CAN bus as a CANopen master or node uses it: frames out, frames in.
pub trait CanBus: Send {
    fn send(&mut self, f: &crate::can::CanFrame) -> Result<(), LinkError>;
    /// The next frame within `timeout`; `Ok(None)` when none came.
    fn recv(&mut self, timeout: Duration) -> Result<Option<crate::can::CanFrame>, LinkError>;
    fn stats(&self) -> LinkStats;
}
