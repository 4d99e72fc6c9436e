//! The `vcr-link` thread: the transport to the robot, opened from the configuration. Sends
//! what the control thread queued (and a heartbeat when nothing else went out), hands
//! telemetry back, records both as frames, and never stops on a send or receive error.

use std::io::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context as _;
use control::records::{RawFrame, Record, RecordSender};
use control::stats::Samples;
use transport::{LinkAddress, SlcanRole};
use wire::protocol::{Message, Telemetry};
use wire::{Clock as _, MonotonicClock, Transport};

use crate::config::{Config, TransportKind};

/// A message the control thread queued for the robot.
#[derive(Debug)]
pub struct Queued {
    pub message: Message,
    /// When the operator input this command carries was made (for input-to-wire latency).
    pub input_us: Option<u64>,
}

pub fn open_link(c: &Config, clock: MonotonicClock) -> anyhow::Result<Box<dyn Transport>> {
    let l = &c.link;
    let address = match l.transport {
        TransportKind::Sim => {
            anyhow::bail!("the simulated robot's link is opened as the simulator starts")
        }
        TransportKind::Serial => LinkAddress::Serial {
            path: l.device.clone(),
            baud: l.baud,
        },
        TransportKind::Slcan => LinkAddress::Slcan {
            path: l.device.clone(),
            baud: l.baud,
            role: SlcanRole::Host {
                bitrate_code: l.slcan_bitrate_code,
            },
            node: l.node,
        },
        TransportKind::Udp => LinkAddress::Udp {
            bind: l.local_udp.clone(),
            peer: Some(
                l.device
                    .parse()
                    .with_context(|| format!("link.device `{}` is not an address", l.device))?,
            ),
        },
        TransportKind::Can => LinkAddress::Can {
            iface: l.device.clone(),
            node: l.node,
        },
    };
    let key = (!l.key_file.is_empty())
        .then(|| crate::config::read_key_file(std::path::Path::new(&l.key_file)))
        .transpose()?;
    let auth = key.as_ref().map(|k| (k, wire::auth::Direction::Uplink));
    Ok(transport::open(&address, clock, auth)?)
}

/// Rung by the control thread after it queues a command, so that the link thread sleeps on
/// the socket and the queue together instead of polling the queue. Ringing is one
/// non-blocking write: it never blocks the control thread.
#[derive(Debug)]
pub struct Doorbell {
    #[cfg(target_os = "linux")]
    fd: Option<nix::sys::eventfd::EventFd>,
}

impl Doorbell {
    pub fn new() -> Self {
        Self {
            #[cfg(target_os = "linux")]
            fd: nix::sys::eventfd::EventFd::from_value_and_flags(
                0,
                nix::sys::eventfd::EfdFlags::EFD_NONBLOCK
                    | nix::sys::eventfd::EfdFlags::EFD_CLOEXEC,
            )
            .ok(),
        }
    }

    pub fn ring(&self) {
        #[cfg(target_os = "linux")]
        if let Some(fd) = &self.fd {
            let _ = fd.write(1);
        }
    }

    /// Waits until the doorbell rings, `transport` has something to read, or `timeout`
    /// passes; `false` where the transport offers nothing to wait on (the caller then waits
    /// in its `recv`).
    #[cfg(target_os = "linux")]
    fn wait(&self, transport: &dyn Transport, timeout: Duration) -> bool {
        use nix::poll::{PollFd, PollFlags, ppoll};
        use std::os::fd::AsFd as _;
        let (Some(bell), Some(link)) = (&self.fd, transport.readiness_fd()) else {
            return false;
        };
        let mut fds = [
            PollFd::new(bell.as_fd(), PollFlags::POLLIN),
            PollFd::new(link, PollFlags::POLLIN),
        ];
        let _ = ppoll(
            &mut fds,
            Some(nix::sys::time::TimeSpec::from_duration(timeout)),
            None,
        );
        // Reset the count; a ring during the drain below wakes the next wait at once.
        let _ = bell.read();
        true
    }

    #[cfg(not(target_os = "linux"))]
    fn wait(&self, _transport: &dyn Transport, _timeout: Duration) -> bool {
        false
    }
}

