//! The object dictionary (OD) model of a CANopen device, CiA 301 §7.4.
//!
//! What it is for: a device declares its dictionary once with
//! [`ObjectDictionary::builder`]; the application reads and writes its own
//! values with the typed accessors ([`ObjectDictionary::get_u16`],
//! [`ObjectDictionary::set`], …), which check existence and type but not
//! access rights; the SDO server goes through [`ObjectDictionary::sdo_read`]
//! and [`ObjectDictionary::sdo_write`], which check existence, access rights,
//! length, value range and a device-supplied [`WriteValidator`], and answer
//! with the CiA 301 abort code (§7.2.4.3.17) when they refuse. The EDS
//! (CiA 306) generator and inspection tools walk [`ObjectDictionary::objects`].
//!
//! What it guarantees: no panics on any input; values are stored in their
//! declared type; every SDO write that succeeds returns a [`Written`] notice
//! that the owner handles (for example 0x1017 changing the heartbeat
//! producer), so no callback captures I/O.
//!
//! What it does not do: store parameters (0x1010), run the SDO protocol
//! (that is [`crate::sdo`]), or hold data types beyond those listed in
//! [`DataType`].

use core::cmp::Ordering;
use core::fmt;
use std::collections::BTreeMap;

use crate::ids::{Index, SubIndex};
use crate::sdo::SdoAbort;

/// A CiA 301 basic data type (§7.1.6), with its data type index (§7.4.7.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DataType {
    /// BOOLEAN, 0x0001.
    Boolean,
    /// INTEGER8, 0x0002.
    Integer8,
    /// INTEGER16, 0x0003.
    Integer16,
    /// INTEGER32, 0x0004.
    Integer32,
    /// UNSIGNED8, 0x0005.
    Unsigned8,
    /// UNSIGNED16, 0x0006.
    Unsigned16,
    /// UNSIGNED32, 0x0007.
    Unsigned32,
    /// REAL32 (IEEE 754 single), 0x0008.
    Real32,
    /// VISIBLE_STRING, 0x0009.
    VisibleString,
    /// DOMAIN (arbitrary bytes), 0x000F.
    Domain,
    /// INTEGER64, 0x0015.
    Integer64,
    /// UNSIGNED64, 0x001B.
    Unsigned64,
}

impl DataType {
    /// Every supported type, in data type index order.
    pub const ALL: [DataType; 12] = [
        DataType::Boolean,
        DataType::Integer8,
        DataType::Integer16,
        DataType::Integer32,
        DataType::Unsigned8,
        DataType::Unsigned16,
        DataType::Unsigned32,
        DataType::Real32,
        DataType::VisibleString,
        DataType::Domain,
        DataType::Integer64,
        DataType::Unsigned64,
    ];

    /// The data type index of CiA 301 §7.4.7.1 (as written in an EDS `DataType=`).
    pub const fn index(self) -> u16 {
        match self {
            DataType::Boolean => 0x0001,
            DataType::Integer8 => 0x0002,
            DataType::Integer16 => 0x0003,
            DataType::Integer32 => 0x0004,
            DataType::Unsigned8 => 0x0005,
            DataType::Unsigned16 => 0x0006,
            DataType::Unsigned32 => 0x0007,
            DataType::Real32 => 0x0008,
            DataType::VisibleString => 0x0009,
            DataType::Domain => 0x000F,
            DataType::Integer64 => 0x0015,
            DataType::Unsigned64 => 0x001B,
        }
    }

    /// The type with data type index `index`, if it is supported.
    pub fn from_index(index: u16) -> Option<DataType> {
        DataType::ALL.into_iter().find(|t| t.index() == index)
    }

    /// Size in bytes on the wire, or `None` for the variable-length types
    /// (VISIBLE_STRING, DOMAIN). BOOLEAN takes one byte in an SDO.
    pub const fn size(self) -> Option<usize> {
        match self {
            DataType::Boolean | DataType::Integer8 | DataType::Unsigned8 => Some(1),
            DataType::Integer16 | DataType::Unsigned16 => Some(2),
            DataType::Integer32 | DataType::Unsigned32 | DataType::Real32 => Some(4),
            DataType::Integer64 | DataType::Unsigned64 => Some(8),
            DataType::VisibleString | DataType::Domain => None,
        }
    }

    /// True for the variable-length types.
    pub const fn is_variable(self) -> bool {
        self.size().is_none()
    }

    /// True for the types whose values are ordered numbers (ranges apply).
    pub const fn is_numeric(self) -> bool {
        !matches!(
            self,
            DataType::Boolean | DataType::VisibleString | DataType::Domain
        )
    }

    /// The CiA 301 name, e.g. `"UNSIGNED16"`.
    pub const fn name(self) -> &'static str {
        match self {
            DataType::Boolean => "BOOLEAN",
            DataType::Integer8 => "INTEGER8",
            DataType::Integer16 => "INTEGER16",
            DataType::Integer32 => "INTEGER32",
            DataType::Unsigned8 => "UNSIGNED8",
            DataType::Unsigned16 => "UNSIGNED16",
            DataType::Unsigned32 => "UNSIGNED32",
            DataType::Real32 => "REAL32",
            DataType::VisibleString => "VISIBLE_STRING",
            DataType::Domain => "DOMAIN",
            DataType::Integer64 => "INTEGER64",
            DataType::Unsigned64 => "UNSIGNED64",
        }
    }
}

impl fmt::Display for DataType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A typed value of one OD entry.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// BOOLEAN.
    Bool(bool),
    /// INTEGER8.
    I8(i8),
    /// INTEGER16.
    I16(i16),
    /// INTEGER32.
    I32(i32),
    /// INTEGER64.
    I64(i64),
    /// UNSIGNED8.
    U8(u8),
    /// UNSIGNED16.
    U16(u16),
    /// UNSIGNED32.
    U32(u32),
    /// UNSIGNED64.
    U64(u64),
    /// REAL32.
    F32(f32),
    /// VISIBLE_STRING (printable ASCII).
    VisibleString(String),
    /// DOMAIN.
    Domain(Vec<u8>),
}

