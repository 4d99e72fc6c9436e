//! Transports behind one trait: serial (COBS frames), slcan over serial, SocketCAN, and UDP
//! (the serial frames, one per datagram); the raw CAN bus a CANopen master or node uses
//! (`CanBus`: slcan or SocketCAN); the GPIO enable output (`gpio`). Bounded buffers
//! throughout; a missing or unplugged device is an error that names it.

#[cfg(target_os = "linux")]
pub mod fleet_link;
pub mod gpio;

use std::collections::VecDeque;
use std::io::Write as _;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

pub use fleet_link::ZenohEnd;
use wire::auth::{Direction, Key, KeyError, LinkAuth};
use wire::can::{self, CanFrame};
use wire::clock::Clock;
use wire::framing::{Framing, MAX_ENCODED};
use wire::protocol::Message;
use wire::slcan;
pub use wire::{CanBus, LinkError, LinkStats, Transport};

/// How many decoded messages may wait to be taken before the oldest are dropped.
const PENDING_CAPACITY: usize = 64;

/// A read that found nothing before its timeout (not a failure).
fn nothing_yet(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

fn push_bounded<T>(pending: &mut VecDeque<T>, stats: &mut LinkStats, m: T) {
    if pending.len() >= PENDING_CAPACITY {
        pending.pop_front();
        stats.pending_dropped += 1;
    }
    pending.push_back(m);
}

/// Opens a serial port by path (a USB-serial adapter, a radio modem, a pseudo-terminal).
pub fn open_serial(path: &str, baud: u32) -> Result<Box<dyn serialport::SerialPort>, LinkError> {
    serialport::new(path, baud)
        .timeout(Duration::from_millis(10))
        .open()
        .map_err(|e| LinkError::Open {
            device: path.to_owned(),
            why: e.to_string(),
        })
}

/// Reads what is there within `timeout` into `buf`; `Ok(0)` on timeout.
fn read_some(
    port: &mut dyn serialport::SerialPort,
    device: &str,
    buf: &mut [u8],
    timeout: Duration,
) -> Result<usize, LinkError> {
    let io = |source| LinkError::Io {
        device: device.to_owned(),
        source,
    };
    port.set_timeout(timeout.max(Duration::from_micros(100)))
        .map_err(|e| io(std::io::Error::other(e.to_string())))?;
    match port.read(buf) {
        Ok(0) => Err(io(std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            "device closed (unplugged?)",
        ))),
        Ok(n) => Ok(n),
        // A signal (the SIGINT that stops the process) interrupts a read; nothing came.
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::TimedOut
                    | std::io::ErrorKind::WouldBlock
                    | std::io::ErrorKind::Interrupted
            ) =>
        {
            Ok(0)
        }
        Err(e) => Err(io(e)),
    }
}

/// Decoded messages (or frames) waiting to be taken, bounded.
struct Inbox<'a, T> {
    pending: &'a mut VecDeque<T>,
    stats: &'a mut LinkStats,
}

impl<T> Inbox<'_, T> {
    fn push(&mut self, m: T) {
        push_bounded(self.pending, self.stats, m);
    }
}

/// A serial port with its read buffer and the queue of what was decoded from it: what the
/// COBS and the slcan transports and the slcan bus share.
struct SerialLine<T> {
    device: String,
    port: Box<dyn serialport::SerialPort>,
    buf: [u8; 1024],
    pending: VecDeque<T>,
    stats: LinkStats,
}

impl<T> SerialLine<T> {
    fn new(device: &str, port: Box<dyn serialport::SerialPort>) -> Self {
        Self {
            device: device.to_owned(),
            port,
            buf: [0; 1024],
            pending: VecDeque::with_capacity(PENDING_CAPACITY),
            stats: LinkStats::default(),
        }
    }

