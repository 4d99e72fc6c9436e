//! `vcrd run`: the daemon. Named threads behind bounded queues — `vcr-control` (fixed rate,
//! never blocks, never allocates, never waits on IO), `vcr-link` (the transport), `vcr-input`
//! (operator input) — while the main thread prints a status line every second and handles
//! SIGINT/SIGTERM: the machine is brought to a stop, then everything is flushed and closed.
//! With `--sim` the daemon starts the simulated robot itself over a conditioned link.

mod control;
mod input;
mod link;
mod outputs;
mod overlay;
mod sim;
mod status;
mod video;
mod world;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ::control::ControlCore;
use ::control::operator::{InputQueue, OperatorInput, Script};
use ::control::records::{LogLevel, Record, RecordSender};
use ::control::scenario::{Scenario, ScenarioOperator};
use ::control::stats::{Samples, percentiles, rms};
use anyhow::Context as _;
use collision::Scene;
use kinematics::Robot;
use plant::State;
use serde::Serialize;
use wire::protocol::Telemetry;
use wire::{Clock as _, MonotonicClock};

use self::control::{Display, Rates, Shown};
use self::input::InputSource;
use self::outputs::Outputs;
use self::sim::{SimThread, TruthTail};
use self::status::{ControlStatus, MetricsFeed, OutputCounters, status_line};
use crate::config::{Config, DEFAULT_CONFIG, InputKind, TransportKind};
use robot_sim::site::SiteWatch;

/// The predictor at the end of a run.
#[derive(Debug, Serialize)]
pub struct PredictorSummary {
    pub adaptive: bool,
    /// Running RMS of the predicted fingertip's error against the telemetry.
    pub uncertainty_mm: Option<f64>,
    /// Per axis (boom, arm, wrist, gripper, swing): factors on the nominal parameters.
    pub estimates: ::control::identify::Estimates,
}

/// Status lines between handing the allocator's free memory back (ten seconds at the
/// default interval).
const TRIM_EVERY_STATUS: u64 = 10;

/// Set by SIGINT or SIGTERM.
static STOP: AtomicBool = AtomicBool::new(false);

/// What the run did, printed as JSON when it ends.
#[derive(Debug, Serialize)]
pub struct RunSummary {
    pub duration_s: f64,
    pub rate_hz: f64,
    pub ticks: u64,
    pub tick_lateness_us: [f64; 3],
    pub input_to_wire_us: [f64; 3],
    pub commands_sent: u64,
    pub commands_dropped: u64,
    /// Operator inputs refused as corrupt (NaN, out of range), whatever their source.
    pub bad_inputs: u64,
    pub telemetry_received: u64,
    /// Telemetry the plausibility check dropped (duplicates, reordered) or rejected (frozen,
    /// backwards, jumping), and the robot restarts and clock steps it saw.
    pub telemetry_check: ::control::telemetry_check::TelemetryCheckStats,
    pub prediction_error_mm: Option<[f64; 3]>,
    /// What the predictor had learnt of the machine at the end, and its own error estimate.
    pub predictor: Option<PredictorSummary>,
    /// Why the machine was lost during the run (the simulated robot stopped), if it was.
    pub robot_lost: Option<String>,
    pub link: wire::LinkStats,
    pub recording: Option<record::RecorderSummary>,
    pub live_port: Option<u16>,
    /// What the live server's gate refused or slowed: clients beyond the cap, bad tokens,
    /// oversized frames, frames over the rate.
    pub live: Option<live::gate::LiveStats>,
    /// What the ROS 2 node published and took, where it ran.
    pub ros2: Option<ros2::Ros2Stats>,
    /// Each thread's share of one core while the daemon ran (`vcr-control`, `vcr-link`,
    /// `vcr-sim`, …; the main thread is `vcrd`).
    pub cpu_percent: std::collections::BTreeMap<String, f64>,
    /// How the CPUs were let idle: `shallow` only where the PM QoS request was granted.
    pub cpu_idle: crate::rt::CpuIdle,
    /// What the operator's window presented and how fast, where it was open.
    pub display: Option<window::DisplaySummary>,
    /// Each site camera's stream: pictures, bitrate, loss, age; the simulated ones' rendering.
    pub video: Option<Vec<video::CameraSummary>>,
    /// The site's world registered from depth: messages, changes, the bricks at the end.
    pub world: Option<world::WorldSummary>,
}

