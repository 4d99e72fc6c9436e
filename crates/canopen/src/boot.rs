//! The master's boot of its nodes (after CiA 302's outline): reset communication, then for
//! each node its boot-up message, its device type checked against the profile the machine
//! description expects, its identity (0x1018) read and checked where the description names
//! the vendor or product, its configuration written by SDO (heartbeat producer, PDOs, profile
//! objects), NMT start, and its heartbeat showing it operational. Driven by the frames that
//! arrive and the time passed in; every node's failure is kept and said.

use crate::CanFrame;
use crate::heartbeat::HeartbeatMonitor;
use crate::nmt::{NmtCommand, NodeState, decode_heartbeat};
use crate::pdo::Write;
use crate::sdo::{AbortCode, Progress, SdoClient, SdoError};

/// How long each step may take (the machine description may lengthen them for slow nodes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Timeouts {
    /// For a node's boot-up message after the reset.
    pub boot_up_us: u64,
    /// For an SDO server's answer to one step of a transfer.
    pub sdo_us: u64,
    /// For a started node to show itself operational in its heartbeat.
    pub start_us: u64,
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            boot_up_us: 2_000_000,
            sdo_us: 500_000,
            start_us: 1_000_000,
        }
    }
}

/// One node as the machine description states it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NodePlan<'a> {
    pub node: u8,
    /// The device profile the node must implement (object 0x1000's low 16 bits: 408 for a
    /// proportional valve, 406 for an encoder).
    pub profile: u16,
    /// The node's heartbeat period, written to 0x1017 and then watched.
    pub heartbeat_ms: u16,
    /// The vendor id and product code its identity (0x1018:1, :2) must show, where given.
    pub identity: ExpectedIdentity,
    /// The rest of its configuration, written in order after the heartbeat.
    pub writes: &'a [Write],
}

/// The identity object (0x1018).
pub const IDENTITY: u16 = 0x1018;

/// What a node's identity must show; `None` accepts any.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExpectedIdentity {
    pub vendor_id: Option<u32>,
    pub product_code: Option<u32>,
}

/// Where one node's boot stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BootStep {
    WaitingBootUp,
    CheckingDeviceType,
    /// Reading its identity's sub-index k (1 vendor, 2 product, 3 revision, 4 serial).
    ReadingIdentity(u8),
    /// Writing configuration entry k (0 is the heartbeat period).
    Configuring(usize),
    Starting,
    Operational,
    Failed(BootError),
}

/// Why a node did not boot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum BootError {
    #[error("node {0} sent no boot-up message")]
    NoBootUp(u8),
    #[error("node {node} is device type {found:#010x} (profile {}), not profile {expected}", found & 0xffff)]
    WrongProfile { node: u8, found: u32, expected: u16 },
    #[error("node {node}: reading its device type: {error}")]
    DeviceType { node: u8, error: SdoError },
    #[error("node {node}: reading its identity 0x1018:{sub}: {error}")]
    Identity { node: u8, sub: u8, error: SdoError },
    #[error(
        "node {node} is {what} {found:#010x}, not the {expected:#010x} the bus description names"
    )]
    WrongIdentity {
        node: u8,
        what: &'static str,
        found: u32,
        expected: u32,
    },
    #[error("node {node}: writing {index:#06x}:{sub}: {error}")]
    Configure {
        node: u8,
        index: u16,
        sub: u8,
        error: SdoError,
    },
    #[error("node {node} did not answer an SDO step within {} ms", waited_us / 1000)]
    SdoTimeout { node: u8, waited_us: u64 },
    #[error("node {node} was started but its heartbeat does not show it operational")]
    NotStarted { node: u8 },
    #[error("node {node} is not a valid node id (1..=127)")]
    Node { node: u8 },
    #[error("{nodes} nodes to boot, more than the {max} this master holds")]
    TooMany { nodes: usize, max: usize },
}

#[derive(Clone, Debug)]
struct NodeBoot<'a> {
    plan: NodePlan<'a>,
    step: BootStep,
    sdo: SdoClient,
    /// When the current step began or its last frame was sent.
    since_us: u64,
    /// When its boot-up message came.
    booted_us: Option<u64>,
    operational_us: Option<u64>,
    /// Its identity as read: vendor, product, revision, serial.
    identity: [u32; 4],
}

