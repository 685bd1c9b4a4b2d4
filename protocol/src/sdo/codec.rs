//! The SDO wire format, CiA 301 §7.2.4.3: one 8-byte frame per protocol
//! step. Byte 0 is the command specifier (bits 7..5) with its flags, bytes
//! 1..=2 the index (little-endian) and byte 3 the sub-index (the
//! "multiplexer") for initiate and abort frames, bytes 4..=7 (or 1..=7 for a
//! segment) data.
//!
//! Block transfer (ccs 5 and 6) is recognised but not supported: it parses to
//! [`CodecError::BlockTransfer`], which a server answers with abort
//! 0x05040001.

use core::fmt;

use super::SdoAbort;
use crate::ids::{Index, SubIndex};

/// Up to four data bytes carried in an initiate frame (expedited transfer).
///
/// Invariant: `1 <= len <= 4`, `len == 4` when the size is not indicated, and
/// bytes past `len` are zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Expedited {
    bytes: [u8; 4],
    len: u8,
    size_indicated: bool,
}

impl Expedited {
    /// 1..=4 bytes with size indication (`s = 1`, `n = 4 - len`).
    pub fn new(data: &[u8]) -> Option<Expedited> {
        if data.is_empty() || data.len() > 4 {
            return None;
        }
        let mut bytes = [0u8; 4];
        bytes[..data.len()].copy_from_slice(data);
        Some(Expedited {
            bytes,
            len: data.len() as u8,
            size_indicated: true,
        })
    }

    /// Four bytes without size indication (`e = 1`, `s = 0`): the receiver
    /// takes as many as its object needs.
    pub fn unsized_data(bytes: [u8; 4]) -> Expedited {
        Expedited {
            bytes,
            len: 4,
            size_indicated: false,
        }
    }

    /// The data bytes (all four when the size is not indicated).
    pub fn data(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }

    /// True when the frame said how many bytes are valid.
    pub fn size_indicated(&self) -> bool {
        self.size_indicated
    }
}

/// What an initiate download request or initiate upload response carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum InitiateData {
    /// Expedited (`e = 1`): the whole value.
    Expedited(Expedited),
    /// Segmented (`e = 0`): segments follow; `size` when `s = 1`.
    Segmented {
        /// The total number of bytes, if indicated.
        size: Option<u32>,
    },
}

/// 0..=7 data bytes of a segment.
///
/// Invariant: `len <= 7` and bytes past `len` are zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SegmentData {
    bytes: [u8; 7],
    len: u8,
}

impl SegmentData {
    /// Up to seven bytes.
    pub fn new(data: &[u8]) -> Option<SegmentData> {
        if data.len() > 7 {
            return None;
        }
        let mut bytes = [0u8; 7];
        bytes[..data.len()].copy_from_slice(data);
        Some(SegmentData {
            bytes,
            len: data.len() as u8,
        })
    }

    /// The first `min(7, data.len())` bytes of `data`: what the next
    /// segment of a transfer carries.
    pub fn from_prefix(data: &[u8]) -> SegmentData {
        let len = data.len().min(7);
        let mut bytes = [0u8; 7];
        bytes[..len].copy_from_slice(&data[..len]);
        SegmentData {
            bytes,
            len: len as u8,
        }
    }

    /// The data bytes.
    pub fn data(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }
}

/// A client-to-server SDO frame (COB-ID 0x600 + node-ID).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SdoRequest {
    /// Initiate download, ccs = 1.
    InitiateDownload {
        /// Object index.
        index: Index,
        /// Sub-index.
        sub: SubIndex,
        /// Expedited data or the announcement of segments.
        data: InitiateData,
    },
    /// Download segment, ccs = 0.
    DownloadSegment {
        /// Toggle bit `t`, 0 on the first segment.
        toggle: bool,
        /// `c = 1`: no more segments.
        last: bool,
        /// The segment's bytes (`n = 7 - len`).
        data: SegmentData,
    },
    /// Initiate upload, ccs = 2.
    InitiateUpload {
        /// Object index.
        index: Index,
        /// Sub-index.
        sub: SubIndex,
    },
    /// Upload segment, ccs = 3.
    UploadSegment {
        /// Toggle bit `t`, 0 on the first segment.
        toggle: bool,
    },
    /// Abort transfer, cs = 4.
    Abort {
        /// Object index of the aborted transfer.
        index: Index,
        /// Sub-index of the aborted transfer.
        sub: SubIndex,
        /// Why.
        abort: SdoAbort,
    },
}

