//! The project's process data, defined once: the PDOs the gateway maps on
//! every drive (ARCHITECTURE.md, "Time model": RPDO1 to each drive, TPDO1 and
//! TPDO2 from each drive on every SYNC) as typed values, with their mapping
//! and their bytes, and the touch-probe words they carry.
//!
//! What it is for:
//! - [`Rpdo1`] (controlword, target torque, touch-probe function), [`Tpdo1`]
//!   (position and velocity actual value) and [`Tpdo2`] (statusword, digital
//!   inputs, touch-probe status): each with its `MAPPING` (the entries of
//!   0x1600 / 0x1A00 / 0x1A01, CiA 301 §7.5.2.36), its length `LEN`, `parse`
//!   from the PDO bytes, `to_bytes` / `emit` and `frame` for a node on the
//!   pre-defined COB-ID (CiA 301 §7.3.3), in the manner of smoltcp's `Repr`
//!   types;
//! - [`TouchProbeFunction`] (0x60B8) and [`TouchProbeStatus`] (0x60B9): the
//!   touch-probe bits, per probe ([`Probe`]) and as whole-word constants;
//! - [`drive_default`]: the mappings the project's drives start with, before
//!   a master remaps them.
//!
//! What it guarantees: `parse` never panics and refuses any length but
//! `LEN`; the byte layout is the one CiA 301 §7.2.2.2 gives the mapping
//! (objects in mapping order, each little-endian), which the tests check
//! against [`crate::pdo::PdoMapping::pack`].
//!
//! What it does not do: follow a mapping changed at run time (a decoder that
//! must, walks the mapping entries instead), or interpret the controlword
//! and statusword (that is [`crate::cia402`]).

use core::fmt;

use crate::cia402::{Controlword, Statusword};
use crate::frame::Frame;
use crate::ids::{CobId, NodeId};
use crate::objects;
use crate::pdo::MappingEntry;

/// A PDO's bytes that cannot be its typed value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcessDataError {
    /// The data is not the PDO's length.
    Length {
        /// The PDO, e.g. `"TPDO1"`.
        pdo: &'static str,
        /// Bytes the mapping needs.
        expected: usize,
        /// Bytes received.
        found: usize,
    },
}

impl fmt::Display for ProcessDataError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ProcessDataError::Length {
                pdo,
                expected,
                found,
            } => write!(f, "{pdo} of {found} bytes, expected {expected}"),
        }
    }
}

impl std::error::Error for ProcessDataError {}

/// Bytes of a mapping: the sum of its bit lengths, rounded up.
pub const fn mapping_len(mapping: &[MappingEntry]) -> usize {
    let mut bits = 0usize;
    let mut k = 0;
    while k < mapping.len() {
        bits += mapping[k].bits as usize;
        k += 1;
    }
    bits.div_ceil(8)
}

/// `data` as exactly `N` bytes, or the length error of `pdo`.
fn exact<'a, const N: usize>(
    data: &'a [u8],
    pdo: &'static str,
) -> Result<&'a [u8; N], ProcessDataError> {
    data.try_into().map_err(|_| ProcessDataError::Length {
        pdo,
        expected: N,
        found: data.len(),
    })
}

/// Copies `bytes` into the start of `buf`, or the length error of `pdo`
/// when `buf` is shorter.
fn emit_into(bytes: &[u8], buf: &mut [u8], pdo: &'static str) -> Result<(), ProcessDataError> {
    match buf.get_mut(..bytes.len()) {
        Some(out) => {
            out.copy_from_slice(bytes);
            Ok(())
        }
        None => Err(ProcessDataError::Length {
            pdo,
            expected: bytes.len(),
            found: buf.len(),
        }),
    }
}

/// One of the two touch probes of CiA 402-2 (objects 0x60B8, 0x60B9): probe
/// 1 in the low byte of both words, probe 2 in the high byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Probe {
    /// Touch probe 1: bits 0–7; latches 0x60BA (positive), 0x60BB (negative).
    One = 0,
    /// Touch probe 2: bits 8–15; latches 0x60BC (positive), 0x60BD (negative).
    Two = 1,
}

impl Probe {
    /// Both probes, probe 1 first.
    pub const ALL: [Probe; 2] = [Probe::One, Probe::Two];

    /// 0 for probe 1, 1 for probe 2.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Where the probe's byte starts in 0x60B8 and 0x60B9: bit 0 or bit 8.
    /// The per-probe constants of [`TouchProbeFunction`] and
    /// [`TouchProbeStatus`] shifted left by this are the probe's bits.
    pub const fn shift(self) -> u32 {
        8 * self as u32
    }

