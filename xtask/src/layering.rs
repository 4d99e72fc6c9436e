//! The layering rules `cargo xtask tidy` enforces: which workspace crates each crate may use,
//! which crates must stay free of IO, where the heavy external crates may appear, and how
//! large one crate may grow. ARCHITECTURE.md states the same rules in words.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;

use anyhow::Context as _;

/// Each workspace crate under `crates/` and the workspace crates it may depend on (normal and
/// build edges). A crate missing from this table is a problem: a new crate needs a decision.
pub const ALLOWED: &[(&str, &[&str])] = &[
    ("kinematics", &[]),
    ("collision", &["kinematics"]),
    // CANopen's codec without std: a microcontroller's firmware links it alone.
    ("canopen", &[]),
    ("wire", &["canopen"]),
    ("plant", &["kinematics", "wire"]),
    ("onboard", &["kinematics", "wire", "plant", "canopen"]),
    (
        "control",
        &["kinematics", "collision", "canopen", "wire", "plant"],
    ),
    ("assets", &["kinematics", "collision"]),
    ("transport", &["wire", "fleet", "fleet-zenoh"]),
    // The fleet's decisions: names as key expressions, the lease, the announcement; no IO.
    ("fleet", &["wire"]),
    // The fleet on a Zenoh session: the link's ends, tokens, queryables, the survey.
    ("fleet-zenoh", &["wire", "fleet"]),
    (
        "robot-sim",
        &[
            "kinematics",
            "collision",
            "wire",
            "plant",
            "onboard",
            "canopen",
            "transport",
        ],
    ),
    // How the parts look (the palette) lives in `assets`, so that the recording needs no GPU.
    ("render", &["kinematics", "collision", "assets"]),
    // Cameras as geometry: intrinsics, mounts, projection, the robot's silhouette; no IO.
    ("optics", &["kinematics", "collision"]),
    // Site video: the H.264 codec, RTP and SDP, the operator side's board; no sockets, no GPU.
    ("video", &["kinematics", "collision", "optics"]),
    // The depth sensor and the world registered to it: noise model, wire form, surface and
    // robot removed, clusters, ICP against the cuboid, the world model; no IO.
    ("depth", &["kinematics", "collision", "optics"]),
    // The site's sensors and what each sends the station: the simulated cameras (the ground
    // truth rendered, encoded and sent as RTP), the simulated depth sensor, and the
    // registration beside a real depth camera's ROS 2 driver. A new sensor goes here.
    (
        "site-sensors",
        &[
            "ros2",
            "kinematics",
            "collision",
            "wire",
            "render",
            "optics",
            "video",
            "depth",
            "assets",
            "congestion",
        ],
    ),
    // The recording's scene takes its colours from `assets::palette`: no GPU.
    (
        "record",
        &["kinematics", "collision", "wire", "control", "assets"],
    ),
    (
        "live",
        &[
            "kinematics",
            "collision",
            "wire",
            "control",
            "record",
            "render",
            "assets",
        ],
    ),
    (
        "experiment",
        &[
            "kinematics",
            "collision",
            "wire",
            "plant",
            "control",
            "robot-sim",
            "transport",
            "record",
            "render",
            "assets",
            "depth",
        ],
    ),
    ("ros2", &["kinematics", "wire", "control"]),
    // Plain numbers in, a page over HTTP out: it knows none of the deciding crates.
    ("metrics", &[]),
    // Sends and reports in, a rate out: it knows nothing of packets' formats or sockets.
    ("congestion", &[]),
    (
        "window",
        &[
            "kinematics",
            "collision",
            "wire",
            "control",
            "render",
            "assets",
            "optics",
            "video",
            "fleet",
        ],
    ),
    // The configuration file's types: every section, from the crates whose settings they are.
    (
        "config",
        &[
            "kinematics",
            "wire",
            "plant",
            "control",
            "collision",
            "live",
            "ros2",
            "window",
            "metrics",
            "optics",
            "depth",
            "site-sensors",
            "congestion",
            "video",
            "fleet",
        ],
    ),
    // What the station takes from the site's sensors: the cameras' streams, the registered
    // world, the overlay watch. A new sensor's station side goes here.
    (
        "site-view",
        &[
            "config",
            "kinematics",
            "collision",
            "video",
            "optics",
            "depth",
            "site-sensors",
            "wire",
            "assets",
            "plant",
            "control",
            "robot-sim",
            "window",
            "fleet",
            "fleet-zenoh",
        ],
    ),
    // The operator station's runtime: its threads and their wiring. Everything that decides
    // is in the crates below it.
    (
        "station",
        &[
            "config",
            "site-view",
            "ros2",
            "window",
            "metrics",
            "kinematics",
            "collision",
            "wire",
            "plant",
            "onboard",
            "canopen",
            "control",
            "assets",
            "transport",
            "robot-sim",
            "render",
            "record",
            "live",
            "optics",
            "video",
            "depth",
            "site-sensors",
        ],
    ),
    // Arguments, the configuration's flags and the subcommands' dispatch.
    (
        "vcrd",
        &[
            "station",
            "config",
            "site-sensors",
            "site-view",
            "optics",
            "ros2",
            "window",
            "metrics",
            "kinematics",
            "collision",
            "wire",
            "plant",
            "onboard",
            "canopen",
            "control",
            "assets",
            "transport",
            "robot-sim",
            "render",
            "record",
            "live",
            "experiment",
            "video",
            "depth",
            "fleet",
            "fleet-zenoh",
        ],
    ),
];

