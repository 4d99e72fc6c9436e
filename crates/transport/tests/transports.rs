//! UDP on loopback through the conditioner, and SocketCAN where an interface exists.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use transport::UdpTransport;
use wire::protocol::{Heartbeat, Message};
use wire::{Clock, Conditioned, Impairment, MonotonicClock, Transport};

#[test]
fn udp_through_a_conditioned_link_arrives_late_by_the_delay() {
    let clock = MonotonicClock::new();
    let robot = UdpTransport::bind("127.0.0.1:0", None).unwrap();
    let robot_addr = robot.local_addr().unwrap();
    let daemon = UdpTransport::bind("127.0.0.1:0", Some(robot_addr)).unwrap();
    let mut daemon = Conditioned::new(
        daemon,
        clock,
        Impairment::delay(30.0),
        Impairment::default(),
        1,
    );
    let mut robot = robot;
    let mut delays = Vec::new();
    for seq in 0..20u32 {
        daemon
            .send(&Message::Heartbeat(Heartbeat {
                seq,
                time_us: clock.now_us(),
            }))
            .unwrap();
        // Keep polling the daemon side so the conditioner releases what is due.
        let deadline = Instant::now() + Duration::from_millis(200);
        loop {
            let _ = daemon.recv(Duration::from_micros(200)).unwrap();
            if let Some(Message::Heartbeat(h)) = robot.recv(Duration::from_micros(200)).unwrap() {
                delays.push((clock.now_us() - h.time_us) as f64 * 1e-3);
                break;
            }
            assert!(Instant::now() < deadline, "heartbeat {seq} never arrived");
        }
    }
    let mean = delays.iter().sum::<f64>() / delays.len() as f64;
    assert!((mean - 30.0).abs() < 1.0, "mean one-way delay {mean} ms");
    // The robot answers whoever spoke to it.
    robot
        .send(&Message::Heartbeat(Heartbeat {
            seq: 99,
            time_us: 0,
        }))
        .unwrap();
    let mut got = None;
    let deadline = Instant::now() + Duration::from_millis(200);
    while got.is_none() && Instant::now() < deadline {
        got = daemon.recv(Duration::from_millis(5)).unwrap();
    }
    assert_eq!(
        got,
        Some(Message::Heartbeat(Heartbeat {
            seq: 99,
            time_us: 0
        }))
    );
}

#[cfg(target_os = "linux")]
#[test]
fn socketcan_round_trip_where_a_vcan_interface_exists() {
    use transport::SocketCanTransport;
    let iface = std::env::var("VCR_TEST_CAN").unwrap_or_else(|_| "vcan0".into());
    let clock = MonotonicClock::new();
    let (mut a, mut b) = match (
        SocketCanTransport::open(&iface, 1, clock),
        SocketCanTransport::open(&iface, 1, clock),
    ) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!(
                "skipped: no CAN interface `{iface}` here ({e}); set VCR_TEST_CAN or create vcan0"
            );
            return;
        }
    };
    let cmd = Message::Command(wire::protocol::Command {
        seq: 5,
        send_time_us: clock.now_us(),
        ..Default::default()
    });
    a.send(&cmd).unwrap();
    let got = b.recv(Duration::from_millis(200)).unwrap();
    assert!(matches!(got, Some(Message::Command(c)) if c.seq == 5));
}
