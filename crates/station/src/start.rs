//! Starting the station: what the configuration names is loaded, the outputs, the window and
//! the link opened, and the link, input and control threads started with their queues.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, sync_channel};
use std::sync::{Arc, Mutex};

use collision::Scene;
use config::{Config, InputKind, TransportKind};
use control::ControlCore;
use control::operator::{InputQueue, OperatorInput, Script};
use control::records::RecordSender;
use control::scenario::Scenario;
use control::stats::Samples;
use control::task::{FirstPlan, TaskLoop};
use kinematics::Robot;
use plant::State;
use robot_sim::site::SiteWatch;
use wire::MonotonicClock;
use wire::protocol::Telemetry;

use crate::control_loop::Rates;
use crate::error::Context as _;
use crate::input::InputSource;
use crate::outputs::Outputs;
use crate::sim::{SimThread, TruthTail};
use crate::status::{ControlStatus, MetricsFeed};
use crate::{RunOptions, STOP, control_loop, input, link, sim, warn};
use control::records::{Display, DisplayHandoff, Shown};
use window::hud::StatusSlot;

/// A started daemon: its threads, its outputs and what the main thread reads.
pub(crate) struct Running {
    pub(crate) config: Config,
    pub(crate) clock: MonotonicClock,
    pub(crate) outputs: Outputs,
    pub(crate) record: RecordSender,
    pub(crate) window: Option<window::Window>,
    pub(crate) hud_status: StatusSlot,
    pub(crate) sim: Option<(SimThread, TruthTail)>,
    pub(crate) video: Option<site_view::streams::SiteVideo>,
    pub(crate) world: Option<site_view::world_in::SiteWorld>,
    pub(crate) quit: Arc<AtomicBool>,
    pub(crate) link_thread: std::thread::JoinHandle<(u64, wire::LinkStats)>,
    pub(crate) input_thread: std::thread::JoinHandle<()>,
    /// Set when the input source has finished (a script's end).
    pub(crate) input_done: Arc<AtomicBool>,
    pub(crate) control_thread: std::thread::JoinHandle<control_loop::LoopSummary>,
    pub(crate) status_rx: Receiver<ControlStatus>,
    /// What the link thread counts and measures for the summary.
    pub(crate) readings: LinkReadings,
    pub(crate) metrics: Option<(metrics::MetricsServer, MetricsFeed)>,
    pub(crate) service: crate::service::Service,
    pub(crate) cpu_idle: config::CpuIdle,
    /// Held to the end of the run: the kernel drops the request when it is closed.
    pub(crate) _idle_limit: Option<crate::rt::IdleLimit>,
    /// What the robot says of its bus's devices, and that bus, for the status line.
    pub(crate) machine: (link::SharedMachineFaults, kinematics::BusDescription),
    /// What the run goes without, and why (no graphics adapter).
    pub(crate) left_out: Vec<String>,
    /// The scripted task's trips, where the input is one.
    pub(crate) task: Option<input::TaskReport>,
}

/// What the link thread counts and measures for the run's summary: the telemetry taken, each
/// command's time from input to the wire, and (with the simulated machine) each telemetry's
/// one-way delay.
pub(crate) struct LinkReadings {
    pub(crate) telemetry_count: Arc<AtomicU64>,
    pub(crate) wire_latency: Arc<Mutex<Samples>>,
    pub(crate) telemetry_delays: Option<link::TelemetryDelays>,
}

impl LinkReadings {
    fn new(same_clock: bool) -> Self {
        Self {
            telemetry_count: Arc::new(AtomicU64::new(0)),
            wire_latency: Arc::new(Mutex::new(Samples::new(1 << 17))),
            telemetry_delays: same_clock.then(link::TelemetryDelays::default),
        }
    }
}

