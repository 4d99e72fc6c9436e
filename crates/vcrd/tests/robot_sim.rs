//! The simulated robot as a separate process over a real pseudo-terminal pair, for serial and
//! for slcan: commands in, telemetry out, the watchdog stopping the machine when commands stop,
//! garbage on the line counted and survived, and the delay emulation measured.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::process::{Child, Command as Process, Stdio};

use serialport::SerialPort as _;
use std::time::{Duration, Instant};

use transport::{SerialTransport, SlcanRole, SlcanTransport};
use wire::protocol::{Command, CylinderTarget, Message, Telemetry, command_flags, status_flags};
use wire::{Clock, MonotonicClock, Transport};

const DELAY_MS: f64 = 40.0;

/// The simulators run one at a time: three real-time processes at once on a two-core machine
/// would measure the scheduler, not the link.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    support::one_at_a_time()
}

struct Sim {
    child: Child,
    transport: Box<dyn Transport>,
    clock: MonotonicClock,
    _slave: serialport::TTYPort,
}

/// `vcrd` with these arguments and its standard streams piped: it runs until its standard
/// input closes (`--exit-on-stdin-close`) and prints its summary on stdout.
fn vcrd_piped<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Child {
    Process::new(env!("CARGO_BIN_EXE_vcrd"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn spawn(kind: &str, extra: &[&str]) -> Sim {
    let (master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
    let path = slave.name().expect("the slave's path");
    let mut args = vec!["robot-sim".to_owned(), format!("--{kind}"), path.clone()];
    // It runs until the test closes its standard input: however long it takes to start.
    args.extend([
        "--delay-ms".into(),
        DELAY_MS.to_string(),
        "--exit-on-stdin-close".into(),
    ]);
    args.extend(extra.iter().map(|s| (*s).to_owned()));
    let child = vcrd_piped(&args);
    let clock = MonotonicClock::new();
    let port: Box<dyn serialport::SerialPort> = Box::new(master);
    let transport: Box<dyn Transport> = match kind {
        "serial" => Box::new(SerialTransport::from_port("pty master", port, None)),
        _ => Box::new(
            SlcanTransport::new(
                "pty master",
                port,
                SlcanRole::Host { bitrate_code: 6 },
                1,
                clock,
            )
            .unwrap(),
        ),
    };
    Sim {
        child,
        transport,
        clock,
        _slave: slave,
    }
}

fn command(seq: u32, now_us: u64, strokes: [f32; 4], swing: f32) -> Message {
    Message::Command(Command {
        seq,
        send_time_us: now_us,
        flags: command_flags::ENABLE,
        swing_target_rad: swing,
        swing_rate_rad_s: 0.0,
        cylinders: strokes.map(|s| CylinderTarget {
            stroke_m: s,
            speed_m_s: 0.0,
        }),
    })
}

/// The next telemetry message, however long the simulator takes to send it.
fn next_telemetry(sim: &mut Sim) -> Telemetry {
    let deadline = Instant::now() + support::HANG_GUARD;
    loop {
        assert!(Instant::now() < deadline, "no telemetry from the simulator");
        if let Some(Message::Telemetry(t)) = sim.transport.recv(Duration::from_millis(50)).unwrap()
        {
            return t;
        }
    }
}

/// Once telemetry flows, runs for `seconds`, sending commands at 100 Hz while `commanding(t)`,
/// and returns every telemetry with its local receive time.
fn exchange(
    sim: &mut Sim,
    seconds: f64,
    commanding: impl Fn(f64) -> bool,
    strokes: [f32; 4],
) -> Vec<(u64, Telemetry)> {
    // The simulator's start (loading, building its collision scene) is not part of the test.
    next_telemetry(sim);
    let start = Instant::now();
    let mut next_cmd = Instant::now();
    let mut seq = 0;
    let mut out = Vec::new();
    while start.elapsed().as_secs_f64() < seconds {
        let t = start.elapsed().as_secs_f64();
        if Instant::now() >= next_cmd {
            next_cmd += Duration::from_millis(10);
            if commanding(t) {
                seq += 1;
                sim.transport
                    .send(&command(seq, sim.clock.now_us(), strokes, 0.2))
                    .unwrap();
            }
        }
        let wait = next_cmd.saturating_duration_since(Instant::now());
        if let Some(Message::Telemetry(tel)) = sim.transport.recv(wait).unwrap() {
            out.push((sim.clock.now_us(), tel));
        }
    }
    out
}

fn finish(mut sim: Sim) -> serde_json::Value {
    // Closing its standard input stops it; it prints its summary.
    drop(sim.child.stdin.take());
    let out = sim.child.wait_with_output().unwrap();
    drop(sim.transport);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn check_link(kind: &str) {
    let _one_at_a_time = serial();
    let mut sim = spawn(kind, &["--noise", "0"]);
    let targets = [0.25, 0.10, 0.12, 0.02];
    // 2 s of commands, then silence: the watchdog must stop the machine.
    let telemetry = exchange(&mut sim, 3.2, |t| t < 2.0, targets);
    // Telemetry streams at 100 Hz throughout, commands or not.
    assert!(
        telemetry.len() > 280,
        "{kind}: only {} telemetry messages",
        telemetry.len()
    );

    // Commands in: the strokes moved to the targets while commanded.
    let at = |t_s: f64| {
        let t0 = telemetry[0].0;
        telemetry
            .iter()
            .find(|(t, _)| (*t - t0) as f64 * 1e-6 >= t_s)
            .map(|(_, m)| *m)
            .unwrap()
    };
    let commanded = at(1.9);
    for (c, target) in commanded.cylinders.iter().zip(targets) {
        assert!(
            (c.stroke_m - target).abs() < 0.01,
            "{kind}: stroke {} vs {target}",
            c.stroke_m
        );
    }
    assert!(commanded.status & status_flags::ENABLED != 0);

    // The delay emulation: round-trip link delay from the echoed command times.
    let rtts: Vec<f64> = telemetry
        .iter()
        .filter(|(_, m)| m.last_command_seq > 0 && m.status & status_flags::WATCHDOG_TRIPPED == 0)
        .map(|(rx, m)| {
            let hold = m
                .robot_time_us
                .saturating_sub(m.last_command_receive_time_us) as f64;
            (rx.saturating_sub(m.last_command_send_time_us) as f64 - hold) * 1e-3
        })
        .collect();
    // What the emulation promises: nothing arrives early, and whenever the machine has a
    // core free a message arrives at the setting. A loaded machine delays some samples by its
    // own scheduling (both processes must run for a sample to be taken), so the tenth
    // percentile speaks for the emulation and the minimum for "never early".
    let mut sorted = rtts.clone();
    sorted.sort_by(f64::total_cmp);
    let (min, p10) = (sorted[0], sorted[sorted.len() / 10]);
    eprintln!(
        "{kind}: round trip min {min:.3} ms, p10 {p10:.3} ms, median {:.3} ms over {} samples (set {} ms each way)",
        sorted[sorted.len() / 2],
        rtts.len(),
        DELAY_MS
    );
    assert!(
        0.5 * min > DELAY_MS - 0.5,
        "{kind}: a message arrived early: round trip {min} ms"
    );
    // Within a millisecond of the setting in each direction.
    assert!(
        (0.5 * p10 - DELAY_MS).abs() < 1.0,
        "{kind}: round trip p10 {p10} ms"
    );

    // The watchdog: no command since t = 2 s; by 2 s + watchdog + delay it has tripped and
    // the machine holds still.
    let stopped = at(2.6);
    let later = at(3.0);
    assert!(
        stopped.status & status_flags::WATCHDOG_TRIPPED != 0,
        "{kind}: watchdog not tripped"
    );
    assert!(stopped.status & status_flags::ENABLED == 0);
    for (a, b) in stopped.cylinders.iter().zip(&later.cylinders) {
        assert!(
            (a.stroke_m - b.stroke_m).abs() < 1e-4,
            "{kind}: still moving after the watchdog"
        );
    }
    let summary = finish(sim);
    assert_eq!(summary["watchdog_trips"], 1, "{summary}");
    assert!(summary["commands"].as_u64().unwrap() > 150, "{summary}");
}

#[test]
fn serial_commands_telemetry_watchdog_and_delay() {
    check_link("serial");
}

#[test]
fn slcan_commands_telemetry_watchdog_and_delay() {
    check_link("slcan");
}

#[test]
fn garbage_on_the_line_is_counted_and_survived() {
    let _one_at_a_time = serial();
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    let mut child = vcrd_piped(&["robot-sim", "--serial", &path, "--exit-on-stdin-close"]);
    let clock = MonotonicClock::new();
    let mut t = SerialTransport::from_port("pty master", Box::new(master), None);
    let deadline = Instant::now() + support::HANG_GUARD;
    let mut seq = 0;
    let mut telemetry = 0;
    // Until 150 telemetry messages have come back through the garbage: the event, not a time.
    while telemetry < 150 && Instant::now() < deadline {
        seq += 1;
        t.send(&command(seq, clock.now_us(), [0.2, 0.1, 0.1, 0.02], 0.0))
            .unwrap();
        if seq % 10 == 0 {
            // Noise, an unterminated run, and a corrupted frame between good ones.
            t.write_raw(&[0x13, 0x37, 0x00, 0xff, 0xfe, 0x00]).unwrap();
            t.write_raw(&[0x42; 300]).unwrap();
            t.write_raw(&[0x00]).unwrap();
        }
        if let Some(Message::Telemetry(_)) = t.recv(Duration::from_millis(10)).unwrap() {
            telemetry += 1;
        }
    }
    drop(child.stdin.take());
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let framing = &summary["link"]["framing"];
    let errors: u64 = ["cobs_errors", "short_frames", "crc_errors", "overflows"]
        .iter()
        .map(|k| framing[k].as_u64().unwrap())
        .sum();
    assert!(
        errors >= 2 * (seq as u64 / 10) - 2,
        "garbage counted: {framing}"
    );
    assert!(
        summary["commands"].as_u64().unwrap() + 5 >= seq as u64,
        "good frames survived: {summary}"
    );
    assert!(telemetry > 100, "telemetry kept coming: {telemetry}");
}

#[test]
fn a_reader_that_stalls_for_seconds_does_not_end_the_simulator() {
    for kind in ["slcan", "serial"] {
        stalled_reader(kind);
    }
}

fn stalled_reader(kind: &str) {
    let _one_at_a_time = serial();
    let mut sim = spawn(kind, &[]);
    let before = next_telemetry(&mut sim);
    // The stimulus, not a wait: nobody reads the line for three seconds, as a stalled USB–CAN
    // adapter would. The pseudo-terminal's buffer fills within a second and every write the
    // simulator then makes times out.
    std::thread::sleep(Duration::from_secs(3));
    assert!(
        sim.child.try_wait().unwrap().is_none(),
        "the simulator exited while its reader stalled"
    );
    // Reading again: telemetry flows, newer than what came before the stall.
    let mut after = next_telemetry(&mut sim);
    while after.seq <= before.seq + 100 {
        after = next_telemetry(&mut sim);
    }
    let summary = finish(sim);
    assert!(
        summary["send_errors"].as_u64().unwrap() > 0,
        "{kind}: the stalled writes were counted: {summary}"
    );
}

/// What one run of the Python client against the simulated robot showed.
struct Drive {
    /// The client's own result line.
    client: serde_json::Value,
    /// The simulator's summary.
    summary: serde_json::Value,
    /// The farthest the machine's swing got from where it started, from its ground truth.
    swing_travel_rad: f64,
}

/// Runs the Python UDP client against `vcrd robot-sim --udp` (with `robot_key` as its key
/// file, if any).
fn python_drives(python: &str, robot_key: Option<&std::path::Path>, client: &[&str]) -> Drive {
    use std::io::BufRead as _;
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/clients/udp_driver.py");
    let mut py = Process::new(python)
        .arg(script)
        .args(client)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(py.stdout.take().unwrap());
    let mut port = String::new();
    out.read_line(&mut port).unwrap();
    let peer = format!("127.0.0.1:{}", port.trim());
    let truth =
        std::env::temp_dir().join(format!("vcrd-truth-{}-{}", std::process::id(), port.trim()));
    let truth_arg = truth.display().to_string();
    let mut args = vec![
        "robot-sim",
        "--truth",
        &truth_arg,
        "--udp",
        "127.0.0.1:0",
        "--udp-peer",
        &peer,
        "--delay-ms",
        "0",
        "--jitter-ms",
        "0",
        "--loss",
        "0",
        "--noise",
        "0",
        "--exit-on-stdin-close",
    ];
    let key_arg;
    if let Some(k) = robot_key {
        key_arg = k.display().to_string();
        args.extend(["--key-file", &key_arg]);
    }
    let sim = vcrd_piped(&args);
    let mut result = String::new();
    out.read_line(&mut result).unwrap();
    assert!(py.wait().unwrap().success(), "the Python client failed");
    let mut sim = sim;
    drop(sim.stdin.take());
    let done = sim.wait_with_output().unwrap();
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    let swings: Vec<f64> = std::fs::read_to_string(&truth)
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()?["swing_rad"].as_f64())
        .collect();
    let _ = std::fs::remove_file(&truth);
    let start = swings.first().copied().unwrap_or(0.0);
    Drive {
        client: serde_json::from_str(&result).unwrap_or_else(|e| panic!("{e}: {result:?}")),
        summary: serde_json::from_slice(&done.stdout).unwrap(),
        swing_travel_rad: swings.iter().map(|s| (s - start).abs()).fold(0.0, f64::max),
    }
}

fn moved(r: &serde_json::Value, key: &str) -> f64 {
    (r[key].as_f64().unwrap() - r["start_swing_rad"].as_f64().unwrap()).abs()
}

#[test]
fn only_frames_sealed_with_the_key_drive_the_robot_over_udp() {
    let _one_at_a_time = serial();
    let Some(python) = support::python_with(
        "cryptography.hazmat.primitives.ciphers.aead",
        "cryptography",
    ) else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("vcrd-key-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key = wire::auth::Key::generate().unwrap();
    let key_file = dir.join("link.key");
    std::fs::write(&key_file, key.to_hex_file()).unwrap();
    let hex = key.to_hex_file();
    let hex = hex.trim();

    // Without a key, a program on the host swings the machine (the attack this prevents) ...
    let d = python_drives(&python, None, &["--mode", "plain"]);
    assert!(
        d.swing_travel_rad > 0.4,
        "the plain client did not drive it: {}",
        d.client
    );
    // ... and with one it moves nothing, and every frame is counted as unauthenticated.
    let d = python_drives(
        &python,
        Some(&key_file),
        &["--mode", "plain", "--seconds", "2"],
    );
    assert!(d.swing_travel_rad < 0.01, "{}", d.swing_travel_rad);
    let f = &d.summary["link"]["framing"];
    assert!(f["unauthenticated"].as_u64().unwrap() > 50, "{}", d.summary);
    assert_eq!(d.summary["commands"], 0, "{}", d.summary);
    // The wrong key: nothing moves, every frame fails its tag, no telemetry decrypts.
    let wrong = "11".repeat(32);
    let d = python_drives(
        &python,
        Some(&key_file),
        &["--mode", "sealed", "--key", &wrong, "--seconds", "2"],
    );
    assert!(d.swing_travel_rad < 0.01, "{}", d.swing_travel_rad);
    assert_eq!(
        d.client["telemetry"], 0,
        "the wrong key decrypted telemetry: {}",
        d.client
    );
    let f = &d.summary["link"]["framing"];
    assert!(f["auth_failures"].as_u64().unwrap() > 50, "{}", d.summary);
    assert_eq!(d.summary["commands"], 0, "{}", d.summary);
    // The right key, sealed by an independent implementation: it drives the machine, and
    // the robot's sealed telemetry decrypts there. Then its recorded frames, replayed from
    // another socket once the machine is back at zero, move nothing and are counted.
    let d = python_drives(
        &python,
        Some(&key_file),
        &["--mode", "replay", "--key", hex],
    );
    let r = &d.client;
    assert!(moved(r, "driven_swing_rad") > 0.4, "{r}");
    assert!(moved(r, "returned_swing_rad") < 0.05, "{r}");
    assert!(moved(r, "swing_rad") < 0.05, "the replay moved it: {r}");
    let f = &d.summary["link"]["framing"];
    assert!(f["replays"].as_u64().unwrap() > 50, "{}", d.summary);
}

/// A daemon configuration for a serial link on `device`, in `dir`. The robot end here has no
/// sensor noise, so the frozen-telemetry check is off.
fn serial_config(dir: &std::path::Path, device: &str) -> std::path::PathBuf {
    let config = dir.join("vcrd.toml");
    std::fs::write(
        &config,
        format!(
            "[link]\ntransport = \"serial\"\ndevice = \"{device}\"\n[safety]\ntelemetry_freeze_s = 0.0\n\
             [input]\nkind = \"demo\"\nscripted_on_machine = true\n"
        ),
    )
    .unwrap();
    config
}

/// A pty pair whose ends a spawned daemon does not inherit: a master left open in the daemon
/// would keep the line up after the test closes its end.
#[allow(unsafe_code)]
fn pty_pair() -> (serialport::TTYPort, serialport::TTYPort) {
    use nix::fcntl::{FcntlArg, FdFlag, fcntl};
    use std::os::fd::{AsRawFd as _, BorrowedFd};
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    for fd in [master.as_raw_fd(), slave.as_raw_fd()] {
        // SAFETY: the descriptors belong to the ports just opened, which outlive this call.
        let fd = unsafe { BorrowedFd::borrow_raw(fd) };
        fcntl(fd, FcntlArg::F_SETFD(FdFlag::FD_CLOEXEC)).unwrap();
    }
    (master, slave)
}

/// The robot end of a serial line on a pty master, as the test controls it.
#[derive(Default)]
struct RobotEnd {
    stop: std::sync::atomic::AtomicBool,
    /// While set, the robot reads nothing (a stalled reader) but still sends telemetry.
    deaf: std::sync::atomic::AtomicBool,
    /// Messages it has read.
    heard: std::sync::atomic::AtomicU64,
}

/// Runs the robot end on `master`: telemetry every 10 ms from a simulated machine, commands
/// read unless deaf, until stopped.
fn robot_on(
    master: serialport::TTYPort,
    end: std::sync::Arc<RobotEnd>,
) -> std::thread::JoinHandle<()> {
    use rand::SeedableRng as _;
    use std::sync::atomic::Ordering::SeqCst;
    std::thread::spawn(move || {
        let robot = kinematics::Robot::builtin().unwrap();
        let mut sim =
            robot_sim::SimRobot::new(robot.clone(), plant::Params::nominal(&robot), 200_000);
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut t = SerialTransport::from_port("pty master", Box::new(master), None);
        let clock = MonotonicClock::new();
        while !end.stop.load(SeqCst) {
            let now = clock.now_us();
            sim.step(now);
            if end.deaf.load(SeqCst) {
                std::thread::sleep(Duration::from_millis(10));
            } else if let Ok(Some(m)) = t.recv(Duration::from_millis(10)) {
                end.heard.fetch_add(1, SeqCst);
                sim.on_message(m, clock.now_us());
            }
            let _ = t.send(&Message::Telemetry(sim.telemetry(clock.now_us(), &mut rng)));
        }
    })
}

#[test]
fn an_unplugged_serial_device_that_comes_back_is_opened_again() {
    use std::sync::Arc;
    use std::sync::atomic::Ordering;
    let _one_at_a_time = serial();
    let dir = std::env::temp_dir().join(format!("vcrd-replug-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The device path the daemon is configured with, as udev's by-id links are.
    let device = dir.join("robot-link");
    let plug = |slave: &serialport::TTYPort| {
        let _ = std::fs::remove_file(&device);
        std::os::unix::fs::symlink(slave.name().unwrap(), &device).unwrap();
    };
    let (master, slave) = pty_pair();
    plug(&slave);
    let config = serial_config(&dir, &device.display().to_string());
    let end = Arc::new(RobotEnd::default());
    let robot = robot_on(master, end.clone());
    let mut d = support::Daemon::with_config(&config);
    d.wait_running(1.0);
    // Unplugged: the line closes under the daemon.
    end.stop.store(true, Ordering::SeqCst);
    robot.join().unwrap();
    drop(slave);
    d.wait_for("the link error", |l| {
        l.contains("error: link:").then_some(())
    });
    d.wait_for("the link alarm", |l| l.contains("link alarm").then_some(()));
    // Plugged in again: a new line behind the same path.
    let (master, slave) = pty_pair();
    plug(&slave);
    let end = Arc::new(RobotEnd::default());
    let robot = robot_on(master, end.clone());
    d.wait_for("the device back", |l| {
        l.contains("device open again").then_some(())
    });
    d.wait_for("telemetry without the alarm", |l| {
        (l.starts_with("t ") && !l.contains("link alarm")).then_some(())
    });
    assert!(d.child.try_wait().unwrap().is_none(), "the daemon exited");
    end.stop.store(true, Ordering::SeqCst);
    drop(d);
    robot.join().unwrap();
    drop(slave);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_robot_that_stops_reading_for_seconds_does_not_stall_or_end_the_daemon() {
    use std::sync::Arc;
    use std::sync::atomic::Ordering::SeqCst;
    let _one_at_a_time = serial();
    let dir = std::env::temp_dir().join(format!("vcrd-deaf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (master, slave) = pty_pair();
    let config = serial_config(&dir, &slave.name().unwrap());
    let end = Arc::new(RobotEnd::default());
    let robot = robot_on(master, end.clone());
    let d = support::Daemon::with_config(&config);
    d.wait_running(1.0);
    // The robot stops reading: the line's buffer fills and the daemon's writes time out.
    end.deaf.store(true, SeqCst);
    d.wait_for("the stalled-reader warning", |l| {
        l.contains("the robot is not reading").then_some(())
    });
    // The daemon's loop keeps running through the stall: two more status lines.
    for _ in 0..2 {
        d.wait_for("a status line", |l| l.starts_with("t ").then_some(()));
    }
    // Reading again: commands arrive again.
    let before = end.heard.load(SeqCst);
    end.deaf.store(false, SeqCst);
    let deadline = Instant::now() + support::HANG_GUARD;
    while end.heard.load(SeqCst) < before + 100 {
        assert!(Instant::now() < deadline, "no commands after the stall");
        std::thread::sleep(Duration::from_millis(20));
    }
    let v = d.interrupt();
    assert!(v["link"]["write_errors"].as_u64().unwrap() > 0, "{v}");
    assert_eq!(
        v["link"]["reopens"], 0,
        "a stall is not a failed device: {v}"
    );
    end.stop.store(true, SeqCst);
    robot.join().unwrap();
    drop(slave);
    let _ = std::fs::remove_dir_all(&dir);
}
