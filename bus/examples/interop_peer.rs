//! The Rust side of the python-can interop test (`scripts/interop.sh`).
//!
//! ```sh
//! cargo run -p bus --example interop_peer -- socketcand://127.0.0.1:PORT/rustpeer
//! ```
//!
//! Opens the bus, prints `READY` on standard output, waits for python's GO
//! frame (0x7E0 "GO"), sends `to_python()`, checks that python sends exactly
//! `from_python()`, answers DONE (0x7E1, data 00 when all matched, 01 when
//! not) and exits non-zero on any mismatch. The frame lists are mirrored in
//! `scripts/interop/socketcand_interop.py`.

use std::io::Write;
use std::process::ExitCode;
use std::time::Duration;

use bus::Bus;
use protocol::{CanId, Frame};

const WAIT: Duration = Duration::from_secs(20);

fn to_python() -> Vec<Frame> {
    let s = CanId::Standard;
    let x = CanId::Extended;
    vec![
        Frame::from_array(s(0x080), []), // SYNC, no data
        Frame::from_array(s(0x181), [0x10, 0x27, 0x00, 0x00, 0xE8, 0x03, 0x00, 0x00]),
        Frame::from_array(s(0x60A), [0x40, 0x08, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00]),
        Frame::from_array(x(0x1ABC_DEF0), [0x01]),
        Frame::from_array(x(0x0000_0123), [0xFF, 0x0A]),
        // python-can's socketcand client skips this (with a warning); its
        // log reader must find it.
        Frame::remote(s(0x701), 1).unwrap_or_else(|_| unreachable!("dlc 1 <= 8")),
        Frame::from_array(s(0x7FF), [0x00; 8]),
        Frame::from_array(s(0x000), [0x01, 0x00]),
    ]
}

fn from_python() -> Vec<Frame> {
    let s = CanId::Standard;
    let x = CanId::Extended;
    vec![
        Frame::from_array(s(0x080), []),
        Frame::from_array(x(0x18FF_0102), [0x0A, 0xFF]),
        Frame::from_array(s(0x581), [0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]),
        Frame::from_array(s(0x00A), [0x05]),
        Frame::from_array(x(0x0000_0001), []),
    ]
}

#[tokio::main]
async fn main() -> ExitCode {
    match run().await {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("interop_peer: {e}");
            ExitCode::from(2)
        }
    }
}

async fn run() -> Result<bool, Box<dyn std::error::Error>> {
    let spec = std::env::args()
        .nth(1)
        .ok_or("usage: interop_peer socketcand://HOST:PORT/CHANNEL")?;
    let mut bus = Bus::open_str(&spec).await?;
    println!("READY");
    std::io::stdout().flush()?;

    let go = Frame::from_array(CanId::Standard(0x7E0), *b"GO");
    loop {
        let r = bus
            .recv_timeout(WAIT)
            .await?
            .ok_or("no GO frame from python within 20 s")?;
        if r.frame == go {
            break;
        }
        eprintln!("interop_peer: ignoring {} before GO", r.frame);
    }
    for f in to_python() {
        bus.send(f).await?;
    }
    let mut ok = true;
    for (i, want) in from_python().into_iter().enumerate() {
        let got = bus
            .recv_timeout(WAIT)
            .await?
            .ok_or_else(|| format!("python frame {i} ({want}) did not arrive within 20 s"))?;
        if got.frame != want {
            eprintln!(
                "interop_peer: MISMATCH python frame {i}: want {want}, got {}",
                got.frame
            );
            ok = false;
        } else {
            eprintln!("interop_peer: from python ok: {}", got.frame);
        }
    }
    let verdict = if ok { 0x00 } else { 0x01 };
    bus.send(Frame::from_array(CanId::Standard(0x7E1), [verdict]))
        .await?;
    // Give the hub the DONE frame before the connection closes.
    tokio::time::sleep(Duration::from_millis(100)).await;
    bus.close().await?;
    Ok(ok)
}
