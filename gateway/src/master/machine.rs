//! The master's protocol state and its bring-up, as a state machine free of
//! I/O and clocks (docs/ARCHITECTURE.md, "The master"), in the shape of
//! quinn-proto's connection: [`Master::handle_frame`] and
//! [`Master::handle_timeout`] take what happened, with the time it happened
//! at; [`Master::poll_transmit`], [`Master::poll_timeout`] and
//! [`Master::poll_event`] say what to send, when to wake it next, and what
//! the caller must know. Time is a [`Timestamp`] given by the caller: the
//! tokio driver ([`super::link`]) gives the monotonic clock, the tests a
//! virtual one.
//!
//! It owns, per node, the SDO client (CiA 301 §7.2.4) with bounded attempts,
//! the heartbeat consumer (§7.2.8.3.2) and the EMCY consumer (§7.2.7), and
//! the bring-up: boot-up (NMT reset communication where a node is silent),
//! the identification's uploads ([`bringup::READS`]) judged by
//! [`bringup::evaluate`], the configuration's downloads
//! ([`bringup::plan_writes`]), NMT start confirmed by the heartbeats, and
//! the CiA 402 walk to Operation enabled (CiA 402-2 §6.3.2) by SDO, before
//! any SYNC.

use std::collections::VecDeque;
use std::time::Duration;

use protocol::cia402::{Controlword, PowerState, Statusword, Target, next_controlword};
use protocol::heartbeat::{ConsumerEntry, HeartbeatConsumer, HeartbeatEvent};
use protocol::message::Message;
use protocol::nmt::{NmtCommand, NmtMessage, NmtTarget, NodeState};
use protocol::sdo::{SdoAbort, SdoError, Transfer, TransportError};
use protocol::{CobId, Frame, Index, NodeId, SubIndex, Timestamp};

use super::MasterError;
use super::bringup::{
    self, BringupOptions, Identity, Need, ObjectRead, PlannedWrite, Readings, WriteOrigin,
};
use super::sdo_pool::{SdoPool, StartError};
use crate::config::Config;
use crate::sequence::probe::Latch;
use crate::sequence::{DRIVES, DriveSample, Inputs};
use protocol::process_data::{Tpdo1, Tpdo2};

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

impl Alarm {
    /// The alarm as the master's failure.
    pub fn error(self) -> MasterError {
        match self {
            Alarm::HeartbeatLost(n) => MasterError::HeartbeatLost { node: n.get() },
            Alarm::Emcy(n, code) => MasterError::Emcy {
                node: n.get(),
                code,
            },
            Alarm::BootUp(n) => MasterError::UnexpectedBootUp { node: n.get() },
        }
    }
}

/// What the caller of [`Master`] must know.
#[derive(Debug)]
pub enum MasterEvent {
    /// Bring-up finished: every node identified, configured, operational and
    /// enabled (a dry run: identified, the writes planned), in leg order.
    BroughtUp(Vec<Identity>),
    /// Bring-up stopped: the first failure.
    BringupFailed(MasterError),
    /// A cycle's measurements are complete (every TPDO came) or its
    /// deadline passed (the missing ones held at their last values).
    CycleInputs {
        /// The SYNC's number and every drive's sample.
        inputs: Inputs,
        /// TPDO frames of this SYNC that did not come.
        tpdo_missing: u8,
    },
}

/// A SYNC (CiA 301 §7.2.5: COB-ID 0x080, a data frame).
fn is_sync(frame: &Frame) -> bool {
    !frame.is_remote() && frame.standard_id() == Some(CobId::SYNC.raw())
}

/// Counters of the frames that went through the master.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameCounts {
    /// Frames handed out by [`Master::poll_transmit`].
    pub sent: u64,
    /// Frames given to [`Master::handle_frame`].
    pub received: u64,
    /// SYNCs sent: the number of the next SYNC (0 = the first).
    pub syncs: u64,
}

/// The sans-I/O CANopen master: protocol state of every node, the bring-up.
#[derive(Debug)]
pub struct Master {
    nodes: Vec<NodeId>,
    /// The SDO client of every node ([`SdoPool`]).
    sdo: SdoPool,
    heartbeat: HeartbeatConsumer,
    /// Turns the consumer's overdue heartbeats into losses (at once, or in
    /// lockstep once SYNCs have gone on without the heartbeat).
    losses: LossWatch,
    transmit: VecDeque<Frame>,
    /// SYNCs queued so far: the number the next SYNC will have.
    syncs_queued: u64,
    /// The SYNC producer (CiA 301 §7.2.5), without a counter (0x1019 = 0):
    /// the cycle loop decides when (fast pace: when the cycle's work is
    /// done; realtime: at its timer), [`Master::produce_sync`] sends.
    sync: protocol::sync::SyncProducer,
    events: VecDeque<MasterEvent>,
    bringup: Option<Bringup>,
    /// Alarms not yet cleared ([`Master::alarms`]).
    alarms: Vec<Alarm>,
    /// Boot-ups seen since the bring-up last cleared them.
    booted: Vec<NodeId>,
    counts: FrameCounts,
    /// Every frame sent and received, per SYNC period (the report's bus load).
    pub meter: protocol::busload::SyncMeter,
    /// The cyclic exchange, once started ([`Master::start_cycling`]).
    exchange: Option<Exchange>,
    /// TPDOs missing or late, over every cycle of the run.
    tpdo: TpdoStats,
    /// TPDOs of a node missing more cycles in a row than allowed.
    overrun: Option<MasterError>,
    /// The recovery's walk back to Operation enabled, once started.
    recovery: Option<Recovery>,
    /// The gateway's own heartbeat, once started ([`Master::start_heartbeat`]).
    producer: Option<protocol::heartbeat::HeartbeatProducer>,
    /// The last TPDO2 of every leg, kept across cyclic exchanges: an
    /// event-driven TPDO2 is sent only when its values change, so a new
    /// exchange (after a stop, for a recovery) starts from these.
    tpdo2_held: [Option<Tpdo2>; DRIVES],
}

/// The recovery's CiA 402 walk (docs/RELIABILITY.md): the controlword sent
/// to each drive last, and when to give up.
#[derive(Debug, Clone)]
struct Recovery {
    controlword: [Controlword; DRIVES],
    deadline: Timestamp,
    timeout: Duration,
}

