//! The bus-load part of the report (BENCHMARKS.md, "Bus load"): `summary.json`'s
//! `bus_load` and `fig10_bus_load.svg`.
//!
//! Measured: every frame the gateway sent and received (the link's
//! [`SyncMeter`]), in worst-case bits of bit stuffing
//! ([`protocol::busload::frame_bits_worst_case`]), summed per window of
//! [`WINDOW`] (100 ms) of simulated time (SYNC periods × `bus.sync_period_us`) and
//! divided by the window's bits at `bus.bitrate_bps`. Configured: the budget
//! of [`Config::bus_load`] (SYNC + PDOs per SYNC period + heartbeats).
//!
//! Guarantees: nothing here divides by zero or panics on an empty run; the
//! numbers are worst-case, so the measured load is an upper bound of what
//! the wire carried. Does not do: see the wire (a bus without the gateway's
//! frames, e.g. another master, is not counted); in `--pace fast` the
//! heartbeats come at wall-clock rate, so they weigh less per simulated
//! second than in real time.

use std::time::Duration;

use protocol::busload::{FrameCount, SyncMeter};
use serde_json::{Value, json};

use super::svg::{self, COLOURS, Panel, Series};
use crate::config::{BUS_LOAD_REFUSE, BUS_LOAD_WARN, Config};

/// The window of simulated time the measured load is averaged over.
pub const WINDOW: Duration = Duration::from_millis(100);

/// The bus-load report: the `bus_load` summary object and the figure.
#[derive(Debug)]
pub struct BusReport {
    /// `summary.json`'s `bus_load`.
    pub summary: Value,
    /// `fig10_bus_load.svg`.
    pub svg: String,
}

/// One window of the measured load.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Simulated time at the window's start, s.
    pub start_s: f64,
    /// Its length, s (the last window may be shorter).
    pub length_s: f64,
    /// Frames in it.
    pub frames: u64,
    /// Their worst-case bits.
    pub bits: u64,
    /// bits / (length × bit rate).
    pub load: f64,
}

/// Groups `periods` (one per SYNC, `period` each) into windows of `window`
/// (rounded to whole periods, at least one) at `bitrate_bps`. A last
/// window shorter than half of one joins the window before: the frames
/// after the run's last SYNC (the stop's SDO exchanges) count in the last
/// period, and a window of a few periods would show them as a burst the bus
/// never had.
pub fn windows(
    periods: &[FrameCount],
    period: Duration,
    window: Duration,
    bitrate_bps: u32,
) -> Vec<Window> {
    if period.is_zero() || bitrate_bps == 0 {
        return Vec::new();
    }
    let period_s = period.as_secs_f64();
    let per = ((window.as_secs_f64() / period_s).round() as usize).max(1);
    let mut chunks: Vec<&[FrameCount]> = periods.chunks(per).collect();
    if chunks.len() >= 2 && chunks[chunks.len() - 1].len() * 2 < per {
        let n = chunks.len();
        let start = (n - 2) * per;
        chunks.truncate(n - 2);
        chunks.push(&periods[start..]);
    }
    chunks
        .into_iter()
        .enumerate()
        .map(|(k, c)| {
            let frames = c.iter().map(|p| u64::from(p.frames)).sum();
            let bits: u64 = c.iter().map(|p| u64::from(p.bits)).sum();
            let length_s = c.len() as f64 * period_s;
            Window {
                start_s: (k * per) as f64 * period_s,
                length_s,
                frames,
                bits,
                load: bits as f64 / (length_s * f64::from(bitrate_bps)),
            }
        })
        .collect()
}

