//! The socketcand ASCII protocol, sans-IO: typed messages with `parse`/`emit`
//! and an incremental [`Decoder`] that frames `< … >` out of a byte stream.
//!
//! Wire format (socketcand's rawmode, as the linux-can socketcand daemon and
//! python-can's `socketcand` interface speak it):
//!
//! | message | direction | example |
//! |---|---|---|
//! | `< hi >` | server → client, on connect | `< hi >` |
//! | `< open CH >` | client → server | `< open vcan0 >` |
//! | `< ok >` | server → client, after `open` and after `rawmode` | `< ok >` |
//! | `< rawmode >` | client → server | `< rawmode >` |
//! | `< bcmmode >` | client → server, back to BCM mode (answered `< ok >`) | `< bcmmode >` |
//! | `< subscribe S US ID >` | client → server, BCM mode: receive identifier `ID` | `< subscribe 0 0 181 >` |
//! | `< unsubscribe ID >` | client → server, BCM mode | `< unsubscribe 181 >` |
//! | `< echo >` | both (keep-alive; the server answers `< echo >`) | `< echo >` |
//! | `< frame ID SECS.USECS DATA >` | server → client | `< frame 123 1700000000.000000 DEADBEEF >` |
//! | `< send ID DLC B0 B1 … >` | client → server | `< send 123 4 de ad be ef >` |
//! | `< error ID SECS.USECS >` | server → client, a CAN error frame | `< error 004 1700000000.000000 >` |
//! | `< error TEXT >` | server → client, a refused command | `< error unknown command >` |
//!
//! Identifiers are hex: 3 digits for a standard (11-bit) id, 8 for an extended
//! (29-bit) one. `< frame >` data is one contiguous upper-case hex string and a
//! frame without data keeps the empty field (`< frame 080 1700000000.000000  >`,
//! two spaces), because python-can splits the message on single spaces.
//! `< send >` bytes are separate tokens; python-can writes them in lower-case
//! hex without zero padding (`a`, not `0a`) and the DLC in hex, so both
//! spellings are read.
//!
//! BCM mode (socketcand's default after `< open >`): the client receives only
//! the identifiers it subscribed to; `< send >` works in both modes. This
//! crate's hub and client use BCM mode's subscriptions as a receive filter
//! (crate::ReceiveFilter); python-can stays in rawmode.
//!
//! Remote (RTR) frames have no spelling in socketcand's rawmode. This crate
//! adds two messages of its own for them, understood by its hub and its client
//! only: `< rtr ID SECS.USECS DLC >` (server → client) and `< sendrtr ID DLC >`
//! (client → server). python-can logs a warning for `< rtr >` and skips it.
//!
//! Parsing never panics on any input; it returns a [`DecodeError`].

use core::fmt;
use core::time::Duration;

use bytes::{Buf, BytesMut};
use protocol::{CanId, Frame};

/// Longest message the decoder accepts, `<` and `>` included. The longest
/// legitimate one (`< frame 1FFFFFFF SECS.USECS 0011223344556677 >` with a
/// 20-digit seconds field) is about 70 bytes; python-can gives up at 200.
pub const MAX_MESSAGE_LEN: usize = 256;

/// One socketcand message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Message {
    /// `< hi >`: the server's greeting.
    Hi,
    /// `< ok >`: the server accepted `open` or `rawmode`.
    Ok,
    /// `< open CH >`: the client asks for channel (interface) `CH`.
    Open {
        /// Channel name: one token, no white space, no `<` or `>`.
        channel: String,
    },
    /// `< rawmode >`: the client asks for raw frames.
    RawMode,
    /// `< echo >`: keep-alive; the server answers with the same.
    Echo,
    /// `< bcmmode >`: the client asks to go back to BCM mode (from rawmode).
    BcmMode,
    /// `< subscribe S US ID >`: in BCM mode, receive every frame with
    /// identifier `id`, at most once per `interval` (zero: every frame).
    Subscribe {
        /// socketcand's throttle interval (`S` seconds, `US` microseconds).
        interval: Duration,
        /// The identifier.
        id: CanId,
    },
    /// `< unsubscribe ID >`: in BCM mode, stop receiving identifier `id`.
    Unsubscribe {
        /// The identifier.
        id: CanId,
    },
    /// `< frame … >` (or this crate's `< rtr … >` for a remote frame): a frame
    /// the server received on the bus at `timestamp` (since the Unix epoch).
    Frame {
        /// The frame.
        frame: Frame,
        /// Reception time, microsecond resolution on the wire.
        timestamp: Duration,
    },
    /// `< send … >` (or this crate's `< sendrtr … >` for a remote frame): a
    /// frame the client wants on the bus.
    Send {
        /// The frame.
        frame: Frame,
    },
    /// `< error ID SECS.USECS >`: a CAN error frame seen by the server.
    ErrorFrame {
        /// The error class bits (the identifier without the error flag).
        class: u32,
        /// Reception time, microsecond resolution on the wire.
        timestamp: Duration,
    },
    /// `< error TEXT >`: the server refused a command.
    Error {
        /// The server's words, tokens joined by single spaces.
        text: String,
    },
}

