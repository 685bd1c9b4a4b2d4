//! The gateway's end of the bus: one thin async driver around the protocol
//! crate's state machines — an SDO client per node, the heartbeat consumer,
//! EMCY parsing — so that every received frame updates them, whichever
//! exchange is waiting. Time comes from one monotonic clock, converted to
//! [`protocol::Timestamp`] here and nowhere else.

use std::time::Duration;

use protocol::heartbeat::{ConsumerEntry, HeartbeatConsumer, HeartbeatEvent};
use protocol::message::Message;
use protocol::sdo::{
    ClientEvent, SdoClient, SdoData, SdoError, StartError, Transfer, TransportError,
};
use protocol::{CobId, Frame, Index, NodeId, SubIndex, Timestamp};
use tokio::time::Instant;

use super::MasterError;

/// Something that happened on the bus that the sequence must react to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Alarm {
    /// A drive's heartbeat was not seen within its consumer time.
    HeartbeatLost(NodeId),
    /// A drive sent an emergency with this error code.
    Emcy(NodeId, u16),
    /// A drive booted (it was reset) while we were running.
    BootUp(NodeId),
}

/// SDO writes to several nodes in flight ([`Link::start_sdo_writes`]).
#[derive(Debug)]
pub struct SdoBatch {
    index: u16,
    sub: u8,
    /// Node and its client's slot, still unanswered.
    pending: Vec<(NodeId, usize)>,
    results: Vec<(NodeId, Result<(), MasterError>)>,
    deadline: Instant,
}

/// The bus plus the master-side protocol state.
#[derive(Debug)]
pub struct Link {
    bus: bus::Bus,
    epoch: Instant,
    nodes: Vec<NodeId>,
    sdo: Vec<SdoClient>,
    /// Completed SDO transfers not yet taken, per node.
    sdo_done: Vec<Option<Result<Transfer, SdoError>>>,
    sdo_timeout: Duration,
    shutdown: Option<tokio::sync::watch::Receiver<Option<&'static str>>>,
    heartbeat: HeartbeatConsumer,
    /// Turns the consumer's overdue heartbeats into losses (at once, or in
    /// lockstep once SYNCs have gone on without the heartbeat).
    losses: LossWatch,
    /// Alarms not yet taken.
    pub alarms: Vec<Alarm>,
    /// Boot-ups seen (for the bring-up).
    pub booted: Vec<NodeId>,
    /// Frames sent / received.
    pub frames_sent: u64,
    /// Frames received.
    pub frames_received: u64,
    /// SYNCs sent: the number of the next SYNC (0 = the first).
    pub syncs_sent: u64,
    /// Every frame sent and received, per SYNC period (the report's bus load).
    pub meter: protocol::busload::SyncMeter,
}

impl Link {
    /// A link over `bus` for `nodes` with SDO timeout `sdo_timeout`.
    pub fn new(bus: bus::Bus, nodes: &[NodeId], sdo_timeout: Duration) -> Self {
        let sdo = nodes
            .iter()
            .map(|n| {
                let mut c = SdoClient::new(*n);
                c.set_timeout(sdo_timeout);
                c
            })
            .collect();
        Self {
            bus,
            epoch: Instant::now(),
            nodes: nodes.to_vec(),
            sdo,
            sdo_done: vec![None; nodes.len()],
            sdo_timeout,
            shutdown: None,
            heartbeat: HeartbeatConsumer::new(),
            losses: LossWatch::default(),
            alarms: Vec::new(),
            booted: Vec::new(),
            frames_sent: 0,
            frames_received: 0,
            syncs_sent: 0,
            meter: protocol::busload::SyncMeter::new(protocol::CobId::SYNC, 4_000_000),
        }
    }

    /// Watch `rx` for a caught signal (its name): the next receive after it
    /// fails with [`MasterError::Signal`].
    pub fn set_shutdown(&mut self, rx: tokio::sync::watch::Receiver<Option<&'static str>>) {
        self.shutdown = Some(rx);
    }

