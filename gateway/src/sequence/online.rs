//! On-line identification during work (paper §3.2, last paragraph): the
//! robot's redundant leg measurements taken from what it does anyway —
//! homing, calibration, the backward verification, the tracking's dwells
//! and slow stretches — instead of a dedicated excitation run, and the
//! geometry solved from them by `robot::identify` with the same gauge and
//! the same report of unobservable directions.
//!
//! **Selection rule** ([`OnlineRecords::observe`]): a record is the mean of
//! the four calibrated leg lengths over a window of consecutive cycles
//! (`window_s`, by default one cycle) in which every leg is slower than
//! `speed_max_m_per_s` (0x606C). The four positions of one cycle are sampled
//! at the same SYNC (synchronous TPDOs, CiA 301 §7.2.2), so they describe
//! one pose even in motion; the speed limit bounds what the drives' own
//! sampling jitter can make of it (0.1 m/s × 1 µs = 0.1 µm) and keeps out
//! the fast, dynamic stretches. A record is kept
//! only if it is at least `min_separation_m` (largest leg difference) from
//! every record kept before, so that a dwell gives one record, not hundreds,
//! and at most `max_records` are kept. Samples before the calibration is
//! known (homing, the calibration moves) are held as counts and turned into
//! lengths once it is ([`OnlineRecords::calibrated`]).
//!
//! **Guard against bad data** ([`identify`]): every record's consistency
//! residual — the misfit of its redundant equation, the residual of the
//! direct kinematics of its four lengths — is computed with a reference
//! geometry (the persisted one of an earlier run when there is one, else a
//! first fit of all records, refitted without the worst until all fit); a
//! record above `residual_max_m` is rejected and counted. Without a previous
//! estimate a block of records with the same error in one leg (a count
//! loss) can be absorbed by the fit — the anchors shift to explain it — so
//! the second guard matters: a geometry whose anchors move more than
//! `max_change_m` from the previous one (the nominal one on a first run) is
//! reported and held: it is not persisted without `--accept-geometry`.
//!
//! **Incremental**: the estimate is solved again over the first n records
//! for growing n ([`OnlineOutcome::history`]: how far each estimate's anchors
//! are from the final one); records persisted by earlier runs come first,
//! so the estimate keeps converging over runs.
//!
//! After a recovery (`--recover`: fault reset and the plan again from
//! homing) the collector starts afresh: the records before the fault are
//! not kept.
//!
//! No I/O and no clock: the sequencer feeds the cycles, the master persists.
//! The controllers do not switch to the estimate within a run: it takes
//! effect at the next run (`--geometry` or `[identification.online]
//! persist`), at rest, never mid-segment.

use nalgebra::{Vector3, Vector4};

use super::identification::IdentificationRecord;
use super::{DRIVES, Inputs};
use crate::sequence::calibration::CalibrationResult;

/// `[identification.online]`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnlineConfig {
    /// Every leg slower than this during a record's window, m/s.
    pub speed_max_m_per_s: f64,
    /// A record's window, s.
    pub window_s: f64,
    /// A new record differs from every kept one by at least this in one leg, m.
    pub min_separation_m: f64,
    /// At most this many records per run.
    pub max_records: usize,
    /// At most this many records persisted: the newest (a window over the
    /// runs, so that the solve stays bounded and old data age out).
    pub persist_max_records: usize,
    /// A record whose consistency residual exceeds this is rejected, m.
    pub residual_max_m: f64,
    /// A geometry whose anchors move more than this from the previous one is
    /// held (not persisted without `--accept-geometry`), m.
    pub max_change_m: f64,
    /// Directions the records' own poses observe less than this fraction of
    /// the best-observed one stay at nominal (robot::IdentifyOptions::
    /// data_observability_tolerance): normal work may not vary φ enough to
    /// see every direction the excitation run sees.
    pub data_observability_tolerance: f64,
    /// Where the estimate and its records persist between runs (relative to
    /// the configuration file's folder); absent: not persisted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub persist: Option<std::path::PathBuf>,
}

impl Default for OnlineConfig {
    fn default() -> Self {
        OnlineConfig {
            speed_max_m_per_s: 0.1,
            window_s: 0.002,
            min_separation_m: 0.002,
            max_records: 400,
            persist_max_records: 2000,
            residual_max_m: 100e-6,
            max_change_m: 0.002,
            data_observability_tolerance: 1e-3,
            persist: None,
        }
    }
}

