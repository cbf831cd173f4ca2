//! iceoryx2 bus across processes: the test binary re-executes itself as the
//! child (`child_entry` does nothing unless `ARMADA_TEST_CHILD` is set).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use armada_runtime::bus::ipc::{IpcBus, cleanup_dead_nodes};
use armada_runtime::bus::{BusError, Publish, Subscribe};
use armada_runtime::clock::{Clock, MonotonicClock, monotonic_now_abs};
use armada_runtime::deadline::{TaskMonitor, TickTiming};
use armada_runtime::histogram::{deserialize_histogram, serialize_histogram};
use iceoryx2::prelude::ZeroCopySend;

const CHILD_ENV: &str = "ARMADA_TEST_CHILD";
const ROUNDS: u64 = 200;

/// Held by the tests that run a cleanup: one test's cleanup would remove
/// what another made to be cleaned, and its report would not count it.
static CLEANUP: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn cleanup_alone() -> std::sync::MutexGuard<'static, ()> {
    CLEANUP
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("armada_runtime::tests::XMsg")]
struct XMsg {
    tick: u64,
    sender: u32,
    sent_at_abs: u64,
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len() / 2)
        .filter_map(|i| u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok())
        .collect()
}

/// Tells the parent the child's ports exist (flushed: stdout is a pipe).
fn ready() {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "READY");
    let _ = out.flush();
}

