//! pcapng capture files of CAN frames, for Wireshark and tshark: the
//! PCAP Next Generation format (IETF draft-ietf-opsawg-pcapng) with link
//! type `LINKTYPE_CAN_SOCKETCAN` (227), each packet the 16 bytes of Linux's
//! `struct can_frame`.
//!
//! A file is a Section Header Block, then an Interface Description Block per
//! interface (here: per candump interface name or hub channel, added the
//! first time a frame of it is written), then one Enhanced Packet Block per
//! frame with a microsecond timestamp (`if_tsresol` = 6). All blocks are
//! written little-endian, as the byte-order magic of the section says.
//!
//! The packet of a frame (`LINKTYPE_CAN_SOCKETCAN`): the CAN identifier as
//! a 32-bit **big-endian** word with Linux's flags (bit 31 extended frame,
//! bit 30 remote request, bit 29 error frame), the data length, three bytes
//! of padding and reserved, then 8 data bytes (zero beyond the length).
//! Classic frames only: the encoder writes data and remote frames; the
//! reader gives an error frame (CAN_ERR_FLAG) as a packet without a frame.
//!
//! Sans-I/O like the rest of the crate: [`Encoder`] appends bytes to a
//! buffer the caller writes; [`read_packets`] reads such a file back (the
//! blocks this module writes, other block types skipped) and never panics
//! on any input.

use core::time::Duration;

use crate::frame::{CanId, Frame};

/// `LINKTYPE_CAN_SOCKETCAN`: Linux SocketCAN `struct can_frame`.
pub const LINKTYPE_CAN_SOCKETCAN: u16 = 227;

const SHB: u32 = 0x0A0D_0D0A;
const IDB: u32 = 0x0000_0001;
const EPB: u32 = 0x0000_0006;
const BYTE_ORDER_MAGIC: u32 = 0x1A2B_3C4D;
/// Option codes (pcapng §3.5, §4.2).
const OPT_END: u16 = 0;
const IF_NAME: u16 = 2;
const IF_TSRESOL: u16 = 9;
/// Linux `struct can_frame`: 4 + 1 + 3 + 8 bytes.
const CAN_FRAME_LEN: usize = 16;
/// Linux `CAN_EFF_FLAG`, `CAN_RTR_FLAG`, `CAN_ERR_FLAG`.
const EFF_FLAG: u32 = 0x8000_0000;
const RTR_FLAG: u32 = 0x4000_0000;
const ERR_FLAG: u32 = 0x2000_0000;
/// The longest interface name written (Linux allows 15 bytes).
const MAX_NAME: usize = 64;

/// Writes a pcapng file into byte buffers: the section header first
/// ([`Encoder::new`] gives its bytes), an interface block the first time a
/// name is used, and a packet block per frame.
#[derive(Debug, Clone, Default)]
pub struct Encoder {
    interfaces: Vec<String>,
}

impl Encoder {
    /// The encoder and the Section Header Block to start the file with.
    pub fn new() -> (Encoder, Vec<u8>) {
        let mut out = Vec::with_capacity(32);
        let body_start = begin(&mut out, SHB);
        put_u32(&mut out, BYTE_ORDER_MAGIC);
        put_u16(&mut out, 1); // major version
        put_u16(&mut out, 0); // minor version
        out.extend_from_slice(&(-1i64).to_le_bytes()); // section length: not given
        end(&mut out, body_start);
        (Encoder::default(), out)
    }

    /// Append `frame`, received at `timestamp` (since the Unix epoch) on
    /// `interface`, to `out`; an interface seen for the first time gets its
    /// Interface Description Block first.
    pub fn frame(
        &mut self,
        out: &mut Vec<u8>,
        interface: &str,
        timestamp: Duration,
        frame: &Frame,
    ) {
        let id = self.interface(out, interface);
        let mut word = frame.id().raw();
        if frame.id().is_extended() {
            word |= EFF_FLAG;
        }
        if frame.is_remote() {
            word |= RTR_FLAG;
        }
        let mut data = [0u8; 8];
        if !frame.is_remote() {
            data[..frame.data().len()].copy_from_slice(frame.data());
        }
        self.packet(out, id, timestamp, word, frame.dlc(), &data);
    }

    /// The interfaces described so far, in the order of their identifiers.
    pub fn interfaces(&self) -> &[String] {
        &self.interfaces
    }

