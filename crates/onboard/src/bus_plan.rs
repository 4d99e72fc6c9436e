//! The machine's CANopen bus as the master configures it, from the description's `[bus]`:
//! which node is which device, the profile each must implement, the objects written at boot
//! and the PDOs each exchanges on SYNC.
//!
//! A valve drive (CiA 408) takes its control word and spool setpoint (0x6040, 0x6300:1) in
//! RPDO1 and sends its status word and spool actual value (0x6041, 0x6301:1) in TPDO1, a
//! cylinder's drive its port pressures (0x6210:1, 0x6211:1) in TPDO2, all synchronous. A linear encoder (CiA 406) sends position and speed (0x6020:1, 0x6030:1), the
//! rotary one position and speed (0x6004, 0x6030:1), in TPDO1 on every SYNC.

use canopen::boot::NodePlan;
use canopen::bus::Periodic;
use canopen::pdo::{MapEntry, Pdo, PdoDirection, PdoError, Write};
use canopen::{cia406, cia408, cia410, cob};
use kinematics::BusDescription;

/// Which device a node is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// The valve drive of cylinder k (0..4: boom, arm, wrist, gripper).
    CylinderValve(usize),
    /// The swing motor's valve drive.
    SwingValve,
    /// The linear encoder on cylinder k.
    StrokeEncoder(usize),
    /// The rotary encoder on the slewing ring.
    SwingEncoder,
    /// The CiA 410 inclinometer on the boom, the arm, the gripper body or the chassis (0..4).
    Inclinometer(usize),
}

impl Role {
    pub fn profile(self) -> u16 {
        match self {
            Self::CylinderValve(_) | Self::SwingValve => cia408::object::PROFILE,
            Self::StrokeEncoder(_) | Self::SwingEncoder => cia406::object::PROFILE,
            Self::Inclinometer(_) => cia410::PROFILE,
        }
    }
}

/// One node as the master configures it.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedNode {
    pub node: u8,
    pub role: Role,
    /// What the master sends it on SYNC (valve drives only).
    pub rpdo: Option<Pdo>,
    /// What it sends on SYNC.
    pub tpdo: Pdo,
    /// A cylinder's drive: its port pressures, in a second TPDO on each SYNC.
    pub pressures: Option<Pdo>,
    /// Written at boot after its heartbeat period, in order.
    pub writes: Vec<Write>,
}

/// The whole bus.
#[derive(Clone, Debug, PartialEq)]
pub struct BusPlan {
    pub bus: BusDescription,
    pub nodes: Vec<PlannedNode>,
}

fn pdo(direction: PdoDirection, cob_id: u16, mapped: &[(u16, u8, u8)]) -> Pdo {
    numbered_pdo(direction, 1, cob_id, mapped)
}

fn numbered_pdo(
    direction: PdoDirection,
    number: u16,
    cob_id: u16,
    mapped: &[(u16, u8, u8)],
) -> Pdo {
    let mut entries = [None; canopen::pdo::MAX_ENTRIES];
    for (slot, &(index, sub, bits)) in entries.iter_mut().zip(mapped) {
        *slot = Some(MapEntry { index, sub, bits });
    }
    Pdo {
        direction,
        number,
        cob_id,
        // Synchronous: a drive applies an RPDO at the next SYNC, a sensor samples on each.
        transmission_type: 1,
        event_timer_ms: 0,
        entries,
    }
}

fn write(index: u16, sub: u8, value: u32, size: u8) -> Write {
    Write {
        index,
        sub,
        value,
        size,
    }
}

