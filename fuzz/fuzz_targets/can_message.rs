//! Every CANopen parser that reads a frame off the bus: the frame classifier
//! and the per-service parsers. None may panic; whatever `Message::parse`
//! accepts must emit to a frame that parses to the same message.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::emcy::Emcy;
use protocol::heartbeat::Heartbeat;
use protocol::message::Message;
use protocol::nmt::NmtMessage;
use protocol::sdo::{SdoRequest, SdoResponse};
use protocol::sync::SyncMessage;
use protocol::{CanId, Frame};

fuzz_target!(|input: &[u8]| {
    // Byte 0: flags (bit 0 extended, bit 1 remote); bytes 1..5: identifier;
    // the rest: data (at most 8 bytes are used).
    let Some((&flags, rest)) = input.split_first() else { return };
    if rest.len() < 4 {
        return;
    }
    let raw = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]);
    let data = &rest[4..rest.len().min(12)];
    let id = if flags & 1 != 0 {
        CanId::Extended(raw & 0x1FFF_FFFF)
    } else {
        CanId::Standard((raw & 0x7FF) as u16)
    };
    let frame = if flags & 2 != 0 {
        match Frame::remote(id, (data.len() as u8) & 0x0F) {
            Ok(f) => f,
            Err(_) => return,
        }
    } else {
        match Frame::new(id, data) {
            Ok(f) => f,
            Err(_) => return,
        }
    };
    if let Ok(msg) = Message::parse(&frame) {
        let _ = msg.to_string();
        // Reserved bits (e.g. the top nibble of TIME's milliseconds) are not
        // kept, so the frame need not come back; the message must.
        let again = Message::parse(&msg.emit());
        assert_eq!(again.as_ref(), Ok(&msg), "parse(emit(m)) != m for {frame:?}");
    }
    let _ = NmtMessage::parse(&frame);
    let _ = SyncMessage::parse(&frame);
    let _ = Emcy::parse(&frame);
    let _ = Heartbeat::parse(&frame);
    let _ = SdoRequest::parse(frame.data());
    let _ = SdoResponse::parse(frame.data());
});
