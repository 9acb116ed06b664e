//! Real-time scheduling for the thread that keeps a loop's clock: `SCHED_FIFO`,
//! locked memory and optional CPU pinning, applied when the OS allows it.
//!
//! Shared by `aero run` (its control thread, and the SPI clock thread) and
//! `aero-sim-device` (its clock), which both depend on this crate. Only the
//! calling thread becomes real-time: the policy is set with
//! `SCHED_RESET_ON_FORK`, so threads it starts later run normally. Pinning
//! (`--cpu`) is inherited by threads the pinned thread starts.

use std::fmt;

/// `--realtime-priority`'s default: the threaded-interrupt priority, well below the
/// kernel's own watchdogs (99); what `chrt -f 50` gave in docs/daemon.md.
pub const DEFAULT_PRIORITY: i32 = 50;
/// The `SCHED_FIFO` priorities Linux accepts.
pub const PRIORITY_RANGE: std::ops::RangeInclusive<i32> = 1..=99;

/// What was asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RealtimeConfig {
    /// Try `SCHED_FIFO` and `mlockall`; without the privilege, warn and go on.
    pub enabled: bool,
    /// `SCHED_FIFO` priority, in [`PRIORITY_RANGE`].
    pub priority: i32,
    /// Fail instead of going on without real-time scheduling (implies `enabled`).
    pub require: bool,
    /// Pin the calling thread to this CPU.
    pub cpu: Option<usize>,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            priority: DEFAULT_PRIORITY,
            require: false,
            cpu: None,
        }
    }
}

/// What took. `applied` is the scheduling policy; memory locking and pinning are
/// reported on their own.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct RealtimeReport {
    pub requested: bool,
    pub applied: bool,
    /// The `SCHED_FIFO` priority in force, when applied.
    pub priority: Option<i32>,
    pub memory_locked: bool,
    /// The CPU the thread is pinned to, when pinning took.
    pub cpu: Option<usize>,
    /// Why something asked for did not take, and how to fix it (one message).
    pub warning: Option<String>,
}

impl RealtimeReport {
    /// A few characters for a status line: `RT 50`, `RT 50 (no mlock)`, `no RT`, or empty
    /// when not asked for.
    pub fn tag(&self) -> String {
        match (self.requested, self.applied, self.priority) {
            (false, _, _) => String::new(),
            (true, true, Some(p)) if self.memory_locked => format!("RT {p}"),
            (true, true, Some(p)) => format!("RT {p} (no mlock)"),
            _ => "no RT".into(),
        }
    }
}

impl RealtimeReport {
    /// Logs the outcome once: the warning naming the fix when something asked for
    /// did not take, else what took (nothing when nothing was asked).
    pub fn log(&self) {
        if let Some(w) = &self.warning {
            tracing::warn!("{w}");
        } else if self.requested || self.cpu.is_some() {
            tracing::info!("real-time: {self}");
        }
    }
}

impl fmt::Display for RealtimeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if !self.requested && self.cpu.is_none() {
            return f.write_str("normal scheduling");
        }
        match (self.applied, self.priority) {
            (true, Some(p)) => write!(f, "SCHED_FIFO priority {p}")?,
            _ => f.write_str("normal scheduling (real-time not available)")?,
        }
        f.write_str(if self.memory_locked {
            ", memory locked"
        } else {
            ", memory not locked"
        })?;
        if let Some(c) = self.cpu {
            write!(f, ", pinned to CPU {c}")?;
        }
        Ok(())
    }
}

/// A request that cannot be honoured: a bad value, or `require` without the privilege.
#[derive(Debug, thiserror::Error)]
pub enum RealtimeError {
    #[error("--realtime-priority {0} is out of range [1, 99]")]
    Priority(i32),
    #[error("--cpu {cpu}: this machine has CPUs 0 to {}", .count - 1)]
    Cpu { cpu: usize, count: usize },
    #[error("--realtime-require: {0}")]
    Required(String),
}

/// How to get the privilege, named in every warning and error.
const FIX_SCHED: &str = "run as root, grant CAP_SYS_NICE (`setcap cap_sys_nice,cap_ipc_lock+ep` \
     on the binary) or raise the rtprio limit (`ulimit -r 99`, `rtprio` in \
     /etc/security/limits.conf)";
const FIX_MLOCK: &str = "grant CAP_IPC_LOCK or raise the memlock limit (`ulimit -l unlimited`, \
     `memlock` in /etc/security/limits.conf)";