/// What a run takes besides its configuration.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Stop by itself after this long.
    pub duration_s: Option<f64>,
    pub lock_memory: bool,
    /// Write the window's last presented frame here at the end.
    pub screenshot: Option<std::path::PathBuf>,
}

pub fn run(a: &crate::args::RunArgs) -> anyhow::Result<String> {
    if a.print_default_config {
        return Ok(DEFAULT_CONFIG.trim_end().to_owned());
    }
    let (mut config, _) = crate::config::read(a.config.as_deref())?;
    if a.sim {
        config.link.transport = TransportKind::Sim;
    }
    if let Some(r) = a.rate_hz {
        config.control.rate_hz = r;
    }
    if let Some(p) = &a.record {
        config.record.enabled = true;
        config.record.path = p.display().to_string();
    }
    if a.no_record {
        config.record.enabled = false;
    }
    if a.no_live {
        config.live.enabled = false;
    }
    if a.ros2 {
        config.ros2.enabled = true;
    }
    // Checked once the flags are in: `--ros2` may be what enables it.
    if config.input.kind == InputKind::Ros2 && !config.ros2.enabled {
        anyhow::bail!(
            "configuration: input.kind = \"ros2\" needs [ros2] enabled = true (or --ros2)"
        );
    }
    if let Some(p) = a.live_port {
        config.live.port = p;
    }
    if a.no_window {
        config.window.enabled = false;
    }
    if a.no_video {
        config.video.enabled = false;
    }
    if let Some(p) = a.rt_priority {
        config.control.rt_priority = p;
    }
    if config.input.kind == InputKind::Keyboard && !config.window.enabled {
        anyhow::bail!(
            "configuration: input.kind = \"keyboard\" needs the window ([window] enabled = true, no --no-window)"
        );
    }
    if a.screenshot.is_some() && !config.window.enabled {
        anyhow::bail!("--screenshot needs the window ([window] enabled = true)");
    }
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("configuration: {e}"))?;
    crate::config::check_files(&config)?;
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        anyhow::bail!("--duration {d} must be a positive number of seconds");
    }
    let options = RunOptions {
        duration_s: a.duration,
        lock_memory: a.lock_memory,
        screenshot: a.screenshot.clone(),
    };
    let summary = run_config(config, options)?;
    Ok(serde_json::to_string_pretty(&summary)?)
}

/// Runs the daemon with a checked configuration until SIGINT, `duration_s`, or the end of a
/// scenario.
/// Runs the daemon: starts it, watches it from the main thread until it is asked to stop,
/// then brings the machine to a stop and closes everything.
pub fn run_config(config: Config, options: RunOptions) -> anyhow::Result<RunSummary> {
    let duration_s = options.duration_s;
    let mut running = start(config, options)?;
    let cpu_start = (running.clock.now_us(), crate::rt::thread_cpu_s());
    let watched = running.watch(duration_s);
    let cpu_percent = crate::rt::cpu_percent(
        &cpu_start.1,
        &crate::rt::thread_cpu_s(),
        (running.clock.now_us() - cpu_start.0) as f64 * 1e-6,
    );
    running.stop(watched, cpu_percent)
}

/// A started daemon: its threads, its outputs and what the main thread reads.
struct Running {
    config: Config,
    clock: MonotonicClock,
    outputs: Outputs,
    record: RecordSender,
    window: Option<window::Window>,
    hud_status: window::hud::StatusSlot,
    sim: Option<(SimThread, TruthTail)>,
    video: Option<video::SiteVideo>,
    world: Option<world::SiteWorld>,
    quit: Arc<AtomicBool>,
    link_thread: std::thread::JoinHandle<(u64, wire::LinkStats)>,
    input_thread: std::thread::JoinHandle<()>,
    /// Set when the input source has finished (a script's end).
    input_done: Arc<AtomicBool>,
    control_thread: std::thread::JoinHandle<control::LoopSummary>,
    status_rx: Receiver<ControlStatus>,
    telemetry_count: Arc<AtomicU64>,
    wire_latency: Arc<Mutex<Samples>>,
    metrics: Option<(metrics::MetricsServer, MetricsFeed)>,
    service: crate::service::Service,
    cpu_idle: crate::rt::CpuIdle,
    /// Held to the end of the run: the kernel drops the request when it is closed.
    _idle_limit: Option<crate::rt::IdleLimit>,
    /// What the robot says of its bus's devices, and that bus, for the status line.
    machine: (link::SharedMachineFaults, kinematics::BusDescription),
}

