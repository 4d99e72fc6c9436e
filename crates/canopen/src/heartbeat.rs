//! Heartbeats watched. The master's monitor ([`HeartbeatMonitor`]): each node's expected
//! period, the state it last reported, and which nodes have fallen silent for more than 1.5
//! periods. A node's own consumer ([`HeartbeatConsumer`]): object 0x1016's entries (a producer's
//! node id and a consumer time each), checked as CiA 301 has them, and the producer that fell
//! silent past its time, said once.

use crate::nmt::{NodeState, decode_heartbeat};
use crate::{CanFrame, valid_node};

/// A node is silent once nothing has come from it for this many periods.
pub const SILENT_PERIODS: f64 = 1.5;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct WatchedNode {
    node: u8,
    period_us: u64,
    /// When its last heartbeat came, or when watching began.
    last_us: u64,
    state: Option<NodeState>,
}

/// Up to `N` watched nodes.
#[derive(Clone, Debug)]
pub struct HeartbeatMonitor<const N: usize> {
    nodes: [Option<WatchedNode>; N],
}

/// What a heartbeat frame told the monitor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Heard {
    pub node: u8,
    pub state: NodeState,
    /// The state before, if the node had reported one.
    pub was: Option<NodeState>,
}

impl<const N: usize> Default for HeartbeatMonitor<N> {
    fn default() -> Self {
        Self { nodes: [None; N] }
    }
}

impl<const N: usize> HeartbeatMonitor<N> {
    /// Watches `node`, expecting a heartbeat every `period_ms`, from `now_us` on. False when
    /// the monitor is full, the node id invalid or the period zero.
    pub fn watch(&mut self, node: u8, period_ms: u16, now_us: u64) -> bool {
        if !valid_node(node) || period_ms == 0 {
            return false;
        }
        let entry = WatchedNode {
            node,
            period_us: u64::from(period_ms) * 1000,
            last_us: now_us,
            state: None,
        };
        if let Some(slot) = self
            .nodes
            .iter_mut()
            .find(|w| w.is_some_and(|w| w.node == node))
        {
            *slot = Some(entry);
            return true;
        }
        match self.nodes.iter_mut().find(|w| w.is_none()) {
            Some(slot) => {
                *slot = Some(entry);
                true
            }
            None => false,
        }
    }

    /// Takes a frame; `Some` for a watched node's heartbeat. A malformed heartbeat counts as
    /// nothing heard.
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64) -> Option<Heard> {
        let (node, state) = decode_heartbeat(f).ok()??;
        let w = self.nodes.iter_mut().flatten().find(|w| w.node == node)?;
        let was = w.state.replace(state);
        w.last_us = now_us;
        Some(Heard { node, state, was })
    }

    /// The state `node` last reported.
    pub fn state(&self, node: u8) -> Option<NodeState> {
        self.nodes
            .iter()
            .flatten()
            .find(|w| w.node == node)
            .and_then(|w| w.state)
    }

    /// The nodes silent at `now_us` (nothing for more than 1.5 periods), with how long.
    pub fn silent(&self, now_us: u64) -> impl Iterator<Item = (u8, u64)> + '_ {
        self.nodes.iter().flatten().filter_map(move |w| {
            let quiet = now_us.saturating_sub(w.last_us);
            (quiet as f64 > SILENT_PERIODS * w.period_us as f64).then_some((w.node, quiet))
        })
    }
}

/// Object 0x1016: the consumer heartbeat times.
pub const CONSUMER_OBJECT: u16 = 0x1016;
/// Object 0x1029: the error behaviour; sub-index 1, on a communication error (a consumer's
/// timeout): 0 pre-operational (from operational), 1 no change, 2 stopped.
pub const ERROR_BEHAVIOUR: u16 = 0x1029;
/// A parameter that contradicts another (CiA 301: a second entry for one producer).
pub const INCOMPATIBLE: crate::sdo::AbortCode = crate::sdo::AbortCode(0x0604_0043);
/// The value written to a sub-index does not fit it (a reserved bit set, node id 0 with a time).
pub const VALUE_RANGE: crate::sdo::AbortCode = crate::sdo::AbortCode(0x0609_0030);

/// One entry of 0x1016 (bits 0–15 the consumer time in ms, 16–23 the producer's node id,
/// 24–31 reserved): watch `node`, expecting its heartbeat within `time_ms`. A time or node of 0
/// turns the entry off.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConsumerEntry {
    pub node: u8,
    pub time_ms: u16,
}

impl ConsumerEntry {
    pub fn value(self) -> u32 {
        u32::from(self.node) << 16 | u32::from(self.time_ms)
    }

    /// An entry read from its 32-bit value; `None` where the reserved bits are set or the node
    /// id is outside 1..=127 with a time given.
    pub fn from_value(v: u32) -> Option<Self> {
        let e = Self {
            node: (v >> 16) as u8,
            time_ms: v as u16,
        };
        let off = e.node == 0 || e.time_ms == 0;
        (v >> 24 == 0 && (off || valid_node(e.node))).then_some(e)
    }