    /// One CAN frame as an slcan line.
    fn write_frame(&mut self, f: &CanFrame) -> Result<(), LinkError> {
        let mut line = [0u8; slcan::MAX_LINE];
        let n = slcan::encode_frame(f, &mut line);
        self.write(&line[..n])
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.port.write_all(bytes).map_err(|source| LinkError::Io {
            device: self.device.clone(),
            source,
        })
    }

    /// The next decoded message within `timeout`. `decode` turns the bytes read into messages
    /// and may answer on the line (the slcan adapter's acknowledgements).
    fn recv(
        &mut self,
        timeout: Duration,
        mut decode: impl FnMut(&[u8], &mut Inbox<'_, T>, &mut dyn std::io::Write) -> std::io::Result<()>,
    ) -> Result<Option<T>, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(m) = self.pending.pop_front() {
                self.stats.received += 1;
                return Ok(Some(m));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let n = read_some(self.port.as_mut(), &self.device, &mut self.buf, left)?;
            let mut inbox = Inbox {
                pending: &mut self.pending,
                stats: &mut self.stats,
            };
            decode(&self.buf[..n], &mut inbox, &mut self.port).map_err(|source| LinkError::Io {
                device: self.device.clone(),
                source,
            })?;
            if n == 0 && Instant::now() >= deadline && self.pending.is_empty() {
                return Ok(None);
            }
        }
    }
}

/// COBS frames over a serial line.
pub struct SerialTransport {
    line: SerialLine<Message>,
    framing: Framing,
}

impl std::fmt::Debug for SerialTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialTransport")
            .field("device", &self.line.device)
            .finish()
    }
}

impl SerialTransport {
    /// Opens the port; with `auth`, frames are authenticated both ways (protocol version 2).
    pub fn open(path: &str, baud: u32, auth: Option<LinkAuth>) -> Result<Self, LinkError> {
        Ok(Self::from_port(path, open_serial(path, baud)?, auth))
    }

    pub fn from_port(
        device: &str,
        port: Box<dyn serialport::SerialPort>,
        auth: Option<LinkAuth>,
    ) -> Self {
        Self {
            line: SerialLine::new(device, port),
            framing: auth.map_or_else(Framing::plain, Framing::authenticated),
        }
    }

    /// Writes raw bytes (tests put garbage on the line with it).
    pub fn write_raw(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.line.write(bytes)
    }
}

impl Transport for SerialTransport {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        let mut out = [0u8; MAX_ENCODED];
        let n = self.framing.encode(msg, &mut out);
        self.line.write(&out[..n])?;
        self.line.stats.sent += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError> {
        let decoder = &mut self.framing.decoder;
        self.line.recv(timeout, |bytes, inbox, _| {
            decoder.feed(bytes, |m| inbox.push(m));
            Ok(())
        })
    }

    fn stats(&self) -> LinkStats {
        LinkStats {
            framing: Some(self.framing.decoder.stats()),
            ..self.line.stats
        }
    }
}

/// Which end of an slcan line this is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlcanRole {
    /// The computer driving a USB–CAN adapter: configures and opens it.
    Host { bitrate_code: u8 },
    /// The adapter (with the robot behind it, in the simulator): acknowledges commands.
    Adapter,
}

/// CAN frames over an slcan serial line.
pub struct SlcanTransport<C> {
    line: SerialLine<Message>,
    role: SlcanRole,
    decoder: slcan::SlcanDecoder,
    assembler: can::Assembler,
    node: u8,
    clock: C,
}

impl<C> std::fmt::Debug for SlcanTransport<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SlcanTransport")
            .field("device", &self.line.device)
            .finish()
    }
}

impl<C: Clock> SlcanTransport<C> {
    pub fn new(
        device: &str,
        port: Box<dyn serialport::SerialPort>,
        role: SlcanRole,
        node: u8,
        clock: C,
    ) -> Result<Self, LinkError> {
        let mut t = Self {
            line: SerialLine::new(device, port),
            role,
            decoder: slcan::SlcanDecoder::default(),
            assembler: can::Assembler::new(node),
            node,
            clock,
        };
        if let SlcanRole::Host { bitrate_code } = role {
            t.line.write(&slcan_host_setup(bitrate_code))?;
        }
        Ok(t)
    }

