//! The candump `-L` line parser: no panic on any text; an accepted line
//! prints back to text that parses to the same line.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::candump::LogLine;

fuzz_target!(|input: &[u8]| {
    let Ok(text) = std::str::from_utf8(input) else { return };
    if let Ok(line) = LogLine::parse(text) {
        let again = LogLine::parse(&line.to_string()).expect("a printed line parses");
        assert_eq!(again, line);
    }
});
