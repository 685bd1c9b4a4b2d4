//! Classification of any CAN frame into a CANopen message by the pre-defined
//! connection set (CiA 301 §7.3.3, Table 70).
//!
//! What it is for: the one entry point that the `gateway decode` tool, the
//! candump readers and the fuzzers call — [`Message::parse`] — and its
//! inverse [`Message::emit`].
//!
//! | COB-ID | message |
//! |---|---|
//! | 0x000 | NMT module control |
//! | 0x080 | SYNC |
//! | 0x081..=0x0FF | EMCY (0x080 + node-ID) |
//! | 0x100 | TIME |
//! | 0x181.., 0x281.., 0x381.., 0x481.. | TPDO1..4 (+ node-ID) |
//! | 0x201.., 0x301.., 0x401.., 0x501.. | RPDO1..4 (+ node-ID) |
//! | 0x581..=0x5FF | SDO server → client (response) |
//! | 0x601..=0x67F | SDO client → server (request) |
//! | 0x701..=0x77F | NMT error control: heartbeat, boot-up |
//!
//! What it guarantees: never panics on any frame. A frame on an assigned
//! identifier with the wrong length or content is an error
//! ([`MessageError`]); everything else — extended identifiers, remote frames,
//! unassigned identifiers and the node-ID-0 slots of the per-node function
//! codes — is [`Message::Unknown`], not an error. For every message `m`,
//! `Message::parse(&m.emit()) == Ok(m)`.
//!
//! What it does not do: interpret SDO or PDO payloads. SDO bytes are kept raw
//! (`crate::sdo` parses them); PDO bytes are kept raw (only the PDO mapping
//! gives them meaning). Remote frames (RTR-triggered PDOs, node guarding) are
//! not classified. Under a non-default COB-ID configuration (PDO COB-IDs
//! changed by SDO) the classification by function code is only a guess —
//! which is all a passive decoder can do.

use core::fmt;

use crate::emcy::{Emcy, EmcyError};
use crate::frame::Frame;
use crate::heartbeat::{Heartbeat, HeartbeatError};
use crate::ids::{CobId, NodeId};
use crate::nmt::{NmtError, NmtMessage, NodeState};
use crate::sync::{SyncError, SyncMessage};

/// A CANopen message of the pre-defined connection set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Message {
    /// NMT module control, 0x000.
    Nmt(NmtMessage),
    /// SYNC, 0x080.
    Sync(SyncMessage),
    /// TIME, 0x100.
    Time(TimeOfDay),
    /// EMCY, 0x080 + node-ID.
    Emcy {
        /// The producer.
        node: NodeId,
        /// The emergency.
        emcy: Emcy,
    },
    /// A transmit PDO (sent by `node`).
    Tpdo {
        /// PDO number, 1..=4.
        n: u8,
        /// The producer.
        node: NodeId,
        /// The raw PDO bytes, 0..=8.
        data: Payload,
    },
    /// A receive PDO (received by `node`).
    Rpdo {
        /// PDO number, 1..=4.
        n: u8,
        /// The consumer.
        node: NodeId,
        /// The raw PDO bytes, 0..=8.
        data: Payload,
    },
    /// SDO client → server, 0x600 + node-ID (always 8 bytes).
    SdoRequest {
        /// The server.
        node: NodeId,
        /// The raw SDO bytes.
        data: [u8; 8],
    },
    /// SDO server → client, 0x580 + node-ID (always 8 bytes).
    SdoResponse {
        /// The server.
        node: NodeId,
        /// The raw SDO bytes.
        data: [u8; 8],
    },
    /// Heartbeat (or boot-up, state [`NodeState::Initialising`]), 0x700 + node-ID.
    Heartbeat {
        /// The producer.
        node: NodeId,
        /// Its NMT state.
        state: NodeState,
    },
    /// Anything outside the pre-defined connection set.
    Unknown(Frame),
}

