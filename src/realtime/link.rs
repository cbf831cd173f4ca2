//! The child's end of the supervisor protocol, shared by `run --processes`
//! task processes and `hil` children: the child prints `READY` once its
//! ports exist (or `FAILED <why>` if they could not be made) and waits for
//! `START <t0>` (CLOCK_MONOTONIC ns of tick 0);
//! `STOP <tick>` stops it before that tick, and a closed stdin (the
//! supervisor died, even by `kill -9`) stops it at once.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread, lock_memory};

use super::RunError;

/// The child's end of the supervisor protocol.
#[derive(Debug)]
pub struct Link {
    /// Stop before this tick (`u64::MAX` until told).
    pub stop_at: Arc<AtomicU64>,
    start: mpsc::Receiver<u64>,
}

impl Link {
    /// Starts the stdin reader thread.
    pub fn open() -> std::io::Result<Self> {
        let stop_at = Arc::new(AtomicU64::new(u64::MAX));
        let (tx, start) = mpsc::channel();
        let stop = Arc::clone(&stop_at);
        std::thread::Builder::new()
            .name("armada-link".into())
            .spawn(move || {
                for line in std::io::stdin().lock().lines() {
                    let Ok(line) = line else { break };
                    let mut it = line.split_whitespace();
                    match (it.next(), it.next().and_then(|v| v.parse::<u64>().ok())) {
                        (Some("START"), Some(t0)) => {
                            let _ = tx.send(t0);
                        }
                        (Some("STOP"), Some(k)) => {
                            stop.store(k, Ordering::SeqCst);
                            // Before START: the run is called off.
                            let _ = tx.send(0);
                        }
                        _ => {}
                    }
                }
                // The supervisor is gone (or closed our stdin): stop now.
                stop.store(0, Ordering::SeqCst);
                let _ = tx.send(0);
            })?;
        Ok(Self { stop_at, start })
    }

    /// Says `READY` and waits for `START <t0>`.
    pub fn ready(&self) -> Option<u64> {
        println!("READY");
        let _ = std::io::stdout().flush();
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
                println!("FAILED {}", why.replace('\n', " "));
                let _ = std::io::stdout().flush();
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
    println!("RT {granted} (mlockall: {locked})");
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
