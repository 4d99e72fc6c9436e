//! `cargo xtask bench-report`: every criterion group run briefly in one go, and the daemon's
//! CPU cost measured with both wait modes side by side, written to `docs/benchmarks.md` as one
//! table per part with the machine it ran on, so that a user can compare theirs.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

use anyhow::{Context as _, bail};

/// Each benchmark's reference: ratios are quoted against it, from the same run.
const REFERENCES: &[(&str, &str)] = &[
    ("fk/", "fk/matrix_product"),
    ("cylinder/", "fk/matrix_product"),
    ("ik/", "fk/matrix_product"),
    ("jacobian/", "fk/matrix_product"),
    ("collision/", "collision/gripper_brick"),
    ("render/", "render/frame_1280x720_msaa4"),
    ("daemon/", "daemon/tick"),
];

struct Measured {
    /// Mean time per iteration, ns.
    ns: f64,
    /// Elements per iteration (a batch), when the bench says.
    elements: Option<f64>,
}

fn cargo() -> String {
    std::env::var("CARGO").unwrap_or_else(|_| "cargo".into())
}

fn run_benches(root: &Path) -> anyhow::Result<()> {
    let status = Command::new(cargo())
        .args([
            "bench",
            "-p",
            "vcr-benches",
            "--benches",
            "--",
            "--warm-up-time",
            "1",
            "--measurement-time",
            "3",
            "--noplot",
        ])
        .current_dir(root)
        .status()
        .context("running the benchmarks")?;
    if !status.success() {
        bail!("the benchmarks failed");
    }
    Ok(())
}

/// `fk/closed_form` against `fk/matrix_product`, measured `rounds` times one after the other:
/// on a shared machine the two can land in different moments of the host's load, so one pair
/// gives one ratio among many. Returns each round's ratio.
fn closed_form_ratios(root: &Path, rounds: usize) -> anyhow::Result<Vec<f64>> {
    let mut ratios = Vec::new();
    for _ in 0..rounds {
        let since = std::time::SystemTime::now();
        let status = Command::new(cargo())
            .args([
                "bench",
                "-p",
                "vcr-benches",
                "--bench",
                "kinematics",
                "--",
                "^fk/(matrix_product|closed_form)$",
                "--warm-up-time",
                "1",
                "--measurement-time",
                "2",
                "--noplot",
            ])
            .current_dir(root)
            .stdout(std::process::Stdio::null())
            .status()?;
        if !status.success() {
            bail!("the fk benchmarks failed");
        }
        let m = collect(&root.join("target/criterion"), since)?;
        if let (Some(c), Some(p)) = (m.get("fk/closed_form"), m.get("fk/matrix_product")) {
            ratios.push(c.ns / p.ns);
        }
    }
    Ok(ratios)
}

/// Every benchmark criterion wrote since `since`, by its full id.
fn collect(dir: &Path, since: std::time::SystemTime) -> anyhow::Result<BTreeMap<String, Measured>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if !(p.ends_with("new/benchmark.json")) {
                continue;
            }
            let fresh = std::fs::metadata(&p)
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= since);
            if !fresh {
                continue;
            }
            let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p)?)?;
            let estimates: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(
                p.with_file_name("estimates.json"),
            )?)?;
            let Some(id) = meta["full_id"].as_str() else {
                continue;
            };
            let ns = estimates["mean"]["point_estimate"]
                .as_f64()
                .unwrap_or(f64::NAN);
            let elements = meta["throughput"]["Elements"].as_f64();
            out.insert(id.to_owned(), Measured { ns, elements });
        }
    }
    Ok(out)
}

fn time(ns: f64) -> String {
    if ns >= 1e6 {
        format!("{:.2} ms", ns * 1e-6)
    } else if ns >= 1e3 {
        format!("{:.2} µs", ns * 1e-3)
    } else {
        format!("{ns:.1} ns")
    }
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpu
        .lines()
        .find_map(|l| l.strip_prefix("model name"))
        .map(|l| l.trim_start_matches([' ', '\t', ':']).to_owned())
        .unwrap_or_else(|| "unknown".into());
    let flags = cpu
        .lines()
        .find(|l| l.starts_with("flags"))
        .unwrap_or_default();
    let simd: Vec<&str> = ["sse2", "avx2", "fma", "avx512f"]
        .into_iter()
        .filter(|f| flags.split_whitespace().any(|x| x == *f))
        .collect();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let rustc = Command::new("rustc")
        .arg("--version")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .unwrap_or_default();
    format!(
        "- CPU: {model}, {cores} cores available; SIMD: {}\n- batch FK path picked at run time: `{}`\n- {rustc}, release profile, no `-C target-cpu`\n",
        simd.join(", "),
        kinematics::closed_form::SimdPath::detected().name()
    )
}

