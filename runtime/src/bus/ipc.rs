//! iceoryx2 shared-memory backend (`ipc::Service`).
//!
//! Service names are `armada/<run-id>/<name>`; callers pass
//! `<role>/<id>/<stream>`. Both sides `open_or_create` with the same
//! [`IpcQos`]. Ports are not `Send`: create them in the thread that uses them
//! (one [`IpcBus`] per thread is fine; nodes are cheap).

use std::sync::Once;
use std::sync::atomic::{AtomicU32, Ordering};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::{NodeCleanupFailure, NodeView};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use super::{BusError, Message, Publish, Subscribe};

/// Quality of service of a stream. Whoever creates the service sets it; an
/// opener asking for more than the service offers fails, so all processes of
/// a run use the same values (the default).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IpcQos {
    /// Publishers per stream (one task owns a stream).
    pub max_publishers: usize,
    /// Subscribers per stream (out-neighbours, loggers, `iox2` tools).
    pub max_subscribers: usize,
    /// Samples buffered per subscriber; when full the oldest is overwritten,
    /// so a subscriber that fell behind still finds the newest ticks.
    pub buffer: usize,
    /// The most any subscriber of the service may buffer (>= `buffer`; a
    /// service property, so every opener must agree on it).
    pub max_buffer: usize,
    /// Samples a late-connecting subscriber receives from the past. 1 lets a
    /// subscriber that connected after tick k was sent still find it; stale
    /// ticks are filtered by the tick predicate anyway.
    pub history: usize,
    /// Nodes (processes/threads) that may open the service.
    pub max_nodes: usize,
}

impl Default for IpcQos {
    fn default() -> Self {
        Self {
            max_publishers: 1,
            max_subscribers: 16,
            buffer: 4,
            max_buffer: 4,
            history: 1,
            max_nodes: 32,
        }
    }
}

/// Opens (or creates) the publish-subscribe service `$name` of `$payload`
/// on the bus's node with `$qos` (one builder chain for messages and frames).
macro_rules! open_service {
    ($bus:expr, $name:expr, $qos:expr, $payload:ty) => {{
        let full = $bus.service_name($name);
        let service_name = ServiceName::new(&full).map_err(|e| BusError::InvalidName {
            name: full.clone(),
            reason: format!("{e:?}"),
        })?;
        let factory = $bus
            .node
            .service_builder(&service_name)
            .publish_subscribe::<$payload>()
            .max_publishers($qos.max_publishers)
            .max_subscribers($qos.max_subscribers)
            .subscriber_max_buffer_size($qos.max_buffer.max($qos.buffer))
            .history_size($qos.history)
            .max_nodes($qos.max_nodes)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: full.clone(),
                reason: e.to_string(),
            })?;
        Ok((full, factory))
    }};
}

static LOG_LEVEL: Once = Once::new();
static NODE_COUNTER: AtomicU32 = AtomicU32::new(0);
static DOMAIN: std::sync::OnceLock<Config> = std::sync::OnceLock::new();

/// Puts every iceoryx2 node this process creates from now on, and the
/// dead-node clean-up, into a domain of its own: files named `<prefix>…`
/// under `root` (a directory) instead of iceoryx2's defaults (`iox2_`,
/// `/tmp/iceoryx2/`). Two processes of different domains share no shared
/// memory and see none of each other's nodes or services: the hosts of a
/// deployment rehearsed on one machine each get one. Call it before the
/// first node; a second call with other values is an error.
pub fn set_domain(prefix: &str, root: &str) -> Result<(), BusError> {
    let bad = |what: &str, v: &str, e: String| BusError::Node {
        name: format!("domain {what} {v:?}"),
        reason: e,
    };
    quiet_iceoryx2_logs();
    let mut c = Config::global_config().clone();
    c.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| bad("prefix", prefix, format!("{e:?}")))?;
    let root_path = Path::new(root.as_bytes()).map_err(|e| bad("root", root, format!("{e:?}")))?;
    c.global.set_root_path(&root_path);
    let same = DOMAIN.get_or_init(|| c.clone()) == &c;
    if same {
        Ok(())
    } else {
        Err(bad(
            "prefix",
            prefix,
            "this process is already in another iceoryx2 domain".into(),
        ))
    }
}

