//! The simulated drive's SDO server with its REAL object dictionary and
//! write validator (`drive_sim::drive::od::sdo_server`), fed arbitrary
//! sequences of request frames with time passing between them.
//!
//! Invariants (CiA 301 §7.2.4): never a panic; at most one response per
//! request, on 0x580 + node-ID, 8 bytes, parseable as an SDO response; no
//! response to a client's abort or to a frame for another node; exactly one
//! response to every other request; every request the codec cannot parse
//! (wrong length, block transfer, unknown command specifier) answered with
//! an abort (command 0x80); every abort code a standard CiA 301 one; the
//! only unsolicited frame is the timeout abort 0x05040000 of a transfer in
//! progress.
#![no_main]

use drive_sim::config::Config;
use drive_sim::drive::od::sdo_server;
use libfuzzer_sys::fuzz_target;
use protocol::sdo::{SdoAbort, SdoRequest, SdoResponse};
use protocol::{CanId, Frame, NodeId, Timestamp};
use std::sync::OnceLock;
use std::time::Duration;

const NODE: u8 = 1;

fn config() -> &'static Config {
    static CFG: OnceLock<Config> = OnceLock::new();
    CFG.get_or_init(Config::default_config)
}

/// The response frame's abort code, if it is an abort; checks the frame.
fn check_response(f: &Frame) -> Option<u32> {
    assert_eq!(f.standard_id(), Some(0x580 + u16::from(NODE)), "{f:?}");
    assert!(!f.is_remote());
    let d = f.data();
    assert_eq!(d.len(), 8, "SDO responses have 8 bytes: {f:?}");
    let parsed = SdoResponse::parse(d);
    assert!(parsed.is_ok(), "unparseable response {d:02X?}: {parsed:?}");
    if d[0] == 0x80 {
        let code = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
        assert!(
            !matches!(SdoAbort::from_code(code), SdoAbort::Other(_)),
            "abort code 0x{code:08X} is not in CiA 301 Table 22"
        );
        Some(code)
    } else {
        None
    }
}

fuzz_target!(|input: &[u8]| {
    let node = NodeId::new(NODE).expect("node 1 is a valid node-ID");
    let mut server = sdo_server(node, config());
    let mut now = Timestamp::from_duration(Duration::ZERO);
    // Records of 10 bytes: flags, length, 8 data bytes.
    // flags bits 0–1: time before the frame (0, 1 ms, 300 ms, 1.5 s: past
    // the server's 1 s transfer timeout); bit 2: the length byte applies
    // (0..=8, else 8); bit 3: address another node; bit 4: remote frame.
    for rec in input.chunks(10) {
        let Some((&flags, rest)) = rec.split_first() else {
            return;
        };
        let Some((&len, data)) = rest.split_first() else {
            return;
        };
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        let n = if flags & 0x04 != 0 {
            usize::from(len % 9)
        } else {
            8
        };
        let dt = match flags & 0x03 {
            0 => Duration::ZERO,
            1 => Duration::from_millis(1),
            2 => Duration::from_millis(300),
            _ => Duration::from_millis(1500),
        };
        now = now + dt;
        // time passes: only a transfer in progress may speak, with 0x05040000
        let due = server.poll_timeout().is_some_and(|t| now >= t);
        server.handle_timeout(now);
        let mut unsolicited = 0;
        while let Some(f) = server.poll_transmit() {
            unsolicited += 1;
            assert!(due, "a frame without a request or a timeout: {f:?}");
            assert_eq!(check_response(&f), Some(0x0504_0000), "timeout abort");
        }
        assert!(unsolicited <= 1);
        assert!(!server.is_busy() || !due, "a timed-out transfer still open");

        let other_node = flags & 0x08 != 0;
        let id = if other_node {
            0x600 + u16::from(NODE) + 1
        } else {
            0x600 + u16::from(NODE)
        };
        let remote = flags & 0x10 != 0;
        let frame = if remote {
            Frame::remote(CanId::Standard(id), n as u8)
        } else {
            Frame::new(CanId::Standard(id), &bytes[..n])
        }
        .expect("a standard identifier with at most 8 bytes is a frame");
        server.handle_frame(now, &frame);
        let responses: Vec<Frame> = std::iter::from_fn(|| server.poll_transmit()).collect();
        while server.poll_event().is_some() {}
        if other_node || remote {
            assert!(
                responses.is_empty(),
                "answered a frame not for it: {responses:?}"
            );
            continue;
        }
        assert!(
            responses.len() <= 1,
            "{} responses to one request",
            responses.len()
        );
        match SdoRequest::parse(&bytes[..n]) {
            Ok(SdoRequest::Abort { .. }) => {
                assert!(
                    responses.is_empty(),
                    "answered a client abort: {responses:?}"
                );
            }
            Ok(_) => {
                assert_eq!(responses.len(), 1, "no response to {:02X?}", &bytes[..n]);
                check_response(&responses[0]);
            }
            Err(_) => {
                assert_eq!(
                    responses.len(),
                    1,
                    "malformed {:02X?} unanswered",
                    &bytes[..n]
                );
                assert!(
                    check_response(&responses[0]).is_some(),
                    "malformed request {:02X?} not aborted: {:?}",
                    &bytes[..n],
                    responses[0]
                );
            }
        }
    }
});
