//! `cargo xtask`: project automation in plain Rust.
//!
//! - `urdf`: regenerate `assets/robot.urdf` from `assets/robot.toml`.
//! - `meshes`: regenerate the part meshes `assets/meshes/*.stl` from `assets/robot.toml`.
//! - `bless`: regenerate the renderer's golden images `tests/golden/*.png`.
//! - `experiment`: run the paper's section IV end to end (`assets/scenarios/paper_iv.toml`,
//!   predictor on and off) and write `target/experiment/report.md`, its figures and
//!   `summary.json`; `--docs` also copies the figures to `docs/experiment/` for the README.
//!   `--sweep` runs the sweep over delay instead (the human operator model, 0 to 2000 ms,
//!   both displays, nominal and detailed plants, 20 seeds, and the sensitivity runs, all in
//!   lockstep on a virtual clock: minutes) and writes `sweep.md`, its plot, the runs' cycle
//!   logs and the `sweep` rows and conclusions of `summary.json`. `--bus` runs it through the machine's
//!   whole chain (the onboard controller, its CANopen bus, the nodes, the plant) into
//!   `target/experiment-bus`.
//! - `stress [--runs N] [TEST_BINARY...]`: run the process-spawning test binaries N times
//!   with every core kept busy, and report the failures of each test.
//! - `bench-report`: run every criterion group briefly and the daemon's CPU measurement, and
//!   write `docs/benchmarks.md`.
//! - `deb`: the Debian package (cargo-deb) with the unit, user, udev rules and configuration,
//!   checked by lintian.
//! - `display-load [--secs S] [--hogs N]`: the window's frame rate and the loop's lateness
//!   under Xvfb, alone and beside N busy programs, with and without the priorities' grant.
//! - `link-report [--secs S]`: the simulated machine over a radio uplink cut from 4 to
//!   1 Mbit/s and back, with rate control and without, and random against bursty loss: the
//!   table for `docs/link.md` and its figure `docs/link.svg`.
//! - `video-report [--secs S]`: the cameras under random and bursty loss through a 4 Mbit/s
//!   radio, with their repairs and without: the table for `docs/video.md`.
//! - `firmware`: build the crates a microcontroller's firmware links (`canopen`) `no_std` for
//!   `thumbv7em-none-eabihf`, so that nothing in them reaches for `std`.
//! - `architecture`: write ARCHITECTURE.md's crate picture from `cargo metadata`.
//! - `tidy`: check the layering (which crates may depend on what, and what each may reach in
//!   its whole dependency closure), which crates own IO, that no module is named like a crate
//!   it uses, that ARCHITECTURE.md's picture is current and its code map names every module,
//!   that every source file says what it is for, that no crate's files import each other round
//!   a circle, and that no function (in `crates/` and `xtask`) is longer than 100 lines but
//!   those `shape::LONG_FUNCTIONS` names.

mod architecture;
mod bench_report;
mod deb;
mod display_load;
mod fleet_load;
mod fuzz;
mod layering;
mod link_plot;
mod link_report;
mod shape;
mod soak;
mod stress;
mod video_report;

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context as _, bail};

/// Builds the daemon in release and gives its path.
/// The value after `name` in a task's arguments (`--secs 20`), where given.
fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn release_vcrd(root: &Path) -> anyhow::Result<PathBuf> {
    let status = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["build", "--release", "-p", "vcrd"])
        .current_dir(root)
        .status()?;
    if !status.success() {
        bail!("building vcrd failed");
    }
    Ok(root.join("target/release/vcrd"))
}

