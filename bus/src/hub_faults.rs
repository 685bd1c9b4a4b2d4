//! Seeded fault injection for the hub ([`crate::hub`]): drop, delay,
//! duplicate or reorder a share of the frames, and cut one client off the bus
//! at a given time (docs/RELIABILITY.md).
//!
//! What it is for: system tests and demonstrations of what the gateway and the
//! drives do when the bus misbehaves, reproducibly: the same seed and the same
//! sequence of frames give the same decisions.
//!
//! Guarantees:
//! - Sans-IO: [`FaultInjector`] takes the time as an argument (time since the
//!   hub started) and answers with the frames to forward now; it owns no
//!   socket and no clock. The hub's router is the thin driver around it.
//! - The decisions for one frame are drawn in a fixed order (cut, drop,
//!   duplicate, delay, reorder) from one seeded generator, so a run is
//!   reproducible as long as the frames arrive in the same order.
//! - A dropped frame reaches nobody and is not logged (the candump log is
//!   what the bus carried); a duplicated frame is forwarded (and logged)
//!   twice; a delayed frame is forwarded `delay` later; a reordered frame is
//!   forwarded after the next frame (or after `delay`, at least 1 ms, if none
//!   comes). Every decision is counted ([`FaultCounters`]).
//! - A cut client keeps its TCP connection (a broken cable, not a closed
//!   socket): from the cut on, nothing it sends is forwarded and nothing is
//!   delivered to it.
//! - With [`FaultConfig::default`] nothing is injected and the hub does not
//!   even build an injector (the fault-free path costs nothing).
//!
//! Does not do: corrupt frame contents, error frames, bus-off; faults per
//! receiving client (a CAN frame reaches every node or none, so decisions are
//! per frame, for all receivers).

use std::collections::VecDeque;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use protocol::{Frame, NodeId};

/// What the hub injects. All shares are probabilities in 0..=1 per frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultConfig {
    /// Seed of the decisions.
    pub seed: u64,
    /// Share of frames dropped.
    pub drop_share: f64,
    /// Share of frames forwarded twice.
    pub duplicate_share: f64,
    /// Share of frames delayed by [`FaultConfig::delay`].
    pub delay_share: f64,
    /// Delay of a delayed frame; also the longest a reordered frame waits for
    /// the next one (at least 1 ms).
    pub delay: Duration,
    /// Share of frames forwarded after the next frame.
    pub reorder_share: f64,
    /// Cut one client off the bus.
    pub cut: Option<Cut>,
}

impl FaultConfig {
    /// Whether anything is injected at all.
    pub fn is_active(&self) -> bool {
        self.drop_share > 0.0
            || self.duplicate_share > 0.0
            || self.delay_share > 0.0
            || self.reorder_share > 0.0
            || self.cut.is_some()
    }

    /// Check that the shares are probabilities.
    pub fn validate(&self) -> Result<(), FaultConfigError> {
        for (name, v) in [
            ("drop", self.drop_share),
            ("duplicate", self.duplicate_share),
            ("delay", self.delay_share),
            ("reorder", self.reorder_share),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(FaultConfigError(format!(
                    "{name} share {v} is not a probability in 0..=1"
                )));
            }
        }
        Ok(())
    }
}

/// Which client a [`Cut`] applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CutTarget {
    /// The n-th accepted TCP connection (1-based).
    Client(u64),
    /// The client that sent the heartbeat or boot-up (COB-ID 0x700 + node,
    /// CiA 301) of this node.
    Node(NodeId),
}

/// Cut a client off the bus `at` after the hub started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cut {
    /// Whom.
    pub target: CutTarget,
    /// When, after the hub started.
    pub at: Duration,
}

/// A fault configuration that does not parse or is out of range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("hub fault injection: {0}")]
pub struct FaultConfigError(pub String);

impl FromStr for Cut {
    type Err = FaultConfigError;