fn bench_table(m: &BTreeMap<String, Measured>) -> String {
    let mut o = String::from(
        "| benchmark | time | per element | ratio to reference | reference |\n| --- | --- | --- | --- | --- |\n",
    );
    for (id, v) in m {
        let per = v.elements.map(|n| v.ns / n);
        let reference = REFERENCES
            .iter()
            .find(|(prefix, _)| id.starts_with(prefix))
            .map(|(_, r)| *r);
        let ratio = reference
            .and_then(|r| m.get(r))
            .map(|r| per.unwrap_or(v.ns) / r.ns);
        let _ = writeln!(
            o,
            "| `{id}` | {} | {} | {} | {} |",
            time(v.ns),
            per.map_or("—".into(), time),
            ratio.map_or("—".into(), |r| format!("{r:.2}×")),
            reference.map_or("—".into(), |r| format!("`{r}`")),
        );
    }
    o
}

/// How one of the report's daemon runs waits for its ticks.
#[derive(Clone, Copy)]
struct Waiting {
    wait: &'static str,
    margin_us: u32,
    /// SCHED_FIFO at priority 50, where permitted.
    fifo: bool,
    cpu_idle: &'static str,
}

impl Waiting {
    const fn new(wait: &'static str, margin_us: u32) -> Self {
        Self {
            wait,
            margin_us,
            fifo: false,
            cpu_idle: "shallow_control_cpu",
        }
    }

    const fn idle(self, cpu_idle: &'static str) -> Self {
        Self { cpu_idle, ..self }
    }

    fn label(self, fifo_refused: bool) -> String {
        let mut l = if self.wait == "sleep" {
            format!("`sleep`, margin {} µs", self.margin_us)
        } else {
            format!("`{}`", self.wait)
        };
        if self.wait == "sleep" {
            l.push_str(&format!(", `cpu_idle = \"{}\"`", self.cpu_idle));
        }
        match (self.fifo, fifo_refused) {
            (false, _) => l,
            (true, false) => format!("{l}, SCHED_FIFO 50"),
            (true, true) => format!("{l} (SCHED_FIFO refused)"),
        }
    }
}

