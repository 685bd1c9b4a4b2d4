//! Device configuration files (CiA 306-1 §4.7): a DCF is the device's EDS
//! with the values configured at one node — a `ParameterValue=` in the
//! section of every configured entry — and a `[DeviceComissioning]` section
//! naming the node. Free of I/O: [`write`] takes the EDS's text and gives
//! the DCF's.
//!
//! The EDS's text is kept as it is (its comments, its key order, keys this
//! crate does not read): only `ParameterValue` lines of configured entries
//! are replaced or added, at the end of their sections, and
//! `[DeviceComissioning]` is replaced or appended. Does not do: values for
//! the entries of a compact array (CompactSubObj, §4.5.2.3), which have no
//! section of their own ([`DcfError::BadValue`] names the entry).
//!
//! Values are written as [`format_value`] spells them: unsigned integers in
//! `0x` hexadecimal, signed ones in decimal, REAL32 and REAL64 as the `0x`
//! hexadecimal of their IEEE 754 bit pattern (CiA 306-1 spells numeric
//! values as integers — decimal, `0x` hexadecimal or octal — and gives no
//! syntax for fractions; Lely's `dcfchk` and lely-core read REAL values that
//! way, python canopen 2.4.1 reads only decimal fractions and keeps the
//! string), VISIBLE_STRING as its text, OCTET_STRING and DOMAIN as hex digits.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use crate::eds::{self, Eds, type_bits};

/// The `[DeviceComissioning]` of a DCF (CiA 306-1 §4.7.2).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Comissioning {
    /// `NodeID`.
    pub node_id: u8,
    /// `NodeName`.
    pub node_name: String,
    /// `Baudrate`, kbit/s.
    pub baudrate_kbps: u32,
}

/// Why a DCF could not be written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DcfError {
    /// A configured entry is not in the EDS.
    NotInEds {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// A configured value does not fit the entry's data type.
    BadValue {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// What is wrong.
        problem: String,
    },
}

impl std::fmt::Display for DcfError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DcfError::NotInEds { index, sub } => {
                write!(f, "{index:#06x}:{sub} was configured but is not in the EDS")
            }
            DcfError::BadValue {
                index,
                sub,
                problem,
            } => write!(f, "{index:#06x}:{sub}: {problem}"),
        }
    }
}

impl std::error::Error for DcfError {}

/// A value's bytes (little-endian, CiA 301 §7.1.6) as a DCF writes it for
/// `data_type` (see the module doc); `None` when the length does not fit a
/// fixed-length type.
pub fn format_value(data_type: u16, bytes: &[u8]) -> Option<String> {
    if let Some(bits) = type_bits(data_type) {
        if bytes.len() * 8 != bits as usize {
            return None;
        }
        let mut raw = [0u8; 8];
        raw[..bytes.len()].copy_from_slice(bytes);
        let u = u64::from_le_bytes(raw);
        return Some(match data_type {
            // INTEGER8..64 (and 24, 40, 48, 56): sign-extended, decimal
            0x0002..=0x0004 | 0x0010 | 0x0012..=0x0015 => {
                let shift = 64 - bits;
                (((u << shift) as i64) >> shift).to_string()
            }
            // BOOLEAN
            0x0001 => u.to_string(),
            // REAL32, REAL64: the bit pattern
            0x0008 => format!("0x{u:08X}"),
            0x0011 => format!("0x{u:016X}"),
            _ => format!("0x{u:X}"),
        });
    }
    Some(match data_type {
        // a string an INI line can hold as it is (see `write`'s check)
        0x0009 => std::str::from_utf8(bytes).ok()?.to_owned(),
        _ => bytes.iter().fold(String::new(), |mut s, b| {
            let _ = write!(s, "{b:02X}");
            s
        }),
    })
}