    /// `node:N@T` or `client:N@T`, T a duration (`2s`, `350ms`, `1.5s`).
    fn from_str(s: &str) -> Result<Cut, FaultConfigError> {
        let bad = || FaultConfigError(format!("cut {s:?}: expected node:N@TIME or client:N@TIME"));
        let (who, at) = s.split_once('@').ok_or_else(bad)?;
        let (kind, n) = who.split_once(':').ok_or_else(bad)?;
        let target = match kind {
            "node" => {
                let n: u8 = n.parse().map_err(|_| bad())?;
                CutTarget::Node(
                    NodeId::new(n).map_err(|e| FaultConfigError(format!("cut {s:?}: {e}")))?,
                )
            }
            "client" => CutTarget::Client(n.parse().map_err(|_| bad())?),
            _ => return Err(bad()),
        };
        Ok(Cut {
            target,
            at: parse_duration(at)?,
        })
    }
}

/// Parse `250ms`, `2s`, `1.5s`, `800us` into a [`Duration`].
pub fn parse_duration(s: &str) -> Result<Duration, FaultConfigError> {
    let bad = || FaultConfigError(format!("{s:?} is not a duration like 250ms, 2s or 800us"));
    let (num, scale) = if let Some(n) = s.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = s.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = s.strip_suffix('s') {
        (n, 1.0)
    } else {
        return Err(bad());
    };
    let v: f64 = num.trim().parse().map_err(|_| bad())?;
    Duration::try_from_secs_f64(v * scale).map_err(|_| bad())
}

/// Counters of the injected faults.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultCounters {
    /// Frames dropped on purpose.
    pub dropped: u64,
    /// Extra copies forwarded.
    pub duplicated: u64,
    /// Frames delayed.
    pub delayed: u64,
    /// Frames forwarded after their successor.
    pub reordered: u64,
    /// Frames from a cut client discarded.
    pub cut_discarded: u64,
}

/// A frame on its way through the hub.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pending {
    /// The sending client.
    pub from: u64,
    /// Its channel name.
    pub channel: Arc<str>,
    /// The frame.
    pub frame: Frame,
}

/// The sans-IO injector: feed it every frame and the time; forward what it
/// gives back.
#[derive(Debug)]
pub struct FaultInjector {
    config: FaultConfig,
    rng: SplitMix64,
    /// Delayed frames, in due order (equal delays keep arrival order).
    delayed: VecDeque<(Duration, Pending)>,
    /// A frame waiting for its successor, and its deadline.
    held: Option<(Duration, Pending)>,
    /// The client that the cut applies to, once known.
    cut_client: Option<u64>,
    counters: FaultCounters,
}

impl FaultInjector {
    /// An injector for `config` (see [`FaultConfig::validate`]).
    pub fn new(config: FaultConfig) -> FaultInjector {
        let cut_client = match config.cut.map(|c| c.target) {
            Some(CutTarget::Client(n)) => Some(n),
            _ => None,
        };
        FaultInjector {
            rng: SplitMix64(config.seed),
            config,
            delayed: VecDeque::new(),
            held: None,
            cut_client,
            counters: FaultCounters::default(),
        }
    }

    /// Counters so far.
    pub fn counters(&self) -> FaultCounters {
        self.counters
    }

    /// Whether `client` is cut off at `now`.
    pub fn is_cut(&self, client: u64, now: Duration) -> bool {
        self.cut_client == Some(client) && self.config.cut.is_some_and(|c| now >= c.at)
    }

    /// A frame from a client at `now`; what to forward now goes to `out`, in order.
    pub fn on_frame(&mut self, now: Duration, p: Pending, out: &mut Vec<Pending>) {
        self.learn(&p);
        if self.is_cut(p.from, now) {
            self.counters.cut_discarded += 1;
            return;
        }
        if self.chance(self.config.drop_share) {
            self.counters.dropped += 1;
            return;
        }
        let copies = if self.chance(self.config.duplicate_share) {
            self.counters.duplicated += 1;
            2
        } else {
            1
        };
        if self.chance(self.config.delay_share) {
            self.counters.delayed += 1;
            let due = now + self.config.delay;
            for _ in 0..copies {
                self.delayed.push_back((due, p.clone()));
            }
            return;
        }
        let reorder = self.held.is_none() && self.chance(self.config.reorder_share);
        let previous = self.held.take();
        if reorder {
            self.counters.reordered += 1;
            let hold = self.config.delay.max(Duration::from_millis(1));
            if copies == 2 {
                out.push(p.clone());
            }
            self.held = Some((now + hold, p));
        } else {
            for _ in 0..copies {
                out.push(p.clone());
            }
        }
        // the held frame goes right after its successor
        if let Some((_, h)) = previous {
            out.push(h);
        }
        self.on_timeout(now, out);
    }