/// The control thread's end of the command queue: a bounded queue whose every accepted
/// command rings the link thread's doorbell, as does hanging up.
#[derive(Debug)]
pub struct CommandQueue {
    tx: SyncSender<Queued>,
    doorbell: Arc<Doorbell>,
}

impl CommandQueue {
    /// The queue of `capacity` commands and the link thread's end.
    pub fn new(capacity: usize, doorbell: Arc<Doorbell>) -> (Self, Receiver<Queued>) {
        let (tx, rx) = std::sync::mpsc::sync_channel(capacity);
        (Self { tx, doorbell }, rx)
    }

    /// Queues a command without waiting; `false` when the queue is full or the link thread
    /// has gone (the command is dropped, and the caller counts it).
    pub fn try_send(&self, q: Queued) -> bool {
        let queued = self.tx.try_send(q).is_ok();
        if queued {
            self.doorbell.ring();
        }
        queued
    }
}

impl Drop for CommandQueue {
    fn drop(&mut self) {
        // Wakes the link thread to see the hang-up now rather than at the next heartbeat.
        self.doorbell.ring();
    }
}

impl Default for Doorbell {
    fn default() -> Self {
        Self::new()
    }
}

/// Opens the link's device again after it failed (`None` for links that cannot fail so,
/// such as the built-in simulator's loopback socket).
pub type Reopen = Box<dyn FnMut() -> anyhow::Result<Box<dyn Transport>> + Send>;

/// How often a failed device is tried again.
const REOPEN_EVERY_US: u64 = 1_000_000;

/// The link thread's state between wake-ups.
struct Link<'a> {
    transport: Box<dyn Transport>,
    reopen: Option<Reopen>,
    /// Since when the device has been failing, and when to try it again.
    broken: Option<u64>,
    next_reopen_us: u64,
    reopens: u64,
    write_errors: u64,
    reported_timeout: bool,
    clock: MonotonicClock,
    telemetry: SyncSender<(u64, Telemetry)>,
    wire: Arc<Mutex<Samples>>,
    count: Arc<AtomicU64>,
    record: &'a RecordSender,
    sent: u64,
    reported: bool,
    last_send_us: Option<u64>,
    heartbeat_seq: u32,
}

/// The protocol's heartbeat interval: something goes out at least this often.
const HEARTBEAT_US: u64 = 100_000;