/// The bus-load report of a run with `cfg` whose frames `meter` counted.
pub fn report(cfg: &Config, meter: &SyncMeter) -> BusReport {
    let period = cfg.bus.sync_period();
    let period_s = period.as_secs_f64();
    let rate = cfg.bus.bitrate_bps;
    let w = windows(meter.periods(), period, WINDOW, rate);
    let pct = |x: f64| x * 100.0;
    let cycle_bits: u64 = meter.periods().iter().map(|p| u64::from(p.bits)).sum();
    let cycle_frames: u64 = meter.periods().iter().map(|p| u64::from(p.frames)).sum();
    let span_s = meter.periods().len() as f64 * period_s;
    let mean = (span_s > 0.0 && rate > 0).then(|| cycle_bits as f64 / (span_s * f64::from(rate)));
    let peak = w.iter().copied().max_by(|a, b| a.load.total_cmp(&b.load));
    let configured = cfg.bus_load().ok();
    let summary = json!({
        "bitrate_bps": rate,
        "basis": "worst-case bit stuffing of CAN 2.0A frames (Davis et al. 2007), every frame the gateway sent and received",
        "configured": configured.map(|l| json!({
            "frames_per_sync": l.frames_per_sync,
            "sync_cycle_bits_unstuffed": l.sync_cycle_bits_unstuffed,
            "sync_cycle_bits_worst_case": l.sync_cycle_bits_worst_case,
            "sync_period_us": cfg.bus.sync_period_us,
            "heartbeat_producer_ms": cfg.bus.heartbeat_producer_ms,
            "unstuffed_percent": pct(l.unstuffed()),
            "worst_case_percent": pct(l.worst_case()),
            "warn_above_percent": pct(BUS_LOAD_WARN),
            "refused_above_percent": pct(BUS_LOAD_REFUSE),
        })),
        "measured": {
            "window_s": WINDOW.as_secs_f64(),
            "sync_periods": meter.periods().len(),
            "frames": cycle_frames,
            "bits_worst_case": cycle_bits,
            "mean_percent": mean.map(pct),
            "peak_percent": peak.map(|p| pct(p.load)),
            "peak_window_start_s": peak.map(|p| p.start_s),
            "bring_up_frames": meter.before_first_sync().frames,
            "bring_up_bits_worst_case": meter.before_first_sync().bits,
            "sync_periods_not_kept": meter.dropped_periods(),
        },
    });
    let t_end = w.last().map_or(1.0, |x| x.start_s + x.length_s);
    let level = |label: String, y: f64, colour: &'static str| Series {
        label,
        points: vec![(0.0, y), (t_end, y)],
        colour,
    };
    let mut series = vec![Series {
        label: format!("measured ({:.0} ms windows)", WINDOW.as_secs_f64() * 1e3),
        points: w
            .iter()
            .map(|x| (x.start_s + x.length_s, pct(x.load)))
            .collect(),
        colour: COLOURS[0],
    }];
    if let Some(l) = configured {
        series.push(level(
            format!("configured, worst case {:.1} %", pct(l.worst_case())),
            pct(l.worst_case()),
            COLOURS[2],
        ));
        series.push(level(
            format!("configured, unstuffed {:.1} %", pct(l.unstuffed())),
            pct(l.unstuffed()),
            COLOURS[5],
        ));
    }
    series.push(level("warning 60 %".into(), pct(BUS_LOAD_WARN), COLOURS[4]));
    series.push(level(
        "refused 90 %".into(),
        pct(BUS_LOAD_REFUSE),
        COLOURS[1],
    ));
    let svg = svg::figure(
        &format!(
            "Fig. 10 — bus load at {} kbit/s (worst-case bit stuffing)",
            rate / 1000
        ),
        &[Panel {
            title: "every frame sent and received, per window of simulated time".into(),
            x_label: "t [s]".into(),
            y_label: "bus load [%]".into(),
            series,
            equal_axes: false,
            bands: Vec::new(),
        }],
        1000.0,
        380.0,
    );
    BusReport { summary, svg }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{CobId, Frame, NodeId};

    #[test]
    fn windows_average_bits_over_simulated_time() {
        // 2 ms periods of 1000 bits at 1 Mbit/s: 50 %; 0.1 s = 50 periods.
        let p = vec![
            FrameCount {
                frames: 10,
                bits: 1000
            };
            130
        ];
        let (ms2, ms100) = (Duration::from_millis(2), Duration::from_millis(100));
        let w = windows(&p, ms2, ms100, 1_000_000);
        assert_eq!(w.len(), 3);
        assert_eq!(w[0].frames, 500);
        assert!((w[0].load - 0.5).abs() < 1e-12);
        assert!((w[1].start_s - 0.1).abs() < 1e-12);
        // The last window holds 30 periods, still 50 %.
        assert!((w[2].length_s - 0.06).abs() < 1e-12);
        assert!((w[2].load - 0.5).abs() < 1e-12);
        // 110 periods: the last 10 (less than half a window) join the
        // window before, and a burst in the very last period is spread
        // over 60 periods, not 10.
        let mut q = vec![
            FrameCount {
                frames: 10,
                bits: 1000
            };
            110
        ];
        q[109].bits = 11_000;
        let w = windows(&q, ms2, ms100, 1_000_000);
        assert_eq!(w.len(), 2);
        assert!((w[1].length_s - 0.12).abs() < 1e-12);
        assert!((w[1].load - (60.0 * 1000.0 + 10_000.0) / 120_000.0).abs() < 1e-12);
        assert!(windows(&p, Duration::ZERO, ms100, 1_000_000).is_empty());
        assert!(windows(&p, ms2, ms100, 0).is_empty());
        assert!(windows(&[], ms2, ms100, 1_000_000).is_empty());
    }

    #[test]
    fn the_report_of_a_metered_cycle_matches_the_budget_without_heartbeats() {
        let cfg = Config::load(None).unwrap();
        let mut m = SyncMeter::new(CobId::SYNC, 1000);
        let sync = Frame::new(CobId::SYNC, &[]).unwrap();
        // 100 SYNC periods of the configured traffic (4 × TPDO1 8 bytes and
        // RPDO1 6 bytes every SYNC, the event-driven TPDO2 of 8 bytes at its
        // fastest, every 5th SYNC: its 10 ms inhibit time).
        let every =
            (cfg.bus.tpdo2_inhibit().as_micros() / cfg.bus.sync_period().as_micros()) as usize;
        assert_eq!(every, 5);
        for k in 0..100 {
            m.record(&sync);
            for n in 1..=4 {
                let node = NodeId::new(n).unwrap();
                m.record(&Frame::new(CobId::tpdo(1, node), &[0; 8]).unwrap());
                if k % every == 0 {
                    m.record(&Frame::new(CobId::tpdo(2, node), &[0; 8]).unwrap());
                }
                m.record(&Frame::new(CobId::rpdo(1, node), &[0; 6]).unwrap());
            }
        }
        let r = report(&cfg, &m);
        let s = &r.summary;
        let budget = cfg.bus_load().unwrap();
        let heartbeats = 5.0 * 10.0 * 65.0; // the four drives and the gateway
        let expect =
            (budget.bits_per_s_worst_case - heartbeats) / f64::from(cfg.bus.bitrate_bps) * 100.0;
        let mean = s["measured"]["mean_percent"].as_f64().unwrap();
        assert!((mean - expect).abs() < 1e-9, "{mean} vs {expect}");
        assert_eq!(s["measured"]["frames"], 900 + 80);
        assert_eq!(s["configured"]["frames_per_sync"], 9);
        let peak = s["measured"]["peak_percent"].as_f64().unwrap();
        assert!((peak - expect).abs() < 1e-9);
        assert!(r.svg.contains("Fig. 10") && r.svg.contains("<polyline"));
        // An empty run: no numbers, no panic.
        let e = report(&cfg, &SyncMeter::new(CobId::SYNC, 10));
        assert!(e.summary["measured"]["mean_percent"].is_null());
    }
}