impl OnlineConfig {
    /// The field and why, for a value that cannot work.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        for (f, v) in [
            ("speed_max_m_per_s", self.speed_max_m_per_s),
            ("window_s", self.window_s),
            ("min_separation_m", self.min_separation_m),
            ("residual_max_m", self.residual_max_m),
            ("max_change_m", self.max_change_m),
            (
                "data_observability_tolerance",
                self.data_observability_tolerance,
            ),
        ] {
            // a share of the best-observed direction: 1 or more keeps none
            let most = if f == "data_observability_tolerance" {
                0.5
            } else {
                1e3
            };
            if !positive(v) || v > most {
                return Err((f, format!("{v}: expected a finite number > 0")));
            }
        }
        if self.persist_max_records < self.max_records {
            return Err((
                "persist_max_records",
                format!(
                    "{}: at least max_records = {}",
                    self.persist_max_records, self.max_records
                ),
            ));
        }
        if self.max_records < 13 {
            return Err((
                "max_records",
                format!(
                    "{}: at least 13 (the identification's unknowns + 1)",
                    self.max_records
                ),
            ));
        }
        Ok(())
    }
}

/// A record from an earlier run (its cycle belongs to that run's clock).
pub const EARLIER_RUN: u64 = u64::MAX;

/// The records of one run, selected from every cycle (see the module doc).
#[derive(Debug, Clone)]
pub struct OnlineRecords {
    cfg: OnlineConfig,
    m_per_count: f64,
    window_cycles: usize,
    model: Option<robot::Mechanism>,
    pending: Vec<(u64, [i32; DRIVES], [i32; DRIVES])>,
    calibration: Option<CalibrationResult>,
    window: Vec<(u64, Vector4<f64>)>,
    records: Vec<IdentificationRecord>,
    /// Windows that were slow but too close to a kept record.
    pub duplicates: u64,
}

impl OnlineRecords {
    /// A collector for cycles of `dt_s` with encoders of `m_per_count`;
    /// `model` (the nominal robot) gives each record its initial pose guess.
    pub fn new(
        cfg: &OnlineConfig,
        dt_s: f64,
        m_per_count: f64,
        model: Option<robot::Mechanism>,
    ) -> Self {
        OnlineRecords {
            cfg: cfg.clone(),
            m_per_count,
            window_cycles: ((cfg.window_s / dt_s).round() as usize).max(1),
            model,
            pending: Vec::new(),
            calibration: None,
            window: Vec::new(),
            records: Vec::new(),
            duplicates: 0,
        }
    }

    /// One cycle's measurements.
    pub fn observe(&mut self, inp: &Inputs) {
        let counts = inp.drives.map(|d| d.position_counts);
        let speeds = inp.drives.map(|d| d.velocity_counts_per_s);
        if self.calibration.is_none() {
            // before calibration: kept as counts (a run's homing and
            // calibration are some tens of thousands of cycles at most)
            if self.pending.len() < 1_000_000 {
                self.pending.push((inp.cycle, counts, speeds));
            }
            return;
        }
        self.take(inp.cycle, counts, speeds);
    }

    /// The calibration is known: the held cycles become lengths.
    pub fn calibrated(&mut self, cal: &CalibrationResult) {
        self.calibration = Some(cal.clone());
        for (cycle, counts, speeds) in std::mem::take(&mut self.pending) {
            self.take(cycle, counts, speeds);
        }
        self.window.clear();
    }

