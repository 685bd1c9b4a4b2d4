//! A drive that presents the object dictionary of a device description
//! (`drive-sim drive --eds FILE`, `drive-sim up --eds FILE`): the objects of
//! a CiA 306-1 EDS, or of a DCF, read by [`protocol::eds::parse`] and turned
//! into a [`protocol::od::ObjectDictionary`] by [`from_eds`], served instead
//! of the built-in one ([`super::od::build`]). The drive's behaviour (the
//! CiA 402 state machine, the modes, the plant link) is the simulator's
//! (docs/ARCHITECTURE.md, "Processes"); only what the master reads and
//! writes over SDO, and what the PDOs map, comes from the file.
//!
//! Each entry of the file becomes an entry of the dictionary:
//! - data type: the CiA 301 basic types that [`DataType`] holds (BOOLEAN,
//!   INTEGER8..64, UNSIGNED8..64, REAL32, VISIBLE_STRING, DOMAIN). The others
//!   (REAL64, OCTET_STRING, UNICODE_STRING, TIME_*, the 24/40/48/56-bit
//!   integers, the complex types 0x0020..=0x003F and the types a file defines
//!   itself, 0x0040..=0x025F, CiA 301 Table 44) are left out and reported in
//!   [`EdsDictionary::skipped`], as is whatever the dictionary model cannot
//!   hold: a sub-index 0 of an ARRAY or RECORD that is not UNSIGNED8, ARRAY
//!   entries of another type than the array's first (CiA 301 §7.4.3);
//! - access: `ro`, `wo`, `rw`, `const`; `rwr` and `rww` (read and write, the
//!   value meant for a TPDO or from an RPDO) are read-write over SDO;
//! - the `PDOMapping` flag;
//! - value: a DCF's `ParameterValue` when given, else `DefaultValue`, else
//!   the zero of the type. It is also the entry's default, the value an NMT
//!   reset restores: a DCF describes a configured device, whose stored
//!   parameters are its configured values. Integers are decimal, `0x`
//!   hexadecimal or octal (leading 0), with `$NODEID` resolved for the node
//!   ([`protocol::eds::parse_number`]); see [`read_value`] for the rest;
//! - `LowLimit` / `HighLimit` as the range SDO writes are checked against,
//!   when they read as the type and hold the value; otherwise the limits are
//!   left out and that is reported.
//!
//! VAR and DOMAIN objects (object codes 7 and 2) become VAR objects; ARRAY
//! and RECORD keep their kind (sub-index 0 from the file, or the
//! dictionary's own "highest sub-index" when the file gives none).
//!
//! A value that does not read as its type is an error ([`FromEdsError`])
//! naming the line, the section (object and sub-index) and the key.
//!
//! The SDO write checks of such a drive are the built-in drive's
//! ([`super::od::Validator`]: the PDO rules, then [`super::od::DriveValidator`]
//! with the default profile), and they read the dictionary they guard:
//! - modes of operation (0x6060): only the modes the simulator runs
//!   ([`super::od::RUNNABLE_MODES`]) *and* the file's 0x6502 offers (every
//!   mode it runs when the file has no 0x6502); anything else is refused with
//!   SDO abort 0x06090030, so a file that offers profile position gets no
//!   profile position it cannot run, and one without CST gets no CST;
//! - homing method (0x6098): a method the file's 0x60E3 lists (the methods
//!   the simulator runs when the file has no 0x60E3); a listed method the
//!   simulator does not run ends in a homing error, as for the quirky
//!   profile ([`super::profile`]);
//! - no RTR rule (that is the quirky profile's, and the file replaces the
//!   profile: `--eds` and `--profile` exclude each other).
//!
//! The physics stays the configuration's (encoder counts per revolution,
//! peak torque); the rated torque, the unit of the ‰ torques, is the file's
//! 0x6076 (mN·m, CiA 402) when it has one, else the configuration's.
//! Entries whose type differs from the built-in drive's are served as the
//! file says, but the drive's own code reads them with its own type and falls
//! back to its defaults ([`compare_with_builtin`] lists them, the command
//! logs them).

use protocol::NodeId;
use protocol::eds::{self, Eds};
use protocol::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use std::fmt;
use std::path::Path;

/// A dictionary read from a device description, with what was left out.
#[derive(Debug, Clone, PartialEq)]
pub struct EdsDictionary {
    /// The dictionary the drive serves.
    pub od: ObjectDictionary,
    /// Entries (or their limits) left out, in (index, sub-index) order.
    pub skipped: Vec<Skipped>,
    /// A DCF's `[DeviceComissioning] NodeID`, when it has one.
    pub commissioned_node: Option<u8>,
}

/// What of an entry was left out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Left {
    /// The whole entry: the dictionary does not have it.
    Entry,
    /// Its `LowLimit` / `HighLimit`: the entry has no range.
    Limits,
}

/// An entry of the file the dictionary does not hold as written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// The index.
    pub index: u16,
    /// The sub-index.
    pub sub: u8,
    /// The line of its section.
    pub line: usize,
    /// The entry, or only its limits.
    pub left: Left,
    /// Why.
    pub reason: String,
}

