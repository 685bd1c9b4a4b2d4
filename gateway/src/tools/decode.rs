//! The CANopen decoder behind `gateway decode` and `gateway monitor`: one
//! line of text per frame, naming it by the pre-defined connection set (CiA
//! 301 §7.3.3) and interpreting its payload — NMT command and target, SYNC
//! counter, EMCY code and register with their texts, heartbeat / boot-up
//! state, SDO command, multiplexer, data and abort text (CiA 301 §7.2.4.3),
//! and PDOs field by field (CiA 402 controlword/statusword with the command
//! and the power state, torques in ‰ of the rated torque, positions in
//! counts, digital inputs, touch-probe status), plus a [`Stats`] summary with
//! a bus load estimate.
//!
//! PDO layouts start from the project's process data
//! ([`protocol::process_data`]: TPDO1, TPDO2 and RPDO1 as the gateway maps
//! them, and the drives' default RPDO1 and RPDO2) and follow what the log
//! shows: a mapping (0x1600+, 0x1A00+) written by SDO and confirmed by the
//! server replaces the layout of that PDO of that node from then on.
//!
//! Guarantees: pure (no I/O, no clock); never panics on any frame or line;
//! every frame gets a line, whatever it holds (anything outside the
//! connection set is shown raw as "unknown").
//!
//! What it does not do: follow COB-ID changes (a PDO moved to another
//! identifier by 0x1400+/0x1800+ sub 1 is still classified by function code,
//! see [`protocol::message`]), reassemble segmented SDO transfers (segments
//! are shown one by one), or know the meaning of manufacturer objects.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Duration;

use protocol::candump::LogLine;
use protocol::cia402::{Controlword, ModeOfOperation, Statusword};
use protocol::message::Message;
use protocol::nmt::NodeState;
use protocol::objects;
use protocol::pdo::MappingEntry;
use protocol::process_data::{
    Rpdo1, TouchProbeFunction, TouchProbeStatus, Tpdo1, Tpdo2, drive_default,
};
use protocol::sdo::{InitiateData, SdoRequest, SdoResponse};
use protocol::{Frame, Index, NodeId, SubIndex};

/// What kind of frame a line is, for the summary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Kind {
    /// NMT module control (0x000).
    Nmt,
    /// SYNC (0x080).
    Sync,
    /// TIME (0x100).
    Time,
    /// Emergency (0x080 + node).
    Emcy,
    /// Boot-up (0x700 + node, state 0).
    BootUp,
    /// Heartbeat (0x700 + node).
    Heartbeat,
    /// SDO client → server (0x600 + node).
    SdoRequest,
    /// SDO server → client (0x580 + node).
    SdoResponse,
    /// Transmit PDO n (sent by the node).
    Tpdo(u8),
    /// Receive PDO n (received by the node).
    Rpdo(u8),
    /// On an assigned identifier, but not a valid message.
    Invalid,
    /// Outside the pre-defined connection set.
    Unknown,
}

impl std::fmt::Display for Kind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Kind::Nmt => f.write_str("NMT"),
            Kind::Sync => f.write_str("SYNC"),
            Kind::Time => f.write_str("TIME"),
            Kind::Emcy => f.write_str("EMCY"),
            Kind::BootUp => f.write_str("boot-up"),
            Kind::Heartbeat => f.write_str("heartbeat"),
            Kind::SdoRequest => f.write_str("SDO client->server"),
            Kind::SdoResponse => f.write_str("SDO server->client"),
            Kind::Tpdo(n) => write!(f, "TPDO{n}"),
            Kind::Rpdo(n) => write!(f, "RPDO{n}"),
            Kind::Invalid => f.write_str("invalid"),
            Kind::Unknown => f.write_str("unknown"),
        }
    }
}

/// One decoded frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Decoded {
    /// The kind.
    pub kind: Kind,
    /// The node it is from or for (None for broadcasts and unknown frames).
    pub node: Option<NodeId>,
    /// The text, e.g. `TPDO1 node 1: position 1234 counts, velocity -5 counts/s`.
    pub text: String,
}

/// The decoder: PDO layouts per node (learned from the log) and the last
/// controlword per node (for the fault-reset edge, CiA 402-2 §6.3.1).
#[derive(Debug, Clone, Default)]
pub struct Decoder {
    /// Object names per node from its EDS ([`Decoder::with_eds`]).
    eds: BTreeMap<u8, protocol::eds::Eds>,
    /// Layouts learned from confirmed mapping writes: (node, PDO) → entries.
    learned: BTreeMap<(u8, Pdo), Vec<MappingEntry>>,
    /// Mapping entries written but not yet activated (sub 0 = count).
    pending_entries: BTreeMap<(u8, Pdo), BTreeMap<u8, MappingEntry>>,
    /// Expedited download requests awaiting their response, by node and
    /// multiplexer: a response is paired with the request it names, so a
    /// capture whose lines are not in time order (candump on a loaded
    /// machine can print a response before the next request's line) or a
    /// client with several transfers open still learns every write.
    pending_write: BTreeMap<(u8, Index, SubIndex), ([u8; 4], usize)>,
    /// A download confirmed before its request was seen, per node: under
    /// software emulation a receiver's frame queue can hold a node's response
    /// ahead of the request it answers (each CPU stamps and delivers what it
    /// sends; seen with the request stamped 5 ms earlier but printed after).
    /// Only that node's next download request may claim it, and only if it
    /// names the same multiplexer: an SDO server answers one transfer at a
    /// time (CiA 301 §7.2.4.3.1).
    early_confirm: BTreeMap<u8, (Index, SubIndex)>,
    last_controlword: BTreeMap<u8, Controlword>,
    /// Which frames are shown and counted ([`Decoder::with_filter`]); the
    /// decoder sees every frame all the same (mappings, SDO pairs).
    filter: FrameFilter,
    /// Text lines or JSON lines ([`Decoder::with_format`]).
    format: OutputFormat,
}

/// How `decode` and `monitor` print (`--format`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum OutputFormat {
    /// One line per frame: `(SECONDS.MICROS) ID#DATA  TEXT`, then the summary.
    #[default]
    Text,
    /// One JSON object per line (README, "Inspecting the bus"): per frame
    /// `{"t", "id", "rtr", "data", "kind", "node", "text"}`; per line that is
    /// not a frame `{"line", "error"}`; last `{"summary": {…}}`.
    Jsonl,
}

/// Which frames `decode` and `monitor` show: by node (`--node`) and by
/// CAN-ID (`--id`); empty lists let everything through.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FrameFilter {
    /// Nodes: a frame of the pre-defined connection set (CiA 301 §7.3.3)
    /// whose CAN-ID carries one of them, or an NMT command to one of them
    /// or to all.
    pub nodes: Vec<u8>,
    /// CAN-ID ranges, inclusive.
    pub ids: Vec<(u16, u16)>,
}

impl FrameFilter {
    /// Whether `frame` is shown.
    pub fn matches(&self, frame: &Frame) -> bool {
        let Some(id) = frame.standard_id() else {
            // an extended frame carries no CANopen node
            return self.nodes.is_empty() && self.ids.is_empty();
        };
        let id_ok = self.ids.is_empty() || self.ids.iter().any(|(a, b)| (*a..=*b).contains(&id));
        let node_ok = self.nodes.is_empty()
            || match (id, frame.data()) {
                (0x000, [_, target, ..]) => *target == 0 || self.nodes.contains(target),
                (0x000, _) => false,
                _ => {
                    let node = (id & 0x7F) as u8;
                    id > 0x080 && node != 0 && self.nodes.contains(&node)
                }
            };
        id_ok && node_ok
    }

    /// `--id`: `0x181`, `0x181-0x184`, `385` (decimal), comma-separated.
    pub fn parse_ids(text: &str) -> Result<Vec<(u16, u16)>, String> {
        let one = |t: &str| -> Result<u16, String> {
            let t = t.trim();
            let v = match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
                Some(h) => u16::from_str_radix(h, 16),
                None => t.parse::<u16>(),
            }
            .map_err(|_| format!("{t:?} is not a CAN-ID"))?;
            if v > 0x7FF {
                return Err(format!("{t} is above 0x7FF (an 11-bit CAN-ID)"));
            }
            Ok(v)
        };
        text.split(',')
            .map(|part| match part.split_once('-') {
                Some((a, b)) => {
                    let (a, b) = (one(a)?, one(b)?);
                    if a > b {
                        return Err(format!("{part:?}: the range runs backwards"));
                    }
                    Ok((a, b))
                }
                None => one(part).map(|v| (v, v)),
            })
            .collect()
    }
}

