//! The gateway's inspection tools: `decode` (a candump `-L` log,
//! CANopen-decoded), `monitor` (the same, live, transmitting nothing),
//! `scan` (find nodes and read their identity), `sdo read|write`, `nmt`,
//! and `config --print-default|--check`.
//!
//! What it is for: a machine builder's first look at a bus — which nodes are
//! there, what they say, what a log holds — with the project's own CiA 301 /
//! CiA 402 decoder ([`decode`]) and SDO client ([`link`]).
//!
//! Guarantees: `decode` and `monitor` never transmit and never panic on any
//! input (bad lines are counted and reported with their number); `scan` only
//! reads (SDO uploads of 0x1000, 0x1018:1..=4, 0x1008, and the SDO abort
//! 0x05040000 that CiA 301 has a client send when a server does not answer)
//! and listens for heartbeats — it changes no state and enables nothing;
//! commands that can change a node's state (`sdo write`, `nmt`) refuse to
//! run on a bus that is not known to be virtual (`vcan*`, `mem`, socketcand
//! on a loopback address — the hub) unless `--yes` is given: on a real
//! machine an NMT start or an SDO write can move an axis.
//!
//! What it does not do: block SDO transfers, LSS, node guarding, or any
//! configuration of the nodes beyond the single write asked for. A
//! socketcand daemon on localhost in front of a real interface counts as
//! virtual here — name the real interface instead to get the `--yes` check.

pub mod dcf;
pub mod decode;
pub mod eds;
pub mod link;
mod remote;

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use bus::{Bus, BusEvent, BusSpec};
use clap::{Args, Subcommand, ValueEnum};

use decode::{Decoder, Stats};

/// The tool subcommands, flattened into `gateway`'s command line.
#[derive(Debug, Subcommand)]
pub enum ToolCommand {
    /// Decode a candump -L log (`-` for standard input): one CANopen line per frame, then a summary.
    ///
    /// Example: gateway decode out/demo/bus.candump | less
    Decode(DecodeArgs),
    /// Live CANopen-decoded view of a bus; transmits nothing.
    ///
    /// Example: gateway monitor --bus vcan0 --duration 10s
    Monitor(MonitorArgs),
    /// Find nodes: listen for heartbeats and read 0x1000, 0x1018:1..4, 0x1008 by SDO (read only).
    ///
    /// Example: gateway scan --bus socketcand://127.0.0.1:29536/can0 --nodes 1-8
    Scan(ScanArgs),
    /// Read or write one object by SDO.
    ///
    /// Example: gateway sdo --bus vcan0 read 1 0x1018:1
    Sdo(SdoArgs),
    /// What an EDS or DCF (CiA 306-1) describes: every object, named and typed.
    ///
    /// Example: gateway eds show drive.eds --format json
    Eds(eds::EdsArgs),
    /// Device configuration files (CiA 306-1): what bring-up configured at a
    /// node, as its EDS with ParameterValue lines.
    ///
    /// Example: gateway dcf export --node 2 --eds drive.eds node2.dcf
    Dcf(dcf::DcfArgs),
    /// Send an NMT command to a node or to all nodes.
    ///
    /// Example: gateway nmt --bus vcan0 reset-comm all
    Nmt(NmtArgs),
    /// Print the built-in configuration, or check a configuration file.
    ///
    /// Example: gateway config --print-default > my.toml; gateway config --check my.toml
    Config(ConfigArgs),
}

/// `gateway decode`.
#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// The candump -L log; `-` reads standard input.
    pub file: PathBuf,
    /// Name a node's objects from its EDS or DCF: NODE=FILE (repeatable).
    #[arg(long, value_parser = parse_eds_arg)]
    pub eds: Vec<(u8, PathBuf)>,
    /// A gateway configuration: its `[[drives]] eds` name those nodes'
    /// objects (an --eds for the same node wins).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Bit rate for the bus load estimate, bit/s.
    #[arg(long, default_value_t = 1_000_000)]
    pub bitrate: u32,
    /// Also write the frames shown (after `--node`/`--id`) to a pcapng file
    /// for Wireshark or tshark (LINKTYPE_CAN_SOCKETCAN, one interface per
    /// candump interface name, the log's timestamps). Classic frames only:
    /// error-frame and CAN FD lines are counted in the summary, not written.
    #[arg(long, value_name = "OUT")]
    pub pcapng: Option<PathBuf>,
    #[command(flatten)]
    pub filter: FilterArgs,
}

