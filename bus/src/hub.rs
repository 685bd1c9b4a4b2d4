//! The hub: a socketcand-compatible TCP server that forwards every frame a
//! client sends to all the other clients, whatever channel each opened.
//!
//! It exists so that the multi-process system runs without kernel CAN and so
//! that python-can's `socketcand` interface can join the bus (docs/ARCHITECTURE.md, "Processes").
//!
//! Guarantees:
//! - Binds [`DEFAULT_LISTEN`] (127.0.0.1:29536) unless told otherwise, and
//!   warns when the address is not loopback (there is no authentication).
//! - The handshake is what python-can expects byte for byte: `< hi >` alone
//!   on connect, `< ok >` alone after `< open CH >` and after `< rawmode >`.
//!   No frame is forwarded to a client before its rawmode `< ok >`, nor until
//!   the client has spoken (any message) or [`HubConfig::join_grace`] has
//!   passed, so that a frame never shares a read with that `< ok >`.
//! - socketcand's BCM mode, as a receive filter: a client that sends a BCM
//!   command after `< open CH >` instead of `< rawmode >` (or nothing within
//!   [`HubConfig::handshake_timeout`]) is in BCM mode and receives only the
//!   identifiers it subscribed to (`< subscribe 0 0 ID >`, `< unsubscribe ID >`;
//!   a throttle interval other than zero is answered `< error … >` and not
//!   subscribed). `< rawmode >` and `< bcmmode >` switch at any time,
//!   answered `< ok >` in order with the frames. A subscription takes effect
//!   for every frame the hub reads after it, from any client (one router).
//! - Frames reach the other clients in the order the hub received them, each
//!   stamped once with the hub's clock.
//! - A client that sends garbage or an unexpected message, or disconnects, is
//!   dropped without disturbing the others. A client that does not read has a
//!   bounded queue ([`HubConfig::client_queue`]); what does not fit is dropped
//!   for that client only and counted ([`HubStats::frames_dropped`]).
//! - With [`HubConfig::candump`], every forwarded frame is written to a
//!   candump `-L` log (interface field = the sender's channel name), flushed
//!   every 20 ms ([`LOG_FLUSH_EVERY`]) and at shutdown; with
//!   [`HubConfig::pcapng`], to a pcapng capture for Wireshark as well
//!   ([`protocol::pcapng`]: one interface per channel name), written the same
//!   way. The log thread formats both; the router only hands it the frame.
//! - With [`HubConfig::faults`] the hub drops, delays, duplicates or reorders
//!   a seeded share of the frames, or cuts one client off
//!   ([`crate::hub_faults`]); without it no injector exists and each frame
//!   takes the path above unchanged.
//!
//! Does not do: BCM mode's cyclic send jobs (`add`, `update`, `delete`),
//! content filters (`filter`, `muxfilter`), throttled subscriptions, error
//! frames to BCM-mode clients; the control and isotp modes; the UDP
//! discovery beacon.

use std::collections::BTreeSet;
use std::future::Future;
use std::io::{self, Write};
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use bytes::Bytes;
use protocol::candump::LogLine;
use protocol::{CanId, Frame};
use tokio::io::AsyncWriteExt;
use tokio::net::tcp::OwnedWriteHalf;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinSet;

use crate::ReceiveFilter;
use crate::codec::{Decoder, Message};
use crate::hub_faults::{FaultConfig, FaultCounters, FaultInjector, Pending};
use crate::socketcand::read_message;
use crate::spec::valid_interface;

/// 127.0.0.1:29536, socketcand's port on loopback.
pub const DEFAULT_LISTEN: SocketAddr = SocketAddr::V4(SocketAddrV4::new(
    Ipv4Addr::LOCALHOST,
    crate::spec::SOCKETCAND_DEFAULT_PORT,
));

/// How the hub runs.
#[derive(Debug, Clone)]
pub struct HubConfig {
    /// Address to listen on.
    pub listen: SocketAddr,
    /// Write a candump `-L` log of every forwarded frame here (truncated at start).
    pub candump: Option<PathBuf>,
    /// Write a pcapng capture (LINKTYPE_CAN_SOCKETCAN) of every forwarded
    /// frame here (truncated at start).
    pub pcapng: Option<PathBuf>,
    /// Messages queued per client before frames for it are dropped.
    pub client_queue: usize,
    /// How long after its rawmode `< ok >` a silent client starts receiving.
    pub join_grace: Duration,
    /// Time allowed for a client's handshake.
    pub handshake_timeout: Duration,
    /// Faults to inject (none by default).
    pub faults: FaultConfig,
}

impl Default for HubConfig {
    fn default() -> HubConfig {
        HubConfig {
            listen: DEFAULT_LISTEN,
            candump: None,
            pcapng: None,
            client_queue: 4096,
            join_grace: Duration::from_millis(100),
            handshake_timeout: Duration::from_secs(10),
            faults: FaultConfig::default(),
        }
    }
}

