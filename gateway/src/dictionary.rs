//! A drive's own dictionary in the configuration (docs/REAL-DRIVES.md, "A
//! drive's EDS, its init list and its DCF"):
//!
//! - `[[drives]] eds = "FILE"`: the drive's EDS or DCF (CiA 306-1), read and
//!   parsed when the configuration is loaded ([`load_eds`]); a path that is
//!   not absolute is relative to the configuration file's folder.
//! - `[[drives]] sdo = [ { object = "0x60D0:1", value = "1" }, … ]`: the
//!   drive's vendor set-up, written in order at bring-up before the
//!   gateway's own configuration ([`InitWrite`], resolved to bytes at load by
//!   [`resolve_init`]). The type comes from `type` (the CiA 309 names, `u8`
//!   … `r64`, `vs`, `os`, `d`) or from the EDS.
//!
//! [`check_plan`] holds bring-up's planned writes against the file before
//! anything is written: every written object is in the file, writable and
//! of the written size; every PDO mapping entry names an object the file
//! marks mappable (`PDOMapping=1`), readable for a TPDO and writable for an
//! RPDO, of the mapped length; no mapping has more entries than the file's
//! mapping object has sub-indices. Pure: no I/O.

use std::path::{Path, PathBuf};

use protocol::eds::{self, Eds};
use protocol::pdo::MappingEntry;

use crate::identity::{ObjectCheck, PlannedWrite};
use crate::tools::{ValueType, encode_value, parse_object};

/// One `[[drives]] sdo` entry as written in the configuration.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitWrite {
    /// `INDEX[:SUB]`, e.g. `"0x60D0:1"`.
    pub object: String,
    /// The value as text: a number (decimal or `0x`), a string (`vs`) or
    /// hex bytes (`os`, `d`).
    pub value: String,
    /// The CiA 309 type name; absent: the EDS's `DataType` of the object.
    #[serde(default, rename = "type", skip_serializing_if = "Option::is_none")]
    pub ty: Option<String>,
}

/// An init-list write resolved at load: object, bytes, and how to show it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResolvedWrite {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// The bytes (little-endian, CiA 301 §7.1.6).
    pub bytes: Vec<u8>,
    /// The value as configured.
    pub value: String,
    /// The object's name from the EDS, or empty.
    pub name: String,
}

/// The objects an init list may not write, with what decides them: the
/// communication profile (0x1000–0x1FFF) is bring-up's and the master's
/// (PDOs, SYNC, heartbeats, SDO channels, store and restore), and of the
/// drive profile what bring-up writes itself or judges before the init
/// list is written (a new rated torque 0x6076 would rescale 0x6072 past
/// `limits.torque_limit_nm`), and the reactions that stop the robot.
const GATEWAY_OWNED: &[(u16, u16, &str)] = &[
    (
        0x1000,
        0x1FFF,
        "the communication profile: bring-up and the master (docs/ARCHITECTURE.md, \"The master\")",
    ),
    (
        0x6007,
        0x6007,
        "the abort connection reaction (docs/RELIABILITY.md)",
    ),
    (0x6040, 0x6040, "the CiA 402 walk (controlword)"),
    (0x605A, 0x605E, "the stop reactions (docs/RELIABILITY.md)"),
    (0x6060, 0x6060, "drives[i].modes"),
    (
        0x6071,
        0x6072,
        "limits.torque_limit_nm and the cyclic exchange",
    ),
    (
        0x6076,
        0x6076,
        "the rated torque read at bring-up (the unit of 0x6071/0x6072)",
    ),
    (0x607C, 0x607C, "drives[i].homing"),
    (
        0x607E,
        0x607E,
        "drives[i].direction (positive counts lengthen the leg)",
    ),
    (0x6080, 0x6080, "the speed limit read at bring-up"),
    (0x6098, 0x6098, "drives[i].homing"),
    (0x60B8, 0x60B8, "the homing sequence (touch probe function)"),
];

