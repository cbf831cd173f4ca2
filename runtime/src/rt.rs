//! Real-time setup of a process and its threads: memory locking, SCHED_FIFO,
//! CPU pinning and timer slack.
//!
//! Everything here runs at start, never on the hot path.

use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};

use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
};

/// How hard to insist on real-time scheduling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RtMode {
    /// Take what the OS grants and report it.
    #[default]
    Auto,
    /// Require everything requested; fail naming what was refused.
    On,
    /// Change nothing.
    Off,
}

/// `RtMode::from_str` failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid real-time mode {0:?}: expected one of auto, on, off")]
pub struct ParseRtModeError(pub String);

impl FromStr for RtMode {
    type Err = ParseRtModeError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "on" => Ok(Self::On),
            "off" => Ok(Self::Off),
            _ => Err(ParseRtModeError(s.to_owned())),
        }
    }
}

impl fmt::Display for RtMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Auto => "auto",
            Self::On => "on",
            Self::Off => "off",
        })
    }
}

/// What a thread asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtRequest {
    /// SCHED_FIFO priority, 1..=99.
    pub priority: u8,
    /// CPU to pin the thread to, if any.
    pub cpu: Option<usize>,
}

/// What a thread got. Built at setup (the `notes` vector allocates).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtGranted {
    /// SCHED_FIFO priority in effect, if FIFO was granted.
    pub fifo_priority: Option<u8>,
    /// CPU the thread is pinned to, if pinning was granted.
    pub cpu: Option<usize>,
    /// Whether the process's memory is locked ([`lock_memory`] succeeded).
    pub memory_locked: bool,
    /// One line per thing refused or skipped.
    pub notes: Vec<String>,
}

impl fmt::Display for RtGranted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.fifo_priority {
            Some(p) => write!(f, "SCHED_FIFO {p}")?,
            None => f.write_str("SCHED_OTHER")?,
        }
        match self.cpu {
            Some(c) => write!(f, ", pinned to CPU {c}")?,
            None => f.write_str(", not pinned")?,
        }
        f.write_str(if self.memory_locked {
            ", memory locked"
        } else {
            ", memory not locked"
        })?;
        if !self.notes.is_empty() {
            write!(f, " ({})", self.notes.join("; "))?;
        }
        Ok(())
    }
}

/// A real-time request was refused (in [`RtMode::On`]) or was invalid.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RtError {
    /// The priority is outside 1..=99.
    #[error("SCHED_FIFO priority {0} is out of range 1..=99")]
    InvalidPriority(u8),
    /// `pthread_setschedparam(SCHED_FIFO)` failed.
    #[error(
        "SCHED_FIFO priority {priority} refused: {reason}; run as root or grant CAP_SYS_NICE / an RT budget"
    )]
    Fifo {
        /// Requested priority.
        priority: u8,
        /// OS error text.
        reason: String,
    },
    /// `sched_setaffinity` failed.
    #[error("pinning to CPU {cpu} refused: {reason}")]
    Affinity {
        /// Requested CPU.
        cpu: usize,
        /// OS error text.
        reason: String,
    },
    /// `prctl(PR_SET_TIMERSLACK)` failed.
    #[error("timer slack 1 ns refused: {0}")]
    TimerSlack(String),
    /// `mlockall` failed.
    #[error(
        "mlockall(MCL_CURRENT|MCL_FUTURE) refused: {0}; run as root, grant CAP_IPC_LOCK or raise RLIMIT_MEMLOCK"
    )]
    MemoryLock(String),
}

static MEMORY_LOCKED: AtomicBool = AtomicBool::new(false);

/// Human text for an errno value, e.g. "Operation not permitted (EPERM)".
pub(crate) fn errno_text(errno: i32) -> String {
    let text = std::io::Error::from_raw_os_error(errno).to_string();
    let text = match text.find(" (os error") {
        Some(i) => text[..i].to_owned(),
        None => text,
    };
    let name = match errno {
        libc::EPERM => "EPERM",
        libc::EINVAL => "EINVAL",
        libc::ESRCH => "ESRCH",
        libc::ENOMEM => "ENOMEM",
        libc::EAGAIN => "EAGAIN",
        libc::EFAULT => "EFAULT",
        _ => return format!("{text} (errno {errno})"),
    };
    format!("{text} ({name})")
}

