//! `cargo xtask soak [--minutes N]`: the release daemon against its simulated robot through a
//! hostile link (heavy loss, duplication, reordering, delay bursts), recording, with the live
//! server quiet for the first half and under a client flood for the second (clients that
//! connect, subscribe to everything and leave, and one that subscribes and never reads).
//! Writes `target/soak/summary.json`.

use std::io::{BufRead as _, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use serde_json::json;
use tungstenite::client::IntoClientRequest as _;

use crate::arg;

/// The link of the soak: far worse than a site radio on a bad day.
const SOAK_CONFIG: &str = r#"[sim]
delay_ms = 250.0
jitter_ms = 120.0
loss = 0.2
duplicate = 0.05
reorder = 0.1
burst_probability = 0.002
burst_ms = 800.0
seed = 7

[live]
port = 0
"#;

/// Clients of the flood that come and go at once.
const FLOOD_CLIENTS: usize = 6;

/// Resident memory of a process, MB.
fn rss_mb(pid: u32) -> anyhow::Result<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .context("no VmRSS")?;
    Ok(kb / 1024.0)
}

/// The per-second tick lateness p99 from a status line.
fn late_p99(line: &str) -> Option<f64> {
    line.strip_prefix("t ")?
        .split("late p99 ")
        .nth(1)?
        .split(' ')
        .next()?
        .parse()
        .ok()
}