impl fmt::Display for Skipped {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let what = match self.left {
            Left::Entry => "left out",
            Left::Limits => "limits left out",
        };
        write!(
            f,
            "line {}: 0x{:04X}:{}: {what}: {}",
            self.line, self.index, self.sub, self.reason
        )
    }
}

/// A value of the file that does not read as its type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FromEdsError {
    /// The line of the entry's section (1-based).
    pub line: usize,
    /// The section, e.g. `1018sub2` (the object's own for a VAR or a
    /// compact array).
    pub section: String,
    /// The key whose value does not read (`DefaultValue`, `ParameterValue`).
    pub key: String,
    /// The object.
    pub index: u16,
    /// The sub-index.
    pub sub: u8,
    /// What is wrong.
    pub problem: String,
}

impl fmt::Display for FromEdsError {
    /// As [`protocol::eds::EdsError`] spells it: `line N: [section] key: problem`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(f, "line {}: ", self.line)?;
        }
        if !self.section.is_empty() {
            write!(f, "[{}] ", self.section)?;
        }
        if !self.key.is_empty() {
            write!(f, "{}: ", self.key)?;
        }
        f.write_str(&self.problem)
    }
}

impl std::error::Error for FromEdsError {}

/// The dictionary of `eds` for `node` ($NODEID = `node`), see the module doc.
pub fn from_eds(eds: &Eds, node: NodeId) -> Result<EdsDictionary, FromEdsError> {
    let mut skipped = Vec::new();
    let mut b = ObjectDictionary::builder();
    for o in eds.objects.values() {
        let kind = match o.object_type {
            eds::VAR | eds::DOMAIN => ObjectKind::Var,
            eds::ARRAY => ObjectKind::Array,
            eds::RECORD => ObjectKind::Record,
            // the parser refuses other object codes; nothing to declare
            _ => continue,
        };
        let mut subs: Vec<(u8, &str, Entry)> = Vec::new();
        let mut array_type: Option<DataType> = None;
        for (&sub, e) in &o.entries {
            let skip = |reason: String| Skipped {
                index: o.index,
                sub,
                line: e.line,
                left: Left::Entry,
                reason,
            };
            let ty = match data_type(e.data_type) {
                Ok(t) => t,
                Err(reason) => {
                    skipped.push(skip(reason));
                    continue;
                }
            };
            // CiA 301 §7.4.3: sub-index 0 of an ARRAY or RECORD is the
            // highest sub-index, UNSIGNED8; an ARRAY's entries share a type.
            if kind != ObjectKind::Var && sub == 0 && ty != DataType::Unsigned8 {
                skipped.push(skip(format!(
                    "sub-index 0 of an ARRAY or RECORD must be UNSIGNED8, the file has {ty}"
                )));
                continue;
            }
            if kind == ObjectKind::Array && sub > 0 {
                match array_type {
                    None => array_type = Some(ty),
                    Some(first) if first != ty => {
                        skipped.push(skip(format!(
                            "an ARRAY's entries share one data type ({first}), this one is {ty}"
                        )));
                        continue;
                    }
                    Some(_) => {}
                }
            }
            let (entry, limits) = entry(o, sub, e, ty, node)?;
            if let Err(reason) = limits {
                skipped.push(Skipped {
                    left: Left::Limits,
                    ..skip(reason)
                });
            }
            subs.push((sub, e.name.as_str(), entry));
        }
        // a VAR whose entry was left out is not there at all; an ARRAY or
        // RECORD stays (with the dictionary's sub-index 0 if need be)
        if kind == ObjectKind::Var && subs.is_empty() {
            continue;
        }
        b = b.object(o.index, &o.name, kind, subs);
    }
    let od = b.build().map_err(|e| FromEdsError {
        line: 0,
        section: String::new(),
        key: String::new(),
        index: 0,
        sub: 0,
        problem: format!("the dictionary is inconsistent: {e}"),
    })?;
    Ok(EdsDictionary {
        od,
        skipped,
        commissioned_node: eds.commissioning.and_then(|c| c.node_id),
    })
}

/// Reads and converts the file at `path` for `node`; every error names the
/// file: `PATH: line N: [section] key: problem`.
pub fn load(path: &Path, node: NodeId) -> anyhow::Result<EdsDictionary> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("{}: cannot read the file: {e}", path.display()))?;
    let eds = eds::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    from_eds(&eds, node).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// How a dictionary from a file differs from the built-in drive's in what
/// the drive's own code uses.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Comparison {
    /// Entries both have, with another data type in the file: the drive's
    /// code reads them with its own type, fails, and uses its defaults.
    pub other_type: Vec<String>,
    /// Objects of the built-in drive the file does not have.
    pub absent: Vec<u16>,
}

/// Compares `od` with `builtin` (the built-in drive's dictionary).
pub fn compare_with_builtin(od: &ObjectDictionary, builtin: &ObjectDictionary) -> Comparison {
    let mut c = Comparison::default();
    for o in builtin.objects() {
        let Some(mine) = od.object(o.index()) else {
            c.absent.push(o.index().0);
            continue;
        };
        for (sub, e) in o.entries() {
            if let Some(m) = mine.entry(sub)
                && m.data_type() != e.data_type()
            {
                c.other_type.push(format!(
                    "0x{:04X}:{} is {} in the file, {} in the simulated drive",
                    o.index().0,
                    sub.0,
                    m.data_type(),
                    e.data_type()
                ));
            }
        }
    }
    c
}

