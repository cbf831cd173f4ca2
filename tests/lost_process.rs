//! A process of a run that is lost, by `kill -9`, never goes unnoticed.
//!
//! `run --processes` (the default `plants`/`control` processes and
//! `--placement per-agent`) and `hil` lose one task process 3 s in: the run
//! ends with a non-zero exit and an error naming the process, its other
//! processes are gone, `summary.json` says why it failed and keeps what was
//! recorded, no shared memory of it is left, and the next run on this
//! machine works. A supervisor that is lost instead leaves task processes
//! that stop by themselves: exit status 3, one line each on stderr, no panic.
//!
//! Task processes are found in `/proc` (children of the supervisor, their
//! command line names the role). These tests share the machine's cores, so
//! they hold one global lock and CI runs them with `--test-threads=1`. The
//! time bounds leave room for a host whose hypervisor stalls the guest; the
//! measured times are printed.

mod common;

use std::collections::HashSet;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime};

use serde_json::Value;

static MACHINE: Mutex<()> = Mutex::new(());

fn machine() -> MutexGuard<'static, ()> {
    MACHINE.lock().unwrap_or_else(|e| e.into_inner())
}

/// How long into a run a process is killed.
const KILL_AFTER: Duration = Duration::from_secs(3);

/// A lost process must end the run within this much (the aim is well under
/// a second; this bound allows for stalls of the host).
const ENDS_WITHIN: Duration = Duration::from_secs(5);

/// Exit status of a task process whose supervisor is gone.
const ORPHANED_EXIT: i32 = 3;

/// A process in `/proc`: its pid and its command line, arguments apart.
#[derive(Debug, Clone)]
struct Proc {
    pid: i32,
    args: Vec<String>,
}

impl Proc {
    /// The value after `flag` on its command line.
    fn arg(&self, flag: &str) -> Option<&str> {
        let i = self.args.iter().position(|a| a == flag)?;
        self.args.get(i + 1).map(String::as_str)
    }
}

/// The parent pid in `/proc/<pid>/stat` (the field after the state, which
/// follows the parenthesised command name).
fn parent_of(pid: i32) -> Option<i32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(1)?.parse().ok()
}

/// The children of `parent`, from `/proc`.
fn children_of(parent: i32) -> Vec<Proc> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").expect("/proc").flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|n| n.parse::<i32>().ok()) else {
            continue;
        };
        if parent_of(pid) != Some(parent) {
            continue;
        }
        let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
            continue;
        };
        let args = cmdline
            .split(|&b| b == 0)
            .filter(|a| !a.is_empty())
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        out.push(Proc { pid, args });
    }
    out
}

/// Whether `pid` has ended (gone from `/proc`, or a zombie).
fn ended(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(stat) => stat
            .rfind(')')
            .and_then(|i| stat[i + 1..].split_whitespace().next())
            .is_some_and(|state| state == "Z" || state == "X"),
    }
}

fn kill(pid: i32, signal: i32) {
    // SAFETY: kill(2) with a pid of a process this test started and a valid signal.
    let rc = unsafe { libc::kill(pid, signal) };
    assert_eq!(rc, 0, "kill({pid}, {signal})");
}

/// Starts `armada args… --out dir` with stdout discarded and stderr (which
/// its task processes inherit) into `dir/stderr.txt`.
fn start(args: &[&str], dir: &Path) -> Child {
    std::fs::create_dir_all(dir).expect("run dir");
    let stderr = std::fs::File::create(dir.join("stderr.txt")).expect("stderr file");
    Command::new(common::armada_bin())
        .args(args)
        .arg("--out")
        .arg(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::from(stderr))
        .spawn()
        .expect("spawn armada")
}

