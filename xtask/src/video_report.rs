//! `cargo xtask video-report [--secs S]`: the README's first command (without the window)
//! through a 4 Mbit/s radio, 250 ms each way, both cameras and the depth stream at their
//! defaults, under random loss of 2 % and 5 % and Gilbert–Elliott loss of 2 % in 30 ms bursts,
//! each with the cameras' repairs and without. Prints the table for `docs/video.md`: pictures
//! shown of those sent, freezes (W3C) as a share of the run, streams stopped, the age a
//! picture gains beyond the link's delay, and what the repairs cost in bytes.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::arg;
use crate::link_report::{STEADY, run};

/// One camera's row of a run.
fn row(loss: &str, repairs: bool, c: &Value, secs: f64) -> String {
    let sim = &c["sim"];
    let n = |v: &Value| v.as_u64().unwrap_or(0) as f64;
    let (shown, sent) = (n(&c["pictures"]), n(&sim["frames_sent"]));
    let frozen_s = c["freezes"]["total_s"].as_f64().unwrap_or(0.0);
    let added_p95 = c["added_ms"][1].as_f64().unwrap_or(f64::NAN);
    let repair_bytes = n(&sim["repair_bytes"]);
    let media_bytes = n(&sim["bytes"]) - repair_bytes;
    let rebuilt = c["repair"]["recovered"].as_u64().unwrap_or(0);
    format!(
        "| {loss} | {} | {} | {shown:.0} of {sent:.0} ({:.1} %) | {:.1} % | {} | {added_p95:.0} | {:.1} % | {rebuilt} |",
        if repairs { "on" } else { "off" },
        c["name"].as_str().unwrap_or("?"),
        100.0 * shown / sent.max(1.0),
        100.0 * frozen_s / secs,
        c["stalls"].as_u64().unwrap_or(0),
        100.0 * repair_bytes / media_bytes.max(1.0),
    )
}

pub fn video_report(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let secs: f64 = arg(args, "--secs").map_or(Ok(30.0), |s| s.parse())?;
    let vcrd = crate::release_vcrd(root)?;
    let dir: PathBuf = root.join("target/video-report");
    std::fs::create_dir_all(&dir)?;
    let mut rows = Vec::new();
    for (loss, name, sim) in [
        ("random 2 %", "random-2", "loss = 0.02\nloss_burst_ms = 0.0"),
        ("random 5 %", "random-5", "loss = 0.05\nloss_burst_ms = 0.0"),
        (
            "Gilbert–Elliott 2 %, 30 ms bursts",
            "gilbert-elliott-2",
            "loss = 0.02\nloss_burst_ms = 30.0",
        ),
    ] {
        for repairs in [true, false] {
            let config = format!("[sim]\n{sim}\n{STEADY}\n[video.fec]\nenabled = {repairs}\n");
            let tag = format!("{name}-{}", if repairs { "repairs" } else { "none" });
            let s = run(&vcrd, &dir, &tag, &config, secs)?;
            for c in s["video"].as_array().into_iter().flatten() {
                rows.push(row(loss, repairs, c, secs));
            }
        }
    }
    let mut report = format!(
        "Through a 4 Mbit/s radio, 250 ms each way, {secs} s a run:\n\n\
         | loss | repairs | camera | pictures shown of sent | frozen (W3C) | stopped | added age p95 (ms) | repair bytes | packets rebuilt |\n\
         |---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        report.push_str(&r);
        report.push('\n');
    }
    std::fs::write(dir.join("report.md"), &report)?;
    eprintln!("{report}\nvideo-report: the table and the runs' summaries in target/video-report");
    Ok(())
}