/// Open expedited downloads the decoder keeps at most (all nodes).
const MAX_PENDING_WRITES: usize = 1024;

/// A PDO by direction and number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
enum Pdo {
    T(u8),
    R(u8),
}

impl Decoder {
    /// A decoder with the project's default PDO layouts.
    pub fn new() -> Decoder {
        Decoder::default()
    }

    /// Name `node`'s objects in SDO lines from its EDS (CiA 306-1),
    /// manufacturer objects included; the built-in names stay for objects
    /// the file does not describe.
    pub fn with_eds(mut self, node: NodeId, eds: protocol::eds::Eds) -> Decoder {
        self.eds.insert(node.get(), eds);
        self
    }

    /// Show and count only the frames `filter` lets through.
    pub fn with_filter(mut self, filter: FrameFilter) -> Decoder {
        self.filter = filter;
        self
    }

    /// Print JSON lines instead of text.
    pub fn with_format(mut self, format: OutputFormat) -> Decoder {
        self.format = format;
        self
    }

    /// The output format.
    pub fn format(&self) -> OutputFormat {
        self.format
    }

    /// The output line of a decoded frame at `timestamp`.
    pub fn line(&self, timestamp: Duration, frame: &Frame, d: &Decoded) -> String {
        match self.format {
            OutputFormat::Text => format_line(timestamp, frame, &d.text),
            OutputFormat::Jsonl => {
                let data: String = frame.data().iter().map(|b| format!("{b:02X}")).collect();
                serde_json::json!({
                    "t": timestamp.as_secs_f64(),
                    "id": frame.id().raw(),
                    "extended": frame.standard_id().is_none(),
                    "rtr": frame.is_remote(),
                    "data": data,
                    "kind": d.kind.to_string(),
                    "node": d.node.map(NodeId::get),
                    "text": d.text,
                })
                .to_string()
            }
        }
    }

    /// The output line of an input line `number` that is not a frame.
    pub fn problem(&self, number: usize, text: &str) -> String {
        match self.format {
            OutputFormat::Text => format!("line {number}: {text}"),
            OutputFormat::Jsonl => serde_json::json!({ "line": number, "error": text }).to_string(),
        }
    }

    /// Whether `frame` is shown ([`Decoder::with_filter`]).
    pub fn shows(&self, frame: &Frame) -> bool {
        self.filter.matches(frame)
    }

    /// The name of `node`'s `index:sub`: its EDS's, else the built-in one.
    fn name(&self, node: NodeId, index: Index, sub: SubIndex) -> String {
        self.eds
            .get(&node.get())
            .and_then(|e| e.entry(index.0, sub.0))
            .map_or_else(
                || object_name(index).to_owned(),
                |e| format!("{:?}", e.name),
            )
    }

    /// Decode one frame.
    pub fn decode(&mut self, frame: &Frame) -> Decoded {
        let msg = match Message::parse(frame) {
            Ok(m) => m,
            Err(e) => {
                return Decoded {
                    kind: Kind::Invalid,
                    node: frame
                        .standard_id()
                        .and_then(protocol::CobId::new)
                        .and_then(|c| c.node()),
                    text: format!("invalid ({e}): {frame}"),
                };
            }
        };
        let node = msg.node();
        let (kind, text) = match msg {
            Message::Nmt(m) => (Kind::Nmt, format!("NMT {} {}", m.command, m.target)),
            Message::Sync(s) => (Kind::Sync, s.to_string()),
            Message::Time(t) => (Kind::Time, t.to_string()),
            Message::Emcy { .. } => (Kind::Emcy, msg.to_string()),
            Message::Heartbeat { node, state } => {
                if state == NodeState::Initialising {
                    // A boot-up restores the node's default mappings (CiA 301 §7.3.2.2.4).
                    self.learned.retain(|(n, _), _| *n != node.get());
                    self.pending_entries.retain(|(n, _), _| *n != node.get());
                    self.early_confirm.remove(&node.get());
                    (Kind::BootUp, format!("boot-up node {node}"))
                } else {
                    (Kind::Heartbeat, format!("heartbeat node {node}: {state}"))
                }
            }
            Message::SdoRequest { node, data } => (Kind::SdoRequest, self.sdo_request(node, &data)),
            Message::SdoResponse { node, data } => {
                (Kind::SdoResponse, self.sdo_response(node, &data))
            }
            Message::Tpdo { n, node, data } => {
                (Kind::Tpdo(n), self.pdo(Pdo::T(n), node, data.as_slice()))
            }
            Message::Rpdo { n, node, data } => {
                (Kind::Rpdo(n), self.pdo(Pdo::R(n), node, data.as_slice()))
            }
            Message::Unknown(f) => (Kind::Unknown, format!("unknown {f}")),
        };
        Decoded { kind, node, text }
    }

    fn sdo_request(&mut self, node: NodeId, data: &[u8; 8]) -> String {
        let head = format!("SDO client->server node {node}: ");
        let body = match SdoRequest::parse(data) {
            Ok(SdoRequest::InitiateDownload {
                index,
                sub,
                data: d,
            }) => {
                let mut s = format!("write {} {index}:{sub}", self.name(node, index, sub));
                match d {
                    InitiateData::Expedited(x) => {
                        let mut b = [0u8; 4];
                        let len = x.data().len().min(4);
                        b[..len].copy_from_slice(&x.data()[..len]);
                        // Bounded: a log of garbage requests cannot grow it.
                        if self.pending_write.len() >= MAX_PENDING_WRITES {
                            self.pending_write.clear();
                        }
                        if self.early_confirm.remove(&node.get()) == Some((index, sub)) {
                            self.pending_write.remove(&(node.get(), index, sub));
                            self.learn(node, index, sub, &b[..len]);
                        } else {
                            self.pending_write
                                .insert((node.get(), index, sub), (b, len));
                        }
                        let _ = write!(s, " expedited {}", bytes_value(x.data()));
                        s.push_str(&meaning(index, sub, x.data()));
                    }
                    InitiateData::Segmented { size } => {
                        self.early_confirm.remove(&node.get());
                        self.pending_write.remove(&(node.get(), index, sub));
                        match size {
                            Some(n) => {
                                let _ = write!(s, " segmented, {n} bytes follow");
                            }
                            None => s.push_str(" segmented, size not indicated"),
                        }
                    }
                }
                s
            }
            Ok(SdoRequest::DownloadSegment { toggle, last, data }) => format!(
                "download segment toggle {}{}: {}",
                u8::from(toggle),
                if last { " last" } else { "" },
                segment_text(data.data())
            ),
            Ok(SdoRequest::InitiateUpload { index, sub }) => {
                format!("read {} {index}:{sub}", self.name(node, index, sub))
            }
            Ok(SdoRequest::UploadSegment { toggle }) => {
                format!("upload segment request toggle {}", u8::from(toggle))
            }
            Ok(SdoRequest::Abort { index, sub, abort }) => {
                self.pending_write.remove(&(node.get(), index, sub));
                format!("abort {index}:{sub}: {}", abort_text(abort))
            }
            Err(e) => format!("not understood ({e}):{}", hex(data)),
        };
        head + &body
    }

    fn sdo_response(&mut self, node: NodeId, data: &[u8; 8]) -> String {
        let head = format!("SDO server->client node {node}: ");
        let body = match SdoResponse::parse(data) {
            Ok(SdoResponse::InitiateDownload { index, sub }) => {
                if let Some((b, len)) = self.pending_write.remove(&(node.get(), index, sub)) {
                    self.learn(node, index, sub, &b[..len]);
                } else {
                    self.early_confirm.insert(node.get(), (index, sub));
                }
                format!(
                    "write {} {index}:{sub} confirmed",
                    self.name(node, index, sub)
                )
            }
            Ok(SdoResponse::DownloadSegment { toggle }) => {
                format!("download segment toggle {} confirmed", u8::from(toggle))
            }
            Ok(SdoResponse::InitiateUpload {
                index,
                sub,
                data: d,
            }) => {
                let mut s = format!("read {} {index}:{sub} =", self.name(node, index, sub));
                match d {
                    InitiateData::Expedited(x) => {
                        let _ = write!(s, " expedited {}", bytes_value(x.data()));
                        s.push_str(&meaning(index, sub, x.data()));
                    }
                    InitiateData::Segmented { size: Some(n) } => {
                        let _ = write!(s, " segmented, {n} bytes follow");
                    }
                    InitiateData::Segmented { size: None } => {
                        s.push_str(" segmented, size not indicated");
                    }
                }
                s
            }
            Ok(SdoResponse::UploadSegment { toggle, last, data }) => format!(
                "upload segment toggle {}{}: {}",
                u8::from(toggle),
                if last { " last" } else { "" },
                segment_text(data.data())
            ),
            Ok(SdoResponse::Abort { index, sub, abort }) => {
                self.pending_write.remove(&(node.get(), index, sub));
                format!("abort {index}:{sub}: {}", abort_text(abort))
            }
            Err(e) => format!("not understood ({e}):{}", hex(data)),
        };
        head + &body
    }

