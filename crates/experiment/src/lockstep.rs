//! The paper's task in simulated time: the scenario's operator, the daemon's control core
//! (predictor, safety, collision guard), the link's delay model both ways and the simulated
//! machine at its site, each at the rate the daemon and the simulator run them, stepped on
//! one virtual clock with no sleeping. A sweep run takes seconds instead of minutes, and the
//! same seed gives the same run.

use collision::Scene;
use control::operator::{OperatorInput, Rearm};
use control::safety::{Reasons, SafetyConfig};
use control::scenario::{Act, Cycle, Scenario};
use control::task::{FirstPlan, SeenWorld, TaskLoop, Trip};
use control::{ControlCore, Displayed};
use kinematics::Robot;
use plant::State;
use robot_sim::site::{SiteMachine, SiteOptions};
use serde::Serialize;
use wire::conditioner::{DelayLine, message_bytes};
use wire::protocol::Message;

use crate::ExperimentError;

/// The daemon's control rate (`[control] rate_hz`), the input thread's poll and the
/// simulator's telemetry rate: as `vcrd run` has them by default.
const CONTROL_PERIOD_US: u64 = 2_000;
const INPUT_PERIOD_US: u64 = 10_000;
const TELEMETRY_PERIOD_US: u64 = 10_000;
/// The robot's clock runs from another origin than the daemon's (the predictor estimates it).
const ROBOT_CLOCK_OFFSET_US: u64 = 1_618_000;
/// Messages one direction of the link may hold (seconds of traffic at the longest delay).
const LINK_CAPACITY: usize = 1 << 16;

/// One run of the task: the display the operator watches and the time it may take.
#[derive(Clone, Debug)]
pub struct TaskRun {
    /// The operator watches the virtual robot (predictor on) or the delayed telemetry.
    pub predictor: bool,
    pub limit_s: f64,
    /// Trips of the task: the first to the scheduled spot, the next back, and so on.
    pub trips: u32,
    /// The site's brick lies off the scenario's, and the virtual world is or is not
    /// registered to the site.
    pub site: Option<SiteRun>,
}

/// A site whose brick lies off the configured place.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SiteRun {
    /// Added to the scenario's brick: dx, dy, dz (m), dyaw (rad).
    pub offset: [f64; 4],
    /// The site's depth sensor registers the world: the operator sees, and the scene holds,
    /// the brick where it is. Off: where the configuration says.
    pub registered: bool,
}

/// The site's depth sensor and its registration on the virtual clock: a frame of the truth
/// at the sensor's rate, its world message through the link's delay.
struct SiteSensing {
    registration: depth::site::SiteRegistration,
    rng: rand::rngs::StdRng,
    messages: DelayLine<depth::message::WorldMessage>,
}

/// What one run did.
#[derive(Clone, Debug, Serialize)]
pub struct TaskOutcome {
    /// From the operator's first input to the last step's end; none when abandoned.
    pub task_time_s: Option<f64>,
    pub completed: bool,
    /// The real brick's distance from the scheduled spot at the end.
    pub brick_error_m: Option<f64>,
    /// Times the stick left rest.
    pub corrections: u32,
    /// The operator's move-and-wait cycles, as they logged them.
    pub cycles: Vec<Cycle>,
    /// Each trip as the operator's loop judged it (the last one's brick error is the
    /// truth's, above).
    pub trips: Vec<Trip>,
    /// Telemetry messages the uplink's full queue dropped, where a radio is modelled.
    pub telemetry_radio_dropped: u64,
}

/// How long the machine is simulated after the task, with the sticks at rest, so that the
/// brick lies where it stays.
const SETTLE_US: u64 = 2_000_000;

