//! Deployments: a team split over several hosts.
//!
//! A deployment file (TOML) names the hosts, which controllers each runs
//! (the leader, agents; every controller's plant runs on its host), the
//! Zenoh endpoints each host's gateway listens on and connects to, and
//! optionally the network namespace a host runs in for a rehearsal on one
//! machine (`armada deploy`):
//!
//! ```toml
//! name = "paper-split"
//! scenario = "paper-previous-tick.toml"   # relative to this file
//! staleness_budget_ticks = 10             # default: safety.stale_input_ticks
//! input_loss_ms = 100.0                   # default: safety.input_loss_ms, else 10 budgets
//!
//! [[edges]]                               # optional: one edge's own bounds
//! from = 2                                # 0: the leader
//! to = 1
//! staleness_budget_ticks = 3
//! input_loss_ms = 50.0
//!
//! [[hosts]]
//! name = "a"
//! agents = [1]
//! netns = "armada-a"
//! listen = ["tcp/10.77.0.1:7447"]
//!
//! [[hosts]]
//! name = "b"
//! leader = true
//! agents = [2]
//! netns = "armada-b"
//! connect = ["tcp/10.77.0.1:7447"]
//! ```
//!
//! [`Deployment::from_toml`] refuses, naming the field and host, anything
//! that cannot run: an unknown or twice-placed agent, an agent or the
//! leader on no host, two hosts of one name, a host with nothing to run, a
//! malformed endpoint, two hosts that share an edge without one connecting
//! to the other's listen endpoint, and an edge that crosses hosts under
//! same-tick exchange.
//!
//! Each host runs one executor (its plants, then its leader and agents in
//! the graph's order) as a thread of `armada run --deployment FILE --host
//! NAME`; see [`host`] and [`gateway`].

pub mod clock;
pub mod gateway;
pub mod host;
pub mod merge;
pub mod netbench;
pub mod restart;
pub mod zconf;

use std::collections::{BTreeMap, BTreeSet};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use armada_agents::ExchangePolicy;
use serde::Deserialize;

use crate::realtime::placement::{ExecutorSpec, Placement, TOP_PRIORITY, TaskRef};
use crate::scenario::{Scenario, ScenarioError};

/// A deployment file that cannot run, naming the field and host.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeployError {
    #[error("deployment file is not valid TOML for Armada: {0}")]
    Parse(String),
    #[error("deployment field `{field}`: {reason}")]
    Field { field: String, reason: String },
    #[error("deployment scenario {path}: {source}")]
    Scenario {
        path: String,
        #[source]
        source: ScenarioError,
    },
    #[error("deployment: no host named {0:?} (the file names {1})")]
    NoSuchHost(String, String),
    #[error("{0}")]
    Io(String),
}

fn field(f: impl Into<String>, reason: impl Into<String>) -> DeployError {
    DeployError::Field {
        field: f.into(),
        reason: reason.into(),
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDeployment {
    name: Option<String>,
    scenario: Option<String>,
    staleness_budget_ticks: Option<u64>,
    input_loss_ms: Option<f64>,
    start_delay_ms: Option<u64>,
    steer_clock: Option<bool>,
    link_faults: Option<RawLinkFaults>,
    #[serde(default)]
    gateway_crashes: Vec<RawCrash>,
    #[serde(default)]
    host_crashes: Vec<RawCrash>,
    #[serde(default)]
    host_stalls: Vec<RawStall>,
    #[serde(default)]
    edges: Vec<RawEdge>,
    #[serde(default)]
    hosts: Vec<RawHost>,
}

/// One `[[edges]]` entry: bounds of one input edge.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEdge {
    from: Option<u32>,
    to: Option<u32>,
    staleness_budget_ticks: Option<u64>,
    input_loss_ms: Option<f64>,
}

/// One `[[host_stalls]]` entry: host `host`'s executor does not run for
/// `ms` from `at_s`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStall {
    host: Option<String>,
    at_s: Option<f64>,
    ms: Option<f64>,
}

/// A stall of the fault plan: host `host`'s executor thread sleeps for
/// `length` as it begins the first of its controllers' steps in tick
/// `tick`, as when the hypervisor does not run the host. Its frames of
/// that tick and after come late; it catches up on its ticks after.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stall {
    pub host: String,
    pub tick: u64,
    pub length: Duration,
}

/// Longest stall of the fault plan.
pub const MAX_STALL_MS: f64 = 10_000.0;

/// One `[[gateway_crashes]]` or `[[host_crashes]]` entry: host `host`'s
/// gateway, or the host itself, ends at `at_s`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCrash {
    host: Option<String>,
    at_s: Option<f64>,
}

/// A crash of the fault plan in tick `tick`. Of a gateway
/// (`[[gateway_crashes]]`): host `host`'s gateway thread ends at once, as
/// a gateway that fails does: its Zenoh declarations and iceoryx2 ports
/// go, and so do the frames it held; the host starts it again
/// `gateway_restart_ms` later. Of a host (`[[host_crashes]]`): the host's
/// process kills itself with SIGKILL, as a host that dies does; `armada
/// deploy` starts it again `restart_ms` later if the host has that key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Crash {
    pub host: String,
    pub tick: u64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLinkFaults {
    seed: Option<u64>,
    delay_ms: Option<f64>,
    loss: Option<f64>,
    stall_at_s: Option<f64>,
    stall_ms: Option<f64>,
}

/// Faults every gateway injects on the frames it receives from other
/// hosts (`[link_faults]`): a seeded plan, so the frames dropped are a
/// function of the seed and the frame's tick alone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkFaults {
    pub seed: u64,
    /// Every received frame is held this long before it is published, ns.
    pub delay_ns: u64,
    /// Probability that a received frame is dropped.
    pub loss: f64,
    /// A stall of the link: the frames of ticks `first..first + ticks`
    /// are held until the first frame after them comes, then released in
    /// order (as a link that stops and resumes delivers its backlog).
    pub stall: Option<LinkStall>,
}

/// A stall of every cross-host link (`stall_at_s`, `stall_ms`), in ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkStall {
    pub first: u64,
    pub ticks: u64,
}