fn spawn_child(mode: &str, run: &str) -> std::io::Result<std::process::Child> {
    Command::new(std::env::current_exe()?)
        .args(["--exact", "child_entry", "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, format!("{mode}:{run}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
}

/// Child side; a no-op in the normal test run.
#[test]
fn child_entry() -> Result<(), Box<dyn std::error::Error>> {
    let Ok(spec) = std::env::var(CHILD_ENV) else {
        return Ok(());
    };
    let (mode, run) = spec.split_once(':').ok_or("bad child spec")?;
    let bus = IpcBus::new(run)?;
    match mode {
        "echo" => {
            let mut sub = bus.subscriber::<XMsg>("agent/0/state")?;
            let mut publisher = bus.publisher::<XMsg>("plant/0/echo")?;
            ready();
            let clock = MonotonicClock::new(Duration::ZERO);
            let timeout = clock.now() + 30_000_000_000;
            let mut mon = TaskMonitor::new("child/echo");
            for tick in 0..ROUNDS {
                let m = sub
                    .wait_for(|m| m.tick == tick, timeout, &clock)?
                    .ok_or("parent went silent")?;
                let now = monotonic_now_abs();
                publisher.publish(&XMsg { sender: 7, ..m })?;
                // One-way latency parent → child, as "wake-up" of this task.
                mon.record(&TickTiming {
                    tick,
                    planned_start: m.sent_at_abs,
                    woke_at: now,
                    inputs_ready_at: now,
                    finished_at: now,
                    deadline: u64::MAX,
                    ..TickTiming::default()
                });
            }
            println!("HIST {}", hex(&serialize_histogram(&mon.wakeup)?));
        }
        "hang" => {
            let _publisher = bus.publisher::<XMsg>("leader/0/state")?;
            ready();
            std::thread::sleep(Duration::from_secs(60));
        }
        other => return Err(format!("unknown child mode {other}").into()),
    }
    Ok(())
}

#[test]
fn ping_pong_with_a_child_process_and_ship_its_histogram() -> Result<(), Box<dyn std::error::Error>>
{
    let run = format!("test-xproc-{}", std::process::id());
    let bus = IpcBus::new(&run)?;
    let mut publisher = bus.publisher::<XMsg>("agent/0/state")?;
    let mut echo = bus.subscriber::<XMsg>("plant/0/echo")?;
    let mut child = spawn_child("echo", &run)?;
    let stdout = child.stdout.take().ok_or("no child stdout")?;
    let mut lines = BufReader::new(stdout).lines();
    // The harness prints "test child_entry ... " before our READY on the same line.
    for line in lines.by_ref() {
        if line?.trim_end().ends_with("READY") {
            break;
        }
    }
    let clock = MonotonicClock::new(Duration::ZERO);
    let timeout = clock.now() + 30_000_000_000;
    for tick in 0..ROUNDS {
        publisher.publish(&XMsg {
            tick,
            sender: 1,
            sent_at_abs: monotonic_now_abs(),
        })?;
        let m = echo.wait_for(|m| m.tick == tick, timeout, &clock)?;
        assert_eq!(
            m.map(|m| (m.tick, m.sender)),
            Some((tick, 7)),
            "echo of {tick}"
        );
    }
    let mut hist = None;
    for line in lines {
        if let Some(h) = line?.strip_prefix("HIST ") {
            hist = Some(deserialize_histogram(&unhex(h.trim()))?);
        }
    }
    assert!(child.wait()?.success());
    let hist = hist.ok_or("child sent no histogram")?;
    assert_eq!(hist.len(), ROUNDS);
    let p = armada_runtime::percentiles(&hist);
    println!("parent → child one-way latency: {p:?}");
    Ok(())
}

#[test]
fn a_killed_process_is_cleaned_up_and_its_stream_reusable() -> Result<(), Box<dyn std::error::Error>>
{
    let _alone = cleanup_alone();
    let run = format!("test-kill-{}", std::process::id());
    let mut child = spawn_child("hang", &run)?;
    let stdout = child.stdout.take().ok_or("no child stdout")?;
    for line in BufReader::new(stdout).lines() {
        if line?.trim_end().ends_with("READY") {
            break;
        }
    }
    // The child holds the only publisher slot (max_publishers = 1).
    child.kill()?; // SIGKILL
    child.wait()?;
    let report = cleanup_dead_nodes()?;
    println!("cleanup after kill -9: {report:?}");
    let bus = IpcBus::new(&run)?;
    let publisher: Result<_, BusError> = bus.publisher::<XMsg>("leader/0/state");
    assert!(
        publisher.is_ok(),
        "stream not reusable: {:?}",
        publisher.err()
    );
    Ok(())
}

/// A segment its creator left empty and write-only (killed between creating
/// and sizing it) is removed before the dead nodes are cleaned: opening it
/// would wait forever. An empty segment that is readable is not one.
#[test]
fn an_abandoned_empty_segment_is_removed_before_the_cleanup()
-> Result<(), Box<dyn std::error::Error>> {
    let _alone = cleanup_alone();
    use std::os::unix::fs::PermissionsExt;
    let pid = std::process::id();
    let abandoned =
        std::path::PathBuf::from(format!("/dev/shm/iox2_armada_test_abandoned_{pid}.dynamic"));
    let readable =
        std::path::PathBuf::from(format!("/dev/shm/iox2_armada_test_readable_{pid}.dynamic"));
    for (path, mode) in [(&abandoned, 0o200), (&readable, 0o600)] {
        std::fs::File::create(path)?;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))?;
    }
    // In a thread: a cleanup that waited on the segment would hang the test.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(cleanup_dead_nodes());
    });
    let report = rx.recv_timeout(Duration::from_secs(30))??;
    println!("cleanup with an abandoned segment: {report:?}");
    let readable_kept = readable.exists();
    let _ = std::fs::remove_file(&readable);
    assert!(!abandoned.exists(), "{} left", abandoned.display());
    assert!(readable_kept, "{} removed", readable.display());
    assert!(report.abandoned_segments >= 1, "{report:?}");
    Ok(())
}

/// The connections under `/dev/shm` of the default domain.
fn connection_files() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with("iox2_") && n.ends_with(".connection"))
                .collect()
        })
        .unwrap_or_default()
}

