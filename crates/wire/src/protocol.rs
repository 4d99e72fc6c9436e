//! The messages between daemon and robot and their fixed little-endian binary layout
//! (`docs/protocol.md` is the specification; this is its implementation).
//!
//! A serial or UDP frame is `version, type, payload, CRC-32` before COBS; CAN carries the same
//! messages in classic 8-byte frames (see [`crate::can`]).

/// Protocol version carried in every frame; a receiver rejects others.
pub const VERSION: u8 = 1;

/// Number of servo cylinders (boom, arm, wrist, gripper).
pub const CYLINDERS: usize = 4;

/// Command flags.
pub mod command_flags {
    /// Valves may move; without it the robot holds (valves closed).
    pub const ENABLE: u8 = 1 << 0;
    /// Stop now and latch the e-stop.
    pub const ESTOP: u8 = 1 << 1;
    /// Clear a latched e-stop (only honoured while `ESTOP` is clear and `ENABLE` is clear).
    pub const ESTOP_RESET: u8 = 1 << 2;
}

/// Telemetry status flags.
pub mod status_flags {
    pub const ENABLED: u16 = 1 << 0;
    pub const ESTOP_LATCHED: u16 = 1 << 1;
    /// No valid command within the robot's watchdog time: valves closed, holding.
    pub const WATCHDOG_TRIPPED: u16 = 1 << 2;
    /// A cylinder is in its end-stop cushion.
    pub const END_STOP: u16 = 1 << 3;
    /// The swing drive is at a limit.
    pub const SWING_LIMIT: u16 = 1 << 4;
    /// A device fault stopped the machine while it moved; the fault is gone or going, and the
    /// machine holds until the operator releases the deadman and presses it again.
    pub const REARM_NEEDED: u16 = 1 << 5;
}

/// Telemetry fault flags.
pub mod fault_flags {
    pub const SENSOR: u16 = 1 << 0;
    pub const OVERPRESSURE: u16 = 1 << 1;
    pub const BAD_COMMAND: u16 = 1 << 2;
    /// A device on the machine's bus is silent, faulted or not booted: the machine holds.
    pub const NODE: u16 = 1 << 3;
}

/// Targets for one servo cylinder.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "std",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)
)]
pub struct CylinderTarget {
    pub stroke_m: f32,
    /// Speed feed-forward.
    pub speed_m_s: f32,
}

/// Daemon → robot, at the control rate.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "std",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)
)]
pub struct Command {
    pub seq: u32,
    /// The daemon's clock when it sent this, µs.
    pub send_time_us: u64,
    pub flags: u8,
    pub swing_target_rad: f32,
    pub swing_rate_rad_s: f32,
    pub cylinders: [CylinderTarget; CYLINDERS],
}

/// One cylinder's measured state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "std",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)
)]
pub struct CylinderState {
    pub stroke_m: f32,
    pub speed_m_s: f32,
    /// Cap-end and rod-end chamber pressures.
    pub pressure_a_pa: f32,
    pub pressure_b_pa: f32,
}

/// Robot → daemon, at a fixed rate whether or not commands arrive.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(
    feature = "std",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)
)]
pub struct Telemetry {
    pub seq: u32,
    /// The robot's clock when it sampled this, µs.
    pub robot_time_us: u64,
    /// The last command the robot applied: its sequence number and the daemon's send time,
    /// echoed, and the robot's clock when it received it. Round-trip link delay =
    /// (now − `last_command_send_time_us`) − (`robot_time_us` − `last_command_receive_time_us`).
    pub last_command_seq: u32,
    pub last_command_send_time_us: u64,
    pub last_command_receive_time_us: u64,
    pub status: u16,
    pub faults: u16,
    pub swing_rad: f32,
    pub swing_rate_rad_s: f32,
    pub cylinders: [CylinderState; CYLINDERS],
}

/// Either side, when nothing else is sent, so that links can be told alive from dead.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Heartbeat {
    pub seq: u32,
    pub time_us: u64,
}

/// Either side: stop now. Latches on the robot until a command with `ESTOP_RESET`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EStop {
    pub seq: u32,
    pub time_us: u64,
    /// Who pressed it: 0 daemon software, 1 operator button, 2 robot.
    pub source: u8,
}

