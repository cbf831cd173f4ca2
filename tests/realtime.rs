//! Real-time runs of `armada run`, threads and `--processes`, on this host.
//!
//! These tests share the machine's cores, so they hold one global lock and
//! CI runs them with `--test-threads=1`. They assert the determinism
//! contract (bit-identical to `armada sim` up to the first miss), that no
//! miss is an overrun (every miss classified `preempted`, with its
//! evidence), and clean recovery from `kill -9`. They never assert a
//! wall-clock maximum; they print the measured latencies next to the host
//! baseline measured in the same run.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde_json::Value;

static MACHINE: Mutex<()> = Mutex::new(());

fn machine() -> MutexGuard<'static, ()> {
    MACHINE.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs `armada <args> --out dir`; the run must succeed and its replay
/// reproduce it bit for bit.
fn run(args: &[&str], dir: &Path) -> Value {
    common::armada_ok(args, dir);
    let s = common::summary_json(dir);
    assert_eq!(
        s["records_dropped"],
        0,
        "{}: every record reached the writer",
        args.join(" ")
    );
    common::assert_replays(&args.join(" "), dir);
    s
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn pct(v: &Value) -> String {
    format!(
        "p50 {:8.1} p99 {:8.1} p99.9 {:8.1} max {:8.1} µs",
        f(&v["p50_us"]),
        f(&v["p99_us"]),
        f(&v["p999_us"]),
        f(&v["max_us"])
    )
}

/// Prints misses by class, per-task latencies and the host baseline.
fn report(label: &str, s: &Value) {
    let d = &s["deadline"];
    println!(
        "[{label}] ticks {} missed {} (preempted {}, overruns {}); task misses {}; held inputs {}",
        d["ticks"], d["missed"], d["preempted"], d["overruns"], d["task_misses"], d["held_inputs"]
    );
    if let Some(frames) = d["frame_latency"].as_object() {
        for (name, p) in frames {
            println!("[{label}] frame latency ({name}):   {}", pct(p));
        }
    }
    if let Some(tasks) = d["tasks"].as_object() {
        // One line per executor: its tasks share its wake-up.
        let mut seen = std::collections::BTreeSet::new();
        for (name, t) in tasks {
            if seen.insert(t["executor"].as_str().unwrap_or(name).to_owned()) {
                println!(
                    "[{label}] {:>9} wake-up:      {}",
                    t["executor"].as_str().unwrap_or(name),
                    pct(&t["wakeup"])
                );
            }
        }
    }
    println!(
        "[{label}] host baseline wake-up:  {}",
        pct(&d["host_baseline"])
    );
}

/// No overrun tick (a miss that is the project's own fault), on any host:
/// every miss is `preempted`, and carries the evidence its cause names.
fn assert_no_overruns(label: &str, s: &Value) {
    let d = &s["deadline"];
    let overruns = d["overruns"].as_u64().unwrap_or(u64::MAX);
    println!(
        "[{label}] host baseline wake-up p99.9 {:.0} µs; {overruns} overrun ticks",
        f(&d["host_baseline"]["p999_us"])
    );
    assert_eq!(overruns, 0, "[{label}] overruns: {}", d["misses"]);
    assert_eq!(
        d["misses_truncated"], false,
        "[{label}] every miss recorded"
    );
    let misses = d["misses"].as_array().expect("misses");
    for m in misses {
        assert_eq!(m["class"], "preempted", "[{label}] {m}");
        assert_evidence(label, m, misses, d);
    }
    let by_cause = |c: &str| misses.iter().filter(|m| m["cause"] == c).count();
    println!(
        "[{label}] misses by evidence: late wake-up {}, descheduled {}, stalled {}, upstream preempted {}, host stall {}",
        by_cause("LateWakeup"),
        by_cause("Descheduled"),
        by_cause("Stalled"),
        by_cause("UpstreamPreempted"),
        by_cause("HostStall")
    );
    assert!(d["ticks"].as_u64() > Some(0));
}

/// A `preempted` miss carries the evidence its cause names.
fn assert_evidence(label: &str, m: &Value, misses: &[Value], d: &Value) {
    let preempted_at = |task: &str, tick: u64| {
        misses.iter().any(|o| {
            o["task"] != task
                && o["class"] == "preempted"
                && o["cause"] != "UpstreamPreempted"
                && matches!(o["tick"].as_u64(), Some(t) if t == tick || t + 1 == tick)
        })
    };
    let (late, wake, stalled) = (
        f(&m["lateness_us"]),
        f(&m["wakeup_us"]),
        f(&m["stalled_us"]),
    );
    match m["cause"].as_str().unwrap_or("") {
        "LateWakeup" => assert!(wake >= late, "{m}"),
        "Descheduled" => assert!(m["involuntary_switches"].as_u64() > Some(0), "{m}"),
        "Stalled" => assert!(wake + stalled >= late, "{m}"),
        // Late inputs from a producer that was itself preempted.
        "UpstreamPreempted" => {
            let task = m["task"].as_str().unwrap_or("");
            let tick = m["tick"].as_u64().unwrap_or(0);
            assert!(
                preempted_at(task, tick),
                "[{label}] no preempted producer for {m}"
            );
        }
        // The bare baseline loop beside the run was stalled in the same window.
        "HostStall" => assert!(d["host_stalls"].as_u64() > Some(0), "{m}"),
        other => panic!("[{label}] preempted miss with cause {other}: {m}"),
    }
}

fn first_miss(s: &Value) -> Option<u64> {
    let d = &s["deadline"];
    let held = d["held_inputs"].as_u64().unwrap_or(0);
    let first = d["misses"]
        .as_array()?
        .iter()
        .filter_map(|m| m["tick"].as_u64())
        .min();
    // A held input without a recorded miss cannot happen: a late input makes its task late.
    assert!(held == 0 || first.is_some(), "held inputs without a miss");
    first
}

fn lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .expect("trajectory.csv")
        .lines()
        .map(str::to_owned)
        .collect()
}

/// The real-time trajectory equals `armada sim`'s up to the first missed tick.
fn assert_matches_sim(label: &str, run_dir: &Path, sim_dir: &Path, s: &Value) {
    let real = lines(&run_dir.join("trajectory.csv"));
    let sim = lines(&sim_dir.join("trajectory.csv"));
    let rows = real.len() - 1;
    let upto = first_miss(s).map_or(rows, |k| (k as usize).min(rows));
    assert_eq!(real[0], sim[0], "header");
    for k in 0..upto {
        assert_eq!(real[k + 1], sim[k + 1], "[{label}] row of tick {k} differs");
    }
    println!(
        "[{label}] {upto} of {rows} rows bit-identical to armada sim (first miss: {:?})",
        first_miss(s)
    );
    if first_miss(s).is_none() {
        assert_eq!(rows, sim.len() - 1, "[{label}] all ticks recorded");
    }
}