/// The DCF of the EDS `eds_text` (parsed as `eds`) with `values` — the
/// configured bytes of each (index, sub-index) — and `comissioning`.
pub fn write(
    eds_text: &str,
    eds: &Eds,
    values: &BTreeMap<(u16, u8), Vec<u8>>,
    comissioning: &Comissioning,
) -> Result<String, DcfError> {
    // Each configured entry's text, by the (lower-case) section it goes to.
    let mut by_section: BTreeMap<String, (u16, u8, String)> = BTreeMap::new();
    let sections = section_names(eds_text);
    for (&(index, sub), bytes) in values {
        let entry = eds
            .entry(index, sub)
            .ok_or(DcfError::NotInEds { index, sub })?;
        let text = format_value(entry.data_type, bytes)
            .filter(|t| ini_safe(t))
            .ok_or_else(|| DcfError::BadValue {
                index,
                sub,
                problem: format!(
                    "{} bytes for data type {:#06x} ({}), or a text an INI line cannot hold \
                     (not UTF-8, a control character, \" ;\", spaces at either end)",
                    bytes.len(),
                    entry.data_type,
                    entry.name
                ),
            })?;
        let var = format!("{index:04x}");
        let is_var = eds
            .objects
            .get(&index)
            .is_some_and(|o| matches!(o.object_type, eds::VAR | eds::DOMAIN))
            && sub == 0
            && sections.contains(&var);
        if is_var {
            by_section.insert(var, (index, sub, text));
        } else if let Some(name) = sections
            .iter()
            .find(|s| sub_section_is(s, index, sub))
            .cloned()
        {
            by_section.insert(name, (index, sub, text));
        } else if sections.contains(&var) {
            return Err(DcfError::BadValue {
                index,
                sub,
                problem: "an entry of a compact array (CompactSubObj): it has no section \
                          of its own for a ParameterValue; not written"
                    .into(),
            });
        } else {
            return Err(DcfError::NotInEds { index, sub });
        }
    }
    let mut out = String::with_capacity(eds_text.len() + 64 * values.len());
    let mut current: Option<String> = None;
    let mut skipping = false;
    let mut pending: Vec<String> = Vec::new();
    let flush = |out: &mut String, current: &Option<String>, pending: &mut Vec<String>| {
        if let Some((_, _, v)) = current.as_ref().and_then(|c| by_section.get(c)) {
            let _ = writeln!(out, "ParameterValue={v}");
        }
        // blank lines and comments after the last key stay after it
        for l in pending.drain(..) {
            out.push_str(&l);
            out.push('\n');
        }
    };
    for raw in eds_text.lines() {
        let t = raw.trim();
        if let Some(name) = t.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
            flush(&mut out, &current, &mut pending);
            let lower = name.trim().to_ascii_lowercase();
            skipping = lower == "devicecomissioning";
            current = Some(lower);
            if skipping {
                continue;
            }
            out.push_str(raw);
            out.push('\n');
            continue;
        }
        if skipping {
            continue;
        }
        // Every ParameterValue of the input goes: the DCF says what was
        // configured now (an input that is a DCF of another node keeps none
        // of its values); the configured ones are written at the sections' end.
        let key = t
            .split_once('=')
            .map(|(k, _)| k.trim().to_ascii_lowercase());
        if key.as_deref() == Some("parametervalue") {
            continue;
        }
        if t.is_empty() || t.starts_with(';') {
            pending.push(raw.to_owned());
            continue;
        }
        for l in pending.drain(..) {
            out.push_str(&l);
            out.push('\n');
        }
        out.push_str(raw);
        out.push('\n');
    }
    flush(&mut out, &current, &mut pending);
    // one blank line before the sections appended
    while out.ends_with("\n\n") {
        out.pop();
    }
    out.push('\n');
    let name: String = comissioning
        .node_name
        .chars()
        .map(|c| if c.is_control() || c == ';' { ' ' } else { c })
        .collect();
    let _ = write!(
        out,
        "[DeviceComissioning]\nNodeID={}\nNodeName={}\nBaudrate={}\n",
        comissioning.node_id,
        name.trim(),
        comissioning.baudrate_kbps
    );
    Ok(out)
}