/// The dictionary's type of a CiA 301 data type code, or why it has none.
fn data_type(code: u16) -> Result<DataType, String> {
    if let Some(t) = DataType::from_index(code) {
        return Ok(t);
    }
    let name = match code {
        0x000A => "OCTET_STRING",
        0x000B => "UNICODE_STRING",
        0x000C => "TIME_OF_DAY",
        0x000D => "TIME_DIFFERENCE",
        0x0010 => "INTEGER24",
        0x0011 => "REAL64",
        0x0012 => "INTEGER40",
        0x0013 => "INTEGER48",
        0x0014 => "INTEGER56",
        0x0016 => "UNSIGNED24",
        0x0018 => "UNSIGNED40",
        0x0019 => "UNSIGNED48",
        0x001A => "UNSIGNED56",
        0x0020..=0x003F => {
            return Err(format!(
                "data type {code:#06x} is one of CiA 301's complex types (0x0020..=0x003F), not a value type"
            ));
        }
        0x0040..=0x025F => {
            return Err(format!(
                "data type {code:#06x} is defined by the file (0x0040..=0x025F, CiA 301 Table 44); the simulated drive has only the basic types"
            ));
        }
        _ => return Err(format!("data type {code:#06x} is not a CiA 301 type")),
    };
    Err(format!(
        "{name} ({code:#06x}) is not a type of the simulated drive's dictionary"
    ))
}

/// The section an entry was written in: `XXXXsubYY` for a sub-object with a
/// section of its own, the object's for a VAR and a compact array's entries
/// (CiA 306-1 §4.5.2.3), which share the object's line.
fn section(o: &eds::Object, sub: u8, e: &eds::Entry) -> String {
    if matches!(o.object_type, eds::ARRAY | eds::RECORD) && e.line != o.line {
        format!("{:04X}sub{sub:X}", o.index)
    } else {
        format!("{:04X}", o.index)
    }
}

/// One entry: its dictionary entry, and `Err(reason)` when its limits were
/// left out.
fn entry(
    o: &eds::Object,
    sub: u8,
    e: &eds::Entry,
    ty: DataType,
    node: NodeId,
) -> Result<(Entry, Result<(), String>), FromEdsError> {
    let error = |key: &str, problem: String| FromEdsError {
        line: e.line,
        section: section(o, sub, e),
        key: key.to_owned(),
        index: o.index,
        sub,
        problem,
    };
    let access = match e.access_type.as_str() {
        "ro" => Access::Ro,
        "wo" => Access::Wo,
        // CiA 306-1: rwr / rww are read-write, the value meant to be read
        // by a TPDO / written by an RPDO; over SDO both are rw
        "rw" | "rwr" | "rww" => Access::Rw,
        "const" => Access::Const,
        other => {
            return Err(error(
                "AccessType",
                format!("{other:?} is none of ro, wo, rw, rwr, rww, const"),
            ));
        }
    };
    let value = match (given(&e.parameter_value), given(&e.default)) {
        (Some(t), _) => read_value(ty, t, node).map_err(|p| error("ParameterValue", p))?,
        (None, Some(t)) => read_value(ty, t, node).map_err(|p| error("DefaultValue", p))?,
        (None, None) => Value::zero(ty),
    };
    let mut out = Entry::new(value.clone()).access(access);
    if e.pdo_mapping {
        out = out.mappable();
    }
    let limits = match limits(ty, e, &value, node) {
        Ok(Some((min, max))) => {
            out = out.range(min, max);
            Ok(())
        }
        Ok(None) => Ok(()),
        Err(reason) => Err(reason),
    };
    Ok((out, limits))
}

/// A key's value when the file gives one that is not empty.
fn given(v: &Option<String>) -> Option<&str> {
    v.as_deref().filter(|t| !t.trim().is_empty())
}

/// The range of `LowLimit` / `HighLimit` (numeric types only); `Ok(None)`
/// without limits, `Err(reason)` when they are left out: one does not read
/// as the type, they are crossed, or the entry's value is outside them (the
/// dictionary holds no value outside its range).
fn limits(
    ty: DataType,
    e: &eds::Entry,
    value: &Value,
    node: NodeId,
) -> Result<Option<(Value, Value)>, String> {
    let (low, high) = (given(&e.low_limit), given(&e.high_limit));
    if low.is_none() && high.is_none() {
        return Ok(None);
    }
    if !ty.is_numeric() {
        return Err(format!(
            "{ty} has no order, LowLimit/HighLimit do not apply"
        ));
    }
    let (type_min, type_max) = bounds(ty);
    let read = |key: &str, t: Option<&str>, dflt: Value| match t {
        None => Ok(dflt),
        Some(t) => read_value(ty, t, node).map_err(|p| format!("{key}: {p}")),
    };
    let min = read("LowLimit", low, type_min)?;
    let max = read("HighLimit", high, type_max)?;
    if min.numeric_cmp(&max) == Some(std::cmp::Ordering::Greater) {
        return Err(format!("LowLimit {min} is above HighLimit {max}"));
    }
    let below = value.numeric_cmp(&min) == Some(std::cmp::Ordering::Less);
    let above = value.numeric_cmp(&max) == Some(std::cmp::Ordering::Greater);
    if below || above {
        return Err(format!("the value {value} is outside {min}..={max}"));
    }
    Ok(Some((min, max)))
}