/// A server-to-client SDO frame (COB-ID 0x580 + node-ID).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SdoResponse {
    /// Initiate download response, scs = 3.
    InitiateDownload {
        /// Object index.
        index: Index,
        /// Sub-index.
        sub: SubIndex,
    },
    /// Download segment response, scs = 1.
    DownloadSegment {
        /// The toggle bit of the acknowledged segment.
        toggle: bool,
    },
    /// Initiate upload response, scs = 2.
    InitiateUpload {
        /// Object index.
        index: Index,
        /// Sub-index.
        sub: SubIndex,
        /// Expedited data or the announcement of segments.
        data: InitiateData,
    },
    /// Upload segment response, scs = 0.
    UploadSegment {
        /// The toggle bit of the request.
        toggle: bool,
        /// `c = 1`: no more segments.
        last: bool,
        /// The segment's bytes.
        data: SegmentData,
    },
    /// Abort transfer, cs = 4.
    Abort {
        /// Object index of the aborted transfer.
        index: Index,
        /// Sub-index of the aborted transfer.
        sub: SubIndex,
        /// Why.
        abort: SdoAbort,
    },
}

/// Why bytes are not an SDO frame this codec understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CodecError {
    /// SDO frames have exactly 8 data bytes; this one had the given number.
    Length(usize),
    /// Command specifier 7 (or 5/6 in a direction where it means nothing).
    UnknownCommand(u8),
    /// A block transfer frame (ccs/scs 5 or 6), not supported.
    BlockTransfer,
}

impl fmt::Display for CodecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CodecError::Length(n) => write!(f, "SDO frame of {n} bytes, expected 8"),
            CodecError::UnknownCommand(cs) => write!(f, "unknown SDO command specifier {cs}"),
            CodecError::BlockTransfer => f.write_str("SDO block transfer is not supported"),
        }
    }
}

impl std::error::Error for CodecError {}

/// Command specifier values (bits 7..5 of byte 0).
mod cs {
    pub const DOWNLOAD_SEGMENT: u8 = 0;
    pub const INITIATE_DOWNLOAD: u8 = 1;
    pub const INITIATE_UPLOAD: u8 = 2;
    pub const UPLOAD_SEGMENT: u8 = 3;
    pub const ABORT: u8 = 4;
    pub const BLOCK_A: u8 = 5;
    pub const BLOCK_B: u8 = 6;
    /// Server side: upload segment response.
    pub const SCS_UPLOAD_SEGMENT: u8 = 0;
    /// Server side: download segment response.
    pub const SCS_DOWNLOAD_SEGMENT: u8 = 1;
    /// Server side: initiate upload response.
    pub const SCS_INITIATE_UPLOAD: u8 = 2;
    /// Server side: initiate download response.
    pub const SCS_INITIATE_DOWNLOAD: u8 = 3;
}

/// Bit 4 of byte 0: toggle.
const T_BIT: u8 = 0x10;
/// Bit 1: expedited.
const E_BIT: u8 = 0x02;
/// Bit 0 of an initiate: size indicated.
const S_BIT: u8 = 0x01;
/// Bit 0 of a segment: last.
const C_BIT: u8 = 0x01;

