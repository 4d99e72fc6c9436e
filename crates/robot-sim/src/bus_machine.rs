//! The simulated machine behind a CANopen bus: its valve drives and encoders as nodes
//! ([`crate::nodes`]) with the plant behind them, as the description's `[bus]` numbers them.
//! The encoders measure the plant's strokes and swing; the plant's valves open as the drives
//! hold their spools. And the whole chain in lockstep on a virtual clock ([`BusChain`]): the
//! onboard controller and its CANopen master, the bus, the nodes and the plant, no sleeping.

use canopen::CanFrame;
use canopen::boot::{BootError, Timeouts};
use kinematics::BusDescription;
use kinematics::inclination::{Inclinations, Tilt};
use onboard::bus_plan::BusPlan;
use onboard::canopen_devices::{BusEvent, CanopenDevices};
use onboard::{Controller, SimEnableLine, WithEnable};
use plant::ValveCommand;
use wire::protocol::{Message, Telemetry};

use crate::nodes::{NodeKind, SimNode};
use crate::{InProcessMachine, STEP_US, SimRobot};

/// The plant and the nodes on its bus.
#[derive(Debug)]
pub struct BusMachine {
    pub machine: InProcessMachine,
    /// Valve drives (boom, arm, wrist, gripper, swing), then encoders (the four strokes, swing).
    pub nodes: Vec<SimNode>,
    bus: BusDescription,
    swing_max_rad_s: f64,
    /// The sensors' noise (the description's, scaled; 0: none) and its draws.
    pub noise: f64,
    rng: rand::rngs::StdRng,
    /// The chassis's tilt on the site, which the inclinometers feel.
    pub tilt: Tilt,
    /// Each inclinometer's error on its long axis (boom, arm, wrist, chassis): what an
    /// integrator zeroes with the vendor's tool, or a sensor come loose.
    pub inclinometer_offset_rad: [f64; 4],
}

/// What kind of device node `node` of `bus` is.
fn kind_of(bus: &BusDescription, node: u8) -> NodeKind {
    if bus.valve_nodes.contains(&node) || node == bus.swing_valve_node {
        NodeKind::Valve
    } else if bus.stroke_encoder_nodes.contains(&node) {
        NodeKind::LinearEncoder
    } else if node == bus.swing_encoder_node {
        NodeKind::RotaryEncoder
    } else {
        NodeKind::Inclinometer
    }
}

impl BusMachine {
    /// The nodes the description's bus names, each as it powers on, in front of `machine`.
    pub fn new(machine: InProcessMachine) -> Self {
        let bus = machine.robot.description().bus;
        let swing_max_rad_s = machine.params.swing.max_speed_rad_s;
        let nodes = bus
            .nodes()
            .into_iter()
            .filter_map(|n| SimNode::new(n, kind_of(&bus, n)))
            .collect();
        Self {
            machine,
            nodes,
            bus,
            swing_max_rad_s,
            noise: 1.0,
            rng: rand::SeedableRng::seed_from_u64(0x5eed),
            tilt: Tilt::default(),
            inclinometer_offset_rad: [0.0; 4],
        }
    }

    /// The node with id `node`.
    pub fn node_mut(&mut self, node: u8) -> Option<&mut SimNode> {
        self.nodes.iter_mut().find(|n| n.node == node)
    }