fn last_errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// Locks all current and future pages of the process (`mlockall`).
/// Returns whether memory is locked. `Off` does nothing; `Auto` reports a
/// refusal as `Ok(false)`; `On` returns it as an error.
///
/// Also tells glibc's allocator never to give memory back to the kernel nor
/// to serve allocations with fresh `mmap`s: with `MCL_FUTURE` every new page
/// is faulted in and locked on the spot, so a heap that shrinks and regrows
/// would pay page faults inside the frame (measured here: 5–10 µs on a
/// publish whose loan allocates).
pub fn lock_memory(mode: RtMode) -> Result<bool, RtError> {
    if mode == RtMode::Off {
        return Ok(false);
    }
    // SAFETY: mallopt takes two integers and only changes allocator tunables.
    unsafe {
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_MMAP_MAX, 0);
    }
    // SAFETY: mlockall takes flags only and has no memory-safety preconditions.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        MEMORY_LOCKED.store(true, Ordering::Relaxed);
        return Ok(true);
    }
    let reason = errno_text(last_errno());
    match mode {
        RtMode::On => Err(RtError::MemoryLock(reason)),
        _ => Ok(false),
    }
}

/// Whether [`lock_memory`] has succeeded in this process.
pub fn memory_locked() -> bool {
    MEMORY_LOCKED.load(Ordering::Relaxed)
}

/// Returns the calling thread to normal scheduling (SCHED_OTHER), e.g. once
/// an executor has run its last frame: what it does next (reports, files,
/// closing ports) must not hold its core against the executors of the run
/// that share the core at lower priorities and still run that frame.
/// Does nothing to a thread that is not real-time.
pub fn leave_real_time() -> Result<(), String> {
    use thread_priority::{NormalThreadSchedulePolicy, ThreadPriority as P};
    let policy = thread_priority::thread_schedule_policy().map_err(|e| e.to_string())?;
    if !matches!(policy, ThreadSchedulePolicy::Realtime(_)) {
        return Ok(());
    }
    thread_priority::set_thread_priority_and_policy(
        thread_priority::thread_native_id(),
        // Nice 0.
        P::Os(thread_priority::ThreadPriorityOsValue::default()),
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(errno) => errno_text(errno),
        other => other.to_string(),
    })
}

fn set_fifo(priority: u8) -> Result<(), String> {
    let value = ThreadPriorityValue::try_from(priority).map_err(|e| e.to_string())?;
    thread_priority::set_thread_priority_and_policy(
        thread_priority::thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(errno) => errno_text(errno),
        other => other.to_string(),
    })
}

/// Spawns `f` on a thread named `name` for work off the real-time path (a
/// writer, a status line), at normal scheduling (SCHED_OTHER) and free to
/// run on every online CPU.
///
/// Linux threads inherit their creator's policy, priority and affinity: a
/// writer that an executor spawns after its real-time set-up would
/// otherwise run at the executor's SCHED_FIFO priority on its core. Each of
/// its wake-ups would then preempt every lower-priority executor there, and
/// while it writes, the executor's own wake-up would wait (a FIFO thread
/// does not preempt one of equal priority). The new thread's scheduling is
/// set before this returns. If the kernel refuses it, the error comes back
/// and the thread, already started, runs `f` with what it inherited.
pub fn spawn_off_real_time<F, T>(name: &str, f: F) -> std::io::Result<std::thread::JoinHandle<T>>
where
    F: FnOnce() -> T + Send + 'static,
    T: Send + 'static,
{
    use std::os::unix::thread::JoinHandleExt;
    let handle = std::thread::Builder::new().name(name.into()).spawn(f)?;
    let t = handle.as_pthread_t();
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `t` is a live thread (its handle is held); `param` is valid.
    let rc = unsafe { libc::pthread_setschedparam(t, libc::SCHED_OTHER, &param) };
    if rc != 0 {
        return Err(std::io::Error::other(format!(
            "thread {name}: cannot set normal scheduling: {}",
            errno_text(rc)
        )));
    }
    // SAFETY: an all-zero cpu_set_t is the empty set.
    let mut all: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: sysconf takes a constant and has no preconditions.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
    for cpu in 0..online.min(libc::CPU_SETSIZE as usize) {
        // SAFETY: `cpu` < CPU_SETSIZE, so the bit is inside `all`.
        unsafe { libc::CPU_SET(cpu, &mut all) };
    }
    // SAFETY: `t` is live, `all` a valid cpu_set_t of the size passed. CPUs
    // a cpuset forbids are left out by the kernel.
    let rc = unsafe { libc::pthread_setaffinity_np(t, size_of::<libc::cpu_set_t>(), &all) };
    if rc != 0 {
        return Err(std::io::Error::other(format!(
            "thread {name}: cannot free its CPU affinity: {}",
            errno_text(rc)
        )));
    }
    Ok(handle)
}