impl Master {
    /// A master for `nodes` (leg order) with SDO timeout `sdo_timeout`.
    pub fn new(nodes: &[NodeId], sdo_timeout: Duration) -> Master {
        Master {
            nodes: nodes.to_vec(),
            sdo: SdoPool::new(nodes, sdo_timeout),
            heartbeat: HeartbeatConsumer::new(),
            losses: LossWatch::default(),
            transmit: VecDeque::new(),
            syncs_queued: 0,
            sync: protocol::sync::SyncProducer::new(Duration::ZERO, 0, Timestamp::from_micros(0))
                .expect("0x1019 = 0 is a valid overflow"),
            events: VecDeque::new(),
            bringup: None,
            alarms: Vec::new(),
            booted: Vec::new(),
            counts: FrameCounts::default(),
            meter: protocol::busload::SyncMeter::new(CobId::SYNC, 4_000_000),
            exchange: None,
            tpdo: TpdoStats::default(),
            overrun: None,
            recovery: None,
            tpdo2_held: [None; DRIVES],
            producer: None,
        }
    }

    /// Produce the gateway's own heartbeat as `node` every `period_ms` from
    /// `now` (CiA 301 §7.2.8.3.2.2), in state Operational, until the master
    /// is dropped: the drives' 0x1016 watches it ([`bringup::plan_writes`]).
    /// 0 turns it off.
    pub fn start_heartbeat(&mut self, node: NodeId, period_ms: u16, now: Timestamp) {
        let mut p = protocol::heartbeat::HeartbeatProducer::new(node, period_ms, now);
        p.set_state(NodeState::Operational);
        self.producer = (period_ms > 0).then_some(p);
    }