/// Counters of a hub.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HubStats {
    /// TCP connections accepted.
    pub clients_accepted: u64,
    /// Clients currently forwarding (handshake done).
    pub clients_active: u64,
    /// Clients dropped for garbage, an unexpected message or a failed handshake.
    pub clients_refused: u64,
    /// Frames received from clients (and forwarded).
    pub frames_forwarded: u64,
    /// Copies delivered to clients' queues.
    pub frames_delivered: u64,
    /// Copies dropped because a client's queue was full.
    pub frames_dropped: u64,
    /// Frames written to the candump log or the pcapng capture (each
    /// frame counted once).
    pub frames_logged: u64,
    /// What the fault injection did ([`HubConfig::faults`]).
    pub faults: FaultCounters,
}

/// Why the hub could not start or lost its log.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HubError {
    /// The listen address could not be bound.
    #[error("hub cannot listen on {addr}: {error}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// What the system said.
        error: io::Error,
    },
    /// The fault configuration is out of range.
    #[error(transparent)]
    Faults(#[from] crate::hub_faults::FaultConfigError),
    /// The candump log or the pcapng capture could not be created or written.
    #[error("hub log {path:?}: {error}")]
    Log {
        /// The log file.
        path: PathBuf,
        /// What the system said.
        error: io::Error,
    },
}

/// A bound hub, not yet running.
#[derive(Debug)]
pub struct Hub {
    listener: TcpListener,
    config: HubConfig,
    log: Logs,
    counters: Arc<Counters>,
}

/// The hub's open log files, with their paths (for errors).
#[derive(Debug, Default)]
struct Logs {
    candump: Option<(PathBuf, std::fs::File)>,
    pcapng: Option<(PathBuf, std::fs::File)>,
}

/// A forwarded frame on its way to the log thread.
#[derive(Debug)]
struct LogRecord {
    timestamp: Duration,
    channel: String,
    frame: Frame,
}

/// A hub running in a task of its own.
#[derive(Debug)]
pub struct HubHandle {
    addr: SocketAddr,
    counters: Arc<Counters>,
    stop: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<HubStats, HubError>>,
}

impl Hub {
    /// Bind the listen address and create the log file.
    pub async fn bind(config: HubConfig) -> Result<Hub, HubError> {
        config.faults.validate()?;
        let listener = TcpListener::bind(config.listen)
            .await
            .map_err(|error| HubError::Bind {
                addr: config.listen,
                error,
            })?;
        if !config.listen.ip().is_loopback() {
            tracing::warn!(
                addr = %config.listen,
                "hub listens on a non-loopback address: anyone who can reach it can read and write the bus"
            );
        }
        let create = |path: &Option<PathBuf>| -> Result<_, HubError> {
            path.as_ref()
                .map(|path| {
                    std::fs::File::create(path)
                        .map(|f| (path.clone(), f))
                        .map_err(|error| HubError::Log {
                            path: path.clone(),
                            error,
                        })
                })
                .transpose()
        };
        let log = Logs {
            candump: create(&config.candump)?,
            pcapng: create(&config.pcapng)?,
        };
        Ok(Hub {
            listener,
            config,
            log,
            counters: Arc::default(),
        })
    }

