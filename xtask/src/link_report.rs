//! `cargo xtask link-report [--secs S]`: the README's first command (without the window) over
//! a radio uplink of 4 Mbit/s cut to 1 Mbit/s at 10 s and back at 25 s, once with rate control
//! and once without; then random loss against Gilbert–Elliott loss at the same 2 % through a
//! 4 Mbit/s radio. Prints the table for `docs/link.md` and draws `docs/link.svg`: the rate and
//! the estimate, the radio's queue, the telemetry's delay and the pictures shown over time.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{Context as _, bail};
use serde_json::Value;

use crate::link_plot::{estimate, timeline};

use crate::arg;

/// The uplink's schedule: 4 Mbit/s, 1 from 10 s, 4 again from 25 s; a 500 ms queue.
const CUT: &str = r#"
[sim.radio.from_machine]
kbit_s = 4000.0
queue_ms = 500.0
changes = [{ at_s = 10.0, kbit_s = 1000.0 }, { at_s = 25.0, kbit_s = 4000.0 }]
[sim.radio.to_machine]
kbit_s = 4000.0
queue_ms = 500.0
"#;

/// A steady 4 Mbit/s radio.
pub(crate) const STEADY: &str = r#"
[sim.radio.from_machine]
kbit_s = 4000.0
queue_ms = 500.0
[sim.radio.to_machine]
kbit_s = 4000.0
queue_ms = 500.0
"#;

/// One run of `secs` with `config`, headless: its summary (kept in `dir` beside the
/// configuration).
pub(crate) fn run(
    vcrd: &Path,
    dir: &Path,
    name: &str,
    config: &str,
    secs: f64,
) -> anyhow::Result<Value> {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, config)?;
    eprintln!("{name} ({secs} s)");
    let out = Command::new(vcrd)
        .args(["run", "--sim", "--no-window", "--no-live", "--no-record"])
        .arg("--duration")
        .arg(secs.to_string())
        .arg("--config")
        .arg(&path)
        .stderr(Stdio::null())
        .output()
        .context("running vcrd")?;
    if !out.status.success() {
        bail!("vcrd failed on {name}");
    }
    std::fs::write(dir.join(format!("{name}.json")), &out.stdout)?;
    Ok(serde_json::from_slice(&out.stdout)?)
}

/// The `q` quantile of the values in `[from_s, to_s)`, and their max.
fn within(series: &[(f64, f64)], from_s: f64, to_s: f64, q: f64) -> (f64, f64) {
    let mut v: Vec<f64> = series
        .iter()
        .filter(|(t, _)| (from_s..to_s).contains(t))
        .map(|(_, x)| *x)
        .collect();
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    (v[k], v[v.len() - 1])
}

/// Each camera's freezes: "site 3 (longest 1.2 s)".
fn freezes(s: &Value) -> String {
    s["video"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|c| {
                    format!(
                        "{} {} (longest {:.1} s)",
                        c["name"].as_str().unwrap_or("?"),
                        c["freezes"]["count"].as_u64().unwrap_or(0),
                        c["freezes"]["longest_s"].as_f64().unwrap_or(0.0)
                    )
                })
                .collect::<Vec<_>>()
                .join(", ")
        })
        .unwrap_or_default()
}

/// A rate in the table; a dash where the run has none (no rate control).
fn kbit_s(x: f64) -> String {
    if x.is_nan() {
        "—".into()
    } else {
        format!("{x:.0}")
    }
}

/// The cut's table row of one run.
fn cut_row(name: &str, s: &Value) -> String {
    let queue = timeline(s, "queue_ms");
    let telemetry = timeline(s, "telemetry_delay_ms");
    let (q90, q_max) = within(&queue, 12.0, 25.0, 0.9);
    let (t_before, _) = within(&telemetry, 2.0, 10.0, 0.99);
    let (t_cut, t_max) = within(&telemetry, 10.0, 25.0, 0.99);
    let (t_settled, _) = within(&telemetry, 12.0, 25.0, 0.99);
    let est = estimate(s);
    let at = |t: f64| {
        est.iter()
            .find(|(x, _)| *x >= t)
            .map_or(f64::NAN, |(_, e)| *e)
    };
    let dropped: f64 = timeline(s, "dropped").iter().map(|(_, d)| d).sum();
    format!(
        "| {name} | {q90:.0} / {q_max:.0} | {dropped:.0} | {t_before:.0} → {t_cut:.0} (max {t_max:.0}); from 12 s {t_settled:.0} | {} | {} / {} |",
        freezes(s),
        kbit_s(at(9.5)),
        kbit_s(at(30.0))
    )
}

/// The loss table's row of one run.
fn loss_row(name: &str, s: &Value) -> String {
    let e = &s["prediction_error_mm"];
    let f = |k: usize| e[k].as_f64().unwrap_or(f64::NAN);
    let shown: u64 = s["video"]
        .as_array()
        .map(|a| a.iter().filter_map(|c| c["pictures"].as_u64()).sum())
        .unwrap_or(0);
    format!(
        "| {name} | {:.1} / {:.1} / {:.1} | {shown} | {} |",
        f(0),
        f(1),
        f(2),
        freezes(s)
    )
}

pub fn link_report(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let secs: f64 = arg(args, "--secs").map_or(Ok(40.0), |s| s.parse())?;
    let vcrd = crate::release_vcrd(root)?;
    let dir: PathBuf = root.join("target/link-report");
    std::fs::create_dir_all(&dir)?;
    let on = run(&vcrd, &dir, "cut-rate-control", CUT, secs)?;
    let off_config = format!("{CUT}\n[video.rate_control]\nenabled = false\n");
    let off = run(&vcrd, &dir, "cut-fixed-rate", &off_config, secs)?;
    let short = (secs / 2.0).max(10.0);
    let random = run(&vcrd, &dir, "loss-random", STEADY, short)?;
    let bursty_config = format!("[sim]\nloss_burst_ms = 30.0\n{STEADY}");
    let bursty = run(&vcrd, &dir, "loss-gilbert-elliott", &bursty_config, short)?;

    let mut report = String::new();
    let mut line = |l: String| {
        report.push_str(&l);
        report.push('\n');
    };
    line("Uplink 4 → 1 Mbit/s at 10 s, back at 25 s (500 ms queue), 250 ms each way:\n".into());
    line("| run | radio queue during the cut from 12 s, p90 / max (ms) | packets dropped at the radio | telemetry delay p99 before → during the cut (ms) | freezes (W3C) | estimate before the cut / 5 s after the restore (kbit/s) |".into());
    line("|---|---|---|---|---|---|".into());
    line(cut_row("rate control", &on));
    line(cut_row("fixed rate", &off));
    line(format!("\nLoss 2 % through a 4 Mbit/s radio, {short} s:\n"));
    line(
        "| loss | prediction error p50 / p99 / max (mm) | pictures shown | freezes (W3C) |".into(),
    );
    line("|---|---|---|---|".into());
    line(loss_row("random", &random));
    line(loss_row("Gilbert–Elliott, 30 ms bursts", &bursty));
    std::fs::write(dir.join("report.md"), &report)?;
    eprintln!("{report}");
    crate::link_plot::draw(&root.join("docs/link.svg"), &on, &off)?;
    eprintln!(
        "link-report: docs/link.svg; the table and the runs' summaries in target/link-report"
    );
    Ok(())
}
