//! `armada hil` on this host: the plant host on its own clock, controller
//! processes, faults from the seeded plan. One global lock; CI runs these
//! with `--test-threads=1` like the other real-time tests.
//!
//! A real-time rehearsal is judged for control only through its replay:
//! every run here must replay bit for bit over the whole run (`armada
//! replay`), whatever the host did to it. The paper's bounds and the fault
//! cases' bounds are asserted on the lockstep rehearsal of the same plan
//! (`armada hil --lockstep`: the plan's data flow on a host that never
//! stalls, deterministic), exactly, with no branch on how quiet the host was.
//!
//! Faults are checked per tick against the run's recorded plan: a message
//! the plan dropped on an edge is not used on any tick the receiver computed
//! (its age there is at least 1, or 0 only because the sender ran ahead and
//! a newer message of it was used), and every message used is one the
//! sender computed and the plan delivered.

mod common;

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use armada::hil::child::{EDGE_BYTES, EdgeAge, MISSING_AGE};
use armada::hil::fault::FaultPlan;
use armada::scenario::Scenario;
use armada_agents::ExchangePolicy;
use serde_json::Value;

static MACHINE: Mutex<()> = Mutex::new(());

fn machine() -> MutexGuard<'static, ()> {
    MACHINE.lock().unwrap_or_else(|e| e.into_inner())
}

fn hil(label: &str, faults: &[&str]) -> (common::TempDir, Value) {
    hil_with(label, faults, &[])
}