/// Boots up to `N` nodes at once.
#[derive(Clone, Debug)]
pub struct Boot<'a, const N: usize> {
    nodes: [Option<NodeBoot<'a>>; N],
    monitor: HeartbeatMonitor<N>,
    timeouts: Timeouts,
}

fn heartbeat_write(ms: u16) -> Write {
    Write {
        index: 0x1017,
        sub: 0,
        value: u32::from(ms),
        size: 2,
    }
}

impl<'a, const N: usize> Boot<'a, N> {
    /// Starts the boot: the reset-communication command to send now (to every node), and the
    /// boot. Refused for a node id outside 1..=127 or more plans than `N`.
    pub fn start(
        plans: &[NodePlan<'a>],
        timeouts: Timeouts,
        now_us: u64,
    ) -> Result<(CanFrame, Self), BootError> {
        let boot = Self::new(plans, timeouts, now_us)?;
        Ok((NmtCommand::ResetCommunication.frame(0), boot))
    }

    /// CiA 302's "boot slave" for a node that has just sent its boot-up message (powered on
    /// again, or reset on its own) while the others run: its boot from the device type on,
    /// without resetting anyone.
    pub fn after_boot_up(
        plan: NodePlan<'a>,
        timeouts: Timeouts,
        now_us: u64,
        send: &mut impl FnMut(CanFrame),
    ) -> Result<Self, BootError> {
        let mut boot = Self::new(&[plan], timeouts, now_us)?;
        boot.on_frame(
            &crate::nmt::heartbeat(plan.node, NodeState::BootUp),
            now_us,
            send,
        );
        Ok(boot)
    }

    fn new(plans: &[NodePlan<'a>], timeouts: Timeouts, now_us: u64) -> Result<Self, BootError> {
        let mut nodes: [Option<NodeBoot<'a>>; N] = core::array::from_fn(|_| None);
        if plans.len() > N {
            return Err(BootError::TooMany {
                nodes: plans.len(),
                max: N,
            });
        }
        for (slot, plan) in nodes.iter_mut().zip(plans) {
            let sdo = SdoClient::new(plan.node).map_err(|_| BootError::Node { node: plan.node })?;
            *slot = Some(NodeBoot {
                plan: *plan,
                step: BootStep::WaitingBootUp,
                sdo,
                since_us: now_us,
                booted_us: None,
                operational_us: None,
                identity: [0; 4],
            });
        }
        Ok(Self {
            nodes,
            monitor: HeartbeatMonitor::default(),
            timeouts,
        })
    }

    /// Where `node`'s boot stands.
    pub fn step(&self, node: u8) -> Option<BootStep> {
        self.all().find(|n| n.plan.node == node).map(|n| n.step)
    }

    /// From its boot-up message to its operational heartbeat, µs, once it is operational.
    pub fn boot_time_us(&self, node: u8) -> Option<u64> {
        let n = self.all().find(|n| n.plan.node == node)?;
        Some(n.operational_us?.saturating_sub(n.booted_us?))
    }

    /// Its identity (vendor, product, revision, serial) once read.
    pub fn identity(&self, node: u8) -> Option<[u32; 4]> {
        let n = self.all().find(|n| n.plan.node == node)?;
        matches!(
            n.step,
            BootStep::Configuring(_) | BootStep::Starting | BootStep::Operational
        )
        .then_some(n.identity)
    }

    /// Whether every node is operational or has failed.
    pub fn finished(&self) -> bool {
        self.all()
            .all(|n| matches!(n.step, BootStep::Operational | BootStep::Failed(_)))
    }

    /// The nodes that failed, with why.
    pub fn failures(&self) -> impl Iterator<Item = BootError> + '_ {
        self.all().filter_map(|n| match n.step {
            BootStep::Failed(e) => Some(e),
            _ => None,
        })
    }

    fn all(&self) -> impl Iterator<Item = &NodeBoot<'a>> {
        self.nodes.iter().flatten()
    }

    /// Takes a frame from the bus; `send` gets what to answer.
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64, send: &mut impl FnMut(CanFrame)) {
        let heard = self.monitor.on_frame(f, now_us);
        let booted = match decode_heartbeat(f) {
            Ok(Some((node, NodeState::BootUp))) => Some(node),
            _ => None,
        };
        for n in self.nodes.iter_mut().flatten() {
            match (n.step, heard) {
                (BootStep::WaitingBootUp, _) if booted == Some(n.plan.node) => {
                    n.booted_us = Some(now_us);
                    n.since_us = now_us;
                    n.step = BootStep::CheckingDeviceType;
                    if let Ok(ask) = n.sdo.upload(0x1000, 0) {
                        send(ask);
                    }
                }
                (BootStep::Starting, Some(h))
                    if h.node == n.plan.node && h.state == NodeState::Operational =>
                {
                    n.operational_us = Some(now_us);
                    n.step = BootStep::Operational;
                }
                (
                    BootStep::CheckingDeviceType
                    | BootStep::ReadingIdentity(_)
                    | BootStep::Configuring(_),
                    _,
                ) => match n.sdo.on_frame(f) {
                    Ok(Some(Progress::Send(next))) => {
                        n.since_us = now_us;
                        send(next);
                    }
                    Ok(Some(Progress::Done)) => {
                        n.since_us = now_us;
                        Self::advance(n, &mut self.monitor, now_us, send);
                    }
                    Ok(None) => {}
                    Err(error) => n.step = BootStep::Failed(Self::failure(n, error)),
                },
                _ => {}
            }
        }
    }

