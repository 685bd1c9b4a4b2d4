//! Checked newtypes for CANopen identifiers (CiA 301).

use core::fmt;

/// A CANopen node-ID, 1..=127 (CiA 301 §7.2.2.3). Zero is the broadcast
/// address of NMT and is not a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(u8);

/// A value that is not a valid node-ID.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InvalidNodeId(pub u8);

impl fmt::Display for InvalidNodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "node-ID {} is outside 1..=127", self.0)
    }
}

impl std::error::Error for InvalidNodeId {}

impl NodeId {
    /// The lowest node-ID.
    pub const MIN: NodeId = NodeId(1);
    /// The highest node-ID.
    pub const MAX: NodeId = NodeId(127);

    /// A node-ID, checked to lie in 1..=127.
    pub const fn new(raw: u8) -> Result<NodeId, InvalidNodeId> {
        if raw >= 1 && raw <= 127 {
            Ok(NodeId(raw))
        } else {
            Err(InvalidNodeId(raw))
        }
    }

    /// The raw value, 1..=127.
    pub const fn get(self) -> u8 {
        self.0
    }
}

impl TryFrom<u8> for NodeId {
    type Error = InvalidNodeId;
    fn try_from(raw: u8) -> Result<Self, Self::Error> {
        NodeId::new(raw)
    }
}

/// A node-ID in a configuration file is its number; one outside 1..=127 is
/// refused with [`InvalidNodeId`]'s message.
#[cfg(feature = "serde")]
impl serde::Serialize for NodeId {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u8(self.0)
    }
}

#[cfg(feature = "serde")]
impl<'de> serde::Deserialize<'de> for NodeId {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw = <u8 as serde::Deserialize>::deserialize(d)?;
        NodeId::new(raw).map_err(serde::de::Error::custom)
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// An 11-bit CANopen communication object identifier (CiA 301 §7.3.3,
/// the pre-defined connection set).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct CobId(u16);

impl CobId {
    /// NMT module control, 0x000.
    pub const NMT: CobId = CobId(0x000);
    /// SYNC, 0x080.
    pub const SYNC: CobId = CobId(0x080);
    /// TIME, 0x100.
    pub const TIME: CobId = CobId(0x100);

    /// Function code base of EMCY (0x080 + node-ID).
    pub const EMCY_BASE: u16 = 0x080;
    /// Function code base of TPDO1..4 (0x180, 0x280, 0x380, 0x480 + node-ID).
    pub const TPDO_BASE: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
    /// Function code base of RPDO1..4 (0x200, 0x300, 0x400, 0x500 + node-ID).
    pub const RPDO_BASE: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
    /// Function code base of SDO server-to-client (0x580 + node-ID).
    pub const SDO_TX_BASE: u16 = 0x580;
    /// Function code base of SDO client-to-server (0x600 + node-ID).
    pub const SDO_RX_BASE: u16 = 0x600;
    /// Function code base of NMT error control, heartbeat and boot-up (0x700 + node-ID).
    pub const HEARTBEAT_BASE: u16 = 0x700;

    /// A COB-ID, checked to fit 11 bits.
    pub const fn new(raw: u16) -> Option<CobId> {
        if raw <= 0x7FF { Some(CobId(raw)) } else { None }
    }

    /// `base + node`, the pre-defined connection set's rule.
    pub const fn for_node(base: u16, node: NodeId) -> CobId {
        CobId((base + node.0 as u16) & 0x7FF)
    }

    /// EMCY of `node`, 0x080 + node-ID.
    pub const fn emcy(node: NodeId) -> CobId {
        CobId::for_node(Self::EMCY_BASE, node)
    }
    /// SDO server-to-client of `node`, 0x580 + node-ID.
    pub const fn sdo_tx(node: NodeId) -> CobId {
        CobId::for_node(Self::SDO_TX_BASE, node)
    }
    /// SDO client-to-server of `node`, 0x600 + node-ID.
    pub const fn sdo_rx(node: NodeId) -> CobId {
        CobId::for_node(Self::SDO_RX_BASE, node)
    }
    /// Heartbeat and boot-up of `node`, 0x700 + node-ID.
    pub const fn heartbeat(node: NodeId) -> CobId {
        CobId::for_node(Self::HEARTBEAT_BASE, node)
    }
    /// TPDO `n` (1..=4) of `node` by the pre-defined connection set.
    pub const fn tpdo(n: usize, node: NodeId) -> CobId {
        CobId::for_node(Self::TPDO_BASE[(n - 1) & 3], node)
    }
    /// RPDO `n` (1..=4) of `node` by the pre-defined connection set.
    pub const fn rpdo(n: usize, node: NodeId) -> CobId {
        CobId::for_node(Self::RPDO_BASE[(n - 1) & 3], node)
    }

    /// The raw 11-bit value.
    pub const fn raw(self) -> u16 {
        self.0
    }

    /// The function code (bits 10..7 of the identifier).
    pub const fn function_code(self) -> u16 {
        self.0 & 0x780
    }

    /// The node-ID part (bits 6..0), if it is a valid node-ID.
    pub fn node(self) -> Option<NodeId> {
        NodeId::new((self.0 & 0x7F) as u8).ok()
    }
}

impl fmt::Display for CobId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:03X}", self.0)
    }
}

/// An object dictionary index (CiA 301 §7.4.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Index(pub u16);

impl fmt::Display for Index {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:04X}", self.0)
    }
}

/// An object dictionary sub-index (CiA 301 §7.4.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SubIndex(pub u8);

impl fmt::Display for SubIndex {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:02X}", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_id_range_is_checked() {
        assert!(NodeId::new(0).is_err());
        assert_eq!(NodeId::new(1).map(NodeId::get), Ok(1));
        assert_eq!(NodeId::new(127).map(NodeId::get), Ok(127));
        assert_eq!(NodeId::new(128), Err(InvalidNodeId(128)));
    }

    #[test]
    fn predefined_connection_set() {
        let n = NodeId::new(3).unwrap();
        assert_eq!(CobId::tpdo(1, n).raw(), 0x183);
        assert_eq!(CobId::tpdo(2, n).raw(), 0x283);
        assert_eq!(CobId::rpdo(1, n).raw(), 0x203);
        assert_eq!(CobId::sdo_tx(n).raw(), 0x583);
        assert_eq!(CobId::sdo_rx(n).raw(), 0x603);
        assert_eq!(CobId::heartbeat(n).raw(), 0x703);
        assert_eq!(CobId::emcy(n).raw(), 0x083);
        assert_eq!(CobId::heartbeat(n).node(), Some(n));
        assert_eq!(CobId::heartbeat(n).function_code(), 0x700);
        assert_eq!(CobId::new(0x800), None);
    }
}