    fn interface(&mut self, out: &mut Vec<u8>, name: &str) -> u32 {
        if let Some(i) = self.interfaces.iter().position(|n| n == name) {
            return i as u32;
        }
        let mut cut = name.len().min(MAX_NAME);
        while !name.is_char_boundary(cut) {
            cut -= 1;
        }
        let name = &name[..cut];
        let body_start = begin(out, IDB);
        put_u16(out, LINKTYPE_CAN_SOCKETCAN);
        put_u16(out, 0); // reserved
        put_u32(out, CAN_FRAME_LEN as u32); // snap length
        option(out, IF_NAME, name.as_bytes());
        option(out, IF_TSRESOL, &[6]); // microseconds
        put_u16(out, OPT_END);
        put_u16(out, 0);
        end(out, body_start);
        self.interfaces.push(name.to_owned());
        (self.interfaces.len() - 1) as u32
    }

    fn packet(
        &self,
        out: &mut Vec<u8>,
        interface: u32,
        timestamp: Duration,
        word: u32,
        len: u8,
        data: &[u8; 8],
    ) {
        let micros = u64::try_from(timestamp.as_micros()).unwrap_or(u64::MAX);
        let body_start = begin(out, EPB);
        put_u32(out, interface);
        put_u32(out, (micros >> 32) as u32);
        put_u32(out, micros as u32);
        put_u32(out, CAN_FRAME_LEN as u32); // captured
        put_u32(out, CAN_FRAME_LEN as u32); // original
        out.extend_from_slice(&word.to_be_bytes());
        out.push(len);
        out.extend_from_slice(&[0, 0, 0]);
        out.extend_from_slice(data);
        end(out, body_start);
    }
}

/// Starts a block: its type and a length to be filled in by [`end`].
fn begin(out: &mut Vec<u8>, kind: u32) -> usize {
    let start = out.len();
    put_u32(out, kind);
    put_u32(out, 0);
    start
}

/// Ends the block begun at `start`: pads to 32 bits, writes the total length
/// at both ends.
fn end(out: &mut Vec<u8>, start: usize) {
    while !out.len().is_multiple_of(4) {
        out.push(0);
    }
    let total = (out.len() - start + 4) as u32;
    out[start + 4..start + 8].copy_from_slice(&total.to_le_bytes());
    put_u32(out, total);
}

fn option(out: &mut Vec<u8>, code: u16, value: &[u8]) {
    put_u16(out, code);
    put_u16(out, value.len() as u16);
    out.extend_from_slice(value);
    while !out.len().is_multiple_of(4) {
        out.push(0);
    }
}

fn put_u16(out: &mut Vec<u8>, v: u16) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// One packet read back by [`read_packets`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    /// The interface's name (its `if_name` option; empty when absent).
    pub interface: String,
    /// Since the Unix epoch, at the interface's resolution (microseconds
    /// unless `if_tsresol` says otherwise).
    pub timestamp: Duration,
    /// The frame; `None` for an error frame.
    pub frame: Option<Frame>,
    /// The identifier word as captured (with its flags).
    pub can_id_word: u32,
}

/// Why a file could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReadError {
    /// The file does not start with a little-endian Section Header Block.
    NotPcapng,
    /// A block's length is too short, not a multiple of 4, runs past the
    /// end, or differs at its two ends; at byte `offset`.
    BadBlock {
        /// Where the block starts.
        offset: usize,
    },
    /// A packet names an interface not described before it.
    UnknownInterface(u32),
    /// An interface's link type is not `LINKTYPE_CAN_SOCKETCAN`.
    LinkType(u16),
    /// A packet too short for a `struct can_frame`, or with a length over 8.
    BadPacket {
        /// Where its block starts.
        offset: usize,
    },
}

impl core::fmt::Display for ReadError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ReadError::NotPcapng => write!(f, "not a little-endian pcapng file"),
            ReadError::BadBlock { offset } => write!(f, "malformed block at byte {offset}"),
            ReadError::UnknownInterface(i) => write!(f, "packet of undescribed interface {i}"),
            ReadError::LinkType(t) => write!(f, "link type {t}, not CAN SocketCAN (227)"),
            ReadError::BadPacket { offset } => write!(f, "malformed CAN packet at byte {offset}"),
        }
    }
}