/// Why bytes could not be decoded as a value of a given type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// More bytes than the type holds.
    TooLong {
        /// The type's size.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// Fewer bytes than the type holds.
    TooShort {
        /// The type's size.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// A BOOLEAN byte other than 0 or 1.
    InvalidBool(u8),
    /// A VISIBLE_STRING byte outside 0x20..=0x7E.
    InvalidChar(u8),
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::TooLong { expected, got } => {
                write!(f, "{got} bytes for a {expected}-byte type")
            }
            DecodeError::TooShort { expected, got } => {
                write!(f, "{got} bytes for a {expected}-byte type")
            }
            DecodeError::InvalidBool(b) => write!(f, "BOOLEAN byte 0x{b:02X} is neither 0 nor 1"),
            DecodeError::InvalidChar(b) => write!(f, "byte 0x{b:02X} is not a visible character"),
        }
    }
}

impl std::error::Error for DecodeError {}

impl From<DecodeError> for SdoAbort {
    fn from(e: DecodeError) -> SdoAbort {
        match e {
            DecodeError::TooLong { .. } => SdoAbort::DataTypeLengthTooHigh,
            DecodeError::TooShort { .. } => SdoAbort::DataTypeLengthTooLow,
            DecodeError::InvalidBool(_) | DecodeError::InvalidChar(_) => SdoAbort::InvalidValue,
        }
    }
}

impl Value {
    /// The value's data type.
    pub fn data_type(&self) -> DataType {
        match self {
            Value::Bool(_) => DataType::Boolean,
            Value::I8(_) => DataType::Integer8,
            Value::I16(_) => DataType::Integer16,
            Value::I32(_) => DataType::Integer32,
            Value::I64(_) => DataType::Integer64,
            Value::U8(_) => DataType::Unsigned8,
            Value::U16(_) => DataType::Unsigned16,
            Value::U32(_) => DataType::Unsigned32,
            Value::U64(_) => DataType::Unsigned64,
            Value::F32(_) => DataType::Real32,
            Value::VisibleString(_) => DataType::VisibleString,
            Value::Domain(_) => DataType::Domain,
        }
    }

    /// The zero (or empty) value of `ty`.
    pub fn zero(ty: DataType) -> Value {
        match ty {
            DataType::Boolean => Value::Bool(false),
            DataType::Integer8 => Value::I8(0),
            DataType::Integer16 => Value::I16(0),
            DataType::Integer32 => Value::I32(0),
            DataType::Integer64 => Value::I64(0),
            DataType::Unsigned8 => Value::U8(0),
            DataType::Unsigned16 => Value::U16(0),
            DataType::Unsigned32 => Value::U32(0),
            DataType::Unsigned64 => Value::U64(0),
            DataType::Real32 => Value::F32(0.0),
            DataType::VisibleString => Value::VisibleString(String::new()),
            DataType::Domain => Value::Domain(Vec::new()),
        }
    }

    /// Number of bytes of the little-endian encoding.
    pub fn encoded_len(&self) -> usize {
        match self {
            Value::VisibleString(s) => s.len(),
            Value::Domain(d) => d.len(),
            other => other.data_type().size().unwrap_or(0),
        }
    }

    /// Calls `f` with the little-endian encoding (CiA 301 §7.1.6), without
    /// allocating.
    pub fn with_bytes<R>(&self, f: impl FnOnce(&[u8]) -> R) -> R {
        match self {
            Value::VisibleString(s) => f(s.as_bytes()),
            Value::Domain(d) => f(d),
            other => {
                let raw = other.to_raw_bits().unwrap_or(0).to_le_bytes();
                f(&raw[..other.encoded_len()])
            }
        }
    }

    /// Copies the encoding into `out` and returns its length, or `None` when
    /// `out` is too small.
    pub fn encode_into(&self, out: &mut [u8]) -> Option<usize> {
        self.with_bytes(|b| {
            let dst = out.get_mut(..b.len())?;
            dst.copy_from_slice(b);
            Some(b.len())
        })
    }

