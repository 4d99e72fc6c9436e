//! The simulated robot as a real machine's chain (`[sim] bus = true`) behind a real UDP link,
//! the test as the daemon: what comes over the link is only what was measured.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use kinematics::Robot;
use plant::SimulatedMachine;
use robot_sim::process::{SimOptions, TruthSink};
use transport::{LinkAddress, UdpTransport};
use wire::Transport as _;
use wire::protocol::Message;

#[test]
fn the_chain_reports_only_measured_values_from_its_first_telemetry_on() {
    let mut link = UdpTransport::bind("127.0.0.1:0", None, None).unwrap();
    let us = link.local_addr().unwrap();
    let options = SimOptions {
        link: LinkAddress::Udp {
            bind: "127.0.0.1:0".into(),
            peer: Some(us),
        },
        key: None,
        machine: SimulatedMachine {
            delay_ms: 0.0,
            jitter_ms: 0.0,
            loss: 0.0,
            bus: true,
            ..SimulatedMachine::default()
        },
        telemetry_hz: 100.0,
        watchdog_ms: None,
        noise: 1.0,
        payload_kg: 0.0,
        bricks: Vec::new(),
        site: Default::default(),
        brick_mass_kg: None,
        truth: TruthSink::None,
        watch: None,
        duration_s: Some(2.0),
        radio: None,
    };
    let robot = Robot::builtin().unwrap();
    let home = robot.actuators(&robot.home()).unwrap();
    let chain = std::thread::spawn(move || {
        robot_sim::process::run(robot, &options, &AtomicBool::new(false))
    });
    let (mut telemetry, mut heartbeats) = (0, 0);
    let deadline = Instant::now() + Duration::from_secs(120);
    while telemetry < 100 && Instant::now() < deadline {
        match link.recv(Duration::from_millis(50)).unwrap() {
            Some(Message::Telemetry(t)) => {
                telemetry += 1;
                for (c, s) in t.cylinders.iter().zip(home.strokes_m) {
                    assert!(
                        (f64::from(c.stroke_m) - s).abs() < 0.005,
                        "telemetry {telemetry} says a stroke of {} where the machine holds {s}",
                        c.stroke_m
                    );
                }
            }
            Some(Message::Heartbeat(_)) => heartbeats += 1,
            _ => {}
        }
    }
    assert_eq!(
        telemetry, 100,
        "{heartbeats} heartbeats and too little telemetry"
    );
    let summary: serde_json::Value = serde_json::from_str(&chain.join().unwrap().unwrap()).unwrap();
    assert!(
        summary["onboard"]["boot_ms"].as_f64().is_some(),
        "{summary}"
    );
    assert_eq!(summary["devices"]["nodes"].as_array().unwrap().len(), 10);
}
