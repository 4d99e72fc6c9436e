//! The machine's devices on a CANopen bus, driven by the onboard controller as their master:
//! the boot (reset, profile checks, configuration by SDO, NMT start), then on each control
//! tick the valve drives' control words and spool setpoints in their RPDOs followed by SYNC,
//! and what the drives and encoders send back in their TPDOs as what the sensors read. Every
//! node's heartbeat is watched, the master sends its own, and an EMCY is said in words.
//!
//! Anything wrong on the bus — a node that failed its boot, fell silent, has not yet sent its
//! first PDO or stopped sending them, a drive in a fault state — sets the `NODE` fault,
//! and the controller holds the machine. Frames go out through a queue the process drains
//! onto its bus, so this decides without doing IO.

use std::collections::VecDeque;

use canopen::CanFrame;
use canopen::boot::{Boot, BootError, Timeouts};
use canopen::cia408::{self, DriveDemand, DriveState};
use canopen::emcy::{EmcyError, Emergency};
use canopen::heartbeat::HeartbeatMonitor;
use canopen::nmt::{self, NodeState};
use canopen::pdo::{MAX_ENTRIES, PdoError};
use plant::ValveCommand;
use wire::protocol::fault_flags;

use crate::bus_plan::{BusPlan, PlannedNode, Role};
use crate::devices::{Devices, DriveMode, Sensed};

/// The most nodes the master boots and watches.
pub const MAX_NODES: usize = 16;
/// A sensor whose TPDO has not come for this many SYNC periods is stale.
const STALE_PERIODS: u64 = 3;
/// The emergencies of one node passed on in one second; more are a storm, counted and said
/// once a second, so that a babbling node cannot flood the log or the link.
const EMCY_PER_S: u32 = 10;

/// Something on the bus the operator and the log should hear of.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BusEvent {
    #[error("every node operational, {} ms after the reset", boot_us / 1000)]
    Operational { boot_us: u64 },
    #[error("boot: {0}")]
    BootFailed(BootError),
    #[error("node {node} ({role}) is silent: no heartbeat for {} ms", silent_us / 1000)]
    Silent {
        node: u8,
        role: String,
        silent_us: u64,
    },
    #[error("node {node} ({role}) stopped sending its values ({} ms since the last)", since_us / 1000)]
    Stale {
        node: u8,
        role: String,
        since_us: u64,
    },
    #[error("node {node} ({role}) reports {state}", state = state.name())]
    DriveState {
        node: u8,
        role: String,
        state: DriveState,
    },
    #[error("node {node} ({role}) left operational: {}", state.name())]
    NotOperational {
        node: u8,
        role: String,
        state: NodeState,
    },
    #[error("node {node} ({role}): {error}")]
    BadPdo {
        node: u8,
        role: String,
        error: PdoError,
    },
    #[error("a malformed emergency: {0}")]
    BadEmergency(EmcyError),
    #[error("node {node} ({role}) booted again on its own: configuring it again")]
    BootedAgain { node: u8, role: String },
    #[error("node {node} ({role}) configured again and operational, {} ms after its boot-up", boot_us / 1000)]
    Rebooted {
        node: u8,
        role: String,
        boot_us: u64,
    },
    #[error("the inclinometers: {0}; the machine holds")]
    Inclination(String),
    #[error("fault reset sent to {drives} drive(s) in a fault state")]
    FaultReset { drives: usize },
    #[error(
        "node {node} ({role}): an emergency storm, {withheld} more emergencies in the last second withheld"
    )]
    EmergencyStorm {
        node: u8,
        role: String,
        withheld: u64,
    },
    #[error("node {} ({role}) emergency {:#06x} ({}), error register {:#04x} [{}]",
        emcy.node, emcy.error_code, emcy.error_words(), emcy.register,
        emcy.register_words().collect::<Vec<_>>().join(", "))]
    Emergency { role: String, emcy: Emergency },
}

/// One standing fault of one node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NodeFault {
    pub node: u8,
    /// One of `wire::protocol::machine_fault`.
    pub what: u8,
    pub code: u16,
}

