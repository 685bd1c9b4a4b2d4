//! Electronic data sheets and device configuration files (CiA 306-1): the
//! INI text of an EDS or a DCF read into the objects it describes. Free of
//! I/O: it takes the text (the caller names the file in its errors).
//!
//! What is read: sections and keys case-insensitively, `;` comments (at the
//! start of a line, or after white space), the object lists
//! `[MandatoryObjects]`, `[OptionalObjects]`, `[ManufacturerObjects]`; each
//! object section `[XXXX]` and sub-object section `[XXXXsubYY]` with
//! `ParameterName`, `ObjectType`, `DataType`, `AccessType`, `DefaultValue`,
//! `ParameterValue` (DCF), `LowLimit`, `HighLimit`, `PDOMapping`,
//! `SubNumber`, `CompactSubObj` (with the `[XXXXName]` and `[XXXXValue]`
//! sections of compact arrays, CiA 306-1 §4.5.2.3); `[DummyUsage]`;
//! `[DeviceComissioning]`
//! (CiA 306's spelling) `NodeID` and `Baudrate`. Values stay the strings of
//! the file; [`parse_number`] reads decimal, `0x` hexadecimal and octal
//! (leading 0) integers and the `$NODEID` expressions of default values.
//!
//! Errors name the line (1-based), the section and the key.

use std::collections::BTreeMap;
use std::fmt;

/// ObjectType of a single variable (CiA 301 Table 42).
pub const VAR: u8 = 0x7;
/// ObjectType of an array.
pub const ARRAY: u8 = 0x8;
/// ObjectType of a record.
pub const RECORD: u8 = 0x9;
/// ObjectType of a domain.
pub const DOMAIN: u8 = 0x2;

/// Why a file could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EdsError {
    /// 1-based line, 0 when the error is about the file as a whole.
    pub line: usize,
    /// The section (as written), empty outside any.
    pub section: String,
    /// The key, empty when the error is not about one.
    pub key: String,
    /// What was wrong.
    pub problem: String,
}

impl fmt::Display for EdsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(f, "line {}: ", self.line)?;
        }
        match (self.section.is_empty(), self.key.is_empty()) {
            (false, false) => write!(f, "[{}] {}: ", self.section, self.key)?,
            (false, true) => write!(f, "[{}]: ", self.section)?,
            _ => {}
        }
        f.write_str(&self.problem)
    }
}

impl std::error::Error for EdsError {}

/// One (index, sub-index) of the dictionary.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Entry {
    /// `ParameterName`.
    pub name: String,
    /// `ObjectType` (7 for a variable, 2 for a domain).
    pub object_type: u8,
    /// `DataType`, the CiA 301 code (e.g. 0x0007 UNSIGNED32).
    pub data_type: u16,
    /// `AccessType`, lower case (ro, wo, rw, rwr, rww, const).
    pub access_type: String,
    /// `DefaultValue` as written.
    pub default: Option<String>,
    /// `ParameterValue` as written (a DCF's configured value).
    pub parameter_value: Option<String>,
    /// `LowLimit` as written.
    pub low_limit: Option<String>,
    /// `HighLimit` as written.
    pub high_limit: Option<String>,
    /// `PDOMapping`: the entry may be mapped into a PDO.
    pub pdo_mapping: bool,
    /// The line of its section.
    pub line: usize,
}

/// One object: a variable (its entry at sub-index 0), an array or a record
/// (its sub-objects).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Object {
    /// The index.
    pub index: u16,
    /// `ParameterName`.
    pub name: String,
    /// `ObjectType`.
    pub object_type: u8,
    /// `SubNumber` as written (arrays and records), if given.
    pub sub_number: Option<u8>,
    /// The entries by sub-index.
    pub entries: BTreeMap<u8, Entry>,
    /// The line of its section.
    pub line: usize,
}

/// The `[DeviceComissioning]` section of a DCF.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Commissioning {
    /// `NodeID`.
    pub node_id: Option<u8>,
    /// `Baudrate`, kbit/s.
    pub baudrate_kbps: Option<u32>,
}