    /// The address actually bound (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.listener.local_addr().unwrap_or(self.config.listen)
    }

    /// Counters so far.
    pub fn stats(&self) -> HubStats {
        self.counters.snapshot()
    }

    /// Run in a task of its own; stop it with [`HubHandle::shutdown`].
    pub fn spawn(self) -> HubHandle {
        let addr = self.local_addr();
        let counters = self.counters.clone();
        let (stop, stopped) = oneshot::channel();
        let task = tokio::spawn(self.run_until(async move {
            // A dropped handle stops the hub too.
            let _ = stopped.await;
        }));
        HubHandle {
            addr,
            counters,
            stop,
            task,
        }
    }

    /// Serve until `shutdown` completes; then drop every client, flush and
    /// close the log, and return the final counters.
    pub async fn run_until(self, shutdown: impl Future<Output = ()>) -> Result<HubStats, HubError> {
        let Hub {
            listener,
            config,
            log,
            counters,
        } = self;
        tracing::info!(addr = %listener.local_addr().unwrap_or(config.listen), "hub listening");
        let (log_tx, log_thread) = if log.candump.is_some() || log.pcapng.is_some() {
            // 20 ms of frames at well over 100 000 frames a second.
            let (tx, rx) = mpsc::channel::<LogRecord>(1 << 16);
            let path = log
                .candump
                .as_ref()
                .or(log.pcapng.as_ref())
                .map(|(p, _)| p.clone())
                .unwrap_or_default();
            let counters = counters.clone();
            let thread = std::thread::Builder::new()
                .name("hub-log".into())
                .spawn(move || write_log(log, rx, &counters))
                .map_err(|error| HubError::Log { path, error })?;
            (Some(tx), Some(thread))
        } else {
            (None, None)
        };
        let (router_tx, router_rx) = mpsc::channel(4096);
        let injector = config
            .faults
            .is_active()
            .then(|| FaultInjector::new(config.faults.clone()));
        if injector.is_some() {
            tracing::warn!(faults = ?config.faults, "hub injects faults");
        }
        let router = tokio::spawn(route(router_rx, log_tx, counters.clone(), injector));
        let mut clients = JoinSet::new();
        let mut next_id = 0u64;
        tokio::pin!(shutdown);
        loop {
            tokio::select! {
                () = &mut shutdown => break,
                accepted = listener.accept() => match accepted {
                    Ok((stream, peer)) => {
                        next_id += 1;
                        counters.clients_accepted.fetch_add(1, Ordering::Relaxed);
                        let client = Client {
                            id: next_id,
                            peer,
                            router: router_tx.clone(),
                            config: config.clone(),
                            counters: counters.clone(),
                        };
                        clients.spawn(client.serve(stream));
                    }
                    Err(error) => {
                        // Out of descriptors and the like: wait a little, go on.
                        tracing::warn!("hub accept failed: {error}");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                    }
                },
                Some(_) = clients.join_next(), if !clients.is_empty() => {}
            }
        }
        tracing::info!("hub shutting down");
        clients.shutdown().await;
        drop(router_tx);
        // The router ends once every client's sender is gone; it drops the
        // log sender, which ends the log thread after a final flush.
        let _ = router.await;
        if let Some(thread) = log_thread {
            let joined = tokio::task::spawn_blocking(move || thread.join()).await;
            match joined {
                Ok(Ok(Ok(()))) => {}
                Ok(Ok(Err(e))) => return Err(e),
                _ => {
                    return Err(HubError::Log {
                        path: config
                            .candump
                            .clone()
                            .or(config.pcapng.clone())
                            .unwrap_or_default(),
                        error: io::Error::other("log writer thread panicked"),
                    });
                }
            }
        }
        Ok(counters.snapshot())
    }
}

impl HubHandle {
    /// The address the hub listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Counters so far.
    pub fn stats(&self) -> HubStats {
        self.counters.snapshot()
    }

    /// Stop the hub; returns once every client is dropped and the log is
    /// flushed and closed.
    pub async fn shutdown(self) -> Result<HubStats, HubError> {
        let _ = self.stop.send(());
        match self.task.await {
            Ok(result) => result,
            Err(join) => Err(HubError::Log {
                path: PathBuf::new(),
                error: io::Error::other(format!("hub task failed: {join}")),
            }),
        }
    }
}

#[derive(Debug, Default)]
struct Counters {
    clients_accepted: AtomicU64,
    clients_active: AtomicU64,
    clients_refused: AtomicU64,
    frames_forwarded: AtomicU64,
    frames_delivered: AtomicU64,
    frames_dropped: AtomicU64,
    frames_logged: AtomicU64,
    faults: std::sync::Mutex<FaultCounters>,
}

impl Counters {
    fn snapshot(&self) -> HubStats {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        HubStats {
            clients_accepted: get(&self.clients_accepted),
            clients_active: get(&self.clients_active),
            clients_refused: get(&self.clients_refused),
            frames_forwarded: get(&self.frames_forwarded),
            frames_delivered: get(&self.frames_delivered),
            frames_dropped: get(&self.frames_dropped),
            frames_logged: get(&self.frames_logged),
            faults: self.faults.lock().map(|f| *f).unwrap_or_default(),
        }
    }
}

/// What client tasks tell the router.
#[derive(Debug)]
enum ToRouter {
    /// Start forwarding to this client's queue, what `filter` lets through.
    Join {
        id: u64,
        queue: mpsc::Sender<Bytes>,
        filter: ReceiveFilter,
    },
    /// A BCM-mode command or mode switch of client `id` (answered, where
    /// socketcand answers, through its queue in order with the frames).
    Filter { id: u64, change: FilterChange },
    /// Stop forwarding to it.
    Leave { id: u64 },
    /// A frame from client `from`, on its channel, received at `at`.
    Frame {
        from: u64,
        channel: Arc<str>,
        frame: Frame,
        at: Duration,
    },
    /// Answer `< echo >` through the client's queue (after its Join).
    Echo { id: u64 },
    /// Answer `< error TEXT >` through the client's queue.
    Refuse { id: u64, text: String },
}

struct Slot {
    id: u64,
    queue: mpsc::Sender<Bytes>,
    dropped: u64,
    filter: ReceiveFilter,
}

/// A change of a client's filter: rawmode is [`ReceiveFilter::All`], BCM
/// mode [`ReceiveFilter::Only`] its subscriptions.
#[derive(Debug)]
enum FilterChange {
    /// `< rawmode >`: everything, answered `< ok >`.
    RawMode,
    /// `< bcmmode >`: back to BCM mode with no subscription, answered `< ok >`.
    BcmMode,
    Subscribe(CanId),
    Unsubscribe(CanId),
}

