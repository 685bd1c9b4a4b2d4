//! candump `-L` log lines (can-utils' log file format):
//! `(1700000000.123456) vcan0 123#DEADBEEF`, remote frames `123#R` or `123#R4`.
//!
//! Standard identifiers are written as 3 hex digits, extended ones as 8, data
//! as contiguous upper-case hex pairs — the spelling python-can's
//! `CanutilsLogReader` and can-utils' `canplayer` read. A direction suffix
//! ` R` (received) or ` T` (transmitted), as python-can's `CanutilsLogWriter`
//! and `candump -L -x` write it, is read and written back. CAN FD lines
//! (`ID##FDATA`: a flags digit, then up to 64 bytes) and error frames
//! (identifier with the 0x20000000 error flag) are read for what they are and
//! returned as their own error, with what they carry, never misread as
//! classic frames.

use core::fmt;
use core::time::Duration;

use crate::frame::{CanId, Frame};

/// One line of a candump `-L` log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// Wall-clock time of the frame, since the Unix epoch (microsecond resolution).
    pub timestamp: Duration,
    /// Interface name, e.g. `vcan0` (no white space, at most 15 bytes as in Linux).
    pub interface: String,
    /// The frame.
    pub frame: Frame,
    /// The direction suffix, when the line has one.
    pub direction: Option<Direction>,
}

/// A log line's direction suffix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// ` R`: received by the logging interface.
    Rx,
    /// ` T`: transmitted by it.
    Tx,
}

/// Why a candump line could not be read. Carries the offending text so that
/// the caller can say which line and what was wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ParseError {
    /// The line does not start with `(SECONDS.MICROS)`.
    BadTimestamp(String),
    /// The interface field is missing or longer than 15 bytes.
    BadInterface(String),
    /// The frame field has no `#`.
    MissingSeparator(String),
    /// The identifier is not 3 or 8 hex digits, or out of range.
    BadId(String),
    /// The data is not an even number of hex digits, or longer than 8 bytes.
    BadData(String),
    /// The remote-frame length after `R` is not 0..=8.
    BadRemoteLength(String),
    /// A CAN FD frame (`ID##FDATA`), well formed; classic CAN only.
    CanFd {
        /// Its identifier (11 or 29 bits).
        id: u32,
        /// The flags digit (bit 0 bit-rate switch, bit 1 error state).
        flags: u8,
        /// Its data length, bytes.
        len: usize,
    },
    /// A malformed CAN FD frame.
    BadFd(String),
    /// A CAN error frame (identifier with the error flag).
    ErrorFrame(u32),
    /// Extra fields after the frame.
    TrailingInput(String),
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParseError::BadTimestamp(s) => {
                write!(
                    f,
                    "expected a timestamp like (1700000000.123456), found {s:?}"
                )
            }
            ParseError::BadInterface(s) => write!(f, "bad interface name {s:?}"),
            ParseError::MissingSeparator(s) => write!(f, "frame {s:?} has no '#'"),
            ParseError::BadId(s) => {
                write!(
                    f,
                    "identifier {s:?} is not 3 (standard) or 8 (extended) hex digits in range"
                )
            }
            ParseError::BadData(s) => write!(f, "data {s:?} is not 0..=8 bytes of hex pairs"),
            ParseError::BadRemoteLength(s) => write!(f, "remote frame length {s:?} is not 0..=8"),
            ParseError::CanFd { id, len, .. } => {
                write!(f, "CAN FD frame {id:03X} of {len} bytes (classic CAN only)")
            }
            ParseError::BadFd(s) => write!(f, "malformed CAN FD frame {s:?}"),
            ParseError::ErrorFrame(id) => write!(f, "CAN error frame (class 0x{id:08X})"),
            ParseError::TrailingInput(s) => write!(f, "unexpected text after the frame: {s:?}"),
        }
    }
}

impl std::error::Error for ParseError {}

/// CAN_ERR_FLAG of Linux SocketCAN, as candump prints it in the identifier.
const ERROR_FLAG: u32 = 0x2000_0000;

