//! drive-sim's configuration loader (`Config::parse`) fed arbitrary text.
//!
//! Invariants: never a panic; every error names the file; an error about a
//! field (unknown, missing, wrong type, out of range) names that field, by
//! a non-empty dotted path that also appears in the message; a
//! configuration it accepts builds a drive (object dictionary, PDOs) and a
//! world (perturbed robot, sensors, initial pose) without a panic, and the
//! world integrates one cycle.
#![no_main]

use drive_sim::config::{Config, ConfigError, DEFAULT_TOML};
use drive_sim::drive::Drive;
use drive_sim::world::{InitialPose, World};
use libfuzzer_sys::fuzz_target;
use protocol::{NodeId, Timestamp};
use std::path::Path;
use std::time::Duration;

fuzz_target!(|input: &[u8]| {
    // Byte 0 odd: the built-in default file with line byte 1 (mod its line
    // count) replaced by the rest, so that most inputs are near-valid files
    // and reach the field checks without a corpus; otherwise the rest as is.
    let Some((&mode, rest)) = input.split_first() else {
        return;
    };
    let text = if mode & 1 == 1 {
        let Some((&line, new)) = rest.split_first() else {
            return;
        };
        let Ok(new) = std::str::from_utf8(new) else {
            return;
        };
        let lines: Vec<&str> = DEFAULT_TOML.lines().collect();
        let at = usize::from(line) % lines.len();
        let mut t = String::with_capacity(DEFAULT_TOML.len() + new.len());
        for (i, l) in lines.iter().enumerate() {
            t.push_str(if i == at { new } else { l });
            t.push('\n');
        }
        t
    } else {
        let Ok(t) = std::str::from_utf8(rest) else {
            return;
        };
        t.to_owned()
    };
    let text = text.as_str();
    let file = Path::new("fuzz.toml");
    match Config::parse(text, file) {
        Ok(cfg) => {
            let node = NodeId::new(1).expect("node 1 is a valid node-ID");
            let drive = Drive::new(node, &cfg, Timestamp::from_duration(Duration::ZERO));
            assert!(drive.od().object(protocol::Index(0x6041)).is_some());
            if let Ok(mut w) = World::new(&cfg, 0, InitialPose::Random) {
                // one cycle, if it is a reasonable number of sub-steps
                let period = Duration::from_micros(u64::from(cfg.drive.cycle_period_us));
                if u64::from(cfg.drive.cycle_period_us) / u64::from(cfg.plant.substep_us) < 10_000 {
                    let _ = w.step([0.1; 4], period);
                }
            }
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(
                msg.starts_with("fuzz.toml:"),
                "error without the file: {msg}"
            );
            match &e {
                ConfigError::Field { field, .. } | ConfigError::Value { field, .. } => {
                    assert!(!field.is_empty(), "field error without a field: {msg}");
                    assert!(
                        msg.contains(&format!("`{field}`")),
                        "message does not name {field}: {msg}"
                    );
                    assert_eq!(e.field(), Some(field.as_str()));
                }
                ConfigError::Syntax { .. } | ConfigError::Read { .. } => {
                    assert_eq!(e.field(), None);
                }
            }
        }
    }
});
