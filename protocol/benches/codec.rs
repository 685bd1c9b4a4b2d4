//! Benchmarks of the wire code the gateway runs every cycle (BENCHMARKS.md): the
//! CANopen message codec (parse and emit of the cycle's frames), the SDO
//! codec, an SDO client against an SDO server over an in-memory link
//! (expedited and segmented upload, expedited download), and the candump log
//! line parser.
//!
//! `cargo bench -p protocol --bench codec -- --quick`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use protocol::candump::LogLine;
use protocol::message::Message;
use protocol::od::{Entry, ObjectDictionary};
use protocol::sdo::{ClientEvent, SdoClient, SdoRequest, SdoServer, Transfer};
use protocol::sync::SyncMessage;
use protocol::{CobId, Frame, Index, NodeId, SubIndex, Timestamp};

const NAME: &str = "Moving Slide CiA 402 drive simulator";

fn node() -> NodeId {
    NodeId::new(3).expect("3 is a node-ID")
}

fn od() -> ObjectDictionary {
    ObjectDictionary::builder()
        .var(0x1000, "Device type", Entry::u32(0x0002_0192).constant())
        .var(
            0x1008,
            "Manufacturer device name",
            Entry::string(NAME).constant(),
        )
        .var(0x1017, "Producer heartbeat time", Entry::u16(0))
        .var(0x6064, "Position actual value", Entry::i32(-123_456).ro())
        .build()
        .expect("a consistent dictionary")
}

/// Moves frames between client and server until both are quiet; returns the
/// client's completion.
fn shuttle(c: &mut SdoClient, s: &mut SdoServer) -> Transfer {
    loop {
        let mut moved = false;
        while let Some(f) = c.poll_transmit() {
            s.handle_frame(Timestamp::ZERO, &f);
            moved = true;
        }
        while let Some(f) = s.poll_transmit() {
            c.handle_frame(Timestamp::ZERO, &f);
            moved = true;
        }
        if !moved {
            break;
        }
    }
    match c.poll_event() {
        Some(ClientEvent::Completed(Ok(t))) => t,
        other => panic!("the transfer did not complete: {other:?}"),
    }
}

fn benches(c: &mut Criterion) {
    // The frames of one cycle: SYNC, a TPDO1 (position, velocity), an RPDO1.
    let tpdo = Frame::new(
        CobId::tpdo(1, node()),
        &[0x40, 0xE2, 0x01, 0x00, 0x10, 0x27, 0x00, 0x00],
    )
    .expect("8 bytes");
    let rpdo = Frame::new(
        CobId::rpdo(1, node()),
        &[0x0F, 0x00, 0x2C, 0x01, 0x00, 0x00],
    )
    .expect("6 bytes");
    let sync = SyncMessage::without_counter().emit();
    c.bench_function("message_parse_tpdo", |b| {
        b.iter(|| black_box(Message::parse(black_box(&tpdo))))
    });
    c.bench_function("message_parse_emit_cycle_frames", |b| {
        b.iter(|| {
            for f in [&sync, &tpdo, &rpdo] {
                let m = Message::parse(black_box(f)).expect("valid frames");
                black_box(m.emit());
            }
        })
    });
    let req = SdoRequest::InitiateUpload {
        index: Index(0x6064),
        sub: SubIndex(0),
    }
    .emit();
    c.bench_function("sdo_request_parse_emit", |b| {
        b.iter(|| {
            let r = SdoRequest::parse(black_box(&req)).expect("valid request");
            black_box(r.emit())
        })
    });

    let mut client = SdoClient::new(node());
    let mut server = SdoServer::new(node(), od());
    c.bench_function("sdo_expedited_upload_round_trip", |b| {
        b.iter(|| {
            client
                .start_upload(Timestamp::ZERO, Index(0x6064), SubIndex(0))
                .expect("idle client");
            black_box(shuttle(&mut client, &mut server))
        })
    });
    c.bench_function("sdo_segmented_upload_36_bytes", |b| {
        b.iter(|| {
            client
                .start_upload(Timestamp::ZERO, Index(0x1008), SubIndex(0))
                .expect("idle client");
            black_box(shuttle(&mut client, &mut server))
        })
    });
    c.bench_function("sdo_expedited_download_round_trip", |b| {
        b.iter(|| {
            client
                .start_download(
                    Timestamp::ZERO,
                    Index(0x1017),
                    SubIndex(0),
                    &100u16.to_le_bytes(),
                )
                .expect("idle client");
            black_box(shuttle(&mut client, &mut server))
        })
    });

    let line = "(1700000000.123456) can0 183#40E2010010270000";
    c.bench_function("candump_line_parse", |b| {
        b.iter(|| black_box(LogLine::parse(black_box(line))))
    });
    let parsed = LogLine::parse(line).expect("a valid line");
    c.bench_function("candump_line_format", |b| {
        b.iter(|| black_box(black_box(&parsed).to_string()))
    });
}

criterion_group!(protocol_benches, benches);
criterion_main!(protocol_benches);