impl LinkFaults {
    /// Whether the plan drops the frame of tick `tick` on the frame named
    /// `key` (`frame/<executor>/<port>`).
    pub fn drops(&self, key: &str, tick: u64) -> bool {
        if self.loss <= 0.0 {
            return false;
        }
        let h = key.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
        });
        let mut r = crate::scenario::SplitMix64::new(
            self.seed ^ h ^ tick.wrapping_mul(0x9e37_79b9_7f4a_7c15),
        );
        r.uniform(0.0, 1.0) < self.loss
    }

    /// Whether the frame of tick `tick` falls in the plan's link stall.
    pub fn stalls(&self, tick: u64) -> bool {
        self.stall
            .is_some_and(|s| tick >= s.first && tick - s.first < s.ticks)
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHost {
    name: Option<String>,
    #[serde(default)]
    leader: bool,
    #[serde(default)]
    agents: Vec<i64>,
    #[serde(default)]
    listen: Vec<String>,
    #[serde(default)]
    connect: Vec<String>,
    netns: Option<String>,
    cpu: Option<usize>,
    gateway_restart_ms: Option<f64>,
    restart_ms: Option<f64>,
    clock_skew_ppm: Option<i64>,
}

/// One host of a deployment.
#[derive(Debug, Clone, PartialEq)]
pub struct Host {
    pub name: String,
    pub leader: bool,
    /// Agent numbers (1-based), as written.
    pub agents: Vec<u32>,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Network namespace `armada deploy` runs this host in.
    pub netns: Option<String>,
    /// CPU of the host's executor (none: not pinned).
    pub cpu: Option<usize>,
    /// A gateway that ends while the host runs is started again this long
    /// after (`gateway_restart_ms`, default [`DEFAULT_GATEWAY_RESTART_MS`]).
    pub gateway_restart: Duration,
    /// `armada deploy` starts the host again this long after it dies
    /// (`restart_ms`), resuming from its run directory; none: it stays dead.
    pub restart: Option<Duration>,
    /// Fault plan: the host's executor period is this many ppm longer (or
    /// shorter, if negative), as a host whose oscillator is off.
    pub clock_skew_ppm: i64,
}

impl Host {
    /// Whether the host runs controller `t` (or its plant).
    pub fn runs(&self, t: TaskRef) -> bool {
        match t {
            TaskRef::Leader | TaskRef::Plant(0) => self.leader,
            TaskRef::Agent(i) | TaskRef::Plant(i) => self.agents.contains(&i),
        }
    }
}

/// A neighbour edge whose ends are on two hosts.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct CrossEdge {
    /// Producer: 0 for the leader, i for agent i.
    pub from: u32,
    /// Consumer agent.
    pub to: u32,
    pub from_host: String,
    pub to_host: String,
}

/// A validated deployment.
#[derive(Debug, Clone)]
pub struct Deployment {
    pub name: String,
    /// The scenario file, as resolved.
    pub scenario_path: PathBuf,
    pub scenario_toml: String,
    pub scenario: Scenario,
    pub hosts: Vec<Host>,
    /// Ticks a cross-host input may be older than asked for before the
    /// receiving agent freezes adaptation and the graph counts as unhealthy.
    pub staleness_budget_ticks: u64,
    /// Input age (ms) beyond which an agent withholds its command, so its
    /// plant goes to safe stop when a host or a link dies
    /// (`safety.input_loss_ms` of every host's scenario).
    pub input_loss_ms: f64,
    /// Edges with bounds of their own (`[[edges]]`), which become
    /// `[[safety.edges]]` of every host's scenario.
    pub edge_bounds: Vec<crate::safety::EdgeBounds>,
    /// The leader's host starts tick 0 this long after every host is ready.
    pub start_delay_ms: u64,
    pub cross_edges: Vec<CrossEdge>,
    /// Link faults the gateways inject (`[link_faults]`), if any.
    pub link_faults: Option<LinkFaults>,
    /// Gateway crashes of the fault plan, by tick.
    pub gateway_crashes: Vec<Crash>,
    /// Host crashes of the fault plan, by tick.
    pub host_crashes: Vec<Crash>,
    /// Host stalls of the fault plan, at most one a host.
    pub host_stalls: Vec<Stall>,
    /// Whether the hosts other than the leader's move their schedules to
    /// the leader's host's during the run (`steer_clock`, default true;
    /// see [`clock`]).
    pub steer_clock: bool,
}

/// Default of `start_delay_ms`.
pub const DEFAULT_START_DELAY_MS: u64 = 300;

/// Default of a host's `gateway_restart_ms`.
pub const DEFAULT_GATEWAY_RESTART_MS: f64 = 100.0;

/// Parses `tcp/<ip>:<port>`.
pub fn parse_endpoint(s: &str) -> Result<SocketAddr, String> {
    let Some(addr) = s.strip_prefix("tcp/") else {
        return Err(format!(
            "{s:?} is not tcp/<ip>:<port> (only TCP endpoints are supported)"
        ));
    };
    addr.parse::<SocketAddr>().map_err(|_| {
        format!("{s:?} is not tcp/<ip>:<port>: {addr:?} is not an IP address and port")
    })
}

fn link_faults(r: RawLinkFaults, period_s: f64) -> Result<LinkFaults, DeployError> {
    let seed = r
        .seed
        .ok_or_else(|| field("link_faults.seed", "missing (the plan is seeded)"))?;
    let delay_ms = r.delay_ms.unwrap_or(0.0);
    if !(delay_ms.is_finite() && (0.0..=1000.0).contains(&delay_ms)) {
        return Err(field(
            "link_faults.delay_ms",
            format!("{delay_ms}: must be in 0..=1000 ms"),
        ));
    }
    let loss = r.loss.unwrap_or(0.0);
    if !(loss.is_finite() && (0.0..1.0).contains(&loss)) {
        return Err(field(
            "link_faults.loss",
            format!("{loss}: must be a probability in [0, 1)"),
        ));
    }
    let stall = match (r.stall_at_s, r.stall_ms) {
        (None, None) => None,
        (Some(_), None) => {
            return Err(field("link_faults.stall_ms", "missing (stall_at_s is set)"));
        }
        (None, Some(_)) => {
            return Err(field("link_faults.stall_at_s", "missing (stall_ms is set)"));
        }
        (Some(at), Some(ms)) => {
            if !(at.is_finite() && at >= 0.0) {
                return Err(field(
                    "link_faults.stall_at_s",
                    format!("{at}: must be finite and >= 0"),
                ));
            }
            if !(ms.is_finite() && ms > 0.0 && ms <= 60_000.0) {
                return Err(field(
                    "link_faults.stall_ms",
                    format!("{ms}: must be in (0, 60000] ms"),
                ));
            }
            Some(LinkStall {
                first: (at / period_s).round() as u64,
                ticks: ((ms * 1e-3 / period_s) - 1e-9).ceil().max(1.0) as u64,
            })
        }
    };
    Ok(LinkFaults {
        seed,
        delay_ns: (delay_ms * 1e6).round() as u64,
        loss,
        stall,
    })
}

