//! Process data objects, CiA 301 §7.2.2 and the PDO parameter objects of
//! §7.5.2.35–7.5.2.38 (0x1400/0x1600 receive, 0x1800/0x1A00 transmit).
//!
//! What it is for: typed values of the communication parameters
//! ([`PdoCobId`], [`TransmissionType`], [`CommParams`]) and mapping entries
//! ([`MappingEntry`]); validating a mapping against the object dictionary
//! and packing / unpacking the mapped objects into PDO bytes
//! ([`PdoMapping`]); declaring the parameter objects of PDO n in one line
//! ([`declare_rpdo`], [`declare_tpdo`]); enforcing the mapping procedure of
//! §7.5.2.36 on SDO writes ([`PdoValidator`]); deciding on which SYNC a
//! synchronous TPDO is sent ([`SyncTpdoSchedule`]).
//!
//! What it guarantees: no panics; no allocation when packing or unpacking;
//! a mapping of at most 64 bits, bit-packed little-endian (the first mapped
//! object in the least significant bits of byte 0), CiA 301 §7.2.2.2.
//!
//! What it does not do: send frames, run inhibit or event timers, or MPDOs.

use core::fmt;

use crate::frame::CanId;
use crate::ids::{Index, NodeId, SubIndex};
use crate::od::{DataType, Entry, ObjectDictionary, OdBuilder, OdError, Value, WriteValidator};
use crate::sdo::SdoAbort;
use crate::time::Timestamp;
use core::time::Duration;

/// At most 64 objects can be mapped into one PDO (one bit each).
pub const MAX_MAPPED: usize = 64;

/// Mapping sub-indices the declaration helpers create (sub 1..=8).
pub const DECLARED_MAPPING_ENTRIES: u8 = 8;

/// Receive or transmit PDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PdoKind {
    /// RPDO: consumed by the device, parameters at 0x1400/0x1600.
    Receive,
    /// TPDO: produced by the device, parameters at 0x1800/0x1A00.
    Transmit,
}

impl PdoKind {
    /// Communication parameter index of PDO `n` (1..=512).
    pub const fn comm_index(self, n: u16) -> Index {
        match self {
            PdoKind::Receive => Index(0x1400 + ((n.wrapping_sub(1)) & 0x1FF)),
            PdoKind::Transmit => Index(0x1800 + ((n.wrapping_sub(1)) & 0x1FF)),
        }
    }

    /// Mapping parameter index of PDO `n` (1..=512).
    pub const fn mapping_index(self, n: u16) -> Index {
        Index(self.comm_index(n).0 + 0x200)
    }

    /// The kind and number of the PDO whose communication or mapping
    /// parameter lives at `index`, and whether it is the mapping.
    pub fn of_parameter(index: Index) -> Option<(PdoKind, u16, bool)> {
        let i = index.0;
        let (kind, base, mapping) = match i {
            0x1400..=0x15FF => (PdoKind::Receive, 0x1400, false),
            0x1600..=0x17FF => (PdoKind::Receive, 0x1600, true),
            0x1800..=0x19FF => (PdoKind::Transmit, 0x1800, false),
            0x1A00..=0x1BFF => (PdoKind::Transmit, 0x1A00, true),
            _ => return None,
        };
        Some((kind, i - base + 1, mapping))
    }
}

/// Why a PDO parameter or mapping is unusable, or a PDO could not be packed
/// or unpacked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoError {
    /// A COB-ID value with an 11-bit frame format but bits 28..11 set.
    InvalidCobId(u32),
    /// A reserved transmission type (241..=251), or one not allowed for
    /// the PDO's direction.
    InvalidTransmissionType(u8),
    /// A mapped object that does not exist.
    NoObject(Index),
    /// A mapped sub-index that does not exist.
    NoSubIndex(Index, SubIndex),
    /// An object that may not be mapped (flag, access, type or bit length).
    NotMappable(MappingEntry),
    /// More than 64 bits, or more than 64 entries.
    LengthExceeded(u32),
    /// A received PDO whose length differs from its mapping's.
    LengthMismatch {
        /// Bytes the mapping needs.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
    /// The parameter objects themselves are missing or of the wrong type.
    Od(OdError),
}

impl fmt::Display for PdoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PdoError::InvalidCobId(c) => write!(f, "invalid PDO COB-ID 0x{c:08X}"),
            PdoError::InvalidTransmissionType(t) => write!(f, "invalid transmission type {t}"),
            PdoError::NoObject(i) => write!(f, "mapped object {i} does not exist"),
            PdoError::NoSubIndex(i, s) => write!(f, "mapped object {i} has no sub-index {s}"),
            PdoError::NotMappable(e) => write!(f, "0x{:08X} cannot be mapped", e.to_u32()),
            PdoError::LengthExceeded(b) => write!(f, "mapping of {b} bits exceeds 64"),
            PdoError::LengthMismatch { expected, got } => {
                write!(f, "PDO of {got} bytes, mapping needs {expected}")
            }
            PdoError::Od(e) => write!(f, "PDO parameter: {e}"),
        }
    }
}

impl std::error::Error for PdoError {}

impl From<OdError> for PdoError {
    fn from(e: OdError) -> PdoError {
        PdoError::Od(e)
    }
}

impl From<PdoError> for SdoAbort {
    fn from(e: PdoError) -> SdoAbort {
        match e {
            PdoError::InvalidCobId(_) | PdoError::InvalidTransmissionType(_) => {
                SdoAbort::InvalidValue
            }
            PdoError::NoObject(_) => SdoAbort::ObjectDoesNotExist,
            PdoError::NoSubIndex(..) => SdoAbort::SubIndexDoesNotExist,
            PdoError::NotMappable(_) => SdoAbort::NotMappable,
            PdoError::LengthExceeded(_) => SdoAbort::PdoLengthExceeded,
            PdoError::LengthMismatch { .. } => SdoAbort::DataTypeLengthMismatch,
            PdoError::Od(e) => e.into(),
        }
    }
}

/// The COB-ID entry (sub-index 1) of a PDO communication parameter,
/// CiA 301 §7.5.2.35 Table 71.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PdoCobId {
    /// Bit 31 clear: the PDO exists (is valid).
    pub valid: bool,
    /// Bit 30 clear: remote transmission requests are allowed.
    pub rtr_allowed: bool,
    /// Bits 28..0, with bit 29 selecting the 29-bit frame format.
    pub can_id: CanId,
}

const COB_INVALID: u32 = 1 << 31;
const COB_NO_RTR: u32 = 1 << 30;
const COB_EXTENDED: u32 = 1 << 29;