/// `--node`, `--id` and `--format` of `decode` and `monitor`: which frames
/// are shown and counted (the decoder still reads every frame), and how.
#[derive(Debug, Args, Clone, Default)]
pub struct FilterArgs {
    /// `text` (the default) or `jsonl`: one JSON object per line (README,
    /// "Inspecting the bus").
    #[arg(long, value_enum, default_value = "text")]
    pub format: decode::OutputFormat,
    /// Only frames of these nodes (CAN-ID of the pre-defined connection set,
    /// or an NMT command to them or to all): `2`, `1-4`, `1,3`.
    #[arg(long = "node", value_parser = parse_nodes)]
    pub nodes: Option<NodeSet>,
    /// Only these CAN-IDs: `0x181-0x184`, `0x80,0x701`, decimal too.
    #[arg(long = "id", value_parser = parse_id_ranges)]
    pub ids: Option<IdRanges>,
}

/// CAN-ID ranges of `--id`, inclusive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IdRanges(pub Vec<(u16, u16)>);

fn parse_id_ranges(text: &str) -> Result<IdRanges, String> {
    decode::FrameFilter::parse_ids(text).map(IdRanges)
}

impl FilterArgs {
    fn filter(&self) -> decode::FrameFilter {
        decode::FrameFilter {
            nodes: self.nodes.as_ref().map(|s| s.0.clone()).unwrap_or_default(),
            ids: self.ids.as_ref().map(|r| r.0.clone()).unwrap_or_default(),
        }
    }
}

/// `gateway monitor`.
#[derive(Debug, Args)]
pub struct MonitorArgs {
    /// The bus: vcan0, can0, socketcan:NAME, socketcand://HOST:PORT/CHANNEL, mem.
    /// `-i` for short; the environment's `GATEWAY_BUS` when absent.
    #[arg(short = 'i', long, env = "GATEWAY_BUS")]
    pub bus: String,
    /// Stop after this many frames.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this long (e.g. 10s, 500ms, 2m; a bare number is seconds).
    #[arg(long, value_parser = parse_duration)]
    pub duration: Option<Duration>,
    /// Bit rate for the bus load estimate, bit/s.
    #[arg(long, default_value_t = 1_000_000)]
    pub bitrate: u32,
    /// Name a node's objects from its EDS or DCF: NODE=FILE (repeatable).
    #[arg(long, value_parser = parse_eds_arg)]
    pub eds: Vec<(u8, PathBuf)>,
    /// A gateway configuration: its `[[drives]] eds` name those nodes'
    /// objects (an --eds for the same node wins).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub filter: FilterArgs,
}

/// `NODE=FILE` of `--eds`.
fn parse_eds_arg(text: &str) -> Result<(u8, PathBuf), String> {
    let (n, f) = text
        .split_once('=')
        .ok_or_else(|| format!("{text:?}: expected NODE=FILE"))?;
    Ok((parse_node(n)?, PathBuf::from(f)))
}

/// A decoder naming the objects of the nodes `eds` gives files for, and of
/// those whose `[[drives]] eds` the configuration `config` gives.
fn decoder_with(
    eds: &[(u8, PathBuf)],
    config: Option<&std::path::Path>,
) -> anyhow::Result<Decoder> {
    let mut d = Decoder::new();
    for (node, dictionary) in configured_eds(config)? {
        if !eds.iter().any(|(n, _)| *n == node.get()) {
            d = d.with_eds(node, dictionary);
        }
    }
    for (node, file) in eds {
        let n = protocol::NodeId::new(*node).map_err(|e| anyhow::anyhow!("--eds: {e}"))?;
        d = d.with_eds(n, eds::load(file)?);
    }
    Ok(d)
}

/// The EDS of every `[[drives]]` entry of `config` that has one (read when
/// the configuration loads, crate::dictionary).
pub fn configured_eds(
    config: Option<&std::path::Path>,
) -> anyhow::Result<Vec<(protocol::NodeId, protocol::eds::Eds)>> {
    let Some(file) = config else {
        return Ok(Vec::new());
    };
    let cfg = crate::config::Config::load(Some(file))?;
    Ok(cfg
        .drives
        .iter()
        .filter_map(|d| d.dictionary.as_ref().map(|e| (d.node, (**e).clone())))
        .collect())
}