    /// The encoding as a vector.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.with_bytes(<[u8]>::to_vec)
    }

    /// Decodes little-endian `bytes` as a value of `ty`. The length must
    /// match a fixed-size type exactly. Trailing NULs of a VISIBLE_STRING
    /// are dropped.
    pub fn decode(ty: DataType, bytes: &[u8]) -> Result<Value, DecodeError> {
        match ty.size() {
            Some(n) if bytes.len() > n => {
                return Err(DecodeError::TooLong {
                    expected: n,
                    got: bytes.len(),
                });
            }
            Some(n) if bytes.len() < n => {
                return Err(DecodeError::TooShort {
                    expected: n,
                    got: bytes.len(),
                });
            }
            _ => {}
        }
        match ty {
            DataType::VisibleString => {
                let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |p| p + 1);
                let s = &bytes[..end];
                if let Some(&bad) = s.iter().find(|b| !(0x20..=0x7E).contains(*b)) {
                    return Err(DecodeError::InvalidChar(bad));
                }
                Ok(Value::VisibleString(
                    s.iter().map(|&b| char::from(b)).collect(),
                ))
            }
            DataType::Domain => Ok(Value::Domain(bytes.to_vec())),
            DataType::Boolean => match bytes.first() {
                Some(0) => Ok(Value::Bool(false)),
                Some(1) => Ok(Value::Bool(true)),
                Some(&b) => Err(DecodeError::InvalidBool(b)),
                None => Err(DecodeError::TooShort {
                    expected: 1,
                    got: 0,
                }),
            },
            fixed => {
                let mut raw = [0u8; 8];
                raw[..bytes.len()].copy_from_slice(bytes);
                Value::from_raw_bits(fixed, u64::from_le_bytes(raw)).ok_or(DecodeError::TooShort {
                    expected: 8,
                    got: bytes.len(),
                })
            }
        }
    }

    /// The value as raw little-endian bits (for PDO packing), `None` for the
    /// variable-length types.
    pub fn to_raw_bits(&self) -> Option<u64> {
        Some(match *self {
            Value::Bool(b) => u64::from(b),
            Value::I8(v) => u64::from(v as u8),
            Value::I16(v) => u64::from(v as u16),
            Value::I32(v) => u64::from(v as u32),
            Value::I64(v) => v as u64,
            Value::U8(v) => u64::from(v),
            Value::U16(v) => u64::from(v),
            Value::U32(v) => u64::from(v),
            Value::U64(v) => v,
            Value::F32(v) => u64::from(v.to_bits()),
            Value::VisibleString(_) | Value::Domain(_) => return None,
        })
    }

    /// A value of the fixed-size type `ty` from raw bits (higher bits than
    /// the type holds are ignored). BOOLEAN is true for any non-zero bit.
    pub fn from_raw_bits(ty: DataType, raw: u64) -> Option<Value> {
        Some(match ty {
            DataType::Boolean => Value::Bool(raw & 0xFF != 0),
            DataType::Integer8 => Value::I8(raw as u8 as i8),
            DataType::Integer16 => Value::I16(raw as u16 as i16),
            DataType::Integer32 => Value::I32(raw as u32 as i32),
            DataType::Integer64 => Value::I64(raw as i64),
            DataType::Unsigned8 => Value::U8(raw as u8),
            DataType::Unsigned16 => Value::U16(raw as u16),
            DataType::Unsigned32 => Value::U32(raw as u32),
            DataType::Unsigned64 => Value::U64(raw),
            DataType::Real32 => Value::F32(f32::from_bits(raw as u32)),
            DataType::VisibleString | DataType::Domain => return None,
        })
    }

    /// Numeric order of two values of the same numeric type; `None` for
    /// different types, non-numeric types or NaN.
    pub fn numeric_cmp(&self, other: &Value) -> Option<Ordering> {
        match (self, other) {
            (Value::I8(a), Value::I8(b)) => a.partial_cmp(b),
            (Value::I16(a), Value::I16(b)) => a.partial_cmp(b),
            (Value::I32(a), Value::I32(b)) => a.partial_cmp(b),
            (Value::I64(a), Value::I64(b)) => a.partial_cmp(b),
            (Value::U8(a), Value::U8(b)) => a.partial_cmp(b),
            (Value::U16(a), Value::U16(b)) => a.partial_cmp(b),
            (Value::U32(a), Value::U32(b)) => a.partial_cmp(b),
            (Value::U64(a), Value::U64(b)) => a.partial_cmp(b),
            (Value::F32(a), Value::F32(b)) => a.partial_cmp(b),
            _ => None,
        }
    }
}

impl fmt::Display for Value {
    /// EDS-style spelling: hex for unsigned, decimal for signed and reals.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Bool(b) => write!(f, "{}", u8::from(*b)),
            Value::I8(v) => write!(f, "{v}"),
            Value::I16(v) => write!(f, "{v}"),
            Value::I32(v) => write!(f, "{v}"),
            Value::I64(v) => write!(f, "{v}"),
            Value::U8(v) => write!(f, "0x{v:02X}"),
            Value::U16(v) => write!(f, "0x{v:04X}"),
            Value::U32(v) => write!(f, "0x{v:08X}"),
            Value::U64(v) => write!(f, "0x{v:016X}"),
            Value::F32(v) => write!(f, "{v}"),
            Value::VisibleString(s) => f.write_str(s),
            Value::Domain(d) => {
                for b in d {
                    write!(f, "{b:02X}")?;
                }
                Ok(())
            }
        }
    }
}

macro_rules! value_conversions {
    ($($t:ty => $variant:ident),* $(,)?) => {$(
        impl From<$t> for Value {
            fn from(v: $t) -> Value {
                Value::$variant(v)
            }
        }
        impl FromValue for $t {
            fn from_value(v: &Value) -> Option<$t> {
                match v {
                    Value::$variant(x) => Some(x.clone()),
                    _ => None,
                }
            }
        }
    )*};
}

/// Rust types that can be read out of a [`Value`] of the matching data type.
pub trait FromValue: Sized {
    /// The inner value when `v` has this type.
    fn from_value(v: &Value) -> Option<Self>;
}

value_conversions!(
    bool => Bool, i8 => I8, i16 => I16, i32 => I32, i64 => I64,
    u8 => U8, u16 => U16, u32 => U32, u64 => U64, f32 => F32,
    String => VisibleString, Vec<u8> => Domain,
);

impl From<&str> for Value {
    fn from(s: &str) -> Value {
        Value::VisibleString(s.to_owned())
    }
}

/// Access rights of an entry as seen over SDO (CiA 301 §7.4.5, CiA 306 `AccessType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Access {
    /// Read only; the device may change the value.
    Ro,
    /// Write only.
    Wo,
    /// Read and write.
    Rw,
    /// Read only, and the value never changes.
    Const,
}

impl Access {
    /// True when an SDO upload may read the entry.
    pub const fn readable(self) -> bool {
        !matches!(self, Access::Wo)
    }

    /// True when an SDO download may write the entry.
    pub const fn writable(self) -> bool {
        matches!(self, Access::Wo | Access::Rw)
    }

    /// The CiA 306 spelling: `ro`, `wo`, `rw`, `const`.
    pub const fn eds_name(self) -> &'static str {
        match self {
            Access::Ro => "ro",
            Access::Wo => "wo",
            Access::Rw => "rw",
            Access::Const => "const",
        }
    }
}

/// The object code of an object (CiA 301 §7.4.3, Table 42).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectKind {
    /// VAR, object code 0x07: a single value at sub-index 0.
    Var,
    /// ARRAY, object code 0x08: sub-index 0 holds the highest sub-index,
    /// sub-indices 1.. have the same type.
    Array,
    /// RECORD, object code 0x09: sub-index 0 holds the highest sub-index,
    /// sub-indices 1.. may have different types.
    Record,
}

impl ObjectKind {
    /// The CiA 301 object code.
    pub const fn object_code(self) -> u8 {
        match self {
            ObjectKind::Var => 0x07,
            ObjectKind::Array => 0x08,
            ObjectKind::Record => 0x09,
        }
    }
}

