//! How CAN frames move: one [`Bus`] interface over Linux SocketCAN, the
//! socketcand TCP protocol, and an in-process bus; plus the socketcand hub
//! server ([`hub`]).
//!
//! What it is for: every node of the project (gateway, simulated drives,
//! tools) opens its bus from one `--bus` string ([`BusSpec`]) and
//! then only sends and receives [`protocol::Frame`]s, not caring which
//! transport carries them.
//!
//! What it guarantees:
//! - A frame sent on a [`Bus`] reaches every *other* endpoint of that bus, in
//!   the order it was sent, with a receive timestamp; it is not looped back to
//!   its sender. (SocketCAN: the kernel's guarantee; socketcand: the server's;
//!   in-process: this crate's, one global order for all senders.)
//! - Nothing read from the network or the kernel panics: malformed input is a
//!   typed error ([`BusError`], [`codec::DecodeError`]) or a skipped, counted
//!   and logged message.
//! - Transport failures ([`BusError`]) are kept apart from what the bus carried
//!   (CAN error frames are a [`BusEvent::ErrorFrame`], not an error).
//! - `recv` is cancel safe: it can sit in a `tokio::select!` without losing
//!   frames.
//! - The socketcand codec ([`codec`]) is sans-IO; the tokio parts are thin
//!   drivers around it.
//!
//! - A [`ReceiveFilter`] ([`BusSender::set_receive_filter`]) spares an
//!   endpoint the identifiers it does not want, on every transport.
//!
//! What it does not do: CANopen (that is `protocol`), CAN FD, mask filters,
//! bit-rate configuration of real interfaces (`ip link` does that), or
//! retransmission. The in-process bus has unbounded queues (a test bed whose
//! nodes keep up); the hub bounds its per-client queues and drops (and counts)
//! frames for a client that does not read.
//!
//! SocketCAN exists on Linux only: elsewhere, opening `vcan0` returns
//! [`BusError::SocketCanUnsupported`] and the rest of the crate works.

pub mod codec;
pub mod filter;
pub mod hub;
pub mod hub_faults;
pub mod mem;
pub mod sched;
pub mod spec;

#[cfg(target_os = "linux")]
mod can_socket;
mod socketcand;

use std::io;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use protocol::Frame;

pub use filter::ReceiveFilter;
pub use spec::{BusSpec, SpecError, SpecErrorKind};

/// A received frame and when it was received (wall clock: the kernel's
/// socket timestamp on SocketCAN, the server's on socketcand, the sender's
/// clock on the in-process bus).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Received {
    /// The frame.
    pub frame: Frame,
    /// Reception time.
    pub timestamp: SystemTime,
}

impl Received {
    /// The timestamp as time since the Unix epoch (zero for a time before it),
    /// as candump logs and socketcand messages write it.
    pub fn since_epoch(&self) -> Duration {
        self.timestamp
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default()
    }
}

/// A CAN error frame (SocketCAN's `CAN_ERR_FLAG` frames, socketcand's
/// `< error … >`): something the bus reported, not a transport failure.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ErrorFrame {
    /// The error class bits (linux/can/error.h `CAN_ERR_*`).
    pub class: u32,
    /// The error details (data bytes; zero when the transport gives none).
    pub data: [u8; 8],
    /// Reception time.
    pub timestamp: SystemTime,
    /// A one-line description.
    pub description: String,
}

/// What a receive yields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusEvent {
    /// A data or remote frame.
    Frame(Received),
    /// A CAN error frame.
    ErrorFrame(ErrorFrame),
}

/// Counters of one bus endpoint (shared by its sender and receiver halves).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    /// Frames sent.
    pub frames_sent: u64,
    /// Frames received (error frames not included).
    pub frames_received: u64,
    /// CAN error frames received.
    pub error_frames: u64,
    /// Unreadable or unexpected messages from the server, skipped with a warning.
    pub skipped_messages: u64,
}