    /// Time has passed: release what is due to `out`.
    pub fn on_timeout(&mut self, now: Duration, out: &mut Vec<Pending>) {
        while self.delayed.front().is_some_and(|(due, _)| *due <= now) {
            if let Some((_, p)) = self.delayed.pop_front() {
                out.push(p);
            }
        }
        if self.held.as_ref().is_some_and(|(due, _)| *due <= now)
            && let Some((_, p)) = self.held.take()
        {
            out.push(p);
        }
    }

    /// When [`FaultInjector::on_timeout`] is next due.
    pub fn poll_timeout(&self) -> Option<Duration> {
        let d = self.delayed.front().map(|(due, _)| *due);
        let h = self.held.as_ref().map(|(due, _)| *due);
        match (d, h) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Everything still held, in order (at shutdown).
    pub fn flush(&mut self, out: &mut Vec<Pending>) {
        out.extend(self.delayed.drain(..).map(|(_, p)| p));
        out.extend(self.held.take().map(|(_, p)| p));
    }

    fn learn(&mut self, p: &Pending) {
        if self.cut_client.is_some() {
            return;
        }
        if let Some(Cut {
            target: CutTarget::Node(node),
            ..
        }) = self.config.cut
            && p.frame.standard_id() == Some(0x700 + u16::from(node.get()))
            && !p.frame.is_remote()
        {
            self.cut_client = Some(p.from);
        }
    }

    /// One draw: true with probability `share` (no draw when the share is 0,
    /// so that an unused fault does not shift the others' sequence).
    fn chance(&mut self, share: f64) -> bool {
        if share <= 0.0 {
            return false;
        }
        self.rng.next_f64() < share
    }
}

/// SplitMix64 (Steele, Lea, Flood 2014): small, seeded, good enough for
/// fault decisions; no dependency.
#[derive(Debug, Clone)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

    use super::*;
    use protocol::CanId;

    fn p(from: u64, id: u16, k: u8) -> Pending {
        Pending {
            from,
            channel: "can0".into(),
            frame: Frame::new(CanId::Standard(id), &[k]).unwrap(),
        }
    }

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    fn run(cfg: FaultConfig, n: u8) -> (Vec<u8>, FaultCounters) {
        let mut inj = FaultInjector::new(cfg);
        let mut out = Vec::new();
        for k in 0..n {
            inj.on_frame(ms(u64::from(k)), p(1, 0x181, k), &mut out);
        }
        inj.on_timeout(ms(10_000), &mut out);
        let bytes = out.iter().map(|p| p.frame.data()[0]).collect();
        (bytes, inj.counters())
    }

    #[test]
    fn no_fault_forwards_everything_in_order() {
        let cfg = FaultConfig::default();
        assert!(!cfg.is_active());
        let (got, c) = run(cfg, 200);
        assert_eq!(got, (0..200).collect::<Vec<u8>>());
        assert_eq!(c, FaultCounters::default());
    }