    fn send_frame(&mut self, f: &CanFrame) -> Result<(), LinkError> {
        self.line.write_frame(f)
    }
}

impl<C: Clock> Transport for SlcanTransport<C> {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        let frames = can::encode(msg, self.node);
        for f in frames.as_slice() {
            self.send_frame(f)?;
        }
        self.line.stats.sent += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError> {
        let Self {
            line,
            role,
            decoder,
            assembler,
            clock,
            ..
        } = self;
        line.recv(timeout, |bytes, inbox, port| {
            for &b in bytes {
                match decoder.push(b) {
                    Some(slcan::Event::Frame(f)) => {
                        if let Some(m) = assembler.push(&f, clock.now_us()) {
                            inbox.push(m);
                        }
                    }
                    Some(
                        slcan::Event::SetBitrate(_) | slcan::Event::Open | slcan::Event::Close,
                    ) if *role == SlcanRole::Adapter => {
                        port.write_all(b"\r")?;
                    }
                    _ => {}
                }
            }
            Ok(())
        })
    }

    fn stats(&self) -> LinkStats {
        LinkStats {
            slcan: Some(self.decoder.stats()),
            can: Some(self.assembler.stats()),
            ..self.line.stats
        }
    }
}

/// What a host writes to an slcan adapter to (re)start it: close, set the bitrate (`S0`..`S8`,
/// 10 kbit/s to 1 Mbit/s; `S6` is 500 kbit/s), open.
fn slcan_host_setup(bitrate_code: u8) -> [u8; 7] {
    [
        b'C',
        b'\r',
        b'S',
        b'0' + bitrate_code.min(8),
        b'\r',
        b'O',
        b'\r',
    ]
}

/// Raw CAN frames over an slcan serial line (a USB–CAN adapter): the bus a CANopen master
/// drives. Frames that arrive while none is taken wait in a bounded queue; the oldest go.
pub struct SlcanBus {
    line: SerialLine<CanFrame>,
    decoder: slcan::SlcanDecoder,
}

impl std::fmt::Debug for SlcanBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SlcanBus")
            .field("device", &self.line.device)
            .finish()
    }
}

impl SlcanBus {
    /// Opens the adapter at `path` and starts it at `bitrate_code` (6: 500 kbit/s).
    pub fn open(path: &str, baud: u32, bitrate_code: u8) -> Result<Self, LinkError> {
        Self::from_port(path, open_serial(path, baud)?, bitrate_code)
    }

    pub fn from_port(
        device: &str,
        port: Box<dyn serialport::SerialPort>,
        bitrate_code: u8,
    ) -> Result<Self, LinkError> {
        let mut bus = Self {
            line: SerialLine::new(device, port),
            decoder: slcan::SlcanDecoder::default(),
        };
        bus.line.write(&slcan_host_setup(bitrate_code))?;
        Ok(bus)
    }

    pub fn send(&mut self, f: &CanFrame) -> Result<(), LinkError> {
        self.line.write_frame(f)?;
        self.line.stats.sent += 1;
        Ok(())
    }

    /// The next frame within `timeout`; `Ok(None)` when none came.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, LinkError> {
        let decoder = &mut self.decoder;
        self.line.recv(timeout, |bytes, inbox, _| {
            for &b in bytes {
                if let Some(slcan::Event::Frame(f)) = decoder.push(b) {
                    inbox.push(f);
                }
            }
            Ok(())
        })
    }

    /// Frames sent and taken, and what the line's decoder refused.
    pub fn stats(&self) -> LinkStats {
        LinkStats {
            slcan: Some(self.decoder.stats()),
            ..self.line.stats
        }
    }
}