/// Why a bus could not be opened or used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    /// The `--bus` value is not valid.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// SocketCAN was asked for where it does not exist.
    #[error(
        "SocketCAN is only available on Linux; cannot open {interface:?} here \
         (use a socketcand hub instead, e.g. socketcand://127.0.0.1:29536/{interface})"
    )]
    SocketCanUnsupported {
        /// The interface asked for.
        interface: String,
    },
    /// The SocketCAN interface could not be opened.
    #[error("cannot open SocketCAN interface {interface:?}: {error}{hint}")]
    SocketCanOpen {
        /// The interface asked for.
        interface: String,
        /// What the kernel said.
        error: io::Error,
        /// A hint at the usual cause, or empty.
        hint: &'static str,
    },
    /// Reading or writing the SocketCAN interface failed.
    #[error("SocketCAN interface {interface:?}: {error}")]
    SocketCanIo {
        /// The interface.
        interface: String,
        /// What the kernel said.
        error: io::Error,
    },
    /// The TCP connection to a socketcand server could not be made.
    #[error("cannot connect to socketcand server {addr}: {error}")]
    Connect {
        /// `HOST:PORT`.
        addr: String,
        /// What the network said.
        error: io::Error,
    },
    /// The socketcand server did not complete the rawmode handshake.
    #[error("socketcand handshake with {addr} failed: {reason}")]
    Handshake {
        /// `HOST:PORT`.
        addr: String,
        /// What went wrong.
        reason: String,
    },
    /// Reading or writing the socketcand connection failed.
    #[error("socketcand connection to {addr}: {error}")]
    SocketcandIo {
        /// `HOST:PORT`.
        addr: String,
        /// What the network said.
        error: io::Error,
    },
    /// The peer (socketcand server) closed the connection.
    #[error("{peer} closed the connection")]
    Disconnected {
        /// Who.
        peer: String,
    },
    /// The endpoint was closed, or its bus no longer exists.
    #[error("the bus endpoint is closed")]
    Closed,
}

/// One endpoint on a bus: send and receive frames.
///
/// Opened from a [`BusSpec`]; [`Bus::sender`] gives a cloneable sending handle
/// and [`Bus::split`] separates the halves, so that a node can send from one
/// task and receive in another. Needs a tokio runtime.
#[derive(Debug)]
pub struct Bus {
    spec: BusSpec,
    tx: BusSender,
    rx: BusReceiver,
}

/// The sending half of a [`Bus`]; cheap to clone, usable from many tasks.
#[derive(Debug, Clone)]
pub struct BusSender {
    inner: TxInner,
    stats: Arc<Counters>,
}

/// The receiving half of a [`Bus`].
#[derive(Debug)]
pub struct BusReceiver {
    inner: RxInner,
    stats: Arc<Counters>,
}

impl Bus {
    /// Open an endpoint on the bus `spec` names.
    ///
    /// SocketCAN: opens the interface (Linux only), with error frames enabled
    /// and kernel receive timestamps. socketcand: connects, completes the
    /// rawmode handshake and returns once the server forwards frames to this
    /// endpoint. In-process: joins the named bus of this process.
    pub async fn open(spec: &BusSpec) -> Result<Bus, BusError> {
        let stats = Arc::new(Counters::default());
        let (tx, rx) = match spec {
            BusSpec::Mem { name } => {
                let (tx, rx) = mem::MemBus::named(name).join();
                (TxInner::Mem(tx), RxInner::Mem(rx))
            }
            BusSpec::Socketcand {
                host,
                port,
                channel,
            } => {
                let (tx, rx) = socketcand::connect(host, *port, channel, &stats).await?;
                (TxInner::Socketcand(tx), RxInner::Socketcand(rx))
            }
            BusSpec::SocketCan { interface } => open_socketcan(interface)?,
        };
        Ok(Bus::from_parts(spec.clone(), tx, rx, stats))
    }

