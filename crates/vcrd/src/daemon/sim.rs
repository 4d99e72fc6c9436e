//! The built-in simulated robot for `--sim`: started as its own process over UDP on
//! loopback, and its ground-truth file followed to score the prediction.

use std::collections::VecDeque;
use std::io::BufRead as _;
use std::path::PathBuf;
use std::process::{Child, Stdio};

use anyhow::Context as _;
use robot_sim::process::Truth;
use transport::UdpTransport;
use wire::Transport;

use super::status::Status;
use crate::config::Config;

/// Starts the simulated robot, sending to the daemon's own UDP port. It binds a port of its
/// own choosing: nothing is picked and released here for another process to take first.
pub fn spawn_sim(c: &Config, daemon_port: u16) -> anyhow::Result<(Child, PathBuf)> {
    let exe = std::env::current_exe().context("finding the vcrd executable")?;
    let truth = std::env::temp_dir().join(format!("vcr-sim-truth-{}.jsonl", std::process::id()));
    let child = std::process::Command::new(exe)
        .args(["robot-sim", "--udp", "127.0.0.1:0", "--udp-peer"])
        .arg(format!("127.0.0.1:{daemon_port}"))
        .args([
            "--delay-ms",
            &c.sim.delay_ms.to_string(),
            "--jitter-ms",
            &c.sim.jitter_ms.to_string(),
        ])
        .args([
            "--loss",
            &c.sim.loss.to_string(),
            "--mismatch",
            &c.sim.mismatch.to_string(),
        ])
        .args(["--seed", &c.sim.seed.to_string()])
        .args(
            c.scene
                .bricks
                .iter()
                .flat_map(|[x, y, z, yaw]| ["--brick".to_owned(), format!("{x},{y},{z},{yaw}")]),
        )
        .arg("--truth")
        .arg(&truth)
        // It stops when this process ends, however it ends: its stdin closes.
        .arg("--exit-on-stdin-close")
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting the simulated robot")?;
    Ok((child, truth))
}

/// The daemon's end of the link to the simulated robot, and its port; it answers whoever
/// speaks first, which on loopback is the simulator started for it.
pub fn sim_link() -> anyhow::Result<(Box<dyn Transport>, u16)> {
    let t = UdpTransport::bind("127.0.0.1:0", None)?;
    let port = t
        .local_addr()
        .context("reading the simulator link's port")?
        .port();
    Ok((Box::new(t), port))
}

/// Follows the simulator's ground-truth file and scores the prediction against it.
pub struct TruthTail {
    path: PathBuf,
    reader: Option<std::io::BufReader<std::fs::File>>,
    recent: VecDeque<(u64, [f64; 3])>,
}

impl TruthTail {
    pub fn new(path: PathBuf) -> Self {
        Self {
            path,
            reader: None,
            recent: VecDeque::with_capacity(512),
        }
    }

    /// Reads the lines written since the last call, handing each sample to `on_sample`.
    pub fn read_new(&mut self, mut on_sample: impl FnMut(&Truth)) {
        if self.reader.is_none() {
            self.reader = std::fs::File::open(&self.path)
                .ok()
                .map(std::io::BufReader::new);
        }
        let Some(reader) = self.reader.as_mut() else {
            return;
        };
        let mut line = String::new();
        while reader.read_line(&mut line).is_ok_and(|n| n > 0) {
            if !line.ends_with('\n') {
                // Half a line: the simulator is still writing it. Read it again next time.
                let back = -(line.len() as i64);
                let _ = std::io::Seek::seek_relative(reader, back);
                break;
            }
            if let Ok(sample) = serde_json::from_str::<Truth>(&line) {
                if let Some(tip) = sample.tip_m {
                    if self.recent.len() == self.recent.capacity() {
                        self.recent.pop_front();
                    }
                    self.recent.push_back((sample.t_us, tip));
                }
                on_sample(&sample);
            }
            line.clear();
        }
    }

    /// Fingertip error (mm) of a status snapshot's prediction against the truth at the same
    /// instant (robot time = daemon time + clock offset).
    pub fn error_mm(&mut self, s: &Status) -> Option<f64> {
        self.read_new(|_| {});
        let at = (s.t_us as f64 + s.offset_us?) as u64;
        let tip = s.predicted_tip?;
        let (_, truth) = self.recent.iter().min_by_key(|(t, _)| t.abs_diff(at))?;
        let d: f64 = (0..3)
            .map(|k| (tip[k] - truth[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        d.is_finite().then_some(d * 1e3)
    }
}