/// Makes the calling thread real-time as far as `cfg` asks and the OS allows.
///
/// Best effort unless `cfg.require`: what cannot be done is described in
/// [`RealtimeReport::warning`] for the caller to log once. Errors only for a bad
/// value, or when `require` cannot be met.
pub fn apply(cfg: &RealtimeConfig) -> Result<RealtimeReport, RealtimeError> {
    if !PRIORITY_RANGE.contains(&cfg.priority) {
        return Err(RealtimeError::Priority(cfg.priority));
    }
    let count = cpu_count();
    if let Some(cpu) = cfg.cpu
        && cpu >= count
    {
        return Err(RealtimeError::Cpu { cpu, count });
    }
    let requested = cfg.enabled || cfg.require;
    let mut report = RealtimeReport {
        requested,
        ..RealtimeReport::default()
    };
    let mut problems = Vec::new();
    if requested {
        match os::set_fifo(cfg.priority) {
            Ok(()) => {
                report.applied = true;
                report.priority = Some(cfg.priority);
            }
            Err(e) => problems.push(format!(
                "no SCHED_FIFO priority {} ({e}): {FIX_SCHED}",
                cfg.priority
            )),
        }
        match os::lock_memory() {
            Ok(()) => report.memory_locked = true,
            Err(e) => problems.push(format!("memory not locked ({e}): {FIX_MLOCK}")),
        }
    }
    if let Some(cpu) = cfg.cpu {
        match os::pin(cpu) {
            Ok(()) => report.cpu = Some(cpu),
            Err(e) => problems.push(format!("not pinned to CPU {cpu} ({e})")),
        }
    }
    if !problems.is_empty() {
        let msg = problems.join("; ");
        if cfg.require {
            return Err(RealtimeError::Required(msg));
        }
        report.warning = Some(format!("real-time: {msg}; running on"));
    }
    Ok(report)
}

fn cpu_count() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

/// A port thread's real-time request (`link.realtime_priority`; 0 asks for nothing):
/// `SCHED_FIFO` for the calling thread and `mlockall` for the process, a warning logged
/// (naming `port`) when either did not take. A page fault on a port's thread is a late
/// sample.
pub fn apply_for_port(port: &str, priority: u8) -> Option<RealtimeReport> {
    if priority == 0 {
        return None;
    }
    match apply(&RealtimeConfig {
        enabled: true,
        priority: i32::from(priority),
        ..RealtimeConfig::default()
    }) {
        Ok(report) => {
            if let Some(w) = &report.warning {
                tracing::warn!(
                    "{port} port thread: {w} (deadlines may be missed on a busy machine; \
                     link.realtime_priority = 0 silences this)"
                );
            }
            Some(report)
        }
        Err(e) => {
            tracing::warn!("{port} port thread: {e}");
            None
        }
    }
}

/// `CLOCK_MONOTONIC` (ns): the clock port threads keep their deadlines on.
pub fn monotonic_ns() -> i64 {
    use nix::time::{ClockId, clock_gettime};
    let t = clock_gettime(ClockId::CLOCK_MONOTONIC).unwrap_or(nix::sys::time::TimeSpec::new(0, 0));
    t.tv_sec() * 1_000_000_000 + t.tv_nsec()
}

/// Sleeps until `at` on [`monotonic_ns`]'s clock (an absolute deadline, so that a late
/// wake-up does not push every later one back).
pub fn sleep_until_ns(at: i64) {
    use nix::errno::Errno;
    use nix::time::{ClockId, ClockNanosleepFlags, clock_nanosleep};
    let t =
        nix::sys::time::TimeSpec::new(at.div_euclid(1_000_000_000), at.rem_euclid(1_000_000_000));
    while let Err(Errno::EINTR) = clock_nanosleep(
        ClockId::CLOCK_MONOTONIC,
        ClockNanosleepFlags::TIMER_ABSTIME,
        &t,
    ) {}
}

#[cfg(target_os = "linux")]
mod os {
    use std::io;

    fn check(rc: libc::c_int) -> io::Result<()> {
        if rc == 0 {
            Ok(())
        } else {
            Err(io::Error::last_os_error())
        }
    }

