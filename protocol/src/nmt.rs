//! NMT: network management (CiA 301 §7.2.8 services, §7.3.2 protocols).
//!
//! What it is for: the NMT master's module-control commands (COB-ID 0x000,
//! two bytes: command specifier, node-ID or 0 for all nodes, CiA 301
//! §7.2.8.3.1), the NMT states a node can be in and the byte it reports them
//! with in its heartbeat (CiA 301 §7.2.8.3.2.1, Table 51), the boot-up message
//! (COB-ID 0x700 + node-ID, one byte 0x00, §7.2.8.3.2.2), and a pure NMT slave
//! state machine (§7.3.2.2, Figure 48) for a node.
//!
//! What it guarantees: parsing never panics; every frame that is not exactly
//! a well-formed NMT command is refused with an [`NmtError`]. The slave state
//! machine takes time as a parameter and answers with frames and events.
//!
//! What it does not do: node guarding (the RTR-based predecessor of heartbeat)
//! and the NMT master's own bookkeeping of remote nodes (the heartbeat consumer
//! in [`crate::heartbeat`] does that). Resetting the application or the
//! communication objects is the owner's job: the slave only reports
//! [`NmtEvent::ResetApplication`] / [`NmtEvent::ResetCommunication`].

use core::fmt;
use std::collections::VecDeque;

use crate::frame::{CanId, Frame};
use crate::ids::{CobId, NodeId};
use crate::time::Timestamp;

/// An NMT module-control command specifier (CiA 301 §7.2.8.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtCommand {
    /// Start remote node, 0x01: to Operational.
    Start,
    /// Stop remote node, 0x02: to Stopped.
    Stop,
    /// Enter pre-operational, 0x80.
    EnterPreOperational,
    /// Reset node, 0x81: reset the application (and communication), then boot up.
    ResetNode,
    /// Reset communication, 0x82: reset the communication objects, then boot up.
    ResetCommunication,
}

impl NmtCommand {
    /// Every command, in specifier order.
    pub const ALL: [NmtCommand; 5] = [
        NmtCommand::Start,
        NmtCommand::Stop,
        NmtCommand::EnterPreOperational,
        NmtCommand::ResetNode,
        NmtCommand::ResetCommunication,
    ];

    /// The command specifier byte.
    pub const fn specifier(self) -> u8 {
        match self {
            NmtCommand::Start => 0x01,
            NmtCommand::Stop => 0x02,
            NmtCommand::EnterPreOperational => 0x80,
            NmtCommand::ResetNode => 0x81,
            NmtCommand::ResetCommunication => 0x82,
        }
    }

    /// The command with specifier `cs`, if there is one.
    pub const fn from_specifier(cs: u8) -> Option<NmtCommand> {
        match cs {
            0x01 => Some(NmtCommand::Start),
            0x02 => Some(NmtCommand::Stop),
            0x80 => Some(NmtCommand::EnterPreOperational),
            0x81 => Some(NmtCommand::ResetNode),
            0x82 => Some(NmtCommand::ResetCommunication),
            _ => None,
        }
    }
}

impl fmt::Display for NmtCommand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            NmtCommand::Start => "start",
            NmtCommand::Stop => "stop",
            NmtCommand::EnterPreOperational => "enter pre-operational",
            NmtCommand::ResetNode => "reset node",
            NmtCommand::ResetCommunication => "reset communication",
        })
    }
}

/// The addressee of an NMT command: one node, or all nodes (node-ID 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtTarget {
    /// Node-ID 0: every node on the network.
    All,
    /// One node.
    Node(NodeId),
}

impl NmtTarget {
    /// The byte on the wire: 0 for all nodes, else the node-ID.
    pub const fn raw(self) -> u8 {
        match self {
            NmtTarget::All => 0x00,
            NmtTarget::Node(n) => n.get(),
        }
    }

    /// The target from its wire byte; 128..=255 is not a node-ID.
    pub fn from_raw(raw: u8) -> Result<NmtTarget, NmtError> {
        if raw == 0 {
            return Ok(NmtTarget::All);
        }
        NodeId::new(raw)
            .map(NmtTarget::Node)
            .map_err(|_| NmtError::InvalidNode(raw))
    }

    /// True when a command with this target is addressed to `node`.
    pub fn addresses(self, node: NodeId) -> bool {
        match self {
            NmtTarget::All => true,
            NmtTarget::Node(n) => n == node,
        }
    }
}

