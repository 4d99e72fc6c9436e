//! The fleet over real Zenoh sessions on loopback: a router, a machine and stations as its
//! clients. A station takes a machine and drives it; a second is refused and told who holds
//! it; a station without a key, forged, replayed and reflected frames move nothing; a silent
//! holder loses the lease; the survey and the watch list the machine, and tell it gone; an end
//! started before its router joins when the router answers.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use fleet::{LeaseWord, MachineAnnouncement, MachineName, MachineState, StationName};
use fleet_zenoh::{MachineEnd, OpenSession as _, StationEnd, ZenohMode, ZenohSettings};
use wire::auth::{Direction, Key, LinkAuth};
use wire::protocol::{Command, Message, Telemetry, command_flags};
use wire::transport::Transport;

const PATIENCE: Duration = Duration::from_secs(20);

fn router(port: u16) -> zenoh::Session {
    ZenohSettings {
        mode: ZenohMode::Router,
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohSettings::default()
    }
    .open()
    .unwrap()
}

fn client(port: u16) -> zenoh::Session {
    ZenohSettings {
        mode: ZenohMode::Client,
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohSettings::default()
    }
    .open()
    .unwrap()
}

fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

fn announcement(name: &MachineName) -> MachineAnnouncement {
    MachineAnnouncement::starting(name.clone(), "test", "0")
}

fn machine(port: u16, name: &MachineName, keys: &[(&str, &Key)], lease: Duration) -> MachineEnd {
    let stations = keys
        .iter()
        .map(|(s, k)| {
            let auth = LinkAuth::new(k, Direction::Downlink, now_us()).unwrap();
            (StationName::new(s).unwrap(), auth)
        })
        .collect();
    MachineEnd::open(client(port), announcement(name), stations, lease).unwrap()
}

fn station(port: u16, name: &MachineName, me: &str, key: &Key) -> StationEnd {
    let auth = LinkAuth::new(key, Direction::Uplink, now_us()).unwrap();
    StationEnd::open(
        client(port),
        name.clone(),
        StationName::new(me).unwrap(),
        auth,
    )
    .unwrap()
}

fn command(seq: u32, enable: bool) -> Message {
    Message::Command(Command {
        seq,
        flags: if enable { command_flags::ENABLE } else { 0 },
        ..Command::default()
    })
}

/// Sends `from`'s commands (the deadman as `enable` says) while the machine answers with
/// telemetry at rest, until the machine takes one; returns it.
fn drive_until_taken(
    m: &mut MachineEnd,
    from: &mut StationEnd,
    seq: &mut u32,
    enable: bool,
) -> Command {
    let deadline = Instant::now() + PATIENCE;
    while Instant::now() < deadline {
        *seq += 1;
        from.send(&command(*seq, enable)).unwrap();
        m.send(&Message::Telemetry(Telemetry::default())).unwrap();
        while let Some(msg) = m.recv(Duration::from_millis(20)).unwrap() {
            if let Message::Command(c) = msg {
                return c;
            }
        }
    }
    panic!("the machine took no command within {PATIENCE:?}");
}