/// A connection whose two ports are both gone (neither has a port tag) is
/// removed by the cleanup; the connections of live ports are kept.
#[test]
fn an_orphan_connection_is_removed_and_live_ones_are_kept() -> Result<(), Box<dyn std::error::Error>>
{
    let _alone = cleanup_alone();
    let run = format!("test-orphan-{}", std::process::id());
    let bus = IpcBus::new(&run)?;
    let mut publisher = bus.publisher::<XMsg>("leader/0/state")?;
    let mut subscriber = bus.subscriber::<XMsg>("leader/0/state")?;
    publisher.publish(&XMsg::default())?;
    assert!(subscriber.try_recv()?.is_some());
    let suffix = format!(
        "_{}_{}.connection",
        publisher.port_id(),
        subscriber.port_id()
    );
    let ours = connection_files()
        .into_iter()
        .find(|n| n.ends_with(&suffix))
        .ok_or_else(|| format!("no connection file ends with {suffix}"))?;
    // Port ids no port has (real ones are 128-bit values of time and pid).
    let orphan = std::path::PathBuf::from(format!(
        "/dev/shm/iox2_armadatest_{}_{}.connection",
        std::process::id(),
        u64::from(std::process::id()) + 1
    ));
    std::fs::write(&orphan, [0u8; 8])?;
    let report = cleanup_dead_nodes()?;
    println!("cleanup with an orphan connection: {report:?}");
    let orphan_left = orphan.exists();
    let _ = std::fs::remove_file(&orphan);
    assert!(!orphan_left, "{} left", orphan.display());
    assert!(report.orphan_connections >= 1, "{report:?}");
    assert!(
        connection_files().contains(&ours),
        "live connection {ours} removed"
    );
    publisher.publish(&XMsg::default())?;
    assert!(subscriber.try_recv()?.is_some(), "the pair still talks");
    Ok(())
}

/// The node directory of process `pid` in the default domain.
fn node_dir_of(pid: u32) -> Option<std::path::PathBuf> {
    let process = format!("process = {pid}\n");
    std::fs::read_dir("/tmp/iceoryx2/nodes")
        .ok()?
        .flatten()
        .map(|e| e.path())
        .find(|d| {
            std::fs::read_to_string(d.join("iox2_node.details")).is_ok_and(|t| t.contains(&process))
        })
}

/// A process killed while it created a port or service tag leaves the tag
/// read-write (unfinished), which iceoryx2's listing skips: its node's
/// directory would never empty and its cleanup would fail at every start.
/// The cleanup removes a dead node's unfinished tags first, so the node is
/// cleaned; a live node's unfinished tag is kept.
#[test]
fn a_dead_node_with_an_unfinished_tag_is_cleaned() -> Result<(), Box<dyn std::error::Error>> {
    let _alone = cleanup_alone();
    use std::os::unix::fs::PermissionsExt;
    let pid = std::process::id();
    let run = format!("test-tag-{pid}");
    let mut child = spawn_child("hang", &run)?;
    let stdout = child.stdout.take().ok_or("no child stdout")?;
    for line in BufReader::new(stdout).lines() {
        if line?.trim_end().ends_with("READY") {
            break;
        }
    }
    let dead = node_dir_of(child.id()).ok_or("no node directory of the child")?;
    // Tags as they are between their creation and their completion.
    let unfinished = |dir: &std::path::Path, id: u64| -> std::io::Result<std::path::PathBuf> {
        let tag = dir.join(format!("iox2_{id}.port_tag"));
        std::fs::File::create(&tag)?;
        std::fs::set_permissions(&tag, std::fs::Permissions::from_mode(0o600))?;
        Ok(tag)
    };
    let dead_tag = unfinished(&dead, u64::from(pid) * 1_000 + 1)?;
    let bus = IpcBus::new(&run)?;
    let _publisher = bus.publisher::<XMsg>("agent/0/state")?;
    let live = node_dir_of(pid).ok_or("no node directory of this process")?;
    let live_tag = unfinished(&live, u64::from(pid) * 1_000 + 2)?;
    child.kill()?; // SIGKILL
    child.wait()?;
    let report = cleanup_dead_nodes()?;
    println!("cleanup of a dead node with an unfinished tag: {report:?}");
    let live_kept = live_tag.exists();
    let _ = std::fs::remove_file(&live_tag);
    assert!(!dead_tag.exists(), "{} left", dead_tag.display());
    assert!(
        !dead.exists(),
        "dead node's directory {} left",
        dead.display()
    );
    assert!(report.unfinished_tags >= 1, "{report:?}");
    assert!(live_kept, "live node's tag {} removed", live_tag.display());
    Ok(())
}