    /// Now, on the link's clock.
    pub fn now(&self) -> Timestamp {
        Timestamp::from_duration(self.epoch.elapsed())
    }

    /// The last NMT state `node`'s heartbeat reported (None: none seen
    /// since monitoring began, or lost).
    pub fn node_state(&self, node: NodeId) -> Option<protocol::nmt::NodeState> {
        self.heartbeat.state_of(node)
    }

    /// Heartbeat supervision for a lockstepped world (`--pace fast`): an
    /// overdue heartbeat is a loss only once [`LOCKSTEP_CONFIRM_SYNCS`] more
    /// SYNCs have gone out without it (or [`LOCKSTEP_FALLBACK`] has passed
    /// with no SYNC), so that a stalled host, whose late frames come in
    /// order before the next cycle can complete, is not a dead drive. Off
    /// (the default, `--pace realtime`): the consumer time alone decides.
    pub fn set_lockstep_supervision(&mut self, on: bool) {
        self.losses.lockstep = on;
    }

    /// Start monitoring each node's heartbeat with `timeout_ms`.
    pub fn monitor_heartbeats(&mut self, timeout_ms: u16) {
        for n in &self.nodes {
            let _ = self.heartbeat.add(ConsumerEntry {
                node: *n,
                time_ms: timeout_ms,
            });
        }
    }

    /// Send one frame.
    pub async fn send(&mut self, frame: Frame) -> Result<(), MasterError> {
        self.send_all(std::slice::from_ref(&frame)).await
    }

    /// Send `frames` in order, in one write where the bus allows
    /// ([`bus::BusSender::send_all`]).
    pub async fn send_all(&mut self, frames: &[Frame]) -> Result<(), MasterError> {
        if frames.is_empty() {
            return Ok(());
        }
        self.bus.send_all(frames).await.map_err(MasterError::Bus)?;
        for frame in frames {
            self.frames_sent += 1;
            if !frame.is_remote() && frame.standard_id() == Some(CobId::SYNC.raw()) {
                self.syncs_sent += 1;
                let now = self.now();
                self.confirm_losses(now);
            }
            self.meter.record(frame);
        }
        Ok(())
    }

    /// Receive one frame until `deadline` (None at the deadline), after
    /// letting the protocol state machines see it and their timers run.
    pub async fn recv_until(&mut self, deadline: Instant) -> Result<Option<Message>, MasterError> {
        self.flush_sdo().await?;
        let now = Instant::now();
        // Wake for the protocol timers too (heartbeat consumer, SDO
        // timeouts), so that a lost heartbeat is seen when it is due, not
        // when the next frame happens to come.
        let wake = self
            .next_timer()
            .map_or(deadline, |t| t.min(deadline))
            .max(now);
        let limit = wake.saturating_duration_since(now);
        self.check_shutdown()?;
        let mut watch_gone = false;
        let got = match self.shutdown.as_mut() {
            Some(rx) => tokio::select! {
                r = self.bus.recv_timeout(limit) => Some(r),
                changed = rx.changed() => {
                    watch_gone = changed.is_err();
                    None
                }
            },
            None => Some(self.bus.recv_timeout(limit).await),
        };
        if watch_gone {
            self.shutdown = None;
        }
        let got = match got {
            Some(r) => r.map_err(MasterError::Bus)?,
            None => {
                self.check_shutdown()?;
                None
            }
        };
        let now = self.now();
        self.tick(now);
        let Some(rx) = got else {
            self.flush_sdo().await?;
            return Ok(None);
        };
        self.frames_received += 1;
        self.meter.record(&rx.frame);
        let Ok(msg) = Message::parse(&rx.frame) else {
            return Ok(None);
        };
        match msg {
            Message::SdoResponse { node, .. } => {
                if let Some(k) = self.index_of(node) {
                    self.sdo[k].handle_frame(now, &rx.frame);
                    self.collect_sdo(k);
                }
            }
            Message::Heartbeat { node, .. } => {
                let _ = self.heartbeat.handle_frame(now, &rx.frame);
                if rx.frame.data().first() == Some(&0) {
                    self.booted.push(node);
                }
            }
            Message::Emcy { node, emcy } if emcy.code.0 != 0 && self.index_of(node).is_some() => {
                self.alarms.push(Alarm::Emcy(node, emcy.code.0));
            }
            _ => {}
        }
        self.drain_heartbeat_events();
        self.flush_sdo().await?;
        Ok(Some(msg))
    }

