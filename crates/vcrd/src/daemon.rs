//! `vcrd run`: the daemon. Named threads behind bounded queues — `vcr-control` (fixed rate,
//! never blocks, never allocates, never waits on IO), `vcr-link` (the transport), `vcr-input`
//! (operator input) — while the main thread prints a status line every second and handles
//! SIGINT/SIGTERM: the machine is brought to a stop, then everything is flushed and closed.
//! With `--sim` the daemon starts the simulated robot itself over a conditioned link.

use std::collections::VecDeque;
use std::io::{BufRead as _, Write as _};
use std::path::PathBuf;
use std::process::{Child, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::Duration;

use anyhow::Context as _;
use collision::Scene;
use kinematics::Robot;
use serde::Serialize;
use transport::{LinkAddress, SlcanRole, UdpTransport};
use wire::protocol::{EStop, Message, Telemetry};
use wire::{Clock as _, MonotonicClock, Transport};

use crate::config::{Config, DEFAULT_CONFIG, InputKind, TransportKind};
use control::operator::{OperatorInput, Script, demo};
use control::records::{Level, RawFrame, Record, RecordSender, TickRecord};
use control::stats::{Samples, percentiles, rms};
use control::tick::ControlCore;
use plant::State;
use robot_sim::process::Truth;

/// Set by SIGINT or SIGTERM.
static STOP: AtomicBool = AtomicBool::new(false);

/// A snapshot the control thread hands to the main thread once per status interval.
#[derive(Clone, Copy, Debug, Default)]
struct Status {
    t_us: u64,
    ticks: u64,
    late_p99_us: f64,
    late_max_us: f64,
    uplink_ms: Option<f64>,
    downlink_ms: Option<f64>,
    offset_us: Option<f64>,
    predicted_tip: Option<[f64; 3]>,
    link_alarm: bool,
    estop: bool,
    reasons: u32,
    grasped: bool,
    clearance_m: f64,
    telemetry: u64,
    commands_dropped: u64,
}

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
    pub telemetry_received: u64,
    pub prediction_error_mm: Option<[f64; 3]>,
    pub link: wire::LinkStats,
    pub recording: Option<record::RecorderSummary>,
    pub live_port: Option<u16>,
}

/// Starts the simulated robot, sending to the daemon's own UDP port. It binds a port of its
/// own choosing: nothing is picked and released here for another process to take first.
fn spawn_sim(c: &Config, daemon_port: u16) -> anyhow::Result<(Child, PathBuf)> {
    let exe = std::env::current_exe().context("finding the vcrd executable")?;
    let truth = std::env::temp_dir().join(format!("vcr-sim-truth-{}.jsonl", std::process::id()));
    let child = std::process::Command::new(exe)
        .args(["robot-sim", "--udp", "127.0.0.1:0", "--udp-peer"])
        .arg(format!("127.0.0.1:{daemon_port}"))
        .args([
            "--delay-ms",
            &c.sim.delay_ms.to_string(),
            "--jitter-ms",
            &c.sim.jitter_ms.to_string(),
        ])
        .args([
            "--loss",
            &c.sim.loss.to_string(),
            "--mismatch",
            &c.sim.mismatch.to_string(),
        ])
        .args(["--seed", &c.sim.seed.to_string()])
        .args(
            c.scene
                .bricks
                .iter()
                .flat_map(|[x, y, z, yaw]| ["--brick".to_owned(), format!("{x},{y},{z},{yaw}")]),
        )
        .arg("--truth")
        .arg(&truth)
        // It stops when this process ends, however it ends: its stdin closes.
        .arg("--exit-on-stdin-close")
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting the simulated robot")?;
    Ok((child, truth))
}

fn open_link(c: &Config, clock: MonotonicClock) -> anyhow::Result<Box<dyn Transport>> {
    let l = &c.link;
    let address = match l.transport {
        TransportKind::Sim => {
            anyhow::bail!("the simulated robot's link is opened as the simulator starts")
        }
        TransportKind::Serial => LinkAddress::Serial {
            path: l.device.clone(),
            baud: l.baud,
        },
        TransportKind::Slcan => LinkAddress::Slcan {
            path: l.device.clone(),
            baud: l.baud,
            role: SlcanRole::Host {
                bitrate_code: l.slcan_bitrate_code,
            },
            node: l.node,
        },
        TransportKind::Udp => LinkAddress::Udp {
            bind: l.local_udp.clone(),
            peer: Some(
                l.device
                    .parse()
                    .with_context(|| format!("link.device `{}` is not an address", l.device))?,
            ),
        },
        TransportKind::Can => LinkAddress::Can {
            iface: l.device.clone(),
            node: l.node,
        },
    };
    Ok(transport::open(&address, clock)?)
}