/// A parsed EDS or DCF.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Eds {
    /// The objects by index.
    pub objects: BTreeMap<u16, Object>,
    /// The indices listed in `[MandatoryObjects]`, `[OptionalObjects]` and
    /// `[ManufacturerObjects]`, in file order.
    pub listed: Vec<u16>,
    /// `[DeviceInfo]`, keys lower case.
    pub device_info: BTreeMap<String, String>,
    /// `[DeviceComissioning]`, when present.
    pub commissioning: Option<Commissioning>,
}

impl Eds {
    /// Every entry in (index, sub-index) order.
    pub fn entries(&self) -> impl Iterator<Item = (u16, u8, &Entry)> {
        self.objects
            .values()
            .flat_map(|o| o.entries.iter().map(move |(s, e)| (o.index, *s, e)))
    }

    /// The entry at `index:sub`.
    pub fn entry(&self, index: u16, sub: u8) -> Option<&Entry> {
        self.objects.get(&index)?.entries.get(&sub)
    }
}

/// Something `Eds::problems` found: where, and what.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// The line of the object's section (0: the file).
    pub line: usize,
    /// `XXXX` or `XXXX:YY`, empty for the file.
    pub object: String,
    /// What is wrong.
    pub problem: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(f, "line {}: ", self.line)?;
        }
        if !self.object.is_empty() {
            write!(f, "{}: ", self.object)?;
        }
        f.write_str(&self.problem)
    }
}

/// The highest standard data type code (CiA 301 Table 44; above it the
/// file defines its own at 0x0040..=0x025F).
const LAST_STANDARD_TYPE: u16 = 0x001B;

impl Eds {
    /// What a checker reports (CiA 306-1, CiA 301): mandatory objects
    /// missing (0x1000, 0x1001, 0x1018), listed objects without a section
    /// and object sections in no list, a SubNumber that differs from the
    /// sub-objects given, data types neither standard nor defined in the
    /// file, and integer default values that do not read as numbers.
    pub fn problems(&self) -> Vec<Problem> {
        let mut out = Vec::new();
        let mut push = |line: usize, object: String, problem: String| {
            out.push(Problem {
                line,
                object,
                problem,
            });
        };
        for (index, what) in [
            (0x1000u16, "device type"),
            (0x1001, "error register"),
            (0x1018, "identity object"),
        ] {
            if !self.objects.contains_key(&index) {
                push(
                    0,
                    format!("{index:04X}"),
                    format!("the mandatory {what} is missing"),
                );
            }
        }
        for index in &self.listed {
            if !self.objects.contains_key(index) {
                push(
                    0,
                    format!("{index:04X}"),
                    "listed, but has no section".into(),
                );
            }
        }
        for o in self.objects.values() {
            let dummy = o.index < 0x0020;
            if !dummy && !self.listed.is_empty() && !self.listed.contains(&o.index) {
                push(
                    o.line,
                    format!("{:04X}", o.index),
                    "has a section, but is in no object list".into(),
                );
            }
            if let Some(n) = o.sub_number
                && matches!(o.object_type, ARRAY | RECORD)
                && usize::from(n) != o.entries.len()
            {
                push(
                    o.line,
                    format!("{:04X}", o.index),
                    format!("SubNumber={n}, but {} sub-objects", o.entries.len()),
                );
            }
            for (sub, e) in &o.entries {
                let at = format!("{:04X}:{sub:02X}", o.index);
                if e.data_type > LAST_STANDARD_TYPE && !self.objects.contains_key(&e.data_type) {
                    push(
                        e.line,
                        at.clone(),
                        format!(
                            "data type {:#06x} is neither standard nor defined in the file",
                            e.data_type
                        ),
                    );
                }
                let integer = matches!(e.data_type, 0x0001..=0x0007 | 0x0015 | 0x001B);
                if let Some(d) = &e.default
                    && integer
                    && !d.is_empty()
                    && !integer_text(d)
                {
                    push(e.line, at, format!("default value {d:?} is not an integer"));
                }
            }
        }
        out
    }
}

/// An integer default as CiA 306 allows it (with `$NODEID`, or negative).
fn integer_text(d: &str) -> bool {
    let t = d.trim();
    let t = t.strip_prefix('-').unwrap_or(t);
    parse_number(t, Some(1)).is_some()
}

/// A section: its name as written, line, keys (lower case) with value and
/// line.
#[derive(Debug, Default)]
struct Section {
    name: String,
    line: usize,
    keys: BTreeMap<String, (String, usize)>,
}