impl fmt::Display for NmtTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NmtTarget::All => f.write_str("all nodes"),
            NmtTarget::Node(n) => write!(f, "node {n}"),
        }
    }
}

/// An NMT module-control message: COB-ID 0x000, `[command specifier, node-ID]`
/// (CiA 301 §7.2.8.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct NmtMessage {
    /// What to do.
    pub command: NmtCommand,
    /// To whom.
    pub target: NmtTarget,
}

impl NmtMessage {
    /// The message `command` for `target`.
    pub const fn new(command: NmtCommand, target: NmtTarget) -> NmtMessage {
        NmtMessage { command, target }
    }

    /// Read an NMT command from a frame.
    pub fn parse(frame: &Frame) -> Result<NmtMessage, NmtError> {
        if frame.id() != CanId::Standard(CobId::NMT.raw()) {
            return Err(NmtError::NotNmt(frame.id()));
        }
        if frame.is_remote() {
            return Err(NmtError::Remote);
        }
        let &[cs, node] = frame.data() else {
            return Err(NmtError::WrongLength(frame.data().len()));
        };
        let command = NmtCommand::from_specifier(cs).ok_or(NmtError::UnknownCommand(cs))?;
        let target = NmtTarget::from_raw(node)?;
        Ok(NmtMessage { command, target })
    }

    /// The frame of this message.
    pub fn emit(&self) -> Frame {
        Frame::from_array(CobId::NMT, [self.command.specifier(), self.target.raw()])
    }
}

impl fmt::Display for NmtMessage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "NMT {} {}", self.command, self.target)
    }
}

/// Why a frame is not a valid NMT command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtError {
    /// The identifier is not the standard identifier 0x000.
    NotNmt(CanId),
    /// A remote frame on 0x000.
    Remote,
    /// Not exactly two data bytes.
    WrongLength(usize),
    /// The command specifier is not one of CiA 301's five.
    UnknownCommand(u8),
    /// The node byte is neither 0 nor a node-ID (1..=127).
    InvalidNode(u8),
}

impl fmt::Display for NmtError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NmtError::NotNmt(id) => write!(f, "identifier {id} is not NMT (0x000)"),
            NmtError::Remote => f.write_str("remote frame on the NMT identifier"),
            NmtError::WrongLength(n) => write!(f, "NMT command has {n} bytes, expected 2"),
            NmtError::UnknownCommand(cs) => write!(f, "unknown NMT command specifier 0x{cs:02X}"),
            NmtError::InvalidNode(n) => write!(f, "NMT node byte {n} is neither 0 nor 1..=127"),
        }
    }
}

impl std::error::Error for NmtError {}

/// The NMT state of a node (CiA 301 §7.3.2.2), as reported in the heartbeat
/// state byte (CiA 301 §7.2.8.3.2.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NodeState {
    /// Initialising; reported once, as the boot-up message (0x00).
    Initialising,
    /// Stopped (0x04): only NMT and error control.
    Stopped,
    /// Operational (0x05): every service, PDOs included.
    Operational,
    /// Pre-operational (0x7F): SDO, SYNC, EMCY, but no PDOs.
    PreOperational,
}

impl NodeState {
    /// Every state.
    pub const ALL: [NodeState; 4] = [
        NodeState::Initialising,
        NodeState::Stopped,
        NodeState::Operational,
        NodeState::PreOperational,
    ];

    /// The heartbeat state byte (boot-up is 0x00).
    pub const fn heartbeat_byte(self) -> u8 {
        match self {
            NodeState::Initialising => 0x00,
            NodeState::Stopped => 0x04,
            NodeState::Operational => 0x05,
            NodeState::PreOperational => 0x7F,
        }
    }

    /// The state a heartbeat byte reports, if it is one of the four.
    pub const fn from_heartbeat_byte(byte: u8) -> Option<NodeState> {
        match byte {
            0x00 => Some(NodeState::Initialising),
            0x04 => Some(NodeState::Stopped),
            0x05 => Some(NodeState::Operational),
            0x7F => Some(NodeState::PreOperational),
            _ => None,
        }
    }

    /// SDO is served in this state (CiA 301 Table 49).
    pub const fn allows_sdo(self) -> bool {
        matches!(self, NodeState::PreOperational | NodeState::Operational)
    }