/// A fault-plan entry's `host` and `at_s` (as a tick), validated; `at`
/// names a field of the entry.
fn host_and_tick(
    d: &Deployment,
    host: Option<String>,
    at_s: Option<f64>,
    at: &dyn Fn(&str) -> String,
) -> Result<(String, u64), DeployError> {
    let host = host.ok_or_else(|| field(at("host"), "missing"))?;
    if d.host(&host).is_err() {
        let all: Vec<String> = d.hosts.iter().map(|h| format!("{:?}", h.name)).collect();
        return Err(field(
            at("host"),
            format!("no host named {host:?} (the file names {})", all.join(", ")),
        ));
    }
    let ticks = d.scenario.ticks();
    let at_s = at_s.ok_or_else(|| field(at("at_s"), "missing"))?;
    let tick = (at_s / d.scenario.period).round();
    if !(at_s.is_finite() && at_s >= 0.0 && tick < ticks as f64) {
        return Err(field(
            at("at_s"),
            format!(
                "{at_s}: must be finite, >= 0 and within the scenario's {} s",
                ticks as f64 * d.scenario.period
            ),
        ));
    }
    Ok((host, tick as u64))
}

/// The `[[host_stalls]]` entries, validated: at most one a host.
fn stalls(d: &Deployment, raw: Vec<RawStall>) -> Result<Vec<Stall>, DeployError> {
    let mut out: Vec<Stall> = Vec::with_capacity(raw.len());
    for (i, st) in raw.into_iter().enumerate() {
        let at = |f: &str| format!("host_stalls[{i}].{f}");
        let (host, tick) = host_and_tick(d, st.host, st.at_s, &at)?;
        if out.iter().any(|o| o.host == host) {
            return Err(field(
                at("host"),
                format!("host {host:?} has a stall already (at most one a host)"),
            ));
        }
        let ms = st.ms.ok_or_else(|| field(at("ms"), "missing"))?;
        if !(ms.is_finite() && ms > 0.0 && ms <= MAX_STALL_MS) {
            return Err(field(
                at("ms"),
                format!("{ms}: must be in (0, {MAX_STALL_MS}] ms"),
            ));
        }
        out.push(Stall {
            host,
            tick,
            length: Duration::from_secs_f64(ms * 1e-3),
        });
    }
    Ok(out)
}