impl CanBus for SlcanBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), LinkError> {
        SlcanBus::send(self, f)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, LinkError> {
        SlcanBus::recv(self, timeout)
    }

    fn stats(&self) -> LinkStats {
        SlcanBus::stats(self)
    }
}

/// Where a raw CAN bus is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BusAddress {
    /// A USB–CAN adapter speaking slcan on a serial port, started at `bitrate_code` (6: 500
    /// kbit/s).
    Slcan {
        path: String,
        baud: u32,
        bitrate_code: u8,
    },
    /// A SocketCAN interface (Linux only), its bitrate set by `ip link`.
    SocketCan { iface: String },
}

/// slcan's code for a bitrate (`S0`..`S8`: 10 k to 1 M), if it has one.
pub fn slcan_bitrate_code(bitrate: u32) -> Option<u8> {
    const RATES: [u32; 9] = [
        10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
    ];
    RATES.iter().position(|r| *r == bitrate).map(|k| k as u8)
}

/// Opens the bus at `address`.
pub fn open_bus(address: &BusAddress) -> Result<Box<dyn CanBus>, LinkError> {
    match address {
        BusAddress::Slcan {
            path,
            baud,
            bitrate_code,
        } => Ok(Box::new(SlcanBus::open(path, *baud, *bitrate_code)?)),
        #[cfg(target_os = "linux")]
        BusAddress::SocketCan { iface } => Ok(Box::new(SocketCanBus::open(iface)?)),
        #[cfg(not(target_os = "linux"))]
        BusAddress::SocketCan { iface } => Err(LinkError::Open {
            device: iface.clone(),
            why: "SocketCAN is Linux only".into(),
        }),
    }
}

/// How long an unkeyed UDP end keeps its peer after the peer fell silent, before it answers
/// a new one (a restarted peer on another port).
pub const UDP_PEER_SILENCE: Duration = Duration::from_secs(1);

/// The serial frames over UDP, one per datagram. A side bound with a peer talks to that peer
/// only. A side bound without one answers, with a key, the last address whose frame it
/// authenticated; without a key, the first that spoke, until it has been silent for
/// [`UDP_PEER_SILENCE`]. Frames from any other address are dropped and counted as `foreign`.
#[derive(Debug)]
pub struct UdpTransport {
    socket: UdpSocket,
    peer: Option<SocketAddr>,
    peer_fixed: bool,
    /// When the peer's last valid frame arrived.
    peer_heard: Option<Instant>,
    framing: Framing,
    pending: VecDeque<Message>,
    stats: LinkStats,
}