    /// A confirmed expedited write: follow PDO mapping changes (CiA 301
    /// §7.5.2.35/36: entries at sub 1.., then the count at sub 0).
    fn learn(&mut self, node: NodeId, index: Index, sub: SubIndex, bytes: &[u8]) {
        // Only PDOs 1..=4 have pre-defined COB-IDs to be recognised by.
        let pdo = match index.0 {
            0x1600..=0x1603 => Pdo::R((index.0 - 0x1600 + 1) as u8),
            0x1A00..=0x1A03 => Pdo::T((index.0 - 0x1A00 + 1) as u8),
            _ => return,
        };
        let key = (node.get(), pdo);
        let mut raw = [0u8; 4];
        let n = bytes.len().min(4);
        raw[..n].copy_from_slice(&bytes[..n]);
        let value = u32::from_le_bytes(raw);
        if sub.0 == 0 {
            let count = value.min(64) as u8;
            if count == 0 {
                // Mapping disabled while it is rewritten: keep the entries
                // written from here on.
                self.pending_entries.entry(key).or_default();
                self.learned.insert(key, Vec::new());
            } else {
                let entries = self.pending_entries.remove(&key).unwrap_or_default();
                let list: Vec<MappingEntry> = (1..=count)
                    .map(|i| {
                        entries
                            .get(&i)
                            .copied()
                            .or_else(|| {
                                self.learned
                                    .get(&key)
                                    .and_then(|l| l.get(usize::from(i) - 1))
                                    .copied()
                            })
                            .unwrap_or(MappingEntry::new(0, 0, 0))
                    })
                    .collect();
                self.learned.insert(key, list);
            }
        } else {
            self.pending_entries
                .entry(key)
                .or_default()
                .insert(sub.0, MappingEntry::from_u32(value));
        }
    }

    /// The layouts a PDO of `node` may have, most likely first: the one
    /// learned from the log, else the gateway's ([`protocol::process_data`]),
    /// then the drive's own default (what a node has before a master remaps
    /// it).
    fn layouts(&self, pdo: Pdo, node: NodeId) -> Vec<Vec<MappingEntry>> {
        if let Some(l) = self.learned.get(&(node.get(), pdo)) {
            return vec![l.clone()];
        }
        match pdo {
            Pdo::T(1) => vec![Tpdo1::MAPPING.to_vec()],
            Pdo::T(2) => vec![Tpdo2::MAPPING.to_vec()],
            Pdo::R(1) => vec![Rpdo1::MAPPING.to_vec(), drive_default::RPDO1.to_vec()],
            Pdo::R(2) => vec![drive_default::RPDO2.to_vec()],
            _ => Vec::new(),
        }
    }

    fn pdo(&mut self, pdo: Pdo, node: NodeId, data: &[u8]) -> String {
        let name = match pdo {
            Pdo::T(n) => format!("TPDO{n}"),
            Pdo::R(n) => format!("RPDO{n}"),
        };
        let mut s = format!("{name} node {node}:");
        let layouts = self.layouts(pdo, node);
        let fits = |l: &Vec<MappingEntry>| {
            let bits: u32 = l.iter().map(|e| u32::from(e.bits)).sum();
            !l.is_empty()
                && l.iter().all(|e| e.bits % 8 == 0)
                && bits.div_ceil(8) as usize == data.len()
        };
        let Some(layout) = layouts.iter().find(|l| fits(l)).cloned() else {
            s.push_str(&hex(data));
            if let Some(l) = layouts.first() {
                let bits: u32 = l.iter().map(|e| u32::from(e.bits)).sum();
                let _ = write!(
                    s,
                    " ({} bytes, the mapping has {})",
                    data.len(),
                    bits.div_ceil(8)
                );
            }
            return s;
        };
        let mut pos = 0usize;
        let mut first = true;
        for e in &layout {
            let len = usize::from(e.bits / 8);
            let Some(field) = data.get(pos..pos + len) else {
                break;
            };
            pos += len;
            s.push_str(if first { " " } else { ", " });
            first = false;
            s.push_str(&self.field(node, *e, field));
        }
        s
    }

    /// One mapped object's value, with its CiA 402 meaning.
    fn field(&mut self, node: NodeId, e: MappingEntry, b: &[u8]) -> String {
        let u = le_u64(b);
        let i = le_i64(b);
        match (e.index.0, e.sub.0, b.len()) {
            (objects::CONTROLWORD, 0, 2) => {
                let cw = Controlword(u as u16);
                let prev = self
                    .last_controlword
                    .insert(node.get(), cw)
                    .unwrap_or_default();
                format!("controlword {cw} ({})", cw.command(prev))
            }
            (objects::STATUSWORD, 0, 2) => format!("statusword {}", Statusword(u as u16)),
            (objects::MODES_OF_OPERATION, 0, 1) | (0x6061, 0, 1) => {
                format!("mode {}", ModeOfOperation::from_i8(i as i8))
            }
            (objects::POSITION_ACTUAL_VALUE, 0, 4) => format!("position {i} counts"),
            (0x607A, 0, 4) => format!("target position {i} counts"),
            (objects::VELOCITY_ACTUAL_VALUE, 0, 4) => format!("velocity {i} counts/s"),
            (objects::TARGET_VELOCITY, 0, 4) => format!("target velocity {i} counts/s"),
            (objects::TARGET_TORQUE, 0, 2) => format!("target torque {i} ‰"),
            (0x6077, 0, 2) => format!("torque {i} ‰"),
            (objects::DIGITAL_INPUTS, 0, 4) => {
                format!("digital inputs {}", digital_inputs(u as u32))
            }
            (objects::TOUCH_PROBE_FUNCTION, 0, 2) => {
                format!("probe function {}", TouchProbeFunction(u as u16))
            }
            (objects::TOUCH_PROBE_STATUS, 0, 2) => {
                format!("probe status {}", probe_status(TouchProbeStatus(u as u16)))
            }
            (
                objects::TOUCH_PROBE_1_POSITIVE_VALUE..=objects::TOUCH_PROBE_2_NEGATIVE_VALUE,
                0,
                4,
            ) => {
                format!("probe value {i} counts")
            }
            (0x1001, 0, 1) => format!("error register 0x{u:02X}"),
            (0x603F, 0, 2) => format!("error code 0x{u:04X}"),
            _ => format!("{}:{}={}", e.index, e.sub, hex(b).trim_start()),
        }
    }
}

/// Counters of a decoded stream: frames per kind and node, time span, bits.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Stats {
    /// Frames per (kind, node) (node 0 = none).
    pub frames: BTreeMap<(Kind, u8), u64>,
    /// All frames.
    pub total: u64,
    /// Lines that were not candump `-L` lines.
    pub bad_lines: u64,
    /// Error frames (live) or error-frame lines (logs).
    pub error_frames: u64,
    /// CAN FD frame lines (logs): read, not decoded (CANopen here is classic
    /// CAN).
    pub fd_frames: u64,
    /// Earliest and latest timestamp.
    pub span: Option<(Duration, Duration)>,
    /// Sum of worst-case bits on the wire (ISO 11898-1 stuffing).
    pub bits: u64,
}

impl Stats {
    /// Count one frame at `timestamp`.
    pub fn count(&mut self, d: &Decoded, frame: &Frame, timestamp: Duration) {
        *self
            .frames
            .entry((d.kind, d.node.map_or(0, NodeId::get)))
            .or_default() += 1;
        self.total += 1;
        self.bits += u64::from(frame.worst_case_bits());
        self.span = Some(match self.span {
            None => (timestamp, timestamp),
            Some((a, b)) => (a.min(timestamp), b.max(timestamp)),
        });
    }

    /// Frames of `kind` from/for `node` (0 = none).
    pub fn of(&self, kind: Kind, node: u8) -> u64 {
        self.frames.get(&(kind, node)).copied().unwrap_or(0)
    }

    /// The bus load over the time span at `bitrate_bps`, as a fraction
    /// (None when the span is empty).
    pub fn load(&self, bitrate_bps: u32) -> Option<f64> {
        let (a, b) = self.span?;
        let s = b.saturating_sub(a).as_secs_f64();
        (s > 0.0 && bitrate_bps > 0).then(|| self.bits as f64 / (s * f64::from(bitrate_bps)))
    }