impl PdoCobId {
    /// A valid PDO on a standard `cob_id`, RTR not allowed (as CiA 301
    /// recommends for new designs).
    pub fn standard(cob_id: crate::CobId) -> PdoCobId {
        PdoCobId {
            valid: true,
            rtr_allowed: false,
            can_id: cob_id.into(),
        }
    }

    /// Parses the UNSIGNED32 value.
    pub fn from_u32(raw: u32) -> Result<PdoCobId, PdoError> {
        let can_id = if raw & COB_EXTENDED != 0 {
            CanId::Extended(raw & CanId::MAX_EXTENDED)
        } else if raw & 0x1FFF_F800 != 0 {
            return Err(PdoError::InvalidCobId(raw));
        } else {
            CanId::Standard((raw & 0x7FF) as u16)
        };
        Ok(PdoCobId {
            valid: raw & COB_INVALID == 0,
            rtr_allowed: raw & COB_NO_RTR == 0,
            can_id,
        })
    }

    /// The UNSIGNED32 value.
    pub fn to_u32(self) -> u32 {
        let mut raw = match self.can_id {
            CanId::Standard(id) => u32::from(id) & 0x7FF,
            CanId::Extended(id) => COB_EXTENDED | (id & CanId::MAX_EXTENDED),
        };
        if !self.valid {
            raw |= COB_INVALID;
        }
        if !self.rtr_allowed {
            raw |= COB_NO_RTR;
        }
        raw
    }
}

/// The transmission type (sub-index 2), CiA 301 §7.5.2.35 Table 72.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TransmissionType {
    /// 0: synchronous, acyclic (TPDO: on the SYNC after an application event).
    SyncAcyclic,
    /// 1..=240: synchronous, on every n-th SYNC.
    SyncCyclic(u8),
    /// 252: synchronous, on RTR only (TPDO).
    SyncRtr,
    /// 253: event-driven, on RTR only (TPDO).
    EventRtr,
    /// 254: event-driven, manufacturer-specific.
    EventManufacturer,
    /// 255: event-driven, device-profile-specific.
    EventProfile,
}

impl TransmissionType {
    /// Parses the UNSIGNED8 value; 241..=251 are reserved.
    pub fn from_u8(raw: u8) -> Result<TransmissionType, PdoError> {
        Ok(match raw {
            0 => TransmissionType::SyncAcyclic,
            1..=240 => TransmissionType::SyncCyclic(raw),
            252 => TransmissionType::SyncRtr,
            253 => TransmissionType::EventRtr,
            254 => TransmissionType::EventManufacturer,
            255 => TransmissionType::EventProfile,
            _ => return Err(PdoError::InvalidTransmissionType(raw)),
        })
    }

    /// The UNSIGNED8 value.
    pub fn to_u8(self) -> u8 {
        match self {
            TransmissionType::SyncAcyclic => 0,
            TransmissionType::SyncCyclic(n) => n,
            TransmissionType::SyncRtr => 252,
            TransmissionType::EventRtr => 253,
            TransmissionType::EventManufacturer => 254,
            TransmissionType::EventProfile => 255,
        }
    }

    /// True for the SYNC-driven types (0..=240, 252).
    pub fn is_synchronous(self) -> bool {
        matches!(
            self,
            TransmissionType::SyncAcyclic
                | TransmissionType::SyncCyclic(_)
                | TransmissionType::SyncRtr
        )
    }

    /// True when an RPDO may use this type (0..=240, 254, 255).
    pub fn valid_for_rpdo(self) -> bool {
        !matches!(self, TransmissionType::SyncRtr | TransmissionType::EventRtr)
    }
}

/// The communication parameter record of one PDO (0x1400+ or 0x1800+).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CommParams {
    /// Sub 1: COB-ID.
    pub cob_id: PdoCobId,
    /// Sub 2: transmission type.
    pub transmission: TransmissionType,
    /// Sub 3: inhibit time in multiples of 100 µs (TPDO).
    pub inhibit_time_100us: u16,
    /// Sub 5: event timer in ms (TPDO: period; RPDO: deadline monitoring); 0 = off.
    pub event_timer_ms: u16,
    /// Sub 6: SYNC start value (TPDO); 0 = SYNC counter not used.
    pub sync_start: u8,
}

impl CommParams {
    /// Valid PDO on `cob_id` with `transmission`, no timers.
    pub fn new(cob_id: PdoCobId, transmission: TransmissionType) -> CommParams {
        CommParams {
            cob_id,
            transmission,
            inhibit_time_100us: 0,
            event_timer_ms: 0,
            sync_start: 0,
        }
    }

    /// RPDO `n` (1..=4) of `node` on its pre-defined COB-ID.
    pub fn default_rpdo(n: usize, node: NodeId, transmission: TransmissionType) -> CommParams {
        CommParams::new(
            PdoCobId::standard(crate::CobId::rpdo(n, node)),
            transmission,
        )
    }

    /// TPDO `n` (1..=4) of `node` on its pre-defined COB-ID.
    pub fn default_tpdo(n: usize, node: NodeId, transmission: TransmissionType) -> CommParams {
        CommParams::new(
            PdoCobId::standard(crate::CobId::tpdo(n, node)),
            transmission,
        )
    }

    /// Reads the record at `kind.comm_index(n)` (absent optional entries read as 0).
    pub fn read(od: &ObjectDictionary, kind: PdoKind, n: u16) -> Result<CommParams, PdoError> {
        let i = kind.comm_index(n);
        let opt_u16 = |s| od.get_u16(i, SubIndex(s)).or_else(absent_as_zero);
        Ok(CommParams {
            cob_id: PdoCobId::from_u32(od.get_u32(i, SubIndex(1))?)?,
            transmission: TransmissionType::from_u8(od.get_u8(i, SubIndex(2))?)?,
            inhibit_time_100us: opt_u16(3)?,
            event_timer_ms: opt_u16(5)?,
            sync_start: od.get_u8(i, SubIndex(6)).or_else(absent_as_zero)?,
        })
    }
}

fn absent_as_zero<T: Default>(e: OdError) -> Result<T, OdError> {
    match e {
        OdError::NoSubIndex(..) => Ok(T::default()),
        other => Err(other),
    }
}

/// One mapping entry (0x1600+/0x1A00+ sub 1..): `index << 16 | sub << 8 | bits`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MappingEntry {
    /// The mapped object.
    pub index: Index,
    /// Its sub-index.
    pub sub: SubIndex,
    /// Its length in bits.
    pub bits: u8,
}