/// The middle value (the upper of the two middle ones for an even count); NaN for none.
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One Foxglove WebSocket client: connects, subscribes to every channel advertised in its
/// first second, then reads for `stay` (or, with `read` false, never reads again).
fn client(port: u16, stay: Duration, read: bool) -> anyhow::Result<()> {
    let mut req = format!("ws://127.0.0.1:{port}/").into_client_request()?;
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse()?);
    let (mut ws, _) = tungstenite::connect(req)?;
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_ref() {
        s.set_read_timeout(Some(Duration::from_millis(100)))?;
    }
    let until = Instant::now() + Duration::from_secs(1);
    let mut id = 0u32;
    while Instant::now() < until {
        if let Ok(tungstenite::Message::Text(t)) = ws.read() {
            let v: serde_json::Value = serde_json::from_str(&t)?;
            if v["op"] == "advertise" {
                let subs: Vec<_> = v["channels"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(|c| {
                        id += 1;
                        json!({"id": id, "channelId": c["id"]})
                    })
                    .collect();
                let m = json!({"op": "subscribe", "subscriptions": subs});
                ws.send(tungstenite::Message::Text(m.to_string().into()))?;
            }
        }
    }
    let end = Instant::now() + stay;
    while Instant::now() < end {
        if read {
            let _ = ws.read();
        } else {
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    Ok(())
}

/// The flood: clients connecting and leaving until `stop`, and one that never reads.
fn flood(
    port: u16,
    stop: Arc<AtomicBool>,
    sessions: Arc<AtomicU64>,
) -> Vec<std::thread::JoinHandle<()>> {
    let mut threads = Vec::new();
    {
        let stop = stop.clone();
        threads.push(std::thread::spawn(move || {
            // Subscribed to everything, reading nothing, for the whole flood.
            while !stop.load(Ordering::SeqCst) {
                let _ = client(port, Duration::from_secs(30), false);
            }
        }));
    }
    for k in 0..FLOOD_CLIENTS {
        let (stop, sessions) = (stop.clone(), sessions.clone());
        threads.push(std::thread::spawn(move || {
            let mut n = 0u64;
            while !stop.load(Ordering::SeqCst) {
                n += 1;
                // Stays 0.2 to 1.5 s, varied by client and round.
                let stay = Duration::from_millis(200 + (k as u64 * 211 + n * 137) % 1300);
                if client(port, stay, true).is_ok() {
                    sessions.fetch_add(1, Ordering::Relaxed);
                }
            }
        }));
    }
    threads
}

/// Waits for a line of the daemon's stderr for which `f` says something.
fn wait_line<T>(
    lines: &Receiver<String>,
    seen: &mut Vec<String>,
    mut f: impl FnMut(&str) -> Option<T>,
) -> anyhow::Result<T> {
    let deadline = Instant::now() + Duration::from_secs(120);
    while Instant::now() < deadline {
        if let Ok(l) = lines.recv_timeout(Duration::from_millis(200)) {
            let got = f(&l);
            seen.push(l);
            if let Some(v) = got {
                return Ok(v);
            }
        }
    }
    bail!(
        "the daemon said nothing expected within 120 s; it said:\n{}",
        seen.join("\n")
    )
}

/// The release daemon built and started for `seconds` on the soak's configuration, recording
/// to `recording`, with its stderr's lines as they come.
fn start_daemon(
    root: &Path,
    dir: &Path,
    recording: &Path,
    seconds: f64,
) -> anyhow::Result<(std::process::Child, Receiver<String>)> {
    crate::release_vcrd(root)?;
    std::fs::create_dir_all(dir)?;
    let config = dir.join("soak.toml");
    std::fs::write(&config, SOAK_CONFIG)?;
    // The daemon never overwrites a recording; the last soak's goes.
    let _ = std::fs::remove_file(recording);
    let mut daemon = Command::new(root.join("target/release/vcrd"))
        .args(["run", "--config"])
        .arg(&config)
        .arg("--record")
        .arg(recording)
        .args(["--duration", &format!("{seconds}")])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting the daemon")?;
    let stderr = daemon.stderr.take().context("the daemon's stderr")?;
    let (tx, lines) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    Ok((daemon, lines))
}

/// The live view's port, from the daemon's line that announces it.
fn live_port(line: &str) -> Option<u16> {
    line.strip_prefix("live view: ws://127.0.0.1:")?
        .split(' ')
        .next()?
        .parse()
        .ok()
}

/// Whether `vcrd replay` reads the whole recording.
fn readable(root: &Path, recording: &Path) -> anyhow::Result<bool> {
    let replay = Command::new(root.join("target/release/vcrd"))
        .args(["replay"])
        .arg(recording)
        .output()?;
    let text = String::from_utf8_lossy(&replay.stdout);
    Ok(replay.status.success() && !text.contains("cut short"))
}

pub fn soak(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let minutes: f64 = arg(args, "--minutes").map_or(Ok(30.0), |m| m.parse())?;
    let seconds = (minutes * 60.0).max(20.0);
    let dir = root.join("target/soak");
    let recording = dir.join("soak.mcap");
    let (mut daemon, lines) = start_daemon(root, &dir, &recording, seconds)?;
    let pid = daemon.id();
    let mut seen = Vec::new();
    let port: u16 = wait_line(&lines, &mut seen, live_port)?;
    let started = Instant::now();
    // The first status line: the link is up.
    wait_line(&lines, &mut seen, late_p99)?;
    let warm_up = Duration::from_secs_f64((seconds / 10.0).min(60.0));
    let mut rss_start_mb = None;
    let mut rss_by_minute = Vec::new();
    let half = Duration::from_secs_f64(seconds / 2.0);
    let mut quiet = Vec::new();
    let mut flooded = Vec::new();
    let stop = Arc::new(AtomicBool::new(false));
    let sessions = Arc::new(AtomicU64::new(0));
    let mut flood_threads = Vec::new();
    let mut rss_end_mb = 0.0;
    loop {
        let Ok(l) = lines.recv_timeout(Duration::from_millis(500)) else {
            if daemon.try_wait()?.is_some() {
                break;
            }
            continue;
        };
        if let Some(p) = late_p99(&l) {
            if let Ok(r) = rss_mb(pid) {
                rss_end_mb = r;
                if rss_start_mb.is_none() && started.elapsed() >= warm_up {
                    rss_start_mb = Some(r);
                }
                if started.elapsed().as_secs() / 60 >= rss_by_minute.len() as u64 {
                    rss_by_minute.push(r);
                }
            }
            if flood_threads.is_empty() {
                quiet.push(p);
            } else {
                flooded.push(p);
            }
        }
        if flood_threads.is_empty() && started.elapsed() >= half {
            eprintln!("soak: the client flood starts");
            flood_threads = flood(port, stop.clone(), sessions.clone());
        }
        seen.push(l);
    }
    stop.store(true, Ordering::SeqCst);
    let out = daemon.wait_with_output()?;
    flood_threads.into_iter().for_each(|t| drop(t.join()));
    // The rest of its stderr.
    while let Ok(l) = lines.recv_timeout(Duration::from_millis(200)) {
        seen.push(l);
    }
    let panics = seen.iter().filter(|l| l.contains("panicked")).count();
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
    let recording_readable = readable(root, &recording)?;
    let result = json!({
        "minutes": seconds / 60.0,
        "exit_ok": out.status.success(),
        "ticks": summary["ticks"],
        "tick_late_p99_us": {
            "without_flood": median(quiet.clone()),
            "with_flood": median(flooded.clone()),
            "what": "median over the run's halves of each second's tick lateness p99 (status lines)",
        },
        "tick_late_p99_us_worst_second": {
            "without_flood": quiet.iter().copied().fold(0.0, f64::max),
            "with_flood": flooded.iter().copied().fold(0.0, f64::max),
        },
        "rss_start_mb": rss_start_mb,
        "rss_end_mb": rss_end_mb,
        "rss_start_after_s": warm_up.as_secs_f64(),
        "rss_mb_by_minute": rss_by_minute,
        "panics": panics,
        "commands_dropped": summary["commands_dropped"],
        "recorder_dropped": summary["recording"]["dropped"],
        "recording_readable": recording_readable,
        "client_sessions": sessions.load(Ordering::Relaxed),
        "link": summary["link"],
        "telemetry_check": summary["telemetry_check"],
        "cpu_percent": summary["cpu_percent"],
    });
    let path = dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&result)?)?;
    eprintln!("{}", serde_json::to_string_pretty(&result)?);
    eprintln!("wrote {}", path.display());
    if panics > 0 || !out.status.success() || !recording_readable {
        bail!("the soak failed: see {}", path.display());
    }
    Ok(())
}