impl SdoRequest {
    /// Parses the 8 data bytes of a 0x600 + node-ID frame.
    pub fn parse(b: &[u8]) -> Result<SdoRequest, CodecError> {
        let b = eight(b)?;
        let (index, sub) = mux(&b);
        Ok(match b[0] >> 5 {
            cs::DOWNLOAD_SEGMENT => SdoRequest::DownloadSegment {
                toggle: b[0] & T_BIT != 0,
                last: b[0] & C_BIT != 0,
                data: parse_segment(&b),
            },
            cs::INITIATE_DOWNLOAD => SdoRequest::InitiateDownload {
                index,
                sub,
                data: parse_initiate(&b),
            },
            cs::INITIATE_UPLOAD => SdoRequest::InitiateUpload { index, sub },
            cs::UPLOAD_SEGMENT => SdoRequest::UploadSegment {
                toggle: b[0] & T_BIT != 0,
            },
            cs::ABORT => SdoRequest::Abort {
                index,
                sub,
                abort: abort_code(&b),
            },
            cs::BLOCK_A | cs::BLOCK_B => return Err(CodecError::BlockTransfer),
            other => return Err(CodecError::UnknownCommand(other)),
        })
    }

    /// The 8 data bytes; reserved bits and bytes are zero.
    pub fn emit(&self) -> [u8; 8] {
        let mut b = [0u8; 8];
        match *self {
            SdoRequest::InitiateDownload { index, sub, data } => {
                b[0] = cs::INITIATE_DOWNLOAD << 5;
                put_mux(&mut b, index, sub);
                emit_initiate(&mut b, data);
            }
            SdoRequest::DownloadSegment { toggle, last, data } => {
                b[0] = (cs::DOWNLOAD_SEGMENT << 5) | emit_segment(&mut b, toggle, last, data);
            }
            SdoRequest::InitiateUpload { index, sub } => {
                b[0] = cs::INITIATE_UPLOAD << 5;
                put_mux(&mut b, index, sub);
            }
            SdoRequest::UploadSegment { toggle } => {
                b[0] = (cs::UPLOAD_SEGMENT << 5) | if toggle { T_BIT } else { 0 };
            }
            SdoRequest::Abort { index, sub, abort } => emit_abort(&mut b, index, sub, abort),
        }
        b
    }
}

impl SdoResponse {
    /// Parses the 8 data bytes of a 0x580 + node-ID frame.
    pub fn parse(b: &[u8]) -> Result<SdoResponse, CodecError> {
        let b = eight(b)?;
        let (index, sub) = mux(&b);
        Ok(match b[0] >> 5 {
            cs::SCS_UPLOAD_SEGMENT => SdoResponse::UploadSegment {
                toggle: b[0] & T_BIT != 0,
                last: b[0] & C_BIT != 0,
                data: parse_segment(&b),
            },
            cs::SCS_DOWNLOAD_SEGMENT => SdoResponse::DownloadSegment {
                toggle: b[0] & T_BIT != 0,
            },
            cs::SCS_INITIATE_UPLOAD => SdoResponse::InitiateUpload {
                index,
                sub,
                data: parse_initiate(&b),
            },
            cs::SCS_INITIATE_DOWNLOAD => SdoResponse::InitiateDownload { index, sub },
            cs::ABORT => SdoResponse::Abort {
                index,
                sub,
                abort: abort_code(&b),
            },
            cs::BLOCK_A | cs::BLOCK_B => return Err(CodecError::BlockTransfer),
            other => return Err(CodecError::UnknownCommand(other)),
        })
    }

    /// The 8 data bytes; reserved bits and bytes are zero.
    pub fn emit(&self) -> [u8; 8] {
        let mut b = [0u8; 8];
        match *self {
            SdoResponse::InitiateDownload { index, sub } => {
                b[0] = cs::SCS_INITIATE_DOWNLOAD << 5;
                put_mux(&mut b, index, sub);
            }
            SdoResponse::DownloadSegment { toggle } => {
                b[0] = (cs::SCS_DOWNLOAD_SEGMENT << 5) | if toggle { T_BIT } else { 0 };
            }
            SdoResponse::InitiateUpload { index, sub, data } => {
                b[0] = cs::SCS_INITIATE_UPLOAD << 5;
                put_mux(&mut b, index, sub);
                emit_initiate(&mut b, data);
            }
            SdoResponse::UploadSegment { toggle, last, data } => {
                b[0] = (cs::SCS_UPLOAD_SEGMENT << 5) | emit_segment(&mut b, toggle, last, data);
            }
            SdoResponse::Abort { index, sub, abort } => emit_abort(&mut b, index, sub, abort),
        }
        b
    }
}