    #[test]
    fn drop_share_is_seeded_and_about_right() {
        let cfg = FaultConfig {
            seed: 3,
            drop_share: 0.25,
            ..FaultConfig::default()
        };
        let (a, ca) = run(cfg.clone(), 200);
        let (b, _) = run(cfg.clone(), 200);
        assert_eq!(a, b, "same seed, same decisions");
        let (c, _) = run(
            FaultConfig {
                seed: 4,
                ..cfg.clone()
            },
            200,
        );
        assert_ne!(a, c, "another seed, other decisions");
        assert_eq!(a.len() as u64 + ca.dropped, 200);
        assert!((25..=75).contains(&ca.dropped), "dropped {}", ca.dropped);
        // what is left keeps its order
        assert!(a.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn duplicates_follow_their_original() {
        let cfg = FaultConfig {
            seed: 1,
            duplicate_share: 1.0,
            ..FaultConfig::default()
        };
        let (got, c) = run(cfg, 3);
        assert_eq!(got, [0, 0, 1, 1, 2, 2]);
        assert_eq!(c.duplicated, 3);
    }

    #[test]
    fn delayed_frames_come_out_when_due() {
        let cfg = FaultConfig {
            seed: 1,
            delay_share: 1.0,
            delay: ms(20),
            ..FaultConfig::default()
        };
        let mut inj = FaultInjector::new(cfg);
        let mut out = Vec::new();
        inj.on_frame(ms(0), p(1, 0x181, 0), &mut out);
        inj.on_frame(ms(5), p(1, 0x181, 1), &mut out);
        assert!(out.is_empty());
        assert_eq!(inj.poll_timeout(), Some(ms(20)));
        inj.on_timeout(ms(19), &mut out);
        assert!(out.is_empty());
        inj.on_timeout(ms(20), &mut out);
        assert_eq!(out.len(), 1);
        inj.on_timeout(ms(25), &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(inj.poll_timeout(), None);
        assert_eq!(inj.counters().delayed, 2);
    }

    #[test]
    fn a_reordered_frame_follows_its_successor_or_its_deadline() {
        let cfg = FaultConfig {
            seed: 1,
            reorder_share: 1.0,
            delay: ms(5),
            ..FaultConfig::default()
        };
        let mut inj = FaultInjector::new(cfg);
        let mut out = Vec::new();
        inj.on_frame(ms(0), p(1, 0x181, 0), &mut out);
        assert!(out.is_empty(), "held for its successor");
        // share 1, but only one is held at a time: 1 goes out, then 0
        inj.on_frame(ms(1), p(2, 0x182, 1), &mut out);
        let got: Vec<u8> = out.iter().map(|p| p.frame.data()[0]).collect();
        assert_eq!(got, [1, 0]);
        // the next one is held and, with no successor, released at its deadline
        out.clear();
        inj.on_frame(ms(2), p(1, 0x181, 2), &mut out);
        assert!(out.is_empty());
        assert_eq!(inj.poll_timeout(), Some(ms(7)));
        inj.on_timeout(ms(7), &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(inj.counters().reordered, 2);
    }

    #[test]
    fn cut_by_node_learns_the_client_from_its_heartbeat() {
        let cfg = FaultConfig {
            cut: Some("node:2@100ms".parse().unwrap()),
            ..FaultConfig::default()
        };
        assert!(cfg.is_active());
        let mut inj = FaultInjector::new(cfg);
        let mut out = Vec::new();
        inj.on_frame(ms(0), p(7, 0x702, 0x05), &mut out);
        inj.on_frame(ms(50), p(7, 0x182, 1), &mut out);
        assert_eq!(out.len(), 2, "before the cut everything passes");
        assert!(!inj.is_cut(7, ms(99)));
        assert!(inj.is_cut(7, ms(100)));
        assert!(!inj.is_cut(8, ms(100)));
        out.clear();
        inj.on_frame(ms(100), p(7, 0x182, 2), &mut out);
        inj.on_frame(ms(101), p(8, 0x080, 3), &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].from, 8);
        assert_eq!(inj.counters().cut_discarded, 1);
    }

    #[test]
    fn cut_by_client_number() {
        let mut inj = FaultInjector::new(FaultConfig {
            cut: Some("client:3@0s".parse().unwrap()),
            ..FaultConfig::default()
        });
        let mut out = Vec::new();
        inj.on_frame(ms(0), p(3, 0x181, 0), &mut out);
        assert!(out.is_empty());
        assert!(inj.is_cut(3, ms(0)));
    }

    #[test]
    fn parsing_and_validation() {
        assert_eq!(parse_duration("250ms").unwrap(), ms(250));
        assert_eq!(parse_duration("1.5s").unwrap(), ms(1500));
        assert_eq!(parse_duration("800us").unwrap(), Duration::from_micros(800));
        for bad in ["", "5", "-1s", "xs", "1e400s", "NaNms"] {
            assert!(parse_duration(bad).is_err(), "{bad:?}");
        }
        for bad in [
            "node:0@1s",
            "node:200@1s",
            "node:1",
            "bus:1@1s",
            "client:x@1s",
        ] {
            assert!(bad.parse::<Cut>().is_err(), "{bad:?}");
        }
        let bad = FaultConfig {
            drop_share: 1.5,
            ..FaultConfig::default()
        };
        assert!(bad.validate().is_err());
        let nan = FaultConfig {
            delay_share: f64::NAN,
            ..FaultConfig::default()
        };
        assert!(nan.validate().is_err());
    }
}