/// Why a byte stream or one message could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Bytes outside any `< … >`; they were discarded up to the next `<`.
    #[error("{len} byte(s) outside a < … > message, discarded: {preview:?}")]
    Garbage {
        /// How many bytes were discarded.
        len: usize,
        /// The first of them, lossily as text.
        preview: String,
    },
    /// No `>` within [`MAX_MESSAGE_LEN`] bytes; the bytes were discarded.
    #[error("message longer than {MAX_MESSAGE_LEN} bytes without a closing '>', discarded")]
    TooLong,
    /// A complete `< … >` that is not a valid message.
    #[error("bad socketcand message {text:?}: {reason}")]
    Malformed {
        /// The message as received (lossily as text).
        text: String,
        /// What is wrong with it.
        reason: MessageError,
    },
}

/// What is wrong with one `< … >` message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MessageError {
    /// Bytes that are not printable ASCII.
    #[error("not printable ASCII")]
    NotAscii,
    /// `< >` with no command.
    #[error("no command")]
    Empty,
    /// A command this crate does not know.
    #[error("unknown command {0:?}")]
    UnknownCommand(String),
    /// Too few or too many fields for the command.
    #[error("{command} takes {expected} field(s), found {found}")]
    WrongFieldCount {
        /// The command.
        command: &'static str,
        /// What it takes, in words.
        expected: &'static str,
        /// How many fields there were.
        found: usize,
    },
    /// An identifier that is not 3 (standard) or 8 (extended) hex digits in range.
    #[error("identifier {0:?} is not 3 (standard) or 8 (extended) hex digits in range")]
    BadId(String),
    /// A `< subscribe >` interval that is not two decimal numbers.
    #[error("interval {0:?} is not SECONDS MICROSECONDS")]
    BadInterval(String),
    /// A timestamp that is not `SECONDS.FRACTION`.
    #[error("timestamp {0:?} is not SECONDS.MICROSECONDS")]
    BadTimestamp(String),
    /// A data length code that is not 0..=8.
    #[error("data length {0:?} is not 0..=8")]
    BadDlc(String),
    /// Data that is not hex bytes, or more than 8 of them.
    #[error("data {0:?} is not 0..=8 hex bytes")]
    BadData(String),
    /// `< send >` with a DLC that does not match the number of bytes.
    #[error("data length code {dlc} but {found} data byte(s)")]
    DlcMismatch {
        /// The DLC field.
        dlc: u8,
        /// The number of byte fields.
        found: usize,
    },
}