impl BusPlan {
    /// The plan for a described bus (already validated with its robot description).
    pub fn new(bus: &BusDescription) -> Result<Self, PdoError> {
        let mut nodes = Vec::new();
        let valves = bus
            .valve_nodes
            .iter()
            .enumerate()
            .map(|(k, n)| (*n, Role::CylinderValve(k)))
            .chain([(bus.swing_valve_node, Role::SwingValve)]);
        for (node, role) in valves {
            nodes.push(Self::valve(node, role, bus)?);
        }
        let inclinometers = bus.joint_sensors == kinematics::JointSensors::Inclinometers;
        for (k, &node) in bus.stroke_encoder_nodes.iter().enumerate() {
            // With inclinometers only the gripper's cylinder keeps its encoder.
            if inclinometers && k < 3 {
                continue;
            }
            let step_nm = (bus.stroke_step_m * 1e9).round() as u32;
            let setting = write(cia406::object::MEASURING_STEP, 1, step_nm, 4);
            let position = (cia406::object::LINEAR_POSITION, 1, 32);
            nodes.push(Self::encoder(
                node,
                Role::StrokeEncoder(k),
                setting,
                position,
            )?);
        }
        let setting = write(
            cia406::object::COUNTS_PER_REV,
            0,
            bus.swing_counts_per_rev,
            4,
        );
        let position = (cia406::object::ROTARY_POSITION, 0, 32);
        nodes.push(Self::encoder(
            bus.swing_encoder_node,
            Role::SwingEncoder,
            setting,
            position,
        )?);
        if inclinometers {
            let units = (bus.inclinometer_step_deg * 1000.0).round() as u32;
            let setting = write(cia410::RESOLUTION, 0, units, 2);
            for (k, &node) in bus.inclinometer_nodes.iter().enumerate() {
                let tpdo = pdo(
                    PdoDirection::Transmit,
                    cob::TPDO1 + u16::from(node),
                    &[
                        (cia410::SLOPE_LONG16, 0, 16),
                        (cia410::SLOPE_LATERAL16, 0, 16),
                    ],
                );
                let mut writes = vec![setting];
                let (w, n) = tpdo.configuration()?;
                writes.extend_from_slice(&w[..n]);
                nodes.push(PlannedNode {
                    node,
                    role: Role::Inclinometer(k),
                    rpdo: None,
                    tpdo,
                    pressures: None,
                    writes,
                });
            }
        }
        Ok(Self { bus: *bus, nodes })
    }

    /// What a drive is told of the master it must watch: its consumer entry (0x1016:1) for
    /// the master's heartbeat, and pre-operational on a communication error (0x1029:1), where
    /// its CiA 408 fault reaction holds the valve.
    fn master_watch(bus: &BusDescription) -> [Write; 2] {
        let entry = canopen::heartbeat::ConsumerEntry {
            node: bus.master_node,
            time_ms: bus.master_consumer_ms,
        };
        [
            write(canopen::heartbeat::CONSUMER_OBJECT, 1, entry.value(), 4),
            write(canopen::heartbeat::ERROR_BEHAVIOUR, 1, 0, 1),
        ]
    }

    fn valve(node: u8, role: Role, bus: &BusDescription) -> Result<PlannedNode, PdoError> {
        use cia408::object::{CONTROL_MODE, CONTROL_WORD, DEVICE_MODE, SPOOL_ACTUAL};
        use cia408::object::{SPOOL_SETPOINT, STATUS_WORD};
        let rpdo = pdo(
            PdoDirection::Receive,
            cob::RPDO1 + u16::from(node),
            &[(CONTROL_WORD, 0, 16), (SPOOL_SETPOINT, 1, 16)],
        );
        let tpdo = pdo(
            PdoDirection::Transmit,
            cob::TPDO1 + u16::from(node),
            &[(STATUS_WORD, 0, 16), (SPOOL_ACTUAL, 1, 16)],
        );
        let mut writes = Self::master_watch(bus).to_vec();
        writes.extend([
            write(DEVICE_MODE, 0, cia408::DEVICE_MODE_BUS as u32, 1),
            write(
                CONTROL_MODE,
                0,
                cia408::CONTROL_MODE_SPOOL_CLOSED_LOOP as u32,
                1,
            ),
        ]);
        use cia408::object::{PRESSURE_A_ACTUAL, PRESSURE_B_ACTUAL};
        // The swing motor's drive has no pressures the machine uses.
        let pressures = matches!(role, Role::CylinderValve(_)).then(|| {
            numbered_pdo(
                PdoDirection::Transmit,
                2,
                cob::TPDO2 + u16::from(node),
                &[(PRESSURE_A_ACTUAL, 1, 16), (PRESSURE_B_ACTUAL, 1, 16)],
            )
        });
        for p in [&rpdo, &tpdo].into_iter().chain(&pressures) {
            let (w, n) = p.configuration()?;
            writes.extend_from_slice(&w[..n]);
        }
        Ok(PlannedNode {
            node,
            role,
            rpdo: Some(rpdo),
            tpdo,
            pressures,
            writes,
        })
    }

