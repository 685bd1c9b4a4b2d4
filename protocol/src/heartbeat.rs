//! Heartbeat: NMT error control by heartbeat (CiA 301 §7.2.8.3.2.1 service,
//! §7.2.8.3.2.3 protocol).
//!
//! What it is for: the heartbeat message (COB-ID 0x700 + node-ID, one byte,
//! the producer's NMT state; the boot-up message is the same frame with state
//! 0x00), the heartbeat producer driven by 0x1017 *Producer heartbeat time*
//! (ms, 0 = off), and the heartbeat consumer driven by 0x1016 *Consumer
//! heartbeat time* entries (node-ID + time in ms).
//!
//! What it guarantees: parsing never panics; a frame of any length other than
//! one byte, or with a state byte that is not one of CiA 301's four, is
//! refused with a [`HeartbeatError`]. Producer and consumer take time as a
//! parameter and never read a clock.
//!
//! What it does not do: node guarding (RTR on 0x700 + node-ID, with the
//! toggle bit) is not supported; such remote frames are refused.
//!
//! Consumer semantics (CiA 301 §7.2.8.3.2.1): monitoring of a node starts
//! with the first heartbeat received from it (a boot-up message is reported
//! but does not arm the timer); when no heartbeat arrives within the consumer
//! time, [`HeartbeatEvent::HeartbeatLost`] is reported once and monitoring of
//! that node stops until its next heartbeat, which reports
//! [`HeartbeatEvent::HeartbeatResumed`] and re-arms it.

use core::fmt;
use core::time::Duration;
use std::collections::VecDeque;

use crate::frame::{CanId, Frame};
use crate::ids::{CobId, NodeId};
use crate::nmt::NodeState;
use crate::time::Timestamp;

/// A heartbeat (or boot-up, state [`NodeState::Initialising`]) message
/// (CiA 301 §7.2.8.3.2.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Heartbeat {
    /// The producer.
    pub node: NodeId,
    /// Its NMT state.
    pub state: NodeState,
}

impl Heartbeat {
    /// Read a heartbeat from a frame on 0x701..=0x77F.
    pub fn parse(frame: &Frame) -> Result<Heartbeat, HeartbeatError> {
        let node = match frame.standard_id().and_then(CobId::new) {
            Some(cob) if cob.function_code() == CobId::HEARTBEAT_BASE => cob.node(),
            _ => None,
        }
        .ok_or(HeartbeatError::NotHeartbeat(frame.id()))?;
        if frame.is_remote() {
            return Err(HeartbeatError::Remote);
        }
        let &[byte] = frame.data() else {
            return Err(HeartbeatError::WrongLength(frame.data().len()));
        };
        let state =
            NodeState::from_heartbeat_byte(byte).ok_or(HeartbeatError::UnknownState(byte))?;
        Ok(Heartbeat { node, state })
    }

    /// The frame of this message.
    pub fn emit(&self) -> Frame {
        Frame::from_array(CobId::heartbeat(self.node), [self.state.heartbeat_byte()])
    }

    /// True for a boot-up message.
    pub fn is_boot_up(&self) -> bool {
        self.state == NodeState::Initialising
    }
}

impl fmt::Display for Heartbeat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_boot_up() {
            write!(f, "boot-up node {}", self.node)
        } else {
            write!(f, "heartbeat node {} {}", self.node, self.state)
        }
    }
}

/// Why a frame is not a valid heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeartbeatError {
    /// The identifier is not 0x701..=0x77F.
    NotHeartbeat(CanId),
    /// A remote frame: a node-guarding request, not supported.
    Remote,
    /// Not exactly one data byte.
    WrongLength(usize),
    /// The state byte is not 0x00, 0x04, 0x05 or 0x7F.
    UnknownState(u8),
}

impl fmt::Display for HeartbeatError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HeartbeatError::NotHeartbeat(id) => {
                write!(f, "identifier {id} is not a heartbeat (0x701..=0x77F)")
            }
            HeartbeatError::Remote => f.write_str("remote frame (node guarding is not supported)"),
            HeartbeatError::WrongLength(n) => write!(f, "heartbeat has {n} bytes, expected 1"),
            HeartbeatError::UnknownState(b) => write!(f, "unknown heartbeat state 0x{b:02X}"),
        }
    }
}