    fn take(&mut self, cycle: u64, counts: [i32; DRIVES], speeds: [i32; DRIVES]) {
        let Some(cal) = &self.calibration else { return };
        let slow = speeds
            .iter()
            .all(|v| (f64::from(*v) * self.m_per_count).abs() < self.cfg.speed_max_m_per_s);
        if !slow || self.records.len() >= self.cfg.max_records {
            self.window.clear();
            return;
        }
        self.window
            .push((cycle, cal.lengths_m(&counts.map(f64::from))));
        if self.window.len() < self.window_cycles {
            return;
        }
        let n = self.window.len() as f64;
        let mean = self.window.iter().map(|(_, l)| l).sum::<Vector4<f64>>() / n;
        let spread = self
            .window
            .iter()
            .map(|(_, l)| (l - mean).amax())
            .fold(0.0, f64::max);
        // the record's cycle is the window's middle one (the truth compares there)
        let mid = self.window[self.window.len() / 2].0;
        self.window.clear();
        if self
            .records
            .iter()
            .any(|r| (r.lengths_m - mean).amax() < self.cfg.min_separation_m)
        {
            self.duplicates += 1;
            return;
        }
        let target = self.model.as_ref().map_or_else(Vector3::zeros, |m| {
            m.direct_kinematics(&mean, &m.home(), &robot::DkOptions::default())
                .q
        });
        self.records.push(IdentificationRecord {
            target,
            lengths_m: mean,
            spread_m: spread,
            cycle: mid,
        });
    }

    /// The records kept so far, in time order.
    pub fn records(&self) -> &[IdentificationRecord] {
        &self.records
    }
}

/// One point of the convergence over the records.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct HistoryPoint {
    /// Records used (the first n).
    pub records: usize,
    /// RMS distance of this estimate's eight anchors from the final one's, mm.
    pub anchor_change_rms_mm: f64,
    /// Residual RMS of this estimate's fit, µm.
    pub residual_rms_um: f64,
}

/// What the on-line identification made of the records.
#[derive(Debug, Clone, PartialEq)]
pub struct OnlineOutcome {
    /// The identification from the records kept, when it succeeded.
    pub identification: Option<robot::Identification>,
    /// Why not, with its numbers.
    pub error: Option<String>,
    /// The records it was solved from (earlier runs' first), in the order of
    /// `identification.poses`.
    pub used: Vec<IdentificationRecord>,
    /// Records of this run offered.
    pub this_run: usize,
    /// Records of earlier runs offered.
    pub earlier: usize,
    /// Records rejected by the consistency test, with their residuals, µm.
    pub rejected: Vec<(u64, f64)>,
    /// The estimate over the first n records.
    pub history: Vec<HistoryPoint>,
    /// Largest anchor move from the previous geometry (the nominal one on a
    /// first run), mm.
    pub change_mm: Option<f64>,
    /// Set when the estimate is held (moved too far): why.
    pub held: Option<String>,
    /// Where the estimate was persisted, when it was.
    pub persisted: Option<String>,
    /// Why it could not be persisted, when that failed.
    pub persist_error: Option<String>,
}