/// Robot → daemon: a device on the machine's own bus is in trouble (or no longer is). Sent
/// when it starts and every second while it stands, so that a lost one is made good.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MachineFault {
    pub seq: u32,
    /// The robot's clock, µs.
    pub time_us: u64,
    /// The node on the machine's bus (CANopen node id).
    pub node: u8,
    /// What is wrong: one of [`machine_fault`].
    pub what: u8,
    /// An emergency's error code, or a drive's CiA 408 status bits 0–3; 0 otherwise.
    pub code: u16,
    /// An emergency's error register (CiA 301's object 0x1001); 0 otherwise.
    pub register: u8,
    /// False: the fault has cleared.
    pub active: bool,
}

/// What a [`MachineFault`] says.
pub mod machine_fault {
    /// No heartbeat for 1.5 of its periods.
    pub const SILENT: u8 = 1;
    /// It sent an emergency.
    pub const EMERGENCY: u8 = 2;
    /// A valve drive in a fault state.
    pub const DRIVE_FAULT: u8 = 3;
    /// It failed the boot (absent, wrong device type, refused its configuration).
    pub const BOOT: u8 = 4;
    /// Its values stopped coming.
    pub const STALE: u8 = 5;
    /// It sent a PDO of the wrong length.
    pub const BAD_PDO: u8 = 6;
    /// It left the operational state.
    pub const NOT_OPERATIONAL: u8 = 7;

    /// Its words, for the status line and the log.
    pub fn words(what: u8) -> &'static str {
        match what {
            SILENT => "silent",
            EMERGENCY => "emergency",
            DRIVE_FAULT => "drive fault",
            BOOT => "failed its boot",
            STALE => "values stopped",
            BAD_PDO => "malformed PDO",
            NOT_OPERATIONAL => "not operational",
            _ => "unknown fault",
        }
    }
}

/// Every message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message {
    Command(Command),
    Telemetry(Telemetry),
    Heartbeat(Heartbeat),
    EStop(EStop),
    MachineFault(MachineFault),
}

/// Message type bytes.
pub mod kind {
    pub const COMMAND: u8 = 1;
    pub const TELEMETRY: u8 = 2;
    pub const HEARTBEAT: u8 = 3;
    pub const ESTOP: u8 = 4;
    pub const MACHINE_FAULT: u8 = 5;
}

pub const COMMAND_LEN: usize = 4 + 8 + 1 + 3 + 4 + 4 + CYLINDERS * 8;
pub const TELEMETRY_LEN: usize = 4 + 8 + 4 + 8 + 8 + 2 + 2 + 4 + 4 + CYLINDERS * 16;
pub const HEARTBEAT_LEN: usize = 4 + 8;
pub const ESTOP_LEN: usize = 4 + 8 + 1;
pub const MACHINE_FAULT_LEN: usize = 4 + 8 + 1 + 1 + 2 + 1 + 1;
/// The longest payload.
pub const MAX_PAYLOAD: usize = TELEMETRY_LEN;

/// A payload that is not a valid message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("unknown protocol version {0} (this side speaks {VERSION})")]
    Version(u8),
    #[error("unknown message type {0}")]
    Kind(u8),
    #[error("message type {kind} needs {expected} payload bytes, got {got}")]
    Length {
        kind: u8,
        expected: usize,
        got: usize,
    },
    #[error("a field is not a finite number")]
    NotFinite,
}

/// Little-endian writer over a fixed buffer.
struct Put<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Put<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
    fn u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }
    fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.bytes(&v.to_le_bytes());
    }
}