/// The multiplexer (index, sub-index) of bytes 1..=3 of any 8-byte SDO
/// frame, or 0/0 for a shorter one; what a server quotes in an abort
/// answering a frame it cannot parse.
pub fn multiplexer(b: &[u8]) -> (Index, SubIndex) {
    match b {
        [_, lo, hi, sub, ..] => (Index(u16::from_le_bytes([*lo, *hi])), SubIndex(*sub)),
        _ => (Index(0), SubIndex(0)),
    }
}

fn eight(b: &[u8]) -> Result<[u8; 8], CodecError> {
    <[u8; 8]>::try_from(b).map_err(|_| CodecError::Length(b.len()))
}

fn mux(b: &[u8; 8]) -> (Index, SubIndex) {
    (Index(u16::from_le_bytes([b[1], b[2]])), SubIndex(b[3]))
}

fn put_mux(b: &mut [u8; 8], index: Index, sub: SubIndex) {
    b[1..3].copy_from_slice(&index.0.to_le_bytes());
    b[3] = sub.0;
}

fn abort_code(b: &[u8; 8]) -> SdoAbort {
    SdoAbort::from_code(u32::from_le_bytes([b[4], b[5], b[6], b[7]]))
}

fn emit_abort(b: &mut [u8; 8], index: Index, sub: SubIndex, abort: SdoAbort) {
    b[0] = cs::ABORT << 5;
    put_mux(b, index, sub);
    b[4..8].copy_from_slice(&abort.code().to_le_bytes());
}

fn parse_initiate(b: &[u8; 8]) -> InitiateData {
    let e = b[0] & E_BIT != 0;
    let s = b[0] & S_BIT != 0;
    let d = [b[4], b[5], b[6], b[7]];
    match (e, s) {
        (true, true) => {
            let n = usize::from((b[0] >> 2) & 0x03);
            // 4 - n is 1..=4, so `new` cannot refuse it.
            let data = Expedited::new(&d[..4 - n]).unwrap_or(Expedited::unsized_data(d));
            InitiateData::Expedited(data)
        }
        (true, false) => InitiateData::Expedited(Expedited::unsized_data(d)),
        (false, true) => InitiateData::Segmented {
            size: Some(u32::from_le_bytes(d)),
        },
        (false, false) => InitiateData::Segmented { size: None },
    }
}

fn emit_initiate(b: &mut [u8; 8], data: InitiateData) {
    match data {
        InitiateData::Expedited(x) => {
            b[0] |= E_BIT;
            if x.size_indicated {
                b[0] |= S_BIT | ((4 - x.len) << 2);
            }
            b[4..8].copy_from_slice(&x.bytes);
        }
        InitiateData::Segmented { size: Some(n) } => {
            b[0] |= S_BIT;
            b[4..8].copy_from_slice(&n.to_le_bytes());
        }
        InitiateData::Segmented { size: None } => {}
    }
}

fn parse_segment(b: &[u8; 8]) -> SegmentData {
    let n = usize::from((b[0] >> 1) & 0x07);
    let mut bytes = [0u8; 7];
    bytes[..7 - n].copy_from_slice(&b[1..8 - n]);
    SegmentData {
        bytes,
        len: (7 - n) as u8,
    }
}