/// Removes what the domain of `prefix` and `root` ([`set_domain`]) leaves
/// behind once every node of it is gone: its node-counter segment in
/// `/dev/shm` (iceoryx2 keeps it for the domain's next node) and its root
/// directory. Only files of this user are touched; how many were removed.
/// Call it when no process of the domain runs any more.
pub fn remove_domain(prefix: &str, root: &str) -> u32 {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let mut removed = 0;
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix)
                && e.metadata().is_ok_and(|m| m.uid() == me)
                && std::fs::remove_file(e.path()).is_ok()
            {
                removed += 1;
            }
        }
    }
    if std::fs::remove_dir_all(root).is_ok() {
        removed += 1;
    }
    removed
}

/// The iceoryx2 configuration of this process's domain ([`set_domain`]).
pub fn domain_config() -> &'static Config {
    DOMAIN.get().unwrap_or_else(|| Config::global_config())
}

/// Sets iceoryx2's log level to `Error` once (unless `IOX2_LOG_LEVEL` says
/// otherwise), silencing the "No config file was loaded" warning.
pub fn quiet_iceoryx2_logs() {
    LOG_LEVEL.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}

/// An iceoryx2 node bound to one run id.
#[derive(Debug)]
pub struct IpcBus {
    node: Node<ipc::Service>,
    run_id: String,
}

impl IpcBus {
    /// Creates a node named `armada-<run-id>-<pid>-<n>`.
    pub fn new(run_id: &str) -> Result<Self, BusError> {
        quiet_iceoryx2_logs();
        let n = NODE_COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut name = format!("armada-{run_id}-{}-{n}", std::process::id());
        name.truncate(NodeName::max_len());
        let node_name = NodeName::new(&name).map_err(|e| BusError::Node {
            name: name.clone(),
            reason: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .config(domain_config())
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| BusError::Node {
                name: name.clone(),
                reason: e.to_string(),
            })?;
        restrict_global_segment();
        Ok(Self {
            node,
            run_id: run_id.to_owned(),
        })
    }

    /// The run id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The full service name of `name`: `armada/<run-id>/<name>`.
    pub fn service_name(&self, name: &str) -> String {
        format!("armada/{}/{name}", self.run_id)
    }

    fn service<T: Message + ZeroCopySend>(
        &self,
        name: &str,
        qos: &IpcQos,
    ) -> Result<(String, PortFactory<ipc::Service, T, ()>), BusError> {
        open_service!(self, name, qos, T)
    }

    /// A publisher on `name` with the default QoS.
    pub fn publisher<T: Message + ZeroCopySend>(
        &self,
        name: &str,
    ) -> Result<IpcPublisher<T>, BusError> {
        self.publisher_with_qos(name, &IpcQos::default())
    }

    /// A publisher on `name` with `qos`.
    pub fn publisher_with_qos<T: Message + ZeroCopySend>(
        &self,
        name: &str,
        qos: &IpcQos,
    ) -> Result<IpcPublisher<T>, BusError> {
        let (full, factory) = self.service::<T>(name, qos)?;
        let port = factory
            .publisher_builder()
            .create()
            .map_err(port_error("publisher", &full))?;
        Ok(IpcPublisher {
            port,
            _service: factory,
            name: full,
        })
    }

    /// A subscriber on `name` with the default QoS.
    pub fn subscriber<T: Message + ZeroCopySend>(
        &self,
        name: &str,
    ) -> Result<IpcSubscriber<T>, BusError> {
        self.subscriber_with_qos(name, &IpcQos::default())
    }

    /// A subscriber on `name` with `qos`.
    pub fn subscriber_with_qos<T: Message + ZeroCopySend>(
        &self,
        name: &str,
        qos: &IpcQos,
    ) -> Result<IpcSubscriber<T>, BusError> {
        let (full, factory) = self.service::<T>(name, qos)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create()
            .map_err(port_error("subscriber", &full))?;
        Ok(IpcSubscriber {
            port,
            _service: factory,
            name: full,
        })
    }
}

/// The error of a port that could not be created on `service`.
fn port_error<E: std::fmt::Display>(
    port: &'static str,
    service: &str,
) -> impl FnOnce(E) -> BusError {
    let service = service.to_owned();
    move |e| BusError::Port {
        port,
        service,
        reason: e.to_string(),
    }
}

fn connect_error<E: std::fmt::Debug>(
    port: &'static str,
    service: &str,
) -> impl FnOnce(E) -> BusError {
    let service = service.to_owned();
    move |e| BusError::Connect {
        port,
        service,
        reason: format!("{e:?}"),
    }
}

/// The service of a frame of `T` slots.
type FrameFactory<T> = PortFactory<ipc::Service, [T], ()>;

impl IpcBus {
    fn frame_service<T: Message + ZeroCopySend>(
        &self,
        name: &str,
        qos: &IpcQos,
    ) -> Result<(String, FrameFactory<T>), BusError> {
        open_service!(self, name, qos, [T])
    }