    fn encoder(
        node: u8,
        role: Role,
        setting: Write,
        position: (u16, u8, u8),
    ) -> Result<PlannedNode, PdoError> {
        let tpdo = pdo(
            PdoDirection::Transmit,
            cob::TPDO1 + u16::from(node),
            &[position, (cia406::object::SPEED, 1, 16)],
        );
        let mut writes = vec![setting];
        let (w, n) = tpdo.configuration()?;
        writes.extend_from_slice(&w[..n]);
        Ok(PlannedNode {
            node,
            role,
            rpdo: None,
            tpdo,
            pressures: None,
            writes,
        })
    }

    /// What the boot needs of each node.
    pub fn boot_plans(&self) -> Vec<NodePlan<'_>> {
        self.nodes
            .iter()
            .map(|n| NodePlan {
                node: n.node,
                profile: n.role.profile(),
                heartbeat_ms: self.bus.heartbeat_ms,
                identity: self.identity(n.role),
                writes: &n.writes,
            })
            .collect()
    }

    /// What the description says a node of `role` must be.
    fn identity(&self, role: Role) -> canopen::boot::ExpectedIdentity {
        let i = match role {
            Role::CylinderValve(_) | Role::SwingValve => self.bus.valve_identity,
            Role::StrokeEncoder(_) => self.bus.linear_encoder_identity,
            Role::SwingEncoder => self.bus.rotary_encoder_identity,
            Role::Inclinometer(_) => kinematics::NodeIdentity::default(),
        };
        canopen::boot::ExpectedIdentity {
            vendor_id: i.vendor_id,
            product_code: i.product_code,
        }
    }

    /// Every periodic frame on the bus at the described rates: per SYNC the SYNC itself, each
    /// drive's RPDO and every node's TPDO; every node's heartbeat and the master's.
    pub fn periodic_frames(&self) -> Vec<Periodic> {
        let sync_hz = 1000.0 / f64::from(self.bus.sync_period_ms);
        let heartbeat_hz = 1000.0 / f64::from(self.bus.heartbeat_ms);
        let pdo_len = |p: &Pdo| p.len_bytes().unwrap_or(8) as u8;
        let mut frames = vec![
            Periodic {
                len: 0,
                per_s: sync_hz,
            },
            Periodic {
                len: 1,
                per_s: 1000.0 / f64::from(self.bus.master_heartbeat_ms),
            },
        ];
        for n in &self.nodes {
            let pdos = n.rpdo.iter().chain([&n.tpdo]).chain(&n.pressures);
            frames.extend(pdos.map(|p| Periodic {
                len: pdo_len(p),
                per_s: sync_hz,
            }));
            frames.push(Periodic {
                len: 1,
                per_s: heartbeat_hz,
            });
        }
        frames
    }

    /// Frames per second and the share of the bitrate they take (worst-case stuffing).
    pub fn load(&self) -> (f64, f64) {
        canopen::bus::load(&self.periodic_frames(), self.bus.bitrate)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_described_bus_takes_what_its_frames_add_up_to() {
        let plan = BusPlan::new(&BusDescription::default()).unwrap();
        let (per_s, share) = plan.load();
        // Per 10 ms SYNC: the SYNC, five RPDOs and five TPDOs of four bytes, five TPDOs of six,
        // four pressure TPDOs of four; heartbeats of ten nodes and the master at 20 Hz.
        let by_hand_frames = 100.0 * 20.0 + 11.0 * 20.0;
        assert!((per_s - by_hand_frames).abs() < 1e-9, "{per_s}");
        let bits = 100.0
            * (55.0
                + 14.0 * f64::from(canopen::bus::frame_bits(4, true))
                + 5.0 * f64::from(canopen::bus::frame_bits(6, true)))
            + 220.0 * f64::from(canopen::bus::frame_bits(1, true));
        assert!((share - bits / 500_000.0).abs() < 1e-12, "{share}");
        eprintln!(
            "the described bus: {per_s} frames/s, {:.1} % of its bitrate",
            share * 100.0
        );
        assert!(
            share < 0.5,
            "the described bus is {:.0} % loaded",
            share * 100.0
        );
        // A retrofit machine's: the three cylinders' encoders out, four inclinometers in.
        let tilted = BusDescription {
            joint_sensors: kinematics::JointSensors::Inclinometers,
            ..BusDescription::default()
        };
        let (tilted_per_s, tilted_share) = BusPlan::new(&tilted).unwrap().load();
        eprintln!(
            "with inclinometers: {tilted_per_s} frames/s, {:.1} % of its bitrate",
            tilted_share * 100.0
        );
        assert!(tilted_per_s > per_s && tilted_share < 0.5);
    }
}
