//! CAN: the messages in classic 8-byte frames, CANopen-PDO style (node id N, 11-bit ids),
//! with fixed-point scaling, and the assembler that puts multi-frame messages back together.
//! `docs/protocol.md` has the tables.

use crate::protocol::{
    CYLINDERS, Command, CylinderState, CylinderTarget, EStop, Heartbeat, MachineFault, Message,
    Telemetry,
};

/// The CAN frame is CANopen's ([`canopen::CanFrame`]): one type on both sides of the bus.
pub use canopen::CanFrame;
use canopen::nmt::NodeState;

/// Function codes (added to the node id), as in CANopen's pre-defined connection set.
pub mod cob {
    pub use canopen::cob::{
        EMCY, HEARTBEAT, NMT, RPDO1, RPDO2, RPDO3, RPDO4, TPDO1, TPDO2, TPDO3, TPDO4,
    };
    /// Beyond the four default PDOs: pressures and the time echo.
    pub const TPDO5: u16 = 0x1a0;
    pub const TPDO6: u16 = 0x2a0;
    pub const TPDO7: u16 = 0x3a0;
    pub const TPDO8: u16 = 0x4a0;
}

/// Scaling: strokes in 10 µm, speeds in 0.1 mm/s, angles in µrad, rates in mrad/s,
/// pressures in 0.01 bar (1 kPa).
pub mod scale {
    pub const STROKE_M: f64 = 1.0e-5;
    pub const SPEED_M_S: f64 = 1.0e-4;
    pub const ANGLE_RAD: f64 = 1.0e-6;
    pub const RATE_RAD_S: f64 = 1.0e-3;
    pub const PRESSURE_PA: f64 = 1.0e3;
}

/// The e-stop is CANopen's NMT "stop remote node".
const NMT_STOP: u8 = canopen::nmt::NmtCommand::Stop as u8;

/// Rounds half away from zero, as `f64::round` (which needs `std`) does.
fn round(x: f64) -> f64 {
    #[cfg(feature = "std")]
    return x.round();
    #[cfg(not(feature = "std"))]
    {
        let t = x as i64 as f64;
        let frac = x - t;
        if frac >= 0.5 {
            t + 1.0
        } else if frac <= -0.5 {
            t - 1.0
        } else {
            t
        }
    }
}

fn to_u16(v: f32, unit: f64) -> u16 {
    round(f64::from(v) / unit).clamp(0.0, f64::from(u16::MAX)) as u16
}
fn to_i16(v: f32, unit: f64) -> i16 {
    round(f64::from(v) / unit).clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}
fn to_i32(v: f32, unit: f64) -> i32 {
    round(f64::from(v) / unit).clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}
fn from_u16(b: &[u8], unit: f64) -> f32 {
    (f64::from(u16::from_le_bytes([b[0], b[1]])) * unit) as f32
}
fn from_i16(b: &[u8], unit: f64) -> f32 {
    (f64::from(i16::from_le_bytes([b[0], b[1]])) * unit) as f32
}
fn from_i32(b: &[u8], unit: f64) -> f32 {
    (f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])) * unit) as f32
}

/// Frames of one message, at most eight.
#[derive(Clone, Copy, Debug, Default)]
pub struct Frames {
    pub frames: [CanFrame; 8],
    pub len: usize,
}

impl Frames {
    fn push(&mut self, f: CanFrame) {
        if self.len < self.frames.len() {
            self.frames[self.len] = f;
            self.len += 1;
        }
    }

    pub fn as_slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }
}