/// One OD entry (one sub-index): type, rights, mapping flag, range, default
/// and current value.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    name: String,
    access: Access,
    pdo_mappable: bool,
    default: Value,
    value: Value,
    min: Option<Value>,
    max: Option<Value>,
}

impl Entry {
    /// A read-write, not mappable entry whose type and default are `default`'s.
    pub fn new(default: impl Into<Value>) -> Entry {
        let default = default.into();
        Entry {
            name: String::new(),
            access: Access::Rw,
            pdo_mappable: false,
            value: default.clone(),
            default,
            min: None,
            max: None,
        }
    }

    /// A zero-valued entry of type `ty`.
    pub fn of_type(ty: DataType) -> Entry {
        Entry::new(Value::zero(ty))
    }

    /// BOOLEAN entry.
    pub fn boolean(v: bool) -> Entry {
        Entry::new(v)
    }
    /// INTEGER8 entry.
    pub fn i8(v: i8) -> Entry {
        Entry::new(v)
    }
    /// INTEGER16 entry.
    pub fn i16(v: i16) -> Entry {
        Entry::new(v)
    }
    /// INTEGER32 entry.
    pub fn i32(v: i32) -> Entry {
        Entry::new(v)
    }
    /// INTEGER64 entry.
    pub fn i64(v: i64) -> Entry {
        Entry::new(v)
    }
    /// UNSIGNED8 entry.
    pub fn u8(v: u8) -> Entry {
        Entry::new(v)
    }
    /// UNSIGNED16 entry.
    pub fn u16(v: u16) -> Entry {
        Entry::new(v)
    }
    /// UNSIGNED32 entry.
    pub fn u32(v: u32) -> Entry {
        Entry::new(v)
    }
    /// UNSIGNED64 entry.
    pub fn u64(v: u64) -> Entry {
        Entry::new(v)
    }
    /// REAL32 entry.
    pub fn f32(v: f32) -> Entry {
        Entry::new(v)
    }
    /// VISIBLE_STRING entry.
    pub fn string(v: &str) -> Entry {
        Entry::new(v)
    }
    /// DOMAIN entry.
    pub fn domain(v: &[u8]) -> Entry {
        Entry::new(v.to_vec())
    }

    /// Read only.
    pub fn ro(mut self) -> Entry {
        self.access = Access::Ro;
        self
    }
    /// Write only.
    pub fn wo(mut self) -> Entry {
        self.access = Access::Wo;
        self
    }
    /// Read-write (the default).
    pub fn rw(mut self) -> Entry {
        self.access = Access::Rw;
        self
    }
    /// Constant.
    pub fn constant(mut self) -> Entry {
        self.access = Access::Const;
        self
    }
    /// Sets the access rights.
    pub fn access(mut self, access: Access) -> Entry {
        self.access = access;
        self
    }
    /// May be mapped into a PDO.
    pub fn mappable(mut self) -> Entry {
        self.pdo_mappable = true;
        self
    }
    /// Value range for SDO writes, inclusive; both bounds must have the
    /// entry's type (checked by [`OdBuilder::build`]).
    pub fn range(mut self, min: impl Into<Value>, max: impl Into<Value>) -> Entry {
        self.min = Some(min.into());
        self.max = Some(max.into());
        self
    }
    /// Sets the parameter name (the builder sets it from its arguments).
    pub fn named(mut self, name: &str) -> Entry {
        name.clone_into(&mut self.name);
        self
    }

    /// The parameter name (CiA 306 `ParameterName`).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The data type.
    pub fn data_type(&self) -> DataType {
        self.default.data_type()
    }
    /// The access rights.
    pub fn access_rights(&self) -> Access {
        self.access
    }
    /// True when the entry may be mapped into a PDO.
    pub fn pdo_mappable(&self) -> bool {
        self.pdo_mappable
    }
    /// The default value.
    pub fn default_value(&self) -> &Value {
        &self.default
    }
    /// The current value.
    pub fn value(&self) -> &Value {
        &self.value
    }
    /// Lowest value an SDO may write, if limited.
    pub fn min(&self) -> Option<&Value> {
        self.min.as_ref()
    }
    /// Highest value an SDO may write, if limited.
    pub fn max(&self) -> Option<&Value> {
        self.max.as_ref()
    }

    /// Checks `v` against the range: `Err(ValueTooHigh)` / `Err(ValueTooLow)`.
    pub fn check_range(&self, v: &Value) -> Result<(), SdoAbort> {
        if let Some(max) = &self.max
            && v.numeric_cmp(max) == Some(Ordering::Greater)
        {
            return Err(SdoAbort::ValueTooHigh);
        }
        if let Some(min) = &self.min
            && v.numeric_cmp(min) == Some(Ordering::Less)
        {
            return Err(SdoAbort::ValueTooLow);
        }
        Ok(())
    }
}

/// One object: an index with its name, object code and sub-entries.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    index: Index,
    name: String,
    kind: ObjectKind,
    entries: BTreeMap<u8, Entry>,
}

impl Object {
    /// The index.
    pub fn index(&self) -> Index {
        self.index
    }
    /// The object's name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// VAR, ARRAY or RECORD.
    pub fn kind(&self) -> ObjectKind {
        self.kind
    }
    /// The entry at `sub`.
    pub fn entry(&self, sub: SubIndex) -> Option<&Entry> {
        self.entries.get(&sub.0)
    }
    /// All entries in sub-index order.
    pub fn entries(&self) -> impl Iterator<Item = (SubIndex, &Entry)> + '_ {
        self.entries.iter().map(|(s, e)| (SubIndex(*s), e))
    }
    /// The highest sub-index present.
    pub fn highest_sub(&self) -> u8 {
        self.entries.keys().next_back().copied().unwrap_or(0)
    }
}

/// The application-side error of a typed access.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OdError {
    /// No object at this index.
    NoObject(Index),
    /// The object has no such sub-index.
    NoSubIndex(Index, SubIndex),
    /// The entry has another type.
    TypeMismatch {
        /// The entry's type.
        expected: DataType,
        /// The type used in the access.
        found: DataType,
    },
}