    /// Start a non-blocking SDO upload on `node` (Busy if one is running).
    pub fn start_upload(&mut self, node: NodeId, index: u16, sub: u8) -> Result<(), StartError> {
        let now = self.now();
        let k = self.index_of(node).ok_or(StartError::Busy)?;
        self.sdo[k].start_upload(now, Index(index), SubIndex(sub))
    }

    /// Whether the node's SDO client is busy.
    pub fn sdo_busy(&self, node: NodeId) -> bool {
        self.index_of(node).is_some_and(|k| self.sdo[k].is_busy())
    }

    /// Take a completed SDO transfer of `node`, if any.
    pub fn take_sdo(&mut self, node: NodeId) -> Option<Result<Transfer, SdoError>> {
        let k = self.index_of(node)?;
        self.sdo_done[k].take()
    }

    /// Read `index:sub` of `node` with the configured timeout and `attempts`.
    pub async fn sdo_read(
        &mut self,
        node: NodeId,
        index: u16,
        sub: u8,
        attempts: u32,
    ) -> Result<SdoData, MasterError> {
        match self.sdo_exchange(node, index, sub, None, attempts).await? {
            Transfer::Uploaded { data, .. } => Ok(data),
            Transfer::Downloaded { .. } => Err(MasterError::SdoTransport {
                node: node.get(),
                index,
                sub,
                error: "a download confirmation answered an upload".to_owned(),
            }),
        }
    }

    /// Write `bytes` to `index:sub` of `node`, with `attempts`.
    pub async fn sdo_write(
        &mut self,
        node: NodeId,
        index: u16,
        sub: u8,
        bytes: &[u8],
        attempts: u32,
    ) -> Result<(), MasterError> {
        self.sdo_exchange(node, index, sub, Some(bytes), attempts)
            .await
            .map(|_| ())
    }

    /// Responses ignored by the SDO clients because their multiplexer did
    /// not match the request in progress (late answers of timed-out
    /// requests, duplicated frames), summed over the nodes.
    pub fn sdo_stale_responses(&self) -> u64 {
        self.sdo.iter().map(SdoClient::stale_responses).sum()
    }

    /// One confirmed exchange (an upload, or a download of `bytes`) with
    /// bounded `attempts`: a timeout or a protocol violation is retried, an
    /// abort (the drive's refusal) is not.
    async fn sdo_exchange(
        &mut self,
        node: NodeId,
        index: u16,
        sub: u8,
        bytes: Option<&[u8]>,
        attempts: u32,
    ) -> Result<Transfer, MasterError> {
        let k = self
            .index_of(node)
            .ok_or(MasterError::UnknownNode(node.get()))?;
        let mut last = MasterError::SdoTimeout {
            node: node.get(),
            index,
            sub,
        };
        for attempt in 1..=attempts.max(1) {
            let now = self.now();
            self.sdo_done[k] = None;
            let started = match bytes {
                None => self.sdo[k].start_upload(now, Index(index), SubIndex(sub)),
                Some(b) => self.sdo[k].start_download(now, Index(index), SubIndex(sub), b),
            };
            if started.is_err() {
                return Err(MasterError::SdoBusy { node: node.get() });
            }
            let r = self.wait_sdo(k).await?;
            match sdo_result(node, index, sub, r) {
                Ok(t) => return Ok(t),
                Err(e @ MasterError::SdoAbort { .. }) => return Err(e),
                Err(e) => {
                    tracing::warn!(node = node.get(), attempt, "{e}");
                    last = e;
                }
            }
        }
        Err(last)
    }