/// Encodes a message as CAN frames for node `node` (1..=127), in sending order; the last
/// frame commits the message.
pub fn encode(msg: &Message, node: u8) -> Frames {
    let n = u16::from(node & 0x7f);
    let mut out = Frames::default();
    match msg {
        Message::Command(c) => {
            let seq = (c.seq as u16).to_le_bytes();
            let mut d = [0u8; 8];
            d[0..2].copy_from_slice(&seq);
            d[2] = c.flags;
            d[4..8].copy_from_slice(&to_i32(c.swing_target_rad, scale::ANGLE_RAD).to_le_bytes());
            out.push(CanFrame::new(cob::RPDO1 + n, &d));
            for (pair, id) in [(0, cob::RPDO2), (2, cob::RPDO3)] {
                let mut d = [0u8; 8];
                for k in 0..2 {
                    let t = &c.cylinders[pair + k];
                    d[4 * k..4 * k + 2]
                        .copy_from_slice(&to_u16(t.stroke_m, scale::STROKE_M).to_le_bytes());
                    d[4 * k + 2..4 * k + 4]
                        .copy_from_slice(&to_i16(t.speed_m_s, scale::SPEED_M_S).to_le_bytes());
                }
                out.push(CanFrame::new(id + n, &d));
            }
            let mut d = [0u8; 8];
            d[0..2].copy_from_slice(&seq);
            d[2..4].copy_from_slice(&to_i16(c.swing_rate_rad_s, scale::RATE_RAD_S).to_le_bytes());
            d[4..8].copy_from_slice(&(c.send_time_us as u32).to_le_bytes());
            out.push(CanFrame::new(cob::RPDO4 + n, &d));
        }
        Message::Telemetry(t) => {
            let seq = (t.seq as u16).to_le_bytes();
            let mut d = [0u8; 8];
            d[0..2].copy_from_slice(&seq);
            d[2..4].copy_from_slice(&t.status.to_le_bytes());
            d[4..6].copy_from_slice(&t.faults.to_le_bytes());
            d[6..8].copy_from_slice(&(t.last_command_seq as u16).to_le_bytes());
            out.push(CanFrame::new(cob::TPDO1 + n, &d));
            let quad = |f: &dyn Fn(&CylinderState) -> [u8; 2]| {
                let mut d = [0u8; 8];
                for (k, c) in t.cylinders.iter().enumerate() {
                    d[2 * k..2 * k + 2].copy_from_slice(&f(c));
                }
                d
            };
            out.push(CanFrame::new(
                cob::TPDO2 + n,
                &quad(&|c| to_u16(c.stroke_m, scale::STROKE_M).to_le_bytes()),
            ));
            let mut d = [0u8; 8];
            d[0..4].copy_from_slice(&to_i32(t.swing_rad, scale::ANGLE_RAD).to_le_bytes());
            d[4..6].copy_from_slice(&to_i16(t.swing_rate_rad_s, scale::RATE_RAD_S).to_le_bytes());
            out.push(CanFrame::new(cob::TPDO3 + n, &d));
            out.push(CanFrame::new(
                cob::TPDO4 + n,
                &quad(&|c| to_i16(c.speed_m_s, scale::SPEED_M_S).to_le_bytes()),
            ));
            out.push(CanFrame::new(
                cob::TPDO5 + n,
                &quad(&|c| to_u16(c.pressure_a_pa, scale::PRESSURE_PA).to_le_bytes()),
            ));
            out.push(CanFrame::new(
                cob::TPDO6 + n,
                &quad(&|c| to_u16(c.pressure_b_pa, scale::PRESSURE_PA).to_le_bytes()),
            ));
            let mut d = [0u8; 8];
            d[0..2].copy_from_slice(&seq);
            d[2..6].copy_from_slice(&(t.robot_time_us as u32).to_le_bytes());
            out.push(CanFrame::new(cob::TPDO7 + n, &d));
            let mut d = [0u8; 8];
            d[0..4].copy_from_slice(&(t.last_command_send_time_us as u32).to_le_bytes());
            d[4..8].copy_from_slice(&(t.last_command_receive_time_us as u32).to_le_bytes());
            out.push(CanFrame::new(cob::TPDO8 + n, &d));
        }
        Message::Heartbeat(_) => {
            out.push(canopen::nmt::heartbeat(node & 0x7f, NodeState::Operational))
        }
        Message::EStop(_) => out.push(canopen::nmt::NmtCommand::Stop.frame(node)),
        Message::MachineFault(f) => {
            let [seq_lo, seq_hi] = (f.seq as u16).to_le_bytes();
            let emcy = canopen::emcy::Emergency {
                node: node & 0x7f,
                error_code: f.code,
                register: f.register,
                manufacturer: [f.node, f.what, u8::from(f.active), seq_lo, seq_hi],
            };
            out.push(emcy.frame());
        }
    }
    out
}