    /// Parse `text` as a [`BusSpec`] and open it.
    pub async fn open_str(text: &str) -> Result<Bus, BusError> {
        Bus::open(&text.parse::<BusSpec>()?).await
    }

    fn from_parts(spec: BusSpec, tx: TxInner, rx: RxInner, stats: Arc<Counters>) -> Bus {
        Bus {
            spec,
            tx: BusSender {
                inner: tx,
                stats: stats.clone(),
            },
            rx: BusReceiver { inner: rx, stats },
        }
    }

    /// The bus this endpoint is on.
    pub fn spec(&self) -> &BusSpec {
        &self.spec
    }

    /// Send one frame. Returns once the transport has taken it.
    pub async fn send(&self, frame: Frame) -> Result<(), BusError> {
        self.tx.send(frame).await
    }

    /// [`BusSender::send_all`]: several frames, in order, in one write
    /// where the transport allows.
    pub async fn send_all(&self, frames: &[Frame]) -> Result<(), BusError> {
        self.tx.send_all(frames).await
    }

    /// The next data or remote frame; error frames are counted, logged and
    /// skipped (use [`Bus::recv_event`] to see them). Cancel safe.
    pub async fn recv(&mut self) -> Result<Received, BusError> {
        self.rx.recv().await
    }

    /// The next frame or error frame. Cancel safe.
    pub async fn recv_event(&mut self) -> Result<BusEvent, BusError> {
        self.rx.recv_event().await
    }

    /// [`Bus::recv`] with a time limit: `Ok(None)` when nothing came in `limit`.
    pub async fn recv_timeout(&mut self, limit: Duration) -> Result<Option<Received>, BusError> {
        self.rx.recv_timeout(limit).await
    }

    /// [`BusReceiver::try_recv`]: a frame that has already arrived, or `None`.
    pub fn try_recv(&mut self) -> Result<Option<Received>, BusError> {
        self.rx.try_recv()
    }

    /// A sending handle for another task.
    pub fn sender(&self) -> BusSender {
        self.tx.clone()
    }

    /// Separate the sending and receiving halves.
    pub fn split(self) -> (BusSender, BusReceiver) {
        (self.tx, self.rx)
    }

    /// This endpoint's counters.
    pub fn stats(&self) -> BusStats {
        self.tx.stats()
    }

    /// [`BusSender::set_receive_filter`].
    pub async fn set_receive_filter(&self, filter: &ReceiveFilter) -> Result<(), BusError> {
        self.tx.set_receive_filter(filter).await
    }

    /// Close the endpoint: shut the connection down (socketcand), leave the
    /// bus (in-process) or close the socket (SocketCAN). Senders cloned from
    /// it keep working until they are dropped, where the transport allows.
    pub async fn close(self) -> Result<(), BusError> {
        let Bus { tx, rx, .. } = self;
        drop(rx);
        tx.close().await
    }
}