impl std::error::Error for HeartbeatError {}

/// The heartbeat producer of one node, configured by 0x1017 *Producer
/// heartbeat time* (CiA 301 §7.5.2.32): one heartbeat every producer time,
/// none when it is 0.
///
/// The first heartbeat is sent one producer time after the producer is
/// created or reconfigured. A heartbeat not taken by `poll_transmit` before
/// the next one is due is replaced by the newer one (only the latest state
/// matters); when the caller falls behind by several periods, the schedule
/// restarts from `now` rather than sending a burst.
#[derive(Debug, Clone)]
pub struct HeartbeatProducer {
    node: NodeId,
    period: Option<Duration>,
    next: Option<Timestamp>,
    state: NodeState,
    pending: Option<Frame>,
}

impl HeartbeatProducer {
    /// A producer for `node` with 0x1017 = `producer_time_ms` (0 = off),
    /// reporting pre-operational until told otherwise.
    pub fn new(node: NodeId, producer_time_ms: u16, now: Timestamp) -> HeartbeatProducer {
        let mut p = HeartbeatProducer {
            node,
            period: None,
            next: None,
            state: NodeState::PreOperational,
            pending: None,
        };
        p.set_producer_time_ms(now, producer_time_ms);
        p
    }

    /// Write 0x1017: restart the schedule from `now` (0 turns heartbeats off).
    pub fn set_producer_time_ms(&mut self, now: Timestamp, producer_time_ms: u16) {
        self.period =
            (producer_time_ms != 0).then(|| Duration::from_millis(u64::from(producer_time_ms)));
        self.next = self.period.map(|p| now + p);
        if self.period.is_none() {
            self.pending = None;
        }
    }

    /// The configured 0x1017 value in ms.
    pub fn producer_time_ms(&self) -> u16 {
        // The period was built from a u16 number of milliseconds.
        self.period
            .map_or(0, |p| u16::try_from(p.as_millis()).unwrap_or(u16::MAX))
    }

    /// The NMT state to report from now on.
    pub fn set_state(&mut self, state: NodeState) {
        self.state = state;
    }

    /// When the next heartbeat is due, if heartbeats are on.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        self.next
    }

    /// Let time pass: queue a heartbeat when one is due.
    pub fn handle_timeout(&mut self, now: Timestamp) {
        let (Some(next), Some(period)) = (self.next, self.period) else {
            return;
        };
        if now < next {
            return;
        }
        self.pending = Some(
            Heartbeat {
                node: self.node,
                state: self.state,
            }
            .emit(),
        );
        let following = next + period;
        self.next = Some(if following <= now {
            now + period
        } else {
            following
        });
    }

    /// The next frame to send.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.pending.take()
    }
}

/// One 0x1016 *Consumer heartbeat time* entry (CiA 301 §7.5.2.31): bits
/// 23..16 node-ID, bits 15..0 consumer time in ms; an entry with node-ID 0 or
/// time 0 is unused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ConsumerEntry {
    /// The monitored node.
    pub node: NodeId,
    /// The consumer heartbeat time in ms, > 0.
    pub time_ms: u16,
}

impl ConsumerEntry {
    /// The entry encoded in a 0x1016 sub-index value, or `None` when it is
    /// unused (node-ID 0 or above 127, or time 0).
    pub fn from_raw(raw: u32) -> Option<ConsumerEntry> {
        let node = NodeId::new(((raw >> 16) & 0xFF) as u8).ok()?;
        let time_ms = (raw & 0xFFFF) as u16;
        (time_ms != 0).then_some(ConsumerEntry { node, time_ms })
    }

    /// The 0x1016 sub-index value.
    pub fn to_raw(self) -> u32 {
        (u32::from(self.node.get()) << 16) | u32::from(self.time_ms)
    }