/// Counts of the assembler.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, schemars::JsonSchema))]
pub struct AssemblerStats {
    pub frames: u64,
    pub messages: u64,
    /// A commit frame arrived without all its parts (lost or reordered frames).
    pub incomplete: u64,
    pub foreign: u64,
    pub bad_length: u64,
}

/// Rebuilds messages from a node's frames; 32-bit times are widened against `now_us`.
#[derive(Clone, Debug, Default)]
pub struct Assembler {
    node: u8,
    command: [Option<CanFrame>; 4],
    telemetry: [Option<CanFrame>; 8],
    stats: AssemblerStats,
}

/// The full 64-bit time nearest `reference` whose low 32 bits are `low`.
pub fn widen_time_us(low: u32, reference: u64) -> u64 {
    let base = reference & !0xffff_ffff;
    let candidates =
        [base.wrapping_sub(1 << 32), base, base.wrapping_add(1 << 32)].map(|b| b | u64::from(low));
    candidates
        .into_iter()
        .min_by_key(|c| c.abs_diff(reference))
        .unwrap_or(u64::from(low))
}

impl Assembler {
    pub fn new(node: u8) -> Self {
        Self {
            node: node & 0x7f,
            ..Self::default()
        }
    }

    pub fn stats(&self) -> AssemblerStats {
        self.stats
    }

    /// Feeds one frame; returns a message when this frame completes one.
    pub fn push(&mut self, f: &CanFrame, now_us: u64) -> Option<Message> {
        self.stats.frames += 1;
        let n = u16::from(self.node);
        let id = f.id;
        let p = f.payload();
        let need = |len: usize, stats: &mut AssemblerStats| {
            let ok = p.len() >= len;
            if !ok {
                stats.bad_length += 1;
            }
            ok
        };
        if id == cob::NMT {
            if need(2, &mut self.stats) && p[0] == NMT_STOP && (p[1] == self.node || p[1] == 0) {
                self.stats.messages += 1;
                return Some(Message::EStop(EStop {
                    seq: 0,
                    time_us: now_us,
                    source: 0,
                }));
            }
            return None;
        }
        if id == cob::EMCY + n && n != 0 {
            let Ok(Some(e)) = canopen::emcy::Emergency::decode(f) else {
                self.stats.bad_length += 1;
                return None;
            };
            let [node, what, active, seq_lo, seq_hi] = e.manufacturer;
            self.stats.messages += 1;
            return Some(Message::MachineFault(MachineFault {
                seq: u32::from(u16::from_le_bytes([seq_lo, seq_hi])),
                time_us: now_us,
                node,
                what,
                code: e.error_code,
                register: e.register,
                active: active != 0,
            }));
        }
        if id == cob::HEARTBEAT + n {
            self.stats.messages += 1;
            return Some(Message::Heartbeat(Heartbeat {
                seq: 0,
                time_us: now_us,
            }));
        }
        let cmd_ids = [cob::RPDO1, cob::RPDO2, cob::RPDO3, cob::RPDO4].map(|c| c + n);
        let tel_ids = [
            cob::TPDO1,
            cob::TPDO2,
            cob::TPDO3,
            cob::TPDO4,
            cob::TPDO5,
            cob::TPDO6,
            cob::TPDO7,
            cob::TPDO8,
        ]
        .map(|c| c + n);
        if let Some(k) = cmd_ids.iter().position(|&c| c == id) {
            if !need(8, &mut self.stats) {
                return None;
            }
            if k == 0 {
                self.command = [None; 4];
            }
            self.command[k] = Some(*f);
            if k == 3 {
                let parts = core::mem::take(&mut self.command);
                return self.command_from(parts, now_us);
            }
            return None;
        }
        if let Some(k) = tel_ids.iter().position(|&c| c == id) {
            if !need(8, &mut self.stats) {
                return None;
            }
            if k == 0 {
                self.telemetry = [None; 8];
            }
            self.telemetry[k] = Some(*f);
            if k == 7 {
                let parts = core::mem::take(&mut self.telemetry);
                return self.telemetry_from(parts, now_us);
            }
            return None;
        }
        self.stats.foreign += 1;
        None
    }

