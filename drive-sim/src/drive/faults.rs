//! Fault injection of one simulated drive (docs/RELIABILITY.md): the faults a real servo
//! drive can show, at a chosen time, from the command line
//! (`drive-sim drive --fault SPEC`, `drive-sim up --fault NODE:SPEC`).
//!
//! Time is the drive's simulated time: the sum of the 0x1006 cycle periods of
//! the SYNCs it has processed ([`super::Drive::sim_time`]), so a fault hits
//! the same cycle of a run whatever the pace of the master; a time range
//! `A..B` is drawn uniformly with the seed (`--fault-seed`). The triggers are
//! checked after every SYNC.
//!
//! | spec                    | what the drive does from then on                                  |
//! |-------------------------|-------------------------------------------------------------------|
//! | `crash@T`               | the process exits (non-zero), sockets closed by the kernel        |
//! | `freeze@T`              | stops reading the bus and the plant link, sends nothing, keeps both sockets open |
//! | `emcy@T`, `emcy=CODE@T` | raises a fault with EMCY CODE (default 0x2310 continuous over-current), manufacturer byte 0 = 0xFE (injected); fault reaction as for any fault |
//! | `heartbeat-stop@T`      | no more heartbeats; everything else goes on                        |
//! | `sdo-delay=D`, `sdo-delay=D@T` | every SDO response is sent D late (from T; from the start without @T) |
//! | `count-loss=N@T`        | the encoder loses N counts (N may be negative): position, touch-probe and homing values are N counts short from then on |
//!
//! Does not do: corrupt frames (the hub's injection covers the bus), or the
//! plant's jam (`drive-sim plant --jam`, [`crate::plant`]).

use bus::hub_faults::parse_duration;
use std::str::FromStr;
use std::time::Duration;

/// What happens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// The process exits.
    Crash,
    /// The process stops answering but keeps its sockets.
    Freeze,
    /// A fault with this EMCY error code (CiA 301 / CiA 402 codes).
    Emcy(u16),
    /// The heartbeat producer stops.
    HeartbeatStop,
    /// SDO responses are delayed by this much.
    SdoDelay(Duration),
    /// The encoder loses this many counts.
    CountLoss(i32),
}

/// When, in simulated time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultTime {
    /// From the start.
    Start,
    /// At this simulated time.
    At(Duration),
    /// Uniformly in [lo, hi], drawn with the seed.
    Between(Duration, Duration),
}

/// One fault of a drive, as given on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultSpec {
    /// What.
    pub kind: FaultKind,
    /// When.
    pub time: FaultTime,
}

/// A spec that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("drive fault {spec:?}: {why}")]
pub struct FaultSpecError {
    /// The text.
    pub spec: String,
    /// What was expected.
    pub why: String,
}

impl FromStr for FaultSpec {
    type Err = FaultSpecError;

    fn from_str(s: &str) -> Result<FaultSpec, FaultSpecError> {
        let err = |why: &str| FaultSpecError {
            spec: s.to_owned(),
            why: why.to_owned(),
        };
        let (what, when) = match s.split_once('@') {
            Some((w, t)) => (w, Some(t)),
            None => (s, None),
        };
        let (name, value) = match what.split_once('=') {
            Some((n, v)) => (n, Some(v)),
            None => (what, None),
        };
        let kind = match (name, value) {
            ("crash", None) => FaultKind::Crash,
            ("freeze", None) => FaultKind::Freeze,
            ("heartbeat-stop", None) => FaultKind::HeartbeatStop,
            ("emcy", None) => FaultKind::Emcy(0x2310),
            ("emcy", Some(v)) => {
                let code = v
                    .strip_prefix("0x")
                    .map_or_else(|| v.parse::<u16>(), |h| u16::from_str_radix(h, 16))
                    .map_err(|_| err("emcy=CODE: CODE is 0x0000..0xFFFF"))?;
                if code == 0 {
                    return Err(err("emcy=0 is the error-reset EMCY, not a fault"));
                }
                FaultKind::Emcy(code)
            }
            ("count-loss", Some(v)) => {
                let n: i32 = v
                    .parse()
                    .map_err(|_| err("count-loss=N: N is a whole number of counts"))?;
                if n == 0 {
                    return Err(err("count-loss=0 loses nothing"));
                }
                FaultKind::CountLoss(n)
            }
            ("sdo-delay", Some(v)) => {
                FaultKind::SdoDelay(parse_duration(v).map_err(|e| err(&e.to_string()))?)
            }
            _ => {
                return Err(err(
                    "expected crash@T, freeze@T, emcy[=CODE]@T, heartbeat-stop@T, count-loss=N@T or sdo-delay=D[@T]",
                ));
            }
        };
        let time = match when {
            None if matches!(kind, FaultKind::SdoDelay(_)) => FaultTime::Start,
            None => return Err(err("needs @TIME (simulated time, e.g. @1.5s)")),
            Some(t) => match t.split_once("..") {
                Some((a, b)) => {
                    let a = parse_duration(a).map_err(|e| err(&e.to_string()))?;
                    let b = parse_duration(b).map_err(|e| err(&e.to_string()))?;
                    if b < a {
                        return Err(err("time range A..B with B < A"));
                    }
                    FaultTime::Between(a, b)
                }
                None => FaultTime::At(parse_duration(t).map_err(|e| err(&e.to_string()))?),
            },
        };
        Ok(FaultSpec { kind, time })
    }
}

