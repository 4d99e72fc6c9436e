//! Real-time settings where the system allows them: SCHED_FIFO or short slices for the
//! control thread, locked memory (no page faults in the loop), the CPUs' idle requests
//! (`idle`), and the pacer that waits for each tick. Each returns why it could not apply, so
//! the daemon warns and carries on without it.

mod idle;

use config::WaitMode;
pub use idle::{CpuIdleHold, IdleLimit, limit_idle_exit};

/// Puts the calling thread under SCHED_FIFO at `priority` (1–99).
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn set_fifo_priority(priority: i32) -> Result<(), String> {
    if !(1..=99).contains(&priority) {
        return Err(format!("priority {priority} is outside 1..=99"));
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `pthread_self` is always valid for the calling thread and `param` outlives the
    // call; the function only reads it.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc).to_string())
    }
}

#[cfg(not(target_os = "linux"))]
pub fn set_fifo_priority(_priority: i32) -> Result<(), String> {
    Err("SCHED_FIFO is only available on Linux".into())
}

/// Asks the scheduler for slices of `us` µs for the calling thread at normal priority
/// (`sched_setattr` with `sched_runtime`, Linux 6.12 and later, no privilege needed). The
/// fair scheduler gives a thread with a shorter slice an earlier deadline, so that when it
/// wakes it preempts a normal thread that is running (the display server, a compositor)
/// instead of waiting for that thread's slice to end; it gets no more CPU than before.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn short_slice(us: u64) -> Result<(), String> {
    // SAFETY: getpriority only reads the calling thread's nice value.
    let nice = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
    let attr = libc::sched_attr {
        size: size_of::<libc::sched_attr>() as u32,
        sched_policy: libc::SCHED_OTHER as u32,
        sched_flags: 0,
        sched_nice: nice,
        sched_priority: 0,
        sched_runtime: us * 1000,
        sched_deadline: 0,
        sched_period: 0,
    };
    // SAFETY: `attr` is a valid sched_attr whose size field says how much the kernel may
    // read; pid 0 is the calling thread.
    let rc = unsafe { libc::syscall(libc::SYS_sched_setattr, 0, &attr, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().to_string())
    }
}

#[cfg(not(target_os = "linux"))]
pub fn short_slice(_us: u64) -> Result<(), String> {
    Err("slices are only set on Linux".into())
}

/// Gives the daemon's scheduling group the window's nice value where the kernel groups
/// processes by session (autogroup): there a thread's nice value (`display_priority`) weighs
/// only against its own process's threads, and a busy program in another session (a browser,
/// a build) took as much of the machine as the whole daemon, 13.5 frames a second instead of
/// 25. Put back by `restore_autogroup`.
pub fn raise_autogroup(nice: i32) {
    if nice < 0
        && let Err(why) = autogroup_nice(nice)
    {
        tracing::warn!(
            "window.nice = {nice}: the daemon's scheduling group: {why}; busy programs in other \
             sessions may slow the window (grant CAP_SYS_NICE or LimitNICE={nice})"
        );
    }
}

/// The autogroup's nice value before the daemon set it, to be put back at the end: the group
/// is the session's, shared with the shell that started the daemon.
static AUTOGROUP_BEFORE: std::sync::Mutex<Option<i32>> = std::sync::Mutex::new(None);

const AUTOGROUP: &str = "/proc/self/autogroup";

/// Sets the nice value of the process's autogroup where autogroup is on; nothing otherwise
/// (under a service manager's CPU cgroups it does not apply).
fn autogroup_nice(nice: i32) -> Result<(), String> {
    let on = std::fs::read_to_string("/proc/sys/kernel/sched_autogroup_enabled")
        .is_ok_and(|s| s.trim() == "1");
    // "/autogroup-N nice V"
    let Some(before) = std::fs::read_to_string(AUTOGROUP)
        .ok()
        .and_then(|s| s.split_whitespace().last()?.parse::<i32>().ok())
    else {
        return Ok(());
    };
    if !on {
        return Ok(());
    }
    std::fs::write(AUTOGROUP, nice.to_string()).map_err(|e| e.to_string())?;
    if let Ok(mut b) = AUTOGROUP_BEFORE.lock() {
        b.get_or_insert(before);
    }
    Ok(())
}