    /// The summary text (several lines, each ending in a newline).
    /// The summary in `format`: [`Stats::summary`]'s text, or one JSON line
    /// `{"summary": {"frames", "bad_lines", "error_frames", "fd_frames",
    /// "span_s", "bits_worst_case", "bus_load_percent", "bitrate_bps",
    /// "per_kind": [{"kind", "node", "frames"}]}}`.
    pub fn summary_in(&self, format: OutputFormat, bitrate_bps: u32) -> String {
        match format {
            OutputFormat::Text => self.summary(bitrate_bps),
            OutputFormat::Jsonl => {
                let per_kind: Vec<serde_json::Value> = self
                    .frames
                    .iter()
                    .map(|((kind, node), n)| {
                        serde_json::json!({
                            "kind": kind.to_string(),
                            "node": (*node != 0).then_some(*node),
                            "frames": n,
                        })
                    })
                    .collect();
                let mut line = serde_json::json!({ "summary": {
                    "frames": self.total,
                    "bad_lines": self.bad_lines,
                    "error_frames": self.error_frames,
                    "fd_frames": self.fd_frames,
                    "span_s": self.span.map(|(a, b)| b.saturating_sub(a).as_secs_f64()),
                    "bits_worst_case": self.bits,
                    "bus_load_percent": self.load(bitrate_bps).map(|l| 100.0 * l),
                    "bitrate_bps": bitrate_bps,
                    "per_kind": per_kind,
                }})
                .to_string();
                line.push('\n');
                line
            }
        }
    }

    pub fn summary(&self, bitrate_bps: u32) -> String {
        let mut s = String::new();
        let span = self.span.map(|(a, b)| b.saturating_sub(a));
        let _ = writeln!(
            s,
            "summary: {} frames, {} bad lines, {} error frames, {} CAN FD frames, {}",
            self.total,
            self.bad_lines,
            self.error_frames,
            self.fd_frames,
            match (self.span, span) {
                (Some((a, b)), Some(d)) => format!(
                    "{:.3} s from {}.{:06} to {}.{:06}",
                    d.as_secs_f64(),
                    a.as_secs(),
                    a.subsec_micros(),
                    b.as_secs(),
                    b.subsec_micros()
                ),
                _ => "no time span".to_owned(),
            }
        );
        let _ = writeln!(
            s,
            "bus load: {} at {} kbit/s ({} worst-case bits, ISO 11898-1 stuffing)",
            self.load(bitrate_bps)
                .map_or("n/a".to_owned(), |l| format!("{:.1} %", 100.0 * l)),
            bitrate_bps / 1000,
            self.bits
        );
        let _ = writeln!(s, "{:<20} {:>5} {:>10}", "kind", "node", "frames");
        for ((kind, node), n) in &self.frames {
            let node = if *node == 0 {
                "-".to_owned()
            } else {
                node.to_string()
            };
            let _ = writeln!(s, "{:<20} {node:>5} {n:>10}", kind.to_string());
        }
        s
    }
}

/// The longest line kept, bytes: a candump `-L` line of a classic frame is
/// under 60 bytes, of a CAN FD frame under 200. Longer ones are skipped
/// (counted as bad) without being held in memory.
pub const MAX_LINE_BYTES: usize = 4096;

/// The most of a bad line echoed in its report, characters.
const ECHO_CHARS: usize = 120;

/// Reads the next line of `input` into `buf` (without the newline), keeping
/// at most [`MAX_LINE_BYTES`]; returns `None` at the end, else whether the
/// line was longer (and cut).
fn next_line(
    input: &mut impl std::io::BufRead,
    buf: &mut Vec<u8>,
) -> std::io::Result<Option<bool>> {
    buf.clear();
    let (mut any, mut long) = (false, false);
    loop {
        let chunk = input.fill_buf()?;
        if chunk.is_empty() {
            return Ok(any.then_some(long));
        }
        any = true;
        let (part, done) = match chunk.iter().position(|&b| b == b'\n') {
            Some(i) => (&chunk[..i], Some(i + 1)),
            None => (chunk, None),
        };
        let room = MAX_LINE_BYTES.saturating_sub(buf.len());
        long |= part.len() > room;
        buf.extend_from_slice(&part[..part.len().min(room)]);
        let used = done.unwrap_or(chunk.len());
        input.consume(used);
        if done.is_some() {
            return Ok(Some(long));
        }
    }
}

/// At most [`ECHO_CHARS`] of `text`, with an ellipsis when cut.
fn echo(text: &str) -> String {
    match text.char_indices().nth(ECHO_CHARS) {
        Some((at, _)) => format!("{:?}…", &text[..at]),
        None => format!("{text:?}"),
    }
}

/// A pcapng capture of log lines ([`protocol::pcapng`]): each line's frame
/// with its timestamp, on an interface named as the line's.
#[derive(Debug)]
pub struct PcapngSink<W: std::io::Write> {
    out: W,
    encoder: protocol::pcapng::Encoder,
    buf: Vec<u8>,
}

impl<W: std::io::Write> PcapngSink<W> {
    /// Starts the file (its section header).
    pub fn new(mut out: W) -> std::io::Result<Self> {
        let (encoder, header) = protocol::pcapng::Encoder::new();
        out.write_all(&header)?;
        Ok(PcapngSink {
            out,
            encoder,
            buf: Vec::with_capacity(128),
        })
    }

    /// Appends one line's frame.
    pub fn write(&mut self, line: &LogLine) -> std::io::Result<()> {
        self.buf.clear();
        self.encoder
            .frame(&mut self.buf, &line.interface, line.timestamp, &line.frame);
        self.out.write_all(&self.buf)
    }

    /// Flushes and gives the writer back.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Decode a whole candump `-L` log: the decoded lines go to `out`, one per
/// frame line, bad lines reported there with their number (and at most
/// 120 characters of them); returns the statistics. Never panics on any
/// text, and holds at most [`MAX_LINE_BYTES`] of a line.
pub fn decode_log(
    input: impl std::io::BufRead,
    out: &mut impl std::io::Write,
    decoder: &mut Decoder,
) -> std::io::Result<Stats> {
    decode_log_with(input, out, decoder, |_| Ok(()))
}

/// [`decode_log`], handing every frame line that is shown (after the
/// decoder's filter) to `shown` as well, e.g. a [`PcapngSink`].
pub fn decode_log_with(
    mut input: impl std::io::BufRead,
    out: &mut impl std::io::Write,
    decoder: &mut Decoder,
    mut shown: impl FnMut(&LogLine) -> std::io::Result<()>,
) -> std::io::Result<Stats> {
    let mut stats = Stats::default();
    let mut buf = Vec::with_capacity(256);
    let mut number = 0usize;
    while let Some(long) = next_line(&mut input, &mut buf)? {
        number += 1;
        let text = String::from_utf8_lossy(&buf);
        let text = text.trim();
        if long {
            stats.bad_lines += 1;
            let why = format!(
                "longer than {MAX_LINE_BYTES} bytes, skipped: {}",
                echo(text)
            );
            writeln!(out, "{}", decoder.problem(number, &why))?;
            continue;
        }
        if text.is_empty() {
            continue;
        }
        match LogLine::parse(text) {
            Ok(l) => {
                let d = decoder.decode(&l.frame);
                if decoder.shows(&l.frame) {
                    stats.count(&d, &l.frame, l.timestamp);
                    writeln!(out, "{}", decoder.line(l.timestamp, &l.frame, &d))?;
                    shown(&l)?;
                }
            }
            Err(protocol::candump::ParseError::ErrorFrame(class)) => {
                stats.error_frames += 1;
                let why = format!("CAN error frame (class 0x{class:08X}): {text}");
                writeln!(out, "{}", decoder.problem(number, &why))?;
            }
            Err(e @ protocol::candump::ParseError::CanFd { .. }) => {
                stats.fd_frames += 1;
                let why = format!("{e}, not decoded: {}", echo(text));
                writeln!(out, "{}", decoder.problem(number, &why))?;
            }
            Err(e) => {
                stats.bad_lines += 1;
                let why = format!("not a candump -L line ({e}): {}", echo(text));
                writeln!(out, "{}", decoder.problem(number, &why))?;
            }
        }
    }
    Ok(stats)
}

/// One output line: `(SECONDS.MICROS) ID#DATA  TEXT`.
pub fn format_line(timestamp: Duration, frame: &Frame, text: &str) -> String {
    format!(
        "({}.{:06}) {:<20} {text}",
        timestamp.as_secs(),
        timestamp.subsec_micros(),
        frame.to_string()
    )
}

/// A name for the objects the project uses (CiA 301, CiA 402).
fn object_name(index: Index) -> &'static str {
    match index.0 {
        0x1000 => "device type",
        0x1001 => "error register",
        0x1005 => "COB-ID SYNC",
        0x1006 => "cycle period",
        0x1008 => "device name",
        0x1009 => "hardware version",
        0x100A => "software version",
        0x1016 => "consumer heartbeat time",
        0x1017 => "producer heartbeat time",
        0x1018 => "identity",
        0x1400..=0x15FF => "RPDO communication",
        0x1600..=0x17FF => "RPDO mapping",
        0x1800..=0x19FF => "TPDO communication",
        0x1A00..=0x1BFF => "TPDO mapping",
        0x603F => "error code",
        0x6040 => "controlword",
        0x6041 => "statusword",
        0x6060 => "modes of operation",
        0x6061 => "modes of operation display",
        0x6064 => "position actual value",
        0x606C => "velocity actual value",
        0x6071 => "target torque",
        0x6072 => "max torque",
        0x6076 => "rated torque",
        0x6077 => "torque actual value",
        0x60B8 => "touch probe function",
        0x60B9 => "touch probe status",
        0x60BA => "touch probe 1 positive edge",
        0x60BB => "touch probe 1 negative edge",
        0x60BC => "touch probe 2 positive edge",
        0x60BD => "touch probe 2 negative edge",
        0x60E3 => "supported homing methods",
        0x60FD => "digital inputs",
        0x6502 => "supported drive modes",
        _ => "object",
    }
}