impl BusSender {
    /// Send one frame. Returns once the transport has taken it.
    pub async fn send(&self, frame: Frame) -> Result<(), BusError> {
        match &self.inner {
            TxInner::Mem(tx) => tx.send(frame)?,
            TxInner::Socketcand(tx) => tx.send(&frame).await?,
            #[cfg(target_os = "linux")]
            TxInner::SocketCan(link) => link.send(&frame).await?,
        }
        self.stats.frames_sent.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Send `frames` in order. socketcand: one write, so that the server
    /// reads them together (a cycle's frames cost one wake-up at the hub, not
    /// one each). In-process and SocketCAN: one send per frame (a CAN socket
    /// takes one frame a write). On an error: in-process and SocketCAN, the
    /// frames before it were sent (and are counted); socketcand, none is
    /// counted.
    pub async fn send_all(&self, frames: &[Frame]) -> Result<(), BusError> {
        match &self.inner {
            TxInner::Socketcand(tx) => {
                tx.send_all(frames).await?;
                self.stats
                    .frames_sent
                    .fetch_add(frames.len() as u64, Ordering::Relaxed);
            }
            _ => {
                for frame in frames {
                    self.send(*frame).await?;
                }
            }
        }
        Ok(())
    }

    /// The endpoint's counters.
    pub fn stats(&self) -> BusStats {
        self.stats.snapshot()
    }

    /// Receive only what `filter` lets through, from now on (see
    /// [`crate::filter`] for when it takes effect). SocketCAN: the socket's
    /// `CAN_RAW_FILTER`. socketcand: BCM mode with one `< subscribe 0 0 ID >`
    /// for each identifier (only the changes once in BCM mode), `< rawmode >` for
    /// [`ReceiveFilter::All`]. In-process: the bus skips this endpoint for
    /// other identifiers.
    pub async fn set_receive_filter(&self, filter: &ReceiveFilter) -> Result<(), BusError> {
        match &self.inner {
            TxInner::Mem(tx) => {
                tx.set_filter(filter);
                Ok(())
            }
            TxInner::Socketcand(tx) => tx.set_filter(filter).await,
            #[cfg(target_os = "linux")]
            TxInner::SocketCan(link) => link.set_filter(filter),
        }
    }

    async fn close(self) -> Result<(), BusError> {
        match self.inner {
            TxInner::Socketcand(tx) => tx.close().await,
            TxInner::Mem(_) => Ok(()),
            #[cfg(target_os = "linux")]
            TxInner::SocketCan(_) => Ok(()),
        }
    }
}

impl BusReceiver {
    /// The next data or remote frame; error frames are counted, logged and
    /// skipped. Cancel safe.
    pub async fn recv(&mut self) -> Result<Received, BusError> {
        loop {
            match self.recv_event().await? {
                BusEvent::Frame(r) => return Ok(r),
                BusEvent::ErrorFrame(e) => {
                    tracing::warn!(
                        class = format_args!("0x{:08X}", e.class),
                        "CAN error frame: {}",
                        e.description
                    );
                }
            }
        }
    }

    /// The next frame or error frame. Cancel safe.
    pub async fn recv_event(&mut self) -> Result<BusEvent, BusError> {
        let event = match &mut self.inner {
            RxInner::Mem(rx) => rx.recv().await.map(BusEvent::Frame)?,
            RxInner::Socketcand(rx) => rx.recv(&self.stats).await?,
            #[cfg(target_os = "linux")]
            RxInner::SocketCan(link) => link.recv().await?,
        };
        let counter = match &event {
            BusEvent::Frame(_) => &self.stats.frames_received,
            BusEvent::ErrorFrame(_) => &self.stats.error_frames,
        };
        counter.fetch_add(1, Ordering::Relaxed);
        Ok(event)
    }

    /// [`BusReceiver::recv`] with a time limit: `Ok(None)` when nothing came.
    pub async fn recv_timeout(&mut self, limit: Duration) -> Result<Option<Received>, BusError> {
        if limit.is_zero() {
            // Only what is already there. `timeout(0, …)` would wait for the
            // timer's next 1 ms tick when nothing is: a millisecond lost in
            // every fast-pace cycle that drains late frames (BENCHMARKS.md).
            return self.try_recv();
        }
        match tokio::time::timeout(limit, self.recv()).await {
            Ok(r) => r.map(Some),
            Err(_elapsed) => Ok(None),
        }
    }

    /// A frame that has already arrived, without waiting: `Ok(None)` when
    /// none has. Polls the receive future once; it is cancel safe, so
    /// nothing is lost when it is not ready.
    pub fn try_recv(&mut self) -> Result<Option<Received>, BusError> {
        let fut = std::pin::pin!(self.recv());
        let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
        match std::future::Future::poll(fut, &mut cx) {
            std::task::Poll::Ready(r) => r.map(Some),
            std::task::Poll::Pending => Ok(None),
        }
    }

