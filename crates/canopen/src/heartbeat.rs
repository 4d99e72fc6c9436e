//! The heartbeat consumer: each node's expected period (object 0x1016's entries), the state
//! it last reported, and which nodes have fallen silent for more than 1.5 periods.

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
}