fn main() -> anyhow::Result<()> {
    let task = std::env::args().nth(1).unwrap_or_default();
    let root = project_root();
    match task.as_str() {
        "urdf" => urdf(&root),
        "meshes" => meshes(&root),
        "bless" => bless(&root),
        "tidy" => tidy(&root),
        "architecture" => architecture::write(&root),
        "experiment" => {
            let has = |flag: &str| std::env::args().skip(2).any(|a| a == flag);
            let bus = (has("--bus"), has("--inclinometers"));
            experiment(&root, has("--docs"), has("--sweep"), bus)
        }
        "bench-report" => bench_report::bench_report(&root),
        "deb" => deb::deb(&root),
        "display-load" => {
            display_load::display_load(&root, &std::env::args().skip(2).collect::<Vec<_>>())
        }
        "stress" => stress::stress(&root, &std::env::args().skip(2).collect::<Vec<_>>()),
        "soak" => soak::soak(&root, &std::env::args().skip(2).collect::<Vec<_>>()),
        "video-report" => {
            video_report::video_report(&root, &std::env::args().skip(2).collect::<Vec<_>>())
        }
        "link-report" => {
            link_report::link_report(&root, &std::env::args().skip(2).collect::<Vec<_>>())
        }
        "fuzz" => fuzz::fuzz(&root, &std::env::args().skip(2).collect::<Vec<_>>()),
        "firmware" => firmware(&root),
        "fleet-load" => {
            fleet_load::fleet_load(&root, &std::env::args().skip(2).collect::<Vec<_>>())
        }
        "fleet-station" => {
            fleet_load::station_process(&std::env::args().skip(2).collect::<Vec<_>>())
        }
        _ => bail!(
            "usage: cargo xtask <urdf|meshes|bless|architecture|experiment [--sweep] [--docs] [--bus [--inclinometers]]|tidy|stress [--runs N] [TEST_BINARY...]|bench-report|deb|display-load [--secs S] [--hogs N]|soak [--minutes N]|link-report [--secs S]|video-report [--secs S]|fuzz [--secs N] [--dev] [TARGET...]|firmware|fleet-load [--secs S] [--kills N] [--races N]>"
        ),
    }
}

/// The embedded target the firmware crates are checked against (a Cortex-M4F or M7).
const FIRMWARE_TARGET: &str = "thumbv7em-none-eabihf";

/// The crates a microcontroller links, built without their default features for a target that
/// has no `std`.
const FIRMWARE_CRATES: &[&str] = &["canopen", "wire"];

fn firmware(root: &Path) -> anyhow::Result<()> {
    let installed = Command::new("rustup")
        .args(["target", "list", "--installed"])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).contains(FIRMWARE_TARGET))
        .unwrap_or(false);
    if !installed {
        bail!("the {FIRMWARE_TARGET} target is missing: rustup target add {FIRMWARE_TARGET}");
    }
    for krate in FIRMWARE_CRATES {
        let status = Command::new(env!("CARGO"))
            .args([
                "build",
                "--locked",
                "--no-default-features",
                "-p",
                krate,
                "--target",
                FIRMWARE_TARGET,
            ])
            .current_dir(root)
            .status()
            .context("running cargo build")?;
        if !status.success() {
            bail!("{krate} does not build for {FIRMWARE_TARGET} (no_std)");
        }
        eprintln!("firmware: {krate} builds for {FIRMWARE_TARGET}");
    }
    Ok(())
}

fn project_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

