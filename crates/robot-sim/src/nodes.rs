//! The simulated machine's devices as CANopen nodes: CiA 408 valve drives and CiA 406
//! encoders, each a CiA 301 node of its own — NMT states and boot-up, its heartbeat producer
//! (0x1017), an SDO server over its object dictionary, and its PDOs built from whatever its
//! communication and mapping objects (0x1400/0x1600, 0x1800/0x1A00) say, as the master wrote
//! them. Synchronous PDOs: an RPDO's values take effect at the next SYNC, TPDOs are sent on
//! each. The plant behind them sets what the encoders measure and takes what the drives open.

use std::collections::BTreeMap;

use canopen::cia408::{self, DriveState, DriveStateMachine};
use canopen::emcy::Emergency;
use canopen::heartbeat::{CONSUMER_OBJECT, ERROR_BEHAVIOUR, HeartbeatConsumer};
use canopen::nmt::{self, NmtCommand, NodeState};
use canopen::pdo::{MAX_ENTRIES, MapEntry, Pdo, PdoDirection};
use canopen::sdo::{AbortCode, MAX_TRANSFER};
use canopen::sdo_server::{Dictionary, NO_OBJECT, READ_ONLY, SdoServer};
use canopen::{CanFrame, cia406, cia410, cob};

/// Data type length does not match.
const WRONG_LENGTH: AbortCode = AbortCode(0x0607_0010);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Object {
    value: u32,
    size: u8,
    writable: bool,
}

/// A node's object dictionary: every object a value of at most four bytes, and its heartbeat
/// consumer's entries (0x1016), whose writes CiA 301 checks against each other.
#[derive(Clone, Debug, Default)]
pub struct ObjectMap {
    objects: BTreeMap<(u16, u8), Object>,
    /// Visible strings (a device name, an integrator's note), with whether they may be written.
    strings: BTreeMap<(u16, u8), (Vec<u8>, bool)>,
    consumer: HeartbeatConsumer<CONSUMER_ENTRIES>,
}

/// Sub-indices of 0x1016 a node has.
pub const CONSUMER_ENTRIES: usize = 4;
/// The error register's generic and communication bits (0x1001).
const REGISTER_COMMUNICATION: u8 = 0x11;
/// What every simulated node says of itself in 0x1018 (vendor, product by kind, revision).
pub const VENDOR_ID: u32 = 0;
pub const REVISION: u32 = 1;

impl ObjectMap {
    fn add(&mut self, index: u16, sub: u8, value: u32, size: u8, writable: bool) {
        self.objects.insert(
            (index, sub),
            Object {
                value,
                size,
                writable,
            },
        );
    }

    /// The value of `index:sub`, 0 where there is none.
    pub fn get(&self, index: u16, sub: u8) -> u32 {
        if index == CONSUMER_OBJECT && sub > 0 {
            return self.consumer.get(sub).unwrap_or(0);
        }
        self.objects.get(&(index, sub)).map_or(0, |o| o.value)
    }

    /// Whether `index:sub` exists as a number, and whether it may be written.
    pub fn access(&self, index: u16, sub: u8) -> Option<bool> {
        self.objects.get(&(index, sub)).map(|o| o.writable)
    }

    /// Whether `index:sub` exists as a string, and whether it may be written.
    pub fn string_access(&self, index: u16, sub: u8) -> Option<bool> {
        self.strings.get(&(index, sub)).map(|(_, w)| *w)
    }

    fn add_string(&mut self, index: u16, sub: u8, text: &str, writable: bool) {
        self.strings
            .insert((index, sub), (text.as_bytes().to_vec(), writable));
    }

    /// Sets a value the device itself produces (read-only ones too).
    fn set(&mut self, index: u16, sub: u8, value: u32) {
        if let Some(o) = self.objects.get_mut(&(index, sub)) {
            o.value = value;
        }
    }