    fn failure(n: &NodeBoot<'a>, error: SdoError) -> BootError {
        let node = n.plan.node;
        match n.step {
            BootStep::Configuring(k) => {
                let w = Self::write_at(&n.plan, k);
                BootError::Configure {
                    node,
                    index: w.index,
                    sub: w.sub,
                    error,
                }
            }
            BootStep::ReadingIdentity(sub) => BootError::Identity { node, sub, error },
            _ => BootError::DeviceType { node, error },
        }
    }

    fn write_at(plan: &NodePlan<'a>, k: usize) -> Write {
        if k == 0 {
            heartbeat_write(plan.heartbeat_ms)
        } else {
            plan.writes[k - 1]
        }
    }

    /// The step after a finished transfer.
    fn advance(
        n: &mut NodeBoot<'a>,
        monitor: &mut HeartbeatMonitor<N>,
        now_us: u64,
        send: &mut impl FnMut(CanFrame),
    ) {
        let node = n.plan.node;
        let found = match *n.sdo.data() {
            [a, b, c, e] => u32::from_le_bytes([a, b, c, e]),
            _ => u32::MAX,
        };
        let next = match n.step {
            BootStep::CheckingDeviceType => {
                if found & 0xffff != u32::from(n.plan.profile) {
                    n.step = BootStep::Failed(BootError::WrongProfile {
                        node,
                        found,
                        expected: n.plan.profile,
                    });
                    return;
                }
                return Self::read_identity(n, 1, send);
            }
            BootStep::ReadingIdentity(sub) => {
                n.identity[usize::from(sub - 1)] = found;
                if sub < 4 {
                    return Self::read_identity(n, sub + 1, send);
                }
                if let Some(e) = Self::identity_mismatch(n) {
                    n.step = BootStep::Failed(e);
                    return;
                }
                0
            }
            BootStep::Configuring(k) => k + 1,
            _ => return,
        };
        if next <= n.plan.writes.len() {
            let w = Self::write_at(&n.plan, next);
            let (bytes, len) = w.bytes();
            match n.sdo.download(w.index, w.sub, &bytes[..len]) {
                Ok(f) => {
                    n.step = BootStep::Configuring(next);
                    send(f);
                }
                Err(error) => n.step = BootStep::Failed(Self::failure(n, error)),
            }
            return;
        }
        n.step = BootStep::Starting;
        monitor.watch(node, n.plan.heartbeat_ms, now_us);
        send(NmtCommand::Start.frame(node));
    }