/// The one task that owns the forwarding table: a single order for all
/// frames. With an injector, every frame passes through it first and the
/// router also wakes when a held frame is due.
async fn route(
    mut rx: mpsc::Receiver<ToRouter>,
    log: Option<mpsc::Sender<LogRecord>>,
    counters: Arc<Counters>,
    mut injector: Option<FaultInjector>,
) {
    let mut table = Table {
        slots: Vec::new(),
        log,
        counters,
    };
    let echo = Bytes::from(Message::Echo.to_bytes());
    let ok = Bytes::from(Message::Ok.to_bytes());
    let started = tokio::time::Instant::now();
    let mut released: Vec<Pending> = Vec::new();
    loop {
        let due = injector
            .as_ref()
            .and_then(FaultInjector::poll_timeout)
            .map(|d| started + d);
        let msg = match due {
            // nothing held (always so without faults): just the next message
            None => match rx.recv().await {
                Some(m) => m,
                None => break,
            },
            Some(t) => tokio::select! {
                m = rx.recv() => match m {
                    Some(m) => m,
                    None => break,
                },
                () = tokio::time::sleep_until(t) => {
                    if let Some(inj) = injector.as_mut() {
                        inj.on_timeout(started.elapsed(), &mut released);
                        table.forward_all(&mut released, Some(inj), started.elapsed()).await;
                    }
                    continue;
                }
            },
        };
        match msg {
            ToRouter::Join { id, queue, filter } => {
                table.slots.push(Slot {
                    id,
                    queue,
                    dropped: 0,
                    filter,
                });
                table.active();
            }
            ToRouter::Refuse { id, text } => {
                if let Some(s) = table.slots.iter().find(|s| s.id == id) {
                    let _ = s
                        .queue
                        .try_send(Bytes::from(Message::Error { text }.to_bytes()));
                }
            }
            ToRouter::Filter { id, change } => {
                if let Some(s) = table.slots.iter_mut().find(|s| s.id == id) {
                    let answer = match change {
                        FilterChange::RawMode => {
                            s.filter = ReceiveFilter::All;
                            true
                        }
                        FilterChange::BcmMode => {
                            s.filter = ReceiveFilter::Only(BTreeSet::new());
                            true
                        }
                        FilterChange::Subscribe(cob) => {
                            if let ReceiveFilter::Only(ids) = &mut s.filter {
                                ids.insert(cob);
                            }
                            false
                        }
                        FilterChange::Unsubscribe(cob) => {
                            if let ReceiveFilter::Only(ids) = &mut s.filter {
                                ids.remove(&cob);
                            }
                            false
                        }
                    };
                    if answer {
                        let _ = s.queue.try_send(ok.clone());
                    }
                }
            }
            ToRouter::Leave { id } => {
                table.slots.retain(|s| s.id != id);
                table.active();
            }
            ToRouter::Echo { id } => {
                let cut = injector
                    .as_ref()
                    .is_some_and(|i| i.is_cut(id, started.elapsed()));
                if let Some(s) = table.slots.iter().find(|s| s.id == id && !cut) {
                    let _ = s.queue.try_send(echo.clone());
                }
            }
            ToRouter::Frame {
                from,
                channel,
                frame,
                at,
            } => match injector.as_mut() {
                None => {
                    table
                        .forward(from, &channel, frame, at, None, Duration::ZERO)
                        .await
                }
                Some(inj) => {
                    let now = started.elapsed();
                    inj.on_frame(
                        now,
                        Pending {
                            from,
                            channel,
                            frame,
                        },
                        &mut released,
                    );
                    table.forward_all(&mut released, Some(inj), now).await;
                }
            },
        }
    }
    if let Some(inj) = injector.as_mut() {
        inj.flush(&mut released);
        let now = started.elapsed();
        table.forward_all(&mut released, Some(inj), now).await;
    }
}

/// The forwarding table and where frames are counted and logged.
struct Table {
    slots: Vec<Slot>,
    log: Option<mpsc::Sender<LogRecord>>,
    counters: Arc<Counters>,
}

impl Table {
    fn active(&self) {
        self.counters
            .clients_active
            .store(self.slots.len() as u64, Ordering::Relaxed);
    }

    /// Forward frames the injector released, stamped now.
    async fn forward_all(
        &mut self,
        released: &mut Vec<Pending>,
        injector: Option<&mut FaultInjector>,
        now: Duration,
    ) {
        let injector = injector.map(|i| &*i);
        for p in released.drain(..) {
            let at = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .unwrap_or_default();
            self.forward(p.from, &p.channel, p.frame, at, injector, now)
                .await;
        }
        if let Some(inj) = injector
            && let Ok(mut c) = self.counters.faults.lock()
        {
            *c = inj.counters();
        }
    }

