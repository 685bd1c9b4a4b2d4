//! The SDO server, CiA 301 §7.2.4.3: answers the requests of one client on
//! COB-ID 0x600 + node-ID with responses on 0x580 + node-ID, reading and
//! writing the object dictionary it owns.
//!
//! Guarantees: never panics; every request addressed to it gets at most one
//! response (an abort for anything malformed or refused); a segmented
//! transfer the client abandons is aborted with 0x05040000 by
//! [`SdoServer::handle_timeout`]. Expedited transfers do not allocate.
//!
//! Aborts it sends besides those of [`ObjectDictionary::sdo_read`] and
//! [`ObjectDictionary::sdo_write`]: 0x05040001 for an unknown command
//! specifier, a block transfer, or a segment outside a transfer; 0x05030000
//! for a toggle bit that did not alternate; 0x06070010 when a segmented
//! download's indicated size differs from the bytes received (0x06070012 /
//! 0x06070013 when it differs from the object's fixed size); 0x05040005
//! above [`SdoServer::set_max_download`]; 0x08000000 for a frame that is not
//! 8 bytes long; 0x05040000 on timeout. A client's abort ends the transfer
//! silently. A new initiate request abandons the transfer in progress.

use core::time::Duration;
use std::collections::VecDeque;

use super::SdoAbort;
use super::codec::{Expedited, InitiateData, SdoRequest, SdoResponse, SegmentData, multiplexer};
use crate::frame::Frame;
use crate::ids::{CobId, Index, NodeId, SubIndex};
use crate::od::{AcceptAll, ObjectDictionary, WriteValidator, Written};
use crate::time::Timestamp;

/// Default time a segmented transfer may wait for the client's next request.
pub const DEFAULT_SERVER_TIMEOUT: Duration = Duration::from_millis(1000);

/// Default largest segmented download the server buffers, in bytes.
pub const DEFAULT_MAX_DOWNLOAD: usize = 4096;

/// An SDO server bound to one object dictionary and one write validator.
#[derive(Debug)]
pub struct SdoServer<V = AcceptAll> {
    node: NodeId,
    od: ObjectDictionary,
    validator: V,
    timeout: Duration,
    max_download: usize,
    state: State,
    tx: VecDeque<Frame>,
    events: VecDeque<Written>,
}

#[derive(Debug)]
enum State {
    Idle,
    Download {
        index: Index,
        sub: SubIndex,
        toggle: bool,
        size: Option<u32>,
        buf: Vec<u8>,
        deadline: Timestamp,
    },
    Upload {
        index: Index,
        sub: SubIndex,
        toggle: bool,
        data: Vec<u8>,
        pos: usize,
        deadline: Timestamp,
    },
}

impl SdoServer<AcceptAll> {
    /// A server for `node` that accepts every write the dictionary allows.
    pub fn new(node: NodeId, od: ObjectDictionary) -> SdoServer<AcceptAll> {
        SdoServer::with_validator(node, od, AcceptAll)
    }
}

