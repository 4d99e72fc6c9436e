//! `cargo xtask display-load [--secs S] [--hogs N]`: the README's first command with its window
//! on a virtual X screen (Xvfb, software rendering), alone and beside N busy programs at
//! normal priority, each in a session of its own as a browser and a build would be; once with
//! the daemon's default priorities and once as a user without the right to raise them
//! (`rt_priority = 0`, `window.nice = 0`). Prints frames a second, input-to-photon and the
//! control loop's tick lateness for each.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{Context as _, bail};

use crate::arg;

/// A busy loop in a session of its own, killed when dropped.
struct Hog(Child);

impl Hog {
    fn start() -> anyhow::Result<Self> {
        Ok(Self(
            Command::new("setsid")
                .args(["--wait", "sh", "-c", "while :; do :; done"])
                .spawn()
                .context("starting a busy program (setsid, from util-linux)")?,
        ))
    }
}

impl Drop for Hog {
    fn drop(&mut self) {
        // setsid --wait forwards nothing: kill the loop in its session by the session leader.
        let _ = Command::new("pkill")
            .args(["-s", &self.0.id().to_string()])
            .status();
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// One run: the summary's figures as a line.
fn run(vcrd: &Path, display: &str, secs: f64, config: Option<&Path>) -> anyhow::Result<String> {
    let mut c = Command::new("setsid");
    c.arg("--wait")
        .arg(vcrd)
        .args(["run", "--sim", "--no-live", "--no-record", "--duration"])
        .arg(secs.to_string())
        .env("DISPLAY", display)
        .stderr(Stdio::null());
    if let Some(p) = config {
        c.arg("--config").arg(p);
    }
    let out = c.output().context("running vcrd")?;
    if !out.status.success() {
        bail!("vcrd failed");
    }
    let s: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let d = &s["display"];
    let fps =
        d["frames_presented"].as_f64().unwrap_or(0.0) / s["duration_s"].as_f64().unwrap_or(1.0);
    let three = |v: &serde_json::Value| {
        v.as_array()
            .map(|a| {
                a.iter()
                    .map(|x| format!("{:.0}", x.as_f64().unwrap_or(f64::NAN)))
                    .collect::<Vec<_>>()
                    .join(" / ")
            })
            .unwrap_or_default()
    };
    Ok(format!(
        "{fps:5.1} fps | input-to-photon p50/p99/max {} ms | tick lateness p50/p99/max {} µs",
        three(&d["input_to_photon_ms"]),
        three(&s["tick_lateness_us"])
    ))
}

pub fn display_load(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let secs: f64 = arg(args, "--secs").map_or(Ok(15.0), |s| s.parse())?;
    let hogs: usize = arg(args, "--hogs").map_or(Ok(2), |s| s.parse())?;
    let vcrd = crate::release_vcrd(root)?;
    let display = ":93";
    let mut xvfb = Command::new("Xvfb")
        .args([display, "-screen", "0", "1280x720x24", "-nolisten", "tcp"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("starting Xvfb (apt-get install xvfb)")?;
    std::thread::sleep(Duration::from_secs(1));
    let dir = root.join("target/display-load");
    std::fs::create_dir_all(&dir)?;
    let plain = dir.join("unprivileged.toml");
    std::fs::write(&plain, "[control]\nrt_priority = 0\n[window]\nnice = 0\n")?;
    let result = (|| -> anyhow::Result<()> {
        for (who, config) in [
            ("default priorities", None),
            ("unprivileged", Some(plain.as_path())),
        ] {
            eprintln!(
                "{who:>18}, alone:     {}",
                run(&vcrd, display, secs, config)?
            );
            let busy: Vec<Hog> = (0..hogs).map(|_| Hog::start()).collect::<Result<_, _>>()?;
            let line = run(&vcrd, display, secs, config)?;
            drop(busy);
            eprintln!("{who:>18}, {hogs} busy:    {line}");
        }
        Ok(())
    })();
    let _ = xvfb.kill();
    let _ = xvfb.wait();
    result
}
