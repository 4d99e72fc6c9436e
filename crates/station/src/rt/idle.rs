//! How the CPUs idle while the daemon runs: PM QoS requests that keep a sleeping control
//! thread's wake-up free of a deep idle state's exit latency (or, in a virtual machine, of
//! the host's wake-up of a halted vCPU).

use std::fs::File;
use std::path::{Path, PathBuf};

/// A PM QoS request on every CPU's idle exit latency: held until dropped.
#[derive(Debug)]
pub struct IdleLimit {
    _device: File,
}

/// Asks the kernel to keep every CPU in idle states that take at most `us` µs to leave, for
/// as long as the returned request lives; needs write access to `/dev/cpu_dma_latency`.
pub fn limit_idle_exit(us: i32) -> Result<IdleLimit, String> {
    use std::io::Write as _;
    let path = "/dev/cpu_dma_latency";
    let mut device = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .map_err(|e| format!("{path}: {e}"))?;
    // The kernel takes the limit as a binary 32-bit integer, and drops it when the file closes.
    device
        .write_all(&us.to_ne_bytes())
        .map_err(|e| format!("{path}: {e}"))?;
    Ok(IdleLimit { _device: device })
}

const CPU_ROOT: &str = "/sys/devices/system/cpu";
/// What `pm_qos_resume_latency_us` takes as no exit latency at all; a number, even 0, would
/// leave some idle states allowed.
const HELD: &[u8] = b"n/a";
/// What it takes as no constraint.
const LIFTED: &[u8] = b"0";
/// The name of the file (followed by `.PID`) where a daemon lists the CPUs it has held.
const LIST_PREFIX: &str = "vcrd-cpu-idle.";

/// [`CpuIdle::ShallowControlCpu`]'s request: each CPU's `pm_qos_resume_latency_us`, opened
/// once, and the CPU whose request is held; lifted when dropped.
#[derive(Debug)]
pub struct CpuIdleHold {
    /// By CPU number; none for a CPU whose file could not be opened.
    cpus: Vec<Option<File>>,
    held: Option<usize>,
    /// When the held request was last written, µs on the caller's clock.
    written_us: u64,
    /// Every CPU held in this run, as written to `list`.
    ever: Vec<usize>,
    /// This daemon's list of the CPUs it held (written where it can be).
    list: PathBuf,
    /// CPUs whose request a daemon that is gone had left held, lifted on opening.
    pub lifted_stale: Vec<usize>,
}

impl CpuIdleHold {
    /// Opens every CPU's request (it needs write access to them), and lifts the requests that
    /// a daemon killed before it could lift them left behind.
    pub fn open() -> Result<Self, String> {
        let cpus = open_cpu_requests(Path::new(CPU_ROOT))?;
        let dir = list_dir();
        let mut hold = Self {
            cpus,
            held: None,
            written_us: 0,
            ever: Vec::new(),
            list: dir.join(format!("{LIST_PREFIX}{}", std::process::id())),
            lifted_stale: Vec::new(),
        };
        hold.lifted_stale = hold.lift_stale(&dir);
        Ok(hold)
    }

    /// Holds the request on the CPU the calling thread runs on, lifting it where it was held
    /// before; it writes only when the thread has moved, or to renew the request once
    /// [`CpuIdleHold::RENEW_US`] has passed (`now_us`), since anyone with the permission can
    /// lift it (another daemon on the same machine lifting its own, a tuning tool).
    pub fn follow_here(&mut self, now_us: u64) {
        let here = current_cpu();
        if here == self.held && now_us.saturating_sub(self.written_us) < Self::RENEW_US {
            return;
        }
        if here != self.held {
            self.lift();
        }
        let Some(cpu) = here else { return };
        if !self.ever.contains(&cpu) {
            // Listed before it is held, so that no kill leaves a hold unlisted.
            self.ever.push(cpu);
            self.write_list();
        }
        if self.write(cpu, HELD) {
            self.held = Some(cpu);
            self.written_us = now_us;
        }
    }

    /// How often a held request is written again although the thread has not moved.
    pub const RENEW_US: u64 = 1_000_000;

    /// The CPU whose request is held.
    pub fn held(&self) -> Option<usize> {
        self.held
    }

    fn lift(&mut self) {
        if let Some(cpu) = self.held.take() {
            self.write(cpu, LIFTED);
        }
    }

    fn write(&self, cpu: usize, value: &[u8]) -> bool {
        use std::os::unix::fs::FileExt as _;
        self.cpus
            .get(cpu)
            .and_then(Option::as_ref)
            .is_some_and(|f| f.write_at(value, 0).is_ok())
    }

    fn write_list(&self) {
        let text: String = self.ever.iter().map(|c| format!("{c}\n")).collect();
        let _ = std::fs::write(&self.list, text);
    }