    /// The PDO its communication and mapping objects describe, if it is valid and enabled.
    fn pdo(&self, direction: PdoDirection, number: u16) -> Option<Pdo> {
        let (comm, map) = match direction {
            PdoDirection::Receive => (0x1400 + number - 1, 0x1600 + number - 1),
            PdoDirection::Transmit => (0x1800 + number - 1, 0x1a00 + number - 1),
        };
        let cob_id = self.get(comm, 1);
        if cob_id & canopen::pdo::COB_ID_INVALID != 0 || !self.objects.contains_key(&(comm, 1)) {
            return None;
        }
        let mut entries = [None; MAX_ENTRIES];
        let count = (self.get(map, 0) as usize).min(MAX_ENTRIES);
        for (k, slot) in entries.iter_mut().enumerate().take(count) {
            let v = self.get(map, k as u8 + 1);
            *slot = Some(MapEntry {
                index: (v >> 16) as u16,
                sub: (v >> 8) as u8,
                bits: v as u8,
            });
        }
        Some(Pdo {
            direction,
            number,
            cob_id: cob_id as u16 & 0x7ff,
            transmission_type: self.get(comm, 2) as u8,
            event_timer_ms: self.get(comm, 5) as u16,
            entries,
        })
    }

    /// The communication and mapping objects of PDO `number` in `direction`, disabled.
    fn add_pdo_objects(&mut self, direction: PdoDirection, number: u16, default_cob: u16) {
        let (comm, map) = match direction {
            PdoDirection::Receive => (0x1400 + number - 1, 0x1600 + number - 1),
            PdoDirection::Transmit => (0x1800 + number - 1, 0x1a00 + number - 1),
        };
        self.add(
            comm,
            1,
            u32::from(default_cob) | canopen::pdo::COB_ID_INVALID,
            4,
            true,
        );
        self.add(comm, 0, 5, 1, false);
        self.add(comm, 2, 255, 1, true);
        self.add(comm, 5, 0, 2, true);
        self.add(map, 0, 0, 1, true);
        for sub in 1..=MAX_ENTRIES as u8 {
            self.add(map, sub, 0, 4, true);
        }
    }
}

impl Dictionary for ObjectMap {
    fn read(&self, index: u16, sub: u8, out: &mut [u8; MAX_TRANSFER]) -> Result<usize, AbortCode> {
        if let Some((text, _)) = self.strings.get(&(index, sub)) {
            let n = text.len().min(MAX_TRANSFER);
            out[..n].copy_from_slice(&text[..n]);
            return Ok(n);
        }
        let o = self.objects.get(&(index, sub)).ok_or(NO_OBJECT)?;
        let n = usize::from(o.size);
        out[..n].copy_from_slice(&self.get(index, sub).to_le_bytes()[..n]);
        Ok(n)
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
        if let Some((text, writable)) = self.strings.get_mut(&(index, sub)) {
            if !*writable {
                return Err(READ_ONLY);
            }
            *text = data.to_vec();
            return Ok(());
        }
        let o = self.objects.get_mut(&(index, sub)).ok_or(NO_OBJECT)?;
        if !o.writable {
            return Err(READ_ONLY);
        }
        if data.len() != usize::from(o.size) {
            return Err(WRONG_LENGTH);
        }
        let mut b = [0u8; 4];
        b[..data.len()].copy_from_slice(data);
        let value = u32::from_le_bytes(b);
        if index == CONSUMER_OBJECT {
            return self.consumer.set(sub, value);
        }
        o.value = value;
        Ok(())
    }
}

/// What kind of device a simulated node is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeKind {
    /// A CiA 408 valve drive.
    Valve,
    /// A CiA 406 linear encoder.
    LinearEncoder,
    /// A CiA 406 rotary encoder.
    RotaryEncoder,
    /// A CiA 410 two-axis inclinometer.
    Inclinometer,
}

impl NodeKind {
    /// Its manufacturer device name (0x1008), as its EDS file says.
    pub fn device_name(self) -> &'static str {
        match self {
            Self::Valve => "vcr valve drive",
            Self::LinearEncoder => "vcr linear encoder",
            Self::RotaryEncoder => "vcr rotary encoder",
            Self::Inclinometer => "vcr inclinometer",
        }
    }

    /// Its product code in 0x1018:2, as its EDS file says.
    pub fn product_code(self) -> u32 {
        match self {
            Self::Valve => 0x0408,
            Self::LinearEncoder => 0x0406,
            Self::RotaryEncoder => 0x1406,
            Self::Inclinometer => 0x0410,
        }
    }
}

