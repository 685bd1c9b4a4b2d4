//! The tools that talk to nodes: `scan` (read only), `sdo read|write`, `nmt`.
//!
//! `scan` listens for heartbeats, then asks every node of the range for
//! 0x1000 device type at once (CiA 301 §7.5.2.1); each node that answers is
//! asked for 0x1018:1..=4 (identity) and 0x1008 (name, optional). Nothing is
//! written and no NMT command is sent. `sdo write` and `nmt` check
//! [`super::is_virtual`] first.

use std::collections::{BTreeMap, VecDeque};
use std::process::ExitCode;

use protocol::nmt::{NmtCommand, NmtMessage, NmtTarget, NodeState};
use protocol::sdo::{SdoError, Transfer};
use protocol::{Index, NodeId, SubIndex};

use super::decode::OutputFormat;
use super::link::{Job, ToolLink};
use super::{
    NmtArg, NmtArgs, ScanArgs, SdoArgs, SdoOp, confirm_write, encode_value, parse_bus, show_raw,
    show_value,
};

/// What `scan` learnt of one node.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
struct Found {
    device_type: Option<u32>,
    identity: [Option<u32>; 4],
    name: Option<String>,
    state: Option<NodeState>,
}

pub(super) async fn scan(a: ScanArgs) -> anyhow::Result<ExitCode> {
    let spec = parse_bus(&a.bus)?;
    let mut link = ToolLink::open(&spec, a.timeout).await?;
    link.listen(a.listen).await?;
    let nodes: Vec<NodeId> = a
        .nodes
        .0
        .iter()
        .filter_map(|n| NodeId::new(*n).ok())
        .collect();
    let first: BTreeMap<NodeId, VecDeque<Job>> = nodes
        .iter()
        .map(|n| (*n, VecDeque::from([Job::Read(Index(0x1000), SubIndex(0))])))
        .collect();
    let answers = link.run(first).await?;
    let mut found: BTreeMap<NodeId, Found> = BTreeMap::new();
    for (node, outcomes) in &answers {
        for (_, r) in outcomes {
            match r {
                Ok(Transfer::Uploaded { data, .. }) => {
                    found.entry(*node).or_default().device_type = u32_of(data);
                }
                // An abort is an answer too: the node is there.
                Err(SdoError::Aborted(_)) => {
                    found.entry(*node).or_default();
                }
                _ => {}
            }
        }
    }
    // Nodes heard by heartbeat only are listed as well.
    for (node, state) in &link.states {
        if a.nodes.0.contains(&node.get()) {
            found.entry(*node).or_default().state = Some(*state);
        }
    }
    let second: BTreeMap<NodeId, VecDeque<Job>> = found
        .keys()
        .map(|n| {
            let mut q: VecDeque<Job> = (1..=4)
                .map(|s| Job::Read(Index(0x1018), SubIndex(s)))
                .collect();
            q.push_back(Job::Read(Index(0x1008), SubIndex(0)));
            (*n, q)
        })
        .collect();
    let details = link.run(second).await?;
    for (node, outcomes) in details {
        let f = found.entry(node).or_default();
        for (job, r) in outcomes {
            let (Job::Read(index, sub), Ok(Transfer::Uploaded { data, .. })) = (job, r) else {
                continue;
            };
            match (index.0, sub.0) {
                (0x1018, s @ 1..=4) => f.identity[usize::from(s) - 1] = u32_of(&data),
                (0x1008, 0) => f.name = Some(String::from_utf8_lossy(&data).into_owned()),
                _ => {}
            }
        }
    }
    // Heartbeats that came in during the reads.
    for (node, state) in &link.states {
        if let Some(f) = found.get_mut(node) {
            f.state = Some(*state);
        }
    }
    link.close().await;
    if a.format == OutputFormat::Jsonl {
        for (node, f) in &found {
            let line = serde_json::json!({
                "node": node.get(),
                "nmt_state": f.state.map(|s| s.to_string()),
                "device_type": f.device_type,
                "profile": f.device_type.map(profile),
                "vendor_id": f.identity[0],
                "product_code": f.identity[1],
                "revision": f.identity[2],
                "serial": f.identity[3],
                "name": f.name,
            });
            println!("{line}");
        }
        println!(
            "{}",
            serde_json::json!({ "scan": { "found": found.len(), "asked": nodes.len(), "bus": a.bus } })
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:<4}  {:<16}  {:<28}  {:<10}  {:<10}  {:<10}  {:<10}  name",
        "node", "NMT state", "device type", "vendor", "product", "revision", "serial"
    );
    for (node, f) in &found {
        let hex = |v: Option<u32>| v.map_or("-".to_owned(), |v| format!("0x{v:08X}"));
        let dt = match f.device_type {
            Some(v) => format!("0x{v:08X} ({})", profile(v)),
            None => "-".to_owned(),
        };
        println!(
            "{:<4}  {:<16}  {:<28}  {:<10}  {:<10}  {:<10}  {:<10}  {}",
            node.get(),
            f.state
                .map_or("(no heartbeat)".to_owned(), |s| s.to_string()),
            dt,
            hex(f.identity[0]),
            hex(f.identity[1]),
            hex(f.identity[2]),
            hex(f.identity[3]),
            f.name.as_deref().unwrap_or("-")
        );
    }
    println!(
        "scan: {} node(s) found of {} asked on {}",
        found.len(),
        nodes.len(),
        a.bus
    );
    Ok(ExitCode::SUCCESS)
}