fn sim_dir(duration: &str) -> common::TempDir {
    let dir = common::temp_dir("rt-sim");
    let out = Command::new(common::armada_bin())
        .args(["sim", "--duration", duration, "--out"])
        .arg(&dir)
        .output()
        .expect("sim");
    assert!(out.status.success());
    dir
}

#[test]
fn run_threads_is_bit_identical_to_sim_up_to_the_first_miss() {
    let _m = machine();
    let sim = sim_dir("3");
    let dir = common::temp_dir("rt-threads");
    let s = run(&["run", "--duration", "3"], &dir);
    report("threads 3 s", &s);
    assert_matches_sim("threads 3 s", &dir, &sim, &s);
}

#[test]
fn run_processes_is_bit_identical_to_sim_up_to_the_first_miss() {
    let _m = machine();
    let sim = sim_dir("3");
    let dir = common::temp_dir("rt-processes");
    let s = run(&["run", "--processes", "--duration", "3"], &dir);
    report("processes 3 s", &s);
    assert_matches_sim("processes 3 s", &dir, &sim, &s);
}

#[test]
fn run_processes_per_agent_is_bit_identical_to_sim_up_to_the_first_miss() {
    let _m = machine();
    let sim = sim_dir("3");
    let dir = common::temp_dir("rt-per-agent");
    let s = run(
        &[
            "run",
            "--processes",
            "--placement",
            "per-agent",
            "--duration",
            "3",
        ],
        &dir,
    );
    report("per-agent processes 3 s", &s);
    // Plants, leader and each of the two agents ran as processes of their own.
    let executors: std::collections::BTreeSet<&str> = s["deadline"]["tasks"]
        .as_object()
        .expect("tasks")
        .values()
        .filter_map(|t| t["executor"].as_str())
        .collect();
    assert_eq!(
        executors.into_iter().collect::<Vec<_>>(),
        ["agent1", "agent2", "leader", "plants"]
    );
    assert_matches_sim("per-agent processes 3 s", &dir, &sim, &s);
}

/// A bounded CPU load (SCHED_OTHER busy threads, one per core) for `d`.
fn with_load<T>(d: Duration, f: impl FnOnce() -> T) -> T {
    let stop = Arc::new(AtomicBool::new(false));
    let threads: Vec<_> = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let end = Instant::now() + d;
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) && Instant::now() < end {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    std::hint::black_box(x);
                }
            })
        })
        .collect();
    let r = f();
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        let _ = t.join();
    }
    r
}

fn no_overrun_case(label: &str, args: &[&str], loaded: bool) {
    let _m = machine();
    let dir = common::temp_dir("rt-deadline");
    let s = if loaded {
        with_load(Duration::from_secs(30), || run(args, &dir))
    } else {
        run(args, &dir)
    };
    report(label, &s);
    assert_no_overruns(label, &s);
    assert_eq!(s["deadline"]["ticks"], 10_000, "[{label}] ran every tick");
}

#[test]
fn paper_threads_10s_has_no_overruns() {
    no_overrun_case("paper threads 10 s", &["run", "--duration", "10"], false);
}

#[test]
fn paper_processes_10s_has_no_overruns() {
    no_overrun_case(
        "paper processes 10 s",
        &["run", "--processes", "--duration", "10"],
        false,
    );
}

fn chain8() -> String {
    common::root()
        .join("scenarios/chain8.toml")
        .display()
        .to_string()
}

#[test]
fn chain8_threads_10s_has_no_overruns() {
    no_overrun_case(
        "chain8 threads 10 s",
        &["run", &chain8(), "--duration", "10"],
        false,
    );
}

#[test]
fn chain8_per_agent_processes_10s_has_no_overruns() {
    no_overrun_case(
        "chain8 per-agent processes 10 s",
        &[
            "run",
            &chain8(),
            "--processes",
            "--placement",
            "per-agent",
            "--duration",
            "10",
        ],
        false,
    );
}

#[test]
fn paper_threads_10s_under_load_has_no_overruns() {
    no_overrun_case(
        "paper threads 10 s, loaded",
        &["run", "--duration", "10"],
        true,
    );
}

#[test]
fn paper_processes_10s_under_load_has_no_overruns() {
    no_overrun_case(
        "paper processes 10 s, loaded",
        &["run", "--processes", "--duration", "10"],
        true,
    );
}

#[test]
fn chain8_threads_10s_under_load_has_no_overruns() {
    no_overrun_case(
        "chain8 threads 10 s, loaded",
        &["run", &chain8(), "--duration", "10"],
        true,
    );
}