impl LogLine {
    /// Parse one log line (without its line terminator; surrounding white
    /// space is ignored).
    pub fn parse(line: &str) -> Result<LogLine, ParseError> {
        let line = line.trim();
        let (ts, rest) = split_timestamp(line)?;
        let mut fields = rest.split_ascii_whitespace();
        let interface = fields
            .next()
            .ok_or_else(|| ParseError::BadInterface(String::new()))?;
        if interface.len() > 15 || interface.contains('#') {
            return Err(ParseError::BadInterface(interface.to_owned()));
        }
        let frame_text = fields
            .next()
            .ok_or_else(|| ParseError::MissingSeparator(String::new()))?;
        let direction = match fields.next() {
            None => None,
            Some("R") => Some(Direction::Rx),
            Some("T") => Some(Direction::Tx),
            Some(extra) => return Err(ParseError::TrailingInput(extra.to_owned())),
        };
        if let Some(extra) = fields.next() {
            return Err(ParseError::TrailingInput(extra.to_owned()));
        }
        let frame = parse_frame(frame_text)?;
        Ok(LogLine {
            timestamp: ts,
            interface: interface.to_owned(),
            frame,
            direction,
        })
    }
}

impl fmt::Display for LogLine {
    /// The line without terminator: `(1700000000.123456) vcan0 123#DEADBEEF`,
    /// with its direction suffix if it has one.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "({}.{:06}) {} {}",
            self.timestamp.as_secs(),
            self.timestamp.subsec_micros(),
            self.interface,
            self.frame
        )?;
        match self.direction {
            None => Ok(()),
            Some(Direction::Rx) => f.write_str(" R"),
            Some(Direction::Tx) => f.write_str(" T"),
        }
    }
}

/// Parse the compact frame spelling `ID#DATA`, `ID#R`, `ID#Rn` (as `cansend`
/// takes it, without the `.` separators).
pub fn parse_frame(text: &str) -> Result<Frame, ParseError> {
    let (id_text, data_text) = text
        .split_once('#')
        .ok_or_else(|| ParseError::MissingSeparator(text.to_owned()))?;
    if let Some(fd) = data_text.strip_prefix('#') {
        return Err(parse_fd(id_text, fd, text));
    }
    let id = parse_id(id_text)?;
    if let Some(len_text) = data_text.strip_prefix('R') {
        let dlc = match len_text {
            "" => 0,
            t if t.len() == 1 => t
                .parse::<u8>()
                .ok()
                .filter(|d| *d <= 8)
                .ok_or_else(|| ParseError::BadRemoteLength(t.to_owned()))?,
            t => return Err(ParseError::BadRemoteLength(t.to_owned())),
        };
        return Frame::remote(id, dlc)
            .map_err(|_| ParseError::BadRemoteLength(len_text.to_owned()));
    }
    let bytes = data_text.as_bytes();
    if bytes.len() % 2 != 0 || bytes.len() > 16 {
        return Err(ParseError::BadData(data_text.to_owned()));
    }
    let mut data = [0u8; 8];
    for (i, pair) in bytes.chunks_exact(2).enumerate() {
        let hi = hex_digit(pair[0]).ok_or_else(|| ParseError::BadData(data_text.to_owned()))?;
        let lo = hex_digit(pair[1]).ok_or_else(|| ParseError::BadData(data_text.to_owned()))?;
        data[i] = hi << 4 | lo;
    }
    Frame::new(id, &data[..bytes.len() / 2]).map_err(|_| ParseError::BadData(data_text.to_owned()))
}

/// What a CAN FD frame `ID##FDATA` carries, as [`ParseError::CanFd`], or
/// why it is malformed (ISO 11898-1: lengths 0..=8, 12, 16, 20, 24, 32, 48,
/// 64).
fn parse_fd(id_text: &str, rest: &str, text: &str) -> ParseError {
    let bad = || ParseError::BadFd(text.to_owned());
    let id = match parse_id(id_text) {
        Ok(CanId::Standard(v)) => u32::from(v),
        Ok(CanId::Extended(v)) => v,
        Err(_) => return bad(),
    };
    // the flags digit is ASCII, so slicing after it is on a char boundary
    let Some(flags) = rest.bytes().next().and_then(hex_digit) else {
        return bad();
    };
    let data = &rest[1..];
    let len = data.len() / 2;
    let valid_len = matches!(len, 0..=8 | 12 | 16 | 20 | 24 | 32 | 48 | 64);
    if !data.len().is_multiple_of(2) || !valid_len || !data.bytes().all(|b| hex_digit(b).is_some())
    {
        return bad();
    }
    ParseError::CanFd { id, flags, len }
}