impl fmt::Display for OdError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OdError::NoObject(i) => write!(f, "no object {i}"),
            OdError::NoSubIndex(i, s) => write!(f, "object {i} has no sub-index {s}"),
            OdError::TypeMismatch { expected, found } => {
                write!(f, "entry is {expected}, accessed as {found}")
            }
        }
    }
}

impl std::error::Error for OdError {}

impl From<OdError> for SdoAbort {
    fn from(e: OdError) -> SdoAbort {
        match e {
            OdError::NoObject(_) => SdoAbort::ObjectDoesNotExist,
            OdError::NoSubIndex(..) => SdoAbort::SubIndexDoesNotExist,
            OdError::TypeMismatch { .. } => SdoAbort::DataTypeLengthMismatch,
        }
    }
}

/// Why a dictionary declaration is inconsistent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BuildError {
    /// Two objects with the same index.
    DuplicateIndex(Index),
    /// Two entries with the same sub-index.
    DuplicateSubIndex(Index, SubIndex),
    /// A range bound whose type differs from the entry's.
    RangeTypeMismatch(Index, SubIndex),
    /// A default outside the declared range.
    DefaultOutOfRange(Index, SubIndex),
    /// Sub-index 0 of an ARRAY or RECORD that is not UNSIGNED8.
    SubZeroNotU8(Index),
    /// An ARRAY whose sub-indices 1.. have different types.
    MixedArray(Index),
}

impl fmt::Display for BuildError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BuildError::DuplicateIndex(i) => write!(f, "object {i} declared twice"),
            BuildError::DuplicateSubIndex(i, s) => write!(f, "{i} sub-index {s} declared twice"),
            BuildError::RangeTypeMismatch(i, s) => {
                write!(f, "{i} sub-index {s}: range bound of another type")
            }
            BuildError::DefaultOutOfRange(i, s) => {
                write!(f, "{i} sub-index {s}: default outside its range")
            }
            BuildError::SubZeroNotU8(i) => write!(f, "{i}: sub-index 0 must be UNSIGNED8"),
            BuildError::MixedArray(i) => write!(f, "ARRAY {i} mixes data types"),
        }
    }
}

impl std::error::Error for BuildError {}

/// The notice that an SDO write changed an entry; the owner reacts to it
/// (e.g. restarts the heartbeat producer after 0x1017).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Written {
    /// The written index.
    pub index: Index,
    /// The written sub-index.
    pub sub: SubIndex,
}

/// A device-supplied check run on every SDO write after the type, length and
/// range checks, before the value is stored. It may look at the dictionary
/// (e.g. whether a PDO is disabled) and at its own state (e.g. the NMT
/// state, which its owner keeps up to date), and refuses with an abort such
/// as [`SdoAbort::DeviceState`] (0x08000022).
pub trait WriteValidator {
    /// `Ok(())` to let `value` be stored at `index`/`sub`.
    fn validate(
        &mut self,
        od: &ObjectDictionary,
        index: Index,
        sub: SubIndex,
        value: &Value,
    ) -> Result<(), SdoAbort>;
}

/// The validator that accepts every write.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AcceptAll;

impl WriteValidator for AcceptAll {
    fn validate(
        &mut self,
        _: &ObjectDictionary,
        _: Index,
        _: SubIndex,
        _: &Value,
    ) -> Result<(), SdoAbort> {
        Ok(())
    }
}

impl<A: WriteValidator, B: WriteValidator> WriteValidator for (A, B) {
    fn validate(
        &mut self,
        od: &ObjectDictionary,
        index: Index,
        sub: SubIndex,
        value: &Value,
    ) -> Result<(), SdoAbort> {
        self.0.validate(od, index, sub, value)?;
        self.1.validate(od, index, sub, value)
    }
}

impl<V: WriteValidator + ?Sized> WriteValidator for &mut V {
    fn validate(
        &mut self,
        od: &ObjectDictionary,
        index: Index,
        sub: SubIndex,
        value: &Value,
    ) -> Result<(), SdoAbort> {
        (**self).validate(od, index, sub, value)
    }
}

/// A device's object dictionary.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ObjectDictionary {
    objects: BTreeMap<u16, Object>,
}

impl ObjectDictionary {
    /// Starts a declaration.
    pub fn builder() -> OdBuilder {
        OdBuilder::default()
    }

