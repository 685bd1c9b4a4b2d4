//! `report.html` again for a report directory written earlier, with the
//! current page layout:
//!
//! ```sh
//! cargo run -p gateway --example report_page -- out/demo
//! ```
//!
//! It reads `summary.json` and the figures in the directory and writes
//! `report.html` there (gateway/src/report/mod.rs, `page_from_dir`).

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let Some(dir) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("usage: report_page DIR (a report directory with summary.json)");
        return ExitCode::from(2);
    };
    let page = match gateway::report::page_from_dir(&dir) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("report_page: {e:#}");
            return ExitCode::from(2);
        }
    };
    let out = dir.join("report.html");
    if let Err(e) = std::fs::write(&out, page) {
        eprintln!("report_page: {}: {e}", out.display());
        return ExitCode::FAILURE;
    }
    println!("{}", out.display());
    ExitCode::SUCCESS
}