    /// The nodes, in leg order.
    pub fn nodes(&self) -> &[NodeId] {
        &self.nodes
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

    /// The last NMT state `node`'s heartbeat reported (None: none seen
    /// since monitoring began, or lost).
    pub fn node_state(&self, node: NodeId) -> Option<NodeState> {
        self.heartbeat.state_of(node)
    }

    /// The frame counters.
    pub fn counts(&self) -> FrameCounts {
        self.counts
    }

    /// The alarms raised and not cleared, oldest first.
    pub fn alarms(&self) -> &[Alarm] {
        &self.alarms
    }

    /// Forget the alarms (after a recovery).
    pub fn clear_alarms(&mut self) {
        self.alarms.clear();
    }

    /// Responses ignored by the SDO clients because their multiplexer did
    /// not match the request in progress (late answers of timed-out
    /// requests, duplicated frames), summed over the nodes.
    pub fn sdo_stale_responses(&self) -> u64 {
        self.sdo.stale_responses()
    }

    /// Queue `frame` for sending (after what is queued already).
    pub fn transmit(&mut self, frame: Frame) {
        if is_sync(&frame) {
            self.syncs_queued += 1;
        }
        self.transmit.push_back(frame);
    }

    /// Queue the quick stop of every drive: RPDO1 with controlword 0x0002
    /// (Quick stop, CiA 402-2 §6.3.2) and zero torque to each node, then a
    /// SYNC (synchronous RPDOs act at the next SYNC).
    pub fn queue_quick_stop(&mut self, now: Timestamp) {
        for k in 0..self.nodes.len() {
            let rpdo = protocol::process_data::Rpdo1 {
                controlword: Controlword(0x0002),
                ..Default::default()
            };
            self.transmit(rpdo.frame(self.nodes[k]));
        }
        self.produce_sync(now);
    }

    /// Queue a SYNC from the producer (after what is queued already).
    pub fn produce_sync(&mut self, now: Timestamp) {
        self.sync.send_now(now);
        while let Some(f) = self.sync.poll_transmit() {
            self.transmit(f);
        }
    }

    /// The next frame to send: the queued ones, then the SDO clients'.
    pub fn poll_transmit(&mut self, now: Timestamp) -> Option<Frame> {
        let frame = self
            .transmit
            .pop_front()
            .or_else(|| self.sdo.poll_transmit())
            .or_else(|| self.producer.as_mut().and_then(|p| p.poll_transmit()))?;
        self.counts.sent += 1;
        if is_sync(&frame) {
            self.counts.syncs += 1;
            self.confirm_losses(now);
        }
        self.meter.record(&frame);
        Some(frame)
    }

    /// The next event, if any.
    pub fn poll_event(&mut self) -> Option<MasterEvent> {
        self.events.pop_front()
    }

    /// When [`Master::handle_timeout`] is due next: the SDO clients, the
    /// heartbeat consumer, a pending loss's fallback, the bring-up.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        let sdo = self.sdo.poll_timeout();
        [
            sdo,
            self.producer.as_ref().and_then(|p| p.poll_timeout()),
            self.heartbeat.poll_timeout(),
            self.losses.poll_timeout(),
            self.bringup.as_ref().and_then(Bringup::poll_timeout),
            self.exchange
                .as_ref()
                .and_then(|x| x.open.then_some(x.deadline)),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Run the timers due at `now`.
    pub fn handle_timeout(&mut self, now: Timestamp) {
        self.sdo.handle_timeout(now);
        if let Some(p) = self.producer.as_mut() {
            p.handle_timeout(now);
        }
        if self.heartbeat.poll_timeout().is_some_and(|t| t <= now) {
            self.heartbeat.handle_timeout(now);
        }
        self.drain_heartbeat_events(now);
        self.confirm_losses(now);
        self.advance_bringup(now);
        if self
            .exchange
            .as_ref()
            .is_some_and(|x| x.open && now >= x.deadline)
        {
            self.close_cycle(now);
        }
    }

    /// A frame received at `now`; its parsed form for the caller (the cycle
    /// reads the TPDOs), `None` when it is no CANopen message.
    pub fn handle_frame(&mut self, now: Timestamp, frame: &Frame) -> Option<Message> {
        self.counts.received += 1;
        self.meter.record(frame);
        let msg = Message::parse(frame).ok();
        match &msg {
            Some(Message::SdoResponse { node, .. }) => {
                self.sdo.handle_response(now, *node, frame);
                // a touch-probe read the open cycle waits for (lockstep)
                self.close_if_complete(now);
            }
            Some(Message::Heartbeat { node, .. }) => {
                let _ = self.heartbeat.handle_frame(now, frame);
                if frame.data().first() == Some(&0) {
                    self.booted.push(*node);
                }
            }
            Some(Message::Emcy { node, emcy })
                if emcy.code.0 != 0 && self.index_of(*node).is_some() =>
            {
                self.alarms.push(Alarm::Emcy(*node, emcy.code.0));
            }
            Some(Message::Tpdo { n, node, data }) => {
                if let Some(k) = self.index_of(*node) {
                    self.take_tpdo(now, k, usize::from(*n), data.as_slice());
                }
            }
            _ => {}
        }
        self.drain_heartbeat_events(now);
        self.advance_bringup(now);
        msg
    }

    /// Start an SDO exchange with `node`: an upload of `index:sub`, or a
    /// download of `data`, with up to `attempts` attempts. Its result is
    /// taken with [`Master::take_sdo`].
    pub fn start_sdo(
        &mut self,
        now: Timestamp,
        node: NodeId,
        index: u16,
        sub: u8,
        data: Option<&[u8]>,
        attempts: u32,
    ) -> Result<(), MasterError> {
        self.sdo
            .start(now, node, (Index(index), SubIndex(sub)), data, attempts)
            .map_err(|e| start_error(node, e))
    }

    /// As [`Master::start_sdo`], each attempt waiting `timeout` for the
    /// answer (`--store`'s save: `bus.store_timeout_ms`).
    pub fn start_sdo_waiting(
        &mut self,
        now: Timestamp,
        node: NodeId,
        (index, sub): (u16, u8),
        data: Option<&[u8]>,
        attempts: u32,
        timeout: Duration,
    ) -> Result<(), MasterError> {
        self.sdo
            .start_waiting(
                now,
                node,
                (Index(index), SubIndex(sub)),
                data,
                attempts,
                timeout,
            )
            .map_err(|e| start_error(node, e))
    }

    /// Whether an SDO exchange with `node` is in flight.
    pub fn sdo_busy(&self, node: NodeId) -> bool {
        self.sdo.busy(node)
    }

    /// Take the finished SDO exchange of `node`, if any.
    pub fn take_sdo(&mut self, node: NodeId) -> Option<Result<Transfer, MasterError>> {
        let f = self.sdo.take(node)?;
        Some(sdo_result(node, f.index.0, f.sub.0, f.result))
    }

    /// Cancel `node`'s SDO exchange, if any (an abort frame goes out, CiA
    /// 301 §7.2.4.3.17); nothing is left to take.
    pub fn cancel_sdo(&mut self, node: NodeId, abort: SdoAbort) {
        self.sdo.cancel(node, abort);
    }

    /// Begin bring-up of every node with `cfg` ([`super::bringup`]); its end
    /// is a [`MasterEvent::BroughtUp`] or [`MasterEvent::BringupFailed`].
    pub fn start_bringup(&mut self, now: Timestamp, cfg: &Config, opts: BringupOptions) {
        let mut b = Bringup {
            cfg: Box::new(cfg.clone()),
            opts,
            ids: Vec::with_capacity(self.nodes.len()),
            stage: Stage::Idle,
        };
        b.stage = if opts.dry_run {
            b.identify(0)
        } else {
            Stage::Boot {
                attempt: 0,
                missing: self.nodes.clone(),
                deadline: now,
            }
        };
        self.bringup = Some(b);
        self.advance_bringup(now);
    }

    /// Whether bring-up is running.
    pub fn bringing_up(&self) -> bool {
        self.bringup.is_some()
    }

    /// Begin the cyclic exchange (after bring-up): from now on TPDO1 and
    /// TPDO2 of every node are the cycle's measurements (docs/ARCHITECTURE.md,
    /// "Time model").
    pub fn start_cycling(&mut self, settings: CycleSettings) {
        self.tpdo.max_missed_in_row = settings.max_missed_in_row;
        let mut samples = [DriveSample::default(); DRIVES];
        for (sample, held) in samples.iter_mut().zip(self.tpdo2_held) {
            if let Some(t) = held {
                sample.take_tpdo2(&t);
            }
        }
        self.exchange = Some(Exchange {
            settings,
            open: false,
            deadline: Timestamp::from_micros(0),
            cycle: 0,
            got: [[false; 2]; DRIVES],
            in_row: [0; DRIVES],
            since_tpdo2: [0; DRIVES],
            fresh_tpdo2: [false; DRIVES],
            samples,
            values: [[None; 4]; DRIVES],
            prev_status: [0; DRIVES],
            pending_read: [None; DRIVES],
        });
    }

    /// Send SYNC (after anything queued: the last cycle's RPDOs in fast
    /// pace) and open its cycle: its TPDOs are awaited until the deadline of
    /// [`CycleSettings`]; [`MasterEvent::CycleInputs`] closes it. The
    /// cycle's number is the SYNC's (every SYNC steps the lockstep world,
    /// also those of a quick stop and a recovery, so the numbers stay those
    /// of the truth log's rows). Fails, sending nothing, when the exchange
    /// was not started.
    pub fn begin_cycle(&mut self, now: Timestamp) -> Result<u64, MasterError> {
        let cycle = self.syncs_queued;
        let x = self.exchange.as_mut().ok_or(MasterError::NotCycling)?;
        x.open = true;
        x.cycle = cycle;
        x.got = [[false; 2]; DRIVES];
        x.deadline = now + x.settings.first_wait;
        self.produce_sync(now);
        Ok(cycle)
    }

    /// End the cyclic exchange (the stop, a recovery's re-enable): TPDOs
    /// are no longer measurements; the counters stay.
    pub fn stop_cycling(&mut self) {
        self.exchange = None;
        self.recovery = None;
    }

    /// TPDOs missing or late so far.
    pub fn tpdo_stats(&self) -> &TpdoStats {
        &self.tpdo
    }

    /// A TPDO of leg `k` into its sample; counted for the open cycle, or as
    /// late between cycles. An event-driven TPDO2 counts for no cycle: it
    /// updates the held values whenever it comes.
    fn take_tpdo(&mut self, now: Timestamp, k: usize, n: usize, data: &[u8]) {
        let tpdo2 = match n {
            2 => match Tpdo2::parse(data) {
                Ok(t) => {
                    self.tpdo2_held[k] = Some(t);
                    Some(t)
                }
                Err(_) => return,
            },
            _ => None,
        };
        let Some(x) = self.exchange.as_mut() else {
            return;
        };
        let which = match (n, tpdo2) {
            (1, _) => {
                let Ok(t) = Tpdo1::parse(data) else { return };
                x.samples[k].position_counts = t.position;
                x.samples[k].velocity_counts_per_s = t.velocity;
                0
            }
            (2, Some(t)) => {
                x.samples[k].take_tpdo2(&t);
                x.since_tpdo2[k] = 0;
                x.fresh_tpdo2[k] = true;
                if !x.settings.tpdo2_every_sync {
                    if x.open {
                        x.got[k][1] = true;
                    }
                    return;
                }
                1
            }
            _ => return,
        };
        if !x.open {
            // After its cycle's deadline: it updates the held value, it
            // does not count for the next SYNC. In lockstep the world
            // waited for the drive, so its run of missing cycles ends here;
            // one that never comes still stops the run.
            self.tpdo.late_frames[k] += 1;
            if x.settings.lockstep {
                x.in_row[k] = 0;
            }
            return;
        }
        if x.settings.lockstep && x.got.iter().all(|g| !g[0] && !g[1]) {
            // The world has stepped: every drive publishes now.
            x.deadline = x.deadline.min(now + x.settings.grace);
        }
        x.got[k][which] = true;
        self.close_if_complete(now);
    }

    /// Close the open cycle once every awaited TPDO has come and, in
    /// lockstep, every touch-probe read that an earlier cycle started has
    /// its answer too: a latched value then reaches the sequence in the
    /// cycle after the one whose status showed it, however long the SDO
    /// round trip took in wall time (the lockstep world waits, as it waits
    /// for the TPDOs; docs/ARCHITECTURE.md, "Time model"). Past the cycle's
    /// deadline it closes anyway ([`Master::handle_timeout`]) and the value
    /// comes a cycle later.
    fn close_if_complete(&mut self, now: Timestamp) {
        let Some(x) = self.exchange.as_ref().filter(|x| x.open) else {
            return;
        };
        let every_sync = x.settings.tpdo2_every_sync;
        let tpdos = x.got.iter().all(|g| g[0] && (g[1] || !every_sync));
        let reads = !x.settings.lockstep
            || x.pending_read
                .iter()
                .zip(&self.nodes)
                .all(|(read, node)| read.is_none() || !self.sdo.busy(*node));
        if tpdos && reads {
            self.close_cycle(now);
        }
    }

    /// Close the open cycle: count what is missing, raise
    /// [`MasterError::TpdosMissing`] past the limit, read the touch-probe
    /// values by SDO without blocking, and hand out the measurements.
    fn close_cycle(&mut self, now: Timestamp) {
        let Some(mut x) = self.exchange.take() else {
            return;
        };
        x.open = false;
        let mut missing_now = 0u8;
        let expected = [true, x.settings.tpdo2_every_sync];
        for k in 0..DRIVES {
            if !x.got[k][1] {
                x.since_tpdo2[k] = x.since_tpdo2[k].saturating_add(1);
            }
            let missed = (0..2).filter(|p| expected[*p] && !x.got[k][*p]).count();
            if missed == 0 {
                x.in_row[k] = 0;
                continue;
            }
            missing_now += missed as u8;
            self.tpdo.missing_frames[k] += missed as u64;
            x.in_row[k] += 1;
            self.tpdo.longest_run_cycles = self.tpdo.longest_run_cycles.max(x.in_row[k]);
        }
        if missing_now > 0 {
            self.tpdo.cycles_with_missing += 1;
            tracing::debug!(
                cycle = x.cycle,
                missing = missing_now,
                "TPDOs missing, last values held"
            );
        }
        if let Some(k) = (0..DRIVES).find(|k| x.in_row[*k] > x.settings.max_missed_in_row) {
            self.overrun = Some(MasterError::TpdosMissing {
                node: self.nodes[k].get(),
                cycles: x.in_row[k],
                cycle: x.cycle,
            });
        } else if let Some(limit) = x.settings.tpdo2_deadline_cycles
            && let Some(k) = (0..DRIVES).find(|k| x.since_tpdo2[*k] > limit)
        {
            // An event-driven TPDO2 refreshed by its event timer that
            // stopped coming: its held values can no longer be trusted.
            self.overrun = Some(MasterError::TpdosMissing {
                node: self.nodes[k].get(),
                cycles: x.since_tpdo2[k],
                cycle: x.cycle,
            });
        }
        // Touch-probe values: drop cleared ones, take finished reads, start
        // new ones (CiA 402-2 §60BA..60BD, read once their stored bit is set).
        for k in 0..DRIVES.min(self.nodes.len()) {
            let st = x.samples[k].probe_status;
            for l in Latch::ALL {
                let bit = l.status_bit();
                if st & bit == 0 || x.prev_status[k] & bit == 0 && x.values[k][l as usize].is_some()
                {
                    x.values[k][l as usize] = None;
                }
            }
            let node = self.nodes[k];
            if let Some(r) = self.take_sdo(node)
                && let Some(l) = x.pending_read[k].take()
                && let Ok(Transfer::Uploaded { data, .. }) = r
                && data.len() >= 4
                && st & l.status_bit() != 0
            {
                let d = data.as_bytes();
                x.values[k][l as usize] = Some(i32::from_le_bytes([d[0], d[1], d[2], d[3]]));
            }
            if x.pending_read[k].is_none() && !self.sdo_busy(node) {
                let want = Latch::ALL
                    .into_iter()
                    .find(|l| st & l.status_bit() != 0 && x.values[k][*l as usize].is_none());
                if let Some(l) = want
                    && self.start_sdo(now, node, l.index(), 0, None, 1).is_ok()
                {
                    x.pending_read[k] = Some(l);
                }
            }
            x.prev_status[k] = st;
            x.samples[k].probe_values = x.values[k];
        }
        self.events.push_back(MasterEvent::CycleInputs {
            inputs: Inputs {
                cycle: x.cycle,
                drives: x.samples,
            },
            tpdo_missing: missing_now,
        });
        self.exchange = Some(x);
    }

    /// Begin the recovery after a fault (docs/RELIABILITY.md): the cyclic
    /// exchange with `settings` (a TPDO missing here is counted but does
    /// not stop it), and the CiA 402 walk of every drive to Operation
    /// enabled by RPDO1 with zero torque, one step per cycle
    /// ([`Master::recovery_step`]), within `timeout`.
    pub fn start_recovery(&mut self, now: Timestamp, settings: CycleSettings, timeout: Duration) {
        self.start_cycling(CycleSettings {
            max_missed_in_row: u32::MAX,
            ..settings
        });
        self.recovery = Some(Recovery {
            controlword: [Controlword(0); DRIVES],
            deadline: now + timeout,
            timeout,
        });
    }

    /// One step of the recovery's walk, with a cycle's inputs: `Some(Ok)`
    /// when every drive's TPDOs came and show Operation enabled, an error
    /// naming the first drive not enabled past the timeout, else `None`
    /// with each drive's next controlword queued in RPDO1 (CiA 402-2
    /// §6.3.2; a fault reset is the rising edge of bit 7, transition 15).
    /// The exchange ends with the walk.
    pub fn recovery_step(
        &mut self,
        now: Timestamp,
        inputs: &Inputs,
        tpdo_missing: u8,
    ) -> Option<Result<(), MasterError>> {
        // An event-driven TPDO2 holds a changed statusword back for its
        // inhibit time: a drive counts as enabled only on a TPDO2 sent since
        // the walk began (its event timer brings one when nothing changes).
        let fresh = self.exchange.as_ref().map_or([false; DRIVES], |x| {
            std::array::from_fn(|k| x.settings.tpdo2_every_sync || x.fresh_tpdo2[k])
        });
        let r = self.recovery.as_mut()?;
        let states = inputs
            .drives
            .map(|d| Statusword(d.statusword).power_state());
        let enabled = |k: usize| fresh[k] && states[k] == Some(PowerState::OperationEnabled);
        let end = if tpdo_missing == 0 && (0..DRIVES).all(enabled) {
            Some(Ok(()))
        } else if now > r.deadline {
            let k = (0..DRIVES).find(|k| !enabled(*k)).unwrap_or(0);
            Some(Err(MasterError::NotEnabled {
                node: self.nodes.get(k).map_or(0, |n| n.get()),
                statusword: inputs.drives[k].statusword,
                timeout_ms: r.timeout.as_millis() as u64,
                error_code: None,
            }))
        } else {
            None
        };
        if end.is_some() {
            // Ends the walk too (`stop_cycling` clears `recovery`).
            self.stop_cycling();
            return end;
        }
        for (k, state) in states.iter().enumerate() {
            if let Some(state) = *state {
                r.controlword[k] =
                    next_controlword(state, Target::OperationEnabled, r.controlword[k]);
            }
        }
        let controlwords = r.controlword;
        for (k, controlword) in controlwords.into_iter().enumerate() {
            let Some(node) = self.nodes.get(k).copied() else {
                break;
            };
            let rpdo = protocol::process_data::Rpdo1 {
                controlword,
                ..Default::default()
            };
            self.transmit(rpdo.frame(node));
        }
        None
    }

    /// The run stopped on TPDOs missing too many cycles in a row, once.
    pub fn take_overrun(&mut self) -> Option<MasterError> {
        self.overrun.take()
    }

    fn drain_heartbeat_events(&mut self, now: Timestamp) {
        while let Some(e) = self.heartbeat.poll_event() {
            match e {
                HeartbeatEvent::HeartbeatLost(n) => {
                    self.losses.overdue(n, now, self.counts.syncs);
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

    fn confirm_losses(&mut self, now: Timestamp) {
        while let Some(n) = self.losses.poll_confirmed(now, self.counts.syncs) {
            self.alarms.push(Alarm::HeartbeatLost(n));
        }
    }

    fn index_of(&self, node: NodeId) -> Option<usize> {
        self.nodes.iter().position(|n| *n == node)
    }

    fn advance_bringup(&mut self, now: Timestamp) {
        let Some(mut b) = self.bringup.take() else {
            return;
        };
        match b.advance(now, self) {
            None => self.bringup = Some(b),
            Some(Ok(())) => self
                .events
                .push_back(MasterEvent::BroughtUp(std::mem::take(&mut b.ids))),
            Some(Err(e)) => {
                for n in self.nodes.clone() {
                    self.cancel_sdo(n, SdoAbort::GeneralError);
                }
                self.events.push_back(MasterEvent::BringupFailed(e));
            }
        }
    }
}

/// How the cyclic exchange waits for a SYNC's TPDOs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleSettings {
    /// Lockstep world (`--pace fast`): the world steps when the drives
    /// have the SYNC, then every drive publishes at once, so after the
    /// first TPDO the others get `grace`; a late TPDO ends its node's run of
    /// missing cycles.
    pub lockstep: bool,
    /// How long the first TPDO of a SYNC is awaited.
    pub first_wait: Duration,
    /// Lockstep: how long the others are awaited after the first.
    pub grace: Duration,
    /// More cycles in a row with a TPDO of one node missing stop the run.
    pub max_missed_in_row: u32,
    /// TPDO2 comes on every SYNC (transmission type 1) and is awaited with
    /// TPDO1; otherwise it is event-driven, and its last values are held.
    pub tpdo2_every_sync: bool,
    /// Event-driven TPDO2 with an event timer: more SYNCs than this without
    /// a drive's TPDO2 stop the run (None: no event timer, no deadline).
    pub tpdo2_deadline_cycles: Option<u32>,
}

/// TPDOs that did not come by their cycle's deadline: held, counted, a stop
/// only after more than `max_missed_in_row` cycles in a row.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct TpdoStats {
    /// TPDO frames missing, per leg.
    pub missing_frames: [u64; DRIVES],
    /// TPDO frames that came after their cycle's deadline, before the next
    /// SYNC, per leg. In fast pace such a node is not missing: the lockstep
    /// world waits for it, so a late TPDO is the host being slow, not a
    /// lost drive.
    pub late_frames: [u64; DRIVES],
    /// Cycles in which at least one TPDO was missing.
    pub cycles_with_missing: u64,
    /// The longest run of cycles in a row with a TPDO of one node missing.
    pub longest_run_cycles: u32,
    /// `bus.max_missed_tpdo_cycles`: more in a row stop the run.
    pub max_missed_in_row: u32,
}

/// The cyclic exchange's state (docs/ARCHITECTURE.md, "Time model").
#[derive(Debug)]
struct Exchange {
    settings: CycleSettings,
    /// A SYNC was sent and its TPDOs are awaited.
    open: bool,
    deadline: Timestamp,
    cycle: u64,
    /// Per leg: TPDO1, TPDO2 of the open cycle came.
    got: [[bool; 2]; DRIVES],
    /// Per leg: cycles in a row with a TPDO missing.
    in_row: [u32; DRIVES],
    /// Per leg: cycles closed since its last TPDO2.
    since_tpdo2: [u32; DRIVES],
    /// Per leg: a TPDO2 came since the exchange started (its values are
    /// not the ones held from before).
    fresh_tpdo2: [bool; DRIVES],
    /// The last values of every leg (held when a TPDO is missing).
    samples: [DriveSample; DRIVES],
    /// Touch-probe values read by SDO, per leg and latch.
    values: [[Option<i32>; 4]; DRIVES],
    prev_status: [u16; DRIVES],
    /// The latch whose value is being read, per leg.
    pending_read: [Option<Latch>; DRIVES],
}

/// Where bring-up is.
#[derive(Debug)]
enum Stage {
    /// Not begun (only while it is built).
    Idle,
    /// NMT reset communication sent to `missing` at attempt `attempt`; their
    /// boot-ups awaited until `deadline`.
    Boot {
        attempt: u32,
        missing: Vec<NodeId>,
        deadline: Timestamp,
    },
    /// The uploads of [`bringup::READS`] at leg `leg`.
    Identify {
        leg: usize,
        queue: VecDeque<ObjectRead>,
        readings: Readings,
        current: Option<ObjectRead>,
    },
    /// The downloads of [`bringup::plan_writes`] at leg `leg`.
    Configure {
        leg: usize,
        writes: VecDeque<PlannedWrite>,
        current: Option<PlannedWrite>,
    },
    /// NMT start sent (attempt `attempt`); every heartbeat must say
    /// Operational by `deadline`.
    Start { attempt: u32, deadline: Timestamp },
    /// The CiA 402 walk of leg `leg`, to be Operation enabled by `deadline`.
    Enable {
        leg: usize,
        deadline: Timestamp,
        cw: Controlword,
        step: EnableStep,
    },
}

/// One leg's CiA 402 walk: read the statusword, write the next controlword.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum EnableStep {
    /// Read 0x6041 next.
    Read,
    /// 0x6041 being read.
    Reading,
    /// 0x6040 being written.
    Writing,
    /// No CiA 402 state in the statusword: read again at this time.
    Pause(Timestamp),
    /// The walk timed out in Fault: 0x603F being read for the reason.
    ReadingErrorCode(u16),
}

#[derive(Debug)]
struct Bringup {
    cfg: Box<Config>,
    opts: BringupOptions,
    ids: Vec<Identity>,
    stage: Stage,
}

/// A node whose statusword has no CiA 402 state is read again after this.
const UNKNOWN_STATE_PAUSE: Duration = Duration::from_millis(5);

impl Bringup {
    fn poll_timeout(&self) -> Option<Timestamp> {
        match &self.stage {
            Stage::Boot { deadline, .. } | Stage::Start { deadline, .. } => Some(*deadline),
            Stage::Enable {
                step: EnableStep::Pause(t),
                ..
            } => Some(*t),
            _ => None,
        }
    }

    fn identify(&self, leg: usize) -> Stage {
        Stage::Identify {
            leg,
            queue: bringup::READS.iter().copied().collect(),
            readings: Readings::default(),
            current: None,
        }
    }

    /// Go as far as possible at `now`: `None` while waiting, the end once
    /// bring-up has finished or failed.
    fn advance(&mut self, now: Timestamp, m: &mut Master) -> Option<Result<(), MasterError>> {
        loop {
            match self.step(now, m) {
                Ok(true) => {}
                Ok(false) => return None,
                Err(e) => return Some(Err(e)),
            }
            if matches!(self.stage, Stage::Idle) {
                return Some(Ok(()));
            }
        }
    }

    /// One step: `Ok(true)` when the stage changed (step again), `Ok(false)`
    /// when waiting. The `Idle` stage after a step means finished.
    fn step(&mut self, now: Timestamp, m: &mut Master) -> Result<bool, MasterError> {
        match self.stage {
            Stage::Idle => Ok(false),
            Stage::Boot { .. } => self.boot(now, m),
            Stage::Identify { .. } => self.identify_step(now, m),
            Stage::Configure { .. } => self.configure_step(now, m),
            Stage::Start { .. } => self.start(now, m),
            Stage::Enable { .. } => self.enable(now, m),
        }
    }

    /// NMT reset communication to the silent nodes, their boot-ups awaited (CiA 301 §7.2.8.3.1).
    fn boot(&mut self, now: Timestamp, m: &mut Master) -> Result<bool, MasterError> {
        let cfg = &*self.cfg;
        let Stage::Boot {
            attempt,
            missing,
            deadline,
        } = &mut self.stage
        else {
            return Ok(false);
        };
        // A node started before us has booted already; a reset
        // communication makes every node announce itself, and
        // resets its communication objects to their defaults
        // before we configure them (CiA 301 §7.2.8.3.2.1).
        if *attempt > 0 {
            missing.retain(|n| !m.booted.contains(n));
            if missing.is_empty() {
                tracing::info!(attempt = *attempt, "all nodes booted");
                self.stage = self.identify(0);
                return Ok(true);
            }
        }
        if now < *deadline {
            return Ok(false);
        }
        if *attempt >= cfg.bus.boot_attempts {
            return Err(MasterError::NoBootUp {
                node: missing[0].get(),
                attempts: *attempt,
            });
        }
        if *attempt > 0 {
            tracing::warn!(
                attempt = *attempt,
                ?missing,
                "no boot-up yet; resetting communication again"
            );
        }
        *attempt += 1;
        m.booted.clear();
        for n in missing.iter() {
            m.transmit(NmtMessage::new(NmtCommand::ResetCommunication, NmtTarget::Node(*n)).emit());
        }
        *deadline = now + cfg.bus.boot_timeout();
        Ok(false)
    }

    /// The uploads of [`bringup::READS`] at one leg, then [`bringup::evaluate`].
    fn identify_step(&mut self, now: Timestamp, m: &mut Master) -> Result<bool, MasterError> {
        let cfg = &*self.cfg;
        let attempts = cfg.bus.sdo_attempts;
        let Stage::Identify {
            leg,
            queue,
            readings,
            current,
        } = &mut self.stage
        else {
            return Ok(false);
        };
        let node = m.nodes[*leg];
        if let Some(read) = *current {
            let Some(r) = m.take_sdo(node) else {
                return Ok(false);
            };
            *current = None;
            match (r, read.need) {
                (Ok(t), _) => {
                    let data = transfer_bytes(t);
                    // 0x60E3:0 is the number of homing methods.
                    if (read.index, read.sub) == (0x60E3, 0) {
                        let count = data.first().copied().unwrap_or(0);
                        for s in (1..=count).rev() {
                            queue.push_front(ObjectRead {
                                index: 0x60E3,
                                sub: s,
                                need: Need::Required,
                            });
                        }
                    }
                    readings.insert(read.index, read.sub, Some(data));
                }
                (Err(MasterError::SdoAbort { abort, .. }), Need::Optional) if abort.is_absent() => {
                    readings.insert(read.index, read.sub, None);
                }
                (Err(e), Need::Tolerated) => {
                    tracing::warn!(
                        node = node.get(),
                        "{:#06x}:{} not readable: {e}",
                        read.index,
                        read.sub
                    );
                    readings.insert(read.index, read.sub, None);
                }
                (Err(e), _) => return Err(e),
            }
        }
        if let Some(read) = queue.pop_front() {
            m.start_sdo(now, node, read.index, read.sub, None, attempts)?;
            *current = Some(read);
            return Ok(false);
        }
        let id = bringup::evaluate(cfg, *leg, node, self.opts, readings)?;
        self.ids.push(id);
        let next = *leg + 1;
        self.stage = if next < m.nodes.len() {
            self.identify(next)
        } else {
            self.plan_all()?;
            self.configure(0)
        };
        Ok(true)
    }

    /// The downloads of [`bringup::plan_writes`] at one leg; after the last leg, NMT start.
    fn configure_step(&mut self, now: Timestamp, m: &mut Master) -> Result<bool, MasterError> {
        let cfg = &*self.cfg;
        let attempts = cfg.bus.sdo_attempts;
        let Stage::Configure {
            leg,
            writes,
            current,
        } = &mut self.stage
        else {
            return Ok(false);
        };
        let node = m.nodes[*leg];
        if let Some(w) = current.take() {
            let Some(r) = m.take_sdo(node) else {
                *current = Some(w);
                return Ok(false);
            };
            let rec = &mut self.ids[*leg].bringup;
            match (w.origin, r) {
                (WriteOrigin::InitList(at, k), Ok(_)) => {
                    rec.init_list.push(crate::identity::InitAnswer {
                        field: format!("drives[{at}].sdo[{k}]"),
                        object: format!("{:#06x}:{}", w.index, w.sub),
                        name: cfg.drives[at].init[k].name.clone(),
                        value: cfg.drives[at].init[k].value.clone(),
                        answer: "written".to_owned(),
                    });
                }
                (WriteOrigin::InitList(at, k), Err(e)) => {
                    return Err(MasterError::InitWrite {
                        field: format!("drives[{at}].sdo[{k}]"),
                        source: Box::new(e),
                    });
                }
                (WriteOrigin::Store, Ok(_)) => {
                    rec.stored = Some("saved (0x1010:1 \"save\" confirmed)".to_owned());
                }
                (WriteOrigin::Store, Err(e)) => {
                    return Err(MasterError::InitWrite {
                        field: "--store".to_owned(),
                        source: Box::new(e),
                    });
                }
                (WriteOrigin::Gateway, r) => {
                    r?;
                }
            }
        }
        if let Some(w) = writes.pop_front() {
            // "save" once, waiting bus.store_timeout_ms: a drive writes its
            // flash before it answers, and a repeated request would be a
            // second save
            if w.origin == WriteOrigin::Store {
                let wait = cfg.bus.store_timeout();
                m.start_sdo_waiting(now, node, (w.index, w.sub), Some(&w.bytes), 1, wait)?;
            } else {
                m.start_sdo(now, node, w.index, w.sub, Some(&w.bytes), attempts)?;
            }
            *current = Some(w);
            return Ok(false);
        }
        tracing::info!(
            node = node.get(),
            mode = self.ids[*leg].bringup.mode.name(),
            "configured: PDOs, heartbeat, SYNC period, max torque, mode"
        );
        let next = *leg + 1;
        if next < m.nodes.len() {
            self.stage = self.configure(next);
            return Ok(true);
        }
        m.monitor_heartbeats(u16::try_from(cfg.bus.heartbeat_timeout_ms).unwrap_or(u16::MAX));
        m.transmit(NmtMessage::new(NmtCommand::Start, NmtTarget::All).emit());
        tracing::info!("NMT start sent to all nodes");
        self.stage = Stage::Start {
            attempt: 1,
            deadline: now + start_wait(cfg),
        };
        Ok(true)
    }

    /// Every heartbeat must say Operational; NMT start again to those that do not.
    fn start(&mut self, now: Timestamp, m: &mut Master) -> Result<bool, MasterError> {
        let cfg = &*self.cfg;
        let Stage::Start { attempt, deadline } = &mut self.stage else {
            return Ok(false);
        };
        // An NMT command has no acknowledgement (CiA 301 §7.2.8.3.1):
        // one lost on the bus leaves a drive pre-operational,
        // ignoring SYNC and RPDOs. A node that has not reported
        // Operational within three heartbeat periods gets NMT start
        // again, at most bus.boot_attempts times in all.
        let missing: Vec<NodeId> = m
            .nodes
            .iter()
            .copied()
            .filter(|n| m.node_state(*n) != Some(NodeState::Operational))
            .collect();
        if missing.is_empty() {
            let first = self
                .opts
                .enable_only
                .and_then(|only| m.nodes.iter().position(|n| *n == only))
                .unwrap_or(0);
            self.stage = Stage::Enable {
                leg: first,
                deadline: now + cfg.bus.enable_timeout(),
                cw: Controlword(0),
                step: EnableStep::Read,
            };
            return Ok(true);
        }
        if now < *deadline {
            return Ok(false);
        }
        if *attempt >= cfg.bus.boot_attempts {
            return Err(MasterError::NotOperational {
                node: missing[0].get(),
                attempts: *attempt,
            });
        }
        tracing::warn!(
            attempt = *attempt,
            ?missing,
            "not operational yet; NMT start again"
        );
        for n in &missing {
            m.transmit(NmtMessage::new(NmtCommand::Start, NmtTarget::Node(*n)).emit());
        }
        *attempt += 1;
        *deadline = now + start_wait(cfg);
        Ok(false)
    }

    /// One leg's CiA 402 walk to Operation enabled (CiA 402-2 §6.3.2) by SDO.
    fn enable(&mut self, now: Timestamp, m: &mut Master) -> Result<bool, MasterError> {
        let cfg = &*self.cfg;
        let attempts = cfg.bus.sdo_attempts;
        let Stage::Enable {
            leg,
            deadline,
            cw,
            step,
        } = &mut self.stage
        else {
            return Ok(false);
        };
        let node = m.nodes[*leg];
        match *step {
            EnableStep::Read => {
                m.start_sdo(now, node, 0x6041, 0, None, attempts)?;
                *step = EnableStep::Reading;
                Ok(false)
            }
            EnableStep::Pause(t) => {
                if now < t {
                    return Ok(false);
                }
                *step = EnableStep::Read;
                Ok(true)
            }
            EnableStep::Writing => {
                let Some(r) = m.take_sdo(node) else {
                    return Ok(false);
                };
                r?;
                *step = EnableStep::Read;
                Ok(true)
            }
            EnableStep::ReadingErrorCode(statusword) => {
                let Some(r) = m.take_sdo(node) else {
                    return Ok(false);
                };
                // 0x603F is optional: absent or unreadable → None.
                let error_code = r
                    .ok()
                    .map(transfer_bytes)
                    .map(|b| u16::try_from(u32_of(&b) & 0xFFFF).unwrap_or(0));
                Err(MasterError::NotEnabled {
                    node: node.get(),
                    statusword,
                    timeout_ms: cfg.bus.enable_timeout_ms,
                    error_code,
                })
            }
            EnableStep::Reading => {
                let Some(r) = m.take_sdo(node) else {
                    return Ok(false);
                };
                let b = transfer_bytes(r?);
                let sw = Statusword(u16::try_from(u32_of(&b) & 0xFFFF).unwrap_or(0));
                // The newest statusword of the drive, by SDO here: an
                // event-driven TPDO2 may still hold an older one back for
                // its inhibit time, and the cyclic exchange starts from it.
                let held = m.tpdo2_held[*leg].get_or_insert_with(Default::default);
                held.statusword = sw;
                let state = sw.power_state();
                if state == Some(PowerState::OperationEnabled) {
                    tracing::info!(node = node.get(), "operation enabled (CST)");
                    let next = *leg + 1;
                    if next >= m.nodes.len() || self.opts.enable_only.is_some() {
                        self.stage = Stage::Idle;
                        return Ok(true);
                    }
                    self.stage = Stage::Enable {
                        leg: next,
                        deadline: now + cfg.bus.enable_timeout(),
                        cw: Controlword(0),
                        step: EnableStep::Read,
                    };
                    return Ok(true);
                }
                if now > *deadline {
                    if state == Some(PowerState::Fault) {
                        // what keeps a drive in Fault: 0x603F
                        m.start_sdo(now, node, 0x603F, 0, None, attempts)?;
                        *step = EnableStep::ReadingErrorCode(sw.0);
                        return Ok(false);
                    }
                    return Err(MasterError::NotEnabled {
                        node: node.get(),
                        statusword: sw.0,
                        timeout_ms: cfg.bus.enable_timeout_ms,
                        error_code: None,
                    });
                }
                let Some(state) = state else {
                    *step = EnableStep::Pause(now + UNKNOWN_STATE_PAUSE);
                    return Ok(false);
                };
                *cw = next_controlword(state, Target::OperationEnabled, *cw);
                m.start_sdo(now, node, 0x6040, 0, Some(&cw.0.to_le_bytes()), attempts)?;
                *step = EnableStep::Writing;
                Ok(false)
            }
        }
    }

    /// Every leg's writes planned ([`bringup::plan_writes`]) and, where the
    /// drive's profile has an EDS, checked against it
    /// ([`crate::dictionary::check_plan`]) before anything is written at
    /// any node: a problem at one node refuses bring-up with all of that
    /// node's reasons.
    fn plan_all(&mut self) -> Result<(), MasterError> {
        for leg in 0..self.ids.len() {
            let id = &mut self.ids[leg];
            let node = NodeId::new(id.node).unwrap_or(NodeId::MIN);
            let plan = bringup::plan_writes(&self.cfg, node, &id.bringup, self.opts.store);
            let (profile, entry) = self.cfg.drive_profile(leg);
            if let (Some(eds), Some(at)) = (&profile.dictionary, entry) {
                let file = profile
                    .eds
                    .as_deref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default();
                let c = crate::dictionary::check_plan(eds, &file, &plan);
                id.bringup.objects.extend(c.checks);
                if !c.problems.is_empty() {
                    return Err(crate::profile::ProfileRefusal::Eds {
                        node: id.node,
                        profile: format!("drives[{at}]"),
                        file,
                        problems: c.problems.join("; "),
                    }
                    .into());
                }
            }
            id.bringup.planned_writes = plan;
        }
        Ok(())
    }

    /// The Configure stage of `leg` (its planned writes), or, in a dry run,
    /// finished: the writes stay recorded, unsent.
    fn configure(&mut self, leg: usize) -> Stage {
        if self.opts.dry_run {
            return Stage::Idle;
        }
        Stage::Configure {
            leg,
            writes: self.ids[leg].bringup.planned_writes.clone().into(),
            current: None,
        }
    }
}

/// How long NMT start waits for the heartbeats to say Operational: three
/// producer periods (at least 10 ms each).
fn start_wait(cfg: &Config) -> Duration {
    Duration::from_millis(3 * u64::from(cfg.bus.heartbeat_producer_ms).max(10))
}

fn transfer_bytes(t: Transfer) -> Vec<u8> {
    match t {
        Transfer::Uploaded { data, .. } => data.into_vec(),
        Transfer::Downloaded { .. } => Vec::new(),
    }
}

fn u32_of(d: &[u8]) -> u32 {
    let mut b = [0u8; 4];
    for (i, x) in d.iter().take(4).enumerate() {
        b[i] = *x;
    }
    u32::from_le_bytes(b)
}

/// Why an SDO exchange with `node` could not start, as the master's error.
fn start_error(node: NodeId, e: StartError) -> MasterError {
    match e {
        StartError::UnknownNode => MasterError::UnknownNode(node.get()),
        StartError::Busy => MasterError::SdoBusy { node: node.get() },
    }
}

/// A finished transfer as the master's result: a timeout names the node and
/// the object, an abort is the drive's refusal (its code, typed), anything
/// else a transport failure.
fn sdo_result(
    node: NodeId,
    index: u16,
    sub: u8,
    r: Result<Transfer, SdoError>,
) -> Result<Transfer, MasterError> {
    match r {
        Ok(t) => Ok(t),
        Err(SdoError::Aborted(abort)) => Err(MasterError::SdoAbort {
            node: node.get(),
            index,
            sub,
            abort,
        }),
        Err(SdoError::Transport(TransportError::Timeout)) => Err(MasterError::SdoTimeout {
            node: node.get(),
            index,
            sub,
        }),
        Err(SdoError::Transport(error)) => Err(MasterError::SdoTransport {
            node: node.get(),
            index,
            sub,
            error,
        }),
    }
}

/// In lockstep supervision, SYNCs that must go out after a heartbeat's
/// deadline without the heartbeat before the node counts as lost: at 2 ms,
/// 20 ms of simulated time. A host stall delays every process alike, and
/// the late heartbeat is read before the cycle after the stall completes.
pub const LOCKSTEP_CONFIRM_SYNCS: u64 = 10;

/// In lockstep supervision with no SYNC going out (bring-up, stop), an
/// overdue heartbeat is a loss after this much more time.
pub const LOCKSTEP_FALLBACK: Duration = Duration::from_secs(1);

/// Overdue heartbeats waiting to be confirmed as losses.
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

    /// When the fallback of a pending loss is due.
    fn poll_timeout(&self) -> Option<Timestamp> {
        self.pending.iter().map(|p| p.2 + LOCKSTEP_FALLBACK).min()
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
        // no SYNC at all (bring-up): the fallback
        w.overdue(n(3), ms(1000), 600);
        assert_eq!(w.poll_timeout(), Some(ms(1000) + LOCKSTEP_FALLBACK));
        assert_eq!(w.poll_confirmed(ms(1999), 600), None);
        assert_eq!(w.poll_confirmed(ms(2000), 600), Some(n(3)));
    }
}