    /// All objects in index order (for the EDS generator and tools).
    pub fn objects(&self) -> impl Iterator<Item = &Object> + '_ {
        self.objects.values()
    }

    /// The object at `index`.
    pub fn object(&self, index: Index) -> Option<&Object> {
        self.objects.get(&index.0)
    }

    /// The entry at `index`/`sub`.
    pub fn entry(&self, index: Index, sub: SubIndex) -> Result<&Entry, OdError> {
        self.objects
            .get(&index.0)
            .ok_or(OdError::NoObject(index))?
            .entries
            .get(&sub.0)
            .ok_or(OdError::NoSubIndex(index, sub))
    }

    fn entry_mut(&mut self, index: Index, sub: SubIndex) -> Result<&mut Entry, OdError> {
        self.objects
            .get_mut(&index.0)
            .ok_or(OdError::NoObject(index))?
            .entries
            .get_mut(&sub.0)
            .ok_or(OdError::NoSubIndex(index, sub))
    }

    /// The current value at `index`/`sub` (application access, rights not checked).
    pub fn value(&self, index: Index, sub: SubIndex) -> Result<&Value, OdError> {
        self.entry(index, sub).map(Entry::value)
    }

    /// The current value as a Rust type (application access).
    pub fn get<T: FromValue>(&self, index: Index, sub: SubIndex) -> Result<T, OdError>
    where
        Value: From<T>,
    {
        let v = self.value(index, sub)?;
        T::from_value(v).ok_or_else(|| OdError::TypeMismatch {
            expected: v.data_type(),
            found: type_of::<T>(),
        })
    }

    /// Application write: stores `v` if the entry has its type. Access
    /// rights and ranges are not checked (the device owns its values).
    pub fn set(&mut self, index: Index, sub: SubIndex, v: impl Into<Value>) -> Result<(), OdError> {
        let v = v.into();
        let e = self.entry_mut(index, sub)?;
        if e.data_type() != v.data_type() {
            return Err(OdError::TypeMismatch {
                expected: e.data_type(),
                found: v.data_type(),
            });
        }
        e.value = v;
        Ok(())
    }

    /// Restores every entry to its default value.
    pub fn reset_to_defaults(&mut self) {
        for o in self.objects.values_mut() {
            for e in o.entries.values_mut() {
                e.value = e.default.clone();
            }
        }
    }

    /// SDO upload access (CiA 301 §7.2.4): the value if the entry exists and
    /// is readable, else 0x06020000, 0x06090011 or 0x06010001.
    pub fn sdo_read(&self, index: Index, sub: SubIndex) -> Result<&Value, SdoAbort> {
        let e = self.entry(index, sub)?;
        if !e.access.readable() {
            return Err(SdoAbort::ReadWriteOnly);
        }
        Ok(&e.value)
    }

    /// Checks that an SDO download to `index`/`sub` may start: the entry
    /// exists and is writable (0x06020000, 0x06090011, 0x06010002). Returns
    /// the entry's type so that a server can check an indicated size early.
    pub fn sdo_check_writable(&self, index: Index, sub: SubIndex) -> Result<DataType, SdoAbort> {
        let e = self.entry(index, sub)?;
        if !e.access.writable() {
            return Err(SdoAbort::WriteReadOnly);
        }
        Ok(e.data_type())
    }

    /// SDO download access: checks existence and rights, decodes `bytes` in
    /// the entry's type (length: 0x06070012 too high / 0x06070013 too low),
    /// checks the range (0x06090031 / 0x06090032, 0x06090030 for an invalid
    /// BOOLEAN or string), asks `validator`, then stores the value.
    pub fn sdo_write(
        &mut self,
        index: Index,
        sub: SubIndex,
        bytes: &[u8],
        validator: &mut impl WriteValidator,
    ) -> Result<Written, SdoAbort> {
        let ty = self.sdo_check_writable(index, sub)?;
        let v = Value::decode(ty, bytes)?;
        self.entry(index, sub)?.check_range(&v)?;
        validator.validate(self, index, sub, &v)?;
        self.entry_mut(index, sub)?.value = v;
        Ok(Written { index, sub })
    }
}

/// Compact declaration of an [`ObjectDictionary`]. Errors are collected and
/// reported by [`OdBuilder::build`].
#[derive(Debug, Default)]
pub struct OdBuilder {
    objects: BTreeMap<u16, Object>,
    error: Option<BuildError>,
}

impl OdBuilder {
    /// A VAR object at `index` holding `entry` at sub-index 0.
    pub fn var(self, index: u16, name: &str, entry: Entry) -> OdBuilder {
        self.object(index, name, ObjectKind::Var, [(0, name, entry)])
    }

    /// A RECORD at `index`. Sub-index 0 ("Highest sub-index supported",
    /// UNSIGNED8, const) is added unless `subs` declares it.
    pub fn record<'a>(
        self,
        index: u16,
        name: &str,
        subs: impl IntoIterator<Item = (u8, &'a str, Entry)>,
    ) -> OdBuilder {
        self.object(index, name, ObjectKind::Record, subs)
    }

    /// An ARRAY at `index`; all sub-indices 1.. must have one type.
    /// Sub-index 0 is added as for [`OdBuilder::record`].
    pub fn array<'a>(
        self,
        index: u16,
        name: &str,
        subs: impl IntoIterator<Item = (u8, &'a str, Entry)>,
    ) -> OdBuilder {
        self.object(index, name, ObjectKind::Array, subs)
    }

    /// Any object.
    pub fn object<'a>(
        mut self,
        index: u16,
        name: &str,
        kind: ObjectKind,
        subs: impl IntoIterator<Item = (u8, &'a str, Entry)>,
    ) -> OdBuilder {
        let idx = Index(index);
        let mut entries = BTreeMap::new();
        for (sub, sub_name, entry) in subs {
            let e = entry.named(sub_name);
            self.check_entry(idx, SubIndex(sub), &e);
            if entries.insert(sub, e).is_some() {
                self.fail(BuildError::DuplicateSubIndex(idx, SubIndex(sub)));
            }
        }
        if kind != ObjectKind::Var {
            let highest = entries.keys().next_back().copied().unwrap_or(0);
            match entries.get(&0) {
                None => {
                    let sub0 = Entry::u8(highest)
                        .constant()
                        .named("Highest sub-index supported");
                    entries.insert(0, sub0);
                }
                Some(e) if e.data_type() != DataType::Unsigned8 => {
                    self.fail(BuildError::SubZeroNotU8(idx));
                }
                Some(_) => {}
            }
            if kind == ObjectKind::Array {
                let mut types = entries.range(1..).map(|(_, e)| e.data_type());
                if let Some(first) = types.next()
                    && types.any(|t| t != first)
                {
                    self.fail(BuildError::MixedArray(idx));
                }
            }
        }
        let obj = Object {
            index: idx,
            name: name.to_owned(),
            kind,
            entries,
        };
        if self.objects.insert(index, obj).is_some() {
            self.fail(BuildError::DuplicateIndex(idx));
        }
        self
    }

    /// Applies `f`, for helpers that declare several objects (e.g. the PDO helpers).
    pub fn with(self, f: impl FnOnce(OdBuilder) -> OdBuilder) -> OdBuilder {
        f(self)
    }

    /// The dictionary, or the first inconsistency found.
    pub fn build(self) -> Result<ObjectDictionary, BuildError> {
        match self.error {
            Some(e) => Err(e),
            None => Ok(ObjectDictionary {
                objects: self.objects,
            }),
        }
    }

    fn fail(&mut self, e: BuildError) {
        self.error.get_or_insert(e);
    }

    fn check_entry(&mut self, index: Index, sub: SubIndex, e: &Entry) {
        let ty = e.data_type();
        let bounds = [e.min.as_ref(), e.max.as_ref()];
        if bounds.iter().flatten().any(|b| b.data_type() != ty) {
            self.fail(BuildError::RangeTypeMismatch(index, sub));
        } else if e.check_range(&e.default).is_err() {
            self.fail(BuildError::DefaultOutOfRange(index, sub));
        }
    }
}