    /// Object index of the probe's positive (`true`) or negative edge value.
    pub const fn value_index(self, positive: bool) -> u16 {
        match (self, positive) {
            (Probe::One, true) => objects::TOUCH_PROBE_1_POSITIVE_VALUE,
            (Probe::One, false) => objects::TOUCH_PROBE_1_NEGATIVE_VALUE,
            (Probe::Two, true) => objects::TOUCH_PROBE_2_POSITIVE_VALUE,
            (Probe::Two, false) => objects::TOUCH_PROBE_2_NEGATIVE_VALUE,
        }
    }
}

/// The touch probe function, object 0x60B8 (CiA 402-2, object 0x60B8).
///
/// Per probe (probe 1 at bits 0–5, probe 2 at bits 8–13): bit 0 switch on;
/// bit 1 continuous (0 = first event only); bits 2–3 trigger source (00 =
/// the touch-probe input, in this project the homing mark; 01 = the
/// encoder's zero impulse; the drives treat the other values as the
/// touch-probe input); bit 4 sample on the positive edge; bit 5 sample on
/// the negative edge. A first-event probe is re-armed by switching it off
/// and on, or by clearing and setting the edge's enable bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct TouchProbeFunction(pub u16);

impl TouchProbeFunction {
    /// Both probes off.
    pub const OFF: TouchProbeFunction = TouchProbeFunction(0);

    /// Per probe, bit 0: switched on.
    pub const ENABLE: u16 = 0x0001;
    /// Per probe, bit 1: continuous (clear: first event only).
    pub const CONTINUOUS: u16 = 0x0002;
    /// Per probe, bits 2–3: the trigger source.
    pub const SOURCE_MASK: u16 = 0x000C;
    /// Trigger source 00: the touch-probe input (the homing mark).
    pub const SOURCE_INPUT: u16 = 0x0000;
    /// Trigger source 01: the encoder's zero impulse (index pulse).
    pub const SOURCE_ZERO_IMPULSE: u16 = 0x0004;
    /// Per probe, bit 4: sample on the positive (rising) edge.
    pub const POSITIVE_EDGE: u16 = 0x0010;
    /// Per probe, bit 5: sample on the negative (falling) edge.
    pub const NEGATIVE_EDGE: u16 = 0x0020;

    /// Probe 1 switched on (with source bits 00: the touch-probe input).
    pub const P1_ENABLE: u16 = Self::ENABLE;
    /// Probe 1 continuous.
    pub const P1_CONTINUOUS: u16 = Self::CONTINUOUS;
    /// Probe 1 trigger source = the encoder's zero impulse.
    pub const P1_SOURCE_ZERO_IMPULSE: u16 = Self::SOURCE_ZERO_IMPULSE;
    /// Probe 1 samples on the positive edge.
    pub const P1_POSITIVE_EDGE: u16 = Self::POSITIVE_EDGE;
    /// Probe 1 samples on the negative edge.
    pub const P1_NEGATIVE_EDGE: u16 = Self::NEGATIVE_EDGE;
    /// Probe 2 switched on.
    pub const P2_ENABLE: u16 = Self::ENABLE << 8;
    /// Probe 2 continuous.
    pub const P2_CONTINUOUS: u16 = Self::CONTINUOUS << 8;
    /// Probe 2 trigger source = the encoder's zero impulse (bits 10–11 = 01).
    pub const P2_SOURCE_ZERO_IMPULSE: u16 = Self::SOURCE_ZERO_IMPULSE << 8;
    /// Probe 2 samples on the positive edge.
    pub const P2_POSITIVE_EDGE: u16 = Self::POSITIVE_EDGE << 8;
    /// Probe 2 samples on the negative edge.
    pub const P2_NEGATIVE_EDGE: u16 = Self::NEGATIVE_EDGE << 8;

    /// True if all of `bits` are set.
    pub const fn has(self, bits: u16) -> bool {
        self.0 & bits == bits
    }

    /// The byte of `probe`, in the per-probe bit positions.
    pub const fn of(self, probe: Probe) -> u16 {
        (self.0 >> probe.shift()) & 0x00FF
    }

    /// Bit 0 of `probe`: switched on.
    pub const fn is_enabled(self, probe: Probe) -> bool {
        self.of(probe) & Self::ENABLE != 0
    }

    /// Bit 1 of `probe`: continuous (else first event only).
    pub const fn is_continuous(self, probe: Probe) -> bool {
        self.of(probe) & Self::CONTINUOUS != 0
    }

    /// Bits 2–3 of `probe` are 01: it triggers on the zero impulse (any
    /// other value: the touch-probe input).
    pub const fn triggers_on_zero_impulse(self, probe: Probe) -> bool {
        self.of(probe) & Self::SOURCE_MASK == Self::SOURCE_ZERO_IMPULSE
    }