impl Message {
    /// Parse one complete message, `<` to `>` inclusive. Surrounding white
    /// space is ignored.
    pub fn parse(bytes: &[u8]) -> Result<Message, MessageError> {
        if !bytes
            .iter()
            .all(|b| b.is_ascii_graphic() || b.is_ascii_whitespace())
        {
            return Err(MessageError::NotAscii);
        }
        // Checked above: every byte is ASCII.
        let text = core::str::from_utf8(bytes).map_err(|_| MessageError::NotAscii)?;
        let inner = text
            .trim()
            .strip_prefix('<')
            .and_then(|t| t.strip_suffix('>'))
            .ok_or(MessageError::Empty)?;
        let mut fields = inner.split_ascii_whitespace();
        let command = fields.next().ok_or(MessageError::Empty)?;
        let args: Vec<&str> = fields.collect();
        let count = |command: &'static str, expected: &'static str, ok: bool| {
            if ok {
                Ok(())
            } else {
                Err(MessageError::WrongFieldCount {
                    command,
                    expected,
                    found: args.len(),
                })
            }
        };
        match command {
            "hi" => count("hi", "no", args.is_empty()).map(|()| Message::Hi),
            "ok" => count("ok", "no", args.is_empty()).map(|()| Message::Ok),
            "rawmode" => count("rawmode", "no", args.is_empty()).map(|()| Message::RawMode),
            "echo" => count("echo", "no", args.is_empty()).map(|()| Message::Echo),
            "bcmmode" => count("bcmmode", "no", args.is_empty()).map(|()| Message::BcmMode),
            "subscribe" => {
                count("subscribe", "3", args.len() == 3)?;
                let bad = || MessageError::BadInterval(args[..2].join(" "));
                let secs: u64 = parse_decimal(args[0]).ok_or_else(bad)?;
                let micros: u64 = parse_decimal(args[1]).ok_or_else(bad)?;
                let interval = Duration::from_secs(secs)
                    .checked_add(Duration::from_micros(micros))
                    .ok_or_else(bad)?;
                let id = parse_subscribed_id(args[2])?;
                Ok(Message::Subscribe { interval, id })
            }
            "unsubscribe" => {
                count("unsubscribe", "1", args.len() == 1)?;
                let id = parse_subscribed_id(args[0])?;
                Ok(Message::Unsubscribe { id })
            }
            "open" => {
                count("open", "1", args.len() == 1)?;
                Ok(Message::Open {
                    channel: args[0].to_owned(),
                })
            }
            "frame" => {
                count("frame", "2 or more", args.len() >= 2)?;
                let id = parse_id(args[0])?;
                let timestamp = parse_timestamp(args[1])?;
                let data = parse_frame_data(&args[2..])?;
                let frame = Frame::new(id, &data.bytes[..data.len])
                    .map_err(|_| MessageError::BadData(args[2..].join(" ")))?;
                Ok(Message::Frame { frame, timestamp })
            }
            "rtr" => {
                count("rtr", "3", args.len() == 3)?;
                let id = parse_id(args[0])?;
                let timestamp = parse_timestamp(args[1])?;
                let dlc = parse_dlc(args[2])?;
                let frame =
                    Frame::remote(id, dlc).map_err(|_| MessageError::BadDlc(args[2].into()))?;
                Ok(Message::Frame { frame, timestamp })
            }
            "send" => {
                count("send", "2 to 10", (2..=10).contains(&args.len()))?;
                let id = parse_id(args[0])?;
                let dlc = parse_dlc(args[1])?;
                let bytes = &args[2..];
                if bytes.len() != usize::from(dlc) {
                    return Err(MessageError::DlcMismatch {
                        dlc,
                        found: bytes.len(),
                    });
                }
                let mut data = [0u8; 8];
                for (slot, token) in data.iter_mut().zip(bytes) {
                    *slot = parse_byte(token)?;
                }
                let frame = Frame::new(id, &data[..usize::from(dlc)])
                    .map_err(|_| MessageError::BadDlc(args[1].into()))?;
                Ok(Message::Send { frame })
            }
            "sendrtr" => {
                count("sendrtr", "2", args.len() == 2)?;
                let id = parse_id(args[0])?;
                let dlc = parse_dlc(args[1])?;
                let frame =
                    Frame::remote(id, dlc).map_err(|_| MessageError::BadDlc(args[1].into()))?;
                Ok(Message::Send { frame })
            }
            "error" => {
                if let [class, ts] = args[..]
                    && let Some(class) = parse_error_class(class)
                    && let Ok(timestamp) = parse_timestamp(ts)
                {
                    return Ok(Message::ErrorFrame { class, timestamp });
                }
                Ok(Message::Error {
                    text: args.join(" "),
                })
            }
            other => Err(MessageError::UnknownCommand(
                other.chars().take(32).collect(),
            )),
        }
    }

    /// Append the canonical spelling of this message to `out` (no line
    /// terminator; socketcand uses none).
    pub fn emit(&self, out: &mut Vec<u8>) {
        use std::io::Write;
        // Writing into a Vec cannot fail.
        let _ = write!(out, "{self}");
    }

    /// The canonical spelling as bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(48);
        self.emit(&mut out);
        out
    }
}

impl fmt::Display for Message {
    /// The canonical wire spelling, e.g. `< frame 123 1700000000.000000 DEADBEEF >`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Message::Hi => f.write_str("< hi >"),
            Message::Ok => f.write_str("< ok >"),
            Message::RawMode => f.write_str("< rawmode >"),
            Message::Echo => f.write_str("< echo >"),
            Message::BcmMode => f.write_str("< bcmmode >"),
            Message::Subscribe { interval, id } => write!(
                f,
                "< subscribe {} {} {id} >",
                interval.as_secs(),
                interval.subsec_micros()
            ),
            Message::Unsubscribe { id } => write!(f, "< unsubscribe {id} >"),
            Message::Open { channel } => write!(f, "< open {channel} >"),
            Message::Frame { frame, timestamp } if frame.is_remote() => write!(
                f,
                "< rtr {} {}.{:06} {} >",
                frame.id(),
                timestamp.as_secs(),
                timestamp.subsec_micros(),
                frame.dlc()
            ),
            Message::Frame { frame, timestamp } => {
                write!(
                    f,
                    "< frame {} {}.{:06} ",
                    frame.id(),
                    timestamp.as_secs(),
                    timestamp.subsec_micros()
                )?;
                for b in frame.data() {
                    write!(f, "{b:02X}")?;
                }
                f.write_str(" >")
            }
            Message::Send { frame } if frame.is_remote() => {
                write!(f, "< sendrtr {} {} >", frame.id(), frame.dlc())
            }
            Message::Send { frame } => {
                write!(f, "< send {} {}", frame.id(), frame.dlc())?;
                for b in frame.data() {
                    write!(f, " {b:02X}")?;
                }
                f.write_str(" >")
            }
            Message::ErrorFrame { class, timestamp } => write!(
                f,
                "< error {class:03X} {}.{:06} >",
                timestamp.as_secs(),
                timestamp.subsec_micros()
            ),
            Message::Error { text } if text.is_empty() => f.write_str("< error >"),
            Message::Error { text } => write!(f, "< error {text} >"),
        }
    }
}