/// Loads what the configuration names, opens the outputs, the window and the link, and starts
/// the link, input and control threads.
pub(crate) fn start(mut config: Config, options: RunOptions) -> crate::Result<Running> {
    let pattern = stick_pattern(&mut config);
    let robot = config::load_robot(&config)?;
    let left_out = without_graphics(&mut config, &options);
    // What the operator's display shows, for the scripted operator that watches it.
    let display: Display = Arc::new(Mutex::new(Shown::default()));
    let (handoff, hud_status) = (DisplayHandoff::default(), StatusSlot::default());
    let (mut source, task) = input_source(&config, &robot, (&display, &hud_status))?;
    let scene = load_scene(&config, &robot)?;
    let clock = MonotonicClock::new();
    let (input_tx, input_rx) = sync_channel::<(u64, OperatorInput)>(64);
    let inputs = InputQueue::new(input_tx, clock);
    let outputs = Outputs::start(&config, &robot, &inputs)?;
    let video_plan =
        site_view::streams::plan(&config, config.link.transport == TransportKind::Sim)?;
    let live = window::Source::Live {
        handoff: handoff.clone(),
        status: hud_status.clone(),
        video: video_plan.as_ref().map(|p| p.board.clone()),
    };
    let input = window_input(&config, &inputs, pattern);
    let window = open_window(&config, &robot, live, input, options.screenshot)?;
    let record = outputs.sender();
    source
        .iter_mut()
        .for_each(|s| s.attach_recorder(record.clone()));
    let (sim, sim_sensors, transport, reopen) = machine_link(&config, &robot, clock)?;
    let site = (record.clone(), hud_status.clone(), display.clone(), clock);
    let (video, world, world_bricks) =
        site_sensing(&config, &robot, video_plan, sim_sensors, site)?;
    install_stop_signals()?;
    let (idle_limit, idle_hold, cpu_idle) = realtime_setup(&config, options.lock_memory);
    let (tel_tx, tel_rx) = sync_channel::<(u64, Telemetry)>(256);
    let (status_tx, status_rx) = sync_channel::<ControlStatus>(8);
    let quit = Arc::new(AtomicBool::new(false));
    // The simulated machine reads the station's clock: its telemetry's delay is read directly.
    let readings = LinkReadings::new(sim.is_some());
    let (link_latest, bus) = (link::LatestStats::default(), robot.description().bus);
    let machine_faults = link::SharedMachineFaults::default();
    let metrics = start_metrics(&config, &link_latest)?;
    let tap = video
        .as_ref()
        .and_then(site_view::streams::SiteVideo::telemetry_tap);
    let (commands, link_thread) = spawn_link(
        transport,
        link::Ends {
            reopen,
            clock,
            telemetry: tel_tx,
            wire: readings.wire_latency.clone(),
            count: readings.telemetry_count.clone(),
            record: record.clone(),
            latest: link_latest,
            machine_faults: machine_faults.clone(),
            bus,
            video: tap,
            telemetry_delays: readings.telemetry_delays.clone(),
        },
    )?;
    let (input_thread, input_done) = spawn_input(source, inputs, &quit)?;
    let ends = control_loop::ControlEnds {
        clock,
        telemetry: tel_rx,
        inputs: input_rx,
        commands,
        status: status_tx,
        quit: quit.clone(),
        record: record.clone(),
        display,
        handoff: window.is_some().then_some(handoff),
        world: world_bricks,
    };
    let control_thread = spawn_control(&config, (robot, scene), ends, idle_hold)?;
    Ok(Running {
        service: crate::service::Service::from_env(config.status.interval_s),
        config,
        clock,
        outputs,
        record,
        window,
        hud_status,
        sim,
        video,
        world,
        quit,
        link_thread,
        input_thread,
        input_done,
        control_thread,
        status_rx,
        readings,
        metrics,
        cpu_idle,
        _idle_limit: idle_limit,
        machine: (machine_faults, bus),
        left_out,
        task,
    })
}

/// Where the run would render (the window, the simulated cameras and depth sensor, the live
/// view's image) and no graphics adapter exists: says so in one line with what to install and
/// turns off what needs one, so that the run goes on without it. A run that needs the window (a screenshot,
/// keyboard input) keeps it and fails on opening it, with the same reason.
fn without_graphics(config: &mut Config, options: &RunOptions) -> Vec<String> {
    let sim = config.link.transport == TransportKind::Sim;
    let sim_cameras =
        sim && config.video.enabled && config.video.cameras.iter().any(|c| c.sdp.is_none());
    let sim_depth = sim && config.depth.enabled && config.depth.listen.is_empty();
    let window_wanted = config.window.enabled;
    let live_image = config.live.image_hz > 0.0;
    if !(sim_cameras || sim_depth || window_wanted || live_image) {
        return Vec::new();
    }
    let Err(why) = render::graphics_adapter() else {
        return Vec::new();
    };
    let mut left_out = Vec::new();
    if sim_cameras {
        config.video.cameras.retain(|c| c.sdp.is_some());
        left_out.push("the simulated cameras");
    }
    if sim_depth {
        config.depth.enabled = false;
        left_out.push("the simulated depth sensor");
    }
    if live_image {
        config.live.image_hz = 0.0;
        left_out.push("the live view's rendered image");
    }
    if window_wanted && !window_needed(config, options.screenshot.as_deref()) {
        config.window.enabled = false;
        left_out.push("the window");
    }
    if left_out.is_empty() {
        return Vec::new();
    }
    warn(&format!(
        "warning: running without {}: {why}",
        left_out.join(", ")
    ));
    left_out
        .into_iter()
        .map(|what| format!("{what}: no graphics adapter"))
        .collect()
}