    /// Bit 4 of `probe`: samples on the positive edge.
    pub const fn samples_positive_edge(self, probe: Probe) -> bool {
        self.of(probe) & Self::POSITIVE_EDGE != 0
    }

    /// Bit 5 of `probe`: samples on the negative edge.
    pub const fn samples_negative_edge(self, probe: Probe) -> bool {
        self.of(probe) & Self::NEGATIVE_EDGE != 0
    }
}

impl fmt::Display for TouchProbeFunction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:04X}", self.0)
    }
}

/// The touch probe status, object 0x60B9 (CiA 402-2, object 0x60B9).
///
/// Per probe (probe 1 at bits 0–7, probe 2 at bits 8–15): bit 0 switched
/// on; bit 1 positive edge value stored; bit 2 negative edge value stored;
/// bit 7 (a user-defined bit in CiA 402-2) the probe input's current level,
/// in this project the homing mark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct TouchProbeStatus(pub u16);

impl TouchProbeStatus {
    /// Per probe, bit 0: switched on.
    pub const ENABLED: u16 = 0x0001;
    /// Per probe, bit 1: a positive edge value is stored.
    pub const POSITIVE_STORED: u16 = 0x0002;
    /// Per probe, bit 2: a negative edge value is stored.
    pub const NEGATIVE_STORED: u16 = 0x0004;
    /// Per probe, bit 7: the probe input's level (the homing mark).
    pub const INPUT_LEVEL: u16 = 0x0080;

    /// Probe 1 switched on.
    pub const P1_ENABLED: u16 = Self::ENABLED;
    /// Probe 1 positive edge value stored (0x60BA).
    pub const P1_POSITIVE_STORED: u16 = Self::POSITIVE_STORED;
    /// Probe 1 negative edge value stored (0x60BB).
    pub const P1_NEGATIVE_STORED: u16 = Self::NEGATIVE_STORED;
    /// Probe 1 input level.
    pub const P1_INPUT_LEVEL: u16 = Self::INPUT_LEVEL;
    /// Probe 2 switched on.
    pub const P2_ENABLED: u16 = Self::ENABLED << 8;
    /// Probe 2 positive edge value stored (0x60BC).
    pub const P2_POSITIVE_STORED: u16 = Self::POSITIVE_STORED << 8;
    /// Probe 2 negative edge value stored (0x60BD).
    pub const P2_NEGATIVE_STORED: u16 = Self::NEGATIVE_STORED << 8;
    /// Probe 2 input level.
    pub const P2_INPUT_LEVEL: u16 = Self::INPUT_LEVEL << 8;

    /// True if all of `bits` are set.
    pub const fn has(self, bits: u16) -> bool {
        self.0 & bits == bits
    }

    /// The byte of `probe`, in the per-probe bit positions.
    pub const fn of(self, probe: Probe) -> u16 {
        (self.0 >> probe.shift()) & 0x00FF
    }

    /// The bit that says `probe`'s positive (`true`) or negative edge value
    /// is stored, in the whole word.
    pub const fn stored_bit(probe: Probe, positive: bool) -> u16 {
        let bit = if positive {
            Self::POSITIVE_STORED
        } else {
            Self::NEGATIVE_STORED
        };
        bit << probe.shift()
    }

    /// Bit 0 of `probe`: switched on.
    pub const fn is_enabled(self, probe: Probe) -> bool {
        self.of(probe) & Self::ENABLED != 0
    }

    /// Bit 1 of `probe`: a positive edge value is stored.
    pub const fn positive_stored(self, probe: Probe) -> bool {
        self.of(probe) & Self::POSITIVE_STORED != 0
    }

    /// Bit 2 of `probe`: a negative edge value is stored.
    pub const fn negative_stored(self, probe: Probe) -> bool {
        self.of(probe) & Self::NEGATIVE_STORED != 0
    }

    /// Bit 7 of `probe`: the probe input's level.
    pub const fn input_level(self, probe: Probe) -> bool {
        self.of(probe) & Self::INPUT_LEVEL != 0
    }
}

impl fmt::Display for TouchProbeStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:04X}", self.0)
    }
}

/// RPDO1, master → drive: controlword, target torque, touch-probe function.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Rpdo1 {
    /// 0x6040, CiA 402-2 §6.3.1.
    pub controlword: Controlword,
    /// 0x6071, per mille of the rated torque (0x6076).
    pub target_torque: i16,
    /// 0x60B8.
    pub touch_probe_function: TouchProbeFunction,
}

