//! `gateway dcf export`: what bring-up configured at one node, as a DCF
//! (CiA 306-1 §4.7, [`protocol::dcf`]): the node's EDS with a
//! `ParameterValue` for every object bring-up wrote (the last value of
//! each, as summary.json `drives[i].bringup.planned_writes` records them)
//! and a `[DeviceComissioning]` naming the node. Reads files only: nothing
//! is sent on a bus.
//!
//! The EDS is `--eds FILE`, or the node's `[[drives]] eds` in `--config`.
//! 0x1010 (store) and 0x1011 (restore) are commands, not configuration, and
//! are left out.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Args, Subcommand};
use protocol::dcf::{self, Comissioning};

use crate::config::Config;
use crate::exit::BadInput;

/// `gateway dcf …`.
#[derive(Debug, Args)]
pub struct DcfArgs {
    #[command(subcommand)]
    command: DcfCommand,
}

#[derive(Debug, Subcommand)]
enum DcfCommand {
    /// Write what bring-up configured at a node as a DCF: its EDS with a
    /// ParameterValue for every object written, from a run's summary.json.
    ///
    /// Example: gateway dcf export --node 2 --summary out/gateway/summary.json --eds drive.eds node2.dcf
    Export {
        /// The node (1..=127).
        #[arg(long, value_parser = super::parse_node)]
        node: u8,
        /// The run's summary.json (its `drives[i].bringup.planned_writes`).
        #[arg(long, value_name = "FILE", default_value = "out/gateway/summary.json")]
        summary: PathBuf,
        /// The node's EDS; default: its `[[drives]] eds` in --config.
        #[arg(long, value_name = "FILE")]
        eds: Option<PathBuf>,
        /// The gateway configuration (for `[[drives]] eds` and `bus.bitrate_bps`).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Where the DCF goes.
        out: PathBuf,
    },
}