/// What the window takes as input: the station's input queue, the keys where the keyboard
/// drives, and the stick-pattern switch it shows.
fn window_input(
    config: &Config,
    inputs: &InputQueue,
    pattern: Option<control::pattern::PatternSwitch>,
) -> window::WindowInput {
    window::WindowInput {
        queue: inputs.clone(),
        keyboard: (config.input.kind == InputKind::Keyboard).then(|| config.input.keyboard.clone()),
        pattern,
    }
}

/// The CPUs' idle requests the configuration asks for (the control thread's pacer holds its
/// own CPU's and lifts it at the end) and, where asked, the process's memory locked.
fn realtime_setup(
    config: &Config,
    lock_memory: bool,
) -> (
    Option<crate::rt::IdleLimit>,
    Option<crate::rt::CpuIdleHold>,
    config::CpuIdle,
) {
    let granted = idle_request(config.control.cpu_idle, config.control.wait);
    if lock_memory && let Err(why) = crate::rt::lock_memory() {
        warn(&format!(
            "warning: --lock-memory: {why}; continuing without it"
        ));
    }
    granted
}

/// The site's cameras and depth sensor on the operator side, each where the configuration
/// has it: the video's receivers, the registered world's receiver and the bricks it sends the
/// control thread; with the simulated robot, their simulated sides.
#[allow(clippy::type_complexity)]
fn site_sensing(
    config: &Config,
    robot: &Robot,
    video_plan: Option<site_view::streams::Plan>,
    sim: Option<site_view::streams::SimSensors>,
    (record, hud, display, clock): (RecordSender, StatusSlot, Display, MonotonicClock),
) -> crate::Result<(
    Option<site_view::streams::SiteVideo>,
    Option<site_view::world_in::SiteWorld>,
    Option<site_view::world_in::FollowedBricks>,
)> {
    let video = video_plan
        .map(|p| {
            let ends = (&record, &display);
            site_view::streams::SiteVideo::start(p, config, robot, sim.clone(), ends, clock)
        })
        .transpose()?;
    if !config.depth.enabled {
        return Ok((video, None, None));
    }
    let uplink = video.as_ref().and_then(|v| v.depth_uplink(config));
    let (w, rx) = site_view::world_in::SiteWorld::start(
        config,
        robot,
        (sim, uplink),
        (record, Some(hud), display, clock),
    )?;
    Ok((video, Some(w), rx))
}

/// The far end of the link: the simulated robot in process (`link.transport = "sim"`), or
/// the configured transport with a way to open it again when it fails.
#[allow(clippy::type_complexity)]
fn machine_link(
    config: &Config,
    robot: &Robot,
    clock: MonotonicClock,
) -> crate::Result<(
    Option<(SimThread, TruthTail)>,
    Option<site_view::streams::SimSensors>,
    Box<dyn transport::Transport>,
    Option<link::Reopen>,
)> {
    if config.link.transport == TransportKind::Sim {
        let (transport, port, key) = sim::sim_link()?;
        // On the station's clock, so that every flow through the radio and the telemetry's
        // times are on one.
        let radio = Some(
            wire::radio::RadioLink::new(&config.sim.radio, clock)
                .map_err(|e| crate::StationError::refused(format!("[sim] radio.{e}")))?,
        );
        let cameras = (config.video.enabled || config.depth.enabled).then(|| {
            site_view::streams::SimSensors {
                watch: SiteWatch::default(),
                key: key.clone(),
                radio: radio.clone(),
            }
        });
        let watch = cameras.as_ref().map(|c| c.watch.clone());
        let (thread, truth) = SimThread::start(
            config,
            robot.clone(),
            (port, key),
            sim::SimSite { watch, radio },
        )?;
        return Ok((
            Some((thread, TruthTail::new(truth))),
            cameras,
            transport,
            None,
        ));
    }
    let reopen: link::Reopen = {
        let config = config.clone();
        Box::new(move || link::open_link(&config, clock))
    };
    Ok((None, None, link::open_link(config, clock)?, Some(reopen)))
}