/// The faults of one drive with their times resolved.
#[derive(Debug, Clone, Default)]
pub struct FaultPlan {
    pending: Vec<(Duration, FaultKind)>,
}

impl FaultPlan {
    /// Resolve `specs` with `seed` (ranges drawn in the order given).
    pub fn new(specs: &[FaultSpec], seed: u64) -> FaultPlan {
        let mut state = seed;
        let mut pending: Vec<(Duration, FaultKind)> = specs
            .iter()
            .map(|s| {
                let at = match s.time {
                    FaultTime::Start => Duration::ZERO,
                    FaultTime::At(t) => t,
                    FaultTime::Between(a, b) => {
                        let u = splitmix(&mut state);
                        let span = (b - a).as_nanos() as f64;
                        a + Duration::from_nanos((u * span) as u64)
                    }
                };
                (at, s.kind)
            })
            .collect();
        pending.sort_by_key(|(t, _)| *t);
        FaultPlan { pending }
    }

    /// Whether no fault is left.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// The faults due at simulated time `t`, each once, in time order.
    pub fn due(&mut self, t: Duration) -> Vec<FaultKind> {
        let n = self.pending.iter().take_while(|(at, _)| *at <= t).count();
        self.pending.drain(..n).map(|(_, k)| k).collect()
    }

    /// Whether a crash is planned (for `up`, which then does not tear the
    /// world down when this drive exits).
    pub fn has_crash(&self) -> bool {
        self.pending.iter().any(|(_, k)| *k == FaultKind::Crash)
    }
}

/// SplitMix64 mapped to [0, 1).
fn splitmix(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn specs_parse() {
        let p = |s: &str| s.parse::<FaultSpec>().unwrap();
        assert_eq!(
            p("crash@1.5s"),
            FaultSpec {
                kind: FaultKind::Crash,
                time: FaultTime::At(ms(1500))
            }
        );
        assert_eq!(p("emcy@10ms").kind, FaultKind::Emcy(0x2310));
        assert_eq!(p("emcy=0x4310@1s").kind, FaultKind::Emcy(0x4310));
        assert_eq!(p("emcy=4096@1s").kind, FaultKind::Emcy(0x1000));
        assert_eq!(p("heartbeat-stop@2s").kind, FaultKind::HeartbeatStop);
        assert_eq!(p("count-loss=-40@3s").kind, FaultKind::CountLoss(-40));
        assert!("count-loss=0@3s".parse::<FaultSpec>().is_err());
        assert!("count-loss=x@3s".parse::<FaultSpec>().is_err());
        assert!("count-loss=40".parse::<FaultSpec>().is_err());
        assert_eq!(
            p("freeze@100ms..300ms").time,
            FaultTime::Between(ms(100), ms(300))
        );
        let d = p("sdo-delay=400ms");
        assert_eq!(d.kind, FaultKind::SdoDelay(ms(400)));
        assert_eq!(d.time, FaultTime::Start);
        assert_eq!(p("sdo-delay=5ms@1s").time, FaultTime::At(ms(1000)));
        for bad in [
            "crash",
            "crash@",
            "crash@5",
            "boom@1s",
            "emcy=0@1s",
            "emcy=0x1FFFF@1s",
            "sdo-delay@1s",
            "freeze@3s..1s",
            "crash=1@1s",
        ] {
            assert!(bad.parse::<FaultSpec>().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn plan_fires_each_fault_once_in_time_order() {
        let specs: Vec<FaultSpec> = ["heartbeat-stop@300ms", "emcy@100ms", "sdo-delay=1ms"]
            .iter()
            .map(|s| s.parse().unwrap())
            .collect();
        let mut plan = FaultPlan::new(&specs, 0);
        assert!(!plan.has_crash());
        assert_eq!(plan.due(Duration::ZERO), [FaultKind::SdoDelay(ms(1))]);
        assert!(plan.due(ms(99)).is_empty());
        assert_eq!(
            plan.due(ms(500)),
            [FaultKind::Emcy(0x2310), FaultKind::HeartbeatStop]
        );
        assert!(plan.due(ms(900)).is_empty());
        assert!(plan.is_empty());
    }

    #[test]
    fn ranges_are_seeded() {
        let specs = ["crash@1s..2s".parse::<FaultSpec>().unwrap()];
        let at = |seed| {
            let mut p = FaultPlan::new(&specs, seed);
            assert!(p.has_crash());
            (0..=2000u64).find(|t| !p.due(ms(*t)).is_empty()).unwrap()
        };
        assert_eq!(at(1), at(1));
        let times: Vec<u64> = (0..20).map(at).collect();
        assert!(times.iter().all(|t| (1000..=2000).contains(t)), "{times:?}");
        assert!(times.iter().any(|t| *t != times[0]), "seed changes it");
    }
}
