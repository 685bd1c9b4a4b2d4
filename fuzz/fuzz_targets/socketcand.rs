//! The socketcand stream decoder and message parser: arbitrary bytes fed in
//! arbitrary chunks never panic, never grow the buffer without bound, and
//! every decoded message re-emits to bytes that parse to the same message.
#![no_main]

use bus::codec::{Decoder, MAX_MESSAGE_LEN, Message};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|input: &[u8]| {
    let _ = Message::parse(input);
    let mut decoder = Decoder::new();
    // The first byte chooses the chunk size, so partial reads are covered.
    let Some((&chunk, rest)) = input.split_first() else { return };
    let chunk = usize::from(chunk % 16) + 1;
    for piece in rest.chunks(chunk) {
        decoder.feed(piece);
        while let Some(item) = decoder.decode() {
            if let Ok(msg) = item {
                let bytes = msg.to_bytes();
                assert_eq!(Message::parse(&bytes).ok(), Some(msg));
            }
        }
        assert!(decoder.buffered() <= MAX_MESSAGE_LEN + 16);
    }
});
