//! Frames per second through the hub between two clients on loopback.
//!
//! ```sh
//! cargo run --release -p bus --example hub_bench            # 200000 frames
//! cargo run --release -p bus --example hub_bench -- 1000000 # or as many as you like
//! ```
//!
//! An in-process hub on 127.0.0.1 (ephemeral port) and two of this crate's
//! socketcand clients: A sends 8-byte frames with a sequence number as fast
//! as the hub takes them, B receives and checks the order. A keeps at most
//! `WINDOW` frames in flight (fewer than the hub's per-client queue), so the
//! number is the sustained rate without drops. Then A and B ping-pong
//! `ROUND_TRIPS` frames for the round-trip latency.
//!
//! Measured on the 2-core development container (release, other builds
//! running beside it): 273 000 frames/s A->B with no drop; round trip
//! median 42 us, p99 63 us.

use std::sync::Arc;
use std::time::{Duration, Instant};

use bus::hub::{Hub, HubConfig};
use bus::{Bus, BusError};
use protocol::{CanId, Frame};
use tokio::sync::Semaphore;

const WINDOW: usize = 1024;
const ROUND_TRIPS: usize = 2000;

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames: u64 = match std::env::args().nth(1) {
        Some(n) => n.parse()?,
        None => 200_000,
    };
    let hub = Hub::bind(HubConfig {
        listen: "127.0.0.1:0".parse()?,
        client_queue: 4 * WINDOW,
        ..HubConfig::default()
    })
    .await?
    .spawn();
    let spec = format!("socketcand://{}/can0", hub.local_addr());
    let mut a = Bus::open_str(&spec).await?;
    let mut b = Bus::open_str(&spec).await?;

    // Throughput, A -> B.
    let credit = Arc::new(Semaphore::new(WINDOW));
    let b_credit = credit.clone();
    let receiver = tokio::spawn(async move {
        for seq in 0..frames {
            let r = b.recv().await?;
            let got = u64::from_le_bytes(r.frame.data().try_into().unwrap_or_default());
            if got != seq {
                return Err(BusError::Handshake {
                    addr: "bench".into(),
                    reason: format!("frame {got} arrived where {seq} was expected"),
                });
            }
            b_credit.add_permits(1);
        }
        Ok::<Bus, BusError>(b)
    });
    let started = Instant::now();
    for seq in 0..frames {
        credit.acquire().await?.forget();
        a.send(Frame::from_array(CanId::Standard(0x181), seq.to_le_bytes()))
            .await?;
    }
    let mut b = receiver.await??;
    let elapsed = started.elapsed();
    let fps = frames as f64 / elapsed.as_secs_f64();

    // Latency, A -> B -> A.
    let mut rtts = Vec::with_capacity(ROUND_TRIPS);
    for i in 0..ROUND_TRIPS {
        let ping = Frame::from_array(CanId::Standard(0x601), (i as u32).to_le_bytes());
        let t0 = Instant::now();
        a.send(ping).await?;
        let r = b.recv().await?;
        b.send(Frame::new(CanId::Standard(0x581), r.frame.data())?)
            .await?;
        a.recv().await?;
        rtts.push(t0.elapsed());
    }
    rtts.sort();
    let median = rtts[rtts.len() / 2];
    let p99 = rtts[rtts.len() * 99 / 100];

    let stats = hub.shutdown().await?;
    println!(
        "hub_bench: {frames} frames A->B in {:.3} s = {fps:.0} frames/s (dropped {}); \
         round trip A->B->A median {:.1} us, p99 {:.1} us",
        elapsed.as_secs_f64(),
        stats.frames_dropped,
        us(median),
        us(p99),
    );
    Ok(())
}

fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}