impl BusEvent {
    /// The emergency this event relays, as the link carries it: node, error code, register.
    pub fn emergency(&self) -> Option<(u8, u16, u8)> {
        match self {
            Self::Emergency { emcy, .. } => Some((emcy.node, emcy.error_code, emcy.register)),
            _ => None,
        }
    }
}

#[derive(Debug)]
enum BusPhase<'a> {
    Booting(Box<Boot<'a, MAX_NODES>>),
    Running,
    Failed,
}

/// One node's state as the master keeps it.
#[derive(Clone, Copy, Debug, Default)]
struct NodeSeen {
    /// When its last TPDO came.
    tpdo_us: Option<u64>,
    drive: Option<DriveState>,
    silent: bool,
    stale: bool,
    operational: bool,
}

/// The master and the devices it drives.
#[derive(Debug)]
pub struct CanopenDevices<'a> {
    plan: &'a BusPlan,
    phase: BusPhase<'a>,
    started_us: u64,
    monitor: HeartbeatMonitor<MAX_NODES>,
    seen: Vec<NodeSeen>,
    sensed: Sensed,
    /// The swing valve's full spool is this rate.
    swing_max_rad_s: f64,
    next_heartbeat_us: u64,
    /// When every node became operational: a node's values are awaited from then.
    running_since_us: u64,
    /// Every node has sent its values at least once.
    ever_measured: bool,
    outbox: VecDeque<CanFrame>,
    events: VecDeque<BusEvent>,
    timeouts: Timeouts,
    /// Nodes that booted again while the bus ran, each being configured again on its own.
    reboots: Vec<Boot<'a, 1>>,
    /// The operator's fault reset, sent in the drives' next control words.
    reset_pending: bool,
    /// Per node id: its emergency window's start, the emergencies passed and withheld in it.
    emcy_gate: std::collections::BTreeMap<u8, (u64, u32, u64)>,
    /// With inclinometers instead of encoders: the joints from their slopes, and why the last
    /// set was refused (said once until it changes; the machine holds while it stands).
    tilted: Option<(crate::inclinometers::JointsFromSlopes, Option<String>)>,
}

impl<'a> CanopenDevices<'a> {
    /// Starts the boot at `now`: the reset to every node is the first frame out.
    pub fn start(
        plan: &'a BusPlan,
        robot: &kinematics::Robot,
        timeouts: Timeouts,
        swing_max_rad_s: f64,
        now: u64,
    ) -> Result<Self, BootError> {
        let plans = plan.boot_plans();
        let (reset, boot) = Boot::start(&plans, timeouts, now)?;
        // The boot keeps the plans' borrows of `plan`, not of this vector.
        let boot = Box::new(boot);
        let mut me = Self {
            plan,
            phase: BusPhase::Booting(boot),
            started_us: now,
            monitor: HeartbeatMonitor::default(),
            seen: vec![NodeSeen::default(); plan.nodes.len()],
            sensed: Sensed::default(),
            swing_max_rad_s,
            next_heartbeat_us: now,
            running_since_us: now,
            ever_measured: false,
            outbox: VecDeque::new(),
            events: VecDeque::new(),
            timeouts,
            reboots: Vec::new(),
            reset_pending: false,
            emcy_gate: std::collections::BTreeMap::new(),
            tilted: (plan.bus.joint_sensors == kinematics::JointSensors::Inclinometers)
                .then(|| (crate::inclinometers::JointsFromSlopes::new(robot), None)),
        };
        me.outbox.push_back(reset);
        Ok(me)
    }

    /// Whether every node is operational and none has fallen out.
    pub fn running(&self) -> bool {
        matches!(self.phase, BusPhase::Running)
    }