/// One simulated node.
#[derive(Clone, Debug)]
pub struct SimNode {
    pub node: u8,
    pub kind: NodeKind,
    pub objects: ObjectMap,
    sdo: SdoServer,
    nmt: NodeState,
    drive: DriveStateMachine,
    /// The spool the drive holds its valve at (−1..1): the bus setpoint in ACTIVE, else 0.
    spool: f64,
    next_heartbeat_us: Option<u64>,
    /// Silenced (a broken cable, a dead node): it neither hears nor sends.
    pub cut: bool,
    /// What the device is, whatever a reset does: its product code (0x1018:2), and the
    /// objects its firmware lacks (an older drive without a heartbeat consumer).
    product_code: u32,
    missing: Vec<u16>,
}

impl SimNode {
    /// A node as it comes from the factory, powered off until its first reset.
    pub fn new(node: u8, kind: NodeKind) -> Option<Self> {
        let mut o = ObjectMap::default();
        let profile = match kind {
            NodeKind::Valve => cia408::object::PROFILE,
            NodeKind::LinearEncoder | NodeKind::RotaryEncoder => cia406::object::PROFILE,
            NodeKind::Inclinometer => cia410::PROFILE,
        };
        o.add(0x1000, 0, u32::from(profile), 4, false);
        o.add_string(0x1008, 0, kind.device_name(), false);
        o.add(0x1001, 0, 0, 1, false);
        o.add(CONSUMER_OBJECT, 0, CONSUMER_ENTRIES as u32, 1, false);
        for sub in 1..=CONSUMER_ENTRIES as u8 {
            o.add(CONSUMER_OBJECT, sub, 0, 4, true);
        }
        o.add(0x1017, 0, 0, 2, true);
        o.add(0x1018, 0, 4, 1, false);
        o.add(0x1018, 1, VENDOR_ID, 4, false);
        o.add(0x1018, 2, kind.product_code(), 4, false);
        o.add(0x1018, 3, REVISION, 4, false);
        o.add(0x1018, 4, u32::from(node), 4, false);
        // The communication error behaviour: 0 pre-operational, 1 no change, 2 stopped.
        o.add(ERROR_BEHAVIOUR, 0, 1, 1, false);
        o.add(ERROR_BEHAVIOUR, 1, 0, 1, true);
        o.add_pdo_objects(PdoDirection::Transmit, 1, cob::TPDO1 + u16::from(node));
        match kind {
            NodeKind::Valve => {
                use cia408::object::*;
                o.add_pdo_objects(PdoDirection::Receive, 1, cob::RPDO1 + u16::from(node));
                o.add_pdo_objects(PdoDirection::Transmit, 2, cob::TPDO2 + u16::from(node));
                for index in [PRESSURE_A_ACTUAL, PRESSURE_B_ACTUAL] {
                    o.add(index, 0, 1, 1, false);
                    o.add(index, 1, 0, 2, false);
                }
                o.add(CONTROL_WORD, 0, 0, 2, true);
                o.add(
                    STATUS_WORD,
                    0,
                    u32::from(DriveState::Disabled.status()),
                    2,
                    false,
                );
                o.add(DEVICE_MODE, 0, 1, 1, true);
                o.add(CONTROL_MODE, 0, 1, 1, true);
                o.add(SPOOL_SETPOINT, 0, 1, 1, false);
                o.add(SPOOL_SETPOINT, 1, 0, 2, true);
                o.add(SPOOL_ACTUAL, 0, 1, 1, false);
                o.add(SPOOL_ACTUAL, 1, 0, 2, false);
                // Where the integrator notes what is wired to this drive.
                o.add_string(0x2000, 0, "none", true);
                o.add(SPOOL_HOLD_SETPOINT, 0, 1, 1, false);
                o.add(SPOOL_HOLD_SETPOINT, 1, 0, 2, true);
            }
            NodeKind::LinearEncoder => {
                use cia406::object::*;
                for index in [MEASURING_STEP, LINEAR_POSITION, SPEED] {
                    o.add(index, 0, 1, 1, false);
                }
                o.add(MEASURING_STEP, 1, 10_000, 4, true);
                o.add(LINEAR_POSITION, 1, 0, 4, false);
                o.add(SPEED, 1, 0, 2, false);
            }
            NodeKind::Inclinometer => {
                use cia410::*;
                // 0.01°, as the master sets it at boot.
                o.add(RESOLUTION, 0, 10, 2, true);
                o.add(SLOPE_LONG16, 0, 0, 2, false);
                o.add(SLOPE_LATERAL16, 0, 0, 2, false);
            }
            NodeKind::RotaryEncoder => {
                use cia406::object::*;
                o.add(COUNTS_PER_REV, 0, 1 << 16, 4, true);
                o.add(ROTARY_POSITION, 0, 0, 4, false);
                o.add(SPEED, 0, 1, 1, false);
                o.add(SPEED, 1, 0, 2, false);
            }
        }
        Some(Self {
            node,
            kind,
            objects: o,
            sdo: SdoServer::new(node)?,
            nmt: NodeState::Stopped,
            drive: DriveStateMachine::default(),
            spool: 0.0,
            next_heartbeat_us: None,
            cut: false,
            product_code: kind.product_code(),
            missing: Vec::new(),
        })
    }