/// Run `gateway dcf`.
pub fn main(a: &DcfArgs) -> anyhow::Result<ExitCode> {
    match &a.command {
        DcfCommand::Export {
            node,
            summary,
            eds,
            config,
            out,
        } => {
            let (text, n) = export(*node, summary, eds.as_deref(), config.as_deref())?;
            std::fs::write(out, text)
                .map_err(|e| BadInput(format!("{}: cannot write: {e}", out.display())))?;
            println!(
                "{}: node {node}, {n} configured values (ParameterValue)",
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// The DCF text of `node` and how many values it carries.
pub fn export(
    node: u8,
    summary: &Path,
    eds: Option<&Path>,
    config: Option<&Path>,
) -> anyhow::Result<(String, usize)> {
    let cfg = Config::load(config)?;
    let eds_file = match eds {
        Some(f) => f.to_owned(),
        None => {
            let entry = cfg
                .drives
                .iter()
                .find(|d| d.node.get() == node)
                .and_then(|d| d.eds.as_deref());
            match (entry, config) {
                (Some(e), Some(c)) => crate::dictionary::eds_path(c, e),
                _ => {
                    return Err(BadInput(format!(
                        "node {node}: a DCF is the drive's EDS with the configured values: give \
                         --eds FILE, or --config with the node's [[drives]] eds"
                    ))
                    .into());
                }
            }
        }
    };
    let eds_text = std::fs::read_to_string(&eds_file)
        .map_err(|e| BadInput(format!("{}: cannot read: {e}", eds_file.display())))?;
    let parsed = protocol::eds::parse(&eds_text)
        .map_err(|e| BadInput(format!("{}: {e}", eds_file.display())))?;
    let s: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(summary)
            .map_err(|e| BadInput(format!("{}: cannot read: {e}", summary.display())))?,
    )
    .map_err(|e| BadInput(format!("{}: not JSON: {e}", summary.display())))?;
    let (values, name) =
        configured(&s, node).map_err(|e| BadInput(format!("{}: {e}", summary.display())))?;
    let comissioning = Comissioning {
        node_id: node,
        node_name: if name.is_empty() {
            format!("node {node}")
        } else {
            name
        },
        // the run's bit rate (its bus-load report), else the configuration's
        baudrate_kbps: s["bus_load"]["bitrate_bps"]
            .as_u64()
            .and_then(|b| u32::try_from(b / 1000).ok())
            .unwrap_or(cfg.bus.bitrate_bps / 1000),
    };
    let n = values.len();
    let text = dcf::write(&eds_text, &parsed, &values, &comissioning)
        .with_context(|| format!("node {node} against {}", eds_file.display()))?;
    Ok((text, n))
}

/// The configured bytes of each (index, sub-index).
type Values = BTreeMap<(u16, u8), Vec<u8>>;

/// The last value bring-up wrote to each (index, sub-index) at `node`, and
/// the drive's 0x1008 name, from a summary.json.
fn configured(s: &serde_json::Value, node: u8) -> Result<(Values, String), String> {
    if s["finished"] == serde_json::Value::Bool(false) {
        return Err("the run did not finish (summary.json `finished` is false)".into());
    }
    let drives = s["drives"]
        .as_array()
        .ok_or("no `drives`: bring-up did not finish in that run")?;
    let d = drives
        .iter()
        .find(|d| d["node"].as_u64() == Some(u64::from(node)))
        .ok_or_else(|| format!("no drive at node {node} in `drives`"))?;
    let writes = d["bringup"]["planned_writes"].as_array().ok_or_else(|| {
        format!(
            "node {node}: no `bringup.planned_writes` (a summary from before they were recorded?)"
        )
    })?;
    let mut values = BTreeMap::new();
    for (k, w) in writes.iter().enumerate() {
        let bad = || format!("node {node}: planned_writes[{k}] does not read");
        let index = w["index"]
            .as_u64()
            .and_then(|v| u16::try_from(v).ok())
            .ok_or_else(bad)?;
        let sub = w["sub"]
            .as_u64()
            .and_then(|v| u8::try_from(v).ok())
            .ok_or_else(bad)?;
        let hex = w["data"].as_str().ok_or_else(bad)?;
        let bytes = super::encode_value(super::ValueType::Hex, hex).map_err(|_| bad())?;
        if matches!(index, 0x1010 | 0x1011) {
            continue;
        }
        values.insert((index, sub), bytes);
    }
    Ok((values, d["name"].as_str().unwrap_or("").to_owned()))
}

#[cfg(test)]
mod tests {
    use super::configured;
    use serde_json::json;

    #[test]
    fn the_last_write_of_each_object_is_its_configured_value() {
        let s = json!({"finished": true, "drives": [{"node": 2, "name": "leg", "bringup": {"planned_writes": [
            {"index": 0x1800, "sub": 1, "data": "820100c0"},
            {"index": 0x1800, "sub": 1, "data": "82010040"},
            {"index": 0x1010, "sub": 1, "data": "73617665"},
            {"index": 0x6060, "sub": 0, "data": "0a"},
        ]}}]});
        let (v, name) = configured(&s, 2).unwrap();
        assert_eq!(name, "leg");
        assert_eq!(v.len(), 2, "{v:?}");
        assert_eq!(v[&(0x1800, 1)], vec![0x82, 0x01, 0x00, 0x40]);
        assert_eq!(v[&(0x6060, 0)], vec![0x0a]);
        assert!(
            configured(&s, 3)
                .unwrap_err()
                .contains("no drive at node 3")
        );
        let bad = json!({"finished": true, "drives": [{"node": 2, "bringup": {"planned_writes": [
            {"index": 0x1800, "sub": 1, "data": "8"}]}}]});
        assert!(
            configured(&bad, 2)
                .unwrap_err()
                .contains("planned_writes[0]")
        );
        assert!(configured(&json!({"finished": false}), 2).is_err());
    }
}