    fn read_identity(n: &mut NodeBoot<'a>, sub: u8, send: &mut impl FnMut(CanFrame)) {
        match n.sdo.upload(IDENTITY, sub) {
            Ok(f) => {
                n.step = BootStep::ReadingIdentity(sub);
                send(f);
            }
            Err(error) => {
                n.step = BootStep::Failed(BootError::Identity {
                    node: n.plan.node,
                    sub,
                    error,
                });
            }
        }
    }

    /// The first of vendor and product that is not what the plan names.
    fn identity_mismatch(n: &NodeBoot<'a>) -> Option<BootError> {
        let want = n.plan.identity;
        [
            ("vendor", want.vendor_id, n.identity[0]),
            ("product", want.product_code, n.identity[1]),
        ]
        .into_iter()
        .find_map(|(what, expected, found)| {
            let expected = expected?;
            (found != expected).then_some(BootError::WrongIdentity {
                node: n.plan.node,
                what,
                found,
                expected,
            })
        })
    }

    /// Times the steps out: an SDO server that does not answer is aborted, a node without a
    /// boot-up message or an operational heartbeat fails.
    pub fn poll(&mut self, now_us: u64, send: &mut impl FnMut(CanFrame)) {
        let t = self.timeouts;
        for n in self.nodes.iter_mut().flatten() {
            let waited = now_us.saturating_sub(n.since_us);
            let node = n.plan.node;
            match n.step {
                BootStep::WaitingBootUp if waited > t.boot_up_us => {
                    n.step = BootStep::Failed(BootError::NoBootUp(node));
                }
                BootStep::CheckingDeviceType
                | BootStep::ReadingIdentity(_)
                | BootStep::Configuring(_)
                    if waited > t.sdo_us =>
                {
                    if let Some(abort) = n.sdo.abort(AbortCode::TIMED_OUT) {
                        send(abort);
                    }
                    n.step = BootStep::Failed(BootError::SdoTimeout {
                        node,
                        waited_us: waited,
                    });
                }
                BootStep::Starting if waited > t.start_us => {
                    n.step = BootStep::Failed(BootError::NotStarted { node });
                }
                _ => {}
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nmt::heartbeat;

    const PLAN: NodePlan<'static> = NodePlan {
        node: 4,
        profile: 408,
        heartbeat_ms: 20,
        identity: ExpectedIdentity {
            vendor_id: None,
            product_code: None,
        },
        writes: &[],
    };

    #[test]
    fn silent_nodes_and_servers_time_out_with_their_reason() {
        let t = Timeouts::default();
        let (reset, mut boot) = Boot::<2>::start(&[PLAN], t, 0).unwrap();
        assert_eq!(reset.payload(), &[0x82, 0]);
        let mut sent = [CanFrame::default(); 4];
        let mut n = 0;
        let mut send = |f: CanFrame| {
            sent[n] = f;
            n += 1;
        };
        boot.poll(t.boot_up_us, &mut send);
        assert_eq!(boot.step(4), Some(BootStep::WaitingBootUp));
        boot.poll(t.boot_up_us + 1, &mut send);
        assert_eq!(boot.step(4), Some(BootStep::Failed(BootError::NoBootUp(4))));
        assert!(boot.finished());

        let (_, mut boot) = Boot::<2>::start(&[PLAN], t, 0).unwrap();
        boot.on_frame(&heartbeat(4, NodeState::BootUp), 1_000, &mut send);
        assert_eq!(boot.step(4), Some(BootStep::CheckingDeviceType));
        boot.poll(1_000 + t.sdo_us + 1, &mut send);
        assert_eq!(
            boot.step(4),
            Some(BootStep::Failed(BootError::SdoTimeout {
                node: 4,
                waited_us: t.sdo_us + 1
            }))
        );
        // The device-type read, then the abort that gave it up.
        assert_eq!(n, 2);
        assert_eq!(sent[0].payload()[..4], [0x40, 0x00, 0x10, 0]);
        assert_eq!(sent[1].payload()[0], 0x80);
        assert!(Boot::<1>::start(&[PLAN, PLAN], t, 0).is_err());
        let bad = NodePlan { node: 0, ..PLAN };
        assert!(matches!(
            Boot::<1>::start(&[bad], t, 0),
            Err(BootError::Node { node: 0 })
        ));
    }
}