impl<V: WriteValidator> SdoServer<V> {
    /// A server for `node` whose writes also pass `validator`.
    pub fn with_validator(node: NodeId, od: ObjectDictionary, validator: V) -> SdoServer<V> {
        SdoServer {
            node,
            od,
            validator,
            timeout: DEFAULT_SERVER_TIMEOUT,
            max_download: DEFAULT_MAX_DOWNLOAD,
            state: State::Idle,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    /// Sets how long a segmented transfer may idle before it is aborted.
    pub fn set_timeout(&mut self, timeout: Duration) {
        self.timeout = timeout;
    }

    /// Sets the largest segmented download accepted (larger ones: 0x05040005).
    pub fn set_max_download(&mut self, bytes: usize) {
        self.max_download = bytes;
    }

    /// The node-ID served.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The dictionary.
    pub fn od(&self) -> &ObjectDictionary {
        &self.od
    }

    /// The dictionary, for the application's own reads and writes.
    pub fn od_mut(&mut self) -> &mut ObjectDictionary {
        &mut self.od
    }

    /// The validator.
    pub fn validator(&self) -> &V {
        &self.validator
    }

    /// The validator, so that its owner can update the state it checks.
    pub fn validator_mut(&mut self) -> &mut V {
        &mut self.validator
    }

    /// True while a segmented transfer is in progress.
    pub fn is_busy(&self) -> bool {
        !matches!(self.state, State::Idle)
    }

    /// Handles one received frame; frames not addressed to 0x600 + node-ID
    /// and remote frames are ignored.
    pub fn handle_frame(&mut self, now: Timestamp, frame: &Frame) {
        if frame.is_remote() || frame.standard_id() != Some(CobId::sdo_rx(self.node).raw()) {
            return;
        }
        let bytes = frame.data();
        match SdoRequest::parse(bytes) {
            Ok(req) => self.handle_request(now, req),
            Err(e) => {
                let (index, sub) = multiplexer(bytes);
                let abort = match e {
                    super::CodecError::Length(_) => SdoAbort::GeneralError,
                    _ => SdoAbort::CommandSpecifierInvalid,
                };
                self.state = State::Idle;
                self.send(SdoResponse::Abort { index, sub, abort });
            }
        }
    }

    /// Aborts a segmented transfer the client has not continued in time
    /// (0x05040000).
    pub fn handle_timeout(&mut self, now: Timestamp) {
        if let Some(deadline) = self.poll_timeout()
            && now >= deadline
        {
            let (index, sub) = self.current_mux();
            self.state = State::Idle;
            self.send(SdoResponse::Abort {
                index,
                sub,
                abort: SdoAbort::ProtocolTimedOut,
            });
        }
    }

    /// When [`SdoServer::handle_timeout`] should next be called.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        match self.state {
            State::Idle => None,
            State::Download { deadline, .. } | State::Upload { deadline, .. } => Some(deadline),
        }
    }

