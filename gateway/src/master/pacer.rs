//! The SYNC clock of `--pace realtime`: a thread of its own that sleeps to
//! each tick with the operating system's high-resolution timer and wakes the
//! cycle loop through a channel.
//!
//! Why not `tokio::time::sleep_until`: tokio's timer wheel has a 1 ms
//! resolution, so at a 2 ms SYNC period the ticks came at 1.5 ms and 2.5 ms
//! alternately (SYNC jitter p50 ≈ 480 µs). `std::thread::sleep`
//! is a `clock_nanosleep` with the kernel's hrtimers (µs, plus the timer
//! slack of 50 µs for an ordinary thread).
//!
//! Guarantees: ticks are at `start + k·period` on the monotonic clock; a
//! late cycle loop gets one pending tick at once and the missed ones are
//! dropped and counted ([`Pacer::skipped`]), never a burst of SYNCs to catch
//! up. The thread ends within one period once the [`Pacer`] is dropped.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::mpsc;

/// A running SYNC clock.
#[derive(Debug)]
pub struct Pacer {
    ticks: mpsc::Receiver<Instant>,
    stop: Arc<AtomicBool>,
    skipped: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Pacer {
    /// Ticks every `period` from now (the first one at once).
    pub fn start(period: Duration) -> std::io::Result<Pacer> {
        let (tx, ticks) = mpsc::channel(1);
        let stop = Arc::new(AtomicBool::new(false));
        let skipped = Arc::new(AtomicU64::new(0));
        let (stop_t, skipped_t) = (stop.clone(), skipped.clone());
        let thread = std::thread::Builder::new()
            .name("sync-pacer".into())
            .spawn(move || {
                let mut next = Instant::now();
                while !stop_t.load(Ordering::Relaxed) {
                    let mut now = Instant::now();
                    while now < next {
                        std::thread::sleep(next - now);
                        now = Instant::now();
                    }
                    // This thread itself late by whole periods (descheduled):
                    // the latest due grid point, the older ones skipped.
                    let behind = (now - next).as_nanos() / period.as_nanos().max(1);
                    if behind > 0 {
                        let k = u32::try_from(behind).unwrap_or(u32::MAX);
                        next += period * k;
                        skipped_t.fetch_add(u64::from(k), Ordering::Relaxed);
                    }
                    match tx.try_send(next) {
                        Ok(()) => {}
                        Err(mpsc::error::TrySendError::Full(_)) => {
                            skipped_t.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(mpsc::error::TrySendError::Closed(_)) => break,
                    }
                    next += period;
                }
            })?;
        Ok(Pacer {
            ticks,
            stop,
            skipped,
            thread: Some(thread),
        })
    }

    /// The next tick's due time, waiting for it.
    pub async fn tick(&mut self) -> Instant {
        // The sender lives as long as the thread, which ends only when the
        // pacer is dropped; a closed channel would be a dead thread: tick on
        // the tokio clock then rather than stall.
        match self.ticks.recv().await {
            Some(t) => t,
            None => Instant::now(),
        }
    }

    /// Ticks dropped because the cycle loop had not taken the previous one.
    pub fn skipped(&self) -> u64 {
        self.skipped.load(Ordering::Relaxed)
    }
}

impl Drop for Pacer {
    fn drop(&mut self) {
        let skipped = self.skipped();
        if skipped > 0 {
            tracing::warn!(
                skipped,
                "realtime: SYNC ticks skipped (a cycle took longer than the SYNC period)"
            );
        }
        self.stop.store(true, Ordering::Relaxed);
        self.ticks.close();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tick times are on the grid `t0 + k·period` and never early; a
    /// consumer that sleeps through three periods gets at most one stale
    /// tick, then the next due one: the missed ticks are skipped and
    /// counted, not sent in a burst.
    #[tokio::test]
    async fn ticks_on_the_grid_and_skips_rather_than_bursts() {
        let period = Duration::from_millis(5);
        let mut p = Pacer::start(period).expect("pacer thread");
        let t0 = p.tick().await;
        let on_grid = |t: Instant| (t - t0).as_nanos().is_multiple_of(period.as_nanos());
        let t1 = p.tick().await;
        assert!(t1 > t0 && on_grid(t1));
        assert!(Instant::now() >= t1, "not early");
        std::thread::sleep(period * 3 + period / 2);
        let woke = Instant::now();
        let late = p.tick().await;
        let after = p.tick().await;
        assert!(on_grid(late) && on_grid(after) && after > late);
        assert!(
            after + period > woke,
            "no burst of overdue ticks: {:?} before the wake-up",
            woke - after
        );
        assert!(p.skipped() >= 1);
        drop(p);
    }
}