/// Waits up to `limit` for `child` to exit; its status and the time it took.
fn wait_for(child: &mut Child, since: Instant, limit: Duration) -> (ExitStatus, Duration) {
    loop {
        if let Some(st) = child.try_wait().expect("try_wait") {
            return (st, since.elapsed());
        }
        if since.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("armada still running {limit:?} after the kill");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Waits until `parent` has the `count` children it starts, each past its
/// exec (its command line has `flag`, which names its role).
fn wait_for_children(parent: i32, count: usize, flag: &str) -> Vec<Proc> {
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        let kids: Vec<Proc> = children_of(parent)
            .into_iter()
            .filter(|p| p.arg(flag).is_some())
            .collect();
        if kids.len() >= count {
            return kids;
        }
        assert!(Instant::now() < until, "{} of {count} children", kids.len());
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn summary(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json kept");
    serde_json::from_str(&text).expect("summary.json parses")
}

fn rows(path: &Path) -> u64 {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines().count() as u64 - 1
}

/// iceoryx2 segments under /dev/shm made since `since` that no live process
/// maps: what a lost process left behind. (A count of all entries would
/// count the segments of other runs on this machine as well.)
fn stale_segments_since(since: SystemTime) -> Vec<String> {
    let mut mapped = HashSet::new();
    for e in std::fs::read_dir("/proc").expect("/proc").flatten() {
        if let Ok(maps) = std::fs::read_to_string(e.path().join("maps")) {
            for l in maps.lines() {
                if let Some(i) = l.find("/dev/shm/iox2_") {
                    mapped.insert(l[i + "/dev/shm/".len()..].trim_end().to_owned());
                }
            }
        }
    }
    std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("iox2_"))
        .filter(|e| {
            e.metadata()
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= since)
        })
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !mapped.contains(n))
        .collect()
}

/// The `armada: error:` line of a stderr, which must show no panic.
fn error_line(label: &str, stderr: &str) -> String {
    assert!(!stderr.contains("panicked"), "[{label}] {stderr}");
    assert!(!stderr.contains("Broken pipe"), "[{label}] {stderr}");
    stderr
        .lines()
        .find(|l| l.starts_with("armada: error:"))
        .unwrap_or_else(|| panic!("[{label}] no error line: {stderr}"))
        .to_owned()
}

/// The tick an error line names (`… at about tick <k>`).
fn tick_named(line: &str) -> u64 {
    line.split("at about tick ")
        .nth(1)
        .and_then(|t| t.trim().parse().ok())
        .unwrap_or_else(|| panic!("no tick in {line:?}"))
}

/// What a follow-up run on this machine must do: succeed, with every tick.
fn next_run_works(label: &str, dir: &Path, args: &[&str], ticks: u64) {
    common::armada_ok(args, dir);
    let s = summary(dir);
    assert_eq!(s["ticks"], ticks, "[{label}] the next run");
    assert!(s.get("failed").is_none(), "[{label}] {}", s["failed"]);
}

/// `kill -9` of the task process `victim` (executor name) of a `run
/// --processes` with `extra` arguments, 3 s in.
fn lost_task_process(label: &str, extra: &[&str], victim: &str) {
    let _m = machine();
    let started = SystemTime::now();
    let dir = common::temp_dir(label);
    let mut args = vec!["run", "--processes", "--duration", "20"];
    args.extend_from_slice(extra);
    let mut sup = start(&args, &dir);
    let expected = if extra.contains(&"per-agent") { 4 } else { 2 };
    let kids = wait_for_children(sup.id() as i32, expected, "--executor");
    std::thread::sleep(KILL_AFTER);
    let target = kids
        .iter()
        .find(|p| p.arg("--executor") == Some(victim))
        .unwrap_or_else(|| panic!("[{label}] no task process {victim}: {kids:?}"));
    kill(target.pid, libc::SIGKILL);
    let (status, took) = wait_for(&mut sup, Instant::now(), Duration::from_secs(30));
    let stderr = std::fs::read_to_string(dir.join("stderr.txt")).expect("stderr");
    println!("[{label}] kill -9 of {victim}: armada ended {status} {took:?} later\n{stderr}");
    assert_eq!(status.code(), Some(1), "[{label}] {stderr}");
    let line = error_line(label, &stderr);
    let named = format!("task process \"{victim}\" died (signal 9) at about tick ");
    assert!(line.contains(&named), "[{label}] {line}");
    // Killed 3 s in, after a start-up of well under 3 s.
    let tick = tick_named(&line);
    assert!(
        (500..=KILL_AFTER.as_millis() as u64 + 500).contains(&tick),
        "[{label}] {line}"
    );
    assert!(
        took < ENDS_WITHIN,
        "[{label}] ended {took:?} after the kill"
    );
    for p in &kids {
        assert!(ended(p.pid), "[{label}] {} still running", p.pid);
    }
    let stale = stale_segments_since(started);
    assert!(stale.is_empty(), "[{label}] shared memory left: {stale:?}");
    // The run directory keeps what was recorded, and says why it failed.
    let s = summary(&dir);
    assert_eq!(
        s["failed"].as_str(),
        line.strip_prefix("armada: error: "),
        "[{label}]"
    );
    let recorded = rows(&dir.join("trajectory.csv"));
    assert_eq!(s["ticks"].as_u64(), Some(recorded), "[{label}]");
    assert!(
        recorded >= 500 && recorded <= tick,
        "[{label}] {recorded} rows for a kill at {tick}"
    );
    for f in ["scenario.toml", "placement.toml"] {
        assert!(dir.join(f).is_file(), "[{label}] {f} kept");
    }
    assert!(
        dir.join(format!("groups/{victim}.records")).is_file(),
        "[{label}] the lost process's records kept"
    );
    let next = dir.join("next");
    next_run_works(
        label,
        &next,
        &["run", "--processes", "--duration", "1"],
        1000,
    );
}

