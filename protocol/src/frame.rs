//! The classic CAN 2.0 frame: 11- or 29-bit identifier, 0–8 data bytes, or a
//! remote frame (ISO 11898-1). CAN FD is not supported.

use core::fmt;

/// A CAN identifier: standard (11-bit) or extended (29-bit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum CanId {
    /// An 11-bit identifier, 0x000..=0x7FF.
    Standard(u16),
    /// A 29-bit identifier, 0x0000_0000..=0x1FFF_FFFF.
    Extended(u32),
}

impl CanId {
    /// Largest standard identifier.
    pub const MAX_STANDARD: u16 = 0x7FF;
    /// Largest extended identifier.
    pub const MAX_EXTENDED: u32 = 0x1FFF_FFFF;

    /// A standard identifier, checked.
    pub fn standard(raw: u16) -> Result<CanId, FrameError> {
        if raw <= Self::MAX_STANDARD {
            Ok(CanId::Standard(raw))
        } else {
            Err(FrameError::IdOutOfRange(u32::from(raw)))
        }
    }

    /// An extended identifier, checked.
    pub fn extended(raw: u32) -> Result<CanId, FrameError> {
        if raw <= Self::MAX_EXTENDED {
            Ok(CanId::Extended(raw))
        } else {
            Err(FrameError::IdOutOfRange(raw))
        }
    }

    /// The raw identifier value without any flag bits.
    pub fn raw(self) -> u32 {
        match self {
            CanId::Standard(id) => u32::from(id),
            CanId::Extended(id) => id,
        }
    }

    /// True for a 29-bit identifier.
    pub fn is_extended(self) -> bool {
        matches!(self, CanId::Extended(_))
    }
}

impl From<crate::CobId> for CanId {
    fn from(cob: crate::CobId) -> CanId {
        CanId::Standard(cob.raw())
    }
}

impl fmt::Display for CanId {
    /// candump's spelling: 3 hex digits for standard, 8 for extended.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CanId::Standard(id) => write!(f, "{id:03X}"),
            CanId::Extended(id) => write!(f, "{id:08X}"),
        }
    }
}

/// Why a frame could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// The identifier does not fit its format (11 or 29 bits).
    IdOutOfRange(u32),
    /// More than 8 data bytes (or a remote DLC above 8).
    TooLong(usize),
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::IdOutOfRange(id) => write!(f, "CAN identifier 0x{id:X} out of range"),
            FrameError::TooLong(n) => write!(f, "{n} data bytes, a classic CAN frame holds 0..=8"),
        }
    }
}

impl std::error::Error for FrameError {}

/// A classic CAN data or remote frame.
///
/// Invariant: `len <= 8`; for a data frame `data[len..]` is zero, so that
/// derived equality compares only the meaningful bytes.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: CanId,
    remote: bool,
    len: u8,
    data: [u8; 8],
}

impl Frame {
    /// A data frame with `data` (0..=8 bytes).
    pub fn new(id: impl Into<CanId>, data: &[u8]) -> Result<Frame, FrameError> {
        if data.len() > 8 {
            return Err(FrameError::TooLong(data.len()));
        }
        let mut buf = [0u8; 8];
        buf[..data.len()].copy_from_slice(data);
        Ok(Frame {
            id: id.into(),
            remote: false,
            // Checked above: data.len() <= 8.
            len: data.len() as u8,
            data: buf,
        })
    }

    /// A remote (RTR) frame asking for `dlc` bytes (0..=8).
    pub fn remote(id: impl Into<CanId>, dlc: u8) -> Result<Frame, FrameError> {
        if dlc > 8 {
            return Err(FrameError::TooLong(usize::from(dlc)));
        }
        Ok(Frame {
            id: id.into(),
            remote: true,
            len: dlc,
            data: [0; 8],
        })
    }

    /// A data frame from a fixed-size array; cannot fail for N <= 8, and the
    /// compiler rejects larger N.
    pub fn from_array<const N: usize>(id: impl Into<CanId>, data: [u8; N]) -> Frame {
        const { assert!(N <= 8, "a classic CAN frame holds at most 8 bytes") };
        let mut buf = [0u8; 8];
        buf[..N].copy_from_slice(&data);
        Frame {
            id: id.into(),
            remote: false,
            len: N as u8,
            data: buf,
        }
    }

    /// The identifier.
    pub fn id(&self) -> CanId {
        self.id
    }