    /// `SCHED_FIFO` for the calling thread only: with `SCHED_RESET_ON_FORK`,
    /// threads it creates later start with the normal policy.
    pub fn set_fifo(priority: i32) -> io::Result<()> {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: pid 0 is the calling thread; `param` outlives the call.
        check(unsafe {
            libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param)
        })
    }

    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`, only where nothing limits it: with a
    /// finite memlock limit, `MCL_FUTURE` would make a later allocation beyond it
    /// fail (and abort the process) instead of merely paging.
    pub fn lock_memory() -> io::Result<()> {
        if !has_cap(CAP_IPC_LOCK) && !memlock_unlimited() {
            return Err(io::Error::new(
                io::ErrorKind::PermissionDenied,
                "no CAP_IPC_LOCK and a finite memlock limit",
            ));
        }
        // SAFETY: no pointers; affects only this process's paging.
        check(unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) })
    }

    pub fn pin(cpu: usize) -> io::Result<()> {
        // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET stays in bounds
        // because `cpu` was checked against the CPU count (≤ CPU_SETSIZE).
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            check(libc::sched_setaffinity(
                0,
                std::mem::size_of::<libc::cpu_set_t>(),
                &set,
            ))
        }
    }

    const CAP_IPC_LOCK: u32 = 14;

    /// Whether the effective capability set holds `cap` (from /proc, to need no
    /// libcap).
    fn has_cap(cap: u32) -> bool {
        std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find_map(|l| l.strip_prefix("CapEff:"))
                    .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
            })
            .is_some_and(|bits| bits & (1 << cap) != 0)
    }

    fn memlock_unlimited() -> bool {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: `lim` is a valid out-pointer.
        let rc = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) };
        rc == 0 && lim.rlim_cur == libc::RLIM_INFINITY
    }
}

#[cfg(not(target_os = "linux"))]
mod os {
    use std::io;

    fn unsupported() -> io::Result<()> {
        Err(io::Error::new(
            io::ErrorKind::Unsupported,
            "only implemented on Linux",
        ))
    }
    pub fn set_fifo(_: i32) -> io::Result<()> {
        unsupported()
    }
    pub fn lock_memory() -> io::Result<()> {
        unsupported()
    }
    pub fn pin(_: usize) -> io::Result<()> {
        unsupported()
    }
}

/// The command-line flags, the same on `aero run` and `aero-sim-device`.
#[cfg(feature = "clap")]
#[derive(clap::Args, Clone, Debug, Default)]
pub struct RealtimeArgs {
    /// Run the loop's thread SCHED_FIFO with locked memory when the OS allows it
    /// (CAP_SYS_NICE or an rtprio limit); otherwise warn once and run on.
    #[arg(long)]
    pub realtime: bool,
    /// SCHED_FIFO priority with --realtime (1–99).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_PRIORITY,
          value_parser = clap::value_parser!(i32).range(1..=99))]
    pub realtime_priority: i32,
    /// Exit with an error instead of running without real-time scheduling (implies --realtime).
    #[arg(long)]
    pub realtime_require: bool,
    /// Pin the loop's thread to this CPU.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
}

#[cfg(feature = "clap")]
impl RealtimeArgs {
    pub fn config(&self) -> RealtimeConfig {
        RealtimeConfig {
            enabled: self.realtime || self.realtime_require,
            priority: self.realtime_priority,
            require: self.realtime_require,
            cpu: self.cpu,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_are_errors_that_name_the_flag() {
        let e = apply(&RealtimeConfig {
            priority: 0,
            ..RealtimeConfig::default()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("--realtime-priority 0"), "{e}");
        let e = apply(&RealtimeConfig {
            cpu: Some(100_000),
            ..RealtimeConfig::default()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("--cpu 100000"), "{e}");
    }

    #[test]
    fn not_asked_changes_nothing() {
        let r = apply(&RealtimeConfig::default()).unwrap();
        assert_eq!(r, RealtimeReport::default());
        assert_eq!(r.tag(), "");
        assert_eq!(r.to_string(), "normal scheduling");
    }

    #[test]
    fn tag_says_whether_it_took() {
        let mut r = RealtimeReport {
            requested: true,
            ..RealtimeReport::default()
        };
        assert_eq!(r.tag(), "no RT");
        r.applied = true;
        r.priority = Some(50);
        assert_eq!(r.tag(), "RT 50 (no mlock)");
        r.memory_locked = true;
        assert_eq!(r.tag(), "RT 50");
    }
}