    /// Frames to put on the bus, oldest first.
    pub fn take_frames(&mut self) -> impl Iterator<Item = CanFrame> + '_ {
        self.outbox.drain(..)
    }

    /// What happened since the last call, oldest first.
    pub fn take_events(&mut self) -> impl Iterator<Item = BusEvent> + '_ {
        self.events.drain(..)
    }

    fn index_of(&self, node: u8) -> Option<usize> {
        self.plan.nodes.iter().position(|n| n.node == node)
    }

    /// Takes one frame from the bus at `now`.
    pub fn on_frame(&mut self, f: &CanFrame, now: u64) {
        if let BusPhase::Booting(boot) = &mut self.phase {
            let out = &mut self.outbox;
            boot.on_frame(f, now, &mut |g| out.push_back(g));
            self.finish_boot(now);
            return;
        }
        for boot in &mut self.reboots {
            let out = &mut self.outbox;
            boot.on_frame(f, now, &mut |g| out.push_back(g));
        }
        if let Some(heard) = self.monitor.on_frame(f, now) {
            self.on_heartbeat(heard.node, heard.state);
            if heard.state == NodeState::BootUp {
                self.boot_again(heard.node, now);
            }
        }
        match Emergency::decode(f) {
            Ok(Some(emcy)) if self.emergency_passes(emcy.node, now) => {
                let role = self.role_name(emcy.node);
                self.events.push_back(BusEvent::Emergency { role, emcy });
            }
            Ok(Some(_)) => {}
            Ok(None) => {}
            Err(error) => self.events.push_back(BusEvent::BadEmergency(error)),
        }
        self.on_tpdo(f, now);
    }

    /// Whether an emergency of `node` at `now` is passed on: the first [`EMCY_PER_S`] of each
    /// second are; the rest are counted, and said as a storm when the second ends.
    fn emergency_passes(&mut self, node: u8, now: u64) -> bool {
        self.end_storms(now);
        let (_, passed, withheld) = self.emcy_gate.entry(node).or_insert((now, 0, 0));
        if *passed < EMCY_PER_S {
            *passed += 1;
            return true;
        }
        *withheld += 1;
        false
    }

    /// Ends every emergency window a second old, saying each storm it withheld.
    fn end_storms(&mut self, now: u64) {
        let ended: Vec<(u8, u64)> = self
            .emcy_gate
            .iter()
            .filter(|(_, (start, _, _))| now.saturating_sub(*start) >= 1_000_000)
            .map(|(node, (_, _, withheld))| (*node, *withheld))
            .collect();
        for (node, withheld) in ended {
            self.emcy_gate.remove(&node);
            if withheld > 0 {
                let role = self.role_name(node);
                self.events.push_back(BusEvent::EmergencyStorm {
                    node,
                    role,
                    withheld,
                });
            }
        }
    }

    fn role_name(&self, node: u8) -> String {
        self.plan
            .bus
            .describe(node)
            .unwrap_or_else(|| "not on the plan".into())
    }

    fn on_heartbeat(&mut self, node: u8, state: NodeState) {
        let Some(k) = self.index_of(node) else { return };
        let seen = &mut self.seen[k];
        seen.silent = false;
        let operational = state == NodeState::Operational;
        if seen.operational && !operational {
            let role = self.role_name(node);
            self.events
                .push_back(BusEvent::NotOperational { node, role, state });
        }
        self.seen[k].operational = operational;
    }

    /// A node's boot-up while the bus runs (it was powered off, or reset itself): it has lost
    /// its configuration, so it is booted again on its own (identity and profile checked,
    /// configured, started) while the machine holds on its fault.
    fn boot_again(&mut self, node: u8, now: u64) {
        let plans = self.plan.boot_plans();
        let Some(plan) = plans.into_iter().find(|p| p.node == node) else {
            return;
        };
        self.reboots.retain(|b| b.step(node).is_none());
        let out = &mut self.outbox;
        if let Ok(boot) = Boot::after_boot_up(plan, self.timeouts, now, &mut |g| out.push_back(g)) {
            let role = self.role_name(node);
            self.events.push_back(BusEvent::BootedAgain { node, role });
            self.reboots.push(boot);
        }
    }

    /// The re-boots that have ended: an operational node watched again and awaited for its
    /// values, a failed one (another device's identity, a refused write) said and left out.
    fn finish_reboots(&mut self, now: u64) {
        let (done, going): (Vec<_>, Vec<_>) = self.reboots.drain(..).partition(|b| b.finished());
        self.reboots = going;
        for boot in done {
            let Some(p) = self.plan.nodes.iter().find(|n| boot.step(n.node).is_some()) else {
                continue;
            };
            let (node, role) = (p.node, self.role_name(p.node));
            if let Some(e) = boot.failures().next() {
                self.events.push_back(BusEvent::BootFailed(e));
                continue;
            }
            if let Some(k) = self.index_of(node) {
                self.monitor.watch(node, self.plan.bus.heartbeat_ms, now);
                self.seen[k] = NodeSeen {
                    operational: true,
                    ..NodeSeen::default()
                };
            }
            let boot_us = boot.boot_time_us(node).unwrap_or(0);
            self.events.push_back(BusEvent::Rebooted {
                node,
                role,
                boot_us,
            });
        }
    }

    /// A cylinder drive's pressures TPDO: its port pressures into what the sensors read.
    fn on_pressures(&mut self, f: &CanFrame) -> bool {
        let found = self
            .plan
            .nodes
            .iter()
            .find_map(|n| match (n.role, &n.pressures) {
                (Role::CylinderValve(c), Some(p)) if p.cob_id == f.id => Some((n.node, c, p)),
                _ => None,
            });
        let Some((node, c, pdo)) = found else {
            return false;
        };
        let mut v = [0u32; MAX_ENTRIES];
        if let Err(error) = pdo.unpack(f, &mut v) {
            let role = self.role_name(node);
            self.events
                .push_back(BusEvent::BadPdo { node, role, error });
            return true;
        }
        let step = self.plan.bus.pressure_step_pa;
        let axis = &mut self.sensed.state.axes[c];
        axis.pressure_a_pa = f64::from(v[0] as u16 as i16) * step;
        axis.pressure_b_pa = f64::from(v[1] as u16 as i16) * step;
        true
    }

    /// A TPDO from a planned node: what its sensors read, or its drive's state.
    fn on_tpdo(&mut self, f: &CanFrame, now: u64) {
        if self.on_pressures(f) {
            return;
        }
        let Some(k) = self.plan.nodes.iter().position(|n| n.tpdo.cob_id == f.id) else {
            return;
        };
        let planned: &PlannedNode = &self.plan.nodes[k];
        let mut v = [0u32; MAX_ENTRIES];
        if let Err(error) = planned.tpdo.unpack(f, &mut v) {
            let (node, role) = (planned.node, self.role_name(planned.node));
            self.events
                .push_back(BusEvent::BadPdo { node, role, error });
            return;
        }
        self.seen[k].tpdo_us = Some(now);
        self.seen[k].stale = false;
        if !self.ever_measured {
            self.ever_measured = self.seen.iter().all(|s| s.tpdo_us.is_some());
        }
        let bus = &self.plan.bus;
        let st = &mut self.sensed.state;
        match planned.role {
            Role::CylinderValve(_) | Role::SwingValve => {
                let state = DriveState::from_status(v[0] as u16);
                let spool = f64::from(v[1] as u16 as i16) / f64::from(cia408::SPOOL_FULL_SCALE);
                if let Role::CylinderValve(c) = planned.role {
                    st.axes[c].spool = spool;
                }
                if self.seen[k].drive != Some(state) && state.is_fault() {
                    let (node, role) = (planned.node, self.role_name(planned.node));
                    self.events
                        .push_back(BusEvent::DriveState { node, role, state });
                }
                self.seen[k].drive = Some(state);
            }
            Role::StrokeEncoder(c) => {
                st.axes[c].stroke_m = f64::from(v[0] as i32) * bus.stroke_step_m;
                st.axes[c].speed_m_s = f64::from(v[1] as u16 as i16) * bus.stroke_speed_step_m_s;
            }
            Role::Inclinometer(k) => {
                let rad =
                    |v: u32| (f64::from(v as u16 as i16) * bus.inclinometer_step_deg).to_radians();
                if let Some((t, refused)) = &mut self.tilted
                    && let Some(derived) = t.take(k, (rad(v[0]), rad(v[1])), st, now)
                {
                    let why = derived.err().map(|e| e.to_string());
                    if let Some(said) = why.clone().filter(|w| Some(w) != refused.as_ref()) {
                        self.events.push_back(BusEvent::Inclination(said));
                    }
                    *refused = why;
                }
            }
            Role::SwingEncoder => {
                let per_rev = f64::from(bus.swing_counts_per_rev);
                st.swing_rad = f64::from(v[0] as i32) * core::f64::consts::TAU / per_rev;
                st.swing_rate_rad_s = f64::from(v[1] as u16 as i16) * bus.swing_speed_step_rad_s;
            }
        }
    }

    /// Once the boot has finished: running if every node came up, failed (and said why)
    /// otherwise; every node's heartbeat watched from now on.
    fn finish_boot(&mut self, now: u64) {
        let BusPhase::Booting(boot) = &self.phase else {
            return;
        };
        if !boot.finished() {
            return;
        }
        let failures: Vec<BootError> = boot.failures().collect();
        if failures.is_empty() {
            for (k, n) in self.plan.nodes.iter().enumerate() {
                self.monitor.watch(n.node, self.plan.bus.heartbeat_ms, now);
                self.seen[k].operational = true;
            }
            self.phase = BusPhase::Running;
            self.running_since_us = now;
            let boot_us = now.saturating_sub(self.started_us);
            self.events.push_back(BusEvent::Operational { boot_us });
        } else {
            self.events
                .extend(failures.into_iter().map(BusEvent::BootFailed));
            self.phase = BusPhase::Failed;
        }
    }

    /// Time passing: the boot's timeouts, silent nodes and stale sensors, and the master's own
    /// heartbeat when due.
    pub fn poll(&mut self, now: u64) {
        if let BusPhase::Booting(boot) = &mut self.phase {
            let out = &mut self.outbox;
            boot.poll(now, &mut |g| out.push_back(g));
            self.finish_boot(now);
        }
        if now >= self.next_heartbeat_us {
            let period_us = u64::from(self.plan.bus.master_heartbeat_ms) * 1000;
            self.next_heartbeat_us = now + period_us;
            let state = if self.running() {
                NodeState::Operational
            } else {
                NodeState::PreOperational
            };
            self.outbox
                .push_back(nmt::heartbeat(self.plan.bus.master_node, state));
        }
        self.end_storms(now);
        if !self.running() {
            return;
        }
        for boot in &mut self.reboots {
            let out = &mut self.outbox;
            boot.poll(now, &mut |g| out.push_back(g));
        }
        self.finish_reboots(now);
        let silent: Vec<(u8, u64)> = self.monitor.silent(now).collect();
        for (node, silent_us) in silent {
            let Some(k) = self.index_of(node) else {
                continue;
            };
            if !self.seen[k].silent {
                self.seen[k].silent = true;
                let role = self.role_name(node);
                self.events.push_back(BusEvent::Silent {
                    node,
                    role,
                    silent_us,
                });
            }
        }
        let stale_us = STALE_PERIODS * u64::from(self.plan.bus.sync_period_ms) * 1000;
        for (k, n) in self.plan.nodes.iter().enumerate() {
            let last_us = self.seen[k].tpdo_us.unwrap_or(self.running_since_us);
            let since_us = now.saturating_sub(last_us);
            if since_us > stale_us && !self.seen[k].stale {
                self.seen[k].stale = true;
                let (node, role) = (n.node, self.role_name(n.node));
                self.events.push_back(BusEvent::Stale {
                    node,
                    role,
                    since_us,
                });
            }
        }
    }

    /// The faults that stand now, one per node and kind, as the link names them: silent,
    /// values stopped, not operational, a drive in a fault state (its status bits), a failed
    /// boot (every planned node, when the boot failed).
    pub fn standing(&self) -> Vec<NodeFault> {
        use wire::protocol::machine_fault as what;
        let mut out = Vec::new();
        for (n, s) in self.plan.nodes.iter().zip(&self.seen) {
            let mut push = |what, code| {
                out.push(NodeFault {
                    node: n.node,
                    what,
                    code,
                })
            };
            if matches!(self.phase, BusPhase::Failed) {
                push(what::BOOT, 0);
                continue;
            }
            if !self.running() {
                continue;
            }
            if s.silent {
                push(what::SILENT, 0);
            }
            if s.stale {
                push(what::STALE, 0);
            }
            if !s.operational {
                push(what::NOT_OPERATIONAL, 0);
            }
            if let Some(d) = s.drive.filter(|d| d.is_fault()) {
                push(what::DRIVE_FAULT, d.status());
            }
        }
        out
    }

    /// Whether every node has sent its values at least once since the bus came up: before,
    /// what the master holds for them was never measured, and no telemetry may say it was.
    pub fn has_measured(&self) -> bool {
        self.ever_measured
    }

    /// Whether anything on the bus keeps the machine from moving.
    fn node_fault(&self) -> bool {
        !self.running()
            || self.seen.iter().any(|s| {
                // Until its first values have come, what the master holds for a sensor is
                // nothing it measured.
                s.silent
                    || s.stale
                    || s.tpdo_us.is_none()
                    || !s.operational
                    || s.drive.is_some_and(DriveState::is_fault)
            })
    }

    /// A valve drive's spool setpoint (±16384 = ±100 %) for its share of `valves`.
    fn spool_setpoint(valves: &ValveCommand, role: Role, swing_max_rad_s: f64) -> i16 {
        let fraction = match role {
            Role::CylinderValve(c) => valves.spools[c],
            Role::SwingValve => valves.swing_rate_rad_s / swing_max_rad_s.max(1e-9),
            Role::StrokeEncoder(_) | Role::SwingEncoder | Role::Inclinometer(_) => 0.0,
        };
        let full = f64::from(cia408::SPOOL_FULL_SCALE);
        (fraction.clamp(-1.0, 1.0) * full).round() as i16
    }
}