    /// True for a remote (RTR) frame.
    pub fn is_remote(&self) -> bool {
        self.remote
    }

    /// The data length code: the number of data bytes, or the requested
    /// length of a remote frame.
    pub fn dlc(&self) -> u8 {
        self.len
    }

    /// The data bytes (empty for a remote frame).
    pub fn data(&self) -> &[u8] {
        if self.remote {
            &[]
        } else {
            &self.data[..usize::from(self.len)]
        }
    }

    /// The standard identifier when the frame has one, for CANopen dispatch.
    pub fn standard_id(&self) -> Option<u16> {
        match self.id {
            CanId::Standard(id) => Some(id),
            CanId::Extended(_) => None,
        }
    }

    /// Number of bits on the wire in the worst case of bit stuffing, including
    /// SOF, arbitration, control, data, CRC, delimiters, ACK, EOF and the
    /// 3-bit intermission (ISO 11898-1). Used for bus-load budgets.
    pub fn worst_case_bits(&self) -> u32 {
        let data_bits = 8 * u32::from(self.data().len() as u8);
        // Bits subject to stuffing: SOF..CRC.
        let (stuffed, fixed) = match self.id {
            // SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data, CRC 15
            CanId::Standard(_) => (34 + data_bits, 13),
            // SOF 1, id 11, SRR 1, IDE 1, id 18, RTR 1, r1 r0 2, DLC 4, data, CRC 15
            CanId::Extended(_) => (54 + data_bits, 13),
        };
        // CRC delim 1, ACK 2, EOF 7, IFS 3 = 13 fixed bits; one stuff bit per
        // four after the first in the stuffed field, worst case.
        stuffed + (stuffed - 1) / 4 + fixed
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Frame({self})")
    }
}

impl fmt::Display for Frame {
    /// candump's compact spelling: `123#DEADBEEF`, `123#R`, `123#R4`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}#", self.id)?;
        if self.remote {
            f.write_str("R")?;
            if self.len > 0 {
                write!(f, "{}", self.len)?;
            }
            return Ok(());
        }
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn ids_are_range_checked() {
        assert!(CanId::standard(0x7FF).is_ok());
        assert_eq!(CanId::standard(0x800), Err(FrameError::IdOutOfRange(0x800)));
        assert!(CanId::extended(0x1FFF_FFFF).is_ok());
        assert!(CanId::extended(0x2000_0000).is_err());
    }

    #[test]
    fn data_is_limited_to_eight_bytes() {
        let id = CanId::Standard(0x123);
        assert!(Frame::new(id, &[0; 8]).is_ok());
        assert_eq!(Frame::new(id, &[0; 9]), Err(FrameError::TooLong(9)));
        assert_eq!(Frame::remote(id, 9), Err(FrameError::TooLong(9)));
    }

    #[test]
    fn display_is_candump_compact() {
        let f = Frame::from_array(CanId::Standard(0x123), [0xDE, 0xAD, 0xBE, 0xEF]);
        assert_eq!(f.to_string(), "123#DEADBEEF");
        let r = Frame::remote(CanId::Extended(0x1ABCDE), 4).unwrap();
        assert_eq!(r.to_string(), "001ABCDE#R4");
        assert!(r.data().is_empty());
        assert_eq!(
            Frame::new(CanId::Standard(0x80), &[]).unwrap().to_string(),
            "080#"
        );
    }

    #[test]
    fn worst_case_bits_of_sync_and_full_frame() {
        // SYNC without counter: 34 stuffed bits -> 8 stuff bits, +13 = 55.
        let sync = Frame::new(CanId::Standard(0x80), &[]).unwrap();
        assert_eq!(sync.worst_case_bits(), 34 + 8 + 13);
        // 8-byte standard frame: 98 stuffed bits -> 24 stuff bits, +13 = 135.
        let full = Frame::new(CanId::Standard(0x181), &[0; 8]).unwrap();
        assert_eq!(full.worst_case_bits(), 98 + 24 + 13);
    }

    proptest! {
        #[test]
        fn data_round_trips(id in 0u16..=0x7FF, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = Frame::new(CanId::Standard(id), &data).unwrap();
            prop_assert_eq!(f.data(), &data[..]);
            prop_assert_eq!(usize::from(f.dlc()), data.len());
            prop_assert!(!f.is_remote());
        }
    }
}