/// The geometry from `earlier` (records persisted by earlier runs) and
/// `records` (this run's), each record's consistency checked against
/// `previous` (the persisted geometry) or a first fit (see the module doc).
pub fn identify(
    nominal: &robot::Geometry,
    previous: Option<&robot::Geometry>,
    earlier: &[IdentificationRecord],
    records: &[IdentificationRecord],
    cfg: &OnlineConfig,
) -> OnlineOutcome {
    let opts = robot::IdentifyOptions {
        data_observability_tolerance: cfg.data_observability_tolerance,
        ..robot::IdentifyOptions::default()
    };
    // The rejection passes fit data that may hold the bad records: their
    // residual must not refuse the fit that is to find them.
    let lenient = robot::IdentifyOptions {
        max_residual_rms_m: f64::INFINITY,
        ..opts
    };
    let mut all: Vec<IdentificationRecord> = earlier.to_vec();
    all.extend_from_slice(records);
    let mut out = OnlineOutcome {
        identification: None,
        error: None,
        used: Vec::new(),
        this_run: records.len(),
        earlier: earlier.len(),
        rejected: Vec::new(),
        history: Vec::new(),
        change_mm: None,
        held: None,
        persisted: None,
        persist_error: None,
    };
    let solve_with = |rs: &[IdentificationRecord], o: &robot::IdentifyOptions| {
        let data: Vec<robot::LegSample> = rs
            .iter()
            .map(|r| robot::LegSample {
                lengths_m: r.lengths_m.into(),
            })
            .collect();
        robot::identify(nominal, &data, o)
    };
    let solve = |rs: &[IdentificationRecord]| solve_with(rs, &opts);
    let mut kept = all.clone();
    // With a previous estimate, one test against it decides. Without one, a
    // first fit over every record absorbs part of a bad block of records:
    // the worst ones (above the limit and above half the largest residual)
    // go, the rest is fitted again, until every residual is within the
    // limit (ten passes at most, each fit a few milliseconds).
    for _pass in 0..10 {
        let geometry = match previous {
            Some(g) => g.clone(),
            None => match solve_with(&kept, &lenient) {
                Ok(id) => id.geometry,
                Err(e) => {
                    out.error = Some(e.to_string());
                    out.used = kept;
                    return out;
                }
            },
        };
        let residuals = consistency(&geometry, &kept);
        let worst = residuals
            .iter()
            .map(|r| r.unwrap_or(f64::INFINITY))
            .fold(0.0, f64::max);
        if worst <= cfg.residual_max_m {
            break;
        }
        let cut = if previous.is_some() {
            cfg.residual_max_m
        } else {
            cfg.residual_max_m.max(0.5 * worst)
        };
        let mut next = Vec::with_capacity(kept.len());
        for (r, res) in kept.iter().zip(&residuals) {
            match res {
                Some(m) if *m <= cut => next.push(*r),
                Some(m) => out.rejected.push((r.cycle, m * 1e6)),
                None => out.rejected.push((r.cycle, f64::INFINITY)),
            }
        }
        kept = next;
        if previous.is_some() {
            break;
        }
    }
    match solve(&kept) {
        Ok(id) => {
            // convergence: the first n records for growing n
            let min = 13usize;
            let steps = 8usize;
            for k in 1..=steps {
                let n = (kept.len() * k / steps).max(min.min(kept.len()));
                if n < min || out.history.last().is_some_and(|h| h.records >= n) {
                    continue;
                }
                if let Ok(part) = solve(&kept[..n]) {
                    out.history.push(HistoryPoint {
                        records: n,
                        anchor_change_rms_mm: anchor_distance_rms_m(&part.geometry, &id.geometry)
                            * 1e3,
                        residual_rms_um: part.residual_rms_m * 1e6,
                    });
                }
            }
            {
                let p = previous.unwrap_or(nominal);
                let change = anchor_distance_max_m(p, &id.geometry);
                out.change_mm = Some(change * 1e3);
                if change > cfg.max_change_m {
                    out.held = Some(format!(
                        "the anchors moved {:.3} mm from the previous geometry (the nominal one \
                         on a first run), more than \
                         identification.online.max_change_m = {:.3} mm: held, not persisted \
                         (repeat with --accept-geometry to use it)",
                        change * 1e3,
                        cfg.max_change_m * 1e3
                    ));
                }
            }
            out.identification = Some(id);
        }
        Err(e) => out.error = Some(e.to_string()),
    }
    out.used = kept;
    out
}

/// Each record's consistency residual under `g`: the norm of the direct
/// kinematics' leg residual (the misfit of the redundant equation), m;
/// `None` when the direct kinematics does not converge.
fn consistency(g: &robot::Geometry, records: &[IdentificationRecord]) -> Vec<Option<f64>> {
    let Ok(m) = robot::Mechanism::new(robot::RobotParams {
        geometry: g.clone(),
        dynamics: robot::Dynamics::default(),
    }) else {
        return vec![None; records.len()];
    };
    records
        .iter()
        .map(|r| {
            let s = m.direct_kinematics(&r.lengths_m, &r.target, &robot::DkOptions::default());
            (s.status == robot::DkStatus::Converged).then(|| s.residual_m.norm())
        })
        .collect()
}

fn anchor_pairs(a: &robot::Geometry, b: &robot::Geometry) -> Vec<f64> {
    (0..DRIVES)
        .flat_map(|i| {
            [
                (a.base_anchors_m[i][0] - b.base_anchors_m[i][0])
                    .hypot(a.base_anchors_m[i][1] - b.base_anchors_m[i][1]),
                (a.platform_anchors_m[i][0] - b.platform_anchors_m[i][0])
                    .hypot(a.platform_anchors_m[i][1] - b.platform_anchors_m[i][1]),
            ]
        })
        .collect()
}