/// Whether a value's text reads back the same from an INI line: no control
/// character (a newline would start a new line or section), no ` ;` (the
/// rest would be a comment), no space at either end (trimmed when read).
fn ini_safe(t: &str) -> bool {
    !t.chars().any(char::is_control) && !t.contains(" ;") && t.trim() == t
}

/// The text's section names, lower case.
fn section_names(text: &str) -> BTreeSet<String> {
    text.lines()
        .filter_map(|l| {
            let t = l.trim();
            t.strip_prefix('[')
                .and_then(|r| r.strip_suffix(']'))
                .map(|n| n.trim().to_ascii_lowercase())
        })
        .collect()
}

/// Whether a lower-case section name is `XXXXsubYY` of (index, sub) (the
/// sub-index in hexadecimal, with or without a leading zero).
fn sub_section_is(name: &str, index: u16, sub: u8) -> bool {
    let Some((i, s)) = name.split_once("sub") else {
        return false;
    };
    u16::from_str_radix(i, 16).ok() == Some(index) && u8::from_str_radix(s, 16).ok() == Some(sub)
}

#[cfg(test)]
mod tests {
    use super::*;

    const EDS: &str = "\
[DeviceInfo]
ProductName=Test drive

[OptionalObjects]
SupportedObjects=4
1=0x1017
2=0x1400
3=0x1F80
4=0x2001

; the heartbeat
[1017]
ParameterName=Producer heartbeat time
ObjectType=0x7
DataType=0x0006
AccessType=rw
DefaultValue=0
ParameterValue=5

[1400]
ParameterName=RPDO1 communication
ObjectType=0x9
SubNumber=2

[1400sub0]
ParameterName=Highest sub-index
ObjectType=0x7
DataType=0x0005
AccessType=ro
DefaultValue=1

[1400sub1]
ParameterName=COB-ID
ObjectType=0x7
DataType=0x0007
AccessType=rw
DefaultValue=$NODEID+0x200

[1F80]
ParameterName=Signed thing
ObjectType=0x7
DataType=0x0004
AccessType=rw
DefaultValue=0

[2001]
ParameterName=Gain
ObjectType=0x7
DataType=0x0008
AccessType=rw
DefaultValue=0x3F000000

[DeviceComissioning]
NodeID=9
";

    fn values() -> BTreeMap<(u16, u8), Vec<u8>> {
        BTreeMap::from([
            ((0x1017, 0), 100u16.to_le_bytes().to_vec()),
            ((0x1400, 1), 0x0000_0202u32.to_le_bytes().to_vec()),
            ((0x1F80, 0), (-7i32).to_le_bytes().to_vec()),
            ((0x2001, 0), 1.25f32.to_le_bytes().to_vec()),
        ])
    }

    fn comm() -> Comissioning {
        Comissioning {
            node_id: 2,
            node_name: "leg 2".into(),
            baudrate_kbps: 500,
        }
    }

    #[test]
    fn a_dcf_is_the_eds_with_parameter_values_and_its_comissioning() {
        let e = eds::parse(EDS).unwrap();
        let dcf = write(EDS, &e, &values(), &comm()).unwrap();
        let expected = EDS
            .replace(
                "DefaultValue=0\nParameterValue=5\n",
                "DefaultValue=0\nParameterValue=0x64\n",
            )
            .replace(
                "DefaultValue=$NODEID+0x200\n",
                "DefaultValue=$NODEID+0x200\nParameterValue=0x202\n",
            )
            .replace(
                "DataType=0x0004\nAccessType=rw\nDefaultValue=0\n",
                "DataType=0x0004\nAccessType=rw\nDefaultValue=0\nParameterValue=-7\n",
            )
            .replace(
                "DefaultValue=0x3F000000\n",
                "DefaultValue=0x3F000000\nParameterValue=0x3FA00000\n",
            )
            .replace(
                "[DeviceComissioning]\nNodeID=9\n",
                "[DeviceComissioning]\nNodeID=2\nNodeName=leg 2\nBaudrate=500\n",
            );
        assert_eq!(dcf, expected);
        // and it reads back: the values and the node as written
        let back = eds::parse(&dcf).unwrap();
        assert_eq!(
            back.entry(0x1017, 0).unwrap().parameter_value.as_deref(),
            Some("0x64")
        );
        assert_eq!(
            back.entry(0x1F80, 0).unwrap().parameter_value.as_deref(),
            Some("-7")
        );
        assert_eq!(back.entry(0x1400, 0).unwrap().parameter_value, None);
        assert_eq!(back.commissioning.unwrap().node_id, Some(2));
    }