    /// Powered on again after being off (`cut`): as from the factory, its configuration lost
    /// and its drive DISABLED, it sends its boot-up message.
    pub fn power_on(&mut self, now: u64, send: &mut impl FnMut(CanFrame)) {
        if let Some(fresh) = self.as_from_the_factory() {
            *self = fresh;
        }
        self.nmt = NodeState::PreOperational;
        send(nmt::heartbeat(self.node, NodeState::BootUp));
        self.next_heartbeat_us = Some(now);
    }

    /// Another device of the same profile in its place: its identity says another product.
    pub fn set_product_code(&mut self, code: u32) {
        self.product_code = code;
        self.objects.set(0x1018, 2, code);
    }

    /// A device whose firmware lacks object `index` (every sub-index): SDO access to it is
    /// answered "object does not exist".
    pub fn lacks(&mut self, index: u16) {
        self.missing.push(index);
        self.objects.objects.retain(|(i, _), _| *i != index);
    }

    /// This device as it powers on: the factory's objects, less what its firmware lacks, with
    /// its own identity.
    fn as_from_the_factory(&self) -> Option<Self> {
        let mut fresh = Self::new(self.node, self.kind)?;
        fresh.set_product_code(self.product_code);
        for index in &self.missing {
            fresh.lacks(*index);
        }
        Some(fresh)
    }

    pub fn nmt_state(&self) -> NodeState {
        self.nmt
    }

    pub fn drive_state(&self) -> DriveState {
        self.drive.state()
    }

    /// The spool the valve is held at (−1..1).
    pub fn spool(&self) -> f64 {
        self.spool
    }

    /// Takes one frame from the bus at `now`; `send` gets what the node puts on it.
    pub fn on_frame(&mut self, f: &CanFrame, now: u64, send: &mut impl FnMut(CanFrame)) {
        if self.cut {
            return;
        }
        self.objects.consumer.on_frame(f, now);
        if f.id == cob::NMT {
            if let Ok((command, target)) = NmtCommand::decode(f)
                && (target == 0 || target == self.node)
            {
                self.on_nmt(command, now, send);
            }
            return;
        }
        if self.nmt == NodeState::Stopped {
            return;
        }
        if f.id == cob::SDO_RX + u16::from(self.node) {
            if let Some(answer) = self.sdo.on_frame(f, &mut self.objects) {
                send(answer);
            }
            return;
        }
        if self.nmt != NodeState::Operational {
            return;
        }
        if f.id == cob::SYNC && f.len == 0 {
            self.on_sync(send);
        } else if let Some(rpdo) = self.objects.pdo(PdoDirection::Receive, 1)
            && rpdo.cob_id == f.id
        {
            let mut v = [0u32; MAX_ENTRIES];
            // A frame of the wrong length is not this PDO: CiA 301 has the node ignore it.
            if let Ok(n) = rpdo.unpack(f, &mut v) {
                for (e, value) in rpdo.entries.iter().flatten().zip(&v[..n]) {
                    self.objects.set(e.index, e.sub, *value);
                }
            }
        }
    }

