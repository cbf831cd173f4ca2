//! The child's end of the supervisor protocol, shared by `run --processes`
//! task processes and `hil` children: the child prints `READY` once its
//! ports exist (or `FAILED <why>` if they could not be made) and waits for
//! `START <t0>` (CLOCK_MONOTONIC ns of tick 0); `STOP <tick>` stops it
//! before that tick.
//!
//! The supervisor holds the only write end of the child's stdin (pipes are
//! close-on-exec, so no other child inherits it). A stdin that closes before
//! any `STOP` therefore means the supervisor died, even by `kill -9`: the
//! child stops at once ([`Link::orphaned`]), keeps its records, says so in
//! one line on stderr and exits with [`ORPHANED_EXIT`]. Lines to the
//! supervisor go through [`tell`], which never panics: a closed stdout (the
//! supervisor is gone) is not an error of the child.
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread, lock_memory};

use super::RunError;

/// Exit status of a child whose supervisor went away.
pub const ORPHANED_EXIT: i32 = 3;

/// Writes one line to the supervisor (stdout) and flushes it; `false` when
/// it cannot be written (the supervisor is gone). Never panics.
pub fn tell(line: std::fmt::Arguments<'_>) -> bool {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}").and_then(|()| out.flush()).is_ok()
}

/// Writes one line to stderr, ignoring a closed stderr. Never panics. The
/// line goes out in one write: children that share the supervisor's stderr
/// do not interleave their lines.
pub fn complain(line: std::fmt::Arguments<'_>) {
    let line = format!("{line}\n");
    let _ = std::io::stderr().lock().write_all(line.as_bytes());
}

/// The child's end of the supervisor protocol.
#[derive(Debug)]
pub struct Link {
    /// Stop before this tick (`u64::MAX` until told).
    pub stop_at: Arc<AtomicU64>,
    orphaned: Arc<AtomicBool>,
    start: mpsc::Receiver<u64>,
}

impl Link {
    /// Starts the stdin reader thread.
    pub fn open() -> std::io::Result<Self> {
        let stop_at = Arc::new(AtomicU64::new(u64::MAX));
        let orphaned = Arc::new(AtomicBool::new(false));
        let (tx, start) = mpsc::channel();
        let (stop, gone) = (Arc::clone(&stop_at), Arc::clone(&orphaned));
        std::thread::Builder::new()
            .name("armada-link".into())
            .spawn(move || {
                let mut told_to_stop = false;
                for line in std::io::stdin().lock().lines() {
                    let Ok(line) = line else { break };
                    let mut it = line.split_whitespace();
                    match (it.next(), it.next().and_then(|v| v.parse::<u64>().ok())) {
                        (Some("START"), Some(t0)) => {
                            let _ = tx.send(t0);
                        }
                        (Some("STOP"), Some(k)) => {
                            told_to_stop = true;
                            stop.store(k, Ordering::SeqCst);
                            // Before START: the run is called off.
                            let _ = tx.send(0);
                        }
                        _ => {}
                    }
                }
                if !told_to_stop {
                    // Closed without a STOP: the supervisor is gone. Stop now.
                    gone.store(true, Ordering::SeqCst);
                    stop.store(0, Ordering::SeqCst);
                }
                let _ = tx.send(0);
            })?;
        Ok(Self {
            stop_at,
            orphaned,
            start,
        })
    }

    /// Whether the supervisor went away without telling this child to stop.
    pub fn orphaned(&self) -> bool {
        self.orphaned.load(Ordering::SeqCst)
    }

    /// Says `READY` and waits for `START <t0>`.
    pub fn ready(&self) -> Option<u64> {
        tell(format_args!("READY"));
        // 0: called off (STOP, or the supervisor went away) before START.
        self.start
            .recv_timeout(Duration::from_secs(60))
            .ok()
            .filter(|&t0| t0 != 0)
    }

    /// Reports the set-up: `READY` and the start time, or `FAILED <why>`
    /// (the supervisor then calls the run off) and `None`.
    pub fn report(&self, setup: Result<(), String>) -> Option<u64> {
        match setup {
            Ok(()) => self.ready(),
            Err(why) => {
                tell(format_args!("FAILED {}", why.replace('\n', " ")));
                None
            }
        }
    }

    /// Whether to stop before tick `k`.
    pub fn stopped(&self, k: u64) -> bool {
        k >= self.stop_at.load(Ordering::Relaxed)
    }
}

/// Locks memory and makes this thread the child's real-time executor on
/// `cpu` at `priority`, then tells the supervisor what the host granted (`RT …`).
pub fn setup_rt(rt: RtMode, cpu: Option<usize>, priority: u8) -> Result<(), RunError> {
    let locked = lock_memory(rt).map_err(|e| RunError::Rt(e.to_string()))?;
    let granted = apply_to_current_thread(rt, &RtRequest { priority, cpu })
        .map_err(|e| RunError::Rt(e.to_string()))?;
    tell(format_args!("RT {granted} (mlockall: {locked})"));
    Ok(())
}

/// The supervisor's end: starts `cmd` with piped stdin and stdout (stderr
/// inherited) and forwards every stdout line, tagged with `key`, to `lines`.
pub fn spawn_child<K: Clone + Send + 'static>(
    cmd: &mut Command,
    what: &str,
    key: K,
    lines: &mpsc::Sender<(K, String)>,
) -> Result<(Child, ChildStdin), RunError> {
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|e| RunError::Process(format!("cannot start {what}: {e}")))?;
    let stdin = child
        .stdin
        .take()
        .ok_or_else(|| RunError::Process(format!("{what}: no stdin")))?;
    let stdout = child
        .stdout
        .take()
        .ok_or_else(|| RunError::Process(format!("{what}: no stdout")))?;
    let tx = lines.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send((key.clone(), line)).is_err() {
                break;
            }
        }
    });
    Ok((child, stdin))
}