    fn active(self) -> bool {
        self.node != 0 && self.time_ms != 0
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Consumed {
    entry: ConsumerEntry,
    /// When the producer's last heartbeat came: CiA 301 starts watching at the first one.
    last_us: Option<u64>,
    /// Whether its silence has been said (once, until it is heard again).
    expired: bool,
}

/// A node's heartbeat consumer: `N` entries of 0x1016 (sub-indices 1..=N).
#[derive(Clone, Debug)]
pub struct HeartbeatConsumer<const N: usize> {
    entries: [Consumed; N],
}

impl<const N: usize> Default for HeartbeatConsumer<N> {
    fn default() -> Self {
        let off = Consumed {
            entry: ConsumerEntry {
                node: 0,
                time_ms: 0,
            },
            last_us: None,
            expired: false,
        };
        Self { entries: [off; N] }
    }
}

impl<const N: usize> HeartbeatConsumer<N> {
    /// The value of sub-index `sub` (1..=N).
    pub fn get(&self, sub: u8) -> Option<u32> {
        let k = usize::from(sub).checked_sub(1)?;
        self.entries.get(k).map(|c| c.entry.value())
    }

    /// Writes sub-index `sub` (1..=N) as an SDO download does: refused with CiA 301's abort
    /// codes for a sub-index it lacks, a value that does not fit, or a second active entry for
    /// a producer another sub-index already watches. Any producer's node id is accepted.
    pub fn set(&mut self, sub: u8, value: u32) -> Result<(), crate::sdo::AbortCode> {
        let k = usize::from(sub)
            .checked_sub(1)
            .filter(|k| *k < N)
            .ok_or(crate::sdo_server::NO_SUB)?;
        let entry = ConsumerEntry::from_value(value).ok_or(VALUE_RANGE)?;
        let twice = entry.active()
            && self
                .entries
                .iter()
                .enumerate()
                .any(|(j, c)| j != k && c.entry.active() && c.entry.node == entry.node);
        if twice {
            return Err(INCOMPATIBLE);
        }
        self.entries[k] = Consumed {
            entry,
            last_us: None,
            expired: false,
        };
        Ok(())
    }

    /// Takes a frame: a watched producer's heartbeat restarts its time.
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64) {
        let Ok(Some((node, _))) = decode_heartbeat(f) else {
            return;
        };
        for c in &mut self.entries {
            if c.entry.active() && c.entry.node == node {
                c.last_us = Some(now_us);
                c.expired = false;
            }
        }
    }

    /// The producers whose heartbeat is overdue at `now_us` (more than their consumer time
    /// since the last), each once until it is heard again.
    pub fn expired(&mut self, now_us: u64) -> impl Iterator<Item = u8> + '_ {
        self.entries.iter_mut().filter_map(move |c| {
            let last = c.last_us?;
            let late = now_us.saturating_sub(last) > u64::from(c.entry.time_ms) * 1000;
            (c.entry.active() && late && !c.expired).then(|| {
                c.expired = true;
                c.entry.node
            })
        })
    }

    /// Forgets what was heard (an NMT reset): watching starts again at the next heartbeat.
    pub fn restart(&mut self) {
        for c in &mut self.entries {
            c.last_us = None;
            c.expired = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nmt::heartbeat;

    #[test]
    fn a_node_is_silent_past_one_and_a_half_periods_and_not_before() {
        let mut m = HeartbeatMonitor::<4>::default();
        assert!(m.watch(5, 100, 0));
        assert!(m.watch(6, 50, 0));
        assert!(!m.watch(0, 100, 0) && !m.watch(7, 0, 0));
        let h = m
            .on_frame(&heartbeat(5, NodeState::BootUp), 10_000)
            .unwrap();
        assert_eq!((h.node, h.state, h.was), (5, NodeState::BootUp, None));
        let h = m
            .on_frame(&heartbeat(5, NodeState::PreOperational), 20_000)
            .unwrap();
        assert_eq!(h.was, Some(NodeState::BootUp));
        assert!(
            m.on_frame(&heartbeat(9, NodeState::Operational), 0)
                .is_none()
        );
        // Node 6 has never spoken: silent after 75 ms from the start of watching.
        assert_eq!(m.silent(75_000).count(), 0);
        assert!(m.silent(75_001).eq([(6, 75_001)]));
        // Node 5: 150 ms after its last heartbeat, and not a microsecond before.
        assert!(m.silent(170_000).all(|(n, _)| n != 5));
        assert!(m.silent(170_001).any(|(n, q)| n == 5 && q == 150_001));
        assert_eq!(m.state(5), Some(NodeState::PreOperational));
    }

    #[test]
    fn a_consumer_watches_from_the_first_heartbeat_and_says_a_silence_once() {
        let mut c = HeartbeatConsumer::<2>::default();
        // Any master's id; a second entry for the same producer is refused.
        let master = ConsumerEntry {
            node: 0x7f,
            time_ms: 150,
        };
        assert_eq!(ConsumerEntry::from_value(master.value()), Some(master));
        c.set(1, master.value()).unwrap();
        assert_eq!(c.set(2, master.value()), Err(INCOMPATIBLE));
        assert_eq!(c.set(3, master.value()), Err(crate::sdo_server::NO_SUB));
        assert_eq!(c.set(2, 0x0100_0000 | 150), Err(VALUE_RANGE));
        // Off entries never clash.
        c.set(2, 0).unwrap();
        assert_eq!(c.get(1), Some(0x007f_0096));
        // Not watched before the first heartbeat.
        assert_eq!(c.expired(10_000_000).count(), 0);
        c.on_frame(&heartbeat(0x7f, NodeState::Operational), 1_000_000);
        c.on_frame(&heartbeat(0x05, NodeState::Operational), 1_100_000);
        assert_eq!(c.expired(1_150_000).count(), 0);
        assert!(c.expired(1_150_001).eq([0x7f]));
        // Said once, and again only after it is heard and falls silent again.
        assert_eq!(c.expired(2_000_000).count(), 0);
        c.on_frame(&heartbeat(0x7f, NodeState::Operational), 2_000_000);
        assert_eq!(c.expired(2_100_000).count(), 0);
        assert!(c.expired(2_200_000).eq([0x7f]));
        c.restart();
        assert_eq!(c.expired(9_000_000).count(), 0);
    }
}