/// The daemon's end of the link to the simulated robot, and its port; it answers whoever
/// speaks first, which on loopback is the simulator started for it.
fn sim_link() -> anyhow::Result<(Box<dyn Transport>, u16)> {
    let t = UdpTransport::bind("127.0.0.1:0", None)?;
    let port = t
        .local_addr()
        .context("reading the simulator link's port")?
        .port();
    Ok((Box::new(t), port))
}

struct Queued {
    message: Message,
    /// When the operator input this command carries was made (for input-to-wire latency).
    input_us: Option<u64>,
}

pub fn run(a: &crate::args::RunArgs) -> anyhow::Result<String> {
    if a.print_default_config {
        return Ok(DEFAULT_CONFIG.trim_end().to_owned());
    }
    let mut config = match &a.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            Config::from_toml(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?
        }
        None => Config::default(),
    };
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
    if let Some(p) = a.live_port {
        config.live.port = p;
    }
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("configuration: {e}"))?;
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        anyhow::bail!("--duration {d} must be a positive number of seconds");
    }
    let summary = run_config(config, a.duration, a.rt_priority, a.lock_memory)?;
    Ok(serde_json::to_string_pretty(&summary)?)
}

/// Runs the daemon with a checked configuration until SIGINT, `duration_s`, or the end of a
/// scenario.
pub fn run_config(
    config: Config,
    duration_s: Option<f64>,
    rt_priority: Option<i32>,
    lock_memory: bool,
) -> anyhow::Result<RunSummary> {
    let robot = if config.robot.is_empty() {
        Robot::builtin()?
    } else {
        let text = std::fs::read_to_string(&config.robot)
            .with_context(|| format!("reading {}", config.robot))?;
        Robot::from_toml_str(&text)?
    };
    let script = match config.input.kind {
        InputKind::Script => {
            let text = std::fs::read_to_string(&config.input.script)
                .with_context(|| format!("reading {}", config.input.script))?;
            Some(
                Script::from_toml(&text)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", config.input.script))?,
            )
        }
        InputKind::Demo | InputKind::Gamepad | InputKind::Foxglove | InputKind::Scenario => None,
    };
    let gamepad = match config.input.kind {
        InputKind::Gamepad => Some((
            gilrs::Gilrs::new()
                .map_err(|e| anyhow::anyhow!("opening the gamepad subsystem: {e}"))?,
            config.input.gamepad.clone(),
        )),
        _ => None,
    };
    let scenario = match config.input.kind {
        InputKind::Scenario => {
            let s =
                control::scenario::Scenario::load(std::path::Path::new(&config.input.scenario))?;
            Some(control::scenario::ScenarioOperator::new(&s, &robot)?)
        }
        _ => None,
    };
    let meshes = assets::Meshes::load(None)?;
    let mut scene = Scene::new(&robot, |n| meshes.get(n).cloned())?;
    for [x, y, z, yaw] in &config.scene.bricks {
        scene.add_brick([*x, *y, *z], *yaw);
    }

    let clock = MonotonicClock::new();
    let epoch_ns = record::unix_now_ns();
    let (input_tx, input_rx) = sync_channel::<(u64, OperatorInput)>(64);
    let live = if config.live.enabled {
        let teleop = (config.input.kind == InputKind::Foxglove).then(|| (input_tx.clone(), clock));
        let l = live::LiveServer::start(&config.live, teleop)?;
        let scheme = if config.live.tls_cert.is_empty() {
            "ws"
        } else {
            "wss"
        };
        let _ = writeln!(
            std::io::stderr().lock(),
            "live view: {scheme}://{}:{} (Foxglove: Open connection, Foxglove WebSocket)",
            config.live.host,
            l.port()
        );
        Some(l)
    } else {
        None
    };
    let latest: control::records::Latest = std::sync::Arc::new(std::sync::Mutex::new(None));
    let recorder = if config.record.enabled || live.is_some() {
        let path = config.record.enabled.then(|| {
            if config.record.path.is_empty() {
                record::default_path(std::path::Path::new(&config.record.dir), epoch_ns)
            } else {
                PathBuf::from(&config.record.path)
            }
        });
        let options = record::RecorderOptions {
            path: path.clone(),
            queue_len: config.record.queue_len,
            flush_interval_s: config.record.flush_interval_s,
            urdf: kinematics::urdf::robot_urdf_string(&robot)
                .map_err(|e| anyhow::anyhow!("writing the URDF: {e}"))?,
            config_toml: toml::to_string(&config).unwrap_or_default(),
            robot_toml: toml::to_string(robot.description()).unwrap_or_default(),
            live: live.as_ref().map(|l| l.context().clone()),
            epoch_ns,
            latest: (config.live.image_hz > 0.0).then(|| latest.clone()),
        };
        let r = record::Recorder::start(robot.clone(), options)?;
        if let Some(p) = &path {
            let _ = writeln!(std::io::stderr().lock(), "recording to {}", p.display());
        }
        Some(r)
    } else {
        None
    };
    let record = recorder
        .as_ref()
        .map_or_else(RecordSender::disabled, |r| r.sender.clone());
    let view = if config.live.image_hz > 0.0 && recorder.is_some() {
        Some(live::view::View::start(
            robot.clone(),
            config.live.image_hz,
            latest,
            record.clone(),
        )?)
    } else {
        None
    };
    let record_every = ((config.control.rate_hz / config.record.state_hz).round() as u64).max(1);
    let (mut child, truth_path, transport) = if config.link.transport == TransportKind::Sim {
        let (transport, port) = sim_link()?;
        let (child, truth) = spawn_sim(&config, port)?;
        (Some(child), Some(truth), transport)
    } else {
        (None, None, open_link(&config, clock)?)
    };
    STOP.store(false, Ordering::SeqCst);
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, &STOP).context("installing the signal handlers")?;
    }

    let warn = |what: &str, why: String| {
        let _ = writeln!(
            std::io::stderr().lock(),
            "warning: {what}: {why}; continuing without it"
        );
    };
    if lock_memory && let Err(why) = crate::rt::lock_memory() {
        warn("--lock-memory", why);
    }

    let (cmd_tx, cmd_rx) = sync_channel::<Queued>(64);
    let (tel_tx, tel_rx) = sync_channel::<(u64, Telemetry)>(256);
    let (status_tx, status_rx) = sync_channel::<Status>(8);
    let quit = std::sync::Arc::new(AtomicBool::new(false));
    let wire_latency = std::sync::Arc::new(std::sync::Mutex::new(Samples::new(1 << 17)));
    let telemetry_count = std::sync::Arc::new(AtomicU64::new(0));

    let link_thread = {
        let wire = wire_latency.clone();
        let count = telemetry_count.clone();
        let record = record.clone();
        std::thread::Builder::new()
            .name("vcr-link".into())
            .spawn(move || link_loop(transport, clock, cmd_rx, tel_tx, wire, count, &record))?
    };
    // What the operator's display shows, for the scripted operator that watches it.
    let display: Display = std::sync::Arc::new(std::sync::Mutex::new(None));
    let scenario_done = std::sync::Arc::new(AtomicBool::new(false));
    let input_thread = {
        let quit = quit.clone();
        let kind = config.input.kind;
        let display = display.clone();
        let done = scenario_done.clone();
        let record = record.clone();
        std::thread::Builder::new()
            .name("vcr-input".into())
            .spawn(move || match (gamepad, kind) {
                (Some((gilrs, mapping)), _) => gamepad_loop(gilrs, mapping, clock, input_tx, quit),
                (None, InputKind::Scenario) => {
                    if let Some(op) = scenario {
                        scenario_loop(op, clock, &input_tx, &quit, &display, &record);
                    }
                    done.store(true, Ordering::SeqCst);
                }
                // The live server's panels send the input; this thread has nothing to read.
                (None, InputKind::Foxglove) => drop(input_tx),
                (None, _) => input_loop(script, clock, input_tx, quit),
            })?
    };
    let start = State::default();
    let nominal_up = (config.predictor.nominal_one_way_delay_ms * 1000.0) as u64;
    let core = ControlCore::new(robot.clone(), scene, config.safety, nominal_up, start);
    let control_thread = {
        let quit = quit.clone();
        let rate = config.control.rate_hz;
        let interval = config.status.interval_s;
        let record = record.clone();
        let display = display.clone();
        let show_predicted = config.predictor.enabled;
        std::thread::Builder::new()
            .name("vcr-control".into())
            .spawn(move || {
                if let Some(p) = rt_priority
                    && let Err(why) = crate::rt::set_fifo_priority(p)
                {
                    let _ = writeln!(
                        std::io::stderr().lock(),
                        "warning: --rt-priority {p}: {why}; continuing at normal priority"
                    );
                }
                control_loop(
                    core,
                    clock,
                    Rates {
                        rate_hz: rate,
                        status_interval_s: interval,
                        record_every,
                        show_predicted,
                    },
                    tel_rx,
                    input_rx,
                    cmd_tx,
                    status_tx,
                    quit,
                    &record,
                    &display,
                )
            })?
    };

    // Main thread: status lines, the prediction error against the simulator's truth, stop.
    let mut truth = truth_path.as_ref().map(|p| TruthTail::new(p.clone()));
    let mut errors = Vec::new();
    let end_us = duration_s.map(|d| (d * 1e6) as u64);
    let mut offset_us: Option<f64> = None;
    loop {
        if STOP.load(Ordering::SeqCst)
            || end_us.is_some_and(|e| clock.now_us() >= e)
            || scenario_done.load(Ordering::SeqCst)
        {
            break;
        }
        if let Some(t) = truth.as_mut() {
            t.read_new(|sample| {
                // On the daemon's clock: robot time = daemon time + offset.
                if let (Some(off), Some(joints)) = (offset_us, sample.joints) {
                    let t_us = (sample.t_us as f64 - off).max(0.0) as u64;
                    record.send(Record::Truth {
                        t_us,
                        joints,
                        brick: sample.bricks.first().copied(),
                        grasped: sample.grasped,
                    });
                }
            });
        }
        if let Ok(s) = status_rx.recv_timeout(Duration::from_millis(50)) {
            offset_us = s.offset_us.or(offset_us);
            let err = truth.as_mut().and_then(|t| t.error_mm(&s));
            if let Some(e) = err {
                errors.push(e);
            }
            let line = status_line(&s, err);
            let _ = writeln!(std::io::stderr().lock(), "{line}");
            record.send(Record::Log {
                t_us: s.t_us,
                level: Level::Info,
                text: line,
            });
        }
    }
    // Bring the machine to a stop, then close everything.
    quit.store(true, Ordering::SeqCst);
    let (ticks, late, dropped) = control_thread.join().unwrap_or((0, [f64::NAN; 3], 0));
    let _ = input_thread.join();
    let (sent, link_stats) = link_thread
        .join()
        .unwrap_or((0, wire::LinkStats::default()));
    if let Some(c) = child.as_mut() {
        let _ = c.kill();
        let _ = c.wait();
    }
    if let Some(p) = &truth_path {
        let _ = std::fs::remove_file(p);
    }
    if let Some(v) = view {
        v.stop();
    }
    drop(record);
    let recording = recorder.map(record::Recorder::finish);
    let live_port = live.map(|l| {
        let p = l.port();
        l.stop();
        p
    });
    let wire = wire_latency.lock().map(|s| s.sorted()).unwrap_or_default();
    let (w50, w99, wmax) = percentiles(&wire);
    errors.sort_by(f64::total_cmp);
    let prediction_error_mm = (!errors.is_empty()).then(|| {
        let (_, p99, max) = percentiles(&errors);
        [rms(&errors), p99, max]
    });
    let summary = RunSummary {
        duration_s: clock.now_us() as f64 * 1e-6,
        rate_hz: config.control.rate_hz,
        ticks,
        tick_lateness_us: late,
        input_to_wire_us: [w50, w99, wmax],
        commands_sent: sent,
        commands_dropped: dropped,
        telemetry_received: telemetry_count.load(Ordering::Relaxed),
        prediction_error_mm,
        link: link_stats,
        recording,
        live_port,
    };
    Ok(summary)
}

