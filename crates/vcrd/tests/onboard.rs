//! The whole machine side as processes: `vcrd onboard` (the onboard controller and its CANopen
//! master) and its devices on the other end of a cable of two pseudo-terminals, the test as
//! the daemon over UDP. The devices are `vcrd robot-sim --devices-slcan` (the valve drives and
//! encoders as nodes, the plant behind them): the boot, the servo through the bus, link loss
//! holding the drives. Or they are python `canopen` nodes from the committed EDS files, an
//! independent implementation: booted, configured, made ACTIVE, and their setpoints following
//! the servo as the Python side receives them. And `vcrd onboard --zenoh` on the fleet: taken
//! and driven through a Zenoh router by a station's end as `vcrd run` opens it.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::io::{Read as _, Write as _};

use serialport::SerialPort as _;
use std::time::{Duration, Instant};

use kinematics::Robot;

use support::{Daemon, HANG_GUARD};
use transport::UdpTransport;
use wire::Transport as _;
use wire::protocol::{Command, Message, Telemetry, command_flags, fault_flags, status_flags};

/// Joins two pseudo-terminals' master ends byte for byte, both ways: a cable between the
/// programs that open their other ends. The pairs' slave ends come back to be held open.
fn cable() -> (String, String, Vec<serialport::TTYPort>) {
    let (a, a_end) = serialport::TTYPort::pair().unwrap();
    let (b, b_end) = serialport::TTYPort::pair().unwrap();
    let paths = (a_end.name().unwrap(), b_end.name().unwrap());
    // Each direction waits for its reader, however long a busy machine keeps it: a cable
    // loses nothing (the programs' own writes time out when the other end is slow).
    let pipe = |mut from: serialport::TTYPort, mut to: serialport::TTYPort| {
        std::thread::spawn(move || {
            from.set_timeout(Duration::from_secs(3600)).unwrap();
            to.set_timeout(Duration::from_secs(3600)).unwrap();
            let mut buf = [0u8; 4096];
            while let Ok(n) = from.read(&mut buf) {
                if n == 0 || to.write_all(&buf[..n]).is_err() {
                    break;
                }
            }
        })
    };
    let (a2, b2) = (a.try_clone_native().unwrap(), b.try_clone_native().unwrap());
    pipe(a, b2);
    pipe(b, a2);
    (paths.0, paths.1, vec![a_end, b_end])
}

/// `vcrd onboard` on the bus at `tty`, its link to this test (the daemon) over UDP, once it
/// says every node is operational (that line too).
fn booted_onboard(tty: &str) -> (UdpTransport, Daemon, String) {
    let link = UdpTransport::bind("127.0.0.1:0", None, None).unwrap();
    let us = link.local_addr().unwrap().to_string();
    let onboard = Daemon::start(&[
        "onboard",
        "--udp",
        "127.0.0.1:0",
        "--udp-peer",
        &us,
        "--bus-slcan",
        tty,
    ]);
    let line = onboard.wait_for("every node operational", |l| {
        l.contains("every node operational").then(|| l.to_owned())
    });
    (link, onboard, line)
}

fn next_telemetry(link: &mut UdpTransport) -> Telemetry {
    let deadline = Instant::now() + HANG_GUARD;
    while Instant::now() < deadline {
        if let Some(Message::Telemetry(t)) = link.recv(Duration::from_millis(50)).unwrap() {
            return t;
        }
    }
    panic!("no telemetry from the onboard controller");
}

/// The last line of the truth file, once one is there.
fn last_truth(path: &std::path::Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str(text.lines().rev().find(|l| l.ends_with('}'))?).ok()
}

