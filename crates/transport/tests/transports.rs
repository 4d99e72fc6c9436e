//! UDP on loopback through the conditioner, and SocketCAN where an interface exists.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use std::net::UdpSocket;

use transport::{LinkAddress, UdpTransport, link_auth};
use wire::auth::{Direction, Key};
use wire::framing::{MAX_ENCODED, encode};
use wire::protocol::{Heartbeat, Message};
use wire::{Clock, Conditioned, Impairment, MonotonicClock, Transport};

#[test]
fn udp_through_a_conditioned_link_arrives_late_by_the_delay() {
    let clock = MonotonicClock::new();
    let robot = UdpTransport::bind("127.0.0.1:0", None, None).unwrap();
    let robot_addr = robot.local_addr().unwrap();
    let daemon = UdpTransport::bind("127.0.0.1:0", Some(robot_addr), None).unwrap();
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

fn heartbeat(seq: u32) -> Message {
    Message::Heartbeat(Heartbeat { seq, time_us: 0 })
}

/// Receives until `want` arrives (the event), or fails after a generous guard.
fn wait_for(t: &mut UdpTransport, want: &Message) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if t.recv(Duration::from_millis(20)).unwrap().as_ref() == Some(want) {
            return;
        }
    }
    panic!("{want:?} never arrived");
}

/// Whatever arrives within `within` (for checking that nothing does).
fn drain(t: &mut UdpTransport, within: Duration) -> Vec<Message> {
    let deadline = Instant::now() + within;
    let mut got = Vec::new();
    while Instant::now() < deadline {
        got.extend(t.recv(Duration::from_millis(10)).unwrap());
    }
    got
}

#[test]
fn a_keyed_udp_end_takes_only_frames_sealed_with_its_key_and_answers_only_their_sender() {
    let key = Key::generate().unwrap();
    let robot_auth = link_auth(&key, Direction::Downlink).unwrap();
    let mut robot = UdpTransport::bind("127.0.0.1:0", None, Some(robot_auth)).unwrap();
    let robot_addr = robot.local_addr().unwrap();
    // The daemon reaches the robot through a relay that keeps a copy of what passes.
    let relay = UdpSocket::bind("127.0.0.1:0").unwrap();
    relay
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let daemon_auth = link_auth(&key, Direction::Uplink).unwrap();
    let mut daemon = UdpTransport::bind(
        "127.0.0.1:0",
        Some(relay.local_addr().unwrap()),
        Some(daemon_auth),
    )
    .unwrap();
    let mut buf = [0u8; MAX_ENCODED];
    let mut relay_one = |daemon: &mut UdpTransport, m: &Message| {
        daemon.send(m).unwrap();
        let (n, _) = relay.recv_from(&mut buf).unwrap();
        relay.send_to(&buf[..n], robot_addr).unwrap();
        buf[..n].to_vec()
    };
    let captured = relay_one(&mut daemon, &heartbeat(1));
    wait_for(&mut robot, &heartbeat(1));

    // A third program: the captured frame again, a plain frame with a valid CRC, and a frame
    // sealed with another key.
    let intruder = UdpSocket::bind("127.0.0.1:0").unwrap();
    intruder.send_to(&captured, robot_addr).unwrap();
    let mut plain = [0u8; MAX_ENCODED];
    let n = encode(&heartbeat(66), &mut plain);
    intruder.send_to(&plain[..n], robot_addr).unwrap();
    let mut stranger = UdpTransport::bind(
        "127.0.0.1:0",
        Some(robot_addr),
        Some(link_auth(&Key::generate().unwrap(), Direction::Uplink).unwrap()),
    )
    .unwrap();
    stranger.send(&heartbeat(77)).unwrap();
    // A marker from the daemon: once it is in, everything sent before it has been judged.
    relay_one(&mut daemon, &heartbeat(3));
    let got = drain(&mut robot, Duration::from_millis(300));
    assert_eq!(got, vec![heartbeat(3)], "only the daemon's frame is taken");
    let f = robot.stats().framing.unwrap();
    assert_eq!(
        (f.unauthenticated, f.replays, f.auth_failures),
        (1, 1, 1),
        "{f:?}"
    );
    // The robot answers where the daemon's authenticated frames came from, not the intruders.
    robot.send(&heartbeat(4)).unwrap();
    let (_, to) = relay.recv_from(&mut buf).unwrap();
    assert_eq!(to, robot_addr);
    intruder.set_nonblocking(true).unwrap();
    assert!(
        intruder.recv_from(&mut buf).is_err(),
        "the intruder got an answer"
    );
}