    /// Log `frame` and put it in every other client's queue (not a cut one's).
    async fn forward(
        &mut self,
        from: u64,
        channel: &str,
        frame: Frame,
        at: Duration,
        injector: Option<&FaultInjector>,
        now: Duration,
    ) {
        let counters = &self.counters;
        counters.frames_forwarded.fetch_add(1, Ordering::Relaxed);
        if let Some(tx) = &self.log {
            let record = LogRecord {
                timestamp: at,
                channel: channel.to_string(),
                frame,
            };
            if tx.send(record).await.is_err() {
                tracing::error!("candump log writer stopped; no longer logging");
                self.log = None;
            }
        }
        let bytes = Bytes::from(
            Message::Frame {
                frame,
                timestamp: at,
            }
            .to_bytes(),
        );
        for slot in self
            .slots
            .iter_mut()
            .filter(|s| s.id != from && s.filter.accepts(frame.id()))
        {
            if injector.is_some_and(|i| i.is_cut(slot.id, now)) {
                continue;
            }
            match slot.queue.try_send(bytes.clone()) {
                Ok(()) => {
                    counters.frames_delivered.fetch_add(1, Ordering::Relaxed);
                }
                Err(mpsc::error::TrySendError::Full(_)) => {
                    counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
                    slot.dropped += 1;
                    if slot.dropped.is_power_of_two() {
                        tracing::warn!(
                            client = slot.id,
                            dropped = slot.dropped,
                            "client does not keep up; frames for it dropped"
                        );
                    }
                }
                // The client is leaving; its Leave follows.
                Err(mpsc::error::TrySendError::Closed(_)) => {}
            }
        }
    }
}

/// How often the log thread writes and flushes what has come.
const LOG_FLUSH_EVERY: Duration = Duration::from_millis(20);

/// The log thread: every [`LOG_FLUSH_EVERY`], write the lines that have come
/// and flush; at the end (every sender gone) the rest, then sync. It never
/// waits on the channel: a thread blocked there would be woken for each
/// frame, tens of thousands of times a second in a fast-pace run.
fn write_log(
    logs: Logs,
    mut rx: mpsc::Receiver<LogRecord>,
    counters: &Counters,
) -> Result<(), HubError> {
    let fail = |path: &PathBuf| {
        let path = path.clone();
        move |error| HubError::Log { path, error }
    };
    let open = |l: Option<(PathBuf, std::fs::File)>| {
        l.map(|(p, f)| (p, io::BufWriter::with_capacity(64 * 1024, f)))
    };
    let mut candump = open(logs.candump);
    let mut pcapng = open(logs.pcapng);
    let (mut encoder, header) = protocol::pcapng::Encoder::new();
    let mut bytes = Vec::with_capacity(64 * 1024);
    if let Some((path, out)) = pcapng.as_mut() {
        out.write_all(&header).map_err(fail(path))?;
    }
    let flush = |candump: &mut Option<(PathBuf, io::BufWriter<std::fs::File>)>,
                 pcapng: &mut Option<(PathBuf, io::BufWriter<std::fs::File>)>,
                 bytes: &mut Vec<u8>|
     -> Result<(), HubError> {
        if let Some((path, out)) = pcapng.as_mut() {
            out.write_all(bytes).map_err(fail(path))?;
            out.flush().map_err(fail(path))?;
        }
        bytes.clear();
        if let Some((path, out)) = candump.as_mut() {
            out.flush().map_err(fail(path))?;
        }
        Ok(())
    };
    loop {
        let mut wrote = false;
        loop {
            match rx.try_recv() {
                Ok(r) => {
                    if let Some((path, out)) = candump.as_mut() {
                        let line = LogLine {
                            timestamp: r.timestamp,
                            interface: r.channel.clone(),
                            frame: r.frame,
                            direction: None,
                        };
                        writeln!(out, "{line}").map_err(fail(path))?;
                    }
                    if pcapng.is_some() {
                        encoder.frame(&mut bytes, &r.channel, r.timestamp, &r.frame);
                    }
                    counters.frames_logged.fetch_add(1, Ordering::Relaxed);
                    wrote = true;
                }
                Err(mpsc::error::TryRecvError::Empty) => break,
                Err(mpsc::error::TryRecvError::Disconnected) => {
                    flush(&mut candump, &mut pcapng, &mut bytes)?;
                    for (path, out) in [candump.as_ref(), pcapng.as_ref()].into_iter().flatten() {
                        out.get_ref().sync_data().map_err(fail(path))?;
                    }
                    return Ok(());
                }
            }
        }
        if wrote {
            flush(&mut candump, &mut pcapng, &mut bytes)?;
        }
        std::thread::sleep(LOG_FLUSH_EVERY);
    }
}

struct Client {
    id: u64,
    peer: SocketAddr,
    router: mpsc::Sender<ToRouter>,
    config: HubConfig,
    counters: Arc<Counters>,
}

