//! `cargo xtask stress [--runs N] [TEST_BINARY...]`: runs the test binaries that start
//! processes or wait on the clock N times each while both cores are kept busy, and reports
//! the failures of each test. A suite that passes here passes on a loaded CI machine.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context as _, bail};

/// The integration tests that start daemons, simulated robots or sockets, by package.
const DEFAULT_BINARIES: &[(&str, &str)] = &[
    ("vcrd", "cli"),
    ("vcrd", "live"),
    ("vcrd", "recording"),
    ("vcrd", "robot_sim"),
    ("vcrd", "experiment"),
    ("vcrd", "canopen"),
    ("vcrd", "onboard"),
    ("robot-sim", "chain_process"),
    ("transport", "transports"),
];

struct Options {
    runs: usize,
    binaries: Vec<String>,
}

fn parse(args: &[String]) -> anyhow::Result<Options> {
    let mut runs = 20;
    let mut binaries = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--runs" => {
                runs = it
                    .next()
                    .context("--runs takes a number")?
                    .parse()
                    .context("--runs takes a whole number")?;
            }
            s if s.starts_with("--") => bail!("unknown option {s}"),
            s => binaries.push(s.to_owned()),
        }
    }
    if binaries.is_empty() {
        binaries = DEFAULT_BINARIES
            .iter()
            .map(|(_, b)| (*b).to_owned())
            .collect();
    }
    Ok(Options { runs, binaries })
}

/// Builds the test binaries and returns each one's executable.
fn build(root: &Path, wanted: &[String]) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut args = vec![
        "test".to_owned(),
        "--no-run".into(),
        "--message-format=json".into(),
    ];
    for (package, binary) in DEFAULT_BINARIES {
        if wanted.iter().any(|w| w == binary) {
            args.extend([
                "-p".into(),
                (*package).into(),
                "--test".into(),
                (*binary).into(),
            ]);
        }
    }
    let out = Command::new(cargo)
        .args(&args)
        .current_dir(root)
        .output()
        .context("building the tests")?;
    if !out.status.success() {
        bail!(
            "building the tests failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let mut found = Vec::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        let name = v["target"]["name"].as_str().unwrap_or_default();
        // Integration tests only: a crate's own unit tests can share a binary's name (the
        // `window` crate's and `vcrd`'s `tests/window.rs`).
        if v["reason"] == "compiler-artifact"
            && v["profile"]["test"] == true
            && v["target"]["kind"] == serde_json::json!(["test"])
            && wanted.iter().any(|w| w == name)
            && let Some(exe) = v["executable"].as_str()
        {
            found.push((name.to_owned(), PathBuf::from(exe)));
        }
    }
    for w in wanted {
        if !found.iter().any(|(n, _)| n == w) {
            bail!("no test binary named {w} (known: {DEFAULT_BINARIES:?})");
        }
    }
    Ok(found)
}

/// Keeps every core busy until dropped.
struct Load {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Load {
    fn start() -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let threads = (0..cores)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                })
            })
            .collect();
        Self { stop, threads }
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// The tests a run reported as failed (or the whole binary, when it failed without saying).
fn failures(stdout: &str, ok: bool) -> Vec<String> {
    let mut failed: Vec<String> = stdout
        .lines()
        .filter_map(|l| l.strip_prefix("test ")?.strip_suffix(" ... FAILED"))
        .map(str::to_owned)
        .collect();
    if failed.is_empty() && !ok {
        failed.push("(the binary failed outside a test)".into());
    }
    failed
}

pub fn stress(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let o = parse(args)?;
    let binaries = build(root, &o.binaries)?;
    let _load = Load::start();
    eprintln!(
        "stress: {} binaries × {} runs with every core kept busy",
        binaries.len(),
        o.runs
    );
    let mut report: BTreeMap<String, (usize, BTreeMap<String, usize>)> = BTreeMap::new();
    for run in 1..=o.runs {
        for (name, exe) in &binaries {
            let out = Command::new(exe)
                .current_dir(root.join(if name == "transports" {
                    "crates/transport"
                } else {
                    "crates/vcrd"
                }))
                .output()
                .with_context(|| format!("running {}", exe.display()))?;
            let stdout = String::from_utf8_lossy(&out.stdout);
            let failed = failures(&stdout, out.status.success());
            let entry = report.entry(name.clone()).or_default();
            entry.0 += 1;
            for f in &failed {
                *entry.1.entry(f.clone()).or_default() += 1;
            }
            eprintln!(
                "stress: run {run}/{}: {name}: {}",
                o.runs,
                if failed.is_empty() {
                    "ok".to_owned()
                } else {
                    format!("FAILED {failed:?}")
                }
            );
            if !failed.is_empty() {
                eprintln!(
                    "{}",
                    String::from_utf8_lossy(&out.stderr)
                        .lines()
                        .rev()
                        .take(30)
                        .collect::<Vec<_>>()
                        .into_iter()
                        .rev()
                        .collect::<Vec<_>>()
                        .join("\n")
                );
            }
        }
    }
    let mut total = 0;
    let mut table = String::from("| test binary | runs | failures |\n| --- | --- | --- |\n");
    for (name, (runs, failed)) in &report {
        let n: usize = failed.values().sum();
        total += n;
        let detail = if failed.is_empty() {
            "0".to_owned()
        } else {
            failed
                .iter()
                .map(|(t, k)| format!("{t}: {k}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        table.push_str(&format!("| {name} | {runs} | {detail} |\n"));
    }
    use std::io::Write as _;
    let _ = std::io::stdout().lock().write_all(table.as_bytes());
    if total > 0 {
        bail!("{total} failure(s) under load");
    }
    Ok(())
}