fn hil_with(label: &str, faults: &[&str], extra: &[&str]) -> (common::TempDir, Value) {
    let dir = common::temp_dir(label);
    let mut cmd = Command::new(common::armada_bin());
    cmd.args(["hil", "--duration", "5", "--json", "--out"])
        .arg(&dir)
        .args(extra);
    for f in faults {
        cmd.arg("--fault").arg(f);
    }
    let out = cmd.output().expect("spawn armada hil");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{label}: armada hil failed:\n{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{label}: {stderr}");
    let s = common::summary_json(&dir);
    let h = &s["hil"];
    let ph = &h["plant_host"];
    println!(
        "[{label}] plant host wake-up p50 {} µs p99 {} µs max {} µs, late frames {}",
        ph["wakeup_p50_us"], ph["wakeup_p99_us"], ph["wakeup_max_us"], ph["late_frames"]
    );
    for (i, c) in ph["commands"].as_array().into_iter().flatten().enumerate() {
        println!(
            "[{label}] plant {i}: on time {} late {} missing {} rejected {} safe-stop ticks {}",
            c["on_time"], c["late"], c["missing"], c["rejected"], c["safe_stop_ticks"]
        );
    }
    println!(
        "[{label}] graph health {} staleness {}",
        h["graph_health"], h["staleness_ticks"]
    );
    common::assert_replays(label, &dir);
    (dir, s)
}

/// The lockstep rehearsal of `faults` (5 s); its directory and summary.
fn lockstep(label: &str, faults: &[&str]) -> (common::TempDir, Value) {
    let dir = common::temp_dir(&format!("{label}-lockstep"));
    let mut cmd = Command::new(common::armada_bin());
    cmd.args(["hil", "--lockstep", "--duration", "5", "--json", "--out"])
        .arg(&dir);
    for f in faults {
        cmd.arg("--fault").arg(f);
    }
    let out = cmd.output().expect("spawn armada hil --lockstep");
    assert!(
        out.status.success(),
        "{label}: armada hil --lockstep failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = common::summary_json(&dir);
    (dir, s)
}

/// The scenario a run directory was run with: the `scenario.toml` that
/// `armada hil` records there, or else the embedded paper scenario (the one
/// `armada hil` runs without `--scenario`).
fn run_scenario(dir: &Path) -> Scenario {
    let recorded = dir.join("scenario.toml");
    let path = if recorded.exists() {
        recorded
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper.toml")
    };
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    Scenario::from_toml(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The edge ages agent `agent` (generation 0) recorded: one per input per
/// tick it computed.
fn edge_ages(dir: &Path, agent: u32) -> Vec<EdgeAge> {
    let path = dir.join(format!("hil/agent-{agent}.0.edges"));
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(
        bytes.len() % EDGE_BYTES,
        0,
        "{}: {} bytes, not whole records",
        path.display(),
        bytes.len()
    );
    bytes
        .chunks_exact(EDGE_BYTES)
        .map(|r| EdgeAge::decode(r.try_into().expect("one record")))
        .collect()
}

/// An edge age as printed (`never received` for [`MISSING_AGE`]: nothing valid was
/// ever received on the edge).
fn age_text(age: u32) -> String {
    if age == MISSING_AGE {
        "never received".into()
    } else {
        count(u64::from(age), "tick")
    }
}

/// `1 <what>`, `n <what>s`.
fn count(n: u64, what: &str) -> String {
    if n == 1 {
        format!("1 {what}")
    } else {
        format!("{n} {what}s")
    }
}

/// Trajectory columns by name.
struct Traj {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Traj {
    fn read(dir: &Path) -> Self {
        let text = std::fs::read_to_string(dir.join("trajectory.csv")).expect("trajectory.csv");
        let mut lines = text.lines();
        let header = lines
            .next()
            .expect("header")
            .split(',')
            .map(str::to_owned)
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(common::cell).collect())
            .collect();
        Self { header, rows }
    }
    fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    }
    /// max_j |q_i,j − q_0,j| at row k.
    fn tracking(&self, agent: usize, k: usize) -> f64 {
        (1..=2)
            .map(|j| {
                (self.rows[k][self.col(&format!("q{agent}_{j}"))]
                    - self.rows[k][self.col(&format!("q0_{j}"))])
                .abs()
            })
            .fold(0.0, f64::max)
    }
    /// Median of agent i's tracking error over the second half of the run
    /// (long enough that one host stall cannot fill most of it).
    fn late_median(&self, agent: usize) -> f64 {
        let n = self.rows.len();
        let mut e: Vec<f64> = (n / 2..n).map(|k| self.tracking(agent, k)).collect();
        e.sort_by(f64::total_cmp);
        e[e.len() / 2]
    }
    /// max_j relative error of agent i's mass estimates at row k.
    fn mass_error(&self, agent: usize, k: usize, truth: &[f64]) -> f64 {
        (1..=2)
            .map(|j| {
                (self.rows[k][self.col(&format!("theta{agent}_{j}"))] - truth[j - 1]).abs()
                    / truth[j - 1]
            })
            .fold(0.0, f64::max)
    }
}

fn truth(s: &Value, agent: usize) -> Vec<f64> {
    s["true_masses"][agent - 1]
        .as_array()
        .expect("masses")
        .iter()
        .map(|m| m.as_f64().expect("mass"))
        .collect()
}

/// The paper's bounds: every agent tracks within 1e-2 rad before 1.0 s and
/// its masses are within 2 % before 1.5 s.
fn assert_paper_bounds(label: &str, s: &Value) {
    for a in s["agents"].as_array().expect("agents") {
        let i = a["id"].as_u64().expect("agent id") as usize;
        let mass = a["mass_settle_s_2pct"].as_f64();
        let settle = a["track_settle_s_1e-2"].as_f64();
        println!(
            "[{label}] agent {i}: tracking 1e-2 settled at {settle:?} s, masses 2 % at {mass:?} s"
        );
        assert!(
            mass.is_some_and(|m| m < 1.5),
            "{label}: agent {i} masses within 2 % at {mass:?}"
        );
        assert!(
            settle.is_some_and(|x| x < 1.0),
            "{label}: agent {i} tracking settled at {settle:?}"
        );
    }
}

/// Under faults the paper's bounds are not claimed; every agent must still
/// converge: masses within 2 % (and staying there from some time on), and
/// tracking under 1e-2 rad for most of the second half of the run.
fn assert_converges(label: &str, s: &Value, t: &Traj, tracking: f64) {
    for a in s["agents"].as_array().expect("agents") {
        let i = a["id"].as_u64().expect("agent id") as usize;
        let mass = a["mass_settle_s_2pct"].as_f64();
        println!("[{label}] agent {i}: masses within 2 % from {mass:?} s");
        assert!(
            mass.is_some_and(|m| m < 4.0),
            "{label}: agent {i} masses {mass:?}"
        );
        let median = t.late_median(i);
        println!(
            "[{label}] agent {i}: median tracking error over the second half {median:.2e} rad"
        );
        assert!(
            median < tracking,
            "{label}: agent {i} median error {median}"
        );
    }
}

#[test]
fn nominal_hil_meets_the_paper_bounds_and_shares_no_world_writable_memory() {
    let _m = machine();
    // Watch /dev/shm while the run is on.
    let done = Arc::new(AtomicBool::new(false));
    let watcher = {
        let done = Arc::clone(&done);
        std::thread::spawn(move || {
            use std::os::unix::fs::PermissionsExt;
            let mut seen = 0usize;
            let mut open = Vec::new();
            while !done.load(Ordering::Relaxed) {
                for e in std::fs::read_dir("/dev/shm")
                    .into_iter()
                    .flatten()
                    .flatten()
                {
                    let name = e.file_name().to_string_lossy().into_owned();
                    if !name.starts_with("iox2_") {
                        continue;
                    }
                    if let Ok(m) = e.metadata() {
                        seen += 1;
                        if m.permissions().mode() & 0o002 != 0 {
                            open.push(format!("{name} {:o}", m.permissions().mode()));
                        }
                    }
                }
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            (seen, open)
        })
    };
    let (dir, s) = hil("hil-nominal", &[]);
    done.store(true, Ordering::Relaxed);
    let (seen, open) = watcher.join().expect("watcher");
    println!("[hil-nominal] /dev/shm iceoryx2 entries seen: {seen}; world-writable: {open:?}");
    assert!(seen > 0, "the run created no shared memory under /dev/shm");
    assert!(open.is_empty(), "world-writable shared memory: {open:?}");
    let ph = &s["hil"]["plant_host"]["commands"];
    println!("[hil-nominal] {dir:?}: commands {ph}");
    let (_, l) = lockstep("hil-nominal", &[]);
    assert_paper_bounds("hil-nominal-lockstep", &l);
}

#[test]
fn killed_agent_restarts_from_its_estimator_snapshot() {
    let _m = machine();
    // Agent 1's record writer stops at tick 1900, until after the kill:
    // what it computed from there on is only in its crash journal, and the
    // replay (in `hil_with`) needs every tick of it.
    let (dir, s) = hil_with(
        "hil-kill",
        &["kill:agent=1,at=2.0"],
        &["--inject-writer-stall", "agent/1@1900:500000"],
    );
    let h = &s["hil"];
    let r = &h["restarts"][0];
    println!("[hil-kill] restart {r}");
    let restarted = r["restarted_at_tick"].as_u64().expect("a restart") as usize;
    let snap = r["snapshot_tick"]
        .as_u64()
        .expect("resumed from a snapshot") as usize;
    assert!(
        snap >= 1900 && snap <= restarted,
        "snapshot of tick {snap}, restart at {restarted}"
    );
    let gen1 = h["controllers"]
        .as_array()
        .expect("controllers")
        .iter()
        .find(|c| c["role"] == "agent/1" && c["generation"] == 1)
        .expect("generation 1 of agent 1 reported");
    assert_eq!(gen1["restored_from"].as_u64(), Some(snap as u64));
    let tl = std::fs::read_to_string(dir.join("timeline.jsonl")).expect("timeline");
    assert!(
        tl.contains("\"killed\"") && tl.contains("\"restarted\""),
        "{tl}"
    );
    let killed: Value = tl
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .find(|e| e["event"] == "killed")
        .expect("a killed event");
    let recovered = killed["detail"]["records_recovered"]
        .as_u64()
        .unwrap_or_else(|| panic!("no records_recovered: {killed}"));
    println!("[hil-kill] records written from the journal after the kill: {recovered}");
    // At least the flow record of each tick from 1900 to the kill (2000).
    assert!(recovered >= 100, "{killed}");
    assert_eq!(killed["detail"]["records_overwritten"], false, "{killed}");
    // Control, on the lockstep rehearsal: agent 1 dead over ticks
    // 2000..2050, back from its snapshot of tick 1999.
    let (dir, s) = lockstep("hil-kill", &["kill:agent=1,at=2.0"]);
    let restarted = 2000 + armada::hil::lockstep::RESTART_TICKS as usize;
    let t = Traj::read(&dir);
    let truth = truth(&s, 1);
    let worst = (restarted..t.rows.len())
        .map(|k| t.mass_error(1, k, &truth))
        .fold(0.0, f64::max);
    println!(
        "[hil-kill] agent 1 worst mass error after the restart: {:.3} %",
        worst * 100.0
    );
    assert!(worst < 0.02, "masses left 2 % after the restart: {worst}");
    let back = (restarted..t.rows.len())
        .find(|&k| t.tracking(1, k) < 1e-2)
        .expect("tracking back");
    println!(
        "[hil-kill] tracking back under 1e-2 rad {} ticks after the restart",
        back - restarted
    );
    assert!(
        back - restarted <= 1000,
        "tracking back only after {} ticks",
        back - restarted
    );
}

/// One counter of one input stream, summed over the controllers of a HIL
/// summary (`hil.controllers[].streams[]`).
fn stream_count(h: &Value, stream: &str, field: &str) -> u64 {
    h["controllers"]
        .as_array()
        .expect("controllers")
        .iter()
        .flat_map(|c| c["streams"].as_array().into_iter().flatten())
        .filter(|x| x["stream"] == stream)
        .map(|x| {
            x[field]
                .as_u64()
                .unwrap_or_else(|| panic!("{stream}: no {field}"))
        })
        .sum()
}

#[test]
fn drops_on_an_edge_show_in_staleness_and_every_agent_converges() {
    let _m = machine();
    let (dir, s) = hil_with("hil-drop", &["drop:edge=2->1,p=0.05"], &["--report"]);
    let h = &s["hil"];
    let st = h["staleness_ticks"]["2->1"]
        .as_object()
        .expect("edge 2->1 staleness");
    let total: u64 = st.values().map(|v| v.as_u64().expect("count")).sum();
    let fresh = st.get("0").and_then(Value::as_u64).unwrap_or(0);
    let dropped = stream_count(h, "agent/1 <- agent/2", "dropped");
    let stale = total - fresh;
    println!("[hil-drop] 2->1: {dropped} dropped, {stale} of {total} ticks used a stale message");
    // Per tick, against the run's plan. Agent 1 records, for every tick k it
    // computed, the age of agent 2's message it used: k − u for a message of
    // tick u < k, 0 for one of tick k or newer, MISSING_AGE when it held
    // none. A message it used passed the plan (was not dropped) and was
    // published, so agent 2 computed its tick. A newer one (u > k) is used
    // when agent 2 ran ahead: its message of tick u arrived while agent 1
    // still waited for tick k (a host stall or preemption hit agent 1 late
    // in its wait); agent 2 then held plant sample u, which the plant host
    // publishes after arm 1's of the same tick, so agent 1's next computed
    // tick, the newest sample it found, is at least u. Ticks agent 1
    // skipped after a host stall are not in its edge file, though their
    // dropped messages count in `dropped` when drained.
    let scenario = run_scenario(&dir);
    assert_eq!(
        scenario.exchange,
        ExchangePolicy::SameTick,
        "the tick a record needs is its own tick only under same-tick exchange"
    );
    let plan = FaultPlan::load(&dir, &scenario).expect("the run's fault plan");
    let from_2: Vec<EdgeAge> = edge_ages(&dir, 1)
        .into_iter()
        .filter(|e| e.from == 2)
        .collect();
    assert!(
        from_2.windows(2).all(|w| w[0].tick < w[1].tick),
        "agent 1's edge records of agent 2 are not one per tick in tick order"
    );
    // Agent 2's computed ticks: one record per tick for its input, the leader.
    let computed_2: BTreeSet<u64> = edge_ages(&dir, 2).iter().map(|e| e.tick).collect();
    let delivered = |u: u64| computed_2.contains(&u) && !plan.drops(2, 1, u);
    // Per record: the message used must be one agent 2 sent and the plan
    // delivered (`unaccounted`: records where it is not); `ran_ahead`: the
    // ticks on which it was a newer one.
    let mut unaccounted = Vec::new();
    let mut ran_ahead = Vec::new();
    for (n, e) in from_2.iter().enumerate() {
        let next = from_2.get(n + 1).map_or(u64::MAX, |x| x.tick);
        match e.age {
            MISSING_AGE => {}
            0 if delivered(e.tick) => {}
            0 => {
                if computed_2
                    .range(e.tick + 1..=next)
                    .any(|&u| !plan.drops(2, 1, u))
                {
                    ran_ahead.push(e.tick);
                } else {
                    unaccounted.push((e.tick, e.age));
                }
            }
            age => {
                if !e.tick.checked_sub(u64::from(age)).is_some_and(delivered) {
                    unaccounted.push((e.tick, age));
                }
            }
        }
    }
    let lost: Vec<&EdgeAge> = from_2.iter().filter(|e| plan.drops(2, 1, e.tick)).collect();
    let lost_age1 = lost.iter().filter(|e| e.age == 1).count() as u64;
    let lost_never = lost.iter().filter(|e| e.age == MISSING_AGE).count();
    let lost_ahead = lost.iter().filter(|e| ran_ahead.contains(&e.tick)).count();
    println!(
        "[hil-drop] 2->1: agent 1 computed {} ticks, {} of them with their message dropped \
         ({lost_age1} used the previous tick's, {lost_never} had none yet, {lost_ahead} a newer \
         one); agent 2 ran ahead on {}: {ran_ahead:?}",
        from_2.len(),
        lost.len(),
        count(ran_ahead.len() as u64, "tick")
    );
    // The dropped message of a computed tick was not used: the age is at
    // least 1, or 0 from a newer message agent 2 ran ahead with.
    let used_dropped: Vec<u64> = lost
        .iter()
        .filter(|e| e.age == 0 && !ran_ahead.contains(&e.tick))
        .map(|e| e.tick)
        .collect();
    assert!(
        used_dropped.is_empty(),
        "agent 1 recorded agent 2's message of tick {} as used though the plan dropped it \
         and agent 2 did not run ahead ({} such ticks)",
        used_dropped[0],
        used_dropped.len()
    );
    assert!(
        unaccounted.is_empty(),
        "agent 1 used a message of agent 2 that the plan dropped or agent 2 never sent: \
         first at tick {} (age {}), {} such ticks",
        unaccounted[0].0,
        age_text(unaccounted[0].1),
        unaccounted.len()
    );
    assert!(
        lost.len() > 150 && lost.len() < 350,
        "5 % of ~5000 computed ticks, got {}",
        lost.len()
    );
    let lost = lost.len() as u64;
    // The summary's staleness of 2->1 is agent 1's edge file.
    assert_eq!(total, from_2.len() as u64, "2->1 uses in summary.json");
    assert_eq!(
        stale,
        from_2.iter().filter(|e| e.age != 0).count() as u64,
        "stale 2->1 uses in summary.json"
    );
    let (_, l) = lockstep("hil-drop", &["drop:edge=2->1,p=0.05"]);
    assert_paper_bounds("hil-drop-lockstep", &l);
    // The drops show in the report's staleness figure and its data: the
    // age-1 uses are those of agent 1's edge file, and most dropped computed
    // ticks are among them (the previous tick's message came).
    let csv = std::fs::read_to_string(dir.join("staleness.csv")).expect("staleness.csv");
    let age1: u64 = csv
        .lines()
        .filter_map(|l| l.strip_prefix("2->1,1,"))
        .map(|c| c.parse::<u64>().expect("count"))
        .sum();
    let recorded_age1 = from_2.iter().filter(|e| e.age == 1).count() as u64;
    assert_eq!(
        age1, recorded_age1,
        "staleness.csv age-1 uses of 2->1 against agent 1's edge file"
    );
    assert!(
        age1 >= lost / 2,
        "age-1 uses of 2->1: {age1} for {lost} dropped computed ticks"
    );
    let png = std::fs::File::open(dir.join("staleness.png")).expect("staleness.png");
    let info = png::Decoder::new(std::io::BufReader::new(png))
        .read_info()
        .expect("staleness.png decodes");
    assert_eq!((info.info().width, info.info().height), (1200, 800));
    // The run is replayable from its directory: same seed, same faults.
    let again = common::temp_dir("hil-replay");
    let out = Command::new(common::armada_bin())
        .args(["hil", "--duration", "1", "--json", "--replay"])
        .arg(&dir)
        .arg("--out")
        .arg(&again)
        .output()
        .expect("spawn armada hil --replay");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plan = |d: &Path| std::fs::read_to_string(d.join("faults.toml")).expect("faults.toml");
    assert_eq!(plan(&again), plan(&dir), "the replay's fault plan differs");
}

#[test]
fn nan_burst_is_rejected_and_never_reaches_a_torque() {
    let _m = machine();
    let (dir, s) = hil("hil-nan", &["nan:plant=2,at=2.0,ticks=10"]);
    let h = &s["hil"];
    assert_eq!(h["plant_host"]["nan_published"].as_u64(), Some(10));
    let rejected = stream_count(h, "agent/2 <- plant/2", "non_finite");
    println!("[hil-nan] agent 2 rejected {rejected} non-finite samples");
    // A sample the agent skipped while catching up after a host stall is
    // never looked at (its buffer keeps the newest 4). So: at most the 10,
    // and if none was rejected, agent 2 computed no tick of the burst.
    assert!(rejected <= 10, "{rejected}");
    if rejected == 0 {
        let edges = std::fs::read(dir.join("hil/agent-2.0.edges")).expect("agent 2 edge ages");
        let computed_in_burst = edges
            .chunks_exact(20)
            .filter(|r| {
                let mut b = [0u8; 8];
                b.copy_from_slice(&r[..8]);
                (2000..2010).contains(&u64::from_le_bytes(b))
            })
            .count();
        println!(
            "[hil-nan] no sample of the burst reached agent 2 (host stall): {computed_in_burst} ticks computed in it"
        );
        assert_eq!(
            computed_in_burst, 0,
            "agent 2 computed burst ticks without rejecting any"
        );
    }
    let t = Traj::read(&dir);
    let taus: Vec<usize> = (0..t.header.len())
        .filter(|&i| t.header[i].starts_with("tau"))
        .collect();
    for (k, row) in t.rows.iter().enumerate() {
        for &i in &taus {
            assert!(row[i].is_finite(), "tick {k}: {} = {}", t.header[i], row[i]);
        }
    }
}

#[test]
fn command_loss_puts_the_plants_into_safe_stop_within_the_watchdog() {
    let _m = machine();
    let (dir, s) = hil(
        "hil-watchdog",
        &["stall:agent=1,at=2.0,ms=300", "stall:agent=2,at=2.0,ms=300"],
    );
    let tl = std::fs::read_to_string(dir.join("timeline.jsonl")).expect("timeline");
    let events: Vec<Value> = tl
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).expect("json line"))
        .filter(|e| {
            e["event"]
                .as_str()
                .is_some_and(|x| x.starts_with("watchdog"))
        })
        .collect();
    for plant in [1u64, 2] {
        // The plant's watchdog state at tick 2020, 20 ms after the loss: the
        // last watchdog event up to then is a trip (one a host stall caused
        // earlier and that never resumed counts: the arm is stopped either way).
        let last = events
            .iter()
            .filter(|e| e["detail"]["plant"].as_u64() == Some(plant))
            .rfind(|e| e["tick"].as_u64().is_some_and(|k| k <= 2020))
            .unwrap_or_else(|| panic!("plant {plant}: no watchdog event by tick 2020"));
        println!("[hil-watchdog] plant {plant}: last watchdog event by tick 2020: {last}");
        assert!(
            last["event"]
                .as_str()
                .is_some_and(|x| x.starts_with("watchdog tripped")),
            "plant {plant} not in safe stop 20 ms after the loss: {last}"
        );
    }
    let ph = &s["hil"]["plant_host"]["commands"];
    assert!(ph[1]["safe_stop_ticks"].as_u64().expect("ticks") >= 200);
}

#[test]
fn delay_drift_and_leader_loss_show_in_staleness_and_graph_health() {
    let _m = machine();
    let (dir, s) = hil(
        "hil-delay",
        &[
            "delay:edge=2->1,by=3",
            "drift:ppm=200",
            "leader-loss:at=2.5,ms=100",
        ],
    );
    let h = &s["hil"];
    // Every fresh use of 2->1 is 3 ticks old: the delay is applied.
    let st = h["staleness_ticks"]["2->1"].as_object().expect("2->1");
    let total: u64 = st.values().map(|v| v.as_u64().expect("count")).sum();
    let age3 = st.get("3").and_then(Value::as_u64).unwrap_or(0);
    let age0 = st.get("0").and_then(Value::as_u64).unwrap_or(0);
    println!("[hil-delay] 2->1: {age3} of {total} uses 3 ticks old, {age0} fresh");
    assert_eq!(age0, 0, "a delayed edge delivered a same-tick message");
    assert!(age3 * 10 >= total * 8, "{age3} of {total}");
    // The leader's 100 ms silence (ticks 2500..2600): the leader withheld
    // its state for at most those 100 ticks, and agent 2 mostly used leader
    // data from before the window. Not always: after a host stall agent 2
    // may compute an old sample of the window late, when the leader has
    // already published again after it; that newer state is used (age 0).
    // The graph was unhealthy then and recovered after.
    let leader = h["controllers"]
        .as_array()
        .expect("controllers")
        .iter()
        .find(|c| c["role"] == "leader")
        .expect("leader outcome");
    let withheld = leader["leader_withheld"].as_u64().expect("withheld");
    println!("[hil-delay] leader withheld its state in {withheld} ticks");
    assert!((1..=100).contains(&withheld), "withheld {withheld}");
    let edges = std::fs::read(dir.join("hil/agent-2.0.edges")).expect("agent 2 edge ages");
    let (mut in_window, mut stale) = (0u64, 0u64);
    for r in edges.chunks_exact(20) {
        let word = |i: usize, n: usize| {
            let mut b = [0u8; 8];
            b[..n].copy_from_slice(&r[i..i + n]);
            u64::from_le_bytes(b)
        };
        let (tick, from, age) = (word(0, 8), word(8, 4), word(16, 4));
        if from == 0 && (2510..2600).contains(&tick) {
            in_window += 1;
            if tick.saturating_sub(age) < 2500 {
                stale += 1;
            }
        }
    }
    println!(
        "[hil-delay] agent 2: {stale} of {in_window} ticks in the window used pre-window leader data"
    );
    assert!(
        in_window > 0,
        "agent 2 never ran during the leader-loss window"
    );
    assert!(stale * 2 >= in_window, "{stale} of {in_window}");
    let tl = std::fs::read_to_string(dir.join("timeline.jsonl")).expect("timeline");
    let events: Vec<Value> = tl
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    // Graph health during the window: the last health event by tick 2520 is
    // "unhealthy" (it may have started earlier, in a host stall), and it
    // recovers after the window.
    let health: Vec<&Value> = events
        .iter()
        .filter(|e| e["event"] == "graph unhealthy" || e["event"] == "graph recovered")
        .collect();
    let at_2520 = health
        .iter()
        .rfind(|e| e["tick"].as_u64().is_some_and(|k| k <= 2520))
        .expect("a health event by tick 2520");
    assert_eq!(at_2520["event"], "graph unhealthy", "{tl}");
    assert!(
        health.iter().any(|e| e["event"] == "graph recovered"
            && e["tick"]
                .as_u64()
                .is_some_and(|k| (2520..3500).contains(&k))),
        "{tl}"
    );
    assert_adaptation_freezes_on_stale_leader_data(&dir, &s);
    // The plant host ran 200 ppm slow: 5 s of its ticks end about 1 ms late.
    let f = std::fs::read_to_string(dir.join("faults.toml")).expect("faults.toml");
    assert!(f.contains("drift:ppm=200"), "{f}");
    // Control, on the lockstep rehearsal of the same plan. The masses
    // converge (the estimator needs no neighbour data); tracking is held to
    // 1e-1 rad over the second half: agent 1 combines agent 2's τ_c of tick
    // k−3 with its own of tick k, and the switching law chatters more.
    let (ldir, l) = lockstep(
        "hil-delay",
        &[
            "delay:edge=2->1,by=3",
            "drift:ppm=200",
            "leader-loss:at=2.5,ms=100",
        ],
    );
    assert_converges("hil-delay-lockstep", &l, &Traj::read(&ldir), 1e-1);
}

/// Agent 2 (pinned, no other input) freezes Θ̂ in the first tick of the
/// leader-loss window whose leader data is older than
/// `safety.stale_input_ticks`, holds it constant while frozen, and resumes.
fn assert_adaptation_freezes_on_stale_leader_data(dir: &Path, s: &Value) {
    let bound = s["safety"]["stale_input_ticks"].as_u64().expect("bound");
    let edges = std::fs::read(dir.join("hil/agent-2.0.edges")).expect("agent 2 edge ages");
    let first_stale = edges
        .chunks_exact(20)
        .map(|r| {
            let word = |i: usize, n: usize| {
                let mut b = [0u8; 8];
                b[..n].copy_from_slice(&r[i..i + n]);
                u64::from_le_bytes(b)
            };
            (word(0, 8), word(8, 4), word(16, 4))
        })
        .find(|&(tick, from, age)| from == 0 && tick >= 2500 && age > bound)
        .map(|(tick, _, age)| (tick, age))
        .expect("agent 2 used leader data older than the bound in the window");
    let events: Vec<&Value> = s["safety"]["events"]
        .as_array()
        .expect("events")
        .iter()
        .filter(|e| e["task"] == "agent/2")
        .collect();
    println!(
        "[hil-delay] agent 2: leader data {} ticks old at tick {}; {events:?}",
        first_stale.1, first_stale.0
    );
    let at = first_stale.0;
    let frozen = events
        .iter()
        .rfind(|e| e["tick"].as_u64().is_some_and(|k| k <= at))
        .expect("an adaptation event by the first stale tick");
    assert!(
        frozen["event"]
            .as_str()
            .is_some_and(|e| e.starts_with("adaptation frozen")),
        "agent 2 adapting on stale data at tick {at}: {frozen}"
    );
    let from = frozen["tick"].as_u64().expect("tick") as usize;
    let resumed = events
        .iter()
        .find(|e| {
            e["tick"].as_u64().is_some_and(|k| k as usize > from)
                && e["event"]
                    .as_str()
                    .is_some_and(|e| e.starts_with("adaptation resumed"))
        })
        .expect("agent 2 resumed adapting");
    let to = resumed["tick"].as_u64().expect("tick") as usize;
    let t = Traj::read(dir);
    let cols = [t.col("theta2_1"), t.col("theta2_2")];
    for k in from..to {
        for &c in &cols {
            assert_eq!(
                t.rows[k][c].to_bits(),
                t.rows[from][c].to_bits(),
                "Θ̂ of agent 2 moved while frozen (tick {k})"
            );
        }
    }
    let moved = (to..t.rows.len().min(to + 50))
        .any(|k| cols.iter().any(|&c| t.rows[k][c] != t.rows[from][c]));
    println!("[hil-delay] agent 2 frozen over ticks {from}..{to}, Θ̂ moves again after: {moved}");
    assert!(
        moved,
        "Θ̂ of agent 2 never moved after resuming at tick {to}"
    );
}
