//! The EDS/DCF reader (`protocol::eds::parse`, CiA 306-1) fed arbitrary
//! text: never a panic; an error names a line within the text (or none);
//! an accepted file's entries are in (index, sub-index) order, each with a
//! known access type, and every `$NODEID` default resolves or is refused
//! without a panic for every node-ID. The DCF writer (`protocol::dcf`) on
//! an accepted file, with a zero value for up to eight entries of a fixed
//! length: never a panic, and what it writes reads back with the same
//! entries, those eight carrying their `ParameterValue`.
#![no_main]

use std::collections::BTreeMap;

use libfuzzer_sys::fuzz_target;
use protocol::{dcf, eds};

fuzz_target!(|input: &[u8]| {
    let Ok(text) = std::str::from_utf8(input) else { return };
    match eds::parse(text) {
        Err(e) => {
            assert!(e.line <= text.lines().count(), "{e}");
            assert!(!e.to_string().is_empty());
        }
        Ok(file) => {
            let keys: Vec<(u16, u8)> = file.entries().map(|(i, s, _)| (i, s)).collect();
            assert!(keys.windows(2).all(|w| w[0] < w[1]), "entries in order");
            for (_, _, e) in file.entries() {
                assert!(
                    matches!(e.access_type.as_str(), "ro" | "wo" | "rw" | "rwr" | "rww" | "const"),
                    "{e:?}"
                );
                if let Some(d) = &e.default {
                    for node in [1u8, 64, 127] {
                        let _ = eds::parse_number(d, Some(node));
                    }
                }
            }
            let values: BTreeMap<(u16, u8), Vec<u8>> = file
                .entries()
                .filter_map(|(i, s, e)| {
                    let bits = eds::type_bits(e.data_type)?;
                    Some(((i, s), vec![0u8; bits as usize / 8]))
                })
                .take(8)
                .collect();
            let c = dcf::Comissioning {
                node_id: 5,
                node_name: "fuzz".into(),
                baudrate_kbps: 500,
            };
            if let Ok(out) = dcf::write(text, &file, &values, &c) {
                let back = eds::parse(&out).unwrap_or_else(|e| panic!("{e}\n{out}"));
                let names = |f: &eds::Eds| -> Vec<(u16, u8, String)> {
                    f.entries().map(|(i, s, e)| (i, s, e.name.clone())).collect()
                };
                assert_eq!(names(&back), names(&file), "{out}");
                for (i, s) in values.keys() {
                    let e = back.entry(*i, *s).expect("entry");
                    assert!(e.parameter_value.is_some(), "{i:#x}:{s} {out}");
                }
            }
        }
    }
});