/// RMS distance of the eight anchors of two geometries, m.
pub fn anchor_distance_rms_m(a: &robot::Geometry, b: &robot::Geometry) -> f64 {
    let d = anchor_pairs(a, b);
    (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt()
}

/// Largest distance of an anchor of two geometries, m.
pub fn anchor_distance_max_m(a: &robot::Geometry, b: &robot::Geometry) -> f64 {
    anchor_pairs(a, b).into_iter().fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::DriveSample;

    fn inputs(cycle: u64, counts: [i32; DRIVES], speed: i32) -> Inputs {
        Inputs {
            cycle,
            drives: counts.map(|c| DriveSample {
                position_counts: c,
                velocity_counts_per_s: speed,
                ..DriveSample::default()
            }),
        }
    }

    #[test]
    fn records_come_from_slow_windows_apart_from_each_other() {
        let cfg = OnlineConfig {
            window_s: 0.01,
            min_separation_m: 0.002,
            ..OnlineConfig::default()
        };
        // 1 µm per count: 2 mm/s is 2000 counts/s
        let mut c = OnlineRecords::new(&cfg, 0.002, 1e-6, None);
        // lengths 0.5 m + counts µm
        let mut cal = CalibrationResult {
            m_per_count: 1e-6,
            ..CalibrationResult::default()
        };
        for d in &mut cal.drives {
            d.offset_counts = 500_000.0;
        }
        // before calibration: held
        for k in 0..5 {
            c.observe(&inputs(k, [0; DRIVES], 0));
        }
        assert!(c.records().is_empty());
        c.calibrated(&cal);
        assert_eq!(c.records().len(), 1, "the held window");
        assert_eq!(c.records()[0].cycle, 2);
        // a dwell at the same place: no second record
        for k in 5..20 {
            c.observe(&inputs(k, [10; DRIVES], 0));
        }
        assert_eq!((c.records().len(), c.duplicates), (1, 3));
        // moving fast: nothing, even far away
        for k in 20..40 {
            c.observe(&inputs(k, [5000; DRIVES], 200_000));
        }
        assert_eq!(c.records().len(), 1);
        // slow again, 5 mm away: a record; its lengths the mean of the window
        for (k, x) in (40..45).zip([5000, 5001, 5002, 5003, 5004]) {
            c.observe(&inputs(k, [x, 5000, 5000, 5000], 1000));
        }
        assert_eq!(c.records().len(), 2);
        let r = c.records()[1];
        assert!((r.lengths_m[0] - (0.5 + 5002e-6)).abs() < 1e-12, "{r:?}");
        assert!((r.spread_m - 2e-6).abs() < 1e-12, "{r:?}");
    }

    #[test]
    fn a_bad_config_names_its_field() {
        let bad = OnlineConfig {
            window_s: 0.0,
            ..OnlineConfig::default()
        };
        assert_eq!(bad.check().unwrap_err().0, "window_s");
        let bad = OnlineConfig {
            max_records: 3,
            ..OnlineConfig::default()
        };
        assert_eq!(bad.check().unwrap_err().0, "max_records");
    }
}

/// The on-line identification kept between runs: the estimate (a
/// `[robot.geometry]` table, which `--geometry` reads too) and the records
/// it was solved from. Text only: the master reads and writes the file.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Persisted {
    /// `[robot.geometry]`.
    pub robot: PersistedRobot,
    /// `[online]`.
    pub online: PersistedOnline,
}

/// `[robot]` of [`Persisted`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersistedRobot {
    /// The estimate.
    pub geometry: robot::Geometry,
}

/// `[online]` of [`Persisted`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersistedOnline {
    /// Runs that contributed.
    pub runs: u32,
    /// The records, oldest first.
    pub records: Vec<PersistedRecord>,
}

/// One record of [`PersistedOnline`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersistedRecord {
    /// Calibrated leg lengths, m.
    pub lengths_m: [f64; DRIVES],
    /// The pose guess (x, y, φ).
    pub target: [f64; 3],
    /// Spread over its window, m.
    pub spread_m: f64,
}

impl Persisted {
    /// What to keep after a run: `geometry` solved from `used`, of which
    /// the newest `max_records`.
    pub fn new(
        geometry: &robot::Geometry,
        used: &[IdentificationRecord],
        runs: u32,
        max_records: usize,
    ) -> Self {
        let used = &used[used.len().saturating_sub(max_records)..];
        Persisted {
            robot: PersistedRobot {
                geometry: geometry.clone(),
            },
            online: PersistedOnline {
                runs,
                records: used
                    .iter()
                    .map(|r| PersistedRecord {
                        lengths_m: r.lengths_m.into(),
                        target: r.target.into(),
                        spread_m: r.spread_m,
                    })
                    .collect(),
            },
        }
    }