    fn command_from(&mut self, parts: [Option<CanFrame>; 4], now_us: u64) -> Option<Message> {
        let [Some(a), Some(b), Some(c), Some(d)] = parts else {
            self.stats.incomplete += 1;
            return None;
        };
        if a.data[0..2] != d.data[0..2] {
            self.stats.incomplete += 1;
            return None;
        }
        let mut cylinders = [CylinderTarget::default(); CYLINDERS];
        for (pair, frame) in [(0, b), (2, c)] {
            for k in 0..2 {
                cylinders[pair + k] = CylinderTarget {
                    stroke_m: from_u16(&frame.data[4 * k..], scale::STROKE_M),
                    speed_m_s: from_i16(&frame.data[4 * k + 2..], scale::SPEED_M_S),
                };
            }
        }
        self.stats.messages += 1;
        Some(Message::Command(Command {
            seq: u32::from(u16::from_le_bytes([a.data[0], a.data[1]])),
            send_time_us: widen_time_us(
                u32::from_le_bytes([d.data[4], d.data[5], d.data[6], d.data[7]]),
                now_us,
            ),
            flags: a.data[2],
            swing_target_rad: from_i32(&a.data[4..], scale::ANGLE_RAD),
            swing_rate_rad_s: from_i16(&d.data[2..], scale::RATE_RAD_S),
            cylinders,
        }))
    }