    /// What the sensors see now, with their noise, set in the nodes before a SYNC samples
    /// them: each drive its spool (and a cylinder's its pressures), each encoder its stroke or
    /// the swing, each inclinometer its link's or the chassis's slopes.
    fn measure(&mut self) {
        let c = self.machine.robot.description().controller;
        let st = crate::sensor_reading(&self.machine.state, &c, self.noise, &mut self.rng);
        let slopes = self.slopes();
        let b = self.bus;
        for n in &mut self.nodes {
            let id = n.node;
            if let Some(k) = b.valve_nodes.iter().position(|v| *v == id) {
                let a = st.axes[k];
                n.report_spool(a.spool);
                n.report_pressures(a.pressure_a_pa, a.pressure_b_pa, b.pressure_step_pa);
            } else if id == b.swing_valve_node {
                n.report_spool(st.swing_rate_rad_s / self.swing_max_rad_s.max(1e-9));
            } else if let Some(k) = b.stroke_encoder_nodes.iter().position(|e| *e == id) {
                let a = st.axes[k];
                n.measure(a.stroke_m, a.speed_m_s, b.stroke_speed_step_m_s);
            } else if id == b.swing_encoder_node {
                n.measure(st.swing_rad, st.swing_rate_rad_s, b.swing_speed_step_rad_s);
            } else if let Some(k) = b.inclinometer_nodes.iter().position(|i| *i == id)
                && let Some(s) = slopes
            {
                let (long, lateral) = if k < 3 { s.links[k] } else { s.chassis };
                n.measure_slopes(long, lateral);
            }
        }
    }

    /// What the inclinometers' sensing elements read, with their noise; None on a bus without
    /// them, or where the plant's strokes close no linkage.
    fn slopes(&mut self) -> Option<Inclinations> {
        if self.bus.joint_sensors != kinematics::JointSensors::Inclinometers {
            return None;
        }
        let robot = &self.machine.robot;
        let st = &self.machine.state;
        let a = kinematics::ActuatorPositions {
            swing_rad: st.swing_rad,
            strokes_m: core::array::from_fn(|k| st.axes[k].stroke_m),
        };
        let m = robot.joints_from_actuators(&a).ok()?;
        let mut s = robot.inclinations(&m, self.tilt);
        let sigma = self.bus.inclinometer_noise_deg.to_radians() * self.noise;
        let mut noisy = |v: &mut f64| {
            *v += sigma * (2.0 * rand::Rng::random::<f64>(&mut self.rng) - 1.0) * 3f64.sqrt();
        };
        noisy(&mut s.chassis.0);
        noisy(&mut s.chassis.1);
        for l in &mut s.links {
            noisy(&mut l.0);
            noisy(&mut l.1);
        }
        let [boom, arm, wrist, chassis] = self.inclinometer_offset_rad;
        for (l, offset) in s.links.iter_mut().zip([boom, arm, wrist]) {
            l.0 += offset;
        }
        s.chassis.0 += chassis;
        Some(s)
    }

    /// A frame on the bus at `now`: every node hears it; `send` gets what they answer.
    pub fn on_frame(&mut self, f: &CanFrame, now: u64, send: &mut impl FnMut(CanFrame)) {
        if f.id == canopen::cob::SYNC && f.len == 0 {
            self.measure();
        }
        for n in &mut self.nodes {
            n.on_frame(f, now, send);
        }
    }

    /// Time passing: the nodes' heartbeats.
    pub fn poll(&mut self, now: u64, send: &mut impl FnMut(CanFrame)) {
        for n in &mut self.nodes {
            n.poll(now, send);
        }
    }

    /// One physics step of `dt`, each valve where its drive holds it.
    pub fn step(&mut self, dt: f64) {
        let spools: [f64; 5] = core::array::from_fn(|k| self.nodes[k].spool());
        self.machine.valves = ValveCommand {
            spools: [spools[0], spools[1], spools[2], spools[3]],
            swing_rate_rad_s: spools[4] * self.swing_max_rad_s,
        };
        self.machine.step(dt);
    }
}

/// The chain in lockstep: controller and master at the SYNC period, bus, nodes, plant at the
/// physics step. Frames cross the bus within the step they are sent in.
#[derive(Debug)]
pub struct BusChain<'a> {
    pub controller: Controller,
    pub master: CanopenDevices<'a>,
    pub machine: BusMachine,
    /// The hardware enable output beside the bus.
    pub enable: SimEnableLine,
    pub now_us: u64,
    next_sync_us: u64,
    /// Everything the master said, oldest first.
    pub events: Vec<BusEvent>,
    /// The onboard computer dead (hung, powered off): from this instant the controller and
    /// its master send nothing and hear nothing; the nodes go on alone.
    pub master_dead: bool,
    /// What the nodes sent while the master was dead, with when.
    pub unheard: Vec<(u64, CanFrame)>,
}