    /// The publisher of a frame: `slots` values of `T` sent as one sample.
    pub fn frame_publisher<T: Message + ZeroCopySend>(
        &self,
        name: &str,
        qos: &IpcQos,
        slots: usize,
    ) -> Result<FramePublisher<T>, BusError> {
        let (full, factory) = self.frame_service::<T>(name, qos)?;
        let port = factory
            .publisher_builder()
            .initial_max_slice_len(slots.max(1))
            .create()
            .map_err(port_error("publisher", &full))?;
        Ok(FramePublisher {
            port,
            _service: factory,
            name: full,
            slots,
        })
    }

    /// A subscriber to a frame service.
    pub fn frame_subscriber<T: Message + ZeroCopySend>(
        &self,
        name: &str,
        qos: &IpcQos,
    ) -> Result<FrameSubscriber<T>, BusError> {
        let (full, factory) = self.frame_service::<T>(name, qos)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create()
            .map_err(port_error("subscriber", &full))?;
        Ok(FrameSubscriber {
            port,
            _service: factory,
            name: full,
        })
    }
}

/// Sending port of a frame service: one loaned sample of `slots` values per
/// send, written straight into shared memory. Not `Send`.
#[derive(Debug)]
pub struct FramePublisher<T: Message + ZeroCopySend> {
    port: Publisher<ipc::Service, [T], ()>,
    _service: PortFactory<ipc::Service, [T], ()>,
    name: String,
    slots: usize,
}

impl<T: Message + ZeroCopySend> FramePublisher<T> {
    /// Full service name.
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// Establishes the connections to every subscriber that exists now, so
    /// the first send does not (iceoryx2 otherwise connects lazily, inside
    /// the first send: shared memory created and mapped in a tick).
    pub fn connect(&self) -> Result<(), BusError> {
        self.port
            .update_connections()
            .map_err(connect_error("publisher", &self.name))
    }

    /// Loans a frame, fills slot i with `fill(i)` in place, and sends it.
    pub fn send_from_fn<F: FnMut(usize) -> T>(&mut self, fill: F) -> Result<(), BusError> {
        let sample = self
            .port
            .loan_slice_uninit(self.slots)
            .map_err(BusError::Loan)?;
        sample.write_from_fn(fill).send().map_err(BusError::Send)?;
        Ok(())
    }
}

/// Receiving port of a frame service. Not `Send`.
#[derive(Debug)]
pub struct FrameSubscriber<T: Message + ZeroCopySend> {
    port: Subscriber<ipc::Service, [T], ()>,
    _service: PortFactory<ipc::Service, [T], ()>,
    name: String,
}

impl<T: Message + ZeroCopySend> FrameSubscriber<T> {
    /// Full service name.
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// Establishes the connections to every publisher that exists now and
    /// maps their data segments, so the first receive does not.
    pub fn connect(&self) -> Result<(), BusError> {
        self.port
            .update_connections()
            .map_err(connect_error("subscriber", &self.name))
    }