/// Crates that must stay free of IO-, GPU- and device-facing dependencies, even transitively:
/// everything that decides is tested without processes, devices or a GPU.
pub const PURE_CRATES: &[&str] = &[
    "kinematics",
    "canopen",
    "onboard",
    "collision",
    "wire",
    "plant",
    "control",
    "assets",
    "optics",
    "depth",
    "video",
    "fleet",
];

/// External crates that touch devices, sockets, files in their own formats or the GPU.
pub const DEVICE_CRATES: &[&str] = &[
    "wgpu",
    "tokio",
    "serialport",
    "socketcan",
    "gpiocdev",
    "gilrs",
    "mcap",
    "foxglove",
    "mio",
    "socket2",
    "nix",
    "plotters",
    "rustdds",
    "winit",
    "tiny_http",
    "zenoh",
];

/// Where a pure crate may reach a device crate after all: (crate, device crate, the crate
/// through which it does, why). Each is checked to be still needed.
pub const PURITY_EXCEPTIONS: &[(&str, &str, &str, &str)] = &[
    // webrtc-util 0.17 and interceptor 0.17 depend on tokio (and webrtc-util on nix)
    // whatever their features (`marshal` alone is asked for); `video` calls only the RTP and
    // RTCP crates' marshalling and interceptor's transport-wide feedback recorder (plain
    // data), and its source opens no socket (checked by `io_owners`).
    (
        "video",
        "tokio",
        "interceptor",
        "the RTP crates' interceptors link it unconditionally",
    ),
    ("video", "mio", "interceptor", "tokio's"),
    ("video", "socket2", "interceptor", "tokio's"),
    (
        "video",
        "nix",
        "webrtc-util",
        "the RTP crates' utility crate links it unconditionally",
    ),
];

/// Crates that draw nothing and so must not reach the GPU or a window, even transitively.
pub const GPU_FREE: &[&str] = &[
    "record",
    "ros2",
    "metrics",
    "transport",
    "robot-sim",
    "optics",
    "video",
    "depth",
    "fleet",
    "fleet-zenoh",
];

/// The test-support crate: tests and benches may use it, nothing may link it in a build.
pub const TEST_SUPPORT: &str = "vcr-tests";

/// The crates whose own source (tests apart) opens sockets or devices, writes files or
/// starts threads; ARCHITECTURE.md lists the same. Everything else is handed its IO.
pub const IO_OWNERS: &[&str] = &[
    "transport",
    "fleet-zenoh",
    "record",
    "live",
    "ros2",
    "metrics",
    "robot-sim",
    "site-sensors",
    "site-view",
    "experiment",
    "window",
    "station",
    "vcrd",
];

/// What in a crate's source opens a socket or a device, writes a file or starts a thread.
const IO_CALLS: &[&str] = &[
    "UdpSocket::bind",
    "TcpListener::bind",
    "TcpStream::connect",
    "File::create",
    "fs::write(",
    "OpenOptions::new",
    "serialport::new",
    "thread::Builder",
    "thread::spawn",
];

