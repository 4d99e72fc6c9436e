//! What the robot says of the devices on its own bus (`MachineFault` messages): each fault
//! that stands, named by its node and what the node is, for the status line and the log. A
//! fault is said again every second while it stands; one not heard of for [`STANDING_US`] has
//! gone (its clearing may have been lost), an emergency after [`EMERGENCY_US`].

use kinematics::BusDescription;
use wire::protocol::{MachineFault, machine_fault};

/// A standing fault not said again for this long has gone.
pub const STANDING_US: u64 = 3_000_000;
/// An emergency is shown this long after it came.
pub const EMERGENCY_US: u64 = 10_000_000;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct HeardFault {
    fault: MachineFault,
    at_us: u64,
}

/// The faults the robot has said stand.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct MachineFaults {
    heard: Vec<HeardFault>,
}

/// At most this many are kept: a babbling robot cannot grow the list.
const MAX_FAULTS: usize = 32;

impl MachineFaults {
    /// Takes one message heard at `now_us`: whether it is news (a fault not standing before).
    pub fn on_fault(&mut self, fault: MachineFault, now_us: u64) -> bool {
        let same = |h: &HeardFault| {
            h.fault.node == fault.node
                && h.fault.what == fault.what
                && (fault.what != machine_fault::EMERGENCY || h.fault.code == fault.code)
        };
        let known = self.heard.iter().position(same);
        match (fault.active, known) {
            (true, Some(k)) => {
                self.heard[k] = HeardFault {
                    fault,
                    at_us: now_us,
                };
                false
            }
            (true, None) => {
                if self.heard.len() == MAX_FAULTS {
                    self.heard.remove(0);
                }
                self.heard.push(HeardFault {
                    fault,
                    at_us: now_us,
                });
                true
            }
            (false, Some(k)) => {
                self.heard.remove(k);
                false
            }
            (false, None) => false,
        }
    }

    /// Drops what has not been said again in time.
    pub fn expire(&mut self, now_us: u64) {
        self.heard.retain(|h| {
            let keep_us = if h.fault.what == machine_fault::EMERGENCY {
                EMERGENCY_US
            } else {
                STANDING_US
            };
            now_us.saturating_sub(h.at_us) <= keep_us
        });
    }

    pub fn is_empty(&self) -> bool {
        self.heard.is_empty()
    }

    /// Every standing fault in words, node by node, `; `-separated: "node 33 (arm encoder)
    /// silent, values stopped; node 16 (boom valve) drive fault (FAULT_HOLD)".
    pub fn words(&self, bus: &BusDescription) -> String {
        let mut nodes: Vec<u8> = Vec::new();
        for h in &self.heard {
            if !nodes.contains(&h.fault.node) {
                nodes.push(h.fault.node);
            }
        }
        nodes
            .into_iter()
            .map(|node| {
                let details: Vec<String> = self
                    .heard
                    .iter()
                    .filter(|h| h.fault.node == node)
                    .map(|h| detail_words(&h.fault))
                    .collect();
                format!("{} {}", node_words(node, bus), details.join(", "))
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// A node and what it is on the described bus: "node 33 (arm encoder)".
fn node_words(node: u8, bus: &BusDescription) -> String {
    let what = bus
        .describe(node)
        .unwrap_or_else(|| "not on this machine's bus".into());
    format!("node {node} ({what})")
}

/// One fault in words, with what its node is on the described bus.
pub fn fault_words(f: &MachineFault, bus: &BusDescription) -> String {
    format!("{} {}", node_words(f.node, bus), detail_words(f))
}

/// What a fault says, without its node: "silent", "emergency 0x3210 (…)".
fn detail_words(f: &MachineFault) -> String {
    match f.what {
        machine_fault::EMERGENCY => {
            let emcy = canopen::emcy::Emergency {
                node: f.node,
                error_code: f.code,
                register: f.register,
                manufacturer: [0; 5],
            };
            let register: Vec<&str> = emcy.register_words().collect();
            format!(
                "emergency {:#06x} ({}), error register {:#04x} [{}]",
                f.code,
                emcy.error_words(),
                f.register,
                register.join(", ")
            )
        }
        machine_fault::DRIVE_FAULT => format!(
            "drive fault ({})",
            canopen::cia408::DriveState::from_status(f.code).name()
        ),
        other => machine_fault::words(other).to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fault(node: u8, what: u8, active: bool) -> MachineFault {
        MachineFault {
            node,
            what,
            active,
            ..MachineFault::default()
        }
    }

    #[test]
    fn a_fault_stands_until_cleared_or_no_longer_said_and_is_named_by_its_node() {
        let bus = BusDescription::default();
        let mut m = MachineFaults::default();
        assert!(m.on_fault(fault(33, machine_fault::SILENT, true), 0));
        assert!(!m.on_fault(fault(33, machine_fault::SILENT, true), 1_000_000));
        assert_eq!(m.words(&bus), "node 33 (arm encoder) silent");
        let emcy = MachineFault {
            code: 0x3210,
            register: 0x05,
            ..fault(16, machine_fault::EMERGENCY, true)
        };
        assert!(m.on_fault(emcy, 1_000_000));
        let said = m.words(&bus);
        assert!(
            said.contains("node 16 (boom valve) emergency 0x3210"),
            "{said}"
        );
        assert!(said.contains("voltage"), "{said}");
        assert!(!m.on_fault(fault(33, machine_fault::SILENT, false), 1_500_000));
        assert!(!m.words(&bus).contains("node 33"));
        assert!(m.on_fault(fault(34, machine_fault::STALE, true), 2_000_000));
        assert!(m.on_fault(fault(34, machine_fault::SILENT, true), 2_000_000));
        assert!(
            m.words(&bus)
                .ends_with("; node 34 (wrist encoder) values stopped, silent")
        );
        m.expire(2_000_000 + STANDING_US + 1);
        assert!(!m.words(&bus).contains("node 34"));
        assert_eq!(
            m.words(&bus).matches("node").count(),
            1,
            "{}",
            m.words(&bus)
        );
        m.expire(1_000_000 + EMERGENCY_US + 1);
        assert!(m.is_empty());
    }
}