/// Incremental framing of `< … >` messages out of a byte stream.
///
/// Feed it whatever a read returned (part of a message, several messages,
/// garbage) and call [`Decoder::decode`] until it answers `None`. White space
/// between messages is skipped; anything else outside `< … >` is reported as
/// [`DecodeError::Garbage`] and discarded up to the next `<`, so that the
/// stream resynchronises. Every `Some` answer consumes at least one byte.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: BytesMut,
}

impl Decoder {
    /// An empty decoder.
    pub fn new() -> Decoder {
        Decoder {
            buf: BytesMut::with_capacity(4096),
        }
    }

    /// Append received bytes.
    pub fn feed(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The buffer to read into directly (for `AsyncReadExt::read_buf`).
    pub fn buffer_mut(&mut self) -> &mut BytesMut {
        &mut self.buf
    }

    /// Bytes received but not yet decoded.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// The next message, an error for the next unreadable stretch, or `None`
    /// when more bytes are needed.
    pub fn decode(&mut self) -> Option<Result<Message, DecodeError>> {
        let skip = self
            .buf
            .iter()
            .position(|b| !b.is_ascii_whitespace())
            .unwrap_or(self.buf.len());
        self.buf.advance(skip);
        let first = *self.buf.first()?;
        if first != b'<' {
            let len = self
                .buf
                .iter()
                .position(|&b| b == b'<')
                .unwrap_or(self.buf.len());
            return Some(Err(self.discard(len)));
        }
        // A second '<' before the closing '>' means the first message was cut:
        // discard up to the second one and resynchronise there.
        let end = self.buf[1..].iter().position(|&b| b == b'<' || b == b'>');
        match end.map(|i| (i + 1, self.buf[i + 1])) {
            Some((i, b'>')) if i < MAX_MESSAGE_LEN => {
                let raw = self.buf.split_to(i + 1);
                Some(
                    Message::parse(&raw).map_err(|reason| DecodeError::Malformed {
                        text: String::from_utf8_lossy(&raw).chars().take(80).collect(),
                        reason,
                    }),
                )
            }
            Some((i, b'<')) if i < MAX_MESSAGE_LEN => Some(Err(self.discard(i))),
            Some(_) => {
                self.drop_too_long();
                Some(Err(DecodeError::TooLong))
            }
            None if self.buf.len() >= MAX_MESSAGE_LEN => {
                self.drop_too_long();
                Some(Err(DecodeError::TooLong))
            }
            None => None,
        }
    }

    fn discard(&mut self, len: usize) -> DecodeError {
        let gone = self.buf.split_to(len);
        DecodeError::Garbage {
            len,
            preview: String::from_utf8_lossy(&gone[..len.min(32)]).into_owned(),
        }
    }

    /// Drop an over-long message: everything up to the next `<` after its
    /// start, or the whole buffer.
    fn drop_too_long(&mut self) {
        let next = self.buf[1..]
            .iter()
            .position(|&b| b == b'<')
            .map_or(self.buf.len(), |i| i + 1);
        self.buf.advance(next);
    }
}

struct FrameData {
    bytes: [u8; 8],
    len: usize,
}

/// 3 hex digits: standard id; 8: extended id (socketcand's and python-can's rule).
fn parse_id(text: &str) -> Result<CanId, MessageError> {
    let bad = || MessageError::BadId(text.chars().take(16).collect());
    if !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(bad());
    }
    match text.len() {
        3 => u16::from_str_radix(text, 16)
            .ok()
            .and_then(|v| CanId::standard(v).ok())
            .ok_or_else(bad),
        8 => u32::from_str_radix(text, 16)
            .ok()
            .and_then(|v| CanId::extended(v).ok())
            .ok_or_else(bad),
        _ => Err(bad()),
    }
}

/// The identifier of `< subscribe >` / `< unsubscribe >`: socketcand reads
/// it with `%x`, so 1..=3 hex digits are a standard identifier (if ≤ 0x7FF)
/// and 8 an extended one.
fn parse_subscribed_id(text: &str) -> Result<CanId, MessageError> {
    match text.len() {
        1 | 2 => parse_id(&format!("{text:0>3}")),
        _ => parse_id(text),
    }
}