/// The `key` entries (`gateway_crashes`, `host_crashes`), validated; a
/// gateway crash needs a host with a cross-host edge.
fn crashes(d: &Deployment, raw: Vec<RawCrash>, key: &str) -> Result<Vec<Crash>, DeployError> {
    let mut out = Vec::with_capacity(raw.len());
    for (i, c) in raw.into_iter().enumerate() {
        let at = |f: &str| format!("{key}[{i}].{f}");
        let (host, tick) = host_and_tick(d, c.host, c.at_s, &at)?;
        if key == "gateway_crashes"
            && !d
                .cross_edges
                .iter()
                .any(|e| e.from_host == host || e.to_host == host)
        {
            return Err(field(
                at("host"),
                format!("host {host:?} shares no edge with another host, so it has no gateway"),
            ));
        }
        out.push(Crash { host, tick });
    }
    out.sort_by_key(|c| c.tick);
    Ok(out)
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 32
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

impl Deployment {
    /// Reads and validates a deployment file; its scenario path is relative
    /// to the file.
    pub fn load(path: &Path) -> Result<Self, DeployError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| DeployError::Io(format!("deployment file {}: {e}", path.display())))?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::from_toml(&text, base)
    }

    /// Validates deployment `text`; `base` resolves the scenario path.
    pub fn from_toml(text: &str, base: &Path) -> Result<Self, DeployError> {
        let raw: RawDeployment =
            toml::from_str(text).map_err(|e| DeployError::Parse(e.to_string()))?;
        let name = raw
            .name
            .ok_or_else(|| field("name", "missing (it names the deployment's Zenoh keys)"))?;
        if !valid_name(&name) {
            return Err(field(
                "name",
                format!("{name:?}: use 1-32 letters, digits, '-' or '_'"),
            ));
        }
        let rel = raw
            .scenario
            .ok_or_else(|| field("scenario", "missing (path of the scenario file)"))?;
        let scenario_path = base.join(&rel);
        let scenario_toml = std::fs::read_to_string(&scenario_path).map_err(|e| {
            field(
                "scenario",
                format!("cannot read {}: {e}", scenario_path.display()),
            )
        })?;
        let scenario =
            Scenario::from_toml(&scenario_toml).map_err(|source| DeployError::Scenario {
                path: scenario_path.display().to_string(),
                source,
            })?;
        let link_faults = raw
            .link_faults
            .map(|f| link_faults(f, scenario.period))
            .transpose()?;
        let mut d = Self::validate(
            name,
            scenario_path,
            scenario_toml,
            scenario,
            raw.hosts,
            (raw.staleness_budget_ticks, raw.input_loss_ms),
            raw.start_delay_ms,
        )?;
        d.link_faults = link_faults;
        d.steer_clock = raw.steer_clock.unwrap_or(true);
        d.gateway_crashes = crashes(&d, raw.gateway_crashes, "gateway_crashes")?;
        d.host_crashes = crashes(&d, raw.host_crashes, "host_crashes")?;
        d.host_stalls = stalls(&d, raw.host_stalls)?;
        d.edge_bounds = edge_bounds(&d, raw.edges)?;
        // Every host runs this scenario: refuse here what it would refuse.
        d.effective_scenario()?;
        Ok(d)
    }

    #[allow(clippy::too_many_arguments)]
    fn validate(
        name: String,
        scenario_path: PathBuf,
        scenario_toml: String,
        scenario: Scenario,
        raw_hosts: Vec<RawHost>,
        (budget, input_loss_ms): (Option<u64>, Option<f64>),
        start_delay_ms: Option<u64>,
    ) -> Result<Self, DeployError> {
        let n = scenario.agent_count() as u32;
        if raw_hosts.is_empty() {
            return Err(field("hosts", "no [[hosts]] table"));
        }
        let mut hosts = Vec::new();
        let mut names = BTreeSet::new();
        let mut agent_host: BTreeMap<u32, String> = BTreeMap::new();
        let mut leader_host: Option<String> = None;
        for (idx, h) in raw_hosts.into_iter().enumerate() {
            let hname = h
                .name
                .ok_or_else(|| field(format!("hosts[{idx}].name"), "missing"))?;
            if !valid_name(&hname) {
                return Err(field(
                    format!("hosts[{idx}].name"),
                    format!("{hname:?}: use 1-32 letters, digits, '-' or '_'"),
                ));
            }
            let at = |f: &str| format!("hosts.{hname}.{f}");
            if !names.insert(hname.clone()) {
                return Err(field(at("name"), "two hosts have this name"));
            }
            let mut agents = Vec::new();
            for &a in &h.agents {
                let id = u32::try_from(a)
                    .ok()
                    .filter(|i| (1..=n).contains(i))
                    .ok_or_else(|| {
                        field(
                            at("agents"),
                            format!("unknown agent {a}: the scenario has agents 1..={n}"),
                        )
                    })?;
                if let Some(other) = agent_host.insert(id, hname.clone()) {
                    return Err(field(
                        at("agents"),
                        if other == hname {
                            format!("agent {id} is listed twice")
                        } else {
                            format!("agent {id} is already on host {other:?}")
                        },
                    ));
                }
                agents.push(id);
            }
            if h.leader {
                if let Some(other) = &leader_host {
                    return Err(field(
                        at("leader"),
                        format!("the leader is already on host {other:?}"),
                    ));
                }
                leader_host = Some(hname.clone());
            }
            if !h.leader && agents.is_empty() {
                return Err(field(
                    at("agents"),
                    "the host runs nothing (no agents and not the leader)",
                ));
            }
            for (f, list) in [("listen", &h.listen), ("connect", &h.connect)] {
                for (i, e) in list.iter().enumerate() {
                    parse_endpoint(e).map_err(|why| field(format!("{}[{i}]", at(f)), why))?;
                }
            }
            if let Some(ns) = &h.netns
                && !valid_name(ns)
            {
                return Err(field(
                    at("netns"),
                    format!("{ns:?}: use 1-32 letters, digits, '-' or '_'"),
                ));
            }
            let restart_ms = h.gateway_restart_ms.unwrap_or(DEFAULT_GATEWAY_RESTART_MS);
            if !(restart_ms.is_finite() && restart_ms > 0.0 && restart_ms <= 60_000.0) {
                return Err(field(
                    at("gateway_restart_ms"),
                    format!("{restart_ms}: must be in (0, 60000] ms"),
                ));
            }
            let restart = match h.restart_ms {
                None => None,
                Some(ms) if ms.is_finite() && ms > 0.0 && ms <= 60_000.0 => {
                    Some(Duration::from_secs_f64(ms * 1e-3))
                }
                Some(ms) => {
                    return Err(field(
                        at("restart_ms"),
                        format!("{ms}: must be in (0, 60000] ms"),
                    ));
                }
            };
            let clock_skew_ppm = h.clock_skew_ppm.unwrap_or(0);
            if !(-1000..=1000).contains(&clock_skew_ppm) {
                return Err(field(
                    at("clock_skew_ppm"),
                    format!("{clock_skew_ppm}: must be in -1000..=1000 ppm"),
                ));
            }
            hosts.push(Host {
                name: hname,
                leader: h.leader,
                agents,
                listen: h.listen,
                connect: h.connect,
                netns: h.netns,
                cpu: h.cpu,
                gateway_restart: Duration::from_secs_f64(restart_ms * 1e-3),
                restart,
                clock_skew_ppm,
            });
        }
        if leader_host.is_none() {
            return Err(field("hosts", "no host runs the leader (leader = true)"));
        }
        if let Some(missing) = (1..=n).find(|i| !agent_host.contains_key(i)) {
            return Err(field(
                "hosts",
                format!("agent {missing} is on no host (every agent 1..={n} needs one)"),
            ));
        }
        let host_of = |p: u32| -> String {
            if p == 0 {
                leader_host.clone().unwrap_or_default()
            } else {
                agent_host[&p].clone()
            }
        };
        let mut cross_edges = Vec::new();
        for i in 0..n as usize {
            let to = i as u32 + 1;
            let mut from: Vec<u32> = Vec::new();
            if scenario.graph.pinning(i) > 0.0 {
                from.push(0);
            }
            from.extend(
                scenario
                    .graph
                    .in_neighbours(i)
                    .iter()
                    .map(|&(j, _)| j as u32 + 1),
            );
            for f in from {
                let (fh, th) = (host_of(f), host_of(to));
                if fh != th {
                    cross_edges.push(CrossEdge {
                        from: f,
                        to,
                        from_host: fh,
                        to_host: th,
                    });
                }
            }
        }
        cross_edges.sort();
        if scenario.exchange == ExchangePolicy::SameTick
            && let Some(e) = cross_edges.first()
        {
            return Err(DeployError::Scenario {
                path: scenario_path.display().to_string(),
                source: ScenarioError::field(
                    "exchange",
                    format!(
                        "\"same-tick\", but edge {} -> agent {} crosses hosts {:?} -> {:?}: \
                         an edge between hosts needs exchange = \"previous-tick\"",
                        if e.from == 0 {
                            "leader".to_string()
                        } else {
                            format!("agent {}", e.from)
                        },
                        e.to,
                        e.from_host,
                        e.to_host
                    ),
                ),
            });
        }
        // Hosts that share an edge must be linked: one connects to an
        // endpoint the other listens on (peers do not route for others).
        let linked = |a: &Host, b: &Host| a.connect.iter().any(|c| b.listen.contains(c));
        let host = |name: &str| hosts.iter().find(|h| h.name == name);
        for e in &cross_edges {
            if let (Some(a), Some(b)) = (host(&e.from_host), host(&e.to_host))
                && !linked(a, b)
                && !linked(b, a)
            {
                return Err(field(
                    format!("hosts.{}.connect", e.to_host),
                    format!(
                        "hosts {:?} and {:?} share edge {} -> {}, but neither connects to an \
                         endpoint the other listens on",
                        e.from_host, e.to_host, e.from, e.to
                    ),
                ));
            }
        }
        let staleness_budget_ticks = match budget {
            Some(0) => return Err(field("staleness_budget_ticks", "must be >= 1 tick, got 0")),
            Some(b) => b,
            None => scenario.safety.stale_input_ticks,
        };
        let input_loss_ms = input_loss(&scenario, staleness_budget_ticks, input_loss_ms)?;
        Ok(Self {
            name,
            scenario_path,
            scenario_toml,
            scenario,
            hosts,
            staleness_budget_ticks,
            input_loss_ms,
            edge_bounds: Vec::new(),
            start_delay_ms: start_delay_ms.unwrap_or(DEFAULT_START_DELAY_MS),
            cross_edges,
            link_faults: None,
            gateway_crashes: Vec::new(),
            host_crashes: Vec::new(),
            host_stalls: Vec::new(),
            steer_clock: true,
        })
    }

    /// The host named `name`.
    pub fn host(&self, name: &str) -> Result<&Host, DeployError> {
        self.hosts.iter().find(|h| h.name == name).ok_or_else(|| {
            let all: Vec<String> = self.hosts.iter().map(|h| format!("{:?}", h.name)).collect();
            DeployError::NoSuchHost(name.to_owned(), all.join(", "))
        })
    }

    /// Index of host `name` (its executor in [`Deployment::placement`]).
    pub fn host_index(&self, name: &str) -> Result<usize, DeployError> {
        let h = self.host(name)?;
        Ok(self.hosts.iter().position(|x| x == h).unwrap_or(0))
    }

    /// The host that runs the leader (it gives the start).
    pub fn leader_host(&self) -> &Host {
        self.hosts
            .iter()
            .find(|h| h.leader)
            .unwrap_or(&self.hosts[0])
    }

    /// The whole team's placement: one executor per host, named after it,
    /// holding the host's plants, then its leader, then its agents in the
    /// graph's topological order.
    pub fn placement(&self) -> Placement {
        let order: Vec<u32> = self
            .scenario
            .graph
            .topological_order()
            .map(|i| i as u32 + 1)
            .collect();
        let executors = self
            .hosts
            .iter()
            .map(|h| {
                let mut tasks = Vec::new();
                if h.leader {
                    tasks.push(TaskRef::Plant(0));
                }
                let mut mine: Vec<u32> = h.agents.clone();
                mine.sort_unstable();
                tasks.extend(mine.iter().map(|&i| TaskRef::Plant(i)));
                if h.leader {
                    tasks.push(TaskRef::Leader);
                }
                tasks.extend(
                    order
                        .iter()
                        .filter(|i| h.agents.contains(i))
                        .map(|&i| TaskRef::Agent(i)),
                );
                let mut e = ExecutorSpec::new(&h.name, h.cpu, tasks);
                e.priority = TOP_PRIORITY;
                e
            })
            .collect();
        Placement { executors }
    }

    /// The scenario text with `safety.stale_input_ticks` set to the
    /// deployment's staleness budget, `safety.input_loss_ms` to its
    /// input-loss bound and its `[[edges]]` among `[[safety.edges]]` (what
    /// every host runs and what `armada replay` reads from a run
    /// directory).
    pub fn effective_scenario(&self) -> Result<(Scenario, String), DeployError> {
        let safety = &self.scenario.safety;
        if self.staleness_budget_ticks == safety.stale_input_ticks
            && safety.input_loss_ms == Some(self.input_loss_ms)
            && self.edge_bounds.is_empty()
        {
            return Ok((self.scenario.clone(), self.scenario_toml.clone()));
        }
        let mut t: toml::Table =
            toml::from_str(&self.scenario_toml).map_err(|e| DeployError::Parse(e.to_string()))?;
        let safety = t
            .entry("safety")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let Some(s) = safety.as_table_mut() {
            s.insert(
                "stale_input_ticks".into(),
                toml::Value::Integer(self.staleness_budget_ticks as i64),
            );
            s.insert(
                "input_loss_ms".into(),
                toml::Value::Float(self.input_loss_ms),
            );
            if !self.edge_bounds.is_empty() {
                let mut edges: Vec<toml::Value> = s
                    .get("edges")
                    .and_then(|e| e.as_array())
                    .cloned()
                    .unwrap_or_default();
                let same = |e: &toml::Value, b: &crate::safety::EdgeBounds| {
                    e.get("from").and_then(toml::Value::as_integer) == Some(i64::from(b.from))
                        && e.get("to").and_then(toml::Value::as_integer) == Some(i64::from(b.to))
                };
                for b in &self.edge_bounds {
                    edges.retain(|e| !same(e, b));
                    let mut e = toml::Table::new();
                    e.insert("from".into(), toml::Value::Integer(i64::from(b.from)));
                    e.insert("to".into(), toml::Value::Integer(i64::from(b.to)));
                    e.insert(
                        "stale_input_ticks".into(),
                        toml::Value::Integer(b.stale_input_ticks as i64),
                    );
                    if let Some(ms) = b.input_loss_ms {
                        e.insert("input_loss_ms".into(), toml::Value::Float(ms));
                    }
                    edges.push(toml::Value::Table(e));
                }
                s.insert("edges".into(), toml::Value::Array(edges));
            }
        }
        let text = toml::to_string(&t).map_err(|e| DeployError::Parse(e.to_string()))?;
        let s = Scenario::from_toml(&text).map_err(|source| DeployError::Scenario {
            path: self.scenario_path.display().to_string(),
            source,
        })?;
        Ok((s, text))
    }

    /// The host names, in file order.
    pub fn host_names(&self) -> Vec<&str> {
        self.hosts.iter().map(|h| h.name.as_str()).collect()
    }
}