#[test]
fn an_unkeyed_udp_end_keeps_its_peer_until_the_peer_falls_silent() {
    let mut robot = UdpTransport::bind("127.0.0.1:0", None, None).unwrap();
    let robot_addr = robot.local_addr().unwrap();
    let mut first = UdpTransport::bind("127.0.0.1:0", Some(robot_addr), None).unwrap();
    let mut second = UdpTransport::bind("127.0.0.1:0", Some(robot_addr), None).unwrap();
    first.send(&heartbeat(1)).unwrap();
    wait_for(&mut robot, &heartbeat(1));
    second.send(&heartbeat(2)).unwrap();
    first.send(&heartbeat(3)).unwrap();
    wait_for(&mut robot, &heartbeat(3));
    assert_eq!(
        robot.stats().foreign,
        1,
        "the second sender is counted, not heard"
    );
    robot.send(&heartbeat(4)).unwrap();
    wait_for(&mut first, &heartbeat(4));
    // The first falls silent (a daemon that exited); after the silence the second is taken.
    std::thread::sleep(transport::UDP_PEER_SILENCE + Duration::from_millis(100));
    second.send(&heartbeat(5)).unwrap();
    wait_for(&mut robot, &heartbeat(5));
    robot.send(&heartbeat(6)).unwrap();
    wait_for(&mut second, &heartbeat(6));
}

#[test]
fn a_udp_reader_that_pauses_for_seconds_costs_only_the_datagrams_it_missed() {
    let mut robot = UdpTransport::bind("127.0.0.1:0", None, None).unwrap();
    let robot_addr = robot.local_addr().unwrap();
    let mut daemon = UdpTransport::bind("127.0.0.1:0", Some(robot_addr), None).unwrap();
    daemon.send(&heartbeat(0)).unwrap();
    wait_for(&mut robot, &heartbeat(0));
    // The daemon stops reading while the robot sends telemetry-sized traffic for two seconds
    // at 1 kHz, far more than the socket buffer holds: no send blocks or fails.
    let started = Instant::now();
    let mut seq = 1;
    while started.elapsed() < Duration::from_secs(2) {
        robot.send(&heartbeat(seq)).unwrap();
        seq += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
    // Reading again (the robot still sending): what was sent after the pause arrives.
    let resumed = seq;
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        robot.send(&heartbeat(seq)).unwrap();
        seq += 1;
        if let Some(Message::Heartbeat(h)) = daemon.recv(Duration::from_millis(5)).unwrap()
            && h.seq >= resumed
        {
            break;
        }
        assert!(Instant::now() < deadline, "nothing new after the pause");
    }
}

#[test]
fn udp_beyond_loopback_without_a_key_and_a_key_on_can_are_refused() {
    let clock = MonotonicClock::new();
    let open = |a: &LinkAddress, key: Option<(&Key, Direction)>| {
        transport::open(a, clock, key)
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    let wide = LinkAddress::Udp {
        bind: "0.0.0.0:0".into(),
        peer: None,
    };
    assert!(open(&wide, None).contains("needs a link key"));
    let to_lan = LinkAddress::Udp {
        bind: "127.0.0.1:0".into(),
        peer: Some("192.0.2.7:47000".parse().unwrap()),
    };
    assert!(open(&to_lan, None).contains("needs a link key"));
    let key = Key::generate().unwrap();
    assert!(transport::open(&wide, clock, Some((&key, Direction::Downlink))).is_ok());
    let can = LinkAddress::Can {
        iface: "vcan0".into(),
        node: 1,
    };
    assert!(open(&can, Some((&key, Direction::Uplink))).contains("no authentication"));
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