impl MappingEntry {
    /// Maps `index`/`sub` with `bits` bits.
    pub const fn new(index: u16, sub: u8, bits: u8) -> MappingEntry {
        MappingEntry {
            index: Index(index),
            sub: SubIndex(sub),
            bits,
        }
    }

    /// Parses the UNSIGNED32 value.
    pub const fn from_u32(raw: u32) -> MappingEntry {
        MappingEntry {
            index: Index((raw >> 16) as u16),
            sub: SubIndex((raw >> 8) as u8),
            bits: raw as u8,
        }
    }

    /// The UNSIGNED32 value.
    pub const fn to_u32(self) -> u32 {
        ((self.index.0 as u32) << 16) | ((self.sub.0 as u32) << 8) | self.bits as u32
    }

    /// True for a dummy entry: a data type index (0x0001..=0x001B) that
    /// reserves bits in an RPDO, CiA 301 §7.5.2.36.
    pub fn is_dummy(self) -> bool {
        (0x0001..=0x001B).contains(&self.index.0)
    }
}

/// A PDO mapping: up to 64 entries, held without allocation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PdoMapping {
    entries: [MappingEntry; MAX_MAPPED],
    len: u8,
}

impl PdoMapping {
    /// A mapping of `entries` (at most 64).
    pub fn new(entries: &[MappingEntry]) -> Result<PdoMapping, PdoError> {
        if entries.len() > MAX_MAPPED {
            return Err(PdoError::LengthExceeded(entries.len() as u32));
        }
        let mut m = PdoMapping {
            entries: [MappingEntry::new(0, 0, 0); MAX_MAPPED],
            len: entries.len() as u8,
        };
        m.entries[..entries.len()].copy_from_slice(entries);
        Ok(m)
    }

    /// Reads the active mapping (sub 1..=sub 0) of PDO `n`.
    pub fn read(od: &ObjectDictionary, kind: PdoKind, n: u16) -> Result<PdoMapping, PdoError> {
        let i = kind.mapping_index(n);
        PdoMapping::read_entries(od, i, od.get_u8(i, SubIndex(0))?)
    }

    /// Reads the first `count` entries (sub 1..=count) of the mapping
    /// object at `index`, whatever its sub 0 says.
    pub fn read_entries(
        od: &ObjectDictionary,
        index: Index,
        count: u8,
    ) -> Result<PdoMapping, PdoError> {
        let count = usize::from(count);
        if count > MAX_MAPPED {
            return Err(PdoError::LengthExceeded(count as u32));
        }
        let mut entries = [MappingEntry::new(0, 0, 0); MAX_MAPPED];
        for (k, e) in entries.iter_mut().enumerate().take(count) {
            *e = MappingEntry::from_u32(od.get_u32(index, SubIndex(k as u8 + 1))?);
        }
        PdoMapping::new(&entries[..count])
    }

    /// The entries.
    pub fn entries(&self) -> &[MappingEntry] {
        &self.entries[..usize::from(self.len)]
    }

    /// Sum of the entries' bit lengths.
    pub fn total_bits(&self) -> u32 {
        self.entries().iter().map(|e| u32::from(e.bits)).sum()
    }

    /// Bytes of the PDO (total bits rounded up).
    pub fn byte_len(&self) -> usize {
        self.total_bits().div_ceil(8) as usize
    }

    /// Checks the mapping against `od` (CiA 301 §7.5.2.36): every object
    /// exists, is PDO-mappable, readable (TPDO) or writable (RPDO), its bit
    /// length matches its type, dummies only in RPDOs, total ≤ 64 bits.
    pub fn validate(&self, od: &ObjectDictionary, kind: PdoKind) -> Result<(), PdoError> {
        for &e in self.entries() {
            validate_entry(od, kind, e)?;
        }
        let bits = self.total_bits();
        if bits > 64 {
            return Err(PdoError::LengthExceeded(bits));
        }
        Ok(())
    }

    /// Packs the mapped values of `od` into `out`; returns the PDO length.
    /// Dummy entries are sent as zero bits.
    pub fn pack(&self, od: &ObjectDictionary, out: &mut [u8; 8]) -> Result<usize, PdoError> {
        let bits = self.total_bits();
        if bits > 64 {
            return Err(PdoError::LengthExceeded(bits));
        }
        let mut acc: u64 = 0;
        let mut offset = 0u32;
        for &e in self.entries() {
            if !e.is_dummy() {
                let raw = od
                    .value(e.index, e.sub)?
                    .to_raw_bits()
                    .ok_or(PdoError::NotMappable(e))?;
                acc |= (raw & mask(e.bits)) << offset;
            }
            offset += u32::from(e.bits);
        }
        *out = acc.to_le_bytes();
        Ok(self.byte_len())
    }

    /// Unpacks a received PDO into `od`. The length must equal the
    /// mapping's; nothing is written unless every entry can be.
    pub fn unpack(&self, od: &mut ObjectDictionary, data: &[u8]) -> Result<(), PdoError> {
        let expected = self.byte_len();
        if data.len() != expected || expected > 8 {
            return Err(PdoError::LengthMismatch {
                expected,
                got: data.len(),
            });
        }
        for &e in self.entries().iter().filter(|e| !e.is_dummy()) {
            if od.entry(e.index, e.sub)?.data_type().is_variable() {
                return Err(PdoError::NotMappable(e));
            }
        }
        let mut raw = [0u8; 8];
        raw[..data.len()].copy_from_slice(data);
        let acc = u64::from_le_bytes(raw);
        let mut offset = 0u32;
        for &e in self.entries() {
            if !e.is_dummy() {
                let bits = (acc.checked_shr(offset).unwrap_or(0)) & mask(e.bits);
                let ty = od.entry(e.index, e.sub)?.data_type();
                let v = Value::from_raw_bits(ty, bits).ok_or(PdoError::NotMappable(e))?;
                od.set(e.index, e.sub, v)?;
            }
            offset += u32::from(e.bits);
        }
        Ok(())
    }
}

/// Declares RPDO `n`: 0x1400+n−1 (subs 1, 2, 3, 5) and 0x1600+n−1 (sub 0 =
/// number of entries, subs 1..=8) with `mapping` as default.
pub fn declare_rpdo(b: OdBuilder, n: u16, comm: CommParams, mapping: &[MappingEntry]) -> OdBuilder {
    let kind = PdoKind::Receive;
    let c = kind.comm_index(n).0;
    b.record(
        c,
        &format!("RPDO{n} communication parameter"),
        [
            (0, "Highest sub-index supported", Entry::u8(5).constant()),
            (1, "COB-ID used by RPDO", Entry::u32(comm.cob_id.to_u32())),
            (2, "Transmission type", Entry::u8(comm.transmission.to_u8())),
            (3, "Inhibit time", Entry::u16(comm.inhibit_time_100us)),
            (5, "Event timer", Entry::u16(comm.event_timer_ms)),
        ],
    )
    .with(|b| declare_mapping(b, kind, n, "RPDO", mapping))
}