impl Section {
    /// A key's value. Keys are looked up regardless of case (CiA 306-1
    /// §4.3); callers name them as the standard spells them, and errors
    /// repeat that spelling.
    fn get(&self, key: &str) -> Option<&str> {
        self.keys
            .get(&key.to_ascii_lowercase())
            .map(|(v, _)| v.as_str())
    }

    fn error(&self, key: &str, problem: impl Into<String>) -> EdsError {
        EdsError {
            line: self
                .keys
                .get(&key.to_ascii_lowercase())
                .map_or(self.line, |(_, l)| *l),
            section: self.name.clone(),
            key: key.to_owned(),
            problem: problem.into(),
        }
    }

    /// An integer key, absent allowed.
    fn number(&self, key: &str) -> Result<Option<u64>, EdsError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => parse_number(v, None)
                .map(Some)
                .ok_or_else(|| self.error(key, format!("{v:?} is not a number"))),
        }
    }
}

/// Split the text into sections (names lower case → section).
fn sections(text: &str) -> Result<BTreeMap<String, Section>, EdsError> {
    let mut out: BTreeMap<String, Section> = BTreeMap::new();
    let mut current: Option<String> = None;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let l = strip_comment(raw).trim();
        if l.is_empty() {
            continue;
        }
        if let Some(rest) = l.strip_prefix('[') {
            let Some(name) = rest.strip_suffix(']') else {
                return Err(EdsError {
                    line,
                    section: String::new(),
                    key: String::new(),
                    problem: format!("section header {l:?} has no closing ']'"),
                });
            };
            let name = name.trim();
            let lower = name.to_ascii_lowercase();
            if out.contains_key(&lower) {
                return Err(EdsError {
                    line,
                    section: name.to_owned(),
                    key: String::new(),
                    problem: "the section appears twice".into(),
                });
            }
            out.insert(
                lower.clone(),
                Section {
                    name: name.to_owned(),
                    line,
                    keys: BTreeMap::new(),
                },
            );
            current = Some(lower);
            continue;
        }
        let Some(sec) = current.as_ref().and_then(|c| out.get_mut(c)) else {
            return Err(EdsError {
                line,
                section: String::new(),
                key: String::new(),
                problem: format!("{l:?} is outside any section"),
            });
        };
        let Some((key, value)) = l.split_once('=') else {
            return Err(EdsError {
                line,
                section: sec.name.clone(),
                key: String::new(),
                problem: format!("{l:?} is not KEY=VALUE"),
            });
        };
        let key = key.trim().to_ascii_lowercase();
        if sec.keys.contains_key(&key) {
            return Err(EdsError {
                line,
                section: sec.name.clone(),
                key,
                problem: "the key appears twice in its section".into(),
            });
        }
        sec.keys.insert(key, (value.trim().to_owned(), line));
    }
    Ok(out)
}

/// A `;` comment: at the start of the line, or after white space.
fn strip_comment(line: &str) -> &str {
    let t = line.trim_start();
    if t.starts_with(';') {
        return "";
    }
    let b = line.as_bytes();
    for i in 1..b.len() {
        if b[i] == b';' && b[i - 1].is_ascii_whitespace() {
            return &line[..i];
        }
    }
    line
}

/// The length in bits of a CiA 301 data type (§7.1.6, Table 44 codes), or
/// `None` for the variable-length ones (VISIBLE_STRING, OCTET_STRING,
/// UNICODE_STRING, DOMAIN) and codes that are not basic types.
pub const fn type_bits(code: u16) -> Option<u32> {
    Some(match code {
        0x0001 | 0x0002 | 0x0005 => 8,
        0x0003 | 0x0006 => 16,
        0x0010 | 0x0016 => 24,
        0x0004 | 0x0007 | 0x0008 => 32,
        0x0012 | 0x0018 => 40,
        0x0013 | 0x0019 => 48,
        0x000C | 0x000D => 48,
        0x0014 | 0x001A => 56,
        0x0011 | 0x0015 | 0x001B => 64,
        _ => return None,
    })
}