/// SIGINT and SIGTERM set [`STOP`]: the run then stops the machine and closes.
fn install_stop_signals() -> crate::Result<()> {
    STOP.store(false, Ordering::SeqCst);
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, &STOP).context("installing the signal handlers")?;
    }
    Ok(())
}

/// The `vcr-link` thread, and the queue the control thread sends commands into.
fn spawn_link(
    transport: Box<dyn transport::Transport>,
    ends: link::Ends,
) -> crate::Result<(
    link::CommandQueue,
    std::thread::JoinHandle<(u64, wire::LinkStats)>,
)> {
    let (commands, shared) = link::link(transport, ends, 64);
    let thread = std::thread::Builder::new()
        .name("vcr-link".into())
        .spawn(move || {
            crate::rt::precise_timers();
            link::link_loop(&shared)
        })?;
    Ok((commands, thread))
}

/// The `vcr-input` thread, polling the input source into the queue, and the flag it sets when
/// the source has finished.
fn spawn_input(
    source: Option<Box<dyn InputSource>>,
    inputs: InputQueue,
    quit: &Arc<AtomicBool>,
) -> crate::Result<(std::thread::JoinHandle<()>, Arc<AtomicBool>)> {
    let quit = quit.clone();
    let done = Arc::new(AtomicBool::new(false));
    let finished = done.clone();
    let thread =
        std::thread::Builder::new()
            .name("vcr-input".into())
            .spawn(move || match source {
                Some(source) => input::input_loop(source, &inputs, &quit, &finished),
                // The live server's panels send the input; this thread has nothing to read.
                None => drop(inputs),
            })?;
    Ok((thread, done))
}

/// The deciding core, as the configuration sets its safety and predictor.
fn control_core(config: &Config, robot: Robot, scene: Scene) -> ControlCore {
    let nominal_up = (config.predictor.nominal_one_way_delay_ms * 1000.0) as u64;
    let mut core = ControlCore::new(robot, scene, config.safety, nominal_up, State::default());
    core.predictor.adaptive = config.predictor.adaptive;
    core.predictor.delays.known_offset_us = config.predictor.robot_clock_offset_us;
    core
}

/// The `vcr-control` thread at its priority, pacing the loop as configured.
fn spawn_control(
    config: &Config,
    (robot, scene): (Robot, Scene),
    ends: control_loop::ControlEnds,
    idle_hold: Option<crate::rt::CpuIdleHold>,
) -> crate::Result<std::thread::JoinHandle<control_loop::LoopSummary>> {
    let core = control_core(config, robot, scene);
    let c = &config.control;
    let rates = Rates {
        rate_hz: c.rate_hz,
        status_interval_s: config.status.interval_s,
        record_every: ((c.rate_hz / config.record.state_hz).round() as u64).max(1),
        show_predicted: config.predictor.enabled,
        feedback: config.input.kind == InputKind::Gamepad,
    };
    let rt_priority = (c.rt_priority > 0).then_some(i32::from(c.rt_priority));
    let (wait, spin_margin_us, slice_us) = (c.wait, c.spin_margin_us, c.slice_us);
    Ok(std::thread::Builder::new()
        .name("vcr-control".into())
        .spawn(move || {
            control_priority(rt_priority, slice_us);
            let pacer = crate::rt::Pacer::new(wait, spin_margin_us, idle_hold, &ends.clock);
            control_loop::control_loop(core, ends, rates, pacer)
        })?)
}

/// The calling (control) thread under SCHED_FIFO at `rt_priority`, or else, where asked, with
/// a short slice; each refusal said once, the thread going on at normal priority.
fn control_priority(rt_priority: Option<i32>, slice_us: u64) {
    let fifo = rt_priority.is_some_and(|p| match crate::rt::set_fifo_priority(p) {
        Ok(()) => true,
        Err(why) => {
            warn(&format!(
                "warning: control.rt_priority = {p}: {why}; the control thread runs \
                 at normal priority (grant CAP_SYS_NICE or LimitRTPRIO={p})"
            ));
            false
        }
    });
    if !fifo
        && slice_us > 0
        && let Err(why) = crate::rt::short_slice(slice_us)
    {
        warn(&format!(
            "warning: control.slice_us = {slice_us}: {why}; the kernel's own slices"
        ));
    }
}