    /// Lifts, on the CPUs listed by daemons that are no longer running, the requests still
    /// held, and removes their lists; returns those CPUs.
    fn lift_stale(&self, dir: &Path) -> Vec<usize> {
        let mut lifted = Vec::new();
        let Ok(entries) = std::fs::read_dir(dir) else {
            return lifted;
        };
        for entry in entries.flatten() {
            let name = entry.file_name();
            let Some(pid) = name
                .to_str()
                .and_then(|n| n.strip_prefix(LIST_PREFIX))
                .and_then(|p| p.parse::<u32>().ok())
            else {
                continue;
            };
            if pid == std::process::id() || daemon_running(pid) {
                continue;
            }
            let listed = std::fs::read_to_string(entry.path()).unwrap_or_default();
            for cpu in listed
                .lines()
                .filter_map(|l| l.trim().parse::<usize>().ok())
            {
                if read_request(Path::new(CPU_ROOT), cpu).as_deref() == Some("n/a")
                    && self.write(cpu, LIFTED)
                {
                    lifted.push(cpu);
                }
            }
            let _ = std::fs::remove_file(entry.path());
        }
        lifted
    }
}

impl Drop for CpuIdleHold {
    fn drop(&mut self) {
        self.lift();
        let _ = std::fs::remove_file(&self.list);
    }
}

/// Every CPU's `pm_qos_resume_latency_us` under `root`, opened for writing, by CPU number;
/// an error only where none could be.
fn open_cpu_requests(root: &Path) -> Result<Vec<Option<File>>, String> {
    let entries = std::fs::read_dir(root).map_err(|e| format!("{}: {e}", root.display()))?;
    let mut cpus: Vec<Option<File>> = Vec::new();
    let mut refused = None;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(n) = name
            .to_str()
            .and_then(|n| n.strip_prefix("cpu"))
            .and_then(|n| n.parse::<usize>().ok())
        else {
            continue;
        };
        let path = entry.path().join("power/pm_qos_resume_latency_us");
        match std::fs::OpenOptions::new().write(true).open(&path) {
            Ok(file) => {
                if cpus.len() <= n {
                    cpus.resize_with(n + 1, || None);
                }
                cpus[n] = Some(file);
            }
            Err(e) => refused = Some(format!("{}: {e}", path.display())),
        }
    }
    if cpus.iter().all(Option::is_none) {
        return Err(refused.unwrap_or_else(|| format!("no CPUs under {}", root.display())));
    }
    Ok(cpus)
}

/// What `cpu`'s request under `root` holds, as the kernel reads it back.
fn read_request(root: &Path, cpu: usize) -> Option<String> {
    let path = root.join(format!("cpu{cpu}/power/pm_qos_resume_latency_us"));
    Some(std::fs::read_to_string(path).ok()?.trim().to_owned())
}

/// Where the lists of held CPUs live: `/run` (emptied at boot, as the kernel's requests are)
/// where it can be written, the temporary directory otherwise.
fn list_dir() -> PathBuf {
    let run = Path::new("/run");
    if nix::unistd::access(run, nix::unistd::AccessFlags::W_OK).is_ok() {
        run.to_path_buf()
    } else {
        std::env::temp_dir()
    }
}

/// Whether process `pid` is a running daemon: named `vcrd` (not a process that has since
/// taken the number) and not a killed one that its parent has yet to reap.
fn daemon_running(pid: u32) -> bool {
    let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) else {
        return false;
    };
    let field = |key: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .map(str::trim)
            .unwrap_or_default()
    };
    field("Name:") == "vcrd" && !field("State:").starts_with(['Z', 'X'])
}

/// The CPU the calling thread runs on.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
fn current_cpu() -> Option<usize> {
    // SAFETY: sched_getcpu takes nothing and only returns a number.
    usize::try_from(unsafe { libc::sched_getcpu() }).ok()
}