/// Declares TPDO `n`: 0x1800+n−1 (subs 1, 2, 3, 5, 6) and 0x1A00+n−1 with
/// `mapping` as default.
pub fn declare_tpdo(b: OdBuilder, n: u16, comm: CommParams, mapping: &[MappingEntry]) -> OdBuilder {
    let kind = PdoKind::Transmit;
    let c = kind.comm_index(n).0;
    b.record(
        c,
        &format!("TPDO{n} communication parameter"),
        [
            (0, "Highest sub-index supported", Entry::u8(6).constant()),
            (1, "COB-ID used by TPDO", Entry::u32(comm.cob_id.to_u32())),
            (2, "Transmission type", Entry::u8(comm.transmission.to_u8())),
            (3, "Inhibit time", Entry::u16(comm.inhibit_time_100us)),
            (5, "Event timer", Entry::u16(comm.event_timer_ms)),
            (6, "SYNC start value", Entry::u8(comm.sync_start)),
        ],
    )
    .with(|b| declare_mapping(b, kind, n, "TPDO", mapping))
}

fn declare_mapping(
    b: OdBuilder,
    kind: PdoKind,
    n: u16,
    what: &str,
    mapping: &[MappingEntry],
) -> OdBuilder {
    let count = mapping.len().min(usize::from(DECLARED_MAPPING_ENTRIES)) as u8;
    let names: Vec<String> = (1..=DECLARED_MAPPING_ENTRIES)
        .map(|k| format!("Application object {k}"))
        .collect();
    let mut subs = vec![(
        0u8,
        "Number of mapped application objects in PDO",
        Entry::u8(count).range(0u8, DECLARED_MAPPING_ENTRIES),
    )];
    for (k, name) in (1..=DECLARED_MAPPING_ENTRIES).zip(&names) {
        let raw = mapping.get(usize::from(k - 1)).map_or(0, |m| m.to_u32());
        subs.push((k, name.as_str(), Entry::u32(raw)));
    }
    b.record(
        kind.mapping_index(n).0,
        &format!("{what}{n} mapping parameter"),
        subs,
    )
}

/// The [`WriteValidator`] that enforces the PDO parameter rules of CiA 301
/// §7.5.2.35/36 on SDO writes:
///
/// - a mapping entry (sub ≥ 1) may only be written while the PDO is not
///   valid (COB-ID bit 31 set) and its sub 0 is 0, else 0x08000022; the
///   new entry must name an existing, mappable object of matching length
///   (0x06020000, 0x06090011, 0x06040041), or be 0;
/// - mapping sub 0 may only be written while the PDO is not valid
///   (0x08000022); a non-zero count is validated (0x06040041, 0x06040042);
/// - the COB-ID must be well-formed (0x06090030); while the PDO is valid its
///   identifier may not change (0x06090030); making it valid validates the
///   mapping;
/// - the transmission type must not be reserved, nor RTR-only for an RPDO
///   (0x06090030);
/// - the inhibit time and SYNC start value may only change while the PDO is
///   not valid (0x08000022).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PdoValidator;

impl WriteValidator for PdoValidator {
    fn validate(
        &mut self,
        od: &ObjectDictionary,
        index: Index,
        sub: SubIndex,
        value: &Value,
    ) -> Result<(), SdoAbort> {
        let Some((kind, n, is_mapping)) = PdoKind::of_parameter(index) else {
            return Ok(());
        };
        let comm = kind.comm_index(n);
        let cob_raw = od.get_u32(comm, SubIndex(1)).ok();
        let pdo_valid = cob_raw.is_some_and(|c| c & COB_INVALID == 0);
        let new_u32 = match *value {
            Value::U32(v) => Some(v),
            _ => None,
        };
        let new_u8 = match *value {
            Value::U8(v) => Some(v),
            _ => None,
        };
        if is_mapping {
            if pdo_valid {
                return Err(SdoAbort::DeviceState);
            }
            if sub.0 == 0 {
                let count = new_u8.unwrap_or(0);
                if count > 0 {
                    PdoMapping::read_entries(od, index, count)?.validate(od, kind)?;
                }
                return Ok(());
            }
            if od.get_u8(index, SubIndex(0)).unwrap_or(0) != 0 {
                return Err(SdoAbort::DeviceState);
            }
            return match new_u32 {
                Some(0) | None => Ok(()),
                Some(raw) => Ok(validate_entry(od, kind, MappingEntry::from_u32(raw))?),
            };
        }
        match sub.0 {
            1 => {
                let new = PdoCobId::from_u32(new_u32.unwrap_or(0))?;
                if let Some(old) = cob_raw.and_then(|c| PdoCobId::from_u32(c).ok())
                    && old.valid
                    && new.valid
                    && (old.can_id != new.can_id || old.rtr_allowed != new.rtr_allowed)
                {
                    return Err(SdoAbort::InvalidValue);
                }
                if new.valid && !pdo_valid {
                    PdoMapping::read(od, kind, n)?.validate(od, kind)?;
                }
                Ok(())
            }
            2 => {
                let t = TransmissionType::from_u8(new_u8.unwrap_or(0xF1))?;
                if kind == PdoKind::Receive && !t.valid_for_rpdo() {
                    return Err(SdoAbort::InvalidValue);
                }
                Ok(())
            }
            3 | 6 if pdo_valid => Err(SdoAbort::DeviceState),
            _ => Ok(()),
        }
    }
}

/// Decides on which SYNC a synchronous TPDO is sent (CiA 301 §7.2.2.2,
/// §7.5.2.35 sub-index 6): a pure state machine fed with every SYNC.
///
/// Type n (1..=240): sent on the n-th SYNC after [`SyncTpdoSchedule::reset`]
/// and every n-th thereafter; with a SYNC start value s ≠ 0 and SYNC
/// messages that carry a counter, the first is sent on the SYNC whose
/// counter equals s, then every n-th. Type 0: sent on the next SYNC after
/// [`SyncTpdoSchedule::trigger`]. Other types: never on SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncTpdoSchedule {
    transmission: TransmissionType,
    sync_start: u8,
    count: u8,
    started: bool,
    event: bool,
}

impl SyncTpdoSchedule {
    /// A schedule for `transmission` with SYNC start value `sync_start`.
    pub fn new(transmission: TransmissionType, sync_start: u8) -> SyncTpdoSchedule {
        SyncTpdoSchedule {
            transmission,
            sync_start,
            count: 0,
            started: false,
            event: false,
        }
    }