impl Rpdo1 {
    /// The mapping (0x1600 sub 1..=3).
    pub const MAPPING: [MappingEntry; 3] = [
        MappingEntry::new(objects::CONTROLWORD, 0, 16),
        MappingEntry::new(objects::TARGET_TORQUE, 0, 16),
        MappingEntry::new(objects::TOUCH_PROBE_FUNCTION, 0, 16),
    ];
    /// Bytes.
    pub const LEN: usize = 6;
    /// PDO number in the pre-defined connection set.
    pub const NUMBER: usize = 1;
    const NAME: &'static str = "RPDO1";

    /// The COB-ID for `node`, 0x200 + node-ID.
    pub const fn cob_id(node: NodeId) -> CobId {
        CobId::rpdo(Self::NUMBER, node)
    }

    /// Parses the PDO bytes; any length but [`Rpdo1::LEN`] is an error.
    pub fn parse(data: &[u8]) -> Result<Rpdo1, ProcessDataError> {
        let b: &[u8; Self::LEN] = exact(data, Self::NAME)?;
        Ok(Rpdo1 {
            controlword: Controlword(u16::from_le_bytes([b[0], b[1]])),
            target_torque: i16::from_le_bytes([b[2], b[3]]),
            touch_probe_function: TouchProbeFunction(u16::from_le_bytes([b[4], b[5]])),
        })
    }

    /// The PDO bytes.
    pub fn to_bytes(&self) -> [u8; Self::LEN] {
        let [c0, c1] = self.controlword.0.to_le_bytes();
        let [t0, t1] = self.target_torque.to_le_bytes();
        let [p0, p1] = self.touch_probe_function.0.to_le_bytes();
        [c0, c1, t0, t1, p0, p1]
    }

    /// Writes the PDO bytes into the start of `buf` (an error if shorter
    /// than [`Rpdo1::LEN`]).
    pub fn emit(&self, buf: &mut [u8]) -> Result<(), ProcessDataError> {
        emit_into(&self.to_bytes(), buf, Self::NAME)
    }

    /// The CAN frame to `node`.
    pub fn frame(&self, node: NodeId) -> Frame {
        Frame::from_array(Self::cob_id(node), self.to_bytes())
    }
}

/// TPDO1, drive → master: position and velocity actual value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Tpdo1 {
    /// 0x6064, encoder counts.
    pub position: i32,
    /// 0x606C, counts per second.
    pub velocity: i32,
}

impl Tpdo1 {
    /// The mapping (0x1A00 sub 1..=2).
    pub const MAPPING: [MappingEntry; 2] = [
        MappingEntry::new(objects::POSITION_ACTUAL_VALUE, 0, 32),
        MappingEntry::new(objects::VELOCITY_ACTUAL_VALUE, 0, 32),
    ];
    /// Bytes.
    pub const LEN: usize = 8;
    /// PDO number in the pre-defined connection set.
    pub const NUMBER: usize = 1;
    const NAME: &'static str = "TPDO1";

    /// The COB-ID of `node`, 0x180 + node-ID.
    pub const fn cob_id(node: NodeId) -> CobId {
        CobId::tpdo(Self::NUMBER, node)
    }

    /// Parses the PDO bytes; any length but [`Tpdo1::LEN`] is an error.
    pub fn parse(data: &[u8]) -> Result<Tpdo1, ProcessDataError> {
        let b: &[u8; Self::LEN] = exact(data, Self::NAME)?;
        Ok(Tpdo1 {
            position: i32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            velocity: i32::from_le_bytes([b[4], b[5], b[6], b[7]]),
        })
    }

    /// The PDO bytes.
    pub fn to_bytes(&self) -> [u8; Self::LEN] {
        let [p0, p1, p2, p3] = self.position.to_le_bytes();
        let [v0, v1, v2, v3] = self.velocity.to_le_bytes();
        [p0, p1, p2, p3, v0, v1, v2, v3]
    }

    /// Writes the PDO bytes into the start of `buf` (an error if shorter
    /// than [`Tpdo1::LEN`]).
    pub fn emit(&self, buf: &mut [u8]) -> Result<(), ProcessDataError> {
        emit_into(&self.to_bytes(), buf, Self::NAME)
    }

    /// The CAN frame from `node`.
    pub fn frame(&self, node: NodeId) -> Frame {
        Frame::from_array(Self::cob_id(node), self.to_bytes())
    }
}

/// TPDO2, drive → master: statusword, digital inputs, touch-probe status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Tpdo2 {
    /// 0x6041, CiA 402-2 §6.3.2.
    pub statusword: Statusword,
    /// 0x60FD, CiA 402-2 §6.12 (bit 2: the home switch, the homing mark).
    pub digital_inputs: u32,
    /// 0x60B9.
    pub touch_probe_status: TouchProbeStatus,
}