fn split_timestamp(line: &str) -> Result<(Duration, &str), ParseError> {
    let bad = || ParseError::BadTimestamp(line.chars().take(24).collect());
    let inner_end = line.find(')').ok_or_else(bad)?;
    let inner = line.strip_prefix('(').ok_or_else(bad)?;
    let inner = &inner[..inner_end - 1];
    let (secs, micros) = inner.split_once('.').ok_or_else(bad)?;
    if secs.is_empty()
        || micros.len() != 6
        || !secs
            .bytes()
            .chain(micros.bytes())
            .all(|b| b.is_ascii_digit())
    {
        return Err(bad());
    }
    let secs: u64 = secs.parse().map_err(|_| bad())?;
    let micros: u32 = micros.parse().map_err(|_| bad())?;
    Ok((Duration::new(secs, micros * 1_000), &line[inner_end + 1..]))
}

fn parse_id(text: &str) -> Result<CanId, ParseError> {
    let bad = || ParseError::BadId(text.to_owned());
    if !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(bad());
    }
    match text.len() {
        3 => u16::from_str_radix(text, 16)
            .ok()
            .and_then(|v| CanId::standard(v).ok())
            .ok_or_else(bad),
        8 => {
            let v = u32::from_str_radix(text, 16).map_err(|_| bad())?;
            if v & ERROR_FLAG != 0 {
                return Err(ParseError::ErrorFrame(v & !ERROR_FLAG));
            }
            CanId::extended(v).map_err(|_| bad())
        }
        _ => Err(bad()),
    }
}