#[test]
fn the_onboard_controller_boots_the_simulated_devices_drives_them_and_holds_them_on_link_loss() {
    let _one = support::one_at_a_time();
    let (devices_tty, onboard_tty, _ends) = cable();
    let truth = std::env::temp_dir().join(format!("vcrd-onboard-truth-{}", std::process::id()));
    let truth_arg = truth.display().to_string();
    let devices = Daemon::start(&[
        "robot-sim",
        "--devices-slcan",
        &devices_tty,
        "--truth",
        &truth_arg,
        "--telemetry-hz",
        "200",
    ]);
    let (mut link, onboard, _) = booted_onboard(&onboard_tty);
    // Booted: telemetry without the NODE fault, holding.
    let deadline = Instant::now() + HANG_GUARD;
    let mut tel = next_telemetry(&mut link);
    while tel.faults & fault_flags::NODE != 0 && Instant::now() < deadline {
        tel = next_telemetry(&mut link);
    }
    assert_eq!(tel.faults & fault_flags::NODE, 0, "{tel:?}");
    assert_eq!(tel.status & status_flags::ENABLED, 0);

    // Command the boom 30 mm in from where the encoders say it is.
    let robot = Robot::builtin().unwrap();
    let home = robot.actuators(&robot.home()).unwrap();
    let mut c = Command {
        flags: command_flags::ENABLE,
        swing_target_rad: home.swing_rad as f32,
        ..Command::default()
    };
    for (t, s) in c.cylinders.iter_mut().zip(home.strokes_m) {
        t.stroke_m = s as f32;
    }
    c.cylinders[0].stroke_m -= 0.03;
    let target = c.cylinders[0].stroke_m;
    let deadline = Instant::now() + HANG_GUARD;
    let mut last_sent;
    loop {
        c.seq += 1;
        link.send(&Message::Command(c)).unwrap();
        last_sent = Instant::now();
        tel = next_telemetry(&mut link);
        let settled = (tel.cylinders[0].stroke_m - target).abs() < 0.002;
        if tel.status & status_flags::ENABLED != 0 && settled {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the boom never got there: {tel:?}"
        );
    }
    let moving = last_truth(&truth).expect("no ground truth");
    assert_eq!(
        moving["enabled"], true,
        "the drives are not all ACTIVE: {moving}"
    );

    // Link loss: no more commands. The drives go to HOLD (the truth's `enabled` false).
    let watchdog = Duration::from_secs_f64(robot.description().controller.watchdog_s);
    let deadline = Instant::now() + HANG_GUARD;
    let held_at = loop {
        if last_truth(&truth).is_some_and(|t| t["enabled"] == false) {
            break Instant::now();
        }
        assert!(Instant::now() < deadline, "the drives never held");
        std::thread::sleep(Duration::from_millis(1));
    };
    let after = held_at.duration_since(last_sent);
    assert!(
        after > watchdog,
        "held {after:?} after the last command, before the watchdog"
    );
    eprintln!(
        "link loss over the bus: drives in HOLD {} ms after the watchdog time (truth at 200 Hz)",
        (after - watchdog).as_millis()
    );
    // Telemetry queued before the loss comes first; the tripped watchdog follows.
    let deadline = Instant::now() + HANG_GUARD;
    while tel.status & status_flags::WATCHDOG_TRIPPED == 0 {
        assert!(
            Instant::now() < deadline,
            "the telemetry never said so: {tel:?}"
        );
        tel = next_telemetry(&mut link);
    }
    assert_eq!(tel.status & status_flags::ENABLED, 0, "{tel:?}");

    // Five more seconds of the bus as it runs, for its timing; then the figures.
    let until = Instant::now() + Duration::from_secs(5);
    while Instant::now() < until {
        let _ = next_telemetry(&mut link);
    }
    let onboard = onboard.interrupt();
    eprintln!(
        "bus: planned {:.0} frames/s ({:.1} % of the bitrate, worst-case stuffing), seen {:.0} frames/s",
        onboard["bus_planned_frames_per_s"].as_f64().unwrap(),
        100.0 * onboard["bus_planned_load"].as_f64().unwrap(),
        onboard["bus_frames_per_s"].as_f64().unwrap(),
    );
    eprintln!(
        "boom encoder TPDO at the master: {}",
        onboard["encoder_tpdo"]
    );
    assert!(onboard["watchdog_trips"].as_u64() == Some(1), "{onboard}");
    assert!(onboard["boot_ms"].as_f64().is_some(), "{onboard}");
    let devices = devices.interrupt();
    eprintln!("SYNC at the devices: {}", devices["sync"]);
    // Measured, not held to a rate: on a busy machine a full pty drops frames, and counts it.
    assert!(devices["sync"]["count"].as_u64().unwrap() > 0, "{devices}");
    let nodes = devices["nodes"].as_array().unwrap();
    assert_eq!(nodes.len(), 10, "{devices}");
    assert!(
        nodes[..5]
            .iter()
            .all(|n| n.as_str().unwrap().ends_with("operational HOLD")),
        "{devices}"
    );
    let _ = std::fs::remove_file(&truth);
}