/// `[[edges]]`: each names an edge of the scenario's graph once, with a
/// budget of at least one tick and an input-loss bound above it (default:
/// the deployment's).
fn edge_bounds(
    d: &Deployment,
    raw: Vec<RawEdge>,
) -> Result<Vec<crate::safety::EdgeBounds>, DeployError> {
    let g = &d.scenario.graph;
    let mut out: Vec<crate::safety::EdgeBounds> = Vec::new();
    for (i, e) in raw.into_iter().enumerate() {
        let at = |f: &str| format!("edges[{i}].{f}");
        let to =
            e.to.ok_or_else(|| field(at("to"), "missing (an agent, 1-based)"))?;
        let from = e
            .from
            .ok_or_else(|| field(at("from"), "missing (0: the leader, else an agent)"))?;
        crate::safety::check_edge(g, from, to).map_err(|(f, reason)| field(at(f), reason))?;
        if out.iter().any(|b| b.from == from && b.to == to) {
            return Err(field(
                at("from"),
                format!("edge {from} -> {to} is bounded twice"),
            ));
        }
        let budget = match e.staleness_budget_ticks {
            Some(0) => {
                return Err(field(
                    at("staleness_budget_ticks"),
                    "must be >= 1 tick, got 0",
                ));
            }
            Some(b) => b,
            None => d.staleness_budget_ticks,
        };
        let ms = e.input_loss_ms.unwrap_or(d.input_loss_ms);
        let key = if e.input_loss_ms.is_some() {
            at("input_loss_ms")
        } else {
            "input_loss_ms".to_owned()
        };
        check_loss(
            &key,
            ms,
            budget,
            d.scenario.period,
            &at("staleness_budget_ticks"),
        )?;
        out.push(crate::safety::EdgeBounds {
            from,
            to,
            stale_input_ticks: budget,
            input_loss_ms: Some(ms),
        });
    }
    Ok(out)
}

/// The deployment's input-loss bound: `input_loss_ms` if given, else the
/// scenario's `safety.input_loss_ms`, else ten staleness budgets. It must
/// cover more ticks than the budget (adaptation freezes first) and no more
/// than an input age counts.
fn input_loss(scenario: &Scenario, budget: u64, given: Option<f64>) -> Result<f64, DeployError> {
    let period_ms = scenario.period * 1e3;
    let (ms, key) = match (given, scenario.safety.input_loss_ms) {
        (Some(v), _) => (v, "input_loss_ms"),
        (None, Some(v)) => (v, "safety.input_loss_ms"),
        (None, None) => (10.0 * budget as f64 * period_ms, "input_loss_ms"),
    };
    check_loss(key, ms, budget, scenario.period, "staleness_budget_ticks")?;
    Ok(ms)
}