/// A decimal number of at most 19 digits (no sign).
fn parse_decimal(text: &str) -> Option<u64> {
    if text.is_empty() || text.len() > 19 || !text.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    text.parse().ok()
}

/// The error class of `< error ID SECS.USECS >`: 1..=8 hex digits, 29 bits.
fn parse_error_class(text: &str) -> Option<u32> {
    if text.is_empty() || text.len() > 8 || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    u32::from_str_radix(text, 16)
        .ok()
        .filter(|v| *v <= CanId::MAX_EXTENDED)
}

/// `SECONDS.FRACTION` with 1..=9 fraction digits (socketcand writes 6).
fn parse_timestamp(text: &str) -> Result<Duration, MessageError> {
    let bad = || MessageError::BadTimestamp(text.chars().take(32).collect());
    let (secs, frac) = text.split_once('.').ok_or_else(bad)?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if !digits(secs) || !digits(frac) || frac.len() > 9 || secs.len() > 20 {
        return Err(bad());
    }
    let secs: u64 = secs.parse().map_err(|_| bad())?;
    let frac_value: u32 = frac.parse().map_err(|_| bad())?;
    // Checked above: 1..=9 digits, so the scale is 1..=10^8 and the product < 10^9.
    let nanos = frac_value * 10u32.pow(9 - frac.len() as u32);
    // The protocol's unit is the microsecond (socketcand writes six digits):
    // finer digits are dropped, so that what is parsed re-emits unchanged.
    Ok(Duration::new(secs, nanos - nanos % 1_000))
}

/// DLC as python-can writes it (`{:X}`) or decimal: one digit 0..=8.
fn parse_dlc(text: &str) -> Result<u8, MessageError> {
    match text.as_bytes() {
        [d @ b'0'..=b'8'] => Ok(d - b'0'),
        _ => Err(MessageError::BadDlc(text.chars().take(8).collect())),
    }
}

/// One `< send >` byte: 1 or 2 hex digits, either case (`a`, `0a`, `0A`).
fn parse_byte(text: &str) -> Result<u8, MessageError> {
    if (1..=2).contains(&text.len()) && text.bytes().all(|b| b.is_ascii_hexdigit()) {
        u8::from_str_radix(text, 16).map_err(|_| MessageError::BadData(text.into()))
    } else {
        Err(MessageError::BadData(text.chars().take(16).collect()))
    }
}

/// `< frame >` data: nothing (no data), one contiguous hex string
/// (`DEADBEEF`, socketcand's spelling) or separate 2-digit bytes.
fn parse_frame_data(tokens: &[&str]) -> Result<FrameData, MessageError> {
    let bad = || MessageError::BadData(tokens.join(" ").chars().take(32).collect());
    let mut out = FrameData {
        bytes: [0; 8],
        len: 0,
    };
    for token in tokens {
        let t = token.as_bytes();
        if t.len() % 2 != 0 || !t.iter().all(u8::is_ascii_hexdigit) {
            return Err(bad());
        }
        for pair in t.chunks_exact(2) {
            let slot = out.bytes.get_mut(out.len).ok_or_else(bad)?;
            *slot = hex(pair[0]) << 4 | hex(pair[1]);
            out.len += 1;
        }
    }
    Ok(out)
}