/// An integer as CiA 306 writes it: decimal, `0x` hexadecimal, octal with a
/// leading 0, or (in default values) `$NODEID` plus or minus such a number
/// in either order, resolved with `node` (`None`: not a number).
pub fn parse_number(text: &str, node: Option<u8>) -> Option<u64> {
    let t = text.trim();
    if t.to_ascii_uppercase().contains("$NODEID") {
        let node = u64::from(node?);
        let compact: String = t.chars().filter(|c| !c.is_whitespace()).collect();
        let upper = compact.to_ascii_uppercase();
        if upper == "$NODEID" {
            return Some(node);
        }
        if let Some(rest) = upper.strip_prefix("$NODEID+") {
            return plain_number(rest)?.checked_add(node);
        }
        if let Some(rest) = upper.strip_suffix("+$NODEID") {
            return plain_number(rest)?.checked_add(node);
        }
        return None;
    }
    plain_number(t)
}

fn plain_number(t: &str) -> Option<u64> {
    if let Some(h) = t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        return u64::from_str_radix(h, 16).ok();
    }
    if t.len() > 1 && t.starts_with('0') && t.bytes().all(|b| b.is_ascii_digit()) {
        return u64::from_str_radix(&t[1..], 8).ok();
    }
    t.parse().ok()
}

/// Whether a section name is an object's (4 hex digits).
fn object_index(name: &str) -> Option<u16> {
    (name.len() == 4 && name.bytes().all(|b| b.is_ascii_hexdigit()))
        .then(|| u16::from_str_radix(name, 16).ok())
        .flatten()
}

/// `XXXXsubYY` (lower case): index and sub-index.
fn sub_section(name: &str) -> Option<(u16, u8)> {
    let (i, s) = name.split_once("sub")?;
    let index = object_index(i)?;
    if s.is_empty() || s.len() > 2 || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    Some((index, u8::from_str_radix(s, 16).ok()?))
}

/// One entry from its section.
fn entry(sec: &Section, object_type: u8) -> Result<Entry, EdsError> {
    let name = sec
        .get("ParameterName")
        .ok_or_else(|| sec.error("ParameterName", "missing"))?;
    let data_type = sec
        .number("DataType")?
        .ok_or_else(|| sec.error("DataType", "missing"))?;
    let data_type = u16::try_from(data_type)
        .map_err(|_| sec.error("DataType", format!("{data_type:#x} is not a data type")))?;
    let access = sec
        .get("AccessType")
        .ok_or_else(|| sec.error("AccessType", "missing"))?
        .to_ascii_lowercase();
    if !matches!(
        access.as_str(),
        "ro" | "wo" | "rw" | "rwr" | "rww" | "const"
    ) {
        return Err(sec.error(
            "AccessType",
            format!("{access:?} is none of ro, wo, rw, rwr, rww, const"),
        ));
    }
    let pdo_mapping = match sec.number("PDOMapping")? {
        None | Some(0) => false,
        Some(1) => true,
        Some(v) => return Err(sec.error("PDOMapping", format!("{v} is neither 0 nor 1"))),
    };
    Ok(Entry {
        name: name.to_owned(),
        object_type,
        data_type,
        access_type: access,
        default: sec.get("DefaultValue").map(str::to_owned),
        parameter_value: sec.get("ParameterValue").map(str::to_owned),
        low_limit: sec.get("LowLimit").map(str::to_owned),
        high_limit: sec.get("HighLimit").map(str::to_owned),
        pdo_mapping,
        line: sec.line,
    })
}