/// What an expedited value of a known object means, e.g. ` = operation
/// enabled` for a statusword; empty when nothing is known.
fn meaning(index: Index, sub: SubIndex, b: &[u8]) -> String {
    let u = le_u64(b);
    match (index.0, sub.0, b.len()) {
        (0x6041, 0, 2) => match Statusword(u as u16).power_state() {
            Some(p) => format!(" = {p}"),
            None => " = no state".to_owned(),
        },
        (0x6040, 0, 2) => format!(
            " = {}",
            Controlword(u as u16).command(Controlword::default())
        ),
        (0x6060 | 0x6061, 0, 1) => format!(" = {}", ModeOfOperation::from_i8(u as u8 as i8)),
        (0x1017, 0, 2) => format!(" = {u} ms"),
        (0x1006, 0, 4) => format!(" = {u} µs"),
        (0x1400..=0x15FF | 0x1800..=0x19FF, 1, 4) => format!(
            " = COB-ID 0x{:03X}{}",
            u & 0x7FF,
            if u & 0x8000_0000 != 0 {
                " disabled"
            } else {
                ""
            }
        ),
        (0x1400..=0x15FF | 0x1800..=0x19FF, 2, 1) => format!(" = transmission type {u}"),
        (0x1600..=0x17FF | 0x1A00..=0x1BFF, 0, 1) => format!(" = {u} entries"),
        (0x1600..=0x17FF | 0x1A00..=0x1BFF, 1..=64, 4) => {
            let e = MappingEntry::from_u32(u as u32);
            format!(
                " = {} {}:{} {} bits",
                object_name(e.index),
                e.index,
                e.sub,
                e.bits
            )
        }
        _ => String::new(),
    }
}

/// Expedited bytes with their little-endian value: `4 bytes 92 01 02 00 (0x00020192)`.
fn bytes_value(b: &[u8]) -> String {
    let mut s = format!(
        "{} byte{}{}",
        b.len(),
        if b.len() == 1 { "" } else { "s" },
        hex(b)
    );
    if !b.is_empty() && b.len() <= 4 {
        let width = 2 * b.len();
        let _ = write!(s, " (0x{:0width$X})", le_u64(b));
    }
    s
}

/// Segment bytes, with the text when printable.
fn segment_text(b: &[u8]) -> String {
    let mut s = format!("{} bytes{}", b.len(), hex(b));
    if !b.is_empty() && b.iter().all(|c| (0x20..0x7F).contains(c)) {
        let _ = write!(s, " {:?}", String::from_utf8_lossy(b));
    }
    s
}

fn abort_text(abort: protocol::sdo::SdoAbort) -> String {
    if abort.text().is_empty() {
        format!("0x{:08X} (not a CiA 301 code)", abort.code())
    } else {
        format!("0x{:08X} {}", abort.code(), abort.text())
    }
}

/// 0x60FD digital inputs, CiA 402-2 §6.12: bit 0 negative limit switch,
/// bit 1 positive limit switch, bit 2 home switch, bit 3 interlock.
fn digital_inputs(v: u32) -> String {
    flags(
        format!("0x{v:08X}"),
        &[
            (1 << 0, "negative limit"),
            (1 << 1, "positive limit"),
            (1 << 2, "home"),
            (1 << 3, "interlock"),
        ],
        u64::from(v),
    )
}

/// 0x60B9 touch probe status with its bits named ([`TouchProbeStatus`]):
/// per probe enabled, positive edge stored, negative edge stored, input.
fn probe_status(v: TouchProbeStatus) -> String {
    type S = TouchProbeStatus;
    flags(
        v.to_string(),
        &[
            (S::P1_ENABLED.into(), "P1 on"),
            (S::P1_POSITIVE_STORED.into(), "P1+ stored"),
            (S::P1_NEGATIVE_STORED.into(), "P1- stored"),
            (S::P1_INPUT_LEVEL.into(), "P1 input"),
            (S::P2_ENABLED.into(), "P2 on"),
            (S::P2_POSITIVE_STORED.into(), "P2+ stored"),
            (S::P2_NEGATIVE_STORED.into(), "P2- stored"),
            (S::P2_INPUT_LEVEL.into(), "P2 input"),
        ],
        u64::from(v.0),
    )
}

fn flags(mut head: String, names: &[(u64, &str)], v: u64) -> String {
    let set: Vec<&str> = names
        .iter()
        .filter(|(bit, _)| v & bit != 0)
        .map(|(_, n)| *n)
        .collect();
    if !set.is_empty() {
        let _ = write!(head, " [{}]", set.join(", "));
    }
    head
}

fn hex(b: &[u8]) -> String {
    let mut s = String::with_capacity(3 * b.len());
    for x in b {
        let _ = write!(s, " {x:02X}");
    }
    s
}

fn le_u64(b: &[u8]) -> u64 {
    b.iter()
        .take(8)
        .rev()
        .fold(0u64, |acc, x| (acc << 8) | u64::from(*x))
}