    fn telemetry_from(&mut self, parts: [Option<CanFrame>; 8], now_us: u64) -> Option<Message> {
        let [
            Some(t1),
            Some(t2),
            Some(t3),
            Some(t4),
            Some(t5),
            Some(t6),
            Some(t7),
            Some(t8),
        ] = parts
        else {
            self.stats.incomplete += 1;
            return None;
        };
        if t1.data[0..2] != t7.data[0..2] {
            self.stats.incomplete += 1;
            return None;
        }
        let u32_at = |f: &CanFrame, at: usize| {
            u32::from_le_bytes([f.data[at], f.data[at + 1], f.data[at + 2], f.data[at + 3]])
        };
        let cylinders = core::array::from_fn(|k| CylinderState {
            stroke_m: from_u16(&t2.data[2 * k..], scale::STROKE_M),
            speed_m_s: from_i16(&t4.data[2 * k..], scale::SPEED_M_S),
            pressure_a_pa: from_u16(&t5.data[2 * k..], scale::PRESSURE_PA),
            pressure_b_pa: from_u16(&t6.data[2 * k..], scale::PRESSURE_PA),
        });
        self.stats.messages += 1;
        Some(Message::Telemetry(Telemetry {
            seq: u32::from(u16::from_le_bytes([t1.data[0], t1.data[1]])),
            robot_time_us: widen_time_us(u32_at(&t7, 2), now_us),
            last_command_seq: u32::from(u16::from_le_bytes([t1.data[6], t1.data[7]])),
            last_command_send_time_us: widen_time_us(u32_at(&t8, 0), now_us),
            last_command_receive_time_us: widen_time_us(u32_at(&t8, 4), now_us),
            status: u16::from_le_bytes([t1.data[2], t1.data[3]]),
            faults: u16::from_le_bytes([t1.data[4], t1.data[5]]),
            swing_rad: from_i32(&t3.data[0..], scale::ANGLE_RAD),
            swing_rate_rad_s: from_i16(&t3.data[4..], scale::RATE_RAD_S),
            cylinders,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn command() -> Command {
        Command {
            seq: 0x1_2345,
            send_time_us: 5_000_123_456,
            flags: 1,
            swing_target_rad: 0.4321,
            swing_rate_rad_s: -0.25,
            cylinders: [
                CylinderTarget {
                    stroke_m: 0.1234,
                    speed_m_s: 0.05,
                },
                CylinderTarget {
                    stroke_m: 0.2,
                    speed_m_s: -0.1,
                },
                CylinderTarget {
                    stroke_m: 0.05,
                    speed_m_s: 0.0,
                },
                CylinderTarget {
                    stroke_m: 0.02,
                    speed_m_s: 0.01,
                },
            ],
        }
    }

    #[test]
    fn command_round_trips_within_the_scaling() {
        let c = command();
        let frames = encode(&Message::Command(c), 1);
        assert_eq!(frames.len, 4);
        let mut a = Assembler::new(1);
        let mut out = None;
        for f in frames.as_slice() {
            out = a.push(f, 5_000_200_000).or(out);
        }
        let Some(Message::Command(back)) = out else {
            panic!("no command")
        };
        assert_eq!(back.seq, c.seq & 0xffff);
        assert_eq!(back.send_time_us, c.send_time_us);
        assert!((back.swing_target_rad - c.swing_target_rad).abs() < 1e-6);
        for (x, y) in back.cylinders.iter().zip(&c.cylinders) {
            assert!(
                (x.stroke_m - y.stroke_m).abs() <= 5e-6
                    && (x.speed_m_s - y.speed_m_s).abs() <= 5e-5
            );
        }
    }

    #[test]
    fn a_machine_fault_travels_as_the_robots_emergency() {
        let f = MachineFault {
            seq: 0x1_2345,
            time_us: 7,
            node: 33,
            what: crate::protocol::machine_fault::SILENT,
            code: 0x8130,
            register: 0x11,
            active: true,
        };
        let frames = encode(&Message::MachineFault(f), 4);
        assert_eq!(frames.as_slice()[0].id, cob::EMCY + 4);
        let back = Assembler::new(4).push(&frames.as_slice()[0], 9);
        let expected = MachineFault {
            seq: 0x2345,
            time_us: 9,
            ..f
        };
        assert_eq!(back, Some(Message::MachineFault(expected)));
        // Another node's emergency is not this robot's.
        assert_eq!(Assembler::new(5).push(&frames.as_slice()[0], 9), None);
    }

    #[test]
    fn a_lost_frame_loses_the_message_not_the_next_one() {
        let frames = encode(&Message::Command(command()), 1);
        let mut a = Assembler::new(1);
        let s = frames.as_slice();
        assert!(a.push(&s[0], 0).is_none());
        assert!(a.push(&s[2], 0).is_none());
        assert!(a.push(&s[3], 0).is_none());
        assert_eq!(a.stats().incomplete, 1);
        let mut out = None;
        for f in s {
            out = a.push(f, 0).or(out);
        }
        assert!(out.is_some());
    }

    #[test]
    fn widening_picks_the_nearest_wrap() {
        let t = (7u64 << 32) + 100;
        assert_eq!(widen_time_us(100, t + 5), t);
        assert_eq!(
            widen_time_us(u32::MAX - 10, (7u64 << 32) + 3),
            (7u64 << 32) - 11
        );
    }

    proptest! {
        #[test]
        fn random_frames_never_panic(frames in proptest::collection::vec((0u16..0x800, proptest::collection::vec(any::<u8>(), 0..=8)), 0..200)) {
            let mut a = Assembler::new(1);
            for (id, data) in frames {
                let _ = a.push(&CanFrame::new(id, &data), 123);
            }
        }
    }
}
