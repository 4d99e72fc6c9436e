//! `cargo xtask video-report [--secs S]`: the README's first command (without the window)
//! through a 4 Mbit/s radio, 250 ms each way, both cameras and the depth stream at their
//! defaults, under random loss of 2 % and 5 % and Gilbert–Elliott loss of 2 % in 30 ms bursts,
//! each with the cameras' repairs and retransmissions, with the repairs alone and with
//! neither, and with both but the encoders' one temporal layer (every frame a reference
//! frame); then the same losses over a 20 ms link, where a round trip fits a frame's
//! deadline, with retransmissions alone and with both. Prints the table for `docs/video.md`:
//! pictures shown of those sent, those shown after a loss without a key frame, freezes (W3C)
//! as a share of the run, streams stopped, the age a picture gains beyond the link's delay,
//! and what the repairs and the retransmissions cost in bytes.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::arg;
use crate::link_report::{STEADY, run};

/// How a run recovers lost packets.
#[derive(Clone, Copy)]
struct Recovery {
    repairs: bool,
    retransmissions: bool,
    /// The encoders' temporal layers.
    layers: u8,
}

impl Recovery {
    fn name(self) -> &'static str {
        match (self.repairs, self.retransmissions) {
            (true, true) => "repairs + RTX",
            (true, false) => "repairs",
            (false, true) => "RTX",
            (false, false) => "none",
        }
    }
}

/// One camera's row of a run.
fn row(link: &str, recovery: Recovery, c: &Value, secs: f64) -> String {
    let sim = &c["sim"];
    let n = |v: &Value| v.as_u64().unwrap_or(0) as f64;
    let (shown, sent) = (n(&c["pictures"]), n(&sim["frames_sent"]));
    let frozen_s = c["freezes"]["total_s"].as_f64().unwrap_or(0.0);
    let added_p95 = c["added_ms"][1].as_f64().unwrap_or(f64::NAN);
    let repair_bytes = n(&sim["repair_bytes"]);
    let rtx_bytes = n(&sim["retransmissions"]["resent_bytes"]);
    let media_bytes = n(&sim["bytes"]) - repair_bytes - rtx_bytes;
    let rebuilt = c["repair"]["recovered"].as_u64().unwrap_or(0);
    let without_key = c["receiver"]["frames_recovered"].as_u64().unwrap_or(0);
    let resent = c["nack"]["retransmitted"].as_u64().unwrap_or(0);
    format!(
        "| {link} | {} | {} | {} | {shown:.0} of {sent:.0} ({:.1} %) | {without_key} | {:.1} % | {} | {added_p95:.0} | {:.1} % | {:.1} % | {rebuilt} / {resent} |",
        recovery.name(),
        recovery.layers,
        c["name"].as_str().unwrap_or("?"),
        100.0 * shown / sent.max(1.0),
        100.0 * frozen_s / secs,
        c["stalls"].as_u64().unwrap_or(0),
        100.0 * repair_bytes / media_bytes.max(1.0),
        100.0 * rtx_bytes / media_bytes.max(1.0),
    )
}

/// The runs: each link and loss with its ways of recovery.
fn runs() -> Vec<(String, String, String, Recovery)> {
    let losses = [
        ("random 2 %", "random-2", "loss = 0.02\nloss_burst_ms = 0.0"),
        ("random 5 %", "random-5", "loss = 0.05\nloss_burst_ms = 0.0"),
        (
            "Gilbert–Elliott 2 %, 30 ms bursts",
            "gilbert-elliott-2",
            "loss = 0.02\nloss_burst_ms = 30.0",
        ),
    ];
    let both = Recovery {
        repairs: true,
        retransmissions: true,
        layers: 2,
    };
    let far = [
        both,
        Recovery { layers: 1, ..both },
        Recovery {
            retransmissions: false,
            ..both
        },
        Recovery {
            repairs: false,
            retransmissions: false,
            ..both
        },
    ];
    let near = [
        Recovery {
            repairs: false,
            ..both
        },
        both,
    ];
    let mut out = Vec::new();
    for (delay_ms, recoveries) in [(250, &far[..]), (20, &near[..])] {
        for (loss, name, sim) in losses {
            for &r in recoveries {
                let tag = format!(
                    "{delay_ms}ms-{name}-{}-{}layers",
                    r.name().replace(" + ", "-").to_lowercase(),
                    r.layers
                );
                let config = format!(
                    "[sim]\ndelay_ms = {delay_ms}.0\n{sim}\n{STEADY}\n[video]\ntemporal_layers = {}\n\
                     [video.fec]\nenabled = {}\n[video.nack]\nenabled = {}\n",
                    r.layers, r.repairs, r.retransmissions
                );
                out.push((format!("{delay_ms} ms, {loss}"), tag, config, r));
            }
        }
    }
    out
}

pub fn video_report(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let secs: f64 = arg(args, "--secs").map_or(Ok(30.0), |s| s.parse())?;
    let vcrd = crate::release_vcrd(root)?;
    let dir: PathBuf = root.join("target/video-report");
    std::fs::create_dir_all(&dir)?;
    let mut rows = Vec::new();
    for (link, tag, config, recovery) in runs() {
        let s = run(&vcrd, &dir, &tag, &config, secs)?;
        for c in s["video"].as_array().into_iter().flatten() {
            rows.push(row(&link, recovery, c, secs));
        }
    }
    let mut report = format!(
        "Through a 4 Mbit/s radio, {secs} s a run (delay each way, loss):\n\n\
         | link | recovery | temporal layers | camera | pictures shown of sent | of them after a loss, without a key frame | frozen (W3C) | stopped | added age p95 (ms) | repair bytes | retransmitted bytes | packets rebuilt / retransmitted |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        report.push_str(&r);
        report.push('\n');
    }
    std::fs::write(dir.join("report.md"), &report)?;
    eprintln!("{report}\nvideo-report: the table and the runs' summaries in target/video-report");
    Ok(())
}