    #[test]
    fn an_input_dcfs_values_do_not_carry_over() {
        let e = eds::parse(EDS).unwrap();
        let only = BTreeMap::from([((0x1F80, 0), 3i32.to_le_bytes().to_vec())]);
        let dcf = write(EDS, &e, &only, &comm()).unwrap();
        // 0x1017's ParameterValue=5 of the input is not configured now
        assert_eq!(dcf.matches("ParameterValue=").count(), 1, "{dcf}");
        assert!(dcf.contains("ParameterValue=3\n"), "{dcf}");
        let mut c = comm();
        c.node_name = "leg\n[1000];x".into();
        let dcf = write(EDS, &e, &only, &c).unwrap();
        assert!(dcf.contains("NodeName=leg [1000] x\n"), "{dcf}");
    }

    #[test]
    fn an_entry_not_in_the_eds_or_of_the_wrong_size_is_refused() {
        let e = eds::parse(EDS).unwrap();
        let mut v = values();
        v.insert((0x1400, 5), vec![100, 0]);
        assert_eq!(
            write(EDS, &e, &v, &comm()),
            Err(DcfError::NotInEds {
                index: 0x1400,
                sub: 5
            })
        );
        let mut v = values();
        v.insert((0x1017, 0), vec![1, 2, 3, 4]);
        let err = write(EDS, &e, &v, &comm()).unwrap_err();
        assert!(
            err.to_string().contains("4 bytes for data type 0x0006"),
            "{err}"
        );
    }

    #[test]
    fn values_are_spelled_by_type() {
        assert_eq!(
            format_value(0x0007, &[0x82, 0x01, 0, 0]).as_deref(),
            Some("0x182")
        );
        assert_eq!(format_value(0x0003, &[0xFE, 0xFF]).as_deref(), Some("-2"));
        assert_eq!(format_value(0x0002, &[0x80]).as_deref(), Some("-128"));
        assert_eq!(
            format_value(0x0010, &[0xFF, 0xFF, 0xFF]).as_deref(),
            Some("-1")
        );
        assert_eq!(
            format_value(0x0008, &0.5f32.to_le_bytes()).as_deref(),
            Some("0x3F000000")
        );
        assert_eq!(
            format_value(0x0011, &1.0f64.to_le_bytes()).as_deref(),
            Some("0x3FF0000000000000")
        );
        assert_eq!(format_value(0x0009, b"leg").as_deref(), Some("leg"));
        assert_eq!(format_value(0x000A, &[1, 0xAB]).as_deref(), Some("01AB"));
        assert_eq!(format_value(0x0006, &[1]), None);
        assert_eq!(format_value(0x0009, &[0xFF]), None);
        assert!(!ini_safe("a\n[1000]") && !ini_safe("x ;y") && !ini_safe(" x") && ini_safe("x;y"));
    }

    #[test]
    fn a_compact_arrays_entries_are_refused_by_name() {
        let text = "\
[OptionalObjects]
SupportedObjects=1
1=0x1016

[1016]
ParameterName=Consumer heartbeat time
ObjectType=0x8
DataType=0x0007
AccessType=rw
CompactSubObj=2
";
        let e = eds::parse(text).unwrap();
        let v = BTreeMap::from([((0x1016, 1), 0x007F_03E8u32.to_le_bytes().to_vec())]);
        let err = write(text, &e, &v, &comm()).unwrap_err();
        assert!(
            err.to_string()
                .starts_with("0x1016:1: an entry of a compact array"),
            "{err}"
        );
    }
}