/// Loads what the configuration names, opens the outputs, the window and the link, and starts
/// the link, input and control threads.
fn start(mut config: Config, options: RunOptions) -> anyhow::Result<Running> {
    let pattern = stick_pattern(&mut config);
    let robot = crate::config::load_robot(&config)?;
    // What the operator's display shows, for the scripted operator that watches it.
    let display: Display = Arc::new(Mutex::new(Shown::default()));
    let mut source = input_source(&config, &robot, &display)?;
    let scene = load_scene(&config, &robot)?;
    let clock = MonotonicClock::new();
    let (input_tx, input_rx) = sync_channel::<(u64, OperatorInput)>(64);
    let inputs = InputQueue::new(input_tx, clock);
    let outputs = Outputs::start(&config, &robot, &inputs)?;
    let handoff = ::control::records::DisplayHandoff::default();
    let hud_status = window::hud::StatusSlot::default();
    let video_plan = video::plan(&config, config.link.transport == TransportKind::Sim)?;
    let window = open_window(
        &config,
        &robot,
        window::Source::Live {
            handoff: handoff.clone(),
            status: hud_status.clone(),
            video: video_plan.as_ref().map(|p| p.board.clone()),
        },
        window::WindowInput {
            queue: inputs.clone(),
            keyboard: (config.input.kind == InputKind::Keyboard)
                .then(|| config.input.keyboard.clone()),
            pattern,
        },
        options.screenshot,
    )?;
    let record = outputs.sender();
    if let Some(s) = source.as_mut() {
        s.attach_recorder(record.clone());
    }
    let (sim, sim_sensors, transport, reopen) = machine_link(&config, &robot, clock)?;
    let site = (record.clone(), hud_status.clone(), display.clone(), clock);
    let (video, world, world_bricks) =
        site_sensing(&config, &robot, video_plan, sim_sensors, site)?;
    install_stop_signals()?;
    // The control thread's pacer holds its own CPU's request and lifts it at the end.
    let (idle_limit, idle_hold, cpu_idle) =
        idle_request(config.control.cpu_idle, config.control.wait);
    if options.lock_memory
        && let Err(why) = crate::rt::lock_memory()
    {
        warn(&format!(
            "warning: --lock-memory: {why}; continuing without it"
        ));
    }
    let (tel_tx, tel_rx) = sync_channel::<(u64, Telemetry)>(256);
    let (status_tx, status_rx) = sync_channel::<ControlStatus>(8);
    let quit = Arc::new(AtomicBool::new(false));
    let wire_latency = Arc::new(Mutex::new(Samples::new(1 << 17)));
    let telemetry_count = Arc::new(AtomicU64::new(0));
    let link_latest = link::LatestStats::default();
    let machine_faults = link::SharedMachineFaults::default();
    let bus = robot.description().bus;
    let metrics = start_metrics(&config, &link_latest)?;
    let (commands, link_thread) = spawn_link(
        transport,
        link::Ends {
            reopen,
            clock,
            telemetry: tel_tx,
            wire: wire_latency.clone(),
            count: telemetry_count.clone(),
            record: record.clone(),
            latest: link_latest,
            machine_faults: machine_faults.clone(),
            bus,
            video: video.as_ref().and_then(video::SiteVideo::telemetry_tap),
        },
    )?;
    let (input_thread, input_done) = spawn_input(source, inputs, &quit)?;
    let ends = control::ControlEnds {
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
    let control_thread = spawn_control(
        &config,
        control_core(&config, robot, scene),
        ends,
        idle_hold,
    )?;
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
        telemetry_count,
        wire_latency,
        metrics,
        cpu_idle,
        _idle_limit: idle_limit,
        machine: (machine_faults, bus),
    })
}