    /// Takes the oldest buffered frame and hands its slots, in shared
    /// memory, to `read`.
    pub fn receive_with<R>(&mut self, read: impl FnOnce(&[T]) -> R) -> Result<Option<R>, BusError> {
        let sample = self.port.receive().map_err(BusError::Receive)?;
        Ok(sample.map(|s| read(s.payload())))
    }
}

/// Sending port of an iceoryx2 stream. Not `Send`.
#[derive(Debug)]
pub struct IpcPublisher<T: Message + ZeroCopySend> {
    port: Publisher<ipc::Service, T, ()>,
    _service: PortFactory<ipc::Service, T, ()>,
    name: String,
}

impl<T: Message + ZeroCopySend> IpcPublisher<T> {
    /// Full service name.
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// iceoryx2's id of this publisher port (as `iox2` tools and the
    /// port's shared-memory files name it).
    pub fn port_id(&self) -> u128 {
        self.port.id().value()
    }
}

impl<T: Message + ZeroCopySend> Publish<T> for IpcPublisher<T> {
    fn publish(&mut self, value: &T) -> Result<(), BusError> {
        let sample = self.port.loan_uninit().map_err(BusError::Loan)?;
        sample
            .write_payload(*value)
            .send()
            .map_err(BusError::Send)?;
        Ok(())
    }

    fn publish_with<F: FnOnce(&mut T)>(&mut self, fill: F) -> Result<(), BusError>
    where
        T: Default,
    {
        let sample = self.port.loan_uninit().map_err(BusError::Loan)?;
        let mut sample = sample.write_payload(T::default());
        fill(sample.payload_mut());
        sample.send().map_err(BusError::Send)?;
        Ok(())
    }
}

/// Receiving port of an iceoryx2 stream. Not `Send`.
#[derive(Debug)]
pub struct IpcSubscriber<T: Message + ZeroCopySend> {
    port: Subscriber<ipc::Service, T, ()>,
    _service: PortFactory<ipc::Service, T, ()>,
    name: String,
}

impl<T: Message + ZeroCopySend> IpcSubscriber<T> {
    /// Full service name.
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// iceoryx2's id of this subscriber port (as `iox2` tools and the
    /// port's shared-memory files name it).
    pub fn port_id(&self) -> u128 {
        self.port.id().value()
    }
}

impl<T: Message + ZeroCopySend> Subscribe<T> for IpcSubscriber<T> {
    fn try_recv(&mut self) -> Result<Option<T>, BusError> {
        let sample = self.port.receive().map_err(BusError::Receive)?;
        Ok(sample.map(|s| *s.payload()))
    }
}

/// Outcome of [`cleanup_dead_nodes`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Nodes found alive.
    pub alive: u32,
    /// Dead nodes whose resources were removed.
    pub cleaned: u32,
    /// Dead nodes another process cleaned (or is cleaning) at the same time.
    pub cleaned_elsewhere: u32,
    /// Dead nodes that could not be cleaned (permissions, version mismatch).
    pub failed: u32,
    /// The last reason a dead node could not be cleaned.
    pub last_failure: Option<NodeCleanupFailure>,
    /// Nodes that could not be inspected.
    pub inaccessible: u32,
    /// Abandoned segments removed first (see [`cleanup_dead_nodes`]).
    pub abandoned_segments: u32,
    /// Connections removed after the dead nodes because neither of their
    /// two ports exists any more (see [`cleanup_dead_nodes`]).
    pub orphan_connections: u32,
    /// Tags that dead nodes never finished creating, removed before their
    /// nodes were cleaned (see [`cleanup_dead_nodes`]).
    pub unfinished_tags: u32,
}