/// Writes the segment bytes and returns the flag bits of byte 0.
fn emit_segment(b: &mut [u8; 8], toggle: bool, last: bool, data: SegmentData) -> u8 {
    b[1..8].copy_from_slice(&data.bytes);
    let n = 7 - data.len;
    (if toggle { T_BIT } else { 0 }) | (n << 1) | if last { C_BIT } else { 0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const I1017: Index = Index(0x1017);
    const S0: SubIndex = SubIndex(0);

    #[test]
    fn initiate_download_expedited_fixture() {
        let bytes = [
            0x2B, // ccs=1 (001), x=0, n=2 (10), e=1, s=1: 2 data bytes
            0x17, 0x10, // index 0x1017, LSB first
            0x00, // sub-index 0
            0xE8, 0x03, // data: 1000 ms
            0x00, 0x00, // n = 2 bytes without data
        ];
        let req = SdoRequest::InitiateDownload {
            index: I1017,
            sub: S0,
            data: InitiateData::Expedited(Expedited::new(&[0xE8, 0x03]).unwrap()),
        };
        assert_eq!(SdoRequest::parse(&bytes), Ok(req));
        assert_eq!(req.emit(), bytes);
    }

    #[test]
    fn initiate_download_expedited_unsized_fixture() {
        let bytes = [
            0x22, // ccs=1, n=0, e=1, s=0: unspecified size
            0x00, 0x20, // index 0x2000
            0x01, // sub-index 1
            0x01, 0x02, 0x03, 0x04, // four bytes, receiver takes what it needs
        ];
        let req = SdoRequest::parse(&bytes).unwrap();
        let SdoRequest::InitiateDownload {
            data: InitiateData::Expedited(x),
            ..
        } = req
        else {
            panic!("{req:?}")
        };
        assert!(!x.size_indicated());
        assert_eq!(x.data(), [1, 2, 3, 4]);
        assert_eq!(req.emit(), bytes);
    }

    #[test]
    fn initiate_download_segmented_fixture() {
        let bytes = [
            0x21, // ccs=1, e=0, s=1: segmented, size indicated
            0x08, 0x10, // index 0x1008
            0x00, // sub-index 0
            0x40, 0x00, 0x00, 0x00, // size 64 bytes
        ];
        let req = SdoRequest::InitiateDownload {
            index: Index(0x1008),
            sub: S0,
            data: InitiateData::Segmented { size: Some(64) },
        };
        assert_eq!(SdoRequest::parse(&bytes), Ok(req));
        assert_eq!(req.emit(), bytes);
        // 0x20: ccs=1, e=0, s=0: segmented, no size.
        let no_size = [0x20, 0x08, 0x10, 0x00, 0, 0, 0, 0];
        assert_eq!(
            SdoRequest::parse(&no_size),
            Ok(SdoRequest::InitiateDownload {
                index: Index(0x1008),
                sub: S0,
                data: InitiateData::Segmented { size: None },
            })
        );
    }

    #[test]
    fn download_segment_fixtures() {
        let bytes = [
            0x00, // ccs=0, t=0, n=0, c=0: 7 bytes, more follow
            b'M', b'o', b'v', b'i', b'n', b'g', b' ', // 7 data bytes
        ];
        let req = SdoRequest::DownloadSegment {
            toggle: false,
            last: false,
            data: SegmentData::new(b"Moving ").unwrap(),
        };
        assert_eq!(SdoRequest::parse(&bytes), Ok(req));
        assert_eq!(req.emit(), bytes);
        let last = [
            0x1B, // ccs=0, t=1, n=5 (101), c=1: 2 bytes, last segment
            b'O', b'K', // 2 data bytes
            0x00, 0x00, 0x00, 0x00, 0x00, // 5 bytes without data
        ];
        let req = SdoRequest::DownloadSegment {
            toggle: true,
            last: true,
            data: SegmentData::new(b"OK").unwrap(),
        };
        assert_eq!(SdoRequest::parse(&last), Ok(req));
        assert_eq!(req.emit(), last);
    }

    #[test]
    fn upload_request_fixtures() {
        let init = [
            0x40, // ccs=2: initiate upload
            0x00, 0x10, // index 0x1000
            0x00, // sub-index 0
            0x00, 0x00, 0x00, 0x00, // reserved
        ];
        let req = SdoRequest::InitiateUpload {
            index: Index(0x1000),
            sub: S0,
        };
        assert_eq!(SdoRequest::parse(&init), Ok(req));
        assert_eq!(req.emit(), init);
        // 0x70: ccs=3, t=1; seven reserved bytes.
        let seg = [0x70, 0, 0, 0, 0, 0, 0, 0];
        assert_eq!(
            SdoRequest::parse(&seg),
            Ok(SdoRequest::UploadSegment { toggle: true })
        );
        // 0x60: ccs=3, t=0.
        assert_eq!(
            SdoRequest::UploadSegment { toggle: false }.emit(),
            [0x60, 0, 0, 0, 0, 0, 0, 0]
        );
    }

    #[test]
    fn server_response_fixtures() {
        let up = [
            0x43, // scs=2, n=0, e=1, s=1: 4 bytes expedited
            0x00, 0x10, // index 0x1000
            0x00, // sub-index 0
            0x92, 0x01, 0x02, 0x00, // 0x00020192, CiA 402 drive
        ];
        let resp = SdoResponse::InitiateUpload {
            index: Index(0x1000),
            sub: S0,
            data: InitiateData::Expedited(Expedited::new(&[0x92, 0x01, 0x02, 0x00]).unwrap()),
        };
        assert_eq!(SdoResponse::parse(&up), Ok(resp));
        assert_eq!(resp.emit(), up);
        let ack = [
            0x60, // scs=3: initiate download response
            0x17, 0x10, // index 0x1017
            0x00, // sub-index 0
            0x00, 0x00, 0x00, 0x00, // reserved
        ];
        assert_eq!(
            SdoResponse::parse(&ack),
            Ok(SdoResponse::InitiateDownload {
                index: I1017,
                sub: S0
            })
        );
        // 0x30: scs=1, t=1: download segment response.
        assert_eq!(
            SdoResponse::parse(&[0x30, 0, 0, 0, 0, 0, 0, 0]),
            Ok(SdoResponse::DownloadSegment { toggle: true })
        );
        let seg = [
            0x0D, // scs=0, t=0, n=6 (110), c=1: one byte, last
            b'!', // data
            0, 0, 0, 0, 0, 0, // 6 bytes without data
        ];
        assert_eq!(
            SdoResponse::parse(&seg),
            Ok(SdoResponse::UploadSegment {
                toggle: false,
                last: true,
                data: SegmentData::new(b"!").unwrap()
            })
        );
    }

    #[test]
    fn abort_fixture() {
        let bytes = [
            0x80, // cs=4: abort
            0x00, 0x30, // index 0x3000
            0x00, // sub-index 0
            0x00, 0x00, 0x02, 0x06, // 0x06020000 object does not exist, LSB first
        ];
        let a = SdoResponse::Abort {
            index: Index(0x3000),
            sub: S0,
            abort: SdoAbort::ObjectDoesNotExist,
        };
        assert_eq!(SdoResponse::parse(&bytes), Ok(a));
        assert_eq!(a.emit(), bytes);
        assert!(matches!(
            SdoRequest::parse(&bytes),
            Ok(SdoRequest::Abort {
                abort: SdoAbort::ObjectDoesNotExist,
                ..
            })
        ));
    }

    #[test]
    fn malformed_frames() {
        assert_eq!(
            SdoRequest::parse(&[0x40, 0, 0x10]),
            Err(CodecError::Length(3))
        );
        assert_eq!(SdoResponse::parse(&[0; 9]), Err(CodecError::Length(9)));
        // 0xC0: ccs=6, block download.
        assert_eq!(
            SdoRequest::parse(&[0xC0, 0, 0, 0, 0, 0, 0, 0]),
            Err(CodecError::BlockTransfer)
        );
        // 0xA0: ccs=5, block upload.
        assert_eq!(
            SdoRequest::parse(&[0xA0, 0, 0, 0, 0, 0, 0, 0]),
            Err(CodecError::BlockTransfer)
        );
        // 0xE0: cs=7, undefined.
        assert_eq!(
            SdoResponse::parse(&[0xE0, 0, 0, 0, 0, 0, 0, 0]),
            Err(CodecError::UnknownCommand(7))
        );
        assert_eq!(
            multiplexer(&[0x40, 0x08, 0x10, 0x02]),
            (Index(0x1008), SubIndex(2))
        );
        assert_eq!(multiplexer(&[0x40]), (Index(0), SubIndex(0)));
    }

    fn abort() -> impl Strategy<Value = SdoAbort> {
        any::<u32>().prop_map(SdoAbort::from_code)
    }

    fn initiate() -> impl Strategy<Value = InitiateData> {
        prop_oneof![
            proptest::collection::vec(any::<u8>(), 1..=4)
                .prop_map(|d| InitiateData::Expedited(Expedited::new(&d).unwrap())),
            any::<[u8; 4]>().prop_map(|d| InitiateData::Expedited(Expedited::unsized_data(d))),
            proptest::option::of(any::<u32>()).prop_map(|size| InitiateData::Segmented { size }),
        ]
    }

    fn segment() -> impl Strategy<Value = SegmentData> {
        proptest::collection::vec(any::<u8>(), 0..=7).prop_map(|d| SegmentData::new(&d).unwrap())
    }

    fn request() -> impl Strategy<Value = SdoRequest> {
        prop_oneof![
            (any::<u16>(), any::<u8>(), initiate()).prop_map(|(i, s, data)| {
                SdoRequest::InitiateDownload {
                    index: Index(i),
                    sub: SubIndex(s),
                    data,
                }
            }),
            (any::<bool>(), any::<bool>(), segment()).prop_map(|(toggle, last, data)| {
                SdoRequest::DownloadSegment { toggle, last, data }
            }),
            (any::<u16>(), any::<u8>()).prop_map(|(i, s)| SdoRequest::InitiateUpload {
                index: Index(i),
                sub: SubIndex(s)
            }),
            any::<bool>().prop_map(|toggle| SdoRequest::UploadSegment { toggle }),
            (any::<u16>(), any::<u8>(), abort()).prop_map(|(i, s, abort)| SdoRequest::Abort {
                index: Index(i),
                sub: SubIndex(s),
                abort
            }),
        ]
    }

    fn response() -> impl Strategy<Value = SdoResponse> {
        prop_oneof![
            (any::<u16>(), any::<u8>()).prop_map(|(i, s)| SdoResponse::InitiateDownload {
                index: Index(i),
                sub: SubIndex(s)
            }),
            any::<bool>().prop_map(|toggle| SdoResponse::DownloadSegment { toggle }),
            (any::<u16>(), any::<u8>(), initiate()).prop_map(|(i, s, data)| {
                SdoResponse::InitiateUpload {
                    index: Index(i),
                    sub: SubIndex(s),
                    data,
                }
            }),
            (any::<bool>(), any::<bool>(), segment())
                .prop_map(|(toggle, last, data)| SdoResponse::UploadSegment { toggle, last, data }),
            (any::<u16>(), any::<u8>(), abort()).prop_map(|(i, s, abort)| SdoResponse::Abort {
                index: Index(i),
                sub: SubIndex(s),
                abort
            }),
        ]
    }

    proptest! {
        #[test]
        fn request_emit_parse_is_identity(r in request()) {
            prop_assert_eq!(SdoRequest::parse(&r.emit()), Ok(r));
        }

        #[test]
        fn response_emit_parse_is_identity(r in response()) {
            prop_assert_eq!(SdoResponse::parse(&r.emit()), Ok(r));
        }

        #[test]
        fn parse_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..=10)) {
            let _ = SdoRequest::parse(&bytes);
            let _ = SdoResponse::parse(&bytes);
        }
    }
}