impl Tpdo2 {
    /// The mapping (0x1A01 sub 1..=3).
    pub const MAPPING: [MappingEntry; 3] = [
        MappingEntry::new(objects::STATUSWORD, 0, 16),
        MappingEntry::new(objects::DIGITAL_INPUTS, 0, 32),
        MappingEntry::new(objects::TOUCH_PROBE_STATUS, 0, 16),
    ];
    /// Bytes.
    pub const LEN: usize = 8;
    /// PDO number in the pre-defined connection set.
    pub const NUMBER: usize = 2;
    const NAME: &'static str = "TPDO2";

    /// The COB-ID of `node`, 0x280 + node-ID.
    pub const fn cob_id(node: NodeId) -> CobId {
        CobId::tpdo(Self::NUMBER, node)
    }

    /// Parses the PDO bytes; any length but [`Tpdo2::LEN`] is an error.
    pub fn parse(data: &[u8]) -> Result<Tpdo2, ProcessDataError> {
        let b: &[u8; Self::LEN] = exact(data, Self::NAME)?;
        Ok(Tpdo2 {
            statusword: Statusword(u16::from_le_bytes([b[0], b[1]])),
            digital_inputs: u32::from_le_bytes([b[2], b[3], b[4], b[5]]),
            touch_probe_status: TouchProbeStatus(u16::from_le_bytes([b[6], b[7]])),
        })
    }

    /// The PDO bytes.
    pub fn to_bytes(&self) -> [u8; Self::LEN] {
        let [s0, s1] = self.statusword.0.to_le_bytes();
        let [d0, d1, d2, d3] = self.digital_inputs.to_le_bytes();
        let [p0, p1] = self.touch_probe_status.0.to_le_bytes();
        [s0, s1, d0, d1, d2, d3, p0, p1]
    }

    /// Writes the PDO bytes into the start of `buf` (an error if shorter
    /// than [`Tpdo2::LEN`]).
    pub fn emit(&self, buf: &mut [u8]) -> Result<(), ProcessDataError> {
        emit_into(&self.to_bytes(), buf, Self::NAME)
    }

    /// The CAN frame from `node`.
    pub fn frame(&self, node: NodeId) -> Frame {
        Frame::from_array(Self::cob_id(node), self.to_bytes())
    }
}

// Each LEN is its mapping's length: checked when the crate is compiled.
const _: () = assert!(mapping_len(&Rpdo1::MAPPING) == Rpdo1::LEN);
const _: () = assert!(mapping_len(&Tpdo1::MAPPING) == Tpdo1::LEN);
const _: () = assert!(mapping_len(&Tpdo2::MAPPING) == Tpdo2::LEN);

/// The mappings the project's drives (drive-sim) have after a reset of
/// communication, before a master remaps them (CiA 301 §7.3.2.2.4: reset
/// communication restores the communication parameters). TPDO1 and TPDO2
/// are the gateway's own; RPDO1 lacks the touch-probe function, which RPDO2
/// carries with a velocity set-point and the mode of operation.
pub mod drive_default {
    use super::{Rpdo1, Tpdo1, Tpdo2};
    use crate::objects;
    use crate::pdo::MappingEntry;

    /// TPDO1: as [`Tpdo1::MAPPING`].
    pub const TPDO1: [MappingEntry; 2] = Tpdo1::MAPPING;
    /// TPDO2: as [`Tpdo2::MAPPING`].
    pub const TPDO2: [MappingEntry; 3] = Tpdo2::MAPPING;
    /// RPDO1: controlword and target torque, the first two entries of
    /// [`Rpdo1::MAPPING`].
    pub const RPDO1: [MappingEntry; 2] = [Rpdo1::MAPPING[0], Rpdo1::MAPPING[1]];
    /// RPDO2: target velocity, touch-probe function, modes of operation.
    pub const RPDO2: [MappingEntry; 3] = [
        MappingEntry::new(objects::TARGET_VELOCITY, 0, 32),
        MappingEntry::new(objects::TOUCH_PROBE_FUNCTION, 0, 16),
        MappingEntry::new(objects::MODES_OF_OPERATION, 0, 8),
    ];
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Index;
    use crate::SubIndex;
    use crate::od::{DataType, Entry, ObjectDictionary};
    use crate::pdo::PdoMapping;
    use core::mem::size_of;
    use proptest::prelude::*;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    #[test]
    fn rpdo1_fixture() {
        // controlword 0x000F (Enable operation), torque -500 ‰ = 0xFE0C,
        // probe 1 on, positive edge: 0x0011.
        let p = Rpdo1 {
            controlword: Controlword(0x000F),
            target_torque: -500,
            touch_probe_function: TouchProbeFunction(
                TouchProbeFunction::P1_ENABLE | TouchProbeFunction::P1_POSITIVE_EDGE,
            ),
        };
        let bytes = [0x0F, 0x00, 0x0C, 0xFE, 0x11, 0x00];
        assert_eq!(p.to_bytes(), bytes);
        assert_eq!(Rpdo1::parse(&bytes), Ok(p));
        let f = p.frame(node(3));
        assert_eq!(f.standard_id(), Some(0x203));
        assert_eq!(f.data(), bytes);
    }