/// Heavy external crates and the only workspace crates that may name them directly (normal
/// dependencies; tests may use what they need).
pub const CONFINED: &[(&str, &[&str])] = &[
    ("wgpu", &["render"]),
    ("serialport", &["transport"]),
    ("socketcan", &["transport"]),
    ("gpiocdev", &["transport"]),
    ("gilrs", &["station"]),
    ("mcap", &["record"]),
    ("foxglove", &["record", "live"]),
    ("tokio", &["live"]),
    ("rustls", &["live"]),
    ("plotters", &["experiment"]),
    ("openh264", &["video"]),
    ("openh264-sys2", &["video"]),
    ("rtp", &["video"]),
    ("rtcp", &["video"]),
    ("interceptor", &["video"]),
    ("ros2-client", &["ros2"]),
    ("winit", &["window"]),
    ("egui", &["window"]),
    ("epaint", &["render"]),
    ("egui-winit", &["window"]),
    ("anyhow", &["vcrd"]),
    ("tiny_http", &["metrics"]),
    ("prometheus-client", &["metrics"]),
    ("sd-notify", &["station"]),
    ("tracing-journald", &["vcrd"]),
    ("zenoh", &["fleet-zenoh"]),
];

/// No crate under `crates/` may hold more than this share of its lines of Rust.
pub const MAX_SHARE: f64 = 1.0 / 3.0;

#[derive(Debug, Default)]
struct Package {
    /// Workspace crate → its normal and build dependencies, by name.
    deps: Vec<String>,
}

/// The workspace crates under `crates/` with their normal and build dependencies.
fn packages(root: &Path) -> anyhow::Result<BTreeMap<String, Package>> {
    let out = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["metadata", "--format-version", "1", "--no-deps"])
        .current_dir(root)
        .output()
        .context("running cargo metadata")?;
    anyhow::ensure!(
        out.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let crates_dir = root.join("crates");
    let mut map = BTreeMap::new();
    for p in meta["packages"].as_array().into_iter().flatten() {
        let manifest = Path::new(p["manifest_path"].as_str().unwrap_or_default());
        if !manifest.starts_with(&crates_dir) {
            continue;
        }
        let name = p["name"].as_str().unwrap_or_default().to_owned();
        let deps = p["dependencies"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|d| d["kind"].is_null() || d["kind"] == "build")
            .filter_map(|d| d["name"].as_str().map(str::to_owned))
            .collect();
        map.insert(name, Package { deps });
    }
    Ok(map)
}

/// Checks the workspace graph against [`ALLOWED`] and [`CONFINED`].
pub fn graph(root: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    let packages = packages(root)?;
    let table: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    for (name, p) in &packages {
        let Some(allowed) = table.get(name.as_str()) else {
            problems.push(format!(
                "crates/{name} is not in the layering table (xtask/src/layering.rs)"
            ));
            continue;
        };
        for d in &p.deps {
            if packages.contains_key(d) && !allowed.contains(&d.as_str()) {
                problems.push(format!(
                    "{name} depends on {d}: not allowed by the layering (ARCHITECTURE.md)"
                ));
            }
            if let Some((_, owners)) = CONFINED.iter().find(|(c, _)| c == d)
                && !owners.contains(&name.as_str())
            {
                problems.push(format!(
                    "{name} depends on {d}, which only {} may use",
                    owners.join(", ")
                ));
            }
        }
    }
    Ok(())
}

/// The resolved graph on this host: each package's normal and build dependencies, by name,
/// and which packages are the workspace's.
#[derive(Debug, Default)]
pub struct Resolved {
    pub deps: BTreeMap<String, BTreeSet<String>>,
    pub workspace: BTreeSet<String>,
}

/// The whole dependency graph as cargo resolves it for this host (`cargo metadata`, dev edges
/// left out: what a build links, not what its tests do).
pub fn resolved(root: &Path) -> anyhow::Result<Resolved> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let host = Command::new(&cargo)
        .args(["-vV"])
        .output()
        .context("running cargo -vV")?;
    let host = String::from_utf8_lossy(&host.stdout)
        .lines()
        .find_map(|l| l.strip_prefix("host: ").map(str::to_owned))
        .context("cargo -vV names no host")?;
    let out = Command::new(&cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--filter-platform",
            &host,
        ])
        .current_dir(root)
        .output()
        .context("running cargo metadata")?;
    anyhow::ensure!(
        out.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let mut names = BTreeMap::new();
    for p in meta["packages"].as_array().into_iter().flatten() {
        if let (Some(id), Some(name)) = (p["id"].as_str(), p["name"].as_str()) {
            names.insert(id.to_owned(), name.to_owned());
        }
    }
    let name = |id: &serde_json::Value| names.get(id.as_str().unwrap_or_default()).cloned();
    let mut graph = Resolved::default();
    for id in meta["workspace_members"].as_array().into_iter().flatten() {
        graph.workspace.extend(name(id));
    }
    for node in meta["resolve"]["nodes"].as_array().into_iter().flatten() {
        let Some(from) = name(&node["id"]) else {
            continue;
        };
        let to = graph.deps.entry(from).or_default();
        for d in node["deps"].as_array().into_iter().flatten() {
            let linked = d["dep_kinds"]
                .as_array()
                .into_iter()
                .flatten()
                .any(|k| k["kind"].is_null() || k["kind"] == "build");
            if linked {
                to.extend(name(&d["pkg"]));
            }
        }
    }
    Ok(graph)
}

