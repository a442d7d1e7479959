//! The operating system's side of time and CPUs: CLOCK_MONOTONIC timestamps shared by all
//! processes, absolute-deadline sleep, CPU time, affinity and scheduling class.

/// A span of `s` seconds as a [`std::time::Duration`], saturating: NaN and negative spans are zero, and a
/// span past what a `Duration` holds is `Duration::MAX` (a user's numbers feed these: a run
/// timeout of t_end / speed must never panic).
pub fn secs(s: f64) -> std::time::Duration {
    if s.is_nan() || s <= 0.0 {
        return std::time::Duration::ZERO;
    }
    std::time::Duration::try_from_secs_f64(s).unwrap_or(std::time::Duration::MAX)
}

/// CLOCK_MONOTONIC now, ns.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid pointer to a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until CLOCK_MONOTONIC reaches `deadline_ns` (clock_nanosleep, TIMER_ABSTIME):
/// no drift, restarts after signals. Returns at once if the deadline has passed.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let r = unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if r != libc::EINTR {
            return;
        }
    }
}

/// Set this thread's timer slack to 1 ns (prctl PR_SET_TIMERSLACK; the default is 50 µs, by
/// which the kernel may delay a timed wake-up to batch it with others). Returns whether set.
pub fn tight_timer_slack() -> bool {
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument; it affects this thread only.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) == 0 }
}

/// CPU time the hypervisor took from this machine's CPUs (all of them, since boot), s: the
/// `steal` column of /proc/stat (USER_HZ = 100 ticks a second); None where it is not there.
pub fn host_steal_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let cpu = stat.lines().find(|l| l.starts_with("cpu "))?;
    let steal: f64 = cpu.split_whitespace().nth(8)?.parse().ok()?;
    Some(steal / 100.0)
}

/// This process's user + system CPU time, s.
pub fn cpu_time_s() -> f64 {
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: valid pointer; RUSAGE_SELF always exists.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// The CPUs this process may run on (its affinity mask), in order.
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set, filled by sched_getaffinity.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

/// Pin this process to one CPU (`sched_setaffinity`). Returns false if the kernel refused
/// (or the CPU does not exist).
pub fn pin_to_cpu(cpu: usize) -> bool {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// Ask for SCHED_FIFO at `priority` for this thread (needs CAP_SYS_NICE or root). Returns
/// whether granted.
pub fn realtime_priority(priority: i32) -> bool {
    set_fifo(priority).is_ok()
}

/// This thread at SCHED_FIFO `prio` with a 1 ns timer slack (`prctl(PR_SET_TIMERSLACK)`):
/// threads it starts later inherit both. The refusal names the limit that refused it.
pub fn fifo_this_thread(prio: i32) -> Result<(), String> {
    set_fifo(prio)?;
    // SAFETY: prctl with an integer argument.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    Ok(())
}

/// This thread at SCHED_FIFO `prio`; the refusal names the limit that refused it.
fn set_fifo(prio: i32) -> Result<(), String> {
    let param = libc::sched_param { sched_priority: prio };
    // SAFETY: the calling thread's own handle and a valid sched_param.
    let r = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if r == 0 {
        return Ok(());
    }
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: a valid rlimit to fill.
    unsafe { libc::getrlimit(libc::RLIMIT_RTPRIO, &mut lim) };
    Err(format!(
        "SCHED_FIFO {prio} refused: {} (RLIMIT_RTPRIO {}, uid {}; needs root, CAP_SYS_NICE or `ulimit -r` ≥ {prio})",
        std::io::Error::from_raw_os_error(r),
        lim.rlim_cur,
        // SAFETY: no arguments, cannot fail.
        unsafe { libc::getuid() }
    ))
}

/// Whether this process may run a thread at SCHED_FIFO `prio` (tried in a thread that ends at
/// once; this one is left as it is). The refusal names the limit.
pub fn may_fifo(prio: i32) -> Result<(), String> {
    std::thread::spawn(move || fifo_this_thread(prio))
        .join()
        .unwrap_or_else(|_| Err("the probe thread panicked".into()))
}

/// `--rt PRIO` in a role: its loop thread (this one) at SCHED_FIFO `prio`, timer slack 1 ns,
/// and the process's memory locked, current and future (`mlockall`): no page fault on the
/// loop's path. Returns what was granted, for the report's layout; the refusal names why.
pub fn enter_realtime(prio: i32) -> Result<String, String> {
    // SAFETY: flags only.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        let e = std::io::Error::last_os_error();
        return Err(format!(
            "mlockall refused: {e} (RLIMIT_MEMLOCK; needs root or CAP_IPC_LOCK)"
        ));
    }
    fifo_this_thread(prio)?;
    Ok(format!("SCHED_FIFO {prio}, mlockall, timer slack 1 ns"))
}

/// Whether SIGINT or SIGTERM arrived since the last call (iceoryx2's handler, the one its
/// WaitSet answers to; the first call installs it). Roles call it at start-up, so that a
/// termination request before their first wait is a clean exit rather than the default death.
pub fn termination_requested() -> bool {
    iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
}

extern "C" fn hangup_as_terminate(_: libc::c_int) {
    // SAFETY: getpid and kill are async-signal-safe; iceoryx2's handler takes the SIGTERM.
    unsafe { libc::kill(libc::getpid(), libc::SIGTERM) };
}

/// What a process of the loop says when it touches shared memory that is not there.
const SHM_FULL: &[u8] = b"kairos: shared memory full: a page of the run's shared memory could not be had (SIGBUS); free space in /dev/shm or make it larger\n";

extern "C" fn shared_memory_full(_: libc::c_int) {
    // SAFETY: write and _exit are async-signal-safe; returning would fault again.
    unsafe {
        libc::write(2, SHM_FULL.as_ptr().cast(), SHM_FULL.len());
        libc::_exit(1);
    }
}

/// Install the termination handling of a process of the loop: iceoryx2's handler for SIGINT
/// and SIGTERM (what its WaitSet answers), SIGHUP (a closed terminal) as SIGTERM (iceoryx2
/// leaves SIGHUP at its default, death, which left the run's files behind), and SIGBUS — what
/// a tmpfs /dev/shm too small for the run's segments gives on first touch — as one line and
/// exit 1 rather than a death by signal 7.
pub fn handle_termination() {
    let _ = termination_requested();
    // SAFETY: installing handlers that only call async-signal-safe functions.
    unsafe {
        libc::signal(libc::SIGHUP, hangup_as_terminate as *const () as libc::sighandler_t);
        libc::signal(libc::SIGBUS, shared_memory_full as *const () as libc::sighandler_t);
    }
}

#[cfg(test)]
mod secs_tests {
    use super::secs;
    use std::time::Duration;

    #[test]
    fn secs_saturates_instead_of_panicking() {
        assert_eq!(secs(1.5), Duration::from_millis(1500));
        assert_eq!(secs(f64::NAN), Duration::ZERO);
        assert_eq!(secs(-3.0), Duration::ZERO);
        assert_eq!(secs(0.3 / 1e-300), Duration::MAX);
        assert_eq!(secs(f64::INFINITY), Duration::MAX);
    }
}