pub(super) async fn sdo(a: SdoArgs) -> anyhow::Result<ExitCode> {
    let Some(bus) = a.bus.as_deref() else {
        anyhow::bail!("sdo needs --bus (e.g. --bus vcan0)");
    };
    let spec = parse_bus(bus)?;
    if let SdoOp::Write { yes, .. } = &a.op {
        confirm_write(&spec, bus, *yes, "write an object by SDO")?;
    }
    let (node, object) = match &a.op {
        SdoOp::Read { node, object, .. } | SdoOp::Write { node, object, .. } => (*node, *object),
    };
    let described = match (&a.eds, &a.config) {
        (None, Some(c)) => super::configured_eds(Some(c))?
            .into_iter()
            .find(|(n, _)| n.get() == node)
            .map(|(_, e)| {
                e.entry(object.0, object.1).cloned().ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: node {node}'s EDS describes no object {:#06x}:{}",
                        c.display(),
                        object.0,
                        object.1
                    )
                })
            })
            .transpose()?,
        _ => describe(a.eds.as_deref(), node, object)?,
    };
    if let (SdoOp::Write { .. }, Some(d)) = (&a.op, &described)
        && matches!(d.access_type.as_str(), "ro" | "const")
    {
        return Err(crate::exit::Refused(format!(
            "{:#06x}:{} ({}) is {} in the EDS: not written",
            object.0, object.1, d.name, d.access_type
        ))
        .into());
    }
    let eds_type = described
        .as_ref()
        .and_then(|d| super::ValueType::of_data_type(d.data_type));
    let label = described
        .as_ref()
        .map_or_else(String::new, |d| format!(" ({})", d.name));
    let mut link = ToolLink::open(&spec, a.timeout).await?;
    let code = match a.op {
        SdoOp::Read { node, object, ty } => {
            let n = NodeId::new(node).map_err(|e| anyhow::anyhow!("{e}"))?;
            let (index, sub) = (Index(object.0), SubIndex(object.1));
            let ty = ty.or(eds_type);
            match link.read(n, index, sub).await? {
                Ok(Transfer::Uploaded { data, .. }) => {
                    let shown = match ty {
                        Some(t) => show_value(t, &data).ok_or_else(|| {
                            anyhow::anyhow!(
                                "{} bytes are not a {t:?} value: {}",
                                data.len(),
                                show_raw(&data)
                            )
                        })?,
                        None => show_raw(&data),
                    };
                    match a.format {
                        OutputFormat::Text => {
                            println!("node {node} {index}:{sub}{label} = {shown}")
                        }
                        OutputFormat::Jsonl => {
                            let mut line = object_json(node, index, sub);
                            line.insert(
                                "name".into(),
                                described.as_ref().map(|d| d.name.clone()).into(),
                            );
                            line.insert("value".into(), shown.into());
                            line.insert("raw".into(), show_raw(&data).into());
                            println!("{}", serde_json::Value::Object(line));
                        }
                    }
                    ExitCode::SUCCESS
                }
                Ok(Transfer::Downloaded { .. }) => ExitCode::FAILURE,
                Err(e) => failed(a.format, node, index, sub, e),
            }
        }
        SdoOp::Write {
            node,
            object,
            value,
            ty,
            ..
        } => {
            let n = NodeId::new(node).map_err(|e| anyhow::anyhow!("{e}"))?;
            let (index, sub) = (Index(object.0), SubIndex(object.1));
            let ty = match ty.or(eds_type) {
                Some(t) => t,
                // Learn the length from the current value.
                None => match link.read(n, index, sub).await? {
                    Ok(Transfer::Uploaded { data, .. }) => match data.len() {
                        1 => super::ValueType::U8,
                        2 => super::ValueType::U16,
                        4 => super::ValueType::U32,
                        8 => super::ValueType::U64,
                        len => anyhow::bail!(
                            "{index}:{sub} holds {len} bytes, not an integer: give --type"
                        ),
                    },
                    Ok(_) => anyhow::bail!("unexpected SDO reply: give --type"),
                    Err(e) => {
                        eprintln!("gateway: reading {index}:{sub} to learn its type failed");
                        link.close().await;
                        return Ok(failed(a.format, node, index, sub, e));
                    }
                },
            };
            let bytes = encode_value(ty, &value).map_err(|e| anyhow::anyhow!(e))?;
            match link.write(n, index, sub, bytes).await? {
                Ok(_) => {
                    match a.format {
                        OutputFormat::Text => println!(
                            "node {node} {index}:{sub}{label} := {value} ({ty:?}) confirmed"
                        ),
                        OutputFormat::Jsonl => {
                            let mut line = object_json(node, index, sub);
                            line.insert(
                                "name".into(),
                                described.as_ref().map(|d| d.name.clone()).into(),
                            );
                            line.insert("value".into(), value.clone().into());
                            line.insert("type".into(), format!("{ty:?}").into());
                            line.insert("written".into(), true.into());
                            println!("{}", serde_json::Value::Object(line));
                        }
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => failed(a.format, node, index, sub, e),
            }
        }
    };
    link.close().await;
    Ok(code)
}

/// The EDS entry of `object` for `node` from `--eds FILE` or
/// `--eds NODE=FILE` (`None`: no EDS for this node). An object the EDS
/// does not describe is an error: the file is the node's, so a typo in the
/// object is likelier than a gap in the file.
fn describe(
    eds: Option<&str>,
    node: u8,
    (index, sub): (u16, u8),
) -> anyhow::Result<Option<protocol::eds::Entry>> {
    let Some(arg) = eds else { return Ok(None) };
    let (for_node, file) = match arg.split_once('=') {
        Some((n, f)) => (
            Some(super::parse_node(n).map_err(|e| anyhow::anyhow!("--eds {arg}: {e}"))?),
            f,
        ),
        None => (None, arg),
    };
    if for_node.is_some_and(|n| n != node) {
        return Ok(None);
    }
    let path = std::path::Path::new(file);
    let file = super::eds::load(path)?;
    file.entry(index, sub).cloned().map(Some).ok_or_else(|| {
        anyhow::anyhow!("{}: describes no object {index:#06x}:{sub}", path.display())
    })
}

pub(super) async fn nmt(a: NmtArgs) -> anyhow::Result<ExitCode> {
    let spec = parse_bus(&a.bus)?;
    let target = if a.target.eq_ignore_ascii_case("all") {
        NmtTarget::All
    } else {
        let n = super::parse_node(&a.target).map_err(|e| anyhow::anyhow!(e))?;
        NmtTarget::Node(NodeId::new(n).map_err(|e| anyhow::anyhow!("{e}"))?)
    };
    let command = match a.command {
        NmtArg::Start => NmtCommand::Start,
        NmtArg::Stop => NmtCommand::Stop,
        NmtArg::Preop => NmtCommand::EnterPreOperational,
        NmtArg::Reset => NmtCommand::ResetNode,
        NmtArg::ResetComm => NmtCommand::ResetCommunication,
    };
    confirm_write(&spec, &a.bus, a.yes, &format!("send NMT {command}"))?;
    let mut link = ToolLink::open(&spec, std::time::Duration::from_millis(100)).await?;
    link.send(NmtMessage::new(command, target).emit()).await?;
    println!("sent NMT {command} to {target}");
    if matches!(
        command,
        NmtCommand::ResetNode | NmtCommand::ResetCommunication
    ) {
        link.listen(a.wait).await?;
        let booted: Vec<String> = link.boot_ups.iter().map(|n| n.to_string()).collect();
        println!(
            "boot-ups within {:?}: {}",
            a.wait,
            if booted.is_empty() {
                "none".to_owned()
            } else {
                booted.join(", ")
            }
        );
        let missing = match target {
            NmtTarget::Node(n) => !link.boot_ups.contains(&n),
            NmtTarget::All => link.boot_ups.is_empty(),
        };
        link.close().await;
        return Ok(if missing {
            ExitCode::FAILURE
        } else {
            ExitCode::SUCCESS
        });
    }
    link.close().await;
    Ok(ExitCode::SUCCESS)
}

fn failed(format: OutputFormat, node: u8, index: Index, sub: SubIndex, e: SdoError) -> ExitCode {
    if format == OutputFormat::Jsonl {
        let mut line = object_json(node, index, sub);
        match e {
            SdoError::Aborted(abort) => {
                line.insert("abort".into(), abort.code().into());
                line.insert("text".into(), abort.text().into());
            }
            SdoError::Transport(t) => {
                line.insert("no_answer".into(), format!("{t:?}").into());
            }
        }
        println!("{}", serde_json::Value::Object(line));
        return crate::exit::Exit::from(&e).into();
    }
    match e {
        SdoError::Aborted(abort) => println!(
            "node {node} {index}:{sub}: abort 0x{:08X} {}",
            abort.code(),
            if abort.text().is_empty() {
                "(not a CiA 301 code)"
            } else {
                abort.text()
            }
        ),
        SdoError::Transport(t) => println!("node {node} {index}:{sub}: no answer ({t:?})"),
    }
    crate::exit::Exit::from(&e).into()
}

/// The fields every `sdo --format jsonl` line starts with: the object.
fn object_json(
    node: u8,
    index: Index,
    sub: SubIndex,
) -> serde_json::Map<String, serde_json::Value> {
    let mut m = serde_json::Map::new();
    m.insert("node".into(), node.into());
    m.insert("index".into(), index.0.into());
    m.insert("sub".into(), sub.0.into());
    m
}

fn u32_of(b: &[u8]) -> Option<u32> {
    match *b {
        [a, b, c, d] => Some(u32::from_le_bytes([a, b, c, d])),
        _ => None,
    }
}

/// The device profile of a 0x1000 value (low 16 bits), CiA 301 §7.5.2.1.
fn profile(device_type: u32) -> String {
    match device_type & 0xFFFF {
        0 => "no profile".to_owned(),
        401 => "CiA 401 I/O".to_owned(),
        402 => "CiA 402 drive".to_owned(),
        406 => "CiA 406 encoder".to_owned(),
        p => format!("CiA {p}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_and_u32() {
        assert_eq!(profile(0x0002_0192), "CiA 402 drive");
        assert_eq!(profile(0), "no profile");
        assert_eq!(u32_of(&[0x92, 0x01, 0x02, 0x00]), Some(0x0002_0192));
        assert_eq!(u32_of(&[1, 2]), None);
    }
}