    #[test]
    fn tpdo1_fixture() {
        // position 4096 = 0x00001000, velocity -2 = 0xFFFFFFFE.
        let bytes = [0x00, 0x10, 0x00, 0x00, 0xFE, 0xFF, 0xFF, 0xFF];
        let p = Tpdo1 {
            position: 4096,
            velocity: -2,
        };
        assert_eq!(Tpdo1::parse(&bytes), Ok(p));
        assert_eq!(p.to_bytes(), bytes);
        let f = p.frame(node(1));
        assert_eq!(f.standard_id(), Some(0x181));
        assert_eq!(f.data(), bytes);
    }

    #[test]
    fn tpdo2_fixture() {
        // statusword 0x0627, digital inputs 0x00000004 (home switch), probe
        // status 0x8083: probe 1 on, positive edge stored, input high.
        let bytes = [0x27, 0x06, 0x04, 0x00, 0x00, 0x00, 0x83, 0x80];
        let p = Tpdo2::parse(&bytes).unwrap();
        assert_eq!(p.statusword, Statusword(0x0627));
        assert_eq!(p.digital_inputs, 0x0000_0004);
        assert_eq!(p.touch_probe_status, TouchProbeStatus(0x8083));
        let s = p.touch_probe_status;
        assert!(s.is_enabled(Probe::One) && s.positive_stored(Probe::One));
        assert!(!s.negative_stored(Probe::One) && !s.is_enabled(Probe::Two));
        assert!(s.input_level(Probe::One) && s.input_level(Probe::Two));
        assert_eq!(p.to_bytes(), bytes);
        assert_eq!(p.frame(node(2)).standard_id(), Some(0x282));
    }

    #[test]
    fn wrong_lengths_are_errors() {
        let data = [0u8; 9];
        for n in 0..=9 {
            let d = &data[..n];
            assert_eq!(Rpdo1::parse(d).is_ok(), n == 6, "{n}");
            assert_eq!(Tpdo1::parse(d).is_ok(), n == 8, "{n}");
            assert_eq!(Tpdo2::parse(d).is_ok(), n == 8, "{n}");
        }
        let e = Rpdo1::parse(&[0x0F, 0x00, 0x0C, 0xFE]).unwrap_err();
        assert_eq!(
            e,
            ProcessDataError::Length {
                pdo: "RPDO1",
                expected: 6,
                found: 4
            }
        );
        assert_eq!(e.to_string(), "RPDO1 of 4 bytes, expected 6");
        assert_eq!(
            Tpdo2::parse(&[0; 7]).unwrap_err().to_string(),
            "TPDO2 of 7 bytes, expected 8"
        );
        // emit needs room for LEN bytes, and leaves the rest alone.
        let mut short = [0u8; 5];
        assert_eq!(
            Rpdo1::default().emit(&mut short),
            Err(ProcessDataError::Length {
                pdo: "RPDO1",
                expected: 6,
                found: 5
            })
        );
        let mut buf = [0xAAu8; 8];
        Rpdo1 {
            controlword: Controlword(0x0006),
            ..Rpdo1::default()
        }
        .emit(&mut buf)
        .unwrap();
        assert_eq!(buf, [0x06, 0, 0, 0, 0, 0, 0xAA, 0xAA]);
    }

    /// The size in bytes of a mapped object's data type.
    fn type_size(index: u16) -> usize {
        match index {
            objects::CONTROLWORD | objects::STATUSWORD => 2,
            objects::TOUCH_PROBE_FUNCTION | objects::TOUCH_PROBE_STATUS => 2,
            objects::TARGET_TORQUE => 2,
            objects::POSITION_ACTUAL_VALUE | objects::VELOCITY_ACTUAL_VALUE => 4,
            objects::DIGITAL_INPUTS | objects::TARGET_VELOCITY => 4,
            objects::MODES_OF_OPERATION => 1,
            other => panic!("0x{other:04X} is not process data"),
        }
    }

