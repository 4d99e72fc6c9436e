//! The whole machine side as processes: `vcrd onboard` (the onboard controller and its CANopen
//! master) and `vcrd robot-sim --devices-slcan` (the valve drives and encoders as nodes, the
//! plant behind them), their slcan lines joined by a cable of two pseudo-terminals, and the
//! test as the daemon over UDP: the boot, the servo through the bus, and link loss holding the
//! drives.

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
    let pipe = |mut from: serialport::TTYPort, mut to: serialport::TTYPort| {
        std::thread::spawn(move || {
            from.set_timeout(Duration::from_secs(3600)).unwrap();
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
    let mut link = UdpTransport::bind("127.0.0.1:0", None, None).unwrap();
    let us = link.local_addr().unwrap().to_string();
    let onboard = Daemon::start(&[
        "onboard",
        "--udp",
        "127.0.0.1:0",
        "--udp-peer",
        &us,
        "--bus-slcan",
        &onboard_tty,
    ]);
    onboard.wait_for("every node operational", |l| {
        l.contains("every node operational").then_some(())
    });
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

    let onboard = onboard.interrupt();
    assert!(onboard["watchdog_trips"].as_u64() == Some(1), "{onboard}");
    assert!(onboard["boot_ms"].as_f64().is_some(), "{onboard}");
    let devices = devices.interrupt();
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