/// Pins the calling thread to `cpu`.
pub fn pin_current_thread(cpu: usize) -> Result<(), String> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(errno_text(libc::EINVAL));
    }
    // SAFETY: an all-zero cpu_set_t is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `cpu` < CPU_SETSIZE was checked above, so the bit is inside `set`.
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: `set` is a valid cpu_set_t of the size passed; pid 0 = calling thread.
    let rc = unsafe { libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(errno_text(last_errno()))
    }
}

fn set_timer_slack_1ns() -> Result<(), String> {
    // SAFETY: PR_SET_TIMERSLACK takes an integer argument only.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(errno_text(last_errno()))
    }
}

/// Applies `request` to the calling thread: SCHED_FIFO priority, CPU affinity,
/// 1 ns timer slack. See [`RtMode`] for how refusals are handled.
pub fn apply_to_current_thread(mode: RtMode, request: &RtRequest) -> Result<RtGranted, RtError> {
    let mut granted = RtGranted {
        memory_locked: memory_locked(),
        ..RtGranted::default()
    };
    if mode == RtMode::Off {
        granted.notes.push("real-time setup off".to_owned());
        return Ok(granted);
    }
    if !(1..=99).contains(&request.priority) {
        return Err(RtError::InvalidPriority(request.priority));
    }
    let strict = mode == RtMode::On;

    match set_fifo(request.priority) {
        Ok(()) => granted.fifo_priority = Some(request.priority),
        Err(reason) => {
            let err = RtError::Fifo {
                priority: request.priority,
                reason,
            };
            if strict {
                return Err(err);
            }
            granted.notes.push(err.to_string());
        }
    }
    if let Some(cpu) = request.cpu {
        match pin_current_thread(cpu) {
            Ok(()) => granted.cpu = Some(cpu),
            Err(reason) => {
                let err = RtError::Affinity { cpu, reason };
                if strict {
                    return Err(err);
                }
                granted.notes.push(err.to_string());
            }
        }
    }
    if let Err(reason) = set_timer_slack_1ns() {
        let err = RtError::TimerSlack(reason);
        if strict {
            return Err(err);
        }
        granted.notes.push(err.to_string());
    }
    if !granted.memory_locked {
        granted
            .notes
            .push("lock_memory was not called or was refused".to_owned());
    }
    Ok(granted)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_leaves_real_time_scheduling() {
        std::thread::spawn(|| {
            let req = RtRequest {
                priority: 10,
                cpu: None,
            };
            // Only root may ask for SCHED_FIFO; the test then checks the
            // way back, and elsewhere that leaving is a no-op.
            let fifo = apply_to_current_thread(RtMode::Auto, &req)
                .expect("auto never fails")
                .fifo_priority
                .is_some();
            leave_real_time().expect("leave real time");
            let policy = thread_priority::thread_schedule_policy().expect("policy");
            assert!(
                matches!(policy, ThreadSchedulePolicy::Normal(_)),
                "{policy:?} (SCHED_FIFO granted before: {fifo})"
            );
            leave_real_time().expect("a normal thread stays normal");
        })
        .join()
        .expect("thread");
    }

    /// The calling thread's policy and the CPUs it may run on.
    fn scheduling() -> (ThreadSchedulePolicy, Vec<usize>) {
        let policy = thread_priority::thread_schedule_policy().expect("policy");
        // SAFETY: an all-zero cpu_set_t is the empty set.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        // SAFETY: `set` is a valid cpu_set_t of the size passed.
        let rc = unsafe { libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut set) };
        assert_eq!(rc, 0, "sched_getaffinity");
        let cpus = (0..libc::CPU_SETSIZE as usize)
            // SAFETY: every index is below CPU_SETSIZE.
            .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
            .collect();
        (policy, cpus)
    }

    #[test]
    fn a_thread_spawned_off_real_time_by_a_pinned_fifo_thread_is_normal_and_free() {
        let online = std::thread::available_parallelism().map_or(1, |n| n.get());
        std::thread::spawn(move || {
            let g = apply_to_current_thread(
                RtMode::Auto,
                &RtRequest {
                    priority: 10,
                    cpu: Some(0),
                },
            )
            .expect("auto never fails");
            if g.fifo_priority.is_none() || g.cpu.is_none() || online < 2 {
                // Not root, or one CPU: nothing to inherit that matters.
                return;
            }
            // What Linux does by default: the creator's policy and CPU.
            let inherited = std::thread::spawn(scheduling).join().expect("thread");
            assert!(matches!(inherited.0, ThreadSchedulePolicy::Realtime(_)));
            assert_eq!(inherited.1, vec![0]);
            let (policy, cpus) = spawn_off_real_time("test-off-rt", scheduling)
                .expect("spawned")
                .join()
                .expect("thread");
            assert!(
                matches!(policy, ThreadSchedulePolicy::Normal(_)),
                "{policy:?}"
            );
            assert_eq!(cpus, (0..online).collect::<Vec<_>>());
            // The creator itself is unchanged.
            let me = scheduling();
            assert!(matches!(me.0, ThreadSchedulePolicy::Realtime(_)));
            assert_eq!(me.1, vec![0]);
        })
        .join()
        .expect("thread");
    }

    #[test]
    fn rt_mode_parses_and_rejects() {
        assert_eq!("auto".parse::<RtMode>(), Ok(RtMode::Auto));
        assert_eq!(" ON ".parse::<RtMode>(), Ok(RtMode::On));
        assert_eq!("off".parse::<RtMode>(), Ok(RtMode::Off));
        let err = "fifo".parse::<RtMode>().err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("invalid real-time mode \"fifo\": expected one of auto, on, off")
        );
        assert!("".parse::<RtMode>().is_err());
    }

    #[test]
    fn off_does_nothing() {
        let before = thread_priority::thread_schedule_policy().ok();
        let g = apply_to_current_thread(
            RtMode::Off,
            &RtRequest {
                priority: 80,
                cpu: Some(0),
            },
        );
        let g = g.ok();
        assert!(
            g.as_ref()
                .is_some_and(|g| g.fifo_priority.is_none() && g.cpu.is_none())
        );
        assert_eq!(thread_priority::thread_schedule_policy().ok(), before);
        assert_eq!(lock_memory(RtMode::Off), Ok(false));
    }

    #[test]
    fn invalid_priority_is_an_error() {
        let r = apply_to_current_thread(
            RtMode::Auto,
            &RtRequest {
                priority: 0,
                cpu: None,
            },
        );
        assert_eq!(r, Err(RtError::InvalidPriority(0)));
    }

    #[test]
    fn auto_reports_what_was_granted() {
        // On its own thread so the test harness thread keeps its policy.
        let h = std::thread::spawn(|| {
            apply_to_current_thread(
                RtMode::Auto,
                &RtRequest {
                    priority: 10,
                    cpu: Some(0),
                },
            )
        });
        let g = h.join().ok().and_then(Result::ok);
        assert!(g.is_some());
        if let Some(g) = g {
            println!("auto granted: {g}");
        }
    }

    #[test]
    fn errno_text_names_the_error() {
        assert_eq!(errno_text(libc::EPERM), "Operation not permitted (EPERM)");
    }
}