/// A command holding the home pose, the boom `boom_m` from its home stroke.
fn home_command(robot: &Robot, boom_m: f32) -> Command {
    let home = robot.actuators(&robot.home()).unwrap();
    let mut c = Command {
        flags: command_flags::ENABLE,
        swing_target_rad: home.swing_rad as f32,
        ..Command::default()
    };
    for (t, s) in c.cylinders.iter_mut().zip(home.strokes_m) {
        t.stroke_m = s as f32;
    }
    c.cylinders[0].stroke_m += boom_m;
    c
}

/// What the Python machine holds now: its drives' setpoints and states, its strokes.
/// Sends `c` (its sequence counting on) until every python drive reports `state`.
fn command_until_drives(
    link: &mut UdpTransport,
    machine: &mut support::PythonEnd,
    c: &mut Command,
    state: &str,
) {
    let deadline = Instant::now() + HANG_GUARD;
    loop {
        c.seq += 1;
        link.send(&Message::Command(*c)).unwrap();
        let _ = next_telemetry(link);
        let r = report(machine);
        if r["states"]
            .as_object()
            .unwrap()
            .values()
            .all(|s| s == state)
        {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "the drives are never {state}: {r}"
        );
    }
}

fn report(machine: &mut support::PythonEnd) -> serde_json::Value {
    machine.tell("report");
    machine.expect("report")
}

/// The Python machine (`canopen_machine.py`): the described bus's ten nodes, ready.
fn python_machine(python: &str, tty: &str, robot: &Robot) -> support::PythonEnd {
    let dir = env!("CARGO_MANIFEST_DIR");
    let b = robot.description().bus;
    let home = robot.actuators(&robot.home()).unwrap();
    let params = plant::Params::nominal(robot);
    let bus = serde_json::json!({
        "valves": [b.valve_nodes[0], b.valve_nodes[1], b.valve_nodes[2], b.valve_nodes[3], b.swing_valve_node],
        "linear": b.stroke_encoder_nodes,
        "rotary": b.swing_encoder_node,
        "strokes_m": home.strokes_m,
        "swing_rad": home.swing_rad,
        "full_speed_m_s": params.axes.map(|a| a.max_speed_m_s),
        "swing_full_rad_s": params.swing.max_speed_rad_s,
        "stroke_step_m": b.stroke_step_m,
        "stroke_speed_step_m_s": b.stroke_speed_step_m_s,
        "swing_counts_per_rev": b.swing_counts_per_rev,
        "swing_speed_step_rad_s": b.swing_speed_step_rad_s,
    });
    let args = [
        tty.to_owned(),
        format!("{dir}/../../assets/eds"),
        bus.to_string(),
    ];
    let machine = support::PythonEnd::start(python, "canopen_machine.py", &args);
    machine.expect("ready");
    machine
}

/// The Python machine on one end of a cable and the other end's path, for a test that holds
/// the one-at-a-time lock; `None` where there is no Python with the packages.
fn python_on_cable(
    robot: &Robot,
) -> Option<(support::PythonEnd, String, Vec<serialport::TTYPort>)> {
    let python = support::python_with("canopen, can, serial", "canopen python-can pyserial")?;
    let (machine_tty, onboard_tty, ends) = cable();
    Some((
        python_machine(&python, &machine_tty, robot),
        onboard_tty,
        ends,
    ))
}