    /// The next response to send on 0x580 + node-ID.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.tx.pop_front()
    }

    /// The next notice of a successful SDO write, for the owner to act on.
    pub fn poll_event(&mut self) -> Option<Written> {
        self.events.pop_front()
    }

    fn handle_request(&mut self, now: Timestamp, req: SdoRequest) {
        let deadline = now + self.timeout;
        match req {
            SdoRequest::InitiateDownload { index, sub, data } => {
                self.state = State::Idle;
                self.initiate_download(index, sub, data, deadline);
            }
            SdoRequest::DownloadSegment { toggle, last, data } => {
                self.download_segment(toggle, last, data, deadline);
            }
            SdoRequest::InitiateUpload { index, sub } => {
                self.state = State::Idle;
                self.initiate_upload(index, sub, deadline);
            }
            SdoRequest::UploadSegment { toggle } => self.upload_segment(toggle, deadline),
            SdoRequest::Abort { .. } => self.state = State::Idle,
        }
    }

    fn initiate_download(
        &mut self,
        index: Index,
        sub: SubIndex,
        data: InitiateData,
        deadline: Timestamp,
    ) {
        match data {
            InitiateData::Expedited(x) => {
                let mut bytes = x.data();
                if !x.size_indicated() {
                    // e = 1, s = 0: take as many bytes as the object holds.
                    if let Ok(e) = self.od.entry(index, sub)
                        && let Some(n) = e.data_type().size()
                    {
                        bytes = bytes.get(..n).unwrap_or(bytes);
                    }
                }
                let resp = match self.od.sdo_write(index, sub, bytes, &mut self.validator) {
                    Ok(w) => {
                        self.events.push_back(w);
                        SdoResponse::InitiateDownload { index, sub }
                    }
                    Err(abort) => SdoResponse::Abort { index, sub, abort },
                };
                self.send(resp);
            }
            InitiateData::Segmented { size } => {
                let check = self.od.sdo_check_writable(index, sub).and_then(|ty| {
                    let Some(n) = size else { return Ok(()) };
                    match ty.size() {
                        Some(t) if n as usize > t => Err(SdoAbort::DataTypeLengthTooHigh),
                        Some(t) if (n as usize) < t => Err(SdoAbort::DataTypeLengthTooLow),
                        _ if n as usize > self.max_download => Err(SdoAbort::OutOfMemory),
                        _ => Ok(()),
                    }
                });
                match check {
                    Ok(()) => {
                        self.state = State::Download {
                            index,
                            sub,
                            toggle: false,
                            size,
                            buf: Vec::new(),
                            deadline,
                        };
                        self.send(SdoResponse::InitiateDownload { index, sub });
                    }
                    Err(abort) => self.send(SdoResponse::Abort { index, sub, abort }),
                }
            }
        }
    }

    fn download_segment(
        &mut self,
        t: bool,
        last: bool,
        data: SegmentData,
        new_deadline: Timestamp,
    ) {
        let State::Download {
            index,
            sub,
            toggle,
            size,
            buf,
            deadline,
        } = &mut self.state
        else {
            return self.protocol_abort(SdoAbort::CommandSpecifierInvalid);
        };
        let (index, sub) = (*index, *sub);
        if t != *toggle {
            return self.protocol_abort(SdoAbort::ToggleBitNotAlternated);
        }
        buf.extend_from_slice(data.data());
        let len = buf.len();
        if size.is_some_and(|n| len > n as usize) {
            return self.protocol_abort(SdoAbort::DataTypeLengthTooHigh);
        }
        if len > self.max_download {
            return self.protocol_abort(SdoAbort::OutOfMemory);
        }
        *toggle = !*toggle;
        *deadline = new_deadline;
        if !last {
            return self.send(SdoResponse::DownloadSegment { toggle: t });
        }
        let State::Download { size, buf, .. } = core::mem::replace(&mut self.state, State::Idle)
        else {
            return;
        };
        if size.is_some_and(|n| buf.len() != n as usize) {
            return self.send(SdoResponse::Abort {
                index,
                sub,
                abort: SdoAbort::DataTypeLengthMismatch,
            });
        }
        let resp = match self.od.sdo_write(index, sub, &buf, &mut self.validator) {
            Ok(w) => {
                self.events.push_back(w);
                SdoResponse::DownloadSegment { toggle: t }
            }
            Err(abort) => SdoResponse::Abort { index, sub, abort },
        };
        self.send(resp);
    }

    fn initiate_upload(&mut self, index: Index, sub: SubIndex, deadline: Timestamp) {
        let value = match self.od.sdo_read(index, sub) {
            Ok(v) => v,
            Err(abort) => return self.send(SdoResponse::Abort { index, sub, abort }),
        };
        let len = value.encoded_len();
        if (1..=4).contains(&len) {
            let mut buf = [0u8; 4];
            let n = value.encode_into(&mut buf).unwrap_or(0);
            if let Some(x) = Expedited::new(&buf[..n]) {
                return self.send(SdoResponse::InitiateUpload {
                    index,
                    sub,
                    data: InitiateData::Expedited(x),
                });
            }
        }
        let data = value.to_bytes();
        let Ok(size) = u32::try_from(data.len()) else {
            return self.send(SdoResponse::Abort {
                index,
                sub,
                abort: SdoAbort::OutOfMemory,
            });
        };
        self.state = State::Upload {
            index,
            sub,
            toggle: false,
            data,
            pos: 0,
            deadline,
        };
        self.send(SdoResponse::InitiateUpload {
            index,
            sub,
            data: InitiateData::Segmented { size: Some(size) },
        });
    }

    fn upload_segment(&mut self, t: bool, new_deadline: Timestamp) {
        let State::Upload {
            toggle,
            data,
            pos,
            deadline,
            ..
        } = &mut self.state
        else {
            return self.protocol_abort(SdoAbort::CommandSpecifierInvalid);
        };
        if t != *toggle {
            return self.protocol_abort(SdoAbort::ToggleBitNotAlternated);
        }
        let rest = data.get(*pos..).unwrap_or(&[]);
        let seg = SegmentData::from_prefix(rest);
        let last = seg.data().len() == rest.len();
        *pos += seg.data().len();
        *toggle = !*toggle;
        *deadline = new_deadline;
        if last {
            self.state = State::Idle;
        }
        self.send(SdoResponse::UploadSegment {
            toggle: t,
            last,
            data: seg,
        });
    }

    /// Aborts the current transfer (or answers a stray segment) with `abort`.
    fn protocol_abort(&mut self, abort: SdoAbort) {
        let (index, sub) = self.current_mux();
        self.state = State::Idle;
        self.send(SdoResponse::Abort { index, sub, abort });
    }

    fn current_mux(&self) -> (Index, SubIndex) {
        match self.state {
            State::Idle => (Index(0), SubIndex(0)),
            State::Download { index, sub, .. } | State::Upload { index, sub, .. } => (index, sub),
        }
    }

    fn send(&mut self, resp: SdoResponse) {
        self.tx
            .push_back(Frame::from_array(CobId::sdo_tx(self.node), resp.emit()));
    }
}