/// Read and parse the EDS or DCF at `path`; the error names the file, and
/// the line, section and key of a parse error.
pub fn load_eds(path: &Path) -> Result<Eds, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
    eds::parse(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// `eds` of a `[[drives]]` entry of the configuration `config_file`: as
/// written when absolute, else relative to the configuration's folder.
pub fn eds_path(config_file: &Path, eds: &Path) -> PathBuf {
    if eds.is_absolute() {
        return eds.to_owned();
    }
    config_file
        .parent()
        .map_or_else(|| eds.to_owned(), |dir| dir.join(eds))
}

/// Resolve an init list to bytes: each object read, its type (`type` or the
/// EDS's), the value encoded, checked against the EDS when there is one
/// (the object there and writable). The error is (field, message), the
/// field relative to the `[[drives]]` entry (`sdo[2].value`).
pub fn resolve_init(
    list: &[InitWrite],
    eds: Option<&Eds>,
) -> Result<Vec<ResolvedWrite>, (String, String)> {
    let mut out = Vec::with_capacity(list.len());
    for (j, w) in list.iter().enumerate() {
        let at = |k: &str| format!("sdo[{j}].{k}");
        let (index, sub) = parse_object(&w.object).map_err(|e| (at("object"), e))?;
        if let Some((_, _, owner)) = GATEWAY_OWNED
            .iter()
            .find(|(lo, hi, _)| (*lo..=*hi).contains(&index))
        {
            return Err((
                at("object"),
                format!(
                    "{index:#06x}:{sub} is configured by bring-up itself (from {owner}); \
                     the init list is for the drive's other objects"
                ),
            ));
        }
        let entry = eds.and_then(|e| e.entry(index, sub));
        if let (Some(_), None) = (eds, entry) {
            return Err((
                at("object"),
                format!("{index:#06x}:{sub} is not in the drive's EDS"),
            ));
        }
        if let Some(e) = entry
            && !writable(&e.access_type)
        {
            return Err((
                at("object"),
                format!(
                    "{index:#06x}:{sub} ({}) is {} in the drive's EDS: not writable",
                    e.name, e.access_type
                ),
            ));
        }
        let ty = match (&w.ty, entry) {
            (Some(name), _) => {
                <ValueType as clap::ValueEnum>::from_str(name, true).map_err(|_| {
                    (
                        at("type"),
                        format!(
                            "{name:?} is not a type: u8, u16, u32, u64, i8, i16, i32, i64, \
                             r32, r64, vs, os, d"
                        ),
                    )
                })?
            }
            (None, Some(e)) => ValueType::of_data_type(e.data_type).ok_or_else(|| {
                (
                    at("type"),
                    format!(
                        "the EDS gives {index:#06x}:{sub} data type {:#06x}, which has no \
                         value syntax here: give `type`",
                        e.data_type
                    ),
                )
            })?,
            (None, None) => {
                return Err((
                    at("type"),
                    "missing: give `type` (u8 … r64, vs, os, d) or the drive's `eds`".into(),
                ));
            }
        };
        let bytes = encode_value(ty, &w.value).map_err(|e| (at("value"), e))?;
        if entry.is_some_and(|e| e.data_type == 0x0001) && bytes.first().is_some_and(|b| *b > 1) {
            return Err((at("value"), format!("{:?}: a BOOLEAN is 0 or 1", w.value)));
        }
        if let Some(e) = entry
            && let Some(bits) = eds::type_bits(e.data_type)
            && bytes.len() * 8 != bits as usize
        {
            return Err((
                at("type"),
                format!(
                    "{} bytes, but the EDS's {index:#06x}:{sub} is {bits} bits (data type {:#06x})",
                    bytes.len(),
                    e.data_type
                ),
            ));
        }
        out.push(ResolvedWrite {
            index,
            sub,
            bytes,
            value: w.value.clone(),
            name: entry.map(|e| e.name.clone()).unwrap_or_default(),
        });
    }
    Ok(out)
}

/// Whether an EDS access type allows an SDO download (CiA 306-1 §4.6.3).
fn writable(access: &str) -> bool {
    matches!(access, "wo" | "rw" | "rww" | "rwr")
}

/// What [`check_plan`] found: the checks passed (for the report and
/// `--dry-run`) and the problems (each refuses bring-up).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PlanCheck {
    /// One line per object group checked.
    pub checks: Vec<ObjectCheck>,
    /// What does not fit the file.
    pub problems: Vec<String>,
}

