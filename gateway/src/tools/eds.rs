//! `gateway eds show FILE`: what an EDS or DCF (CiA 306-1) describes, one
//! entry per (index, sub-index), as text or JSON, read by
//! [`protocol::eds`].

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand, ValueEnum};
use protocol::eds::{self, Eds, Entry};

/// `gateway eds …`.
#[derive(Debug, Args)]
pub struct EdsArgs {
    #[command(subcommand)]
    command: EdsCommand,
}

#[derive(Debug, Subcommand)]
enum EdsCommand {
    /// Every object of the file, one line (or one JSON object) per (index, sub-index).
    ///
    /// JSON: an array of objects with `index` and `subindex` (integers), `name`,
    /// `object_type` and `data_type` (CiA 301 codes, integers), `access_type`
    /// (lower case: ro, wo, rw, rwr, rww, const), `default` (as written, `$NODEID`
    /// resolved with --node), `pdo_mapping` (bool), `low_limit` and `high_limit`
    /// (strings or null).
    ///
    /// Example: gateway eds show drive.eds --node 2 --format json
    Show {
        /// The EDS or DCF.
        file: PathBuf,
        /// Resolve `$NODEID` in default values with this node-ID (1..=127).
        #[arg(long, value_parser = super::parse_node)]
        node: Option<u8>,
        /// Output format.
        #[arg(long, value_enum, default_value_t = Format::Text)]
        format: Format,
    },
    /// Check the file: it reads (errors name line, section and key), and what
    /// a checker reports (mandatory objects, object lists, SubNumber, data
    /// types, integer defaults). Exit status 0: no problem; 1: problems, each
    /// on a line; 2: the file does not read.
    ///
    /// Example: gateway eds check drive.eds
    Check {
        /// The EDS or DCF.
        file: PathBuf,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Format {
    Text,
    Json,
}

/// Run `gateway eds`.
pub fn main(a: &EdsArgs) -> anyhow::Result<ExitCode> {
    match &a.command {
        EdsCommand::Show { file, node, format } => {
            let eds = load(file)?;
            let out = match format {
                Format::Json => serde_json::to_string_pretty(&json(&eds, *node))? + "\n",
                Format::Text => text(&eds, *node),
            };
            print!("{out}");
            Ok(ExitCode::SUCCESS)
        }
        EdsCommand::Check { file } => {
            let eds = match load(file) {
                Ok(e) => e,
                Err(e) => {
                    eprintln!("gateway: {e:#}");
                    return Ok(ExitCode::from(2));
                }
            };
            let problems = eds.problems();
            for p in &problems {
                println!("{}: {p}", file.display());
            }
            println!(
                "{}: {} objects, {} entries, {} problems",
                file.display(),
                eds.objects.len(),
                eds.entries().count(),
                problems.len()
            );
            Ok(if problems.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
    }
}

/// Read and parse `file`; errors name it.
pub fn load(file: &std::path::Path) -> anyhow::Result<Eds> {
    let bad = |what: String| crate::exit::BadInput(format!("{}: {what}", file.display()));
    let text = std::fs::read_to_string(file).map_err(|e| bad(format!("cannot read: {e}")))?;
    Ok(eds::parse(&text).map_err(|e| bad(e.to_string()))?)
}

/// A default value with `$NODEID` resolved when `node` is given (as a
/// number in the file's spelling: hexadecimal when it was).
fn default_of(e: &Entry, node: Option<u8>) -> Option<String> {
    let d = e.default.as_deref()?;
    if node.is_some() && d.to_ascii_uppercase().contains("$NODEID") {
        return Some(match eds::parse_number(d, node) {
            Some(v) if d.contains("0x") || d.contains("0X") => format!("{v:#x}"),
            Some(v) => v.to_string(),
            None => d.to_owned(),
        });
    }
    Some(d.to_owned())
}

/// The JSON array of `gateway eds show --format json`.
pub fn json(eds: &Eds, node: Option<u8>) -> serde_json::Value {
    serde_json::Value::Array(
        eds.entries()
            .map(|(index, sub, e)| {
                serde_json::json!({
                    "index": index,
                    "subindex": sub,
                    "name": e.name,
                    "object_type": e.object_type,
                    "data_type": e.data_type,
                    "access_type": e.access_type,
                    "default": default_of(e, node),
                    "pdo_mapping": e.pdo_mapping,
                    "low_limit": e.low_limit,
                    "high_limit": e.high_limit,
                })
            })
            .collect(),
    )
}

/// The text table of `gateway eds show`.
fn text(eds: &Eds, node: Option<u8>) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<9} {:<40} {:>6} {:<6} {:<4} default",
        "object", "name", "type", "access", "pdo"
    );
    for (index, sub, e) in eds.entries() {
        let _ = writeln!(
            s,
            "{:<9} {:<40} {:>#6x} {:<6} {:<4} {}",
            format!("{index:04X}:{sub:02X}"),
            e.name,
            e.data_type,
            e.access_type,
            if e.pdo_mapping { "yes" } else { "" },
            default_of(e, node).unwrap_or_default()
        );
    }
    let _ = writeln!(
        s,
        "{} objects, {} entries",
        eds.objects.len(),
        eds.entries().count()
    );
    s
}