#[test]
fn run_without_duration_stops_cleanly_on_sigint() {
    let _m = machine();
    let dir = common::temp_dir("rt-sigint");
    let child = Command::new(common::armada_bin())
        .args(["run", "--out"])
        .arg(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    std::thread::sleep(Duration::from_millis(2500));
    // SAFETY-free: libc::kill with a valid pid and signal.
    let rc = unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    assert_eq!(rc, 0);
    let out = child.wait_with_output().expect("wait");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = common::summary_json(&dir);
    let ticks = s["ticks"].as_u64().expect("ticks");
    println!("[sigint] stopped after {ticks} ticks");
    assert!(ticks >= 1000, "{ticks}");
    let rows = lines(&dir.join("trajectory.csv")).len() as u64 - 1;
    assert_eq!(rows, ticks, "every tick's row flushed");
}

/// Starts `armada run <extra> --out <dir>` (until a signal), sends `sig`
/// `after` its start and waits for it: exit status, stderr, the time from
/// the signal to the exit, the run directory.
fn signalled_run(
    label: &str,
    extra: &[&str],
    after: Duration,
    sig: libc::c_int,
) -> (std::process::ExitStatus, String, Duration, common::TempDir) {
    let dir = common::temp_dir(label);
    std::fs::create_dir_all(&dir).expect("run dir");
    let err_path = dir.with_extension("stderr");
    let stderr = std::fs::File::create(&err_path).expect("stderr file");
    let mut child = Command::new(common::armada_bin())
        .arg("run")
        .args(extra)
        .arg("--out")
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .expect("spawn");
    std::thread::sleep(after);
    // SAFETY: kill with the child's pid and a valid signal number.
    let rc = unsafe { libc::kill(child.id() as i32, sig) };
    assert_eq!(rc, 0);
    let sent = Instant::now();
    let status = child.wait().expect("wait");
    let took = sent.elapsed();
    let err = std::fs::read_to_string(&err_path).unwrap_or_default();
    let _ = std::fs::remove_file(&err_path);
    (status, err, took, dir)
}

/// The run ended with exit 0 and a complete run directory: summary.json
/// and one trajectory row per tick it counts.
fn assert_complete(label: &str, status: std::process::ExitStatus, err: &str, dir: &Path) -> u64 {
    assert!(status.success(), "{label}: {status}\n{err}");
    let s = common::summary_json(dir);
    let ticks = s["ticks"].as_u64().expect("ticks");
    let rows = lines(&dir.join("trajectory.csv")).len() as u64 - 1;
    assert_eq!(rows, ticks, "{label}: every tick's row flushed");
    assert!(s["deadline"].is_object(), "{label}: deadline section");
    ticks
}

#[test]
fn a_signal_at_any_moment_ends_the_run_within_a_second() {
    let _m = machine();
    let second = Duration::from_secs(1);
    // During start-up: called off (exit 1, said so) or, past the start, a clean stop.
    let (status, err, took, _) = signalled_run(
        "rt-sig-startup",
        &[],
        Duration::from_millis(30),
        libc::SIGINT,
    );
    println!("[signal] SIGINT at 30 ms: {status}, ended after {took:?}");
    assert!(took < second, "start-up: ended {took:?} after SIGINT");
    assert!(
        status.success() || err.contains("stopped by a signal during start-up"),
        "{status}\n{err}"
    );
    for (ms, sig, name) in [
        (400, libc::SIGINT, "SIGINT"),
        (1000, libc::SIGINT, "SIGINT"),
        (1700, libc::SIGINT, "SIGINT"),
        (600, libc::SIGTERM, "SIGTERM"),
    ] {
        let label = format!("{name} at {ms} ms");
        let (status, err, took, dir) = signalled_run("rt-sig", &[], Duration::from_millis(ms), sig);
        let ticks = assert_complete(&label, status, &err, &dir);
        println!("[signal] {label}: {ticks} ticks, ended after {took:?}");
        assert!(took < second, "{label}: ended {took:?} after the signal");
    }
    // Agent 2 busy for 500 ms from tick 400 (about 0.55 s after the start):
    // the signal comes while its executor is stalled.
    let label = "SIGINT during a 500 ms overrun";
    let (status, err, took, dir) = signalled_run(
        "rt-sig-stall",
        &["--inject-overrun", "agent/2@400:500000"],
        Duration::from_millis(700),
        libc::SIGINT,
    );
    let ticks = assert_complete(label, status, &err, &dir);
    println!("[signal] {label}: {ticks} ticks, ended after {took:?}");
    assert!(took < second, "{label}: ended {took:?} after the signal");
    assert!(
        ticks > 400,
        "{label}: the signal came after the overrun began ({ticks} ticks)"
    );
}

#[test]
fn a_full_stdout_pipe_does_not_hold_up_a_stop() {
    use std::io::{Read as _, Write as _};
    let _m = machine();
    let dir = common::temp_dir("rt-sig-pipe");
    let (mut reader, writer) = std::io::pipe().expect("pipe");
    let mut filler = writer.try_clone().expect("pipe clone");
    let mut child = {
        let mut cmd = Command::new(common::armada_bin());
        cmd.args(["run", "--out"])
            .arg(&dir)
            .stdout(writer)
            .stderr(Stdio::null());
        cmd.spawn().expect("spawn")
    };
    std::thread::sleep(Duration::from_millis(500));
    // Fill the pipe: from now on a status line blocks until someone reads.
    let fill = std::thread::spawn(move || {
        let _ = filler.write_all(&vec![b'\n'; 1 << 20]);
    });
    // The status lines of seconds 1 and 2 meet the full pipe.
    std::thread::sleep(Duration::from_millis(2200));
    // SAFETY: kill with the child's pid and a valid signal number.
    let rc = unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    assert_eq!(rc, 0);
    let sent = Instant::now();
    let summary = dir.join("summary.json");
    while !summary.exists() && sent.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let written = sent.elapsed();
    // Read the pipe: the final table can go out and the process exit.
    let drain = std::thread::spawn(move || {
        let mut sink = Vec::new();
        let _ = reader.read_to_end(&mut sink);
    });
    let status = child.wait().expect("wait");
    fill.join().expect("filler");
    drain.join().expect("drain");
    println!("[signal] full stdout pipe: summary written {written:?} after SIGINT");
    assert!(
        written < Duration::from_secs(1),
        "summary.json {written:?} after SIGINT"
    );
    assert_complete("full stdout pipe", status, "", &dir);
}

#[test]
fn kill_9_of_a_processes_run_does_not_break_the_next_run() {
    use std::os::unix::process::CommandExt;
    let _m = machine();
    let dir = common::temp_dir("rt-kill");
    let mut child = Command::new(common::armada_bin())
        .args(["run", "--processes", "--duration", "60", "--out"])
        .arg(&dir)
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    std::thread::sleep(Duration::from_millis(2000));
    // Kill the supervisor and its task processes at once: nobody cleans up.
    let rc = unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
    assert_eq!(rc, 0);
    let _ = child.wait();
    std::thread::sleep(Duration::from_millis(200));
    let dir2 = common::temp_dir("rt-after-kill");
    let s = run(&["run", "--processes", "--duration", "2"], &dir2);
    report("after kill -9", &s);
    assert_eq!(s["ticks"], 2000);
    assert_eq!(lines(&dir2.join("trajectory.csv")).len(), 2001);
}

/// A 3 s run with one test hook (`--inject-overrun` or `--inject-stall`,
/// `spec`) and `extra` flags: its summary and recorded misses, the machine
/// held and the run directory kept until the case is done.
struct Injected {
    _machine: MutexGuard<'static, ()>,
    _dir: common::TempDir,
    s: Value,
    misses: Vec<Value>,
}

fn injected_run(label: &str, tag: &str, hook: &str, spec: &str, extra: &[&str]) -> Injected {
    let machine = machine();
    let dir = common::temp_dir(tag);
    let mut args = vec!["run", "--duration", "3", hook, spec];
    args.extend_from_slice(extra);
    let s = run(&args, &dir);
    report(label, &s);
    let misses = s["deadline"]["misses"].as_array().expect("misses").clone();
    Injected {
        _machine: machine,
        _dir: dir,
        s,
        misses,
    }
}

/// The classifier is not a rubber stamp: an agent made to compute 900 µs
/// longer every 500 ticks (a real overrun, on the CPU) is reported as an
/// overrun, and the plant it starves as a late-input overrun.
fn injected_overrun_case(label: &str, extra: &[&str]) {
    let hooked = injected_run(
        label,
        "rt-inject",
        "--inject-overrun",
        "agent/1@500+500:900",
        extra,
    );
    let Injected { s, misses, .. } = &hooked;
    let injected: Vec<&Value> = misses
        .iter()
        .filter(|m| {
            m["task"] == "agent/1" && m["tick"].as_u64().is_some_and(|t| t >= 500 && t % 500 == 0)
        })
        .collect();
    // Every injected tick is a miss of agent 1 …
    assert_eq!(injected.len(), 5, "[{label}] {injected:?}");
    // … classified overrun unless the host independently stalled that very tick.
    let overruns = injected
        .iter()
        .filter(|m| m["class"] == "overrun" && m["cause"] == "SlowExecution")
        .count();
    println!("[{label}] injected overruns classified overrun: {overruns} of 5");
    for m in &injected {
        if m["class"] != "overrun" {
            assert_evidence(label, m, misses, &s["deadline"]);
        }
    }
    assert!(overruns >= 3, "[{label}] {injected:?}");
    assert!(
        s["deadline"]["overruns"].as_u64() >= Some(3),
        "[{label}] plant-level overruns"
    );
}

#[test]
fn an_injected_overrun_is_classified_overrun_threads() {
    injected_overrun_case("inject threads", &[]);
}

#[test]
fn an_injected_overrun_is_classified_overrun_processes() {
    injected_overrun_case("inject processes", &["--processes"]);
}

/// An overrun of an executor ahead on a shared core is the run's own, also
/// for the executors it delays: the leader computing 900 µs longer every
/// 500 ticks holds its core past the deadline, and the eight agents that
/// share that core (a process each) wake up to 1.5 ms late. Their misses
/// are `CoreBusy` overruns, not late wake-ups blamed on the host, even for
/// those that wake after the leader has already run the next tick.
#[test]
fn an_overrun_ahead_on_a_core_is_the_runs_own_for_the_executors_behind_it() {
    let label = "inject ahead per-agent";
    let _m = machine();
    let dir = common::temp_dir("rt-inject-ahead");
    let s = run(
        &[
            "run",
            &chain8(),
            "--processes",
            "--placement",
            "per-agent",
            "--duration",
            "3",
            "--inject-overrun",
            "leader/0@500+500:900",
        ],
        &dir,
    );
    report(label, &s);
    let placement = std::fs::read_to_string(dir.join("placement.toml")).expect("placement.toml");
    let leader_core = placement
        .split("[[executor]]")
        .find(|e| e.contains("\"leader/0\""))
        .and_then(|e| e.lines().find_map(|l| l.strip_prefix("cpu = ")))
        .expect("leader's cpu")
        .to_owned();
    let behind = placement
        .split("[[executor]]")
        .filter(|e| e.contains("\"agent/") && e.contains(&format!("cpu = {leader_core}\n")))
        .count();
    assert_eq!(behind, 8, "[{label}] every agent shares the leader's core");
    let misses = s["deadline"]["misses"].as_array().expect("misses").clone();
    let mut own = 0;
    for k in (500..=2500).step_by(500) {
        let agents: Vec<&Value> = misses
            .iter()
            .filter(|m| {
                m["tick"] == k && m["task"].as_str().is_some_and(|t| t.starts_with("agent/"))
            })
            .collect();
        let late = agents.iter().filter(|m| m["class"] == "overrun").count();
        println!(
            "[{label}] tick {k}: {} agents late, {late} overruns",
            agents.len()
        );
        for m in &agents {
            if m["class"] == "overrun" {
                assert_eq!(m["cause"], "CoreBusy", "[{label}] {m}");
            } else {
                assert_evidence(label, m, &misses, &s["deadline"]);
            }
        }
        if agents.len() == 8 && late == 8 {
            own += 1;
        }
    }
    println!("[{label}] injected ticks with all 8 agents CoreBusy: {own} of 5");
    assert!(own >= 3, "[{label}] {misses:?}");
}

/// The classifier does not blame the run for the host: the control
/// thread stopped for 10 ms in tick 1500 right after its wake-up, before
/// the leader looked at its sample (a sleep, as a stalled vCPU), lets newer
/// sample frames overwrite the one it needed. Every miss that follows is
/// `preempted`: the controllers' by their thread's stall, the plants' by
/// their preempted upstream; none is an overrun.
fn injected_stall_case(label: &str, extra: &[&str]) {
    let hooked = injected_run(
        label,
        "rt-stall-evidence",
        "--inject-stall",
        "leader/0@1500:10000",
        extra,
    );
    let Injected { s, misses, .. } = &hooked;
    let leader = misses
        .iter()
        .find(|m| m["task"] == "leader/0" && m["tick"] == 1500)
        .unwrap_or_else(|| panic!("[{label}] no miss of leader/0 in tick 1500: {misses:?}"));
    println!("[{label}] leader/0 in tick 1500: {leader}");
    assert_eq!(leader["cause"], "Stalled", "[{label}] {leader}");
    assert!(f(&leader["stalled_us"]) >= 10_000.0, "[{label}] {leader}");
    assert!(
        misses
            .iter()
            .any(|m| m["tick"] == 1500 && m["task"] == "plant/1"),
        "[{label}] the stall starved no plant"
    );
    assert_no_overruns(label, s);
}

#[test]
fn a_stall_of_the_control_thread_before_it_reads_is_preempted_threads() {
    injected_stall_case("stall threads", &[]);
}

#[test]
fn a_stall_of_the_control_thread_before_it_reads_is_preempted_processes() {
    injected_stall_case("stall processes", &["--processes"]);
}

/// The plants' executor stops for 10 ms in tick 1500 after its samples
/// are out, before it looks for its commands (a sleep, as a stalled vCPU).
/// The controllers sent tick 1500's commands in time, but newer frames
/// overwrote them in the plants' subscriber buffer: each plant's miss in
/// that tick is its own thread's (`Stalled`, with the 10 ms as evidence),
/// not its inputs', and no miss of the run is an overrun.
fn injected_plant_stall_case(label: &str, extra: &[&str]) {
    let hooked = injected_run(
        label,
        "rt-plant-stall",
        "--inject-stall",
        "plant/1@1500:10000",
        extra,
    );
    let Injected { s, misses, .. } = &hooked;
    for arm in 0..3 {
        let task = format!("plant/{arm}");
        let m = misses
            .iter()
            .find(|m| m["task"] == task.as_str() && m["tick"] == 1500)
            .unwrap_or_else(|| panic!("[{label}] no miss of {task} in tick 1500: {misses:?}"));
        assert_eq!(m["cause"], "Stalled", "[{label}] {m}");
        assert!(f(&m["stalled_us"]) >= 10_000.0, "[{label}] {m}");
    }
    let held = s["deadline"]["rejected_inputs"]["plant/1 <- agent/1"]["missing"]
        .as_u64()
        .expect("plant/1's missing commands");
    assert!(
        held >= 1,
        "[{label}] plant/1 took tick 1500's command after all"
    );
    assert_no_overruns(label, s);
}

#[test]
fn a_stall_of_the_plants_thread_before_its_commands_is_preempted_threads() {
    injected_plant_stall_case("plant stall threads", &[]);
}

#[test]
fn a_stall_of_the_plants_thread_before_its_commands_is_preempted_processes() {
    injected_plant_stall_case("plant stall processes", &["--processes"]);
}

/// An explicit estimator update with ω2 = 5 breaks T·Γ·ω2·λ_max(W) < 2
/// within a fraction of a second: agent 1's arm diverges. Every mode stops
/// with an error naming the plant and the tick, keeps the rows before it,
/// and the real-time modes stop at once instead of running out the clock.
/// Runs `text` in sim, run and run --processes; each must end with an
/// error line, soon, keeping its rows up to the failing tick (which the
/// error line names after `tick_after`), and every recorded state finite.
fn every_mode_fails(label: &str, text: &str, tick_after: &str, check: impl Fn(&str)) {
    let dir = common::temp_dir(label);
    let file = dir.join("scenario.toml");
    std::fs::write(&file, text).expect("write scenario");
    let file = file.display().to_string();
    let modes: [&[&str]; 3] = [
        &["sim", &file],
        &["run", &file, "--duration", "60"],
        &["run", &file, "--duration", "60", "--processes"],
    ];
    for args in modes {
        let out_dir = dir.join(args.join("-").replace(['/', '.'], "_"));
        let bin = common::armada_bin();
        let started = Instant::now();
        let out = Command::new(bin)
            .args(args)
            .arg("--out")
            .arg(&out_dir)
            .arg("-q")
            .output()
            .expect("spawn armada");
        let took = started.elapsed();
        let stderr = String::from_utf8_lossy(&out.stderr);
        println!(
            "[{label}] armada {}: {} in {took:?}\n{stderr}",
            args[0], out.status
        );
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
        let line = stderr
            .lines()
            .find(|l| l.starts_with("armada: error:"))
            .unwrap_or_else(|| panic!("{args:?}: no error line: {stderr}"));
        check(line);
        let tick: u64 = line
            .split(tick_after)
            .nth(1)
            .and_then(|r| r.split([':', ',', ' ']).next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("{args:?}: error does not name the tick: {line}"));
        assert!(line.contains("plant 1"), "{args:?}: {line}");
        if args[0] == "run" {
            let replay = common::assert_replays(label, &out_dir);
            assert!(
                replay.contains("the replay ends as the run did"),
                "{replay}"
            );
            // The summary covers the ticks recorded and says why it failed.
            let text = std::fs::read_to_string(out_dir.join("summary.json")).expect("summary.json");
            let s: Value = serde_json::from_str(&text).expect("summary.json parses");
            let failed = s["failed"].as_str().unwrap_or_default();
            assert!(failed.contains("plant 1"), "{args:?}: failed = {failed:?}");
        }
        let rows = lines(&out_dir.join("trajectory.csv"));
        let kept = rows.len() as u64 - 1;
        assert!(
            kept + 50 >= tick && kept <= tick + 1,
            "{args:?}: {kept} rows kept for a failure in tick {tick}"
        );
        let header: Vec<&str> = rows[0].split(',').collect();
        for (k, row) in rows[1..].iter().enumerate() {
            for (c, v) in row.split(',').enumerate() {
                if header[c].starts_with('q') || header[c].starts_with("dq") {
                    let v: f64 = v.parse().expect("number");
                    assert!(v.is_finite(), "{args:?}: tick {k}: {} = {v}", header[c]);
                }
            }
        }
        // Not a timing assertion of a unit of work: a run that ignored the
        // failure would take its full 60 s.
        assert!(
            took < Duration::from_secs(30),
            "{args:?} ran on for {took:?}"
        );
    }
}

/// The paper scenario with an estimator that diverges about 0.7 s in.
fn diverging_estimator() -> String {
    common::replace_once(
        &common::scenario_text("paper"),
        "omega2 = 0.05",
        "omega2 = 5.0\ndiscretisation = \"explicit\"",
    )
}

#[test]
fn a_diverging_plant_stops_every_mode_with_an_error() {
    let _m = machine();
    // Without actuator limits the growing torques make the arm's state
    // overflow before they turn into NaN.
    let mut text = diverging_estimator();
    for line in [
        "torque_limit = [160.0, 135.0]\n",
        "slew_rate = [250000.0, 250000.0]\n",
    ] {
        text = common::replace_once(&text, line, "");
    }
    every_mode_fails("rt-diverge", &text, "diverged in tick ", |line| {
        assert!(line.contains("its state is not finite"), "{line}");
    });
}

#[test]
fn a_diverging_controller_puts_its_plant_in_safe_stop_and_ends_every_mode() {
    let _m = machine();
    // With the limits the arm stays bounded; the controller's torques turn
    // NaN, the plant refuses them, its watchdog stops it, and the safe stop
    // outlasting max_safe_stop_ms ends the run.
    every_mode_fails("rt-refuse", &diverging_estimator(), "by tick ", |line| {
        assert!(line.contains("safe stop for 1001 ticks"), "{line}");
        assert!(line.contains("its commands are not finite"), "{line}");
    });
}

/// A scenario file in `dir`: `scenarios/<base>.toml` with `edits` applied.
fn scenario_file(dir: &Path, name: &str, base: &str, edits: &[(&str, &str)]) -> String {
    let mut text = common::scenario_text(base);
    for (from, to) in edits {
        text = common::replace_once(&text, from, to);
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).expect("write scenario");
    path.display().to_string()
}

#[test]
fn previous_tick_runs_are_bit_identical_to_sim_up_to_the_first_miss() {
    let _m = machine();
    let dir = common::temp_dir("rt-prev");
    let file = scenario_file(
        &dir,
        "paper-prev",
        "paper",
        &[("exchange = \"same-tick\"", "exchange = \"previous-tick\"")],
    );
    let sim = dir.join("sim");
    common::armada_ok(&["sim", &file, "--duration", "3"], &sim);
    for (label, extra) in [
        ("previous-tick threads", &[][..]),
        (
            "previous-tick per-agent processes",
            &["--processes", "--placement", "per-agent"][..],
        ),
    ] {
        let out = dir.join(label.replace(' ', "-"));
        let mut args = vec!["run", file.as_str(), "--duration", "3"];
        args.extend_from_slice(extra);
        let s = run(&args, &out);
        report(label, &s);
        assert_matches_sim(label, &out, &sim, &s);
    }
}

/// iceoryx2 entries under /dev/shm.
fn shm_entries() -> usize {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with("iox2_"))
                .count()
        })
        .unwrap_or(0)
}