    /// The records as a run's, marked as an earlier run's ([`EARLIER_RUN`]).
    pub fn records(&self) -> Vec<IdentificationRecord> {
        self.online
            .records
            .iter()
            .map(|r| IdentificationRecord {
                target: Vector3::from(r.target),
                lengths_m: Vector4::from(r.lengths_m),
                spread_m: r.spread_m,
                cycle: EARLIER_RUN,
            })
            .collect()
    }

    /// The TOML text.
    pub fn to_toml(&self) -> Result<String, String> {
        toml::to_string(self)
            .map(|t| {
                format!(
                    "# The on-line identification's estimate and its records \
                     (gateway run --identify=online); --geometry reads it.\n{t}"
                )
            })
            .map_err(|e| e.to_string())
    }

    /// Read the TOML text; the error says what does not read.
    pub fn from_toml(text: &str) -> Result<Persisted, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod identify_tests {
    use super::*;

    /// Records of the true robot of seed 3 at poses over the workspace.
    fn world() -> (robot::Geometry, robot::Geometry, Vec<IdentificationRecord>) {
        let nominal = robot::RobotParams::default();
        let truth = nominal.perturbed(3, &robot::Perturbation::default());
        let m = robot::Mechanism::new(truth.clone()).unwrap();
        let w = &nominal.geometry.workspace;
        let mut records = Vec::new();
        for k in 0..40u32 {
            let f = |r: [f64; 2], s: f64| r[0] + (r[1] - r[0]) * (0.1 + 0.8 * s);
            let s = f64::from(k) / 40.0;
            let q = Vector3::new(
                f(w.x_range_m, (s * 7.0).fract()),
                f(w.y_range_m, (s * 3.0).fract()),
                f(w.phi_range_rad, (s * 5.0).fract()),
            );
            records.push(IdentificationRecord {
                target: q,
                lengths_m: m.leg_lengths(&q),
                spread_m: 0.0,
                cycle: u64::from(k),
            });
        }
        (nominal.geometry, truth.geometry, records)
    }

    #[test]
    fn a_corrupted_record_is_rejected_and_the_rest_identify_the_geometry() {
        let (nominal, truth, mut records) = world();
        // one leg 2 mm short in records 30..: a count loss mid-run
        for r in &mut records[30..] {
            r.lengths_m[1] -= 0.002;
        }
        let cfg = OnlineConfig::default();
        let o = identify(&nominal, Some(&truth), &[], &records, &cfg);
        assert_eq!(o.rejected.len(), 10, "{:?}", o.rejected);
        assert!(
            o.rejected.iter().all(|(c, um)| *c >= 30 && *um > 100.0),
            "{:?}",
            o.rejected
        );
        let id = o
            .identification
            .expect("identified from the 30 good records");
        assert_eq!(o.used.len(), 30);
        assert!(o.held.is_none(), "{:?}", o.held);
        // without a previous estimate, one grossly wrong record (a leg 5 mm
        // off) is found by the refits and rejected
        let mut one_bad = records[..30].to_vec();
        one_bad[7].lengths_m[2] += 0.005;
        let o = identify(&nominal, None, &[], &one_bad, &cfg);
        assert_eq!(
            o.rejected.iter().map(|r| r.0).collect::<Vec<_>>(),
            [7],
            "{:?} {:?}",
            o.rejected,
            o.error
        );
        assert!(o.identification.is_some(), "{:?}", o.error);
        // the good records alone, without a previous estimate: compared
        // with the nominal geometry, not held
        let o = identify(&nominal, None, &[], &records[..30], &cfg);
        assert!(o.rejected.is_empty(), "{:?}", o.rejected);
        let change = o.change_mm.expect("the move from nominal");
        assert!(change < 2.0 && o.held.is_none(), "{change} {:?}", o.held);
        assert!(anchor_distance_rms_m(&o.identification.unwrap().geometry, &id.geometry) < 1e-4);
    }

    #[test]
    fn an_estimate_that_moved_too_far_is_held_and_history_converges() {
        let (nominal, truth, records) = world();
        let mut far = truth.clone();
        for a in &mut far.base_anchors_m {
            a[0] += 0.005;
        }
        let cfg = OnlineConfig {
            residual_max_m: 1.0,
            ..OnlineConfig::default()
        };
        let o = identify(&nominal, Some(&far), &[], &records, &cfg);
        assert!(o.identification.is_some(), "{:?}", o.error);
        assert!(
            o.held.as_deref().unwrap_or("").contains("held"),
            "{:?}",
            o.held
        );
        assert!(o.change_mm.unwrap() > 2.0);
        // earlier runs' records come first and count
        let o = identify(&nominal, Some(&truth), &records[..20], &records[20..], &cfg);
        assert_eq!((o.earlier, o.this_run, o.used.len()), (20, 20, 40));
        let last = o.history.last().expect("history");
        assert_eq!(last.records, 40);
        assert!(last.anchor_change_rms_mm < 1e-9, "{last:?}");
        assert!(o.held.is_none());
    }

    #[test]
    fn the_persisted_estimate_reads_back() {
        let (_, truth, records) = world();
        let p = Persisted::new(&truth, &records, 2, 1000);
        assert_eq!(
            Persisted::new(&truth, &records, 2, 10).online.records.len(),
            10
        );
        assert_eq!(
            Persisted::new(&truth, &records, 2, 10).online.records[0].lengths_m,
            <[f64; 4]>::from(records[30].lengths_m)
        );
        let text = p.to_toml().unwrap();
        assert_eq!(Persisted::from_toml(&text).unwrap(), p);
        assert!(Persisted::from_toml("[robot]\n").is_err());
        let back = p.records();
        assert_eq!(back.len(), 40);
        assert!(back.iter().all(|r| r.cycle == EARLIER_RUN));
    }
}

#[cfg(test)]
mod plant_tests {
    use super::*;
    use crate::config::Config;
    use crate::sequence::testbed::{World, random_pose};
    use crate::sequence::{Controller, Outputs, Plan, Sequencer, Status, TrackingSetup};