/// `gateway scan`.
#[derive(Debug, Args)]
pub struct ScanArgs {
    /// The bus.
    /// `-i` for short; the environment's `GATEWAY_BUS` when absent.
    #[arg(short = 'i', long, env = "GATEWAY_BUS")]
    pub bus: String,
    /// Node-IDs to ask: ranges and lists, e.g. 1-127, 1-4,10.
    #[arg(long, default_value = "1-127", value_parser = parse_nodes)]
    pub nodes: NodeSet,
    /// SDO response timeout.
    #[arg(long, default_value = "100ms", value_parser = parse_duration)]
    pub timeout: Duration,
    /// How long to listen for heartbeats before asking.
    #[arg(long, default_value = "300ms", value_parser = parse_duration)]
    pub listen: Duration,
    /// `text` (a table) or `jsonl`: one JSON object per node found, then
    /// `{"scan": {"found", "asked", "bus"}}`.
    #[arg(long, value_enum, default_value = "text")]
    pub format: decode::OutputFormat,
}

/// `gateway sdo`.
#[derive(Debug, Args)]
pub struct SdoArgs {
    /// The bus (required; before or after read/write; `-i` for short; the
    /// environment's `GATEWAY_BUS` when absent).
    #[arg(short = 'i', long, global = true, env = "GATEWAY_BUS")]
    pub bus: Option<String>,
    /// SDO response timeout.
    #[arg(long, global = true, default_value = "500ms", value_parser = parse_duration)]
    pub timeout: Duration,
    /// `text` or `jsonl`: one JSON object, `{"node", "index", "sub", "name",
    /// "value", "raw"}` for a read, `… "written": true` for a write, and
    /// `{"node", "index", "sub", "abort", "text"}` or `… "no_answer"` on a failure.
    #[arg(long, global = true, value_enum, default_value = "text")]
    pub format: decode::OutputFormat,
    /// The node's EDS or DCF (CiA 306-1), `FILE` or `NODE=FILE`: the object
    /// is named, its type taken from it when --type is absent, and a write
    /// to a read-only object refused before anything is sent.
    #[arg(long, global = true)]
    pub eds: Option<String>,
    /// A gateway configuration: the node's `[[drives]] eds` is used as
    /// --eds when that is absent.
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Read or write.
    #[command(subcommand)]
    pub op: SdoOp,
}

/// `gateway sdo read|write`.
#[derive(Debug, Subcommand)]
pub enum SdoOp {
    /// Read (upload) NODE INDEX[:SUB]; prints the value, or the abort code and its text.
    ///
    /// Example: gateway sdo --bus vcan0 read 1 0x1008 --type str
    Read {
        /// Node-ID, 1..=127.
        #[arg(value_parser = parse_node)]
        node: u8,
        /// Object: INDEX or INDEX:SUB, hex with 0x or decimal (0x1018:1).
        #[arg(value_parser = parse_object)]
        object: (u16, u8),
        /// How to show the value; raw bytes with their little-endian value when absent.
        #[arg(long = "type", value_enum)]
        ty: Option<ValueType>,
    },
    /// Write (download) VALUE to NODE INDEX[:SUB]. Needs --yes on a bus that is not virtual.
    ///
    /// Example: gateway sdo --bus vcan0 write 1 0x1017 100 --type u16
    Write {
        /// Node-ID, 1..=127.
        #[arg(value_parser = parse_node)]
        node: u8,
        /// Object: INDEX or INDEX:SUB.
        #[arg(value_parser = parse_object)]
        object: (u16, u8),
        /// The value: a number (0x for hex) or, with --type str/hex, text / hex bytes.
        #[arg(allow_hyphen_values = true)]
        value: String,
        /// The value's type; without it, the object is read first and the
        /// value written as an unsigned integer of the length it has.
        #[arg(long = "type", value_enum)]
        ty: Option<ValueType>,
        /// Allow the write on a bus that is not virtual (a real machine).
        #[arg(long)]
        yes: bool,
    },
}

/// The type of an SDO value on the command line (CiA 301 §7.1.6 basic
/// types; the CiA 309 names `r32`, `r64`, `vs`, `os`, `d` are accepted too).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ValueType {
    /// UNSIGNED8.
    U8,
    /// UNSIGNED16.
    U16,
    /// UNSIGNED32.
    U32,
    /// UNSIGNED64.
    U64,
    /// INTEGER8.
    I8,
    /// INTEGER16.
    I16,
    /// INTEGER32.
    I32,
    /// INTEGER64.
    I64,
    /// REAL32.
    #[value(alias = "r32")]
    F32,
    /// REAL64.
    #[value(alias = "r64")]
    F64,
    /// VISIBLE_STRING.
    #[value(alias = "vs")]
    Str,
    /// OCTET_STRING or DOMAIN, as hex bytes (0102FF).
    #[value(alias = "os", alias = "d")]
    Hex,
}

