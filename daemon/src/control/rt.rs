//! Real-time set-up of the control thread: SCHED_FIFO, CPU affinity, `mlockall`, and the absolute-deadline sleep.
//!
//! Why `libc` and not a safe wrapper: the three calls (`sched_setscheduler`, `sched_setaffinity`, `mlockall`) and
//! `clock_nanosleep(TIMER_ABSTIME)` are single syscalls with plain-integer arguments; `rustix` (already in the tree
//! for the clock) has no `sched_setscheduler`, and `libc` is already a dependency of every crate here.

use std::fmt;

use hvla_drivers::time::MonoTime;

/// What the real-time set-up asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RtRequest {
    /// SCHED_FIFO priority (1–99).
    pub priority: i32,
    /// Pin the calling thread to this core.
    pub cpu: Option<usize>,
    /// Lock the current address space (after the weights are loaded: MCL_CURRENT only).
    pub lock_memory: bool,
}

/// One step of the set-up that failed, with the OS error and what to do.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RtError {
    /// `sched_setscheduler`, `sched_setaffinity` or `mlockall`.
    pub step: &'static str,
    /// errno's text.
    pub os_error: String,
}

impl fmt::Display for RtError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "real-time set-up failed at {}: {}. Grant the capability (e.g. `sudo setcap cap_sys_nice,cap_ipc_lock+ep \
             $(which hvla)`, or rtprio/memlock limits in /etc/security/limits.conf), or run with --no-rt (jitter is \
             then reported as non-RT)",
            self.step, self.os_error
        )
    }
}

impl std::error::Error for RtError {}

fn last_os_error(step: &'static str) -> RtError {
    RtError { step, os_error: std::io::Error::last_os_error().to_string() }
}

/// Applies `request` to the calling thread (and, for `mlockall`, the process). Start-up only.
pub fn apply(request: &RtRequest) -> Result<(), RtError> {
    if let Some(cpu) = request.cpu {
        // SAFETY: `set` is a plain-old-data bitmask zeroed before use; CPU_SET writes inside it for any cpu below
        // CPU_SETSIZE (checked); sched_setaffinity reads exactly size_of::<cpu_set_t>() bytes from it.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu >= libc::CPU_SETSIZE as usize {
                return Err(RtError { step: "sched_setaffinity", os_error: format!("cpu {cpu} is out of range") });
            }
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc != 0 {
            return Err(last_os_error("sched_setaffinity"));
        }
    }
    let param = libc::sched_param { sched_priority: request.priority };
    // SAFETY: `param` is a valid sched_param that outlives the call; pid 0 is the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Err(last_os_error("sched_setscheduler"));
    }
    if request.lock_memory {
        // SAFETY: mlockall takes flags only and touches no memory of ours.
        if unsafe { libc::mlockall(libc::MCL_CURRENT) } != 0 {
            return Err(last_os_error("mlockall"));
        }
    }
    Ok(())
}

/// Puts another thread of this process (a bus's RX thread) on SCHED_FIFO at `priority`. Start-up only.
///
/// SPEC section 2 runs every RX thread one below the control thread: a frame is then stamped and queued as soon
/// as it arrives, ahead of every non-real-time thread, yet never preempts the tick that drains it.
pub fn raise_thread(thread: std::os::unix::thread::RawPthread, priority: i32) -> Result<(), RtError> {
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: `thread` is the handle of a live thread (the caller holds the bus that joins it on drop); `param`
    // is a valid sched_param that outlives the call.
    let rc = unsafe { libc::pthread_setschedparam(thread as libc::pthread_t, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        return Err(RtError {
            step: "pthread_setschedparam (bus RX thread)",
            os_error: std::io::Error::from_raw_os_error(rc).to_string(),
        });
    }
    Ok(())
}

/// A thread's scheduling policy and priority (`SCHED_FIFO` = 1, `SCHED_OTHER` = 0), for pre-flight and tests.
pub fn thread_policy(thread: std::os::unix::thread::RawPthread) -> Result<(i32, i32), RtError> {
    let mut policy = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `thread` is a live thread's handle (as in `raise_thread`); both out-pointers are valid locals.
    let rc = unsafe { libc::pthread_getschedparam(thread as libc::pthread_t, &mut policy, &mut param) };
    if rc != 0 {
        return Err(RtError {
            step: "pthread_getschedparam",
            os_error: std::io::Error::from_raw_os_error(rc).to_string(),
        });
    }
    Ok((policy, param.sched_priority))
}

/// Sleeps until `deadline` on CLOCK_MONOTONIC (absolute, so a late wake-up does not shift later deadlines).
/// Returns at once if the deadline has passed. Allocation-free; interrupted sleeps resume.
pub fn sleep_until(deadline: MonoTime) {
    let ns = deadline.as_nanos();
    let ts = libc::timespec { tv_sec: (ns / 1_000_000_000) as libc::time_t, tv_nsec: (ns % 1_000_000_000) as _ };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if rc != libc::EINTR {
            return;
        }
    }
}