impl Resolved {
    /// Everything `krate` links, each with the chain that first reaches it (`a ← b ← krate`).
    pub fn closure(&self, krate: &str) -> BTreeMap<String, String> {
        let mut via = BTreeMap::new();
        let mut queue = std::collections::VecDeque::from([(krate.to_owned(), krate.to_owned())]);
        while let Some((at, chain)) = queue.pop_front() {
            for d in self.deps.get(&at).into_iter().flatten() {
                if !via.contains_key(d) && d != krate {
                    let path = format!("{d} ← {chain}");
                    via.insert(d.clone(), path.clone());
                    queue.push_back((d.clone(), path));
                }
            }
        }
        via
    }
}

/// Checks on the whole dependency closure: no pure crate reaches a device crate (but for the
/// named exceptions, each still needed), no drawing-free crate reaches the GPU or a window, and
/// no build links the test-support crate.
pub fn purity(root: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    let graph = resolved(root)?;
    let mut used = BTreeSet::new();
    for krate in PURE_CRATES {
        for (dep, chain) in graph.closure(krate) {
            if !DEVICE_CRATES.contains(&dep.as_str()) {
                continue;
            }
            let excused = PURITY_EXCEPTIONS
                .iter()
                .find(|(c, d, through, _)| c == krate && *d == dep && chain.contains(through));
            match excused {
                Some(e) => {
                    used.insert(*e);
                }
                None => problems.push(format!(
                    "{krate} reaches {dep} ({chain}): it must do no IO (ARCHITECTURE.md)"
                )),
            }
        }
    }
    for e in PURITY_EXCEPTIONS {
        if !used.contains(e) {
            problems.push(format!(
                "PURITY_EXCEPTIONS lets {} reach {} through {}, which it no longer does: remove the entry",
                e.0, e.1, e.2
            ));
        }
    }
    for krate in GPU_FREE {
        for (dep, chain) in graph.closure(krate) {
            if ["wgpu", "winit"].contains(&dep.as_str()) {
                problems.push(format!(
                    "{krate} reaches {dep} ({chain}): it draws nothing (ARCHITECTURE.md)"
                ));
            }
        }
    }
    for krate in &graph.workspace {
        if let Some(chain) = graph.closure(krate).get(TEST_SUPPORT) {
            problems.push(format!(
                "{krate} links the test-support crate ({chain}): make it a dev-dependency"
            ));
        }
    }
    Ok(())
}

/// Checks that only [`IO_OWNERS`] open sockets or devices, write files or start threads in
/// their own source (a file's tests, after `#[cfg(test)]`, apart).
pub fn io_owners(root: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    for (name, dir) in crate_dirs(root)? {
        if IO_OWNERS.contains(&name.as_str()) {
            continue;
        }
        for file in rust_files(&dir.join("src"))? {
            let text = std::fs::read_to_string(&file)?;
            let code = text.split("#[cfg(test)]").next().unwrap_or_default();
            if let Some(call) = IO_CALLS.iter().find(|c| code.contains(*c)) {
                problems.push(format!(
                    "{} calls {call}: only {} own IO (ARCHITECTURE.md; add the crate to IO_OWNERS and the invariant, or hand it its IO)",
                    file.display(),
                    IO_OWNERS.join(", ")
                ));
            }
        }
    }
    Ok(())
}