fn status_line(s: &Status, err_mm: Option<f64>) -> String {
    let ms = |v: Option<f64>| v.map_or("  ?".to_owned(), |v| format!("{v:3.0}"));
    let safety = if s.estop {
        "E-STOP".to_owned()
    } else if s.link_alarm {
        "LINK ALARM".to_owned()
    } else if s.reasons == 0 {
        "ok".to_owned()
    } else {
        format!("limited {:#x}", s.reasons)
    };
    format!(
        "t {:6.1} s | loop {} ticks, late p99 {:.0} µs max {:.0} µs | delay up {} ms down {} ms | prediction error {} | telemetry {}, dropped commands {} | grasp {} | clearance {:.3} m | safety {}",
        s.t_us as f64 * 1e-6,
        s.ticks,
        s.late_p99_us,
        s.late_max_us,
        ms(s.uplink_ms),
        ms(s.downlink_ms),
        err_mm.map_or("n/a".into(), |e| format!("{e:.1} mm")),
        s.telemetry,
        s.commands_dropped,
        if s.grasped { "holding" } else { "none" },
        s.clearance_m,
        safety,
    )
}

fn link_loop(
    mut transport: Box<dyn Transport>,
    clock: MonotonicClock,
    commands: Receiver<Queued>,
    telemetry: SyncSender<(u64, Telemetry)>,
    wire: std::sync::Arc<std::sync::Mutex<Samples>>,
    count: std::sync::Arc<AtomicU64>,
    record: &RecordSender,
) -> (u64, wire::LinkStats) {
    let mut sent = 0;
    let mut next_stats_us = clock.now_us() + 1_000_000;
    let mut reported = false;
    let mut last_send_us: Option<u64> = None;
    let mut heartbeat_seq = 0u32;
    loop {
        // Runs until the control thread has finished (its hold commands included) and hung up.
        let mut quitting = false;
        // A heartbeat when nothing else went out for 100 ms (the protocol's rule): it also tells
        // a UDP robot where to send its telemetry.
        let now = clock.now_us();
        if last_send_us.is_none_or(|t| now.saturating_sub(t) >= 100_000) {
            heartbeat_seq = heartbeat_seq.wrapping_add(1);
            let hb = Message::Heartbeat(wire::protocol::Heartbeat {
                seq: heartbeat_seq,
                time_us: now,
            });
            if transport.send(&hb).is_ok() {
                last_send_us = Some(now);
            }
        }
        loop {
            let q = match commands.try_recv() {
                Ok(q) => q,
                Err(std::sync::mpsc::TryRecvError::Empty) => break,
                Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                    quitting = true;
                    break;
                }
            };
            match transport.send(&q.message) {
                Ok(()) => {
                    sent += 1;
                    last_send_us = Some(clock.now_us());
                    if let Message::Command(command) = q.message
                        && record.is_enabled()
                    {
                        record.send(Record::Command {
                            t_us: clock.now_us(),
                            command,
                            frame: RawFrame::of(&q.message),
                        });
                    }
                    if let (Some(t), Ok(mut w)) = (q.input_us, wire.try_lock()) {
                        w.push((clock.now_us().saturating_sub(t)) as f64);
                    }
                }
                Err(e) if !reported => {
                    // Reported once; the control loop's link watchdog stops the machine.
                    let _ = writeln!(std::io::stderr().lock(), "error: link: {e}");
                    reported = true;
                }
                Err(_) => {}
            }
        }
        if quitting {
            let stats = transport.stats();
            record.send(Record::Link {
                t_us: clock.now_us(),
                stats,
            });
            return (sent, stats);
        }
        if clock.now_us() >= next_stats_us {
            next_stats_us += 1_000_000;
            record.send(Record::Link {
                t_us: clock.now_us(),
                stats: transport.stats(),
            });
        }
        match transport.recv(Duration::from_millis(1)) {
            Ok(Some(m @ Message::Telemetry(t))) => {
                count.fetch_add(1, Ordering::Relaxed);
                let now = clock.now_us();
                let _ = telemetry.try_send((now, t));
                if record.is_enabled() {
                    record.send(Record::Telemetry {
                        t_us: now,
                        telemetry: t,
                        frame: RawFrame::of(&m),
                    });
                }
            }
            Ok(_) => {}
            Err(e) => {
                if !reported {
                    let _ = writeln!(std::io::stderr().lock(), "error: link: {e}");
                    reported = true;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}

fn input_loop(
    script: Option<Script>,
    clock: MonotonicClock,
    inputs: SyncSender<(u64, OperatorInput)>,
    quit: std::sync::Arc<AtomicBool>,
) {
    let start = clock.now_us();
    while !quit.load(Ordering::SeqCst) {
        let now = clock.now_us();
        let t_s = (now - start) as f64 * 1e-6;
        let input = match &script {
            Some(s) => s.at(t_s),
            None => Some(demo(t_s)),
        };
        if let Some(i) = input {
            let _ = inputs.try_send((now, i));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Reads the first connected gamepad at 100 Hz. When it is lost nothing more is sent: the
/// input goes stale and the control loop stops the machine.
fn gamepad_loop(
    mut gilrs: gilrs::Gilrs,
    mapping: crate::gamepad::GamepadMapping,
    clock: MonotonicClock,
    inputs: SyncSender<(u64, OperatorInput)>,
    quit: std::sync::Arc<AtomicBool>,
) {
    let mut active: Option<gilrs::GamepadId> = gilrs.gamepads().next().map(|(id, _)| id);
    let say = |m: String| {
        let _ = writeln!(std::io::stderr().lock(), "{m}");
    };
    match active {
        Some(id) => say(format!("gamepad: using {}", gilrs.gamepad(id).name())),
        None => say("gamepad: none connected; the machine holds until one is".into()),
    }
    let mut mode = control::operator::Mode::Joint;
    while !quit.load(Ordering::SeqCst) {
        while let Some(ev) = gilrs.next_event() {
            match ev.event {
                gilrs::EventType::Connected if active.is_none() => {
                    active = Some(ev.id);
                    say(format!(
                        "gamepad: connected {}",
                        gilrs.gamepad(ev.id).name()
                    ));
                }
                gilrs::EventType::Disconnected if active == Some(ev.id) => {
                    active = None;
                    say("gamepad: lost; stopping the machine".into());
                }
                gilrs::EventType::ButtonPressed(b, _)
                    if b == mapping.mode_toggle && active == Some(ev.id) =>
                {
                    mode = match mode {
                        control::operator::Mode::Joint => control::operator::Mode::Cartesian,
                        control::operator::Mode::Cartesian => control::operator::Mode::Joint,
                    };
                    say(format!("gamepad: {mode:?} mode"));
                }
                _ => {}
            }
        }
        if let Some(id) = active {
            let input = crate::gamepad::read(&gilrs.gamepad(id), &mapping, mode);
            let _ = inputs.try_send((clock.now_us(), input));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The control loop's rates.
#[derive(Clone, Copy, Debug)]
struct Rates {
    rate_hz: f64,
    status_interval_s: f64,
    /// A state record every this many ticks.
    record_every: u64,
    /// The display shows the virtual robot (predictor on) or the delayed telemetry.
    show_predicted: bool,
}

/// The robot the operator's display shows, written by the control thread each tick.
type Display = std::sync::Arc<std::sync::Mutex<Option<kinematics::MachineJoints>>>;

/// The scenario's operator at 100 Hz, watching the display; marks its progress in the
/// recording and returns when the task is done (or abandoned, or the daemon stops).
fn scenario_loop(
    mut op: control::scenario::ScenarioOperator,
    clock: MonotonicClock,
    inputs: &SyncSender<(u64, OperatorInput)>,
    quit: &AtomicBool,
    display: &Display,
    record: &RecordSender,
) {
    use control::scenario::Act;
    let start = clock.now_us();
    let mut step = None;
    while !quit.load(Ordering::SeqCst) {
        let now = clock.now_us();
        let shown = display.lock().ok().and_then(|d| *d);
        let act = op.act((now - start) as f64 * 1e-6, shown.as_ref());
        if op.step_name() != step {
            step = op.step_name();
            if let Some(name) = step {
                record.send(Record::Marker {
                    t_us: now,
                    event: "step",
                    name,
                });
            }
        }
        match act {
            Act::Input(i) => {
                let _ = inputs.try_send((now, i));
            }
            Act::Instant(name, i) => {
                record.send(Record::Marker {
                    t_us: now,
                    event: "instant",
                    name,
                });
                let _ = inputs.try_send((now, i));
            }
            Act::Abandoned(name) => {
                let _ = writeln!(
                    std::io::stderr().lock(),
                    "scenario: step {name} timed out; abandoning the task"
                );
                record.send(Record::Marker {
                    t_us: now,
                    event: "abandoned",
                    name,
                });
                return;
            }
            Act::Done => {
                record.send(Record::Marker {
                    t_us: now,
                    event: "done",
                    name: "",
                });
                return;
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The safety state the recording marks changes of.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct SafetyState {
    reasons: u32,
    estop_latched: bool,
    link_alarm: bool,
}

/// Reason-only changes are recorded at most this often (a limit can flicker every tick).
const SAFETY_EVENT_MIN_US: u64 = 50_000;

fn tick_record(core: &ControlCore, now: u64, out: &control::tick::TickOutput) -> TickRecord {
    let d = &core.predictor.delays;
    let bricks = core.scene().bricks();
    let mut r = TickRecord {
        t_us: now,
        virtual_q: core.virtual_q,
        predicted_q: core.predictor.predicted_joints(),
        real_q: core.delayed_q(),
        requested_rates: out.requested,
        decision: out.decision,
        link_alarm: core.safety.link_alarm(),
        estop_latched: core.safety.estop_latched(),
        clearance_m: out.clearance_m,
        grasped: out.grasped,
        contacts: out.contacts,
        uplink_ms: d.uplink_us.map(|u| u * 1e-3),
        downlink_ms: d.downlink_us.map(|u| u * 1e-3),
        brick_count: bricks.len().min(control::records::MAX_RECORDED_BRICKS) as u8,
        ..TickRecord::default()
    };
    for (slot, b) in r.bricks.iter_mut().zip(bricks) {
        *slot = b.base_from_brick;
    }
    r
}

#[allow(clippy::too_many_arguments)]
fn control_loop(
    mut core: ControlCore,
    clock: MonotonicClock,
    rates: Rates,
    telemetry: Receiver<(u64, Telemetry)>,
    inputs: Receiver<(u64, OperatorInput)>,
    commands: SyncSender<Queued>,
    status: SyncSender<Status>,
    quit: std::sync::Arc<AtomicBool>,
    record: &RecordSender,
    display: &Display,
) -> (u64, [f64; 3], u64) {
    let Rates {
        rate_hz,
        status_interval_s,
        record_every,
        show_predicted,
    } = rates;
    let mut safety_state = SafetyState::default();
    let mut safety_event_us = 0u64;
    let period_us = (1.0e6 / rate_hz) as u64;
    let mut lateness = Samples::new(1 << 18);
    // Lateness of the current status interval, and scratch space to rank it: both sized once.
    let window_len = (rate_hz * status_interval_s) as usize + 16;
    let mut window: Vec<f64> = Vec::with_capacity(window_len);
    let mut scratch: Vec<f64> = Vec::with_capacity(window_len);
    let mut next = clock.now_us() + period_us;
    let mut next_status = clock.now_us() + (status_interval_s * 1e6) as u64;
    let (mut ticks, mut dropped, mut telemetry_count) = (0u64, 0u64, 0u64);
    let mut newest_input: Option<u64> = None;
    let mut estop_sent = false;
    let mut stopping_ticks = 0;
    loop {
        // Sleep most of the way, then yield until the deadline: never block on anything else.
        let now = clock.now_us();
        if next > now + 300 {
            std::thread::sleep(Duration::from_micros(next - now - 300));
        }
        while clock.now_us() < next {
            std::thread::yield_now();
        }
        let now = clock.now_us();
        let late = now.saturating_sub(next) as f64;
        lateness.push(late);
        if window.len() < window.capacity() {
            window.push(late);
        }
        next += period_us;
        if next <= now {
            next = now + period_us;
        }
        ticks += 1;
        while let Ok((t, tel)) = telemetry.try_recv() {
            core.on_telemetry(t, &tel);
            telemetry_count += 1;
        }
        let quitting = quit.load(Ordering::SeqCst);
        while let Ok((t, i)) = inputs.try_recv() {
            if !quitting {
                core.on_input(t, i);
                newest_input = Some(t);
                record.send(Record::Input { t_us: t, input: i });
            }
        }
        if quitting {
            // Stop: the deadman is released, so the next ticks command a hold.
            core.on_input(now, OperatorInput::default());
            stopping_ticks += 1;
        }
        let out = core.tick(now);
        if let Ok(mut d) = display.try_lock() {
            *d = if show_predicted {
                core.virtual_q
            } else {
                core.delayed_q()
            };
        }
        if record.is_enabled() {
            if ticks.is_multiple_of(record_every) {
                record.send(Record::Tick(tick_record(&core, now, &out)));
            }
            if let Some(event) = out.grasp_event {
                record.send(Record::Grasp { t_us: now, event });
            }
            let s = SafetyState {
                reasons: out.decision.reasons,
                estop_latched: core.safety.estop_latched(),
                link_alarm: core.safety.link_alarm(),
            };
            let major = s.estop_latched != safety_state.estop_latched
                || s.link_alarm != safety_state.link_alarm;
            if s != safety_state
                && (major || now.saturating_sub(safety_event_us) >= SAFETY_EVENT_MIN_US)
            {
                safety_state = s;
                safety_event_us = now;
                record.send(Record::Safety {
                    t_us: now,
                    reasons: s.reasons,
                    estop_latched: s.estop_latched,
                    link_alarm: s.link_alarm,
                });
            }
        }
        if out.decision.estop && !estop_sent {
            estop_sent = true;
            let _ = commands.try_send(Queued {
                message: Message::EStop(EStop {
                    seq: 1,
                    time_us: now,
                    source: 1,
                }),
                input_us: None,
            });
        }
        if !out.decision.estop {
            estop_sent = false;
        }
        if let Some(c) = out.command {
            let q = Queued {
                message: Message::Command(c),
                input_us: newest_input.take(),
            };
            if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = commands.try_send(q)
            {
                dropped += 1;
            }
        }
        if now >= next_status {
            next_status += (status_interval_s * 1e6) as u64;
            scratch.clear();
            scratch.extend_from_slice(&window);
            window.clear();
            let max = scratch.iter().copied().fold(0.0, f64::max);
            let p99 = if scratch.is_empty() {
                f64::NAN
            } else {
                let k = ((scratch.len() as f64 * 0.99) as usize).min(scratch.len() - 1);
                *scratch.select_nth_unstable_by(k, f64::total_cmp).1
            };
            let tip = core.predictor.predicted_joints().map(|m| {
                core.robot()
                    .base_from_upper_tip(&m)
                    .translation
                    .vector
                    .into()
            });
            let d = &core.predictor.delays;
            record.send(Record::Loop {
                t_us: now,
                ticks,
                late_p99_us: p99,
                late_max_us: max,
                commands_dropped: dropped,
                telemetry: telemetry_count,
            });
            let _ = status.try_send(Status {
                t_us: now,
                ticks,
                late_p99_us: p99,
                late_max_us: max,
                uplink_ms: d.uplink_us.map(|u| u * 1e-3),
                downlink_ms: d.downlink_us.map(|u| u * 1e-3),
                offset_us: d.offset_us,
                predicted_tip: tip,
                link_alarm: core.safety.link_alarm(),
                estop: core.safety.estop_latched(),
                reasons: out.decision.reasons,
                grasped: out.grasped,
                clearance_m: out.clearance_m,
                telemetry: telemetry_count,
                commands_dropped: dropped,
            });
        }
        // A quarter second of hold commands, so the machine is stopped when the link closes.
        if quitting && stopping_ticks > (rate_hz * 0.25) as u64 {
            let (p50, p99, max) = percentiles(&lateness.sorted());
            return (ticks, [p50, p99, max], dropped);
        }
    }
}

/// Follows the simulator's ground-truth file and scores the prediction against it.
struct TruthTail {
    path: PathBuf,
    reader: Option<std::io::BufReader<std::fs::File>>,
    recent: VecDeque<(u64, [f64; 3])>,
}

impl TruthTail {
    fn new(path: PathBuf) -> Self {
        Self {
            path,
            reader: None,
            recent: VecDeque::with_capacity(512),
        }
    }

    /// Reads the lines written since the last call, handing each sample to `on_sample`.
    fn read_new(&mut self, mut on_sample: impl FnMut(&Truth)) {
        if self.reader.is_none() {
            self.reader = std::fs::File::open(&self.path)
                .ok()
                .map(std::io::BufReader::new);
        }
        let Some(reader) = self.reader.as_mut() else {
            return;
        };
        let mut line = String::new();
        while reader.read_line(&mut line).is_ok_and(|n| n > 0) {
            if !line.ends_with('\n') {
                // Half a line: the simulator is still writing it. Read it again next time.
                let back = -(line.len() as i64);
                let _ = std::io::Seek::seek_relative(reader, back);
                break;
            }
            if let Ok(sample) = serde_json::from_str::<Truth>(&line) {
                if let Some(tip) = sample.tip_m {
                    if self.recent.len() == self.recent.capacity() {
                        self.recent.pop_front();
                    }
                    self.recent.push_back((sample.t_us, tip));
                }
                on_sample(&sample);
            }
            line.clear();
        }
    }

    /// Fingertip error (mm) of a status snapshot's prediction against the truth at the same
    /// instant (robot time = daemon time + clock offset).
    fn error_mm(&mut self, s: &Status) -> Option<f64> {
        self.read_new(|_| {});
        let at = (s.t_us as f64 + s.offset_us?) as u64;
        let tip = s.predicted_tip?;
        let (_, truth) = self.recent.iter().min_by_key(|(t, _)| t.abs_diff(at))?;
        let d: f64 = (0..3)
            .map(|k| (tip[k] - truth[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        d.is_finite().then_some(d * 1e3)
    }
}