    /// `run --identify=online` in miniature against the in-process plant:
    /// homing, calibration and a short tracked path with the MPC, no
    /// excitation run; the records of that motion identify a geometry whose
    /// poses over the workspace are closer to the plant's than nominal's.
    #[test]
    fn the_runs_own_motion_identifies_the_geometry() {
        let cfg = Config::load(None).expect("built-in default");
        let seed = 5;
        let mut world = World::new(&cfg, seed, random_pose(&cfg, seed));
        let mut cfg = cfg.clone();
        cfg.calibration_data = world.calibration_data(&cfg);
        let path = "G21 G90 F3000\nG1 X30 Y0\nG3 X30 Y30 I0 J15\nG1 X-30 Y-20\nG1 X0 Y0\n";
        let setup = TrackingSetup::new(&cfg, &[Controller::Mpc], Some(path)).expect("path");
        let mut seq = Sequencer::with_tracking(Plan::Track, cfg.clone(), Some(setup)).unwrap();
        seq.set_online(true);
        let mut out = Outputs::default();
        let mut status = Status::Running;
        for k in 0..400_000 {
            status = seq.step(&world.sample(k), &mut out);
            if status != Status::Running {
                break;
            }
            world.advance(&out, cfg.bus.sync_period());
        }
        assert_eq!(status, Status::Done, "{:?}", seq.results().failure);
        let o = seq
            .finish_online(None, &[])
            .expect("records collected")
            .clone();
        assert!(o.this_run >= 30, "{} records", o.this_run);
        let id = o
            .identification
            .as_ref()
            .unwrap_or_else(|| panic!("{:?}", o.error));
        let truth = world.plant.mechanism().params().geometry.clone();
        let err = |g: &robot::Geometry| anchor_distance_rms_m(g, &truth);
        println!(
            "{} records, {} rejected; anchors {:.0} µm rms from the truth (nominal {:.0} µm); {} directions held",
            o.this_run,
            o.rejected.len(),
            err(&id.geometry) * 1e6,
            err(&cfg.robot.geometry) * 1e6,
            id.identifiability.unobservable
        );
        assert!(err(&id.geometry) < err(&cfg.robot.geometry));
        assert_eq!(seq.results().identification_records.len(), o.used.len());
    }
}