impl Message {
    /// Classify and parse a frame.
    pub fn parse(frame: &Frame) -> Result<Message, MessageError> {
        let Some(cob) = frame.standard_id().and_then(CobId::new) else {
            return Ok(Message::Unknown(*frame));
        };
        if frame.is_remote() {
            return Ok(Message::Unknown(*frame));
        }
        let raw = cob.raw();
        if raw == CobId::NMT.raw() {
            return Ok(Message::Nmt(NmtMessage::parse(frame)?));
        }
        if raw == CobId::SYNC.raw() {
            return Ok(Message::Sync(SyncMessage::parse(frame)?));
        }
        if raw == CobId::TIME.raw() {
            return Ok(Message::Time(TimeOfDay::parse(frame.data())?));
        }
        let Some(node) = cob.node() else {
            return Ok(Message::Unknown(*frame));
        };
        let fc = cob.function_code();
        if let Some(i) = CobId::TPDO_BASE.iter().position(|&b| b == fc) {
            return Ok(Message::Tpdo {
                n: pdo_number(i),
                node,
                data: Payload::of(frame),
            });
        }
        if let Some(i) = CobId::RPDO_BASE.iter().position(|&b| b == fc) {
            return Ok(Message::Rpdo {
                n: pdo_number(i),
                node,
                data: Payload::of(frame),
            });
        }
        match fc {
            CobId::EMCY_BASE => {
                let (node, emcy) = Emcy::parse(frame)?;
                Ok(Message::Emcy { node, emcy })
            }
            CobId::SDO_TX_BASE => Ok(Message::SdoResponse {
                node,
                data: sdo_bytes(frame)?,
            }),
            CobId::SDO_RX_BASE => Ok(Message::SdoRequest {
                node,
                data: sdo_bytes(frame)?,
            }),
            CobId::HEARTBEAT_BASE => {
                let hb = Heartbeat::parse(frame)?;
                Ok(Message::Heartbeat {
                    node: hb.node,
                    state: hb.state,
                })
            }
            _ => Ok(Message::Unknown(*frame)),
        }
    }

    /// The frame of this message.
    pub fn emit(&self) -> Frame {
        match *self {
            Message::Nmt(m) => m.emit(),
            Message::Sync(s) => s.emit(),
            Message::Time(t) => Frame::from_array(CobId::TIME, t.to_bytes()),
            Message::Emcy { node, emcy } => emcy.emit(node),
            Message::Tpdo { n, node, data } => {
                payload_frame(CobId::tpdo(usize::from(n), node), &data)
            }
            Message::Rpdo { n, node, data } => {
                payload_frame(CobId::rpdo(usize::from(n), node), &data)
            }
            Message::SdoRequest { node, data } => Frame::from_array(CobId::sdo_rx(node), data),
            Message::SdoResponse { node, data } => Frame::from_array(CobId::sdo_tx(node), data),
            Message::Heartbeat { node, state } => Heartbeat { node, state }.emit(),
            Message::Unknown(frame) => frame,
        }
    }

    /// The node the message is from or for, when it names one (an NMT
    /// command to one node names it; broadcasts do not).
    pub fn node(&self) -> Option<NodeId> {
        match *self {
            Message::Nmt(m) => match m.target {
                crate::nmt::NmtTarget::Node(n) => Some(n),
                crate::nmt::NmtTarget::All => None,
            },
            Message::Sync(_) | Message::Time(_) | Message::Unknown(_) => None,
            Message::Emcy { node, .. }
            | Message::Tpdo { node, .. }
            | Message::Rpdo { node, .. }
            | Message::SdoRequest { node, .. }
            | Message::SdoResponse { node, .. }
            | Message::Heartbeat { node, .. } => Some(node),
        }
    }
}

impl fmt::Display for Message {
    /// One line for the decoder, e.g. `EMCY node 2: 0x8611 (following error)
    /// register 0x21 [generic, device profile]`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Message::Nmt(m) => write!(f, "{m}"),
            Message::Sync(s) => write!(f, "{s}"),
            Message::Time(t) => write!(f, "{t}"),
            Message::Emcy { node, emcy } => {
                write!(
                    f,
                    "EMCY node {node}: {} register {}",
                    emcy.code, emcy.register
                )?;
                if emcy.manufacturer != [0; 5] {
                    f.write_str(" manufacturer")?;
                    hex(f, &emcy.manufacturer)?;
                }
                Ok(())
            }
            Message::Tpdo { n, node, data } => {
                write!(f, "TPDO{n} node {node}:")?;
                hex(f, data.as_slice())
            }
            Message::Rpdo { n, node, data } => {
                write!(f, "RPDO{n} node {node}:")?;
                hex(f, data.as_slice())
            }
            Message::SdoRequest { node, data } => {
                write!(f, "SDO request node {node}:")?;
                hex(f, data)
            }
            Message::SdoResponse { node, data } => {
                write!(f, "SDO response node {node}:")?;
                hex(f, data)
            }
            Message::Heartbeat { node, state } => write!(
                f,
                "{}",
                Heartbeat {
                    node: *node,
                    state: *state
                }
            ),
            Message::Unknown(frame) => write!(f, "unknown {frame}"),
        }
    }
}