/// Sign-extended little-endian value of 1..=8 bytes.
fn le_i64(b: &[u8]) -> i64 {
    let n = b.len().min(8);
    if n == 0 {
        return 0;
    }
    let shift = 64 - 8 * n as u32;
    ((le_u64(b) << shift) as i64) >> shift
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::frame::CanId;

    fn frame(id: u16, data: &[u8]) -> Frame {
        Frame::new(CanId::Standard(id), data).unwrap()
    }

    fn text(d: &mut Decoder, id: u16, data: &[u8]) -> (Kind, String) {
        let r = d.decode(&frame(id, data));
        (r.kind, r.text)
    }

    #[test]
    fn jsonl_has_one_object_per_line() {
        let log = "(1.000000) can0 182#0100000002000000\nnot a line\n(1.500000) can0 080#\n";
        let mut out = Vec::new();
        let mut d = Decoder::new().with_format(OutputFormat::Jsonl);
        let stats = decode_log(log.as_bytes(), &mut out, &mut d).unwrap();
        let out = String::from_utf8(out).unwrap();
        let lines: Vec<serde_json::Value> = out
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}")))
            .collect();
        assert_eq!(lines.len(), 3, "{out}");
        assert_eq!(lines[0]["id"], 0x182);
        assert_eq!(lines[0]["kind"], "TPDO1");
        assert_eq!(lines[0]["node"], 2);
        assert_eq!(lines[0]["data"], "0100000002000000");
        assert_eq!(lines[0]["rtr"], false);
        assert!((lines[0]["t"].as_f64().unwrap() - 1.0).abs() < 1e-9);
        assert!(
            lines[0]["text"]
                .as_str()
                .unwrap()
                .contains("position 1 counts")
        );
        assert_eq!(lines[1]["line"], 2);
        assert!(
            lines[1]["error"]
                .as_str()
                .unwrap()
                .contains("not a candump -L line")
        );
        assert_eq!(lines[2]["kind"], "SYNC");
        assert!(lines[2]["node"].is_null());
        let summary: serde_json::Value =
            serde_json::from_str(stats.summary_in(OutputFormat::Jsonl, 1_000_000).trim()).unwrap();
        assert_eq!(summary["summary"]["frames"], 2);
        assert_eq!(summary["summary"]["bad_lines"], 1);
        assert_eq!(summary["summary"]["per_kind"][0]["kind"], "SYNC");
        assert!((summary["summary"]["span_s"].as_f64().unwrap() - 0.5).abs() < 1e-9);
    }

    #[test]
    fn filters_pick_frames_by_node_and_id() {
        let f = |id: u16, data: &[u8]| Frame::new(CanId::standard(id).unwrap(), data).unwrap();
        let by_node = FrameFilter {
            nodes: vec![2],
            ids: vec![],
        };
        for (id, data, shown) in [
            (0x182u16, &[0u8; 8][..], true),
            (0x282, &[0; 8], true),
            (0x202, &[0; 6], true),
            (0x582, &[0x43, 0, 0x10, 0, 0, 0, 0, 0], true),
            (0x602, &[0x40, 0, 0x10, 0, 0, 0, 0, 0], true),
            (0x702, &[5], true),
            (0x082, &[0; 8], true),
            (0x183, &[0; 8], false),
            (0x080, &[], false),
            (0x000, &[0x01, 0x00], true),
            (0x000, &[0x01, 0x02], true),
            (0x000, &[0x01, 0x03], false),
            (0x000, &[], false),
        ] {
            assert_eq!(by_node.matches(&f(id, data)), shown, "{id:#05x} {data:?}");
        }
        let ids = FrameFilter::parse_ids("0x181-0x184,0x80").unwrap();
        assert_eq!(ids, [(0x181, 0x184), (0x80, 0x80)]);
        let by_id = FrameFilter { nodes: vec![], ids };
        assert!(by_id.matches(&f(0x183, &[0; 8])) && by_id.matches(&f(0x080, &[])));
        assert!(!by_id.matches(&f(0x283, &[0; 8])));
        let both = FrameFilter {
            nodes: vec![3],
            ids: vec![(0x180, 0x1FF)],
        };
        assert!(both.matches(&f(0x183, &[0; 8])) && !both.matches(&f(0x182, &[0; 8])));
        assert!(FrameFilter::default().matches(&f(0x080, &[])));
        for bad in ["0x800", "0x184-0x181", "x", ""] {
            assert!(FrameFilter::parse_ids(bad).is_err(), "{bad}");
        }
        assert_eq!(FrameFilter::parse_ids("385").unwrap(), [(385, 385)]);
        // decode_log shows and counts only the frames that pass
        let log = "(1.000000) can0 182#0000000000000000\n(1.001000) can0 183#0000000000000000\n(1.002000) can0 080#\n";
        let mut out = Vec::new();
        let mut d = Decoder::new().with_filter(by_node);
        let stats = decode_log(log.as_bytes(), &mut out, &mut d).unwrap();
        let out = String::from_utf8(out).unwrap();
        assert_eq!(stats.total, 1, "{out}");
        assert!(
            out.contains("182#") && !out.contains("183#") && !out.contains("080#"),
            "{out}"
        );
    }

    #[test]
    fn nmt_sync_emcy_heartbeat() {
        let mut d = Decoder::new();
        // NMT: command specifier 0x01 (start), node 0x00 (all).
        assert_eq!(
            text(&mut d, 0x000, &[0x01, 0x00]),
            (Kind::Nmt, "NMT start all nodes".into())
        );
        // NMT: 0x82 reset communication, node 3.
        assert_eq!(
            text(&mut d, 0x000, &[0x82, 0x03]).1,
            "NMT reset communication node 3"
        );
        assert_eq!(text(&mut d, 0x080, &[]), (Kind::Sync, "SYNC".into()));
        assert_eq!(text(&mut d, 0x080, &[0x07]).1, "SYNC counter 7");
        // EMCY node 2: code 0x8611 (LE 11 86), register 0x21, no manufacturer bytes.
        let (k, t) = text(&mut d, 0x082, &[0x11, 0x86, 0x21, 0, 0, 0, 0, 0]);
        assert_eq!(k, Kind::Emcy);
        assert!(t.starts_with("EMCY node 2: 0x8611 ("), "{t}");
        assert!(t.contains("register 0x21"), "{t}");
        // Boot-up: state byte 0x00; heartbeat 0x05 operational, 0x7F pre-operational.
        assert_eq!(
            text(&mut d, 0x704, &[0x00]),
            (Kind::BootUp, "boot-up node 4".into())
        );
        assert_eq!(
            text(&mut d, 0x701, &[0x05]),
            (Kind::Heartbeat, "heartbeat node 1: operational".into())
        );
        assert_eq!(
            text(&mut d, 0x701, &[0x7F]).1,
            "heartbeat node 1: pre-operational"
        );
    }

    #[test]
    fn sdo_requests_responses_and_aborts() {
        let mut d = Decoder::new();
        // 0x40 = initiate upload, index 0x1018 (LE 18 10), sub 0x01.
        assert_eq!(
            text(&mut d, 0x601, &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]),
            (
                Kind::SdoRequest,
                "SDO client->server node 1: read identity 0x1018:0x01".into()
            )
        );
        // 0x43 = upload response, expedited, size indicated, 4 bytes: 0x00020192.
        assert_eq!(
            text(
                &mut d,
                0x581,
                &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]
            )
            .1,
            "SDO server->client node 1: read device type 0x1000:0x00 = expedited 4 bytes 92 01 02 00 (0x00020192)"
        );
        // 0x2B = download, expedited, 2 bytes: 0x1017 := 100 (0x0064).
        assert_eq!(
            text(&mut d, 0x602, &[0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0, 0]).1,
            "SDO client->server node 2: write producer heartbeat time 0x1017:0x00 expedited 2 bytes 64 00 (0x0064) = 100 ms"
        );
        // 0x60 = download response.
        assert_eq!(
            text(&mut d, 0x582, &[0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0]).1,
            "SDO server->client node 2: write producer heartbeat time 0x1017:0x00 confirmed"
        );
        // Statusword values are named.
        assert!(
            text(&mut d, 0x581, &[0x4B, 0x41, 0x60, 0x00, 0x37, 0x12, 0, 0])
                .1
                .ends_with("(0x1237) = operation enabled")
        );
        // 0x80 = abort, 0x06020000 (LE 00 00 02 06): object does not exist.
        let (k, t) = text(
            &mut d,
            0x583,
            &[0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06],
        );
        assert_eq!(k, Kind::SdoResponse);
        assert_eq!(
            t,
            "SDO server->client node 3: abort 0x2000:0x00: 0x06020000 Object does not exist in the object dictionary"
        );
        // 0x41 = upload response, segmented, size 42.
        assert!(
            text(&mut d, 0x581, &[0x41, 0x08, 0x10, 0x00, 42, 0, 0, 0])
                .1
                .ends_with("segmented, 42 bytes follow")
        );
        // 0x60 from the client = upload segment request toggle 0; 0x10 toggle 1.
        assert!(
            text(&mut d, 0x601, &[0x70, 0, 0, 0, 0, 0, 0, 0])
                .1
                .ends_with("toggle 1")
        );
        // 0x00 = upload segment response, toggle 0, 7 bytes "Moving ".
        assert_eq!(
            text(
                &mut d,
                0x581,
                &[0x00, b'M', b'o', b'v', b'i', b'n', b'g', b' ']
            )
            .1,
            "SDO server->client node 1: upload segment toggle 0: 7 bytes 4D 6F 76 69 6E 67 20 \"Moving \""
        );
        // 0x1B = segment toggle 1, 5 unused bytes (n = 5), last: 2 bytes.
        assert_eq!(
            text(&mut d, 0x581, &[0x1B, b'o', b'k', 0, 0, 0, 0, 0]).1,
            "SDO server->client node 1: upload segment toggle 1 last: 2 bytes 6F 6B \"ok\""
        );
        // Block transfer (0xC0) is named, not misread.
        assert!(
            text(&mut d, 0x601, &[0xC0, 0, 0, 0, 0, 0, 0, 0])
                .1
                .contains("not understood")
        );
        // An SDO that is not 8 bytes is invalid, not a panic.
        assert_eq!(text(&mut d, 0x601, &[0x40]).0, Kind::Invalid);
    }

    #[test]
    fn default_pdos_are_decoded_field_by_field() {
        let mut d = Decoder::new();
        // TPDO1 node 1: position 0x00001000 = 4096, velocity 0xFFFFFFFE = -2.
        assert_eq!(
            text(&mut d, 0x181, &[0x00, 0x10, 0, 0, 0xFE, 0xFF, 0xFF, 0xFF]),
            (
                Kind::Tpdo(1),
                "TPDO1 node 1: position 4096 counts, velocity -2 counts/s".into()
            )
        );
        // TPDO2 node 2: statusword 0x0627, digital inputs 0x00000004, probe status 0x0003.
        assert_eq!(
            text(&mut d, 0x282, &[0x27, 0x06, 0x04, 0, 0, 0, 0x03, 0x00]).1,
            "TPDO2 node 2: statusword 0x0627 (operation enabled), digital inputs 0x00000004 [home], probe status 0x0003 [P1 on, P1+ stored]"
        );
        // RPDO1 node 3: controlword 0x000F, target torque -150 ‰ (0xFF6A), probe function 0x0011.
        assert_eq!(
            text(&mut d, 0x203, &[0x0F, 0x00, 0x6A, 0xFF, 0x11, 0x00]),
            (
                Kind::Rpdo(1),
                "RPDO1 node 3: controlword 0x000F (enable operation), target torque -150 ‰, probe function 0x0011".into()
            )
        );
        // Fault reset needs the rising edge of bit 7.
        assert!(
            text(&mut d, 0x203, &[0x80, 0, 0, 0, 0, 0])
                .1
                .contains("(fault reset)")
        );
        // Before the gateway remaps it, RPDO1 has the drive's default layout.
        assert_eq!(
            text(&mut d, 0x204, &[0x06, 0x00, 0x00, 0x00]).1,
            "RPDO1 node 4: controlword 0x0006 (shutdown), target torque 0 ‰"
        );
        // A length that does not fit the mapping is shown raw.
        assert_eq!(
            text(&mut d, 0x181, &[1, 2, 3]).1,
            "TPDO1 node 1: 01 02 03 (3 bytes, the mapping has 8)"
        );
        // A PDO without a known layout is shown raw.
        assert_eq!(text(&mut d, 0x481, &[0xAA]).1, "TPDO4 node 1: AA");
    }

    #[test]
    fn confirmed_mapping_writes_change_the_layout() {
        let mut d = Decoder::new();
        let write = |d: &mut Decoder, sub: u8, cs: u8, v: [u8; 4]| {
            d.decode(&frame(
                0x601,
                &[cs, 0x00, 0x1A, sub, v[0], v[1], v[2], v[3]],
            ));
            d.decode(&frame(0x581, &[0x60, 0x00, 0x1A, sub, 0, 0, 0, 0]));
        };
        // 0x1A00:0 := 0 (disable), :1 := 0x60770010 (torque actual, 16 bits), :0 := 1.
        write(&mut d, 0, 0x2F, [0, 0, 0, 0]);
        write(&mut d, 1, 0x23, [0x10, 0x00, 0x77, 0x60]);
        write(&mut d, 0, 0x2F, [1, 0, 0, 0]);
        assert_eq!(
            text(&mut d, 0x181, &[0xE8, 0x03]).1,
            "TPDO1 node 1: torque 1000 ‰"
        );
        // Other nodes keep the default.
        assert!(text(&mut d, 0x182, &[0; 8]).1.contains("position 0 counts"));
        // The mapping entry's meaning is shown.
        let (_, t) = text(
            &mut d,
            0x601,
            &[0x23, 0x00, 0x1A, 0x01, 0x20, 0x00, 0x64, 0x60],
        );
        assert!(
            t.ends_with("(0x60640020) = position actual value 0x6064:0x00 32 bits"),
            "{t}"
        );
        d.decode(&frame(0x581, &[0x60, 0x00, 0x1A, 0x01, 0, 0, 0, 0]));
        // A boot-up restores the defaults (CiA 301 reset communication).
        d.decode(&frame(0x701, &[0x00]));
        assert!(text(&mut d, 0x181, &[0; 8]).1.contains("position 0 counts"));
        // An unconfirmed (aborted) write does not change anything.
        d.decode(&frame(0x602, &[0x2F, 0x00, 0x1A, 0x00, 0, 0, 0, 0]));
        d.decode(&frame(
            0x582,
            &[0x80, 0x00, 0x1A, 0x00, 0x22, 0x00, 0x00, 0x08],
        ));
        assert!(text(&mut d, 0x182, &[0; 8]).1.contains("position 0 counts"));
    }

    /// Seen in a candump capture over vcan under software emulation: the
    /// request for 0x1A00:0 is printed before the response to 0x1A00:2.
    /// Each response is paired with the request of its multiplexer.
    #[test]
    fn a_response_printed_after_the_next_request_still_confirms_its_own_write() {
        let mut d = Decoder::new();
        let req = |sub: u8, cs: u8, v: [u8; 4]| {
            frame(0x603, &[cs, 0x00, 0x1A, sub, v[0], v[1], v[2], v[3]])
        };
        let resp = |sub: u8| frame(0x583, &[0x60, 0x00, 0x1A, sub, 0, 0, 0, 0]);
        d.decode(&req(0, 0x2F, [0, 0, 0, 0]));
        d.decode(&resp(0));
        d.decode(&req(1, 0x23, [0x10, 0x00, 0x77, 0x60]));
        d.decode(&resp(1));
        d.decode(&req(2, 0x23, [0x10, 0x00, 0x41, 0x60]));
        d.decode(&req(0, 0x2F, [2, 0, 0, 0]));
        d.decode(&resp(2));
        d.decode(&resp(0));
        assert_eq!(
            text(&mut d, 0x183, &[0xE8, 0x03, 0x37, 0x12]).1,
            "TPDO1 node 3: torque 1000 ‰, statusword 0x1237 (operation enabled)"
        );
    }

    /// Seen in a candump capture over vcan under software emulation (two
    /// virtual CPUs): the response to 0x1A00:2 is printed before its request,
    /// whose timestamp is 5 ms earlier. The confirmation waits for the node's
    /// next download request; any other request drops it.
    #[test]
    fn a_response_printed_before_its_request_still_confirms_it() {
        let mut d = Decoder::new();
        let req = |sub: u8, cs: u8, v: [u8; 4]| {
            frame(0x601, &[cs, 0x00, 0x1A, sub, v[0], v[1], v[2], v[3]])
        };
        let resp = |sub: u8| frame(0x581, &[0x60, 0x00, 0x1A, sub, 0, 0, 0, 0]);
        d.decode(&req(0, 0x2F, [0, 0, 0, 0]));
        d.decode(&resp(0));
        d.decode(&req(1, 0x23, [0x20, 0x00, 0x64, 0x60]));
        d.decode(&resp(1));
        d.decode(&resp(2));
        d.decode(&req(2, 0x23, [0x20, 0x00, 0x6C, 0x60]));
        d.decode(&req(0, 0x2F, [2, 0, 0, 0]));
        d.decode(&resp(0));
        let t = text(&mut d, 0x181, &[1, 0, 0, 0, 2, 0, 0, 0]).1;
        assert!(!t.contains("the mapping has"), "{t}");
        assert!(t.contains("velocity"), "{t}");
        // A stray confirmation is not claimed by a request for another
        // multiplexer, nor kept for a later one.
        d.decode(&req(0, 0x2F, [0, 0, 0, 0]));
        d.decode(&resp(0));
        d.decode(&resp(1));
        d.decode(&req(2, 0x23, [0x10, 0x00, 0x77, 0x60]));
        d.decode(&req(1, 0x23, [0x10, 0x00, 0x77, 0x60]));
        d.decode(&req(0, 0x2F, [1, 0, 0, 0]));
        d.decode(&resp(0));
        let t = text(&mut d, 0x181, &[0xE8, 0x03]).1;
        assert!(t.contains("the mapping has 0"), "{t}");
    }

    /// `decode --pcapng`: the frames shown, with the log's timestamps and
    /// interface names; error-frame and FD lines are not written.
    #[test]
    fn the_frames_shown_go_to_the_pcapng_capture() {
        let log = "(1.000001) can0 181#0102\n(1.500000) can1 701#05\n\
                   (2.000000) can0 20000004#0004000000000000\n(2.500000) can0 123##1AA\n\
                   (3.000002) can0 182#03 R\n";
        let mut d = Decoder::new().with_filter(FrameFilter {
            ids: vec![(0x181, 0x181), (0x701, 0x701)],
            ..FrameFilter::default()
        });
        let mut sink = PcapngSink::new(Vec::new()).unwrap();
        let mut out = Vec::new();
        let stats = decode_log_with(log.as_bytes(), &mut out, &mut d, |l| sink.write(l)).unwrap();
        assert_eq!((stats.error_frames, stats.fd_frames), (1, 1));
        let p = protocol::pcapng::read_packets(&sink.finish().unwrap()).unwrap();
        let got: Vec<_> = p
            .iter()
            .map(|p| {
                (
                    p.interface.as_str(),
                    p.timestamp,
                    p.frame.map(|f| f.id().raw()),
                )
            })
            .collect();
        assert_eq!(
            got,
            [
                ("can0", Duration::from_micros(1_000_001), Some(0x181)),
                ("can1", Duration::from_micros(1_500_000), Some(0x701)),
            ]
        );
    }

    #[test]
    fn unknown_frames_are_raw() {
        let mut d = Decoder::new();
        let f = Frame::new(CanId::Extended(0x1234_5678), &[1, 2]).unwrap();
        let r = d.decode(&f);
        assert_eq!(r.kind, Kind::Unknown);
        assert_eq!(r.text, "unknown 12345678#0102");
        assert_eq!(text(&mut d, 0x7E5, &[0x11]).0, Kind::Unknown);
        let rtr = Frame::remote(CanId::Standard(0x701), 1).unwrap();
        assert_eq!(d.decode(&rtr).kind, Kind::Unknown);
    }

    #[test]
    fn logs_count_bad_lines_and_summarise() {
        let log = "(1700000000.000000) vcan0 080#\n\
                   garbage here\n\
                   \n\
                   (1700000000.001000) vcan0 181#0010000000000000\n\
                   (1700000000.002000) vcan0 20000004#0000000000000000\n\
                   (1700000001.000000) vcan0 701#05\n\
                   (17000000xx) vcan0 701#05\n";
        let mut out = Vec::new();
        let stats = decode_log(log.as_bytes(), &mut out, &mut Decoder::new()).unwrap();
        let out = String::from_utf8(out).unwrap();
        assert_eq!(stats.total, 3);
        assert_eq!(stats.bad_lines, 2);
        assert_eq!(stats.error_frames, 1);
        assert!(out.contains("line 2: not a candump -L line"), "{out}");
        assert!(out.contains("line 7: not a candump -L line"), "{out}");
        assert!(out.contains("line 5: CAN error frame"), "{out}");
        assert_eq!(stats.of(Kind::Sync, 0), 1);
        assert_eq!(stats.of(Kind::Tpdo(1), 1), 1);
        assert_eq!(stats.of(Kind::Heartbeat, 1), 1);
        // 55 + 135 + 65 worst-case bits in 1 s at 1 Mbit/s.
        assert_eq!(stats.bits, 55 + 135 + 65);
        let load = stats.load(1_000_000).unwrap();
        assert!((load - 255e-6).abs() < 1e-9, "{load}");
        let s = stats.summary(1_000_000);
        assert!(s.contains("3 frames, 2 bad lines"), "{s}");
        assert!(s.contains("1.000 s"), "{s}");
    }

    #[test]
    fn an_eds_names_the_nodes_objects_manufacturer_ones_included() {
        let eds = protocol::eds::parse(
            "[2050]\nParameterName=Brake release delay\nDataType=0x0006\nAccessType=rw\n\
             [1008]\nParameterName=Manufacturer device name\nDataType=0x0009\nAccessType=const\n",
        )
        .unwrap();
        let n2 = NodeId::new(2).unwrap();
        let mut d = Decoder::new().with_eds(n2, eds);
        let req = |node: u8, index: u16| {
            let b = index.to_le_bytes();
            Frame::new(
                protocol::CanId::Standard(0x600 + u16::from(node)),
                &[0x40, b[0], b[1], 0, 0, 0, 0, 0],
            )
            .unwrap()
        };
        let t = d.decode(&req(2, 0x2050)).text;
        assert!(t.contains("read \"Brake release delay\" 0x2050:"), "{t}");
        let t = d.decode(&req(2, 0x1008)).text;
        assert!(t.contains("\"Manufacturer device name\""), "{t}");
        // another node, or an object the file lacks: the built-in names
        let t = d.decode(&req(3, 0x2050)).text;
        assert!(t.contains("read object 0x2050:"), "{t}");
        let t = d.decode(&req(2, 0x1017)).text;
        assert!(t.contains("read producer heartbeat time"), "{t}");
    }

    #[test]
    fn a_log_written_by_python_can_has_no_bad_line() {
        // python-can 4.6.1's CanutilsLogWriter: direction suffixes, a remote
        // frame, an extended frame, an error frame, a CAN FD frame
        let log = "(1.500000) vcan0 181#0001020304050607 R\n\
                   (1.600000) vcan0 601#4000100000000000 T\n\
                   (1.700000) vcan0 701#R R\n\
                   (1.800000) vcan0 12345678#01 R\n\
                   (1.900000) vcan0 20000080#0000000000000000\n\
                   (2.000000) vcan0 181##1000102030405060708090A0B R\n";
        let mut out = Vec::new();
        let stats = decode_log(log.as_bytes(), &mut out, &mut Decoder::new()).unwrap();
        let out = String::from_utf8(out).unwrap();
        assert_eq!(stats.bad_lines, 0, "{out}");
        assert_eq!(
            (stats.total, stats.error_frames, stats.fd_frames),
            (4, 1, 1),
            "{out}"
        );
        assert!(
            out.contains("line 6: CAN FD frame 181 of 12 bytes (classic CAN only), not decoded"),
            "{out}"
        );
        assert!(stats.summary(1_000_000).contains("1 CAN FD frames"));
    }

    #[test]
    fn long_lines_are_skipped_and_bad_ones_echoed_short() {
        let long = "x".repeat(3 * MAX_LINE_BYTES);
        let bad = "y".repeat(500);
        let log = format!("{long}\n{bad}\n(1700000000.000000) vcan0 080#\n{long}");
        let mut out = Vec::new();
        // A reader that hands out 7 bytes at a time: lines cross chunks.
        let reader = std::io::BufReader::with_capacity(7, log.as_bytes());
        let stats = decode_log(reader, &mut out, &mut Decoder::new()).unwrap();
        let out = String::from_utf8(out).unwrap();
        assert_eq!((stats.total, stats.bad_lines), (1, 3), "{out}");
        assert!(
            out.contains("line 1: longer than 4096 bytes, skipped"),
            "{out}"
        );
        assert!(out.contains("line 4: longer than 4096 bytes"), "{out}");
        assert!(out.contains("line 2: not a candump -L line"), "{out}");
        assert!(out.lines().all(|l| l.chars().count() < 300), "{out}");
        // A decoded frame.
        assert!(out.contains("080#"), "{out}");
    }

    /// Nothing read off the bus or from a file panics: random frames (every
    /// identifier kind, length and payload) and random text lines.
    #[test]
    fn random_frames_and_lines_never_panic() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let mut d = Decoder::new();
        let mut stats = Stats::default();
        for _ in 0..30_000 {
            let len = rng.random_range(0..=8usize);
            let mut data = [0u8; 8];
            rng.fill(&mut data[..]);
            // Bias towards the assigned identifiers and the SDO/mapping bytes.
            let id = match rng.random_range(0..4) {
                0 => CanId::Extended(rng.random_range(0..=CanId::MAX_EXTENDED)),
                1 => CanId::Standard(rng.random_range(0..=CanId::MAX_STANDARD)),
                _ => CanId::Standard(
                    [
                        0x000, 0x080, 0x081, 0x181, 0x201, 0x281, 0x301, 0x581, 0x601, 0x701,
                    ][rng.random_range(0..10)]
                        + rng.random_range(0..4),
                ),
            };
            if rng.random_range(0..3) == 0 {
                data[1] = 0x1A;
            }
            let f = if rng.random_range(0..20) == 0 {
                Frame::remote(id, len as u8).unwrap()
            } else {
                Frame::new(id, &data[..len]).unwrap()
            };
            let r = d.decode(&f);
            assert!(!r.text.is_empty());
            stats.count(
                &r,
                &f,
                Duration::from_micros(rng.random_range(0..10_000_000)),
            );
        }
        assert_eq!(stats.total, 30_000);
        let _ = stats.summary(0);
        let alphabet = b"()0123456789.#R vcan:xFFfz\t\xff";
        let mut text = Vec::new();
        for _ in 0..20_000 {
            for _ in 0..rng.random_range(0..40) {
                text.push(alphabet[rng.random_range(0..alphabet.len())]);
            }
            text.push(b'\n');
        }
        let mut out = Vec::new();
        let stats = decode_log(&text[..], &mut out, &mut Decoder::new()).unwrap();
        assert!(stats.bad_lines > 0);
    }

    #[test]
    fn sign_extension() {
        assert_eq!(le_i64(&[0xFF]), -1);
        assert_eq!(le_i64(&[0x00, 0x80]), -32768);
        assert_eq!(le_i64(&[0xFF, 0x7F]), 32767);
        assert_eq!(le_u64(&[0x92, 0x01, 0x02, 0x00]), 0x0002_0192);
        assert_eq!(le_i64(&[]), 0);
    }
}