    /// SYNC, TIME and EMCY are active in this state (CiA 301 Table 49).
    pub const fn allows_sync_emcy(self) -> bool {
        matches!(self, NodeState::PreOperational | NodeState::Operational)
    }

    /// PDOs are exchanged in this state (CiA 301 Table 49).
    pub const fn allows_pdo(self) -> bool {
        matches!(self, NodeState::Operational)
    }
}

impl fmt::Display for NodeState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            NodeState::Initialising => "initialising",
            NodeState::Stopped => "stopped",
            NodeState::Operational => "operational",
            NodeState::PreOperational => "pre-operational",
        })
    }
}

/// The boot-up message of `node`: COB-ID 0x700 + node-ID, one byte 0x00
/// (CiA 301 §7.2.8.3.2.2).
pub fn boot_up_frame(node: NodeId) -> Frame {
    Frame::from_array(
        CobId::heartbeat(node),
        [NodeState::Initialising.heartbeat_byte()],
    )
}

/// What the NMT slave tells its owner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtEvent {
    /// The NMT state changed.
    StateChanged {
        /// The state before.
        from: NodeState,
        /// The state now.
        to: NodeState,
    },
    /// Reset node was commanded: reset the application objects (0x2000..=0x9FFF)
    /// to their power-on values, then the communication objects (0x1000..=0x1FFF).
    /// Reported before the boot-up message is queued.
    ResetApplication,
    /// Reset communication was commanded: reset the communication objects
    /// (0x1000..=0x1FFF) to their power-on values. Reported before the boot-up
    /// message is queued.
    ResetCommunication,
}

/// The NMT slave state machine of one node (CiA 301 §7.3.2.2, Figure 48).
///
/// Starts in [`NodeState::Initialising`]; [`NmtSlave::boot_up`] ends the
/// initialisation: the boot-up message is queued and the node enters
/// pre-operational by itself. A reset (node or communication) passes through
/// initialising again and ends the same way, after its reset event.
///
/// Commands received while initialising are ignored (the node is not yet on
/// the network).
#[derive(Debug, Clone)]
pub struct NmtSlave {
    node: NodeId,
    state: NodeState,
    transmit: VecDeque<Frame>,
    events: VecDeque<NmtEvent>,
}

impl NmtSlave {
    /// A slave for `node`, still initialising.
    pub fn new(node: NodeId) -> NmtSlave {
        NmtSlave {
            node,
            state: NodeState::Initialising,
            transmit: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    /// This node's ID.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The current NMT state.
    pub fn state(&self) -> NodeState {
        self.state
    }

    /// End initialisation: queue the boot-up message and enter pre-operational.
    /// Does nothing unless the node is initialising.
    pub fn boot_up(&mut self) {
        if self.state == NodeState::Initialising {
            self.transmit.push_back(boot_up_frame(self.node));
            self.set_state(NodeState::PreOperational);
        }
    }

    /// Feed a frame from the bus. Frames on identifiers other than 0x000 are
    /// ignored (`Ok`); a malformed frame on 0x000 is refused and changes
    /// nothing.
    pub fn handle_frame(&mut self, now: Timestamp, frame: &Frame) -> Result<(), NmtError> {
        if frame.id() != CanId::Standard(CobId::NMT.raw()) {
            return Ok(());
        }
        let msg = NmtMessage::parse(frame)?;
        self.handle_command(now, msg);
        Ok(())
    }

    /// Apply an NMT command; ignored when addressed to another node.
    pub fn handle_command(&mut self, _now: Timestamp, msg: NmtMessage) {
        if !msg.target.addresses(self.node) || self.state == NodeState::Initialising {
            return;
        }
        match msg.command {
            NmtCommand::Start => self.set_state(NodeState::Operational),
            NmtCommand::Stop => self.set_state(NodeState::Stopped),
            NmtCommand::EnterPreOperational => self.set_state(NodeState::PreOperational),
            NmtCommand::ResetNode => self.reset(NmtEvent::ResetApplication),
            NmtCommand::ResetCommunication => self.reset(NmtEvent::ResetCommunication),
        }
    }

    /// The next frame to send (the boot-up message).
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.transmit.pop_front()
    }

    /// The next event for the owner.
    pub fn poll_event(&mut self) -> Option<NmtEvent> {
        self.events.pop_front()
    }

    /// The slave has no timers.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        None
    }