    /// Start writing `bytes` to `index:sub` of every node of `nodes` at
    /// once: the requests go out back to back (a transfer in progress is
    /// cancelled first). [`Link::finish_sdo_writes`] collects the answers
    /// with one deadline, so that a dead node does not delay the others.
    pub async fn start_sdo_writes(
        &mut self,
        nodes: &[NodeId],
        index: u16,
        sub: u8,
        bytes: &[u8],
    ) -> SdoBatch {
        let now = self.now();
        let mut batch = SdoBatch {
            index,
            sub,
            pending: Vec::with_capacity(nodes.len()),
            results: Vec::new(),
            deadline: Instant::now() + self.sdo_timeout + Duration::from_millis(50),
        };
        for n in nodes {
            let Some(k) = self.index_of(*n) else {
                batch
                    .results
                    .push((*n, Err(MasterError::UnknownNode(n.get()))));
                continue;
            };
            if self.sdo[k].is_busy() {
                self.sdo[k].cancel(protocol::sdo::SdoAbort::GeneralError);
            }
            self.sdo_done[k] = None;
            match self.sdo[k].start_download(now, Index(index), SubIndex(sub), bytes) {
                Ok(()) => batch.pending.push((*n, k)),
                Err(_) => batch
                    .results
                    .push((*n, Err(MasterError::SdoBusy { node: n.get() }))),
            }
        }
        if let Err(e) = self.flush_sdo().await {
            tracing::warn!("SDO {index:#06x}:{sub} to all nodes: {e}");
        }
        batch
    }

    /// The answers of [`Link::start_sdo_writes`], one per node (one attempt
    /// each), waiting at most the SDO timeout from the start.
    pub async fn finish_sdo_writes(
        &mut self,
        mut batch: SdoBatch,
    ) -> Vec<(NodeId, Result<(), MasterError>)> {
        let (index, sub) = (batch.index, batch.sub);
        loop {
            let mut still = Vec::with_capacity(batch.pending.len());
            for (n, k) in batch.pending.drain(..) {
                match self.sdo_done[k].take() {
                    Some(r) => batch
                        .results
                        .push((n, sdo_result(n, index, sub, r).map(|_| ()))),
                    None => still.push((n, k)),
                }
            }
            batch.pending = still;
            if batch.pending.is_empty() {
                break;
            }
            if Instant::now() >= batch.deadline || self.recv_until(batch.deadline).await.is_err() {
                for (n, k) in batch.pending.drain(..) {
                    self.sdo[k].cancel(protocol::sdo::SdoAbort::ProtocolTimedOut);
                    let e = MasterError::SdoTimeout {
                        node: n.get(),
                        index,
                        sub,
                    };
                    batch.results.push((n, Err(e)));
                }
                let _ = self.flush_sdo().await;
                break;
            }
        }
        batch.results
    }

    /// Close the bus.
    pub async fn close(self) {
        let _ = self.bus.close().await;
    }

    async fn wait_sdo(&mut self, k: usize) -> Result<Result<Transfer, SdoError>, MasterError> {
        // The client has its own timeout; this outer guard only bounds the
        // wait (a transfer still running then is cancelled as timed out).
        let guard = Instant::now() + self.sdo_timeout.max(Duration::from_secs(1)) * 10;
        loop {
            if let Some(r) = self.sdo_done[k].take() {
                return Ok(r);
            }
            if Instant::now() >= guard {
                self.sdo[k].cancel(protocol::sdo::SdoAbort::ProtocolTimedOut);
                return Ok(Err(SdoError::Transport(TransportError::Timeout)));
            }
            self.recv_until(guard).await?;
        }
    }

    fn tick(&mut self, now: Timestamp) {
        for k in 0..self.sdo.len() {
            if self.sdo[k].poll_timeout().is_some_and(|t| t <= now) {
                self.sdo[k].handle_timeout(now);
                self.collect_sdo(k);
            }
        }
        if self.heartbeat.poll_timeout().is_some_and(|t| t <= now) {
            self.heartbeat.handle_timeout(now);
        }
        self.drain_heartbeat_events();
        self.confirm_losses(now);
    }