/// The operator's side and the machine's, with the link between them.
struct World {
    core: ControlCore,
    machine: SiteMachine,
    /// The scripted operator: its first trip planned once it sees the brick, at once as
    /// configured, or at the first registered world.
    operator: TaskLoop,
    /// The bricks as the operator's display shows them, and whether from the site's depth.
    seen_bricks: Vec<[f64; 4]>,
    registered: bool,
    sensing: Option<SiteSensing>,
    uplink: DelayLine,
    downlink: DelayLine,
    show_predicted: bool,
    /// What the display showed at the last control tick.
    shown: Displayed,
    reasons: Reasons,
    rearm: Rearm,
    started_us: Option<u64>,
    corrections: u32,
    resting: bool,
}

/// The scenario's radio (`[sim.radio]`), where it models one: the commands through the
/// direction to the machine; telemetry and the world message through one uplink queue, as
/// `vcrd run --sim` sends them. Its times are the run's virtual ones.
struct LockstepRadio {
    from_machine: wire::radio::SharedRadio,
    to_machine: wire::radio::SharedRadio,
}

impl LockstepRadio {
    fn new(config: &wire::radio::RadioLinkConfig) -> Result<Self, ExperimentError> {
        let radio = |c: &wire::radio::RadioConfig, which: &str| {
            wire::radio::Radio::new(c.clone())
                .map(wire::radio::Radio::shared)
                .map_err(|e| ExperimentError::Invalid(format!("sim.radio.{which}: {e}")))
        };
        Ok(Self {
            from_machine: radio(&config.from_machine, "from_machine")?,
            to_machine: radio(&config.to_machine, "to_machine")?,
        })
    }

    fn machine_sends<M: Clone>(&self, line: DelayLine<M>) -> DelayLine<M> {
        line.through(self.from_machine.clone())
    }

    fn machine_receives<M: Clone>(&self, line: DelayLine<M>) -> DelayLine<M> {
        line.through(self.to_machine.clone())
    }
}

/// What the world message takes on the air: its encoding in a sealed datagram, as the depth
/// sensor sends it.
fn world_message_bytes(m: &depth::message::WorldMessage) -> usize {
    wire::radio::on_air_bytes(
        depth::message::encode(m).len() + wire::auth::SEALED_DATAGRAM_OVERHEAD,
    )
}

impl World {
    fn new(robot: &Robot, s: &Scenario, run: &TaskRun) -> Result<Self, ExperimentError> {
        let predictor = run.predictor;
        let meshes = assets::Meshes::load(None)?;
        let mut scene = Scene::new(robot, |n| meshes.get(n).cloned())
            .map_err(|e| ExperimentError::Invalid(format!("the collision scene: {e}")))?;
        let [x, y, z, yaw] = s.brick();
        scene.add_brick([x, y, z], yaw);
        let nominal_up = (s.link.delay_ms * 1000.0) as u64;
        let core = ControlCore::new(
            robot.clone(),
            scene,
            SafetyConfig::default(),
            nominal_up,
            State::default(),
        );
        // As `vcrd run --sim` starts it: the description's watchdog, brick mass and noise.
        let d = robot.description();
        let configured = s.brick();
        let differs = collision::site::SiteDifference {
            brick_offsets: run.site.map(|r| r.offset).into_iter().collect(),
            ..Default::default()
        };
        let site = SiteOptions {
            bricks: differs.bricks(&[configured]),
            brick_mass_kg: d.masses.brick_kg,
            ..SiteOptions::default()
        };
        let watchdog_ms = d.controller.watchdog_s * 1e3;
        let machine = SiteMachine::new(robot.clone(), &s.link, &site, watchdog_ms, 1.0)
            .map_err(|e| ExperimentError::Run(e.to_string()))?;
        let imp = s.link.impairment();
        let radio = LockstepRadio::new(&s.link.radio)?;
        let sensing = run.site.filter(|r| r.registered).map(|_| SiteSensing {
            registration: depth::site::SiteRegistration::new(
                depth::sensor::DepthSensor::default(),
                depth::raster::SiteModel::generated(robot.clone()),
                &[configured],
            ),
            rng: rand::SeedableRng::seed_from_u64(s.link.seed),
            messages: radio.machine_sends(DelayLine::new(imp, s.link.seed ^ 0xde97, 64)),
        });
        Ok(Self {
            core,
            machine,
            operator: TaskLoop::new(
                s,
                robot,
                Some(run.trips),
                match sensing {
                    None => FirstPlan::AtOnce,
                    Some(_) => FirstPlan::OnRegistration {
                        give_up_s: f64::INFINITY,
                    },
                },
            )?,
            seen_bricks: vec![configured],
            registered: false,
            sensing,
            uplink: radio.machine_receives(DelayLine::new(imp, s.link.seed, LINK_CAPACITY)),
            downlink: radio.machine_sends(DelayLine::new(
                imp,
                s.link.seed ^ 0x5eed_d0e5,
                LINK_CAPACITY,
            )),
            show_predicted: predictor,
            shown: Displayed::default(),
            reasons: Reasons::empty(),
            rearm: Rearm::default(),
            started_us: None,
            corrections: 0,
            resting: true,
        })
    }