impl Link<'_> {
    fn report(&mut self, e: &wire::LinkError) {
        if e.is_timeout() {
            // A peer that does not read: the frame is dropped and counted, the device is fine.
            self.write_errors += 1;
            if !self.reported_timeout {
                let _ = writeln!(
                    std::io::stderr().lock(),
                    "warning: link: {e}: the robot is not reading; frames are dropped and counted"
                );
                self.reported_timeout = true;
            }
            return;
        }
        // Reported once; the control loop's link watchdog stops the machine.
        if !self.reported {
            let again = if self.reopen.is_some() {
                "; opening it again every second"
            } else {
                ""
            };
            let _ = writeln!(std::io::stderr().lock(), "error: link: {e}{again}");
            self.reported = true;
        }
        let now = self.clock.now_us();
        if self.reopen.is_some() && self.broken.is_none() {
            self.broken = Some(now);
            self.next_reopen_us = now + REOPEN_EVERY_US;
        }
    }

    /// Opens a failed device again when it is time to try; reports once it is back.
    fn try_reopen(&mut self) {
        let now = self.clock.now_us();
        let (Some(since), Some(reopen)) = (self.broken, self.reopen.as_mut()) else {
            return;
        };
        if now < self.next_reopen_us {
            return;
        }
        self.next_reopen_us = now + REOPEN_EVERY_US;
        if let Ok(t) = reopen() {
            self.transport = t;
            self.broken = None;
            self.reported = false;
            self.reopens += 1;
            let _ = writeln!(
                std::io::stderr().lock(),
                "link: device open again after {:.1} s; motion resumes after the deadman is pressed again",
                (now - since) as f64 * 1e-6
            );
        }
    }

    /// A heartbeat when nothing else went out for 100 ms (the protocol's rule): it also tells
    /// a UDP robot where to send its telemetry.
    fn heartbeat(&mut self) {
        let now = self.clock.now_us();
        if self
            .last_send_us
            .is_none_or(|t| now.saturating_sub(t) >= HEARTBEAT_US)
        {
            self.heartbeat_seq = self.heartbeat_seq.wrapping_add(1);
            let hb = Message::Heartbeat(wire::protocol::Heartbeat {
                seq: self.heartbeat_seq,
                time_us: now,
            });
            if self.transport.send(&hb).is_ok() {
                self.last_send_us = Some(now);
            }
        }
    }

    fn send(&mut self, q: &Queued) {
        match self.transport.send(&q.message) {
            Ok(()) => {
                self.sent += 1;
                let now = self.clock.now_us();
                self.last_send_us = Some(now);
                if let Message::Command(command) = q.message
                    && self.record.is_enabled()
                {
                    self.record.send(Record::Command {
                        t_us: now,
                        command,
                        frame: RawFrame::of(&q.message),
                    });
                }
                if let (Some(t), Ok(mut w)) = (q.input_us, self.wire.try_lock()) {
                    w.push((now.saturating_sub(t)) as f64);
                }
            }
            Err(e) => self.report(&e),
        }
    }

    /// Takes one message off the link within `timeout`; whether one came.
    fn receive(&mut self, timeout: Duration) -> bool {
        match self.transport.recv(timeout) {
            Ok(Some(m)) => {
                if let Message::Telemetry(t) = m {
                    self.count.fetch_add(1, Ordering::Relaxed);
                    let now = self.clock.now_us();
                    let _ = self.telemetry.try_send((now, t));
                    if self.record.is_enabled() {
                        self.record.send(Record::Telemetry {
                            t_us: now,
                            telemetry: t,
                            frame: RawFrame::of(&m),
                        });
                    }
                }
                true
            }
            Ok(None) => false,
            Err(e) => {
                self.report(&e);
                std::thread::sleep(Duration::from_millis(10));
                false
            }
        }
    }

    fn record_stats(&self) -> wire::LinkStats {
        let stats = wire::LinkStats {
            reopens: self.reopens,
            write_errors: self.write_errors,
            ..self.transport.stats()
        };
        self.record.send(Record::Link {
            t_us: self.clock.now_us(),
            stats,
        });
        stats
    }
}

/// Runs until the control thread has finished (its hold commands included) and hung up;
/// returns the commands sent and the link's counters.
#[allow(clippy::too_many_arguments)]
pub fn link_loop(
    transport: Box<dyn Transport>,
    reopen: Option<Reopen>,
    clock: MonotonicClock,
    commands: Receiver<Queued>,
    doorbell: &Doorbell,
    telemetry: SyncSender<(u64, Telemetry)>,
    wire: Arc<Mutex<Samples>>,
    count: Arc<AtomicU64>,
    record: &RecordSender,
) -> (u64, wire::LinkStats) {
    let mut link = Link {
        transport,
        reopen,
        broken: None,
        next_reopen_us: 0,
        reopens: 0,
        write_errors: 0,
        reported_timeout: false,
        clock,
        telemetry,
        wire,
        count,
        record,
        sent: 0,
        reported: false,
        last_send_us: None,
        heartbeat_seq: 0,
    };
    let mut next_stats_us = clock.now_us() + 1_000_000;
    loop {
        link.try_reopen();
        link.heartbeat();
        loop {
            match commands.try_recv() {
                Ok(q) => link.send(&q),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => return (link.sent, link.record_stats()),
            }
        }
        if clock.now_us() >= next_stats_us {
            next_stats_us += 1_000_000;
            link.record_stats();
        }
        // Sleep until a command is queued, something arrives, or the next heartbeat is due;
        // then take everything that arrived.
        let until_heartbeat = link
            .last_send_us
            .map_or(0, |t| (t + HEARTBEAT_US).saturating_sub(clock.now_us()));
        let timeout = Duration::from_micros(until_heartbeat.clamp(100, HEARTBEAT_US));
        if doorbell.wait(&*link.transport, timeout) {
            while link.receive(Duration::ZERO) {}
        } else {
            // Nothing to wait on together: the transport waits, and the queue is looked at
            // every millisecond.
            link.receive(Duration::from_millis(1));
        }
    }
}