/// Up to 8 raw data bytes (a PDO's payload).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Payload {
    len: u8,
    bytes: [u8; 8],
}

impl Payload {
    /// The payload `data`, or `None` when it is longer than 8 bytes.
    pub fn new(data: &[u8]) -> Option<Payload> {
        if data.len() > 8 {
            return None;
        }
        let mut bytes = [0; 8];
        bytes[..data.len()].copy_from_slice(data);
        // Checked above: data.len() <= 8.
        Some(Payload {
            len: data.len() as u8,
            bytes,
        })
    }

    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }

    fn of(frame: &Frame) -> Payload {
        let data = frame.data();
        let mut bytes = [0; 8];
        let n = data.len().min(8);
        bytes[..n].copy_from_slice(&data[..n]);
        // n <= 8.
        Payload {
            len: n as u8,
            bytes,
        }
    }
}

impl fmt::Debug for Payload {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Payload(")?;
        for (i, b) in self.as_slice().iter().enumerate() {
            if i > 0 {
                f.write_str(" ")?;
            }
            write!(f, "{b:02X}")?;
        }
        f.write_str(")")
    }
}

/// The TIME object's TIME_OF_DAY (CiA 301 §7.1.6.5, §7.2.6): milliseconds
/// after midnight (28 bits) and days since 1 January 1984.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TimeOfDay {
    ms_after_midnight: u32,
    days_since_1984: u16,
}

impl TimeOfDay {
    /// The largest 28-bit millisecond count.
    pub const MAX_MS: u32 = 0x0FFF_FFFF;

    /// A time of day, or `None` when `ms_after_midnight` does not fit 28 bits.
    pub const fn new(ms_after_midnight: u32, days_since_1984: u16) -> Option<TimeOfDay> {
        if ms_after_midnight > Self::MAX_MS {
            None
        } else {
            Some(TimeOfDay {
                ms_after_midnight,
                days_since_1984,
            })
        }
    }

    /// Milliseconds after midnight.
    pub const fn ms_after_midnight(&self) -> u32 {
        self.ms_after_midnight
    }

    /// Days since 1 January 1984.
    pub const fn days_since_1984(&self) -> u16 {
        self.days_since_1984
    }

    /// Read the 6 bytes; the 4 reserved bits above the milliseconds are ignored.
    pub fn parse(data: &[u8]) -> Result<TimeOfDay, MessageError> {
        let &[m0, m1, m2, m3, d0, d1] = data else {
            return Err(MessageError::TimeLength(data.len()));
        };
        Ok(TimeOfDay {
            ms_after_midnight: u32::from_le_bytes([m0, m1, m2, m3]) & Self::MAX_MS,
            days_since_1984: u16::from_le_bytes([d0, d1]),
        })
    }

    /// The 6 bytes, reserved bits 0.
    pub fn to_bytes(&self) -> [u8; 6] {
        let [m0, m1, m2, m3] = self.ms_after_midnight.to_le_bytes();
        let [d0, d1] = self.days_since_1984.to_le_bytes();
        [m0, m1, m2, m3, d0, d1]
    }
}

impl fmt::Display for TimeOfDay {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ms = self.ms_after_midnight;
        write!(
            f,
            "TIME day {} {:02}:{:02}:{:02}.{:03}",
            self.days_since_1984,
            ms / 3_600_000,
            ms / 60_000 % 60,
            ms / 1_000 % 60,
            ms % 1_000
        )
    }
}

/// Why a frame on an assigned identifier is not a valid message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageError {
    /// A bad NMT command.
    Nmt(NmtError),
    /// A bad SYNC.
    Sync(SyncError),
    /// A bad EMCY.
    Emcy(EmcyError),
    /// A bad heartbeat.
    Heartbeat(HeartbeatError),
    /// A TIME message that is not 6 bytes.
    TimeLength(usize),
    /// An SDO message that is not 8 bytes.
    SdoLength(usize),
}