impl UdpTransport {
    /// Binds `local`; sends to `peer` if given, else to the last sender (see the type's docs).
    /// With `auth`, frames are authenticated both ways (protocol version 2).
    pub fn bind(
        local: &str,
        peer: Option<SocketAddr>,
        auth: Option<LinkAuth>,
    ) -> Result<Self, LinkError> {
        let open = |e: std::io::Error| LinkError::Open {
            device: local.to_owned(),
            why: e.to_string(),
        };
        let socket = UdpSocket::bind(local).map_err(open)?;
        // Reads never block: `recv` waits for readiness itself, to the microsecond.
        socket.set_nonblocking(true).map_err(open)?;
        Ok(Self {
            socket,
            peer,
            peer_fixed: peer.is_some(),
            peer_heard: None,
            framing: auth.map_or_else(Framing::plain, Framing::authenticated),
            pending: VecDeque::with_capacity(PENDING_CAPACITY),
            stats: LinkStats::default(),
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    fn io(&self, source: std::io::Error) -> LinkError {
        LinkError::Io {
            device: self
                .socket
                .local_addr()
                .map(|a| a.to_string())
                .unwrap_or_else(|_| "udp".into()),
            source,
        }
    }

    /// Whether a datagram from `from` may be decoded at all: from the peer, or from anyone
    /// while this end may still take a new peer.
    fn admits(&self, from: SocketAddr) -> bool {
        match self.peer {
            None => true,
            Some(p) if p == from => true,
            Some(_) if self.peer_fixed => false,
            // A keyed end lets the tag decide; an unkeyed one moves only after silence.
            Some(_) => {
                self.framing.is_authenticated()
                    || self
                        .peer_heard
                        .is_none_or(|t| t.elapsed() >= UDP_PEER_SILENCE)
            }
        }
    }

    /// Decodes one datagram (normally one frame) into the pending queue; a valid frame makes
    /// its sender the peer where this end may move.
    fn take_datagram(&mut self, bytes: &[u8], from: SocketAddr) {
        if !self.admits(from) {
            self.stats.foreign += 1;
            return;
        }
        let mut valid = false;
        for frame in bytes.split(|&b| b == 0).filter(|f| !f.is_empty()) {
            if let Ok(m) = self.framing.decoder.decode(frame) {
                valid = true;
                push_bounded(&mut self.pending, &mut self.stats, m);
            }
        }
        if valid {
            if !self.peer_fixed {
                self.peer = Some(from);
            }
            self.peer_heard = Some(Instant::now());
        }
    }
}

impl Transport for UdpTransport {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        let Some(peer) = self.peer else {
            // Nobody has spoken to us yet: nothing to answer.
            return Ok(());
        };
        let mut out = [0u8; MAX_ENCODED];
        let n = self.framing.encode(msg, &mut out);
        self.socket
            .send_to(&out[..n], peer)
            .map_err(|e| self.io(e))?;
        self.stats.sent += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError> {
        // Non-blocking reads, waiting for readiness in between with a microsecond timeout: a
        // socket's receive timeout is rounded up to the kernel tick (4–10 ms), far too coarse
        // for the delay emulation, and sleeping in short steps burns CPU.
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; MAX_ENCODED + 16];
        loop {
            if let Some(m) = self.pending.pop_front() {
                self.stats.received += 1;
                return Ok(Some(m));
            }
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) => self.take_datagram(&buf[..n], from),
                Err(e) if nothing_yet(&e) => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Ok(None);
                    }
                    wait_readable(&self.socket, left).map_err(|e| self.io(e))?;
                }
                Err(e) => return Err(self.io(e)),
            }
        }
    }

    #[cfg(unix)]
    fn readiness_fd(&self) -> Option<std::os::fd::BorrowedFd<'_>> {
        use std::os::fd::AsFd as _;
        Some(self.socket.as_fd())
    }

    fn sends_without_waiting(&self) -> bool {
        // The socket is non-blocking: a full send buffer is an error, counted, never a wait.
        true
    }

    fn stats(&self) -> LinkStats {
        LinkStats {
            framing: Some(self.framing.decoder.stats()),
            ..self.stats
        }
    }
}

/// CAN frames over a SocketCAN interface (Linux).
#[cfg(target_os = "linux")]
pub struct SocketCanTransport<C> {
    bus: SocketCanBus,
    assembler: can::Assembler,
    node: u8,
    clock: C,
    stats: LinkStats,
}

#[cfg(target_os = "linux")]
impl<C> std::fmt::Debug for SocketCanTransport<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCanTransport")
            .field("iface", &self.bus.iface)
            .finish()
    }
}

#[cfg(target_os = "linux")]
impl<C: Clock> SocketCanTransport<C> {
    pub fn open(iface: &str, node: u8, clock: C) -> Result<Self, LinkError> {
        Ok(Self {
            bus: SocketCanBus::open(iface)?,
            assembler: can::Assembler::new(node),
            node,
            clock,
            stats: LinkStats::default(),
        })
    }
}