impl ValueType {
    /// The type of a CiA 301 data type code (an EDS's DataType), if it is
    /// one of the basic ones.
    pub fn of_data_type(code: u16) -> Option<ValueType> {
        Some(match code {
            0x0001 | 0x0005 => ValueType::U8,
            0x0002 => ValueType::I8,
            0x0003 => ValueType::I16,
            0x0004 => ValueType::I32,
            0x0006 => ValueType::U16,
            0x0007 => ValueType::U32,
            0x0008 => ValueType::F32,
            0x0009 => ValueType::Str,
            0x000A | 0x000F => ValueType::Hex,
            0x0011 => ValueType::F64,
            0x0015 => ValueType::I64,
            0x001B => ValueType::U64,
            _ => return None,
        })
    }
}

/// `gateway nmt`.
#[derive(Debug, Args)]
pub struct NmtArgs {
    /// The bus.
    /// `-i` for short; the environment's `GATEWAY_BUS` when absent.
    #[arg(short = 'i', long, env = "GATEWAY_BUS")]
    pub bus: String,
    /// The command.
    #[arg(value_enum)]
    pub command: NmtArg,
    /// A node-ID (1..=127) or `all`.
    pub target: String,
    /// After a reset, wait this long for the boot-ups.
    #[arg(long, default_value = "2s", value_parser = parse_duration)]
    pub wait: Duration,
    /// Allow the command on a bus that is not virtual (a real machine).
    #[arg(long)]
    pub yes: bool,
}

/// An NMT command on the command line (CiA 301 §7.2.8.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum NmtArg {
    /// Start remote node (0x01): PDOs flow.
    Start,
    /// Stop remote node (0x02).
    Stop,
    /// Enter pre-operational (0x80).
    Preop,
    /// Reset node (0x81).
    Reset,
    /// Reset communication (0x82).
    ResetComm,
}

/// `gateway config`.
#[derive(Debug, Args)]
#[group(required = true, multiple = false)]
pub struct ConfigArgs {
    /// Print the built-in default configuration (gateway/config/default.toml).
    #[arg(long)]
    pub print_default: bool,
    /// Load FILE and print `ok`, or the error naming the field.
    #[arg(long, value_name = "FILE")]
    pub check: Option<PathBuf>,
}

/// A set of node-IDs, ascending.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeSet(pub Vec<u8>);

/// Run a tool; the exit code is non-zero on any failure (and on an SDO abort).
pub fn main(cmd: ToolCommand) -> ExitCode {
    let result = match cmd {
        ToolCommand::Decode(a) => decode_file(&a),
        ToolCommand::Eds(a) => eds::main(&a),
        ToolCommand::Dcf(a) => dcf::main(&a),
        ToolCommand::Config(a) => config(&a),
        ToolCommand::Monitor(a) => block_on(monitor(a)),
        ToolCommand::Scan(a) => block_on(remote::scan(a)),
        ToolCommand::Sdo(a) => block_on(remote::sdo(a)),
        ToolCommand::Nmt(a) => block_on(remote::nmt(a)),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("gateway: {e:#}");
            crate::exit::Exit::of_error(&e).into()
        }
    }
}

pub use crate::profile::is_virtual;

/// `--yes` check for commands that change a node's state.
fn confirm_write(spec: &BusSpec, text: &str, yes: bool, what: &str) -> anyhow::Result<()> {
    if is_virtual(spec) || yes {
        return Ok(());
    }
    Err(crate::exit::Refused(format!(
        "refusing to {what} on {text}, which is not a virtual bus: on a real machine this \
         can move an axis. Check that it is safe and repeat with --yes"
    ))
    .into())
}

fn parse_bus(text: &str) -> anyhow::Result<BusSpec> {
    Ok(text.parse::<BusSpec>()?)
}

fn block_on<F: std::future::Future<Output = anyhow::Result<ExitCode>>>(
    f: F,
) -> anyhow::Result<ExitCode> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?
        .block_on(f)
}