#[test]
fn a_station_takes_and_drives_a_machine_and_a_second_is_told_who_holds_it() {
    let port = vcr_tests::free_tcp_port();
    let _router = router(port);
    let name = MachineName::new("site-a/exc-3").unwrap();
    let (key1, key2) = (Key::generate().unwrap(), Key::generate().unwrap());
    let mut m = machine(
        port,
        &name,
        &[("centre-1", &key1), ("centre-2", &key2)],
        Duration::from_secs(5),
    );
    let mut s1 = station(port, &name, "centre-1", &key1);
    let mut seq = 0;

    // Taken with the deadman held: the machine takes the command but withholds its motion.
    let first = drive_until_taken(&mut m, &mut s1, &mut seq, true);
    assert_eq!(
        first.flags & command_flags::ENABLE,
        0,
        "motion before a fresh deadman"
    );
    assert_eq!(m.holder().map(StationName::as_str), Some("centre-1"));
    // Released, then pressed again: now it moves.
    drive_until_taken(&mut m, &mut s1, &mut seq, false);
    let moving = drive_until_taken(&mut m, &mut s1, &mut seq, true);
    assert_ne!(moving.flags & command_flags::ENABLE, 0);

    // The telemetry comes back to the holder, sealed to it.
    let deadline = Instant::now() + PATIENCE;
    let mut heard = false;
    while !heard && Instant::now() < deadline {
        m.send(&Message::Telemetry(Telemetry {
            seq: 7,
            ..Telemetry::default()
        }))
        .unwrap();
        heard = matches!(
            s1.recv(Duration::from_millis(50)).unwrap(),
            Some(Message::Telemetry(_))
        );
    }
    assert!(heard, "no telemetry at the holder");
    assert_eq!(s1.lease(), Some(&LeaseWord::Granted));

    // A second station with its own key is refused, and told who holds the machine.
    let mut s2 = station(port, &name, "centre-2", &key2);
    let deadline = Instant::now() + PATIENCE;
    let mut word = None;
    while word.is_none() && Instant::now() < deadline {
        seq += 1;
        s2.send(&command(seq, true)).unwrap();
        s1.send(&command(seq, true)).unwrap();
        while let Some(msg) = m.recv(Duration::from_millis(20)).unwrap() {
            assert!(matches!(msg, Message::Command(_)));
        }
        word = s2.lease().cloned();
    }
    assert_eq!(
        word,
        Some(LeaseWord::Refused {
            why: "held by station `centre-1`".into(),
            holder: Some(StationName::new("centre-1").unwrap()),
        })
    );
    assert!(m.fleet_stats().refused > 0);
    assert_eq!(m.holder().map(StationName::as_str), Some("centre-1"));

    // Another member of the fleet tells the holder, unsealed, that it was refused or that its
    // key is wrong: neither is believed, and both are counted.
    use zenoh::Wait as _;
    let mallory = client(port);
    let key = fleet::keys::lease(&name, &StationName::new("centre-1").unwrap());
    let forged = [
        LeaseWord::Refused {
            why: "held by station `mallory`".into(),
            holder: Some(StationName::new("mallory").unwrap()),
        },
        LeaseWord::Unauthenticated,
    ];
    let deadline = Instant::now() + PATIENCE;
    while s1.stats().foreign < 2 {
        for w in &forged {
            mallory.put(&key, w.to_json()).wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(s1.lease(), Some(&LeaseWord::Granted));
        assert!(Instant::now() < deadline, "the forged words never came");
    }
}

#[test]
fn frames_without_the_stations_key_move_nothing() {
    let port = vcr_tests::free_tcp_port();
    let _router = router(port);
    let name = MachineName::new("site-a/exc-4").unwrap();
    let key = Key::generate().unwrap();
    let mut m = machine(port, &name, &[("centre-1", &key)], Duration::from_secs(5));
    // A station the machine has no key for, and one that claims centre-1 with another key.
    let mut stranger = station(port, &name, "stranger", &Key::generate().unwrap());
    let mut impostor = station(port, &name, "centre-1", &Key::generate().unwrap());
    let deadline = Instant::now() + PATIENCE;
    let mut seq = 0;
    while (m.fleet_stats().unknown_station == 0
        || m.stats().framing.map_or(0, |f| f.auth_failures) == 0)
        && Instant::now() < deadline
    {
        seq += 1;
        stranger.send(&command(seq, true)).unwrap();
        impostor.send(&command(seq, true)).unwrap();
        m.send(&Message::Telemetry(Telemetry::default())).unwrap();
        assert_eq!(m.recv(Duration::from_millis(20)).unwrap(), None);
    }
    assert!(m.fleet_stats().unknown_station > 0);
    assert!(m.stats().framing.unwrap().auth_failures > 0);
    assert_eq!(m.holder(), None);
    assert_eq!(m.stats().received, 0);
}

#[test]
fn a_silent_holder_loses_the_lease_and_another_station_takes_the_machine() {
    let port = vcr_tests::free_tcp_port();
    let _router = router(port);
    let name = MachineName::new("site-b/crane-1").unwrap();
    let (key1, key2) = (Key::generate().unwrap(), Key::generate().unwrap());
    let lease = Duration::from_millis(400);
    let mut m = machine(
        port,
        &name,
        &[("centre-1", &key1), ("centre-2", &key2)],
        lease,
    );
    let mut s1 = station(port, &name, "centre-1", &key1);
    let mut seq = 0;
    drive_until_taken(&mut m, &mut s1, &mut seq, false);
    // centre-1 falls silent (its process killed): the lease runs out on the machine.
    drop(s1);
    let mut s2 = station(port, &name, "centre-2", &key2);
    let c = drive_until_taken(&mut m, &mut s2, &mut seq, true);
    assert_eq!(m.holder().map(StationName::as_str), Some("centre-2"));
    assert_eq!(
        c.flags & command_flags::ENABLE,
        0,
        "the new holder's deadman must be fresh"
    );
    // centre-1's lease lost at least once (a busy machine may stall this test past the lease
    // before, and centre-1 take it again), and every grant but the last one lost.
    let stats = m.fleet_stats();
    assert!(stats.lost >= 1, "{stats:?}");
    assert_eq!(stats.granted, stats.lost + 1, "{stats:?}");
}

#[test]
fn the_survey_lists_every_machine_and_the_watch_tells_one_gone() {
    let port = vcr_tests::free_tcp_port();
    let _router = router(port);
    let name = MachineName::new("site-c/exc-1").unwrap();
    let other = MachineName::new("site-c/exc-2").unwrap();
    let key = Key::generate().unwrap();
    let mut m = machine(port, &name, &[("centre-1", &key)], Duration::from_secs(5));
    let mut m2 = machine(port, &other, &[("centre-1", &key)], Duration::from_secs(5));
    m.send(&Message::Telemetry(Telemetry::default())).unwrap();
    m2.send(&Message::Telemetry(Telemetry::default())).unwrap();
    let centre = client(port);
    let mut watch = fleet_zenoh::survey::FleetWatch::new(&centre).unwrap();
    let deadline = Instant::now() + PATIENCE;
    while ![&name, &other]
        .iter()
        .all(|n| watch.poll().get(*n).is_some_and(|p| p.alive))
    {
        assert!(Instant::now() < deadline, "the machines never appeared");
        watch.wait(Duration::from_millis(100));
    }
    // Each machine answers the one survey: none is left out for another's answer.
    let rows = fleet_zenoh::survey(&centre, Duration::from_secs(2)).unwrap();
    for n in [&name, &other] {
        let row = rows.iter().find(|r| r.machine == *n).expect("listed");
        assert!(row.alive);
        let a = row.announcement.as_ref().expect("announced");
        assert_eq!(a.state, MachineState::Holding);
        assert!(a.telemetry_age_ms.is_some());
    }

    drop(m);
    let gone_at = Instant::now();
    while watch.poll().get(&name).is_some_and(|p| p.alive) {
        assert!(
            Instant::now() < gone_at + PATIENCE,
            "the machine never went"
        );
        watch.wait(Duration::from_millis(100));
    }
    let took = gone_at.elapsed();
    assert!(took < Duration::from_secs(2), "gone after {took:?}");
}

#[test]
fn replayed_and_reflected_frames_move_nothing() {
    use zenoh::Wait as _;
    let port = vcr_tests::free_tcp_port();
    let _router = router(port);
    let name = MachineName::new("site-a/exc-5").unwrap();
    let me = StationName::new("centre-1").unwrap();
    let key = Key::generate().unwrap();
    let mut m = machine(port, &name, &[("centre-1", &key)], Duration::from_secs(5));
    let mut s = station(port, &name, "centre-1", &key);
    // A third member of the fleet records what goes both ways.
    let third = client(port);
    let heard_up = third
        .declare_subscriber(fleet::keys::to_machine(&name, &me))
        .wait()
        .unwrap();
    let heard_down = third
        .declare_subscriber(fleet::keys::to_station(&name, &me))
        .wait()
        .unwrap();
    let mut seq = 0;
    drive_until_taken(&mut m, &mut s, &mut seq, false);
    let deadline = Instant::now() + PATIENCE;
    let (mut up, mut down) = (None, None);
    while (up.is_none() || down.is_none()) && Instant::now() < deadline {
        seq += 1;
        s.send(&command(seq, false)).unwrap();
        m.send(&Message::Telemetry(Telemetry::default())).unwrap();
        while m.recv(Duration::from_millis(10)).unwrap().is_some() {}
        while s.recv(Duration::ZERO).unwrap().is_some() {}
        if let Ok(Some(x)) = heard_up.try_recv() {
            up = Some(x.payload().to_bytes().to_vec());
        }
        if let Ok(Some(x)) = heard_down.try_recv() {
            down = Some(x.payload().to_bytes().to_vec());
        }
    }
    let (up, down) = (up.expect("a command heard"), down.expect("telemetry heard"));
    while m.recv(Duration::from_millis(200)).unwrap().is_some() {}
    let before = m.stats();
    let key_up = fleet::keys::to_machine(&name, &me);
    // The command again (a replay), and the machine's own telemetry sent back to it (a
    // reflection), each five times.
    for _ in 0..5 {
        third.put(&key_up, up.clone()).wait().unwrap();
        third.put(&key_up, down.clone()).wait().unwrap();
    }
    let deadline = Instant::now() + PATIENCE;
    let refused = |m: &MachineEnd| {
        let f = m.stats().framing.unwrap();
        let b = before.framing.unwrap();
        // A reflected frame's counter is another direction's: refused by the replay window
        // or by its tag, whichever looks first.
        (f.replays + f.auth_failures) - (b.replays + b.auth_failures)
    };
    while refused(&m) < 10 && Instant::now() < deadline {
        assert_eq!(
            m.recv(Duration::from_millis(50)).unwrap(),
            None,
            "a refused frame moved"
        );
    }
    assert_eq!(refused(&m), 10);
    assert_eq!(m.stats().received, before.received);
}

#[test]
fn a_station_started_before_its_router_joins_the_fleet_when_the_router_answers() {
    use fleet_zenoh::Connecting;
    let port = vcr_tests::free_tcp_port();
    let name = MachineName::new("site-d/exc-1").unwrap();
    let key = Key::generate().unwrap();
    let settings = ZenohSettings {
        mode: ZenohMode::Client,
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohSettings::default()
    };
    let auth = LinkAuth::new(&key, Direction::Uplink, now_us()).unwrap();
    let (n, me) = (name.clone(), StationName::new("centre-1").unwrap());
    let mut s = Connecting::open(&settings, move |session| {
        StationEnd::open(session, n, me, auth)
    })
    .unwrap();
    // No router yet: sends go nowhere, nothing comes, and the end says why.
    s.send(&command(1, false)).unwrap();
    assert_eq!(s.recv(Duration::from_millis(20)).unwrap(), None);
    assert!(s.standing().unwrap().contains("no router reached yet"));

    let _router = router(port);
    let mut m = machine(port, &name, &[("centre-1", &key)], Duration::from_secs(5));
    let deadline = Instant::now() + PATIENCE;
    let mut seq = 1;
    loop {
        assert!(
            Instant::now() < deadline,
            "never joined: {:?}",
            s.standing()
        );
        seq += 1;
        s.send(&command(seq, false)).unwrap();
        m.send(&Message::Telemetry(Telemetry::default())).unwrap();
        while m.recv(Duration::from_millis(10)).unwrap().is_some() {}
        if let Some(Message::Telemetry(_)) = s.recv(Duration::from_millis(10)).unwrap() {
            break;
        }
    }
    assert_eq!(s.standing().as_deref(), Some("site-d/exc-1: lease granted"));
}