#[cfg(not(target_os = "linux"))]
fn current_cpu() -> Option<usize> {
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tests that write the kernel's per-CPU requests, one at a time.
    static REQUESTS: std::sync::Mutex<()> = std::sync::Mutex::new(());

    /// The kernel's PM QoS target as `/dev/cpu_dma_latency` reads it, where it can be read.
    fn idle_exit_target_us() -> Option<i32> {
        let bytes = std::fs::read("/dev/cpu_dma_latency").ok()?;
        Some(i32::from_ne_bytes(bytes.get(..4)?.try_into().ok()?))
    }

    fn request(cpu: usize) -> String {
        read_request(Path::new(CPU_ROOT), cpu).unwrap()
    }

    /// Writes `cpu`'s request as someone other than the hold under test would.
    fn set_request(cpu: usize, value: &[u8]) {
        let path = format!("{CPU_ROOT}/cpu{cpu}/power/pm_qos_resume_latency_us");
        std::fs::write(path, value).unwrap();
    }

    #[cfg(target_os = "linux")]
    fn pin_to(cpu: usize) {
        let mut set = nix::sched::CpuSet::new();
        set.set(cpu).unwrap();
        nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set).unwrap();
        assert_eq!(current_cpu(), Some(cpu));
    }

    /// The requests to this test alone, and a hold where this process may write them; or
    /// why the test is skipped.
    fn hold_or_skip() -> Option<(std::sync::MutexGuard<'static, ()>, CpuIdleHold)> {
        let one = REQUESTS
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        match CpuIdleHold::open() {
            Ok(hold) => Some((one, hold)),
            Err(why) => {
                // Without the permission (not root), the error names the file.
                assert!(why.contains("pm_qos_resume_latency_us"), "{why}");
                eprintln!("skipped: {why}");
                None
            }
        }
    }

    /// Up to `n` CPUs this thread may run on whose requests nobody holds.
    #[cfg(target_os = "linux")]
    fn free_cpus(n: usize) -> Vec<usize> {
        let allowed = nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0)).unwrap();
        (0..nix::sched::CpuSet::count())
            .filter(|&c| allowed.is_set(c).unwrap_or(false))
            .filter(|&c| read_request(Path::new(CPU_ROOT), c).as_deref() == Some("0"))
            .take(n)
            .collect()
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn the_idle_hold_follows_the_thread_from_cpu_to_cpu_is_renewed_and_is_lifted_when_dropped() {
        let Some((_one, mut hold)) = hold_or_skip() else {
            return;
        };
        let [a, b] = free_cpus(2)[..] else {
            eprintln!("skipped: fewer than two CPUs free of other requests");
            return;
        };
        // On a thread of its own, so that pinning it moves no other test.
        std::thread::spawn(move || {
            pin_to(a);
            hold.follow_here(0);
            assert_eq!(hold.held(), Some(a));
            assert_eq!(request(a), "n/a", "the thread's CPU is not held");
            assert_eq!(request(b), "0", "another CPU is held");
            pin_to(b);
            hold.follow_here(1);
            assert_eq!(request(a), "0", "the CPU it left is still held");
            assert_eq!(request(b), "n/a", "the CPU it moved to is not held");
            // Lifted by someone else: renewed once its time has come, not before.
            set_request(b, LIFTED);
            hold.follow_here(2);
            assert_eq!(request(b), "0", "renewed on every tick");
            hold.follow_here(1 + CpuIdleHold::RENEW_US);
            assert_eq!(request(b), "n/a", "a lifted request was not renewed");
            drop(hold);
            assert_eq!(request(b), "0", "the request outlived the daemon's hold");
        })
        .join()
        .unwrap();
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_hold_left_by_a_killed_daemon_is_lifted_by_the_next_and_a_running_ones_is_not() {
        let Some((_one, probe)) = hold_or_skip() else {
            return;
        };
        drop(probe);
        let [a] = free_cpus(1)[..] else {
            eprintln!("skipped: no CPU free of other requests");
            return;
        };
        let set = |value: &[u8]| set_request(a, value);
        let list_of = |pid: u32| list_dir().join(format!("{LIST_PREFIX}{pid}"));

        // A running daemon that holds `a`: a process named `vcrd` (a copy of `sleep`).
        let dir = std::env::temp_dir().join(format!("vcr-idle-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let named = dir.join("vcrd");
        std::fs::copy("/bin/sleep", &named).unwrap();
        let mut running = std::process::Command::new(&named)
            .arg("30")
            .spawn()
            .unwrap();
        let running_list = list_of(running.id());
        std::fs::write(&running_list, format!("{a}\n")).unwrap();
        set(HELD);
        let hold = CpuIdleHold::open().unwrap();
        let (lifted, after) = (hold.lifted_stale.clone(), request(a));
        drop(hold);
        let listed_after = running_list.exists();

        // The same daemon killed: its number is free now, its list remains.
        let _ = running.kill();
        running.wait().unwrap();
        set(HELD);
        let hold = CpuIdleHold::open().unwrap();
        let (lifted_gone, after_gone) = (hold.lifted_stale.clone(), request(a));
        drop(hold);
        let listed_gone = running_list.exists();
        set(LIFTED);
        let _ = std::fs::remove_file(&running_list);
        let _ = std::fs::remove_dir_all(&dir);

        assert!(lifted.is_empty(), "a running daemon's hold was lifted");
        assert_eq!(after, "n/a", "a running daemon's hold was lifted");
        assert!(listed_after, "a running daemon's list was removed");
        assert_eq!(lifted_gone, vec![a]);
        assert_eq!(after_gone, "0", "the killed daemon's hold was not lifted");
        assert!(!listed_gone, "the killed daemon's list was not removed");
    }

    #[test]
    fn the_idle_limit_holds_while_it_lives_and_is_dropped_with_it() {
        match limit_idle_exit(0) {
            Ok(limit) => {
                if let Some(held) = idle_exit_target_us() {
                    assert_eq!(held, 0);
                    drop(limit);
                    assert_ne!(
                        idle_exit_target_us(),
                        Some(0),
                        "the request outlived its file"
                    );
                }
            }
            // Without the permission (not root), the error names the device.
            Err(why) => assert!(why.contains("/dev/cpu_dma_latency"), "{why}"),
        }
    }
}