/// Little-endian reader; the length was checked before reading.
struct Get<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Get<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0; N];
        out.copy_from_slice(&self.buf[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> Result<f32, DecodeError> {
        let v = f32::from_le_bytes(self.take());
        if v.is_finite() {
            Ok(v)
        } else {
            Err(DecodeError::NotFinite)
        }
    }
}

impl Message {
    pub fn kind(&self) -> u8 {
        match self {
            Message::Command(_) => kind::COMMAND,
            Message::Telemetry(_) => kind::TELEMETRY,
            Message::Heartbeat(_) => kind::HEARTBEAT,
            Message::EStop(_) => kind::ESTOP,
            Message::MachineFault(_) => kind::MACHINE_FAULT,
        }
    }

    pub fn payload_len(&self) -> usize {
        payload_len(self.kind()).unwrap_or(0)
    }

    /// Writes the payload into `buf` (at least [`MAX_PAYLOAD`] bytes); returns its length.
    pub fn encode_payload(&self, buf: &mut [u8; MAX_PAYLOAD]) -> usize {
        let mut p = Put { buf, at: 0 };
        match self {
            Message::Command(c) => {
                p.u32(c.seq);
                p.u64(c.send_time_us);
                p.u8(c.flags);
                p.bytes(&[0; 3]);
                p.f32(c.swing_target_rad);
                p.f32(c.swing_rate_rad_s);
                for t in &c.cylinders {
                    p.f32(t.stroke_m);
                    p.f32(t.speed_m_s);
                }
            }
            Message::Telemetry(t) => {
                p.u32(t.seq);
                p.u64(t.robot_time_us);
                p.u32(t.last_command_seq);
                p.u64(t.last_command_send_time_us);
                p.u64(t.last_command_receive_time_us);
                p.u16(t.status);
                p.u16(t.faults);
                p.f32(t.swing_rad);
                p.f32(t.swing_rate_rad_s);
                for c in &t.cylinders {
                    p.f32(c.stroke_m);
                    p.f32(c.speed_m_s);
                    p.f32(c.pressure_a_pa);
                    p.f32(c.pressure_b_pa);
                }
            }
            Message::Heartbeat(h) => {
                p.u32(h.seq);
                p.u64(h.time_us);
            }
            Message::EStop(e) => {
                p.u32(e.seq);
                p.u64(e.time_us);
                p.u8(e.source);
            }
            Message::MachineFault(f) => {
                p.u32(f.seq);
                p.u64(f.time_us);
                p.u8(f.node);
                p.u8(f.what);
                p.u16(f.code);
                p.u8(f.register);
                p.u8(u8::from(f.active));
            }
        }
        p.at
    }

    /// Decodes a payload of the given message type.
    pub fn decode_payload(kind: u8, payload: &[u8]) -> Result<Message, DecodeError> {
        let expected = payload_len(kind).ok_or(DecodeError::Kind(kind))?;
        if payload.len() != expected {
            return Err(DecodeError::Length {
                kind,
                expected,
                got: payload.len(),
            });
        }
        let mut g = Get {
            buf: payload,
            at: 0,
        };
        Ok(match kind {
            kind::COMMAND => {
                let seq = g.u32();
                let send_time_us = g.u64();
                let flags = g.u8();
                let _reserved = g.take::<3>();
                let swing_target_rad = g.f32()?;
                let swing_rate_rad_s = g.f32()?;
                let mut cylinders = [CylinderTarget::default(); CYLINDERS];
                for c in &mut cylinders {
                    c.stroke_m = g.f32()?;
                    c.speed_m_s = g.f32()?;
                }
                Message::Command(Command {
                    seq,
                    send_time_us,
                    flags,
                    swing_target_rad,
                    swing_rate_rad_s,
                    cylinders,
                })
            }
            kind::TELEMETRY => {
                let mut t = Telemetry {
                    seq: g.u32(),
                    robot_time_us: g.u64(),
                    last_command_seq: g.u32(),
                    last_command_send_time_us: g.u64(),
                    last_command_receive_time_us: g.u64(),
                    status: g.u16(),
                    faults: g.u16(),
                    ..Telemetry::default()
                };
                t.swing_rad = g.f32()?;
                t.swing_rate_rad_s = g.f32()?;
                for c in &mut t.cylinders {
                    c.stroke_m = g.f32()?;
                    c.speed_m_s = g.f32()?;
                    c.pressure_a_pa = g.f32()?;
                    c.pressure_b_pa = g.f32()?;
                }
                Message::Telemetry(t)
            }
            kind::HEARTBEAT => Message::Heartbeat(Heartbeat {
                seq: g.u32(),
                time_us: g.u64(),
            }),
            kind::ESTOP => Message::EStop(EStop {
                seq: g.u32(),
                time_us: g.u64(),
                source: g.u8(),
            }),
            kind::MACHINE_FAULT => Message::MachineFault(MachineFault {
                seq: g.u32(),
                time_us: g.u64(),
                node: g.u8(),
                what: g.u8(),
                code: g.u16(),
                register: g.u8(),
                active: g.u8() != 0,
            }),
            other => return Err(DecodeError::Kind(other)),
        })
    }
}

/// Payload length of a message type.
pub fn payload_len(kind: u8) -> Option<usize> {
    match kind {
        kind::COMMAND => Some(COMMAND_LEN),
        kind::TELEMETRY => Some(TELEMETRY_LEN),
        kind::HEARTBEAT => Some(HEARTBEAT_LEN),
        kind::ESTOP => Some(ESTOP_LEN),
        kind::MACHINE_FAULT => Some(MACHINE_FAULT_LEN),
        _ => None,
    }
}