/// Parse the text of an EDS or DCF.
pub fn parse(text: &str) -> Result<Eds, EdsError> {
    let secs = sections(text)?;
    let mut eds = Eds::default();
    for list in ["mandatoryobjects", "optionalobjects", "manufacturerobjects"] {
        let Some(sec) = secs.get(list) else { continue };
        let n = sec.number("SupportedObjects")?.unwrap_or(0);
        for k in 1..=n.min(0xFFFF) {
            let key = k.to_string();
            let index = sec
                .number(&key)?
                .ok_or_else(|| sec.error(&key, "listed in SupportedObjects but missing"))?;
            let index = u16::try_from(index)
                .map_err(|_| sec.error(&key, format!("{index:#x} is not an index")))?;
            eds.listed.push(index);
        }
    }
    if let Some(sec) = secs.get("deviceinfo") {
        eds.device_info = sec
            .keys
            .iter()
            .map(|(k, (v, _))| (k.clone(), v.clone()))
            .collect();
    }
    if let Some(sec) = secs.get("devicecomissioning") {
        let node_id = sec
            .number("NodeID")?
            .map(|n| {
                u8::try_from(n)
                    .ok()
                    .filter(|n| (1..=127).contains(n))
                    .ok_or_else(|| sec.error("NodeID", format!("{n} is not a node-ID 1..=127")))
            })
            .transpose()?;
        let baudrate_kbps = sec
            .number("BaudRate")?
            .map(|b| u32::try_from(b).map_err(|_| sec.error("BaudRate", "out of range")))
            .transpose()?;
        eds.commissioning = Some(Commissioning {
            node_id,
            baudrate_kbps,
        });
    }
    if let Some(sec) = secs.get("dummyusage") {
        // CiA 306-1 §4.6.2: Dummy000N=1 makes data type N (1..=7) usable as a
        // dummy mapping entry, present as object 0x000N.
        for n in 1..=7u16 {
            let key = format!("dummy{n:04}");
            if sec.number(&key)? == Some(1) {
                let mut entries = BTreeMap::new();
                let name = format!("Dummy{n:04}");
                entries.insert(
                    0,
                    Entry {
                        name: name.clone(),
                        object_type: VAR,
                        data_type: n,
                        access_type: "const".into(),
                        line: sec.line,
                        ..Entry::default()
                    },
                );
                eds.objects.insert(
                    n,
                    Object {
                        index: n,
                        name,
                        object_type: VAR,
                        sub_number: None,
                        entries,
                        line: sec.line,
                    },
                );
            }
        }
    }
    for (lower, sec) in &secs {
        let Some(index) = object_index(lower) else {
            continue;
        };
        let object_type = match sec.number("ObjectType")? {
            None => VAR,
            Some(t) => u8::try_from(t)
                .map_err(|_| sec.error("ObjectType", format!("{t:#x} is not an object type")))?,
        };
        let name = sec
            .get("ParameterName")
            .ok_or_else(|| sec.error("ParameterName", "missing"))?
            .to_owned();
        let sub_number = sec
            .number("SubNumber")?
            .map(|n| u8::try_from(n).map_err(|_| sec.error("SubNumber", "more than 255")))
            .transpose()?;
        let mut entries = BTreeMap::new();
        match object_type {
            VAR | DOMAIN => {
                entries.insert(0, entry(sec, object_type)?);
            }
            ARRAY | RECORD => {
                if let Some(n) = sec.number("CompactSubObj")? {
                    compact(&secs, sec, lower, n, &mut entries)?;
                }
            }
            t => {
                return Err(sec.error(
                    "ObjectType",
                    format!("{t:#x} is not a variable (7), domain (2), array (8) or record (9)"),
                ));
            }
        }
        eds.objects.insert(
            index,
            Object {
                index,
                name,
                object_type,
                sub_number,
                entries,
                line: sec.line,
            },
        );
    }
    for (lower, sec) in &secs {
        let Some((index, sub)) = sub_section(lower) else {
            continue;
        };
        let Some(obj) = eds.objects.get_mut(&index) else {
            return Err(EdsError {
                line: sec.line,
                section: sec.name.clone(),
                key: String::new(),
                problem: format!("a sub-object of {index:04X}, which has no section"),
            });
        };
        if !matches!(obj.object_type, ARRAY | RECORD) {
            return Err(EdsError {
                line: sec.line,
                section: sec.name.clone(),
                key: String::new(),
                problem: format!("{index:04X} is not an array or a record"),
            });
        }
        obj.entries.insert(sub, entry(sec, VAR)?);
    }
    Ok(eds)
}