    /// The machine: commands that have arrived, one physics step, telemetry when due; then
    /// the telemetry that has reached the operator's side.
    fn machine_step(&mut self, t: u64) {
        let robot_t = t + ROBOT_CLOCK_OFFSET_US;
        while let Some(m) = self.uplink.pop_due(t) {
            self.machine.ctl.on_message(m, robot_t);
        }
        self.machine.ctl.step(robot_t);
        if t.is_multiple_of(TELEMETRY_PERIOD_US) {
            let tel = self.machine.telemetry(robot_t);
            self.downlink
                .push_on_air(t, Message::Telemetry(tel), message_bytes);
        }
        while let Some(m) = self.downlink.pop_due(t) {
            if let Message::Telemetry(tel) = m {
                self.core.on_telemetry(t, &tel);
            }
        }
        self.sense(t, robot_t);
    }

    /// The depth sensor's frame when due, and the registered world that has arrived: its
    /// bricks into the scene and before the operator.
    fn sense(&mut self, t: u64, robot_t: u64) -> Option<()> {
        let s = self.sensing.as_mut()?;
        if t.is_multiple_of(s.registration.sensor.period_us())
            && let Some(q) = self.machine.ctl.joints()
        {
            let r = &mut s.registration;
            let image = r.measure(&q, &self.machine.bricks(), robot_t, &mut s.rng);
            let m = r.frame(&image, &q, self.machine.grasped());
            s.messages.push_on_air(t, m, world_message_bytes);
        }
        while let Some(m) = s.messages.pop_due(t) {
            self.seen_bricks = m.present_poses();
            self.core.set_bricks(&self.seen_bricks);
            self.registered |= m
                .objects
                .iter()
                .any(|o| o.state == depth::world::ObjectState::Registered);
        }
        Some(())
    }

    /// The control thread's tick: the command out, the display updated.
    fn control_tick(&mut self, t: u64) {
        let out = self.core.tick(t);
        if let Some(c) = out.command {
            self.uplink
                .push_on_air(t, Message::Command(c), message_bytes);
        }
        self.reasons = out.decision.reasons;
        self.shown = self.core.displayed(self.show_predicted);
    }

    /// One millisecond: the machine, and the control tick when due.
    fn step(&mut self, t: u64) {
        self.machine_step(t);
        if t.is_multiple_of(CONTROL_PERIOD_US) {
            self.control_tick(t);
        }
    }

    /// The input thread's poll: the operator acts on what the display shows, letting go of
    /// the deadman for a moment when the display asks for a re-press.
    fn input_poll(&mut self, t: u64) -> Option<Act> {
        self.rearm.note(t, self.reasons.intersects(Reasons::REARM));
        let start = *self.started_us.get_or_insert(t);
        let world = SeenWorld {
            bricks: &self.seen_bricks,
            registered: self.registered,
        };
        let act = self.operator.act(
            (t - start) as f64 * 1e-6,
            self.shown.robot.as_ref(),
            &world,
            self.shown.lag_s,
        );
        let input = match act {
            Act::Input(i) | Act::Instant(_, i) => self.rearm.filter(t, i),
            Act::Abandoned(_) | Act::Done => return Some(act),
        };
        let moving = input.rates.iter().any(|r| r.abs() > 1e-9);
        if moving && self.resting {
            self.corrections += 1;
        }
        self.resting = !moving;
        self.core.on_input(t, input);
        None
    }
}