/// A tree of 256 agents (threads) whose control thread is stalled for
/// 300 ms catches up and runs to its end. Once behind, every task of a
/// frame misses its deadline; reading the evidence of each miss (two
/// system calls a task) used to make those frames longer than the period,
/// so the team never caught up and the plants' safety layer ended the run.
/// The catch-up is asserted, and that records lost on the way are
/// reported: the records of ~400 frames of 257 late plants and 256 late
/// agents, made while both CPUs run the executors, can overflow the
/// writer's queue. `summary.json` then says how many records are missing
/// and the earliest tick of one, and the replay reproduces every tick
/// before that one bit for bit.
#[test]
fn a_tree_of_256_catches_up_after_a_300ms_stall_of_its_control_thread() {
    let _m = machine();
    let dir = common::temp_dir("rt-tree256");
    let file = scenario_file(
        &dir,
        "tree256",
        "chain8",
        &[
            ("kind = \"chain\"", "kind = \"tree\""),
            ("agents = 8", "agents = 256"),
        ],
    );
    let out = dir.join("run");
    let label = "tree256 threads, 300 ms stall";
    let s = run_6s(
        label,
        &file,
        ["--inject-stall", "agent/1@2000:300000"],
        &out,
    );
    assert!(
        s["deadline"]["missed"].as_u64() >= Some(300),
        "the stall made the ticks it covered late: {}",
        s["deadline"]["missed"]
    );
    let (rows, dropped, incomplete) = rows_and_drops(label, &out, &s);
    assert!(incomplete <= dropped, "{incomplete} rows > {dropped} drops");
    let empty_plant_cells = rows[1..]
        .iter()
        .filter(|l| l.split(',').skip(1).take(3 * 257 * 2).any(str::is_empty))
        .count() as u64;
    assert!(
        empty_plant_cells <= incomplete,
        "{empty_plant_cells} rows with an empty plant cell, {incomplete} reported"
    );
    // A run that lost records replays bit for bit up to the earliest tick
    // of a lost record, and says where it stopped.
    if dropped == 0 {
        common::assert_replays("tree256", &out);
    } else {
        assert_replays_up_to_the_drop("tree256", &out, &s);
    }
}