    /// The endpoint's counters.
    pub fn stats(&self) -> BusStats {
        self.stats.snapshot()
    }
}

#[derive(Debug, Clone)]
enum TxInner {
    Mem(mem::MemTx),
    Socketcand(socketcand::SocketcandTx),
    #[cfg(target_os = "linux")]
    SocketCan(Arc<can_socket::CanLink>),
}

#[derive(Debug)]
enum RxInner {
    Mem(mem::MemRx),
    Socketcand(socketcand::SocketcandRx),
    #[cfg(target_os = "linux")]
    SocketCan(Arc<can_socket::CanLink>),
}

#[derive(Debug, Default)]
struct Counters {
    frames_sent: AtomicU64,
    frames_received: AtomicU64,
    error_frames: AtomicU64,
    skipped_messages: AtomicU64,
}

impl Counters {
    fn snapshot(&self) -> BusStats {
        BusStats {
            frames_sent: self.frames_sent.load(Ordering::Relaxed),
            frames_received: self.frames_received.load(Ordering::Relaxed),
            error_frames: self.error_frames.load(Ordering::Relaxed),
            skipped_messages: self.skipped_messages.load(Ordering::Relaxed),
        }
    }
}

#[cfg(target_os = "linux")]
fn open_socketcan(interface: &str) -> Result<(TxInner, RxInner), BusError> {
    let link = Arc::new(can_socket::CanLink::open(interface)?);
    Ok((TxInner::SocketCan(link.clone()), RxInner::SocketCan(link)))
}

#[cfg(not(target_os = "linux"))]
fn open_socketcan(interface: &str) -> Result<(TxInner, RxInner), BusError> {
    Err(BusError::SocketCanUnsupported {
        interface: interface.to_owned(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::CanId;

    #[tokio::test]
    async fn socketcan_open_fails_cleanly_without_kernel_can() {
        // This host has no vcan interface named like this (and may have no
        // CAN support at all): opening must be an error that says so.
        let err = Bus::open_str("socketcan:nocan9").await.unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("nocan9"), "{msg}");
        #[cfg(target_os = "linux")]
        assert!(matches!(err, BusError::SocketCanOpen { .. }), "{err:?}");
        #[cfg(not(target_os = "linux"))]
        assert!(
            matches!(err, BusError::SocketCanUnsupported { .. }),
            "{err:?}"
        );
    }

    #[tokio::test]
    async fn bad_spec_is_an_error_not_a_panic() {
        let err = Bus::open_str("socketcand://127.0.0.1:1").await.unwrap_err();
        assert!(matches!(err, BusError::Spec(_)), "{err:?}");
    }

    #[tokio::test]
    async fn socketcand_connect_refused_is_clear() {
        // Bind then drop to get a port that nobody listens on.
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let err = Bus::open_str(&format!("socketcand://127.0.0.1:{port}/can0"))
            .await
            .unwrap_err();
        assert!(matches!(err, BusError::Connect { .. }), "{err:?}");
        assert!(err.to_string().contains(&port.to_string()));
    }

    #[tokio::test]
    async fn split_halves_work_from_two_tasks() {
        let name = "lib-split-test";
        let a = Bus::open_str(&format!("mem:{name}")).await.unwrap();
        let mut b = Bus::open_str(&format!("mem:{name}")).await.unwrap();
        let (tx, _rx) = a.split();
        let sender = tokio::spawn(async move {
            for i in 0..10u8 {
                tx.send(Frame::from_array(CanId::Standard(0x100), [i]))
                    .await
                    .unwrap();
            }
            tx.stats()
        });
        for i in 0..10u8 {
            let r = b.recv().await.unwrap();
            assert_eq!(r.frame.data(), &[i]);
            assert!(r.since_epoch() > Duration::ZERO);
        }
        assert_eq!(sender.await.unwrap().frames_sent, 10);
        assert_eq!(b.stats().frames_received, 10);
        assert_eq!(
            b.recv_timeout(Duration::from_millis(10)).await.unwrap(),
            None
        );
    }
}