fn hex_digit(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_the_documented_example() {
        let l = LogLine::parse("(1700000000.123456) vcan0 123#DEADBEEF").unwrap();
        assert_eq!(l.timestamp, Duration::new(1_700_000_000, 123_456_000));
        assert_eq!(l.interface, "vcan0");
        assert_eq!(l.frame.id(), CanId::Standard(0x123));
        assert_eq!(l.frame.data(), &[0xDE, 0xAD, 0xBE, 0xEF]);
        assert_eq!(l.to_string(), "(1700000000.123456) vcan0 123#DEADBEEF");
    }

    #[test]
    fn sync_remote_and_extended() {
        let sync = LogLine::parse("(0.000001) can0 080#").unwrap();
        assert!(sync.frame.data().is_empty());
        let r = LogLine::parse("(1.000000) can0 701#R").unwrap();
        assert!(r.frame.is_remote());
        assert_eq!(r.frame.dlc(), 0);
        let r1 = LogLine::parse("(1.000000) can0 701#R1").unwrap();
        assert_eq!(r1.frame.dlc(), 1);
        let x = LogLine::parse("(2.500000) vcan0 1ABCDEF0#01").unwrap();
        assert_eq!(x.frame.id(), CanId::Extended(0x1ABC_DEF0));
        assert_eq!(x.to_string(), "(2.500000) vcan0 1ABCDEF0#01");
    }

    #[test]
    fn malformed_lines_are_clear_errors() {
        use ParseError::*;
        type Check = fn(&ParseError) -> bool;
        let cases: &[(&str, Check)] = &[
            ("", |e| matches!(e, BadTimestamp(_))),
            ("1700000000.123456 vcan0 123#00", |e| {
                matches!(e, BadTimestamp(_))
            }),
            ("(17.12) vcan0 123#00", |e| matches!(e, BadTimestamp(_))),
            ("(17.123456)", |e| matches!(e, BadInterface(_))),
            ("(17.123456) vcan0", |e| matches!(e, MissingSeparator(_))),
            ("(17.123456) vcan0 12300", |e| {
                matches!(e, MissingSeparator(_))
            }),
            ("(17.123456) vcan0 12#00", |e| matches!(e, BadId(_))),
            ("(17.123456) vcan0 800#00", |e| matches!(e, BadId(_))),
            ("(17.123456) vcan0 12G#00", |e| matches!(e, BadId(_))),
            ("(17.123456) vcan0 123#0", |e| matches!(e, BadData(_))),
            ("(17.123456) vcan0 123#ZZ", |e| matches!(e, BadData(_))),
            ("(17.123456) vcan0 123#000000000000000000", |e| {
                matches!(e, BadData(_))
            }),
            ("(17.123456) vcan0 123#R9", |e| {
                matches!(e, BadRemoteLength(_))
            }),
            ("(17.123456) vcan0 123##100", |e| {
                matches!(
                    e,
                    CanFd {
                        id: 0x123,
                        flags: 1,
                        len: 1
                    }
                )
            }),
            ("(17.123456) vcan0 123##1000102030405060708090A0B R", |e| {
                matches!(e, CanFd { len: 12, .. })
            }),
            ("(17.123456) vcan0 123##10001020304050607080", |e| {
                matches!(e, BadFd(_))
            }),
            ("(17.123456) vcan0 123##X00", |e| matches!(e, BadFd(_))),
            ("(17.123456) vcan0 20000004#0000000000000000", |e| {
                matches!(e, ErrorFrame(4))
            }),
            ("(17.123456) vcan0 123#00 X", |e| {
                matches!(e, TrailingInput(_))
            }),
            ("(17.123456) vcan0 123#00 T T", |e| {
                matches!(e, TrailingInput(_))
            }),
        ];
        for (line, ok) in cases {
            let err = LogLine::parse(line).expect_err(line);
            assert!(ok(&err), "{line:?} gave {err:?}");
            assert!(!err.to_string().is_empty());
        }
    }

    #[test]
    fn python_cans_direction_suffix_is_read_and_written_back() {
        // as python-can 4.6's CanutilsLogWriter writes them
        let rx = LogLine::parse("(1.500000) vcan0 181#0001020304050607 R").unwrap();
        assert_eq!(rx.direction, Some(Direction::Rx));
        assert_eq!(rx.frame.data(), &[0, 1, 2, 3, 4, 5, 6, 7]);
        assert_eq!(rx.to_string(), "(1.500000) vcan0 181#0001020304050607 R");
        let tx = LogLine::parse("(1.600000) vcan0 601#4000100000000000 T").unwrap();
        assert_eq!(tx.direction, Some(Direction::Tx));
        let remote = LogLine::parse("(1.700000) vcan0 701#R R").unwrap();
        assert!(remote.frame.is_remote());
        assert_eq!(remote.direction, Some(Direction::Rx));
        assert_eq!(remote.to_string(), "(1.700000) vcan0 701#R R");
        assert_eq!(
            LogLine::parse("(1.900000) vcan0 20000080#0000000000000000"),
            Err(ParseError::ErrorFrame(0x80))
        );
    }

    proptest! {
        #[test]
        fn emit_then_parse_is_identity(
            secs in 0u64..4_000_000_000,
            micros in 0u32..1_000_000,
            ext in any::<bool>(),
            raw in any::<u32>(),
            remote in any::<bool>(),
            data in proptest::collection::vec(any::<u8>(), 0..=8),
            dir in 0u8..3,
        ) {
            let id = if ext { CanId::Extended(raw & 0x1FFF_FFFF) } else { CanId::Standard((raw & 0x7FF) as u16) };
            let frame = if remote { Frame::remote(id, data.len() as u8).unwrap() } else { Frame::new(id, &data).unwrap() };
            let direction = [None, Some(Direction::Rx), Some(Direction::Tx)][usize::from(dir)];
            let line = LogLine { timestamp: Duration::new(secs, micros * 1000), interface: "vcan0".into(), frame, direction };
            prop_assert_eq!(LogLine::parse(&line.to_string()).unwrap(), line);
        }

        #[test]
        fn never_panics_on_arbitrary_text(s in ".{0,64}") {
            let _ = LogLine::parse(&s);
        }
    }
}