    fn on_nmt(&mut self, command: NmtCommand, now: u64, send: &mut impl FnMut(CanFrame)) {
        match command {
            NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                // Back to the factory's communication settings, then boot-up.
                let drive = self.drive;
                if let Some(fresh) = self.as_from_the_factory() {
                    *self = Self { drive, ..fresh };
                }
                self.nmt = NodeState::PreOperational;
                send(nmt::heartbeat(self.node, NodeState::BootUp));
                self.next_heartbeat_us = Some(now);
            }
            NmtCommand::Start => self.nmt = NodeState::Operational,
            NmtCommand::Stop => self.nmt = NodeState::Stopped,
            NmtCommand::EnterPreOperational => self.nmt = NodeState::PreOperational,
        }
        if self.nmt != NodeState::Operational && self.kind == NodeKind::Valve {
            // A drive that leaves operational falls back to holding its valve.
            if self.drive.state() == DriveState::Active {
                self.drive
                    .on_control(cia408::control_word(cia408::DriveDemand::Hold, false));
            }
            self.spool = 0.0;
        }
    }

    /// A producer it consumes fell silent (the master dead, its cable cut): said in an EMCY,
    /// then CiA 301's communication error behaviour (0x1029:1) and, on a drive, CiA 408's
    /// fault reaction: FAULT_HOLD, the spool at its hold setpoint (0x6314:1, by default
    /// centred, the fail-safe position), which no SYNC or RPDO can leave; only a fault reset.
    fn on_heartbeat_lost(&mut self, producer: u8, send: &mut impl FnMut(CanFrame)) {
        let register = self.objects.get(0x1001, 0) as u8 | REGISTER_COMMUNICATION;
        self.objects.set(0x1001, 0, u32::from(register));
        let emcy = Emergency {
            node: self.node,
            error_code: canopen::emcy::HEARTBEAT_ERROR,
            register,
            manufacturer: [producer, 0, 0, 0, 0],
        };
        send(emcy.frame());
        match self.objects.get(ERROR_BEHAVIOUR, 1) {
            0 if self.nmt == NodeState::Operational => self.nmt = NodeState::PreOperational,
            2 => self.nmt = NodeState::Stopped,
            _ => {}
        }
        if self.kind == NodeKind::Valve {
            use cia408::object::{SPOOL_HOLD_SETPOINT, STATUS_WORD};
            self.drive.fault(true);
            self.spool = self.setpoint(SPOOL_HOLD_SETPOINT);
            self.objects
                .set(STATUS_WORD, 0, u32::from(self.drive.status()));
        }
    }

    /// A spool setpoint object's sub-index 1, as a share of full travel.
    fn setpoint(&self, index: u16) -> f64 {
        f64::from(self.objects.get(index, 1) as u16 as i16) / f64::from(cia408::SPOOL_FULL_SCALE)
    }

    /// SYNC: the RPDO's values take effect, then the TPDO goes out.
    fn on_sync(&mut self, send: &mut impl FnMut(CanFrame)) {
        if self.kind == NodeKind::Valve {
            use cia408::object::*;
            self.drive
                .on_control(self.objects.get(CONTROL_WORD, 0) as u16);
            self.spool = match self.drive.state() {
                DriveState::Active => self.setpoint(SPOOL_SETPOINT),
                DriveState::Hold | DriveState::FaultHold => self.setpoint(SPOOL_HOLD_SETPOINT),
                _ => 0.0,
            };
            self.objects
                .set(STATUS_WORD, 0, u32::from(self.drive.status()));
        }
        for tpdo in [1, 2].map(|k| self.objects.pdo(PdoDirection::Transmit, k)) {
            let Some(tpdo) = tpdo else { continue };
            let values: Vec<u32> = tpdo
                .entries
                .iter()
                .flatten()
                .map(|e| self.objects.get(e.index, e.sub))
                .collect();
            if let Ok(frame) = tpdo.pack(&values) {
                send(frame);
            }
        }
    }

    /// Time passing: a producer its consumer watches overdue, its heartbeat when due.
    pub fn poll(&mut self, now: u64, send: &mut impl FnMut(CanFrame)) {
        if self.cut {
            return;
        }
        let lost: Vec<u8> = self.objects.consumer.expired(now).collect();
        for producer in lost {
            self.on_heartbeat_lost(producer, send);
        }
        let period_ms = self.objects.get(0x1017, 0);
        let Some(due) = self.next_heartbeat_us else {
            return;
        };
        if period_ms > 0 && now >= due {
            send(nmt::heartbeat(self.node, self.nmt));
            self.next_heartbeat_us = Some(now + u64::from(period_ms) * 1000);
        } else if period_ms == 0 {
            self.next_heartbeat_us = Some(now);
        }
    }

    /// What the plant shows the sensor: a stroke (linear) or an angle (rotary) and its speed,
    /// in the node's own units as the master configured them.
    pub fn measure(&mut self, position: f64, speed: f64, speed_step: f64) {
        use cia406::object::*;
        let speed_counts = (speed / speed_step).round().clamp(-32768.0, 32767.0) as i16;
        self.objects.set(SPEED, 1, u32::from(speed_counts as u16));
        match self.kind {
            NodeKind::LinearEncoder => {
                let step_m = f64::from(self.objects.get(MEASURING_STEP, 1).max(1)) * 1e-9;
                let counts = (position / step_m).round() as i32;
                self.objects.set(LINEAR_POSITION, 1, counts as u32);
            }
            NodeKind::RotaryEncoder => {
                let per_rev = f64::from(self.objects.get(COUNTS_PER_REV, 0).max(1));
                let counts = (position / core::f64::consts::TAU * per_rev).round() as i32;
                self.objects.set(ROTARY_POSITION, 0, counts as u32);
            }
            NodeKind::Valve | NodeKind::Inclinometer => {}
        }
    }

    /// What the inclinometer's sensing element reads (long, lateral; radians), in its slopes'
    /// unit (0x6000, in 0.001°) as the master set it.
    pub fn measure_slopes(&mut self, long_rad: f64, lateral_rad: f64) {
        use cia410::*;
        let unit_deg = f64::from(self.objects.get(RESOLUTION, 0).max(1)) * 1e-3;
        let counts = |r: f64| (r.to_degrees() / unit_deg).round().clamp(-32768.0, 32767.0) as i16;
        self.objects
            .set(SLOPE_LONG16, 0, u32::from(counts(long_rad) as u16));
        self.objects
            .set(SLOPE_LATERAL16, 0, u32::from(counts(lateral_rad) as u16));
    }

    /// The cylinder's port pressures as the drive's transducers read them (0x6210:1,
    /// 0x6211:1), in counts of `step_pa`.
    pub fn report_pressures(&mut self, a_pa: f64, b_pa: f64, step_pa: f64) {
        use cia408::object::{PRESSURE_A_ACTUAL, PRESSURE_B_ACTUAL};
        let counts = |p: f64| (p / step_pa).round().clamp(-32768.0, 32767.0) as i16;
        for (index, p) in [(PRESSURE_A_ACTUAL, a_pa), (PRESSURE_B_ACTUAL, b_pa)] {
            self.objects.set(index, 1, u32::from(counts(p) as u16));
        }
    }

    /// The valve's spool as its position sensor reads it (0x6301:1).
    pub fn report_spool(&mut self, spool: f64) {
        let full = f64::from(cia408::SPOOL_FULL_SCALE);
        let v = (spool.clamp(-1.0, 1.0) * full).round() as i16;
        self.objects
            .set(cia408::object::SPOOL_ACTUAL, 1, u32::from(v as u16));
    }
}