impl<'a> BusChain<'a> {
    /// The simulated robot's machine and controller put behind the bus of `plan`, booting.
    pub fn new(sim: SimRobot, plan: &'a BusPlan) -> Result<Self, BootError> {
        let swing_max = sim.machine.params.swing.max_speed_rad_s;
        let master =
            CanopenDevices::start(plan, &sim.machine.robot, Timeouts::default(), swing_max, 0)?;
        Ok(Self {
            controller: sim.controller,
            master,
            machine: BusMachine::new(sim.machine),
            enable: SimEnableLine::default(),
            now_us: 0,
            next_sync_us: 0,
            events: Vec::new(),
            master_dead: false,
            unheard: Vec::new(),
        })
    }

    /// Carries frames both ways until the bus is quiet.
    fn exchange(&mut self) {
        let now = self.now_us;
        for _ in 0..64 {
            let down: Vec<CanFrame> = self.master.take_frames().collect();
            let mut up = Vec::new();
            for f in &down {
                self.machine.on_frame(f, now, &mut |g| up.push(g));
            }
            self.machine.poll(now, &mut |g| up.push(g));
            if down.is_empty() && up.is_empty() {
                break;
            }
            for f in &up {
                self.master.on_frame(f, now);
            }
        }
        self.events.extend(self.master.take_events());
    }

    /// One physics step: the master's time, a control tick when SYNC is due, the plant.
    pub fn step(&mut self) {
        if self.master_dead {
            let (now, unheard) = (self.now_us, &mut self.unheard);
            self.machine.poll(now, &mut |f| unheard.push((now, f)));
            self.machine.step(STEP_US as f64 * 1e-6);
            self.now_us += STEP_US;
            return;
        }
        self.master.poll(self.now_us);
        self.exchange();
        if self.now_us >= self.next_sync_us {
            let period_us = u64::from(self.machine.bus.sync_period_ms) * 1000;
            self.next_sync_us += period_us;
            let mut devices = WithEnable::new(&mut self.master, &mut self.enable);
            self.controller.run(&mut devices, self.now_us);
            self.exchange();
        }
        self.machine.step(STEP_US as f64 * 1e-6);
        self.now_us += STEP_US;
    }

    /// A new onboard computer (or the old one restarted) in place of a dead one: a fresh
    /// controller's master boots the bus from its reset; the controller keeps its state.
    pub fn restart_master(&mut self, plan: &'a BusPlan) -> Result<(), BootError> {
        let swing_max = self.machine.machine.params.swing.max_speed_rad_s;
        let robot = &self.machine.machine.robot;
        self.master =
            CanopenDevices::start(plan, robot, Timeouts::default(), swing_max, self.now_us)?;
        self.master_dead = false;
        Ok(())
    }

    /// Powers node `node` on again: its boot-up goes out on the bus at once.
    pub fn power_on(&mut self, node: u8) {
        let now = self.now_us;
        let mut up = Vec::new();
        if let Some(n) = self.machine.node_mut(node) {
            n.power_on(now, &mut |f| up.push(f));
        }
        for f in &up {
            self.master.on_frame(f, now);
        }
    }

    /// Steps until `until_us`.
    pub fn run_until(&mut self, until_us: u64) {
        while self.now_us < until_us {
            self.step();
        }
    }

    /// Steps until `done` holds or `limit_us` has passed: whether it held.
    pub fn run_until_true(&mut self, limit_us: u64, mut done: impl FnMut(&Self) -> bool) -> bool {
        let end = self.now_us + limit_us;
        while self.now_us < end {
            if done(self) {
                return true;
            }
            self.step();
        }
        done(self)
    }

    pub fn on_message(&mut self, m: Message) {
        self.controller.on_message(m, self.now_us);
    }

    /// Telemetry now, of what the bus's sensors read.
    pub fn telemetry(&mut self) -> Telemetry {
        use onboard::Devices as _;
        let sensed = self.master.sense(self.now_us);
        self.controller.telemetry(self.now_us, &sensed)
    }
}