fn urdf(root: &Path) -> anyhow::Result<()> {
    let robot = kinematics::Robot::builtin()?;
    let text = kinematics::urdf::robot_urdf_string(&robot)?;
    let path = root.join("assets/robot.urdf");
    std::fs::write(&path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

fn meshes(root: &Path) -> anyhow::Result<()> {
    let robot = kinematics::Robot::builtin()?;
    let dir = root.join("assets/meshes");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    for part in collision::parts::generate(robot.description()) {
        part.mesh.check_closed(part.name)?;
        let path = dir.join(format!("{}.stl", part.name));
        std::fs::write(&path, part.mesh.to_stl())
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!(
            "wrote {} ({} triangles)",
            path.display(),
            part.mesh.triangles.len()
        );
    }
    Ok(())
}

fn bless(root: &Path) -> anyhow::Result<()> {
    let status = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["test", "-p", "vcr-tests", "--test", "golden"])
        .env("VCR_BLESS", "1")
        .current_dir(root)
        .status()
        .context("running the golden-image tests")?;
    if !status.success() {
        bail!("blessing the golden images failed");
    }
    eprintln!("golden images regenerated in tests/golden/: review them before committing");
    Ok(())
}

fn experiment(
    root: &Path,
    docs: bool,
    sweep: bool,
    (bus, inclinometers): (bool, bool),
) -> anyhow::Result<()> {
    if bus && (docs || sweep) {
        bail!("--bus runs the experiment alone, into target/experiment-bus");
    }
    let out = root.join(if bus {
        "target/experiment-bus"
    } else {
        "target/experiment"
    });
    let status = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args([
            "run",
            "--release",
            "-p",
            "vcrd",
            "--",
            "experiment",
            "--scenario",
            "assets/scenarios/paper_iv.toml",
            "--out",
        ])
        .arg(&out)
        .args(sweep.then_some("--sweep"))
        .args(bus.then_some("--bus"))
        .args((bus && inclinometers).then_some("--inclinometers"))
        .current_dir(root)
        .stdout(std::process::Stdio::null())
        .status()
        .context("running the experiment")?;
    if !status.success() {
        bail!("the experiment did not run");
    }
    if docs {
        let dir = root.join("docs/experiment");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for entry in std::fs::read_dir(&out)? {
            let path = entry?.path();
            // A sweep copies only its own report; its rows join the summary already there.
            let ours = !sweep
                || path
                    .file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("sweep"));
            // Every run's cycle log stays in target/: megabytes, and reproducible.
            let log = path.file_name().is_some_and(|n| n == "sweep_cycles.json");
            let keep = ours
                && !log
                && path
                    .extension()
                    .is_some_and(|e| e == "png" || e == "md" || e == "json");
            if let (true, Some(name)) = (keep, path.file_name()) {
                std::fs::copy(&path, dir.join(name))
                    .with_context(|| format!("copying {}", path.display()))?;
            }
        }
        if sweep {
            merge_sweep(&out.join("summary.json"), &dir.join("summary.json"))?;
        }
        eprintln!("copied the report and its figures to {}", dir.display());
    }
    let report = if sweep { "sweep.md" } else { "report.md" };
    eprintln!("report: {}", out.join(report).display());
    Ok(())
}

/// Puts the sweep's rows from `from` into the summary at `to`, keeping the rest of it.
fn merge_sweep(from: &Path, to: &Path) -> anyhow::Result<()> {
    let read = |p: &Path| -> anyhow::Result<serde_json::Value> {
        Ok(serde_json::from_str(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        )?)
    };
    let new = read(from)?;
    let mut old = read(to).unwrap_or_else(|_| serde_json::json!({}));
    if let Some(o) = old.as_object_mut() {
        o.remove("sweep_plant");
    }
    for key in ["sweep", "sweep_conclusions", "sweep_wall_s"] {
        old[key] = new[key].clone();
    }
    std::fs::write(to, serde_json::to_string_pretty(&old)?)
        .with_context(|| format!("writing {}", to.display()))
}

fn tidy(root: &Path) -> anyhow::Result<()> {
    let mut problems = Vec::new();
    layering::graph(root, &mut problems)?;
    layering::purity(root, &mut problems)?;
    layering::io_owners(root, &mut problems)?;
    layering::module_names(root, &mut problems)?;
    layering::logged(root, &mut problems)?;
    architecture::check(root, &mut problems)?;
    layering::sizes(root, &mut problems)?;
    layering::predictor_blind(root, &mut problems)?;
    shape::check(root, &mut problems)?;
    module_docs(&root.join("crates"), &mut problems)?;
    if problems.is_empty() {
        eprintln!("tidy: ok");
        Ok(())
    } else {
        for p in &problems {
            eprintln!("tidy: {p}");
        }
        bail!("{} tidy problem(s)", problems.len())
    }
}

fn module_docs(dir: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        if path.is_dir() {
            if path.file_name().is_some_and(|n| n == "target") {
                continue;
            }
            module_docs(&path, problems)?;
        } else if path.extension().is_some_and(|e| e == "rs") {
            let text = std::fs::read_to_string(&path)?;
            let first = text
                .lines()
                .find(|l| !l.trim().is_empty())
                .unwrap_or_default();
            if !first.starts_with("//!") {
                problems.push(format!(
                    "{} does not start with a `//!` line",
                    path.display()
                ));
            }
        }
    }
    Ok(())
}