    #[test]
    fn mappings_match_lengths_and_field_types() {
        let bits = |m: &[MappingEntry]| m.iter().map(|e| usize::from(e.bits)).sum::<usize>();
        assert_eq!(bits(&Rpdo1::MAPPING), 8 * Rpdo1::LEN);
        assert_eq!(bits(&Tpdo1::MAPPING), 8 * Tpdo1::LEN);
        assert_eq!(bits(&Tpdo2::MAPPING), 8 * Tpdo2::LEN);
        // Each entry is as wide as its field's type, in field order.
        let widths = |m: &[MappingEntry]| m.iter().map(|e| usize::from(e.bits) / 8).collect();
        let rpdo1: Vec<usize> = widths(&Rpdo1::MAPPING);
        assert_eq!(
            rpdo1,
            [
                size_of::<Controlword>(),
                size_of::<i16>(),
                size_of::<TouchProbeFunction>()
            ]
        );
        let tpdo1: Vec<usize> = widths(&Tpdo1::MAPPING);
        assert_eq!(tpdo1, [size_of::<i32>(), size_of::<i32>()]);
        let tpdo2: Vec<usize> = widths(&Tpdo2::MAPPING);
        assert_eq!(
            tpdo2,
            [
                size_of::<Statusword>(),
                size_of::<u32>(),
                size_of::<TouchProbeStatus>()
            ]
        );
        // And as wide as the object's data type.
        for m in [
            &Rpdo1::MAPPING[..],
            &Tpdo1::MAPPING,
            &Tpdo2::MAPPING,
            &drive_default::RPDO1,
            &drive_default::RPDO2,
        ] {
            for e in m {
                assert_eq!(e.sub, SubIndex(0));
                assert_eq!(usize::from(e.bits), 8 * type_size(e.index.0), "{e:?}");
            }
        }
        assert_eq!(mapping_len(&drive_default::RPDO1), 4);
        assert_eq!(mapping_len(&drive_default::RPDO2), 7);
    }

    /// A dictionary holding the process-data objects.
    fn od() -> ObjectDictionary {
        ObjectDictionary::builder()
            .var(
                objects::CONTROLWORD,
                "Controlword",
                Entry::u16(0).mappable(),
            )
            .var(objects::STATUSWORD, "Statusword", Entry::u16(0).mappable())
            .var(
                objects::TARGET_TORQUE,
                "Target torque",
                Entry::i16(0).mappable(),
            )
            .var(
                objects::POSITION_ACTUAL_VALUE,
                "Position",
                Entry::i32(0).mappable(),
            )
            .var(
                objects::VELOCITY_ACTUAL_VALUE,
                "Velocity",
                Entry::i32(0).mappable(),
            )
            .var(
                objects::DIGITAL_INPUTS,
                "Digital inputs",
                Entry::u32(0).mappable(),
            )
            .var(
                objects::TOUCH_PROBE_FUNCTION,
                "TP function",
                Entry::u16(0).mappable(),
            )
            .var(
                objects::TOUCH_PROBE_STATUS,
                "TP status",
                Entry::u16(0).mappable(),
            )
            .build()
            .unwrap()
    }

    /// The bytes the generic mapping code packs from `od` for `mapping`.
    fn packed(od: &ObjectDictionary, mapping: &[MappingEntry]) -> Vec<u8> {
        let m = PdoMapping::new(mapping).unwrap();
        let mut out = [0u8; 8];
        let n = m.pack(od, &mut out).unwrap();
        out[..n].to_vec()
    }

    #[test]
    fn field_types_match_the_dictionary_types() {
        let od = od();
        for e in Rpdo1::MAPPING
            .iter()
            .chain(&Tpdo1::MAPPING)
            .chain(&Tpdo2::MAPPING)
        {
            let ty = od.entry(e.index, e.sub).unwrap().data_type();
            assert_eq!(ty.size().map(|s| 8 * s), Some(usize::from(e.bits)), "{e:?}");
        }
        assert_eq!(
            od.entry(Index(objects::TARGET_TORQUE), SubIndex(0))
                .unwrap()
                .data_type(),
            DataType::Integer16
        );
    }