/// Value of an ASCII hex digit already checked with `is_ascii_hexdigit`.
fn hex(b: u8) -> u8 {
    match b {
        b'0'..=b'9' => b - b'0',
        b'a'..=b'f' => b - b'a' + 10,
        b'A'..=b'F' => b - b'A' + 10,
        _ => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const TS: Duration = Duration::new(1_700_000_000, 123_456_000);

    fn std_id(id: u16) -> CanId {
        CanId::Standard(id)
    }

    fn decode_all(bytes: &[u8]) -> Vec<Result<Message, DecodeError>> {
        let mut d = Decoder::new();
        d.feed(bytes);
        std::iter::from_fn(|| d.decode()).collect()
    }

    /// Found by the fuzz target `socketcand` (120 s run): nine fraction
    /// digits were kept as nanoseconds but re-emitted as microseconds.
    #[test]
    fn finer_than_microsecond_timestamps_round_trip() {
        let m = Message::parse(b"< error 0F 2222222.444444888 >").expect("an error frame");
        assert_eq!(
            m,
            Message::ErrorFrame {
                class: 0x0F,
                timestamp: Duration::new(2_222_222, 444_444_000),
            }
        );
        assert_eq!(Message::parse(&m.to_bytes()).ok(), Some(m));
    }

    #[test]
    fn handshake_fixtures() {
        // 3C 20 68 69 20 3E = "< hi >": no newline, exactly 6 bytes.
        assert_eq!(Message::Hi.to_bytes(), b"\x3C\x20\x68\x69\x20\x3E");
        assert_eq!(Message::Ok.to_bytes(), b"< ok >");
        assert_eq!(Message::RawMode.to_bytes(), b"< rawmode >");
        assert_eq!(Message::Echo.to_bytes(), b"< echo >");
        let open = Message::Open {
            channel: "vcan0".into(),
        };
        assert_eq!(open.to_bytes(), b"< open vcan0 >");
        for m in [
            Message::Hi,
            Message::Ok,
            Message::RawMode,
            Message::Echo,
            open,
        ] {
            assert_eq!(Message::parse(&m.to_bytes()), Ok(m));
        }
    }

    #[test]
    fn bcm_mode_fixtures() {
        assert_eq!(Message::BcmMode.to_bytes(), b"< bcmmode >");
        let sub = Message::Subscribe {
            interval: Duration::ZERO,
            id: std_id(0x181),
        };
        assert_eq!(sub.to_bytes(), b"< subscribe 0 0 181 >");
        let throttled = Message::Subscribe {
            interval: Duration::from_micros(1_500_000),
            id: CanId::Extended(0x1AAA_AAAA),
        };
        assert_eq!(throttled.to_bytes(), b"< subscribe 1 500000 1AAAAAAA >");
        let unsub = Message::Unsubscribe { id: std_id(0x77F) };
        assert_eq!(unsub.to_bytes(), b"< unsubscribe 77F >");
        for m in [Message::BcmMode, sub, throttled, unsub] {
            assert_eq!(Message::parse(&m.to_bytes()), Ok(m));
        }
        // socketcand reads the identifier with %x: one or two digits are a
        // standard identifier too.
        assert_eq!(
            Message::parse(b"< subscribe 0 0 80 >"),
            Ok(Message::Subscribe {
                interval: Duration::ZERO,
                id: std_id(0x080)
            })
        );
        assert_eq!(
            Message::parse(b"< unsubscribe 0 >"),
            Ok(Message::Unsubscribe { id: std_id(0) })
        );
        for bad in [
            &b"< subscribe 0 181 >"[..],
            b"< subscribe -1 0 181 >",
            b"< subscribe 0 0 800 >",
            b"< subscribe 0 0 1234 >",
            b"< subscribe 99999999999999999999 0 181 >",
            b"< unsubscribe >",
            b"< bcmmode now >",
        ] {
            assert!(
                Message::parse(bad).is_err(),
                "{:?}",
                String::from_utf8_lossy(bad)
            );
        }
    }

    #[test]
    fn frame_fixtures() {
        let f = Frame::from_array(std_id(0x123), [0xDE, 0xAD, 0xBE, 0xEF]);
        let m = Message::Frame {
            frame: f,
            timestamp: TS,
        };
        // "< frame " + id "123" (3 hex digits, standard) + " " + secs "." micros
        // (6 digits) + " " + data contiguous upper-case hex + " >"
        assert_eq!(m.to_string(), "< frame 123 1700000000.123456 DEADBEEF >");

        // SYNC: no data keeps the empty field, two spaces before '>'.
        let sync = Message::Frame {
            frame: Frame::from_array(std_id(0x080), []),
            timestamp: Duration::new(1_700_000_000, 0),
        };
        assert_eq!(sync.to_bytes(), b"< frame 080 1700000000.000000  >");
        assert_eq!(
            Message::parse(b"< frame 080 1700000000.000000  >"),
            Ok(sync)
        );

        // Extended: 8 hex digits.
        let x = Message::Frame {
            frame: Frame::from_array(CanId::Extended(0x1ABC_DEF0), [0x01]),
            timestamp: TS,
        };
        assert_eq!(x.to_string(), "< frame 1ABCDEF0 1700000000.123456 01 >");
        // An extended id below 0x800 is still extended: the digit count decides.
        let low = Message::parse(b"< frame 00000123 1.000000 00 >").unwrap();
        assert!(
            matches!(low, Message::Frame { frame, .. } if frame.id() == CanId::Extended(0x123))
        );

        // Other servers space the bytes; both are read.
        assert_eq!(
            Message::parse(b"< frame 123 1700000000.123456 DE AD BE EF >"),
            Ok(m)
        );
        // Fewer fraction digits are scaled.
        let t = Message::parse(b"< frame 123 1680000000.5 01 >").unwrap();
        assert!(
            matches!(t, Message::Frame { timestamp, .. } if timestamp == Duration::from_millis(1_680_000_000_500))
        );
    }

    #[test]
    fn send_fixtures() {
        let f = Frame::from_array(
            std_id(0x60A),
            [0x2B, 0x17, 0x10, 0x00, 0xE8, 0x03, 0x00, 0x00],
        );
        let m = Message::Send { frame: f };
        assert_eq!(m.to_string(), "< send 60A 8 2B 17 10 00 E8 03 00 00 >");
        // python-can: lower-case, no zero padding, DLC in hex.
        assert_eq!(
            Message::parse(b"< send 60A 8 2b 17 10 0 e8 3 0 0 >"),
            Ok(m.clone())
        );
        // python-can's SYNC: empty byte string, so two spaces.
        assert_eq!(
            Message::parse(b"< send 080 0  >"),
            Ok(Message::Send {
                frame: Frame::from_array(std_id(0x80), [])
            })
        );
        let x = Message::parse(b"< send 18FF0102 2 a ff >").unwrap();
        assert_eq!(
            x,
            Message::Send {
                frame: Frame::from_array(CanId::Extended(0x18FF_0102), [0x0A, 0xFF])
            }
        );
    }

    #[test]
    fn remote_and_error_fixtures() {
        let r = Message::Frame {
            frame: Frame::remote(std_id(0x701), 1).unwrap(),
            timestamp: TS,
        };
        assert_eq!(r.to_string(), "< rtr 701 1700000000.123456 1 >");
        let s = Message::Send {
            frame: Frame::remote(CanId::Extended(0x1234_5678), 0).unwrap(),
        };
        assert_eq!(s.to_string(), "< sendrtr 12345678 0 >");
        // socketcand's error frame: class and time; python-can reads the same.
        let e = Message::parse(b"< error 004 1700000000.123456 >").unwrap();
        assert_eq!(
            e,
            Message::ErrorFrame {
                class: 0x004,
                timestamp: TS
            }
        );
        let text = Message::parse(b"< error could not open bus >").unwrap();
        assert_eq!(
            text,
            Message::Error {
                text: "could not open bus".into()
            }
        );
        for m in [r, s, e, text] {
            assert_eq!(Message::parse(&m.to_bytes()), Ok(m));
        }
    }

    #[test]
    fn malformed_messages_are_clear_errors() {
        use MessageError::*;
        type Case = (&'static [u8], fn(&MessageError) -> bool);
        let cases: &[Case] = &[
            (b"< >", |e| matches!(e, Empty)),
            (b"< hello >", |e| matches!(e, UnknownCommand(_))),
            (b"< hi there >", |e| matches!(e, WrongFieldCount { .. })),
            (b"< open >", |e| matches!(e, WrongFieldCount { .. })),
            (b"< frame 123 >", |e| matches!(e, WrongFieldCount { .. })),
            (b"< frame 12 1.000000 00 >", |e| matches!(e, BadId(_))),
            (b"< frame 800 1.000000 00 >", |e| matches!(e, BadId(_))),
            (b"< frame 20000000 1.000000 00 >", |e| matches!(e, BadId(_))),
            (b"< frame 123 1,5 00 >", |e| matches!(e, BadTimestamp(_))),
            (b"< frame 123 1.0000000000 00 >", |e| {
                matches!(e, BadTimestamp(_))
            }),
            (b"< frame 123 1.000000 0 >", |e| matches!(e, BadData(_))),
            (b"< frame 123 1.000000 000000000000000000 >", |e| {
                matches!(e, BadData(_))
            }),
            (b"< send 123 9 >", |e| matches!(e, BadDlc(_))),
            (b"< send 123 2 01 >", |e| {
                matches!(e, DlcMismatch { dlc: 2, found: 1 })
            }),
            (b"< send 123 1 100 >", |e| matches!(e, BadData(_))),
            (b"< send 123 1 zz >", |e| matches!(e, BadData(_))),
            (b"< hi \xff >", |e| matches!(e, NotAscii)),
            (b"< hi \x00 >", |e| matches!(e, NotAscii)),
        ];
        for (bytes, ok) in cases {
            let err = Message::parse(bytes).expect_err(&String::from_utf8_lossy(bytes));
            assert!(
                ok(&err),
                "{:?} gave {err:?}",
                String::from_utf8_lossy(bytes)
            );
            assert!(!err.to_string().is_empty());
        }
    }

    #[test]
    fn decoder_handles_partial_and_coalesced_reads() {
        let stream = b"< hi >< ok >\n< frame 080 1700000000.000000  >< frame 181 1.000001 0102 >";
        let whole = decode_all(stream);
        assert_eq!(whole.len(), 4);
        assert!(whole.iter().all(Result::is_ok));
        // Byte by byte gives the same messages.
        let mut d = Decoder::new();
        let mut one_by_one = Vec::new();
        for b in stream {
            d.feed(&[*b]);
            while let Some(m) = d.decode() {
                one_by_one.push(m);
            }
        }
        assert_eq!(one_by_one, whole);
        assert_eq!(d.buffered(), 0);
        // A half message waits for the rest.
        let mut d = Decoder::new();
        d.feed(b"< frame 123 1.000000 DE");
        assert_eq!(d.decode(), None);
        d.feed(b"AD >");
        assert!(matches!(d.decode(), Some(Ok(Message::Frame { .. }))));
    }

    #[test]
    fn decoder_resynchronises_after_garbage() {
        let got = decode_all(b"GET / HTTP/1.1\r\n< hi >< frame 12");
        assert!(
            matches!(&got[0], Err(DecodeError::Garbage { len: 16, .. })),
            "{got:?}"
        );
        assert_eq!(got[1], Ok(Message::Hi));
        assert_eq!(got.len(), 2);
        // A message cut by a new '<' is discarded up to that '<'.
        let got = decode_all(b"< frame 123 < ok >");
        assert!(matches!(&got[0], Err(DecodeError::Garbage { .. })));
        assert_eq!(got[1], Ok(Message::Ok));
        // A message that never closes is dropped once it is too long.
        let mut long = b"< frame ".to_vec();
        long.extend(std::iter::repeat_n(b'0', MAX_MESSAGE_LEN));
        long.extend_from_slice(b"< ok >");
        let got = decode_all(&long);
        assert_eq!(got, vec![Err(DecodeError::TooLong), Ok(Message::Ok)]);
    }

    fn any_id() -> impl Strategy<Value = CanId> {
        prop_oneof![
            (0u16..=0x7FF).prop_map(CanId::Standard),
            (0u32..=0x1FFF_FFFF).prop_map(CanId::Extended),
        ]
    }

    fn any_frame() -> impl Strategy<Value = Frame> {
        (
            any_id(),
            any::<bool>(),
            proptest::collection::vec(any::<u8>(), 0..=8),
        )
            .prop_map(|(id, remote, data)| {
                if remote {
                    Frame::remote(id, data.len() as u8).unwrap()
                } else {
                    Frame::new(id, &data).unwrap()
                }
            })
    }

    fn any_timestamp() -> impl Strategy<Value = Duration> {
        (0u64..=u64::MAX, 0u32..1_000_000).prop_map(|(s, us)| Duration::new(s, us * 1_000))
    }

    fn any_message() -> impl Strategy<Value = Message> {
        prop_oneof![
            Just(Message::Hi),
            Just(Message::Ok),
            Just(Message::RawMode),
            Just(Message::Echo),
            Just(Message::BcmMode),
            (0u64..10_000_000_000_000_000_000, 0u64..1_000_000, any_id()).prop_map(
                |(s, us, id)| {
                    Message::Subscribe {
                        interval: Duration::from_secs(s) + Duration::from_micros(us),
                        id,
                    }
                }
            ),
            any_id().prop_map(|id| Message::Unsubscribe { id }),
            "[a-z][a-z0-9_.-]{0,14}".prop_map(|channel| Message::Open { channel }),
            (any_frame(), any_timestamp())
                .prop_map(|(frame, timestamp)| Message::Frame { frame, timestamp }),
            any_frame().prop_map(|frame| Message::Send { frame }),
            (0u32..=0x1FFF_FFFF, any_timestamp())
                .prop_map(|(class, timestamp)| Message::ErrorFrame { class, timestamp }),
            // Words with a letter outside hex, so that the text never reads as
            // an error frame's class and time.
            "(unknown|no|bus|[g-z]{1,8})( [a-z]{1,8}){0,3}"
                .prop_map(|text| Message::Error { text }),
        ]
    }

    proptest! {
        #[test]
        fn emit_then_parse_is_identity(m in any_message()) {
            prop_assert_eq!(Message::parse(&m.to_bytes()), Ok(m));
        }

        #[test]
        fn a_stream_splits_anywhere(msgs in proptest::collection::vec(any_message(), 1..8), cut in any::<prop::sample::Index>()) {
            let mut stream = Vec::new();
            for m in &msgs {
                m.emit(&mut stream);
            }
            let at = cut.index(stream.len() + 1);
            let mut d = Decoder::new();
            let mut got = Vec::new();
            for part in [&stream[..at], &stream[at..]] {
                d.feed(part);
                while let Some(m) = d.decode() {
                    got.push(m.unwrap());
                }
            }
            prop_assert_eq!(got, msgs);
        }

        #[test]
        fn arbitrary_bytes_never_panic(chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..64), 0..8)) {
            let mut d = Decoder::new();
            for c in &chunks {
                d.feed(c);
                let before = d.buffered();
                let mut n = 0;
                while d.decode().is_some() {
                    n += 1;
                    prop_assert!(n <= before, "decode made no progress");
                }
                prop_assert!(d.buffered() < MAX_MESSAGE_LEN);
            }
        }

        #[test]
        fn arbitrary_messages_never_panic(s in "< [a-z]{0,8}( [0-9A-Fa-f.]{0,12}){0,10} >") {
            let _ = Message::parse(s.as_bytes());
        }
    }
}