/// Whether the run cannot go on without its window: it is to write a screenshot, or the
/// keyboard drives.
fn window_needed(config: &Config, screenshot: Option<&std::path::Path>) -> bool {
    screenshot.is_some() || config.input.kind == InputKind::Keyboard
}

/// Opens the operator's window where the configuration asks and a display exists. Without a
/// display it says so in one line and the run goes on headless, unless the run needs the
/// window (keyboard input, a screenshot).
fn open_window(
    config: &Config,
    robot: &Robot,
    source: window::Source,
    input: window::WindowInput,
    screenshot: Option<std::path::PathBuf>,
) -> crate::Result<Option<window::Window>> {
    if !config.window.enabled {
        return Ok(None);
    }
    let needed = window_needed(config, screenshot.as_deref());
    let title = format!("vcr — {}", robot.description().name);
    crate::rt::raise_autogroup(config.window.nice);
    let options = window::WindowOptions {
        thread_setup: Some(crate::rt::display_priority),
        ..config.window.options(title, config.safety, screenshot)
    };
    match window::start(robot.clone(), options, source, Some(input)) {
        Ok(w) => Ok(Some(w)),
        Err(e) if needed => Err(crate::StationError::refused(format!("the window: {e}"))),
        Err(e) => {
            warn(&format!(
                "window: {e}; running without it (--no-window to say so)"
            ));
            Ok(None)
        }
    }
}

/// The PM QoS requests `mode` asks for, and the mode granted: `system` where the system
/// refuses them (said once) or `mode` asks for none; the control thread's CPU is held only by
/// the sleeping loop (the spinning one never lets it idle).
fn idle_request(
    mode: config::CpuIdle,
    wait: config::WaitMode,
) -> (
    Option<crate::rt::IdleLimit>,
    Option<crate::rt::CpuIdleHold>,
    config::CpuIdle,
) {
    use config::CpuIdle;
    let refused = |name: &str, why: String| {
        warn(&format!(
            "warning: control.cpu_idle = \"{name}\": {why}; the CPUs idle as the system has it"
        ));
        (None, None, CpuIdle::System)
    };
    match mode {
        CpuIdle::System => (None, None, CpuIdle::System),
        CpuIdle::Shallow => match crate::rt::limit_idle_exit(0) {
            Ok(limit) => (Some(limit), None, mode),
            Err(why) => refused("shallow", why),
        },
        CpuIdle::ShallowControlCpu if wait == config::WaitMode::Spin => {
            (None, None, CpuIdle::System)
        }
        CpuIdle::ShallowControlCpu => match crate::rt::CpuIdleHold::open() {
            Ok(hold) => {
                if !hold.lifted_stale.is_empty() {
                    warn(&format!(
                        "note: lifted the idle requests a daemon that is gone left on CPU {:?}",
                        hold.lifted_stale
                    ));
                }
                (None, Some(hold), mode)
            }
            Err(why) => refused("shallow_control_cpu", why),
        },
    }
}

/// The collision scene with the configured bricks.
fn load_scene(config: &Config, robot: &Robot) -> crate::Result<Scene> {
    let meshes = assets::Meshes::load(None)?;
    let mut scene = Scene::new(robot, |n| meshes.get(n).cloned())?;
    for [x, y, z, yaw] in &config.scene.bricks {
        scene.add_brick([*x, *y, *z], *yaw);
    }
    Ok(scene)
}

/// The configured operator input, read on the input thread; `None` where the live server's
/// panels deliver it instead; and where it is a scripted task, where its trips are reported.
/// Loaded before anything starts, so that a bad file costs no recording; the recorder is
/// attached once it runs.
fn input_source(
    config: &Config,
    robot: &Robot,
    (display, hud): (&Display, &StatusSlot),
) -> crate::Result<(Option<BoxedInput>, Option<input::TaskReport>)> {
    if matches!(config.input.kind, InputKind::Scenario | InputKind::Task) {
        let (scenario, trips, first) = task_plan(config)?;
        let task = TaskLoop::new(&scenario, robot, trips, first)?;
        let report = input::TaskReport::default();
        let source = input::TaskSource::new(
            task,
            scenario.tolerances.brick_error_m,
            (display.clone(), hud.clone(), report.clone()),
        );
        let source: BoxedInput = Box::new(input::Rearming::new(source, display.clone()));
        return Ok((Some(source), Some(report)));
    }
    Ok((other_input(config, display)?, None))
}