#[cfg(target_os = "linux")]
impl<C: Clock> Transport for SocketCanTransport<C> {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        for f in can::encode(msg, self.node).as_slice() {
            self.bus.send(f)?;
        }
        self.stats.sent += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Some(f) = self.bus.recv(left)? else {
                return Ok(None);
            };
            if let Some(m) = self.assembler.push(&f, self.clock.now_us()) {
                self.stats.received += 1;
                return Ok(Some(m));
            }
        }
    }

    fn stats(&self) -> LinkStats {
        LinkStats {
            can: Some(self.assembler.stats()),
            ..self.stats
        }
    }
}

/// Raw frames on a SocketCAN interface: the bus a CANopen master drives through the kernel.
#[cfg(target_os = "linux")]
pub struct SocketCanBus {
    iface: String,
    socket: socketcan::CanSocket,
    stats: LinkStats,
}

#[cfg(target_os = "linux")]
impl std::fmt::Debug for SocketCanBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCanBus")
            .field("iface", &self.iface)
            .finish()
    }
}

#[cfg(target_os = "linux")]
impl SocketCanBus {
    pub fn open(iface: &str) -> Result<Self, LinkError> {
        use socketcan::Socket as _;
        let socket = socketcan::CanSocket::open(iface).map_err(|e| LinkError::Open {
            device: iface.to_owned(),
            why: format!(
                "{e} (is the interface up? `ip link set {iface} up type can bitrate 500000`)"
            ),
        })?;
        Ok(Self {
            iface: iface.to_owned(),
            socket,
            stats: LinkStats::default(),
        })
    }
}

#[cfg(target_os = "linux")]
impl CanBus for SocketCanBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), LinkError> {
        use socketcan::{EmbeddedFrame as _, Socket as _, StandardId};
        let frame = StandardId::new(f.id)
            .and_then(|id| socketcan::CanFrame::new(id, f.payload()))
            .ok_or_else(|| LinkError::Open {
                device: self.iface.clone(),
                why: format!("cannot build frame {:#x}", f.id),
            })?;
        self.socket
            .write_frame(&frame)
            .map_err(|source| LinkError::Io {
                device: self.iface.clone(),
                source,
            })?;
        self.stats.sent += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, LinkError> {
        use socketcan::{EmbeddedFrame as _, Frame as _, Socket as _};
        if timeout.is_zero() {
            return Ok(None);
        }
        match self.socket.read_frame_timeout(timeout) {
            Ok(frame) if frame.is_extended() || frame.is_remote_frame() => Ok(None),
            Ok(frame) => {
                self.stats.received += 1;
                Ok(Some(CanFrame::new(frame.raw_id() as u16, frame.data())))
            }
            Err(e) if nothing_yet(&e) => Ok(None),
            Err(source) => Err(LinkError::Io {
                device: self.iface.clone(),
                source,
            }),
        }
    }

    fn stats(&self) -> LinkStats {
        self.stats
    }
}

/// Waits until `socket` has a datagram or `timeout` passes (whichever first).
#[cfg(target_os = "linux")]
fn wait_readable(socket: &UdpSocket, timeout: Duration) -> std::io::Result<()> {
    use nix::poll::{PollFd, PollFlags, ppoll};
    use std::os::fd::AsFd as _;
    let mut fds = [PollFd::new(socket.as_fd(), PollFlags::POLLIN)];
    let t = nix::sys::time::TimeSpec::from_duration(timeout);
    match ppoll(&mut fds, Some(t), None) {
        Ok(_) | Err(nix::errno::Errno::EINTR) => Ok(()),
        Err(e) => Err(std::io::Error::from(e)),
    }
}

#[cfg(not(target_os = "linux"))]
fn wait_readable(_socket: &UdpSocket, timeout: Duration) -> std::io::Result<()> {
    std::thread::sleep(timeout.min(Duration::from_micros(200)));
    Ok(())
}

