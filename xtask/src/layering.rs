//! The layering rules `cargo xtask tidy` enforces: which workspace crates each crate may use,
//! which crates must stay free of IO, where the heavy external crates may appear, and how
//! large one crate may grow. ARCHITECTURE.md states the same rules in words.

use std::collections::BTreeMap;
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
    ("transport", &["wire"]),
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
    // The site's cameras simulated: the ground truth rendered, encoded and sent as RTP.
    (
        "camera-sim",
        &[
            "kinematics",
            "collision",
            "wire",
            "render",
            "optics",
            "video",
            "depth",
            "assets",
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
            "robot-sim",
            "live",
            "ros2",
            "window",
            "metrics",
            "optics",
            "depth",
        ],
    ),
    // The operator station's runtime: its threads and their wiring. Everything that decides
    // is in the crates below it.
    (
        "station",
        &[
            "config",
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
            "camera-sim",
        ],
    ),
    // Arguments, the configuration's flags and the subcommands' dispatch.
    (
        "vcrd",
        &[
            "station",
            "config",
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
            "camera-sim",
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
    "plotters",
    "rustdds",
    "winit",
    "tiny_http",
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
    ("rtp", &["video"]),
    ("rtcp", &["video"]),
    ("ros2-client", &["ros2"]),
    ("winit", &["window"]),
    ("egui", &["window"]),
    ("egui-winit", &["window"]),
    ("anyhow", &["vcrd"]),
    ("tiny_http", &["metrics"]),
    ("prometheus-client", &["metrics"]),
    ("sd-notify", &["station"]),
    ("tracing-journald", &["vcrd"]),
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

/// Checks that no pure crate reaches an IO-facing crate, even transitively.
pub fn purity(root: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    for krate in PURE_CRATES {
        let out = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
            .args([
                "tree",
                "-p",
                krate,
                "--edges",
                "normal,build",
                "--prefix",
                "none",
                "--format",
                "{p}",
            ])
            .current_dir(root)
            .output()
            .context("running cargo tree")?;
        if !out.status.success() {
            problems.push(format!("{krate}: cargo tree failed"));
            continue;
        }
        let text = String::from_utf8_lossy(&out.stdout);
        for line in text.lines() {
            let name = line.split_whitespace().next().unwrap_or_default();
            if DEVICE_CRATES.contains(&name) {
                problems.push(format!(
                    "{krate} depends on {name}: it must do no IO (ARCHITECTURE.md)"
                ));
            }
        }
    }
    Ok(())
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