/// Bring-up's writes at one node against its EDS (see the module doc).
pub fn check_plan(eds: &Eds, file: &str, plan: &[PlannedWrite]) -> PlanCheck {
    let mut out = PlanCheck::default();
    let mut checked = 0usize;
    for w in plan {
        let at = format!("{:#06x}:{}", w.index, w.sub);
        let Some(e) = eds.entry(w.index, w.sub) else {
            let why = match eds.objects.get(&w.index) {
                None => format!("the EDS has no object {:#06x}", w.index),
                Some(o) => format!(
                    "the EDS's {:#06x} ({}) ends at sub-index {}",
                    w.index,
                    o.name,
                    o.entries.keys().next_back().copied().unwrap_or(0)
                ),
            };
            out.problems.push(format!("{at} ({}): {why}", w.meaning));
            continue;
        };
        if !writable(&e.access_type) {
            out.problems.push(format!(
                "{at} ({}): {} is {} in the EDS, not writable",
                w.meaning, e.name, e.access_type
            ));
            continue;
        }
        if let Some(bits) = eds::type_bits(e.data_type)
            && w.bytes.len() * 8 != bits as usize
        {
            out.problems.push(format!(
                "{at} ({}): {} bytes written, the EDS's {} is {bits} bits",
                w.meaning,
                w.bytes.len(),
                e.name
            ));
            continue;
        }
        checked += 1;
        let mapping = matches!(w.index, 0x1600..=0x17FF | 0x1A00..=0x1BFF);
        if mapping && w.sub >= 1 && w.bytes.len() == 4 {
            let raw = u32::from_le_bytes([w.bytes[0], w.bytes[1], w.bytes[2], w.bytes[3]]);
            check_mapped(eds, w, MappingEntry::from_u32(raw), &mut out);
        }
    }
    let mut pdos: Vec<u16> = plan
        .iter()
        .filter(|w| matches!(w.index, 0x1600..=0x17FF | 0x1A00..=0x1BFF) && w.sub >= 1)
        .map(|w| w.index)
        .collect();
    pdos.dedup();
    for m in pdos {
        let entries: Vec<String> = plan
            .iter()
            .filter(|w| w.index == m && w.sub >= 1 && w.bytes.len() == 4)
            .map(|w| {
                let e = MappingEntry::from_u32(u32::from_le_bytes([
                    w.bytes[0], w.bytes[1], w.bytes[2], w.bytes[3],
                ]));
                let name = eds
                    .entry(e.index.0, e.sub.0)
                    .map_or("?", |x| x.name.as_str());
                format!("{:#06x}:{} {name} ({} bits)", e.index.0, e.sub.0, e.bits)
            })
            .collect();
        out.checks.push(ObjectCheck {
            object: format!("{m:#06x}"),
            found: format!("EDS {file}: {}", entries.join(", ")),
            handling: "mapping checked against the EDS: each entry mappable, of its length"
                .to_owned(),
        });
    }
    out.checks.push(ObjectCheck {
        object: "EDS".to_owned(),
        found: format!("{file}: {} objects", eds.objects.len()),
        handling: format!(
            "{checked} of {} planned writes in the file, writable and of their size",
            plan.len()
        ),
    });
    out
}