#[test]
fn the_onboard_controller_boots_python_canopen_nodes_and_their_setpoints_follow_the_servo() {
    let _one = support::one_at_a_time();
    let robot = Robot::builtin().unwrap();
    let Some((mut machine, onboard_tty, _ends)) = python_on_cable(&robot) else {
        return;
    };
    let (mut link, onboard, boot_line) = booted_onboard(&onboard_tty);
    eprintln!("python canopen nodes: {boot_line}");
    let valve = robot.description().bus.valve_nodes[0].to_string();
    let mut c = home_command(&robot, -0.03);
    let target = f64::from(c.cylinders[0].stroke_m);
    // The first commands: every drive ACTIVE, the boom's setpoint opening it inwards.
    let deadline = Instant::now() + HANG_GUARD;
    let first = loop {
        c.seq += 1;
        link.send(&Message::Command(c)).unwrap();
        let _ = next_telemetry(&mut link);
        let r = report(&mut machine);
        let states = r["states"].as_object().unwrap();
        if states.values().all(|s| s == "ACTIVE") && r["setpoints"][&valve].as_i64() != Some(0) {
            break r;
        }
        assert!(
            Instant::now() < deadline,
            "the drives never became ACTIVE: {r}"
        );
    };
    let opening = first["setpoints"][&valve].as_i64().unwrap();
    assert!(opening < 0, "the boom's valve opens the wrong way: {first}");
    // The servo closes on the target: the setpoint the drive receives shrinks as the stroke
    // the encoder reports nears it.
    let deadline = Instant::now() + HANG_GUARD;
    let settled = loop {
        c.seq += 1;
        link.send(&Message::Command(c)).unwrap();
        let _ = next_telemetry(&mut link);
        let r = report(&mut machine);
        if (r["strokes_m"][0].as_f64().unwrap() - target).abs() < 0.001 {
            break r;
        }
        assert!(Instant::now() < deadline, "the boom never got there: {r}");
    };
    let closing = settled["setpoints"][&valve].as_i64().unwrap();
    assert!(closing.abs() < opening.abs() / 4, "{first} then {settled}");
    eprintln!("boom valve setpoint {opening} at the start, {closing} at 1 mm from the target");

    // The arm's encoder off the bus: the link names it, and every drive holds.
    let arm_encoder = robot.description().bus.stroke_encoder_nodes[1];
    machine.tell(&format!("silence {arm_encoder}"));
    machine.expect("silenced");
    let deadline = Instant::now() + HANG_GUARD;
    let named = loop {
        c.seq += 1;
        link.send(&Message::Command(c)).unwrap();
        if let Some(Message::MachineFault(f)) = link.recv(Duration::from_millis(20)).unwrap()
            && f.active
            && f.what == wire::protocol::machine_fault::SILENT
        {
            break f;
        }
        assert!(Instant::now() < deadline, "no fault named the silent node");
    };
    assert_eq!(named.node, arm_encoder);
    command_until_drives(&mut link, &mut machine, &mut c, "HOLD");
    onboard.wait_for("the log names it", |l| {
        l.contains(&format!("node {arm_encoder} (arm encoder) is silent"))
            .then_some(())
    });
    let summary = onboard.interrupt();
    // On a busy machine the Python nodes fall behind and the pty fills: writes that time out
    // are a slow peer, counted. Nothing else may fail (a signal's interrupted read did once).
    let last = summary["last_bus_error"].as_str().unwrap_or("");
    assert!(last.is_empty() || last.ends_with("timed out"), "{summary}");
}