    #[test]
    fn touch_probe_bits() {
        assert_eq!(TouchProbeFunction::P1_ENABLE, 0x0001);
        assert_eq!(TouchProbeFunction::P1_POSITIVE_EDGE, 0x0010);
        assert_eq!(TouchProbeFunction::P1_NEGATIVE_EDGE, 0x0020);
        assert_eq!(TouchProbeFunction::P2_ENABLE, 0x0100);
        assert_eq!(TouchProbeFunction::P2_SOURCE_ZERO_IMPULSE, 0x0400);
        assert_eq!(TouchProbeFunction::P2_POSITIVE_EDGE, 0x1000);
        assert_eq!(TouchProbeFunction::P2_NEGATIVE_EDGE, 0x2000);
        assert_eq!(TouchProbeStatus::P1_POSITIVE_STORED, 0x0002);
        assert_eq!(TouchProbeStatus::P1_NEGATIVE_STORED, 0x0004);
        assert_eq!(TouchProbeStatus::P2_POSITIVE_STORED, 0x0200);
        assert_eq!(TouchProbeStatus::P2_NEGATIVE_STORED, 0x0400);
        assert_eq!(
            TouchProbeStatus::P1_INPUT_LEVEL | TouchProbeStatus::P2_INPUT_LEVEL,
            0x8080
        );
        assert_eq!(TouchProbeStatus::stored_bit(Probe::Two, true), 0x0200);
        assert_eq!(TouchProbeStatus::stored_bit(Probe::One, false), 0x0004);
        assert_eq!(Probe::Two.value_index(false), 0x60BD);
        // Probe 2 on, continuous, zero impulse, both edges.
        let f = TouchProbeFunction(0x3700);
        assert!(!f.is_enabled(Probe::One));
        assert!(f.is_enabled(Probe::Two) && f.is_continuous(Probe::Two));
        assert!(f.triggers_on_zero_impulse(Probe::Two));
        assert!(f.samples_positive_edge(Probe::Two) && f.samples_negative_edge(Probe::Two));
        // Source bits 10 and 11 are not the zero impulse.
        assert!(!TouchProbeFunction(0x0009).triggers_on_zero_impulse(Probe::One));
        assert!(!TouchProbeFunction(0x000D).triggers_on_zero_impulse(Probe::One));
        assert!(TouchProbeFunction(0x0011).has(0x0011));
        assert_eq!(TouchProbeFunction(0x0011).to_string(), "0x0011");
    }

    proptest! {
        #[test]
        fn rpdo1_round_trips_and_matches_the_mapping(cw: u16, torque: i16, tp: u16) {
            let p = Rpdo1 {
                controlword: Controlword(cw),
                target_torque: torque,
                touch_probe_function: TouchProbeFunction(tp),
            };
            prop_assert_eq!(Rpdo1::parse(&p.to_bytes()), Ok(p));
            let mut od = od();
            od.set_u16(Index(objects::CONTROLWORD), SubIndex(0), cw).unwrap();
            od.set_i16(Index(objects::TARGET_TORQUE), SubIndex(0), torque).unwrap();
            od.set_u16(Index(objects::TOUCH_PROBE_FUNCTION), SubIndex(0), tp).unwrap();
            prop_assert_eq!(packed(&od, &Rpdo1::MAPPING), p.to_bytes().to_vec());
        }

        #[test]
        fn tpdo1_round_trips_and_matches_the_mapping(position: i32, velocity: i32) {
            let p = Tpdo1 { position, velocity };
            prop_assert_eq!(Tpdo1::parse(&p.to_bytes()), Ok(p));
            let mut od = od();
            od.set_i32(Index(objects::POSITION_ACTUAL_VALUE), SubIndex(0), position).unwrap();
            od.set_i32(Index(objects::VELOCITY_ACTUAL_VALUE), SubIndex(0), velocity).unwrap();
            prop_assert_eq!(packed(&od, &Tpdo1::MAPPING), p.to_bytes().to_vec());
        }

        #[test]
        fn tpdo2_round_trips_and_matches_the_mapping(sw: u16, di: u32, tp: u16) {
            let p = Tpdo2 {
                statusword: Statusword(sw),
                digital_inputs: di,
                touch_probe_status: TouchProbeStatus(tp),
            };
            prop_assert_eq!(Tpdo2::parse(&p.to_bytes()), Ok(p));
            let mut od = od();
            od.set_u16(Index(objects::STATUSWORD), SubIndex(0), sw).unwrap();
            od.set_u32(Index(objects::DIGITAL_INPUTS), SubIndex(0), di).unwrap();
            od.set_u16(Index(objects::TOUCH_PROBE_STATUS), SubIndex(0), tp).unwrap();
            prop_assert_eq!(packed(&od, &Tpdo2::MAPPING), p.to_bytes().to_vec());
        }

        #[test]
        fn parse_never_panics(data in proptest::collection::vec(any::<u8>(), 0..=9)) {
            let _ = Rpdo1::parse(&data);
            let _ = Tpdo1::parse(&data);
            let _ = Tpdo2::parse(&data);
        }

        #[test]
        fn parse_emit_is_identity(data: [u8; 8]) {
            prop_assert_eq!(Tpdo1::parse(&data).unwrap().to_bytes(), data);
            prop_assert_eq!(Tpdo2::parse(&data).unwrap().to_bytes(), data);
            let r = &data[..Rpdo1::LEN];
            let back = Rpdo1::parse(r).unwrap().to_bytes();
            prop_assert_eq!(back.as_slice(), r);
        }
    }
}