/// The lowest and highest value of a numeric type.
fn bounds(ty: DataType) -> (Value, Value) {
    match ty {
        DataType::Integer8 => (Value::I8(i8::MIN), Value::I8(i8::MAX)),
        DataType::Integer16 => (Value::I16(i16::MIN), Value::I16(i16::MAX)),
        DataType::Integer32 => (Value::I32(i32::MIN), Value::I32(i32::MAX)),
        DataType::Integer64 => (Value::I64(i64::MIN), Value::I64(i64::MAX)),
        DataType::Unsigned8 => (Value::U8(0), Value::U8(u8::MAX)),
        DataType::Unsigned16 => (Value::U16(0), Value::U16(u16::MAX)),
        DataType::Unsigned32 => (Value::U32(0), Value::U32(u32::MAX)),
        DataType::Unsigned64 => (Value::U64(0), Value::U64(u64::MAX)),
        DataType::Real32 => (Value::F32(f32::NEG_INFINITY), Value::F32(f32::INFINITY)),
        DataType::Boolean | DataType::VisibleString | DataType::Domain => {
            (Value::zero(ty), Value::zero(ty))
        }
    }
}

/// A value of the file as a value of `ty`, `$NODEID` = `node`:
/// - integers: decimal (with a sign), `0x` hexadecimal or octal (leading
///   0), `$NODEID` ± a number; a hexadecimal value of a signed type may be
///   its two's complement bit pattern (`0xFFFF` = −1 for INTEGER16, as
///   python `canopen` reads it); out of the type's range is an error;
/// - BOOLEAN: 0 or 1 (also `true` / `false`);
/// - REAL32: a decimal number (`1.5`, `-2e3`; a leading 0 is not octal
///   here), or a `0x` hexadecimal IEEE 754 bit pattern (`0x3FC00000` =
///   1.5). CiA 306 gives values as numbers, and tools differ in how they
///   write a real's: some the decimal value, some its bits; both read;
/// - VISIBLE_STRING: the text as written (printable ASCII);
/// - DOMAIN: hexadecimal bytes (`0102AB`, white space and a `0x` allowed).
pub fn read_value(ty: DataType, text: &str, node: NodeId) -> Result<Value, String> {
    let t = text.trim();
    let fits = |v: i128, lo: i128, hi: i128| {
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!("{t:?} is outside {ty} ({lo}..={hi})"))
        }
    };
    // signed: the two's complement of a hexadecimal pattern of `bits` bits
    let signed = |bits: u32| -> Result<i128, String> {
        let (v, hex) = integer(t, node)?;
        let span = 1i128 << bits;
        let v = if hex && v >= span / 2 && v < span {
            v - span
        } else {
            v
        };
        fits(v, -span / 2, span / 2 - 1)
    };
    let unsigned = |bits: u32| -> Result<i128, String> {
        let (v, _) = integer(t, node)?;
        fits(v, 0, (1i128 << bits) - 1)
    };
    // `fits` has checked the range: the conversions below are exact
    Ok(match ty {
        DataType::Boolean => match t.to_ascii_lowercase().as_str() {
            "true" => Value::Bool(true),
            "false" => Value::Bool(false),
            _ => Value::Bool(fits(integer(t, node)?.0, 0, 1)? == 1),
        },
        DataType::Integer8 => Value::I8(signed(8)? as i8),
        DataType::Integer16 => Value::I16(signed(16)? as i16),
        DataType::Integer32 => Value::I32(signed(32)? as i32),
        DataType::Integer64 => Value::I64(signed(64)? as i64),
        DataType::Unsigned8 => Value::U8(unsigned(8)? as u8),
        DataType::Unsigned16 => Value::U16(unsigned(16)? as u16),
        DataType::Unsigned32 => Value::U32(unsigned(32)? as u32),
        DataType::Unsigned64 => Value::U64(unsigned(64)? as u64),
        DataType::Real32 => Value::F32(real32(t)?),
        DataType::VisibleString => {
            if let Some(c) = t.chars().find(|c| !(' '..='~').contains(c)) {
                return Err(format!(
                    "{t:?} is not a VISIBLE_STRING: {c:?} is not a printable ASCII character"
                ));
            }
            Value::VisibleString(t.to_owned())
        }
        DataType::Domain => Value::Domain(hex_bytes(t)?),
    })
}

/// An integer with its sign, and whether it was written in hexadecimal.
fn integer(t: &str, node: NodeId) -> Result<(i128, bool), String> {
    let (negative, body) = match t.strip_prefix('-') {
        Some(rest) => (true, rest.trim_start()),
        None => (false, t),
    };
    let v = eds::parse_number(body, Some(node.get()))
        .ok_or_else(|| format!("{t:?} is not a number"))?;
    let hex = !body.to_ascii_uppercase().contains("$NODEID")
        && (body.starts_with("0x") || body.starts_with("0X"));
    let v = i128::from(v);
    Ok((if negative { -v } else { v }, hex && !negative))
}