/// Removes the shared-memory resources of iceoryx2 nodes whose process died
/// (e.g. after `kill -9`), so a new run starts clean. Call at start, and
/// when a run ends after processes of it died.
///
/// iceoryx2 0.10 creates a segment write-only and empty, then sizes and
/// initialises it and makes it readable. A process killed in between (say
/// during start-up) leaves an empty write-only segment, and opening it, as
/// removing the dead node's resources does, waits for its size forever.
/// Such segments of this user that are still empty and write-only after
/// [`ABANDONED_AFTER`] (a live creator sizes its segment within
/// microseconds) are removed first.
///
/// A connection between two ports lives in `/dev/shm` until one of its
/// ports removes it. A process killed while its ports connected to those of
/// a process that was stopping can leave one that neither port's cleanup
/// lists. After the dead nodes, connections of this user whose sender and
/// receiver both have no port tag in any node (every port creates its tag
/// first and removes it last) are removed too.
///
/// A node's port and service tags are files that iceoryx2 creates
/// read-write and makes read-only once written; its listing skips a tag
/// still read-write, as one being created. A process killed in between
/// leaves such a tag in its node's directory, which then never empties:
/// the dead node's cleanup fails at every start and its directory stays.
/// A dead node's process can finish no tag, so its read-write tags are
/// removed before its cleanup.
pub fn cleanup_dead_nodes() -> Result<CleanupReport, BusError> {
    cleanup_dead_nodes_until(&std::sync::atomic::AtomicBool::new(false))
}

/// [`cleanup_dead_nodes`], giving up between two nodes once `stop` is set
/// (a run asked to stop during start-up ends within its second; what is
/// left is cleaned at the next start).
pub fn cleanup_dead_nodes_until(
    stop: &std::sync::atomic::AtomicBool,
) -> Result<CleanupReport, BusError> {
    quiet_iceoryx2_logs();
    let mut report = CleanupReport {
        abandoned_segments: remove_abandoned_segments(),
        ..CleanupReport::default()
    };
    Node::<ipc::Service>::list(domain_config(), |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => {
                report.unfinished_tags += remove_unfinished_tags(domain_config(), view.id());
                match view.try_remove_stale_resources() {
                    Ok(()) => report.cleaned += 1,
                    Err(
                        NodeCleanupFailure::ResourcesAlreadyCleanedUp
                        | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
                    ) => report.cleaned_elsewhere += 1,
                    Err(e) => {
                        report.failed += 1;
                        report.last_failure = Some(e);
                    }
                }
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.inaccessible += 1,
        }
        if stop.load(Ordering::Relaxed) {
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    })
    .map_err(|e| BusError::Cleanup(format!("{e:?}")))?;
    if !stop.load(Ordering::Relaxed) {
        report.orphan_connections = remove_orphan_connections(domain_config());
    }
    Ok(report)
}