/// Why a client was dropped.
#[derive(Debug, thiserror::Error)]
enum End {
    #[error("{0}")]
    Io(#[from] io::Error),
    #[error("{0}")]
    Protocol(String),
    #[error("disconnected")]
    Eof,
    #[error("handshake timed out")]
    Timeout,
}

impl Client {
    async fn serve(self, stream: TcpStream) {
        let id = self.id;
        let peer = self.peer;
        match self.run(stream).await {
            Ok(()) | Err(End::Eof) => tracing::info!(client = id, %peer, "client left"),
            Err(End::Io(e)) => tracing::info!(client = id, %peer, "client connection lost: {e}"),
            Err(e) => tracing::warn!(client = id, %peer, "client dropped: {e}"),
        }
    }

    async fn run(self, stream: TcpStream) -> Result<(), End> {
        let _ = stream.set_nodelay(true);
        let (mut rd, mut wr) = stream.into_split();
        let mut decoder = Decoder::new();
        let handshake = tokio::time::timeout(
            self.config.handshake_timeout,
            self.handshake(&mut rd, &mut wr, &mut decoder),
        )
        .await;
        let refused = || {
            self.counters
                .clients_refused
                .fetch_add(1, Ordering::Relaxed);
        };
        let channel = match handshake {
            Ok(Ok(channel)) => channel,
            Ok(Err(e)) => {
                if !matches!(e, End::Eof | End::Io(_)) {
                    refused();
                }
                return Err(e);
            }
            Err(_) => {
                refused();
                return Err(End::Timeout);
            }
        };
        // rawmode, or BCM mode with the first command (socketcand's default
        // mode after `< open >`; a client silent until the timeout is in BCM
        // mode without subscriptions).
        let start =
            match tokio::time::timeout(self.config.handshake_timeout, next(&mut rd, &mut decoder))
                .await
            {
                Ok(Ok(Message::RawMode)) => {
                    wr.write_all(&Message::Ok.to_bytes()).await?;
                    Start::Raw
                }
                Ok(Ok(first)) => Start::Bcm(Some(first)),
                Ok(Err(e)) => {
                    if !matches!(e, End::Eof | End::Io(_)) {
                        refused();
                    }
                    return Err(e);
                }
                Err(_) => Start::Bcm(None),
            };
        let mode = match start {
            Start::Raw => "rawmode",
            Start::Bcm(_) => "BCM mode",
        };
        tracing::info!(client = self.id, peer = %self.peer, %channel, "client in {mode}");
        let (queue, queued) = mpsc::channel(self.config.client_queue.max(1));
        let writer = tokio::spawn(write_queue(wr, queued));
        let result = self
            .forward(&mut rd, &mut decoder, channel, queue, start)
            .await;
        if let Err(End::Protocol(_)) = &result {
            refused();
        }
        let _ = self.router.send(ToRouter::Leave { id: self.id }).await;
        writer.abort();
        result
    }

    /// `< hi >`, `< open CH >` → `< ok >`, written alone.
    async fn handshake(
        &self,
        rd: &mut tokio::net::tcp::OwnedReadHalf,
        wr: &mut OwnedWriteHalf,
        decoder: &mut Decoder,
    ) -> Result<Arc<str>, End> {
        wr.write_all(&Message::Hi.to_bytes()).await?;
        let channel = match next(rd, decoder).await? {
            Message::Open { channel } if valid_interface(&channel) => channel,
            Message::Open { channel } => {
                let refusal = Message::Error {
                    text: "channel name must be 1..=15 characters without white space, '/', ':' or '#'".into(),
                };
                let _ = wr.write_all(&refusal.to_bytes()).await;
                return Err(End::Protocol(format!("bad channel name {channel:?}")));
            }
            other => return Err(End::Protocol(format!("expected < open CH >, got {other}"))),
        };
        wr.write_all(&Message::Ok.to_bytes()).await?;
        Ok(channel.into())
    }

