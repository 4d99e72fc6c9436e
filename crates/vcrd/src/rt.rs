//! Real-time settings where the system allows them: SCHED_FIFO for the control thread and
//! locked memory (no page faults in the loop). Each returns why it could not apply, so the
//! daemon warns and carries on at normal priority.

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_priorities_are_refused_before_the_system_is_asked() {
        assert!(set_fifo_priority(0).unwrap_err().contains("outside"));
        assert!(set_fifo_priority(100).unwrap_err().contains("outside"));
    }
}