/// Puts back the autogroup's nice value `raise_autogroup` changed, if it did.
pub fn restore_autogroup() {
    let before = AUTOGROUP_BEFORE.lock().ok().and_then(|mut b| b.take());
    if let Some(n) = before {
        let _ = std::fs::write(AUTOGROUP, n.to_string());
    }
}

/// Gives the calling thread, the window's, the nice value `nice`, which the threads it starts
/// inherit (the software renderer's workers among them), so that busy
/// programs at normal priority beside the daemon do not starve the operator's display. Under
/// SCHED_IDLE, as it once ran, two such programs cut it from 24.7 to 0.6 frames a second. The
/// control thread keeps ahead of it under SCHED_FIFO (`[control] rt_priority`). Where the
/// system refuses a negative value (no CAP_SYS_NICE, no RLIMIT_NICE), it says so once and the
/// window draws at normal priority.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn display_priority(nice: i32) {
    if nice == 0 {
        return;
    }
    // SAFETY: gettid has no arguments and cannot fail.
    let tid = unsafe { libc::gettid() };
    // SAFETY: setpriority only reads its integer arguments; on Linux a thread id names the
    // thread alone.
    let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice) };
    if rc != 0 {
        let why = std::io::Error::last_os_error();
        tracing::warn!(
            "window.nice = {nice}: {why}; the window draws at normal priority (grant \
             CAP_SYS_NICE or LimitNICE={nice} to keep it drawing beside busy programs)"
        );
    }
}

#[cfg(not(target_os = "linux"))]
pub fn display_priority(_nice: i32) {}

/// Without a desktop session (no `XDG_RUNTIME_DIR`, as under a system service) and without
/// Wayland, Mesa's Vulkan device-select layer still looks for a Wayland display while it lists
/// the adapters, and libwayland prints `error: XDG_RUNTIME_DIR is invalid or not set` for it,
/// twice. The layer's own switch (`NODEVICE_SELECT=1`) turns it off there; wgpu then picks the
/// adapter itself. Call first in `main`.
#[allow(unsafe_code)]
pub fn quiet_graphics_without_session() {
    let session =
        std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir());
    if session
        || std::env::var_os("WAYLAND_DISPLAY").is_some()
        || std::env::var_os("NODEVICE_SELECT").is_some()
    {
        return;
    }
    // SAFETY: called first in `main`, before any thread exists, so nothing reads or writes the
    // environment at the same time.
    unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
}

/// Gives the memory the allocator holds free back to the system. glibc keeps freed memory
/// in its per-thread arenas, so a burst of live clients leaves its high-water mark behind in
/// the process's size long after the clients have gone.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)]
pub fn release_free_memory() {
    // SAFETY: `malloc_trim` takes a size to keep and works on the allocator's own state
    // under its own locks; it touches no memory of ours.
    let _ = unsafe { libc::malloc_trim(0) };
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub fn release_free_memory() {}

/// Locks the process's current and future memory into RAM.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn lock_memory() -> Result<(), String> {
    // SAFETY: `mlockall` takes only flags and touches no memory of ours.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().to_string())
    }
}

#[cfg(not(target_os = "linux"))]
pub fn lock_memory() -> Result<(), String> {
    Err("memory locking is only available on Linux".into())
}

/// Sets the calling thread's timer slack to the minimum, so that its timed waits (a tick's
/// sleep, a transport's readiness wait until the link emulation's next release) end when
/// asked instead of up to 50 µs later. Best effort.
pub fn precise_timers() {
    #[cfg(target_os = "linux")]
    let _ = nix::sys::prctl::set_timerslack(1);
}

/// Waits for tick deadlines on the daemon's clock.
#[derive(Debug)]
pub struct Pacer {
    mode: WaitMode,
    spin_margin_us: u64,
    idle_hold: Option<CpuIdleHold>,
    /// CLOCK_MONOTONIC at the daemon clock's zero, so its deadlines can be slept to directly.
    #[cfg(target_os = "linux")]
    zero: nix::sys::time::TimeSpec,
}

