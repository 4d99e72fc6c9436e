//! Shared by the tests that start daemons and simulated robots: they run one at a time (two
//! debug-built 500 Hz daemons on two cores would test the scheduler, not vcr), they read the
//! daemon's stderr as it comes, and they wait for events — a line, a message, a motion — with
//! a hang guard only, never for a guessed time.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead as _, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

/// How long a wait for an event may last before the test fails as hung. Events come within
/// a second or two on an idle machine; this only bounds a broken run.
pub const HANG_GUARD: Duration = Duration::from_secs(120);

static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// An empty scratch folder for this test process, `vcrd-NAME-PID` under the temporary folder.
pub fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("vcrd-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Held for the whole of a test that starts a daemon or a simulated robot.
pub fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A `vcrd` process with its stderr lines, killed when dropped.
pub struct Daemon {
    pub child: Child,
    pub lines: Receiver<String>,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Daemon {
    /// `vcrd` with these arguments, without a display (no window opens).
    pub fn start(args: &[&str]) -> Self {
        Self::start_on(args, None)
    }

    /// `vcrd` with these arguments, on the X display `display` where one is given.
    pub fn start_on(args: &[&str], display: Option<&str>) -> Self {
        let env: Vec<(&str, String)> = display
            .map(|d| ("DISPLAY", d.to_owned()))
            .into_iter()
            .collect();
        Self::start_with_env(args, &env)
    }

    /// `vcrd` with these arguments and no display but what `env` sets.
    pub fn start_with_env(args: &[&str], env: &[(&str, String)]) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_vcrd"));
        command.env_remove("DISPLAY").env_remove("WAYLAND_DISPLAY");
        for (k, v) in env {
            command.env(k, v);
        }
        let mut child = command
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let lines = stderr_lines(&mut child);
        Self { child, lines }
    }

    /// A simulated session recorded to `file`, with no live view and no video, until killed.
    pub fn recording(file: &std::path::Path) -> Self {
        Self::recording_with(file, &["--no-video"])
    }

    /// A simulated session recorded to `file`, with no live view and `extra` arguments, until
    /// killed.
    pub fn recording_with(file: &std::path::Path, extra: &[&str]) -> Self {
        let mut args = vec![
            "run",
            "--sim",
            "--no-live",
            "--record",
            file.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        Self::start(&args)
    }

    /// The first line (from now on) for which `f` gives something.
    pub fn wait_for<T>(&self, what: &str, f: impl FnMut(&str) -> Option<T>) -> T {
        wait_for_line(&self.lines, what, f)
    }

    /// Waits until the daemon's status lines show `n` seconds of its own clock with telemetry
    /// flowing: the link is up and the control loop has run that long.
    pub fn wait_running(&self, n: f64) {
        self.wait_for("status line with telemetry", |line| {
            let t = status_time_s(line)?;
            let telemetry: u64 = line
                .split("telemetry ")
                .nth(1)?
                .split(',')
                .next()?
                .trim()
                .parse()
                .ok()?;
            (t >= n && telemetry > 0).then_some(())
        });
    }

    /// `vcrd run` with this configuration file, recording nothing and serving no live view.
    pub fn with_config(config: &std::path::Path) -> Self {
        Self::start(&[
            "run",
            "--config",
            config.to_str().unwrap(),
            "--no-record",
            "--no-live",
        ])
    }

    /// `vcrd run --sim` with this configuration file and `extra` arguments, with no live view,
    /// no video and no recording.
    pub fn sim_with_config(config: &std::path::Path, extra: &[&str]) -> Self {
        let mut args = vec![
            "run",
            "--sim",
            "--no-live",
            "--no-video",
            "--no-record",
            "--config",
            config.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        Self::start(&args)
    }

    /// Waits for the daemon to end by itself and returns its JSON summary.
    pub fn finished(mut self) -> serde_json::Value {
        let status = self.child.wait().unwrap();
        let mut stdout = Vec::new();
        std::io::Read::read_to_end(&mut self.child.stdout.take().unwrap(), &mut stdout).unwrap();
        assert!(
            status.success(),
            "vcrd failed: {}",
            String::from_utf8_lossy(&stdout)
        );
        serde_json::from_slice(&stdout).unwrap()
    }

    /// Stops the daemon as Ctrl-C does and returns its JSON summary; fails the test if it
    /// does not stop cleanly.
    pub fn interrupt(mut self) -> serde_json::Value {
        let kill = Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(kill.success());
        assert!(self.child.wait().unwrap().success(), "the daemon failed");
        let mut stdout = Vec::new();
        std::io::Read::read_to_end(&mut self.child.stdout.take().unwrap(), &mut stdout).unwrap();
        serde_json::from_slice(&stdout).unwrap()
    }
}

/// A child's stderr as lines, read on a thread of their own as they come.
pub fn stderr_lines(child: &mut Child) -> Receiver<String> {
    let stderr = child.stderr.take().unwrap();
    let (tx, lines) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    lines
}

/// The first of `lines` (from now on) for which `f` gives something; the test fails as hung
/// past [`HANG_GUARD`].
pub fn wait_for_line<T>(
    lines: &Receiver<String>,
    what: &str,
    mut f: impl FnMut(&str) -> Option<T>,
) -> T {
    let deadline = Instant::now() + HANG_GUARD;
    while Instant::now() < deadline {
        if let Ok(line) = lines.recv_timeout(Duration::from_millis(100))
            && let Some(v) = f(&line)
        {
            return v;
        }
    }
    panic!("no {what} within {HANG_GUARD:?}");
}

/// A Python that imports `module` for the independent clients (`vcr_tests::python_with`).
pub fn python_with(module: &str, package: &str) -> Option<String> {
    vcr_tests::python_with(module, package)
}

/// A virtual X screen (Xvfb) for the window tests, stopped when dropped; `None` (with a note)
/// where Xvfb is not installed, a failure where `VCR_REQUIRE_CLIENTS=1` (set by CI).
pub struct Xvfb {
    child: Child,
    pub display: String,
}

/// Starts a display server quietly; `None` (with a note) where `program` is not installed, a
/// failure where `VCR_REQUIRE_CLIENTS=1` (set by CI).
fn spawn_server(command: &mut Command, program: &str, package: &str) -> Option<Child> {
    match command.stdout(Stdio::null()).stderr(Stdio::null()).spawn() {
        Ok(c) => Some(c),
        Err(e) => {
            assert!(
                std::env::var_os("VCR_REQUIRE_CLIENTS").is_none(),
                "{program} is required (VCR_REQUIRE_CLIENTS is set): {e}"
            );
            eprintln!("skipped: no {program} ({e}; apt-get install {package})");
            None
        }
    }
}

/// Ends a display server with SIGTERM, so that it removes its lock file and socket (SIGKILL
/// leaves them behind, and after enough runs no display looks free).
fn terminate(child: &mut Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let _ = child.wait();
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        terminate(&mut self.child);
    }
}

/// Whether display `n` is held by a running server: its lock file names a live process.
fn display_in_use(n: u32) -> bool {
    let Ok(text) = std::fs::read_to_string(format!("/tmp/.X{n}-lock")) else {
        return false;
    };
    text.trim()
        .parse::<u32>()
        .is_ok_and(|pid| std::path::Path::new(&format!("/proc/{pid}")).exists())
}

impl Xvfb {
    /// A `width`×`height` 24-bit screen on the first free display from :64.
    pub fn start(width: u32, height: u32) -> Option<Self> {
        for n in 64..128 {
            // A stale lock (its server gone) is no obstacle: Xvfb replaces it. Its stale socket
            // goes first, so that only the new server's socket can say it is up.
            if display_in_use(n) {
                continue;
            }
            let _ = std::fs::remove_file(format!("/tmp/.X11-unix/X{n}"));
            let mut spawned = Command::new("Xvfb");
            spawned.args([
                &format!(":{n}"),
                "-screen",
                "0",
                &format!("{width}x{height}x24"),
                "-nolisten",
                "tcp",
            ]);
            let mut child = spawn_server(&mut spawned, "Xvfb", "xvfb")?;
            // Up once its lock names it and its socket exists; taken by another server if it
            // exits first.
            let socket = std::path::PathBuf::from(format!("/tmp/.X11-unix/X{n}"));
            let ours = |c: &Child| {
                std::fs::read_to_string(format!("/tmp/.X{n}-lock"))
                    .is_ok_and(|t| t.trim() == c.id().to_string())
            };
            let deadline = Instant::now() + HANG_GUARD;
            while Instant::now() < deadline {
                if ours(&child) && socket.exists() {
                    return Some(Self {
                        child,
                        display: format!(":{n}"),
                    });
                }
                if child.try_wait().unwrap().is_some() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        panic!("no free X display in :64..:128");
    }
}

/// A headless Wayland compositor (Weston's headless backend) with its own runtime folder, for
/// the time it is held; `None` (with a note) where Weston is not installed, a failure where
/// `VCR_REQUIRE_CLIENTS=1` (set by CI).
pub struct Weston {
    child: Child,
    runtime_dir: std::path::PathBuf,
}

impl Drop for Weston {
    fn drop(&mut self) {
        terminate(&mut self.child);
        let _ = std::fs::remove_dir_all(&self.runtime_dir);
    }
}

impl Weston {
    const SOCKET: &'static str = "wayland-vcr-test";

    pub fn start(width: u32, height: u32) -> Option<Self> {
        use std::os::unix::fs::PermissionsExt as _;
        let runtime_dir = std::env::temp_dir().join(format!("vcr-weston-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&runtime_dir);
        std::fs::create_dir_all(&runtime_dir).unwrap();
        // Wayland clients refuse a runtime folder that others may read.
        std::fs::set_permissions(&runtime_dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        let mut spawned = Command::new("weston");
        spawned
            .args([
                "--backend=headless-backend.so",
                &format!("--socket={}", Self::SOCKET),
                &format!("--width={width}"),
                &format!("--height={height}"),
                "--idle-time=0",
            ])
            .env("XDG_RUNTIME_DIR", &runtime_dir)
            .env_remove("DISPLAY")
            .env_remove("WAYLAND_DISPLAY");
        let Some(mut child) = spawn_server(&mut spawned, "weston", "weston") else {
            let _ = std::fs::remove_dir_all(&runtime_dir);
            return None;
        };
        // Up once its socket exists.
        let socket = runtime_dir.join(Self::SOCKET);
        let deadline = Instant::now() + HANG_GUARD;
        while Instant::now() < deadline {
            if socket.exists() {
                return Some(Self { child, runtime_dir });
            }
            if let Some(status) = child.try_wait().unwrap() {
                panic!("weston exited before its socket appeared: {status}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("weston's socket did not appear within {HANG_GUARD:?}");
    }

    /// What a client needs to find the compositor.
    pub fn env(&self) -> Vec<(&'static str, String)> {
        vec![
            ("WAYLAND_DISPLAY", Self::SOCKET.to_owned()),
            ("XDG_RUNTIME_DIR", self.runtime_dir.display().to_string()),
        ]
    }
}

/// The thread of process `pid` named `name` (its `comm`).
pub fn thread_named(pid: u32, name: &str) -> i32 {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .filter_map(Result::ok)
        .find(|t| std::fs::read_to_string(t.path().join("comm")).is_ok_and(|c| c.trim() == name))
        .and_then(|t| t.file_name().to_str()?.parse().ok())
        .unwrap_or_else(|| panic!("no thread {name} in {pid}"))
}

/// A thread stopped by the kernel, as a debugger stops it (`PTRACE_INTERRUPT` stops that one
/// thread, not its process), until dropped.
pub struct Frozen(nix::unistd::Pid);

impl Frozen {
    pub fn thread(tid: i32) -> Self {
        use nix::sys::ptrace;
        use nix::sys::wait::{WaitPidFlag, waitpid};
        let pid = nix::unistd::Pid::from_raw(tid);
        ptrace::seize(pid, ptrace::Options::empty())
            .expect("ptrace: the test needs to trace its child");
        ptrace::interrupt(pid).unwrap();
        waitpid(pid, Some(WaitPidFlag::__WALL)).unwrap();
        Self(pid)
    }
}

impl Drop for Frozen {
    fn drop(&mut self) {
        let _ = nix::sys::ptrace::detach(self.0, None);
    }
}

/// A Python test end that prints one JSON event a line and takes commands on stdin (the
/// CANopen nodes of `tests/support/*.py`); told `quit` and waited for when dropped.
pub struct PythonEnd {
    child: Child,
    stdin: std::process::ChildStdin,
    events: Receiver<serde_json::Value>,
}

impl PythonEnd {
    /// `python` running `tests/support/<script>` with `args`.
    pub fn start(python: &str, script: &str, args: &[String]) -> Self {
        let dir = env!("CARGO_MANIFEST_DIR");
        let mut child = Command::new(python)
            .arg(format!("{dir}/tests/support/{script}"))
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, events) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str(&line) {
                    let _ = tx.send(v);
                }
            }
        });
        Self {
            child,
            stdin,
            events,
        }
    }

    pub fn tell(&mut self, command: &str) {
        use std::io::Write as _;
        writeln!(self.stdin, "{command}").unwrap();
        self.stdin.flush().unwrap();
    }

    /// The next event named `name`, within the hang guard.
    pub fn expect(&self, name: &str) -> serde_json::Value {
        let deadline = Instant::now() + HANG_GUARD;
        while Instant::now() < deadline {
            if let Ok(e) = self.events.recv_timeout(Duration::from_millis(100))
                && e["event"] == name
            {
                return e;
            }
        }
        panic!("the Python end said no {name}");
    }
}

impl Drop for PythonEnd {
    fn drop(&mut self) {
        self.tell_quietly("quit");
        let _ = self.child.wait();
    }
}

impl PythonEnd {
    fn tell_quietly(&mut self, command: &str) {
        use std::io::Write as _;
        let _ = writeln!(self.stdin, "{command}");
    }
}

/// The daemon's clock (s) at the start of one of its status lines (`t    4.4 s | …`).
pub fn status_time_s(line: &str) -> Option<f64> {
    line.strip_prefix("t ")?
        .split(" s |")
        .next()?
        .trim()
        .parse()
        .ok()
}