impl fmt::Display for MessageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MessageError::Nmt(e) => write!(f, "NMT: {e}"),
            MessageError::Sync(e) => write!(f, "SYNC: {e}"),
            MessageError::Emcy(e) => write!(f, "EMCY: {e}"),
            MessageError::Heartbeat(e) => write!(f, "heartbeat: {e}"),
            MessageError::TimeLength(n) => write!(f, "TIME has {n} bytes, expected 6"),
            MessageError::SdoLength(n) => write!(f, "SDO has {n} bytes, expected 8"),
        }
    }
}

impl std::error::Error for MessageError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            MessageError::Nmt(e) => Some(e),
            MessageError::Sync(e) => Some(e),
            MessageError::Emcy(e) => Some(e),
            MessageError::Heartbeat(e) => Some(e),
            MessageError::TimeLength(_) | MessageError::SdoLength(_) => None,
        }
    }
}

impl From<NmtError> for MessageError {
    fn from(e: NmtError) -> Self {
        MessageError::Nmt(e)
    }
}

impl From<SyncError> for MessageError {
    fn from(e: SyncError) -> Self {
        MessageError::Sync(e)
    }
}

impl From<EmcyError> for MessageError {
    fn from(e: EmcyError) -> Self {
        MessageError::Emcy(e)
    }
}

impl From<HeartbeatError> for MessageError {
    fn from(e: HeartbeatError) -> Self {
        MessageError::Heartbeat(e)
    }
}

fn pdo_number(index: usize) -> u8 {
    // index is a position in a 4-element table.
    (index as u8) + 1
}

fn sdo_bytes(frame: &Frame) -> Result<[u8; 8], MessageError> {
    <[u8; 8]>::try_from(frame.data()).map_err(|_| MessageError::SdoLength(frame.data().len()))
}

fn payload_frame(cob: CobId, data: &Payload) -> Frame {
    // A Payload holds at most 8 bytes, so Frame::new cannot refuse it.
    Frame::new(cob, data.as_slice()).unwrap_or_else(|_| Frame::from_array(cob, []))
}

