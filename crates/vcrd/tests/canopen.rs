//! The CANopen master's codec and SDO client against an independent node: python `canopen`
//! serving the committed EDS on python-can's slcan interface, over a pseudo-terminal pair.
//! Its boot-up is heard; SDO reads (expedited and segmented) return the EDS's values; writes
//! (expedited and segmented) reach its object dictionary; a read of a missing object comes
//! back as the abort CiA 301 names; an NMT start shows in its heartbeat; and when its
//! heartbeat stops, the monitor finds it silent within 1.5 of its periods. The master boots it
//! and refuses it for the wrong profile. And the other way round: python `canopen`'s client
//! reads and writes a node vcr's SDO server answers for.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use serialport::SerialPort as _;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use canopen::CanFrame;
use canopen::boot::{Boot, BootError, BootStep, ExpectedIdentity, NodePlan, Timeouts};
use canopen::heartbeat::HeartbeatMonitor;
use canopen::nmt::{NmtCommand, NodeState, decode_heartbeat};
use canopen::pdo::{MAX_ENTRIES, MapEntry, Pdo, PdoDirection, Write};
use canopen::sdo::{AbortCode, MAX_TRANSFER, Progress, SdoClient, SdoError};
use canopen::sdo_server::SdoServer;
use transport::SlcanBus;

const NODE: u8 = 5;

/// The Python node (`canopen_node.py`) serving the valve drive's EDS as node [`NODE`].
fn start_node(python: &str, tty: &str) -> support::PythonEnd {
    let eds = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../assets/eds/vcr_valve_drive.eds"
    );
    support::PythonEnd::start(
        python,
        "canopen_node.py",
        &[tty.to_owned(), eds.to_owned(), NODE.to_string()],
    )
}

/// Runs one SDO transfer to its end, frames that are not its answers (heartbeats) aside.
fn transfer(bus: &mut SlcanBus, c: &mut SdoClient, first: CanFrame) -> Result<(), SdoError> {
    bus.send(&first).unwrap();
    let deadline = Instant::now() + support::HANG_GUARD;
    while Instant::now() < deadline {
        let Some(f) = bus.recv(Duration::from_millis(50)).unwrap() else {
            continue;
        };
        match c.on_frame(&f)? {
            Some(Progress::Send(next)) => bus.send(&next).unwrap(),
            Some(Progress::Done) => return Ok(()),
            None => {}
        }
    }
    panic!("the node did not answer the transfer");
}

/// Frames until `pick` returns something, bounded by the hang guard.
fn until<T>(bus: &mut SlcanBus, mut pick: impl FnMut(&CanFrame) -> Option<T>) -> T {
    let deadline = Instant::now() + support::HANG_GUARD;
    while Instant::now() < deadline {
        if let Some(f) = bus.recv(Duration::from_millis(50)).unwrap()
            && let Some(t) = pick(&f)
        {
            return t;
        }
    }
    panic!("the awaited frame never came");
}

/// The Python node on one end of a pseudo-terminal pair and the master's bus on the other,
/// once the node is ready (the pair's other end is held for as long as the test runs);
/// `None` where there is no Python with the packages.
fn node_on_bus() -> Option<(support::PythonEnd, SlcanBus, serialport::TTYPort)> {
    let python = support::python_with("canopen, can, serial", "canopen python-can pyserial")?;
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let tty = slave.name().unwrap();
    let bus = SlcanBus::from_port("pty master", Box::new(master), 6).unwrap();
    let node = start_node(&python, &tty);
    node.expect("ready");
    Some((node, bus, slave))
}

