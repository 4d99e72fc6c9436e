//! Network management: the master's commands (start, stop, pre-operational, resets) and the
//! nodes' heartbeats with the state they report, boot-up included.

use crate::{CanFrame, cob, node_of};

/// An NMT command, sent on COB-ID 0 to one node or (node 0) to all.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NmtCommand {
    Start = 0x01,
    Stop = 0x02,
    EnterPreOperational = 0x80,
    ResetNode = 0x81,
    ResetCommunication = 0x82,
}

impl NmtCommand {
    pub const ALL: [Self; 5] = [
        Self::Start,
        Self::Stop,
        Self::EnterPreOperational,
        Self::ResetNode,
        Self::ResetCommunication,
    ];

    /// The command frame for `node` (0: every node).
    pub fn frame(self, node: u8) -> CanFrame {
        CanFrame::new(cob::NMT, &[self as u8, node])
    }

    /// An NMT frame read back: the command and the node it addresses.
    pub fn decode(f: &CanFrame) -> Result<(Self, u8), NmtError> {
        if f.id != cob::NMT {
            return Err(NmtError::NotNmt(f.id));
        }
        let [cs, node] = *f.payload() else {
            return Err(NmtError::Length(f.len));
        };
        let command = Self::ALL
            .into_iter()
            .find(|c| *c as u8 == cs)
            .ok_or(NmtError::UnknownCommand(cs))?;
        if node > 127 {
            return Err(NmtError::Node(node));
        }
        Ok((command, node))
    }
}

/// The state a node reports in its heartbeat.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeState {
    /// Its first heartbeat after power-on or a reset: it is pre-operational next.
    BootUp = 0x00,
    Stopped = 0x04,
    Operational = 0x05,
    PreOperational = 0x7f,
}

impl NodeState {
    pub const ALL: [Self; 4] = [
        Self::BootUp,
        Self::Stopped,
        Self::Operational,
        Self::PreOperational,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::BootUp => "boot-up",
            Self::Stopped => "stopped",
            Self::Operational => "operational",
            Self::PreOperational => "pre-operational",
        }
    }
}

/// A heartbeat frame (or boot-up message) of `node` in `state`.
pub fn heartbeat(node: u8, state: NodeState) -> CanFrame {
    CanFrame::new(cob::HEARTBEAT + u16::from(node), &[state as u8])
}

/// A heartbeat frame read back: whose, and the state it reports. `Ok(None)` for a frame that
/// is not a heartbeat.
pub fn decode_heartbeat(f: &CanFrame) -> Result<Option<(u8, NodeState)>, NmtError> {
    let Some(node) = node_of(f.id, cob::HEARTBEAT) else {
        return Ok(None);
    };
    let [byte] = *f.payload() else {
        return Err(NmtError::Length(f.len));
    };
    // Bit 7 is node guarding's toggle; a heartbeat sends it clear.
    let code = byte & 0x7f;
    let state = NodeState::ALL
        .into_iter()
        .find(|s| *s as u8 == code)
        .ok_or(NmtError::UnknownState { node, state: code })?;
    Ok(Some((node, state)))
}

/// A SYNC frame (no counter).
pub fn sync() -> CanFrame {
    CanFrame::new(cob::SYNC, &[])
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum NmtError {
    #[error("COB-ID {0:#05x} is not NMT")]
    NotNmt(u16),
    #[error("an NMT or heartbeat frame of {0} bytes")]
    Length(u8),
    #[error("unknown NMT command {0:#04x}")]
    UnknownCommand(u8),
    #[error("NMT addressed to node {0}, beyond 127")]
    Node(u8),
    #[error("node {node} reports unknown state {state:#04x}")]
    UnknownState { node: u8, state: u8 },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_and_heartbeats_round_trip_and_bad_ones_are_named() {
        for c in NmtCommand::ALL {
            assert_eq!(NmtCommand::decode(&c.frame(5)), Ok((c, 5)));
        }
        assert_eq!(NmtCommand::Start.frame(0).payload(), &[0x01, 0x00]);
        for s in NodeState::ALL {
            assert_eq!(decode_heartbeat(&heartbeat(9, s)), Ok(Some((9, s))));
        }
        assert_eq!(heartbeat(0x12, NodeState::Operational).id, 0x712);
        assert_eq!(
            decode_heartbeat(&CanFrame::new(0x705, &[0x33])),
            Err(NmtError::UnknownState {
                node: 5,
                state: 0x33
            })
        );
        assert_eq!(
            decode_heartbeat(&CanFrame::new(0x705, &[])),
            Err(NmtError::Length(0))
        );
        assert_eq!(decode_heartbeat(&CanFrame::new(0x185, &[5])), Ok(None));
        assert_eq!(
            NmtCommand::decode(&CanFrame::new(0, &[0x07, 1])),
            Err(NmtError::UnknownCommand(7))
        );
    }
}