    /// From a PDO's communication parameters.
    pub fn from_params(p: &CommParams) -> SyncTpdoSchedule {
        SyncTpdoSchedule::new(p.transmission, p.sync_start)
    }

    /// Starts counting afresh (on entering NMT operational).
    pub fn reset(&mut self) {
        self.count = 0;
        self.started = false;
        self.event = false;
    }

    /// Marks an application event for an acyclic synchronous TPDO (type 0).
    pub fn trigger(&mut self) {
        self.event = true;
    }

    /// Handles one SYNC (with its counter, if it has one); true when the
    /// TPDO is to be sent now.
    pub fn on_sync(&mut self, counter: Option<u8>) -> bool {
        match self.transmission {
            TransmissionType::SyncAcyclic => core::mem::take(&mut self.event),
            TransmissionType::SyncCyclic(n) => {
                if !self.started && self.sync_start != 0 && counter.is_some() {
                    if counter == Some(self.sync_start) {
                        self.started = true;
                        self.count = 0;
                        return true;
                    }
                    return false;
                }
                self.count = self.count.saturating_add(1);
                if self.count >= n.max(1) {
                    self.count = 0;
                    true
                } else {
                    false
                }
            }
            _ => false,
        }
    }
}

/// Decides when an event-driven TPDO (transmission type 254/255, CiA 301
/// §7.2.2.2, §7.5.2.35 sub-indices 3 and 5) is sent: on a change of its
/// mapped bytes, but not sooner than the inhibit time after the last one,
/// and at the latest one event-timer period after it. A pure state machine:
/// the producer offers the PDO's current bytes with [`EventTpdoSchedule::offer`]
/// whenever it has evaluated them (its application cycle, an asynchronous
/// change) and asks [`EventTpdoSchedule::poll_timeout`] when an inhibited or
/// timer-driven PDO comes due.
///
/// The first offer after [`EventTpdoSchedule::reset`] (entering NMT
/// operational) is sent: the consumer has no value yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventTpdoSchedule {
    inhibit: Duration,
    event_timer: Option<Duration>,
    last_sent: Option<(Timestamp, [u8; 8], u8)>,
    /// Bytes that changed while the inhibit time ran.
    pending: bool,
}

impl EventTpdoSchedule {
    /// A schedule with the inhibit time (sub 3, 100 µs units) and the
    /// event timer (sub 5, ms; 0 = off).
    pub fn new(inhibit_time_100us: u16, event_timer_ms: u16) -> EventTpdoSchedule {
        EventTpdoSchedule {
            inhibit: Duration::from_micros(100 * u64::from(inhibit_time_100us)),
            event_timer: (event_timer_ms > 0)
                .then(|| Duration::from_millis(u64::from(event_timer_ms))),
            last_sent: None,
            pending: false,
        }
    }

    /// From a PDO's communication parameters.
    pub fn from_params(p: &CommParams) -> EventTpdoSchedule {
        EventTpdoSchedule::new(p.inhibit_time_100us, p.event_timer_ms)
    }

    /// Forgets what was sent: the next offer is sent.
    pub fn reset(&mut self) {
        self.last_sent = None;
        self.pending = false;
    }

    /// The PDO's current bytes at `now`; true when they are to be sent now
    /// (the caller sends exactly these bytes). Bytes longer than 8 are
    /// never sent.
    pub fn offer(&mut self, now: Timestamp, data: &[u8]) -> bool {
        let len = match u8::try_from(data.len()) {
            Ok(n) if n <= 8 => n,
            _ => return false,
        };
        let send = match self.last_sent {
            None => true,
            Some((at, ref bytes, n)) => {
                let changed = &bytes[..usize::from(n)] != data;
                let inhibited = now < at + self.inhibit;
                let timer_due = self.event_timer.is_some_and(|t| now >= at + t);
                if changed && inhibited {
                    self.pending = true;
                }
                (changed || self.pending || timer_due) && !inhibited
            }
        };
        if send {
            let mut bytes = [0u8; 8];
            bytes[..data.len()].copy_from_slice(data);
            self.last_sent = Some((now, bytes, len));
            self.pending = false;
        }
        send
    }

    /// When the producer should offer the bytes again: the end of the
    /// inhibit time of a pending change, or the event timer's expiry.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        let (at, _, _) = self.last_sent?;
        let inhibit_end = self.pending.then(|| at + self.inhibit);
        let timer = self.event_timer.map(|t| at + t.max(self.inhibit));
        inhibit_end.into_iter().chain(timer).min()
    }
}

fn mask(bits: u8) -> u64 {
    if bits >= 64 {
        u64::MAX
    } else {
        (1u64 << bits) - 1
    }
}