/// Runs the scenario's task once on the virtual clock.
pub fn run_task(
    robot: &Robot,
    s: &Scenario,
    run: &TaskRun,
) -> Result<TaskOutcome, ExperimentError> {
    let mut w = World::new(robot, s, run)?;
    let end_us = (run.limit_s * 1e6) as u64;
    let mut t = 0u64;
    let mut finished = None;
    while t < end_us && finished.is_none() {
        t += robot_sim::STEP_US;
        w.step(t);
        if t.is_multiple_of(INPUT_PERIOD_US) {
            finished = w.input_poll(t);
        }
    }
    let done_us = t;
    // The sticks at rest, the deadman held, while the machine settles.
    while t < done_us + SETTLE_US {
        t += robot_sim::STEP_US;
        w.step(t);
        if t.is_multiple_of(INPUT_PERIOD_US) {
            w.core.on_input(t, OperatorInput::hold());
        }
    }
    let completed = finished == Some(Act::Done);
    let trips = w.operator.trips().to_vec();
    let task_time_s = trips
        .iter()
        .map(|t| t.task_time_s)
        .sum::<Option<f64>>()
        .filter(|_| completed);
    let place = trips
        .last()
        .map_or(nalgebra::Vector3::from(s.place_m), |t| {
            nalgebra::Vector3::from(t.to_m)
        });
    let brick_error_m = w
        .machine
        .bricks()
        .first()
        .map(|b| (nalgebra::Vector3::new(b[0], b[1], b[2]) - place).norm());
    Ok(TaskOutcome {
        task_time_s,
        completed,
        brick_error_m,
        corrections: w.corrections,
        cycles: w.operator.cycles(),
        trips,
        telemetry_radio_dropped: w.downlink.stats().radio_dropped,
    })
}

/// The task on a site whose brick lies off the configured place: registered and not.
#[derive(Clone, Debug, Serialize)]
pub struct OffsetSite {
    pub offset: [f64; 4],
    pub registered: TaskOutcome,
    pub configured: TaskOutcome,
    /// Each placed within the scenario's tolerance.
    pub registered_placed: bool,
    pub configured_placed: bool,
}

/// The site offsets the experiment's report tries: 40 mm along the brick and 3° (the fingers
/// still close on it, off its middle), and 35 mm across it (they close beside it).
pub const OFFSETS: [[f64; 4]; 2] = [[0.0, 0.0, 0.04, 0.05], [0.035, 0.0, 0.0, 0.0]];

/// Runs the task at each offset, with the predictor, registered and not.
pub fn offset_sites(robot: &Robot, s: &Scenario) -> Result<Vec<OffsetSite>, ExperimentError> {
    let tolerance = s.tolerances.brick_error_m;
    let placed = |o: &TaskOutcome| o.completed && o.brick_error_m.is_some_and(|e| e <= tolerance);
    OFFSETS
        .iter()
        .map(|offset| {
            let outcome = |registered| {
                let site = Some(SiteRun {
                    offset: *offset,
                    registered,
                });
                run_task(
                    robot,
                    s,
                    &TaskRun {
                        predictor: true,
                        limit_s: 120.0,
                        trips: 1,
                        site,
                    },
                )
            };
            let (registered, configured) = (outcome(true)?, outcome(false)?);
            Ok(OffsetSite {
                offset: *offset,
                registered_placed: placed(&registered),
                configured_placed: placed(&configured),
                registered,
                configured,
            })
        })
        .collect()
}
