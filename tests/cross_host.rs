//! A team split over two hosts: the paper example as agent 1 | leader +
//! agent 2, each host with its own iceoryx2 domain, the edge 2 -> 1 carried
//! by Zenoh over a veth pair between two network namespaces the test makes
//! (and removes, even on failure). Without namespaces (not root, no `ip`),
//! the hosts talk over loopback instead, and the test says so.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{TempDir, armada_bin, assert_replays, scenario_text, summary_json, temp_dir};

/// Two network namespaces joined by a veth pair, 10.77.0.1/30 and
/// 10.77.0.2/30; removed on drop.
struct Netns {
    names: [String; 2],
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Netns {
    fn create() -> Result<Self, String> {
        let id = std::process::id() % 100_000;
        let ns = Self {
            names: [format!("armada-xa-{id}"), format!("armada-xb-{id}")],
        };
        let [a, b] = &ns.names;
        let (va, vb) = (format!("vxa{id}"), format!("vxb{id}"));
        ip(&["netns", "add", a])?;
        ip(&["netns", "add", b])?;
        ip(&["link", "add", &va, "type", "veth", "peer", "name", &vb])?;
        ip(&["link", "set", &va, "netns", a])?;
        ip(&["link", "set", &vb, "netns", b])?;
        ip(&["-n", a, "addr", "add", "10.77.0.1/30", "dev", &va])?;
        ip(&["-n", b, "addr", "add", "10.77.0.2/30", "dev", &vb])?;
        for (n, v) in [(a, &va), (b, &vb)] {
            ip(&["-n", n, "link", "set", v, "up"])?;
            ip(&["-n", n, "link", "set", "lo", "up"])?;
        }
        Ok(ns)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth end inside it, and so the pair.
        for n in &self.names {
            let _ = ip(&["netns", "del", n]);
        }
    }
}

/// Where the two hosts run: namespaces, or loopback.
enum Links {
    Netns(Netns),
    Loopback(String),
}

/// Namespaces if they can be made; `ARMADA_CROSS_HOST_LOOPBACK=1` asks
/// for loopback (to exercise the fallback where namespaces work).
fn links() -> Links {
    if std::env::var_os("ARMADA_CROSS_HOST_LOOPBACK").is_some_and(|v| v == "1") {
        return Links::Loopback("ARMADA_CROSS_HOST_LOOPBACK=1".into());
    }
    match Netns::create() {
        Ok(ns) => Links::Netns(ns),
        Err(why) => Links::Loopback(why),
    }
}

fn write_split(dir: &Path, links: &Links, name: &str, port: u16) -> PathBuf {
    let scenario =
        scenario_text("paper").replace("exchange = \"same-tick\"", "exchange = \"previous-tick\"");
    assert!(scenario.contains("previous-tick"));
    std::fs::write(dir.join("paper-previous-tick.toml"), scenario).expect("scenario");
    let (a_ns, b_ns, a_ip) = match links {
        Links::Netns(ns) => (
            format!("netns = \"{}\"\n", ns.names[0]),
            format!("netns = \"{}\"\n", ns.names[1]),
            "10.77.0.1",
        ),
        Links::Loopback(_) => (String::new(), String::new(), "127.0.0.1"),
    };
    let text = format!(
        "name = \"{name}\"\nscenario = \"paper-previous-tick.toml\"\n\n\
         [[hosts]]\nname = \"a\"\nagents = [1]\n{a_ns}listen = [\"tcp/{a_ip}:{port}\"]\n\n\
         [[hosts]]\nname = \"b\"\nleader = true\nagents = [2]\n{b_ns}connect = [\"tcp/{a_ip}:{port}\"]\n"
    );
    let path = dir.join("deployment.toml");
    std::fs::write(&path, text).expect("deployment");
    path
}

/// Runs `armada deploy`, bounded in time; (success, stdout, stderr).
fn deploy(file: &Path, out: &Path, seconds: f64) -> (bool, String, String) {
    let mut child = Command::new(armada_bin())
        .arg("deploy")
        .arg(file)
        .arg("--out")
        .arg(out)
        .arg("--duration")
        .arg(seconds.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn armada deploy");
    let limit = Instant::now() + Duration::from_secs_f64(seconds) + Duration::from_secs(60);
    loop {
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        if Instant::now() >= limit {
            // SIGTERM first: the hosts stop and release their shared memory.
            let _ = Command::new("kill").arg(child.id().to_string()).status();
            std::thread::sleep(Duration::from_secs(5));
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().expect("deploy output");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A paper split ready to deploy, for a test that changes its file.
struct Split {
    links: Links,
    dir: TempDir,
    /// The deployment's name: its iceoryx2 files start `iox2_<name>_`.
    name: String,
    file: PathBuf,
    out: PathBuf,
}

impl Split {
    /// `label` names the test's directory and deployment; `port_base`
    /// keeps the tests' Zenoh ports apart; `edit` changes the file.
    fn new(label: &str, port_base: u16, edit: impl FnOnce(String) -> String) -> Self {
        let links = links();
        if let Links::Loopback(why) = &links {
            println!(
                "cross_host: network namespaces unavailable ({why}); falling back to loopback"
            );
        }
        let dir = temp_dir(&format!("cross-host-{label}"));
        let name = format!("{label}{}", std::process::id() % 100_000);
        let port = port_base + (std::process::id() % 20_000) as u16;
        let file = write_split(&dir, &links, &name, port);
        let text = std::fs::read_to_string(&file).expect("deployment");
        std::fs::write(&file, edit(text)).expect("deployment, changed");
        let out = dir.join("report");
        armada_bin();
        Self {
            links,
            dir,
            name,
            file,
            out,
        }
    }

    /// Runs it for `seconds` and returns the merged report's summary.
    fn deploy_ok(&self, seconds: f64) -> serde_json::Value {
        let (ok, stdout, stderr) = deploy(&self.file, &self.out, seconds);
        println!("{stdout}");
        assert!(ok, "armada deploy failed:\n{stdout}\n{stderr}");
        summary_json(&self.out)
    }

    /// Asserts that nothing of the deployment is left in shared memory, then
    /// removes the namespaces and the directory.
    fn finish(self) {
        let left = shm_files_with(&format!("iox2_{}_", self.name));
        assert!(left.is_empty(), "left in /dev/shm: {left:?}");
        drop(self.links);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The tick of the first event of `events` from tick `from` on that starts
/// with `what`.
fn first_from(events: &[(u64, String)], from: u64, what: &str) -> u64 {
    events
        .iter()
        .find(|(t, e)| *t >= from && e.starts_with(what))
        .map(|(t, _)| *t)
        .unwrap_or_else(|| panic!("no {what:?} from tick {from} on in {events:?}"))
}

/// The tick of the last event of `events` up to tick `until` that starts
/// with `what`.
fn last_until(events: &[(u64, String)], until: u64, what: &str) -> u64 {
    events
        .iter()
        .filter(|(t, e)| *t <= until && e.starts_with(what))
        .map(|(t, _)| *t)
        .next_back()
        .unwrap_or_else(|| panic!("no {what:?} up to tick {until} in {events:?}"))
}

fn within(got: u64, range: std::ops::RangeInclusive<u64>, what: &str) {
    assert!(
        range.contains(&got),
        "{what} at tick {got}, expected {range:?}"
    );
}

/// Where the events of an outage of agent 1's input must fall. The
/// outage's withheld command is the first from tick `from` on; its freeze
/// the last one before that, in `frozen`, and `withheld_after` ticks
/// before it (both count from the last frame that came); plant 1's safe
/// stop 19–20 ticks after the withholding (its 20 ms watchdog counts from
/// the last command sent); commands again in `again`; the safe stop's end
/// 9–40 ticks later (resume_after, 10 fresh commands, once they come).
/// Returns the ticks of the freeze and of commanding again.
fn assert_outage(
    safety: &serde_json::Value,
    from: u64,
    frozen: std::ops::RangeInclusive<u64>,
    withheld_after: std::ops::RangeInclusive<u64>,
    again: std::ops::RangeInclusive<u64>,
) -> (u64, u64) {
    let agent = events_of(safety, "agent/1");
    let plant = events_of(safety, "plant/1");
    println!("cross_host: agent 1 {agent:?}\ncross_host: plant 1 {plant:?}");
    let withheld = first_from(&agent, from, "command withheld");
    let froze = last_until(&agent, withheld, "adaptation frozen");
    within(froze, frozen, "frozen");
    within(
        withheld,
        froze + withheld_after.start()..=froze + withheld_after.end(),
        "withheld",
    );
    within(
        first_from(&plant, withheld, "safe stop"),
        withheld + 19..=withheld + 20,
        "safe stop",
    );
    let commanding = first_from(&agent, withheld, "commanding again");
    within(commanding, again, "commanding again");
    within(
        first_from(&plant, commanding, "safe stop ended"),
        commanding + 9..=commanding + 40,
        "safe stop ended",
    );
    (froze, commanding)
}

/// Host b's arm needs nothing from host a: it never stops.
fn assert_b_never_stopped(safety: &serde_json::Value) {
    assert!(
        events_of(safety, "plant/2").is_empty(),
        "host b's arm needs nothing from host a and never stopped"
    );
}

/// Asserts that every agent's final tracking error is below 1e-2 rad.
fn assert_tracks(s: &serde_json::Value, after: &str) {
    for a in s["agents"].as_array().expect("agents") {
        println!(
            "cross_host: agent {} after {after}: final tracking error {} rad, masses within 2 % after {} s",
            a["id"], a["final_tracking_error_rad"], a["mass_settle_s_2pct"]
        );
        assert!(
            a["final_tracking_error_rad"]
                .as_f64()
                .is_some_and(|e| e < 1e-2),
            "{a}"
        );
    }
}

fn shm_files_with(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn the_paper_split_over_two_hosts_tracks_identifies_and_replays() {
    let links = links();
    match &links {
        Links::Netns(ns) => println!(
            "cross_host: hosts in network namespaces {} and {} joined by a veth pair (10.77.0.1/30, 10.77.0.2/30)",
            ns.names[0], ns.names[1]
        ),
        Links::Loopback(why) => println!(
            "cross_host: network namespaces unavailable ({why}); falling back to loopback, each host with its own iceoryx2 domain"
        ),
    }
    let dir = temp_dir("cross-host");
    let name = format!("split{}", std::process::id() % 100_000);
    let port = 17_000 + (std::process::id() % 20_000) as u16;
    let file = write_split(&dir, &links, &name, port);
    let out = dir.join("report");
    armada_bin(); // built before the clock starts
    let started = Instant::now();
    let (ok, stdout, stderr) = deploy(&file, &out, 3.0);
    println!(
        "cross_host: deploy took {:.1} s\n{stdout}",
        started.elapsed().as_secs_f64()
    );
    assert!(ok, "armada deploy failed:\n{stdout}\n{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");

    let s = summary_json(&out);
    assert_eq!(s["ticks"], 3000, "3 s at 1 kHz: {s}");
    assert_eq!(s["exchange"], "previous-tick");
    // The paper's claims hold for the deployed scenario: in lockstep, where
    // no host decides when a frame comes.
    let sim = dir.join("sim");
    let ran = Command::new(armada_bin())
        .args(["sim", "-q", "--duration", "3", "--out"])
        .arg(&sim)
        .arg(dir.join("paper-previous-tick.toml"))
        .output()
        .expect("armada sim");
    assert!(ran.status.success(), "{ran:?}");
    let lockstep = summary_json(&sim);
    let agents = |s: &serde_json::Value| s["agents"].as_array().cloned().unwrap_or_default();
    for (a, d) in agents(&lockstep).iter().zip(agents(&s)) {
        let id = &a["id"];
        let track = a["track_settle_s_1e-2"].as_f64();
        let mass = a["mass_settle_s_2pct"].as_f64();
        println!(
            "cross_host: agent {id}: tracking within 1e-2 rad after {track:?} s, masses within 2 % after {mass:?} s in lockstep; \
             deployed {:?} s and {:?} s",
            d["track_settle_s_1e-2"].as_f64(),
            d["mass_settle_s_2pct"].as_f64()
        );
        assert!(
            track.is_some_and(|t| t < 1.0),
            "agent {id}: track_settle_s_1e-2 = {track:?}"
        );
        assert!(
            mass.is_some_and(|t| t < 1.5),
            "agent {id}: mass_settle_s_2pct = {mass:?}"
        );
    }
    // The deployment is the lockstep run, bit for bit, until a host missed
    // a tick or an agent used a held input (a cross-host frame that came
    // after its deadline: the agent was on time, the link was not).
    let (mut first_miss, mut held) = (None::<u64>, 0);
    for n in 0..2 {
        let d = &s["deployment"]["hosts"][n]["summary"]["deadline"];
        held += d["held_inputs"].as_u64().unwrap_or(0);
        let first = d["misses"]
            .as_array()
            .and_then(|m| m.iter().filter_map(|m| m["tick"].as_u64()).min());
        first_miss = match (first_miss, first) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
    }
    let rows = |dir: &Path| -> Vec<String> {
        std::fs::read_to_string(dir.join("trajectory.csv"))
            .expect("trajectory.csv")
            .lines()
            .map(str::to_owned)
            .collect()
    };
    let (deployed, stepped) = (rows(&out), rows(&sim));
    assert_eq!(deployed[0], stepped[0], "header");
    assert_eq!(deployed.len(), 3001);
    assert_eq!(stepped.len(), 3001);
    let first_diff = (0..3000).find(|&k| deployed[k + 1] != stepped[k + 1]);
    println!(
        "cross_host: rows bit-identical to the lockstep run up to tick {first_diff:?} \
         (first missed tick {first_miss:?}, {held} held inputs)"
    );
    if held == 0 {
        // Without a held input, only a missed tick can make it differ.
        if let (Some(k), Some(m)) = (first_diff, first_miss) {
            assert!(
                k as u64 >= m,
                "row of tick {k} differs before the first miss {m}"
            );
        }
        if first_miss.is_none() {
            assert_eq!(first_diff, None, "no miss and no held input: the same run");
            assert_eq!(agents(&s), agents(&lockstep), "no miss: the same figures");
        }
    }
    let dep = &s["deployment"];
    assert_eq!(dep["cross_host_edges"][0]["edge"], "2->1", "{dep}");
    let edge = &dep["staleness_ticks"]["2->1"];
    assert_eq!(edge["cross_host"], true, "{edge}");
    let ages = edge["ages"].as_object().expect("ages of 2->1");
    let used: u64 = ages.values().filter_map(|v| v.as_u64()).sum();
    let on_time = ages.get("0").and_then(|v| v.as_u64()).unwrap_or(0);
    println!(
        "cross_host: edge 2->1 ages {ages:?}, over budget {}",
        edge["over_budget_ticks"]
    );
    // How often the link was late depends on the host; that every late
    // frame was seen as missing at its deadline, and held, does not.
    let held = used - on_time;
    let missing =
        dep["hosts"][0]["summary"]["executor"]["rejected_inputs"]["agent/1 <- agent/2"]["missing"]
            .as_u64();
    println!(
        "cross_host: agent 1 used a held value of agent 2 in {held} of {used} ticks ({:.2} %)",
        held as f64 * 100.0 / used as f64
    );
    assert_eq!(
        missing,
        Some(held),
        "every tick that used a held value of agent 2 found its frame missing: {ages:?}, {}",
        dep["hosts"][0]["summary"]["executor"]
    );
    let health = &dep["graph_health"];
    println!("cross_host: graph health {health}");
    assert_eq!(health["ticks"], 3000, "{health}");

    // Host a received agent 2's frames through its gateway; host b sent them.
    let host = |n: usize| &dep["hosts"][n]["summary"];
    let a_in = &host(0)["gateway"][0];
    assert_eq!(a_in["direction"], "in", "{a_in}");
    assert_eq!(a_in["bad"], 0);
    println!("cross_host: host a gateway {a_in}");
    let b_out = &host(1)["gateway"][0];
    assert_eq!(b_out["direction"], "out", "{b_out}");
    // How many frames a loaded host loses on the way is its own; every
    // frame agent 1 needed (ticks 0..2998) that did not come shows as a
    // held input, and none arrives that was not sent.
    let (came, sent) = (
        a_in["frames"].as_u64().unwrap_or(0),
        b_out["frames"].as_u64().unwrap_or(0),
    );
    println!("cross_host: frames sent by host b {sent}, received by host a {came}");
    assert!(came > 0 && came <= sent && sent <= 3000, "{a_in} {b_out}");
    assert!(
        held >= 2999u64.saturating_sub(came),
        "{held} held ticks for {} frames that never came",
        2999u64.saturating_sub(came)
    );
    for n in 0..2 {
        let e = &host(n)["executor"];
        println!("cross_host: host {} executor {e}", host(n)["host"]);
        assert_eq!(e["ticks"], 3000, "{e}");
    }
    assert_eq!(
        host(0)["iceoryx2_domain"]["prefix"],
        format!("iox2_{name}_a_")
    );
    assert_eq!(
        host(1)["iceoryx2_domain"]["prefix"],
        format!("iox2_{name}_b_")
    );
    // Each host's columns of the trajectory.
    let a_traj =
        std::fs::read_to_string(out.join("hosts/a/trajectory.csv")).expect("host a trajectory");
    let header = a_traj.lines().next().unwrap_or_default();
    assert!(
        header.starts_with("t,q1_1") && header.contains("held1") && !header.contains("q0_1"),
        "{header}"
    );
    assert_eq!(a_traj.lines().count(), 3001);

    // The merged run replays bit for bit.
    assert_replays("cross_host", &out);
    // Nothing is left in either host's shared memory.
    let left = shm_files_with(&format!("iox2_{name}_"));
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    drop(links);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_same_tick_split_is_refused_before_any_host_starts() {
    let dir = temp_dir("cross-host-same-tick");
    std::fs::write(dir.join("paper.toml"), scenario_text("paper")).expect("scenario");
    let file = dir.join("deployment.toml");
    std::fs::write(
        &file,
        "name = \"st\"\nscenario = \"paper.toml\"\n[[hosts]]\nname = \"a\"\nagents = [1]\n\
         listen = [\"tcp/127.0.0.1:17999\"]\n[[hosts]]\nname = \"b\"\nleader = true\nagents = [2]\n\
         connect = [\"tcp/127.0.0.1:17999\"]\n",
    )
    .expect("deployment");
    let (ok, _, stderr) = deploy(&file, &dir.join("report"), 1.0);
    assert!(!ok, "a same-tick split must be refused");
    assert!(
        stderr.contains("exchange")
            && stderr.contains("agent 2 -> agent 1")
            && stderr.contains("previous-tick"),
        "{stderr}"
    );
    assert!(!dir.join("report/hosts").exists(), "no host started");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The pids of `armada run --deployment <file> --host <host>` processes.
fn host_pids(file: &Path, host: &str) -> Vec<u32> {
    let file = file.to_string_lossy().into_owned();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.flatten()
        .filter_map(|e| e.file_name().to_string_lossy().parse::<u32>().ok())
        .filter(|pid| {
            let Ok(raw) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
                return false;
            };
            let args: Vec<String> = raw
                .split(|b| *b == 0)
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect();
            let has = |a: &str, b: &str| args.windows(2).any(|w| w[0] == a && w[1] == b);
            args.iter().any(|a| a == "run")
                && has("--host", host)
                && args.iter().any(|a| a.ends_with(&file))
        })
        .collect()
}

/// `(tick, event)` of `task` in a `safety` section's timeline.
fn events_of(safety: &serde_json::Value, task: &str) -> Vec<(u64, String)> {
    safety["events"]
        .as_array()
        .map(|ev| {
            ev.iter()
                .filter(|e| e["task"] == task)
                .map(|e| {
                    let tick = e["tick"].as_u64().unwrap_or(u64::MAX);
                    (tick, e["event"].as_str().unwrap_or("").to_owned())
                })
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn a_killed_host_stops_the_arms_that_need_it_and_nothing_is_left_in_shared_memory() {
    let links = links();
    if let Links::Loopback(why) = &links {
        println!("cross_host: network namespaces unavailable ({why}); falling back to loopback");
    }
    let dir = temp_dir("cross-host-kill");
    let name = format!("kill{}", std::process::id() % 100_000);
    let port = 19_000 + (std::process::id() % 20_000) as u16;
    let file = write_split(&dir, &links, &name, port);
    let file = std::fs::canonicalize(&file).expect("canonical path");
    let out = dir.join("report");
    armada_bin();
    let started = Instant::now();
    let runner = {
        let (file, out) = (file.clone(), out.clone());
        std::thread::spawn(move || deploy(&file, &out, 8.0))
    };
    // Kill host b (the leader and agent 2) with SIGKILL once both hosts
    // have run for a while: agent 1 on host a loses every input.
    let mut killed = None;
    while started.elapsed() < Duration::from_secs(30) && killed.is_none() {
        std::thread::sleep(Duration::from_millis(100));
        let tick_file = out.join("hosts/b/records.bin");
        let running = std::fs::metadata(&tick_file).is_ok_and(|m| m.len() > 0);
        if running && started.elapsed() > Duration::from_secs(2) {
            let pids = host_pids(&file, "b");
            for pid in &pids {
                let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            }
            if !pids.is_empty() {
                killed = Some(started.elapsed());
            }
        }
    }
    let killed = killed.expect("host b was found running and killed");
    let (ok, stdout, stderr) = runner.join().expect("deploy thread");
    let ended = started.elapsed();
    println!(
        "cross_host: host b killed at {:.1} s, deploy ended at {:.1} s\n{stderr}",
        killed.as_secs_f64(),
        ended.as_secs_f64()
    );
    assert!(!ok, "deploy must fail when a host dies:\n{stdout}");
    assert!(stderr.contains("host \"b\" died (signal 9)"), "{stderr}");
    assert!(
        stderr.contains("host \"a\" exited with code"),
        "host a ends with its plant's safe stop: {stderr}"
    );
    assert!(
        stderr.contains("plant 1 has been in safe stop"),
        "host a names its plant: {stderr}"
    );
    assert!(host_pids(&file, "a").is_empty(), "host a still runs");
    // Host a ran on alone: agent 1 froze, then withheld its command once
    // its inputs were older than input_loss_ms (the deployment's default,
    // 100 ms); plant 1's watchdog (20 ms) put the arm in safe stop and the
    // run ended after max_safe_stop_ms (1000 ms) of it.
    let a = summary_json(&out.join("hosts/a"));
    println!("cross_host: host a after b died: failed {}", a["failed"]);
    assert!(
        a["failed"]
            .as_str()
            .is_some_and(|f| f.contains("plant 1 has been in safe stop")),
        "{}",
        a["failed"]
    );
    // The merged report covers the ticks both hosts recorded; host a's own
    // safety timeline covers every tick it ran.
    let s = summary_json(&out);
    let a_safety = &s["deployment"]["hosts"][0]["safety"];
    assert_eq!(s["deployment"]["hosts"][0]["name"], "a");
    assert_eq!(
        a_safety["input_loss_ms"].as_f64(),
        Some(100.0),
        "{a_safety}"
    );
    let agent = events_of(a_safety, "agent/1");
    let plant = events_of(a_safety, "plant/1");
    println!("cross_host: host a agent 1 {agent:?}\ncross_host: host a plant 1 {plant:?}");
    let at = |ev: &[(u64, String)], what: &str| {
        ev.iter()
            .find(|(_, e)| e.starts_with(what))
            .map(|(t, _)| *t)
            .unwrap_or_else(|| panic!("no {what:?} in {ev:?}"))
    };
    let withheld = at(&agent, "command withheld");
    // The freeze that led to it: the last one before (start-up or a late
    // frame on a loaded host may have frozen adaptation for a few ticks
    // earlier in the run).
    let frozen = last_until(&agent, withheld, "adaptation frozen");
    let stop = at(&plant, "safe stop");
    // Ages count from the last frame that came: freeze after more than 10
    // ticks, withhold after more than 100; the watchdog trips 20 ticks
    // after the last command sent, the tick before the first withheld one.
    assert!(
        (85..=100).contains(&(withheld - frozen)),
        "frozen at {frozen}, withheld at {withheld}"
    );
    assert!(
        (19..=20).contains(&(stop - withheld)),
        "withheld at {withheld}, safe stop at {stop}"
    );
    let plant1 = &a_safety["plants"][0];
    assert_eq!(plant1["arm"], 1, "{a_safety}");
    let longest = plant1["longest_safe_stop_ticks"].as_u64().unwrap_or(0);
    assert!((1000..=1001).contains(&longest), "{plant1}");
    let rows = s["ticks"].as_u64().unwrap_or(0);
    assert!(
        rows < frozen && rows > 500,
        "merged the {rows} ticks both hosts recorded, before host a froze at {frozen}"
    );
    let failed = s["failed"].as_str().unwrap_or("");
    assert!(
        failed.contains("host \"b\" died") && failed.contains("host \"a\" exited"),
        "{failed}"
    );
    let left = shm_files_with(&format!("iox2_{name}_"));
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    drop(links);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_delayed_lossy_link_is_injected_by_the_seeded_plan_recorded_and_replayed() {
    let split = Split::new("lossy", 21_000, |text| {
        text + "\n[link_faults]\nseed = 1\ndelay_ms = 2.0\nloss = 0.01\n"
    });
    let s = split.deploy_ok(3.0);
    let dep = &s["deployment"];
    let a_in = &dep["hosts"][0]["summary"]["gateway"][0];
    println!("cross_host: host a gateway under faults {a_in}");
    let frames = a_in["frames"].as_u64().unwrap_or(0);
    let dropped = a_in["fault_dropped"].as_u64().unwrap_or(0);
    // The plan drops about 1 % of the frames that came (a function of the
    // seed and each frame's tick).
    assert!(
        dropped * 1000 >= frames * 3 && dropped * 1000 <= frames * 25,
        "about 1 % of {frames} frames dropped: {a_in}"
    );
    assert_eq!(
        a_in["fault_delayed"].as_u64(),
        Some(frames - dropped),
        "{a_in}"
    );
    let edge = &dep["staleness_ticks"]["2->1"];
    let ages = edge["ages"].as_object().expect("ages");
    let count = |k: &str| ages.get(k).and_then(|v| v.as_u64()).unwrap_or(0);
    println!(
        "cross_host: edge 2->1 ages under 2 ms delay and 1 % loss {ages:?}, over budget {}",
        edge["over_budget_ticks"]
    );
    println!("cross_host: graph health {}", dep["graph_health"]);
    let t0 = |h: usize| {
        dep["hosts"][h]["summary"]["t0_abs_ns"]
            .as_i64()
            .unwrap_or(0)
    };
    println!(
        "cross_host: host a's tick 0 {:.0} µs after host b's ({})",
        (t0(0) - t0(1)) as f64 / 1e3,
        dep["hosts"][0]["summary"]["start"]
    );
    // A 2 ms delay makes the previous tick's state at least one tick late:
    // the frame of tick k - 1 can have come by tick k only if host a's
    // executor ran that tick 2 ms late or more (a host stall).
    assert!(
        count("0") * 10 < 3000,
        "the delay shows in the ages: {ages:?}"
    );
    // Agent 1 does not wait within its tick for a frame from another host:
    // it takes the newest that has come, so the delay shows in the ages.
    // Waiting out its deadline for a frame that could not come made every
    // tick an overrun of host a: 5 978 overrun task deadlines in 3 000
    // ticks, agent 1's and plant 1's in each. A host stall makes misses
    // too, but classed preempted by the executor's own evidence (its late
    // wake-up).
    let exec = &dep["hosts"][0]["summary"]["executor"];
    println!("cross_host: host a's executor under a 2 ms delay {exec}");
    let overruns = exec["overruns"].as_u64().expect("overrun ticks");
    assert!(overruns * 10 < 3000, "{exec}");
    // Every tick that used a held value of agent 2 found its frame missing.
    let held: u64 = ages
        .iter()
        .filter(|(k, _)| k.as_str() != "0")
        .filter_map(|(_, v)| v.as_u64())
        .sum();
    assert!(held > 0, "{ages:?}");
    assert_eq!(
        dep["hosts"][0]["summary"]["executor"]["rejected_inputs"]["agent/1 <- agent/2"]["missing"]
            .as_u64(),
        Some(held),
        "{ages:?}"
    );
    for a in s["agents"].as_array().expect("agents") {
        println!(
            "cross_host: agent {} under faults: tracking within 1e-2 rad after {} s",
            a["id"], a["track_settle_s_1e-2"]
        );
    }
    assert_tracks(&s, "2 ms delay and 1 % loss");
    // What the link did is in the data flow: the run replays bit for bit.
    assert_replays("cross_host faults", &split.out);
    split.finish();
}

#[test]
fn a_stalled_link_stops_the_arm_behind_it_until_frames_come_again_and_replays() {
    // The cross-host edge has bounds of its own, tighter than the
    // deployment's (10 ticks, 100 ms).
    let split = Split::new("stall", 23_000, |text| {
        text + "\n[link_faults]\nseed = 1\nstall_at_s = 1.5\nstall_ms = 300.0\n\
                \n[[edges]]\nfrom = 2\nto = 1\nstaleness_budget_ticks = 5\ninput_loss_ms = 60.0\n"
    });
    let s = split.deploy_ok(4.0);
    let dep = &s["deployment"];
    let a_in = &dep["hosts"][0]["summary"]["gateway"][0];
    println!("cross_host: host a gateway with a 300 ms link stall {a_in}");
    // The stall covers the frames of ticks 1500..1800 (less any the
    // sending gateway lost, as in a run without faults).
    let stalled = a_in["fault_stalled"].as_u64().unwrap_or(0);
    assert!((290..=300).contains(&stalled), "{a_in}");
    assert_eq!(a_in["fault_dropped"].as_u64(), Some(0), "{a_in}");
    // Agent 1's only input is agent 2's state of the previous tick, over
    // the link: the newest it has through the stall is tick 1499's. From
    // tick 1495 (a late frame before the stall, on a loaded host, may
    // freeze adaptation for a few ticks too): age over the edge's 5 ticks
    // freezes, over its 60 ms withholds (from the last frame's tick stamp:
    // earlier only if the last frames before the stall came late). The
    // stall ends with the frame of tick 1800, which releases the backlog
    // ahead of it; when exactly the agent commands again depends on when
    // the frames came, which the replay below checks tick for tick.
    let safety = &s["safety"];
    let (frozen, _) = assert_outage(safety, 1495, 1500..=1506, 55..=55, 1800..=1830);
    assert_b_never_stopped(safety);
    let edge = &dep["staleness_ticks"]["2->1"];
    assert_eq!(edge["budget_ticks"], 5, "{edge}");
    let over = edge["over_budget_ticks"].as_u64().unwrap_or(0);
    println!(
        "cross_host: edge 2->1 over budget {over} ticks; graph health {}",
        dep["graph_health"]
    );
    // The graph health sees the edge over its budget from the freeze to
    // the first frame within it.
    let health = dep["graph_health"]["events"]
        .as_array()
        .expect("health events");
    let lost = health
        .iter()
        .find(|e| e["event"] == "graph unhealthy" && e["tick"].as_u64() == Some(frozen));
    let back = health.iter().find(|e| {
        e["event"] == "graph recovered" && e["unhealthy_since_tick"].as_u64() == Some(frozen)
    });
    assert!(lost.is_some(), "graph unhealthy at {frozen}: {health:?}");
    // Same bound as the freeze: the graph recovers when adaptation resumes.
    let resumed_adapting = first_from(&events_of(safety, "agent/1"), 1495, "adaptation resumed");
    assert_eq!(
        back.and_then(|e| e["tick"].as_u64()),
        Some(resumed_adapting),
        "graph recovered when agent 1 resumes adapting: {health:?}"
    );
    // Every tick of the edge over its budget leaves agent 1 unreachable,
    // and the edge is agent 1's only input: the staleness histogram's
    // over-budget ticks are the graph health's unhealthy ticks, two tallies
    // the merge keeps from the same ages (tick 0, before any input, is
    // unhealthy with no age recorded). They are the stall's span, every tick of which is
    // over budget, and spans of frames that came late for the hosts' own
    // reasons: a host that stalled (its missed ticks show it) or a gateway
    // thread, off real time, that waited for the CPU (nothing records it
    // per tick). Those measure the host, not the link: counted and shown.
    let spans = unhealthy_spans(health, 4000);
    let stall_span = resumed_adapting - frozen;
    let others: Vec<(u64, u64)> = spans
        .iter()
        .copied()
        .filter(|&(from, _)| from != 0 && from != frozen)
        .collect();
    let other_ticks: u64 = others.iter().map(|(from, to)| to - from).sum();
    let missed = hosts_missed_ticks(dep);
    let after_misses = others
        .iter()
        .filter(|&&(from, to)| missed.range(from.saturating_sub(50)..to).next().is_some())
        .count();
    println!(
        "cross_host: over budget {over} ticks: the stall's span {stall_span}, {} spans of late \
         frames ({other_ticks} ticks, {after_misses} of them after host misses)",
        others.len()
    );
    assert_eq!(
        over,
        stall_span + other_ticks,
        "over-budget ticks against the graph's unhealthy spans: {edge} {health:?}"
    );
    assert_tracks(&s, "the stall");
    for a in s["agents"].as_array().expect("agents") {
        let masses = a["final_mass_error_pct"].as_array().expect("mass errors");
        assert!(
            masses
                .iter()
                .all(|e| e.as_f64().is_some_and(|e| e.abs() < 2.0)),
            "{a}"
        );
    }
    assert_replays("cross_host stall", &split.out);
    split.finish();
}

#[test]
fn a_crashed_gateway_stops_the_arm_behind_it_and_its_restart_resumes_it() {
    // Host b's gateway (it carries the leader's and agent 2's frames to
    // host a) crashes 1.5 s in, host a's (it publishes them into host a's
    // domain) 3.0 s in; each host starts its gateway again 300 ms later.
    let split = Split::new("gw", 27_000, |text| {
        text.replace(
            "\nname = \"a\"\n",
            "\nname = \"a\"\ngateway_restart_ms = 300.0\n",
        )
        .replace(
            "\nname = \"b\"\n",
            "\nname = \"b\"\ngateway_restart_ms = 300.0\n",
        ) + "\n[[gateway_crashes]]\nhost = \"b\"\nat_s = 1.5\n\
               \n[[gateway_crashes]]\nhost = \"a\"\nat_s = 3.0\n"
    });
    let s = split.deploy_ok(5.0);
    let dep = &s["deployment"];
    let (b_crashed, b_restarted, b_frames) = gateway_outage(dep, 1, "b", 1500);
    let (a_crashed, a_restarted, a_frames) = gateway_outage(dep, 0, "a", 3000);
    let (b_down, a_down) = (b_restarted - b_crashed, a_restarted - a_crashed);
    carried(b_frames, 5000 - b_down, SENT_SLACK, "host b sent");
    carried(
        a_frames,
        5000 - b_down - a_down,
        RECEIVED_SLACK,
        "host a received",
    );
    // Agent 1's inputs all come through both gateways: it freezes 10 ticks
    // after the last frame that came (of a tick no later than the crash),
    // withholds its command after input_loss_ms (100 ms), and commands
    // again once the restarted gateway brings frames; so twice.
    for (crashed, restarted) in [(b_crashed, b_restarted), (a_crashed, a_restarted)] {
        assert_outage(
            &s["safety"],
            crashed,
            0..=crashed + 12,
            85..=100,
            restarted..=u64::MAX,
        );
    }
    assert_b_never_stopped(&s["safety"]);
    assert_tracks(&s, "the gateways' outages");
    assert_replays("cross_host gateway crash", &split.out);
    split.finish();
}

/// (crash, restart) ticks of host `h`'s gateway (named `name`), whose
/// crash was due in tick `due`, and the frames its runs carried on its one
/// frame.
fn gateway_outage(dep: &serde_json::Value, h: usize, name: &str, due: u64) -> (u64, u64, u64) {
    let summary = &dep["hosts"][h]["summary"];
    assert_eq!(dep["hosts"][h]["name"], name);
    let events = summary["gateway_events"]
        .as_array()
        .expect("gateway events");
    println!("cross_host: host {name} gateway events {events:?}");
    assert_eq!(events.len(), 2, "one crash, one restart: {events:?}");
    let tick_of = |i: usize, what: &str| {
        assert_eq!(events[i]["event"], what, "{events:?}");
        events[i]["tick"].as_u64().expect("tick")
    };
    // The host's main thread crashes it once the executor is in the tick
    // due, and starts it again once the executor has run 300 ticks more:
    // when exactly is the thread's (normal priority, every 10 ms), so what
    // follows is checked against the ticks recorded, which are the
    // executor's (a crash once the gateway stopped, a start as it begins).
    let crashed = tick_of(0, "gateway crashed (fault plan)");
    assert!(crashed >= due, "{events:?}");
    let restarted = tick_of(1, "gateway started again");
    assert!(restarted >= crashed + 300, "{events:?}");
    let carried = &summary["gateway"][0];
    println!("cross_host: host {name} gateway {carried}");
    let frames = carried["frames"].as_u64().expect("frames");
    (crashed, restarted, frames)
}

/// No gateway carries a frame of a tick inside its recorded outage but for
/// one at either end: the frame of the tick its crash was recorded in, and
/// the newest frame before its restart, which a frame service keeps for a
/// subscriber that joins late.
const SENT_SLACK: u64 = 2;

/// The receiving side's outage is in its own executor's ticks, the frames'
/// in the sender's: the two executors run up to a few ticks apart.
const RECEIVED_SLACK: u64 = 5;

/// `frames` carried of `most` outside the outages: no more than `slack`
/// over, and a gateway starved of the CPU (64 frames buffered) may lose
/// some.
fn carried(frames: u64, most: u64, slack: u64, what: &str) {
    assert!(
        frames <= most + slack && frames * 10 >= most * 8,
        "{what}: {frames} frames, at most {most} outside the outages"
    );
}

#[test]
fn a_host_stall_before_its_gateway_restart_leaves_the_outage_in_its_executor_ticks() {
    // Host b's gateway crashes 1.5 s in and is due to start again 300 ticks
    // later; host b's executor stalls for 40 ms from 1.79 s, so when the
    // restart is due by the wall clock (about tick 1801) the executor is
    // still in tick 1790. The restart waits for the executor's tick, and
    // the frames of the ticks it catches up on do not count as carried
    // outside the outage.
    let split = Split::new("gwstall", 27_100, |text| {
        text.replace(
            "\nname = \"b\"\n",
            "\nname = \"b\"\ngateway_restart_ms = 300.0\n",
        ) + "\n[[gateway_crashes]]\nhost = \"b\"\nat_s = 1.5\n\
               \n[[host_stalls]]\nhost = \"b\"\nat_s = 1.79\nms = 40.0\n"
    });
    let s = split.deploy_ok(5.0);
    let dep = &s["deployment"];
    let b = &dep["hosts"][1]["summary"];
    assert_eq!(b["host_stall"]["tick"], 1790, "{}", b["host_stall"]);
    let deadline = &b["deadline"];
    println!(
        "cross_host: host b deadline: {} ticks missed, {} preempted, {} overruns, {} task misses",
        deadline["missed"], deadline["preempted"], deadline["overruns"], deadline["task_misses"]
    );
    // The host baseline ran beside host b's executor; the stall was of the
    // executor's thread alone, so the baseline need not have seen it.
    println!(
        "cross_host: host b baseline {} ({} stalls)",
        deadline["host_baseline"], deadline["host_stalls"]
    );
    assert!(deadline["host_baseline"].is_object(), "{deadline}");
    // The 40 stalled ticks, 1790 to 1829, each late. Every miss in them is
    // the host's once joined across its tasks: the stalled controllers'
    // own (their thread stalled, or woke late), their plants' through them.
    let misses = deadline["misses"].as_array().expect("misses");
    let stalled: Vec<&serde_json::Value> = misses
        .iter()
        .filter(|m| {
            m["tick"]
                .as_u64()
                .is_some_and(|k| (1790..1830).contains(&k))
        })
        .collect();
    let ticks: std::collections::BTreeSet<u64> =
        stalled.iter().filter_map(|m| m["tick"].as_u64()).collect();
    assert_eq!(ticks.len(), 40, "ticks missed in the stall: {ticks:?}");
    let overruns: Vec<_> = stalled
        .iter()
        .filter(|m| m["class"] != "preempted")
        .collect();
    assert!(overruns.is_empty(), "overruns in the stall: {overruns:?}");
    assert_eq!(
        assert_deployment_deadline(&s),
        2,
        "both hosts' runs counted"
    );
    let (crashed, restarted, b_frames) = gateway_outage(dep, 1, "b", 1500);
    let down = restarted - crashed;
    carried(b_frames, 5000 - down, SENT_SLACK, "host b sent");
    let a_frames = dep["hosts"][0]["summary"]["gateway"][0]["frames"]
        .as_u64()
        .expect("frames");
    carried(a_frames, 5000 - down, RECEIVED_SLACK, "host a received");
    assert_b_never_stopped(&s["safety"]);
    assert_tracks(&s, "the gateway's outage and the host's stall");
    assert_replays("cross_host gateway crash and host stall", &split.out);
    split.finish();
}

/// The graph's unhealthy spans `[from, to)` from its health events, the
/// last one open until `ticks`.
fn unhealthy_spans(events: &[serde_json::Value], ticks: u64) -> Vec<(u64, u64)> {
    let mut spans = Vec::new();
    let mut since = None;
    for e in events {
        let tick = e["tick"].as_u64().expect("event tick");
        if e["event"] == "graph unhealthy" {
            since.get_or_insert(tick);
        } else if e["event"] == "graph recovered"
            && let Some(from) = since.take()
        {
            spans.push((from, tick));
        }
    }
    spans.extend(since.map(|from| (from, ticks)));
    spans
}

/// Every tick some host missed, joined across its own tasks (as far as
/// its list of misses goes).
fn hosts_missed_ticks(dep: &serde_json::Value) -> std::collections::BTreeSet<u64> {
    let mut ticks = std::collections::BTreeSet::new();
    for h in dep["hosts"].as_array().expect("hosts") {
        let misses = h["summary"]["deadline"]["misses"].as_array();
        for m in misses.into_iter().flatten() {
            ticks.extend(m["tick"].as_u64());
        }
    }
    ticks
}

/// The merged report's `deadline` lists each run of each host (a host
/// that started again has more than one) with the counts of that run's
/// own `deadline` section, or none if it wrote none, and sums the counts;
/// how many runs the sums cover.
fn assert_deployment_deadline(s: &serde_json::Value) -> u64 {
    let d = &s["deadline"];
    let runs = d["runs"].as_array().expect("deadline runs");
    let keys = [
        ("ticks", "host_ticks"),
        ("missed", "host_ticks_missed"),
        ("preempted", "host_ticks_preempted"),
        ("overruns", "host_ticks_overrun"),
        ("task_misses", "task_misses"),
    ];
    let mut listed = Vec::new();
    for host in s["deployment"]["hosts"].as_array().expect("hosts") {
        let restarted = host["restarted_runs"].as_array().into_iter().flatten();
        for (g, run) in std::iter::once(&host["summary"])
            .chain(restarted)
            .enumerate()
        {
            listed.push((&host["name"], g, &run["deadline"]));
        }
    }
    assert_eq!(runs.len(), listed.len(), "{d}");
    let (mut sums, mut counted) = ([0u64; 5], 0);
    for (run, (name, g, own)) in runs.iter().zip(listed) {
        assert_eq!(
            (&run["host"], run["generation"].as_u64()),
            (name, Some(g as u64))
        );
        if own["ticks"].is_null() {
            assert!(run["counts"].is_null(), "{run}");
            continue;
        }
        counted += 1;
        for (sum, (key, _)) in sums.iter_mut().zip(keys) {
            let v = run["counts"][key].as_u64().expect("count");
            assert_eq!(Some(v), own[key].as_u64(), "{key} of {name} run {g}");
            *sum += v;
        }
    }
    assert_eq!(d["runs_counted"].as_u64(), Some(counted), "{d}");
    for (sum, (_, total)) in sums.iter().zip(keys) {
        assert_eq!(d[total].as_u64(), Some(*sum), "{total}: {d}");
    }
    println!(
        "cross_host: deployment deadline: {} runs counted, {} host ticks, {} missed \
         ({} preempted, {} overrun)",
        counted, sums[0], sums[1], sums[2], sums[3]
    );
    counted
}

/// The column `name` of `trajectory.csv` text, by tick.
fn column(csv: &str, name: &str) -> Vec<String> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let i = header
        .iter()
        .position(|c| *c == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"));
    lines
        .map(|l| l.split(',').nth(i).unwrap_or("").to_owned())
        .collect()
}

/// What the report says of host `host`'s restart (`restarts.json`), checked
/// against the merged trajectory `csv` of `ticks` rows: agent `agent`
/// resumed from its state after the last tick it computed before it died
/// (what its peers last received from it), bit for bit; its first estimate
/// after the restart is within 2 % of its arm's `masses` (Θ̂(0) is 200 %
/// and 50 % off); the host's arms were in safe stop from the tick after
/// their last record until 9–60 ticks after the first tick. Returns the
/// snapshot's tick and the first tick.
fn assert_resumed(
    out: &Path,
    s: &serde_json::Value,
    csv: &str,
    (host, agent, masses): (&str, u32, [f64; 2]),
    died_at: u64,
) -> (u64, u64) {
    let restarts: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("restarts.json")).expect("restarts.json"),
    )
    .expect("restarts.json parses");
    let r = restarts
        .as_array()
        .expect("restarts")
        .iter()
        .find(|r| r["host"] == host)
        .unwrap_or_else(|| panic!("no restart of host {host}: {restarts}"));
    println!("cross_host: {r}");
    let first = r["first_tick"].as_u64().expect("first tick");
    let snap_tick = r["agents"][0]["snapshot_tick"].as_u64().expect("snapshot");
    assert_eq!(r["agents"][0]["agent"], agent);
    // The host died once its tick was due and starts again no sooner than
    // 200 ms after.
    assert!(first >= died_at + 200, "first tick {first}");
    let held = column(csv, &format!("held{agent}"));
    let last_computed = (0..first as usize)
        .rev()
        .find(|&k| held[k] == "0")
        .expect("computed before it died") as u64;
    assert_eq!(snap_tick, last_computed, "agent {agent}");
    let snapshot = std::fs::read(out.join(r["agents"][0]["file"].as_str().expect("file")))
        .expect("snapshot file");
    // Θ̂ is the snapshot's first vector (after tick, sender, dof, started).
    for (j, mass) in masses.iter().enumerate() {
        let at = 32 + 8 * j;
        let kept = f64::from_le_bytes(snapshot[at..at + 8].try_into().expect("8 bytes"));
        let theta = column(csv, &format!("theta{agent}_{}", j + 1));
        let recorded: f64 = theta[snap_tick as usize].parse().expect("theta");
        assert_eq!(kept.to_bits(), recorded.to_bits(), "theta{agent}_{}", j + 1);
        let again = (first as usize..held.len())
            .find(|&k| held[k] == "0")
            .expect("computes again");
        let th: f64 = theta[again].parse().expect("theta");
        assert!(
            (th - mass).abs() <= 0.02 * mass,
            "theta{agent}_{} = {th} at tick {again}",
            j + 1
        );
    }
    for p in r["plants"].as_array().expect("plants") {
        let arm = p["arm"].as_u64().expect("arm");
        let events = events_of(&s["safety"], &format!("plant/{arm}"));
        println!("cross_host: plant {arm} {events:?}");
        let at = p["stopped_afresh_at"].as_u64().expect("stopped at");
        assert_eq!(
            first_from(&events, died_at.saturating_sub(100), "safe stop"),
            at
        );
        within(
            first_from(&events, at, "safe stop ended"),
            first + 9..=first + 60,
            "the restarted host's arm's safe stop ended",
        );
    }
    (snap_tick, first)
}

#[test]
fn a_host_that_dies_starts_again_from_its_agents_snapshots_and_the_run_replays() {
    // Host b (the leader, agent 2 and their arms) kills itself with SIGKILL
    // 2 s in, host a (agent 1 and its arm) 3.5 s in; `armada deploy` starts
    // each again 200 ms after it died, from its run directory. Safe stops
    // may last 5 s, so that a slow restart on a loaded host does not end
    // the run.
    let split = Split::new("restart", 31_000, |text| {
        text.replace("\nname = \"a\"\n", "\nname = \"a\"\nrestart_ms = 200.0\n")
            .replace("\nname = \"b\"\n", "\nname = \"b\"\nrestart_ms = 200.0\n")
            + "\n[[host_crashes]]\nhost = \"b\"\nat_s = 2.0\n\
               \n[[host_crashes]]\nhost = \"a\"\nat_s = 3.5\n"
    });
    let scenario = split.dir.join("paper-previous-tick.toml");
    let text = std::fs::read_to_string(&scenario).expect("scenario");
    let text = common::replace_once(
        &text,
        "max_safe_stop_ms = 1000.0",
        "max_safe_stop_ms = 5000.0",
    );
    std::fs::write(&scenario, text).expect("scenario, changed");
    let s = split.deploy_ok(5.5);
    let died = s["deployment"]["restarts"].as_array().expect("restarts");
    println!("cross_host: restarts {died:?}");
    assert_eq!(died.len(), 2, "{died:?}");
    for (d, host) in died.iter().zip(["b", "a"]) {
        assert_eq!(
            (d["host"].as_str(), d["ended"].as_str()),
            (Some(host), Some("died (signal 9)"))
        );
    }
    let csv = std::fs::read_to_string(split.out.join("trajectory.csv")).expect("trajectory");
    assert_eq!(column(&csv, "t").len(), 5500, "every tick has a row");
    let (b_snap, b_first) = assert_resumed(&split.out, &s, &csv, ("b", 2, [0.5, 1.0]), 2000);
    assert_resumed(&split.out, &s, &csv, ("a", 1, [1.0, 1.35]), 3500);
    // Agent 1, whose input is agent 2's state, froze, withheld and
    // commanded again after host b's restart.
    assert_outage(
        &s["safety"],
        b_snap,
        0..=b_snap + 12,
        85..=100,
        b_first..=u64::MAX,
    );
    assert_tracks(&s, "both hosts' restarts");
    // The runs that started again wrote their counts; a killed run may not.
    assert!(assert_deployment_deadline(&s) >= 2);
    assert_replays("cross_host host restarts", &split.out);
    split.finish();
}

/// Host a's clock estimates, as `summary.json` has them.
fn estimates(s: &serde_json::Value) -> &Vec<serde_json::Value> {
    let c = &s["deployment"]["hosts"][0]["summary"]["clock"];
    c["estimates"]
        .as_array()
        .unwrap_or_else(|| panic!("no clock estimates: {c}"))
}

/// Host a's clock estimates: `(leader tick, offset µs, applied µs, drift ppm)`.
fn clock_estimates(s: &serde_json::Value) -> Vec<(u64, f64, f64, f64)> {
    let f = |e: &serde_json::Value, k: &str| e[k].as_f64().unwrap_or_else(|| panic!("{k}: {e}"));
    estimates(s)
        .iter()
        .map(|e| {
            let tick = e["tick"].as_u64().expect("tick");
            (
                tick,
                f(e, "offset_us"),
                f(e, "applied_us"),
                f(e, "drift_ppm"),
            )
        })
        .collect()
}

/// Host a's least delayed clock message of each window: `(its leader
/// tick, its offset µs, as it came)`.
fn clock_messages(s: &serde_json::Value) -> Vec<(u64, f64)> {
    estimates(s)
        .iter()
        .map(|e| {
            let m = &e["message"];
            let tick = m["tick"].as_u64().expect("message tick");
            (tick, m["offset_us"].as_f64().expect("message offset"))
        })
        .collect()
}

/// How much later host a's tick k starts than host b's, µs, unsteered,
/// from their schedules: on one machine both count `t0_abs_ns` on the
/// same CLOCK_MONOTONIC, and host a's period is `skew_ppm` off 1 ms.
fn true_offset_us(s: &serde_json::Value, skew_ppm: i64) -> impl Fn(u64) -> f64 + use<> {
    let hosts = &s["deployment"]["hosts"];
    assert_eq!(
        (hosts[0]["name"].as_str(), hosts[1]["name"].as_str()),
        (Some("a"), Some("b"))
    );
    let t0 = |i: usize| {
        hosts[i]["summary"]["t0_abs_ns"]
            .as_i64()
            .expect("t0_abs_ns")
    };
    let apart = t0(0) - t0(1);
    // A 1 ms period `skew_ppm` off differs by `skew_ppm` ns a tick.
    move |k| (apart + skew_ppm * k as i64) as f64 / 1e3
}

#[test]
fn a_host_whose_clock_runs_fast_drifts_off_the_leaders_ticks_unless_steered() {
    // Host a's ticks are 400 ppm short (0.4 µs a tick): after 5 s its tick
    // k starts 2 ms before the leader's host's.
    let skew = |steer: bool| {
        move |text: String| {
            text.replace(
                "[[hosts]]\nname = \"a\"\n",
                "[[hosts]]\nname = \"a\"\nclock_skew_ppm = -400\n",
            ) + &format!("\nsteer_clock = {steer}\n")
        }
    };
    // `steer_clock` is a top-level key: it must come before the tables.
    let top = |f: Box<dyn Fn(String) -> String>| {
        move |text: String| {
            let t = f(text);
            let (rest, steer) = t.rsplit_once("\nsteer_clock").expect("added");
            format!("steer_clock{steer}\n{rest}")
        }
    };
    let drifting = Split::new("drift", 29_000, top(Box::new(skew(false))));
    let s = drifting.deploy_ok(6.0);
    let est = clock_estimates(&s);
    println!(
        "cross_host: host a 400 ppm fast, not steered: (tick, offset µs, applied µs, drift ppm) {est:?}"
    );
    // On one machine the hosts share CLOCK_MONOTONIC, so how much later
    // host a's tick k starts than host b's is known: their t0 apart, less
    // 400 ns a tick (host a's period is 999 600 ns). Each estimate rests on
    // its second's least delayed message, whose offset is that truth less
    // the message's latency: never above it whatever the host does, and,
    // as long as one message of ten a second comes within a tick (what
    // steering needs too), less than a tick below it. It reaches −2 ms.
    let truth_us = true_offset_us(&s, -400);
    let messages = clock_messages(&s);
    assert!(messages.len() >= 5, "{messages:?}");
    for &(k, offset) in &messages {
        let truth = truth_us(k);
        assert!(
            offset <= truth + 1e-3 && offset > truth - 1000.0,
            "tick {k}: the least delayed message's offset {offset} µs, the schedules' {truth} µs: {messages:?}"
        );
    }
    assert!(est.iter().all(|e| e.2 == 0.0), "not steered: {est:?}");
    let &(k_last, last) = messages.last().expect("messages");
    assert!(last < -1500.0, "tick {k_last}: {last} µs: {messages:?}");
    let ages = |s: &serde_json::Value| s["deployment"]["staleness_ticks"]["2->1"]["ages"].clone();
    println!("cross_host: edge 2->1 ages, not steered {}", ages(&s));
    assert_replays("cross_host drift", &drifting.out);
    drifting.finish();

    let steered = Split::new("steer", 31_000, top(Box::new(skew(true))));
    let steered_s = steered.deploy_ok(6.0);
    let est = clock_estimates(&steered_s);
    println!(
        "cross_host: host a 400 ppm fast, steered: (tick, offset µs, applied µs, drift ppm) {est:?}"
    );
    // Steered, host a's tick k starts `applied` later than unsteered. Its
    // true offset from host b's tick k (the schedules', as above) stays
    // within a tick from the third second on: the first second's estimate
    // knows no drift, and the schedule moves at most 1 µs a tick, so the
    // second's drift (0.4 ms at 400 ppm) is caught up within the third.
    let truth_us = true_offset_us(&steered_s, -400);
    assert!(est.len() >= 5, "{est:?}");
    let offsets: Vec<(u64, f64)> = est.iter().map(|e| (e.0, truth_us(e.0) + e.2)).collect();
    println!("cross_host: steered, true offsets (tick, µs) {offsets:?}");
    for &(k, offset) in offsets.iter().filter(|o| o.0 >= 2500) {
        assert!(
            offset.abs() < 1000.0,
            "tick {k}: host a's tick starts {offset} µs after host b's: {offsets:?}"
        );
    }
    // Agent 1 asks for agent 2's output of the tick before: steered, it
    // has that tick more often than unsteered (how often depends on the
    // link's latency too: both counts are printed).
    let fresh = |s: &serde_json::Value| ages(s)["0"].as_u64().unwrap_or(0);
    println!("cross_host: edge 2->1 ages, steered {}", ages(&steered_s));
    assert!(
        fresh(&steered_s) > fresh(&s),
        "fresh inputs steered {} against {} unsteered",
        fresh(&steered_s),
        fresh(&s)
    );
    assert_tracks(&steered_s, "a 400 ppm clock skew, steered");
    assert_replays("cross_host steered", &steered.out);
    steered.finish();
}
