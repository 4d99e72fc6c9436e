//! The daemon under a service manager, heard by a listener that is not vcr's (a Python socket
//! server on `NOTIFY_SOCKET`, as systemd binds it): `READY=1` once telemetry flows, the status
//! line as `STATUS=`, `WATCHDOG=1` with each status, their stop while the control thread is
//! stopped, and `STOPPING=1` at the end.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::io::{BufRead as _, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::Duration;

use support::{Daemon, Frozen, HANG_GUARD, one_at_a_time, python_with, thread_named};

/// One notification field and when it arrived (the listener's monotonic seconds).
struct Heard {
    t_s: f64,
    field: String,
}

fn listener(python: &str, socket: &std::path::Path) -> (std::process::Child, Receiver<Heard>) {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/clients/notify_listener.py");
    let mut child = Command::new(python)
        .arg(script)
        .arg(socket)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let mut lines = BufReader::new(stdout).lines().map_while(Result::ok);
    assert_eq!(lines.next().as_deref(), Some("listening"));
    std::thread::spawn(move || {
        for line in lines {
            if let Some((t, field)) = line.split_once(' ') {
                let _ = tx.send(Heard {
                    t_s: t.parse().unwrap(),
                    field: field.to_owned(),
                });
            }
        }
    });
    (child, rx)
}

/// Every field heard until `until` says stop, failing the test as hung past the guard.
fn hear_until(
    rx: &Receiver<Heard>,
    what: &str,
    mut until: impl FnMut(&Heard) -> bool,
) -> Vec<Heard> {
    let mut heard = Vec::new();
    loop {
        let h = rx
            .recv_timeout(HANG_GUARD)
            .unwrap_or_else(|_| panic!("no {what} within {HANG_GUARD:?}"));
        let done = until(&h);
        heard.push(h);
        if done {
            return heard;
        }
    }
}

#[test]
fn the_service_manager_hears_ready_status_and_pings_that_stop_with_the_control_loop() {
    let _one = one_at_a_time();
    let Some(python) = python_with("socket", "python3") else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("vcr-notify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let socket = dir.join("notify.sock");
    let (mut listening, heard) = listener(&python, &socket);
    let daemon = Daemon::start_with_env(
        &["run", "--sim", "--no-video", "--no-live", "--no-record"],
        &[
            ("NOTIFY_SOCKET", socket.to_str().unwrap().to_owned()),
            ("WATCHDOG_USEC", "5000000".to_owned()),
        ],
    );
    let before = hear_until(&heard, "READY=1", |h| h.field == "READY=1");
    assert!(
        before.iter().any(|h| h.field.starts_with("STATUS=t ")),
        "the status line travels with the pings"
    );
    let mut pings = 0;
    let last = hear_until(&heard, "three pings", |h| {
        pings += usize::from(h.field == "WATCHDOG=1");
        pings == 3
    });
    // The control thread stops (as a debugger stops it) for three seconds: its reports stop,
    // and with them the pings, though every other thread of the daemon goes on.
    let frozen = Frozen::thread(thread_named(daemon.child.id(), "vcr-control"));
    std::thread::sleep(Duration::from_secs(3));
    drop(frozen);
    let mut times = vec![last.last().unwrap().t_s];
    hear_until(&heard, "pings after the thaw", |h| {
        if h.field == "WATCHDOG=1" {
            times.push(h.t_s);
        }
        times.len() == 5
    });
    let gap = times.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    assert!(
        gap >= 2.5,
        "the pings went on while the loop was stopped: longest gap {gap:.2} s"
    );
    let summary = daemon.interrupt();
    assert!(summary["ticks"].as_u64().unwrap() > 0);
    hear_until(&heard, "STOPPING=1", |h| h.field == "STOPPING=1");
    drop(listening.stdin.take());
    let _ = listening.wait();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn systemd_accepts_the_unit_without_a_warning() {
    if !vcr_tests::installed("systemd-analyze", "--version", "systemd") {
        return;
    }
    let unit =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../packaging/systemd/vcrd.service");
    let text = std::fs::read_to_string(&unit).unwrap();
    for wanted in [
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "NoNewPrivileges=yes",
    ] {
        assert!(text.contains(wanted), "the unit lacks {wanted}");
    }
    // The installed binary's path, as verify checks that it exists, is this build's here.
    let dir = std::env::temp_dir().join(format!("vcr-unit-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let copy = dir.join("vcrd.service");
    std::fs::write(
        &copy,
        text.replace("/usr/bin/vcrd", env!("CARGO_BIN_EXE_vcrd")),
    )
    .unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&copy)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(out.status.success(), "{said}");
    // verify reports a bad setting as a warning and still exits 0.
    assert!(!said.contains("vcrd.service"), "systemd-analyze: {said}");
}

/// The desktop entry the package installs: valid by the freedesktop.org validator
/// (`desktop-file-validate`), starting the station as installed (`vcrd run`, which reads
/// `/etc/vcr/vcrd.toml`) with the package's icon, and each `Exec` word one the binary takes.
#[test]
fn the_desktop_entry_is_valid_and_starts_the_station_with_its_icon() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../packaging/desktop");
    let entry = dir.join("vcr-station.desktop");
    let text = std::fs::read_to_string(&entry).unwrap();
    let key = |k: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{k}=")))
            .unwrap_or_else(|| panic!("no {k}= in the entry"))
    };
    assert_eq!(key("Exec"), "vcrd run");
    assert_eq!(key("Icon"), "vcr");
    let icon = std::fs::read_to_string(dir.join("vcr.svg")).unwrap();
    assert!(icon.contains("<svg") && icon.trim_end().ends_with("</svg>"));
    // The words after the program are arguments vcrd takes.
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args(key("Exec").split_whitespace().skip(1))
        .arg("--help")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let manifest =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml"))
            .unwrap();
    for installed in [
        "usr/share/applications/",
        "usr/share/icons/hicolor/scalable/apps/",
    ] {
        assert!(
            manifest.contains(installed),
            "the package does not install {installed}"
        );
    }
    if !vcr_tests::installed("desktop-file-validate", "--help", "desktop-file-utils") {
        return;
    }
    let out = Command::new("desktop-file-validate")
        .arg(&entry)
        .output()
        .unwrap();
    let said =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && said.trim().is_empty(),
        "desktop-file-validate: {said}"
    );
}