/// The text of an iceoryx2 file name or path.
fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Removes the tags in dead node `id`'s directory that are still
/// read-write, i.e. never finished (see [`cleanup_dead_nodes`]); how many.
/// Call only for a node whose monitor says it is dead.
fn remove_unfinished_tags(config: &Config, id: &UniqueNodeId) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    let g = &config.global;
    let (prefix, port, service) = (
        text(g.prefix.as_bytes()),
        text(g.node.port_tag_suffix.as_bytes()),
        text(g.node.service_tag_suffix.as_bytes()),
    );
    // The directory is named by the id's value in decimal; it displays in hex.
    let Ok(value) = u128::from_str_radix(&id.to_string(), 16) else {
        return 0;
    };
    let dir = std::path::Path::new(&text(g.node_dir().as_bytes())).join(value.to_string());
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let is_tag =
            name.starts_with(&prefix) && (name.ends_with(&port) || name.ends_with(&service));
        let unfinished = e
            .metadata()
            .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o777 == 0o600);
        if is_tag && unfinished && std::fs::remove_file(e.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// Ids of every port that has a tag in a node of `config`'s domain, dead or
/// alive (`<node dir>/<node id>/<prefix><port id><port tag suffix>`).
fn tagged_ports(config: &Config) -> std::collections::HashSet<u128> {
    let g = &config.global;
    let (prefix, suffix) = (
        text(g.prefix.as_bytes()),
        text(g.node.port_tag_suffix.as_bytes()),
    );
    let Ok(nodes) = std::fs::read_dir(text(g.node_dir().as_bytes())) else {
        return Default::default();
    };
    nodes
        .flatten()
        .filter(|n| n.file_type().is_ok_and(|t| t.is_dir()))
        .filter_map(|n| std::fs::read_dir(n.path()).ok())
        .flat_map(|tags| tags.flatten())
        .filter_map(|t| {
            let name = t.file_name().to_string_lossy().into_owned();
            name.strip_prefix(&prefix)?
                .strip_suffix(&suffix)?
                .parse()
                .ok()
        })
        .collect()
}

/// Removes this user's connections of `config`'s domain under `/dev/shm`
/// (`<prefix><service hash>_<sender id>_<receiver id><connection suffix>`)
/// whose two ports have no tag (see [`cleanup_dead_nodes`]); how many.
fn remove_orphan_connections(config: &Config) -> u32 {
    use std::os::unix::fs::MetadataExt;
    let g = &config.global;
    let (prefix, suffix) = (
        text(g.prefix.as_bytes()),
        text(g.service.connection_suffix.as_bytes()),
    );
    let ports = |name: &str| -> Option<(u128, u128)> {
        let mut ids = name
            .strip_prefix(&prefix)?
            .strip_suffix(&suffix)?
            .rsplitn(3, '_');
        let (r, s) = (ids.next()?, ids.next()?);
        Some((s.parse().ok()?, r.parse().ok()?))
    };
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return 0;
    };
    let connections: Vec<(std::path::PathBuf, (u128, u128))> = dir
        .flatten()
        .filter(|e| e.metadata().is_ok_and(|m| m.uid() == me))
        .filter_map(|e| Some((e.path(), ports(&e.file_name().to_string_lossy())?)))
        .collect();
    if connections.is_empty() {
        return 0;
    }
    // Tags are read after the connections: a port that connected since has
    // its tag by now.
    let tagged = tagged_ports(config);
    let mut removed = 0;
    for (path, (sender, receiver)) in connections {
        if !tagged.contains(&sender)
            && !tagged.contains(&receiver)
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// How long an empty, write-only iceoryx2 segment must stay so to count as
/// abandoned by a creator that died.
pub const ABANDONED_AFTER: std::time::Duration = std::time::Duration::from_millis(100);

/// Removes this user's iceoryx2 segments under `/dev/shm` that are empty and
/// write-only now and still after [`ABANDONED_AFTER`] (see
/// [`cleanup_dead_nodes`]); how many. Waits only when there is one.
fn remove_abandoned_segments() -> u32 {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let abandoned = |m: &std::fs::Metadata| m.uid() == me && m.len() == 0 && m.mode() & 0o400 == 0;
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return 0;
    };
    let candidates: Vec<(std::path::PathBuf, u64)> = dir
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("iox2_"))
        .filter_map(|e| {
            let m = e.metadata().ok()?;
            abandoned(&m).then(|| (e.path(), m.ino()))
        })
        .collect();
    if candidates.is_empty() {
        return 0;
    }
    std::thread::sleep(ABANDONED_AFTER);
    let mut removed = 0;
    for (path, ino) in candidates {
        if let Ok(m) = std::fs::symlink_metadata(&path)
            && m.ino() == ino
            && abandoned(&m)
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// iceoryx2 0.10 creates its per-domain node counter in `/dev/shm` with mode
/// 0666 (its global management segment, opened with global access and no
/// option to turn that off). Every Armada process runs as one user, so the
/// segment is made owner-only (0600) once the node exists: no other user can
/// write into the domain's shared memory. Segments of other owners are left
/// alone.
fn restrict_global_segment() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    for entry in dir.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with("iox2_") && name.ends_with(".global_mgmt")) {
            continue;
        }
        if let Ok(meta) = entry.metadata()
            && meta.uid() == me
            && meta.mode() & 0o077 != 0
        {
            let _ = std::fs::set_permissions(entry.path(), std::fs::Permissions::from_mode(0o600));
        }
    }
}
