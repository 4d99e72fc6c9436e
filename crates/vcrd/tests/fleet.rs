//! The fleet across separate networks: the site, the centre and the WAN between them each in
//! a network namespace of its own (veth pairs), an Eclipse Zenoh router (its own Python
//! binding, in router mode) in the site and in the centre, the site's connecting out to the
//! centre's through a relay that delays every byte as a WAN would (the kernel here has no
//! netem). The machine (`vcrd robot-sim --zenoh`) is behind the site's router and is never
//! dialled into; a station in the centre (`vcrd run`, `transport = "zenoh"`) finds it, takes
//! it and drives it, its predictor measuring the WAN's delay as the link's; a second station
//! with its own key is refused and told who holds it; Python's `eclipse-zenoh` as a third
//! member sees the machine, its announcement and its telemetry, and its replayed, reflected
//! and forged frames on the machine's key expression are refused, every one.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::io::{BufRead as _, BufReader, Write as _};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use fleet::board::Tone;
use support::HANG_GUARD;

/// The WAN's one-way delay, each direction.
const WAN_MS: f64 = 80.0;

fn run(args: &[&str]) -> bool {
    Command::new(args[0])
        .args(&args[1..])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The three networks, removed (and everything in them with them) when dropped.
struct Networks {
    site: String,
    wan: String,
    centre: String,
}

impl Networks {
    /// The site (10.77.1.1) and the centre (10.77.2.1), each joined to the WAN's namespace
    /// (10.77.1.2, 10.77.2.2) by a veth pair; no routes between them: only the relay in the
    /// WAN carries anything across. `None` where namespaces cannot be made (not root).
    fn new() -> Option<Self> {
        let id = std::process::id();
        let n = Self {
            site: format!("vcr-site-{id}"),
            wan: format!("vcr-wan-{id}"),
            centre: format!("vcr-centre-{id}"),
        };
        if !run(&["ip", "netns", "add", &n.site]) {
            return None;
        }
        let (sa, sb, ca, cb) = (
            format!("vs{id}a"),
            format!("vs{id}b"),
            format!("vc{id}a"),
            format!("vc{id}b"),
        );
        let steps: Vec<Vec<&str>> = vec![
            vec!["ip", "netns", "add", &n.wan],
            vec!["ip", "netns", "add", &n.centre],
            vec![
                "ip", "link", "add", &sa, "type", "veth", "peer", "name", &sb,
            ],
            vec!["ip", "link", "set", &sa, "netns", &n.site],
            vec!["ip", "link", "set", &sb, "netns", &n.wan],
            vec![
                "ip", "link", "add", &ca, "type", "veth", "peer", "name", &cb,
            ],
            vec!["ip", "link", "set", &ca, "netns", &n.centre],
            vec!["ip", "link", "set", &cb, "netns", &n.wan],
            vec![
                "ip",
                "-n",
                &n.site,
                "addr",
                "add",
                "10.77.1.1/24",
                "dev",
                &sa,
            ],
            vec![
                "ip",
                "-n",
                &n.wan,
                "addr",
                "add",
                "10.77.1.2/24",
                "dev",
                &sb,
            ],
            vec![
                "ip",
                "-n",
                &n.wan,
                "addr",
                "add",
                "10.77.2.2/24",
                "dev",
                &cb,
            ],
            vec![
                "ip",
                "-n",
                &n.centre,
                "addr",
                "add",
                "10.77.2.1/24",
                "dev",
                &ca,
            ],
            vec!["ip", "-n", &n.site, "link", "set", &sa, "up"],
            vec!["ip", "-n", &n.wan, "link", "set", &sb, "up"],
            vec!["ip", "-n", &n.wan, "link", "set", &cb, "up"],
            vec!["ip", "-n", &n.centre, "link", "set", &ca, "up"],
            vec!["ip", "-n", &n.site, "link", "set", "lo", "up"],
            vec!["ip", "-n", &n.wan, "link", "set", "lo", "up"],
            vec!["ip", "-n", &n.centre, "link", "set", "lo", "up"],
        ];
        for step in steps {
            assert!(run(&step), "setting up the networks: {}", step.join(" "));
        }
        Some(n)
    }
}

impl Drop for Networks {
    fn drop(&mut self) {
        for ns in [&self.site, &self.wan, &self.centre] {
            run(&["ip", "netns", "del", ns]);
        }
    }
}

/// A process in a namespace, its stdin held open (it ends when the test lets go of it), its
/// stderr's lines as they come; killed when dropped.
struct Proc {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
}

impl Proc {
    fn start(ns: &str, program: &str, args: &[&str]) -> Self {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns, program]).args(args);
        Self::spawn(c)
    }

    /// A process here, in the test's own network namespace.
    fn start_here(program: &str, args: &[&str]) -> Self {
        let mut c = Command::new(program);
        c.args(args);
        Self::spawn(c)
    }

    /// Spawns `c`, without the desktop's display unless `c` names one itself.
    fn spawn(mut c: Command) -> Self {
        if !c.get_envs().any(|(k, _)| k == "DISPLAY") {
            c.env_remove("DISPLAY").env_remove("WAYLAND_DISPLAY");
        }
        let mut child = c
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let lines = support::stderr_lines(&mut child);
        let stdin = child.stdin.take();
        Self {
            child,
            stdin,
            lines,
        }
    }

    /// Waits for the line `ready` on stdout (a router or the relay listening).
    fn ready(mut self) -> Self {
        let mut out = BufReader::new(self.child.stdout.take().unwrap());
        let mut line = String::new();
        out.read_line(&mut line).unwrap();
        assert_eq!(line.trim(), "ready", "{:?}", self.drain());
        self
    }

    fn wait_for<T>(&self, what: &str, f: impl FnMut(&str) -> Option<T>) -> T {
        support::wait_for_line(&self.lines, what, f)
    }

    fn drain(&self) -> Vec<String> {
        self.lines.try_iter().collect()
    }

    /// Closes its stdin and returns its stdout once it ends.
    fn finish(mut self) -> String {
        drop(self.stdin.take());
        let mut out = String::new();
        std::io::Read::read_to_string(&mut self.child.stdout.take().unwrap(), &mut out).unwrap();
        assert!(self.child.wait().unwrap().success(), "{out}");
        out
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::File::create(&p)
        .and_then(|mut f| f.write_all(text.as_bytes()))
        .unwrap();
    p
}