/// One `vcrd run --sim` waiting so: its summary, and whether FIFO was refused.
fn daemon_run(root: &Path, w: Waiting, seconds: u32) -> anyhow::Result<(serde_json::Value, bool)> {
    let config = std::env::temp_dir().join(format!(
        "vcr-bench-{}-{}-{}.toml",
        w.wait, w.margin_us, w.cpu_idle
    ));
    std::fs::write(
        &config,
        format!(
            "[control]\nwait = \"{}\"\nspin_margin_us = {}\ncpu_idle = \"{}\"\n",
            w.wait, w.margin_us, w.cpu_idle
        ),
    )?;
    let fifo = w.fifo;
    let mut cmd = Command::new(root.join("target/release/vcrd"));
    cmd.args(["run", "--sim", "--no-live", "--no-record", "--duration"])
        .arg(seconds.to_string())
        .arg("--config")
        .arg(&config);
    // The daemon asks for SCHED_FIFO by default: the rows at normal priority say so.
    cmd.args(["--rt-priority", if fifo { "50" } else { "0" }]);
    let out = cmd.output().context("running the daemon")?;
    if !out.status.success() {
        bail!("vcrd run failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let refused = String::from_utf8_lossy(&out.stderr).contains("control.rt_priority");
    Ok((serde_json::from_slice(&out.stdout)?, refused))
}

fn cpu_table(root: &Path, seconds: u32, rounds: usize) -> anyhow::Result<String> {
    crate::release_vcrd(root)?;
    let mut o = String::from(
        "| run | waiting | granted | tick lateness p50 / p99 / max (µs) | vcr-control | vcr-link | vcr-input | main | daemon total | vcr-sim (the simulated robot) |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    // Each configuration's p99 and daemon CPU over the rounds, for the medians.
    let mut by_label: Vec<(String, Vec<f64>, Vec<f64>)> = Vec::new();
    // Alternating, so that a change in the machine's load shows in all.
    for round in 1..=rounds {
        // The old loop; the default (margin 50 µs, the control thread's CPU held shallow)
        // with and without FIFO; the margins either side of it; then the default margin with
        // the CPUs idling as the system has them (what a daemon without the permission gets)
        // and with every CPU held shallow.
        for w in [
            Waiting::new("spin", 50).idle("system"),
            Waiting::new("sleep", 50),
            Waiting {
                fifo: true,
                ..Waiting::new("sleep", 50)
            },
            Waiting::new("sleep", 0),
            Waiting::new("sleep", 100),
            Waiting::new("sleep", 50).idle("system"),
            Waiting::new("sleep", 50).idle("shallow"),
        ] {
            let (v, refused) = daemon_run(root, w, seconds)?;
            let label = w.label(refused);
            let cpu = |t: &str| v["cpu_percent"][t].as_f64().unwrap_or(0.0);
            let late = |k: usize| v["tick_lateness_us"][k].as_f64().unwrap_or(f64::NAN);
            let total = cpu("vcr-control") + cpu("vcr-link") + cpu("vcr-input") + cpu("vcrd");
            let _ = writeln!(
                o,
                "| {round} | {label} | `{}` | {:.0} / {:.0} / {:.0} | {:.1} % | {:.1} % | {:.1} % | {:.1} % | **{total:.1} %** | {:.1} % |",
                v["cpu_idle"].as_str().unwrap_or("?"),
                late(0),
                late(1),
                late(2),
                cpu("vcr-control"),
                cpu("vcr-link"),
                cpu("vcr-input"),
                cpu("vcrd"),
                cpu("vcr-sim"),
            );
            match by_label.iter_mut().find(|(l, _, _)| *l == label) {
                Some((_, p99, cpu)) => {
                    p99.push(late(1));
                    cpu.push(total);
                }
                None => by_label.push((label, vec![late(1)], vec![total])),
            }
        }
    }
    o.push_str(&format!(
        "\nMedians over the {rounds} rounds:\n\n| waiting | tick lateness p99 (µs) | daemon total |\n| --- | --- | --- |\n"
    ));
    for (label, p99, cpu) in by_label {
        let (p99, cpu) = (crate::soak::median(p99), crate::soak::median(cpu));
        let _ = writeln!(o, "| {label} | {p99:.0} | {cpu:.1} % |");
    }
    Ok(o)
}

pub fn bench_report(root: &Path) -> anyhow::Result<()> {
    let since = std::time::SystemTime::now();
    run_benches(root)?;
    let measured = collect(&root.join("target/criterion"), since)?;
    if measured.is_empty() {
        bail!("no benchmark results under target/criterion");
    }
    let mut ratios = closed_form_ratios(root, 7)?;
    ratios.sort_by(f64::total_cmp);
    let cpu = cpu_table(root, 20, 3)?;
    let mut doc = String::from(
        "# Benchmarks\n\nOne run of `cargo xtask bench-report` on the machine below: every criterion group \
         (`cargo bench -p vcr-benches`, 1 s warm-up and 3 s measurement each), then the daemon's CPU \
         cost. Ratios are against the reference named in the same row, from the same run; compare \
         ratios, not times, between machines.\n\n## Machine\n\n",
    );
    doc.push_str(&machine());
    doc.push_str("\n## Criterion benchmarks\n\n");
    doc.push_str(&bench_table(&measured));
    doc.push_str(
        "\n`fk/batch_1024/*` runs the path the CPU supports best; `fk/batch_1024_on/*` runs each path \
         this CPU has, so their ratios show what runtime dispatch buys. Per-element times divide a \
         batch by its 1024 poses.\n\n",
    );
    if let (Some(lo), Some(hi)) = (ratios.first(), ratios.last()) {
        let _ = write!(
            doc,
            "`fk/closed_form` against `fk/matrix_product` once more, in {} rounds of the pair one \
             after the other (the host's load moves between two benchmarks of one run): median \
             **{:.2}×**, from {lo:.2}× to {hi:.2}×.\n\n",
            ratios.len(),
            ratios[ratios.len() / 2],
        );
    }
    doc.push_str(
        "## The daemon's CPU at 500 Hz\n\n\
         `vcrd run --sim --no-live --no-record --duration 20` (release), UDP link, no window: the old \
         loop (`wait = \"spin\"`); the default (`wait = \"sleep\"`, `spin_margin_us` 50, \
         `cpu_idle = \"shallow_control_cpu\"`: a PM QoS request that keeps the control thread's \
         CPU polling rather than halting when idle, so that the loop's sleep ends on time), once \
         more under SCHED_FIFO (`--rt-priority 50`); `spin_margin_us` (how long before each \
         deadline the sleeping loop wakes and spins) at 0 and 100 µs; then the default margin \
         with `cpu_idle = \"system\"` (what a daemon without the permission gets) and with \
         `\"shallow\"` (every CPU polling). \"granted\" is the idle setting the run's summary \
         says it got. CPU is each thread's share of one core from `/proc/self/task` (the run \
         summary's `cpu_percent`). `vcr-sim` is the built-in simulated robot, which runs beside \
         the daemon on its own thread.\n\n",
    );
    doc.push_str(&cpu);
    let path = root.join("docs/benchmarks.md");
    std::fs::write(&path, doc).with_context(|| format!("writing {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    Ok(())
}
