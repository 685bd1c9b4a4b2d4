//! The tokio driver of the sans-I/O [`Master`]: it moves frames between the
//! bus and the state machine and gives it the time, from one monotonic
//! clock converted to [`protocol::Timestamp`] here and nowhere else
//! (docs/ARCHITECTURE.md, "The master"). No protocol decision is made here.

use std::time::Duration;

use protocol::message::Message;
use protocol::sdo::{SdoAbort, Transfer};
use protocol::{Frame, NodeId, Timestamp};
use tokio::time::Instant;

use super::MasterError;
use super::bringup::{BringupOptions, Identity};
use super::machine::{Alarm, Master, MasterEvent};
use crate::config::Config;
use crate::sequence::Inputs;

/// SDO writes to several nodes in flight ([`Link::start_sdo_writes`]).
#[derive(Debug)]
pub struct SdoBatch {
    index: u16,
    sub: u8,
    /// Nodes still unanswered.
    pending: Vec<NodeId>,
    results: Vec<(NodeId, Result<Transfer, MasterError>)>,
    deadline: Instant,
}

/// The bus plus the master's state machine.
#[derive(Debug)]
pub struct Link {
    bus: bus::Bus,
    epoch: Instant,
    /// The state machine.
    pub master: Master,
    sdo_timeout: Duration,
    shutdown: Option<tokio::sync::watch::Receiver<Option<&'static str>>>,
    outgoing: Vec<Frame>,
}