#[test]
fn the_master_boots_reads_writes_and_watches_a_python_canopen_node() {
    let Some((mut node, mut bus, _slave)) = node_on_bus() else {
        return;
    };
    let booted = until(&mut bus, |f| match decode_heartbeat(f) {
        Ok(Some((NODE, state))) => Some(state),
        _ => None,
    });
    assert_eq!(booted, NodeState::BootUp);

    let mut sdo = SdoClient::new(NODE).unwrap();
    // Expedited read: the device type, CiA 408's profile number.
    let first = sdo.upload(0x1000, 0).unwrap();
    transfer(&mut bus, &mut sdo, first).unwrap();
    assert_eq!(sdo.data(), &0x0000_0198u32.to_le_bytes());
    // Segmented read: the device name.
    let first = sdo.upload(0x1008, 0).unwrap();
    transfer(&mut bus, &mut sdo, first).unwrap();
    assert_eq!(sdo.data(), b"vcr valve drive");
    // Expedited write: the device mode; the node takes it.
    let first = sdo.download(0x6042, 0, &[2]).unwrap();
    transfer(&mut bus, &mut sdo, first).unwrap();
    let w = node.expect("write");
    assert_eq!(
        (w["index"].as_u64(), w["sub"].as_u64()),
        (Some(0x6042), Some(0))
    );
    assert_eq!(w["data"], "02");
    // Segmented write of a string past a segment's seven bytes.
    let note = b"boom cylinder, HYDAC sensor";
    let first = sdo.download(0x2000, 0, note).unwrap();
    transfer(&mut bus, &mut sdo, first).unwrap();
    let w = node.expect("write");
    assert_eq!(w["index"].as_u64(), Some(0x2000));
    assert_eq!(w["data"].as_str().unwrap(), hex(note));
    // Read back through the node's dictionary.
    let first = sdo.upload(0x2000, 0).unwrap();
    transfer(&mut bus, &mut sdo, first).unwrap();
    assert_eq!(sdo.data(), note);
    // A missing object: the node's abort, named.
    let first = sdo.upload(0x5fff, 0).unwrap();
    let e = transfer(&mut bus, &mut sdo, first).unwrap_err();
    assert!(
        matches!(
            e,
            SdoError::Aborted {
                code: AbortCode(0x0602_0000),
                index: 0x5fff,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("object does not exist"), "{e}");
    // A read-only object written: refused.
    let first = sdo.download(0x1000, 0, &[1, 0, 0, 0]).unwrap();
    let e = transfer(&mut bus, &mut sdo, first).unwrap_err();
    assert!(matches!(e, SdoError::Aborted { .. }), "{e}");

    // NMT start, taken by the node; then its heartbeat reports it operational. (The
    // heartbeat is started after the command: python canopen's producer keeps the state it
    // started with.)
    bus.send(&NmtCommand::Start.frame(NODE)).unwrap();
    let nmt = node.expect("nmt");
    assert_eq!(
        (nmt["data"].as_str(), nmt["state"].as_str()),
        (Some("0105"), Some("OPERATIONAL"))
    );
    node.tell("heartbeat 50");
    let mut monitor = HeartbeatMonitor::<4>::default();
    let t0 = Instant::now();
    let now_us = || t0.elapsed().as_micros() as u64;
    assert!(monitor.watch(NODE, 50, now_us()));
    until(&mut bus, |f| {
        let heard = monitor.on_frame(f, now_us())?;
        (heard.state == NodeState::Operational).then_some(())
    });
    // Its heartbeat stops: silent past 75 ms after the last one, found by the monitor.
    node.tell("silence");
    let (silent_node, quiet_us) = loop {
        if let Some(f) = bus.recv(Duration::from_millis(5)).unwrap() {
            monitor.on_frame(&f, now_us());
        }
        if let Some(s) = monitor.silent(now_us()).next() {
            break s;
        }
        assert!(t0.elapsed() < support::HANG_GUARD, "never silent");
    };
    assert_eq!(silent_node, NODE);
    assert!(quiet_us > 75_000, "silent after {quiet_us} µs");
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The master's boot of the node: reset, boot-up, device type checked against CiA 408, its
/// heartbeat, device mode and first receive PDO configured by SDO, NMT start, operational in
/// its heartbeat; then a plan that expects another profile is refused with both named.
#[test]
fn the_master_boots_a_python_canopen_node_and_refuses_the_wrong_profile() {
    let Some((node, mut bus, _slave)) = node_on_bus() else {
        return;
    };
    let mut entries = [None; MAX_ENTRIES];
    entries[0] = Some(MapEntry {
        index: 0x6040,
        sub: 0,
        bits: 16,
    });
    let rpdo = Pdo {
        direction: PdoDirection::Receive,
        number: 1,
        cob_id: 0x200 + u16::from(NODE),
        transmission_type: 1,
        event_timer_ms: 0,
        entries,
    };
    let (pdo_writes, n) = rpdo.configuration().unwrap();
    let mut writes = vec![Write {
        index: 0x6042,
        sub: 0,
        value: 2,
        size: 1,
    }];
    writes.extend_from_slice(&pdo_writes[..n]);
    let plan = NodePlan {
        node: NODE,
        profile: 408,
        heartbeat_ms: 50,
        // The valve drive's EDS: vendor 0, product 0x408.
        identity: ExpectedIdentity {
            vendor_id: Some(0),
            product_code: Some(0x408),
        },
        writes: &writes,
    };
    let t0 = Instant::now();
    let now_us = || t0.elapsed().as_micros() as u64;
    let boot = run_boot(&mut bus, &[plan], now_us);
    assert_eq!(
        boot.step(NODE),
        Some(BootStep::Operational),
        "{:?}",
        boot.failures().collect::<Vec<_>>()
    );
    // The identity as python `canopen` serves it from the EDS: vendor, product, revision, serial.
    assert_eq!(boot.identity(NODE), Some([0, 0x408, 1, 1]));
    let took_us = boot.boot_time_us(NODE).unwrap();
    eprintln!("boot-up to operational: {:.1} ms", took_us as f64 / 1e3);
    // Every configuration write reached the node's dictionary, in order (the node says each
    // as it takes it; its words may trail its confirmations on the bus).
    let mut wanted = vec![(0x1017, 0)];
    wanted.extend(writes.iter().map(|w| (w.index, w.sub)));
    let seen: Vec<(u16, u8)> = wanted
        .iter()
        .map(|_| {
            let e = node.expect("write");
            (
                e["index"].as_u64().unwrap() as u16,
                e["sub"].as_u64().unwrap() as u8,
            )
        })
        .collect();
    assert_eq!(seen, wanted);

    let wrong = NodePlan {
        profile: 406,
        ..plan
    };
    let boot = run_boot(&mut bus, &[wrong], now_us);
    let failures: Vec<BootError> = boot.failures().collect();
    assert!(
        matches!(
            failures[..],
            [BootError::WrongProfile {
                node: NODE,
                found: 0x198,
                expected: 406
            }]
        ),
        "{failures:?}"
    );
    let said = failures[0].to_string();
    assert!(
        said.contains("profile 408") && said.contains("not profile 406"),
        "{said}"
    );

    // A device of the right profile from another product line is refused, both named.
    let other = NodePlan {
        identity: ExpectedIdentity {
            vendor_id: Some(0),
            product_code: Some(0x1234),
        },
        ..plan
    };
    let boot = run_boot(&mut bus, &[other], now_us);
    let failures: Vec<String> = boot.failures().map(|e| e.to_string()).collect();
    assert!(
        matches!(&failures[..], [s] if s.contains("product 0x00000408") && s.contains("not the 0x00001234")),
        "{failures:?}"
    );
}

/// Runs a boot over the bus until every node is operational or has failed.
fn run_boot<'a>(
    bus: &mut SlcanBus,
    plans: &[NodePlan<'a>],
    now_us: impl Fn() -> u64,
) -> Boot<'a, 4> {
    // Generous steps: the node is a Python process on a busy two-core machine.
    let timeouts = Timeouts {
        boot_up_us: 20_000_000,
        sdo_us: 10_000_000,
        start_us: 10_000_000,
    };
    let (reset, mut boot) = Boot::<4>::start(plans, timeouts, now_us()).unwrap();
    bus.send(&reset).unwrap();
    let mut out = Vec::new();
    while !boot.finished() {
        if let Some(f) = bus.recv(Duration::from_millis(5)).unwrap() {
            boot.on_frame(&f, now_us(), &mut |f| out.push(f));
        }
        boot.poll(now_us(), &mut |f| out.push(f));
        for f in out.drain(..) {
            bus.send(&f).unwrap();
        }
    }
    boot
}

/// The other direction: vcr's SDO server, answering python `canopen`'s client (a remote node
/// from the same EDS) for an expedited and a segmented read, a segmented write read back, and a
/// missing object.
#[test]
fn a_python_canopen_client_reads_and_writes_a_node_vcr_serves() {
    let Some(python) = support::python_with("canopen, can, serial", "canopen python-can pyserial")
    else {
        return;
    };
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let tty = slave.name().unwrap();
    let mut bus = SlcanBus::from_port("pty node", Box::new(master), 6).unwrap();
    let dir = env!("CARGO_MANIFEST_DIR");
    let mut client = Command::new(python)
        .arg(format!("{dir}/tests/support/canopen_master.py"))
        .arg(&tty)
        .arg(format!("{dir}/../../assets/eds/vcr_valve_drive.eds"))
        .arg(NODE.to_string())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut server = SdoServer::new(NODE).unwrap();
    let mut od = ServedDictionary::default();
    let deadline = Instant::now() + support::HANG_GUARD;
    while client.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "the client never finished");
        if let Some(f) = bus.recv(Duration::from_millis(20)).unwrap()
            && let Some(answer) = server.on_frame(&f, &mut od)
        {
            bus.send(&answer).unwrap();
        }
    }
    let mut out = String::new();
    std::io::Read::read_to_string(&mut client.stdout.take().unwrap(), &mut out).unwrap();
    let got: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(got["device_type"], "98010000");
    assert_eq!(got["name"], "vcr boom valve drive");
    assert_eq!(got["note"], "arm cylinder, Temposonics sensor");
    assert_eq!(got["missing"].as_u64(), Some(0x0602_0000));
}

/// The served node's few objects: its device type and name, and a note it takes.
#[derive(Default)]
struct ServedDictionary {
    note: Vec<u8>,
}

impl canopen::sdo_server::Dictionary for ServedDictionary {
    fn read(&self, index: u16, sub: u8, out: &mut [u8; MAX_TRANSFER]) -> Result<usize, AbortCode> {
        let value: &[u8] = match (index, sub) {
            (0x1000, 0) => &0x198u32.to_le_bytes(),
            (0x1008, 0) => b"vcr boom valve drive",
            (0x2000, 0) => &self.note,
            _ => return Err(canopen::sdo_server::NO_OBJECT),
        };
        out[..value.len()].copy_from_slice(value);
        Ok(value.len())
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
        match (index, sub) {
            (0x2000, 0) => {
                self.note = data.to_vec();
                Ok(())
            }
            (0x1000 | 0x1008, 0) => Err(canopen::sdo_server::READ_ONLY),
            _ => Err(canopen::sdo_server::NO_OBJECT),
        }
    }
}