    /// Read the client's messages. A rawmode client joins the forwarding
    /// table on its first message or after the grace period; a BCM-mode
    /// client at once, with no subscription.
    async fn forward(
        &self,
        rd: &mut tokio::net::tcp::OwnedReadHalf,
        decoder: &mut Decoder,
        channel: Arc<str>,
        queue: mpsc::Sender<Bytes>,
        start: Start,
    ) -> Result<(), End> {
        let mut queue = Some(queue);
        let (mut raw, mut first) = match start {
            Start::Raw => (true, None),
            Start::Bcm(first) => {
                self.join(&mut queue, ReceiveFilter::Only(BTreeSet::new()))
                    .await?;
                (false, first)
            }
        };
        let grace = tokio::time::sleep(self.config.join_grace);
        tokio::pin!(grace);
        loop {
            let message = match first.take() {
                Some(m) => m,
                None => tokio::select! {
                    () = &mut grace, if queue.is_some() => {
                        self.join(&mut queue, ReceiveFilter::All).await?;
                        continue;
                    }
                    m = next(rd, decoder) => m?,
                },
            };
            self.join(&mut queue, ReceiveFilter::All).await?;
            let mode = if raw { "rawmode" } else { "BCM mode" };
            let to_router = match message {
                Message::Send { frame } => ToRouter::Frame {
                    from: self.id,
                    channel: channel.clone(),
                    frame,
                    at: SystemTime::now()
                        .duration_since(UNIX_EPOCH)
                        .unwrap_or_default(),
                },
                Message::Echo => ToRouter::Echo { id: self.id },
                Message::RawMode => {
                    raw = true;
                    self.change(FilterChange::RawMode)
                }
                Message::BcmMode => {
                    raw = false;
                    self.change(FilterChange::BcmMode)
                }
                Message::Subscribe { interval, id } if !raw => {
                    if !interval.is_zero() {
                        self.refuse(format!(
                            "throttled subscriptions are not supported ({} {})",
                            interval.as_secs(),
                            interval.subsec_micros()
                        ))
                        .await?;
                        continue;
                    }
                    self.change(FilterChange::Subscribe(id))
                }
                Message::Unsubscribe { id } if !raw => self.change(FilterChange::Unsubscribe(id)),
                other => return Err(End::Protocol(format!("unexpected {other} in {mode}"))),
            };
            self.router
                .send(to_router)
                .await
                .map_err(|_| End::Protocol("hub is shutting down".into()))?;
        }
    }

    fn change(&self, change: FilterChange) -> ToRouter {
        ToRouter::Filter {
            id: self.id,
            change,
        }
    }

    /// Answer `< error TEXT >` through the router (in order with frames).
    async fn refuse(&self, text: String) -> Result<(), End> {
        self.router
            .send(ToRouter::Refuse { id: self.id, text })
            .await
            .map_err(|_| End::Protocol("hub is shutting down".into()))
    }