/// One PDO mapping entry of write `w` against the EDS.
fn check_mapped(eds: &Eds, w: &PlannedWrite, m: MappingEntry, out: &mut PlanCheck) {
    let (index, sub) = (m.index.0, m.sub.0);
    let at = format!("{:#06x}:{} maps {index:#06x}:{sub}", w.index, w.sub);
    let tpdo = w.index >= 0x1A00;
    // Dummy entries (CiA 301 §7.4.8.3: a data type index as the object):
    // usable only where the file's [DummyUsage] enables them (the reader
    // adds those as objects); no direction or mapping flag to check.
    if (0x0001..=0x0007).contains(&index) {
        if eds.entry(index, 0).is_none() {
            out.problems.push(format!(
                "{at}: a dummy entry the EDS's [DummyUsage] does not enable"
            ));
        }
        return;
    }
    let Some(e) = eds.entry(index, sub) else {
        out.problems
            .push(format!("{at}: the EDS has no {index:#06x}:{sub}"));
        return;
    };
    if !e.pdo_mapping {
        out.problems.push(format!(
            "{at}: the EDS's {} is not mappable (PDOMapping=0)",
            e.name
        ));
    }
    // CiA 306-1 §4.6.3: `rwr` is read-write meant for a TPDO (process
    // input), `rww` for an RPDO (process output); a mapping against that
    // hint is refused with the rest.
    let direction_ok = if tpdo {
        matches!(e.access_type.as_str(), "ro" | "const" | "rw" | "rwr")
    } else {
        matches!(e.access_type.as_str(), "wo" | "rw" | "rww")
    };
    if !direction_ok {
        out.problems.push(format!(
            "{at}: the EDS's {} is {}, which a{} cannot {}",
            e.name,
            e.access_type,
            if tpdo { " TPDO" } else { "n RPDO" },
            if tpdo { "read" } else { "write" }
        ));
    }
    // A BOOLEAN is one bit in a PDO, one byte in an SDO.
    let boolean = e.data_type == 0x0001 && matches!(m.bits, 1 | 8);
    if let Some(bits) = eds::type_bits(e.data_type)
        && bits != u32::from(m.bits)
        && !boolean
    {
        out.problems.push(format!(
            "{at} with {} bits: the EDS's {} is {bits} bits",
            m.bits, e.name
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EDS: &str = "\
[OptionalObjects]
SupportedObjects=4
1=0x1400
2=0x1600
3=0x6040
4=0x6071
[ManufacturerObjects]
SupportedObjects=1
1=0x2050
[1400]
ParameterName=RPDO1 communication
ObjectType=0x9
SubNumber=3
[1400sub0]
ParameterName=Highest sub-index
ObjectType=0x7
DataType=0x0005
AccessType=ro
DefaultValue=2
[1400sub1]
ParameterName=COB-ID
ObjectType=0x7
DataType=0x0007
AccessType=rw
DefaultValue=$NODEID+0x200
[1400sub2]
ParameterName=Transmission type
ObjectType=0x7
DataType=0x0005
AccessType=rw
DefaultValue=1
[1600]
ParameterName=RPDO1 mapping
ObjectType=0x9
SubNumber=2
[1600sub0]
ParameterName=Number of entries
ObjectType=0x7
DataType=0x0005
AccessType=rw
DefaultValue=1
[1600sub1]
ParameterName=Entry 1
ObjectType=0x7
DataType=0x0007
AccessType=rw
DefaultValue=0x60400010
[6040]
ParameterName=Controlword
ObjectType=0x7
DataType=0x0006
AccessType=rww
PDOMapping=1
[6071]
ParameterName=Target torque
ObjectType=0x7
DataType=0x0003
AccessType=rw
PDOMapping=0
[2050]
ParameterName=Vendor gain
ObjectType=0x7
DataType=0x0006
AccessType=rw
";

    fn write(index: u16, sub: u8, bytes: &[u8]) -> PlannedWrite {
        PlannedWrite {
            node: 2,
            index,
            sub,
            value: String::new(),
            bytes: bytes.to_vec(),
            meaning: "test".into(),
            origin: Default::default(),
        }
    }

    #[test]
    fn a_plan_that_fits_the_file_passes_and_one_that_does_not_is_refused_with_reasons() {
        let eds = eds::parse(EDS).unwrap();
        let good = [
            write(0x1400, 1, &0x8000_0202u32.to_le_bytes()),
            write(0x1600, 0, &[0]),
            write(0x1600, 1, &0x6040_0010u32.to_le_bytes()),
            write(0x1600, 0, &[1]),
        ];
        let c = check_plan(&eds, "x.eds", &good);
        assert!(c.problems.is_empty(), "{:?}", c.problems);
        assert!(
            c.checks
                .iter()
                .any(|k| k.object == "0x1600" && k.found.contains("0x6040:0 Controlword (16 bits)")),
            "{:?}",
            c.checks
        );
        let bad = [
            // no event timer in this file's 0x1400
            write(0x1400, 5, &100u16.to_le_bytes()),
            // a second mapping entry where the file's 0x1600 has one
            write(0x1600, 2, &0x6071_0010u32.to_le_bytes()),
            // target torque not mappable here; 32 bits for a 16-bit object
            write(0x1600, 1, &0x6071_0020u32.to_le_bytes()),
            // highest sub-index is ro
            write(0x1400, 0, &[2]),
            // 4 bytes to an UNSIGNED16
            write(0x2050, 0, &[0, 0, 0, 0]),
        ];
        let c = check_plan(&eds, "x.eds", &bad);
        let p = c.problems.join("\n");
        assert_eq!(c.problems.len(), 6, "{p}");
        assert!(
            p.contains(
                "0x1400:5 (test): the EDS's 0x1400 (RPDO1 communication) ends at sub-index 2"
            ),
            "{p}"
        );
        assert!(
            p.contains("0x1600:2 (test): the EDS's 0x1600 (RPDO1 mapping) ends at sub-index 1"),
            "{p}"
        );
        assert!(
            p.contains("0x1600:1 maps 0x6071:0: the EDS's Target torque is not mappable"),
            "{p}"
        );
        assert!(
            p.contains("with 32 bits: the EDS's Target torque is 16 bits"),
            "{p}"
        );
        assert!(
            p.contains("0x1400:0 (test): Highest sub-index is ro in the EDS"),
            "{p}"
        );
        assert!(
            p.contains("0x2050:0 (test): 4 bytes written, the EDS's Vendor gain is 16 bits"),
            "{p}"
        );
    }

    #[test]
    fn an_init_list_resolves_with_the_eds_type_or_its_own_and_refuses_by_field() {
        let eds = eds::parse(EDS).unwrap();
        let w = |object: &str, value: &str, ty: Option<&str>| InitWrite {
            object: object.into(),
            value: value.into(),
            ty: ty.map(str::to_owned),
        };
        let r = resolve_init(&[w("0x2050", "0x1234", None)], Some(&eds)).unwrap();
        assert_eq!(r[0].bytes, vec![0x34, 0x12]);
        assert_eq!(r[0].name, "Vendor gain");
        let r = resolve_init(&[w("0x2060:3", "-2", Some("i32"))], None).unwrap();
        assert_eq!((r[0].index, r[0].sub), (0x2060, 3));
        assert_eq!(r[0].bytes, (-2i32).to_le_bytes().to_vec());
        let err = |list: &[InitWrite], eds: Option<&Eds>| resolve_init(list, eds).unwrap_err();
        let e = err(
            &[w("0x2050", "1", None), w("0x2051", "1", None)],
            Some(&eds),
        );
        assert_eq!(e.0, "sdo[1].object", "{e:?}");
        assert!(e.1.contains("not in the drive's EDS"), "{e:?}");
        let e = err(&[w("0x1400:0", "1", Some("u8"))], None);
        assert!(
            e.0 == "sdo[0].object" && e.1.contains("bring-up itself"),
            "{e:?}"
        );
        let e = err(&[w("0x2060", "1", None)], None);
        assert!(e.0 == "sdo[0].type" && e.1.contains("missing"), "{e:?}");
        let e = err(&[w("0x2050", "70000", None)], Some(&eds));
        assert_eq!(e.0, "sdo[0].value", "{e:?}");
        let e = err(&[w("0x2050", "1", Some("u32"))], Some(&eds));
        assert!(e.0 == "sdo[0].type" && e.1.contains("16 bits"), "{e:?}");
        let e = err(&[w("0x2050", "1", Some("u17"))], None);
        assert_eq!(e.0, "sdo[0].type", "{e:?}");
        let e = err(&[w("0x2050:x", "1", Some("u8"))], None);
        assert_eq!(e.0, "sdo[0].object", "{e:?}");
    }
}