impl Link {
    /// A link over `bus` for `nodes` with SDO timeout `sdo_timeout`.
    pub fn new(bus: bus::Bus, nodes: &[NodeId], sdo_timeout: Duration) -> Self {
        Self {
            bus,
            epoch: Instant::now(),
            master: Master::new(nodes, sdo_timeout),
            sdo_timeout,
            shutdown: None,
            outgoing: Vec::with_capacity(16),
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

    /// The alarms raised and not cleared, oldest first.
    pub fn alarms(&self) -> &[Alarm] {
        self.master.alarms()
    }

    /// Frames sent and received.
    pub fn frames(&self) -> (u64, u64) {
        let c = self.master.counts();
        (c.sent, c.received)
    }

    /// SYNCs sent: the number of the next SYNC (0 = the first).
    pub fn syncs_sent(&self) -> u64 {
        self.master.counts().syncs
    }

    /// Send one frame.
    pub async fn send(&mut self, frame: Frame) -> Result<(), MasterError> {
        self.send_all(std::slice::from_ref(&frame)).await
    }

    /// Send `frames` in order (after anything the master had queued), in one
    /// write where the bus allows ([`bus::BusSender::send_all`]).
    pub async fn send_all(&mut self, frames: &[Frame]) -> Result<(), MasterError> {
        for f in frames {
            self.master.transmit(*f);
        }
        self.flush().await
    }

    /// Everything the master has to send, in one write.
    async fn flush(&mut self) -> Result<(), MasterError> {
        let now = self.now();
        self.outgoing.clear();
        while let Some(f) = self.master.poll_transmit(now) {
            self.outgoing.push(f);
        }
        if self.outgoing.is_empty() {
            return Ok(());
        }
        self.bus
            .send_all(&self.outgoing)
            .await
            .map_err(MasterError::Bus)
    }

    /// Receive one frame until `deadline` (None at the deadline), after
    /// letting the master see it and run its timers.
    pub async fn recv_until(&mut self, deadline: Instant) -> Result<Option<Message>, MasterError> {
        self.flush().await?;
        let now = Instant::now();
        // Wake for the master's timers too (heartbeat consumer, SDO
        // timeouts, bring-up), so that a lost heartbeat is seen when it is
        // due, not when the next frame happens to come.
        let wake = self
            .master
            .poll_timeout()
            .map(|t| self.epoch + t.since_epoch() + Duration::from_micros(100))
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
        let msg = got.and_then(|rx| self.master.handle_frame(now, &rx.frame));
        if self.master.poll_timeout().is_some_and(|t| t <= now) {
            self.master.handle_timeout(now);
        }
        self.flush().await?;
        Ok(msg)
    }

    /// One cycle of the exchange (docs/ARCHITECTURE.md, "Time model"): the
    /// frames that came after the last cycle's deadline first (late TPDOs
    /// update the held values, they do not count for this SYNC), then
    /// `held` (the last cycle's RPDOs) and the SYNC in one write, then the
    /// cycle's TPDOs until the master closes the cycle (every TPDO came, or
    /// its deadline: the master's timer wakes the receive). Answers the
    /// SYNC's number, the inputs and the TPDO frames missing; an alarm
    /// raised meanwhile is the error.
    pub async fn exchange_cycle(
        &mut self,
        held: &mut Vec<Frame>,
    ) -> Result<(u64, Inputs, u8), MasterError> {
        while self.recv_until(Instant::now()).await?.is_some() {}
        self.check_alarms()?;
        for f in held.drain(..) {
            self.master.transmit(f);
        }
        let now = self.now();
        let cycle = self.master.begin_cycle(now)?;
        self.flush().await?;
        loop {
            if let Some(MasterEvent::CycleInputs {
                inputs,
                tpdo_missing,
            }) = self.master.poll_event()
            {
                return Ok((cycle, inputs, tpdo_missing));
            }
            // The master's timers wake this; the hour only bounds it.
            self.recv_until(Instant::now() + Duration::from_secs(3600))
                .await?;
            self.check_alarms()?;
        }
    }

    /// The oldest alarm not cleared, as the error.
    fn check_alarms(&self) -> Result<(), MasterError> {
        match self.alarms().first() {
            Some(a) => Err(a.error()),
            None => Ok(()),
        }
    }

    /// Bring every node up ([`Master::start_bringup`]); the identities in
    /// leg order. A caught signal stops it.
    pub async fn bring_up(
        &mut self,
        cfg: &Config,
        opts: BringupOptions,
    ) -> Result<Vec<Identity>, MasterError> {
        let now = self.now();
        self.master.start_bringup(now, cfg, opts);
        loop {
            match self.master.poll_event() {
                Some(MasterEvent::BroughtUp(ids)) => return Ok(ids),
                Some(MasterEvent::BringupFailed(e)) => return Err(e),
                Some(MasterEvent::CycleInputs { .. }) | None => {}
            }
            // The master's own timers wake this; the hour only bounds it.
            self.recv_until(Instant::now() + Duration::from_secs(3600))
                .await?;
        }
    }

    /// Start a single-attempt SDO upload on `node` (Busy if one is running).
    pub fn start_upload(&mut self, node: NodeId, index: u16, sub: u8) -> Result<(), MasterError> {
        let now = self.now();
        self.master.start_sdo(now, node, index, sub, None, 1)
    }

    /// Whether the node's SDO exchange is in flight.
    pub fn sdo_busy(&self, node: NodeId) -> bool {
        self.master.sdo_busy(node)
    }

    /// Take a finished SDO exchange of `node`, if any.
    pub fn take_sdo(&mut self, node: NodeId) -> Option<Result<Transfer, MasterError>> {
        self.master.take_sdo(node)
    }

    /// Responses the SDO clients ignored ([`Master::sdo_stale_responses`]).
    pub fn sdo_stale_responses(&self) -> u64 {
        self.master.sdo_stale_responses()
    }

    /// Start writing `bytes` to `index:sub` of every node of `nodes` at
    /// once: the requests go out back to back (an exchange in progress is
    /// cancelled first). [`Link::finish_sdo_writes`] collects the answers
    /// with one deadline, so that a dead node does not delay the others.
    pub async fn start_sdo_writes(
        &mut self,
        nodes: &[NodeId],
        index: u16,
        sub: u8,
        bytes: &[u8],
    ) -> SdoBatch {
        self.start_sdo_batch(nodes, index, sub, Some(bytes)).await
    }

    /// As [`Link::start_sdo_writes`], reading `index:sub` of every node;
    /// [`Link::finish_sdo_reads`] collects the values.
    pub async fn start_sdo_reads(&mut self, nodes: &[NodeId], index: u16, sub: u8) -> SdoBatch {
        self.start_sdo_batch(nodes, index, sub, None).await
    }

    async fn start_sdo_batch(
        &mut self,
        nodes: &[NodeId],
        index: u16,
        sub: u8,
        bytes: Option<&[u8]>,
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
            self.master.cancel_sdo(*n, SdoAbort::GeneralError);
            match self.master.start_sdo(now, *n, index, sub, bytes, 1) {
                Ok(()) => batch.pending.push(*n),
                Err(e) => batch.results.push((*n, Err(e))),
            }
        }
        if let Err(e) = self.flush().await {
            tracing::warn!("SDO {index:#06x}:{sub} to all nodes: {e}");
        }
        batch
    }

    /// The answers of [`Link::start_sdo_writes`], one per node (one attempt
    /// each), waiting at most the SDO timeout from the start.
    pub async fn finish_sdo_writes(
        &mut self,
        batch: SdoBatch,
    ) -> Vec<(NodeId, Result<(), MasterError>)> {
        self.finish_sdo_batch(batch)
            .await
            .into_iter()
            .map(|(n, r)| (n, r.map(|_| ())))
            .collect()
    }

    /// The values of [`Link::start_sdo_reads`], one per node, as
    /// [`Link::finish_sdo_writes`].
    pub async fn finish_sdo_reads(
        &mut self,
        batch: SdoBatch,
    ) -> Vec<(NodeId, Result<Vec<u8>, MasterError>)> {
        self.finish_sdo_batch(batch)
            .await
            .into_iter()
            .map(|(n, r)| {
                let bytes = r.map(|t| match t {
                    Transfer::Uploaded { data, .. } => data.as_bytes().to_vec(),
                    _ => Vec::new(),
                });
                (n, bytes)
            })
            .collect()
    }

    async fn finish_sdo_batch(
        &mut self,
        mut batch: SdoBatch,
    ) -> Vec<(NodeId, Result<Transfer, MasterError>)> {
        let (index, sub) = (batch.index, batch.sub);
        loop {
            let mut still = Vec::with_capacity(batch.pending.len());
            for n in batch.pending.drain(..) {
                match self.master.take_sdo(n) {
                    Some(r) => batch.results.push((n, r)),
                    None => still.push(n),
                }
            }
            batch.pending = still;
            if batch.pending.is_empty() {
                break;
            }
            if Instant::now() >= batch.deadline || self.recv_until(batch.deadline).await.is_err() {
                for n in batch.pending.drain(..) {
                    self.master.cancel_sdo(n, SdoAbort::ProtocolTimedOut);
                    let e = MasterError::SdoTimeout {
                        node: n.get(),
                        index,
                        sub,
                    };
                    batch.results.push((n, Err(e)));
                }
                let _ = self.flush().await;
                break;
            }
        }
        batch.results
    }

    /// Close the bus.
    pub async fn close(self) {
        let _ = self.bus.close().await;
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
}