#[test]
fn run_processes_that_loses_plants_fails_naming_it() {
    lost_task_process("lost-plants", &[], "plants");
}

#[test]
fn run_processes_that_loses_control_fails_naming_it() {
    lost_task_process("lost-control", &[], "control");
}

#[test]
fn run_per_agent_that_loses_an_agent_process_fails_naming_it() {
    lost_task_process("lost-agent", &["--placement", "per-agent"], "agent1");
}

/// Makes this test process the reaper of orphans it started, so it can
/// read the exit status of task processes whose supervisor it killed.
fn become_subreaper() {
    // SAFETY: prctl(2) with PR_SET_CHILD_SUBREAPER and a plain integer argument.
    let rc = unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) };
    assert_eq!(rc, 0, "PR_SET_CHILD_SUBREAPER");
}

/// Waits up to `limit` for the orphan `pid` (reparented to this process) to
/// exit; its wait status.
fn reap(pid: i32, limit: Duration) -> Option<i32> {
    let until = Instant::now() + limit;
    loop {
        let mut status = 0;
        // SAFETY: waitpid(2) on a pid this process reaps, with a valid status pointer.
        let rc = unsafe { libc::waitpid(pid, &mut status, libc::WNOHANG) };
        if rc == pid {
            return Some(status);
        }
        if rc < 0 || Instant::now() >= until {
            return None;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// `kill -9` of the supervisor (`args`, started with `count` children
/// whose command line names them after `role_flag`) 3 s in: every child
/// stops by itself with [`ORPHANED_EXIT`] and one line on stderr.
fn lost_supervisor(label: &str, args: &[&str], count: usize, role_flag: &str, next: &[&str]) {
    let _m = machine();
    become_subreaper();
    let dir = common::temp_dir(label);
    let mut sup = start(args, &dir);
    let kids = wait_for_children(sup.id() as i32, count, role_flag);
    std::thread::sleep(KILL_AFTER);
    let killed = Instant::now();
    kill(sup.id() as i32, libc::SIGKILL);
    let _ = sup.wait();
    let mut worst = Duration::ZERO;
    for p in &kids {
        let status = reap(p.pid, Duration::from_secs(30))
            .unwrap_or_else(|| panic!("[{label}] {p:?} runs on"));
        worst = worst.max(killed.elapsed());
        let role = p.arg(role_flag).unwrap_or("?");
        assert!(
            libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == ORPHANED_EXIT,
            "[{label}] {role}: wait status {status:#x}"
        );
    }
    let stderr = std::fs::read_to_string(dir.join("stderr.txt")).expect("stderr");
    println!("[{label}] supervisor killed: its {count} children ended within {worst:?}\n{stderr}");
    assert!(!stderr.contains("panicked"), "[{label}] {stderr}");
    assert!(!stderr.contains("backtrace"), "[{label}] {stderr}");
    assert!(!stderr.contains("Broken pipe"), "[{label}] {stderr}");
    for p in &kids {
        let role = p.arg(role_flag).unwrap_or("?");
        let said: Vec<&str> = stderr
            .lines()
            .filter(|l| {
                l.split(": ")
                    .next()
                    .is_some_and(|h| h.ends_with(&format!(" {role}")))
            })
            .collect();
        assert_eq!(said.len(), 1, "[{label}] {role}: {said:?}");
        assert!(
            said[0].contains("the supervisor is gone"),
            "[{label}] {}",
            said[0]
        );
    }
    assert!(
        worst < ENDS_WITHIN,
        "[{label}] children ended {worst:?} after the kill"
    );
    let next_dir = dir.join("next");
    next_run_works(label, &next_dir, next, 1000);
}

#[test]
fn task_processes_of_a_lost_supervisor_stop_by_themselves() {
    lost_supervisor(
        "lost-run-supervisor",
        &["run", "--processes", "--duration", "20"],
        2,
        "--executor",
        &["run", "--processes", "--duration", "1"],
    );
}

#[test]
fn hil_children_of_a_lost_supervisor_stop_by_themselves() {
    lost_supervisor(
        "lost-hil-supervisor",
        &["hil", "--duration", "20"],
        4,
        "--role",
        &["hil", "--duration", "1", "--json"],
    );
}

#[test]
fn hil_that_loses_its_plant_host_fails_naming_it() {
    let _m = machine();
    let started = SystemTime::now();
    let dir = common::temp_dir("lost-plant-host");
    let mut sup = start(&["hil", "--duration", "8"], &dir);
    let kids = wait_for_children(sup.id() as i32, 4, "--role");
    std::thread::sleep(KILL_AFTER);
    let host = kids
        .iter()
        .find(|p| p.arg("--role") == Some("plant-host"))
        .unwrap_or_else(|| panic!("no plant host: {kids:?}"));
    kill(host.pid, libc::SIGKILL);
    let (status, took) = wait_for(&mut sup, Instant::now(), Duration::from_secs(30));
    let stderr = std::fs::read_to_string(dir.join("stderr.txt")).expect("stderr");
    println!("[lost-plant-host] armada hil ended {status} {took:?} after the kill\n{stderr}");
    assert_eq!(status.code(), Some(1), "{stderr}");
    let line = error_line("lost-plant-host", &stderr);
    assert!(
        line.contains("hil process \"plant-host\" died (signal 9) at about tick "),
        "{line}"
    );
    let tick = tick_named(&line);
    assert!((500..=3500).contains(&tick), "{line}");
    assert!(took < ENDS_WITHIN, "ended {took:?} after the kill");
    for p in &kids {
        assert!(ended(p.pid), "{p:?} still running");
    }
    let stale = stale_segments_since(started);
    assert!(stale.is_empty(), "shared memory left: {stale:?}");
    let s = summary(&dir);
    assert_eq!(s["failed"].as_str(), line.strip_prefix("armada: error: "));
    let recorded = rows(&dir.join("trajectory.csv"));
    assert_eq!(s["ticks"].as_u64(), Some(recorded));
    assert!(
        recorded >= 500 && recorded <= tick,
        "{recorded} rows for a kill at {tick}"
    );
    for f in [
        "scenario.toml",
        "faults.toml",
        "timeline.jsonl",
        "hil/plant-host.0.records",
        "hil/agent-1.0.records",
        "hil/leader.0.json",
    ] {
        assert!(dir.join(f).is_file(), "{f} kept");
    }
    next_run_works(
        "lost-plant-host",
        &dir.join("next"),
        &["hil", "--duration", "1", "--json"],
        1000,
    );
}

/// SIGTERM of `armada hil` during start-up and while running ends it well
/// within the bound, cleanly: exit 0 with a summary once it had started.
#[test]
fn sigterm_ends_hil_promptly() {
    let _m = machine();
    // A child the supervisor left behind would be reparented to this process.
    become_subreaper();
    for after in [
        Duration::from_millis(30),
        Duration::from_millis(300),
        KILL_AFTER,
    ] {
        let label = format!("hil-sigterm-{}ms", after.as_millis());
        let dir = common::temp_dir(&label);
        let mut sup = start(&["hil", "--duration", "20"], &dir);
        std::thread::sleep(after);
        let kids = children_of(sup.id() as i32);
        let sent = Instant::now();
        kill(sup.id() as i32, libc::SIGTERM);
        let (status, took) = wait_for(&mut sup, sent, Duration::from_secs(30));
        let stderr = std::fs::read_to_string(dir.join("stderr.txt")).expect("stderr");
        println!("[{label}] {status} {took:?} after SIGTERM\n{stderr}");
        assert!(!stderr.contains("panicked"), "[{label}] {stderr}");
        if status.success() {
            assert!(summary(&dir)["ticks"].as_u64() > Some(0), "[{label}]");
        } else {
            let line = error_line(&label, &stderr);
            assert!(
                line.contains("stopped by a signal during start-up"),
                "[{label}] {line}"
            );
        }
        for p in kids.iter().chain(&children_of(std::process::id() as i32)) {
            if p.args.iter().any(|a| a == "hil-child") {
                assert!(ended(p.pid), "[{label}] {p:?} still running");
            }
        }
        assert!(took < ENDS_WITHIN, "[{label}] took {took:?} after SIGTERM");
    }
}