/// A fresh link key file: 64 hex digits.
fn key(dir: &Path, name: &str) -> PathBuf {
    let bytes: [u8; 32] = rand::random();
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    write(dir, name, &hex)
}

fn station_config(dir: &Path, station: &str, key: &Path) -> PathBuf {
    write(
        dir,
        &format!("{station}.toml"),
        &format!(
            "[link]\ntransport = \"zenoh\"\nkey_file = \"{}\"\n\
             [link.zenoh]\nmachine = \"site-a/exc-3\"\nstation = \"{station}\"\n\
             mode = \"client\"\nconnect = [\"tcp/127.0.0.1:7447\"]\n\
             [input]\nscripted_on_machine = true\n",
            key.display()
        ),
    )
}

/// The `delay up U ms down D ms` of a status line.
fn delays_ms(line: &str) -> Option<(f64, f64)> {
    let rest = line.split("delay up ").nth(1)?;
    let (up, rest) = rest.split_once(" ms down ")?;
    let down = rest.split(" ms").next()?;
    Some((up.trim().parse().ok()?, down.trim().parse().ok()?))
}

/// `vcrd fleet` in the centre until its table shows `want` in the machine's row.
fn fleet_row(centre: &str, config: &Path, want: &str) -> String {
    let deadline = Instant::now() + HANG_GUARD;
    loop {
        let out = Command::new("ip")
            .args([
                "netns",
                "exec",
                centre,
                env!("CARGO_BIN_EXE_vcrd"),
                "fleet",
                "--config",
            ])
            .arg(config)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        if let Some(row) = text.lines().find(|l| l.starts_with("site-a/exc-3"))
            && row.contains(want)
        {
            return row.to_owned();
        }
        assert!(
            Instant::now() < deadline,
            "`vcrd fleet` never showed {want}: {text}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The cab camera's own SDP, as an IP camera gives it: it sends to the machine's computer,
/// here the site's loopback.
const CAB_SDP: &str = "v=0\r\no=- 0 0 IN IP4 127.0.0.1\r\ns=cab\r\nc=IN IP4 127.0.0.1\r\n\
                       t=0 0\r\nm=video 5004 RTP/AVP 96\r\na=rtpmap:96 H264/90000\r\n\
                       a=fmtp:96 packetization-mode=1\r\n";

/// The site's and the centre's routers, the WAN between them and the machine behind the
/// site's router, all running; with the two stations' configurations.
struct Sites {
    _routers: [Proc; 3],
    machine: Proc,
    stations: [PathBuf; 2],
}

fn start_sites(nets: &Networks, python: &str, peer: &str, dir: &Path) -> Sites {
    start_sites_over(nets, (python, peer), dir, None)
}

/// The sites over a WAN of `kbit_s` each way, where given (else as much as the relay moves).
fn start_sites_over(
    nets: &Networks,
    (python, peer): (&str, &str),
    dir: &Path,
    kbit_s: Option<f64>,
) -> Sites {
    let relay = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/clients/wan_relay.py");
    let centre = Proc::start(&nets.centre, python, &[peer, "router", "tcp/0.0.0.0:7447"]).ready();
    let wan_ms = WAN_MS.to_string();
    let kbit = kbit_s.map(|k| k.to_string()).unwrap_or_default();
    let mut wan_args = vec![
        relay.to_str().unwrap(),
        "10.77.1.2:7447",
        "10.77.2.1:7447",
        &wan_ms,
    ];
    if kbit_s.is_some() {
        wan_args.push(&kbit);
    }
    let wan = Proc::start(&nets.wan, python, &wan_args).ready();
    // The site's router listens only inside the site and connects out through the WAN.
    let site_args = [peer, "router", "tcp/127.0.0.1:7447", "tcp/10.77.1.2:7447"];
    let site = Proc::start(&nets.site, python, &site_args).ready();
    let (k1, k2) = (key(dir, "centre-1.key"), key(dir, "centre-2.key"));
    let machine_file = write(
        dir,
        "machine.toml",
        // A lease of 2 s: the test judges who holds the machine, and a busy machine's stall
        // must not hand it over (`cargo xtask fleet-load` measures the watchdog's lease).
        "machine = \"site-a/exc-3\"\nmode = \"client\"\nconnect = [\"tcp/127.0.0.1:7447\"]\n\
         lease_ms = 2000\ndepth = \"127.0.0.1:5600\"\n\
         [[stations]]\nname = \"centre-1\"\nkey_file = \"centre-1.key\"\n\
         [[stations]]\nname = \"centre-2\"\nkey_file = \"centre-2.key\"\n\
         [[cameras]]\nname = \"cab\"\nsdp_file = \"cab.sdp\"\n",
    );
    write(dir, "cab.sdp", CAB_SDP);
    let machine_args = [
        "robot-sim",
        "--zenoh",
        machine_file.to_str().unwrap(),
        "--exit-on-stdin-close",
    ];
    let machine = Proc::start(&nets.site, env!("CARGO_BIN_EXE_vcrd"), &machine_args);
    Sites {
        _routers: [centre, wan, site],
        machine,
        stations: [
            station_config(dir, "centre-1", &k1),
            station_config(dir, "centre-2", &k2),
        ],
    }
}

/// A third member of the fleet in the centre watches for 4 s and replays, reflects and
/// forges frames on the machine's key expression; checks what it saw, returns how many
/// frames it sent.
fn third_member(centre: &str, python: &str, peer: &str) -> u64 {
    let watched = Command::new("ip")
        .args([
            "netns",
            "exec",
            centre,
            python,
            peer,
            "watch",
            "tcp/127.0.0.1:7447",
        ])
        .args(["site-a/exc-3", "4"])
        .output()
        .unwrap();
    assert!(
        watched.status.success(),
        "{}",
        String::from_utf8_lossy(&watched.stderr)
    );
    let seen: serde_json::Value = serde_json::from_slice(&watched.stdout).unwrap();
    let machines = seen["machines"].as_array().unwrap();
    assert!(machines.iter().any(|m| m == "site-a/exc-3"), "{seen}");
    let announced = &seen["announcements"][0];
    assert_eq!(announced["holder"], "centre-1", "{seen}");
    assert_eq!(announced["description_name"], "vcr-lab-1", "{seen}");
    assert_eq!(announced["cameras"][0]["name"], "cab", "{seen}");
    assert_eq!(announced["cameras"][0]["sdp"], CAB_SDP, "{seen}");
    assert!(seen["telemetry"].as_u64().unwrap() > 0, "{seen}");
    assert!(seen["sent_replayed"].as_u64().unwrap() > 0, "{seen}");
    ["sent_replayed", "sent_reflected", "sent_forged"]
        .iter()
        .map(|k| seen[k].as_u64().unwrap())
        .sum()
}

/// The machine the `recording` of a session names in its `vcr` metadata (the mcap crate's
/// own reader).
fn recorded_machine(recording: &Path) -> Option<String> {
    let bytes = std::fs::read(recording).unwrap();
    let index = mcap::Summary::read(&bytes).unwrap()?.metadata_indexes;
    let vcr = index.iter().find(|m| m.name == "vcr")?;
    mcap::read::metadata(&bytes, vcr)
        .unwrap()
        .metadata
        .get("machine")
        .cloned()
}

/// `vcrd run` in the centre with `config` for `secs`, recording to `record` where given,
/// without the site's video.
fn station_run(centre: &str, config: &Path, record: Option<&Path>, secs: &str) -> Proc {
    let mut args = vec!["run", "--config", config.to_str().unwrap()];
    match record {
        Some(r) => args.extend(["--record", r.to_str().unwrap()]),
        None => args.push("--no-record"),
    }
    args.extend(["--no-live", "--no-window", "--no-video", "--duration", secs]);
    Proc::start(centre, env!("CARGO_BIN_EXE_vcrd"), &args)
}

/// What the fleet's process tests need: a Python with `eclipse-zenoh`, the three networks,
/// the Zenoh peer's script and a scratch folder; None (said why) where this machine has not.
fn fleet_setup(tag: &str) -> Option<(String, Networks, String, PathBuf)> {
    let python = support::python_with("zenoh", "eclipse-zenoh")?;
    let Some(nets) = Networks::new() else {
        assert!(
            std::env::var_os("VCR_REQUIRE_CLIENTS").is_none(),
            "network namespaces are required (VCR_REQUIRE_CLIENTS is set): run as root"
        );
        eprintln!("skipped: network namespaces need root");
        return None;
    };
    let peer = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/clients/zenoh_peer.py");
    let peer = peer.to_str().unwrap().to_owned();
    Some((python, nets, peer, support::scratch(tag)))
}

#[test]
fn a_machine_behind_its_sites_router_is_found_taken_and_driven_from_the_centre() {
    let _one = support::one_at_a_time();
    let Some((python, nets, peer, dir)) = fleet_setup("fleet") else {
        return;
    };
    let peer = peer.as_str();
    let sites = start_sites(&nets, &python, peer, &dir);
    let [c1, c2] = &sites.stations;

    // Found from the centre before anyone takes it, then taken by centre-1.
    let row = fleet_row(&nets.centre, c1, "site-a ");
    assert!(row.contains(" - "), "held before anyone took it: {row}");
    let recording = dir.join("centre-1.mcap");
    let s1 = station_run(&nets.centre, c1, Some(&recording), "12");
    s1.wait_for("centre-1's lease", |l| {
        l.contains("lease granted").then_some(())
    });
    let row = fleet_row(&nets.centre, c1, "centre-1");
    assert!(row.contains("site-a/exc-3"), "{row}");

    // A second station with its own key is refused, and told who holds the machine.
    let s2 = station_run(&nets.centre, c2, None, "6");
    let refusal = s2.wait_for("centre-2's refusal", |l| {
        l.contains("lease refused").then(|| l.to_owned())
    });
    assert!(refusal.contains("held by station `centre-1`"), "{refusal}");
    let sent = third_member(&nets.centre, &python, peer);

    // The predictor measures the WAN as the link: one way, each direction, once its first
    // seconds' estimate (the lease's exchange, the relays' start) has settled.
    let within = |d: f64| (WAN_MS..WAN_MS + 60.0).contains(&d);
    let mut seen = Vec::new();
    let (up, down) = s1.wait_for("a status line with the delays", |l| {
        let (u, d) = delays_ms(l).filter(|&(u, d)| u > 0.0 && d > 0.0)?;
        seen.push((u, d));
        (within(u) && within(d) || seen.len() >= 6).then_some((u, d))
    });
    assert!(
        within(up) && within(down),
        "measured {seen:?} ms (up/down) over an {WAN_MS} ms WAN"
    );
    let summary: serde_json::Value = serde_json::from_str(&s1.finish()).unwrap();
    assert!(
        summary["telemetry_received"].as_u64().unwrap() > 500,
        "{summary}"
    );
    assert_eq!(
        recorded_machine(&recording).as_deref(),
        Some("site-a/exc-3")
    );
    drop(s2);

    let machine: serde_json::Value = serde_json::from_str(&sites.machine.finish()).unwrap();
    let link = &machine["link"];
    let refused_frames = [
        "replays",
        "auth_failures",
        "cobs_errors",
        "crc_errors",
        "short_frames",
    ]
    .iter()
    .map(|k| link["framing"][k].as_u64().unwrap())
    .sum::<u64>();
    eprintln!(
        "fleet: delay up {up} ms down {down} ms over a {WAN_MS} ms WAN; the third member sent \
         {sent} frames, {refused_frames} refused; centre-2's refused: {}",
        link["refused"]
    );
    assert_eq!(
        refused_frames, sent,
        "every frame of the third member refused: {link}"
    );
    assert!(
        link["refused"].as_u64().unwrap() > 0,
        "centre-2's frames: {link}"
    );
}

#[test]
fn a_machines_camera_is_watched_from_the_centre_through_both_routers() {
    let _one = support::one_at_a_time();
    if !vcr_tests::ffmpeg() {
        return;
    }
    let Some((python, nets, peer, dir)) = fleet_setup("fleet-video") else {
        return;
    };
    let sites = start_sites(&nets, &python, &peer, &dir);
    // The cab camera on the machine's network sends where its SDP says; the machine relays
    // it onto the fleet. ffmpeg is the camera: 20 s at 15 frames a second. The station names
    // the camera with its calibration and no SDP: the SDP is the one the machine announces.
    let camera = cab_camera(&nets.site, 300);
    let station = station_with_cab(&nets.centre, &sites.stations[0], "10");
    let summary: serde_json::Value = serde_json::from_str(&station.finish()).unwrap();
    drop(camera);
    let cab = &summary["video"][0];
    eprintln!("fleet video: {cab}");
    assert_eq!(cab["name"], "cab", "{summary}");
    assert_eq!(cab["source"], "fleet site-a/exc-3", "{cab}");
    assert!(cab["pictures"].as_u64().unwrap() >= 30, "{cab}");
    assert_eq!(cab["wrong_size"], 0, "{cab}");
    assert_eq!(cab["unauthenticated"], 0, "{cab}");
    assert!(cab["last_error"].is_null(), "{cab}");
    drop(sites);
}

/// A station's configuration on loopback, reaching the router at `port`.
fn loopback_station(dir: &Path, machine: &str, port: u16, key: &Path) -> PathBuf {
    write(
        dir,
        "station.toml",
        &format!(
            "[link]\ntransport = \"zenoh\"\nkey_file = \"{}\"\n\
             [link.zenoh]\nmachine = \"{machine}\"\nstation = \"centre-1\"\n\
             mode = \"client\"\nconnect = [\"tcp/127.0.0.1:{port}\"]\n\
             [input]\nscripted_on_machine = true\n",
            key.display()
        ),
    )
}

/// `vcrd run` with `config` for 7 s (a missing machine is said so after 3 s): its stderr and
/// its summary.
fn short_run(config: &Path) -> (Vec<String>, serde_json::Value) {
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args([
            "run",
            "--no-record",
            "--no-live",
            "--no-window",
            "--no-video",
        ])
        .args(["--duration", "7", "--config"])
        .arg(config)
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    let err: Vec<String> = String::from_utf8_lossy(&out.stderr)
        .lines()
        .map(str::to_owned)
        .collect();
    assert!(out.status.success(), "{err:?}");
    (err, serde_json::from_slice(&out.stdout).unwrap())
}

fn check_config(config: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args(["check-config"])
        .arg(config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    String::from_utf8_lossy(&out.stderr).trim().to_owned()
}

/// A Zenoh router (Eclipse Zenoh's Python binding) on loopback at `endpoint`, once it listens.
fn loopback_router(python: &str, endpoint: &str) -> Proc {
    let peer = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/clients/zenoh_peer.py");
    Proc::start_here(python, &[peer.to_str().unwrap(), "router", endpoint]).ready()
}

/// A machine's Zenoh file on loopback: centre-1 may take it, with `extra` lines after.
fn loopback_machine(dir: &Path, name: &str, endpoint: &str, extra: &str) -> PathBuf {
    write(
        dir,
        name,
        &format!(
            "machine = \"site-a/exc-3\"\nmode = \"client\"\nconnect = [\"{endpoint}\"]\n\
             [[stations]]\nname = \"centre-1\"\nkey_file = \"centre-1.key\"\n{extra}"
        ),
    )
}

#[test]
fn a_station_whose_router_is_not_there_runs_with_its_link_alarm_on_and_says_so() {
    let _one = support::one_at_a_time();
    let dir = support::scratch("fleet-no-router");
    let k1 = key(&dir, "centre-1.key");
    let nobody = vcr_tests::free_tcp_port();
    let (err, summary) = short_run(&loopback_station(&dir, "site-a/exc-3", nobody, &k1));
    let said = format!("link: no router reached yet (tcp/127.0.0.1:{nobody})");
    assert!(err.iter().any(|l| l.starts_with(&said)), "{err:?}");
    assert!(
        err.iter().any(|l| l.contains("safety link alarm")),
        "{err:?}"
    );
    assert_eq!(summary["telemetry_received"], 0);
}

#[test]
fn a_machine_that_does_not_exist_and_the_wrong_key_are_each_said_and_move_nothing() {
    let _one = support::one_at_a_time();
    let Some(python) = support::python_with("zenoh", "eclipse-zenoh") else {
        return;
    };
    let dir = support::scratch("fleet-mistakes");
    let (k1, wrong) = (key(&dir, "centre-1.key"), key(&dir, "wrong.key"));
    let port = vcr_tests::free_tcp_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = loopback_router(&python, &endpoint);
    let machine_file = loopback_machine(&dir, "machine.toml", &endpoint, "");
    let machine_args = [
        "robot-sim",
        "--zenoh",
        machine_file.to_str().unwrap(),
        "--exit-on-stdin-close",
    ];
    let machine = Proc::start_here(env!("CARGO_BIN_EXE_vcrd"), &machine_args);

    let (err, summary) = short_run(&loopback_station(&dir, "site-a/exc-9", port, &k1));
    let missing = err
        .iter()
        .any(|l| l.contains("site-a/exc-9: not in the fleet"));
    assert!(missing, "{err:?}");
    assert_eq!(summary["telemetry_received"], 0);
    let (err, summary) = short_run(&loopback_station(&dir, "site-a/exc-3", port, &wrong));
    let told = err
        .iter()
        .any(|l| l.contains("not sealed with the key the machine holds"));
    assert!(told, "{err:?}");
    assert_eq!(summary["telemetry_received"], 0);
    let m: serde_json::Value = serde_json::from_str(&machine.finish()).unwrap();
    assert!(
        m["link"]["framing"]["auth_failures"].as_u64().unwrap() > 0,
        "{m}"
    );
    assert_eq!(
        m["link"]["received"], 0,
        "a frame of the wrong key reached the controller"
    );
    drop(router);
}

#[test]
fn bad_names_endpoints_and_camera_files_are_each_refused_in_one_line() {
    let dir = support::scratch("fleet-bad-files");
    let k1 = key(&dir, "centre-1.key");
    // A machine whose camera's SDP file is not SDP: refused at its start.
    write(&dir, "not.sdp", "<html>camera login</html>");
    let cameras = "[[cameras]]\nname = \"cab\"\nsdp_file = \"not.sdp\"\n";
    let bad_camera = loopback_machine(&dir, "bad-camera.toml", "tcp/127.0.0.1:7447", cameras);
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args(["robot-sim", "--zenoh", bad_camera.to_str().unwrap()])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr).trim().to_owned();
    assert!(!out.status.success());
    assert!(
        e.contains("camera `cab`") && e.contains("not.sdp") && !e.contains('\n'),
        "{e}"
    );
    // A camera whose SDP sends to another computer's address: the machine cannot relay it.
    write(
        &dir,
        "elsewhere.sdp",
        CAB_SDP.replace("127.0.0.1", "192.0.2.20").as_str(),
    );
    let cameras = "[[cameras]]\nname = \"cab\"\nsdp_file = \"elsewhere.sdp\"\n";
    let elsewhere = loopback_machine(&dir, "elsewhere.toml", "tcp/127.0.0.1:7447", cameras);
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args(["robot-sim", "--zenoh", elsewhere.to_str().unwrap()])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr).trim().to_owned();
    assert!(!out.status.success());
    assert!(
        e.contains("camera `cab`") && e.contains("192.0.2.20:5004") && !e.contains('\n'),
        "{e}"
    );

    // A name Zenoh's key expressions forbid, and an endpoint without its port.
    let bad_name = loopback_station(&dir, "site-a/exc-*", 7447, &k1);
    let e = check_config(&bad_name);
    let named = e.contains("link.zenoh.machine") && e.contains("`*`");
    assert!(named && !e.contains('\n'), "{e}");
    let text = std::fs::read_to_string(&bad_name)
        .unwrap()
        .replace("site-a/exc-*", "site-a/exc-3")
        .replace("tcp/127.0.0.1:7447", "tcp/centre.example.org");
    let e = check_config(&write(&dir, "endpoint.toml", &text));
    assert!(
        e.contains("tcp/centre.example.org") && !e.contains('\n'),
        "{e}"
    );
}

/// The rows of the X screen `grab` that show a badge of `rgb`: bands of screen rows, each at
/// least a line of text high, in which some pixel has that fill.
fn badges(grab: &Path, rgb: [u8; 3]) -> usize {
    let image = render::Image::from_png(&std::fs::read(grab).unwrap()).unwrap();
    let width = image.width as usize;
    let filled: Vec<bool> = image
        .rgba
        .chunks_exact(4 * width)
        .map(|row| {
            row.chunks_exact(4)
                .filter(|p| (0..3).all(|c| p[c].abs_diff(rgb[c]) <= 6))
                .count()
                >= 20
        })
        .collect();
    let mut bands = 0;
    let mut run = 0;
    for f in filled.into_iter().chain([false]) {
        if f {
            run += 1;
        } else {
            if run >= 16 {
                bands += 1;
            }
            run = 0;
        }
    }
    bands
}

#[test]
fn the_fleet_board_shows_each_machine_and_one_gone_as_gone() {
    let _one = support::one_at_a_time();
    let Some(python) = support::python_with("zenoh", "eclipse-zenoh") else {
        return;
    };
    let Some(xlib) = support::python_with("Xlib", "python-xlib") else {
        return;
    };
    let Some(x) = support::Xvfb::start(1280, 720) else {
        return;
    };
    let dir = support::scratch("fleet-board");
    let port = vcr_tests::free_tcp_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = loopback_router(&python, &endpoint);
    let key = key(&dir, "centre-1.key");
    let start = |name: &str| {
        let file = loopback_machine(
            &dir,
            &format!("{}.toml", name.replace('/', "-")),
            &endpoint,
            "",
        );
        let text = std::fs::read_to_string(&file)
            .unwrap()
            .replace("site-a/exc-3", name);
        std::fs::write(&file, text).unwrap();
        let args = [
            "robot-sim",
            "--zenoh",
            file.to_str().unwrap(),
            "--exit-on-stdin-close",
        ];
        Proc::start_here(env!("CARGO_BIN_EXE_vcrd"), &args)
    };
    let (three, four) = (start("site-a/exc-3"), start("site-a/exc-4"));
    let station = loopback_station(&dir, "site-a/exc-3", port, &key);
    let mut board = Command::new(env!("CARGO_BIN_EXE_vcrd"));
    board
        .args(["fleet", "--window", "--exit-on-stdin-close", "--config"])
        .arg(&station)
        .env("DISPLAY", &x.display);
    let board = Proc::spawn(board);
    let grab = |name: &str| {
        let path = dir.join(name);
        let ok = Command::new(&xlib)
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/clients/x_client.py"))
            .args(["grab", path.to_str().unwrap()])
            .env("DISPLAY", &x.display)
            .status()
            .unwrap()
            .success();
        assert!(ok, "the X screen could not be grabbed");
        path
    };
    let [ready, absent] = [Tone::Ready, Tone::Absent].map(window::fleet_board::tone_colour);

    // Both machines free: two blue badges, none grey. The board is drawn four times a
    // second; the grab waits for the second drawing after the survey's line.
    board.wait_for("both machines free", |l| {
        l.contains("site-a/exc-3 free, site-a/exc-4 free")
            .then_some(())
    });
    std::thread::sleep(Duration::from_millis(600));
    let both = grab("both.png");
    assert_eq!(
        (badges(&both, ready), badges(&both, absent)),
        (2, 0),
        "{both:?}"
    );

    // One machine's process ends: its row stays, grey, as gone.
    drop(four);
    board.wait_for("exc-4 gone", |l| {
        l.contains("site-a/exc-4 gone").then_some(())
    });
    std::thread::sleep(Duration::from_millis(600));
    let one_gone = grab("one-gone.png");
    let seen = (badges(&one_gone, ready), badges(&one_gone, absent));
    assert_eq!(seen, (1, 1), "{one_gone:?}");
    let summary: serde_json::Value = serde_json::from_str(&board.finish()).unwrap();
    assert!(
        summary["board"]["frames"].as_u64().unwrap() > 0,
        "{summary}"
    );
    drop(three);
}

/// The station's camera configuration for the cab camera the machine announces: its
/// calibration, no SDP of its own.
const CAB_CAMERA: &str = "[[video.cameras]]\nname = \"cab\"\nrate_hz = 15.0\n\
     intrinsics = { width_px = 320, height_px = 240, fx_px = 230.0, fy_px = 230.0, cx_px = 160.0, cy_px = 120.0 }\n\
     mount = { on = \"site\", eye_m = [2.6, 1.9, 1.6], target_m = [0.9, 0.2, -0.4] }\n";

/// ffmpeg as the cab camera in the site, sending `frames` at 15 a second to the machine's
/// computer where its SDP says.
fn cab_camera(site: &str, frames: u32) -> Proc {
    let ffmpeg = vcr_tests::ffmpeg_camera_command(frames, None);
    let mut camera = Command::new("ip");
    camera
        .args(["netns", "exec", site])
        .arg(ffmpeg.get_program())
        .args(ffmpeg.get_args())
        .arg("rtp://127.0.0.1:5004?pkt_size=1200");
    Proc::spawn(camera)
}

/// `vcrd run` in the centre with the cab camera over the fleet, for `secs`.
fn station_with_cab(centre: &str, station: &Path, secs: &str) -> Proc {
    let mut text = std::fs::read_to_string(station).unwrap();
    text.push_str(CAB_CAMERA);
    std::fs::write(station, text).unwrap();
    let args = [
        "run",
        "--config",
        station.to_str().unwrap(),
        "--no-record",
        "--no-live",
        "--no-window",
        "--duration",
        secs,
    ];
    Proc::start(centre, env!("CARGO_BIN_EXE_vcrd"), &args)
}

/// Over a WAN whose uplink (site to centre) carries 180 kbit/s and holds a quarter second, as
/// a radio's queue does: the link alone (telemetry at 100 Hz, about 130 kbit/s) fits, and with
/// the cab camera (about 75 kbit/s) it does not. The station pauses the pictures whenever the
/// link's round trip rises over its floor, so the predictor's delay stays near the WAN's own
/// instead of growing by a tenth of a second every second (2.4 s after 25 s, measured without
/// the pause), and all the telemetry arrives.
#[test]
fn a_congested_uplink_pauses_the_pictures_and_the_link_keeps_its_delay() {
    let _one = support::one_at_a_time();
    if !vcr_tests::ffmpeg() {
        return;
    }
    let Some((python, nets, peer, dir)) = fleet_setup("fleet-congested") else {
        return;
    };
    let sites = start_sites_over(&nets, (&python, &peer), &dir, Some(180.0));
    let _camera = cab_camera(&nets.site, 600);
    let station = station_with_cab(&nets.centre, &sites.stations[0], "16");
    let mut delays = Vec::new();
    while let Ok(l) = station.lines.recv_timeout(HANG_GUARD) {
        delays.extend(delays_ms(&l));
    }
    let summary: serde_json::Value = serde_json::from_str(&station.finish()).unwrap();
    let cab = &summary["video"][0];
    eprintln!("a 180 kbit/s uplink: delay up/down each second (ms) {delays:?}");
    eprintln!(
        "pictures {} ({} packets lost), paused {}, telemetry received {}",
        cab["pictures"], cab["receiver"]["lost"], cab["link_first"], summary["telemetry_received"]
    );
    // The first seconds are the camera's start; from then on the round trip stays bounded.
    let worst = delays
        .iter()
        .skip(4)
        .map(|(u, d)| u + d)
        .fold(0.0, f64::max);
    assert!(delays.len() >= 12, "{delays:?}");
    assert!(worst < 900.0, "round trip up to {worst} ms: {delays:?}");
    assert!(cab["link_first"]["pauses"].as_u64().unwrap() >= 1, "{cab}");
    let received = summary["telemetry_received"].as_u64().unwrap();
    assert!(
        received > 1400,
        "telemetry received {received} in 16 s at 100 Hz"
    );
}

#[test]
fn the_sites_depth_reaches_the_holder_sealed_with_its_key() {
    let _one = support::one_at_a_time();
    let Some((python, nets, peer, dir)) = fleet_setup("fleet-depth") else {
        return;
    };
    let sites = start_sites(&nets, &python, &peer, &dir);
    // The site's depth sender on the machine's computer: a world message, ten a second, plain
    // to the machine (loopback), which seals each to the holder.
    let world = depth::message::encode(&depth::message::WorldMessage::default());
    let hex: String = world.iter().map(|b| format!("{b:02x}")).collect();
    let send = "import socket, sys, time\n\
                d = bytes.fromhex(sys.argv[1])\n\
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n\
                for _ in range(300):\n    s.sendto(d, ('127.0.0.1', 5600)); time.sleep(0.1)\n";
    let _sender = Proc::start(&nets.site, &python, &["-c", send, &hex]);
    let station = sites.stations[0].clone();
    let mut text = std::fs::read_to_string(&station).unwrap();
    text.push_str("[depth]\nlisten = \"127.0.0.1:5600\"\nfollow = false\n");
    std::fs::write(&station, text).unwrap();
    let s1 = station_run(&nets.centre, &station, None, "8");
    let summary: serde_json::Value = serde_json::from_str(&s1.finish()).unwrap();
    let world = &summary["world"];
    eprintln!("fleet depth: {world}");
    assert!(world["messages"].as_u64().unwrap() >= 20, "{world}");
    assert_eq!(world["rejected"], 0, "{world}");
}