impl Pacer {
    /// A pacer for the calling thread; with `Sleep`, the thread's timer slack is set to the
    /// minimum, so that the kernel does not defer its wake-ups by the default 50 µs, and
    /// `idle_hold` keeps the CPU it sleeps on shallow ([`CpuIdle::ShallowControlCpu`]; the
    /// spinning loop never idles, so it holds nothing).
    pub fn new(
        mode: WaitMode,
        spin_margin_us: u64,
        idle_hold: Option<CpuIdleHold>,
        clock: &impl wire::Clock,
    ) -> Self {
        if mode == WaitMode::Sleep {
            precise_timers();
        }
        #[cfg(target_os = "linux")]
        let zero = {
            use nix::sys::time::TimeValLike as _;
            let now = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
                .unwrap_or_else(|_| nix::sys::time::TimeSpec::new(0, 0));
            now - nix::sys::time::TimeSpec::microseconds(clock.now_us() as i64)
        };
        Self {
            mode,
            spin_margin_us,
            idle_hold,
            #[cfg(target_os = "linux")]
            zero,
        }
    }

    /// Returns at `deadline_us` on `clock` or just after; never before.
    pub fn wait_until(&mut self, clock: &impl wire::Clock, deadline_us: u64) {
        match self.mode {
            WaitMode::Spin => {
                let now = clock.now_us();
                if deadline_us > now + 300 {
                    std::thread::sleep(std::time::Duration::from_micros(deadline_us - now - 300));
                }
            }
            WaitMode::Sleep => {
                // The deadline is a tick from now at most: time enough to renew the hold by,
                // without reading the clock once more.
                if let Some(hold) = &mut self.idle_hold {
                    hold.follow_here(deadline_us);
                }
                self.sleep_until(clock, deadline_us.saturating_sub(self.spin_margin_us));
                // A busy spin, never a yield: a yield hands the core to whatever else is
                // runnable (the window's software rendering) for up to a scheduler tick.
                while clock.now_us() < deadline_us {
                    std::hint::spin_loop();
                }
                return;
            }
        }
        while clock.now_us() < deadline_us {
            std::thread::yield_now();
        }
    }

    #[cfg(target_os = "linux")]
    fn sleep_until(&self, _clock: &impl wire::Clock, t_us: u64) {
        use nix::sys::time::TimeValLike as _;
        let at = self.zero + nix::sys::time::TimeSpec::microseconds(t_us as i64);
        // EINTR (a signal) only ends the sleep early; the caller's spin covers the rest.
        let _ = nix::time::clock_nanosleep(
            nix::time::ClockId::CLOCK_MONOTONIC,
            nix::time::ClockNanosleepFlags::TIMER_ABSTIME,
            &at,
        );
    }

    #[cfg(not(target_os = "linux"))]
    fn sleep_until(&self, clock: &impl wire::Clock, t_us: u64) {
        let now = clock.now_us();
        if t_us > now {
            std::thread::sleep(std::time::Duration::from_micros(t_us - now));
        }
    }
}

/// CPU time (user + system, seconds) each of this process's threads has used, by thread
/// name; threads of one name are summed. Empty where `/proc` is not available.
pub fn thread_cpu_s() -> std::collections::BTreeMap<String, f64> {
    let mut out = std::collections::BTreeMap::new();
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return out;
    };
    let ticks_per_s = clock_ticks_per_s();
    for task in tasks.flatten() {
        let dir = task.path();
        let (Ok(name), Ok(stat)) = (
            std::fs::read_to_string(dir.join("comm")),
            std::fs::read_to_string(dir.join("stat")),
        ) else {
            continue;
        };
        // Fields after the parenthesised name: state is the 3rd field, utime the 14th and
        // stime the 15th (proc(5)); the name itself may hold spaces.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let tick = |k: usize| fields.get(k).and_then(|v| v.parse::<f64>().ok());
        if let (Some(u), Some(s)) = (tick(11), tick(12)) {
            *out.entry(name.trim().to_owned()).or_insert(0.0) += (u + s) / ticks_per_s;
        }
    }
    out
}

#[cfg(target_os = "linux")]
fn clock_ticks_per_s() -> f64 {
    nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK)
        .ok()
        .flatten()
        .map_or(100.0, |t| t as f64)
}