    /// The consumer time.
    pub fn timeout(self) -> Duration {
        Duration::from_millis(u64::from(self.time_ms))
    }
}

/// What the heartbeat consumer tells its owner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeartbeatEvent {
    /// A monitored node sent its boot-up message (it was reset or powered on).
    BootUp(NodeId),
    /// A monitored node reported a state other than the last one seen
    /// (`from` is `None` for the first heartbeat, or the first after a loss).
    StateChanged {
        /// The node.
        node: NodeId,
        /// The last state seen, if any.
        from: Option<NodeState>,
        /// The state now reported.
        to: NodeState,
    },
    /// No heartbeat from the node within its consumer time. Reported once.
    HeartbeatLost(NodeId),
    /// A heartbeat from a node previously reported lost; monitoring is re-armed.
    HeartbeatResumed(NodeId),
}

/// Why a consumer entry could not be added.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConsumerError {
    /// The node is already monitored (CiA 301 forbids two entries for one
    /// node; SDO abort 0x06040043).
    Duplicate(NodeId),
}

impl fmt::Display for ConsumerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConsumerError::Duplicate(n) => write!(f, "node {n} already has a consumer entry"),
        }
    }
}

impl std::error::Error for ConsumerError {}

/// The heartbeat consumer: monitors the heartbeats of a set of nodes.
#[derive(Debug, Clone, Default)]
pub struct HeartbeatConsumer {
    monitored: Vec<Monitored>,
    events: VecDeque<HeartbeatEvent>,
}

#[derive(Debug, Clone)]
struct Monitored {
    entry: ConsumerEntry,
    last_state: Option<NodeState>,
    deadline: Option<Timestamp>,
    lost: bool,
}

impl HeartbeatConsumer {
    /// A consumer monitoring no node.
    pub fn new() -> HeartbeatConsumer {
        HeartbeatConsumer::default()
    }

    /// Monitor `entry.node` with `entry.time_ms`.
    pub fn add(&mut self, entry: ConsumerEntry) -> Result<(), ConsumerError> {
        if self.find(entry.node).is_some() {
            return Err(ConsumerError::Duplicate(entry.node));
        }
        self.monitored.push(Monitored {
            entry,
            last_state: None,
            deadline: None,
            lost: false,
        });
        Ok(())
    }

    /// Stop monitoring `node`; true if it was monitored.
    pub fn remove(&mut self, node: NodeId) -> bool {
        let before = self.monitored.len();
        self.monitored.retain(|m| m.entry.node != node);
        self.monitored.len() != before
    }