fn hex(f: &mut fmt::Formatter<'_>, bytes: &[u8]) -> fmt::Result {
    for b in bytes {
        write!(f, " {b:02X}")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emcy::{ErrorCode, ErrorRegister};
    use crate::frame::CanId;
    use crate::nmt::{NmtCommand, NmtTarget};
    use proptest::prelude::*;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    fn std_frame(id: u16, data: &[u8]) -> Frame {
        Frame::new(CanId::Standard(id), data).unwrap()
    }

    #[test]
    fn classifies_the_predefined_connection_set() {
        assert_eq!(
            Message::parse(&std_frame(0x000, &[0x01, 0x00])), // start, all nodes
            Ok(Message::Nmt(NmtMessage::new(
                NmtCommand::Start,
                NmtTarget::All
            )))
        );
        assert_eq!(
            Message::parse(&std_frame(0x080, &[])), // SYNC, no counter
            Ok(Message::Sync(SyncMessage::without_counter()))
        );
        let tpdo = std_frame(
            0x284, // TPDO2 of node 4
            &[
                0x37, 0x06, // statusword 0x0637
                0x04, 0x00, 0x00, 0x00, // 0x60FD digital inputs: home switch
            ],
        );
        assert_eq!(
            Message::parse(&tpdo),
            Ok(Message::Tpdo {
                n: 2,
                node: node(4),
                data: Payload::new(&[0x37, 0x06, 0x04, 0x00, 0x00, 0x00]).unwrap()
            })
        );
        let rpdo = std_frame(0x201, &[0x0F, 0x00, 0xE8, 0x03]); // controlword 0x000F, torque 1000
        assert!(matches!(
            Message::parse(&rpdo),
            Ok(Message::Rpdo { n: 1, .. })
        ));
        assert!(matches!(
            Message::parse(&std_frame(0x4FF, &[])), // TPDO4 of node 127
            Ok(Message::Tpdo { n: 4, .. })
        ));
        assert!(matches!(
            Message::parse(&std_frame(0x57F, &[])), // RPDO4 of node 127
            Ok(Message::Rpdo { n: 4, .. })
        ));
        let sdo_req = [
            0x40, // ccs 2: initiate upload
            0x00, 0x10, // index 0x1000
            0x00, // sub-index 0
            0x00, 0x00, 0x00, 0x00, // reserved
        ];
        assert_eq!(
            Message::parse(&std_frame(0x601, &sdo_req)),
            Ok(Message::SdoRequest {
                node: node(1),
                data: sdo_req
            })
        );
        let sdo_resp = [
            0x43, // scs 2: expedited upload, 4 bytes
            0x00, 0x10, // index 0x1000
            0x00, // sub-index 0
            0x92, 0x01, 0x02, 0x00, // device type 0x00020192
        ];
        assert_eq!(
            Message::parse(&std_frame(0x581, &sdo_resp)),
            Ok(Message::SdoResponse {
                node: node(1),
                data: sdo_resp
            })
        );
        assert_eq!(
            Message::parse(&std_frame(0x702, &[0x00])), // boot-up of node 2
            Ok(Message::Heartbeat {
                node: node(2),
                state: NodeState::Initialising
            })
        );
        let emcy = std_frame(
            0x083, // EMCY of node 3
            &[
                0x11, 0x86, // error code 0x8611 following error
                0x21, // error register: generic + device profile
                0x00, 0x00, 0x00, 0x00, 0x00, // manufacturer bytes
            ],
        );
        let m = Message::parse(&emcy).unwrap();
        assert_eq!(
            m,
            Message::Emcy {
                node: node(3),
                emcy: Emcy::new(ErrorCode::FOLLOWING_ERROR, ErrorRegister(0x21))
            }
        );
        assert_eq!(
            m.to_string(),
            "EMCY node 3: 0x8611 (following error) register 0x21 [generic, device profile]"
        );
    }

    #[test]
    fn time_of_day() {
        let f = std_frame(
            0x100, // TIME
            &[
                0x15, 0xCD, 0x5B, 0x07, // 123456789 ms after midnight (34:17:36.789)
                0xB0, 0x36, // day 14000 since 1984-01-01
            ],
        );
        let Ok(Message::Time(t)) = Message::parse(&f) else {
            panic!("not TIME");
        };
        assert_eq!(t.ms_after_midnight(), 123_456_789);
        assert_eq!(t.days_since_1984(), 14_000);
        assert_eq!(Message::Time(t).emit(), f);
        assert_eq!(
            Message::parse(&std_frame(0x100, &[0; 4])),
            Err(MessageError::TimeLength(4))
        );
    }

    #[test]
    fn unknown_is_not_an_error() {
        for f in [
            Frame::new(CanId::Extended(0x181), &[1, 2]).unwrap(), // extended id
            Frame::remote(CanId::Standard(0x181), 8).unwrap(),    // RTR-PDO request
            Frame::remote(CanId::Standard(0x701), 1).unwrap(),    // node guarding
            std_frame(0x001, &[]),                                // 0x001..0x07F unassigned
            std_frame(0x180, &[]),                                // TPDO1 of node 0
            std_frame(0x700, &[0x05]),                            // heartbeat of node 0
            std_frame(0x6E0, &[]),                                // 0x680..0x6FF unassigned
            std_frame(0x7E5, &[0x04]),                            // LSS
        ] {
            assert_eq!(Message::parse(&f), Ok(Message::Unknown(f)), "{f}");
        }
    }

    #[test]
    fn wrong_lengths_are_errors() {
        assert_eq!(
            Message::parse(&std_frame(0x605, &[0x40, 0x00])),
            Err(MessageError::SdoLength(2))
        );
        assert_eq!(
            Message::parse(&std_frame(0x585, &[])),
            Err(MessageError::SdoLength(0))
        );
        assert_eq!(
            Message::parse(&std_frame(0x705, &[0x05, 0x00])),
            Err(MessageError::Heartbeat(HeartbeatError::WrongLength(2)))
        );
        assert_eq!(
            Message::parse(&std_frame(0x085, &[0x00])),
            Err(MessageError::Emcy(EmcyError::WrongLength(1)))
        );
        assert_eq!(
            Message::parse(&std_frame(0x000, &[0x01])),
            Err(MessageError::Nmt(NmtError::WrongLength(1)))
        );
        assert_eq!(
            Message::parse(&std_frame(0x080, &[0x01, 0x02])),
            Err(MessageError::Sync(SyncError::WrongLength(2)))
        );
    }

    #[test]
    fn display_lines() {
        let m = Message::Tpdo {
            n: 1,
            node: node(1),
            data: Payload::new(&[0xAB, 0x01]).unwrap(),
        };
        assert_eq!(m.to_string(), "TPDO1 node 1: AB 01");
        let hb = Message::Heartbeat {
            node: node(4),
            state: NodeState::Operational,
        };
        assert_eq!(hb.to_string(), "heartbeat node 4 operational");
        assert_eq!(hb.node(), Some(node(4)));
        let t = TimeOfDay::new(3_723_004, 1).unwrap();
        assert_eq!(t.to_string(), "TIME day 1 01:02:03.004");
        assert_eq!(TimeOfDay::new(0x1000_0000, 0), None);
    }

    fn any_node() -> impl Strategy<Value = NodeId> {
        (1u8..=127).prop_map(|n| NodeId::new(n).unwrap())
    }

    fn any_payload() -> impl Strategy<Value = Payload> {
        proptest::collection::vec(any::<u8>(), 0..=8).prop_map(|v| Payload::new(&v).unwrap())
    }

    fn any_message() -> impl Strategy<Value = Message> {
        prop_oneof![
            (0usize..5, 0u8..=127).prop_map(|(c, n)| Message::Nmt(NmtMessage::new(
                NmtCommand::ALL[c],
                NmtTarget::from_raw(n).unwrap()
            ))),
            proptest::option::of(1u8..=240).prop_map(|c| Message::Sync(match c {
                None => SyncMessage::without_counter(),
                Some(c) => SyncMessage::with_counter(c).unwrap(),
            })),
            (0u32..=TimeOfDay::MAX_MS, any::<u16>())
                .prop_map(|(ms, d)| Message::Time(TimeOfDay::new(ms, d).unwrap())),
            (any_node(), any::<u16>(), any::<u8>(), any::<[u8; 5]>()).prop_map(
                |(node, c, r, m)| {
                    Message::Emcy {
                        node,
                        emcy: Emcy {
                            code: ErrorCode(c),
                            register: ErrorRegister(r),
                            manufacturer: m,
                        },
                    }
                }
            ),
            (1u8..=4, any_node(), any_payload()).prop_map(|(n, node, data)| Message::Tpdo {
                n,
                node,
                data
            }),
            (1u8..=4, any_node(), any_payload()).prop_map(|(n, node, data)| Message::Rpdo {
                n,
                node,
                data
            }),
            (any_node(), any::<[u8; 8]>())
                .prop_map(|(node, data)| Message::SdoRequest { node, data }),
            (any_node(), any::<[u8; 8]>())
                .prop_map(|(node, data)| Message::SdoResponse { node, data }),
            (any_node(), 0usize..4).prop_map(|(node, s)| Message::Heartbeat {
                node,
                state: NodeState::ALL[s]
            }),
        ]
    }

    fn any_frame() -> impl Strategy<Value = Frame> {
        (
            any::<bool>(),
            any::<bool>(),
            0u32..=0x1FFF_FFFF,
            proptest::collection::vec(any::<u8>(), 0..=8),
        )
            .prop_map(|(ext, remote, id, data)| {
                let id = if ext {
                    CanId::Extended(id)
                } else {
                    CanId::Standard((id & 0x7FF) as u16)
                };
                if remote {
                    Frame::remote(id, data.len() as u8).unwrap()
                } else {
                    Frame::new(id, &data).unwrap()
                }
            })
    }

    proptest! {
        #[test]
        fn emit_parse_is_identity(m in any_message()) {
            prop_assert_eq!(Message::parse(&m.emit()), Ok(m));
        }

        #[test]
        fn parse_never_panics(f in any_frame()) {
            if let Ok(m) = Message::parse(&f) {
                // Parsing what was emitted gives the same message back.
                prop_assert_eq!(Message::parse(&m.emit()), Ok(m));
                let _ = m.to_string();
            }
        }

        #[test]
        fn standard_data_frames_round_trip_exactly(id in 0u16..=0x7FF, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = std_frame(id, &data);
            if let Ok(m) = Message::parse(&f) {
                // Only TIME drops information (its 4 reserved bits).
                if !matches!(m, Message::Time(_)) {
                    prop_assert_eq!(m.emit(), f);
                }
            }
        }
    }
}