    fn confirm_losses(&mut self, now: Timestamp) {
        while let Some(n) = self.losses.poll_confirmed(now, self.syncs_sent) {
            self.alarms.push(Alarm::HeartbeatLost(n));
        }
    }

    fn collect_sdo(&mut self, k: usize) {
        while let Some(ClientEvent::Completed(r)) = self.sdo[k].poll_event() {
            self.sdo_done[k] = Some(r);
        }
    }

    fn drain_heartbeat_events(&mut self) {
        let now = self.now();
        while let Some(e) = self.heartbeat.poll_event() {
            match e {
                HeartbeatEvent::HeartbeatLost(n) => {
                    self.losses.overdue(n, now, self.syncs_sent);
                }
                HeartbeatEvent::BootUp(n) => {
                    self.losses.seen(n);
                    self.alarms.push(Alarm::BootUp(n));
                }
                HeartbeatEvent::HeartbeatResumed(n)
                | HeartbeatEvent::StateChanged { node: n, .. } => {
                    self.losses.seen(n);
                }
            }
        }
        self.confirm_losses(now);
    }

    async fn flush_sdo(&mut self) -> Result<(), MasterError> {
        for k in 0..self.sdo.len() {
            while let Some(f) = self.sdo[k].poll_transmit() {
                self.bus.send(f).await.map_err(MasterError::Bus)?;
                self.frames_sent += 1;
                self.meter.record(&f);
            }
        }
        Ok(())
    }

    /// A signal was caught: [`MasterError::Signal`], once; later calls
    /// receive as usual (so that the drives can still be stopped).
    fn check_shutdown(&mut self) -> Result<(), MasterError> {
        let caught = self.shutdown.as_ref().and_then(|rx| *rx.borrow());
        if let Some(signal) = caught {
            self.shutdown = None;
            return Err(MasterError::Signal { signal });
        }
        Ok(())
    }

    /// The earliest protocol timer (heartbeat consumer, SDO clients), on
    /// the tokio clock, a little after it is due.
    fn next_timer(&self) -> Option<Instant> {
        let sdo = self.sdo.iter().filter_map(SdoClient::poll_timeout).min();
        let t = [
            sdo,
            self.heartbeat.poll_timeout(),
            self.losses.poll_timeout(),
        ]
        .into_iter()
        .flatten()
        .min()?;
        Some(self.epoch + t.since_epoch() + Duration::from_micros(100))
    }

    fn index_of(&self, node: NodeId) -> Option<usize> {
        self.nodes.iter().position(|n| *n == node)
    }
}

/// In lockstep supervision, SYNCs that must go out after a heartbeat's
/// deadline without the heartbeat before the node counts as lost: at 2 ms,
/// 20 ms of simulated time. A host stall delays every process alike, and
/// the late heartbeat is read before the cycle after the stall completes.
pub const LOCKSTEP_CONFIRM_SYNCS: u64 = 10;

/// In lockstep supervision with no SYNC going out (bring-up, stop), an
/// overdue heartbeat is a loss after this much more wall time.
pub const LOCKSTEP_FALLBACK: Duration = Duration::from_secs(1);

/// Overdue heartbeats waiting to be confirmed as losses (sans-I/O: time
/// and the SYNC count are arguments).
#[derive(Debug, Default)]
struct LossWatch {
    lockstep: bool,
    /// (node, SYNCs sent when it became overdue, when).
    pending: Vec<(NodeId, u64, Timestamp)>,
    confirmed: Vec<NodeId>,
}

impl LossWatch {
    /// The consumer found `node`'s heartbeat overdue.
    fn overdue(&mut self, node: NodeId, now: Timestamp, syncs: u64) {
        if !self.lockstep {
            self.confirmed.push(node);
        } else if !self.pending.iter().any(|p| p.0 == node) {
            self.pending.push((node, syncs, now));
        }
    }

    /// A heartbeat (or boot-up) of `node` came: not lost.
    fn seen(&mut self, node: NodeId) {
        self.pending.retain(|p| p.0 != node);
    }