#[test]
fn the_daemons_status_line_names_a_silent_node_on_the_machines_bus() {
    let _one = support::one_at_a_time();
    let robot = Robot::builtin().unwrap();
    let Some((mut machine, onboard_tty, _ends)) = python_on_cable(&robot) else {
        return;
    };
    // A port for the onboard controller: the daemon's configuration must name it.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let onboard_addr = format!("127.0.0.1:{port}");
    let onboard = Daemon::start(&[
        "onboard",
        "--udp",
        &onboard_addr,
        "--bus-slcan",
        &onboard_tty,
    ]);
    onboard.wait_for("every node operational", |l| {
        l.contains("every node operational").then_some(())
    });
    let dir = std::env::temp_dir().join(format!("vcrd-onboard-daemon-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("vcrd.toml");
    std::fs::write(
        &config,
        format!(
            "[link]\ntransport = \"udp\"\ndevice = \"{onboard_addr}\"\nlocal_udp = \"127.0.0.1:0\"\n\
             [input]\nkind = \"demo\"\nscripted_on_machine = true\n"
        ),
    )
    .unwrap();
    let daemon = Daemon::with_config(&config);
    daemon.wait_running(1.0);
    let wrist_valve = robot.description().bus.valve_nodes[2];
    machine.tell(&format!("silence {wrist_valve}"));
    machine.expect("silenced");
    let line = daemon.wait_for("the status line naming the node", |l| {
        let said = l.split(" | machine: ").nth(1)?;
        (l.starts_with("t ")
            && said.contains(&format!("node {wrist_valve} (wrist valve) "))
            && said.contains("silent"))
        .then(|| l.to_owned())
    });
    eprintln!("{line}");
    let _ = daemon.interrupt();
    let _ = onboard.interrupt();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The onboard computer dies (SIGKILL: no heartbeat, SYNC or RPDO from that instant) with the
/// drives ACTIVE, three times: python `canopen`'s drives (their heartbeat consumer is the
/// script's own code, from the 0x1016:1 `vcrd onboard` wrote at boot) each go to FAULT_HOLD on
/// their own, their spools closed, after at least the consumer time.
#[test]
fn the_python_drives_fault_on_their_own_when_the_onboard_controller_dies() {
    let _one = support::one_at_a_time();
    let robot = Robot::builtin().unwrap();
    let b = robot.description().bus;
    let consumer_ms = f64::from(b.master_consumer_ms);
    let valves = [
        b.valve_nodes[0],
        b.valve_nodes[1],
        b.valve_nodes[2],
        b.valve_nodes[3],
        b.swing_valve_node,
    ];
    for death in 0..3 {
        let Some((mut machine, onboard_tty, _ends)) = python_on_cable(&robot) else {
            return;
        };
        let (mut link, mut onboard, _) = booted_onboard(&onboard_tty);
        let mut c = home_command(&robot, 0.0);
        command_until_drives(&mut link, &mut machine, &mut c, "ACTIVE");
        onboard.child.kill().unwrap();
        let _ = onboard.child.wait();
        let mut faulted = std::collections::BTreeMap::new();
        while faulted.len() < valves.len() {
            let e = machine.expect("drive");
            if e["state"] == "FAULT_HOLD" {
                faulted.insert(
                    e["node"].as_u64().unwrap() as u8,
                    e["after_ms"].as_f64().unwrap(),
                );
            }
        }
        assert!(
            faulted.keys().copied().eq(valves.iter().copied()),
            "{faulted:?}"
        );
        for (node, after_ms) in &faulted {
            assert!(
                *after_ms >= consumer_ms,
                "death {death}: node {node} after {after_ms} ms"
            );
        }
        eprintln!(
            "death {death}: every python drive in FAULT_HOLD {:.0}–{:.0} ms after the master's last heartbeat (consumer time {consumer_ms} ms)",
            faulted.values().copied().fold(f64::MAX, f64::min),
            faulted.values().copied().fold(0.0, f64::max)
        );
        let r = report(&mut machine);
        for v in valves {
            assert_eq!(r["spools"][v.to_string()].as_f64(), Some(0.0), "{r}");
        }
    }
}

/// A Zenoh router (Eclipse Zenoh's Python binding, router mode) on loopback at `port`, until
/// dropped.
struct Router(std::process::Child);

impl Router {
    fn start(python: &str, port: u16) -> Self {
        use std::io::BufRead as _;
        let script =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/clients/zenoh_peer.py");
        let mut child = std::process::Command::new(python)
            .arg(script)
            .args(["router", &format!("tcp/127.0.0.1:{port}")])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert_eq!(line.trim(), "ready");
        Self(child)
    }
}

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn the_onboard_controller_on_the_fleet_is_taken_and_driven_over_zenoh() {
    let _one = support::one_at_a_time();
    let Some(python) = support::python_with("zenoh", "eclipse-zenoh") else {
        return;
    };
    let port = vcr_tests::free_tcp_port();
    let _router = Router::start(&python, port);
    let dir = support::scratch("onboard-zenoh");
    let key = wire::auth::Key::generate().unwrap();
    std::fs::write(dir.join("centre-1.key"), key.to_hex_file()).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let machine_file = dir.join("machine.toml");
    std::fs::write(
        &machine_file,
        format!(
            "machine = \"site-a/exc-3\"\nmode = \"client\"\nconnect = [\"{endpoint}\"]\n\
             [[stations]]\nname = \"centre-1\"\nkey_file = \"centre-1.key\"\n"
        ),
    )
    .unwrap();
    let (devices_tty, onboard_tty, _ends) = cable();
    let truth = dir.join("truth.jsonl");
    let truth_arg = truth.display().to_string();
    let _devices = Daemon::start(&[
        "robot-sim",
        "--devices-slcan",
        &devices_tty,
        "--truth",
        &truth_arg,
    ]);
    let machine_arg = machine_file.display().to_string();
    let onboard = Daemon::start(&[
        "onboard",
        "--zenoh",
        &machine_arg,
        "--bus-slcan",
        &onboard_tty,
    ]);
    onboard.wait_for("every node operational", |l| {
        l.contains("every node operational").then_some(())
    });

    // The station's end, as `vcrd run` opens it with `transport = "zenoh"`.
    let settings = fleet::ZenohSettings {
        machine: "site-a/exc-3".into(),
        station: "centre-1".into(),
        mode: fleet::ZenohMode::Client,
        connect: vec![endpoint],
        ..fleet::ZenohSettings::default()
    };
    let address = transport::LinkAddress::Zenoh {
        settings: Box::new(settings),
        end: transport::ZenohEnd::Station,
    };
    let clock = wire::MonotonicClock::new();
    let mut link =
        transport::open(&address, clock, Some((&key, wire::auth::Direction::Uplink))).unwrap();

    // Taken with the deadman released first, then the boom commanded 30 mm in: the drives
    // become ACTIVE and the encoders follow, through the fleet and the bus.
    let robot = Robot::builtin().unwrap();
    let mut c = home_command(&robot, -0.03);
    let target = c.cylinders[0].stroke_m;
    let deadline = Instant::now() + HANG_GUARD;
    let mut released = 0;
    loop {
        c.seq += 1;
        c.flags = if released < 20 {
            0
        } else {
            command_flags::ENABLE
        };
        link.send(&Message::Command(c)).unwrap();
        while let Some(m) = link.recv(Duration::from_millis(10)).unwrap() {
            let Message::Telemetry(t) = m else { continue };
            released += 1;
            let there = (t.cylinders[0].stroke_m - target).abs() < 0.002;
            if t.status & status_flags::ENABLED != 0 && there {
                let shown = link.standing().unwrap_or_default();
                assert!(shown.contains("lease granted"), "{shown}");
                let moving = last_truth(&truth).expect("no ground truth");
                assert_eq!(moving["enabled"], true, "{moving}");
                let summary = onboard.interrupt();
                assert_eq!(summary["link"]["framing"]["auth_failures"], 0, "{summary}");
                let _ = std::fs::remove_dir_all(&dir);
                return;
            }
        }
        assert!(
            Instant::now() < deadline,
            "the boom never got there over the fleet"
        );
    }
}