/// An input-loss bound of `ms` (named `key`) must be positive, cover more
/// ticks than the staleness budget `budget` (named `budget_key`:
/// adaptation freezes first) and no more than an input age counts.
fn check_loss(
    key: &str,
    ms: f64,
    budget: u64,
    period_s: f64,
    budget_key: &str,
) -> Result<(), DeployError> {
    crate::safety::check_loss_bound(ms, budget, period_s, budget_key).map_err(|r| field(key, r))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios")
    }

    /// The paper scenario under previous-tick exchange, in a temp dir.
    fn dir_with_scenario(exchange: &str) -> tempdir::Dir {
        let d = tempdir::Dir::new();
        let text = std::fs::read_to_string(base().join("paper.toml"))
            .expect("paper")
            .replace(
                "exchange = \"same-tick\"",
                &format!("exchange = \"{exchange}\""),
            );
        std::fs::write(d.0.join("s.toml"), text).expect("write");
        d
    }

    mod tempdir {
        #[derive(Debug)]
        pub struct Dir(pub std::path::PathBuf);
        impl Dir {
            pub fn new() -> Self {
                static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
                let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let p = std::env::temp_dir()
                    .join(format!("armada-deploy-test-{}-{n}", std::process::id()));
                std::fs::create_dir_all(&p).expect("temp dir");
                Self(p)
            }
        }
        impl Drop for Dir {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }

    const GOOD: &str = r#"
name = "split"
scenario = "s.toml"
[[hosts]]
name = "a"
agents = [1]
listen = ["tcp/10.77.0.1:7447"]
[[hosts]]
name = "b"
leader = true
agents = [2]
connect = ["tcp/10.77.0.1:7447"]
"#;

    fn load(text: &str) -> Result<Deployment, DeployError> {
        let d = dir_with_scenario("previous-tick");
        Deployment::from_toml(text, &d.0)
    }

    fn err_of(text: &str) -> String {
        load(text).expect_err("refused").to_string()
    }

    #[test]
    fn the_paper_split_is_valid_and_has_one_cross_host_edge() {
        let d = load(GOOD).expect("valid");
        assert_eq!(d.host_names(), ["a", "b"]);
        assert_eq!(
            d.cross_edges,
            [CrossEdge {
                from: 2,
                to: 1,
                from_host: "b".into(),
                to_host: "a".into()
            }]
        );
        assert_eq!(
            d.staleness_budget_ticks, 10,
            "the scenario's stale_input_ticks"
        );
        let p = d.placement();
        p.validate(&d.scenario).expect("placement valid");
        assert_eq!(p.executors[0].tasks, [TaskRef::Plant(1), TaskRef::Agent(1)]);
        assert_eq!(
            p.executors[1].tasks,
            [
                TaskRef::Plant(0),
                TaskRef::Plant(2),
                TaskRef::Leader,
                TaskRef::Agent(2)
            ]
        );
    }

    #[test]
    fn same_tick_exchange_on_a_cross_host_edge_is_refused() {
        let d = dir_with_scenario("same-tick");
        let e = Deployment::from_toml(GOOD, &d.0)
            .expect_err("refused")
            .to_string();
        assert!(
            e.contains("exchange") && e.contains("agent 2 -> agent 1"),
            "{e}"
        );
        assert!(e.contains("previous-tick"), "{e}");
    }

    #[test]
    fn bad_files_are_refused_naming_the_field_and_host() {
        let cases: &[(&str, &str, &str)] = &[
            (
                "agents = [1]",
                "agents = [3]",
                "hosts.a.agents`: unknown agent 3",
            ),
            (
                "agents = [1]",
                "agents = [1, 2]",
                "agent 2 is already on host \"a\"",
            ),
            ("agents = [1]", "agents = [1, 1]", "agent 1 is listed twice"),
            (
                "agents = [1]\nlisten",
                "agents = []\nlisten",
                "hosts.a.agents`: the host runs nothing",
            ),
            ("name = \"b\"", "name = \"a\"", "hosts.a.name`: two hosts"),
            (
                "listen = [\"tcp/10.77.0.1:7447\"]",
                "listen = [\"udp/10.77.0.1:7447\"]",
                "hosts.a.listen[0]",
            ),
            (
                "connect = [\"tcp/10.77.0.1:7447\"]",
                "connect = [\"tcp/10.77.0.1\"]",
                "hosts.b.connect[0]",
            ),
            (
                "connect = [\"tcp/10.77.0.1:7447\"]",
                "connect = [\"tcp/10.77.0.9:7447\"]",
                "neither connects",
            ),
            ("leader = true", "leader = false", "no host runs the leader"),
            (
                "agents = [2]",
                "agents = []\nleader_too = 1",
                "unknown field",
            ),
            ("name = \"split\"", "", "`name`: missing"),
            (
                "scenario = \"s.toml\"",
                "scenario = \"nope.toml\"",
                "`scenario`: cannot read",
            ),
        ];
        for (from, to, want) in cases {
            assert!(GOOD.contains(from), "{from}");
            let text = GOOD.replacen(from, to, 1);
            let e = err_of(&text);
            assert!(e.contains(want), "{from} -> {to}: {e}");
        }
        // An agent on no host.
        let text = GOOD.replace("agents = [2]", "");
        assert!(
            err_of(&text).contains("agent 2 is on no host"),
            "{}",
            err_of(&text)
        );
        assert!(err_of("").contains("`name`"));
        assert!(err_of("name = \"x\"\nscenario = \"s.toml\"").contains("no [[hosts]]"));
        assert!(err_of("name = 3").contains("not valid TOML"));
    }

    #[test]
    fn gateway_crashes_and_restarts_are_validated_naming_the_entry() {
        let d = load(&format!(
            "{GOOD}\n[[gateway_crashes]]\nhost = \"b\"\nat_s = 2.5\n\
             [[gateway_crashes]]\nhost = \"a\"\nat_s = 1.5\n"
        ))
        .expect("valid");
        // By tick, whatever the order written.
        assert_eq!(
            d.gateway_crashes,
            vec![
                Crash {
                    host: "a".into(),
                    tick: 1500
                },
                Crash {
                    host: "b".into(),
                    tick: 2500
                },
            ]
        );
        assert!(
            d.hosts
                .iter()
                .all(|h| h.gateway_restart == Duration::from_millis(100))
        );
        let d = load(&GOOD.replace("name = \"b\"", "name = \"b\"\ngateway_restart_ms = 300.0"))
            .expect("valid");
        assert_eq!(d.hosts[1].gateway_restart, Duration::from_millis(300));
        let crash = |body: &str| err_of(&format!("{GOOD}\n[[gateway_crashes]]\n{body}\n"));
        for (body, want) in [
            (
                "host = \"c\"\nat_s = 1.0",
                "gateway_crashes[0].host`: no host named \"c\"",
            ),
            ("at_s = 1.0", "gateway_crashes[0].host`: missing"),
            ("host = \"a\"", "gateway_crashes[0].at_s`: missing"),
            (
                "host = \"a\"\nat_s = -1.0",
                "gateway_crashes[0].at_s`: -1: must be",
            ),
            ("host = \"a\"\nat_s = 1e9", "within the scenario's"),
            ("host = \"a\"\nat_s = 1.0\nafter_ms = 3", "unknown field"),
        ] {
            let e = crash(body);
            assert!(e.contains(want), "{body}: {e}");
        }
        for bad in ["0.0", "-5.0", "60001.0", "nan"] {
            let e = err_of(&GOOD.replace(
                "name = \"b\"",
                &format!("name = \"b\"\ngateway_restart_ms = {bad}"),
            ));
            assert!(e.contains("hosts.b.gateway_restart_ms`"), "{bad}: {e}");
        }
    }

    #[test]
    fn host_stalls_are_validated_naming_the_entry() {
        let d = load(&format!(
            "{GOOD}\n[[host_stalls]]\nhost = \"b\"\nat_s = 1.79\nms = 40.0\n\
             [[host_stalls]]\nhost = \"a\"\nat_s = 0.5\nms = 2.5\n"
        ))
        .expect("valid");
        assert_eq!(
            d.host_stalls,
            vec![
                Stall {
                    host: "b".into(),
                    tick: 1790,
                    length: Duration::from_millis(40)
                },
                Stall {
                    host: "a".into(),
                    tick: 500,
                    length: Duration::from_micros(2500)
                },
            ]
        );
        let stall = |body: &str| err_of(&format!("{GOOD}\n[[host_stalls]]\n{body}\n"));
        for (body, want) in [
            (
                "host = \"c\"\nat_s = 1.0\nms = 5.0",
                "host_stalls[0].host`: no host named \"c\"",
            ),
            ("at_s = 1.0\nms = 5.0", "host_stalls[0].host`: missing"),
            ("host = \"a\"\nms = 5.0", "host_stalls[0].at_s`: missing"),
            (
                "host = \"a\"\nat_s = 1e9\nms = 5.0",
                "within the scenario's",
            ),
            ("host = \"a\"\nat_s = 1.0", "host_stalls[0].ms`: missing"),
            (
                "host = \"a\"\nat_s = 1.0\nms = 0.0",
                "host_stalls[0].ms`: 0: must be in (0, 10000] ms",
            ),
            (
                "host = \"a\"\nat_s = 1.0\nms = nan",
                "host_stalls[0].ms`: NaN: must be",
            ),
            (
                "host = \"a\"\nat_s = 1.0\nms = 10001.0",
                "host_stalls[0].ms`: 10001: must be",
            ),
            (
                "host = \"a\"\nat_s = 1.0\nms = 5.0\nevery_ms = 3",
                "unknown field",
            ),
        ] {
            let e = stall(body);
            assert!(e.contains(want), "{body}: {e}");
        }
        let e = err_of(&format!(
            "{GOOD}\n[[host_stalls]]\nhost = \"a\"\nat_s = 1.0\nms = 5.0\n\
             [[host_stalls]]\nhost = \"a\"\nat_s = 2.0\nms = 5.0\n"
        ));
        assert!(
            e.contains("host_stalls[1].host`: host \"a\" has a stall already"),
            "{e}"
        );
    }

    #[test]
    fn host_crashes_and_restarts_are_validated_naming_the_entry() {
        let d = load(&format!(
            "{}\n[[host_crashes]]\nhost = \"b\"\nat_s = 2.0\n",
            GOOD.replace("name = \"b\"", "name = \"b\"\nrestart_ms = 250.0")
        ))
        .expect("valid");
        assert_eq!(
            d.host_crashes,
            vec![Crash {
                host: "b".into(),
                tick: 2000
            }]
        );
        assert_eq!(d.hosts[1].restart, Some(Duration::from_millis(250)));
        assert_eq!(
            d.hosts[0].restart, None,
            "a host that dies stays dead by default"
        );
        for (body, want) in [
            (
                "host = \"c\"\nat_s = 1.0",
                "host_crashes[0].host`: no host named \"c\"",
            ),
            ("at_s = 1.0", "host_crashes[0].host`: missing"),
            (
                "host = \"a\"\nat_s = -1.0",
                "host_crashes[0].at_s`: -1: must be",
            ),
            ("host = \"a\"\nat_s = 1.0\nrestart = true", "unknown field"),
        ] {
            let e = err_of(&format!("{GOOD}\n[[host_crashes]]\n{body}\n"));
            assert!(e.contains(want), "{body}: {e}");
        }
        for bad in ["0.0", "-5.0", "60001.0", "nan"] {
            let e =
                err_of(&GOOD.replace("name = \"b\"", &format!("name = \"b\"\nrestart_ms = {bad}")));
            assert!(e.contains("hosts.b.restart_ms`"), "{bad}: {e}");
        }
    }

    #[test]
    fn clock_steering_defaults_on_and_a_skew_is_bounded() {
        let d = load(GOOD).expect("valid");
        assert!(d.steer_clock);
        assert!(d.hosts.iter().all(|h| h.clock_skew_ppm == 0));
        let d = load(
            &format!("steer_clock = false\n{GOOD}")
                .replace("name = \"a\"", "name = \"a\"\nclock_skew_ppm = -400"),
        )
        .expect("valid");
        assert!(!d.steer_clock);
        assert_eq!(d.hosts[0].clock_skew_ppm, -400);
        for bad in ["1001", "-1001"] {
            let e = err_of(&GOOD.replace(
                "name = \"a\"",
                &format!("name = \"a\"\nclock_skew_ppm = {bad}"),
            ));
            assert!(
                e.contains("hosts.a.clock_skew_ppm`: ") && e.contains("-1000..=1000"),
                "{bad}: {e}"
            );
        }
        let e = err_of(&GOOD.replace("name = \"a\"", "name = \"a\"\nclock_skew_ppm = 1.5"));
        assert!(e.contains("clock_skew_ppm"), "{e}");
    }

    #[test]
    fn link_faults_are_validated_and_seeded() {
        let with = |t: &str| format!("{GOOD}\n{t}\n");
        let d = load(&with(
            "[link_faults]\nseed = 7\ndelay_ms = 2.0\nloss = 0.01",
        ))
        .expect("valid");
        let f = d.link_faults.expect("faults");
        assert_eq!((f.seed, f.delay_ns, f.loss), (7, 2_000_000, 0.01));
        let dropped = (0..100_000)
            .filter(|&k| f.drops("frame/1/control", k))
            .count();
        assert!(
            (800..1200).contains(&dropped),
            "about 1 % of 100000: {dropped}"
        );
        let again = (0..100_000)
            .filter(|&k| f.drops("frame/1/control", k))
            .count();
        assert_eq!(dropped, again, "a function of the seed and the tick");
        assert!(!f.stalls(1500), "no stall unless asked");
        let d = load(&with(
            "[link_faults]\nseed = 7\nstall_at_s = 1.5\nstall_ms = 300.0",
        ))
        .expect("valid");
        let f = d.link_faults.expect("faults");
        assert_eq!(
            f.stall,
            Some(LinkStall {
                first: 1500,
                ticks: 300
            })
        );
        assert!(!f.stalls(1499) && f.stalls(1500) && f.stalls(1799) && !f.stalls(1800));
        for (t, want) in [
            ("[link_faults]\ndelay_ms = 2.0", "link_faults.seed"),
            ("[link_faults]\nseed = 1\nloss = 1.0", "link_faults.loss"),
            (
                "[link_faults]\nseed = 1\ndelay_ms = -1.0",
                "link_faults.delay_ms",
            ),
            (
                "[link_faults]\nseed = 1\nstall_at_s = 1.0",
                "link_faults.stall_ms",
            ),
            (
                "[link_faults]\nseed = 1\nstall_ms = 10.0",
                "link_faults.stall_at_s",
            ),
            (
                "[link_faults]\nseed = 1\nstall_at_s = -1.0\nstall_ms = 10.0",
                "link_faults.stall_at_s",
            ),
            (
                "[link_faults]\nseed = 1\nstall_at_s = 1.0\nstall_ms = 0.0",
                "link_faults.stall_ms",
            ),
        ] {
            let e = err_of(&with(t));
            assert!(e.contains(want), "{t}: {e}");
        }
    }

    #[test]
    fn an_unknown_host_is_named_with_the_hosts_there_are() {
        let d = load(GOOD).expect("valid");
        let e = d.host("c").expect_err("no c").to_string();
        assert!(e.contains("\"c\"") && e.contains("\"a\", \"b\""), "{e}");
    }

    #[test]
    fn the_staleness_budget_goes_into_the_scenario_every_host_runs() {
        let text = GOOD.replace(
            "name = \"split\"",
            "name = \"split\"\nstaleness_budget_ticks = 4",
        );
        let d = load(&text).expect("valid");
        let (s, toml_text) = d.effective_scenario().expect("scenario");
        assert_eq!(s.safety.stale_input_ticks, 4);
        assert_eq!(
            Scenario::from_toml(&toml_text)
                .expect("reparses")
                .safety
                .stale_input_ticks,
            4
        );
        let z = GOOD.replace(
            "name = \"split\"",
            "name = \"split\"\nstaleness_budget_ticks = 0",
        );
        assert!(err_of(&z).contains("staleness_budget_ticks"));
    }

    #[test]
    fn the_input_loss_bound_defaults_to_ten_budgets_and_goes_into_every_host() {
        let with = |t: &str| GOOD.replace("name = \"split\"", &format!("name = \"split\"\n{t}"));
        let d = load(GOOD).expect("valid");
        assert_eq!(d.input_loss_ms, 100.0, "ten budgets of 10 ticks at 1 ms");
        let (s, _) = d.effective_scenario().expect("scenario");
        assert_eq!(s.safety.input_loss_ms, Some(100.0));
        let d = load(&with("staleness_budget_ticks = 4\ninput_loss_ms = 30.0")).expect("valid");
        let (s, text) = d.effective_scenario().expect("scenario");
        assert_eq!(
            (s.safety.stale_input_ticks, s.safety.input_loss_ms),
            (4, Some(30.0))
        );
        let again = Scenario::from_toml(&text).expect("reparses");
        assert_eq!(again.safety.input_loss_ms, Some(30.0));
        for (t, want) in [
            (
                "input_loss_ms = 10.0",
                "not more than staleness_budget_ticks (10)",
            ),
            ("input_loss_ms = -1.0", "must be finite and > 0, got -1"),
            ("input_loss_ms = 70000.0", "more than the 65534"),
        ] {
            let e = err_of(&with(t));
            assert!(e.contains("input_loss_ms") && e.contains(want), "{t}: {e}");
        }
    }

    #[test]
    fn edge_bounds_go_into_every_host_and_bad_ones_are_refused_naming_the_entry() {
        let with = |t: &str| format!("{GOOD}\n{t}\n");
        let d = load(&with(
            "[[edges]]\nfrom = 2\nto = 1\nstaleness_budget_ticks = 5\ninput_loss_ms = 60.0",
        ))
        .expect("valid");
        let (s, text) = d.effective_scenario().expect("scenario");
        assert_eq!(s.safety.edge_ticks(2, 1, s.period), (5, 60));
        assert_eq!(
            s.safety.edge_ticks(0, 2, s.period),
            (10, 100),
            "the others keep the deployment's"
        );
        let again = Scenario::from_toml(&text).expect("reparses");
        assert_eq!(again.safety.edges, s.safety.edges);
        // Without its own loss bound an edge takes the deployment's.
        let d = load(&with(
            "[[edges]]\nfrom = 2\nto = 1\nstaleness_budget_ticks = 5",
        ))
        .expect("valid");
        assert_eq!(
            d.effective_scenario()
                .expect("scenario")
                .0
                .safety
                .edge_ticks(2, 1, 1e-3),
            (5, 100)
        );
        for (t, key, why) in [
            ("[[edges]]\nto = 1", "edges[0].from", "missing"),
            (
                "[[edges]]\nfrom = 1\nto = 2",
                "edges[0].from",
                "agent 2 does not listen to agent 1",
            ),
            (
                "[[edges]]\nfrom = 2\nto = 9",
                "edges[0].to",
                "does not exist",
            ),
            (
                "[[edges]]\nfrom = 2\nto = 1\nstaleness_budget_ticks = 0",
                "edges[0].staleness_budget_ticks",
                ">= 1",
            ),
            (
                "[[edges]]\nfrom = 2\nto = 1\nstaleness_budget_ticks = 200",
                "input_loss_ms",
                "not more than edges[0].staleness_budget_ticks (200)",
            ),
            (
                "[[edges]]\nfrom = 2\nto = 1\n[[edges]]\nfrom = 2\nto = 1",
                "edges[1].from",
                "bounded twice",
            ),
        ] {
            let e = err_of(&with(t));
            assert!(e.contains(key) && e.contains(why), "{t}: {e}");
        }
    }
}