    /// The next node confirmed lost at `now` with `syncs` SYNCs sent.
    fn poll_confirmed(&mut self, now: Timestamp, syncs: u64) -> Option<NodeId> {
        if let Some(i) = self.pending.iter().position(|&(_, at_syncs, at)| {
            syncs >= at_syncs + LOCKSTEP_CONFIRM_SYNCS || now >= at + LOCKSTEP_FALLBACK
        }) {
            let (n, ..) = self.pending.remove(i);
            self.confirmed.push(n);
        }
        (!self.confirmed.is_empty()).then(|| self.confirmed.remove(0))
    }

    /// When the wall-clock fallback of a pending loss is due.
    fn poll_timeout(&self) -> Option<Timestamp> {
        self.pending.iter().map(|p| p.2 + LOCKSTEP_FALLBACK).min()
    }
}

/// A finished transfer as the master's result: a timeout names the node and
/// the object, an abort is the drive's refusal, anything else a transport
/// failure.
fn sdo_result(
    node: NodeId,
    index: u16,
    sub: u8,
    r: Result<Transfer, SdoError>,
) -> Result<Transfer, MasterError> {
    match r {
        Ok(t) => Ok(t),
        Err(SdoError::Aborted(a)) => Err(MasterError::SdoAbort {
            node: node.get(),
            index,
            sub,
            abort: a.to_string(),
        }),
        Err(SdoError::Transport(TransportError::Timeout)) => Err(MasterError::SdoTimeout {
            node: node.get(),
            index,
            sub,
        }),
        Err(SdoError::Transport(t)) => Err(MasterError::SdoTransport {
            node: node.get(),
            index,
            sub,
            error: format!("{t:?}"),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n(k: u8) -> NodeId {
        NodeId::new(k).unwrap()
    }

    fn ms(t: u64) -> Timestamp {
        Timestamp::from_micros(t * 1000)
    }

    #[test]
    fn realtime_an_overdue_heartbeat_is_a_loss_at_once() {
        let mut w = LossWatch::default();
        w.overdue(n(2), ms(250), 100);
        assert_eq!(w.poll_confirmed(ms(250), 100), Some(n(2)));
        assert_eq!(w.poll_confirmed(ms(250), 100), None);
    }

    #[test]
    fn lockstep_a_stalled_host_is_not_a_dead_drive() {
        let mut w = LossWatch {
            lockstep: true,
            ..LossWatch::default()
        };
        // a 240 ms stall: the deadline passes, then the late heartbeat is
        // read before the next SYNCs go out
        w.overdue(n(4), ms(350), 1000);
        assert_eq!(w.poll_confirmed(ms(350), 1001), None);
        w.seen(n(4));
        assert_eq!(w.poll_confirmed(ms(5000), 5000), None);
        assert_eq!(w.poll_timeout(), None);
    }

    #[test]
    fn lockstep_a_dead_drive_is_lost_after_the_confirming_syncs_or_the_fallback() {
        let mut w = LossWatch {
            lockstep: true,
            ..LossWatch::default()
        };
        w.overdue(n(1), ms(250), 500);
        w.overdue(n(1), ms(260), 505);
        assert_eq!(
            w.poll_confirmed(ms(260), 500 + LOCKSTEP_CONFIRM_SYNCS - 1),
            None
        );
        assert_eq!(
            w.poll_confirmed(ms(261), 500 + LOCKSTEP_CONFIRM_SYNCS),
            Some(n(1))
        );
        assert_eq!(w.poll_confirmed(ms(262), 600), None, "once");
        // no SYNC at all (bring-up): the wall-clock fallback
        w.overdue(n(3), ms(1000), 600);
        assert_eq!(w.poll_timeout(), Some(ms(1000) + LOCKSTEP_FALLBACK));
        assert_eq!(w.poll_confirmed(ms(1999), 600), None);
        assert_eq!(w.poll_confirmed(ms(2000), 600), Some(n(3)));
    }
}
