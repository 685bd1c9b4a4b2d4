//! Bench: simulated seconds per wall second of the whole simulated world as
//! processes — `drive-sim up` (hub, plant, four drives) over the socketcand
//! hub — with a dummy master that sends the next SYNC as soon as all four
//! TPDO1s of the previous one are in (docs/ARCHITECTURE.md, "Time model", `--pace fast`).
//!
//! Run (release):
//! `cargo build --release -p drive-sim --bins --examples &&
//!  target/release/examples/bench_world [CYCLES]`
//! (default 5000 cycles of the default 0x1006 = 2 ms; `DRIVE_SIM_BIN` overrides
//! the drive-sim executable, by default the one next to `examples/`).

use bus::Bus;
use protocol::{CanId, Frame};
use std::time::{Duration, Instant};

#[tokio::main(flavor = "current_thread")]
async fn main() -> anyhow::Result<()> {
    let cycles: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(5000);
    let exe = match std::env::var_os("DRIVE_SIM_BIN") {
        Some(p) => std::path::PathBuf::from(p),
        None => {
            let me = std::env::current_exe()?;
            let dir = me
                .parent()
                .and_then(|p| p.parent())
                .ok_or_else(|| anyhow::anyhow!("no target dir"))?;
            dir.join("drive-sim")
        }
    };
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0")?;
        l.local_addr()?.port()
    };
    let bus_spec = format!("socketcand://127.0.0.1:{port}/can0");
    let dir = std::env::temp_dir().join(format!("bench-world-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut up = tokio::process::Command::new(&exe)
        .args([
            "up",
            "--bus",
            &bus_spec,
            "--seed",
            "1",
            "--initial-pose",
            "0,0,0",
        ])
        .arg("--link")
        .arg(dir.join("plant.sock"))
        .arg("--truth")
        .arg(dir.join("truth.csv"))
        .env("RUST_LOG", "warn")
        .kill_on_drop(true)
        .spawn()?;
    // wait for the hub, then join the bus
    let mut bus = None;
    for _ in 0..200 {
        if let Ok(b) = Bus::open_str(&bus_spec).await {
            bus = Some(b);
            break;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    let (tx, mut rx) = bus
        .ok_or_else(|| anyhow::anyhow!("hub did not come up"))?
        .split();
    tokio::time::sleep(Duration::from_millis(300)).await;
    // the drives may have booted before we joined: reset them and wait for four boot-ups
    let f = |id: u16, d: &[u8]| Frame::new(CanId::Standard(id), d);
    tx.send(f(0x000, &[0x81, 0x00])?).await?;
    let mut booted = 0;
    while booted < 4 {
        let r = tokio::time::timeout(Duration::from_secs(20), rx.recv()).await??;
        if r.frame
            .standard_id()
            .is_some_and(|id| (0x701..=0x704).contains(&id))
            && r.frame.data() == [0]
        {
            booted += 1;
        }
    }
    tx.send(f(0x000, &[0x01, 0x00])?).await?;
    let mut t0 = Instant::now();
    let warmup = 20;
    for c in 0..cycles + warmup {
        if c == warmup {
            t0 = Instant::now();
        }
        let cw: u16 = if c < 2 {
            0x06
        } else if c < 4 {
            0x07
        } else {
            0x0F
        };
        for n in 1..=4u16 {
            let mut d = [0u8; 4];
            d[..2].copy_from_slice(&cw.to_le_bytes());
            tx.send(f(0x200 + n, &d)?).await?;
            tx.send(f(0x300 + n, &[0, 0, 0, 0, 0, 0, 10])?).await?;
        }
        tx.send(f(0x080, &[])?).await?;
        let mut seen = 0u8;
        while seen != 0b1111 {
            let r = tokio::time::timeout(Duration::from_secs(10), rx.recv()).await??;
            if let Some(id) = r
                .frame
                .standard_id()
                .filter(|id| (0x181..=0x184).contains(id))
            {
                seen |= 1 << (id - 0x181);
            }
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let sim = cycles as f64 * 0.002;
    println!(
        "bench_world: {cycles} cycles of 2 ms = {sim:.1} simulated s in {wall:.2} wall s: {:.2} simulated s per wall s ({:.0} cycles/s, {:.0} µs per cycle)",
        sim / wall,
        cycles as f64 / wall,
        wall / cycles as f64 * 1e6
    );
    if let Some(pid) = up.id() {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(pid as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
    }
    let _ = tokio::time::timeout(Duration::from_secs(5), up.wait()).await;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