fn real32(t: &str) -> Result<f32, String> {
    if let Some(h) = t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        return u32::from_str_radix(h, 16)
            .map(f32::from_bits)
            .map_err(|_| format!("{t:?} is not a REAL32 bit pattern (8 hexadecimal digits)"));
    }
    t.parse::<f32>()
        .map_err(|_| format!("{t:?} is not a REAL32 (a decimal number or 0x and its bits)"))
}

fn hex_bytes(t: &str) -> Result<Vec<u8>, String> {
    let t = t
        .strip_prefix("0x")
        .or_else(|| t.strip_prefix("0X"))
        .unwrap_or(t);
    let digits: Vec<u8> = t.bytes().filter(|b| !b.is_ascii_whitespace()).collect();
    if !digits.len().is_multiple_of(2) {
        return Err(format!(
            "{t:?} is not a DOMAIN: an odd number of hexadecimal digits"
        ));
    }
    digits
        .chunks(2)
        .map(|p| {
            std::str::from_utf8(p)
                .ok()
                .and_then(|s| u8::from_str_radix(s, 16).ok())
                .ok_or_else(|| format!("{t:?} is not a DOMAIN: not hexadecimal bytes"))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::drive::od;
    use protocol::od::AcceptAll;
    use protocol::sdo::SdoAbort;
    use protocol::{Index, SubIndex};

    fn n(node: u8) -> NodeId {
        NodeId::new(node).unwrap()
    }

    fn own_eds() -> Eds {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/",
            "eds/drive-sim.eds"
        ))
        .unwrap();
        eds::parse(&text).unwrap()
    }

    /// The committed EDS read back gives the built-in dictionary: every
    /// object with its kind and name, every entry with its type, access,
    /// mapping flag and value ($NODEID COB-IDs and serial number resolved
    /// for nodes 1 and 2).
    #[test]
    fn the_own_eds_reads_back_as_the_built_in_dictionary() {
        let cfg = Config::default_config();
        let file = own_eds();
        for node in [1u8, 2] {
            let built = od::build(n(node), &cfg);
            let got = from_eds(&file, n(node)).unwrap();
            assert_eq!(got.skipped, [], "node {node}");
            assert_eq!(got.od.objects().count(), built.objects().count());
            for o in built.objects() {
                let i = o.index();
                let mine = got.od.object(i).unwrap_or_else(|| panic!("{i} missing"));
                assert_eq!(mine.kind(), o.kind(), "{i}");
                assert_eq!(mine.name(), o.name(), "{i}");
                assert_eq!(
                    mine.entries().count(),
                    o.entries().count(),
                    "{i}: sub-indices"
                );
                for (sub, e) in o.entries() {
                    let what = format!("node {node} {i}:{}", sub.0);
                    let m = mine.entry(sub).unwrap_or_else(|| panic!("{what} missing"));
                    assert_eq!(m.data_type(), e.data_type(), "{what}");
                    assert_eq!(m.access_rights(), e.access_rights(), "{what}");
                    assert_eq!(m.pdo_mappable(), e.pdo_mappable(), "{what}");
                    assert_eq!(m.value(), e.value(), "{what}");
                    assert_eq!(m.default_value(), e.default_value(), "{what}");
                }
            }
            assert_eq!(
                got.od.get_u32(Index(0x1800), SubIndex(1)),
                built.get_u32(Index(0x1800), SubIndex(1))
            );
            assert_eq!(
                got.od.get_u32(Index(0x1400), SubIndex(1)).unwrap() & 0x7FF,
                0x200 + u32::from(node),
                "RPDO1 COB-ID with $NODEID"
            );
            let c = compare_with_builtin(&got.od, &built);
            assert_eq!(c, Comparison::default());
        }
    }

    /// A small description with the quirks of real files.
    const FIXTURE: &str = "\
[FileInfo]
FileName=quirks.dcf
[DeviceInfo]
VendorNumber=0x1234
[MandatoryObjects]
SupportedObjects=3
1=0x1000
2=0x1001
3=0x1018
[OptionalObjects]
SupportedObjects=1
1=0x1800
[ManufacturerObjects]
SupportedObjects=7
1=0x2000
2=0x2001
3=0x2002
4=0x2003
5=0x2004
6=0x2005
7=0x2006
[1000]
ParameterName=Device type
ObjectType=0x7
DataType=0x0007
AccessType=const
DefaultValue=0x00020192
[1001]
ParameterName=Error register
ObjectType=0x7
DataType=0x0005
AccessType=ro
PDOMapping=1
[1018]
ParameterName=Identity object
ObjectType=0x9
SubNumber=3
[1018sub0]
ParameterName=Highest sub-index supported
DataType=0x0005
AccessType=ro
DefaultValue=2
[1018sub1]
ParameterName=Vendor-ID
DataType=0x0007
AccessType=ro
DefaultValue=0x1234
[1018sub2]
ParameterName=Product code
DataType=0x0007
AccessType=ro
DefaultValue=0x10
ParameterValue=0x20
[1800]
ParameterName=TPDO1 communication parameter
ObjectType=0x9
SubNumber=3
[1800sub0]
ParameterName=Highest sub-index supported
DataType=0x0005
AccessType=ro
DefaultValue=2
[1800sub1]
ParameterName=COB-ID
DataType=0x0007
AccessType=rw
DefaultValue=$NODEID+0x180
[1800sub2]
ParameterName=Transmission type
DataType=0x0005
AccessType=rw
DefaultValue=0376
[2000]
ParameterName=A type of the file's own
ObjectType=0x7
DataType=0x0040
AccessType=rw
DefaultValue=0
[2001]
ParameterName=Offset
ObjectType=0x7
DataType=0x0003
AccessType=rww
DefaultValue=0xFFFF
LowLimit=-100
HighLimit=100
PDOMapping=1
[2002]
ParameterName=Gain as bits
ObjectType=0x7
DataType=0x0008
AccessType=rw
DefaultValue=0x3FC00000
[2003]
ParameterName=Gain as a number
ObjectType=0x7
DataType=0x0008
AccessType=rw
DefaultValue=-1.5
[2004]
ParameterName=Bytes
ObjectType=0x2
DataType=0x000F
AccessType=rw
DefaultValue=0102AB
[2005]
ParameterName=Name
ObjectType=0x7
DataType=0x0009
AccessType=ro
DefaultValue=A drive
[2006]
ParameterName=Limited but zero
ObjectType=0x7
DataType=0x0005
AccessType=rwr
LowLimit=5
HighLimit=9
[DeviceComissioning]
NodeID=3
";

    fn line_of(text: &str, header: &str) -> usize {
        text.lines().position(|l| l == header).unwrap() + 1
    }

    #[test]
    fn a_description_with_quirks_reads_and_reports_what_it_leaves_out() {
        let file = eds::parse(FIXTURE).unwrap();
        let got = from_eds(&file, n(3)).unwrap();
        let od = &got.od;
        assert_eq!(got.commissioned_node, Some(3));
        // the DCF's configured value wins over the default, and stays after
        // an NMT reset (it is the entry's default too)
        assert_eq!(od.get_u32(Index(0x1018), SubIndex(2)), Ok(0x20));
        let e = od.entry(Index(0x1018), SubIndex(2)).unwrap();
        assert_eq!(e.default_value(), &Value::U32(0x20));
        // a RECORD with SubNumber: its own sub-index 0
        let id = od.object(Index(0x1018)).unwrap();
        assert_eq!(id.kind(), ObjectKind::Record);
        assert_eq!(id.entries().count(), 3);
        assert_eq!(od.get_u8(Index(0x1018), SubIndex(0)), Ok(2));
        assert_eq!(
            id.entry(SubIndex(0)).unwrap().access_rights(),
            Access::Ro,
            "as the file says"
        );
        // $NODEID+0x180 for node 3; octal 0376 = 254
        assert_eq!(od.get_u32(Index(0x1800), SubIndex(1)), Ok(0x183));
        assert_eq!(od.get_u8(Index(0x1800), SubIndex(2)), Ok(254));
        // a missing default is the zero of the type
        assert_eq!(od.get_u8(Index(0x1001), SubIndex(0)), Ok(0));
        let er = od.entry(Index(0x1001), SubIndex(0)).unwrap();
        assert!(er.pdo_mappable() && er.access_rights() == Access::Ro);
        assert_eq!(
            od.entry(Index(0x1000), SubIndex(0))
                .unwrap()
                .access_rights(),
            Access::Const
        );
        // two's complement hexadecimal, limits as the SDO range, rww = rw
        assert_eq!(od.get_i16(Index(0x2001), SubIndex(0)), Ok(-1));
        let off = od.entry(Index(0x2001), SubIndex(0)).unwrap();
        assert_eq!(off.access_rights(), Access::Rw);
        assert!(off.pdo_mappable());
        assert_eq!(
            (off.min(), off.max()),
            (Some(&Value::I16(-100)), Some(&Value::I16(100)))
        );
        let mut od2 = od.clone();
        assert_eq!(
            od2.sdo_write(
                Index(0x2001),
                SubIndex(0),
                &101i16.to_le_bytes(),
                &mut AcceptAll
            ),
            Err(SdoAbort::ValueTooHigh)
        );
        assert!(
            od2.sdo_write(
                Index(0x2001),
                SubIndex(0),
                &(-100i16).to_le_bytes(),
                &mut AcceptAll
            )
            .is_ok()
        );
        // REAL32 as bits and as a number
        assert_eq!(od.get_f32(Index(0x2002), SubIndex(0)), Ok(1.5));
        assert_eq!(od.get_f32(Index(0x2003), SubIndex(0)), Ok(-1.5));
        // a DOMAIN object is a VAR holding bytes
        assert_eq!(od.object(Index(0x2004)).unwrap().kind(), ObjectKind::Var);
        assert_eq!(
            od.get::<Vec<u8>>(Index(0x2004), SubIndex(0)),
            Ok(vec![0x01, 0x02, 0xAB])
        );
        assert_eq!(
            od.get::<String>(Index(0x2005), SubIndex(0)).as_deref(),
            Ok("A drive")
        );
        // left out: the file's own type (the whole object), and the limits
        // 5..=9 that do not hold the value 0
        assert!(od.object(Index(0x2000)).is_none());
        assert_eq!(got.skipped.len(), 2, "{:#?}", got.skipped);
        let s = &got.skipped[0];
        assert_eq!(
            (s.index, s.sub, s.left, s.line),
            (0x2000, 0, Left::Entry, line_of(FIXTURE, "[2000]"))
        );
        assert!(s.reason.contains("defined by the file"), "{s}");
        let s = &got.skipped[1];
        assert_eq!((s.index, s.left), (0x2006, Left::Limits), "{s}");
        assert!(s.to_string().contains("outside 0x05..=0x09"), "{s}");
        let z = od.entry(Index(0x2006), SubIndex(0)).unwrap();
        assert_eq!((z.min(), z.max()), (None, None));
        assert_eq!(z.access_rights(), Access::Rw, "rwr = rw");
    }

    #[test]
    fn a_value_that_does_not_read_is_an_error_with_its_line() {
        for (from, to, section, key) in [
            (
                "DefaultValue=0376",
                "DefaultValue=0x1FF",
                "1800sub2",
                "DefaultValue",
            ),
            (
                "ParameterValue=0x20",
                "ParameterValue=twenty",
                "1018sub2",
                "ParameterValue",
            ),
            (
                "DefaultValue=0xFFFF",
                "DefaultValue=40000",
                "2001",
                "DefaultValue",
            ),
            (
                "DefaultValue=-1.5",
                "DefaultValue=1,5",
                "2003",
                "DefaultValue",
            ),
            (
                "DefaultValue=0102AB",
                "DefaultValue=0102A",
                "2004",
                "DefaultValue",
            ),
        ] {
            let text = FIXTURE.replace(from, to);
            let err = from_eds(&eds::parse(&text).unwrap(), n(1)).unwrap_err();
            let what = format!("{to}: {err}");
            assert_eq!(err.line, line_of(&text, &format!("[{section}]")), "{what}");
            assert_eq!(
                (err.section.as_str(), err.key.as_str()),
                (section, key),
                "{what}"
            );
            assert!(
                err.to_string()
                    .starts_with(&format!("line {}: [{section}] {key}: ", err.line)),
                "{what}"
            );
        }
        let err = from_eds(
            &eds::parse(&FIXTURE.replace("DefaultValue=0376", "DefaultValue=0x1FF")).unwrap(),
            n(1),
        )
        .unwrap_err();
        assert_eq!((err.index, err.sub), (0x1800, 2));
        assert!(err.problem.contains("outside UNSIGNED8"), "{err}");
    }

    #[test]
    fn values_of_every_type_read() {
        let node = n(5);
        let r = |ty, t: &str| read_value(ty, t, node);
        assert_eq!(r(DataType::Boolean, "1"), Ok(Value::Bool(true)));
        assert_eq!(r(DataType::Boolean, "FALSE"), Ok(Value::Bool(false)));
        assert!(r(DataType::Boolean, "2").is_err());
        assert_eq!(r(DataType::Integer8, "-128"), Ok(Value::I8(-128)));
        assert_eq!(r(DataType::Integer8, "0x80"), Ok(Value::I8(-128)));
        assert!(r(DataType::Integer8, "128").is_err());
        assert!(r(DataType::Integer8, "0x100").is_err());
        assert_eq!(
            r(DataType::Integer32, "0x80000000"),
            Ok(Value::I32(i32::MIN))
        );
        assert_eq!(
            r(DataType::Integer64, "0xFFFFFFFFFFFFFFF6"),
            Ok(Value::I64(-10))
        );
        assert_eq!(r(DataType::Unsigned16, "010"), Ok(Value::U16(8)));
        assert!(r(DataType::Unsigned16, "-1").is_err());
        assert_eq!(
            r(DataType::Unsigned32, "$NODEID+0x80000200"),
            Ok(Value::U32(0x8000_0205))
        );
        assert_eq!(
            r(DataType::Unsigned32, "0x200+$NODEID"),
            Ok(Value::U32(0x205))
        );
        assert_eq!(
            r(DataType::Unsigned64, "0xFFFFFFFFFFFFFFFF"),
            Ok(Value::U64(u64::MAX))
        );
        assert_eq!(r(DataType::Real32, "5.200000"), Ok(Value::F32(5.2)));
        assert_eq!(
            r(DataType::Real32, "010"),
            Ok(Value::F32(10.0)),
            "not octal"
        );
        assert!(r(DataType::Real32, "0x1FFFFFFFF").is_err());
        assert_eq!(
            r(DataType::Domain, "0x01 02"),
            Ok(Value::Domain(vec![1, 2]))
        );
        assert!(r(DataType::VisibleString, "caf\u{e9}").is_err());
        for code in [0x000A, 0x0011, 0x0023, 0x0040, 0x025F, 0x0300, 0x0000] {
            assert!(data_type(code).is_err(), "{code:#x}");
        }
    }

    /// The drive's SDO checks read the file's dictionary: 0x6502 without
    /// CST refuses CST, a mode the drive does not run stays refused though
    /// 0x6502 offers it, 0x60E3 lists the homing methods; without 0x6502
    /// and 0x60E3, what the drive runs.
    #[test]
    fn the_drive_checks_read_the_files_modes_and_methods() {
        use crate::drive::od::DriveValidator;
        use protocol::od::WriteValidator;
        let with = format!(
            "{FIXTURE}[6502]\nParameterName=Supported drive modes\nDataType=0x0007\n\
             AccessType=ro\nDefaultValue=0xA5\n\
             [60E3]\nParameterName=Supported homing methods\nObjectType=0x8\n\
             [60E3sub0]\nParameterName=Number\nDataType=0x0005\nAccessType=ro\nDefaultValue=2\n\
             [60E3sub1]\nParameterName=Method 1\nDataType=0x0002\nAccessType=ro\nDefaultValue=1\n\
             [60E3sub2]\nParameterName=Method 2\nDataType=0x0002\nAccessType=ro\nDefaultValue=37\n"
        );
        let mut v = DriveValidator::default();
        let mut check = |od: &ObjectDictionary, index: u16, m: i8| {
            v.validate(od, Index(index), SubIndex(0), &Value::I8(m))
                .is_ok()
        };
        let od = from_eds(&eds::parse(&with).unwrap(), n(1)).unwrap().od;
        // 0xA5: profile position (1, not run), profile velocity, homing, CSP
        let modes: Vec<i8> = (-1..=11).filter(|m| check(&od, 0x6060, *m)).collect();
        assert_eq!(modes, [0, 3, 6, 8]);
        let methods: Vec<i8> = (0..=40).filter(|m| check(&od, 0x6098, *m)).collect();
        assert_eq!(methods, [1, 37]);
        let bare = from_eds(&eds::parse(FIXTURE).unwrap(), n(1)).unwrap().od;
        let modes: Vec<i8> = (-1..=11).filter(|m| check(&bare, 0x6060, *m)).collect();
        assert_eq!(modes, od::RUNNABLE_MODES);
        let methods: Vec<i8> = (0..=40).filter(|m| check(&bare, 0x6098, *m)).collect();
        assert_eq!(methods, od::HOMING_METHODS);
    }

    /// A third-party file, where the CI machine has it (`shared/` beside the
    /// checkout, see its README); skipped with a message elsewhere.
    fn third_party(name: &str) -> Option<Eds> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/fixtures/eds")
            .join(name);
        match std::fs::read_to_string(&path) {
            Ok(text) => Some(eds::parse(&text).unwrap()),
            Err(e) => {
                println!("skipped: {} is not here ({e})", path.display());
                None
            }
        }
    }

    #[test]
    fn third_party_descriptions_read() {
        if let Some(file) = third_party("ros2-canopen-cia402-slave.eds") {
            let got = from_eds(&file, n(3)).unwrap();
            let od = &got.od;
            let subs: Vec<u8> = od
                .object(Index(0x1400))
                .unwrap()
                .entries()
                .map(|(s, _)| s.0)
                .collect();
            assert_eq!(subs, [0, 1, 2], "RPDO1 communication: sub-indices 0..=2");
            assert_eq!(od.get_u32(Index(0x1400), SubIndex(1)), Ok(0x8000_0203));
            assert!(od.object(Index(0x6071)).is_none(), "no target torque");
            assert_eq!(od.get_i32(Index(0x607D), SubIndex(1)), Ok(i32::MIN));
            assert_eq!(od.get_u32(Index(0x6502), SubIndex(0)), Ok(0xA5));
            let cw = od.entry(Index(0x6040), SubIndex(0)).unwrap();
            assert!(cw.pdo_mappable() && cw.access_rights() == Access::Rw);
            // 0x1023 OS command: its OCTET_STRING entries left out
            let left: Vec<(u16, u8)> = got
                .skipped
                .iter()
                .filter(|s| s.left == Left::Entry)
                .map(|s| (s.index, s.sub))
                .collect();
            assert_eq!(left, [(0x1023, 1), (0x1023, 3)], "{:#?}", got.skipped);
            assert!(got.skipped[0].reason.contains("OCTET_STRING"));
            let c = compare_with_builtin(od, &od::build(n(3), &Config::default_config()));
            assert!(c.absent.contains(&0x6071) && c.absent.contains(&0x60B8));
        }
        if let Some(file) = third_party("python-canopen-sample.eds") {
            let got = from_eds(&file, n(2)).unwrap();
            let left: Vec<(u16, u8, Left)> = got
                .skipped
                .iter()
                .map(|s| (s.index, s.sub, s.left))
                .collect();
            assert!(left.contains(&(0x2020, 0, Left::Entry)), "{left:?}");
            // INTEGER64 limits as two's complement bit patterns
            let e = got.od.entry(Index(0x3040), SubIndex(0)).unwrap();
            assert_eq!(
                (e.min(), e.max()),
                (Some(&Value::I64(-10)), Some(&Value::I64(10)))
            );
            // a DCF-style ParameterValue on a REAL32
            assert_eq!(got.od.get_f32(Index(0x3002), SubIndex(0)), Ok(5.2));
        }
    }
}