/// An input source, for the input thread.
type BoxedInput = Box<dyn InputSource>;

/// The inputs that are not a scripted task.
fn other_input(config: &Config, display: &Display) -> crate::Result<Option<BoxedInput>> {
    Ok(match config.input.kind {
        InputKind::Demo => Some(Box::new(input::Rearming::new(
            input::DemoSource,
            display.clone(),
        ))),
        InputKind::Script => {
            let path = &config.input.script;
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {path}"))?;
            let script = Script::from_toml(&text)
                .map_err(|e| crate::StationError::refused(format!("{path}: {e}")))?;
            Some(Box::new(input::Rearming::new(
                input::ScriptSource(script),
                display.clone(),
            )))
        }
        #[cfg(feature = "gamepad")]
        InputKind::Gamepad => {
            let gilrs = gilrs::Gilrs::new().map_err(|e| {
                crate::StationError::refused(format!("opening the gamepad subsystem: {e}"))
            })?;
            Some(Box::new(input::GamepadSource::new(
                gilrs,
                config.input.gamepad.clone(),
                config.control.mode,
                display.clone(),
            )))
        }
        // Refused by `Config::validate`, which says how to build it in.
        #[cfg(not(feature = "gamepad"))]
        InputKind::Gamepad => None,
        // The live server's panels, the ROS node or the window deliver it; the tasks above.
        InputKind::Foxglove
        | InputKind::Ros2
        | InputKind::Keyboard
        | InputKind::Scenario
        | InputKind::Task => None,
    })
}

/// The task the scripted operator works: a scenario once, planned at once as configured (as
/// the experiment runs it); or the station's task (the built-in paper task unless a scenario
/// is named) trip after trip, its first trip planned on the site's registered world where a
/// depth sensor is configured (a few seconds at most).
fn task_plan(config: &Config) -> crate::Result<(Scenario, Option<u32>, FirstPlan)> {
    let path = &config.input.scenario;
    let scenario = if path.is_empty() {
        Scenario::from_toml_str(assets::PAPER_TASK)
            .map_err(|e| crate::StationError::refused(format!("the built-in task: {e}")))?
    } else {
        Scenario::load(std::path::Path::new(path))?
    };
    Ok(match config.input.kind {
        InputKind::Task if config.depth.enabled => (
            scenario,
            None,
            FirstPlan::OnRegistration {
                give_up_s: REGISTRATION_WAIT_S,
            },
        ),
        InputKind::Task => (scenario, None, FirstPlan::AtOnce),
        _ => (scenario, Some(1), FirstPlan::AtOnce),
    })
}

/// How long the task's first trip waits for the site's registered world before it goes by
/// the configured bricks (s): the depth sensor's first frames and the link's delay.
const REGISTRATION_WAIT_S: f64 = 10.0;

/// One stick-pattern switch for every stick input, from `[input] pattern`, and for the
/// window, which shows it and asks for changes, where the input has sticks.
fn stick_pattern(config: &mut Config) -> Option<control::pattern::PatternSwitch> {
    let switch = control::pattern::PatternSwitch::new(config.input.pattern);
    config.input.gamepad.pattern = switch.clone();
    config.live.joy.pattern = switch.clone();
    config.ros2.joy.pattern = switch.clone();
    matches!(
        config.input.kind,
        InputKind::Gamepad | InputKind::Foxglove | InputKind::Ros2
    )
    .then_some(switch)
}

/// The metrics server and the feed that fills it, where the configuration asks for them.
fn start_metrics(
    config: &Config,
    link: &link::LatestStats,
) -> crate::Result<Option<(metrics::MetricsServer, MetricsFeed)>> {
    if !config.metrics.enabled {
        return Ok(None);
    }
    let shared = metrics::SnapshotSlot::default();
    let server = metrics::MetricsServer::start(&config.metrics, shared.clone())?;
    tracing::info!(addr = %server.addr(), "metrics on http://{}/metrics", server.addr());
    let feed = MetricsFeed::new(shared, link.clone(), config.fleet_machine());
    Ok(Some((server, feed)))
}
