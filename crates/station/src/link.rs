//! The `vcr-link` thread: the transport to the robot, opened from the configuration. Sends
//! what the control thread queued (and a heartbeat when nothing else went out), hands
//! telemetry back, records both as frames, and never stops on a send or receive error.

use std::io::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::error::Context as _;
use control::records::{RawFrame, Record, RecordSender};
use control::stats::Samples;
use transport::{LinkAddress, SlcanRole};
use wire::protocol::{Message, Telemetry};
use wire::{Clock as _, MonotonicClock, Transport};

use config::{Config, TransportKind};

/// A message the control thread queued for the robot.
#[derive(Debug)]
pub struct Queued {
    pub message: Message,
    /// When the operator input this command carries was made (for input-to-wire latency).
    pub input_us: Option<u64>,
}

pub fn open_link(c: &Config, clock: MonotonicClock) -> crate::Result<Box<dyn Transport>> {
    let l = &c.link;
    let address = match l.transport {
        TransportKind::Sim => {
            return Err(crate::StationError::refused(
                "the simulated robot's link is opened as the simulator starts",
            ));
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
        TransportKind::Zenoh => LinkAddress::Zenoh {
            settings: Box::new(l.zenoh.clone()),
            end: transport::ZenohEnd::Station,
        },
    };
    let key = (!l.key_file.is_empty())
        .then(|| config::read_key_file(std::path::Path::new(&l.key_file)))
        .transpose()?;
    let auth = key.as_ref().map(|k| (k, wire::auth::Direction::Uplink));
    Ok(transport::open(&address, clock, auth)?)
}

/// Rung by the control thread after it queues a command, so that the link thread sleeps on
/// the socket and the queue together instead of polling the queue. Ringing is one
/// non-blocking write: it never blocks the control thread.
#[derive(Debug)]
struct Doorbell {
    #[cfg(target_os = "linux")]
    fd: Option<nix::sys::eventfd::EventFd>,
}

impl Doorbell {
    fn new() -> Self {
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

    fn ring(&self) {
        #[cfg(target_os = "linux")]
        if let Some(fd) = &self.fd {
            let _ = fd.write(1);
        }
    }

    /// Waits until the doorbell rings, `link` has something to read, or `timeout` passes;
    /// `false` where there is nothing to wait on together (the caller then waits in its
    /// `recv`).
    #[cfg(target_os = "linux")]
    fn wait(&self, link: Option<std::os::fd::BorrowedFd<'_>>, timeout: Duration) -> bool {
        use nix::poll::{PollFd, PollFlags, ppoll};
        use std::os::fd::AsFd as _;
        let (Some(bell), Some(link)) = (&self.fd, link) else {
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
        // Reset the count when it rang; a ring during the drain that follows wakes the next
        // wait at once.
        if fds[0]
            .revents()
            .is_some_and(|r| r.contains(PollFlags::POLLIN))
        {
            let _ = bell.read();
        }
        true
    }

    #[cfg(not(target_os = "linux"))]
    fn wait<F>(&self, _link: Option<F>, _timeout: Duration) -> bool {
        false
    }
}

/// What the link thread and the control thread share: the link's state behind a lock that
/// the control thread only ever tries, and the doorbell.
pub struct LinkShared {
    link: Mutex<Link>,
    doorbell: Doorbell,
}

impl LinkShared {
    fn lock(&self) -> std::sync::MutexGuard<'_, Link> {
        self.link
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// The control thread's end of the link. Where the transport's sends never wait (UDP) and
/// the link thread is not busy with it, a command goes out from the control thread at once:
/// no wake-up of the link thread per command. Otherwise it waits in a bounded queue whose
/// every accepted command rings the link thread's doorbell, as does hanging up. Either way
/// the commands leave in the order they were given.
pub struct CommandQueue {
    tx: SyncSender<Queued>,
    shared: Arc<LinkShared>,
}

impl std::fmt::Debug for CommandQueue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CommandQueue").finish_non_exhaustive()
    }
}

impl CommandQueue {
    /// Sends a command without waiting; `false` when the queue is full or the link thread
    /// has gone (the command is dropped, and the caller counts it).
    pub fn try_send(&self, q: Queued) -> bool {
        if let Ok(mut link) = self.shared.link.try_lock()
            && link.direct
        {
            // Whatever was queued while the link thread held the lock goes first.
            let _ = link.send_queued();
            link.send(&q);
            return true;
        }
        let queued = self.tx.try_send(q).is_ok();
        if queued {
            self.shared.doorbell.ring();
        }
        queued
    }
}

impl Drop for CommandQueue {
    fn drop(&mut self) {
        // Wakes the link thread to see the hang-up now rather than at the next heartbeat.
        self.shared.doorbell.ring();
    }
}

/// Opens the link's device again after it failed (`None` for links that cannot fail so,
/// such as the built-in simulator's loopback socket).
pub type Reopen = Box<dyn FnMut() -> crate::Result<Box<dyn Transport>> + Send>;

/// How often a failed device is tried again.
const REOPEN_EVERY_US: u64 = 1_000_000;

/// What the link starts from, besides its transport.
pub struct Ends {
    pub reopen: Option<Reopen>,
    pub clock: MonotonicClock,
    pub telemetry: SyncSender<(u64, Telemetry)>,
    pub wire: Arc<Mutex<Samples>>,
    pub count: Arc<AtomicU64>,
    pub record: RecordSender,
    /// The commands sent and the link's counters, as of the last second (for the metrics).
    pub latest: LatestStats,
    /// What the robot says of the devices on its bus, for the status line.
    pub machine_faults: SharedMachineFaults,
    /// The machine's bus, to name its nodes.
    pub bus: kinematics::BusDescription,
    /// The site video's overlay measurement, which finds the machine's pose at each
    /// picture's instant in the telemetry (a full queue drops the sample).
    pub video: Option<SyncSender<Telemetry>>,
    /// Where the machine's clock is the station's (the simulated one in process): each
    /// telemetry's arrival and its one-way delay, read directly.
    pub telemetry_delays: Option<TelemetryDelays>,
}

/// Each telemetry's arrival (µs) and one-way delay (µs), the first hour's at 100 Hz.
#[derive(Clone, Debug, Default)]
pub struct TelemetryDelays(Arc<Mutex<Vec<(u64, u32)>>>);

const TELEMETRY_DELAYS_KEPT: usize = 360_000;

impl TelemetryDelays {
    fn push(&self, arrived_us: u64, sampled_us: u64) {
        if let Ok(mut d) = self.0.lock()
            && d.len() < TELEMETRY_DELAYS_KEPT
        {
            let delay = u32::try_from(arrived_us.saturating_sub(sampled_us)).unwrap_or(u32::MAX);
            d.push((arrived_us, delay));
        }
    }

    /// What was kept.
    pub fn taken(&self) -> Vec<(u64, u32)> {
        self.0.lock().map(|d| d.clone()).unwrap_or_default()
    }
}

/// The machine's faults as the link thread last heard them.
pub type SharedMachineFaults = Arc<Mutex<control::machine_faults::MachineFaults>>;

/// The link's counters as the link thread last took them: commands sent, and the rest.
pub type LatestStats = Arc<Mutex<(u64, wire::LinkStats)>>;

/// The link's state between wake-ups.
struct Link {
    transport: Box<dyn Transport>,
    /// Whether the control thread may send on `transport` itself.
    direct: bool,
    commands: Receiver<Queued>,
    reopen: Option<Reopen>,
    /// Since when the device has been failing, and when to try it again.
    broken: Option<u64>,
    next_reopen_us: u64,
    reopens: u64,
    write_errors: u64,
    reported_timeout: bool,
    /// Reports for stderr, printed by the link thread after it lets go of the link: a failed
    /// send may happen on the control thread, which never writes to a stream.
    notes: Vec<String>,
    clock: MonotonicClock,
    telemetry: SyncSender<(u64, Telemetry)>,
    wire: Arc<Mutex<Samples>>,
    count: Arc<AtomicU64>,
    record: RecordSender,
    latest: LatestStats,
    machine_faults: SharedMachineFaults,
    bus: kinematics::BusDescription,
    video: Option<SyncSender<Telemetry>>,
    telemetry_delays: Option<TelemetryDelays>,
    sent: u64,
    reported: bool,
    last_send_us: Option<u64>,
    heartbeat_seq: u32,
    /// What the far end last said of this station's standing, as noted.
    standing: Option<String>,
}

/// What one look at the link found.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Received {
    Message,
    Nothing,
    /// The device failed: the link thread waits a little before it looks again.
    Failed,
}

/// The protocol's heartbeat interval: something goes out at least this often.
const HEARTBEAT_US: u64 = 100_000;

/// The link for `transport`: the control thread's end (of `capacity` queued commands) and
/// what [`link_loop`] runs on.
pub fn link(
    transport: Box<dyn Transport>,
    ends: Ends,
    capacity: usize,
) -> (CommandQueue, Arc<LinkShared>) {
    let (tx, commands) = std::sync::mpsc::sync_channel(capacity);
    let Ends {
        reopen,
        clock,
        telemetry,
        wire,
        count,
        record,
        latest,
        machine_faults,
        bus,
        video,
        telemetry_delays,
    } = ends;
    let link = Link {
        direct: transport.sends_without_waiting(),
        transport,
        commands,
        reopen,
        broken: None,
        next_reopen_us: 0,
        reopens: 0,
        write_errors: 0,
        reported_timeout: false,
        notes: Vec::new(),
        clock,
        telemetry,
        wire,
        count,
        record,
        latest,
        machine_faults,
        bus,
        video,
        telemetry_delays,
        sent: 0,
        reported: false,
        last_send_us: None,
        heartbeat_seq: 0,
        standing: None,
    };
    let shared = Arc::new(LinkShared {
        link: Mutex::new(link),
        doorbell: Doorbell::new(),
    });
    (
        CommandQueue {
            tx,
            shared: shared.clone(),
        },
        shared,
    )
}

impl Link {
    /// Counts a failure and notes its first occurrence for stderr; writes nothing itself.
    fn report(&mut self, e: &wire::LinkError) {
        if e.is_timeout() {
            // A peer that does not read: the frame is dropped and counted, the device is fine.
            self.write_errors += 1;
            if !self.reported_timeout {
                self.notes.push(format!(
                    "warning: link: {e}: the robot is not reading; frames are dropped and counted"
                ));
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
            self.notes.push(format!("error: link: {e}{again}"));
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
            self.direct = t.sends_without_waiting();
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

    /// Takes one message off the link within `timeout`.
    fn receive(&mut self, timeout: Duration) -> Received {
        match self.transport.recv(timeout) {
            Ok(Some(Message::MachineFault(f))) => {
                let now = self.clock.now_us();
                let news = self
                    .machine_faults
                    .lock()
                    .is_ok_and(|mut m| m.on_fault(f, now));
                if news {
                    self.notes.push(format!(
                        "warning: the machine: {}",
                        control::machine_faults::fault_words(&f, &self.bus)
                    ));
                }
                Received::Message
            }
            Ok(Some(m)) => {
                if let Message::Telemetry(t) = m {
                    self.count.fetch_add(1, Ordering::Relaxed);
                    let now = self.clock.now_us();
                    let _ = self.telemetry.try_send((now, t));
                    if let Some(d) = &self.telemetry_delays {
                        d.push(now, t.robot_time_us);
                    }
                    if let Some(v) = &self.video {
                        let _ = v.try_send(t);
                    }
                    if self.record.is_enabled() {
                        self.record.send(Record::Telemetry {
                            t_us: now,
                            telemetry: t,
                            frame: RawFrame::of(&m),
                        });
                    }
                }
                Received::Message
            }
            Ok(None) => Received::Nothing,
            Err(e) => {
                self.report(&e);
                Received::Failed
            }
        }
    }

    /// Notes a change in what the far end says of this station's standing (a fleet
    /// machine's lease granted, refused, lost).
    fn note_standing(&mut self) {
        let standing = self.transport.standing();
        if standing.is_some() && standing != self.standing {
            self.notes
                .push(format!("link: {}", standing.as_deref().unwrap_or_default()));
            self.standing = standing;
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
        if let Ok(mut l) = self.latest.lock() {
            *l = (self.sent, stats);
        }
        stats
    }

    /// Sends everything queued, in order; `false` once the control thread has hung up.
    fn send_queued(&mut self) -> bool {
        loop {
            match self.commands.try_recv() {
                Ok(q) => self.send(&q),
                Err(TryRecvError::Empty) => return true,
                Err(TryRecvError::Disconnected) => return false,
            }
        }
    }

    /// How long the link thread may sleep: until the next heartbeat is due.
    fn sleep_for(&self) -> Duration {
        let until_heartbeat = self.last_send_us.map_or(0, |t| {
            (t + HEARTBEAT_US).saturating_sub(self.clock.now_us())
        });
        Duration::from_micros(until_heartbeat.clamp(100, HEARTBEAT_US))
    }

    /// A copy of the transport's readiness descriptor, to wait on without holding the lock.
    #[cfg(unix)]
    fn readiness(&self) -> Option<std::os::fd::OwnedFd> {
        self.transport
            .readiness_fd()
            .and_then(|fd| fd.try_clone_to_owned().ok())
    }
}

fn print_notes(notes: Vec<String>) {
    for note in notes {
        crate::log_line(&note);
    }
}

/// Runs until the control thread has finished (its hold commands included) and hung up;
/// returns the commands sent and the link's counters. It holds the link's lock only while it
/// works, never while it sleeps, so that the control thread's direct sends find it free.
pub fn link_loop(shared: &LinkShared) -> (u64, wire::LinkStats) {
    let clock = shared.lock().clock;
    let mut next_stats_us = clock.now_us() + 1_000_000;
    let mut readiness = shared.lock().readiness();
    let mut reopens = 0;
    loop {
        let timeout = {
            let mut link = shared.lock();
            link.try_reopen();
            if link.reopens != reopens {
                // A new device: wait on its descriptor from now on.
                reopens = link.reopens;
                readiness = link.readiness();
            }
            link.heartbeat();
            if !link.send_queued() {
                print_notes(std::mem::take(&mut link.notes));
                return (link.sent, link.record_stats());
            }
            if clock.now_us() >= next_stats_us {
                next_stats_us += 1_000_000;
                link.record_stats();
                link.note_standing();
            }
            link.sleep_for()
        };
        // Sleep until a command is queued, something arrives, or the next heartbeat is due;
        // then take everything that arrived.
        #[cfg(unix)]
        let ready = {
            use std::os::fd::AsFd as _;
            shared
                .doorbell
                .wait(readiness.as_ref().map(|fd| fd.as_fd()), timeout)
        };
        #[cfg(not(unix))]
        let ready = shared.doorbell.wait(None, timeout);
        let (last, notes) = {
            let mut link = shared.lock();
            let last = if ready {
                let mut r = Received::Message;
                while r == Received::Message {
                    r = link.receive(Duration::ZERO);
                }
                r
            } else {
                // Nothing to wait on together: the transport waits, and the queue is looked at
                // every millisecond.
                link.receive(Duration::from_millis(1))
            };
            (last, std::mem::take(&mut link.notes))
        };
        // Both without the lock, so that the control thread's sends go on meanwhile.
        print_notes(notes);
        if last == Received::Failed {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::protocol::Heartbeat;

    /// A transport that keeps what it was given, and says whether its sends may wait.
    struct Kept {
        sent: Arc<Mutex<Vec<u32>>>,
        without_waiting: bool,
        /// Every send fails as an unplugged device's would.
        unplugged: bool,
    }

    impl Transport for Kept {
        fn send(&mut self, msg: &Message) -> Result<(), wire::LinkError> {
            if self.unplugged {
                return Err(wire::LinkError::Io {
                    device: "kept".into(),
                    source: std::io::ErrorKind::BrokenPipe.into(),
                });
            }
            if let Message::Heartbeat(h) = msg
                && h.time_us == 0
            {
                self.sent.lock().unwrap().push(h.seq);
            }
            Ok(())
        }
        fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, wire::LinkError> {
            std::thread::sleep(timeout);
            Ok(None)
        }
        fn stats(&self) -> wire::LinkStats {
            wire::LinkStats::default()
        }
        fn sends_without_waiting(&self) -> bool {
            self.without_waiting
        }
    }

    /// A message the test can tell apart from the link's own heartbeats (which carry a time).
    fn numbered(seq: u32) -> Queued {
        Queued {
            message: Message::Heartbeat(Heartbeat { seq, time_us: 0 }),
            input_us: None,
        }
    }

    fn link_over(without_waiting: bool) -> (CommandQueue, Arc<LinkShared>, Arc<Mutex<Vec<u32>>>) {
        link_to(Kept {
            sent: Arc::new(Mutex::new(Vec::new())),
            without_waiting,
            unplugged: false,
        })
    }

    fn link_to(kept: Kept) -> (CommandQueue, Arc<LinkShared>, Arc<Mutex<Vec<u32>>>) {
        let sent = kept.sent.clone();
        let (telemetry, _) = std::sync::mpsc::sync_channel(1);
        let (queue, shared) = link(
            Box::new(kept),
            Ends {
                reopen: None,
                clock: MonotonicClock::new(),
                telemetry,
                wire: Arc::new(Mutex::new(Samples::new(16))),
                count: Arc::new(AtomicU64::new(0)),
                record: RecordSender::disabled(),
                latest: LatestStats::default(),
                machine_faults: SharedMachineFaults::default(),
                bus: kinematics::BusDescription::default(),
                video: None,
                telemetry_delays: None,
            },
            8,
        );
        (queue, shared, sent)
    }

    #[test]
    fn where_sends_never_wait_a_command_leaves_from_the_caller_at_once() {
        // No link thread runs: only the caller can have sent it.
        let (queue, _shared, sent) = link_over(true);
        assert!(queue.try_send(numbered(1)));
        assert_eq!(*sent.lock().unwrap(), [1]);
    }

    #[test]
    fn where_a_send_may_wait_the_command_waits_for_the_link_thread() {
        let (queue, shared, sent) = link_over(false);
        assert!(queue.try_send(numbered(1)));
        assert!(
            sent.lock().unwrap().is_empty(),
            "the control thread sent it itself"
        );
        let thread = std::thread::spawn(move || link_loop(&shared));
        drop(queue);
        let (count, _) = thread.join().unwrap();
        assert_eq!(count, 1);
        assert_eq!(*sent.lock().unwrap(), [1]);
    }

    #[test]
    fn commands_queued_while_the_link_thread_is_busy_leave_before_the_next() {
        let (queue, shared, sent) = link_over(true);
        {
            // The link thread at work: the caller cannot take the link and queues instead.
            let _busy = shared.lock();
            assert!(queue.try_send(numbered(1)));
            assert!(queue.try_send(numbered(2)));
        }
        assert!(sent.lock().unwrap().is_empty());
        assert!(queue.try_send(numbered(3)));
        assert_eq!(*sent.lock().unwrap(), [1, 2, 3]);
    }

    #[test]
    fn a_failed_send_on_the_control_thread_is_left_for_the_link_thread_to_report() {
        let (queue, shared, _) = link_to(Kept {
            sent: Arc::new(Mutex::new(Vec::new())),
            without_waiting: true,
            unplugged: true,
        });
        assert!(queue.try_send(numbered(1)));
        assert!(queue.try_send(numbered(2)));
        // Noted once, not written: the link thread prints it once it lets go of the link.
        let notes = shared.lock().notes.clone();
        assert_eq!(notes.len(), 1, "{notes:?}");
        assert!(notes[0].starts_with("error: link: kept:"), "{notes:?}");
    }
}