/// The sub-objects of a compact array (`CompactSubObj=n`): sub-index 0
/// "NrOfObjects" (UNSIGNED8, ro, default n), sub-indices 1..=n of the
/// object's own DataType, AccessType and PDOMapping, named by the
/// `[XXXXName]` section or `<name><sub-index>`, valued by `[XXXXValue]` or
/// the object's DefaultValue (CiA 306-1 §4.5.2.3).
fn compact(
    secs: &BTreeMap<String, Section>,
    sec: &Section,
    lower: &str,
    n: u64,
    entries: &mut BTreeMap<u8, Entry>,
) -> Result<(), EdsError> {
    let n = u8::try_from(n)
        .ok()
        .filter(|n| *n >= 1 && *n <= 254)
        .ok_or_else(|| sec.error("CompactSubObj", format!("{n} is not 1..=254")))?;
    let template = entry(sec, VAR)?;
    let names = secs.get(&format!("{lower}name"));
    let values = secs.get(&format!("{lower}value"));
    entries.insert(
        0,
        Entry {
            name: "NrOfObjects".into(),
            object_type: VAR,
            data_type: 0x0005,
            access_type: "ro".into(),
            default: Some(n.to_string()),
            line: sec.line,
            ..Entry::default()
        },
    );
    for s in 1..=n {
        let key = s.to_string();
        let mut e = template.clone();
        e.name = names.and_then(|t| t.get(&key)).map_or_else(
            || format!("{}{s}", sec.get("ParameterName").unwrap_or("")),
            str::to_owned,
        );
        if let Some(v) = values.and_then(|t| t.get(&key)) {
            e.default = Some(v.to_owned());
        }
        entries.insert(s, e);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "\
[FileInfo]
FileName=small.eds
; a comment line
[DeviceInfo]
VendorNumber=0x1234
[MandatoryObjects]
SupportedObjects=2
1=0x1000
2=0x1018
[OptionalObjects]
SupportedObjects=1
1=0x1800
[1000]
ParameterName=Device type
ObjectType=0x7
DataType=0x0007
AccessType=RO
DefaultValue=0x00020192   ; CiA 402
PDOMapping=0
[1018]
ParameterName=Identity object
ObjectType=0x9
SubNumber=2
[1018sub0]
ParameterName=Highest sub-index supported
DataType=0x0005
AccessType=ro
DefaultValue=1
[1018SUB1]
parametername=Vendor-ID
DATATYPE=7
AccessType=ro
DefaultValue=0x1234
[1800]
ParameterName=TPDO1 communication
ObjectType=9
SubNumber=2
[1800sub0]
ParameterName=Highest sub-index
DataType=5
AccessType=ro
DefaultValue=2
[1800sub1]
ParameterName=COB-ID
DataType=7
AccessType=rw
DefaultValue=$NODEID+0x180
[1600]
ParameterName=Array of three
ObjectType=8
DataType=7
AccessType=rw
PDOMapping=1
CompactSubObj=3
DefaultValue=010
[1600Name]
NrOfEntries=1
2=Second
[1600Value]
NrOfEntries=1
3=0x7
[DeviceComissioning]
NodeID=5
Baudrate=1000
[DummyUsage]
Dummy0001=0
Dummy0005=1
";

    #[test]
    fn a_small_file_with_every_quirk_reads() {
        let eds = parse(SMALL).unwrap();
        assert_eq!(eds.listed, [0x1000, 0x1018, 0x1800]);
        assert_eq!(eds.device_info["vendornumber"], "0x1234");
        let dt = eds.entry(0x1000, 0).unwrap();
        assert_eq!(
            (dt.name.as_str(), dt.data_type, dt.access_type.as_str()),
            ("Device type", 7, "ro")
        );
        assert_eq!(dt.default.as_deref(), Some("0x00020192"), "the comment cut");
        assert_eq!(eds.entry(0x1018, 1).unwrap().name, "Vendor-ID");
        let cob = eds.entry(0x1800, 1).unwrap();
        assert_eq!(cob.default.as_deref(), Some("$NODEID+0x180"));
        assert_eq!(
            parse_number(cob.default.as_deref().unwrap(), Some(5)),
            Some(0x185)
        );
        assert_eq!(parse_number("$NODEID+0x180", None), None);
        let arr: Vec<(u8, &str, Option<&str>)> = eds.objects[&0x1600]
            .entries
            .iter()
            .map(|(s, e)| (*s, e.name.as_str(), e.default.as_deref()))
            .collect();
        assert_eq!(
            arr,
            [
                (0, "NrOfObjects", Some("3")),
                (1, "Array of three1", Some("010")),
                (2, "Second", Some("010")),
                (3, "Array of three3", Some("0x7")),
            ]
        );
        assert!(eds.entry(0x1600, 3).unwrap().pdo_mapping);
        assert_eq!(parse_number("010", None), Some(8), "octal");
        assert_eq!(
            eds.commissioning,
            Some(Commissioning {
                node_id: Some(5),
                baudrate_kbps: Some(1000)
            })
        );
        assert_eq!(eds.entry(0x0005, 0).unwrap().name, "Dummy0005");
        assert!(eds.entry(0x0001, 0).is_none());
        assert_eq!(eds.entries().count(), 1 + 1 + 2 + 2 + 4);
    }

    #[test]
    fn the_checker_finds_what_is_missing_or_inconsistent() {
        let eds = parse(SMALL).unwrap();
        let found: Vec<String> = eds.problems().iter().map(ToString::to_string).collect();
        // 1001 is not in the file; 1600 has a section but is in no list
        assert_eq!(found.len(), 2, "{found:#?}");
        assert_eq!(found[0], "1001: the mandatory error register is missing");
        assert!(
            found[1].ends_with("1600: has a section, but is in no object list"),
            "{found:#?}"
        );
        let broken = SMALL
            .replace("SubNumber=2\n[1018sub0]", "SubNumber=3\n[1018sub0]")
            .replace("DATATYPE=7", "DATATYPE=0x0099")
            .replace("DefaultValue=0x00020192", "DefaultValue=twelve");
        let found: Vec<String> = parse(&broken)
            .unwrap()
            .problems()
            .iter()
            .map(|p| p.problem.clone())
            .collect();
        assert!(
            found.contains(&"SubNumber=3, but 2 sub-objects".to_owned()),
            "{found:#?}"
        );
        assert!(
            found
                .iter()
                .any(|p| p.contains("0x0099 is neither standard")),
            "{found:#?}"
        );
        assert!(
            found.contains(&"default value \"twelve\" is not an integer".to_owned()),
            "{found:#?}"
        );
    }

    #[test]
    fn numbers_and_node_id_expressions() {
        assert_eq!(parse_number("1280+$NODEID", Some(3)), Some(1283));
        assert_eq!(parse_number("$nodeid + 512", Some(1)), Some(513));
        assert_eq!(parse_number("$NODEID", Some(9)), Some(9));
        assert_eq!(parse_number("0X1F", None), Some(31));
        assert_eq!(parse_number("0", None), Some(0));
        assert_eq!(parse_number("08", None), None, "not octal");
        assert_eq!(parse_number("$NODEID*2", Some(1)), None);
        assert_eq!(parse_number("", None), None);
    }

    #[test]
    fn errors_name_the_line_the_section_and_the_key() {
        let e = |text: &str| parse(text).unwrap_err();
        let bad_access = SMALL.replace("AccessType=RO", "AccessType=maybe");
        let err = e(&bad_access);
        assert_eq!((err.line, err.section.as_str()), (17, "1000"), "{err}");
        assert!(err.to_string().contains("[1000] AccessType"), "{err}");
        let err = e("Key=1\n");
        assert_eq!(err.line, 1);
        assert!(err.problem.contains("outside any section"));
        let err = e("[A]\nno equals sign\n");
        assert_eq!((err.line, err.section.as_str()), (2, "A"));
        let err = e("[1000]\nParameterName=x\nDataType=7\nAccessType=ro\n[1000]\n");
        assert!(err.problem.contains("twice"), "{err}");
        let err = e("[2000sub1]\nParameterName=x\nDataType=7\nAccessType=ro\n");
        assert!(err.problem.contains("no section"), "{err}");
        let err = e("[2000]\nParameterName=x\nDataType=0x\nAccessType=ro\n");
        assert_eq!(err.key, "DataType");
        let err = e("[DeviceComissioning]\nNodeID=0\n");
        assert!(err.problem.contains("node-ID"), "{err}");
        let err = e("[2000\n");
        assert!(err.problem.contains("closing"), "{err}");
    }

    #[test]
    fn arbitrary_text_never_panics() {
        let mut seed = 0x2545_F491_4F6C_DD1Du64;
        let alphabet = b"[]=;$0123456789abcdefxsubSUB \nParameterNameDataTypeAccessTypeObjectTypeCompactSubObj";
        for _ in 0..3000 {
            let len = (seed % 200) as usize;
            let text: String = (0..len)
                .map(|_| {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    alphabet[(seed % alphabet.len() as u64) as usize] as char
                })
                .collect();
            let _ = parse(&text);
        }
    }
}