    async fn join(
        &self,
        queue: &mut Option<mpsc::Sender<Bytes>>,
        filter: ReceiveFilter,
    ) -> Result<(), End> {
        if let Some(queue) = queue.take() {
            self.router
                .send(ToRouter::Join {
                    id: self.id,
                    queue,
                    filter,
                })
                .await
                .map_err(|_| End::Protocol("hub is shutting down".into()))?;
        }
        Ok(())
    }
}

/// How a client goes on after `< open CH >` → `< ok >`.
enum Start {
    /// `< rawmode >` → `< ok >`.
    Raw,
    /// BCM mode, with the client's first command (none: it stayed silent).
    Bcm(Option<Message>),
}

/// The next well-formed message; garbage, a malformed message or the end of
/// the stream ends the client.
async fn next(
    rd: &mut tokio::net::tcp::OwnedReadHalf,
    decoder: &mut Decoder,
) -> Result<Message, End> {
    match read_message(rd, decoder).await? {
        Some(Ok(m)) => Ok(m),
        Some(Err(e)) => Err(End::Protocol(e.to_string())),
        None => Err(End::Eof),
    }
}

/// Write a client's queue to its socket, coalescing what is waiting.
async fn write_queue(mut wr: OwnedWriteHalf, mut queued: mpsc::Receiver<Bytes>) {
    let mut buf = Vec::with_capacity(16 * 1024);
    while let Some(first) = queued.recv().await {
        buf.clear();
        buf.extend_from_slice(&first);
        while buf.len() < 16 * 1024 {
            match queued.try_recv() {
                Ok(more) => buf.extend_from_slice(&more),
                Err(_) => break,
            }
        }
        if wr.write_all(&buf).await.is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

    use super::*;
    use crate::Bus;
    use crate::hub_faults::{Cut, CutTarget};
    use protocol::{CanId, NodeId};

    async fn hub(faults: FaultConfig, log: Option<PathBuf>) -> HubHandle {
        Hub::bind(HubConfig {
            listen: "127.0.0.1:0".parse().unwrap(),
            faults,
            candump: log,
            ..HubConfig::default()
        })
        .await
        .unwrap()
        .spawn()
    }

    async fn client(h: &HubHandle) -> Bus {
        Bus::open_str(&format!("socketcand://{}/can0", h.local_addr()))
            .await
            .unwrap()
    }

    fn f(id: u16, k: u8) -> Frame {
        Frame::new(CanId::Standard(id), &[k]).unwrap()
    }

    async fn collect(b: &mut Bus, quiet: Duration) -> Vec<Frame> {
        let mut got = Vec::new();
        while let Ok(Some(r)) = b.recv_timeout(quiet).await {
            got.push(r.frame);
        }
        got
    }

    #[tokio::test]
    async fn bad_shares_are_refused_at_bind() {
        let r = Hub::bind(HubConfig {
            listen: "127.0.0.1:0".parse().unwrap(),
            faults: FaultConfig {
                duplicate_share: -0.1,
                ..FaultConfig::default()
            },
            ..HubConfig::default()
        })
        .await;
        assert!(matches!(r, Err(HubError::Faults(_))));
    }

    #[tokio::test]
    async fn dropped_frames_reach_nobody_and_are_not_logged() {
        let dir = std::env::temp_dir().join(format!("hub-faults-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("drop.log");
        let h = hub(
            FaultConfig {
                seed: 9,
                drop_share: 0.3,
                duplicate_share: 0.1,
                ..FaultConfig::default()
            },
            Some(log.clone()),
        )
        .await;
        let a = client(&h).await;
        let mut b = client(&h).await;
        tokio::time::sleep(Duration::from_millis(150)).await;
        for k in 0..100u8 {
            a.send(f(0x181, k)).await.unwrap();
        }
        let got = collect(&mut b, Duration::from_millis(300)).await;
        let stats = h.shutdown().await.unwrap();
        let c = stats.faults;
        assert!(c.dropped > 10 && c.dropped < 60, "{c:?}");
        assert!(c.duplicated > 0, "{c:?}");
        assert_eq!(got.len() as u64, 100 - c.dropped + c.duplicated);
        // order kept, duplicates adjacent
        let bytes: Vec<u8> = got.iter().map(|f| f.data()[0]).collect();
        assert!(bytes.windows(2).all(|w| w[0] <= w[1]), "{bytes:?}");
        let lines = std::fs::read_to_string(&log).unwrap().lines().count() as u64;
        assert_eq!(lines, got.len() as u64, "the log is what the bus carried");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[tokio::test]
    async fn the_pcapng_capture_holds_what_the_candump_log_holds() {
        let dir = std::env::temp_dir().join(format!("hub-pcapng-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (log, cap) = (dir.join("bus.log"), dir.join("bus.pcapng"));
        let h = Hub::bind(HubConfig {
            listen: "127.0.0.1:0".parse().unwrap(),
            candump: Some(log.clone()),
            pcapng: Some(cap.clone()),
            ..HubConfig::default()
        })
        .await
        .unwrap()
        .spawn();
        let a = client(&h).await;
        let mut b = client(&h).await;
        tokio::time::sleep(Duration::from_millis(150)).await;
        for k in 0..50u8 {
            a.send(f(0x181 + u16::from(k % 4), k)).await.unwrap();
        }
        a.send(Frame::remote(CanId::Standard(0x701), 1).unwrap())
            .await
            .unwrap();
        assert_eq!(collect(&mut b, Duration::from_millis(300)).await.len(), 51);
        let stats = h.shutdown().await.unwrap();
        assert_eq!(stats.frames_logged, 51);
        let lines: Vec<LogLine> = std::fs::read_to_string(&log)
            .unwrap()
            .lines()
            .map(|l| LogLine::parse(l).unwrap())
            .collect();
        let packets = protocol::pcapng::read_packets(&std::fs::read(&cap).unwrap()).unwrap();
        assert_eq!(packets.len(), lines.len());
        for (p, l) in packets.iter().zip(&lines) {
            assert_eq!(p.frame, Some(l.frame));
            assert_eq!(p.timestamp, l.timestamp);
            assert_eq!(p.interface, l.interface);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[tokio::test]
    async fn a_cut_node_is_silent_both_ways_and_keeps_its_socket() {
        let h = hub(
            FaultConfig {
                cut: Some(Cut {
                    target: CutTarget::Node(NodeId::new(3).unwrap()),
                    at: Duration::from_millis(400),
                }),
                ..FaultConfig::default()
            },
            None,
        )
        .await;
        let mut node3 = client(&h).await;
        let mut master = client(&h).await;
        tokio::time::sleep(Duration::from_millis(150)).await;
        node3.send(f(0x703, 0x05)).await.unwrap();
        assert_eq!(
            master
                .recv_timeout(Duration::from_secs(2))
                .await
                .unwrap()
                .unwrap()
                .frame,
            f(0x703, 0x05)
        );
        master.send(f(0x080, 0)).await.unwrap();
        assert!(
            node3
                .recv_timeout(Duration::from_secs(2))
                .await
                .unwrap()
                .is_some()
        );
        tokio::time::sleep(Duration::from_millis(400)).await;
        node3.send(f(0x703, 0x05)).await.unwrap();
        master.send(f(0x080, 1)).await.unwrap();
        assert!(
            collect(&mut master, Duration::from_millis(200))
                .await
                .is_empty()
        );
        assert!(
            collect(&mut node3, Duration::from_millis(200))
                .await
                .is_empty()
        );
        let stats = h.stats();
        assert_eq!(stats.clients_active, 2, "the cut client is still connected");
        assert_eq!(stats.faults.cut_discarded, 1);
        h.shutdown().await.unwrap();
    }
}