/// The site's cameras and depth sensor on the operator side, each where the configuration
/// has it: the video's receivers, the registered world's receiver and the bricks it sends the
/// control thread; with the simulated robot, their simulated sides.
#[allow(clippy::type_complexity)]
fn site_sensing(
    config: &Config,
    robot: &Robot,
    video_plan: Option<video::Plan>,
    sim: Option<video::SimSensors>,
    (record, hud, display, clock): (
        RecordSender,
        window::hud::StatusSlot,
        Display,
        MonotonicClock,
    ),
) -> anyhow::Result<(
    Option<video::SiteVideo>,
    Option<world::SiteWorld>,
    Option<world::FollowedBricks>,
)> {
    let video = video_plan
        .map(|p| video::SiteVideo::start(p, config, robot, sim.clone(), &record, clock))
        .transpose()?;
    if !config.depth.enabled {
        return Ok((video, None, None));
    }
    let (w, rx) = world::SiteWorld::start(config, robot, sim, (record, Some(hud), display, clock))?;
    Ok((video, Some(w), rx))
}

/// The far end of the link: the simulated robot in process (`link.transport = "sim"`), or
/// the configured transport with a way to open it again when it fails.
#[allow(clippy::type_complexity)]
fn machine_link(
    config: &Config,
    robot: &Robot,
    clock: MonotonicClock,
) -> anyhow::Result<(
    Option<(SimThread, TruthTail)>,
    Option<video::SimSensors>,
    Box<dyn transport::Transport>,
    Option<link::Reopen>,
)> {
    if config.link.transport == TransportKind::Sim {
        let (transport, port, key) = sim::sim_link()?;
        let cameras = (config.video.enabled || config.depth.enabled).then(|| video::SimSensors {
            watch: SiteWatch::default(),
            key: key.clone(),
        });
        let watch = cameras.as_ref().map(|c| c.watch.clone());
        let (thread, truth) = SimThread::start(config, robot.clone(), port, key, watch)?;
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
fn install_stop_signals() -> anyhow::Result<()> {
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
) -> anyhow::Result<(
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
) -> anyhow::Result<(std::thread::JoinHandle<()>, Arc<AtomicBool>)> {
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
    core: ControlCore,
    ends: control::ControlEnds,
    idle_hold: Option<crate::rt::CpuIdleHold>,
) -> anyhow::Result<std::thread::JoinHandle<control::LoopSummary>> {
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
            control::control_loop(core, ends, rates, pacer)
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

impl Running {
    /// The main thread until SIGINT/SIGTERM, the run's duration, the input's end or the
    /// window's closing.
    fn watch(&mut self, duration_s: Option<f64>) -> Watched {
        let clock = self.clock;
        let input_done = &self.input_done;
        let window = &self.window;
        let stop = || {
            STOP.load(Ordering::SeqCst)
                || duration_s.is_some_and(|d| clock.now_us() as f64 >= d * 1e6)
                || input_done.load(Ordering::SeqCst)
                || window.as_ref().is_some_and(window::Window::closed)
        };
        let hud = window.as_ref().map(|w| HudFeed {
            slot: &self.hud_status,
            recording: self.outputs.recording_path(),
            window: w,
        });
        let mut metrics_feed = self.metrics.as_mut().map(|(_, f)| (f, &self.outputs));
        let board = self.video.as_ref().map(|v| v.board.clone());
        watch(
            &self.status_rx,
            self.sim.as_mut(),
            board.as_ref(),
            &self.record,
            clock,
            Listeners {
                machine: &self.machine,
                hud,
                service: &mut self.service,
                metrics: metrics_feed.as_mut(),
            },
            stop,
        )
    }

    /// Brings the machine to a stop, then closes everything: the window first, so that its
    /// last frame shows the run as it ended; the recording is finished before a failed
    /// screenshot is reported.
    fn stop(
        self,
        watched: Watched,
        cpu_percent: std::collections::BTreeMap<String, f64>,
    ) -> anyhow::Result<RunSummary> {
        let Running {
            config,
            clock,
            outputs,
            record,
            window,
            sim,
            video,
            world,
            quit,
            link_thread,
            input_thread,
            control_thread,
            telemetry_count,
            wire_latency,
            metrics,
            service,
            cpu_idle,
            ..
        } = self;
        let display = window.map(window::Window::stop).transpose();
        crate::rt::restore_autogroup();
        quit.store(true, Ordering::SeqCst);
        let looped = control_thread.join().unwrap_or_default();
        service.stopping();
        let _ = input_thread.join();
        let (sent, link_stats) = link_thread
            .join()
            .unwrap_or((0, wire::LinkStats::default()));
        let video = video.map(video::SiteVideo::stop);
        let world = world.map(world::SiteWorld::stop);
        if let Some((thread, _)) = sim {
            thread.stop();
        }
        let telemetry_received = telemetry_count.load(Ordering::Relaxed);
        let (metrics_server, mut feed) = metrics.unzip();
        if let Some(f) = feed.as_mut() {
            f.finished(
                looped.ticks,
                telemetry_received,
                sent,
                looped.commands_dropped,
                output_counters(&record, &outputs),
            );
        }
        drop(record);
        let outputs::Finished {
            recording,
            live,
            ros2,
        } = outputs.finish();
        if let Some(m) = metrics_server {
            m.finish(Duration::from_secs_f64(config.metrics.final_scrape_s));
        }
        let display = display.map_err(|e| anyhow::anyhow!("the window: {e}"))?;
        let wire = wire_latency.lock().map(|s| s.sorted()).unwrap_or_default();
        let (w50, w99, wmax) = percentiles(&wire);
        Ok(RunSummary {
            duration_s: clock.now_us() as f64 * 1e-6,
            rate_hz: config.control.rate_hz,
            ticks: looped.ticks,
            tick_lateness_us: looped.lateness_us,
            input_to_wire_us: [w50, w99, wmax],
            commands_sent: sent,
            commands_dropped: looped.commands_dropped,
            bad_inputs: looped.bad_inputs,
            telemetry_check: looped.telemetry_check,
            telemetry_received,
            prediction_error_mm: error_stats(watched.errors),
            predictor: watched.last.map(|s| PredictorSummary {
                adaptive: s.adaptive,
                uncertainty_mm: s.uncertainty_mm,
                estimates: s.estimates,
            }),
            robot_lost: watched.robot_lost,
            link: link_stats,
            recording,
            live_port: live.map(|(p, _)| p),
            live: live.map(|(_, s)| s),
            ros2,
            cpu_percent,
            cpu_idle,
            display,
            video,
            world,
        })
    }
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
) -> anyhow::Result<Option<window::Window>> {
    if !config.window.enabled {
        return Ok(None);
    }
    let needed = screenshot.is_some() || input.keyboard.is_some();
    let title = format!("vcr — {}", robot.description().name);
    crate::rt::raise_autogroup(config.window.nice);
    let options = window::WindowOptions {
        thread_setup: Some(crate::rt::display_priority),
        ..config.window.options(title, config.safety, screenshot)
    };
    match window::start(robot.clone(), options, source, Some(input)) {
        Ok(w) => Ok(Some(w)),
        Err(e) if needed => Err(anyhow::anyhow!("the window: {e}")),
        Err(e) => {
            warn(&format!(
                "window: {e}; running without it (--no-window to say so)"
            ));
            Ok(None)
        }
    }
}

/// Who hears each status report besides the status line: the window's HUD, the service
/// manager and the metrics page.
struct Listeners<'a, 'b> {
    /// What the robot says of its bus's devices, and that bus.
    machine: &'a (link::SharedMachineFaults, kinematics::BusDescription),
    hud: Option<HudFeed<'a>>,
    service: &'a mut crate::service::Service,
    metrics: Option<&'a mut (&'b mut MetricsFeed, &'b Outputs)>,
}

/// What the window's HUD hears from the main thread.
struct HudFeed<'a> {
    slot: &'a window::hud::StatusSlot,
    recording: Option<String>,
    window: &'a window::Window,
}

/// The PM QoS requests `mode` asks for, and the mode granted: `system` where the system
/// refuses them (said once) or `mode` asks for none; the control thread's CPU is held only by
/// the sleeping loop (the spinning one never lets it idle).
fn idle_request(
    mode: crate::rt::CpuIdle,
    wait: crate::rt::WaitMode,
) -> (
    Option<crate::rt::IdleLimit>,
    Option<crate::rt::CpuIdleHold>,
    crate::rt::CpuIdle,
) {
    use crate::rt::CpuIdle;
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
        CpuIdle::ShallowControlCpu if wait == crate::rt::WaitMode::Spin => {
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

/// One line on stderr, for the operator at the console.
fn warn(line: &str) {
    crate::log::line(line);
}

/// The collision scene with the configured bricks.
fn load_scene(config: &Config, robot: &Robot) -> anyhow::Result<Scene> {
    let meshes = assets::Meshes::load(None)?;
    let mut scene = Scene::new(robot, |n| meshes.get(n).cloned())?;
    for [x, y, z, yaw] in &config.scene.bricks {
        scene.add_brick([*x, *y, *z], *yaw);
    }
    Ok(scene)
}

/// The configured operator input, read on the input thread; `None` where the live server's
/// panels deliver it instead. Loaded before anything starts, so that a bad file costs no
/// recording; the recorder is attached once it runs.
fn input_source(
    config: &Config,
    robot: &Robot,
    display: &Display,
) -> anyhow::Result<Option<Box<dyn InputSource>>> {
    Ok(match config.input.kind {
        InputKind::Demo => Some(Box::new(input::Rearming::new(
            input::DemoSource,
            display.clone(),
        ))),
        InputKind::Script => {
            let path = &config.input.script;
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {path}"))?;
            let script = Script::from_toml(&text).map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
            Some(Box::new(input::Rearming::new(
                input::ScriptSource(script),
                display.clone(),
            )))
        }
        #[cfg(feature = "gamepad")]
        InputKind::Gamepad => {
            let gilrs = gilrs::Gilrs::new()
                .map_err(|e| anyhow::anyhow!("opening the gamepad subsystem: {e}"))?;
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
        InputKind::Scenario => {
            let s = Scenario::load(std::path::Path::new(&config.input.scenario))?;
            let operator = ScenarioOperator::new(&s, robot)?;
            Some(Box::new(input::Rearming::new(
                input::ScenarioSource::new(operator, display.clone(), RecordSender::disabled()),
                display.clone(),
            )))
        }
        // The live server's panels, the ROS node or the window deliver it.
        InputKind::Foxglove | InputKind::Ros2 | InputKind::Keyboard => None,
    })
}

/// The main thread while the daemon runs: prints and records each status line, scores the
/// prediction against the simulator's truth, and returns those errors (mm) once `stop` says.
fn watch(
    status_rx: &Receiver<ControlStatus>,
    mut sim: Option<&mut (SimThread, TruthTail)>,
    video: Option<&::video::board::Board>,
    record: &RecordSender,
    clock: MonotonicClock,
    listeners: Listeners<'_, '_>,
    stop: impl Fn() -> bool,
) -> Watched {
    let Listeners {
        machine,
        hud,
        service,
        mut metrics,
    } = listeners;
    let mut errors = Vec::new();
    let mut last = None;
    let mut offset_us: Option<f64> = None;
    let mut robot_lost = None;
    let mut statuses = 0u64;
    while !stop() {
        if let Some((thread, _)) = sim.as_deref_mut()
            && let Some(why) = thread.take_exit()
        {
            // The machine is lost: the link watchdog stops commanding and alarms.
            let line = format!("error: the simulated robot stopped: {why}; the machine is lost");
            warn(&line);
            record.send(Record::Log {
                t_us: clock.now_us(),
                level: LogLevel::Error,
                text: line,
            });
            robot_lost = Some(format!("the simulated robot stopped: {why}"));
        }
        if let Some((_, t)) = sim.as_deref_mut() {
            t.read_new(|sample| {
                // On the daemon's clock: robot time = daemon time + offset.
                if let (Some(off), Some(joints)) = (offset_us, sample.joints) {
                    let t_us = (sample.t_us as f64 - off).max(0.0) as u64;
                    record.send(Record::Truth {
                        t_us,
                        joints,
                        bricks: sample.bricks.clone(),
                        grasped: sample.grasped,
                    });
                }
            });
        }
        if let Ok(s) = status_rx.recv_timeout(Duration::from_millis(50)) {
            last = Some(s);
            offset_us = s.offset_us.or(offset_us);
            if let Some(b) = video {
                b.set_offset_us(offset_us);
            }
            let err = sim.as_deref_mut().and_then(|(_, t)| t.error_mm(&s));
            if let Some(e) = err {
                errors.push(e);
            }
            let mut line = status_line(&s, err);
            if let Some(r) = hud.as_ref().map(|h| h.window.recent()) {
                let photon = r
                    .input_to_photon_ms
                    .map_or_else(|| "?".to_owned(), |ms| format!("{ms:.0} ms"));
                line.push_str(&format!(
                    " | display {:.0} fps, input-to-photon {photon}",
                    r.fps
                ));
            }
            if let Some(why) = &robot_lost {
                line.push_str(&format!(" | machine lost: {why}"));
            }
            if let Ok(mut faults) = machine.0.lock() {
                faults.expire(clock.now_us());
                if !faults.is_empty() {
                    line.push_str(&format!(" | machine: {}", faults.words(&machine.1)));
                }
            }
            log_status(&s, &line);
            service.on_report(s.ticks, s.telemetry, s.link_alarm, &line);
            if let Some((feed, outputs)) = metrics.as_deref_mut() {
                feed.on_status(&s, output_counters(record, outputs), service.ready());
            }
            record.send(Record::Log {
                t_us: s.t_us,
                level: LogLevel::Info,
                text: line,
            });
            statuses += 1;
            if statuses.is_multiple_of(TRIM_EVERY_STATUS) {
                crate::rt::release_free_memory();
            }
            if let Some(h) = &hud
                && let Ok(mut slot) = h.slot.lock()
            {
                *slot = window::hud::HudStatus {
                    world: std::mem::take(&mut slot.world),
                    late_p99_us: s.late_p99_us,
                    late_max_us: s.late_max_us,
                    telemetry: s.telemetry,
                    commands_dropped: s.commands_dropped,
                    recording: h.recording.clone(),
                    recorder_dropped: record.dropped(),
                    prediction_error_mm: err,
                    robot_lost: robot_lost.clone(),
                };
            }
        }
    }
    Watched {
        errors,
        robot_lost,
        last,
    }
}

/// One stick-pattern switch for every stick input, from `[input] pattern`, and for the
/// window, which shows it and asks for changes, where the input has sticks.
fn stick_pattern(config: &mut Config) -> Option<::control::pattern::PatternSwitch> {
    let switch = ::control::pattern::PatternSwitch::new(config.input.pattern);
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
) -> anyhow::Result<Option<(metrics::MetricsServer, MetricsFeed)>> {
    if !config.metrics.enabled {
        return Ok(None);
    }
    let shared = metrics::SnapshotSlot::default();
    let server = metrics::MetricsServer::start(&config.metrics, shared.clone())?;
    tracing::info!(addr = %server.addr(), "metrics on http://{}/metrics", server.addr());
    Ok(Some((server, MetricsFeed::new(shared, link.clone()))))
}

/// The recorder's and the live view's counters now.
fn output_counters(record: &RecordSender, outputs: &Outputs) -> OutputCounters {
    OutputCounters {
        recorder_dropped: record.dropped(),
        live: outputs.live_stats(),
    }
}

/// The status line as a log event, with the fields the site's tools filter on.
fn log_status(s: &ControlStatus, line: &str) {
    let reasons: Vec<&str> = s.reasons.names().collect();
    tracing::info!(
        target: "vcrd::status",
        safety = %::control::safety::status_text(s.reasons, s.estop, s.link_alarm),
        reasons = %reasons.join(","),
        estop = s.estop,
        link_alarm = s.link_alarm,
        uplink_ms = s.uplink_ms.unwrap_or(f64::NAN),
        downlink_ms = s.downlink_ms.unwrap_or(f64::NAN),
        telemetry = s.telemetry,
        late_p99_us = s.late_p99_us,
        "{line}"
    );
}

/// What the main thread saw while the daemon ran.
struct Watched {
    /// Prediction errors against the simulator's truth, mm.
    errors: Vec<f64>,
    /// Why the machine was lost, if it was.
    robot_lost: Option<String>,
    /// The last status the control thread sent.
    last: Option<ControlStatus>,
}

/// RMS, p99 and max of the prediction errors, when there are any.
fn error_stats(mut errors: Vec<f64>) -> Option<[f64; 3]> {
    errors.sort_by(f64::total_cmp);
    (!errors.is_empty()).then(|| {
        let (_, p99, max) = percentiles(&errors);
        [rms(&errors), p99, max]
    })
}