    fn reset(&mut self, event: NmtEvent) {
        self.set_state(NodeState::Initialising);
        self.events.push_back(event);
        self.boot_up();
    }

    fn set_state(&mut self, to: NodeState) {
        let from = self.state;
        if from != to {
            self.state = to;
            self.events.push_back(NmtEvent::StateChanged { from, to });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    fn drain(s: &mut NmtSlave) -> Vec<NmtEvent> {
        std::iter::from_fn(|| s.poll_event()).collect()
    }

    #[test]
    fn parse_start_node_3() {
        let f = Frame::from_array(
            CanId::Standard(0x000),
            [
                0x01, // command specifier: start remote node
                0x03, // node-ID 3
            ],
        );
        let m = NmtMessage::parse(&f).unwrap();
        assert_eq!(
            m,
            NmtMessage::new(NmtCommand::Start, NmtTarget::Node(node(3)))
        );
        assert_eq!(m.emit(), f);
        assert_eq!(m.to_string(), "NMT start node 3");
    }

    #[test]
    fn parse_reset_communication_all() {
        let f = Frame::from_array(
            CanId::Standard(0x000),
            [
                0x82, // command specifier: reset communication
                0x00, // node-ID 0: all nodes
            ],
        );
        let m = NmtMessage::parse(&f).unwrap();
        assert_eq!(m.command, NmtCommand::ResetCommunication);
        assert_eq!(m.target, NmtTarget::All);
    }

    #[test]
    fn malformed_commands_are_refused() {
        let id = CanId::Standard(0x000);
        // One byte only.
        assert_eq!(
            NmtMessage::parse(&Frame::from_array(id, [0x01])),
            Err(NmtError::WrongLength(1))
        );
        // Three bytes.
        assert_eq!(
            NmtMessage::parse(&Frame::from_array(id, [0x01, 0x00, 0x00])),
            Err(NmtError::WrongLength(3))
        );
        // 0x03 is not a command specifier.
        assert_eq!(
            NmtMessage::parse(&Frame::from_array(id, [0x03, 0x01])),
            Err(NmtError::UnknownCommand(0x03))
        );
        // 0x80 is not a node-ID.
        assert_eq!(
            NmtMessage::parse(&Frame::from_array(id, [0x01, 0x80])),
            Err(NmtError::InvalidNode(0x80))
        );
        assert_eq!(
            NmtMessage::parse(&Frame::remote(id, 2).unwrap()),
            Err(NmtError::Remote)
        );
        assert_eq!(
            NmtMessage::parse(&Frame::from_array(CanId::Extended(0), [0x01, 0x00])),
            Err(NmtError::NotNmt(CanId::Extended(0)))
        );
    }

    #[test]
    fn heartbeat_bytes() {
        assert_eq!(NodeState::Initialising.heartbeat_byte(), 0x00);
        assert_eq!(NodeState::Stopped.heartbeat_byte(), 0x04);
        assert_eq!(NodeState::Operational.heartbeat_byte(), 0x05);
        assert_eq!(NodeState::PreOperational.heartbeat_byte(), 0x7F);
        for s in NodeState::ALL {
            assert_eq!(NodeState::from_heartbeat_byte(s.heartbeat_byte()), Some(s));
        }
        assert_eq!(NodeState::from_heartbeat_byte(0x85), None);
    }

    #[test]
    fn boot_up_message() {
        assert_eq!(
            boot_up_frame(node(4)),
            Frame::from_array(
                CanId::Standard(0x704), // 0x700 + node-ID 4
                [0x00]                  // state: boot-up
            )
        );
    }

    #[test]
    fn slave_boots_into_pre_operational() {
        let mut s = NmtSlave::new(node(2));
        assert_eq!(s.state(), NodeState::Initialising);
        // Commands are ignored before boot-up.
        s.handle_command(
            Timestamp::ZERO,
            NmtMessage::new(NmtCommand::Start, NmtTarget::All),
        );
        assert_eq!(s.state(), NodeState::Initialising);
        s.boot_up();
        assert_eq!(s.poll_transmit(), Some(boot_up_frame(node(2))));
        assert_eq!(s.poll_transmit(), None);
        assert_eq!(s.state(), NodeState::PreOperational);
        assert_eq!(
            drain(&mut s),
            [NmtEvent::StateChanged {
                from: NodeState::Initialising,
                to: NodeState::PreOperational
            }]
        );
        // A second boot_up does nothing.
        s.boot_up();
        assert_eq!(s.poll_transmit(), None);
    }

    #[test]
    fn slave_follows_commands_addressed_to_it() {
        let t = Timestamp::ZERO;
        let mut s = NmtSlave::new(node(2));
        s.boot_up();
        drain(&mut s);
        let start_1 = Frame::from_array(CanId::Standard(0x000), [0x01, 0x01]);
        s.handle_frame(t, &start_1).unwrap();
        assert_eq!(s.state(), NodeState::PreOperational, "addressed to node 1");
        let start_2 = Frame::from_array(CanId::Standard(0x000), [0x01, 0x02]);
        s.handle_frame(t, &start_2).unwrap();
        assert_eq!(s.state(), NodeState::Operational);
        let stop_all = Frame::from_array(CanId::Standard(0x000), [0x02, 0x00]);
        s.handle_frame(t, &stop_all).unwrap();
        assert_eq!(s.state(), NodeState::Stopped);
        let pre_op = Frame::from_array(CanId::Standard(0x000), [0x80, 0x02]);
        s.handle_frame(t, &pre_op).unwrap();
        assert_eq!(s.state(), NodeState::PreOperational);
        // Same-state command: no event.
        s.handle_frame(t, &pre_op).unwrap();
        assert_eq!(drain(&mut s).len(), 3);
        // Unrelated frames are ignored, malformed NMT frames refused.
        let sync = Frame::new(CanId::Standard(0x080), &[]).unwrap();
        assert_eq!(s.handle_frame(t, &sync), Ok(()));
        let bad = Frame::from_array(CanId::Standard(0x000), [0x01]);
        assert_eq!(s.handle_frame(t, &bad), Err(NmtError::WrongLength(1)));
        assert_eq!(s.state(), NodeState::PreOperational);
    }

    #[test]
    fn resets_report_and_boot_up_again() {
        let t = Timestamp::ZERO;
        let mut s = NmtSlave::new(node(5));
        s.boot_up();
        s.poll_transmit();
        s.handle_command(t, NmtMessage::new(NmtCommand::Start, NmtTarget::All));
        drain(&mut s);

        s.handle_command(
            t,
            NmtMessage::new(NmtCommand::ResetNode, NmtTarget::Node(node(5))),
        );
        assert_eq!(s.poll_transmit(), Some(boot_up_frame(node(5))));
        assert_eq!(s.state(), NodeState::PreOperational);
        assert_eq!(
            drain(&mut s),
            [
                NmtEvent::StateChanged {
                    from: NodeState::Operational,
                    to: NodeState::Initialising
                },
                NmtEvent::ResetApplication,
                NmtEvent::StateChanged {
                    from: NodeState::Initialising,
                    to: NodeState::PreOperational
                },
            ]
        );

        s.handle_command(
            t,
            NmtMessage::new(NmtCommand::ResetCommunication, NmtTarget::All),
        );
        assert_eq!(s.poll_transmit(), Some(boot_up_frame(node(5))));
        assert!(drain(&mut s).contains(&NmtEvent::ResetCommunication));
        assert_eq!(s.state(), NodeState::PreOperational);
    }

    #[test]
    fn services_by_state() {
        assert!(!NodeState::PreOperational.allows_pdo());
        assert!(NodeState::PreOperational.allows_sdo());
        assert!(NodeState::Operational.allows_pdo());
        assert!(!NodeState::Stopped.allows_sdo());
        assert!(!NodeState::Stopped.allows_sync_emcy());
    }

    fn any_message() -> impl Strategy<Value = NmtMessage> {
        (0usize..5, 0u8..=127).prop_map(|(c, n)| NmtMessage {
            command: NmtCommand::ALL[c],
            target: NmtTarget::from_raw(n).unwrap(),
        })
    }

    proptest! {
        #[test]
        fn emit_parse_is_identity(m in any_message()) {
            prop_assert_eq!(NmtMessage::parse(&m.emit()), Ok(m));
        }

        #[test]
        fn parse_never_panics(id in 0u16..=0x7FF, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = Frame::new(CanId::Standard(id), &data).unwrap();
            if let Ok(m) = NmtMessage::parse(&f) {
                prop_assert_eq!(m.emit(), f);
            }
        }
    }
}