    /// The entries, in the order they were added.
    pub fn entries(&self) -> impl Iterator<Item = ConsumerEntry> + '_ {
        self.monitored.iter().map(|m| m.entry)
    }

    /// The last state seen from `node` (`None` if never seen, not
    /// monitored, or lost).
    pub fn state_of(&self, node: NodeId) -> Option<NodeState> {
        self.find(node).and_then(|i| self.monitored[i].last_state)
    }

    /// True when `node` is monitored and currently reported lost.
    pub fn is_lost(&self, node: NodeId) -> bool {
        self.find(node).is_some_and(|i| self.monitored[i].lost)
    }

    /// Feed a frame from the bus. Frames that are not on 0x701..=0x77F, and
    /// heartbeats from unmonitored nodes, are ignored (`Ok`); a malformed
    /// heartbeat is refused and changes nothing.
    ///
    /// A heartbeat that arrives strictly after its node's deadline, before
    /// [`handle_timeout`](Self::handle_timeout) noticed, is reported as a
    /// loss followed by a resumption.
    pub fn handle_frame(&mut self, now: Timestamp, frame: &Frame) -> Result<(), HeartbeatError> {
        let is_heartbeat_id = frame
            .standard_id()
            .and_then(CobId::new)
            .is_some_and(|c| c.function_code() == CobId::HEARTBEAT_BASE && c.node().is_some());
        if !is_heartbeat_id {
            return Ok(());
        }
        let hb = Heartbeat::parse(frame)?;
        self.handle_heartbeat(now, hb);
        Ok(())
    }

    /// Feed a parsed heartbeat.
    pub fn handle_heartbeat(&mut self, now: Timestamp, hb: Heartbeat) {
        let Some(i) = self.find(hb.node) else {
            return;
        };
        let m = &mut self.monitored[i];
        if m.deadline.is_some_and(|d| now > d) {
            m.lost = true;
            m.last_state = None;
            self.events
                .push_back(HeartbeatEvent::HeartbeatLost(hb.node));
        }
        if hb.is_boot_up() {
            // A boot-up is not a heartbeat: monitoring restarts with the next one.
            m.deadline = None;
            m.lost = false;
            m.last_state = Some(NodeState::Initialising);
            self.events.push_back(HeartbeatEvent::BootUp(hb.node));
            return;
        }
        if m.lost {
            m.lost = false;
            self.events
                .push_back(HeartbeatEvent::HeartbeatResumed(hb.node));
        }
        if m.last_state != Some(hb.state) {
            self.events.push_back(HeartbeatEvent::StateChanged {
                node: hb.node,
                from: m.last_state,
                to: hb.state,
            });
            m.last_state = Some(hb.state);
        }
        m.deadline = Some(now + m.entry.timeout());
    }

    /// The earliest deadline among armed nodes.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        self.monitored.iter().filter_map(|m| m.deadline).min()
    }

    /// Let time pass: report every armed node whose deadline is at or before
    /// `now` as lost.
    pub fn handle_timeout(&mut self, now: Timestamp) {
        for m in &mut self.monitored {
            if m.deadline.is_some_and(|d| now >= d) {
                m.deadline = None;
                m.lost = true;
                m.last_state = None;
                self.events
                    .push_back(HeartbeatEvent::HeartbeatLost(m.entry.node));
            }
        }
    }

    /// The next event for the owner.
    pub fn poll_event(&mut self) -> Option<HeartbeatEvent> {
        self.events.pop_front()
    }

    fn find(&self, node: NodeId) -> Option<usize> {
        self.monitored.iter().position(|m| m.entry.node == node)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    fn ms(n: u64) -> Timestamp {
        Timestamp::from_micros(n * 1_000)
    }

    fn drain(c: &mut HeartbeatConsumer) -> Vec<HeartbeatEvent> {
        std::iter::from_fn(|| c.poll_event()).collect()
    }

    fn hb(n: u8, state: NodeState) -> Frame {
        Heartbeat {
            node: node(n),
            state,
        }
        .emit()
    }

    #[test]
    fn parse_operational_heartbeat() {
        let f = Frame::from_array(
            CanId::Standard(0x703), // 0x700 + node-ID 3
            [0x05],                 // state: operational
        );
        let h = Heartbeat::parse(&f).unwrap();
        assert_eq!(
            h,
            Heartbeat {
                node: node(3),
                state: NodeState::Operational
            }
        );
        assert_eq!(h.emit(), f);
        assert_eq!(h.to_string(), "heartbeat node 3 operational");
    }

    #[test]
    fn parse_boot_up() {
        let f = Frame::from_array(
            CanId::Standard(0x77F), // 0x700 + node-ID 127
            [0x00],                 // state: boot-up
        );
        let h = Heartbeat::parse(&f).unwrap();
        assert!(h.is_boot_up());
        assert_eq!(h.node, node(127));
    }

    #[test]
    fn malformed_heartbeats_are_refused() {
        let id = CanId::Standard(0x701);
        assert_eq!(
            Heartbeat::parse(&Frame::new(id, &[]).unwrap()),
            Err(HeartbeatError::WrongLength(0))
        );
        assert_eq!(
            Heartbeat::parse(&Frame::from_array(id, [0x05, 0x00])),
            Err(HeartbeatError::WrongLength(2))
        );
        // 0x85: operational with the node-guarding toggle bit set.
        assert_eq!(
            Heartbeat::parse(&Frame::from_array(id, [0x85])),
            Err(HeartbeatError::UnknownState(0x85))
        );
        assert_eq!(
            Heartbeat::parse(&Frame::remote(id, 1).unwrap()),
            Err(HeartbeatError::Remote)
        );
        // 0x700 is node 0: not a heartbeat.
        let zero = CanId::Standard(0x700);
        assert_eq!(
            Heartbeat::parse(&Frame::from_array(zero, [0x05])),
            Err(HeartbeatError::NotHeartbeat(zero))
        );
        let ext = CanId::Extended(0x701);
        assert_eq!(
            Heartbeat::parse(&Frame::from_array(ext, [0x05])),
            Err(HeartbeatError::NotHeartbeat(ext))
        );
    }

    #[test]
    fn producer_sends_every_period() {
        let mut p = HeartbeatProducer::new(node(1), 100, ms(0));
        assert_eq!(p.poll_timeout(), Some(ms(100)));
        p.handle_timeout(ms(99));
        assert_eq!(p.poll_transmit(), None);
        p.handle_timeout(ms(100));
        assert_eq!(p.poll_transmit(), Some(hb(1, NodeState::PreOperational)));
        assert_eq!(p.poll_timeout(), Some(ms(200)));
        p.set_state(NodeState::Operational);
        p.handle_timeout(ms(205));
        assert_eq!(p.poll_transmit(), Some(hb(1, NodeState::Operational)));
        assert_eq!(p.poll_timeout(), Some(ms(300)), "no drift from a late poll");
        // Far behind: restart from now instead of a burst.
        p.handle_timeout(ms(1_000));
        assert_eq!(p.poll_timeout(), Some(ms(1_100)));
        assert_eq!(p.producer_time_ms(), 100);
    }

    #[test]
    fn producer_time_zero_is_off() {
        let mut p = HeartbeatProducer::new(node(1), 0, ms(0));
        assert_eq!(p.poll_timeout(), None);
        p.handle_timeout(ms(10_000));
        assert_eq!(p.poll_transmit(), None);
        p.set_producer_time_ms(ms(10_000), 50);
        assert_eq!(p.poll_timeout(), Some(ms(10_050)));
        p.set_producer_time_ms(ms(10_010), 0);
        assert_eq!(p.poll_timeout(), None);
        assert_eq!(p.producer_time_ms(), 0);
    }

    #[test]
    fn consumer_entry_raw_value() {
        // 0x1016 sub 1 = 0x0003_00C8: node 3, 200 ms.
        let e = ConsumerEntry::from_raw(0x0003_00C8).unwrap();
        assert_eq!(
            e,
            ConsumerEntry {
                node: node(3),
                time_ms: 200
            }
        );
        assert_eq!(e.to_raw(), 0x0003_00C8);
        assert_eq!(ConsumerEntry::from_raw(0x0000_00C8), None, "node 0: unused");
        assert_eq!(ConsumerEntry::from_raw(0x0003_0000), None, "time 0: unused");
        assert_eq!(ConsumerEntry::from_raw(0x0080_00C8), None, "node 128");
    }

    #[test]
    fn consumer_detects_loss_and_resumption() {
        let mut c = HeartbeatConsumer::new();
        c.add(ConsumerEntry {
            node: node(2),
            time_ms: 150,
        })
        .unwrap();
        assert_eq!(
            c.add(ConsumerEntry {
                node: node(2),
                time_ms: 10
            }),
            Err(ConsumerError::Duplicate(node(2)))
        );
        assert_eq!(
            c.poll_timeout(),
            None,
            "not armed before the first heartbeat"
        );

        c.handle_frame(ms(0), &hb(2, NodeState::Initialising))
            .unwrap();
        assert_eq!(drain(&mut c), [HeartbeatEvent::BootUp(node(2))]);
        assert_eq!(c.poll_timeout(), None, "boot-up does not arm");

        c.handle_frame(ms(10), &hb(2, NodeState::PreOperational))
            .unwrap();
        assert_eq!(
            drain(&mut c),
            [HeartbeatEvent::StateChanged {
                node: node(2),
                from: Some(NodeState::Initialising),
                to: NodeState::PreOperational
            }]
        );
        assert_eq!(c.poll_timeout(), Some(ms(160)));
        c.handle_frame(ms(100), &hb(2, NodeState::PreOperational))
            .unwrap();
        assert!(drain(&mut c).is_empty(), "same state: no event");
        c.handle_frame(ms(200), &hb(2, NodeState::Operational))
            .unwrap();
        assert_eq!(drain(&mut c).len(), 1);
        assert_eq!(c.state_of(node(2)), Some(NodeState::Operational));

        c.handle_timeout(ms(349));
        assert!(drain(&mut c).is_empty());
        c.handle_timeout(ms(350));
        assert_eq!(drain(&mut c), [HeartbeatEvent::HeartbeatLost(node(2))]);
        assert!(c.is_lost(node(2)));
        assert_eq!(c.poll_timeout(), None);
        c.handle_timeout(ms(1_000));
        assert!(drain(&mut c).is_empty(), "lost is reported once");

        c.handle_frame(ms(1_100), &hb(2, NodeState::Operational))
            .unwrap();
        assert_eq!(
            drain(&mut c),
            [
                HeartbeatEvent::HeartbeatResumed(node(2)),
                HeartbeatEvent::StateChanged {
                    node: node(2),
                    from: None,
                    to: NodeState::Operational
                },
            ]
        );
        assert_eq!(c.poll_timeout(), Some(ms(1_250)));
        assert!(!c.is_lost(node(2)));
    }

    #[test]
    fn late_heartbeat_counts_as_loss_then_resumption() {
        let mut c = HeartbeatConsumer::new();
        c.add(ConsumerEntry {
            node: node(1),
            time_ms: 100,
        })
        .unwrap();
        c.handle_frame(ms(0), &hb(1, NodeState::Operational))
            .unwrap();
        drain(&mut c);
        c.handle_frame(ms(100), &hb(1, NodeState::Operational))
            .unwrap();
        assert!(drain(&mut c).is_empty(), "on the deadline is in time");
        c.handle_frame(ms(201), &hb(1, NodeState::Operational))
            .unwrap();
        assert_eq!(
            drain(&mut c),
            [
                HeartbeatEvent::HeartbeatLost(node(1)),
                HeartbeatEvent::HeartbeatResumed(node(1)),
                HeartbeatEvent::StateChanged {
                    node: node(1),
                    from: None,
                    to: NodeState::Operational
                },
            ]
        );
    }

    #[test]
    fn consumer_ignores_others() {
        let mut c = HeartbeatConsumer::new();
        c.add(ConsumerEntry {
            node: node(1),
            time_ms: 100,
        })
        .unwrap();
        c.handle_frame(ms(0), &hb(9, NodeState::Operational))
            .unwrap();
        let sync = Frame::new(CanId::Standard(0x080), &[]).unwrap();
        c.handle_frame(ms(0), &sync).unwrap();
        assert!(drain(&mut c).is_empty());
        let bad = Frame::from_array(CanId::Standard(0x701), [0x05, 0x05]);
        assert_eq!(
            c.handle_frame(ms(0), &bad),
            Err(HeartbeatError::WrongLength(2))
        );
        assert_eq!(c.poll_timeout(), None);
        assert!(c.remove(node(1)));
        assert!(!c.remove(node(1)));
    }

    proptest! {
        #[test]
        fn emit_parse_is_identity(n in 1u8..=127, s in 0usize..4) {
            let h = Heartbeat { node: NodeId::new(n).unwrap(), state: NodeState::ALL[s] };
            prop_assert_eq!(Heartbeat::parse(&h.emit()), Ok(h));
        }

        #[test]
        fn parse_never_panics(id in 0u16..=0x7FF, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = Frame::new(CanId::Standard(id), &data).unwrap();
            if let Ok(h) = Heartbeat::parse(&f) {
                prop_assert_eq!(h.emit(), f);
            }
            let mut c = HeartbeatConsumer::new();
            c.add(ConsumerEntry { node: NodeId::MIN, time_ms: 1 }).unwrap();
            let _ = c.handle_frame(Timestamp::ZERO, &f);
        }
    }
}