impl Devices for CanopenDevices<'_> {
    /// What the last TPDOs said; the caller's [`CanopenDevices::poll`] keeps time for it.
    fn sense(&mut self, _now_us: u64) -> Sensed {
        let mut sensed = self.sensed;
        if self.node_fault() {
            sensed.faults |= fault_flags::NODE;
        }
        if self
            .tilted
            .as_ref()
            .is_some_and(|(_, refused)| refused.is_some())
        {
            sensed.faults |= fault_flags::SENSOR | fault_flags::NODE;
        }
        sensed
    }

    /// Asks every drive in a fault state to leave it with the next control words; said.
    fn reset_faults(&mut self, _now_us: u64) {
        let drives = self
            .seen
            .iter()
            .filter(|s| s.drive.is_some_and(DriveState::is_fault))
            .count();
        if drives > 0 && self.running() {
            self.reset_pending = true;
            self.events.push_back(BusEvent::FaultReset { drives });
        }
    }

    /// Each valve drive's control word and spool setpoint in its RPDO, then SYNC: the drives
    /// apply them together and every node sends its values. Nothing before the bus runs.
    fn drive(&mut self, mode: DriveMode, valves: &ValveCommand, _now_us: u64) {
        if !self.running() {
            return;
        }
        let demand = match mode {
            DriveMode::Disabled => DriveDemand::Disabled,
            DriveMode::Hold => DriveDemand::Hold,
            DriveMode::Active => DriveDemand::Active,
        };
        // The reset bit for one exchange: a drive resets on its rising edge.
        let reset = std::mem::take(&mut self.reset_pending);
        let word = u32::from(cia408::control_word(demand, reset));
        for n in &self.plan.nodes {
            let Some(rpdo) = &n.rpdo else { continue };
            let spool = if mode == DriveMode::Active {
                Self::spool_setpoint(valves, n.role, self.swing_max_rad_s)
            } else {
                0
            };
            // The plan's PDOs were checked when it was made, so packing cannot fail here.
            if let Ok(frame) = rpdo.pack(&[word, u32::from(spool as u16)]) {
                self.outbox.push_back(frame);
            }
        }
        self.outbox.push_back(nmt::sync());
    }
}