/// Checks that every crate that logs through `tracing` has its lines let through by the
/// daemon's default filter (`crates/vcrd/src/log.rs`), which keeps other libraries' to errors:
/// a crate moved or renamed would otherwise fall silent, its warnings with it.
pub fn logged(root: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    let filter = std::fs::read_to_string(root.join("crates/vcrd/src/log.rs"))?;
    for (name, dir) in crate_dirs(root)? {
        let target = name.replace('-', "_");
        let mut logs = false;
        for file in rust_files(&dir.join("src"))? {
            let text = std::fs::read_to_string(&file)?;
            logs |= [
                "tracing::info!",
                "tracing::warn!",
                "tracing::error!",
                "use tracing",
            ]
            .iter()
            .any(|c| text.contains(*c));
        }
        if logs && !filter.contains(&format!(".with_target(\"{target}\"")) {
            problems.push(format!(
                "crates/{name} logs through tracing, but vcrd's default filter (crates/vcrd/src/log.rs) has no target `{target}`: its warnings would not be shown"
            ));
        }
    }
    Ok(())
}

/// Checks that no module is named like a crate its crate links (`station::control` would
/// shadow `control`, and `::control::` paths follow).
pub fn module_names(root: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    let graph = resolved(root)?;
    for entry in std::fs::read_dir(root.join("crates"))? {
        let dir = entry?.path();
        let Ok(manifest) = std::fs::read_to_string(dir.join("Cargo.toml")) else {
            continue;
        };
        let Some(krate) = manifest
            .lines()
            .find_map(|l| l.strip_prefix("name = \""))
            .and_then(|l| l.strip_suffix('"'))
        else {
            continue;
        };
        let deps: BTreeSet<String> = graph
            .deps
            .get(krate)
            .into_iter()
            .flatten()
            .map(|d| d.replace('-', "_"))
            .collect();
        for file in rust_files(&dir.join("src"))? {
            let stem = file.file_stem().unwrap_or_default().to_string_lossy();
            let module = if stem == "mod" {
                file.parent()
                    .and_then(Path::file_name)
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned()
            } else {
                stem.into_owned()
            };
            if deps.contains(&module) {
                problems.push(format!(
                    "{}: module `{module}` is named like the crate {krate} uses; rename it",
                    file.display()
                ));
            }
        }
    }
    Ok(())
}

/// The crates under `crates/` (the folders with sources), by folder name.
pub fn crate_dirs(root: &Path) -> anyhow::Result<Vec<(String, std::path::PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(root.join("crates"))? {
        let dir = entry?.path();
        if dir.join("src").is_dir() {
            let name = dir.file_name().unwrap_or_default().to_string_lossy();
            out.push((name.into_owned(), dir));
        }
    }
    out.sort();
    Ok(out)
}

/// Every `.rs` file under `dir`.
fn rust_files(dir: &Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        if path.is_dir() {
            out.extend(rust_files(&path)?);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    Ok(out)
}

fn rust_lines(dir: &Path) -> anyhow::Result<usize> {
    let mut n = 0;
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        if path.is_dir() {
            if path
                .file_name()
                .is_some_and(|f| f == "tests" || f == "target")
            {
                continue;
            }
            n += rust_lines(&path)?;
        } else if path.extension().is_some_and(|e| e == "rs") {
            n += std::fs::read_to_string(&path)?.lines().count();
        }
    }
    Ok(n)
}

/// Names of the detailed plant, which the predictor's crate must never use.
const DETAILED_PLANT_NAMES: [&str; 4] = [
    "detailed_plant",
    "DetailedMachine",
    "plant::detailed",
    "DetailedPlantDescription",
];

/// Checks that `control` (the predictor) never names the detailed plant: it keeps its nominal
/// model, and is judged against a machine it does not know.
pub fn predictor_blind(root: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    let dir = root.join("crates/control/src");
    for entry in std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        if path.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let text = std::fs::read_to_string(&path)?;
        for name in DETAILED_PLANT_NAMES {
            if text.contains(name) {
                problems.push(format!(
                    "{} names `{name}`: the predictor must not know the detailed plant (ARCHITECTURE.md)",
                    path.display()
                ));
            }
        }
    }
    Ok(())
}

/// Checks that no crate holds more than [`MAX_SHARE`] of the code under `crates/`.
pub fn sizes(root: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    let mut sizes = Vec::new();
    for entry in std::fs::read_dir(root.join("crates"))? {
        let path = entry?.path();
        if path.join("Cargo.toml").is_file() {
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
            sizes.push((name.unwrap_or_default(), rust_lines(&path)?));
        }
    }
    let total: usize = sizes.iter().map(|(_, n)| n).sum();
    for (name, n) in &sizes {
        if total > 0 && *n as f64 > MAX_SHARE * total as f64 {
            problems.push(format!(
                "crates/{name} holds {n} of {total} lines: more than a third; split it by job"
            ));
        }
    }
    Ok(())
}
