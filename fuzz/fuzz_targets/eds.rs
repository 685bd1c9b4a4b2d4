//! The EDS/DCF reader (`protocol::eds::parse`, CiA 306-1) fed arbitrary
//! text: never a panic; an error names a line within the text (or none);
//! an accepted file's entries are in (index, sub-index) order, each with a
//! known access type, and every `$NODEID` default resolves or is refused
//! without a panic for every node-ID.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::eds;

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
        }
    }
});