fn decode_file(a: &DecodeArgs) -> anyhow::Result<ExitCode> {
    let input: Box<dyn BufRead> = if a.file.as_os_str() == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        let f = std::fs::File::open(&a.file)
            .map_err(|e| anyhow::anyhow!("{}: cannot open: {e}", a.file.display()))?;
        Box::new(std::io::BufReader::new(f))
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut decoder = decoder_with(&a.eds, a.config.as_deref())?
        .with_filter(a.filter.filter())
        .with_format(a.filter.format);
    let stats = match &a.pcapng {
        None => decode::decode_log(input, &mut out, &mut decoder)?,
        Some(path) => {
            let file = std::fs::File::create(path)
                .map_err(|e| anyhow::anyhow!("{}: cannot create: {e}", path.display()))?;
            let mut capture = decode::PcapngSink::new(std::io::BufWriter::new(file))
                .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))?;
            let stats =
                decode::decode_log_with(input, &mut out, &mut decoder, |l| capture.write(l))
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            capture
                .finish()
                .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))?;
            stats
        }
    };
    write!(out, "{}", stats.summary_in(decoder.format(), a.bitrate))?;
    out.flush()?;
    // Nothing decoded is a failure (a wrong file, a log in another format).
    if stats.total == 0 {
        eprintln!(
            "gateway decode: {}: no candump -L frame line decoded ({} bad lines)",
            a.file.display(),
            stats.bad_lines
        );
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

fn config(a: &ConfigArgs) -> anyhow::Result<ExitCode> {
    if a.print_default {
        print!("{}", crate::config::DEFAULT_TOML);
        return Ok(ExitCode::SUCCESS);
    }
    let Some(file) = &a.check else {
        anyhow::bail!("give --print-default or --check FILE");
    };
    match crate::config::Config::load(Some(file)) {
        Ok(_) => {
            println!("ok");
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            println!("{e}");
            Ok(crate::exit::Exit::Usage.into())
        }
    }
}

async fn monitor(a: MonitorArgs) -> anyhow::Result<ExitCode> {
    let spec = parse_bus(&a.bus)?;
    let mut decoder = decoder_with(&a.eds, a.config.as_deref())?
        .with_filter(a.filter.filter())
        .with_format(a.filter.format);
    let mut bus = Bus::open(&spec).await?;
    eprintln!("monitor: listening on {} (transmitting nothing)", a.bus);
    let end = a.duration.map(|d| tokio::time::Instant::now() + d);
    let mut stats = Stats::default();
    let stdout = std::io::stdout();
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    // a bus that fails (the hub gone, the interface down) ends the listening;
    // the summary of what was seen is printed all the same
    let mut failed: Option<anyhow::Error> = None;
    loop {
        if a.count.is_some_and(|n| stats.total >= n) {
            break;
        }
        let sleep = async {
            match end {
                Some(t) => tokio::time::sleep_until(t).await,
                None => std::future::pending().await,
            }
        };
        let ev = tokio::select! {
            ev = bus.recv_event() => ev,
            _ = sleep => break,
            _ = &mut ctrl_c => break,
        };
        let ev = match ev {
            Ok(ev) => ev,
            Err(e) => {
                failed = Some(anyhow::Error::new(e).context(format!("listening on {}", a.bus)));
                break;
            }
        };
        let mut out = stdout.lock();
        match ev {
            BusEvent::Frame(rx) => {
                let d = decoder.decode(&rx.frame);
                if !decoder.shows(&rx.frame) {
                    continue;
                }
                let ts = rx.since_epoch();
                stats.count(&d, &rx.frame, ts);
                writeln!(out, "{}", decoder.line(ts, &rx.frame, &d))?;
            }
            BusEvent::ErrorFrame(e) => {
                stats.error_frames += 1;
                let text = format!("CAN error frame: {}", e.description);
                match decoder.format() {
                    decode::OutputFormat::Text => writeln!(out, "{text}")?,
                    decode::OutputFormat::Jsonl => {
                        writeln!(out, "{}", serde_json::json!({ "error": text }))?;
                    }
                }
            }
        }
        out.flush()?;
    }
    print!("{}", stats.summary_in(decoder.format(), a.bitrate));
    let _ = bus.close().await;
    match failed {
        None => Ok(ExitCode::SUCCESS),
        Some(e) => {
            eprintln!("monitor: the bus failed, the summary above is up to then: {e:#}");
            Ok(crate::exit::Exit::BusUnreachable.into())
        }
    }
}

/// `10s`, `500ms`, `2m`, `1.5` (seconds).
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    let (num, scale) = if let Some(n) = t.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = t.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = t.strip_suffix('s') {
        (n, 1.0)
    } else if let Some(n) = t.strip_suffix('m') {
        (n, 60.0)
    } else {
        (t, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a duration like 10s, 500ms, 2m"))?;
    let d = Duration::try_from_secs_f64(v * scale)
        .map_err(|_| format!("{text:?} is not a non-negative duration"))?;
    // Deadlines are `now + d`: a bound keeps them representable.
    if d.as_secs_f64() > crate::config::MAX_SECONDS {
        return Err(format!("{text:?}: at most a day (86400s)"));
    }
    Ok(d)
}

/// A node-ID 1..=127, decimal or 0x hex.
pub fn parse_node(text: &str) -> Result<u8, String> {
    let v = parse_uint(text).ok_or_else(|| format!("{text:?} is not a number"))?;
    match u8::try_from(v) {
        Ok(n @ 1..=127) => Ok(n),
        _ => Err(format!("node-ID {text} is not in 1..=127")),
    }
}

/// `1-127`, `1-4,10`, `5`.
pub fn parse_nodes(text: &str) -> Result<NodeSet, String> {
    let mut v = Vec::new();
    for part in text.split(',') {
        let (a, b) = match part.split_once('-') {
            Some((a, b)) => (parse_node(a)?, parse_node(b)?),
            None => {
                let n = parse_node(part)?;
                (n, n)
            }
        };
        if a > b {
            return Err(format!("range {part:?} is empty"));
        }
        v.extend(a..=b);
    }
    v.sort_unstable();
    v.dedup();
    Ok(NodeSet(v))
}

/// `INDEX[:SUB]`: `0x1018:1`, `0x6041`, `4120:0x02`.
pub fn parse_object(text: &str) -> Result<(u16, u8), String> {
    let (i, s) = text.split_once(':').unwrap_or((text, "0"));
    let index = parse_uint(i)
        .and_then(|v| u16::try_from(v).ok())
        .ok_or_else(|| format!("index {i:?} is not 0..=0xFFFF"))?;
    let sub = parse_uint(s)
        .and_then(|v| u8::try_from(v).ok())
        .ok_or_else(|| format!("sub-index {s:?} is not 0..=0xFF"))?;
    Ok((index, sub))
}

fn parse_uint(text: &str) -> Option<u64> {
    let t = text.trim();
    match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        Some(h) => u64::from_str_radix(h, 16).ok(),
        None => t.parse().ok(),
    }
}

fn parse_int(text: &str) -> Option<i64> {
    let t = text.trim();
    match t.strip_prefix('-') {
        Some(rest) => parse_uint(rest)
            .and_then(|v| i64::try_from(v).ok())
            .map(|v| -v),
        None => parse_uint(t).and_then(|v| i64::try_from(v).ok()),
    }
}

/// The bytes of `value` as `ty` (little-endian, CiA 301 §7.1.6).
pub fn encode_value(ty: ValueType, value: &str) -> Result<Vec<u8>, String> {
    let bad = || format!("{value:?} is not a {ty:?} value");
    let unsigned = |max: u64| parse_uint(value).filter(|v| *v <= max).ok_or_else(bad);
    let signed = |min: i64, max: i64| {
        parse_int(value)
            .filter(|v| (min..=max).contains(v))
            .ok_or_else(bad)
    };
    Ok(match ty {
        ValueType::U8 => vec![unsigned(u64::from(u8::MAX))? as u8],
        ValueType::U16 => (unsigned(u64::from(u16::MAX))? as u16)
            .to_le_bytes()
            .to_vec(),
        ValueType::U32 => (unsigned(u64::from(u32::MAX))? as u32)
            .to_le_bytes()
            .to_vec(),
        ValueType::U64 => unsigned(u64::MAX)?.to_le_bytes().to_vec(),
        ValueType::I8 => vec![signed(i64::from(i8::MIN), i64::from(i8::MAX))? as i8 as u8],
        ValueType::I16 => (signed(i64::from(i16::MIN), i64::from(i16::MAX))? as i16)
            .to_le_bytes()
            .to_vec(),
        ValueType::I32 => (signed(i64::from(i32::MIN), i64::from(i32::MAX))? as i32)
            .to_le_bytes()
            .to_vec(),
        ValueType::I64 => signed(i64::MIN, i64::MAX)?.to_le_bytes().to_vec(),
        ValueType::F32 => value
            .trim()
            .parse::<f32>()
            .map_err(|_| bad())?
            .to_le_bytes()
            .to_vec(),
        ValueType::F64 => value
            .trim()
            .parse::<f64>()
            .map_err(|_| bad())?
            .to_le_bytes()
            .to_vec(),
        ValueType::Str => value.as_bytes().to_vec(),
        ValueType::Hex => {
            let h: String = value.chars().filter(|c| !c.is_whitespace()).collect();
            if !h.len().is_multiple_of(2) || h.is_empty() {
                return Err(bad());
            }
            (0..h.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(h.get(i..i + 2).unwrap_or("zz"), 16))
                .collect::<Result<Vec<u8>, _>>()
                .map_err(|_| bad())?
        }
    })
}

/// The text of uploaded bytes as `ty`, or `None` when they do not fit it.
pub fn show_value(ty: ValueType, b: &[u8]) -> Option<String> {
    let fixed = |n: usize| (b.len() == n).then_some(());
    Some(match ty {
        ValueType::U8 => {
            fixed(1)?;
            format!("{}", b[0])
        }
        ValueType::U16 => {
            fixed(2)?;
            format!("{}", u16::from_le_bytes([b[0], b[1]]))
        }
        ValueType::U32 => {
            fixed(4)?;
            format!("{}", u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        }
        ValueType::U64 => format!("{}", u64::from_le_bytes(b.try_into().ok()?)),
        ValueType::I8 => {
            fixed(1)?;
            format!("{}", b[0] as i8)
        }
        ValueType::I16 => {
            fixed(2)?;
            format!("{}", i16::from_le_bytes([b[0], b[1]]))
        }
        ValueType::I32 => {
            fixed(4)?;
            format!("{}", i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        }
        ValueType::I64 => format!("{}", i64::from_le_bytes(b.try_into().ok()?)),
        ValueType::F32 => {
            fixed(4)?;
            format!("{}", f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        }
        ValueType::F64 => format!("{}", f64::from_le_bytes(b.try_into().ok()?)),
        ValueType::Str => format!("{:?}", String::from_utf8_lossy(b)),
        ValueType::Hex => b.iter().map(|x| format!("{x:02X}")).collect(),
    })
}

/// Raw bytes shown without a type: little-endian value (≤ 8 bytes), text
/// when printable, and the bytes.
pub fn show_raw(b: &[u8]) -> String {
    let bytes: Vec<String> = b.iter().map(|x| format!("{x:02X}")).collect();
    let raw = format!(
        "[{} byte{}: {}]",
        b.len(),
        if b.len() == 1 { "" } else { "s" },
        bytes.join(" ")
    );
    if b.len() > 1 && b.iter().all(|c| (0x20..0x7F).contains(c)) {
        if b.len() > 8 {
            return format!("{:?} [{} bytes]", String::from_utf8_lossy(b), b.len());
        }
        return format!("{:?} {raw}", String::from_utf8_lossy(b));
    }
    if !b.is_empty() && b.len() <= 8 {
        let v = b
            .iter()
            .rev()
            .fold(0u64, |acc, x| (acc << 8) | u64::from(*x));
        let w = 2 * b.len();
        return format!("0x{v:0w$X} ({v}) {raw}");
    }
    raw
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, clap::Parser)]
    struct Cli {
        #[command(subcommand)]
        command: ToolCommand,
    }

    #[test]
    fn command_line() {
        use clap::{CommandFactory, Parser};
        Cli::command().debug_assert();
        let parse = |args: &[&str]| Cli::try_parse_from([&["gateway"][..], args].concat());
        for args in [
            &["sdo", "read", "--bus", "vcan0", "1", "0x1000"][..],
            &[
                "sdo", "--bus", "vcan0", "read", "1", "0x1018:4", "--type", "u32",
            ][..],
            &[
                "sdo", "write", "1", "0x6071", "-100", "--type", "i16", "--bus", "can0", "--yes",
            ][..],
            &["nmt", "--bus", "vcan0", "reset-comm", "all"][..],
            &["scan", "--bus", "vcan0", "--nodes", "1-4,10"][..],
            &[
                "monitor",
                "--bus",
                "mem",
                "--count",
                "10",
                "--duration",
                "1s",
            ][..],
            &["decode", "-"][..],
            &["config", "--print-default"][..],
        ] {
            assert!(parse(args).is_ok(), "{args:?}: {:?}", parse(args).err());
        }
        for args in [
            &["sdo", "read", "--bus", "vcan0", "0", "0x1000"][..],
            &["sdo", "read", "--bus", "vcan0", "1", "0x1000:300"][..],
            &["config"][..],
            &["config", "--print-default", "--check", "x.toml"][..],
            &["nmt", "--bus", "vcan0", "boot", "1"][..],
        ] {
            assert!(parse(args).is_err(), "{args:?}");
        }
    }

    #[test]
    fn virtual_buses() {
        let v = |s: &str| is_virtual(&s.parse::<BusSpec>().unwrap());
        assert!(v("vcan0"));
        assert!(v("mem"));
        assert!(v("socketcand://127.0.0.1:29536/can0"));
        assert!(v("socketcand://localhost:29536/can0"));
        assert!(!v("can0"));
        assert!(!v("socketcan:can1"));
        assert!(!v("socketcand://192.168.1.20:29536/can0"));
        let real: BusSpec = "can0".parse().unwrap();
        assert!(confirm_write(&real, "can0", false, "write").is_err());
        assert!(confirm_write(&real, "can0", true, "write").is_ok());
    }

    #[test]
    fn argument_parsers() {
        assert_eq!(parse_duration("10s"), Ok(Duration::from_secs(10)));
        assert_eq!(parse_duration("500ms"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_duration("2m"), Ok(Duration::from_secs(120)));
        assert_eq!(parse_duration("1.5"), Ok(Duration::from_millis(1500)));
        assert!(parse_duration("-1s").is_err());
        assert!(parse_duration("soon").is_err());
        assert!(parse_duration("1e300s").is_err());
        assert!(parse_duration("25h").is_err() && parse_duration("86400s").is_ok());
        assert_eq!(parse_nodes("1-4,10,3"), Ok(NodeSet(vec![1, 2, 3, 4, 10])));
        assert!(parse_nodes("0-4").is_err());
        assert!(parse_nodes("1-128").is_err());
        assert!(parse_nodes("5-1").is_err());
        assert_eq!(parse_object("0x1018:1"), Ok((0x1018, 1)));
        assert_eq!(parse_object("0x6041"), Ok((0x6041, 0)));
        assert_eq!(parse_object("4120:0x02"), Ok((0x1018, 2)));
        assert!(parse_object("0x10000").is_err());
        assert!(parse_object("0x1018:256").is_err());
        assert_eq!(parse_node("0x7F"), Ok(127));
        assert!(parse_node("128").is_err());
    }

    #[test]
    fn types_by_cia_309_name_and_by_eds_data_type() {
        for (name, ty) in [
            ("r32", ValueType::F32),
            ("r64", ValueType::F64),
            ("vs", ValueType::Str),
            ("os", ValueType::Hex),
            ("d", ValueType::Hex),
            ("u16", ValueType::U16),
        ] {
            assert_eq!(ValueType::from_str(name, true), Ok(ty), "{name}");
        }
        assert_eq!(ValueType::of_data_type(0x0007), Some(ValueType::U32));
        assert_eq!(ValueType::of_data_type(0x0009), Some(ValueType::Str));
        assert_eq!(ValueType::of_data_type(0x0011), Some(ValueType::F64));
        assert_eq!(ValueType::of_data_type(0x0040), None);
        let b = encode_value(ValueType::F64, "-2.5").unwrap();
        assert_eq!(show_value(ValueType::F64, &b).as_deref(), Some("-2.5"));
    }

    #[test]
    fn values_encode_little_endian() {
        assert_eq!(encode_value(ValueType::U16, "100"), Ok(vec![0x64, 0x00]));
        assert_eq!(
            encode_value(ValueType::U32, "0x60640020"),
            Ok(vec![0x20, 0x00, 0x64, 0x60])
        );
        assert_eq!(encode_value(ValueType::I16, "-2"), Ok(vec![0xFE, 0xFF]));
        assert_eq!(encode_value(ValueType::I8, "-128"), Ok(vec![0x80]));
        assert!(encode_value(ValueType::U8, "256").is_err());
        assert!(encode_value(ValueType::I8, "128").is_err());
        assert_eq!(encode_value(ValueType::Str, "ab"), Ok(b"ab".to_vec()));
        assert_eq!(encode_value(ValueType::Hex, "01 ff"), Ok(vec![0x01, 0xFF]));
        assert!(encode_value(ValueType::Hex, "1").is_err());
        assert!(encode_value(ValueType::Hex, "zz").is_err());
        assert_eq!(
            encode_value(ValueType::F32, "1.0"),
            Ok(1.0f32.to_le_bytes().to_vec())
        );
    }

    #[test]
    fn values_show() {
        assert_eq!(show_value(ValueType::I16, &[0xFE, 0xFF]), Some("-2".into()));
        assert_eq!(show_value(ValueType::U16, &[0xFE]), None);
        assert_eq!(show_value(ValueType::Str, b"ok"), Some("\"ok\"".into()));
        assert_eq!(
            show_raw(&[0x92, 0x01, 0x02, 0x00]),
            "0x00020192 (131474) [4 bytes: 92 01 02 00]"
        );
        assert_eq!(show_raw(b"drive"), "\"drive\" [5 bytes: 64 72 69 76 65]");
        assert_eq!(show_raw(&[]), "[0 bytes: ]");
    }
}