/// `armada run scenario --duration 6 hook… --out out`, which must succeed
/// and run every tick; its summary.
fn run_6s(label: &str, scenario: &str, hook: [&str; 2], out: &Path) -> Value {
    common::armada_ok(&["run", scenario, "--duration", "6", hook[0], hook[1]], out);
    let s = common::summary_json(out);
    report(label, &s);
    assert_eq!(s["deadline"]["ticks"], 6000, "ran every tick");
    s
}

/// The rows of a 6 s run, the records it dropped and its rows with empty
/// cells. Every tick has its row, whatever was dropped.
fn rows_and_drops(label: &str, out: &Path, s: &Value) -> (Vec<String>, u64, u64) {
    let rows = lines(&out.join("trajectory.csv"));
    let dropped = s["records_dropped"].as_u64().expect("records_dropped");
    let incomplete = s["incomplete_rows"].as_u64().unwrap_or(0);
    println!(
        "[{label}] {} of 6000 rows, {incomplete} with empty cells, {dropped} records dropped",
        rows.len() - 1
    );
    assert_eq!(rows.len(), 6001, "every tick's row");
    (rows, dropped, incomplete)
}

/// The replay of run `out`, which dropped records, reproduces every tick
/// before the earliest dropped one bit for bit and says where it stopped.
/// Returns that tick.
fn assert_replays_up_to_the_drop(label: &str, out: &Path, s: &Value) -> u64 {
    let dropped = s["records_dropped"].as_u64().expect("records_dropped");
    let first = s["first_dropped_tick"]
        .as_u64()
        .expect("a run that dropped records names the earliest tick of one");
    let o = common::armada(out, &["replay".as_ref(), out.as_os_str()]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    println!("[{label} replay] {}", stdout.trim_end());
    assert!(
        o.status.success()
            && stdout.contains(&format!("replayed {first} ticks"))
            && stdout.contains(&format!(
                "dropped {dropped} records, the earliest of tick {first}"
            ))
            && stdout.contains(&format!("first {first} rows match the run's bit for bit")),
        "[{label}] replay of a run that dropped {dropped} records from tick {first}: {stdout}{stderr}"
    );
    first
}

/// A writer that stops for 3 s (as one starved of the CPU would) while the
/// tasks go on makes their record queue overflow; the tasks never wait for
/// it. The run keeps every tick's row, counts the records it dropped and
/// names the earliest tick of one, and its replay reproduces every tick
/// before that one.
#[test]
fn a_stalled_writer_drops_records_and_the_run_replays_up_to_the_first() {
    let _m = machine();
    let dir = common::temp_dir("rt-writer-stall");
    let out = dir.join("run");
    let label = "chain8 threads, 3 s writer stall";
    let s = run_6s(
        label,
        &chain8(),
        ["--inject-writer-stall", "1000:3000000"],
        &out,
    );
    let (_, dropped, incomplete) = rows_and_drops(label, &out, &s);
    assert!(dropped > 0, "a 3 s writer stall overflows the queue");
    assert!(
        incomplete > 0 && incomplete <= dropped,
        "{incomplete} rows with empty cells for {dropped} drops"
    );
    let first = assert_replays_up_to_the_drop(label, &out, &s);
    assert!(
        first >= 1000,
        "records of tick {first} dropped before the writer stopped at tick 1000"
    );
}

#[test]
fn a_star_of_64_around_one_pinned_agent_runs_2s() {
    let _m = machine();
    let dir = common::temp_dir("rt-star64");
    let file = scenario_file(
        &dir,
        "star64",
        "chain8",
        &[
            ("kind = \"chain\"", "kind = \"star\""),
            ("agents = 8", "agents = 64"),
        ],
    );
    // Threads: the hub's state reaches its 63 listeners in place.
    let threads = dir.join("threads");
    let s = run(&["run", &file, "--duration", "2"], &threads);
    report("star64 threads 2 s", &s);
    assert_eq!(s["ticks"], 2000);
    assert_eq!(lines(&threads.join("trajectory.csv")).len(), 2001);
    assert_no_overruns("star64 threads 2 s", &s);
    // The hub's frame read over shared memory by 22 executors (21 of three
    // leaves each, and the plants): more than any fixed per-service limit.
    let hub = 64;
    let mut placement = String::from("[[executor]]\nname = \"plants\"\ncpu = 0\ntasks = [");
    placement.push_str(
        &(0..=64)
            .map(|i| format!("\"plant/{i}\""))
            .collect::<Vec<_>>()
            .join(", "),
    );
    placement.push_str(&format!(
        "]\n\n[[executor]]\nname = \"hub\"\ncpu = 1\ntasks = [\"leader\", \"agent/{hub}\"]\n"
    ));
    for (k, leaves) in (1..hub).collect::<Vec<_>>().chunks(3).enumerate() {
        let tasks: Vec<String> = leaves.iter().map(|i| format!("\"agent/{i}\"")).collect();
        placement.push_str(&format!(
            "\n[[executor]]\nname = \"leaves{k}\"\ncpu = 1\ntasks = [{}]\n",
            tasks.join(", ")
        ));
    }
    let placement_file = dir.join("star64-placement.toml");
    std::fs::write(&placement_file, placement).expect("placement");
    let spread = dir.join("spread");
    let s = run(
        &[
            "run",
            &file,
            "--duration",
            "2",
            "--placement",
            &placement_file.display().to_string(),
        ],
        &spread,
    );
    report("star64 23 executors 2 s", &s);
    assert_eq!(s["ticks"], 2000);
    assert_eq!(lines(&spread.join("trajectory.csv")).len(), 2001);
    // What this run shows is the fan-out over shared memory; 23 executors
    // sharing one core are not a placement held to zero overruns (their
    // count is printed above). Every miss carries a class and a cause.
    for m in s["deadline"]["misses"].as_array().expect("misses") {
        assert!(m["class"] == "preempted" || m["class"] == "overrun", "{m}");
        assert!(m["cause"].as_str().is_some_and(|c| !c.is_empty()), "{m}");
    }
    // Every one of the 23 executors ran its frames and reported its monitors.
    let reported = s["deadline"]["tasks"]
        .as_object()
        .expect("tasks")
        .values()
        .filter(|t| t["wakeup"]["count"].as_u64() == Some(2000))
        .filter_map(|t| t["executor"].as_str())
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    assert_eq!(reported, 23, "executors that ran all 2000 frames");
}

/// Runs `cmd`, returning its exit status, stderr and how long it took.
fn timed(cmd: &mut Command) -> (std::process::ExitStatus, String, Duration) {
    let started = Instant::now();
    let out = cmd.output().expect("spawn");
    (
        out.status,
        String::from_utf8_lossy(&out.stderr).into_owned(),
        started.elapsed(),
    )
}

#[test]
fn refused_real_time_ends_every_mode_with_an_error_naming_the_executor() {
    let _m = machine();
    if Command::new("setpriv").arg("--help").output().is_err() {
        panic!("setpriv (util-linux) is needed to run without CAP_SYS_NICE");
    }
    let before = shm_entries();
    for extra in [&[][..], &["--processes"][..]] {
        let dir = common::temp_dir("rt-refused");
        // Without CAP_SYS_NICE (and RLIMIT_RTPRIO 0) SCHED_FIFO is refused.
        let (status, stderr, took) = timed(
            Command::new("setpriv")
                .args(["--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice"])
                .arg(common::armada_bin())
                .args(["run", "--rt", "on", "--duration", "5", "-q", "--out"])
                .arg(&dir)
                .args(extra),
        );
        println!("[rt refused {extra:?}] {status} in {took:?}: {stderr}");
        assert!(
            !status.success(),
            "{extra:?}: --rt on without FIFO succeeded"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        let line = stderr
            .lines()
            .find(|l| l.starts_with("armada: error:"))
            .unwrap_or_else(|| panic!("no error line: {stderr}"));
        assert!(
            line.contains("executor plants") || line.contains("executor control"),
            "{line}"
        );
        assert!(line.contains("SCHED_FIFO"), "{line}");
        // Not a timing assertion of a unit of work: a run that waited for
        // its failed executor would hang until killed.
        assert!(took < Duration::from_secs(5), "{took:?}");
    }
    // Nothing left behind that breaks the next run.
    let dir = common::temp_dir("rt-after-refused");
    let s = run(&["run", "--duration", "1"], &dir);
    assert_eq!(s["ticks"], 1000);
    let after = shm_entries();
    println!("[rt refused] iceoryx2 entries in /dev/shm: {before} before, {after} after");
    assert!(after <= before, "{before} -> {after}");
}

#[test]
fn a_port_that_cannot_be_opened_ends_the_run_naming_it_within_1s() {
    let _m = machine();
    let before = shm_entries();
    let dir = common::temp_dir("rt-port");
    // A service of another payload type holds the control executor's frame
    // name from before the executors start: iceoryx2 refuses the port.
    let (status, stderr, took) = timed(
        Command::new(common::armada_bin())
            .args(["run", "--duration", "5", "-q", "--out"])
            .arg(&dir)
            .args(["--inject-port-conflict", "1"]),
    );
    println!("[port conflict] {status} in {took:?}: {stderr}");
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.starts_with("armada: error:"))
        .unwrap_or_else(|| panic!("no error line: {stderr}"));
    assert!(line.contains("/frame/1/control"), "{line}");
    assert!(line.contains("IncompatibleTypes"), "{line}");
    assert!(
        line.contains("executor plants") || line.contains("executor control"),
        "{line}"
    );
    let rows = std::fs::read_to_string(dir.join("trajectory.csv"))
        .map_or(0, |t| t.lines().count().saturating_sub(1));
    assert_eq!(rows, 0, "a run with a refused port ran ticks");
    // Not a timing assertion of a unit of work: a run that waited for its
    // failed executor would hang until killed.
    assert!(took < Duration::from_secs(1), "{took:?}");
    // Nothing left behind that breaks the next run.
    let dir = common::temp_dir("rt-after-port");
    let s = run(&["run", "--duration", "1"], &dir);
    assert_eq!(s["ticks"], 1000);
    let after = shm_entries();
    println!("[port conflict] iceoryx2 entries in /dev/shm: {before} before, {after} after");
    assert!(after <= before, "{before} -> {after}");
}

#[test]
fn sigterm_during_start_up_ends_the_run_within_1s() {
    let _m = machine();
    let dir = common::temp_dir("rt-sigterm");
    // 34 task processes: start-up takes a good part of a second.
    let file = scenario_file(&dir, "chain32", "chain8", &[("agents = 8", "agents = 32")]);
    let before = shm_entries();
    for delay_ms in [50u64, 200] {
        let out = dir.join(format!("run-{delay_ms}"));
        let child = Command::new(common::armada_bin())
            .args(["run", &file, "--processes", "--placement", "per-agent"])
            .args(["--duration", "30", "-q", "--out"])
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn");
        std::thread::sleep(Duration::from_millis(delay_ms));
        let sent = Instant::now();
        let rc = unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        assert_eq!(rc, 0);
        let done = child.wait_with_output().expect("wait");
        let took = sent.elapsed();
        let stderr = String::from_utf8_lossy(&done.stderr);
        println!(
            "[sigterm +{delay_ms} ms] {} {took:?}: {stderr}",
            done.status
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        if done.status.success() {
            // The run had started: it stopped cleanly at a common tick.
            assert!(out.join("summary.json").is_file());
        } else {
            assert!(
                stderr.contains("stopped by a signal during start-up"),
                "{stderr}"
            );
        }
        assert!(took < Duration::from_secs(1), "took {took:?} after SIGTERM");
    }
    std::thread::sleep(Duration::from_millis(100));
    let s = run(&["run", "--duration", "1"], &dir.join("after"));
    assert_eq!(s["ticks"], 1000);
    let after = shm_entries();
    println!("[sigterm] iceoryx2 entries in /dev/shm: {before} before, {after} after");
    assert!(after <= before, "{before} -> {after}");
}

/// Every recorded state of `trajectory.csv` is finite and every applied
/// torque within `limit[j]` (joint j+1); returns the rows.
fn assert_finite_and_within(label: &str, traj: &Path, limit: &[f64]) -> Vec<Vec<f64>> {
    let text = lines(traj);
    let header: Vec<&str> = text[0].split(',').collect();
    let mut rows = Vec::with_capacity(text.len());
    for (k, line) in text[1..].iter().enumerate() {
        let row: Vec<f64> = line.split(',').map(common::cell).collect();
        for (c, &v) in row.iter().enumerate() {
            let name = header[c];
            if name.starts_with('q') || name.starts_with("dq") {
                assert!(v.is_finite(), "[{label}] tick {k}: {name} = {v}");
            }
            if name.starts_with("tau") && !name.starts_with("tauc") {
                let j: usize = name
                    .rsplit('_')
                    .next()
                    .and_then(|j| j.parse().ok())
                    .expect("joint");
                assert!(
                    v.abs() <= limit[j - 1],
                    "[{label}] tick {k}: {name} = {v} beyond its limit {}",
                    limit[j - 1]
                );
            }
        }
        rows.push(row);
    }
    rows
}

/// Tracking error ‖q_i − q_0‖ of agent `i` in a 2-dof trajectory row.
fn tracking(row: &[f64], i: usize) -> f64 {
    let (q0, qi) = ((row[1], row[4]), (row[1 + 6 * i], row[4 + 6 * i]));
    ((qi.0 - q0.0).powi(2) + (qi.1 - q0.1).powi(2)).sqrt()
}

#[test]
fn a_stalled_control_executor_puts_every_plant_in_safe_stop_and_the_run_recovers() {
    let _m = machine();
    let dir = common::temp_dir("rt-stall");
    // Agent 2 computes for 50 ms in tick 2000: the control frame of tick
    // 2000 and the next ~50 go out late, and no plant has a fresh command.
    let limits = [160.0, 135.0];
    for (label, extra) in [("threads", &[][..]), ("processes", &["--processes"][..])] {
        let out = dir.join(label);
        let mut args = vec![
            "run",
            "--duration",
            "4",
            "--inject-overrun",
            "agent/2@2000:50000",
        ];
        args.extend_from_slice(extra);
        let s = run(&args, &out);
        report(&format!("stall {label}"), &s);
        let events = s["safety"]["events"].as_array().expect("events");
        let watchdog = s["safety"]["watchdog_ms"].as_f64().expect("watchdog_ms") as u64;
        for plant in 0..=2 {
            let task = format!("plant/{plant}");
            let mine: Vec<&Value> = events
                .iter()
                .filter(|e| e["task"] == task.as_str())
                .collect();
            // In safe stop at 2000 + watchdog: the last change by then is a
            // stop (one a host stall caused just before counts too).
            let by = 2000 + watchdog;
            let last = mine
                .iter()
                .rfind(|e| e["tick"].as_u64().is_some_and(|k| k <= by))
                .unwrap_or_else(|| panic!("[{label}] {task}: no safe stop by tick {by}: {mine:?}"));
            println!("[stall {label}] {task}: {last}");
            assert!(
                last["event"]
                    .as_str()
                    .is_some_and(|e| e.starts_with("safe stop:")),
                "[{label}] {task} not in safe stop at tick {by}: {last}"
            );
            // ... and out of it again afterwards.
            let ended = mine
                .iter()
                .find(|e| {
                    e["tick"].as_u64().is_some_and(|k| k > by)
                        && e["event"]
                            .as_str()
                            .is_some_and(|e| e.starts_with("safe stop ended"))
                })
                .unwrap_or_else(|| panic!("[{label}] {task} never resumed: {mine:?}"));
            if plant > 0 {
                let rows = assert_finite_and_within(label, &out.join("trajectory.csv"), &limits);
                let from = ended["tick"].as_u64().expect("tick") as usize;
                let back = rows[from..].iter().position(|r| tracking(r, plant) < 1e-2);
                println!(
                    "[stall {label}] agent {plant}: back within 1e-2 rad {back:?} ticks after the stop"
                );
                assert!(
                    back.is_some(),
                    "[{label}] agent {plant} never tracked again"
                );
            }
        }
    }
}

#[test]
fn per_agent_chain32_that_cannot_keep_up_stays_bounded() {
    let _m = machine();
    let dir = common::temp_dir("rt-chain32");
    let file = scenario_file(
        &dir,
        "chain32",
        "chain8",
        &[
            ("agents = 8", "agents = 32"),
            ("name = \"chain8\"", "name = \"chain32\""),
        ],
    );
    let out = dir.join("run");
    // 32 agent processes at ~15–25 µs a hop cannot fit 1 ms on 2 cores
    // (`armada check` says so; --force runs it anyway).
    let started = Instant::now();
    let o = Command::new(common::armada_bin())
        .args(["run", &file, "--processes", "--placement", "per-agent"])
        .args(["--duration", "5", "--force", "-q", "--out"])
        .arg(&out)
        .output()
        .expect("spawn armada");
    let stderr = String::from_utf8_lossy(&o.stderr);
    println!(
        "[chain32] {} in {:?}\n{stderr}",
        o.status,
        started.elapsed()
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    if !o.status.success() {
        let line = stderr
            .lines()
            .find(|l| l.starts_with("armada: error:"))
            .unwrap_or_else(|| panic!("no error line: {stderr}"));
        assert!(
            line.contains("in safe stop for") && line.contains("max_safe_stop_ms"),
            "ended for another reason: {line}"
        );
    }
    common::assert_replays("chain32", &out);
    let rows = assert_finite_and_within("chain32", &out.join("trajectory.csv"), &[400.0, 350.0]);
    println!(
        "[chain32] {} rows, every state finite, every torque within its limit",
        rows.len()
    );
    assert!(rows.len() > 1000, "{} rows", rows.len());
}

#[test]
fn replay_names_the_first_tick_task_and_column_of_an_altered_input() {
    let _m = machine();
    let dir = common::temp_dir("rt-alter");
    run(&["run", "--duration", "2"], &dir);
    // dataflow.bin (src/dataflow.rs): after the 8-byte magic, plant entries
    // of 17 bytes and controller entries of 19 + 2n bytes. Find agent 1's
    // first tick from 1000 on in which it computed with its input (agent 2)
    // fresh, and tell the replay it used agent 2's state of the tick before.
    let path = dir.join("dataflow.bin");
    let mut b = std::fs::read(&path).expect("dataflow.bin");
    let mut at = 8;
    let altered = loop {
        assert!(
            at < b.len(),
            "agent 1 never computed with a fresh input after tick 1000"
        );
        let tick = u64::from_le_bytes(b[at + 1..at + 9].try_into().expect("8 bytes"));
        if b[at] == 0 {
            at += 17;
            continue;
        }
        let id = u32::from_le_bytes(b[at + 10..at + 14].try_into().expect("4 bytes"));
        let n = usize::from(u16::from_le_bytes([b[at + 17], b[at + 18]]));
        let age = u16::from_le_bytes([b[at + 19], b[at + 20]]);
        if b[at + 9] == 3 && id == 1 && tick >= 1000 && b[at + 14] == 1 && n == 1 && age == 0 {
            b[at + 19] = 1;
            break tick;
        }
        at += 19 + 2 * n;
    };
    std::fs::write(&path, &b).expect("write dataflow.bin");
    let out = Command::new(common::armada_bin())
        .arg("replay")
        .arg(&dir)
        .output()
        .expect("spawn armada replay");
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("[alter] agent 1's input of tick {altered} made one tick older: {stderr}");
    assert!(
        !out.status.success(),
        "an altered recording replayed as identical"
    );
    let want = format!("first difference in tick {altered}, task plant/1, column tau1_1");
    assert!(stderr.contains(&want), "wanted {want:?} in {stderr}");
}
