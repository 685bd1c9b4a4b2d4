//! `gateway decode` on recorded logs : every frame is
//! named. The fixtures were recorded over the hub (`drive-sim up --candump`):
//!
//! - `mainjob-start.candump`: the first 480 frames of `gateway run` (boot-ups,
//!   NMT reset communication, SDO identity reads and PDO configuration, NMT
//!   start, enabling), 101 frames of homing and the last 30 (heartbeats).
//! - `emcy-abort.candump`: a python-can session against the simulated drives
//!   that starts node 1, enables it by RPDO1 in its default mapping and then
//!   stops sending RPDOs: the drive's RPDO watchdog sends EMCY 0x8250; then an
//!   SDO read of a missing object (abort 0x06020000) and NMT pre-operational.

use std::path::PathBuf;
use std::process::{Command, Stdio};

use gateway::tools::decode::{Decoder, Kind, decode_log};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn decode(name: &str) -> (String, gateway::tools::decode::Stats) {
    let text = std::fs::read(fixture(name)).expect("fixture");
    let mut out = Vec::new();
    let stats = decode_log(&text[..], &mut out, &mut Decoder::new()).expect("decodes");
    (String::from_utf8(out).expect("UTF-8"), stats)
}

fn has(out: &str, needle: &str) {
    assert!(out.contains(needle), "no line with {needle:?}");
}

#[test]
fn main_job_log_names_every_frame() {
    let (out, stats) = decode("mainjob-start.candump");
    let lines = std::fs::read_to_string(fixture("mainjob-start.candump"))
        .expect("fixture")
        .lines()
        .count() as u64;
    assert_eq!(stats.total, lines);
    assert_eq!(stats.bad_lines, 0);
    assert_eq!(stats.of(Kind::Unknown, 0), 0);
    assert!(
        !out.contains("unknown") && !out.contains("invalid") && !out.contains("not understood")
    );
    // Every PDO is decoded field by field: none is left raw.
    assert!(!out.contains("the mapping has"), "a PDO left raw");
    has(&out, "NMT start all nodes");
    has(&out, "SYNC");
    for n in 1..=4u8 {
        assert!(stats.of(Kind::BootUp, n) >= 1, "boot-up of node {n}");
        assert!(stats.of(Kind::Heartbeat, n) >= 1, "heartbeat of node {n}");
        for k in [
            Kind::SdoRequest,
            Kind::SdoResponse,
            Kind::Tpdo(1),
            Kind::Tpdo(2),
            Kind::Rpdo(1),
        ] {
            assert!(stats.of(k, n) >= 1, "{k} of node {n}");
        }
        has(&out, &format!("boot-up node {n}"));
        has(&out, &format!("NMT reset communication node {n}"));
        has(&out, &format!("heartbeat node {n}: operational"));
        has(
            &out,
            &format!("SDO client->server node {n}: read identity 0x1018:0x01"),
        );
        has(
            &out,
            &format!(
                "SDO client->server node {n}: write TPDO mapping 0x1A00:0x01 expedited 4 bytes 20 00 64 60 (0x60640020) = position actual value 0x6064:0x00 32 bits"
            ),
        );
        has(
            &out,
            &format!(
                "SDO server->client node {n}: read device type 0x1000:0x00 = expedited 4 bytes 92 01 02 00 (0x00020192)"
            ),
        );
        has(&out, &format!("TPDO1 node {n}: position "));
        has(
            &out,
            &format!("TPDO2 node {n}: statusword 0x1237 (operation enabled), digital inputs 0x"),
        );
        has(
            &out,
            &format!("RPDO1 node {n}: controlword 0x000F (enable operation), target torque "),
        );
    }
    // The segmented upload of the device name, segment by segment.
    has(
        &out,
        "read device name 0x1008:0x00 = segmented, 42 bytes follow",
    );
    has(
        &out,
        "upload segment toggle 1 last: 7 bytes 6F 20 64 72 69 76 65 \"o drive\"",
    );
    // The homing mark and a stored touch-probe edge.
    has(&out, "digital inputs 0x00000004 [home]");
    has(&out, "P1+ stored");
    let s = stats.summary(1_000_000);
    assert!(s.contains("611 frames, 0 bad lines"), "{s}");
    assert!(s.contains("bus load: "), "{s}");
}

#[test]
fn emcy_and_abort_log() {
    let (out, stats) = decode("emcy-abort.candump");
    assert_eq!(stats.total, 46);
    assert_eq!(stats.of(Kind::Emcy, 1), 1);
    has(
        &out,
        "081#5082110000000000 EMCY node 1: 0x8250 (RPDO timeout) register 0x11 [generic, communication]",
    );
    has(
        &out,
        "SDO server->client node 1: abort 0x2999:0x00: 0x06020000 Object does not exist in the object dictionary",
    );
    has(&out, "NMT start node 1");
    has(&out, "NMT enter pre-operational all nodes");
    // RPDO1 in the drive's own default mapping (before any remapping).
    has(
        &out,
        "RPDO1 node 1: controlword 0x0006 (shutdown), target torque 0 ‰",
    );
    has(&out, "statusword 0x021F (fault reaction active)");
    has(&out, "statusword 0x0208 (fault)");
    has(
        &out,
        "write modes of operation 0x6060:0x00 expedited 1 byte 0A (0x0A) = cyclic synchronous torque",
    );
}

#[test]
fn the_binary_decodes_files_and_stdin() {
    let bin = env!("CARGO_BIN_EXE_gateway");
    let file = fixture("emcy-abort.candump");
    let out = Command::new(bin)
        .arg("decode")
        .arg(&file)
        .output()
        .expect("gateway runs");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("EMCY node 1: 0x8250"), "{text}");
    assert!(text.contains("summary: 46 frames, 0 bad lines"), "{text}");
    // Standard input, with a bad line: reported with its number, no panic.
    let mut child = Command::new(bin)
        .args(["decode", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("gateway runs");
    {
        use std::io::Write;
        let mut stdin = child.stdin.take().expect("stdin");
        stdin
            .write_all(b"(1.000000) vcan0 080#\n(2.0) vcan0 \xff\xfe\n(3.000000) vcan0 601#40\n")
            .expect("write");
    }
    let out = child.wait_with_output().expect("gateway ends");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("line 2: not a candump -L line"), "{text}");
    assert!(
        text.contains("invalid (SDO has 1 bytes, expected 8): 601#40"),
        "{text}"
    );
    assert!(text.contains("2 frames, 1 bad lines"), "{text}");
    // A missing file is an error naming it.
    let out = Command::new(bin)
        .args(["decode", "/nonexistent/bus.candump"])
        .output()
        .expect("gateway runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/bus.candump"));
}