impl std::error::Error for ReadError {}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// Read the CAN packets of a pcapng file (one section, little-endian, link
/// type 227): the blocks [`Encoder`] writes; other block types are skipped.
pub fn read_packets(bytes: &[u8]) -> Result<Vec<Packet>, ReadError> {
    if u32_at(bytes, 0) != Some(SHB) || u32_at(bytes, 8) != Some(BYTE_ORDER_MAGIC) {
        return Err(ReadError::NotPcapng);
    }
    // (name, ticks per second) per interface.
    let mut interfaces: Vec<(String, u64)> = Vec::new();
    let mut packets = Vec::new();
    let mut at = 0usize;
    while at < bytes.len() {
        let bad = ReadError::BadBlock { offset: at };
        let kind = u32_at(bytes, at).ok_or(bad.clone())?;
        let total = u32_at(bytes, at + 4).ok_or(bad.clone())? as usize;
        if total < 12
            || !total.is_multiple_of(4)
            || at.checked_add(total).is_none_or(|e| e > bytes.len())
        {
            return Err(bad);
        }
        if u32_at(bytes, at + total - 4) != Some(total as u32) {
            return Err(bad);
        }
        let body = &bytes[at + 8..at + total - 4];
        match kind {
            IDB => {
                let link = u16_at(body, 0).ok_or(bad.clone())?;
                if link != LINKTYPE_CAN_SOCKETCAN {
                    return Err(ReadError::LinkType(link));
                }
                let (mut name, mut per_second) = (String::new(), 1_000_000u64);
                let mut o = 8;
                while let (Some(code), Some(len)) = (u16_at(body, o), u16_at(body, o + 2)) {
                    let len = usize::from(len);
                    let Some(value) = body.get(o + 4..o + 4 + len) else {
                        return Err(bad);
                    };
                    match code {
                        OPT_END => break,
                        IF_NAME => name = String::from_utf8_lossy(value).into_owned(),
                        IF_TSRESOL => {
                            let r = value.first().copied().unwrap_or(6);
                            per_second = if r & 0x80 == 0 {
                                10u64.checked_pow(u32::from(r)).unwrap_or(0)
                            } else {
                                1u64.checked_shl(u32::from(r & 0x7F)).unwrap_or(0)
                            };
                            if per_second == 0 {
                                return Err(bad);
                            }
                        }
                        _ => {}
                    }
                    o += 4 + len.div_ceil(4) * 4;
                }
                interfaces.push((name, per_second));
            }
            EPB => {
                let bad_packet = ReadError::BadPacket { offset: at };
                let iface = u32_at(body, 0).ok_or(bad_packet.clone())?;
                let (name, per_second) = interfaces
                    .get(iface as usize)
                    .ok_or(ReadError::UnknownInterface(iface))?;
                let hi = u64::from(u32_at(body, 4).ok_or(bad_packet.clone())?);
                let lo = u64::from(u32_at(body, 8).ok_or(bad_packet.clone())?);
                let captured = u32_at(body, 12).ok_or(bad_packet.clone())? as usize;
                let data = body.get(20..20 + captured).ok_or(bad_packet.clone())?;
                if data.len() < 8 {
                    return Err(bad_packet);
                }
                let word = u32::from_be_bytes([data[0], data[1], data[2], data[3]]);
                let len = usize::from(data[4]);
                if len > 8 {
                    return Err(bad_packet);
                }
                let ticks = (hi << 32) | lo;
                let nanos =
                    u128::from(ticks % per_second) * 1_000_000_000 / u128::from(*per_second);
                let timestamp =
                    Duration::from_secs(ticks / per_second) + Duration::from_nanos(nanos as u64);
                let frame = if word & ERR_FLAG != 0 {
                    None
                } else {
                    let id = if word & EFF_FLAG != 0 {
                        CanId::extended(word & 0x1FFF_FFFF)
                    } else {
                        CanId::standard((word & 0x7FF) as u16)
                    }
                    .map_err(|_| bad_packet.clone())?;
                    Some(if word & RTR_FLAG != 0 {
                        Frame::remote(id, len as u8).map_err(|_| bad_packet.clone())?
                    } else {
                        let payload = data.get(8..8 + len).ok_or(bad_packet.clone())?;
                        Frame::new(id, payload).map_err(|_| bad_packet.clone())?
                    })
                };
                packets.push(Packet {
                    interface: name.clone(),
                    timestamp,
                    frame,
                    can_id_word: word,
                });
            }
            // A second section would restart the interfaces: not written here.
            SHB if at != 0 => return Err(bad),
            _ => {}
        }
        at += total;
    }
    Ok(packets)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(frames: &[(&str, u64, Frame)]) -> Vec<u8> {
        let (mut enc, mut out) = Encoder::new();
        for (name, us, f) in frames {
            enc.frame(&mut out, name, Duration::from_micros(*us), f);
        }
        out
    }

    /// The bytes of a one-frame file, block by block (the format's fields as
    /// the draft lays them out), as Wireshark reads them.
    #[test]
    fn a_frame_in_bytes() {
        let f = Frame::new(CanId::standard(0x181).unwrap(), &[0x11, 0x22, 0x33]).unwrap();
        let bytes = file(&[("vcan0", 1_700_000_000_123_456, f)]);
        let shb: [u8; 28] = [
            0x0A, 0x0D, 0x0D, 0x0A, 28, 0, 0, 0, // type, length
            0x4D, 0x3C, 0x2B, 0x1A, 1, 0, 0, 0, // magic, version 1.0
            0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, // section length -1
            28, 0, 0, 0,
        ];
        assert_eq!(bytes[..28], shb);
        let idb: [u8; 44] = [
            1, 0, 0, 0, 44, 0, 0, 0, // type, length
            227, 0, 0, 0, 16, 0, 0, 0, // link type, reserved, snap length
            2, 0, 5, 0, b'v', b'c', b'a', b'n', b'0', 0, 0, 0, // if_name
            9, 0, 1, 0, 6, 0, 0, 0, // if_tsresol = 6
            0, 0, 0, 0, // opt_endofopt
            44, 0, 0, 0,
        ];
        assert_eq!(bytes[28..72], idb);
        // 1_700_000_000_123_456 µs = 0x00060A24_18202240.
        let epb: [u8; 48] = [
            6, 0, 0, 0, 48, 0, 0, 0, // type, length
            0, 0, 0, 0, // interface 0
            0x24, 0x0A, 0x06, 0x00, 0x40, 0x22, 0x20, 0x18, // timestamp high, low
            16, 0, 0, 0, 16, 0, 0, 0, // captured, original
            0x00, 0x00, 0x01, 0x81, 3, 0, 0, 0, // can_id (big-endian), len, pad
            0x11, 0x22, 0x33, 0, 0, 0, 0, 0, // data
            48, 0, 0, 0,
        ];
        assert_eq!(bytes[72..], epb);
    }

    #[test]
    fn frames_read_back_with_flags_and_interfaces() {
        let ext = Frame::new(
            CanId::extended(0x1234_5678).unwrap(),
            &[1, 2, 3, 4, 5, 6, 7, 8],
        )
        .unwrap();
        let rtr = Frame::remote(CanId::standard(0x701).unwrap(), 1).unwrap();
        let sync = Frame::new(CanId::standard(0x080).unwrap(), &[]).unwrap();
        let bytes = file(&[
            ("can0", 1, ext),
            ("can1", 2_000_001, rtr),
            ("can0", 3, sync),
        ]);
        let p = read_packets(&bytes).unwrap();
        assert_eq!(p.len(), 3);
        assert_eq!(p[0].frame, Some(ext));
        assert_eq!(p[0].can_id_word, 0x9234_5678);
        assert_eq!((p[1].interface.as_str(), p[1].frame), ("can1", Some(rtr)));
        assert_eq!(p[1].timestamp, Duration::from_micros(2_000_001));
        assert_eq!(p[2].interface, "can0");
        assert_eq!(p[2].frame, Some(sync));
    }

    #[test]
    fn a_damaged_file_is_an_error_never_a_panic() {
        let f = Frame::new(CanId::standard(0x181).unwrap(), &[1, 2]).unwrap();
        let good = file(&[("vcan0", 5, f), ("vcan0", 6, f)]);
        assert_eq!(
            read_packets(&good[..good.len() - 1]),
            Err(ReadError::BadBlock { offset: 120 })
        );
        assert_eq!(read_packets(b"not a capture"), Err(ReadError::NotPcapng));
        let mut seed = 0x2545_F491_4F6C_DD1Du64;
        for _ in 0..2000 {
            let mut b = good.clone();
            for _ in 0..4 {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                let at = (seed as usize) % b.len();
                b[at] = (seed >> 32) as u8;
            }
            b.truncate(8 + (seed as usize >> 40) % b.len());
            let _ = read_packets(&b);
        }
    }
}