#[cfg(not(target_os = "linux"))]
fn clock_ticks_per_s() -> f64 {
    100.0
}

/// Each thread's share of one core (percent) between two [`thread_cpu_s`] readings taken
/// `elapsed_s` apart.
pub fn cpu_percent(
    before: &std::collections::BTreeMap<String, f64>,
    after: &std::collections::BTreeMap<String, f64>,
    elapsed_s: f64,
) -> std::collections::BTreeMap<String, f64> {
    after
        .iter()
        .map(|(name, t)| {
            let used = t - before.get(name).copied().unwrap_or(0.0);
            (name.clone(), 100.0 * used / elapsed_s.max(1e-9))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's slice as the kernel reports it, ns.
    #[cfg(target_os = "linux")]
    #[allow(unsafe_code)]
    fn slice_ns() -> u64 {
        let mut attr: libc::sched_attr = unsafe { std::mem::zeroed() };
        // SAFETY: the kernel writes at most `size` bytes into `attr`; pid 0 is this thread.
        let rc = unsafe {
            libc::syscall(
                libc::SYS_sched_getattr,
                0,
                &mut attr,
                size_of::<libc::sched_attr>() as u32,
                0,
            )
        };
        assert_eq!(rc, 0, "{}", std::io::Error::last_os_error());
        attr.sched_runtime
    }

    /// Linux 6.12 or later, which keeps a fair thread's slice.
    fn kernel_keeps_slices() -> bool {
        let release = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
        let mut v = release
            .trim()
            .split(['.', '-'])
            .map(|p| p.parse::<u32>().unwrap_or(0));
        (v.next().unwrap_or(0), v.next().unwrap_or(0)) >= (6, 12)
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn the_control_threads_short_slice_is_the_kernels_for_that_thread_only() {
        if !kernel_keeps_slices() {
            eprintln!("skipped: this kernel does not keep a fair thread's slice");
            return;
        }
        let default_ns = slice_ns();
        let (asked, other) = std::thread::scope(|s| {
            let asked = s.spawn(|| {
                short_slice(150).unwrap();
                slice_ns()
            });
            let other = s.spawn(slice_ns);
            (asked.join().unwrap(), other.join().unwrap())
        });
        assert_eq!(asked, 150_000);
        assert_eq!(other, default_ns, "another thread's slice changed");
        assert_ne!(default_ns, 150_000);
    }

    #[test]
    fn the_pacer_never_returns_before_the_deadline() {
        use wire::Clock as _;
        let clock = wire::MonotonicClock::new();
        for mode in [WaitMode::Sleep, WaitMode::Spin] {
            let mut pacer = Pacer::new(mode, 0, None, &clock);
            for k in 1..=20u64 {
                let deadline = clock.now_us() + 500 * k;
                pacer.wait_until(&clock, deadline);
                assert!(clock.now_us() >= deadline, "{mode:?} woke early");
            }
        }
    }

    #[test]
    fn a_busy_thread_shows_in_its_cpu_share() {
        let before = thread_cpu_s();
        let start = std::time::Instant::now();
        let busy = std::thread::Builder::new()
            .name("vcr-test-busy".into())
            .spawn(|| {
                let t = std::time::Instant::now();
                let mut x = 0u64;
                while t.elapsed() < std::time::Duration::from_millis(300) {
                    x = x.wrapping_add(1);
                }
                // Still alive when the second reading is taken.
                std::thread::sleep(std::time::Duration::from_millis(200));
                x
            })
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(400));
        let after = thread_cpu_s();
        let _ = busy.join();
        let share = cpu_percent(&before, &after, start.elapsed().as_secs_f64());
        // 300 ms of spinning in about 400 ms: well above zero however loaded the machine is.
        assert!(
            share.get("vcr-test-busy").copied().unwrap_or(0.0) > 5.0,
            "{share:?}"
        );
    }

    #[test]
    fn out_of_range_priorities_are_refused_before_the_system_is_asked() {
        assert!(set_fifo_priority(0).unwrap_err().contains("outside"));
        assert!(set_fifo_priority(100).unwrap_err().contains("outside"));
    }
}