/// Where a link goes: the transport and its device or address.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LinkAddress {
    /// COBS frames on a serial port (a USB-serial adapter, a radio modem, a pseudo-terminal).
    Serial { path: String, baud: u32 },
    /// slcan over a serial port: a USB–CAN adapter (`Host`) or the robot behind one (`Adapter`).
    Slcan {
        path: String,
        baud: u32,
        role: SlcanRole,
        node: u8,
    },
    /// A SocketCAN interface (Linux only).
    Can { iface: String, node: u8 },
    /// UDP from a local address; with `peer`, sends there from the start, otherwise answers
    /// whoever sends first.
    Udp {
        bind: String,
        peer: Option<SocketAddr>,
    },
    /// A machine's link over the fleet's Zenoh session, at one end or the other.
    Zenoh {
        settings: Box<fleet_zenoh::ZenohSettings>,
        end: ZenohEnd,
    },
}

/// The authentication of one end of a link: a key, and which way this end sends. Its counter
/// starts at the UNIX time in µs, so that a restarted end continues above every counter it
/// used before under the same key (`docs/protocol.md`).
pub fn link_auth(key: &Key, sends: Direction) -> Result<LinkAuth, KeyError> {
    LinkAuth::starting_now(key, sends)
}

/// Whether a UDP link leaves the host: its peer, or without one the address it listens on,
/// is not a loopback address.
fn udp_beyond_loopback(bind: &str, peer: Option<SocketAddr>) -> bool {
    match peer {
        Some(p) => !p.ip().is_loopback(),
        None => bind
            .parse::<SocketAddr>()
            .map_or(true, |a| !a.ip().is_loopback()),
    }
}

/// Opens the transport an address names: the one factory both ends of the link use. With a
/// key, serial and UDP frames are authenticated; a key for a CAN link, or UDP beyond loopback
/// without one, is refused.
pub fn open<C: Clock + 'static>(
    address: &LinkAddress,
    clock: C,
    key: Option<(&Key, Direction)>,
) -> Result<Box<dyn Transport>, LinkError> {
    let device = || match address {
        LinkAddress::Serial { path, .. } | LinkAddress::Slcan { path, .. } => path.clone(),
        LinkAddress::Can { iface, .. } => iface.clone(),
        LinkAddress::Udp { bind, .. } => bind.clone(),
        LinkAddress::Zenoh { settings, .. } => format!("zenoh {}", settings.machine),
    };
    let refuse = |why: &str| LinkError::Open {
        device: device(),
        why: why.to_owned(),
    };
    let auth = key
        .map(|(k, sends)| link_auth(k, sends))
        .transpose()
        .map_err(|e| refuse(&e.to_string()))?;
    Ok(match address {
        LinkAddress::Serial { path, baud } => Box::new(SerialTransport::open(path, *baud, auth)?),
        LinkAddress::Zenoh { settings, end } => fleet_link::open(settings, end, auth)?,
        LinkAddress::Udp { bind, peer } => {
            if auth.is_none() && udp_beyond_loopback(bind, *peer) {
                return Err(refuse(
                    "UDP beyond loopback needs a link key (`[link] key_file` in the daemon, \
                     `--key-file` in robot-sim): anyone on the network could drive the machine",
                ));
            }
            Box::new(UdpTransport::bind(bind, *peer, auth)?)
        }
        LinkAddress::Slcan { .. } | LinkAddress::Can { .. } if auth.is_some() => {
            return Err(refuse(
                "CAN links carry no authentication: give a key only for serial or UDP links",
            ));
        }
        LinkAddress::Slcan {
            path,
            baud,
            role,
            node,
        } => {
            let port = open_serial(path, *baud)?;
            Box::new(SlcanTransport::new(path, port, *role, *node, clock)?)
        }
        #[cfg(target_os = "linux")]
        LinkAddress::Can { iface, node } => {
            Box::new(SocketCanTransport::open(iface, *node, clock)?)
        }
        #[cfg(not(target_os = "linux"))]
        LinkAddress::Can { iface, .. } => {
            return Err(LinkError::Open {
                device: iface.clone(),
                why: "SocketCAN is only available on Linux".into(),
            });
        }
    })
}
