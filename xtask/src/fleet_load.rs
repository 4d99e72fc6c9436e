//! `cargo xtask fleet-load [--secs S] [--kills N] [--races N]`: the fleet under load on this
//! machine. Two Eclipse Zenoh routers (its own Python binding: a site's and a centre's, the
//! site's connected to the centre's), twenty release `vcrd robot-sim` machines behind the
//! site's (no video), three station ends in this process on the centre's, each driving one
//! machine at 100 Hz, beside three more driving UDP machines on loopback in the same run:
//! the round trip of each command through Zenoh against UDP, the messages lost, the CPU of
//! the routers, of each machine and of the stations. Then a machine killed at a time (listed as
//! gone within 2 s?), a station process killed while it holds a machine, `--kills` times (the
//! machine holding within its watchdog?), and two stations racing for a free machine,
//! `--races` times (exactly one lease?). Writes `target/fleet-load/summary.json`.

use std::io::{BufRead as _, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use fleet_zenoh::OpenSession as _;
use serde_json::json;
use wire::auth::{Direction, Key};
use wire::protocol::{
    Command as Cmd, CylinderTarget, Heartbeat, Message, Telemetry, command_flags,
};
use wire::{Clock as _, MonotonicClock, Transport};

use crate::arg;

const MACHINES: usize = 20;
const STATIONS: usize = 3;
/// The machines' watchdog (the built-in description's): a station's silence after which the
/// machine holds, and its lease ends.
const WATCHDOG_MS: f64 = 200.0;

/// A process, killed when dropped.
struct Spawned(Child);

impl Drop for Spawned {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Spawned {
    fn pid(&self) -> u32 {
        self.0.id()
    }
}

fn python() -> anyhow::Result<String> {
    let candidates = [
        std::env::var("VCR_TEST_PYTHON").unwrap_or_default(),
        "target/ci-venv/bin/python".into(),
        "python3".into(),
    ];
    candidates
        .into_iter()
        .filter(|p| !p.is_empty())
        .find(|p| {
            Command::new(p)
                .args(["-c", "import zenoh"])
                .status()
                .is_ok_and(|s| s.success())
        })
        .context("no Python with eclipse-zenoh (pip install eclipse-zenoh)")
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// A Zenoh router on `port`, connected to `to` where given, once it listens.
fn router(root: &Path, python: &str, port: u16, to: Option<u16>) -> anyhow::Result<Spawned> {
    let script = root.join("crates/vcrd/tests/clients/zenoh_peer.py");
    let mut c = Command::new(python);
    c.arg(script)
        .args(["router", &format!("tcp/127.0.0.1:{port}")])
        .args(to.map(|p| format!("tcp/127.0.0.1:{p}")))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped());
    let mut child = c.spawn()?;
    let mut line = String::new();
    BufReader::new(child.stdout.take().context("stdout")?).read_line(&mut line)?;
    if line.trim() != "ready" {
        bail!("the router on {port} did not start: {line}");
    }
    Ok(Spawned(child))
}

/// A process's CPU time so far, s.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map_or(vec![], |(_, r)| r.split_whitespace().collect());
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    // utime and stime, fields 14 and 15 (11 and 12 after the name), in USER_HZ (100).
    (ticks(11) + ticks(12)) / 100.0
}

fn write_key(dir: &Path, name: &str) -> anyhow::Result<(PathBuf, Key)> {
    let mut bytes = [0u8; 32];
    std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom")?, &mut bytes)?;
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    let path = dir.join(name);
    std::fs::write(&path, &hex)?;
    Ok((path, Key::parse(hex.as_bytes())?))
}

fn machine_name(k: usize) -> String {
    format!("site-a/exc-{k}")
}

fn station_name(i: usize) -> String {
    format!("centre-{}", i + 1)
}

/// The machine `k` behind the site's router, taken by any of the stations.
fn machine(vcrd: &Path, dir: &Path, k: usize, site: u16) -> anyhow::Result<Spawned> {
    let mut file = format!(
        "machine = \"{}\"\nmode = \"client\"\nconnect = [\"tcp/127.0.0.1:{site}\"]\n",
        machine_name(k)
    );
    for i in 0..STATIONS {
        let s = station_name(i);
        file.push_str(&format!(
            "[[stations]]\nname = \"{s}\"\nkey_file = \"{s}.key\"\n"
        ));
    }
    let path = dir.join(format!("machine-{k}.toml"));
    std::fs::write(&path, file)?;
    let child = Command::new(vcrd)
        .args(["robot-sim", "--zenoh"])
        .arg(&path)
        .arg("--exit-on-stdin-close")
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    Ok(Spawned(child))
}

/// A UDP machine on loopback for the baseline, under `key`.
fn udp_machine(vcrd: &Path, key: &Path) -> anyhow::Result<(Spawned, std::net::SocketAddr)> {
    let port = std::net::UdpSocket::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let child = Command::new(vcrd)
        .args([
            "robot-sim",
            "--udp",
            &format!("127.0.0.1:{port}"),
            "--key-file",
        ])
        .arg(key)
        .arg("--exit-on-stdin-close")
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    Ok((Spawned(child), format!("127.0.0.1:{port}").parse()?))
}

fn zenoh_settings(machine: &str, station: &str, centre: u16) -> fleet_zenoh::ZenohSettings {
    fleet_zenoh::ZenohSettings {
        machine: machine.into(),
        station: station.into(),
        mode: fleet_zenoh::ZenohMode::Client,
        connect: vec![format!("tcp/127.0.0.1:{centre}")],
        ..fleet_zenoh::ZenohSettings::default()
    }
}

/// A station's end of `machine`'s link through the centre's router.
fn station_end(
    machine: &str,
    i: usize,
    key: &Key,
    centre: u16,
) -> anyhow::Result<Box<dyn Transport>> {
    let address = transport::LinkAddress::Zenoh {
        settings: Box::new(zenoh_settings(machine, &station_name(i), centre)),
        end: transport::ZenohEnd::Station,
    };
    Ok(transport::open(
        &address,
        MonotonicClock::new(),
        Some((key, Direction::Uplink)),
    )?)
}

/// The command that holds the machine where its telemetry says it is, with the deadman as
/// `enable`.
fn holding(seq: u32, now_us: u64, t: Option<&Telemetry>, enable: bool) -> Message {
    let Some(t) = t else {
        return Message::Heartbeat(Heartbeat {
            seq,
            time_us: now_us,
        });
    };
    Message::Command(Cmd {
        seq,
        send_time_us: now_us,
        flags: if enable { command_flags::ENABLE } else { 0 },
        swing_target_rad: t.swing_rad,
        swing_rate_rad_s: 0.0,
        cylinders: t.cylinders.map(|c| CylinderTarget {
            stroke_m: c.stroke_m,
            speed_m_s: 0.0,
        }),
    })
}

/// What one station end saw while it drove its machine.
#[derive(Debug, Default)]
struct Driven {
    round_trips_us: Vec<f64>,
    telemetry: u64,
    /// Telemetry sequence numbers passed over: messages lost.
    lost: u64,
    commands: u64,
}

/// Drives a machine at 100 Hz for `secs`: each command's round trip from the telemetry that
/// echoes it, less the time the machine held it.
fn drive(mut link: Box<dyn Transport>, secs: f64) -> Driven {
    let clock = MonotonicClock::new();
    let (mut d, mut last, mut seq, mut echoed) = (Driven::default(), None::<Telemetry>, 0u32, 0u32);
    let end = Instant::now() + Duration::from_secs_f64(secs);
    let mut next_us = clock.now_us();
    while Instant::now() < end {
        let now = clock.now_us();
        if now >= next_us {
            seq += 1;
            let _ = link.send(&holding(seq, now, last.as_ref(), false));
            d.commands += u64::from(last.is_some());
            next_us += 10_000;
        }
        let Ok(Some(Message::Telemetry(t))) = link.recv(Duration::from_millis(1)) else {
            continue;
        };
        let now = clock.now_us();
        if let Some(p) = &last {
            d.lost += u64::from(t.seq.saturating_sub(p.seq).saturating_sub(1));
        }
        if t.last_command_seq != echoed && t.last_command_send_time_us > 0 {
            echoed = t.last_command_seq;
            let held = t
                .robot_time_us
                .saturating_sub(t.last_command_receive_time_us);
            let rtt = now
                .saturating_sub(t.last_command_send_time_us)
                .saturating_sub(held);
            d.round_trips_us.push(rtt as f64);
        }
        d.telemetry += 1;
        last = Some(t);
    }
    d
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(((v.len() as f64 - 1.0) * q).round() as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

/// The load phase: three stations on Zenoh and three on UDP at once, and everyone's CPU.
fn load(
    keys: &[(PathBuf, Key)],
    udp: &[std::net::SocketAddr],
    pids: &[(String, u32)],
    centre: u16,
    secs: f64,
) -> anyhow::Result<serde_json::Value> {
    let mut ends = Vec::new();
    for (i, (_, key)) in keys.iter().enumerate() {
        ends.push(("zenoh", station_end(&machine_name(i), i, key, centre)?));
        let address = transport::LinkAddress::Udp {
            bind: "127.0.0.1:0".into(),
            peer: Some(udp[i]),
        };
        let key = Some((key, Direction::Uplink));
        ends.push((
            "udp",
            transport::open(&address, MonotonicClock::new(), key)?,
        ));
    }
    let cpu_before: Vec<f64> = pids.iter().map(|(_, p)| cpu_s(*p)).collect();
    let self_before = cpu_s(std::process::id());
    let started = Instant::now();
    let threads: Vec<_> = ends
        .into_iter()
        .map(|(kind, link)| (kind, std::thread::spawn(move || drive(link, secs))))
        .collect();
    let mut by_kind: std::collections::BTreeMap<&str, Driven> = Default::default();
    for (kind, t) in threads {
        let d = t
            .join()
            .map_err(|_| anyhow::anyhow!("a station thread panicked"))?;
        let all = by_kind.entry(kind).or_default();
        all.round_trips_us.extend(d.round_trips_us);
        all.telemetry += d.telemetry;
        all.lost += d.lost;
        all.commands += d.commands;
    }
    let wall = started.elapsed().as_secs_f64();
    let cpu: serde_json::Map<String, serde_json::Value> = pids
        .iter()
        .zip(cpu_before)
        .map(|((name, pid), before)| (name.clone(), json!(100.0 * (cpu_s(*pid) - before) / wall)))
        .chain([(
            "stations (6 ends, one process)".to_owned(),
            json!(100.0 * (cpu_s(std::process::id()) - self_before) / wall),
        )])
        .collect();
    let report = |d: &Driven| {
        json!({
            "round_trip_p50_ms": quantile(&d.round_trips_us, 0.5) / 1e3,
            "round_trip_p99_ms": quantile(&d.round_trips_us, 0.99) / 1e3,
            "echoed": d.round_trips_us.len(), "telemetry": d.telemetry,
            "telemetry_lost": d.lost, "commands": d.commands,
        })
    };
    let (z, u) = (&by_kind["zenoh"], &by_kind["udp"]);
    let extra = |q: f64| (quantile(&z.round_trips_us, q) - quantile(&u.round_trips_us, q)) / 2e3;
    Ok(json!({
        "zenoh": report(z), "udp": report(u),
        "zenoh_extra_one_way_p50_ms": extra(0.5), "zenoh_extra_one_way_p99_ms": extra(0.99),
        "cpu_percent_of_a_core": cpu,
    }))
}

/// `cargo xtask fleet-station MACHINE STATION KEY_FILE CENTRE_PORT` (run by `fleet-load`): a
/// station that takes the machine, releases its deadman, then holds it enabled where it
/// stands, at 100 Hz, until it is killed.
pub fn station_process(args: &[String]) -> anyhow::Result<()> {
    let [machine, station, key_file, port] = args else {
        bail!("usage: fleet-station MACHINE STATION KEY_FILE CENTRE_PORT");
    };
    let key = Key::parse(&std::fs::read(key_file)?)?;
    let i: usize = station.trim_start_matches("centre-").parse::<usize>()? - 1;
    let mut link = station_end(machine, i, &key, port.parse()?)?;
    let clock = MonotonicClock::new();
    let (mut last, mut heard, mut seq) = (None::<Telemetry>, 0u32, 0u32);
    loop {
        seq += 1;
        let _ = link.send(&holding(seq, clock.now_us(), last.as_ref(), heard > 20));
        let until = Instant::now() + Duration::from_millis(10);
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            if let Ok(Some(Message::Telemetry(t))) = link.recv(left) {
                last = Some(t);
                heard += 1;
            }
        }
    }
}

/// A session of this process's on the centre's router, to watch the fleet.
fn observer(centre: u16) -> anyhow::Result<fleet_zenoh::Session> {
    Ok(zenoh_settings("", "", centre).open()?)
}

/// Waits until `machine`'s announcement satisfies `f`; the time it took, or `None` past
/// `limit`.
fn until_announced(
    session: &fleet_zenoh::Session,
    machine: &fleet::MachineName,
    limit: Duration,
    f: impl Fn(&fleet::MachineAnnouncement) -> bool,
) -> Option<Duration> {
    let start = Instant::now();
    while start.elapsed() < limit {
        let a = fleet_zenoh::survey::announcement_of(session, machine, Duration::from_millis(200));
        if a.as_ref().is_some_and(&f) {
            return Some(start.elapsed());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

/// A station process killed `n` times while it holds a machine enabled: how long until the
/// machine says it holds by its watchdog, and how often that took longer than the watchdog
/// and one telemetry period and the look's own round trip allow.
fn kill_stations(
    keys: &[(PathBuf, Key)],
    centre: u16,
    n: usize,
) -> anyhow::Result<serde_json::Value> {
    let session = observer(centre)?;
    let m = fleet::MachineName::new(&machine_name(2))?;
    let exe = std::env::current_exe()?;
    let (mut times_ms, mut misses, mut not_taken) = (Vec::new(), 0, 0);
    for _ in 0..n {
        let child = Command::new(&exe)
            .args(["fleet-station", &machine_name(2), &station_name(2)])
            .arg(&keys[2].0)
            .arg(centre.to_string())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?;
        let mut child = Spawned(child);
        let enabled = until_announced(&session, &m, Duration::from_secs(20), |a| {
            a.holder
                .as_ref()
                .is_some_and(|h| h.as_str() == station_name(2))
                && a.state == fleet::MachineState::Enabled
        });
        if enabled.is_none() {
            not_taken += 1;
            continue;
        }
        child.0.kill()?;
        let killed = Instant::now();
        let _ = child.0.wait();
        let held = until_announced(&session, &m, Duration::from_secs(5), |a| {
            a.state == fleet::MachineState::Watchdog
        });
        let t = held.map_or(f64::INFINITY, |_| killed.elapsed().as_secs_f64() * 1e3);
        // The watchdog, a telemetry period (10 ms) and the look's own round trip.
        if t > WATCHDOG_MS + 10.0 + 50.0 {
            misses += 1;
        }
        times_ms.push(t);
        // The lease ends with the watchdog: free again before the next station.
        until_announced(&session, &m, Duration::from_secs(5), |a| a.holder.is_none());
    }
    Ok(json!({
        "kills": times_ms.len(), "not_taken": not_taken, "misses": misses,
        "held_after_ms_p50": quantile(&times_ms, 0.5), "held_after_ms_max": quantile(&times_ms, 1.0),
    }))
}

/// One racer: sends from the start signal for `window`, and says whether it held the machine
/// at the end (the machine's telemetry, sealed to the holder alone, came to it in the last
/// third of the window).
fn racer(
    mut link: Box<dyn Transport>,
    go: std::sync::Arc<std::sync::Barrier>,
    window: Duration,
) -> bool {
    go.wait();
    let clock = MonotonicClock::new();
    let start = Instant::now();
    let (mut seq, mut held_late) = (0, false);
    while start.elapsed() < window {
        seq += 1;
        let _ = link.send(&holding(seq, clock.now_us(), None, false));
        if let Ok(Some(Message::Telemetry(_))) = link.recv(Duration::from_millis(5))
            && start.elapsed() > window * 2 / 3
        {
            held_late = true;
        }
    }
    held_late
}

/// Two stations racing for a free machine `n` times: how many of them held it as each race
/// ended, both sending all along.
fn races(keys: &[(PathBuf, Key)], centre: u16, n: usize) -> anyhow::Result<serde_json::Value> {
    let session = observer(centre)?;
    let machine = machine_name(1);
    let m = fleet::MachineName::new(&machine)?;
    let mut outcomes = std::collections::BTreeMap::<usize, usize>::new();
    for _ in 0..n {
        let racers: Vec<_> = (0..2)
            .map(|i| station_end(&machine, i, &keys[i].1, centre))
            .collect::<anyhow::Result<_>>()?;
        // Both sessions open and known to the routers before the start.
        std::thread::sleep(Duration::from_millis(300));
        let go = std::sync::Arc::new(std::sync::Barrier::new(2));
        let threads: Vec<_> = racers
            .into_iter()
            .map(|link| {
                let go = go.clone();
                std::thread::spawn(move || racer(link, go, Duration::from_millis(1500)))
            })
            .collect();
        let held = threads
            .into_iter()
            .filter_map(|t| t.join().ok())
            .filter(|&h| h)
            .count();
        *outcomes.entry(held).or_default() += 1;
        until_announced(&session, &m, Duration::from_secs(5), |a| a.holder.is_none());
    }
    let exactly_one = outcomes.get(&1).copied().unwrap_or(0);
    Ok(
        json!({ "races": n, "exactly_one_holder": exactly_one, "holders_per_race": outcomes
        .iter().map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>() }),
    )
}

/// Machines killed one at a time: how long until the centre lists each as gone.
fn liveliness(
    machines: &mut [Spawned],
    from: usize,
    centre: u16,
) -> anyhow::Result<serde_json::Value> {
    let session = observer(centre)?;
    let mut watch = fleet_zenoh::survey::FleetWatch::new(&session)?;
    let deadline = Instant::now() + Duration::from_secs(20);
    while watch.poll().values().filter(|p| p.alive).count() < machines.len()
        && Instant::now() < deadline
    {
        watch.wait(Duration::from_millis(100));
    }
    let mut gone_ms = Vec::new();
    for (k, m) in machines.iter_mut().enumerate().skip(from) {
        let name = fleet::MachineName::new(&machine_name(k))?;
        m.0.kill()?;
        let killed = Instant::now();
        while watch.poll().get(&name).is_some_and(|p| p.alive)
            && killed.elapsed() < Duration::from_secs(10)
        {
            watch.wait(Duration::from_millis(20));
        }
        gone_ms.push(killed.elapsed().as_secs_f64() * 1e3);
    }
    Ok(
        json!({ "killed": gone_ms.len(), "gone_after_ms_max": quantile(&gone_ms, 1.0),
        "gone_after_ms_p50": quantile(&gone_ms, 0.5), "within_2_s": gone_ms.iter().filter(|&&t| t < 2000.0).count() }),
    )
}

pub fn fleet_load(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let secs: f64 = arg(args, "--secs").map_or(Ok(30.0), |s| s.parse())?;
    let kills: usize = arg(args, "--kills").map_or(Ok(100), |s| s.parse())?;
    let race_count: usize = arg(args, "--races").map_or(Ok(100), |s| s.parse())?;
    // `--debug`: the debug build as it stands, for a quick look at the tool itself.
    let vcrd = if args.iter().any(|a| a == "--debug") {
        root.join("target/debug/vcrd")
    } else {
        crate::release_vcrd(root)?
    };
    let python = python()?;
    let dir = root.join("target/fleet-load");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let keys: Vec<_> = (0..STATIONS)
        .map(|i| write_key(&dir, &format!("{}.key", station_name(i))))
        .collect::<anyhow::Result<_>>()?;
    let (site_port, centre_port) = (free_port()?, free_port()?);
    let centre = router(root, &python, centre_port, None)?;
    let site = router(root, &python, site_port, Some(centre_port))?;
    let mut machines: Vec<Spawned> = (0..MACHINES)
        .map(|k| machine(&vcrd, &dir, k, site_port))
        .collect::<anyhow::Result<_>>()?;
    let udp: Vec<_> = keys
        .iter()
        .map(|(p, _)| udp_machine(&vcrd, p))
        .collect::<anyhow::Result<_>>()?;
    let mut pids = vec![
        ("site router".to_owned(), site.pid()),
        ("centre router".to_owned(), centre.pid()),
    ];
    pids.extend(
        machines
            .iter()
            .enumerate()
            .map(|(k, m)| (machine_name(k), m.pid())),
    );
    pids.extend(
        udp.iter()
            .enumerate()
            .map(|(k, (m, _))| (format!("udp machine {k}"), m.pid())),
    );
    let addresses: Vec<_> = udp.iter().map(|(_, a)| *a).collect();
    eprintln!(
        "fleet-load: {MACHINES} machines, {STATIONS} stations on Zenoh and {STATIONS} on UDP for {secs} s"
    );
    let load = load(&keys, &addresses, &pids, centre_port, secs)?;
    eprintln!("fleet-load: two stations racing, {race_count} times");
    let races = races(&keys, centre_port, race_count)?;
    eprintln!("fleet-load: a holding station killed, {kills} times");
    let kills = kill_stations(&keys, centre_port, kills)?;
    eprintln!("fleet-load: machines killed one at a time");
    let gone = liveliness(&mut machines, MACHINES / 2, centre_port)?;
    let summary = json!({
        "machines": MACHINES, "stations": STATIONS, "secs": secs,
        "load": load, "races": races, "station_kills": kills, "machine_kills": gone,
        "cpu": std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default()
            .lines().find(|l| l.starts_with("model name")).unwrap_or_default().to_owned(),
    });
    let text = serde_json::to_string_pretty(&summary)?;
    let path = dir.join("summary.json");
    std::fs::write(&path, &text)?;
    eprintln!("{text}");
    eprintln!("wrote {}", path.display());
    Ok(())
}