fn type_of<T: FromValue>() -> DataType
where
    Value: From<T>,
{
    // Probe with the zero value of each type: the one T accepts is T's type.
    DataType::ALL
        .into_iter()
        .find(|&t| T::from_value(&Value::zero(t)).is_some())
        .unwrap_or(DataType::Domain)
}

macro_rules! typed_accessors {
    ($($get:ident, $set:ident: $t:ty;)*) => {
        impl ObjectDictionary {$(
            #[doc = concat!("The current `", stringify!($t), "` value (application access).")]
            pub fn $get(&self, index: Index, sub: SubIndex) -> Result<$t, OdError> {
                self.get::<$t>(index, sub)
            }
            #[doc = concat!("Stores a `", stringify!($t), "` value (application access).")]
            pub fn $set(&mut self, index: Index, sub: SubIndex, v: $t) -> Result<(), OdError> {
                self.set(index, sub, v)
            }
        )*}
    };
}

typed_accessors! {
    get_bool, set_bool: bool;
    get_i8, set_i8: i8;
    get_i16, set_i16: i16;
    get_i32, set_i32: i32;
    get_i64, set_i64: i64;
    get_u8, set_u8: u8;
    get_u16, set_u16: u16;
    get_u32, set_u32: u32;
    get_u64, set_u64: u64;
    get_f32, set_f32: f32;
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> ObjectDictionary {
        ObjectDictionary::builder()
            .var(0x1000, "Device type", Entry::u32(0x0002_0192).constant())
            .var(
                0x1008,
                "Manufacturer device name",
                Entry::string("Drive").constant(),
            )
            .var(0x1017, "Producer heartbeat time", Entry::u16(0))
            .var(0x2000, "Secret", Entry::u32(7).wo())
            .var(
                0x6071,
                "Target torque",
                Entry::i16(0).mappable().range(-1000i16, 1000i16),
            )
            .record(
                0x1018,
                "Identity object",
                [
                    (1, "Vendor-ID", Entry::u32(0x0000_1234).ro()),
                    (2, "Product code", Entry::u32(0x0000_0402).ro()),
                ],
            )
            .build()
            .unwrap()
    }

    #[test]
    fn data_type_indices_are_cia301() {
        assert_eq!(DataType::Boolean.index(), 0x0001);
        assert_eq!(DataType::Integer32.index(), 0x0004);
        assert_eq!(DataType::Unsigned32.index(), 0x0007);
        assert_eq!(DataType::VisibleString.index(), 0x0009);
        assert_eq!(DataType::Domain.index(), 0x000F);
        assert_eq!(DataType::Integer64.index(), 0x0015);
        assert_eq!(DataType::Unsigned64.index(), 0x001B);
        for t in DataType::ALL {
            assert_eq!(DataType::from_index(t.index()), Some(t));
        }
        assert_eq!(DataType::from_index(0x000A), None);
    }

    #[test]
    fn little_endian_fixtures() {
        let v = Value::U32(0x0002_0192);
        // 0x92 0x01 0x02 0x00: LSB first.
        assert_eq!(v.to_bytes(), [0x92, 0x01, 0x02, 0x00]);
        // 0x18 0xFC = -1000 as INTEGER16.
        assert_eq!(
            Value::decode(DataType::Integer16, &[0x18, 0xFC]),
            Ok(Value::I16(-1000))
        );
        // 0x00 0x00 0x80 0x3F = 1.0f32.
        assert_eq!(
            Value::decode(DataType::Real32, &[0x00, 0x00, 0x80, 0x3F]),
            Ok(Value::F32(1.0))
        );
        assert_eq!(
            Value::decode(DataType::Unsigned16, &[1, 2, 3]),
            Err(DecodeError::TooLong {
                expected: 2,
                got: 3
            })
        );
        assert_eq!(
            Value::decode(DataType::Unsigned32, &[1]),
            Err(DecodeError::TooShort {
                expected: 4,
                got: 1
            })
        );
        assert_eq!(
            Value::decode(DataType::Boolean, &[2]),
            Err(DecodeError::InvalidBool(2))
        );
        // "AB" followed by NUL padding.
        assert_eq!(
            Value::decode(DataType::VisibleString, b"AB\0\0"),
            Ok(Value::VisibleString("AB".into()))
        );
        assert_eq!(
            Value::decode(DataType::VisibleString, &[0x41, 0x07]),
            Err(DecodeError::InvalidChar(0x07))
        );
        let mut buf = [0u8; 4];
        assert_eq!(Value::I8(-1).encode_into(&mut buf), Some(1));
        assert_eq!(buf[0], 0xFF);
        assert_eq!(Value::U64(1).encode_into(&mut buf), None);
    }

    #[test]
    fn builder_adds_sub_zero_and_names() {
        let od = sample();
        let id = od.object(Index(0x1018)).unwrap();
        assert_eq!(id.kind(), ObjectKind::Record);
        assert_eq!(od.get_u8(Index(0x1018), SubIndex(0)), Ok(2));
        assert_eq!(
            id.entry(SubIndex(0)).unwrap().access_rights(),
            Access::Const
        );
        assert_eq!(id.entry(SubIndex(1)).unwrap().name(), "Vendor-ID");
        assert_eq!(od.objects().count(), 6);
        let indices: Vec<u16> = od.objects().map(|o| o.index().0).collect();
        assert_eq!(indices, [0x1000, 0x1008, 0x1017, 0x1018, 0x2000, 0x6071]);
    }

    #[test]
    fn builder_reports_inconsistencies() {
        let dup = ObjectDictionary::builder()
            .var(0x1000, "a", Entry::u8(0))
            .var(0x1000, "b", Entry::u8(0))
            .build();
        assert_eq!(dup, Err(BuildError::DuplicateIndex(Index(0x1000))));
        let bad_range = ObjectDictionary::builder()
            .var(0x2000, "a", Entry::u8(0).range(0u16, 1u16))
            .build();
        assert_eq!(
            bad_range,
            Err(BuildError::RangeTypeMismatch(Index(0x2000), SubIndex(0)))
        );
        let out = ObjectDictionary::builder()
            .var(0x2000, "a", Entry::u8(5).range(0u8, 1u8))
            .build();
        assert_eq!(
            out,
            Err(BuildError::DefaultOutOfRange(Index(0x2000), SubIndex(0)))
        );
        let mixed = ObjectDictionary::builder()
            .array(
                0x2001,
                "a",
                [(1, "x", Entry::u8(0)), (2, "y", Entry::u16(0))],
            )
            .build();
        assert_eq!(mixed, Err(BuildError::MixedArray(Index(0x2001))));
    }

    #[test]
    fn application_access_is_typed() {
        let mut od = sample();
        assert_eq!(od.get_u32(Index(0x1000), SubIndex(0)), Ok(0x0002_0192));
        assert_eq!(
            od.get_u16(Index(0x1000), SubIndex(0)),
            Err(OdError::TypeMismatch {
                expected: DataType::Unsigned32,
                found: DataType::Unsigned16
            })
        );
        // The application may write a read-only entry.
        od.set_u32(Index(0x1018), SubIndex(1), 0x99).unwrap();
        assert_eq!(od.get::<u32>(Index(0x1018), SubIndex(1)), Ok(0x99));
        assert_eq!(
            od.get_u8(Index(0x3000), SubIndex(0)),
            Err(OdError::NoObject(Index(0x3000)))
        );
        assert_eq!(
            od.set_i16(Index(0x6071), SubIndex(1), 0),
            Err(OdError::NoSubIndex(Index(0x6071), SubIndex(1)))
        );
        od.reset_to_defaults();
        assert_eq!(od.get_u32(Index(0x1018), SubIndex(1)), Ok(0x1234));
        assert_eq!(
            od.get::<String>(Index(0x1008), SubIndex(0)).as_deref(),
            Ok("Drive")
        );
    }

    #[test]
    fn sdo_access_returns_the_right_abort() {
        let mut od = sample();
        let v = &mut AcceptAll;
        assert_eq!(
            od.sdo_read(Index(0x2000), SubIndex(0)),
            Err(SdoAbort::ReadWriteOnly)
        );
        assert_eq!(
            od.sdo_read(Index(0x3000), SubIndex(0)),
            Err(SdoAbort::ObjectDoesNotExist)
        );
        assert_eq!(
            od.sdo_read(Index(0x1018), SubIndex(9)),
            Err(SdoAbort::SubIndexDoesNotExist)
        );
        assert_eq!(
            od.sdo_write(Index(0x1000), SubIndex(0), &[0; 4], v),
            Err(SdoAbort::WriteReadOnly)
        );
        assert_eq!(
            od.sdo_write(Index(0x1017), SubIndex(0), &[0; 3], v),
            Err(SdoAbort::DataTypeLengthTooHigh)
        );
        assert_eq!(
            od.sdo_write(Index(0x1017), SubIndex(0), &[0], v),
            Err(SdoAbort::DataTypeLengthTooLow)
        );
        // 1001 = 0x03E9 > max 1000.
        assert_eq!(
            od.sdo_write(Index(0x6071), SubIndex(0), &[0xE9, 0x03], v),
            Err(SdoAbort::ValueTooHigh)
        );
        // -1001 = 0xFC17 < min -1000.
        assert_eq!(
            od.sdo_write(Index(0x6071), SubIndex(0), &[0x17, 0xFC], v),
            Err(SdoAbort::ValueTooLow)
        );
        assert_eq!(
            od.sdo_write(Index(0x1017), SubIndex(0), &[0xE8, 0x03], v),
            Ok(Written {
                index: Index(0x1017),
                sub: SubIndex(0)
            })
        );
        assert_eq!(od.get_u16(Index(0x1017), SubIndex(0)), Ok(1000));
    }

    #[test]
    fn validator_can_refuse() {
        struct Frozen;
        impl WriteValidator for Frozen {
            fn validate(
                &mut self,
                od: &ObjectDictionary,
                index: Index,
                _: SubIndex,
                _: &Value,
            ) -> Result<(), SdoAbort> {
                assert!(od.object(index).is_some());
                Err(SdoAbort::DeviceState)
            }
        }
        let mut od = sample();
        let mut both = (AcceptAll, Frozen);
        assert_eq!(
            od.sdo_write(Index(0x1017), SubIndex(0), &[1, 0], &mut both),
            Err(SdoAbort::DeviceState)
        );
        assert_eq!(od.get_u16(Index(0x1017), SubIndex(0)), Ok(0));
    }

    fn any_value() -> impl Strategy<Value = Value> {
        prop_oneof![
            any::<bool>().prop_map(Value::Bool),
            any::<i8>().prop_map(Value::I8),
            any::<i16>().prop_map(Value::I16),
            any::<i32>().prop_map(Value::I32),
            any::<i64>().prop_map(Value::I64),
            any::<u8>().prop_map(Value::U8),
            any::<u16>().prop_map(Value::U16),
            any::<u32>().prop_map(Value::U32),
            any::<u64>().prop_map(Value::U64),
            any::<u32>().prop_map(|b| Value::F32(f32::from_bits(b & 0x7F7F_FFFF))),
            "[ -~]{0,70}".prop_map(Value::VisibleString),
            proptest::collection::vec(any::<u8>(), 0..100).prop_map(Value::Domain),
        ]
    }

    proptest! {
        #[test]
        fn encode_decode_round_trips(v in any_value()) {
            let bytes = v.to_bytes();
            prop_assert_eq!(bytes.len(), v.encoded_len());
            prop_assert_eq!(Value::decode(v.data_type(), &bytes), Ok(v.clone()));
            if let Some(raw) = v.to_raw_bits() {
                prop_assert_eq!(Value::from_raw_bits(v.data_type(), raw), Some(v));
            }
        }

        #[test]
        fn decode_never_panics(t in 0usize..12, bytes in proptest::collection::vec(any::<u8>(), 0..20)) {
            let _ = Value::decode(DataType::ALL[t], &bytes);
        }
    }
}