fn validate_entry(od: &ObjectDictionary, kind: PdoKind, e: MappingEntry) -> Result<(), PdoError> {
    if e.is_dummy() {
        let ty_bits = DataType::from_index(e.index.0)
            .and_then(DataType::size)
            .map(|s| s * 8);
        return match (kind, ty_bits) {
            (PdoKind::Receive, Some(b)) if b == usize::from(e.bits) => Ok(()),
            (PdoKind::Receive, Some(8)) if e.index.0 == 0x0001 && e.bits == 1 => Ok(()),
            _ => Err(PdoError::NotMappable(e)),
        };
    }
    let obj = od.object(e.index).ok_or(PdoError::NoObject(e.index))?;
    let entry = obj
        .entry(e.sub)
        .ok_or(PdoError::NoSubIndex(e.index, e.sub))?;
    let access_ok = match kind {
        PdoKind::Transmit => entry.access_rights().readable(),
        PdoKind::Receive => entry.access_rights().writable(),
    };
    let ty = entry.data_type();
    let bits_ok = match ty.size() {
        Some(s) => usize::from(e.bits) == s * 8 || (ty == DataType::Boolean && e.bits == 1),
        None => false,
    };
    if !entry.pdo_mappable() || !access_ok || !bits_ok {
        return Err(PdoError::NotMappable(e));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn at_ms(ms: u64) -> Timestamp {
        Timestamp::ZERO + Duration::from_millis(ms)
    }

    #[test]
    fn event_tpdo_sends_changes_no_sooner_than_the_inhibit_time() {
        // inhibit 10 ms (100 × 100 µs), event timer 100 ms
        let mut s = EventTpdoSchedule::new(100, 100);
        assert!(
            s.offer(at_ms(0), &[1]),
            "the first offer after reset is sent"
        );
        assert!(!s.offer(at_ms(2), &[1]), "unchanged");
        assert_eq!(s.poll_timeout(), Some(at_ms(100)), "the event timer");
        assert!(!s.offer(at_ms(4), &[2]), "changed, but inhibited");
        assert_eq!(
            s.poll_timeout(),
            Some(at_ms(10)),
            "pending until the inhibit ends"
        );
        assert!(
            !s.offer(at_ms(8), &[1]),
            "back to the sent value, still pending"
        );
        assert!(
            s.offer(at_ms(10), &[1]),
            "a change inside the inhibit time is not lost"
        );
        assert!(!s.offer(at_ms(12), &[1]));
        assert!(
            s.offer(at_ms(20), &[3]),
            "a change after the inhibit: at once"
        );
        assert!(!s.offer(at_ms(119), &[3]));
        assert!(
            s.offer(at_ms(120), &[3]),
            "the event timer refreshes an unchanged value"
        );
        assert!(
            !s.offer(at_ms(121), &[3; 9]),
            "more than 8 bytes is never a PDO"
        );
        s.reset();
        assert!(
            s.offer(at_ms(121), &[3]),
            "after reset the value is sent again"
        );
    }

    #[test]
    fn event_tpdo_without_timer_or_inhibit() {
        let mut s = EventTpdoSchedule::new(0, 0);
        assert!(s.offer(at_ms(0), &[1, 2]));
        assert_eq!(s.poll_timeout(), None, "nothing to come without a change");
        assert!(!s.offer(at_ms(50), &[1, 2]));
        assert!(s.offer(at_ms(50), &[1, 3]), "no inhibit: every change");
    }

    proptest! {
        #[test]
        fn event_tpdo_spacing_is_at_least_the_inhibit_time(
            inhibit in 1u16..200,
            steps in proptest::collection::vec((0u64..3_000, any::<u8>()), 1..200),
        ) {
            let mut s = EventTpdoSchedule::new(inhibit, 0);
            let mut now = Timestamp::ZERO;
            let mut last: Option<Timestamp> = None;
            for (dt_us, byte) in steps {
                now += Duration::from_micros(dt_us);
                if s.offer(now, &[byte]) {
                    if let Some(l) = last {
                        prop_assert!(now - l >= Duration::from_micros(100 * u64::from(inhibit)));
                    }
                    last = Some(now);
                }
            }
        }
    }

    fn node() -> NodeId {
        NodeId::new(1).unwrap()
    }

    const SYNC1: TransmissionType = TransmissionType::SyncCyclic(1);

    fn drive_od() -> ObjectDictionary {
        let n = node();
        ObjectDictionary::builder()
            .var(0x6040, "Controlword", Entry::u16(0).mappable())
            .var(0x6041, "Statusword", Entry::u16(0).ro().mappable())
            .var(
                0x6064,
                "Position actual value",
                Entry::i32(0).ro().mappable(),
            )
            .var(
                0x606C,
                "Velocity actual value",
                Entry::i32(0).ro().mappable(),
            )
            .var(0x6071, "Target torque", Entry::i16(0).mappable())
            .var(0x60FD, "Digital inputs", Entry::u32(0).ro().mappable())
            .var(0x2000, "Flag", Entry::boolean(false).mappable())
            .var(0x1008, "Name", Entry::string("x").constant())
            .var(0x6502, "Supported drive modes", Entry::u32(0).ro())
            .with(|b| {
                declare_rpdo(
                    b,
                    1,
                    CommParams::default_rpdo(1, n, SYNC1),
                    &[
                        MappingEntry::new(0x6040, 0, 16),
                        MappingEntry::new(0x6071, 0, 16),
                    ],
                )
            })
            .with(|b| declare_rpdo(b, 2, CommParams::default_rpdo(2, n, SYNC1), &[]))
            .with(|b| {
                declare_tpdo(
                    b,
                    1,
                    CommParams::default_tpdo(1, n, SYNC1),
                    &[
                        MappingEntry::new(0x6064, 0, 32),
                        MappingEntry::new(0x606C, 0, 32),
                    ],
                )
            })
            .with(|b| {
                declare_tpdo(
                    b,
                    2,
                    CommParams::default_tpdo(2, n, SYNC1),
                    &[
                        MappingEntry::new(0x6041, 0, 16),
                        MappingEntry::new(0x60FD, 0, 32),
                    ],
                )
            })
            .build()
            .unwrap()
    }

    #[test]
    fn cob_id_fixtures() {
        // 0x40000181: bit 31 clear (valid), bit 30 set (no RTR), 11-bit id 0x181.
        let c = PdoCobId::from_u32(0x4000_0181).unwrap();
        assert!(c.valid && !c.rtr_allowed);
        assert_eq!(c.can_id, CanId::Standard(0x181));
        // 0xC0000181: the same PDO disabled.
        assert!(!PdoCobId::from_u32(0xC000_0181).unwrap().valid);
        // 0x20012345: bit 29 set, 29-bit id 0x0012345, RTR allowed.
        let x = PdoCobId::from_u32(0x2001_2345).unwrap();
        assert_eq!(x.can_id, CanId::Extended(0x0001_2345));
        assert!(x.rtr_allowed);
        assert_eq!(x.to_u32(), 0x2001_2345);
        // 11-bit format with bit 11 set is malformed.
        assert_eq!(
            PdoCobId::from_u32(0x0000_0981),
            Err(PdoError::InvalidCobId(0x981))
        );
        assert_eq!(
            PdoCobId::standard(crate::CobId::tpdo(1, node())).to_u32(),
            0x4000_0181
        );
    }

    #[test]
    fn transmission_types() {
        assert_eq!(
            TransmissionType::from_u8(0),
            Ok(TransmissionType::SyncAcyclic)
        );
        assert_eq!(
            TransmissionType::from_u8(240),
            Ok(TransmissionType::SyncCyclic(240))
        );
        assert_eq!(
            TransmissionType::from_u8(241),
            Err(PdoError::InvalidTransmissionType(241))
        );
        assert_eq!(
            TransmissionType::from_u8(251),
            Err(PdoError::InvalidTransmissionType(251))
        );
        assert_eq!(
            TransmissionType::from_u8(0xFE),
            Ok(TransmissionType::EventManufacturer)
        );
        assert_eq!(
            TransmissionType::from_u8(0xFF),
            Ok(TransmissionType::EventProfile)
        );
        assert!(!TransmissionType::EventProfile.is_synchronous());
        assert!(!TransmissionType::SyncRtr.valid_for_rpdo());
    }

    #[test]
    fn mapping_entry_fixture() {
        // 0x60640020: index 0x6064, sub 0x00, 0x20 = 32 bits.
        let e = MappingEntry::from_u32(0x6064_0020);
        assert_eq!(e, MappingEntry::new(0x6064, 0, 32));
        assert_eq!(e.to_u32(), 0x6064_0020);
        assert!(MappingEntry::new(0x0005, 0, 8).is_dummy());
    }

    #[test]
    fn helper_declares_parameter_objects() {
        let od = drive_od();
        let c = CommParams::read(&od, PdoKind::Transmit, 1).unwrap();
        assert_eq!(c.cob_id.to_u32(), 0x4000_0181);
        assert_eq!(c.transmission, SYNC1);
        assert_eq!(od.get_u8(Index(0x1800), SubIndex(0)), Ok(6));
        assert_eq!(od.get_u8(Index(0x1400), SubIndex(0)), Ok(5));
        assert_eq!(od.get_u32(Index(0x1401), SubIndex(1)), Ok(0x4000_0301));
        assert_eq!(od.get_u8(Index(0x1A00), SubIndex(0)), Ok(2));
        assert_eq!(od.get_u32(Index(0x1A00), SubIndex(1)), Ok(0x6064_0020));
        assert_eq!(od.get_u32(Index(0x1A00), SubIndex(8)), Ok(0));
        let m = PdoMapping::read(&od, PdoKind::Transmit, 2).unwrap();
        assert_eq!(m.entries().len(), 2);
        assert_eq!(m.total_bits(), 48);
        m.validate(&od, PdoKind::Transmit).unwrap();
        PdoMapping::read(&od, PdoKind::Receive, 1)
            .unwrap()
            .validate(&od, PdoKind::Receive)
            .unwrap();
        assert_eq!(
            PdoKind::of_parameter(Index(0x1A01)),
            Some((PdoKind::Transmit, 2, true))
        );
    }

    #[test]
    fn mapping_validation() {
        let od = drive_od();
        let check =
            |entries: &[MappingEntry], kind| PdoMapping::new(entries).unwrap().validate(&od, kind);
        assert_eq!(
            check(&[MappingEntry::new(0x7000, 0, 8)], PdoKind::Transmit),
            Err(PdoError::NoObject(Index(0x7000)))
        );
        assert_eq!(
            check(&[MappingEntry::new(0x6040, 1, 16)], PdoKind::Transmit),
            Err(PdoError::NoSubIndex(Index(0x6040), SubIndex(1)))
        );
        // Not mappable, wrong length, read-only in an RPDO, a string.
        for e in [
            MappingEntry::new(0x6502, 0, 32),
            MappingEntry::new(0x6040, 0, 8),
            MappingEntry::new(0x6041, 0, 16),
            MappingEntry::new(0x1008, 0, 8),
        ] {
            assert_eq!(check(&[e], PdoKind::Receive), Err(PdoError::NotMappable(e)));
        }
        let too_long = [MappingEntry::new(0x6064, 0, 32); 3];
        assert_eq!(
            check(&too_long, PdoKind::Transmit),
            Err(PdoError::LengthExceeded(96))
        );
        assert_eq!(
            SdoAbort::from(PdoError::LengthExceeded(96)).code(),
            0x0604_0042
        );
        // Dummies are for RPDOs only.
        let dummy = MappingEntry::new(0x0006, 0, 16);
        assert_eq!(check(&[dummy], PdoKind::Receive), Ok(()));
        assert_eq!(
            check(&[dummy], PdoKind::Transmit),
            Err(PdoError::NotMappable(dummy))
        );
        assert!(PdoMapping::new(&[dummy; 65]).is_err());
    }

    #[test]
    fn pack_and_unpack_fixture() {
        let mut od = drive_od();
        od.set_i32(Index(0x6064), SubIndex(0), -2).unwrap();
        od.set_i32(Index(0x606C), SubIndex(0), 0x0102_0304).unwrap();
        let m = PdoMapping::read(&od, PdoKind::Transmit, 1).unwrap();
        let mut out = [0u8; 8];
        assert_eq!(m.pack(&od, &mut out), Ok(8));
        assert_eq!(
            out,
            [
                0xFE, 0xFF, 0xFF, 0xFF, // 0x6064 = -2, INTEGER32 LE
                0x04, 0x03, 0x02, 0x01, // 0x606C = 0x01020304
            ]
        );
        let r = PdoMapping::read(&od, PdoKind::Receive, 1).unwrap();
        let rpdo = [
            0x0F, 0x00, // 0x6040 controlword = 0x000F (enable operation)
            0x18, 0xFC, // 0x6071 target torque = -1000
        ];
        r.unpack(&mut od, &rpdo).unwrap();
        assert_eq!(od.get_u16(Index(0x6040), SubIndex(0)), Ok(0x000F));
        assert_eq!(od.get_i16(Index(0x6071), SubIndex(0)), Ok(-1000));
        assert_eq!(
            r.unpack(&mut od, &rpdo[..3]),
            Err(PdoError::LengthMismatch {
                expected: 4,
                got: 3
            })
        );
        assert_eq!(
            r.unpack(&mut od, &[0; 5]),
            Err(PdoError::LengthMismatch {
                expected: 4,
                got: 5
            })
        );
    }

    #[test]
    fn bit_packing_with_boolean_and_dummy() {
        let mut od = drive_od();
        let m = PdoMapping::new(&[
            MappingEntry::new(0x2000, 0, 1),  // bit 0
            MappingEntry::new(0x0001, 0, 1),  // bit 1: dummy
            MappingEntry::new(0x6040, 0, 16), // bits 2..17
        ])
        .unwrap();
        m.validate(&od, PdoKind::Receive).unwrap();
        // 0b0000_0101: flag = 1, dummy = 0, controlword bit 0 = 1; byte 1..2 rest of controlword.
        m.unpack(&mut od, &[0x05, 0x00, 0x00]).unwrap();
        assert_eq!(od.get_bool(Index(0x2000), SubIndex(0)), Ok(true));
        assert_eq!(od.get_u16(Index(0x6040), SubIndex(0)), Ok(1));
        let mut out = [0u8; 8];
        assert_eq!(m.pack(&od, &mut out), Ok(3));
        assert_eq!(&out[..3], [0x05, 0x00, 0x00]);
    }

    fn sdo_write(od: &mut ObjectDictionary, i: u16, s: u8, bytes: &[u8]) -> Result<(), SdoAbort> {
        od.sdo_write(Index(i), SubIndex(s), bytes, &mut PdoValidator)
            .map(|_| ())
    }

    #[test]
    fn mapping_procedure_is_enforced() {
        let mut od = drive_od();
        // PDO valid: mapping cannot change.
        assert_eq!(
            sdo_write(&mut od, 0x1A00, 0, &[0]),
            Err(SdoAbort::DeviceState)
        );
        assert_eq!(
            sdo_write(&mut od, 0x1A00, 1, &0x6041_0010u32.to_le_bytes()),
            Err(SdoAbort::DeviceState)
        );
        // 1. disable the PDO (bit 31).
        sdo_write(&mut od, 0x1800, 1, &0xC000_0181u32.to_le_bytes()).unwrap();
        // Entries still locked while sub 0 != 0.
        assert_eq!(
            sdo_write(&mut od, 0x1A00, 1, &0x6041_0010u32.to_le_bytes()),
            Err(SdoAbort::DeviceState)
        );
        // 2. sub 0 = 0.
        sdo_write(&mut od, 0x1A00, 0, &[0]).unwrap();
        // 3. entries: refused when not mappable, accepted otherwise.
        assert_eq!(
            sdo_write(&mut od, 0x1A00, 1, &0x6502_0020u32.to_le_bytes()),
            Err(SdoAbort::NotMappable)
        );
        assert_eq!(
            sdo_write(&mut od, 0x1A00, 1, &0x7000_0020u32.to_le_bytes()),
            Err(SdoAbort::ObjectDoesNotExist)
        );
        sdo_write(&mut od, 0x1A00, 1, &0x6041_0010u32.to_le_bytes()).unwrap();
        sdo_write(&mut od, 0x1A00, 2, &0x6064_0020u32.to_le_bytes()).unwrap();
        sdo_write(&mut od, 0x1A00, 3, &0x606C_0020u32.to_le_bytes()).unwrap();
        // 4. sub 0 = 3 exceeds 64 bits; 2 is fine.
        assert_eq!(
            sdo_write(&mut od, 0x1A00, 0, &[3]),
            Err(SdoAbort::PdoLengthExceeded)
        );
        sdo_write(&mut od, 0x1A00, 0, &[2]).unwrap();
        // 5. enable again; the identifier cannot change while valid.
        sdo_write(&mut od, 0x1800, 1, &0x4000_0181u32.to_le_bytes()).unwrap();
        assert_eq!(
            sdo_write(&mut od, 0x1800, 1, &0x4000_0191u32.to_le_bytes()),
            Err(SdoAbort::InvalidValue)
        );
        assert_eq!(
            sdo_write(&mut od, 0x1800, 3, &[10, 0]),
            Err(SdoAbort::DeviceState)
        );
        assert_eq!(
            sdo_write(&mut od, 0x1800, 2, &[241]),
            Err(SdoAbort::InvalidValue)
        );
        assert_eq!(
            sdo_write(&mut od, 0x1400, 2, &[252]),
            Err(SdoAbort::InvalidValue)
        );
        sdo_write(&mut od, 0x1800, 2, &[2]).unwrap();
        assert_eq!(
            PdoMapping::read(&od, PdoKind::Transmit, 1)
                .unwrap()
                .total_bits(),
            48
        );
    }

    #[test]
    fn sync_schedule() {
        let mut every = SyncTpdoSchedule::new(TransmissionType::SyncCyclic(1), 0);
        assert!((0..5).all(|_| every.on_sync(None)));
        let mut third = SyncTpdoSchedule::new(TransmissionType::SyncCyclic(3), 0);
        let sent: Vec<bool> = (0..7).map(|_| third.on_sync(None)).collect();
        assert_eq!(sent, [false, false, true, false, false, true, false]);
        // Start value 4: wait for counter 4, then every 2nd.
        let mut start = SyncTpdoSchedule::new(TransmissionType::SyncCyclic(2), 4);
        let sent: Vec<bool> = (1..=8).map(|c| start.on_sync(Some(c))).collect();
        assert_eq!(sent, [false, false, false, true, false, true, false, true]);
        start.reset();
        assert!(!start.on_sync(Some(1)));
        let mut acyclic = SyncTpdoSchedule::new(TransmissionType::SyncAcyclic, 0);
        assert!(!acyclic.on_sync(None));
        acyclic.trigger();
        assert!(acyclic.on_sync(None));
        assert!(!acyclic.on_sync(None));
        let mut event = SyncTpdoSchedule::new(TransmissionType::EventProfile, 0);
        assert!(!event.on_sync(Some(1)));
    }

    proptest! {
        #[test]
        fn cob_id_round_trips(valid: bool, rtr: bool, ext: bool, id in 0u32..=0x1FFF_FFFF) {
            let can_id = if ext { CanId::Extended(id) } else { CanId::Standard((id & 0x7FF) as u16) };
            let c = PdoCobId { valid, rtr_allowed: rtr, can_id };
            prop_assert_eq!(PdoCobId::from_u32(c.to_u32()), Ok(c));
        }

        #[test]
        fn cob_id_parse_emit_is_identity_when_parsable(raw: u32) {
            if let Ok(c) = PdoCobId::from_u32(raw) {
                prop_assert_eq!(c.to_u32(), raw);
            }
        }

        #[test]
        fn transmission_type_round_trips(raw: u8) {
            match TransmissionType::from_u8(raw) {
                Ok(t) => prop_assert_eq!(t.to_u8(), raw),
                Err(_) => prop_assert!((241..=251).contains(&raw)),
            }
        }

        #[test]
        fn mapping_entry_round_trips(raw: u32) {
            prop_assert_eq!(MappingEntry::from_u32(raw).to_u32(), raw);
        }

        #[test]
        fn pack_unpack_round_trips(cw: u16, torque: i16) {
            let mut od = drive_od();
            od.set_u16(Index(0x6040), SubIndex(0), cw).unwrap();
            od.set_i16(Index(0x6071), SubIndex(0), torque).unwrap();
            let m = PdoMapping::read(&od, PdoKind::Receive, 1).unwrap();
            let mut out = [0u8; 8];
            let n = m.pack(&od, &mut out).unwrap();
            let mut other = drive_od();
            m.unpack(&mut other, &out[..n]).unwrap();
            prop_assert_eq!(other.get_u16(Index(0x6040), SubIndex(0)), Ok(cw));
            prop_assert_eq!(other.get_i16(Index(0x6071), SubIndex(0)), Ok(torque));
        }

        #[test]
        fn unpack_never_panics(data in proptest::collection::vec(any::<u8>(), 0..=9)) {
            let mut od = drive_od();
            let m = PdoMapping::read(&od, PdoKind::Receive, 1).unwrap();
            let _ = m.unpack(&mut od, &data);
        }
    }
}
